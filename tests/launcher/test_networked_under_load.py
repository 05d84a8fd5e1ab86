"""Networked on the wall clock with CPU-burning neighbours: ``uwb-sitl serve`` at 1x in a subprocess, the
companion flying the hover over loopback UDP with the failsafe on, while two bounded busy-loop processes (started
and stopped by the test) compete for the machine's cores. The flight arms, hovers and lands; the failsafe never
takes over; fewer than 1 % of the ODOMETRY messages are dropped; the run's timing figures are printed.

Marked slow: on the shared development machine (load average 18 on 2 cores while it was written) the SITL
process itself fell behind and the companion lost the vehicle's HEARTBEAT before arming, so it has not yet
been seen green there; on a machine with only the two neighbours it is a ~40 s wall-clock flight."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from companion.runtime.app import Companion
from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder
from launcher.embedded import failsafe_config_for, runtime_config_for
from sitl.clock import ScaledTimeLoop
from sitl.scenario import load_scenario
from tests.netutil import free_px4_instance

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(240)]

SCENARIO = """
name = "net_hover_load"
description = "networked test under CPU load: hover on the companion's ODOMETRY"
seed = 7
duration_s = 300.0
vehicle = "p6"

[mission]
pattern = "hover"
center_m = [0.0, 0.0, 1.5]

[px4]
aiding = "vision"
"""
BURN_S = 120  # the neighbours stop by themselves after this long (and the test stops them at its end)
# busy loops at nice 10: background neighbours (the SITL stands for the autopilot's own processor, which a
# neighbour on the companion computer would not share)
BURNER = ("import os, sys, time\nos.nice(10)\nt = time.monotonic() + float(sys.argv[1])\n"
          "while time.monotonic() < t: pass\n")


def test_hover_over_udp_at_1x_with_two_cpu_burning_neighbours(tmp_path: Path) -> None:
    from companion.failsafe_runtime import FailsafeConfig, FailsafeTask

    scen = tmp_path / "net_hover_load.toml"
    scen.write_text(SCENARIO)
    inst = free_px4_instance()
    burners = [subprocess.Popen([sys.executable, "-c", BURNER, str(BURN_S)]) for _ in range(2)]
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "serve", "--scenario", str(scen), "-i", str(inst),
                             "--speed", "1", "--duration", "150"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "uwb-sitl: PX4 v1.16 SITL emulation" in sitl.stdout.readline()
        scenario = load_scenario(scen)
        base = RuntimeConfig(companion=CompanionConfig(connect_timeout_s=20.0, telemetry=False))
        cfg = runtime_config_for(scenario, base, hover_s=6.0)
        fs = failsafe_config_for(scenario, FailsafeConfig())
        cfg = replace(cfg, companion=replace(cfg.companion, failsafe_hz=fs.rate_hz))
        hook = FailsafeTask(fs)
        comp = Companion(cfg, recorder=FlightRecorder(), failsafe=hook, truth=True)

        async def main():  # noqa: ANN202
            async with asyncio.timeout(150):
                return await comp.run(f"udpin://127.0.0.1:{14540 + inst}")

        with asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(1.0)) as runner:
            report = runner.run(main())
    finally:
        for p in (*burners, sitl):
            if p.poll() is None:
                p.send_signal(signal.SIGINT if p is sitl else signal.SIGTERM)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
    out = report.outcome
    assert out is not None and out.phase.value == "landed", (out, [e["text"] for e in report.events])
    assert out.armed_us is not None and out.plan_end_us is not None and out.landed_us is not None
    # no failsafe take-over (a "degraded: inputs late" moment is allowed: that is the companion late, not a fault)
    tl = hook.report()["timeline"]
    assert all(e["to"] in ("normal", "degraded") for e in tl), tl
    rt = report.counts["runtime"]
    sent, stale = rt.get("odometry_sent", 0), rt.get("odometry_stale", 0)
    assert sent > 50 * 15 and stale < 0.01 * (sent + stale), rt
    est = {t.name: t for t in report.scheduler}["estimator"]
    print(f"estimator: {est.missed} of {est.runs} samples past the block deadline "
          f"({100 * est.missed / max(1, est.runs):.2f} %), lateness p50 {est.lateness_p50_us:.0f} µs, "
          f"p99 {est.lateness_p99_us:.0f} µs, max {est.lateness_max_us:.0f} µs; "
          f"late episodes {report.counts['timing']['late_episodes']}; failsafe transitions {len(tl)}")
