"""The exact polynomial minimum on [0, 1] behind the position test: every degree, degenerate cases, twins."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from companion.trajectory.polynomial import (
    poly5_min_01,
    poly5_min_01_batch,
    poly5_nonnegative_01,
    poly5_nonnegative_01_batch,
)

S = np.linspace(0.0, 1.0, 100001)


def _dense_min(d: np.ndarray) -> float:
    values = P.polyval(S, d)
    i = int(np.argmin(values))
    # refine around the best sample with a golden-section search on the bracketing cells
    lo, hi = S[max(i - 1, 0)], S[min(i + 1, S.size - 1)]
    for _ in range(80):
        m1, m2 = lo + 0.382 * (hi - lo), hi - 0.382 * (hi - lo)
        if P.polyval(m1, d) < P.polyval(m2, d):
            hi = m2
        else:
            lo = m1
    return float(min(values.min(), P.polyval(0.5 * (lo + hi), d)))


def _random_polys(rng: np.random.Generator, n: int) -> np.ndarray:
    D = rng.normal(size=(n, 6)) * 10.0 ** rng.uniform(-3, 3, (n, 1))
    degree = rng.integers(0, 6, n)
    for i in range(n):
        D[i, degree[i] + 1 :] = 0.0
        if rng.random() < 0.2:  # near-degenerate leading coefficient
            D[i, degree[i]] *= 1e-12
    # products of shifted squares: double roots (touching) inside the interval
    m = n // 5
    r = rng.uniform(0, 1, (m, 2))
    for i in range(m):
        D[i] = np.pad(P.polyfromroots([r[i, 0], r[i, 0], r[i, 1]]) * rng.choice([-1, 1]), (0, 2))
    return D


def test_exact_minimum_matches_dense_sampling_for_every_degree() -> None:
    rng = np.random.default_rng(1)
    D = _random_polys(rng, 1500)
    for d in D:
        value, s = poly5_min_01(tuple(d))
        assert 0.0 <= s <= 1.0
        assert value == pytest.approx(P.polyval(s, d), abs=1e-12 * (1 + np.abs(d).sum()))
        dense = _dense_min(d)
        scale = 1e-11 * (1 + np.abs(d).sum())
        assert value <= dense + scale  # never above a sampled value
        assert value >= dense - scale  # and equal to the refined sampled minimum


def test_nonnegativity_decision_agrees_with_the_exact_minimum() -> None:
    rng = np.random.default_rng(2)
    D = _random_polys(rng, 3000)
    D[:, 0] += rng.uniform(0, 5, D.shape[0]) * np.abs(D).max(axis=1)  # plenty of both outcomes
    decided = np.array([poly5_nonnegative_01(tuple(d)) for d in D])
    exact = np.array([poly5_min_01(tuple(d))[0] >= 0.0 for d in D])
    np.testing.assert_array_equal(decided, exact)
    assert 0.2 < decided.mean() < 0.95


def test_batched_twins_are_bit_identical() -> None:
    rng = np.random.default_rng(3)
    D = _random_polys(rng, 3000)
    value, s = poly5_min_01_batch(D)
    single = np.array([poly5_min_01(tuple(d)) for d in D])
    np.testing.assert_array_equal(value, single[:, 0])
    np.testing.assert_array_equal(s, single[:, 1])
    np.testing.assert_array_equal(poly5_nonnegative_01_batch(D), [poly5_nonnegative_01(tuple(d)) for d in D])


@pytest.mark.parametrize(
    ("coeffs", "minimum", "argmin"),
    [
        ((2.0, 0, 0, 0, 0, 0), 2.0, 0.0),  # constant
        ((0.0, 0, 0, 0, 0, 0), 0.0, 0.0),  # identically zero
        ((1.0, -2.0, 0, 0, 0, 0), -1.0, 1.0),  # linear, minimum at the end
        ((0.25, -1.0, 1.0, 0, 0, 0), 0.0, 0.5),  # (s - 1/2)^2: touching inside
        ((0.0, 0.0, 1.0, 0, 0, 0), 0.0, 0.0),  # root of c and c' at s = 0
        ((1.0, -2.0, 1.0, 0, 0, 0), 0.0, 1.0),  # (s - 1)^2: root of c and c' at s = 1
        ((0.0, 0.0, 0.0, -1.0, 0, 0), -1.0, 1.0),  # pure cubic
        ((0.0, 0.0, 0.0, 0.0, 0.0, -3.0), -3.0, 1.0),  # pure quintic
        ((1.0, 0, -2.0, 0, 1.0, 0), 0.0, 1.0),  # (s^2 - 1)^2: double root at the end
    ],
)
def test_degenerate_polynomials(coeffs, minimum: float, argmin: float) -> None:
    value, s = poly5_min_01(coeffs)
    assert value == pytest.approx(minimum, abs=1e-15)
    assert s == pytest.approx(argmin, abs=1e-7)
    assert poly5_nonnegative_01(coeffs) == (minimum >= 0.0)
