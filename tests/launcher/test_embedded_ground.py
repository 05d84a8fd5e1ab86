"""Estimation only (``fly=False``): on the ground the companion initialises, streams ODOMETRY at 50 Hz and
never commands the vehicle; the run stops at ``max_sim_s``."""

from __future__ import annotations

import numpy as np
import pytest

from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder
from companion.telemetry import StateFlag
from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def test_estimation_only_on_the_ground_streams_odometry_and_never_arms() -> None:
    sc = embedded_scenario("hover", seed=9)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False, odometry_hz=30.0)))
    rec = FlightRecorder()
    res = fly_embedded(sc, cfg, recorder=rec, fly=False, max_sim_s=6.0)
    assert res.report.outcome is None and 6.0 <= res.sim_s < 6.1
    a = rec.arrays()
    assert not a["vehicle_armed"].any() and a["setpoint_t_us"].size == 0  # never commanded
    od = a["odom_t_us"]
    assert (od.size - 1) / ((od[-1] - od[0]) * 1e-6) == pytest.approx(30.0, rel=0.01)
    late = a["est_loop_t_us"] > 1.0e6
    assert np.all(a["est_flags"][late] & StateFlag.HEALTHY) and np.all(a["est_phase"][late] == 1)  # ground
    assert np.linalg.norm(a["est_pos_m"][-1] - a["truth_pos_m"][-1]) < 0.05
