"""The same filter in straightforward dense numpy: the test oracle and the benchmark baseline.

Everything is built as full matrices from the explicit model in `ekf.dynamics` / `ekf.jacobians`:
F = I + AΔt (9×9), Q = G Σ Gᵀ · scale, P ← F P Fᵀ + Q, the reset as T P Tᵀ with a full 9×9 T, the
accelerometer as one 3-D vector update with an explicit S⁻¹, and every covariance update in Joseph form
P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ. Same equations as the fast core, none of its structure; the tests check
that both agree to ~1e-12 and `bench/bench_estimation.py` reports the speed ratio.
"""

from __future__ import annotations

import math

import numpy as np

from uwbproto.rotation import quat_canonical, quat_from_rotvec, quat_mul

from .attitude import exps, quat_to_matrix
from .ekf import dynamics, jacobians, process_noise_scale
from .params import EkfParams, Mode
from .state import EkfState, FloatArray, ImuSample, Innovation, Reason, RotorInput, innovation_test_ratio, rejected

__all__ = ["predict_dense", "update_accel_dense", "update_range_dense", "reset_dense", "joseph_update"]


def reset_dense(x: FloatArray, P: FloatArray, q: FloatArray, params: EkfParams
                ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """R_ref ← R_ref exps(δ̂), δ̂ ← 0; mode B: P ← T P Tᵀ, T = diag(I₆, exps(−½ δ̂)) (full 9×9 T)."""
    d = x[6:9].copy()
    x = x.copy()
    x[6:9] = 0.0
    q_new = np.array(quat_canonical(quat_mul(q, quat_from_rotvec(d))))
    if params.mode is Mode.B:
        T = np.eye(9)
        T[6:9, 6:9] = exps(-0.5 * d)
        P = T @ P @ T.T
    return x, P, q_new


def predict_dense(state: EkfState, imu: ImuSample, rotors: RotorInput, dt_s: float, params: EkfParams,
                  *, on_ground: bool = False) -> EkfState:
    """(6.14)–(6.17) with dense F, G, Q, then the prediction reset (dense T)."""
    gyro = np.asarray(imu.gyro_rad_s, dtype=float)
    xdot = dynamics(state.x, state.q_ref, gyro, rotors, params, on_ground=on_ground)
    x = state.x + dt_s * xdot
    A, G = jacobians(state, gyro, rotors, params, on_ground=on_ground)
    F = np.eye(9) + A * dt_s
    acc_proc = params.ground_process_var_m2_s4 if on_ground else params.accel_process_var_m2_s4
    Sigma = np.diag(np.concatenate([params.gyro_var_rad2_s2, acc_proc]))
    Q = G @ Sigma @ G.T * process_noise_scale(dt_s, params)
    P = F @ state.P @ F.T + Q
    P = 0.5 * (P + P.T)
    x, P, q = reset_dense(x, P, state.q_ref, params)
    return EkfState(x, P, q)


def joseph_update(x: FloatArray, P: FloatArray, H: FloatArray, nu: FloatArray, R: FloatArray
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Vector Kalman update in Joseph form; returns (x, P, S)."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ nu
    IKH = np.eye(P.shape[0]) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return x, 0.5 * (P + P.T), S


def update_accel_dense(state: EkfState, imu: ImuSample, rotors: RotorInput, dt_s: float, params: EkfParams,
                       *, on_ground: bool = False) -> tuple[EkfState, FloatArray]:
    """(6.18) (or the ground gravity model) as one 3-D update with S⁻¹ and Joseph form; returns S too."""
    veh = params.vehicle
    z = np.asarray(imu.accel_m_s2, dtype=float)
    H = np.zeros((3, 9))
    rate = params.nominal_dt_s / dt_s
    if on_ground:
        R_ref = quat_to_matrix(state.q_ref)
        a = R_ref.T @ np.array([0.0, 0.0, 1.0])
        g = veh.gravity_m_s2
        h = g * a
        H[:, 6:9] = g * np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        R = np.diag(params.ground_accel_var_m2_s4) * rate
    else:
        K = np.diag([veh.kappa_perp, veh.kappa_perp, veh.kappa_par]) * rotors.speed_sum_rad_s / veh.mass_kg
        H[:, 3:6] = K
        h = K @ state.x[3:6] + np.array([0.0, 0.0, rotors.thrust_N / veh.mass_kg])
        R = np.diag(params.accel_var_m2_s4) * rate
    x, P, S = joseph_update(state.x, state.P, H, z - h, R)
    x, P, q = reset_dense(x, P, state.q_ref, params)
    return EkfState(x, P, q), S


def update_range_dense(state: EkfState, range_m: float, anchor_W_m: FloatArray, params: EkfParams
                       ) -> tuple[EkfState, Innovation]:
    """(6.10) with the Mahalanobis gate, Joseph form, dense 1×9 H."""
    if not math.isfinite(range_m):
        return state, rejected(Reason.NON_FINITE)
    d = state.x[0:3] - np.asarray(anchor_W_m, dtype=float)
    h = float(np.linalg.norm(d))
    H = np.zeros((1, 9))
    H[0, 0:3] = d / h
    nu = range_m - h
    S = float((H @ state.P @ H.T)[0, 0]) + params.uwb_var_m2
    ratio = innovation_test_ratio(nu, S, params.uwb_gate_nis)
    if ratio > 1.0:
        return state, Innovation(nu, S, ratio, False, Reason.GATE)
    x, P, _ = joseph_update(state.x, state.P, H, np.array([nu]), np.array([[params.uwb_var_m2]]))
    x, P, q = reset_dense(x, P, state.q_ref, params)
    return EkfState(x, P, q), Innovation(nu, S, ratio, True)
