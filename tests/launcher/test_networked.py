"""Networked, at 1x wall clock: ``uwb-sitl serve`` in a subprocess on PX4's UDP ports, the companion flying
it over loopback UDP, MAVSDK on the GCS link watching at the same time (it sees OFFBOARD and the vehicle at
the position the companion commanded, north as north), and a Zenoh subscriber in another process
(``uwb-monitor --json``) receiving the companion's state at the configured rate with < 1 % loss, every
record decoded with the shipped decoder."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from companion.runtime.app import Companion
from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder, load_log
from companion.runtime.summary import summarize
from companion.telemetry import TelemetryConfig, Topic
from launcher.embedded import runtime_config_for
from sitl.clock import ScaledTimeLoop
from sitl.scenario import load_scenario
from tests.netutil import free_port, free_px4_instance

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

CENTER = (0.5, 1.0, 1.5)   # 0.5 m east, 1.0 m north, 1.5 m up: MAVSDK must see north 1.0, east 0.5, down -1.5
SCENARIO = f"""
name = "net_hover"
description = "networked test: hover at 0.5 m east, 1 m north on the companion's ODOMETRY"
seed = 5
duration_s = 300.0
vehicle = "p6"

[mission]
pattern = "hover"
center_m = [{CENTER[0]}, {CENTER[1]}, {CENTER[2]}]

[px4]
aiding = "vision"
"""




async def _mavsdk_watch(port: int, seen: dict, stop: asyncio.Event) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.telemetry import FlightMode

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        drone = await mavsdk.first_autopilot(timeout_s=20.0)
        assert drone is not None
        tel = TelemetryAsync(drone)
        seen["connected"] = time.monotonic()

        async def modes() -> None:
            async for m in tel.subscribe_flight_mode():
                seen.setdefault("modes", []).append(m.name)
                if m == FlightMode.OFFBOARD:
                    seen.setdefault("offboard", time.monotonic())

        async def positions() -> None:
            async for pv in tel.subscribe_position_velocity_ned():
                if "offboard" in seen:
                    p = pv.position
                    seen.setdefault("ned", []).append((time.monotonic(), p.north_m, p.east_m, p.down_m))

        tasks = [asyncio.ensure_future(modes()), asyncio.ensure_future(positions())]
        try:
            await stop.wait()
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)


# On the wall clock, with four processes (vehicle, companion, mavsdk_server, monitor) on a shared 2-core machine, a
# minute in which the machine runs slow can push the estimator's lateness past its bound with nothing wrong in the
# code (seen in CI on 2026-12-24: p99 23 ms, 8 % of deadlines missed, in a suite run 16 instead of 12 minutes long;
# the test passed 7 times of 8 right after). That timing failure, and only it, flies the test once more: a real
# regression fails both flights; every functional assertion fails at once.
@pytest.mark.flaky(reruns=1, only_rerun=["wall-clock timing"])
def test_the_companion_flies_uwb_sitl_over_udp_while_mavsdk_and_a_zenoh_monitor_watch(tmp_path: Path) -> None:
    scen = tmp_path / "net_hover.toml"
    scen.write_text(SCENARIO)
    inst, gcs_port = free_px4_instance(), free_port()
    zenoh_ep = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    prefix = f"net{time.monotonic_ns() % 10**9}/uwb"
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "serve", "--scenario", str(scen), "-i", str(inst),
                             "--speed", "1", "--gcs-remote-port", str(gcs_port), "--duration", "150"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    monitor = None
    try:
        assert "uwb-sitl: PX4 v1.16 SITL emulation" in sitl.stdout.readline()
        base = RuntimeConfig(companion=CompanionConfig(connect_timeout_s=20.0),
                             telemetry=TelemetryConfig(prefix=prefix, vehicle="1", listen=(zenoh_ep,)))
        cfg = runtime_config_for(load_scenario(scen), base, hover_s=8.0)
        cfg = replace(cfg, flight=replace(cfg.flight, land=False))
        recorder = FlightRecorder()
        comp = Companion(cfg, recorder=recorder, truth=True)
        seen: dict = {}

        async def main():  # noqa: ANN202
            nonlocal monitor
            stop = asyncio.Event()
            watch = asyncio.ensure_future(_mavsdk_watch(gcs_port, seen, stop))
            run = asyncio.ensure_future(comp.run(f"udpin://127.0.0.1:{14540 + inst}"))
            t0 = time.monotonic()
            tel = comp.telemetry
            while not (tel.publisher is not None and tel.publisher.is_open) and time.monotonic() - t0 < 20:
                await asyncio.sleep(0.05)
            monitor = subprocess.Popen([sys.executable, "-m", "companion.telemetry.monitor", "--connect",
                                        zenoh_ep, "--prefix", prefix, "--json"],
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            while not comp.telemetry.publisher.has_subscribers(Topic.STATE) and time.monotonic() - t0 < 30:
                await asyncio.sleep(0.05)
            sub_at = time.monotonic()
            report = await run
            end_at = time.monotonic()
            stats = {k: vars(v) if hasattr(v, "__dict__") else {f: getattr(v, f) for f in v.__slots__}
                     for k, v in comp.telemetry.publisher.stats().items()}
            stop.set()
            await watch
            monitor.send_signal(signal.SIGINT)
            out, err = await asyncio.to_thread(monitor.communicate, timeout=20)
            return report, stats, out, err, end_at - sub_at

        with asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(1.0)) as runner:
            report, pub, out, err, watched_s = runner.run(main())
    finally:
        for p in (monitor, sitl):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()

    # the companion flew the plan in OFFBOARD on its own estimate, over UDP
    assert report.outcome is not None and report.outcome.phase.value == "plan", report.outcome
    log = load_log(recorder.save(tmp_path / "net.npz"))
    s = summarize(log)
    assert log.has_truth and s.estimation.n > 500  # ground truth from HIL_STATE_QUATERNION (25 Hz)
    assert max(s.estimation.std) < 0.036 and max(abs(m) for m in s.estimation.mean) < 0.05, s.text()
    assert s.tracking is not None and s.tracking_norm_rms_m < 0.25, s.text()
    assert s.odometry_rate_hz == pytest.approx(50.0, rel=0.02)
    est = {t.name: t for t in report.scheduler}["estimator"]
    assert est.rate_hz > 500  # uwb-sitl serve delivers 900-1000 Hz HIGHRES_IMU at 1x (runtime README); loaded CI boxes less
    assert est.lateness_p99_us < 20_000, f"wall-clock timing: estimator lateness p99 {est.lateness_p99_us:.0f} µs, {est}"

    # MAVSDK on the GCS link saw OFFBOARD, and the vehicle where the companion put it (NED: north first)
    assert "OFFBOARD" in seen.get("modes", []), seen.get("modes")
    hover_start = seen["offboard"] + 3.0  # goto 1.6 s + settling
    ned = [p for p in seen.get("ned", []) if p[0] >= hover_start]
    assert len(ned) > 20
    n = sum(p[1] for p in ned) / len(ned)
    e = sum(p[2] for p in ned) / len(ned)
    d = sum(p[3] for p in ned) / len(ned)
    assert n == pytest.approx(CENTER[1], abs=0.2) and e == pytest.approx(CENTER[0], abs=0.2)
    assert d == pytest.approx(-CENTER[2], abs=0.2)

    # a Zenoh subscriber in another process: state at the configured 100 Hz, < 1 % loss, all decoded
    assert monitor.returncode == 0, err
    assert "Traceback" not in err
    v = json.loads(out)["vehicles"]["1"]
    st = v["topics"]["est/state"]
    assert v["decode_errors"] == 0 and st["restarts"] == 0
    assert st["loss_ratio"] < 0.01, st
    assert watched_s > 8.0 and st["count"] >= 0.95 * 100 * (watched_s - 0.5), (st, watched_s)
    assert 0.9 * 100 < st["rate_hz"] < 1.1 * 100, st
    assert pub["est/state"]["dropped"] <= 0.01 * pub["est/state"]["queued"]
    for topic in ("est/health", "vehicle/status", "traj/setpoint", "uwb/range", "sched/stats"):
        assert v["topics"][topic]["count"] > 0, topic
