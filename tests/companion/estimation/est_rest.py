"""A vehicle resting on the floor, fed sample by sample into an estimator (the Python `Ekf` or the C port's `CEkf`).

1 kHz IMU at rest (level, gyro σ 0.01 rad/s, accelerometer σ 0.1 m/s² per axis), 200 Hz round-robin ranges to
the five [P6] anchors with σ `SIGMA_M` (the 1-sigma the emulated radio reports in UWB_RANGE.range_std_m, pushed
with every range), seeded. Ranges stamped t are pushed before the IMU sample at t (the order of
`companion.estimation.replay`). Hooks: a one-off range offset on the first range after the initial fix (the
outlier of the `hover` seeds 21 and 29), silent anchors, a mean gyro rate (the vehicle turned by hand), rotor
speeds (the thrust-based flight phase).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from companion.estimation.params import P6_DEFAULT_ANCHORS_M

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M, dtype=float)
TRUE_POS = np.array([0.3, -0.2, 0.1])
SIGMA_M = 0.0255          #: the σ the emulated radio reports (the `hover` scenario's UWB_RANGE.range_std_m)
G = 9.81
IMU_DT_US = 1000
RANGE_EVERY = 5           #: one range every 5 IMU samples: 200 Hz


class RestRun:
    """Drives `est` with the resting vehicle; `step(n)` feeds n IMU samples (and the ranges due)."""

    def __init__(self, est: Any, *, seed: int = 1, pos: Sequence[float] = TRUE_POS) -> None:
        self.est = est
        self.pos = np.asarray(pos, dtype=float)
        self.rng = np.random.default_rng(seed)
        self.k = 0
        self.init_us: int | None = None
        #: offset (m) added to the first range pushed after the initial fix; its stamp, once pushed
        self.after_fix_offset_m: float | None = None
        self.offset_range_us: int | None = None
        self.silent: set[int] = set()
        self.gyro_mean_rad_s = np.zeros(3)
        self.esc_rad_s: list[float] | None = None

    @property
    def t_us(self) -> int:
        return self.k * IMU_DT_US

    def step(self, n: int, on_tick: Any = None) -> None:
        est, rng = self.est, self.rng
        for _ in range(n):
            self.k += 1
            t = self.k * IMU_DT_US
            if self.k % RANGE_EVERY == 0:
                a = (self.k // RANGE_EVERY) % len(ANCHORS)
                r = float(np.linalg.norm(self.pos - ANCHORS[a]) + rng.normal() * SIGMA_M)
                if a not in self.silent:
                    if self.init_us is not None and self.after_fix_offset_m is not None \
                            and self.offset_range_us is None:
                        r += self.after_fix_offset_m
                        self.offset_range_us = t
                    est.push_range(t, a, r, SIGMA_M)
            if self.esc_rad_s is not None:
                est.push_esc(t, self.esc_rad_s)
            gyro = self.gyro_mean_rad_s + rng.normal(size=3) * 0.01
            accel = np.array([0.0, 0.0, G]) + rng.normal(size=3) * 0.1
            est.push_imu(t, gyro, accel)
            if self.init_us is None and est.estimate() is not None:
                self.init_us = t
            if on_tick is not None:
                on_tick(t)

    def until_initialised(self, max_samples: int = 2000) -> int:
        """Feed samples until the estimator has its initial fix; returns the fix's time stamp, µs."""
        while self.init_us is None and self.k < max_samples:
            self.step(1)
        assert self.init_us is not None, "the estimator did not initialise at rest"
        return self.init_us

    def displace(self, offset_m: Sequence[float]) -> None:
        """Move the estimate by `offset_m` without touching its covariance: the state of the `hover` seed 21
        after the outlier was taken in (0.45 m off, confident), which gates the other anchors."""
        est = self.est
        if hasattr(est, "_x_view"):                       # the C port: its core's mean, in place
            est._x_view[0:3] += np.asarray(offset_m, dtype=np.float32)
            est._gen += 1
        else:
            st = est.state
            x = st.x.copy()
            x[0:3] += np.asarray(offset_m, dtype=float)
            est.state = st._replace(x=x)


def hover_rotor_speed_rad_s(mass_kg: float = 0.56, kappa_f_N_s2: float = 6.41e-6, n: int = 4) -> list[float]:
    """Equal rotor speeds whose thrust carries the weight (thrust ratio 1: the estimator's flight phase)."""
    return [float(np.sqrt(mass_kg * G / (n * kappa_f_N_s2)))] * n
