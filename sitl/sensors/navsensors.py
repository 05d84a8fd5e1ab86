"""GPS, magnetometer and barometer models for plain PX4-style SITL use (pure core).

The thesis vehicle flew without them (indoors, UWB); PX4 and its clients expect them (MAVSDK's ``health_all_ok``
needs the magnetometer and a global position). In UWB scenarios the GPS is off and the vehicle navigates on the
companion's ODOMETRY (external vision); the magnetometer still provides a heading until external-vision yaw arrives.

- GPS: position and velocity of the antenna (at the centre of mass), world ENU, white noise, fixed rate.
- Magnetometer: the Earth field (declination 0, inclination ``inclination_rad``) rotated into the body, plus noise;
  only its heading is used by the on-board estimator.
- Barometer: altitude above the origin with white noise and a slowly drifting offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.sensors.noise import GaussianBlock

__all__ = ["Barometer", "BaroParams", "Gps", "GpsParams", "GpsSample", "Magnetometer", "MagParams"]


@dataclass(frozen=True, slots=True)
class GpsParams:
    enabled: bool = True
    rate_hz: float = 10.0
    horizontal_noise_m: float = 0.1
    vertical_noise_m: float = 0.15
    velocity_noise_m_s: float = 0.05
    satellites: int = 12


@dataclass(frozen=True, slots=True)
class GpsSample:
    t_us: int
    position_m: tuple[float, float, float]  # world ENU relative to the origin
    velocity_m_s: tuple[float, float, float]
    eph_m: float
    epv_m: float
    satellites: int


class Gps:
    def __init__(self, params: GpsParams, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = GaussianBlock(rng, 6, block=1024)
        self.off = not params.enabled

    def sample(self, t_us: int, position_m, velocity_m_s) -> GpsSample | None:  # noqa: ANN001 - float triples
        n = self._noise.next()
        if self.off:
            return None
        p = self.params
        h, v, s = p.horizontal_noise_m, p.vertical_noise_m, p.velocity_noise_m_s
        pos = (position_m[0] + h * n[0], position_m[1] + h * n[1], position_m[2] + v * n[2])
        vel = (velocity_m_s[0] + s * n[3], velocity_m_s[1] + s * n[4], velocity_m_s[2] + s * n[5])
        return GpsSample(t_us, pos, vel, max(h, 0.05), max(v, 0.05), p.satellites)


@dataclass(frozen=True, slots=True)
class MagParams:
    enabled: bool = True
    field_gauss: float = 0.5
    inclination_rad: float = math.radians(63.0)  # Zurich, where PX4 SITL's default home is
    noise_gauss: float = 0.005


class Magnetometer:
    """Body-frame magnetic field; the world field points north (+y ENU) and down by the inclination."""

    def __init__(self, params: MagParams, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = GaussianBlock(rng, 3, block=1024)
        b, inc = params.field_gauss, params.inclination_rad
        self._field_w = (0.0, b * math.cos(inc), -b * math.sin(inc))
        self.off = not params.enabled

    def sample(self, r_wb: np.ndarray) -> tuple[float, float, float] | None:
        """The body field for the attitude ``r_wb`` (body → world; a 3×3 array or three rows of floats)."""
        n = self._noise.next()
        if self.off:
            return None
        fx, fy, fz = self._field_w
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r_wb
        # Rᵀ f in plain floats (this runs at 50 Hz inside the 1 kHz vehicle step)
        bx = float(r00 * fx + r10 * fy + r20 * fz)
        by = float(r01 * fx + r11 * fy + r21 * fz)
        bz = float(r02 * fx + r12 * fy + r22 * fz)
        s = self.params.noise_gauss
        return (bx + s * n[0], by + s * n[1], bz + s * n[2])

    @staticmethod
    def heading_from(field_body: tuple[float, float, float], r_wb_tilt: np.ndarray) -> float:
        """Yaw (ENU, from east towards north) from a body field and the attitude's tilt part."""
        f = np.asarray(r_wb_tilt) @ np.array(field_body)  # field in a level, yaw-free frame
        # the horizontal field points north: north is at angle atan2(f_y, f_x) in the yaw-free frame,
        # so the body's x axis (yaw ψ) sees north at +π/2 − ψ.
        return math.pi / 2 - math.atan2(f[1], f[0])


@dataclass(frozen=True, slots=True)
class BaroParams:
    enabled: bool = True
    noise_m: float = 0.05
    drift_m_sqrt_s: float = 0.002


class Barometer:
    def __init__(self, params: BaroParams, rng: np.random.Generator) -> None:
        self.params = params
        self._noise = GaussianBlock(rng, 2, block=1024)
        self._offset = 0.0
        self._last_us: int | None = None
        self.off = not params.enabled

    def sample(self, t_us: int, altitude_m: float) -> float | None:
        n = self._noise.next()
        if self._last_us is not None:
            self._offset += self.params.drift_m_sqrt_s * math.sqrt((t_us - self._last_us) * 1e-6) * n[1]
        self._last_us = t_us
        if self.off:
            return None
        return altitude_m + self._offset + self.params.noise_m * n[0]
