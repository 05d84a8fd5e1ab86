"""The emulated PX4's ULog logs: one .ulg per armed period that pyulog (PX4's reader) reads, in PX4's frames, with
the vehicle's parameters in the header; the writer refuses malformed definitions."""

from __future__ import annotations

import io
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from pyulog import ULog

from sitl.mavlink.vehicle_interface import ImuSample, VehicleSnapshot
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario
from sitl.testing import LockstepGcs
from sitl.ulog import ULOG_MAGIC, ULogWriter, VehicleLogger

#: the estimate vs the simulated truth in a calm hover flight (measured max 0.17 m horizontal, 0.19 m vertical)
POSITION_TOLERANCE_M = 0.3


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """Arm, take off, hover 3 s, land, disarm — with a log folder."""
    log_dir = tmp_path_factory.mktemp("ulog")
    gcs = LockstepGcs(SitlInstance(load_scenario("sitl_default"), log_dir=log_dir))
    gcs.record(100.0)
    gcs.fly_to_hold()
    gcs.run(3.0)
    gcs.command(mav.MAV_CMD_NAV_LAND, *([math.nan] * 7))
    assert gcs.run(40.0, until=lambda: not gcs.stack.cmdr.armed)
    gcs.run(1.0)
    return SimpleNamespace(gcs=gcs, log_dir=log_dir, track=gcs.track())


def test_one_armed_period_writes_one_ulog_that_pyulog_reads(flight: SimpleNamespace):
    files = sorted(flight.log_dir.glob("*.ulg"))
    assert [f.name for f in files] == ["log_000.ulg"]
    assert files[0].read_bytes()[:7] == ULOG_MAGIC
    ulog = ULog(str(files[0]))
    counts = {d.name: len(d.data["timestamp"]) for d in ulog.data_list}
    assert set(counts) == {"vehicle_local_position", "vehicle_attitude", "sensor_combined", "actuator_outputs",
                           "vehicle_status"}
    (t_arm, _), (t_disarm, _) = flight.track.armed[1], flight.track.armed[2]
    armed_s = t_disarm - t_arm
    # PX4's default intervals: 100 ms, 50 ms, 10 ms (sensor_combined, logged below its full rate), 100 ms
    for name, rate_hz in (("vehicle_local_position", 10), ("vehicle_attitude", 20), ("sensor_combined", 100),
                          ("actuator_outputs", 10)):
        assert counts[name] == pytest.approx(armed_s * rate_hz, abs=2), name
    assert ulog.start_timestamp == pytest.approx(t_arm * 1e6, abs=1_000)
    assert ulog.last_timestamp == pytest.approx(t_disarm * 1e6, abs=1_000)
    assert ulog.msg_info_dict["sys_name"] == "PX4" and ulog.msg_info_dict["ver_hw"] == "PX4_SITL"
    status = ulog.get_dataset("vehicle_status").data
    assert status["arming_state"][0] == 2 and status["arming_state"][-1] == 1  # ARMED ... DISARMED
    raw = status["nav_state"].tolist()
    nav = [n for i, n in enumerate(raw) if i == 0 or n != raw[i - 1]]
    assert nav == [4, 17, 4, 18, 4]  # armed in Hold, takeoff, Hold, land, Hold after the disarm
    assert any("opening log file" in m.message for m in ulog.logged_messages)


def test_local_position_is_the_flight_in_ned_within_tolerance(flight: SimpleNamespace):
    ulog = ULog(str(flight.log_dir / "log_000.ulg"))
    lp = ulog.get_dataset("vehicle_local_position").data
    t_s = lp["timestamp"] * 1e-6
    tr = flight.track
    east, north, up = (np.interp(t_s, tr.t_s, tr.position_m[:, i]) for i in range(3))
    err_xy = np.hypot(lp["x"] - north, lp["y"] - east)  # NED: x north, y east, z down
    err_z = np.abs(lp["z"] + up)
    assert float(np.max(-lp["z"])) > 2.2  # took off to about MIS_TAKEOFF_ALT = 2.5 m (truth peaks at 2.76 m)
    assert float(err_xy.max()) < POSITION_TOLERANCE_M and float(err_z.max()) < POSITION_TOLERANCE_M
    q = ulog.get_dataset("vehicle_attitude").data
    norm = np.sqrt(sum(q[f"q[{i}]"] ** 2 for i in range(4)))
    assert np.allclose(norm, 1.0, atol=1e-5)
    acc = ulog.get_dataset("sensor_combined").data
    assert float(np.median(acc["accelerometer_m_s2[2]"])) == pytest.approx(-9.81, abs=0.3)  # FRD: z down, -g
    out = ulog.get_dataset("actuator_outputs").data
    assert set(out["noutputs"].tolist()) == {4}
    assert 0.2 < float(np.median(out["output[0]"])) < 0.9


def test_the_header_holds_the_vehicles_parameters(flight: SimpleNamespace):
    ulog = ULog(str(flight.log_dir / "log_000.ulg"))
    params = flight.gcs.instance.params
    assert set(ulog.initial_parameters) == set(params.names)
    for name in params.names:
        want = params.get(name)
        got = ulog.initial_parameters[name]
        if params.spec(name).ptype == "INT32":
            assert got == want and isinstance(got, int), name
        else:
            assert got == pytest.approx(float(np.float32(want)), rel=1e-7), name
    assert ulog.initial_parameters["MAV_SYS_ID"] == 1


def _snapshot(t_us: int, armed: bool) -> VehicleSnapshot:
    return VehicleSnapshot(time_us=t_us, armed=armed, position_enu_m=(1.0, 2.0, 3.0),
                           imu=ImuSample(t_us, (0.1, 0.2, 0.3), (0.0, 0.0, 9.81)), actuator_outputs=(0.5,) * 4)


class _FakeStack:
    def __init__(self) -> None:
        self.cmdr = SimpleNamespace(armed=False)

    def snapshot(self, t_us: int) -> VehicleSnapshot:
        return _snapshot(t_us, self.cmdr.armed)


def _params() -> object:
    from sitl.mavlink.params import ParameterTable
    return ParameterTable.load()


def test_each_armed_period_gets_its_own_numbered_log_and_numbering_survives_a_restart(tmp_path: Path):
    params = _params()
    stack = _FakeStack()
    logger = VehicleLogger(tmp_path, params)
    for t in range(0, 3_000_000, 1_000):
        stack.cmdr.armed = 500_000 <= t < 1_000_000 or 2_000_000 <= t < 2_500_000
        logger.on_step(t, stack)
    assert [p.name for p in logger.written] == ["log_000.ulg", "log_001.ulg"] and logger.errors == 0
    first = ULog(str(tmp_path / "log_000.ulg"))
    lp = first.get_dataset("vehicle_local_position").data
    assert len(lp["x"]) == 6  # 5 at 10 Hz + the last one at disarm
    assert lp["x"][0] == 2.0 and lp["y"][0] == 1.0 and lp["z"][0] == -3.0  # ENU -> NED
    gyro = first.get_dataset("sensor_combined").data
    assert (gyro["gyro_rad[0]"][0], gyro["gyro_rad[1]"][0], gyro["gyro_rad[2]"][0]) == pytest.approx(
        (0.1, -0.2, -0.3))  # FLU -> FRD
    again = VehicleLogger(tmp_path, params)
    stack.cmdr.armed = True
    again.on_step(3_000_000, stack)
    assert again.current is not None and again.current.name == "log_002.ulg"
    assert [p.name for p in again.closed_logs()] == ["log_000.ulg", "log_001.ulg"]
    assert again.close() == tmp_path / "log_002.ulg" and again.erase() == 3 and not list(tmp_path.glob("*.ulg"))


def test_an_unwritable_log_folder_stops_logging_not_the_vehicle(tmp_path: Path):
    stack = _FakeStack()
    logger = VehicleLogger(tmp_path, _params())
    logger.log_dir = tmp_path / "gone" / "deeper"  # removed under the running vehicle
    stack.cmdr.armed = True
    logger.on_step(0, stack)
    assert logger.errors == 1 and "FileNotFoundError" in logger.last_error and logger.current is None


def test_the_writer_refuses_malformed_definitions():
    w = ULogWriter(io.BytesIO(), 0)
    with pytest.raises(ValueError, match="first field"):
        w.add_format("bad", [("float", "x")])
    with pytest.raises(ValueError, match="bad field"):
        w.add_format("bad", [("uint64_t", "timestamp"), ("quaternion", "q")])
    with pytest.raises(ValueError, match="16 characters"):
        w.add_parameter("A_VERY_LONG_PARAMETER", 1, is_int=True)
    w.add_format("ok", [("uint64_t", "timestamp"), ("float[2]", "v")])
    msg_id = w.subscribe("ok")
    with pytest.raises(RuntimeError, match="after the data section"):
        w.add_info("char", "sys_name", "PX4")
    with pytest.raises(KeyError):
        w.subscribe("missing")
    w.write(msg_id, (5, 1.0, 2.0))
    with pytest.raises(ValueError):
        ULogWriter(io.BytesIO(), -1)


def test_serve_with_an_unusable_log_folder_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture):
    from sitl.cli import main as cli_main

    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("")
    assert cli_main(["serve", "--log-dir", str(not_a_dir / "logs"), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uwb-sitl: error: --log-dir") and err.endswith("Not a directory") and "\n" not in err
