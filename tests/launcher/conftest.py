"""Session fixture of the launcher tests: every closed-loop flight of `launcher_jobs.JOBS`, flown once, two
at a time in worker processes (this machine has two cores)."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
from typing import Any

import pytest

from companion.runtime.flightlog import CompanionLog, load_log


@pytest.fixture(scope="session")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[CompanionLog, dict[str, Any]]]:
    from launcher_jobs import JOBS, run_job

    out = tmp_path_factory.mktemp("companion_flights")
    ctx = multiprocessing.get_context("spawn")
    # a fresh process per job: det_a and det_b then run in different interpreters (other hash seeds)
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx, max_tasks_per_child=1) as pool:
        futures = {job.name: pool.submit(run_job, job, str(out)) for job in JOBS}
        done = {name: f.result() for name, f in futures.items()}
    return {name: (load_log(path), info) for name, (path, info) in done.items()}
