"""ESC telemetry: measured motor speed and current per motor (pure core).

Speeds are magnitudes of the body-relative motor speed |Ω_i| in rad/s (what an ESC's commutation counter sees),
with optional Gaussian noise and quantisation to the ESC's resolution (default: whole rpm, the unit ESCs count
in; the speed stays in rad/s — MAVLink's ESC_STATUS.rpm is produced once, at encode). The true currents come from
the rotor model (``Quadrotor.motor_currents_A``: |τ_i|/k_t + idle; the idle current alone for a motor turning
without its propeller); the ESC reports them with Gaussian noise (default σ 0.2 A, about 8 % of the P6
Hummingbird's 2.7 A hover current: an ESC's shunt/hall current sense is coarse, and its PWM ripple aliases into
the telemetry sample) quantised to 10 mA (the unit of common ESC telemetry), never below zero. The current noise
comes from its own seeded stream, so enabling it leaves every other sensor's draws unchanged. The estimator's
accelerometer update uses the speeds ([P6] Section 6.2: "a measurement returned by the electronic speed
controller"); the companion's propeller-loss detector the currents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl import _kernels as _k
from sitl._kernels import K
from sitl.sensors.noise import GaussianBlock
from uwbproto.mavlink import RAD_S_PER_RPM  # 1 rpm in rad/s: the default ESC speed resolution

__all__ = ["EscParams", "EscSample", "EscTelemetry"]

_floor = math.floor


@dataclass(frozen=True, slots=True)
class EscParams:
    """ESC telemetry model: sample rate, speed noise (1σ, rad/s) and speed resolution (rad/s; 0 = none), current
    noise (1σ, A) and current resolution (A; 0 = none)."""

    rate_hz: float = 1000.0
    speed_noise_rad_s: float = 0.0
    speed_resolution_rad_s: float = RAD_S_PER_RPM
    current_noise_A: float = 0.2
    current_resolution_A: float = 0.01

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"esc rate_hz must be > 0, got {self.rate_hz}")
        if not self.speed_noise_rad_s >= 0:
            raise ValueError("esc speed_noise_rad_s must be >= 0")
        if not self.speed_resolution_rad_s >= 0:
            raise ValueError("esc speed_resolution_rad_s must be >= 0")
        if not (self.current_noise_A >= 0 and math.isfinite(self.current_noise_A)):
            raise ValueError(f"esc current_noise_A must be finite and >= 0, got {self.current_noise_A}")
        if not (self.current_resolution_A >= 0 and math.isfinite(self.current_resolution_A)):
            raise ValueError(f"esc current_resolution_A must be finite and >= 0, got {self.current_resolution_A}")


class EscSample(NamedTuple):
    """One ESC telemetry sample (immutable; a named tuple, cheap to build at 1 kHz)."""

    t_us: int
    omega_rad_s: tuple[float, ...]  # measured |Ω_i|
    current_A: tuple[float, ...]  # measured current per motor, A (the model's, with the ESC's noise and resolution)
    cmd_rad_s: tuple[float, ...]  # commanded |Ω_i|


class EscTelemetry:
    """The ESCs' telemetry; :meth:`sample` at its rate. The arithmetic is the compiled kernel ``esc_apply`` of
    ``sitl/_kernels.py`` (``SimVehicle`` runs it inside its per-step kernel with this model's noise block)."""

    def __init__(self, params: EscParams, n_rotors: int, rng: np.random.Generator,
                 rng_current: np.random.Generator | None = None) -> None:
        _k.ensure_compiled()
        self.params = params
        self._noise = GaussianBlock(rng, n_rotors)
        self._sn = float(params.speed_noise_rad_s)
        self._res = float(params.speed_resolution_rad_s)
        #: the kernel's constants: speed noise σ, resolution
        self.kpar = np.array([self._sn, self._res])
        self.noisy = self._sn > 0.0
        self._out = np.zeros(n_rotors)
        self._cn = float(params.current_noise_A)
        self._cres = float(params.current_resolution_A)
        self._cinv = 1.0 / self._cres if self._cres > 0.0 else 0.0
        self._zeros = [0.0] * n_rotors
        # the current noise: its own stream (the speeds' draws stay those of a model without it)
        self._cnoise = GaussianBlock(rng_current if rng_current is not None else np.random.default_rng(0), n_rotors,
                                     scale=(self._cn,) * n_rotors) if self._cn > 0.0 else None

    def measure_currents(self, currents_A: list[float] | tuple[float, ...]) -> tuple[float, ...]:
        """The currents the ESCs report for the model's ``currents_A``: plus the noise, quantised (to the nearest
        step), at least 0 A (a non-finite model current is reported as given). Called per ESC sample (1 kHz):
        plain float arithmetic, one loop."""
        noise = self._cnoise.next() if self._cnoise is not None else self._zeros
        res, inv = self._cres, self._cinv
        out = []
        for c, e in zip(currents_A, noise, strict=False):
            x = c + e
            if x <= 0.0:
                x = 0.0
            elif res > 0.0 and x < 1e6:  # finite: quantised to the telemetry's unit
                x = _floor(x * inv + 0.5) * res
            out.append(x)
        return tuple(out)

    def take_noise(self) -> int:
        """The noise row of the next sample (0 when noise-free: nothing is drawn)."""
        return self._noise.take() if self.noisy else 0

    def sample(self, t_us: int, speeds_rad_s: list[float], currents_A: list[float],
               cmd_rad_s: list[float]) -> EscSample:
        """One telemetry sample. ``speeds_rad_s``: the motors' true speeds Ω_i, signed or magnitudes (the ESC
        measures |Ω_i|); ``currents_A`` the model's currents (measured by :meth:`measure_currents`), ``cmd_rad_s`` as
        given."""
        speeds = np.asarray(speeds_rad_s, dtype=float)
        if speeds.shape != self._out.shape:
            raise ValueError(f"expected {self._out.shape[0]} motor speeds, got {speeds.shape}")
        out = self._out
        K.esc_apply(speeds, out, self._sn, self._res, self._noise.arr, self.take_noise(), 1 if self.noisy else 0)
        return EscSample(t_us, tuple(out.tolist()), self.measure_currents(currents_A), tuple(cmd_rad_s))
