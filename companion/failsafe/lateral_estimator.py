"""[P4] onboard lateral state estimator: gyro dead-reckoning with bias estimate and delay-compensated updates.

Near hover with constant yaw the axes decouple in the yawed frame Y (x_Y along the heading, z up;
(4.11)–(4.16))::

    v̇_x = c sin θ cos φ,     v̇_y = −c sin φ,     (φ̇, θ̇) ≈ (p, q)

(θ pitch about y_B, φ roll about x_B; body FLU, so positive pitch tilts the thrust towards +x.) Per onboard
step Δt the estimator runs, for both axes at once ([P4] §4.1)::

    (4.17)  q̂⁻[k+1] = q̂[k] + Δt · q̇_model[k]             model prediction (commanded moments or rate loop)
    (4.18)  q̂[k+1]  = λ q̂⁻[k+1] + (1 − λ)(q̌[k] − q̂_0)     gyro correction with bias estimate q̂_0
    (4.19)  θ̂[k+1]  = θ̂[k] + q̂[k] Δt
    (4.20)  v̂_x[k+1] = v̂_x[k] + c[k] sin θ̂[k] cos φ̂[k] Δt     (and v̂_y with −c sin φ̂)

An offboard update (the EKF's velocity and attitude, 10 Hz in the thesis, [P4] §5.1) is valid ``N`` steps in the
past (its age, [P4] §4.1). On arrival at step k (4.21)–(4.22) replace the state by the update propagated
over the stored last N steps l = k−N … k−1 (N terms, exact for the Euler model [D], [P4] §4.1)::

    θ̂[k] = θ̄ + Σ q̂[l] Δt,     v̂_x[k] = v̄_x + Σ c[l] sin θ'[l] cos φ'[l] Δt

with θ'[l] the angle history re-propagated from θ̄ (``replay="repropagate"``, default [D]) or the stored θ̂[l]
(the literal (4.22), ``replay="stored"``). Without updates (positioning or data channel lost) only
(4.17)–(4.20) run.

P4 has no aerodynamic drag ([P4] §4.1); on a vehicle with rotor drag ([P6] (6.5): a = κ⊥ θ̇Σ v / m) the
drag-free (4.20) over-predicts the speed while braking and the vehicle over-brakes (measured on the P6 vehicle:
it ends at about −0.23 v0). With ``params.drag_1_s`` = k_g > 0 [D] (4.20) and (4.22) gain the term::

    v̂_x[k+1] = v̂_x[k] + (c[k] sin θ̂ cos φ̂ − k(c[k]) v̂_x[k]) Δt,   k(c) = k_g sqrt(c / g)

(θ̇Σ ∝ sqrt(c) for equal rotors: the drag rate follows the collective.) ``drag_1_s = 0`` is the thesis.

Runtime: call :meth:`LateralEstimator.propagate` once per failsafe tick (250–800 Hz, ``params.dt_s``) with
the raw gyro sample (the bias estimate is subtracted inside), the model angular acceleration
(:func:`rate_loop_accel` of the commanded rates, or :func:`moment_accel_from_forces` of the commanded motor
forces) and the collective acceleration c (commanded in an emergency state, the measured specific force along
z_B otherwise); call :meth:`LateralEstimator.apply_update` when an EKF estimate arrives (10 Hz), with its age
in ticks.

References
----------
[P4] (4.11)–(4.22); [P4] §4.1, [P4] §5.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.params import LateralEstimatorParams

__all__ = [
    "GyroBiasCalibrator",
    "LateralEstimate",
    "LateralEstimator",
    "OffboardUpdate",
    "euler_zyx_from_matrix",
    "moment_accel_from_forces",
    "rate_loop_accel",
    "steady_rate_error",
]


def euler_zyx_from_matrix(R_WB: NDArray[np.float64]) -> tuple[float, float, float]:
    """(φ, θ, ψ) with R_WB = R3(ψ) R2(θ) R1(φ) ((4.8)–(4.10)), rad."""
    r = np.asarray(R_WB, dtype=float)
    theta = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    phi = math.atan2(float(r[2, 1]), float(r[2, 2]))
    psi = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return phi, theta, psi


@dataclass(frozen=True, slots=True)
class OffboardUpdate:
    """One offboard (EKF) estimate, in the yawed frame Y (x along the heading, z up).

    Attributes
    ----------
    velocity_x_m_s, velocity_y_m_s : float — v̄_x, v̄_y, yawed frame.
    pitch_rad, roll_rad, yaw_rad : float — θ̄, φ̄, ψ̄ (ZYX Euler of R_WB).
    height_m : float — height above the floor (needed for the crash-landing duration, [P4] §4.1).
    """

    velocity_x_m_s: float
    velocity_y_m_s: float
    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    height_m: float

    @classmethod
    def from_world(
        cls, velocity_W_m_s: NDArray[np.float64], R_WB: NDArray[np.float64], height_m: float
    ) -> OffboardUpdate:
        """From an ENU velocity and attitude R_WB: v^Y = R3(ψ)ᵀ v^W ((4.12))."""
        phi, theta, psi = euler_zyx_from_matrix(R_WB)
        c, s = math.cos(psi), math.sin(psi)
        v = np.asarray(velocity_W_m_s, dtype=float)
        return cls(
            velocity_x_m_s=c * float(v[0]) + s * float(v[1]),
            velocity_y_m_s=-s * float(v[0]) + c * float(v[1]),
            pitch_rad=theta,
            roll_rad=phi,
            yaw_rad=psi,
            height_m=float(height_m),
        )


class LateralEstimate(NamedTuple):
    """The onboard estimate (yawed frame). Angles and rates in rad, rad/s; velocities m/s; height m.

    Immutable; a named tuple rather than a frozen dataclass because the estimator builds one per step (500 Hz)
    and a frozen dataclass sets every field through ``object.__setattr__`` (several times the cost)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    velocity_x_m_s: float
    velocity_y_m_s: float
    height_m: float
    steps_since_update: int

    @property
    def speed_m_s(self) -> float:
        """Horizontal speed ‖(v̂_x, v̂_y)‖, m/s (the entry gate's "speed" [D])."""
        return math.hypot(self.velocity_x_m_s, self.velocity_y_m_s)


def rate_loop_accel(
    rate_cmd_rad_s: NDArray[np.float64], rate_est_rad_s: NDArray[np.float64], k_q_1_s: float
) -> NDArray[np.float64]:
    """Model angular acceleration from the rate loop (4.26), q̇ = k_q (q_c − q), for (p, q), rad/s².

    Use this in (4.17) when the flight controller closes the rate loop (we command SET_ATTITUDE_TARGET rates).
    """
    return k_q_1_s * (np.asarray(rate_cmd_rad_s, dtype=float) - np.asarray(rate_est_rad_s, dtype=float))


def steady_rate_error(
    gyro_bias_rad_s: float, params: LateralEstimatorParams, k_q_1_s: float | None = None
) -> float:
    """Steady rate-estimate error e = q̂ − q for a constant gyro bias b when the model is exact except for b.

    With the model prediction from commanded moments (4.17) the prediction does not depend on q̂, and ``e[k+1]
    = λ e[k] + (1 − λ) b`` settles at e = b: the full bias drives (4.28)/(4.29). With the rate-loop model
    (:func:`rate_loop_accel`, ``k_q_1_s`` given) the prediction uses q̂ itself, ``e[k+1] = λ(1 − Δt k_q) e[k]
    + (1 − λ) b``, and only ``(1 − λ) b / (1 − λ(1 − Δt k_q))`` remains (0.47 b for λ = 0.9, k_q = 100 s⁻¹,
    800 Hz).
    """
    lam = params.filter_lambda
    if k_q_1_s is None:
        return gyro_bias_rad_s
    return (1.0 - lam) * gyro_bias_rad_s / (1.0 - lam * (1.0 - params.dt_s * k_q_1_s))


def moment_accel_from_forces(
    forces_N: NDArray[np.float64], params: LateralEstimatorParams
) -> NDArray[np.float64]:
    """(ṗ, q̇) from commanded forces of the "+" quadrocopter via (4.4): M_x = l(f2 − f4), M_y = l(f3 − f1).

    (4.17) is printed with the roll moment for q (erratum, [P4] §4.1); this uses M_y/I_yy for q.
    """
    f = np.asarray(forces_N, dtype=float)
    arm = params.arm_length_m
    return np.array(
        [arm * (f[1] - f[3]) / params.inertia_xx_kg_m2, arm * (f[2] - f[0]) / params.inertia_yy_kg_m2]
    )


class GyroBiasCalibrator:
    """Mean of the gyro over a stationary window (first 2 s after power-on, refined in hover; [P4] §5.2)."""

    def __init__(self) -> None:
        self._sum = np.zeros(3)
        self._count = 0

    def add(self, gyro_rad_s: NDArray[np.float64]) -> None:
        self._sum += np.asarray(gyro_rad_s, dtype=float)
        self._count += 1

    @property
    def samples(self) -> int:
        return self._count

    @property
    def bias_rad_s(self) -> NDArray[np.float64]:
        """The bias estimate q̂_0 (p, q, r), rad/s; zeros before any sample."""
        return self._sum / self._count if self._count else np.zeros(3)


# History columns: p̂, q̂, φ̂, θ̂, c
_P, _Q, _PHI, _THETA, _C = range(5)


class LateralEstimator:
    """[P4] §4.1 estimator for both lateral axes (deterministic; no clock: one call = one step of ``dt_s``).

    Parameters
    ----------
    params : LateralEstimatorParams
    bias_rad_s : ndarray, shape (3,), optional — gyro bias estimate q̂_0 (p, q, r), rad/s.
    """

    def __init__(self, params: LateralEstimatorParams, bias_rad_s: NDArray[np.float64] | None = None) -> None:
        self.params = params
        self.bias_rad_s = np.zeros(3) if bias_rad_s is None else np.asarray(bias_rad_s, dtype=float).copy()
        self._rate = np.zeros(2)  # p̂, q̂
        self._angle = np.zeros(2)  # φ̂, θ̂
        self._vel = np.zeros(2)  # v̂_x, v̂_y
        self._yaw = 0.0
        self._height = 0.0
        self._steps_since_update = 0
        size = max(params.delay_steps, 1)
        self._hist = np.zeros((size, 5))
        self._head = 0  # next slot to write
        self._filled = 0
        self._est: LateralEstimate | None = None  # the cached estimate (None: rebuilt at the next read)

    # -- state -----------------------------------------------------------------------------------------------
    @property
    def estimate(self) -> LateralEstimate:
        """The current estimate (built once per state change: the runtime reads it several times a tick)."""
        est = self._est
        if est is not None:
            return est
        est = self._est = LateralEstimate(
            roll_rad=float(self._angle[0]),
            pitch_rad=float(self._angle[1]),
            yaw_rad=self._yaw,
            roll_rate_rad_s=float(self._rate[0]),
            pitch_rate_rad_s=float(self._rate[1]),
            velocity_x_m_s=float(self._vel[0]),
            velocity_y_m_s=float(self._vel[1]),
            height_m=self._height,
            steps_since_update=self._steps_since_update,
        )
        return est

    def set_bias(self, bias_rad_s: NDArray[np.float64]) -> None:
        """Replace the gyro bias estimate q̂_0 (e.g. from :class:`GyroBiasCalibrator` or the EKF), rad/s."""
        self.bias_rad_s = np.asarray(bias_rad_s, dtype=float).copy()

    def reset(self, update: OffboardUpdate, rates_rad_s: NDArray[np.float64] | None = None) -> None:
        """Set the state to ``update`` (no delay compensation) and clear the history."""
        self._angle[:] = (update.roll_rad, update.pitch_rad)
        self._vel[:] = (update.velocity_x_m_s, update.velocity_y_m_s)
        self._yaw, self._height = update.yaw_rad, update.height_m
        self._rate[:] = (0.0, 0.0) if rates_rad_s is None else np.asarray(rates_rad_s, dtype=float)[:2]
        self._filled = 0
        self._head = 0
        self._steps_since_update = 0
        self._est = None

    # -- (4.17)-(4.20)
    # -------------------------------------------------------------------------------------------
    def propagate(
        self,
        gyro_rad_s: NDArray[np.float64],
        model_accel_rad_s2: NDArray[np.float64],
        collective_m_s2: float,
    ) -> LateralEstimate:
        """One step k → k+1.

        Parameters
        ----------
        gyro_rad_s : ndarray, shape (3,) — q̌[k], raw gyro (p, q, r), body FLU, rad/s.
        model_accel_rad_s2 : ndarray, shape (2,) — (ṗ, q̇) predicted by the model for step k, rad/s².
        collective_m_s2 : float — c[k], mass-normalised collective thrust, m/s².
        """
        p = self.params
        dt, lam = p.dt_s, p.filter_lambda
        # the 2-vectors as floats (the same IEEE operations as the array expressions, element by element, without
        # numpy's per-call cost at 500 Hz)
        rate, angle, vel = self._rate, self._angle, self._vel
        r0, r1 = rate.tolist()
        phi, theta = angle.tolist()
        # store step k for the delay compensation (4.21)-(4.22)
        hist, head = self._hist, self._head
        hist[head] = (r0, r1, phi, theta, collective_m_s2)  # the columns _P, _Q, _PHI, _THETA, _C
        if p.delay_steps > 0:
            size = hist.shape[0]
            head += 1
            self._head = head if head < size else 0
            if self._filled < size:
                self._filled += 1
        g0, g1, g2 = map(float, gyro_rad_s)
        m0, m1 = map(float, model_accel_rad_s2)
        b0, b1, b2 = self.bias_rad_s.tolist()
        # (4.19): Euler integration with the rate of step k
        a0 = angle[0] = phi + r0 * dt
        a1 = angle[1] = theta + r1 * dt
        # (4.20) with the (4.16) coupling: v̇_x = c sinθ cosφ, v̇_y = −c sinφ, and the drag term [D]
        kd = self._drag_rate(collective_m_s2)
        vx, vy = vel.tolist()
        v0 = vel[0] = vx + (collective_m_s2 * math.sin(theta) * math.cos(phi) - kd * vx) * dt
        v1 = vel[1] = vy + (-collective_m_s2 * math.sin(phi) - kd * vy) * dt
        # (4.17)-(4.18)
        p0 = rate[0] = lam * (r0 + dt * m0) + (1.0 - lam) * (g0 - b0)
        p1 = rate[1] = lam * (r1 + dt * m1) + (1.0 - lam) * (g1 - b1)
        self._yaw += (g2 - b2) * dt
        self._steps_since_update += 1
        # the floats just stored (float64 both: the same numbers), in the field order of LateralEstimate
        est = self._est = LateralEstimate(float(a0), float(a1), self._yaw, float(p0), float(p1), float(v0), float(v1),
                                          self._height, self._steps_since_update)
        return est

    def _drag_rate(self, collective_m_s2: float) -> float:
        """k(c) = drag_1_s sqrt(c / g), 1/s (0 without drag or for c ≤ 0)."""
        k = self.params.drag_1_s
        if k == 0.0 or collective_m_s2 <= 0.0:
            return 0.0
        return k * math.sqrt(collective_m_s2 / self.params.gravity_m_s2)

    # -- (4.21)-(4.22)
    # -------------------------------------------------------------------------------------------
    def apply_update(self, update: OffboardUpdate, age_steps: int | None = None) -> LateralEstimate:
        """Correct with an offboard estimate ``age_steps`` steps old (default ``params.delay_steps``)."""
        p = self.params
        n = p.delay_steps if age_steps is None else int(age_steps)
        if n < 0:
            raise ValueError(f"age_steps must be >= 0, got {n}")
        n = min(n, self._filled)
        size = self._hist.shape[0]
        idx = [(self._head - n + j) % size for j in range(n)]  # oldest first: l = k−N … k−1
        hist = self._hist[idx].tolist() if n else []
        dt = p.dt_s
        repropagate = p.replay == "repropagate"
        # on floats (float64 as the arrays: the same operations element by element, without numpy per row)
        a0, a1 = float(update.roll_rad), float(update.pitch_rad)
        v0, v1 = float(update.velocity_x_m_s), float(update.velocity_y_m_s)
        for rp, rq, rphi, rtheta, c in hist:  # the columns _P, _Q, _PHI, _THETA, _C
            if repropagate:
                phi, theta = a0, a1
            else:  # the literal (4.22): the stored angle estimates
                phi, theta = rphi, rtheta
            kd = self._drag_rate(c)
            vx, vy = v0, v1
            v0 = vx + (c * math.sin(theta) * math.cos(phi) - kd * vx) * dt  # (4.22), with the drag term
            v1 = vy + (-c * math.sin(phi) - kd * vy) * dt
            a0 += rp * dt  # (4.21)
            a1 += rq * dt
        self._angle, self._vel = np.array([a0, a1]), np.array([v0, v1])
        self._yaw, self._height = update.yaw_rad, update.height_m
        self._steps_since_update = n
        self._est = None
        return self.estimate
