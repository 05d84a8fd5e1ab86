"""Shared helpers of the firmware_port tests: a synthetic at-rest start that initialises both estimators."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EstimatorConfig

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)
TRUE_POS = np.array([0.2, -0.1, 0.05])
HOVER_W = math.sqrt(0.56 * 9.81 / (4 * 6.41e-6))  # rotor speed whose thrust equals the weight, rad/s


def start(
    estimators, *, t0_us: int = 1000, ticks: int = 220, rng: np.random.Generator | None = None, pos=TRUE_POS
) -> int:
    """Feed every estimator the same at-rest start: ESC off, gyro 0, specific force (0, 0, g), a range to
    each anchor at every tick (exact distances + optional noise). Returns the next time stamp (µs)."""
    t = t0_us
    dist = np.linalg.norm(ANCHORS - np.asarray(pos), axis=1)
    for est in estimators:
        est.push_esc(t - 10, [0.0, 0.0, 0.0, 0.0])
    for k in range(ticks):
        a = k % len(ANCHORS)
        r = float(dist[a] + (0.0 if rng is None else rng.normal(0, 0.02)))
        for est in estimators:
            est.push_range(t - 100, a, r)
            est.push_imu(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
        t += 1000
    return t


def config() -> EstimatorConfig:
    return EstimatorConfig()


# -- the GLR propeller-loss detector's parity tests (test_fw_fs_glr.py, test_fw_fs_current.py) -------------------

#: the P6 IMU noise the detectors' parity flights run at (1σ per 1 kHz sample: gyro rad/s, accelerometer m/s²)
P6_GYRO = np.array([0.1, 0.1, 0.5])
P6_ACCEL = np.array([3.0, 3.0, 9.0])
#: Λ: float32 running sums over 150 onsets (ages to 150, squared energies to 1.1e6) against float64: measured
#: ≤ 3e-4 relative where Λ > 1 (a cancellation S = Δt R + Q of two terms); decisions compared exactly
LAM_RTOL, LAM_ATOL = 2e-3, 2e-3


class DetectorPair:
    """A Python detector (``py``, whose output drives the plant) and its C port (``c``) given the same inputs: the
    truth model's detector contract (``failed``, ``reset_motor_model``) and the per-sample record both parity tests
    keep (Λ of each, each one's decisions as (sample, propellers, source))."""

    def __init__(self, py: Any, c: Any) -> None:
        self.py, self.c = py, c
        self.lam: list[tuple[float, float]] = []
        self.det_py: list[tuple[int, frozenset[int], str]] = []
        self.det_c: list[tuple[int, frozenset[int], str]] = []

    @property
    def failed(self) -> frozenset[int]:
        return self.py.failed

    def reset_motor_model(self, w: np.ndarray) -> None:
        self.py.reset_motor_model(w)
        self.c.reset_motor_model(w)

    def check_parity(self) -> np.ndarray:
        """The two ports' decisions equal and every Λ of the C port within the tolerances of the Python one; the
        (sample, [Python, C]) array of Λ."""
        assert self.det_c == self.det_py
        lam = np.array(self.lam)
        err = np.abs(lam[:, 1] - lam[:, 0]) - LAM_ATOL - LAM_RTOL * lam[:, 0]
        assert float(err.max()) <= 0.0, (float(err.max()), int(err.argmax()))
        return lam
