"""Slow study: the calibration flight (sitl/scenarios/anchor_bias_calibration.toml) over 5 seeds the rest of the
suite does not use, with random per-anchor biases drawn uniformly in [−0.15, 0.15] m (not the alternating
pattern of the default test), replayed with the reported-noise and the thesis profiles; and the same flight
without biases, to bound what the bias states cost in the hover when there is nothing to estimate. The vehicle
starts on the floor, whose height (z = 0) is given as the ground reference (`EkfParams.anchor_bias_ground_z_m`)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation.evaluate import evaluate
from companion.estimation.params import EstimatorConfig, ekf_profile
from companion.estimation.replay import config_for_log, replay

SEEDS = (201, 202, 203, 204, 205)
HOVER_FROM_S = 35.0


def random_biases(seed: int) -> list[float]:
    return np.random.default_rng(seed).uniform(-0.15, 0.15, 5).round(4).tolist()


def _fly(seed: int, biases: list[float]):
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    return fly(load_scenario("anchor_bias_calibration", {"seed": seed, "uwb": {"anchor_bias_m": biases}}))


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_random_biases_are_estimated_in_both_profiles(seed: int) -> None:
    truth = np.array(random_biases(seed))
    log = _fly(seed, truth.tolist())
    for profile in ("reported", "thesis"):
        on = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile(profile, anchor_bias=True,
                                                                             anchor_bias_ground_z_m=0.0))))
        err_b = on.bias_m[-1] - truth
        ev = evaluate(on, log, t_start_s=HOVER_FROM_S)
        print(f"seed {seed} {profile}: biases {np.round(truth * 1e3)} mm, error {np.round(err_b * 1e3, 1)} mm, "
              f"σ {np.round(on.bias_std_m[-1] * 1e3, 1)} mm; hover mean {np.round(np.array(ev.pos.mean) * 1e3, 1)} mm, "
              f"std {np.round(np.array(ev.pos.std) * 1e3, 1)} mm")
        assert np.max(np.abs(err_b)) <= 0.030, (profile, err_b)
        assert np.max(np.abs(np.array(ev.pos.mean))) <= 0.050, (profile, ev.pos.mean)
        assert on.final_health is not None and on.final_health.resets == {}


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_no_biases_no_regression(seed: int) -> None:
    log = _fly(seed, [0.0] * 5)
    on = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile("reported", anchor_bias=True,
                                                                               anchor_bias_ground_z_m=0.0))))
    off = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile("reported"))))
    ev_on, ev_off = evaluate(on, log, t_start_s=HOVER_FROM_S), evaluate(off, log, t_start_s=HOVER_FROM_S)
    rms_on, rms_off = np.round(np.array(ev_on.pos.rms) * 1e3, 1), np.round(np.array(ev_off.pos.rms) * 1e3, 1)
    print(f"seed {seed} unbiased: RMS on {rms_on} off {rms_off} mm; estimated biases {np.round(on.bias_m[-1] * 1e3, 1)} mm")
    # the price of 5 more unknowns where there is nothing to estimate: measured up to 1.27× the bias-free RMS on
    # an axis (docs/estimation.md §4b.1); the estimates stay near 0
    assert all(a <= 1.35 * b and a <= 0.020 for a, b in zip(ev_on.pos.rms, ev_off.pos.rms, strict=True)), (rms_on, rms_off)
    assert np.max(np.abs(on.bias_m[-1])) <= 0.030
