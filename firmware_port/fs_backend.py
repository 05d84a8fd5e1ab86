"""ctypes binding of the C failsafe port (``include/fs.h``) with the Python reference's signatures.

Mirrors `companion.failsafe` 1:1 (float32 inside): `LateralEstimatorC` has the methods and the state of
`companion.failsafe.LateralEstimator` (``propagate``, ``apply_update``, ``reset``, ``set_bias``,
``estimate``) and returns the same `LateralEstimate`; `emergency_command` returns a `RateThrustCommand`;
`step` is `companion.failsafe.supervisor.step` on the C switching logic and returns the same
`SupervisorState` / `SupervisorActions` (the events carry no ``detail`` text: the C port reports the row and
the reason only). The parameter structs are built from the dataclasses with the field list that generates
``fs_generated.h`` (`codegen.fs_struct_fields`). Inputs are validated here (clear ``ValueError``) before they
reach C.

`relaxed_hover_tick` is `companion.failsafe.relaxed_hover_tick` on the C [P3] relaxed-hover controller
(``include/fs_relaxed.h``): the Python failure table is converted once per table (`codegen.rh_table_values`)
and the `RelaxedHoverMemory` / `MotorCommand` types are returned.

`GlrDetectorC` is `companion.failsafe.propeller_loss.GlrPropellerLossDetector` on the C port (``include/fs_glr.h``;
single-propeller hypotheses): ``advance``, ``step``, ``failed``, ``threshold``, ``reset_motor_model`` and the ESC
current cross-check (``note_esc_current``, the ``current`` parameters: `EscCurrentParams`).

The runtime selects these cores with ``[failsafe] implementation = "c"`` (``--failsafe-impl c``): the launcher
builds them (`launcher.estimators.c_failsafe_cores`); the companion never imports this module.
"""

from __future__ import annotations

import ctypes
import math
from ctypes import POINTER, Structure, c_float, c_int32, c_uint8, c_uint32
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.failsafe.emergency_controller import RateThrustCommand
from companion.failsafe.lateral_estimator import LateralEstimate, OffboardUpdate
from companion.failsafe.params import (
    EmergencyParams,
    GlrDetectorParams,
    LateralEstimatorParams,
    PropellerLossParams,
    RelaxedHoverParams,
    SupervisorParams,
)
from companion.failsafe.propeller_loss import EscCurrentParams
from companion.failsafe.relaxed_hover import (
    MotorCommand,
    PositionReference,
    RelaxedHoverMemory,
    RelaxedHoverPhase,
    VehicleState,
)
from companion.failsafe.supervisor import (
    Controller,
    Mode,
    Reason,
    SupervisorActions,
    SupervisorInputs,
    SupervisorState,
    TransitionEvent,
)

from . import backend as _backend
from . import codegen

__all__ = [
    "FailureTableC",
    "GlrDetectorC",
    "LateralEstimatorC",
    "default_table",
    "relaxed_hover_tick",
    "table_struct",
    "emergency_command",
    "library",
    "moment_accel_from_forces",
    "params_struct",
    "rate_loop_accel",
    "step",
]

DELAY_STEPS_MAX = codegen.FS_CAPACITIES["FS_DELAY_STEPS_MAX"]
RELAXED_CASES_MAX = codegen.FS_CAPACITIES["FS_RELAXED_CASES_MAX"]
PROPELLERS_MAX = codegen.FS_CAPACITIES["FS_PROPELLERS_MAX"]
ROW_COUNT = len(codegen._fsup.TRANSITIONS)
_MODES = list(Mode)
_CONTROLLERS = list(Controller)
_REASONS = list(Reason)


def _ctype(f: codegen.Field) -> Any:
    base = {"float": c_float, "int32": c_int32, "bool": c_uint8, "uint32": c_uint32}.get(f.kind, c_int32)
    return base * f.length if f.length else base


def _struct(cname: str, cls: type) -> type[Structure]:
    fields = [(f.name, _ctype(f)) for f in codegen.fs_struct_fields(cls)]
    return type(cname, (Structure,), {"_fields_": fields})


_PARAM_TYPES = {cls: _struct(cname, cls) for cname, cls in (*codegen.FS_STRUCTS,
                                                             ("fs_relaxed_hover_params_t", RelaxedHoverParams))}
LateralParamsC = _PARAM_TYPES[LateralEstimatorParams]
EmergencyParamsC = _PARAM_TYPES[EmergencyParams]
SupervisorParamsC = _PARAM_TYPES[SupervisorParams]


class OffboardUpdateC(Structure):
    _fields_ = [(n, c_float) for n in ("velocity_x_m_s", "velocity_y_m_s", "pitch_rad", "roll_rad", "yaw_rad",
                                        "height_m")]


_ESTIMATE_FLOATS = ("roll_rad", "pitch_rad", "yaw_rad", "roll_rate_rad_s", "pitch_rate_rad_s", "velocity_x_m_s",
                    "velocity_y_m_s", "height_m")


class LateralEstimateC(Structure):
    _fields_ = [*((n, c_float) for n in _ESTIMATE_FLOATS), ("steps_since_update", c_int32)]


class LateralEstimatorStateC(Structure):
    """``fs_lateral_estimator_t``: the state of `LateralEstimator`, same layout."""

    _fields_ = [
        ("params", LateralParamsC),
        ("bias_rad_s", c_float * 3),
        ("rate", c_float * 2),
        ("angle", c_float * 2),
        ("vel", c_float * 2),
        ("yaw", c_float),
        ("height", c_float),
        ("steps_since_update", c_int32),
        ("hist", (c_float * 5) * DELAY_STEPS_MAX),
        ("hist_size", c_int32),
        ("head", c_int32),
        ("filled", c_int32),
    ]


class RateThrustCommandC(Structure):
    _fields_ = [("body_rate_rad_s", c_float * 3), ("collective_m_s2", c_float), ("roll_des_rad", c_float),
                ("pitch_des_rad", c_float)]


class SupervisorInputsC(Structure):
    _fields_ = [
        ("positioning_ok", c_uint8),
        ("last_ground_command_s", c_float),
        ("last_update_s", c_float),
        ("last_data_s", c_float),
        ("roll_rad", c_float),
        ("pitch_rad", c_float),
        ("speed_m_s", c_float),
        ("height_m", c_float),
        ("failed_propellers", c_uint32),
        ("airborne", c_uint8),
        ("armed", c_uint8),
        ("inputs_late", c_uint8),
    ]


class SupervisorStateC(Structure):
    _fields_ = [("mode", c_int32), ("entered_s", c_float), ("deadline_s", c_float), ("reason", c_int32),
                ("failed_propellers", c_uint32), ("descent_height_m", c_float), ("on_time_since_s", c_float)]


class TransitionEventC(Structure):
    _fields_ = [("time_s", c_float), ("from_mode", c_int32), ("to_mode", c_int32), ("reason", c_int32),
                ("row", c_int32)]


class SupervisorActionsC(Structure):
    _fields_ = [
        ("mode", c_int32),
        ("controller", c_int32),
        ("motors_off", c_uint8),
        ("descent_accel_m_s2", c_float),
        ("failed_propellers", c_uint32),
        ("time_left_s", c_float),
        ("n_events", c_int32),
        ("events", TransitionEventC * ROW_COUNT),
    ]


RH_ROTORS_MAX = codegen.RH_CAPACITIES["FS_RH_ROTORS_MAX"]
RH_INPUTS_MAX = codegen.RH_CAPACITIES["FS_RH_INPUTS_MAX"]
RH_CASES_MAX = codegen.RH_CAPACITIES["FS_RH_CASES_MAX"]
RelaxedHoverParamsC = _PARAM_TYPES[RelaxedHoverParams]
_RH_CTYPES = {"uint32_t": c_uint32, "int32_t": c_int32, "float": c_float}
_RH_DIMS = {"active": (RH_ROTORS_MAX,), "f_bar_N": (RH_ROTORS_MAX,), "kappa_f": (RH_ROTORS_MAX,),
            "gain": (RH_INPUTS_MAX, 5), "input_map": (RH_ROTORS_MAX, RH_INPUTS_MAX)}


def _rh_type(name: str, ctype: str, shape: tuple[int, ...]) -> Any:
    t = _RH_CTYPES[ctype]
    for d in reversed(_RH_DIMS.get(name, shape)):
        t = t * d
    return t


class FailureCaseC(Structure):
    """``fs_failure_case_t`` (fields: `codegen.RH_CASE_FIELDS`)."""

    _fields_ = [(n, _rh_type(n, ct, sh)) for n, ct, sh, _ in codegen.RH_CASE_FIELDS]


_RH_SPIN_MAX, _RH_SPIN_GAINS = codegen.RH_SPIN_UP["FS_RH_SPIN_UP_MAX"], codegen.RH_SPIN_UP["FS_RH_SPIN_UP_GAINS"]


class FailureTableC(Structure):
    """``fs_failure_table_t``: the airframe's numbers and its failure cases."""

    _fields_ = [("n_rotors", c_int32), ("n_cases", c_int32), ("mass_kg", c_float), ("gravity_m_s2", c_float),
                ("thrust_min_N", c_float), ("thrust_max_N", c_float), ("cases", FailureCaseC * RH_CASES_MAX),
                ("n_spin_up_schedules", c_int32),
                ("spin_up_rate_rad_s", (c_float * _RH_SPIN_GAINS) * _RH_SPIN_MAX),
                ("spin_up_gain", ((c_float * 5) * _RH_SPIN_GAINS) * _RH_SPIN_MAX)]


class VehicleStateC(Structure):
    _fields_ = [("position_m", c_float * 3), ("velocity_m_s", c_float * 3), ("R_WB", (c_float * 3) * 3),
                ("body_rate_rad_s", c_float * 3)]


class PositionReferenceC(Structure):
    _fields_ = [("position_m", c_float * 3), ("velocity_m_s", c_float * 3), ("accel_m_s2", c_float * 3),
                ("has_vertical_accel", c_uint8), ("vertical_accel_m_s2", c_float),
                ("use_position_feedback", c_uint8)]


class RelaxedMemoryC(Structure):
    _fields_ = [("position_error_integral_m_s", c_float * 3), ("phase", c_int32), ("in_band_s", c_float),
                ("has_spin_up_failed", c_uint8), ("spin_up_failed", c_uint32)]


class MotorCommandC(Structure):
    _fields_ = [("failed_set", c_uint32), ("thrust_N", c_float * RH_ROTORS_MAX),
                ("speed_rad_s", c_float * RH_ROTORS_MAX), ("saturated", c_uint8), ("total_thrust_N", c_float),
                ("n_des_W", c_float * 3), ("xi", c_float * 5), ("n_inputs", c_int32),
                ("u_N", c_float * RH_INPUTS_MAX), ("accel_des_m_s2", c_float * 3)]


_DEFAULT_SUPERVISOR = SupervisorParams()
_declared: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """The host library with the ``fs_*`` signatures declared."""
    global _declared
    lib = _backend.library()
    if _declared is lib:
        return lib
    P_f = POINTER(c_float)
    P_est = POINTER(LateralEstimatorStateC)
    P_e = POINTER(LateralEstimateC)
    P_u = POINTER(OffboardUpdateC)
    sigs: dict[str, tuple[Any, list[Any]]] = {
        "fs_lateral_estimator_init": (c_int32, [P_est, POINTER(LateralParamsC), P_f]),
        "fs_lateral_estimator_set_bias": (None, [P_est, P_f]),
        "fs_lateral_estimator_reset": (None, [P_est, P_u, P_f]),
        "fs_lateral_estimator_estimate": (None, [P_est, P_e]),
        "fs_lateral_estimator_propagate": (None, [P_est, P_f, P_f, c_float, P_e]),
        "fs_lateral_estimator_apply_update": (c_int32, [P_est, P_u, c_int32, P_e]),
        "fs_rate_loop_accel": (None, [P_f, P_f, c_float, P_f]),
        "fs_moment_accel_from_forces": (None, [P_f, POINTER(LateralParamsC), P_f]),
        "fs_emergency_command": (None, [P_e, POINTER(EmergencyParamsC), c_int32, POINTER(RateThrustCommandC)]),
        "fs_supervisor_initial_state": (None, [POINTER(SupervisorStateC), c_float]),
        "fs_supervisor_step": (
            None,
            [POINTER(SupervisorStateC), POINTER(SupervisorInputsC), c_float, POINTER(SupervisorParamsC),
             POINTER(SupervisorActionsC)],
        ),
        "fs_relaxed_hover_tick": (
            c_int32,
            [POINTER(FailureTableC), c_uint32, POINTER(RelaxedMemoryC), POINTER(VehicleStateC),
             POINTER(PositionReferenceC), POINTER(RelaxedHoverParamsC), c_float, POINTER(MotorCommandC)],
        ),
        "fs_relaxed_find_case": (c_int32, [POINTER(FailureTableC), c_uint32]),
        "fs_relaxed_hover_params_default": (None, [POINTER(RelaxedHoverParamsC)]),
        "fs_lateral_estimator_params_default": (None, [POINTER(LateralParamsC)]),
        "fs_emergency_params_default": (None, [POINTER(EmergencyParamsC)]),
        "fs_supervisor_params_default": (None, [POINTER(SupervisorParamsC)]),
    }
    _backend.declare_signatures(lib, sigs)
    _declared = lib
    return lib


# ------------------------------------------------------------------------------------------------------
# conversions
# ------------------------------------------------------------------------------------------------------
_FIELDS = {cls: codegen.fs_struct_fields(cls) for cls in _PARAM_TYPES}
_PARAM_CACHE: dict[Any, Structure] = {}


def _cached_params(params: Any) -> Structure:
    """params_struct of a (frozen, hashable) dataclass, built once; treat the result as read-only."""
    s = _PARAM_CACHE.get(params)
    if s is None:
        if len(_PARAM_CACHE) > 64:
            _PARAM_CACHE.clear()
        s = _PARAM_CACHE[params] = params_struct(params)
    return s


def params_struct(params: LateralEstimatorParams | EmergencyParams | SupervisorParams) -> Structure:
    """The C struct of one failsafe parameter dataclass (same fields, float32; sets as bit masks)."""
    s = _PARAM_TYPES[type(params)]()
    for f in _FIELDS[type(params)]:
        src = "relaxed_hover_cases" if f.name == "n_relaxed_hover_cases" else f.name
        raw = getattr(params, src)
        if src == "relaxed_hover_cases":
            if len(raw) > RELAXED_CASES_MAX:
                raise ValueError(f"relaxed_hover_cases: at most {RELAXED_CASES_MAX} cases, got {len(raw)}")
            for case in raw:
                _mask(case, "relaxed_hover_cases")
        val = codegen.fs_c_value(f, raw)
        if f.length:
            arr = getattr(s, f.name)
            for i, v in enumerate(val):
                arr[i] = v
        else:
            setattr(s, f.name, val)
    return s


def _mask(props: Any, name: str) -> int:
    items = list(props)
    if any(isinstance(i, bool) or int(i) != i or not 0 <= int(i) < PROPELLERS_MAX for i in items):
        raise ValueError(f"{name}: propeller indices must be integers in [0, {PROPELLERS_MAX}), got {sorted(items)}")
    return codegen.fs_propeller_mask(items)


def _props(mask: int) -> frozenset[int]:
    return frozenset(i for i in range(PROPELLERS_MAX) if mask >> i & 1)


def _vec(x: ArrayLike, n: int, name: str) -> Any:
    arr = np.asarray(x, dtype=np.float64).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} elements, got shape {np.shape(x)}")
    return (c_float * n)(*(float(v) for v in arr))


def _update(update: OffboardUpdate) -> OffboardUpdateC:
    return OffboardUpdateC(*(float(getattr(update, n)) for n, _ in OffboardUpdateC._fields_))


def _estimate_py(e: LateralEstimateC) -> LateralEstimate:
    return LateralEstimate(**{n: float(getattr(e, n)) for n in _ESTIMATE_FLOATS},
                           steps_since_update=int(e.steps_since_update))


def _estimate_c(est: LateralEstimate) -> LateralEstimateC:
    return LateralEstimateC(*(float(getattr(est, n)) for n in _ESTIMATE_FLOATS), int(est.steps_since_update))


# ------------------------------------------------------------------------------------------------------
# lateral estimator
# ------------------------------------------------------------------------------------------------------
class LateralEstimatorC:
    """`companion.failsafe.LateralEstimator` on the C port (float32); the same methods and results."""

    def __init__(self, params: LateralEstimatorParams, bias_rad_s: ArrayLike | None = None) -> None:
        if params.delay_steps > DELAY_STEPS_MAX:
            raise ValueError(f"delay_steps {params.delay_steps} exceeds the C capacity {DELAY_STEPS_MAX}")
        self.params = params
        self._lib = library()
        self._s = LateralEstimatorStateC()
        bias = None if bias_rad_s is None else _vec(bias_rad_s, 3, "bias_rad_s")
        rc = self._lib.fs_lateral_estimator_init(ctypes.byref(self._s), ctypes.byref(params_struct(params)), bias)
        if rc != 0:
            raise ValueError(f"LateralEstimatorParams outside the C port's domain (non-finite bias?): {params}")

    @property
    def state(self) -> LateralEstimatorStateC:
        """The raw C state (``fs_lateral_estimator_t``)."""
        return self._s

    @property
    def bias_rad_s(self) -> NDArray[np.float64]:
        return np.array(list(self._s.bias_rad_s), dtype=np.float64)

    @property
    def estimate(self) -> LateralEstimate:
        out = LateralEstimateC()
        self._lib.fs_lateral_estimator_estimate(ctypes.byref(self._s), ctypes.byref(out))
        return _estimate_py(out)

    def set_bias(self, bias_rad_s: ArrayLike) -> None:
        self._lib.fs_lateral_estimator_set_bias(ctypes.byref(self._s), _vec(bias_rad_s, 3, "bias_rad_s"))

    def reset(self, update: OffboardUpdate, rates_rad_s: ArrayLike | None = None) -> None:
        rates = None if rates_rad_s is None else _vec(np.asarray(rates_rad_s, dtype=float)[:2], 2, "rates_rad_s")
        self._lib.fs_lateral_estimator_reset(ctypes.byref(self._s), ctypes.byref(_update(update)), rates)

    def propagate(self, gyro_rad_s: ArrayLike, model_accel_rad_s2: ArrayLike, collective_m_s2: float
                  ) -> LateralEstimate:
        out = LateralEstimateC()
        self._lib.fs_lateral_estimator_propagate(
            ctypes.byref(self._s), _vec(gyro_rad_s, 3, "gyro_rad_s"),
            _vec(model_accel_rad_s2, 2, "model_accel_rad_s2"), float(collective_m_s2), ctypes.byref(out)
        )
        return _estimate_py(out)

    def apply_update(self, update: OffboardUpdate, age_steps: int | None = None) -> LateralEstimate:
        n = -1 if age_steps is None else int(age_steps)
        if age_steps is not None and n < 0:
            raise ValueError(f"age_steps must be >= 0, got {n}")
        n = min(n, 2**31 - 1)
        out = LateralEstimateC()
        self._lib.fs_lateral_estimator_apply_update(ctypes.byref(self._s), ctypes.byref(_update(update)), n,
                                                    ctypes.byref(out))
        return _estimate_py(out)


def rate_loop_accel(rate_cmd_rad_s: ArrayLike, rate_est_rad_s: ArrayLike, k_q_1_s: float) -> NDArray[np.float64]:
    """(4.26) for (p, q) on the C port."""
    out = (c_float * 2)()
    library().fs_rate_loop_accel(_vec(rate_cmd_rad_s, 2, "rate_cmd_rad_s"), _vec(rate_est_rad_s, 2, "rate_est_rad_s"),
                                 float(k_q_1_s), out)
    return np.array(list(out), dtype=np.float64)


def moment_accel_from_forces(forces_N: ArrayLike, params: LateralEstimatorParams) -> NDArray[np.float64]:
    """(ṗ, q̇) from the "+" quadrocopter's forces (4.4) on the C port."""
    out = (c_float * 2)()
    library().fs_moment_accel_from_forces(_vec(forces_N, 4, "forces_N"), ctypes.byref(_cached_params(params)), out)
    return np.array(list(out), dtype=np.float64)


# ------------------------------------------------------------------------------------------------------
# emergency controller
# ------------------------------------------------------------------------------------------------------
def emergency_command(est: LateralEstimate, params: EmergencyParams, *, descend: bool = False) -> RateThrustCommand:
    """`companion.failsafe.emergency_command` on the C port."""
    out = RateThrustCommandC()
    library().fs_emergency_command(ctypes.byref(_estimate_c(est)), ctypes.byref(_cached_params(params)),
                                   1 if descend else 0, ctypes.byref(out))
    return RateThrustCommand(
        body_rate_rad_s=tuple(float(v) for v in out.body_rate_rad_s),  # type: ignore[arg-type]
        collective_m_s2=float(out.collective_m_s2),
        roll_des_rad=float(out.roll_des_rad),
        pitch_des_rad=float(out.pitch_des_rad),
    )


# ------------------------------------------------------------------------------------------------------
# supervisor switching logic
# ------------------------------------------------------------------------------------------------------
def _state_c(state: SupervisorState) -> SupervisorStateC:
    return SupervisorStateC(
        _MODES.index(state.mode), float(state.entered_s), float(state.deadline_s),
        0 if state.reason is None else _REASONS.index(state.reason) + 1,
        _mask(state.failed_propellers, "state.failed_propellers"), float(state.descent_height_m),
        float(state.on_time_since_s),
    )


def _inputs_c(i: SupervisorInputs) -> SupervisorInputsC:
    return SupervisorInputsC(
        1 if i.positioning_ok else 0, float(i.last_ground_command_s), float(i.last_update_s), float(i.last_data_s),
        float(i.roll_rad), float(i.pitch_rad), float(i.speed_m_s), float(i.height_m),
        _mask(i.failed_propellers, "inputs.failed_propellers"), 1 if i.airborne else 0, 1 if i.armed else 0,
        1 if i.inputs_late else 0,
    )


def step(state: SupervisorState, inputs: SupervisorInputs, now_s: float, params: SupervisorParams | None = None
         ) -> tuple[SupervisorState, SupervisorActions]:
    """`companion.failsafe.supervisor.step` on the C switching logic (events without ``detail``)."""
    if not isinstance(now_s, (int, float)) or math.isnan(now_s):
        raise ValueError(f"now_s must be a number of seconds, got {now_s!r}")
    s = _state_c(state)
    acts = SupervisorActionsC()
    p = _cached_params(params or _DEFAULT_SUPERVISOR)
    library().fs_supervisor_step(ctypes.byref(s), ctypes.byref(_inputs_c(inputs)), float(now_s), ctypes.byref(p),
                                 ctypes.byref(acts))
    new = SupervisorState(
        mode=_MODES[s.mode], entered_s=float(s.entered_s), deadline_s=float(s.deadline_s),
        reason=None if s.reason == 0 else _REASONS[s.reason - 1], failed_propellers=_props(s.failed_propellers),
        descent_height_m=float(s.descent_height_m), on_time_since_s=float(s.on_time_since_s),
    )
    events = tuple(
        TransitionEvent(float(e.time_s), _MODES[e.from_mode], _MODES[e.to_mode], _REASONS[e.reason - 1], "", e.row)
        for e in acts.events[: acts.n_events]
    )
    actions = SupervisorActions(
        mode=_MODES[acts.mode], controller=_CONTROLLERS[acts.controller], motors_off=bool(acts.motors_off),
        descent_accel_m_s2=float(acts.descent_accel_m_s2), failed_propellers=_props(acts.failed_propellers),
        time_left_s=float(acts.time_left_s), events=events,
    )
    return new, actions


# ------------------------------------------------------------------------------------------------------
# [P3] relaxed-hover controller
# ------------------------------------------------------------------------------------------------------
_TABLES: dict[int, tuple[Any, FailureTableC]] = {}
_PHASES = list(RelaxedHoverPhase)


def _fill(dst: Any, val: Any) -> None:
    for i, v in enumerate(val):
        if isinstance(v, list):
            _fill(dst[i], v)
        else:
            dst[i] = v


def table_struct(table: dict[frozenset[int], Any]) -> FailureTableC:
    """The ``fs_failure_table_t`` of a Python failure table (`companion.failsafe.failure_table`)."""
    vals = codegen.rh_table_values(table)
    t = FailureTableC()
    for k in ("n_rotors", "n_cases", "mass_kg", "gravity_m_s2", "thrust_min_N", "thrust_max_N", "n_spin_up_schedules"):
        setattr(t, k, vals[k])
    _fill(t.spin_up_rate_rad_s, vals["spin_up_rate_rad_s"])
    _fill(t.spin_up_gain, vals["spin_up_gain"])
    for i, case in enumerate(vals["cases"]):
        dst = t.cases[i]
        for name, _, _, _ in codegen.RH_CASE_FIELDS:
            v = case[name]
            if isinstance(v, list):
                _fill(getattr(dst, name), v)
            else:
                setattr(dst, name, v)
    return t


def default_table() -> FailureTableC:
    """The committed table of the C port (``fs_relaxed_table_default``, generated for the default airframe)."""
    return FailureTableC.in_dll(library(), "fs_relaxed_table_default")


def _table_c(table: dict[frozenset[int], Any]) -> FailureTableC:
    hit = _TABLES.get(id(table))
    if hit is None or hit[0] is not table:
        if len(_TABLES) > 8:
            _TABLES.clear()
        hit = _TABLES[id(table)] = (table, table_struct(table))
    return hit[1]


def relaxed_hover_tick(table: dict[frozenset[int], Any], failed: frozenset[int], memory: RelaxedHoverMemory,
                       state: VehicleState, ref: PositionReference, params: RelaxedHoverParams, dt_s: float
                       ) -> tuple[RelaxedHoverMemory, MotorCommand]:
    """`companion.failsafe.relaxed_hover_tick` on the C port (float32); the same types. KeyError (as the
    reference's ``table[failed]``) when ``failed`` has no case in the table."""
    t = _table_c(table)
    mask = _mask(failed, "failed")
    m = RelaxedMemoryC()
    _fill(m.position_error_integral_m_s, [float(x) for x in memory.position_error_integral_m_s])
    m.phase = _PHASES.index(memory.phase)
    m.in_band_s = float(memory.in_band_s)
    if memory.spin_up_failed is not None:
        m.has_spin_up_failed, m.spin_up_failed = 1, _mask(memory.spin_up_failed, "memory.spin_up_failed")
    st = VehicleStateC(_vec(state.position_m, 3, "position_m"), _vec(state.velocity_m_s, 3, "velocity_m_s"),
                       ((c_float * 3) * 3)(*(_vec(row, 3, "R_WB") for row in np.asarray(state.R_WB))),
                       _vec(state.body_rate_rad_s, 3, "body_rate_rad_s"))
    va = ref.vertical_accel_m_s2
    r = PositionReferenceC(_vec(ref.position_m, 3, "ref.position_m"), _vec(ref.velocity_m_s, 3, "ref.velocity_m_s"),
                           _vec(ref.accel_m_s2, 3, "ref.accel_m_s2"), 0 if va is None else 1,
                           0.0 if va is None else float(va), 1 if ref.use_position_feedback else 0)
    out = MotorCommandC()
    rc = library().fs_relaxed_hover_tick(ctypes.byref(t), mask, ctypes.byref(m), ctypes.byref(st), ctypes.byref(r),
                                         ctypes.byref(_cached_params(params)), float(dt_s), ctypes.byref(out))
    if rc != 0:
        raise KeyError(failed)
    n = t.n_rotors
    new = RelaxedHoverMemory(
        position_error_integral_m_s=np.array(list(m.position_error_integral_m_s), dtype=np.float64),
        phase=_PHASES[m.phase], in_band_s=float(m.in_band_s),
        spin_up_failed=_props(m.spin_up_failed) if m.has_spin_up_failed else None)
    cmd = MotorCommand(
        failed_set=_props(out.failed_set),
        thrust_N=np.array(list(out.thrust_N)[:n], dtype=np.float64),
        speed_rad_s=np.array(list(out.speed_rad_s)[:n], dtype=np.float64),
        saturated=bool(out.saturated), total_thrust_N=float(out.total_thrust_N),
        n_des_W=np.array(list(out.n_des_W), dtype=np.float64), xi=np.array(list(out.xi), dtype=np.float64),
        u_N=np.array(list(out.u_N)[: out.n_inputs], dtype=np.float64),
        accel_des_m_s2=np.array(list(out.accel_des_m_s2), dtype=np.float64))
    return new, cmd


# ------------------------------------------------------------------------------------------------------
# the GLR propeller-loss detector
# ------------------------------------------------------------------------------------------------------
GLR_ROTORS_MAX = codegen.GLR_CAPACITIES["FS_GLR_ROTORS_MAX"]
GLR_WINDOW_MAX = codegen.GLR_CAPACITIES["FS_GLR_WINDOW_MAX"]
_SOURCES = ("", "esc", "imu", "esc_current", "imu+current")


def _glr_struct(cname: str, cls: type) -> type[Structure]:
    return type(cname, (Structure,), {"_fields_": [(f.name, _ctype(f)) for f in codegen.glr_struct_fields(cls)]})


GlrParamsC = _glr_struct("fs_glr_detector_params_t", GlrDetectorParams)
PropellerLossParamsC = _glr_struct("fs_propeller_loss_params_t", PropellerLossParams)
EscCurrentParamsC = _glr_struct("fs_esc_current_params_t", EscCurrentParams)


class GlrVehicleC(Structure):
    _fields_ = [(n, _rh_type(n, ct, sh) if sh else _RH_CTYPES[ct]) for n, ct, sh in codegen.GLR_VEHICLE_FIELDS]


class GlrOutputC(Structure):
    _fields_ = [("detected_now", c_uint32), ("source", c_int32), ("best", c_uint32), ("statistic", c_float),
                ("match_ratio", c_float), ("residual", c_float * 4)]


_W = GLR_WINDOW_MAX
_R = GLR_ROTORS_MAX


class GlrDetectorStateC(Structure):
    """``fs_glr_detector_t``."""

    _fields_ = [
        ("params", GlrParamsC), ("esc", PropellerLossParamsC), ("vehicle", GlrVehicleC), ("thresholds", c_float * _R),
        ("window", c_int32), ("w_gyro", c_float * 3), ("w_acc", c_float), ("wn", c_float * 3), ("wn_slow", c_float),
        ("tau_cmd_s", c_float), ("failed", c_uint32), ("has_model", c_uint8), ("n_act", c_int32),
        ("act", c_int32 * _R), ("n_hyps", c_int32), ("hyp", c_int32 * _R), ("uw", (c_float * 3) * _R),
        ("gjj", c_float * _R), ("threshold", c_float), ("omega_pred", c_float * _R), ("omega_lag", c_float * _R),
        ("esc_count", c_int32 * _R), ("esc_bad_now", c_uint8 * _R), ("esc_flagged", c_uint8), ("esc_seen", c_uint8),
        ("has_w_hat", c_uint8), ("w_hat", c_float * 3), ("b_w", c_float * 3), ("b_a", c_float),
        ("wdot_pred", c_float * 3), ("force_pred", c_float), ("f_hat", c_float * _R), ("armed_s", c_float),
        ("hold_s", c_float), ("valid", c_int32), ("head", c_int32), ("current", EscCurrentParamsC),
        ("cur_a", c_float * _R), ("cur_b", c_float * _R), ("cur_samples", c_int32 * _R), ("cur_count", c_int32 * _R),
        ("cur_hits", c_uint32), ("sum_r", (c_float * _W) * _R), ("sum_q", (c_float * _W) * _R),
    ]


def _glr_params(cls_c: type[Structure], obj: Any) -> Structure:
    st = cls_c()
    for f in codegen.glr_struct_fields(type(obj)):
        val = codegen.glr_c_value(f, getattr(obj, f.name))
        if f.length:
            _fill(getattr(st, f.name), val)
        else:
            setattr(st, f.name, val)
    return st


_glr_declared: ctypes.CDLL | None = None


def _glr_library() -> ctypes.CDLL:
    global _glr_declared
    lib = library()
    if _glr_declared is not lib:
        _backend.declare_signatures(lib, {
            "fs_glr_detector_init": (c_int32, [POINTER(GlrDetectorStateC), POINTER(GlrParamsC),
                                               POINTER(PropellerLossParamsC), POINTER(GlrVehicleC), POINTER(c_float),
                                               c_uint32]),
            "fs_glr_detector_reset_motor_model": (None, [POINTER(GlrDetectorStateC), POINTER(c_float)]),
            "fs_glr_detector_set_current": (c_int32, [POINTER(GlrDetectorStateC), POINTER(EscCurrentParamsC)]),
            "fs_glr_detector_note_esc_current": (None, [POINTER(GlrDetectorStateC), POINTER(c_float),
                                                        POINTER(c_float), c_int32]),
            "fs_glr_detector_advance": (None, [POINTER(GlrDetectorStateC), c_float, c_float, c_float, c_float,
                                               POINTER(c_float), c_float, POINTER(c_float), c_int32,
                                               POINTER(c_float), POINTER(GlrOutputC)]),
        })
        _glr_declared = lib
    return lib


class GlrDetectorC:
    """`GlrPropellerLossDetector` on the C port (float32): the same constructor, ``advance`` / ``step`` results,
    ``note_esc_current`` and the replaceable ``current`` parameters of the ESC current cross-check."""

    def __init__(self, vehicle: Any, params: GlrDetectorParams | None = None, esc: PropellerLossParams | None = None,
                 known_failed: frozenset[int] = frozenset(), current: EscCurrentParams | None = None) -> None:
        self.vehicle = vehicle
        self.params = params = params or GlrDetectorParams()
        self.esc = esc = esc or PropellerLossParams()
        if params.opposing_pairs:
            raise ValueError("GlrDetectorC: the C port tests single propellers only (opposing_pairs = False)")
        window = max(1, round(params.window_s * params.design_rate_hz))
        if window > GLR_WINDOW_MAX:
            raise ValueError(f"GlrDetectorC: window of {window} onsets exceeds the C capacity {GLR_WINDOW_MAX}")
        self._n = vehicle.n_rotors
        veh = GlrVehicleC()
        vals = codegen.glr_vehicle_values(vehicle)
        for name, _, shape in codegen.GLR_VEHICLE_FIELDS:
            if shape:
                _fill(getattr(veh, name), vals[name])
            else:
                setattr(veh, name, vals[name])
        self._lib = _glr_library()
        self._s = GlrDetectorStateC()
        thr = (c_float * GLR_ROTORS_MAX)(*codegen.glr_thresholds(params))
        rc = self._lib.fs_glr_detector_init(ctypes.byref(self._s), ctypes.byref(_glr_params(GlrParamsC, params)),
                                            ctypes.byref(_glr_params(PropellerLossParamsC, esc)), ctypes.byref(veh),
                                            thr, _mask(known_failed, "known_failed"))
        if rc != 0:
            raise ValueError("GlrDetectorC: parameters outside the C port's domain")
        self._cmd = (c_float * self._n)()
        self._esc = (c_float * self._n)()
        self._cur_w = (c_float * self._n)()
        self._cur_i = (c_float * self._n)()
        self._current = EscCurrentParams()
        self.current = current or self._current
        self._axy = (c_float * 2)()
        self._out = GlrOutputC()

    @property
    def state(self) -> GlrDetectorStateC:
        return self._s

    @property
    def failed(self) -> frozenset[int]:
        return _props(self._s.failed)

    @property
    def threshold(self) -> float:
        return float(self._s.threshold)

    @property
    def current(self) -> EscCurrentParams:
        """The ESC current cross-check's parameters (may be replaced before the flight; the learned model stays)."""
        return self._current

    @current.setter
    def current(self, params: EscCurrentParams) -> None:
        if not isinstance(params, EscCurrentParams):
            raise ValueError(f"GlrDetectorC.current must be an EscCurrentParams, got {type(params).__name__}")
        if self._lib.fs_glr_detector_set_current(ctypes.byref(self._s),
                                                 ctypes.byref(_glr_params(EscCurrentParamsC, params))) != 0:
            raise ValueError("GlrDetectorC: ESC current parameters outside the C port's domain")
        self._current = params

    def note_esc_current(self, speed_rad_s: Any, current_A: Any, airborne: bool = True) -> None:
        """`GlrPropellerLossDetector.note_esc_current`: a new ESC sample's speed magnitudes (rad/s) and currents
        (A), before that IMU sample's ``advance``; None currents: nothing; fewer values than rotors: a sample
        without currents (the counts restart)."""
        if current_A is None:
            return
        n = self._n
        w, c = self._cur_w, self._cur_i
        if len(current_A) < n or len(speed_rad_s) < n:
            for i in range(n):
                w[i], c[i] = 0.0, math.nan
        else:
            for i in range(n):
                w[i], c[i] = float(speed_rad_s[i]), float(current_A[i])
        self._lib.fs_glr_detector_note_esc_current(ctypes.byref(self._s), w, c, 1 if airborne else 0)

    def reset_motor_model(self, motor_speed_rad_s: ArrayLike) -> None:
        self._lib.fs_glr_detector_reset_motor_model(ctypes.byref(self._s), _vec(motor_speed_rad_s, self._n,
                                                                              "motor_speed_rad_s"))

    def advance(self, gx: float, gy: float, gz: float, az: float, cmd: Any, dt_s: float, esc: Any = None,
                airborne: bool = True, a_xy: tuple[float, float] = (0.0, 0.0)
                ) -> tuple[frozenset[int], str, frozenset[int], float, tuple[float, float, float, float]]:
        """`GlrPropellerLossDetector.advance` (the same arguments and results)."""
        n = self._n
        if len(cmd) != n or (esc is not None and len(esc) != n):
            raise ValueError(f"cmd and esc must have {n} values")
        for i in range(n):
            self._cmd[i] = float(cmd[i])
        if esc is not None:
            for i in range(n):
                self._esc[i] = float(esc[i])
        self._axy[0], self._axy[1] = float(a_xy[0]), float(a_xy[1])
        o = self._out
        self._lib.fs_glr_detector_advance(ctypes.byref(self._s), float(gx), float(gy), float(gz), float(az), self._cmd,
                                          float(dt_s), None if esc is None else self._esc, 1 if airborne else 0,
                                          self._axy, ctypes.byref(o))
        return (_props(o.detected_now), _SOURCES[o.source], _props(o.best), float(o.statistic),
                (float(o.residual[0]), float(o.residual[1]), float(o.residual[2]), float(o.residual[3])))

    def step(self, gyro_rad_s: ArrayLike, accel_m_s2: ArrayLike, motor_cmd_rad_s: ArrayLike, dt_s: float,
             esc_speed_rad_s: ArrayLike | None = None, airborne: bool = True, esc_current_A: ArrayLike | None = None
             ) -> Any:
        """`GlrPropellerLossDetector.step`: a `PropellerLossOutput` (``esc_current_A`` with the ESC speeds:
        `note_esc_current`)."""
        from companion.failsafe.propeller_loss import PropellerLossOutput

        g = np.asarray(gyro_rad_s, dtype=float).tolist()
        a = np.asarray(accel_m_s2, dtype=float).tolist()
        esc = None if esc_speed_rad_s is None else np.asarray(esc_speed_rad_s, dtype=float).tolist()
        if esc is not None and esc_current_A is not None:
            self.note_esc_current(esc, np.asarray(esc_current_A, dtype=float).tolist(), bool(airborne))
        det, source, best, lam, resid = self.advance(g[0], g[1], g[2], a[2],
                                                     np.asarray(motor_cmd_rad_s, dtype=float).tolist(), dt_s, esc,
                                                     airborne, (a[0], a[1]))
        return PropellerLossOutput(failed=self.failed, detected_now=det, source=source, best_candidate=best,
                                   match_ratio=float(self._out.match_ratio), signature_N_m=np.array(resid),
                                   statistic=lam)
