"""The C port's constants come from the Python reference: the generated files are fresh and the C defaults
equal the dataclass defaults field by field."""

from __future__ import annotations

import dataclasses

import pytest

from companion.estimation import params as P
from companion.estimation.state import Reason, StateIdx
from companion.estimation.supervisor import Fault, Flag
from firmware_port import backend as C
from firmware_port import codegen


def test_generated_files_are_fresh() -> None:
    assert codegen.main(["--check"]) == 0, "run: python -m firmware_port.codegen"


def test_motion_primitive_constants_and_enums_are_mirrored() -> None:
    from companion.trajectory import DEFAULT_DTAU_S, InputFeasibility
    from companion.trajectory.motion_primitive import EndCase

    header = codegen.MP_HEADER.read_text()
    for m in EndCase:
        assert f"MP_END_{m.name} = {int(m)}," in header
    for m in InputFeasibility:
        assert f"MP_INPUT_{m.name} = {int(m)}," in header
    assert f"#define MP_DEFAULT_DTAU_S {DEFAULT_DTAU_S}f" in header
    assert "    float f_min_m_s2;\n    float f_max_m_s2;\n    float w_max_rad_s;\n} mp_input_limits_t;" in header


def test_state_layout_and_enums_are_mirrored() -> None:
    header = codegen.HEADER.read_text()
    for m in StateIdx:
        assert f"EKF_STATE_{m.name} = {int(m)}," in header
    for i, r in enumerate(Reason):
        assert f"EKF_REASON_{r.name} = {i}," in header
    for i, f in enumerate(Fault):
        assert f"EKF_FAULT_{f.name} = {i + 1}," in header
    for i, f in enumerate(Flag):
        assert f"EKF_FLAG_{f.name} = 0x{1 << i:04x}u" in header


@pytest.mark.parametrize(("cname", "cls"), codegen.STRUCTS)
def test_parameter_structs_have_the_dataclass_fields_in_order(cname: str, cls: type) -> None:
    header = codegen.HEADER.read_text()
    body = header[
        header.index("typedef struct {", header.index(f"{cls.__module__}.{cls.__name__}:")) : header.index(
            f"}} {cname};"
        )
    ]
    names = [line.split()[1].split("[")[0].rstrip(";") for line in body.splitlines()[1:] if line.strip()]
    assert names == [f.name for f in dataclasses.fields(cls)]


def _walk(struct, obj, prefix=""):
    for f in codegen.struct_fields(type(obj)):
        val, cval = getattr(obj, f.name), getattr(struct, f.name)
        if f.kind.startswith("struct:"):
            yield from _walk(cval, val, prefix + f.name + ".")
        elif f.kind.startswith("enum:"):
            yield prefix + f.name, list(type(val)).index(val), cval
        elif f.kind == "bool":
            yield prefix + f.name, int(val), int(cval)
        elif f.length:
            yield prefix + f.name, [float(v) for v in val], list(cval)
        else:
            yield prefix + f.name, val, cval


def test_c_defaults_equal_the_python_defaults() -> None:
    c = C.ConfigC()
    C.library().ekf_config_default(c)
    ref = P.EstimatorConfig()
    n = 0
    for part in ("ekf", "init", "supervisor", "phase"):
        for name, py, cv in _walk(getattr(c, part), getattr(ref, part), part + "."):
            assert cv == pytest.approx(py, rel=1e-7, nan_ok=True), name  # NaN: "unknown" (anchor_bias_ground_z_m)
            n += 1
    assert n >= 55
    assert c.n_anchors == 5
    got = [v for i in range(5) for v in c.anchors_W_m[i]]
    assert got == pytest.approx([v for a in P.P6_DEFAULT_ANCHORS_M for v in a], rel=1e-7)
    assert C.library().ekf_config_check(c) == 0
    # and the checks reject what __post_init__ rejects
    bad = C.ConfigC()
    C.library().ekf_config_default(bad)
    bad.ekf.uwb_var_m2 = -1.0
    assert C.library().ekf_config_check(bad) == C.EKF_ERR_CONFIG
    bad.ekf.uwb_var_m2 = 0.0625
    bad.phase.landed_thrust_ratio = 1.5
    assert C.library().ekf_config_check(bad) == C.EKF_ERR_CONFIG
