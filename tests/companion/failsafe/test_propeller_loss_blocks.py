"""The GLR propeller-loss detector's running-sum, scalar per-sample path takes the same decisions at the same
samples as the per-sample numpy implementation it replaced (`glr_reference.ReferenceGlrDetector`, kept as the
oracle), with the same statistic Λ to rounding: on the truth plant at 1x and 2x the P6 IMU noise (a loss, the
opposing-pair hypotheses, the restart on the remaining propellers, a fault-free hover long enough to wrap the
onset buffer), on the ground and airborne switching of the runtime, and on bad input. The cost is measured in
``bench/bench_failsafe.py --glr`` (no timed assertions here)."""

from __future__ import annotations

import numpy as np
import pytest
from failsafe_truth_model import fly_propeller_loss
from glr_reference import ReferenceGlrDetector
from test_failsafe_propeller_loss import hover_plant

from companion.failsafe.params import GlrDetectorParams, hummingbird
from companion.failsafe.propeller_loss import GlrPropellerLossDetector

QUAD = hummingbird()
P6_GYRO = np.array([0.1, 0.1, 0.5])
P6_ACCEL = np.array([3.0, 3.0, 9.0])
REL_TOL = 1e-9  # measured ≤ 1.2e-12 relative (the residual filters round differently; nothing else differs)


def _params(k: float = 1.0, **kw: object) -> GlrDetectorParams:
    return GlrDetectorParams(gyro_sigma_rad_s=tuple(k * P6_GYRO), accel_sigma_m_s2=tuple(k * P6_ACCEL), **kw)


class Twin:
    """Steps the detector and the reference oracle with the same inputs; returns the detector's output."""

    def __init__(self, params: GlrDetectorParams) -> None:
        self.new = GlrPropellerLossDetector(QUAD, params)
        self.ref = ReferenceGlrDetector(QUAD, params)
        self.lam_new: list[float] = []
        self.lam_ref: list[float] = []
        self.det_new: list[tuple[int, frozenset[int], str]] = []
        self.det_ref: list[tuple[int, frozenset[int], str]] = []
        self.ratio: list[tuple[float, float]] = []

    @property
    def failed(self) -> frozenset[int]:
        return self.new.failed

    def reset_motor_model(self, w: np.ndarray) -> None:
        self.new.reset_motor_model(w)
        self.ref.reset_motor_model(w)

    def step(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        a = self.new.step(*args, **kwargs)
        b = self.ref.step(*args, **kwargs)
        k = len(self.lam_new)
        self.lam_new.append(a.statistic)
        self.lam_ref.append(b.statistic)
        if a.detected_now:
            self.det_new.append((k, a.detected_now, a.source))
            self.ratio.append((a.match_ratio, b.match_ratio))
        if b.detected_now:
            self.det_ref.append((k, b.detected_now, b.source))
        assert a.failed == b.failed and a.best_candidate == b.best_candidate
        np.testing.assert_allclose(a.signature_N_m, b.signature_N_m, rtol=REL_TOL, atol=1e-12)
        return a

    def check(self) -> float:
        assert self.det_new == self.det_ref
        for r_new, r_ref in self.ratio:
            assert r_new == pytest.approx(r_ref, rel=REL_TOL)
        a, b = np.array(self.lam_new), np.array(self.lam_ref)
        assert np.array_equal(a > 0, b > 0)
        rel = np.abs(a - b) / np.maximum(b, 1e-300)
        assert float(np.max(rel[b > 0], initial=0.0)) < REL_TOL
        return float(np.max(b))


@pytest.mark.parametrize("fail, k_noise", [(frozenset({3}), 1.0), (frozenset({0}), 2.0)])
def test_a_loss_and_the_restart_after_it_are_decided_at_the_same_sample_with_the_same_statistic(
        fail: frozenset[int], k_noise: float) -> None:
    twin = Twin(_params(k_noise, rearm_s=0.3))
    log = fly_propeller_loss(hover_plant(), fail, t_fail_s=1.0, duration_s=1.25,
                             gyro_sigma_rad_s=k_noise * P6_GYRO, accel_sigma_m_s2=k_noise * P6_ACCEL,
                             rng=np.random.default_rng(sorted(fail)[0] + 10), detector=twin)
    lam_max = twin.check()
    assert log.detected == fail and twin.det_new[0][2] == "imu"
    assert lam_max > twin.new.threshold  # the decision sample's statistic crossed h in both
    assert len(twin.new.hypotheses) == 3  # and both went on testing the remaining propellers


def test_the_opposing_pair_hypotheses_agree_too() -> None:
    twin = Twin(_params(rearm_s=0.3, opposing_pairs=True))
    assert len(twin.new.hypotheses) == 6  # the 4 single losses and the 2 opposing pairs
    log = fly_propeller_loss(hover_plant(), frozenset({1, 3}), t_fail_s=1.0, duration_s=1.15,
                             stop_at_detection=True, gyro_sigma_rad_s=P6_GYRO, accel_sigma_m_s2=P6_ACCEL,
                             rng=np.random.default_rng(3), detector=twin)
    twin.check()
    assert log.detected == frozenset({1, 3}) and twin.new.hypotheses == twin.ref.hypotheses  # {0}, {2}, {0, 2}


def test_a_fault_free_hover_longer_than_the_onset_buffer_agrees_and_raises_nothing() -> None:
    twin = Twin(_params(2.0, rearm_s=0.3))
    fly_propeller_loss(hover_plant(), frozenset(), t_fail_s=99.0, duration_s=1.6,
                       gyro_sigma_rad_s=2.0 * P6_GYRO, accel_sigma_m_s2=2.0 * P6_ACCEL,
                       rng=np.random.default_rng(21), detector=twin)
    assert twin.new._end < 1600  # the running sums were compacted at least once (buffer of 8 windows)
    assert twin.check() < twin.new.threshold and not twin.det_new


def test_ground_air_switching_and_bad_input_agree() -> None:
    rng = np.random.default_rng(4)
    twin = Twin(_params(rearm_s=0.05))
    w0 = np.array([500.0, -500.0, 500.0, -500.0])
    twin.reset_motor_model(w0)
    for k in range(600):
        airborne = not (200 <= k < 260)  # a touch-down: both re-anchor and restart the test
        gyro = P6_GYRO * rng.standard_normal(3)
        accel = np.array([0.0, 0.0, 9.81]) + P6_ACCEL * rng.standard_normal(3)
        esc = np.abs(w0) + (5.0 * rng.standard_normal(4) if k % 4 == 0 else 0.0)
        if k == 300:
            gyro[1] = np.nan  # ignored by both, state unchanged
        twin.step(gyro, accel, w0 * (1.0 + 0.01 * np.sin(k / 30.0)), 1e-3 if k != 400 else 0.03,
                  esc_speed_rad_s=esc if k % 4 == 0 else None, airborne=airborne)
    twin.step(np.zeros(3), np.zeros(3), w0, -1.0)
    twin.check()
