"""Batched [P1] API: generate, cost, input-test and plane-test N primitives at once with numpy.

There is no Python loop per candidate: the recursive input test runs breadth-first over the sections of
all primitives at once (one numpy pass per recursion level), and the position test runs the batched
polynomial kernel. Results agree *exactly* (bit for bit, and verdict for verdict) with the single API of
:mod:`companion.trajectory.motion_primitive` and :mod:`companion.trajectory.feasibility`: both call the
same ``+ - * /`` helpers or mirror each other operation by operation, and numpy float64 arithmetic is IEEE
like Python's float (no fused multiply-add, no reordered sums).

Equivalence of the breadth-first input test with the depth-first recursion: the depth-first test returns
the verdict of the leftmost non-feasible leaf section of the split tree (leaves are disjoint intervals
visited left to right), so the batched test keeps, per primitive, the leftmost non-feasible leaf found so far
and stops splitting sections to the right of it.

Array conventions: per-candidate vectors have shape (N, 3) (frame of the problem, usually W), durations
shape (N,). Inputs broadcast, so one initial state can serve all candidates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.feasibility import (
    DEFAULT_DTAU_S,
    Logic,
    affine_polynomial,
    plane_polynomial_halves,
)
from companion.trajectory.limits import GRAVITY_W, InputLimits
from companion.trajectory.motion_primitive import MotionPrimitive, _coefficients, _deltas, axis_cost, end_values
from companion.trajectory.polynomial import poly5_min_01_batch, poly5_nonnegative_01_batch

__all__ = [
    "PrimitiveBatch",
    "check_affine_batch",
    "check_box_batch",
    "check_input_feasibility_batch",
    "check_plane_batch",
    "generate_batch",
    "plane_minimum_batch",
]

FArr = NDArray[np.float64]

_FEAS, _INDET, _HIGH, _LOW, _SPLIT = 0, 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class PrimitiveBatch:
    """N generated primitives (arrays are read-only views; do not modify).

    Attributes
    ----------
    duration_s : ndarray, shape (N,)
        Durations ``T``, s.
    p0, v0, a0 : ndarray, shape (N, 3)
        Initial position (m), velocity (m/s), acceleration (m/s^2).
    alpha, beta, gamma : ndarray, shape (N, 3)
        Jerk coefficients (1.21), m/s^5, m/s^4, m/s^3.
    gravity : ndarray, shape (N, 3)
        Gravity in each candidate's problem frame, m/s^2.
    end_cases : ndarray of int8, shape (N, 3)
        :class:`~companion.trajectory.motion_primitive.EndCase` per axis.
    pf, vf, af : ndarray, shape (N, 3)
        The specified end components, NaN where free (the plane test's exact end state).
    """

    duration_s: FArr
    p0: FArr
    v0: FArr
    a0: FArr
    alpha: FArr
    beta: FArr
    gamma: FArr
    gravity: FArr
    end_cases: NDArray[np.int8]
    pf: FArr
    vf: FArr
    af: FArr

    def __len__(self) -> int:
        return int(self.duration_s.shape[0])

    @property
    def axis_cost(self) -> FArr:
        """Per-axis cost (1.26), m^2/s^6, shape (N, 3)."""
        return axis_cost(self.duration_s[:, None], self.alpha, self.beta, self.gamma)

    @property
    def cost(self) -> FArr:
        """Total cost ``J_Sigma`` (1.16), m^2/s^6, shape (N,)."""
        c = self.axis_cost
        return c[:, 0] + c[:, 1] + c[:, 2]

    def primitive(self, i: int) -> MotionPrimitive:
        """Candidate ``i`` as a :class:`MotionPrimitive` (same floats)."""
        def t3(a: FArr) -> tuple[float, float, float]:
            x, y, z = a[i].tolist()
            return (x, y, z)

        def g3(a: FArr) -> tuple[float | None, float | None, float | None]:
            x, y, z = (None if v != v else v for v in a[i].tolist())
            return (x, y, z)

        c = self.end_cases[i].tolist()
        return MotionPrimitive(float(self.duration_s[i]), t3(self.p0), t3(self.v0), t3(self.a0),
                               t3(self.alpha), t3(self.beta), t3(self.gamma), t3(self.gravity),
                               (c[0], c[1], c[2]), (g3(self.pf), g3(self.vf), g3(self.af)))

    def take(self, index: ArrayLike) -> PrimitiveBatch:
        """The sub-batch ``index`` (integer or boolean index array)."""
        ix = np.asarray(index)
        return PrimitiveBatch(*(np.ascontiguousarray(getattr(self, f)[ix]) for f in _FIELDS))

    def acceleration(self, t_s: ArrayLike) -> FArr:
        """Acceleration at per-candidate times ``t_s`` (shape (N,) or broadcastable), shape (N, 3)."""
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), self.duration_s.shape)[:, None]
        return ((self.alpha / 6.0 * t + 0.5 * self.beta) * t + self.gamma) * t + self.a0

    def velocity(self, t_s: ArrayLike) -> FArr:
        """Velocity at per-candidate times, shape (N, 3)."""
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), self.duration_s.shape)[:, None]
        al, be, ga = self.alpha, self.beta, self.gamma
        return (((al / 24.0 * t + be / 6.0) * t + 0.5 * ga) * t + self.a0) * t + self.v0

    def position(self, t_s: ArrayLike) -> FArr:
        """Position at per-candidate times, shape (N, 3)."""
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), self.duration_s.shape)[:, None]
        al, be, ga = self.alpha, self.beta, self.gamma
        a0, v0, p0 = self.a0, self.v0, self.p0
        return ((((al / 120.0 * t + be / 24.0) * t + ga / 6.0) * t + 0.5 * a0) * t + v0) * t + p0


_FIELDS = ("duration_s", "p0", "v0", "a0", "alpha", "beta", "gamma", "gravity", "end_cases", "pf", "vf", "af")


def _as_n3(x: ArrayLike | None, n: int, name: str, allow_nan: bool) -> FArr:
    if x is None:
        return np.full((n, 3), np.nan)
    arr = np.asarray(x, dtype=np.float64)
    try:
        arr = np.broadcast_to(arr, (n, 3))
    except ValueError as exc:
        raise ValueError(f"{name} must broadcast to shape ({n}, 3), got {arr.shape}") from exc
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        raise ValueError(f"{name} must be finite{' or NaN (free)' if allow_nan else ''}")
    return arr


def generate_batch(
    p0: ArrayLike,
    v0: ArrayLike,
    a0: ArrayLike,
    duration_s: ArrayLike,
    *,
    pf: ArrayLike | None = None,
    vf: ArrayLike | None = None,
    af: ArrayLike | None = None,
    gravity: ArrayLike = GRAVITY_W,
) -> PrimitiveBatch:
    """Generate N primitives at once (batched :func:`~companion.trajectory.generate_primitive`).

    Parameters
    ----------
    p0, v0, a0 : array_like, broadcastable to (N, 3)
        Initial position, velocity, acceleration (m, m/s, m/s^2).
    duration_s : array_like, shape (N,)
        Durations, s, all ``> 0``. N is taken from here.
    pf, vf, af : array_like broadcastable to (N, 3), or None
        End components; NaN marks a free component, None leaves all free (1.7).
    gravity : array_like, broadcastable to (N, 3)
        Gravity per candidate, m/s^2.

    Returns
    -------
    PrimitiveBatch
    """
    T = np.ascontiguousarray(np.atleast_1d(np.asarray(duration_s, dtype=np.float64)))
    if T.ndim != 1:
        raise ValueError(f"duration_s must have shape (N,), got {T.shape}")
    if not np.all(np.isfinite(T) & (T > 0.0)):
        raise ValueError("duration_s must be finite and > 0 s")
    n = T.shape[0]
    P0 = np.ascontiguousarray(_as_n3(p0, n, "p0", False))
    V0 = np.ascontiguousarray(_as_n3(v0, n, "v0", False))
    A0 = np.ascontiguousarray(_as_n3(a0, n, "a0", False))
    G = np.ascontiguousarray(_as_n3(gravity, n, "gravity", False))
    PF = _as_n3(pf, n, "pf", True)
    VF = _as_n3(vf, n, "vf", True)
    AF = _as_n3(af, n, "af", True)
    cases = (4 * ~np.isnan(PF) + 2 * ~np.isnan(VF) + 1 * ~np.isnan(AF)).astype(np.int8)
    alpha = np.zeros((n, 3))
    beta = np.zeros((n, 3))
    gamma = np.zeros((n, 3))
    Tk = np.broadcast_to(T[:, None], (n, 3))
    for case in range(1, 8):
        mask = cases == case
        if not mask.any():
            continue
        t = Tk[mask]
        t2 = t * t
        t3 = t2 * t
        t4 = t3 * t
        t5 = t4 * t
        dp, dv, da = _deltas(t, t2, P0[mask], V0[mask], A0[mask], PF[mask], VF[mask], AF[mask])
        al, be, ga = _coefficients(case, t, t2, t3, t4, t5, dp, dv, da)
        alpha[mask] = al
        beta[mask] = be
        gamma[mask] = ga
    return PrimitiveBatch(T, P0, V0, A0, alpha, beta, gamma, G, cases, np.ascontiguousarray(PF),
                          np.ascontiguousarray(VF), np.ascontiguousarray(AF))


# ----------------------------------------------------------------------------------------------------
# input feasibility, breadth first
# ----------------------------------------------------------------------------------------------------


def _stationary_times_batch(h2: FArr, h1: FArr, h0: FArr) -> tuple[FArr, FArr]:
    """Batched :func:`companion.trajectory.feasibility.stationary_times`."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lin = (h2 == 0.0) & (h1 != 0.0)
        disc = h1 * h1 - 4.0 * h2 * h0
        real = (h2 != 0.0) & (disc >= 0.0)
        sq = np.sqrt(np.where(real, disc, 0.0))
        q = -0.5 * (h1 + np.copysign(sq, h1))
        r1q = q / h2
        r2q = np.where(q != 0.0, h0 / q, r1q)
        r1 = np.where(real, r1q, np.where(lin, -h0 / h1, np.nan))
        r2 = np.where(real, r2q, np.nan)
    return r1, r2


class _BatchAxisData:
    __slots__ = ("c3", "c2", "c1", "c0", "h2", "h1", "h0", "r1", "r2", "tv")

    def __init__(self, b: PrimitiveBatch) -> None:
        self.c3 = b.alpha / 6.0
        self.c2 = 0.5 * b.beta
        self.c1 = b.gamma
        self.c0 = b.a0 - b.gravity
        self.h2 = 0.5 * b.alpha
        self.h1 = b.beta
        self.h0 = b.gamma
        self.r1, self.r2 = _stationary_times_batch(self.h2, self.h1, self.h0)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.tv = np.where(b.alpha != 0.0, -b.beta / b.alpha, np.nan)


def _extrema_batch(d: _BatchAxisData, idx: NDArray[np.intp], t1: FArr, t2: FArr
                   ) -> tuple[FArr, FArr, FArr, FArr, FArr]:
    c3, c2, c1, c0 = d.c3[idx], d.c2[idx], d.c1[idx], d.c0[idx]
    a = t1[:, None]
    b = t2[:, None]
    ua = ((c3 * a + c2) * a + c1) * a + c0
    ub = ((c3 * b + c2) * b + c1) * b + c0
    f1 = ua[:, 0] * ua[:, 0] + ua[:, 1] * ua[:, 1] + ua[:, 2] * ua[:, 2]
    f2 = ub[:, 0] * ub[:, 0] + ub[:, 1] * ub[:, 1] + ub[:, 2] * ub[:, 2]
    gt = ua > ub
    hi = np.where(gt, ua, ub)
    lo = np.where(gt, ub, ua)
    for r in (d.r1[idx], d.r2[idx]):
        inside = (a < r) & (r < b)
        ur = ((c3 * r + c2) * r + c1) * r + c0
        hi = np.where(inside & (ur > hi), ur, hi)
        lo = np.where(inside & (ur < lo), ur, lo)
    hi2 = hi * hi
    lo2 = lo * lo
    big = hi2 > lo2
    M = np.where(big, hi2, lo2)  # (1.33)
    m = np.where((lo > 0.0) | (hi < 0.0), np.where(big, lo2, hi2), 0.0)  # (1.34)
    h2, h1, h0 = d.h2[idx], d.h1[idx], d.h0[idx]
    ja = (h2 * a + h1) * a + h0
    jb = (h2 * b + h1) * b + h0
    ja = ja * ja
    jb = jb * jb
    jm = np.where(ja > jb, ja, jb)
    tv = d.tv[idx]
    inside = (a < tv) & (tv < b)
    jv = (h2 * tv + h1) * tv + h0
    jv = jv * jv
    jm = np.where(inside & (jv > jm), jv, jm)
    return M, m, jm, f1, f2


def _verdicts(d: _BatchAxisData, idx: NDArray[np.intp], t1: FArr, t2: FArr, fmin2: float, fmax2: float,
              wmax2: float, dtau: float, logic: Logic) -> NDArray[np.int8]:
    with np.errstate(invalid="ignore", over="ignore"):
        M, m, J, f1, f2 = _extrema_batch(d, idx, t1, t2)
    sM = M[:, 0] + M[:, 1] + M[:, 2]
    sm = m[:, 0] + m[:, 1] + m[:, 2]
    sJ = J[:, 0] + J[:, 1] + J[:, 2]
    m_high = (M[:, 0] > fmax2) | (M[:, 1] > fmax2) | (M[:, 2] > fmax2)  # (1.35)
    rate_ok = (sm > 0.0) & (sJ <= wmax2 * sm)  # (1.40)
    if logic == "code":
        conds = [
            t2 - t1 < dtau,
            (f1 > fmax2) | (f2 > fmax2),
            (f1 < fmin2) | (f2 < fmin2),
            m_high,
            sM < fmin2,
            sm > fmax2,
            (sm < fmin2) | (sM > fmax2) | ~rate_ok,
        ]
        choices = [_INDET, _HIGH, _LOW, _HIGH, _LOW, _HIGH, _SPLIT]
        return np.select(conds, choices, _FEAS).astype(np.int8)
    tm = (t1 + t2) * 0.5
    conds = [m_high, (sM <= fmax2) & (sm >= fmin2) & rate_ok, tm - t1 < dtau]
    return np.select(conds, [_HIGH, _FEAS, _INDET], _SPLIT).astype(np.int8)


def check_input_feasibility_batch(
    batch: PrimitiveBatch,
    limits: InputLimits,
    *,
    dtau_s: float = DEFAULT_DTAU_S,
    logic: Logic = "code",
    exhaustive: bool = False,
) -> NDArray[np.int8]:
    """Batched :func:`~companion.trajectory.check_input_feasibility`.

    Returns
    -------
    ndarray of int8, shape (N,)
        :class:`~companion.trajectory.InputFeasibility` values (0 feasible, 1 indeterminable, 2 thrust
        too high, 3 thrust too low), identical to the single test's verdicts.
    """
    if not dtau_s > 0.0:
        raise ValueError(f"dtau_s must be > 0 s, got {dtau_s}")
    if logic not in ("code", "thesis"):
        raise ValueError(f"logic must be 'code' or 'thesis', got {logic!r}")
    n = len(batch)
    d = _BatchAxisData(batch)
    fmin2 = limits.f_min_m_s2 * limits.f_min_m_s2
    fmax2 = limits.f_max_m_s2 * limits.f_max_m_s2
    wmax2 = limits.w_max_rad_s * limits.w_max_rad_s
    dtau = float(dtau_s)
    best_t1 = np.full(n, np.inf)
    best_v = np.zeros(n, dtype=np.int8)
    any_indet = np.zeros(n, dtype=bool)
    idx = np.arange(n)
    t1 = np.zeros(n)
    t2 = batch.duration_s.copy()
    while idx.size:
        v = _verdicts(d, idx, t1, t2, fmin2, fmax2, wmax2, dtau, logic)
        if logic == "code":
            # a split whose two halves are both shorter than dtau ends in two indeterminable leaves (the
            # halves are tested for length first): record the left one here instead of making both
            tm = (t1 + t2) * 0.5
            v = np.where((v == _SPLIT) & (tm - t1 < dtau) & (t2 - tm < dtau), np.int8(_INDET), v)
        if exhaustive:
            any_indet[idx[v == _INDET]] = True
            term = (v == _HIGH) | (v == _LOW)
        else:
            term = (v != _FEAS) & (v != _SPLIT)
        if term.any():
            ti, tt, tv = idx[term], t1[term], v[term]
            order = np.lexsort((tt, ti))
            ti, tt, tv = ti[order], tt[order], tv[order]
            first = np.ones(ti.size, dtype=bool)
            first[1:] = ti[1:] != ti[:-1]
            ti, tt, tv = ti[first], tt[first], tv[first]
            better = tt < best_t1[ti]
            best_t1[ti[better]] = tt[better]
            best_v[ti[better]] = tv[better]
        sp = v == _SPLIT
        si, s1, s2 = idx[sp], t1[sp], t2[sp]
        keep = s1 < best_t1[si]
        si, s1, s2 = si[keep], s1[keep], s2[keep]
        tm = (s1 + s2) * 0.5  # (1.41), (1.42)
        idx = np.concatenate((si, si))
        t1 = np.concatenate((s1, tm))
        t2 = np.concatenate((tm, s2))
    found = np.isfinite(best_t1)
    out = np.where(found, best_v, np.int8(_FEAS)).astype(np.int8)
    if exhaustive:
        out = np.where(~found & any_indet, np.int8(_INDET), out).astype(np.int8)
    return out


# ----------------------------------------------------------------------------------------------------
# position tests
# ----------------------------------------------------------------------------------------------------


def _cols(a: FArr) -> tuple[Any, Any, Any]:
    return (a[:, 0], a[:, 1], a[:, 2])


def _plane_halves_matrix(b: PrimitiveBatch, point: ArrayLike, normal: ArrayLike) -> tuple[FArr, FArr]:
    """Batched twin of the scalar plane halves: two (N, 6) coefficient matrices (first, second half)."""
    n = len(b)
    P = _as_n3(point, n, "point", False)
    N = _as_n3(normal, n, "normal", False)
    if np.any(np.all(N == 0.0, axis=1)):
        raise ValueError("normal must be non-zero")
    T = b.duration_s[:, None]
    pe, ve, ae = end_values(T, b.p0, b.v0, b.a0, b.alpha, b.beta, b.gamma)
    pT = np.where(np.isnan(b.pf), pe, b.pf)
    vT = np.where(np.isnan(b.vf), ve, b.vf)
    aT = np.where(np.isnan(b.af), ae, b.af)
    first, second = plane_polynomial_halves(
        b.duration_s, _cols(b.p0), _cols(b.v0), _cols(b.a0), _cols(b.alpha), _cols(b.beta), _cols(b.gamma),
        _cols(pT), _cols(vT), _cols(aT), _cols(P), _cols(N))
    return np.stack(np.broadcast_arrays(*first), axis=1), np.stack(np.broadcast_arrays(*second), axis=1)


def check_plane_batch(batch: PrimitiveBatch, point: ArrayLike, normal: ArrayLike) -> NDArray[np.bool_]:
    """Batched :func:`~companion.trajectory.check_plane`; ``point``, ``normal`` broadcast to (N, 3).

    Returns
    -------
    ndarray of bool, shape (N,)
        True where ``n . (x(t) - P) >= 0`` on all of ``[0, T]``.
    """
    first, second = _plane_halves_matrix(batch, point, normal)
    ok = poly5_nonnegative_01_batch(first)
    sel = np.flatnonzero(ok)
    if sel.size:
        ok[sel] = poly5_nonnegative_01_batch(second[sel])
    return ok


def plane_minimum_batch(batch: PrimitiveBatch, point: ArrayLike, normal: ArrayLike) -> tuple[FArr, FArr]:
    """Batched :func:`~companion.trajectory.plane_minimum`: (minimum, time of it), shape (N,) each."""
    first, second = _plane_halves_matrix(batch, point, normal)
    v1, u1 = poly5_min_01_batch(first)
    v2, u2 = poly5_min_01_batch(second)
    T = batch.duration_s
    h = 0.5 * T
    second_better = v2 < v1
    return np.where(second_better, v2, v1), np.where(second_better, T - u2 * h, u1 * h)


def check_box_batch(batch: PrimitiveBatch, lower: ArrayLike, upper: ArrayLike) -> NDArray[np.bool_]:
    """Batched :func:`~companion.trajectory.check_box`; ``lower``, ``upper`` broadcast to (N, 3)."""
    n = len(batch)
    lo = _as_n3(lower, n, "lower", False)
    hi = _as_n3(upper, n, "upper", False)
    ok = np.ones(n, dtype=bool)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        for point, normal in ((lo, e), (hi, -e)):
            sel = np.flatnonzero(ok)
            if sel.size == 0:
                return ok
            ok[sel] = check_plane_batch(batch.take(sel), point[sel], normal)
    return ok


def check_affine_batch(
    batch: PrimitiveBatch,
    bound: ArrayLike,
    *,
    position_weights: ArrayLike = (0.0, 0.0, 0.0),
    velocity_weights: ArrayLike = (0.0, 0.0, 0.0),
    acceleration_weights: ArrayLike = (0.0, 0.0, 0.0),
) -> NDArray[np.bool_]:
    """Batched :func:`~companion.trajectory.check_affine` (``a^T sigma <= b``); weights broadcast (N, 3)."""
    b = batch
    n = len(b)
    bnd = np.broadcast_to(np.asarray(bound, dtype=np.float64), (n,))
    d = affine_polynomial(b.duration_s, _cols(b.p0), _cols(b.v0), _cols(b.a0), _cols(b.alpha), _cols(b.beta),
                          _cols(b.gamma), _cols(_as_n3(position_weights, n, "position_weights", False)),
                          _cols(_as_n3(velocity_weights, n, "velocity_weights", False)),
                          _cols(_as_n3(acceleration_weights, n, "acceleration_weights", False)), bnd)
    return poly5_nonnegative_01_batch(np.stack(np.broadcast_arrays(*d), axis=1))
