"""The initial fix is not captured by an outlier: P0 from the range noise the radio reports, and the re-initialisation
of an estimate that stays unhealthy at rest on the ground (docs/estimation.md §5).

The resting vehicle of `est_rest` (five [P6] anchors, σ 0.0255 m reported with every range) is fed sample by
sample; the failure it reproduces is the one of the `hover` seeds 21 and 29, where the first range after the fix was
0.40 m (0.50 m) short.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from est_rest import ANCHORS, SIGMA_M, TRUE_POS, RestRun, hover_rotor_speed_rad_s  # noqa: E402

from companion.estimation import Ekf  # noqa: E402
from companion.estimation.estimator import Phase  # noqa: E402
from companion.estimation.init import dilution_of_precision  # noqa: E402
from companion.estimation.params import EstimatorConfig, InitParams, SupervisorParams, ekf_profile  # noqa: E402

SEED21_OFFSET_M = (-0.23, -0.35, 0.15)   # where seed 21's estimate sat after the outlier, m


def _config(profile: str = "reported", **supervisor: float) -> EstimatorConfig:
    return EstimatorConfig(ekf=ekf_profile(profile), supervisor=SupervisorParams(**supervisor))


@pytest.mark.parametrize(("profile", "sigma_m"), [("reported", SIGMA_M), ("thesis", 0.25)])
def test_p0_is_the_fix_covariance_of_the_noise_the_ranges_were_queued_with(profile: str, sigma_m: float) -> None:
    est = Ekf(_config(profile))
    RestRun(est).until_initialised()
    sd = np.sqrt(np.diag(est.estimate().P)[0:3])
    floor = InitParams().pos_std_floor_m
    expected = np.maximum(floor, sigma_m * np.array(dilution_of_precision(ANCHORS, TRUE_POS)))
    # reported: (0.05, 0.05, 0.072) m (σ 0.0255 m x DOP (0.64, 0.78, 2.82), floored at 0.05 m);
    # thesis: (0.16, 0.19, 0.70) m (its σ_uwb 0.25 m for every range, unchanged)
    np.testing.assert_allclose(sd, expected, rtol=0.05)


def test_an_outlier_as_the_first_range_after_the_fix_is_gated() -> None:
    est = Ekf(_config(), record_ranges=True)
    run = RestRun(est)
    run.after_fix_offset_m = -0.40                      # seed 21: the first range after the fix 0.40 m short
    t_fix = run.until_initialised()
    run.step(2500)
    first = [r for r in est.range_record if r[0] > t_fix][0]
    assert first[0] == run.offset_range_us
    assert (first[3], first[6]) == (False, "gate")
    assert abs(first[4]) > 3.0 * np.sqrt(first[5])        # ν −0.39 m against √S 0.056 m: ~7σ
    err = est.estimate().pos_W_m - TRUE_POS
    assert np.abs(err).max() < 0.02, err
    h = est.health()
    assert h.healthy and h.resets == {}, h.flags


def test_the_old_p0_took_the_same_outlier_in() -> None:
    """The counter-check: with a P0 as wide as before (σ 0.25 m x DOP, here by the floor) the gate accepts it."""
    cfg = replace(_config(), init=InitParams(pos_std_floor_m=0.25))
    est = Ekf(cfg, record_ranges=True)
    run = RestRun(est)
    run.after_fix_offset_m = -0.40
    t_fix = run.until_initialised()
    run.step(50)
    first = [r for r in est.range_record if r[0] > t_fix][0]
    assert first[3] is True and first[4] < -0.3


def _displaced(cfg: EstimatorConfig, *, flight: bool = False, turning: bool = False, silent: bool = False,
               seconds: float = 6.0) -> tuple[Ekf, RestRun, int, list[tuple[int, bool]]]:
    est = Ekf(cfg)
    run = RestRun(est)
    if flight:
        run.esc_rad_s = hover_rotor_speed_rad_s()
    run.until_initialised()
    run.step(800)
    if turning:
        run.gyro_mean_rad_s = np.array([0.0, 0.0, 0.3])   # turned by hand: not at rest
    if silent:
        run.silent = {0, 1}                               # three anchors left: no fresh fix possible
    t_disp = run.t_us
    run.displace(SEED21_OFFSET_M)
    log: list[tuple[int, bool]] = []
    run.step(round(seconds * 1000), lambda t: log.append((t, est.monitor.unhealthy(t))) if t % 10_000 == 0 else None)
    return est, run, t_disp, log


def test_an_estimate_unhealthy_at_rest_on_the_ground_is_reinitialised() -> None:
    cfg = _config()
    est, run, t_disp, log = _displaced(cfg)
    onset = next(t for t, u in log if u)
    t_reset = est.monitor.last_reset_us
    assert est.monitor.resets == {"ground_unhealthy": 1}
    # the bounded time: ground_reinit_s (2.5 s) after the estimate became unhealthy (sampled every 10 ms)
    assert 2.49e6 <= t_reset - onset <= 2.52e6, (onset, t_reset)
    assert t_reset - t_disp < 3.0e6
    # healthy once every anchor has had a range accepted again (one round of the five anchors: 25 ms)
    assert not any(u for t, u in log if t > t_reset + 50_000)
    assert est.health().healthy and est.phase is Phase.GROUND
    err = est.estimate().pos_W_m - TRUE_POS
    assert np.abs(err).max() < 0.02, err


def test_never_reinitialised_this_way_in_flight() -> None:
    cfg = _config(ground_reinit_s=1.0)                    # shorter than the unhealthy stretch in flight (1.9 s)
    est, _run, _t, log = _displaced(cfg, flight=True)
    unhealthy_s = sum(u for _, u in log) * 0.01
    assert unhealthy_s > 1.5
    assert est.phase is Phase.FLIGHT
    assert "ground_unhealthy" not in est.monitor.resets


def test_not_at_rest_or_without_a_fresh_fix_the_estimate_is_kept() -> None:
    for kw in ({"turning": True}, {"silent": True}):
        est, _run, _t, log = _displaced(_config(), **kw)
        assert sum(u for _, u in log) * 0.01 > 5.0, kw      # unhealthy for > 2 x ground_reinit_s ...
        assert est.monitor.resets == {}, kw                  # ... and still the same estimate (no reset)
        assert est.estimate() is not None
