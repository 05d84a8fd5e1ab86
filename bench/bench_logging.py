#!/usr/bin/env python3
"""Benchmark of flight logging: MCAP beside .npz (docs/flightlog.md, "MCAP").

    python bench/bench_logging.py                 # 20 s embedded hover + 20 s vehicle-core flight (~30 s)
    python bench/bench_logging.py --sim-s 60

1. **embedded** — SITL + companion in one lockstep loop (hover scenario, telemetry off), the companion's
   in-memory recorder as always. Baseline: the real-time factor of the flight alone (simulated s / wall s).
   Then, in the same run, the same flight's log is written as .npz and as MCAP, and the real-time factor is
   recomputed with each write's wall time added: the logging overhead is the relative loss (goal ≤ 5 % for
   MCAP). File size per simulated minute for both forms.
2. **vehicle core** — ``sitl.flight.fly`` (truth-feedback controller, 1 kHz IMU, every sensor sample in the
   log), same figures: the worst case for MCAP (one JSON message per sample, ~4 k messages per simulated s).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def _row(name: str, sim_s: float, fly_wall_s: float, save_s: dict[str, float], size_b: dict[str, int]) -> None:
    rtf0 = sim_s / fly_wall_s
    print(f"{name}: {sim_s:.1f} s simulated, flight alone {fly_wall_s:.2f} s wall, real-time factor {rtf0:.2f}")
    for fmt in ("npz", "mcap"):
        rtf = sim_s / (fly_wall_s + save_s[fmt])
        print(f"  with {fmt:4s} log: write {save_s[fmt] * 1e3:7.1f} ms, real-time factor {rtf:.2f} "
              f"(overhead {100 * (rtf0 / rtf - 1):5.2f} %), {size_b[fmt] / 1e6 * 60 / sim_s:6.2f} MB per "
              "simulated minute")
    print(f"  MCAP / npz: write time {save_s['mcap'] / save_s['npz']:.1f}x, size {size_b['mcap'] / size_b['npz']:.2f}x")


def _timed_saves(save: object, d: Path, stem: str) -> tuple[dict[str, float], dict[str, int]]:
    times, sizes = {}, {}
    for fmt in ("npz", "mcap"):
        t = time.perf_counter()
        p = save(d / f"{stem}.{fmt}")  # type: ignore[operator]
        times[fmt] = time.perf_counter() - t
        sizes[fmt] = p.stat().st_size
    return times, sizes


def bench_embedded(sim_s: float, d: Path) -> None:
    from companion.runtime.config import CompanionConfig, RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder
    from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

    sc = embedded_scenario("hover", seed=1)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False)))
    rec = FlightRecorder()
    t = time.perf_counter()
    res = fly_embedded(sc, cfg, recorder=rec, max_sim_s=sim_s)
    wall = time.perf_counter() - t
    times, sizes = _timed_saves(rec.save, d, "companion")
    _row("embedded closed loop (companion log)", res.sim_s, wall, times, sizes)


def bench_core(sim_s: float, d: Path) -> None:
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    t = time.perf_counter()
    log = fly(load_scenario("hover", {"duration_s": sim_s}))
    wall = time.perf_counter() - t
    times, sizes = _timed_saves(log.save, d, "core")
    _row("vehicle core sitl.flight.fly (vehicle log)", log.duration_s(), wall, times, sizes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-s", type=float, default=20.0, help="simulated seconds per flight (default 20)")
    ap.add_argument("--part", choices=("all", "embedded", "core"), default="all")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.part in ("all", "embedded"):
            bench_embedded(args.sim_s, Path(tmp))
        if args.part in ("all", "core"):
            bench_core(args.sim_s, Path(tmp))


if __name__ == "__main__":
    main()
