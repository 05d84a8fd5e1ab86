"""`uwbproto.flightlog.load_flightlog` against the documented format (docs/flightlog.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from est_synthetic import SynthConfig, simulate, write_flightlog

from uwbproto.flightlog import FlightLogError, load_flightlog


@pytest.fixture(scope="module")
def data() -> dict:
    return simulate(SynthConfig(duration_s=2.0, seed=9))


def _write(tmp_path: Path, data: dict, name: str = "log.npz", **changes) -> Path:
    d = dict(data)
    d.update(changes)
    return write_flightlog(tmp_path / name, d)


def test_reads_every_documented_key(tmp_path: Path, data: dict) -> None:
    log = load_flightlog(_write(tmp_path, data))
    assert log.meta["format"] == "uwb-flightlog" and log.meta["version"] == 1
    assert log.imu_t_us.dtype == np.int64 and log.imu_gyro_rad_s.shape == (2001, 3)
    assert log.esc_omega_rad_s.shape[1] == 4 and log.anchors_pos_m.shape == (5, 3)
    assert log.uwb_anchor.dtype == np.int16 and log.uwb_kind.dtype == np.int8
    assert np.array_equal(log.uwb_range_m, data["uwb_range_m"])
    assert log.duration_s() == pytest.approx(2.0) and log.vehicle["mass_kg"] == 0.56


def test_rejects_another_format_and_a_newer_version(tmp_path: Path, data: dict) -> None:
    meta = dict(data["meta"], format="something-else")
    with pytest.raises(FlightLogError, match="format is 'something-else'"):
        load_flightlog(_write(tmp_path, data, meta=meta))
    meta = dict(data["meta"], version=2)
    with pytest.raises(FlightLogError, match="version 2 is newer"):
        load_flightlog(_write(tmp_path, data, meta=meta))


def test_rejects_missing_keys_bad_shapes_unequal_streams_and_disorder(tmp_path: Path, data: dict) -> None:
    d = {k: v for k, v in data.items() if k != "uwb_kind"}
    with pytest.raises(FlightLogError, match="missing array 'uwb_kind'"):
        load_flightlog(write_flightlog(tmp_path / "a.npz", d))
    with pytest.raises(FlightLogError, match="imu_gyro_rad_s"):
        load_flightlog(_write(tmp_path, data, "b.npz", imu_gyro_rad_s=data["imu_gyro_rad_s"][:, :2]))
    with pytest.raises(FlightLogError, match="same stream"):
        load_flightlog(_write(tmp_path, data, "c.npz", imu_accel_m_s2=data["imu_accel_m_s2"][:-1]))
    t = data["imu_t_us"].copy()
    t[[10, 11]] = t[[11, 10]]
    with pytest.raises(FlightLogError, match="time order"):
        load_flightlog(_write(tmp_path, data, "d.npz", imu_t_us=t))
    with pytest.raises(FlightLogError, match="dtype"):
        load_flightlog(_write(tmp_path, data, "e.npz", uwb_range_m=data["uwb_range_m"].astype(np.float32)))
    with pytest.raises(FlightLogError, match="outside the 5 anchors"):
        load_flightlog(_write(tmp_path, data, "f.npz", uwb_anchor=(data["uwb_anchor"] + 5).astype(np.int16)))


def test_rejects_files_that_are_not_flight_logs(tmp_path: Path) -> None:
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    with pytest.raises(FlightLogError, match="cannot read"):
        load_flightlog(tmp_path / "x.npz")
    np.savez(tmp_path / "y.npz", a=np.zeros(3))
    with pytest.raises(FlightLogError, match="no 'meta_json'"):
        load_flightlog(tmp_path / "y.npz")
    np.savez(tmp_path / "z.npz", meta_json=np.frombuffer(json.dumps([1, 2]).encode(), dtype=np.uint8))
    with pytest.raises(FlightLogError, match="JSON object"):
        load_flightlog(tmp_path / "z.npz")


def test_empty_streams_are_allowed(tmp_path: Path, data: dict) -> None:
    empty = {k: v[:0] for k, v in data.items() if k.startswith("setpoint_")}
    log = load_flightlog(_write(tmp_path, data, **empty))
    assert log.setpoint_t_us.shape == (0,) and log.setpoint_pos_m.shape == (0, 3)


def test_reads_the_vehicle_core_writer(tmp_path: Path) -> None:
    sitl = pytest.importorskip("sitl.flight")
    from sitl.scenario import load_scenario
    log = sitl.fly(load_scenario("hover", {"duration_s": 1.0}))
    path = tmp_path / "sitl.npz"
    log.save(path)
    ours = load_flightlog(path)
    assert ours.meta["scenario"] == "hover"
    assert np.array_equal(ours.imu_accel_m_s2, log.imu_accel_m_s2)
    assert np.array_equal(ours.uwb_t_us, log.uwb_t_us) and np.array_equal(ours.anchors_pos_m,
                                                                          log.anchors_pos_m)
