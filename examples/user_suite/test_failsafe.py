"""A propeller comes off in hover: the companion's [P3] failsafe detects it and holds the vehicle in the
relaxed hover (embedded SITL + companion, lockstep). A UWB cut with PX4's own reaction in the lockstep vehicle."""

import pytest

from sitl.testing import (
    assert_entered_mode,
    assert_inside_box,
    assert_no_ground_contact_above,
    faults,
)

FAIL_S = 12.0  # hovering at 2 m since ~11 s


@pytest.mark.uwb_scenario("failsafe_hover_p3", seed=1, faults=[faults.propeller_loss(rotor=4, at_s=FAIL_S)],
                          overrides={"duration_s": 18.0})
def test_a_lost_propeller_is_caught_by_the_relaxed_hover(uwb_companion):
    flight = uwb_companion.fly(failsafe=True, hover_s=20.0, max_sim_s=18.0)
    t = assert_entered_mode(flight, "relaxed_hover", within_s=0.05, since_s=FAIL_S)
    assert t - FAIL_S < 0.015                             # detected in about 12 ms ([P3] detector at 250 Hz)
    assert_no_ground_contact_above(flight, 0.5, since_s=FAIL_S)
    track = flight.track()
    p_fail = track.at(FAIL_S)
    # it sags while the relaxed hover takes over, then holds the failure point: within 0.4 m horizontally
    lo, hi = p_fail - [0.4, 0.4, p_fail[2] - 0.8], p_fail + [0.4, 0.4, 0.4]
    assert_inside_box(flight, lo, hi, since_s=FAIL_S + 3.0)


def _above_2_m(s):
    return s.position_m[2] > 2.0


@pytest.mark.uwb_scenario("sitl_default", seed=3, faults=[faults.gps_loss(when=_above_2_m)])
def test_gps_loss_on_a_condition_trigger_happens_when_the_vehicle_climbs_past_2_m(uwb_vehicle):
    gcs = uwb_vehicle
    gcs.fly_to_hold()
    gcs.run(1.0)
    track = gcs.track()
    (t_on,) = [t for t, kind, detail in track.events if kind == "fault_on" and detail == "gps_off"]
    assert 2.0 < track.at(t_on)[2] < 2.1                  # the first 10 ms tick above 2 m
    assert track.at(t_on - 0.02)[2] <= 2.0
