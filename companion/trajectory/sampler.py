"""Sampling-based selection of the best feasible [P1] primitive for a goal set ([P1] Sec. 9).

The thesis' ball-catching generator evaluates up to 9 800 candidate end states per 50 Hz step (20 catch
times x 49 end normals x 10 end thrusts), rejects candidates that fail the input test or leave the safe box,
requires each survivor to have a feasible stopping primitive (end velocity and acceleration zero, position
free; 6 durations from 2 s down to 0.25 s, first feasible accepted), and flies the survivor with the lowest
cost ``J_Sigma``. :func:`select_best` implements this structure for any :class:`GoalSet`, fully batched
(loops only over the stopping durations); :func:`catch_goal_set` builds the thesis' catch candidates.

Frames. Per-axis decoupling means a goal with a velocity free *along the ball velocity* must be posed in a
frame ``F`` with its first axis along that velocity ([P1] §9, [P1] §5). Each candidate
therefore carries its rotation ``R_WF`` (F to W); the initial state, gravity and planes are rotated into
``F`` before generation and testing, and the selected trajectory is rotated back
(:class:`FramedTrajectory`). The cost is rotation invariant, so costs of different frames compare.
Unspecified details of the thesis (the 49-normal pattern, the spacing of the stop durations) are decisions
recorded in docs/trajectory.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.batch import (
    PrimitiveBatch,
    check_input_feasibility_batch,
    check_plane_batch,
    generate_batch,
)
from companion.trajectory.feasibility import DEFAULT_DTAU_S, InputFeasibility
from companion.trajectory.limits import GRAVITY_W, InputLimits
from companion.trajectory.motion_primitive import MotionPrimitive, generate_primitive
from companion.trajectory.trajectories import PrimitiveTrajectory, Trajectory

__all__ = [
    "DEFAULT_STOP_DURATIONS_S",
    "FramedTrajectory",
    "GoalSet",
    "Plane",
    "Selection",
    "box_planes",
    "catch_goal_set",
    "catch_times",
    "select_best",
]

FArr = NDArray[np.float64]

#: Six stopping durations from 2 s down to 0.25 s ([P1] §9); the thesis does not give the spacing,
#: geometric spacing (ratio 2^(-3/5)) is our choice.
DEFAULT_STOP_DURATIONS_S: tuple[float, ...] = tuple(float(x) for x in 2.0 * 0.125 ** (np.arange(6) / 5.0))


@dataclass(frozen=True, slots=True)
class Plane:
    """Half space ``n . (x - point) >= 0`` in W (touching allowed)."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]


def box_planes(lower: ArrayLike, upper: ArrayLike) -> tuple[Plane, ...]:
    """The six planes of the axis-aligned box ``lower <= x <= upper`` (W)."""
    lo = [float(x) for x in np.asarray(lower, dtype=np.float64)]
    hi = [float(x) for x in np.asarray(upper, dtype=np.float64)]
    planes = []
    for k in range(3):
        e = [0.0, 0.0, 0.0]
        e[k] = 1.0
        planes.append(Plane((lo[0], lo[1], lo[2]), (e[0], e[1], e[2])))
        planes.append(Plane((hi[0], hi[1], hi[2]), (-e[0], -e[1], -e[2])))
    return tuple(planes)


@dataclass(frozen=True, slots=True)
class GoalSet:
    """N candidate (duration, end state) pairs, each in its own frame F.

    Attributes
    ----------
    duration_s : ndarray, shape (N,)
    pf, vf, af : ndarray, shape (N, 3)
        End components **in frame F**; NaN = free.
    R_WF : ndarray, shape (N, 3, 3)
        Rotation of each candidate's frame F into W (columns are F's axes in W).
    """

    duration_s: FArr
    pf: FArr
    vf: FArr
    af: FArr
    R_WF: FArr = field(default_factory=lambda: np.empty((0, 3, 3)))

    def __post_init__(self) -> None:
        n = self.duration_s.shape[0]
        if self.R_WF.shape[0] == 0:
            object.__setattr__(self, "R_WF", np.broadcast_to(np.eye(3), (n, 3, 3)))
        for name in ("pf", "vf", "af"):
            if getattr(self, name).shape != (n, 3):
                raise ValueError(f"GoalSet.{name} must have shape ({n}, 3)")
        if self.R_WF.shape != (n, 3, 3):
            raise ValueError(f"GoalSet.R_WF must have shape ({n}, 3, 3)")

    def __len__(self) -> int:
        return int(self.duration_s.shape[0])


class FramedTrajectory(Trajectory):
    """A trajectory posed in frame F, presented in W: ``x_W = R_WF x_F``."""

    def __init__(self, inner: Trajectory, R_WF: ArrayLike) -> None:
        self.inner = inner
        self.R_WF = np.asarray(R_WF, dtype=np.float64)
        self.gravity = self.R_WF @ np.asarray(inner.gravity, dtype=np.float64)

    @property
    def duration_s(self) -> float:
        return self.inner.duration_s

    def sample(self, t_s: ArrayLike) -> tuple[FArr, FArr, FArr]:
        p, v, a = self.inner.sample(t_s)
        R = self.R_WF
        return p @ R.T, v @ R.T, a @ R.T

    def jerk(self, t_s: ArrayLike) -> FArr:
        return self.inner.jerk(t_s) @ self.R_WF.T


@dataclass(frozen=True, slots=True)
class Selection:
    """Result of :func:`select_best`.

    Attributes
    ----------
    index : int
        Index of the selected candidate in the goal set (-1 if none survived).
    cost : float
        Its ``J_Sigma`` (1.16), m^2/s^6 (NaN if none).
    trajectory : Trajectory or None
        The selected primitive, in W.
    stop_trajectory : Trajectory or None
        Its stopping primitive (starts at the selected end state), in W.
    primitive, stop_primitive : MotionPrimitive or None
        The same in the candidate's frame F.
    R_WF : ndarray, shape (3, 3) or None
    n_candidates : int
        Goal-set size.
    n_input_feasible, n_position_feasible, n_with_stop : int
        Survivors after each filter.
    n_primitives_evaluated : int
        Catch plus stopping primitives generated and tested (the thesis counts these, [P1] §9).
    """

    index: int
    cost: float
    trajectory: Trajectory | None
    stop_trajectory: Trajectory | None
    primitive: MotionPrimitive | None
    stop_primitive: MotionPrimitive | None
    R_WF: FArr | None
    n_candidates: int
    n_input_feasible: int
    n_position_feasible: int
    n_with_stop: int
    n_primitives_evaluated: int


def _to_frame(R_WF: FArr, x: ArrayLike) -> FArr:
    """``x_F = R_WF^T x_W`` per candidate; ``x`` broadcast to (N, 3)."""
    xw = np.broadcast_to(np.asarray(x, dtype=np.float64), (R_WF.shape[0], 3))
    return (R_WF[:, 0, :] * xw[:, 0:1] + R_WF[:, 1, :] * xw[:, 1:2]) + R_WF[:, 2, :] * xw[:, 2:3]


def _passes(batch: PrimitiveBatch, R_WF: FArr, limits: InputLimits, planes: tuple[Plane, ...], dtau: float
            ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    verdict = check_input_feasibility_batch(batch, limits, dtau_s=dtau)
    inp = verdict == InputFeasibility.FEASIBLE
    pos = inp.copy()
    for plane in planes:
        sel = np.flatnonzero(pos)
        if sel.size == 0:
            break
        Rs = R_WF[sel]
        pos[sel] = check_plane_batch(batch.take(sel), _to_frame(Rs, plane.point), _to_frame(Rs, plane.normal))
    return inp, pos


def select_best(
    p0: ArrayLike,
    v0: ArrayLike,
    a0: ArrayLike,
    goals: GoalSet,
    limits: InputLimits,
    *,
    planes: tuple[Plane, ...] = (),
    stop_durations_s: tuple[float, ...] | None = DEFAULT_STOP_DURATIONS_S,
    dtau_s: float = DEFAULT_DTAU_S,
    gravity: ArrayLike = GRAVITY_W,
) -> Selection:
    """Lowest-cost candidate that is input feasible, stays in the planes and (optionally) can stop.

    Parameters
    ----------
    p0, v0, a0 : array_like, shape (3,)
        Current state in W (m, m/s, m/s^2).
    goals : GoalSet
    limits : InputLimits
    planes : tuple of Plane
        Position constraints in W (e.g. :func:`box_planes` of the safe box).
    stop_durations_s : tuple of float or None
        Stopping-primitive durations to try in order (first feasible accepted); None skips the stop check.
    dtau_s : float
        Minimum section length of the input test, s.
    gravity : array_like, shape (3,)
        Gravity in W.

    Returns
    -------
    Selection
    """
    n = len(goals)
    R = np.asarray(goals.R_WF, dtype=np.float64)
    P0, V0, A0, G = (_to_frame(R, x) for x in (p0, v0, a0, gravity))
    batch = generate_batch(P0, V0, A0, goals.duration_s, pf=goals.pf, vf=goals.vf, af=goals.af, gravity=G)
    inp, pos = _passes(batch, R, limits, planes, dtau_s)
    evaluated = n
    survivors = np.flatnonzero(pos)
    stop_T = np.full(n, np.nan)
    end_states = np.full((n, 3, 3), np.nan)
    if stop_durations_s is None:
        has_stop = pos.copy()
    else:
        has_stop = np.zeros(n, dtype=bool)
        if survivors.size:
            sub = batch.take(survivors)
            Tf = sub.duration_s
            pe, ve, ae = sub.position(Tf), sub.velocity(Tf), sub.acceleration(Tf)
            end_states[survivors] = np.stack([pe, ve, ae], axis=1)
            pending = np.arange(survivors.size)
            zeros = np.zeros(3)
            nan3 = np.full(3, np.nan)
            for Ts in stop_durations_s:
                if pending.size == 0:
                    break
                stop = generate_batch(pe[pending], ve[pending], ae[pending], np.full(pending.size, float(Ts)),
                                      pf=nan3, vf=zeros, af=zeros, gravity=sub.gravity[pending])
                evaluated += pending.size
                _, ok = _passes(stop, R[survivors[pending]], limits, planes, dtau_s)
                done = pending[ok]
                has_stop[survivors[done]] = True
                stop_T[survivors[done]] = Ts
                pending = pending[~ok]
    final = np.flatnonzero(has_stop)
    if final.size == 0:
        return Selection(-1, math.nan, None, None, None, None, None, n, int(inp.sum()), int(pos.sum()), 0,
                         evaluated)
    costs = batch.take(final).cost
    best = int(final[int(np.argmin(costs))])
    prim = batch.primitive(best)
    Rb = R[best].copy()
    stop_prim = None
    stop_traj: Trajectory | None = None
    if stop_durations_s is not None:
        pe, ve, ae = end_states[best]
        stop_prim = generate_primitive(pe, ve, ae, float(stop_T[best]), pf=None, vf=np.zeros(3),
                                       af=np.zeros(3), gravity=prim.gravity)
        stop_traj = FramedTrajectory(PrimitiveTrajectory(stop_prim, InputFeasibility.FEASIBLE), Rb)
    traj = FramedTrajectory(PrimitiveTrajectory(prim, InputFeasibility.FEASIBLE), Rb)
    return Selection(best, float(prim.cost), traj, stop_traj, prim, stop_prim, Rb, n, int(inp.sum()),
                     int(pos.sum()), int(final.size), evaluated)


# ----------------------------------------------------------------------------------------------------
# ball-catching candidates (Sec. 9)
# ----------------------------------------------------------------------------------------------------


def catch_times(time_to_impact_s: float, *, controller_period_s: float = 0.02, max_count: int = 20) -> FArr:
    """Catch times: at most ``max_count``, spaced no closer than the controller period ([P1] §9)."""
    if not time_to_impact_s > 0.0:
        return np.empty(0)
    step = max(time_to_impact_s / max_count, controller_period_s)
    count = min(max_count, int(math.floor(time_to_impact_s / step + 1e-9)))
    return step * np.arange(1, count + 1)


def _normal_pattern(centre: FArr, half_angle_rad: float) -> FArr:
    """49 unit vectors: ``centre`` plus rings of 8, 16, 24 at 1/3, 2/3, 1 of ``half_angle_rad``."""
    c = centre / np.linalg.norm(centre)
    helper = np.array([1.0, 0.0, 0.0]) if abs(c[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(c, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(c, e1)
    out = [c]
    for ring in (1, 2, 3):
        th = half_angle_rad * ring / 3.0
        phi = 2.0 * np.pi * np.arange(8 * ring) / (8 * ring)
        across = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        ring_v = np.cos(th) * c[None, :] + np.sin(th) * across
        out.extend(ring_v)
    return np.array(out)


def _velocity_frame(u: FArr) -> FArr:
    """Rotation R_WF whose first column is ``u/|u|`` (second horizontal where possible)."""
    e1 = u / np.linalg.norm(u)
    helper = np.array([0.0, 0.0, 1.0]) if abs(e1[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e2 = np.cross(helper, e1)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    return np.stack([e1, e2, e3], axis=1)


def catch_goal_set(
    times_s: ArrayLike,
    ball_positions: ArrayLike,
    ball_velocities: ArrayLike,
    limits: InputLimits,
    *,
    net_offset_m: float = 0.18,
    n_thrusts: int = 10,
    normal_half_angle_rad: float = math.radians(30.0),
    gravity: ArrayLike = GRAVITY_W,
    normal_centres: ArrayLike | None = None,
) -> GoalSet:
    """The thesis' catch candidates: per catch time, 49 end normals x ``n_thrusts`` end thrusts ([P1] §9).

    Parameters
    ----------
    times_s : array_like, shape (K,)
        Catch times (e.g. :func:`catch_times`), s from now.
    ball_positions, ball_velocities : array_like, shape (K, 3)
        Predicted ball state at those times, W.
    limits : InputLimits
        End thrusts are spaced uniformly in ``[f_min, f_max]``.
    net_offset_m : float
        Net centre above the centre of mass along the thrust axis e3 (0.18 m in the thesis, [P1] §9).
    n_thrusts : int
    normal_half_angle_rad : float
        Opening of the normal pattern around the direction opposing the ball velocity (not in the thesis).
    gravity : array_like, shape (3,)
    normal_centres : array_like, shape (K, 3), optional
        Centre of each catch time's normal pattern (default: the direction opposing the ball velocity).

    Returns
    -------
    GoalSet
        ``49 * n_thrusts * K`` candidates; the end position puts the net centre on the ball
        (``pf = p_ball - offset n``), the end acceleration gives the normal and thrust (``af = f n + g``,
        (1.1)), and the end velocity is zero perpendicular to the ball velocity and free along it (8 of the 9
        components specified).
    """
    T = np.atleast_1d(np.asarray(times_s, dtype=np.float64))
    Pb = np.asarray(ball_positions, dtype=np.float64).reshape(-1, 3)
    Ub = np.asarray(ball_velocities, dtype=np.float64).reshape(-1, 3)
    g = np.asarray(gravity, dtype=np.float64)
    thrusts = np.linspace(limits.f_min_m_s2, limits.f_max_m_s2, n_thrusts)
    Nc = None if normal_centres is None else np.asarray(normal_centres, dtype=np.float64).reshape(-1, 3)
    durations, pfs, vfs, afs, Rs = [], [], [], [], []
    for k in range(T.size):
        R = _velocity_frame(Ub[k])
        centre = -Ub[k] if normal_centres is None else Nc[k]
        normals = _normal_pattern(centre, normal_half_angle_rad)  # (49, 3) in W
        pf_w = Pb[k][None, :] - net_offset_m * normals
        af_w = thrusts[None, :, None] * normals[:, None, :] + g  # (49, n_thrusts, 3)
        pf_w = np.repeat(pf_w, n_thrusts, axis=0)
        af_w = af_w.reshape(-1, 3)
        m = pf_w.shape[0]
        durations.append(np.full(m, T[k]))
        pfs.append(pf_w @ R)  # x_F = R^T x_W, row-wise
        afs.append(af_w @ R)
        vfs.append(np.tile([np.nan, 0.0, 0.0], (m, 1)))
        Rs.append(np.broadcast_to(R, (m, 3, 3)))
    if not durations:
        empty = np.empty((0, 3))
        return GoalSet(np.empty(0), empty, empty, empty, np.empty((0, 3, 3)))
    return GoalSet(np.concatenate(durations), np.concatenate(pfs), np.concatenate(vfs), np.concatenate(afs),
                   np.ascontiguousarray(np.concatenate(Rs)))
