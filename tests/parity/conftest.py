"""Session fixtures of the parity tests: the recorded flights (flown once, two worker processes) and their
lockstep replays through the Python reference and the C port (computed once per flight and mode)."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from parity_flightjobs import FLIGHTS, fly_and_save  # noqa: E402


@pytest.fixture(scope="session")
def parity_logs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    from uwbproto.flightlog import load_flightlog

    out = tmp_path_factory.mktemp("parity")
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        paths = {name: pool.submit(fly_and_save, name, str(out)) for name in FLIGHTS}
        return {name: load_flightlog(f.result()) for name, f in paths.items()}


@pytest.fixture(scope="session")
def lockstep_runs(parity_logs: dict) -> dict:
    """{(flight, mode): LockstepResult}, computed lazily and cached for the session."""
    from companion.estimation.params import EkfParams, EstimatorConfig, Mode
    from companion.estimation.replay import config_for_log
    from firmware_port.parity import lockstep

    cache: dict = {}

    class Runs(dict):
        def __missing__(self, key):
            flight, mode = key
            log = parity_logs[flight]
            cfg = config_for_log(log, EstimatorConfig(ekf=EkfParams(mode=Mode(mode))))
            cache[key] = lockstep(log, cfg)
            self[key] = cache[key]
            return cache[key]

    return Runs()
