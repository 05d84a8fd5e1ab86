"""Propeller-loss detection and the transition into relaxed hover ([P3] §5; the acceptance case: propeller
loss in hover at 2 m): latency, isolation of the failed set, no false alarm under noise, the ESC residual, a
second failure, and the full recovery scenario on the available plants (a failsafe-disabled run crashes)."""

from __future__ import annotations

import numpy as np
import pytest
from failsafe_truth_model import fly_propeller_loss, make_plant, sitl_physics_available

from companion.failsafe.params import PropellerLossParams, hummingbird
from companion.failsafe.propeller_loss import PropellerLossDetector
from companion.failsafe.supervisor import Mode
from companion.failsafe.tables import failure_table

QUAD = hummingbird()
PLANT = "sitl" if sitl_physics_available() else "test"


def hover_plant(kind: str = "test", height_m: float = 2.0):  # noqa: ANN201
    sol = failure_table()[frozenset()].solution
    plant = make_plant(
        kind, QUAD, np.array([0.0, 0.0, height_m]), np.eye(3), np.zeros(3), sol.rotor_speed_rad_s
    )
    if kind == "test":
        plant.model.dt = 5e-4  # 2 kHz is enough for the hover/transition runs
    return plant


@pytest.mark.parametrize("fail", [frozenset({3}), frozenset({0}), frozenset({1, 3}), frozenset({0, 2})])
def test_a_lost_propeller_set_is_isolated_within_10_ms(fail: frozenset[int]) -> None:
    log = fly_propeller_loss(hover_plant(), fail, t_fail_s=0.5, duration_s=0.6, stop_at_detection=True)
    assert log.detected == fail  # two opposing propellers: the thrust drop separates them from a single loss
    latency = log.detect_time_s - 0.5
    assert 0.0 < latency <= 0.010  # measured 7 ms at 1 kHz (filter 4 ms + persistence 4 ms)
    assert log.detections[0][2] == "imu"


def test_no_false_alarm_under_sensor_noise_and_manoeuvres_and_detection_still_fast() -> None:
    rng = np.random.default_rng(11)
    # 4 s of hover with a 1 m position step at 1 s (attitude manoeuvre), gyro 0.01 rad/s, accel 0.05 m/s²
    # noise
    log = fly_propeller_loss(
        hover_plant(),
        frozenset({2}),
        t_fail_s=4.0,
        duration_s=4.1,
        gyro_sigma_rad_s=0.01,
        accel_sigma_m_s2=0.05,
        rng=rng,
        stop_at_detection=True,
        ref_step_m=(1.0, np.array([1.0, 0.0, 0.0])),
    )
    assert log.detections and log.detections[0][0] >= 4.0  # nothing before the loss
    assert log.detected == frozenset({2}) and log.detect_time_s - 4.0 <= 0.012


def test_the_detector_stays_quiet_without_failure_over_many_seeds() -> None:
    for seed in range(3):
        log = fly_propeller_loss(
            hover_plant(),
            frozenset(),
            duration_s=2.0,
            gyro_sigma_rad_s=0.02,
            accel_sigma_m_s2=0.1,
            rng=np.random.default_rng(seed),
            ref_step_m=(0.2, np.array([0.5, -0.5, 0.3])),
        )
        assert log.detections == []


def test_the_esc_residual_detects_a_stopped_motor_but_not_a_detached_propeller() -> None:
    esc_only = PropellerLossParams(use_imu=False)
    stopped = fly_propeller_loss(
        hover_plant(),
        frozenset({1}),
        t_fail_s=0.5,
        duration_s=0.8,
        fault="motor",
        detector_params=esc_only,
        stop_at_detection=True,
    )
    assert stopped.detected == frozenset({1}) and stopped.detections[0][2] == "esc"
    assert stopped.detect_time_s - 0.5 <= 0.005  # 3 ESC samples at 1 kHz
    detached = fly_propeller_loss(
        hover_plant(),
        frozenset({1}),
        t_fail_s=0.5,
        duration_s=0.8,
        detector_params=esc_only,
        stop_at_detection=True,
    )
    assert detached.detections == []  # the unloaded motor keeps tracking its command: IMU residual needed


def test_a_second_failure_in_relaxed_hover_is_detected_against_the_reduced_model() -> None:
    log = fly_propeller_loss(
        hover_plant(), frozenset({3}), t_fail_s=0.5, duration_s=6.0, second_fail=(5.0, frozenset({1}))
    )
    assert [d[1] for d in log.detections] == [frozenset({3}), frozenset({1})]
    assert log.detections[1][0] - 5.0 <= 0.015
    assert log.modes[-1] is Mode.RELAXED_HOVER and not log.ground_contact


def test_detector_validates_dt_free_inputs() -> None:
    det = PropellerLossDetector(QUAD)
    out = det.step(np.zeros(3), np.array([0, 0, 9.81]), np.zeros(4), 0.001, airborne=False)
    assert out.failed == frozenset() and out.source == ""


# -- the recovery scenario (propeller loss in hover at 2 m)
# ----------------------------------------------------


@pytest.mark.parametrize("fail", [frozenset({3}), frozenset({1, 3})])
def test_propeller_loss_in_hover_at_2_m_recovers_and_holds_position(fail: frozenset[int]) -> None:
    log = fly_propeller_loss(hover_plant(PLANT), fail, t_fail_s=1.0, duration_s=26.5)
    # detected, relaxed hover entered, no ground contact
    assert log.detected == fail and log.detect_time_s - 1.0 <= 0.010
    assert [e.to_mode for e in log.events] == [Mode.RELAXED_HOVER]
    assert not log.ground_contact and log.position_m[:, 2].min() > 1.0  # from 2 m; lost ≤ 0.6 m
    # back within 0.3 m of the failure point by 5 s after the loss, and held for 20 s
    t = log.t_s
    hold = log.position_m[np.searchsorted(t, log.detect_time_s)]
    err = np.hypot(*(log.position_m[:, :2] - hold[:2]).T)
    window = (t >= 6.0) & (t <= 26.0)
    assert err[window].max() < 0.3
    assert err[t >= 10.0].max() < 0.05
    assert abs(log.position_m[t >= 10.0, 2] - hold[2]).max() < 0.1
    # spin rate about the thrust axis within 10 % of the hover solution of the failed set
    sol = failure_table()[fail].solution
    spin = log.body_rate_rad_s[t >= 10.0] @ sol.thrust_direction_B
    assert spin.mean() == pytest.approx(sol.spin_rate_rad_s, rel=0.10)


def test_without_the_failsafe_a_propeller_loss_crashes() -> None:
    log = fly_propeller_loss(
        hover_plant(PLANT), frozenset({3}), t_fail_s=1.0, duration_s=5.0, failsafe_enabled=False
    )
    assert log.ground_contact and log.t_s[-1] < 3.0  # on the floor within 2 s
