"""Airframe parameters (frozen dataclass) and their TOML presets.

Presets live in ``sitl/airframes/*.toml`` (loaded by :func:`sitl.airframes.load_airframe`) and cite the thesis line
for every number:

- ``p3``: the AscTec Hummingbird of [P3] §5.1.
- ``p6``: the Hummingbird with a Pixhawk of [P6] §6.1 (m = 0.56 kg, κ⊥, κ‖). The thesis
  gives no inertia or drag for it; those are taken from the P3 Hummingbird (same airframe family).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from sitl.config import ConfigError

__all__ = ["Airframe", "AirframeError"]


class AirframeError(ConfigError):
    """An airframe file is invalid."""


@dataclass(frozen=True, slots=True)
class Airframe:
    """Physical parameters of a multicopter. Frames: body FLU (``docs/conventions.md``).

    Attributes
    ----------
    name : str
    mass_kg : float — total mass m, propellers included.
    inertia_kg_m2 : ndarray, shape (3, 3) — body inertia I_B **without** propellers (thesis (3.3)).
    rotor_positions_m : ndarray, shape (R, 3) — r_Pi, propeller centres relative to the centre of mass, body frame.
    rotor_spin : ndarray, shape (R,) — σ_i ∈ {+1, −1}; thrust is σ_i κ_f s|s| (thesis κ_fi = (−1)^i κ_f, (3.53)).
    rotor_inertia_zz_kg_m2 : float — I_Pzz of one propeller + rotor (only the spin axis is modelled).
    kappa_f_N_s2 : float — |κ_f|, thrust coefficient, N/(rad/s)² (3.4).
    kappa_tau_N_m_s2 : float — κ_τ, reaction-torque coefficient, N m/(rad/s)² (3.5).
    rot_drag_N_m_s2 : ndarray, shape (3,) — diagonal of K_d in τ_d = −‖ω‖ K_d ω (3.8), N m s²/rad².
    k_aero_N_s_m : ndarray, shape (3,) — diagonal of K_aero = diag(κ⊥, κ⊥, κ‖) in f_a = K_aero θ̇Σ R⁻¹ẋ (6.5),
        N/((rad/s)(m/s)); negative values oppose the air-relative velocity.
    tau_motor_s : float — first-order motor time constant (15 ms, [P3] §5.3).
    linear_drag_N_s_m : float — isotropic linear drag f = −k (ẋ − w) in world axes, N s/m (PX4 SIH's ``SIH_KDV``
        first-order drag; 0 for the thesis airframes, whose drag is K_aero).
    thrust_min_N, thrust_max_N : float — static thrust range of one propeller while the motor runs ([P3] §5.1).
    esc_torque_constant_N_m_A : float — motor torque constant used to synthesise ESC current telemetry.
    esc_idle_current_A : float — no-load current of a spinning motor.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: np.ndarray
    rotor_positions_m: np.ndarray
    rotor_spin: np.ndarray
    rotor_inertia_zz_kg_m2: float
    kappa_f_N_s2: float
    kappa_tau_N_m_s2: float
    rot_drag_N_m_s2: np.ndarray
    k_aero_N_s_m: np.ndarray
    tau_motor_s: float
    thrust_min_N: float
    thrust_max_N: float
    esc_torque_constant_N_m_A: float = 0.01
    esc_idle_current_A: float = 0.3
    linear_drag_N_s_m: float = 0.0
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        r = self.rotor_positions_m
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
            raise AirframeError(f"airframe {self.name}: rotor_positions_m must have shape (R, 3), got {r.shape}")
        if self.rotor_spin.shape != (r.shape[0],) or not np.all(np.abs(self.rotor_spin) == 1):
            raise AirframeError(f"airframe {self.name}: rotor_spin must hold one ±1 per rotor")
        if self.inertia_kg_m2.shape != (3, 3) or not np.allclose(self.inertia_kg_m2, self.inertia_kg_m2.T):
            raise AirframeError(f"airframe {self.name}: inertia_kg_m2 must be a symmetric 3x3 matrix")
        if np.any(np.linalg.eigvalsh(self.inertia_kg_m2) <= 0):
            raise AirframeError(f"airframe {self.name}: inertia_kg_m2 must be positive definite")
        if not 0 <= self.thrust_min_N < self.thrust_max_N:
            raise AirframeError(f"airframe {self.name}: need 0 <= thrust_min_N < thrust_max_N")
        if not (math.isfinite(self.linear_drag_N_s_m) and self.linear_drag_N_s_m >= 0):
            raise AirframeError(f"airframe {self.name}: linear_drag_N_s_m must be finite and >= 0")

    @property
    def n_rotors(self) -> int:
        return int(self.rotor_positions_m.shape[0])

    @property
    def omega_max_rad_s(self) -> float:
        """Rotor speed at maximum static thrust, sqrt(f_max/κ_f)."""
        return float(np.sqrt(self.thrust_max_N / self.kappa_f_N_s2))

    @property
    def omega_min_rad_s(self) -> float:
        """Rotor speed at minimum static thrust while running (idle)."""
        return float(np.sqrt(self.thrust_min_N / self.kappa_f_N_s2))

    def hover_omega_rad_s(self, gravity_m_s2: float = 9.81) -> float:
        """Equal-speed hover rotor speed sqrt(mg/(R κ_f)) (thesis (3.31)–(3.34): 437.4 rad/s for P3)."""
        return float(np.sqrt(self.mass_kg * gravity_m_s2 / (self.n_rotors * self.kappa_f_N_s2)))

    def with_changes(self, **changes: object) -> Airframe:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)

    def summary(self) -> dict[str, object]:
        """What an estimator needs to know of the airframe (written into flight logs)."""
        return {
            "name": self.name,
            "mass_kg": self.mass_kg,
            "kappa_f_N_s2": self.kappa_f_N_s2,
            "kappa_tau_N_m_s2": self.kappa_tau_N_m_s2,
            "kappa_perp": float(self.k_aero_N_s_m[0]),
            "kappa_par": float(self.k_aero_N_s_m[2]),
            "inertia_kg_m2": self.inertia_kg_m2.tolist(),
            "rotor_positions_m": self.rotor_positions_m.tolist(),
            "rotor_spin": [int(s) for s in self.rotor_spin],
            "tau_motor_s": self.tau_motor_s,
            "thrust_min_N": self.thrust_min_N,
            "thrust_max_N": self.thrust_max_N,
        }
