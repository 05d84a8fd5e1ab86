"""Parity of the C [P3] relaxed-hover controller (``include/fs_relaxed.h``) with `companion.failsafe`.

The committed C failure table (``src/fs_relaxed_table.c``, generated) is the Python `failure_table()` rounded
to float32; `fs_backend.relaxed_hover_tick` on 10⁴ random (failed set, memory, state, reference, parameters)
agrees with `relaxed_hover_tick` within float32 tolerance with the same phase, case and saturation; a spin-up
sequence hands over to the minimum-power case at the same tick.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from companion.failsafe import (
    PositionReference,
    RelaxedHoverMemory,
    RelaxedHoverParams,
    VehicleState,
    failure_table,
    relaxed_hover_tick,
)
from companion.failsafe.relaxed_hover import RelaxedHoverPhase

fb = pytest.importorskip("firmware_port.fs_backend")

ATOL, RTOL = 2e-5, 2e-5      # the failsafe port's float32 tolerance (docs/firmware_port.md §6b)
N_RANDOM = 10_000
DT_S = 0.002


@pytest.fixture(scope="module")
def table() -> dict[frozenset[int], Any]:
    return failure_table()


def _rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Rotation matrices: half uniformly random, half within ~0.3 rad of level (Rodrigues)."""
    q = rng.normal(size=(n, 4))
    small = rng.random(n) < 0.5
    q[small, 0] = 1.0
    q[small, 1:] = rng.normal(0.0, 0.15, size=(int(small.sum()), 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def _close(a: Any, b: Any, atol: float = ATOL) -> float:
    """Worst excess over atol + RTOL |a| (<= 0: within tolerance)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b) - atol - RTOL * np.abs(a))) if a.size else -1.0


def test_the_committed_c_table_is_the_python_failure_table_in_float32(table: dict[frozenset[int], Any]) -> None:
    from firmware_port import codegen

    c = fb.default_table()
    vals = codegen.rh_table_values(table)
    assert (c.n_rotors, c.n_cases) == (4, 15) == (vals["n_rotors"], vals["n_cases"])
    for k in ("mass_kg", "gravity_m_s2", "thrust_min_N", "thrust_max_N"):
        assert getattr(c, k) == np.float32(vals[k])
    for i, case in enumerate(vals["cases"]):
        for name, _, _, _ in codegen.RH_CASE_FIELDS:
            got = np.array(getattr(c.cases[i], name)).tolist() if not isinstance(getattr(c.cases[i], name), int) \
                else getattr(c.cases[i], name)
            want = np.asarray(case[name], dtype=np.float32 if isinstance(np.asarray(case[name]).flat[0].item(),
                                                                         float) else np.int64)
            assert np.array_equal(np.asarray(got, dtype=want.dtype), want), (i, name)
    # the single failures spin up on the untilted opposing pair ([P3] §5.5): 0 -> {0, 2}, 3 -> {1, 3}
    spin = {frozenset(j for j in range(4) if c.cases[i].failed >> j & 1): c.cases[i].spin_up for i in range(15)}
    assert spin[frozenset({0})] == 0b0101 and spin[frozenset({3})] == 0b1010 and spin[frozenset({0, 2})] == 0b0101


def test_random_inputs_match_the_python_controller(table: dict[frozenset[int], Any]) -> None:
    rng = np.random.default_rng(20261224)
    keys = sorted(table, key=lambda f: (len(f), sorted(f)))
    Rs = _rotations(rng, N_RANDOM)
    params_sets = (RelaxedHoverParams(), RelaxedHoverParams(position_integral_gain_1_s=0.4, integral_limit_m_s2=0.5),
                   RelaxedHoverParams(saturate_thrust=False, use_spin_up=False),
                   RelaxedHoverParams(max_tilt_rad=0.3, spin_up_band=0.3, spin_up_hold_s=0.01))
    worst: dict[str, float] = {}
    seen = {"saturated": 0, "tilt_limited": 0, "handover": 0, "spin_up_case": 0, "no_feedback": 0}
    for n in range(N_RANDOM):
        failed = keys[int(rng.integers(len(keys)))]
        params = params_sets[n % len(params_sets)]
        su = None if rng.random() < 0.5 else keys[int(rng.integers(len(keys)))]
        mem = RelaxedHoverMemory(rng.normal(0.0, 0.3, 3),
                                 RelaxedHoverPhase.HOVER if rng.random() < 0.3 else RelaxedHoverPhase.SPIN_UP,
                                 float(rng.uniform(0.0, 0.35)), su)
        spin = table[su or failed].solution
        w = spin.thrust_direction_B * spin.spin_rate_rad_s * rng.uniform(0.8, 1.2) + rng.normal(0.0, 2.0, 3)
        state = VehicleState(rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3), Rs[n],
                             w if rng.random() < 0.7 else rng.normal(0.0, 15.0, 3))
        ref = PositionReference(rng.normal(0.0, 1.0, 3) * (3.0 if n % 5 == 0 else 1.0), rng.normal(0.0, 0.5, 3),
                                rng.normal(0.0, 0.5, 3), None if rng.random() < 0.7 else float(rng.normal(0.0, 1.0)),
                                bool(rng.random() < 0.9))
        mp, cp = relaxed_hover_tick(table, failed, mem, state, ref, params, DT_S)
        mc, cc = fb.relaxed_hover_tick(table, failed, mem, state, ref, params, DT_S)
        assert (mc.phase, mc.spin_up_failed, cc.failed_set) == (mp.phase, mp.spin_up_failed, cp.failed_set), n
        assert cc.saturated == cp.saturated, n
        seen["saturated"] += cp.saturated
        seen["handover"] += mem.phase is RelaxedHoverPhase.SPIN_UP and mp.phase is RelaxedHoverPhase.HOVER
        seen["spin_up_case"] += cp.failed_set != failed
        seen["no_feedback"] += not ref.use_position_feedback
        t = cp.accel_des_m_s2 + np.array([0.0, 0.0, 9.81])
        seen["tilt_limited"] += math.hypot(t[0], t[1]) > max(t[2], 1e-3) * math.tan(params.max_tilt_rad)
        case = table[cp.failed_set]
        kappa = np.zeros(4)
        kappa[list(case.solution.vehicle.active)] = np.abs(case.solution.vehicle.kappa_f)
        for k in ("n_des_W", "xi", "u_N", "accel_des_m_s2", "thrust_N"):
            worst[k] = max(worst.get(k, -1.0), _close(getattr(cp, k), getattr(cc, k)))
        worst["total_thrust_N"] = max(worst.get("total_thrust_N", -1.0), _close(cp.total_thrust_N, cc.total_thrust_N))
        # speeds through the thrust they stand for (s = sqrt(f/κ) amplifies float32 noise near f = 0)
        s_p, s_c = cp.speed_rad_s + state.body_rate_rad_s[2], cc.speed_rad_s + state.body_rate_rad_s[2]
        worst["speed_as_thrust"] = max(worst.get("speed_as_thrust", -1.0),
                                       _close(kappa * s_p * np.abs(s_p), kappa * s_c * np.abs(s_c)))
        worst["speed_where_f_ge_0.1N"] = max(worst.get("speed_where_f_ge_0.1N", -1.0),
                                             _close(cp.speed_rad_s[cp.thrust_N >= 0.1],
                                                    cc.speed_rad_s[cp.thrust_N >= 0.1], atol=2e-3))
        worst["memory"] = max(worst.get("memory", -1.0), _close(mp.position_error_integral_m_s,
                                                                mc.position_error_integral_m_s),
                              _close(mp.in_band_s, mc.in_band_s, atol=1e-6))
    assert all(v <= 0.0 for v in worst.values()), worst
    for k, lo in (("saturated", 500), ("tilt_limited", 500), ("handover", 100), ("spin_up_case", 1000),
                  ("no_feedback", 500)):
        assert seen[k] >= lo, (k, seen)


def test_a_spin_up_sequence_hands_over_at_the_same_tick(table: dict[frozenset[int], Any]) -> None:
    """Propeller 4 lost: the opposing-pair spin-up case, the spin rate ramping to w̄, then the minimum-power
    case from the same tick in both; each side chains its own memory."""
    failed = frozenset({3})
    spin = table[frozenset({1, 3})].solution
    params = RelaxedHoverParams(position_integral_gain_1_s=0.3)
    ref = PositionReference(np.array([0.0, 0.0, 2.0]))
    mem_p = mem_c = RelaxedHoverMemory()
    handover: dict[str, int] = {}
    for k in range(600):
        ramp = min(1.0, k / 250.0)
        w = spin.thrust_direction_B * spin.spin_rate_rad_s * ramp + np.array([0.3, -0.2, 0.0]) * math.sin(k / 7)
        state = VehicleState(np.array([0.01 * k / 600, -0.02, 2.0 - 0.1 * ramp]), np.array([0.05, 0.0, -0.1]),
                             _rotations(np.random.default_rng(k), 1)[0] if k % 97 == 0 else np.eye(3), w)
        mem_p, cp = relaxed_hover_tick(table, failed, mem_p, state, ref, params, DT_S)
        mem_c, cc = fb.relaxed_hover_tick(table, failed, mem_c, state, ref, params, DT_S)
        assert cc.failed_set == cp.failed_set and mem_c.phase is mem_p.phase, k
        assert _close(cp.thrust_N, cc.thrust_N) <= 0.0 and _close(cp.xi, cc.xi) <= 0.0, k
        for name, m in (("py", mem_p), ("c", mem_c)):
            if m.phase is RelaxedHoverPhase.HOVER and name not in handover:
                handover[name] = k
    assert handover["py"] == handover["c"]
    assert 150 < handover["py"] < 400  # in band (10 % of w̄) from ~225 ticks, held 0.3 s = 150 ticks


def test_errors_are_the_references(table: dict[frozenset[int], Any]) -> None:
    state = VehicleState(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
    ref = PositionReference(np.zeros(3))
    no_case = {f: c for f, c in table.items() if f != frozenset({3})}
    for fn in (relaxed_hover_tick, fb.relaxed_hover_tick):
        with pytest.raises(KeyError):
            fn(no_case, frozenset({3}), RelaxedHoverMemory(), state, ref, RelaxedHoverParams(), DT_S)
    with pytest.raises(ValueError, match="propeller indices"):
        fb.relaxed_hover_tick(table, frozenset({40}), RelaxedHoverMemory(), state, ref, RelaxedHoverParams(), DT_S)
    with pytest.raises(ValueError, match="must have 3 elements"):
        fb.relaxed_hover_tick(table, frozenset({3}), RelaxedHoverMemory(), replace(state, position_m=np.zeros(2)),
                              ref, RelaxedHoverParams(), DT_S)
    with pytest.raises(ValueError, match="no failure cases"):
        fb.table_struct({})


def test_the_relaxed_hover_module_budget(tmp_path: Any) -> None:
    """Its own budget line (Cortex-M4F object + proxy instruction count per 500 Hz tick), within target."""
    from firmware_port import budget as B
    from firmware_port import sources as S

    try:
        m = B.measure_rh(tmp_path)
    except B.ToolMissing as exc:
        pytest.fail(f"budget check cannot run: {exc}")
    report = B.check(m, B.load_budget())
    print("\n".join(report.lines))
    assert report.failures == [], "\n".join(report.lines)
    v = m.values
    assert v["rh_flash_bytes"] <= 8192 and v["rh_static_ram_bytes"] == 0 and v["rh_stack_bytes"] <= 512
    assert v["instr_rh_tick"] <= 2500
    assert m.undefined == [] and m.double_helpers == [] and m.f64_instructions == 0
    assert m.module_sections["rh"][".rodata"] >= 15 * 200  # the failure table is in flash (const)
    assert m.module_stack_paths["rh"][0].endswith("fs_relaxed_hover_tick")
    assert m.info["rh_cpu_load_pct"] < 1.0
    assert all(f"rh_{k}" in B.load_budget() for k in ("flash_bytes", "stack_bytes", "static_ram_bytes"))
    assert "instr_rh_tick" in B.load_budget()
    assert ("rh_", S.RH_SOURCES) in S.MODULES
