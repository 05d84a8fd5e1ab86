"""Straight-line setpoint generator for the auto modes (pure): trapezoidal speed along a segment.

PX4's auto modes follow jerk-limited trajectories (MPC_JERK_AUTO, MPC_ACC_HOR, MPC_XY_CRUISE); this emulation uses
the simpler acceleration-limited profile: accelerate at ``acc`` up to ``speed``, cruise, decelerate, stop exactly at
the end. Position, velocity and acceleration are the feed-forward for the position controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LineMotion"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class LineMotion:
    start_m: Vec3
    end_m: Vec3
    speed_m_s: float
    acc_m_s2: float
    t0_us: int

    @property
    def length_m(self) -> float:
        return math.dist(self.start_m, self.end_m)

    def _profile(self) -> tuple[float, float, float]:
        """(peak speed, acceleration time, cruise time)."""
        d, v, a = self.length_m, max(self.speed_m_s, 1e-3), max(self.acc_m_s2, 1e-3)
        if d <= v * v / a:  # triangle
            v = math.sqrt(d * a)
            return v, v / a, 0.0
        return v, v / a, (d - v * v / a) / v

    @property
    def duration_s(self) -> float:
        v, ta, tc = self._profile()
        return 2 * ta + tc

    def at(self, now_us: int) -> tuple[Vec3, Vec3, Vec3]:
        d = self.length_m
        if d < 1e-9:
            return self.end_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        u = tuple((e - s) / d for s, e in zip(self.start_m, self.end_m, strict=True))
        v, ta, tc = self._profile()
        a = v / ta if ta > 0 else 0.0
        t = max(0.0, (now_us - self.t0_us) * 1e-6)
        if t < ta:
            s, sd, sdd = 0.5 * a * t * t, a * t, a
        elif t < ta + tc:
            s, sd, sdd = 0.5 * a * ta * ta + v * (t - ta), v, 0.0
        elif t < 2 * ta + tc:
            tr = 2 * ta + tc - t
            s, sd, sdd = d - 0.5 * a * tr * tr, a * tr, -a
        else:
            s, sd, sdd = d, 0.0, 0.0
        pos = tuple(p + s * ui for p, ui in zip(self.start_m, u, strict=True))
        return pos, tuple(sd * ui for ui in u), tuple(sdd * ui for ui in u)  # type: ignore[return-value]

    def done(self, now_us: int) -> bool:
        return (now_us - self.t0_us) * 1e-6 >= self.duration_s
