"""Benchmark of the failsafe cores (companion/failsafe).

Prints, each against a baseline measured in the same run:

1. the P4 failsafe loop cost per tick in Python (supervisor.step + LateralEstimator.propagate +
emergency_command
   + the rate-loop model), against a straightforward inline-float implementation of the same equations;
2. the P3 relaxed-hover tick (spin-up schedule + LQR + motor mapping) for a single failure, against the same
   controller flying the nominal (no-failure) case;
3. the propeller-loss detector cost per IMU sample; the GLR detector's (the runtime's default: its per-sample path
   compiled, ``companion/failsafe/_glr_kernels.py``) per sample in flight, against the per-sample numpy
   implementation it replaced (``tests/companion/failsafe/glr_reference.py``), on the same recorded inputs (a hover
   on the truth plant at the P6 IMU noise), the largest difference of their statistics, and the kernels' load time;
4. the propeller-loss detection latency distribution over seeded runs (hover at 2 m, a random propeller
removed at
   a random instant, gyro/accelerometer noise) and the altitude lost during the recovery (median, worst).

The closed-loop part uses the lead's ``sitl.physics`` when it is importable (``--plant sitl``), otherwise the
small truth model beside the tests (``--plant test``). Run: ``.venv/bin/python bench/bench_failsafe.py
--help``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(
    0, str(ROOT / "tests" / "companion" / "failsafe")
)  # the closed-loop plants live with the tests

from companion.failsafe import (  # noqa: E402
    EmergencyParams,
    LateralEstimator,
    LateralEstimatorParams,
    OffboardUpdate,
    PositionReference,
    PropellerLossDetector,
    RelaxedHoverMemory,
    RelaxedHoverParams,
    SupervisorInputs,
    SupervisorParams,
    VehicleState,
    emergency_command,
    failure_table,
    hummingbird,
    initial_state,
    rate_loop_accel,
    relaxed_hover_step,
    relaxed_hover_tick,
    supervisor_step,
)

G = 9.81


def _time_per_call(fn, n: int) -> float:  # noqa: ANN001
    """Best of 3 of the mean time per call, µs."""
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def bench_p4_loop(n: int) -> tuple[float, float]:
    """(structured µs/tick, inline-float baseline µs/tick)."""
    lp, ep, sp = LateralEstimatorParams(), EmergencyParams(), SupervisorParams()
    est = LateralEstimator(lp)
    est.reset(OffboardUpdate(1.0, 0.0, 0.0, 0.0, 0.0, 2.0))
    state = {"sup": initial_state(0.0), "k": 0}
    gyro = np.array([0.001, -0.002, 0.0])

    def structured() -> None:
        k = state["k"] = state["k"] + 1
        now = 10.0 + k * lp.dt_s
        e = est.estimate
        inputs = SupervisorInputs(
            positioning_ok=False,
            last_ground_command_s=now,
            last_update_s=10.0,
            last_data_s=now,
            roll_rad=e.roll_rad,
            pitch_rad=e.pitch_rad,
            speed_m_s=e.speed_m_s,
            height_m=e.height_m,
        )
        state["sup"], _act = supervisor_step(state["sup"], inputs, 10.0 + (k % 1000) * lp.dt_s, sp)
        cmd = emergency_command(e, ep)
        model = rate_loop_accel(
            np.array(cmd.body_rate_rad_s[:2]), np.array([e.roll_rate_rad_s, e.pitch_rate_rad_s]), ep.k_q_1_s
        )
        est.propagate(gyro, model, cmd.collective_m_s2)

    # Baseline: the same equations for one axis pair in plain floats, no dataclasses, no supervisor table.
    b = {"p": 0.0, "q": 0.0, "phi": 0.0, "th": 0.0, "vx": 1.0, "vy": 0.0, "t_entry": 10.0}
    dt, lam, kq, z, wn, lim = (
        lp.dt_s,
        lp.filter_lambda,
        ep.k_q_1_s,
        ep.zeta,
        ep.omega_n_rad_s,
        ep.angle_limit_rad,
    )

    def inline() -> None:
        now = b["t_entry"] + 0.5
        _in_hover = now - b["t_entry"] < 2.0  # the timed state
        th_des = max(-lim, min(lim, -wn * b["vx"] / (2 * z * G)))
        ph_des = max(-lim, min(lim, wn * b["vy"] / (2 * z * G)))
        qc = -2 * z * wn * (b["th"] - th_des)
        pc = -2 * z * wn * (b["phi"] - ph_des)
        c = G / (math.cos(b["th"]) * math.cos(b["phi"]))
        th, ph = b["th"], b["phi"]
        b["th"] += b["q"] * dt
        b["phi"] += b["p"] * dt
        b["vx"] += c * math.sin(th) * math.cos(ph) * dt
        b["vy"] -= c * math.sin(ph) * dt
        b["q"] = lam * (b["q"] + dt * kq * (qc - b["q"])) + (1 - lam) * (-0.002)
        b["p"] = lam * (b["p"] + dt * kq * (pc - b["p"])) + (1 - lam) * 0.001

    return _time_per_call(structured, n), _time_per_call(inline, n)


def bench_relaxed_hover(n: int) -> tuple[float, float, float]:
    """(single-failure tick µs, nominal-case tick µs, detector µs per IMU sample)."""
    table = failure_table()
    params = RelaxedHoverParams()
    single = table[frozenset({3})]
    nominal = table[frozenset()]
    sol = single.solution
    state = VehicleState(np.array([0.1, 0.0, 2.0]), np.zeros(3), sol.initial_attitude, sol.body_rate_rad_s)
    ref = PositionReference(np.array([0.0, 0.0, 2.0]))
    mem = {"m": RelaxedHoverMemory()}

    def tick() -> None:
        mem["m"], _ = relaxed_hover_tick(table, frozenset({3}), mem["m"], state, ref, params, 0.002)

    nom_state = VehicleState(np.array([0.1, 0.0, 2.0]), np.zeros(3), np.eye(3), np.zeros(3))

    def nominal_tick() -> None:
        relaxed_hover_step(nominal, RelaxedHoverMemory(), nom_state, ref, params, 0.002)

    det = PropellerLossDetector(hummingbird())
    cmd = nominal.solution.rotor_speed_rad_s
    det.reset_motor_model(cmd)
    accel = np.array([0.0, 0.0, G])

    def detect() -> None:
        det.step(np.zeros(3), accel, cmd, 0.001, esc_speed_rad_s=np.abs(cmd))

    return _time_per_call(tick, n), _time_per_call(nominal_tick, n), _time_per_call(detect, n)


def bench_glr(seconds: float) -> dict[str, float]:
    """CPU µs per in-flight IMU sample of the GLR detector (``advance``, the runtime's call; ``step``, with its
    output record) and of the reference implementation, best of 3, on the inputs of a ``seconds`` hover on the
    truth plant at the P6 IMU noise; and max |ΔΛ|/Λ between the two."""
    from failsafe_truth_model import fly_propeller_loss
    from glr_reference import ReferenceGlrDetector
    from test_failsafe_propeller_loss import hover_plant

    from companion.failsafe import _glr_kernels
    from companion.failsafe.params import GlrDetectorParams
    from companion.failsafe.propeller_loss import GlrPropellerLossDetector

    t_load = time.process_time()
    backend = _glr_kernels.ensure_compiled()  # numba's cache load (or the first compile) in this process
    t_load = time.process_time() - t_load
    quad = hummingbird()
    params = GlrDetectorParams(rearm_s=0.3)
    samples: list[tuple] = []

    class Recorder(GlrPropellerLossDetector):
        def step(self, gyro, accel, cmd, dt, esc_speed_rad_s=None, airborne=True):  # noqa: ANN001, ANN201
            samples.append((np.array(gyro), np.array(accel), np.array(cmd), dt,
                            None if esc_speed_rad_s is None else np.array(esc_speed_rad_s), airborne))
            return super().step(gyro, accel, cmd, dt, esc_speed_rad_s=esc_speed_rad_s, airborne=airborne)

    fly_propeller_loss(hover_plant(), frozenset(), t_fail_s=1e9, duration_s=seconds,
                       gyro_sigma_rad_s=np.array([0.1, 0.1, 0.5]), accel_sigma_m_s2=np.array([3.0, 3.0, 9.0]),
                       rng=np.random.default_rng(1), detector=Recorder(quad, params))
    w0 = failure_table()[frozenset()].solution.rotor_speed_rad_s
    pt = time.process_time
    lists = [(g.tolist(), a.tolist(), c.tolist(), dt, None if e is None else e.tolist(), air)
             for g, a, c, dt, e, air in samples]

    def run(kind: str) -> tuple[float, list[float]]:
        det = (ReferenceGlrDetector if kind == "reference" else GlrPropellerLossDetector)(quad, params)
        det.reset_motor_model(w0)
        lam: list[float] = []
        t0 = pt()
        if kind == "advance":
            for g, a, c, dt, e, air in lists:
                lam.append(det.advance(g[0], g[1], g[2], a[2], c, dt, e, air, (a[0], a[1]))[3])
        else:
            for g, a, c, dt, e, air in samples:
                lam.append(det.step(g, a, c, dt, esc_speed_rad_s=e, airborne=air).statistic)
        return (pt() - t0) / len(samples) * 1e6, lam

    out: dict[str, float] = {}
    lams: dict[str, list[float]] = {}
    for kind in ("reference", "step", "advance") * 3:
        us, lams[kind] = run(kind)
        out[kind] = min(out.get(kind, math.inf), us)
    ref, new = np.array(lams["reference"]), np.array(lams["advance"])
    pos = ref > 0
    out["max_rel_diff"] = float(np.max(np.abs(new - ref)[pos] / ref[pos], initial=0.0))
    out["samples"] = float(len(samples))
    out["backend"], out["load_s"] = backend, t_load  # type: ignore[assignment]
    return out


def bench_detection(runs: int, plant_kind: str, duration_s: float, seed: int) -> dict[str, list[float]]:
    """Seeded propeller-loss runs: latency (ms), altitude lost (m), ground contacts."""
    from failsafe_truth_model import fly_propeller_loss, make_plant

    sol = failure_table()[frozenset()].solution
    rng = np.random.default_rng(seed)
    latencies, drops, contacts = [], [], 0
    for k in range(runs):
        run_rng = np.random.default_rng(rng.integers(2**63))
        prop = int(run_rng.integers(4))
        t_fail = 0.5 + float(run_rng.uniform(0.0, 0.01))  # a random phase against the 1 kHz IMU ticks
        plant = make_plant(
            plant_kind,
            hummingbird(),
            np.array([0.0, 0.0, 2.0]),
            np.eye(3),
            np.zeros(3),
            sol.rotor_speed_rad_s,
        )
        if plant_kind == "test":
            plant.model.dt = 5e-4
        log = fly_propeller_loss(
            plant,
            frozenset({prop}),
            t_fail_s=t_fail,
            duration_s=duration_s,
            gyro_sigma_rad_s=0.01,
            accel_sigma_m_s2=0.05,
            rng=run_rng,
        )
        if log.detect_time_s is None or log.detected != frozenset({prop}):
            latencies.append(math.inf)
        else:
            latencies.append(1e3 * (log.detect_time_s - t_fail))
        drops.append(2.0 - float(log.position_m[:, 2].min()))
        contacts += int(log.ground_contact)
        print(f"\r  run {k + 1}/{runs}", end="", flush=True)
    print()
    return {"latency_ms": latencies, "altitude_lost_m": drops, "contacts": [float(contacts)]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ticks", type=int, default=5000, help="calls per timing measurement (default 5000)")
    parser.add_argument(
        "--runs", type=int, default=50, help="seeded propeller-loss runs (default 50; 0 to skip)"
    )
    parser.add_argument("--duration", type=float, default=4.0, help="simulated seconds per run (default 4)")
    parser.add_argument(
        "--plant",
        choices=("auto", "sitl", "test"),
        default="auto",
        help="closed-loop plant: sitl.physics, the test truth model, or sitl if importable",
    )
    parser.add_argument("--seed", type=int, default=6, help="seed of the run generator (default 6)")
    parser.add_argument("--glr-s", type=float, default=2.0,
                        help="hover seconds replayed into the GLR detector and its reference (default 2; 0 skips)")
    args = parser.parse_args(argv)

    print("failsafe loop cost per tick (Python, best of 3)")
    p4, p4_base = bench_p4_loop(args.ticks)
    print(f"  P4 loop (supervisor + lateral estimator + emergency controller): {p4:8.1f} us/tick")
    print(
        f"  baseline, same equations inline in floats:                      {p4_base:8.1f} us/tick"
        f"   ratio {p4 / p4_base:5.1f}x"
    )
    print(f"  -> {1e6 / p4:,.0f} ticks/s possible; 800 Hz uses {100 * 800 * p4 / 1e6:.1f} % of one core")
    rh, rh_nom, det = bench_relaxed_hover(args.ticks)
    print(f"  P3 relaxed-hover tick, single failure (schedule + LQR + mapping): {rh:8.1f} us/tick")
    print(
        f"  baseline, the same controller on the nominal case:                {rh_nom:8.1f} us/tick"
        f"   ratio {rh / rh_nom:5.2f}x"
    )
    print(f"  -> 500 Hz uses {100 * 500 * rh / 1e6:.1f} % of one core")
    print(
        f"  propeller-loss detector per IMU sample (ESC + IMU residuals):   {det:8.1f} us"
        f"   (1 kHz: {100 * 1000 * det / 1e6:.1f} % of one core)"
    )

    if args.glr_s > 0:
        g = bench_glr(args.glr_s)
        print(f"\nGLR propeller-loss detector (the runtime's default, every IMU sample), P6 IMU noise, in flight, "
              f"{g['samples']:.0f} samples, CPU µs per sample, best of 3")
        print(f"  reference: per-sample numpy (the implementation before the running sums): {g['reference']:7.1f} us")
        print(f"  step (PropellerLossOutput per sample):                                    {g['step']:7.1f} us"
              f"   ratio {g['reference'] / g['step']:5.2f}x")
        print(f"  advance (the runtime's call on floats):                                   {g['advance']:7.1f} us"
              f"   ratio {g['reference'] / g['advance']:5.2f}x   (1 kHz: {0.1 * g['advance']:.1f} % of one core)")
        print(f"  statistic: max relative difference to the reference {g['max_rel_diff']:.1e}")
        print(f"  kernels: {g['backend']}, compiled or loaded from numba's cache in {g['load_s']:.2f} CPU s "
              "(once per process, at the first detector's construction)")

    if args.runs > 0:
        kind = args.plant
        if kind == "auto":
            try:
                import sitl.physics  # noqa: F401

                kind = "sitl"
            except ImportError:
                kind = "test"
        print(
            f"\npropeller-loss detection over {args.runs} seeded runs (plant: {kind}, hover at 2 m, "
            f"gyro 0.01 rad/s, accel 0.05 m/s^2 noise, IMU 1 kHz, control 500 Hz)"
        )
        res = bench_detection(args.runs, kind, args.duration, args.seed)
        lat = sorted(res["latency_ms"])
        finite = [x for x in lat if math.isfinite(x)]
        print(f"  detected (correct propeller): {len(finite)}/{len(lat)}")
        if finite:
            print(
                f"  latency ms: min {finite[0]:.1f}  median {statistics.median(finite):.1f}  "
                f"p95 {finite[int(0.95 * (len(finite) - 1))]:.1f}  max {finite[-1]:.1f}"
            )
        drops = sorted(res["altitude_lost_m"])
        print(
            f"  altitude lost during recovery m: median {statistics.median(drops):.3f}  worst {drops[-1]:.3f}"
            f"   ground contacts {int(res['contacts'][0])}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
