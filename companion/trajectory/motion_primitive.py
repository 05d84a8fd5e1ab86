"""[P1] per-axis minimum-jerk motion primitive: closed-form coefficients, cost and evaluation.

Each axis ``k`` of the translational state is a triple integrator driven by the jerk ``j_k``. The
primitive minimises ``J_k = (1/T) int_0^T j_k(t)^2 dt`` (1.16) from a fully specified initial state
``(p0, v0, a0)`` to any subset of the end components ``(pf, vf, af)`` in a fixed duration ``T``.
Pontryagin's principle gives the jerk ``j_k(t) = alpha/2 t^2 + beta t + gamma`` (1.21) and the quintic
position (1.22); the coefficients follow from (1.25) and (1.61)-(1.67), with the free components fixed by
transversality ([P1] §3.3).

Frames and units: world frame W (ENU, z up), SI units (m, s). The gravity vector is a parameter; the
default is ``(0, 0, -9.81)`` m/s^2. Axes are 0-indexed.

The arithmetic helpers at module level (``axis_coefficients_*``, ``axis_cost``) use only ``+ - * /`` so
that they give bit-identical results on Python floats and on numpy arrays; the batched API
(:mod:`companion.trajectory.batch`) calls the very same functions.

References
----------
.. [P1] Mueller, Hehn, D'Andrea, IEEE T-RO 31(6), 2015; thesis Paper P1, Sec. 3.3,
   Appendix A.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.limits import GRAVITY_W

__all__ = [
    "EndCase",
    "MotionPrimitive",
    "axis_coefficients",
    "axis_cost",
    "end_case",
    "end_values",
    "generate_primitive",
]

F = TypeVar("F", float, NDArray[np.float64])


class EndCase(IntEnum):
    """Which end components of one axis are specified (bit 2: position, bit 1: velocity, bit 0: acc)."""

    NONE = 0  #: nothing specified: ballistic continuation of the initial state, zero cost
    A = 1  #: (1.67)
    V = 2  #: (1.66)
    VA = 3  #: (1.64)
    P = 4  #: (1.65)
    PA = 5  #: (1.63)
    PV = 6  #: (1.62)
    PVA = 7  #: (1.25) = (1.61)


def end_case(pos_fixed: bool, vel_fixed: bool, acc_fixed: bool) -> EndCase:
    """Return the :class:`EndCase` for the given specified end components of one axis."""
    return EndCase(4 * bool(pos_fixed) + 2 * bool(vel_fixed) + bool(acc_fixed))


# ---------------------------------------------------------------------------------------------------
# Shared arithmetic (floats or arrays; + - * / only, so scalar and batched results are bit-identical)
# ---------------------------------------------------------------------------------------------------


def _deltas(T: F, T2: F, p0: F, v0: F, a0: F, pf: F, vf: F, af: F) -> tuple[F, F, F]:
    """Deltas (1.24): ``dp = pf - p0 - v0 T - a0 T^2/2``, ``dv = vf - v0 - a0 T``, ``da = af - a0``."""
    dp = pf - p0 - v0 * T - 0.5 * a0 * T2
    dv = vf - v0 - a0 * T
    da = af - a0
    return dp, dv, da


def _coefficients(
    case: int, T: Any, T2: Any, T3: Any, T4: Any, T5: Any, dp: Any, dv: Any, da: Any
) -> tuple[Any, Any, Any]:
    """(alpha, beta, gamma) of one axis for the end case ``case`` (1.25), (1.62)-(1.67)."""
    if case == 7:  # PVA (1.25)
        alpha = (720.0 * dp - 360.0 * T * dv + 60.0 * T2 * da) / T5
        beta = (-360.0 * T * dp + 168.0 * T2 * dv - 24.0 * T3 * da) / T5
        gamma = (60.0 * T2 * dp - 24.0 * T3 * dv + 3.0 * T4 * da) / T5
    elif case == 6:  # PV (1.62)
        alpha = (320.0 * dp - 120.0 * T * dv) / T5
        beta = (-200.0 * T * dp + 72.0 * T2 * dv) / T5
        gamma = (40.0 * T2 * dp - 12.0 * T3 * dv) / T5
    elif case == 5:  # PA (1.63)
        alpha = (90.0 * dp - 15.0 * T2 * da) / (2.0 * T5)
        beta = (-90.0 * T * dp + 15.0 * T3 * da) / (2.0 * T5)
        gamma = (30.0 * T2 * dp - 3.0 * T4 * da) / (2.0 * T5)
    elif case == 3:  # VA (1.64)
        alpha = 0.0 * T
        beta = (-12.0 * dv + 6.0 * T * da) / T3
        gamma = (6.0 * T * dv - 2.0 * T2 * da) / T3
    elif case == 4:  # P (1.65)
        alpha = 20.0 * dp / T5
        beta = -20.0 * dp / T4
        gamma = 10.0 * dp / T3
    elif case == 2:  # V (1.66)
        alpha = 0.0 * T
        beta = -3.0 * dv / T3
        gamma = 3.0 * dv / T2
    elif case == 1:  # A (1.67)
        alpha = 0.0 * T
        beta = 0.0 * T
        gamma = da / T
    else:  # nothing specified: j = 0
        alpha = 0.0 * T
        beta = 0.0 * T
        gamma = 0.0 * T
    return alpha, beta, gamma


def axis_coefficients(
    case: int, T: F, p0: F, v0: F, a0: F, pf: F, vf: F, af: F
) -> tuple[F, F, F]:
    """Coefficients ``(alpha, beta, gamma)`` of the optimal jerk (1.21) of one axis.

    Parameters
    ----------
    case : int
        :class:`EndCase` of the axis; only the specified components of ``pf, vf, af`` are read (pass
        anything, e.g. ``0.0`` or NaN, for the free ones; their deltas are never used).
    T : float or ndarray
        Duration, s, ``> 0``.
    p0, v0, a0 : float or ndarray
        Initial position (m), velocity (m/s), acceleration (m/s^2) of the axis.
    pf, vf, af : float or ndarray
        End position, velocity, acceleration of the axis.

    Returns
    -------
    alpha, beta, gamma : float or ndarray
        m/s^5, m/s^4, m/s^3, as in (1.22).
    """
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    T5 = T4 * T
    dp, dv, da = _deltas(T, T2, p0, v0, a0, pf, vf, af)
    return _coefficients(case, T, T2, T3, T4, T5, dp, dv, da)  # type: ignore[no-any-return]


def axis_cost(T: F, alpha: F, beta: F, gamma: F) -> F:
    """Cost ``J_k = (1/T) int_0^T j_k^2 dt`` of one axis, closed form (1.26), m^2/s^6.

    Valid for every end case. (The first release of the published code divided the whole expression by
    20; this is the corrected form, [P1] §3.3.)
    """
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    return (
        gamma * gamma
        + beta * gamma * T
        + beta * beta * T2 / 3.0
        + alpha * gamma * T2 / 3.0
        + alpha * beta * T3 * 0.25
        + alpha * alpha * T4 / 20.0
    )  # (1.26)


# ---------------------------------------------------------------------------------------------------
# Single primitive
# ---------------------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]


def _vec3(value: ArrayLike, name: str) -> Vec3:
    """Three finite floats from a sequence or array of shape (3,) (fast path for lists/tuples/arrays)."""
    if type(value) is tuple or type(value) is list:
        items = value if len(value) == 3 else None
    elif type(value) is np.ndarray and value.shape == (3,):
        items = value.tolist()
    else:
        arr = np.asarray(value, dtype=np.float64)
        items = arr.tolist() if arr.shape == (3,) else None
    if items is None:
        raise ValueError(f"{name} must have shape (3,), got {np.shape(value)}")
    x, y, z = float(items[0]), float(items[1]), float(items[2])
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"{name} must be finite, got {(x, y, z)}")
    return (x, y, z)


def _floats3(value: Any) -> Vec3 | None:
    """``value`` as a tuple if it is a list or tuple of exactly three finite Python floats, else None.

    The fast path of :func:`_vec3` / :func:`_goal3` for the common call (no conversion, one finiteness
    test: ``x - x`` is 0 for finite ``x`` and NaN for inf or NaN).
    """
    kind = type(value)
    if kind is list or kind is tuple:
        try:
            x, y, z = value
        except ValueError:
            return None
        if type(x) is float and type(y) is float and type(z) is float and (x - x) + (y - y) + (z - z) == 0.0:
            return (x, y, z)
    return None


def _goal3(value: Any, name: str) -> Goal3:
    """End components: None or NaN -> free (None); whole argument None -> all free."""
    if value is None:
        return (None, None, None)
    kind = type(value)
    if kind is list or kind is tuple:
        items = value if len(value) == 3 else None
    elif kind is np.ndarray:
        items = value.tolist() if value.shape == (3,) else None
    elif isinstance(value, Sequence):
        items = list(value) if len(value) == 3 else None
    else:
        arr = np.asarray(value, dtype=np.float64)
        items = arr.tolist() if arr.shape == (3,) else None
    if items is None:
        raise ValueError(f"{name} must have 3 components (None or NaN = free), got {value!r}")
    x, y, z = items
    x = None if x is None else float(x)
    y = None if y is None else float(y)
    z = None if z is None else float(z)
    if x is not None and x != x:  # NaN: free
        x = None
    if y is not None and y != y:
        y = None
    if z is not None and z != z:
        z = None
    for v in (x, y, z):
        if v is not None and (v == math.inf or v == -math.inf):
            raise ValueError(f"{name} components must be finite or NaN/None (free), got {v}")
    return (x, y, z)


Goal3 = tuple[float | None, float | None, float | None]


def end_values(T: F, p0: F, v0: F, a0: F, alpha: F, beta: F, gamma: F) -> tuple[F, F, F]:
    """Position, velocity and acceleration of one axis at ``t = T`` (1.22), ``+ - * /`` only."""
    p = ((((alpha / 120.0 * T + beta / 24.0) * T + gamma / 6.0) * T + 0.5 * a0) * T + v0) * T + p0
    v = (((alpha / 24.0 * T + beta / 6.0) * T + 0.5 * gamma) * T + a0) * T + v0
    a = ((alpha / 6.0 * T + 0.5 * beta) * T + gamma) * T + a0
    return p, v, a


_GRAVITY_TUPLE: Vec3 = (float(GRAVITY_W[0]), float(GRAVITY_W[1]), float(GRAVITY_W[2]))


class MotionPrimitive:
    """A generated [P1] primitive: three decoupled quintic axes over ``[0, T]``.

    Build it with :func:`generate_primitive`. The object is immutable; array properties return copies.
    The evaluation methods take ``t_s`` as a float (result shape ``(3,)``) or an array of shape ``(M,)``
    (result shape ``(M, 3)``); times are not clamped to ``[0, T]`` (the polynomials extend).
    """

    __slots__ = ("_T", "_p0", "_v0", "_a0", "_alpha", "_beta", "_gamma", "_g", "_cases", "_pf", "_vf", "_af")

    def __init__(
        self,
        duration_s: float,
        p0: Vec3,
        v0: Vec3,
        a0: Vec3,
        alpha: Vec3,
        beta: Vec3,
        gamma: Vec3,
        gravity: Vec3,
        cases: tuple[int, int, int],
        goal: tuple[Goal3, Goal3, Goal3] = ((None, None, None), (None, None, None), (None, None, None)),
    ) -> None:
        self._T = duration_s
        self._p0 = p0
        self._v0 = v0
        self._a0 = a0
        self._alpha = alpha
        self._beta = beta
        self._gamma = gamma
        self._g = gravity
        self._cases = cases
        # the specified end components (None = free): the plane test uses them as the exact end state
        self._pf, self._vf, self._af = goal

    # --- data -------------------------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        """Duration ``T``, s."""
        return self._T

    @property
    def p0(self) -> NDArray[np.float64]:
        """Initial position, m, shape (3,), frame W."""
        return np.array(self._p0)

    @property
    def v0(self) -> NDArray[np.float64]:
        """Initial velocity, m/s, shape (3,)."""
        return np.array(self._v0)

    @property
    def a0(self) -> NDArray[np.float64]:
        """Initial acceleration, m/s^2, shape (3,)."""
        return np.array(self._a0)

    @property
    def alpha(self) -> NDArray[np.float64]:
        """Per-axis ``alpha``, m/s^5, shape (3,) (1.21)."""
        return np.array(self._alpha)

    @property
    def beta(self) -> NDArray[np.float64]:
        """Per-axis ``beta``, m/s^4, shape (3,) (1.21)."""
        return np.array(self._beta)

    @property
    def gamma(self) -> NDArray[np.float64]:
        """Per-axis ``gamma``, m/s^3, shape (3,) (1.21)."""
        return np.array(self._gamma)

    @property
    def gravity(self) -> NDArray[np.float64]:
        """Gravity vector used for thrust and rates, m/s^2, shape (3,)."""
        return np.array(self._g)

    @property
    def end_cases(self) -> tuple[EndCase, EndCase, EndCase]:
        """The :class:`EndCase` of each axis."""
        return (EndCase(self._cases[0]), EndCase(self._cases[1]), EndCase(self._cases[2]))

    @property
    def axis_cost(self) -> NDArray[np.float64]:
        """Per-axis cost ``J_k`` (1.26), m^2/s^6, shape (3,)."""
        T = self._T
        return np.array([axis_cost(T, a, b, c) for a, b, c in zip(self._alpha, self._beta, self._gamma,
                                                                              strict=True)])

    @property
    def cost(self) -> float:
        """Total cost ``J_Sigma = J_1 + J_2 + J_3`` (1.13), (1.16), m^2/s^6."""
        T = self._T
        al, be, ga = self._alpha, self._beta, self._gamma
        return (
            axis_cost(T, al[0], be[0], ga[0])
            + axis_cost(T, al[1], be[1], ga[1])
            + axis_cost(T, al[2], be[2], ga[2])
        )

    # --- evaluation (1.21)-(1.22) -----------------------------------------------------------------
    def _t(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(t_s, dtype=np.float64)[..., None]

    def jerk(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Jerk ``j(t) = alpha/2 t^2 + beta t + gamma`` (1.21), m/s^3."""
        t = self._t(t_s)
        al, be, ga = np.array(self._alpha), np.array(self._beta), np.array(self._gamma)
        return (0.5 * al * t + be) * t + ga

    def acceleration(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Acceleration (1.22), m/s^2."""
        t = self._t(t_s)
        al, be, ga = np.array(self._alpha), np.array(self._beta), np.array(self._gamma)
        return ((al / 6.0 * t + 0.5 * be) * t + ga) * t + np.array(self._a0)

    def velocity(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Velocity (1.22), m/s."""
        t = self._t(t_s)
        al, be, ga = np.array(self._alpha), np.array(self._beta), np.array(self._gamma)
        return (((al / 24.0 * t + be / 6.0) * t + 0.5 * ga) * t + np.array(self._a0)) * t + np.array(self._v0)

    def position(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Position (1.22), m, frame W."""
        t = self._t(t_s)
        al, be, ga = np.array(self._alpha), np.array(self._beta), np.array(self._gamma)
        a0, v0, p0 = np.array(self._a0), np.array(self._v0), np.array(self._p0)
        return ((((al / 120.0 * t + be / 24.0) * t + ga / 6.0) * t + 0.5 * a0) * t + v0) * t + p0

    def sample(self, t_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(position, velocity, acceleration)`` at ``t_s``, frame W."""
        return self.position(t_s), self.velocity(t_s), self.acceleration(t_s)

    def thrust(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Mass-normalised collective thrust ``f = ||x_ddot - g||`` (1.9), m/s^2; shape () or (M,)."""
        return np.asarray(np.linalg.norm(self.acceleration(t_s) - np.array(self._g), axis=-1))

    def thrust_direction(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Body z axis ``R e3 = (x_ddot - g)/f`` in W (1.1), unit vectors (undefined where ``f = 0``)."""
        u = self.acceleration(t_s) - np.array(self._g)
        return u / np.linalg.norm(u, axis=-1, keepdims=True)

    def body_rates(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Body rates with ``omega_3 = 0``, **expressed in W**, rad/s (1.10)-(1.12).

        With the thrust direction ``n = (x_ddot - g)/f``, (1.12) with ``omega_3 = 0`` is equivalent to
        ``omega_W = n x j / f``: the rotation of ``n`` with no spin about it. For any attitude ``R_WB``
        whose z axis is ``n`` the body-frame rates are ``R_WB^T omega_W`` (third component zero). The
        published code differentiated ``n`` numerically; this is the exact expression.
        """
        u = self.acceleration(t_s) - np.array(self._g)
        j = self.jerk(t_s)
        f2 = np.sum(u * u, axis=-1, keepdims=True)
        return np.cross(u, j) / f2

    def body_rate_norm(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """``||omega||`` with ``omega_3 = 0``, rad/s; shape () or (M,)."""
        return np.asarray(np.linalg.norm(self.body_rates(t_s), axis=-1))

    def end_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(position, velocity, acceleration)`` at ``T``."""
        return self.sample(self._T)

    def __repr__(self) -> str:
        return (
            f"MotionPrimitive(T={self._T:g} s, alpha={self._alpha}, beta={self._beta}, "
            f"gamma={self._gamma}, cost={self.cost:g})"
        )


def generate_primitive(
    p0: Any,
    v0: Any,
    a0: Any,
    duration_s: float,
    *,
    pf: Any = None,
    vf: Any = None,
    af: Any = None,
    gravity: ArrayLike = GRAVITY_W,
) -> MotionPrimitive:
    """Generate the minimum-jerk primitive from ``(p0, v0, a0)`` to the specified end components.

    Parameters
    ----------
    p0, v0, a0 : array_like, shape (3,)
        Initial position (m), velocity (m/s) and acceleration (m/s^2), frame W. The initial acceleration
        encodes the initial thrust direction through (1.1).
    duration_s : float
        Duration ``T`` of the primitive, s, ``> 0``.
    pf, vf, af : array_like of shape (3,), or None
        End position, velocity and acceleration (1.7). A component that is ``None`` or NaN is free; the
        whole argument ``None`` leaves all three components free. Each axis picks its own case of
        (1.25), (1.62)-(1.67) from its specified components.
    gravity : array_like, shape (3,)
        Gravity in the problem frame, m/s^2. Default ``(0, 0, -9.81)``.

    Returns
    -------
    MotionPrimitive

    Examples
    --------
    >>> prim = generate_primitive([0, 0, 2], [0, 0, 0], [0, 0, 0], 1.0,
    ...                           pf=[1, 0, 1], vf=[0, 0, 1], af=[0, 9.81, 0])
    >>> round(prim.cost, 4)
    3218.1249
    """
    T = float(duration_s)
    if not (T > 0.0 and math.isfinite(T)):
        raise ValueError(f"duration_s must be a finite positive number of seconds, got {duration_s!r}")
    P0 = _floats3(p0) or _vec3(p0, "p0")
    V0 = _floats3(v0) or _vec3(v0, "v0")
    A0 = _floats3(a0) or _vec3(a0, "a0")
    G = _GRAVITY_TUPLE if gravity is GRAVITY_W else _vec3(gravity, "gravity")
    T2 = T * T
    T3 = T2 * T
    T4 = T3 * T
    T5 = T4 * T
    fp, fv, fa = _floats3(pf), _floats3(vf), _floats3(af)
    if fp is not None and fv is not None and fa is not None:
        # every end component specified (the common case): (1.24), (1.25) inline, the same operations in
        # the same order as _deltas and _coefficients (bit-identical), without the per-axis dispatch
        (x0, y0, z0), (u0, v0_, w0), (ax, ay, az) = P0, V0, A0
        dpx = fp[0] - x0 - u0 * T - 0.5 * ax * T2
        dpy = fp[1] - y0 - v0_ * T - 0.5 * ay * T2
        dpz = fp[2] - z0 - w0 * T - 0.5 * az * T2
        dvx = fv[0] - u0 - ax * T
        dvy = fv[1] - v0_ - ay * T
        dvz = fv[2] - w0 - az * T
        dax = fa[0] - ax
        day = fa[1] - ay
        daz = fa[2] - az
        k1 = 360.0 * T
        k2 = 60.0 * T2
        k3 = 168.0 * T2
        k4 = 24.0 * T3
        k5 = 3.0 * T4
        return MotionPrimitive(
            T, P0, V0, A0,
            ((720.0 * dpx - k1 * dvx + k2 * dax) / T5, (720.0 * dpy - k1 * dvy + k2 * day) / T5,
             (720.0 * dpz - k1 * dvz + k2 * daz) / T5),
            ((-k1 * dpx + k3 * dvx - k4 * dax) / T5, (-k1 * dpy + k3 * dvy - k4 * day) / T5,
             (-k1 * dpz + k3 * dvz - k4 * daz) / T5),
            ((k2 * dpx - k4 * dvx + k5 * dax) / T5, (k2 * dpy - k4 * dvy + k5 * day) / T5,
             (k2 * dpz - k4 * dvz + k5 * daz) / T5),
            G, (7, 7, 7), (fp, fv, fa),
        )
    PF = _goal3(pf, "pf")
    VF = _goal3(vf, "vf")
    AF = _goal3(af, "af")
    al: list[float] = [0.0, 0.0, 0.0]
    be: list[float] = [0.0, 0.0, 0.0]
    ga: list[float] = [0.0, 0.0, 0.0]
    cases: list[int] = [0, 0, 0]
    for k in range(3):
        pk, vk, ak = PF[k], VF[k], AF[k]
        case = (4 if pk is not None else 0) + (2 if vk is not None else 0) + (1 if ak is not None else 0)
        cases[k] = case
        if case:
            dp, dv, da = _deltas(
                T, T2, P0[k], V0[k], A0[k],
                0.0 if pk is None else pk, 0.0 if vk is None else vk, 0.0 if ak is None else ak,
            )
            al[k], be[k], ga[k] = _coefficients(case, T, T2, T3, T4, T5, dp, dv, da)
    return MotionPrimitive(
        T, P0, V0, A0, (al[0], al[1], al[2]), (be[0], be[1], be[2]), (ga[0], ga[1], ga[2]), G,
        (cases[0], cases[1], cases[2]), (PF, VF, AF),
    )
