"""Ball catching with sampled [P1] primitives: the ball model, seeded throws, the per-cycle planner, the verdict.

The thesis' showcase for sampling many primitives per control cycle ([P1] §9): a quadrocopter with a net
mounted 0.18 m above its centre of mass along the thrust axis e3 catches a thrown ball. Every control cycle
the ball's flight is predicted until it falls below the lowest catch height, that prediction is discretised
into at most ``max_catch_times`` catch instants (no closer than the control period), and for each instant a
fan of end normals x end thrusts gives candidate end states that put the net centre on the ball with zero
velocity perpendicular to the ball's (:func:`~companion.trajectory.sampler.catch_goal_set`). The candidates
are generated and tested in batch (:func:`~companion.trajectory.sampler.select_best`: input feasibility, the
safe box, a feasible stopping primitive), and the cheapest survivor is flown until the next cycle replans
from the vehicle's new state — an implicit feedback law, as in MPC. Without a survivor the last feasible plan
is kept ([P1] §9).

Pure: numpy and the standard library, no I/O, no clocks (times are arguments), seeded RNGs only. World frame
W is ENU (z up), SI units.

Choices the thesis leaves open (docs/trajectory.md): the ball model is a point mass with optional quadratic
drag ``a = g - k |v| v``, predicted with RK4 at 5 ms; the normal fan is centred between the vertical and the
direction opposing the ball's velocity and limited to ``max_tilt_rad`` from the vertical (the flight
controller's tilt limit); the net is a disc of radius ``net_radius_m`` and the ball counts as caught when
its centre comes within that radius of the net centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.limits import GRAVITY_W, InputLimits
from companion.trajectory.sampler import (
    DEFAULT_STOP_DURATIONS_S,
    GoalSet,
    Plane,
    Selection,
    box_planes,
    catch_goal_set,
    catch_times,
    select_best,
)
from companion.trajectory.trajectories import Trajectory

__all__ = [
    "BallModel",
    "CatchConfig",
    "CatchPlan",
    "CatchPlanner",
    "Throw",
    "closest_approach",
    "net_centre",
    "random_throw",
]

FArr = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BallModel:
    """Point-mass ball: ``a = g - k |v| v`` (``k = drag_per_m``, 1/m; 0 = ballistic), W frame."""

    drag_per_m: float = 0.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    step_s: float = 0.005  #: RK4 step of the prediction with drag, s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.drag_per_m) and self.drag_per_m >= 0.0):
            raise ValueError(f"drag_per_m must be finite and >= 0 1/m, got {self.drag_per_m}")
        if not (math.isfinite(self.step_s) and self.step_s > 0.0):
            raise ValueError(f"step_s must be finite and > 0 s, got {self.step_s}")

    def _acc(self, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
        k = self.drag_per_m * math.sqrt(vx * vx + vy * vy + vz * vz)
        g = self.gravity
        return g[0] - k * vx, g[1] - k * vy, g[2] - k * vz

    def step(self, p: ArrayLike, v: ArrayLike, dt_s: float) -> tuple[FArr, FArr]:
        """The state ``dt_s`` later (exact without drag, one RK4 step with it)."""
        p = np.asarray(p, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if self.drag_per_m == 0.0:
            g = np.asarray(self.gravity)
            return p + v * dt_s + 0.5 * g * dt_s * dt_s, v + g * dt_s
        (px, py, pz), (vx, vy, vz) = p.tolist(), v.tolist()
        h = dt_s
        a1 = self._acc(vx, vy, vz)
        v2 = (vx + 0.5 * h * a1[0], vy + 0.5 * h * a1[1], vz + 0.5 * h * a1[2])
        a2 = self._acc(*v2)
        v3 = (vx + 0.5 * h * a2[0], vy + 0.5 * h * a2[1], vz + 0.5 * h * a2[2])
        a3 = self._acc(*v3)
        v4 = (vx + h * a3[0], vy + h * a3[1], vz + h * a3[2])
        a4 = self._acc(*v4)
        v1 = (vx, vy, vz)
        pn = [q + h / 6.0 * (v1[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i, q in enumerate((px, py, pz))]
        vn = [q + h / 6.0 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]) for i, q in enumerate(v1)]
        return np.array(pn), np.array(vn)

    def predict(self, p: ArrayLike, v: ArrayLike, times_s: ArrayLike) -> tuple[FArr, FArr]:
        """Positions and velocities, shape (K, 3), at the increasing ``times_s`` (s from now, >= 0)."""
        t = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
        p = np.asarray(p, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if self.drag_per_m == 0.0:
            g = np.asarray(self.gravity)
            return p + v * t[:, None] + 0.5 * g * t[:, None] ** 2, v + g * t[:, None]
        P = np.empty((t.size, 3))
        V = np.empty((t.size, 3))
        now = 0.0
        for i, ti in enumerate(t):
            while now < ti - 1e-12:
                h = min(self.step_s, ti - now)
                p, v = self.step(p, v, h)
                now += h
            P[i], V[i] = p, v
        return P, V

    def time_to_height(self, p: ArrayLike, v: ArrayLike, z_m: float, horizon_s: float = 5.0) -> float:
        """Time until the ball falls below the height ``z_m`` while descending, s (0 if below and falling;
        NaN if not within ``horizon_s``)."""
        p = np.asarray(p, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if self.drag_per_m == 0.0:
            g = -self.gravity[2]
            dz = p[2] - z_m
            disc = v[2] * v[2] + 2.0 * g * dz
            if disc < 0.0:
                return math.nan
            t = (v[2] + math.sqrt(disc)) / g
            return max(0.0, t) if t <= horizon_s else math.nan
        now = 0.0
        while now < horizon_s:
            if p[2] < z_m and v[2] < 0.0:
                return now
            p2, v2 = self.step(p, v, self.step_s)
            if p2[2] < z_m and v2[2] < 0.0:  # linear interpolation inside the step
                frac = (p[2] - z_m) / (p[2] - p2[2]) if p[2] != p2[2] else 1.0
                return now + min(1.0, max(0.0, frac)) * self.step_s
            p, v = p2, v2
            now += self.step_s
        return math.nan


@dataclass(frozen=True, slots=True)
class Throw:
    """A throw: the ball's release position and velocity (W), the instant of release (s)."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    release_s: float
    target_m: tuple[float, float, float]  #: where the throw was aimed (ballistic; drag makes it fall short)
    flight_time_s: float  #: the aimed time of flight to the target, s


def random_throw(rng: np.random.Generator, aim_centre_m: ArrayLike, *, release_s: float = 0.0,
                 thrower_distance_m: tuple[float, float] = (4.0, 5.0),
                 thrower_height_m: tuple[float, float] = (1.2, 1.8),
                 thrower_bearing_rad: tuple[float, float] = (-math.pi / 4, math.pi / 4),
                 aim_radius_m: float = 1.0, aim_height_m: tuple[float, float] = (-0.3, 0.3),
                 flight_time_s: tuple[float, float] = (1.2, 1.6),
                 gravity: ArrayLike = GRAVITY_W) -> Throw:
    """A seeded random throw: a thrower at a random bearing and distance from ``aim_centre_m``, aiming (without
    drag) at a random point within ``aim_radius_m`` horizontally and ``aim_height_m`` vertically of it with a
    random time of flight; the release velocity follows from the ballistic equation."""
    c = np.asarray(aim_centre_m, dtype=np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"aim_centre_m must be a finite (3,) position, got {aim_centre_m!r}")
    bearing = rng.uniform(*thrower_bearing_rad)
    dist = rng.uniform(*thrower_distance_m)
    p0 = np.array([c[0] + dist * math.cos(bearing), c[1] + dist * math.sin(bearing), rng.uniform(*thrower_height_m)])
    r = aim_radius_m * math.sqrt(rng.uniform())
    phi = rng.uniform(0.0, 2.0 * math.pi)
    target = c + np.array([r * math.cos(phi), r * math.sin(phi), rng.uniform(*aim_height_m)])
    T = rng.uniform(*flight_time_s)
    g = np.asarray(gravity, dtype=np.float64)
    v0 = (target - p0 - 0.5 * g * T * T) / T
    return Throw(tuple(float(x) for x in p0), tuple(float(x) for x in v0), float(release_s),  # type: ignore[arg-type]
                 tuple(float(x) for x in target), float(T))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class CatchConfig:
    """The catching planner's settings (thesis values where the thesis gives them, [P1] §9)."""

    limits: InputLimits = field(default_factory=lambda: InputLimits(6.0, 15.0, 6.0))
    net_offset_m: float = 0.18  #: net centre above the centre of mass along e3 ([P1] §9)
    net_radius_m: float = 0.15  #: the ball is caught within this distance of the net centre
    box_lower_m: tuple[float, float, float] = (-6.0, -6.0, 0.3)  #: safe box (floor margin), W
    box_upper_m: tuple[float, float, float] = (6.0, 6.0, 5.0)
    min_catch_height_m: float = 0.8  #: no catch below this height (the vehicle must stay above the floor)
    controller_period_s: float = 0.02  #: 50 Hz as in the thesis
    max_catch_times: int = 20  #: the thesis' 20 catch instants
    n_thrusts: int = 10  #: the thesis' 10 end thrusts
    normal_half_angle_rad: float = math.radians(30.0)
    max_tilt_rad: float = math.radians(35.0)  #: end normals further from vertical are not candidates
    stop_durations_s: tuple[float, ...] = DEFAULT_STOP_DURATIONS_S

    def __post_init__(self) -> None:
        for name in ("net_offset_m", "net_radius_m", "controller_period_s", "normal_half_angle_rad",
                     "max_tilt_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"CatchConfig.{name} must be finite and > 0, got {v}")
        if self.max_catch_times < 1 or self.n_thrusts < 1:
            raise ValueError("CatchConfig.max_catch_times and n_thrusts must be >= 1")
        if not all(lo < hi for lo, hi in zip(self.box_lower_m, self.box_upper_m, strict=True)):
            raise ValueError(f"box_lower_m must be below box_upper_m, got {self.box_lower_m}, {self.box_upper_m}")

    @property
    def planes(self) -> tuple[Plane, ...]:
        return box_planes(self.box_lower_m, self.box_upper_m)


@dataclass(frozen=True, slots=True)
class CatchPlan:
    """The plan of one cycle: catch primitive from ``start_s`` to ``catch_s``, then the stopping primitive."""

    start_s: float
    catch_s: float
    trajectory: Trajectory
    stop_trajectory: Trajectory | None
    cost: float
    n_candidates: int
    n_feasible: int
    n_evaluated: int

    def reference(self, t_s: float) -> tuple[FArr, FArr, FArr]:
        """(position, velocity, acceleration) to track at ``t_s`` (s, the planner's clock): the catch
        primitive, then the stopping primitive, then rest at its end."""
        tau = t_s - self.start_s
        T = self.trajectory.duration_s
        if tau <= T or self.stop_trajectory is None:
            p, v, a = self.trajectory.sample(min(max(tau, 0.0), T))
            return np.asarray(p), np.asarray(v), np.asarray(a)
        ts = min(tau - T, self.stop_trajectory.duration_s)
        p, v, a = self.stop_trajectory.sample(ts)
        if tau - T >= self.stop_trajectory.duration_s:
            return np.asarray(p), np.zeros(3), np.zeros(3)
        return np.asarray(p), np.asarray(v), np.asarray(a)


def _tilted_goal_set(times: FArr, pb: FArr, ub: FArr, cfg: CatchConfig) -> GoalSet:
    """Catch candidates with the normal fan centred between the vertical and -u_ball, tilt-limited."""
    up = np.array([0.0, 0.0, 1.0])
    back = -ub / np.linalg.norm(ub, axis=1, keepdims=True)
    centre = back + up
    centre /= np.linalg.norm(centre, axis=1, keepdims=True)
    goals = catch_goal_set(times, pb, ub, cfg.limits, net_offset_m=cfg.net_offset_m, n_thrusts=cfg.n_thrusts,
                           normal_half_angle_rad=cfg.normal_half_angle_rad, normal_centres=centre)
    # the end normal in W: n = (a_f - g)/|a_f - g| with a_f rotated back from each candidate's frame
    af_w = np.einsum("nij,nj->ni", goals.R_WF, goals.af) - GRAVITY_W
    nz = af_w[:, 2] / np.linalg.norm(af_w, axis=1)
    keep = np.flatnonzero(nz >= math.cos(cfg.max_tilt_rad))
    return GoalSet(goals.duration_s[keep], goals.pf[keep], goals.vf[keep], goals.af[keep],
                   np.ascontiguousarray(goals.R_WF[keep]))


class CatchPlanner:
    """Per-cycle catch planning ([P1] §9): call :meth:`plan` every control cycle with the vehicle's state and
    the observed ball; :attr:`plan_` is the plan to track (the last feasible one if this cycle found none)."""

    def __init__(self, config: CatchConfig | None = None, ball: BallModel | None = None) -> None:
        self.config = config or CatchConfig()
        self.ball = ball or BallModel()
        self.plan_: CatchPlan | None = None
        self.cycles = 0
        self.cycles_without_candidate = 0
        self.primitives_evaluated = 0
        self.keep_catch_instant = True

    def plan(self, t_s: float, p: ArrayLike, v: ArrayLike, a: ArrayLike, ball_p: ArrayLike, ball_v: ArrayLike
             ) -> CatchPlan | None:
        """Replan at ``t_s`` from the vehicle state ``(p, v, a)`` (W) and the ball state; returns the plan to
        track (new, or the previous one when no candidate survives; None before any feasible plan)."""
        cfg = self.config
        state = [np.asarray(x, dtype=np.float64).reshape(3) for x in (p, v, a, ball_p, ball_v)]
        if not all(np.all(np.isfinite(x)) for x in state):
            return self.plan_  # a non-finite input: keep tracking what was feasible
        p, v, a, bp, bv = state
        self.cycles += 1
        if self.plan_ is not None and t_s >= self.plan_.catch_s - 0.5 * cfg.controller_period_s:
            return self.plan_  # at or past the catch instant: fly the stop primitive ([P1] §9)
        t_hit = self.ball.time_to_height(bp, bv, cfg.min_catch_height_m)
        if not (t_hit > 0.0):
            self.cycles_without_candidate += 1
            return self.plan_
        times = catch_times(t_hit, controller_period_s=cfg.controller_period_s, max_count=cfg.max_catch_times)
        if self.plan_ is not None and self.keep_catch_instant:
            # the current plan's catch instant stays a candidate: late in the manoeuvre the regular grid of
            # catch instants no longer contains a feasible one, and the replanning would stop
            left = self.plan_.catch_s - t_s
            if left > cfg.controller_period_s and not np.any(np.abs(times - left) < 1e-9):
                times = np.sort(np.append(times, left))
        if times.size == 0:
            self.cycles_without_candidate += 1
            return self.plan_
        pb, ub = self.ball.predict(bp, bv, times)
        goals = _tilted_goal_set(times, pb, ub, cfg)
        sel: Selection = select_best(p, v, a, goals, cfg.limits, planes=cfg.planes,
                                     stop_durations_s=cfg.stop_durations_s)
        self.primitives_evaluated += sel.n_primitives_evaluated
        if sel.trajectory is None:
            self.cycles_without_candidate += 1
            return self.plan_
        self.plan_ = CatchPlan(t_s, t_s + sel.trajectory.duration_s, sel.trajectory, sel.stop_trajectory,
                               sel.cost, sel.n_candidates, sel.n_with_stop, sel.n_primitives_evaluated)
        return self.plan_

    def with_config(self, **changes: object) -> CatchPlanner:
        """A fresh planner with some settings changed."""
        return CatchPlanner(replace(self.config, **changes), self.ball)  # type: ignore[arg-type]


def net_centre(position_m: ArrayLike, body_z_w: ArrayLike, net_offset_m: float = 0.18) -> FArr:
    """Net centre in W: ``p + offset * e3`` (``body_z_w``: the thrust axis in W, unit)."""
    return np.asarray(position_m, dtype=np.float64) + net_offset_m * np.asarray(body_z_w, dtype=np.float64)


def closest_approach(ball_m: ArrayLike, net_m: ArrayLike) -> tuple[float, int]:
    """Minimum distance between two sampled tracks (same instants, shape (M, 3)), with the closest point of
    each segment between samples (both move linearly within a sample step); (distance m, sample index)."""
    b = np.asarray(ball_m, dtype=np.float64)
    n = np.asarray(net_m, dtype=np.float64)
    if b.shape != n.shape or b.ndim != 2 or b.shape[1] != 3 or b.shape[0] == 0:
        raise ValueError(f"ball and net tracks must both have shape (M, 3), got {b.shape} and {n.shape}")
    d = b - n
    if d.shape[0] == 1:
        return float(np.linalg.norm(d[0])), 0
    d0, d1 = d[:-1], d[1:]
    dd = d1 - d0
    den = np.sum(dd * dd, axis=1)
    s = np.where(den > 0.0, np.clip(-np.sum(d0 * dd, axis=1) / np.where(den > 0.0, den, 1.0), 0.0, 1.0), 0.0)
    dist = np.linalg.norm(d0 + s[:, None] * dd, axis=1)
    i = int(np.argmin(dist))
    return float(dist[i]), i
