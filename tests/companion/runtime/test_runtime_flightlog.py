"""The companion flight log: documented keys, deterministic bytes, reader validation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.runtime.flightlog import FORMAT, KEYS, CompanionLogError, FlightRecorder, load_log


def _recorder() -> FlightRecorder:
    r = FlightRecorder()
    for k in range(5):
        r.estimate(1000 * k, (k, 0.0, 1.5), (0.1, 0, 0), (1, 0, 0, 0), (1e-4,) * 9, 0x103, 2, 1000 * k + 1)
        r.setpoint(1000 * k, (0, 0, 1.5), (0, 0, 0), (0, 0, 0), 0.0, 1)
        r.truth(1000 * k, (k + 0.01, 0.0, 1.5), (0.1, 0, 0), (1, 0, 0, 0))
    r.odometry(20_000, 1000)
    r.vehicle(0, 393216, True, 2, 1, (0.0, 0.0, 1.5))
    r.health(0, True, 5, 0.2)
    r.event(3000, "link", 2, "vehicle link lost")
    r.meta["legs"] = [{"name": "hover", "kind": "pattern", "start_us": 0, "duration_us": 4000, "flown": True}]
    r.meta["nan"] = float("nan")
    return r


def test_a_saved_log_reads_back_with_every_documented_key(tmp_path: Path) -> None:
    log = load_log(_recorder().save(tmp_path / "a.npz"))
    assert set(log.arrays) == set(KEYS) and log.meta["format"] == FORMAT and log.meta["version"] == 1
    assert log.est_pos_m.shape == (5, 3) and log.est_flags.dtype == np.uint32 and log.est_flags[0] == 0x103
    assert log.truth_pos_m[4, 0] == pytest.approx(4.01) and log.has_truth
    assert log.events == [{"t_us": 3000, "source": "link", "severity": 2, "text": "vehicle link lost"}]
    assert log.meta["nan"] == "NaN"  # strict JSON in meta_json
    with np.load(tmp_path / "a.npz", allow_pickle=False) as raw:  # plain numpy reads it too
        assert json.loads(raw["meta_json"].tobytes())["format"] == FORMAT


def test_the_same_records_give_byte_identical_files(tmp_path: Path) -> None:
    a = _recorder().save(tmp_path / "a.npz").read_bytes()
    b = _recorder().save(tmp_path / "b.npz").read_bytes()
    assert a == b


def test_an_empty_recorder_writes_a_valid_log(tmp_path: Path) -> None:
    log = load_log(FlightRecorder().save(tmp_path / "e.npz"))
    assert log.est_pos_m.shape == (0, 3) and not log.has_truth


def test_the_reader_refuses_other_formats_versions_and_shapes(tmp_path: Path) -> None:
    good = _recorder()
    arrays = good.arrays()

    def write(name: str, meta: dict, **changes: np.ndarray) -> Path:
        p = tmp_path / name
        a = {**arrays, **changes, "meta_json": np.frombuffer(json.dumps(meta).encode(), np.uint8)}
        np.savez(p, **a)
        return p

    with pytest.raises(CompanionLogError, match="format is 'uwb-flightlog'"):
        load_log(write("f.npz", {"format": "uwb-flightlog", "version": 1}))
    with pytest.raises(CompanionLogError, match="version 2 is not one this reader knows"):
        load_log(write("v.npz", {"format": FORMAT, "version": 2}))
    with pytest.raises(CompanionLogError, match="'est_pos_m' is float32"):
        load_log(write("d.npz", {"format": FORMAT, "version": 1},
                       est_pos_m=arrays["est_pos_m"].astype(np.float32)))
    with pytest.raises(CompanionLogError, match="'est_vel_m_s' has 4 rows"):
        load_log(write("n.npz", {"format": FORMAT, "version": 1}, est_vel_m_s=arrays["est_vel_m_s"][:4]))
    with pytest.raises(CompanionLogError, match="cannot read"):
        (tmp_path / "x.npz").write_bytes(b"garbage")
        load_log(tmp_path / "x.npz")
