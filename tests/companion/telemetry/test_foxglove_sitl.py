"""The simulated vehicle's live Foxglove stream (``uwb-sitl serve --foxglove``): truth, anchors, events.

In process (no UDP): a `SitlInstance` stepped by hand, sampled by the stream, read by a Foxglove WebSocket
client; the truth poses are the vehicle's state, the scene holds the scenario's anchors, a scheduled fault shows
as a WARNING log. Then the command line: the option starts the server and prints its URL.
"""

from __future__ import annotations

import asyncio
import dataclasses
import os
import subprocess
import sys

import pytest
from foxglove_client import collect
from telemetry_helpers import free_port

from sitl.foxglove_live import LiveStreamError, VehicleStream
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario

TOPICS = {"/truth/pose", "/tf", "/anchors", "/events"}


def test_vehicle_stream_sends_truth_anchors_and_a_fault_event() -> None:
    sc = load_scenario("failsafe_uwb_cut")
    sc = dataclasses.replace(sc, faults=tuple(dataclasses.replace(f, t_us=300_000) for f in sc.faults[:1]))
    inst = SitlInstance(sc)
    live = VehicleStream(inst, port=0)
    truth: list[tuple[int, tuple[float, ...]]] = []
    try:
        async def run() -> object:
            task = asyncio.create_task(collect(live.url, TOPICS, timeout_s=10.0,
                                              enough=lambda r: len(r.messages.get("/truth/pose", [])) >= 10))
            while not live.channels["/events"].has_sinks():
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.2)
            for k in range(1, 11):  # 1 s of vehicle time, sampled every 100 ms
                inst.advance_to(100_000 * k)
                truth.append((inst.now_us, tuple(float(x) for x in inst.vehicle.state.position_m)))
                live.sample()
            return await task

        got = asyncio.run(run())
    finally:
        live.close()
    assert set(got.channels) == TOPICS
    assert {ch["schemaName"] for ch in got.channels.values()} == {
        "foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.Log"}
    poses = got.messages["/truth/pose"]
    assert len(poses) == 10
    for (t_ns, msg), (t_us, p) in zip(poses, truth, strict=True):
        assert t_ns == t_us * 1000
        pos = msg["pose"]["position"]
        assert (pos["x"], pos["y"], pos["z"]) == pytest.approx(p, abs=1e-12)
    assert {m["child_frame_id"] for _, m in got.messages["/tf"]} == {"base_link"}
    ents = got.messages["/anchors"][0][1]["entities"]
    assert [e["id"] for e in ents] == [f"anchor_{a.id}" for a in sc.anchors]
    assert ents[0]["spheres"][0]["pose"]["position"]["x"] == pytest.approx(sc.anchors[0].position_m[0])
    logs = [m for _, m in got.messages["/events"]]
    assert any(m["level"] == 3 and m["message"].startswith("fault_on") and "uwb_off" in m["message"] for m in logs)
    assert got.messages["/events"][0][0] == 300_000 * 1000


def test_bad_and_taken_ports_are_one_line_errors() -> None:
    inst = SitlInstance(load_scenario("sitl_default"))
    with pytest.raises(LiveStreamError, match="expected 0..65535"):
        VehicleStream(inst, port=-1)
    live = VehicleStream(inst, port=0)
    try:
        with pytest.raises(LiveStreamError, match="cannot start the Foxglove server"):
            VehicleStream(inst, port=live.port)
    finally:
        live.close()


def test_uwb_sitl_serve_foxglove_streams_the_truth() -> None:
    port = free_port()
    instance = 40 + os.getpid() % 40  # UDP ports of its own, away from other tests' instances

    async def both() -> tuple[object, str]:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl.cli", "serve", "-i", str(instance), "--duration", "8",
            f"--foxglove={port}", stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            got = await collect(f"ws://127.0.0.1:{port}", {"/truth/pose", "/anchors"}, timeout_s=20.0,
                                connect_timeout_s=30.0)
        finally:
            out, _ = await asyncio.wait_for(proc.communicate(), 40)
        return got, out.decode()

    got, out = asyncio.run(both())
    assert f"Foxglove live stream (truth, anchors, events) on ws://127.0.0.1:{port}" in out
    assert set(got.channels) == TOPICS
    assert got.messages["/truth/pose"] and got.messages["/anchors"]
    z = [m["pose"]["position"]["z"] for _, m in got.messages["/truth/pose"]]
    assert all(-0.5 < v < 0.5 for v in z)  # on the ground: nobody flies it
