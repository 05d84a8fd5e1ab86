"""UKFA — P5's unscented Kalman filter with an attitude (§2.8) on the P6 model, with the EKF's interface.

`predict`, `update_accel`, `update_zero_velocity` and `update_range` take and return the same `EkfState`
(and the same δ convention at the interface: the body-frame rotation vector of P6, so evaluation and the
runtime treat both filters alike). Internally the attitude error is P5's **Rodrigues** δ, R = R_ref rot(δ):
at δ = 0 the map rotation vector → Rodrigues has Jacobian ½ I, so the covariance is converted with
J = diag(I₆, ½ I₃) on entry and J⁻¹ on exit (exact at the reset point δ = 0).

Algorithm (Mueller, PhD thesis, ETH Zurich 2018, [P5] Sec. 5.5, (5.108)–(5.124), typos corrected):

1. predict: sigma points of (x̂m, P̂m) (5.108)–(5.110), 2n = 18 equally weighted, no central point; each
   propagated through one Euler step of (6.14)–(6.16) with R = R_ref rot(δ[i]) and R_ref fixed (5.111);
2. prediction reset: Procedure 2 on the propagated points (5.112) → R_ref,q; x̂q = Eσ, P̂q = Varσ + Ση
   (5.113)–(5.114), the noise added after the reset; Ση = G Σ Gᵀ · scale (additive, at the mean);
3. update: sigma points regenerated from (x̂q, P̂q) (5.116); ẑ = Eσ(h), P̂z = Varσ(h) + Σζ, P̂xz (5.117)–(5.121);
   L = P̂xz P̂z⁻¹, x̂r = x̂q + L(z − ẑ), P̂r = P̂q − L P̂z Lᵀ (5.122)–(5.124);
4. measurement reset: sigma points of (x̂r, P̂r), Procedure 2; δ̂m then set exactly to 0 [I].

Procedure 1 runs with N_max = 10 and e_min = 10⁻⁹ (Fig. 5.2 caption). The UKFA is ~20× slower than the EKF
in Python; it exists to compare the two filters as [P5] does, not for the 1 kHz runtime.
"""

from __future__ import annotations

import math

import numpy as np

from .attitude import (
    compose_rodrigues,
    quat_from_matrix,
    quat_to_matrix,
    rodrigues_from_rotvec,
    rot_batch,
    sigma_points,
    unscented_reset_full_state,
)
from .ekf import NumericalError, finalize, jacobians, process_noise_scale
from .filter_core import FilterCore
from .params import EkfParams
from .state import EkfState, FloatArray, ImuSample, Innovation, Reason, RotorInput, rejected

__all__ = ["predict", "update_accel", "update_zero_velocity", "update_range", "UKFA_CORE", "N_MAX", "E_MIN"]

N_MAX = 10
E_MIN = 1e-9
_J = np.array([1.0] * 6 + [0.5] * 3)
_JJ = np.outer(_J, _J)
_JJ_INV = 1.0 / _JJ


def _to_rodrigues(P: FloatArray) -> FloatArray:
    return P * _JJ


def _to_rotvec(P: FloatArray) -> FloatArray:
    return P * _JJ_INV


def _sigma(state_x: FloatArray, P_rod: FloatArray) -> FloatArray:
    try:
        return sigma_points(state_x, P_rod)
    except np.linalg.LinAlgError as exc:  # pragma: no cover - eigen fallback inside sigma_points
        raise NumericalError(str(exc)) from None


def _reset(X: FloatArray, q_ref: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Procedure 2 on sigma points X (2n, 9): mean (δ set to 0), Varσ, new R_ref as a quaternion."""
    res = unscented_reset_full_state(X, quat_to_matrix(q_ref), N_MAX, E_MIN)
    x = res.d_post.mean(axis=0)
    e = res.d_post - x
    P = e.T @ e / X.shape[0]
    x[6:9] = 0.0
    q = quat_from_matrix(res.R_ref_post)
    return x, 0.5 * (P + P.T), q


def _attitudes(X: FloatArray, q_ref: FloatArray) -> FloatArray:
    """R = R_ref rot(δ[i]) for every sigma point, (2n, 3, 3)."""
    return quat_to_matrix(q_ref) @ rot_batch(X[:, 6:9])


def predict(state: EkfState, imu: ImuSample, rotors: RotorInput, dt_s: float, params: EkfParams,
            *, on_ground: bool = False) -> EkfState:
    """UKFA prediction (5.108)–(5.114) of one Δt; same arguments and meaning as `ekf.predict`."""
    veh = params.vehicle
    w = np.asarray(imu.gyro_rad_s, dtype=float)
    if not np.all(np.isfinite(w)):
        raise NumericalError("gyro not finite")
    X = _sigma(state.x, _to_rodrigues(state.P))
    R = _attitudes(X, state.q_ref)
    rho = X[:, 3:6]
    pos = X[:, 0:3] + dt_s * np.einsum("nij,nj->ni", R, rho)                           # (6.14)
    rho_dot = -np.cross(w, rho)
    if not on_ground:
        K = np.array([veh.kappa_perp, veh.kappa_perp, veh.kappa_par]) * (rotors.speed_sum_rad_s / veh.mass_kg)
        rho_dot = rho_dot + K * rho - veh.gravity_m_s2 * R[:, 2, :]                    # R⁻¹e3 = 3rd row
        rho_dot[:, 2] += rotors.thrust_N / veh.mass_kg                                  # (6.15)
    d = compose_rodrigues(X[:, 6:9], rodrigues_from_rotvec(w * dt_s))                  # R exps(ωΔt)
    Xp = np.column_stack([pos, rho + dt_s * rho_dot, d])
    x, P, q = _reset(Xp, state.q_ref)                                                   # (5.112)–(5.113)
    _, G = jacobians(state, w, rotors, params, on_ground=on_ground)
    acc_proc = params.ground_process_var_m2_s4 if on_ground else params.accel_process_var_m2_s4
    Sigma = np.concatenate([params.gyro_var_rad2_s2, acc_proc])
    Q = (G * Sigma) @ G.T * process_noise_scale(dt_s, params)
    P = _to_rotvec(P + _to_rodrigues(Q))                                                # (5.114)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(q))):
        raise NumericalError("UKFA prediction not finite")
    return EkfState(x, finalize(0.5 * (P + P.T), params, ceiling=True), q)


def _update(state: EkfState, h_fn, z: FloatArray, R_diag: FloatArray, params: EkfParams,
            gate_nis: float | None) -> tuple[EkfState, FloatArray, FloatArray, bool]:
    """Unscented update (5.116)–(5.124) + measurement reset → (state, ν, diag P̂z, accepted)."""
    X = _sigma(state.x, _to_rodrigues(state.P))
    Z = h_fn(X)                                                                          # (5.117)
    z_hat = Z.mean(axis=0)                                                               # (5.118)
    dZ = Z - z_hat
    dX = X - X.mean(axis=0)
    n2 = X.shape[0]
    Pz = dZ.T @ dZ / n2 + np.diag(R_diag)                                                # (5.119)
    nu = z - z_hat
    if gate_nis is not None:
        nis = float(nu @ np.linalg.solve(Pz, nu))
        if nis > gate_nis:
            return state, nu, np.diag(Pz), False
    Pxz = dX.T @ dZ / n2                                                                 # (5.121)
    L = np.linalg.solve(Pz.T, Pxz.T).T                                                   # (5.122)
    x_r = X.mean(axis=0) + L @ nu                                                        # (5.123)
    P_r = _to_rodrigues(state.P) - L @ Pz @ L.T                                          # (5.124)
    P_r = 0.5 * (P_r + P_r.T)
    x, P, q = _reset(_sigma(x_r, P_r), state.q_ref)                                     # measurement reset
    P = _to_rotvec(P)
    try:
        P = finalize(P, params)
    except NumericalError:
        return state, nu, np.diag(Pz), False
    return EkfState(x, P, q), nu, np.diag(Pz), True


def update_accel(state: EkfState, imu: ImuSample, rotors: RotorInput, dt_s: float, params: EkfParams,
                 *, on_ground: bool = False) -> tuple[EkfState, tuple[Innovation, Innovation, Innovation]]:
    """Accelerometer update, (6.18) in flight or the gravity model on the ground, as one 3-D unscented update.

    The returned innovations are per axis, (ν_j, P̂z_jj) of the vector update (the EKF reports its
    sequential scalar innovations instead).
    """
    z = np.asarray(imu.accel_m_s2, dtype=float)
    if not np.all(np.isfinite(z)):
        bad = rejected(Reason.NON_FINITE)
        return state, (bad, bad, bad)
    veh = params.vehicle
    rate = params.nominal_dt_s / dt_s
    if on_ground:
        g = veh.gravity_m_s2
        q = state.q_ref

        def h_fn(X: FloatArray) -> FloatArray:
            return g * _attitudes(X, q)[:, 2, :]                                           # R⁻¹(0, 0, g)
        R_diag = np.asarray(params.ground_accel_var_m2_s4) * rate
    else:
        K = np.array([veh.kappa_perp, veh.kappa_perp, veh.kappa_par]) * (rotors.speed_sum_rad_s / veh.mass_kg)
        f_m = rotors.thrust_N / veh.mass_kg

        def h_fn(X: FloatArray) -> FloatArray:
            out = X[:, 3:6] * K
            out[:, 2] += f_m
            return out
        R_diag = np.asarray(params.accel_var_m2_s4) * rate
    st, nu, s, ok = _update(state, h_fn, z, R_diag, params, None)
    gate = params.accel_gate_nis
    inn = tuple(Innovation(float(nu[j]), float(s[j]), float(nu[j] ** 2 / (s[j] * gate)), ok,
                           Reason.NONE if ok else Reason.NUMERIC) for j in range(3))
    return st, inn  # type: ignore[return-value]


def update_zero_velocity(state: EkfState, params: EkfParams) -> tuple[EkfState, tuple[Innovation, ...]]:
    """Ground phase: ρ = 0 pseudo-measurement (unscented form of `mm_accel.update_zero_velocity`)."""
    r = params.ground_velocity_var_m2_s2
    st, nu, s, ok = _update(state, lambda X: X[:, 3:6], np.zeros(3), np.full(3, r), params, None)
    return st, tuple(Innovation(float(nu[j]), float(s[j]), 0.0, ok) for j in range(3))


def update_range(state: EkfState, range_m: float, anchor_W_m: FloatArray | tuple[float, float, float],
                 params: EkfParams, *, delay_s: float = 0.0, var_m2: float | None = None
                 ) -> tuple[EkfState, Innovation]:
    """UWB range (6.10), unscented, with the same gate and delay compensation as `mm_uwb.update_range`."""
    if not math.isfinite(range_m):
        return state, rejected(Reason.NON_FINITE)
    if range_m < 0.0 or range_m > params.max_range_m:
        return state, rejected(Reason.OUT_OF_RANGE)
    p = np.asarray(anchor_W_m, dtype=float)
    if np.linalg.norm(state.x[0:3] - p) < params.range_min_distance_m:
        return state, rejected(Reason.DEGENERATE)
    q = state.q_ref

    def h_fn(X: FloatArray) -> FloatArray:
        pos = X[:, 0:3]
        if delay_s:
            pos = pos - delay_s * np.einsum("nij,nj->ni", _attitudes(X, q), X[:, 3:6])
        return np.linalg.norm(pos - p, axis=1)[:, None]

    gate = params.uwb_gate_nis
    st, nu, s, ok = _update(state, h_fn, np.array([range_m]), np.array([params.uwb_var_m2 if var_m2 is None else var_m2]),
                              params, gate)
    ratio = float(nu[0] ** 2 / (s[0] * gate))
    return st, Innovation(float(nu[0]), float(s[0]), ratio, ok, Reason.NONE if ok else Reason.GATE)


UKFA_CORE = FilterCore("ukfa", predict, update_accel, update_zero_velocity, update_range)
