"""[P2] interception MPC: Fig. 2.3, box sizing, minimum time, completeness, guarantee ([P2])."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trajectory_reference import lp_feasible

from companion.trajectory import (
    AxisBox,
    InputLimits,
    QPStatus,
    check_guarantee,
    conservative_boxes,
    equal_split_acceleration,
    minimum_duration_interception,
    solve_axis,
    solve_interception,
)
from companion.trajectory.interception_mpc import propagate

FIG23 = AxisBox(-7.0, 7.0, 70.0)  # [P2] Fig. 2.3
FLIGHT = InputLimits(5.0, 20.0, 25.0)  # (2.30)-(2.32)
REST = np.zeros(3)


def test_fig_2_3_example_meets_the_ends_with_all_limits_active() -> None:
    sol = solve_axis((0, 0, 0), (1.25, 0, 0), 50, FIG23)
    assert sol.status is QPStatus.SOLVED
    end = propagate((0, 0, 0), sol.jerk, 0.02)[-1]
    np.testing.assert_allclose(end, [1.25, 0, 0], atol=1e-9)
    acc, jerk = sol.acceleration, sol.jerk
    assert acc.max() == pytest.approx(7.0, abs=1e-6) and acc.min() == pytest.approx(-7.0, abs=1e-6)
    assert np.abs(jerk).max() == pytest.approx(70.0, abs=1e-4)
    assert np.sum(acc > 7.0 - 1e-4) >= 2 and np.sum(acc < -7.0 + 1e-4) >= 2  # active for portions
    assert np.sum(np.abs(jerk) > 70.0 - 1e-3) >= 2
    assert sol.cost == pytest.approx(56595, rel=2e-5)  # [V] sum j^2, solver independent
    # the unconstrained optimum would violate both limits, so the constraints must bind
    free = solve_axis((0, 0, 0), (1.25, 0, 0), 50, AxisBox(-1e3, 1e3, 1e5))
    assert free.acceleration.max() == pytest.approx(7.22, abs=5e-3) and np.abs(free.jerk).max() > 70.0


def test_box_sizing_numbers() -> None:
    # (2.33): equal split of f_max = 20 with g = 9.81
    assert equal_split_acceleration(20.0) == pytest.approx(7.3105, abs=5e-5)
    assert round(equal_split_acceleration(20.0), 2) == 7.31
    bx, by, bz = conservative_boxes(FLIGHT)
    assert bx.acc_max_m_s2 == by.acc_max_m_s2 == bz.acc_max_m_s2 == pytest.approx(7.3105, abs=5e-5)
    assert bz.acc_min_m_s2 == pytest.approx(5.0 - 9.81)
    assert bx.jerk_max_m_s3 == pytest.approx(5.0 * 25.0 / math.sqrt(3), rel=1e-12)  # (2.17): 72.17
    # (2.15) holds with equality for the equal split
    A = bx.acc_max_m_s2
    assert 2 * A**2 + (A + 9.81) ** 2 == pytest.approx(400.0, rel=1e-12)
    # tightened 4 m example ([P2] §4.3): y, z within +/-1 -> x +/-16.80, thrust floor 8.81, j_max 127.16
    tx, ty, tz = conservative_boxes(FLIGHT, acc_max_y=1.0, acc_z=(-1.0, 1.0))
    assert round(tx.acc_max_m_s2, 2) == 16.80 and tx.acc_min_m_s2 == -tx.acc_max_m_s2
    assert 9.81 + tz.acc_min_m_s2 == pytest.approx(8.81)
    assert round(tx.jerk_max_m_s3, 2) == 127.16
    with pytest.raises(ValueError, match="2.15"):
        conservative_boxes(FLIGHT, acc_max_x=10.0, acc_max_y=10.0, acc_z=(-4.0, 5.0))
    with pytest.raises(ValueError, match="2.14"):
        conservative_boxes(FLIGHT, acc_z=(-6.0, 1.0))


def test_minimum_time_for_the_4m_move_is_1_60_s() -> None:
    boxes = conservative_boxes(FLIGHT)
    res = minimum_duration_interception(REST, REST, REST, [4, 0, 0], REST, REST, boxes)
    assert res.status is QPStatus.SOLVED and res.n_steps == 80
    assert res.duration_s == pytest.approx(1.60, abs=1e-12)
    # independently: the LP says 79 steps are infeasible and 80 feasible
    bx = boxes[0]
    assert not lp_feasible((0, 0, 0), (4, 0, 0), 79, bx.acc_min_m_s2, bx.acc_max_m_s2, bx.jerk_max_m_s3)
    assert lp_feasible((0, 0, 0), (4, 0, 0), 80, bx.acc_min_m_s2, bx.acc_max_m_s2, bx.jerk_max_m_s3)
    report = check_guarantee(res.trajectory, FLIGHT)
    assert report.satisfied and report.thrust_min_m_s2 >= 5.0 and report.thrust_max_m_s2 <= 20.0


def test_tightened_boxes_beat_the_thesis_figure() -> None:
    # the thesis reports 1.24 s ("22.5 %" faster); the exact optimum with j_max = 127.16 is 1.12 s ([P2] §4)
    tight = conservative_boxes(FLIGHT, acc_max_y=1.0, acc_z=(-1.0, 1.0))
    res = minimum_duration_interception(REST, REST, REST, [4, 0, 0], REST, REST, tight)
    assert res.status is QPStatus.SOLVED
    assert res.duration_s <= 1.24
    assert res.duration_s == pytest.approx(1.12, abs=1e-12)
    # 1.24 s is what the tightened accelerations give with the jerk limit left at 72.17
    keep_jerk = tuple(AxisBox(b.acc_min_m_s2, b.acc_max_m_s2, 5.0 * 25.0 / math.sqrt(3)) for b in tight)
    res_kj = minimum_duration_interception(REST, REST, REST, [4, 0, 0], REST, REST, keep_jerk)
    assert res_kj.duration_s == pytest.approx(1.24, abs=1e-12)
    report = check_guarantee(res.trajectory, InputLimits(8.81, 20.0, 25.0))
    assert report.satisfied


def _completeness(n: int, seed: int) -> tuple[float, float, int]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 3.5, n)
    v = rng.uniform(0.0, 5.0, n)
    feasible = np.array([lp_feasible((0, 0, 0), (x[i], v[i], 0.0), 50, -7.0, 7.0, 70.0) for i in range(n)])
    solved = np.array(
        [solve_axis((0, 0, 0), (x[i], v[i], 0.0), 50, FIG23).status is QPStatus.SOLVED for i in range(n)]
    )
    share = feasible.mean() * 100
    found = solved[feasible].mean() * 100
    spurious = int(np.sum(solved & ~feasible))
    return share, found, spurious


def test_completeness_study_default_size() -> None:
    # [P2] with 2 000 samples: share 52.8 % +/- 3.4 % (3 sigma at n = 2 000), >= 99 % found
    share, found, spurious = _completeness(2000, seed=4964)
    print(f"completeness (2e3): feasible {share:.2f} %, found {found:.2f} %, spurious {spurious}")
    assert share == pytest.approx(52.8, abs=3.4)
    assert found >= 99.0
    assert spurious == 0


@pytest.mark.slow
def test_completeness_study_thesis_size() -> None:
    share, found, spurious = _completeness(10_000, seed=4966)
    print(f"completeness (1e4): feasible {share:.2f} %, found {found:.2f} %, spurious {spurious}")
    assert share == pytest.approx(52.8, abs=1.0)
    assert found >= 99.0
    assert spurious == 0


@pytest.mark.parametrize(("n_steps", "expected"), [(25, 6.8), (50, 44.7), (75, 91.7), (100, 100.0)])
def test_solved_share_per_horizon_follows_the_exact_lp(n_steps: int, expected: float) -> None:
    # Fig. 2.4 bottom, [P2] §3.2 (1 000 samples, +/-1.5 %): the solve-time protocol's end states
    rng = np.random.default_rng(n_steps)
    m = 400
    zf = np.stack([rng.uniform(-3, 3, m), rng.uniform(-2, 2, m), rng.uniform(-5, 5, m)], axis=1)
    box = AxisBox(-7.0, 7.0, 70.0)
    solved = np.array([solve_axis(REST, z, n_steps, box).status is QPStatus.SOLVED for z in zf])
    share = solved.mean() * 100
    sigma = 100 * math.sqrt(max(expected, 1.0) / 100 * (1 - min(expected, 99.0) / 100) / m)
    assert share == pytest.approx(expected, abs=3 * sigma + 1.5)
    lp = np.array([lp_feasible(REST, z, n_steps, -7.0, 7.0, 70.0) for z in zf[:100]])
    np.testing.assert_array_equal(solved[:100], lp)


def test_solutions_respect_thrust_and_rate_limits_on_a_fine_grid() -> None:
    # [P2]: map to (2.4)/(2.8) on a 1 ms grid of the piecewise-constant-jerk trajectory
    rng = np.random.default_rng(55)
    boxes = conservative_boxes(FLIGHT)
    n_solved = 0
    for _ in range(60):
        p0 = rng.uniform(-1, 1, 3)
        v0 = rng.uniform(-1, 1, 3)
        a0 = rng.uniform(-2, 2, 3)
        pf, vf, af = rng.uniform(-3, 3, 3), rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3)
        res = solve_interception(p0, v0, a0, pf, vf, af, rng.uniform(1.0, 4.0), boxes)
        if res.status is not QPStatus.SOLVED:
            continue
        n_solved += 1
        rep = check_guarantee(res.trajectory, FLIGHT, substeps=20)
        assert rep.satisfied, rep
        assert rep.thrust_min_m_s2 >= 5.0 and rep.thrust_max_m_s2 <= 20.0 and rep.rate_max_rad_s <= 25.0
        p, v, a = res.trajectory.end_state
        np.testing.assert_allclose(np.concatenate([p, v, a]), np.concatenate([pf, vf, af]), atol=1e-7)
        np.testing.assert_allclose(res.trajectory.start_state[2], a0, atol=1e-12)
    assert n_solved >= 30


def test_continuum_limit_approaches_the_p1_solution() -> None:
    # [P2]: unconstrained, 1.25 m rest-to-rest in 1 s
    big = AxisBox(-1e3, 1e3, 1e6)
    errors, costs = [], []
    for dt in (0.02, 0.01, 0.005):
        N = int(round(1.0 / dt))
        sol = solve_axis((0, 0, 0), (1.25, 0, 0), N, big, dt_s=dt)
        tm = (np.arange(N) + 0.5) * dt
        j_p1 = 60 * 1.25 * (6 * tm**2 - 6 * tm + 1)  # (1.49)
        errors.append(np.abs(sol.jerk - j_p1).max())
        costs.append(sol.cost * dt)
    assert costs[0] == pytest.approx(1127.3, abs=0.1)  # vs 720 pf^2 / T^5 = 1125 continuous
    assert errors[0] <= 0.17
    assert errors[2] < errors[1] < errors[0] and costs[2] < costs[1] < costs[0]
    assert costs[2] == pytest.approx(1125.0, rel=2e-4)


def test_hard_trajectory_plan_is_feasible() -> None:
    # (2.34)-(2.36) with the equal-split boxes, T = 1.5 s ("expected feasible", [P2])
    boxes = conservative_boxes(FLIGHT)
    res = solve_interception(REST, REST, REST, [3, -3, 2], [5, 0, 0], [0, 4.9, 0], 1.5, boxes)
    assert res.status is QPStatus.SOLVED
    assert check_guarantee(res.trajectory, FLIGHT).satisfied
    p, v, a = res.trajectory.end_state
    np.testing.assert_allclose(p, [3, -3, 2], atol=1e-8)
    np.testing.assert_allclose(v, [5, 0, 0], atol=1e-8)
    np.testing.assert_allclose(a, [0, 4.9, 0], atol=1e-8)


def test_infeasible_problems_are_certified() -> None:
    assert solve_axis((0, 0, 0), (1.0, 0, 8.0), 50, FIG23).status is QPStatus.INFEASIBLE  # af outside the box
    too_short = solve_axis((0, 0, 0), (3.0, 0, 0), 30, FIG23)
    assert too_short.status is QPStatus.INFEASIBLE and too_short.iterations > 0
    assert not lp_feasible((0, 0, 0), (3.0, 0, 0), 30, -7, 7, 70)
    one = solve_axis((0, 0, 0), (0.02**3 / 6 * 10, 0.02**2 / 2 * 10, 0.2), 1, FIG23)
    assert one.status is QPStatus.SOLVED and one.jerk == pytest.approx([10.0])
    res = minimum_duration_interception(REST, REST, REST, [40, 0, 0], REST, REST, conservative_boxes(FLIGHT))
    assert res.status is QPStatus.INFEASIBLE and res.trajectory is None and math.isnan(res.duration_s)


def test_trajectory_sampling_matches_the_stage_recursion() -> None:
    boxes = conservative_boxes(FLIGHT)
    res = solve_interception([0, 0, 1], [0.5, 0, 0], [0, 0, 0], [2, 1, 1.5], [0, 0, 0], [0, 0, 0], 2.0, boxes)
    traj = res.trajectory
    z = traj.stage_states
    k = np.arange(traj.n_steps + 1)
    p, v, a = traj.sample(k * 0.02)
    np.testing.assert_allclose(p, z[:, 0, :], atol=1e-12)
    np.testing.assert_allclose(v, z[:, 1, :], atol=1e-12)
    np.testing.assert_allclose(a, z[:, 2, :], atol=1e-12)
    # between samples the acceleration is linear and the position cubic (exact ZOH of the jerk)
    t = np.linspace(0.3, 0.32, 5)
    h = 1e-6
    np.testing.assert_allclose(
        (traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h), traj.sample(t)[1], atol=1e-6
    )
    assert traj.thrust(np.array([0.0, 1.0])).shape == (2,)
