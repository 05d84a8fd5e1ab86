"""The emulated PX4's on-board state estimate (pure core): an aided strapdown INS with complementary corrections.

PX4 runs EKF2; this is a smaller filter with the same roles (`docs/architecture.md`: the vehicle takes its attitude from its
own IMU filter and its position and velocity from external vision — the companion's ODOMETRY — or, for plain SITL
use, from a GPS):

- **Prediction** at the IMU rate: ``q ← q ⊗ exp(½ (ω_gyro + ω_corr) Δt)``, ``v ← v + (R f + g) Δt``,
  ``p ← p + v Δt``, where ``f`` is the accelerometer's specific force.
- **Position/velocity aiding** (external vision or GPS) corrects p and v with constant gains (a steady-state
  Kalman gain per axis) and the velocity residual also corrects the **tilt**: a tilt error δ makes the predicted
  acceleration wrong by ``g (δ × e3)``, so ``δ ≈ (e3 × e_v)/g`` and the attitude is rotated back by a fraction of it
  (aided-AHRS practice). This keeps the attitude right while manoeuvring, where the accelerometer does not measure
  gravity (it measures thrust and drag, [P6] (6.9)).
- **Without aiding** the tilt is corrected towards the accelerometer's direction with a small gain (near-hover
  assumption) and p, v dead-reckon; validity then times out after ``EKF2_NOAID_TOUT``.
- **Heading** from external-vision attitude when available, else from the magnetometer.
- A slowly estimated gyro bias (integral of the attitude corrections).

Outputs are a :class:`NavEstimate` in world ENU / body FLU with PX4-like validity flags and eph/epv.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl.constants import GRAVITY_M_S2
from sitl.fc import _kernels as _k
from uwbproto.rotation import (
    quat_from_rotvec,
    quat_mul,
    wrap_pi,
    yaw_from_quat,
)

__all__ = ["EstimatorConfig", "NavEstimate", "OnboardEstimator"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    aiding_position_tau_s: float = 0.3  # time constant of the position correction
    aiding_velocity_tau_s: float = 0.25
    tilt_from_velocity_tau_s: float = 1.5
    tilt_from_accel_tau_s: float = 8.0  # unaided
    heading_tau_s: float = 1.0
    gyro_bias_tau_s: float = 60.0
    no_aid_timeout_us: int = 5_000_000  # EKF2_NOAID_TOUT
    ev_position_sigma_m: float = 0.1  # EKF2_EVP_NOISE floor
    dead_reckoning_accel_sigma_m_s2: float = 0.5  # eph growth while unaided


class NavEstimate(NamedTuple):
    """The vehicle's estimate, world ENU relative to the local origin / body FLU."""

    time_us: int
    position_m: Vec3
    velocity_m_s: Vec3
    acceleration_m_s2: Vec3
    q_wxyz: tuple[float, float, float, float]
    omega_rad_s: Vec3
    position_valid: bool
    velocity_valid: bool
    altitude_valid: bool
    eph_m: float
    epv_m: float
    aiding: str  # "vision" | "gps" | "none"

    @property
    def yaw_rad(self) -> float:
        return yaw_from_quat(self.q_wxyz)


class OnboardEstimator:
    """Aided INS; feed it IMU samples at their rate and aiding samples when they arrive."""

    def __init__(self, config: EstimatorConfig | None = None, *, position_m: Vec3 = (0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.cfg = config or EstimatorConfig()
        self.g = gravity_m_s2
        self.q = quat_from_rotvec((0.0, 0.0, yaw_rad))
        self.p = list(position_m)
        self.v = [0.0, 0.0, 0.0]
        self.a = (0.0, 0.0, 0.0)
        self.omega = (0.0, 0.0, 0.0)
        self.gyro_bias = [0.0, 0.0, 0.0]
        self._pending_corr = [0.0, 0.0, 0.0]  # world-frame rotation to apply, rad
        self.time_us = 0
        self._last_aid_us: int | None = None
        self._aid_source = "none"
        self._last_heading_from_ev_us: int | None = None
        self._last_heading_us: int | None = None
        self._aid_sigma = 1.0
        self._last_pos_meas: tuple[int, Vec3] | None = None
        self.resets = 0
        self._revision = 0  # bumped by every predict/aid: estimate() is cached in between
        self._baro_offset: float | None = None
        self._last_baro_us: int | None = None
        self._baro_height_valid_until_us = 0
        self._cached: tuple[int, NavEstimate] | None = None

    # ------------------------------------------------------------------------------------------ prediction --
    def predict(self, t_us: int, gyro_rad_s: Vec3, accel_m_s2: Vec3) -> None:
        """Propagate with one IMU sample (body FLU)."""
        dt = (t_us - self.time_us) * 1e-6 if self.time_us else 0.0
        self.time_us = t_us
        self._revision += 1
        if not (0.0 < dt < 0.1):
            return
        if not all(math.isfinite(c) for c in (*gyro_rad_s, *accel_m_s2)):
            return
        cfg = self.cfg
        q, b, c, p, v = self.q, self.gyro_bias, self._pending_corr, self.p, self.v
        r = _k.predict(dt, q[0], q[1], q[2], q[3], gyro_rad_s[0], gyro_rad_s[1], gyro_rad_s[2], accel_m_s2[0],
                       accel_m_s2[1], accel_m_s2[2], b[0], b[1], b[2], c[0], c[1], c[2], self._aided(t_us), self.g,
                       cfg.tilt_from_accel_tau_s, cfg.gyro_bias_tau_s, p[0], p[1], p[2], v[0], v[1], v[2])
        self._pending_corr = [0.0, 0.0, 0.0]
        self.q = r[0:4]
        self.gyro_bias = list(r[4:7])
        self.omega = r[7:10]
        self.a = r[10:13]
        self.p = list(r[13:16])
        self.v = list(r[16:19])

    # ---------------------------------------------------------------------------------------------- aiding --
    def _aided(self, t_us: int) -> bool:
        return self._last_aid_us is not None and t_us - self._last_aid_us < self.cfg.no_aid_timeout_us

    def aid_position(self, t_us: int, position_m: Vec3, velocity_m_s: Vec3 | None, source: str,
                     sigma_m: float = 0.1) -> bool:
        """Fuse a position (and optionally velocity) measurement, world ENU. Returns False if rejected."""
        if not all(math.isfinite(c) for c in position_m):
            return False
        self._revision += 1
        vel_ok = velocity_m_s is not None and all(math.isfinite(c) for c in velocity_m_s)
        cfg = self.cfg
        if not self._aided(t_us) or self._aid_source != source:
            # (re)start aiding: jump to the measurement (PX4 resets its position on a new aiding source)
            self.p = list(position_m)
            if vel_ok:
                self.v = list(velocity_m_s)  # type: ignore[arg-type]
            self.resets += 1
            self._last_aid_us = t_us
            self._aid_source = source
            self._last_pos_meas = (t_us, position_m)
            self._aid_sigma = sigma_m
            return True
        dt = (t_us - self._last_aid_us) * 1e-6 if self._last_aid_us is not None else 0.0
        dt = min(max(dt, 1e-3), 0.5)
        self._last_aid_us = t_us
        self._aid_sigma = sigma_m
        kp = min(1.0, dt / cfg.aiding_position_tau_s)
        if vel_ok:
            e_v = [velocity_m_s[j] - self.v[j] for j in range(3)]  # type: ignore[index]
        else:
            # velocity from the position residual (finite difference of measurements blended with the estimate)
            last_t, last_p = self._last_pos_meas if self._last_pos_meas else (t_us, position_m)
            span = (t_us - last_t) * 1e-6
            if span > 1e-3:
                v_meas = [(position_m[j] - last_p[j]) / span for j in range(3)]
                e_v = [v_meas[j] - self.v[j] for j in range(3)]
            else:
                e_v = [0.0, 0.0, 0.0]
        self._last_pos_meas = (t_us, position_m)
        kv = min(1.0, dt / cfg.aiding_velocity_tau_s)
        for j in range(3):
            self.p[j] += kp * (position_m[j] - self.p[j])
            self.v[j] += kv * e_v[j]
        # Tilt from the horizontal velocity residual. A world-frame tilt error δ (R̂ = exp([δ×]) R) biases the
        # predicted acceleration by g (δ × e3); against the velocity correction (time constant τ_v) this leaves a
        # residual e_v ≈ −g τ_v (δ × e3), i.e. δ_x = e_v,y/(g τ_v), δ_y = −e_v,x/(g τ_v). Rotate back by −δ dt/τ_t.
        kt = dt / cfg.tilt_from_velocity_tau_s / (self.g * cfg.aiding_velocity_tau_s)
        self._pending_corr[0] -= kt * e_v[1]
        self._pending_corr[1] += kt * e_v[0]
        return True

    def aid_baro(self, t_us: int, altitude_m: float) -> None:
        """Barometric altitude. While another source aids (a measurement in the last 0.3 s), learn the baro
        offset; without one, hold the height (and the vertical speed) on the barometer — EKF2 keeps fusing its
        baro height as a secondary source."""
        if not math.isfinite(altitude_m):
            return
        if self._baro_offset is None:
            self._baro_offset = altitude_m - self.p[2]
        fresh = self._last_aid_us is not None and t_us - self._last_aid_us < 300_000
        if fresh:  # another height source is current: only track the baro's offset
            self._baro_offset += 0.01 * ((altitude_m - self.p[2]) - self._baro_offset)
            return
        self._revision += 1
        z_meas = altitude_m - self._baro_offset
        last = self._last_baro_us
        self._last_baro_us = t_us
        dt = min(max((t_us - last) * 1e-6, 1e-3), 0.5) if last is not None else 0.02
        err = z_meas - self.p[2]
        self.p[2] += min(1.0, dt / 0.3) * err
        self.v[2] += min(1.0, dt / 1.0) * err / 0.5
        self._baro_height_valid_until_us = t_us + 500_000

    def aid_heading(self, t_us: int, yaw_rad: float, source: str) -> None:
        """Fuse a heading (ENU yaw) from external vision or the magnetometer."""
        if not math.isfinite(yaw_rad):
            return
        self._revision += 1
        if source == "mag" and self._last_heading_from_ev_us is not None and \
                t_us - self._last_heading_from_ev_us < self.cfg.no_aid_timeout_us:
            return  # external-vision yaw wins while it is current (EKF2_EV_CTRL yaw bit)
        if source == "vision":
            self._last_heading_from_ev_us = t_us
        err = wrap_pi(yaw_rad - self.yaw_rad)
        last = self._last_heading_us
        self._last_heading_us = t_us
        if abs(err) > math.radians(30.0) or last is None:
            # first heading, or a large disagreement (vision frame alignment): reset the heading
            self.q = quat_mul(quat_from_rotvec((0.0, 0.0, err)), self.q)
            return
        dt = min(max((t_us - last) * 1e-6, 0.0), 0.5)
        self._pending_corr[2] += err * min(1.0, dt / self.cfg.heading_tau_s)

    # --------------------------------------------------------------------------------------------- outputs --
    @property
    def yaw_rad(self) -> float:
        return yaw_from_quat(self.q)

    def estimate(self) -> NavEstimate:
        if self._cached is not None and self._cached[0] == self._revision:
            return self._cached[1]
        est = self._build_estimate()
        self._cached = (self._revision, est)
        return est

    def _build_estimate(self) -> NavEstimate:
        t = self.time_us
        aided = self._aided(t)
        if aided:
            eph = max(self._aid_sigma, 0.02)
        elif self._last_aid_us is None:
            eph = 1e3
        else:
            unaided_s = (t - self._last_aid_us) * 1e-6
            eph = self._aid_sigma + 0.5 * self.cfg.dead_reckoning_accel_sigma_m_s2 * unaided_s**2
        return NavEstimate(
            time_us=t,
            position_m=(self.p[0], self.p[1], self.p[2]),
            velocity_m_s=(self.v[0], self.v[1], self.v[2]),
            acceleration_m_s2=self.a,
            q_wxyz=self.q,
            omega_rad_s=self.omega,
            position_valid=aided,
            velocity_valid=aided,
            altitude_valid=aided or t < self._baro_height_valid_until_us,
            eph_m=eph,
            epv_m=1.5 * eph,
            aiding=self._aid_source if aided else "none",
        )

    def rotation_matrix(self) -> np.ndarray:
        w, x, y, z = self.q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
