"""Benchmark of the failsafe in the runtime: cost per tick, propeller-loss detection latency in the
closed loop, altitude lost during the recovery.

Prints, each against a baseline measured in the same run:

1. **cost per call of `FailsafeTask`** on a stand-in runtime (no SITL, no event loop: the task's own work):
   the failsafe tick in normal flight, in emergency hover and in relaxed hover, and the propeller-loss
   detector per call — against the cores' calls alone for the same inputs (supervisor + lateral estimator +
   emergency controller; relaxed_hover_tick; PropellerLossDetector.step), i.e. the wiring's overhead;
2. **the same inside the closed loop** (embedded lockstep SITL + companion, P3 hover): the task's own timer
   (median per call) and the real-time factor with the failsafe on against off;
3. **propeller-loss detection latency over N seeded closed-loop runs** (default 50): the P3 Hummingbird
   hovering at 2 m on the companion's UWB estimate (IMU 0.01 rad/s / 0.1 m/s²), one propeller or two opposing
   ones (random) removed at a random instant in [11.5, 12.5] s, the failsafe on (detector at 250 Hz); each run
   flies 4 s past the loss. Latency = detection time − loss time; altitude lost = height at the loss − the
   lowest height after it; ground contacts counted.

4. with ``--p4-seeds N``: the [P4] straight-flight protocol ([P4] Sec. 4.11) over N seeds per speed: |v| after the
   2 s of emergency hover (mean, max, the share within half the thesis' mean, the along-track residual over v0)
   against the thesis' means, and from 8 m/s the kinetic energy at the first ground contact; ``--p4-bias`` with
   the scenario gyro bias model, ``--p4-baseline`` also with the thesis' drag-free estimator in the same run.

Run: ``.venv/bin/python bench/bench_failsafe_e2e.py --help`` (``--runs 0`` skips part 3; ~3 min for 50 runs on
two cores).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "companion" / "failsafe_e2e"))  # the job runner, the stand-in runtime
sys.path.insert(0, str(ROOT / "bench"))

from bench_failsafe import _time_per_call  # noqa: E402 - best of 3 of the mean time per call, µs


def bench_task(n: int) -> dict[str, tuple[float, float]]:
    """{kind: (task µs per call, cores-alone µs per call)} on the stand-in runtime."""
    from fake_runtime import FakeCompanion, estimate, imu, inputs

    import companion.failsafe_runtime.task as task_mod
    from companion.failsafe import (
        EmergencyParams,
        LateralEstimator,
        LateralEstimatorParams,
        OffboardUpdate,
        PositionReference,
        PropellerLossDetector,
        RelaxedHoverMemory,
        SupervisorInputs,
        SupervisorParams,
        VehicleState,
        emergency_command,
        failure_table,
        feasible_failure_sets,
        hummingbird,
        relaxed_hover_tick,
        supervisor_step,
    )
    from companion.failsafe_runtime import FailsafeConfig, FailsafeTask
    from companion.failsafe_runtime.actuators import ActuatorOutputs

    out: dict[str, tuple[float, float]] = {}
    comp = FakeCompanion()
    comp.link.keep = False
    task_mod._loop_us = lambda: comp.t_us  # noqa: SLF001 - the stand-in clock
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird()))
    fs.attach(comp)
    state = {"uwb": 0.005}
    # the runtime builds FailsafeInputs (and the Estimate) each tick: prebuilt here, not timed
    pre: dict[float, list] = {}

    def prebuilt(uwb: float, k: int) -> object:
        lst = pre.setdefault(uwb, [])
        if not lst:
            t0 = comp.t_us
            lst.extend(inputs(t0 + 2000 * (i + 1), est=estimate(t0 + 2000 * i + 1000), uwb_age_s=uwb)
                       for i in range(k))
        return lst.pop(0)

    def tick() -> None:
        inp = prebuilt(state["uwb"], 4 * n + 16)
        comp.t_us = inp.t_us  # type: ignore[attr-defined]
        fs.tap.latest = ActuatorOutputs(comp.t_us, comp.t_us, (0.323, 0.323, 0.323, 0.323))
        fs.step(inp)

    for _ in range(1500):  # disarmed calibration is skipped: armed from the start; fill the estimator
        tick()
    pre.clear()
    # cores alone, same work per tick: supervisor step + lateral estimator propagate + emergency command
    lp = LateralEstimatorParams(dt_s=0.002, delay_steps=25)
    est = LateralEstimator(lp)
    est.reset(OffboardUpdate(0.0, 0.0, 0.0, 0.0, 0.0, 2.0))
    sp = SupervisorParams(relaxed_hover_cases=feasible_failure_sets())
    sup = {"s": fs.state, "t": 10.0}
    ep = EmergencyParams()
    gyro = np.zeros(3)

    def cores(emergency: bool) -> None:
        t = sup["t"] = sup["t"] + 0.002
        e = est.estimate
        si = SupervisorInputs(positioning_ok=not emergency, last_ground_command_s=t, last_update_s=t - 0.05,
                              last_data_s=t, roll_rad=e.roll_rad, pitch_rad=e.pitch_rad,
                              speed_m_s=e.speed_m_s, height_m=e.height_m)
        s0 = sup["s"]
        if emergency and s0.mode.value == "emergency_hover":
            s0 = replace(s0, deadline_s=t + 1.0)  # stay in the emergency hover
        sup["s"], _ = supervisor_step(s0, si, t, sp)
        c = emergency_command(e, ep) if emergency else None
        est.propagate(gyro, (0.0, 0.0), c.collective_m_s2 if c else 9.81)

    out["tick, normal flight"] = (_time_per_call(tick, n), _time_per_call(lambda: cores(False), n))
    state["uwb"] = 1.0
    pre.clear()
    tick()
    assert fs.state.mode.value == "emergency_hover"

    def tick_eh() -> None:
        fs.state = replace(fs.state, deadline_s=comp.t_us * 1e-6 + 1.0)  # stay in the emergency hover
        tick()

    out["tick, emergency hover"] = (_time_per_call(tick_eh, n), _time_per_call(lambda: cores(True), n))
    # relaxed hover
    state["uwb"] = 0.005
    pre.clear()
    tick()
    fs.failed = frozenset({3})
    for _ in range(5):
        tick()
    assert fs.state.mode.value == "relaxed_hover"
    table = failure_table()
    sol = table[frozenset({3})].solution
    vs = VehicleState(np.array([0.0, 0.0, 2.0]), np.zeros(3), np.eye(3), sol.body_rate_rad_s)
    ref = PositionReference(np.array([0.0, 0.0, 2.0]))
    mem = {"m": RelaxedHoverMemory()}

    sup_rh = {"s": fs.state, "t": 30.0}

    def core_rh() -> None:  # supervisor step + relaxed_hover_tick
        t = sup_rh["t"] = sup_rh["t"] + 0.002
        si = SupervisorInputs(positioning_ok=True, last_ground_command_s=t, last_update_s=t - 0.05,
                              last_data_s=t, height_m=2.0, failed_propellers=frozenset({3}))
        sup_rh["s"], _ = supervisor_step(sup_rh["s"], si, t, sp)
        mem["m"], _ = relaxed_hover_tick(table, frozenset({3}), mem["m"], vs, ref, fs.cfg.relaxed, 0.002)

    out["tick, relaxed hover"] = (_time_per_call(tick, n), _time_per_call(core_rh, n))
    # the detector: the task's call (commanded speeds from the actuator outputs) vs the core's step
    fs2 = FailsafeTask(FailsafeConfig(airframe=hummingbird(), detector_hz=1000.0))
    comp2 = FakeCompanion()
    fs2.attach(comp2)
    fs2.tap.latest = ActuatorOutputs(0, 0, (0.323,) * 4)
    fs2.step(inputs(1000, armed=True, in_air=True))
    k = {"t": 2000}

    def det_call() -> None:
        k["t"] += 1000
        fs2.on_imu(imu(k["t"]), None)

    det = PropellerLossDetector(hummingbird())
    cmd = table[frozenset()].solution.rotor_speed_rad_s
    acc = np.array([0.0, 0.0, 9.81])

    def det_core() -> None:
        det.step(np.zeros(3), acc, cmd, 0.004)

    out["detector, per call"] = (_time_per_call(det_call, n), _time_per_call(det_core, n))
    return out


def bench_closed_loop(out_dir: str) -> dict[str, dict]:
    """The P3 hover with the failsafe on and off (no fault); a propeller loss and a UWB cut for the costs."""
    from failsafe_jobs import Job, run_jobs

    jobs = [Job("bench_on", "hover_p3", max_sim_s=22.0), Job("bench_off", "hover_p3", failsafe=False,
                                                            max_sim_s=22.0),
            Job("bench_rh", "hover_p3", rotors=(4,), max_sim_s=22.0),
            Job("bench_eh", "straight", 0.0, max_sim_s=20.0)]
    done = run_jobs(jobs, out_dir, workers=1)  # one at a time: the wall-clock figures need a quiet core
    return {name: info for name, (_path, info) in done.items()}


def bench_detection(runs: int, seed: int, out_dir: str, workers: int, *, p6imu: bool = False) -> list[dict]:
    """Seeded loss runs: the P3 hover with the vibration-damped IMU and the signature-match detector (singles
    and opposing pairs), or (``p6imu``) at the P6 IMU noise with the default GLR detector (single losses)."""
    from failsafe_jobs import P6_IMU_HOVER, Job, run_jobs

    rng = np.random.default_rng(seed)
    cases = [(1,), (2,), (3,), (4,)] if p6imu else [(1,), (2,), (3,), (4,), (1, 3), (2, 4)]
    jobs = []
    for k in range(runs):
        rotors = cases[int(rng.integers(len(cases)))]
        t_fail = round(float(rng.uniform(11.5, 12.5)), 3)
        jobs.append(Job(f"det_{k:03d}", P6_IMU_HOVER if p6imu else "hover_p3", rotors=rotors, fail_s=t_fail,
                        seed=int(rng.integers(1, 10_000)), max_sim_s=t_fail + 4.0,
                        fs={} if p6imu else {"detector_kind": "residual"}))
    t0 = time.perf_counter()
    done = run_jobs(jobs, out_dir, workers=workers)
    print(f"  {runs} runs in {time.perf_counter() - t0:.0f} s wall")
    from companion.runtime.flightlog import load_log

    rows = []
    for job in jobs:
        path, info = done[job.name]
        log = load_log(path)
        fs = info["failsafe"]
        t_fail = info["fail_us"]
        dets = fs["detections"]
        want = frozenset(r - 1 for r in job.rotors)
        first = dets[0] if dets else None
        t = log.truth_t_us
        z = log.truth_pos_m[:, 2]
        z_fail = float(info["fail_state"][2])
        lost = z_fail - float(z[t >= t_fail].min())
        latency = (first["t_us"] - t_fail) / 1e3 if first else math.inf
        rows.append({"rotors": job.rotors, "latency_ms": latency,
                     "correct": bool(first) and frozenset(first["propellers"]) == want and len(dets) == 1,
                     "altitude_lost_m": lost, "contact": bool([c for c in info["contacts"] if c[0] > t_fail]),
                     "relaxed": any(e["to"] == "relaxed_hover" for e in fs["timeline"])})
    return rows


def bench_fault_free(minutes: float, out_dir: str, workers: int) -> None:
    """Fault-free flights at the P6 IMU noise with the GLR detector on: P3 hover at 2 m and the P6 fast
    rectangle, half the simulated time each (60 s flights); every detection is a false alarm."""
    from failsafe_jobs import P6_IMU_HOVER, Job

    n = max(1, math.ceil(minutes * 60.0 / 2 / 60.0))
    jobs = [Job(f"ff_{kind}_{k}", kind, seed=100 + k, max_sim_s=60.0)
            for kind in (P6_IMU_HOVER, "fast_rectangle") for k in range(n)]
    done = run_jobs_timed(jobs, out_dir, workers)
    for kind in (P6_IMU_HOVER, "fast_rectangle"):
        rows = [done[j.name][1] for j in jobs if j.kind == kind]
        sim = sum(r["sim_s"] for r in rows)
        fa = sum(len(r["failsafe"]["detections"]) for r in rows)
        airborne = sum(1 for r in rows if r["failsafe"]["detector_on"])
        print(f"  {kind:<22} {len(rows)} flights, {sim / 60:.1f} simulated min, detector on in {airborne}: "
              f"false alarms {fa}; ground contacts {sum(len(r['contacts']) for r in rows)}")


def bench_p4(seeds: int, out_dir: str, workers: int, *, bias: bool = False, baseline: bool = False) -> None:
    """Part 4: |v(2 s)| per speed over ``seeds`` seeds (first seed 101: not the tests' seeds), the share within
    half the thesis' mean, the signed along-track residual over v0 (over-braking < 0) and, from 8 m/s, the
    kinetic energy at the first ground contact (truth of the last physics step before it). ``bias``: the
    scenario IMU bias (constant + random walk, `P4_GYRO_BIAS_IMU`); ``baseline``: the same flights with the
    thesis' drag-free lateral estimator (``lateral_drag = false``) in the same run."""
    from failsafe_jobs import P4_BOUNDS_M_S, P4_GYRO_BIAS_IMU, ke_ratio_at_contact, p4_residual_speed, p4_seed_jobs

    from companion.runtime.flightlog import load_log

    seed_list = tuple(range(101, 101 + seeds))
    imu = P4_GYRO_BIAS_IMU if bias else None
    variants = [("drag term", True)] + ([("thesis, no drag", False)] if baseline else [])
    for label, drag in variants:
        jobs = p4_seed_jobs(seed_list, imu=imu, fs={"lateral_drag": drag})
        sub = Path(out_dir) / ("drag" if drag else "nodrag")
        sub.mkdir(exist_ok=True)
        done = run_jobs_timed(jobs, str(sub), workers)
        print(f"  {label}" + (" (gyro bias: constant + random walk)" if bias else ""))
        for v0 in (*P4_BOUNDS_M_S, 8.0):
            speeds, along, ke = [], [], []
            for s in seed_list:
                path, info = done[f"p4s_v{int(v0)}_s{s}"]
                log = load_log(path)
                speeds.append(p4_residual_speed(log, info))
                eh = next(e for e in info["failsafe"]["timeline"] if e["to"] == "emergency_hover")["t_us"]
                i = min(int(np.searchsorted(log.truth_t_us, eh + 2_000_000)), log.truth_t_us.size - 1)
                along.append(float(log.truth_vel_m_s[i, 0]))
                if v0 >= 8.0:  # the thesis criterion is for 8 m/s only (below, the descent dominates)
                    ke.append(ke_ratio_at_contact(info))
            bound = P4_BOUNDS_M_S.get(v0)
            line = f"    v0 {v0:3.0f} m/s: |v(2 s)| mean {np.mean(speeds):.2f}  max {max(speeds):.2f} m/s"
            if bound is not None:
                half = 0.5 * bound
                share = sum(v <= half for v in speeds) / len(speeds)
                line += (f"   thesis mean {bound:.1f}; <= half ({half:.2f}) in {100 * share:.0f} % of "
                         f"{len(speeds)}; along-track v / v0 mean {np.mean(along) / v0:+.2f}" if v0 > 0 else
                         f"   thesis mean {bound:.1f}; <= half ({half:.2f}) in {100 * share:.0f} % of {len(speeds)}")
            if ke:
                line += f";  KE at contact: mean {100 * np.nanmean(ke):.1f} %, max {100 * np.nanmax(ke):.1f} %"
            print(line)


def run_jobs_timed(jobs, out_dir: str, workers: int) -> dict:  # noqa: ANN001
    from failsafe_jobs import run_jobs

    t0 = time.perf_counter()
    done = run_jobs(jobs, out_dir, workers=workers)
    print(f"  {len(jobs)} runs in {time.perf_counter() - t0:.0f} s wall")
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=3000, help="calls per timing measurement (default 3000)")
    ap.add_argument("--runs", type=int, default=50, help="seeded closed-loop loss runs (default 50)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes for the runs (default 2)")
    ap.add_argument("--seed", type=int, default=6, help="seed of the run generator (default 6)")
    ap.add_argument("--no-closed-loop-cost", action="store_true", help="skip part 2")
    ap.add_argument("--p6imu-runs", type=int, default=0,
                    help="part 5: seeded single-loss runs at the P6 IMU noise, GLR detector (default 0: skip)")
    ap.add_argument("--fault-free-min", type=float, default=0.0,
                    help="part 6: simulated minutes of fault-free flight at the P6 noise (default 0: skip)")
    ap.add_argument("--p4-seeds", type=int, default=0, help="part 4: seeds per speed (default 0: skip)")
    ap.add_argument("--p4-bias", action="store_true", help="part 4: with the scenario gyro bias model")
    ap.add_argument("--p4-baseline", action="store_true",
                    help="part 4: also the thesis' drag-free lateral estimator, same seeds (the baseline)")
    args = ap.parse_args(argv)

    print("1. FailsafeTask cost per call (stand-in runtime, best of 3; baseline: the cores' calls alone)")
    res = bench_task(args.calls)
    for kind, (task_us, core_us) in res.items():
        print(f"  {kind:<24} {task_us:7.1f} us   cores alone {core_us:7.1f} us   "
              f"ratio {task_us / core_us:4.2f}x")
    det = res["detector, per call"][0]
    for mode in ("normal flight", "emergency hover", "relaxed hover"):
        share = 500 * res[f"tick, {mode}"][0] + 250 * det
        print(f"  -> {mode}: 500 Hz ticks + 250 Hz detector = {share / 1e4:.1f} % of a core "
              f"(detector at 1 kHz instead: {(500 * res[f'tick, {mode}'][0] + 1000 * det) / 1e4:.1f} %)")

    with TemporaryDirectory() as tmp:
        if not args.no_closed_loop_cost:
            print("\n2. in the closed loop (embedded lockstep, P3 hover 22 s; one run at a time)")
            info = bench_closed_loop(tmp)
            on, off = info["bench_on"], info["bench_off"]
            rtf_on, rtf_off = on["sim_s"] / on["wall_s"], off["sim_s"] / off["wall_s"]
            extra = 100 * (on["wall_s"] / off["wall_s"] - 1)
            print(f"  real-time factor: failsafe on {rtf_on:.2f}x, off {rtf_off:.2f}x "
                  f"(wall {on['wall_s']:.1f} s vs {off['wall_s']:.1f} s: {extra:+.0f} %)")
            for name in ("bench_on", "bench_eh", "bench_rh"):
                for kind, c in sorted(info[name]["failsafe"]["cost"].items()):
                    if c["n"] >= 100:
                        rate = 250.0 if kind == "detector" else 500.0
                        print(f"  {name:<9} {kind:<24} p50 {c['p50_us']:6.1f} us  p99 {c['p99_us']:6.1f} us  "
                              f"({100 * rate * c['p50_us'] / 1e6:.1f} % of a core at {rate:g} Hz)")
            sched = on["sched"]
            print(f"  failsafe task: {sched['failsafe']['rate_hz']:.1f} Hz, missed deadlines "
                  f"{sched['failsafe']['missed']}; estimator task exec p50 "
                  f"{sched['estimator']['exec_p50_us']:.0f} us (the EKF tick, for scale)")
        if args.runs > 0:
            print(f"\n3. propeller-loss detection over {args.runs} seeded closed-loop runs (P3 hover at 2 m, "
                  "failsafe on, detector 250 Hz)")
            rows = bench_detection(args.runs, args.seed, tmp, args.workers)
            lat = sorted(r["latency_ms"] for r in rows if r["correct"])
            n_ok, n_rh = sum(r["correct"] for r in rows), sum(r["relaxed"] for r in rows)
            print(f"  detected, correct set, once: {n_ok}/{len(rows)}; relaxed hover entered "
                  f"{n_rh}/{len(rows)}; ground contacts {sum(r['contact'] for r in rows)}")
            if lat:
                print(f"  latency ms: min {lat[0]:.1f}  median {statistics.median(lat):.1f}  "
                      f"p95 {lat[int(0.95 * (len(lat) - 1))]:.1f}  max {lat[-1]:.1f}")
            for label, size in (("single", 1), ("opposing", 2)):
                d = sorted(r["altitude_lost_m"] for r in rows if len(r["rotors"]) == size)
                if d:
                    print(f"  altitude lost, {label:<8} ({len(d):2d} runs): median "
                          f"{statistics.median(d):.2f} m  worst {d[-1]:.2f} m")
            d = sorted(r["altitude_lost_m"] for r in rows)
            print(f"  altitude lost, all      ({len(d):2d} runs): median {statistics.median(d):.2f} m  "
                  f"worst {d[-1]:.2f} m")
        if args.p6imu_runs > 0:
            print(f"\n5. propeller-loss detection over {args.p6imu_runs} seeded closed-loop runs at the P6 IMU "
                  "noise (P3 hover at 2 m, GLR detector at every sample)")
            rows = bench_detection(args.p6imu_runs, args.seed, tmp, args.workers, p6imu=True)
            lat = sorted(r["latency_ms"] for r in rows if r["correct"])
            print(f"  detected, correct rotor, once: {sum(r['correct'] for r in rows)}/{len(rows)}; relaxed "
                  f"hover {sum(r['relaxed'] for r in rows)}/{len(rows)}; ground contacts "
                  f"{sum(r['contact'] for r in rows)}")
            if lat:
                print(f"  latency ms: min {lat[0]:.1f}  median {statistics.median(lat):.1f}  "
                      f"p95 {lat[int(0.95 * (len(lat) - 1))]:.1f}  max {lat[-1]:.1f}")
        if args.fault_free_min > 0:
            print(f"\n6. fault-free flight at the P6 IMU noise, {args.fault_free_min:g} simulated min in all")
            bench_fault_free(args.fault_free_min, tmp, args.workers)
        if args.p4_seeds > 0:
            print(f"\n4. [P4] straight flight, UWB cut at x = 0, {args.p4_seeds} seeds per speed "
                  "(P6 vehicle)")
            bench_p4(args.p4_seeds, tmp, args.workers, bias=args.p4_bias, baseline=args.p4_baseline)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
