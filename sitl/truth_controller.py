"""A simple controller on the true state, so the vehicle core can fly the thesis trajectories on its own.

It flies "open-loop to the estimator": the vehicle follows its reference perfectly well without any estimate, and
the sensor logs it produces are replayed through the estimator afterwards (the thesis' motion-capture truth, used
only to produce data). It is not the PX4-like flight stack.

Structure: position PD with acceleration feed-forward → desired thrust vector (tilt-limited) → geometric attitude
control on SO(3) (Lee, Leok, McClamroch 2010) with body-rate feed-forward from the reference jerk → body
moments → rotor forces by the inverse of the allocation matrix →
rotor speeds from ``f = κ_f s|s|`` with the air-relative speed ``s = Ω + r`` ([P3] §2.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.constants import GRAVITY_M_S2
from sitl.patterns import Reference
from sitl.physics.airframe import Airframe
from sitl.physics.quadrotor import quat_to_matrix

__all__ = ["TruthController", "TruthControllerGains", "allocation_matrix"]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # numpy's cross costs ~40 µs per call at this size; this is the same product
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True, slots=True)
class TruthControllerGains:
    position_omega_n_rad_s: float = 2.5
    position_zeta: float = 0.9
    attitude_omega_n_rad_s: float = 25.0
    attitude_zeta: float = 0.8
    max_tilt_rad: float = math.radians(50.0)


def allocation_matrix(af: Airframe) -> np.ndarray:
    """A with (Σf, M_x, M_y, M_z) = A f for rotor forces f along +z_B.

    ``M = Σ r_i × f_i e3 + Σ τ_i e3`` with ``τ_i = −(κ_τ/κ_f) σ_i f_i`` (from (3.4)/(3.5))."""
    r = af.rotor_positions_m
    k = af.kappa_tau_N_m_s2 / af.kappa_f_N_s2
    return np.vstack([np.ones(af.n_rotors), r[:, 1], -r[:, 0], -k * af.rotor_spin])


class TruthController:
    def __init__(self, airframe: Airframe, gains: TruthControllerGains | None = None,
                 gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.af = airframe
        self.gains = gains or TruthControllerGains()
        self.g = gravity_m_s2
        self._alloc_pinv = np.linalg.pinv(allocation_matrix(airframe))
        J = airframe.inertia_kg_m2.copy()
        J[2, 2] += airframe.n_rotors * airframe.rotor_inertia_zz_kg_m2
        self._J = J

    def command(self, position_m: np.ndarray, velocity_m_s: np.ndarray, quat_wxyz: np.ndarray,
                omega_rad_s: np.ndarray, ref: Reference,
                extra_acc_m_s2: np.ndarray | None = None, rotor_speed_sum_rad_s: float | None = None) -> list[float]:
        """Rotor speed magnitudes (rad/s) that track ``ref``; all zero when ``ref.armed`` is False.

        The aerodynamic force (6.5) is compensated with the airframe's K_aero and the current total rotor speed
        ``rotor_speed_sum_rad_s`` (the hover value if not given).
        """
        af, gn = self.af, self.gains
        if not ref.armed:
            return [0.0] * af.n_rotors
        kp = gn.position_omega_n_rad_s**2
        kd = 2.0 * gn.position_zeta * gn.position_omega_n_rad_s
        acc = (np.asarray(ref.acceleration_m_s2) + kp * (np.asarray(ref.position_m) - position_m)
               + kd * (np.asarray(ref.velocity_m_s) - velocity_m_s))
        if extra_acc_m_s2 is not None:
            acc = acc + extra_acc_m_s2
        R = quat_to_matrix(quat_wxyz)
        force = af.mass_kg * (acc + np.array([0.0, 0.0, self.g]))
        if np.any(af.k_aero_N_s_m):
            theta = rotor_speed_sum_rad_s if rotor_speed_sum_rad_s is not None else af.n_rotors * af.hover_omega_rad_s()
            force -= R @ (af.k_aero_N_s_m * theta * (R.T @ velocity_m_s))
        # tilt limit: keep the vertical component, shrink the horizontal one
        fz = max(force[2], 0.1 * af.mass_kg * self.g)
        horiz = math.hypot(force[0], force[1])
        limit = fz * math.tan(gn.max_tilt_rad)
        if horiz > limit:
            force[0] *= limit / horiz
            force[1] *= limit / horiz
        force[2] = fz
        z_des = force / np.linalg.norm(force)
        x_c = np.array([math.cos(ref.yaw_rad), math.sin(ref.yaw_rad), 0.0])
        y_des = _cross(z_des, x_c)
        y_des /= np.linalg.norm(y_des)
        x_des = _cross(y_des, z_des)
        R_des = np.column_stack([x_des, y_des, z_des])
        thrust = float(force @ R[:, 2])
        # body-rate feed-forward from the reference jerk (differential flatness): h = (m/T)(j − (z·j) z)
        jerk = np.asarray(ref.jerk_m_s3)
        h = af.mass_kg / max(thrust, 1e-3) * (jerk - float(jerk @ z_des) * z_des)
        omega_ff = np.array([-float(h @ y_des), float(h @ x_des), 0.0])
        omega_ff = R.T @ R_des @ omega_ff
        E = 0.5 * (R_des.T @ R - R.T @ R_des)
        e_R = np.array([E[2, 1], E[0, 2], E[1, 0]])
        ka = gn.attitude_omega_n_rad_s**2
        kw = 2.0 * gn.attitude_zeta * gn.attitude_omega_n_rad_s
        J = self._J
        moment = J @ (-ka * e_R - kw * (omega_rad_s - omega_ff)) + _cross(omega_rad_s, J @ omega_rad_s)
        f = self._alloc_pinv @ np.array([thrust, *moment])
        f = np.clip(f, af.thrust_min_N, af.thrust_max_N)
        r = float(omega_rad_s[2])
        s = np.sqrt(f / af.kappa_f_N_s2)  # air-relative speed magnitude
        return [abs(float(si) - float(sigma) * r) for si, sigma in zip(s, af.rotor_spin, strict=True)]
