"""The fault-schedule API builds what scenario ``[[faults]]`` tables build (one copy of the concept: the same
FaultEvent, the same validation), and its runtime driver triggers on time, on a condition and cuts links."""

from __future__ import annotations

import pytest

from sitl.scenario import ScenarioError, load_scenario
from sitl.testing import Fault, FaultDriver, FaultSchedule, LockstepGcs, faults

BUILDERS = [
    (faults.propeller_loss(2, at_s=3.0), {"kind": "propeller_loss", "t_s": 3.0, "rotor": 2}),
    (faults.uwb_cut(at_s=1.5, duration_s=2.0), {"kind": "uwb_off", "t_s": 1.5, "duration_s": 2.0}),
    (faults.anchor_dropout([0, 1], at_s=2.0), {"kind": "uwb_dropout", "t_s": 2.0, "anchors": [0, 1]}),
    (faults.imu_failure(at_s=4.0), {"kind": "imu_off", "t_s": 4.0}),
    (faults.gps_loss(at_s=5.0, duration_s=1.0), {"kind": "gps_off", "t_s": 5.0, "duration_s": 1.0}),
    (faults.of("wind", at_s=1.0, velocity_m_s=[2.0, 0.0, 0.0]),
     {"kind": "wind", "t_s": 1.0, "velocity_m_s": [2.0, 0.0, 0.0]}),
]


@pytest.mark.parametrize(("fault", "table"), BUILDERS, ids=[t["kind"] for _, t in BUILDERS])
def test_a_builder_makes_the_same_fault_event_as_the_toml_table(fault: Fault, table: dict) -> None:
    assert fault.toml() == table
    ours = load_scenario("sitl_default", {"faults": [fault.toml()]}).faults
    theirs = load_scenario("sitl_default", {"faults": [table]}).faults
    assert ours == theirs and len(ours) == 1 and ours[0].t_us == round(table["t_s"] * 1e6)
    assert Fault.from_toml(table).toml() == table


def test_bad_faults_get_one_line_errors_naming_the_value() -> None:
    with pytest.raises(ScenarioError, match=r"unknown fault kind 'propeller_los'.*propeller_loss"):
        Fault("propeller_los", at_s=1.0)
    with pytest.raises(ScenarioError, match="exactly one of at_s"):
        Fault("uwb_off")
    with pytest.raises(ScenarioError, match="exactly one of at_s"):
        Fault("uwb_off", at_s=1.0, when=lambda s: True)
    with pytest.raises(ScenarioError, match=r"at_s = -1"):
        faults.uwb_cut(at_s=-1)
    with pytest.raises(ScenarioError, match="link = 'onboard', 'gcs' or 'all'"):
        faults.link_loss("radio", at_s=1.0)
    # the kind's keys are validated by the scenario parser itself (a quadrocopter has rotors 1..4)
    with pytest.raises(ScenarioError, match=r"rotor = 7"):
        FaultSchedule([faults.propeller_loss(7, at_s=1.0)]).bind(
            lambda fl: load_scenario("sitl_default", {"faults": fl}))
    with pytest.raises(ScenarioError, match=r"rotor = 9"):  # a conditional one is checked up front too
        FaultSchedule([faults.propeller_loss(9, when=lambda s: True)]).bind(
            lambda fl: load_scenario("sitl_default", {"faults": fl}))


def _bound(items: list) -> tuple:
    return FaultSchedule(items).bind(lambda fl: load_scenario("sitl_default", {"faults": fl}))


def test_a_condition_triggered_uwb_cut_switches_on_when_the_truth_crosses_and_off_after_its_duration() -> None:
    scenario, driver = _bound([faults.uwb_cut(when=lambda s: s.position_m[2] > 1.0, duration_s=0.5,
                                              label="above 1 m")])
    assert scenario.faults == ()  # nothing timed: all of it is the driver's
    gcs = LockstepGcs.for_scenario("sitl_default")
    gcs.record()
    gcs.step_hooks.append(driver)
    gcs.fly_to_hold()
    ev = [e for e in gcs.instance.vehicle.events if e.kind in ("fault_on", "fault_off")]
    assert [(e.kind, e.detail) for e in ev] == [("fault_on", "uwb_off"), ("fault_off", "uwb_off")]
    track = gcs.track()
    i = int((track.t_s >= ev[0].t_us * 1e-6).argmax())
    assert track.position_m[i, 2] > 1.0 and track.position_m[i - 2, 2] <= 1.0  # the first 10 ms tick above 1 m
    assert ev[1].t_us - ev[0].t_us == 500_000


def test_a_link_loss_drops_the_gcs_link_for_its_duration_and_the_timeline_shows_it() -> None:
    _, driver = _bound([faults.link_loss("gcs", at_s=2.0, duration_s=1.0)])
    gcs = LockstepGcs.for_scenario("sitl_default")
    gcs.record()

    def set_link(link: str, cut: bool) -> None:
        (gcs.cut_links.add if cut else gcs.cut_links.discard)(link)

    driver.set_link = set_link
    gcs.harness_events = driver.applied
    gcs.step_hooks.append(driver)
    gcs.run(4.0)
    t = [r.t_us for r in gcs.messages("HEARTBEAT", "gcs")]
    assert not [x for x in t if 2_000_000 <= x < 3_000_000]
    assert len([x for x in t if x < 2_000_000]) >= 2 and [x for x in t if x >= 3_000_000]
    assert len([r for r in gcs.messages("HEARTBEAT", "onboard") if 2_000_000 <= r.t_us < 3_000_000]) >= 1
    kinds = [(round(t, 2), k) for t, k, d in gcs.track().events if "link_loss" in d]
    assert kinds == [(2.0, "fault_on"), (3.0, "fault_off")]


def test_the_driver_without_a_link_to_cut_says_so() -> None:
    _, driver = _bound([faults.link_loss("onboard", at_s=0.0)])
    assert isinstance(driver, FaultDriver) and driver
    gcs = LockstepGcs.for_scenario("sitl_default")
    gcs.step_hooks.append(driver)
    with pytest.raises(ScenarioError, match="no link the harness can cut"):
        gcs.run(0.05)
