"""Rigid-body physics against closed forms and the thesis numbers ([P3] §2, [P3] §5.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.airframes import load_airframe
from sitl.constants import GRAVITY_M_S2
from sitl.physics import ContactState, Quadrotor, RigidBodyState

DT = 1e-3


def _state(pos=(0.0, 0.0, 10.0), vel=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0), omega=(0.0, 0.0, 0.0),
           rotors=(0.0, 0.0, 0.0, 0.0)) -> RigidBodyState:
    return RigidBodyState(np.array(pos, float), np.array(vel, float), np.array(quat, float), np.array(omega, float),
                          np.array(rotors, float))


def _quat_from_two_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit quaternion of the minimal rotation taking unit vector a to unit vector b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    w = 1.0 + float(a @ b)
    q = np.array([w, *axis])
    return q / np.linalg.norm(q)


def test_p3_hover_rotor_speed_and_power_match_the_thesis():
    af = load_airframe("p3")
    omega = af.hover_omega_rad_s()
    # [P3] §5.2: 437.4 rad/s (thesis 438 ± 1), 36.8–36.9 W
    assert omega == pytest.approx(437.4, abs=0.1)
    assert abs(omega - 438.0) <= 1.0
    quad = Quadrotor(af, _state(pos=(0, 0, 2.0), rotors=af.rotor_spin * omega))
    quad.set_rotor_commands([omega] * 4)
    assert 36.8 <= quad.mechanical_power_W() <= 36.9
    for _ in range(2000):
        quad.step(DT)
    st = quad.state
    # equilibrium: nothing moves in 2 s
    assert np.linalg.norm(st.position_m - [0, 0, 2.0]) < 1e-9
    assert np.linalg.norm(st.omega_rad_s) < 1e-12
    assert np.linalg.norm(quad.acceleration_m_s2) < 1e-9
    assert quad.specific_force_body() == pytest.approx((0.0, 0.0, GRAVITY_M_S2), abs=1e-9)


def test_opposing_failure_hover_solution_is_an_equilibrium_of_the_air_relative_rotor_model():
    # props 2 & 4 removed; [P3] §5.2: body-relative |Ω| = 643.1 rad/s, r = 24.52 rad/s, air-relative s = 618.5.
    # Only thrust on the air-relative speed s = Ω + r balances gravity and the yaw drag ([P3] §2.1).
    af = load_airframe("p3")
    omega_body = 643.1
    r = 24.52
    quad = Quadrotor(af, _state(pos=(0, 0, 2.0), omega=(0, 0, r), rotors=(-omega_body, 0.0, -omega_body, 0.0)))
    quad.remove_propeller(1)
    quad.remove_propeller(3)
    quad.set_rotor_commands([omega_body, 0.0, omega_body, 0.0])
    assert sum(quad.thrusts_N()) == pytest.approx(af.mass_kg * GRAVITY_M_S2, rel=2e-4)
    assert quad.mechanical_power_W() == pytest.approx(54.1, abs=0.1)
    for _ in range(1000):
        quad.step(DT)
    st = quad.state
    assert st.omega_rad_s[2] == pytest.approx(r, abs=0.01)
    assert abs(st.position_m[2] - 2.0) < 0.01
    assert np.linalg.norm(st.position_m[:2]) < 1e-6


def test_single_failure_relaxed_hover_stays_bounded_for_one_period_in_open_loop():
    # prop 4 removed; [P3] §5.2 reproduction: Ω = (583.7, 363.6, 583.7, 0), ω = (0.16, 4.28, 19.40), n ∥ ω
    af = load_airframe("p3")
    omega_b = np.array([0.16, 4.28, 19.40])
    n_b = omega_b / np.linalg.norm(omega_b)
    q0 = _quat_from_two_vectors(n_b, np.array([0.0, 0.0, 1.0]))  # C_EB(0) n = up
    speeds = np.array([583.7, 363.6, 583.7, 0.0])

    def make(omega):
        quad = Quadrotor(af, _state(pos=(0, 0, 2.0), quat=q0, omega=omega, rotors=af.rotor_spin * speeds))
        quad.remove_propeller(3)
        quad.set_rotor_commands(speeds)
        return quad

    # Newton on the body rate so that (3.17) (zero angular acceleration) holds exactly for the table's speeds
    for _ in range(4):
        f0 = make(omega_b).state_derivative()[10:13]
        jac = np.column_stack([(make(omega_b + 1e-6 * e).state_derivative()[10:13] - f0) / 1e-6 for e in np.eye(3)])
        omega_b = omega_b - np.linalg.solve(jac, f0)
    assert omega_b == pytest.approx([0.16, 4.28, 19.40], abs=0.02)  # ω̄ of [P3] §5.2, reproduced
    n_b = omega_b / np.linalg.norm(omega_b)
    q0 = _quat_from_two_vectors(n_b, np.array([0.0, 0.0, 1.0]))
    quad = make(omega_b)
    # Start on the hover circle (3.19): the horizontal thrust rotates at |ω| about the vertical, so the velocity
    # that keeps the mean velocity zero is v0 = −(e_z × a0)/|ω|.
    a0 = quad.state_derivative()[3:6]
    v0 = -np.cross([0.0, 0.0, 1.0], [a0[0], a0[1], 0.0]) / np.linalg.norm(omega_b)
    st0 = quad.state
    quad.reset(RigidBodyState(st0.position_m, v0, st0.quat_wxyz, st0.omega_rad_s, st0.rotor_omega_rad_s))
    radius = np.hypot(a0[0], a0[1]) / np.linalg.norm(omega_b) ** 2
    assert radius == pytest.approx(0.0055, abs=0.001)  # r̄_hvr = 5.5 mm ([P3] §5.2)
    assert sum(quad.thrusts_N()) == pytest.approx(5.02, abs=0.01)  # Σf = 5.02 N > mg ([P3] §5.2)
    assert quad.mechanical_power_W() == pytest.approx(46.8, abs=0.2)
    period = 2 * math.pi / np.linalg.norm(omega_b)
    positions = []
    for _ in range(round(period / DT)):
        quad.step(DT)
        positions.append(quad.state.position_m)
    st = quad.state
    drift = np.max(np.linalg.norm(np.array(positions) - [0, 0, 2.0], axis=1))
    # on the circle the distance from the start stays below its diameter; the table's rounded speeds leave a
    # small vertical imbalance on top
    assert drift < 2 * radius + 0.003
    assert np.linalg.norm(st.omega_rad_s - omega_b) < 1e-3 * np.linalg.norm(omega_b)
    # the average thrust direction stays up: after one period the attitude is back (rotation about n)
    n_world = st.rotation_matrix() @ n_b
    assert n_world[2] > math.cos(math.radians(3.0))


def test_free_fall_follows_the_closed_form_and_the_accelerometer_reads_zero():
    af = load_airframe("p6")
    quad = Quadrotor(af, _state(pos=(0, 0, 10.0), vel=(1.0, -0.5, 0.0)))
    for _ in range(1000):
        quad.step(DT)
    st = quad.state
    assert st.position_m == pytest.approx([1.0, -0.5, 10.0 - 0.5 * GRAVITY_M_S2], abs=1e-9)
    assert st.velocity_m_s == pytest.approx([1.0, -0.5, -GRAVITY_M_S2], abs=1e-9)
    assert quad.specific_force_body() == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_impact_speed_of_a_drop_matches_sqrt_2gh_and_is_a_crash():
    af = load_airframe("p3")
    h = 2.0
    quad = Quadrotor(af, _state(pos=(0, 0, h)))
    while quad.contact is ContactState.AIRBORNE:
        quad.step(DT)
    assert quad.contact is ContactState.CRASHED
    assert quad.impact_speed_m_s == pytest.approx(math.sqrt(2 * GRAVITY_M_S2 * h), abs=GRAVITY_M_S2 * DT)
    assert quad.state.position_m[2] == 0.0


def test_rotational_energy_and_momentum_are_conserved_without_drag_and_dissipated_with_it():
    # Stopped propellers still see the air-relative speed s = r and so act like drag ((3.4)/(3.5)); take their
    # torque coefficient and the body drag out to get a conservative system.
    af = load_airframe("p3").with_changes(rot_drag_N_m_s2=np.zeros(3), kappa_tau_N_m_s2=0.0)
    omega0 = np.array([3.0, -2.0, 20.0])
    J = af.inertia_kg_m2 + np.diag([0, 0, 4 * af.rotor_inertia_zz_kg_m2])
    quad = Quadrotor(af, _state(omega=omega0), integrator="rk4")
    e0 = 0.5 * omega0 @ J @ omega0
    L0 = quad.state.rotation_matrix() @ (J @ omega0)
    for _ in range(1000):
        quad.step(DT)
    st = quad.state
    w = st.omega_rad_s
    assert 0.5 * w @ J @ w == pytest.approx(e0, rel=1e-7)
    assert st.rotation_matrix() @ (J @ w) == pytest.approx(L0, rel=1e-6, abs=1e-9)
    # potential + kinetic energy of the centre of mass in free fall
    m = af.mass_kg
    e_trans = m * GRAVITY_M_S2 * st.position_m[2] + 0.5 * m * st.velocity_m_s @ st.velocity_m_s
    assert e_trans == pytest.approx(m * GRAVITY_M_S2 * 10.0, rel=1e-9)

    # with drag (3.8): the energy lost equals the integral of the drag power ‖ω‖ ωᵀ K_d ω
    af_d = load_airframe("p3").with_changes(kappa_tau_N_m_s2=0.0)
    Kd = np.diag(af_d.rot_drag_N_m_s2)
    quad = Quadrotor(af_d, _state(omega=omega0), integrator="rk4")
    e = [0.5 * omega0 @ J @ omega0]
    p = [np.linalg.norm(omega0) * omega0 @ Kd @ omega0]
    for _ in range(1000):
        quad.step(DT)
        w = quad.state.omega_rad_s
        e.append(0.5 * w @ J @ w)
        p.append(np.linalg.norm(w) * w @ Kd @ w)
    dissipated = np.trapezoid(p, dx=DT)
    assert e[0] - e[-1] == pytest.approx(dissipated, rel=1e-4)
    assert e[-1] < e[0]


def test_motor_lag_is_first_order_with_15_ms():
    af = load_airframe("p3")
    quad = Quadrotor(af, _state(rotors=af.rotor_spin * 400.0))
    quad.set_rotor_commands([500.0] * 4)
    speeds = []
    for _ in range(100):
        quad.step(DT)
        speeds.append(quad.rotor_speeds()[0])
    tau = af.tau_motor_s
    assert tau == 0.015
    expected = [500.0 - 100.0 * math.exp(-(k + 1) * DT / tau) for k in range(100)]
    assert speeds == pytest.approx(expected, abs=1e-9)  # the lag is integrated in closed form
    assert speeds[14] == pytest.approx(400 + 100 * (1 - math.exp(-1)), abs=0.01)


def test_commands_beyond_the_thrust_range_saturate():
    af = load_airframe("p3")
    quad = Quadrotor(af, _state())
    quad.set_rotor_commands([5000.0, 1.0, float("nan"), -3.0])
    for _ in range(300):
        quad.step(DT)
    speeds = quad.rotor_speeds()
    assert speeds[0] == pytest.approx(af.omega_max_rad_s, rel=1e-6)
    assert af.kappa_f_N_s2 * af.omega_max_rad_s**2 == pytest.approx(3.8)
    assert speeds[1] == pytest.approx(af.omega_min_rad_s, rel=1e-6)  # a running motor idles at 0.2 N
    assert speeds[2] == 0.0 and speeds[3] == 0.0  # NaN and negative commands stop the motor


def test_resting_vehicle_does_not_sink_and_lifts_off_only_above_its_weight():
    af = load_airframe("p6")
    quad = Quadrotor(af, _state(pos=(0, 0, 0)))
    assert quad.contact is ContactState.RESTING
    w_hover = af.hover_omega_rad_s()
    quad.set_rotor_commands([0.98 * w_hover] * 4)
    for _ in range(3000):
        quad.step(DT)
    assert quad.contact is ContactState.RESTING
    assert quad.state.position_m[2] == 0.0
    assert quad.specific_force_body() == pytest.approx((0.0, 0.0, GRAVITY_M_S2))
    quad.set_rotor_commands([1.05 * w_hover] * 4)
    for _ in range(500):
        quad.step(DT)
    assert quad.contact is ContactState.AIRBORNE
    assert quad.state.position_m[2] > 0.01


def test_gentle_touchdown_is_a_landing_with_its_impact_speed():
    af = load_airframe("p3")  # no aerodynamic drag: hover thrust keeps the descent speed constant
    w = af.hover_omega_rad_s()
    quad = Quadrotor(af, _state(pos=(0, 0, 0.05), vel=(0, 0, -0.5), rotors=af.rotor_spin * w))
    quad.set_rotor_commands([w] * 4)
    while quad.contact is ContactState.AIRBORNE:
        quad.step(DT)
    assert quad.contact is ContactState.RESTING
    assert quad.impact_speed_m_s == pytest.approx(0.5, abs=0.01)


def test_a_lost_propeller_gives_no_thrust_but_its_motor_keeps_turning_unloaded():
    af = load_airframe("p3")
    w = af.hover_omega_rad_s()
    quad = Quadrotor(af, _state(rotors=af.rotor_spin * w))
    quad.set_rotor_commands([w] * 4)
    before = quad.motor_currents_A()
    quad.remove_propeller(3)
    quad.step(DT)
    assert quad.thrusts_N()[3] == 0.0
    assert quad.rotor_speeds()[3] == pytest.approx(w)
    after = quad.motor_currents_A()
    assert after[3] == pytest.approx(af.esc_idle_current_A)
    assert after[3] < 0.2 * before[3]
    quad.fail_motor(2)
    for _ in range(200):
        quad.step(DT)
    assert quad.rotor_speeds()[2] < 1e-3 * w  # a failed motor spins down with the motor lag


def test_yaw_rate_changes_thrust_through_the_air_relative_speed():
    af = load_airframe("p3")
    w = 500.0
    still = Quadrotor(af, _state(rotors=af.rotor_spin * w))
    spinning = Quadrotor(af, _state(omega=(0, 0, 20.0), rotors=af.rotor_spin * w))
    f_still, f_spin = still.thrusts_N(), spinning.thrusts_N()
    kf = af.kappa_f_N_s2
    # rotors 1 and 3 turn negative (s = −500 + 20), rotors 2 and 4 positive (s = 500 + 20)
    assert f_spin == pytest.approx([kf * 480**2, kf * 520**2, kf * 480**2, kf * 520**2])
    assert f_still == pytest.approx([kf * w**2] * 4)


def test_p6_aerodynamic_drag_opposes_the_body_velocity_with_the_thesis_gain():
    af = load_airframe("p6")
    w = af.hover_omega_rad_s()
    quad = Quadrotor(af, _state(vel=(1.0, 0.0, 0.0), rotors=af.rotor_spin * w))
    quad.set_rotor_commands([w] * 4)
    quad.step(1e-4)
    # (6.5): a_x = κ⊥ θ̇Σ v_x / m with θ̇Σ = 4 ω_hover; [P6] §2.2: ≈ −0.364 s⁻¹
    gain = af.k_aero_N_s_m[0] * 4 * w / af.mass_kg
    assert gain == pytest.approx(-0.364, abs=0.002)
    assert quad.acceleration_m_s2[0] == pytest.approx(gain * 1.0, rel=1e-3)
    assert quad.specific_force_body()[0] == pytest.approx(gain, rel=1e-3)


def test_midpoint_integrator_at_1_khz_stays_accurate_while_spinning_at_25_rad_s():
    # opposing-failure relaxed hover with a small disturbance, 1 s: rk2 at 1 kHz vs rk4 at 10 kHz
    af = load_airframe("p3")
    start = _state(pos=(0, 0, 2.0), omega=(0.5, -0.3, 24.52), rotors=(-643.1, 0.0, -643.1, 0.0))
    runs = {}
    for name, integ, dt in (("coarse", "rk2", 1e-3), ("fine", "rk4", 1e-4)):
        quad = Quadrotor(af, start, integrator=integ)
        quad.remove_propeller(1)
        quad.remove_propeller(3)
        quad.set_rotor_commands([643.1, 0.0, 643.1, 0.0])
        for _ in range(round(1.0 / dt)):
            quad.step(dt)
        runs[name] = quad.state
    c, f = runs["coarse"], runs["fine"]
    dq = abs(float(c.quat_wxyz @ f.quat_wxyz))
    angle = 2 * math.acos(min(1.0, dq))
    assert angle < 2e-5
    assert np.linalg.norm(c.position_m - f.position_m) < 1e-5
    assert np.linalg.norm(c.omega_rad_s - f.omega_rad_s) < 5e-4  # 2e-5 of the spin rate


def test_bad_airframe_values_are_rejected_clearly():
    af = load_airframe("p3")
    with pytest.raises(ValueError, match="positive definite"):
        af.with_changes(inertia_kg_m2=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="rotor_spin"):
        af.with_changes(rotor_spin=np.array([1.0, 1.0, 1.0]))
