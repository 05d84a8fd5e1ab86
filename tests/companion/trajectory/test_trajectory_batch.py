"""The batched API agrees exactly (bit for bit, verdict for verdict) with the single API on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from companion.trajectory import (
    InputLimits,
    check_affine,
    check_affine_batch,
    check_box,
    check_box_batch,
    check_input_feasibility,
    check_input_feasibility_batch,
    check_plane,
    check_plane_batch,
    generate_batch,
    generate_primitive,
    plane_minimum,
    plane_minimum_batch,
)


def _random_inputs(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Broad random problems: all 8 end cases per axis, moving starts, random gravity, short and long T."""
    g = rng.normal(size=(n, 3))
    g *= (9.81 * rng.uniform(0.8, 1.2, (n, 1))) / np.linalg.norm(g, axis=1, keepdims=True)
    g[: n // 2] = (0.0, 0.0, -9.81)
    goals = {}
    for name, scale in (("pf", 3.0), ("vf", 3.0), ("af", 6.0)):
        x = rng.uniform(-scale, scale, (n, 3))
        x[rng.random((n, 3)) < 0.35] = np.nan
        goals[name] = x
    return {
        "p0": rng.uniform(-2, 2, (n, 3)),
        "v0": rng.uniform(-3, 3, (n, 3)) * (rng.random((n, 1)) < 0.7),
        "a0": rng.uniform(-6, 6, (n, 3)) * (rng.random((n, 1)) < 0.7),
        "T": np.exp(rng.uniform(np.log(0.03), np.log(10.0), n)),
        "g": g,
        **goals,
    }


@pytest.fixture(scope="module")
def problems():
    rng = np.random.default_rng(31337)
    n = 4000
    x = _random_inputs(rng, n)
    batch = generate_batch(
        x["p0"], x["v0"], x["a0"], x["T"], pf=x["pf"], vf=x["vf"], af=x["af"], gravity=x["g"]
    )
    singles = [
        generate_primitive(
            x["p0"][i],
            x["v0"][i],
            x["a0"][i],
            x["T"][i],
            pf=x["pf"][i],
            vf=x["vf"][i],
            af=x["af"][i],
            gravity=x["g"][i],
        )
        for i in range(n)
    ]
    return x, batch, singles


def test_all_end_cases_are_covered(problems) -> None:
    _, batch, _ = problems
    assert set(np.unique(batch.end_cases)) == set(range(8))


def test_coefficients_and_costs_are_bit_identical(problems) -> None:
    _, batch, singles = problems
    for name in ("alpha", "beta", "gamma"):
        single = np.array([getattr(p, name) for p in singles])
        np.testing.assert_array_equal(getattr(batch, name), single)
    np.testing.assert_array_equal(batch.cost, np.array([p.cost for p in singles]))
    np.testing.assert_array_equal(batch.end_cases, np.array([[int(c) for c in p.end_cases] for p in singles]))
    # the round trip back to a single primitive is exact as well
    i = 17
    np.testing.assert_array_equal(batch.primitive(i).alpha, singles[i].alpha)
    t = batch.duration_s * 0.37
    np.testing.assert_array_equal(batch.position(t)[i], singles[i].position(t[i]))


@pytest.mark.parametrize(
    ("logic", "exhaustive", "limits"),
    [
        ("code", False, (5.0, 25.0, 20.0)),
        ("thesis", False, (5.0, 25.0, 20.0)),
        ("code", True, (5.0, 25.0, 20.0)),
        ("thesis", True, (2.0, 15.0, 8.0)),
        ("code", False, (0.0, 30.0, 5.0)),
    ],
)
def test_input_verdicts_are_identical(problems, logic, exhaustive, limits) -> None:
    _, batch, singles = problems
    lim = InputLimits(*limits)
    for dtau in (0.02, 0.005):
        v = check_input_feasibility_batch(batch, lim, dtau_s=dtau, logic=logic, exhaustive=exhaustive)
        single = np.array(
            [
                check_input_feasibility(p, lim, dtau_s=dtau, logic=logic, exhaustive=exhaustive)
                for p in singles
            ]
        )
        np.testing.assert_array_equal(v, single)
        # every possible outcome occurs, so the comparison is not vacuous (the text-only logic has no
        # thrust-low proof, and f < f_min = 0 is impossible)
        expected = {0, 1, 2} if (logic == "thesis" or lim.f_min_m_s2 == 0.0) else {0, 1, 2, 3}
        assert set(np.unique(v).tolist()) == expected


def test_plane_box_and_affine_results_are_identical(problems) -> None:
    x, batch, singles = problems
    rng = np.random.default_rng(5)
    n = len(batch)
    normal = rng.normal(size=(n, 3))
    point = x["p0"] + rng.normal(size=(n, 3))
    ok = check_plane_batch(batch, point, normal)
    value, t = plane_minimum_batch(batch, point, normal)
    single_ok = np.array([check_plane(p, point[i], normal[i]) for i, p in enumerate(singles)])
    single_min = np.array([plane_minimum(p, point[i], normal[i]) for i, p in enumerate(singles)])
    np.testing.assert_array_equal(ok, single_ok)
    np.testing.assert_array_equal(value, single_min[:, 0])
    np.testing.assert_array_equal(t, single_min[:, 1])
    assert 0.2 < ok.mean() < 0.8
    np.testing.assert_array_equal(ok, value >= 0.0)  # the shortcuts never change the verdict
    lo, hi = -np.full(3, 4.0), np.full(3, 4.0)
    box = check_box_batch(batch, lo, hi)
    np.testing.assert_array_equal(box, np.array([check_box(p, lo, hi) for p in singles]))
    assert 0.1 < box.mean() < 0.9
    wv = rng.normal(size=(n, 3))
    wa = rng.normal(size=(n, 3))
    bound = rng.uniform(0, 10, n)
    aff = check_affine_batch(batch, bound, velocity_weights=wv, acceleration_weights=wa)
    np.testing.assert_array_equal(
        aff,
        np.array(
            [
                check_affine(p, bound[i], velocity_weights=wv[i], acceleration_weights=wa[i])
                for i, p in enumerate(singles)
            ]
        ),
    )
    assert 0.1 < aff.mean() < 0.9


def test_batch_validates_shapes_and_values() -> None:
    z = np.zeros(3)
    with pytest.raises(ValueError, match="duration_s"):
        generate_batch(z, z, z, [1.0, -1.0])
    with pytest.raises(ValueError, match="broadcast"):
        generate_batch(np.zeros((3, 3)), z, z, [1.0, 2.0])
    with pytest.raises(ValueError, match="pf must be finite or NaN"):
        generate_batch(z, z, z, [1.0], pf=[[np.inf, 0, 0]])
    b = generate_batch(z, z, z, [1.0, 2.0], pf=[1, 0, 0])
    assert len(b) == 2 and len(b.take([1])) == 1
