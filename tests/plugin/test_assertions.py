"""The assertion helpers pass on a flight that satisfies them and fail with the numbers and the timeline."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.testing import (
    FlightTrack,
    assert_entered_mode,
    assert_inside_box,
    assert_landed_and_disarmed,
    assert_no_ground_contact_above,
    assert_position_error_below,
)


def _flight(est_offset_m: float = 0.02, land_at_s: float = 20.0, impact_m_s: float = 0.3) -> FlightTrack:
    t = np.arange(0.0, 30.0, 0.01)
    z = np.clip(np.minimum(t - 2.0, land_at_s - t), 0.0, 2.0)      # up at 1 m/s to 2 m, down at 1 m/s
    pos = np.column_stack([0.1 * np.sin(t), np.zeros_like(t), z])
    vel = np.gradient(pos, t, axis=0)
    est = pos + [est_offset_m, 0.0, 0.0]
    events = [(1.0, "mode", "AUTO.TAKEOFF"), (1.0, "armed", ""), (5.0, "mode", "AUTO.LOITER"),
              (15.0, "mode", "AUTO.LAND"), (land_at_s, "touchdown", f"impact {impact_m_s:.2f} m/s"),
              (land_at_s + 2.0, "disarmed", ""), (16.0, "failsafe", "normal -> emergency_hover")]
    return FlightTrack(t, pos, vel, t, est,
                       modes=[(0.0, "AUTO.LOITER"), (1.0, "AUTO.TAKEOFF"), (5.0, "AUTO.LOITER"), (15.0, "AUTO.LAND")],
                       armed=[(0.0, False), (1.0, True), (land_at_s + 2.0, False)],
                       failsafe_modes=[(16.0, "emergency_hover")],
                       contacts=[(land_at_s, "touchdown", impact_m_s)], events=sorted(events), label="synthetic")


def test_a_good_flight_passes_every_helper_with_its_figures() -> None:
    f = _flight()
    assert assert_landed_and_disarmed(f, within_s=10.0, since_s=15.0) == 22.0
    assert_inside_box(f, [-0.2, -0.1, -0.01], [0.2, 0.1, 2.1])
    assert assert_position_error_below(f, 0.03) == pytest.approx(0.02)
    assert assert_position_error_below(f, 0.03, stat="rms") == pytest.approx(0.02)
    assert assert_entered_mode(f, "LAND", within_s=1.0, since_s=14.5) == 15.0    # PX4 alias
    assert assert_entered_mode(f, "emergency_hover", within_s=2.0, since_s=15.0) == 16.0  # failsafe mode
    assert_no_ground_contact_above(f, 0.5)


def test_each_helper_fails_with_what_happened_and_the_timeline() -> None:
    f = _flight(est_offset_m=0.2, land_at_s=28.5, impact_m_s=1.7)
    with pytest.raises(AssertionError) as e:
        assert_landed_and_disarmed(f, within_s=10.0, since_s=15.0)
    assert "not landed and disarmed within 10 s of 15 s: disarmed only at 30.500 s" in str(e.value)
    assert "timeline of synthetic:" in str(e.value) and "15.000 s  mode         AUTO.LAND" in str(e.value)
    with pytest.raises(AssertionError, match=r"left the box .* at 3\.910 s .*z = 1\.910 m.*worst excursion 0\.100 m"):
        assert_inside_box(f, [-0.2, -0.1, -0.01], [0.2, 0.1, 1.9])
    with pytest.raises(AssertionError, match=r"position error max 0\.2000 m >= 0\.1 m.*worst 0\.2000 m"):
        assert_position_error_below(f, 0.1)
    with pytest.raises(AssertionError, match=r"did not enter AUTO.RTL within 5 s of 0 s; px4 modes: AUTO.LOITER at 0\.00 s"):
        assert_entered_mode(f, "AUTO.RTL", within_s=5.0)
    with pytest.raises(AssertionError, match=r"did not enter relaxed_hover .*failsafe modes: emergency_hover at 16\.00 s"):
        assert_entered_mode(f, "relaxed_hover", within_s=30.0)
    with pytest.raises(AssertionError, match=r"faster than 1 m/s: touchdown at 28\.500 s, impact 1\.70 m/s") as e:
        assert_no_ground_contact_above(f, 1.0)
    assert "28.500 s  touchdown    impact 1.70 m/s" in str(e.value)  # the timeline around the contact


def test_a_flight_without_an_estimate_or_with_a_bad_statistic_says_so() -> None:
    f = _flight()
    bare = FlightTrack(f.t_s, f.position_m, f.velocity_m_s, label="bare")
    with pytest.raises(AssertionError, match="no position estimate"):
        assert_position_error_below(bare, 0.1)
    with pytest.raises(ValueError, match="stat = 'p95'"):
        assert_position_error_below(f, 0.1, stat="p95")
    with pytest.raises(TypeError, match="expected a FlightTrack"):
        assert_inside_box(object(), [0, 0, 0], [1, 1, 1])
