"""P6 model structure: constants (T6.1), Jacobians vs finite differences (T6.2), hover gain (T6.3), gate
(T6.4).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from companion.estimation import params as prm
from companion.estimation.attitude import exps, quat_to_matrix
from companion.estimation.ekf import dynamics, jacobians, make_state
from companion.estimation.mm_accel import accel_gain, accel_model
from companion.estimation.mm_uwb import range_prediction, update_range
from companion.estimation.params import EkfParams, GateMode, Mode
from companion.estimation.state import EkfState, Reason, RotorInput, rotor_input
from uwbproto.rotation import quat_from_rotvec

THESIS_P6_PARAMS = Path(__file__).resolve().parents[2] / "data" / "thesis_p6_estimator_parameters.txt"
"""[P6] §6.1 "Estimator parameters", verbatim from the thesis text (provenance in the file's header)."""
HOVER_SPEED = math.sqrt(0.56 * 9.81 / (4 * 6.41e-6))


def _state(rng: np.random.Generator, P_scale: float = 1e-2) -> EkfState:
    a = rng.normal(size=(9, 9))
    q = np.array(quat_from_rotvec(rng.normal(size=3) * 0.4))
    return make_state(rng.normal(size=3), rng.normal(size=3), q, a @ a.T * P_scale)


# ---------------------------------------------------------------------------------------------------- T6.1
def test_thesis_constants_are_the_defaults() -> None:
    p = EkfParams()
    v = p.vehicle
    assert (v.mass_kg, v.kappa_f_N_s2, v.kappa_perp, v.kappa_par) == (0.56, 6.41e-6, -0.00011, -0.00023)
    assert p.gyro_var_rad2_s2 == (0.01, 0.01, 0.25)
    assert p.accel_var_m2_s4 == (9.0, 9.0, 81.0)
    assert p.accel_process_var_m2_s4 == (9.0, 9.0, 9.0)
    assert p.uwb_var_m2 == 0.0625 and p.uwb_gate == 3.0 and p.uwb_gate_mode is GateMode.SQUARED
    assert p.mode is Mode.B and p.nominal_dt_s == 1e-3
    assert prm.THESIS_TWR_REPLY_DELAY_S == 1e-3 and prm.THESIS_TWR_TIMESTAMP_STD_S == 0.17e-9


def test_thesis_constants_match_the_thesis_text() -> None:
    lines = THESIS_P6_PARAMS.read_text(encoding="utf-8").splitlines()
    text = "\n".join(ln for ln in lines if not ln.startswith("#"))    # [P6] §6.1, Eqs. (6.22)-(6.25)
    flat = re.sub(r"\s+", " ", text)
    assert "mass of 0.56 kg" in flat and f"{prm.THESIS_MASS_KG}" == "0.56"
    assert "κ = 6.41 µN s2 rad−2" in flat and prm.THESIS_KAPPA_F_N_S2 == 6.41e-6
    assert "κ⊥ = −0.000 11" in flat and prm.THESIS_KAPPA_PERP == -0.00011
    assert "κ‖ = −0.000 23" in flat and prm.THESIS_KAPPA_PAR == -0.00023
    assert "diag (0.01, 0.01, 0.25) rad2 s−2" in flat and prm.THESIS_GYRO_VAR_RAD2_S2 == (0.01, 0.01, 0.25)
    assert "diag (9, 9, 81) m2s−4" in flat and prm.THESIS_ACCEL_VAR_M2_S4 == (9, 9, 81)
    assert "Var (ηuwb) = 0.0625 m2" in flat and prm.THESIS_UWB_VAR_M2 == 0.0625
    assert "measurement was set to 3" in flat and prm.THESIS_UWB_GATE == 3
    assert "set to 9 I m2/s−4" in flat and prm.THESIS_ACCEL_PROCESS_VAR_M2_S4 == (9, 9, 9)


def test_parameter_validation_names_the_key() -> None:
    with pytest.raises(ValueError, match="uwb_var_m2"):
        EkfParams(uwb_var_m2=-1.0)
    with pytest.raises(ValueError, match="gyro_var_rad2_s2"):
        EkfParams(gyro_var_rad2_s2=(1.0, 2.0))
    with pytest.raises(ValueError, match="kappa_perp"):
        prm.VehicleParams(kappa_perp=0.1)
    with pytest.raises(ValueError, match="anchors"):
        prm.EstimatorConfig(anchors_W_m=np.zeros((3, 2)))
    assert EkfParams(mode="A").mode is Mode.A                 # strings are accepted and converted


# ---------------------------------------------------------------------------------------------------- T6.2
@pytest.mark.parametrize("mode", [Mode.A, Mode.B])
@pytest.mark.parametrize("on_ground", [False, True])
def test_jacobians_match_finite_differences_of_the_dynamics(mode: Mode, on_ground: bool) -> None:
    rng = np.random.default_rng(21)
    params = EkfParams(mode=mode)
    for _ in range(5):
        st = _state(rng)
        gyro = rng.normal(size=3)
        rotors = RotorInput(5.0 + rng.uniform(), 1800.0 + 100 * rng.uniform())
        A, G = jacobians(st, gyro, rotors, params, on_ground=on_ground)
        h = 1e-6
        A_fd = np.zeros((9, 9))
        for j in range(9):
            dx = np.zeros(9)
            dx[j] = h
            A_fd[:, j] = (dynamics(st.x + dx, st.q_ref, gyro, rotors, params, on_ground=on_ground)
                          - dynamics(st.x - dx, st.q_ref, gyro, rotors, params,
                                     on_ground=on_ground)) / (2 * h)
        G_fd = np.zeros((9, 6))
        for j in range(6):
            de = np.zeros(6)
            de[j] = h
            G_fd[:, j] = (dynamics(st.x, st.q_ref, gyro, rotors, params, de, on_ground=on_ground)
                          - dynamics(st.x, st.q_ref, gyro, rotors, params, -de,
                                     on_ground=on_ground)) / (2 * h)
        assert np.allclose(A, A_fd, atol=1e-7)
        assert np.allclose(G, G_fd, atol=1e-7)
    if mode is Mode.B:
        assert np.allclose(A[6:9, 6:9], -0.5 * np.array([[0, -gyro[2], gyro[1]], [gyro[2], 0, -gyro[0]],
                                                          [-gyro[1], gyro[0], 0]]))
    else:
        assert np.all(A[6:9, 6:9] == 0.0)                    # P6: A_δδ = 0


def test_dynamics_attitude_error_is_a_body_rotation() -> None:
    # (6.13): R = R_ref (I + [δ×]); (6.14) uses that R on ρ — compare with R_ref exps(δ) for a small δ.
    rng = np.random.default_rng(22)
    st = _state(rng)
    d = rng.normal(size=3) * 1e-4
    xi = st.x.copy()
    xi[6:9] = d
    pos_dot = dynamics(xi, st.q_ref, np.zeros(3), RotorInput(0, 0), EkfParams())[0:3]
    assert np.allclose(pos_dot, quat_to_matrix(st.q_ref) @ exps(d) @ st.x[3:6], atol=1e-7)


def test_range_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(23)
    st = _state(rng)
    anchor = np.array([4.0, 3.0, 1.7])
    h0, u = range_prediction(st, anchor)
    fd = np.zeros(3)
    for j in range(3):
        dx = np.zeros(9)
        dx[j] = 1e-6
        hp = range_prediction(EkfState(st.x + dx, st.P, st.q_ref), anchor)[0]
        hm = range_prediction(EkfState(st.x - dx, st.P, st.q_ref), anchor)[0]
        fd[j] = (hp - hm) / 2e-6
    assert h0 == pytest.approx(np.linalg.norm(st.x[0:3] - anchor))
    assert np.allclose(u, fd, atol=1e-8)


def test_accelerometer_model_is_linear_with_its_jacobian() -> None:
    rng = np.random.default_rng(24)
    params = EkfParams()
    st = _state(rng)
    rotors = rotor_input(np.full(4, HOVER_SPEED), params.vehicle.kappa_f_N_s2)
    h, c0, H = accel_model(st, rotors, params)
    assert c0 == 3
    dx = rng.normal(size=9) * 0.1
    h2, _, _ = accel_model(EkfState(st.x + dx, st.P, st.q_ref), rotors, params)
    assert np.allclose(np.array(h2) - np.array(h), np.array(H).reshape(3, 3) @ dx[3:6], atol=1e-12)
    assert h[2] == pytest.approx(rotors.thrust_N / params.vehicle.mass_kg + H[8] * st.x[5])


def test_ground_accelerometer_model_matches_finite_differences_in_delta() -> None:
    # On the ground h(δ) = ‖g‖ (R_ref(I + [δ×]))ᵀ e3: the H block g[a×] is its derivative at δ = 0.
    rng = np.random.default_rng(25)
    params = EkfParams()
    st = _state(rng)
    _, c0, H = accel_model(st, RotorInput(0, 0), params, on_ground=True)
    assert c0 == 6
    R = quat_to_matrix(st.q_ref)
    fd = np.zeros((3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-6
        hp = 9.81 * (R @ exps(d)).T @ np.array([0, 0, 1.0])
        hm = 9.81 * (R @ exps(-d)).T @ np.array([0, 0, 1.0])
        fd[:, j] = (hp - hm) / 2e-6
    assert np.allclose(np.array(H).reshape(3, 3), fd, atol=1e-8)


# ---------------------------------------------------------------------------------------------------- T6.3
def test_hover_accelerometer_gain() -> None:
    params = EkfParams()
    rotors = rotor_input(np.full(4, HOVER_SPEED), params.vehicle.kappa_f_N_s2)
    assert rotors.thrust_N == pytest.approx(0.56 * 9.81)
    assert HOVER_SPEED == pytest.approx(463, abs=1)          # ≈ 4420 rpm per rotor ([P6] §6.1)
    gx, gy, gz = accel_gain(rotors, params)
    assert gx == pytest.approx(-0.364, abs=1e-3)
    assert gy == pytest.approx(-0.364, abs=1e-3)
    assert gz == pytest.approx(-0.760, abs=1e-3)


# ---------------------------------------------------------------------------------------------------- T6.4
def _hover_state(pos_std_m: float = 0.02) -> EkfState:
    P = np.diag([pos_std_m**2] * 3 + [0.03**2] * 3 + [np.radians(0.3) ** 2] * 2 + [np.radians(3) ** 2])
    return make_state(np.array([0.0, 0.0, 1.5]), np.zeros(3), np.array([1.0, 0, 0, 0]), P)


@pytest.mark.parametrize("gate_mode", [GateMode.SQUARED, GateMode.SIGMA])
def test_gate_rejects_a_2m_outlier_and_accepts_nominal_ranges(gate_mode: GateMode) -> None:
    params = EkfParams(uwb_gate_mode=gate_mode)
    rng = np.random.default_rng(26)
    st = _hover_state()
    anchors = np.array(prm.P6_DEFAULT_ANCHORS_M)
    accepted = 0
    n = 2000
    for k in range(n):
        a = anchors[k % 5]
        true_range = float(np.linalg.norm(st.x[0:3] - a))
        _, inn = update_range(st, true_range + rng.normal() * 0.025, a, params)
        accepted += inn.accepted
    assert accepted / n >= 0.99
    for a in anchors:
        true_range = float(np.linalg.norm(st.x[0:3] - a))
        st2, inn = update_range(st, true_range + 2.0, a, params)
        assert not inn.accepted and inn.reason is Reason.GATE and inn.test_ratio > 1.0
        assert st2 is st


def test_gate_threshold_is_literal_or_three_sigma() -> None:
    st = _hover_state(pos_std_m=1e-4)
    a = np.array(prm.P6_DEFAULT_ANCHORS_M[0])
    r0 = float(np.linalg.norm(st.x[0:3] - a))
    s = 0.0625 + 1e-8
    for mode, nis in ((GateMode.SQUARED, 3.0), (GateMode.SIGMA, 9.0)):
        p = EkfParams(uwb_gate_mode=mode)
        assert p.uwb_gate_nis == nis
        edge = math.sqrt(nis * s)
        assert update_range(st, r0 + 0.99 * edge, a, p)[1].accepted
        assert not update_range(st, r0 + 1.01 * edge, a, p)[1].accepted
