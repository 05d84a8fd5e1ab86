"""Embedded lockstep closed loop: the emulated PX4 flies on the companion's ODOMETRY (external vision, GPS
off) while the companion estimates, commands and logs. Thesis bounds ([P6] §6.2: the hover and the fast
rectangle) on the estimation error against the simulation's ground truth; the tracking error is measured and reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from launcher_jobs import HOVER_S

from companion.runtime.flightlog import load_log
from companion.runtime.summary import evaluation_window_us, plot, summarize
from companion.telemetry import StateFlag

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


def _tasks(info: dict) -> dict[str, dict]:
    return {s["name"]: s for s in info["scheduler"]}


def test_hover_60_s_on_the_companion_estimate_meets_the_thesis_bounds(flights, tmp_path: Path) -> None:
    log, info = flights["hover60"]
    assert info["phase"] == "landed", info["reason"]
    win = evaluation_window_us(log)
    assert win is not None and (win[1] - win[0]) == pytest.approx(HOVER_S * 1e6, abs=1)
    s = summarize(log)
    e = s.estimation
    assert e is not None and e.n >= 5990  # 100 Hz over 60 s
    # T6.6: per-axis std <= 36 mm horizontal / 53 mm vertical, |mean| <= 50 mm
    assert e.std[0] <= 0.036 and e.std[1] <= 0.036 and e.std[2] <= 0.053, s.text()
    assert max(abs(m) for m in e.mean) <= 0.050, s.text()
    # the unbiased simulation beats the thesis, as in the offline replays (tests/companion/estimation)
    assert max(e.std) < 0.025, s.text()
    assert min(s.within_3sigma) >= 0.99
    # tracking error reported (truth - reference): PX4's cascaded position control on our estimate
    assert s.tracking is not None and s.tracking_reference == "truth"
    assert 0.0 < s.tracking_norm_rms_m < 0.25 and s.tracking_norm_max_m < 0.6, s.text()
    assert info["counts"]["estimator_resets"] == {}
    # every sample healthy and in flight during the hover
    sel = (log.est_t_us >= win[0]) & (log.est_t_us <= win[1])
    flags = log.est_flags[sel]
    assert np.all(flags & StateFlag.INITIALISED) and np.all(flags & StateFlag.IN_FLIGHT)
    assert np.mean((flags & StateFlag.HEALTHY) > 0) >= 0.97
    assert not np.any(flags & (StateFlag.VEHICLE_LINK_LOST | StateFlag.IMU_STALE))
    png = plot(log, tmp_path / "hover.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_after_touchdown_the_estimate_stays_on_the_floor(flights) -> None:
    # the flight -> ground transition resets the velocity (mm_accel.touchdown); measuring it instead lifted the
    # estimate 0.15-0.2 m at every landing (the descent's height-velocity correlation)
    log, info = flights["hover60"]
    (td,) = [e["t_us"] for e in info["events"] if e["text"] == "touchdown: estimator in ground mode"]
    sel = log.est_t_us >= td
    truth = np.interp(log.est_t_us[sel], log.truth_t_us, log.truth_pos_m[:, 2])
    # bound 0.09 m: the ground mode starts while the truth is still ~8 cm up and sinking, so the estimate trails it
    # by up to 8.3 cm for an instant (measured with the reported-noise profile and 2 ms lockstep blocks; 0.08 m
    # held with the thesis tuning and per-step wakes)
    assert sel.sum() > 100 and np.abs(log.est_pos_m[sel, 2] - truth).max() < 0.09


def test_hover_rates_lateness_and_odometry_age_in_lockstep(flights) -> None:
    log, info = flights["hover60"]
    t = _tasks(info)
    assert t["estimator"]["rate_hz"] == pytest.approx(1000.0, rel=0.005)
    assert t["estimator"]["runs"] >= 1000 * 75 and t["estimator"]["missed"] == 0
    for name, hz in (("odometry", 50.0), ("setpoint", 50.0), ("health", 5.0), ("state", 100.0),
                     ("failsafe", 50.0), ("vehicle", 10.0)):
        assert t[name]["rate_hz"] == pytest.approx(hz, rel=0.01), name
        assert t[name]["missed"] == 0 and t[name]["lateness_max_us"] == 0.0, name  # virtual time
    # the failsafe's slot runs at 50 Hz with the signals it needs; positioning stays OK through the hover
    fs = info["failsafe"]
    assert fs["steps"] == t["failsafe"]["runs"] and fs["max_imu_age_s"] <= 0.0011
    win = evaluation_window_us(log)
    in_hover = [ok for (tt, ok, _link, _h) in fs["transitions"] if win[0] <= tt <= win[1]]
    assert all(in_hover)
    # an IMU sample waits at most one physics step (1 ms) for the filter in lockstep
    assert t["estimator"]["lateness_max_us"] <= 1000.0
    s = summarize(log)
    assert s.odometry_rate_hz == pytest.approx(50.0, rel=0.005)
    assert s.odometry_age_p99_us <= 2000.0
    assert all(r["ok"] for r in info["link_rates"].values()), info["link_rates"]
    assert info["link_rates"]["HIGHRES_IMU"]["measured_hz"] == pytest.approx(1000.0, rel=0.01)
    assert info["counts"]["link_rejected"] == {} or set(info["counts"]["link_rejected"]) <= {"no_vehicle"}
    assert "imu_dropped_in_queue" not in info["counts"]["runtime"]
    # the log shows PX4 in OFFBOARD for the whole pattern (custom_mode main mode 6)
    win = evaluation_window_us(log)
    sel = (log.vehicle_t_us > win[0] + 200_000) & (log.vehicle_t_us < win[1])
    assert np.all((log.vehicle_custom_mode[sel] >> 16) & 0xFF == 6) and np.all(log.vehicle_armed[sel])


def test_fast_rectangle_3_laps_meets_the_thesis_bounds(flights) -> None:
    log, info = flights["rect3"]
    assert info["phase"] == "landed", info["reason"]
    laps = [leg for leg in log.meta["legs"] if leg["kind"] == "pattern"]
    assert len(laps) == 12 and all(leg["flown"] for leg in laps)
    s = summarize(log)
    e = s.estimation
    assert e is not None and (s.window_us[1] - s.window_us[0]) == pytest.approx(3 * 8.2e6, abs=2)
    # T6.8: std <= 123 mm, |mean| <= 60 mm
    assert max(e.std) <= 0.123 and max(abs(m) for m in e.mean) <= 0.060, s.text()
    assert max(e.std) < 0.05, s.text()
    assert min(s.within_3sigma) >= 0.98
    win = s.window_us
    sel = (log.setpoint_t_us >= win[0]) & (log.setpoint_t_us <= win[1])
    speed = np.linalg.norm(log.setpoint_vel_m_s[sel], axis=1)
    assert speed.max() == pytest.approx(3.41, abs=0.02)  # quintic 4 m / 2.2 s edges, [P6] §6.2
    # the truth reaches the far corners (the vehicle really flies the 4 x 3 m rectangle)
    tsel = (log.truth_t_us >= win[0]) & (log.truth_t_us <= win[1])
    span = np.ptp(log.truth_pos_m[tsel], axis=0)
    assert span[0] == pytest.approx(4.0, abs=0.5) and span[1] == pytest.approx(3.0, abs=0.5)
    assert s.tracking is not None and s.tracking_norm_rms_m < 0.4, s.text()
    assert info["counts"]["estimator_resets"] == {}


def test_the_same_seed_gives_a_byte_identical_log_and_another_seed_does_not(flights) -> None:
    a, b, c = (flights[k][0] for k in ("det_a", "det_b", "det_c"))
    assert a.path.read_bytes() == b.path.read_bytes()
    assert a.est_t_us.size > 1000 and np.array_equal(a.est_pos_m, b.est_pos_m)
    assert not np.array_equal(a.est_pos_m[-500:], c.est_pos_m[-500:])
    # with Zenoh publishing too (the default of uwb-companion fly): the session is opened before virtual time
    # starts and everything logged is taken before its (wall-clock) close
    # (the runs listen on different ports under different prefixes: only that part of the metadata differs)
    ta, tb = (flights[k][0] for k in ("det_ta", "det_tb"))
    assert ta.arrays.keys() == tb.arrays.keys()
    assert all(np.array_equal(ta.arrays[k], tb.arrays[k], equal_nan=ta.arrays[k].dtype.kind == "f")
               for k in ta.arrays)
    ma, mb = ({k: v for k, v in m.meta.items() if k != "config"} for m in (ta, tb))
    assert ma == mb and ta.meta["config"]["flight"] == tb.meta["config"]["flight"]
    assert ta.meta["config"]["telemetry"]["listen"] != tb.meta["config"]["telemetry"]["listen"]
    assert ta.meta["config"]["companion"]["telemetry"] is True and ta.est_t_us.size > 1000


def test_the_flight_log_is_what_the_readme_documents(flights) -> None:
    log, _ = flights["hover60"]
    reread = load_log(log.path)
    assert reread.meta["format"] == "uwb-companion-log" and reread.meta["run"]["mode"] == "embedded"
    assert [a["id"] for a in reread.meta["anchors"]] == [0, 1, 2, 3, 4]
    assert {s["name"] for s in reread.meta["scheduler"]} >= {"estimator", "odometry", "setpoint", "health",
                                                              "state", "vehicle", "failsafe", "sched"}
    texts = [e["text"] for e in reread.events]
    assert "take-off complete" in texts and "OFFBOARD" in texts and "landed and disarmed" in texts
    # truth at 200 Hz from the simulation, estimate at 100 Hz, setpoints at 50 Hz, all in vehicle time
    assert np.all(np.diff(reread.truth_t_us) == 5000)
    assert np.median(np.diff(reread.est_loop_t_us)) == 10_000
    assert np.median(np.diff(reread.setpoint_t_us)) == 20_000


def test_the_c_estimator_backend_flies_the_closed_loop_within_the_same_bounds(flights) -> None:
    """`--estimator c` (firmware_port's float32 C99 EKF through ctypes) in the embedded closed loop."""
    log, info = flights["hover_c"]
    assert info["phase"] == "landed", info["reason"]
    s = summarize(log)
    e = s.estimation
    assert e is not None and e.n >= 2990
    assert e.std[0] <= 0.036 and e.std[1] <= 0.036 and e.std[2] <= 0.053, s.text()
    assert max(abs(m) for m in e.mean) <= 0.050, s.text()
    assert max(e.std) < 0.025, s.text()  # as good as the Python reference in the same flight
    assert info["counts"]["estimator_resets"] == {}
    # the same first 30 s of hover as the Python backend, to float32 precision on the estimate
    ref, _ = flights["hover60"]
    n = min(len(ref.est_t_us), len(log.est_t_us)) // 4
    assert np.array_equal(ref.est_t_us[:n], log.est_t_us[:n])
    assert np.max(np.abs(ref.est_pos_m[:n] - log.est_pos_m[:n])) < 0.01
