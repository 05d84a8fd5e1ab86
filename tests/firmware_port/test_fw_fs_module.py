"""The C failsafe port as a module: its constants and tables come from companion/failsafe (generated, C
defaults equal the dataclass defaults field by field), it compiles warning-free as strict float32 C99 for
the host and the Cortex-M4F, its own budget line holds (flash, stack, instructions per tick), its sin/cos is
accurate, and bad input gets a clear error."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from companion.failsafe import supervisor as S
from companion.failsafe.lateral_estimator import OffboardUpdate
from companion.failsafe.params import EmergencyParams, LateralEstimatorParams, SupervisorParams
from firmware_port import budget as B
from firmware_port import codegen
from firmware_port import fs_backend as F
from firmware_port import sources as S_

STRICT = (*S_.WARNINGS, "-Wconversion", "-Wshadow", "-Wcast-qual", "-Wstrict-prototypes", "-Wmissing-prototypes")


def test_enums_and_table_are_generated_from_the_python() -> None:
    header = codegen.FS_HEADER.read_text()
    for i, m in enumerate(S.Mode):
        assert f"FS_MODE_{m.name} = {i}," in header
    for i, r in enumerate(S.Reason):
        assert f"FS_REASON_{r.name} = {i + 1}," in header
    assert "FS_REASON_NONE = 0," in header and "FS_REPLAY_STORED = 1," in header
    lib = F.library()
    table = (ctypes.c_uint32 * 3 * len(S.TRANSITIONS)).in_dll(lib, "fs_transitions")  # {u32, i32, u8} rows
    for t, row in zip(S.TRANSITIONS, table, strict=True):
        assert row[0] == codegen.fs_mode_mask(t.sources)
        assert row[1] == list(S.Mode).index(t.target)
        assert row[2] & 0xFF == int(t.timed)


@pytest.mark.parametrize(
    ("cls", "fn"),
    [
        (LateralEstimatorParams, "fs_lateral_estimator_params_default"),
        (EmergencyParams, "fs_emergency_params_default"),
        (SupervisorParams, "fs_supervisor_params_default"),
    ],
)
def test_c_defaults_equal_the_dataclass_defaults(cls: type, fn: str) -> None:
    ref = F.params_struct(cls())
    got = type(ref)()
    getattr(F.library(), fn)(ctypes.byref(got))
    names = [f.name for f in codegen.fs_struct_fields(cls)]
    assert [n for n, _ in type(ref)._fields_] == names
    for n in names:
        a, b = getattr(ref, n), getattr(got, n)
        assert (list(a) if hasattr(a, "__len__") else a) == (list(b) if hasattr(b, "__len__") else b), n
    if cls is SupervisorParams:
        assert got.n_relaxed_hover_cases == 6 and sorted(got.relaxed_hover_cases[:6]) == [1, 2, 4, 5, 8, 10]


def _compile(cc: str, flags: tuple[str, ...], out: Path) -> None:
    for src in S_.FS_SOURCES:
        res = subprocess.run(
            [cc, *flags, f"-I{S_.ROOT / S_.INCLUDE_DIR}", "-c", str(S_.ROOT / src), "-o",
             str(out / (Path(src).stem + ".o"))],
            capture_output=True, text=True,
        )
        assert res.returncode == 0 and res.stderr == "", f"{src}:\n{res.stderr}"


def test_failsafe_sources_compile_warning_free_as_strict_c99(tmp_path: Path) -> None:
    _compile(shutil.which("cc") or "gcc", (*STRICT, *S_.COMMON, "-O2"), tmp_path)
    arm = shutil.which(S_.ARM_CC)
    if arm is None:
        pytest.fail(f"{S_.ARM_CC} not installed (apt-get install gcc-arm-none-eabi)")
    _compile(arm, (*STRICT, *S_.ARM_FLAGS[len(S_.WARNINGS):]), tmp_path)


def test_the_failsafe_module_budget(tmp_path: Path) -> None:
    try:
        m = B.measure_fs(tmp_path)
    except B.ToolMissing as exc:
        pytest.fail(f"budget check cannot run: {exc}")
    report = B.check(m, B.load_budget())
    print("\n".join(report.lines))
    assert report.failures == [], "\n".join(report.lines)
    v = m.values
    assert v["fs_flash_bytes"] <= 4096 and v["fs_static_ram_bytes"] == 0 and v["fs_stack_bytes"] <= 512
    assert v["instr_fs_tick"] <= 1500 and v["instr_fs_update"] <= 4000
    assert m.undefined == [] and m.double_helpers == [] and m.f64_instructions == 0
    assert m.module_stack_paths["fs"][0].endswith("fs_tick")
    assert m.info["fs_cpu_load_pct"] < 1.5  # 800 Hz ticks + 10 Hz updates on the 168 MHz Cortex-M4F
    assert all(f"fs_{k}" in B.load_budget() for k in ("flash_bytes", "stack_bytes", "static_ram_bytes"))


def test_own_sin_cos_is_float32_accurate() -> None:
    fn = F.library().fs_sincosf
    fn.restype = None
    fn.argtypes = [ctypes.c_float, ctypes.POINTER(ctypes.c_float), ctypes.POINTER(ctypes.c_float)]
    s, c = ctypes.c_float(), ctypes.c_float()
    xs = np.float32(np.linspace(-2 * math.pi, 2 * math.pi, 4001))
    err = 0.0
    for x in xs:
        fn(float(x), ctypes.byref(s), ctypes.byref(c))
        err = max(err, abs(s.value - math.sin(float(x))), abs(c.value - math.cos(float(x))))
    assert err < 2.5e-7  # 2 ulp of 1
    fn(math.inf, ctypes.byref(s), ctypes.byref(c))
    assert math.isnan(s.value) and math.isnan(c.value)


def test_bad_input_gets_a_clear_error() -> None:
    with pytest.raises(ValueError, match="capacity"):
        F.LateralEstimatorC(LateralEstimatorParams(delay_steps=65))
    with pytest.raises(ValueError, match="domain"):
        F.LateralEstimatorC(LateralEstimatorParams(), [math.nan, 0.0, 0.0])
    est = F.LateralEstimatorC(LateralEstimatorParams())
    with pytest.raises(ValueError, match="age_steps"):
        est.apply_update(OffboardUpdate(0, 0, 0, 0, 0, 1), -1)
    with pytest.raises(ValueError, match="3 elements"):
        est.propagate([0.0, 0.0], [0.0, 0.0], 9.81)
    st = S.initial_state()
    with pytest.raises(ValueError, match="propeller indices"):
        F.step(st, S.SupervisorInputs(True, 0.0, 0.0, 0.0, failed_propellers=frozenset({40})), 0.1)
    with pytest.raises(ValueError, match="now_s"):
        F.step(st, S.SupervisorInputs(True, 0.0, 0.0, 0.0), math.nan)
    # the C entry point itself refuses parameters outside the dataclass domain
    p = F.params_struct(LateralEstimatorParams())
    p.filter_lambda = 1.5
    raw = F.LateralEstimatorStateC()
    assert F.library().fs_lateral_estimator_init(ctypes.byref(raw), ctypes.byref(p), None) == -1
    # a huge age is clipped to the stored history, as in the Python
    assert est.apply_update(OffboardUpdate(0, 0, 0, 0, 0, 1), 10**12).steps_since_update == 0
