"""Compiled per-sample path of the GLR propeller-loss detector (numba): the anchored rate residual, the running
onset sums with the statistic's maximum, and the (3.3)/(3.4) prediction for the next sample.

`companion.failsafe.propeller_loss.GlrPropellerLossDetector` keeps the decisions (ESC residual, the threshold, the
fitted-gain window, the rearm time, the ESC hold) in Python and calls `advance` once per IMU sample, or
`advance_run` once for the samples of a block that need none of those decisions (`advance_block`); its docstring
has the equations. The state lives in float64 arrays the detector owns (layout below); kernels take and
return arrays, floats, ints and bools only.

Why compiled: at 4 hypotheses × 150 onsets the test is a few thousand multiply-adds, but done as a dozen numpy
calls on (8, 150) arrays plus ~100 lines of scalar Python per sample it cost ~35 µs; compiled, `advance` with its
Python decisions takes ~8 µs (``bench/bench_failsafe.py``), the kernel call itself ~4 µs.
The arithmetic follows the Python formulation operation by operation (IEEE double, no fast-math,
no contraction); the only summation that differs is the energy E = a·m(m+1)(2m+1)/6 + c·m, which numpy handed to
BLAS (`tests/companion/failsafe/test_glr_kernels.py` bounds the difference of Λ on replayed flights).

Without numba (or ``NUMBA_DISABLE_JIT=1``) the same source runs interpreted: the same statistics bit for bit,
but ~1.1 ms per sample (measured; ~30× the former numpy formulation, ~130× compiled) — not real time at a 1 kHz
IMU, so a wall-clock flight needs numba (a dependency of the project); one log line says so.
Compiled once per process at the first detector's construction
(``ensure_compiled``: 5.9 CPU s the first time); ``cache=True`` stores the machine code under
``companion/failsafe/__pycache__``, from which every later process loads it in 0.3–0.4 CPU s (the same cache rules as
`companion.estimation._kernels`).
"""

from __future__ import annotations

import logging
import math

import numpy as np

_log = logging.getLogger(__name__)

# ------------------------------------------------------------------------------------------- state layout
#: st: the filter and test state (scalars), then the signed speeds (omega_pred, omega_lag), the predicted
#: forces f_hat and the commands of this sample, n each.
(S_W0, S_W1, S_W2, S_HAS_W, S_BW0, S_BW1, S_BW2, S_BA, S_WD0, S_WD1, S_WD2, S_FP, S_ARMED, S_SUMS_DT, S_END,
 S_VALID, S_N) = range(17)

#: k: the constants (anchor frequencies, mass, time constants, (3.5) κ_τ, I_Pzz, weights, decision limits, the
#: drag matrix (3.8), I_B and I_B⁻¹ row by row).
(K_WN0, K_WN1, K_WN2, K_WN_SLOW, K_MASS, K_TAU_CMD, K_TAU_MOTOR, K_KTAU, K_IPZZ, K_WACC, K_THRESH, K_MIN_GAIN,
 K_MAX_GAIN, K_REARM) = range(14)
K_DRAG = 14
K_INERTIA = 23
K_INERTIA_INV = 32
K_N = 41

#: the longest step the filter integrates (s): a longer gap between IMU samples (a lost sample, a stall) counts as
#: this much, and so does a non-finite one (the detector's per-sample, block and kernel paths all clamp with it;
#: the C port, firmware_port/src/fs_glr_detector.c, at the same 0.02 s)
MAX_DT_S = 0.02


def state_size(n_rotors: int) -> int:
    return S_N + 4 * n_rotors


def omega_pred_at(n_rotors: int) -> int:
    return S_N


def omega_lag_at(n_rotors: int) -> int:
    return S_N + n_rotors


def f_hat_at(n_rotors: int) -> int:
    return S_N + 2 * n_rotors


def cmd_at(n_rotors: int) -> int:
    return S_N + 3 * n_rotors


#: rows: one IMU sample per row of a block (`advance_run`, `GlrPropellerLossDetector.advance_block`): the gyro
#: (rad/s, FLU), the accelerometer (m/s², FLU), Δt (s), airborne (1.0 or 0.0), then the n commanded signed speeds.
(B_GX, B_GY, B_GZ, B_AX, B_AY, B_AZ, B_DT, B_AIR, B_CMD) = range(9)


def row_size(n_rotors: int) -> int:
    return B_CMD + n_rotors


# ----------------------------------------------------------------------------------------------- kernels
def window_stats(st, k, ug, hidx, sums, wts, out, e0, e1, e2, ea, dt, singles, n_rot, n_h, w, full):  # noqa: ANN001, ANN201, E501
    """Push one residual into the running onset sums. Returns (m the onsets in the window, the hypothesis with the
    largest Λ, that Λ, its fitted gain S/E at the onset; (0, 0, S/E of the first) when no onset has S > 0); with
    ``full`` also out[0:H] = 2Λ where S > 0 (S|S|/E, negative elsewhere), out[H:2H] = S, out[2H:3H] = E per
    hypothesis (rows) and onset (columns 0..m−1, oldest first)."""
    fh = S_N + 2 * n_rot
    m = k[K_MASS]
    wa = k[K_WACC]
    coef = np.empty(4 * n_h)
    c2min = math.inf
    if singles:  # one rotor per hypothesis (the default)
        dt2 = dt * dt
        wq = wa * ea
        for h in range(n_h):
            j = hidx[h, 0]
            x = st[fh + j]
            c = -x / m
            coef[h] = x * (ug[j, 0] * e0 + ug[j, 1] * e1 + ug[j, 2] * e2) * dt  # Δt s_kᵀ W_g e per unit ramp
            coef[n_h + h] = c * wq
            coef[2 * n_h + h] = dt2 * (x * x * ug[j, 3 + j])
            cv = c * c * wa
            coef[3 * n_h + h] = cv
            if cv < c2min:
                c2min = cv
    else:
        for h in range(n_h):
            pk = 0.0
            a2 = 0.0
            fsum = 0.0
            for ia in range(hidx.shape[1]):
                a = hidx[h, ia]
                if a < 0:
                    break
                fa = st[fh + a]
                pk += fa * (ug[a, 0] * e0 + ug[a, 1] * e1 + ug[a, 2] * e2)
                fsum += fa
                for ib in range(hidx.shape[1]):
                    b = hidx[h, ib]
                    if b < 0:
                        break
                    a2 += fa * st[fh + b] * ug[a, 3 + b]
            c = -fsum / m
            coef[h] = pk * dt
            coef[n_h + h] = c * wa * ea
            coef[2 * n_h + h] = dt * dt * a2
            cv = c * c * wa
            coef[3 * n_h + h] = cv
            if cv < c2min:
                c2min = cv
    valid = int(st[S_VALID])
    nv = valid + 1 if valid < w else w
    end = int(st[S_END])
    cap = sums.shape[1]
    rows = 2 * n_h
    if end >= cap:  # compact: the window's onsets to the front, the rest zero (new onsets start at 0)
        keep = nv - 1
        for r in range(rows):
            for c in range(keep):
                sums[r, c] = sums[r, end - keep + c]
            for c in range(keep, cap):
                sums[r, c] = 0.0
        end = keep
    base = end - nv + 1
    if dt != st[S_SUMS_DT]:  # the ramp rows hold Δt·R with this sample's Δt (S = Δt R + Q for every onset)
        if nv > 1:
            ratio = dt / st[S_SUMS_DT]
            for r in range(n_h):
                for c in range(nv - 1):
                    sums[r, base + c] *= ratio
        st[S_SUMS_DT] = dt
    off = w - nv
    for r in range(rows):
        cr = coef[r]
        row = sums[r, base:base + nv]  # on 1-D row views the compiler vectorises the loop (~4x, measured)
        wr = wts[r, off:off + nv]
        for c in range(nv):
            row[c] += cr * wr[c]
    st[S_END] = end + 1
    st[S_VALID] = nv
    floor = not c2min > 1e-200  # else E ≥ c² w_a > 1e-200 at every onset
    # the largest 2Λ: the first one (numpy's argmax order: hypotheses, then onsets; a NaN wins)
    bh = 0
    bc = 0
    bv = -math.inf
    nan = False
    for h in range(n_h):
        av = coef[2 * n_h + h]
        cv = coef[3 * n_h + h]
        for c in range(nv):
            s = sums[h, base + c] + sums[n_h + h, base + c]
            en = av * wts[rows, off + c] + cv * wts[rows + 1, off + c]
            if floor and en < 1e-300:  # np.maximum(E, 1e-300)
                en = 1e-300
            v = abs(s) * s / en
            if full:
                out[h, c] = v
                out[n_h + h, c] = s
                out[2 * n_h + h, c] = en
            if not nan and (v > bv or math.isnan(v)):
                bh, bc, bv = h, c, v
                nan = math.isnan(v)
    if not bv > 0.0:  # no onset with S > 0: Λ = 0 everywhere, report the first (as an argmax over zeros)
        bh, bc = 0, 0
        lam = 0.0
    else:
        lam = 0.5 * bv
    av = coef[2 * n_h + bh]
    cv = coef[3 * n_h + bh]
    s = sums[bh, base + bc] + sums[n_h + bh, base + bc]
    en = av * wts[rows, off + bc] + cv * wts[rows + 1, off + bc]
    if floor and en < 1e-300:
        en = 1e-300
    return nv, bh, lam, s / en


def predict(st, k, rt, w0, w1, w2, n_rot):  # noqa: ANN001, ANN201
    """The predicted forces f̂ (3.4) on the air-relative speeds and the angular acceleration (3.3) at the body rate w
    (as `Multicopter.angular_acceleration`), into st."""
    op = S_N
    fh = S_N + 2 * n_rot
    for i in range(n_rot):
        st[fh + i] = 0.0
    fsum = 0.0
    ssum = 0.0
    ss = 0.0
    mx = 0.0
    my = 0.0
    mz = 0.0
    for r in range(rt.shape[0]):
        j = int(rt[r, 0])
        s = st[op + j] + w2  # air-relative ([P3] §2.1)
        sa = s * abs(s)
        f = rt[r, 1] * sa
        if f > 0.0:  # else clipped to 0 N: no force, no speed
            st[fh + j] = f
            fsum += f
            ssum += s
            ss += sa
            mx += rt[r, 2] * f
            my += rt[r, 3] * f
            mz += rt[r, 4] * f
    mz -= k[K_KTAU] * ss  # (3.5)
    wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    d = K_DRAG
    mx -= wn * (k[d] * w0 + k[d + 1] * w1 + k[d + 2] * w2)  # (3.8)
    my -= wn * (k[d + 3] * w0 + k[d + 4] * w1 + k[d + 5] * w2)
    mz -= wn * (k[d + 6] * w0 + k[d + 7] * w1 + k[d + 8] * w2)
    i = K_INERTIA
    h0 = k[i] * w0 + k[i + 1] * w1 + k[i + 2] * w2
    h1 = k[i + 3] * w0 + k[i + 4] * w1 + k[i + 5] * w2
    h2 = k[i + 6] * w0 + k[i + 7] * w1 + k[i + 8] * w2 + k[K_IPZZ] * ssum
    x0 = mx - (w1 * h2 - w2 * h1)  # − ω × (I_B ω + z_B I_Pzz Σ s_i)
    x1 = my - (w2 * h0 - w0 * h2)
    x2 = mz - (w0 * h1 - w1 * h0)
    v = K_INERTIA_INV
    st[S_WD0] = k[v] * x0 + k[v + 1] * x1 + k[v + 2] * x2
    st[S_WD1] = k[v + 3] * x0 + k[v + 4] * x1 + k[v + 5] * x2
    st[S_WD2] = k[v + 6] * x0 + k[v + 7] * x1 + k[v + 8] * x2
    st[S_FP] = fsum


def advance(st, k, rt, ug, hidx, sums, wts, out, gx, gy, gz, az, dt, airborne, has_model, run_test, singles,  # noqa: ANN001, ANN201, E501
            n_rot, n_h, w):
    """One IMU sample after the ESC residual (the commands at st[cmd_at(n)]): the anchored residual, the test when
    ``run_test``, the prediction for the next sample. Returns (tested, best hypothesis, Λ, fitted gain, Λ ≥ h with
    the gain in range and the rearm time passed, the residual e0, e1, e2, e_a (zeros on a (re)anchoring sample))."""
    tested = False
    hb = 0
    lam = 0.0
    gain = 0.0
    cand = False
    e0 = 0.0
    e1 = 0.0
    e2 = 0.0
    ea = 0.0
    if st[S_HAS_W] == 0.0 or not airborne or not has_model:
        st[S_W0] = gx
        st[S_W1] = gy
        st[S_W2] = gz
        st[S_HAS_W] = 1.0
        st[S_BW0] = 0.0
        st[S_BW1] = 0.0
        st[S_BW2] = 0.0
        st[S_VALID] = 0.0
        st[S_ARMED] = 0.0
        if has_model:
            st[S_BA] = az - st[S_FP] / k[K_MASS] if not airborne else 0.0
    else:
        wn0 = k[K_WN0]
        wn1 = k[K_WN1]
        wn2 = k[K_WN2]
        bw0 = st[S_BW0]
        bw1 = st[S_BW1]
        bw2 = st[S_BW2]
        m0 = st[S_W0] + dt * (st[S_WD0] + bw0)
        m1 = st[S_W1] + dt * (st[S_WD1] + bw1)
        m2 = st[S_W2] + dt * (st[S_WD2] + bw2)
        e0 = gx - m0
        e1 = gy - m1
        e2 = gz - m2
        g0 = 2.0 * wn0 * dt
        g1 = 2.0 * wn1 * dt
        g2 = 2.0 * wn2 * dt
        st[S_W0] = m0 + (1.0 if 1.0 < g0 else g0) * e0
        st[S_W1] = m1 + (1.0 if 1.0 < g1 else g1) * e1
        st[S_W2] = m2 + (1.0 if 1.0 < g2 else g2) * e2
        st[S_BW0] = bw0 + wn0 * wn0 * dt * e0
        st[S_BW1] = bw1 + wn1 * wn1 * dt * e1
        st[S_BW2] = bw2 + wn2 * wn2 * dt * e2
        ea = az - st[S_FP] / k[K_MASS] - st[S_BA]
        gs = k[K_WN_SLOW] * dt
        st[S_BA] += (1.0 if 1.0 < gs else gs) * ea
        st[S_ARMED] += dt
        if run_test:
            nv, hb, lam, gain = window_stats(st, k, ug, hidx, sums, wts, out, e0, e1, e2, ea, dt, singles, n_rot,
                                             n_h, w, False)
            tested = True
            cand = lam >= k[K_THRESH] and k[K_MIN_GAIN] <= gain <= k[K_MAX_GAIN] and st[S_ARMED] >= k[K_REARM]
    # prediction for the next sample: the commands' average (command_tau_s ≥ the motor lag), (3.4), (3.3)
    ac = dt / k[K_TAU_CMD]
    am = dt / k[K_TAU_MOTOR]
    if 1.0 < ac:
        ac = 1.0
    if 1.0 < am:
        am = 1.0
    op = S_N
    ol = S_N + n_rot
    cm = S_N + 3 * n_rot
    for i in range(n_rot):
        c = st[cm + i]
        o = st[op + i]
        st[op + i] = o + ac * (c - o)
        o = st[ol + i]
        st[ol + i] = o + am * (c - o)
    if has_model:
        predict(st, k, rt, gx, gy, gz, n_rot)
    return tested, hb, lam, gain, cand, e0, e1, e2, ea


def advance_run(st, k, rt, ug, hidx, sums, wts, out, rows, i0, i1, has_model, run_test, singles, n_rot, n_h, w,  # noqa: ANN001, ANN201, E501
                thresh, confirm_gain):
    """`advance` for the rows i0, i0 + 1, … < i1 of a block (layout ``B_*``) as long as nothing needs the detector's
    Python decisions: it stops *before* a row that is not plain (a value not finite or ≥ 1e300 in magnitude, or
    Δt ≤ 0: the per-sample path decides what to do with it) and *after* a row whose test may decide (Λ ≥ h with
    the fitted gain in [min_gain, max_gain] and the rearm time passed, or Λ ≥ ``thresh`` with the gain in
    [``confirm_gain``, min_gain) and the rearm time passed). The caller runs no ESC residual on these rows
    (no ESC sample, none pending). Returns (the row after the last one run, then `advance`'s tested, best
    hypothesis, Λ, fitted gain, candidate of that row, and whether it needs the decision)."""
    tested = False
    hb = 0
    lam = 0.0
    gain = 0.0
    cand = False
    cm = S_N + 3 * n_rot
    i = i0
    while i < i1:
        plain = rows[i, B_DT] > 0.0
        for c in range(B_CMD + n_rot):
            if not abs(rows[i, c]) < 1e300:  # NaN fails too; below 1e300 no sum of the inputs overflows
                plain = False
        if not plain:
            break
        for c in range(n_rot):
            st[cm + c] = rows[i, B_CMD + c]
        dt = rows[i, B_DT]
        if not dt <= MAX_DT_S:
            dt = MAX_DT_S
        tested, hb, lam, gain, cand, _e0, _e1, _e2, _ea = advance(
            st, k, rt, ug, hidx, sums, wts, out, rows[i, B_GX], rows[i, B_GY], rows[i, B_GZ], rows[i, B_AZ], dt,
            rows[i, B_AIR] != 0.0, has_model, run_test, singles, n_rot, n_h, w)
        i += 1
        if tested and (cand or (lam >= thresh and confirm_gain <= gain and gain < k[K_MIN_GAIN]
                                and st[S_ARMED] >= k[K_REARM])):
            return i, tested, hb, lam, gain, cand, True
    return i, tested, hb, lam, gain, cand, False


def window_only(st, k, ug, hidx, sums, wts, out, e0, e1, e2, ea, dt, singles, n_rot, n_h, w):  # noqa: ANN001, ANN201
    """`window_stats` as its own entry point (`GlrPropellerLossDetector.statistics`)."""
    return window_stats(st, k, ug, hidx, sums, wts, out, e0, e1, e2, ea, dt, singles, n_rot, n_h, w, True)[0]


# ------------------------------------------------------------------------------------------ compilation
#: The kernels, in the order they are compiled (callees first).
_KERNELS = ("window_stats", "predict", "advance", "advance_run", "window_only")
_PY = {name: globals()[name] for name in _KERNELS}

#: "numba <version>" once compiled, "python (<why>)" when the kernels run interpreted, None before the first call.
BACKEND: str | None = None


class _Kernels:
    """The callables the detector uses (`K.advance(...)`), set by `ensure_compiled`."""


K = _Kernels()
for _name in _KERNELS:
    setattr(K, _name, _PY[_name])


def _interpreted(why: str) -> None:
    global BACKEND
    g = globals()
    for name in _KERNELS:
        g[name] = _PY[name]
        setattr(K, name, _PY[name])
    BACKEND = f"python ({why})"
    _log.warning("GLR detector kernels run interpreted (~1 ms per IMU sample: not real time at 1 kHz): %s", why)


def _warm_up() -> None:
    """Call the entry points once with the argument types the detector passes (singles and pairs): compiles them,
    or loads them from numba's cache."""
    n, n_h, w = 4, 2, 3
    st = np.zeros(state_size(n))
    kk = np.ones(K_N)
    rt = np.zeros((1, 5))
    ug = np.zeros((n, 3 + n))
    hidx = np.zeros((n_h, 2), dtype=np.int64)
    hidx[:, 1] = -1
    sums = np.zeros((2 * n_h, 4 * w))
    wts = np.ones((2 * n_h + 2, w))
    out = np.zeros((3 * n_h, w))
    for singles in (True, False):
        K.advance(st, kk, rt, ug, hidx, sums, wts, out, 0.0, 0.0, 0.0, 0.0, 1e-3, True, True, True, singles, n,
                  n_h, w)
        K.window_only(st, kk, ug, hidx, sums, wts, out, 0.0, 0.0, 0.0, 0.0, 1e-3, singles, n, n_h, w)
        K.advance_run(st, kk, rt, ug, hidx, sums, wts, out, np.zeros((2, row_size(n))), 0, 2, True, True, singles, n,
                      n_h, w, 1.0, 0.5)


def ensure_compiled() -> str:
    """Compile the kernels (first call in a process; loads numba's cache when it is there) and return the backend:
    "numba <version>" or "python (<why>)"."""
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
        try:
            compiled = {}
            for name in _KERNELS:  # callees first: the later kernels resolve them as compiled globals
                compiled[name] = g[name] = numba.njit(cache=True)(_PY[name])
        except RuntimeError as exc:                         # no writable cache directory anywhere
            _log.warning("numba cannot cache the GLR kernels (%s): compiling them in every process; set "
                         "NUMBA_CACHE_DIR to a writable directory", str(exc).split(":")[0])
            for name in _KERNELS:
                compiled[name] = g[name] = numba.njit(_PY[name])
        for name in _KERNELS:
            setattr(K, name, compiled[name])
        _warm_up()
    except Exception as exc:                                # a numba/llvmlite that cannot compile here
        _interpreted(f"numba {numba.__version__} failed to compile them: {type(exc).__name__}: "
                     f"{str(exc).strip().splitlines()[0] if str(exc).strip() else ''}")
        return BACKEND
    BACKEND = f"numba {numba.__version__}"
    return BACKEND
