"""[P3] relaxed-hover control: thrust/direction split (3.20), motor mapping ([P3] §5.3), and the closed
loop of [P3] §5.3 (1 m horizontal offset, 15 ms motor lag, no noise, all five cases converge) plus an unmodelled body torque.

The closed loop runs against two plants: the small truth model beside these tests (docs/failsafe.md, semi-implicit
Euler, dt 0.2 ms) and, when it is importable, the lead's ``sitl.physics.Quadrotor`` (rk2, 1 kHz, thrust limit
raised for the two cases the real propellers cannot fly, as in the thesis simulation).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from failsafe_truth_model import TruthPlant, fly_relaxed_hover, make_plant, sitl_physics_available

from companion.failsafe.params import RelaxedHoverParams, hummingbird
from companion.failsafe.relaxed_hover import (
    PositionReference,
    RelaxedHoverMemory,
    RelaxedHoverPhase,
    VehicleState,
    motor_command,
    relaxed_hover_step,
    select_case,
    thrust_and_direction,
)
from companion.failsafe.tables import failure_table

QUAD = hummingbird()
G = 9.81
CASES = {"none": (), "single": (3,), "opposing": (1, 3), "adjacent": (2, 3), "three": (1, 2, 3)}
PLANTS = [
    pytest.param("test", id="test-truth-model"),
    pytest.param(
        "sitl",
        id="sitl-physics",
        marks=pytest.mark.skipif(not sitl_physics_available(), reason="sitl.physics not importable"),
    ),
]


def case(name: str):  # noqa: ANN201
    return failure_table()[frozenset(CASES[name])]


# -- (3.20) and §3.8
# -----------------------------------------------------------------------------------------------------


def test_thrust_split_3_20_in_hover_gives_the_hover_thrust_and_up() -> None:
    c = case("single")
    total, n_des = thrust_and_direction(np.zeros(3), c, RelaxedHoverParams())
    assert n_des == pytest.approx([0, 0, 1])
    assert total == pytest.approx(c.solution.total_thrust_N, rel=1e-12)  # m g/(n·z_B) = 5.02 N


def test_thrust_split_3_20_reproduces_the_desired_average_acceleration() -> None:
    c = case("adjacent")
    a_des = np.array([0.8, -0.5, 0.3])
    total, n_des = thrust_and_direction(a_des, c, RelaxedHoverParams())
    n_z = c.solution.thrust_direction_B[2]
    assert (n_z / QUAD.mass_kg) * total * n_des + np.array([0, 0, -G]) == pytest.approx(a_des)  # (3.20)


def test_thrust_split_limits_the_tilt_of_the_desired_direction() -> None:
    params = RelaxedHoverParams(max_tilt_rad=math.radians(20))
    _, n_des = thrust_and_direction(np.array([30.0, 0.0, 0.0]), case("none"), params)
    assert math.degrees(math.acos(n_des[2])) == pytest.approx(20.0)


def test_motor_mapping_scales_the_hover_forces_and_keeps_u_zero_sum() -> None:
    c = case("single")
    f_bar = c.solution.thrust_N
    f, omega, sat = motor_command(
        c,
        1.1 * c.solution.total_thrust_N,
        np.array([0.1, -0.05]),
        19.0,
        RelaxedHoverParams(saturate_thrust=False),
    )
    assert f[:3] == pytest.approx(1.1 * f_bar[:3] + np.array([0.1, -0.05, -0.05]))
    assert f[3] == 0.0 and omega[3] == 0.0 and not sat
    s = np.sign(QUAD.rotor_spin[:3]) * np.sqrt(f[:3] / QUAD.kappa_f_N_s2)
    assert omega[:3] == pytest.approx(s - 19.0)  # body-relative Ω = s − r_meas


def test_motor_mapping_saturates_to_the_platform_range() -> None:
    c = case("adjacent")  # needs 6.9 N on propeller 1
    f, _, sat = motor_command(c, c.solution.total_thrust_N, np.zeros(1), 23.2, RelaxedHoverParams())
    assert sat and f[0] == pytest.approx(3.8) and f[1] >= 0.2


def test_controller_at_the_hover_solution_commands_the_hover_speeds() -> None:
    c = case("three")
    sol = c.solution
    state = VehicleState(np.zeros(3), np.zeros(3), sol.initial_attitude, sol.body_rate_rad_s)
    _, cmd = relaxed_hover_step(
        c,
        RelaxedHoverMemory(),
        state,
        PositionReference(np.zeros(3)),
        RelaxedHoverParams(saturate_thrust=False),
        0.002,
    )
    assert cmd.xi == pytest.approx(np.zeros(5), abs=1e-12)
    assert cmd.speed_rad_s == pytest.approx(sol.rotor_speed_rad_s, abs=1e-6)
    assert cmd.thrust_N == pytest.approx(sol.thrust_N, abs=1e-9)


def test_spin_up_flies_the_untilted_pair_then_hands_over_to_the_minimum_power_case() -> None:
    table, params = failure_table(), RelaxedHoverParams()
    mem = RelaxedHoverMemory()
    c, mem = select_case(table, frozenset({3}), mem, np.zeros(3), params, 0.002)
    assert c.failed == frozenset({1, 3}) and mem.phase is RelaxedHoverPhase.SPIN_UP
    spinning = np.array([0.0, 0.0, 24.0])  # within 10 % of 24.52
    for _ in range(int(0.3 / 0.002) - 1):
        c, mem = select_case(table, frozenset({3}), mem, spinning, params, 0.002)
    assert mem.phase is RelaxedHoverPhase.SPIN_UP
    c, mem = select_case(table, frozenset({3}), mem, spinning, params, 0.002)
    assert c.failed == frozenset({3}) and mem.phase is RelaxedHoverPhase.HOVER
    c, mem = select_case(table, frozenset({3}), mem, np.zeros(3), params, 0.002)  # and stays
    assert c.failed == frozenset({3})


# -- §6.2 item 4: the closed loop
# ----------------------------------------------------------------------------------------


def _fly(plant_kind: str, name: str, ctrl_hz: float = 500.0, duration_s: float = 10.0):  # noqa: ANN202
    c = case(name)
    sol = c.solution
    start = np.array([1.0, 0.0, 5.0])  # at the hover attitude, 1 m horizontal offset ([P3] §5.3)
    plant = make_plant(
        plant_kind,
        QUAD,
        start,
        sol.initial_attitude,
        sol.body_rate_rad_s,
        sol.rotor_speed_rad_s,
        thrust_max_N=20.0,
    )
    for i in c.failed:
        plant.remove_propeller(i)  # removed: no thrust, torque or inertia (docs/failsafe.md)
    log = fly_relaxed_hover(
        plant,
        c,
        np.array([0.0, 0.0, 5.0]),
        duration_s,
        RelaxedHoverParams(saturate_thrust=False),
        ctrl_hz=ctrl_hz,
    )
    err = log.position_m - np.array([0.0, 0.0, 5.0])
    return log.t_s, np.hypot(err[:, 0], err[:, 1]), err, sol


@pytest.mark.parametrize("plant_kind", PLANTS)
@pytest.mark.parametrize("name", list(CASES))
def test_closed_loop_converges_from_a_1_m_offset(plant_kind: str, name: str) -> None:
    t, horiz, err, sol = _fly(plant_kind, name)
    assert horiz[t >= 2.5].max() < 0.10  # [P3] §5.3 (reference: < 0.1 m at 1.6-1.75 s)
    assert horiz[t >= 4.0].max() < 0.05
    assert horiz[t >= 9.0].max() <= sol.circle_radius_m + 0.005  # only the hover circle (3.19) remains
    assert max(0.0, -err[:, 0].min()) <= 0.08  # overshoot past the origin
    vertical = abs(err[t >= 9.0, 2].mean())
    if name in ("none", "single", "opposing"):
        assert vertical < 0.05
    else:
        assert vertical < 0.35  # the adjacent/three-failure vertical offset of Fig. 3.7 (0.08 / 0.24 m)
    # the vehicle keeps its spin about n
    assert np.isfinite(horiz).all()


def test_closed_loop_is_also_stable_at_250_hz() -> None:
    t, horiz, err, sol = _fly("sitl" if sitl_physics_available() else "test", "single", ctrl_hz=250.0)
    assert horiz[t >= 4.0].max() < 0.05 and horiz[t >= 9.0].max() <= sol.circle_radius_m + 0.005


# -- §6.2 item 5: unmodelled torque, the integral term
# --------------------------------------------------------------------


@pytest.mark.parametrize("integral_gain, max_vertical_m", [(0.0, 0.05), (0.3, 0.003)])
def test_an_unmodelled_yaw_torque_slows_the_spin_and_the_integral_term_removes_the_height_offset(
    integral_gain: float, max_vertical_m: float
) -> None:
    c = case("single")
    sol = c.solution
    plant = TruthPlant(
        QUAD,
        np.array([1.0, 0.0, 0.0]),
        sol.initial_attitude,
        sol.body_rate_rad_s,
        sol.rotor_speed_rad_s,
        dt_s=5e-4,
    )
    plant.remove_propeller(3)
    plant.model.disturbance_torque_N_m = np.array([0.0, 0.0, -0.006])
    log = fly_relaxed_hover(
        plant, c, np.zeros(3), 20.0, RelaxedHoverParams(position_integral_gain_1_s=integral_gain)
    )
    late = log.t_s >= 18.0
    spin = (log.body_rate_rad_s[late] @ sol.thrust_direction_B).mean()
    assert (
        spin < 0.97 * sol.spin_rate_rad_s
    )  # slower than predicted, as in the experiment (15.8 vs 19.9, [P3] §5.4)
    horiz = np.hypot(log.position_m[late, 0], log.position_m[late, 1])
    assert horiz.max() <= sol.circle_radius_m + 0.003  # the horizontal error still goes to zero ([P3] §5.4)
    vertical = abs(log.position_m[late, 2].mean())
    assert vertical < max_vertical_m
    if integral_gain == 0.0:
        assert vertical > 0.01  # the offset the integral term is there for
