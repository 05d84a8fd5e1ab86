"""IMU and ESC models: statistics against the configured values, faults, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.sensors import EscParams, EscTelemetry, Imu, ImuParams
from uwbproto.mavlink import RAD_S_PER_RPM

N = 40_000


def _samples(params: ImuParams, seed: int = 7, omega=(0.1, -0.2, 0.3), force=(0.0, 0.0, 9.81)):
    imu = Imu(params, np.random.default_rng(seed))
    out = [imu.sample(k, omega, force) for k in range(N)]
    gyro = np.array([s.gyro_rad_s for s in out])
    accel = np.array([s.accel_m_s2 for s in out])
    return gyro, accel


def test_default_noise_is_the_p6_thesis_variances():
    p = ImuParams()
    assert p.gyro_noise_var_rad2_s2 == (0.01, 0.01, 0.25)  # (6.24)
    assert p.accel_noise_var_m2_s4 == (9.0, 9.0, 81.0)  # (6.25)
    assert p.rate_hz == 1000.0


def test_sample_variances_match_the_configured_ones_within_sampling_error():
    p = ImuParams()
    gyro, accel = _samples(p)
    # the variance estimate of N Gaussian samples has relative std sqrt(2/N) = 0.7 %; allow 4 sigma
    tol = 4 * math.sqrt(2 / N)
    assert np.var(gyro, axis=0) == pytest.approx(p.gyro_noise_var_rad2_s2, rel=tol)
    assert np.var(accel, axis=0) == pytest.approx(p.accel_noise_var_m2_s4, rel=tol)
    assert np.mean(gyro, axis=0) == pytest.approx([0.1, -0.2, 0.3], abs=4 * math.sqrt(0.25 / N))
    assert np.mean(accel, axis=0) == pytest.approx([0.0, 0.0, 9.81], abs=4 * math.sqrt(81 / N))
    # axes are independent
    corr = np.corrcoef(np.hstack([gyro, accel]).T)
    assert np.max(np.abs(corr - np.eye(6))) < 4 / math.sqrt(N)


def test_bias_scale_and_saturation():
    p = ImuParams(gyro_noise_var_rad2_s2=(0, 0, 0), accel_noise_var_m2_s4=(0, 0, 0), gyro_bias_rad_s=(0.01, 0, 0),
                  accel_bias_m_s2=(0, 0.2, 0), gyro_scale_error=(0, 0, 0.01), gyro_range_rad_s=5.0)
    imu = Imu(p, np.random.default_rng(0))
    s = imu.sample(0, (1.0, 2.0, 3.0), (0.0, 0.0, 9.81))
    assert s.gyro_rad_s == pytest.approx((1.01, 2.0, 3.03))
    assert s.accel_m_s2 == pytest.approx((0.0, 0.2, 9.81))
    s = imu.sample(1, (10.0, -10.0, 0.0), (0.0, 0.0, 9.81))
    assert s.gyro_rad_s[:2] == pytest.approx((5.0, -5.0))


def test_stuck_and_off_faults_and_that_they_do_not_shift_later_noise():
    a = Imu(ImuParams(), np.random.default_rng(3))
    b = Imu(ImuParams(), np.random.default_rng(3))
    first = a.sample(0, (0, 0, 0), (0, 0, 9.81))
    b.sample(0, (0, 0, 0), (0, 0, 9.81))
    a.stuck = True
    held = [a.sample(k, (1, 1, 1), (0, 0, 0)) for k in range(1, 4)]
    assert all(h.gyro_rad_s == first.gyro_rad_s and h.t_us == k + 1 for k, h in enumerate(held))
    a.stuck = False
    a.off = True
    assert a.sample(4, (0, 0, 0), (0, 0, 9.81)) is None
    a.off = False
    for k in range(1, 5):
        b.sample(k, (0, 0, 0), (0, 0, 9.81))
    assert a.sample(5, (0, 0, 0), (0, 0, 9.81)) == b.sample(5, (0, 0, 0), (0, 0, 9.81))


def test_a_seed_gives_identical_samples_and_another_seed_does_not():
    g1, a1 = _samples(ImuParams(), seed=11)
    g2, a2 = _samples(ImuParams(), seed=11)
    g3, _ = _samples(ImuParams(), seed=12)
    assert np.array_equal(g1, g2) and np.array_equal(a1, a2)
    assert not np.array_equal(g1, g3)


def test_esc_reports_whole_rpm_in_rad_s_and_noise_when_configured():
    esc = EscTelemetry(EscParams(), 4, np.random.default_rng(0))
    s = esc.sample(0, [437.4, 0.0, 500.0, 100.0], [2.0, 0.0, 2.5, 0.5], [437.4, 0.0, 500.0, 100.0])
    # the default resolution is 1 rpm, the speed stays in rad/s: exact multiples of 2π/60
    whole = (round(437.4 / RAD_S_PER_RPM), 0, round(500 / RAD_S_PER_RPM), round(100 / RAD_S_PER_RPM))
    assert s.omega_rad_s == tuple(n * RAD_S_PER_RPM for n in whole)
    assert s.omega_rad_s[0] == pytest.approx(437.4, abs=RAD_S_PER_RPM / 2)
    noisy = EscTelemetry(EscParams(speed_noise_rad_s=20.0 * RAD_S_PER_RPM, speed_resolution_rad_s=0.0), 1,
                         np.random.default_rng(0))
    rpm = np.array([noisy.sample(k, [400.0], [1.0], [400.0]).omega_rad_s[0] / RAD_S_PER_RPM for k in range(20000)])
    assert np.std(rpm) == pytest.approx(20.0, rel=0.03)
    assert np.mean(rpm) == pytest.approx(400.0 / RAD_S_PER_RPM, abs=1.0)
