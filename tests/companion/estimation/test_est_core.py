"""The fast core against the dense reference (filterpy's procedure-form parity template), numerics, NaN
guards.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation import dense
from companion.estimation.attitude import exps
from companion.estimation.ekf import (
    NumericalError,
    finalize,
    make_state,
    predict,
    reset_attitude,
    scalar_update,
    sequential_update3,
)
from companion.estimation.mm_accel import update_accel, update_zero_velocity
from companion.estimation.mm_uwb import update_range
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EkfParams, Mode, QDiscretisation
from companion.estimation.state import EkfState, ImuSample, Reason, StateIdx, rotor_input
from uwbproto.rotation import quat_from_rotvec

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)
HOVER = math.sqrt(0.56 * 9.81 / (4 * 6.41e-6))


def _initial(rng: np.random.Generator) -> EkfState:
    P = np.diag([0.05**2] * 3 + [0.1**2] * 3 + [np.radians(2) ** 2] * 2 + [np.radians(20) ** 2])
    return make_state(np.array([0.3, -0.2, 1.4]), rng.normal(size=3) * 0.5,
                      np.array(quat_from_rotvec(np.array([0.05, -0.03, 0.7]))), P)


def test_state_layout_is_the_c_contract() -> None:
    assert [s.name for s in StateIdx] == ["X", "Y", "Z", "PX", "PY", "PZ", "D0", "D1", "D2", "DIM"]
    assert StateIdx.DIM == 9 and StateIdx.PX == 3 and StateIdx.D0 == 6


@pytest.mark.parametrize("mode", [Mode.A, Mode.B])
@pytest.mark.parametrize("q_disc", [QDiscretisation.DT2, QDiscretisation.PSD])
def test_fast_core_matches_dense_reference_over_2000_steps(mode: Mode, q_disc: QDiscretisation) -> None:
    # Arrange: the same random inputs through both implementations (filterpy test_procedure_form)
    params = EkfParams(mode=mode, q_discretisation=q_disc)
    rng = np.random.default_rng(31)
    fast = slow = _initial(rng)
    dt = 1e-3
    for k in range(2000):
        gyro = rng.normal(size=3) * np.array([0.5, 0.5, 1.0])
        speeds = HOVER * (1.0 + 0.05 * rng.normal(size=4))
        rotors = rotor_input(speeds, params.vehicle.kappa_f_N_s2)
        accel = np.array([0.0, 0.0, rotors.thrust_N / 0.56]) + rng.normal(size=3) * np.array([3, 3, 9])
        imu = ImuSample(gyro, accel)
        on_ground = k < 300
        # Act
        fast = predict(fast, imu, rotors, dt, params, on_ground=on_ground)
        slow = dense.predict_dense(slow, imu, rotors, dt, params, on_ground=on_ground)
        fast, _ = update_accel(fast, imu, rotors, dt, params, on_ground=on_ground)
        slow, _ = dense.update_accel_dense(slow, imu, rotors, dt, params, on_ground=on_ground)
        if k % 5 == 0:
            a = ANCHORS[(k // 5) % 5]
            r = float(np.linalg.norm(fast.x[0:3] - a)) + rng.normal() * 0.05
            fast, inn_f = update_range(fast, r, a, params)
            slow, inn_s = dense.update_range_dense(slow, r, a, params)
            assert inn_f.accepted == inn_s.accepted
            assert inn_f.nu == pytest.approx(inn_s.nu, abs=1e-9) and inn_f.S == pytest.approx(inn_s.S,
                                                                                              rel=1e-9)
        # Assert at every step
        assert np.linalg.norm(fast.x - slow.x) < 1e-9
        assert np.max(np.abs(fast.P - slow.P)) < 1e-11
        assert np.allclose(fast.q_ref, slow.q_ref, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(fast.P) > 0)


def test_sequential_update3_equals_three_scalar_updates() -> None:
    rng = np.random.default_rng(32)
    a = rng.normal(size=(9, 9))
    P = a @ a.T
    x = rng.normal(size=9)
    for c0, H in ((3, (0.3, 0, 0, 0, -0.4, 0, 0, 0, 0.8)), (6, tuple(rng.normal(size=9)))):
        Hm = np.array(H).reshape(3, 3)
        nu = tuple(rng.normal(size=3))
        r = (0.5, 0.7, 2.0)
        x3, P3, s3, nu3 = sequential_update3(x, P, c0, H, nu, r)
        xs, Ps = x, P
        for k in range(3):
            nu_k = nu[k] - Hm[k] @ (xs[c0:c0 + 3] - x[c0:c0 + 3])   # ν at the partly updated estimate
            xs, Ps, s = scalar_update(xs, Ps, (c0, c0 + 1, c0 + 2), tuple(Hm[k]), nu_k, r[k])
            assert s == pytest.approx(s3[k], rel=1e-12)
            assert nu_k == pytest.approx(nu3[k], rel=1e-10, abs=1e-12)
        assert np.allclose(x3, xs, atol=1e-12) and np.allclose(P3, Ps, atol=1e-12)
        # and the vector (batch) update
        xd, Pd, _ = dense.joseph_update(x, P, np.hstack([np.zeros((3, c0)), Hm, np.zeros((3, 6 - c0))]),
                                        np.array(nu), np.diag(r))
        assert np.allclose(x3, xd, atol=1e-12) and np.allclose(P3, Pd, atol=1e-11)


def test_scalar_update_keeps_p_exactly_symmetric_and_matches_joseph() -> None:
    rng = np.random.default_rng(33)
    a = rng.normal(size=(9, 9))
    P = a @ a.T
    P = 0.5 * (P + P.T)
    x = rng.normal(size=9)
    h = (0.6, -0.8, 0.0)
    x1, P1, s = scalar_update(x, P, (0, 1, 2), h, 0.3, 0.0625)
    assert np.array_equal(P1, P1.T)
    H = np.zeros((1, 9))
    H[0, 0:3] = h
    xj, Pj, Sj = dense.joseph_update(x, P, H, np.array([0.3]), np.array([[0.0625]]))
    assert s == pytest.approx(float(Sj[0, 0]))
    assert np.allclose(x1, xj, atol=1e-12) and np.allclose(P1, Pj, atol=1e-11)


def test_range_update_keeps_p_exactly_symmetric() -> None:
    rng = np.random.default_rng(34)
    params = EkfParams(mode=Mode.A)
    st = _initial(rng)
    st2, inn = update_range(st, float(np.linalg.norm(st.x[0:3] - ANCHORS[3])) + 0.1, ANCHORS[3], params)
    assert inn.accepted and np.array_equal(st2.P, st2.P.T)


def test_predict_returns_a_symmetric_positive_definite_covariance() -> None:
    rng = np.random.default_rng(35)
    for mode in Mode:
        st = _initial(rng)
        params = EkfParams(mode=mode)
        rotors = rotor_input(np.full(4, HOVER), params.vehicle.kappa_f_N_s2)
        for _ in range(100):
            st = predict(st, ImuSample(rng.normal(size=3), np.zeros(3)), rotors, 1e-3, params)
            assert np.array_equal(st.P, st.P.T)
            assert np.all(st.x[6:9] == 0.0)
        assert np.all(np.linalg.eigvalsh(st.P) > 0)


def test_mode_b_reset_rotates_the_attitude_block_and_keeps_the_trace() -> None:
    rng = np.random.default_rng(36)
    a = rng.normal(size=(9, 9))
    P = a @ a.T
    d = np.array([0.02, -0.01, 0.03])
    x = np.zeros(9)
    x[6:9] = d
    q = np.array(quat_from_rotvec(np.array([0.1, 0.2, 0.3])))
    xa, Pa, qa = reset_attitude(x.copy(), P.copy(), q, EkfParams(mode=Mode.A))
    xb, Pb, qb = reset_attitude(x.copy(), P.copy(), q, EkfParams(mode=Mode.B))
    assert np.array_equal(Pa, P)                                           # P6: covariance unchanged
    assert np.allclose(qa, qb) and np.all(xa[6:9] == 0) and np.all(xb[6:9] == 0)
    E = exps(-0.5 * d)
    T = np.eye(9)
    T[6:9, 6:9] = E
    assert np.allclose(Pb, T @ P @ T.T, atol=1e-14)
    assert np.isclose(np.trace(Pb), np.trace(P), rtol=1e-14)
    assert np.array_equal(Pb[:6, :6], P[:6, :6])


def test_mode_b_prediction_delta_block_is_the_mekf_transition() -> None:
    # T·F on the δδ block = exps(−½θ)(I − ½[θ×]) = I − [θ×] + O(θ²)  (5.142), θ = ωΔt
    params = EkfParams(mode=Mode.B, gyro_var_rad2_s2=(1e-30, 1e-30, 1e-30))
    P = np.eye(9) * 1e-2
    st = make_state(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), P)
    w = np.array([3.0, -2.0, 1.0])
    dt = 1e-3
    out = predict(st, ImuSample(w, np.zeros(3)), rotor_input(np.zeros(4), 6.41e-6), dt, params,
                  on_ground=True)
    th = w * dt
    S = np.array([[0, -th[2], th[1]], [th[2], 0, -th[0]], [-th[1], th[0], 0]])
    F_dd = exps(-0.5 * th) @ (np.eye(3) - 0.5 * S)
    assert np.allclose(out.P[6:9, 6:9], F_dd @ (1e-2 * np.eye(3)) @ F_dd.T, atol=1e-15)
    assert np.linalg.norm(F_dd - (np.eye(3) - S)) < 1e-5


def test_finalize_clamps_the_diagonal_and_catches_nan() -> None:
    params = EkfParams()
    P = np.diag([1e-20, 1.0, 1e6, 1, 1, 1, 1, 1, 1])
    out = finalize(P.copy(), params, ceiling=True)
    assert out[0, 0] == params.min_var and out[2, 2] == params.max_var and out[1, 1] == 1.0
    out = finalize(P.copy(), params)
    assert out[2, 2] == 1e6                                                  # no ceiling after updates
    bad = np.eye(9)
    bad[4, 4] = np.nan
    with pytest.raises(NumericalError):
        finalize(bad, params)


def test_nan_and_inf_measurements_are_rejected_without_touching_the_state() -> None:
    rng = np.random.default_rng(37)
    params = EkfParams()
    st = _initial(rng)
    rotors = rotor_input(np.full(4, HOVER), params.vehicle.kappa_f_N_s2)
    for bad in (math.nan, math.inf, -math.inf):
        out, inn = update_range(st, bad, ANCHORS[0], params)
        assert out is st and not inn.accepted and inn.reason is Reason.NON_FINITE
        out, inns = update_accel(st, ImuSample(np.zeros(3), np.array([0.0, bad, 9.8])), rotors, 1e-3, params)
        assert out is st and all(i.reason is Reason.NON_FINITE for i in inns)
    out, inn = update_range(st, -1.0, ANCHORS[0], params)
    assert out is st and inn.reason is Reason.OUT_OF_RANGE
    out, inn = update_range(st, 1.0, st.x[0:3] + 1e-6, params)                # on top of the anchor
    assert out is st and inn.reason is Reason.DEGENERATE
    with pytest.raises(NumericalError):
        predict(st, ImuSample(np.array([math.nan, 0, 0]), np.zeros(3)), rotors, 1e-3, params)


def test_ground_models_observe_tilt_and_zero_velocity() -> None:
    params = EkfParams()
    P = np.diag([0.01] * 3 + [0.25] * 3 + [np.radians(10) ** 2] * 3)
    st = make_state(np.zeros(3), np.array([0.3, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), P)
    true_R = exps(np.array([0.05, -0.03, 0.0]))
    f = true_R.T @ np.array([0, 0, 9.81])
    rotors = rotor_input(np.zeros(4), 6.41e-6)
    for _ in range(500):
        st = predict(st, ImuSample(np.zeros(3), f), rotors, 1e-3, params, on_ground=True)
        st, _ = update_accel(st, ImuSample(np.zeros(3), f), rotors, 1e-3, params, on_ground=True)
        st, _ = update_zero_velocity(st, params)
    from companion.estimation.attitude import quat_to_matrix
    est_R = quat_to_matrix(st.q_ref)
    tilt_err = np.linalg.norm((est_R.T @ true_R - np.eye(3))[[2, 2], [0, 1]])
    assert tilt_err < np.radians(0.2)
    assert np.all(np.abs(st.x[3:6]) < 1e-3)
    assert np.sqrt(st.P[8, 8]) > np.radians(9.5)                              # yaw unobservable at rest
