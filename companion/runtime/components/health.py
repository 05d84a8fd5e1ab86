"""`HealthMonitorTask`: the ``health`` and ``state`` tasks — the runtime's view of the estimate's health.

``health`` (1–10 Hz): the estimator's `HealthSummary`, the runtime's healthy flag (INCONSISTENT counts only
after `INCONSISTENT_HOLD_S`), est/health, events on transitions and the log's health record. ``state``
(100 Hz): est/state and the flight log's estimate record, with the flags of the estimator plus ``HEALTHY``,
``IN_FLIGHT``, ``VEHICLE_LINK_LOST``, ``IMU_STALE``.

The ``state`` task also keeps the companion's own timing state (`LatenessMonitor`): *late* (degraded, not
lost) when the estimator is more than `LATE_ENTER_US` behind the newest IMU sample received, or the loop
stalled that long; on time again once it has stayed under `LATE_EXIT_US` for `LATE_EXIT_HOLD_S`. Each episode
is an event (warning, then notice with its length and worst lateness), a run-log count (``late_episodes``)
and the telemetry status field ``companion_late``; the failsafe reads it through its host
(``companion_late()``, ``companion_lateness_us()``) to tell "the companion is late" from "a sensor is lost".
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
    state_flag,
    state_record_from_estimate,
)

__all__ = ["HealthMonitorTask", "FlagHold", "INCONSISTENT_HOLD_S", "LatenessMonitor", "LATE_ENTER_US",
           "LATE_EXIT_US", "LATE_EXIT_HOLD_S"]

INCONSISTENT_HOLD_S = 2.0  # the estimator's INCONSISTENT flag makes the estimate unhealthy after this long
_UNHEALTHY = {Flag.NOT_INITIALISED.value, Flag.DEGRADED_GEOMETRY.value, Flag.NO_RANGES.value,
              Flag.INCONSISTENT.value, Flag.REJECTING.value}
_PHASE_CODE = {Phase.UNINITIALISED: 0, Phase.GROUND: 1, Phase.FLIGHT: 2}
_IMU_STALE, _LINK_LOST, _IN_FLIGHT, _INITIALISED, _HEALTHY = (
    int(StateFlag.IMU_STALE), int(StateFlag.VEHICLE_LINK_LOST), int(StateFlag.IN_FLIGHT),
    int(StateFlag.INITIALISED), int(StateFlag.HEALTHY))  # `flags` works on ints (500 Hz)
_CONNECTED, _FLIGHT = LinkState.CONNECTED, Phase.FLIGHT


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


LATE_ENTER_US = 20_000   # the companion is late (degraded) beyond this lateness, µs
LATE_EXIT_US = 5_000     # ... and on time again once under this ...
LATE_EXIT_HOLD_S = 0.5   # ... for this long (hysteresis: one slow block does not toggle the state)


class LatenessMonitor:
    """The companion's timing state with hysteresis (pure: fed lateness samples with their loop time).

    ``update(lateness_us, now_us)`` returns ``"late"`` when an episode begins, ``"on_time"`` when it ends,
    else None. ``episodes``, ``worst_us`` (over the run), ``episode_worst_us`` and ``since_us`` describe them.
    """

    def __init__(self, enter_us: int = LATE_ENTER_US, exit_us: int = LATE_EXIT_US,
                 exit_hold_s: float = LATE_EXIT_HOLD_S) -> None:
        if not 0 <= exit_us <= enter_us:
            raise ValueError(f"lateness thresholds: need 0 <= exit ({exit_us}) <= enter ({enter_us}) µs")
        self.enter_us = int(enter_us)
        self.exit_us = int(exit_us)
        self.hold_us = round(exit_hold_s * 1e6)
        self.late = False
        self.lateness_us = 0
        self.episodes = 0
        self.worst_us = 0
        self.episode_worst_us = 0
        self.since_us: int | None = None
        self._ok_since_us: int | None = None

    def update(self, lateness_us: int, now_us: int) -> str | None:
        lat = max(0, int(lateness_us))
        self.lateness_us = lat
        if lat > self.worst_us:
            self.worst_us = lat
        if not self.late:
            if lat > self.enter_us:
                self.late = True
                self.episodes += 1
                self.since_us = now_us
                self.episode_worst_us = lat
                self._ok_since_us = None
                return "late"
            return None
        if lat > self.episode_worst_us:
            self.episode_worst_us = lat
        if lat >= self.exit_us:
            self._ok_since_us = None
            return None
        if self._ok_since_us is None:
            self._ok_since_us = now_us
        if now_us - self._ok_since_us >= self.hold_us:
            self.late = False
            return "on_time"
        return None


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
        self._flags_int = 0
        self._ok_prev: bool | None = None
        self._inconsistent = FlagHold(Flag.INCONSISTENT.value, INCONSISTENT_HOLD_S)
        self._mode = enum_from_name(EstimatorMode, cfg.estimator.mode, EstimatorMode.UNKNOWN)
        lim = cfg.telemetry.rates.state_hz
        self._state_unlimited = lim == 0 or lim >= cfg.companion.state_hz
        self.timing = LatenessMonitor()
        c = cfg.companion
        self._period_us = {"state": round(1e6 / c.state_hz) if c.state_hz > 0 else 0,
                           "health": round(1e6 / c.health_hz) if c.health_hz > 0 else 0}
        self._last_tick_us: dict[str, int] = {}

    @property
    def late(self) -> bool:
        """The companion is behind its inputs (degraded timing, `LatenessMonitor`)."""
        return self.timing.late

    @property
    def summary(self) -> HealthSummary | None:
        """The last health evaluation (None before the first)."""
        return self._summary

    @property
    def healthy(self) -> bool:
        """The runtime's healthy flag (the estimator's, with the INCONSISTENT hold)."""
        return self._healthy

    def _imu_queued(self) -> bool:
        q = getattr(self._link, "imu", None)
        qsize = getattr(q, "qsize", None)
        return bool(callable(qsize) and qsize() > 0)

    def flags(self, now_us: int) -> tuple[StateFlag, bool]:
        """(state flags now, IMU fresh and link up)."""
        f, fresh = self.flag_bits(now_us)
        return state_flag(f), fresh

    def flag_bits(self, now_us: int) -> tuple[int, bool]:
        """`flags` as the int of its `StateFlag` bits (the failsafe's 500 Hz tick tests one bit)."""
        f = self._flags_int  # int bit operations: an IntFlag operator is a Python-level call (500 Hz here)
        est = self._est
        stale = False
        age = est.imu_age_us(now_us)
        connected = self._link.state == _CONNECTED
        behind = self.timing.late and connected and self._imu_queued()
        if age is None or (age > self._stale_us and not behind):
            # late with samples queued on a live link: behind, not stopped (a link cut or a stopped IMU is stale)
            f |= _IMU_STALE
            stale = True
        if not connected:
            f |= _LINK_LOST
            stale = True
        if est.phase is _FLIGHT:
            f |= _IN_FLIGHT
        init = est.initialised
        if init:
            f |= _INITIALISED
        else:
            f &= ~_INITIALISED
        if self._healthy and not stale and init:
            f |= _HEALTHY
        else:
            f &= ~_HEALTHY
        return f, not stale

    def health_tick(self, deadline_us: int) -> None:
        h = self._est.health()
        self._summary = h
        self._flags = StateFlag.from_names(h.flags)
        self._flags_int = int(self._flags)
        now = loop_now_us()
        self.update_timing(now, "health")
        age = self._est.imu_age_us(now)
        connected = self._link.state == LinkState.CONNECTED
        fresh = age is not None and (age <= self._stale_us or self.timing.late) and connected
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

    def update_timing(self, now_us: int, task: str = "state") -> None:
        """Lateness now: the estimator's block lateness, or how late this task (``state``/``health``) woke
        (the loop stalled: the inputs of the stall are not in the queues yet, but they will be)."""
        est = self._est
        last = self._last_tick_us.get(task)
        self._last_tick_us[task] = now_us
        stall = now_us - last - self._period_us[task] if last is not None else 0
        change = self.timing.update(max(est.lateness_us, stall), now_us)
        if change is None:
            return
        tm = self.timing
        if change == "late":
            self._log.count("late_episodes")
            self._log.event("runtime", Severity.WARNING,
                            f"companion late: {tm.lateness_us / 1e3:.0f} ms behind its inputs (degraded timing; "
                            "the backlog is processed in blocks)")
        else:
            dur = (now_us - tm.since_us) / 1e6 if tm.since_us is not None else 0.0
            self._log.event("runtime", Severity.NOTICE,
                            f"companion on time again after {dur:.1f} s (worst {tm.episode_worst_us / 1e3:.0f} ms)")
        tel = self._telemetry.publisher
        if tel is not None:
            tel.set_status(companion_late=tm.late, late_episodes=tm.episodes)

    def state_tick(self, deadline_us: int) -> None:
        est = self._est
        self.update_timing(loop_now_us(), "state")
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
