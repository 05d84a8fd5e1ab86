"""Flight-test jobs: fly a scenario with the vehicle core, save the log, replay it through the estimator.

Run in worker processes (`concurrent.futures`, spawn) so the session's flights use both cores; each job
returns its log path and the replay results, which are plain picklable dataclasses.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# one BLAS thread per worker: the matrices are 9×9, threads only add contention
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

HOVER_SEEDS = (1, 2, 3)
FAULTS = [
    {"t_s": 20.0, "kind": "uwb_outliers", "size": "small", "rate": 0.5, "duration_s": 1.0},
    {"t_s": 23.0, "kind": "uwb_outliers", "size": "medium", "rate": 0.5, "duration_s": 1.0},
    {"t_s": 26.0, "kind": "uwb_outliers", "size": "large", "rate": 0.5, "duration_s": 1.0},
    {"t_s": 35.0, "kind": "uwb_dropout", "anchors": [0, 1], "duration_s": 10.0},
]


@dataclass(frozen=True)
class Job:
    """One log and the replays to run on it: (mode, matched noise model, record ranges)."""

    name: str
    scenario: str
    overrides: dict[str, Any]
    replays: tuple[tuple[str, bool, bool], ...]


#: mode each hover seed is replayed in: the default B, and the thesis-faithful A on seed 2 (the thesis-faithful
#: filter of the [P6] §6.2 hover)
HOVER_MODES = {1: "B", 2: "A", 3: "B"}

JOBS = (
    # hover: 128 s flights, 120 s of hover evaluated after take-off (T6.6)
    *(Job(f"hover{s}", "hover", {"seed": s, "duration_s": 128.0}, ((HOVER_MODES[s], False, False),))
      for s in HOVER_SEEDS),
    # fast rectangle, 5 laps (T6.8, T6.9): both modes, thesis and matched noise models
    Job("rect", "fast_rectangle", {"duration_s": 50.0, "mission": {"laps": 5}},
        (("B", False, False), ("A", False, False), ("B", True, False), ("A", True, False))),
    # ±0.15 m anchor biases (T6.7)
    Job("bias", "anchor_bias", {"duration_s": 50.0}, (("A", False, False),)),
    # outlier bursts of each size, then two anchors silent for 10 s
    Job("faults", "hover", {"duration_s": 60.0, "faults": FAULTS}, (("B", False, True),)),
)

# Noise model matched to the simulation (σ_uwb = 0.025 m physical, 3σ gate): the tuning under which NEES is a
# consistency test (with the thesis' 100×-inflated R_uwb every filter is conservative).
MATCHED = {"uwb_var_m2": 0.026**2, "uwb_gate_mode": "sigma"}


def run_job(job: Job, out_dir: str) -> tuple[str, dict[tuple[str, bool], Any]]:
    """Fly, save, reload with the companion reader, replay. Returns (log path, {(mode, matched):
    ReplayResult}).
    """
    from companion.estimation.params import EkfParams, EstimatorConfig, Mode
    from companion.estimation.replay import config_for_log, replay
    from sitl.flight import fly
    from sitl.scenario import load_scenario
    from uwbproto.flightlog import load_flightlog

    path = Path(out_dir) / f"{job.name}.npz"
    fly(load_scenario(job.scenario, job.overrides)).save(path)
    log = load_flightlog(path)
    results = {}
    for mode, matched, record in job.replays:
        p = EkfParams(mode=Mode(mode), **(MATCHED if matched else {}))
        results[(mode, matched)] = replay(log, config_for_log(log, EstimatorConfig(ekf=p)),
                                          record_ranges=record,
                                          health_every_s=1.0)
    return str(path), results
