"""The sequential (GLR) propeller-loss detector at the P6 IMU noise ((6.24)/(6.25)): the statistic's false-alarm
rate on pure noise (measured against the derived ½χ²₁ tail and the union-bound threshold), latency and
isolation of a loss in hover on the truth plant at 1× and 2× the P6 noise, no false alarm in fault-free hover."""

from __future__ import annotations

import math

import numpy as np
import pytest
from failsafe_truth_model import fly_propeller_loss
from test_failsafe_propeller_loss import hover_plant

from companion.failsafe.params import GlrDetectorParams, hummingbird
from companion.failsafe.propeller_loss import GlrPropellerLossDetector, glr_tail_probability, glr_threshold
from companion.failsafe.tables import failure_table

QUAD = hummingbird()
P6_GYRO = np.array([0.1, 0.1, 0.5])   # rad/s, 1 sigma per 1 kHz sample ((6.24))
P6_ACCEL = np.array([3.0, 3.0, 9.0])  # m/s², ((6.25))


def _params(k: float = 1.0, **kw: float) -> GlrDetectorParams:
    return GlrDetectorParams(gyro_sigma_rad_s=tuple(k * P6_GYRO), accel_sigma_m_s2=tuple(k * P6_ACCEL), **kw)


def test_the_threshold_is_the_union_bound_for_the_stated_false_alarm_rate() -> None:
    h = glr_threshold(0.01, 1800.0, 1000.0, 150, 6)
    tests = 1800.0 * 1000.0 * 150 * 6
    assert tests * glr_tail_probability(h) == pytest.approx(0.01, rel=1e-6)
    assert 22.7 < h < 23.2  # ½ erfc(√h) = 1.2e-11
    assert glr_tail_probability(h) == pytest.approx(math.exp(-h) / (2 * math.sqrt(math.pi * h)), rel=0.03)
    pairs = GlrPropellerLossDetector(QUAD, _params(opposing_pairs=True))
    assert len(pairs.hypotheses) == 6 and pairs.threshold == pytest.approx(h, rel=1e-9)
    singles = GlrPropellerLossDetector(QUAD, _params())  # the default: the 4 single losses
    assert len(singles.hypotheses) == 4
    assert singles.threshold == pytest.approx(glr_threshold(0.01, 1800.0, 1000.0, 150, 4), rel=1e-9)


def _hover_detector(params: GlrDetectorParams) -> GlrPropellerLossDetector:
    det = GlrPropellerLossDetector(QUAD, params)
    cmd = failure_table()[frozenset()].solution.rotor_speed_rad_s
    det.reset_motor_model(cmd)
    det.step(np.zeros(3), np.array([0.0, 0.0, 9.81]), cmd, 1e-3)  # forces for the signatures
    return det


def test_one_onsets_statistic_on_pure_noise_is_half_chi_square_one() -> None:
    # the residual itself is white N(0, σ²) per component: Λ of any one onset and hypothesis is ½χ²₁ on its
    # positive half (a loss removes thrust: S > 0 only), P(Λ > h) = ½ erfc(√h)
    rng = np.random.default_rng(5)
    det = _hover_detector(_params())
    sig = np.concatenate((P6_GYRO, [P6_ACCEL[2]]))
    lam_fixed = []
    for k in range(20_000):
        lam, _, _ = det.statistics(sig * rng.standard_normal(4), 1e-3)
        if k >= 150:
            lam_fixed.append(lam[:, [0, 75, 140]].ravel())  # onsets 150, 75 and 10 samples back
    lam_all = np.concatenate(lam_fixed)
    for h in (1.0, 2.0, 4.0):
        measured = float(np.mean(lam_all > h))
        assert measured == pytest.approx(glr_tail_probability(h), rel=0.12), h  # 0.079, 0.023, 0.0023


def test_the_whole_test_on_pure_noise_stays_below_the_union_bound() -> None:
    # max over 150 onsets × 4 hypotheses per sample: the measured exceedance rate of a low threshold is below
    # the bound the threshold derivation uses (onsets overlap, so the bound is conservative)
    rng = np.random.default_rng(6)
    det = _hover_detector(_params())
    sig = np.concatenate((P6_GYRO, [P6_ACCEL[2]]))
    n, h = 20_000, 8.0
    maxes = np.array([float(np.max(det.statistics(sig * rng.standard_normal(4), 1e-3)[0])) for _ in range(n)])
    rate = float(np.mean(maxes[150:] > h))
    bound = 150 * 4 * glr_tail_probability(h)
    assert rate < bound  # bound 0.18
    assert float(np.max(maxes)) < det.threshold  # and 20 s of noise never reaches the 30-min threshold


@pytest.mark.parametrize("k_noise, max_ms", [(1.0, 30.0), (2.0, 70.0)])
@pytest.mark.parametrize("fail", [frozenset({3}), frozenset({0}), frozenset({1})])
def test_a_single_loss_in_hover_is_isolated_within_the_design_latency(fail: frozenset[int], k_noise: float,
                                                                        max_ms: float) -> None:
    # design: Λ(n) ≈ (αΔt)² n³ / (6σ²) reaches h ≈ 23 after ≈ 6 samples at the P6 noise, ≈ 10 at twice it; the
    # 10 Hz roll/pitch anchor takes part of the ramp (goal: 30 ms at the P6 noise)
    det = GlrPropellerLossDetector(QUAD, _params(k_noise, rearm_s=0.3))
    log = fly_propeller_loss(hover_plant(), fail, t_fail_s=1.0, duration_s=1.2, stop_at_detection=True,
                             gyro_sigma_rad_s=k_noise * P6_GYRO, accel_sigma_m_s2=k_noise * P6_ACCEL,
                             rng=np.random.default_rng(sorted(fail)[0] + 10), detector=det)
    assert log.detected == fail and log.detections[0][2] == "imu"
    assert 0.0 < (log.detect_time_s - 1.0) * 1e3 <= max_ms
    print(f"latency {sorted(fail)} x{k_noise:g}: {(log.detect_time_s - 1.0) * 1e3:.0f} ms")


def test_an_opposing_pair_is_isolated_by_yaw_and_thrust_but_slower() -> None:
    # the roll/pitch moments cancel: only the yaw ramp (σ 0.5 rad/s) and the thrust step (σ 9 m/s²) carry it
    det = GlrPropellerLossDetector(QUAD, _params(rearm_s=0.3, opposing_pairs=True))
    fail = frozenset({1, 3})
    log = fly_propeller_loss(hover_plant(), fail, t_fail_s=1.0, duration_s=1.3, stop_at_detection=True,
                             gyro_sigma_rad_s=P6_GYRO, accel_sigma_m_s2=P6_ACCEL, rng=np.random.default_rng(3),
                             detector=det)
    assert log.detected == fail
    assert 0.03 < log.detect_time_s - 1.0 <= 0.12  # beyond the 30 ms goal (documented); off by default


def test_no_false_alarm_in_fault_free_hover_at_twice_the_p6_noise() -> None:
    det = GlrPropellerLossDetector(QUAD, _params(2.0, rearm_s=0.3))
    log = fly_propeller_loss(hover_plant(), frozenset(), t_fail_s=99.0, duration_s=5.0,
                             gyro_sigma_rad_s=2.0 * P6_GYRO, accel_sigma_m_s2=2.0 * P6_ACCEL,
                             rng=np.random.default_rng(21), detector=det)
    assert log.detect_time_s is None and not log.detections


def test_bad_input_is_ignored_and_bad_parameters_are_refused() -> None:
    det = _hover_detector(_params())
    out = det.step(np.array([np.nan, 0.0, 0.0]), np.zeros(3), np.zeros(4), 1e-3)
    assert out.detected_now == frozenset() and out.failed == frozenset()
    out = det.step(np.zeros(3), np.zeros(3), np.zeros(4), -1.0)
    assert out.detected_now == frozenset()
    with pytest.raises(ValueError, match="gyro sigmas"):
        GlrDetectorParams(gyro_sigma_rad_s=(0.1, 0.0, 0.5))
    with pytest.raises(ValueError, match="min_gain"):
        GlrDetectorParams(min_gain=1.5)
