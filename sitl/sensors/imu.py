"""Accelerometer + rate gyro at the centre of mass (pure core).

Outputs, body FLU: ``gyro = (1 + s_g) ⊙ ω + b_g + η_g`` and ``accel = (1 + s_a) ⊙ f + b_a + η_a`` with ``f`` the
specific force ``R_WBᵀ(a − g)`` ([P6] (6.8)/(6.9) plus optional biases ``b``, scale errors ``s`` and saturation).
The default noise variances are [P6]'s per-sample values at 1 kHz, (6.24)/(6.25)::

    Var(η_gyro) = diag(0.01, 0.01, 0.25) rad²/s²,   Var(η_acc) = diag(9, 9, 81) m²/s⁴

(the thesis' estimator variances, inflated by vibration; [P6] §6.1). Faults: ``off`` (no samples),
``stuck`` (last output repeated).

Bias model: each bias is a configured constant plus a random walk, ``b_k+1 = b_k + σ_rw √Δt ξ_k`` with Δt the
sample period and ξ_k ~ N(0, I₃), so ``Var(b(t) − b(0)) = σ_rw² t`` per axis (``*_bias_random_walk_*_sqrt_s``,
the bias-instability model of PX4's SITL sensor plugins and of MEMS data sheets). The walk advances at every
sample, also while the IMU is off or stuck; the first sample carries exactly the configured constant. Its draws
come from a generator of their own (``bias_rng``), so that enabling the walk leaves the white noise unchanged.
:meth:`Imu.bias` gives the current biases (ground truth for tests and failsafe studies).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl import _kernels as _k
from sitl._kernels import K
from sitl.sensors.noise import GaussianBlock

__all__ = ["Imu", "ImuParams", "ImuSample"]

P6_GYRO_VAR_RAD2_S2 = (0.01, 0.01, 0.25)  # (6.24), [P6] §6.1
P6_ACCEL_VAR_M2_S4 = (9.0, 9.0, 81.0)  # (6.25), [P6] §6.1


@dataclass(frozen=True, slots=True)
class ImuParams:
    """IMU configuration. Vectors are per body axis (x, y, z)."""

    rate_hz: float = 1000.0
    gyro_noise_var_rad2_s2: tuple[float, float, float] = P6_GYRO_VAR_RAD2_S2
    accel_noise_var_m2_s4: tuple[float, float, float] = P6_ACCEL_VAR_M2_S4
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_bias_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_scale_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_range_rad_s: float = math.radians(2000.0)  # ±2000 °/s, typical MEMS full scale
    accel_range_m_s2: float = 16 * 9.80665  # ±16 g
    gyro_bias_random_walk_rad_s_sqrt_s: float = 0.0  # σ of the gyro bias random walk, rad/s/√s
    accel_bias_random_walk_m_s2_sqrt_s: float = 0.0  # σ of the accelerometer bias random walk, m/s²/√s

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"imu rate_hz must be > 0, got {self.rate_hz}")
        for name in ("gyro_noise_var_rad2_s2", "accel_noise_var_m2_s4", "gyro_bias_rad_s", "accel_bias_m_s2",
                     "gyro_scale_error", "accel_scale_error"):
            v = getattr(self, name)
            if len(v) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                raise ValueError(f"imu {name} must be 3 finite numbers, got {v!r}")
        for name in ("gyro_noise_var_rad2_s2", "accel_noise_var_m2_s4"):
            if any(v < 0 for v in getattr(self, name)):
                raise ValueError(f"imu {name} must be >= 0")
        for name in ("gyro_bias_random_walk_rad_s_sqrt_s", "accel_bias_random_walk_m_s2_sqrt_s", "gyro_range_rad_s",
                     "accel_range_m_s2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"imu {name} must be a finite number >= 0, got {v!r}")


class ImuSample(NamedTuple):
    """One IMU sample (immutable; a named tuple: built 1000 times per simulated second, at a third of a frozen
    dataclass's cost). ``t_us``: simulated time; vectors body FLU."""

    t_us: int
    gyro_rad_s: tuple[float, float, float]
    accel_m_s2: tuple[float, float, float]


_new = tuple.__new__  # ImuSample without the keyword-argument parse of its __new__ (the hot path)


class Imu:
    """Stateful IMU model; call :meth:`sample` at its rate with the true body rate and specific force.

    The arithmetic is the compiled kernel ``imu_apply`` of ``sitl/_kernels.py``; ``SimVehicle`` runs it inside its
    per-step kernel on this model's arrays (``ipar``, ``bias_state``, the noise blocks) and hands the values to
    :meth:`emit`, which applies the faults."""

    def __init__(self, params: ImuParams, rng: np.random.Generator,
                 bias_rng: np.random.Generator | None = None) -> None:
        _k.ensure_compiled()
        self.params = params
        self._sg = tuple(math.sqrt(v) for v in params.gyro_noise_var_rad2_s2)
        self._sa = tuple(math.sqrt(v) for v in params.accel_noise_var_m2_s4)
        self._noise = GaussianBlock(rng, 6, scale=self._sg + self._sa)  # rows σ ⊙ N(0, I)
        self._gr, self._ar = float(params.gyro_range_rad_s), float(params.accel_range_m_s2)
        self._ngr, self._nar = -self._gr, -self._ar
        self._kg, self._ka = tuple(map(float, params.gyro_scale_error)), tuple(map(float, params.accel_scale_error))
        # bias random walk: σ√Δt per sample, drawn from its own stream (a child of ``rng`` unless given)
        dt_s = 1.0 / params.rate_hz
        self._rw_g = params.gyro_bias_random_walk_rad_s_sqrt_s * math.sqrt(dt_s)
        self._rw_a = params.accel_bias_random_walk_m_s2_sqrt_s * math.sqrt(dt_s)
        self._bias_noise: GaussianBlock | None = None
        if self._rw_g > 0.0 or self._rw_a > 0.0:
            self._bias_noise = GaussianBlock(bias_rng if bias_rng is not None else rng.spawn(1)[0], 6)
        #: the kernel's constants (``sitl/_kernels.py``: I_*) and the current biases (gyro 3, accel 3)
        self.ipar = np.zeros(_k.I_N)
        self.ipar[_k.I_KG0:_k.I_KG2 + 1] = self._kg
        self.ipar[_k.I_KA0:_k.I_KA2 + 1] = self._ka
        self.ipar[_k.I_GR], self.ipar[_k.I_AR] = self._gr, self._ar
        self.ipar[_k.I_RWG], self.ipar[_k.I_RWA] = self._rw_g, self._rw_a
        self.bias_state = np.array([*params.gyro_bias_rad_s, *params.accel_bias_m_s2], dtype=float)
        self._out = np.zeros(6)
        self.off = False
        self.stuck = False
        self._last: ImuSample | None = None

    def add_bias(self, gyro_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 accel_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Add a step to the biases (fault injection)."""
        b = self.bias_state
        for j in range(3):
            b[j] += gyro_rad_s[j]
            b[3 + j] += accel_m_s2[j]

    def bias(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The biases the next sample will carry: (gyro rad/s, accel m/s²), body FLU (ground truth)."""
        b = self.bias_state.tolist()
        return (b[0], b[1], b[2]), (b[3], b[4], b[5])

    def sample(self, t_us: int, omega_rad_s: tuple[float, float, float],
               specific_force_m_s2: tuple[float, float, float]) -> ImuSample | None:
        """The sensor output for the true body rate and specific force at ``t_us`` (None when the IMU is off)."""
        i = self._noise.take()  # always draw, so faults do not shift later samples (rows are σ-scaled)
        wx, wy, wz = omega_rad_s
        fx, fy, fz = specific_force_m_s2
        out = self._out
        K.imu_apply(out, float(wx), float(wy), float(wz), float(fx), float(fy), float(fz), self.ipar,
                    self.bias_state, self._noise.arr, i)
        if self._bias_noise is not None:
            K.walk_bias(self.bias_state, self.ipar, self._bias_noise.arr, self._bias_noise.take())
        o = out.tolist()
        return self.emit(t_us, (o[0], o[1], o[2]), (o[3], o[4], o[5]))

    def emit(self, t_us: int, gyro_rad_s: tuple[float, float, float],
             accel_m_s2: tuple[float, float, float]) -> ImuSample | None:
        """The sample for the computed values, after the faults: None when ``off``, the last output again when
        ``stuck``."""
        if self.off:
            return None
        last = self._last
        if self.stuck and last is not None:
            out = self._last = _new(ImuSample, (t_us, last.gyro_rad_s, last.accel_m_s2))
        else:
            out = self._last = _new(ImuSample, (t_us, gyro_rad_s, accel_m_s2))
        return out
