"""The companion hovers on its UWB estimate: the [P6] EKF's position error against the simulated truth."""

import pytest

from sitl.testing import assert_inside_box, assert_position_error_below


@pytest.mark.uwb_scenario("hover", seed=3)
def test_the_uwb_estimate_stays_within_a_decimetre_in_hover(uwb_companion):
    flight = uwb_companion.fly(hover_s=30.0, max_sim_s=24.0)    # stopped in the hover (landing: test_takeoff_land)
    assert not flight.crashed
    track = flight.track()
    t_air = [t for t, armed in track.armed if armed][0]
    rms = assert_position_error_below(flight, 0.10, since_s=t_air + 8.0, stat="rms")
    assert rms < 0.10
    assert_position_error_below(flight, 0.25, since_s=t_air + 8.0)   # every sample
    assert_inside_box(flight, [-0.5, -0.5, 1.0], [0.5, 0.5, 2.0], since_s=t_air + 8.0)  # hover at (0, 0, 1.5)
