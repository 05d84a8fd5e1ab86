"""The C port's block path (`CEkf.push_imu_block`: one ``ekf_push_imu_block`` call per run of samples between
ESC pushes) against its per-sample `push_imu`: the same float32 filter to the last bit, on the synthetic flight
of `test_est_block` (gated outliers, an innovation-fail reset inside a block, an IMU gap, rejected samples)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "companion" / "estimation"))

from est_blockjobs import flight, fly, same_states  # noqa: E402

from companion.estimation.params import EstimatorConfig  # noqa: E402
from firmware_port.backend import CEkf  # noqa: E402


@pytest.mark.parametrize("seed", [2, 5])
def test_c_block_path_is_bit_identical_to_per_sample(seed: int) -> None:
    d = flight(seed)
    cfg = EstimatorConfig(anchors_W_m=d["anchors"])
    sizes = np.random.default_rng(seed).integers(1, 41, size=d["t"].size).tolist()
    e1, s1, r1 = fly(lambda: CEkf(cfg, record_ranges=True), d, sizes, block=False)
    e2, s2, r2 = fly(lambda: CEkf(cfg, record_ranges=True), d, sizes, block=True)
    same_states(s1, s2)
    assert r1 == r2
    assert sum(r[0] for r in r2) == 2                        # the NaN sample and the repeated stamp
    h1, h2 = e1.health(), e2.health()
    assert h1 == h2
    assert h2.resets.get("innovation_fail", 0) >= 1
    assert e1.range_record == e2.range_record and len(e2.range_record) > 2500
    est = e2.estimate()
    assert est is not None and e2.estimate() is est          # cached until the next sample
    for f in est._fields:
        u, v = getattr(e1.estimate(), f), getattr(est, f)
        assert np.array_equal(u, v) if isinstance(u, np.ndarray) else u == v


def test_c_block_path_takes_malformed_input_sample_by_sample() -> None:
    est = CEkf(EstimatorConfig())
    res = est.push_imu_block([1000, 2000, 3000], [[0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0]],
                             [[0.0, 0.0, 9.81]] * 3)
    assert tuple(res) == (1, 0)                              # the two-element gyro rejected (bad shape), counted
    assert est.health().rejected == {"imu:bad_shape": 1}
    assert est.push_imu_block([4000, 2**70], [[0.0] * 3] * 2, [[0.0, 0.0, 9.81]] * 2).imu_rejected == 0
    with pytest.raises(ValueError, match="push_imu_block"):
        est.push_imu_block([1000, 2000], [[0.0] * 3] * 2, [[0.0, 0.0, 9.81]])
