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

The update, the measurement reset and the clamp run in one compiled kernel (`_kernels.range_update`);
`update_range` checks the inputs and builds the result.

References
----------
[P6] (6.10), §4.3, §6.1; `docs/estimation.md` §1 item 4.
"""

from __future__ import annotations

import math

import numpy as np

from . import _kernels as _k
from ._kernels import empty as _empty
from .params import EkfParams
from .state import EkfState, FloatArray, Innovation, Reason, accepted, innovation_test_ratio, rejected

__all__ = ["update_range", "range_prediction"]


def range_prediction(state: EkfState, anchor_W_m: FloatArray | tuple[float, float, float],
                     delay_s: float = 0.0
                     ) -> tuple[float, tuple[float, float, float]]:
    """h = ‖x̂(t − delay) − p_i‖ and the unit vector u = (x̂ − p_i)/h (the position part of H_uwb)."""
    ax, ay, az = anchor_W_m.tolist() if isinstance(anchor_W_m, np.ndarray) else anchor_W_m
    h, u0, u1, u2 = _k.K.range_prediction(state.x, state.q_ref, float(ax), float(ay), float(az), float(delay_s))
    return h, (u0, u1, u2)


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
    ax, ay, az = anchor_W_m.tolist() if isinstance(anchor_W_m, np.ndarray) else anchor_W_m
    r = params.uwb_var_m2 if var_m2 is None else var_m2
    P = state.P
    n = P.shape[0]
    x_new, P_new, q_new = _empty(n), _empty((n, n)), _empty(4)
    status, nu, s = _k.K.range_update(state.x, P, state.q_ref, x_new, P_new, q_new, float(range_m), float(ax),
                                    float(ay), float(az), float(delay_s), float(r),
                                    -1 if bias_index is None else int(bias_index), _k.packed(params))
    if status == _k.RANGE_OK:
        return EkfState(x_new, P_new, q_new), accepted(nu, s, innovation_test_ratio(nu, s, params.uwb_gate_nis))
    if status == _k.RANGE_GATE:
        return state, Innovation(nu, s, innovation_test_ratio(nu, s, params.uwb_gate_nis), False, Reason.GATE)
    return state, rejected(_RANGE_REASON[status], nu, s)


_RANGE_REASON = {_k.RANGE_NON_FINITE: Reason.NON_FINITE, _k.RANGE_DEGENERATE: Reason.DEGENERATE,
                 _k.RANGE_NUMERIC: Reason.NUMERIC}
