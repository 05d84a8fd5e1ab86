"""Reference trajectories of the thesis experiments for the truth-feedback controller (pure).

- ``hover``: hold ``center_m`` ([P6] experiment 1).
- ``vertical_rectangle``: a ``width_m`` × ``height_m`` rectangle in the vertical x–z plane with the setpoint moved
  at a constant ``speed_m_s`` ([P6] experiment 2: 3.5 × 3 m at 1 m/s, [P6] §6.2).
- ``fast_rectangle``: a ``width_m`` × ``height_m`` horizontal rectangle flown corner to corner with rest-to-rest
  quintic (minimum-jerk) edges of ``edge_long_s`` / ``edge_short_s`` ([P6] experiment 3: 4 × 3 m, 2.2 s / 1.9 s,
  peak 3.4 m/s, [P6] §6.2). A quintic edge of length d and duration T peaks at 1.875 d/T: 3.41 m/s.

Every flight starts resting on the floor under the first point for ``ground_s`` (motors off), climbs to ``center_m``
with a quintic of ``takeoff_s``, moves to the pattern's start, flies ``laps`` laps, then holds (or lands).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from sitl.scenario import MissionConfig

__all__ = ["Reference", "Segment", "Trajectory", "build_reference"]

Vec = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Reference:
    """Position … jerk setpoint (world ENU) plus yaw, and whether the motors should run."""

    position_m: Vec
    velocity_m_s: Vec
    acceleration_m_s2: Vec
    yaw_rad: float
    armed: bool
    jerk_m_s3: Vec = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Segment:
    t0_s: float
    t1_s: float
    p0: Vec
    p1: Vec
    shape: str  # "hold" | "quintic" | "linear"
    armed: bool = True

    def evaluate(self, t_s: float) -> tuple[Vec, Vec, Vec, Vec]:
        """(position, velocity, acceleration, jerk) at ``t_s``."""
        zero = (0.0, 0.0, 0.0)
        T = self.t1_s - self.t0_s
        tau = min(max((t_s - self.t0_s) / T, 0.0), 1.0) if T > 0 else 1.0
        d = tuple(b - a for a, b in zip(self.p0, self.p1, strict=True))
        if self.shape == "hold" or T <= 0:
            return self.p1 if tau >= 1.0 else self.p0, zero, zero, zero
        if self.shape == "linear":
            s, ds, dds, ddds = tau, 1.0 / T, 0.0, 0.0
        else:  # quintic rest-to-rest: s = 10τ³ − 15τ⁴ + 6τ⁵
            s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
            ds = 30 * tau * tau * (1 - tau) ** 2 / T
            dds = 60 * tau * (1 - tau) * (1 - 2 * tau) / (T * T)
            ddds = 60 * (1 - 6 * tau + 6 * tau * tau) / (T * T * T)
        pos = tuple(a + s * di for a, di in zip(self.p0, d, strict=True))
        return pos, tuple(ds * di for di in d), tuple(dds * di for di in d), tuple(ddds * di for di in d)  # type: ignore[return-value]


class Trajectory:
    """Piecewise reference; times in seconds since the start of the flight."""

    def __init__(self, segments: list[Segment], yaw_rad: float) -> None:
        self.segments = segments
        self.yaw_rad = yaw_rad
        self._starts = [s.t0_s for s in segments]

    @property
    def end_s(self) -> float:
        return self.segments[-1].t1_s

    def at(self, t_s: float) -> Reference:
        k = max(0, bisect.bisect_right(self._starts, t_s) - 1)
        seg = self.segments[k]
        pos, vel, acc, jerk = seg.evaluate(t_s)
        return Reference(pos, vel, acc, self.yaw_rad, seg.armed, jerk)


def _rectangle_corners(m: MissionConfig) -> list[Vec]:
    cx, cy, cz = m.center_m
    hw, hh = 0.5 * m.width_m, 0.5 * m.height_m
    if m.pattern == "vertical_rectangle":  # x–z plane
        return [(cx - hw, cy, cz - hh), (cx + hw, cy, cz - hh), (cx + hw, cy, cz + hh), (cx - hw, cy, cz + hh)]
    return [(cx - hw, cy - hh, cz), (cx + hw, cy - hh, cz), (cx + hw, cy + hh, cz), (cx - hw, cy + hh, cz)]


def build_reference(m: MissionConfig, start_m: Vec, duration_s: float) -> Trajectory:
    """The reference for a mission starting at rest at ``start_m`` and lasting ``duration_s``."""
    segs: list[Segment] = []
    t = 0.0
    ground = (start_m[0], start_m[1], 0.0)
    if m.ground_s > 0:
        segs.append(Segment(0.0, m.ground_s, ground, ground, "hold", armed=False))
        t = m.ground_s
    if m.pattern == "idle":
        segs.append(Segment(t, max(duration_s, t), ground, ground, "hold", armed=False))
        return Trajectory(segs, m.yaw_rad)
    climb_to = m.center_m
    segs.append(Segment(t, t + m.takeoff_s, ground, climb_to, "quintic"))
    t += m.takeoff_s
    here = climb_to
    if m.pattern in ("vertical_rectangle", "fast_rectangle") and m.laps > 0:
        corners = _rectangle_corners(m)
        first = corners[0]
        move_s = max(1.5, 1.875 * math.dist(here, first) / 1.5)  # ≤ 1.5 m/s peak
        segs.append(Segment(t, t + 1.0, here, here, "hold"))
        t += 1.0
        segs.append(Segment(t, t + move_s, here, first, "quintic"))
        t += move_s
        segs.append(Segment(t, t + 1.0, first, first, "hold"))
        t += 1.0
        here = first
        for _ in range(m.laps):
            for k in range(4):
                a, b = corners[k], corners[(k + 1) % 4]
                length = math.dist(a, b)
                if m.pattern == "vertical_rectangle":
                    T = length / m.speed_m_s
                    segs.append(Segment(t, t + T, a, b, "linear"))
                else:
                    T = m.edge_long_s if abs(length - m.width_m) < 1e-9 else m.edge_short_s
                    segs.append(Segment(t, t + T, a, b, "quintic"))
                t += T
            here = corners[0]
    end_hold = max(duration_s, t)
    if m.land:
        land_s = 4.0
        hold_until = max(t, duration_s - land_s - 2.0)
        segs.append(Segment(t, hold_until, here, here, "hold"))
        down = (here[0], here[1], -0.2)  # aim slightly below the floor so that the vehicle settles
        segs.append(Segment(hold_until, hold_until + land_s, here, down, "quintic"))
        segs.append(Segment(hold_until + land_s, max(end_hold, hold_until + land_s), down, down, "hold",
                            armed=False))
    else:
        segs.append(Segment(t, end_hold, here, here, "hold"))
    return Trajectory(segs, m.yaw_rad)
