"""[P4] emergency controller: bring the lateral speeds to zero on the onboard estimate, and thrust (4.30).

Pitch axis ([P4] §4.2), designed on the linearised (4.23) ``v̈_x ≈ g θ̇``, ``θ̇ = q_c``::

    (4.24)  q_c = −2ζω_n θ̂ − (ω_n²/g) v̂_x = −2ζω_n (θ̂ − θ_des),   θ_des = −ω_n v̂_x / (2ζ g)
    (4.25)  v̈_x + 2ζω_n v̇_x + ω_n² v_x = 0
    (4.26)  q̇ = k_q (q_c − q)     (the flight controller's rate loop)
    (4.27)  (1/k_q) v⃛_x + v̈_x + 2ζω_n v̇_x + ω_n² v_x = 0

with k_q = 100 s⁻¹, ζ = 0.7, ω_n = 2 rad/s ([P4] §4.2). "(4.24) is limited such that |θ| < 60°" is
implemented by clipping θ_des to ±60° [R/D]. Roll axis [R]: ``v̇_y = −g φ`` flips the sign,
``p_c = −2ζω_n (φ̂ − φ_des)``, ``φ_des = +ω_n v̂_y/(2ζg)``. Yaw: ``r_c = 0`` (hold ψ̇ = 0).

Collective (4.30): ``c = g/(cos θ̂ cos φ̂)`` keeps the vertical acceleration zero (c ≥ g). In crash landing
``c = (g − 1 m/s²)`` ([P4] §4.3), divided by ``cos θ̂ cos φ̂`` as well by default [D].

The runtime sends the command as SET_ATTITUDE_TARGET body rates + thrust (convert FLU → FRD at the MAVLink
boundary: (p, −q, −r)); thrust in N is ``m c``, normalised thrust is the runtime's mapping.

Also here: the closed-loop poles of (4.27) and the per-propeller thrust calibration (4.31) ([P4] §5.2).

References
----------
[P4] (4.23)–(4.31); [P4] §4.2, [P4] §5.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.lateral_estimator import LateralEstimate
from companion.failsafe.params import EmergencyParams

__all__ = [
    "RateThrustCommand",
    "braking_closed_loop_poles",
    "calibrate_thrust_factors",
    "emergency_command",
]


@dataclass(frozen=True, slots=True)
class RateThrustCommand:
    """Body-rate and collective command of the emergency controller.

    Attributes
    ----------
    body_rate_rad_s : tuple (p_c, q_c, r_c) — body FLU, rad/s.
    collective_m_s2 : float — c, mass-normalised thrust along z_B, m/s².
    roll_des_rad, pitch_des_rad : float — the (clipped) desired angles of the braking law.
    """

    body_rate_rad_s: tuple[float, float, float]
    collective_m_s2: float
    roll_des_rad: float
    pitch_des_rad: float

    def thrust_N(self, mass_kg: float) -> float:
        """Total thrust m c, N."""
        return mass_kg * self.collective_m_s2


def emergency_command(
    est: LateralEstimate, params: EmergencyParams, *, descend: bool = False
) -> RateThrustCommand:
    """(4.24) on both axes with the 60° limit and (4.30); ``descend``: the crash-landing collective."""
    g, zeta, wn = params.gravity_m_s2, params.zeta, params.omega_n_rad_s
    lim = params.angle_limit_rad
    pitch_des = max(-lim, min(lim, -wn * est.velocity_x_m_s / (2.0 * zeta * g)))  # (4.24), limited ([P4] §4.2)
    roll_des = max(-lim, min(lim, wn * est.velocity_y_m_s / (2.0 * zeta * g)))  # roll axis, sign flip [R]
    q_c = -2.0 * zeta * wn * (est.pitch_rad - pitch_des)
    p_c = -2.0 * zeta * wn * (est.roll_rad - roll_des)
    tilt = math.cos(est.pitch_rad) * math.cos(est.roll_rad)
    base = g - params.descent_accel_m_s2 if descend else g
    if descend and not params.tilt_compensate_descent:
        c = base
    else:
        c = base / max(tilt, 1e-3)  # (4.30)
    c = min(c, params.max_collective_m_s2)
    return RateThrustCommand(
        body_rate_rad_s=(p_c, q_c, 0.0), collective_m_s2=c, roll_des_rad=roll_des, pitch_des_rad=pitch_des
    )


def braking_closed_loop_poles(params: EmergencyParams) -> NDArray[np.complex128]:
    """Roots of (4.27) times k_q: s³ + k_q s² + 2ζω_n k_q s + ω_n² k_q (−1.42 ± 1.45j, −97.2 for the FMA)."""
    kq, zeta, wn = params.k_q_1_s, params.zeta, params.omega_n_rad_s
    return np.roots([1.0, kq, 2.0 * zeta * wn * kq, wn**2 * kq])


def calibrate_thrust_factors(
    commanded_N: NDArray[np.float64],
    arm_length_m: float,
    torque_ratio_m: float,
    mass_kg: float,
    gravity_m_s2: float,
) -> NDArray[np.float64]:
    """Per-propeller thrust factors γ_i with f_i = γ_i f_i^c from commands in stationary hover (4.31).

    Solves zero roll, pitch and yaw moments and total thrust m g for the "+" quadrocopter (layout of (4.4)).

    Parameters
    ----------
    commanded_N : ndarray, shape (4,) — f_i^c averaged over a stationary hover, N.
    arm_length_m : float — l, m.
    torque_ratio_m : float — κ = κ_τ/κ_f, m.
    mass_kg, gravity_m_s2 : float.
    """
    f = np.asarray(commanded_N, dtype=float)
    if f.shape != (4,):
        raise ValueError(f"commanded_N must have shape (4,), got {f.shape}")
    l, k, m = arm_length_m, torque_ratio_m, mass_kg
    a = np.array(
        [
            [0.0, l * f[1], 0.0, -l * f[3]],  # M_x = l(f2 − f4) = 0
            [-l * f[0], 0.0, l * f[2], 0.0],  # M_y = l(f3 − f1) = 0
            [k * f[0], -k * f[1], k * f[2], -k * f[3]],  # M_z = κ(f1 − f2 + f3 − f4) = 0
            [f[0] / m, f[1] / m, f[2] / m, f[3] / m],  # c = Σf/m = g
        ]
    )
    return np.linalg.solve(a, np.array([0.0, 0.0, 0.0, gravity_m_s2]))  # (4.31)
