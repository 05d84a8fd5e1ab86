"""Python loader of the C port: ctypes wrappers of the core functions and the `CEkf` runtime class.

(a) Thin wrappers with the signatures of the Python reference (`companion.estimation`), for the parity
    tests: `predict`, `update_accel`, `update_zero_velocity`, `touchdown`, `update_range`, `scalar_update`,
    `sequential_update3`, `reset_attitude`, `finalize`, `check_state`, `multilaterate`,
    `attitude_from_accel`, `initial_state`, `rotor_input`. They take and return the reference's float64
    types (`EkfState`, `Innovation`, ...); the C side computes in float32.
(b) `CEkf`: exactly the runtime interface of `companion.estimation.Ekf` (`push_imu`, `push_esc`,
    `push_range`, `set_landed`, `estimate()`, `health()`, `state`, `t_us`, `phase`, `monitor.resets`,
    `range_record`, `last_innovations`), so the launcher can inject it into the companion runtime
    (`c_estimator`, ``--estimator c``).
    `replay` mirrors `companion.estimation.replay.replay` for offline flights.

The shared library is built by ``pip install -e .`` (root ``setup.py``, a setuptools Extension compiled from
``firmware_port/src``). If the installed library's source hash differs from the sources in this tree (C
edited since the install), it is rebuilt into ``firmware_port/.build/`` with the system compiler.

Values outside the float32 range become ±inf at the boundary (the port is float32); NaN/inf inputs are
rejected with a counted reason exactly as in the reference.
"""

from __future__ import annotations

import ctypes
import math
import threading
from collections.abc import Callable, Sequence
from ctypes import (
    CFUNCTYPE,
    POINTER,
    Structure,
    c_char_p,
    c_float,
    c_int,
    c_int32,
    c_int64,
    c_size_t,
    c_uint8,
    c_uint32,
    c_void_p,
)
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.estimation.ekf import NumericalError
from companion.estimation.estimator import BlockResult, Estimate, Phase
from companion.estimation.init import MultilaterationResult
from companion.estimation.params import (
    EkfParams,
    EstimatorConfig,
    GateMode,
    InitParams,
    Mode,
    QDiscretisation,
    SupervisorParams,
)
from companion.estimation.replay import ReplayResult
from companion.estimation.state import EkfState, ImuSample, Innovation, Reason, RotorInput
from companion.estimation.supervisor import AnchorHealth, Fault, Flag, HealthSummary

from . import codegen
from . import sources as _sources

__all__ = [
    "library",
    "library_path",
    "library_override",
    "layout",
    "symmetric",
    "params_struct",
    "config_struct",
    "predict",
    "update_accel",
    "update_zero_velocity",
    "touchdown",
    "update_range",
    "scalar_update",
    "sequential_update3",
    "reset_attitude",
    "finalize",
    "check_state",
    "multilaterate",
    "attitude_from_accel",
    "initial_state",
    "rotor_input",
    "quat_to_rotation",
    "exps_coefficients",
    "CEkf",
    "c_estimator",
    "replay",
    "EKF_OK",
    "EKF_ERR_ARG",
    "EKF_ERR_NUMERIC",
    "EKF_ERR_CONFIG",
]

EKF_OK, EKF_ERR_ARG, EKF_ERR_NUMERIC, EKF_ERR_CONFIG = 0, -1, -2, -3
DIM = 9
CAP = codegen.CAPACITIES
N_SENSORS = len(codegen.SENSORS)
N_REASONS = len(Reason)
N_FAULTS = len(Fault) + 1
REASONS = list(Reason)
FAULTS = [None, *Fault]
FLAGS = list(Flag)
PHASES = list(Phase)
F32_MAX = float(np.finfo(np.float32).max)


# ------------------------------------------------------------------------------------------------------
# ctypes mirrors of the C structs
# ------------------------------------------------------------------------------------------------------
def _ctype(f: codegen.Field) -> Any:
    if f.kind == "float":
        return c_float * f.length if f.length else c_float
    if f.kind == "bool":
        return c_uint8
    if f.kind == "int32" or f.kind.startswith("enum:"):
        return c_int32
    return _STRUCT_TYPES[f.kind.split(":", 1)[1]]


_STRUCT_TYPES: dict[str, type[Structure]] = {}
for _cname, _cls in codegen.STRUCTS:
    _STRUCT_TYPES[_cname] = type(
        _cname, (Structure,), {"_fields_": [(f.name, _ctype(f)) for f in codegen.struct_fields(_cls)]}
    )


class ConfigC(Structure):
    """ekf_config_t (companion.estimation.params.EstimatorConfig)."""

    _fields_ = [
        ("ekf", _STRUCT_TYPES["ekf_params_t"]),
        ("init", _STRUCT_TYPES["ekf_init_params_t"]),
        ("supervisor", _STRUCT_TYPES["ekf_supervisor_params_t"]),
        ("phase", _STRUCT_TYPES["ekf_phase_params_t"]),
        ("n_anchors", c_int32),
        ("anchors_W_m", (c_float * 3) * CAP["EKF_MAX_ANCHORS"]),
    ]


ParamsC = _STRUCT_TYPES["ekf_params_t"]
SupervisorC = _STRUCT_TYPES["ekf_supervisor_params_t"]
InitC = _STRUCT_TYPES["ekf_init_params_t"]
_STRUCT_TYPES["ekf_config_t"] = ConfigC


class RotorInputC(Structure):
    _fields_ = [("thrust_N", c_float), ("speed_sum_rad_s", c_float)]


class InnovationC(Structure):
    _fields_ = [
        ("nu", c_float),
        ("S", c_float),
        ("test_ratio", c_float),
        ("accepted", c_uint8),
        ("reason", c_uint8),
    ]


class PredictScratchC(Structure):
    _fields_ = [
        *((n, c_float * 9) for n in ("R", "A", "B", "C", "D", "E", "M", "Nq", "Lg")),
        ("FP", (c_float * DIM) * DIM),
        ("W", (c_float * 3) * DIM),
    ]


class CoreC(Structure):
    """ekf_core_t: x, P, q_ref (and the scratch)."""

    _fields_ = [
        ("x", c_float * DIM),
        ("P", (c_float * DIM) * DIM),
        ("q_ref", c_float * 4),
        ("pht", c_float * DIM),
        ("scratch", PredictScratchC),
        ("n_bias", c_int32),
        ("b", c_float * CAP["EKF_MAX_ANCHORS"]),
        ("Pxb", (c_float * CAP["EKF_MAX_ANCHORS"]) * DIM),
        ("Pbb", (c_float * CAP["EKF_MAX_ANCHORS"]) * CAP["EKF_MAX_ANCHORS"]),
        ("phtb", c_float * CAP["EKF_MAX_ANCHORS"]),
        ("Wb", (c_float * 3) * CAP["EKF_MAX_ANCHORS"]),
    ]


class MultilaterationC(Structure):
    _fields_ = [
        ("pos_W_m", c_float * 3),
        ("cov_m2", (c_float * 3) * 3),
        ("residual_rms_m", c_float),
        ("iterations", c_int32),
        ("ok", c_uint8),
    ]


class RangeRecordC(Structure):
    _fields_ = [
        ("t_us", c_int64),
        ("anchor", c_int32),
        ("range_m", c_float),
        ("nu", c_float),
        ("S", c_float),
        ("test_ratio", c_float),
        ("accepted", c_uint8),
        ("reason", c_uint8),
    ]


class EstimateC(Structure):
    _fields_ = [
        ("t_us", c_int64),
        ("pos_W_m", c_float * 3),
        ("vel_W_m_s", c_float * 3),
        ("vel_B_m_s", c_float * 3),
        ("q_WB", c_float * 4),
        ("P", (c_float * DIM) * DIM),
        ("phase", c_int32),
    ]


#: EstimateC's float fields, contiguous from pos_W_m to P: their count and byte offset (`CEkf.estimate`)
_EST_FLOATS = 3 + 3 + 3 + 4 + DIM * DIM
_EST_OFFSET = EstimateC.pos_W_m.offset
assert EstimateC.P.offset == _EST_OFFSET + 4 * (_EST_FLOATS - DIM * DIM)
assert EstimateC.phase.offset >= _EST_OFFSET + 4 * _EST_FLOATS


class AnchorHealthC(Structure):
    _fields_ = [
        ("age_s", c_float),
        ("last_test_ratio", c_float),
        ("accepted", c_uint32),
        ("rejected", c_uint32),
        ("active", c_uint8),
    ]


class HealthC(Structure):
    _fields_ = [
        ("t_us", c_int64),
        ("initialised", c_uint8),
        ("phase", c_int32),
        ("mode", c_int32),
        ("pos_std_m", c_float * 3),
        ("vel_std_m_s", c_float * 3),
        ("att_std_rad", c_float * 3),
        ("range_test_ratio", c_float),
        ("range_nis_mean", c_float),
        ("accel_test_ratio", c_float * 3),
        ("accepted", c_uint32 * 3),
        ("rejected", (c_uint32 * N_REASONS) * N_SENSORS),
        ("resets", c_uint32 * N_FAULTS),
        ("n_anchors", c_int32),
        ("anchors", AnchorHealthC * CAP["EKF_MAX_ANCHORS"]),
        ("active_anchors", c_int32),
        ("flags", c_uint32),
    ]


#: C layout names → ctypes types whose sizes and offsets `layout()` is checked against.
CTYPES_BY_C_NAME: dict[str, type[Structure]] = {
    **_STRUCT_TYPES,
    "ekf_rotor_input_t": RotorInputC,
    "ekf_innovation_t": InnovationC,
    "ekf_core_t": CoreC,
    "ekf_predict_scratch_t": PredictScratchC,
    "ekf_multilateration_t": MultilaterationC,
    "ekf_range_record_t": RangeRecordC,
    "ekf_estimate_t": EstimateC,
    "ekf_anchor_health_t": AnchorHealthC,
    "ekf_health_t": HealthC,
}

_HOOK = CFUNCTYPE(None, c_void_p, POINTER(RangeRecordC))
_F3 = c_float * 3
_F9 = c_float * 9


# ------------------------------------------------------------------------------------------------------
# loading
# ------------------------------------------------------------------------------------------------------
_lib: ctypes.CDLL | None = None
_lib_path: Path | None = None
_lock = threading.Lock()


def _installed_library() -> Path | None:
    import importlib.machinery

    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = _sources.ROOT / f"_ekf_host{suffix}"
        if p.exists():
            return p
    return None


def _open(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    lib.ekf_host_build_hash.restype = c_char_p
    lib.ekf_host_build_hash.argtypes = []
    return lib


def declare_signatures(lib: ctypes.CDLL, sigs: dict[str, tuple[Any, list[Any]]]) -> None:
    """Set ``restype`` and ``argtypes`` of each ``name: (restype, argtypes)`` on the host library (every module's
    binding declares its functions through this)."""
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args


def _declare(lib: ctypes.CDLL) -> None:
    P_core, P_par = POINTER(CoreC), POINTER(ParamsC)
    P_f, P_inn = POINTER(c_float), POINTER(InnovationC)
    sigs: dict[str, tuple[Any, list[Any]]] = {
        "ekf_host_layout": (c_size_t, [c_size_t, POINTER(c_char_p)]),
        "ekf_config_default": (None, [POINTER(ConfigC)]),
        "ekf_config_check": (c_int, [POINTER(ConfigC)]),
        "ekf_rotor_input": (None, [P_f, c_int32, c_float, POINTER(RotorInputC)]),
        "ekf_quat_to_rotation": (None, [P_f, P_f]),
        "ekf_exps_coefficients": (None, [c_float, P_f, P_f]),
        "ekf_sincosf": (None, [c_float, P_f, P_f]),
        "ekf_predict": (c_int, [P_core, P_f, POINTER(RotorInputC), c_float, P_par, c_int]),
        "ekf_scalar_update": (c_int, [P_core, POINTER(c_uint8), P_f, c_uint32, c_float, c_float, P_f]),
        "ekf_sequential_update3": (c_int, [P_core, c_uint32, P_f, P_f, P_f, P_f, P_f]),
        "ekf_reset_attitude": (None, [P_core, P_par]),
        "ekf_finalize": (c_int, [P_core, P_par, c_int]),
        "ekf_update_accel": (c_int, [P_core, P_f, POINTER(RotorInputC), c_float, P_par, c_int, P_inn]),
        "ekf_update_zero_velocity": (c_int, [P_core, P_par, P_inn]),
        "ekf_touchdown": (None, [P_core, P_par]),
        "ekf_update_range": (None, [P_core, c_float, P_f, P_par, c_float, c_float, c_int32, P_inn]),
        "ekf_augment_fix": (None, [P_core, P_par, P_f, c_int32, POINTER(c_int32), c_int32]),
        "ekf_anchor_biases": (c_int32, [c_void_p, P_f, P_f]),
        "ekf_check_state": (c_int, [P_core, POINTER(SupervisorC)]),
        "ekf_multilaterate": (
            c_int,
            [P_f, P_f, c_int32, c_float, P_f, c_int32, c_float, P_f, c_float, c_float, POINTER(MultilaterationC)],
        ),
        "ekf_attitude_from_accel": (c_int, [P_f, c_float, P_f]),
        "ekf_initial_state": (
            None,
            [P_core, P_f, P_f, P_f, POINTER(InitC), P_par, c_float, P_f, c_float, c_float],
        ),
        "ekf_init": (c_int, [c_void_p, POINTER(ConfigC)]),
        "ekf_set_range_hook": (None, [c_void_p, _HOOK, c_void_p]),
        "ekf_push_esc": (c_int, [c_void_p, c_int64, P_f, c_int32]),
        "ekf_push_range": (c_int, [c_void_p, c_int64, c_int32, c_float, c_float]),
        "ekf_push_imu": (c_int, [c_void_p, c_int64, P_f, P_f]),
        "ekf_push_imu_block": (c_int32, [c_void_p, c_int32, c_void_p, c_void_p, c_void_p]),  # addresses
        "ekf_set_landed": (None, [c_void_p, c_int32]),
        "ekf_get_state": (c_int, [c_void_p, POINTER(EstimateC)]),
        "ekf_health": (None, [c_void_p, POINTER(HealthC)]),
        "ekf_reject": (None, [c_void_p, c_int32, c_int32, c_int32]),
    }
    declare_signatures(lib, sigs)


def library_path() -> Path:
    """Path of the loaded host library (loads it)."""
    library()
    assert _lib_path is not None
    return _lib_path


def library() -> ctypes.CDLL:
    """The host shared library, loaded once; rebuilt into ``.build/`` if the installed one is stale.

    Without C sources beside the package (a wheel install) the installed library is used as it is.
    """
    global _lib, _lib_path
    with _lock:
        if _lib is not None:
            return _lib
        have_sources = bool(_sources.hashed_files())
        want = _sources.source_hash() if have_sources else None
        path = _installed_library()
        lib = None
        if path is not None:
            lib = _open(path)
            if want is not None and lib.ekf_host_build_hash().decode() != want:
                lib = None
        if lib is None:
            if want is None:
                raise RuntimeError("firmware_port: no host library installed and no C sources to build it")
            path = _sources.ROOT / ".build" / f"_ekf_host_{want}.so"
            if not path.exists():
                _sources.build_host_library(path)
            lib = _open(path)
            if lib.ekf_host_build_hash().decode() != want:  # pragma: no cover - a concurrent edit
                raise RuntimeError(f"firmware_port: rebuilt library {path} does not match the sources")
        _declare(lib)
        _lib, _lib_path = lib, path
        return lib


class library_override:  # noqa: N801 - used as a context manager
    """Temporarily load another build of the host library (tests: the size build), e.g.
    ``with library_override(path): est = CEkf(cfg)``; objects made inside keep that library."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def __enter__(self) -> ctypes.CDLL:
        global _lib, _lib_path
        library()
        self._saved = (_lib, _lib_path)
        lib = _open(self.path)
        _declare(lib)
        _lib, _lib_path = lib, self.path
        return lib

    def __exit__(self, *exc: object) -> None:
        global _lib, _lib_path
        _lib, _lib_path = self._saved


def layout() -> dict[str, int]:
    """Struct sizes ("ekf_t") and field offsets ("ekf_t.core") as the C compiler laid them out."""
    lib = library()
    out: dict[str, int] = {}
    i = 0
    name = c_char_p()
    while True:
        v = lib.ekf_host_layout(i, ctypes.byref(name))
        if name.value is None:
            return out
        out[name.value.decode()] = int(v)
        i += 1


# ------------------------------------------------------------------------------------------------------
# parameters
# ------------------------------------------------------------------------------------------------------
def _fill(struct: Structure, obj: Any, fields: list[codegen.Field]) -> None:
    for f in fields:
        val = getattr(obj, f.name)
        if f.kind.startswith("struct:"):
            _fill(getattr(struct, f.name), val, codegen.struct_fields(type(val)))
        elif f.kind.startswith("enum:"):
            setattr(struct, f.name, list(type(val)).index(val))
        elif f.kind == "bool":
            setattr(struct, f.name, 1 if val else 0)
        elif f.kind == "int32":
            setattr(struct, f.name, int(val))
        elif f.length:
            arr = getattr(struct, f.name)
            for i, v in enumerate(val):
                arr[i] = float(v)
        else:
            setattr(struct, f.name, float(val))


def params_struct(params: EkfParams | SupervisorParams | InitParams) -> Structure:
    """The C struct of one parameter dataclass (same fields, float32)."""
    cname = {cls: name for name, cls in codegen.STRUCTS}[type(params)]
    s = _STRUCT_TYPES[cname]()
    _fill(s, params, codegen.struct_fields(type(params)))
    return s


def config_struct(config: EstimatorConfig) -> ConfigC:
    """ekf_config_t of an EstimatorConfig. Raises ValueError above the C capacities."""
    c = ConfigC()
    for f in codegen.config_fields()[:4]:
        val = getattr(config, f.name)
        _fill(getattr(c, f.name), val, codegen.struct_fields(type(val)))
    a = np.asarray(config.anchors_W_m, dtype=float)
    if a.shape[0] > CAP["EKF_MAX_ANCHORS"]:
        raise ValueError(f"anchors: the C port holds at most {CAP['EKF_MAX_ANCHORS']}, got {a.shape[0]}")
    c.n_anchors = a.shape[0]
    for i, row in enumerate(a.tolist()):
        for j in range(3):
            c.anchors_W_m[i][j] = row[j]
    return c


# ------------------------------------------------------------------------------------------------------
# (a) thin wrappers of the core functions, with the reference's signatures
# ------------------------------------------------------------------------------------------------------
def _f(v: Any) -> Any:
    return ctypes.cast(v, POINTER(c_float))


def _core_of(
    state: EkfState | None = None,
    x: ArrayLike | None = None,
    P: ArrayLike | None = None,
    q: ArrayLike | None = None,
) -> CoreC:
    core = CoreC()
    xs = state.x if state is not None else x
    Ps = state.P if state is not None else P
    qs = state.q_ref if state is not None else q
    if xs is not None:
        ctypes.memmove(core.x, np.ascontiguousarray(np.asarray(xs)[:DIM], dtype=np.float32).ctypes.data, 4 * DIM)
    if Ps is not None:
        ctypes.memmove(core.P, np.ascontiguousarray(np.asarray(Ps)[:DIM, :DIM], dtype=np.float32).ctypes.data,
                       4 * DIM * DIM)
    if qs is not None:
        ctypes.memmove(core.q_ref, np.ascontiguousarray(qs, dtype=np.float32).ctypes.data, 16)
    if xs is not None and np.shape(xs)[0] > DIM:                 # anchor-bias states (anchor_bias.py)
        xa = np.asarray(xs, dtype=np.float32)
        Pa = np.asarray(Ps, dtype=np.float32)
        nb = xa.shape[0] - DIM
        if nb > CAP["EKF_MAX_ANCHORS"]:
            raise ValueError(f"state: {nb} bias states exceed the C port's EKF_MAX_ANCHORS")
        core.n_bias = nb
        np.ctypeslib.as_array(core.b)[:nb] = xa[DIM:]
        np.ctypeslib.as_array(core.Pxb)[:, :nb] = Pa[:DIM, DIM:]
        np.ctypeslib.as_array(core.Pbb)[:nb, :nb] = Pa[DIM:, DIM:]
    else:
        if xs is not None:
            ctypes.memmove(core.x, np.ascontiguousarray(xs, dtype=np.float32).ctypes.data, 4 * DIM)
    return core


def _x(core: CoreC) -> NDArray[np.float64]:
    return np.ctypeslib.as_array(core.x).astype(np.float64)


def symmetric(P_upper: NDArray[np.floating]) -> NDArray[np.float64]:
    """The full covariance from the C storage (the stored upper triangle; the lower one is scratch)."""
    U = np.triu(np.asarray(P_upper, dtype=np.float64))
    return U + np.triu(U, 1).T


def _P(core: CoreC) -> NDArray[np.float64]:
    return symmetric(np.ctypeslib.as_array(core.P))


def _q(core: CoreC) -> NDArray[np.float64]:
    return np.ctypeslib.as_array(core.q_ref).astype(np.float64)


def _state(core: CoreC) -> EkfState:
    return EkfState(*_augmented(core, _x(core), _P(core)), _q(core))


def _augmented(core: CoreC, x: NDArray[np.float64], P: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(x, P) with the bias block appended in the reference's layout (entries 9 + i) when the core has one."""
    nb = int(core.n_bias)
    if nb <= 0:
        return x, P
    n = DIM + nb
    xa = np.empty(n)
    xa[:DIM] = x
    xa[DIM:] = np.ctypeslib.as_array(core.b)[:nb]
    Pa = np.empty((n, n))
    Pa[:DIM, :DIM] = P
    C = np.ctypeslib.as_array(core.Pxb)[:, :nb].astype(np.float64)
    Pa[:DIM, DIM:] = C
    Pa[DIM:, :DIM] = C.T
    Pa[DIM:, DIM:] = np.ctypeslib.as_array(core.Pbb)[:nb, :nb]
    return xa, Pa


def _inn(c: InnovationC) -> Innovation:
    return Innovation(float(c.nu), float(c.S), float(c.test_ratio), bool(c.accepted), REASONS[c.reason])


def _vec3(v: ArrayLike) -> Any:
    a = np.asarray(v, dtype=float).reshape(3).tolist()
    return _F3(*a)


def _rotors(r: RotorInput) -> RotorInputC:
    return RotorInputC(float(r.thrust_N), float(r.speed_sum_rad_s))


def rotor_input(omega_rad_s: ArrayLike, kappa_f_N_s2: float) -> RotorInput:
    """ekf_rotor_input (state.rotor_input)."""
    w = np.asarray(omega_rad_s, dtype=np.float32).reshape(-1)
    out = RotorInputC()
    library().ekf_rotor_input(_f(w.ctypes.data), int(w.size), float(kappa_f_N_s2), ctypes.byref(out))
    return RotorInput(float(out.thrust_N), float(out.speed_sum_rad_s))


def quat_to_rotation(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """ekf_quat_to_rotation (ekf.quat_to_rotation)."""
    q = (c_float * 4)(w, x, y, z)
    R = _F9()
    library().ekf_quat_to_rotation(q, R)
    return tuple(float(v) for v in R)


def exps_coefficients(phi: float) -> tuple[float, float]:
    """ekf_exps_coefficients (ekf.exps_coefficients)."""
    a, b = c_float(), c_float()
    library().ekf_exps_coefficients(float(phi), ctypes.byref(a), ctypes.byref(b))
    return float(a.value), float(b.value)


def sincos(x: float) -> tuple[float, float]:
    """The port's own float32 sin/cos approximation."""
    s, c = c_float(), c_float()
    library().ekf_sincosf(float(x), ctypes.byref(s), ctypes.byref(c))
    return float(s.value), float(c.value)


def predict(
    state: EkfState,
    imu: ImuSample,
    rotors: RotorInput,
    dt_s: float,
    params: EkfParams,
    *,
    on_ground: bool = False,
) -> EkfState:
    """ekf_predict (ekf.predict). Raises NumericalError (non-finite result) or ValueError (bad dt)."""
    core = _core_of(state)
    st = library().ekf_predict(
        ctypes.byref(core),
        _vec3(imu.gyro_rad_s),
        ctypes.byref(_rotors(rotors)),
        float(dt_s),
        ctypes.byref(params_struct(params)),
        int(bool(on_ground)),
    )
    if st == EKF_ERR_ARG:
        raise ValueError(f"predict: dt_s must be a finite positive number of seconds, got {dt_s!r}")
    if st != EKF_OK:
        raise NumericalError("predicted state is not finite")
    return _state(core)


def update_accel(
    state: EkfState,
    imu: ImuSample,
    rotors: RotorInput,
    dt_s: float,
    params: EkfParams,
    *,
    on_ground: bool = False,
) -> tuple[EkfState, tuple[Innovation, Innovation, Innovation]]:
    """ekf_update_accel (mm_accel.update_accel)."""
    core = _core_of(state)
    out = (InnovationC * 3)()
    library().ekf_update_accel(
        ctypes.byref(core),
        _vec3(imu.accel_m_s2),
        ctypes.byref(_rotors(rotors)),
        float(dt_s),
        ctypes.byref(params_struct(params)),
        int(bool(on_ground)),
        out,
    )
    inns = (_inn(out[0]), _inn(out[1]), _inn(out[2]))
    return (_state(core) if any(i.accepted for i in inns) else state), inns


def update_zero_velocity(
    state: EkfState, params: EkfParams
) -> tuple[EkfState, tuple[Innovation, Innovation, Innovation]]:
    """ekf_update_zero_velocity (mm_accel.update_zero_velocity). Raises NumericalError."""
    core = _core_of(state)
    out = (InnovationC * 3)()
    st = library().ekf_update_zero_velocity(ctypes.byref(core), ctypes.byref(params_struct(params)), out)
    if st != EKF_OK:
        raise NumericalError("innovation variance not positive")
    return _state(core), (_inn(out[0]), _inn(out[1]), _inn(out[2]))


def touchdown(state: EkfState, params: EkfParams) -> EkfState:
    """ekf_touchdown (mm_accel.touchdown)."""
    core = _core_of(state)
    library().ekf_touchdown(ctypes.byref(core), ctypes.byref(params_struct(params)))
    return _state(core)


def update_range(
    state: EkfState, range_m: float, anchor_W_m: ArrayLike, params: EkfParams, *, delay_s: float = 0.0,
    var_m2: float | None = None, bias_index: int | None = None,
) -> tuple[EkfState, Innovation]:
    """ekf_update_range (mm_uwb.update_range; ``var_m2`` default `params.uwb_var_m2`; ``bias_index`` the state
    index of the anchor's bias, None: the 9-state model)."""
    core = _core_of(state)
    out = InnovationC()
    library().ekf_update_range(
        ctypes.byref(core),
        float(range_m),
        _vec3(anchor_W_m),
        ctypes.byref(params_struct(params)),
        float(delay_s),
        float(params.uwb_var_m2 if var_m2 is None else var_m2),
        -1 if bias_index is None else int(bias_index),
        ctypes.byref(out),
    )
    inn = _inn(out)
    return (_state(core) if inn.accepted else state), inn


def scalar_update(
    x: ArrayLike, P: ArrayLike, idx: tuple[int, ...], h: tuple[float, ...], nu: float, r: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """ekf_scalar_update (ekf.scalar_update); unchanged inputs when s ≤ 0."""
    core = _core_of(x=x, P=P, q=(1.0, 0.0, 0.0, 0.0))
    s = c_float()
    st = library().ekf_scalar_update(
        ctypes.byref(core),
        (c_uint8 * len(idx))(*idx),
        (c_float * len(h))(*h),
        len(idx),
        float(nu),
        float(r),
        ctypes.byref(s),
    )
    if st == EKF_ERR_ARG:
        raise ValueError(f"scalar_update: column index out of range: {idx}")
    if st != EKF_OK:
        return np.asarray(x, dtype=float), np.asarray(P, dtype=float), float(s.value)
    return _x(core), _P(core), float(s.value)


def sequential_update3(
    x: ArrayLike,
    P: ArrayLike,
    c0: int,
    H: tuple[float, ...],
    nu: tuple[float, float, float],
    r: tuple[float, float, float],
):
    """ekf_sequential_update3 (ekf.sequential_update3). Raises NumericalError."""
    core = _core_of(x=x, P=P, q=(1.0, 0.0, 0.0, 0.0))
    s, nus = _F3(), _F3()
    st = library().ekf_sequential_update3(ctypes.byref(core), int(c0), _F9(*H), _F3(*nu), _F3(*r), s, nus)
    if st == EKF_ERR_ARG:
        raise ValueError(f"sequential_update3: block start {c0} out of range")
    if st != EKF_OK:
        raise NumericalError("innovation variance not positive")
    return _x(core), _P(core), tuple(float(v) for v in s), tuple(float(v) for v in nus)


def reset_attitude(x: ArrayLike, P: ArrayLike, q_ref: ArrayLike, params: EkfParams):
    """ekf_reset_attitude (ekf.reset_attitude) → (x, P, q_ref)."""
    core = _core_of(x=x, P=P, q=q_ref)
    library().ekf_reset_attitude(ctypes.byref(core), ctypes.byref(params_struct(params)))
    return _x(core), _P(core), _q(core)


def finalize(P: ArrayLike, params: EkfParams, *, ceiling: bool = False) -> NDArray[np.float64]:
    """ekf_finalize (ekf.finalize). Raises NumericalError on a non-finite diagonal."""
    core = _core_of(x=np.zeros(DIM), P=P, q=(1.0, 0.0, 0.0, 0.0))
    if (
        library().ekf_finalize(ctypes.byref(core), ctypes.byref(params_struct(params)), int(ceiling))
        != EKF_OK
    ):
        raise NumericalError("covariance is not finite")
    return _P(core)


def check_state(state: EkfState, params: SupervisorParams) -> Fault | None:
    """ekf_check_state (supervisor.check_state)."""
    f = library().ekf_check_state(ctypes.byref(_core_of(state)), ctypes.byref(params_struct(params)))
    return FAULTS[f]


def multilaterate(
    anchors_W_m: ArrayLike,
    ranges_m: ArrayLike,
    *,
    sigma_m: float = 0.25,
    x0_W_m: ArrayLike | None = None,
    max_iterations: int = 20,
    max_residual_m: float = 0.5,
    z_min_m: float | None = None,
    coplanar_side: float = 1.0,
    coplanar_prior_std_m: float = 1.0,
) -> MultilaterationResult:
    """ekf_multilaterate (init.multilaterate; coplanar anchors: the fix on the `coplanar_side` of their plane)."""
    p = np.ascontiguousarray(anchors_W_m, dtype=np.float32)
    r = np.ascontiguousarray(ranges_m, dtype=np.float32)
    if p.ndim != 2 or p.shape[1] != 3 or r.shape != (p.shape[0],):
        raise ValueError(
            f"multilaterate: expected anchors (A, 3) and ranges (A,), got {p.shape} and {r.shape}"
        )
    out = MultilaterationC()
    x0 = None if x0_W_m is None else _vec3(x0_W_m)
    zm = None if z_min_m is None else ctypes.byref(c_float(z_min_m))
    st = library().ekf_multilaterate(
        _f(p.ctypes.data),
        _f(r.ctypes.data),
        p.shape[0],
        float(sigma_m),
        x0,
        int(max_iterations),
        float(max_residual_m),
        zm,
        float(coplanar_side),
        float(coplanar_prior_std_m),
        ctypes.byref(out),
    )
    if st != EKF_OK:
        raise ValueError("multilaterate: needs 4 to 8 finite anchors and ranges")
    return MultilaterationResult(
        np.array(out.pos_W_m[:], dtype=float),
        np.array([row[:] for row in out.cov_m2], dtype=float),
        float(out.residual_rms_m),
        int(out.iterations),
        bool(out.ok),
    )


def attitude_from_accel(accel_mean_m_s2: ArrayLike, yaw_rad: float) -> NDArray[np.float64]:
    """ekf_attitude_from_accel (init.attitude_from_accel)."""
    q = (c_float * 4)()
    if library().ekf_attitude_from_accel(_vec3(accel_mean_m_s2), float(yaw_rad), q) != EKF_OK:
        raise ValueError(
            f"attitude_from_accel: expected a finite non-zero specific force (3,), got {accel_mean_m_s2!r}"
        )
    return np.array(q[:], dtype=float)


def initial_state(
    pos_W_m: ArrayLike,
    pos_cov_m2: ArrayLike,
    q_WB: ArrayLike,
    *,
    init: InitParams,
    params: EkfParams,
    tilt_std_rad: float,
    vel_B_m_s: ArrayLike = (0.0, 0.0, 0.0),
    vel_std_m_s: float | None = None,
    yaw_std_rad: float | None = None,
) -> EkfState:
    """ekf_initial_state (init.initial_state)."""
    core = CoreC()
    cov = np.ascontiguousarray(pos_cov_m2, dtype=np.float32).reshape(3, 3)
    q = (c_float * 4)(*np.asarray(q_WB, dtype=float).tolist())
    library().ekf_initial_state(
        ctypes.byref(core),
        _vec3(pos_W_m),
        _f(cov.ctypes.data),
        q,
        ctypes.byref(params_struct(init)),
        ctypes.byref(params_struct(params)),
        float(tilt_std_rad),
        _vec3(vel_B_m_s),
        -1.0 if vel_std_m_s is None else float(vel_std_m_s),
        -1.0 if yaw_std_rad is None else float(yaw_std_rad),
    )
    return _state(core)


# ------------------------------------------------------------------------------------------------------
# (b) the runtime class, interface of companion.estimation.Ekf
# ------------------------------------------------------------------------------------------------------
class _MonitorView:
    """What the runtime reads of `HealthMonitor` (`resets`, `accepted`, `rejected`), from the C side."""

    def __init__(self, owner: CEkf) -> None:
        self._owner = owner

    @property
    def resets(self) -> dict[str, int]:
        # the resets alone (ODOMETRY's reset_counter reads them at 50 Hz): not the whole health snapshot
        return self._owner.resets()

    @property
    def accepted(self) -> dict[str, int]:
        return dict(self._owner.health().accepted)

    @property
    def rejected(self) -> dict[str, int]:
        return dict(self._owner.health().rejected)


def _resets_of(h: HealthC) -> dict[str, int]:
    """The resets by fault (the reference's `HealthMonitor.resets`: faults with a count only) of a HealthC."""
    return {FAULTS[i].value: int(h.resets[i]) for i in range(1, N_FAULTS) if h.resets[i]}  # type: ignore


def _clamp_t(t_us: int) -> int:
    return max(-(2**62), min(2**62, int(t_us)))


class CEkf:
    """The C port as a drop-in for `companion.estimation.Ekf` (``filter="ekf"`` only; no UKFA in C).

    Parameters
    ----------
    config : EstimatorConfig
    filter : "ekf"
    record_ranges : bool — keep every applied range in `range_record` (as the reference)
    """

    backend = "c"

    def __init__(
        self, config: EstimatorConfig | None = None, *, filter: str = "ekf", record_ranges: bool = False
    ) -> None:
        if filter != "ekf":
            raise ValueError(f"filter: the C port implements the EKF only, got {filter!r}")
        self.config = EstimatorConfig() if config is None else config
        self.params = self.config.ekf
        self.anchors = self.config.anchors_W_m
        lib = self._lib = library()
        sizes = layout()
        self._buf = ctypes.create_string_buffer(sizes["ekf_t"])
        self._ptr = ctypes.cast(self._buf, c_void_p)
        self._cfg = config_struct(self.config)
        if lib.ekf_init(self._ptr, ctypes.byref(self._cfg)) != EKF_OK:
            raise ValueError(
                "EstimatorConfig outside the C port's capacities "
                f"({', '.join(f'{k} = {v}' for k, v in CAP.items())})"
            )
        off = sizes["ekf_t.core"]
        base = ctypes.addressof(self._buf)
        self._core = CoreC.from_address(base + off)
        self._initialised = c_uint8.from_address(base + sizes["ekf_t.initialised"])
        self._phase = c_int32.from_address(base + sizes["ekf_t.phase"])
        self._t = c_int64.from_address(base + sizes["ekf_t.t_us"])
        self._last_range = InnovationC.from_address(base + sizes["ekf_t.last_range_innovation"])
        self._x_view = np.ctypeslib.as_array(self._core.x)
        self._P_view = np.ctypeslib.as_array(self._core.P)
        self._q_view = np.ctypeslib.as_array(self._core.q_ref)
        self._g, self._a = _F3(), _F3()
        self._n_rotors = self.params.vehicle.n_rotors
        self._w = (c_float * self._n_rotors)()
        self._push_imu = lib.ekf_push_imu
        self._push_imu_block = lib.ekf_push_imu_block
        self._blk_cap = 64  # the block path's float32 input buffers (grown for a longer block)
        self._blk_t, self._blk_g, self._blk_a = (c_int64 * 64)(), (c_float * 192)(), (c_float * 192)()
        self._push_range = lib.ekf_push_range
        self._push_esc = lib.ekf_push_esc
        self.range_record: list[tuple[int, int, float, bool, float, float, str]] | None = (
            [] if record_ranges else None
        )
        self._hook = _HOOK(self._on_range) if record_ranges else None
        if self._hook is not None:
            lib.ekf_set_range_hook(self._ptr, self._hook, None)
        self.monitor = _MonitorView(self)
        self._gen = 0  # bumped by every call that can change the filter state (push_imu)
        self._state_cache: tuple[int, EkfState | None] = (-1, None)
        self._est_cache: tuple[int, Estimate | None] = (-1, None)

    # ---- inputs --------------------------------------------------------------------------------------
    def push_esc(self, t_us: int, omega_rad_s: ArrayLike) -> bool:
        """Latest ESC rotor speeds (magnitudes, rad/s); held until the next sample."""
        w = omega_rad_s.tolist() if isinstance(omega_rad_s, np.ndarray) else list(omega_rad_s)  # type: ignore
        try:
            vals = [float(v) for v in w]
        except (TypeError, ValueError):
            self._lib.ekf_reject(self._ptr, 3, REASONS.index(Reason.BAD_SHAPE), -1)
            return False
        if len(vals) != self._n_rotors:
            arr = (c_float * max(len(vals), 1))(*[_to_f32(v) for v in vals])
            return bool(self._push_esc(self._ptr, _clamp_t(t_us), arr, len(vals)))
        buf = self._w
        for i, v in enumerate(vals):
            buf[i] = _to_f32(v)
        return bool(self._push_esc(self._ptr, _clamp_t(t_us), buf, self._n_rotors))

    def push_range(self, t_us: int, anchor: int, range_m: float, std_m: float = math.nan) -> Reason:
        """Queue one UWB range; `Reason.NONE` if queued, else the (counted) rejection reason. ``std_m``, the
        radio's reported 1-sigma (NaN: unknown), sets the range's variance with `UwbNoise.REPORTED`: the noise
        model is the reference's `EkfParams.range_var_m2` (one copy), the C filter takes the variance per range."""
        a = int(anchor)
        if not -(2**31) <= a < 2**31:
            a = -1
        try:
            std_m = float(std_m)
        except (TypeError, ValueError):
            std_m = math.nan
        var = self.params.range_var_m2(std_m)
        return REASONS[self._push_range(self._ptr, _clamp_t(t_us), a, _to_f32(float(range_m)), _to_f32(var))]

    def set_landed(self, landed: bool | None) -> None:
        """Override the thrust-based ground detection; None = automatic."""
        self._lib.ekf_set_landed(self._ptr, -1 if landed is None else (1 if landed else 0))

    def push_imu(self, t_us: int, gyro_rad_s: ArrayLike, accel_m_s2: ArrayLike) -> bool:
        """Run one filter tick at the IMU time stamp. False if the sample was rejected."""
        g = gyro_rad_s.tolist() if isinstance(gyro_rad_s, np.ndarray) else gyro_rad_s
        a = accel_m_s2.tolist() if isinstance(accel_m_s2, np.ndarray) else accel_m_s2
        try:
            if len(g) != 3 or len(a) != 3:  # type: ignore[arg-type]
                raise ValueError
            gb, ab = self._g, self._a
            gb[0], gb[1], gb[2] = (_to_f32(float(v)) for v in g)  # type: ignore[union-attr]
            ab[0], ab[1], ab[2] = (_to_f32(float(v)) for v in a)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            self._lib.ekf_reject(self._ptr, 0, REASONS.index(Reason.BAD_SHAPE), -1)
            return False
        self._gen += 1
        return bool(self._push_imu(self._ptr, _clamp_t(t_us), gb, ab))

    def push_imu_block(self, t_us: ArrayLike, gyro_rad_s: ArrayLike, accel_m_s2: ArrayLike,
                       esc: Sequence[tuple[int, int, ArrayLike]] = ()) -> BlockResult:
        """A block of IMU samples (`Ekf.push_imu_block`: ``t_us`` (N,), gyro and accel (N, 3), ESC speeds
        ``(k, t_us, omega)`` pushed before sample k): one ``ekf_push_imu_block`` call per run of samples between
        ESC pushes, each sample exactly as `push_imu` (the same float32 inputs, in buffers kept by this object).
        Blocks shorter than `_C_BLOCK_MIN` samples, and input the buffers cannot take (a wrong shape, a value that
        is no number), go through `push_imu` sample by sample (which rejects and counts bad samples)."""
        ts = t_us.tolist() if isinstance(t_us, np.ndarray) else list(t_us)  # type: ignore[union-attr]
        gs = gyro_rad_s.tolist() if isinstance(gyro_rad_s, np.ndarray) else list(gyro_rad_s)  # type: ignore
        as_ = accel_m_s2.tolist() if isinstance(accel_m_s2, np.ndarray) else list(accel_m_s2)  # type: ignore
        n = len(ts)
        if n < _C_BLOCK_MIN:      # short blocks: per sample is cheaper than filling the buffers (same result)
            return self._push_imu_each(ts, gs, as_, esc)
        if n > self._blk_cap:
            self._blk_cap = cap = max(n, 2 * self._blk_cap)
            self._blk_t, self._blk_g, self._blk_a = (c_int64 * cap)(), (c_float * (3 * cap))(), \
                (c_float * (3 * cap))()
        tb, gb, ab = self._blk_t, self._blk_g, self._blk_a
        f32 = _to_f32
        try:
            if len(gs) != n or len(as_) != n:
                raise ValueError
            for k in range(n):
                g, a = gs[k], as_[k]
                if len(g) != 3 or len(a) != 3:
                    raise ValueError
                tb[k] = _clamp_t(ts[k])
                j = 3 * k
                gb[j], gb[j + 1], gb[j + 2] = f32(float(g[0])), f32(float(g[1])), f32(float(g[2]))
                ab[j], ab[j + 1], ab[j + 2] = f32(float(a[0])), f32(float(a[1])), f32(float(a[2]))
        except (TypeError, ValueError):
            return self._push_imu_each(ts, gs, as_, esc)
        at, ag, aa = ctypes.addressof(tb), ctypes.addressof(gb), ctypes.addressof(ab)
        esc_bad = used = 0
        k0 = 0
        for k, t_e, w in (*esc, (n, None, None)):
            k = min(max(int(k), k0), n)
            if k > k0:
                self._gen += 1
                used += int(self._push_imu_block(self._ptr, k - k0, at + 8 * k0, ag + 12 * k0, aa + 12 * k0))
                k0 = k
            if t_e is not None and not self.push_esc(t_e, w):
                esc_bad += 1
        return BlockResult(n - used, esc_bad)

    def _push_imu_each(self, t_us: Any, gyro_rad_s: Any, accel_m_s2: Any,
                       esc: Sequence[tuple[int, int, ArrayLike]]) -> BlockResult:
        """`push_imu_block` one sample at a time (malformed input: each sample rejected and counted as per
        sample)."""
        ts, gs, as_ = list(t_us), list(gyro_rad_s), list(accel_m_s2)
        if not len(ts) == len(gs) == len(as_):
            raise ValueError(f"push_imu_block: {len(ts)} stamps, {len(gs)} gyro and {len(as_)} accelerometer "
                             "samples")
        ev = sorted(esc, key=lambda e: e[0])
        imu_bad = esc_bad = 0
        j = 0
        for k in range(len(ts)):
            while j < len(ev) and ev[j][0] <= k:
                esc_bad += not self.push_esc(ev[j][1], ev[j][2])
                j += 1
            imu_bad += not self.push_imu(ts[k], gs[k], as_[k])
        for e in ev[j:]:
            esc_bad += not self.push_esc(e[1], e[2])
        return BlockResult(imu_bad, esc_bad)

    # ---- outputs -------------------------------------------------------------------------------------
    @property
    def t_us(self) -> int | None:
        t = int(self._t.value)
        return None if t == -(2**63) else t

    @property
    def phase(self) -> Phase:
        return PHASES[self._phase.value]

    @property
    def initialised(self) -> bool:
        """Whether the filter has a state (`Ekf.initialised`), without building it (`state` copies the C storage
        into float64 arrays and the full covariance: the runtime asks at 500 Hz)."""
        return bool(self._initialised.value)

    @property
    def state(self) -> EkfState | None:
        """The filter state as float64 copies (None before initialisation); built when read and cached until the
        next IMU sample, like `estimate` (its arrays read-only: every reader gets the same object; a build costs
        about 12 µs)."""
        gen, cached = self._state_cache
        if gen == self._gen:
            return cached
        st = None
        if self._initialised.value:
            x, P = _augmented(self._core, self._x_view.astype(np.float64), symmetric(self._P_view))
            q = self._q_view.astype(np.float64)
            for arr in (x, P, q):
                arr.flags.writeable = False
            st = EkfState(x, P, q)
        self._state_cache = (self._gen, st)
        return st

    def anchor_biases(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(b̂, σ_b) per anchor, m (`Ekf.anchor_biases`); None when the bias states are off or before
        initialisation."""
        n_a = self.anchors.shape[0]
        b, sd = (c_float * CAP["EKF_MAX_ANCHORS"])(), (c_float * CAP["EKF_MAX_ANCHORS"])()
        n = int(self._lib.ekf_anchor_biases(self._ptr, b, sd))
        if n <= 0:
            return None
        return np.array(b[:n_a], dtype=float), np.array(sd[:n_a], dtype=float)

    @property
    def last_innovations(self) -> dict[str, Innovation]:
        inn = self._last_range
        return {} if math.isnan(inn.nu) and not inn.accepted and inn.reason == 0 else {"uwb": _inn(inn)}

    def estimate(self) -> Estimate | None:
        """The current estimate, or None before initialisation; built when read and cached until the next IMU
        sample (its arrays read-only: every reader gets the same object)."""
        gen, cached = self._est_cache
        if gen == self._gen:
            return cached
        e = EstimateC()
        if not self._lib.ekf_get_state(self._ptr, ctypes.byref(e)):
            est = None
        else:
            # the struct's floats (position, the port's own R ρ, ρ, q, P) in one float64 array (float32 -> float64
            # is exact), read-only, the fields as views of it; the covariances, computed when read, follow P's flag
            f = np.frombuffer(e, dtype=np.float32, count=_EST_FLOATS, offset=_EST_OFFSET).astype(float)
            f.flags.writeable = False
            est = Estimate(int(e.t_us), f[0:3], f[3:6], f[6:9], f[9:13], f[13:].reshape(DIM, DIM), PHASES[e.phase])
        self._est_cache = (self._gen, est)
        return est

    def health(self) -> HealthSummary:
        """The health snapshot at the current filter time (a `HealthSummary`, as the reference)."""
        h = HealthC()
        self._lib.ekf_health(self._ptr, ctypes.byref(h))
        rejected = {}
        for s, sensor in enumerate(codegen.SENSORS):
            row = h.rejected[s]
            for r, reason in enumerate(REASONS):
                if row[r]:
                    rejected[f"{sensor}:{reason.value}"] = int(row[r])
        resets = _resets_of(h)
        anchors = tuple(
            AnchorHealth(
                i, bool(a.active), float(a.age_s), int(a.accepted), int(a.rejected), float(a.last_test_ratio)
            )
            for i, a in enumerate(h.anchors[: h.n_anchors])
        )
        flags = tuple(f.value for i, f in enumerate(FLAGS) if h.flags & (1 << i))
        return HealthSummary(
            t_us=int(h.t_us),
            initialised=bool(h.initialised),
            phase=PHASES[h.phase].value,
            mode=list(Mode)[h.mode].value,
            pos_std_m=tuple(float(v) for v in h.pos_std_m),  # type: ignore
            vel_std_m_s=tuple(float(v) for v in h.vel_std_m_s),  # type: ignore[arg-type]
            att_std_rad=tuple(float(v) for v in h.att_std_rad),  # type: ignore[arg-type]
            range_test_ratio=float(h.range_test_ratio),
            range_nis_mean=float(h.range_nis_mean),
            accel_test_ratio=tuple(float(v) for v in h.accel_test_ratio),  # type: ignore[arg-type]
            accepted={"imu": int(h.accepted[0]), "accel": int(h.accepted[1]), "uwb": int(h.accepted[2])},
            rejected=rejected,
            resets=resets,
            anchors=anchors,
            active_anchors=int(h.active_anchors),
            flags=flags,
        )

    def resets(self) -> dict[str, int]:
        """The estimator resets by fault, as in `health` (``resets``), without building the rest of it."""
        h = HealthC()
        self._lib.ekf_health(self._ptr, ctypes.byref(h))
        return _resets_of(h)

    # ---- internals -----------------------------------------------------------------------------------
    def _on_range(self, _ctx: Any, rec_p: Any) -> None:
        rec = rec_p.contents
        if self.range_record is not None:
            self.range_record.append(
                (
                    int(rec.t_us),
                    int(rec.anchor),
                    float(rec.range_m),
                    bool(rec.accepted),
                    float(rec.nu),
                    float(rec.S),
                    REASONS[rec.reason].value,
                )
            )

    def state_views(self) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
        """Live float32 views (x, P, q_ref) into the C struct (no copy; valid while this object lives).
        P: only its upper triangle is maintained (`symmetric` gives the full matrix)."""
        return self._x_view, self._P_view, self._q_view


#: The shortest block `CEkf.push_imu_block` hands to ``ekf_push_imu_block``: below it `push_imu` per sample is the
#: cheaper path (bench_estimation, synthetic hover: blocks of 2 0.80×, of 8 1.15×, of 32 1.29× per-sample push_imu).
_C_BLOCK_MIN = 8


def _to_f32(v: float) -> float:
    """v as the float32 the C side receives (ctypes would raise nothing but round; clamp ±inf explicitly)."""
    if v != v or -F32_MAX <= v <= F32_MAX:
        return v
    return math.inf if v > 0 else -math.inf


# keep Enum imported for type checkers of _fill's callers
_ = (Enum, GateMode, QDiscretisation)


def c_estimator(config: EstimatorConfig, *, filter: str = "ekf") -> CEkf:
    """The C port as the companion runtime's estimator backend (ranges recorded, as the reference's factory
    `companion.runtime.estimators.python_estimator`); the launcher injects it for ``--estimator c``."""
    return CEkf(config, filter=filter, record_ranges=True)


def replay(
    log: Any,
    config: EstimatorConfig | None = None,
    *,
    record_t_us: NDArray[np.int64] | None = None,
    health_every_s: float = 1.0,
    t_end_us: int | None = None,
    record_ranges: bool = False,
    estimator: Callable[[EstimatorConfig], Any] | None = None,
) -> ReplayResult:
    """`companion.estimation.replay.replay` with the C backend (or any `estimator(config)` factory): the same
    stream merge and records, so `evaluate` applies unchanged."""
    from companion.estimation.replay import replay as replay_reference

    def make(cfg: EstimatorConfig) -> Any:
        return CEkf(cfg, record_ranges=record_ranges) if estimator is None else estimator(cfg)

    return replay_reference(log, config, record_t_us=record_t_us, health_every_s=health_every_s,
                            t_end_us=t_end_us, estimator=make)
