"""Per-anchor range biases as estimated states (`companion/estimation/anchor_bias.py`, docs/estimation.md §4b).

Observability in closed form, the augmented core against the generic scalar update, the setting's validation,
and the calibration flight (sitl/scenarios/anchor_bias_calibration.toml: ±0.15 m biases, two rectangle laps,
then hover) flown once and replayed with and without the bias states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation import ekf, mm_uwb
from companion.estimation.anchor_bias import (
    BIAS0,
    augment,
    augment_fix,
    bias_information,
    ground_reference,
    strip,
    unobservable_bias_directions,
)
from companion.estimation.estimator import Ekf
from companion.estimation.evaluate import evaluate
from companion.estimation.init import multilaterate
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EkfParams, EstimatorConfig, ekf_profile
from companion.estimation.replay import config_for_log, replay
from companion.estimation.state import EkfState, ImuSample, RotorInput

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)
HOVER = np.array([0.0, 0.0, 1.5])
#: the calibration laps end at ~33 s; the hover after them is evaluated from 35 s
HOVER_FROM_S = 35.0


def _random_state(rng: np.random.Generator, n: int) -> EkfState:
    A = rng.normal(size=(n, n)) * 0.1
    P = A @ A.T + np.eye(n) * 1e-3
    x = np.zeros(n)
    x[0:3] = HOVER + rng.normal(size=3) * 0.1
    x[3:6] = rng.normal(size=3) * 0.5
    x[BIAS0:] = rng.normal(size=n - BIAS0) * 0.1
    q = rng.normal(size=4)
    return EkfState(x, P, q / np.linalg.norm(q))


def test_observability_one_position_leaves_three_directions_motion_none() -> None:
    one = unobservable_bias_directions(ANCHORS, [HOVER])
    assert one.shape == (5, 3)                                    # 5 ranges, 3 + 5 unknowns: 3 unobservable
    # a null direction is a position shift d: b_i = −u_iᵀ d leaves every range unchanged
    U = (HOVER - ANCHORS) / np.linalg.norm(HOVER - ANCHORS, axis=1, keepdims=True)
    assert np.allclose(one @ one.T @ (U @ np.array([0.1, -0.2, 0.3])), U @ np.array([0.1, -0.2, 0.3]))
    # a bias common to every anchor is mostly observable at rest (not a position shift)
    common = np.ones(5) / math.sqrt(5.0)
    assert np.linalg.norm(one.T @ common) < 0.8
    # two positions (the floor and the hover point) leave one direction, the four rectangle corners none
    assert unobservable_bias_directions(ANCHORS, [[0, 0, 0.05], HOVER]).shape == (5, 1)
    corners = [[0, 0, 1.5], [4, 0, 1.5], [4, 3, 1.5], [0, 3, 1.5]]
    assert unobservable_bias_directions(ANCHORS, corners).shape == (5, 0)
    J = bias_information(ANCHORS, corners, sigma_m=0.025)
    # one range per anchor and corner at σ 2.5 cm: the weakest bias pattern is known to √(1/λ_min) ≈ 8 cm
    assert 0.05 < 1.0 / math.sqrt(np.linalg.eigvalsh(J)[0]) < 0.12


def test_augmented_prediction_keeps_the_nine_state_block_and_the_biases() -> None:
    rng = np.random.default_rng(7)
    params = EkfParams(anchor_bias=True, anchor_bias_rw_m2_s=1e-4)
    st = _random_state(rng, BIAS0 + 5)
    imu = ImuSample(np.array([0.3, -0.2, 0.1]), np.array([0.1, 0.2, 9.9]))
    rot = RotorInput(0.56 * 9.81, 4 * 463.0)
    dt = 1e-3
    aug = ekf.predict(st, imu, rot, dt, params)
    ref = ekf.predict(strip(st), imu, rot, dt, params)
    assert np.array_equal(aug.x[0:9], ref.x) and np.array_equal(aug.q_ref, ref.q_ref)
    assert np.allclose(aug.P[0:9, 0:9], ref.P, rtol=1e-13, atol=1e-16)
    assert np.array_equal(aug.x[BIAS0:], st.x[BIAS0:])                     # constant biases
    assert np.allclose(aug.P[BIAS0:, BIAS0:], st.P[BIAS0:, BIAS0:] + np.eye(5) * 1e-4 * dt, atol=1e-16)
    # Cov(ξ, b) ← F Cov(ξ, b), F = I + AΔt exactly in mode A (T = I): the dense Jacobian of (6.14)–(6.16)
    pa = params.replace(mode="A")
    aug_a = ekf.predict(st, imu, rot, dt, pa)
    A, _ = ekf.jacobians(strip(st), imu.gyro_rad_s, rot, pa)
    assert np.allclose(aug_a.P[0:9, BIAS0:], (np.eye(9) + A * dt) @ st.P[0:9, BIAS0:], rtol=1e-12, atol=1e-15)
    assert np.array_equal(aug_a.P, aug_a.P.T)


@pytest.mark.parametrize("anchor", [0, 3])
def test_biased_range_update_is_the_scalar_update_with_the_bias_column(anchor: int) -> None:
    rng = np.random.default_rng(11 + anchor)
    params = EkfParams(anchor_bias=True)
    st = _random_state(rng, BIAS0 + 5)
    st = EkfState(st.x, st.P + np.eye(BIAS0 + 5) * 0.05, st.q_ref)          # a wide P: the gate accepts
    p = ANCHORS[anchor]
    d = st.x[0:3] - p
    h = float(np.linalg.norm(d))
    z = h + float(st.x[BIAS0 + anchor]) + 0.05
    new, inn = mm_uwb.update_range(st, z, p, params, bias_index=BIAS0 + anchor)
    assert inn.accepted
    u = d / h
    x_ref, P_ref, s = ekf.scalar_update(st.x, st.P, (0, 1, 2, BIAS0 + anchor), (*u.tolist(), 1.0),
                                        z - h - float(st.x[BIAS0 + anchor]), params.uwb_var_m2)
    assert inn.S == pytest.approx(s, rel=1e-12) and inn.nu == pytest.approx(0.05, abs=1e-12)
    x_ref, P_ref, q_ref = ekf.reset_attitude(x_ref.copy(), P_ref, st.q_ref, params)   # then the measurement reset
    assert np.allclose(new.x, x_ref, atol=1e-12) and np.allclose(new.P, P_ref, atol=1e-12)
    assert np.allclose(new.q_ref, q_ref, atol=1e-14)
    # without bias_index the same call is the 9-state model on the first nine states
    plain, inn9 = mm_uwb.update_range(strip(st), z, p, params)
    assert inn9.nu == pytest.approx(0.05 + float(st.x[BIAS0 + anchor]), abs=1e-12)
    assert plain.x.shape == (9,)


def test_the_setting_selects_the_state_and_is_validated() -> None:
    cfg_off = EstimatorConfig(ekf=ekf_profile("reported"))
    cfg_on = EstimatorConfig(ekf=ekf_profile("reported", anchor_bias=True))
    assert EkfParams().anchor_bias is False                               # the thesis defaults: off
    est_off, est_on = Ekf(cfg_off), Ekf(cfg_on)
    assert est_off.anchor_biases() is None and est_on.anchor_biases() is None  # before initialisation
    with pytest.raises(ValueError, match="EKF core only"):
        Ekf(cfg_on, filter="ukfa")
    for bad in ({"anchor_bias_std_m": 0.0}, {"anchor_bias_std_m": math.nan}, {"anchor_bias_rw_m2_s": -1.0},
                {"anchor_bias": "yes"}, {"anchor_bias_ground_z_m": math.inf}, {"anchor_bias_ground_std_m": 0.0}):
        with pytest.raises(ValueError):
            EkfParams(**bad)
    with pytest.raises(ValueError):
        augment(_random_state(np.random.default_rng(1), BIAS0 + 5), 5, EkfParams())  # already augmented


def test_ground_reference_fixes_z_and_moves_the_correlated_biases() -> None:
    st = _random_state(np.random.default_rng(5), BIAS0 + 5)
    assert ground_reference(st, EkfParams(anchor_bias=True)) is st            # unknown ground height: unchanged
    params = EkfParams(anchor_bias=True, anchor_bias_ground_z_m=0.0, anchor_bias_ground_std_m=0.01)
    new = ground_reference(st, params)
    assert abs(new.x[2]) < abs(st.x[2]) and new.P[2, 2] < 1e-4              # z pulled to the floor, σ ≤ 1 cm
    k = st.P[BIAS0:, 2] / (st.P[2, 2] + 1e-4)
    assert np.allclose(new.x[BIAS0:] - st.x[BIAS0:], k * (0.0 - st.x[2]), atol=1e-12)  # through Cov(b, z)


def test_fix_from_biased_ranges_carries_the_bias_correlation() -> None:
    b = np.array([0.15, -0.15, 0.15, -0.15, 0.15])
    for x_true in (np.array([0.0, 0.0, 1.5]), np.array([1.0, -1.0, 0.8])):
        r = np.linalg.norm(ANCHORS - x_true, axis=1) + b
        ml = multilaterate(ANCHORS, r, sigma_m=0.025)
        assert ml.ok
        P9 = np.eye(9) * 1e-4
        P9[0:3, 0:3] = ml.cov_m2
        st = EkfState(np.concatenate([ml.pos_W_m, np.zeros(6)]), P9, np.array([1.0, 0, 0, 0]))
        params = EkfParams(anchor_bias=True, anchor_bias_std_m=0.2)
        aug = augment_fix(st, 5, params, ANCHORS, [0, 1, 2, 3, 4])
        e_x = ml.pos_W_m - x_true
        # first order: e_x = −G e_b with e_b = b̂ − b = −b; the gain recovers it from the correlation
        G = -aug.P[0:3, BIAS0:] / 0.04
        assert np.allclose(G @ b, e_x, atol=0.02)
        # the start is consistent: the fix's error is inside its 3σ (it was not with the fix's own σ alone)
        nees = float(e_x @ np.linalg.solve(aug.P[0:3, 0:3], e_x))
        assert nees < 14.2                                                 # χ²₃ 99.7 %
        assert np.all(np.linalg.eigvalsh(aug.P) > 0.0)


@pytest.fixture(scope="module")
def calibration_flight():
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    sc = load_scenario("anchor_bias_calibration")
    log = fly(sc)
    truth = np.array([a.bias_m for a in sc.anchors])
    on = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile("reported", anchor_bias=True,
                                                                          anchor_bias_ground_z_m=0.0))))
    off = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile("reported"))))
    return log, truth, on, off


def test_calibration_flight_estimates_the_biases_and_removes_the_mean_error(calibration_flight) -> None:
    log, truth, on, off = calibration_flight
    assert truth.tolist() == [0.15, -0.15, 0.15, -0.15, 0.15]
    assert on.bias_m is not None and on.t_us[-1] >= 59_000_000 and off.bias_m is None
    err_b = on.bias_m[-1] - truth                                          # after 60 s
    assert np.max(np.abs(err_b)) <= 0.030, err_b
    k = int(np.searchsorted(on.t_us, 35_000_000))                          # already after the laps
    assert np.max(np.abs(on.bias_m[k] - truth)) <= 0.030
    assert np.all(on.bias_std_m[-1] < 0.02)                                # and it knows it
    ev_on = evaluate(on, log, t_start_s=HOVER_FROM_S)
    ev_off = evaluate(off, log, t_start_s=HOVER_FROM_S)
    assert np.max(np.abs(ev_on.pos.mean)) <= 0.050, ev_on.pos.mean         # per axis, m
    assert max(ev_on.pos.std) <= 0.025
    assert np.max(np.abs(ev_off.pos.mean)) > 0.10, ev_off.pos.mean          # what the bias-free filter makes of it
    assert on.final_health is not None and on.final_health.resets == {}


def test_runtime_setting_reaches_the_filter_and_bad_values_are_refused(tmp_path) -> None:
    from companion.runtime.config import ConfigError, EstimatorSettings, load_config
    from companion.runtime.estimators import estimator_config

    assert EstimatorSettings().anchor_bias is False                         # off by default (docs/estimation.md §4b)
    good = tmp_path / "on.toml"
    good.write_text("[estimator]\nanchor_bias = true\n")
    assert estimator_config(load_config(good)).ekf.anchor_bias is True
    assert math.isnan(estimator_config(load_config(good)).ekf.anchor_bias_ground_z_m)  # no ground reference
    good.write_text("[estimator]\nanchor_bias = true\nanchor_bias_ground_z_m = 0.25\n")
    assert estimator_config(load_config(good)).ekf.anchor_bias_ground_z_m == 0.25
    for text in ("[estimator]\nanchor_bias = 1\n", '[estimator]\nanchor_bias = true\nfilter = "ukfa"\n',
                 "[estimator]\nanchor_bias_ground_z_m = inf\n", '[estimator]\nanchor_bias_ground_z_m = "floor"\n',
                 "[estimator]\nanchor_bias_ground_z_m = nan\n",
                 "[estimator]\nanchor_bias_ground_z_m = 5000.0\n"):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match="anchor_bias"):
            load_config(bad)
