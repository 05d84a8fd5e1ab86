"""Closed-loop `hover` flights of given seeds (the embedded SITL + companion of `launcher.embedded`), run in worker
processes: did the vehicle arm, take off and hover, and the estimation error over the hover.

Each job returns plain data (picklable). `fly_seeds` runs a list of jobs on two spawned workers (the machine's
two cores); the figures are per process CPU time, not wall time.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


@dataclass(frozen=True)
class HoverJob:
    seed: int
    max_sim_s: float          #: the run is cut here (simulated seconds)
    hover_s: float = 10.0
    estimator: str = "python"


def fly_hover(job: HoverJob) -> dict[str, Any]:
    """Fly one seed; the outcome, the estimator's resets and the estimation error (m) over the hover flown."""
    import tempfile
    import time
    from pathlib import Path

    from companion.runtime.config import CompanionConfig, RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder, load_log
    from companion.runtime.summary import summarize
    from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

    c0 = time.process_time()
    sc = embedded_scenario("hover", seed=job.seed, duration_s=job.hover_s + 30.0)
    base = RuntimeConfig(companion=CompanionConfig(telemetry=False, estimator=job.estimator))
    cfg = runtime_config_for(sc, base, hover_s=job.hover_s)
    recorder = FlightRecorder()
    res = fly_embedded(sc, cfg, recorder=recorder, max_sim_s=job.max_sim_s)
    o = res.report.outcome
    out: dict[str, Any] = {
        "seed": job.seed, "estimator": job.estimator, "phase": o.phase.value, "reason": o.reason,
        "armed_us": o.armed_us, "takeoff_done_us": o.takeoff_done_us, "plan_start_us": o.plan_start_us,
        "healthy_us": next((e["t_us"] for e in res.report.events if e["text"].startswith("estimate healthy")), None),
        "resets": dict(res.report.counts.get("estimator_resets", {})),
        "cpu_s": time.process_time() - c0, "rms_m": None, "std_m": None, "mean_m": None, "window_s": 0.0,
    }
    with tempfile.TemporaryDirectory() as tmp:
        s = summarize(load_log(recorder.save(Path(tmp) / "hover.npz")))
    if s.estimation is not None and s.window_us is not None:
        out.update(rms_m=s.estimation.rms, std_m=s.estimation.std, mean_m=s.estimation.mean,
                   window_s=(s.window_us[1] - s.window_us[0]) * 1e-6)
    return out


def fly_seeds(jobs: list[HoverJob], workers: int = 2) -> list[dict[str, Any]]:
    """`fly_hover` of every job on `workers` spawned processes, in job order."""
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as ex:
        return list(ex.map(fly_hover, jobs))
