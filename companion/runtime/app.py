"""The companion runtime: the components of `companion.runtime.components` started and stopped by one TaskGroup.

``await run(cfg, target)`` (or ``Companion(cfg).run(target)``) connects to the vehicle (``target``: a URL such
as ``udpin://0.0.0.0:14540`` or an in-memory pipe end of an embedded SITL) and runs, in **one TaskGroup**
(a task's lifetime is the group's scope: every task ends before `run` returns, in every exit path):

========== ========= ===================================================================================
task       rate      component
========== ========= ===================================================================================
telemetry  —         `TelemetryComponent`: `TelemetryPublisher.serve` (Zenoh session, liveliness, queryables)
estimator  every IMU `EstimatorTask`: blocks of HIGHRES_IMU samples → the injected estimator, after the UWB
                     ranges received so far and the ESC speeds
odometry   30–50 Hz  `OdometrySender`: ODOMETRY (external vision, LOCAL_FRD) with the estimate's world-frame
                     covariances, quality, reset counter
setpoint   50 Hz     `SetpointSender`: SET_POSITION_TARGET_LOCAL_NED, the flight director's leg sampled
health     1–10 Hz   `HealthMonitorTask.health_tick`: healthy / flags, est/health, events
state      100 Hz    `HealthMonitorTask.state_tick`: est/state and the flight log's estimate record
vehicle    10 Hz     `VehicleMonitor`: vehicle/status, PX4 modes and STATUSTEXTs as events, touchdown
failsafe   50 Hz     `FailsafeSlot`: builds `FailsafeInputs`, steps the `FailsafePort` (`NullFailsafe`: off)
failsafe-  —         `FailsafePort.serve`: the failsafe's acknowledged commands
commands
sched      1 Hz      sched/stats (rate, lateness p50/p99/max, missed deadlines per task), rate warnings
progress   1 Hz      the caller's progress callback (optional)
flight     —         `FlightDirector.fly`; when it ends (or ``stop`` is set) the others are cancelled
========== ========= ===================================================================================

Readiness handshakes: the telemetry session is open, the vehicle connected (first HEARTBEAT, bounded by
``connect_timeout_s``) and the estimator task waiting on the IMU queue before the periodic tasks start; the
flight starts last. Every await that talks to the outside has a timeout; cancellation is never swallowed. A
task that crashes cancels the group; `run` re-raises its error unwrapped (one error) or the ExceptionGroup.

The estimator backend is injected (``estimator_factory``, `companion.runtime.estimators`): the runtime never
imports an implementation other than the Python reference it defaults to.

Time: loop time (integer µs, the injectable clock) schedules the tasks; vehicle time (the IMU stamps, and
``link.vehicle_time_us()`` now) stamps the estimate, the ODOMETRY and the flight log.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from companion.estimation.supervisor import HealthSummary
from companion.link import CommandDenied, CommandTimeout, LinkConfig, NotConnected, VehicleLink
from companion.link.taps import TruthSample, TruthTap
from companion.runtime.components.estimator_task import EstimatorTask
from companion.runtime.components.failsafe import FailsafeInputs, FailsafePort, FailsafeSettings, NullFailsafe
from companion.runtime.components.failsafe_slot import FailsafeSlot
from companion.runtime.components.health import INCONSISTENT_HOLD_S, FlagHold, HealthMonitorTask
from companion.runtime.components.runlog import RunLog
from companion.runtime.components.senders import OdometrySender, SetpointSender
from companion.runtime.components.telemetry import TelemetryComponent
from companion.runtime.components.vehicle import VEHICLE_HZ, VehicleMonitor
from companion.runtime.config import ConfigError, RuntimeConfig
from companion.runtime.estimators import EstimatorFactory, python_estimator
from companion.runtime.flight import FlightDirector, FlightOutcome, FlightPhase
from companion.runtime.flightlog import FlightRecorder
from companion.runtime.mission import Leg, leg_coefficients
from companion.runtime.scheduler import Scheduler, TaskSnapshot, loop_now_us
from companion.telemetry import Severity, TrajectoryRecord
from uwbproto.mavlink import MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_NED

__all__ = ["Companion", "run", "RunReport", "FailsafeInputs", "FailsafePort", "NullFailsafe", "Progress",
           "VehicleNotFound", "INCONSISTENT_HOLD_S", "FlagHold", "link_config"]

log = logging.getLogger("companion.runtime")


class VehicleNotFound(ConnectionError):
    """No autopilot HEARTBEAT arrived within ``connect_timeout_s``."""


@dataclass(frozen=True, slots=True)
class Progress:
    """A snapshot for progress displays (vehicle time)."""

    t_us: int
    flight_phase: str
    vehicle_mode: str
    link_state: str
    position_m: tuple[float, float, float] | None
    pos_std_m: float
    healthy: bool
    leg: str


@dataclass
class RunReport:
    """What a run leaves behind (also written into the flight log's metadata)."""

    outcome: FlightOutcome | None
    events: list[dict[str, Any]]
    counts: dict[str, Any]
    scheduler: list[TaskSnapshot]
    started_us: int
    ended_us: int
    wall_s: float
    final_health: HealthSummary | None = None
    link_rates: dict[str, Any] = field(default_factory=dict)


def link_config(cfg: RuntimeConfig, extra_streams_hz: Mapping[str, float] | None = None) -> LinkConfig:
    """The link's configuration; ``extra_streams_hz``: streams the failsafe asks for."""
    ls = cfg.link
    return LinkConfig(
        system_id=ls.system_id, component_id=ls.component_id,
        target_system=ls.target_system or None,
        stream_rates_hz={"HIGHRES_IMU": ls.imu_rate_hz, "ESC_STATUS": ls.esc_rate_hz, "ATTITUDE": 50.0,
                         "LOCAL_POSITION_NED": 30.0, "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0,
                         **(extra_streams_hz or {})},
        expected_rates_hz={"UWB_RANGE": ls.uwb_rate_hz} if ls.uwb_rate_hz > 0 else {},
        odometry_frame=MAV_FRAME_LOCAL_FRD if ls.odometry_frame == "frd" else MAV_FRAME_LOCAL_NED,
        signing_key_file=ls.signing_key_file)


class _Components:
    """The components of one connected run (built once the link is up)."""

    def __init__(self, c: Companion, link: Any, factory: EstimatorFactory) -> None:
        cfg = c.cfg
        self.link = link
        self.estimator = EstimatorTask(cfg, factory, link, runlog=c.runlog, telemetry=c.telemetry,
                                       on_imu=c.failsafe.on_imu,
                                       on_imu_block=getattr(c.failsafe, "on_imu_block", None))
        self.health = HealthMonitorTask(cfg, self.estimator, link, runlog=c.runlog, telemetry=c.telemetry,
                                        recorder=c.recorder)
        self.odometry = OdometrySender(self.estimator, self.health, link, runlog=c.runlog, recorder=c.recorder)
        self.setpoint = SetpointSender(c.director, link, c.failsafe, self.estimator, fly=c.fly,
                                       telemetry=c.telemetry, recorder=c.recorder)
        self.vehicle = VehicleMonitor(link, self.estimator, c.failsafe, c.director, runlog=c.runlog,
                                      telemetry=c.telemetry, recorder=c.recorder)
        self.failsafe = FailsafeSlot(c.failsafe, self.estimator, self.health, link)


class _FailsafeHost:
    """The runtime as the failsafe sees it (`FailsafeHost`): narrow, no access to the components' state."""

    def __init__(self, c: Companion, parts: _Components) -> None:
        cfg = c.cfg
        self._c = c
        self._parts = parts
        self.settings = FailsafeSettings(
            failsafe_hz=float(cfg.companion.failsafe_hz), imu_rate_hz=float(cfg.link.imu_rate_hz),
            n_rotors=int(cfg.vehicle.n_rotors), kappa_par=float(cfg.vehicle.kappa_par),
            command_timeout_s=float(cfg.companion.command_timeout_s), kappa_perp=float(cfg.vehicle.kappa_perp),
            gyro_offset_upstream=bool(cfg.companion.gyro_calibration))

    @property
    def link(self) -> Any:
        return self._parts.link

    @property
    def publishing(self) -> bool:
        return self._c.telemetry.publisher is not None

    def vehicle_time_us(self) -> int:
        return self._parts.estimator.vehicle_time_us()

    def event(self, source: str, severity: int, text: str) -> None:
        self._c.runlog.event(source, severity, text)

    def estimate_position(self) -> tuple[float, float, float] | None:
        return self._parts.estimator.position()

    def companion_late(self) -> bool:
        """The companion is behind its inputs (degraded timing with hysteresis, not a lost sensor)."""
        return self._parts.health.late

    def companion_lateness_us(self) -> int:
        """How far the companion is behind its newest input now, µs (the estimator's block lateness or a stall)."""
        return self._parts.health.timing.lateness_us

    def request_land(self) -> None:
        self._c.director.request_land()

    def send_setpoint_now(self) -> None:
        self._parts.setpoint.send_now()

    def set_rotor_spin(self, spin: tuple[int, ...]) -> None:
        self._parts.estimator.set_rotor_spin(spin)

    def publish(self, record: Any, *, force: bool = False) -> None:
        tel = self._c.telemetry.publisher
        if tel is not None:
            tel.publish(record, force=force)

    def decimates(self, topic: Any, t_us: int, change: object = None) -> bool:
        tel = self._c.telemetry.publisher
        return tel is not None and tel.decimates(topic, t_us, change)

    def set_status(self, **fields: Any) -> None:
        tel = self._c.telemetry.publisher
        if tel is not None:
            tel.set_status(**fields)

    def set_meta(self, key: str, value: Any) -> None:
        if self._c.recorder is not None:
            self._c.recorder.meta[key] = value


class Companion:
    """The runtime (see the module docstring). One instance per run.

    Parameters
    ----------
    cfg : RuntimeConfig
    recorder : FlightRecorder, optional — collects the flight log (the caller saves it)
    failsafe : FailsafePort, optional — the failsafe (default `NullFailsafe`: off)
    estimator_factory : EstimatorFactory, optional — builds the estimator (default: the Python reference,
        valid only for ``companion.estimator = "python"``; other backends are injected by the launcher)
    telemetry_session : zenoh.Session, optional — an open session to publish on (lockstep runs open it before
        virtual time starts); None opens one from ``cfg.telemetry`` when ``cfg.companion.telemetry``
    fly : bool — run the flight director (False: estimate and stream only, until ``stop``)
    on_progress : callable(Progress), optional — called at ``progress_hz``
    truth : bool — decode the simulator's ground truth (HIL_STATE_QUATERNION) into the log when present
    """

    def __init__(self, cfg: RuntimeConfig, *, recorder: FlightRecorder | None = None,
                 failsafe: FailsafePort | None = None, estimator_factory: EstimatorFactory | None = None,
                 telemetry_session: Any = None, fly: bool = True,
                 on_progress: Callable[[Progress], None] | None = None, progress_hz: float = 1.0,
                 truth: bool = True) -> None:
        if estimator_factory is None:
            if cfg.companion.estimator != "python":
                raise ConfigError(f"companion.estimator = {cfg.companion.estimator!r}: that backend's factory "
                                  "must be given (estimator_factory=, e.g. launcher.estimators)")
            estimator_factory = python_estimator
        self.cfg = cfg
        self.recorder = recorder
        self.failsafe: FailsafePort = failsafe if failsafe is not None else NullFailsafe()
        self.fly = fly
        self.on_progress = on_progress
        self.progress_hz = progress_hz
        self.truth = truth
        self.command_timeout_s = cfg.companion.command_timeout_s
        self.sched = Scheduler()
        self.director = FlightDirector(cfg.flight, self)
        self.runlog = RunLog(self.vehicle_time_us, recorder)
        self.telemetry = TelemetryComponent(cfg, session=telemetry_session, clock_us=self.vehicle_time_us)
        self._factory = estimator_factory
        self._parts: _Components | None = None
        self._tap: TruthTap | None = None
        self._started_us = 0
        #: loop time at which the run ended (before the shutdown); None while running
        self.finished_us: int | None = None
        self.truth_samples = 0

    # ----------------------------------------------------------------------------- read-only views
    @property
    def link(self) -> Any:
        """The vehicle link while connected (None before)."""
        return self._parts.link if self._parts is not None else None

    @property
    def estimator(self) -> EstimatorTask | None:
        return self._parts.estimator if self._parts is not None else None

    @property
    def health(self) -> HealthMonitorTask | None:
        return self._parts.health if self._parts is not None else None

    @property
    def companion_late(self) -> bool:
        """The companion is behind its inputs (`components.health.LatenessMonitor`); False before connecting."""
        return self._parts.health.late if self._parts is not None else False

    @property
    def failsafe_inputs(self) -> FailsafeInputs | None:
        return self._parts.failsafe.inputs if self._parts is not None else None

    # ------------------------------------------------------------------------------------ life cycle
    async def run(self, target: Any, *, stop: asyncio.Event | None = None) -> RunReport:
        """Connect to ``target``, run until the flight ends (or ``stop`` is set), return the report."""
        wall0 = time.perf_counter()
        try:
            return await self._run(target, stop, wall0)
        except BaseExceptionGroup as eg:
            errors = [e for e in _leaves(eg) if not isinstance(e, asyncio.CancelledError)]
            if len(errors) == 1 and isinstance(errors[0], Exception):
                raise errors[0] from None
            raise

    async def _run(self, target: Any, stop: asyncio.Event | None, wall0: float) -> RunReport:
        cfg = self.cfg
        outcome: FlightOutcome | None = None
        ended: int | None = None
        failure: BaseException | None = None
        async with VehicleLink.connect(target, config=link_config(cfg, self.failsafe.stream_rates_hz)) as link:
            parts = self._parts = _Components(self, link, self._factory)
            self._started_us = loop_now_us()
            if self.truth and self.recorder is not None:
                self._tap = TruthTap(self._on_truth)
                self._tap.install(link)
            link.on_state_change(parts.vehicle.on_link_state)
            try:
                async with asyncio.TaskGroup() as tg:
                    tasks: list[asyncio.Task[Any]] = []
                    if self.telemetry.enabled:
                        tel = self.telemetry.build(self._request_land, self.failsafe)
                        self.runlog.attach_publisher(tel)
                        ready = asyncio.Event()
                        tasks.append(tg.create_task(tel.serve(ready), name="telemetry"))
                        async with asyncio.timeout(cfg.telemetry.open_timeout_s + 1.0):
                            await ready.wait()
                    try:
                        async with asyncio.timeout(cfg.companion.connect_timeout_s):
                            await link.wait_connected()
                    except TimeoutError:
                        where = target if isinstance(target, str) else "the in-memory link"
                        raise VehicleNotFound(f"no vehicle HEARTBEAT within "
                                              f"{cfg.companion.connect_timeout_s:g} s on {where}") from None
                    if self._tap is not None:
                        tasks.append(tg.create_task(self._request_origin(link), name="origin"))
                    self.failsafe.attach(_FailsafeHost(self, parts))
                    tasks.append(tg.create_task(self.failsafe.serve(), name="failsafe-commands"))
                    ready = asyncio.Event()
                    tasks.append(tg.create_task(parts.estimator.run(self.sched, ready), name="estimator"))
                    await ready.wait()
                    c = cfg.companion
                    periodic: list[tuple[str, float, Callable[[int], None]]] = [
                        ("odometry", c.odometry_hz, parts.odometry.tick),
                        ("setpoint", c.setpoint_hz, parts.setpoint.tick),
                        ("health", c.health_hz, parts.health.health_tick),
                        ("state", c.state_hz, parts.health.state_tick),
                        ("vehicle", VEHICLE_HZ, parts.vehicle.tick),
                        ("sched", c.sched_stats_hz, self._sched_tick),
                    ]
                    if c.failsafe_hz > 0:
                        periodic.append(("failsafe", c.failsafe_hz, parts.failsafe.tick))
                    if self.on_progress is not None:
                        periodic.append(("progress", self.progress_hz, self._progress_tick))
                    for name, hz, body in periodic:
                        ready = asyncio.Event()
                        tasks.append(tg.create_task(self.sched.run_periodic(name, hz, body, ready=ready),
                                                    name=name))
                        await ready.wait()
                    self.runlog.event("runtime", Severity.INFO, f"running: vehicle {link.target_system}, "
                                                                f"{len(tasks)} tasks")
                    try:
                        outcome = await self._main(tg, stop)
                    finally:
                        # everything the report and the log say is taken here, before the shutdown: closing the
                        # telemetry session takes wall time, which a lockstep loop would fill with virtual time
                        self.finished_us = ended = loop_now_us()
                        rates = {k: {"requested_hz": r.requested_hz, "measured_hz": r.measured_hz, "ok": r.ok}
                                 for k, r in link.rates().items()}
                        counts = self.count_summary()
                        totals = self.sched.totals(ended)
                        health = parts.estimator.health()
                        offset = self.vehicle_time_us() - ended
                        for t in tasks:
                            t.cancel()
            except BaseExceptionGroup as eg:
                # a task failed after the flight began: the run still ends with its report and its log
                errors = [e for e in _leaves(eg) if not isinstance(e, asyncio.CancelledError)]
                if ended is None or not errors or not all(isinstance(e, Exception) for e in errors) \
                        or any(isinstance(e, VehicleNotFound) for e in errors):
                    raise
                failure = errors[0]
                log.debug("companion task failed", exc_info=failure)
        if failure is not None:
            outcome = self._failed_outcome(failure)
        report = RunReport(outcome, self.runlog.events, counts, totals, self._started_us, ended,
                           time.perf_counter() - wall0, health, rates)
        if self.recorder is not None:
            self._finish_log(report, offset)
        return report

    async def _main(self, tg: asyncio.TaskGroup, stop: asyncio.Event | None) -> FlightOutcome | None:
        waiters: list[asyncio.Task[Any]] = []
        flight_task = None
        if self.fly:
            flight_task = tg.create_task(self.director.fly(), name="flight")
            waiters.append(flight_task)
        if stop is not None:
            waiters.append(tg.create_task(stop.wait(), name="stop"))
        if not waiters:
            await asyncio.Event().wait()  # until cancelled
        try:
            await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waiters:
                if not w.done():
                    w.cancel()
        if flight_task is not None and flight_task.done() and not flight_task.cancelled():
            out = flight_task.result()
            self.runlog.event("flight", Severity.INFO if out.ok else Severity.WARNING,
                              f"flight ended: {out.phase.value}{': ' + out.reason if out.reason else ''}")
            return out
        if flight_task is not None:
            self.runlog.event("runtime", Severity.NOTICE, f"stopped during {self.director.phase.value}")
            self.director.outcome.phase = self.director.phase
            self.director.outcome.reason = self.director.outcome.reason or \
                f"stopped during {self.director.phase.value}"
            return self.director.outcome
        return None

    def _failed_outcome(self, err: BaseException) -> FlightOutcome:
        """The outcome of a run a task error ended: FAILED, with the phase and the error in one line."""
        d = self.director
        reason = " ".join(f"{type(err).__name__} during {d.phase.value}: {err}".split())
        self.runlog.event("runtime", Severity.ERROR, f"companion stopped: {reason}")
        out = d.outcome
        out.phase = FlightPhase.FAILED
        out.reason = reason
        return out

    def _request_land(self) -> str:
        self.director.request_land()
        return self.director.phase.value

    # ------------------------------------------------------------------ the flight director's context
    def vehicle_time_us(self) -> int:
        """Vehicle time now (µs; loop time before the first IMU sample)."""
        link = self.link
        t = link.vehicle_time_us() if link is not None else None
        return int(t) if t is not None else loop_now_us()

    def event(self, source: str, severity: int, text: str) -> None:
        self.runlog.event(source, severity, text)

    def estimate_position(self) -> tuple[float, float, float] | None:
        p = self._parts
        return p.estimator.position() if p is not None else None

    def estimate_ok(self) -> bool:
        p = self._parts
        return p is not None and p.health.healthy and p.estimator.initialised \
            and p.estimator.imu_calibration_settled()  # the gyro offset learned at rest before arming

    def failsafe_takes_landing(self) -> bool:
        """The flight director asks before NAV_LAND: True if the failsafe lands the vehicle."""
        return self.failsafe.takes_landing()

    def on_leg(self, leg: Leg, start_us: int, segment_id: int) -> None:
        """A new leg became active (called by the director from the setpoint task)."""
        tel = self.telemetry.publisher
        if tel is not None:
            offset = self.vehicle_time_us() - loop_now_us()
            tel.publish_trajectory(TrajectoryRecord(
                start_us + offset, leg.duration_s, leg_coefficients(leg.trajectory), leg.yaw_rad, segment_id,
                leg.index, leg.count, leg.kind))

    # ----------------------------------------------------------------------------------- helpers
    def count_summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"runtime": self.runlog.counts}
        p = self._parts
        if p is not None:
            h = p.estimator.health()
            out.update({"estimator_accepted": dict(h.accepted),
                        "estimator_rejected": dict(sorted(h.rejected.items())),
                        "estimator_resets": dict(sorted(h.resets.items())),
                        "estimator_restarts": p.estimator.restarts})
            link = p.link
            out["link_rejected"] = dict(sorted(link.stats.rejected().items()))
            out["link_queue_drops"] = {k: v for k, v in link.queue_drops().items() if v}
            out["link_time_resets"] = link.stats.time_resets
            out["link_frames"] = link.stats.rx_frames
            tm = p.health.timing
            out["timing"] = {"late_episodes": tm.episodes, "worst_lateness_us": tm.worst_us,
                             "late_at_end": tm.late}
        if self._tap is not None:
            out["truth_samples"] = self._tap.samples
        return out

    async def _request_origin(self, link: Any) -> None:
        """GPS_GLOBAL_ORIGIN once (the ground-truth tap needs it); quietly gives up if PX4 refuses."""
        for _ in range(3):
            if self._tap is None or self._tap.origin is not None:
                return
            try:
                async with asyncio.timeout(self.command_timeout_s):
                    await link.request_message(49)
            except (CommandDenied, CommandTimeout, NotConnected, TimeoutError):
                pass
            await asyncio.sleep(1.0)

    def _on_truth(self, s: TruthSample) -> None:
        self.truth_samples += 1
        if self.recorder is not None:
            self.recorder.truth(s.t_us, s.position_m, s.velocity_m_s, s.q_wxyz)

    def _sched_tick(self, deadline_us: int) -> None:
        link = self.link
        for w in link.rate_warnings.drain():
            r = w.rate
            self.runlog.event("link", Severity.INFO if r.ok else Severity.WARNING,
                              f"{r.name} {'back at' if r.ok else 'arrives at'} {r.measured_hz:.1f} Hz "
                              f"(requested {r.requested_hz:.1f} Hz)")
        tel = self.telemetry.publisher
        if tel is not None:
            tel.publish_sched(self.sched.sched_record(self.vehicle_time_us(),
                                                      1.0 / self.cfg.companion.sched_stats_hz))

    def _progress_tick(self, deadline_us: int) -> None:
        assert self.on_progress is not None and self._parts is not None
        p = self._parts
        st = p.link.status
        h = p.health.summary
        sd = max(h.pos_std_m) if h is not None and h.initialised else math.nan
        d = self.director
        self.on_progress(Progress(self.vehicle_time_us(), d.phase.value, st.mode if st else "",
                                  p.link.state.value, p.estimator.position(), sd, p.health.healthy,
                                  d.active_leg_name))

    # --------------------------------------------------------------------------------------- the log
    def _finish_log(self, report: RunReport, loop_to_vehicle_us: int) -> None:
        rec = self.recorder
        assert rec is not None
        out = report.outcome
        rec.meta.update({
            "config": self.cfg.as_dict(),
            "anchors": [{"id": a.id, "position_m": list(a.position_m)} for a in self.cfg.anchors],
            "legs": out.legs if out is not None else [],
            "flight": {"phase": out.phase.value if out else None, "reason": out.reason if out else "",
                       **{k: getattr(out, k) for k in ("armed_us", "takeoff_done_us", "offboard_us",
                                                       "plan_start_us", "plan_end_us", "landed_us")}}
            if out is not None else {},
            "loop_to_vehicle_us": loop_to_vehicle_us,
            "scheduler": [_snap_dict(s) for s in report.scheduler],
            "counts": report.counts,
            "link_rates": report.link_rates,
            "imu_calibration": self._parts.estimator.imu_calibration.report() if self._parts is not None else None,
        })


def _snap_dict(s: TaskSnapshot) -> dict[str, Any]:
    """Loop-time figures only (deterministic in lockstep): no execution times."""
    return {"name": s.name, "target_rate_hz": s.target_rate_hz, "rate_hz": s.rate_hz,
            "lateness_p50_us": s.lateness_p50_us, "lateness_p99_us": s.lateness_p99_us,
            "lateness_max_us": s.lateness_max_us, "runs": s.runs, "missed": s.missed}


def _leaves(eg: BaseExceptionGroup) -> Sequence[BaseException]:
    out: list[BaseException] = []
    for e in eg.exceptions:
        if isinstance(e, BaseExceptionGroup):
            out += _leaves(e)
        else:
            out.append(e)
    return out


async def run(cfg: RuntimeConfig, link_target: Any, *, stop: asyncio.Event | None = None,
              **kwargs: Any) -> RunReport:
    """Run the companion on ``link_target`` (URL or pipe end) until its flight ends or ``stop`` is set.

    Keyword arguments go to `Companion` (``recorder``, ``failsafe``, ``estimator_factory``,
    ``telemetry_session``, ``fly``, ``on_progress``, ``truth``).
    """
    return await Companion(cfg, **kwargs).run(link_target, stop=stop)
