#!/usr/bin/env python3
"""Benchmark of the companion runtime: embedded real-time factor with a per-part profile, networked
lateness and ODOMETRY latency at 1x, Zenoh publish-to-receive latency beside bare zenoh.

    python bench/bench_companion.py                     # all three parts (~2 min)
    python bench/bench_companion.py --part embedded --sim-s 60
    python bench/bench_companion.py --part networked --seconds 30
    python bench/bench_companion.py --part closed-loop --baseline 47d2dd3   # sim s per CPU s vs a revision
    python bench/bench_companion.py --part closed-loop --baseline 47d2dd3 --estimators python --repeats 4
    python bench/bench_companion.py --part closed-loop --baseline cc840d0 --repeats 4 --simultaneous

0. **closed-loop** — `uwb-companion fly` (hover, failsafe on, telemetry on; Python EKF and ``--estimator c``)
   in a subprocess: simulated seconds per process CPU second; with ``--baseline REV`` the same flight in a
   `git worktree` of REV in the same run, the ratio, and the RMS difference of the two flights' truth positions.
   Each timed flight follows a 2 s warm-up flight in the same tree (``--no-warm-up`` skips it): a fresh worktree
   compiles its numba kernels at the first flight, which would otherwise be timed in the baseline's figure.
   ``--repeats N`` flies N pairs in alternating order (this tree first, then the baseline first, ...) and prints
   the median of the pairs' ratios: one pair is within the machine's run-to-run spread of a few per cent.
   ``--simultaneous`` flies the two flights of each pair at the same time, one per CPU (cores swapped every pair):
   a drift of a shared machine's speed (seen here: 1.7 x within an hour) then hits both flights of a pair, not one
   of them (the faster flight's tail still runs alone; on 2026-12-24, 4 pairs against cc840d0 spread 1.33-1.79 x,
   sequential ones 1.31-1.72 x).
1. **embedded** — SITL + companion in one lockstep `VirtualTimeLoop` over the in-memory MAVLink pipe, hover
   scenario, 1 kHz HIGHRES_IMU, the vehicle flying on the companion's ODOMETRY (take-off, OFFBOARD, hover):
   real-time factor unprofiled, then the same run under cProfile with the time split by part (SITL physics +
   sensors, SITL flight stack, SITL MAVLink endpoint (encode + streams), companion link (decode + encode),
   EKF, companion runtime tasks + scheduler, telemetry, event loop, other). Baselines in the same run: the
   SITL alone in lockstep (no companion; a GPS-aided vehicle idling on the ground) and the EKF alone
   (``Ekf.push_imu`` over the same number of ticks, replayed from the embedded run's own samples).
2. **networked** — ``uwb-sitl serve`` at 1x in a subprocess, the companion over loopback UDP: estimator
   lateness (age of each IMU sample when the filter processes it, relative to the least-delayed one) p50/p99,
   ODOMETRY latency (age of the estimate it carries at the send) p50/p99, measured HIGHRES_IMU rate.
3. **zenoh** — during the networked run, a receiver in another process timestamps every ``est/state``
   record of the companion (publish call → receiver callback, shared CLOCK_MONOTONIC) and a bare zenoh put of
   a 112-byte payload made 5 ms after each one (half a state period, so never in the same zenoh batch) on the
   same session and loop: p50/p99 of both and the ratio.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import json
import os
import pstats
import signal
import socket
import statistics
import struct
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from companion.runtime import app as runtime_app  # noqa: E402
from companion.runtime.components.telemetry import TelemetryComponent  # noqa: E402
from companion.runtime.config import CompanionConfig, RuntimeConfig  # noqa: E402
from companion.runtime.estimators import python_estimator  # noqa: E402
from companion.runtime.flightlog import FlightRecorder  # noqa: E402
from companion.telemetry import StateRecord, TelemetryConfig, Topic  # noqa: E402
from companion.telemetry.config import zenoh_config  # noqa: E402
from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for  # noqa: E402

STAMP = struct.Struct("<Q104x")  # 112 bytes, like a StateRecord
BARE_SUFFIX = "benchbare"

PARTS = [  # (label, path fragments), first match wins
    ("SITL physics + sensors", ("sitl/physics/", "sitl/sensors/", "sitl/vehicle.py")),
    ("SITL flight stack", ("sitl/fc/",)),
    ("SITL MAVLink (endpoint, streams, encode)", ("sitl/mavlink/", "pymavlink/")),
    ("SITL runner", ("sitl/runner.py", "sitl/clock.py")),
    ("companion link (decode, encode, frames)", ("companion/link/",)),
    ("EKF (companion/estimation)", ("companion/estimation/",)),
    ("companion runtime tasks + scheduler", ("companion/runtime/", "launcher/")),
    ("telemetry", ("companion/telemetry/", "zenoh")),
    ("trajectory sampling", ("companion/trajectory/",)),
    ("numpy", ("numpy/",)),
    ("asyncio event loop", ("asyncio/", "selectors.py")),
]


def _pct(v: list[float], p: float) -> float:
    if not v:
        return float("nan")
    s = sorted(v)
    return s[min(len(s) - 1, max(0, round(p / 100 * (len(s) - 1))))]


def _cfg(scenario, hover_s: float, telemetry: TelemetryConfig | None = None) -> RuntimeConfig:  # noqa: ANN001
    base = RuntimeConfig(companion=CompanionConfig(telemetry=telemetry is not None),
                         telemetry=telemetry or TelemetryConfig())
    cfg = runtime_config_for(scenario, base, hover_s=hover_s)
    return replace(cfg, flight=replace(cfg.flight, land=False))


# ------------------------------------------------------------------------------------------------- embedded
def sitl_alone(sim_s: float) -> float:
    """RTF of the SITL alone in lockstep (GPS-aided, on the ground, its MAVLink endpoint streaming to a pipe
    that nobody reads beyond draining)."""
    from sitl.clock import VirtualTimeLoop
    from sitl.mavlink.transport import pipe_pair
    from sitl.runner import SitlInstance, run_lockstep

    sc = embedded_scenario("hover", overrides={"px4": {"aiding": "gps"}})
    inst = SitlInstance(sc)
    v_end, c_end = pipe_pair()

    def drain(_inst) -> None:  # noqa: ANN001
        while c_end.recv_nowait() is not None:
            pass

    async def main() -> None:
        await run_lockstep(inst, {"onboard": v_end}, until_us=round(sim_s * 1e6), on_step=drain)

    t0 = time.perf_counter()
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as r:
        r.run(main())
    return sim_s / (time.perf_counter() - t0)


def ekf_alone(n_ticks: int) -> float:
    """µs per Ekf.push_imu tick (predict + accelerometer update + the ranges due), synthetic hover stream."""
    import numpy as np

    from companion.estimation import Ekf, EstimatorConfig

    cfg = RuntimeConfig()
    est = python_estimator(cfg)
    assert isinstance(est, Ekf) and isinstance(est.config, EstimatorConfig)
    rng = np.random.default_rng(0)
    anchors = np.array([a.position_m for a in cfg.anchors])
    pos = np.array([0.0, 0.0, 1.5])
    w = float(np.sqrt(0.56 * 9.81 / (4 * 6.41e-6)))
    gyro = rng.normal(0, 0.1, (n_ticks, 3))
    acc = rng.normal(0, 3.0, (n_ticks, 3)) + [0, 0, 9.81]
    # initialise at rest on the floor first (ground phase), then time the flight ticks
    for k in range(400):
        for a in range(5):
            est.push_range(k * 1000, a, float(np.linalg.norm(anchors[a] - [0, 0, 0.0])))
        est.push_imu((k + 1) * 1000, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
    est.set_landed(False)
    est.push_esc(400_000, [w] * 4)
    t_us = 400_000
    times = []
    clock = time.perf_counter_ns
    for k in range(n_ticks):
        t_us += 1000
        if k % 5 == 0:
            a = (k // 5) % 5
            est.push_range(t_us - 2000, a, float(np.linalg.norm(anchors[a] - pos)) + rng.normal(0, 0.025))
        t0 = clock()
        est.push_imu(t_us, gyro[k], acc[k])
        times.append(clock() - t0)
    return statistics.median(times) * 1e-3


def embedded(sim_s: float, profile: bool) -> dict:
    sc = embedded_scenario("hover", duration_s=sim_s + 30)
    cfg = _cfg(sc, hover_s=max(1.0, sim_s - 12.0))
    out: dict = {}
    res = fly_embedded(sc, cfg, recorder=FlightRecorder(), max_sim_s=sim_s)
    out["sim_s"] = res.sim_s
    out["wall_s"] = res.wall_s
    out["rtf"] = res.real_time_factor
    out["sitl_step_share"] = res.sitl_wall_s / res.wall_s
    out["exec_us"] = {s.name: (s.exec_p50_us, s.runs) for s in res.report.scheduler}
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        res2 = fly_embedded(sc, cfg, recorder=FlightRecorder(), max_sim_s=sim_s)
        prof.disable()
        st = pstats.Stats(prof)
        by: dict[str, float] = {label: 0.0 for label, _ in PARTS}
        by["other"] = 0.0
        total = 0.0
        for (fname, _line, _fn), (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
            total += tt
            path = fname.replace("\\", "/")
            for label, frags in PARTS:
                if any(f in path for f in frags):
                    by[label] += tt
                    break
            else:
                by["other"] += tt
        out["profile"] = {k: v / total for k, v in by.items()}
        out["profiled_wall_s"] = res2.wall_s
    return out


# --------------------------------------------------------------------------------------------- closed loop
# The flight `uwb-companion fly` makes (hover, failsafe on, telemetry on), run in a subprocess of a source tree
# (this one, or a `git worktree` of another revision) with the CPU seconds of the process measured around the
# flight only (time.process_time: every thread of the process, the Zenoh session's included; imports excluded).
_FLY_DRIVER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from launcher import cli
out = sys.argv[2]
argv = ["fly", "--duration", sys.argv[3], "--no-plot", "-q", "--out", out, "--estimator", sys.argv[4],
        "--config", sys.argv[5]]
t0 = time.process_time()
w0 = time.perf_counter()
rc = cli.main(argv)
cpu = time.process_time() - t0
wall = time.perf_counter() - w0
import glob
summ = json.load(open(glob.glob(out + "/*_summary.json")[0]))
print(json.dumps({"rc": rc, "cpu_s": cpu, "wall_s": wall, "sim_s": summ["sim_s"],
                  "log": glob.glob(out + "/*.npz")[0]}))
"""


# A short flight (2 s simulated) before the timed one, in the same tree: the numba kernels of a fresh tree (the
# baseline's new worktree) are compiled and cached there, not inside the timed flight (a compile is ~20 CPU-s,
# more than half of a 20 s flight's CPU).
_WARM_DRIVER = r"""
import sys
sys.path.insert(0, sys.argv[1])
import launcher.embedded as E
from launcher import cli
_orig = E.fly_embedded_async
async def _short(*a, **k):
    k["max_sim_s"] = 2.0
    return await _orig(*a, **k)
E.fly_embedded_async = _short
cli.main(["fly", "--no-plot", "-q", "--out", sys.argv[2], "--estimator", sys.argv[3], "--config", sys.argv[4]])
"""


def fly_in_tree(tree: Path, duration_s: float, estimator: str, out: Path, *, warm_up: bool = True,
                cpu: int | None = None) -> dict:
    """One `uwb-companion fly` hover of ``duration_s`` in a subprocess of ``tree``: its CPU and simulated s
    (after a 2 s warm-up flight that compiles the tree's numba kernels, with ``warm_up``); on CPU ``cpu`` only if
    given."""
    return _fly_finish(_fly_start(tree, duration_s, estimator, out, warm_up=warm_up, cpu=cpu))


def _fly_start(tree: Path, duration_s: float, estimator: str, out: Path, *, warm_up: bool = True,
               cpu: int | None = None) -> subprocess.Popen:
    """`fly_in_tree`'s warm-up (waited for), then its timed flight started (not waited for)."""
    out.mkdir(parents=True, exist_ok=True)
    conf = out / "telemetry.toml"  # telemetry on, on a port and prefix of its own (7447 may be taken)
    conf.write_text(f'[telemetry]\nprefix = "bench{os.getpid()}{out.name}/uwb"\n'
                    f'listen = ["tcp/127.0.0.1:{_free_tcp()}"]\n')
    env = {**os.environ, "PYTHONPATH": str(tree)}
    pin = (lambda: os.sched_setaffinity(0, {cpu})) if cpu is not None else None
    if warm_up:
        (out / "warm").mkdir(exist_ok=True)
        subprocess.run([sys.executable, "-c", _WARM_DRIVER, str(tree), str(out / "warm"), estimator, str(conf)],
                       cwd=tree, env=env, capture_output=True, text=True, timeout=3600)
    return subprocess.Popen([sys.executable, "-c", _FLY_DRIVER, str(tree), str(out), f"{duration_s:g}", estimator,
                             str(conf)], cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=pin)


def _fly_finish(proc: subprocess.Popen) -> dict:
    """The figures of a flight `_fly_start` started (waits for it)."""
    try:
        stdout, stderr = proc.communicate(timeout=3600)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    last = stdout.strip().splitlines()[-1] if stdout.strip() else ""
    if proc.returncode != 0 or not last.startswith("{"):
        return {"error": f"exit {proc.returncode}: {(stderr.strip().splitlines() or [''])[-1]}"}
    r = json.loads(last)
    r["sim_per_cpu"] = r["sim_s"] / r["cpu_s"]
    return r


def truth_rms_difference_m(log_a: str, log_b: str) -> tuple[float, float]:
    """RMS and max of |p_a − p_b| (m) of two flights' truth positions on their common time stamps."""
    import numpy as np

    a, b = np.load(log_a), np.load(log_b)
    ta, tb = a["truth_t_us"], b["truth_t_us"]
    common, ia, ib = np.intersect1d(ta, tb, return_indices=True)
    if len(common) == 0:
        return float("nan"), float("nan")
    d = np.linalg.norm(a["truth_pos_m"][ia] - b["truth_pos_m"][ib], axis=1)
    return float(np.sqrt(np.mean(d ** 2))), float(np.max(d))


def closed_loop(duration_s: float, baseline: str | None, estimators: tuple[str, ...], *, warm_up: bool = True,
                repeats: int = 1, simultaneous: bool = False) -> dict:
    """Simulated s per process CPU s of this tree (and of ``baseline``, a git revision, in a worktree).

    ``repeats`` > 1 (with a baseline): that many pairs of flights, the order alternating (this tree first in even
    pairs, the baseline first in odd ones; a warm-up before each tree's first flight only); ``ratio_<est>`` is the
    median of the pairs' ratios (``ratios_<est>``: each pair's), ``this_<est>``/``baseline_<est>`` the first pair's
    flights. The machine's run-to-run spread (±5 % on a quiet shared 2-core machine; its speed was seen to drift
    by 1.7 × within an hour) needs several pairs. ``simultaneous``: the two flights of a pair run at the same time,
    each pinned to one of CPUs 0 and 1 (swapped every pair), so that a drift of the machine's speed hits both alike
    (both then share the memory bus and caches: their CPU s are higher than alone)."""
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="bench_companion_"))
    res: dict = {"duration_s": duration_s}
    wt = None
    try:
        if baseline:
            wt = tmp / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), baseline],
                           check=True, capture_output=True)
        for est in estimators:
            ratios: list[float] = []
            for k in range(max(1, repeats) if wt is not None else 1):
                order = [("this", ROOT), ("base", wt)] if k % 2 == 0 else [("base", wt), ("this", ROOT)]
                got: dict[str, dict] = {}
                if simultaneous and wt is not None:
                    procs = {who: _fly_start(tree, duration_s, est, tmp / f"{who}_{est}_{k}",
                                             warm_up=warm_up and k == 0, cpu=(i + k) % 2)
                             for i, (who, tree) in enumerate(order)}
                    got = {who: _fly_finish(p) for who, p in procs.items()}
                for who, tree in order:
                    if tree is None or who in got:
                        continue
                    got[who] = fly_in_tree(tree, duration_s, est, tmp / f"{who}_{est}_{k}", warm_up=warm_up and k == 0)
                if k == 0:
                    res[f"this_{est}"] = got["this"]
                    if "base" in got:
                        res[f"baseline_{est}"] = got["base"]
                a, b = got["this"], got.get("base")
                if b is not None and "error" not in a and "error" not in b:
                    ratios.append(a["sim_per_cpu"] / b["sim_per_cpu"])
                    if k == 0:
                        res[f"truth_rms_diff_m_{est}"], res[f"truth_max_diff_m_{est}"] = \
                            truth_rms_difference_m(a["log"], b["log"])
            if ratios:
                res[f"ratios_{est}"] = ratios
                res[f"ratio_{est}"] = float(statistics.median(ratios))
    finally:
        if wt is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)
    return res


# ------------------------------------------------------------------------------------------------ networked
def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def receiver(endpoint: str, prefix: str) -> None:
    """Receiver process: every est/state record's (seq, receive time) and every bare payload's latency."""
    import threading

    import zenoh

    from companion.telemetry.records import decode_payload

    cfg = TelemetryConfig(prefix="rx", listen=(), connect=(endpoint,))
    conf = zenoh_config(cfg, listen=())
    conf.insert_json5("scouting/delay", "0")
    s = zenoh.open(conf)
    lock = threading.Lock()
    ours: dict[int, int] = {}
    bare: list[int] = []

    def on_state(sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        seq, _rec = decode_payload(Topic.STATE, sample.payload.to_bytes())
        with lock:
            ours[seq] = t

    def on_bare(sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        (t0,) = STAMP.unpack_from(sample.payload.to_bytes())
        with lock:
            bare.append(t - t0)

    subs = [s.declare_subscriber(f"{prefix}/1/est/state", on_state),
            s.declare_subscriber(f"{prefix}/1/{BARE_SUFFIX}", on_bare)]
    print("ready", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    stop.wait()
    for sub in subs:
        sub.undeclare()
    with lock:
        print(json.dumps({"ours": ours, "bare": bare}), flush=True)
    s.close()


def networked(seconds: float) -> dict:
    from sitl.clock import ScaledTimeLoop, frozen_startup_heap
    from sitl.scenario import load_scenario

    inst = next((i for i in range(2, 10)
                 if all(_udp_free(p) for p in (14540 + i, 14580 + i, 18570 + i))), None)
    if inst is None:
        return {"error": "no free PX4 instance"}
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_companion_{os.getpid()}.toml"
    hover = (ROOT / "sitl/scenarios/hover.toml").read_text()
    if 'aiding = "vision"' not in hover:  # the companion's ODOMETRY must be what PX4 navigates on
        raise RuntimeError("sitl/scenarios/hover.toml no longer flies on the companion's ODOMETRY (px4.aiding)")
    tmp.write_text(hover)
    sitl = subprocess.Popen([sys.executable, "-m", "sitl", "serve", "--scenario", str(tmp), "-i", str(inst),
                             "--speed", "1", "--gcs-remote-port", str(_free_tcp()), "--duration",
                             str(seconds + 60)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    endpoint = f"tcp/127.0.0.1:{_free_tcp()}"
    prefix = f"bench{os.getpid()}/uwb"
    rx = None
    pub_times: list[int] = []
    bare_pub: list[object] = []
    orig_make = TelemetryComponent.build

    def make(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        tel = orig_make(self, *args, **kwargs)
        orig_publish = tel.publish

        def publish(rec, *, force=False):  # noqa: ANN001, ANN202
            ok = orig_publish(rec, force=force)
            if ok and isinstance(rec, StateRecord):
                pub_times.append(time.monotonic_ns())
                if not bare_pub and tel.session is not None:
                    import zenoh

                    bare_pub.append(tel.session.declare_publisher(
                        f"{prefix}/1/{BARE_SUFFIX}", congestion_control=zenoh.CongestionControl.DROP))
                if bare_pub:  # half a period later: not in the same zenoh batch as ours
                    asyncio.get_running_loop().call_later(0.005, put_bare)
            return ok

        def put_bare() -> None:
            import zenoh

            try:
                bare_pub[0].put(STAMP.pack(time.monotonic_ns()))  # type: ignore[attr-defined]
            except zenoh.ZError:
                pass  # the session closed at the end of the run

        tel.publish = publish  # type: ignore[method-assign]
        return tel

    TelemetryComponent.build = make  # type: ignore[method-assign]
    try:
        assert "uwb-sitl" in sitl.stdout.readline()
        sc = load_scenario(tmp)
        tel_cfg = TelemetryConfig(prefix=prefix, vehicle="1", listen=(endpoint,))
        cfg = _cfg(sc, hover_s=seconds, telemetry=tel_cfg)
        comp = runtime_app.Companion(cfg, recorder=FlightRecorder(), truth=False)

        async def main():  # noqa: ANN202
            nonlocal rx
            run = asyncio.ensure_future(comp.run(f"udpin://127.0.0.1:{14540 + inst}"))
            while comp.telemetry.publisher is None or not comp.telemetry.publisher.is_open:
                await asyncio.sleep(0.05)
            rx = subprocess.Popen([sys.executable, __file__, "--receiver", endpoint, prefix],
                                  stdout=subprocess.PIPE, text=True)
            await asyncio.to_thread(rx.stdout.readline)  # "ready"
            return await run

        # as `uwb-companion fly --connect` does: the estimator's kernels loaded before the clock runs, the
        # start-up heap frozen out of the garbage collector's full collections
        python_estimator(cfg)
        with frozen_startup_heap(), asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(1.0)) as r:
            report = r.run(main())
        time.sleep(0.3)
        rx.send_signal(signal.SIGINT)
        data = json.loads(rx.communicate(timeout=20)[0].splitlines()[-1])
    finally:
        TelemetryComponent.build = orig_make  # type: ignore[method-assign]
        for p in (rx, sitl):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        tmp.unlink(missing_ok=True)
    comp_ = comp
    meter = comp_.sched.meters["estimator"]
    lat = list(meter._all_lateness)  # noqa: SLF001
    odom_age = [row[1] for row in comp_.recorder._rows["odom"]]  # noqa: SLF001
    ours = {int(k): v for k, v in data["ours"].items()}
    zl = [(ours[k] - pub_times[k]) / 1e3 for k in ours if k < len(pub_times)]
    bare = [v / 1e3 for v in data["bare"]]
    st = {s.name: s for s in report.scheduler}
    return {
        "instance": inst, "imu_rate_hz": st["estimator"].rate_hz,
        "estimator_lateness_p50_us": _pct(lat, 50), "estimator_lateness_p99_us": _pct(lat, 99),
        "estimator_exec_p50_us": st["estimator"].exec_p50_us, "estimator_lateness_max_us": max(lat, default=float("nan")),
        "estimator_missed_pct": 100.0 * st["estimator"].missed / max(1, st["estimator"].runs),
        "odometry_age_p50_us": _pct(odom_age, 50), "odometry_age_p99_us": _pct(odom_age, 99),
        "odometry_rate_hz": st["odometry"].rate_hz,
        "odometry_lateness_p99_us": st["odometry"].lateness_p99_us,
        "zenoh_ours_p50_us": _pct(zl, 50), "zenoh_ours_p99_us": _pct(zl, 99), "zenoh_ours_n": len(zl),
        "zenoh_bare_p50_us": _pct(bare, 50), "zenoh_bare_p99_us": _pct(bare, 99), "zenoh_bare_n": len(bare),
        "state_published": len(pub_times), "state_received": len(ours),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--part", choices=("all", "embedded", "networked", "closed-loop"), default="all")
    ap.add_argument("--baseline", metavar="REV", help="closed-loop: also fly REV (a git worktree) and print the ratio")
    ap.add_argument("--duration", type=float, default=40.0,
                    help="closed-loop: the scenario duration of `uwb-companion fly --duration` (40 s)")
    ap.add_argument("--estimators", default="python,c", help="closed-loop: backends to fly (python,c)")
    ap.add_argument("--sim-s", type=float, default=40.0, help="simulated seconds of the embedded run (40)")
    ap.add_argument("--seconds", type=float, default=20.0, help="hover seconds of the networked run (20)")
    ap.add_argument("--no-profile", action="store_true", help="skip the cProfile run")
    ap.add_argument("--no-warm-up", action="store_true",
                    help="closed-loop: no 2 s warm-up flight (compiles each tree's numba kernels) before the timed one")
    ap.add_argument("--repeats", type=int, default=1,
                    help="closed-loop with --baseline: pairs of flights, in alternating order; the median ratio (1)")
    ap.add_argument("--simultaneous", action="store_true",
                    help="closed-loop with --baseline: fly each pair at the same time, one flight per CPU (a drift "
                         "of the machine's speed then hits both flights of a pair)")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    ap.add_argument("--receiver", nargs=2, metavar=("ENDPOINT", "PREFIX"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receiver:
        receiver(*args.receiver)
        return
    print(f"bench_companion: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, "
          f"Python {sys.version.split()[0]}")
    figures: dict = {}
    if args.part in ("all", "embedded"):
        e = embedded(args.sim_s, not args.no_profile)
        base_sitl = sitl_alone(min(args.sim_s, 20.0))
        n_ticks = 20_000
        ekf_us = ekf_alone(n_ticks)
        e.update({"sitl_alone_rtf": base_sitl, "ekf_alone_us_per_tick": ekf_us})
        figures["embedded"] = e
        print(f"\n1. embedded lockstep, hover, 1 kHz IMU, {e['sim_s']:.0f} s simulated")
        print(f"   real-time factor          {e['rtf']:6.2f} x   (target >= 10 x)")
        print(f"   SITL alone (same loop)    {base_sitl:6.2f} x   -> SITL + companion is "
              f"{base_sitl / e['rtf']:.1f} x slower than the SITL alone")
        print(f"   EKF alone                 {ekf_us:6.1f} µs per 1 kHz tick -> at most "
              f"{1e6 / ekf_us / 1000:.1f} x real time for the filter alone")
        bodies = ", ".join(f"{k} {v[0]:.0f}" for k, v in e["exec_us"].items())
        print(f"   task bodies, wall µs p50:  {bodies}")
        if "profile" in e:
            print(f"   profile (cProfile, tottime shares; profiled run {e['profiled_wall_s']:.1f} s wall):")
            for k, v in sorted(e["profile"].items(), key=lambda kv: -kv[1]):
                print(f"     {k:<44} {100 * v:5.1f} %")
    if args.part in ("all", "closed-loop"):
        ests = tuple(e for e in args.estimators.split(",") if e)
        c = closed_loop(args.duration, args.baseline, ests, warm_up=not args.no_warm_up, repeats=args.repeats,
                        simultaneous=args.simultaneous)
        figures["closed_loop"] = c
        print(f"\n0. uwb-companion fly (lockstep), hover --duration {args.duration:g}, failsafe on, telemetry on:"
              " simulated s per process CPU s")
        for est in ests:
            for who in ("this", "baseline"):
                r = c.get(f"{who}_{est}")
                if r is None:
                    continue
                name = "this tree" if who == "this" else f"baseline {args.baseline}"
                if "error" in r:
                    print(f"   {est:<6} {name:<22} {r['error']}")
                    continue
                print(f"   {est:<6} {name:<22} {r['sim_per_cpu']:6.2f} sim s / CPU s  ({r['sim_s']:.1f} sim s, "
                      f"{r['cpu_s']:.1f} CPU s, {r['wall_s']:.1f} wall s)")
            if f"ratio_{est}" in c:
                rs = c[f"ratios_{est}"]
                print(f"   {est:<6} ratio this / baseline    {c[f'ratio_{est}']:6.2f} x"
                      + (f" (median of {len(rs)} {'simultaneous' if args.simultaneous else 'alternating'} pairs: "
                         f"{', '.join(f'{r:.3f}' for r in rs)})"
                         if len(rs) > 1 else "")
                      + f";  truth position vs the baseline's flight: RMS {1e3 * c[f'truth_rms_diff_m_{est}']:.1f} mm, "
                      f"max {1e3 * c[f'truth_max_diff_m_{est}']:.1f} mm")
    if args.part in ("all", "networked"):
        n = networked(args.seconds)
        figures["networked"] = n
        print(f"\n2. networked at 1x: uwb-sitl serve (instance {n.get('instance')}) over loopback UDP")
        if "error" in n:
            print("   " + n["error"])
        else:
            print(f"   HIGHRES_IMU measured      {n['imu_rate_hz']:7.1f} Hz (requested 1000)")
            print(f"   estimator lateness        p50 {n['estimator_lateness_p50_us']:7.0f} µs  p99 "
                  f"{n['estimator_lateness_p99_us']:7.0f} µs  max {n['estimator_lateness_max_us']:7.0f} µs  "
                  f"(IMU sample age at the filter), {n['estimator_missed_pct']:.2f} % of deadlines missed")
            print(f"   ODOMETRY latency          p50 {n['odometry_age_p50_us']:7.0f} µs  p99 "
                  f"{n['odometry_age_p99_us']:7.0f} µs  (estimate age at the send), "
                  f"{n['odometry_rate_hz']:.1f} Hz")
            print("\n3. zenoh est/state publish -> receive, another process, during the flight")
            print(f"   companion (TelemetryPublisher + decode)  p50 {n['zenoh_ours_p50_us']:6.0f} µs  p99 "
                  f"{n['zenoh_ours_p99_us']:6.0f} µs  (n {n['zenoh_ours_n']})")
            print(f"   bare zenoh put, same session             p50 {n['zenoh_bare_p50_us']:6.0f} µs  p99 "
                  f"{n['zenoh_bare_p99_us']:6.0f} µs  (n {n['zenoh_bare_n']})")
            print(f"   ratio                                    p50 "
                  f"{n['zenoh_ours_p50_us'] / n['zenoh_bare_p50_us']:.2f} x  p99 "
                  f"{n['zenoh_ours_p99_us'] / n['zenoh_bare_p99_us']:.2f} x  (target <= 2 x)")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, default=float))


if __name__ == "__main__":
    main()
