"""Parameters of the failsafe cores: frozen dataclasses holding the thesis constants.

Every number cites the thesis ([P3]/[P4] section, equation or table; ``docs/references.md``); values the thesis
does not give are marked **[D]** (project decision, see ``docs/failsafe.md``).

- :class:`MulticopterParams` — the rigid-body/propeller model of [P3] §2, with presets
  :func:`hummingbird` (the P3 quadrocopter, §5.1), :func:`quadspinner`, :func:`trispinner`, :func:`bispinner`
  (§7) and :func:`hummingbird_with_point_mass` (§6, centre-of-mass study).
- :class:`RelaxedHoverParams` — [P3] position loop and LQR weights ([P3] §4.1, [P3] §5.3).
- :class:`LateralEstimatorParams`, :class:`EmergencyParams` — [P4] §4.1–§4.2.
- :class:`SupervisorParams` — [P4] §4.3 switching logic plus the propeller-loss branch.
- :class:`PropellerLossParams` — the propeller-loss detector (not in the thesis; ``docs/failsafe.md`` §3).

All arrays are stored as tuples so that the dataclasses are hashable (they key the cached failure tables); the
``*_array`` properties return fresh ``numpy`` arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "GRAVITY_M_S2",
    "EmergencyParams",
    "LateralEstimatorParams",
    "MulticopterParams",
    "PropellerLossParams",
    "RelaxedHoverParams",
    "SupervisorParams",
    "bispinner",
    "hummingbird",
    "hummingbird_with_point_mass",
    "quadspinner",
    "trispinner",
]

GRAVITY_M_S2 = 9.81
"""Gravity magnitude. Not stated in the thesis; 9.81 reproduces its hover tables ([P3] §5.1)."""

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def _mat3(a: object) -> Mat3:
    m = np.asarray(a, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"expected a 3x3 matrix, got shape {m.shape}")
    return tuple(tuple(float(x) for x in row) for row in m)  # type: ignore[return-value]


def _diag3(d: tuple[float, float, float] | list[float]) -> Mat3:
    return _mat3(np.diag(np.asarray(d, dtype=float)))


@dataclass(frozen=True, slots=True)
class MulticopterParams:
    """Physical parameters of a multicopter with parallel, body-fixed propeller axes ([P3] §2).

    Frames: body FLU, ``z_B`` the common thrust axis, ``x_B`` towards propeller 1 (``docs/conventions.md``).
    Rotor ``i`` is 0-based here (thesis propeller ``i + 1``).

    Attributes
    ----------
    name : str
    mass_kg : float — total mass m, propellers included ([P3] §5.1).
    inertia_kg_m2 : 3x3 tuple — body inertia I_B **without** propellers ([P3] (3.28)).
    rotor_positions_m : tuple of (x, y, z) — r_Pi relative to the centre of mass, body frame.
    rotor_spin : tuple of ±1 — σ_i; thrust is σ_i κ_f s|s| with s the air-relative speed (κ_fi = (−1)^i κ_f,
        (3.53)).
    rotor_inertia_zz_kg_m2 : float — I_Pzz, propeller + rotor inertia about its axis ([P3] (3.29)).
    kappa_f_N_s2 : float — |κ_f|, N s²/rad² ([P3] §5.1).
    kappa_tau_N_m_s2 : float — κ_τ, N m s²/rad² ([P3] §5.1).
    rot_drag_N_m_s2 : 3x3 tuple — K_d in τ_d = −‖ω‖ K_d ω (3.8), N m s²/rad² ([P3] (3.30)).
    thrust_min_N, thrust_max_N : float — static thrust range of one propeller ([P3] §5.1); used for the
        ``infeasible_on_platform`` flag and for saturating commands.
    tau_motor_s : float — first-order motor time constant ([P3] §5.3).
    gravity_m_s2 : float — ‖g‖.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: Mat3
    rotor_positions_m: tuple[Vec3, ...]
    rotor_spin: tuple[int, ...]
    rotor_inertia_zz_kg_m2: float
    kappa_f_N_s2: float
    kappa_tau_N_m_s2: float
    rot_drag_N_m_s2: Mat3
    thrust_min_N: float = 0.2
    thrust_max_N: float = 3.8
    tau_motor_s: float = 0.015
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        if self.mass_kg <= 0:
            raise ValueError(f"{self.name}: mass_kg must be > 0 kg, got {self.mass_kg}")
        if len(self.rotor_positions_m) < 1 or any(len(r) != 3 for r in self.rotor_positions_m):
            raise ValueError(f"{self.name}: rotor_positions_m must be a non-empty tuple of (x, y, z) in m")
        if len(self.rotor_spin) != len(self.rotor_positions_m) or any(
            s not in (1, -1) for s in self.rotor_spin
        ):
            raise ValueError(f"{self.name}: rotor_spin must hold one ±1 per rotor")
        inertia = np.asarray(self.inertia_kg_m2, dtype=float)
        if (
            inertia.shape != (3, 3)
            or not np.allclose(inertia, inertia.T)
            or np.any(np.linalg.eigvalsh(inertia) <= 0)
        ):
            raise ValueError(
                f"{self.name}: inertia_kg_m2 must be a symmetric positive definite 3x3 matrix (kg m^2)"
            )
        if np.asarray(self.rot_drag_N_m_s2).shape != (3, 3):
            raise ValueError(f"{self.name}: rot_drag_N_m_s2 must be a 3x3 matrix (N m s^2/rad^2)")
        if self.kappa_f_N_s2 <= 0 or self.kappa_tau_N_m_s2 < 0 or self.rotor_inertia_zz_kg_m2 < 0:
            raise ValueError(
                f"{self.name}: need kappa_f_N_s2 > 0, kappa_tau_N_m_s2 >= 0, rotor_inertia_zz_kg_m2 >= 0"
            )
        if not 0 <= self.thrust_min_N < self.thrust_max_N:
            raise ValueError(f"{self.name}: need 0 <= thrust_min_N < thrust_max_N (N)")
        if self.tau_motor_s <= 0 or self.gravity_m_s2 <= 0:
            raise ValueError(f"{self.name}: need tau_motor_s > 0 s and gravity_m_s2 > 0 m/s^2")

    @property
    def n_rotors(self) -> int:
        return len(self.rotor_positions_m)

    @property
    def inertia_array(self) -> NDArray[np.float64]:
        """I_B, shape (3, 3), kg m²."""
        return np.array(self.inertia_kg_m2, dtype=float)

    @property
    def rot_drag_array(self) -> NDArray[np.float64]:
        """K_d, shape (3, 3), N m s²/rad²."""
        return np.array(self.rot_drag_N_m_s2, dtype=float)

    @property
    def rotor_positions_array(self) -> NDArray[np.float64]:
        """r_Pi, shape (R, 3), m, body frame."""
        return np.array(self.rotor_positions_m, dtype=float)

    @property
    def rotor_spin_array(self) -> NDArray[np.float64]:
        """σ_i, shape (R,)."""
        return np.array(self.rotor_spin, dtype=float)

    @property
    def kappa_f_signed(self) -> NDArray[np.float64]:
        """κ_fi = σ_i |κ_f|, shape (R,), N s²/rad² (3.53)."""
        return self.rotor_spin_array * self.kappa_f_N_s2

    @property
    def torque_to_thrust_m(self) -> float:
        """κ = κ_τ/κ_f, m: the yaw moment per newton of thrust ((4.4), 0.01716 m for the Hummingbird)."""
        return self.kappa_tau_N_m_s2 / self.kappa_f_N_s2

    def with_changes(self, **changes: object) -> MulticopterParams:
        """A validated copy with some fields replaced."""
        return replace(self, **changes)  # type: ignore[arg-type]


def _plus_layout(n: int, arm_m: float) -> tuple[Vec3, ...]:
    # Rotor 1 front (+x), then counter-clockwise seen from above: 2 left, 3 rear, 4 right ([P3] §5.1).
    return tuple(
        (arm_m * math.cos(2 * math.pi * i / n), arm_m * math.sin(2 * math.pi * i / n), 0.0) for i in range(n)
    )


def _clean(v: Vec3) -> Vec3:
    # Remove the 1e-17 residue of cos(pi/2) so that the layout is exactly the thesis "+".
    return tuple(0.0 if abs(x) < 1e-15 else x for x in v)  # type: ignore[return-value]


def hummingbird() -> MulticopterParams:
    """The AscTec Hummingbird of [P3] §5.1: the thesis "+" quadrocopter.

    m = 0.50 kg, l = 0.17 m, I_B = diag(2.7, 2.7, 5.2)e−3 kg m², I_Pzz = 1.5e−5 kg m², |κ_f| = 6.41e−6 N s²,
    κ_τ = 1.1e−7 N m s², K_d = diag(0.7, 0.7, 1.4)e−4 N m s², thrust 0.2–3.8 N per propeller,
    σ = (−1, +1, −1, +1) (propellers 1 and 3 spin negative about z_B, (3.53)).
    """
    return MulticopterParams(
        name="hummingbird",
        mass_kg=0.50,
        inertia_kg_m2=_diag3((2.7e-3, 2.7e-3, 5.2e-3)),
        rotor_positions_m=tuple(_clean(r) for r in _plus_layout(4, 0.17)),
        rotor_spin=(-1, 1, -1, 1),
        rotor_inertia_zz_kg_m2=1.5e-5,
        kappa_f_N_s2=6.41e-6,
        kappa_tau_N_m_s2=1.1e-7,
        rot_drag_N_m_s2=_diag3((0.7e-4, 0.7e-4, 1.4e-4)),
        thrust_min_N=0.2,
        thrust_max_N=3.8,
        tau_motor_s=0.015,
    )


def quadspinner() -> MulticopterParams:
    """[P3] §7.1: the quadrocopter with two motors reversed, all propellers like propeller 1."""
    return hummingbird().with_changes(name="quadspinner", rotor_spin=(-1, -1, -1, -1))


def trispinner() -> MulticopterParams:
    """[P3] §7.2: three propellers at 120°, 0.17 m, all like propeller 1; m = 0.44 kg,
    I_B = diag(2.4, 2.3, 4.4)e−3 kg m², K_d = diag(0.55, 0.55, 1.1)e−4 N m s²."""
    return hummingbird().with_changes(
        name="trispinner",
        mass_kg=0.44,
        inertia_kg_m2=_diag3((2.4e-3, 2.3e-3, 4.4e-3)),
        rotor_positions_m=tuple(_clean(r) for r in _plus_layout(3, 0.17)),
        rotor_spin=(-1, -1, -1),
        rot_drag_N_m_s2=_diag3((0.55e-4, 0.55e-4, 1.1e-4)),
    )


def bispinner() -> MulticopterParams:
    """[P3] §7.3: two arms removed, propellers on the body x axis; m = 0.38 kg,
    I_B = [[270, 65, 0], [65, 3300, 0], [0, 0, 3400]]e−6 kg m², K_d = diag(0, 3.6, 7.2)e−5 N m s²."""
    return hummingbird().with_changes(
        name="bispinner",
        mass_kg=0.38,
        inertia_kg_m2=_mat3(np.array([[270.0, 65.0, 0.0], [65.0, 3300.0, 0.0], [0.0, 0.0, 3400.0]]) * 1e-6),
        rotor_positions_m=((0.17, 0.0, 0.0), (-0.17, 0.0, 0.0)),
        rotor_spin=(-1, -1),
        rot_drag_N_m_s2=_diag3((0.0, 3.6e-5, 7.2e-5)),
    )


def hummingbird_with_point_mass(rho_m: float, point_mass_kg: float = 0.1) -> MulticopterParams:
    """[P3] §6: the quadrocopter plus a point mass at ρ along +x_B.

    The centre of mass moves to ρ m_p/(m + m_p) (ρ/6 for 0.1 kg), rotor positions are re-expressed about it
    and the inertia follows from the parallel-axis theorem; K_d is unchanged.
    """
    base = hummingbird()
    m0, m_total = base.mass_kg, base.mass_kg + point_mass_kg
    com = np.array([rho_m * point_mass_kg / m_total, 0.0, 0.0])

    def parallel_axis(mass: float, d: NDArray[np.float64]) -> NDArray[np.float64]:
        return mass * (float(d @ d) * np.eye(3) - np.outer(d, d))

    inertia = (
        base.inertia_array
        + parallel_axis(m0, -com)
        + parallel_axis(point_mass_kg, np.array([rho_m, 0.0, 0.0]) - com)
    )
    rotors = tuple(tuple(float(x) for x in np.asarray(r) - com) for r in base.rotor_positions_m)
    return base.with_changes(
        name=f"hummingbird+{point_mass_kg:g}kg@{rho_m:g}m",
        mass_kg=m_total,
        inertia_kg_m2=_mat3(inertia),
        rotor_positions_m=rotors,
    )


@dataclass(frozen=True, slots=True)
class RelaxedHoverParams:
    """[P3] §5.3 control design ([P3] §4.1, [P3] §5.3).

    Attributes
    ----------
    position_omega_n_rad_s : float — natural frequency of the position loop, 1.5 rad/s ([P3] §5.3).
    position_zeta : float — its damping ratio, 0.7 ([P3] §5.3).
    position_integral_gain_1_s : float — [D] optional integral term on the position error ([P3] Fig. 3.7, §5.4),
        as a fraction of ω_n: a_I = k_I ω_n² ∫e dt. 0 (off) by default, as in the thesis simulation.
    integral_limit_m_s2 : float — [D] anti-windup clamp of the integral acceleration.
    q_eta : float — LQR cost on (η1, η2), 20 ([P3] §5.3).
    q_rate : float — LQR cost on (α1, α2, α3), 0 ([P3] §5.3).
    r_input_1_N2 : float — LQR input cost, identity in N⁻² ([P3] §5.3).
    q_yaw_rate_nominal : float — [D] LQR cost on α3 used only when the hover solution does not spin (w̄ = 0,
        no failure): otherwise that mode has eigenvalue 0 ([P3] §5.3). Pole ≈ −0.33 rad/s with 0.01.
    linearisation_step : float — central finite-difference step for (3.27) ([P3] §4.2).
    saturate_thrust : bool — [D] clip per-propeller thrust commands to [thrust_min_N, thrust_max_N].
    max_tilt_rad : float — [D] limit on the angle between the desired direction n_des and the vertical.
    use_spin_up : bool — [D] after a propeller loss, first fly the untilted hover solution of a superset of
        the failed propellers (a single failure: also stop the opposite propeller, the p̄ = q̄ = 0 choice of
        [P3] §5.5) until the spin rate is established, then hand over to the minimum-power solution. With a
        tilted n and no spin the instantaneous thrust points away from the average one; spinning up untilted
        halves the altitude lost in the transition (docs/failsafe.md).
    spin_up_band : float — hand over when |ω·n − w̄| < band · |w̄| of the spin-up solution ...
    spin_up_hold_s : float — ... for this long, s.
    spin_up_q_rate : float — [D] LQR cost on (α1, α2) of the spin-up gain schedule's designs, s²: added to
        ``q_rate`` at no spin and tapered linearly to none at the spin-up solution's w̄ (whose gain is the
        case's own). Without it a loss while tilted about the axis the remaining pair cannot torque (the pair
        reaches it only through the rotors' gyroscopic coupling at low spin) makes the schedule command roll
        rates of 13-19 rad/s and tip the vehicle over (docs/failsafe.md §3). The C port flies the designs of
        its generated table (the default).
    """

    position_omega_n_rad_s: float = 1.5
    position_zeta: float = 0.7
    position_integral_gain_1_s: float = 0.0
    integral_limit_m_s2: float = 2.0
    q_eta: float = 20.0
    q_rate: float = 0.0
    r_input_1_N2: float = 1.0
    q_yaw_rate_nominal: float = 0.01
    linearisation_step: float = 1e-6
    saturate_thrust: bool = True
    max_tilt_rad: float = math.radians(35.0)
    use_spin_up: bool = True
    spin_up_band: float = 0.1
    spin_up_hold_s: float = 0.3
    spin_up_q_rate: float = 2.0

    def __post_init__(self) -> None:
        if self.position_omega_n_rad_s <= 0 or self.position_zeta <= 0:
            raise ValueError("position_omega_n_rad_s and position_zeta must be > 0")
        if self.q_eta <= 0 or self.q_rate < 0 or self.r_input_1_N2 <= 0 or self.q_yaw_rate_nominal < 0:
            raise ValueError("need q_eta > 0, q_rate >= 0, r_input_1_N2 > 0, q_yaw_rate_nominal >= 0")
        if not self.spin_up_q_rate >= 0:
            raise ValueError("spin_up_q_rate must be >= 0")
        if not 0 < self.max_tilt_rad < math.pi / 2:
            raise ValueError("max_tilt_rad must be in (0, pi/2) rad")


@dataclass(frozen=True, slots=True)
class LateralEstimatorParams:
    """[P4] §4.1 onboard lateral state estimator.

    Attributes
    ----------
    dt_s : float — onboard step Δt; 1.25 ms (800 Hz) in the FMA ([P4] §4.1). Our runtime: its fixed failsafe rate.
    delay_steps : int — N, age of an offboard update in steps; 21 in the FMA (≈ 27 ms, [P4] §5.1). Use
        :func:`delay_steps_for` to convert a measured latency.
    filter_lambda : float — λ of (4.18); [D] 0.9 (not given in the thesis).
    replay : str — ``"repropagate"`` [D, default]: on an update, recompute the stored angle history from the
        fresh θ̄ before summing (4.22); ``"stored"``: the thesis' literal (4.22) with the stored θ̂[l].
    inertia_xx_kg_m2, inertia_yy_kg_m2 : float — for the model prediction (4.17) from motor forces.
    arm_length_m : float — l in (4.4).
    drag_1_s : float — [D, beyond the thesis] linear horizontal drag rate of the vehicle at hover collective g,
        1/s: v̇ = c sin θ cos φ − k v with k = drag_1_s · sqrt(c / g) (the rotor-drag model of [P6] (6.5),
        a = κ⊥ θ̇Σ v / m, with θ̇Σ ∝ sqrt(c) for equal rotors). 0 = the thesis' drag-free (4.20).
    """

    dt_s: float = 1.25e-3
    delay_steps: int = 21
    filter_lambda: float = 0.9
    replay: str = "repropagate"
    inertia_xx_kg_m2: float = 2.7e-3
    inertia_yy_kg_m2: float = 2.7e-3
    arm_length_m: float = 0.17
    gravity_m_s2: float = GRAVITY_M_S2
    drag_1_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.drag_1_s) and self.drag_1_s >= 0.0):
            raise ValueError(f"drag_1_s must be a finite rate >= 0 1/s, got {self.drag_1_s}")
        if self.dt_s <= 0:
            raise ValueError(f"dt_s must be > 0 s, got {self.dt_s}")
        if self.delay_steps < 0:
            raise ValueError(f"delay_steps must be >= 0 steps, got {self.delay_steps}")
        if not 0.0 <= self.filter_lambda <= 1.0:
            raise ValueError(f"filter_lambda must be in [0, 1], got {self.filter_lambda}")
        if self.replay not in ("repropagate", "stored"):
            raise ValueError(f"replay must be 'repropagate' or 'stored', got {self.replay!r}")

    @staticmethod
    def delay_steps_for(delay_s: float, rate_hz: float) -> int:
        """N = round(delay · rate) (docs/failsafe.md: 27 ms at 250 Hz gives N = 7; at 800 Hz N = 21–22)."""
        if delay_s < 0 or rate_hz <= 0:
            raise ValueError("need delay_s >= 0 s and rate_hz > 0 Hz")
        return int(round(delay_s * rate_hz))


@dataclass(frozen=True, slots=True)
class EmergencyParams:
    """[P4] §4.2 emergency controller.

    Attributes
    ----------
    k_q_1_s : float — rate-loop gain of (4.26), 100 s⁻¹ ([P4] §4.2). Used for the model prediction and (4.27).
    zeta : float — 0.7 ([P4] §4.2, §5.1).
    omega_n_rad_s : float — 2 rad/s ([P4] §4.2, §5.1).
    angle_limit_rad : float — |θ| < 60° on the desired angle ([P4] §4.2).
    descent_accel_m_s2 : float — crash-landing descent acceleration, c = g − 1 m/s² ([P4] §4.3).
    max_collective_m_s2 : float — [D] upper clamp of the tilt-compensated collective (4.30); 2g allows 60°.
    tilt_compensate_descent : bool — [D] divide the crash-landing collective by cos θ̂ cos φ̂ as in (4.30).
    """

    k_q_1_s: float = 100.0
    zeta: float = 0.7
    omega_n_rad_s: float = 2.0
    angle_limit_rad: float = math.radians(60.0)
    descent_accel_m_s2: float = 1.0
    max_collective_m_s2: float = 2.0 * GRAVITY_M_S2
    tilt_compensate_descent: bool = True
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        if self.k_q_1_s <= 0 or self.zeta <= 0 or self.omega_n_rad_s <= 0:
            raise ValueError("k_q_1_s, zeta and omega_n_rad_s must be > 0")
        if not 0 < self.angle_limit_rad < math.pi / 2:
            raise ValueError("angle_limit_rad must be in (0, pi/2) rad")
        if not 0 <= self.descent_accel_m_s2 < self.gravity_m_s2:
            raise ValueError("descent_accel_m_s2 must be in [0, g) m/s^2")

    @property
    def second_order_valid(self) -> bool:
        """k_q ≥ 10|ζω_n| ([P4] §4.2): the dominant-pole approximation of (4.27) holds."""
        return self.k_q_1_s >= 10.0 * abs(self.zeta * self.omega_n_rad_s)


def _thesis_relaxed_hover_cases() -> frozenset[frozenset[int]]:
    # [P3] §5.4: only the single and the opposing failures can be flown by the platform; the
    # adjacent and three-failure solutions need 6.9 N and 7.4 N > 3.8 N. tests check this equals the table.
    singles = {frozenset({i}) for i in range(4)}
    opposing = {frozenset({0, 2}), frozenset({1, 3})}
    return frozenset(singles | opposing)


@dataclass(frozen=True, slots=True)
class SupervisorParams:
    """[P4] §4.3 switching logic and the [P3] propeller-loss branch.

    Attributes
    ----------
    gate_max_update_age_s : float — entry gate: last offboard update < 2 s old ([P4] §4.3).
    gate_max_angle_rad : float — entry gate: |φ̂| and |θ̂| < 60° each ([P4] §4.3) [D: each angle].
    gate_max_speed_m_s : float — entry gate: horizontal speed ‖(v̂x, v̂y)‖ < 10 m/s ([P4] §4.3) [D: horizontal].
    emergency_hover_s : float — 2 s of emergency hover ([P4] §4.3).
    descent_accel_m_s2 : float — crash-landing descent at 1 m/s²; duration sqrt(2h/a) ([P4] §4.3).
    command_timeout_s : float — [D] the ground command stream (Zenoh setpoints / GCS heartbeat) is lost when
        the last command is older than this. 0.5 s (the thesis gives none; ≈ 30 missed 60 Hz frames).
    data_timeout_s : float — [D] the data channel (EKF updates to the onboard estimator, 10 Hz) is lost when
        the last update is older than this while positioning is healthy: 0.5 s = 5 missed updates.
    relaxed_hover_cases : frozenset of frozensets — failed-propeller sets (0-based) with a hover solution
        flyable on the platform; any other propeller loss cuts the motors [D]. Default: the thesis' single and
        opposing failures (checked against :mod:`companion.failsafe.tables` by the tests).
    late_recover_s : float — [D] inputs late (the companion behind its own inputs, not a lost sensor): the
        DEGRADED state hands back to NORMAL once the inputs have been on time this long (the hysteresis). 0.3 s.
    late_max_s : float — [D] inputs late this long without a recovery: land under normal control (PX4's
        landing on its own attitude estimate; never a motor cut in the air). 3 s.
    """

    gate_max_update_age_s: float = 2.0
    gate_max_angle_rad: float = math.radians(60.0)
    gate_max_speed_m_s: float = 10.0
    emergency_hover_s: float = 2.0
    descent_accel_m_s2: float = 1.0
    command_timeout_s: float = 0.5
    data_timeout_s: float = 0.5
    relaxed_hover_cases: frozenset[frozenset[int]] = field(default_factory=_thesis_relaxed_hover_cases)
    late_recover_s: float = 0.3
    late_max_s: float = 3.0

    def __post_init__(self) -> None:
        for name in (
            "late_recover_s",
            "late_max_s",
            "gate_max_update_age_s",
            "gate_max_speed_m_s",
            "emergency_hover_s",
            "descent_accel_m_s2",
            "command_timeout_s",
            "data_timeout_s",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if not 0 < self.gate_max_angle_rad <= math.pi:
            raise ValueError("gate_max_angle_rad must be in (0, pi] rad")


@dataclass(frozen=True, slots=True)
class PropellerLossParams:
    """Propeller-loss detector (not in the thesis, which assumes the failure is known,
    [P3] §5; ``docs/failsafe.md`` §3). All values [D].

    Two independent residuals; a propeller is declared lost when either fires (see
    :mod:`companion.failsafe.propeller_loss`).

    Attributes
    ----------
    imu_filter_tau_s : float — low-pass time constant of the IMU residual (angular acceleration and specific
        force), s.
    imu_match_fraction : float — a failed set F matches when ‖S − S_F‖ < (1 − fraction)‖S_F‖, S the residual
        signature, S_F the signature F's loss would produce.
    imu_min_signature_N_m : float — ignore candidate sets whose signature is below this (idle, on the ground).
    imu_persistence_s : float — the same best match must hold this long.
    max_simultaneous : int — largest set of propellers considered failing at the same instant.
    esc_abs_threshold_rad_s, esc_rel_threshold : float — the ESC residual fires when
        | |Ω_meas| − |Ω_pred| | > abs + rel · |Ω_pred|, Ω_pred the first-order-lag prediction from the
        command.
    esc_persistence : int — consecutive ESC samples the ESC residual must hold.
    use_imu, use_esc : bool — enable each residual.
    """

    imu_filter_tau_s: float = 0.004
    imu_match_fraction: float = 0.5
    imu_min_signature_N_m: float = 0.02
    imu_persistence_s: float = 0.004
    max_simultaneous: int = 2
    esc_abs_threshold_rad_s: float = 80.0
    esc_rel_threshold: float = 0.25
    esc_persistence: int = 3
    use_imu: bool = True
    use_esc: bool = True

    def __post_init__(self) -> None:
        if self.imu_filter_tau_s <= 0 or not 0 < self.imu_match_fraction < 1 or self.imu_persistence_s < 0:
            raise ValueError(
                "need imu_filter_tau_s > 0 s, imu_match_fraction in (0, 1), imu_persistence_s >= 0 s"
            )
        if self.imu_min_signature_N_m <= 0 or self.max_simultaneous < 1:
            raise ValueError("need imu_min_signature_N_m > 0 N m and max_simultaneous >= 1")
        if self.esc_abs_threshold_rad_s <= 0 or self.esc_rel_threshold < 0 or self.esc_persistence < 1:
            raise ValueError(
                "need esc_abs_threshold_rad_s > 0 rad/s, esc_rel_threshold >= 0, esc_persistence >= 1"
            )
        if not (self.use_esc or self.use_imu):
            raise ValueError("enable at least one of use_esc, use_imu")


@dataclass(frozen=True, slots=True)
class GlrDetectorParams:
    """The sequential (GLR) propeller-loss detector at vibration-level IMU noise (docs/failsafe.md §3,
    :class:`companion.failsafe.propeller_loss.GlrPropellerLossDetector`). All values [D]; the thesis leaves
    detection open ([P3] §5).

    Attributes
    ----------
    gyro_sigma_rad_s : tuple of 3 floats — gyro white noise, 1 σ per IMU sample (body x, y, z), rad/s; the
        default is the P6 thesis IMU ((6.24): variances 0.01 / 0.01 / 0.25 rad²/s²).
    accel_sigma_m_s2 : tuple of 3 floats — accelerometer white noise, 1 σ per sample, m/s² ((6.25): 9 / 9 / 81);
        only the z component enters the test.
    anchor_hz : float — natural frequency of the complementary filter that anchors the integrated roll and
        pitch rate prediction to the gyro (critically damped, with an angular-acceleration bias state), Hz.
        10 Hz: PX4's jittering commands (``command_tau_s``) leave a slow roll/pitch model error that a 1 Hz
        anchor lets wander to 0.4 rad/s on take-off (Λ 6 000 against h ≈ 23); 10 Hz keeps it at 0.11 rad/s.
    anchor_slow_hz : float — the same for the yaw rate and the z specific force (their residuals stay at the
        noise level with 1 Hz; the slow anchor keeps the yaw ramp and thrust step that isolate opposing pairs),
        Hz.
    window_s : float — the onsets the GLR maximises over span this long before the newest sample, s.
    false_alarms : float — the expected number of false alarms over ``design_duration_s`` the threshold is
        derived for (a union bound over samples × onsets × hypotheses; ``glr_threshold``).
    design_duration_s : float — s.
    design_rate_hz : float — the IMU rate the threshold is derived for, Hz.
    min_gain, max_gain : float — the fitted amplitude of the winning signature (1 = the whole predicted thrust
        of the lost set) must lie in this range (a loss cannot add thrust; rejects gross model errors).
    esc_hold_s : float — with ESC telemetry: an IMU decision whose rotor's ESC shows nothing while another
        rotor's ESC is off its prediction is held this long, then taken, s.
    rearm_s : float — the test starts this long after take-off (ground effect, the climb's transients) and
        restarts on the remaining propellers this long after a detection (the spin-up is unmodelled), s.
    opposing_pairs : bool — also test the opposing pairs (moments cancel on roll/pitch: only the yaw ramp and
        the thrust step carry them). Off by default: in the closed-loop SITL at the P6 noise their statistics
        false-alarmed (Λ 25–64 against h ≈ 23, on take-off and in hover at 2 m) from the slow thrust/yaw model
        error (ground effect, PX4's hover thrust, the commands' average); noise-free plants isolate them.
    command_tau_s : float — time constant of the commanded speeds' average the rate prediction uses (instead of
        the motor lag), s. The commands come from SERVO_OUTPUT_RAW snapshots (50 Hz in the SITL) of PX4's
        mixer output, which at the P6 gyro noise jitters by σ ≈ 80 rad/s per rotor (the rate loop's reaction
        to the noise): predicted from a snapshot the rate residual wanders by 0.6 rad/s (6× the noise) and the
        test false-alarms on take-off; the 0.2 s average leaves 0.11 rad/s (measured on a recorded take-off).
    """

    gyro_sigma_rad_s: tuple[float, float, float] = (0.1, 0.1, 0.5)
    accel_sigma_m_s2: tuple[float, float, float] = (3.0, 3.0, 9.0)
    anchor_hz: float = 10.0
    anchor_slow_hz: float = 1.0
    window_s: float = 0.15
    false_alarms: float = 0.01
    design_duration_s: float = 1800.0
    design_rate_hz: float = 1000.0
    min_gain: float = 0.5
    max_gain: float = 3.0
    esc_hold_s: float = 0.02
    rearm_s: float = 2.0
    opposing_pairs: bool = False
    command_tau_s: float = 0.2

    def __post_init__(self) -> None:
        sig = (*self.gyro_sigma_rad_s, *self.accel_sigma_m_s2)
        if len(self.gyro_sigma_rad_s) != 3 or len(self.accel_sigma_m_s2) != 3 or not all(
                isinstance(s, int | float) and math.isfinite(s) and s > 0 for s in sig):
            raise ValueError("need three positive finite gyro sigmas (rad/s) and three accelerometer sigmas (m/s^2)")
        if not (0 < self.anchor_hz <= 50 and 0 < self.anchor_slow_hz <= 50 and 0.005 <= self.window_s <= 2.0
                and 0 < self.false_alarms and self.design_duration_s > 0 and self.design_rate_hz > 0):
            raise ValueError("need anchor_hz in (0, 50] Hz, window_s in [0.005, 2] s, false_alarms > 0, "
                             "design_duration_s > 0 s, design_rate_hz > 0 Hz")
        if not 0 < self.min_gain < 1 < self.max_gain or self.esc_hold_s < 0 or self.rearm_s < 0 \
                or not 0 < self.command_tau_s <= 5.0:
            raise ValueError("need 0 < min_gain < 1 < max_gain, esc_hold_s >= 0 s, rearm_s >= 0 s, "
                             "command_tau_s in (0, 5] s")
