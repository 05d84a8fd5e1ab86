"""[P1] a-priori feasibility guarantees for rest-to-rest primitives (Sec. 6).

A rest-to-rest primitive over a distance ``d`` (zero velocity and acceleration at both ends) moves along the
straight segment (1.55) with ``x(t) = d (6 xi^5 - 15 xi^4 + 10 xi^3)``, ``xi = t/T`` (1.53)-(1.54). Its
acceleration peaks at ``10 sqrt(3) d / (3 T^2)`` (1.46) and its jerk at ``60 d / T^3`` (1.50), both falling
monotonically with ``T``, which gives durations above which the input test is guaranteed to pass whatever the
direction of the move relative to gravity:

* ``T_fmin = sqrt(10 d / (sqrt(3) (|g| - f_min)))`` (1.47),
* ``T_fmax = sqrt(10 d / (sqrt(3) (f_max - |g|)))`` (1.48),
* ``T_wmax = cbrt(60 d / (w_max f_min))`` (1.51),

and ``T >= max{T_fmin, T_fmax, T_wmax}`` (1.52) guarantees feasibility of every rest-to-rest primitive within
a ball of radius ``d``. The bounds need ``0 < f_min < |g| < f_max`` ([P1] §6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.trajectory.batch import check_input_feasibility_batch, generate_batch
from companion.trajectory.feasibility import DEFAULT_DTAU_S, InputFeasibility
from companion.trajectory.limits import GRAVITY_M_S2, GRAVITY_W, InputLimits

__all__ = [
    "GuaranteedDurations",
    "RestToRestExtrema",
    "guaranteed_durations",
    "rest_to_rest_coefficients",
    "rest_to_rest_extrema",
    "shortest_guaranteed_duration",
    "shortest_tested_duration",
]

SQRT3 = math.sqrt(3.0)


def rest_to_rest_coefficients(distance_m: float, duration_s: float) -> tuple[float, float, float]:
    """``(alpha, beta, gamma)`` of the moving axis, ``720 d/T^5, -360 d/T^4, 60 d/T^3`` ((1.25), at rest)."""
    d, T = float(distance_m), float(duration_s)
    return 720.0 * d / T**5, -360.0 * d / T**4, 60.0 * d / T**3


@dataclass(frozen=True, slots=True)
class RestToRestExtrema:
    """Closed-form extrema of a rest-to-rest primitive over ``distance_m`` in ``duration_s``.

    Attributes
    ----------
    max_acceleration_m_s2 : float
        ``10 sqrt(3) d / (3 T^2)`` (1.46); attained (with + sign) at ``t_max_acceleration_s``.
    t_max_acceleration_s : float
        ``T (1/2 - sqrt(3)/6)`` (1.45); the minimum ``-max`` is at ``T (1/2 + sqrt(3)/6)``.
    max_jerk_m_s3 : float
        ``60 d / T^3`` at ``t = 0`` and ``t = T`` (1.50).
    max_speed_m_s : float
        ``15 d / (8 T)`` at ``t = T/2`` (1.56).
    cost : float
        ``J = 720 d^2 / T^6`` (1.26), m^2/s^6.
    """

    max_acceleration_m_s2: float
    t_max_acceleration_s: float
    max_jerk_m_s3: float
    max_speed_m_s: float
    cost: float


def rest_to_rest_extrema(distance_m: float, duration_s: float) -> RestToRestExtrema:
    """Extrema (1.45)-(1.50), (1.56) of a rest-to-rest primitive (distance m, duration s)."""
    d, T = float(distance_m), float(duration_s)
    if d < 0.0 or not T > 0.0:
        raise ValueError(f"need distance_m >= 0 and duration_s > 0, got {d}, {T}")
    return RestToRestExtrema(
        max_acceleration_m_s2=10.0 * SQRT3 * d / (3.0 * T * T),  # (1.46)
        t_max_acceleration_s=T * (0.5 - SQRT3 / 6.0),  # (1.45)
        max_jerk_m_s3=60.0 * d / T**3,  # (1.50)
        max_speed_m_s=15.0 * d / (8.0 * T),  # (1.56)
        cost=720.0 * d * d / T**6,
    )


@dataclass(frozen=True, slots=True)
class GuaranteedDurations:
    """The three durations of (1.47), (1.48), (1.51), s."""

    t_fmin_s: float
    t_fmax_s: float
    t_wmax_s: float

    @property
    def shortest_s(self) -> float:
        """``max{T_fmin, T_fmax, T_wmax}``: the shortest duration guaranteed feasible by (1.52), s."""
        return max(self.t_fmin_s, self.t_fmax_s, self.t_wmax_s)


def guaranteed_durations(
    distance_m: float, limits: InputLimits, *, gravity_m_s2: float = GRAVITY_M_S2
) -> GuaranteedDurations:
    """``T_fmin`` (1.47), ``T_fmax`` (1.48) and ``T_wmax`` (1.51) for a rest-to-rest move of ``distance_m``.

    Parameters
    ----------
    distance_m : float
        Distance between the rest states, m, ``>= 0``.
    limits : InputLimits
        Needs ``0 < f_min < gravity_m_s2 < f_max``.
    gravity_m_s2 : float
        ``|g|``, m/s^2.

    Raises
    ------
    ValueError
        If the limits admit no guarantee (``f_min = 0`` or hover thrust outside ``(f_min, f_max)``).
    """
    d = float(distance_m)
    g = float(gravity_m_s2)
    fmin, fmax, wmax = limits.f_min_m_s2, limits.f_max_m_s2, limits.w_max_rad_s
    if d < 0.0 or not math.isfinite(d):
        raise ValueError(f"distance_m must be finite and >= 0 m, got {distance_m}")
    if not (0.0 < fmin < g < fmax):
        raise ValueError(
            f"the guarantee (1.52) needs 0 < f_min < |g| < f_max, got f_min={fmin}, |g|={g}, "
            f"f_max={fmax} m/s^2"
        )
    return GuaranteedDurations(
        t_fmin_s=math.sqrt(10.0 * d / (SQRT3 * (g - fmin))),  # (1.47)
        t_fmax_s=math.sqrt(10.0 * d / (SQRT3 * (fmax - g))),  # (1.48)
        t_wmax_s=math.cbrt(60.0 * d / (wmax * fmin)),  # (1.51)
    )


def shortest_guaranteed_duration(
    distance_m: float, limits: InputLimits, *, gravity_m_s2: float = GRAVITY_M_S2
) -> float:
    """Shortest duration for which (1.52) guarantees an input-feasible rest-to-rest move, s."""
    return guaranteed_durations(distance_m, limits, gravity_m_s2=gravity_m_s2).shortest_s


def shortest_tested_duration(
    p0: ArrayLike,
    p1: ArrayLike,
    limits: InputLimits,
    *,
    step_s: float = 1e-3,
    dtau_s: float = DEFAULT_DTAU_S,
    gravity: ArrayLike = GRAVITY_W,
) -> float:
    """Shortest duration on a ``step_s`` grid at which the rest-to-rest primitive passes the input test, s.

    This is the search of [P1] Sec. 7 (Fig. 1.5: end times scanned in 1 ms increments, the first one
    whose primitive tests feasible). Feasibility need not be monotone in ``T``, so the whole grid up to the
    guaranteed duration (1.52) is tested (batched, in one call) and the first feasible point returned; the
    guarantee itself is the fallback. Typically 2-3x shorter than (1.52) ([P1] §7).

    Parameters
    ----------
    p0, p1 : array_like, shape (3,)
        Start and end positions, m.
    limits : InputLimits
    step_s : float
        Grid step, s.
    dtau_s : float
        Minimum section length of the input test, s (Sec. 7 is reproduced with 1 ms).
    gravity : array_like, shape (3,)
    """
    a = np.asarray(p0, dtype=np.float64)
    b = np.asarray(p1, dtype=np.float64)
    g = np.asarray(gravity, dtype=np.float64)
    bound = shortest_guaranteed_duration(float(np.linalg.norm(b - a)), limits,
                                         gravity_m_s2=float(np.linalg.norm(g)))
    if bound == 0.0:
        return 0.0
    n = int(math.ceil(bound / step_s))
    grid = step_s * np.arange(1, n + 1)
    zeros = np.zeros(3)
    batch = generate_batch(a, zeros, zeros, grid, pf=b, vf=zeros, af=zeros, gravity=g)
    verdict = check_input_feasibility_batch(batch, limits, dtau_s=dtau_s)
    ok = np.flatnonzero(verdict == InputFeasibility.FEASIBLE)
    return float(grid[ok[0]]) if ok.size else bound
