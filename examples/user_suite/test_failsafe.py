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


@pytest.mark.uwb_scenario("sitl_default", seed=3)
def test_gps_loss_in_hold_is_reported_on_a_condition_trigger(uwb_vehicle):
    gcs = uwb_vehicle
    gcs.fly_to_hold()
    t0 = gcs.now_us
    fault = faults.gps_loss(when=lambda s: s.t_s >= t0 * 1e-6 + 1.0 and s.position_m[2] > 2.0, label="1 s in Hold")
    from sitl.testing import FaultDriver

    gcs.step_hooks.append(FaultDriver([(fault, _gps_event())]))
    gcs.run(1.5)
    kinds = [e.kind for e in gcs.instance.vehicle.events if e.t_us > t0]
    assert kinds == ["fault_on"] and gcs.instance.vehicle.events[-1].detail == "gps_off"


def _gps_event():
    from sitl.scenario import FaultEvent

    return FaultEvent(0, "gps_off")
