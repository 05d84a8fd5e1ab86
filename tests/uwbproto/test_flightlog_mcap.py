"""The vehicle core's flight log as MCAP: every channel's schema, message count and time range against the flight
(read with the ``mcap`` library), the same arrays as the ``.npz`` form, deterministic bytes, clear errors, and
``uwb-eval`` on an MCAP log gives the figures of the ``.npz`` log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.eval_cli import main as eval_main
from sitl.flight import fly
from sitl.scenario import load_scenario
from uwbproto.flightlog import FlightLog, FlightLogError, load_flightlog
from uwbproto.mcap_log import view_indices


@pytest.fixture(scope="module")
def flight() -> FlightLog:
    return fly(load_scenario("outlier_burst", {"duration_s": 6.0, "seed": 4}))


@pytest.fixture(scope="module")
def saved(flight: FlightLog, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("mcap")
    return flight.save(d / "f.npz"), flight.save(d / "f.mcap")


def _channels(path: Path) -> dict[str, tuple[str, int, int, int]]:
    """topic -> (schema name, message count, first and last log_time in µs), read with the mcap library."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            e = out.setdefault(channel.topic, [schema.name, 0, msg.log_time, msg.log_time])
            e[1] += 1
            e[2], e[3] = min(e[2], msg.log_time), max(e[3], msg.log_time)
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
    return {t: (s, n, lo // 1000, hi // 1000) for t, (s, n, lo, hi) in out.items()}


def test_every_channel_has_its_schema_count_and_time_range(flight: FlightLog, saved: tuple[Path, Path]) -> None:
    ch = _channels(saved[1])
    t = flight
    span = lambda a: (int(a[0]), int(a[-1]))  # noqa: E731
    tv = t.truth_t_us[view_indices(t.truth_t_us)]  # the views keep at most 50 Hz
    sv = t.setpoint_t_us[view_indices(t.setpoint_t_us)]
    want = {
        "/imu": ("uwb.Imu", len(t.imu_t_us), *span(t.imu_t_us)),
        "/esc": ("uwb.Esc", len(t.esc_t_us), *span(t.esc_t_us)),
        "/truth": ("uwb.Truth", len(t.truth_t_us), *span(t.truth_t_us)),
        "/uwb": ("uwb.UwbRange", len(t.uwb_t_us), *span(t.uwb_t_us)),
        "/anchors/positions": ("uwb.AnchorPosition", len(t.anchors_pos_m), 0, 0),
        "/setpoint": ("uwb.Setpoint", len(t.setpoint_t_us), *span(t.setpoint_t_us)),
        "/truth/pose": ("foxglove.PoseInFrame", len(tv), *span(tv)),
        "/tf": ("foxglove.FrameTransform", len(tv), *span(tv)),
        "/setpoint/pose": ("foxglove.PoseInFrame", len(sv), *span(sv)),
        "/anchors": ("foxglove.SceneUpdate", 1, int(t.truth_t_us[0]), int(t.truth_t_us[0])),
        "/events": ("foxglove.Log", len(t.events), *span([e["t_us"] for e in t.events])),
    }
    assert ch == want
    assert len(t.imu_t_us) == 6000 and len(t.events) >= 1  # 1 kHz IMU over 6 s, the liftoff event
    assert len(t.truth_t_us) == 1200 and len(tv) == 300 and np.all(np.diff(tv) == 20_000)  # 200 Hz -> 50 Hz


def test_metadata_records_make_the_log_self_describing(flight: FlightLog, saved: tuple[Path, Path]) -> None:
    with open(saved[1], "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert json.loads(meta["flightlog"]["meta_json"]) == flight.meta
    assert meta["flightlog"]["format"] == "uwb-flightlog" and meta["flightlog"]["version"] == "1"
    assert meta["run"]["scenario"] == "outlier_burst" and meta["run"]["seed"] == "4"
    assert meta["run"]["software_version"] not in ("", "unknown")
    assert json.loads(meta["vehicle"]["json"])["mass_kg"] == flight.vehicle["mass_kg"]
    assert json.loads(meta["arrays"]["imu_gyro_rad_s"]) == ["float64", [6000, 3]]


def test_foxglove_views_carry_the_truth(flight: FlightLog, saved: tuple[Path, Path]) -> None:
    with open(saved[1], "rb") as fh:
        msgs = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/truth/pose"])]
    j = len(msgs) // 2
    k = 4 * j  # 50 Hz view of the 200 Hz truth
    p, q = msgs[j]["pose"]["position"], msgs[j]["pose"]["orientation"]
    assert [p["x"], p["y"], p["z"]] == flight.truth_pos_m[k].tolist()
    assert [q["w"], q["x"], q["y"], q["z"]] == flight.truth_quat_wxyz[k].tolist()  # Foxglove order x, y, z, w
    ts = msgs[j]["timestamp"]
    assert ts["sec"] * 1_000_000 + ts["nsec"] // 1000 == int(flight.truth_t_us[k]) and msgs[j]["frame_id"] == "world"


def test_both_forms_load_to_equal_arrays(saved: tuple[Path, Path]) -> None:
    a, b = load_flightlog(saved[0]), load_flightlog(saved[1])
    assert a.meta == b.meta
    for key, x in a.arrays().items():
        y = b.arrays()[key]
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert np.array_equal(x, y, equal_nan=True), key


def test_mcap_bytes_are_deterministic_and_nan_round_trips(flight: FlightLog, tmp_path: Path,
                                                           saved: tuple[Path, Path]) -> None:
    assert flight.save(tmp_path / "again.mcap").read_bytes() == saved[1].read_bytes()
    cur = flight.esc_current_A.copy()
    cur[0, 0], cur[1, 1], cur[2, 2] = np.nan, np.inf, -np.inf
    odd = FlightLog(**{**{k: getattr(flight, k) for k in flight.arrays()}, "meta": flight.meta, "esc_current_A": cur})
    back = load_flightlog(odd.save(tmp_path / "odd.mcap"))
    assert np.array_equal(back.esc_current_A, cur, equal_nan=True)


def test_bad_mcap_files_give_one_line_errors(saved: tuple[Path, Path], tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(saved[1].read_bytes()[:5000])
    with pytest.raises(FlightLogError, match="cut.mcap"):
        load_flightlog(cut)
    from companion.runtime.flightlog import FlightRecorder
    other = FlightRecorder().save(tmp_path / "companion.mcap")  # an MCAP log of another format
    with pytest.raises(FlightLogError, match="format is 'uwb-companion-log'"):
        load_flightlog(other)


def test_uwb_eval_on_the_mcap_log_matches_the_npz_log(saved: tuple[Path, Path], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    figures = []
    for p in saved:
        js = tmp_path / (p.suffix[1:] + ".json")
        assert eval_main([str(p), "--no-plot", "--quiet", "--t-start", "3", "--json", str(js)]) == 0
        figures.append(json.loads(js.read_text()))
    assert figures[0] == figures[1] and figures[0]["pos"]["rms"][0] < 0.2
    assert eval_main([str(tmp_path / "missing.mcap"), "--no-plot"]) == 2
    assert "missing.mcap" in capsys.readouterr().err
