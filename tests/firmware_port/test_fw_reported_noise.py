"""The C port's per-range noise model (`UwbNoise.REPORTED`: the radio's σ per range, floored) against the Python
reference on a replayed SITL hover, and the thesis profile unchanged (every range at `uwb_var_m2`)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation.evaluate import ensemble_consistency
from companion.estimation.params import EstimatorConfig, ekf_profile
from companion.estimation.replay import config_for_log, replay
from firmware_port.backend import CEkf


@pytest.fixture(scope="module")
def hover_log():
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    return fly(load_scenario("hover", {"seed": 5, "duration_s": 20.0}))


@pytest.mark.parametrize("profile", ["reported", "thesis"])
def test_c_port_matches_python_with_each_noise_profile(hover_log, profile: str) -> None:
    cfg = config_for_log(hover_log, EstimatorConfig(ekf=ekf_profile(profile)))
    py = replay(hover_log, cfg)
    c = replay(hover_log, cfg, estimator=CEkf)
    assert py.t_us.size == c.t_us.size > 3000
    assert np.abs(py.x[:, 0:3] - c.x[:, 0:3]).max() < 2e-3                     # float32 port: within 2 mm
    sd_py = np.sqrt(py.P[:, 0:3, 0:3].diagonal(axis1=1, axis2=2))
    sd_c = np.sqrt(c.P[:, 0:3, 0:3].diagonal(axis1=1, axis2=2))
    assert np.abs(sd_c / sd_py - 1.0)[py.t_us > py.t_us[0] + 5_000_000].max() < 1e-2
    cons = ensemble_consistency([(c, hover_log)], t_start_s=10.0)
    if profile == "reported":   # the C filter's σ is the honest one: within ±30 % of its RMS error per axis
        assert all(0.7 <= r <= 1.3 for r in cons.sigma_ratio), cons.row("c")
    else:                       # σ_uwb 0.25 m: the reported σ several times the actual error
        assert min(cons.sigma_ratio) > 2.0, cons.row("c")
