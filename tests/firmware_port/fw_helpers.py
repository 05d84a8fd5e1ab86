"""Shared helpers of the firmware_port tests: a synthetic at-rest start that initialises both estimators."""

from __future__ import annotations

import math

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
