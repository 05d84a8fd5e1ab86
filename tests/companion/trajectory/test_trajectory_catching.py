"""The ball-catching core (companion.trajectory.catching): ball model, throws, planner, verdict geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.trajectory.catching import (
    BallModel,
    CatchConfig,
    CatchPlanner,
    closest_approach,
    net_centre,
    random_throw,
)

G = np.array([0.0, 0.0, -9.81])


def test_ballistic_prediction_is_exact_and_rk4_drag_matches_a_fine_reference():
    p0, v0 = np.array([4.0, 0.5, 1.5]), np.array([-3.0, 0.2, 5.0])
    t = np.array([0.1, 0.5, 1.0])
    P, V = BallModel().predict(p0, v0, t)
    assert np.allclose(P, p0 + v0 * t[:, None] + 0.5 * G * t[:, None] ** 2, atol=1e-12)
    assert np.allclose(V, v0 + G * t[:, None], atol=1e-12)
    drag = BallModel(drag_per_m=0.05)
    fine = BallModel(drag_per_m=0.05, step_s=1e-3)
    Pd, _ = drag.predict(p0, v0, t)
    Pf, _ = fine.predict(p0, v0, t)
    assert np.max(np.abs(Pd - Pf)) < 1e-8  # RK4 at 5 ms is converged
    assert Pd[-1, 2] < P[-1, 2] - 0.05  # drag: the ball is lower and shorter after 1 s
    # falling below a height: exact without drag, within a step with drag
    th = BallModel().time_to_height(p0, v0, 1.0)
    assert abs(p0[2] + v0[2] * th - 4.905 * th * th - 1.0) < 1e-9
    assert abs(drag.time_to_height(p0, v0, 1.0) - fine.time_to_height(p0, v0, 1.0)) < 1e-3
    assert math.isnan(BallModel().time_to_height(p0, v0, 50.0))  # never reaches 50 m


def test_random_throw_is_seeded_and_hits_its_aim_point_without_drag():
    a = random_throw(np.random.default_rng(7), [0.0, 0.0, 2.7])
    b = random_throw(np.random.default_rng(7), [0.0, 0.0, 2.7])
    assert a == b
    P, _ = BallModel().predict(a.position_m, a.velocity_m_s, [a.flight_time_s])
    assert np.allclose(P[0], a.target_m, atol=1e-9)
    assert np.hypot(a.target_m[0], a.target_m[1]) <= 1.0 + 1e-12
    assert 4.0 <= np.hypot(a.position_m[0], a.position_m[1]) <= 6.0
    with pytest.raises(ValueError, match="aim_centre_m"):
        random_throw(np.random.default_rng(0), [0.0, np.nan, 1.0])


def test_closest_approach_uses_the_segment_between_samples():
    ball = np.array([[-1.0, 0.1, 0.0], [1.0, 0.1, 0.0]])
    net = np.zeros((2, 3))
    d, i = closest_approach(ball, net)
    assert abs(d - 0.1) < 1e-12 and i == 0  # the samples are 1 m away; the segment passes at 10 cm
    assert np.allclose(net_centre([1.0, 2.0, 3.0], [0.0, 0.0, 1.0], 0.18), [1.0, 2.0, 3.18])
    with pytest.raises(ValueError, match="shape"):
        closest_approach(ball, net[:1])


def _fly_perfectly(seed: int, cfg: CatchConfig, ball: BallModel) -> tuple[float, CatchPlanner]:
    """The planner in closed loop with a vehicle that tracks the reference exactly (1 ms steps)."""
    hover = np.array([0.0, 0.0, 2.5])
    th = random_throw(np.random.default_rng(seed), hover + [0.0, 0.0, cfg.net_offset_m])
    planner = CatchPlanner(cfg, ball)
    p, v, a = hover.copy(), np.zeros(3), np.zeros(3)
    bp, bv = np.array(th.position_m), np.array(th.velocity_m_s)
    t = 0.0
    B, N = [], []
    while bp[2] > 0.3 and t < 3.0:
        plan = planner.plan(t, p, v, a, bp, bv)
        for _ in range(20):
            t += 0.001
            bp, bv = ball.step(bp, bv, 0.001)
            if plan is not None:
                p, v, a = plan.reference(t)
            n = (a - G) / np.linalg.norm(a - G)
            B.append(bp.copy())
            N.append(net_centre(p, n, cfg.net_offset_m))
    return closest_approach(np.array(B), np.array(N))[0], planner


@pytest.mark.parametrize("drag", [0.0, 0.03])
def test_planner_catches_with_perfect_tracking(drag):
    cfg = CatchConfig(max_catch_times=5, n_thrusts=3)
    d, planner = _fly_perfectly(3, cfg, BallModel(drag_per_m=drag))
    assert d < 0.01  # the net centre meets the predicted (= true) ball
    assert planner.plan_ is not None and planner.plan_.n_feasible > 0
    assert planner.primitives_evaluated > 10_000
    # the flown plan respects the box, the thrust and the tilt at the catch
    plan = planner.plan_
    ts = np.linspace(0.0, plan.trajectory.duration_s, 200)
    pos, _, acc = plan.trajectory.sample(ts)
    assert np.all(pos[:, 2] >= cfg.box_lower_m[2] - 1e-9)
    f = np.linalg.norm(acc - G, axis=1)
    assert np.all(f >= cfg.limits.f_min_m_s2 - 1e-6) and np.all(f <= cfg.limits.f_max_m_s2 + 1e-6)
    nz = (acc[-1] - G)[2] / f[-1]
    assert nz >= math.cos(cfg.max_tilt_rad) - 1e-9


def test_planner_keeps_the_last_plan_on_bad_or_unreachable_input():
    planner = CatchPlanner(CatchConfig(max_catch_times=4, n_thrusts=3))
    z = np.zeros(3)
    assert planner.plan(0.0, [0, 0, 2.5], z, z, [np.nan, 0, 3], [0, 0, 0]) is None  # non-finite ball
    assert planner.plan(0.0, [0, 0, 2.5], z, z, [30.0, 0, 3], [0, 0, 0]) is None  # 30 m away: no candidate
    assert planner.cycles_without_candidate == 1
    with pytest.raises(ValueError, match="net_radius_m"):
        CatchConfig(net_radius_m=0.0)
