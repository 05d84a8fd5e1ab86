"""`OdometrySender` and `SetpointSender`: what the companion sends PX4 periodically.

``odometry`` (30–50 Hz): ODOMETRY as external vision — position, attitude, world velocity, body rates, the
variances of the estimate's world-frame covariances (`Estimate.pos_cov_W_m2`, `vel_cov_W_m2_s2`,
`att_cov_rad2`), ``quality`` 1–100 from σ_pos when healthy, 0 otherwise, ``reset_counter``, always stamped with
the estimate's own filter time. Not sent when the estimate is older than `ODOMETRY_MAX_AGE_US` *and* no IMU
sample waits in the link's queue (the IMU stopped: the estimate is no longer valid); an old estimate with
samples queued behind it is a late companion, and its ODOMETRY still goes out with its true timestamp (PX4's
EKF2 fuses it on its delayed horizon; counted ``odometry_late``). ``setpoint`` (50 Hz): the flight director's
setpoint as SET_POSITION_TARGET_LOCAL_NED (position + velocity + acceleration + yaw), unless the failsafe
owns the setpoint stream.
"""

from __future__ import annotations

import math
from typing import Any

from companion.estimation.estimator import Estimate
from companion.link import LinkState
from companion.runtime.components.estimator_task import EstimatorTask
from companion.runtime.components.failsafe import FailsafePort
from companion.runtime.components.health import HealthMonitorTask
from companion.runtime.components.runlog import RunLog
from companion.runtime.components.telemetry import TelemetryComponent
from companion.runtime.flight import FlightDirector, Setpoint
from companion.runtime.flightlog import FlightRecorder
from companion.runtime.scheduler import loop_now_us
from companion.telemetry import SetpointRecord, StateFlag

__all__ = ["OdometrySender", "SetpointSender", "ODOMETRY_MAX_AGE_US", "odometry_quality"]

ODOMETRY_MAX_AGE_US = 100_000  # an estimate older than this, with no IMU sample queued, is not sent (IMU stopped)


def odometry_quality(e: Estimate) -> int:
    """ODOMETRY quality 1..100 from the position standard deviation (100 at ≤ 1 cm, 1 at ≥ 1 m)."""
    c = e.pos_cov_W_m2
    sd = math.sqrt(max(float(c[0, 0]), float(c[1, 1]), float(c[2, 2]), 0.0))
    return int(max(1, min(100, round(100.0 * (1.0 - (sd - 0.01) / 0.99)))))


class OdometrySender:
    """The ``odometry`` task body."""

    def __init__(self, estimator: EstimatorTask, health: HealthMonitorTask, link: Any, *, runlog: RunLog,
                 recorder: FlightRecorder | None) -> None:
        self._est = estimator
        self._health = health
        self._link = link
        self._log = runlog
        self._recorder = recorder

    def tick(self, deadline_us: int) -> None:
        link = self._link
        est = self._est
        e = est.estimate()
        if e is None:
            self._log.count("odometry_no_estimate")
            return
        if link.state != LinkState.CONNECTED:
            self._log.count("odometry_link_down")
            return
        vt = est.vehicle_time_us()
        age = vt - e.t_us
        if age > ODOMETRY_MAX_AGE_US:
            q = getattr(link, "imu", None)
            if q is None or not q.qsize():
                self._log.count("odometry_stale")
                return
            self._log.count("odometry_late")
        Pp, Pv, Pa = e.pos_cov_W_m2, e.vel_cov_W_m2_s2, e.att_cov_rad2
        flags, _fresh = self._health.flags(loop_now_us())
        quality = odometry_quality(e) if (flags & StateFlag.HEALTHY) else 0
        last = est.last_imu
        gyro = last.gyro_flu_rad_s if last is not None else None
        link.send_odometry(e.t_us, e.pos_W_m.tolist(), e.q_WB.tolist(), velocity_enu_m_s=e.vel_W_m_s.tolist(),
                           omega_flu_rad_s=gyro, position_var_enu_m2=[Pp[0, 0], Pp[1, 1], Pp[2, 2]],
                           attitude_var_flu_rad2=[Pa[0, 0], Pa[1, 1], Pa[2, 2]],
                           velocity_var_m2_s2=[Pv[0, 0], Pv[1, 1], Pv[2, 2]],
                           reset_counter=est.reset_counter() & 0xFF, quality=quality)
        self._log.count("odometry_sent")
        if self._recorder is not None:
            self._recorder.odometry(vt, age)


class SetpointSender:
    """The ``setpoint`` task body (``fly=False``: estimation only, nothing is commanded)."""

    def __init__(self, director: FlightDirector, link: Any, failsafe: FailsafePort, estimator: EstimatorTask, *,
                 fly: bool, telemetry: TelemetryComponent, recorder: FlightRecorder | None) -> None:
        self._director = director
        self._link = link
        self._failsafe = failsafe
        self._est = estimator
        self._fly = fly
        self._telemetry = telemetry
        self._recorder = recorder

    def tick(self, deadline_us: int) -> None:
        if not self._fly:
            return
        if self._failsafe.owns_setpoints:
            return  # the failsafe commands the vehicle (rates + thrust or per-motor thrust)
        sp: Setpoint | None = self._director.setpoint(loop_now_us())
        link = self._link
        if sp is None or link.state != LinkState.CONNECTED:
            return
        link.send_position_target(position_enu_m=sp.position_m, velocity_enu_m_s=sp.velocity_m_s,
                                  acceleration_enu_m_s2=sp.acceleration_m_s2, yaw_enu_rad=sp.yaw_rad)
        vt = self._est.vehicle_time_us()
        rp, rv, ra = sp.reference
        if self._recorder is not None:
            self._recorder.setpoint(vt, rp, rv, ra, sp.yaw_rad, sp.leg)
        tel = self._telemetry.publisher
        if tel is not None:
            tel.publish_setpoint(SetpointRecord(vt, sp.position_m, sp.velocity_m_s, sp.acceleration_m_s2,
                                                sp.yaw_rad, math.nan, sp.segment_id))

    def send_now(self) -> None:
        """Send the director's setpoint at once (the failsafe hands the setpoint stream back)."""
        self.tick(loop_now_us())
