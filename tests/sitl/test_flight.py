"""Offline flights of the bundled scenarios: the thesis trajectories, logs, determinism, faults."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from sitl.flight import fly, summarise
from sitl.scenario import load_scenario
from uwbproto.flightlog import FlightLog, FlightLogError


@pytest.fixture(scope="module")
def fast_rectangle_log() -> FlightLog:
    # 3 laps: ground 3 s, take-off 3 s, move to the corner ~5 s, 3 × 8.2 s of laps
    return fly(load_scenario("fast_rectangle", {"duration_s": 38.0, "mission": {"laps": 3}}))


def test_fast_rectangle_peak_speed_is_the_thesis_3_41_m_s(fast_rectangle_log: FlightLog):
    log = fast_rectangle_log
    setpoint_peak = float(np.max(np.linalg.norm(log.setpoint_vel_m_s, axis=1)))
    assert setpoint_peak == pytest.approx(1.875 * 4.0 / 2.2, abs=1e-3)  # quintic rest-to-rest peak: 3.41 m/s
    assert log.peak_speed_m_s() == pytest.approx(3.41, abs=0.05)


def test_fast_rectangle_is_a_4_by_3_m_horizontal_rectangle_at_1_5_m(fast_rectangle_log: FlightLog):
    log = fast_rectangle_log
    flying = log.truth_t_us > 12e6
    p = log.truth_pos_m[flying]
    assert np.ptp(p[:, 0]) == pytest.approx(4.0, abs=0.15)
    assert np.ptp(p[:, 1]) == pytest.approx(3.0, abs=0.15)
    assert np.max(np.abs(p[:, 2] - 1.5)) < 0.15
    assert summarise(log).tracking_rms_m < 0.1


def test_hover_holds_its_point_and_produces_every_stream():
    log = fly(load_scenario("hover", {"duration_s": 20.0}))
    hovering = log.truth_t_us > 8e6
    err = log.truth_pos_m[hovering] - [0.0, 0.0, 1.5]
    assert np.max(np.linalg.norm(err, axis=1)) < 0.15
    assert len(log.imu_t_us) == 20_000 and np.all(np.diff(log.imu_t_us) == 1000)
    assert len(log.truth_t_us) == 4_000 and np.all(np.diff(log.truth_t_us) == 5000)
    assert len(log.uwb_t_us) == pytest.approx(4_000, abs=2)
    assert np.all(np.diff(log.uwb_t_us) > 0)
    # on the ground the accelerometer reads +g along body z (plus the P6 noise)
    ground = log.imu_t_us < 2.5e6
    assert np.mean(log.imu_accel_m_s2[ground], axis=0) == pytest.approx([0, 0, 9.81], abs=0.5)


def test_vertical_rectangle_moves_the_setpoint_at_1_m_s():
    log = fly(load_scenario("vertical_rectangle", {"duration_s": 45.0, "mission": {"laps": 2}}))
    laps = (log.setpoint_t_us > 14e6) & (log.setpoint_t_us < 40e6)
    speed = np.linalg.norm(log.setpoint_vel_m_s[laps], axis=1)
    assert np.median(speed) == pytest.approx(1.0)
    in_laps = (log.setpoint_t_us > 12e6) & (log.setpoint_t_us < 40e6)
    assert np.ptp(log.setpoint_pos_m[in_laps, 0]) == pytest.approx(3.5)
    assert np.ptp(log.setpoint_pos_m[in_laps, 2]) == pytest.approx(3.0)
    assert np.all(log.setpoint_vel_m_s[in_laps, 1] == 0.0)  # a vertical x–z rectangle
    # the truth follows, overshooting each corner where the setpoint velocity turns instantly
    flying = (log.truth_t_us > 16e6) & (log.truth_t_us < 40e6)
    assert 3.5 <= np.ptp(log.truth_pos_m[flying, 0]) < 4.0
    assert 3.0 <= np.ptp(log.truth_pos_m[flying, 2]) < 3.5


def test_the_same_seed_gives_bit_identical_log_files_and_another_seed_does_not(tmp_path: Path):
    def digest(seed: int, name: str) -> str:
        path = fly(load_scenario("outlier_burst", {"duration_s": 6.0, "seed": seed})).save(tmp_path / name)
        return hashlib.sha256(path.read_bytes()).hexdigest()

    assert digest(5, "a.npz") == digest(5, "b.npz")
    assert digest(5, "a.npz") != digest(6, "c.npz")


def test_logs_round_trip_and_foreign_files_are_refused(tmp_path: Path):
    log = fly(load_scenario("hover", {"duration_s": 4.0}))
    back = FlightLog.load(log.save(tmp_path / "x.npz"))
    for name, arr in log.arrays().items():
        assert np.array_equal(arr, getattr(back, name)), name
        assert arr.dtype == getattr(back, name).dtype
    assert back.meta["format"] == "uwb-flightlog" and back.meta["version"] == 1
    assert back.meta["vehicle"]["mass_kg"] == 0.56
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FlightLogError, match="not a flight log"):
        FlightLog.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(FlightLogError, match="no 'meta_json'"):
        FlightLog.load(tmp_path / "other.npz")


def test_scheduled_faults_act_and_are_logged():
    log = fly(load_scenario("anchor_dropout", {"duration_s": 52.0}))
    during = (log.uwb_t_us > 40.1e6) & (log.uwb_t_us < 49.9e6)
    assert set(np.unique(log.uwb_anchor[during])) == {2, 3, 4}
    after = log.uwb_t_us > 50.1e6
    assert set(np.unique(log.uwb_anchor[after])) == {0, 1, 2, 3, 4}
    kinds = [e["kind"] for e in log.meta["events"]]
    assert "fault_on" in kinds and "fault_off" in kinds


def test_propeller_loss_under_the_truth_controller_crashes():
    log = fly(load_scenario("propeller_loss"))
    assert log.meta["crashed"] is True
    crash = [e for e in log.meta["events"] if e["kind"] == "crash"]
    assert crash and crash[0]["t_us"] > 15_000_000
    # ESC telemetry: the motor without its propeller keeps turning, its current drops to the idle current
    after = log.esc_t_us > 15.01e6
    before = (log.esc_t_us > 14e6) & (log.esc_t_us < 15e6)
    assert np.mean(log.esc_current_A[after][:50, 3]) < 0.3 * np.mean(log.esc_current_A[before, 3])
