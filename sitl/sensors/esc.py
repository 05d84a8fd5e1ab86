"""ESC telemetry: measured motor speed and current per motor (pure core).

Speeds are magnitudes of the body-relative motor speed |Ω_i| (what an ESC's commutation counter sees), with
optional Gaussian noise and quantisation to whole rpm; currents come from the rotor model
(``Quadrotor.motor_currents_A``). The estimator's accelerometer update uses these speeds ([P6] L10646–L10663: "a
measurement returned by the electronic speed controller").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.sensors.noise import GaussianBlock

__all__ = ["EscParams", "EscSample", "EscTelemetry", "RAD_S_PER_RPM"]

RAD_S_PER_RPM = 2.0 * math.pi / 60.0


@dataclass(frozen=True, slots=True)
class EscParams:
    rate_hz: float = 1000.0
    speed_noise_rpm: float = 0.0
    quantise_rpm: bool = True

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"esc rate_hz must be > 0, got {self.rate_hz}")
        if self.speed_noise_rpm < 0:
            raise ValueError("esc speed_noise_rpm must be >= 0")


@dataclass(frozen=True, slots=True)
class EscSample:
    t_us: int
    omega_rad_s: tuple[float, ...]  # measured |Ω_i|
    current_A: tuple[float, ...]
    cmd_rad_s: tuple[float, ...]  # commanded |Ω_i|

    @property
    def rpm(self) -> tuple[int, ...]:
        return tuple(int(round(w / RAD_S_PER_RPM)) for w in self.omega_rad_s)


class EscTelemetry:
    def __init__(self, params: EscParams, n_rotors: int, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = GaussianBlock(rng, n_rotors)

    def sample(self, t_us: int, speeds_rad_s: list[float], currents_A: list[float],
               cmd_rad_s: list[float]) -> EscSample:
        p = self.params
        if p.speed_noise_rpm > 0.0:
            n = self._noise.next()
            rpm = [w / RAD_S_PER_RPM + p.speed_noise_rpm * e if w > 0.0 else 0.0
                   for w, e in zip(speeds_rad_s, n, strict=True)]
        else:
            rpm = [w / RAD_S_PER_RPM for w in speeds_rad_s]
        if p.quantise_rpm:
            out = [max(0.0, float(round(r))) * RAD_S_PER_RPM for r in rpm]
        else:
            out = [max(0.0, r) * RAD_S_PER_RPM for r in rpm]
        return EscSample(t_us, tuple(out), tuple(currents_A), tuple(cmd_rad_s))
