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
import collections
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


def bench_detection(runs: int, seed: int, out_dir: str, workers: int, *, p6imu: bool = False,
                    height_m: float = 2.0, replay_gains: tuple[float, ...] = ()) -> list[dict]:
    """Seeded loss runs (`failsafe_jobs.loss_jobs`: the P3 hover with the vibration-damped IMU and the
    signature-match detector, singles and opposing pairs; or ``p6imu``: at the P6 IMU noise with the default GLR
    detector, single losses, hover at ``height_m``), one row each (`failsafe_jobs.loss_row`). ``replay_gains``:
    also the GLR replayed on each run's recorded inputs with these ``min_gain`` values (`failsafe_jobs.replay_glr`,
    exact up to the run's own first detection: latency and rotor, not the recovery), printed as a table."""
    from failsafe_jobs import loss_jobs, loss_row, replay_glr, run_jobs

    from companion.failsafe_runtime import FailsafeConfig
    from companion.runtime.flightlog import load_log

    jobs = loss_jobs(runs, seed, p6imu=p6imu, height_m=height_m, record_detector=bool(replay_gains))
    t0 = time.perf_counter()
    done = run_jobs(jobs, out_dir, workers=workers)
    print(f"  {runs} runs in {time.perf_counter() - t0:.0f} s wall")
    rows = [loss_row(job, load_log(done[job.name][0]), done[job.name][1]) for job in jobs]
    if replay_gains:
        from launcher.embedded import embedded_scenario, failsafe_config_for

        cfg = failsafe_config_for(embedded_scenario(jobs[0].kind, seed=1))
        assert isinstance(cfg, FailsafeConfig)
        print(f"  GLR replayed on the recorded inputs (runtime min_gain {cfg.glr.min_gain:g}):")
        for mg in replay_gains:
            lat, ok, margin, h, unknown = [], 0, 0.0, 0.0, 0
            for job, row in zip(jobs, rows, strict=True):
                info = done[job.name][1]
                first_us = row["detections"][0]["t_us"] if row["detections"] else None
                r = replay_glr(info["detector_record"], cfg, min_gain=mg, until_us=first_us, loss_us=info["fail_us"])
                h, margin = r["threshold"], max(margin, r["max_before_loss"])
                if r["first"] is None and first_us is not None:  # nothing before the flight's own detection: a
                    if mg <= cfg.glr.min_gain:  # looser window decides there too; a stricter one is unknown after it
                        r["first"] = (first_us, row["detections"][0]["propellers"])
                    else:
                        unknown += 1
                        continue
                if r["first"] is None:
                    lat.append(math.inf)
                    continue
                lat.append((r["first"][0] - info["fail_us"]) / 1e3)
                ok += frozenset(r["first"][1]) == frozenset(x - 1 for x in job.rotors)
            lat.sort()
            n = len(lat)
            if not n:
                print(f"    min_gain {mg:4.2f}: no detection before the flights' own in any run (undetermined)")
                continue
            if unknown:  # a stricter window than the flown one: no detection up to the flight's own, then unknown
                print(f"    min_gain {mg:4.2f}: {unknown} run(s) undetermined (no detection before the flight's own)")
            print(f"    min_gain {mg:4.2f}: first detection names the lost rotor {ok}/{n}; latency median "
                  f"{statistics.median(lat):.1f} ms, p95 {lat[min(n - 1, math.ceil(0.95 * n) - 1)]:.1f} ms, max "
                  f"{lat[-1]:.1f} ms; largest statistic before any loss {margin:.1f} (threshold {h:.1f})")
    return rows


def print_p6imu_rows(rows: list[dict]) -> None:
    """Part 5's table: every run counts (a miss is an infinite latency in the percentiles)."""
    n = len(rows)
    lat_all = sorted(r["latency_ms"] for r in rows)
    ok = [r for r in rows if r["correct"]]
    back = [r["back_m"] for r in rows]
    print(f"  detected, correct rotor, once: {len(ok)}/{n}; relaxed hover {sum(r['relaxed'] for r in rows)}/{n}; "
          f"ground contacts {sum(r['contact'] for r in rows)}/{n}; within 0.3 m of the hover point from 5 s "
          f"after the loss: {sum(b < 0.3 for b in back)}/{n}")
    print(f"  latency ms over all {n} runs (a miss = inf): median {statistics.median(lat_all):.1f}  "
          f"p95 {lat_all[min(n - 1, math.ceil(0.95 * n) - 1)]:.1f}  max {lat_all[-1]:.1f}")
    src = collections.Counter(r["detections"][0]["source"] for r in rows if r["detections"])
    print("  first detection by source: " + ", ".join(f"{k} {v}" for k, v in sorted(src.items())))
    for label, key, rev in (("latency", "latency_ms", True), ("lowest point", "min_z_m", False),
                            ("distance from 5 s", "back_m", True)):
        worst = sorted(rows, key=lambda r: r[key], reverse=rev)[:3]
        print(f"  worst {label}: " + ", ".join(
            f"seed {r['seed']} rotor {r['rotors']} {r[key]:.3g} ({r['detections'][0]['source'] if r['detections'] else '-'})"
            for r in worst))
    d = sorted(r["min_z_m"] for r in rows)
    good = [r for r in rows if r["correct"]]
    dg = sorted(r["min_z_m"] for r in good) or [math.nan]
    bg = [r["back_m"] for r in good] or [math.nan]
    print(f"  lowest truth height after the loss: min {d[0]:.2f} m, median {statistics.median(d):.2f} m (the "
          f"{len(good)} correctly detected runs: min {dg[0]:.2f} m, median {statistics.median(dg):.2f} m); distance to "
          f"the hover point from 5 s (those runs): median {np.nanmedian(bg):.3f} m, max {np.nanmax(bg):.3f} m")
    for r in rows:
        if not r["correct"] or r["contact"] or not r["back_m"] < 0.3:
            print(f"    run seed {r['seed']} rotor {r['rotors']} at {r['fail_s']:.3f} s: detections "
                  f"{[(d['propellers'], d['source'], (d['t_us'] * 1e-6)) for d in r['detections']]}, contact "
                  f"{r['contact']}, lowest {r['min_z_m']:.2f} m, back {r['back_m']:.2f} m")


def bench_fault_free(minutes: float, out_dir: str, workers: int, first_seed: int = 100
                     ) -> dict[str, dict[str, float]]:
    """Fault-free flights at the P6 IMU noise with the GLR detector on (`failsafe_jobs.fault_free_jobs`: the P3
    hover at 2 m and the P6 fast rectangle, half the simulated time each, 60 s flights); every detection is a
    false alarm. Airborne time: the truth more than 0.1 m above its start."""
    from failsafe_jobs import P6_IMU_HOVER, fault_free_jobs

    from companion.runtime.flightlog import load_log

    jobs = fault_free_jobs(minutes, first_seed)
    done = run_jobs_timed(jobs, out_dir, workers)
    out = {}
    for kind in (P6_IMU_HOVER, "fast_rectangle"):
        sim = air = 0.0
        fa = on = contacts = 0
        for j in (j for j in jobs if j.kind == kind):
            path, info = done[j.name]
            log = load_log(path)
            z = log.truth_pos_m[:, 2]
            dt = np.diff(log.truth_t_us, prepend=log.truth_t_us[:1]) * 1e-6
            air += float(dt[z > z[0] + 0.1].sum())
            sim += info["sim_s"]
            fa += len(info["failsafe"]["detections"])
            on += bool(info["failsafe"]["detector_on"])
            contacts += sum(1 for c in info["contacts"] if c[1] == "crash")
        n = sum(1 for j in jobs if j.kind == kind)
        out[kind] = {"flights": n, "sim_min": sim / 60, "air_min": air / 60, "false_alarms": fa, "crashes": contacts}
        print(f"  {kind:<22} {n} flights, {sim / 60:.1f} simulated min ({air / 60:.1f} airborne), detector on in "
              f"{on}: false alarms {fa}; crashes {contacts}")
    return out


def bench_p4(seeds: int, out_dir: str, workers: int, *, bias: bool = False, baseline: bool = False,
             level_baseline: bool = False, speeds: tuple[float, ...] | None = None,
             first_seed: int = 101) -> dict[str, dict[float, list[float]]]:
    """Part 4: |v(2 s)| per speed over ``seeds`` seeds (first seed 101: not the tests' seeds), the share within
    half the thesis' mean, the signed along-track residual over v0 (over-braking < 0) and, from 8 m/s, the
    kinetic energy at the first ground contact (truth of the last physics step before it). ``bias``: the
    scenario IMU bias (constant + random walk, `P4_GYRO_BIAS_IMU`); ``baseline``: the same flights with the
    thesis' drag-free lateral estimator (``lateral_drag = false``) in the same run; ``level_baseline``: the same
    flights without the EKF's level/velocity offset calibration (``flight_calibration = false``). Returns
    {variant: {v0: [|v(2 s)| per seed]}}."""
    from failsafe_jobs import P4_BOUNDS_M_S, P4_GYRO_BIAS_IMU, ke_ratio_at_contact, p4_residual_speed, p4_seed_jobs

    from companion.runtime.flightlog import load_log

    seed_list = tuple(range(first_seed, first_seed + seeds))
    imu = P4_GYRO_BIAS_IMU if bias else None
    speeds = speeds if speeds is not None else (*P4_BOUNDS_M_S, 8.0)
    variants = [("drag term, level calibration", {"lateral_drag": True, "flight_calibration": True})]
    if level_baseline:
        variants.append(("drag term, no level calibration", {"lateral_drag": True, "flight_calibration": False}))
    if baseline:
        variants.append(("thesis, no drag, no level calibration", {"lateral_drag": False,
                                                                    "flight_calibration": False}))
    results: dict[str, dict[float, list[float]]] = {}
    for k, (label, fs) in enumerate(variants):
        jobs = p4_seed_jobs(seed_list, imu=imu, fs=fs, speeds=speeds)
        sub = Path(out_dir) / f"variant{k}"
        sub.mkdir(exist_ok=True)
        done = run_jobs_timed(jobs, str(sub), workers)
        print(f"  {label}" + (" (gyro bias: constant + random walk)" if bias else ""))
        res = results[label] = {}
        for v0 in speeds:
            resid, along, ke = [], [], []
            for s in seed_list:
                path, info = done[f"p4s_v{int(v0)}_s{s}"]
                log = load_log(path)
                resid.append(p4_residual_speed(log, info))
                eh = next(e for e in info["failsafe"]["timeline"] if e["to"] == "emergency_hover")["t_us"]
                i = min(int(np.searchsorted(log.truth_t_us, eh + 2_000_000)), log.truth_t_us.size - 1)
                along.append(float(log.truth_vel_m_s[i, 0]))
                if v0 >= 8.0:  # the thesis criterion is for 8 m/s only (below, the descent dominates)
                    ke.append(ke_ratio_at_contact(info))
            res[v0] = resid
            bound = P4_BOUNDS_M_S.get(v0)
            line = f"    v0 {v0:3.0f} m/s: |v(2 s)| mean {np.mean(resid):.2f}  max {max(resid):.2f} m/s"
            if bound is not None:
                half = 0.5 * bound
                share = sum(v <= half for v in resid) / len(resid)
                line += (f"   thesis mean {bound:.1f}; <= half ({half:.2f}) in {100 * share:.0f} % of "
                         f"{len(resid)}; along-track v / v0 mean {np.mean(along) / v0:+.2f}" if v0 > 0 else
                         f"   thesis mean {bound:.1f}; <= half ({half:.2f}) in {100 * share:.0f} % of {len(resid)}")
            if ke:
                line += f";  KE at contact: mean {100 * np.nanmean(ke):.1f} %, max {100 * np.nanmax(ke):.1f} %"
            print(line)
            print("      per seed: " + " ".join(f"{v:.2f}" for v in resid))
    return results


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
    ap.add_argument("--p6imu-height", type=float, default=1.0,
                    help="part 5: hover height, 1 (failsafe_hover_p6_imu_1m, default) or 2 m")
    ap.add_argument("--fault-free-first-seed", type=int, default=100,
                    help="part 6: first scenario seed (default 100; a longer study includes the shorter one)")
    ap.add_argument("--p6imu-replay-gains", type=str, default="",
                    help="part 5: also replay the GLR on the recorded inputs with these min_gain values, e.g. 0.5,0.3")
    ap.add_argument("--fault-free-min", type=float, default=0.0,
                    help="part 6: simulated minutes of fault-free flight at the P6 noise (default 0: skip)")
    ap.add_argument("--p4-seeds", type=int, default=0, help="part 4: seeds per speed (default 0: skip)")
    ap.add_argument("--p4-bias", action="store_true", help="part 4: with the scenario gyro bias model")
    ap.add_argument("--p4-baseline", action="store_true",
                    help="part 4: also the thesis' drag-free lateral estimator, same seeds (the baseline)")
    ap.add_argument("--p4-level-baseline", action="store_true",
                    help="part 4: also without the EKF level/velocity offset calibration, same seeds")
    ap.add_argument("--p4-speeds", type=str, default="",
                    help="part 4: comma-separated v0 subset in m/s (default 0,1,2,4,8)")
    ap.add_argument("--p4-first-seed", type=int, default=101, help="part 4: first seed (default 101)")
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
                  f"noise (P3 hover at {args.p6imu_height:g} m, GLR detector at every sample)")
            gains = tuple(float(x) for x in args.p6imu_replay_gains.split(",")) if args.p6imu_replay_gains else ()
            rows = bench_detection(args.p6imu_runs, args.seed, tmp, args.workers, p6imu=True,
                                   height_m=args.p6imu_height, replay_gains=gains)
            print_p6imu_rows(rows)
        if args.fault_free_min > 0:
            print(f"\n6. fault-free flight at the P6 IMU noise, {args.fault_free_min:g} simulated min in all")
            bench_fault_free(args.fault_free_min, tmp, args.workers, args.fault_free_first_seed)
        if args.p4_seeds > 0:
            print(f"\n4. [P4] straight flight, UWB cut at x = 0, {args.p4_seeds} seeds per speed "
                  "(P6 vehicle)")
            speeds = tuple(float(x) for x in args.p4_speeds.split(",")) if args.p4_speeds else None
            bench_p4(args.p4_seeds, tmp, args.workers, bias=args.p4_bias, baseline=args.p4_baseline,
                     level_baseline=args.p4_level_baseline, speeds=speeds, first_seed=args.p4_first_seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
