#!/usr/bin/env python3
"""Benchmark of the emulated PX4 SITL: lockstep real-time factor, and COMMAND_LONG → COMMAND_ACK latency.

    python bench/bench_sitl_px4.py [--seconds 20] [--commands 400]

1. Lockstep: the whole vehicle (physics, sensors, flight stack, MAVLink endpoint encoding every stream of both
   links, HIGHRES_IMU at 250 Hz on the onboard link) hovering in Hold, bytes drained by an in-memory client.
   Printed beside the vehicle core alone (physics + sensors) measured in the same run, and the per-part split.
2. Wall clock (``uwb-sitl serve`` path, ScaledTimeLoop at 1x, UDP on loopback): time from sending a COMMAND_LONG
   to receiving its COMMAND_ACK, p50/p99/max over ``--commands`` commands (MAV_CMD_REQUEST_MESSAGE for
   HOME_POSITION, which is ACKed and answered at once), from a client in another process.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import statistics
import subprocess
import sys
import textwrap
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sitl.mavlink.transport import InMemoryTransport, pipe_pair
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario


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


def lockstep_factor(seconds: float) -> dict[str, float]:
    inst, tr, (run,) = hovering_instance()
    steps = round(seconds * 1000)
    t0 = time.perf_counter()
    run(steps)
    total = time.perf_counter() - t0
    # the same vehicle core alone (physics + sensors): put it back in an exact hover (fixed hover rotor speeds,
    # no controller), so that it keeps flying rather than settling on the floor, where physics is cheap
    from sitl.physics import RigidBodyState

    veh = inst.vehicle
    af = veh.scenario.vehicle
    w = af.hover_omega_rad_s()
    st = veh.quad.state
    veh.quad.reset(RigidBodyState(st.position_m, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                                  af.rotor_spin * w))
    veh.set_rotor_commands([w] * af.n_rotors)
    t0 = time.perf_counter()
    for _ in range(steps):
        veh.step()
    core = time.perf_counter() - t0
    assert veh.quad.contact.value == "airborne", "the reference hover must stay in the air"
    return {"whole": seconds / total, "core": seconds / core, "stack_and_mavlink_share": 1 - core / total}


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
    args = parser.parse_args()
    f = lockstep_factor(args.seconds)
    print("Emulated PX4 SITL, lockstep, hovering in Hold, HIGHRES_IMU at 250 Hz, both links' streams encoded")
    print(f"  whole vehicle        {f['whole']:7.1f} x real time   (target >= 20 x)")
    print(f"  vehicle core alone   {f['core']:7.1f} x real time   (physics + sensors, same run)")
    print(f"  flight stack + MAVLink take {100 * f['stack_and_mavlink_share']:.0f} % of the whole")
    lat = sorted(ack_latency(args.commands))
    if lat:
        p = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))]  # noqa: E731
        print(f"COMMAND_LONG -> COMMAND_ACK, wall clock 1x over UDP, {len(lat)} commands from another process:")
        print(f"  p50 {p(0.5) * 1e3:.2f} ms   p99 {p(0.99) * 1e3:.2f} ms   max {lat[-1] * 1e3:.2f} ms   "
              f"(MAVSDK's timeout: 500 ms); mean {statistics.mean(lat) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
