"""[P1] feasibility tests of a generated primitive: the recursive input test and the affine position test.

Input test ([P1] §4.1)
    On a section ``I = [t1, t2]`` the per-axis extrema of ``u_k = x_ddot_k - g_k`` (a cubic; its stationary
    points are the roots of the jerk, a quadratic) give ``M_k = max_I u_k^2`` (1.33) and ``m_k = min_I u_k^2``
    (1.34). With ``sum_k M_k`` and ``sum_k m_k`` bounding ``f^2`` (1.31)-(1.32) and
    ``wbar^2 = sum_k max_I j_k^2 / sum_k m_k`` bounding ``omega_1^2 + omega_2^2`` (1.40), a section is
    provably thrust-infeasible, provably feasible, or split in two (1.41)-(1.42), first half first.

    ``logic="code"`` (default) adds the published code's extra sufficient infeasibility checks (exact thrust
    at the section ends, and the whole bound interval outside ``[f_min, f_max]``) and tests the minimum
    section length ``dtau`` on entry; it reproduces the thesis' Sec. 8 statistics (91.6 / 6.4 / 2.0 %) with
    ``dtau = 0.02 s``. ``logic="thesis"`` is the text-only variant (91.7 / 5.0 / 3.3 %). The thrust tests
    compare squares (the extraction lost them; docs/trajectory.md). The rate test can never prove infeasibility.

    The depth-first recursion reports the *first* non-feasible section, so an indeterminable first half
    hides an infeasible second half (as in the thesis). ``exhaustive=True`` visits every section and reports
    a provable infeasibility wherever it is. Safety-critical callers must treat INDETERMINABLE as infeasible
    (:attr:`InputFeasibility.is_feasible` is the only "go").

Position test ([P1] Sec. 4.2)
    ``a^T sigma(t)`` is a polynomial of degree <= 5; its exact minimum over ``[0, T]`` comes from
    :mod:`companion.trajectory.polynomial`. A plane ``(point P, normal n)`` is satisfied when
    ``n . (x(t) - P) >= 0`` for all ``t`` in ``[0, T]``; *touching counts as satisfied* (the non-strict
    (1.8); the published code rejects touching). The normal need not be unit length. The two halves of
    ``[0, T]`` are tested separately, each expanded about its own end state (the known start and the
    specified end), so touching at ``t = 0`` or ``t = T`` is exact rather than the sign of a rounded sum.

References
----------
.. [P1] §4.1–§4.2; Fig. 1.3 caption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

from numpy.typing import ArrayLike

from companion.trajectory.limits import InputLimits
from companion.trajectory.motion_primitive import MotionPrimitive, Vec3, _floats3, _vec3, end_values
from companion.trajectory.polynomial import poly5_min_01, poly5_nonnegative_01

__all__ = [
    "DEFAULT_DTAU_S",
    "InputFeasibility",
    "SectionBounds",
    "check_affine",
    "check_box",
    "check_input_feasibility",
    "check_plane",
    "plane_minimum",
    "plane_polynomial_halves",
    "primitive_end_state",
    "section_bounds",
]

#: Default minimum section length of the recursive input test, s. The thesis leaves it open; the published
#: demos use 0.02 s, which reproduces the Sec. 8 statistics ([P1] §4.1, docs/trajectory.md).
DEFAULT_DTAU_S = 0.02

Logic = Literal["code", "thesis"]

# section verdict codes (internal): the InputFeasibility values plus SPLIT
_FEAS, _INDET, _HIGH, _LOW, _SPLIT = 0, 1, 2, 3, 4


class InputFeasibility(IntEnum):
    """Outcome of the recursive input test ([P1] §4.1)."""

    FEASIBLE = 0  #: provably feasible: thrust and body rates within limits on all of [0, T]
    INDETERMINABLE = 1  #: the sufficient tests decided nothing down to sections of length dtau
    INFEASIBLE_THRUST_HIGH = 2  #: provably exceeds f_max somewhere
    INFEASIBLE_THRUST_LOW = 3  #: provably falls below f_min somewhere

    @property
    def is_feasible(self) -> bool:
        """True only for FEASIBLE; callers treat INDETERMINABLE as infeasible."""
        return self is InputFeasibility.FEASIBLE

    @property
    def is_infeasible(self) -> bool:
        """True for a *proven* infeasibility (thrust high or low)."""
        return self >= InputFeasibility.INFEASIBLE_THRUST_HIGH


_VERDICTS: tuple[InputFeasibility, ...] = tuple(InputFeasibility(i) for i in range(4))


@dataclass(frozen=True, slots=True)
class SectionBounds:
    """Bounds of one section ``[t1, t2]`` (1.31)-(1.34), (1.40); all in squared units.

    Attributes
    ----------
    max_u_sq : tuple of 3 floats
        ``M_k = max_I (x_ddot_k - g_k)^2`` (1.33), m^2/s^4.
    min_u_sq : tuple of 3 floats
        ``m_k = min_I (x_ddot_k - g_k)^2`` (1.34), m^2/s^4.
    max_jerk_sq : tuple of 3 floats
        ``max_I j_k^2``, m^2/s^6.
    """

    max_u_sq: tuple[float, float, float]
    min_u_sq: tuple[float, float, float]
    max_jerk_sq: tuple[float, float, float]

    @property
    def thrust_sq_upper(self) -> float:
        """``sum_k M_k >= max_I f^2`` (1.31), m^2/s^4."""
        return self.max_u_sq[0] + self.max_u_sq[1] + self.max_u_sq[2]

    @property
    def thrust_sq_lower(self) -> float:
        """``sum_k m_k <= min_I f^2`` (1.32), m^2/s^4."""
        return self.min_u_sq[0] + self.min_u_sq[1] + self.min_u_sq[2]

    @property
    def rate_sq_upper(self) -> float:
        """``wbar^2`` of (1.40), rad^2/s^2 (infinite when ``sum_k m_k = 0``)."""
        lower = self.thrust_sq_lower
        num = self.max_jerk_sq[0] + self.max_jerk_sq[1] + self.max_jerk_sq[2]
        return num / lower if lower > 0.0 else math.inf


class _AxisData:
    """Per-primitive data of the input test: polynomial coefficients and stationary times, per axis."""

    __slots__ = ("u", "j", "r1", "r2", "tv")

    def __init__(self, prim: MotionPrimitive) -> None:
        al, be, ga, a0, g = prim._alpha, prim._beta, prim._gamma, prim._a0, prim._g
        # u_k(t) = ((c3 t + c2) t + c1) t + c0, j_k(t) = (h2 t + h1) t + h0
        self.u = tuple((al[k] / 6.0, 0.5 * be[k], ga[k], a0[k] - g[k]) for k in range(3))
        self.j = tuple((0.5 * al[k], be[k], ga[k]) for k in range(3))
        r1: list[float] = []
        r2: list[float] = []
        tv: list[float] = []
        for k in range(3):
            a, b = al[k], be[k]
            s1, s2 = stationary_times(0.5 * a, b, ga[k])
            r1.append(s1)
            r2.append(s2)
            tv.append(-b / a if a != 0.0 else math.nan)
        self.r1 = tuple(r1)
        self.r2 = tuple(r2)
        self.tv = tuple(tv)


def stationary_times(h2: float, h1: float, h0: float) -> tuple[float, float]:
    """Real roots of the jerk ``h2 t^2 + h1 t + h0`` (stationary points of the acceleration), NaN if absent.

    The stable form of the quadratic formula is used (no cancellation for small ``h2``); ``h2 = 0`` falls
    through to the linear root and ``h2 = h1 = 0`` to none ([P1] §4.1).
    """
    if h2 == 0.0:
        if h1 == 0.0:
            return math.nan, math.nan
        return -h0 / h1, math.nan
    disc = h1 * h1 - 4.0 * h2 * h0
    if disc < 0.0:
        return math.nan, math.nan
    sq = math.sqrt(disc)
    q = -0.5 * (h1 + math.copysign(sq, h1))
    r1 = q / h2
    r2 = h0 / q if q != 0.0 else r1
    return r1, r2


def _extrema(d: _AxisData, t1: float, t2: float
             ) -> tuple[list[float], list[float], list[float], float, float]:
    """Per-axis M_k, m_k, max j_k^2 on [t1, t2] and the exact f^2 at t1 and t2."""
    M: list[float] = [0.0, 0.0, 0.0]
    m: list[float] = [0.0, 0.0, 0.0]
    J: list[float] = [0.0, 0.0, 0.0]
    f1 = 0.0
    f2 = 0.0
    for k in range(3):
        c3, c2, c1, c0 = d.u[k]
        ua = ((c3 * t1 + c2) * t1 + c1) * t1 + c0
        ub = ((c3 * t2 + c2) * t2 + c1) * t2 + c0
        f1 += ua * ua
        f2 += ub * ub
        if ua > ub:
            hi, lo = ua, ub
        else:
            hi, lo = ub, ua
        r = d.r1[k]
        if t1 < r < t2:
            ur = ((c3 * r + c2) * r + c1) * r + c0
            if ur > hi:
                hi = ur
            if ur < lo:
                lo = ur
        r = d.r2[k]
        if t1 < r < t2:
            ur = ((c3 * r + c2) * r + c1) * r + c0
            if ur > hi:
                hi = ur
            if ur < lo:
                lo = ur
        hi2 = hi * hi
        lo2 = lo * lo
        if hi2 > lo2:  # (1.33), (1.34)
            M[k] = hi2
            mk = lo2
        else:
            M[k] = lo2
            mk = hi2
        m[k] = mk if (lo > 0.0 or hi < 0.0) else 0.0
        h2, h1, h0 = d.j[k]
        ja = (h2 * t1 + h1) * t1 + h0
        jb = (h2 * t2 + h1) * t2 + h0
        ja *= ja
        jb *= jb
        jm = ja if ja > jb else jb
        tv = d.tv[k]
        if t1 < tv < t2:
            jv = (h2 * tv + h1) * tv + h0
            jv *= jv
            if jv > jm:
                jm = jv
        J[k] = jm
    return M, m, J, f1, f2


def section_bounds(primitive: MotionPrimitive, t1_s: float, t2_s: float) -> SectionBounds:
    """The per-axis bounds (1.33), (1.34) and ``max_I j_k^2`` of the section ``[t1_s, t2_s]``.

    Parameters
    ----------
    primitive : MotionPrimitive
    t1_s, t2_s : float
        Section ends, s, ``t1_s <= t2_s``.
    """
    M, m, J, _, _ = _extrema(_AxisData(primitive), float(t1_s), float(t2_s))
    return SectionBounds((M[0], M[1], M[2]), (m[0], m[1], m[2]), (J[0], J[1], J[2]))


def _section_thesis(d: _AxisData, t1: float, t2: float, fmin2: float, fmax2: float, wmax2: float,
                    dtau: float) -> int:
    """Verdict of one section under the thesis-text logic ([P1] §4.1)."""
    M, m, J, _, _ = _extrema(d, t1, t2)
    if M[0] > fmax2 or M[1] > fmax2 or M[2] > fmax2:  # (1.35)
        return _HIGH
    sM = M[0] + M[1] + M[2]
    sm = m[0] + m[1] + m[2]
    sJ = J[0] + J[1] + J[2]
    if sM <= fmax2 and sm >= fmin2 and sm > 0.0 and sJ <= wmax2 * sm:  # (1.36), (1.37), (1.40)
        return _FEAS
    tm = (t1 + t2) * 0.5  # (1.41)
    if tm - t1 < dtau:
        return _INDET
    return _SPLIT


def _axis_section(ax: tuple[float, ...], t1: float, t2: float, ua: float, ub: float, ja: float, jb: float
                  ) -> tuple[float, float, float]:
    """``(M_k, m_k, max j_k^2)`` on ``[t1, t2]`` from the end values of u_k, j_k (same ops as _extrema)."""
    c3, c2, c1, c0, h2, h1, h0, r1, r2, tv = ax
    if ua > ub:
        hi = ua
        lo = ub
    else:
        hi = ub
        lo = ua
    if t1 < r1 < t2:
        ur = ((c3 * r1 + c2) * r1 + c1) * r1 + c0
        if ur > hi:
            hi = ur
        elif ur < lo:
            lo = ur
    if t1 < r2 < t2:
        ur = ((c3 * r2 + c2) * r2 + c1) * r2 + c0
        if ur > hi:
            hi = ur
        elif ur < lo:
            lo = ur
    hi2 = hi * hi
    lo2 = lo * lo
    if hi2 > lo2:  # (1.33), (1.34)
        M = hi2
        mk = lo2
    else:
        M = lo2
        mk = hi2
    if not (lo > 0.0 or hi < 0.0):
        mk = 0.0
    ja *= ja
    jb *= jb
    jm = ja if ja > jb else jb
    if t1 < tv < t2:
        jv = (h2 * tv + h1) * tv + h0
        jv *= jv
        if jv > jm:
            jm = jv
    return M, mk, jm


def _check_code_fast(prim: MotionPrimitive, fmin2: float, fmax2: float, wmax2: float, dtau: float,
                     exhaustive: bool) -> int:
    """Published-code logic, depth first, with the u_k and j_k values at section ends passed down.

    Mirrors the batched ``_verdicts`` operation by operation, so both agree exactly; each end value of a
    section is computed once and handed to both halves.
    """
    al, be, ga, a0, g = prim._alpha, prim._beta, prim._gamma, prim._a0, prim._g
    T = prim._T
    nan = math.nan
    ax: list[tuple[float, ...]] = []
    for k in range(3):
        a = al[k]
        b = be[k]
        c = ga[k]
        h2 = 0.5 * a
        # stationary_times(h2, b, c) inline (the same operations)
        if h2 == 0.0:
            r1, r2 = (nan, nan) if b == 0.0 else (-c / b, nan)
        else:
            disc = b * b - 4.0 * h2 * c
            if disc < 0.0:
                r1 = r2 = nan
            else:
                q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
                r1 = q / h2
                r2 = c / q if q != 0.0 else r1
        # stationary times outside (0, T) can never fall inside a section: drop them once
        if not (0.0 < r1 < T):
            r1 = nan
        if not (0.0 < r2 < T):
            r2 = nan
        tv = -b / a if a != 0.0 else nan
        if not (0.0 < tv < T):
            tv = nan
        ax.append((a / 6.0, 0.5 * b, ga[k], a0[k] - g[k], h2, b, ga[k], r1, r2, tv))
    A, B, C = ax
    a3, a2, a1, a0_, ah2, ah1, ah0, _, _, _ = A
    b3, b2, b1, b0_, bh2, bh1, bh0, _, _, _ = B
    c3, c2, c1, c0_, ch2, ch1, ch0, _, _, _ = C

    def ends(t: float) -> tuple[float, ...]:
        return (t, ((a3 * t + a2) * t + a1) * t + a0_, ((b3 * t + b2) * t + b1) * t + b0_,
                ((c3 * t + c2) * t + c1) * t + c0_, (ah2 * t + ah1) * t + ah0, (bh2 * t + bh1) * t + bh0,
                (ch2 * t + ch1) * t + ch0)

    # the section [0, T]: ends(0.0) without the arithmetic, ends(T) inline
    stack = [((0.0, a0_, b0_, c0_, ah0, bh0, ch0),
              (T, ((a3 * T + a2) * T + a1) * T + a0_, ((b3 * T + b2) * T + b1) * T + b0_,
               ((c3 * T + c2) * T + c1) * T + c0_, (ah2 * T + ah1) * T + ah0, (bh2 * T + bh1) * T + bh0,
               (ch2 * T + ch1) * T + ch0))]
    indet = False
    while stack:
        e1, e2 = stack.pop()
        t1, ua0, ua1, ua2, ja0, ja1, ja2 = e1
        t2, ub0, ub1, ub2, jb0, jb1, jb2 = e2
        if t2 - t1 < dtau:
            if exhaustive:
                indet = True
                continue
            return _INDET
        f1 = ua0 * ua0 + ua1 * ua1 + ua2 * ua2  # exact f^2 at the section ends
        f2 = ub0 * ub0 + ub1 * ub1 + ub2 * ub2
        if f1 > fmax2 or f2 > fmax2:
            return _HIGH
        if f1 < fmin2 or f2 < fmin2:
            return _LOW
        M0, m0, J0 = _axis_section(A, t1, t2, ua0, ub0, ja0, jb0)
        M1, m1, J1 = _axis_section(B, t1, t2, ua1, ub1, ja1, jb1)
        M2, m2, J2 = _axis_section(C, t1, t2, ua2, ub2, ja2, jb2)
        if M0 > fmax2 or M1 > fmax2 or M2 > fmax2:  # (1.35)
            return _HIGH
        sM = M0 + M1 + M2
        sm = m0 + m1 + m2
        if sM < fmin2:
            return _LOW
        if sm > fmax2:
            return _HIGH
        # (1.36), (1.37), (1.40)
        if sm < fmin2 or sM > fmax2 or not (sm > 0.0 and J0 + J1 + J2 <= wmax2 * sm):
            em = ends((t1 + t2) * 0.5)  # (1.41), (1.42): first half first
            stack.append((em, e2))
            stack.append((e1, em))
    return _INDET if indet else _FEAS


def check_input_feasibility(
    primitive: MotionPrimitive,
    limits: InputLimits,
    *,
    dtau_s: float = DEFAULT_DTAU_S,
    logic: Logic = "code",
    exhaustive: bool = False,
) -> InputFeasibility:
    """Recursive section-splitting input feasibility test ([P1] Sec. 4.1, Fig. 1.3).

    Parameters
    ----------
    primitive : MotionPrimitive
    limits : InputLimits
        ``f_min``, ``f_max`` (m/s^2) and ``w_max`` (rad/s), (1.4)-(1.5).
    dtau_s : float
        Minimum section length, s (default 0.02 s; docs/trajectory.md).
    logic : {"code", "thesis"}
        ``"code"``: the thesis tests plus the published code's extra infeasibility checks (default; reproduces
        Sec. 8). ``"thesis"``: the text-only logic.
    exhaustive : bool
        If True, keep testing after an indeterminable section and report the leftmost provably infeasible
        section if there is one (the default reports the first non-feasible section, as the thesis does).

    Returns
    -------
    InputFeasibility
    """
    if not dtau_s > 0.0:
        raise ValueError(f"dtau_s must be > 0 s, got {dtau_s}")
    fmin2 = limits.f_min_m_s2 * limits.f_min_m_s2
    fmax2 = limits.f_max_m_s2 * limits.f_max_m_s2
    wmax2 = limits.w_max_rad_s * limits.w_max_rad_s
    dtau = float(dtau_s)
    if logic == "code":
        return _VERDICTS[_check_code_fast(primitive, fmin2, fmax2, wmax2, dtau, exhaustive)]
    if logic != "thesis":
        raise ValueError(f"logic must be 'code' or 'thesis', got {logic!r}")
    d = _AxisData(primitive)
    stack = [(0.0, primitive._T)]
    first_indet = False
    while stack:
        t1, t2 = stack.pop()
        v = _section_thesis(d, t1, t2, fmin2, fmax2, wmax2, dtau)
        if v == _FEAS:
            continue
        if v == _SPLIT:
            tm = (t1 + t2) * 0.5  # (1.41), (1.42): first half first
            stack.append((tm, t2))
            stack.append((t1, tm))
            continue
        if v == _INDET and exhaustive:
            first_indet = True
            continue
        return _VERDICTS[v]
    return InputFeasibility.INDETERMINABLE if first_indet else InputFeasibility.FEASIBLE


# ----------------------------------------------------------------------------------------------------
# affine position / translational constraints
# ----------------------------------------------------------------------------------------------------


def plane_polynomial(
    T: float, p0: tuple[float, float, float], v0: tuple[float, float, float], a0: tuple[float, float, float],
    al: tuple[float, float, float], be: tuple[float, float, float], ga: tuple[float, float, float],
    point: tuple[float, float, float], normal: tuple[float, float, float],
) -> tuple[float, float, float, float, float, float]:
    """Coefficients in ``s = t/T`` of ``c(s) = n . (x(sT) - P)``, lowest order first."""
    n0, n1, n2 = normal
    c0 = n0 * (p0[0] - point[0]) + n1 * (p0[1] - point[1]) + n2 * (p0[2] - point[2])
    c1 = n0 * v0[0] + n1 * v0[1] + n2 * v0[2]
    c2 = (n0 * a0[0] + n1 * a0[1] + n2 * a0[2]) * 0.5
    c3 = (n0 * ga[0] + n1 * ga[1] + n2 * ga[2]) / 6.0
    c4 = (n0 * be[0] + n1 * be[1] + n2 * be[2]) / 24.0
    c5 = (n0 * al[0] + n1 * al[1] + n2 * al[2]) / 120.0
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    T5 = T4 * T
    return (c0, c1 * T, c2 * T2, c3 * T3, c4 * T4, c5 * T5)


def affine_polynomial(
    T: float, p0: tuple[float, float, float], v0: tuple[float, float, float], a0: tuple[float, float, float],
    al: tuple[float, float, float], be: tuple[float, float, float], ga: tuple[float, float, float],
    wp: tuple[float, float, float], wv: tuple[float, float, float], wa: tuple[float, float, float], b: float,
) -> tuple[float, float, float, float, float, float]:
    """Coefficients in ``s = t/T`` of ``c(s) = b - (wp.x + wv.v + wa.a)(sT)``, lowest order first (1.8)."""
    def dot(w: tuple[float, float, float], x: tuple[float, float, float]) -> float:
        return w[0] * x[0] + w[1] * x[1] + w[2] * x[2]

    c0 = b - (dot(wp, p0) + dot(wv, v0) + dot(wa, a0))
    c1 = -(dot(wp, v0) + dot(wv, a0) + dot(wa, ga))
    c2 = -(dot(wp, a0) * 0.5 + dot(wv, ga) * 0.5 + dot(wa, be) * 0.5)
    c3 = -(dot(wp, ga) / 6.0 + dot(wv, be) / 6.0 + dot(wa, al) / 6.0)
    c4 = -(dot(wp, be) / 24.0 + dot(wv, al) / 24.0)
    c5 = -(dot(wp, al) / 120.0)
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    T5 = T4 * T
    return (c0, c1 * T, c2 * T2, c3 * T3, c4 * T4, c5 * T5)


def _tuple3(x: ArrayLike, name: str) -> tuple[float, float, float]:
    try:
        a, b, c = _vec3(x, name)
    except ValueError as exc:
        raise ValueError(f"{name} must be a finite array of shape (3,), got {x!r}") from exc
    return (a, b, c)


def plane_polynomial_halves(
    T: Any, p0: Any, v0: Any, a0: Any, al: Any, be: Any, ga: Any, pT: Any, vT: Any, aT: Any, point: Any,
    normal: Any,
) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """``c(t) = n . (x(t) - P)`` on the two halves of ``[0, T]``, each expanded about its own end state.

    First half: ``c(u T/2)`` for ``u in [0, 1]``, Taylor coefficients at ``t = 0`` from ``(p0, v0, a0)``.
    Second half: ``c(T - u T/2)``, Taylor coefficients at ``t = T`` from the end state ``(pT, vT, aT)`` (the
    *specified* end components where there are any) and the jerk, snap and crackle at ``T``. The value (and
    the first two derivatives) at each end of the primitive therefore come from the known state, not from a
    sum of rounded coefficients: a rest-to-rest landing on the plane gives exactly ``c = c' = c'' = 0`` at
    ``t = T`` and is feasible by construction (and a take-off from it at ``t = 0``). ``+ - * /`` only (floats
    or arrays). Each tuple is lowest order first.
    """
    n0, n1, n2 = normal
    h = 0.5 * T
    h2 = h * h
    h3 = h2 * h
    h4 = h3 * h
    h5 = h4 * h
    na = n0 * al[0] + n1 * al[1] + n2 * al[2]
    nb = n0 * be[0] + n1 * be[1] + n2 * be[2]
    ng = n0 * ga[0] + n1 * ga[1] + n2 * ga[2]
    first = (
        n0 * (p0[0] - point[0]) + n1 * (p0[1] - point[1]) + n2 * (p0[2] - point[2]),
        (n0 * v0[0] + n1 * v0[1] + n2 * v0[2]) * h,
        (n0 * a0[0] + n1 * a0[1] + n2 * a0[2]) * 0.5 * h2,
        ng / 6.0 * h3,
        nb / 24.0 * h4,
        na / 120.0 * h5,
    )
    nj = (0.5 * na * T + nb) * T + ng  # n . jerk(T)
    ns = na * T + nb  # n . snap(T)
    second = (
        n0 * (pT[0] - point[0]) + n1 * (pT[1] - point[1]) + n2 * (pT[2] - point[2]),
        -(n0 * vT[0] + n1 * vT[1] + n2 * vT[2]) * h,
        (n0 * aT[0] + n1 * aT[1] + n2 * aT[2]) * 0.5 * h2,
        -nj / 6.0 * h3,
        ns / 24.0 * h4,
        -na / 120.0 * h5,
    )
    return first, second


def primitive_end_state(p: MotionPrimitive) -> tuple[Vec3, Vec3, Vec3]:
    """State at ``T`` per axis: the specified end component where there is one, else (1.22) evaluated."""
    if p._cases == (7, 7, 7):  # every end component specified (the common case): nothing to evaluate
        return p._pf, p._vf, p._af  # type: ignore[return-value]
    pT: list[float] = [0.0, 0.0, 0.0]
    vT: list[float] = [0.0, 0.0, 0.0]
    aT: list[float] = [0.0, 0.0, 0.0]
    T = p._T
    for k in range(3):
        fp, fv, fa = p._pf[k], p._vf[k], p._af[k]
        if fp is None or fv is None or fa is None:
            pk, vk, ak = end_values(T, p._p0[k], p._v0[k], p._a0[k], p._alpha[k], p._beta[k], p._gamma[k])
        pT[k] = pk if fp is None else fp
        vT[k] = vk if fv is None else fv
        aT[k] = ak if fa is None else fa
    return (pT[0], pT[1], pT[2]), (vT[0], vT[1], vT[2]), (aT[0], aT[1], aT[2])


def _plane_halves(primitive: MotionPrimitive, point: Vec3, normal: Vec3
                  ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    p = primitive
    pT, vT, aT = primitive_end_state(p)
    return plane_polynomial_halves(p._T, p._p0, p._v0, p._a0, p._alpha, p._beta, p._gamma, pT, vT, aT, point,
                                   normal)


def _normal3(normal: ArrayLike) -> tuple[float, float, float]:
    n = _tuple3(normal, "normal")
    if n == (0.0, 0.0, 0.0):
        raise ValueError("normal must be non-zero")
    return n


def check_plane(primitive: MotionPrimitive, point: ArrayLike, normal: ArrayLike) -> bool:
    """True iff ``n . (x(t) - P) >= 0`` on all of ``[0, T]`` (the primitive stays on the normal's side).

    Touching counts as satisfied, at the ends by construction (each half of ``[0, T]`` is expanded about
    its own known end state, :func:`plane_polynomial_halves`).

    Parameters
    ----------
    primitive : MotionPrimitive
    point : array_like, shape (3,)
        A point ``P`` of the plane, m, frame W.
    normal : array_like, shape (3,)
        Normal ``n`` pointing into the allowed half space (any non-zero length).
    """
    n = _floats3(normal)
    if n is None or n == (0.0, 0.0, 0.0):
        n = _normal3(normal)
    p = primitive
    pT, vT, aT = (p._pf, p._vf, p._af) if p._cases == (7, 7, 7) else primitive_end_state(p)
    first, second = plane_polynomial_halves(p._T, p._p0, p._v0, p._a0, p._alpha, p._beta, p._gamma, pT, vT, aT,
                                            _floats3(point) or _tuple3(point, "point"), n)
    return poly5_nonnegative_01(first) and poly5_nonnegative_01(second)  # type: ignore[arg-type]


def plane_minimum(primitive: MotionPrimitive, point: ArrayLike, normal: ArrayLike) -> tuple[float, float]:
    """Exact ``min_{t in [0,T]} n . (x(t) - P)`` (m times ``|n|``) and a time attaining it, s."""
    n = _normal3(normal)
    first, second = _plane_halves(primitive, _tuple3(point, "point"), n)
    h = 0.5 * primitive._T
    v1, u1 = poly5_min_01(first)  # type: ignore[arg-type]
    v2, u2 = poly5_min_01(second)  # type: ignore[arg-type]
    if v2 < v1:
        return v2, primitive._T - u2 * h
    return v1, u1 * h


def check_box(primitive: MotionPrimitive, lower: ArrayLike, upper: ArrayLike) -> bool:
    """True iff ``lower <= x(t) <= upper`` component-wise on all of ``[0, T]`` (six planes).

    Parameters
    ----------
    lower, upper : array_like, shape (3,)
        Box corners, m, frame W (axis-aligned in the primitive's frame).
    """
    lo = _tuple3(lower, "lower")
    hi = _tuple3(upper, "upper")
    for k in range(3):
        n = [0.0, 0.0, 0.0]
        n[k] = 1.0
        first, second = _plane_halves(primitive, lo, (n[0], n[1], n[2]))
        if not (poly5_nonnegative_01(first) and poly5_nonnegative_01(second)):  # type: ignore[arg-type]
            return False
        n[k] = -1.0
        first, second = _plane_halves(primitive, hi, (n[0], n[1], n[2]))
        if not (poly5_nonnegative_01(first) and poly5_nonnegative_01(second)):  # type: ignore[arg-type]
            return False
    return True


def check_affine(
    primitive: MotionPrimitive,
    bound: float,
    *,
    position_weights: ArrayLike = (0.0, 0.0, 0.0),
    velocity_weights: ArrayLike = (0.0, 0.0, 0.0),
    acceleration_weights: ArrayLike = (0.0, 0.0, 0.0),
) -> bool:
    """True iff ``a^T sigma(t) <= b`` on all of ``[0, T]`` for ``sigma = (x, x_dot, x_ddot)`` (1.8).

    Parameters
    ----------
    bound : float
        ``b`` (units of the weighted sum).
    position_weights, velocity_weights, acceleration_weights : array_like, shape (3,)
        The position, velocity and acceleration parts of ``a``. Velocity bounds (vision) or acceleration
        bounds (a tilt limit through (1.1)) are both of this form ([P1] §4.2).
    """
    p = primitive
    d = affine_polynomial(p._T, p._p0, p._v0, p._a0, p._alpha, p._beta, p._gamma,
                          _tuple3(position_weights, "position_weights"),
                          _tuple3(velocity_weights, "velocity_weights"),
                          _tuple3(acceleration_weights, "acceleration_weights"), float(bound))
    return poly5_nonnegative_01(d)
