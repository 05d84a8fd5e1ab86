"""ESC telemetry: measured motor speed and current per motor (pure core).

Speeds are magnitudes of the body-relative motor speed |Ω_i| in rad/s (what an ESC's commutation counter sees),
with optional Gaussian noise and quantisation to the ESC's resolution (default: whole rpm, the unit ESCs count
in; the speed stays in rad/s — MAVLink's ESC_STATUS.rpm is produced once, at encode). Currents come from the
rotor model (``Quadrotor.motor_currents_A``). The estimator's accelerometer update uses these speeds ([P6]
Section 6.2: "a measurement returned by the electronic speed controller").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.sensors.noise import GaussianBlock
from uwbproto.mavlink import RAD_S_PER_RPM  # 1 rpm in rad/s: the default ESC speed resolution

__all__ = ["EscParams", "EscSample", "EscTelemetry"]


@dataclass(frozen=True, slots=True)
class EscParams:
    """ESC telemetry model: sample rate, speed noise (1σ, rad/s) and speed resolution (rad/s; 0 = none)."""

    rate_hz: float = 1000.0
    speed_noise_rad_s: float = 0.0
    speed_resolution_rad_s: float = RAD_S_PER_RPM

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"esc rate_hz must be > 0, got {self.rate_hz}")
        if not self.speed_noise_rad_s >= 0:
            raise ValueError("esc speed_noise_rad_s must be >= 0")
        if not self.speed_resolution_rad_s >= 0:
            raise ValueError("esc speed_resolution_rad_s must be >= 0")


@dataclass(frozen=True, slots=True)
class EscSample:
    t_us: int
    omega_rad_s: tuple[float, ...]  # measured |Ω_i|
    current_A: tuple[float, ...]
    cmd_rad_s: tuple[float, ...]  # commanded |Ω_i|


class EscTelemetry:
    def __init__(self, params: EscParams, n_rotors: int, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = GaussianBlock(rng, n_rotors)
        self._sn = float(params.speed_noise_rad_s)
        self._res = float(params.speed_resolution_rad_s)

    def sample(self, t_us: int, speeds_rad_s: list[float], currents_A: list[float],
               cmd_rad_s: list[float]) -> EscSample:
        """One telemetry sample. ``speeds_rad_s``: the motors' true speeds Ω_i, signed or magnitudes (the ESC
        measures |Ω_i|); ``currents_A`` and ``cmd_rad_s`` are reported as given."""
        sn, res = self._sn, self._res
        if sn > 0.0:
            n = self._noise.next()
            speeds = [a + sn * e if (a := abs(w)) > 0.0 else 0.0 for w, e in zip(speeds_rad_s, n, strict=True)]
        else:
            speeds = speeds_rad_s
        if res > 0.0:
            out = [x if (x := round(abs(w) / res) * res) > 0.0 else 0.0 for w in speeds]
        else:
            out = [a if (a := abs(w)) > 0.0 else 0.0 for w in speeds]
        return EscSample(t_us, tuple(out), tuple(currents_A), tuple(cmd_rad_s))
