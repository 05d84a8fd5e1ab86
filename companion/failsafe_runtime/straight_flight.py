"""The [P4] §4.11 experiment plan: straight flight along x at a constant speed v0 through the cut line x = 0.

Protocol (Mueller, PhD thesis, ETH Zurich 2018, [P4] Sec. 4.11): fly along the inertial x axis at constant
speed under position
feedback; at x = 0 the feedback is cut (here: the UWB tag stops, injected by the test or benchmark when the
truth crosses the line); the failsafe then brakes for 2 s (emergency hover) and descends. The plan flown under
normal control is:

1. **settle** — hold the start point ``settle_s``;
2. **straight** — `CruiseTrajectory`: accelerate from rest with a smooth (cubic smoothstep) velocity ramp to
   v0 (peak acceleration ``accel_m_s2``), cruise ``cruise_before_s`` up to the cut line and ``cruise_after_s``
   past it, then the mirror ramp back to rest. The start point puts x = 0 at the end of the first cruise
   second(s): ``x_start = −v0 (T_ramp/2 + cruise_before_s)``, ``T_ramp = 1.5 v0 / accel_m_s2``.

v0 = 0 is a hover at the cut point (the thesis' "from hover"). Pure (no clock, no I/O).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.runtime.mission import Leg
from companion.telemetry.records import TrajectoryKind
from companion.trajectory.trajectories import HoldTrajectory, Trajectory

__all__ = ["CruiseTrajectory", "ramp_time_s", "start_x_m", "straight_flight_legs"]

FArr = NDArray[np.float64]


def ramp_time_s(v0_m_s: float, accel_m_s2: float) -> float:
    """Duration of the smoothstep velocity ramp 0 → v0 with peak acceleration ``accel_m_s2`` (1.5 v0/a), s."""
    return 1.5 * v0_m_s / accel_m_s2


def start_x_m(v0_m_s: float, accel_m_s2: float, cruise_before_s: float) -> float:
    """x of the start point such that the vehicle reaches x = 0 after the ramp and ``cruise_before_s``, m."""
    return -v0_m_s * (0.5 * ramp_time_s(v0_m_s, accel_m_s2) + cruise_before_s)


class CruiseTrajectory(Trajectory):
    """Rest → v0 (smoothstep ramp) → cruise → rest along ``direction`` from ``p0`` (module docstring)."""

    def __init__(self, p0: ArrayLike, direction: ArrayLike, v0_m_s: float, ramp_s: float,
                 cruise_s: float) -> None:
        if not (v0_m_s > 0 and ramp_s > 0 and cruise_s >= 0):
            raise ValueError(f"need v0 > 0 m/s, ramp > 0 s, cruise >= 0 s; got {v0_m_s}, {ramp_s}, "
                             f"{cruise_s}")
        d = np.asarray(direction, dtype=float)
        self._d = d / np.linalg.norm(d)
        self._p0 = np.asarray(p0, dtype=float)
        self._v0, self._Ta, self._Tc = float(v0_m_s), float(ramp_s), float(cruise_s)

    @property
    def duration_s(self) -> float:
        return 2 * self._Ta + self._Tc

    def _profile(self, t_s: ArrayLike) -> tuple[FArr, FArr, FArr, FArr]:
        """(distance, speed, acceleration, jerk) along the direction."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        v0, Ta, Tc = self._v0, self._Ta, self._Tc
        ramp_d = 0.5 * v0 * Ta
        s = np.empty_like(t)
        v = np.empty_like(t)
        a = np.empty_like(t)
        j = np.empty_like(t)
        up = t < Ta
        cr = (t >= Ta) & (t < Ta + Tc)
        dn = t >= Ta + Tc
        tau = t[up] / Ta
        s[up] = v0 * Ta * (tau**3 - 0.5 * tau**4)
        v[up] = v0 * (3 * tau**2 - 2 * tau**3)
        a[up] = v0 / Ta * (6 * tau - 6 * tau**2)
        j[up] = v0 / Ta**2 * (6 - 12 * tau)
        s[cr] = ramp_d + v0 * (t[cr] - Ta)
        v[cr] = v0
        a[cr] = 0.0
        j[cr] = 0.0
        tau = (t[dn] - Ta - Tc) / Ta
        s[dn] = ramp_d + v0 * Tc + v0 * Ta * (tau - tau**3 + 0.5 * tau**4)
        v[dn] = v0 * (1 - 3 * tau**2 + 2 * tau**3)
        a[dn] = -v0 / Ta * (6 * tau - 6 * tau**2)
        j[dn] = -v0 / Ta**2 * (6 - 12 * tau)
        outside = (np.asarray(t_s, dtype=float) < 0) | (np.asarray(t_s, dtype=float) > self.duration_s)
        v = np.where(outside, 0.0, v)
        a = np.where(outside, 0.0, a)
        j = np.where(outside, 0.0, j)
        return s, v, a, j

    def sample(self, t_s: ArrayLike) -> tuple[FArr, FArr, FArr]:
        s, v, a, _ = self._profile(t_s)
        d = self._d
        return (self._p0 + s[..., None] * d, v[..., None] * d, a[..., None] * d)

    def jerk(self, t_s: ArrayLike) -> FArr:
        return self._profile(t_s)[3][..., None] * self._d


def straight_flight_legs(start_m: ArrayLike, v0_m_s: float, *, accel_m_s2: float = 3.0,
                         cruise_before_s: float = 1.0, cruise_after_s: float = 3.0, settle_s: float = 2.0,
                         hover_s: float = 6.0, yaw_rad: float = 0.0) -> list[Leg]:
    """The plan (module docstring) from ``start_m`` (world ENU, m) along +x; v0 = 0: a hover, ``hover_s``."""
    start = np.asarray(start_m, dtype=float)
    legs: list[tuple[str, TrajectoryKind, Trajectory]] = [
        ("settle", TrajectoryKind.HOLD, HoldTrajectory(start, settle_s))]
    if v0_m_s > 0:
        traj: Trajectory = CruiseTrajectory(start, (1.0, 0.0, 0.0), v0_m_s, ramp_time_s(v0_m_s, accel_m_s2),
                                            cruise_before_s + cruise_after_s)
        legs.append(("straight", TrajectoryKind.PATTERN, traj))
    else:
        legs.append(("hover", TrajectoryKind.PATTERN, HoldTrajectory(start, hover_s)))
    n = len(legs)
    return [Leg(name, kind, traj, yaw_rad, 0, i, n) for i, (name, kind, traj) in enumerate(legs)]
