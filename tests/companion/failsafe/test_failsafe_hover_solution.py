"""[P3] hover solutions ([P3] §5.2): the thesis table (3.31)–(3.50), closed form (3.60)/(3.61), invariants,
the infeasible flags, the mirror branch, spinners (§7) and the centre-of-mass study (§6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.failsafe.hover_solution import (
    HoverGuess,
    circle_radius_m,
    conventional_hover,
    minimal_rotation_to_z,
    solve_hover,
    solve_hover_branches,
)
from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import (
    bispinner,
    hummingbird,
    hummingbird_with_point_mass,
    quadspinner,
    trispinner,
)
from companion.failsafe.reduced_attitude import linearise
from companion.failsafe.tables import failure_table

G = 9.81
QUAD = hummingbird()


def thesis_guess(failed: tuple[int, ...]) -> list[HoverGuess]:
    """The thesis' own numbers as a starting point (air-relative s = σΩ + r), as the solver does."""
    rows = {
        (): ((438, 438, 438, 438), (0.0, 0.0, 0.0)),
        (3,): ((585, 362, 585), (0.2, 4.3, 19.5)),
        (1, 3): ((643, 643), (0.0, 0.0, 24.5)),
        (2, 3): ((1067, 218), (26.0, 0.0, 23.3)),
        (1, 2, 3): ((1103,), (28.0, -1.6, 24.5)),
    }
    omega, w = rows[failed]
    active = [i for i in range(4) if i not in failed]
    s = tuple(QUAD.rotor_spin[i] * o + w[2] for i, o in zip(active, omega, strict=True))
    return [HoverGuess(s, w)]


def solve_case(failed: tuple[int, ...]):  # noqa: ANN201
    return solve_hover(Multicopter.from_params(QUAD, failed), thesis_guess(failed))


# -- §6.1 items 1-5: the table
# -----------------------------------------------------------------------------------------


def test_no_failure_hovers_at_437_4_rad_s_with_36_8_W() -> None:
    sol = solve_case(())
    assert sol.rotor_speed_table_rad_s == pytest.approx([437.4] * 4, abs=0.05)  # thesis 438 (rounding)
    assert math.sqrt(QUAD.mass_kg * G / (4 * QUAD.kappa_f_N_s2)) == pytest.approx(437.38, abs=0.01)
    assert np.allclose(sol.body_rate_rad_s, 0.0)
    assert 36.8 <= sol.power_W <= 36.9  # (3.33): 36.9 W
    assert sol.circle_radius_m == 0.0 and not sol.infeasible_on_platform


def test_single_failure_matches_3_35_to_3_38() -> None:
    sol = solve_case((3,))
    omega = sol.rotor_speed_table_rad_s
    assert omega[:3] == pytest.approx([583.7, 363.6, 583.7], abs=0.2)  # thesis (585, 362, 585) ±1 %
    assert omega[:3] == pytest.approx([585, 362, 585], rel=0.01)
    assert omega[3] == 0.0
    assert omega[0] == pytest.approx(omega[2], abs=1e-3)  # Ω1 = Ω3 at the optimum
    assert sol.body_rate_rad_s == pytest.approx([0.2, 4.3, 19.5], abs=0.2)  # (3.36)
    assert sol.power_W == pytest.approx(46.8, abs=0.05)  # (3.37)
    assert 1e3 * sol.circle_radius_m == pytest.approx(6.0, abs=1.0)  # (3.38): 6 mm (5.5)
    assert sol.total_thrust_N == pytest.approx(5.02, abs=0.01) and sol.total_thrust_N > QUAD.mass_kg * G
    assert math.degrees(sol.tilt_rad) == pytest.approx(12.4, abs=0.1)  # n tilted from z_B
    assert sol.thrust_N[:3] == pytest.approx([2.04, 0.94, 2.04], abs=0.01)
    assert not sol.infeasible_on_platform


def test_opposing_failure_uses_air_relative_speed_and_matches_the_closed_form() -> None:
    sol = solve_case((1, 3))
    r_bar = math.sqrt(QUAD.kappa_tau_N_m_s2 * QUAD.mass_kg * G / (QUAD.kappa_f_N_s2 * 1.4e-4))  # (3.60)
    s_bar = math.sqrt(QUAD.mass_kg * G / (2 * QUAD.kappa_f_N_s2))  # (3.61)
    assert r_bar == pytest.approx(24.52, abs=0.005) and s_bar == pytest.approx(618.55, abs=0.01)
    assert sol.body_rate_rad_s == pytest.approx([0.0, 0.0, r_bar], abs=1e-4)  # (3.40): (0, 0, 24.5)
    assert np.abs(sol.air_speed_rad_s) == pytest.approx([s_bar, s_bar], abs=1e-3)  # s = 618.5 air-relative
    # body-relative |Ω| = s + r = 643.1 (3.39: 643) -- only true if (3.4) uses the air-relative speed
    assert sol.rotor_speed_table_rad_s[[0, 2]] == pytest.approx([643.07, 643.07], abs=0.01)
    assert sol.power_W == pytest.approx(54.1, abs=0.05)  # (3.41)
    assert sol.circle_radius_m == pytest.approx(0.0, abs=1e-6) and np.allclose(sol.thrust_N[[0, 2]], 2.4525)


def test_adjacent_failure_matches_3_43_and_is_flagged_infeasible() -> None:
    sol = solve_case((2, 3))
    assert sol.rotor_speed_table_rad_s[:2] == pytest.approx([1067, 218], rel=0.015)  # ±1.5 % ([P3] §5.2)
    assert sol.body_rate_rad_s == pytest.approx([26.0, 0.0, 23.3], abs=0.8)
    assert sol.power_W == pytest.approx(129, rel=0.03)  # 127.0 W against 129 W: unexplained 1.6 % ([P3] §5.2)
    assert 1e3 * sol.circle_radius_m == pytest.approx(9.0, abs=1.0)
    assert sol.thrust_N[0] == pytest.approx(6.90, abs=0.01)
    assert sol.thrust_N[0] > QUAD.thrust_max_N
    assert sol.infeasible_on_platform  # a flag, not an error ([P3] §5.2)


def test_adjacent_failure_has_a_mirror_solution_with_equal_power_spinning_the_other_way() -> None:
    v = Multicopter.from_params(QUAD, (2, 3))
    chosen = solve_hover(v)
    # the default choice is the thesis' |Omega1| > |Omega2|
    assert abs(chosen.rotor_speed_table_rad_s[0]) > abs(chosen.rotor_speed_table_rad_s[1])
    mirror = [
        b
        for b in solve_hover_branches(v)
        if abs(b.power_W - chosen.power_W) < 1e-3 * chosen.power_W
        and abs(b.rotor_speed_table_rad_s[1]) > abs(b.rotor_speed_table_rad_s[0])
    ]
    assert mirror, "no |Omega2| > |Omega1| branch found"
    m = mirror[0]
    assert m.rotor_speed_table_rad_s[:2] == pytest.approx(chosen.rotor_speed_table_rad_s[1::-1], abs=0.1)
    assert m.body_rate_rad_s[2] == pytest.approx(-chosen.body_rate_rad_s[2], abs=1e-3)  # opposite rotation


def test_three_failures_square_solve_matches_3_47_and_is_flagged_infeasible() -> None:
    sol = solve_case((1, 2, 3))
    assert sol.rotor_speed_table_rad_s[0] == pytest.approx(1103, rel=0.01)  # 1102.1
    assert sol.body_rate_rad_s == pytest.approx([28.0, -1.6, 24.5], abs=0.2)  # (3.48)
    assert sol.power_W == pytest.approx(141, rel=0.01)  # 140.8 W
    assert 1e3 * sol.circle_radius_m == pytest.approx(8.0, abs=1.0)
    assert sol.thrust_N[0] == pytest.approx(7.44, abs=0.01)
    assert sol.infeasible_on_platform


def test_the_default_multistart_finds_the_same_solutions_without_thesis_guesses() -> None:
    table = failure_table()  # committed solutions of the default multistart (freshness: test_failsafe_tables)
    for failed, thesis in [((3,), 46.77), ((1, 3), 54.13), ((2, 3), 127.01), ((1, 2, 3), 140.78)]:
        assert table[frozenset(failed)].solution.power_W == pytest.approx(thesis, abs=0.01)
    v = Multicopter.from_params(QUAD, (0,))  # a failure set the thesis does not tabulate: propeller 1
    sol = solve_hover(v, n_random=6)
    assert sol.power_W == pytest.approx(46.77, abs=0.01)  # symmetric to propeller 4
    assert sorted(sol.rotor_speed_table_rad_s[1:]) == pytest.approx([363.6, 583.7, 583.7], abs=0.2)


# -- §6.1 item 6: invariants
# -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("failed", sorted(failure_table(), key=lambda f: (len(f), sorted(f))))
def test_hover_invariants_hold_for_every_failure_set(failed: frozenset[int]) -> None:
    sol = failure_table()[failed].solution
    v, w, n = sol.vehicle, sol.body_rate_rad_s, sol.thrust_direction_B
    assert np.linalg.norm(np.cross(w, n)) < 1e-9 and n[2] > 0 and np.linalg.norm(n) == pytest.approx(1.0)
    # (3.15): Σf = m‖g‖‖ω̄‖/|z_B·ω̄| (or m‖g‖ without rotation)
    expected = QUAD.mass_kg * G * (np.linalg.norm(w) / abs(w[2]) if np.linalg.norm(w) > 0 else 1.0)
    assert sol.total_thrust_N == pytest.approx(expected, rel=1e-8)
    assert np.linalg.norm(v.angular_acceleration(sol.thrust_N[list(v.active)], w)) < 1e-8  # (3.17)
    assert sol.initial_attitude @ n == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)  # C_EB(0) n = up


@pytest.mark.parametrize("failed", [(3,), (2, 3), (1, 2, 3)])
def test_the_circle_radius_3_19_matches_a_simulation_of_3_1_over_one_period(failed: tuple[int, ...]) -> None:
    # Arrange: constant body rate, C(t) = C0 exp([ω̄] t) (3.9); acceleration (3.1)
    sol = failure_table()[frozenset(failed)].solution
    w, c0 = sol.body_rate_rad_s, sol.initial_attitude
    period = sol.period_s
    ts = np.linspace(0.0, period, 4001)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    norm = np.linalg.norm(w)

    def rot(t: float) -> np.ndarray:  # (3.10)
        return np.eye(3) + math.sin(norm * t) / norm * k + (1 - math.cos(norm * t)) / norm**2 * k @ k

    acc = np.array([c0 @ rot(t)[:, 2] for t in ts]) * sol.total_thrust_N / QUAD.mass_kg - np.array([0, 0, G])
    # Act: integrate twice (trapezoid), remove the mean velocity
    dt = ts[1] - ts[0]
    vel = np.vstack([np.zeros(3), np.cumsum((acc[1:] + acc[:-1]) / 2 * dt, axis=0)])
    vel -= vel.mean(axis=0)
    pos = np.vstack([np.zeros(3), np.cumsum((vel[1:] + vel[:-1]) / 2 * dt, axis=0)])
    pos -= pos.mean(axis=0)
    # Assert: zero mean acceleration over one period, a horizontal circle of radius (3.19)
    assert np.abs(acc[:-1].mean(axis=0)) == pytest.approx([0, 0, 0], abs=1e-6)  # one full period
    radius = np.hypot(pos[:, 0], pos[:, 1])
    assert radius.mean() == pytest.approx(sol.circle_radius_m, rel=1e-3)
    assert radius.std() < 1e-3 * sol.circle_radius_m and np.abs(pos[:, 2]).max() < 1e-6
    assert circle_radius_m(w, G) == sol.circle_radius_m


def test_minimal_rotation_maps_n_to_up() -> None:
    for n in ([0.3, -0.2, 0.9], [0, 0, 1], [0.0, 1.0, 1e-3], [0.0, 0.0, -1.0]):
        c = minimal_rotation_to_z(np.array(n))
        assert c @ (np.array(n) / np.linalg.norm(n)) == pytest.approx([0, 0, 1], abs=1e-12)
        assert c @ c.T == pytest.approx(np.eye(3), abs=1e-12) and np.linalg.det(c) == pytest.approx(1.0)


# -- §6.1 item 7: spinners
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "factory, omega, rate, power",
    [(quadspinner, 462, 24.2, 38.9), (trispinner, 498, 26.1, 36.6), (bispinner, 567, 29.7, 36.1)],
)
def test_spinner_hover_solutions(factory, omega: float, rate: float, power: float) -> None:  # noqa: ANN001
    sol = solve_hover(Multicopter.from_params(factory()), n_random=0)
    assert sol.rotor_speed_table_rad_s == pytest.approx([omega] * len(sol.air_speed_rad_s), rel=0.01)
    # r: 24.52 against 24.2 (the quadspinner's torque balance gives 24.5, docs/failsafe.md): 1.5 %
    assert sol.body_rate_rad_s[2] == pytest.approx(rate, rel=0.015)
    assert sol.power_W == pytest.approx(power, rel=0.012)  # trispinner 37.0 against 36.6 W


def test_bispinner_linearisation_3_83_3_84_and_its_single_unstable_mode() -> None:
    model = linearise(solve_hover(Multicopter.from_params(bispinner()), n_random=0))
    a, b = model.A, model.B[:, 0]
    thesis = {(2, 2): 1.6, (2, 3): 54.1, (3, 2): 22.8, (3, 3): -2.0, (4, 4): -1.3}
    for (i, j), value in thesis.items():
        assert a[i, j] == pytest.approx(value, rel=0.10), (i, j)  # entries ±10 % ([P3] §7)
    assert a[0, 1] == pytest.approx(29.7, rel=0.01) and a[1, 0] == pytest.approx(-29.7, rel=0.01)
    assert b[2:4] == pytest.approx([24.9, -103.5], rel=0.01)
    eig = np.linalg.eigvals(a)
    unstable = eig[eig.real > 1e-6]
    assert len(unstable) == 1 and unstable[0].real == pytest.approx(35.2, abs=2.0)  # 33.8


# -- §6.1 item 8: centre-of-mass offsets
# -------------------------------------------------------------------------------


def test_conventional_hover_needs_zero_rear_thrust_at_rho_0_51_m_and_is_impossible_beyond() -> None:
    at = conventional_hover(Multicopter.from_params(hummingbird_with_point_mass(0.51)))
    assert at is not None and at.thrust_N[2] == pytest.approx(0.0, abs=1e-12)  # reversal at ρ > 0.51 m
    assert at.power_W == pytest.approx(58.4, abs=0.1)
    assert conventional_hover(Multicopter.from_params(hummingbird_with_point_mass(0.6))) is None
    before = conventional_hover(Multicopter.from_params(hummingbird_with_point_mass(0.3)))
    assert before is not None and before.power_W == pytest.approx(51.6, abs=0.1)


@pytest.mark.parametrize("rho_m", [0.3, 1.2])
def test_relaxed_hover_power_stays_within_5_percent_of_nominal_with_a_com_offset(rho_m: float) -> None:
    nominal = conventional_hover(Multicopter.from_params(hummingbird().with_changes(mass_kg=0.6)))
    assert nominal is not None and nominal.power_W == pytest.approx(48.4, abs=0.05)
    params = hummingbird_with_point_mass(rho_m)
    assert params.rotor_positions_m[0][0] == pytest.approx(0.17 - rho_m / 6)  # CoM at ρ/6
    relaxed = solve_hover_branches(Multicopter.from_params(params), n_random=4)[0]
    assert relaxed.power_W <= 1.05 * nominal.power_W  # [P3] §6
    assert relaxed.power_W == pytest.approx({0.3: 49.75, 1.2: 48.47}[rho_m], abs=0.05)
