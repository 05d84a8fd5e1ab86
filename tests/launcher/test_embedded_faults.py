"""Faults in the embedded closed loop: losing the vehicle link, losing the UWB stream, bad input from the
vehicle. The companion reports, flags and survives; the failsafe acts on the flags (tests/companion/failsafe_e2e)."""

from __future__ import annotations

import numpy as np
import pytest
from launcher_jobs import BAD_INPUT_T0_S, LINK_CUT, UWB_OFF, BadInputPipe

from companion.runtime.summary import summarize
from companion.telemetry import StateFlag

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

S = 1_000_000


def _events(info: dict, source: str, contains: str) -> list[float]:
    return [e["t_us"] / S for e in info["events"] if e["source"] == source and contains in e["text"]]


def _between(log, t0_s: float, t1_s: float) -> np.ndarray:  # noqa: ANN001
    t = log.est_loop_t_us
    return (t >= t0_s * S) & (t < t1_s * S)


def test_losing_the_vehicle_link_is_reported_flagged_and_the_estimate_resumes(flights) -> None:
    log, info = flights["link_cut"]
    cut0, cut1 = LINK_CUT[0], LINK_CUT[0] + LINK_CUT[1]
    lost = _events(info, "link", "vehicle link lost")
    back = _events(info, "link", "vehicle link back")
    # declared lost exactly 3 s after the last HEARTBEAT before the cut (1 Hz heartbeats)
    assert len(lost) == 1 and cut0 + 2.0 <= lost[0] <= cut0 + 3.01
    assert len(back) == 1 and cut1 <= back[0] <= cut1 + 1.01
    # reported unhealthy at the next health evaluation after the cut (5 Hz), because the IMU stopped
    stale_ev = _events(info, "estimator", "estimate unhealthy: IMU stale")
    assert stale_ev and cut0 < stale_ev[0] <= cut0 + 0.21
    # from the cut on the IMU is stale, then the link is lost: never healthy, the filter time frozen — until the
    # cut ends (the IMU flows again at cut1; the link is declared back at the next HEARTBEAT, up to 1 s later)
    stale = _between(log, cut0 + 0.05, min(cut1, back[0]) - 0.01)
    assert np.all(log.est_flags[stale] & StateFlag.IMU_STALE)
    assert not np.any(log.est_flags[stale] & StateFlag.HEALTHY)
    assert np.all(log.est_t_us[stale] <= cut0 * S + 1000)
    lost_sel = _between(log, lost[0] + 0.01, back[0] - 0.01)
    assert lost_sel.sum() >= 100 and np.all(log.est_flags[lost_sel] & StateFlag.VEHICLE_LINK_LOST)
    # no ODOMETRY while the estimate is stale; it resumes with the link
    od = log.odom_t_us
    assert not np.any((od > cut0 * S + 100_000) & (od < back[0] * S))
    assert np.any((od > back[0] * S) & (od < (back[0] + 1.0) * S))
    # after the link is back: fresh filter time, healthy again within 2 s, accurate again
    after = _between(log, back[0] + 2.0, back[0] + 4.0)
    assert np.all(log.est_loop_t_us[after] - log.est_t_us[after] <= 2000)
    assert np.all(log.est_flags[after] & StateFlag.HEALTHY) and not np.any(log.est_flags[after] &
                                                                          StateFlag.VEHICLE_LINK_LOST)
    s = summarize(log, ((back[0] + 2.0) * S, (back[0] + 4.0) * S))
    assert max(s.estimation.rms) < 0.1, s.text()
    assert info["counts"]["estimator_resets"].get("imu_gap", 0) == 1  # the gap re-initialised the filter
    # the failsafe's slot saw positioning lost at the cut and back after the link returned
    fs = info["failsafe"]["transitions"]
    off = [t / S for (t, ok, _link, _h) in fs if not ok and t / S > 9.0]
    on = [t / S for (t, ok, _link, _h) in fs if ok and t / S > cut0]
    assert off and cut0 <= off[0] <= cut0 + 0.05
    assert ("lost" in {link for (_t, _ok, link, _h) in fs}) and on and back[0] <= on[0] <= back[0] + 2.0
    # PX4 left OFFBOARD on the offboard loss; the companion abandoned the plan and landed the vehicle
    assert info["phase"] == "interrupted" and "left OFFBOARD" in info["reason"]
    assert _events(info, "flight", "vehicle on the ground after the interruption")


def test_losing_the_uwb_stream_flags_the_estimate_unhealthy_and_it_recovers(flights) -> None:
    log, info = flights["uwb_off"]
    off0, off1 = UWB_OFF[0], UWB_OFF[0] + UWB_OFF[1]
    bad = [t for t in _events(info, "estimator", "estimate unhealthy") if t >= off0]
    assert bad and off0 + 0.5 <= bad[0] <= off0 + 0.75  # anchor timeout 0.5 s, health at 5 Hz
    assert "no_ranges" in next(e["text"] for e in info["events"] if e["t_us"] == round(bad[0] * S))
    during = _between(log, bad[0] + 0.01, off1)
    assert during.sum() >= 100
    assert np.all(log.est_flags[during] & StateFlag.NO_RANGES)
    assert not np.any(log.est_flags[during] & StateFlag.HEALTHY)
    h = (log.health_t_us > bad[0] * S) & (log.health_t_us < off1 * S)
    assert h.sum() >= 5 and not np.any(log.health_healthy[h]) and np.all(log.health_active[h] == 0)
    good = [t for t in _events(info, "estimator", "estimate healthy") if t > off1]
    assert good and good[0] <= off1 + 1.0
    # the failsafe's slot got positioning_ok = False while the link stayed up (its input for [P4])
    fs = [(t / S, ok, link) for (t, ok, link, _h) in info["failsafe"]["transitions"] if t / S > off0]
    assert fs[0][1] is False and fs[0][2] == "connected" and off0 + 0.5 <= fs[0][0] <= off0 + 0.75
    assert any(ok for (_t, ok, _l) in fs[1:])
    # dead reckoning on IMU + drag model for 2 s, then the ranges pull it back
    s_drift = summarize(log, (round(off0 * S), round(off1 * S)))
    assert max(s_drift.estimation.max_abs) < 0.15, s_drift.text()  # 55 mm for seed 1
    s_after = summarize(log, (round((off1 + 2.0) * S), round((off1 + 4.0) * S)))
    assert max(s_after.estimation.rms) < 0.05, s_after.text()
    assert info["phase"] == "landed"


def test_bad_input_from_the_vehicle_is_counted_and_survived(flights) -> None:
    log, info = flights["bad_input"]
    inj = info["injected"]
    P = BadInputPipe
    assert inj == {"nan": P.N_NAN, "wrong_sysid": P.N_SYSID, "out_of_order": P.N_OLD, "duplicate": P.N_DUP,
                   "flood": P.N_ATT, "garbage": P.N_GARBAGE}
    rej = info["counts"]["link_rejected"]
    assert rej["nan"] == P.N_NAN                  # NaN accelerometer fields
    assert rej["wrong_sysid"] == P.N_SYSID        # heartbeats and IMU of system 42
    assert rej["out_of_order"] == P.N_OLD         # IMU stamps 200 ms in the past
    assert rej["duplicate"] == P.N_DUP            # the same IMU frame again and again
    assert rej["flood"] >= P.N_ATT - 60           # ATTITUDE burst beyond the token bucket (50 + refill)
    garbage = sum(rej.get(k, 0) for k in ("bad_crc", "bad_header", "truncated", "unknown_id"))
    assert garbage >= P.N_GARBAGE // 2
    # none of it reached the filter: no estimator rejection but the ordinary UWB gate, no reset
    assert set(info["counts"]["estimator_rejected"]) <= {"uwb:gate"}
    assert info["counts"]["estimator_resets"] == {}
    assert info["phase"] == "landed"
    s = summarize(log)
    assert max(s.estimation.std[:2]) <= 0.036 and s.estimation.std[2] <= 0.053, s.text()
    sel = _between(log, BAD_INPUT_T0_S, BAD_INPUT_T0_S + 6.0)
    assert np.mean((log.est_flags[sel] & StateFlag.HEALTHY) > 0) >= 0.9
