"""The ``uwb_companion`` fixture's harness faults on the embedded stack: a link loss cuts the companion's pipe
(the companion sees the vehicle go silent and come back) and a condition-triggered vehicle fault fires when
the truth crosses its condition. Embedded flights: a slow study (about 25 s each on a shared machine)."""

from __future__ import annotations

import pytest

from sitl.testing import assert_entered_mode, faults

pytestmark = [pytest.mark.slow, pytest.mark.integration, pytest.mark.timeout(600)]


@pytest.mark.uwb_scenario("hover", seed=2, faults=[faults.link_loss(at_s=13.0, duration_s=2.0)])
def test_a_link_loss_cuts_the_companions_pipe_for_its_duration(uwb_companion) -> None:  # noqa: ANN001
    flight = uwb_companion.fly(hover_s=30.0, max_sim_s=18.0)
    track = flight.track()
    cut = [(round(t, 2), k) for t, k, d in track.events if "link_loss" in d]
    assert cut == [(13.0, "fault_on"), (15.0, "fault_off")]
    lost = [t for t, k, d in track.events if k == "link" and "vehicle link lost" in d]
    back = [t for t, k, d in track.events if k == "link" and "vehicle link back" in d]
    # the companion's 1 Hz link check sees the silence (last HEARTBEAT before the cut), then the link back
    assert lost and 13.0 < lost[0] <= 15.0 and back and lost[0] <= back[0] < 16.0, track.timeline()
    # PX4 lost the companion's OFFBOARD setpoints meanwhile and fell back to Position mode, as PX4 does
    assert 13.0 < assert_entered_mode(flight, "POSCTL", within_s=3.0, since_s=13.0) < 16.0


def _after_12_s(s) -> bool:  # noqa: ANN001
    return s.t_s > 12.0


@pytest.mark.uwb_scenario("failsafe_hover_p3", seed=1, overrides={"duration_s": 16.0},
                          faults=[faults.propeller_loss(2, when=_after_12_s)])
def test_a_condition_triggered_propeller_loss_is_caught_by_the_failsafe(uwb_companion) -> None:  # noqa: ANN001
    flight = uwb_companion.fly(failsafe=True, hover_s=20.0, max_sim_s=15.0)
    track = flight.track()
    (t_fail,) = [t for t, k, d in track.events if k == "fault_on" and d == "propeller_loss rotor 2"]
    assert 12.0 < t_fail <= 12.011   # the first 10 ms tick where the condition holds
    assert assert_entered_mode(flight, "relaxed_hover", within_s=0.02, since_s=t_fail) - t_fail < 0.015
