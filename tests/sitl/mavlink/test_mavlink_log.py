"""MAVLink's log protocol on the emulated PX4 (PX4's mavlink_log_handler behaviour), with pymavlink as the GCS on
the vehicle's in-memory link: list, download byte for byte, partial reads, end and erase."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from sitl.mavlink.log_service import LOG_DATA_CHUNK_BYTES
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario
from sitl.testing import LockstepGcs

ACCEPTED = 0


@pytest.fixture
def gcs(tmp_path: Path) -> LockstepGcs:
    """A vehicle with a log folder and two finished logs (armed on the ground 1 s, then 2 s, disarmed)."""
    g = LockstepGcs(SitlInstance(load_scenario("sitl_default"), log_dir=tmp_path))
    assert g.run(3.0, until=lambda: g.stack.home_m is not None)
    for unused_p3, hold_s in ((0, 1.0), (1, 2.0)):  # another (unused) param3: not a retry of the first commands
        t0 = g.now_us
        g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, unused_p3)
        g.run(hold_s)
        g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, unused_p3)
        g.run(0.5)
        assert g.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, t0) == [ACCEPTED, ACCEPTED]
    assert [p.name for p in g.instance.logger.closed_logs()] == ["log_000.ulg", "log_001.ulg"]
    return g


def _entries(g: LockstepGcs, start: int = 0, end: int = 0xFFFF) -> list:
    t0 = g.now_us
    g.send(mav.MAVLink_log_request_list_message(1, 1, start, end))
    g.run(0.1)
    return [r.msg for r in g.messages("LOG_ENTRY", "gcs", t0)]


def _download(g: LockstepGcs, log_id: int, ofs: int = 0, count: int = 0xFFFFFFFF, seconds: float = 2.0) -> list:
    t0 = g.now_us
    g.send(mav.MAVLink_log_request_data_message(1, 1, log_id, ofs, count))
    g.run(seconds)
    return [r.msg for r in g.messages("LOG_DATA", "gcs", t0)]


def _assemble(chunks: list) -> bytes:
    out = bytearray()
    for c in chunks:
        assert c.ofs == len(out), "chunks arrive in order, without gaps"
        out += bytes(c.data[:c.count])
    return bytes(out)


def test_the_list_has_one_entry_per_finished_log_with_its_size(gcs: LockstepGcs):
    files = gcs.instance.logger.closed_logs()
    entries = _entries(gcs)
    assert [(e.id, e.num_logs, e.last_log_num) for e in entries] == [(0, 2, 1), (1, 2, 1)]
    assert [e.size for e in entries] == [f.stat().st_size for f in files]
    assert all(e.time_utc == int(f.stat().st_mtime) for e, f in zip(entries, files, strict=True))
    assert [e.id for e in _entries(gcs, 1, 1)] == [1]


def test_a_download_returns_the_file_byte_for_byte(gcs: LockstepGcs):
    files = gcs.instance.logger.closed_logs()
    for log_id, path in enumerate(files):
        want = path.read_bytes()
        chunks = _download(gcs, log_id)
        assert all(len(c.data) == LOG_DATA_CHUNK_BYTES for c in chunks)
        assert all(c.count == LOG_DATA_CHUNK_BYTES for c in chunks[:-1])
        assert len(chunks) == -(-len(want) // LOG_DATA_CHUNK_BYTES)
        assert _assemble(chunks) == want


def test_partial_reads_end_of_file_and_unknown_ids(gcs: LockstepGcs):
    want = gcs.instance.logger.closed_logs()[1].read_bytes()
    part = _download(gcs, 1, ofs=1000, count=500, seconds=0.2)
    assert part[0].ofs == 1000 and sum(c.count for c in part) == 500
    assert b"".join(bytes(c.data[:c.count]) for c in part) == want[1000:1500]
    tail = _download(gcs, 1, ofs=len(want) - 10, seconds=0.2)
    assert [(c.ofs, c.count) for c in tail] == [(len(want) - 10, 10)]
    past = _download(gcs, 1, ofs=len(want), seconds=0.2)
    assert [(c.ofs, c.count) for c in past] == [(len(want), 0)]
    unknown = _download(gcs, 7, seconds=0.2)
    assert [(c.id, c.count) for c in unknown] == [(7, 0)]


def test_request_end_stops_a_transfer_and_erase_deletes_the_logs(gcs: LockstepGcs):
    size = gcs.instance.logger.closed_logs()[0].stat().st_size
    t0 = gcs.now_us
    gcs.send(mav.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF))
    gcs.run(0.002)
    gcs.send(mav.MAVLink_log_request_end_message(1, 1))
    gcs.run(0.5)
    sent = sum(r.msg.count for r in gcs.messages("LOG_DATA", "gcs", t0))
    assert 0 < sent < size  # stopped part way
    gcs.send(mav.MAVLink_log_erase_message(2, 1))  # another vehicle's erase: ignored
    gcs.run(0.1)
    assert len(_entries(gcs)) == 2
    gcs.send(mav.MAVLink_log_erase_message(1, 1))
    gcs.run(0.1)
    assert not list(gcs.instance.logger.log_dir.glob("*.ulg"))
    assert [(e.id, e.num_logs, e.size) for e in _entries(gcs)] == [(0, 0, 0)]


def test_a_vehicle_without_a_log_folder_reports_no_logs():
    g = LockstepGcs.for_scenario()
    g.run(0.5)
    assert [(e.id, e.num_logs) for e in _entries(g)] == [(0, 0)]
    assert [(c.id, c.count) for c in _download(g, 0, seconds=0.1)] == [(0, 0)]
