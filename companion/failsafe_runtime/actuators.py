"""The vehicle's motor commands in normal flight: SERVO_OUTPUT_RAW decoded into per-motor thrust and speed.

The propeller-loss detector compares the IMU with what the **commanded** motor speeds should produce, and the
[P4] lateral estimator predicts the body rates from the commanded motor forces ((4.17)). While PX4 flies the
vehicle (normal control, and the [P4] emergency controller, whose body-rate commands PX4's rate loop turns
into motor outputs) the commands are PX4's actuator outputs. PX4 streams them as SERVO_OUTPUT_RAW (PWM µs per
output; the emulated PX4 as ``1000 + 1000 u`` with u the allocator's normalised thrust 0…1, 900 when
disarmed) — ACTUATOR_OUTPUT_STATUS is not streamed by the SITL.

`companion.link` decodes only what the estimator consumes, so this module registers one extra decoder on the
link's sans-I/O core (``VehicleLinkCore.set_decoder``), as the runtime's ground-truth tap does
(`companion.runtime.truth`). The runtime
requests the stream at the failsafe's rate (``Companion.link`` config, ``stream_rates_hz``) so that the link's
flood limit and rate verification know it.

Motor model (PX4 with THR_MDL_FAC = 0, as the SITL): thrust ``f_i = max(f_min, u_i f_max)`` N; the commanded
body-relative speed (signed, σ_i Ω > 0 in the intended direction) ``Ω_i = σ_i sqrt(f_i/κ_f) − r`` (the
air-relative speed ``s = Ω + r`` produces the thrust, Mueller, PhD thesis, ETH Zurich 2018, [P3] Sec. 3.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.failsafe import MulticopterParams
from uwbproto.framing import SPEC_BY_NAME, Frame

__all__ = ["ActuatorOutputs", "ActuatorTap", "MotorModel", "SERVO_OUTPUT_RAW"]

SERVO_OUTPUT_RAW = SPEC_BY_NAME["SERVO_OUTPUT_RAW"]


@dataclass(frozen=True, slots=True)
class ActuatorOutputs:
    """One SERVO_OUTPUT_RAW: ``u`` normalised motor outputs 0…1 (motor order), NaN when disarmed (PWM below
    the minimum); ``rx_us`` loop time of the decode, ``t_us`` the vehicle's 32-bit stamp unwrapped."""

    t_us: int
    rx_us: int
    u: tuple[float, ...]

    @property
    def armed(self) -> bool:
        return not any(math.isnan(x) for x in self.u)


class MotorModel:
    """Normalised output ↔ thrust ↔ commanded speed for one airframe (module docstring)."""

    def __init__(self, airframe: MulticopterParams) -> None:
        self.n = airframe.n_rotors
        self.f_min = airframe.thrust_min_N
        self.f_max = airframe.thrust_max_N
        self.kappa_f = airframe.kappa_f_N_s2
        self.spin = tuple(float(s) for s in airframe.rotor_spin)

    def thrust_N(self, u: tuple[float, ...]) -> list[float]:
        """Per-motor thrust f_i = max(f_min, u_i f_max), N (0 for a NaN output)."""
        fmin, fmax = self.f_min, self.f_max
        return [0.0 if x != x else max(fmin, min(1.0, max(0.0, x)) * fmax) for x in u[: self.n]]

    def speed_rad_s(self, thrust_N: list[float], yaw_rate_rad_s: float) -> list[float]:
        """Commanded body-relative speeds, signed: σ_i sqrt(f_i/κ_f) − r (rad/s); 0 for a motor at 0 N."""
        k = self.kappa_f
        return [(sg * math.sqrt(f / k) - yaw_rate_rad_s) if f > 0.0 else 0.0
                for f, sg in zip(thrust_N, self.spin, strict=False)]


class ActuatorTap:
    """Decodes SERVO_OUTPUT_RAW into `ActuatorOutputs` (``latest``); PWM → u with the configured range."""

    def __init__(self, pwm_min_us: int = 1000, pwm_max_us: int = 2000, n_motors: int = 4) -> None:
        self.pwm_min = pwm_min_us
        self.span = float(pwm_max_us - pwm_min_us)
        self.n = n_motors
        self.latest: ActuatorOutputs | None = None
        self.samples = 0
        self._link: object | None = None
        self._last_t32: int | None = None
        self._wraps = 0

    def install(self, link: object) -> None:
        """Register the decoder on ``link.core`` (a `companion.link.VehicleLink`); module docstring."""
        link.core.set_decoder(SERVO_OUTPUT_RAW.msgid, self._on_servo)  # type: ignore[attr-defined]
        self._link = link

    def _on_servo(self, f: Frame, now_us: int, out: list[object]) -> None:
        vals = SERVO_OUTPUT_RAW.struct.unpack(f.payload)
        t32, pwm = int(vals[0]), vals[1:9]
        if self._last_t32 is not None and t32 < self._last_t32 - (1 << 31):
            self._wraps += 1  # the 32-bit µs stamp wrapped (every 71.6 min)
        self._last_t32 = t32
        lo, span = self.pwm_min, self.span
        u = tuple((p - lo) / span if p >= lo else math.nan for p in pwm[: self.n])
        self.samples += 1
        self.latest = ActuatorOutputs(t32 + (self._wraps << 32), now_us, u)
