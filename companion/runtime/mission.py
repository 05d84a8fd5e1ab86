"""Flight plans (pure): goto moves and the thesis patterns as a list of legs, each a reference trajectory.

- **goto** — `plan_goto(p0, p1, limits)`: the [P1] rest-to-rest primitive with the *shortest duration
  guaranteed feasible* by (1.52) (`companion.trajectory.plan_rest_to_rest`, ``mode="guaranteed"``);
- **hover** — [P6] experiment 1: goto the centre, hold it ``hover_s``;
- **vertical rectangle** — [P6] experiment 2 (§6.2): ``width_m`` × ``height_m`` in the vertical x–z
  plane, the setpoint moved at a constant ``speed_m_s`` (velocity feed-forward, corners as in the thesis);
- **fast rectangle** — [P6] experiment 3 (§6.2): ``width_m`` × ``height_m`` horizontal, corner to
  corner with rest-to-rest [P1] edges of ``edge_long_s`` / ``edge_short_s`` (quintic; 4 m in 2.2 s peaks at
  3.41 m/s). Each edge is checked with the [P1] input test against `PATTERN_LIMITS` ([P2] flight limits 5 / 20
  m/s², 25 rad/s); a verdict other than FEASIBLE refuses the plan.

Every leg's trajectory is sampled relative to the leg's own start (`Trajectory.sample`), giving position,
velocity and acceleration feed-forward in world ENU; the yaw is constant per plan (ENU, from east).
No I/O, no clock: the flight shell (`companion.runtime.flight`) flies the legs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.runtime.config import FlightConfig
from companion.telemetry.records import TrajectoryKind
from companion.trajectory import InputLimits, plan_rest_to_rest
from companion.trajectory.trajectories import HoldTrajectory, PrimitiveTrajectory, Trajectory

__all__ = ["Leg", "LinearTrajectory", "plan_goto", "goto_limits", "pattern_legs", "rectangle_corners",
           "leg_coefficients", "PATTERN_LIMITS"]

FArr = NDArray[np.float64]

#: Input limits the fixed-duration pattern edges are tested against ([P2] flight limits, (2.30)-(2.32)).
PATTERN_LIMITS = InputLimits(5.0, 20.0, 25.0)


class LinearTrajectory(Trajectory):
    """Constant velocity from ``p0`` to ``p1`` in ``duration_s`` (the vertical rectangle's edges)."""

    def __init__(self, p0: ArrayLike, p1: ArrayLike, duration_s: float) -> None:
        self._p0 = np.array(p0, dtype=np.float64)
        self._p1 = np.array(p1, dtype=np.float64)
        if not duration_s > 0.0:
            raise ValueError(f"duration_s must be > 0 s, got {duration_s}")
        self._T = float(duration_s)
        self._v = (self._p1 - self._p0) / self._T

    @property
    def duration_s(self) -> float:
        return self._T

    @property
    def velocity_m_s(self) -> FArr:
        return self._v.copy()

    def sample(self, t_s: ArrayLike) -> tuple[FArr, FArr, FArr]:
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self._T)
        p = self._p0 + t[..., None] * self._v
        inside = ((np.asarray(t_s) >= 0.0) & (np.asarray(t_s) < self._T))[..., None]
        v = np.where(inside, self._v, 0.0) * np.ones_like(p)
        return p, v, np.zeros_like(p)

    def jerk(self, t_s: ArrayLike) -> FArr:
        return np.zeros(np.shape(t_s) + (3,))


@dataclass(frozen=True)
class Leg:
    """One piece of a flight plan: a trajectory flown from rest or from the previous leg's end."""

    name: str
    kind: TrajectoryKind
    trajectory: Trajectory
    yaw_rad: float
    lap: int = 0
    index: int = 0   #: leg number within its plan
    count: int = 0   #: legs in the plan

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    @property
    def end_m(self) -> FArr:
        return np.asarray(self.trajectory.end_state[0], dtype=np.float64)


def goto_limits(flight: FlightConfig) -> InputLimits:
    """The [P1] input limits goto moves are planned with."""
    return InputLimits(flight.goto_f_min_m_s2, flight.goto_f_max_m_s2, flight.goto_w_max_rad_s)


def plan_goto(p0: ArrayLike, p1: ArrayLike, limits: InputLimits) -> Trajectory:
    """Rest-to-rest move with the shortest guaranteed-feasible duration (1.52)."""
    return plan_rest_to_rest(p0, p1, limits, mode="guaranteed")


def rectangle_corners(flight: FlightConfig) -> list[tuple[float, float, float]]:
    """The four corners, in flying order, of the configured rectangle (world ENU, m)."""
    cx, cy, cz = flight.center_m
    hw, hh = 0.5 * flight.width_m, 0.5 * flight.height_m
    if flight.pattern == "vertical_rectangle":  # x-z plane
        return [(cx - hw, cy, cz - hh), (cx + hw, cy, cz - hh), (cx + hw, cy, cz + hh),
                (cx - hw, cy, cz + hh)]
    return [(cx - hw, cy - hh, cz), (cx + hw, cy - hh, cz), (cx + hw, cy + hh, cz), (cx - hw, cy + hh, cz)]


def pattern_legs(flight: FlightConfig, start_m: ArrayLike) -> list[Leg]:
    """The legs of the configured pattern, starting at rest at ``start_m`` (the hover after take-off).

    The first leg is the goto to the pattern's start, the second a settle hold of ``settle_s``; then the
    pattern. ``pattern = "none"`` is a hold of ``hover_s`` where the vehicle is.
    """
    start = np.asarray(start_m, dtype=np.float64)
    yaw = flight.yaw_rad
    limits = goto_limits(flight)
    legs: list[tuple[str, TrajectoryKind, Trajectory, int]] = []
    if flight.pattern == "none":
        legs.append(("hold", TrajectoryKind.HOLD, HoldTrajectory(start, flight.hover_s), 0))
    elif flight.pattern == "hover":
        center = np.asarray(flight.center_m)
        legs.append(("goto centre", TrajectoryKind.GOTO, plan_goto(start, center, limits), 0))
        legs.append(("hover", TrajectoryKind.PATTERN, HoldTrajectory(center, flight.hover_s), 0))
    else:
        corners = [np.asarray(c) for c in rectangle_corners(flight)]
        legs.append(("goto start", TrajectoryKind.GOTO, plan_goto(start, corners[0], limits), 0))
        if flight.settle_s > 0:
            legs.append(("settle", TrajectoryKind.HOLD, HoldTrajectory(corners[0], flight.settle_s), 0))
        for lap in range(1, flight.laps + 1):
            for k in range(4):
                a, b = corners[k], corners[(k + 1) % 4]
                length = float(np.linalg.norm(b - a))
                if flight.pattern == "vertical_rectangle":
                    traj: Trajectory = LinearTrajectory(a, b, length / flight.speed_m_s)
                else:
                    T = flight.edge_long_s if abs(length - flight.width_m) < 1e-9 else flight.edge_short_s
                    traj = plan_rest_to_rest(a, b, PATTERN_LIMITS, duration_s=T)
                legs.append((f"lap {lap} edge {k + 1}", TrajectoryKind.PATTERN, traj, lap))
    n = len(legs)
    return [Leg(name, kind, traj, yaw, lap, i, n) for i, (name, kind, traj, lap) in enumerate(legs)]


def leg_coefficients(traj: Trajectory) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Polynomial coefficients c0..c5 per axis of a leg, p(τ) = Σ cᵢ τⁱ (the ``traj/active`` record).

    [P1] primitive: (p0, v0, a0/2, γ/6, β/24, α/120); linear: (p0, v); hold: (p). NaN for other kinds.
    """
    if isinstance(traj, PrimitiveTrajectory):
        m = traj.primitive
        c = np.stack([m.p0, m.v0, m.a0 / 2.0, m.gamma / 6.0, m.beta / 24.0, m.alpha / 120.0], axis=1)
    elif isinstance(traj, LinearTrajectory):
        p0 = traj.sample(0.0)[0]
        c = np.zeros((3, 6))
        c[:, 0], c[:, 1] = p0, traj.velocity_m_s
    elif isinstance(traj, HoldTrajectory):
        c = np.zeros((3, 6))
        c[:, 0] = traj.sample(0.0)[0]
    else:
        c = np.full((3, 6), np.nan)
    return tuple(tuple(float(v) for v in row) for row in c)  # type: ignore[return-value]
