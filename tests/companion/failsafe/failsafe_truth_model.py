"""A small rigid-body truth model for the failsafe tests (spec §1.8), used until ``sitl.physics`` is wired in.

[P3] (3.1)–(3.8) with the air-relative propeller model ``f_i = κ_fi s_i|s_i|``, ``τ_i = −κ_τ s_i|s_i|``,
``s_i = Ω_i + r``; rotor inertia ``I_Pzz`` including the ``Σ I_P Ω̇_Pi z_B`` term of (3.3); rotational drag
``−‖ω‖K_d ω``; first-order motor lag (15 ms) on the body-relative speed; a removed propeller has no thrust, no
torque and no inertia (spec §1.7). Semi-implicit Euler with the exponential map for the attitude, dt = 0.2 ms.
No ground, no noise, no translational drag (P3 neglects it, L5510).

This is test scaffolding, not product code: it lives beside the tests (tests may import it by module name).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.failsafe.params import MulticopterParams


def rotation_exp(w: np.ndarray, dt: float) -> np.ndarray:
    """exp([w×] dt) by Rodrigues (3.10)."""
    theta_vec = w * dt
    th = math.sqrt(float(theta_vec @ theta_vec))
    k = np.array([[0.0, -theta_vec[2], theta_vec[1]], [theta_vec[2], 0.0, -theta_vec[0]],
                  [-theta_vec[1], theta_vec[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(th) / th * k + (1.0 - math.cos(th)) / th**2 * (k @ k)


@dataclass
class TruthState:
    """Mutable truth state: world ENU position/velocity, R_WB, body rate, body-relative motor speeds (signed)."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    R_WB: np.ndarray
    body_rate_rad_s: np.ndarray
    motor_speed_rad_s: np.ndarray
    t_s: float = 0.0
    accel_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    body_accel_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))


class QuadTruthModel:
    """Integrates the multicopter of ``params`` with the propellers in ``failed`` (0-based) removed."""

    def __init__(self, params: MulticopterParams, failed: frozenset[int] = frozenset(), dt_s: float = 2e-4,
                 tau_motor_s: float | None = None, gyro_bias_rad_s: np.ndarray | None = None) -> None:
        self.p = params
        self.dt = dt_s
        self.tau = params.tau_motor_s if tau_motor_s is None else tau_motor_s
        self.kf = params.kappa_f_signed
        self.kt = params.kappa_tau_N_m_s2
        self.r = params.rotor_positions_array
        self.arm = np.cross(self.r, np.array([0.0, 0.0, 1.0]))  # r_i × z
        self.inertia = params.inertia_array
        self.drag = params.rot_drag_array
        self.ipzz = params.rotor_inertia_zz_kg_m2
        self.mass = params.mass_kg
        self.g = params.gravity_m_s2
        self.set_failed(failed)

    def set_failed(self, failed: frozenset[int]) -> None:
        """Remove propellers (fault injection, effective immediately)."""
        self.active = np.array([0.0 if i in failed else 1.0 for i in range(self.p.n_rotors)])
        i_eff = self.inertia.copy()
        i_eff[2, 2] += self.ipzz * float(self.active.sum())
        self.i_eff_inv = np.linalg.inv(i_eff)

    def forces(self, state: TruthState) -> np.ndarray:
        s = state.motor_speed_rad_s + state.body_rate_rad_s[2]
        return self.active * self.kf * s * np.abs(s)

    def step(self, state: TruthState, omega_cmd: np.ndarray) -> None:
        dt = self.dt
        om_dot = (np.asarray(omega_cmd, dtype=float) - state.motor_speed_rad_s) / self.tau
        state.motor_speed_rad_s = state.motor_speed_rad_s + dt * om_dot  # motor lag (semi-implicit)
        w = state.body_rate_rad_s
        s = state.motor_speed_rad_s + w[2]  # air-relative (spec §1.3)
        ss = self.active * s * np.abs(s)
        f = self.kf * ss  # (3.4)
        m = self.arm.T @ f
        m[2] += -self.kt * float(ss.sum())  # (3.5)
        m -= math.sqrt(float(w @ w)) * (self.drag @ w)  # (3.8)
        h = self.inertia @ w
        h[2] += self.ipzz * float((self.active * s).sum())
        rhs = m - np.cross(w, h)
        rhs[2] -= self.ipzz * float((self.active * om_dot).sum())  # Σ I_P Ω̇_Pi z_B of (3.3)
        w_dot = self.i_eff_inv @ rhs
        state.body_accel_rad_s2 = w_dot
        state.body_rate_rad_s = w + dt * w_dot
        state.R_WB = state.R_WB @ rotation_exp(state.body_rate_rad_s, dt)  # (3.2)
        acc = state.R_WB[:, 2] * (float(f.sum()) / self.mass)
        acc[2] -= self.g  # (3.1)
        state.accel_m_s2 = acc
        state.velocity_m_s = state.velocity_m_s + dt * acc
        state.position_m = state.position_m + dt * state.velocity_m_s
        state.t_s += dt
