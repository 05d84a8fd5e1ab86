"""The vehicle's motor commands in normal flight: PX4's motor outputs as per-motor thrust and commanded speed.

The propeller-loss detector compares the IMU with what the **commanded** motor speeds should produce, and the
[P4] lateral estimator predicts the body rates from the commanded motor forces ((4.17)). While PX4 flies the
vehicle (normal control, and the [P4] emergency controller, whose body-rate commands PX4's rate loop turns
into motor outputs) the commands are PX4's actuator outputs. PX4 streams them as SERVO_OUTPUT_RAW (PWM µs per
output; the emulated PX4 as ``1000 + 1000 u`` with u the allocator's normalised thrust 0…1, 900 when
disarmed) — ACTUATOR_OUTPUT_STATUS is not streamed by the SITL.

SERVO_OUTPUT_RAW is decoded at the MAVLink boundary, by `companion.link.taps.ActuatorTap`, which the failsafe task
installs on the link; the runtime requests the stream at the failsafe's rate (``stream_rates_hz``) so that the
link's flood limit and rate verification know it. This module holds the motor model on top of it.

Motor model (PX4 with THR_MDL_FAC = 0, as the SITL): thrust ``f_i = max(f_min, u_i f_max)`` N; the commanded
body-relative speed (signed, σ_i Ω > 0 in the intended direction) ``Ω_i = σ_i sqrt(f_i/κ_f) − r`` (the
air-relative speed ``s = Ω + r`` produces the thrust, Mueller, PhD thesis, ETH Zurich 2018, [P3] Sec. 3.2).
"""

from __future__ import annotations

import math

from companion.failsafe import MulticopterParams
from companion.link.taps import ActuatorOutputs, ActuatorTap

__all__ = ["ActuatorOutputs", "ActuatorTap", "MotorModel"]


class MotorModel:
    """Normalised output ↔ thrust ↔ commanded speed for one airframe (module docstring)."""

    def __init__(self, airframe: MulticopterParams) -> None:
        self.n = airframe.n_rotors
        self.f_min = airframe.thrust_min_N
        self.f_max = airframe.thrust_max_N
        self.kappa_f = airframe.kappa_f_N_s2
        self.spin = tuple(float(s) for s in airframe.rotor_spin)

    def thrust_N(self, u: tuple[float, ...]) -> list[float]:
        """Per-motor thrust f_i = max(f_min, u_i f_max), N, with u_i clipped to 0…1 (0 for a NaN output).

        The clips as conditional expressions: ``max(a, b)`` is ``b if b > a else a`` and ``min(a, b)`` is ``b if
        b < a else a`` (the same values, NaN excluded first; without three built-in calls per motor)."""
        fmin, fmax = self.f_min, self.f_max
        out = []
        for x in u[: self.n]:
            if x != x:
                out.append(0.0)
                continue
            y = x if x > 0.0 else 0.0        # max(0.0, x)
            y = (y if y < 1.0 else 1.0) * fmax  # min(1.0, ·) f_max
            out.append(y if y > fmin else fmin)  # max(f_min, ·)
        return out

    def thrust_and_speed_N(self, u: tuple[float, ...]) -> tuple[list[float], list[float]]:
        """(`thrust_N` (u), `speed_rad_s` of it at r = 0): what the failsafe derives from each actuator sample."""
        f = self.thrust_N(u)
        return f, self.speed_rad_s(f, 0.0)

    def speed_rad_s(self, thrust_N: list[float], yaw_rate_rad_s: float) -> list[float]:
        """Commanded body-relative speeds, signed: σ_i sqrt(f_i/κ_f) − r (rad/s); 0 for a motor at 0 N."""
        k = self.kappa_f
        return [(sg * math.sqrt(f / k) - yaw_rate_rad_s) if f > 0.0 else 0.0
                for f, sg in zip(thrust_N, self.spin, strict=False)]
