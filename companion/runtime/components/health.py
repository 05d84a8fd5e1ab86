"""`HealthMonitorTask`: the ``health`` and ``state`` tasks — the runtime's view of the estimate's health.

``health`` (1–10 Hz): the estimator's `HealthSummary`, the runtime's healthy flag (INCONSISTENT counts only
after `INCONSISTENT_HOLD_S`), est/health, events on transitions and the log's health record. ``state``
(100 Hz): est/state and the flight log's estimate record, with the flags of the estimator plus ``HEALTHY``,
``IN_FLIGHT``, ``VEHICLE_LINK_LOST``, ``IMU_STALE``.
"""

from __future__ import annotations

from typing import Any

from companion.estimation import Phase
from companion.estimation.supervisor import Flag, HealthSummary
from companion.link import LinkState
from companion.runtime.components.estimator_task import EstimatorTask
from companion.runtime.components.runlog import RunLog
from companion.runtime.components.telemetry import TelemetryComponent
from companion.runtime.config import RuntimeConfig
from companion.runtime.flightlog import FlightRecorder
from companion.runtime.scheduler import loop_now_us
from companion.telemetry import (
    EstimatorMode,
    HealthRecord,
    Severity,
    StateFlag,
    enum_from_name,
    state_record_from_estimate,
)

__all__ = ["HealthMonitorTask", "FlagHold", "INCONSISTENT_HOLD_S"]

INCONSISTENT_HOLD_S = 2.0  # the estimator's INCONSISTENT flag makes the estimate unhealthy after this long
_UNHEALTHY = {Flag.NOT_INITIALISED.value, Flag.DEGRADED_GEOMETRY.value, Flag.NO_RANGES.value,
              Flag.INCONSISTENT.value, Flag.REJECTING.value}
_PHASE_CODE = {Phase.UNINITIALISED: 0, Phase.GROUND: 1, Phase.FLIGHT: 2}


class FlagHold:
    """A health flag that counts only once it has been raised for `hold_s` (the runtime's INCONSISTENT hold;
    the failsafe's degraded-positioning path applies the same)."""

    def __init__(self, flag: str, hold_s: float) -> None:
        self.flag = flag
        self.hold_us = round(hold_s * 1e6)
        self.since_us: int | None = None

    def reset(self) -> None:
        self.since_us = None

    def apply(self, flags: set[str], now_us: int) -> set[str]:
        """`flags` (modified in place and returned) without the flag while it is younger than the hold."""
        if self.flag in flags:
            if self.since_us is None:
                self.since_us = now_us
            if now_us - self.since_us < self.hold_us:
                flags.discard(self.flag)
        else:
            self.since_us = None
        return flags


class HealthMonitorTask:
    """Owns the last health summary, the healthy flag and the cached state flags."""

    def __init__(self, cfg: RuntimeConfig, estimator: EstimatorTask, link: Any, *, runlog: RunLog,
                 telemetry: TelemetryComponent, recorder: FlightRecorder | None) -> None:
        self._cfg = cfg
        self._est = estimator
        self._link = link
        self._log = runlog
        self._telemetry = telemetry
        self._recorder = recorder
        self._stale_us = cfg.companion.imu_stale_s * 1e6
        self._summary: HealthSummary | None = None
        self._healthy = False
        self._flags = StateFlag(0)
        self._ok_prev: bool | None = None
        self._inconsistent = FlagHold(Flag.INCONSISTENT.value, INCONSISTENT_HOLD_S)
        self._mode = enum_from_name(EstimatorMode, cfg.estimator.mode, EstimatorMode.UNKNOWN)
        lim = cfg.telemetry.rates.state_hz
        self._state_unlimited = lim == 0 or lim >= cfg.companion.state_hz

    @property
    def summary(self) -> HealthSummary | None:
        """The last health evaluation (None before the first)."""
        return self._summary

    @property
    def healthy(self) -> bool:
        """The runtime's healthy flag (the estimator's, with the INCONSISTENT hold)."""
        return self._healthy

    def flags(self, now_us: int) -> tuple[StateFlag, bool]:
        """(state flags now, IMU fresh and link up)."""
        f = self._flags
        est = self._est
        stale = False
        age = est.imu_age_us(now_us)
        if age is None or age > self._stale_us:
            f |= StateFlag.IMU_STALE
            stale = True
        if self._link.state != LinkState.CONNECTED:
            f |= StateFlag.VEHICLE_LINK_LOST
            stale = True
        if est.phase is Phase.FLIGHT:
            f |= StateFlag.IN_FLIGHT
        init = est.initialised
        if init:
            f |= StateFlag.INITIALISED
        else:
            f &= ~StateFlag.INITIALISED
        if self._healthy and not stale and init:
            f |= StateFlag.HEALTHY
        else:
            f &= ~StateFlag.HEALTHY
        return f, not stale

    def health_tick(self, deadline_us: int) -> None:
        h = self._est.health()
        self._summary = h
        self._flags = StateFlag.from_names(h.flags)
        now = loop_now_us()
        age = self._est.imu_age_us(now)
        connected = self._link.state == LinkState.CONNECTED
        fresh = age is not None and age <= self._stale_us and connected
        self._healthy = self._runtime_healthy(h, now)
        ok = self._healthy and fresh
        if ok != self._ok_prev:
            reasons = [] if fresh else ["IMU stale" if connected else "vehicle link lost"]
            why = ", ".join(reasons + list(h.flags))
            if ok:
                self._log.event("estimator", Severity.INFO, "estimate healthy")
            elif self._ok_prev is not None:
                self._log.event("estimator", Severity.WARNING, f"estimate unhealthy: {why or 'not initialised'}")
            self._ok_prev = ok
        tel = self._telemetry.publisher
        if tel is not None:
            tel.publish_health(HealthRecord.from_summary(h))
        if self._recorder is not None:
            self._recorder.health(self._est.vehicle_time_us(), ok, h.active_anchors, h.range_nis_mean)

    def _runtime_healthy(self, h: HealthSummary, now_us: int) -> bool:
        """`HealthSummary.healthy`, except that INCONSISTENT counts only once it has lasted
        ``INCONSISTENT_HOLD_S``: the estimator's running NIS mean includes *gated* ranges, so one correctly
        rejected 50 m outlier raised the flag for about a second (README, "INCONSISTENT counts only after 2 s")."""
        if not h.initialised:
            self._inconsistent.reset()
            return False
        return not (_UNHEALTHY & self._inconsistent.apply(set(h.flags), now_us))

    def state_tick(self, deadline_us: int) -> None:
        est = self._est
        e = est.estimate()
        if e is None:
            return
        flags, _ = self.flags(loop_now_us())
        last = est.last_imu
        gyro = last.gyro_flu_rad_s if last is not None else (0.0, 0.0, 0.0)
        h = self._summary
        rec = state_record_from_estimate(e, omega_rad_s=gyro, flags=flags,
                                         anchors_active=h.active_anchors if h is not None else 0, mode=self._mode)
        if self._recorder is not None:
            self._recorder.estimate(e.t_us, rec.position_m, rec.velocity_m_s, rec.q_wxyz, rec.cov_diag,
                                    int(flags), _PHASE_CODE[e.phase], est.vehicle_time_us())
        tel = self._telemetry.publisher
        if tel is not None:
            # the state task is the rate source (loop clock); the publisher's own limit runs on record time
            # (filter time), which drifts from the loop clock on a vehicle slower than real time
            tel.publish(rec, force=self._state_unlimited)
