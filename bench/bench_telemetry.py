#!/usr/bin/env python3
"""Benchmark of the Zenoh telemetry layer: publish-to-receive latency against bare zenoh, and codec cost.

    python bench/bench_telemetry.py [--rate 500] [--seconds 6] [--express on|off]

Measures, in the same run:

1. **Latency**, one way, across two processes on loopback TCP (peer <-> peer, scouting off): the time from
   the publishing call to the record in the receiver's zenoh callback (decoded where there is a codec), on
   the shared ``CLOCK_MONOTONIC``. Three paths, sent in rotation one per tick from one asyncio loop (so the
   machine's noise hits all three alike), each at ``--rate``, all with the publisher's QoS (DROP, priority,
   express):
   * *bare zenoh*: ``put`` of a 112-byte payload carrying ``time.monotonic_ns()``; the receiver unpacks it;
   * *encode + put*: a `StateRecord` encoded and put directly (no hand-off), decoded by the receiver;
   * *TelemetryPublisher*: ``publish_state`` (rate limit, encode, bounded hand-off, drain task, put),
     decoded by the receiver with the shipped ``companion.telemetry.decode``.
   The ratio publisher/bare is the figure of merit (target <= 2).
2. **Caller cost**: µs per ``publish_state`` call on the caller's thread (accepted: encode + hand-off;
   rate-limited: skipped), beside a bare zenoh ``put``.
3. **Codec cost**: encode and decode µs per record, per record type (``timeit``, best of 5 x 20000).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import struct
import subprocess
import sys
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.telemetry import publisher as P  # noqa: E402
from companion.telemetry import records as R  # noqa: E402
from companion.telemetry.config import TelemetryConfig, TelemetryRates, zenoh_config  # noqa: E402
from companion.telemetry.keys import Topic  # noqa: E402
from companion.telemetry.publisher import TelemetryPublisher  # noqa: E402

BARE_KEY = "benchbare/1/raw"
DIRECT_KEY = "benchdirect/1/state"
STAMP = struct.Struct("<8xQ")


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


# -- receiver process ----------------------------------------------------------------------------------

def receiver(endpoint: str, prefix: str) -> None:
    import threading

    import zenoh

    cfg = TelemetryConfig(prefix=prefix, listen=(), connect=(endpoint,))
    s = zenoh.open(zenoh_config(cfg))
    lat: dict[str, list[int]] = {"bare": [], "direct": [], "ours": []}
    lock = threading.Lock()

    def on_bare(sample: zenoh.Sample) -> None:
        t = STAMP.unpack_from(sample.payload.to_bytes())[0]
        d = time.monotonic_ns() - t
        with lock:
            lat["bare"].append(d)

    def on_direct(sample: zenoh.Sample) -> None:
        _, rec = R.decode_payload(Topic.STATE, sample.payload.to_bytes())
        d = time.monotonic_ns() - rec.time_us * 1000
        with lock:
            lat["direct"].append(d)

    def on_ours(sample: zenoh.Sample) -> None:
        dec = R.decode(str(sample.key_expr), sample.payload.to_bytes())
        d = time.monotonic_ns() - dec.record.time_us * 1000
        with lock:
            lat["ours"].append(d)

    subs = [s.declare_subscriber(BARE_KEY, on_bare), s.declare_subscriber(DIRECT_KEY, on_direct),
            s.declare_subscriber(f"{prefix}/1/est/state", on_ours)]
    print("ready", flush=True)
    sys.stdin.readline()  # the sender closes stdin when done
    with lock:
        out = {k: list(v) for k, v in lat.items()}
    print(json.dumps(out), flush=True)
    for x in subs:
        x.undeclare()
    s.close()


# -- sender --------------------------------------------------------------------------------------------

def pct(v: list[float], p: float) -> float:
    s = sorted(v)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


async def sender(rate_hz: float, seconds: float) -> tuple[dict[str, list[int]], int]:
    """Publish the three paths in rotation, one message per tick, each path at `rate_hz`."""
    import zenoh

    ep = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"bench{os.getpid()}"
    cfg = TelemetryConfig(prefix=prefix, vehicle="1", listen=(ep,), rates=TelemetryRates(state_hz=0.0))
    async with TelemetryPublisher(cfg) as tel:
        proc = subprocess.Popen([sys.executable, __file__, "--receiver", ep, prefix], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdin is not None
        assert proc.stdout.readline().strip() == "ready"
        ours = tel._lanes[Topic.STATE].pub  # same QoS for the other two paths
        qos = {"congestion_control": ours.congestion_control, "priority": ours.priority, "express": P.EXPRESS}
        bare = tel.session.declare_publisher(BARE_KEY, **qos)
        direct = tel.session.declare_publisher(DIRECT_KEY, encoding=zenoh.Encoding(R.ENCODING[Topic.STATE]),
                                               **qos)
        for _ in range(500):
            if tel.has_subscribers(Topic.STATE) and bare.matching_status.matching \
                    and direct.matching_status.matching:
                break
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.2)
        payload = bytearray(112)
        base = R.StateRecord(0, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                             (0.01,) * 9, R.StateFlag.INITIALISED | R.StateFlag.HEALTHY, 4,
                             R.EstimatorPhase.FLIGHT, R.EstimatorMode.A)
        rest = (base.position_m, base.velocity_m_s, base.q_wxyz, base.omega_rad_s, base.cov_diag, base.flags,
                base.anchors_active, base.phase, base.mode)
        period = 1.0 / (3 * rate_hz)
        n = int(seconds * rate_hz) * 3
        t0 = time.monotonic()
        for i in range(n):
            kind = i % 3
            if kind == 0:
                STAMP.pack_into(payload, 0, time.monotonic_ns())
                bare.put(bytes(payload))
            elif kind == 1:
                direct.put(R.encode(R.StateRecord(time.monotonic_ns() // 1000, *rest), i))
            else:
                tel.publish_state(R.StateRecord(time.monotonic_ns() // 1000, *rest))
            await asyncio.sleep(max(0.0, t0 + (i + 1) * period - time.monotonic()))
        await asyncio.sleep(0.3)
        proc.stdin.close()
        out = json.loads(proc.stdout.readline())
        proc.wait(timeout=10)
        st = tel.stats()["est/state"]
        print(f"  publisher: queued {st.queued}, hand-off drops {st.dropped}, sent {st.sent}, "
              f"max put {st.max_put_us:.0f} µs")
    return out, n // 3


# -- codec ---------------------------------------------------------------------------------------------

def samples() -> dict[str, object]:
    nan = float("nan")
    return {
        "est/state": R.StateRecord(123456789, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0),
                                   (0.0, 0.0, 0.1), (0.01,) * 9, R.StateFlag.INITIALISED, 4,
                                   R.EstimatorPhase.FLIGHT, R.EstimatorMode.A),
        "est/health": R.HealthRecord(1, True, True, "flight", "A", (0.02,) * 3, (0.05,) * 3, (0.01,) * 3, 0.3,
                                     0.9, (0.1, 0.2, nan), {"uwb": 100, "accel": 1000, "imu": 1000},
                                     {"uwb:gate": 2}, {}, 4,
                                     tuple(R.AnchorHealthRecord(i, True, 0.01, 25, 0, 0.2) for i in range(4)),
                                     ()),
        "uwb/range": R.RangeRecord(1, 2, 3.25, 0.01, 0.02, 0.05, True, R.RangeReason.NONE),
        "traj/active": R.TrajectoryRecord(1, 2.5, ((0.0,) * 6, (1.0,) * 6, (2.0,) * 6), 0.0, 7, 0, 4,
                                          R.TrajectoryKind.PATTERN),
        "traj/setpoint": R.SetpointRecord(1, (1.0, 2.0, 3.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, 7),
        "failsafe/state": R.FailsafeRecord(1, R.FailsafeMode.NORMAL, 0),
        "vehicle/status": R.VehicleRecord(1, True, 0x00060000, R.LandedState.IN_AIR, R.LinkState.CONNECTED, 4,
                                          15.8, 0.76, 0.2, 1),
        "sched/stats": R.SchedRecord(1, 1.0, tuple(
            R.TaskStats(f"task{i}", 100.0, 99.9, 20.0, 120.0, 800.0, 100, 0) for i in range(5))),
        "log/event": R.EventRecord(1, R.Severity.WARNING, "failsafe", "normal -> emergency_hover: UWB lost"),
    }


def codec_table() -> list[tuple[str, int, float, float]]:
    rows = []
    for topic, rec in samples().items():
        payload = R.encode(rec)
        key = f"uwb/1/{topic}"
        n = 20000
        enc = min(timeit.repeat(lambda rec=rec: R.encode(rec, 5), number=n, repeat=5)) / n * 1e6
        dec = min(timeit.repeat(lambda p=payload, k=key: R.decode(k, p), number=n, repeat=5)) / n * 1e6
        rows.append((topic, len(payload), enc, dec))
    return rows


async def caller_cost() -> list[tuple[str, float]]:
    """µs per call on the caller's (estimator's) thread: our publish_state vs a bare zenoh put."""
    import zenoh

    rec = samples()["est/state"]
    n = 20000
    out = []
    cfg = TelemetryConfig(prefix=f"benchc{os.getpid()}", vehicle="1", listen=(),
                          rates=TelemetryRates(state_hz=0.0))
    async with TelemetryPublisher(cfg) as tel:
        pub = tel.session.declare_publisher("benchcost/raw", congestion_control=zenoh.CongestionControl.DROP)
        payload = R.encode(rec)
        out.append(("bare zenoh put (no subscriber)",
                    min(timeit.repeat(lambda: pub.put(payload), number=n, repeat=5)) / n * 1e6))
        out.append(("publish_state, accepted (encode + queue)",
                    min(timeit.repeat(lambda: tel.publish_state(rec), number=n, repeat=5)) / n * 1e6))
    cfg = cfg.with_(rates=TelemetryRates(state_hz=100.0))
    async with TelemetryPublisher(cfg) as tel:
        tel.publish_state(rec)
        out.append(("publish_state, rate-limited (skipped)",
                    min(timeit.repeat(lambda: tel.publish_state(rec), number=n, repeat=5)) / n * 1e6))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rate", type=float, default=500.0, help="publish rate per path, Hz (default 500)")
    ap.add_argument("--seconds", type=float, default=6.0, help="duration, s (default 6)")
    ap.add_argument("--express", choices=("on", "off"), help="override the publisher's express setting")
    ap.add_argument("--receiver", nargs=2, metavar=("ENDPOINT", "PREFIX"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receiver:
        receiver(*args.receiver)
        return

    if args.express:
        P.EXPRESS = args.express == "on"
    print(f"Zenoh {_zenoh_version()}, Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}")
    print(f"\n1. publish-to-receive latency, one way, separate processes, loopback TCP; three paths in "
          f"rotation, {args.rate:g} Hz each, {args.seconds:g} s; express={P.EXPRESS}")
    lat, expected = asyncio.run(sender(args.rate, args.seconds))
    res = {}
    for kind in ("bare", "direct", "ours"):
        v = [x / 1000 for x in lat[kind]]
        res[kind] = (len(v), statistics.median(v), pct(v, 99), max(v))
    print(f"  {'path':<37}{'received':>10}{'p50 µs':>9}{'p99 µs':>9}{'max µs':>9}")
    labels = {"bare": "bare zenoh put (112 B, no codec)", "direct": "encode + put + decode (no hand-off)",
              "ours": "TelemetryPublisher + decode"}
    for kind, (n, p50, p99, mx) in res.items():
        print(f"  {labels[kind]:<37}{n:>6}/{expected:<4}{p50:>8.1f}{p99:>9.1f}{mx:>9.1f}")
    b, o = res["bare"], res["ours"]
    print(f"  ratio publisher/bare: p50 {o[1] / b[1]:.2f}x, p99 {o[2] / b[2]:.2f}x  (target <= 2x)")

    print("\n2. cost on the caller's thread per call (best of 5 x 20000)")
    for label, us in asyncio.run(caller_cost()):
        print(f"  {label:<44}{us:>7.2f} µs")

    print("\n3. codec cost per record (best of 5 x 20000)")
    print(f"  {'topic':<16}{'bytes':>6}{'encode µs':>11}{'decode µs':>11}")
    for topic, size, enc, dec in codec_table():
        print(f"  {topic:<16}{size:>6}{enc:>11.2f}{dec:>11.2f}")


def _zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


if __name__ == "__main__":
    main()
