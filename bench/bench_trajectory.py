#!/usr/bin/env python3
"""Benchmark of companion.trajectory: single primitive, batched throughput and [P2] solve times.

Prints
  1. single primitive: generate + recursive input test + one plane test, microseconds per primitive, on the
     thesis' Sec. 8 distribution and on the C++ demo primitive, against a straightforward implementation
     measured in the same run (numpy per primitive, matrix solve for the coefficients, np.roots for the plane
     test: what a direct transcription of the paper looks like);
  2. batched throughput (primitives per second, one process, numpy) for generate + input test + one plane,
     and generate + input test + the 6-plane Sec. 8 box; next to it, in the same run, the C port
     (firmware_port, float32, single thread): the C batch entry point through ctypes and the native harness
     loop, with the ratio to the Python batch rate, and the C port's instructions per primitive on the
     Cortex-M4F-like proxy build (callgrind; skipped with a note if valgrind is missing);
  3. [P2] per-axis QP solve times on a seeded subset of the thesis' 191 000-problem protocol (from rest,
     T = 0.2 ... 4 s in 20 ms steps, end states x in [-3, 3], v in [-2, 2], a in [-5, 5], +/-7 m/s^2,
     70 m/s^3), mean and max, with the share solved.

The thesis' figures (C++ / FORCES on 2012 laptops) are quoted for orientation only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.trajectory import (  # noqa: E402
    GRAVITY_W,
    AxisBox,
    InputLimits,
    QPStatus,
    box_planes,
    catch_goal_set,
    catch_times,
    check_box_batch,
    check_input_feasibility,
    check_input_feasibility_batch,
    check_plane,
    check_plane_batch,
    generate_batch,
    generate_primitive,
    select_best,
    solve_axis,
)
from companion.trajectory.interception_mpc import _structure  # noqa: E402

LIMITS = InputLimits(5.0, 25.0, 20.0)
FLOOR_POINT = (0.0, 0.0, -2.0)
FLOOR_NORMAL = (0.0, 0.0, 1.0)


# -------------------------------------------------------------------------------------------------------
# straightforward baseline (same algorithm, written the obvious way with numpy per primitive)
# -------------------------------------------------------------------------------------------------------


def _baseline_generate(p0, v0, a0, pf, vf, af, T):
    M = np.array(
        [[T**5 / 120, T**4 / 24, T**3 / 6], [T**4 / 24, T**3 / 6, T**2 / 2], [T**3 / 6, T**2 / 2, T]]
    )
    d = np.stack([pf - p0 - v0 * T - a0 * T**2 / 2, vf - v0 - a0 * T, af - a0])  # (1.23), (1.24)
    coef = np.linalg.solve(M, d)  # rows alpha, beta, gamma
    return coef[0], coef[1], coef[2]


def _baseline_input(alpha, beta, gamma, a0, g, T, fmin, fmax, wmax, dtau):
    def acc(t):
        return alpha / 6 * t**3 + beta / 2 * t**2 + gamma * t + a0 - g

    def jerk(t):
        return alpha / 2 * t**2 + beta * t + gamma

    def check(t1, t2):
        if t2 - t1 < dtau:
            return 1
        ends = np.array([acc(t1), acc(t2)])
        f2 = np.sum(ends**2, axis=1)
        if f2.max() > fmax**2:
            return 2
        if f2.min() < fmin**2:
            return 3
        M = np.zeros(3)
        m = np.zeros(3)
        J = np.zeros(3)
        for k in range(3):
            cand = [t1, t2]
            roots = (
                np.roots([alpha[k] / 2, beta[k], gamma[k]])
                if abs(alpha[k]) > 0
                else ([-gamma[k] / beta[k]] if beta[k] != 0 else [])
            )
            cand += [r.real for r in np.atleast_1d(roots) if abs(np.imag(r)) < 1e-12 and t1 < r.real < t2]
            u = np.array([acc(t)[k] for t in cand])
            M[k] = np.max(u**2)
            m[k] = 0.0 if u.min() * u.max() < 0 else np.min(u**2)
            jc = [t1, t2] + ([-beta[k] / alpha[k]] if alpha[k] != 0 and t1 < -beta[k] / alpha[k] < t2 else [])
            J[k] = max(jerk(t)[k] ** 2 for t in jc)
        if np.any(M > fmax**2):
            return 2
        if M.sum() < fmin**2:
            return 3
        if m.sum() > fmax**2:
            return 2
        rates = np.sqrt(J.sum() / m.sum()) if m.sum() > 1e-6 else np.inf
        if m.sum() < fmin**2 or M.sum() > fmax**2 or rates > wmax:
            tm = (t1 + t2) / 2
            r = check(t1, tm)
            return r if r != 0 else check(tm, t2)
        return 0

    return check(0.0, T)


def _baseline_plane(alpha, beta, gamma, p0, v0, a0, T, point, normal):
    n = np.asarray(normal) / np.linalg.norm(normal)
    c = [n @ alpha / 24, n @ beta / 6, n @ gamma / 2, n @ a0, n @ v0]  # derivative of n.x(t)
    times = [0.0, T] + [r.real for r in np.roots(c) if abs(r.imag) < 1e-9 and 0 < r.real < T]
    for t in times:
        x = alpha / 120 * t**5 + beta / 24 * t**4 + gamma / 6 * t**3 + a0 / 2 * t**2 + v0 * t + p0
        if n @ (x - np.asarray(point)) < 0:
            return False
    return True


def _baseline_one(p0, v0, a0, pf, vf, af, T, g):
    al, be, ga = _baseline_generate(p0, v0, a0, pf, vf, af, T)
    _baseline_input(al, be, ga, a0, g, T, 5.0, 25.0, 20.0, 0.02)
    _baseline_plane(al, be, ga, p0, v0, a0, T, FLOOR_POINT, FLOOR_NORMAL)


# -------------------------------------------------------------------------------------------------------


def _sec8(rng: np.random.Generator, n: int):
    return (
        rng.uniform(-2, 2, (n, 3)),
        rng.uniform(-2, 2, (n, 3)),
        rng.uniform(-2, 2, (n, 3)),
        rng.uniform(0.2, 10.0, n),
    )


def bench_single(n: int, n_baseline: int, seed: int) -> dict[str, float]:
    """CPU seconds of this process (time.process_time: the machine is shared), best of three passes."""
    rng = np.random.default_rng(seed)
    pf, vf, af, T = _sec8(rng, n)
    zero = [0.0, 0.0, 0.0]
    rows = [(pf[i].tolist(), vf[i].tolist(), af[i].tolist(), float(T[i])) for i in range(n)]
    ours = np.inf
    for _ in range(3):  # best of three passes (the machine may be shared)
        t0 = time.process_time()
        for p, v, a, t in rows:
            prim = generate_primitive(zero, zero, zero, t, pf=p, vf=v, af=a)
            check_input_feasibility(prim, LIMITS)
            check_plane(prim, FLOOR_POINT, FLOOR_NORMAL)
        ours = min(ours, (time.process_time() - t0) / n * 1e6)
    z = np.zeros(3)
    g = np.array([0.0, 0.0, -9.81])
    t0 = time.process_time()
    for i in range(n_baseline):
        _baseline_one(z, z, z, pf[i], vf[i], af[i], T[i], g)
    base = (time.process_time() - t0) / n_baseline * 1e6
    # the C++ demo primitive (needs 7 sections in the input test)
    demo = dict(pf=[1.0, 0.0, 1.0], vf=[0.0, 0.0, 1.0], af=[0.0, 0.0, 0.0])
    reps = 20000
    demo_us = np.inf
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(reps):
            prim = generate_primitive([0.0, 0.0, 2.0], zero, zero, 1.3, **demo)
            check_input_feasibility(prim, LIMITS)
            check_plane(prim, (0.0, 0.0, 0.0), FLOOR_NORMAL)
        demo_us = min(demo_us, (time.process_time() - t0) / reps * 1e6)
    t0 = time.process_time()
    for _ in range(reps // 20):
        _baseline_one(
            np.array([0.0, 0, 2]),
            z,
            z,
            np.array(demo["pf"]),
            np.array(demo["vf"]),
            np.array(demo["af"]),
            1.3,
            g,
        )
    demo_base = (time.process_time() - t0) / (reps // 20) * 1e6
    return {"ours_us": ours, "baseline_us": base, "demo_us": demo_us, "demo_baseline_us": demo_base}


def bench_batch(n: int, seed: int, repeats: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    pf, vf, af, T = _sec8(rng, n)
    z = np.zeros(3)
    best_plane = best_box = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        b = generate_batch(z, z, z, T, pf=pf, vf=vf, af=af)
        check_input_feasibility_batch(b, LIMITS)
        check_plane_batch(b, FLOOR_POINT, FLOOR_NORMAL)
        best_plane = min(best_plane, time.perf_counter() - t0)
        t0 = time.perf_counter()
        b = generate_batch(z, z, z, T, pf=pf, vf=vf, af=af)
        check_input_feasibility_batch(b, LIMITS)
        check_box_batch(b, [-2.0, -2.0, -2.0], [2.0, 2.0, 2.0])
        best_box = min(best_box, time.perf_counter() - t0)
    return {"plane_per_s": n / best_plane, "box_per_s": n / best_box}


def bench_c_batch(n: int, seed: int, repeats: int) -> dict[str, float]:
    """The C port on the same Sec. 8 draw: mp_evaluate_batch via ctypes, CPU time of this process (the
    machine is shared; CPU time is what the single thread used), best of ``repeats``."""
    from firmware_port import mp_backend

    rng = np.random.default_rng(seed)
    pf, vf, af, T = _sec8(rng, n)
    z = np.zeros(3)
    best = np.inf
    best_py = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        mp_backend.evaluate_batch(z, z, z, T, LIMITS, pf=pf, vf=vf, af=af, point=FLOOR_POINT, normal=FLOOR_NORMAL)
        best = min(best, time.process_time() - t0)
        t0 = time.process_time()
        b = generate_batch(z, z, z, T, pf=pf, vf=vf, af=af)
        check_input_feasibility_batch(b, LIMITS)
        check_plane_batch(b, FLOOR_POINT, FLOOR_NORMAL)
        best_py = min(best_py, time.process_time() - t0)
    return {"c_per_s": n / best, "py_per_s": n / best_py}


def bench_c_native() -> dict[str, float]:
    """The native harness loop (no Python) and the proxy instruction count of one primitive."""
    import shutil
    import subprocess
    import tempfile

    from firmware_port import budget, sources

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="mpbench_") as tmp:
        exe = budget.build_mp_harness(Path(tmp) / "mp_harness", sources.HOST_FLAGS)
        res = subprocess.run([str(exe), "time", "20000"], capture_output=True, text=True, check=True)
        out["native_ns"] = float(res.stdout.split()[1])
        if shutil.which("valgrind") and shutil.which("callgrind_annotate"):
            proxy = budget.build_mp_harness(Path(tmp) / "mp_proxy", budget.PROXY_FLAGS)
            counts = budget._callgrind(proxy, "", Path(tmp), budget._MP_BENCH, budget.MP_N_CALLS)
            out["instr_proxy"] = counts["bench_mp_primitive"]
    return out


def bench_sampler(repeats: int) -> dict[str, float]:
    """One step of the Sec. 9 catch generator: 20 catch times x 49 normals x 10 thrusts + stop primitives."""
    pb0, ub0 = np.array([4.0, 0.5, 1.0]), np.array([-3.0, 0.0, 5.0])
    t_impact = (ub0[2] + np.sqrt(ub0[2] ** 2 + 2 * 9.81 * pb0[2])) / 9.81
    t = catch_times(t_impact)
    pb = pb0 + ub0 * t[:, None] + 0.5 * GRAVITY_W * t[:, None] ** 2
    goals = catch_goal_set(t, pb, ub0 + GRAVITY_W * t[:, None], LIMITS)
    planes = box_planes([-3.0, -3.0, 0.0], [5.0, 3.0, 4.0])
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        sel = select_best([0.0, 0.0, 1.5], np.zeros(3), np.zeros(3), goals, LIMITS, planes=planes)
        best = min(best, time.perf_counter() - t0)
    return {"ms": best * 1e3, "candidates": len(goals), "evaluated": sel.n_primitives_evaluated}


def bench_p2(per_horizon: int, seed: int, repeats: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    box = AxisBox(-7.0, 7.0, 70.0)
    horizons = range(10, 201)
    for N in horizons:  # the thesis generated its solvers offline; build each horizon's structure first
        _structure(N)
    first, best, solved = [], [], 0
    for N in horizons:
        for _ in range(per_horizon):
            zf = (rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(-5, 5))
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                sol = solve_axis((0.0, 0.0, 0.0), zf, N, box)
                times.append(time.perf_counter() - t0)
            first.append(times[0])
            best.append(min(times))
            solved += sol.status is QPStatus.SOLVED
    t = np.array(first) * 1e3
    b = np.array(best) * 1e3
    return {
        "n": t.size,
        "mean_ms": float(t.mean()),
        "max_ms": float(t.max()),
        "p99_ms": float(np.percentile(t, 99)),
        "best_mean_ms": float(b.mean()),
        "best_max_ms": float(b.max()),
        "solved_share": solved / t.size,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-single", type=int, default=20000, help="primitives for the single-API timing")
    ap.add_argument("--n-baseline", type=int, default=1000, help="primitives for the baseline timing")
    ap.add_argument("--n-batch", type=int, default=200000, help="primitives per batched run")
    ap.add_argument("--batch-repeats", type=int, default=3, help="batched runs (best is reported)")
    ap.add_argument(
        "--p2-per-horizon",
        type=int,
        default=10,
        help="end states per horizon N = 10..200 (the thesis used 1000: 191 000 problems)",
    )
    ap.add_argument(
        "--p2-repeats", type=int, default=3, help="solves per problem: the first is reported, and the best"
    )
    ap.add_argument("--seed", type=int, default=8, help="seed of the numpy Generator")
    ap.add_argument("--skip-p2", action="store_true", help="skip the [P2] solve-time study")
    args = ap.parse_args(argv)

    s = bench_single(args.n_single, args.n_baseline, args.seed)
    print("[P1] single primitive: generate + input test + 1 plane test (Python, CPU time)")
    print(f"  Sec. 8 distribution : {s['ours_us']:8.2f} us/primitive   (target <= 20 us)")
    print(
        f"  baseline (numpy)    : {s['baseline_us']:8.2f} us/primitive   "
        f"ratio {s['baseline_us'] / s['ours_us']:.1f}x"
    )
    print(
        f"  C++ demo primitive  : {s['demo_us']:8.2f} us/primitive   "
        f"baseline {s['demo_baseline_us']:.1f} us, "
        f"ratio {s['demo_baseline_us'] / s['demo_us']:.1f}x"
    )
    print("  (thesis: 1.05 us incl. 6-plane box in C++; the published Python port ~277 us)")
    b = bench_batch(args.n_batch, args.seed + 1, args.batch_repeats)
    print(f"[P1] batched, N = {args.n_batch} (one process)")
    print(f"  generate + input + 1 plane : {b['plane_per_s']:12,.0f} primitives/s   (target >= 250 000/s)")
    print(
        f"  generate + input + 6-plane box : {b['box_per_s']:8,.0f} primitives/s   (thesis C++: ~950 000/s)"
    )
    cb = bench_c_batch(args.n_batch, args.seed + 1, args.batch_repeats)
    print(f"[P1] C port (firmware_port, float32, 1 thread; CPU time), same Sec. 8 draw, N = {args.n_batch}")
    print(f"  C batch via ctypes          : {cb['c_per_s']:12,.0f} primitives/s   (target >= 2 500 000/s)")
    print(f"  Python batch (same run, CPU): {cb['py_per_s']:12,.0f} primitives/s   "
          f"ratio C / Python {cb['c_per_s'] / cb['py_per_s']:.1f}x")
    cn = bench_c_native()
    print(f"  C native loop               : {1e9 / cn['native_ns']:12,.0f} primitives/s   "
          f"({cn['native_ns']:.0f} ns/primitive, no Python)")
    if "instr_proxy" in cn:
        print(f"  instructions per primitive  : {cn['instr_proxy']:12,.0f}   (Cortex-M4F-like proxy build; "
              f"target <= 12 000; thesis STM32-F4: 149 us per primitive)")
    else:
        print("  instructions per primitive  : valgrind not installed, not measured")
    c = bench_sampler(args.batch_repeats)
    print(
        f"[P1] Sec. 9 sampler step: {c['candidates']} catch candidates "
        f"({c['evaluated']} primitives with stops) "
        f"in {c['ms']:.1f} ms   (thesis C++: 2 812 candidates in 3.05 ms)"
    )
    if not args.skip_p2:
        p = bench_p2(args.p2_per_horizon, args.seed + 2, max(1, args.p2_repeats))
        print(f"[P2] per-axis QP (Clarabel), {p['n']} problems of the 191 000-problem protocol")
        print(
            f"  first solve : mean {p['mean_ms']:.3f} ms, p99 {p['p99_ms']:.3f} ms, "
            f"max {p['max_ms']:.3f} ms   (thesis FORCES: mean 1.5 ms, max 13.7 ms)"
        )
        print(
            f"  best of {args.p2_repeats}   : mean {p['best_mean_ms']:.3f} ms, max {p['best_max_ms']:.3f} ms "
            f"(scheduler noise removed); solved {100 * p['solved_share']:.1f} %"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
