"""Flight plans: goto = the shortest guaranteed-feasible [P1] rest-to-rest primitive (1.52); the thesis
patterns (P6 experiments 1–3) with their dimensions, speeds and edge durations; telemetry coefficients."""

from __future__ import annotations

import numpy as np
import pytest

from companion.runtime.config import FlightConfig
from companion.runtime.flight import _fit
from companion.runtime.mission import (
    LinearTrajectory,
    goto_limits,
    leg_coefficients,
    pattern_legs,
    plan_goto,
    rectangle_corners,
)
from companion.telemetry import TrajectoryKind
from companion.trajectory import InputFeasibility, shortest_guaranteed_duration
from companion.trajectory.trajectories import PrimitiveTrajectory


def _dense(traj, n: int = 2001):  # noqa: ANN001, ANN202
    t = np.linspace(0.0, traj.duration_s, n)
    return t, *traj.sample(t)


def test_goto_takes_the_shortest_guaranteed_duration_and_is_proven_feasible() -> None:
    lim = goto_limits(FlightConfig())
    p0, p1 = np.array([0.0, 0.0, 2.5]), np.array([1.0, -2.0, 1.5])
    traj = plan_goto(p0, p1, lim)
    assert isinstance(traj, PrimitiveTrajectory) and traj.input_feasibility is InputFeasibility.FEASIBLE
    assert traj.duration_s == pytest.approx(shortest_guaranteed_duration(float(np.linalg.norm(p1 - p0)), lim))
    t, p, v, a = _dense(traj)
    assert np.allclose(p[0], p0) and np.allclose(p[-1], p1) and np.allclose(v[[0, -1]], 0.0, atol=1e-12)
    # rest to rest along the straight segment (1.55); the thrust stays inside the limits it was planned for
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    off = (p - p0) - ((p - p0) @ d)[:, None] * d
    assert np.abs(off).max() < 1e-9
    f = np.linalg.norm(a - np.array([0.0, 0.0, -9.81]), axis=1)
    assert lim.f_min_m_s2 <= f.min() and f.max() <= lim.f_max_m_s2


def test_hover_is_a_goto_to_the_centre_then_a_hold_of_hover_s() -> None:
    cfg = FlightConfig(pattern="hover", center_m=(0.5, 1.0, 1.5), hover_s=60.0)
    legs = pattern_legs(cfg, [0.0, 0.0, 2.5])
    assert [lg.kind for lg in legs] == [TrajectoryKind.GOTO, TrajectoryKind.PATTERN]
    assert legs[1].duration_s == 60.0 and np.allclose(legs[1].end_m, [0.5, 1.0, 1.5])
    assert np.allclose(legs[0].end_m, [0.5, 1.0, 1.5]) and (legs[0].index, legs[0].count) == (0, 2)


def test_the_fast_rectangle_has_4_x_3_m_rest_to_rest_edges_of_2_2_and_1_9_s_peaking_at_3_41_m_s() -> None:
    f = FlightConfig(pattern="fast_rectangle", laps=3)
    legs = pattern_legs(f, [0.0, 0.0, 2.5])
    edges = [lg for lg in legs if lg.kind is TrajectoryKind.PATTERN]
    assert len(edges) == 12 and [lg.lap for lg in edges[::4]] == [1, 2, 3]
    assert [round(lg.duration_s, 9) for lg in edges[:4]] == [2.2, 1.9, 2.2, 1.9]
    assert sum(lg.duration_s for lg in edges) == pytest.approx(3 * 8.2)
    peak = max(np.linalg.norm(_dense(lg.trajectory)[2], axis=1).max() for lg in edges)
    assert peak == pytest.approx(1.875 * 4.0 / 2.2, abs=2e-3)  # 3.41 m/s, [P6] §6.2
    corners = rectangle_corners(f)
    assert np.allclose(np.ptp(np.array(corners), axis=0), [4.0, 3.0, 0.0])
    for lg in edges:  # rest to rest at the corners, every edge proven feasible by the input test
        _, p, v, _ = _dense(lg.trajectory, 11)
        assert np.allclose(v[[0, -1]], 0.0, atol=1e-12)
        assert lg.trajectory.input_feasibility is InputFeasibility.FEASIBLE


def test_the_vertical_rectangle_moves_the_setpoint_at_1_m_s_round_3_5_x_3_m() -> None:
    f = FlightConfig(pattern="vertical_rectangle", center_m=(0.0, 0.0, 2.0), width_m=3.5, height_m=3.0,
                     laps=2)
    legs = pattern_legs(f, [0.0, 0.0, 2.5])
    edges = [lg for lg in legs if lg.kind is TrajectoryKind.PATTERN]
    assert len(edges) == 8 and all(isinstance(lg.trajectory, LinearTrajectory) for lg in edges)
    assert [lg.duration_s for lg in edges[:4]] == [3.5, 3.0, 3.5, 3.0]
    for lg in edges:
        _, p, v, a = _dense(lg.trajectory, 51)
        assert np.allclose(np.linalg.norm(v[:-1], axis=1), 1.0) and np.allclose(a, 0.0)
        assert np.allclose(p[:, 1], 0.0)  # the x-z plane
    z = np.concatenate([_dense(lg.trajectory, 11)[1][:, 2] for lg in edges])
    assert z.min() == pytest.approx(0.5) and z.max() == pytest.approx(3.5)


@pytest.mark.parametrize("pattern", ["hover", "fast_rectangle", "vertical_rectangle"])
def test_leg_coefficients_reproduce_the_trajectory(pattern: str) -> None:
    legs = pattern_legs(FlightConfig(pattern=pattern, laps=1, hover_s=3.0), [0.3, -0.2, 2.5])
    for lg in legs:
        c = np.array(leg_coefficients(lg.trajectory))
        tau = np.linspace(0.0, lg.duration_s, 7)[:-1]
        p = np.stack([np.polyval(c[k][::-1], tau) for k in range(3)], axis=1)
        assert np.allclose(p, lg.trajectory.sample(tau)[0], atol=1e-9)


def test_a_flight_time_budget_drops_whole_laps_and_shortens_a_hover() -> None:
    legs = pattern_legs(FlightConfig(pattern="fast_rectangle", laps=5), [0.0, 0.0, 2.5])
    fitted = _fit(legs, legs[0].duration_s + 2.0 + 2 * 8.2 + 1.0)
    assert max(lg.lap for lg in fitted) == 2 and len(fitted) == 2 + 8
    assert [lg.index for lg in fitted] == list(range(len(fitted))) and fitted[0].count == len(fitted)
    hover = pattern_legs(FlightConfig(pattern="hover", hover_s=100.0), [0.0, 0.0, 2.5])
    short = _fit(hover, 20.0)
    assert short[-1].duration_s == pytest.approx(20.0 - hover[0].duration_s)
