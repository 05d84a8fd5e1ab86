"""Closed-loop [P4] UWB-cut flights with the Python or the C failsafe cores, one per worker process.

`fly_uwb_cut(impl)` flies the ``failsafe_uwb_cut`` scenario (P6 vehicle, hover at 1.5 m) with the UWB tag
cut at `CUT_S` for good: emergency hover, crash landing, motors off. The failsafe runs the cores of ``impl``
(injected by `launcher.estimators.failsafe_task`, as ``uwb-companion fly --failsafe-impl``), optionally through
a `CoreRecorder` (the core log for the replay tests). Returns plain, picklable data: the failsafe's report,
the truth around the cut, the vehicle's contacts, the recorded core calls.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

CUT_S = 9.0        # the UWB tag off for good (hovering at 1.5 m since ~7 s)
MAX_SIM_S = 14.5   # emergency hover 2 s + crash landing ~2 s + motors off


def fly_uwb_cut(impl: str, record: bool = False) -> dict[str, Any]:
    import numpy as np

    from companion.failsafe_runtime import FailsafeTask
    from companion.failsafe_runtime.cores import CoreRecorder
    from companion.runtime.config import RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder
    from launcher.embedded import embedded_scenario, failsafe_config_for, fly_embedded, runtime_config_for
    from launcher.estimators import failsafe_cores

    t_cpu = time.process_time()
    scenario = embedded_scenario("failsafe_uwb_cut", duration_s=MAX_SIM_S,
                                 overrides={"faults": [{"t_s": CUT_S, "kind": "uwb_off"}]})
    fs = replace(failsafe_config_for(scenario), implementation=impl)
    cores = failsafe_cores(fs)
    rec = CoreRecorder(cores) if record else None
    hook = FailsafeTask(fs, cores=rec.cores() if rec is not None else cores)
    base = RuntimeConfig()
    base = replace(base, companion=replace(base.companion, telemetry=False, failsafe_hz=fs.rate_hz))
    cfg = runtime_config_for(scenario, base, hover_s=MAX_SIM_S)
    truth: list[tuple[int, list[float], list[float]]] = []

    def on_step(inst: Any) -> None:
        t = inst.now_us
        if t >= CUT_S * 1e6 - 0.5e6 and t % 10_000 == 0:  # the truth every 10 ms from 0.5 s before the cut
            p, v, *_ = inst.vehicle.quad.kinematics()
            truth.append((t, list(map(float, p)), list(map(float, v))))

    res = fly_embedded(scenario, cfg, recorder=FlightRecorder(), max_sim_s=MAX_SIM_S, on_sitl_step=on_step,
                       companion_kwargs={"failsafe": hook})
    return {
        "impl": hook.cores.name,
        "report": hook.report(),
        "truth_t_us": np.array([t for t, _, _ in truth], dtype=np.int64),
        "truth_pos_m": np.array([p for _, p, _ in truth]),
        "truth_vel_m_s": np.array([v for _, _, v in truth]),
        "vehicle_events": list(res.vehicle_events),
        "crashed": res.crashed,
        "calls": rec.calls if rec is not None else None,
        "cpu_s": time.process_time() - t_cpu,
    }


P3_FAIL_S = 12.0   # propeller 4 (0-based 3) lost in the P3 hover at 2 m at the P6 IMU noise (the GLR detector)
P3_MAX_SIM_S = 18.5


def fly_p3_loss(impl: str, record: bool = True) -> dict[str, Any]:
    """The ``failsafe_hover_p6_imu`` hover (P3 Hummingbird at 2 m, P6 IMU noise), propeller 4 removed at
    `P3_FAIL_S`: the GLR detector, then the relaxed hover, on the cores of ``impl`` (recorded: the core log)."""
    import numpy as np

    from companion.failsafe_runtime import FailsafeTask
    from companion.failsafe_runtime.cores import CoreRecorder
    from companion.runtime.config import RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder
    from launcher.embedded import embedded_scenario, failsafe_config_for, fly_embedded, runtime_config_for
    from launcher.estimators import failsafe_cores
    from sitl.scenario import FaultEvent

    t_cpu = time.process_time()
    scenario = embedded_scenario("failsafe_hover_p6_imu", seed=1, duration_s=P3_MAX_SIM_S)
    fs = replace(failsafe_config_for(scenario), implementation=impl)
    cores = failsafe_cores(fs)
    rec = CoreRecorder(cores) if record else None
    hook = FailsafeTask(fs, cores=rec.cores() if rec is not None else cores)
    base = RuntimeConfig()
    base = replace(base, companion=replace(base.companion, telemetry=False, failsafe_hz=fs.rate_hz))
    cfg = runtime_config_for(scenario, base, hover_s=P3_MAX_SIM_S)
    truth: list[tuple[int, list[float]]] = []
    done = [False]

    def on_step(inst: Any) -> None:
        t = inst.now_us
        if not done[0] and t >= round(P3_FAIL_S * 1e6):
            done[0] = True
            inst.vehicle.apply_fault(FaultEvent(t, "propeller_loss", rotor=4), True)
        if t >= P3_FAIL_S * 1e6 - 0.5e6 and t % 10_000 == 0:
            p, *_ = inst.vehicle.quad.kinematics()
            truth.append((t, list(map(float, p))))

    res = fly_embedded(scenario, cfg, recorder=FlightRecorder(), max_sim_s=P3_MAX_SIM_S, on_sitl_step=on_step,
                       companion_kwargs={"failsafe": hook})
    det = getattr(hook.detector, "_inner", hook.detector)  # the recorder's proxy wraps the core's detector
    return {"impl": hook.cores.name, "detector": type(det).__name__ if det is not None else None,
            "calls": rec.calls if rec is not None else None,
            "report": hook.report(), "truth_t_us": np.array([t for t, _ in truth], dtype=np.int64),
            "truth_pos_m": np.array([p for _, p in truth]), "vehicle_events": list(res.vehicle_events),
            "crashed": res.crashed, "cpu_s": time.process_time() - t_cpu}


def fly_both_p3() -> dict[str, dict[str, Any]]:
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx, max_tasks_per_child=1) as pool:
        futures = {k: pool.submit(fly_p3_loss, k) for k in ("python", "c")}
        return {k: f.result() for k, f in futures.items()}


def fly_both(record: bool = True) -> dict[str, dict[str, Any]]:
    """The Python (recorded) and the C flight, in two fresh spawned processes at once."""
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx, max_tasks_per_child=1) as pool:
        futures = {"python": pool.submit(fly_uwb_cut, "python", record),
                   "c": pool.submit(fly_uwb_cut, "c", record)}
        return {k: f.result() for k, f in futures.items()}
