"""Reduced-attitude linearisation (3.27), controllability and LQR ([P3] §5.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.failsafe.params import hummingbird
from companion.failsafe.reduced_attitude import (
    controllable_subspace_dim,
    input_map,
    opposing_failure_simplified,
    pbh_margin,
    uncontrollable_eigenvalues,
)
from companion.failsafe.tables import failure_table

QUAD = hummingbird()
CASES = {"none": (), "single": (3,), "opposing": (1, 3), "adjacent": (2, 3), "three": (1, 2, 3)}


def case(name: str):  # noqa: ANN201
    return failure_table()[frozenset(CASES[name])]


# -- item 1: the opposing case reproduces (3.62)-(3.66)
# ------------------------------------------------------------------


def test_opposing_linearisation_reproduces_3_62_to_3_66() -> None:
    a, b = case("opposing").model.A, case("opposing").model.B[:, 0]
    assert np.allclose(case("opposing").model.C_CB, np.eye(3))  # C = B (n = z_B)
    assert a[2, 2] == pytest.approx(-0.636, abs=5e-4) and a[3, 3] == pytest.approx(-0.636, abs=5e-4)  # (3.62)
    assert a[4, 4] == pytest.approx(-1.320, abs=5e-4)  # (3.63)
    assert a[2, 3] == pytest.approx(-15.831, abs=5e-3) and a[3, 2] == pytest.approx(
        15.831, abs=5e-3
    )  # (3.64)
    assert [a[2, 4], a[3, 4], a[4, 2], a[4, 3]] == pytest.approx([0.0] * 4, abs=1e-5)  # (3.65)
    assert a[0, 1] == pytest.approx(24.52, abs=0.005) and a[1, 0] == pytest.approx(-24.52, abs=0.005)
    assert a[0, 3] == -1.0 and a[1, 2] == 1.0
    # (3.66): |B| = 2l/I_xx = 125.93 on q̇ only; the sign follows the geometry (erratum, [P3] §5.1)
    assert abs(b[3]) == pytest.approx(2 * 0.17 / 2.7e-3, rel=1e-6) == pytest.approx(125.93, abs=0.005)
    assert b[3] < 0 and np.allclose(np.delete(b, 3), 0.0, atol=1e-6)


def test_the_closed_form_terms_of_3_64_add_up() -> None:
    m = opposing_failure_simplified(QUAD)
    gyro = math.sqrt(2 * 0.5 * 9.81) * 1.5e-5 / (math.sqrt(6.41e-6) * 2.7e-3)
    inertial = (2.7e-3 - 5.2e-3) * m.spin_rate_rad_s / 2.7e-3
    assert gyro == pytest.approx(6.873, abs=1e-3) and inertial == pytest.approx(-22.704, abs=1e-3)
    assert m.a12 == pytest.approx(gyro + inertial) == pytest.approx(-15.831, abs=1e-3)
    assert (m.a11, m.a33, m.b) == pytest.approx((-0.636, -1.320, -125.93), abs=5e-3)
    # and the finite-difference linearisation of the full model agrees with the closed form
    a = case("opposing").model.A
    assert (a[2, 2], a[2, 3], a[4, 4]) == pytest.approx((m.a11, m.a12, m.a33), abs=1e-4)


def test_single_failure_linearisation_has_the_structure_of_3_27() -> None:
    model = case("single").model
    a = model.A
    w = model.spin_rate_rad_s
    assert w == pytest.approx(19.86, abs=0.01)  # n·ω̄
    assert a[0, 1] == pytest.approx(w) and a[1, 0] == pytest.approx(-w)
    assert a[0, :] @ [0, 0, 0, 1, 0] == -1.0 and a[1, 2] == 1.0
    assert np.allclose(a[2:, :2], 0.0, atol=1e-6)
    assert model.B.shape == (5, 2) and np.allclose(model.B[:2], 0.0)
    assert np.allclose(model.input_map, [[1, 0], [0, 1], [-1, -1]])  # (3.25)-(3.26)


def test_input_maps() -> None:
    assert np.array_equal(input_map(1), [[1.0]])
    assert np.array_equal(input_map(4), np.vstack([np.eye(3), -np.ones(3)]))
    assert np.allclose(input_map(3).sum(axis=0), 0.0)  # the total thrust stays constant


# -- item 2: controllability ranks, stabilisability, Hurwitz closed loops
# ------------------------------------------------


def test_controllability_ranks_are_5_5_4_5_5() -> None:
    ranks = [case(n).controllable_dim for n in CASES]
    assert ranks == [5, 5, 4, 5, 5]  # [P3] §5.3: all but the opposing failure controllable


def test_the_opposing_case_has_an_uncontrollable_stable_yaw_rate_mode() -> None:
    model = case("opposing").model
    unc = uncontrollable_eigenvalues(model.A, model.B)
    assert len(unc) == 1 and unc[0].real == pytest.approx(-1.320, abs=1e-3)  # α3 = r, exponentially stable
    assert pbh_margin(model.A, model.B) < 1e-6
    assert case("opposing").stabilisable


def test_raw_controllability_matrix_is_badly_scaled_but_the_robust_rank_is_full() -> None:
    model = case("single").model
    ctrb = np.hstack([np.linalg.matrix_power(model.A, k) @ model.B for k in range(5)])
    s = np.linalg.svd(ctrb, compute_uv=False)
    assert s[-1] / s[0] < 1e-4  # [P3] §5.5: σ_min/σ_max ≈ 1e-5 although controllable
    assert controllable_subspace_dim(model.A, model.B) == 5 and pbh_margin(model.A, model.B) > 0.1


@pytest.mark.parametrize("name", list(CASES))
def test_lqr_closed_loop_is_hurwitz_in_every_case(name: str) -> None:
    c = case(name)
    assert c.stabilisable and c.hurwitz
    assert np.all(c.closed_loop_eigenvalues.real < -0.1)


@pytest.mark.parametrize(
    "name, eig",
    [
        ("single", [-13.2 + 22.6j, -7.19 + 17.4j, -1.43]),
        ("opposing", [-9.88 + 25.2j, -4.92 + 18.4j, -1.32]),
        ("adjacent", [-8.68 + 36.4j, -6.55 + 16.5j, -0.68]),
        ("three", [-5.25 + 38.0j, -4.07 + 16.3j, -0.63]),
    ],
)
def test_lqr_closed_loop_eigenvalues_match_the_reference_design(name: str, eig: list[complex]) -> None:
    got = case(name).closed_loop_eigenvalues
    for e in eig:
        assert np.min(np.abs(got - e)) < 0.05 * abs(e) + 0.02  # [P3] §5.3 table (non-normative)


def test_lqr_weights_are_the_thesis_ones_except_the_nominal_yaw_rate() -> None:
    assert np.allclose(case("single").weights, [20, 20, 0, 0, 0])  # [P3] §5.3
    assert np.allclose(case("opposing").gain, [[5.261, 3.511, -0.122, -0.225, 0.0]], atol=2e-3)
    nominal = case("none")
    assert np.allclose(nominal.weights, [20, 20, 0, 0, 0.01])  # [D] otherwise the yaw-rate mode stays at 0
    assert np.allclose(
        nominal.gain[:, :4],
        [[3.162, 1.826, 0.098, -0.224], [0, 3.651, 0.197, 0], [-3.162, 1.826, 0.098, 0.224]],
        atol=3e-3,
    )


# -- item 3: the special-case conditions (3.67)-(3.69), PBH
# ---------------------------------------------------------------


def _with(i_zz: float, kd_xx: float):  # noqa: ANN202
    return QUAD.with_changes(
        inertia_kg_m2=((2.7e-3, 0, 0), (0, 2.7e-3, 0), (0, 0, i_zz)),
        rot_drag_N_m_s2=((kd_xx, 0, 0), (0, kd_xx, 0), (0, 0, 1.4e-4)),
    )


I_ZZ_367 = 2.7e-3 + 1.5e-5 * math.sqrt(2 * 1.4e-4 / 1.1e-7)  # I_Pzz sqrt(2 K_dzz) = (I_zz − I_xx) sqrt(κ_τ)
I_ZZ_369 = 2 * 2.7e-3 + 1.5e-5 * math.sqrt(
    2 * 1.4e-4 / 1.1e-7
)  # … = (I_zz − 2 I_xx) sqrt(κ_τ), with K_dxx = 0


def test_condition_3_67_removes_the_cross_coupling_and_p_becomes_uncontrollable() -> None:
    m = opposing_failure_simplified(_with(I_ZZ_367, 0.7e-4))
    assert m.a12 == pytest.approx(0.0, abs=1e-9)
    a4, b4 = m.reduced_matrices()
    assert pbh_margin(a4, b4) < 1e-12  # ≈ 1e-15
    assert controllable_subspace_dim(a4, b4) == 3
    perturbed = opposing_failure_simplified(_with(1.05 * I_ZZ_367, 0.7e-4))
    assert pbh_margin(*perturbed.reduced_matrices()) == pytest.approx(0.65, abs=0.01)
    assert controllable_subspace_dim(*perturbed.reduced_matrices()) == 4


def test_conditions_3_68_and_3_69_leave_two_uncontrollable_modes() -> None:
    m = opposing_failure_simplified(_with(I_ZZ_369, 0.0))
    assert m.a11 == 0.0 and m.a12 == pytest.approx(-m.spin_rate_rad_s, abs=1e-9)  # a12 = −r̄
    a4, b4 = m.reduced_matrices()
    assert pbh_margin(a4, b4) < 1e-12
    assert controllable_subspace_dim(a4, b4) == 2  # p + a12 η1 and η2
    perturbed = opposing_failure_simplified(_with(1.05 * I_ZZ_369, 0.0))
    assert pbh_margin(*perturbed.reduced_matrices()) == pytest.approx(0.054, abs=0.002)


def test_the_real_quadrocopter_is_well_away_from_both_conditions() -> None:
    a4, b4 = opposing_failure_simplified(QUAD).reduced_matrices()
    assert pbh_margin(a4, b4) == pytest.approx(0.21, abs=0.005)
    assert controllable_subspace_dim(a4, b4) == 4


def test_without_rotor_inertia_the_conditions_are_a_sphere_and_a_flat_plate() -> None:
    no_rotor = QUAD.with_changes(rotor_inertia_zz_kg_m2=0.0)
    sphere = opposing_failure_simplified(
        no_rotor.with_changes(inertia_kg_m2=((2.7e-3, 0, 0), (0, 2.7e-3, 0), (0, 0, 2.7e-3)))
    )
    assert sphere.a12 == pytest.approx(0.0, abs=1e-12)  # I_xx = I_zz
    plate = opposing_failure_simplified(
        no_rotor.with_changes(
            inertia_kg_m2=((2.7e-3, 0, 0), (0, 2.7e-3, 0), (0, 0, 5.4e-3)),
            rot_drag_N_m_s2=((0, 0, 0), (0, 0, 0), (0, 0, 1.4e-4)),
        )
    )
    assert plate.a12 == pytest.approx(-plate.spin_rate_rad_s, abs=1e-9)  # I_zz = 2 I_xx
    assert pbh_margin(*plate.reduced_matrices()) < 1e-12
