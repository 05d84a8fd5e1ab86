"""Take off, hold, land: the emulated PX4 in process (lockstep) with pymavlink clients."""

import pytest
from pymavlink.dialects.v20 import common as mav

from sitl.testing import (
    assert_entered_mode,
    assert_inside_box,
    assert_landed_and_disarmed,
    assert_no_ground_contact_above,
)


@pytest.mark.parametrize("uwb_vehicle", [{"seed": 1}, {"seed": 2}], indirect=True)
def test_takes_off_to_the_default_altitude_and_lands_where_it_started(uwb_vehicle):
    gcs = uwb_vehicle
    gcs.fly_to_hold()                                    # arm, NAV_TAKEOFF, Hold in the air
    assert abs(gcs.truth()[0][2] - 2.5) < 0.5            # MIS_TAKEOFF_ALT
    gcs.run(3.0)
    t_land = gcs.now_us * 1e-6
    gcs.command(mav.MAV_CMD_NAV_LAND)
    gcs.run(40.0, until=lambda: not gcs.armed)
    assert_entered_mode(gcs, "LAND", within_s=2.0, since_s=t_land)
    assert_landed_and_disarmed(gcs, within_s=40.0, since_s=t_land)
    assert_no_ground_contact_above(gcs, 1.0)
    assert_inside_box(gcs, [-0.5, -0.5, -0.05], [0.5, 0.5, 3.2])


@pytest.mark.uwb_scenario("sitl_default", params={"MIS_TAKEOFF_ALT": 4.0})
def test_a_parameter_of_the_marker_sets_the_takeoff_altitude(uwb_vehicle):
    uwb_vehicle.fly_to_hold()
    assert abs(uwb_vehicle.truth()[0][2] - 4.0) < 0.5
