"""Compiled kernels of the EKF's hot paths (numba): prediction, the accelerometer's three sequential updates,
the range update, the attitude reset and the covariance hygiene.

The public functions (`ekf.predict`, `ekf.scalar_update`, `ekf.sequential_update3`, `ekf.reset_attitude`,
`ekf.finalize`, `mm_accel.update_accel`, `mm_uwb.update_range`) are thin wrappers over these: they check the
inputs, pick the parameters and build the `EkfState` and `Innovation` values; the arithmetic is here, once.
Kernels take and return float64 arrays, floats and ints (no objects); the parameters they need travel as one
float64 vector (`packed`). They cover the 9-state covariance and the anchor-bias augmented one (n > 9, the
biases constant with a random walk, `anchor_bias.py`).

Why compiled: at 9×9, numpy's per-call overhead (~1 µs per call, a few dozen calls per filter step) is most of
the cost; the same loops compiled run in a few hundred nanoseconds. The source stays plain Python: without
numba the kernels run interpreted (`NUMBA_DISABLE_JIT=1` does the same on purpose), correct but slow — ~0.9 ms
per predict + accelerometer step, ~90× the compiled time and ~2.5× the dense reference, barely real time at
1 kHz — and one log line says so. Arithmetic is IEEE double without fast-math; results differ from the numpy
formulation of the same equations at rounding level only (the summation order of the 9×9 products;
`docs/estimation.md` §3 has the measured bound over a replayed flight).

Start-up: the first kernel call in a process compiles all of them (10–12 CPU s) and, with ``cache=True``,
stores the machine code under ``companion/estimation/__pycache__`` — every later process (a flight, a
pytest-xdist worker) loads it in ~0.8 CPU s, 0.4 s of which is numba's import. ``NUMBA_CACHE_DIR``, when set,
takes precedence; where neither is writable numba uses its user-wide cache directory, and where nothing is,
the kernels are compiled in every process (one log line says so). The cache is keyed on this file's time
stamp: the helpers compiled into the kernels from `uwbproto.rotation` (quaternion product, canonical form,
R(q)) and `attitude.exps_coefficients` are not tracked, so after editing those, touch this file (or delete
the ``*.nbi``/``*.nbc`` files) to recompile.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from uwbproto.rotation import quat_canonical, quat_mul_rotvec, quat_to_matrix9

from .attitude import exps_coefficients
from .params import EkfParams, Mode, QDiscretisation

_log = logging.getLogger(__name__)

# The helpers from other modules the kernels call; `_compile` replaces these names by their compiled versions
# (numba resolves a kernel's globals when it compiles it).
_q2m = quat_to_matrix9
_qmul_rotvec = quat_mul_rotvec
_qcanon = quat_canonical
_exps_ab = exps_coefficients
_HELPERS = {"_q2m": quat_to_matrix9, "_qmul_rotvec": quat_mul_rotvec, "_qcanon": quat_canonical,
            "_exps_ab": exps_coefficients}

_SMALL = 1e-3
#: The wrappers allocate the kernels' outputs (numba's boxing of an array it allocated costs ~1.5 µs).
empty = np.empty

# ---------------------------------------------------------------------------------------------- parameters
#: Layout of the packed parameter vector.
(_MASS, _KPERP, _KPAR, _G, _DT0, _QDT2, _GV0, _GV1, _GV2, _AP0, _AP1, _AP2, _GP0, _GP1, _GP2, _MODE_B,
 _GYRO_RHO, _BIAS_RW, _MIN_VAR, _MAX_VAR, _RESET_COV, _UWB_VAR, _GATE, _MIN_DIST, _AV0, _AV1, _AV2,
 _MAX_RANGE, _GAV0, _GAV1, _GAV2, _GVEL, _NPACK) = range(33)

_packed_cache: dict[int, tuple[EkfParams, np.ndarray]] = {}


def packed(params: EkfParams) -> np.ndarray:
    """The float64 vector of the parameters the kernels read (built once per `EkfParams` object)."""
    hit = _packed_cache.get(id(params))
    if hit is not None and hit[0] is params:
        return hit[1]
    veh = params.vehicle
    pp = np.empty(_NPACK)
    pp[_MASS], pp[_KPERP], pp[_KPAR], pp[_G] = veh.mass_kg, veh.kappa_perp, veh.kappa_par, veh.gravity_m_s2
    pp[_DT0] = params.nominal_dt_s
    pp[_QDT2] = 1.0 if params.q_discretisation is QDiscretisation.DT2 else 0.0
    pp[_GV0:_GV2 + 1] = params.gyro_var_rad2_s2
    pp[_AP0:_AP2 + 1] = params.accel_process_var_m2_s4
    pp[_GP0:_GP2 + 1] = params.ground_process_var_m2_s4
    pp[_MODE_B] = 1.0 if params.mode is Mode.B else 0.0
    pp[_GYRO_RHO] = 1.0 if params.gyro_noise_in_rho else 0.0
    pp[_BIAS_RW] = params.anchor_bias_rw_m2_s
    pp[_MIN_VAR], pp[_MAX_VAR] = params.min_var, params.max_var
    pp[_RESET_COV] = 1.0 if (params.mode is Mode.B and params.measurement_reset_cov) else 0.0
    pp[_UWB_VAR], pp[_GATE], pp[_MIN_DIST] = params.uwb_var_m2, params.uwb_gate_nis, params.range_min_distance_m
    pp[_AV0:_AV2 + 1] = params.accel_var_m2_s4
    pp[_MAX_RANGE] = params.max_range_m
    pp[_GAV0:_GAV2 + 1] = params.ground_accel_var_m2_s4
    pp[_GVEL] = params.ground_velocity_var_m2_s2
    if len(_packed_cache) > 64:                           # params objects are few; never grow without bound
        _packed_cache.clear()
    _packed_cache[id(params)] = (params, pp)
    return pp


# ---------------------------------------------------------------------------------------------- 3×3 helpers
def poly_s(c0, c1, c2, t0, t1, t2):
    """c0 I + c1 S + c2 S² as 9 floats, S = [t×], S² = t tᵀ − |t|² I."""
    n2 = t0 * t0 + t1 * t1 + t2 * t2
    d = c0 - c2 * n2
    a01, a02, a12 = c2 * t0 * t1, c2 * t0 * t2, c2 * t1 * t2
    return (d + c2 * t0 * t0, -c1 * t2 + a01, c1 * t1 + a02,
            c1 * t2 + a01, d + c2 * t1 * t1, -c1 * t0 + a12,
            -c1 * t1 + a02, c1 * t0 + a12, d + c2 * t2 * t2)


def exps_half_neg(t0, t1, t2):
    """exps(−½ t), the δ-block of T = diag(I₆, exps(−½ δ̂)) (mode B, `docs/estimation.md` §1 item 2), 9 floats."""
    h0, h1, h2 = -0.5 * t0, -0.5 * t1, -0.5 * t2
    a, b = _exps_ab(math.sqrt(h0 * h0 + h1 * h1 + h2 * h2))
    return poly_s(1.0, a, b, h0, h1, h2)


# ---------------------------------------------------------------------------------------- covariance hygiene
def finalize_check(P, min_var, max_var, ceiling):
    """−1: the diagonal has a NaN/inf; 1: some diagonal entry is outside the clamp bounds; 0: P is fine."""
    n = P.shape[0]
    s = 0.0
    for i in range(n):
        s += P[i, i]
    if not math.isfinite(s):
        return -1
    for i in range(n):
        d = P[i, i]
        if d < min_var or (ceiling and d > max_var):
            return 1
    return 0


def finalize_inplace(P, min_var, max_var, ceiling):
    """Clamp the diagonal of P in place to [min_var, max_var] (the ceiling only when `ceiling`); False if not
    finite (then P is left as it is)."""
    n = P.shape[0]
    s = 0.0
    for i in range(n):
        s += P[i, i]
    if not math.isfinite(s):
        return False
    for i in range(n):
        d = P[i, i]
        if d < min_var:
            P[i, i] = min_var
        elif ceiling and d > max_var:
            P[i, i] = max_var
    return True


# ------------------------------------------------------------------------------------------- attitude reset
def reset_inplace(x, P, q, q_out, rotate_cov):
    """R_ref ← R_ref exps(δ̂), δ̂ ← 0 (x in place, the new R_ref into q_out); with `rotate_cov` also P ← T P Tᵀ in
    place, T = diag(I₆, exps(−½ δ̂), I). δ̂ = 0: q_out = q, P unchanged."""
    t0, t1, t2 = x[6], x[7], x[8]
    if t0 == 0.0 and t1 == 0.0 and t2 == 0.0:
        for i in range(4):
            q_out[i] = q[i]
        return
    q_out[0], q_out[1], q_out[2], q_out[3] = _qcanon(_qmul_rotvec(q[0], q[1], q[2], q[3], t0, t1, t2))
    x[6] = 0.0
    x[7] = 0.0
    x[8] = 0.0
    if rotate_cov:
        h0, h1, h2 = -0.5 * t0, -0.5 * t1, -0.5 * t2
        n2 = h0 * h0 + h1 * h1 + h2 * h2
        if n2 < _SMALL * _SMALL:
            a, b = 1.0 - n2 / 6.0, 0.5 - n2 / 24.0
        else:
            a, b = _exps_ab(math.sqrt(n2))
        e00, e01, e02, e10, e11, e12, e20, e21, e22 = poly_s(1.0, a, b, h0, h1, h2)
        n = P.shape[0]
        for j in range(n):                                 # rows 6..8 ← E P[6:9, :]
            p0, p1, p2 = P[6, j], P[7, j], P[8, j]
            P[6, j] = e00 * p0 + e01 * p1 + e02 * p2
            P[7, j] = e10 * p0 + e11 * p1 + e12 * p2
            P[8, j] = e20 * p0 + e21 * p1 + e22 * p2
        for i in range(n):                                 # columns 6..8 ← P[:, 6:9] Eᵀ
            p0, p1, p2 = P[i, 6], P[i, 7], P[i, 8]
            P[i, 6] = e00 * p0 + e01 * p1 + e02 * p2
            P[i, 7] = e10 * p0 + e11 * p1 + e12 * p2
            P[i, 8] = e20 * p0 + e21 * p1 + e22 * p2


# -------------------------------------------------------------------------------------------------- predict
def predict(x, P, q, x_new, P_new, q_new, gx, gy, gz, thrust_N, speed_sum_rad_s, dt, on_ground, pp):
    """`ekf.predict` (its docstring has the equations) into x_new, P_new, q_new (allocated by the caller: numba's
    boxing of arrays it allocates costs more than the step itself). Status 0 ok, 1 mean not finite, 2 covariance
    not finite."""
    px, py, pz, vx, vy, vz = x[0], x[1], x[2], x[3], x[4], x[5]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _q2m(qw, qx, qy, qz)
    mode_b = pp[_MODE_B] != 0.0
    mass = pp[_MASS]
    # ---- mean: (6.14) ẋ = R_ref ρ
    npx = px + dt * (r00 * vx + r01 * vy + r02 * vz)
    npy = py + dt * (r10 * vx + r11 * vy + r12 * vz)
    npz = pz + dt * (r20 * vx + r21 * vy + r22 * vz)
    cx = gy * vz - gz * vy                                 # ω × ρ
    cy = gz * vx - gx * vz
    cz = gx * vy - gy * vx
    if on_ground:
        kp = 0.0
        ka = 0.0
        f_m = 0.0
        gg = 0.0
        ap0, ap1, ap2 = pp[_GP0], pp[_GP1], pp[_GP2]
    else:
        s_m = speed_sum_rad_s / mass
        kp = s_m * pp[_KPERP]                              # (θ̇Σ/m) κ⊥
        ka = s_m * pp[_KPAR]                               # (θ̇Σ/m) κ‖
        f_m = thrust_N / mass
        gg = pp[_G]
        ap0, ap1, ap2 = pp[_AP0], pp[_AP1], pp[_AP2]
    # (6.15) ρ̇ = (f/m)e3 + ((θ̇Σ/m)K − [ω×])ρ − ‖g‖ R_refᵀ e3
    nvx = vx + dt * (kp * vx - cx - gg * r20)
    nvy = vy + dt * (kp * vy - cy - gg * r21)
    nvz = vz + dt * (f_m + ka * vz - cz - gg * r22)
    # (6.16) δ̂ = Δt ω̂, folded into R_ref (reset)
    t0, t1, t2 = dt * gx, dt * gy, dt * gz
    q_new[0], q_new[1], q_new[2], q_new[3] = _qcanon(_qmul_rotvec(qw, qx, qy, qz, t0, t1, t2))

    # ---- F = T (I + AΔt)
    F = np.zeros((9, 9))
    for i in range(6):
        F[i, i] = 1.0
    a00, a01, a02 = r00 * dt, r01 * dt, r02 * dt
    a10, a11, a12 = r10 * dt, r11 * dt, r12 * dt
    a20, a21, a22 = r20 * dt, r21 * dt, r22 * dt
    F[0, 3], F[0, 4], F[0, 5] = a00, a01, a02
    F[1, 3], F[1, 4], F[1, 5] = a10, a11, a12
    F[2, 3], F[2, 4], F[2, 5] = a20, a21, a22
    F[0, 6], F[0, 7], F[0, 8] = a02 * vy - a01 * vz, a00 * vz - a02 * vx, a01 * vx - a00 * vy
    F[1, 6], F[1, 7], F[1, 8] = a12 * vy - a11 * vz, a10 * vz - a12 * vx, a11 * vx - a10 * vy
    F[2, 6], F[2, 7], F[2, 8] = a22 * vy - a21 * vz, a20 * vz - a22 * vx, a21 * vx - a20 * vy
    # ρ row: [0, I + (K' − [ω×])Δt, −‖g‖[a×]Δt], a = (r20, r21, r22)
    d_kp = 1.0 + kp * dt
    gzd, gyd, gxd = gz * dt, gy * dt, gx * dt
    ga0, ga1, ga2 = gg * dt * r20, gg * dt * r21, gg * dt * r22
    F[3, 3], F[3, 4], F[3, 5], F[3, 6], F[3, 7], F[3, 8] = d_kp, gzd, -gyd, 0.0, ga2, -ga1
    F[4, 3], F[4, 4], F[4, 5], F[4, 6], F[4, 7], F[4, 8] = -gzd, d_kp, gxd, -ga2, 0.0, ga0
    F[5, 3], F[5, 4], F[5, 5], F[5, 6], F[5, 7], F[5, 8] = gyd, -gxd, 1.0 + ka * dt, ga1, -ga0, 0.0
    # δ row: [0, 0, F_δδ]; mode B: exps(−½θ)(I − ½[θ×]) = I − c1 S + c2 S²
    if mode_b:
        phi = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        ea, eb = _exps_ab(0.5 * phi)
        c1 = 0.5 * (1.0 + ea) - eb * phi * phi / 8.0
        c2 = 0.25 * (ea + eb)
        e = poly_s(1.0, -c1, c2, t0, t1, t2)
        m = exps_half_neg(t0, t1, t2)
    else:
        e = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        m = e
    for i in range(3):
        for j in range(3):
            F[6 + i, 6 + j] = e[3 * i + j]
    # ---- Q = (TG) Σ (TG)ᵀ · scale = L Lᵀ, L = TG √(Σ · scale) (9×6; its position rows are 0)
    scale = pp[_DT0] * dt if pp[_QDT2] != 0.0 else dt
    sg0, sg1, sg2 = math.sqrt(pp[_GV0] * scale), math.sqrt(pp[_GV1] * scale), math.sqrt(pp[_GV2] * scale)
    sa0, sa1, sa2 = math.sqrt(ap0 * scale), math.sqrt(ap1 * scale), math.sqrt(ap2 * scale)
    L = np.zeros((9, 6))
    if pp[_GYRO_RHO] != 0.0:
        # gyro-noise column k of G on ρ: −[ρ×] e_k
        L[3, 1], L[3, 2] = vz * sg1, -vy * sg2
        L[4, 0], L[4, 2] = -vz * sg0, vx * sg2
        L[5, 0], L[5, 1] = vy * sg0, -vx * sg1
    L[3, 3], L[4, 4], L[5, 5] = sa0, sa1, sa2
    for i in range(3):
        L[6 + i, 0] = -m[3 * i] * sg0
        L[6 + i, 1] = -m[3 * i + 1] * sg1
        L[6 + i, 2] = -m[3 * i + 2] * sg2

    # ---- P ← F P Fᵀ + Q, extra (bias) states: F = diag(F₉, I), Q_bb = q_b Δt I; symmetrised, clamped
    n = P.shape[0]
    FP = np.zeros((9, n))
    for i in range(9):
        for k in range(9):
            f = F[i, k]
            if f != 0.0:
                for j in range(n):
                    FP[i, j] += f * P[k, j]
    M = np.empty((9, 9))
    for i in range(9):
        for j in range(9):
            acc = 0.0
            for k in range(9):
                acc += FP[i, k] * F[j, k]
            for k in range(6):
                acc += L[i, k] * L[j, k]
            M[i, j] = acc
    for i in range(9):
        for j in range(i, 9):
            v = 0.5 * (M[i, j] + M[j, i])
            P_new[i, j] = v
            P_new[j, i] = v
    if n > 9:
        qb = pp[_BIAS_RW] * dt
        for i in range(9):
            for j in range(9, n):
                v = FP[i, j]                               # P₉b ← F₉ P₉b (exactly symmetric: one product)
                P_new[i, j] = v
                P_new[j, i] = v
        for i in range(9, n):
            for j in range(i, n):
                v = 0.5 * (P[i, j] + P[j, i])
                if i == j:
                    v += qb
                P_new[i, j] = v
                P_new[j, i] = v
    x_new[0], x_new[1], x_new[2], x_new[3], x_new[4], x_new[5] = npx, npy, npz, nvx, nvy, nvz
    x_new[6] = 0.0
    x_new[7] = 0.0
    x_new[8] = 0.0
    for i in range(9, n):
        x_new[i] = x[i]
    if not (math.isfinite(npx + npy + npz + nvx + nvy + nvz) and math.isfinite(q_new[0])):
        return 1
    if not finalize_inplace(P_new, pp[_MIN_VAR], pp[_MAX_VAR], True):
        return 2
    return 0


# ------------------------------------------------------------------------------------------ scalar updates
def scalar_update(x, P, x_new, P_new, idx, h, nu, r):
    """`ekf.scalar_update` on arrays idx (int64) and h, into x_new, P_new; returns s (the outputs are not
    written when s is not > 0 or not finite)."""
    n = P.shape[0]
    PHt = np.zeros(n)
    for a in range(idx.shape[0]):
        c = idx[a]
        hc = h[a]
        for i in range(n):
            PHt[i] += P[i, c] * hc
    hph = 0.0
    for a in range(idx.shape[0]):
        hph += PHt[idx[a]] * h[a]
    s = hph + r
    if not s > 0.0 or not math.isfinite(s):
        return s
    g = nu / s
    w = 1.0 / math.sqrt(s)
    v = np.empty(n)
    for i in range(n):
        x_new[i] = x[i] + PHt[i] * g
        v[i] = PHt[i] * w
    for i in range(n):
        for j in range(n):
            P_new[i, j] = P[i, j] - v[i] * v[j]
    return s


def sequential_update3(x, P, x_new, P_new, c0, H, nu, r):
    """`ekf.sequential_update3` (its docstring has the algebra) into x_new, P_new: (s0, s1, s2, n0, n1, n2, ok);
    ok False when S is not positive definite (then the outputs are not written)."""
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = H
    p00, p10, p11 = P[c0, c0], P[c0 + 1, c0], P[c0 + 1, c0 + 1]
    p20, p21, p22 = P[c0 + 2, c0], P[c0 + 2, c0 + 1], P[c0 + 2, c0 + 2]
    if h01 == 0.0 and h02 == 0.0 and h10 == 0.0 and h12 == 0.0 and h20 == 0.0 and h21 == 0.0:
        s00 = h00 * h00 * p00 + r[0]
        s10 = h11 * h00 * p10
        s20 = h22 * h00 * p20
        s11 = h11 * h11 * p11 + r[1]
        s21 = h22 * h11 * p21
        s22 = h22 * h22 * p22 + r[2]
    else:
        p01, p02, p12 = p10, p20, p21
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
    nan = math.nan
    # Cholesky S = L Lᵀ: L_kk² are the sequential innovation variances
    if not s00 > 0.0:
        return nan, nan, nan, nan, nan, nan, False
    l00 = math.sqrt(s00)
    l10 = s10 / l00
    l20 = s20 / l00
    d11 = s11 - l10 * l10
    if not d11 > 0.0:
        return nan, nan, nan, nan, nan, nan, False
    l11 = math.sqrt(d11)
    l21 = (s21 - l20 * l10) / l11
    d22 = s22 - l20 * l20 - l21 * l21
    if not d22 > 0.0:
        return nan, nan, nan, nan, nan, nan, False
    l22 = math.sqrt(d22)
    i00, i11, i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
    i10 = -l10 * i00 * i11
    i21 = -l21 * i11 * i22
    i20 = -(l20 * i00 + l21 * i10) * i22
    n0, n1, n2 = nu
    w0 = n0 * i00
    w1 = (n1 - l10 * w0) * i11
    w2 = (n2 - l20 * w0 - l21 * w1) * i22
    # A = Hᵀ L⁻ᵀ (3×3) and A w: W = P[:, b] A (the sequential gains), Kν = P[:, b] A w
    a00, a01, a02 = h00 * i00, h00 * i10 + h10 * i11, h00 * i20 + h10 * i21 + h20 * i22
    a10, a11, a12 = h01 * i00, h01 * i10 + h11 * i11, h01 * i20 + h11 * i21 + h21 * i22
    a20, a21, a22 = h02 * i00, h02 * i10 + h12 * i11, h02 * i20 + h12 * i21 + h22 * i22
    aw0 = a00 * w0 + a01 * w1 + a02 * w2
    aw1 = a10 * w0 + a11 * w1 + a12 * w2
    aw2 = a20 * w0 + a21 * w1 + a22 * w2
    n = P.shape[0]
    W = np.empty((n, 3))
    for i in range(n):
        q0, q1, q2 = P[i, c0], P[i, c0 + 1], P[i, c0 + 2]
        W[i, 0] = q0 * a00 + q1 * a10 + q2 * a20
        W[i, 1] = q0 * a01 + q1 * a11 + q2 * a21
        W[i, 2] = q0 * a02 + q1 * a12 + q2 * a22
        x_new[i] = x[i] + (q0 * aw0 + q1 * aw1 + q2 * aw2)
    for i in range(n):
        for j in range(n):
            P_new[i, j] = P[i, j] - (W[i, 0] * W[j, 0] + W[i, 1] * W[j, 1] + W[i, 2] * W[j, 2])
    return s00, d11, d22, w0 * l00, w1 * l11, w2 * l22, True


def update3_reset(x, P, q, x_new, P_new, q_new, c0, H, nu, r, pp):
    """`sequential_update3`, the measurement reset and the (floor) clamp in one call (the ground-phase models)
    into x_new, P_new, q_new: (status, s0, s1, s2, n0, n1, n2); status 0 ok, 1 S not positive definite,
    2 covariance not finite."""
    s0, s1, s2, n0, n1, n2, ok = sequential_update3(x, P, x_new, P_new, c0, H, nu, r)
    if not ok:
        return 1, s0, s1, s2, n0, n1, n2
    reset_inplace(x_new, P_new, q, q_new, pp[_RESET_COV] != 0.0)
    if not finalize_inplace(P_new, pp[_MIN_VAR], pp[_MAX_VAR], False):
        return 2, s0, s1, s2, n0, n1, n2
    return 0, s0, s1, s2, n0, n1, n2


def accel_update(x, P, q, x_new, P_new, q_new, z0, z1, z2, thrust_N, speed_sum_rad_s, dt, pp):
    """The flight accelerometer update (6.18) of `mm_accel.update_accel` without gating: H = (θ̇Σ/m) K_aero on
    ρ, R = Var(η_acc) Δt₀/Δt, three sequential scalar updates, the reset and the clamp. Returns as
    `update3_reset`."""
    s_m = speed_sum_rad_s / pp[_MASS]
    k0 = s_m * pp[_KPERP]
    k2 = s_m * pp[_KPAR]
    rate = pp[_DT0] / dt
    H = (k0, 0.0, 0.0, 0.0, k0, 0.0, 0.0, 0.0, k2)
    nu = (z0 - k0 * x[3], z1 - k0 * x[4], z2 - thrust_N / pp[_MASS] - k2 * x[5])
    r = (pp[_AV0] * rate, pp[_AV1] * rate, pp[_AV2] * rate)
    return update3_reset(x, P, q, x_new, P_new, q_new, 3, H, nu, r, pp)


# ------------------------------------------------------------------------------------------------ UWB range
def range_prediction(x, q, ax, ay, az, delay_s):
    """h = ‖x̂(t − delay) − p_i‖ and u = (x̂ − p_i)/h: (h, u0, u1, u2); u = 0 when h = 0."""
    px, py, pz = x[0], x[1], x[2]
    if delay_s != 0.0:
        vx, vy, vz = x[3], x[4], x[5]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _q2m(q[0], q[1], q[2], q[3])
        px -= delay_s * (r00 * vx + r01 * vy + r02 * vz)
        py -= delay_s * (r10 * vx + r11 * vy + r12 * vz)
        pz -= delay_s * (r20 * vx + r21 * vy + r22 * vz)
    dx, dy, dz = px - ax, py - ay, pz - az
    h = math.sqrt(dx * dx + dy * dy + dz * dz)
    if h == 0.0:
        return 0.0, 0.0, 0.0, 0.0
    return h, dx / h, dy / h, dz / h


#: Status codes of `range_update`.
RANGE_OK, RANGE_NON_FINITE, RANGE_DEGENERATE, RANGE_NUMERIC, RANGE_GATE = 0, 1, 2, 3, 4


def range_update(x, P, q, x_new, P_new, q_new, range_m, ax, ay, az, delay_s, r, bias_index, pp):
    """`mm_uwb.update_range` after its input checks, into x_new, P_new, q_new: (status, ν, s), status
    `RANGE_*` (the outputs are written only for `RANGE_OK`). bias_index < 0: the 9-state model (6.10)."""
    nan = math.nan
    h, u0, u1, u2 = range_prediction(x, q, ax, ay, az, delay_s)
    if not math.isfinite(h):
        return RANGE_NON_FINITE, nan, nan
    if h < pp[_MIN_DIST]:
        return RANGE_DEGENERATE, nan, nan
    nu = range_m - h
    n = P.shape[0]
    PHt = np.empty(n)                                      # P Hᵀ, H = [uᵀ, 0, 0 (, e_bᵀ)]
    for i in range(n):
        PHt[i] = P[i, 0] * u0 + P[i, 1] * u1 + P[i, 2] * u2
    if bias_index < 0:
        s = u0 * PHt[0] + u1 * PHt[1] + u2 * PHt[2] + r
    else:
        nu -= x[bias_index]
        for i in range(n):
            PHt[i] += P[i, bias_index]
        s = u0 * PHt[0] + u1 * PHt[1] + u2 * PHt[2] + PHt[bias_index] + r
    if not s > 0.0 or not math.isfinite(s):
        return RANGE_NUMERIC, nu, s
    if nu * nu > pp[_GATE] * s:                            # Mahalanobis test, no division
        return RANGE_GATE, nu, s
    g = nu / s
    w = 1.0 / math.sqrt(s)
    v = np.empty(n)
    for i in range(n):
        x_new[i] = x[i] + PHt[i] * g                       # x + K ν
        v[i] = PHt[i] * w
    for i in range(n):
        for j in range(n):
            P_new[i, j] = P[i, j] - v[i] * v[j]            # P − K H P
    reset_inplace(x_new, P_new, q, q_new, pp[_RESET_COV] != 0.0)
    if not finalize_inplace(P_new, pp[_MIN_VAR], pp[_MAX_VAR], False):
        return RANGE_NUMERIC, nu, s
    return RANGE_OK, nu, s


# ------------------------------------------------------------------------------------ a block of flight ticks
#: Layout of the supervision vector of `flight_block` (`Ekf._block_sup`).
(_S_MAX_DT, _S_MAX_POS, _S_MAX_VEL, _S_COV_BOUND, _S_PV, _S_VV, _S_AV, _S_LANDED_RATIO, _S_LANDED_HOLD_US,
 _S_REJECT_US, _S_OVERRIDE_FLIGHT, _S_LIFTOFF_RATIO, _S_OVERRIDE_GROUND, _NSUP) = range(14)
#: Layout of the integer timer vector of `flight_block` (in and out): the landed-thrust timer, the first gated
#: range of the innovation-fail timer and the last applied range's stamp, each with a "set" flag; in the ground
#: phase, the last stamp at which the estimate is still healthy without a new range (`Ekf._healthy_until`).
(_T_BELOW_SET, _T_BELOW_US, _T_REJ_SET, _T_REJ_US, _T_LAST_SET, _T_LAST_US, _T_HEALTHY_US, _NTIMERS) = range(8)
#: Per-range outcome codes of `flight_block` beyond the `RANGE_*` ones.
RANGE_OUT_OF_RANGE, RANGE_OUT_OF_ORDER = 5, 6


def _free_set(c, cur):
    """A buffer set of the three that is neither the committed one nor the current one."""
    if c == cur:
        return (c + 1) % 3
    return 3 - c - cur


def flight_block(x, P, q, x_out, P_out, q_out, ts, gyro, accel, thrust, speed, i0, t_prev, rng_t, rng_a, rng_r,
                 rng_var, anchors, bias0, rng_status, rng_nu, rng_s, rng_tick, timers, sup, pp, ground):
    """`Ekf.push_imu` of the flight phase (no accelerometer gating) for samples i0, i0 + 1, … of a block, in one
    call: per sample the phase's landed-thrust test, the sub-stepped prediction, the accelerometer update (6.18),
    the ranges due (rng_* in the filter's queue order, applied at the first sample at or after their stamp),
    the state bounds and the innovation-fail timer — the same kernels in the same order as the per-sample path,
    so the result is bit-identical.

    With ``ground`` (1) the ground phase instead: the lift-off test, the ground prediction, the accelerometer's
    gravity (tilt) model and the zero-velocity pseudo-measurement (`mm_accel`), the bounds; it also stops at a
    sample past ``timers[_T_HEALTHY_US]`` and stops *after* a sample with ranges (the ground recovery's health
    test is Python's: `Ekf._flight_block` runs it for that sample, as `_supervise` would next).

    It stops *before* the first sample that needs the Python path (a rejected sample, a phase change, an IMU gap,
    a non-finite step, a fault, the innovation-fail timer): that sample is not committed (the caller runs it
    through `push_imu`, which takes the same steps and then resets or rejects). The committed state goes to
    x_out, P_out, q_out, the timers back into `timers`, each consumed range's outcome into rng_status/nu/s/tick.

    Returns (k, n_ranges, n0, n1, n2, s0, s1, s2): the first sample not processed (len(ts) when all were), the
    ranges consumed, and the last committed sample's sequential accelerometer innovations and variances."""
    n = P.shape[0]
    X = np.empty((3, n))
    PP = np.empty((3, n, n))
    Q = np.empty((3, 4))
    for i in range(n):
        X[0, i] = x[i]
        for j in range(n):
            PP[0, i, j] = P[i, j]
    for i in range(4):
        Q[0, i] = q[i]
    c = 0                                                   # the committed buffer set
    below_set, below_us = timers[_T_BELOW_SET] != 0, timers[_T_BELOW_US]
    rej_set, rej_us = timers[_T_REJ_SET] != 0, timers[_T_REJ_US]
    last_set, last_us = timers[_T_LAST_SET] != 0, timers[_T_LAST_US]
    n_rng = rng_t.shape[0]
    jr = 0                                                  # ranges consumed (committed)
    nan = math.nan
    ln0 = ln1 = ln2 = ls0 = ls1 = ls2 = nan
    mass_g = pp[_MASS] * pp[_G]
    max_dt = sup[_S_MAX_DT]
    k = i0
    m = ts.shape[0]
    while k < m:
        t = ts[k]
        g0, g1, g2 = gyro[k, 0], gyro[k, 1], gyro[k, 2]
        z0, z1, z2 = accel[k, 0], accel[k, 1], accel[k, 2]
        if t <= t_prev or not math.isfinite(g0 + g1 + g2 + z0 + z1 + z2):
            break
        nb_set, nb_us = below_set, below_us                 # `Ekf._update_phase`, in flight
        if ground:
            if t > timers[_T_HEALTHY_US]:
                break
            if sup[_S_OVERRIDE_GROUND] == 0.0 and thrust[k] / mass_g >= sup[_S_LIFTOFF_RATIO]:
                break                                       # lift-off: the Python path
        elif sup[_S_OVERRIDE_FLIGHT] == 0.0:
            if thrust[k] / mass_g < sup[_S_LANDED_RATIO]:
                if not nb_set:
                    nb_set, nb_us = True, t
                if t - nb_us >= sup[_S_LANDED_HOLD_US]:
                    break                                   # touchdown: the Python path
            else:
                nb_set = False
        dt = (t - t_prev) * 1e-6
        if dt > 1.0:
            break
        n_sub = 1 if dt <= max_dt else int(math.ceil(dt / max_dt))
        cur = c
        bad = False
        for _ in range(n_sub):
            o = _free_set(c, cur)
            if predict(X[cur], PP[cur], Q[cur], X[o], PP[o], Q[o], g0, g1, g2, thrust[k], speed[k], dt / n_sub,
                       ground != 0, pp) != 0:
                bad = True
                break
            cur = o
        if bad:
            break
        o = _free_set(c, cur)
        if ground:                                          # `mm_accel.update_accel(on_ground=True)`
            gg = pp[_G]
            qc = Q[cur]
            _, _, _, _, _, _, b0, b1, b2 = _q2m(qc[0], qc[1], qc[2], qc[3])
            H = (0.0, -gg * b2, gg * b1, gg * b2, 0.0, -gg * b0, -gg * b1, gg * b0, 0.0)
            rate = pp[_DT0] / dt
            st, s0, s1, s2, n0, n1, n2 = update3_reset(
                X[cur], PP[cur], Q[cur], X[o], PP[o], Q[o], 6, H, (z0 - gg * b0, z1 - gg * b1, z2 - gg * b2),
                (pp[_GAV0] * rate, pp[_GAV1] * rate, pp[_GAV2] * rate), pp)
        else:
            st, s0, s1, s2, n0, n1, n2 = accel_update(X[cur], PP[cur], Q[cur], X[o], PP[o], Q[o], z0, z1, z2,
                                                      thrust[k], speed[k], dt, pp)
        if st != 0:
            break
        cur = o
        if ground:                                          # `mm_accel.update_zero_velocity`
            o = _free_set(c, cur)
            xc = X[cur]
            rv = pp[_GVEL]
            if update3_reset(xc, PP[cur], Q[cur], X[o], PP[o], Q[o], 3, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                             (-xc[3], -xc[4], -xc[5]), (rv, rv, rv), pp)[0] != 0:
                break
            cur = o
        j = jr                                              # `Ekf._apply_ranges`
        r_set, r_us, l_set, l_us = rej_set, rej_us, last_set, last_us
        while j < n_rng and rng_t[j] <= t:
            t_r = rng_t[j]
            rng_tick[j] = k
            if l_set and t_r < l_us:
                rng_status[j] = RANGE_OUT_OF_ORDER
                rng_nu[j] = nan
                rng_s[j] = nan
                j += 1
                continue
            l_set, l_us = True, t_r
            r_m = rng_r[j]
            a = rng_a[j]
            if not math.isfinite(r_m):
                status, nu, s = RANGE_NON_FINITE, nan, nan
            elif r_m < 0.0 or r_m > pp[_MAX_RANGE]:
                status, nu, s = RANGE_OUT_OF_RANGE, nan, nan
            else:
                o = _free_set(c, cur)
                status, nu, s = range_update(X[cur], PP[cur], Q[cur], X[o], PP[o], Q[o], r_m, anchors[a, 0],
                                             anchors[a, 1], anchors[a, 2], (t - t_r) * 1e-6, rng_var[j],
                                             bias0 + a if bias0 >= 0 else -1, pp)
                if status == RANGE_OK:
                    cur = o
            rng_status[j] = status
            rng_nu[j] = nu
            rng_s[j] = s
            if status == RANGE_OK:                          # `HealthMonitor.record_range`'s timer
                r_set = False
            elif status == RANGE_GATE and not r_set:
                r_set, r_us = True, t
            j += 1
        # `supervisor.check_state`, then the innovation-fail timer (`Ekf._supervise`)
        xs, Ps, qs = X[cur], PP[cur], Q[cur]
        acc = 0.0
        for i in range(n):
            acc += xs[i]
        dsum = 0.0
        for i in range(n):
            dsum += Ps[i, i]
        if not (math.isfinite(acc) and math.isfinite(dsum) and math.isfinite(qs[0] + qs[1] + qs[2] + qs[3])):
            break                                           # (a sum that overflows: the Python path decides)
        lim = sup[_S_MAX_POS]
        if xs[0] > lim or xs[0] < -lim or xs[1] > lim or xs[1] < -lim or xs[2] > lim or xs[2] < -lim:
            break
        lim = sup[_S_MAX_VEL]
        if xs[3] > lim or xs[3] < -lim or xs[4] > lim or xs[4] < -lim or xs[5] > lim or xs[5] < -lim:
            break
        if sup[_S_COV_BOUND] != 0.0:
            if max(Ps[0, 0], Ps[1, 1], Ps[2, 2]) > sup[_S_PV] or max(Ps[3, 3], Ps[4, 4], Ps[5, 5]) > sup[_S_VV] \
                    or max(Ps[6, 6], Ps[7, 7], Ps[8, 8]) > sup[_S_AV]:
                break
        if r_set and t - r_us > sup[_S_REJECT_US]:
            break
        # commit the sample
        c = cur
        t_prev = t
        below_set, below_us = nb_set, nb_us
        rej_set, rej_us, last_set, last_us = r_set, r_us, l_set, l_us
        had_ranges = j > jr
        jr = j
        ln0, ln1, ln2, ls0, ls1, ls2 = n0, n1, n2, s0, s1, s2
        k += 1
        if ground and had_ranges:
            break                                           # the ground recovery's health test: Python's
    for i in range(n):
        x_out[i] = X[c, i]
        for j in range(n):
            P_out[i, j] = PP[c, i, j]
    for i in range(4):
        q_out[i] = Q[c, i]
    timers[_T_BELOW_SET] = 1 if below_set else 0
    timers[_T_BELOW_US] = below_us
    timers[_T_REJ_SET] = 1 if rej_set else 0
    timers[_T_REJ_US] = rej_us
    timers[_T_LAST_SET] = 1 if last_set else 0
    timers[_T_LAST_US] = last_us
    return k, jr, ln0, ln1, ln2, ls0, ls1, ls2


# ------------------------------------------------------------------------------------------ compilation
#: The kernels, in the order they are compiled (callees first).
_KERNELS = ("poly_s", "exps_half_neg", "finalize_check", "finalize_inplace", "reset_inplace", "predict",
            "scalar_update", "sequential_update3", "update3_reset", "accel_update", "range_prediction",
            "range_update", "_free_set", "flight_block")
_PY = {name: globals()[name] for name in _KERNELS}

#: "numba <version>" once compiled, "python (<why>)" when the kernels run interpreted, None before the first call.
BACKEND: str | None = None


class _Kernels:
    """The callables the wrappers use (`K.predict(...)`): at first a stub that compiles every kernel once
    (or falls back to the interpreted source), then the compiled dispatchers themselves."""


K = _Kernels()


def _stub(name: str):
    def first_call(*args):
        ensure_compiled()
        return getattr(K, name)(*args)
    first_call.__name__ = name
    return first_call


for _name in _KERNELS:
    setattr(K, _name, _stub(_name))


def _interpreted(why: str) -> None:
    global BACKEND
    g = globals()
    g.update(_HELPERS)
    for name in _KERNELS:
        g[name] = _PY[name]
        setattr(K, name, _PY[name])
    BACKEND = f"python ({why})"
    _log.warning("EKF kernels run interpreted (~1 ms per predict + accelerometer step, ~90x the compiled "
                 "time): %s", why)


def _warm_up() -> None:
    """Call every kernel once with the argument types the wrappers pass (9 and 10 states): compiles them, or
    loads them from numba's cache."""
    pp = np.zeros(_NPACK)
    pp[_MASS] = pp[_G] = pp[_DT0] = pp[_MAX_VAR] = 1.0
    pp[_MODE_B] = pp[_RESET_COV] = 1.0
    q = np.array([1.0, 0.0, 0.0, 0.0])
    H = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    for n in (9, 10):
        x = np.zeros(n)
        P = np.eye(n)
        xo, Po, qo = np.empty(n), np.empty((n, n)), np.empty(4)
        K.predict(x, P, q, xo, Po, qo, 0.1, 0.0, 0.0, 1.0, 1.0, 1e-3, False, pp)
        K.accel_update(x, P, q, xo, Po, qo, 0.0, 0.0, 1.0, 1.0, 1.0, 1e-3, pp)
        K.update3_reset(x, P, q, xo, Po, qo, 3, H, (0.1, 0.1, 0.1), (1.0, 1.0, 1.0), pp)
        K.range_update(x, P, q, xo, Po, qo, 2.0, 1.0, 1.0, 1.0, 0.0, 1.0, n - 10 if n > 9 else -1, pp)
        K.scalar_update(x, P, xo, Po, np.array([2], dtype=np.int64), np.array([1.0]), 0.1, 1.0)
        K.sequential_update3(x, P, xo, Po, 3, H, (0.1, 0.1, 0.1), (1.0, 1.0, 1.0))
        xo[6] = 0.1
        K.reset_inplace(xo, Po, q, qo, True)
        K.finalize_check(P, 1e-12, 1.0, True)
        K.finalize_inplace(Po, 1e-12, 1.0, True)
        K.range_prediction(x, q, 1.0, 1.0, 1.0, 0.0)
        m = 2
        sup = np.zeros(_NSUP)
        sup[_S_MAX_DT] = sup[_S_MAX_POS] = sup[_S_MAX_VEL] = sup[_S_REJECT_US] = 1.0
        i64 = np.int64
        K.flight_block(x, P, q, xo, Po, qo, np.arange(1, m + 1, dtype=i64), np.zeros((m, 3)), np.zeros((m, 3)),
                       np.ones(m), np.ones(m), 0, 0, np.zeros(1, dtype=i64), np.zeros(1, dtype=i64), np.ones(1),
                       np.ones(1), np.ones((1, 3)), 9 if n > 9 else -1, np.zeros(1, dtype=i64), np.zeros(1),
                       np.zeros(1), np.zeros(1, dtype=i64), np.zeros(_NTIMERS, dtype=i64), sup, pp, 0)


def ensure_compiled() -> str:
    """Compile the kernels (first call in a process; loads numba's cache when it is there) and return the
    backend: "numba <version>" or "python (<why>)". Without numba, or when it fails to compile, the kernels
    run as the plain Python they are written in (one log line says why)."""
    global BACKEND
    if BACKEND is not None:
        return BACKEND
    try:
        import numba
    except ImportError:
        _interpreted("numba is not installed (pip install numba)")
        return BACKEND
    g = globals()
    try:
        for name, fn in _HELPERS.items():
            g[name] = numba.njit(fn)
        try:
            compiled = {name: numba.njit(cache=True)(_PY[name]) for name in _KERNELS}
        except RuntimeError as exc:                         # no writable cache directory anywhere
            _log.warning("numba cannot cache the EKF kernels (%s): compiling them in every process (~10 s CPU); "
                         "set NUMBA_CACHE_DIR to a writable directory", str(exc).split(":")[0])
            compiled = {name: numba.njit(_PY[name]) for name in _KERNELS}
        for name in _KERNELS:
            g[name] = compiled[name]
            setattr(K, name, compiled[name])
        _warm_up()
    except Exception as exc:                                # a numba/llvmlite that cannot compile here
        _interpreted(f"numba {numba.__version__} failed to compile them: {type(exc).__name__}: "
                     f"{str(exc).strip().splitlines()[0] if str(exc).strip() else ''}")
        return BACKEND
    BACKEND = f"numba {numba.__version__}"
    return BACKEND
