"""Generate the C port's shared constants from the Python reference (single source of truth).

``python -m firmware_port.codegen`` writes

* ``firmware_port/include/ekf_generated.h`` — the state layout enum (`StateIdx`), the enums of `Mode`,
  `GateMode`, `QDiscretisation`, `Reason`, `Fault`, `Flag`, `Phase`, the parameter structs (one per frozen
  dataclass of `companion/estimation/params.py`, fields in the same order with the same names), the thesis
  constants and the compile-time capacities;
* ``firmware_port/src/ekf_defaults.c`` — ``ekf_config_default()``, the dataclass defaults.

``python -m firmware_port.codegen --check`` exits 1 when a committed file is stale (a test runs it), so the
C port cannot drift from the Python parameters (crazyflie's single-source defaults, PX4-ECL's codegen;
style guide §5, §8 item 15). The same field specification builds the ctypes mirrors in `backend.py`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from enum import Enum
from pathlib import Path
from typing import Any, get_type_hints

from companion.estimation import anchor_bias as _anchor_bias
from companion.estimation import params as P
from companion.estimation import supervisor as _supervisor
from companion.estimation.estimator import Phase
from companion.estimation.state import Reason, StateIdx
from companion.estimation.supervisor import Fault, Flag
from companion.failsafe import params as _fsp
from companion.failsafe import supervisor as _fsup
from companion.failsafe.propeller_loss import EscCurrentParams as _EscCurrentParams
from companion.trajectory import feasibility as _tfeas
from companion.trajectory import limits as _tlim
from companion.trajectory import polynomial as _tpoly
from companion.trajectory.motion_primitive import EndCase

__all__ = ["Field", "STRUCTS", "ENUMS", "SENSORS", "CAPACITIES", "struct_fields", "generate", "main"]

ROOT = Path(__file__).resolve().parent
HEADER = ROOT / "include" / "ekf_generated.h"
DEFAULTS = ROOT / "src" / "ekf_defaults.c"
MP_HEADER = ROOT / "include" / "mp_generated.h"
FS_HEADER = ROOT / "include" / "fs_generated.h"
FS_DEFAULTS = ROOT / "src" / "fs_defaults.c"

#: Depth of the motion-primitive input test's fixed section stack (no heap, no recursion). A section is
#: split only while it is >= dtau long, so a primitive needs at most log2(T / dtau) + 2 entries (28 B
#: each): 16 covers T / dtau up to 2^14 (T = 327 s at dtau = 0.02 s; [P1] Sec. 8 draws T <= 10 s) and keeps
#: the module's stack under 1 KiB; deeper, the C test says INDETERMINABLE (never a false "feasible").
MP_CAPACITIES = {"MP_STACK_MAX": 16}

#: Compile-time capacities of the caller-owned structs (no heap): `ekf_init` refuses a configuration above
#: them. Defaults of the Python dataclasses fit.
CAPACITIES = {
    "EKF_MAX_ANCHORS": 8,  # EstimatorConfig.anchors_W_m rows
    "EKF_MAX_ROTORS": 8,  # VehicleParams.n_rotors
    "EKF_QUEUE_MAX": 64,  # SupervisorParams.queue_size
    "EKF_NIS_WINDOW_MAX": 200,  # SupervisorParams.nis_window
    "EKF_INIT_SAMPLES_MAX": 200,  # InitParams.accel_samples
    "EKF_RECENT_MAX": 5,  # max(InitParams.ranges_per_anchor, 3)
}

#: Sensors the health monitor counts (the "sensor" of HealthMonitor's "sensor:reason" keys).
SENSORS = ("imu", "accel", "uwb", "esc")

#: Enums mirrored into C: (C prefix, Python enum, kind). kind "index": value = definition order;
#: "bit": value = 1 << definition order; "none_first": NONE = 0, then the members from 1.
ENUMS: tuple[tuple[str, type[Enum], str], ...] = (
    ("EKF_MODE", P.Mode, "index"),
    ("EKF_GATE", P.GateMode, "index"),
    ("EKF_Q", P.QDiscretisation, "index"),
    ("EKF_UWB_NOISE", P.UwbNoise, "index"),
    ("EKF_REASON", Reason, "index"),
    ("EKF_FAULT", Fault, "none_first"),
    ("EKF_FLAG", Flag, "bit"),
    ("EKF_PHASE", Phase, "index"),
)


@dataclasses.dataclass(frozen=True)
class Field:
    """One C struct field: name (= the Python field name), C kind, array length (0: scalar)."""

    name: str
    kind: str  # "float", "int32", "bool", "enum:<C prefix>", "struct:<c type>"
    length: int = 0


#: (C type name, Python dataclass) in dependency order.
STRUCTS: tuple[tuple[str, type], ...] = (
    ("ekf_vehicle_params_t", P.VehicleParams),
    ("ekf_params_t", P.EkfParams),
    ("ekf_init_params_t", P.InitParams),
    ("ekf_supervisor_params_t", P.SupervisorParams),
    ("ekf_phase_params_t", P.PhaseParams),
)
_ENUM_PREFIX = {cls: prefix for prefix, cls, _ in ENUMS}
_STRUCT_NAME = {cls: name for name, cls in STRUCTS}


def struct_fields(cls: type) -> list[Field]:
    """The C fields of a parameter dataclass, in declaration order."""
    hints = get_type_hints(cls)
    out: list[Field] = []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if t is float:
            out.append(Field(f.name, "float"))
        elif t is bool:
            out.append(Field(f.name, "bool"))
        elif t is int:
            out.append(Field(f.name, "int32"))
        elif isinstance(t, type) and issubclass(t, Enum):
            out.append(Field(f.name, f"enum:{_ENUM_PREFIX[t]}"))
        elif t in _STRUCT_NAME:
            out.append(Field(f.name, f"struct:{_STRUCT_NAME[t]}"))
        elif getattr(t, "__origin__", None) is tuple and all(a is float for a in t.__args__):
            out.append(Field(f.name, "float", len(t.__args__)))
        else:  # pragma: no cover - a new field type needs a mapping here
            raise TypeError(f"{cls.__name__}.{f.name}: no C mapping for {t!r}")
    return out


def config_fields() -> list[Field]:
    """`EstimatorConfig` as the C `ekf_config_t` (anchors as a fixed array plus a count)."""
    return [
        Field("ekf", "struct:ekf_params_t"),
        Field("init", "struct:ekf_init_params_t"),
        Field("supervisor", "struct:ekf_supervisor_params_t"),
        Field("phase", "struct:ekf_phase_params_t"),
        Field("n_anchors", "int32"),
        Field("anchors_W_m", "float", CAPACITIES["EKF_MAX_ANCHORS"] * 3),
    ]


def enum_members(prefix: str) -> list[tuple[str, int]]:
    """(C name, value) of one mirrored enum."""
    for p, cls, kind in ENUMS:
        if p == prefix:
            members = list(cls)
            if kind == "index":
                return [(f"{p}_{m.name}", i) for i, m in enumerate(members)]
            if kind == "bit":
                return [(f"{p}_{m.name}", 1 << i) for i, m in enumerate(members)]
            return [(f"{p}_NONE", 0)] + [(f"{p}_{m.name}", i + 1) for i, m in enumerate(members)]
    raise KeyError(prefix)


def _c_float(v: float) -> str:
    if math.isnan(v):  # a parameter whose NaN means "unknown" (EkfParams.anchor_bias_ground_z_m)
        return "EKF_NANF"
    if not math.isfinite(v):  # pragma: no cover - parameters are validated finite
        raise ValueError(v)
    text = repr(float(v))
    if "e" not in text and "." not in text:
        text += ".0"
    return text + "f"


def _c_type(f: Field) -> str:
    if f.kind == "float":
        return "float"
    if f.kind in ("int32",) or f.kind.startswith("enum:"):
        return "int32_t"
    if f.kind == "bool":
        return "uint8_t"
    return f.kind.split(":", 1)[1]


def _enum_comment(f: Field) -> str:
    if f.kind.startswith("enum:"):
        return f"  /* {f.kind[5:]}_* */"
    return ""


def _header() -> str:
    lines = [
        "/* ekf_generated.h — GENERATED by `python -m firmware_port.codegen` from companion/estimation.",
        " * DO NOT EDIT: change the Python reference and regenerate (a test fails when it is stale). */",
        "#ifndef EKF_GENERATED_H",
        "#define EKF_GENERATED_H",
        "",
        "#include <stdint.h>",
        "",
        "/* Compile-time capacities of the caller-owned structs (no heap). */",
    ]
    for k, v in CAPACITIES.items():
        lines.append(f"#define {k} {v}")
    lines += ["", "/* Thesis constants (params.py, P6 §6.1), float32. */"]
    for name in dir(P):
        if name.startswith(("THESIS_", "GRAVITY_")):
            val = getattr(P, name)
            if isinstance(val, float):
                lines.append(f"#define EKF_{name} {_c_float(val)}")
    lines += ["", "/* Supervisor constants (supervisor.py). */"]
    for name in ("NIS_CLIP",):
        lines.append(f"#define EKF_{name} {_c_float(getattr(_supervisor, name))}")
    lines += [
        "",
        "/* State layout, StateIdx (state.py): position W, ρ = R⁻¹ẋ body velocity, δ attitude error. */",
        "typedef enum {",
    ]
    for m in StateIdx:
        lines.append(f"    EKF_STATE_{m.name} = {int(m)},")
    lines += ["} ekf_state_idx_t;", "",
              "/* Anchor-bias states (anchor_bias.py): the bias of anchor i is the reference's state entry B0 + i. */",
              f"#define EKF_STATE_B0 {_anchor_bias.BIAS0}", ""]
    for prefix, cls, kind in ENUMS:
        label = {
            "bit": "bit mask",
            "index": "definition order",
            "none_first": "NONE = 0, then definition order",
        }
        lines.append(f"/* {cls.__module__}.{cls.__name__} ({label[kind]}) */")
        lines.append("enum {")
        for name, val in enum_members(prefix):
            lines.append(f"    {name} = {f'0x{val:04x}u' if kind == 'bit' else val},")
        n = len(list(cls)) + (1 if kind == "none_first" else 0)
        if kind != "bit":
            lines.append(f"    {prefix}_COUNT = {n}")
        else:
            lines[-1] = lines[-1].rstrip(",")
        lines += ["};", ""]
    lines.append('/* Sensors of the health counters ("sensor:reason" keys of HealthMonitor). */')
    lines.append("enum {")
    for i, s in enumerate(SENSORS):
        lines.append(f"    EKF_SENSOR_{s.upper()} = {i},")
    lines += [f"    EKF_SENSOR_COUNT = {len(SENSORS)}", "};", ""]
    for cname, cls in STRUCTS:
        lines.append(f"/* {cls.__module__}.{cls.__name__}: same fields, same order. */")
        lines.append("typedef struct {")
        for f in struct_fields(cls):
            arr = f"[{f.length}]" if f.length else ""
            lines.append(f"    {_c_type(f)} {f.name}{arr};{_enum_comment(f)}")
        lines += [f"}} {cname};", ""]
    lines.append(
        "/* companion.estimation.params.EstimatorConfig (anchors: the first n_anchors rows, m, world W). */"
    )
    lines.append("typedef struct {")
    for f in config_fields():
        arr = "[EKF_MAX_ANCHORS][3]" if f.name == "anchors_W_m" else (f"[{f.length}]" if f.length else "")
        lines.append(f"    {_c_type(f)} {f.name}{arr};")
    lines += ["} ekf_config_t;", "", "#endif /* EKF_GENERATED_H */", ""]
    return "\n".join(lines)


def _init_value(f: Field, val: Any, indent: str) -> str:
    if f.kind.startswith("struct:"):
        return _init_struct(struct_fields(type(val)), val, indent + "    ")
    if f.kind.startswith("enum:"):
        return f"{f.kind[5:]}_{type(val)(val).name}"
    if f.kind == "bool":
        return "1u" if val else "0u"
    if f.kind == "int32":
        return str(int(val))
    if f.length:
        return "{" + ", ".join(_c_float(v) for v in val) + "}"
    return _c_float(val)


def _init_struct(fields: list[Field], obj: Any, indent: str) -> str:
    lines = ["{"]
    for f in fields:
        lines.append(f"{indent}.{f.name} = {_init_value(f, getattr(obj, f.name), indent)},")
    lines.append(indent[:-4] + "}")
    return "\n".join(lines)


def _defaults() -> str:
    cfg = P.EstimatorConfig()
    parts = []
    for f in config_fields()[:4]:
        val = getattr(cfg, f.name)
        parts.append(f"    .{f.name} = {_init_struct(struct_fields(type(val)), val, '        ')},")
    anchors = cfg.anchors_W_m.tolist()
    parts.append(f"    .n_anchors = {len(anchors)},")
    rows = ", ".join("{" + ", ".join(_c_float(v) for v in a) + "}" for a in anchors)
    parts.append(f"    .anchors_W_m = {{{rows}}},")
    lines = [
        "/* ekf_defaults.c — GENERATED by `python -m firmware_port.codegen` from the dataclass defaults of",
        " * companion/estimation/params.py (EstimatorConfig()). DO NOT EDIT. */",
        '#include "ekf.h"',
        '#include "ekf_math.h"',
        "",
        "static const ekf_config_t EKF_CONFIG_DEFAULT = {",
        *parts,
        "};",
        "",
        "void ekf_config_default(ekf_config_t *cfg)",
        "{",
        "    ekf_copy_bytes(cfg, &EKF_CONFIG_DEFAULT, (uint32_t)sizeof(*cfg));",
        "}",
        "",
    ]
    return "\n".join(lines)


def _mp_header() -> str:
    lines = [
        "/* mp_generated.h — GENERATED by `python -m firmware_port.codegen` from companion/trajectory.",
        " * DO NOT EDIT: change the Python reference and regenerate (a test fails when it is stale). */",
        "#ifndef MP_GENERATED_H",
        "#define MP_GENERATED_H",
        "",
        "#include <stdint.h>",
        "",
        "/* Compile-time capacity (no heap, no recursion). */",
    ]
    for k, v in MP_CAPACITIES.items():
        lines.append(f"#define {k} {v}")
    lines += [
        "",
        "/* Constants of the Python reference, float32. */",
        f"#define MP_GRAVITY_M_S2 {_c_float(_tlim.GRAVITY_M_S2)}  /* limits.GRAVITY_M_S2 */",
        f"#define MP_DEFAULT_DTAU_S {_c_float(_tfeas.DEFAULT_DTAU_S)}  /* feasibility.DEFAULT_DTAU_S */",
        f"#define MP_MAX_ITERATIONS {int(_tpoly.MAX_ITERATIONS)}  /* polynomial.MAX_ITERATIONS */",
        "",
        "/* companion.trajectory.motion_primitive.EndCase (bit 2 position, bit 1 velocity, bit 0 acceleration) */",
        "enum {",
    ]
    for m in EndCase:
        lines.append(f"    MP_END_{m.name} = {int(m)},")
    lines += ["};", "", "/* companion.trajectory.feasibility.InputFeasibility */", "enum {"]
    for m in _tfeas.InputFeasibility:
        lines.append(f"    MP_INPUT_{m.name} = {int(m)},")
    lines += ["};", "", "/* companion.trajectory.limits.InputLimits: same fields, same order. */", "typedef struct {"]
    for f in struct_fields(_tlim.InputLimits):
        lines.append(f"    {_c_type(f)} {f.name};")
    lines += ["} mp_input_limits_t;", "", "#endif /* MP_GENERATED_H */", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------
# [P4] failsafe core (companion/failsafe): lateral estimator, emergency controller, switching logic
# ------------------------------------------------------------------------------------------------------
#: Compile-time capacities of the failsafe port (caller-owned structs, no heap). FS_DELAY_STEPS_MAX bounds
#: LateralEstimatorParams.delay_steps (the history ring: 20 B per step); 64 steps cover 80 ms at 800 Hz
#: (the thesis' 21 steps, [P4] §5.1, three times over). FS_RELAXED_CASES_MAX bounds
#: SupervisorParams.relaxed_hover_cases (6 by default: single and opposing failures).
FS_CAPACITIES = {"FS_DELAY_STEPS_MAX": 64, "FS_RELAXED_CASES_MAX": 16, "FS_PROPELLERS_MAX": 32}
#: LateralEstimatorParams.replay (a str in Python) as a C enum, in this order.
FS_REPLAY = ("repropagate", "stored")
#: (C prefix, enum, kind) of the failsafe enums (kinds as in ENUMS).
FS_ENUMS: tuple[tuple[str, type[Enum], str], ...] = (
    ("FS_MODE", _fsup.Mode, "index"),
    ("FS_CONTROLLER", _fsup.Controller, "index"),
    ("FS_REASON", _fsup.Reason, "none_first"),
)
#: (C type name, Python dataclass) of the failsafe parameter structs.
FS_STRUCTS: tuple[tuple[str, type], ...] = (
    ("fs_lateral_estimator_params_t", _fsp.LateralEstimatorParams),
    ("fs_emergency_params_t", _fsp.EmergencyParams),
    ("fs_supervisor_params_t", _fsp.SupervisorParams),
)


def fs_struct_fields(cls: type) -> list[Field]:
    """C fields of a failsafe parameter dataclass, declaration order. ``replay`` (str) becomes the
    ``FS_REPLAY_*`` enum; ``relaxed_hover_cases`` (a set of propeller sets) becomes ``n_relaxed_hover_cases``
    and ``relaxed_hover_cases``, one bit mask (bit i = propeller i, 0-based) per case."""
    hints = get_type_hints(cls)
    out: list[Field] = []
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if f.name == "replay":
            out.append(Field(f.name, "enum:FS_REPLAY"))
        elif f.name == "relaxed_hover_cases":
            out.append(Field("n_relaxed_hover_cases", "int32"))
            out.append(Field(f.name, "uint32", FS_CAPACITIES["FS_RELAXED_CASES_MAX"]))
        elif t is float:
            out.append(Field(f.name, "float"))
        elif t is bool:
            out.append(Field(f.name, "bool"))
        elif t is int:
            out.append(Field(f.name, "int32"))
        else:  # pragma: no cover - a new field type needs a mapping here
            raise TypeError(f"{cls.__name__}.{f.name}: no C mapping for {t!r}")
    return out


def fs_enum_members(prefix: str) -> list[tuple[str, int]]:
    """(C name, value) of one failsafe enum."""
    if prefix == "FS_REPLAY":
        return [(f"FS_REPLAY_{r.upper()}", i) for i, r in enumerate(FS_REPLAY)]
    for p, cls, kind in FS_ENUMS:
        if p == prefix:
            members = list(cls)
            if kind == "none_first":
                return [(f"{p}_NONE", 0)] + [(f"{p}_{m.name}", i + 1) for i, m in enumerate(members)]
            return [(f"{p}_{m.name}", i) for i, m in enumerate(members)]
    raise KeyError(prefix)


def fs_mode_mask(modes: object) -> int:
    """Bit mask of a set of supervisor modes (bit = FS_MODE_* value)."""
    order = list(_fsup.Mode)
    return sum(1 << order.index(m) for m in modes)  # type: ignore[attr-defined]


def fs_propeller_mask(props: object) -> int:
    """Bit mask of a propeller set (bit i = propeller i, 0-based)."""
    return sum(1 << int(i) for i in props)  # type: ignore[attr-defined]


def _fs_c_type(f: Field) -> str:
    return "uint32_t" if f.kind == "uint32" else _c_type(f)


def _fs_header() -> str:
    lines = [
        "/* fs_generated.h — GENERATED by `python -m firmware_port.codegen` from companion/failsafe.",
        " * DO NOT EDIT: change the Python reference and regenerate (a test fails when it is stale). */",
        "#ifndef FS_GENERATED_H",
        "#define FS_GENERATED_H",
        "",
        "#include <stdint.h>",
        "",
        "/* Compile-time capacities (no heap). */",
    ]
    for k, v in FS_CAPACITIES.items():
        lines.append(f"#define {k} {v}")
    lines += [
        f"#define FS_ROW_COUNT {len(_fsup.TRANSITIONS)}  /* supervisor.TRANSITIONS rows (= events per tick max) */",
        "",
        "/* Constants of the Python reference, float32. */",
        f"#define FS_GRAVITY_M_S2 {_c_float(_fsp.GRAVITY_M_S2)}  /* params.GRAVITY_M_S2 */",
        f"#define FS_MOTORS_OFF_MODES 0x{fs_mode_mask(_fsup._MOTORS_OFF_MODES):04x}u  /* supervisor._MOTORS_OFF_MODES */",
        f"#define FS_DESCENT_MODES 0x{fs_mode_mask(_fsup._DESCENT_MODES):04x}u  /* supervisor._DESCENT_MODES */",
        "",
    ]
    groups = [("FS_REPLAY", "companion.failsafe.params.LateralEstimatorParams.replay", "index")] + [
        (p, f"{cls.__module__}.{cls.__name__}", kind) for p, cls, kind in FS_ENUMS
    ]
    for prefix, label, kind in groups:
        order = "NONE = 0, then definition order" if kind == "none_first" else "definition order"
        lines.append(f"/* {label} ({order}) */")
        lines.append("enum {")
        members = fs_enum_members(prefix)
        for name, val in members:
            lines.append(f"    {name} = {val},")
        lines += [f"    {prefix}_COUNT = {len(members)}", "};", ""]
    for cname, cls in FS_STRUCTS:
        lines.append(f"/* {cls.__module__}.{cls.__name__}: same fields, same order. */")
        lines.append("typedef struct {")
        for f in fs_struct_fields(cls):
            arr = f"[{f.length}]" if f.length else ""
            comment = f"  /* {f.kind[5:]}_* */" if f.kind.startswith("enum:") else ""
            if f.kind == "uint32":
                comment = "  /* bit masks, bit i = propeller i (0-based) */"
            lines.append(f"    {_fs_c_type(f)} {f.name}{arr};{comment}")
        lines += [f"}} {cname};", ""]
    lines += [
        "/* One row of supervisor.TRANSITIONS: sources as a FS_MODE_* bit mask, target FS_MODE_*, timed 0/1;",
        " * row number = index + 1. The guards are the C code of fs_supervisor.c. */",
        "typedef struct {",
        "    uint32_t sources;",
        "    int32_t target;",
        "    uint8_t timed;",
        "} fs_transition_t;",
        "",
        "extern const fs_transition_t fs_transitions[FS_ROW_COUNT];",
        "/* supervisor._CONTROLLER: the FS_CONTROLLER_* of each FS_MODE_*. */",
        "extern const int8_t fs_mode_controller[FS_MODE_COUNT];",
        "",
        "void fs_lateral_estimator_params_default(fs_lateral_estimator_params_t *p);",
        "void fs_emergency_params_default(fs_emergency_params_t *p);",
        "void fs_supervisor_params_default(fs_supervisor_params_t *p);",
        "",
        "#endif /* FS_GENERATED_H */",
        "",
    ]
    return "\n".join(lines)


def fs_c_value(f: Field, val: Any) -> Any:
    """The C value of one failsafe parameter field (also used by the ctypes binding)."""
    if f.kind == "enum:FS_REPLAY":
        return FS_REPLAY.index(val)
    if f.name == "n_relaxed_hover_cases":
        return len(val)
    if f.kind == "uint32":
        masks = sorted(fs_propeller_mask(c) for c in val)
        return masks + [0] * (f.length - len(masks))
    if f.kind == "bool":
        return 1 if val else 0
    if f.kind == "int32":
        return int(val)
    return float(val)


def _fs_source_value(cls: type, f: Field) -> Any:
    obj = cls()
    name = "relaxed_hover_cases" if f.name == "n_relaxed_hover_cases" else f.name
    return fs_c_value(f, getattr(obj, name))


def _fs_defaults() -> str:
    lines = [
        "/* fs_defaults.c — GENERATED by `python -m firmware_port.codegen` from companion/failsafe (the",
        " * dataclass defaults of params.py, the rows of supervisor.TRANSITIONS and supervisor._CONTROLLER).",
        " * DO NOT EDIT. */",
        '#include "fs.h"',
        "",
    ]
    for cname, cls in FS_STRUCTS:
        fn = cname[: -len("_t")] + "_default"
        lines += [f"void {fn}({cname} *p)", "{"]
        for f in fs_struct_fields(cls):
            val = _fs_source_value(cls, f)
            if f.kind == "uint32":
                lines.append("    {")
                lines.append("        int32_t i;")
                lines.append(f"        for (i = 0; i < {f.length}; ++i) {{")
                lines.append(f"            p->{f.name}[i] = 0u;")
                lines.append("        }")
                lines.append("    }")
                for i, v in enumerate(val):
                    if v:
                        lines.append(f"    p->{f.name}[{i}] = 0x{v:x}u;")
            elif f.kind == "float":
                lines.append(f"    p->{f.name} = {_c_float(val)};")
            elif f.kind == "bool":
                lines.append(f"    p->{f.name} = {val}u;")
            elif f.kind.startswith("enum:"):
                lines.append(f"    p->{f.name} = {fs_enum_members(f.kind[5:])[val][0]};")
            else:
                lines.append(f"    p->{f.name} = {val};")
        lines += ["}", ""]
    modes = list(_fsup.Mode)
    lines.append("const fs_transition_t fs_transitions[FS_ROW_COUNT] = {")
    for t in _fsup.TRANSITIONS:
        lines.append(
            f"    {{0x{fs_mode_mask(t.sources):04x}u, FS_MODE_{t.target.name}, {1 if t.timed else 0}u}},"
            f"  /* row {t.row} */"
        )
    lines += ["};", "", "const int8_t fs_mode_controller[FS_MODE_COUNT] = {"]
    for m in modes:
        lines.append(f"    FS_CONTROLLER_{_fsup._CONTROLLER[m].name},  /* FS_MODE_{m.name} */")
    lines += ["};", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------
# [P3] relaxed-hover controller (companion/failsafe/relaxed_hover.py) and its failure table (tables.py)
# ------------------------------------------------------------------------------------------------------
RH_HEADER = ROOT / "include" / "fs_relaxed_generated.h"
RH_TABLE = ROOT / "src" / "fs_relaxed_table.c"
#: Capacities of the relaxed-hover port: a quadrocopter's 15 failure cases (every set leaving one propeller,
#: tables.failure_sets(4)), at most 3 LQR inputs (N_p − 1 for N_p >= 2 working propellers, [P3] §3.8).
RH_CAPACITIES = {"FS_RH_ROTORS_MAX": 4, "FS_RH_INPUTS_MAX": 3, "FS_RH_CASES_MAX": 16}
#: The fields of one fs_failure_case_t: (name, C type, array shape, what of tables.FailureCase).
RH_CASE_FIELDS: tuple[tuple[str, str, tuple[int, ...], str], ...] = (
    ("failed", "uint32_t", (), "the failed set, bit mask"),
    ("spin_up", "uint32_t", (), "tables.spin_up_set(table, failed), bit mask"),
    ("n_active", "int32_t", (), "working propellers N_p"),
    ("n_inputs", "int32_t", (), "LQR inputs m"),
    ("active", "int32_t", (4,), "solution.vehicle.active (airframe index of each working propeller)"),
    ("f_bar_N", "float", (4,), "solution.thrust_N of the working propellers, N"),
    ("f_bar_sum_N", "float", (), "their sum, N"),
    ("kappa_f", "float", (4,), "solution.vehicle.kappa_f (signed), N s^2/rad^2"),
    ("thrust_direction_B", "float", (3,), "solution.thrust_direction_B, n"),
    ("solution_spin_rate_rad_s", "float", (), "solution.spin_rate_rad_s (the spin-up hand-over)"),
    ("model_spin_rate_rad_s", "float", (), "model.spin_rate_rad_s, w̄ of ξ (3.24)"),
    ("C_CB", "float", (3, 3), "model.C_CB"),
    ("gain", "float", (3, 5), "gain K (m x 5), u = −K ξ"),
    ("input_map", "float", (4, 3), "model.input_map (N_p x m)"),
    ("spin_up_schedule", "int32_t", (), "index of its spin-up gain schedule in the table (-1: none)"),
)
#: The spin-up gain schedules (`relaxed_hover.spin_up_schedule`) of the cases flown while spinning up (the
#: spin-up sets of the others: the quadrocopter's two opposing pairs), held once in the table.
RH_SPIN_UP = {"FS_RH_SPIN_UP_MAX": 2, "FS_RH_SPIN_UP_GAINS": 9}


def rh_table_values(table: dict[frozenset[int], Any]) -> dict[str, Any]:
    """The C values of a relaxed-hover failure table (`tables.failure_table`): the fields of
    ``fs_failure_table_t`` and one dict per case (``RH_CASE_FIELDS``), zero-padded to the capacities. Also the
    ctypes binding's conversion (`fs_backend`). ValueError when the table exceeds the capacities."""
    from companion.failsafe.tables import spin_up_set

    cap_r, cap_m, cap_k = (RH_CAPACITIES[k] for k in ("FS_RH_ROTORS_MAX", "FS_RH_INPUTS_MAX", "FS_RH_CASES_MAX"))
    cases = sorted(table.items(), key=lambda kv: (len(kv[0]), sorted(kv[0])))
    if not cases:
        raise ValueError("relaxed-hover table: no failure cases")
    v0 = cases[0][1].solution.vehicle
    n_rotors = v0.params.n_rotors
    if n_rotors > cap_r or len(cases) > cap_k:
        raise ValueError(f"relaxed-hover table: the C port holds {cap_k} cases of at most {cap_r} rotors, got "
                         f"{len(cases)} cases of {n_rotors}")

    def pad(vals: Any, n: int) -> list[float]:
        out = [float(x) for x in vals]
        return out + [0.0] * (n - len(out))

    out_cases = []
    for failed, case in cases:
        sol, model = case.solution, case.model
        v = sol.vehicle
        if v.params != v0.params:
            raise ValueError("relaxed-hover table: cases of different airframes")
        f_bar = [float(sol.thrust_N[i]) for i in v.active]
        m = int(model.input_map.shape[1])
        out_cases.append({
            "failed": fs_propeller_mask(failed),
            "spin_up": fs_propeller_mask(spin_up_set(table, failed)),
            "n_active": len(v.active),
            "n_inputs": m,
            "active": [int(i) for i in v.active] + [0] * (cap_r - len(v.active)),
            "f_bar_N": pad(f_bar, cap_r),
            "f_bar_sum_N": float(sum(f_bar)),
            "kappa_f": pad(v.kappa_f, cap_r),
            "thrust_direction_B": pad(sol.thrust_direction_B, 3),
            "solution_spin_rate_rad_s": float(sol.spin_rate_rad_s),
            "model_spin_rate_rad_s": float(model.spin_rate_rad_s),
            "C_CB": [pad(row, 3) for row in model.C_CB],
            "gain": [pad(row, 5) for row in case.gain] + [[0.0] * 5] * (cap_m - m),
            "input_map": [pad(row, cap_m) for row in model.input_map]
            + [[0.0] * cap_m] * (cap_r - len(v.active)),
            "spin_up_schedule": -1,
        })
    spin_cases = sorted({spin_up_set(table, f) for f in table if spin_up_set(table, f) != f},
                        key=lambda f: (len(f), sorted(f)))
    rates, gains = _rh_spin_up_values(table, spin_cases, out_cases)
    p = v0.params
    return {"n_rotors": n_rotors, "n_cases": len(out_cases), "mass_kg": float(p.mass_kg),
            "gravity_m_s2": float(p.gravity_m_s2), "thrust_min_N": float(p.thrust_min_N),
            "thrust_max_N": float(p.thrust_max_N), "cases": out_cases,
            "n_spin_up_schedules": sum(1 for c in out_cases if c["spin_up_schedule"] >= 0),
            "spin_up_rate_rad_s": rates, "spin_up_gain": gains}


def _rh_spin_up_values(table: dict[frozenset[int], Any], spin_cases: list[frozenset[int]],
                       out_cases: list[dict[str, Any]]) -> tuple[list[list[float]], list[list[list[float]]]]:
    """The table's spin-up schedules (zero-padded rates and gain rows), numbering each scheduled case's
    ``spin_up_schedule`` in ``out_cases``."""
    from companion.failsafe.relaxed_hover import SPIN_UP_GAIN_FRACTIONS, spin_up_schedule

    k_max, g = RH_SPIN_UP["FS_RH_SPIN_UP_MAX"], RH_SPIN_UP["FS_RH_SPIN_UP_GAINS"]
    if len(SPIN_UP_GAIN_FRACTIONS) != g:
        raise ValueError(f"relaxed-hover table: the C port holds {g} spin-up gains, got {len(SPIN_UP_GAIN_FRACTIONS)}")
    rates: list[list[float]] = []
    gains: list[list[list[float]]] = []
    for failed in spin_cases:
        sched = spin_up_schedule(table[failed])
        if sched is None:
            continue
        if len(rates) == k_max:
            raise ValueError(f"relaxed-hover table: the C port holds {k_max} spin-up schedules")
        mask = fs_propeller_mask(failed)
        next(c for c in out_cases if c["failed"] == mask)["spin_up_schedule"] = len(rates)
        rates.append([float(x) for x in sched[0]])
        gains.append([[float(x) for x in row] for row in sched[1]])
    while len(rates) < k_max:
        rates.append([0.0] * g)
        gains.append([[0.0] * 5] * g)
    return rates, gains


def _rh_header() -> str:
    from companion.failsafe.relaxed_hover import RelaxedHoverPhase

    lines = [
        "/* fs_relaxed_generated.h — GENERATED by `python -m firmware_port.codegen` from companion/failsafe",
        " * (relaxed_hover.py, params.RelaxedHoverParams, tables.FailureCase). DO NOT EDIT. */",
        "#ifndef FS_RELAXED_GENERATED_H",
        "#define FS_RELAXED_GENERATED_H",
        "",
        "#include <stdint.h>",
        "",
        "/* Compile-time capacities (no heap). */",
    ]
    for k, v in {**RH_CAPACITIES, **RH_SPIN_UP}.items():
        lines.append(f"#define {k} {v}")
    lines += ["", "/* companion.failsafe.relaxed_hover.RelaxedHoverPhase (definition order) */", "enum {"]
    for i, ph in enumerate(RelaxedHoverPhase):
        lines.append(f"    FS_RH_PHASE_{ph.name} = {i},")
    lines += [f"    FS_RH_PHASE_COUNT = {len(RelaxedHoverPhase)}", "};", ""]
    lines.append("/* companion.failsafe.params.RelaxedHoverParams: same fields, same order. */")
    lines.append("typedef struct {")
    for f in fs_struct_fields(_fsp.RelaxedHoverParams):
        lines.append(f"    {_fs_c_type(f)} {f.name};")
    lines += ["} fs_relaxed_hover_params_t;", ""]
    lines.append("/* One tables.FailureCase, as the controller needs it (per working propeller i < n_active). */")
    lines.append("typedef struct {")
    dims = {4: "FS_RH_ROTORS_MAX", 3: "FS_RH_INPUTS_MAX"}
    for name, ctype, shape, what in RH_CASE_FIELDS:
        arr = ""
        if name in ("active", "f_bar_N", "kappa_f"):
            arr = "[FS_RH_ROTORS_MAX]"
        elif name == "gain":
            arr = "[FS_RH_INPUTS_MAX][5]"
        elif name == "input_map":
            arr = "[FS_RH_ROTORS_MAX][FS_RH_INPUTS_MAX]"
        elif shape:
            arr = "".join(f"[{d}]" for d in shape)
        _ = dims
        lines.append(f"    {ctype} {name}{arr}; /* {what} */")
    lines += [
        "} fs_failure_case_t;",
        "",
        "/* tables.failure_table(params, control): the airframe's numbers and its cases (find by mask). */",
        "typedef struct {",
        "    int32_t n_rotors;",
        "    int32_t n_cases;",
        "    float mass_kg;",
        "    float gravity_m_s2;",
        "    float thrust_min_N;",
        "    float thrust_max_N;",
        "    fs_failure_case_t cases[FS_RH_CASES_MAX];",
        "    int32_t n_spin_up_schedules;",
        "    float spin_up_rate_rad_s[FS_RH_SPIN_UP_MAX][FS_RH_SPIN_UP_GAINS]; /* |w| of each design, rad/s */",
        "    float spin_up_gain[FS_RH_SPIN_UP_MAX][FS_RH_SPIN_UP_GAINS][5]; /* gain row K(w) of each design */",
        "} fs_failure_table_t;",
        "",
        "/* The committed failure table of the default airframe (params.hummingbird(), RelaxedHoverParams()). */",
        "extern const fs_failure_table_t fs_relaxed_table_default;",
        "void fs_relaxed_hover_params_default(fs_relaxed_hover_params_t *p);",
        "",
        "#endif /* FS_RELAXED_GENERATED_H */",
        "",
    ]
    return "\n".join(lines)


def _rh_c(v: Any) -> str:
    if isinstance(v, list):
        return "{" + ", ".join(_rh_c(x) for x in v) + "}"
    if isinstance(v, float):
        return _c_float(v)
    return str(v)


def _rh_table_source() -> str:
    from companion.failsafe.params import RelaxedHoverParams, hummingbird
    from companion.failsafe.tables import failure_table

    lines = [
        "/* fs_relaxed_table.c — GENERATED by `python -m firmware_port.codegen` from companion/failsafe: the",
        " * RelaxedHoverParams defaults and tables.failure_table(hummingbird(), RelaxedHoverParams()) (hover",
        " * solutions of hover_table_data.py, linearisation and LQR gains), float32. DO NOT EDIT. */",
        '#include "fs_relaxed.h"',
        "",
        "void fs_relaxed_hover_params_default(fs_relaxed_hover_params_t *p)",
        "{",
    ]
    obj = RelaxedHoverParams()
    for f in fs_struct_fields(RelaxedHoverParams):
        val = fs_c_value(f, getattr(obj, f.name))
        lines.append(f"    p->{f.name} = {_c_float(val) if f.kind == 'float' else f'{val}u'};")
    lines += ["}", ""]
    t = rh_table_values(failure_table(hummingbird(), RelaxedHoverParams()))
    lines += [
        "const fs_failure_table_t fs_relaxed_table_default = {",
        f"    {t['n_rotors']},",
        f"    {t['n_cases']},",
        f"    {_c_float(t['mass_kg'])},",
        f"    {_c_float(t['gravity_m_s2'])},",
        f"    {_c_float(t['thrust_min_N'])},",
        f"    {_c_float(t['thrust_max_N'])},",
        "    {",
    ]
    for c in t["cases"]:
        props = [i for i in range(t["n_rotors"]) if c["failed"] >> i & 1]
        lines.append(f"        {{ /* failed {props} */")
        for name, ctype, _, _ in RH_CASE_FIELDS:
            val = c[name]
            text = f"0x{val:x}u" if ctype == "uint32_t" else _rh_c(val)
            lines.append(f"            {text}, /* {name} */")
        lines.append("        },")
    lines += ["    },", f"    {t['n_spin_up_schedules']},", f"    {_rh_c(t['spin_up_rate_rad_s'])},",
              f"    {_rh_c(t['spin_up_gain'])},", "};", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------
# the GLR propeller-loss detector (companion/failsafe/propeller_loss.py GlrPropellerLossDetector)
# ------------------------------------------------------------------------------------------------------
GLR_HEADER = ROOT / "include" / "fs_glr_generated.h"
GLR_DEFAULTS = ROOT / "src" / "fs_glr_defaults.c"
#: Capacities of the detector port: 4 rotors (single-propeller hypotheses only: opposing_pairs = False, the
#: default), an onset window of at most 200 IMU samples (the default window_s 0.15 s at 1 kHz is 150): the
#: caller-owned state holds 2 x 4 x 200 running onset sums (6.4 KB).
GLR_CAPACITIES = {"FS_GLR_ROTORS_MAX": 4, "FS_GLR_WINDOW_MAX": 200}
#: (C type name, Python dataclass) of the detector's parameter structs (tuples of 3 floats become float[3]).
GLR_STRUCTS: tuple[tuple[str, type], ...] = (
    ("fs_glr_detector_params_t", _fsp.GlrDetectorParams),
    ("fs_propeller_loss_params_t", _fsp.PropellerLossParams),
    ("fs_esc_current_params_t", _EscCurrentParams),
)
#: fs_glr_vehicle_t: what the detector needs of `MulticopterParams` / `Multicopter` (name, C type, shape).
GLR_VEHICLE_FIELDS: tuple[tuple[str, str, tuple[int, ...]], ...] = (
    ("n_rotors", "int32_t", ()),
    ("mass_kg", "float", ()),
    ("rotor_positions_m", "float", (4, 3)),
    ("kappa_f", "float", (4,)),
    ("inertia_kg_m2", "float", (3, 3)),
    ("inertia_inv", "float", (3, 3)),
    ("rot_drag_N_m_s2", "float", (3, 3)),
    ("kappa_tau_N_m_s2", "float", ()),
    ("rotor_inertia_zz_kg_m2", "float", ()),
    ("tau_motor_s", "float", ()),
)


def glr_struct_fields(cls: type) -> list[Field]:
    """C fields of a detector parameter dataclass: `fs_struct_fields`, with tuple fields as float arrays."""
    hints = get_type_hints(cls)
    out: list[Field] = []
    for f in dataclasses.fields(cls):
        if hints[f.name] == tuple[float, float, float]:
            out.append(Field(f.name, "float", 3))
        else:
            out.extend(fs_struct_fields(_one_field(cls, f.name)))
    return out


def _one_field(cls: type, name: str) -> type:
    f = next(x for x in dataclasses.fields(cls) if x.name == name)
    return dataclasses.make_dataclass(cls.__name__, [(name, get_type_hints(cls)[name], f)])


def glr_c_value(f: Field, val: Any) -> Any:
    if f.length:
        return [float(x) for x in val]
    return fs_c_value(f, val)


def glr_vehicle_values(vehicle: Any) -> dict[str, Any]:
    """The fs_glr_vehicle_t values of a `MulticopterParams` (ValueError above the rotor capacity)."""
    import numpy as np

    cap = GLR_CAPACITIES["FS_GLR_ROTORS_MAX"]
    n = vehicle.n_rotors
    if n > cap:
        raise ValueError(f"the C detector holds at most {cap} rotors, got {n}")
    pos = [[float(c) for c in r] for r in vehicle.rotor_positions_array] + [[0.0, 0.0, 0.0]] * (cap - n)
    kf = [float(k) for k in vehicle.kappa_f_signed] + [0.0] * (cap - n)
    inertia = vehicle.inertia_array
    return {"n_rotors": n, "mass_kg": float(vehicle.mass_kg), "rotor_positions_m": pos, "kappa_f": kf,
            "inertia_kg_m2": inertia.tolist(), "inertia_inv": np.linalg.inv(inertia).tolist(),
            "rot_drag_N_m_s2": vehicle.rot_drag_array.tolist(), "kappa_tau_N_m_s2": float(vehicle.kappa_tau_N_m_s2),
            "rotor_inertia_zz_kg_m2": float(vehicle.rotor_inertia_zz_kg_m2), "tau_motor_s": float(vehicle.tau_motor_s)}


def glr_thresholds(params: Any) -> list[float]:
    """The GLR threshold h for 1 .. FS_GLR_ROTORS_MAX single-propeller hypotheses (`glr_threshold`)."""
    from companion.failsafe.propeller_loss import glr_threshold

    window = max(1, round(params.window_s * params.design_rate_hz))
    return [glr_threshold(params.false_alarms, params.design_duration_s, params.design_rate_hz, window, k)
            for k in range(1, GLR_CAPACITIES["FS_GLR_ROTORS_MAX"] + 1)]


def _glr_header() -> str:
    lines = [
        "/* fs_glr_generated.h — GENERATED by `python -m firmware_port.codegen` from companion/failsafe",
        " * (params.GlrDetectorParams, params.PropellerLossParams, propeller_loss.EscCurrentParams). DO NOT EDIT. */",
        "#ifndef FS_GLR_GENERATED_H",
        "#define FS_GLR_GENERATED_H",
        "",
        "#include <stdint.h>",
        "",
        "/* Compile-time capacities (no heap). */",
    ]
    for k, v in GLR_CAPACITIES.items():
        lines.append(f"#define {k} {v}")
    lines.append("")
    for cname, cls in GLR_STRUCTS:
        lines.append(f"/* {cls.__module__}.{cls.__name__}: same fields, same order. */")
        lines.append("typedef struct {")
        for f in glr_struct_fields(cls):
            arr = f"[{f.length}]" if f.length else ""
            lines.append(f"    {_fs_c_type(f)} {f.name}{arr};")
        lines += [f"}} {cname};", ""]
    lines.append("/* What the detector needs of params.MulticopterParams (kappa_f signed; inertia_inv = I_B^-1). */")
    lines.append("typedef struct {")
    for name, ctype, shape in GLR_VEHICLE_FIELDS:
        arr = "".join(f"[{'FS_GLR_ROTORS_MAX' if d == 4 else d}]" for d in shape)
        lines.append(f"    {ctype} {name}{arr};")
    lines += [
        "} fs_glr_vehicle_t;",
        "",
        "void fs_glr_detector_params_default(fs_glr_detector_params_t *p);",
        "void fs_propeller_loss_params_default(fs_propeller_loss_params_t *p);",
        "void fs_esc_current_params_default(fs_esc_current_params_t *p);",
        "/* params.hummingbird() */",
        "extern const fs_glr_vehicle_t fs_glr_vehicle_default;",
        "/* glr_threshold for 1 .. FS_GLR_ROTORS_MAX hypotheses with the default GlrDetectorParams */",
        "extern const float fs_glr_thresholds_default[FS_GLR_ROTORS_MAX];",
        "",
        "#endif /* FS_GLR_GENERATED_H */",
        "",
    ]
    return "\n".join(lines)


def _glr_defaults() -> str:
    from companion.failsafe.params import hummingbird

    lines = [
        "/* fs_glr_defaults.c — GENERATED by `python -m firmware_port.codegen` from companion/failsafe (the",
        " * GlrDetectorParams / PropellerLossParams / EscCurrentParams defaults, params.hummingbird(), the default",
        " * thresholds).",
        " * DO NOT EDIT. */",
        '#include "fs_glr.h"',
        "",
    ]
    for cname, cls in GLR_STRUCTS:
        fn = cname[: -len("_t")] + "_default"
        lines += [f"void {fn}({cname} *p)", "{"]
        obj = cls()
        for f in glr_struct_fields(cls):
            val = glr_c_value(f, getattr(obj, f.name))
            if f.length:
                for i, v in enumerate(val):
                    lines.append(f"    p->{f.name}[{i}] = {_c_float(v)};")
            elif f.kind == "float":
                lines.append(f"    p->{f.name} = {_c_float(val)};")
            elif f.kind == "bool":
                lines.append(f"    p->{f.name} = {val}u;")
            else:
                lines.append(f"    p->{f.name} = {val};")
        lines += ["}", ""]
    v = glr_vehicle_values(hummingbird())
    lines.append("const fs_glr_vehicle_t fs_glr_vehicle_default = {")
    for name, _, _ in GLR_VEHICLE_FIELDS:
        lines.append(f"    {_rh_c(v[name])}, /* {name} */")
    lines += ["};", "", "const float fs_glr_thresholds_default[FS_GLR_ROTORS_MAX] = {"]
    lines.append("    " + ", ".join(_c_float(h) for h in glr_thresholds(_fsp.GlrDetectorParams())))
    lines += ["};", ""]
    return "\n".join(lines)


def generate() -> dict[Path, str]:
    """The generated files and their contents."""
    return {
        HEADER: _header(),
        DEFAULTS: _defaults(),
        MP_HEADER: _mp_header(),
        FS_HEADER: _fs_header(),
        FS_DEFAULTS: _fs_defaults(),
        RH_HEADER: _rh_header(),
        RH_TABLE: _rh_table_source(),
        GLR_HEADER: _glr_header(),
        GLR_DEFAULTS: _glr_defaults(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_port.codegen", description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a committed generated file is stale")
    args = ap.parse_args(argv)
    stale = []
    for path, text in generate().items():
        current = path.read_text() if path.exists() else None
        if current != text:
            stale.append(path)
            if not args.check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text)
    rel = [str(p.relative_to(ROOT.parent)) for p in stale]
    if args.check:
        if stale:
            print("stale generated files (run `python -m firmware_port.codegen`): " + ", ".join(rel))
            return 1
        print("generated files are fresh")
        return 0
    print("wrote " + (", ".join(rel) if rel else "nothing (already fresh)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
