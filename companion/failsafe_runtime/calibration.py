"""[P4] §5.2 calibration in the runtime: per-propeller thrust factors from stationary hover ((4.31)).

"In stationary hover the thrust vector points exactly against gravity": the commanded per-motor forces f_i^c,
averaged over a stationary window, give the factors γ_i with f_i = γ_i f_i^c from zero moments and total
thrust m g (`companion.failsafe.calibrate_thrust_factors`, (4.31)). The thesis runs it "automatically whenever
the vehicle is in stationary hover" ([P4] §5.2); so does the failsafe, in normal flight, on PX4's actuator
outputs (SERVO_OUTPUT_RAW), whenever the estimate is still (speed and body rates small) for ``window_s``.

What it corrects here: PX4's rate loop on a noisy gyro makes the motor commands jitter, and the motors' lag
averages the *speed*, so the mean thrust falls short of the mean commanded thrust (f ∝ Ω², Jensen): in the
SITL with the P6 IMU noise PX4 hovers with Σ f^c ≈ 1.04 m g. The emergency controller's open-loop collective
(4.30) would otherwise sink the vehicle at ≈ 0.2 m/s² during its 2 s of emergency hover. The factors scale the
SET_ATTITUDE_TARGET collective (by their mean: PX4 spreads the collective evenly) and the commanded forces of
the (4.17) model; the relaxed hover's per-motor thrust bypasses PX4's rate loop and is not scaled.

Pure (time is an argument); factors are clipped to [0.8, 1.25] and the (4.31) solve must be well posed."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.failsafe import MulticopterParams, calibrate_thrust_factors

__all__ = ["HoverThrustCalibrator"]

GAMMA_RANGE = (0.8, 1.25)


class HoverThrustCalibrator:
    """Block averages of the commanded forces over stationary windows → γ_i of (4.31)."""

    def __init__(self, airframe: MulticopterParams, *, window_s: float = 2.0, max_speed_m_s: float = 0.25,
                 max_rate_rad_s: float = 0.3) -> None:
        self.airframe = airframe
        self.window_s = window_s
        self.max_speed_m_s = max_speed_m_s
        self.max_rate_rad_s = max_rate_rad_s
        self.gamma: NDArray[np.float64] = np.ones(airframe.n_rotors)
        self.windows = 0
        self._sum = np.zeros(airframe.n_rotors)
        self._n = 0
        self._since_s: float | None = None
        arm = max(math.hypot(r[0], r[1]) for r in airframe.rotor_positions_m)
        self._plus = airframe.n_rotors == 4 and all(
            abs(math.hypot(r[0], r[1]) - arm) < 1e-9 for r in airframe.rotor_positions_m)
        self._arm = arm

    @property
    def collective_factor(self) -> float:
        """Mean γ: the actual collective per commanded collective."""
        return float(np.mean(self.gamma))

    def add(self, now_s: float, forces_N: list[float], stationary: bool) -> bool:
        """One sample of commanded forces (N); True when a window completed and γ was updated."""
        if not stationary:
            self._sum[:] = 0.0
            self._n = 0
            self._since_s = None
            return False
        if self._since_s is None:
            self._since_s = now_s
        self._sum += forces_N
        self._n += 1
        if now_s - self._since_s < self.window_s:
            return False
        f = self._sum / self._n
        self._sum[:] = 0.0
        self._n = 0
        self._since_s = None
        af = self.airframe
        if self._plus:
            g = calibrate_thrust_factors(f, self._arm, af.torque_to_thrust_m, af.mass_kg, af.gravity_m_s2)
        else:  # the collective part of (4.31) only
            g = np.full(af.n_rotors, af.mass_kg * af.gravity_m_s2 / float(np.sum(f)))
        if not np.all(np.isfinite(g)) or np.any(g < GAMMA_RANGE[0]) or np.any(g > GAMMA_RANGE[1]):
            return False
        self.gamma = np.asarray(g, dtype=float)
        self.windows += 1
        return True

    @staticmethod
    def is_stationary(speed_m_s: float, rate_rad_s: float, max_speed_m_s: float,
                      max_rate_rad_s: float) -> bool:
        return speed_m_s < max_speed_m_s and rate_rad_s < max_rate_rad_s
