"""Benchmark of the estimator core: µs per predict + accelerometer update and per UWB range update.

Median process CPU time per call over N calls (default 10⁵) of each operation, for the fast core
(`companion.estimation.ekf` / `mm_accel` / `mm_uwb`) beside the straightforward dense-numpy implementation of
the same equations (`companion.estimation.dense`) measured in the same run, with the ratio; modes A and B.
Then the highest IMU rate one core sustains: the full runtime tick (`Ekf.push_imu` with ranges at 200 Hz,
supervision included) replayed over a synthetic flight, and the core alone (CPU time). Then the block path:
CPU µs per IMU sample of ``Ekf.push_imu_block`` (blocks of 1, 2, 8, 32) against ``push_esc`` + ``push_imu`` per
sample and the dense reference's predict + accelerometer update, for the Python EKF and the C port (checked
bit-identical at the end of the flight). Targets: ≤ 30 µs per predict + accelerometer update, ≤ 15 µs per range
update.

    .venv/bin/python bench/bench_estimation.py            # 10⁵ calls per figure (~2 min)
    .venv/bin/python bench/bench_estimation.py --calls 20000 --ukfa

The fast core is compiled with numba (`companion/estimation/_kernels.py`); `--baseline DIR` also measures an
earlier checkout of the project (e.g. ``git worktree add ../base <commit>`` of the numpy core) in a subprocess of
the same run — the same figures from its own bench functions, printed beside ours — and `--parity` replays one
simulated hover (20 s, mode B; once with the anchor-bias states) with both and prints the largest position,
state and covariance differences. The first call's compile/load time of the kernels is printed first (cold:
compiled, warm: loaded from numba's cache; `--cold` clears the cache first).

Consistency study (`--study`): each scenario of `STUDY` flown by the vehicle core over N seeds (default 10,
seeds 101… that the test suite does not use), each log replayed with the thesis and the reported-noise profiles;
per scenario and profile one table row: position ANEES (the run-averaged 3-DOF NEES, mean over time) against its
95 % χ² band, the % of time steps in the band, RMS error, reported σ, σ/RMS and mean error per axis.
`--plot FILE.png` also draws the run-averaged NEES over time with the band.

    .venv/bin/python bench/bench_estimation.py --study --seeds 10 --workers 2 --plot nees.png
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.estimation import dense  # noqa: E402
from companion.estimation.ekf import make_state, predict  # noqa: E402
from companion.estimation.estimator import Ekf  # noqa: E402
from companion.estimation.mm_accel import update_accel  # noqa: E402
from companion.estimation.mm_uwb import update_range  # noqa: E402
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EkfParams, EstimatorConfig, Mode  # noqa: E402
from companion.estimation.state import ImuSample, rotor_input  # noqa: E402

HOVER_SPEED = math.sqrt(0.56 * 9.81 / (4 * 6.41e-6))
ANCHOR = np.array(P6_DEFAULT_ANCHORS_M[4])


def _median_us(fn, calls: int, block: int = 50) -> float:
    """Median process CPU time of one call, µs: the calls timed in blocks of `block` with process_time_ns (CPU
    time, so other processes on a loaded machine do not count), the median over the blocks."""
    clock = time.process_time_ns
    samples = []
    for _ in range(min(200, calls)):            # warm-up
        fn()
    for _ in range(max(1, calls // block)):
        t0 = clock()
        for _ in range(block):
            fn()
        samples.append((clock() - t0) / block)
    return statistics.median(samples) * 1e-3


def _steady_state(params: EkfParams):
    """A hover state with a realistic covariance (after 2 s of filtering)."""
    rng = np.random.default_rng(0)
    P = np.diag([0.05**2] * 3 + [0.1**2] * 3 + [math.radians(2) ** 2] * 2 + [math.radians(20) ** 2])
    st = make_state(np.array([0.1, -0.2, 1.5]), np.array([0.2, -0.1, 0.05]), np.array([1.0, 0, 0, 0]), P)
    rotors = rotor_input(np.full(4, HOVER_SPEED), params.vehicle.kappa_f_N_s2)
    for k in range(2000):
        imu = ImuSample(rng.normal(size=3) * 0.1, np.array([0, 0, 9.81]) + rng.normal(size=3) * 3)
        st = predict(st, imu, rotors, 1e-3, params)
        st, _ = update_accel(st, imu, rotors, 1e-3, params)
        if k % 5 == 0:
            a = np.array(P6_DEFAULT_ANCHORS_M[(k // 5) % 5])
            st, _ = update_range(st, float(np.linalg.norm(st.x[0:3] - a)) + rng.normal() * 0.025, a, params)
    imu = ImuSample(np.array([0.01, -0.02, 0.03]), np.array([0.1, -0.1, 9.8]))
    r = float(np.linalg.norm(st.x[0:3] - ANCHOR)) + 0.02
    return st, imu, rotors, r


def _bench_mode(mode: Mode, calls: int, dense_calls: int) -> dict[str, float]:
    params = EkfParams(mode=mode)
    st, imu, rotors, r = _steady_state(params)

    def fast_tick():
        s = predict(st, imu, rotors, 1e-3, params)
        return update_accel(s, imu, rotors, 1e-3, params)

    def dense_tick():
        s = dense.predict_dense(st, imu, rotors, 1e-3, params)
        return dense.update_accel_dense(s, imu, rotors, 1e-3, params)

    m = mode.value
    return {
        f"{m} predict+accel fast": _median_us(fast_tick, calls),
        f"{m} predict+accel dense": _median_us(dense_tick, dense_calls),
        f"{m} predict fast": _median_us(lambda: predict(st, imu, rotors, 1e-3, params), calls),
        f"{m} range fast": _median_us(lambda: update_range(st, r, ANCHOR, params), calls),
        f"{m} range dense": _median_us(lambda: dense.update_range_dense(st, r, ANCHOR, params), dense_calls),
    }


def bench_core(calls: int, dense_calls: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for mode in (Mode.A, Mode.B):
        out.update(_bench_mode(mode, calls, dense_calls))
    out.update({f"B* {k[2:]}": v for k, v in
                _bench_mode_nomr(calls).items()})
    return out


def _bench_mode_nomr(calls: int) -> dict[str, float]:
    """Mode B with `measurement_reset_cov=False` (prediction-reset correction only)."""
    params = EkfParams(mode=Mode.B, measurement_reset_cov=False)
    st, imu, rotors, r = _steady_state(params)

    def fast_tick():
        s = predict(st, imu, rotors, 1e-3, params)
        return update_accel(s, imu, rotors, 1e-3, params)

    return {"B predict+accel fast": _median_us(fast_tick, calls),
            "B range fast": _median_us(lambda: update_range(st, r, ANCHOR, params), calls)}


def bench_runtime(seconds: float) -> tuple[float, float]:
    """(µs per full runtime tick, µs per core-only tick) over a synthetic hover replay."""
    sys.path.insert(0, str(ROOT / "tests" / "companion" / "estimation"))
    from est_synthetic import SynthConfig, simulate

    data = simulate(SynthConfig(kind="hover", duration_s=seconds, seed=11))
    anchors = data["anchors_pos_m"]
    est = Ekf(EstimatorConfig(anchors_W_m=anchors))
    imu_t, gyro, acc = data["imu_t_us"].tolist(), data["imu_gyro_rad_s"], data["imu_accel_m_s2"]
    esc = data["esc_omega_rad_s"]
    uwb_t, uwb_a, uwb_r = data["uwb_t_us"].tolist(), data["uwb_anchor"].tolist(), data["uwb_range_m"].tolist()
    j = 0
    n = len(imu_t)
    t0 = time.process_time()
    for k in range(n):
        t = imu_t[k]
        est.push_esc(t, esc[k])
        while j < len(uwb_t) and uwb_t[j] <= t:
            est.push_range(uwb_t[j], uwb_a[j], uwb_r[j])
            j += 1
        est.push_imu(t, gyro[k], acc[k])
    full = (time.process_time() - t0) / n * 1e6
    # the core alone on the same inputs, in flight
    params = EkfParams()
    st = est.state
    rotors = rotor_input(esc[-1], params.vehicle.kappa_f_N_s2)
    t0 = time.process_time()
    m = 0
    for k in range(min(n, 20000)):
        imu = ImuSample(gyro[k], acc[k])
        st = predict(st, imu, rotors, 1e-3, params)
        st, _ = update_accel(st, imu, rotors, 1e-3, params)
        if k % 5 == 0:
            a = anchors[uwb_a[k // 5 % len(uwb_a)]]
            st, _ = update_range(st, float(np.linalg.norm(st.x[0:3] - a)), a, params)
        m += 1
    core = (time.process_time() - t0) / m * 1e6
    return full, core


def bench_block(seconds: float, blocks: tuple[int, ...] = (1, 8, 32)) -> dict[str, float]:
    """CPU µs per IMU sample of the runtime's estimator path on a synthetic hover (ranges at 200 Hz, ESC speeds at
    100 Hz): ``push_esc`` + ``push_imu`` per sample against ``push_imu_block`` with blocks of each size (the
    ranges of a block pushed before it, as the runtime's estimator task does), for the Python EKF and, when its
    host library loads, the C port. Both paths give the same filter (tests/companion/estimation/test_est_block.py);
    the flight is checked equal at the end here too."""
    sys.path.insert(0, str(ROOT / "tests" / "companion" / "estimation"))
    from est_synthetic import SynthConfig, simulate

    data = simulate(SynthConfig(kind="hover", duration_s=seconds, seed=11))
    cfg = EstimatorConfig(anchors_W_m=data["anchors_pos_m"])
    t_all, g_all, a_all = data["imu_t_us"], data["imu_gyro_rad_s"], data["imu_accel_m_s2"]
    esc = data["esc_omega_rad_s"]
    ut, ua, ur = data["uwb_t_us"].tolist(), data["uwb_anchor"].tolist(), data["uwb_range_m"].tolist()
    n = len(t_all)
    g_l = [tuple(v) for v in g_all.tolist()]
    a_l = [tuple(v) for v in a_all.tolist()]
    t_l = t_all.tolist()

    def fly(make, block: int | None) -> tuple[float, object]:
        est = make(cfg)
        j = 0
        clock = time.process_time
        cpu = 0.0
        size = block or 32
        for b0 in range(0, n, size):
            b1 = min(n, b0 + size)
            while j < len(ut) and ut[j] <= t_l[b1 - 1]:
                est.push_range(ut[j], ua[j], ur[j])
                j += 1
            t0 = clock()
            if block is None:
                for k in range(b0, b1):
                    if k % 10 == 0:
                        est.push_esc(t_l[k], esc[k])
                    est.push_imu(t_l[k], g_l[k], a_l[k])
            else:
                ev = [(k - b0, t_l[k], esc[k]) for k in range(b0, b1) if k % 10 == 0]
                est.push_imu_block(t_all[b0:b1], g_all[b0:b1], a_all[b0:b1], ev)
            cpu += clock() - t0
        return cpu / n * 1e6, est.state

    makers = {"python": Ekf}
    try:
        from firmware_port.backend import CEkf

        CEkf(cfg)
        makers["c"] = CEkf
    except Exception as exc:                              # no host library here: the Python EKF only
        print(f"(C port not measured: {type(exc).__name__}: {exc})")
    out: dict[str, float] = {}
    for name, make in makers.items():
        out[f"{name} push_imu"], ref = fly(make, None)
        for b in blocks:
            out[f"{name} block {b}"], st = fly(make, b)
            same = np.array_equal(st.x, ref.x) and np.array_equal(st.P, ref.P) and np.array_equal(st.q_ref, ref.q_ref)
            out[f"{name} block {b} same"] = float(same)
    return out


def _in_checkout(root: Path, code: str) -> str:
    """Run `code` in a fresh interpreter with `root` first on sys.path (its `companion`, `bench`); its stdout."""
    import subprocess
    prog = f"import sys; sys.path[:0] = [{str(root)!r}, {str(root / 'bench')!r}]\n" + code
    out = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, cwd=str(root), check=False)
    if out.returncode != 0:
        raise SystemExit(f"baseline checkout {root}: {out.stderr.strip().splitlines()[-1] if out.stderr else '?'}")
    return out.stdout


def bench_baseline(root: Path, calls: int, dense_calls: int, seconds: float) -> dict[str, float]:
    """`bench_core` and `bench_runtime` of another checkout (its own bench script), in a subprocess."""
    import inspect
    import json

    # the baseline's own bench functions, timed with this script's CPU-time clock
    code = ("import json, time, types, statistics, bench_estimation as b\n"
            + inspect.getsource(_median_us) +
            "b._median_us = _median_us\n"
            "b.time = types.SimpleNamespace(perf_counter=time.process_time, process_time=time.process_time,\n"
            "                               perf_counter_ns=time.process_time_ns, process_time_ns=time.process_time_ns)\n"
            f"r = b.bench_core({calls}, {dense_calls})\n"
            f"r['runtime full'], r['runtime core'] = b.bench_runtime({seconds})\n"
            "print(json.dumps(r))")
    return json.loads(_in_checkout(root, code).strip().splitlines()[-1])


_REPLAY_CODE = """
import numpy as np
from uwbproto.flightlog import load_flightlog
from companion.estimation.params import EkfParams, EstimatorConfig
from companion.estimation.replay import config_for_log, replay
log = load_flightlog({log!r})
out = {{}}
for tag, p in (("9", EkfParams()), ("bias", EkfParams(anchor_bias=True))):
    r = replay(log, config_for_log(log, EstimatorConfig(ekf=p)))
    out["x" + tag], out["P" + tag], out["q" + tag] = r.x, r.P, r.q
    if r.bias_m is not None:
        out["b" + tag] = r.bias_m
np.savez({out!r}, **out)
"""


def parity(root: Path, seconds: float = 20.0) -> None:
    """Replay one simulated hover with this checkout and with `root`; print the largest differences."""
    import tempfile

    from sitl.flight import fly
    from sitl.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        log_path = str(Path(tmp) / "hover.npz")
        fly(load_scenario("hover", {"duration_s": seconds})).save(log_path)
        ours, theirs = str(Path(tmp) / "ours.npz"), str(Path(tmp) / "theirs.npz")
        exec(_REPLAY_CODE.format(log=log_path, out=ours), {})
        _in_checkout(root, _REPLAY_CODE.format(log=log_path, out=theirs))
        a, b = np.load(ours), np.load(theirs)
        print(f"parity: {seconds:.0f} s simulated hover replayed here and in {root} (mode B), max |difference|:")
        for tag, name in (("9", "9 states"), ("bias", "with anchor-bias states")):
            xa, xb = a["x" + tag], b["x" + tag]
            if xa.shape != xb.shape:
                print(f"  {name}: record shapes differ {xa.shape} vs {xb.shape}")
                continue
            dp = float(np.max(np.abs(xa[:, 0:3] - xb[:, 0:3])))
            dx = float(np.max(np.abs(xa - xb)))
            dP = float(np.max(np.abs(a["P" + tag] - b["P" + tag])))
            rel = dP / float(np.max(np.abs(b["P" + tag])))
            dq = float(np.max(np.abs(a["q" + tag] - b["q" + tag])))
            extra = (f", bias {float(np.max(np.abs(a['b' + tag] - b['b' + tag]))):.1e} m"
                     if "b" + tag in a and "b" + tag in b else "")
            print(f"  {name:<24} position {dp:.1e} m, state {dx:.1e}, q_ref {dq:.1e}, "
                  f"covariance {dP:.1e} ({rel:.1e} of max |P|){extra}")


def first_call_cost(cold: bool) -> tuple[float, float]:
    """CPU seconds of a fresh interpreter's (import of the estimation core, first kernel call = numba's import
    and the compilation or the cache load of every kernel); `cold` clears numba's cache of the kernels first."""
    import subprocess
    if cold:
        cache = ROOT / "companion" / "estimation" / "__pycache__"
        for f in list(cache.glob("_kernels.*.nbi")) + list(cache.glob("_kernels.*.nbc")):
            f.unlink()
    code = (f"import time, sys; sys.path.insert(0, {str(ROOT)!r})\n"
            "t = time.process_time()\n"
            "import companion.estimation._kernels as k\n"
            "t1 = time.process_time()\n"
            "k.ensure_compiled()\n"
            "print(t1 - t, time.process_time() - t1)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imp, first = out.stdout.strip().splitlines()[-1].split()
    return float(imp), float(first)


def bench_ukfa(calls: int) -> tuple[float, float]:
    from companion.estimation import ukfa
    params = EkfParams()
    st, imu, rotors, r = _steady_state(params)

    def tick():
        s = ukfa.predict(st, imu, rotors, 1e-3, params)
        return ukfa.update_accel(s, imu, rotors, 1e-3, params)

    return _median_us(tick, calls), _median_us(lambda: ukfa.update_range(st, r, ANCHOR, params), calls)


#: The consistency study's scenarios: (name, scenario file, overrides). Short flights (30 s: take-off at ~6 s,
#: evaluated from 12 s) keep a 10-seed study at a few CPU-minutes.
STUDY: tuple[tuple[str, str, dict], ...] = (
    ("hover", "hover", {"duration_s": 30.0}),
    ("fast rectangle", "fast_rectangle", {"duration_s": 30.0}),
    ("dropout 2 anchors 15-23 s", "hover", {"duration_s": 30.0, "faults": [
        {"t_s": 15.0, "kind": "uwb_dropout", "anchors": [0, 1], "duration_s": 8.0}]}),
    ("outlier-heavy 15-27 s", "hover", {"duration_s": 30.0, "faults": [
        {"t_s": 15.0, "kind": "uwb_outliers", "size": "small", "rate": 0.3, "duration_s": 4.0},
        {"t_s": 19.0, "kind": "uwb_outliers", "size": "medium", "rate": 0.3, "duration_s": 4.0},
        {"t_s": 23.0, "kind": "uwb_outliers", "size": "large", "rate": 0.3, "duration_s": 4.0}]}),
)
STUDY_PROFILES = ("thesis", "reported")
STUDY_T_START_S = 12.0


def _study_job(job: tuple[int, int, tuple[str, ...]]):
    """Fly scenario `STUDY[i]` with `seed`, replay it with each profile: (i, {profile: ReplayResult}, log)."""
    i, seed, profiles = job
    from companion.estimation.params import ekf_profile
    from companion.estimation.replay import config_for_log, replay
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    _, scen, over = STUDY[i]
    log = fly(load_scenario(scen, {**over, "seed": seed}))
    return i, {p: replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile(p)))) for p in profiles}, log


def study(seeds: int, workers: int, plot: str | None, profiles: tuple[str, ...] = STUDY_PROFILES) -> int:
    """The consistency study (module docstring); prints one table row per scenario and profile."""
    import concurrent.futures as cf
    import multiprocessing as mp

    from companion.estimation.evaluate import ensemble_consistency

    t0 = time.process_time()
    jobs = [(i, 101 + k, profiles) for i in range(len(STUDY)) for k in range(seeds)]
    runs: dict[tuple[int, str], list] = {}
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        for i, res, log in ex.map(_study_job, jobs):
            for p, r in res.items():
                runs.setdefault((i, p), []).append((r, log))
    print(f"consistency study: {seeds} seeds (101…{100 + seeds}) per scenario, evaluated from {STUDY_T_START_S:.0f} s;"
          f" position NEES averaged over the runs, its 95 % band chi2(3N)/N; errors and sigma in mm (x y z)")
    print(f"{'scenario / profile':<26}{'N':>4}{'ANEES':>7} {'band':<14}{'in band':>7}")
    table = {}
    for i, (name, _, _) in enumerate(STUDY):
        for p in profiles:
            c = ensemble_consistency(runs[(i, p)], t_start_s=STUDY_T_START_S)
            table[(name, p)] = c
            print(c.row(f"{name[:14]:<14} / {p}"))
    print(f"(parent CPU {time.process_time() - t0:.0f} s; the flights and replays ran in {workers} worker(s))")
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(len(STUDY), 1, figsize=(9, 2.6 * len(STUDY)), sharex=True)
        for i, (name, _, _) in enumerate(STUDY):
            ax = axes[i]
            for p in profiles:
                t, avg = _run_averaged_nees(runs[(i, p)])
                ax.semilogy(t, avg, label=p, lw=0.8)
            lo, hi = table[(name, profiles[0])].band
            ax.axhspan(lo, hi, color="g", alpha=0.15, label="95 % band")
            ax.set_title(name, fontsize=9)
            ax.set_ylabel("avg NEES (pos)")
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("t, s")
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
        print(f"plot: {plot}")
    return 0


def _bias_job(job: tuple[int, str]):
    """Fly the calibration flight with seeded random biases, replay with and without the bias states."""
    seed, profile = job
    from companion.estimation.evaluate import evaluate
    from companion.estimation.params import ekf_profile
    from companion.estimation.replay import config_for_log, replay
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    truth = np.random.default_rng(seed).uniform(-0.15, 0.15, 5).round(4)
    log = fly(load_scenario("anchor_bias_calibration", {"seed": seed, "uwb": {"anchor_bias_m": truth.tolist()}}))
    out = {}
    for on in (False, True):
        p = ekf_profile(profile, anchor_bias=on, anchor_bias_ground_z_m=0.0 if on else float("nan"))
        r = replay(log, config_for_log(log, EstimatorConfig(ekf=p)))
        ev = evaluate(r, log, t_start_s=35.0)
        err = float(np.max(np.abs(r.bias_m[-1] - truth))) if on else float("nan")
        out[on] = (np.array(ev.pos.mean), np.array(ev.pos.rms), err)
    return seed, out


def bias_study(seeds: int, workers: int, profile: str) -> int:
    """The calibration flight (sitl/scenarios/anchor_bias_calibration.toml) over seeds 201…, random per-anchor biases
    uniform in [-0.15, 0.15] m: hover mean error and RMS from 35 s without / with the bias states, and the largest
    bias error at 60 s (docs/estimation.md §4b)."""
    import concurrent.futures as cf
    import multiprocessing as mp

    t0 = time.process_time()
    print(f"anchor-bias study: calibration flight, seeds 201…{200 + seeds}, profile {profile!r}; mm, x y z")
    print(f"{'seed':<6}{'mean, bias-free':>24}{'mean, bias states':>24}{'RMS, bias states':>24}{'max |b err|':>12}")
    worst = 0.0
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        for seed, out in ex.map(_bias_job, [(201 + k, profile) for k in range(seeds)]):
            (m0, _, _), (m1, r1, e1) = out[False], out[True]
            worst = max(worst, e1)
            f = "{:>7.1f}{:>7.1f}{:>7.1f}   ".format
            print(f"{seed:<6}{f(*(m0 * 1e3)):>24}{f(*(m1 * 1e3)):>24}{f(*(r1 * 1e3)):>24}{e1 * 1e3:>12.1f}")
    print(f"largest bias error {worst * 1e3:.1f} mm (parent CPU {time.process_time() - t0:.0f} s)")
    return 0


def _run_averaged_nees(runs: list) -> tuple[np.ndarray, np.ndarray]:
    from companion.estimation.evaluate import truth_at

    vals, t_ref = [], None
    for r, log in runs:
        sel = r.t_us * 1e-6 >= STUDY_T_START_S
        e = truth_at(log, r.t_us[sel])[0] - r.x[sel, 0:3]
        P = r.P[sel, 0:3, 0:3]
        vals.append(np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0]))
        t_ref = r.t_us[sel] * 1e-6 if t_ref is None or t_ref.size > sel.sum() else t_ref
    n = min(v.size for v in vals)
    return t_ref[:n], np.mean([v[:n] for v in vals], axis=0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=100_000, help="calls per fast-core figure (default 10^5)")
    ap.add_argument("--dense-calls", type=int, default=None,
                    help="calls per dense-baseline figure (default: calls / 10, at least 2000)")
    ap.add_argument("--runtime-seconds", type=float, default=30.0,
                    help="simulated seconds of the runtime-tick measurement (default 30)")
    ap.add_argument("--ukfa", action="store_true", help="also time the UKFA (slow)")
    ap.add_argument("--study", action="store_true", help="run the NEES/RMS/sigma consistency study instead")
    ap.add_argument("--seeds", type=int, default=10, help="study: seeds per scenario (default 10)")
    ap.add_argument("--workers", type=int, default=2, help="study: worker processes (default 2)")
    ap.add_argument("--profiles", default=",".join(STUDY_PROFILES),
                    help="study: comma-separated estimator profiles to replay (default thesis,reported)")
    ap.add_argument("--plot", default=None, help="study: also save the run-averaged NEES plot to this PNG")
    ap.add_argument("--bias-study", action="store_true",
                    help="run the anchor-bias calibration-flight study (--seeds, --workers, first of --profiles)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="also measure this checkout (e.g. a git worktree of an earlier commit) in a subprocess")
    ap.add_argument("--parity", action="store_true",
                    help="with --baseline: replay a simulated hover with both and print the largest differences")
    ap.add_argument("--cold", action="store_true", help="clear numba's cache of the kernels before the first call")
    args = ap.parse_args(argv)
    if args.bias_study:
        if args.seeds < 1 or args.workers < 1:
            ap.error("--seeds and --workers must be >= 1")
        return bias_study(args.seeds, args.workers, args.profiles.split(",")[0] or "reported")
    if args.study:
        if args.seeds < 1 or args.workers < 1:
            ap.error("--seeds and --workers must be >= 1")
        return study(args.seeds, args.workers, args.plot, tuple(p for p in args.profiles.split(",") if p))
    dense_calls = args.dense_calls or max(2000, args.calls // 10)

    import companion.estimation._kernels as kernels

    print(f"estimation benchmark — Python {platform.python_version()}, numpy {np.__version__}, "
          f"kernels: {kernels.ensure_compiled()}, {platform.machine()}; "
          f"median of {args.calls} calls (dense baseline: {dense_calls})")
    imp, first = first_call_cost(args.cold)
    _, warm = first_call_cost(False)
    print(f"fresh process, CPU s: import of the estimation core {imp:.2f}; first kernel call (numba import + "
          f"{'compile, cache cleared' if args.cold else 'cache load'}) {first:.2f}; again (cache load) {warm:.2f}")
    r = bench_core(args.calls, dense_calls)
    base = None
    if args.baseline is not None:
        base = bench_baseline(args.baseline.resolve(), args.calls, dense_calls, args.runtime_seconds)
        # the dense reference is unchanged, so both runs' dense figures measure the machine: their ratio scales
        # the baseline's µs to this run's load
    print(f"{'':<6}{'operation':<26}{'fast µs':>10}{'dense µs':>10}{'ratio':>8}{'target':>10}"
          + ("   baseline fast µs (its dense µs) → ours faster by" if base else ""))

    def _base_col(key: str, dense_key: str | None) -> str:
        if base is None or key not in base:
            return ""
        dense_txt = f" ({base[dense_key]:.1f})" if dense_key and dense_key in base else ""
        return f"   {base[key]:>8.1f}{dense_txt} → {base[key] / r[key]:.1f}×"

    for mode in "AB":
        for op, target in (("predict+accel", 30.0), ("range", 15.0)):
            f, d = r[f"{mode} {op} fast"], r[f"{mode} {op} dense"]
            ok = "ok" if f <= target else "MISSED"
            print(f"{mode:<6}{op:<26}{f:>10.1f}{d:>10.1f}{d / f:>7.1f}×{target:>7.0f} µs {ok}"
                  + _base_col(f"{mode} {op} fast", f"{mode} {op} dense"))
        print(f"{mode:<6}{'(predict alone)':<26}{r[f'{mode} predict fast']:>10.1f}"
              + (f"{'':>28}" + _base_col(f"{mode} predict fast", None) if base else ""))
    # B* runs mode B's dense reference again (the dense core has no measurement_reset_cov switch)
    for op, target in (("predict+accel", 30.0), ("range", 15.0)):
        f, d = r[f"B* {op} fast"], r[f"B {op} dense"]
        print(f"{'B*':<6}{op:<26}{f:>10.1f}{d:>10.1f}{d / f:>7.1f}×{target:>7.0f} µs "
              f"{'ok' if f <= target else 'MISSED'}" + _base_col(f"B* {op} fast", None))
    print("      (B* = mode B with measurement_reset_cov=False, against mode B's dense reference)")
    full, core = bench_runtime(args.runtime_seconds)
    tail = (f"; baseline {base['runtime full']:.1f} µs → {base['runtime full'] / full:.2f}×" if base else "")
    print(f"runtime tick (Ekf.push_imu incl. ranges at 200 Hz, phase, supervision): {full:.1f} µs mean "
          f"→ {1e6 / full:.0f} Hz sustained on one core{tail}")
    tail = (f"; baseline {base['runtime core']:.1f} µs → {base['runtime core'] / core:.2f}×" if base else "")
    print(f"core only (predict + accelerometer + 1/5 range, mode B):            {core:.1f} µs mean "
          f"→ {1e6 / core:.0f} Hz{tail}")
    blk = bench_block(min(args.runtime_seconds, 20.0), (1, 2, 8, 32))
    dense_tick = r["B predict+accel dense"]
    print("block path (per IMU sample, CPU µs, ranges 200 Hz, ESC 100 Hz; push_imu_block vs push_esc + push_imu; "
          f"dense numpy predict+accel {dense_tick:.1f} µs):")
    for name in ("python", "c"):
        if f"{name} push_imu" not in blk:
            continue
        ref = blk[f"{name} push_imu"]
        cols = "; ".join(f"block {b}: {blk[f'{name} block {b}']:.1f} µs ({ref / blk[f'{name} block {b}']:.2f}× "
                         f"push_imu, {dense_tick / blk[f'{name} block {b}']:.1f}× dense"
                         f"{'' if blk[f'{name} block {b} same'] else ', STATE DIFFERS'})"
                         for b in (1, 2, 8, 32))
        print(f"   {name:<7} push_imu {ref:.1f} µs; {cols}")
    if args.parity and args.baseline is not None:
        parity(args.baseline.resolve())
    if args.ukfa:
        tu, ru = bench_ukfa(max(200, args.calls // 100))
        print(f"UKFA: predict+accel {tu:.0f} µs ({tu / r['B predict+accel fast']:.0f}× the EKF), "
              f"range {ru:.0f} µs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
