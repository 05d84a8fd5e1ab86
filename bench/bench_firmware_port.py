"""Benchmark of the C port against the Python reference, measured in the same run.

Host calls per second of the predict (+ accelerometer update) and of the range update:

* C native — the budget harness (firmware_port/tests/budget_harness.c) built with the host library's flags,
  timed inside C (a deterministic synthetic hover, P at its hover level);
* C through ctypes — `ekf_predict`/`ekf_update_accel`/`ekf_update_range` called on a prepared ekf_core_t,
  and the full runtime tick `CEkf.push_imu`;
* Python — `companion.estimation.ekf.predict` + `mm_accel.update_accel`, `mm_uwb.update_range`, and the
  runtime tick `Ekf.push_imu`, on the same kind of state.

Then the deterministic figures of the budget check: callgrind instructions per call and the Cortex-M4F
section sizes, stack and CPU-load estimate; and (``--replay``) the wall time of replaying a 20 s SITL hover.

    .venv/bin/python bench/bench_firmware_port.py [--replay] [--repeat 5]
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.estimation import Ekf, EstimatorConfig, mm_accel, mm_uwb  # noqa: E402
from companion.estimation import ekf as py_ekf  # noqa: E402
from companion.estimation.init import initial_state  # noqa: E402
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EkfParams, InitParams  # noqa: E402
from companion.estimation.state import ImuSample, rotor_input  # noqa: E402
from firmware_port import backend as C  # noqa: E402
from firmware_port import budget as B  # noqa: E402
from firmware_port import sources as S  # noqa: E402

HOVER_W = float(np.sqrt(0.56 * 9.81 / (4 * 6.41e-6)))
ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)


def best_of(fn, n: int, repeat: int) -> float:
    """Median over `repeat` runs of the seconds per call of fn() called n times."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times)


def native(repeat: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "harness"
        subprocess.run(
            [
                "cc",
                *S.HOST_FLAGS,
                f"-I{S.ROOT / S.INCLUDE_DIR}",
                *[str(S.ROOT / s) for s in S.CORE_SOURCES],
                str(B.HARNESS),
                "-o",
                str(exe),
            ],
            check=True,
        )
        runs: dict[str, list[float]] = {}
        for _ in range(repeat):
            out = subprocess.run(
                [str(exe), "time", "20000", "B"], capture_output=True, text=True, check=True
            ).stdout
            for line in out.splitlines():
                k, v = line.split()
                runs.setdefault(k, []).append(float(v) * 1e-9)
        return {k: statistics.median(v) for k, v in runs.items()}


def hover_state(params: EkfParams):
    st = initial_state(
        [0.1, -0.2, 1.5],
        np.eye(3) * 0.0025,
        [1.0, 0, 0, 0],
        init=InitParams(),
        params=params,
        tilt_std_rad=0.02,
        vel_std_m_s=0.1,
    )
    rot = rotor_input([HOVER_W] * 4, 6.41e-6)
    rng = np.random.default_rng(1)
    for _ in range(2000):  # warm up to the hover covariance
        imu = ImuSample(rng.normal(0, 0.1, 3), rng.normal(0, 3, 3) + [0, 0, rot.thrust_N / 0.56])
        st = py_ekf.predict(st, imu, rot, 1e-3, params)
        st, _ = mm_accel.update_accel(st, imu, rot, 1e-3, params)
    return st, rot


def python_core(params: EkfParams, repeat: int) -> dict[str, float]:
    st0, rot = hover_state(params)
    imu = ImuSample(np.array([0.01, -0.02, 0.03]), np.array([0.1, -0.2, rot.thrust_N / 0.56]))
    anchor = tuple(ANCHORS[0])
    rng_m = float(np.linalg.norm(st0.x[0:3] - ANCHORS[0]) + 0.01)

    def pa(n):
        st = st0
        for _ in range(n):
            st = py_ekf.predict(st, imu, rot, 1e-3, params)
            st, _ = mm_accel.update_accel(st, imu, rot, 1e-3, params)

    def rg(n):
        for _ in range(n):
            mm_uwb.update_range(st0, rng_m, anchor, params, delay_s=5e-4)

    return {"predict_accel": best_of(pa, 2000, repeat), "range": best_of(rg, 4000, repeat)}


def ctypes_core(params: EkfParams, repeat: int) -> dict[str, float]:
    st0, rot = hover_state(params)
    lib = C.library()
    core = C._core_of(st0)  # noqa: SLF001 - benchmark internals
    pc = C.params_struct(params)
    rc = C.RotorInputC(rot.thrust_N, rot.speed_sum_rad_s)
    g, a = (ctypes.c_float * 3)(0.01, -0.02, 0.03), (ctypes.c_float * 3)(0.1, -0.2, rot.thrust_N / 0.56)
    inn3, inn = (C.InnovationC * 3)(), C.InnovationC()
    anchor = (ctypes.c_float * 3)(*ANCHORS[0])
    rng_m = float(np.linalg.norm(st0.x[0:3] - ANCHORS[0]) + 0.01)
    cp, pp, rp = ctypes.byref(core), ctypes.byref(pc), ctypes.byref(rc)
    predict, accel, update_range = lib.ekf_predict, lib.ekf_update_accel, lib.ekf_update_range

    def pa(n):
        for _ in range(n):
            predict(cp, g, rp, 1e-3, pp, 0)
            accel(cp, a, rp, 1e-3, pp, 0, inn3)

    def rg(n):
        for _ in range(n):
            update_range(cp, rng_m, anchor, pp, 5e-4, params.uwb_var_m2, -1, ctypes.byref(inn))  # 9-state model

    return {"predict_accel": best_of(pa, 20000, repeat), "range": best_of(rg, 20000, repeat)}


def runtime_tick(cls, repeat: int) -> float:
    """Seconds per `push_imu` tick in flight, with the ESC push and a range every fifth tick."""
    est = cls(EstimatorConfig())
    pos = np.array([0.2, -0.1, 0.05])
    dist = np.linalg.norm(ANCHORS - pos, axis=1)
    t = 1000
    for k in range(260):
        est.push_range(t - 100, k % 5, float(dist[k % 5]))
        est.push_imu(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
        t += 1000
    rng = np.random.default_rng(2)
    gyro = rng.normal(0, 0.05, (60000, 3)).tolist()
    acc = (rng.normal(0, 3, (60000, 3)) + [0, 0, 9.9]).tolist()
    w = [HOVER_W * 1.01] * 4
    state = {"k": 0, "t": t}

    def ticks(n):
        k, t = state["k"], state["t"]
        for _ in range(n):
            est.push_esc(t - 50, w)
            if k % 5 == 0:
                est.push_range(t - 300, (k // 5) % 5, float(dist[(k // 5) % 5]))
            est.push_imu(t, gyro[k % 60000], acc[k % 60000])
            k += 1
            t += 1000
        state["k"], state["t"] = k, t

    return best_of(ticks, 2000, repeat)


def replay_times() -> tuple[float, float]:
    from companion.estimation.replay import replay
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    log = fly(load_scenario("hover", {"duration_s": 20.0}))
    t0 = time.perf_counter()
    replay(log)
    t_py = time.perf_counter() - t0
    t0 = time.perf_counter()
    C.replay(log)
    return t_py, time.perf_counter() - t0


def failsafe(repeat: int) -> dict[str, float]:
    """Seconds per 800 Hz failsafe tick (propagate + supervisor step + emergency command) and per 21-step
    delay-compensated update: C native (fs_budget_harness), C through ctypes (fs_backend), Python."""
    from companion.failsafe import supervisor as fsup
    from companion.failsafe.emergency_controller import emergency_command
    from companion.failsafe.lateral_estimator import LateralEstimator, OffboardUpdate
    from companion.failsafe.params import EmergencyParams, LateralEstimatorParams, SupervisorParams
    from firmware_port import fs_backend as F

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        exe = B.build_fs_harness(Path(tmp) / "fs_harness")
        runs: dict[str, list[float]] = {}
        for _ in range(repeat):
            res = subprocess.run([str(exe), "time", "16000"], capture_output=True, text=True, check=True)
            for line in res.stdout.split("\n"):
                if line.strip():
                    name, ns = line.split()
                    runs.setdefault(name, []).append(float(ns) * 1e-9)
        out["native_tick"] = statistics.median(runs["bench_fs_tick"])
        out["native_update"] = statistics.median(runs["bench_fs_update"])
    lp, ep, sp = LateralEstimatorParams(), EmergencyParams(), SupervisorParams()
    rng = np.random.default_rng(0)
    gyro, acc = rng.normal(0, 0.3, (2000, 3)), rng.normal(0, 3, (2000, 2))
    upd = OffboardUpdate(0.5, -0.3, 0.05, -0.02, 0.0, 1.5)
    for label, est_cls, step, cmd in (("py", LateralEstimator, fsup.step, emergency_command),
                                      ("ctypes", F.LateralEstimatorC, F.step, F.emergency_command)):
        est = est_cls(lp)
        state = [fsup.initial_state()]

        def tick(n: int, est=est, state=state, step=step, cmd=cmd) -> None:
            for k in range(n):
                e = est.propagate(gyro[k % 2000], acc[k % 2000], 9.81)
                inp = fsup.SupervisorInputs(False, 0.0, 0.0, 0.0, e.roll_rad, e.pitch_rad, e.speed_m_s, 1.5)
                state[0], _ = step(state[0], inp, k * lp.dt_s, sp)
                cmd(e, ep, descend=state[0].mode is fsup.Mode.CRASH_LANDING)

        out[f"{label}_tick"] = best_of(tick, 2000, repeat)
        out[f"{label}_update"] = best_of(lambda n, est=est: [est.apply_update(upd) for _ in range(n)], 500, repeat)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--replay", action="store_true", help="also time a 20 s SITL hover replay")
    args = ap.parse_args()
    params = EkfParams()
    nat = native(args.repeat)
    ct = ctypes_core(params, args.repeat)
    py = python_core(params, args.repeat)
    tick_c, tick_py = runtime_tick(C.CEkf, args.repeat), runtime_tick(Ekf, args.repeat)
    print(f"Host calls per second (mode B, median of {args.repeat} runs; this machine is shared, ±10 %)")
    head = ("operation", "C native", "C ctypes", "Python", "C nat/Py", "ctypes/Py")
    print(f"{head[0]:<36} {head[1]:>12} {head[2]:>12} {head[3]:>12} {head[4]:>9} {head[5]:>9}")
    for key, label in (("predict_accel", "predict + accelerometer update"), ("range", "range update")):
        print(
            f"{label:<36} {1 / nat[key]:>12,.0f} {1 / ct[key]:>12,.0f} {1 / py[key]:>12,.0f} "
            f"{py[key] / nat[key]:>8.0f}× {py[key] / ct[key]:>8.1f}×"
        )
    print(
        f"{'runtime tick (push_imu, 200 Hz UWB)':<36} {1 / nat['tick']:>12,.0f} {1 / tick_c:>12,.0f} "
        f"{1 / tick_py:>12,.0f} {tick_py / nat['tick']:>8.0f}× {tick_py / tick_c:>8.1f}×"
    )
    print(
        f"  (µs per call: C native {nat['predict_accel'] * 1e6:.2f} / {nat['range'] * 1e6:.2f} / "
        f"{nat['tick'] * 1e6:.2f}; Python {py['predict_accel'] * 1e6:.1f} / {py['range'] * 1e6:.1f} / "
        f"{tick_py * 1e6:.1f})"
    )
    fs = failsafe(args.repeat)
    for key, label in (("tick", "[P4] failsafe tick (800 Hz)"), ("update", "[P4] delayed update (N = 21)")):
        nat_s, ct_s, py_s = fs[f"native_{key}"], fs[f"ctypes_{key}"], fs[f"py_{key}"]
        print(f"{label:<36} {1 / nat_s:>12,.0f} {1 / ct_s:>12,.0f} {1 / py_s:>12,.0f} "
              f"{py_s / nat_s:>8.0f}× {py_s / ct_s:>8.1f}×")
    if args.replay:
        t_py, t_c = replay_times()
        print(f"replay of a 20 s SITL hover: Python {t_py:.2f} s, C backend {t_c:.2f} s ({t_py / t_c:.1f}×)")
    print()
    try:
        report = B.check(B.measure(), B.load_budget())
    except B.ToolMissing as exc:
        print(f"budget figures unavailable: {exc}")
        return 0
    print("Deterministic figures (python -m firmware_port.budget):")
    print("\n".join(report.lines))
    big = sorted(report.measurement.function_sizes.items(), key=lambda kv: -kv[1])[:8]
    print("largest functions (Cortex-M4F, bytes): " + ", ".join(f"{k} {v}" for k, v in big))
    return 0


if __name__ == "__main__":
    sys.exit(main())
