"""Session fixture of the failsafe end-to-end tests: every flight of `failsafe_jobs.JOBS`, flown once, two at
a time in fresh worker processes (this machine has two cores)."""

from __future__ import annotations

from typing import Any

import pytest

from companion.runtime.flightlog import CompanionLog, load_log


@pytest.fixture(scope="session")
def failsafe_flights(tmp_path_factory: pytest.TempPathFactory
                     ) -> dict[str, tuple[CompanionLog, dict[str, Any]]]:
    from failsafe_jobs import JOBS, run_jobs

    out = tmp_path_factory.mktemp("failsafe_flights")
    done = run_jobs(JOBS, str(out))
    return {name: (load_log(path), info) for name, (path, info) in done.items()}


@pytest.fixture(scope="session")
def failsafe_slow_flights(tmp_path_factory: pytest.TempPathFactory
                          ) -> dict[str, tuple[CompanionLog, dict[str, Any]]]:
    from failsafe_jobs import SLOW_JOBS, run_jobs

    out = tmp_path_factory.mktemp("failsafe_slow_flights")
    done = run_jobs(SLOW_JOBS, str(out))
    return {name: (load_log(path), info) for name, (path, info) in done.items()}
