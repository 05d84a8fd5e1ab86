"""ctypes binding of the C motion-primitive port (``include/mp.h``) with the Python reference's signatures.

Mirrors `companion.trajectory` 1:1 (float32 inside): `generate_primitive` returns a `CPrimitive` (the
C ``mp_primitive_t``, the fields of one `PrimitiveBatch` row), `check_input_feasibility` (the published
code's logic), `check_plane`, `plane_minimum`, `axis_coefficients`, `axis_cost`, `poly5_min_01`,
`poly5_nonnegative_01`, and `evaluate_batch` — generate + input test + plane test of N candidates in one C
call (``mp_evaluate_batch``), the fast path. Inputs are validated here (clear ``ValueError``) before they
reach C; values outside the float32 range become ±inf at the boundary and are then rejected.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, Structure, c_float, c_int8, c_int32, c_uint8
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.feasibility import DEFAULT_DTAU_S, InputFeasibility
from companion.trajectory.limits import GRAVITY_W, InputLimits

from . import backend as _backend

__all__ = [
    "CPrimitive",
    "InputLimitsC",
    "axis_coefficients",
    "axis_cost",
    "check_input_feasibility",
    "check_plane",
    "evaluate_batch",
    "generate_primitive",
    "library",
    "plane_minimum",
    "poly5_min_01",
    "poly5_nonnegative_01",
]

_F3 = c_float * 3
_F6 = c_float * 6


class InputLimitsC(Structure):
    """``mp_input_limits_t`` (generated from `InputLimits`: same fields, same order)."""

    _fields_ = [("f_min_m_s2", c_float), ("f_max_m_s2", c_float), ("w_max_rad_s", c_float)]


class CPrimitive(Structure):
    """``mp_primitive_t``: one row of `PrimitiveBatch` in float32 (pf/vf/af NaN where free)."""

    _fields_ = [
        ("duration_s", c_float),
        ("p0", _F3),
        ("v0", _F3),
        ("a0", _F3),
        ("alpha", _F3),
        ("beta", _F3),
        ("gamma", _F3),
        ("gravity", _F3),
        ("end_cases", c_int8 * 3),
        ("pf", _F3),
        ("vf", _F3),
        ("af", _F3),
    ]

    def vec(self, name: str) -> NDArray[np.float64]:
        """Field ``name`` as a float64 array of shape (3,)."""
        return np.array(list(getattr(self, name)), dtype=np.float64)

    @property
    def cost(self) -> float:
        """``J_Sigma`` (1.16), m^2/s^6 (float32 arithmetic)."""
        return float(library().mp_cost(ctypes.byref(self)))


_declared: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """The host library with the ``mp_*`` signatures declared."""
    global _declared
    lib = _backend.library()
    if _declared is lib:
        return lib
    P_f = POINTER(c_float)
    P_prim = POINTER(CPrimitive)
    sigs: dict[str, tuple[Any, list[Any]]] = {
        "mp_axis_coefficients": (
            None,
            [c_int32, c_float, c_float, c_float, c_float, c_float, c_float, c_float, P_f, P_f, P_f],
        ),
        "mp_axis_cost": (c_float, [c_float, c_float, c_float, c_float]),
        "mp_generate_primitive": (c_int32, [P_prim, P_f, P_f, P_f, c_float, P_f, P_f, P_f, P_f]),
        "mp_cost": (c_float, [P_prim]),
        "mp_poly5_min_01": (c_float, [P_f, P_f]),
        "mp_poly5_nonnegative_01": (c_int32, [P_f]),
        "mp_check_input_feasibility": (c_int32, [P_prim, POINTER(InputLimitsC), c_float, c_int32]),
        "mp_check_plane": (c_int32, [P_prim, P_f, P_f]),
        "mp_plane_minimum": (c_float, [P_prim, P_f, P_f, P_f]),
        "mp_evaluate_batch": (
            c_int32,
            [c_int32, P_f, P_f, P_f, P_f, P_f, P_f, P_f, P_f, POINTER(InputLimitsC), c_float, P_f, P_f,
             POINTER(c_int8), POINTER(c_uint8), P_f],
        ),
    }
    _backend.declare_signatures(lib, sigs)
    _declared = lib
    return lib


def _f3(x: ArrayLike, name: str, allow_nan: bool = False) -> Any:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    with np.errstate(over="ignore"):
        a32 = arr.astype(np.float32)
    bad = np.isinf(a32) if allow_nan else ~np.isfinite(a32)
    if bad.any():
        raise ValueError(f"{name} must be finite in float32{' or NaN (free)' if allow_nan else ''}, got {arr}")
    return _F3(*a32.tolist())


def _goal(x: ArrayLike | None, name: str) -> Any:
    if x is None:
        return None
    vals = [np.nan if v is None else v for v in x]  # type: ignore[union-attr]
    return _f3(vals, name, allow_nan=True)


def _limits(limits: InputLimits) -> InputLimitsC:
    return InputLimitsC(limits.f_min_m_s2, limits.f_max_m_s2, limits.w_max_rad_s)


def generate_primitive(
    p0: ArrayLike,
    v0: ArrayLike,
    a0: ArrayLike,
    duration_s: float,
    *,
    pf: ArrayLike | None = None,
    vf: ArrayLike | None = None,
    af: ArrayLike | None = None,
    gravity: ArrayLike = GRAVITY_W,
) -> CPrimitive:
    """C twin of `companion.trajectory.generate_primitive` (None or NaN components are free)."""
    T = float(duration_s)
    if not (np.isfinite(np.float32(T)) and T > 0.0):
        raise ValueError(f"duration_s must be a finite positive number of seconds, got {duration_s!r}")
    prim = CPrimitive()
    rc = library().mp_generate_primitive(
        ctypes.byref(prim), _f3(p0, "p0"), _f3(v0, "v0"), _f3(a0, "a0"), T, _goal(pf, "pf"), _goal(vf, "vf"),
        _goal(af, "af"), _f3(gravity, "gravity"))
    if rc != 0:  # pragma: no cover - validated above
        raise ValueError("mp_generate_primitive rejected its arguments")
    return prim


def axis_coefficients(case: int, T: float, p0: float, v0: float, a0: float, pf: float, vf: float, af: float
                      ) -> tuple[float, float, float]:
    """C twin of `companion.trajectory.motion_primitive.axis_coefficients` (float32)."""
    a, b, c = c_float(), c_float(), c_float()
    library().mp_axis_coefficients(int(case), T, p0, v0, a0, pf, vf, af, ctypes.byref(a), ctypes.byref(b),
                                   ctypes.byref(c))
    return a.value, b.value, c.value


def axis_cost(T: float, alpha: float, beta: float, gamma: float) -> float:
    """C twin of `companion.trajectory.motion_primitive.axis_cost` (float32)."""
    return float(library().mp_axis_cost(T, alpha, beta, gamma))


def check_input_feasibility(prim: CPrimitive, limits: InputLimits, *, dtau_s: float = DEFAULT_DTAU_S,
                            exhaustive: bool = False) -> InputFeasibility:
    """C twin of `companion.trajectory.check_input_feasibility` with ``logic="code"``."""
    if not dtau_s > 0.0:
        raise ValueError(f"dtau_s must be > 0 s, got {dtau_s}")
    lim = _limits(limits)
    return InputFeasibility(library().mp_check_input_feasibility(ctypes.byref(prim), ctypes.byref(lim),
                                                                 float(dtau_s), int(bool(exhaustive))))


def _normal(normal: ArrayLike) -> Any:
    n = _f3(normal, "normal")
    if tuple(n) == (0.0, 0.0, 0.0):
        raise ValueError("normal must be non-zero")
    return n


def check_plane(prim: CPrimitive, point: ArrayLike, normal: ArrayLike) -> bool:
    """C twin of `companion.trajectory.check_plane`."""
    return bool(library().mp_check_plane(ctypes.byref(prim), _f3(point, "point"), _normal(normal)) == 1)


def plane_minimum(prim: CPrimitive, point: ArrayLike, normal: ArrayLike) -> tuple[float, float]:
    """C twin of `companion.trajectory.plane_minimum`: (minimum, time of it, s)."""
    t = c_float()
    v = library().mp_plane_minimum(ctypes.byref(prim), _f3(point, "point"), _normal(normal), ctypes.byref(t))
    return float(v), t.value


def poly5_min_01(d: ArrayLike) -> tuple[float, float]:
    """C twin of `companion.trajectory.polynomial.poly5_min_01` (float32)."""
    c = _F6(*np.asarray(d, dtype=np.float32).tolist())
    s = c_float()
    return float(library().mp_poly5_min_01(c, ctypes.byref(s))), s.value


def poly5_nonnegative_01(d: ArrayLike) -> bool:
    """C twin of `companion.trajectory.polynomial.poly5_nonnegative_01` (float32)."""
    return bool(library().mp_poly5_nonnegative_01(_F6(*np.asarray(d, dtype=np.float32).tolist())))


def _n3(x: ArrayLike | None, n: int, name: str, allow_nan: bool) -> NDArray[np.float32] | None:
    if x is None:
        return None
    arr = np.asarray(x, dtype=np.float64)
    try:
        arr = np.broadcast_to(arr, (n, 3))
    except ValueError as exc:
        raise ValueError(f"{name} must broadcast to shape ({n}, 3), got {arr.shape}") from exc
    with np.errstate(over="ignore"):
        a32 = np.ascontiguousarray(arr, dtype=np.float32)
    bad = np.isinf(a32) if allow_nan else ~np.isfinite(a32)
    if bad.any():
        raise ValueError(f"{name} must be finite in float32{' or NaN (free)' if allow_nan else ''}")
    return a32


def _ptr(a: NDArray[Any] | None, ctype: Any = c_float) -> Any:
    return None if a is None else a.ctypes.data_as(POINTER(ctype))


def evaluate_batch(
    p0: ArrayLike,
    v0: ArrayLike,
    a0: ArrayLike,
    duration_s: ArrayLike,
    limits: InputLimits,
    *,
    pf: ArrayLike | None = None,
    vf: ArrayLike | None = None,
    af: ArrayLike | None = None,
    gravity: ArrayLike = GRAVITY_W,
    dtau_s: float = DEFAULT_DTAU_S,
    point: ArrayLike | None = None,
    normal: ArrayLike | None = None,
) -> tuple[NDArray[np.int8], NDArray[np.bool_], NDArray[np.float32]]:
    """Generate, input-test and plane-test N candidates in one C call.

    Arguments broadcast as in `companion.trajectory.generate_batch` (NaN = free end component). Returns
    ``(input_verdict, plane_ok, cost)`` of shape (N,): `InputFeasibility` values, the plane verdicts (all
    True without a plane), ``J_Sigma`` in float32.
    """
    with np.errstate(over="ignore"):
        T = np.ascontiguousarray(np.atleast_1d(np.asarray(duration_s, dtype=np.float64)), dtype=np.float32)
    if T.ndim != 1:
        raise ValueError(f"duration_s must have shape (N,), got {T.shape}")
    if not np.all(np.isfinite(T) & (T > 0.0)):
        raise ValueError("duration_s must be finite and > 0 s")
    if not dtau_s > 0.0:
        raise ValueError(f"dtau_s must be > 0 s, got {dtau_s}")
    n = int(T.shape[0])
    P0 = _n3(p0, n, "p0", False)
    V0 = _n3(v0, n, "v0", False)
    A0 = _n3(a0, n, "a0", False)
    PF = _n3(pf, n, "pf", True)
    VF = _n3(vf, n, "vf", True)
    AF = _n3(af, n, "af", True)
    G = _f3(gravity, "gravity")
    if (point is None) != (normal is None):
        raise ValueError("point and normal go together")
    pt = None if point is None else _f3(point, "point")
    nm = None if normal is None else _normal(normal)
    verdict = np.empty(n, dtype=np.int8)
    plane = np.empty(n, dtype=np.uint8)
    cost = np.empty(n, dtype=np.float32)
    lim = _limits(limits)
    invalid = library().mp_evaluate_batch(
        n, _ptr(P0), _ptr(V0), _ptr(A0), _ptr(T), _ptr(PF), _ptr(VF), _ptr(AF), G, ctypes.byref(lim),
        float(dtau_s), pt, nm, _ptr(verdict, c_int8), _ptr(plane, c_uint8), _ptr(cost))
    if invalid:  # pragma: no cover - validated above
        raise ValueError(f"{invalid} candidates rejected by mp_evaluate_batch")
    return verdict, plane.astype(bool), cost
