"""The gyro offset calibration at rest (companion/runtime/imu_calibration.py): the offset recovered to its
standard error, not learned while moving or armed, frozen while armed and learned again at the next rest,
non-finite samples rejected, an axis known worse than the bound left at 0."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.runtime.imu_calibration import GyroOffsetCalibration, ImuCalibrationParams

G = 9.81
RATE_HZ = 1000.0
BIAS = np.array([0.01, -0.01, 0.005])
ONE_S = ImuCalibrationParams(min_rest_s=1.0)  # the tests' rest runs apply from 1 s (the default: 2 s)


def rest_samples(rng: np.random.Generator, n: int, t0_us: int = 0, *, bias: np.ndarray = BIAS,
                 sigma_g: tuple[float, float, float] = (0.1, 0.1, 0.5),
                 sigma_a: tuple[float, float, float] = (3.0, 3.0, 9.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` samples of a vehicle at rest, level: gyro = bias + noise, specific force = (0, 0, g) + noise."""
    t = t0_us + np.arange(n, dtype=np.int64) * 1000
    g = bias + rng.normal(size=(n, 3)) * np.array(sigma_g)
    a = np.array([0.0, 0.0, G]) + rng.normal(size=(n, 3)) * np.array(sigma_a)
    return t, g, a


def feed(cal: GyroOffsetCalibration, t: np.ndarray, g: np.ndarray, a: np.ndarray, block: int = 32) -> int:
    """In blocks as the estimator task hands them over; the number of offset updates."""
    ups = 0
    for k in range(0, len(t), block):
        ups += cal.add_block(t[k:k + block], g[k:k + block], a[k:k + block])
    return ups


def test_the_offset_is_the_mean_gyro_at_rest_within_its_standard_error() -> None:
    rng = np.random.default_rng(7)
    cal = GyroOffsetCalibration()
    cal.set_vehicle_state(armed=False, on_ground=True)
    t, g, a = rest_samples(rng, 3000, sigma_g=(0.01, 0.01, 0.02))  # a quiet IMU: every axis known
    assert feed(cal, t, g, a) > 0 and cal.ready
    se = np.array([0.01, 0.01, 0.02]) / math.sqrt(3000)
    assert cal.samples == 3000
    assert np.all(np.abs(cal.offset_rad_s - BIAS) <= 4.0 * se), (cal.offset_rad_s, se)
    assert np.allclose(cal.std_error_rad_s, se, rtol=0.1)  # its own σ/√N, from the spread about the windows


def test_at_the_p6_noise_roll_and_pitch_are_calibrated_and_the_yaw_axis_left_at_zero() -> None:
    """σ_z = 0.5 rad/s per sample: after 1 s the yaw offset's standard error is 16 mrad/s, three times the bias:
    applying it would add drift, so it stays 0; roll and pitch (σ 0.1: 3.2 mrad/s) are applied."""
    rng = np.random.default_rng(3)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    feed(cal, *rest_samples(rng, 1000))
    assert cal.ready and cal.samples == 1000
    se = 0.1 / math.sqrt(1000)
    assert np.all(np.abs(cal.offset_rad_s[:2] - BIAS[:2]) <= 4.0 * se)
    assert cal.offset_rad_s[2] == 0.0 and cal.std_error_rad_s[2] > 0.01


def test_a_large_yaw_offset_is_applied_even_when_noisy() -> None:
    rng = np.random.default_rng(4)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    feed(cal, *rest_samples(rng, 1000, bias=np.array([0.0, 0.0, 0.08])))
    assert abs(cal.offset_rad_s[2] - 0.08) <= 4.0 * 0.5 / math.sqrt(1000)


def test_nothing_before_min_rest_s() -> None:
    rng = np.random.default_rng(5)
    cal = GyroOffsetCalibration(ImuCalibrationParams(min_rest_s=2.0))
    cal.set_vehicle_state(armed=False, on_ground=True)
    t, g, a = rest_samples(rng, 1999)
    assert feed(cal, t, g, a) == 0 and not cal.ready and np.all(cal.offset_rad_s == 0.0)
    t, g, a = rest_samples(rng, 250, t0_us=1_999_000)
    assert feed(cal, t, g, a) == 1 and cal.ready


def carried(rng: np.random.Generator, n: int, t0_us: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A vehicle carried by hand: rates swinging ±0.3 rad/s at 0.5 Hz, the specific force ±1 m/s² horizontally,
    with the same noise as at rest."""
    t, g, a = rest_samples(rng, n, t0_us)
    ts = t * 1e-6
    g[:, 0] += 0.3 * np.sin(2 * math.pi * 0.5 * ts)
    g[:, 2] += 0.2 * np.cos(2 * math.pi * 0.3 * ts)
    a[:, 1] += 1.0 * np.sin(2 * math.pi * 0.7 * ts)
    return t, g, a


def test_not_learned_while_moving() -> None:
    rng = np.random.default_rng(11)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    assert feed(cal, *carried(rng, 10_000)) == 0
    assert not cal.ready and np.all(cal.offset_rad_s == 0.0) and cal.rejected_windows >= 20  # of 40


def test_a_slow_steady_turn_is_not_an_offset() -> None:
    """Turning at 0.15 rad/s (on a turntable, say): above ``max_rate_rad_s``; at the P6 yaw noise a window mean
    is too noisy to tell (σ 32 mrad/s), the rest run's mean is not: every run dropped when it would apply."""
    rng = np.random.default_rng(12)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    assert feed(cal, *rest_samples(rng, 5000, bias=np.array([0.0, 0.0, 0.15]))) == 0
    assert not cal.ready and np.all(cal.offset_rad_s == 0.0) and cal.rejected_windows >= 4


def test_tilting_it_between_rests_ends_the_rest_run() -> None:
    """A rest, a 1 s tilt by hand (the specific force moves by 1.7 m/s² horizontally), a rest: the first rest's
    offset is applied, the tilt's start and end are rejected (the rate steps by 0.17 rad/s) and its samples never
    reach an offset, the rest after it learns again from its own samples."""
    rng = np.random.default_rng(13)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    feed(cal, *rest_samples(rng, 1500))
    first = cal.offset_rad_s.copy()
    t, g, a = rest_samples(rng, 1000, 1_500_000, bias=np.array([0.0, 0.0, 0.0]))
    g[:, 0] += 0.17  # rolling at 0.17 rad/s for 1 s
    a[:, 1] += G * np.sin(0.17 * (t - t[0]) * 1e-6)
    assert feed(cal, t, g, a) == 0
    assert cal.rejected_windows >= 1 and np.array_equal(cal.offset_rad_s, first)
    n_before = cal.samples
    feed(cal, *rest_samples(rng, 1250, 2_500_000, bias=np.array([0.02, 0.0, 0.0])))
    assert cal.samples < n_before + 1250  # a new run, not the old one extended
    assert abs(cal.offset_rad_s[0] - 0.02) <= 4.0 * 0.1 / math.sqrt(cal.samples)


def test_frozen_while_armed_and_learned_again_at_the_next_rest() -> None:
    rng = np.random.default_rng(17)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    feed(cal, *rest_samples(rng, 1500))
    frozen, ups = cal.offset_rad_s.copy(), cal.updates
    cal.set_vehicle_state(armed=True, on_ground=True)
    assert not cal.learning
    # armed, still on the ground, with a different bias: not learned
    assert feed(cal, *rest_samples(rng, 5000, 1_500_000, bias=np.array([-0.03, 0.03, 0.0]))) == 0
    assert np.array_equal(cal.offset_rad_s, frozen) and cal.updates == ups == 3  # at 1000, 1250, 1500
    cal.set_vehicle_state(armed=False, on_ground=False)  # disarmed but not (yet) reported on the ground
    assert feed(cal, *rest_samples(rng, 2000, 6_500_000, bias=np.array([-0.03, 0.03, 0.0]))) == 0
    cal.set_vehicle_state(armed=False, on_ground=True)   # the next rest
    assert feed(cal, *rest_samples(rng, 1000, 8_500_000, bias=np.array([-0.03, 0.03, 0.0]))) == 1
    assert np.all(np.abs(cal.offset_rad_s[:2] - np.array([-0.03, 0.03])) <= 4.0 * 0.1 / math.sqrt(1000))


def test_non_finite_samples_are_rejected_and_never_reach_the_offset() -> None:
    rng = np.random.default_rng(19)
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    t, g, a = rest_samples(rng, 3000)
    g[700, 1] = math.nan
    a[1900, 2] = math.inf
    feed(cal, t, g, a)
    assert cal.nonfinite == 2
    assert cal.ready and np.all(np.isfinite(cal.offset_rad_s))
    # each bad sample ended the run: the offset is from the samples after the last one (1100 of them)
    assert 1000 <= cal.samples <= 1100
    assert np.all(np.abs(cal.offset_rad_s[:2] - BIAS[:2]) <= 4.0 * 0.1 / math.sqrt(cal.samples))


def test_bad_input_gives_a_clear_error() -> None:
    cal = GyroOffsetCalibration(ONE_S)
    cal.set_vehicle_state(armed=False, on_ground=True)
    with pytest.raises(ValueError, match="expected stamps"):
        cal.add_block([0, 1], np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="min_rest_s"):
        ImuCalibrationParams(min_rest_s=-1.0)
    with pytest.raises(ValueError, match="max_rest_s"):
        ImuCalibrationParams(min_rest_s=5.0, max_rest_s=2.0)
    with pytest.raises(ValueError, match="window_s"):
        ImuCalibrationParams(window_s=math.nan)


def test_the_report_is_plain_data() -> None:
    rng = np.random.default_rng(23)
    cal = GyroOffsetCalibration(ONE_S)
    assert cal.report()["std_error_rad_s"] == [None, None, None] and not cal.learning
    cal.set_vehicle_state(armed=False, on_ground=True)
    feed(cal, *rest_samples(rng, 1000))
    r = cal.report()
    assert r["samples"] == 1000 and r["updates"] == 1 and len(r["offset_rad_s"]) == 3
    assert all(isinstance(x, float) for x in r["offset_rad_s"])


def test_without_a_bias_the_noise_of_the_mean_is_not_applied() -> None:
    """No bias, the P6 noise, 2 s of rest, 40 seeds: an axis is applied only when its mean is at least 2.5 standard
    errors (1.2 % of axes by chance; applying the noise of the mean would add it as a bias)."""
    applied = 0
    for seed in range(40):
        cal = GyroOffsetCalibration()
        cal.set_vehicle_state(armed=False, on_ground=True)
        feed(cal, *rest_samples(np.random.default_rng(1000 + seed), 2000, bias=np.zeros(3)))
        assert cal.ready
        on = cal.offset_rad_s != 0.0
        applied += int(on.sum())
        assert np.all(np.abs(cal.offset_rad_s[on]) >= 2.5 * cal.std_error_rad_s[on])
    assert applied <= 4, applied  # of 120 axes (1.5 expected)
