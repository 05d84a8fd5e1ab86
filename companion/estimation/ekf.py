"""The P6 UWB + IMU EKF core: prediction, scalar update, attitude reset, covariance hygiene.

Pure functions over an explicit `EkfState` (see `state.py` for the layout). The measurement models live in
`mm_uwb.py` and `mm_accel.py`; the runtime life cycle (initialisation, ground phase, time ordering,
supervision) in `estimator.py`. The C port mirrors these functions one to one:

=========================  =========================  ==================================================
Python                     C (firmware_port)          what
=========================  =========================  ==================================================
``predict``                ``ekf_predict``            (6.14)–(6.17), F = I + AΔt, Q = GΣGᵀΔt₀Δt, then the
                                                      prediction reset (mode A: P kept; B: T P Tᵀ)
``scalar_update``          ``ekf_scalar_update``      one scalar Kalman update with a sparse H row
``reset_attitude``         ``ekf_reset_attitude``     fold δ̂ into R_ref; mode B also P ← T P Tᵀ
``finalize``               ``ekf_finalize``           clamp the diagonal, NaN/inf check
=========================  =========================  ==================================================

Numerics: sequential scalar updates (no matrix inverse), P −= v vᵀ with v = PHᵀ/√s (exactly
symmetric for symmetric P), symmetrisation after every prediction and mode-B reset, a clamped diagonal and a
finiteness check after every step.

Speed: the arithmetic of `predict`, `scalar_update`, `sequential_update3`, `reset_attitude`, `finalize` (and of
the flight accelerometer and range updates) is in `_kernels.py`, compiled by numba at the first call in a
process and cached on disk; these functions check inputs, allocate the outputs and build the `EkfState`. At
9×9, numpy's per-call overhead was most of the cost: compiled, predict + accelerometer runs at ~10 µs and a
range update at ~4 µs, 25–50× and 15–20× the dense reference (`dense.py`; `docs/estimation.md` §3 has the
figures). Without numba the same kernel source runs interpreted (correct, slower; one log line says so).

Frames: world W (ENU, z up), body B (FLU, z along thrust), g = (0, 0, −‖g‖).

References
----------
[P6] (6.12)–(6.18), §4–§4.2; `docs/estimation.md` §1 items 2–3 (mode B, discretisation).
[P5] (5.53)–(5.57), (5.85)–(5.104) (EKFA), (5.133)/(5.142) (MEKF equivalence).
"""

from __future__ import annotations

import math

import numpy as np

from uwbproto.rotation import quat_to_matrix9

from . import _kernels as _k
from ._kernels import empty as _empty
from .attitude import exps_coefficients
from .params import EkfParams, Mode, QDiscretisation
from .state import EkfState, FloatArray, ImuSample, RotorInput

__all__ = [
    "NumericalError",
    "predict",
    "scalar_update",
    "sequential_update3",
    "reset_attitude",
    "finalize",
    "quat_to_rotation",
    "exps_coefficients",
    "process_noise_scale",
    "dynamics",
    "jacobians",
    "make_state",
]

class NumericalError(ArithmeticError):
    """Raised when a core step produced a non-finite state or covariance (never propagated)."""


# ----------------------------------------------------------------------------------------------------------
# Scalar helpers (plain floats; the C port writes them the same way)
# ----------------------------------------------------------------------------------------------------------
#: R_WB of a unit quaternion as 9 floats, row major — the one implementation, `uwbproto.rotation`.
quat_to_rotation = quat_to_matrix9


def process_noise_scale(dt_s: float, params: EkfParams) -> float:
    """The factor multiplying G Σ Gᵀ: Δt₀Δt (`DT2`, = Δt² at the nominal rate) or Δt (`PSD`)."""
    if params.q_discretisation is QDiscretisation.DT2:
        return params.nominal_dt_s * dt_s
    return dt_s


def make_state(pos_W_m: FloatArray, vel_B_m_s: FloatArray, q_ref: FloatArray, P: FloatArray) -> EkfState:
    """Build an `EkfState` (δ = 0) after checking shapes: (3,), (3,), (4,), (9, 9)."""
    pos = np.asarray(pos_W_m, dtype=float)
    vel = np.asarray(vel_B_m_s, dtype=float)
    q = np.asarray(q_ref, dtype=float)
    P = np.array(P, dtype=float)
    if pos.shape != (3,) or vel.shape != (3,) or q.shape != (4,) or P.shape != (9, 9):
        raise ValueError("make_state: expected shapes (3,), (3,), (4,), (9, 9); "
                         f"got {pos.shape}, {vel.shape}, "
                         f"{q.shape}, {P.shape}")
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or abs(n - 1.0) > 1e-6:
        raise ValueError(f"make_state: q_ref must be a unit quaternion, |q| = {n}")
    x = np.zeros(9)
    x[0:3] = pos
    x[3:6] = vel
    return EkfState(x, 0.5 * (P + P.T), q / n)


# ----------------------------------------------------------------------------------------------------------
# Prediction (6.14)–(6.17) + prediction reset
# ----------------------------------------------------------------------------------------------------------
def predict(state: EkfState, imu: ImuSample, rotors: RotorInput, dt_s: float, params: EkfParams,
            *, on_ground: bool = False) -> EkfState:
    """One prediction step of Δt with the gyro as input, followed by the prediction reset.

    Mean (Euler, [P6] §4.1), at δ̂ = 0:

    * x ← x + Δt R_ref ρ                                                            (6.14)
    * ρ ← ρ + Δt ((f/m) e3 + ((θ̇Σ/m) K_aero − [ω̂×]) ρ − ‖g‖ R_refᵀ e3)             (6.15)
    * δ̂ ← Δt ω̂ (6.16), then R_ref ← R_ref exps(δ̂), δ̂ ← 0                           (6.17) + reset

    Covariance: P ← T (F P Fᵀ + Q) Tᵀ with F = I + AΔt,

    A = [[0, R_ref, −R_ref[ρ×]], [0, (θ̇Σ/m)K_aero − [ω×], −‖g‖[a×]], [0, 0, A_δδ]],  a = R_refᵀe3,

    Q = G Σ Gᵀ · `process_noise_scale`, G = [[0, 0], [−[ρ×], I], [−I, 0]], Σ = diag(Var η_gyro, Var η_a).
    Mode A: A_δδ = 0 and T = I (P6 as published). Mode B: A_δδ = −½[ω×] and T = diag(I₆, exps(−½ δ̂))
    (P5 (5.92), `docs/estimation.md` §1 item 2); T is folded into F and G, which is the same product: T(FPFᵀ + Q)Tᵀ =
    (TF)P(TF)ᵀ + (TG)Σ(TG)ᵀ. Its δδ block T·F = exps(−½θ)(I − ½[θ×]), θ = ωΔt, equals c0 I − c1[θ×] + c2[θ×]².

    Ground phase (`on_ground`): the flight model does not hold (the ground carries the weight), so ρ̇ =
    −[ω̂×]ρ without thrust, drag or gravity and the ρ process noise is `ground_process_var_m2_s4`.

    Parameters
    ----------
    state : EkfState — δ̂ = 0 on entry
    imu : ImuSample — only the gyro is used here, rad/s, body frame
    rotors : RotorInput — thrust f, N and θ̇Σ, rad/s (from the ESC-measured rotor speeds)
    dt_s : float — Δt, s (> 0)
    params : EkfParams

    Returns
    -------
    EkfState — a new state; the input is not modified.

    Raises
    ------
    NumericalError — the result is not finite (the caller resets the filter).
    """
    g = imu.gyro_rad_s
    gx, gy, gz = g.tolist() if isinstance(g, np.ndarray) else g
    P = state.P
    n = P.shape[0]
    x_new, P_new, q_new = _empty(n), _empty((n, n)), _empty(4)
    status = _k.K.predict(state.x, P, state.q_ref, x_new, P_new, q_new, float(gx), float(gy), float(gz),
                        float(rotors.thrust_N), float(rotors.speed_sum_rad_s), float(dt_s), bool(on_ground),
                        _k.packed(params))
    if status:
        raise NumericalError("predicted mean is not finite" if status == 1 else "covariance is not finite")
    return EkfState(x_new, P_new, q_new)


# ----------------------------------------------------------------------------------------------------------
# Scalar update, reset, finalize
# ----------------------------------------------------------------------------------------------------------
def scalar_update(x: FloatArray, P: FloatArray, idx: tuple[int, ...], h: tuple[float, ...], nu: float,
                  r: float) -> tuple[FloatArray, FloatArray, float]:
    """One scalar Kalman update with a sparse measurement row H (nonzeros `h` at columns `idx`).

    s = H P Hᵀ + r;  K = P Hᵀ / s;  x ← x + K ν;  P ← P − K (H P) = P − v vᵀ, v = P Hᵀ/√s.

    The v vᵀ form keeps a symmetric P exactly symmetric (a_i a_j = a_j a_i in IEEE arithmetic), so no
    symmetrisation is needed after it; it is the cheap form of the covariance update (Joseph form
    agrees to rounding, tested). No inverse: s ≥ r > 0 (explicit branch for s ≤ 0).

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n), symmetric
    idx, h : tuples of equal length — the nonzero columns of H and their values
    nu : float — innovation z − h(x̂)
    r : float — measurement variance (> 0)

    Returns
    -------
    x_new, P_new, s : new arrays and the innovation variance. If s ≤ 0 or is not finite, the inputs are
    returned unchanged together with that s (the caller rejects the measurement).
    """
    idx_a = np.array(idx, dtype=np.int64)
    h_a = np.array(h, dtype=np.float64)
    n = P.shape[0]
    x_new, P_new = _empty(n), _empty((n, n))
    s = _k.K.scalar_update(x, P, x_new, P_new, idx_a, h_a, float(nu), float(r))
    if not s > 0.0 or not math.isfinite(s):
        return x, P, float(s)
    return x_new, P_new, float(s)


def sequential_update3(x: FloatArray, P: FloatArray, c0: int, H: tuple[float, ...], nu: tuple[float,
                                                                                              float, float],
                       r: tuple[float, float, float]
                       ) -> tuple[FloatArray, FloatArray, tuple[float, float, float], tuple[float, float,
                                                                                            float]]:
    """Three sequential scalar updates whose H rows act on the same 3-column block [c0, c0 + 3).

    Equal to calling `scalar_update` three times (rows k = 0, 1, 2 of H, diagonal R = diag(r)), computed in
    one pass: with S = H P_bb Hᵀ + diag(r) = L Lᵀ (Cholesky), the sequential gains are the columns of
    W = P[:, b] Hᵀ L⁻ᵀ (the k-th scalar update subtracts w_k w_kᵀ), the sequential innovation variances are
    s_k = L_kk² and the sequential innovations ν_k = L_kk (L⁻¹ν)_k. Used by the accelerometer (6.18) and the
    ground-phase models; the C port may simply loop over `ekf_scalar_update`.

    Parameters
    ----------
    x : ndarray, shape (9,)
    P : ndarray, shape (9, 9), symmetric
    c0 : int — first column of the block (3 for ρ, 6 for δ)
    H : 9 floats — the 3×3 block of the measurement matrix, row major
    nu : 3 floats — innovations z − h(x̂) at the prior (the model is linear in the block)
    r : 3 floats — measurement variances (> 0)

    Returns
    -------
    x_new, P_new, s, nu_seq — new arrays, the sequential innovation variances and innovations.

    Raises
    ------
    NumericalError — S is not positive definite (cannot happen for r > 0 and a PSD P, except by NaN).
    """
    n = P.shape[0]
    x_new, P_new = _empty(n), _empty((n, n))
    s0, s1, s2, n0, n1, n2, ok = _k.K.sequential_update3(x, P, x_new, P_new, int(c0), _floats(H), _floats(nu),
                                                       _floats(r))
    if not ok:
        raise NumericalError("innovation variance not positive")
    return x_new, P_new, (s0, s1, s2), (n0, n1, n2)


def _floats(values) -> tuple[float, ...]:
    """A tuple of Python floats (one compiled specialisation of the kernels, whatever the caller passed)."""
    return tuple(float(v) for v in values)


def reset_attitude(x: FloatArray, P: FloatArray, q_ref: FloatArray, params: EkfParams
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The measurement reset: R_ref ← R_ref exps(δ̂), δ̂ ← 0; mode B also P ← T P Tᵀ, T = diag(I₆, exps(−½δ̂)).

    Mode A leaves P unchanged ([P6] §4). Mode B (`docs/estimation.md` §1 item 2) is P5's (5.92)/(5.102) in
    rotation-vector form (δ_Rodrigues ≈ δ̂/2, so rot(−½ δ_Rodrigues) ≈ exps(−½ δ̂)). Only the δ rows and
    columns change and the trace is preserved (T is orthogonal). T P Tᵀ comes out symmetric to about one ulp; the explicit
    symmetrisation happens once per filter tick, in `predict` (which every tick starts with).

    `EkfParams.measurement_reset_cov = False` skips the covariance rotation here (mode B then corrects P at
    the
    prediction reset only, which is the MEKF-equivalent part (5.142)); P5's remark in App. A.4 says the
    measurement reset matters little for a well-tuned filter, and on the SITL fast rectangle it changes the
    mean
    NEES by < 1 % (docs/estimation.md). Default: True (the EKFA exactly).

    Parameters
    ----------
    x : ndarray, shape (9,) — state mean after an update; an array the caller owns (δ̂ is zeroed in place)
    P : ndarray, shape (9, 9) — its covariance; returned as is (mode A) or as a new array (mode B)
    q_ref : ndarray, shape (4,) — R_ref before the reset (not modified)
    params : EkfParams

    Returns
    -------
    (x, P, q_ref_new)
    """
    t0, t1, t2 = x[6:9].tolist()
    if t0 == 0.0 and t1 == 0.0 and t2 == 0.0:
        return x, P, q_ref
    rotate = params.mode is Mode.B and params.measurement_reset_cov
    if rotate:
        P = np.array(P, dtype=np.float64)                   # a new array; the caller's P is not modified
    q_new = _empty(4)
    _k.K.reset_inplace(x, P, q_ref, q_new, rotate)
    return x, P, q_new


def finalize(P: FloatArray, params: EkfParams, *, ceiling: bool = False) -> FloatArray:
    """Clamp the covariance diagonal to [min_var, max_var] (the ceiling only when `ceiling`) and check it.

    Called after every prediction (ceiling) and update (floor only; updates never raise the diagonal).
    Clamping only the diagonal keeps every |P_ij| ≤ √(P_ii P_jj) bounded for a positive semi-definite P.
    A NaN or inf anywhere in P reaches the diagonal at the next F P Fᵀ, so the diagonal is what is checked
    every step (a full check, `np.isfinite(P).all()`, is in the supervisor).

    Parameters
    ----------
    P : ndarray, shape (9, 9)
    params : EkfParams — `min_var`, `max_var`
    ceiling : bool — also clamp from above (after a prediction)

    Returns
    -------
    ndarray — `P` itself, or a clamped copy

    Raises
    ------
    NumericalError — the diagonal of P contains NaN or inf.
    """
    status = _k.K.finalize_check(P, params.min_var, params.max_var, ceiling)
    if status < 0:
        raise NumericalError("covariance is not finite")
    if status > 0:
        P = np.array(P, dtype=np.float64)                   # own a C-contiguous copy
        _k.K.finalize_inplace(P, params.min_var, params.max_var, ceiling)
    return P


# ----------------------------------------------------------------------------------------------------------
# The model in explicit (dense, slow) form: used by tests (finite differences, T6.2) and the dense baseline
# ----------------------------------------------------------------------------------------------------------
def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def dynamics(xi: FloatArray, q_ref: FloatArray, gyro_rad_s: FloatArray, rotors: RotorInput, params: EkfParams,
             noise: FloatArray | None = None, *, on_ground: bool = False) -> FloatArray:
    """Continuous-time right-hand side dξ/dt of (6.14)–(6.16) at an arbitrary ξ (δ need not be 0).

    `noise` = (η_gyro, η_a), shape (6,): ω = z_gyro − η_gyro, ρ̇ += η_a ([P6] §4.1). Mode A uses δ̇ = ω
    (6.16) literally; mode B the rotation-vector kinematics δ̇ = ω + ½ δ × ω (first order in δ), whose
    Jacobian is A_δδ = −½[ω×] (`docs/estimation.md` §1 item 2).
    """
    from .attitude import quat_to_matrix

    veh = params.vehicle
    eta = np.zeros(6) if noise is None else np.asarray(noise, dtype=float)
    omega = np.asarray(gyro_rad_s, dtype=float) - eta[:3]
    R_ref = quat_to_matrix(q_ref)
    pos_dot = R_ref @ (np.eye(3) + _skew(xi[6:9])) @ xi[3:6]                                # (6.14)
    rho = xi[3:6]
    if on_ground:
        rho_dot = -np.cross(omega, rho)
    else:
        K = np.diag([veh.kappa_perp, veh.kappa_perp, veh.kappa_par])
        e3 = np.array([0.0, 0.0, 1.0])
        rho_dot = (rotors.thrust_N / veh.mass_kg * e3 + (rotors.speed_sum_rad_s / veh.mass_kg * K) @ rho
                   - np.cross(omega, rho)
                   - veh.gravity_m_s2 * (np.eye(3) - _skew(xi[6:9])) @ R_ref.T @ e3)         # (6.15)
    rho_dot = rho_dot + eta[3:6]
    d = xi[6:9]
    delta_dot = omega if params.mode is Mode.A else omega + 0.5 * np.cross(d, omega)          # (6.16)
    return np.concatenate([pos_dot, rho_dot, delta_dot])


def jacobians(state: EkfState, gyro_rad_s: FloatArray, rotors: RotorInput, params: EkfParams,
              *, on_ground: bool = False) -> tuple[FloatArray, FloatArray]:
    """A = ∂f/∂ξ (9×9) and G = ∂f/∂η (9×6) of (6.14)–(6.16) at (ξ̂, R̂_ref), δ̂ = 0 ([P6] §4.1), dense."""
    from .attitude import quat_to_matrix

    veh = params.vehicle
    R = quat_to_matrix(state.q_ref)
    rho = state.x[3:6]
    w = np.asarray(gyro_rad_s, dtype=float)
    a = R.T @ np.array([0.0, 0.0, 1.0])
    A = np.zeros((9, 9))
    A[0:3, 3:6] = R
    A[0:3, 6:9] = -R @ _skew(rho)
    if on_ground:
        A[3:6, 3:6] = -_skew(w)
    else:
        K = np.diag([veh.kappa_perp, veh.kappa_perp, veh.kappa_par])
        A[3:6, 3:6] = rotors.speed_sum_rad_s / veh.mass_kg * K - _skew(w)
        A[3:6, 6:9] = -veh.gravity_m_s2 * _skew(a)
    if params.mode is Mode.B:
        A[6:9, 6:9] = -0.5 * _skew(w)
    G = np.zeros((9, 6))
    if params.gyro_noise_in_rho:
        G[3:6, 0:3] = -_skew(rho)
    G[3:6, 3:6] = np.eye(3)
    G[6:9, 0:3] = -np.eye(3)
    return A, G
