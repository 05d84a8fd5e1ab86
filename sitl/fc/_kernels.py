"""Compiled kernels (numba) of the emulated flight stack's fast loops: the body-rate PID (500 Hz), the control
allocation with saturation handling (500 Hz), both fused with the rotor speed commands into the stack's one
500 Hz call (`rate_step`, its state kept in its one array), the attitude controller (250 Hz) and the onboard
estimator's prediction (250 Hz).

`sitl.fc.control`'s `RateController`, `ControlAllocator` and `AttitudeController` are thin wrappers over these:
they cache the gains and hold the state; the arithmetic is here, once, as plain Python on floats and float64
arrays, written so that compiled and interpreted runs give the same bits (the same operations in the same order,
each comparison as the branch of the Python it replaced, IEEE double without fast-math; libm's sqrt, acos, cos
and sin). Without numba the same functions run interpreted (``NUMBA_DISABLE_JIT=1`` does the same), slower and
one log line says so.

Start-up: `load()` (called when a controller is built, never inside a loop) compiles the kernels for their one
signature each, or with ``cache=True`` loads the machine code from ``sitl/fc/__pycache__`` (``NUMBA_CACHE_DIR``
when set). The cache is keyed on this file's time stamp: the `uwbproto.rotation` helpers compiled into the
attitude kernel are not tracked, so after editing those, touch this file.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from uwbproto.rotation import quat_conj, quat_mul, quat_mul_rotvec, quat_normalize, quat_rotate

_log = logging.getLogger(__name__)

# helpers from other modules the kernels call; `load` replaces them by compiled versions (numba resolves a kernel's
# globals when it compiles it)
_qmul = quat_mul
_qconj = quat_conj
_qrot = quat_rotate
_qmul_rotvec = quat_mul_rotvec
_qnorm = quat_normalize
_HELPERS = {"_qmul": quat_mul, "_qconj": quat_conj, "_qrot": quat_rotate, "_qmul_rotvec": quat_mul_rotvec,
            "_qnorm": quat_normalize}


def rate_pid(gains: np.ndarray, dt_s: float, r0: float, r1: float, r2: float, l0: float, l1: float, l2: float,
             s0: float, s1: float, s2: float, i0: float, i1: float, i2: float, landed: bool, sat0: bool, sat1: bool,
             sat2: bool) -> tuple[float, float, float, float, float, float]:
    """PX4 ``RateControl`` on the three axes: ``gains`` = per axis (P, I, D, K, FF, integrator limit) flattened;
    rate ``r``, previous rate ``l``, setpoint ``s``, integrators ``i``. Returns (torque x3, new integrators x3)."""
    out = [0.0, 0.0, 0.0, i0, i1, i2]
    rate = (r0, r1, r2)
    last = (l0, l1, l2)
    sp = (s0, s1, s2)
    sat = (sat0, sat1, sat2)
    for j in range(3):
        kp, ki, kd, k, ff, ilim = (gains[6 * j], gains[6 * j + 1], gains[6 * j + 2], gains[6 * j + 3],
                                   gains[6 * j + 4], gains[6 * j + 5])
        err = sp[j] - rate[j]
        deriv = (rate[j] - last[j]) / dt_s if dt_s > 0 else 0.0
        out[j] = k * (kp * err + out[3 + j] - kd * deriv) + ff * sp[j]
        if not landed and not sat[j]:
            x = out[3 + j] + k * ki * err * dt_s
            out[3 + j] = -ilim if x < -ilim else ilim if x > ilim else x
        elif landed:
            out[3 + j] = 0.0
    return out[0], out[1], out[2], out[3], out[4], out[5]


def allocate(thrust: float, t0: float, t1: float, t2: float, mix_roll: np.ndarray, mix_pitch: np.ndarray,
             mix_thrust: np.ndarray, mix_yaw: np.ndarray, u: np.ndarray) -> tuple[bool, bool]:
    """Per-motor normalised thrust into ``u`` from collective ``thrust`` and normalised torque (t0, t1, t2), with
    PX4's MC_AIRMODE = 0 saturation handling (see `ControlAllocator`); returns (roll/pitch saturated, yaw
    saturated). Each comparison is written as the min()/max() it stands for (same result for ties and signed
    zeros: max(a, b) is a unless b > a, min(a, b) is a unless b < a)."""
    n = u.shape[0]
    thrust = 0.0 if thrust < 0.0 else 1.0 if thrust > 1.0 else thrust
    rp = np.empty(n)
    base = np.empty(n)
    top = -math.inf
    for i in range(n):
        x = mix_roll[i] * t0 + mix_pitch[i] * t1
        bb = mix_thrust[i] * thrust
        rp[i] = x
        base[i] = bb
        if bb + x > top:
            top = bb + x
    # lower the collective (never raise it) until the largest motor fits, then scale roll/pitch down until the
    # smallest one does
    shift = top - 1.0 if top - 1.0 > 0.0 else 0.0
    scale = 1.0
    for i in range(n):
        x = rp[i]
        bb = base[i] - shift
        base[i] = bb
        if x < 0.0:
            r = (0.0 if 0.0 > bb else bb) / -x
            if r < scale:
                scale = r
    for i in range(n):
        v = base[i] + scale * rp[i]
        v = 0.0 if 0.0 > v else v
        u[i] = 1.0 if 1.0 < v else v
    sat_rp = scale < 1.0
    # yaw with what is left
    k_yaw = 1.0
    for i in range(n):
        y = mix_yaw[i] * t2
        ui = u[i]
        if y > 0:
            room = 1.0 - ui
            r = (room if room > 0.0 else 0.0) / y
        elif y < 0:
            r = (ui if ui > 0.0 else 0.0) / -y
        else:
            continue
        if r < k_yaw:
            k_yaw = r
    for i in range(n):
        v = u[i] + k_yaw * (mix_yaw[i] * t2)
        v = 0.0 if 0.0 > v else v
        u[i] = 1.0 if 1.0 < v else v
    return sat_rp, k_yaw < 1.0


def attitude(qw: float, qx: float, qy: float, qz: float, pw: float, px: float, py: float, pz: float,
             yaw_rate_ff: float, g0: float, g1: float, g2: float, yaw_w: float, lim0: float, lim1: float,
             lim2: float) -> tuple[float, float, float]:
    """PX4 ``AttitudeControl``: body-rate setpoint from attitude ``q`` and setpoint ``p`` (both q_ENU_FLU), tilt
    before yaw (the yaw part scaled by ``yaw_w``), gains g, yaw-rate feed-forward, rate limits ``lim``."""
    q = (qw, qx, qy, qz)
    q_sp = (pw, px, py, pz)
    # body z axes (thrust directions) in world axes, R(q) e3
    e_z = _qrot(q, (0.0, 0.0, 1.0))
    e_z_d = _qrot(q_sp, (0.0, 0.0, 1.0))
    # reduced attitude: the shortest rotation from the current thrust axis to the desired one (world frame)
    cx = e_z[1] * e_z_d[2] - e_z[2] * e_z_d[1]
    cy = e_z[2] * e_z_d[0] - e_z[0] * e_z_d[2]
    cz = e_z[0] * e_z_d[1] - e_z[1] * e_z_d[0]
    dot = e_z[0] * e_z_d[0] + e_z[1] * e_z_d[1] + e_z[2] * e_z_d[2]
    if dot > -0.999999:
        qr = (1.0 + dot, cx, cy, cz)
    else:
        qr = (0.0, 1.0, 0.0, 0.0)
    n = math.sqrt(0.0 + qr[0] * qr[0] + qr[1] * qr[1] + qr[2] * qr[2] + qr[3] * qr[3])
    qr = (qr[0] / n, qr[1] / n, qr[2] / n, qr[3] / n)
    q_red = _qmul(qr, q)
    # the remaining yaw rotation, scaled by the yaw weight
    q_mix = _qmul(_qconj(q_red), q_sp)
    w = q_mix[0]
    w = -1.0 if w < -1.0 else 1.0 if w > 1.0 else w
    if w < 0:
        q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w = -w
    angle_w = math.acos(-1.0 if w < -1.0 else 1.0 if w > 1.0 else w) * yaw_w
    sz = q_mix[3]
    q_mix = (math.cos(angle_w), 0.0, 0.0, math.sin(angle_w) * (1.0 if sz >= 0 else -1.0))
    q_d = _qmul(q_red, q_mix)
    qe = _qmul(_qconj(q), q_d)
    sign = 1.0 if qe[0] >= 0 else -1.0
    e0, e1, e2 = 2 * sign * qe[1], 2 * sign * qe[2], 2 * sign * qe[3]
    r0, r1, r2 = g0 * e0, g1 * e1, g2 * e2
    # yaw-rate feed-forward (world z in body axes)
    if yaw_rate_ff != 0.0 and math.isfinite(yaw_rate_ff):
        zb = _qrot((qw, -qx, -qy, -qz), (0.0, 0.0, 1.0))  # Rᵀ e3
        r0 += zb[0] * yaw_rate_ff
        r1 += zb[1] * yaw_rate_ff
        r2 += zb[2] * yaw_rate_ff
    return (-lim0 if r0 < -lim0 else lim0 if r0 > lim0 else r0, -lim1 if r1 < -lim1 else lim1 if r1 > lim1 else r1,
            -lim2 if r2 < -lim2 else lim2 if r2 > lim2 else r2)


#: the layout of `rate_step`'s one array (`sitl.fc.control.RateController` builds it): the gains, the loop's state,
#: its constants, then the allocator's mix columns, the spin directions and the outputs, ``n`` motors each
RS_GAINS, RS_INT, RS_LAST, RS_HAS_LAST, RS_SAT, RS_FMIN, RS_FMAX, RS_KF, RS_MIX = 0, 18, 21, 24, 25, 28, 29, 30, 31


def rate_step(a: np.ndarray, n: int, dt_s: float, r0: float, r1: float, r2: float, s0: float, s1: float, s2: float,
              landed: bool, thrust: float, yaw_rate: float) -> None:
    """One pass of the 500 Hz loop on the array ``a`` (layout ``RS_*``; the state stays in it between calls, so
    the call passes one array instead of eight and the state's fourteen scalars): `rate_pid` with the previous
    rate (the current one on the first call after a reset) and the previous call's saturation, then `allocate`
    into u, then the rotor speed commands into cmd (|Ω_i| from u_i f_max, at least f_min, minus the spin
    direction σ_i times the yaw rate). u and cmd are the array's last 2 n entries."""
    if a[RS_HAS_LAST] != 0.0:
        l0, l1, l2 = a[RS_LAST], a[RS_LAST + 1], a[RS_LAST + 2]
    else:
        l0, l1, l2 = r0, r1, r2
    a[RS_LAST] = r0
    a[RS_LAST + 1] = r1
    a[RS_LAST + 2] = r2
    a[RS_HAS_LAST] = 1.0
    t0, t1, t2, i0, i1, i2 = _rate_pid(a[RS_GAINS:RS_GAINS + 18], dt_s, r0, r1, r2, l0, l1, l2, s0, s1, s2,
                                       a[RS_INT], a[RS_INT + 1], a[RS_INT + 2], landed, a[RS_SAT] != 0.0,
                                       a[RS_SAT + 1] != 0.0, a[RS_SAT + 2] != 0.0)
    a[RS_INT] = i0
    a[RS_INT + 1] = i1
    a[RS_INT + 2] = i2
    m = RS_MIX
    u = a[m + 5 * n:m + 6 * n]
    sat_rp, sat_yaw = _allocate(thrust, t0, t1, t2, a[m:m + n], a[m + n:m + 2 * n], a[m + 2 * n:m + 3 * n],
                                a[m + 3 * n:m + 4 * n], u)
    a[RS_SAT] = 1.0 if sat_rp else 0.0
    a[RS_SAT + 1] = 1.0 if sat_rp else 0.0
    a[RS_SAT + 2] = 1.0 if sat_yaw else 0.0
    f_min, f_max, kappa_f = a[RS_FMIN], a[RS_FMAX], a[RS_KF]
    for i in range(n):
        f = u[i] * f_max
        a[m + 6 * n + i] = abs(math.sqrt((f if f > f_min else f_min) / kappa_f) - a[m + 4 * n + i] * yaw_rate)


def predict(dt: float, q0: float, q1: float, q2: float, q3: float, w0: float, w1: float, w2: float, f0: float,
            f1: float, f2: float, b0: float, b1: float, b2: float, c0: float, c1: float, c2: float, aided: bool,
            g: float, tilt_tau_s: float, bias_tau_s: float, p0: float, p1: float, p2: float, v0: float, v1: float,
            v2: float) -> tuple[float, ...]:
    """One prediction step of `sitl.fc.estimator.OnboardEstimator` (its ``predict`` checks ``dt`` and the sample):
    attitude ``q`` with gyro ``w`` (bias ``b`` removed, the pending world-frame correction ``c`` applied in body
    axes, unaided: the tilt pulled towards the accelerometer's ``f``), the bias from the corrections, then position
    and velocity with the specific force rotated to the world minus gravity. Returns q x4, bias x3, body rate x3,
    world acceleration x3, position x3, velocity x3."""
    w = (w0 - b0, w1 - b1, w2 - b2)
    q = (q0, q1, q2, q3)
    if not aided:
        # unaided: pull the tilt towards the accelerometer's direction (near-hover assumption)
        f_w = _qrot(q, (f0, f1, f2))
        norm = math.sqrt(f_w[0] ** 2 + f_w[1] ** 2 + f_w[2] ** 2)
        if norm > 0.5 * g:
            k = dt / tilt_tau_s
            c0 += k * (f_w[1] / norm)
            c1 += k * (-f_w[0] / norm)
    # apply the world-frame correction in body axes
    corr_b = _qrot((q0, -q1, -q2, -q3), (c0, c1, c2))
    # slow gyro bias from the corrections (bias = − mean correction rate)
    kb = dt / bias_tau_s
    b0 -= kb * corr_b[0] / dt if dt > 0 else 0.0
    b1 -= kb * corr_b[1] / dt if dt > 0 else 0.0
    b2 -= kb * corr_b[2] / dt if dt > 0 else 0.0
    qn = _qnorm(_qmul_rotvec(q0, q1, q2, q3, w[0] * dt + corr_b[0], w[1] * dt + corr_b[1], w[2] * dt + corr_b[2]))
    f_w = _qrot(qn, (f0, f1, f2))
    a0, a1, a2 = f_w[0], f_w[1], f_w[2] - g
    p0 += dt * v0 + 0.5 * dt * dt * a0
    v0 += dt * a0
    p1 += dt * v1 + 0.5 * dt * dt * a1
    v1 += dt * a1
    p2 += dt * v2 + 0.5 * dt * dt * a2
    v2 += dt * a2
    return (qn[0], qn[1], qn[2], qn[3], b0, b1, b2, w[0], w[1], w[2], a0, a1, a2, p0, p1, p2, v0, v1, v2)


_rate_pid = rate_pid
_allocate = allocate
_PY = {"rate_pid": rate_pid, "allocate": allocate, "attitude": attitude, "rate_step": rate_step,
       "predict": predict}
_SIGNATURES = {
    "rate_pid": "UniTuple(f8, 6)(f8[::1], " + ", ".join(["f8"] * 13) + ", b1, b1, b1, b1)",
    "allocate": "UniTuple(b1, 2)(f8, f8, f8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1])",
    "attitude": "UniTuple(f8, 3)(" + ", ".join(["f8"] * 16) + ")",
    "rate_step": "none(f8[::1], i8, " + ", ".join(["f8"] * 7) + ", b1, f8, f8)",
}
_SIGNATURES["predict"] = ("UniTuple(f8, 19)(" + ", ".join(["f8"] * 17) + ", b1, " + ", ".join(["f8"] * 9) + ")")
#: compiled first: the kernels the later ones call (under their ``_`` names)
_CALLED = {"rate_pid": "_rate_pid", "allocate": "_allocate"}
BACKEND: str | None = None


def _interpreted(why: str) -> str:
    global BACKEND
    BACKEND = "python"
    _log.warning("flight-stack kernels run interpreted (%s): the rate loop is several times slower", why)
    return BACKEND


def load() -> str:
    """Compile (or load from numba's cache) the kernels once per process; returns the backend in use
    ("numba <version>" or "python")."""
    global BACKEND
    if BACKEND is not None:
        return BACKEND
    try:
        import numba
    except ImportError:
        return _interpreted("numba is not installed")
    g = globals()
    try:
        for name, fn in _HELPERS.items():
            g[name] = numba.njit(fn)
        compiled = {}
        for name in _PY:  # in order: a kernel is compiled after the ones it calls
            try:
                compiled[name] = numba.njit(_SIGNATURES[name], cache=True)(_PY[name])
            except RuntimeError as exc:  # no writable cache directory anywhere
                _log.warning("numba cannot cache the flight-stack kernel %s (%s): compiling it in every process",
                             name, str(exc).split(":")[0])
                compiled[name] = numba.njit(_SIGNATURES[name])(_PY[name])
            if name in _CALLED:
                g[_CALLED[name]] = compiled[name]
    except Exception as exc:  # noqa: BLE001 - a numba/llvmlite that cannot compile here
        g.update(_HELPERS)
        g.update({alias: _PY[name] for name, alias in _CALLED.items()})
        return _interpreted(f"numba {numba.__version__} failed to compile them: {type(exc).__name__}")
    g.update(compiled)
    BACKEND = f"numba {numba.__version__}"
    return BACKEND
