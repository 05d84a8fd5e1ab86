"""Parity: recorded flights replayed through the Python reference (float64) and the C port (float32).

Both estimators get the same pushes in the same order (`firmware_port.parity.lockstep`); after every IMU
tick their states are compared. Tolerances are stated in float32 terms (the port computes in float32):
states within 1e-4 relative / 1 mm (1 mm/s, 1e-4 rad), covariances within 2e-3 of the
correlation scale √(P_ii P_jj), positive definite and symmetric throughout, the same gate decisions except
where the test ratio sits on the threshold to float32 rounding (counted; zero in these flights).
"""

from __future__ import annotations

import numpy as np
import pytest
from parity_flightjobs import FLIGHTS

pytestmark = pytest.mark.integration

CASES = [(f, m) for f in FLIGHTS for m in ("A", "B")]
#: |test ratio − 1| below which a differing gate decision counts as float32 rounding on the threshold
ON_THRESHOLD = 1e-3


@pytest.mark.parametrize(("flight", "mode"), CASES)
def test_states_agree_within_float32_tolerances(lockstep_runs, flight: str, mode: str) -> None:
    r = lockstep_runs[(flight, mode)]
    # Arrange: both initialised at the same IMU tick, after 200 samples at rest
    assert r.init_tick_py == r.init_tick_c == 199
    assert r.push_mismatches == []  # every push accepted/rejected alike
    assert len(r.t_us) >= r.n_ticks - 200  # compared at every tick after initialisation
    assert r.phase_py == r.phase_c  # ground/flight phases switch at the same tick
    # Assert
    pos_tol = 1e-3 + 1e-4 * np.abs(r.x_py[:, 0:3])
    vel_tol = 1e-3 + 1e-4 * np.abs(r.x_py[:, 3:6])
    assert np.all(r.pos_err() <= pos_tol), r.pos_err().max()
    assert np.all(r.vel_err() <= vel_tol), r.vel_err().max()
    assert r.att_err().max() <= 1e-4
    assert r.cov_rel_err().max() <= 2e-3
    # in practice far tighter than the bounds (float32 rounding, no drift)
    assert r.pos_err().max() < 1e-4 and r.vel_err().max() < 2e-4


@pytest.mark.parametrize(("flight", "mode"), CASES)
def test_covariances_are_symmetric_positive_definite_throughout(
    lockstep_runs, flight: str, mode: str
) -> None:
    r = lockstep_runs[(flight, mode)]
    assert len(r.P_c) >= 1500
    for P in (r.P_c, r.P_py):
        assert np.array_equal(P, np.swapaxes(P, 1, 2)) or np.abs(P - np.swapaxes(P, 1, 2)).max() < 1e-15
        eig = np.linalg.eigvalsh(P)
        assert eig.min() > 0.0
    # the C matrices are exactly symmetric by construction (the upper triangle is the stored half)
    assert np.array_equal(r.P_c, np.swapaxes(r.P_c, 1, 2))


@pytest.mark.parametrize(("flight", "mode"), CASES)
def test_gate_decisions_are_the_same(lockstep_runs, flight: str, mode: str) -> None:
    r = lockstep_runs[(flight, mode)]
    n, n_diff, diff = r.gate_decisions()
    assert len(r.ranges_py) == len(r.ranges_c) and n >= 3500
    on_threshold = [(a, b) for a, b in diff if abs(a[4] ** 2 / a[5] / _gate(mode) - 1.0) < ON_THRESHOLD]
    # a differing decision is allowed only exactly on the threshold; report the count
    assert len(on_threshold) == n_diff
    print(f"{flight} {mode}: {n} ranges, {n_diff} decisions differ (all within {ON_THRESHOLD} of the gate)")
    assert n_diff == 0  # measured: none in these flights
    # and the innovations agree to float32 precision
    nu_py = np.array([a[4] for a in r.ranges_py[:n]])
    nu_c = np.array([b[4] for b in r.ranges_c[:n]])
    assert np.nanmax(np.abs(nu_py - nu_c)) < 1e-4


def _gate(mode: str) -> float:
    return 3.0  # EkfParams default: literal reading ν²/s > 3


def test_health_counters_agree(lockstep_runs) -> None:
    for flight in FLIGHTS:
        r = lockstep_runs[(flight, "B")]
        hp, hc = r.health_py, r.health_c
        assert hc.accepted == hp.accepted and hc.rejected == hp.rejected and hc.resets == hp.resets
        assert hc.flags == hp.flags and hc.active_anchors == hp.active_anchors and hc.phase == hp.phase
        assert hc.range_nis_mean == pytest.approx(hp.range_nis_mean, rel=1e-4)
        assert np.allclose(hc.pos_std_m, hp.pos_std_m, rtol=1e-3)


def test_outlier_flight_gates_the_bursts_in_both(lockstep_runs, parity_logs) -> None:
    from uwbproto.flightlog import UwbKind

    log = parity_logs["outliers"]
    r = lockstep_runs[("outliers", "B")]
    big = np.isin(log.uwb_kind, (UwbKind.MEDIUM_OUTLIER, UwbKind.LARGE_OUTLIER))
    t_big = set(np.asarray(log.uwb_t_us)[big].tolist())
    applied_c = {rec[0]: rec[3] for rec in r.ranges_c}
    assert len(t_big) >= 100
    assert not any(applied_c.get(t, False) for t in t_big)  # every medium/large outlier rejected by C
    assert r.health_c.rejected.get("uwb:gate", 0) >= 150


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["hover", "fast_rectangle"])
def test_full_length_flights_do_not_drift_apart(scenario: str) -> None:
    """The thesis-length scenarios (130 s hover, 105 s fast rectangle, mode B): no drift of the states over
    minutes. The only quantity that drifts measurably is the weakly observable yaw variance in hover, which
    float32 accumulates 0.17 % low over 130 s (measured; docs/firmware_port.md §4): hence 5e-3 on P here."""
    from companion.estimation.replay import config_for_log
    from firmware_port.parity import lockstep
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    log = fly(load_scenario(scenario))
    r = lockstep(log, config_for_log(log), p_every=50)
    n, n_diff, _ = r.gate_decisions()
    print(
        f"{scenario}: {r.n_ticks} ticks, max Δpos {r.pos_err().max() * 1e3:.4f} mm, Δvel "
        f"{r.vel_err().max() * 1e3:.4f} mm/s, Δatt {r.att_err().max() * 1e6:.1f} µrad, "
        f"ΔP {r.cov_rel_err().max():.1e}, {n_diff}/{n} gate decisions differ"
    )
    assert np.all(r.pos_err() <= 1e-3 + 1e-4 * np.abs(r.x_py[:, 0:3]))
    assert np.all(r.vel_err() <= 1e-3 + 1e-4 * np.abs(r.x_py[:, 3:6]))
    assert r.att_err().max() <= 1e-4 and r.cov_rel_err().max() <= 5e-3
    assert n_diff == 0 and r.push_mismatches == []
