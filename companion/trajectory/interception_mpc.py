"""[P2] state-interception trajectories: per-axis discrete-time convex QPs with conservative boxes.

Model ([P2] Sec. 2-3). Each axis is a triple integrator sampled at ``dt`` (default 0.02 s) with
piecewise-constant jerk: ``z[k+1] = Ad z[k] + Bd j[k]`` (2.22)-(2.24), ``z = (x, x_dot, x_ddot)``. The
problem per axis is

    minimise  sum_k j[k]^2                                   (2.25)
    s.t.      z[0] = z0, z[N] = zf,  N = round(T/dt)         (2.26)-(2.27)
              acc_min <= x_ddot[k] <= acc_max,  k = 0..N     (2.28)  (two-sided; misprinted, docs/trajectory.md)
              |j[k]| <= j_max                                (2.29)

with the conservative boxes (2.12)-(2.17): x and y accelerations in ``[-A, A]``, z in ``[f_min - g, A_z]``
with ``A_x^2 + A_y^2 + (A_z + g)^2 <= f_max^2`` (2.15), and ``j_max = f_lo w_max / sqrt(3)`` (2.17), where
``f_lo = g + acc_min_z`` is the thrust the z box guarantees (``= f_min`` for the default box; the thesis
raises it to 8.81 m/s^2 for its tightened example, [P2] §4.3). Any solution then satisfies
``f_min <= f <= f_max`` and ``||omega|| <= w_max`` at *all* times, not only at the samples: the acceleration
is piecewise linear, so it stays in the box between samples.

Implementation. The decision variables are the free acceleration samples ``a[1..N-1]`` (``a[0]``, ``a[N]`` are
fixed), so that the jerk is ``(a[k+1] - a[k])/dt``, the cost is a tridiagonal quadratic, the box is a simple
bound and the jerk limit a bidiagonal band; the end velocity and position are two dense equality rows, from
the exact ZOH sums ``v[N] = v0 + dt (a0/2 + sum_{i=1}^{N-1} a[i] + aN/2)`` and
``p[N] = p0 + N dt v0 + (N dt)^2 a0/2 + dt^2 (-c0 a0 + sum_{i=1}^{N-1} (N - i) a[i] + aN/6)`` with
``c0 = (1 + 3(N-1) + 3(N-1)^2)/6``. The QP is solved with **Clarabel** (interior point; see docs/trajectory.md
for the choice over OSQP): it returns high-accuracy solutions, so the end state is met to ~1e-9, and it
*certifies* infeasibility, which the minimum-duration search and the completeness study rely on. The box is
tightened by ``BOX_MARGIN`` so that the interior-point tolerance never leaves the true box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.limits import GRAVITY_M_S2, InputLimits
from companion.trajectory.trajectories import Trajectory

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = [
    "DEFAULT_DT_S",
    "MAX_STEPS",
    "AxisBox",
    "AxisSolution",
    "GuaranteeReport",
    "InterceptionResult",
    "InterceptionTrajectory",
    "QPStatus",
    "check_guarantee",
    "conservative_boxes",
    "equal_split_acceleration",
    "minimum_duration_interception",
    "solve_axis",
    "solve_interception",
]

FArr = NDArray[np.float64]

#: Time step of the discretisation, s (50 Hz, [P2] §3.1, Fig. 2.3).
DEFAULT_DT_S = 0.02
#: Largest horizon considered by the thesis (4 s at 50 Hz, [P2] §3.1).
MAX_STEPS = 200
#: Tightening of the acceleration box and jerk band inside the QP, m/s^2 (well above Clarabel's tolerance).
BOX_MARGIN = 1e-7
#: Acceptance tolerance when verifying a returned solution (box, jerk, end state).
VERIFY_TOLERANCE = 1e-6


class QPStatus(Enum):
    """Outcome of one per-axis QP."""

    SOLVED = "solved"  #: a solution within tolerance that passed verification
    INFEASIBLE = "infeasible"  #: certified infeasible (or an end acceleration outside the box)
    FAILED = "failed"  #: the solver stopped without a verified solution or certificate


@dataclass(frozen=True, slots=True)
class AxisBox:
    """Per-axis convex constraints (2.12)-(2.14), (2.17).

    Attributes
    ----------
    acc_min_m_s2, acc_max_m_s2 : float
        Acceleration box, m/s^2, ``acc_min < acc_max``.
    jerk_max_m_s3 : float
        Jerk bound ``|j| <= j_max``, m/s^3, ``> 0``.
    """

    acc_min_m_s2: float
    acc_max_m_s2: float
    jerk_max_m_s3: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.acc_min_m_s2) and math.isfinite(self.acc_max_m_s2)
                and self.acc_min_m_s2 < self.acc_max_m_s2):
            raise ValueError(f"AxisBox needs finite acc_min_m_s2 < acc_max_m_s2, got {self.acc_min_m_s2}, "
                             f"{self.acc_max_m_s2} m/s^2")
        if not (math.isfinite(self.jerk_max_m_s3) and self.jerk_max_m_s3 > 0.0):
            raise ValueError(f"AxisBox.jerk_max_m_s3 must be > 0 m/s^3, got {self.jerk_max_m_s3}")


def equal_split_acceleration(f_max_m_s2: float, gravity_m_s2: float = GRAVITY_M_S2) -> float:
    """``A`` with ``2 A^2 + (A + g)^2 = f_max^2``: the upper thrust limit divided equally among the axes.

    From (2.15) with all ``x_ddot_max`` equal ([P2] §4.1); 7.3105 m/s^2 for ``f_max = 20`` (2.33).
    """
    g = float(gravity_m_s2)
    disc = 3.0 * f_max_m_s2 * f_max_m_s2 - 2.0 * g * g
    if not f_max_m_s2 > g:
        raise ValueError(f"f_max_m_s2 ({f_max_m_s2}) must exceed gravity ({g}) m/s^2")
    return (-g + math.sqrt(disc)) / 3.0


def conservative_boxes(
    limits: InputLimits,
    *,
    acc_max_x: float | None = None,
    acc_max_y: float | None = None,
    acc_z: tuple[float, float] | None = None,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> tuple[AxisBox, AxisBox, AxisBox]:
    """Boxes (2.12)-(2.17) for the x, y, z axes (z up).

    With no keyword the upper thrust limit is split equally (2.33): x, y in ``[-A, A]``, z in
    ``[f_min - g, A]``. Otherwise ``acc_z = (lo, hi)`` fixes the z box (``lo >= f_min - g``) and the x or y
    bound left as None is the largest one (2.15) allows. The jerk bound is (2.17) with the thrust floor
    ``f_lo = g + lo`` that the z box guarantees.

    Examples
    --------
    The thesis' tightened 4 m move ([P2] §4.3): y and z within +/-1 m/s^2 give x +/-16.80 m/s^2, a thrust
    floor of 8.81 m/s^2 and j_max 127.16 m/s^3:

    >>> bx, by, bz = conservative_boxes(InputLimits(5, 20, 25), acc_max_y=1.0, acc_z=(-1.0, 1.0))
    >>> round(bx.acc_max_m_s2, 2), round(bx.jerk_max_m_s3, 2)
    (16.8, 127.16)
    """
    g = float(gravity_m_s2)
    fmin, fmax, wmax = limits.f_min_m_s2, limits.f_max_m_s2, limits.w_max_rad_s
    if acc_max_x is None and acc_max_y is None and acc_z is None:
        A = equal_split_acceleration(fmax, g)
        ax = ay = A
        lo, hi = fmin - g, A
    else:
        lo, hi = acc_z if acc_z is not None else (fmin - g, equal_split_acceleration(fmax, g))
        if lo < fmin - g - 1e-12 or not lo < hi:
            raise ValueError(f"acc_z = ({lo}, {hi}) must satisfy f_min - g <= lo < hi (2.14)")
        room = fmax * fmax - (hi + g) * (hi + g)
        if acc_max_x is None and acc_max_y is None:
            ax = ay = math.sqrt(max(room, 0.0) / 2.0)
        elif acc_max_x is None:
            ay = float(acc_max_y)  # type: ignore[arg-type]
            ax = math.sqrt(max(room - ay * ay, 0.0))
        elif acc_max_y is None:
            ax = float(acc_max_x)
            ay = math.sqrt(max(room - ax * ax, 0.0))
        else:
            ax, ay = float(acc_max_x), float(acc_max_y)
        if ax * ax + ay * ay + (hi + g) * (hi + g) > fmax * fmax * (1.0 + 1e-12) or ax <= 0.0 or ay <= 0.0:
            raise ValueError(f"boxes x {ax}, y {ay}, z ({lo}, {hi}) violate (2.15) for f_max = {fmax} m/s^2")
    f_lo = g + lo
    if not f_lo > 0.0:
        raise ValueError(f"the z box must keep the thrust positive: g + acc_min_z = {f_lo} m/s^2")
    jmax = f_lo * wmax / math.sqrt(3.0)  # (2.17)
    return (AxisBox(-ax, ax, jmax), AxisBox(-ay, ay, jmax), AxisBox(lo, hi, jmax))


# ----------------------------------------------------------------------------------------------------
# per-axis QP
# ----------------------------------------------------------------------------------------------------


@lru_cache(maxsize=512)
def _structure(n_steps: int) -> tuple[sp.csc_matrix, sp.csc_matrix]:
    """Cost matrix P (upper triangle) and constraint matrix A for horizon N (independent of the data)."""
    import scipy.sparse as sp  # imported at the first solve: a flight that never plans an interception skips it
    N = n_steps
    n = N - 1
    main = np.full(n, 4.0)
    off = np.full(max(n - 1, 0), -2.0)
    P = sp.csc_matrix(sp.diags([main, off], [0, 1], shape=(n, n)))  # 2 * tridiag(2, -1), upper part
    eye = sp.identity(n, format="csc")
    D = sp.diags([np.ones(n), -np.ones(n)], [0, -1], shape=(N, n), format="csc")  # a[k+1] - a[k], k=0..N-1
    vel = sp.csc_matrix(np.ones((1, n)))
    pos = sp.csc_matrix(((N - np.arange(1, N)) / N)[None, :])
    A = sp.vstack([vel, pos, eye, -eye, D, -D], format="csc")
    return P, A


@dataclass(frozen=True, slots=True)
class AxisSolution:
    """Solution of one per-axis QP.

    Attributes
    ----------
    status : QPStatus
    acceleration : ndarray, shape (N+1,)
        Acceleration samples ``x_ddot[k]``, m/s^2 (empty unless SOLVED).
    jerk : ndarray, shape (N,)
        Piecewise-constant jerk ``j[k] = (x_ddot[k+1] - x_ddot[k]) / dt``, m/s^3 (empty unless SOLVED).
    cost : float
        ``sum_k j[k]^2`` (2.25), m^2/s^6 (NaN unless SOLVED).
    iterations : int
        Interior-point iterations (0 when decided without the solver).
    solver_status : str
        Clarabel's status string (or a reason when decided without it).
    """

    status: QPStatus
    acceleration: FArr
    jerk: FArr
    cost: float
    iterations: int
    solver_status: str


def _empty(status: QPStatus, reason: str, iterations: int = 0) -> AxisSolution:
    return AxisSolution(status, np.empty(0), np.empty(0), math.nan, iterations, reason)


def propagate(z0: ArrayLike, jerk: ArrayLike, dt_s: float) -> FArr:
    """States ``z[0..N]`` (shape (N+1, 3)) of the exact ZOH recursion (2.22)-(2.24) for a jerk sequence."""
    z = np.asarray(z0, dtype=np.float64)
    j = np.asarray(jerk, dtype=np.float64)
    out = np.empty((j.size + 1, 3))
    out[0] = z
    dt = dt_s
    for k in range(j.size):
        p, v, a = out[k]
        jk = j[k]
        out[k + 1] = (p + dt * v + 0.5 * dt * dt * a + dt * dt * dt / 6.0 * jk,
                      v + dt * a + 0.5 * dt * dt * jk,
                      a + dt * jk)
    return out


def solve_axis(
    z0: ArrayLike,
    zf: ArrayLike,
    n_steps: int,
    box: AxisBox,
    *,
    dt_s: float = DEFAULT_DT_S,
) -> AxisSolution:
    """Solve the per-axis interception QP (2.25)-(2.29).

    Parameters
    ----------
    z0, zf : array_like, shape (3,)
        Initial and end ``(position m, velocity m/s, acceleration m/s^2)`` of the axis.
    n_steps : int
        Horizon ``N >= 1`` (``T = N dt``).
    box : AxisBox
    dt_s : float
        Time step, s.

    Returns
    -------
    AxisSolution
    """
    p0, v0, a0 = (float(x) for x in np.asarray(z0, dtype=np.float64))
    pf, vf, af = (float(x) for x in np.asarray(zf, dtype=np.float64))
    N = int(n_steps)
    if N < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    dt = float(dt_s)
    lo, hi, jm = box.acc_min_m_s2, box.acc_max_m_s2, box.jerk_max_m_s3
    if not (lo <= a0 <= hi and lo <= af <= hi):
        return _empty(QPStatus.INFEASIBLE, "end acceleration outside the box")
    if N == 1:
        j = np.array([(af - a0) / dt])
        z = propagate((p0, v0, a0), j, dt)[-1]
        ok = abs(j[0]) <= jm and np.allclose(z, (pf, vf, af), rtol=0.0, atol=VERIFY_TOLERANCE)
        if not ok:
            return _empty(QPStatus.INFEASIBLE, "one step cannot reach the end state")
        return AxisSolution(QPStatus.SOLVED, np.array([a0, af]), j, float(j[0] ** 2), 0, "single step")
    n = N - 1
    P, A = _structure(N)
    q = np.zeros(n)
    q[0] -= 2.0 * a0
    q[-1] -= 2.0 * af
    c0 = (1.0 + 3.0 * (N - 1) + 3.0 * (N - 1) ** 2) / 6.0
    b_vel = (vf - v0) / dt - 0.5 * (a0 + af)
    b_pos = ((pf - p0 - N * dt * v0 - 0.5 * (N * dt) ** 2 * a0) / (dt * dt) + c0 * a0 - af / 6.0) / N
    ahi = hi - BOX_MARGIN
    alo = lo + BOX_MARGIN
    jd = jm * dt - BOX_MARGIN
    b_up = np.full(N, jd)
    b_up[0] += a0
    b_up[-1] -= af
    b_dn = np.full(N, jd)
    b_dn[0] -= a0
    b_dn[-1] += af
    b = np.concatenate(([b_vel, b_pos], np.full(n, ahi), np.full(n, -alo), b_up, b_dn))
    import clarabel  # with scipy.sparse (`_structure`): imported at the first solve

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(P, q, A, b, [clarabel.ZeroConeT(2), clarabel.NonnegativeConeT(4 * n + 2)],
                                    settings)
    sol = solver.solve()
    code = sol.status
    status = str(code).rsplit(".", 1)[-1]
    iters = int(sol.iterations)
    if code in (clarabel.SolverStatus.PrimalInfeasible, clarabel.SolverStatus.AlmostPrimalInfeasible):
        return _empty(QPStatus.INFEASIBLE, status, iters)
    if code not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        return _empty(QPStatus.FAILED, status, iters)
    acc = np.concatenate(([a0], np.asarray(sol.x, dtype=np.float64), [af]))
    jerk = np.diff(acc) / dt
    end = propagate((p0, v0, a0), jerk, dt)[-1]
    scale = 1.0 + max(abs(pf), abs(vf), abs(af))
    ok = (
        np.all(acc >= lo - VERIFY_TOLERANCE) and np.all(acc <= hi + VERIFY_TOLERANCE)
        and np.all(np.abs(jerk) <= jm * (1.0 + VERIFY_TOLERANCE))
        and np.allclose(end, (pf, vf, af), rtol=0.0, atol=VERIFY_TOLERANCE * scale)
    )
    if not ok:
        return _empty(QPStatus.FAILED, f"{status}, verification failed", iters)
    return AxisSolution(QPStatus.SOLVED, acc, jerk, float(np.dot(jerk, jerk)), iters, status)


# ----------------------------------------------------------------------------------------------------
# 3-D interception
# ----------------------------------------------------------------------------------------------------


class InterceptionTrajectory(Trajectory):
    """Piecewise-constant-jerk trajectory from the three per-axis QP solutions (exact ZOH in between).

    Parameters
    ----------
    z0 : ndarray, shape (3, 3)
        Rows x, y, z; columns position, velocity, acceleration at ``t = 0``.
    jerk : ndarray, shape (N, 3)
        Jerk per stage and axis, m/s^3.
    dt_s : float
    gravity : array_like, shape (3,)
    """

    def __init__(self, z0: ArrayLike, jerk: ArrayLike, dt_s: float, gravity: ArrayLike) -> None:
        z0a = np.asarray(z0, dtype=np.float64)
        self._jerk = np.asarray(jerk, dtype=np.float64)
        self._dt = float(dt_s)
        self._N = self._jerk.shape[0]
        self._states = np.stack([propagate(z0a[k], self._jerk[:, k], self._dt) for k in range(3)], axis=2)
        self.gravity = np.asarray(gravity, dtype=np.float64)

    @property
    def duration_s(self) -> float:
        return self._N * self._dt

    @property
    def n_steps(self) -> int:
        """Horizon ``N``."""
        return self._N

    @property
    def stage_jerk(self) -> FArr:
        """Jerk per stage, shape (N, 3), m/s^3."""
        return self._jerk.copy()

    @property
    def stage_states(self) -> FArr:
        """``z[k]`` for k = 0..N, shape (N+1, 3 quantities (p, v, a), 3 axes)."""
        return self._states.copy()

    def _locate(self, t_s: ArrayLike) -> tuple[NDArray[np.intp], FArr]:
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.duration_s)
        k = np.clip(np.floor(t / self._dt).astype(np.intp), 0, self._N - 1)
        return k, t - k * self._dt

    def sample(self, t_s: ArrayLike) -> tuple[FArr, FArr, FArr]:
        k, tau = self._locate(t_s)
        z = self._states[k]  # (..., 3, 3)
        j = self._jerk[k]
        tt = tau[..., None]
        p, v, a = z[..., 0, :], z[..., 1, :], z[..., 2, :]
        pos = p + tt * v + 0.5 * tt * tt * a + tt * tt * tt / 6.0 * j
        vel = v + tt * a + 0.5 * tt * tt * j
        acc = a + tt * j
        return pos, vel, acc

    def jerk(self, t_s: ArrayLike) -> FArr:
        t = np.asarray(t_s, dtype=np.float64)
        k, _ = self._locate(t)
        inside = ((t >= 0.0) & (t <= self.duration_s))[..., None]
        return np.where(inside, self._jerk[k], 0.0)


@dataclass(frozen=True, slots=True)
class InterceptionResult:
    """Result of a 3-D interception solve.

    Attributes
    ----------
    status : QPStatus
        SOLVED only if all three axes are; otherwise the worst axis status (FAILED before INFEASIBLE).
    n_steps : int
    axes : tuple of 3 AxisSolution (fewer if the search stopped at an infeasible axis)
    trajectory : InterceptionTrajectory or None
    """

    status: QPStatus
    n_steps: int
    axes: tuple[AxisSolution, ...]
    trajectory: InterceptionTrajectory | None

    @property
    def duration_s(self) -> float:
        """``N dt`` of the solved trajectory, s (NaN if not solved)."""
        return self.trajectory.duration_s if self.trajectory is not None else math.nan

    @property
    def cost(self) -> float:
        """``sum`` of the per-axis costs (2.18) discretised, m^2/s^6."""
        return float(sum(a.cost for a in self.axes)) if self.status is QPStatus.SOLVED else math.nan


def _states(p: ArrayLike, v: ArrayLike, a: ArrayLike) -> FArr:
    z = np.stack([np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64),
                  np.asarray(a, dtype=np.float64)], axis=1)
    if z.shape != (3, 3) or not np.all(np.isfinite(z)):
        raise ValueError("positions, velocities and accelerations must be finite arrays of shape (3,)")
    return z


def _solve_axes(z0: FArr, zf: FArr, N: int, boxes: tuple[AxisBox, AxisBox, AxisBox], dt: float,
                order: tuple[int, ...], gravity: FArr) -> InterceptionResult:
    sols: dict[int, AxisSolution] = {}
    for k in order:
        s = solve_axis(z0[k], zf[k], N, boxes[k], dt_s=dt)
        sols[k] = s
        if s.status is not QPStatus.SOLVED:
            return InterceptionResult(s.status, N, tuple(sols[i] for i in sorted(sols)), None)
    traj = InterceptionTrajectory(z0, np.stack([sols[k].jerk for k in range(3)], axis=1), dt, gravity)
    return InterceptionResult(QPStatus.SOLVED, N, (sols[0], sols[1], sols[2]), traj)


def solve_interception(
    p0: ArrayLike, v0: ArrayLike, a0: ArrayLike,
    pf: ArrayLike, vf: ArrayLike, af: ArrayLike,
    duration_s: float,
    boxes: tuple[AxisBox, AxisBox, AxisBox],
    *,
    dt_s: float = DEFAULT_DT_S,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> InterceptionResult:
    """Interception trajectory reaching ``(pf, vf, af)`` at ``duration_s`` (``N = round(T/dt)``, (2.27)).

    Parameters
    ----------
    p0, v0, a0, pf, vf, af : array_like, shape (3,)
        Initial and end states, frame W (z up), m, m/s, m/s^2.
    duration_s : float
        Interception time ``T``, s.
    boxes : tuple of 3 AxisBox
        From :func:`conservative_boxes`.
    dt_s : float
    gravity_m_s2 : float

    Returns
    -------
    InterceptionResult
    """
    N = int(round(float(duration_s) / dt_s))
    if N < 1:
        raise ValueError(f"duration_s {duration_s} gives fewer than one step of {dt_s} s")
    return _solve_axes(_states(p0, v0, a0), _states(pf, vf, af), N, boxes, float(dt_s), (0, 1, 2),
                       np.array([0.0, 0.0, -gravity_m_s2]))


def minimum_duration_interception(
    p0: ArrayLike, v0: ArrayLike, a0: ArrayLike,
    pf: ArrayLike, vf: ArrayLike, af: ArrayLike,
    boxes: tuple[AxisBox, AxisBox, AxisBox],
    *,
    dt_s: float = DEFAULT_DT_S,
    n_min: int = 1,
    n_max: int = MAX_STEPS,
    gravity_m_s2: float = GRAVITY_M_S2,
) -> InterceptionResult:
    """Shortest horizon ``N`` in ``[n_min, n_max]`` for which all three axis QPs are feasible.

    Feasibility of the box-constrained problem need not be monotone in ``N``, so the horizons are scanned
    upwards (as the thesis does when it reports "the fastest end time for which a feasible trajectory is
    found", [P2] §4.3); at each ``N`` the axis that failed last is tried first, so most horizons cost one
    QP. Returns the first solved result, or an INFEASIBLE/FAILED result for ``n_max``.
    """
    z0, zf = _states(p0, v0, a0), _states(pf, vf, af)
    g = np.array([0.0, 0.0, -gravity_m_s2])
    order = [0, 1, 2]
    last: InterceptionResult | None = None
    for N in range(max(1, int(n_min)), int(n_max) + 1):
        res = _solve_axes(z0, zf, N, boxes, float(dt_s), tuple(order), g)
        if res.status is QPStatus.SOLVED:
            return res
        failed = order[len(res.axes) - 1]
        order.remove(failed)
        order.insert(0, failed)
        last = res
    assert last is not None
    return last


# ----------------------------------------------------------------------------------------------------
# guarantee check
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GuaranteeReport:
    """Extrema of the inputs over a fine sampling of a trajectory.

    Attributes
    ----------
    thrust_min_m_s2, thrust_max_m_s2 : float
        Extremes of ``f = ||a - g||`` (2.4).
    rate_max_rad_s : float
        Largest ``||omega||`` with ``omega_3 = 0``, from (2.8): ``||n x j|| / f``.
    n_samples : int
    satisfied : bool
        ``f_min <= f <= f_max`` and ``||omega|| <= w_max`` at every sample, to a relative 1e-9.
    """

    thrust_min_m_s2: float
    thrust_max_m_s2: float
    rate_max_rad_s: float
    n_samples: int
    satisfied: bool


def check_guarantee(trajectory: InterceptionTrajectory, limits: InputLimits, *, substeps: int = 20
                    ) -> GuaranteeReport:
    """Map the trajectory to thrust (2.4) and body rates (2.8) on a fine grid and check the limits.

    Each stage is sampled at ``substeps + 1`` points including both ends, with that stage's jerk (so both
    one-sided jerks at every stage boundary are covered). ``substeps = 20`` at ``dt = 0.02 s`` is 1 ms.
    """
    dt = trajectory._dt
    z = trajectory._states  # (N+1, 3, 3)
    j = trajectory._jerk  # (N, 3)
    tau = np.linspace(0.0, dt, substeps + 1)[None, :, None]
    a = z[:-1, 2, :][:, None, :]
    jj = j[:, None, :]
    acc = a + tau * jj  # (N, S+1, 3)
    u = acc - trajectory.gravity
    f = np.linalg.norm(u, axis=-1)
    w = np.linalg.norm(np.cross(u, np.broadcast_to(jj, u.shape)), axis=-1) / (f * f)
    tol = 1e-9
    ok = bool(np.all(f >= limits.f_min_m_s2 * (1 - tol)) and np.all(f <= limits.f_max_m_s2 * (1 + tol))
              and np.all(w <= limits.w_max_rad_s * (1 + tol)))
    return GuaranteeReport(float(f.min()), float(f.max()), float(w.max()), int(f.size), ok)
