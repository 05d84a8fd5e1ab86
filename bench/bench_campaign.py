"""Benchmark of ``uwb-companion campaign``: flights per minute on a LocalCluster of 1 worker vs 2 workers.

The same study (``--flights`` short hover flights, ``--sim`` simulated seconds each, seeds 1..N) is run twice in
this process (after an in-process loop of the same runs and a
2-process pool, both without dask: the machine's own ceiling), each time
into a fresh output folder and on a fresh LocalCluster: first with one worker process
(the baseline), then with two. Printed: wall time, flights per minute and the 2-worker / 1-worker ratio (goal
>= 1.8 on two otherwise idle cores), and whether both studies gave the same numbers (they must: every run is
seeded and bit-reproducible). The wall time includes starting the cluster (about 1-2 s). Other processes on
the machine lower the ratio; the load average is printed with it.

The plugin fixtures' setup/teardown time (the other figure of the testing-at-scale benchmark) is
bench/bench_plugin.py; ``--plugin`` runs it after the campaigns, in the same process, and prints its table.

Run: ``.venv/bin/python bench/bench_campaign.py [--flights 8] [--sim 8] [--plugin]``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import tempfile
import time
from pathlib import Path

from launcher.campaign import SUMMARY_KEYS, parse_campaign, run_campaign, run_one


def study(n: int, sim_s: float) -> dict:
    return {"campaign": {"name": "bench", "scenarios": ["hover"], "first_seed": 1, "n_seeds": n},
            "run": {"duration_s": 30.0, "hover_s": 2.0, "max_sim_s": sim_s}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=8)
    ap.add_argument("--sim", type=float, default=8.0, help="simulated seconds per flight")
    ap.add_argument("--plugin", action="store_true",
                    help="also run bench/bench_plugin.py (the plugin fixtures' setup/teardown) and print its table")
    args = ap.parse_args()
    if args.flights < 1 or args.sim <= 0:
        ap.error("--flights must be >= 1 and --sim > 0")
    campaign = parse_campaign(study(args.flights, args.sim), "bench")
    t0 = time.perf_counter()
    seq = {}
    for spec in campaign.runs:
        rec = run_one(spec)
        seq[spec.run_id] = {k: rec.get(k) for k in SUMMARY_KEYS}
    seq_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        pool_recs = list(pool.map(run_one, campaign.runs))
    pool_wall = time.perf_counter() - t0
    rows = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            load0 = os.getloadavg()[0]
            t0 = time.perf_counter()
            rep = run_campaign(campaign, Path(tmp), n_workers=workers, progress=False)
            wall = time.perf_counter() - t0
            assert rep["n_finished"] == args.flights
            rows[workers] = (wall, 60.0 * args.flights / wall, rep["runs"], load0)
    print(f"campaign benchmark: {args.flights} hover flights of {args.sim:g} s simulated, LocalCluster")
    print(f"  in-process loop: {seq_wall:6.1f} s wall, {60.0 * args.flights / seq_wall:5.2f} flights/min (no dask)")
    print(f"  2 plain processes: {pool_wall:6.1f} s wall, {60.0 * args.flights / pool_wall:5.2f} flights/min "
          f"(no dask: what this machine gives two processes now, {seq_wall / pool_wall:.2f}x the loop)")
    for w, (wall, fpm, _runs, load) in rows.items():
        print(f"  {w} worker(s): {wall:6.1f} s wall, {fpm:5.2f} flights/min (load average before: {load:.2f})")
    print(f"  ratio 2 workers / 1 worker: {rows[2][1] / rows[1][1]:.2f}x (goal >= 1.8x on 2 idle cores)")
    pooled = {r["run_id"]: {k: r.get(k) for k in SUMMARY_KEYS} for r in pool_recs}
    same = rows[1][2] == rows[2][2] == json.loads(json.dumps(seq)) == json.loads(json.dumps(pooled))
    print(f"  same numbers in-process, with 1 and with 2 workers: {same}")
    if args.plugin:
        import bench_plugin  # the sibling script (bench/ is on sys.path when this file is run)

        bench_plugin.main(["--repeat", "3"])
    else:
        print("plugin fixtures' setup/teardown: .venv/bin/python bench/bench_plugin.py (or this script with --plugin)")


if __name__ == "__main__":
    main()
