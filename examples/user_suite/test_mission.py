"""A three-waypoint mission uploaded with pymavlink, flown in AUTO.MISSION, then a return to launch."""

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from sitl.testing import (
    assert_entered_mode,
    assert_inside_box,
    assert_landed_and_disarmed,
    upload_mission,
    waypoint,
)


@pytest.mark.uwb_scenario("sitl_default", seed=5)
def test_the_mission_visits_every_waypoint_and_returns_home(uwb_vehicle):
    gcs = uwb_vehicle
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    proj = gcs.stack.projection
    lat0, lon0 = proj.lat0_deg, proj.lon0_deg
    lat_n, _ = proj.reproject(8.0, 0.0)
    lat_ne, lon_ne = proj.reproject(8.0, 8.0)
    items = [waypoint(0, lat_n, lon0, 4.0), waypoint(1, lat_ne, lon_ne, 4.0), waypoint(2, lat0, lon0, 4.0)]
    assert upload_mission(gcs, items) == mav.MAV_MISSION_ACCEPTED
    t0 = gcs.now_us
    gcs.arm()
    gcs.set_mode(4, 4)                                   # AUTO.MISSION
    assert gcs.run(90.0, until=lambda: "Mission finished, loitering\t" in gcs.texts(t0))
    reached = list(dict.fromkeys(r.msg.seq for r in gcs.messages("MISSION_ITEM_REACHED", "gcs", t0)))
    assert reached == [0, 1, 2]
    assert_entered_mode(gcs, "MISSION", within_s=2.0, since_s=t0 * 1e-6)
    # the square (north 8 m, then east 8 m, then home) at 4 m: nothing outside it by more than 1 m
    assert_inside_box(gcs, [-1.0, -1.0, -0.05], [9.0, 9.0, 5.0])
    p = gcs.truth()[0]
    assert math.hypot(p[0], p[1]) < 1.5
    t_rtl = gcs.now_us * 1e-6
    gcs.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    gcs.run(60.0, until=lambda: not gcs.armed)
    assert_landed_and_disarmed(gcs, within_s=60.0, since_s=t_rtl)
