"""`FailsafeSlot`: the ``failsafe`` periodic task — the failsafe's inputs, built from the components."""

from __future__ import annotations

import math
from typing import Any

from companion.runtime.components.estimator_task import EstimatorTask
from companion.runtime.components.failsafe import FailsafeInputs, FailsafePort
from companion.runtime.components.health import HealthMonitorTask
from companion.runtime.scheduler import loop_now_us
from companion.telemetry import StateFlag

__all__ = ["FailsafeSlot"]

_HEALTHY = int(StateFlag.HEALTHY)  # int bit operations: an IntFlag operator is a Python-level call (500 Hz here)
_NAN3 = (math.nan, math.nan, math.nan)  # gyro and accelerometer before the first IMU sample


class FailsafeSlot:
    """The ``failsafe`` periodic task: builds `FailsafeInputs` from the estimator and health components and the
    link, and steps the failsafe with them."""

    def __init__(self, failsafe: FailsafePort, estimator: EstimatorTask, health: HealthMonitorTask,
                 link: Any) -> None:
        self._failsafe = failsafe
        self._est = estimator
        self._health = health
        self._link = link
        self._inputs: FailsafeInputs | None = None

    @property
    def inputs(self) -> FailsafeInputs | None:
        """The inputs of the last tick."""
        return self._inputs

    def tick(self, deadline_us: int) -> None:
        link = self._link
        est = self._est
        health = self._health
        now = loop_now_us()
        flags, _fresh = health.flag_bits(now)
        last = est.last_imu
        st = link.status
        hb = link.core.last_heartbeat_us
        age = est.imu_age_us(now)
        vt = est.vehicle_time_us()
        t_r = est.last_range_t_us
        if last is not None:
            gyro, accel = last.gyro_flu_rad_s, last.accel_flu_m_s2
        else:
            gyro = accel = _NAN3
        inputs = FailsafeInputs(
            vt, est.estimate(), health.summary, health.healthy, bool(flags & _HEALTHY), link.state,
            (now - hb) / 1e6 if hb is not None else math.inf, age / 1e6 if age is not None else math.inf,
            gyro, accel, bool(st is not None and st.armed), bool(st is not None and st.in_air),
            (vt - t_r) / 1e6 if t_r is not None else math.inf)  # the fields in order (FailsafeInputs)
        self._inputs = inputs
        self._failsafe.step(inputs)
