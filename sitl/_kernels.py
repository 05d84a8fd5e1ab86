"""Compiled per-step arithmetic of the vehicle core (numba): the rigid body and rotors of ``sitl.physics``
(the model's accelerations, the Lie-group midpoint and RK4 integrators), the IMU and ESC sampling of
``sitl.sensors`` and the UWB exchange's timestamp arithmetic (radio clocks, legs), in one module so that one
file's time stamp keys numba's cache for all of them.

``Quadrotor``, ``Imu``, ``EscTelemetry`` and ``UwbTag`` keep their state in small float64 arrays and call these
kernels; ``SimVehicle.step`` calls :func:`vehicle_step_packed` (:func:`vehicle_step` on one arena), which does
the physics step and the sensor samples due in one call (one dispatch per step: at this size the call overhead,
not the arithmetic, is the cost; ``step_block`` runs many steps per call, :func:`vehicle_block`). The arithmetic is the
plain-Python model written once: the same expressions, in the same order, as IEEE double without fast-math, so the
compiled kernels give the floats of the interpreted ones (``tests/sitl/test_vehicle_core.py`` checks it).

Without numba, or when it cannot compile here, the kernels run as the Python they are written in (correct, ~10x
slower than compiled and ~0.4x the speed of the pure-Python core before them; one log line says so;
``NUMBA_DISABLE_JIT=1`` does the same on purpose).

Start-up: :func:`ensure_compiled` (called when a ``Quadrotor`` is built) compiles every kernel once per machine
(``cache=True`` stores the machine code under ``sitl/__pycache__``, or ``NUMBA_CACHE_DIR``) and loads it in every
later process; ``sitl/physics/README.md`` has the measured times. The cache is keyed on this file's time stamp:
the helpers compiled in from ``uwbproto.rotation`` are not tracked, so after editing those touch this file.

Array layouts (the ``P_*``, ``R_*`` and ``I_*`` indices below): ``par`` the physics constants, ``rotors`` one row per
rotor, ``ipar`` the IMU constants; the state ``y`` is (position, velocity, quat_wxyz, body rate, rotor speeds Ω_i).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from sitl.constants import SPEED_OF_LIGHT_M_S
from uwbproto.rotation import quat_mul_rotvec, quat_to_matrix9

_log = logging.getLogger(__name__)

# the helpers from other modules the kernels call; `ensure_compiled` replaces them by compiled versions
_q2m = quat_to_matrix9
_qmul_rotvec = quat_mul_rotvec
_HELPERS = {"_q2m": quat_to_matrix9, "_qmul_rotvec": quat_mul_rotvec}

# ------------------------------------------------------------------------------------------------ layouts
#: physics constants: 1/τ_m, κ_τ, I_Pzz, m, K_aero (3), aero on, K_d (3), I_B (9), J⁻¹ (9), I_B diagonal, k_v/m, g,
#: wind (3), the closed-form motor-lag factors over h/2 and h and the step h they belong to, the ESC's torque
#: constant and idle current, and the number 2.0 (see `motor_currents`)
(P_INV_TAU, P_KT, P_IPZZ, P_MASS, P_KA0, P_KA1, P_KA2, P_HAS_AERO, P_KD0, P_KD1, P_KD2) = range(11)
P_IB = 11
P_JI = 20
(P_DIAG, P_KDV, P_G, P_W0, P_W1, P_W2, P_E_HALF, P_E_FULL, P_LAG_H, P_ESC_KA, P_ESC_IDLE, P_TWO, P_N) = range(29, 42)
#: per rotor: propeller attached (0/1), σ_i κ_f, r_x, r_y, ESC status (0 failed, 1 unloaded, 2 loaded)
(R_ATT, R_SKF, R_RX, R_RY, R_STATUS, R_N) = range(6)
#: IMU constants: scale errors (gyro 3, accel 3), full scales, bias random-walk steps
(I_KG0, I_KG1, I_KG2, I_KA0, I_KA1, I_KA2, I_GR, I_AR, I_RWG, I_RWA, I_N) = range(11)

#: `vehicle_step` flags
F_PHYSICS, F_RK4, F_IMU, F_BIAS_WALK, F_ESC, F_ESC_NOISE = 1, 2, 4, 8, 16, 32
#: `vehicle_step` result: the step ended below the floor (the caller handles the contact, then the sensors)
TOUCHED_FLOOR = 1
#: `vehicle_step_packed`'s layout, the arena's last L_N entries: the offsets in the arena of y, acc, out, cmd, par,
#: rotors, work, ipar, bias, esc_par and the three noise blocks (IMU, bias walk, ESC), then n, len(y) and the noise
#: blocks' rows (small whole numbers, exact as floats)
(L_Y, L_ACC, L_OUT, L_CMD, L_PAR, L_ROT, L_WORK, L_IPAR, L_BIAS, L_ESCPAR, L_NIMU, L_NBIAS, L_NESC, L_NROT, L_NY,
 L_RIMU, L_RBIAS, L_RESC, L_N) = range(19)


# ---------------------------------------------------------------------------------------------- physics
def body_rhs(par, rotors, vx, vy, vz, qw, qx, qy, qz, p, q, r, rot, cmd):
    """The model's accelerations at one state: (ẍ world, ω̇ body) as 6 floats — the one copy of [P3] (3.1)–(3.8)
    and [P6] (6.5) (``sitl/physics/quadrotor.py`` states the model); ``rot`` are the signed motor speeds Ω_i,
    ``cmd`` their signed commands."""
    inv_tau, kt, ipzz, m = par[P_INV_TAU], par[P_KT], par[P_IPZZ], par[P_MASS]
    fsum = mx = my = mz = 0.0
    theta_sum = spin_momentum = dspin = 0.0
    for i in range(rotors.shape[0]):
        if rotors[i, R_ATT] == 0.0:
            continue
        spin_kf, rx, ry = rotors[i, R_SKF], rotors[i, R_RX], rotors[i, R_RY]
        w = rot[i]
        s = w + r
        ss = s * abs(s)
        f = spin_kf * ss
        fsum += f
        mx += ry * f
        my -= rx * f
        mz -= kt * ss
        theta_sum += abs(w)
        spin_momentum += s
        dspin += (cmd[i] - w) * inv_tau

    # R_WB (quat_to_matrix9 inlined)
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
    r10, r11, r12 = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
    r20, r21, r22 = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)

    # aerodynamic force (6.5) in body axes on the air-relative velocity
    fbx = fby = 0.0
    fbz = fsum
    if theta_sum != 0.0 and par[P_HAS_AERO] != 0.0:
        ux, uy, uz = vx - par[P_W0], vy - par[P_W1], vz - par[P_W2]
        bx = r00 * ux + r10 * uy + r20 * uz
        by = r01 * ux + r11 * uy + r21 * uz
        bz = r02 * ux + r12 * uy + r22 * uz
        fbx = par[P_KA0] * theta_sum * bx
        fby = par[P_KA1] * theta_sum * by
        fbz += par[P_KA2] * theta_sum * bz
    ax = (r00 * fbx + r01 * fby + r02 * fbz) / m
    ay = (r10 * fbx + r11 * fby + r12 * fbz) / m
    az = (r20 * fbx + r21 * fby + r22 * fbz) / m - par[P_G]
    kdv_m = par[P_KDV]
    if kdv_m != 0.0:  # linear drag on the air-relative velocity, world axes (PX4 SIH: F = -SIH_KDV v)
        ax -= kdv_m * (vx - par[P_W0])
        ay -= kdv_m * (vy - par[P_W1])
        az -= kdv_m * (vz - par[P_W2])

    # rotational drag (3.8)
    wn = math.sqrt(p * p + q * q + r * r)
    mx -= wn * par[P_KD0] * p
    my -= wn * par[P_KD1] * q
    mz -= wn * par[P_KD2] * r

    # (3.3): J ω̇ = M − ω × H − I_Pzz Σ Ω̇_i e3,  H = I_B ω + I_Pzz Σ s_i e3
    ib, ji = P_IB, P_JI
    if par[P_DIAG] != 0.0:  # the usual symmetric airframe: the same numbers without the zero products
        hx = par[ib] * p
        hy = par[ib + 4] * q
        hz = par[ib + 8] * r + ipzz * spin_momentum
        tx = mx - (q * hz - r * hy)
        ty = my - (r * hx - p * hz)
        tz = mz - (p * hy - q * hx) - ipzz * dspin
        return ax, ay, az, par[ji] * tx, par[ji + 4] * ty, par[ji + 8] * tz
    hx = par[ib] * p + par[ib + 1] * q + par[ib + 2] * r
    hy = par[ib + 3] * p + par[ib + 4] * q + par[ib + 5] * r
    hz = par[ib + 6] * p + par[ib + 7] * q + par[ib + 8] * r + ipzz * spin_momentum
    tx = mx - (q * hz - r * hy)
    ty = my - (r * hx - p * hz)
    tz = mz - (p * hy - q * hx) - ipzz * dspin
    return (ax, ay, az, par[ji] * tx + par[ji + 1] * ty + par[ji + 2] * tz,
            par[ji + 3] * tx + par[ji + 4] * ty + par[ji + 5] * tz,
            par[ji + 6] * tx + par[ji + 7] * ty + par[ji + 8] * tz)


def rhs(y, cmd, par, rotors, dy):
    """d/dt of the flat state ``y`` into ``dy`` (the quaternion by its kinematics q̇ = ½ q ⊗ (0, ω))."""
    vx, vy, vz, qw, qx, qy, qz, p, q, r = y[3], y[4], y[5], y[6], y[7], y[8], y[9], y[10], y[11], y[12]
    inv_tau = par[P_INV_TAU]
    n = rotors.shape[0]
    for i in range(n):
        dy[13 + i] = (cmd[i] - y[13 + i]) * inv_tau
    ax, ay, az, dp, dq, dr = body_rhs(par, rotors, vx, vy, vz, qw, qx, qy, qz, p, q, r, y[13:], cmd)
    dy[0], dy[1], dy[2], dy[3], dy[4], dy[5] = vx, vy, vz, ax, ay, az
    dy[6] = 0.5 * (-qx * p - qy * q - qz * r)
    dy[7] = 0.5 * (qw * p + qy * r - qz * q)
    dy[8] = 0.5 * (qw * q + qz * p - qx * r)
    dy[9] = 0.5 * (qw * r + qx * q - qy * p)
    dy[10], dy[11], dy[12] = dp, dq, dr


def step_midpoint(y, acc, cmd, par, rotors, work, h):
    """One explicit-midpoint step of ``h`` on the body states with the motor lag in closed form (also at the
    midpoint) and the attitude advanced on the group, q₁ = q₀ ⊗ exp(½ h ω_mid), renormalised (Munthe-Kaas RK2);
    ``y`` in place, the step's acceleration into ``acc``. ``par`` holds the lag factors for this ``h``."""
    e_half, e_full = par[P_E_HALF], par[P_E_FULL]
    n = rotors.shape[0]
    px, py, pz, vx, vy, vz = y[0], y[1], y[2], y[3], y[4], y[5]
    qw, qx, qy, qz, p, q, r = y[6], y[7], y[8], y[9], y[10], y[11], y[12]
    hh = 0.5 * h
    ax, ay, az, dp, dq, dr = body_rhs(par, rotors, vx, vy, vz, qw, qx, qy, qz, p, q, r, y[13:], cmd)
    mvx, mvy, mvz = vx + hh * ax, vy + hh * ay, vz + hh * az
    mp, mq, mr = p + hh * dp, q + hh * dq, r + hh * dr
    rot_mid = work[:n]
    for i in range(n):
        c = cmd[i]
        rot_mid[i] = c + (y[13 + i] - c) * e_half
    ax, ay, az, dp, dq, dr = body_rhs(
        par, rotors, mvx, mvy, mvz,
        qw + hh * (0.5 * (-qx * p - qy * q - qz * r)), qx + hh * (0.5 * (qw * p + qy * r - qz * q)),
        qy + hh * (0.5 * (qw * q + qz * p - qx * r)), qz + hh * (0.5 * (qw * r + qx * q - qy * p)),
        mp, mq, mr, rot_mid, cmd)
    acc[0], acc[1], acc[2] = ax, ay, az
    nqw, nqx, nqy, nqz = _qmul_rotvec(qw, qx, qy, qz, h * mp, h * mq, h * mr)
    inv = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
    y[0], y[1], y[2] = px + h * mvx, py + h * mvy, pz + h * mvz
    y[3], y[4], y[5] = vx + h * ax, vy + h * ay, vz + h * az
    y[6], y[7], y[8], y[9] = nqw * inv, nqx * inv, nqy * inv, nqz * inv
    y[10], y[11], y[12] = p + h * dp, q + h * dq, r + h * dr
    for i in range(n):
        c = cmd[i]
        y[13 + i] = c + (y[13 + i] - c) * e_full


def step_rk4(y, acc, cmd, par, rotors, work, h):
    """One classical RK4 step of ``h`` (``y`` in place, the step's mean acceleration into ``acc``), the quaternion
    renormalised; ``work`` holds 5 rows of the state's length."""
    ny = y.shape[0]
    k1, k2, k3, k4, tmp = work[0, :ny], work[1, :ny], work[2, :ny], work[3, :ny], work[4, :ny]
    rhs(y, cmd, par, rotors, k1)
    for j in range(ny):
        tmp[j] = y[j] + 0.5 * h * k1[j]
    rhs(tmp, cmd, par, rotors, k2)
    for j in range(ny):
        tmp[j] = y[j] + 0.5 * h * k2[j]
    rhs(tmp, cmd, par, rotors, k3)
    for j in range(ny):
        tmp[j] = y[j] + h * k3[j]
    rhs(tmp, cmd, par, rotors, k4)
    c = h / 6.0
    for j in range(ny):
        y[j] = y[j] + c * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
    for j in range(3):
        acc[j] = (k1[3 + j] + 2.0 * (k2[3 + j] + k3[3 + j]) + k4[3 + j]) / 6.0
    inv = 1.0 / math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
    y[6] *= inv
    y[7] *= inv
    y[8] *= inv
    y[9] *= inv


def physics_step(y, acc, cmd, par, rotors, work, h, rk4):
    """One airborne step of ``h`` with either integrator; returns `TOUCHED_FLOOR` when it ended below z = 0."""
    if rk4:
        step_rk4(y, acc, cmd, par, rotors, work, h)
    else:
        step_midpoint(y, acc, cmd, par, rotors, work[0], h)
    return TOUCHED_FLOOR if y[2] < 0.0 else 0


def motor_currents(y, par, rotors, out):
    """Synthesised ESC current per motor from the reaction torque: |τ_i|/k_t + idle current (status 0: motor
    failed, 1: turning without its propeller, idle current only, 2: loaded)."""
    kt, k_a, idle = par[P_KT], par[P_ESC_KA], par[P_ESC_IDLE]
    two = par[P_TWO]  # s² as libm's pow(s, 2.0), like Python's s ** 2 (a literal 2 compiles to s * s, which can
    r = y[12]         # differ in the last bit): the compiled currents equal the interpreted ones
    for i in range(rotors.shape[0]):
        w = y[13 + i]
        st = rotors[i, R_STATUS]
        if st == 0.0 or w == 0.0:
            out[i] = 0.0
        elif st == 2.0:
            out[i] = kt * math.pow(w + r, two) / k_a + idle
        else:
            out[i] = idle


# ---------------------------------------------------------------------------------------------- sensors
def _saturate(v, lo, hi):
    # a NaN reads as the lower limit, as min(hi, max(lo, nan)) would
    return v if lo <= v <= hi else (hi if v > hi else lo)


def imu_apply(out, wx, wy, wz, fx, fy, fz, ipar, bias, noise, i):
    """Gyro and accelerometer into ``out[0:6]``: ``(1 + s) ⊙ x + b + η`` saturated at the full scale, with η the
    σ-scaled noise row ``noise[i]`` and ``bias`` = (b_g, b_a) ([P6] (6.8)/(6.9); ``sitl/sensors/imu.py``)."""
    gr, ar = ipar[I_GR], ipar[I_AR]
    ngr, nar = -gr, -ar
    out[0] = _saturate(wx + ipar[I_KG0] * wx + bias[0] + noise[i, 0], ngr, gr)
    out[1] = _saturate(wy + ipar[I_KG1] * wy + bias[1] + noise[i, 1], ngr, gr)
    out[2] = _saturate(wz + ipar[I_KG2] * wz + bias[2] + noise[i, 2], ngr, gr)
    out[3] = _saturate(fx + ipar[I_KA0] * fx + bias[3] + noise[i, 3], nar, ar)
    out[4] = _saturate(fy + ipar[I_KA1] * fy + bias[4] + noise[i, 4], nar, ar)
    out[5] = _saturate(fz + ipar[I_KA2] * fz + bias[5] + noise[i, 5], nar, ar)


def walk_bias(bias, ipar, noise, i):
    """One step of the bias random walk: b += σ√Δt ξ with ξ the row ``noise[i]`` (gyro 3, accel 3)."""
    sg, sa = ipar[I_RWG], ipar[I_RWA]
    bias[0] += sg * noise[i, 0]
    bias[1] += sg * noise[i, 1]
    bias[2] += sg * noise[i, 2]
    bias[3] += sa * noise[i, 3]
    bias[4] += sa * noise[i, 4]
    bias[5] += sa * noise[i, 5]


def esc_apply(speeds, out, sn, res, noise, i, noisy):
    """Measured speed magnitudes into ``out``: |Ω_i| plus σ-noise (``noise[i]``, when ``noisy``), quantised to the
    resolution ``res`` (0: none); a stopped motor reads exactly 0."""
    for k in range(speeds.shape[0]):
        w = speeds[k]
        if noisy:
            a = abs(w)
            w = a + sn * noise[i, k] if a > 0.0 else 0.0
        if res > 0.0:
            x = np.rint(abs(w) / res) * res
            out[k] = x if x > 0.0 else 0.0
        else:
            a = abs(w)
            out[k] = a if a > 0.0 else 0.0


def vehicle_step(y, acc, cmd, par, rotors, work, h, flags, ipar, bias, imu_noise, i_imu, bias_noise, i_bias,
                 esc_noise, i_esc, esc_par, out):
    """One vehicle step: the airborne physics step (``F_PHYSICS``), then the samples due — IMU into ``out[0:6]``
    (``F_IMU``; the bias walk after it with ``F_BIAS_WALK``), ESC speeds into ``out[6:6+n]`` and currents into
    ``out[6+n:6+2n]`` (``F_ESC``). Returns `TOUCHED_FLOOR` without sampling when the step ended below the floor
    (the caller settles the contact and calls again without ``F_PHYSICS``)."""
    if flags & F_PHYSICS:
        if physics_step(y, acc, cmd, par, rotors, work, h, flags & F_RK4) == TOUCHED_FLOOR:
            return TOUCHED_FLOOR
    if flags & F_IMU:
        ax, ay, az = acc[0], acc[1], acc[2] + par[P_G]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _q2m(y[6], y[7], y[8], y[9])
        imu_apply(out, y[10], y[11], y[12], r00 * ax + r10 * ay + r20 * az, r01 * ax + r11 * ay + r21 * az,
                  r02 * ax + r12 * ay + r22 * az, ipar, bias, imu_noise, i_imu)
        if flags & F_BIAS_WALK:
            walk_bias(bias, ipar, bias_noise, i_bias)
    if flags & F_ESC:
        n = rotors.shape[0]
        esc_apply(y[13:], out[6:6 + n], esc_par[0], esc_par[1], esc_noise, i_esc, flags & F_ESC_NOISE)
        motor_currents(y, par, rotors, out[6 + n:6 + 2 * n])
    return 0


# ---------------------------------------------------------------------------------------- UWB ranging
#: DW1000 timestamp resolution (1/(128·499.2 MHz) ≈ 15.65 ps), the 40-bit wrap, ticks per µs (``sitl/sensors/uwb.py``)
DW_TICK_S = 1.0 / (128 * 499.2e6)
WRAP = 1 << 40
TICKS_PER_US = 1e-6 / DW_TICK_S
#: the radio clocks' rows: integer (phase ticks, time µs) and float (fractional ticks, rate offset ε, σ_rw)
(C_PHASE, C_T_US) = range(2)
(C_FRAC, C_EPS, C_RW) = range(3)


def clock_advance(ci, cf, k, t_us, draw):
    """Clock ``k`` runs to ``t_us``: its tick count advances at (1 + ε), then ε takes a random-walk step
    σ_rw √Δt · ``draw`` (the caller's N(0, 1) draw, taken only when Δt > 0 and σ_rw > 0)."""
    dt_us = t_us - ci[k, C_T_US]
    if dt_us <= 0:
        return
    ticks = cf[k, C_FRAC] + dt_us * TICKS_PER_US * (1.0 + cf[k, C_EPS])
    whole = math.floor(ticks)
    ci[k, C_PHASE] = (ci[k, C_PHASE] + whole) % WRAP
    cf[k, C_FRAC] = ticks - whole
    ci[k, C_T_US] = t_us
    if cf[k, C_RW] > 0.0:
        cf[k, C_EPS] += cf[k, C_RW] * math.sqrt(dt_us * 1e-6) * draw


def clock_stamp(ci, cf, k, dt_s):
    """Timestamp (integer ticks mod 2⁴⁰) of clock ``k`` of an event ``dt_s`` after its time."""
    return (ci[k, C_PHASE] + math.floor(cf[k, C_FRAC] + dt_s * (1.0 + cf[k, C_EPS]) / DW_TICK_S)) % WRAP


def clock_time_of(ci, cf, k, stamp):
    """True time after clock ``k``'s time (s) at which it reads ``stamp`` (within one wrap)."""
    delta = (stamp - ci[k, C_PHASE]) % WRAP
    return (delta - cf[k, C_FRAC]) * DW_TICK_S / (1.0 + cf[k, C_EPS])


def uwb_legs(ci, cf, k, t0_us, draw_tag, draw_anc, noise, i, n2_extra, px, py, pz, vx, vy, vz, ax, ay, az,
             reply_ticks, mid_s, two):
    """The timestamps of one repeated-reply exchange with anchor clock ``k`` (the tag is clock 0) and what the
    tag computes from them ([P6] (6.19)–(6.21); ``sitl/sensors/uwb.py`` states the protocol): returns
    (z_δQ, round trip Q_rx1 − Q_tx0, both integer ticks mod 2⁴⁰, and the true range at the validity time). Each
    leg uses the tag's position at its own time; the reception noises are ``noise[i]`` (s), plus ``n2_extra`` on
    M2. Distances square with libm's pow(x, ``two``), as the Python model's ``** 2`` does (the same floats)."""
    c = SPEED_OF_LIGHT_M_S
    clock_advance(ci, cf, 0, t0_us, draw_tag)
    clock_advance(ci, cf, k, t0_us, draw_anc)
    n0, n1, n2 = noise[i, 0], noise[i, 1], noise[i, 2] + n2_extra
    q_tx0 = clock_stamp(ci, cf, 0, 0.0)
    ex, ey, ez = px + vx * 0.0 - ax, py + vy * 0.0 - ay, pz + vz * 0.0 - az
    tof0 = math.sqrt(math.pow(ex, two) + math.pow(ey, two) + math.pow(ez, two)) / c
    a_rx0 = clock_stamp(ci, cf, k, tof0 + n0)
    a_tx1 = (a_rx0 + reply_ticks) % WRAP
    t_tx1 = clock_time_of(ci, cf, k, a_tx1)
    ex, ey, ez = px + vx * t_tx1 - ax, py + vy * t_tx1 - ay, pz + vz * t_tx1 - az
    q_rx1 = clock_stamp(ci, cf, 0, t_tx1 + math.sqrt(math.pow(ex, two) + math.pow(ey, two) + math.pow(ez, two)) / c
                        + n1)
    a_tx2 = (a_tx1 + reply_ticks) % WRAP
    t_tx2 = clock_time_of(ci, cf, k, a_tx2)
    ex, ey, ez = px + vx * t_tx2 - ax, py + vy * t_tx2 - ay, pz + vz * t_tx2 - az
    q_rx2 = clock_stamp(ci, cf, 0, t_tx2 + math.sqrt(math.pow(ex, two) + math.pow(ey, two) + math.pow(ez, two)) / c
                        + n2)
    ex, ey, ez = px + vx * mid_s - ax, py + vy * mid_s - ay, pz + vz * mid_s - az
    true_range = math.sqrt(math.pow(ex, two) + math.pow(ey, two) + math.pow(ez, two))
    return (q_rx2 - q_rx1) % WRAP, (q_rx1 - q_tx0) % WRAP, true_range


def vehicle_step_packed(arena, flags, i_imu, i_bias, i_esc):
    """`vehicle_step` on one float64 arena holding all its arrays and, at its end, their layout (``L_*``), with
    the step h = ``par[P_LAG_H]``: five arguments instead of eighteen (numba's call costs ~0.3 µs per array
    argument, a few ns per integer)."""
    (y, acc, cmd, par, rotors, work, ipar, bias, imu_noise, bias_noise, esc_noise, esc_par, out) = _unpack(arena)
    return vehicle_step(y, acc, cmd, par, rotors, work, par[P_LAG_H], flags, ipar, bias, imu_noise, i_imu,
                        bias_noise, i_bias, esc_noise, i_esc, esc_par, out)


def _unpack(arena):
    """The views of the arena's arrays (its layout at its end, ``L_*``)."""
    lay = arena[arena.shape[0] - L_N:].astype(np.int64)
    n, ny = lay[L_NROT], lay[L_NY]
    y = arena[lay[L_Y]:lay[L_Y] + ny]
    acc = arena[lay[L_ACC]:lay[L_ACC] + 3]
    out = arena[lay[L_OUT]:lay[L_OUT] + 6 + 2 * n]
    cmd = arena[lay[L_CMD]:lay[L_CMD] + n]
    par = arena[lay[L_PAR]:lay[L_PAR] + P_N]
    rotors = arena[lay[L_ROT]:lay[L_ROT] + n * R_N].reshape((n, R_N))
    work = arena[lay[L_WORK]:lay[L_WORK] + 5 * ny].reshape((5, ny))
    ipar = arena[lay[L_IPAR]:lay[L_IPAR] + I_N]
    bias = arena[lay[L_BIAS]:lay[L_BIAS] + 6]
    esc_par = arena[lay[L_ESCPAR]:lay[L_ESCPAR] + 2]
    r_imu, r_bias, r_esc = lay[L_RIMU], lay[L_RBIAS], lay[L_RESC]
    imu_noise = arena[lay[L_NIMU]:lay[L_NIMU] + r_imu * 6].reshape((r_imu, 6))
    bias_noise = arena[lay[L_NBIAS]:lay[L_NBIAS] + r_bias * 6].reshape((r_bias, 6))
    esc_noise = arena[lay[L_NESC]:lay[L_NESC] + r_esc * n].reshape((r_esc, n))
    return y, acc, cmd, par, rotors, work, ipar, bias, imu_noise, bias_noise, esc_noise, esc_par, out


def vehicle_block(arena, rows, n_steps, t_us, dt_us, imu_period_us, esc_period_us, phys_flags, imu_flags,
                  esc_flags, i_imu, i_bias, i_esc, next_fault_us):
    """Up to ``n_steps`` airborne `vehicle_step` calls after ``t_us`` (the samples due at each step's time, the
    noise rows from ``i_imu``, ``i_bias``, ``i_esc`` on), each step's y | acc | out and its sample flags into a row
    of ``rows``. Stops before a step at or after ``next_fault_us`` or one whose noise rows are used up (the caller
    steps those one by one), and after a step that ended below the floor (its samples not taken yet: its noise
    rows are the returned indices). Returns (steps done, 1 if the last one touched the floor, the next noise
    rows)."""
    (y, acc, cmd, par, rotors, work, ipar, bias, imu_noise, bias_noise, esc_noise, esc_par, out) = _unpack(arena)
    ny, no = y.shape[0], out.shape[0]
    h = par[P_LAG_H]
    walk, esc_noisy = imu_flags & F_BIAS_WALK, esc_flags & F_ESC_NOISE
    for s in range(n_steps):
        t = t_us + (s + 1) * dt_us
        if t >= next_fault_us:
            return s, 0, i_imu, i_bias, i_esc
        sflags = 0
        if t % imu_period_us == 0:
            if i_imu >= imu_noise.shape[0] or (walk and i_bias >= bias_noise.shape[0]):
                return s, 0, i_imu, i_bias, i_esc
            sflags |= imu_flags
        if t % esc_period_us == 0:
            if esc_noisy and i_esc >= esc_noise.shape[0]:
                return s, 0, i_imu, i_bias, i_esc
            sflags |= esc_flags
        touched = vehicle_step(y, acc, cmd, par, rotors, work, h, phys_flags | sflags, ipar, bias, imu_noise, i_imu,
                               bias_noise, i_bias, esc_noise, i_esc, esc_par, out)
        row = rows[s]
        row[:ny] = y
        row[ny:ny + 3] = acc
        row[ny + 3:ny + 3 + no] = out
        row[ny + 3 + no] = sflags
        if touched == TOUCHED_FLOOR:
            return s + 1, 1, i_imu, i_bias, i_esc
        if sflags & F_IMU:
            i_imu += 1
            if walk:
                i_bias += 1
        if sflags & F_ESC and esc_noisy:
            i_esc += 1
    return n_steps, 0, i_imu, i_bias, i_esc


# ------------------------------------------------------------------------------------------ compilation
#: The kernels, callees first.
_KERNELS = ("body_rhs", "rhs", "step_midpoint", "step_rk4", "physics_step", "motor_currents", "_saturate",
            "imu_apply", "walk_bias", "esc_apply", "vehicle_step", "_unpack", "vehicle_step_packed", "vehicle_block",
            "clock_advance",
            "clock_stamp", "clock_time_of", "uwb_legs")
_PY = {name: globals()[name] for name in _KERNELS}

#: "numba <version>" once compiled, "python (<why>)" when the kernels run interpreted, None before.
BACKEND: str | None = None


class _Kernels:
    """The callables the models use (`K.vehicle_step(...)`): the interpreted source until `ensure_compiled`
    replaces them by the compiled dispatchers."""


K = _Kernels()
for _name in _KERNELS:
    setattr(K, _name, _PY[_name])


def _interpreted(why: str) -> None:
    global BACKEND
    g = globals()
    g.update(_HELPERS)
    for name in _KERNELS:
        g[name] = _PY[name]
        setattr(K, name, _PY[name])
    BACKEND = f"python ({why})"
    _log.warning("vehicle-core kernels run interpreted (~10x slower than compiled): %s", why)


def _warm_up() -> None:
    """Call every entry point with the argument types the models pass (4 rotors): compiles them, or loads them
    from numba's cache."""
    n = 4
    y = np.zeros(13 + n)
    y[6] = 1.0
    par = np.zeros(P_N)
    par[P_MASS] = par[P_DIAG] = par[P_TWO] = 1.0
    rotors = np.zeros((n, R_N))
    work = np.zeros((5, 13 + n))
    cmd, acc, out = np.zeros(n), np.zeros(3), np.zeros(6 + 2 * n)
    ipar, bias = np.zeros(I_N), np.zeros(6)
    noise6, noise_n, esc_par = np.zeros((2, 6)), np.zeros((2, n)), np.zeros(2)
    K.physics_step(y, acc, cmd, par, rotors, work, 1e-3, 0)
    K.rhs(y, cmd, par, rotors, work[0])
    K.motor_currents(y, par, rotors, out[:n])
    K.imu_apply(out, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ipar, bias, noise6, 0)
    K.walk_bias(bias, ipar, noise6, 0)
    K.esc_apply(y[13:], out[:n], 0.0, 1.0, noise_n, 0, 0)
    arena, _ = pack([y, acc, out, cmd, par, rotors, work, ipar, bias, esc_par, noise6, noise6, noise_n], n)
    K.vehicle_step_packed(arena, F_PHYSICS | F_IMU | F_ESC, 0, 0, 0)
    K.vehicle_block(arena, np.zeros((2, 13 + n + 3 + 6 + 2 * n + 1)), 2, 0, 1000, 1000, 1000, F_PHYSICS,
                    F_IMU | F_BIAS_WALK, F_ESC | F_ESC_NOISE, 0, 0, 0, 1 << 62)
    ci, cf = np.zeros((2, 2), dtype=np.int64), np.zeros((2, 3))
    K.uwb_legs(ci, cf, 1, 5000, 0.0, 0.0, np.zeros((2, 3)), 0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0,
               64000, 5e-4, 2.0)


def pack(arrays, n_rotors):
    """One float64 arena holding copies of ``arrays`` (in the ``L_*`` order: y, acc, out, cmd, par, rotors, work,
    ipar, bias, esc_par, IMU noise, bias noise, ESC noise) and then their layout, and the arena views of the arrays
    (same shapes) that replace them."""
    sizes = [a.size for a in arrays]
    arena = np.zeros(sum(sizes) + L_N)
    lay = arena[arena.shape[0] - L_N:]
    views = []
    off = 0
    for k, (a, size) in enumerate(zip(arrays, sizes, strict=True)):
        view = arena[off:off + size].reshape(a.shape)
        view[...] = a
        views.append(view)
        lay[k] = off
        off += size
    lay[L_NROT], lay[L_NY] = n_rotors, arrays[0].size
    lay[L_RIMU], lay[L_RBIAS], lay[L_RESC] = arrays[10].shape[0], arrays[11].shape[0], arrays[12].shape[0]
    return arena, views


def ensure_compiled() -> str:
    """Compile the kernels (first call in a process; loads numba's cache when it is there) and return the
    backend: "numba <version>" or "python (<why>)"."""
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
            _log.warning("numba cannot cache the vehicle-core kernels (%s): compiling them in every process; "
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
