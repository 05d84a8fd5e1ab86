"""The plugin's parts without a session: fixture specs, the scenario file a served SITL loads."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from sitl.config import read_toml
from sitl.pytest_plugin import UwbSpec, UwbSpecError, _to_spec, _toml, resolve, served_scenario_file, uwb_spec
from sitl.scenario import list_scenarios, load_scenario, scenario_path
from sitl.testing import faults


@pytest.mark.parametrize("name", list_scenarios())
def test_a_bundled_scenario_written_back_as_toml_loads_to_the_same_scenario(name: str, tmp_path: Path) -> None:
    f = tmp_path / f"{name}.toml"
    f.write_text(_toml(read_toml(scenario_path(name))), encoding="utf-8")
    ours, theirs = load_scenario(f), load_scenario(name)
    assert repr(replace(ours, source="")) == repr(replace(theirs, source=""))   # numpy fields: compare by repr


def test_the_served_scenario_file_carries_the_parameters_overrides_and_timed_faults(tmp_path: Path) -> None:
    spec = uwb_spec("sitl_default", seed=4, params={"MIS_TAKEOFF_ALT": 3.5}, overrides={"duration_s": 30.0},
                    faults=[faults.gps_loss(at_s=5.0, duration_s=2.0), {"kind": "wind", "t_s": 1.0,
                                                                        "velocity_m_s": [1.0, 0.0, 0.0]}])
    r = resolve(spec, "uwb_sitl")
    served = load_scenario(served_scenario_file(r, tmp_path), {"seed": 4})  # the seed is on the command line
    assert served.px4.params == r.scenario.px4.params and ("MIS_TAKEOFF_ALT", 3.5) in served.px4.params
    assert served.faults == r.scenario.faults and [f.kind for f in served.faults] == ["wind", "gps_off"]
    assert served.duration_s == 30.0 and served.seed == r.scenario.seed == 4
    assert served_scenario_file(resolve(uwb_spec(seed=2), "uwb_sitl"), tmp_path).endswith("sitl_default.toml")


def test_specs_merge_field_by_field_and_the_command_line_seed_fills_in() -> None:
    marker = UwbSpec("hover", 3, {"MIS_TAKEOFF_ALT": 2.0})
    assert marker.merged(UwbSpec(seed=5)) == UwbSpec("hover", 5, {"MIS_TAKEOFF_ALT": 2.0})
    assert resolve(UwbSpec(), "uwb_vehicle", cli_seed=9).scenario.seed == 9
    assert resolve(UwbSpec(seed=1), "uwb_vehicle", cli_seed=9).scenario.seed == 1
    assert resolve(UwbSpec(), "uwb_companion").scenario.px4.aiding == "vision"   # PX4 on the companion's ODOMETRY
    assert resolve(UwbSpec(), "uwb_vehicle").scenario.px4.aiding == "gps"


@pytest.mark.parametrize(("spec", "fixture", "message"), [
    (UwbSpec("nope"), "uwb_vehicle", "unknown scenario 'nope'"),
    (UwbSpec(seed=-1), "uwb_vehicle", "seed = -1"),
    (UwbSpec(overrides={"mission": {"pattern": "zigzag"}}), "uwb_vehicle", "pattern"),
    (UwbSpec(faults=(faults.link_loss("gcs", at_s=1.0),)), "uwb_companion", "one link, 'onboard'"),
    (UwbSpec(faults=(faults.link_loss(at_s=1.0),)), "uwb_sitl", "time-triggered vehicle faults only"),
    (UwbSpec(faults=("uwb_off",)), "uwb_vehicle", "expected a sitl.testing.Fault"),
    (UwbSpec(faults=({"kind": "uwb_off", "t_s": 1.0, "duraton_s": 2.0},)), "uwb_vehicle", "duraton_s is not a known key"),
    (UwbSpec(overrides={"mision": {}}), "uwb_vehicle", "mision is not a known key"),
])
def test_a_bad_spec_is_one_line_naming_the_value(spec: UwbSpec, fixture: str, message: str) -> None:
    with pytest.raises(UwbSpecError, match=message) as e:
        if spec.seed is not None and spec.seed < 0:
            uwb_spec(seed=spec.seed)
        resolve(spec, fixture)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("value", [42, ["hover"], {"scenario": "hover", "sead": 3}])
def test_a_fixture_parameter_that_is_not_a_spec_is_one_line(value: object) -> None:
    with pytest.raises(UwbSpecError, match="uwb_vehicle parameter") as e:
        _to_spec(value, "uwb_vehicle parameter")
    assert "\n" not in str(e.value)


def test_the_companion_rig_runs_the_fault_driver_then_the_tests_own_step_hook() -> None:
    from sitl.pytest_plugin import CompanionRig

    r = resolve(UwbSpec("hover", faults=(faults.link_loss(at_s=0.01),)), "uwb_companion")
    calls: list[tuple] = []

    class Sitl:
        now_us = 10_000

    def flyer(scenario: object, *, on_sitl_step: object, link: object, **kw: object) -> object:
        link.set_link = lambda name, cut: calls.append(("link", name, cut))  # type: ignore[attr-defined]
        on_sitl_step(Sitl())  # type: ignore[operator]
        return object()

    rig = CompanionRig(r, flyer, lambda flight: None)
    rig.fly(on_sitl_step=lambda sitl: calls.append(("test", sitl.now_us)))
    assert calls == [("link", "onboard", True), ("test", 10_000)]
    assert rig.flights[0].harness_events == [(0.01, "fault_on", "link_loss link=onboard at 0.01 s")]
