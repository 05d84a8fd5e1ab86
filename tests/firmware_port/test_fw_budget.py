"""The budget check (firmware_port/budget.py) run by the default test run: flash ≤ 24 KiB, static RAM ≤ 2 KiB,
worst stack ≤ 1 KiB on the Cortex-M4F; ≤ 4000 host instructions per predict + accelerometer update and
≤ 1500 per range update; no double-precision helper; nothing above the committed budget (measured + 10 %)."""

from __future__ import annotations

import pytest

from firmware_port import budget as B


@pytest.fixture(scope="module")
def report() -> B.BudgetReport:
    try:
        m = B.measure()
    except B.ToolMissing as exc:  # loud: CI must install the toolchain (see firmware_port/README.md)
        pytest.fail(f"budget check cannot run: {exc}")
    r = B.check(m, B.load_budget())
    print("\n".join(r.lines))
    return r


def test_every_target_and_committed_budget_holds(report: B.BudgetReport) -> None:
    assert report.failures == [], "\n".join(report.lines)


def test_the_issue_targets(report: B.BudgetReport) -> None:
    v = report.measurement.values
    # flash: 24 KiB since the anchor-bias states (16 KiB before; the reason in docs/firmware_port.md §3a)
    assert v["flash_bytes"] <= 24 * 1024 and v["static_ram_bytes"] <= 2048 and v["stack_bytes"] <= 1024
    assert v["instr_predict_accel_B"] <= 4000 and v["instr_predict_accel_A"] <= 4000
    assert v["instr_range_B"] <= 1500 and v["instr_range_A"] <= 1500
    assert report.measurement.double_helpers == [] and report.measurement.f64_instructions == 0
    assert report.measurement.undefined == []  # no libc at all (own sin/cos, builtin sqrt)


def test_the_motion_primitive_module_budget(report: B.BudgetReport) -> None:
    # the [P1] primitive port's own line: 8 KiB flash, no static RAM, 1 KiB stack, <= 12 000 instructions
    # per primitive (generate + input test + one plane test, Sec. 8 mix) on the VFPv4-like proxy
    v = report.measurement.values
    assert v["mp_flash_bytes"] <= 8 * 1024 and v["mp_static_ram_bytes"] == 0 and v["mp_stack_bytes"] <= 1024
    assert v["instr_mp_primitive"] <= 12000
    assert v["flash_bytes"] + v["mp_flash_bytes"] <= 32 * 1024  # the two module targets (24 + 8 KiB)
    assert report.measurement.module_stack_paths["mp"][0].endswith("mp_evaluate_batch")


def test_the_committed_budget_covers_every_metric(report: B.BudgetReport) -> None:
    budget = B.load_budget()
    assert set(report.measurement.values) <= set(budget)
    for key, target in B.TARGETS.items():
        assert budget[key] <= max(target, 1) * 1.1 + 1  # the ratchet never sits far above a target


def test_the_check_fails_on_a_regression_or_a_double_helper(report: B.BudgetReport) -> None:
    m = report.measurement
    worse = B.Measurement(values=dict(m.values), undefined=["__aeabi_dmul"], double_helpers=["__aeabi_dmul"])
    worse.values["instr_range_B"] = B.load_budget()["instr_range_B"] + 1
    failures = B.check(worse, B.load_budget()).failures
    assert any("instr_range_B" in f for f in failures) and any("double precision" in f for f in failures)
    assert B.tightened(m, {"flash_bytes": 10})["flash_bytes"] == 10  # only ever tightens


def test_cpu_load_estimate_is_a_few_percent(report: B.BudgetReport) -> None:
    i = report.measurement.info
    assert 0.5 < i["cpu_load_runtime_pct"] < 10.0 and i["us_per_tick"] < 100.0
