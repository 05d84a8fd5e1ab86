"""`Ekf.push_imu_block` against `Ekf.push_imu` per sample: the same filter to the last bit.

A synthetic rectangle flight (take-off from the ground phase, ranges at 200 Hz, ESC speeds at 100 Hz inside the
blocks) with what makes the block path leave its compiled kernel: range outliers (gated), a 2 s burst of biased
ranges on every anchor (every range gated: the innovation-fail reset inside a block), a 30 ms IMU gap (a
sub-stepped prediction), a NaN sample and a repeated time stamp (rejected samples), and, with the anchor-bias
states, the augmented covariance. Both estimators get the same inputs in the same order (the ranges of a block
pushed before it, as the runtime's estimator task does); after every block the state, covariance and attitude are
compared with `np.array_equal`, at the end the health summary, the range record and the estimate.
"""

from __future__ import annotations

import numpy as np
import pytest
from est_blockjobs import flight, fly, same_states

from companion.estimation.estimator import Ekf
from companion.estimation.params import EkfParams, EstimatorConfig


@pytest.mark.parametrize("seed, bias", [(2, False), (3, True)])
def test_block_path_is_bit_identical_to_per_sample(seed: int, bias: bool) -> None:
    d = flight(seed)
    cfg = EstimatorConfig(ekf=EkfParams(anchor_bias=bias), anchors_W_m=d["anchors"])
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, 41, size=d["t"].size).tolist()  # block sizes 1…40, as the runtime's queue gives them
    e1, s1, r1 = fly(lambda: Ekf(cfg, record_ranges=True), d, sizes, block=False)
    e2, s2, r2 = fly(lambda: Ekf(cfg, record_ranges=True), d, sizes, block=True)
    same_states(s1, s2)
    assert r1 == r2
    assert sum(r[0] for r in r2) == 2                        # the NaN sample and the repeated stamp
    h1, h2 = e1.health(), e2.health()
    assert h1 == h2
    assert h2.resets.get("innovation_fail", 0) >= 1          # the reset happened inside a block
    assert h2.rejected.get("uwb:gate", 0) > 100
    assert e1.range_record == e2.range_record and len(e2.range_record) > 2500
    assert e2.phase.value == "flight"
    est1, est2 = e1.estimate(), e2.estimate()
    for f in est1._fields:
        u, v = getattr(est1, f), getattr(est2, f)
        assert np.array_equal(u, v) if isinstance(u, np.ndarray) else u == v


def test_block_path_with_the_landed_override_is_bit_identical() -> None:
    """The runtime's land detector overrides the thrust test: landed in flight (the touchdown, then the ground
    model in the block path), flying again, automatic again."""
    d = flight(6)
    cfg = EstimatorConfig(anchors_W_m=d["anchors"])
    sizes = [2] * (d["t"].size // 2 + 1)
    landed = {6_000: True, 7_500: False, 9_000: None}
    e1, s1, r1 = fly(lambda: Ekf(cfg, record_ranges=True), d, sizes, False, landed)
    e2, s2, r2 = fly(lambda: Ekf(cfg, record_ranges=True), d, sizes, True, landed)
    same_states(s1, s2)
    assert r1 == r2 and e1.health() == e2.health() and e1.range_record == e2.range_record
    assert [s[1].value for s in (s2[3_000], s2[3_700])] == ["ground", "ground"]   # landed by the override
    assert s2[3_760][1].value == "flight"


def test_estimate_is_built_once_per_filter_step_and_read_only() -> None:
    d = flight(4)
    cfg = EstimatorConfig(anchors_W_m=d["anchors"])
    est, _, _ = fly(lambda: Ekf(cfg, record_ranges=True), d, [6000], block=True)
    e = est.estimate()
    assert e is not None and est.estimate() is e              # cached while the filter has not moved on
    with pytest.raises(ValueError):
        e.pos_W_m[0] = 0.0                                    # shared by every reader: read-only
    est.push_imu(int(d["t"][6000]), d["g"][6000], d["a"][6000])
    e2 = est.estimate()
    assert e2 is not e and e2.t_us == int(d["t"][6000])
    assert np.array_equal(e2.pos_W_m, est.state.x[0:3])


def test_bad_block_shapes_are_a_clear_error() -> None:
    est = Ekf(EstimatorConfig())
    with pytest.raises(ValueError, match="push_imu_block"):
        est.push_imu_block([1000, 2000], np.zeros((2, 3)), np.zeros((3, 3)))


def test_ground_phase_resumes_the_kernel_after_a_sample_with_ranges() -> None:
    """The ground-phase kernel stops after each sample with ranges (the ground recovery's health test runs in
    Python); the samples after it go back into the kernel, not through `push_imu` one by one: on the ground, once
    initialised and healthy, `push_imu` takes no sample — and the states stay bit-identical to the per-sample path."""
    d = flight(5)
    cfg = EstimatorConfig(anchors_W_m=d["anchors"])
    n_ground = 1_500                                          # the synthetic flight's first 1.5 s: on the ground
    d = {**d, "t": d["t"][:n_ground], "g": d["g"][:n_ground], "a": d["a"][:n_ground]}
    sizes = [40] * (n_ground // 40 + 1)
    _, s1, _ = fly(lambda: Ekf(cfg, record_ranges=True), d, sizes, block=False)
    calls: list[str] = []

    class Counting(Ekf):
        def push_imu(self, t_us, gyro_rad_s, accel_m_s2):  # type: ignore[no-untyped-def]
            if self.state is not None and not self.monitor.unhealthy(int(t_us)):
                calls.append(self.phase.value)
            return super().push_imu(t_us, gyro_rad_s, accel_m_s2)

    e2, s2, _ = fly(lambda: Counting(cfg, record_ranges=True), d, sizes, block=True)
    same_states(s1, s2)
    assert e2.phase.value == "ground" and len(e2.range_record) > 200
    assert calls == []
