"""Benchmark of the companion's MAVLink link (``companion.link``): decode and encode costs, IMU ingest rate.

Measured in one run on one core, each against its baseline (pymavlink 2.4.50, the parser PX4-era Python tools
use):

- decode cost per HIGHRES_IMU and per UWB_RANGE frame: pymavlink ``MAVLink.parse_buffer`` (+ building the same
  FLU sample from the message object, so both produce what the estimator needs) vs the link's pre-filtered
  path (``FrameParser`` + ``struct.unpack`` straight into ``ImuSample``), and the link's full ``receive``
  (sysid/flood/NaN/order checks, rate accounting, clock offset);
- encode cost per ODOMETRY: pymavlink message object ``pack`` (values already in NED) vs the link's
  ``core.odometry`` (frame conversion + 6×6 covariance transform + framing);
- the sustained HIGHRES_IMU rate one core can ingest (1 / cost), for one frame per datagram (lockstep pipe)
  and ten frames per datagram (PX4 packs its UDP datagrams).

In-process link of the embedded closed loop (``uwb-companion fly``), bytes vs typed, in the same run:

- the link's cost per simulated second: the vehicle's output of a real embedded hover (every message the
  endpoint emitted on the companion's link, recorded once) is replayed through both pipe modes, vehicle encode
  (``FrameEncoder.encode_message`` vs ``frame_message``) + pipe + the companion's ``PipeTransport`` and
  ``VehicleLinkCore.receive`` (parser + decoders vs the typed path), CPU-ms (``time.process_time``) per
  simulated second, best of ``--repeats``; plus what the vehicle spends parsing the companion's bytes
  (``MessageParser.feed``, the same in both modes);
- the whole embedded flight (``fly_embedded(link_mode=...)``, same seed), CPU-seconds and simulated seconds per
  CPU-second both ways, the modes alternated, best of ``--repeats``.

Run: ``.venv/bin/python bench/bench_link.py [--seconds 0.5] [--hover-s 3] [--repeats 2] [--no-flight]``.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import time

import numpy as np

from companion.link import LinkConfig, VehicleLinkCore
from companion.link.messages import ImuSample
from uwbproto import frames as F
from uwbproto.dialect import uwb as d
from uwbproto.framing import FrameParser

N_FRAMES = 2000


def _frame(msg, sysid=1, compid=1, seq=0) -> bytes:
    mav = d.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))


def imu_frames(n: int) -> list[bytes]:
    nan = math.nan
    return [_frame(d.MAVLink_highres_imu_message(1000 * (k + 1), 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, nan, nan,
                                                 nan, 1013.0, 0.0, nan, 25.0, 0x3F, 0), seq=k & 0xFF)
            for k in range(n)]


def uwb_frames(n: int) -> list[bytes]:
    return [_frame(d.MAVLink_uwb_range_message(1000 * (k + 1), 3.0 + 0.001 * k, 0.1, math.nan, k % 4,
                                               k & 0xFFFF, 0), compid=158, seq=k & 0xFF) for k in range(n)]



def _best_us_per_item(fn, items: int, seconds: float) -> float:
    """Best of several repetitions of ``fn()`` (which handles ``items`` items), µs per item."""
    times = []
    deadline = time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() > deadline and len(times) >= 3:
            break
    return min(times) / items * 1e6


def bench_decode(frames: list[bytes], kind: str, seconds: float) -> dict[str, float]:
    now = [0]

    def pymavlink_path():
        mav = d.MAVLink(None)
        mav.robust_parsing = True
        out = []
        for data in frames:
            for m in mav.parse_buffer(data) or []:
                if kind == "imu":
                    out.append(ImuSample(m.time_usec, 0, F.frd_xyz_to_flu(m.xgyro, m.ygyro, m.zgyro),
                                         F.frd_xyz_to_flu(m.xacc, m.yacc, m.zacc)))
                else:
                    out.append((m.time_usec, m.anchor_id, m.range_m))
        assert len(out) == len(frames)

    def parser_only():
        p = FrameParser()
        n = 0
        for data in frames:
            n += len(p.feed(data))
        assert n == len(frames)

    def link_receive():
        rates = {"HIGHRES_IMU": 1e9} if kind == "imu" else {}
        core = VehicleLinkCore(LinkConfig(stream_rates_hz=rates, flood_floor_hz=1e9))
        core.receive(_frame(d.MAVLink_heartbeat_message(2, 12, 29, 0, 3, 3)), 0)
        n = 0
        t = now[0]
        for data in frames:
            t += 1000
            n += len(core.receive(data, t))
        assert n >= len(frames), n

    return {"pymavlink": _best_us_per_item(pymavlink_path, len(frames), seconds),
            "parser": _best_us_per_item(parser_only, len(frames), seconds),
            "link": _best_us_per_item(link_receive, len(frames), seconds)}


def bench_batched_imu(frames: list[bytes], seconds: float) -> dict[str, float]:
    batches = [b"".join(frames[i:i + 10]) for i in range(0, len(frames), 10)]

    def pymavlink_path():
        mav = d.MAVLink(None)
        mav.robust_parsing = True
        n = 0
        for data in batches:
            for m in mav.parse_buffer(data) or []:
                ImuSample(m.time_usec, 0, F.frd_xyz_to_flu(m.xgyro, m.ygyro, m.zgyro),
                          F.frd_xyz_to_flu(m.xacc, m.yacc, m.zacc))
                n += 1
        assert n == len(frames)

    def link_receive():
        core = VehicleLinkCore(LinkConfig(stream_rates_hz={"HIGHRES_IMU": 1e9}, flood_floor_hz=1e9))
        core.receive(_frame(d.MAVLink_heartbeat_message(2, 12, 29, 0, 3, 3)), 0)
        for k, data in enumerate(batches):
            core.receive(data, 10_000 * (k + 1))

    return {"pymavlink": _best_us_per_item(pymavlink_path, len(frames), seconds),
            "link": _best_us_per_item(link_receive, len(frames), seconds)}


def bench_odometry(seconds: float) -> dict[str, float]:
    n = 500
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    q = F.quat_from_yaw_enu(0.3)
    core = VehicleLinkCore(LinkConfig(stream_rates_hz={}))
    mav = d.MAVLink(None, srcSystem=1, srcComponent=191)
    pose = [float(x) for x in F.covariance_to_upper_triangle(cov)]

    def pymavlink_pack():
        for k in range(n):
            m = d.MAVLink_odometry_message(k, 20, 20, 2.0, 1.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3,
                                           0.0, 0.0, 0.0, pose, pose, 0, 4, 80)
            m.pack(mav)

    def link_full_covariance():
        for k in range(n):
            core.odometry(k, (1.0, 2.0, 3.0), q, velocity_enu_m_s=(0.1, 0.2, 0.3), pose_covariance=cov,
                          velocity_covariance=cov, quality=80)

    def link_variances():
        for k in range(n):
            core.odometry(k, (1.0, 2.0, 3.0), q, velocity_enu_m_s=(0.1, 0.2, 0.3),
                          position_var_enu_m2=(0.01, 0.01, 0.04), velocity_var_m2_s2=(0.01, 0.01, 0.01),
                          quality=80)

    return {"pymavlink": _best_us_per_item(pymavlink_pack, n, seconds),
            "link_cov6x6": _best_us_per_item(link_full_covariance, n, seconds),
            "link_variances": _best_us_per_item(link_variances, n, seconds)}


# ------------------------------------------------------------------------------- in-process link: bytes vs typed
def _embedded(hover_s: float, mode: str, record: bool = False) -> tuple[float, float, dict]:
    """One embedded hover (seed 2); returns (CPU-s, simulated s, recorded traffic if ``record``)."""
    from companion.runtime.config import CompanionConfig, RuntimeConfig
    from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for
    from sitl.mavlink.endpoint import MavlinkEndpoint
    from uwbproto.framing import FrameEncoder

    sc = embedded_scenario("hover", seed=2, duration_s=200.0)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False)), hover_s=hover_s)
    traffic: dict = {"down": [], "up": []}
    cur: dict = {"now": -1, "ep": None, "inner": False}
    orig = (MavlinkEndpoint.on_tick, MavlinkEndpoint.on_bytes, FrameEncoder.encode_message, FrameEncoder.encode_payload)
    if record:  # every message the endpoint encodes for the companion's link ("onboard"), at its vehicle time
        def note(enc: FrameEncoder, item: tuple) -> None:
            ep = cur["ep"]
            if ep is not None and any(e is enc for e in ep.links["onboard"].encoders.values()):
                down = traffic["down"]
                if not down or down[-1][0] != cur["now"]:
                    down.append((cur["now"], []))
                down[-1][1].append((enc.compid, item))

        def on_tick(self, now_us, snapshot=None):  # noqa: ANN001, ANN202
            cur["now"], cur["ep"] = now_us, self
            return orig[0](self, now_us, snapshot)

        def on_bytes(self, link, data, now_us, **kw):  # noqa: ANN001, ANN202, ANN003
            cur["now"], cur["ep"] = now_us, self
            traffic["up"].append(data)
            return orig[1](self, link, data, now_us, **kw)

        def encode_message(self, msg):  # noqa: ANN001, ANN202
            note(self, (msg,))
            cur["inner"] = True  # encode_message frames through encode_payload: one message, recorded once
            try:
                return orig[2](self, msg)
            finally:
                cur["inner"] = False

        def encode_payload(self, msgid, crc_extra, payload):  # noqa: ANN001, ANN202
            if not cur["inner"]:
                note(self, (msgid, crc_extra, payload))
            return orig[3](self, msgid, crc_extra, payload)

        MavlinkEndpoint.on_tick, MavlinkEndpoint.on_bytes = on_tick, on_bytes  # type: ignore[method-assign]
        FrameEncoder.encode_message, FrameEncoder.encode_payload = encode_message, encode_payload  # type: ignore
    try:
        t0 = time.process_time()
        res = fly_embedded(sc, cfg, link_mode=mode)
        cpu = time.process_time() - t0
    finally:
        MavlinkEndpoint.on_tick, MavlinkEndpoint.on_bytes = orig[0], orig[1]  # type: ignore[method-assign]
        FrameEncoder.encode_message, FrameEncoder.encode_payload = orig[2], orig[3]  # type: ignore[method-assign]
    assert res.report.outcome is not None and res.report.outcome.phase == "landed", res.report.outcome
    return cpu, res.sim_s, traffic


def _replay(down: list, mode: str) -> tuple[float, float, float, tuple]:
    """The recorded vehicle output through one pipe mode: (encode, pipe, receive) CPU-s and the link's stats."""
    from companion.link.transport import PipeTransport
    from sitl.mavlink.transport import pipe_pair
    from uwbproto.framing import FrameEncoder

    vehicle_end, companion_end = pipe_pair(mode)
    tr = PipeTransport(companion_end)
    core = VehicleLinkCore(LinkConfig(expected_rates_hz={"UWB_RANGE": 40.0}))
    encoders: dict[int, FrameEncoder] = {}
    clock = time.process_time
    typed = mode == "typed"
    send, recv, receive = vehicle_end.send, tr.recv_nowait, core.receive
    t_enc = t_pipe = t_rx = 0.0
    n = 0
    gc.collect()
    gc.freeze()  # the recorded traffic is long-lived: keep the collector from rescanning it in every replay
    try:
        for now_us, outs in down:  # tick by tick, as in the flight: vehicle encode, pipe, companion's link
            t0 = clock()
            items = []
            for compid, item in outs:
                enc = encoders.get(compid)
                if enc is None:
                    enc = encoders[compid] = FrameEncoder(1, compid)
                if typed:
                    items.append(enc.frame_message(item[0]) if len(item) == 1 else enc.frame_payload(*item))
                else:
                    items.append(enc.encode_message(item[0]) if len(item) == 1 else enc.encode_payload(*item))
            t1 = clock()
            for x in items:
                send(x)
            got = []
            while (x := recv()) is not None:
                got.append(x)
            t2 = clock()
            for x in got:
                n += len(receive(x, now_us))
            t3 = clock()
            t_enc += t1 - t0
            t_pipe += t2 - t1
            t_rx += t3 - t2
    finally:
        gc.unfreeze()
    st = core.stats
    return t_enc, t_pipe, t_rx, (st.rx_frames, st.samples, st.rx_bytes, dict(st.dropped), dict(st.by_msgid), n)


def bench_in_process_link(hover_s: float, repeats: int, flight: bool) -> None:
    from uwbproto.framing import MessageParser

    cpu0, sim_s, traffic = _embedded(hover_s, "bytes", record=True)
    down, up = traffic["down"], traffic["up"]
    n_msgs = sum(len(o) for _, o in down)
    print(f"in-process link (embedded hover, {hover_s:g} s hover, {sim_s:.1f} s simulated; vehicle -> companion "
          f"{n_msgs} messages, companion -> vehicle {len(up)} datagrams; CPU-ms per simulated second, best of "
          f"{repeats}; load average {os.getloadavg()[0]:.1f})")
    best: dict[str, list[float]] = {}
    stats: dict[str, tuple] = {}
    for _ in range(repeats):
        for mode in ("bytes", "typed"):
            r = _replay(down, mode)
            stats[mode] = r[3]
            b = best.setdefault(mode, [math.inf] * 3)
            for i in range(3):
                b[i] = min(b[i], r[i])
    assert stats["bytes"] == stats["typed"], "the two modes must give the same link statistics"
    for mode in ("bytes", "typed"):
        e, p, r = (1e3 * x / sim_s for x in best[mode])
        print(f"  {mode:<6} vehicle encode {e:7.2f}  pipe {p:6.2f}  companion receive {r:7.2f}  "
              f"total {e + p + r:7.2f} ms/sim-s")
    tb, tt = sum(best["bytes"]), sum(best["typed"])
    print(f"  typed / bytes: x{tt / tb:.3f} of the link's cost ({1e3 * (tb - tt) / sim_s:.2f} CPU-ms saved per "
          f"simulated second); same link statistics in both modes: yes")
    t0 = time.process_time()
    for _ in range(repeats):
        mp = MessageParser()
        for data in up:
            mp.feed(data)
    t_up = (time.process_time() - t0) / repeats
    print(f"  companion -> vehicle (bytes in both modes): the vehicle's MessageParser.feed {1e3 * t_up / sim_s:.2f} "
          f"CPU-ms per simulated second")
    if not flight:
        return
    print(f"embedded flight, CPU-seconds (same seed, modes alternated, best of {repeats}; the recording run above "
          f"took {cpu0:.2f} CPU-s)")
    cpu: dict[str, float] = {}
    for _ in range(repeats):
        for mode in ("bytes", "typed"):
            c, sim, _ = _embedded(hover_s, mode)
            cpu[mode] = min(cpu.get(mode, math.inf), c)
    for mode in ("bytes", "typed"):
        print(f"  {mode:<6} {cpu[mode]:7.2f} CPU-s for {sim_s:.1f} simulated s: {sim_s / cpu[mode]:.2f} sim-s per "
              f"CPU-s")
    print(f"  typed / bytes: x{cpu['typed'] / cpu['bytes']:.3f} CPU-s (speed-up x{cpu['bytes'] / cpu['typed']:.3f}); "
          f"link share saved: {100 * (tb - tt) / cpu['bytes']:.1f} % of the bytes flight by the replay")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5,
                    help="time per measurement (the best repetition counts)")
    ap.add_argument("--hover-s", type=float, default=3.0, help="hover of the embedded flights (s)")
    ap.add_argument("--repeats", type=int, default=2, help="repetitions of the in-process measurements")
    ap.add_argument("--no-flight", action="store_true", help="skip the whole-flight CPU comparison")
    ap.add_argument("--only-in-process", action="store_true", help="only the bytes vs typed section")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.hover_s <= 0 or args.repeats < 1:
        ap.error("--seconds and --hover-s must be > 0 and --repeats >= 1")
    s = args.seconds
    if args.only_in_process:
        bench_in_process_link(args.hover_s, args.repeats, not args.no_flight)
        return 0

    imu = bench_decode(imu_frames(N_FRAMES), "imu", s)
    uwb = bench_decode(uwb_frames(N_FRAMES), "uwb", s)
    batched = bench_batched_imu(imu_frames(N_FRAMES), s)
    odo = bench_odometry(s)

    def row(name, us, base):
        return f"  {name:<44} {us:8.2f} µs  {1e6 / us:12,.0f} /s   x{base / us:5.2f} vs pymavlink"

    print("decode, one frame per datagram (baseline: pymavlink parse_buffer + the same FLU sample)")
    for label, r in (("HIGHRES_IMU", imu), ("UWB_RANGE", uwb)):
        print(f" {label}")
        print(row("pymavlink parse_buffer", r["pymavlink"], r["pymavlink"]))
        print(row("link FrameParser only", r["parser"], r["pymavlink"]))
        print(row("link receive (parse + checks + sample)", r["link"], r["pymavlink"]))
    print(" HIGHRES_IMU, ten frames per datagram")
    print(row("pymavlink parse_buffer", batched["pymavlink"], batched["pymavlink"]))
    print(row("link receive", batched["link"], batched["pymavlink"]))
    print("encode ODOMETRY")
    print(row("pymavlink message pack (NED given)", odo["pymavlink"], odo["pymavlink"]))
    print(row("link odometry (ENU->NED, 6x6 covariances)", odo["link_cov6x6"], odo["pymavlink"]))
    print(row("link odometry (ENU->NED, variances)", odo["link_variances"], odo["pymavlink"]))
    print("sustained HIGHRES_IMU ingest on one core (1 / decode cost)")
    print(f"  pymavlink      {1e6 / imu['pymavlink']:10,.0f} /s  "
          f"({1e6 / batched['pymavlink']:,.0f} /s batched)")
    print(f"  link receive   {1e6 / imu['link']:10,.0f} /s  ({1e6 / batched['link']:,.0f} /s batched)")
    print(f"  a 1 kHz IMU costs the link {imu['link'] / 10:.2f} % of a core "
          f"(pymavlink: {imu['pymavlink'] / 10:.2f} %)")
    bench_in_process_link(args.hover_s, args.repeats, not args.no_flight)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
