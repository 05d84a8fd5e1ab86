"""The runtime `Ekf`: life cycle (initialisation, ground phase, yaw), time ordering, rejection, supervision.

Replays small synthetic flight logs (est_synthetic.py, written in the documented format).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.estimation import Ekf, EstimatorConfig, Phase, Reason
from companion.estimation.attitude import quat_to_matrix
from companion.estimation.evaluate import evaluate, state_errors, truth_at
from companion.estimation.init import attitude_from_accel, multilaterate
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, InitParams
from companion.estimation.replay import ReplayResult, config_for_log, replay
from companion.estimation.supervisor import Fault, Flag
from uwbproto.flightlog import FlightLog, load_flightlog
from uwbproto.rotation import euler_zyx_from_matrix_batch, quat_from_euler_zyx

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)


@pytest.fixture(scope="module")
def hover(synth_hover_path: Path) -> tuple[FlightLog, ReplayResult]:
    log = load_flightlog(synth_hover_path)
    return log, replay(log)


@pytest.fixture(scope="module")
def faults(synth_faults_path: Path) -> tuple[FlightLog, ReplayResult]:
    log = load_flightlog(synth_faults_path)
    return log, replay(log, health_every_s=0.5)


# ------------------------------------------------------------------------------------------ initialisation
def test_multilateration_recovers_the_position_on_the_floor() -> None:
    rng = np.random.default_rng(41)
    for truth in (np.array([0.3, -0.4, 0.0]), np.array([-1.0, 1.2, 1.5]), np.array([2.5, 0.5, 0.8])):
        r = np.linalg.norm(ANCHORS - truth, axis=1) + rng.normal(size=5) * 0.01
        res = multilaterate(ANCHORS, r, sigma_m=0.25, z_min_m=-0.5)
        assert res.ok and np.linalg.norm(res.pos_W_m - truth) < 0.08
        assert res.residual_rms_m < 0.03
        assert np.all(np.sqrt(np.diag(res.cov_m2)) < 1.0)
    with pytest.raises(ValueError, match="4 anchors"):
        multilaterate(ANCHORS[:3], np.ones(3))


def test_attitude_from_accelerometer_at_rest() -> None:
    q_true = quat_from_euler_zyx(np.radians(-2.0), np.radians(3.0), 0.4)     # (roll, pitch, yaw)
    f = quat_to_matrix(q_true).T @ np.array([0.0, 0.0, 9.81])
    rpy = euler_zyx_from_matrix_batch(quat_to_matrix(attitude_from_accel(f, 0.4))[None])[0]
    assert np.allclose(rpy, [np.radians(-2.0), np.radians(3.0), 0.4], atol=1e-12)


def test_filter_initialises_on_the_ground_from_ranges_and_accelerometer(hover) -> None:
    log, res = hover
    # initialised on the ground, at rest, after ~0.2 s of samples
    assert res.phase[0] == "ground" and res.t_us[0] <= 400_000
    pos_t, _, q_t = truth_at(log, res.t_us[:1])
    assert np.linalg.norm(res.x[0, 0:3] - pos_t[0]) < 0.15
    rpy_hat = euler_zyx_from_matrix_batch(quat_to_matrix(res.q[0])[None])[0]
    rpy_true = euler_zyx_from_matrix_batch(quat_to_matrix(q_t[0])[None])[0]
    # roll/pitch of the tilted floor from 200 accelerometer samples of σ = 3 m/s²: σ_tilt = 3/(9.81√200) =
    # 1.24°
    tilt_std = np.sqrt(np.diag(res.P[0])[6:8])
    assert np.allclose(tilt_std, np.radians(1.24), rtol=0.1)
    assert np.all(np.abs(rpy_hat[:2] - rpy_true[:2]) < 3 * tilt_std)
    assert rpy_hat[2] == pytest.approx(InitParams().yaw_prior_rad, abs=0.01)  # yaw: the stated prior
    assert math.sqrt(res.P[0, 8, 8]) == pytest.approx(InitParams().yaw_prior_std_rad, rel=0.05)
    # the ground-phase gravity update keeps refining the tilt while the vehicle waits (2 s at 1 kHz)
    err = state_errors(res, log)
    k = np.searchsorted(err["t_s"], 2.9)
    assert np.all(np.abs(err["att"][k, 1:]) < np.radians(0.6))
    assert np.all(np.sqrt(np.diag(res.P[k])[6:8]) < np.radians(0.45))


def test_ground_phase_holds_still_and_flight_starts_at_liftoff(hover) -> None:
    log, res = hover
    err = state_errors(res, log)
    t = err["t_s"]
    on_ground = res.phase == "ground"
    # spool-up to 0.95 m g happens on the ground (2–3 s): the flight model would predict a fall
    assert np.all(t[on_ground] < 3.0 + 0.02)
    assert np.all(np.abs(err["vel"][on_ground]) < 0.05)
    assert np.all(np.linalg.norm(err["pos"][on_ground], axis=1) < 0.15)
    first_flight = t[np.flatnonzero(res.phase == "flight")[0]]
    assert 3.0 <= first_flight <= 3.05                                        # lift-off at 3.0 s
    assert np.all(res.phase[t > first_flight] == "flight")


def test_hover_accuracy_and_consistency_on_a_synthetic_flight(hover) -> None:
    log, res = hover
    ev = evaluate(res, log, t_start_s=10.0)
    assert max(ev.pos.std) < 0.025 and max(abs(m) for m in ev.pos.mean) < 0.02
    assert max(ev.att.rms[1:]) < np.radians(0.5)
    # conservative, R_uwb inflated 100×
    assert 0.3 < ev.nees_mean < 9.0
    assert ev.resets == {}


def test_yaw_prior_converges_in_flight(synth_rectangle_yaw_path: Path) -> None:
    log = load_flightlog(synth_rectangle_yaw_path)
    res = replay(log)
    err = state_errors(res, log)
    t, yaw_err = err["t_s"], np.degrees(err["att"][:, 0])
    yaw_std = np.degrees(np.sqrt(res.P[:, 8, 8]))
    after = t > 12.0                                   # after the first edges of the rectangle
    assert abs(yaw_err[0] + 14.3) < 1.0 and yaw_std[0] > 19.0   # just initialised: prior 0 vs true 0.25 rad
    assert np.sqrt(np.mean(yaw_err[after] ** 2)) < 2.5
    assert np.all(np.abs(yaw_err[after]) < 3.0 * yaw_std[after] + 0.5)     # consistent with its covariance
    assert np.all(yaw_std[after] < 4.0)


# ----------------------------------------------------------------------------------- dropout and outliers
def test_anchor_dropout_is_flagged_and_the_filter_recovers(faults) -> None:
    log, res = faults
    err = state_errors(res, log)
    t = err["t_s"]
    pos_err = np.linalg.norm(err["pos"], axis=1)
    flags_at = {round(h.t_us * 1e-6, 1): h.flags for h in res.health}
    assert Flag.ANCHOR_DROPOUT.value in flags_at[20.0] and Flag.DEGRADED_GEOMETRY.value in flags_at[20.0]
    assert Flag.ANCHOR_DROPOUT.value not in flags_at[25.0]                  # back as soon as ranges arrive
    trace = res.P[:, 0:3, 0:3].trace(axis1=1, axis2=2)
    k_before, k_end = np.searchsorted(t, 13.9), np.searchsorted(t, 23.9)
    assert trace[k_end] > 1.5 * trace[k_before]                              # the covariance grows
    assert np.all(pos_err[(t > 14) & (t < 24)] < 0.25)                       # no divergence
    assert np.all(pos_err[(t > 26.5) & (t < 27.0)] < 0.08)                   # back within bounds
    assert res.final_health.resets == {}


def test_outlier_burst_is_rejected(faults) -> None:
    log, res = faults
    n_outliers = int(np.sum(log.uwb_kind == 2))
    assert n_outliers >= 90
    assert res.final_health.rejected.get("uwb:gate", 0) >= n_outliers
    err = state_errors(res, log)
    burst = (err["t_s"] > 27.0) & (err["t_s"] < 29.0)
    assert np.all(np.linalg.norm(err["pos"][burst], axis=1) < 0.08)


# ------------------------------------------------------------------------------ time order and bad input
def _initialised_ekf(log: FlightLog, t_end_us: int = 1_000_000) -> Ekf:
    est = Ekf(config_for_log(log))
    k_u = 0
    for k in range(int(np.searchsorted(log.imu_t_us, t_end_us))):
        t = int(log.imu_t_us[k])
        est.push_esc(t, log.esc_omega_rad_s[k])
        while k_u < len(log.uwb_t_us) and log.uwb_t_us[k_u] <= t:
            est.push_range(int(log.uwb_t_us[k_u]), int(log.uwb_anchor[k_u]), float(log.uwb_range_m[k_u]))
            k_u += 1
        est.push_imu(t, log.imu_gyro_rad_s[k], log.imu_accel_m_s2[k])
    assert est.state is not None
    return est


def test_nan_inf_unknown_and_impossible_measurements_are_counted_never_propagated(synth_hover_path) -> None:
    log = load_flightlog(synth_hover_path)
    est = _initialised_ekf(log)
    t = est.t_us
    before = est.state
    assert est.push_range(t, 0, math.nan) is Reason.NON_FINITE
    assert est.push_range(t, 1, math.inf) is Reason.NON_FINITE
    assert est.push_range(t, 7, 3.0) is Reason.UNKNOWN_ANCHOR
    assert est.push_range(t, 2, -0.5) is Reason.OUT_OF_RANGE
    assert not est.push_imu(t + 1000, [math.nan, 0, 0], [0, 0, 9.81])
    assert not est.push_imu(t + 1000, [0, 0, 0], [0, math.inf, 9.81])
    assert not est.push_imu(t + 1000, [0, 0], [0, 0, 9.81])
    assert not est.push_esc(t, [1.0, math.nan, 1.0, 1.0])
    assert not est.push_esc(t, [1.0, -1.0, 1.0, 1.0])
    assert est.state is before                                                 # nothing reached the filter
    rej = est.health().rejected
    assert rej["uwb:non_finite"] == 2 and rej["uwb:unknown_anchor"] == 1 and rej["uwb:out_of_range"] == 1
    assert rej["imu:non_finite"] == 2 and rej["imu:bad_shape"] == 1
    assert rej["esc:non_finite"] == 1 and rej["esc:out_of_range"] == 1
    assert np.all(np.isfinite(est.state.x)) and np.all(np.isfinite(est.state.P))


def test_out_of_order_and_stale_measurements_are_rejected(synth_hover_path) -> None:
    log = load_flightlog(synth_hover_path)
    est = _initialised_ekf(log)
    t = est.t_us
    assert not est.push_imu(t, [0, 0, 0], [0, 0, 9.81])                       # same time stamp
    assert not est.push_imu(t - 500, [0, 0, 0], [0, 0, 9.81])                 # going back
    r0 = float(np.linalg.norm(est.state.x[0:3] - ANCHORS[0]))
    assert est.push_range(t - 200_000, 0, r0) is Reason.STALE                 # beyond max_delay_s = 50 ms
    assert est.push_range(t + 500, 0, r0) is Reason.NONE
    est.push_imu(t + 1000, [0, 0, 0], [0, 0, 9.81])                           # applies it
    assert est.push_range(t + 100, 1, r0) is Reason.OUT_OF_ORDER              # older than the applied one
    rej = est.health().rejected
    assert rej["imu:out_of_order"] == 2 and rej["uwb:stale"] == 1 and rej["uwb:out_of_order"] == 1


def test_late_ranges_within_the_delay_window_are_applied_in_time_order(synth_hover_path) -> None:
    # deliver every range 20 ms late and shuffled in pairs: same estimate quality, nothing rejected
    log = load_flightlog(synth_hover_path)
    est = Ekf(config_for_log(log))
    pending: list[tuple[int, int, float]] = []
    k_u = 0
    errs = []
    for k in range(int(np.searchsorted(log.imu_t_us, 15_000_000))):
        t = int(log.imu_t_us[k])
        est.push_esc(t, log.esc_omega_rad_s[k])
        while k_u < len(log.uwb_t_us) and log.uwb_t_us[k_u] <= t:
            pending.append((int(log.uwb_t_us[k_u]), int(log.uwb_anchor[k_u]), float(log.uwb_range_m[k_u])))
            k_u += 1
        due = [p for p in pending if p[0] <= t - 20_000]
        pending = [p for p in pending if p[0] > t - 20_000]
        for p in reversed(due):                                               # newest first within a tick
            est.push_range(*p)
        est.push_imu(t, log.imu_gyro_rad_s[k], log.imu_accel_m_s2[k])
        if t >= 10_000_000 and t % 50_000 == 0:
            pos_t, _, _ = truth_at(log, np.array([t]))
            errs.append(np.linalg.norm(est.state.x[0:3] - pos_t[0]))
    h = est.health()
    assert h.accepted["uwb"] > 2000
    assert h.rejected.get("uwb:out_of_order", 0) <= 0.001 * h.accepted["uwb"]
    assert max(errs) < 0.08


def test_divergence_is_detected_and_the_filter_reset(synth_hover_path) -> None:
    log = load_flightlog(synth_hover_path)
    corrupted = {"done": False}

    def kick(est: Ekf) -> None:
        # at 12 s, teleport the estimate 3 m away with a small covariance: every range is then gated out
        if not corrupted["done"] and est.t_us >= 12_000_000:
            st = est.state
            x = st.x.copy()
            x[0] += 3.0
            est.state = type(st)(x, st.P.copy(), st.q_ref)
            corrupted["done"] = True

    res = replay(log, on_tick=kick, t_end_us=20_000_000)
    assert res.final_health.resets.get(Fault.INNOVATION_FAIL.value) == 1
    err = state_errors(res, log)
    late = err["t_s"] > 16.0
    assert np.all(np.linalg.norm(err["pos"][late], axis=1) < 0.1)


def test_position_bound_violation_resets_the_filter(synth_hover_path) -> None:
    log = load_flightlog(synth_hover_path)
    done = {"k": False}

    def kick(est: Ekf) -> None:
        if not done["k"] and est.t_us >= 12_000_000:
            st = est.state
            x = st.x.copy()
            x[1] = 500.0
            est.state = type(st)(x, st.P.copy(), st.q_ref)
            done["k"] = True

    res = replay(log, on_tick=kick, t_end_us=17_000_000)
    assert res.final_health.resets.get(Fault.POSITION_BOUND.value) == 1
    err = state_errors(res, log)
    assert np.all(np.linalg.norm(err["pos"][err["t_s"] > 14.0], axis=1) < 0.1)


def test_health_summary_is_json_serialisable(hover) -> None:
    _, res = hover
    h = res.final_health
    d = json.loads(json.dumps(h.as_dict()))
    assert d["initialised"] and d["phase"] == "flight" and d["mode"] == "B"
    assert d["active_anchors"] == 5 and len(d["anchors"]) == 5 and h.healthy
    assert d["accepted"]["uwb"] > 5000


def test_uninitialised_filter_reports_not_initialised() -> None:
    est = Ekf(EstimatorConfig())
    assert est.estimate() is None
    h = est.health()
    assert not h.initialised and Flag.NOT_INITIALISED.value in h.flags and est.phase is Phase.UNINITIALISED


def test_landed_override_forces_the_ground_model(synth_hover_path) -> None:
    log = load_flightlog(synth_hover_path)
    est = _initialised_ekf(log)
    est.set_landed(False)
    est.push_imu(est.t_us + 1000, [0, 0, 0], [0, 0, 9.81])
    assert est.phase is Phase.FLIGHT
    est.set_landed(True)
    est.push_imu(est.t_us + 1000, [0, 0, 0], [0, 0, 9.81])
    assert est.phase is Phase.GROUND


def test_touchdown_resets_the_velocity_instead_of_moving_the_position(synth_hover_path) -> None:
    # a descent at 0.25 m/s whose height and vertical speed are strongly correlated (a landing on dead
    # reckoning): at the flight -> ground transition the contact stops the vehicle; the position stays
    from companion.estimation.mm_accel import touchdown, update_zero_velocity
    from companion.estimation.state import EkfState

    log = load_flightlog(synth_hover_path)
    est = _initialised_ekf(log)
    est.set_landed(False)
    est.push_imu(est.t_us + 1000, [0, 0, 0], [0, 0, 9.81])
    assert est.phase is Phase.FLIGHT
    st = est.state
    x, P = st.x.copy(), st.P.copy()
    x[3:6] = (0.0, 0.0, -0.25)
    P[2, 2], P[5, 5] = 0.04, 0.01
    P[2, 5] = P[5, 2] = 0.9 * math.sqrt(P[2, 2] * P[5, 5])
    est.state = EkfState(x, P, st.q_ref)
    # what measuring ρ = 0 instead would do: lift the estimate by Cov(z, ρz) / Var(ρz) · 0.25 ≈ 0.45 m
    measured, _ = update_zero_velocity(est.state, est.params)
    assert measured.x[2] - x[2] > 0.4
    est.set_landed(True)
    est.push_imu(est.t_us + 1000, [0, 0, 0], [0, 0, 9.81])
    assert est.phase is Phase.GROUND
    assert abs(est.state.x[2] - x[2]) < 0.002
    assert np.abs(est.state.x[3:6]).max() < 1e-3
    reset = touchdown(EkfState(x, P, st.q_ref), est.params)
    assert np.all(reset.x[3:6] == 0.0) and np.array_equal(reset.x[[0, 1, 2, 6, 7, 8]], x[[0, 1, 2, 6, 7, 8]])
    assert np.all(reset.P[3:6, [0, 1, 2, 6, 7, 8]] == 0.0) and np.allclose(reset.P, reset.P.T)
    assert np.all(np.linalg.eigvalsh(reset.P) > 0.0)
