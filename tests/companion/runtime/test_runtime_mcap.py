"""The companion's flight log as MCAP, from a short embedded lockstep flight: every channel's schema name, message
count and time range (read with the ``mcap`` library), metadata records, the same arrays as the ``.npz`` form."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import KEYS, CompanionLogError, FlightRecorder, load_log
from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for
from uwbproto.mcap_log import view_indices

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[FlightRecorder, Path, Path]:
    sc = embedded_scenario("hover", seed=5)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False)))
    rec = FlightRecorder()
    res = fly_embedded(sc, cfg, recorder=rec, max_sim_s=12.0)
    assert 12.0 <= res.sim_s < 12.1
    d = tmp_path_factory.mktemp("cmcap")
    return rec, rec.save(d / "c.npz"), rec.save(d / "c.mcap")


def test_every_channel_has_its_schema_count_and_time_range(logs: tuple[FlightRecorder, Path, Path]) -> None:
    rec, _, mcap = logs
    a = rec.arrays()
    got: dict[str, list] = {}
    with open(mcap, "rb") as fh:
        for schema, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            e = got.setdefault(channel.topic, [schema.name, 0, msg.log_time, msg.log_time])
            e[1] += 1
            e[2], e[3] = min(e[2], msg.log_time), max(e[3], msg.log_time)

    def want(schema: str, t: np.ndarray) -> list:
        return [schema, len(t), int(t.min()) * 1000, int(t.max()) * 1000]

    def view(key: str) -> np.ndarray:  # the pose and transform views keep at most 50 Hz
        return a[key][view_indices(a[key])]

    tf = np.concatenate([view("est_t_us"), view("truth_t_us")])
    ev = np.array([e["t_us"] for e in rec.events])
    t0 = min(int(a["est_t_us"][0]), int(a["truth_t_us"][0]), int(a["setpoint_t_us"][0]))
    assert got == {
        "/estimate": want("uwb.Estimate", a["est_t_us"]), "/setpoint": want("uwb.CompanionSetpoint", a["setpoint_t_us"]),
        "/truth": want("uwb.CompanionTruth", a["truth_t_us"]), "/odometry": want("uwb.OdometrySent", a["odom_t_us"]),
        "/vehicle": want("uwb.VehicleStatus", a["vehicle_t_us"]), "/health": want("uwb.EstimatorHealth", a["health_t_us"]),
        "/estimate/pose": want("foxglove.PoseInFrame", view("est_t_us")),
        "/truth/pose": want("foxglove.PoseInFrame", view("truth_t_us")),
        "/setpoint/pose": want("foxglove.PoseInFrame", view("setpoint_t_us")),
        "/tf": want("foxglove.FrameTransform", tf), "/anchors": ["foxglove.SceneUpdate", 1, t0 * 1000, t0 * 1000],
        "/events": want("foxglove.Log", ev),
    }
    # a real flight: estimates at the record rate, setpoints at 50 Hz, a few events (link up, take-off, ...)
    assert len(a["est_t_us"]) > 500 and len(a["setpoint_t_us"]) > 100 and len(ev) >= 2
    vt = view("truth_t_us")  # 200 Hz truth shown at 50 Hz over the 12 s
    assert len(a["truth_t_us"]) > 2000 and abs(len(vt) - 50 * (vt[-1] - vt[0]) * 1e-6) <= 2


def test_metadata_and_scene_describe_the_run(logs: tuple[FlightRecorder, Path, Path]) -> None:
    rec, _, mcap = logs
    with open(mcap, "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        scene = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/anchors"])][0]
    assert meta["run"]["scenario"] == "hover" and meta["run"]["seed"] == "5"
    assert json.loads(meta["config"]["json"]) == json.loads(json.dumps(rec.meta["config"]))
    assert json.loads(meta["flightlog"]["meta_json"])["format"] == "uwb-companion-log"
    anchors = rec.meta["anchors"]
    assert len(scene["entities"]) == len(anchors) >= 4
    p = scene["entities"][0]["spheres"][0]["pose"]["position"]
    assert [p["x"], p["y"], p["z"]] == pytest.approx(list(anchors[0]["position_m"]))


def test_both_forms_load_to_equal_arrays(logs: tuple[FlightRecorder, Path, Path]) -> None:
    _, npz, mcap = logs
    a, b = load_log(npz), load_log(mcap)
    assert a.meta == b.meta and set(b.arrays) == set(KEYS)
    for key, x in a.arrays.items():
        y = b.arrays[key]
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=True), key


def test_empty_and_foreign_mcap_files(tmp_path: Path) -> None:
    e = load_log(FlightRecorder().save(tmp_path / "e.mcap"))
    assert e.est_pos_m.shape == (0, 3) and e.est_flags.dtype == np.uint32 and not e.has_truth
    (tmp_path / "junk.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    with pytest.raises(CompanionLogError, match="junk.mcap"):
        load_log(tmp_path / "junk.mcap")
