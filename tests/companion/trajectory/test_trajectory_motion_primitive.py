"""[P1] closed form: coefficients of every end case, cost, optimality, evaluation ([P1] §3, Appendix A).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from companion.trajectory import (
    GRAVITY_W,
    EndCase,
    InputFeasibility,
    InputLimits,
    check_input_feasibility,
    check_plane,
    generate_primitive,
    rest_to_rest_extrema,
)

CASES = list(itertools.product([True, False], repeat=3))  # (p, v, a) fixed?


def _random_problem(rng: np.random.Generator, mask: tuple[bool, bool, bool]):
    p0, v0, a0 = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    pf, vf, af = rng.normal(size=3) * 2, rng.normal(size=3), rng.normal(size=3)
    T = rng.uniform(0.3, 5.0)
    goal = [np.where(np.full(3, m), x, np.nan) for m, x in zip(mask, (pf, vf, af), strict=True)]
    return p0, v0, a0, goal, T, (pf, vf, af)


@pytest.mark.parametrize(
    "mask", CASES, ids=lambda m: "".join(c if f else "-" for c, f in zip("pva", m, strict=True))
)
def test_every_end_case_meets_its_end_state_and_transversality(mask: tuple[bool, bool, bool]) -> None:
    rng = np.random.default_rng(sum(1 << i for i, m in enumerate(mask)))
    for _ in range(50):
        p0, v0, a0, goal, T, (pf, vf, af) = _random_problem(rng, mask)
        prim = generate_primitive(p0, v0, a0, T, pf=goal[0], vf=goal[1], af=goal[2])
        assert prim.end_cases == (EndCase(4 * mask[0] + 2 * mask[1] + mask[2]),) * 3
        p, v, a = prim.end_state()
        # specified components are met
        for fixed, got, want in zip(mask, (p, v, a), (pf, vf, af), strict=True):
            if fixed:
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * (1 + np.abs(want).max()))
        # the start state is the initial state
        np.testing.assert_allclose(prim.sample(0.0), (p0, v0, a0), rtol=0, atol=1e-12)
        # transversality: the costate of every free component vanishes at T
        al, be, ga = prim.alpha, prim.beta, prim.gamma
        scale = 1 + np.abs(al).max() * T**2 + np.abs(be).max() * T + np.abs(ga).max()
        if not mask[0]:
            np.testing.assert_allclose(al, 0.0, atol=1e-12 * scale)
        if not mask[1]:
            np.testing.assert_allclose(al * T + be, 0.0, atol=1e-10 * scale)
        if not mask[2]:
            np.testing.assert_allclose(al * T**2 + 2 * be * T + 2 * ga, 0.0, atol=1e-10 * scale)


@pytest.mark.parametrize("mask", CASES[:-1])
def test_closed_form_cost_equals_integral_of_jerk_squared(mask: tuple[bool, bool, bool]) -> None:
    rng = np.random.default_rng(7)
    for _ in range(10):
        p0, v0, a0, goal, T, _ = _random_problem(rng, mask)
        prim = generate_primitive(p0, v0, a0, T, pf=goal[0], vf=goal[1], af=goal[2])
        for k in range(3):
            integral, _ = quad(
                lambda t, p=prim, k=k: float(p.jerk(t)[k]) ** 2, 0.0, T, epsabs=1e-12, epsrel=1e-12
            )
            assert prim.axis_cost[k] == pytest.approx(integral / T, rel=1e-9, abs=1e-12)  # (1.26)
        assert prim.cost == pytest.approx(prim.axis_cost.sum(), rel=1e-14)


def _discrete_optimum(p0, v0, a0, T, goal, M=3000) -> float:
    """Minimum of (1/T) sum j_i^2 dt over piecewise-constant jerk on M steps meeting the specified ends."""
    dt = T / M
    tau = T - (np.arange(M) + 0.5) * dt  # time from the middle of each step to T
    rows = {0: dt * (tau**2 / 2 + dt**2 / 24), 1: dt * tau, 2: np.full(M, dt)}  # exact ZOH integrals
    free_end = {0: p0 + v0 * T + a0 * T**2 / 2, 1: v0 + a0 * T, 2: a0}
    total = 0.0
    for k in range(3):
        A, b = [], []
        for comp in range(3):
            if not math.isnan(goal[comp][k]):
                A.append(rows[comp])
                b.append(goal[comp][k] - free_end[comp][k])
        if not A:
            continue
        A = np.array(A)
        j = A.T @ np.linalg.solve(A @ A.T, np.array(b))  # least-norm jerk
        total += float(j @ j) * dt / T
    return total


@pytest.mark.parametrize("mask", CASES[:-1])
def test_primitive_is_optimal_against_a_fine_discretised_problem(mask: tuple[bool, bool, bool]) -> None:
    # [P1]: the continuous optimum is a lower bound of any piecewise-constant jerk, and the
    # discretised optimum converges to it
    rng = np.random.default_rng(11)
    for _ in range(5):
        p0, v0, a0, goal, T, _ = _random_problem(rng, mask)
        prim = generate_primitive(p0, v0, a0, T, pf=goal[0], vf=goal[1], af=goal[2])
        J_disc = _discrete_optimum(p0, v0, a0, T, goal)
        assert prim.cost <= J_disc * (1 + 1e-9)
        assert J_disc <= prim.cost * (1 + 1e-5) + 1e-12


def test_no_specified_component_gives_the_ballistic_continuation() -> None:
    prim = generate_primitive([1, 2, 3], [0.5, 0, -1], [0, 1, 0], 2.0)
    assert prim.cost == 0.0
    np.testing.assert_array_equal(prim.jerk(np.linspace(0, 2, 5)), 0.0)
    np.testing.assert_allclose(prim.position(2.0), [1 + 1.0, 2 + 2.0, 3 - 2.0])


def test_rest_to_rest_closed_form_extrema() -> None:
    # [P1]: pf = 1, T = 2
    prim = generate_primitive([0, 0, 0], [0, 0, 0], [0, 0, 0], 2.0, pf=[1, 0, 0], vf=[0, 0, 0], af=[0, 0, 0])
    np.testing.assert_allclose(prim.alpha, [720 / 32, 0, 0])
    np.testing.assert_allclose(prim.beta, [-360 / 16, 0, 0])
    np.testing.assert_allclose(prim.gamma, [60 / 8, 0, 0])
    t = np.linspace(0, 2, 200001)
    a = prim.acceleration(t)[:, 0]
    j = prim.jerk(t)[:, 0]
    v = prim.velocity(t)[:, 0]
    x = prim.position(t)
    ext = rest_to_rest_extrema(1.0, 2.0)
    assert ext.max_acceleration_m_s2 == pytest.approx(10 * math.sqrt(3) / 12, rel=1e-12)
    assert np.abs(a).max() == pytest.approx(1.4434, abs=5e-5)
    assert np.abs(a).max() == pytest.approx(ext.max_acceleration_m_s2, rel=1e-8)
    assert t[np.argmax(a)] == pytest.approx(0.42265, abs=2e-5)
    assert ext.t_max_acceleration_s == pytest.approx(0.42265, abs=1e-5)
    assert np.abs(j).max() == pytest.approx(7.5, rel=1e-12)
    assert abs(j[0]) == pytest.approx(7.5) and abs(j[-1]) == pytest.approx(7.5)
    assert ext.max_jerk_m_s3 == 7.5
    assert v.max() == pytest.approx(0.9375, rel=1e-10) and t[np.argmax(v)] == pytest.approx(1.0, abs=1e-5)
    assert ext.max_speed_m_s == 0.9375
    assert x[:, 0].min() >= -1e-15 and x[:, 0].max() <= 1 + 1e-15  # (1.55)
    np.testing.assert_array_equal(x[:, 1:], 0.0)
    assert prim.cost == pytest.approx(720 / 2**6, rel=1e-12) == ext.cost
    np.testing.assert_allclose(
        x[:, 0], 6 * (t / 2) ** 5 - 15 * (t / 2) ** 4 + 10 * (t / 2) ** 3, atol=1e-13
    )  # (1.53)


@pytest.mark.parametrize(
    ("mask", "lo", "hi"),
    [
        ((True, True, False), -29 / 75, 1.0),
        ((True, False, False), -2 / 3, 1.0),
        ((False, True, False), -0.5, 1.0),
    ],
)
def test_free_end_acceleration_asymptotics(mask, lo: float, hi: float) -> None:
    # [P1] / Appendix B (1.81)-(1.88): a(xi T)/a0 over [0, 1] tends to [lo, hi]
    rng = np.random.default_rng(5)
    xi = np.linspace(0, 1, 20001)
    for T in (1e3, 1e4):
        for _ in range(5):
            a0 = rng.choice([-1.0, 1.0], size=3) * rng.uniform(0.5, 2.0, size=3)  # away from 0 for the ratio
            goal = [np.where(np.full(3, m), rng.normal(size=3), np.nan) for m in (*mask, False)]
            prim = generate_primitive(rng.normal(size=3), rng.normal(size=3), a0, T, pf=goal[0], vf=goal[1])
            ratio = prim.acceleration(xi * T) / a0
            tol = 50.0 / T
            np.testing.assert_allclose(ratio.min(axis=0), lo, atol=tol)
            np.testing.assert_allclose(ratio.max(axis=0), hi, atol=tol)
            assert np.abs(prim.acceleration(xi * T)).max() <= np.abs(a0).max() * (1 + tol)  # (1.59)-(1.60)
            assert np.abs(prim.jerk(xi * T)).max() < 100.0 / T


@pytest.mark.parametrize(
    "mask", [(True, True, True), (False, True, True), (False, False, True), (True, False, True)]
)
def test_fixed_end_acceleration_asymptotics(mask) -> None:
    # (1.57)-(1.58), and the (p, a) case missing from Appendix B [V]
    rng = np.random.default_rng(6)
    xi = np.linspace(0, 1, 20001)
    for T in (1e3, 1e4):
        for _ in range(5):
            a0, af = rng.normal(size=3), rng.normal(size=3)
            goal = [np.where(np.full(3, m), rng.normal(size=3), np.nan) for m in mask[:2]]
            prim = generate_primitive(
                rng.normal(size=3), rng.normal(size=3), a0, T, pf=goal[0], vf=goal[1], af=af
            )
            bound = np.maximum(np.abs(a0), np.abs(af))
            assert np.all(np.abs(prim.acceleration(xi * T)).max(axis=0) <= bound + 50.0 / T)
            assert np.abs(prim.jerk(xi * T)).max() < 100.0 / T


def test_fig_1_4_upside_down_example() -> None:
    # [P1]: 10 m in 2 s from rest to v = 0, af = -2g along x3 (upside down, f = g)
    g = 9.81
    prim = generate_primitive(
        [0, 0, 0], [0, 0, 0], [0, 0, 0], 2.0, pf=[10, 0, 0], vf=[0, 0, 0], af=[0, 0, -2 * g]
    )
    np.testing.assert_allclose(prim.alpha, [225, 0, -147.15], rtol=1e-12)
    np.testing.assert_allclose(prim.beta, [-225, 0, 117.72], rtol=1e-12)
    np.testing.assert_allclose(prim.gamma, [75, 0, -29.43], rtol=1e-12)
    assert prim.cost == pytest.approx(1991.125, abs=5e-4)  # [V] 1991.125 (3 decimals)
    t = np.linspace(0, 2, 200001)
    f = prim.thrust(t)
    assert f.min() == pytest.approx(6.21, abs=5e-3) and f.max() == pytest.approx(21.00, abs=5e-3)
    assert f[-1] == pytest.approx(g, rel=1e-12)
    assert prim.thrust_direction(2.0) == pytest.approx([0, 0, -1])  # upside down
    assert prim.position(t)[:, 2].min() == pytest.approx(-1.356, abs=5e-4)
    # non-convexity: the straight segment a0 -> af in acceleration space passes through a = g (zero thrust)
    s = np.linspace(0, 1, 1001)[:, None]
    seg = (1 - s) * prim.a0 + s * prim.acceleration(2.0)
    assert np.linalg.norm(seg - GRAVITY_W, axis=1).min() == pytest.approx(0.0, abs=1e-12)


def test_rotated_problem_gives_the_rotated_trajectory_and_same_cost() -> None:
    # [P1], [P1] §5
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1.7, 50)
    for _ in range(20):
        Q = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
        p0, v0, a0, pf, vf, af = (rng.normal(size=3) for _ in range(6))
        prim = generate_primitive(p0, v0, a0, 1.7, pf=pf, vf=vf, af=af)
        rot = generate_primitive(
            Q @ p0, Q @ v0, Q @ a0, 1.7, pf=Q @ pf, vf=Q @ vf, af=Q @ af, gravity=Q @ GRAVITY_W
        )
        np.testing.assert_allclose(rot.position(t), prim.position(t) @ Q.T, atol=1e-10)
        assert rot.cost == pytest.approx(prim.cost, rel=1e-10)
        np.testing.assert_allclose(rot.thrust(t), prim.thrust(t), rtol=1e-10)
        np.testing.assert_allclose(rot.body_rates(t), prim.body_rates(t) @ Q.T, atol=1e-9)


LIMITS_DEMO = InputLimits(5.0, 25.0, 20.0)


def test_python_demo_cross_check() -> None:
    # [P1]
    prim = generate_primitive(
        [0, 0, 2], [0, 0, 0], [0, 0, 0], 1.0, pf=[1, 0, 1], vf=[0, 0, 1], af=[0, 9.81, 0]
    )
    np.testing.assert_allclose(prim.alpha, [720, 588.6, -1080], rtol=1e-12)
    np.testing.assert_allclose(prim.beta, [-360, -235.44, 528], rtol=1e-12)
    np.testing.assert_allclose(prim.gamma, [60, 29.43, -84], rtol=1e-12)
    assert prim.cost == pytest.approx(3218.1249, abs=5e-5)
    assert check_input_feasibility(prim, LIMITS_DEMO) is InputFeasibility.FEASIBLE
    assert check_plane(prim, [0, 0, 0], [0, 0, 1])


def test_cpp_demo_cross_check() -> None:
    prim = generate_primitive([0, 0, 2], [0, 0, 0], [0, 0, 0], 1.3, pf=[1, 0, 1], vf=[0, 0, 1], af=[0, 0, 0])
    np.testing.assert_allclose(prim.alpha, [193.91693, 0, -319.96294], atol=5e-6)
    np.testing.assert_allclose(prim.beta, [-126.04601, 0, 202.51392], atol=5e-6)
    np.testing.assert_allclose(prim.gamma, [27.30997, 0, -41.51115], atol=5e-6)
    assert prim.cost == pytest.approx(559.47521, abs=5e-6)
    assert check_input_feasibility(prim, LIMITS_DEMO) is InputFeasibility.FEASIBLE
    assert check_plane(prim, [0, 0, 0], [0, 0, 1])


def test_derivatives_are_consistent_and_inputs_follow_1_9_to_1_12() -> None:
    rng = np.random.default_rng(9)
    prim = generate_primitive(
        rng.normal(size=3),
        rng.normal(size=3),
        rng.normal(size=3),
        1.5,
        pf=rng.normal(size=3),
        vf=rng.normal(size=3),
        af=rng.normal(size=3),
    )
    t = np.linspace(0.1, 1.4, 7)
    h = 1e-5
    for f, df in (
        (prim.position, prim.velocity),
        (prim.velocity, prim.acceleration),
        (prim.acceleration, prim.jerk),
    ):
        np.testing.assert_allclose((f(t + h) - f(t - h)) / (2 * h), df(t), rtol=1e-6, atol=1e-6)
    # body rates (1.12): build an attitude with z axis n (any yaw), then omega_B = (w1, w2, 0) from R^T j / f
    for ti in t:
        u = prim.acceleration(ti) - GRAVITY_W
        f = np.linalg.norm(u)
        n = u / f
        x = np.cross([0.3, 0.9, 0.1], n)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(n, x), n], axis=1)
        rj = R.T @ prim.jerk(ti)
        w_body = np.array([-rj[1] / f, rj[0] / f, 0.0])  # (1.12): (w2, -w1, 0) = diag(1,1,0) R^T j / f
        np.testing.assert_allclose(R.T @ prim.body_rates(ti), w_body, atol=1e-12)
        assert prim.thrust(ti) == pytest.approx(f)
        # n_dot = omega x n (the rotation of the thrust axis), checked numerically
        ndot = (prim.thrust_direction(ti + h) - prim.thrust_direction(ti - h)) / (2 * h)
        np.testing.assert_allclose(np.cross(prim.body_rates(ti), n), ndot, atol=1e-6)


def test_bad_arguments_are_rejected_with_clear_errors() -> None:
    with pytest.raises(ValueError, match="duration_s"):
        generate_primitive([0, 0, 0], [0, 0, 0], [0, 0, 0], 0.0)
    with pytest.raises(ValueError, match=r"p0 must have shape \(3,\)"):
        generate_primitive([0, 0], [0, 0, 0], [0, 0, 0], 1.0)
    with pytest.raises(ValueError, match="pf"):
        generate_primitive([0, 0, 0], [0, 0, 0], [0, 0, 0], 1.0, pf=[1.0, math.inf, 0.0])
    with pytest.raises(ValueError, match="finite"):
        generate_primitive([0, 0, math.nan], [0, 0, 0], [0, 0, 0], 1.0)
    # None and NaN both mean "free"
    a = generate_primitive([0, 0, 0], [0, 0, 0], [0, 0, 0], 1.0, pf=[1.0, None, 2.0])
    b = generate_primitive([0, 0, 0], [0, 0, 0], [0, 0, 0], 1.0, pf=np.array([1.0, np.nan, 2.0]))
    assert a.end_cases == b.end_cases == (EndCase.P, EndCase.NONE, EndCase.P)
    np.testing.assert_array_equal(a.alpha, b.alpha)
