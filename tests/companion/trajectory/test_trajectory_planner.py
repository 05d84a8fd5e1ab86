"""Runtime entry points: goto moves, waypoint sequences and the Trajectory contract."""

from __future__ import annotations

import numpy as np
import pytest

from companion.trajectory import (
    GRAVITY_W,
    HoldTrajectory,
    InputFeasibility,
    InputLimits,
    PrimitiveTrajectory,
    SequenceTrajectory,
    plan_rest_to_rest,
    plan_waypoints,
    shortest_guaranteed_duration,
)

LIMITS = InputLimits(1.0, 20.0, 10.0)  # Sec. 7 limits


def test_goto_uses_the_shortest_guaranteed_duration_and_stays_on_the_segment() -> None:
    p0, p1 = np.array([0.5, -1.0, 1.2]), np.array([2.5, 1.0, 2.2])
    traj = plan_rest_to_rest(p0, p1, LIMITS)
    assert isinstance(traj, PrimitiveTrajectory)
    assert traj.input_feasibility is InputFeasibility.FEASIBLE
    d = np.linalg.norm(p1 - p0)
    assert traj.duration_s == pytest.approx(shortest_guaranteed_duration(d, LIMITS), rel=1e-15)
    assert traj.duration_s == pytest.approx((60 * 3.0 / (10 * 1.0)) ** (1 / 3), rel=1e-12)  # T_wmax binds
    t = np.linspace(-1, traj.duration_s + 1, 3001)
    p, v, a = traj.sample(t)
    # (1.55): on the straight segment between the ends, monotonically
    s = (p - p0) @ (p1 - p0) / d**2
    np.testing.assert_allclose(p, p0 + s[:, None] * (p1 - p0), atol=1e-12)
    assert s.min() >= -1e-12 and s.max() <= 1 + 1e-12 and np.all(np.diff(s) >= -1e-12)
    # rest at both ends, clamped outside [0, T]
    np.testing.assert_allclose(traj.sample(-1.0)[0], p0)
    np.testing.assert_allclose(traj.sample(traj.duration_s + 5)[0], p1, atol=1e-12)
    np.testing.assert_allclose(traj.sample(traj.duration_s + 5)[1], 0.0, atol=1e-12)
    np.testing.assert_array_equal(traj.jerk(np.array([-1.0, traj.duration_s + 1])), 0.0)
    # inputs within the limits everywhere (the guarantee (1.52))
    f = traj.thrust(t)
    w = np.linalg.norm(traj.body_rates(t), axis=1)
    assert f.min() >= 1.0 and f.max() <= 20.0 and w.max() <= 10.0
    # peak speed (1.56)
    assert np.linalg.norm(v, axis=1).max() == pytest.approx(15 * d / (8 * traj.duration_s), rel=1e-6)


def test_tested_mode_is_faster_and_still_proven_feasible() -> None:
    traj = plan_rest_to_rest([0, 0, 1], [1, 0, 1], LIMITS, mode="tested")
    assert traj.duration_s == pytest.approx(0.849, abs=1.5e-3)  # Sec. 7 [V], horizontal 1 m
    assert traj.input_feasibility is InputFeasibility.FEASIBLE
    slow = plan_rest_to_rest([0, 0, 1], [1, 0, 1], LIMITS)
    assert slow.duration_s / traj.duration_s > 2.0


def test_zero_move_is_a_hold_and_explicit_durations_are_checked() -> None:
    hold = plan_rest_to_rest([1, 2, 3], [1, 2, 3], LIMITS)
    assert isinstance(hold, HoldTrajectory) and hold.duration_s == 0.0
    np.testing.assert_array_equal(hold.sample(np.array([0.0, 4.0]))[0], [[1, 2, 3], [1, 2, 3]])
    with pytest.raises(ValueError, match="not proven feasible"):
        plan_rest_to_rest([0, 0, 0], [5, 0, 0], LIMITS, duration_s=0.5)
    ok = plan_rest_to_rest([0, 0, 0], [5, 0, 0], LIMITS, duration_s=4.0)
    assert ok.duration_s == 4.0
    with pytest.raises(ValueError, match="mode"):
        plan_rest_to_rest([0, 0, 0], [1, 0, 0], LIMITS, mode="fast")  # type: ignore[arg-type]


def test_rectangle_of_waypoints_is_continuous_and_stops_at_each_corner() -> None:
    corners = np.array([[0, 0, 1.5], [3, 0, 1.5], [3, 2, 1.5], [0, 2, 1.5], [0, 0, 1.5]], dtype=float)
    traj = plan_waypoints(corners, LIMITS, dwell_s=1.0)
    assert isinstance(traj, SequenceTrajectory)
    legs = [plan_rest_to_rest(corners[i], corners[i + 1], LIMITS).duration_s for i in range(4)]
    assert traj.duration_s == pytest.approx(sum(legs) + 3 * 1.0, rel=1e-12)
    t = np.linspace(0, traj.duration_s, 20001)
    p, v, a = traj.sample(t)
    assert np.abs(np.diff(p, axis=0)).max() < 1e-2  # continuous
    assert np.abs(np.diff(v, axis=0)).max() < 1e-2
    starts = traj.start_times_s
    for k, corner in enumerate(corners[:-1]):
        leg_start = starts[2 * k] if k else 0.0
        np.testing.assert_allclose(traj.sample(leg_start)[0], corner, atol=1e-9)
        np.testing.assert_allclose(traj.sample(leg_start)[1], 0.0, atol=1e-9)
    np.testing.assert_allclose(traj.sample(traj.duration_s)[0], corners[-1], atol=1e-9)
    assert p[:, 2] == pytest.approx(1.5)
    f = traj.thrust(t)
    assert f.min() >= 1.0 and f.max() <= 20.0
    assert traj.sample(1.0)[0].shape == (3,) and traj.jerk(1.0).shape == (3,)


def test_sequence_rejects_disjoint_segments() -> None:
    a = plan_rest_to_rest([0, 0, 0], [1, 0, 0], LIMITS)
    b = plan_rest_to_rest([2, 0, 0], [3, 0, 0], LIMITS)
    with pytest.raises(ValueError, match="segment 0 ends"):
        SequenceTrajectory([a, b])
    with pytest.raises(ValueError, match="shape"):
        plan_waypoints([[0, 0, 0]], LIMITS)


def test_trajectory_inputs_use_world_gravity() -> None:
    traj = plan_rest_to_rest([0, 0, 0], [0, 0, 1], LIMITS)
    assert traj.thrust(0.0) == pytest.approx(9.81)
    np.testing.assert_array_equal(traj.gravity, GRAVITY_W)
