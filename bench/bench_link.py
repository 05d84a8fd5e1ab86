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

Run: ``.venv/bin/python bench/bench_link.py [--seconds 0.5]``.
"""

from __future__ import annotations

import argparse
import math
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5,
                    help="time per measurement (the best repetition counts)")
    args = ap.parse_args(argv)
    s = args.seconds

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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
