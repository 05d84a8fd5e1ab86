"""The C port's anchor-bias states against the Python reference (companion/estimation/anchor_bias.py).

Core steps on an augmented state (predict, accelerometer, range with and without the bias column, reset,
touchdown) within float32 tolerance, and the calibration flight (sitl/scenarios/anchor_bias_calibration.toml)
replayed through both: the C port meets the same bounds (biases within 30 mm after 60 s, hover mean error ≤ 50 mm
per axis) and follows the reference to a millimetre."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation import ekf, mm_accel, mm_uwb
from companion.estimation.anchor_bias import BIAS0
from companion.estimation.evaluate import evaluate
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EkfParams, EstimatorConfig, ekf_profile
from companion.estimation.replay import config_for_log, replay
from companion.estimation.state import EkfState, ImuSample, RotorInput

fw = pytest.importorskip("firmware_port.backend")

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)
PARAMS = EkfParams(anchor_bias=True, anchor_bias_rw_m2_s=1e-4)


def _state(seed: int, n_bias: int = 5) -> EkfState:
    rng = np.random.default_rng(seed)
    n = BIAS0 + n_bias
    A = rng.normal(size=(n, n)) * 0.1
    P = A @ A.T + np.eye(n) * 0.02
    x = np.zeros(n)
    x[0:3] = (0.3, -0.2, 1.5)
    x[3:6] = rng.normal(size=3) * 0.5
    x[BIAS0:] = rng.normal(size=n_bias) * 0.1
    q = np.array([0.99, 0.05, -0.08, 0.1])
    return EkfState(x, P, q / np.linalg.norm(q))


def _close(c: EkfState, p: EkfState, tol: float = 2e-5) -> None:
    assert c.x.shape == p.x.shape and c.P.shape == p.P.shape
    scale = max(1.0, float(np.max(np.abs(p.P))))
    assert np.max(np.abs(c.x - p.x)) < tol, np.abs(c.x - p.x).max()
    assert np.max(np.abs(c.P - p.P)) < tol * scale, np.abs(c.P - p.P).max()
    assert np.max(np.abs(c.q_ref - p.q_ref)) < 1e-6


@pytest.mark.parametrize("mode", ["A", "B"])
def test_core_steps_on_the_augmented_state_match_the_reference(mode: str) -> None:
    params = PARAMS.replace(mode=mode)
    imu = ImuSample(np.array([0.3, -0.2, 0.1]), np.array([0.4, -0.3, 9.6]))
    rot = RotorInput(0.56 * 9.81, 4 * 463.0)
    st = _state(3)
    _close(fw.predict(st, imu, rot, 1e-3, params), ekf.predict(st, imu, rot, 1e-3, params))
    for on_ground in (False, True):
        c, _ = fw.update_accel(st, imu, rot, 1e-3, params, on_ground=on_ground)
        p, _ = mm_accel.update_accel(st, imu, rot, 1e-3, params, on_ground=on_ground)
        _close(c, p)
    for anchor in range(5):
        z = float(np.linalg.norm(st.x[0:3] - ANCHORS[anchor])) + float(st.x[BIAS0 + anchor]) + 0.03
        for bias_index in (BIAS0 + anchor, None):
            c, ic = fw.update_range(st, z, ANCHORS[anchor], params, delay_s=5e-4, var_m2=0.01, bias_index=bias_index)
            p, ip = mm_uwb.update_range(st, z, ANCHORS[anchor], params, delay_s=5e-4, var_m2=0.01,
                                        bias_index=bias_index)
            assert ic.accepted and ip.accepted and ic.nu == pytest.approx(ip.nu, abs=1e-5)
            assert ic.S == pytest.approx(ip.S, rel=1e-5)
            _close(c, p)
    _close(fw.touchdown(st, params), mm_accel.touchdown(st, params))


@pytest.fixture(scope="module")
def calibration_flight():
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    sc = load_scenario("anchor_bias_calibration")
    log = fly(sc)
    truth = np.array([a.bias_m for a in sc.anchors])
    cfg = config_for_log(log, EstimatorConfig(ekf=ekf_profile("reported", anchor_bias=True,
                                                              anchor_bias_ground_z_m=0.0)))
    return log, truth, fw.replay(log, cfg), replay(log, cfg)


def test_c_port_estimates_the_biases_and_follows_the_reference(calibration_flight) -> None:
    log, truth, c, p = calibration_flight
    assert c.bias_m is not None and c.t_us[-1] >= 59_000_000
    err = c.bias_m[-1] - truth
    assert np.max(np.abs(err)) <= 0.030, err                               # after 60 s, C
    ev = evaluate(c, log, t_start_s=35.0)
    assert np.max(np.abs(np.array(ev.pos.mean))) <= 0.050, ev.pos.mean
    n = min(len(c.t_us), len(p.t_us))
    assert np.array_equal(c.t_us[:n], p.t_us[:n])
    assert np.max(np.abs(c.bias_m[:n] - p.bias_m[:n])) < 0.002             # float32 vs float64 over 60 s
    assert np.max(np.abs(c.x[:n, 0:3] - p.x[:n, 0:3])) < 0.002
    assert np.all(np.abs(c.bias_std_m[:n] - p.bias_std_m[:n]) <= 0.02 * p.bias_std_m[:n] + 1e-4)  # σ to 2 %
    assert c.final_health is not None and c.final_health.resets == {}


def test_c_port_off_keeps_nine_states() -> None:
    est = fw.CEkf(EstimatorConfig(ekf=ekf_profile("reported")))
    assert est.anchor_biases() is None
    bad = EstimatorConfig(ekf=ekf_profile("reported", anchor_bias=True, anchor_bias_rw_m2_s=0.0))
    assert fw.CEkf(bad).anchor_biases() is None                           # valid (rw 0), not yet initialised
