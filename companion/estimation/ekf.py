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
finiteness check after every step. The predict builds F from its 3×3 blocks in plain floats and does the
two 9×9 products in numpy; the 3×3 algebra is scalar code because numpy's per-call overhead dominates there.

Frames: world W (ENU, z up), body B (FLU, z along thrust), g = (0, 0, −‖g‖).

References
----------
[P6] (6.12)–(6.18), §4–§4.2; `docs/estimation.md` §1 items 2–3 (mode B, discretisation).
[P5] (5.53)–(5.57), (5.85)–(5.104) (EKFA), (5.133)/(5.142) (MEKF equivalence).
"""

from __future__ import annotations

import math
import struct

import numpy as np

from uwbproto.rotation import quat_canonical, quat_mul_rotvec, quat_to_matrix9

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

_SMALL = 1e-3
# Packing a tuple of Python floats with a precompiled struct and viewing the bytes is ~3× cheaper than
# np.array(tuple) for the 9×15 [F | L] block built every prediction (numpy's per-element conversion
# dominates).
_PACK_FL = struct.Struct("135d").pack
_EYE9 = np.eye(9)
_EYE9.setflags(write=False)
#: Flat indices of the δδ block of a 9×9 row-major matrix.
_ATT_BLOCK_FLAT = np.array([60, 61, 62, 69, 70, 71, 78, 79, 80])
_PACK_12 = struct.Struct("12d").pack


def _att_block_flat(n: int) -> list[int]:
    """Flat indices of the δδ block of an n×n row-major matrix (n > 9: the anchor-bias augmented state)."""
    return [(6 + i) * n + 6 + j for i in range(3) for j in range(3)]




class NumericalError(ArithmeticError):
    """Raised when a core step produced a non-finite state or covariance (never propagated)."""


# ----------------------------------------------------------------------------------------------------------
# Scalar helpers (plain floats; the C port writes them the same way)
# ----------------------------------------------------------------------------------------------------------
#: R_WB of a unit quaternion as 9 floats, row major — the one implementation, `uwbproto.rotation`.
quat_to_rotation = quat_to_matrix9


def _poly_s(c0: float, c1: float, c2: float, t0: float, t1: float, t2: float) -> tuple[float, ...]:
    """c0 I + c1 S + c2 S² as 9 floats, S = [t×], S² = t tᵀ − |t|² I."""
    n2 = t0 * t0 + t1 * t1 + t2 * t2
    d = c0 - c2 * n2
    a01, a02, a12 = c2 * t0 * t1, c2 * t0 * t2, c2 * t1 * t2
    return (d + c2 * t0 * t0, -c1 * t2 + a01, c1 * t1 + a02,
            c1 * t2 + a01, d + c2 * t1 * t1, -c1 * t0 + a12,
            -c1 * t1 + a02, c1 * t0 + a12, d + c2 * t2 * t2)


def _exps_half_neg(t0: float, t1: float, t2: float) -> tuple[float, ...]:
    """E = exps(−½ t), the δ-block of T = diag(I₆, exps(−½ δ̂)) (mode B, `docs/estimation.md` §1 item 2), 9 floats."""
    h0, h1, h2 = -0.5 * t0, -0.5 * t1, -0.5 * t2
    a, b = exps_coefficients(math.sqrt(h0 * h0 + h1 * h1 + h2 * h2))
    return _poly_s(1.0, a, b, h0, h1, h2)


def _quat_times_rotvec(q: FloatArray, t0: float, t1: float, t2: float) -> FloatArray:
    """q ⊗ quat(exps(t)), renormalised with w ≥ 0: R_ref ← R_ref exps(δ̂) (the attitude reset, [P6] (6.17))."""
    w, x, y, z = q.tolist()
    return np.array(quat_canonical(quat_mul_rotvec(w, x, y, z, t0, t1, t2)))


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
    veh = params.vehicle
    x = state.x
    gx, gy, gz = imu.gyro_rad_s.tolist() if isinstance(imu.gyro_rad_s, np.ndarray) else imu.gyro_rad_s
    px, py, pz, vx, vy, vz = x[0:6].tolist()
    qw, qx, qy, qz = state.q_ref.tolist()
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_rotation(qw, qx, qy, qz)
    dt = dt_s
    g = veh.gravity_m_s2
    mode_b = params.mode is Mode.B

    # ---- mean -------------------------------------------------------------------------------------------
    # (6.14) ẋ = R_ref ρ
    npx = px + dt * (r00 * vx + r01 * vy + r02 * vz)
    npy = py + dt * (r10 * vx + r11 * vy + r12 * vz)
    npz = pz + dt * (r20 * vx + r21 * vy + r22 * vz)
    # ω × ρ
    cx = gy * vz - gz * vy
    cy = gz * vx - gx * vz
    cz = gx * vy - gy * vx
    if on_ground:
        kp = ka = 0.0
        f_m = 0.0
        gg = 0.0
        acc_proc = params.ground_process_var_m2_s4
    else:
        s_m = rotors.speed_sum_rad_s / veh.mass_kg
        kp = s_m * veh.kappa_perp          # (θ̇Σ/m) κ⊥
        ka = s_m * veh.kappa_par           # (θ̇Σ/m) κ‖
        f_m = rotors.thrust_N / veh.mass_kg
        gg = g
        acc_proc = params.accel_process_var_m2_s4
    # (6.15) ρ̇ = (f/m)e3 + ((θ̇Σ/m)K − [ω×])ρ − ‖g‖ R_refᵀ e3   (R_refᵀe3 = third row of R_ref)
    nvx = vx + dt * (kp * vx - cx - gg * r20)
    nvy = vy + dt * (kp * vy - cy - gg * r21)
    nvz = vz + dt * (f_m + ka * vz - cz - gg * r22)
    # (6.16) δ̂ = Δt ω̂, folded into R_ref right away (reset)
    t0, t1, t2 = dt * gx, dt * gy, dt * gz
    q_new = np.array(quat_canonical(quat_mul_rotvec(qw, qx, qy, qz, t0, t1, t2)))

    # ---- F = T (I + AΔt) --------------------------------------------------------------------------------
    # x row: [I, R Δt, −R[ρ×] Δt]
    a00, a01, a02 = r00 * dt, r01 * dt, r02 * dt
    a10, a11, a12 = r10 * dt, r11 * dt, r12 * dt
    a20, a21, a22 = r20 * dt, r21 * dt, r22 * dt
    b00 = a02 * vy - a01 * vz
    b01 = a00 * vz - a02 * vx
    b02 = a01 * vx - a00 * vy
    b10 = a12 * vy - a11 * vz
    b11 = a10 * vz - a12 * vx
    b12 = a11 * vx - a10 * vy
    b20 = a22 * vy - a21 * vz
    b21 = a20 * vz - a22 * vx
    b22 = a21 * vx - a20 * vy
    # ρ row: [0, I + (K' − [ω×])Δt, −‖g‖[a×]Δt], a = (r20, r21, r22)
    d_kp = 1.0 + kp * dt
    gzd, gyd, gxd = gz * dt, gy * dt, gx * dt
    ga0, ga1, ga2 = gg * dt * r20, gg * dt * r21, gg * dt * r22
    # δ row: [0, 0, F_δδ]
    if mode_b:
        # exps(−½θ)(I − ½[θ×]) = I − c1 S + c2 S², a = sin(φ/2)/(φ/2), b = (1 − cos(φ/2))/(φ/2)²
        phi = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        ea, eb = exps_coefficients(0.5 * phi)
        c1 = 0.5 * (1.0 + ea) - eb * phi * phi / 8.0
        c2 = 0.25 * (ea + eb)
        e00, e01, e02, e10, e11, e12, e20, e21, e22 = _poly_s(1.0, -c1, c2, t0, t1, t2)
    else:
        e00, e01, e02, e10, e11, e12, e20, e21, e22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    # ---- Q = (TG) Σ (TG)ᵀ · scale = L Lᵀ with L = TG √(Σ · scale) (9×6; its position rows are 0) --------
    scale = params.nominal_dt_s * dt if params.q_discretisation is QDiscretisation.DT2 else dt
    v0, v1, v2 = params.gyro_var_rad2_s2
    sg0, sg1, sg2 = math.sqrt(v0 * scale), math.sqrt(v1 * scale), math.sqrt(v2 * scale)
    v0, v1, v2 = acc_proc
    sa0, sa1, sa2 = math.sqrt(v0 * scale), math.sqrt(v1 * scale), math.sqrt(v2 * scale)
    if params.gyro_noise_in_rho:
        # gyro-noise column k of G on ρ: −[ρ×] e_k  (ρ̇ = −[ω×]ρ with ω = z − η  ⇒  ∂ρ̇/∂η = −[ρ×])
        l01, l02 = vz * sg1, -vy * sg2
        l10, l12 = -vz * sg0, vx * sg2
        l20, l21 = vy * sg0, -vx * sg1
    else:
        l01 = l02 = l10 = l12 = l20 = l21 = 0.0
    if mode_b:
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = _exps_half_neg(t0, t1, t2)
    else:
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0

    # F (9×9) and L (9×6) in one array: F = T (I + AΔt), rows as in the docstring
    buf = _PACK_FL(
        1.0, 0.0, 0.0, a00, a01, a02, b00, b01, b02,
        0.0, 1.0, 0.0, a10, a11, a12, b10, b11, b12,
        0.0, 0.0, 1.0, a20, a21, a22, b20, b21, b22,
        0.0, 0.0, 0.0, d_kp, gzd, -gyd, 0.0, ga2, -ga1,
        0.0, 0.0, 0.0, -gzd, d_kp, gxd, -ga2, 0.0, ga0,
        0.0, 0.0, 0.0, gyd, -gxd, 1.0 + ka * dt, ga1, -ga0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e00, e01, e02,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e10, e11, e12,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e20, e21, e22,
        # L
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, l01, l02, sa0, 0.0, 0.0,
        l10, 0.0, l12, 0.0, sa1, 0.0,
        l20, l21, 0.0, 0.0, 0.0, sa2,
        -m00 * sg0, -m01 * sg1, -m02 * sg2, 0.0, 0.0, 0.0,
        -m10 * sg0, -m11 * sg1, -m12 * sg2, 0.0, 0.0, 0.0,
        -m20 * sg0, -m21 * sg1, -m22 * sg2, 0.0, 0.0, 0.0,
    )
    F = np.ndarray((9, 9), np.float64, buf)
    L = np.ndarray((9, 6), np.float64, buf, 648)

    if state.P.shape[0] != 9:
        return _predict_augmented(state, F, L, (npx, npy, npz, nvx, nvy, nvz), q_new, dt, params)
    # ---- P ← F P Fᵀ + Q (5.86), symmetrised, clamped -----------------------------------------------------
    M = np.dot(np.dot(F, state.P), F.T)
    M += np.dot(L, L.T)
    P_new = M + M.T                                     # symmetrise (an in-place M += M.T would alias)
    P_new *= 0.5
    if not (math.isfinite(npx + npy + npz + nvx + nvy + nvz) and math.isfinite(q_new[0])):
        raise NumericalError("predicted mean is not finite")
    x_new = np.array((npx, npy, npz, nvx, nvy, nvz, 0.0, 0.0, 0.0))
    return EkfState(x_new, finalize(P_new, params, ceiling=True), q_new)


def _predict_augmented(state: EkfState, F: FloatArray, L: FloatArray, mean6: tuple[float, ...], q_new: FloatArray,
                       dt: float, params: EkfParams) -> EkfState:
    """The prediction of a state augmented with constant extra states (the anchor biases, `anchor_bias.py`).

    The extra states b are constant with a random walk: F = diag(F₉, I), Q = diag(Q₉, q_b Δt I), so
    P₉₉ ← F₉P₉₉F₉ᵀ + Q₉, P₉b ← F₉P₉b, P_bb ← P_bb + q_b Δt I; the means of b are unchanged.
    """
    P = state.P
    n = P.shape[0]
    P_new = np.empty((n, n))
    M = np.dot(np.dot(F, P[0:9, 0:9]), F.T)
    M += np.dot(L, L.T)
    C = np.dot(F, P[0:9, 9:])
    P_new[0:9, 0:9] = M
    P_new[0:9, 9:] = C
    P_new[9:, 0:9] = C.T
    B = P[9:, 9:] + np.eye(n - 9) * (params.anchor_bias_rw_m2_s * dt)
    P_new[9:, 9:] = B
    P_new += P_new.T
    P_new *= 0.5
    if not (math.isfinite(sum(mean6)) and math.isfinite(q_new[0])):
        raise NumericalError("predicted mean is not finite")
    x_new = np.empty(n)
    x_new[0:6] = mean6
    x_new[6:9] = 0.0
    x_new[9:] = state.x[9:]
    return EkfState(x_new, finalize(P_new, params, ceiling=True), q_new)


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
    if len(idx) == 1:
        c = idx[0]
        hc = h[0]
        PHt = P[:, c] * hc                              # P Hᵀ
        s = hc * PHt[c] + r                             # H P Hᵀ + R
    else:
        PHt = P[:, idx] @ np.asarray(h)
        s = float(np.dot(PHt[list(idx)], h)) + r
    s = float(s)
    if not s > 0.0 or not math.isfinite(s):
        return x, P, s
    x_new = x + PHt * (nu / s)                          # x + K ν
    v = PHt * (1.0 / math.sqrt(s))
    P_new = P - np.outer(v, v)                          # P − K H P
    return x_new, P_new, s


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
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = H
    item = P.item
    n = P.shape[0]                                      # 9, or 9 + A with the anchor-bias states
    k0 = c0 * (n + 1)                                   # flat index of P[c0, c0]
    p00, p10, p11 = item(k0), item(k0 + n), item(k0 + n + 1)
    p20, p21, p22 = item(k0 + 2 * n), item(k0 + 2 * n + 1), item(k0 + 2 * n + 2)
    if h01 == 0.0 and h02 == 0.0 and h10 == 0.0 and h12 == 0.0 and h20 == 0.0 and h21 == 0.0:
        # diagonal H (the flight accelerometer): S = G P_bb G + R
        s00 = h00 * h00 * p00 + r[0]
        s10 = h11 * h00 * p10
        s20 = h22 * h00 * p20
        s11 = h11 * h11 * p11 + r[1]
        s21 = h22 * h11 * p21
        s22 = h22 * h22 * p22 + r[2]
    else:
        p01, p02, p12 = p10, p20, p21                   # P symmetric
        # B = H P_bb, S = B Hᵀ + R
        b00 = h00 * p00 + h01 * p10 + h02 * p20
        b01 = h00 * p01 + h01 * p11 + h02 * p21
        b02 = h00 * p02 + h01 * p12 + h02 * p22
        b10 = h10 * p00 + h11 * p10 + h12 * p20
        b11 = h10 * p01 + h11 * p11 + h12 * p21
        b12 = h10 * p02 + h11 * p12 + h12 * p22
        b20 = h20 * p00 + h21 * p10 + h22 * p20
        b21 = h20 * p01 + h21 * p11 + h22 * p21
        b22 = h20 * p02 + h21 * p12 + h22 * p22
        s00 = b00 * h00 + b01 * h01 + b02 * h02 + r[0]
        s10 = b10 * h00 + b11 * h01 + b12 * h02
        s20 = b20 * h00 + b21 * h01 + b22 * h02
        s11 = b10 * h10 + b11 * h11 + b12 * h12 + r[1]
        s21 = b20 * h10 + b21 * h11 + b22 * h12
        s22 = b20 * h20 + b21 * h21 + b22 * h22 + r[2]
    # Cholesky S = L Lᵀ: L_kk² are the sequential innovation variances
    if not s00 > 0.0:
        raise NumericalError("innovation variance not positive")
    l00 = math.sqrt(s00)
    l10 = s10 / l00
    l20 = s20 / l00
    d11 = s11 - l10 * l10
    if not d11 > 0.0:
        raise NumericalError("innovation variance not positive")
    l11 = math.sqrt(d11)
    l21 = (s21 - l20 * l10) / l11
    d22 = s22 - l20 * l20 - l21 * l21
    if not d22 > 0.0:
        raise NumericalError("innovation variance not positive")
    l22 = math.sqrt(d22)
    # L⁻¹ (lower triangular) and w = L⁻¹ ν
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    n0, n1, n2 = nu
    w0 = n0 * i00
    w1 = (n1 - l10 * w0) * i11
    w2 = (n2 - l20 * w0 - l21 * w1) * i22
    # A = Hᵀ L⁻ᵀ (3×3) and its fourth column A w, so that [W | Kν] = P[:, b] [A | A w] in one product
    a00, a01, a02 = h00 * i00, h00 * i10 + h10 * i11, h00 * i20 + h10 * i21 + h20 * i22
    a10, a11, a12 = h01 * i00, h01 * i10 + h11 * i11, h01 * i20 + h11 * i21 + h21 * i22
    a20, a21, a22 = h02 * i00, h02 * i10 + h12 * i11, h02 * i20 + h12 * i21 + h22 * i22
    A4 = np.ndarray((3, 4), np.float64, _PACK_12(
        a00, a01, a02, a00 * w0 + a01 * w1 + a02 * w2,
        a10, a11, a12, a10 * w0 + a11 * w1 + a12 * w2,
        a20, a21, a22, a20 * w0 + a21 * w1 + a22 * w2))
    WK = np.dot(P[:, c0:c0 + 3], A4)
    W = WK[:, 0:3]
    x_new = x + WK[:, 3]                                # x + Σ K_k ν_k
    P_new = P - np.dot(W, W.T)                          # P − Σ w_k w_kᵀ
    return x_new, P_new, (s00, d11, d22), (w0 * l00, w1 * l11, w2 * l22)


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
    q_new = _quat_times_rotvec(q_ref, t0, t1, t2)
    x[6:9] = 0.0
    if params.mode is Mode.B and params.measurement_reset_cov:
        n = P.shape[0]                                          # 9, or 9 + A (anchor biases: T is I there)
        T = _EYE9.copy() if n == 9 else np.eye(n)               # T = diag(I₆, exps(−½ δ̂))
        h0, h1, h2 = -0.5 * t0, -0.5 * t1, -0.5 * t2
        n2 = h0 * h0 + h1 * h1 + h2 * h2
        if n2 < _SMALL * _SMALL:
            a, b = 1.0 - n2 / 6.0, 0.5 - n2 / 24.0
        else:
            a, b = exps_coefficients(math.sqrt(n2))
        # exps(h) = I + a[h×] + b[h×]², [h×]² = h hᵀ − |h|² I
        d = 1.0 - b * n2
        b01, b02, b12 = b * h0 * h1, b * h0 * h2, b * h1 * h2
        T.put(_ATT_BLOCK_FLAT if n == 9 else _att_block_flat(n), (d + b * h0 * h0, -a * h2 + b01, a * h1 + b02,
                                a * h2 + b01, d + b * h1 * h1, -a * h0 + b12,
                                -a * h1 + b02, a * h0 + b12, d + b * h2 * h2))
        # T P Tᵀ is symmetric to ~1 ulp (not exactly: two products); the next `predict` symmetrises.
        P = np.dot(np.dot(T, P), T.T)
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
    diag = P.diagonal().tolist()
    if not math.isfinite(sum(diag)):
        raise NumericalError("covariance is not finite")
    low = min(diag) < params.min_var
    high = ceiling and max(diag) > params.max_var
    if low or high:
        P = np.array(P)                                 # own a C-contiguous copy
        d = P.reshape(-1)[:: P.shape[0] + 1]            # writable view of the diagonal
        np.clip(d, params.min_var, params.max_var if ceiling else np.inf, out=d)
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
