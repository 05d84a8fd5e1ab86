#!/usr/bin/env python3
"""Benchmark of the emulated PX4 SITL: lockstep real-time factor, and COMMAND_LONG → COMMAND_ACK latency.

    python bench/bench_sitl_px4.py [--seconds 20] [--commands 400] [--baseline cc840d0] [--repeats 2]

1. Lockstep: the whole vehicle (physics, sensors, flight stack, MAVLink endpoint encoding every stream of both
   links, HIGHRES_IMU at 250 Hz on the onboard link) hovering in Hold, bytes drained by an in-memory client, in
   simulated seconds per process CPU-second (``time.process_time``). Split into the MAVLink endpoint (the same run
   with the endpoint's output switched off), the flight stack + runner, and the vehicle core alone (physics +
   sensors, kept hovering). Measured for this tree and for ``--baseline`` (a temporary git worktree of that commit)
   in separate processes, alternating, in the same run; printed side by side with their ratio. The clients' frames
   of the warm-up (boot, arming, take-off, hover; both links) are hashed in each run: equal hashes for this tree and
   the baseline mean byte-identical MAVLink output (and the runs of one tree must agree).
2. Wall clock (``uwb-sitl serve`` path, ScaledTimeLoop at 1x, UDP on loopback): time from sending a COMMAND_LONG
   to receiving its COMMAND_ACK, p50/p99/max over ``--commands`` commands (MAV_CMD_REQUEST_MESSAGE for
   HOME_POSITION, which is ACKed and answered at once), from a client in another process.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Iterator
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from sitl.mavlink.transport import InMemoryTransport, pipe_pair
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario

#: the commit before the current lockstep speed work (the "before" figure)
BASELINE = "cc840d0"


@contextlib.contextmanager
def worktree(repo: Path, rev: str) -> Iterator[Path]:
    """A temporary detached git worktree of ``rev`` (removed afterwards)."""
    path = Path(tempfile.mkdtemp(prefix="bench_sitl_px4_base_"))
    subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(path), rev], check=True,
                   capture_output=True)
    try:
        yield path
    finally:
        subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(path)], capture_output=True)


def hovering_instance() -> tuple[SitlInstance, InMemoryTransport, list]:
    inst = SitlInstance(load_scenario("sitl_default"))
    a, b = pipe_pair()
    c, d = pipe_pair()
    tr = InMemoryTransport(inst.endpoint, {"onboard": a, "gcs": c})
    m = mav.MAVLink(None, 255, 190)
    b.send(mav.MAVLink_command_long_message(1, 1, 511, 0, 105, 4000, 0, 0, 0, 0, 0).pack(m))  # HIGHRES_IMU 250 Hz
    ends = [b, d]

    def run(n: int) -> None:
        for _ in range(n):
            inst.step()
            tr.pump(inst.now_us)
            for e in ends:
                while e.recv_nowait() is not None:
                    pass

    run(3000)
    inst.stack.arm(False, inst.now_us)
    inst.stack.takeoff(None, None, None, inst.now_us)
    run(9000)
    return inst, tr, [run]


#: measures one tree's lockstep speed in its own process (CPU seconds: time.process_time), printing JSON; uses only
#: ``hovering_instance()`` of that tree's bench, so the same code measures this tree and a baseline commit's
MEASURE = textwrap.dedent('''
    import hashlib, json, sys, time
    import numpy as np
    sys.path.insert(0, "bench")
    from bench_sitl_px4 import hovering_instance
    from sitl.mavlink.transport import PipeEnd
    from sitl.physics import RigidBodyState
    seconds = float(sys.argv[1])
    steps = round(seconds * 1000)
    # the clients' frames of the warm-up (boot, arming, take-off, 9 s of hover; both links, in order) hashed: the
    # same hash for two trees means byte-identical MAVLink output; the timed runs below read the pipes unhashed
    digest = hashlib.sha256()
    recv_nowait = PipeEnd.recv_nowait

    def hashed(self):
        data = recv_nowait(self)
        if data is not None:
            digest.update(data)
        return data
    PipeEnd.recv_nowait = hashed
    inst, tr, (run,) = hovering_instance()
    PipeEnd.recv_nowait = recv_nowait
    ep = inst.endpoint
    t0 = time.process_time(); run(steps); whole = time.process_time() - t0
    # the same, the endpoint's output switched off (on_tick answers nothing; the flight is the same)
    tick = ep.on_tick
    ep.on_tick = lambda now_us, snapshot=None: []
    t0 = time.process_time(); run(steps); no_ep = time.process_time() - t0
    ep.on_tick = tick
    # the vehicle core alone (physics + sensors), put back in an exact hover (fixed hover rotor speeds, no
    # controller) so that it keeps flying rather than settling on the floor, where physics is cheap
    veh = inst.vehicle
    af = veh.scenario.vehicle
    w = af.hover_omega_rad_s()
    st = veh.quad.state
    veh.quad.reset(RigidBodyState(st.position_m, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                                  af.rotor_spin * w))
    veh.set_rotor_commands([w] * af.n_rotors)
    t0 = time.process_time()
    for _ in range(steps):
        veh.step()
    core = time.process_time() - t0
    assert veh.quad.contact.value == "airborne", "the reference hover must stay in the air"
    print(json.dumps({"whole_cpu_s": whole, "no_endpoint_cpu_s": no_ep, "core_cpu_s": core, "seconds": seconds,
                      "frames_sha256": digest.hexdigest()}))
''')


def measure_tree(tree: Path, seconds: float) -> dict[str, float]:
    """Lockstep CPU time of ``tree``'s vehicle (its own process, its own sources first on the path)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", MEASURE, str(seconds)], cwd=tree, env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    s = r["seconds"]
    return {"frames_sha256": r["frames_sha256"], "whole": s / r["whole_cpu_s"], "core": s / r["core_cpu_s"],
            "endpoint_ms_per_s": 1e3 * (r["whole_cpu_s"] - r["no_endpoint_cpu_s"]) / s,
            "stack_ms_per_s": 1e3 * (r["no_endpoint_cpu_s"] - r["core_cpu_s"]) / s,
            "core_ms_per_s": 1e3 * r["core_cpu_s"] / s}


def best_of(tree: Path, seconds: float, runs: list[dict[str, float]]) -> dict[str, float]:
    """Add a run; the best so far of each figure (highest factor, lowest CPU ms: the least disturbed by load)."""
    runs.append(measure_tree(tree, seconds))
    if len({r["frames_sha256"] for r in runs}) != 1:
        raise SystemExit(f"{tree}: the clients' frames differ between two runs of the same tree (not reproducible)")
    return {k: runs[0][k] if k == "frames_sha256" else (max if k in ("whole", "core") else min)(r[k] for r in runs)
            for k in runs[0]}


CLIENT = textwrap.dedent('''
    import socket, sys, time
    from pymavlink.dialects.v20 import common as mav
    port, n = int(sys.argv[1]), int(sys.argv[2])
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", port)); s.settimeout(2.0)
    m = mav.MAVLink(None, 245, 190)
    data, addr = s.recvfrom(65536)             # the vehicle's first datagram tells us where it is
    lat = []
    for k in range(n):
        msg = mav.MAVLink_command_long_message(0, 0, 512, k % 2, 242, 0, 0, 0, 0, 0, 0)
        t0 = time.perf_counter(); s.sendto(msg.pack(m), addr)
        while True:
            data, _ = s.recvfrom(65536)
            got = [x for x in (m.parse_buffer(data) or []) if x.get_type() == "COMMAND_ACK"]
            if got:
                lat.append(time.perf_counter() - t0); break
        time.sleep(0.02)
    print(" ".join(f"{x:.6f}" for x in lat))
''')


def ack_latency(n: int) -> list[float]:
    from sitl.clock import ScaledTimeLoop
    from sitl.mavlink.transport import px4_sitl_links
    from sitl.runner import serve_udp

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    instance = SitlInstance(load_scenario("sitl_default"), instance=7)
    links = [lk if lk.name != "onboard" else type(lk)(lk.name, lk.kind, lk.bind_host, 0, lk.remote_host, port)
             for lk in px4_sitl_links(7, ephemeral=True)]

    async def main() -> list[float]:
        server = await serve_udp(instance, links)
        proc = await asyncio.create_subprocess_exec(sys.executable, "-c", CLIENT, str(port), str(n),
                                                    stdout=subprocess.PIPE)
        out, _ = await proc.communicate()
        await server.close()
        return [float(x) for x in out.split()]

    with asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(1.0)) as runner:
        return runner.run(main())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds in lockstep")
    parser.add_argument("--commands", type=int, default=400, help="COMMAND_LONGs for the latency measurement")
    parser.add_argument("--baseline", default=BASELINE, help="git revision measured beside this tree (in a temporary "
                        "worktree); '' to skip")
    parser.add_argument("--repeats", type=int, default=2, help="alternating runs per tree; the best is shown")
    args = parser.parse_args()
    here = Path(__file__).resolve().parent.parent
    with contextlib.ExitStack() as stack:
        base_tree = stack.enter_context(worktree(here, args.baseline)) if args.baseline else None
        now_runs: list[dict[str, float]] = []
        base_runs: list[dict[str, float]] = []
        for _ in range(max(1, args.repeats)):  # alternate, so that both see the same load of the machine
            f = best_of(here, args.seconds, now_runs)
            b = best_of(base_tree, args.seconds, base_runs) if base_tree is not None else None
    print("Emulated PX4 SITL, lockstep, hovering in Hold, HIGHRES_IMU at 250 Hz, both links' streams encoded;")
    print(f"x real time per process CPU-second; each figure the best of {max(1, args.repeats)} alternating runs "
          f"of {args.seconds:g} s")
    cols = f"{'':34s}{'this tree':>12s}" + (f"{'base ' + args.baseline:>16s}{'ratio':>8s}" if b else "")
    print(cols)
    rows = [("whole vehicle  [x real time]", "whole", "{:12.1f}"), ("vehicle core alone  [x real time]", "core", "{:12.1f}"),
            ("MAVLink endpoint  [CPU ms / sim s]", "endpoint_ms_per_s", "{:12.1f}"),
            ("flight stack + runner  [ms / s]", "stack_ms_per_s", "{:12.1f}"),
            ("physics + sensors  [ms / s]", "core_ms_per_s", "{:12.1f}")]
    for label, key, fmt in rows:
        line = f"{label:34s}" + fmt.format(f[key])
        if b:
            line += f"{b[key]:16.1f}{f[key] / b[key]:8.2f}"
        print(line)
    print("  target: whole vehicle >= 20 x real time")
    print(f"clients' frames of the warm-up (sha256): this tree {f['frames_sha256'][:16]}"
          + (f", base {b['frames_sha256'][:16]}: {'identical' if f['frames_sha256'] == b['frames_sha256'] else 'DIFFERENT'}"
             if b else ""))
    lat = sorted(ack_latency(args.commands))
    if lat:
        p = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))]  # noqa: E731
        print(f"COMMAND_LONG -> COMMAND_ACK, wall clock 1x over UDP, {len(lat)} commands from another process:")
        print(f"  p50 {p(0.5) * 1e3:.2f} ms   p99 {p(0.99) * 1e3:.2f} ms   max {lat[-1] * 1e3:.2f} ms   "
              f"(MAVSDK's timeout: 500 ms); mean {statistics.mean(lat) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
