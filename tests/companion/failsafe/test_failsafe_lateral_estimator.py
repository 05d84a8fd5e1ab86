"""[P4] onboard lateral estimator ([P4] §4): bias-drift formulas (4.28)/(4.29), delay compensation
(4.21)/(4.22) with a ring buffer of the last N steps, the yawed-frame conversion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from companion.failsafe.lateral_estimator import (
    GyroBiasCalibrator,
    LateralEstimator,
    OffboardUpdate,
    euler_zyx_from_matrix,
    moment_accel_from_forces,
    rate_loop_accel,
)
from companion.failsafe.params import LateralEstimatorParams

G = 9.81
DT = 1.25e-3  # 800 Hz ([P4] §4.1)


def level(height_m: float = 2.0, **kw: float) -> OffboardUpdate:
    base = {"velocity_x_m_s": 0.0, "velocity_y_m_s": 0.0, "pitch_rad": 0.0, "roll_rad": 0.0, "yaw_rad": 0.0}
    base.update(kw)
    return OffboardUpdate(height_m=height_m, **base)


# -- item 1: gyro bias
# ------------------------------------------------------------------------------------------------


def test_a_gyro_bias_drifts_the_angle_linearly_and_the_speed_quadratically() -> None:
    # Arrange: true hover (q = 0), gyro reads a bias b; the estimator has been running (q̂ settled at b)
    b = 0.01
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT))
    est.reset(level(), rates_rad_s=np.array([b, b]))
    # Act: 2 s of dead-reckoning at c = g
    steps = 1600
    for _ in range(steps):
        e = est.propagate(np.array([b, b, 0.0]), np.zeros(2), G)
    # Assert: the discrete forms (4.28)-(4.29) (with e_θ[0] = 0) hold exactly...
    e_theta = b * DT * steps  # θ − θ̂ = −e_θ
    e_v = 0.5 * G * b * DT**2 * steps * (steps - 1)
    assert e.pitch_rad == pytest.approx(e_theta, rel=1e-12) and e.roll_rad == pytest.approx(
        e_theta, rel=1e-12
    )
    assert e.velocity_x_m_s == pytest.approx(e_v, rel=2e-4)  # sin θ ≈ θ (θ ≤ 0.02 rad)
    assert e.velocity_y_m_s == pytest.approx(-e_v, rel=2e-4)  # v̇_y = −c sin φ
    # ... and the continuous ones to < 1 %: e_θ = b t, e_v = ½ g b t² (0.196 m/s after 2 s)
    t = steps * DT
    assert e.pitch_rad == pytest.approx(b * t, rel=0.01)
    assert e.velocity_x_m_s == pytest.approx(0.5 * G * b * t**2, rel=0.01) == pytest.approx(0.196, abs=1e-3)


def test_a_cold_rate_filter_adds_only_its_time_constant_to_the_drift() -> None:
    b, lam = 0.01, 0.9
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT, filter_lambda=lam))
    for _ in range(1600):
        e = est.propagate(np.array([0.0, b, 0.0]), np.zeros(2), G)
    lag = DT * lam / (1 - lam)  # (4.18) settles with Δt/(1−λ) ≈ 12.5 ms
    assert e.pitch_rad == pytest.approx(b * (2.0 - lag - DT), rel=1e-3)


def test_a_bias_estimate_removes_the_drift() -> None:
    b = np.array([0.01, -0.02, 0.005])
    cal = GyroBiasCalibrator()
    rng = np.random.default_rng(1)
    for _ in range(1600):  # 2 s at rest after power-on ([P4] §5.2)
        cal.add(b + 0.003 * rng.standard_normal(3))
    assert cal.samples == 1600 and cal.bias_rad_s == pytest.approx(b, abs=3e-4)
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT), bias_rad_s=b)
    for _ in range(1600):
        e = est.propagate(b, np.zeros(2), G)
    assert abs(e.velocity_x_m_s) < 1e-12 and abs(e.pitch_rad) < 1e-12 and abs(e.yaw_rad) < 1e-12


def test_an_initial_angle_error_makes_the_speed_grow_linearly() -> None:
    e0 = math.radians(1.0)
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT))
    est.reset(level(pitch_rad=e0))
    for _ in range(800):
        e = est.propagate(np.zeros(3), np.zeros(2), G)
    assert e.pitch_rad == e0  # settles off zero
    assert e.velocity_x_m_s == pytest.approx(G * math.sin(e0) * DT * 800)  # (4.29): g e_θ[0] Δt k


# -- item 2: delay compensation
# ----------------------------------------------------------------------------------------


def _truth(steps: int):  # noqa: ANN202
    """A noise-free manoeuvre on the estimator's Euler model: rates, angles, speeds, collective per step."""
    k = np.arange(steps + 1)
    t = k * DT
    q = 0.6 * np.sin(3.0 * t)
    p = -0.4 * np.cos(2.0 * t) + 0.4
    c = G + 1.5 * np.sin(1.3 * t)
    theta, phi, vx, vy = (np.zeros(steps + 1) for _ in range(4))
    for i in range(steps):
        theta[i + 1] = theta[i] + q[i] * DT
        phi[i + 1] = phi[i] + p[i] * DT
        vx[i + 1] = vx[i] + c[i] * math.sin(theta[i]) * math.cos(phi[i]) * DT
        vy[i + 1] = vy[i] - c[i] * math.sin(phi[i]) * DT
    return p, q, phi, theta, vx, vy, c


@pytest.mark.parametrize("n_delay", [21, 7])
def test_a_delayed_update_is_brought_forward_to_the_truth(n_delay: int) -> None:
    # Arrange: λ = 0 and the gyro sample one step ahead make the onboard rate exact, so only the update
    # matters.
    steps = 400
    p, q, phi, theta, vx, vy, c = _truth(steps)
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT, delay_steps=n_delay, filter_lambda=0.0))
    est.reset(level(), rates_rad_s=np.array([p[0], q[0]]))
    # a wrong onboard estimate (angle off by 3°, speed by 0.5 m/s) until the update arrives
    est.reset(level(pitch_rad=math.radians(3.0), velocity_x_m_s=0.5), rates_rad_s=np.array([p[0], q[0]]))
    for k in range(steps):
        est.propagate(np.array([p[k + 1], q[k + 1], 0.0]), np.zeros(2), c[k])
    before = est.estimate
    assert abs(before.pitch_rad - theta[steps]) > 0.04
    # Act: the offboard estimate valid N steps ago arrives now
    kv = steps - n_delay
    upd = level(pitch_rad=theta[kv], roll_rad=phi[kv], velocity_x_m_s=vx[kv], velocity_y_m_s=vy[kv])
    after = est.apply_update(upd)
    # Assert: equal to the truth at step k (exact on the Euler model)
    assert after.pitch_rad == pytest.approx(theta[steps], abs=1e-12)
    assert after.roll_rad == pytest.approx(phi[steps], abs=1e-12)
    assert after.velocity_x_m_s == pytest.approx(vx[steps], abs=1e-12)
    assert after.velocity_y_m_s == pytest.approx(vy[steps], abs=1e-12)
    # without the compensation the update would be N steps stale
    stale = abs(theta[kv] - theta[steps])
    assert stale > 100 * abs(after.pitch_rad - theta[steps]) and stale > 1e-3


def test_delay_compensation_with_the_real_rate_filter_is_accurate_to_order_dt() -> None:
    steps = 400
    p, q, phi, theta, vx, vy, c = _truth(steps)
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT, delay_steps=21, filter_lambda=0.9))
    est.reset(level(pitch_rad=0.05), rates_rad_s=np.array([p[0], q[0]]))
    qdot = np.gradient(q, DT)
    pdot = np.gradient(p, DT)
    for k in range(steps):
        est.propagate(np.array([p[k], q[k], 0.0]), np.array([pdot[k], qdot[k]]), c[k])  # gyro at step k
    kv = steps - 21
    after = est.apply_update(
        level(pitch_rad=theta[kv], roll_rad=phi[kv], velocity_x_m_s=vx[kv], velocity_y_m_s=vy[kv])
    )
    max_rate = float(np.max(np.abs(np.diff(q)))) / DT  # |q̇|
    assert abs(after.pitch_rad - theta[steps]) < 21 * DT * max_rate * DT * 10  # O(Δt) per step over N steps
    assert abs(after.velocity_x_m_s - vx[steps]) < 1e-4


def test_the_literal_4_22_replays_the_stored_angles_and_keeps_their_error() -> None:
    # With a wrong angle history the literal replay integrates c sin(θ̂_old); re-propagating from θ̄ does not.
    def run(replay: str) -> float:
        est = LateralEstimator(LateralEstimatorParams(dt_s=DT, delay_steps=21, replay=replay))
        est.reset(level(pitch_rad=math.radians(5.0)))  # wrong by 5°, true hover
        for _ in range(100):
            est.propagate(np.zeros(3), np.zeros(2), G)
        return est.apply_update(level()).velocity_x_m_s  # the truth: level, v = 0

    assert run("repropagate") == 0.0
    assert run("stored") == pytest.approx(21 * G * math.sin(math.radians(5.0)) * DT, rel=1e-9)


def test_an_update_older_than_the_history_uses_what_is_stored() -> None:
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT, delay_steps=21))
    for _ in range(5):
        est.propagate(np.array([0.0, 0.1, 0.0]), np.zeros(2), G)
    e = est.apply_update(level(pitch_rad=0.0))
    # only 5 steps are stored: θ̂ = θ̄ + Σ_{l<5} q̂[l] Δt with q̂[l] = 0.1 (1 − 0.9^l) ramping in through λ
    assert e.pitch_rad == pytest.approx(sum(0.1 * (1 - 0.9**n) for n in range(5)) * DT, rel=1e-12)
    assert e.steps_since_update == 5


def test_periodic_updates_keep_the_estimate_on_the_truth_despite_a_bias() -> None:
    # 10 Hz updates, 21 steps old, a 0.02 rad/s bias: the error stays bounded between updates.
    steps = 1600
    p, q, phi, theta, vx, vy, c = _truth(steps)
    est = LateralEstimator(LateralEstimatorParams(dt_s=DT, delay_steps=21, filter_lambda=0.0))
    est.reset(level(), rates_rad_s=np.array([p[0], q[0]]))
    worst = 0.0
    for k in range(steps):
        est.propagate(np.array([p[k + 1] + 0.02, q[k + 1] + 0.02, 0.0]), np.zeros(2), c[k])
        if (k + 1) % 80 == 0 and k + 1 >= 21:
            kv = k + 1 - 21
            est.apply_update(
                level(pitch_rad=theta[kv], roll_rad=phi[kv], velocity_x_m_s=vx[kv], velocity_y_m_s=vy[kv])
            )
        worst = max(worst, abs(est.estimate.velocity_x_m_s - vx[k + 1]))
    assert worst < 0.5 * G * 0.02 * (0.1 + 21 * DT) ** 2 * 1.5  # ½ g b t² over one update period plus the age


# -- frames and model inputs
# -----------------------------------------------------------------------------------------


def test_offboard_update_from_world_uses_the_yawed_frame() -> None:
    # heading north (ψ = 90° from east), flying north at 2 m/s and drifting west at 0.5 m/s, pitched 5°
    # forward
    R = Rotation.from_euler("ZYX", [math.pi / 2, math.radians(5.0), math.radians(-2.0)]).as_matrix()
    u = OffboardUpdate.from_world(np.array([-0.5, 2.0, 0.1]), R, height_m=1.7)
    assert (u.velocity_x_m_s, u.velocity_y_m_s) == pytest.approx((2.0, 0.5))  # forward, left
    assert (u.yaw_rad, u.pitch_rad, u.roll_rad) == pytest.approx(
        (math.pi / 2, math.radians(5.0), math.radians(-2.0))
    )
    assert u.height_m == 1.7


def test_positive_pitch_accelerates_forward_and_positive_roll_to_the_right() -> None:
    R = Rotation.from_euler("ZYX", [0.3, 0.2, 0.1]).as_matrix()
    phi, theta, psi = euler_zyx_from_matrix(R)
    z_y = Rotation.from_euler("Z", psi).as_matrix().T @ R[:, 2]  # thrust axis in the yawed frame, (4.16)
    assert z_y == pytest.approx(
        [math.sin(theta) * math.cos(phi), -math.sin(phi), math.cos(theta) * math.cos(phi)]
    )


def test_model_accelerations_from_forces_and_from_the_rate_loop() -> None:
    params = LateralEstimatorParams()
    acc = moment_accel_from_forces(np.array([1.0, 1.5, 1.2, 1.1]), params)
    assert acc == pytest.approx(
        [0.17 * 0.4 / 2.7e-3, 0.17 * 0.2 / 2.7e-3]
    )  # l(f2 − f4)/I_xx, l(f3 − f1)/I_yy
    assert rate_loop_accel(np.array([0.5, -0.2]), np.array([0.1, 0.0]), 100.0) == pytest.approx([40.0, -20.0])


def test_delay_steps_for_a_rate() -> None:
    assert LateralEstimatorParams.delay_steps_for(0.027, 250.0) == 7  # docs/failsafe.md
    assert LateralEstimatorParams.delay_steps_for(0.02625, 800.0) == 21
    with pytest.raises(ValueError, match="rate_hz"):
        LateralEstimatorParams.delay_steps_for(0.01, 0.0)


# -- the drag term (beyond the thesis: the P6 vehicle has rotor drag)
# ----------------------------------------------------------------------


def _coast(drag_1_s: float, c: float, seconds: float = 2.0, dt: float = 0.002) -> float:
    est = LateralEstimator(LateralEstimatorParams(dt_s=dt, delay_steps=5, drag_1_s=drag_1_s))
    est.reset(OffboardUpdate(2.0, -1.0, 0.0, 0.0, 0.0, 2.0))
    for _ in range(round(seconds / dt)):
        est.propagate(np.zeros(3), np.zeros(2), c)
    e = est.estimate
    return math.hypot(e.velocity_x_m_s, e.velocity_y_m_s)


def test_with_drag_a_level_coast_decays_as_the_vehicle_does_and_without_it_keeps_its_speed() -> None:
    # level, c = g: the vehicle's speed decays as exp(-k t) with its drag rate k; the thesis' (4.20) keeps it
    k = 0.35  # 1/s: the P6 vehicle's κ⊥ θ̇Σ / m at hover
    v0 = math.hypot(2.0, -1.0)
    assert _coast(k, G) == pytest.approx(v0 * math.exp(-k * 2.0), rel=2e-3)
    assert _coast(0.0, G) == pytest.approx(v0, rel=1e-12)
    # the rate follows θ̇Σ ∝ sqrt(c): at c = g/4 half the drag rate
    assert _coast(k, G / 4) == pytest.approx(v0 * math.exp(-0.5 * k * 2.0), rel=2e-3)


def test_the_delay_compensation_replays_the_drag_term() -> None:
    # an update N steps old, replayed over N stored steps of a level coast, lands on the propagated estimate
    dt, n = 0.002, 20
    p = LateralEstimatorParams(dt_s=dt, delay_steps=n, drag_1_s=0.5)
    a, b = LateralEstimator(p), LateralEstimator(p)
    u0 = OffboardUpdate(3.0, 0.0, 0.0, 0.0, 0.0, 2.0)
    a.reset(u0)
    b.reset(u0)
    for _ in range(n):
        a.propagate(np.zeros(3), np.zeros(2), G)
        b.propagate(np.zeros(3), np.zeros(2), G)
    b.apply_update(u0, n)  # the same state, N steps old
    assert b.estimate.velocity_x_m_s == pytest.approx(a.estimate.velocity_x_m_s, rel=1e-12)
    assert a.estimate.velocity_x_m_s == pytest.approx(3.0 * (1 - 0.5 * dt) ** n, rel=1e-12)


def test_a_negative_drag_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="drag_1_s"):
        LateralEstimatorParams(drag_1_s=-0.1)
