"""[P3] relaxed-hover controller: position loop, thrust/direction split, reduced-attitude LQR, motor mapping.

Cascade (Fig. 3.6; [P3] §4)::

    position error ─(position loop, ω_n 1.5, ζ 0.7)→ ã_des ─(3.20)→ f_Σ, n_des^E
        ─(ξ of (3.24), u = −K ξ)→ u ─(§3.8)→ f_i ─(inverse (3.4))→ s_i ─→ Ω_cmd,i = s_i − r_meas

Position loop [R] ([P3] §4.1): ``ã_des = a_ref − 2ζω_n (v − v_ref) − ω_n² (d − d_ref) [− k_I ω_n² ∫(d −
d_ref)]``.

Thrust/direction (3.20) solved [R]: ``f_Σ = m‖ã_des − g‖/(n·z_B)``, ``n_des^E = (ã_des − g)/‖ã_des − g‖``,
with the tilt of ``n_des`` limited to ``max_tilt_rad`` [D].

Motor mapping (§3.8 [D], validated in the reference simulation): ``f_i = f̄_i f_Σ/f̄_Σ + u_i`` for the first
``N_p − 1`` working propellers, the last ``f̄_N f_Σ/f̄_Σ − Σu``; a single propeller gets ``f̄_1 f_Σ/f̄_Σ +
u``. Forces are clipped to the platform range when ``saturate_thrust`` is set, then ``s_i =
sgn(f_i/κ_fi)sqrt(|f_i/κ_fi|)`` and the **body-relative** speed command is ``Ω_cmd,i = s_i − r_meas`` (the
measured yaw rate).

The runtime calls :func:`relaxed_hover_tick` (spin-up schedule, then :func:`relaxed_hover_step`) at a fixed
rate ≥ 250 Hz (docs/failsafe.md: the closed-loop attitude poles reach 40 rad/s) with the estimated state, and sends the
per-motor command (thrust or signed speed) to the vehicle. Failed motors get zero.

References
----------
[P3] (3.20)–(3.27), §5.3; [P3] §4.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.params import RelaxedHoverParams
from companion.failsafe.reduced_attitude import linearise, lqr_gain
from companion.failsafe.tables import FailureCase, spin_up_set

__all__ = [
    "MotorCommand",
    "PositionReference",
    "RelaxedHoverMemory",
    "RelaxedHoverPhase",
    "VehicleState",
    "desired_acceleration",
    "motor_command",
    "reduced_attitude_error",
    "relaxed_hover_step",
    "relaxed_hover_tick",
    "select_case",
    "spin_up_gain",
    "spin_up_schedule",
    "thrust_and_direction",
]

#: spin rates (fractions of the spin-up case's w̄) at which the spin-up LQR is designed; below the first the
#: first is used (at w = 0 the spin axis of the untilted pair solution is uncontrollable, [P3] §5.3); w̄/16 is
#: there for the designs' rate cost (:func:`spin_up_schedule`): without it the w̄/8 design applied below
#: 0.8 rad/s leaves a +0.07 1/s pole
SPIN_UP_GAIN_FRACTIONS = (0.0625, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The estimate the controller runs on.

    Attributes
    ----------
    position_m : ndarray, shape (3,) — d, world ENU.
    velocity_m_s : ndarray, shape (3,) — ḋ, world ENU.
    R_WB : ndarray, shape (3, 3) — attitude, body FLU → world (C_EB of the thesis).
    body_rate_rad_s : ndarray, shape (3,) — ω, body FLU (gyro).
    """

    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    R_WB: NDArray[np.float64]
    body_rate_rad_s: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PositionReference:
    """Position reference (world ENU). ``vertical_accel_m_s2`` replaces the vertical loop when set
    (used for the relaxed crash landing: descend at a fixed acceleration, [P4] §4.3)."""

    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    accel_m_s2: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    vertical_accel_m_s2: float | None = None
    use_position_feedback: bool = True


class RelaxedHoverPhase(enum.Enum):
    """Phase of the relaxed hover after a propeller loss (:func:`select_case`)."""

    SPIN_UP = "spin_up"  #: flying the untilted solution of a superset of the failed propellers
    HOVER = "hover"  #: flying the minimum-power solution of the failed set


@dataclass(frozen=True, slots=True)
class RelaxedHoverMemory:
    """Controller memory. Start with ``RelaxedHoverMemory()`` when relaxed hover is entered.

    Attributes
    ----------
    position_error_integral_m_s : ndarray, shape (3,) — ∫ position error, m s, world.
    phase : RelaxedHoverPhase
    in_band_s : float — how long the spin rate has been within the hand-over band, s.
    spin_up_failed : frozenset of int, optional — the spin-up case (cached by :func:`select_case`).
    """

    position_error_integral_m_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    phase: RelaxedHoverPhase = RelaxedHoverPhase.SPIN_UP
    in_band_s: float = 0.0
    spin_up_failed: frozenset[int] | None = None


@dataclass(frozen=True, slots=True)
class MotorCommand:
    """Per-motor output of the relaxed-hover controller (all airframe rotors; failed ones get 0).

    Attributes
    ----------
    failed_set : frozenset of int — the failure case flown (a superset of the lost ones while spinning up).
    thrust_N : ndarray, shape (R,) — commanded thrust per propeller, N (≥ 0).
    speed_rad_s : ndarray, shape (R,) — commanded **body-relative** motor speed Ω_cmd, signed (σ_i Ω > 0 in
        the intended direction), rad/s.
    saturated : bool — a thrust hit the platform range.
    total_thrust_N : float — f_Σ requested by (3.20).
    n_des_W : ndarray, shape (3,) — desired thrust direction, world.
    xi : ndarray, shape (5,) — reduced-attitude state deviation (3.24).
    u_N : ndarray, shape (m,) — LQR output.
    accel_des_m_s2 : ndarray, shape (3,) — ã_des.
    """

    failed_set: frozenset[int]
    thrust_N: NDArray[np.float64]
    speed_rad_s: NDArray[np.float64]
    saturated: bool
    total_thrust_N: float
    n_des_W: NDArray[np.float64]
    xi: NDArray[np.float64]
    u_N: NDArray[np.float64]
    accel_des_m_s2: NDArray[np.float64]

    @property
    def speed_magnitude_rad_s(self) -> NDArray[np.float64]:
        """|Ω_cmd| per motor (what an ESC takes), rad/s."""
        return np.abs(self.speed_rad_s)


def desired_acceleration(
    state: VehicleState,
    ref: PositionReference,
    params: RelaxedHoverParams,
    memory: RelaxedHoverMemory,
    dt_s: float,
) -> tuple[NDArray[np.float64], RelaxedHoverMemory]:
    """The position loop ([P3] §4.1): a damped second-order response, ω_n = 1.5 rad/s, ζ = 0.7 ([P3] §5.3)."""
    wn, zeta = params.position_omega_n_rad_s, params.position_zeta
    err = np.asarray(state.position_m) - ref.position_m
    integral = memory.position_error_integral_m_s
    if ref.use_position_feedback:
        a = ref.accel_m_s2 - 2 * zeta * wn * (np.asarray(state.velocity_m_s) - ref.velocity_m_s) - wn**2 * err
        if params.position_integral_gain_1_s > 0:
            integral = integral + err * dt_s
            a_int = params.position_integral_gain_1_s * wn**2 * integral
            lim = params.integral_limit_m_s2
            a_int = np.clip(a_int, -lim, lim)
            integral = a_int / (params.position_integral_gain_1_s * wn**2)
            a = a - a_int
    else:
        # No position estimate: hold the thrust direction vertical (zero lateral acceleration).
        a = np.zeros(3)
    a = np.array(a, dtype=float)
    if ref.vertical_accel_m_s2 is not None:
        a[2] = ref.vertical_accel_m_s2
    return a, replace(memory, position_error_integral_m_s=integral)


def thrust_and_direction(
    accel_des_m_s2: NDArray[np.float64], case: FailureCase, params: RelaxedHoverParams
) -> tuple[float, NDArray[np.float64]]:
    """(3.20) solved for f_Σ (N) and n_des^E (unit, world); n_des tilts at most ``max_tilt_rad``."""
    v = case.solution.vehicle
    g_vec = np.array([0.0, 0.0, -v.gravity_m_s2])
    t = np.asarray(accel_des_m_s2, dtype=float) - g_vec  # ã_des − g
    horiz = math.hypot(float(t[0]), float(t[1]))
    tz = max(float(t[2]), 1e-3)
    max_h = tz * math.tan(params.max_tilt_rad)
    if horiz > max_h:  # keep the vertical component, shorten the horizontal one [D]
        t = np.array([t[0] * max_h / horiz, t[1] * max_h / horiz, tz])
    else:
        t = np.array([t[0], t[1], tz])
    norm = float(np.linalg.norm(t))
    n_z = float(case.solution.thrust_direction_B[2])
    return v.mass_kg * norm / n_z, t / norm  # (3.20)


def reduced_attitude_error(
    case: FailureCase,
    R_WB: NDArray[np.float64],
    body_rate_rad_s: NDArray[np.float64],
    n_des_W: NDArray[np.float64],
) -> NDArray[np.float64]:
    """ξ of (3.24): (η1, η2, α1, α2, α3 − w̄) with n_des^C = C_CB R_WBᵀ n_des^E and ω^C = C_CB ω^B."""
    c_cb = case.model.C_CB
    eta = c_cb @ (np.asarray(R_WB).T @ n_des_W)  # (3.23)
    alpha = c_cb @ np.asarray(body_rate_rad_s, dtype=float)  # (3.22)
    return np.array([eta[0], eta[1], alpha[0], alpha[1], alpha[2] - case.model.spin_rate_rad_s])


def motor_command(
    case: FailureCase,
    total_thrust_N: float,
    u_N: NDArray[np.float64],
    yaw_rate_rad_s: float,
    params: RelaxedHoverParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """§3.8: per-propeller forces from f_Σ and u, then body-relative speed commands; (f, Ω_cmd, saturated)
    over all airframe rotors."""
    sol = case.solution
    v = sol.vehicle
    f_bar = sol.thrust_N[list(v.active)]
    f = f_bar * (total_thrust_N / float(np.sum(f_bar))) + case.model.input_map @ u_N  # (3.25)-(3.26), §3.8
    saturated = False
    if params.saturate_thrust:
        lo, hi = v.params.thrust_min_N, v.params.thrust_max_N
        clipped = np.clip(f, lo, hi)
        saturated = bool(np.any(clipped != f))
        f = clipped
    else:
        f = np.maximum(f, 0.0)
    s = v.speed_from_force(f)  # inverse of (3.4)
    omega_cmd = s - yaw_rate_rad_s  # body-relative: Ω = s − r
    return v.full_vector(f), v.full_vector(omega_cmd), saturated


@lru_cache(maxsize=64)
def spin_up_schedule(case: FailureCase, eps: float = 1e-6, q_rate_s2: float = RelaxedHoverParams().spin_up_q_rate,
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The spin-up gain schedule of ``case`` [D]: (|w| at each of :data:`SPIN_UP_GAIN_FRACTIONS` of w̄, rad/s,
    shape (G,); the gain row at each, shape (G, 5)) — the [P3] §5.3 LQR (R = I N⁻²) on (3.27) linearised about
    the case's forces with the body spinning at that fraction of ω̄. ``None`` unless the case has one LQR input
    and spins (the quadrocopter's spin-up cases, the opposing pairs, have one: u = Δf of (3.25)-(3.26)).

    Q is the case's own plus a cost ``q_rate_s2 · (1 − fraction)`` on the body rates (α1, α2) (the default:
    ``RelaxedHoverParams().spin_up_q_rate``, what the C port's generated table is designed with): at no spin
    the pair reaches the axis it cannot torque only through the rotors' gyroscopic coupling (α̇2 = 6.9 α1 at
    w = 0 for the P3 Hummingbird), and the thesis' rate-free Q then buys a tilt correction about that axis with
    roll rates that tip the vehicle over at large errors; the cost vanishes at w̄, whose design is the case's
    own gain."""
    sol = case.solution
    if case.gain.shape[0] != 1 or abs(float(sol.spin_rate_rad_s)) <= 0.0:
        return None
    rates, gains = [], []
    for frac in SPIN_UP_GAIN_FRACTIONS:
        model = linearise(replace(sol, body_rate_rad_s=np.asarray(sol.body_rate_rad_s, dtype=float) * frac), eps)
        q = np.array(case.weights, dtype=float)
        q[2:4] += q_rate_s2 * (1.0 - frac)
        gains.append(lqr_gain(model.A, model.B, np.diag(q), np.eye(model.n_inputs))[0])
        rates.append(abs(model.spin_rate_rad_s))
    return np.array(rates), np.array(gains)


def spin_up_gain(case: FailureCase, body_rate_rad_s: NDArray[np.float64], params: RelaxedHoverParams) -> NDArray[np.float64]:
    """The LQR gain of the spin-up case at the measured spin w = n·ω [D]: linear in |w| between the designs of
    :func:`spin_up_schedule` (the lowest below its rate), ``case.gain`` from the last (|w̄|) up.

    Why: (3.27) and its LQR are linearised about the hover solution's spin w̄, but right after a loss the body
    does not spin yet. For the P3 Hummingbird's spin-up pair (w̄ = −24.5 rad/s) the closed loop of ``case.gain``
    on (3.27) linearised at spin w has an unstable real pole +3.3 / +4.7 / +4.4 s⁻¹ at |w| = 0 / 2 / 5 rad/s
    (+0.53 ± 4j at 10; stable from ≈ 13), which tipped n over (≈ 70° in 0.45 s, measured) while the yaw spin
    builds up at ≈ 20 rad/s²; with this schedule every pole is in the closed left half plane for |w| in
    [0, |w̄|] (the slowest −0.02 … −1.3 s⁻¹: at w = 0 the spin axis is uncontrollable, [P3] §5.3)."""
    sched = spin_up_schedule(case, params.linearisation_step, params.spin_up_q_rate)
    if sched is None:
        return case.gain
    rates, gains = sched
    w = abs(float(case.solution.thrust_direction_B @ np.asarray(body_rate_rad_s, dtype=float)))
    if w >= rates[-1]:
        return case.gain
    k = int(np.clip(np.searchsorted(rates, w) - 1, 0, rates.size - 2))
    a = float(np.clip((w - rates[k]) / (rates[k + 1] - rates[k]), 0.0, 1.0))
    return ((1.0 - a) * gains[k] + a * gains[k + 1])[None, :]


def relaxed_hover_step(
    case: FailureCase,
    memory: RelaxedHoverMemory,
    state: VehicleState,
    ref: PositionReference,
    params: RelaxedHoverParams,
    dt_s: float,
    gain: NDArray[np.float64] | None = None,
) -> tuple[RelaxedHoverMemory, MotorCommand]:
    """One tick of the relaxed-hover controller (pure). ``dt_s`` is the tick period (for the integral term).

    Parameters
    ----------
    case : FailureCase — from :func:`companion.failsafe.tables.failure_table` for the failed set.
    memory : RelaxedHoverMemory — returned by the previous tick.
    state : VehicleState — estimated position/velocity (world), attitude R_WB, gyro rate (body).
    ref : PositionReference — the hold point (typically the position at failure detection).
    params : RelaxedHoverParams.
    dt_s : float — tick period, s.
    gain : ndarray, optional — the LQR gain to use instead of ``case.gain`` (the spin-up schedule).
    """
    accel, memory = desired_acceleration(state, ref, params, memory, dt_s)
    total, n_des = thrust_and_direction(accel, case, params)
    xi = reduced_attitude_error(case, state.R_WB, state.body_rate_rad_s, n_des)
    u = -(case.gain if gain is None else gain) @ xi
    f, omega_cmd, saturated = motor_command(case, total, u, float(state.body_rate_rad_s[2]), params)
    return memory, MotorCommand(
        failed_set=case.failed,
        thrust_N=f,
        speed_rad_s=omega_cmd,
        saturated=saturated,
        total_thrust_N=total,
        n_des_W=n_des,
        xi=xi,
        u_N=u,
        accel_des_m_s2=accel,
    )


def select_case(
    table: dict[frozenset[int], FailureCase],
    failed: frozenset[int],
    memory: RelaxedHoverMemory,
    body_rate_rad_s: NDArray[np.float64],
    params: RelaxedHoverParams,
    dt_s: float,
) -> tuple[FailureCase, RelaxedHoverMemory]:
    """Which failure case to fly now [D]: the spin-up case until the spin is established, then ``failed``'s.

    In ``SPIN_UP`` the untilted case of :func:`~companion.failsafe.tables.spin_up_set` is flown; once the spin
    rate about its thrust direction is within ``spin_up_band`` of its hover value for ``spin_up_hold_s`` the
    phase becomes ``HOVER`` and the minimum-power case of ``failed`` is flown from then on.
    """
    target = table[failed]
    if not params.use_spin_up or memory.phase is RelaxedHoverPhase.HOVER:
        return target, replace(memory, phase=RelaxedHoverPhase.HOVER)
    spin_set = memory.spin_up_failed
    if spin_set is None or not failed <= spin_set:
        spin_set = spin_up_set(table, failed)
        memory = replace(memory, spin_up_failed=spin_set)
    if spin_set == failed:
        return target, replace(memory, phase=RelaxedHoverPhase.HOVER)
    case = table[spin_set]
    w_bar = case.solution.spin_rate_rad_s
    w = float(case.solution.thrust_direction_B @ np.asarray(body_rate_rad_s, dtype=float))
    in_band = memory.in_band_s + dt_s if abs(w - w_bar) < params.spin_up_band * abs(w_bar) else 0.0
    if in_band >= params.spin_up_hold_s:
        return target, replace(memory, phase=RelaxedHoverPhase.HOVER, in_band_s=in_band)
    return case, replace(memory, in_band_s=in_band)


def relaxed_hover_tick(
    table: dict[frozenset[int], FailureCase],
    failed: frozenset[int],
    memory: RelaxedHoverMemory,
    state: VehicleState,
    ref: PositionReference,
    params: RelaxedHoverParams,
    dt_s: float,
) -> tuple[RelaxedHoverMemory, MotorCommand]:
    """One relaxed-hover tick for ``failed``: :func:`select_case`, then :func:`relaxed_hover_step`.

    This is what the runtime calls at ≥ 250 Hz in ``Controller.RELAXED_HOVER`` / ``RELAXED_DESCENT``.
    """
    case, memory = select_case(table, failed, memory, state.body_rate_rad_s, params, dt_s)
    spinning_up = memory.phase is RelaxedHoverPhase.SPIN_UP and case.failed != failed \
        and spin_up_set(table, failed) == case.failed
    gain = spin_up_gain(case, state.body_rate_rad_s, params) if spinning_up else None
    return relaxed_hover_step(case, memory, state, ref, params, dt_s, gain)
