"""Flights of the vehicle core (sitl) replayed through the estimator: the P6 experiments (T6.6–T6.9), faults.

Each log is flown once per session (`tmp_path_factory`, two worker processes: est_flightjobs.py), saved in the
documented format and read back with the companion reader, so these tests also exercise the format boundary.
Thesis numbers are upper bounds: the simulation has no unmodelled range bias unless one is injected.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sitl.flight")

import concurrent.futures  # noqa: E402
import multiprocessing  # noqa: E402

from est_flightjobs import HOVER_MODES, HOVER_SEEDS, JOBS, run_job  # noqa: E402

from companion.estimation.evaluate import Evaluation, evaluate, state_errors  # noqa: E402
from companion.estimation.replay import ReplayResult, replay  # noqa: E402
from companion.estimation.supervisor import Flag  # noqa: E402
from uwbproto.flightlog import FlightLog, UwbKind, load_flightlog  # noqa: E402

pytestmark = pytest.mark.integration

HOVER_START_S = 8.0          # ground 3 s + take-off 3 s + 2 s settling; 120 s of hover evaluated


@pytest.fixture(scope="session")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[FlightLog, dict]]:
    """All flight logs of this module and their replays, computed once, two jobs at a time."""
    out = tmp_path_factory.mktemp("flights")
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        futures = {job.name: pool.submit(run_job, job, str(out)) for job in JOBS}
        done = {name: f.result() for name, f in futures.items()}
    return {name: (load_flightlog(path), results) for name, (path, results) in done.items()}


def _get(flights, name: str, mode: str = "B", matched: bool = False) -> tuple[FlightLog, ReplayResult]:
    log, results = flights[name]
    return log, results[(mode, matched)]


def _hover_ok(ev: Evaluation) -> None:
    """T6.6 bounds: per-axis std ≤ 36 mm horizontal / 53 mm vertical, |mean| ≤ 50 mm."""
    assert ev.pos.std[0] <= 0.036 and ev.pos.std[1] <= 0.036 and ev.pos.std[2] <= 0.053, ev.table()
    assert max(abs(m) for m in ev.pos.mean) <= 0.050, ev.table()


# ------------------------------------------------------------------------------------------------ T6.6
@pytest.mark.parametrize("seed", HOVER_SEEDS)
def test_hover_meets_the_thesis_bounds(flights, seed: int) -> None:
    """T6.6 per seed (seed 2 in the thesis-faithful mode A, the others in the default mode B)."""
    log, res = _get(flights, f"hover{seed}", HOVER_MODES[seed])
    assert res.mode == HOVER_MODES[seed]
    ev = evaluate(res, log, t_start_s=HOVER_START_S)
    assert ev.t_end_s - ev.t_start_s >= 119.99
    _hover_ok(ev)
    # unbiased SITL beats the thesis (reference simulation, docs/estimation.md)
    assert max(ev.pos.std) < 0.025
    assert ev.resets == {} and np.all(res.phase[res.t_us > 4e6] == "flight")
    assert max(ev.att.rms[1:]) < np.radians(0.5)                 # roll/pitch
    # yaw is only weakly observable in hover (corrective motions, [P6] §6.2): its error stays inside the
    # filter's own 3σ, and the RMS is a few degrees (reference simulation 1.8–5.5°)
    yaw_err = state_errors(res, log)["att"][:, 0]
    yaw_sd = np.sqrt(res.P[:, 8, 8])
    sel = res.t_us >= HOVER_START_S * 1e6
    assert np.mean(np.abs(yaw_err[sel]) <= 3 * yaw_sd[sel] + np.radians(1)) >= 0.99
    assert ev.att.rms[0] < np.radians(12.0)
    n_out = int(np.sum(np.isin(log.uwb_kind, (UwbKind.MEDIUM_OUTLIER, UwbKind.LARGE_OUTLIER))))
    rejected = ev.rejections.get("uwb:gate", 0) + ev.rejections.get("uwb:out_of_range", 0)
    assert rejected >= n_out                                     # every field outlier of ≥ 3 m is rejected
    assert rejected <= n_out + 0.01 * len(log.uwb_t_us)          # ≥ 99 % of the rest accepted


# ------------------------------------------------------------------------------------------------ T6.7
def test_anchor_biases_reproduce_mean_much_larger_than_std(flights) -> None:
    ev = evaluate(*_get(flights, "bias", "A")[::-1], t_start_s=HOVER_START_S)
    unbiased = evaluate(*_get(flights, "hover2", "A")[::-1], t_start_s=HOVER_START_S)
    mean = np.abs(ev.pos.mean)
    assert np.linalg.norm(mean) > 0.1                              # thesis 50 / 244 mm, reference 68 / 220 mm
    assert mean[2] > 0.1 and mean[2] > np.hypot(mean[0], mean[1])  # mostly vertical
    assert np.linalg.norm(mean) > 4 * max(ev.pos.std)              # mean ≫ std
    assert max(ev.pos.std) < 1.5 * max(unbiased.pos.std)           # std stays about the unbiased level


# ------------------------------------------------------------------------------------------------ T6.8
def test_fast_rectangle_meets_the_thesis_bounds(flights) -> None:
    log, res = _get(flights, "rect")
    v = np.linalg.norm(log.setpoint_vel_m_s, axis=1)
    assert v.max() == pytest.approx(3.41, abs=0.01)               # quintic 4 m / 2.2 s edges
    laps_start = HOVER_START_S
    ev = evaluate(res, log, t_start_s=laps_start)
    assert ev.t_end_s - ev.t_start_s >= 5 * 8.2 - 1.0
    assert max(ev.pos.std) <= 0.123, ev.table()
    assert max(abs(m) for m in ev.pos.mean) <= 0.060, ev.table()
    assert ev.resets == {}


# ------------------------------------------------------------------------------------------------ T6.9
def _window_means(nees: np.ndarray, n: int) -> np.ndarray:
    k = nees.size // n
    return nees[: k * n].reshape(k, n).mean(axis=1)


def _nees_blocks(res: ReplayResult, log: FlightLog, t0: float) -> dict[str, np.ndarray]:
    e = state_errors(res, log)["state"]
    sel = res.t_us * 1e-6 >= t0
    e, P = e[sel], res.P[sel]
    out = {}
    for name, sl in (("all", slice(0, 9)), ("att", slice(6, 9))):
        ee, PP = e[:, sl], P[:, sl, sl]
        out[name] = np.einsum("ni,ni->n", ee, np.linalg.solve(PP, ee[:, :, None])[:, :, 0])
    return out


def test_mode_b_is_more_consistent_than_mode_a_on_the_fast_rectangle(flights) -> None:
    from scipy.stats import chi2
    log, _ = flights["rect"]
    lo9, hi9 = chi2.ppf([0.025, 0.975], 9)
    lo3, hi3 = chi2.ppf([0.025, 0.975], 3)
    # thesis tuning: B's mean NEES closer to 9, position std not worse, and the attitude block — what the
    # P5 reset corrects — inside its χ²₃ band in far more 1-s windows
    a, b = _get(flights, "rect", "A")[1], _get(flights, "rect", "B")[1]
    ea, eb = evaluate(a, log, t_start_s=HOVER_START_S), evaluate(b, log, t_start_s=HOVER_START_S)
    assert abs(eb.nees_mean - 9) < abs(ea.nees_mean - 9)
    assert max(eb.pos.std) <= max(ea.pos.std)
    na, nb = _nees_blocks(a, log, HOVER_START_S), _nees_blocks(b, log, HOVER_START_S)
    att_in = [np.mean((w >= lo3) & (w <= hi3)) for w in (_window_means(na["att"], 200),
                                                         _window_means(nb["att"], 200))]
    assert att_in[1] > att_in[0] + 0.2 and att_in[1] >= 0.8
    assert na["att"].mean() > 3 * nb["att"].mean()                 # mode A over-confident in attitude
    # matched noise model: the full 9-state NEES, per sample and per 1-s window, in its χ²₉ band more often
    am, bm = _get(flights, "rect", "A", True)[1], _get(flights, "rect", "B", True)[1]
    nam, nbm = _nees_blocks(am, log, HOVER_START_S)["all"], _nees_blocks(bm, log, HOVER_START_S)["all"]
    in_a, in_b = np.mean((nam >= lo9) & (nam <= hi9)), np.mean((nbm >= lo9) & (nbm <= hi9))
    wa, wb = _window_means(nam, 200), _window_means(nbm, 200)
    assert in_b > in_a
    assert np.mean((wb >= lo9) & (wb <= hi9)) > np.mean((wa >= lo9) & (wa <= hi9))
    assert abs(nbm.mean() - 9) < abs(nam.mean() - 9)


# ------------------------------------------------------------------------------------------- faults
def test_outlier_bursts_of_each_size_are_rejected(flights) -> None:
    log, res = _get(flights, "faults")
    rec = res.ranges
    t_us = log.uwb_t_us
    for kind, (t0, t1) in ((UwbKind.SMALL_OUTLIER, (20, 21)), (UwbKind.MEDIUM_OUTLIER, (23, 24)),
                           (UwbKind.LARGE_OUTLIER, (26, 27))):
        in_burst = (t_us >= t0 * 1e6) & (t_us < t1 * 1e6) & (log.uwb_kind == kind)
        assert in_burst.sum() >= 60                                       # rate 0.5 of 200 Hz for 1 s
        # a range that never reached the filter (e.g. > max_range_m: OUT_OF_RANGE at the door) counts as
        # rejected
        applied = np.isin(t_us[in_burst], rec[:, 0])
        idx = np.searchsorted(rec[:, 0], t_us[in_burst])
        accepted = np.where(applied, rec[np.minimum(idx, len(rec) - 1), 3] > 0.5, False)
        if kind == UwbKind.SMALL_OUTLIER:
            # 0.3–0.7 m against a 1.73σ gate of ≈ 0.43 m: the larger ones are gated, the rest is absorbed
            err_small = np.abs(log.uwb_range_m - log.uwb_true_range_m)[in_burst]
            assert not np.any(accepted[err_small > 0.5])
            assert np.mean(~accepted) >= 0.4
        else:
            assert not np.any(accepted)
    err = state_errors(res, log)
    t = err["t_s"]
    pos_err = np.linalg.norm(err["pos"], axis=1)
    assert np.all(pos_err[(t > 20) & (t < 23)] < 0.15)        # the absorbed small outliers pull ≤ ~9 cm
    assert np.all(pos_err[(t > 23) & (t < 29)] < 0.05)        # medium and large ones leave no trace
    nominal = (log.uwb_kind == UwbKind.NOMINAL) & (t_us > 8e6) & ((t_us < 35e6) | (t_us > 45e6))
    idx = np.searchsorted(rec[:, 0], t_us[nominal])
    assert np.mean(rec[idx, 3]) >= 0.99                                    # nominal ranges accepted


def test_two_anchors_dropped_for_10_s_then_recovered(flights) -> None:
    log, res = _get(flights, "faults")
    err = state_errors(res, log)
    t = err["t_s"]
    pos_err = np.linalg.norm(err["pos"], axis=1)
    h = {round(s.t_us * 1e-6): s for s in res.health}
    assert Flag.ANCHOR_DROPOUT.value in h[40].flags and Flag.DEGRADED_GEOMETRY.value in h[40].flags
    assert h[40].active_anchors == 3 and not h[40].anchors[0].active and h[40].anchors[2].active
    assert Flag.ANCHOR_DROPOUT.value not in h[47].flags and h[47].active_anchors == 5   # flagged back at once
    trace = res.P[:, 0:3, 0:3].trace(axis1=1, axis2=2)
    assert trace[np.searchsorted(t, 44.9)] > 1.5 * trace[np.searchsorted(t, 34.9)]   # covariance grows
    assert np.all(pos_err[(t > 35) & (t < 45)] < 0.25)                            # no divergence
    assert res.final_health.resets == {}
    after = (t >= 50.0) & (t <= 60.0)                                              # 5 s after the return
    e = err["pos"][after]
    assert np.all(np.abs(e.mean(axis=0)) <= 0.050)
    assert np.all(e.std(axis=0) <= [0.036, 0.036, 0.053])
    assert np.all(np.linalg.norm(e, axis=1) < 0.1)


# ------------------------------------------------------------------------------------------------ slow
@pytest.mark.slow
def test_ukfa_hover_matches_the_ekf(flights) -> None:
    log, res = _get(flights, "hover1")
    ev_u = evaluate(replay(log, filter="ukfa", t_end_us=40_000_000), log, t_start_s=HOVER_START_S)
    ev_e = evaluate(res, log, t_start_s=HOVER_START_S, t_end_s=40.0)
    _hover_ok(ev_u)
    assert max(ev_u.pos.std) < 1.3 * max(ev_e.pos.std)


@pytest.mark.slow
def test_vertical_rectangle_smoke(tmp_path_factory) -> None:
    """T6.10: slow vertical rectangle, 3.5 × 3 m at 1 m/s (no thesis numbers: a regression smoke test)."""
    from est_flightjobs import Job
    path, results = run_job(Job("vrect", "vertical_rectangle", {"duration_s": 60.0}, (("B", False, False),)),
                            str(tmp_path_factory.mktemp("vrect")))
    log = load_flightlog(path)
    ev = evaluate(results[("B", False)], log, t_start_s=HOVER_START_S)
    assert max(ev.pos.std) < 0.05 and max(abs(m) for m in ev.pos.mean) < 0.05 and ev.resets == {}


@pytest.mark.slow
def test_yaw_prior_converges_on_the_fast_rectangle(tmp_path_factory) -> None:
    """The vehicle points 0.3 rad (17°) away from the yaw prior 0 ± 20°: flying makes yaw observable."""
    from est_flightjobs import Job
    overrides = {"duration_s": 30.0, "initial": {"yaw_rad": 0.3}, "mission": {"laps": 2, "yaw_rad": 0.3}}
    job = Job("rect_yaw", "fast_rectangle", overrides, (("B", False, False),))
    path, results = run_job(job, str(tmp_path_factory.mktemp("rect_yaw")))
    log, res = load_flightlog(path), results[("B", False)]
    err = state_errors(res, log)
    t, yaw_err = err["t_s"], np.degrees(err["att"][:, 0])
    assert abs(yaw_err[0] + 17.2) < 2.0                           # initialised with the wrong prior
    late = t > 16.0                                               # after the first laps
    assert np.sqrt(np.mean(yaw_err[late] ** 2)) < 3.0
    assert np.all(np.degrees(np.sqrt(res.P[late, 8, 8])) < 4.0)
