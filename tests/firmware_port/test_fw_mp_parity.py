"""Parity of the C motion-primitive port (firmware_port/src/mp_*.c, float32) with companion.trajectory (float64).

10^4 random primitives (random initial states, every end case, durations 0.2..10 s, random planes): the
trajectories agree within float32 tolerance, and the input and plane verdicts agree except on counted
near-boundary cases — a disagreement counts as near-boundary only if the Python verdict itself flips to
the C verdict when the limits (or dtau) move by a relative 1e-4, or, for the plane, when the exact minimum
is within 1e-5 of the polynomial's scale from zero. Everything else is a failure.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from companion.trajectory import (
    InputFeasibility,
    InputLimits,
    check_input_feasibility,
    check_input_feasibility_batch,
    check_plane_batch,
    generate_batch,
    plane_minimum_batch,
)
from companion.trajectory.feasibility import plane_polynomial_halves
from firmware_port import mp_backend as M

N = 10_000
SEC8_LIMITS = InputLimits(5.0, 25.0, 20.0)
REL = 1e-4  # relative perturbation of limits / dtau that explains a verdict difference


def _f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _random_cases(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    goal = [rng.uniform(-3, 3, (n, 3)), rng.uniform(-3, 3, (n, 3)), rng.uniform(-5, 5, (n, 3))]
    for g in goal:
        g[rng.random((n, 3)) < 0.2] = np.nan  # every end case per axis
    normal = rng.normal(size=(n, 3))
    return {
        "p0": _f32(rng.uniform(-2, 2, (n, 3))),
        "v0": _f32(rng.uniform(-2, 2, (n, 3))),
        "a0": _f32(rng.uniform(-3, 3, (n, 3))),
        "pf": _f32(goal[0]),
        "vf": _f32(goal[1]),
        "af": _f32(goal[2]),
        "T": _f32(rng.uniform(0.2, 10.0, n)),
        "point": _f32(rng.uniform(-3, 3, (n, 3))),
        "normal": _f32(normal),
    }


@pytest.fixture(scope="module")
def study() -> dict[str, object]:
    c = _random_cases(N, seed=4)
    b = generate_batch(c["p0"], c["v0"], c["a0"], c["T"], pf=c["pf"], vf=c["vf"], af=c["af"])
    py_input = check_input_feasibility_batch(b, SEC8_LIMITS)
    py_plane = check_plane_batch(b, c["point"], c["normal"])
    py_min, _ = plane_minimum_batch(b, c["point"], c["normal"])
    c_input = np.empty(N, dtype=np.int8)
    c_plane = np.empty(N, dtype=bool)
    c_min = np.empty(N)
    pos_err = np.empty(N)
    cost_err = np.empty(N)
    t_grid = np.linspace(0.0, 1.0, 11)
    scale_min = np.empty(N)
    for i in range(N):
        prim = M.generate_primitive(c["p0"][i], c["v0"][i], c["a0"][i], c["T"][i], pf=c["pf"][i], vf=c["vf"][i],
                                    af=c["af"][i])
        c_input[i] = M.check_input_feasibility(prim, SEC8_LIMITS)
        c_plane[i] = M.check_plane(prim, c["point"][i], c["normal"][i])
        c_min[i] = M.plane_minimum(prim, c["point"][i], c["normal"][i])[0]
        # trajectory from the C coefficients (evaluated in float64) against the reference
        p = b.primitive(i)
        t = t_grid * c["T"][i]
        al, be, ga = prim.vec("alpha"), prim.vec("beta"), prim.vec("gamma")
        tt = t[:, None]
        x_c = ((((al / 120 * tt + be / 24) * tt + ga / 6) * tt + p.a0 / 2) * tt + p.v0) * tt + p.p0
        x_py = p.position(t)
        # scale: the magnitudes of the quintic's terms at T, whose cancellation the float32 rounding of the
        # coefficients is relative to
        T = c["T"][i]
        terms = (np.abs(p.p0) + np.abs(p.v0) * T + np.abs(p.a0) * T**2 / 2 + np.abs(p.gamma) * T**3 / 6
                 + np.abs(p.beta) * T**4 / 24 + np.abs(p.alpha) * T**5 / 120)
        pos_err[i] = np.max(np.abs(x_c - x_py) / (1.0 + terms))
        cost_err[i] = abs(prim.cost - p.cost) / (1.0 + p.cost)
        first, second = plane_polynomial_halves(
            p.duration_s, p._p0, p._v0, p._a0, p._alpha, p._beta, p._gamma,
            *(tuple(v) for v in _end_state(p)), tuple(c["point"][i]), tuple(c["normal"][i]))
        scale_min[i] = max(sum(abs(v) for v in first), sum(abs(v) for v in second))
    return {"cases": c, "batch": b, "py_input": py_input, "py_plane": py_plane, "py_min": py_min,
            "c_input": c_input, "c_plane": c_plane, "c_min": c_min, "pos_err": pos_err, "cost_err": cost_err,
            "scale_min": scale_min}


def _end_state(p):
    from companion.trajectory.feasibility import primitive_end_state

    return primitive_end_state(p)


def test_trajectories_and_costs_agree_within_float32_tolerance(study) -> None:
    pos_err, cost_err = study["pos_err"], study["cost_err"]
    print(f"max relative position error {pos_err.max():.2e}, cost {cost_err.max():.2e}")
    assert pos_err.max() < 1e-5  # a few float32 eps (6e-8) of the terms' magnitude
    assert cost_err.max() < 1e-3
    rel_min = np.abs(study["c_min"] - study["py_min"]) / study["scale_min"]
    print(f"max plane-minimum error / polynomial scale {rel_min.max():.2e}")
    assert rel_min.max() < 1e-5


def test_input_verdicts_agree_except_counted_near_boundary_cases(study) -> None:
    py, cc = study["py_input"], study["c_input"]
    differ = np.flatnonzero(py != cc)
    b = study["batch"]
    explained = 0
    for i in differ:
        prim = b.primitive(int(i))
        lim = SEC8_LIMITS
        seen = set()
        for s in (1.0 - REL, 1.0 + REL):
            for lim2, dtau in (
                (InputLimits(lim.f_min_m_s2 * s, lim.f_max_m_s2, lim.w_max_rad_s), 0.02),
                (InputLimits(lim.f_min_m_s2, lim.f_max_m_s2 * s, lim.w_max_rad_s), 0.02),
                (InputLimits(lim.f_min_m_s2, lim.f_max_m_s2, lim.w_max_rad_s * s), 0.02),
                (lim, 0.02 * s),
            ):
                seen.add(int(check_input_feasibility(prim, lim2, dtau_s=dtau)))
        explained += int(cc[i]) in seen
    shares = np.bincount(cc, minlength=4) / N
    print(f"input verdicts differing: {differ.size} of {N} ({explained} near the boundary); "
          f"C shares feasible/indet/high/low {np.round(100 * shares, 2)} %")
    assert explained == differ.size  # every difference is a near-boundary case
    assert differ.size <= N // 200  # and they are rare (measured: see the printout)


def test_plane_verdicts_agree_except_counted_near_boundary_cases(study) -> None:
    py, cc = study["py_plane"], study["c_plane"]
    differ = np.flatnonzero(py != cc)
    near = np.abs(study["py_min"][differ]) <= 1e-5 * study["scale_min"][differ]
    print(f"plane verdicts differing: {differ.size} of {N} ({int(near.sum())} near the boundary); "
          f"feasible {py.mean():.3f}")
    assert near.all()
    assert differ.size <= N // 200


def test_sec8_statistics_from_the_c_batch() -> None:
    # [P1] Sec. 8: from rest to pf, vf, af uniform in [-2, 2]^3, T uniform in [0.2, 10] s -> 91.6 / 6.4 / 2.0 %
    rng = np.random.default_rng(88)
    n = 20_000
    pf, vf, af = (rng.uniform(-2, 2, (n, 3)) for _ in range(3))
    T = rng.uniform(0.2, 10.0, n)
    z = np.zeros(3)
    v, ok, cost = M.evaluate_batch(z, z, z, T, SEC8_LIMITS, pf=pf, vf=vf, af=af, point=[0, 0, -2], normal=[0, 0, 1])
    feas = np.mean(v == 0)
    infeas = np.mean(v >= 2)
    print(f"C Sec. 8: feasible {100 * feas:.2f} %, infeasible {100 * infeas:.2f} %, indet {100 * np.mean(v == 1):.2f} %")
    assert abs(feas - 0.916) < 0.01 and abs(infeas - 0.064) < 0.01
    b = generate_batch(z, z, z, T, pf=pf, vf=vf, af=af)
    assert np.mean(v != check_input_feasibility_batch(b, SEC8_LIMITS)) < 0.005
    assert np.mean(ok != check_plane_batch(b, [0, 0, -2], [0, 0, 1])) < 0.005
    np.testing.assert_allclose(cost, b.cost, rtol=1e-3, atol=1e-3)


def test_batch_entry_point_equals_single_calls() -> None:
    c = _random_cases(500, seed=9)
    point, normal = c["point"][0], c["normal"][0]
    v, ok, cost = M.evaluate_batch(c["p0"], c["v0"], c["a0"], c["T"], SEC8_LIMITS, pf=c["pf"], vf=c["vf"],
                                   af=c["af"], point=point, normal=normal)
    for i in range(500):
        prim = M.generate_primitive(c["p0"][i], c["v0"][i], c["a0"][i], c["T"][i], pf=c["pf"][i],
                                    vf=c["vf"][i], af=c["af"][i])
        assert v[i] == M.check_input_feasibility(prim, SEC8_LIMITS)
        assert ok[i] == M.check_plane(prim, point, normal)
        assert cost[i] == np.float32(prim.cost)
    v2, ok2, _ = M.evaluate_batch(c["p0"], c["v0"], c["a0"], c["T"], SEC8_LIMITS, pf=c["pf"], vf=c["vf"],
                                  af=c["af"])
    np.testing.assert_array_equal(v2, v)
    assert ok2.all()  # no plane given: no plane constraint


def test_landings_touch_the_floor_feasibly_in_float32() -> None:
    rng = np.random.default_rng(12)
    n = 10_000
    floor = _f32(rng.uniform(-2, 2, n))
    top = _f32(np.column_stack([rng.uniform(-5, 5, (n, 2)), floor + rng.uniform(0.05, 5, n)]))
    bottom = np.column_stack([_f32(rng.uniform(-5, 5, (n, 2))), floor])
    T = rng.uniform(0.1, 10.0, n)
    z = np.zeros((n, 3))
    rejected = raised_accepted = 0
    for i in range(n):
        point = [0.0, 0.0, floor[i]]
        land = M.generate_primitive(top[i], z[i], z[i], T[i], pf=bottom[i], vf=z[i], af=z[i])
        take_off = M.generate_primitive(bottom[i], z[i], z[i], T[i], pf=top[i], vf=z[i], af=z[i])
        rejected += not M.check_plane(land, point, [0, 0, 1])
        rejected += not M.check_plane(take_off, point, [0, 0, 1])
        raised_accepted += M.check_plane(land, [0.0, 0.0, floor[i] + 1e-3], [0, 0, 1])
    assert rejected == 0 and raised_accepted == 0


def test_deep_recursion_is_indeterminable_never_feasible() -> None:
    # dtau = 1e-6 s lets the reference split far below the C section stack (T / dtau > 2^14): where C runs
    # out of stack it reports INDETERMINABLE, so a C "feasible" is always a reference "feasible"
    rng = np.random.default_rng(5)
    z = np.zeros(3)
    tight = InputLimits(5.0, 25.0, 2.0)  # rates decide: many deep splits
    c_indet = py_indet = 0
    for _ in range(300):
        pf, vf, af = (rng.uniform(-2, 2, 3) for _ in range(3))
        T = float(rng.uniform(0.2, 10.0))
        cp = M.generate_primitive(z, z, z, T, pf=pf, vf=vf, af=af)
        c = M.check_input_feasibility(cp, tight, dtau_s=1e-6)
        p = check_input_feasibility(generate_batch(z, z, z, [T], pf=pf, vf=vf, af=af).primitive(0), tight,
                                    dtau_s=1e-6)
        assert c != InputFeasibility.FEASIBLE or p == InputFeasibility.FEASIBLE
        c_indet += c == InputFeasibility.INDETERMINABLE
        py_indet += p == InputFeasibility.INDETERMINABLE
    assert c_indet >= py_indet


def test_bad_input_gives_clear_errors() -> None:
    z = [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="duration_s"):
        M.generate_primitive(z, z, z, 0.0)
    with pytest.raises(ValueError, match="duration_s"):
        M.generate_primitive(z, z, z, float("nan"))
    with pytest.raises(ValueError, match="p0"):
        M.generate_primitive([0.0, float("nan"), 0.0], z, z, 1.0)
    with pytest.raises(ValueError, match="pf"):
        M.generate_primitive(z, z, z, 1.0, pf=[float("inf"), 0.0, 0.0])
    with pytest.raises(ValueError, match="float32"):
        M.generate_primitive([1e39, 0.0, 0.0], z, z, 1.0)  # overflows float32
    prim = M.generate_primitive(z, z, z, 1.0, pf=[1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-zero"):
        M.check_plane(prim, z, z)
    with pytest.raises(ValueError, match="shape"):
        M.check_plane(prim, [0.0, 0.0], [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="dtau_s"):
        M.check_input_feasibility(prim, SEC8_LIMITS, dtau_s=0.0)
    with pytest.raises(ValueError, match="duration_s"):
        M.evaluate_batch(z, z, z, [1.0, -1.0], SEC8_LIMITS)
    # the C functions themselves refuse bad arguments with MP_ERR_ARG (-1), changing nothing
    lib = M.library()
    out = M.CPrimitive()
    f3 = M._F3(0.0, 0.0, 0.0)
    assert lib.mp_generate_primitive(ctypes.byref(out), f3, f3, f3, -1.0, None, None, None, None) == -1
    assert lib.mp_check_plane(ctypes.byref(prim), f3, f3) == -1
    nan3 = M._F3(0.0, float("nan"), 1.0)
    assert lib.mp_check_plane(ctypes.byref(prim), f3, nan3) == -1
    assert lib.mp_check_plane(ctypes.byref(prim), nan3, M._F3(0.0, 0.0, 1.0)) == -1
    for bad in ((5.0, float("nan"), 20.0), (float("nan"), 25.0, 20.0), (5.0, 25.0, float("inf")), (5.0, 4.0, 20.0),
                (-1.0, 25.0, 20.0), (5.0, 25.0, 0.0)):
        lim = M.InputLimitsC(*bad)
        assert lib.mp_check_input_feasibility(ctypes.byref(prim), ctypes.byref(lim), 0.02, 0) == -1, bad
    # free components and a NaN end component mean the same
    a = M.generate_primitive(z, z, z, 1.0, pf=[1.0, None, 0.0])
    b = M.generate_primitive(z, z, z, 1.0, pf=[1.0, float("nan"), 0.0])
    assert list(a.end_cases) == list(b.end_cases) == [4, 0, 4]
