"""The EKF's level and velocity offsets from stationary hover (`HoverLevelCalibrator`, docs/failsafe.md §7):
recovered from windows with a known truth, applied to the [P4] estimator's updates by `FailsafeTask`, and
rejected or reset on input it cannot use. Pure and fast (no SITL)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fake_runtime import FakeCompanion, estimate, imu, inputs

import companion.failsafe_runtime.task as task_mod
from companion.failsafe import OffboardUpdate, hummingbird
from companion.failsafe_runtime import FailsafeConfig, FailsafeTask, failsafe_config_from_mapping
from companion.failsafe_runtime.calibration import HoverLevelCalibrator
from companion.runtime.config import ConfigError

G = 9.81


def _upd(roll: float, pitch: float, vx_w: float, vy_w: float, yaw: float = 0.0) -> OffboardUpdate:
    c, s = math.cos(yaw), math.sin(yaw)  # world velocity -> yawed frame
    return OffboardUpdate(c * vx_w + s * vy_w, -s * vx_w + c * vy_w, pitch, roll, yaw, 2.0)


def test_a_constant_tilt_offset_in_still_hover_is_recovered_and_removed() -> None:
    rng = np.random.default_rng(1)
    cal = HoverLevelCalibrator(window_s=2.0)
    off = (0.026, -0.032)  # the measured EKF offsets with the scenario gyro bias: +1.5 deg roll, -1.8 deg pitch
    done = [cal.add(0.1 * k, _upd(off[0] + 0.003 * rng.standard_normal(), off[1] + 0.003 * rng.standard_normal(),
                                  0.0, 0.0), (0.0, 0.0), stationary=True) for k in range(41)]
    assert not any(done[:20]) and all(done[20:])  # the first window completes at 2 s, then slides
    assert cal.offset_rad == pytest.approx(off, abs=0.0015)  # 0.003 rad noise over 21 samples
    u = cal.corrected(_upd(0.03, -0.03, 0.0, 0.0))
    assert (u.roll_rad, u.pitch_rad) == pytest.approx((0.03 - cal.offset_rad[0], -0.03 - cal.offset_rad[1]))


@pytest.mark.parametrize("yaw", [0.0, 0.5])
def test_an_accelerating_drifting_window_far_from_the_origin_gives_the_offset_not_the_true_tilt(yaw: float) -> None:
    """The truth tilts to accelerate against the drag (v' = g sin theta - k v, yawed frame); the window's
    velocity change and position rate say how much; world positions 14 m out turn with the yaw."""
    k, T, dt = 0.35, 2.0, 0.1
    cal = HoverLevelCalibrator(window_s=T, drag_1_s=k)
    off = (0.02, -0.03)
    theta, phi = 0.01, -0.008  # the true tilt: constant over the window
    vx = vy = 0.0
    px, py = -14.0, 3.0
    c, s = math.cos(yaw), math.sin(yaw)
    for n in range(round(T / dt) + 1):
        vxw, vyw = c * vx - s * vy, s * vx + c * vy
        cal.add(n * dt, _upd(phi + off[0], theta + off[1], vxw, vyw, yaw), (px, py), stationary=True)
        # exact step of v' = a - k v over dt (a from the tilt), positions from the velocity's integral
        ax, ay = G * math.sin(theta), -G * math.sin(phi)
        e = math.exp(-k * dt)
        vx_n, vy_n = ax / k + (vx - ax / k) * e, ay / k + (vy - ay / k) * e
        dpx = ax / k * dt + (vx - ax / k) * (1 - e) / k
        dpy = ay / k * dt + (vy - ay / k) * (1 - e) / k
        px, py = px + c * dpx - s * dpy, py + s * dpx + c * dpy
        vx, vy = vx_n, vy_n
    assert cal.windows == 1
    assert cal.offset_rad == pytest.approx(off, abs=2e-4)


def test_a_velocity_offset_is_the_mean_velocity_minus_the_position_rate_in_any_normal_flight() -> None:
    cal = HoverLevelCalibrator(window_s=2.0)
    bias_w = (-0.06, -0.08)  # EKF velocity minus truth, world frame (measured: about -0.06 / -0.07 m/s)
    yaw = 0.3
    for n in range(31):  # cruising at 4 m/s along x: not stationary, but flying
        t = 0.1 * n
        cal.add(t, _upd(0.0, 0.05, 4.0 + bias_w[0], bias_w[1], yaw), (-10.0 + 4.0 * t, 1.0), stationary=False)
    c, s = math.cos(yaw), math.sin(yaw)
    want = (c * bias_w[0] + s * bias_w[1], -s * bias_w[0] + c * bias_w[1])  # in the yawed frame
    assert cal.velocity_offset_m_s == pytest.approx(want, abs=1e-9) and cal.windows == 0  # no level offset
    u = cal.corrected(_upd(0.0, 0.05, 4.0 + bias_w[0], bias_w[1], yaw))
    assert (u.velocity_x_m_s, u.velocity_y_m_s) == pytest.approx((4.0 * c, -4.0 * s), abs=1e-9)
    cal.add(3.1, _upd(0.0, 0.0, 0.0, 0.0), (0.0, 0.0), stationary=False, flying=False)  # landed: emptied
    assert cal.velocity_offset_m_s == pytest.approx(want, abs=1e-9)  # the last offset stays


def test_a_real_tilt_bad_numbers_and_motion_are_rejected_and_keep_the_last_offset() -> None:
    cal = HoverLevelCalibrator(window_s=1.0, max_offset_rad=0.1)
    for n in range(11):
        cal.add(0.1 * n, _upd(0.02, 0.01, 0.0, 0.0), (0.0, 0.0), stationary=True)
    assert cal.offset_rad == pytest.approx((0.02, 0.01))
    cal.add(1.1, _upd(0.0, 0.0, 1.0, 0.0), (0.0, 0.0), stationary=False)  # motion empties the hover window
    for n in range(12, 40):  # then a steady wind: 8.6 deg of real tilt holding the position
        cal.add(0.1 * n, _upd(0.15, 0.0, 0.0, 0.0), (0.0, 0.0), stationary=True)
    assert cal.rejected > 0 and cal.offset_rad == pytest.approx((0.02, 0.01))
    cal.add(4.0, _upd(float("nan"), 0.0, 0.0, 0.0), (0.0, 0.0), stationary=True)  # no exception, window emptied
    cal.add(4.0, _upd(0.0, 0.0, 0.0, 0.0), (0.0, 0.0), stationary=True)  # not after the previous sample: emptied
    assert not cal.add(4.5, _upd(0.0, 0.0, 0.0, 0.0), (0.0, 0.0), stationary=True)
    assert cal.offset_rad == pytest.approx((0.02, 0.01))
    with pytest.raises(ValueError, match="must be > 0"):
        HoverLevelCalibrator(window_s=0.0)
    with pytest.raises(ValueError, match="drag_1_s >= 0"):
        HoverLevelCalibrator(drag_1_s=-1.0)


def test_the_configuration_key_is_checked() -> None:
    assert FailsafeConfig().flight_calibration is True
    assert FailsafeConfig().glr.min_gain == 0.3  # the runtime's GLR gain window (config.GLR_MIN_GAIN)
    assert failsafe_config_from_mapping({"flight_calibration": False}).flight_calibration is False
    with pytest.raises(ConfigError, match="flight_calibration"):
        failsafe_config_from_mapping({"flight_calibration": "yes"})


def _quat_rp(roll: float, pitch: float) -> tuple[float, float, float, float]:
    """wxyz of R = R2(pitch) R1(roll) (zero yaw, ZYX)."""
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return (cr * cp, sr * cp, cr * sp, -sr * sp)


@pytest.mark.parametrize("on", [True, False])
def test_the_task_hands_the_p4_estimator_the_level_corrected_attitude(monkeypatch: pytest.MonkeyPatch,
                                                                       on: bool) -> None:
    """A still hover on an EKF that reads 1.5 deg roll / -1.8 deg pitch too much (the truth is level): after the
    3 s settling and a 2 s window the [P4] estimate starts from a level attitude; with the key off it keeps the
    EKF's tilt."""
    comp = FakeCompanion()
    monkeypatch.setattr(task_mod, "_loop_us", lambda: comp.t_us)
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird(), flight_calibration=on, propeller_loss=False))
    fs.attach(comp)
    q = _quat_rp(math.radians(1.5), math.radians(-1.8))
    for _ in range(round(7.0 / 0.002)):
        comp.t_us += 2000
        t = comp.t_us
        fs.on_imu(imu(t), None)
        fs.step(inputs(t, est=estimate(t - 1000, q=q)))
    le = fs.lateral.estimate
    rep = fs.report()
    if on:
        assert rep["level_windows"] > 0 and math.degrees(rep["level_offset_rad"][0]) == pytest.approx(1.5, abs=1e-6)
        assert math.degrees(rep["level_offset_rad"][1]) == pytest.approx(-1.8, abs=1e-6)
        assert abs(le.roll_rad) < 1e-6 and abs(le.pitch_rad) < 1e-6
    else:
        assert rep["level_windows"] == 0
        assert math.degrees(le.roll_rad) == pytest.approx(1.5, abs=1e-6)
        assert math.degrees(le.pitch_rad) == pytest.approx(-1.8, abs=1e-6)


def test_the_gyro_bias_in_flight_is_the_mean_gyro_minus_the_ekf_attitudes_mean_rate() -> None:
    """8 s of flight at 1 kHz with the P6 gyro noise, a slow wobble of the true attitude (±3 deg, 0.5 Hz) and an
    EKF attitude error drifting by 0.3 deg: the bias to the noise's 1/√N (1.1 / 1.1 / 5.6 mrad/s 1σ)."""
    from scipy.spatial.transform import Rotation

    from companion.failsafe_runtime.calibration import FlightGyroBiasEstimator

    rng = np.random.default_rng(7)
    bias = np.array([0.009, -0.013, 0.004])
    sigma = np.array([0.1, 0.1, 0.5])
    est = FlightGyroBiasEstimator(min_window_s=4.0, max_window_s=10.0)
    R = Rotation.identity()
    assert est.bias_rad_s is None
    for k in range(8000):
        t = k * 1e-3
        w = np.array([0.1 * math.cos(math.pi * t), -0.08 * math.sin(math.pi * t), 0.02])  # true body rate
        R = R * Rotation.from_rotvec(w * 1e-3)
        est.add_gyro(w + bias + sigma * rng.standard_normal(3))
        if k % 100 == 99:  # the EKF at 10 Hz: the truth times a slowly growing error
            err = Rotation.from_rotvec(np.radians([0.3, -0.3, 0.0]) * t / 8.0)
            est.add_attitude(t, (R * err).as_matrix(), flying=True)
    assert est.updates > 0 and est.bias_rad_s is not None
    assert np.all(np.abs(est.bias_rad_s - bias) < 3.5 * sigma / math.sqrt(8000) + np.radians(0.3) / 8.0)
    est.add_gyro((float("nan"), 0.0, 0.0))  # skipped
    b = est.bias_rad_s.copy()
    assert not est.add_attitude(8.1, np.eye(3), flying=False)  # the failsafe flies: emptied, estimate kept
    assert np.array_equal(est.bias_rad_s, b)
    with pytest.raises(ValueError, match="min_window_s"):
        FlightGyroBiasEstimator(min_window_s=5.0, max_window_s=4.0)
