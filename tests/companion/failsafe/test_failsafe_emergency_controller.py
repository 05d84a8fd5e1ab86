"""[P4] emergency controller ([P4] §4): the poles of (4.27), ideal braking, (4.30), 60° limit, the
roll sign flip, crash-landing collective, calibration (4.31), and the closed loop with a gyro bias."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.failsafe.emergency_controller import (
    braking_closed_loop_poles,
    calibrate_thrust_factors,
    emergency_command,
)
from companion.failsafe.lateral_estimator import (
    LateralEstimate,
    LateralEstimator,
    OffboardUpdate,
    rate_loop_accel,
    steady_rate_error,
)
from companion.failsafe.params import EmergencyParams, LateralEstimatorParams

G = 9.81
P = EmergencyParams()


def est(pitch: float = 0.0, roll: float = 0.0, vx: float = 0.0, vy: float = 0.0) -> LateralEstimate:
    return LateralEstimate(
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=0.0,
        roll_rate_rad_s=0.0,
        pitch_rate_rad_s=0.0,
        velocity_x_m_s=vx,
        velocity_y_m_s=vy,
        height_m=2.0,
        steps_since_update=0,
    )


# -- item 3: the poles of (4.27)
# --------------------------------------------------------------------------------------


def test_closed_loop_poles_of_4_27() -> None:
    poles = sorted(braking_closed_loop_poles(P), key=lambda z: z.real)
    assert poles[0].real == pytest.approx(-97.2, abs=0.05) and abs(poles[0].imag) < 1e-9
    assert poles[1].real == pytest.approx(-1.42, abs=0.005) and abs(poles[1].imag) == pytest.approx(
        1.45, abs=0.005
    )
    # the ideal second-order pair of (4.25) and the k_q ≥ 10|ζω_n| rule ([P4] §4.2)
    ideal = -P.zeta * P.omega_n_rad_s + 1j * P.omega_n_rad_s * math.sqrt(1 - P.zeta**2)
    assert (ideal.real, ideal.imag) == pytest.approx((-1.40, 1.43), abs=0.005)
    assert P.second_order_valid and not EmergencyParams(k_q_1_s=10.0).second_order_valid


def test_the_braking_law_is_4_24() -> None:
    cmd = emergency_command(est(pitch=0.05, vx=1.2), P)
    assert cmd.body_rate_rad_s[1] == pytest.approx(-2 * 0.7 * 2.0 * 0.05 - 4.0 / G * 1.2)
    assert cmd.body_rate_rad_s[2] == 0.0  # hold yaw


# -- item 4: ideal braking
# ---------------------------------------------------------------------------------------------


def _brake(v0: float, linear: bool = True, duration_s: float = 2.0, dt: float = 1.25e-3):  # noqa: ANN202
    """Perfect estimate, no drag; truth: v̇ = g θ (linear) or c sin θ, θ̇ = q, q̇ = k_q (q_c − q) (4.26)."""
    v, th, q, x, peak, vs = v0, 0.0, 0.0, 0.0, 0.0, []
    for _ in range(int(round(duration_s / dt))):
        cmd = emergency_command(est(pitch=th, vx=v), P)
        acc = G * th if linear else cmd.collective_m_s2 * math.sin(th)
        q += dt * P.k_q_1_s * (cmd.body_rate_rad_s[1] - q)
        th += dt * q
        v += dt * acc
        x += dt * v
        peak = max(peak, abs(th))
        vs.append(v)
    return v, peak, x, np.array(vs)


def test_ideal_braking_stops_within_2_s() -> None:
    v, peak, x, _ = _brake(1.0)
    assert v == pytest.approx(-0.042, abs=0.001)  # v(2 s) = −0.042 v0 (overshoot, sign opposite to v0)
    assert math.degrees(peak) == pytest.approx(5.4, abs=0.05)  # per m/s of v0
    assert x == pytest.approx(0.74, abs=0.005)  # distance in 2 s


@pytest.mark.parametrize("v0", [2.0, 4.0])
def test_ideal_braking_scales_linearly_and_stays_close_with_the_nonlinear_model(v0: float) -> None:
    v_lin, peak_lin, x_lin, _ = _brake(v0)
    assert v_lin == pytest.approx(-0.042 * v0, abs=0.001 * v0)
    assert x_lin == pytest.approx(0.74 * v0, abs=0.005 * v0)
    v_nl, peak_nl, _, _ = _brake(
        v0, linear=False
    )  # with (4.30) the vertical balance holds and sin θ c = g tan θ
    assert abs(v_nl) < 0.1 * v0 and peak_nl == pytest.approx(peak_lin, rel=0.1)


# -- item 5: (4.30)
# ------------------------------------------------------------------------------------------------------


def test_thrust_4_30_compensates_the_tilt_and_is_never_below_g() -> None:
    assert emergency_command(est(), P).collective_m_s2 == pytest.approx(G)
    c = emergency_command(est(pitch=math.radians(10), roll=math.radians(-10)), P).collective_m_s2
    assert c == pytest.approx(G / math.cos(math.radians(10)) ** 2)
    assert c * math.cos(math.radians(10)) ** 2 - G == pytest.approx(0.0)  # zero vertical acceleration


def test_angle_noise_makes_the_vehicle_climb() -> None:
    # Truth level, the estimate noisy (zero mean): c = g/(cos θ̂ cos φ̂) ≥ g, so the mean vertical
    # acceleration > 0
    rng = np.random.default_rng(4)
    sigma = math.radians(2.0)
    acc = [
        emergency_command(
            est(pitch=sigma * rng.standard_normal(), roll=sigma * rng.standard_normal()), P
        ).collective_m_s2
        - G
        for _ in range(4000)
    ]
    assert min(acc) >= 0.0
    assert np.mean(acc) == pytest.approx(G * sigma**2, rel=0.1)  # E[1/cos] − 1 ≈ σ²/2 per axis


def test_crash_landing_collective_descends_at_1_m_s2() -> None:
    tilt = math.radians(8)
    cmd = emergency_command(est(pitch=tilt), P, descend=True)
    assert cmd.collective_m_s2 * math.cos(tilt) - G == pytest.approx(
        -1.0
    )  # c = g − 1 m/s² ([P4] §4.3), compensated
    plain = emergency_command(est(pitch=tilt), EmergencyParams(tilt_compensate_descent=False), descend=True)
    assert plain.collective_m_s2 == pytest.approx(G - 1.0)


def test_the_desired_angle_is_limited_to_60_degrees() -> None:
    cmd = emergency_command(est(vx=50.0, vy=-50.0), P)
    assert math.degrees(cmd.pitch_des_rad) == pytest.approx(-60.0)
    assert math.degrees(cmd.roll_des_rad) == pytest.approx(-60.0)
    assert cmd.body_rate_rad_s[1] == pytest.approx(-2 * 0.7 * 2.0 * math.radians(60.0))
    small = emergency_command(est(vx=1.0), P)
    assert math.degrees(small.pitch_des_rad) == pytest.approx(
        -math.degrees(2.0 / (2 * 0.7 * G))
    )  # −8.3°/(m/s)


def test_the_roll_axis_has_the_sign_flip() -> None:
    # v̇_y = −g φ: moving left (+y) needs positive roll to brake
    cmd = emergency_command(est(vy=1.0), P)
    assert cmd.roll_des_rad > 0 and cmd.body_rate_rad_s[0] > 0
    assert cmd.body_rate_rad_s[0] == pytest.approx(-2 * 0.7 * 2.0 * 0.0 + 4.0 / G * 1.0)
    v, phi, p = 1.0, 0.0, 0.0
    for _ in range(1600):  # brakes to ≈ 0 like the pitch axis
        c = emergency_command(est(roll=phi, vy=v), P)
        p += 1.25e-3 * P.k_q_1_s * (c.body_rate_rad_s[0] - p)
        phi += 1.25e-3 * p
        v += 1.25e-3 * (-G * phi)
    assert v == pytest.approx(-0.042, abs=0.001)


# -- item 6: calibration (4.31)
# ----------------------------------------------------------------------------------------


def test_calibration_recovers_injected_thrust_factors() -> None:
    rng = np.random.default_rng(7)
    gamma = rng.uniform(0.95, 1.05, 4)
    m, l, kappa = 0.5, 0.17, 1.1e-7 / 6.41e-6
    true_forces = np.full(4, m * G / 4)  # stationary hover: zero moments, thrust = weight
    commanded = true_forces / gamma  # the controller had to command these
    got = calibrate_thrust_factors(commanded, l, kappa, m, G)
    assert got == pytest.approx(gamma, abs=1e-6)


def test_calibration_rejects_a_bad_shape() -> None:
    with pytest.raises(ValueError, match="shape"):
        calibrate_thrust_factors(np.ones(3), 0.17, 0.017, 0.5, G)


# -- estimator + controller in the loop: the predicted drift of a gyro bias
# --------------------------------------------


def test_a_gyro_bias_in_the_loop_drifts_the_true_vehicle_as_predicted() -> None:
    # Truth (pitch axis): hover; the gyro reads q + b. The controller holds θ̂ ≈ 0, so the true θ ≈ −e_q t and
    # the
    # true speed ≈ −½ g e_q t² ([P4] §4.2), e_q the steady rate-estimate error: with the rate-loop model in
    # (4.17)
    # the prediction rejects part of the bias, e_q = 0.47 b here (steady_rate_error).
    b, dt = 0.01, 1.25e-3
    params = LateralEstimatorParams(dt_s=dt)
    e_q = steady_rate_error(b, params, P.k_q_1_s)
    assert e_q == pytest.approx(0.4706 * b, rel=1e-3)
    estimator = LateralEstimator(params)
    estimator.reset(OffboardUpdate(0.0, 0.0, 0.0, 0.0, 0.0, 2.0), rates_rad_s=np.array([0.0, b]))
    th, q, v = 0.0, 0.0, 0.0
    cmd = emergency_command(estimator.estimate, P)
    for _ in range(1600):
        e = estimator.estimate
        cmd = emergency_command(e, P)
        model = rate_loop_accel(
            np.array(cmd.body_rate_rad_s[:2]), np.array([e.roll_rate_rad_s, e.pitch_rate_rad_s]), P.k_q_1_s
        )
        estimator.propagate(np.array([0.0, q + b, 0.0]), model, cmd.collective_m_s2)
        v += dt * cmd.collective_m_s2 * math.sin(th)
        q += (
            dt * P.k_q_1_s * (cmd.body_rate_rad_s[1] - q)
        )  # the flight controller's rate loop on the true rate
        th += dt * q
    assert th == pytest.approx(-e_q * 2.0, rel=0.05)
    # −0.092 m/s predicted; the controller's own transient on v̂ takes ~12 % of it
    assert v == pytest.approx(-0.5 * G * e_q * 2.0**2, rel=0.15)
    assert abs(v) < 0.6 * 0.5 * G * b * 2.0**2  # clearly below the full-bias drift of the open-loop estimator
    assert abs(estimator.estimate.velocity_x_m_s) < 0.05  # while the estimate thinks it is hovering
