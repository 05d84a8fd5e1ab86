"""[P3] end to end ("propeller loss in hover at 2 m"): the companion flies the P3 Hummingbird on its
UWB estimate; a propeller (or two opposing ones) comes off at 12 s; the detector (IMU residual at 250 Hz, the
commanded motor speeds from PX4's SERVO_OUTPUT_RAW) isolates it, the supervisor enters the relaxed hover and
the companion flies it with per-motor thrust (MOTOR_THRUST_SETPOINT, 500 Hz) on the EKF's estimate, holding
the failure point. Embedded lockstep SITL; a run with the failsafe off crashes."""

from __future__ import annotations

import numpy as np
import pytest
from failsafe_jobs import P3_FAIL_S, spin_about_n

from companion.failsafe import failure_table

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

S = 1e6


@pytest.mark.parametrize(("job", "failed"), [("p3_single", frozenset({3})),
                                             ("p3_opposing", frozenset({1, 3}))])
def test_a_propeller_loss_in_hover_is_detected_and_the_relaxed_hover_holds_the_failure_point(
        failsafe_flights, job: str, failed: frozenset[int]) -> None:  # noqa: ANN001
    log, info = failsafe_flights[job]
    fs = info["failsafe"]
    t_fail = info["fail_us"] / S
    assert t_fail == P3_FAIL_S and fs["detector_on"]
    # detected: the right set, once, within 12 ms (250 Hz: 4 ms samples, 4 ms filter, 4 ms persistence)
    (det,) = fs["detections"]
    assert frozenset(det["propellers"]) == failed and det["source"] == "imu"
    latency = det["t_us"] / S - t_fail
    assert 0.0 < latency <= 0.012
    # relaxed hover entered at the next failsafe tick, and never left
    (rh,) = [e for e in fs["timeline"] if e["to"] == "relaxed_hover"]
    assert rh["reason"] == "propeller_lost" and 0.0 <= rh["t_us"] / S - det["t_us"] / S <= 0.0021
    assert fs["timeline"][-1]["to"] == "relaxed_hover"
    assert fs["commands"]["motor_thrust_setpoint"] >= 0.99 * 500 * (log.truth_t_us[-1] / S - rh["t_us"] / S)
    # no ground contact; horizontal position within 0.3 m of the failure point from 5 s on, for 20 s
    t = log.truth_t_us / S
    p = log.truth_pos_m
    p_fail = np.array(info["fail_state"])
    after = t >= t_fail
    assert not [c for c in info["contacts"] if c[0] > info["fail_us"]] and p[after, 2].min() > 0.8
    horiz = np.hypot(p[:, 0] - p_fail[0], p[:, 1] - p_fail[1])
    hold = (t >= t_fail + 5.0) & (t <= t_fail + 25.0)
    assert t[hold][-1] - t[hold][0] >= 19.99 and horiz[hold].max() < 0.3
    assert abs(p[hold, 2] - p_fail[2]).max() < 0.3  # the height is held too (air-relative rotor speeds)
    # the spin about the thrust axis: within 10 % of the hover solution (19.86 rad/s single, 24.52 opposing)
    w_bar = failure_table()[failed].solution.spin_rate_rad_s
    w = spin_about_n(log, failed, t_fail + 5.0, t_fail + 25.0)
    assert abs(w - w_bar) <= 0.1 * abs(w_bar), f"spin {w:.2f} rad/s vs {w_bar:.2f}"


def test_without_the_failsafe_the_same_loss_crashes(failsafe_flights) -> None:  # noqa: ANN001
    log, info = failsafe_flights["p3_off"]
    assert info["failsafe"] is None
    t_fail = info["fail_us"] / S
    crash = [c for c in info["contacts"] if c[0] > info["fail_us"]]
    assert crash and crash[0][1] == "crash" and crash[0][0] / S - t_fail < 2.0
    speed = float(crash[0][2].split()[1])  # "impact 6.54 m/s"
    assert speed > 3.0
