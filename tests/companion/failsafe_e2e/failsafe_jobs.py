"""Closed-loop failsafe flights: SITL + companion + `FailsafeTask` in lockstep, in worker processes.

Every job flies the embedded stack once per session (`launcher.embedded.fly_embedded`), injects its fault from
the SITL's physics loop (``on_sitl_step``: the UWB tag cut when the truth crosses x = 0, a propeller removed
at a time, a gyro bias), saves the companion's flight log and returns plain data (picklable). Used by the
tests beside this file and by ``bench/bench_failsafe_e2e.py``.

The [P4] straight-flight plan (`companion.failsafe_runtime.straight_flight`) is not one of the runtime's
patterns: a job flies it by replacing the flight director's plan builder (``companion.runtime.flight.
pattern_legs``) in its own worker process.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ACCEL_M_S2 = 3.0        # peak acceleration of the straight-flight ramp
CRUISE_BEFORE_S = 1.0   # constant v0 for this long before the cut line
HEIGHT_M = 2.0          # flight height of every job
HOVER_CUT_S = 13.0      # v0 = 0: the cut, during the hover at the cut point
P3_FAIL_S = 12.0        # the propeller loss, hovering at 2 m since ~10.9 s
P6_IMU_HOVER = "failsafe_hover_p6_imu"  # the P3 hover at the P6 thesis IMU noise
P6_IMU_HOVER_1M = "failsafe_hover_p6_imu_1m"  # the same at 1 m


@dataclass(frozen=True)
class Job:
    name: str
    kind: str                         # "straight" (P4 corridor, p6) | "hover_p3" (P3 airframe) | a scenario name
    v0_m_s: float = 0.0
    seed: int = 1
    failsafe: bool = True
    rotors: tuple[int, ...] = ()      # 1-based, removed at fail_s
    fail_s: float = P3_FAIL_S
    gyro_bias_rad_s: tuple[float, float, float] | None = None   # injected together with the cut
    uwb_dropout_s: tuple[float, float] | None = None             # (start, duration) of a UWB cut by time
    ground_heartbeats_s: tuple[float, float, float] | None = None  # (start, end, period) of cmd/heartbeat
    max_sim_s: float = 40.0
    fs: dict[str, Any] = field(default_factory=dict)              # FailsafeConfig overrides
    imu: dict[str, Any] = field(default_factory=dict)             # scenario [imu] overrides (bias model)
    record_detector: bool = False     # return the detector's inputs (info["detector_record"]) for offline replay


from companion.failsafe import EmergencyParams  # noqa: E402

BROKEN_EMERGENCY = EmergencyParams(omega_n_rad_s=0.05)

#: the [P4] Sec. 4.11 protocol and the thesis bounds on |v(2 s)|; P3 propeller loss in hover at 2 m
P4_BOUNDS_M_S = {0.0: 0.3, 1.0: 0.6, 2.0: 1.1, 4.0: 2.0}
GYRO_BIAS_RAD_S = 0.05  # about body y (pitch), injected at the cut of a hover
UWB_DROPOUT = (11.5, 1.0)       # ground job: the tag silent from 11.5 s for 1 s (emergency hover, hand-back)
HEARTBEATS = (9.0, 16.0, 0.25)  # ground job: cmd/heartbeat every 0.25 s from 9 s to 16 s, then nothing

#: the [P4] jobs keep the signature-match detector, which switches itself off at the P6 noise (their tests
#: assert it); the GLR false-alarmed in these flights (docs/failsafe.md §3)
P4_FS = {"detector_kind": "residual"}

JOBS = (
    *(Job(f"p4_v{int(v)}", "straight", v, max_sim_s=22.0 if v == 0 else 24.0, fs=P4_FS) for v in P4_BOUNDS_M_S),
    Job("p4_v8", "straight", 8.0, max_sim_s=26.0, fs=P4_FS),
    # the kinetic-energy check's negative: the emergency controller deliberately broken (ω_n 2 -> 0.05 rad/s:
    # it barely brakes), so the vehicle reaches the floor still fast
    Job("p4_v8_broken", "straight", 8.0, max_sim_s=26.0, fs={"emergency": BROKEN_EMERGENCY, **P4_FS}),
    Job("p4_bias", "straight", 0.0, gyro_bias_rad_s=(0.0, GYRO_BIAS_RAD_S, 0.0), max_sim_s=22.0, fs=P4_FS),
    Job("p3_single", "hover_p3", rotors=(4,), seed=1, max_sim_s=38.0),
    # opposing pairs: the signature-match detector (vibration-damped IMU); the GLR tests single losses only
    Job("p3_opposing", "hover_p3", rotors=(2, 4), seed=2, max_sim_s=38.0, fs={"detector_kind": "residual"}),
    Job("p3_off", "hover_p3", rotors=(4,), failsafe=False, max_sim_s=16.0),
    Job("ground", "hover_p3", uwb_dropout_s=UWB_DROPOUT, ground_heartbeats_s=HEARTBEATS, max_sim_s=36.0),
    # the P6 anchor_dropout scenario: anchors 1 and 2 (0-based 0, 1) silent from 40 s for 10 s, 3 of 5 left
    Job("anchors_out", "anchor_dropout", max_sim_s=54.0),
    # the GLR detector at the P6 IMU noise (0.1 / 0.1 / 0.5 rad/s, 3 / 3 / 9 m/s²): a loss at 12 s, held 6 s
    Job("p6imu_single", P6_IMU_HOVER, rotors=(4,), seed=1, max_sim_s=18.5),
)


#: the longer study (``-m slow``, and ``bench/bench_failsafe_e2e.py --p4-seeds``): the thesis protocol over
#: more seeds (its figures are means of 10 runs) and the other failure sets
SLOW_SEEDS = (2, 3, 4, 5, 6)


def p4_seed_jobs(seeds: tuple[int, ...] = SLOW_SEEDS, *, speeds: tuple[float, ...] = (*P4_BOUNDS_M_S, 8.0),
                 imu: dict[str, Any] | None = None, fs: dict[str, Any] | None = None) -> tuple[Job, ...]:
    return tuple(Job(f"p4s_v{int(v)}_s{s}", "straight", v, seed=s, max_sim_s=26.0,
                     imu=dict(imu or {}), fs={**P4_FS, **(fs or {})})
                 for v in speeds for s in seeds)


#: the scenario IMU bias of the P4 study "with gyro bias on": a constant (removed by the calibration at rest,
#: [P4] §5.2) plus a random walk the failsafe cannot calibrate (σ 2 mrad/s after 16 s of flight)
P4_GYRO_BIAS_IMU = {"gyro_bias_rad_s": [0.01, -0.01, 0.005], "gyro_bias_random_walk_rad_s_sqrt_s": 0.0005}


def p4_residual_speed(log: Any, info: dict[str, Any]) -> float:
    """The thesis measure: horizontal truth speed 2 s after the emergency hover starts, m/s."""
    eh = next(e for e in info["failsafe"]["timeline"] if e["to"] == "emergency_hover")["t_us"]
    i = min(int(np.searchsorted(log.truth_t_us, eh + 2_000_000)), log.truth_t_us.size - 1)
    return float(np.hypot(*log.truth_vel_m_s[i, :2]))


SLOW_JOBS = (
    *p4_seed_jobs(),
    *(Job(f"p3s_{'_'.join(map(str, r))}", "hover_p3", rotors=r, seed=10 + i, max_sim_s=38.0,
          fs={"detector_kind": "residual"})
      for i, r in enumerate(((1,), (2,), (3,), (1, 3)))),
    # the GLR at the P6 IMU noise: every single loss (other seeds), and 60 s of fault-free hover
    *(Job(f"p6imu_{r}", P6_IMU_HOVER, rotors=(r,), seed=20 + r, max_sim_s=18.5) for r in (1, 2, 3)),
    Job("p6imu_nofault", P6_IMU_HOVER, seed=2, max_sim_s=60.0),
)


def loss_jobs(runs: int, seed: int = 6, *, p6imu: bool = True, height_m: float = 1.0,
              record_detector: bool = False) -> tuple[Job, ...]:
    """Seeded propeller-loss runs (a random rotor, or with the vibration-damped IMU also an opposing pair, lost at
    a random instant in [11.5, 12.5] s, a random scenario seed), from one generator: the same ``(runs, seed)``
    gives the same runs, and a longer list starts with the shorter one. ``p6imu``: the P3 hover at the P6 IMU
    noise with the default GLR detector at ``height_m`` (1 m: `failsafe_hover_p6_imu_1m`; 2 m), flown 6.5 s past
    the loss (the hover point is checked from 5 s after it); else the vibration-damped P3 hover at 2 m with the
    signature-match detector, 4 s past the loss."""
    rng = np.random.default_rng(seed)
    cases = [(1,), (2,), (3,), (4,)] if p6imu else [(1,), (2,), (3,), (4,), (1, 3), (2, 4)]
    kind = (P6_IMU_HOVER_1M if height_m < 1.5 else P6_IMU_HOVER) if p6imu else "hover_p3"
    jobs = []
    for k in range(runs):
        rotors = cases[int(rng.integers(len(cases)))]
        t_fail = round(float(rng.uniform(11.5, 12.5)), 3)
        jobs.append(Job(f"det_{k:03d}", kind, rotors=rotors, fail_s=t_fail, seed=int(rng.integers(1, 10_000)),
                        max_sim_s=t_fail + (6.5 if p6imu else 4.0), fs={} if p6imu else {"detector_kind": "residual"},
                        record_detector=record_detector))
    return tuple(jobs)


def loss_row(job: Job, log: Any, info: dict[str, Any]) -> dict[str, Any]:
    """One loss run's figures: latency of the first detection (inf: none), whether it named the lost rotor(s) and
    was the only one, altitude lost, the lowest truth height, ground contact after the loss, relaxed hover
    entered, and the largest 3-D distance to the failure point from 5 s after the loss (``back_m``)."""
    fs = info["failsafe"]
    t_fail = info["fail_us"]
    dets = fs["detections"]
    first = dets[0] if dets else None
    t = log.truth_t_us
    z = log.truth_pos_m[:, 2]
    after = t >= t_fail
    late = t >= t_fail + 5_000_000
    back = float(np.linalg.norm(log.truth_pos_m[late] - np.array(info["fail_state"]), axis=1).max()) \
        if late.any() else float("nan")
    return {"rotors": job.rotors, "seed": job.seed, "fail_s": job.fail_s, "detections": dets,
            "latency_ms": (first["t_us"] - t_fail) / 1e3 if first else float("inf"),
            "correct": bool(first) and frozenset(first["propellers"]) == frozenset(r - 1 for r in job.rotors)
            and len(dets) == 1,
            "altitude_lost_m": float(info["fail_state"][2]) - float(z[after].min()), "min_z_m": float(z[after].min()),
            "contact": any(c[0] > t_fail for c in info["contacts"]), "back_m": back,
            "relaxed": any(e["to"] == "relaxed_hover" for e in fs["timeline"])}


def spied_glr(cfg: Any, min_gain: float) -> tuple[Any, Any, dict[str, Any]]:
    """The runtime's GLR detector as `FailsafeTask.attach` builds it from the failsafe config ``cfg``, with
    ``min_gain``, its parameters, and a dict whose ``"r"`` holds the last step's (decision, statistic, fitted gain)
    test result (set by every step that ran the test; pop it before a step)."""
    from dataclasses import replace

    from companion.failsafe.propeller_loss import GlrPropellerLossDetector

    gp = replace(cfg.glr, gyro_sigma_rad_s=tuple(map(float, cfg.imu_gyro_noise_rad_s)),
                 accel_sigma_m_s2=tuple(map(float, cfg.imu_accel_noise_m_s2)), design_rate_hz=1000.0,
                 min_gain=float(min_gain))
    det = GlrPropellerLossDetector(cfg.airframe, gp, cfg.detector)
    seen: dict[str, Any] = {}
    advance = det.advance

    def spy(*a: Any) -> Any:
        r = advance(*a)
        if det.last_test is not None:  # the statistic and fitted gain of a step that ran the test, read only
            seen["r"] = det.last_test
        return r

    det.advance = spy  # type: ignore[method-assign]  # step() calls it
    return det, gp, seen


def replay_glr(record: list[tuple[Any, ...]], cfg: Any, *, min_gain: float, until_us: int | None = None,
               loss_us: int | None = None) -> dict[str, Any]:
    """The runtime's GLR detector (as `FailsafeTask.attach` builds it from ``cfg``, with ``min_gain``) replayed on a
    flight's recorded detector inputs up to ``until_us``: the first detection (time, rotors) and the largest
    statistic before ``loss_us`` among the decisions the gain window would pass (the false-alarm margin). Exact up
    to the flight's own first detection (the closed loop is the same until the failsafe reacts)."""
    det, gp, seen = spied_glr(cfg, min_gain)
    prev, first, margin = None, None, 0.0
    for t, g, a, cmd, esc, air in record:
        if until_us is not None and t > until_us:
            break
        dt = (t - prev) * 1e-6 if prev is not None else 1e-3
        prev = t
        seen.pop("r", None)
        out = det.step(np.array(g), np.array(a), np.array(cmd), dt,
                       esc_speed_rad_s=None if esc is None else np.array(esc), airborne=air)
        r = seen.get("r")
        if (loss_us is None or t < loss_us) and r is not None and gp.min_gain <= r[2] <= gp.max_gain \
                and det._armed_s >= gp.rearm_s:  # noqa: SLF001
            margin = max(margin, float(r[1]))
        if out.detected_now and first is None:
            first = (int(t), sorted(out.detected_now))
    return {"first": first, "max_before_loss": margin, "threshold": det.threshold}


def fault_free_jobs(minutes: float, first_seed: int = 100) -> tuple[Job, ...]:
    """Fault-free 60 s flights at the P6 IMU noise with the GLR on, half the simulated time each: the P3 hover at
    2 m and the P6 fast rectangle (seeds first_seed, first_seed + 1, ...); every detection is a false alarm."""
    n = max(1, math.ceil(minutes / 2.0))
    return tuple(Job(f"ff_{kind}_{k}", kind, seed=first_seed + k, max_sim_s=60.0)
                 for kind in (P6_IMU_HOVER, "fast_rectangle") for k in range(n))


def spin_about_n(log: Any, failed: frozenset[int], t0_s: float, t1_s: float) -> float:
    """Mean body rate about the hover solution's thrust direction n, from the true attitude, rad/s."""
    from scipy.spatial.transform import Rotation

    from companion.failsafe import failure_table

    t = log.truth_t_us * 1e-6
    sel = (t >= t0_s) & (t <= t1_s)
    R = Rotation.from_quat(log.truth_q_wxyz[sel], scalar_first=True)
    omega_B = (R[:-1].inv() * R[1:]).as_rotvec() / np.diff(t[sel])[:, None]
    return float(np.mean(omega_B @ failure_table()[failed].solution.thrust_direction_B))


def straight_start_x(v0: float) -> float:
    from companion.failsafe_runtime.straight_flight import start_x_m

    return start_x_m(v0, ACCEL_M_S2, CRUISE_BEFORE_S) if v0 > 0 else 0.0


def _install_plan(job: Job) -> None:
    """The straight-flight plan in place of the runtime's pattern (this worker process only)."""
    import companion.runtime.flight as flight_mod
    from companion.failsafe_runtime.straight_flight import straight_flight_legs
    from companion.runtime.mission import Leg, goto_limits, plan_goto
    from companion.telemetry.records import TrajectoryKind

    start = np.array([straight_start_x(job.v0_m_s), 0.0, HEIGHT_M])

    def legs(cfg: Any, here: Any) -> list[Any]:
        first = Leg("goto start", TrajectoryKind.GOTO, plan_goto(here, start, goto_limits(cfg)), 0.0)
        plan = [first, *straight_flight_legs(start, job.v0_m_s, accel_m_s2=ACCEL_M_S2,
                                             cruise_before_s=CRUISE_BEFORE_S, hover_s=8.0)]
        n = len(plan)
        return [Leg(lg.name, lg.kind, lg.trajectory, lg.yaw_rad, 0, i, n) for i, lg in enumerate(plan)]

    flight_mod.pattern_legs = legs  # type: ignore[assignment]


def run_job(job: Job, out_dir: str) -> tuple[str, dict[str, Any]]:
    """Fly ``job``; returns (log path, info)."""
    from dataclasses import replace

    from companion.failsafe_runtime import FailsafeTask
    from companion.runtime.config import RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder
    from launcher.embedded import embedded_scenario, failsafe_config_for, fly_embedded, runtime_config_for
    from sitl.scenario import FaultEvent

    if job.kind == "straight":
        _install_plan(job)
        ov: dict[str, Any] = {"initial": {"position_m": [straight_start_x(job.v0_m_s), 0.0, 0.0]}}
        if job.imu:
            ov["imu"] = dict(job.imu)
        scenario = embedded_scenario("failsafe_corridor", seed=job.seed, duration_s=job.max_sim_s, overrides=ov)
    elif job.kind == "hover_p3":
        scenario = embedded_scenario("failsafe_hover_p3", seed=job.seed, duration_s=job.max_sim_s)
    else:
        scenario = embedded_scenario(job.kind, seed=job.seed, duration_s=job.max_sim_s)
    base = RuntimeConfig()
    fcfg = replace(failsafe_config_for(scenario), **job.fs)
    base = replace(base, companion=replace(base.companion, telemetry=False,
                                           failsafe_hz=fcfg.rate_hz if job.failsafe else 50.0))
    cfg = runtime_config_for(scenario, base, hover_s=job.max_sim_s)
    hook = FailsafeTask(fcfg, record_detector=job.record_detector) if job.failsafe else None
    info: dict[str, Any] = {"cut_us": None, "fail_us": None, "contacts": [], "cut_state": None,
                            "contact_vel": None}
    state: dict[str, Any] = {"n_ev": 0, "next_hb_us": None, "prev_v": None}

    def on_step(inst: Any) -> None:
        t = inst.now_us
        veh = inst.vehicle
        if len(veh.events) > state["n_ev"]:
            for ev in veh.events[state["n_ev"]:]:
                if ev.kind in ("touchdown", "crash"):
                    info["contacts"].append((ev.t_us, ev.kind, ev.detail))
                    if info["cut_us"] is not None and info["contact_vel"] is None:
                        info["contact_vel"] = state["prev_v"]  # the truth of the last step before the contact
            state["n_ev"] = len(veh.events)
        if info["cut_us"] is not None and info["contact_vel"] is None:
            state["prev_v"] = list(map(float, veh.quad.kinematics()[1]))
        if job.kind == "straight" and info["cut_us"] is None:
            p, v, *_ = veh.quad.kinematics()
            due = (p[0] >= 0.0 and p[2] > 1.0 and t > 5e6) if job.v0_m_s > 0 else t >= HOVER_CUT_S * 1e6
            if due:
                info["cut_us"] = t
                info["cut_state"] = (list(map(float, p)), list(map(float, v)))
                veh.apply_fault(FaultEvent(t, "uwb_off"), True)
                if job.gyro_bias_rad_s is not None:
                    veh.apply_fault(FaultEvent(t, "gyro_bias", vector=job.gyro_bias_rad_s), True)
        if job.rotors and info["fail_us"] is None and t >= round(job.fail_s * 1e6):
            info["fail_us"] = t
            info["fail_state"] = list(map(float, veh.quad.kinematics()[0]))
            for r in job.rotors:
                veh.apply_fault(FaultEvent(t, "propeller_loss", rotor=r), True)
        if job.uwb_dropout_s is not None:
            a, d = job.uwb_dropout_s
            if t == round(a * 1e6):
                veh.apply_fault(FaultEvent(t, "uwb_off"), True)
            elif t == round((a + d) * 1e6):
                veh.apply_fault(FaultEvent(t, "uwb_off"), False)
        if job.ground_heartbeats_s is not None and hook is not None:
            a, b, dt = job.ground_heartbeats_s
            nxt = state["next_hb_us"] if state["next_hb_us"] is not None else round(a * 1e6)
            if a * 1e6 <= t <= b * 1e6 and t >= nxt:
                hook.note_ground_command("heartbeat", t)
                state["next_hb_us"] = t + round(dt * 1e6)

    recorder = FlightRecorder()
    res = fly_embedded(scenario, cfg, recorder=recorder, companion_kwargs={"failsafe": hook} if hook else {},
                       on_sitl_step=on_step, max_sim_s=job.max_sim_s)
    path = recorder.save(Path(out_dir) / f"{job.name}.npz")
    rep = res.report
    info.update({
        "phase": rep.outcome.phase.value if rep.outcome else None,
        "reason": rep.outcome.reason if rep.outcome else "",
        "events": rep.events, "wall_s": res.wall_s, "sim_s": res.sim_s,
        "mass_kg": float(scenario.vehicle.mass_kg),
        "failsafe": hook.report() if hook is not None else None,
        "detector_record": hook.detector_record if hook is not None else None,
        "sched": {s.name: {"rate_hz": s.rate_hz, "missed": s.missed, "exec_p50_us": s.exec_p50_us}
                  for s in rep.scheduler},
    })
    return str(path), info


def ke_ratio_at_contact(info: dict[str, Any]) -> float:
    """Kinetic energy at the first ground contact after the cut over the kinetic energy at the cut: from the
    truth velocity of the last physics step before the contact (recorded in the physics loop; a log sample
    after the contact reads the vehicle already stopped). NaN without a contact."""
    v, cut = info.get("contact_vel"), info.get("cut_state")
    if v is None or cut is None:
        return float("nan")
    v_cut = np.asarray(cut[1], dtype=float)
    v_hit = np.asarray(v, dtype=float)
    return float(np.dot(v_hit, v_hit) / np.dot(v_cut, v_cut))


def run_jobs(jobs: tuple[Job, ...] | list[Job], out_dir: str, workers: int = 2) -> dict[str, tuple[str, Any]]:
    """Every job in a fresh spawned process, ``workers`` at a time."""
    import concurrent.futures
    import multiprocessing
    import sys

    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                                max_tasks_per_child=1) as pool:
        futures = {job.name: pool.submit(run_job, job, out_dir) for job in jobs}
        return {name: f.result() for name, f in futures.items()}
