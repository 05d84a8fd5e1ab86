"""[P3] propeller loss in hover at 2 m at the P6 thesis IMU noise ((6.24)/(6.25): gyro 0.1 / 0.1 / 0.5 rad/s,
accelerometer 3 / 3 / 9 m/s² per 1 kHz sample): the failsafe's GLR detector (every IMU sample, the noise
weights from its configuration) isolates the lost propeller, the relaxed hover holds the failure point.
Embedded lockstep SITL (the failsafe_hover_p6_imu scenario); more rotors and 60 s fault-free in ``-m slow``."""

from __future__ import annotations

import numpy as np
import pytest
from failsafe_jobs import P3_FAIL_S

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

S = 1e6


def check_p6imu_loss(log, info, failed: frozenset[int]) -> float:  # noqa: ANN001
    fs = info["failsafe"]
    t_fail = info["fail_us"] / S
    assert t_fail == P3_FAIL_S and fs["detector_on"]
    assert fs["imu_noise_at_rest"][0] == pytest.approx(0.1, rel=0.15)  # the P6 noise really is on
    assert fs["imu_noise_at_rest"][5] == pytest.approx(9.0, rel=0.15)
    (det,) = fs["detections"]  # once: no false alarm before the loss (take-off, 2 m hover), none after it
    assert frozenset(det["propellers"]) == failed and det["source"] == "imu"
    latency = det["t_us"] / S - t_fail
    assert 0.0 < latency <= 0.030
    (rh,) = [e for e in fs["timeline"] if e["to"] == "relaxed_hover"]
    assert rh["reason"] == "propeller_lost" and fs["timeline"][-1]["to"] == "relaxed_hover"
    # no ground contact; 5 s after the loss back within 0.3 m of the hover point (horizontal and height)
    t = log.truth_t_us / S
    p = log.truth_pos_m
    p_fail = np.array(info["fail_state"])
    assert not info["contacts"] and p[t >= t_fail, 2].min() > 0.8
    late = t >= t_fail + 5.0
    assert t[late][-1] - t[late][0] >= 1.0
    assert np.linalg.norm(p[late] - p_fail, axis=1).max() < 0.3
    return latency


def test_at_the_p6_imu_noise_a_propeller_loss_in_hover_is_isolated_within_30_ms_and_held(
        failsafe_flights) -> None:  # noqa: ANN001
    log, info = failsafe_flights["p6imu_single"]
    check_p6imu_loss(log, info, frozenset({3}))


@pytest.mark.slow
@pytest.mark.parametrize("rotor", [1, 2, 3])
def test_every_single_loss_at_the_p6_imu_noise(failsafe_slow_flights, rotor: int) -> None:  # noqa: ANN001
    log, info = failsafe_slow_flights[f"p6imu_{rotor}"]
    check_p6imu_loss(log, info, frozenset({rotor - 1}))


@pytest.mark.slow
def test_a_minute_of_fault_free_hover_at_the_p6_imu_noise_raises_no_false_alarm(
        failsafe_slow_flights) -> None:  # noqa: ANN001
    log, info = failsafe_slow_flights["p6imu_nofault"]
    fs = info["failsafe"]
    assert fs["detector_on"] and fs["detections"] == [] and not info["contacts"]
    assert all(e["to"] != "relaxed_hover" for e in fs["timeline"])
    assert log.truth_t_us[-1] / S >= 59.0
