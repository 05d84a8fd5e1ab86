"""[P4] end to end ([P4] Sec. 4.11): the companion flies the P6 vehicle along x at v0 on its UWB estimate,
the UWB tag is cut when the truth crosses x = 0, and the on-board failsafe brakes (emergency hover on the
gyro dead-reckoning fed by the EKF at 10 Hz), crash-lands and cuts the motors. Embedded lockstep SITL.

Thesis experimental means (10 runs each, [P4] §5.3) as upper bounds: |v| after 2 s of emergency control
0.3 / 0.6 / 1.1 / 2.0 m/s from 0 / 1 / 2 / 4 m/s; from 8 m/s the kinetic energy at ground contact ≤ 20 % of
the initial value. A gyro bias injected at the cut drifts the vehicle as (4.28)/(4.29) predict.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from failsafe_jobs import GYRO_BIAS_RAD_S, P4_BOUNDS_M_S, ke_ratio_at_contact

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

S = 1e6
G = 9.81


def _truth_at(log, t_s: float) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    i = min(int(np.searchsorted(log.truth_t_us, round(t_s * S))), log.truth_t_us.size - 1)
    return log.truth_pos_m[i], log.truth_vel_m_s[i]


def _entries(info: dict) -> list[dict]:
    return info["failsafe"]["timeline"]


def _entry(info: dict, to: str) -> dict:
    return next(e for e in _entries(info) if e["to"] == to)


@pytest.mark.parametrize("v0", list(P4_BOUNDS_M_S))
def test_uwb_cut_in_straight_flight_brakes_within_the_thesis_bound_then_lands_and_cuts_the_motors(
        failsafe_flights, v0: float) -> None:  # noqa: ANN001
    log, info = failsafe_flights[f"p4_v{int(v0)}"]
    cut = info["cut_us"] / S
    p_cut, v_cut = info["cut_state"]
    assert abs(v_cut[0] - v0) < 0.25 and abs(p_cut[2] - 2.0) < 0.15  # flying at v0, 2 m up, at the cut
    # positioning lost 0.1 s after the last range (200 Hz: ≤ 5 ms before the cut), at the next 2 ms tick —
    # not at the EKF's 0.5 s anchor timeout
    eh = _entry(info, "emergency_hover")
    assert eh["reason"] == "positioning_lost" and eh["from"] == "normal"
    assert 0.1 - 0.0055 <= eh["t_us"] / S - cut <= 0.1 + 0.0021
    # 2 s of emergency hover, then the crash landing (c = g − 1 m/s²) until the dead-reckoned estimate is at
    # the floor (before the deadline: the drag-aware descent time from the EKF's height and vertical speed,
    # × 1.2)
    cr, idle = _entry(info, "crash_landing"), _entry(info, "idle")
    assert cr["t_us"] - eh["t_us"] == 2_000_000 and cr["reason"] == "hover_timeout"
    assert idle["reason"] == "landed" and 1.9 <= (idle["t_us"] - cr["t_us"]) / S <= 3.2
    # the thesis measure: the speed at the end of the 2 s of emergency control
    _, v2 = _truth_at(log, eh["t_us"] / S + 2.0)
    speed = math.hypot(v2[0], v2[1])
    assert speed <= P4_BOUNDS_M_S[v0], f"|v(2 s)| = {speed:.2f} m/s from {v0} m/s"
    if v0 >= 2.0:
        # not still moving along v0. This was `v2[0] < 0.0`, the documented over-braking (about −0.23 v0 without
        # the drag term); with the drag term and the flight calibration the along-track residual is ≈ 0 (seed 1:
        # +0.006 m/s from 2 m/s, −0.068 from 4 m/s) and its sign is noise
        assert v2[0] < 0.05 * v0
    # motors off: the kill, then PX4 disarmed on the floor; the crash landing ended near the floor
    assert any(n["kind"] == "kill" for n in info["failsafe"]["notes"])
    assert info["phase"] == "landed"
    assert any(e["source"] == "flight" and e["text"] == "landed and disarmed" for e in info["events"])
    contacts = [c for c in info["contacts"] if c[0] > info["cut_us"]]
    assert contacts and idle["t_us"] - 0.05 * S <= contacts[0][0] <= idle["t_us"] + 0.3 * S
    assert contacts[0][1] == "touchdown" and float(contacts[0][2].split()[1]) < 2.5  # m/s, not a crash
    assert abs(log.truth_vel_m_s[-1]).max() < 0.05 and log.truth_pos_m[-1][2] < 0.05
    # the failsafe took the setpoint stream: no position setpoint from the cut + 0.1 s until the end
    sp = log.setpoint_t_us
    assert not np.any((sp > eh["t_us"] + 25_000) & (sp < idle["t_us"]))
    assert info["failsafe"]["commands"]["set_attitude_target"] >= 0.99 * 500 * (idle["t_us"] - eh["t_us"]) / S


def _ke_check(info: dict) -> float:
    """The thesis' 8 m/s criterion: the kinetic energy at the first ground contact over the initial one, from
    the truth velocity of the last physics step before the contact (a log sample after it reads zero)."""
    _, v_cut = info["cut_state"]
    assert np.linalg.norm(v_cut) == pytest.approx(8.0, abs=0.4)
    contact = next(c for c in info["contacts"] if c[0] > info["cut_us"])
    v_hit = np.asarray(info["contact_vel"])
    # the recorded velocity is the contact's: its vertical part is the vehicle's reported impact speed
    assert -v_hit[2] == pytest.approx(float(contact[2].split()[1]), abs=0.02)
    return ke_ratio_at_contact(info)


def test_from_8_m_s_the_kinetic_energy_at_ground_contact_is_at_most_20_percent(failsafe_flights) -> None:  # noqa: ANN001
    _, info = failsafe_flights["p4_v8"]
    ratio = _ke_check(info)
    assert 0.005 < ratio <= 0.20, f"KE at contact {100 * ratio:.0f} % of the initial"  # > 0: it is read


def test_the_kinetic_energy_check_fails_on_a_broken_emergency_controller(failsafe_flights) -> None:  # noqa: ANN001
    # the same flight with the emergency controller's natural frequency 2 -> 0.05 rad/s: it barely brakes and
    # the vehicle reaches the floor at nearly its initial speed — the criterion must reject it
    _, info = failsafe_flights["p4_v8_broken"]
    ratio = _ke_check(info)
    assert ratio > 0.5, f"KE at contact {100 * ratio:.0f} % of the initial"


def test_a_gyro_bias_injected_at_the_cut_drifts_the_vehicle_as_predicted(failsafe_flights) -> None:  # noqa: ANN001
    # [P4] in closed loop: the estimator integrates the bias b into the pitch, e_θ = b t,
    # and the controller, holding the estimated pitch, accelerates the vehicle: v(t) ≈ −½ g b t² (the force
    # model (4.17) keeps the full bias, `steady_rate_error`); measured against the unbiased hover of the same
    # seed. Drag (P6 airframe) and the braking transient make it loose: within 35 %.
    log_b, info_b = failsafe_flights["p4_bias"]
    log_0, info_0 = failsafe_flights["p4_v0"]
    t_b = _entry(info_b, "emergency_hover")["t_us"] / S
    t_0 = _entry(info_0, "emergency_hover")["t_us"] / S
    assert t_b == t_0  # same seed, same cut time: the bias is the only difference
    predicted = -0.5 * G * GYRO_BIAS_RAD_S * 2.0**2  # −0.98 m/s after 2 s
    for dt in (1.0, 2.0):
        drift = _truth_at(log_b, t_b + dt)[1][0] - _truth_at(log_0, t_0 + dt)[1][0]
        expect = -0.5 * G * GYRO_BIAS_RAD_S * dt**2
        assert drift == pytest.approx(expect, rel=0.35), f"drift {drift:.3f} m/s after {dt} s"
    drift2 = _truth_at(log_b, t_b + 2.0)[1][0] - _truth_at(log_0, t_0 + 2.0)[1][0]
    assert drift2 < 0.5 * predicted  # the sign: the bias pitches the vehicle back


def test_the_detector_switches_itself_off_at_the_p6_imu_noise_and_never_fires(failsafe_flights) -> None:  # noqa: ANN001
    for name in ("p4_v0", "p4_v1", "p4_v2", "p4_v4", "p4_v8", "p4_bias"):
        _, info = failsafe_flights[name]
        fs = info["failsafe"]
        assert not fs["detector_on"] and fs["detections"] == []
        assert fs["imu_noise_at_rest"][2] == pytest.approx(0.5, rel=0.1)  # gyro z, P6 (6.24)
        assert any(n["kind"] == "detector_off" for n in fs["notes"])
