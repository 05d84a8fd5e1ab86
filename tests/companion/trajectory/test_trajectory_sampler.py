"""Sampling-based selection ([P1] Sec. 9): the ball-catching structure and its exactness."""

from __future__ import annotations

import numpy as np
import pytest

from companion.trajectory import (
    DEFAULT_DTAU_S,
    GRAVITY_W,
    GoalSet,
    InputFeasibility,
    InputLimits,
    box_planes,
    catch_goal_set,
    catch_times,
    check_input_feasibility,
    check_plane,
    generate_primitive,
    select_best,
)
from companion.trajectory.sampler import DEFAULT_STOP_DURATIONS_S

LIMITS = InputLimits(5.0, 25.0, 20.0)  # demo limits ([P1] §9)
ROOM = box_planes([-3.0, -3.0, 0.0], [5.0, 3.0, 4.0])


def _ball(pb0, ub0, t):
    return pb0 + ub0 * t[:, None] + 0.5 * GRAVITY_W * t[:, None] ** 2, ub0 + GRAVITY_W * t[:, None]


def test_catch_times_follow_the_thesis_discretisation() -> None:
    assert catch_times(1.0).size == 20 and catch_times(1.0)[0] == pytest.approx(0.05)
    t = catch_times(0.2)
    assert t.size == 10 and np.diff(t).min() == pytest.approx(0.02)  # never finer than the controller period
    assert catch_times(0.0).size == 0
    assert len(DEFAULT_STOP_DURATIONS_S) == 6
    assert DEFAULT_STOP_DURATIONS_S[0] == 2.0 and DEFAULT_STOP_DURATIONS_S[-1] == pytest.approx(0.25)


def test_catch_goal_set_has_the_thesis_structure() -> None:
    pb0, ub0 = np.array([4.0, 0.5, 1.0]), np.array([-3.0, 0.0, 5.0])
    t = catch_times(1.19)
    pb, ub = _ball(pb0, ub0, t)
    goals = catch_goal_set(t, pb, ub, LIMITS)
    assert len(goals) == 20 * 49 * 10 == 9800  # at most 9 800 per step ([P1] §9)
    R = goals.R_WF
    np.testing.assert_allclose(
        np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    k = np.searchsorted(t, goals.duration_s)
    # F's first axis is along the ball velocity; the velocity is free along it and zero across (8 of 9 fixed)
    np.testing.assert_allclose(R[:, :, 0], ub[k] / np.linalg.norm(ub[k], axis=1, keepdims=True), atol=1e-12)
    assert np.all(np.isnan(goals.vf[:, 0])) and np.all(goals.vf[:, 1:] == 0.0)
    assert not np.isnan(goals.pf).any() and not np.isnan(goals.af).any()
    # the net centre 0.18 m along e3 is on the ball, and the end thrust is one of 10 values in [f_min, f_max]
    af_w = np.einsum("nij,nj->ni", R, goals.af)
    pf_w = np.einsum("nij,nj->ni", R, goals.pf)
    thrust = np.linalg.norm(af_w - GRAVITY_W, axis=1)
    normal = (af_w - GRAVITY_W) / thrust[:, None]
    np.testing.assert_allclose(pf_w + 0.18 * normal, pb[k], atol=1e-12)
    np.testing.assert_allclose(np.unique(np.round(thrust, 9)), np.linspace(5, 25, 10), atol=1e-8)
    # the 49 normals are centred on the direction opposing the ball velocity
    centre = -ub[k] / np.linalg.norm(ub[k], axis=1, keepdims=True)
    assert np.max(np.degrees(np.arccos(np.clip(np.sum(normal * centre, axis=1), -1, 1)))) == pytest.approx(
        30.0
    )


def _brute_force(p0, v0, a0, goals: GoalSet, planes):
    """The selection rule of [P1] §9 evaluated one candidate at a time with the single API."""
    best, best_cost = -1, np.inf
    for i in range(len(goals)):
        R = goals.R_WF[i]

        def tf(x, R=R):
            return R.T @ np.asarray(x, float)

        prim = generate_primitive(
            tf(p0),
            tf(v0),
            tf(a0),
            goals.duration_s[i],
            pf=goals.pf[i],
            vf=goals.vf[i],
            af=goals.af[i],
            gravity=tf(GRAVITY_W),
        )
        if check_input_feasibility(prim, LIMITS, dtau_s=DEFAULT_DTAU_S) is not InputFeasibility.FEASIBLE:
            continue
        if not all(check_plane(prim, tf(pl.point), tf(pl.normal)) for pl in planes):
            continue
        pe, ve, ae = (x[0] for x in prim.sample(np.array([prim.duration_s])))
        for Ts in DEFAULT_STOP_DURATIONS_S:
            stop = generate_primitive(pe, ve, ae, Ts, vf=np.zeros(3), af=np.zeros(3), gravity=tf(GRAVITY_W))
            if check_input_feasibility(stop, LIMITS) is InputFeasibility.FEASIBLE and all(
                check_plane(stop, tf(pl.point), tf(pl.normal)) for pl in planes
            ):
                if prim.cost < best_cost:
                    best, best_cost = i, prim.cost
                break
    return best, best_cost


def test_selection_is_the_cheapest_candidate_passing_all_filters() -> None:
    pb0, ub0 = np.array([3.0, 0.5, 1.0]), np.array([-2.5, 0.0, 4.5])
    t = catch_times(1.0)[::4]  # 5 catch times -> 2 450 candidates (brute force stays quick)
    pb, ub = _ball(pb0, ub0, t)
    goals = catch_goal_set(t, pb, ub, LIMITS)
    p0, v0, a0 = np.array([0.0, 0.0, 1.5]), np.zeros(3), np.zeros(3)
    sel = select_best(p0, v0, a0, goals, LIMITS, planes=ROOM)
    best, best_cost = _brute_force(p0, v0, a0, goals, ROOM)
    assert sel.index == best and sel.cost == best_cost
    assert sel.n_candidates == 2450 and 0 < sel.n_with_stop <= sel.n_position_feasible <= sel.n_input_feasible
    assert sel.n_primitives_evaluated > sel.n_candidates
    # the selected catch: net on the ball at the catch time, velocity along the ball velocity
    traj = sel.trajectory
    p, v, a = traj.end_state
    k = int(np.searchsorted(t, traj.duration_s))
    n = (a - GRAVITY_W) / np.linalg.norm(a - GRAVITY_W)
    np.testing.assert_allclose(p + 0.18 * n, pb[k], atol=1e-9)
    assert np.linalg.norm(np.cross(v, ub[k])) < 1e-9 * (1 + np.linalg.norm(v))
    # it starts at the current state, and the stop begins where the catch ends and comes to rest
    np.testing.assert_allclose(traj.start_state[0], p0, atol=1e-12)
    np.testing.assert_allclose(sel.stop_trajectory.start_state[0], p, atol=1e-9)
    np.testing.assert_allclose(sel.stop_trajectory.end_state[1], 0.0, atol=1e-9)
    np.testing.assert_allclose(sel.stop_trajectory.end_state[2], 0.0, atol=1e-9)
    tt = np.linspace(0, traj.duration_s, 1001)
    assert traj.thrust(tt).min() >= 5.0 and traj.thrust(tt).max() <= 25.0
    assert np.linalg.norm(traj.body_rates(tt), axis=1).max() <= 20.0
    assert traj.sample(tt)[0][:, 2].min() >= 0.0  # above the floor


def test_no_survivor_returns_an_empty_selection() -> None:
    goals = GoalSet(np.array([0.3]), np.array([[10.0, 0, 0]]), np.zeros((1, 3)), np.zeros((1, 3)))
    sel = select_best(np.zeros(3), np.zeros(3), np.zeros(3), goals, LIMITS)
    assert sel.index == -1 and sel.trajectory is None and sel.n_input_feasible == 0
