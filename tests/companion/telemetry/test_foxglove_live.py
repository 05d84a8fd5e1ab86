"""The live Foxglove stream: a Foxglove WebSocket client receives the flight log's channels, with the log's schemas.

1. In process: a `LiveRecorder` fed known records; the advertised channels are exactly the MCAP log's topics
   with byte-identical schemas (the one copy of each schema), and each message carries the values fed.
2. End to end: ``uwb-companion fly --speed 1 --foxglove=PORT`` in a subprocess; the client receives the
   advertised channels and at least one message on each while the embedded flight runs.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from foxglove_client import collect
from telemetry_helpers import free_port

from companion.runtime import flightlog
from companion.runtime.flightlog import FlightRecorder
from companion.telemetry.foxglove_live import LiveRecorder, LiveStreamError, live_recorder

TOPICS = {"/estimate", "/setpoint", "/truth", "/odometry", "/vehicle", "/health", "/estimate/pose", "/truth/pose",
          "/setpoint/pose", "/tf", "/anchors", "/events"}


def _mcap_schemas(path: Path) -> dict[str, tuple[str, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return {ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].data)
            for ch in summary.channels.values()}


def _feed(rec: LiveRecorder, n: int) -> None:
    rec.meta["anchors"] = [{"id": 3, "position_m": [1.0, 2.0, 0.5]}, {"id": 7, "position_m": [-1.0, 0.0, 2.0]}]
    for k in range(n):
        t = 1_000_000 + 10_000 * k
        p = (0.01 * k, -0.02 * k, 1.0)
        q = (1.0, 0.0, 0.0, 0.0)
        rec.estimate(t, p, (0.1, 0.0, 0.0), q, (0.01,) * 9, 0, 2, t + 500)
        rec.truth(t, (p[0] + 0.05, p[1], p[2]), (0.1, 0.0, 0.0), q)
        rec.setpoint(t, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0)
        rec.odometry(t, 700)
        rec.vehicle(t, 6 << 16, True, 2, 1, p)
        rec.health(t, True, 2, 1.1)
    rec.event(1_500_000, "failsafe", 4, "emergency hover")


def test_live_channels_are_the_logs_channels_and_carry_the_records(tmp_path: Path) -> None:
    rec = LiveRecorder(FlightRecorder(), flightlog, port=0)
    try:
        async def run() -> object:
            task = asyncio.create_task(collect(rec.live.url, TOPICS, timeout_s=10.0))
            while not rec.live.channels["/estimate"].has_sinks():  # the client has subscribed
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.2)
            _feed(rec, 50)
            return await task

        got = asyncio.run(run())
    finally:
        rec.close()
    assert got.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    assert set(got.channels) == TOPICS
    # the same schemas as the MCAP flight log of the same records (one copy of each schema)
    schemas = _mcap_schemas(rec.save(tmp_path / "log.mcap"))
    assert set(schemas) == TOPICS
    for topic, ch in got.channels.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert (ch["schemaName"], ch["schema"].encode()) == schemas[topic], topic
    assert all(got.messages.get(t) for t in TOPICS), {t: len(got.messages.get(t, [])) for t in TOPICS}
    est = got.messages["/estimate"]
    assert len(est) == 50  # every record on the raw channel
    assert est[10][0] == 1_100_000 * 1000 and est[10][1]["pos_m"] == pytest.approx([0.1, -0.2, 1.0])
    assert est[10][1]["loop_t_us"] == 1_100_500 and est[10][1]["phase"] == 2
    poses = got.messages["/estimate/pose"]  # views at most 30 Hz of vehicle time: 10 ms records -> every 4th
    assert len(poses) == 13 and poses[1][1]["pose"]["position"]["x"] == pytest.approx(0.04)
    assert got.messages["/truth"][0][1]["pos_m"] == pytest.approx([0.05, 0.0, 1.0])
    scene = got.messages["/anchors"][0][1]
    assert [e["id"] for e in scene["entities"]] == ["anchor_3", "anchor_7"]
    assert scene["entities"][1]["spheres"][0]["pose"]["position"] == {"x": -1.0, "y": 0.0, "z": 2.0}
    log = got.messages["/events"][0][1]
    assert (log["level"], log["name"], log["message"]) == (3, "failsafe", "emergency hover")  # WARNING
    assert {m[1]["child_frame_id"] for m in got.messages["/tf"]} == {"estimate", "base_link"}


def test_bad_port_and_taken_port_are_one_line_errors() -> None:
    with pytest.raises(LiveStreamError, match="expected 0..65535"):
        live_recorder(FlightRecorder(), 70000, flightlog)
    rec = LiveRecorder(FlightRecorder(), flightlog, port=0)
    try:
        with pytest.raises(LiveStreamError, match=f"cannot start the Foxglove server on 127.0.0.1:{rec.live.port}"):
            LiveRecorder(FlightRecorder(), flightlog, port=rec.live.port)
    finally:
        rec.close()
    plain = FlightRecorder()
    assert live_recorder(plain, None, flightlog) is plain  # off by default: the recorder itself


def test_cli_taken_port_exits_2_with_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from launcher.cli import main

    rec = LiveRecorder(FlightRecorder(), flightlog, port=0)
    try:
        code = main(["fly", "--foxglove", str(rec.live.port), "--no-telemetry", "--no-plot", "-q",
                     "--out", str(tmp_path)])
    finally:
        rec.close()
    err = capsys.readouterr().err
    assert code == 2 and not any(tmp_path.iterdir())  # refused before flying
    assert err.startswith("uwb-companion: cannot start the Foxglove server") and err.count("\n") == 1


def test_fly_with_foxglove_streams_every_channel(tmp_path: Path) -> None:
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "launcher.cli", "fly", "--speed", "1", "--duration", "14",
                             f"--foxglove={port}", "--no-telemetry", "--no-plot", "-q", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    t0 = time.monotonic()
    try:
        got = asyncio.run(collect(f"ws://127.0.0.1:{port}", TOPICS, timeout_s=35.0, connect_timeout_s=30.0,
                                  enough=lambda r: all(r.messages.get(t) for t in TOPICS)
                                  and len(r.messages["/estimate"]) >= 20))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert f"Foxglove live stream on ws://127.0.0.1:{port}" in out
    assert set(got.channels) == TOPICS
    counts = {t: len(got.messages.get(t, [])) for t in TOPICS}
    assert all(counts.values()), (counts, out[-2000:])
    # live data of a real flight: the estimate and the truth agree to a metre, the vehicle is at the scenario's
    # anchors' site (the scene advertises them), and times advance
    est = got.messages["/estimate"]
    assert len(est) >= 20 and est[-1][0] > est[0][0]
    truth = got.messages["/truth"][-1][1]["pos_m"]
    assert all(abs(a - b) < 1.0 for a, b in zip(est[-1][1]["pos_m"], truth, strict=True))
    assert len(got.messages["/anchors"][0][1]["entities"]) >= 4
    assert json.dumps(got.server_info).find("foxglove-sdk") >= 0
    assert time.monotonic() - t0 < 60
