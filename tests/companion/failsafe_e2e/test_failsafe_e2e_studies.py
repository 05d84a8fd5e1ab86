"""The failsafe's acceptance studies over many seeded closed-loop flights (``-m slow``; hours of CPU on two
cores: the same flights as ``bench/bench_failsafe_e2e.py`` parts 4-6, which print the tables):

- [P4] straight flight with the scenario gyro bias (constant + random walk): |v| 2 s after the emergency hover
  starts within half the thesis' mean in >= 90 % of 20 seeds per speed (0 / 1 / 2 / 4 m/s);
- propeller loss in hover at 1 m at the P6 IMU noise, 50 seeded runs: isolated within 30 ms (median and 95th
  percentile, a miss counting as infinite), the right rotor, no ground contact, within 0.3 m of the hover point
  from 5 s after the loss;
- 30 simulated minutes of fault-free flight at the P6 IMU noise (hover and the fast rectangle): no detection.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from failsafe_jobs import (
    P4_BOUNDS_M_S,
    P4_GYRO_BIAS_IMU,
    fault_free_jobs,
    loss_jobs,
    loss_row,
    p4_residual_speed,
    p4_seed_jobs,
    run_jobs,
)

from companion.runtime.flightlog import load_log

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(6 * 3600)]

P4_STUDY_SEEDS = tuple(range(101, 121))  # the bench's --p4-seeds 20 (not the default tests' seeds)
P4_STUDY_SPEEDS = (0.0, 1.0, 2.0, 4.0)
P6IMU_RUNS, P6IMU_SEED = 50, 6  # the bench's --p6imu-runs 50 --seed 6 --p6imu-height 1
FAULT_FREE_MIN = 30.0


@pytest.fixture(scope="module")
def p4_bias_study(tmp_path_factory: pytest.TempPathFactory) -> dict[float, list[float]]:
    jobs = p4_seed_jobs(P4_STUDY_SEEDS, speeds=P4_STUDY_SPEEDS, imu=P4_GYRO_BIAS_IMU)
    done = run_jobs(jobs, str(tmp_path_factory.mktemp("p4_bias_study")))
    out: dict[float, list[float]] = {v: [] for v in P4_STUDY_SPEEDS}
    for job in jobs:
        path, info = done[job.name]
        log = load_log(path)
        assert info["failsafe"]["level_windows"] > 0  # the level calibration ran before the cut
        assert log.meta["imu_calibration"]["samples"] >= 2000  # the gyro offset learned at rest
        out[job.v0_m_s].append(p4_residual_speed(log, info))
    return out


# measured with the runtime's gyro offset calibration at rest (docs/failsafe.md §7): within half the thesis in
# 18 / 19 / 20 / 20 of 20 seeds, mean 0.093 / 0.136 / 0.168 / 0.210 m/s, worst 0.190 / 0.380 / 0.403 / 0.420 m/s
# at 0 / 1 / 2 / 4 m/s (before it: 14 / 11 / 19 / 20, the EKF integrating the biased gyro)
@pytest.mark.parametrize("v0", [0.0, 1.0, 2.0, 4.0])
def test_p4_with_gyro_bias_the_residual_speed_is_within_half_the_thesis_in_90_percent_of_20_seeds(
        p4_bias_study: dict[float, list[float]], v0: float) -> None:
    speeds = p4_bias_study[v0]
    half = 0.5 * P4_BOUNDS_M_S[v0]
    assert len(speeds) == 20
    assert sum(v <= half for v in speeds) >= 18, (half, sorted(speeds))


@pytest.fixture(scope="module")
def p6imu_loss_study(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    jobs = loss_jobs(P6IMU_RUNS, P6IMU_SEED, p6imu=True, height_m=1.0)
    done = run_jobs(jobs, str(tmp_path_factory.mktemp("p6imu_loss_study")))
    return [loss_row(job, load_log(done[job.name][0]), done[job.name][1]) for job in jobs]


def test_at_the_p6_imu_noise_50_losses_from_1_m_are_isolated_within_30_ms_and_flown_out(
        p6imu_loss_study: list[dict[str, Any]]) -> None:
    # measured with the ESC current cross-check (docs/failsafe.md §7): latency median 8 / p95 10 / max 11 ms, the
    # right rotor 50/50 (48 by the GLR, seeds 9573 and 848 by its lower gain band confirmed by the ESC current),
    # 0 contacts, lowest point 0.66 m, back within 0.110 m; before it those two were missed (gain 0.24 / 0.25)
    rows = p6imu_loss_study
    n = len(rows)
    lat = sorted(r["latency_ms"] for r in rows)  # a miss is inf
    assert n == P6IMU_RUNS
    assert np.median(lat) <= 30.0 and lat[math.ceil(0.95 * n) - 1] <= 30.0, lat
    assert all(r["correct"] for r in rows), [(r["seed"], r["rotors"], r["detections"]) for r in rows
                                             if not r["correct"]]
    assert not any(r["contact"] for r in rows)
    assert all(r["back_m"] < 0.3 for r in rows), sorted(r["back_m"] for r in rows)


@pytest.fixture(scope="module")
def fault_free_study(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Any, dict[str, Any]]]:
    jobs = fault_free_jobs(FAULT_FREE_MIN)
    done = run_jobs(jobs, str(tmp_path_factory.mktemp("fault_free_study")))
    return [(load_log(done[j.name][0]), done[j.name][1]) for j in jobs]


def test_30_simulated_minutes_of_fault_free_flight_at_the_p6_imu_noise_raise_no_false_alarm(
        fault_free_study: list[tuple[Any, dict[str, Any]]]) -> None:
    assert sum(info["sim_s"] for _log, info in fault_free_study) >= 60.0 * FAULT_FREE_MIN - 1.0
    for _log, info in fault_free_study:
        fs = info["failsafe"]
        assert fs["detector_on"] and fs["detections"] == []
        assert all(e["to"] not in ("relaxed_hover", "motors_off") for e in fs["timeline"])
        assert not [c for c in info["contacts"] if c[1] == "crash"]
