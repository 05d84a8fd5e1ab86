"""Accelerometer measurement model (P6 (6.18)) and the ground-phase models.

In flight the accelerometer sees thrust plus aerodynamic drag only (6.9): subtracting the static thrust
computed from the ESC-measured rotor speeds leaves a measurement that is linear in the body velocity ρ,

    z̃_acc = z_acc − (1/m) e3 κ Σ θ̇ᵢ² = (1/m) K_aero θ̇Σ ρ + η_acc                              (6.18)

so H_acc = [0₃, (θ̇Σ/m) K_aero, 0₃] (at hover ≈ diag(−0.364, −0.364, −0.760) s⁻¹ on ρ, T6.3) and
R_acc = Var(η_acc). It is applied as three sequential scalar updates (R_acc diagonal, each H row has one
nonzero), which equals the vector update; then one measurement reset.

On the ground the vehicle is at rest on its legs: (6.9) does not hold (the ground carries the weight), the
accelerometer measures the reaction, R⁻¹(0, 0, ‖g‖), which observes roll and pitch, and the velocity is
zero. `update_accel(..., on_ground=True)` applies that gravity model, h(δ) = ‖g‖ (I − [δ×]) R_refᵀ e3, so
H_δ = ‖g‖ [a×] with a = R_refᵀ e3, and `update_zero_velocity` the ρ = 0 pseudo-measurement [I].

`touchdown` is the flight → ground transition [D]: the contact stops the vehicle by a force the flight model
does not have, so the velocity is *reset* (ρ = 0 with the ground variance, its correlations dropped) rather
than measured. Measuring it instead (the ρ = 0 update on a state still correlated with the descent) would
move the position by Cov(x, ρ) Var(ρ)⁻¹ ρ: the estimate jumped 0.15 m up at every landing at 0.25 m/s, and
by metres after a crash landing on dead reckoning.

In flight without gating (the default) h, H, R, the three sequential updates, the reset and the clamp run in
one compiled kernel (`_kernels.accel_update`); the ground models use `_kernels.update3_reset`.

References
----------
[P6] (6.4)–(6.9), (6.18), §2–§3, §4.2; `docs/estimation.md` §1 items 3, 6–7.
"""

from __future__ import annotations

from uwbproto.rotation import quat_to_matrix9

from . import _kernels as _k
from ._kernels import empty as _empty
from .ekf import NumericalError, finalize, reset_attitude, scalar_update
from .params import EkfParams
from .state import (
    EkfState,
    ImuSample,
    Innovation,
    Reason,
    RotorInput,
    accepted,
    all_finite,
    innovation_test_ratio,
    rejected,
)

__all__ = ["update_accel", "update_zero_velocity", "touchdown", "accel_gain", "accel_model"]

Innovations3 = tuple[Innovation, Innovation, Innovation]


def accel_gain(rotors: RotorInput, params: EkfParams) -> tuple[float, float, float]:
    """The ρ block of H_acc, (θ̇Σ/m)(κ⊥, κ⊥, κ‖), s⁻¹ (6.18)."""
    veh = params.vehicle
    s_m = rotors.speed_sum_rad_s / veh.mass_kg
    return s_m * veh.kappa_perp, s_m * veh.kappa_perp, s_m * veh.kappa_par


def accel_model(state: EkfState, rotors: RotorInput, params: EkfParams, *, on_ground: bool = False
                ) -> tuple[tuple[float, float, float], int, tuple[float, ...]]:
    """Predicted accelerometer reading h(x̂), the first column of the H block and the 3×3 H block.

    Flight: h = (1/m)(e3 f + K_aero θ̇Σ ρ̂), block ρ, H = (θ̇Σ/m) K_aero (6.9)/(6.18).
    Ground: h = ‖g‖ R_refᵀ e3, block δ, H = ‖g‖ [a×], a = R_refᵀ e3 (at δ̂ = 0).
    """
    if not on_ground:
        k0, k1, k2 = accel_gain(rotors, params)
        v0, v1, v2 = state.x[3:6].tolist()
        f_m = rotors.thrust_N / params.vehicle.mass_kg
        return (k0 * v0, k1 * v1, f_m + k2 * v2), 3, (k0, 0.0, 0.0, 0.0, k1, 0.0, 0.0, 0.0, k2)
    g = params.vehicle.gravity_m_s2
    _, _, _, _, _, _, a0, a1, a2 = quat_to_matrix9(*state.q_ref.tolist())
    H = (0.0, -g * a2, g * a1, g * a2, 0.0, -g * a0, -g * a1, g * a0, 0.0)
    return (g * a0, g * a1, g * a2), 6, H


def update_accel(state: EkfState, imu: ImuSample, rotors: RotorInput, dt_s: float, params: EkfParams,
                 *, on_ground: bool = False) -> tuple[EkfState, Innovations3]:
    """Accelerometer update: (6.18) in flight, the gravity (tilt) model on the ground; then the reset.

    R_acc = Var(η_acc) · Δt₀/Δt: the variance is per sample at Δt₀ = `nominal_dt_s`; at another filter rate
    the caller passes the accelerometer mean over the step (rate scaling, `docs/estimation.md` §1 item 3).

    Parameters
    ----------
    state : EkfState
    imu : ImuSample — z_acc, m/s², body frame (the gyro is not used here)
    rotors : RotorInput — from the ESC-measured rotor speeds (rad/s)
    dt_s : float — filter step the sample represents, s
    params : EkfParams
    on_ground : bool — ground phase (gravity model, no drag model)

    Returns
    -------
    (EkfState, (Innovation, Innovation, Innovation)) — the sequential innovation of each body axis. Without
    `params.accel_gating` every finite sample is applied; `test_ratio` is reported against `accel_gate_nis`.
    """
    z = imu.accel_m_s2
    z0, z1, z2 = z.tolist() if hasattr(z, "tolist") else z
    if not all_finite((z0, z1, z2)):
        bad = rejected(Reason.NON_FINITE)
        return state, (bad, bad, bad)
    gate = params.accel_gate_nis
    P = state.P
    n = P.shape[0]
    if not on_ground and not params.accel_gating:       # the flight hot path: (6.18) computed in the kernel
        x, P_new, q = _empty(n), _empty((n, n)), _empty(4)
        status, s0, s1, s2, n0, n1, n2 = _k.K.accel_update(state.x, P, state.q_ref, x, P_new, q, float(z0),
                                                         float(z1), float(z2), float(rotors.thrust_N),
                                                         float(rotors.speed_sum_rad_s), float(dt_s),
                                                         _k.packed(params))
    else:
        rate = params.nominal_dt_s / dt_s
        var = params.ground_accel_var_m2_s4 if on_ground else params.accel_var_m2_s4
        r = (var[0] * rate, var[1] * rate, var[2] * rate)
        (h0, h1, h2), c0, H = accel_model(state, rotors, params, on_ground=on_ground)
        nu = (z0 - h0, z1 - h1, z2 - h2)
        if params.accel_gating:
            return _update_accel_gated(state, c0, H, nu, r, params)
        x, P_new, q = _empty(n), _empty((n, n)), _empty(4)
        status, s0, s1, s2, n0, n1, n2 = _k.K.update3_reset(state.x, P, state.q_ref, x, P_new, q, c0, H, nu, r,
                                                          _k.packed(params))
    if status:
        bad = rejected(Reason.NUMERIC)
        return state, (bad, bad, bad)
    # `innovation_test_ratio` inlined (the default hot path; ν and s are finite here, s > 0)
    return EkfState(x, P_new, q), (accepted(n0, s0, n0 * n0 / (s0 * gate)),
                                   accepted(n1, s1, n1 * n1 / (s1 * gate)),
                                   accepted(n2, s2, n2 * n2 / (s2 * gate)))


def _update_accel_gated(state: EkfState, c0: int, H: tuple[float, ...], nu: tuple[float, float, float],
                        r: tuple[float, float, float], params: EkfParams) -> tuple[EkfState, Innovations3]:
    """The same three scalar updates one by one, each gated at `accel_gate_nis` (`accel_gating=True`)."""
    x, P = state.x, state.P
    x0 = x[c0:c0 + 3].copy()
    out: list[Innovation] = []
    for k in range(3):
        row = H[3 * k:3 * k + 3]
        idx = tuple(c0 + j for j in range(3) if row[j] != 0.0)
        h = tuple(row[j] for j in range(3) if row[j] != 0.0)
        # ν at the current (partly updated) estimate; the model is linear in the block
        dx = x[c0:c0 + 3] - x0
        nu_k = nu[k] - (row[0] * dx[0] + row[1] * dx[1] + row[2] * dx[2])
        s_pred = float(sum(h[a] * h[b] * P[idx[a],
                                           idx[b]] for a in range(len(h)) for b in range(len(h)))) + r[k]
        ratio = innovation_test_ratio(nu_k, s_pred, params.accel_gate_nis)
        if ratio > 1.0:
            out.append(Innovation(nu_k, s_pred, ratio, False, Reason.GATE))
            continue
        x, P, s = scalar_update(x, P, idx, h, nu_k, r[k])
        out.append(Innovation(nu_k, s, ratio, True))
    if x is state.x:
        return state, (out[0], out[1], out[2])
    x, P, q = reset_attitude(x.copy(), P, state.q_ref, params)
    return EkfState(x, finalize(P, params), q), (out[0], out[1], out[2])


def touchdown(state: EkfState, params: EkfParams) -> EkfState:
    """Flight → ground: ρ := 0, Var(ρ) = `ground_velocity_var_m2_s2` I, Cov(ρ, ·) = 0 (a reset, not an update)."""
    x = state.x.copy()
    P = state.P.copy()
    x[3:6] = 0.0
    P[3:6, :] = 0.0
    P[:, 3:6] = 0.0
    r = params.ground_velocity_var_m2_s2
    P[3, 3] = P[4, 4] = P[5, 5] = r
    return EkfState(x, P, state.q_ref)


def update_zero_velocity(state: EkfState, params: EkfParams) -> tuple[EkfState, Innovations3]:
    """Ground phase: pseudo-measurement ρ = 0, variance `ground_velocity_var_m2_s2`, three scalars [I]."""
    r = params.ground_velocity_var_m2_s2
    v0, v1, v2 = state.x[3:6].tolist()
    n = state.P.shape[0]
    x, P, q = _empty(n), _empty((n, n)), _empty(4)
    status, s0, s1, s2, n0, n1, n2 = _k.K.update3_reset(
        state.x, state.P, state.q_ref, x, P, q, 3, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), (-v0, -v1, -v2),
        (float(r), float(r), float(r)), _k.packed(params))
    if status:
        raise NumericalError("innovation variance not positive" if status == 1 else "covariance is not finite")
    out = tuple(Innovation(n, sk, 0.0, True) for n, sk in ((n0, s0), (n1, s1), (n2, s2)))
    return EkfState(x, P, q), (out[0], out[1], out[2])
