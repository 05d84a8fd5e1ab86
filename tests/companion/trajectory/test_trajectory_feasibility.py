"""[P1] feasibility tests: recursive input test, guarantees, Sec. 8 statistics, safety and degenerate planes.

The [P1] §4 and §6 tests, and the package's safety requirements (``docs/trajectory.md``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from trajectory_reference import dense_extrema, sec8_samples

from companion.trajectory import (
    GRAVITY_W,
    InputFeasibility,
    InputLimits,
    check_affine,
    check_box,
    check_input_feasibility,
    check_input_feasibility_batch,
    check_plane,
    check_plane_batch,
    generate_batch,
    generate_primitive,
    guaranteed_durations,
    plane_minimum,
    plane_minimum_batch,
    section_bounds,
    shortest_guaranteed_duration,
    shortest_tested_duration,
)

SEC8_LIMITS = InputLimits(5.0, 25.0, 20.0)
ZERO = np.zeros(3)
G = 9.81


# --------------------------------------------------------------------------------------------------
# guarantees (1.47)-(1.52)
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("limits", "expected"),
    [((1.0, 20.0, 10.0), (0.8095, 0.7527, 1.8171)), ((5.0, 25.0, 20.0), (1.0956, 0.6165, 0.8434))],
)
def test_guaranteed_duration_spot_values(limits, expected) -> None:
    d = guaranteed_durations(1.0, InputLimits(*limits))
    assert (d.t_fmin_s, d.t_fmax_s, d.t_wmax_s) == pytest.approx(expected, abs=5e-5)
    assert shortest_guaranteed_duration(1.0, InputLimits(*limits)) == pytest.approx(max(expected), abs=5e-5)


def test_guarantee_1_52_holds_at_the_top_level_on_random_problems() -> None:
    # [P1]: at T = max{T_fmin, T_fmax, T_wmax} the input test passes without any split
    # (dtau = T makes every split indeterminable), for random limits, distances and directions
    rng = np.random.default_rng(152)
    n = 3000
    for i in range(n):
        limits = InputLimits(rng.uniform(0.05, 0.99) * G, G * rng.uniform(1.01, 4.0), rng.uniform(0.5, 40.0))
        d = rng.uniform(0.01, 20.0)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        if i % 10 == 0:  # include the worst case: motion aligned with gravity
            direction = np.array([0.0, 0.0, rng.choice([-1.0, 1.0])])
        T = shortest_guaranteed_duration(d, limits) * (1.0 if i % 2 else rng.uniform(1.0, 3.0))
        p0 = rng.normal(size=3)
        prim = generate_primitive(p0, ZERO, ZERO, T, pf=p0 + d * direction, vf=ZERO, af=ZERO)
        assert check_input_feasibility(prim, limits, dtau_s=T) is InputFeasibility.FEASIBLE, (limits, d, T)


def test_guarantee_needs_fmin_below_gravity_below_fmax() -> None:
    with pytest.raises(ValueError, match="f_min < |g| < f_max"):
        guaranteed_durations(1.0, InputLimits(0.0, 20.0, 10.0))
    with pytest.raises(ValueError, match="f_min < |g| < f_max"):
        guaranteed_durations(1.0, InputLimits(1.0, 9.0, 10.0))


@pytest.mark.parametrize(
    ("d", "horizontal", "vertical"),
    [(0.5, 0.674, 0.679), (1.0, 0.849, 0.880), (2.0, 1.070, 1.171), (4.0, 1.348, 1.620)],
)
def test_sec7_fastest_tested_rest_to_rest_durations(d: float, horizontal: float, vertical: float) -> None:
    # [P1] §7: first feasible T on the 1 ms grid (dtau = 1 ms), limits 1 / 20 / 10
    limits = InputLimits(1.0, 20.0, 10.0)
    assert shortest_tested_duration(ZERO, [d, 0, 0], limits, dtau_s=1e-3) == pytest.approx(
        horizontal, abs=1.5e-3
    )
    up = shortest_tested_duration(ZERO, [0, 0, d], limits, dtau_s=1e-3)
    down = shortest_tested_duration(ZERO, [0, 0, -d], limits, dtau_s=1e-3)
    assert up == pytest.approx(vertical, abs=1.5e-3) and down == pytest.approx(vertical, abs=1.5e-3)
    # the guarantee is 1.6-2.2 times longer (Sec. 7: "about 3x" the time-optimal time)
    ratio = shortest_guaranteed_duration(d, limits) / horizontal
    assert 2.0 < ratio < 2.3


# --------------------------------------------------------------------------------------------------
# bounds and the recursive test
# --------------------------------------------------------------------------------------------------


def test_section_bounds_are_monotone_and_converge_to_the_thrust() -> None:
    # [P1]
    rng = np.random.default_rng(6)
    for _ in range(50):
        T = rng.uniform(0.5, 4)
        prim = generate_primitive(
            ZERO,
            rng.normal(size=3),
            rng.normal(size=3) * 3,
            T,
            pf=rng.normal(size=3) * 2,
            vf=rng.normal(size=3),
            af=rng.normal(size=3) * 3,
        )
        t1, t2 = sorted(rng.uniform(0, T, 2))
        outer = section_bounds(prim, t1, t2)
        s1, s2 = sorted(rng.uniform(t1, t2, 2))
        inner = section_bounds(prim, s1, s2)
        assert all(i <= o + 1e-12 for i, o in zip(inner.max_u_sq, outer.max_u_sq, strict=True))
        assert all(i >= o - 1e-12 for i, o in zip(inner.min_u_sq, outer.min_u_sq, strict=True))
        assert inner.thrust_sq_upper <= outer.thrust_sq_upper + 1e-12
        assert inner.thrust_sq_lower >= outer.thrust_sq_lower - 1e-12
        # and they bound the true thrust on the section
        ts = np.linspace(s1, s2, 2001)
        f2 = prim.thrust(ts) ** 2
        assert f2.max() <= inner.thrust_sq_upper * (1 + 1e-12) and f2.min() >= inner.thrust_sq_lower * (
            1 - 1e-12
        )
        # shrinking to a point: the bounds converge to f(t)^2
        tm = 0.5 * (s1 + s2)
        tiny = section_bounds(prim, tm, tm + 1e-7)
        f2m = float(prim.thrust(tm)) ** 2
        assert tiny.thrust_sq_upper == pytest.approx(f2m, rel=1e-5)
        assert tiny.thrust_sq_lower == pytest.approx(f2m, rel=1e-5)


@pytest.mark.parametrize("dtau", [0.2, 0.02, 0.002])
def test_rate_test_is_not_exact_and_never_proves_infeasibility(dtau: float) -> None:
    # [P1]: vertical rest-to-rest, true rates 0, but ||j||/f ~ 7.5/9.81 > 0.5 at the ends
    prim = generate_primitive(ZERO, ZERO, ZERO, 2.0, pf=[0, 0, 1], vf=ZERO, af=ZERO)
    t = np.linspace(0, 2, 2001)
    assert prim.body_rate_norm(t).max() == 0.0
    assert prim.thrust(t).min() > 5.0 and prim.thrust(t).max() < 25.0
    assert (
        check_input_feasibility(prim, InputLimits(5.0, 25.0, 0.5), dtau_s=dtau)
        is InputFeasibility.INDETERMINABLE
    )


def test_rate_only_problems_are_never_reported_infeasible() -> None:
    rng = np.random.default_rng(77)
    n = 4000
    s = sec8_samples(rng, n)
    s["T"] = np.maximum(s["T"], 1.0)  # keep the thrust well inside (0.1, 1000) m/s^2
    b = generate_batch(ZERO, ZERO, ZERO, s["T"], pf=s["pf"], vf=s["vf"], af=s["af"])
    loose = InputLimits(0.1, 1e3, 0.05)  # thrust never binds; only the (non-exact) rate test can fail
    fmin, fmax, _, _ = dense_extrema(b.take(np.arange(500)))
    assert fmin.min() > 0.1 and fmax.max() < 1e3
    v = check_input_feasibility_batch(b, loose)
    assert np.mean(v == InputFeasibility.INDETERMINABLE) > 0.5  # the rate bound is hit often
    assert set(np.unique(v)) <= {InputFeasibility.FEASIBLE, InputFeasibility.INDETERMINABLE}


def test_sec8_statistics_reproduce_the_thesis() -> None:
    # [P1]: n = 1e5, code logic, dtau = 0.02 s -> 91.6 / 6.4 / 2.0 % (thesis §8)
    rng = np.random.default_rng(20150801)
    n = 100_000
    s = sec8_samples(rng, n)
    b = generate_batch(ZERO, ZERO, ZERO, s["T"], pf=s["pf"], vf=s["vf"], af=s["af"])
    v = check_input_feasibility_batch(b, SEC8_LIMITS)
    feasible = np.mean(v == InputFeasibility.FEASIBLE) * 100
    infeasible = np.mean(v >= InputFeasibility.INFEASIBLE_THRUST_HIGH) * 100
    indet = np.mean(v == InputFeasibility.INDETERMINABLE) * 100
    print(
        f"Sec. 8 (code logic): feasible {feasible:.2f} %, infeasible {infeasible:.2f} %, "
        f"indeterminate {indet:.2f} %"
    )
    assert feasible == pytest.approx(91.6, abs=0.4)
    assert infeasible == pytest.approx(6.4, abs=0.3)
    assert indet == pytest.approx(2.0, abs=0.2)
    # the text-only logic proves fewer infeasibilities ([P1] §4.1: 91.70 / 4.99 / 3.31)
    vt = check_input_feasibility_batch(b, SEC8_LIMITS, logic="thesis")
    assert np.mean(vt == InputFeasibility.FEASIBLE) * 100 == pytest.approx(91.70, abs=0.3)
    assert np.mean(vt >= InputFeasibility.INFEASIBLE_THRUST_HIGH) * 100 == pytest.approx(4.99, abs=0.25)
    assert np.mean(vt == InputFeasibility.INDETERMINABLE) * 100 == pytest.approx(3.31, abs=0.2)
    # the feasible verdict is the same in both logics; the code logic only resolves indeterminates
    np.testing.assert_array_equal(v == 0, vt == 0)
    # [V] about 39.5 % are input feasible and stay in the 4 m box
    inbox = np.ones(n, dtype=bool)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        inbox &= check_plane_batch(b, -2 * e, e) & check_plane_batch(b, 2 * e, -e)
    assert np.mean(inbox & (v == 0)) * 100 == pytest.approx(39.5, abs=0.5)
    # exhaustive mode turns indeterminates hiding a provable infeasibility into infeasible, nothing else
    ve = check_input_feasibility_batch(b, SEC8_LIMITS, exhaustive=True)
    np.testing.assert_array_equal(ve == 0, v == 0)
    assert np.all(ve[v >= 2] == v[v >= 2])
    assert np.mean(ve >= 2) > np.mean(v >= 2)


def test_dtau_controls_the_indeterminate_share() -> None:
    # [P1] §4.1: 0.01 s -> 1.68 %, 0.05 s -> 2.64 % indeterminate
    rng = np.random.default_rng(1)
    s = sec8_samples(rng, 50_000)
    b = generate_batch(ZERO, ZERO, ZERO, s["T"], pf=s["pf"], vf=s["vf"], af=s["af"])
    indet = {
        d: np.mean(check_input_feasibility_batch(b, SEC8_LIMITS, dtau_s=d) == 1) * 100 for d in (0.01, 0.05)
    }
    assert indet[0.01] == pytest.approx(1.68, abs=0.25)
    assert indet[0.05] == pytest.approx(2.64, abs=0.3)


def test_short_primitives_below_dtau_are_indeterminable_in_code_logic() -> None:
    prim = generate_primitive(ZERO, ZERO, ZERO, 0.01, pf=[1e-6, 0, 0], vf=ZERO, af=ZERO)
    assert check_input_feasibility(prim, SEC8_LIMITS) is InputFeasibility.INDETERMINABLE
    assert check_input_feasibility(prim, SEC8_LIMITS, logic="thesis") is InputFeasibility.FEASIBLE


def test_verdict_properties() -> None:
    assert InputFeasibility.FEASIBLE.is_feasible and not InputFeasibility.INDETERMINABLE.is_feasible
    assert (
        InputFeasibility.INFEASIBLE_THRUST_LOW.is_infeasible
        and not InputFeasibility.INDETERMINABLE.is_infeasible
    )
    with pytest.raises(ValueError, match="dtau_s"):
        check_input_feasibility(generate_primitive(ZERO, ZERO, ZERO, 1.0), SEC8_LIMITS, dtau_s=0.0)


# --------------------------------------------------------------------------------------------------
# safety against dense sampling
# --------------------------------------------------------------------------------------------------

TOL = 1e-9


def _broad_samples(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Beyond Sec. 8: moving initial states, partly free end states, random planes near the path."""
    v0 = rng.uniform(-2, 2, (n, 3))
    a0 = rng.uniform(-4, 4, (n, 3))
    pf = rng.uniform(-2, 2, (n, 3))
    vf = rng.uniform(-2, 2, (n, 3))
    af = rng.uniform(-4, 4, (n, 3))
    for arr in (pf, vf, af):
        arr[rng.random((n, 3)) < 0.2] = np.nan
    return {"v0": v0, "a0": a0, "pf": pf, "vf": vf, "af": af, "T": rng.uniform(0.1, 6.0, n)}


def _safety_run(n: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    half = n // 2
    s8 = sec8_samples(rng, half)
    br = _broad_samples(rng, n - half)
    p0 = np.zeros((n, 3))
    v0 = np.concatenate([np.zeros((half, 3)), br["v0"]])
    a0 = np.concatenate([np.zeros((half, 3)), br["a0"]])
    b = generate_batch(
        p0,
        v0,
        a0,
        np.concatenate([s8["T"], br["T"]]),
        pf=np.concatenate([s8["pf"], br["pf"]]),
        vf=np.concatenate([s8["vf"], br["vf"]]),
        af=np.concatenate([s8["af"], br["af"]]),
    )
    verdict = check_input_feasibility_batch(b, SEC8_LIMITS)
    # the floor of the Sec. 8 box, and a random tilted plane 0..3 m from the start
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    point = -normal * rng.uniform(0.0, 3.0, (n, 1))
    floor_ok = check_plane_batch(b, [0, 0, -2.0], [0, 0, 1.0])
    tilt_ok = check_plane_batch(b, point, normal)
    tilt_min, tilt_at = plane_minimum_batch(b, point, normal)
    fmin, fmax, wmax, dmin = dense_extrema(b, planes=[((0, 0, -2.0), (0, 0, 1.0))])
    # the tilted planes differ per primitive: sample them separately
    t_pos = b.position(tilt_at)
    witness = np.sum((t_pos - point) * normal, axis=1)
    feas = verdict == InputFeasibility.FEASIBLE
    high = verdict == InputFeasibility.INFEASIBLE_THRUST_HIGH
    low = verdict == InputFeasibility.INFEASIBLE_THRUST_LOW
    out = {
        "n": n,
        "feasible_contradicted": int(
            np.sum(feas & ((fmin < 5.0 * (1 - TOL)) | (fmax > 25.0 * (1 + TOL)) | (wmax > 20.0 * (1 + TOL))))
        ),
        "infeasible": int(np.sum(high | low)),
        "infeasible_contradicted": int(np.sum(high & (fmax <= 25.0)) + np.sum(low & (fmin >= 5.0))),
        "floor_feasible_contradicted": int(np.sum(floor_ok & (dmin[:, 0] < -TOL))),
        "floor_infeasible": int(np.sum(~floor_ok)),
        "floor_infeasible_contradicted": int(np.sum(~floor_ok & (dmin[:, 0] >= 0.0))),
        "tilt_witness_contradicted": int(np.sum(~tilt_ok & (witness >= 0.0))),
        "tilt_feasible": int(np.sum(tilt_ok)),
    }
    return out


def _tilt_dense_check(n: int, seed: int) -> tuple[int, int, int]:
    """Dense 1 ms check of random tilted planes, one plane per primitive (chunked)."""
    rng = np.random.default_rng(seed)
    br = _broad_samples(rng, n)
    b = generate_batch(ZERO, br["v0"], br["a0"], br["T"], pf=br["pf"], vf=br["vf"], af=br["af"])
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    point = -normal * rng.uniform(0.0, 3.0, (n, 1))
    ok = check_plane_batch(b, point, normal)
    bad_feasible = bad_infeasible = 0
    for i in range(0, n, 200):
        sl = np.arange(i, min(n, i + 200))
        t = np.arange(0, int(np.ceil(b.duration_s[sl].max() / 1e-3)) + 1) * 1e-3
        tt = np.minimum(t[None, :], b.duration_s[sl, None])
        tt = np.concatenate([tt, b.duration_s[sl, None]], axis=1)
        sub = b.take(sl)
        pos = np.stack([sub.position(tt[:, k]) for k in range(tt.shape[1])], axis=1)
        d = np.min(np.sum((pos - point[sl, None, :]) * normal[sl, None, :], axis=-1), axis=1)
        bad_feasible += int(np.sum(ok[sl] & (d < -TOL)))
        bad_infeasible += int(np.sum(~ok[sl] & (d >= 0.0)))
    return int(np.sum(~ok)), bad_feasible, bad_infeasible


def test_no_feasible_verdict_is_contradicted_by_dense_sampling() -> None:
    r = _safety_run(10_000, seed=2024)
    print("safety (1e4):", r)
    assert r["feasible_contradicted"] == 0
    assert r["floor_feasible_contradicted"] == 0
    assert r["infeasible"] > 500 and r["floor_infeasible"] > 500  # the check is not vacuous
    assert r["infeasible_contradicted"] == 0  # the infeasibility proofs are witnessed on the 1 ms grid
    assert r["floor_infeasible_contradicted"] == 0
    assert r["tilt_witness_contradicted"] == 0


def test_tilted_plane_verdicts_agree_with_dense_sampling() -> None:
    n_infeasible, bad_feasible, bad_infeasible = _tilt_dense_check(2000, seed=99)
    assert n_infeasible > 300
    assert bad_feasible == 0 and bad_infeasible == 0


@pytest.mark.slow
def test_no_feasible_verdict_is_contradicted_by_dense_sampling_1e5() -> None:
    r = _safety_run(100_000, seed=2025)
    print("safety (1e5):", r)
    assert r["feasible_contradicted"] == 0
    assert r["floor_feasible_contradicted"] == 0
    assert r["infeasible_contradicted"] == 0
    assert r["floor_infeasible_contradicted"] == 0
    assert r["tilt_witness_contradicted"] == 0
    n_infeasible, bad_feasible, bad_infeasible = _tilt_dense_check(100_000, seed=100)
    print("tilted planes (1e5):", n_infeasible, bad_feasible, bad_infeasible)
    assert bad_feasible == 0 and bad_infeasible == 0


# --------------------------------------------------------------------------------------------------
# degenerate position tests (the defects of the published code, reference §3.4)
# --------------------------------------------------------------------------------------------------


def test_ballistic_axis_dipping_through_the_plane_is_infeasible() -> None:
    # z is free (coefficients zero along the normal: degree-2 polynomial). The published C++ code divided by
    # the vanishing leading coefficient here and reported "feasible" from the end points alone.
    prim = generate_primitive([0, 0, 0.4], [1, 0, -2], [0, 0, 4], 1.0, pf=[1, 0, None])
    assert prim.alpha[2] == prim.beta[2] == prim.gamma[2] == 0.0
    assert prim.position(0.0)[2] > 0 and prim.position(1.0)[2] > 0
    assert not check_plane(prim, ZERO, [0, 0, 1])
    value, t = plane_minimum(prim, ZERO, [0, 0, 1])
    assert value == pytest.approx(-0.1, abs=1e-12) and t == pytest.approx(0.5, abs=1e-12)
    assert not check_box(prim, [-5, -5, 0], [5, 5, 5])


def test_constant_and_linear_distance_to_the_plane() -> None:
    # motion parallel to the plane: constant distance
    prim = generate_primitive([0, 0, 1], ZERO, ZERO, 2.0, pf=[3, 1, 1], vf=ZERO, af=ZERO)
    assert check_plane(prim, [0, 0, 1], [0, 0, 1])  # touching along the whole primitive is allowed
    assert plane_minimum(prim, [0, 0, 1], [0, 0, 1])[0] == 0.0
    assert not check_plane(prim, [0, 0, 1 + 1e-12], [0, 0, 1])
    # linear: only an initial velocity along the normal, crossing the plane mid-way
    lin = generate_primitive([0, 0, 1], [0, 0, -1], ZERO, 2.0)
    assert not check_plane(lin, [0, 0, 0.5], [0, 0, 1])
    assert check_plane(lin, [0, 0, -1.0], [0, 0, 1])  # reaches it exactly at T


@pytest.mark.parametrize(
    ("case", "degree"),
    [(dict(af=[0, 0, 6]), 3), (dict(vf=[0, 0, -3], af=[0, 0, 5]), 4), (dict(pf=[0, 0, 0.2]), 5)],
)
def test_every_polynomial_degree_matches_dense_sampling(case, degree: int) -> None:
    rng = np.random.default_rng(degree)
    for _ in range(100):
        T = rng.uniform(0.3, 3.0)
        p0 = [0, 0, rng.uniform(0.0, 1.0)]
        kw = {k: [None, None, v[2] * rng.uniform(0.5, 1.5)] for k, v in case.items()}
        prim = generate_primitive(p0, [0, 0, rng.uniform(-2, 2)], [0, 0, rng.uniform(-3, 3)], T, **kw)
        t = np.linspace(0, T, 50001)
        z = prim.position(t)[:, 2]
        value, tmin = plane_minimum(prim, ZERO, [0, 0, 1])
        assert value <= z.min() + 1e-12  # exact minimum below every sample
        assert value >= z.min() - 1e-8  # and the samples come close (grid error <= |z''| h^2 / 8)
        assert float(prim.position(tmin)[2]) == pytest.approx(value, abs=1e-12)
        assert check_plane(prim, ZERO, [0, 0, 1]) == (value >= 0.0)


def test_tiny_leading_coefficient_and_roots_at_the_interval_ends() -> None:
    # near-degenerate quintic: leading coefficient 1e-13 relative
    prim = generate_primitive(
        [0, 0, 0.3], [0, 0, -1.0], [0, 0, 2.0], 1.0, pf=[None, None, -0.2 + 1e-13], vf=None, af=None
    )
    t = np.linspace(0, 1, 100001)
    value, _ = plane_minimum(prim, [0, 0, 0], [0, 0, 1])
    assert value == pytest.approx(prim.position(t)[:, 2].min(), abs=1e-9)
    # a local minimum exactly at t = 0 (zero normal velocity, positive normal acceleration)
    prim0 = generate_primitive([0, 0, 0.0], ZERO, [0, 0, 1.0], 1.0, pf=[1, 0, None])
    assert check_plane(prim0, ZERO, [0, 0, 1])
    assert plane_minimum(prim0, ZERO, [0, 0, 1]) == (0.0, 0.0)
    # landing: rest-to-rest ending exactly on the plane (root of c and c' at T)
    land = generate_primitive([0, 0, 1.0], ZERO, ZERO, 1.5, pf=[1, 0, 0], vf=ZERO, af=ZERO)
    assert check_plane(land, ZERO, [0, 0, 1])
    assert not check_plane(land, [0, 0, 1e-9], [0, 0, 1])


def _landing_study(n: int, seed: int) -> dict[str, int]:
    """Random rest-to-rest landings on (and take-offs from) a floor plane, scalar and batched verdicts.

    Start at rest 0.05..5 m above a floor at a random height, end at rest exactly on it (random horizontal
    offsets, durations 0.1..10 s); the take-off is the same pair reversed. Every one touches the plane at
    one end and is strictly above it elsewhere (min-jerk rest-to-rest is monotone along the normal), so
    every one is feasible; a hair above the floor (1e-6 m) every landing is infeasible.
    """
    rng = np.random.default_rng(seed)
    floor = rng.uniform(-2.0, 2.0, n)
    h = rng.uniform(0.05, 5.0, n)
    T = rng.uniform(0.1, 10.0, n)
    top = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), floor + h])
    bottom = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), floor])
    point = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), floor])
    up = np.array([0.0, 0.0, 1.0])
    zeros = np.zeros((n, 3))
    land = generate_batch(top, zeros, zeros, T, pf=bottom, vf=zeros, af=zeros)
    take_off = generate_batch(bottom, zeros, zeros, T, pf=top, vf=zeros, af=zeros)
    raised = point + np.array([0.0, 0.0, 1e-6])
    out = {
        "landing_rejected_batch": int(np.sum(~check_plane_batch(land, point, up))),
        "take_off_rejected_batch": int(np.sum(~check_plane_batch(take_off, point, up))),
        "raised_accepted_batch": int(np.sum(check_plane_batch(land, raised, up))),
        "landing_rejected": 0,
        "take_off_rejected": 0,
    }
    for i in range(n):
        out["landing_rejected"] += not check_plane(land.primitive(i), point[i], up)
        out["take_off_rejected"] += not check_plane(take_off.primitive(i), point[i], up)
    value, t_min = plane_minimum_batch(land, point, up)
    out["landing_min_not_zero_at_T"] = int(np.sum((value != 0.0) | (t_min != T)))
    return out


def test_rest_to_rest_landings_on_the_floor_are_feasible() -> None:
    # the plane polynomial's end value summed from rounded coefficients came out near -1e-14 and rejected
    # about half of these; expanded about the known end state the touch at T is exact
    r = _landing_study(10_000, seed=7)
    assert r == {"landing_rejected_batch": 0, "take_off_rejected_batch": 0, "raised_accepted_batch": 0,
                 "landing_rejected": 0, "take_off_rejected": 0, "landing_min_not_zero_at_T": 0}


@pytest.mark.slow
def test_rest_to_rest_landings_on_the_floor_are_feasible_1e5() -> None:
    r = _landing_study(100_000, seed=8)
    print("landings (1e5):", r)
    assert r == {"landing_rejected_batch": 0, "take_off_rejected_batch": 0, "raised_accepted_batch": 0,
                 "landing_rejected": 0, "take_off_rejected": 0, "landing_min_not_zero_at_T": 0}


def test_landing_touch_is_exact_at_many_durations() -> None:
    for T in np.geomspace(0.05, 50.0, 400):
        land = generate_primitive([0.3, -0.2, 1.7], ZERO, ZERO, T, pf=[1.1, 0.4, 0.25], vf=ZERO, af=ZERO)
        assert check_plane(land, [0, 0, 0.25], [0, 0, 1]), T
        assert plane_minimum(land, [0, 0, 0.25], [0, 0, 1]) == (0.0, T)
        assert not check_plane(land, [0, 0, 0.25 + 1e-9], [0, 0, 1]), T
        assert check_box(land, [-5, -5, 0.25], [5, 5, 1.7]), T


def test_interior_touching_is_feasible_and_a_hair_below_is_not() -> None:
    # z(t) = (t - 0.5)^2 with exactly representable coefficients: free z from z0 = 0.25, v0 = -1, a0 = 2
    prim = generate_primitive([0, 0, 0.25], [0, 0, -1.0], [0, 0, 2.0], 1.0, pf=[1, 0, None])
    assert plane_minimum(prim, ZERO, [0, 0, 1]) == (0.0, 0.5)
    assert check_plane(prim, ZERO, [0, 0, 1])
    assert not check_plane(prim, [0, 0, 1e-12], [0, 0, 1])


def test_affine_constraints_on_velocity_and_acceleration() -> None:
    # rest-to-rest 1 m in 2 s: max speed 0.9375 m/s (1.56), max acceleration 1.4434 m/s^2 (1.46)
    prim = generate_primitive(ZERO, ZERO, ZERO, 2.0, pf=[1, 0, 0], vf=ZERO, af=ZERO)
    assert check_affine(prim, 0.9375 + 1e-9, velocity_weights=[1, 0, 0])
    assert not check_affine(prim, 0.9375 - 1e-6, velocity_weights=[1, 0, 0])
    amax = 10 * math.sqrt(3) / 12
    assert check_affine(prim, amax + 1e-9, acceleration_weights=[1, 0, 0])
    assert not check_affine(prim, amax - 1e-6, acceleration_weights=[1, 0, 0])
    assert check_affine(prim, 1.0, position_weights=[1, 0, 0])  # x <= 1: touching at the end
    # a tilt limit as an affine acceleration bound: -a_x + a_z ... stays >= -g tan(th) ([P1] §4.2)
    assert check_affine(prim, amax + 1e-9, acceleration_weights=[1, 0, 0], position_weights=[0, 0, 0])


def test_plane_arguments_are_validated() -> None:
    prim = generate_primitive(ZERO, ZERO, ZERO, 1.0, pf=[1, 0, 0])
    with pytest.raises(ValueError, match="non-zero"):
        check_plane(prim, ZERO, ZERO)
    with pytest.raises(ValueError, match="shape"):
        check_plane(prim, [0, 0], [0, 0, 1])


def test_gravity_is_the_enu_default() -> None:
    assert tuple(GRAVITY_W) == (0.0, 0.0, -9.81)
    assert not GRAVITY_W.flags.writeable
