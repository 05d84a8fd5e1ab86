"""The Zenoh records decode with the docs alone: the `struct` format strings of docs/telemetry.md ("Decoding
without this project's code") unpack what `records.py` encodes, field by field, for every binary record type.

The decoder here uses only ``struct`` and the lines read from the docs (format, size, field names); the
records come from the project's encoders with float32-representable values, so every field compares exactly.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest

from companion.telemetry import records as R
from companion.telemetry.keys import Topic

DOC = Path(__file__).resolve().parents[3] / "docs" / "telemetry.md"


def _doc_formats() -> dict[str, tuple[str, int, list[str]]]:
    text = DOC.read_text(encoding="utf-8")
    section = text.split("### Decoding without this project's code", 1)[1]
    block = section.split("```text", 1)[1].split("```", 1)[0]
    out = {}
    for line in block.strip().splitlines():
        m = re.match(r"(\S+)\s+(<\S+)\s+(\d+) B\s+(.*)$", line)
        assert m, line
        fields = [f.strip() for f in m.group(4).split(";")[0].split(",")]
        out[m.group(1)] = (m.group(2), int(m.group(3)), fields)
    return out


FORMATS = _doc_formats()


def _unpack(key: str, payload: bytes, offset: int = 0) -> dict[str, object]:
    """Fields by the docs' names; ``name[n]`` fields take n values; the header comes first."""
    fmt, size, names = FORMATS[key]
    assert struct.calcsize(fmt) == size
    vals = list(struct.unpack_from(fmt, payload, offset))
    out: dict[str, object] = {}
    if fmt.startswith("<BBHI"):  # the 8-byte header
        out.update(zip(("version", "type", "body_len", "seq"), vals[:4], strict=True))
        vals = vals[4:]
    for name in names:
        m = re.match(r"(\w+)(?:\[(\d+)\])?", name)
        assert m, name
        base, n = m.group(1), m.group(2)
        if n is None:
            out[base] = vals.pop(0)
        else:
            out[base] = tuple(vals[:int(n)])
            del vals[:int(n)]
    assert not vals, (key, vals)
    return out


def test_the_docs_give_a_format_for_every_binary_topic() -> None:
    binary = {t.value for t in Topic if t is not Topic.HEALTH}
    assert binary <= set(FORMATS)
    assert FORMATS["est/state"][1] == 112 and FORMATS["traj/active"][1] == 184


def test_state_and_range_decode_from_the_docs() -> None:
    rec = R.StateRecord(time_us=12_345_678, position_m=(1.5, -2.25, 0.75), velocity_m_s=(0.5, 0.0, -0.125),
                        q_wxyz=(0.5, 0.5, -0.5, 0.5), omega_rad_s=(0.25, 0.0, -1.0),
                        cov_diag=tuple(2.0 ** -k for k in range(9)),
                        flags=R.StateFlag.INITIALISED | R.StateFlag.HEALTHY | R.StateFlag.IN_FLIGHT, anchors_active=4,
                        phase=R.EstimatorPhase(2), mode=R.EstimatorMode.A)
    payload = R.encode_state(rec, seq=41)
    d = _unpack("est/state", payload)
    assert (d["version"], d["type"], d["body_len"], d["seq"]) == (1, 1, 104, 41)
    assert d["time_us"] == 12_345_678 and d["position_m"] == (1.5, -2.25, 0.75)
    assert d["q_wxyz"] == (0.5, 0.5, -0.5, 0.5) and d["cov_diag"] == tuple(2.0 ** -k for k in range(9))
    assert d["flags"] == 0b1_0000_0011 and (d["anchors_active"], d["phase"], d["mode"]) == (4, 2, 1)
    assert R.ENCODING[Topic.STATE] == "application/octet-stream;uwb.est.state.v1"  # schema name and version

    rr = R.RangeRecord(time_us=99, anchor_id=513, range_m=4.5, innovation_m=0.125, innovation_var_m2=0.25,
                       test_ratio=0.5, accepted=False, reason=R.RangeReason(1))
    d = _unpack("uwb/range", R.encode_range(rr, seq=7))
    assert (d["type"], d["time_us"], d["anchor_id"], d["range_m"], d["test_ratio"]) == (3, 99, 513, 4.5, 0.5)
    assert (d["flags"], d["reason"]) == (0, 1)  # not accepted, rejected by the gate


def test_trajectory_setpoint_failsafe_vehicle_decode_from_the_docs() -> None:
    c = ((1.0, 0.5, 0.25, 0.0, 0.0, 0.0), (0.0, -1.0, 0.0, 0.1, 0.0, 0.0), (1.5, 0.0, 0.0, 0.0, 0.0, 0.001))
    tr = R.TrajectoryRecord(t_start_us=5_000_000, duration_s=2.5, coeffs=c, yaw_rad=0.5, segment_id=9,
                            segment_index=1, segment_count=3, kind=R.TrajectoryKind(3))
    d = _unpack("traj/active", R.encode_trajectory(tr))
    assert (d["coeffs_x"], d["coeffs_y"], d["coeffs_z"]) == c  # float64: exact
    assert (d["t_start_us"], d["duration_s"], d["segment_id"], d["segment_index"], d["segment_count"], d["kind"]) == \
        (5_000_000, 2.5, 9, 1, 3, 3)

    sp = R.SetpointRecord(time_us=1, position_m=(1.0, 2.0, 1.5), velocity_m_s=(0.25, 0.0, 0.0),
                          acceleration_m_s2=(0.0, 0.5, 0.0), yaw_rad=0.75, yaw_rate_rad_s=0.0, segment_id=9)
    d = _unpack("traj/setpoint", R.encode_setpoint(sp))
    assert d["position_m"] == (1.0, 2.0, 1.5) and d["acceleration_m_s2"] == (0.0, 0.5, 0.0) and d["segment_id"] == 9

    fs = R.FailsafeRecord(time_us=21_000_000, mode=R.FailsafeMode.CRASH_LANDING, since_us=20_500_000,
                          reason=R.FailsafeReason.HOVER_TIMEOUT, controller=R.FailsafeController.EMERGENCY_DESCENT,
                          time_left_s=1.5, descent_accel_m_s2=1.0, failed_propellers=frozenset({2}), motors_off=True)
    d = _unpack("failsafe/state", R.encode_failsafe(fs))
    assert (d["mode"], d["controller"], d["reason"]) == (3, 3, 9)
    assert (d["since_us"], d["time_left_s"], d["descent_accel_m_s2"]) == (20_500_000, 1.5, 1.0)
    assert (d["failed_propellers"], d["flags"]) == (0b100, 1)

    vr = R.VehicleRecord(time_us=3, armed=True, custom_mode=6 << 16, landed_state=R.LandedState(2),
                         link_state=R.LinkState(1), system_status=4, battery_voltage_v=12.5, battery_remaining=0.75,
                         heartbeat_age_s=0.25, system_id=2)
    d = _unpack("vehicle/status", R.encode_vehicle(vr))
    assert (d["custom_mode"], d["flags"], d["landed_state"], d["link_state"], d["system_id"]) == (6 << 16, 1, 2, 1, 2)
    assert (d["battery_voltage_v"], d["battery_remaining"], d["heartbeat_age_s"]) == (12.5, 0.75, 0.25)


def test_sched_and_event_variable_tails_decode_from_the_docs() -> None:
    tasks = (R.TaskStats("estimator", 1000.0, 999.5, 12.5, 80.0, 250.0, runs=60_000, missed_deadlines=3),
             R.TaskStats("odometry", 50.0, 50.0, 1.0, 2.0, 4.0, runs=3000))
    payload = R.encode_sched(R.SchedRecord(time_us=60_000_000, window_s=1.0, tasks=tasks))
    head = _unpack("sched/stats", payload)
    assert head["n_tasks"] == 2 and len(payload) == 24 + 44 * 2 and head["body_len"] == len(payload) - 8
    entries = [_unpack("sched/stats[i]", payload, 24 + 44 * i) for i in range(head["n_tasks"])]  # type: ignore[arg-type]
    assert [e["name"].rstrip(b"\0").decode() for e in entries] == ["estimator", "odometry"]  # type: ignore[union-attr]
    assert (entries[0]["rate_hz"], entries[0]["lateness_max_us"], entries[0]["runs"], entries[0]["missed_deadlines"]) \
        == (999.5, 250.0, 60_000, 3)

    ev = R.EventRecord(time_us=7_000_000, severity=R.Severity(2), source="failsafe", text="emergency hover: UWB lost ✓")
    payload = R.encode_event(ev)
    d = _unpack("log/event", payload)
    s, t = d["source_len"], d["text_len"]
    assert d["severity"] == 2 and len(payload) == 20 + s + t  # type: ignore[operator]
    assert payload[20:20 + s].decode() == "failsafe"  # type: ignore[operator]
    assert payload[20 + s:].decode() == "emergency hover: UWB lost ✓"  # type: ignore[operator]


@pytest.mark.parametrize("key", sorted(FORMATS))
def test_each_documented_format_has_the_documented_size(key: str) -> None:
    fmt, size, _ = FORMATS[key]
    assert struct.calcsize(fmt) == size
