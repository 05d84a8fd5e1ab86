"""UWB range measurement model with the Mahalanobis gate (P6 (6.10), §4.3).

    z_uwb,i = ‖p_i − x‖ + η_uwb                                                                  (6.10)
    h_i = ‖p_i − x̂‖,   H_uwb = [(x̂ − p_i)ᵀ/‖x̂ − p_i‖, 0₁ₓ₃, 0₁ₓ₃],   R = Var(η_uwb)

R is the thesis' 0.0625 m² (`UwbNoise.FIXED`) or, per range, the radio's reported σ² floored and inflated
(`UwbNoise.REPORTED`, `EkfParams.range_var_m2`).

A scalar update with three nonzeros in H. The outlier test ([P6] §4.3) compares the normalised innovation
squared ν²/s with the gate; `EkfParams.uwb_gate_mode` says whether the thesis' "3" is read literally
(ν²/s > 3, default) or as 3σ (ν²/s > 9) (`docs/estimation.md` §1 item 4). The test is done as ν² > gate · s (no
division); `test_ratio` = ν²/(s · gate_nis) is the PX4-style ratio (> 1 rejected).

Late measurements: a range stamped `delay_s` before the filter time is compared with the position
extrapolated back, x̂ − R_ref ρ̂ · delay (first order; H keeps its position part only). The runtime bounds the
delay (`SupervisorParams.max_delay_s`).

References
----------
[P6] (6.10), §4.3, §6.1; `docs/estimation.md` §1 item 4.
"""

from __future__ import annotations

import math

import numpy as np

from uwbproto.rotation import quat_to_matrix9

from .ekf import finalize, reset_attitude
from .params import EkfParams
from .state import EkfState, FloatArray, Innovation, Reason, accepted, innovation_test_ratio, rejected

__all__ = ["update_range", "range_prediction"]


def range_prediction(state: EkfState, anchor_W_m: FloatArray | tuple[float, float, float],
                     delay_s: float = 0.0
                     ) -> tuple[float, tuple[float, float, float]]:
    """h = ‖x̂(t − delay) − p_i‖ and the unit vector u = (x̂ − p_i)/h (the position part of H_uwb)."""
    px, py, pz = state.x[0:3].tolist()
    if delay_s != 0.0:
        vx, vy, vz = state.x[3:6].tolist()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_matrix9(*state.q_ref.tolist())
        px -= delay_s * (r00 * vx + r01 * vy + r02 * vz)
        py -= delay_s * (r10 * vx + r11 * vy + r12 * vz)
        pz -= delay_s * (r20 * vx + r21 * vy + r22 * vz)
    ax, ay, az = anchor_W_m.tolist() if isinstance(anchor_W_m, np.ndarray) else anchor_W_m
    dx, dy, dz = px - ax, py - ay, pz - az
    h = math.sqrt(dx * dx + dy * dy + dz * dz)
    if h == 0.0:
        return 0.0, (0.0, 0.0, 0.0)
    return h, (dx / h, dy / h, dz / h)


def update_range(state: EkfState, range_m: float, anchor_W_m: FloatArray | tuple[float, float, float],
                 params: EkfParams, *, delay_s: float = 0.0, var_m2: float | None = None,
                 bias_index: int | None = None) -> tuple[EkfState, Innovation]:
    """One UWB range update with the Mahalanobis gate, then the measurement reset.

    Parameters
    ----------
    state : EkfState
    range_m : float — measured range to the anchor, m
    anchor_W_m : ndarray or tuple, shape (3,) — anchor position p_i, m, frame W
    params : EkfParams
    delay_s : float — how long before the filter time the range was taken, s (≥ 0)
    var_m2 : float, optional — Var(η_uwb) of this range, m² (`EkfParams.range_var_m2`); default `uwb_var_m2`
    bias_index : int, optional — the state index of this anchor's range bias b_i (`anchor_bias.py`): then
        h = ‖p_i − x̂‖ + b̂_i and H has a 1 in that column. None: the 9-state model (6.10).

    Returns
    -------
    (EkfState, Innovation) — the state is returned unchanged (the same object) when the range is rejected:
    NON_FINITE, OUT_OF_RANGE (outside [0, max_range_m]), DEGENERATE (‖p_i − x̂‖ < ε), GATE, NUMERIC.
    """
    if not math.isfinite(range_m):
        return state, rejected(Reason.NON_FINITE)
    if range_m < 0.0 or range_m > params.max_range_m:
        return state, rejected(Reason.OUT_OF_RANGE)
    h, (u0, u1, u2) = range_prediction(state, anchor_W_m, delay_s)
    if not math.isfinite(h):
        return state, rejected(Reason.NON_FINITE)
    if h < params.range_min_distance_m:
        return state, rejected(Reason.DEGENERATE)
    nu = range_m - h
    # The generic `ekf.scalar_update` with H = [uᵀ, 0, 0], written out: one P[:, 0:3] product.
    P = state.P
    r = params.uwb_var_m2 if var_m2 is None else var_m2
    PHt = P[:, 0:3] @ np.array((u0, u1, u2))                       # P Hᵀ
    if bias_index is None:
        s = u0 * float(PHt[0]) + u1 * float(PHt[1]) + u2 * float(PHt[2]) + r   # H P Hᵀ + R
    else:                                                           # H = [uᵀ, 0, 0, …, 1 at b_i, …]
        nu -= float(state.x[bias_index])
        PHt += P[:, bias_index]
        s = u0 * float(PHt[0]) + u1 * float(PHt[1]) + u2 * float(PHt[2]) + float(PHt[bias_index]) + r
    if not s > 0.0 or not math.isfinite(s):
        return state, rejected(Reason.NUMERIC, nu, s)
    gate = params.uwb_gate_nis
    ratio = innovation_test_ratio(nu, s, gate)
    if nu * nu > gate * s:                                          # Mahalanobis test, no division
        return state, Innovation(nu, s, ratio, False, Reason.GATE)
    x_new = state.x + PHt * (nu / s)                                # x + K ν
    v = PHt * (1.0 / math.sqrt(s))
    P_new = P - np.outer(v, v)                                      # P − K H P
    x_new, P_new, q = reset_attitude(x_new, P_new, state.q_ref, params)
    try:
        P_new = finalize(P_new, params)
    except ArithmeticError:
        return state, rejected(Reason.NUMERIC, nu, s)
    return EkfState(x_new, P_new, q), accepted(nu, s, ratio)

