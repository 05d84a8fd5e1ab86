#!/usr/bin/env python3
"""Ball-catching study ([P1] §9): N seeded throws flown in closed loop with the emulated PX4.

Each throw is `launcher.ball_catch.fly_catch` (seed = throw index + --seed): a random thrower position and
release velocity aimed within 1 m of the hovering vehicle, the companion's per-cycle catch planner, the
vehicle in OFFBOARD. Prints every throw, the catch rate, the miss-distance distribution (median, 90th
percentile, max) and the planner's CPU per throw; --plot writes the miss-distance histogram.

    .venv/bin/python bench/bench_ball_catch.py --throws 50 --workers 2 --plot miss_distance.png
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.trajectory.catching import CatchConfig  # noqa: E402
from launcher.ball_catch import CatchResult, fly_catch, plot_study  # noqa: E402


def _one(args: tuple[int, float, int, int]) -> CatchResult:
    seed, drag, n_times, n_thrusts = args
    return fly_catch(seed, drag_per_m=drag, config=CatchConfig(max_catch_times=n_times, n_thrusts=n_thrusts))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--throws", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1, help="first seed")
    ap.add_argument("--drag", type=float, default=0.0, help="ball drag k, 1/m")
    ap.add_argument("--catch-times", type=int, default=10, help="catch instants per cycle (thesis: 20)")
    ap.add_argument("--thrusts", type=int, default=5, help="end thrusts per normal (thesis: 10)")
    ap.add_argument("--workers", type=int, default=1, help="processes (the machine has 2 cores)")
    ap.add_argument("--plot", default="", help="PNG of the miss-distance histogram")
    args = ap.parse_args(argv)
    jobs = [(s, args.drag, args.catch_times, args.thrusts) for s in range(args.seed, args.seed + args.throws)]
    results: list[CatchResult] = []
    if args.workers > 1:
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
            for r in pool.map(_one, jobs):
                print("  " + r.summary(), flush=True)
                results.append(r)
    else:
        for j in jobs:
            r = _one(j)
            print("  " + r.summary(), flush=True)
            results.append(r)
    d = np.array([r.miss_distance_m for r in results])
    caught = sum(r.caught for r in results)
    cfg = CatchConfig(max_catch_times=args.catch_times, n_thrusts=args.thrusts)
    print(f"[P1] ball catching: {args.throws} seeded throws, {args.catch_times} catch instants x 49 normals x "
          f"{args.thrusts} thrusts per 50 Hz cycle, drag k = {args.drag:g} 1/m, net radius "
          f"{cfg.net_radius_m * 100:.0f} cm")
    print(f"  caught {caught} of {len(results)} = {100 * caught / len(results):.0f} %   (goal >= 90 %)")
    print(f"  miss distance: median {np.median(d) * 100:.1f} cm, 90th percentile {np.percentile(d, 90) * 100:.1f} cm,"
          f" max {d.max() * 100:.1f} cm; crashes {sum(r.crashed for r in results)}")
    print(f"  CPU per throw (vehicle + planner): mean {np.mean([r.cpu_s for r in results]):.1f} s; primitives "
          f"per throw: mean {np.mean([r.primitives_evaluated for r in results]):,.0f}")
    if args.plot:
        plot_study(results, args.plot, cfg.net_radius_m)
        print(f"  histogram: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
