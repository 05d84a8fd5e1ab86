"""Per-anchor range biases as augmented EKF states, and their observability [I].

Not in the thesis: [P6] §6.2 suspects a systematic range error (an orientation-dependent antenna delay) behind
its 244 mm vertical mean. The range model becomes

    z_i = ‖p_i − x‖ + b_i + η_uwb,    b_i constant with a slow random walk (`EkfParams.anchor_bias_rw_m2_s`)

and the state ξ = (x, ρ, δ, b_0 … b_{A−1}) has 9 + A entries: the first nine are laid out as before
(`StateIdx`), the bias of anchor i sits at index ``BIAS0 + i``. The prediction keeps b (F = diag(F₉, I)), the
range update has H = [uᵀ, 0, 0, e_iᵀ] (`mm_uwb.update_range(..., bias_index=)`), the accelerometer and ground
models do not see b. The C port mirrors the layout (``EKF_STATE_B0``).

Observability (`docs/estimation.md` §4b). At one position the A ranges give A equations for 3 + A unknowns: a
shift d of the position with b_i → b_i − u_iᵀd (u_i the unit vector from anchor i) leaves every range unchanged,
so the biases are unobservable along the 3-D null space spanned by the columns of U = [u_0 … u_{A−1}]ᵀ. A bias
common to every anchor (b_i = c) is *not* in that null space when the u_i are not all on one cone (A ≥ 5, or 4 in
general position): it is observable at rest, as a GPS receiver's clock bias is. Motion makes the per-anchor
biases observable: the null space moves with the geometry, and the biases only have to explain every position
at once. `bias_information` gives the information about b from a set of positions (the position at each one
treated as unknown, so the IMU's help is ignored: a conservative test).

Prior: b ~ N(0, σ_b² I) (`EkfParams.anchor_bias_std_m`, the antenna-delay calibration's uncertainty), no
correlation with the rest of the state. A filter reset keeps the bias block (the anchors did not change), it
only drops its correlation with the re-initialised position.
"""

from __future__ import annotations

import math

import numpy as np

from .ekf import finalize, scalar_update
from .params import EkfParams
from .state import EkfState, FloatArray

__all__ = ["BIAS0", "augment", "augment_fix", "ground_reference", "bias_block", "strip", "bias_information",
           "unobservable_bias_directions"]

#: State index of the first anchor's bias.
BIAS0 = 9


def augment(state: EkfState, n_anchors: int, params: EkfParams, *, bias_m: FloatArray | None = None,
            bias_cov_m2: FloatArray | None = None) -> EkfState:
    """A 9-state `EkfState` extended by ``n_anchors`` bias states, uncorrelated with the rest.

    Mean ``bias_m`` (default 0) and covariance ``bias_cov_m2`` (default σ_b² I with σ_b =
    `params.anchor_bias_std_m`): a new filter takes the prior, a reset passes the block it kept.
    """
    if state.x.shape[0] != BIAS0:
        raise ValueError(f"augment: expected a 9-state EkfState, got {state.x.shape[0]} states")
    if n_anchors < 1:
        raise ValueError(f"augment: expected ≥ 1 anchor, got {n_anchors}")
    n = BIAS0 + n_anchors
    x = np.zeros(n)
    x[:BIAS0] = state.x
    P = np.zeros((n, n))
    P[:BIAS0, :BIAS0] = state.P
    if bias_m is not None:
        b = np.asarray(bias_m, dtype=float)
        if b.shape != (n_anchors,) or not np.all(np.isfinite(b)):
            raise ValueError(f"augment: bias_m must be {n_anchors} finite values, got {b.shape}")
        x[BIAS0:] = b
    if bias_cov_m2 is None:
        P[BIAS0:, BIAS0:] = np.eye(n_anchors) * params.anchor_bias_std_m ** 2
    else:
        B = np.asarray(bias_cov_m2, dtype=float)
        if B.shape != (n_anchors, n_anchors) or not np.all(np.isfinite(B)):
            raise ValueError(f"augment: bias_cov_m2 must be a finite {n_anchors}×{n_anchors} matrix, got {B.shape}")
        P[BIAS0:, BIAS0:] = 0.5 * (B + B.T)
    return EkfState(x, P, state.q_ref)


def augment_fix(state: EkfState, n_anchors: int, params: EkfParams, anchors_W_m: FloatArray, used: list[int],
                kept: tuple[FloatArray, FloatArray] | None = None) -> EkfState:
    """`augment` a 9-state filter started from a multilateration fix with the fix's dependence on the biases.

    The least-squares fix x̂ from the ranges of the anchors ``used`` (corrected by the bias estimate b̂ of
    ``kept``, else b̂ = 0) has the error e_x = G (b − b̂) + noise, G = (JᵀJ)⁻¹Jᵀ with J the rows u_iᵀ at x̂; with
    e_b = b̂ − b that is e_x = −G e_b, so the consistent start is Cov(e_x) = P_fix + G Σ_b Gᵀ and
    Cov(e_x, e_b) = −G Σ_b (Σ_b the bias covariance: the prior σ_b² I, or the kept block). Without it the fix
    claims the multilateration's σ (a few cm) although it carries the biases (0.76 m vertically measured on
    the floor with ±0.15 m biases), and the filter starts over-confident in a wrong position.
    """
    aug = augment(state, n_anchors, params, bias_m=None if kept is None else kept[0],
                  bias_cov_m2=None if kept is None else kept[1])
    if len(used) < 3:
        return aug
    U = _unit_vectors(np.asarray(anchors_W_m, dtype=float)[used], state.x[0:3])
    JtJ = U.T @ U
    if not np.isfinite(np.linalg.cond(JtJ)) or np.linalg.cond(JtJ) > 1e8:
        return aug
    G = np.zeros((3, n_anchors))
    G[:, used] = np.linalg.solve(JtJ, U.T)
    P = aug.P
    Sb = P[BIAS0:, BIAS0:]
    C = -G @ Sb                                            # Cov(e_x, e_b)
    P[0:3, 0:3] += G @ Sb @ G.T
    P[0:3, BIAS0:] = C
    P[BIAS0:, 0:3] = C.T
    return EkfState(aug.x, 0.5 * (P + P.T), aug.q_ref)


def ground_reference(state: EkfState, params: EkfParams) -> EkfState:
    """The known ground height as one measurement of z (`EkfParams.anchor_bias_ground_z_m`, σ
    `anchor_bias_ground_std_m`), applied once when the filter starts at rest on the ground; unchanged when the
    height is unknown (NaN). Through Cov(x, b) it also corrects the biases the fix absorbed vertically."""
    z_g = params.anchor_bias_ground_z_m
    if not math.isfinite(z_g):
        return state
    x, P, s = scalar_update(state.x, state.P, (2,), (1.0,), z_g - float(state.x[2]),
                            params.anchor_bias_ground_std_m ** 2)
    if not (s > 0.0 and math.isfinite(s)):
        return state
    return EkfState(x, finalize(P, params), state.q_ref)


def bias_block(state: EkfState) -> tuple[FloatArray, FloatArray]:
    """(b̂, Cov b) of an augmented state (copies); empty arrays for a 9-state one."""
    return state.x[BIAS0:].copy(), state.P[BIAS0:, BIAS0:].copy()


def strip(state: EkfState) -> EkfState:
    """The 9-state part (x, ρ, δ) of a state (the state itself when it has no bias states)."""
    if state.x.shape[0] == BIAS0:
        return state
    return EkfState(state.x[:BIAS0].copy(), state.P[:BIAS0, :BIAS0].copy(), state.q_ref)


def _unit_vectors(anchors_W_m: FloatArray, pos_W_m: FloatArray) -> FloatArray:
    d = np.asarray(pos_W_m, dtype=float)[None, :] - np.asarray(anchors_W_m, dtype=float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def bias_information(anchors_W_m: FloatArray, positions_W_m: FloatArray, sigma_m: float = 1.0) -> FloatArray:
    """Fisher information about the biases b (A×A) from one range per anchor at each of the positions.

    Each position's 3 coordinates are nuisance unknowns (no motion model): at one position the ranges carry
    information J = (I − U(UᵀU)⁻¹Uᵀ)/σ² about b, the projector orthogonal to the columns of U (rank A − 3); the
    positions add up. Full rank A ⇔ every bias is observable from those positions alone.
    """
    anchors = np.asarray(anchors_W_m, dtype=float)
    pts = np.atleast_2d(np.asarray(positions_W_m, dtype=float))
    n_a = anchors.shape[0]
    J = np.zeros((n_a, n_a))
    for p in pts:
        U = _unit_vectors(anchors, p)
        Q, _ = np.linalg.qr(U)
        J += (np.eye(n_a) - Q @ Q.T) / sigma_m ** 2
    return J


def unobservable_bias_directions(anchors_W_m: FloatArray, positions_W_m: FloatArray, tol: float = 1e-9
                                 ) -> FloatArray:
    """Orthonormal basis (A×k) of the bias patterns the positions cannot tell from a position error (k = 0: all
    observable). At one position k = 3; a common bias (1, …, 1)/√A lies outside it for a non-degenerate set."""
    J = bias_information(anchors_W_m, positions_W_m)
    w, V = np.linalg.eigh(J)
    return V[:, w < tol * max(1.0, float(w.max()))]
