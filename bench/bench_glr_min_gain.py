"""The GLR propeller-loss detector's runtime gain window (``min_gain``): closed-loop flights at the P6 IMU noise
with the detector's inputs recorded, then the detector replayed on those inputs with other ``min_gain`` values.

Two parts, each resumable (one pickle per flight in ``--out``; a flight already there is not flown again):

- ``fly``: the two seeded losses from 1 m the runtime's 0.3 missed (`failsafe_jobs.loss_jobs(50, 6)` runs 47 and 48:
  seeds 9573 rotor 3, 848 rotor 2) and the fault-free flights of the false-alarm study (`fault_free_jobs`: P3
  hovers at 2 m and P6 fast rectangles, seeds 100...), all flown with ``--fly-min-gain`` (default 0.2) and the
  detector's inputs recorded. With no detection in a fault-free flight the closed loop does not depend on
  ``min_gain`` (a lower ``min_gain`` can only add decisions), so its record replays any window exactly.
- ``report``: per flight the flown outcome, and the GLR replayed on the record (`GlrPropellerLossDetector` built as
  `FailsafeTask.attach` builds it): the largest statistic against the threshold, the threshold crossings by fitted
  gain ([0.2, 0.3) is the margin the change spends) and the first decision with each ``--gains`` value.

Usage::

    python bench/bench_glr_min_gain.py fly --out glr_runs --workers 2 [--fault-free-min 30] [--skip-losses]
    python bench/bench_glr_min_gain.py report --out glr_runs [--gains 0.2,0.3]
    python bench/bench_glr_min_gain.py fixture --out glr_runs --flight det_047 \
        --dest tests/companion/failsafe_e2e/data/glr_loss_seed9573_rotor3.npz
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import multiprocessing
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

_JOBS_DIR = str(Path(__file__).resolve().parent.parent / "tests" / "companion" / "failsafe_e2e")
if _JOBS_DIR not in sys.path:
    sys.path.insert(0, _JOBS_DIR)

LOSS_RUNS, LOSS_SEED = 50, 6
MISSED_SEEDS = (9573, 848)  # the 0.3 misses of loss_jobs(50, 6) (docs/failsafe.md §7)


def record_arrays(record: list[tuple[Any, ...]]) -> dict[str, np.ndarray]:
    """`FailsafeTask.detector_record` (t_us, gyro, accel, cmd, esc | None, airborne) as arrays (esc: NaN = none)."""
    n = len(record)
    esc = np.full((n, 4), np.nan)
    for i, r in enumerate(record):
        if r[4] is not None:
            esc[i] = r[4]
    return {"t_us": np.array([r[0] for r in record], dtype=np.int64),
            "gyro_rad_s": np.array([r[1] for r in record], dtype=float).reshape(n, 3),
            "accel_m_s2": np.array([r[2] for r in record], dtype=float).reshape(n, 3),
            "cmd_rad_s": np.array([r[3] for r in record], dtype=float).reshape(n, -1),
            "esc_rad_s": esc, "airborne": np.array([bool(r[5]) for r in record])}


def fly_one(job: Any, out_dir: str) -> str:
    """Fly ``job`` (a worker process), save its outcome and detector record as ``<name>.pkl``; returns the path."""
    from failsafe_jobs import loss_row, run_job

    from companion.runtime.flightlog import load_log

    c0 = time.process_time()
    path, info = run_job(job, out_dir)
    fs = info["failsafe"]
    out = {"name": job.name, "kind": job.kind, "seed": job.seed, "rotors": job.rotors, "fail_us": info["fail_us"],
           "sim_s": info["sim_s"], "wall_s": info["wall_s"], "cpu_s": time.process_time() - c0,
           "min_gain_flown": job.fs["glr"].min_gain, "detector_on": fs["detector_on"],
           "detections": fs["detections"], "timeline": fs["timeline"], "contacts": info["contacts"],
           "record": record_arrays(info["detector_record"] or [])}
    if job.rotors:
        row = loss_row(job, load_log(path), info)
        out["loss"] = {k: row[k] for k in ("latency_ms", "correct", "altitude_lost_m", "min_z_m", "contact", "back_m",
                                            "relaxed")}
    Path(path).unlink(missing_ok=True)  # the flight log is not needed here
    dest = Path(out_dir) / f"{job.name}.pkl"
    with open(dest, "wb") as f:
        pickle.dump(out, f)
    return str(dest)


TRUNCATED_AFTER_S = 0.1  # ``--all-losses``: flown this long past the loss (the first decisions come in 6-11 ms)


def study_jobs(fault_free_min: float, min_gain: float, losses: bool = True, all_losses: bool = False) -> list[Any]:
    """The flights of ``fly``; ``all_losses``: instead every other run of `loss_jobs(50, 6)`, each flown only
    `TRUNCATED_AFTER_S` past its loss (enough for the first decision; the recovery is not flown)."""
    from failsafe_jobs import fault_free_jobs, loss_jobs

    from companion.failsafe.params import GlrDetectorParams

    fs = {"glr": GlrDetectorParams(min_gain=min_gain)}
    if all_losses:
        return [replace(j, fs={**j.fs, **fs}, record_detector=True, max_sim_s=round(j.fail_s + TRUNCATED_AFTER_S, 3))
                for j in loss_jobs(LOSS_RUNS, LOSS_SEED) if j.seed not in MISSED_SEEDS]
    jobs = [replace(j, fs={**j.fs, **fs}, record_detector=True)
            for j in loss_jobs(LOSS_RUNS, LOSS_SEED) if losses and j.seed in MISSED_SEEDS]
    ff = fault_free_jobs(fault_free_min)
    half = len(ff) // 2
    for k in range(half):  # hover and rectangle alternately: a partial study covers both
        jobs += [replace(j, fs=fs, record_detector=True) for j in (ff[k], ff[half + k])]
    return jobs


def fly(args: argparse.Namespace) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [j for j in study_jobs(args.fault_free_min, args.fly_min_gain, not args.skip_losses, args.all_losses)
            if not (out / f"{j.name}.pkl").exists()]
    print(f"flying {len(jobs)} flights, {args.workers} workers", flush=True)
    ctx = multiprocessing.get_context("spawn")
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx,
                                                max_tasks_per_child=1) as pool:
        futs = {pool.submit(fly_one, j, str(out)): j.name for j in jobs}
        for f in concurrent.futures.as_completed(futs):
            try:
                print(f"  {futs[f]} done ({time.perf_counter() - t0:.0f} s wall): {f.result()}", flush=True)
            except Exception as e:  # noqa: BLE001 - one failed flight is reported, the others go on
                print(f"  {futs[f]} FAILED: {e!r}", flush=True)


def glr_for(kind: str, min_gain: float) -> tuple[Any, Any, dict[str, Any]]:
    """The runtime's GLR detector for scenario ``kind`` with ``min_gain`` (`failsafe_jobs.spied_glr`)."""
    from failsafe_jobs import spied_glr

    from launcher.embedded import embedded_scenario, failsafe_config_for

    return spied_glr(failsafe_config_for(embedded_scenario(kind, seed=1)), min_gain)


def replay(rec: dict[str, np.ndarray], kind: str, min_gain: float, *, start: int = 0,
           stop: int | None = None) -> dict[str, Any]:
    """The GLR on the recorded inputs ``rec[start:stop]``: every step's (statistic, fitted gain, armed) and the first
    decision (time, 0-based rotors). Exact up to the flight's own first decision."""
    det, gp, seen = glr_for(kind, min_gain)
    t = rec["t_us"]
    stop = t.size if stop is None else stop
    lam, gain, armed, ts, hs = [], [], [], [], []
    first = None
    prev = None
    for i in range(start, stop):
        dt = (int(t[i]) - prev) * 1e-6 if prev is not None else 1e-3
        prev = int(t[i])
        esc = rec["esc_rad_s"][i]
        seen.pop("r", None)
        h_now = float(det.threshold)  # the step's threshold (a decision changes the hypotheses, then h)
        o = det.step(rec["gyro_rad_s"][i], rec["accel_m_s2"][i], rec["cmd_rad_s"][i], dt,
                     esc_speed_rad_s=None if np.isnan(esc).any() else esc, airborne=bool(rec["airborne"][i]))
        r = seen.get("r")
        if r is not None:
            ts.append(int(t[i]))
            lam.append(float(r[1]))
            gain.append(float(r[2]))
            # a decision resets the rearm time: its own step counts as armed
            armed.append(bool(o.detected_now) or det._armed_s >= gp.rearm_s)  # noqa: SLF001
            hs.append(h_now)
        if o.detected_now and first is None:
            first = (int(t[i]), sorted(int(x) for x in o.detected_now))
    return {"t_us": np.array(ts, dtype=np.int64), "lam": np.array(lam), "gain": np.array(gain),
            "armed": np.array(armed, dtype=bool), "first": first, "h": np.array(hs),
            "threshold": float(hs[0]) if hs else float(det.threshold),
            "max_gain": float(gp.max_gain)}


def margin(rp: dict[str, Any], before_us: int | None = None) -> dict[str, Any]:
    """Largest statistic and the threshold crossings by fitted gain (armed steps; before ``before_us`` if given)."""
    sel = rp["armed"] & (rp["t_us"] < before_us if before_us is not None else True)
    lam, g, hh = rp["lam"][sel], rp["gain"][sel], rp["h"][sel]
    h = rp["threshold"]  # before any decision
    cross = lam >= hh
    return {"max_lam": float(lam.max()) if lam.size else float("nan"), "h": h,
            "max_lam_gain_ge_0.2": float(lam[g >= 0.2].max()) if (g >= 0.2).any() else 0.0,
            "cross_total": int(cross.sum()), "cross_0.2_0.3": int((cross & (g >= 0.2) & (g < 0.3)).sum()),
            "cross_window_0.3": int((cross & (g >= 0.3) & (g <= rp["max_gain"])).sum()),
            "steps": int(lam.size)}


def report(args: argparse.Namespace) -> None:
    gains = tuple(float(x) for x in args.gains.split(","))
    flights = []
    for p in sorted(Path(args.out).glob("*.pkl")):
        with open(p, "rb") as f:
            flights.append(pickle.load(f))
    losses = [d for d in flights if d["rotors"]]
    ff = [d for d in flights if not d["rotors"]]
    if losses:
        flown_g = losses[0]["min_gain_flown"]
        print(f"propeller losses from 1 m at the P6 IMU noise (flown with min_gain {flown_g:g}; the replay is exact "
              "up to the flown first decision, after it the flown loop has reacted: 'none' means none until then)")
        print("  seed rotor | flown: first decision (latency, rotor), right+only, [contact, lowest z, back 5 s on] | "
              "pre-loss max Λ / h, crossings with gain in [0.2, 0.3) | "
              + " | ".join(f"replay {g:g}" for g in gains) + " | changed")
        n_changed, worst, n_pre = 0, 0.0, 0
        for d in losses:
            lo = d["loss"]
            t = d["record"]["t_us"]
            own = d["detections"][0]["t_us"] if d["detections"] else None
            stop = int(np.searchsorted(t, own, side="right")) if own is not None else t.size
            cells, firsts = [], []
            for g in gains:
                rp = replay(d["record"], d["kind"], g, stop=stop)
                firsts.append(None if rp["first"] is None else (rp["first"][0], tuple(rp["first"][1])))
                cells.append("none" if rp["first"] is None else
                             f"{(rp['first'][0] - d['fail_us']) / 1e3:.0f} ms {[x + 1 for x in rp['first'][1]]}")
                if g == min(gains):
                    m = margin(rp, before_us=d["fail_us"])
            changed = len(set(firsts)) > 1
            n_changed += changed
            worst, n_pre = max(worst, m["max_lam"]), n_pre + m["cross_0.2_0.3"]
            rec = "" if math.isnan(lo["back_m"]) else f", {lo['contact']}, {lo['min_z_m']:.2f} m, {lo['back_m']:.3f} m"
            fd = d["detections"][0] if d["detections"] else None
            flown = "none" if fd is None else f"{lo['latency_ms']:.0f} ms {[x + 1 for x in fd['propellers']]}"
            print(f"  {d['seed']:5d} {d['rotors'][0]}     | {flown}, {lo['correct']}{rec} | {m['max_lam']:.1f} / "
                  f"{m['h']:.1f}, {m['cross_0.2_0.3']} | " + " | ".join(cells) + f" | {'CHANGED' if changed else '-'}")
        lat = sorted(d["loss"]["latency_ms"] for d in losses)
        print(f"  {len(losses)} runs: flown right+only {sum(d['loss']['correct'] for d in losses)}, latency median "
              f"{np.median(lat):.1f} / p95 {lat[math.ceil(0.95 * len(lat)) - 1]:.1f} / max {lat[-1]:.1f} ms; first "
              f"decision changed between {', '.join(f'{g:g}' for g in gains)}: {n_changed}; pre-loss max Λ {worst:.1f}, "
              f"crossings with gain in [0.2, 0.3) before a loss: {n_pre}")
    if ff:
        sim = sum(d["sim_s"] for d in ff)
        print(f"fault-free at the P6 IMU noise: {len(ff)} flights, {sim / 60:.1f} simulated min "
              f"(flown with min_gain {ff[0]['min_gain_flown']:g})")
        print("  flight             seed | flown detections | replay: max Λ / h, max Λ with gain >= 0.2, crossings: "
              "all, gain in [0.2, 0.3), in [0.3, max] | " + " | ".join(f"first @ {g:g}" for g in gains))
        tot = {"cross_0.2_0.3": 0, "cross_window_0.3": 0, "cross_total": 0}
        worst, worst02, fa = 0.0, 0.0, {g: 0 for g in gains}
        for d in ff:
            rp = replay(d["record"], d["kind"], min(gains))
            m = margin(rp)
            firsts = []
            for g in gains:
                # no decision with the widest window: none with a narrower one (same statistic, fewer gains pass)
                f = rp["first"] if g == min(gains) or rp["first"] is None else replay(d["record"], d["kind"], g)["first"]
                firsts.append("none" if f is None else f"{f[0] / 1e6:.3f} s {[x + 1 for x in f[1]]}")
                fa[g] += f is not None
            for k in tot:
                tot[k] += m[k]
            worst, worst02 = max(worst, m["max_lam"]), max(worst02, m["max_lam_gain_ge_0.2"])
            print(f"  {d['name']:18s} {d['seed']:4d} | {len(d['detections'])} | {m['max_lam']:.1f} / {m['h']:.1f}, "
                  f"{m['max_lam_gain_ge_0.2']:.1f}, {m['cross_total']}, {m['cross_0.2_0.3']}, {m['cross_window_0.3']} | "
                  + " | ".join(firsts))
        print(f"  total: flown detections {sum(len(d['detections']) for d in ff)}; replay false alarms "
              + ", ".join(f"{g:g}: {fa[g]}" for g in gains)
              + f"; largest Λ {worst:.1f} (with gain >= 0.2: {worst02:.1f}) against h {m['h']:.1f}; crossings "
              f"{tot['cross_total']}, with gain in [0.2, 0.3): {tot['cross_0.2_0.3']}, in [0.3, max]: "
              f"{tot['cross_window_0.3']}; CPU {sum(d['cpu_s'] for d in ff):.0f} s for {sim:.0f} simulated s")
        if not math.isfinite(worst):
            print("  (no statistic recorded)")


FIXTURE_BEFORE_US, FIXTURE_AFTER_US = 2_200_000, 40_000  # > rearm_s 2 s of airborne samples before the loss


def save_fixture(args: argparse.Namespace) -> None:
    """A loss flight's detector record from 2.2 s before the loss to 40 ms after it, float32 (time int64), as the
    compressed ``.npz`` the default-run test replays (tests/companion/failsafe_e2e/data/)."""
    with open(Path(args.out) / f"{args.flight}.pkl", "rb") as f:
        d = pickle.load(f)
    r, t = d["record"], d["record"]["t_us"]
    i0 = int(np.searchsorted(t, d["fail_us"] - FIXTURE_BEFORE_US))
    i1 = int(np.searchsorted(t, d["fail_us"] + FIXTURE_AFTER_US))
    seg = {k: (v[i0:i1].astype(np.float32) if v.dtype == float else v[i0:i1]) for k, v in r.items()}
    prov = (f"GlrPropellerLossDetector inputs (FailsafeTask record_detector) of bench/bench_glr_min_gain.py fly: "
            f"loss_jobs({LOSS_RUNS}, {LOSS_SEED}) {d['name']} (scenario {d['kind']}, seed {d['seed']}, rotor "
            f"{d['rotors'][0]} lost at {d['fail_us']} us), flown with min_gain {d['min_gain_flown']:g}; samples "
            f"{t[i0]}..{t[i1 - 1]} us, float32")
    np.savez_compressed(args.dest, fail_us=np.int64(d["fail_us"]), rotor=np.int64(d["rotors"][0]),
                        kind=np.str_(d["kind"]), provenance=np.str_(prov), **seg)
    print(f"{args.dest}: {i1 - i0} samples, {Path(args.dest).stat().st_size / 1e3:.0f} kB; {prov}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="part", required=True)
    f = sub.add_parser("fly")
    f.add_argument("--out", required=True)
    f.add_argument("--workers", type=int, default=2)
    f.add_argument("--fault-free-min", type=float, default=30.0)
    f.add_argument("--fly-min-gain", type=float, default=0.2)
    f.add_argument("--skip-losses", action="store_true")
    f.add_argument("--all-losses", action="store_true", help="the other 48 loss runs, truncated past the loss")
    r = sub.add_parser("report")
    r.add_argument("--out", required=True)
    r.add_argument("--gains", default="0.2,0.3")
    x = sub.add_parser("fixture")
    x.add_argument("--out", required=True)
    x.add_argument("--flight", default="det_047")
    x.add_argument("--dest", required=True)
    args = ap.parse_args()
    {"fly": fly, "report": report, "fixture": save_fixture}[args.part](args)


if __name__ == "__main__":
    main()
