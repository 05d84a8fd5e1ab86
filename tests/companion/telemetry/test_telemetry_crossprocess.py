"""A consumer in another process: ``uwb-monitor`` receives the vehicle's records at the configured rate,
at 1x speed over loopback, with < 1 % loss, and decodes every one with the shipped decoder."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time

import pytest

from companion.telemetry import (
    RangeRecord,
    StateFlag,
    StateRecord,
    TelemetryConfig,
    TelemetryPublisher,
    TelemetryRates,
    Topic,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

MONITOR = [sys.executable, "-m", "companion.telemetry.monitor"]


async def wait_for(pred, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.02)
    return bool(pred())


def state(t_us: int, k: int) -> StateRecord:
    return StateRecord(t_us, (0.001 * k, -0.5, 1.5), (0.1, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                       (1e-4,) * 9, StateFlag.INITIALISED | StateFlag.HEALTHY | StateFlag.IN_FLIGHT, 4)


async def test_a_monitor_process_receives_state_at_the_configured_rate_with_under_one_percent_loss(
        endpoint: str, prefix: str) -> None:
    rate_hz = 100.0
    cfg = TelemetryConfig(prefix=prefix, vehicle="1", listen=(endpoint,),
                          rates=TelemetryRates(state_hz=rate_hz))
    async with TelemetryPublisher(cfg) as tel:
        proc = subprocess.Popen([*MONITOR, "--connect", endpoint, "--prefix", prefix, "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            subscribed = lambda: tel.has_subscribers(Topic.STATE) and tel.has_subscribers(Topic.RANGE)  # noqa: E731
            assert await wait_for(subscribed, 20.0), "the monitor process never subscribed"
            # the estimator loop at 1x: 500 Hz ticks on the wall clock, record time = elapsed wall time
            tick_us, n_ticks = 2000, 1500  # 3 s
            t0 = time.monotonic()
            for k in range(n_ticks):
                t_us = k * tick_us
                await asyncio.sleep(max(0.0, t0 + t_us * 1e-6 - time.monotonic()))
                tel.publish_state(state(t_us, k))
                if k % 5 == 0:  # 100 Hz x 4 anchors
                    for a in range(4):
                        tel.publish_range(RangeRecord(t_us, a, 2.0 + a, 0.01, 0.02, 0.05, True))
            await asyncio.sleep(0.5)
            proc.send_signal(signal.SIGINT)  # Ctrl-C: the monitor prints its statistics and exits 0
            out, err = await asyncio.to_thread(proc.communicate, timeout=15)
        finally:
            if proc.poll() is None:
                proc.kill()
        pub_state, pub_range = tel.stats()["est/state"], tel.stats()["uwb/range"]

    assert proc.returncode == 0, err
    assert "Traceback" not in err
    summary = json.loads(out)
    assert summary["interrupted"] is True
    v = summary["vehicles"]["1"]
    assert v["alive"] is True and v["decode_errors"] == 0
    st, rg = v["topics"]["est/state"], v["topics"]["uwb/range"]

    # the publisher accepted one state record per 10 ms of record time: the configured 100 Hz
    assert pub_state.queued == n_ticks * tick_us // 10_000 and pub_state.dropped == 0
    # received and decoded: < 1 % lost, nothing reordered or duplicated
    assert st["count"] >= 0.99 * pub_state.queued and st["loss_ratio"] < 0.01 and st["restarts"] == 0
    assert rg["count"] >= 0.99 * pub_range.queued and rg["loss_ratio"] < 0.01
    # at the configured rate as seen by the receiver (over its last 2 s window, wall clock)
    assert 0.9 * rate_hz < st["rate_hz"] < 1.1 * rate_hz
    assert 0.9 * 4 * rate_hz < rg["rate_hz"] < 1.1 * 4 * rate_hz
    # the last record decoded in the other process is the last one published, field for field
    last = v["last"]["est/state"]
    k_last = (pub_state.queued - 1) * 5
    assert last["time_us"] == k_last * tick_us
    assert last["position_m"] == [pytest.approx(0.001 * k_last, rel=1e-6), -0.5, 1.5]
    assert last["flags"] == ["initialised", "healthy", "in_flight"]


async def test_monitor_once_prints_a_view_of_a_live_vehicle(endpoint: str, prefix: str) -> None:
    cfg = TelemetryConfig(prefix=prefix, vehicle="7", listen=(endpoint,), rates=TelemetryRates(state_hz=0.0))
    async with TelemetryPublisher(cfg) as tel:
        args = ["--connect", endpoint, "--prefix", prefix, "--vehicle", "7", "--once", "--duration", "1.5"]
        proc = subprocess.Popen([*MONITOR, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            t0 = time.monotonic()
            while proc.poll() is None and time.monotonic() - t0 < 20:
                tel.publish_state(state(int((time.monotonic() - t0) * 1e6), 1250))
                await asyncio.sleep(0.02)
            out, err = await asyncio.to_thread(proc.communicate, timeout=15)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    assert f"{prefix}/7  ALIVE" in out
    assert "pos E   1.250 N  -0.500 U   1.500 m" in out
    assert "\x1b[" not in out  # not a terminal: no escapes


def test_monitor_once_without_a_vehicle_exits_1(endpoint: str, prefix: str) -> None:
    r = subprocess.run([*MONITOR, "--connect", endpoint, "--prefix", prefix, "--once", "--duration", "0.2"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert f"no vehicle seen under {prefix}/* within 0.2 s" in r.stderr
    assert "no vehicle seen yet" in r.stdout
