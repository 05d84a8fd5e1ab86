"""Honest covariance: the range noise from the radio's reported σ, the named profiles, the two-sided
consistency monitor, and a short SITL flight (outliers and a dropout) whose position NEES and σ/RMS are checked.

The 10-seed study per scenario is `bench/bench_estimation.py --study` (docs/estimation.md has its tables)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.evaluate import ensemble_consistency, ensemble_nees_band
from companion.estimation.params import (
    THESIS_UWB_PHYSICAL_SIGMA_M,
    EkfParams,
    EstimatorConfig,
    GateMode,
    UwbNoise,
    ekf_profile,
)
from companion.estimation.replay import config_for_log, replay
from companion.estimation.supervisor import Confidence, ConsistencyMonitor


def test_fixed_noise_ignores_the_radio_and_reported_noise_uses_it() -> None:
    thesis = ekf_profile("thesis")
    assert thesis == EkfParams() and thesis.uwb_noise is UwbNoise.FIXED
    assert thesis.range_var_m2(0.01) == thesis.range_var_m2() == 0.0625
    rep = ekf_profile("reported")
    assert rep.uwb_noise is UwbNoise.REPORTED and rep.uwb_gate_mode is GateMode.SIGMA
    assert rep.range_var_m2(0.03) == pytest.approx(0.03**2)
    assert rep.range_var_m2(0.005) == pytest.approx(0.02**2)                 # floored at uwb_std_floor_m
    assert rep.range_var_m2(math.nan) == pytest.approx(THESIS_UWB_PHYSICAL_SIGMA_M**2)   # unknown: the default
    for bad in (-1.0, 0.0, math.inf):
        assert rep.range_var_m2(bad) == pytest.approx(THESIS_UWB_PHYSICAL_SIGMA_M**2)
    assert ekf_profile("reported", uwb_std_inflation=2.0).range_var_m2(0.03) == pytest.approx(0.06**2)
    with pytest.raises(ValueError, match="uwb_std_inflation"):
        ekf_profile("reported", uwb_std_inflation=0.5)
    with pytest.raises(ValueError, match="unknown estimator profile"):
        ekf_profile("optimistic")


def test_consistency_monitor_flags_over_and_under_confidence() -> None:
    rng = np.random.default_rng(7)

    def verdict(scale: float, gated_every: int = 0, n: int = 400) -> tuple[Confidence, float]:
        m = ConsistencyMonitor(window=200)
        s = 0.03**2
        for k in range(n):
            nu = scale * math.sqrt(s) * float(rng.standard_normal())
            m.record(nu, s, accepted=not (gated_every and k % gated_every == 0))
        return m.verdict(), m.mean_nis

    v, nis = verdict(1.0)
    assert v is Confidence.CONSISTENT and 0.75 < nis < 1.3
    v, nis = verdict(0.25)                    # S 16x the innovation variance: pessimistic (the thesis tuning)
    assert v is Confidence.UNDERCONFIDENT and nis < 0.1
    v, nis = verdict(2.5)                     # innovations 2.5 σ: optimistic
    assert v is Confidence.OVERCONFIDENT and nis > 2.5
    assert verdict(1.0, gated_every=2)[0] is Confidence.CONSISTENT     # an outlier burst: half gated, rest fine
    m = ConsistencyMonitor(window=100, min_samples=50)
    for _ in range(100):
        m.record(1.0, 0.01, accepted=False)   # every range gated: the filter explains nothing
    assert m.verdict() is Confidence.OVERCONFIDENT and m.gated_fraction == 1.0
    m.clear()
    m.record(math.nan, 0.01)
    assert m.verdict() is Confidence.UNKNOWN and math.isnan(m.mean_nis)
    with pytest.raises(ValueError):
        ConsistencyMonitor(low=1.5)


def test_ensemble_band_is_the_chi_square_band_of_the_run_average() -> None:
    lo, hi = ensemble_nees_band(10, 3)
    assert lo == pytest.approx(1.68, abs=0.01) and hi == pytest.approx(4.70, abs=0.01)


FAULTS = [{"t_s": 14.0, "kind": "uwb_outliers", "size": "small", "rate": 0.5, "duration_s": 1.0},
          {"t_s": 16.0, "kind": "uwb_outliers", "size": "large", "rate": 0.5, "duration_s": 1.0},
          {"t_s": 20.0, "kind": "uwb_dropout", "anchors": [0], "duration_s": 5.0}]


@pytest.fixture(scope="module")
def faulty_hover():
    """30 s SITL hover (seed 21, not used elsewhere) with outlier bursts and one anchor silent for 5 s,
    replayed with the thesis and the reported-noise profiles."""
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    log = fly(load_scenario("hover", {"seed": 21, "duration_s": 30.0, "faults": FAULTS}))
    out = {}
    for prof in ("thesis", "reported"):
        verdicts: list[Confidence] = []
        res = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile(prof))),
                     on_tick=lambda est, v=verdicts: v.append(est.consistency()) if est.t_us % 500_000 < 1000 else None)
        out[prof] = (ensemble_consistency([(res, log)], t_start_s=12.0), verdicts[-30:])
    return out


def test_reported_noise_is_consistent_through_outliers_and_a_dropout(faulty_hover) -> None:
    c, verdicts = faulty_hover["reported"]
    lo, hi = ensemble_nees_band(10, 3)                 # tighter than the 1-run band [0.22, 9.35]
    assert lo <= c.anees <= hi, c.row("reported")
    assert c.in_band > 0.8
    assert all(0.7 <= r <= 1.3 for r in c.sigma_ratio), c.row("reported")   # reported σ within ±30 % of RMS
    assert max(c.rms_m) <= 0.015
    assert all(v is Confidence.CONSISTENT for v in verdicts)


def test_thesis_tuning_is_flagged_underconfident(faulty_hover) -> None:
    c, verdicts = faulty_hover["thesis"]
    assert c.anees < 1.0 and min(c.sigma_ratio) > 1.5, c.row("thesis")    # σ 0.25 m against a 0.026 m radio
    assert sum(v is Confidence.UNDERCONFIDENT for v in verdicts) >= 0.8 * len(verdicts)
