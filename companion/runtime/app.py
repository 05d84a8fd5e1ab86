"""The companion runtime: one asyncio TaskGroup that closes the loop (issue 5; DESIGN §2–§6).

``await run(cfg, target)`` (or ``Companion(cfg).run(target)``) connects to the vehicle (``target``: a URL
such as ``udpin://0.0.0.0:14540`` or an in-memory pipe end of an embedded SITL), then runs, in **one
TaskGroup**:

========== ========= ===================================================================================
task       rate      what
========== ========= ===================================================================================
telemetry  —         `TelemetryPublisher.serve` (Zenoh session, liveliness, queryables); optional
estimator  every IMU HIGHRES_IMU → ``Ekf.push_imu`` (predict + accelerometer update), after pushing every
                     UWB range received so far (time-aligned by the filter: applied at the first tick at
                     or after their stamp, with ``mm_uwb``'s delay compensation) and the ESC speeds
odometry   30–50 Hz  ODOMETRY (external vision, LOCAL_FRD) with covariances, quality, reset counter
setpoint   50 Hz     SET_POSITION_TARGET_LOCAL_NED: the flight director's leg sampled (p, v, a, yaw)
health     1–10 Hz   ``Ekf.health()``: healthy / flags cached for the state records, est/health, events
state      100 Hz    est/state and the flight log's estimate record (flags incl. link loss, stale IMU)
vehicle    10 Hz     vehicle/status telemetry and log, PX4 mode changes and STATUSTEXTs as events
failsafe   50 Hz     the failsafe's slot (issue 6): builds `FailsafeInputs`, calls the hook if given
sched      1 Hz      sched/stats (rate, lateness p50/p99/max, missed deadlines per task), rate warnings
progress   1 Hz      the caller's progress callback (optional)
flight     —         `FlightDirector.fly` (the body of the group); when it ends the others are cancelled
========== ========= ===================================================================================

Readiness handshakes: the telemetry session is open, the vehicle connected (first HEARTBEAT, bounded by
``connect_timeout_s``) and the estimator task waiting on the IMU queue before the periodic tasks start; the
flight starts last. Every await that talks to the outside has a timeout (commands, connection, telemetry
open/close); cancellation is never swallowed. A task that crashes cancels the group; `run` re-raises its error
unwrapped (one error) or the ExceptionGroup.

Signals the failsafe (issue 6) needs are in `FailsafeInputs`: the estimate, its health (``HealthSummary``),
``positioning_ok``, the link state and heartbeat age, the IMU sample age, the last gyro/accelerometer sample,
armed / in-air; per-task rates and lateness are in `Companion.sched`.

Time: loop time (integer µs, the injectable clock) schedules the tasks; vehicle time (the IMU stamps, and
``link.vehicle_time_us()`` now) stamps the estimate, the ODOMETRY and the flight log.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion.estimation import Ekf, EkfParams, EstimatorConfig, InitParams, Mode, Phase, VehicleParams
from companion.estimation.attitude import quat_to_matrix
from companion.estimation.estimator import Estimate
from companion.estimation.supervisor import Flag, HealthSummary
from companion.link import (
    CommandDenied,
    CommandTimeout,
    ImuSample,
    LandedState,
    LinkConfig,
    LinkState,
    LinkStateChanged,
    NotConnected,
    UwbRange,
    VehicleLink,
)
from companion.runtime.config import RuntimeConfig
from companion.runtime.flight import FlightDirector, FlightOutcome, FlightPhase, Setpoint
from companion.runtime.flightlog import FlightRecorder
from companion.runtime.mission import Leg, leg_coefficients
from companion.runtime.scheduler import Scheduler, TaskSnapshot, loop_now_us
from companion.runtime.truth import TruthSample, TruthTap
from companion.telemetry import (
    EstimatorMode,
    EventRecord,
    HealthRecord,
    ParameterRegistry,
    ParamSpec,
    RangeReason,
    RangeRecord,
    SetpointRecord,
    Severity,
    StateFlag,
    TelemetryPublisher,
    TrajectoryRecord,
    VehicleRecord,
    enum_from_name,
    state_record_from_estimate,
)
from companion.telemetry import LandedState as TLanded
from companion.telemetry import LinkState as TLink
from uwbproto import mavlink as M

__all__ = ["Companion", "run", "RunReport", "FailsafeInputs", "FailsafeHook", "Progress", "VehicleNotFound",
           "make_estimator"]

log = logging.getLogger("companion.runtime")

ODOMETRY_MAX_AGE_US = 100_000  # an estimate older than this is not sent (the IMU stopped)
VEHICLE_HZ = 10.0
BATCH = 32  # IMU samples processed before the estimator task yields
INCONSISTENT_HOLD_S = 2.0  # the estimator's INCONSISTENT flag makes the estimate unhealthy after this long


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
TOUCHDOWN_MARGIN_M = 0.05  # landing: estimate within this of the take-off height = on the floor
_UNHEALTHY = {Flag.NOT_INITIALISED.value, Flag.DEGRADED_GEOMETRY.value, Flag.NO_RANGES.value,
              Flag.INCONSISTENT.value, Flag.REJECTING.value}
_PHASE_CODE = {Phase.UNINITIALISED: 0, Phase.GROUND: 1, Phase.FLIGHT: 2}
_LINK_CODE = {LinkState.SEARCHING: 0, LinkState.CONNECTED: 1, LinkState.LOST: 2}


class VehicleNotFound(ConnectionError):
    """No autopilot HEARTBEAT arrived within ``connect_timeout_s``."""


@dataclass(frozen=True, slots=True)
class FailsafeInputs:
    """The signals the failsafe task (issue 6) runs on, taken at vehicle time ``t_us``.

    ``positioning_ok``: the estimate is initialised, healthy (UWB ranges fused, consistent), fresh (IMU within
    ``imu_stale_s``) and the vehicle link is up — the [P4] "position feedback loop" is closed.
    """

    t_us: int
    estimate: Estimate | None
    health: HealthSummary | None
    healthy: bool
    positioning_ok: bool
    link_state: LinkState
    heartbeat_age_s: float
    imu_age_s: float
    gyro_flu_rad_s: tuple[float, float, float]
    accel_flu_m_s2: tuple[float, float, float]
    armed: bool
    in_air: bool
    #: age of the last valid UWB range (vehicle time now − its stamp), s; inf before the first (issue 6)
    uwb_age_s: float = math.inf


class FailsafeHook(Protocol):
    """The failsafe (issue 6) plugs in here: ``step`` runs in the ``failsafe`` task at ``failsafe_hz``.

    Optional members the runtime uses when the hook has them (`companion.failsafe_runtime.FailsafeTask` has
    all): ``stream_rates_hz`` (extra MAVLink streams to request), ``attach(companion)`` (once, when the
    vehicle is connected), ``serve()`` (a coroutine run in the TaskGroup), ``on_imu(sample, esc)`` (every
    IMU sample, with the ESC sample pushed with it or None), ``owns_setpoints`` (True: the setpoint task
    sends nothing), ``landed`` (True: its landing ended and the motors are cut; the estimator goes to its
    ground model), ``ground_commands(commands)`` (wraps the Zenoh ``cmd/*`` handlers), ``takes_landing()``
    (the flight director hands its landing over).
    """

    def step(self, inputs: FailsafeInputs) -> None: ...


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


def make_estimator(cfg: RuntimeConfig) -> Ekf:
    """The estimator of the configured backend: ``python`` is `companion.estimation.Ekf`; ``c`` is
    `firmware_port.backend.CEkf`, the C99 float32 port with the same interface (EKF only, not the UKFA)."""
    backend = cfg.companion.estimator
    if backend not in ("python", "c"):  # pragma: no cover - validated by the config
        raise ValueError(f"estimator backend {backend!r} is not available")
    v = cfg.vehicle
    vehicle = VehicleParams(mass_kg=v.mass_kg, kappa_f_N_s2=v.kappa_f_N_s2, kappa_perp=v.kappa_perp,
                            kappa_par=v.kappa_par, n_rotors=v.n_rotors)
    ekf = EkfParams(mode=Mode(cfg.estimator.mode), vehicle=vehicle)
    init = InitParams(yaw_prior_rad=cfg.estimator.yaw_prior_rad)
    anchors = [a.position_m for a in cfg.anchors]
    config = EstimatorConfig(ekf=ekf, init=init, anchors_W_m=anchors)
    if backend == "c":
        from firmware_port.backend import CEkf  # only when selected: the host library is loaded on import

        return CEkf(config, filter=cfg.estimator.filter, record_ranges=True)  # type: ignore[return-value]
    return Ekf(config, filter=cfg.estimator.filter, record_ranges=True)


def link_config(cfg: RuntimeConfig, extra_streams_hz: dict[str, float] | None = None) -> LinkConfig:
    """The link's configuration; ``extra_streams_hz``: streams a failsafe hook asks for (issue 6)."""
    ls = cfg.link
    return LinkConfig(
        system_id=ls.system_id, component_id=ls.component_id,
        target_system=ls.target_system or None,
        stream_rates_hz={"HIGHRES_IMU": ls.imu_rate_hz, "ESC_STATUS": ls.esc_rate_hz, "ATTITUDE": 50.0,
                         "LOCAL_POSITION_NED": 30.0, "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0,
                         **(extra_streams_hz or {})},
        expected_rates_hz={"UWB_RANGE": ls.uwb_rate_hz} if ls.uwb_rate_hz > 0 else {},
        odometry_frame=M.MAV_FRAME_LOCAL_FRD if ls.odometry_frame == "frd" else M.MAV_FRAME_LOCAL_NED)


class Companion:
    """The runtime (see the module docstring). One instance per run.

    Parameters
    ----------
    cfg : RuntimeConfig
    recorder : FlightRecorder, optional — collects the flight log (the caller saves it)
    failsafe : FailsafeHook, optional — stepped by the ``failsafe`` task
    telemetry_session : zenoh.Session, optional — an open session to publish on (lockstep runs open it before
        virtual time starts); None opens one from ``cfg.telemetry`` when ``cfg.companion.telemetry``
    fly : bool — run the flight director (False: estimate and stream only, until ``stop``)
    on_progress : callable(Progress), optional — called at ``progress_hz``
    truth : bool — decode the simulator's ground truth (HIL_STATE_QUATERNION) into the log when present
    """

    def __init__(self, cfg: RuntimeConfig, *, recorder: FlightRecorder | None = None,
                 failsafe: FailsafeHook | None = None, telemetry_session: Any = None, fly: bool = True,
                 on_progress: Callable[[Progress], None] | None = None, progress_hz: float = 1.0,
                 truth: bool = True) -> None:
        self.cfg = cfg
        self.recorder = recorder
        self.failsafe = failsafe
        self.fly = fly
        self.on_progress = on_progress
        self.progress_hz = progress_hz
        self.truth = truth
        self.command_timeout_s = cfg.companion.command_timeout_s
        self.sched = Scheduler()
        self.est = make_estimator(cfg)
        self.anchor_index = {a.id: i for i, a in enumerate(cfg.anchors)}
        self.director = FlightDirector(cfg.flight, self)
        self.link: Any = None
        self.tel: TelemetryPublisher | None = None
        self._tel_session = telemetry_session
        self.health: HealthSummary | None = None
        self.healthy = False
        self.failsafe_inputs: FailsafeInputs | None = None
        self.counts: dict[str, int] = {}
        self.events: list[dict[str, Any]] = []
        self.est_restarts = 0
        self._health_flags = StateFlag(0)
        self._last_imu: ImuSample | None = None
        self._last_imu_loop_us: int | None = None
        self._last_index: int | None = None
        self._pending_esc: Any = None
        self._rotor_w = [0.0] * cfg.vehicle.n_rotors
        self._gate_nis = self.est.params.uwb_gate_nis
        self._mode_name = ""
        self._last_text_drops = 0
        self._vehicle_pos = (math.nan, math.nan, math.nan)
        self._prev_link = LinkState.SEARCHING
        self._was_connected = False
        self._started_us = 0
        self._tap: TruthTap | None = None
        #: loop time at which the run ended (before the shutdown); None while running
        self.finished_us: int | None = None
        self.truth_samples = 0
        self._ok_prev: bool | None = None
        self._inconsistent = FlagHold(Flag.INCONSISTENT.value, INCONSISTENT_HOLD_S)
        self._armed_prev = False
        self.ground_z_m: float | None = None
        self._landed_override: bool | None = None
        self._last_range_t_us: int | None = None  # the last valid UWB range (issue 6: UWB positioning lost)
        #: rotor spin signs σ_i; when set (by the failsafe, issue 6) the estimator gets the air-relative rotor
        #: speeds | |Ω_i| + σ_i r | instead of the ESCs' body-relative |Ω_i| (module docstring of _push_esc)
        self.rotor_spin: tuple[int, ...] | None = None
        self._fs_on_imu = getattr(failsafe, "on_imu", None)
        lim = cfg.telemetry.rates.state_hz
        self._state_unlimited = lim == 0 or lim >= cfg.companion.state_hz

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
        extra = getattr(self.failsafe, "stream_rates_hz", None)
        async with VehicleLink.connect(target, config=link_config(cfg, extra)) as link:
            self.link = link
            self._started_us = loop_now_us()
            if self.truth and self.recorder is not None:
                self._tap = TruthTap(self._on_truth)
                self._tap.install(link)
            link.on_state_change(self._on_link_state)
            async with asyncio.TaskGroup() as tg:
                tasks: list[asyncio.Task[Any]] = []
                if cfg.companion.telemetry:
                    self.tel = self._make_publisher()
                    ready = asyncio.Event()
                    tasks.append(tg.create_task(self.tel.serve(ready), name="telemetry"))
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
                    tasks.append(tg.create_task(self._request_origin(), name="origin"))
                if hasattr(self.failsafe, "attach"):  # issue 6: the failsafe sees the connected link
                    self.failsafe.attach(self)  # type: ignore[union-attr]
                if hasattr(self.failsafe, "serve"):
                    tasks.append(tg.create_task(self.failsafe.serve(), name="failsafe-commands"))  # type: ignore
                ready = asyncio.Event()
                tasks.append(tg.create_task(self._estimator_loop(ready), name="estimator"))
                await ready.wait()
                c = cfg.companion
                periodic: list[tuple[str, float, Any]] = [
                    ("odometry", c.odometry_hz, self._odometry_tick),
                    ("setpoint", c.setpoint_hz, self._setpoint_tick),
                    ("health", c.health_hz, self._health_tick),
                    ("state", c.state_hz, self._state_tick),
                    ("vehicle", VEHICLE_HZ, self._vehicle_tick),
                    ("sched", c.sched_stats_hz, self._sched_tick),
                ]
                if c.failsafe_hz > 0:
                    periodic.append(("failsafe", c.failsafe_hz, self._failsafe_tick))
                if self.on_progress is not None:
                    periodic.append(("progress", self.progress_hz, self._progress_tick))
                for name, hz, body in periodic:
                    ready = asyncio.Event()
                    tasks.append(tg.create_task(self.sched.run_periodic(name, hz, body, ready=ready),
                                                name=name))
                    await ready.wait()
                self.event("runtime", Severity.INFO, f"running: vehicle {link.target_system}, "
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
                    health = self.est.health()
                    offset = self.vehicle_time_us() - ended
                    for t in tasks:
                        t.cancel()
        report = RunReport(outcome, list(self.events), counts, totals, self._started_us, ended,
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
            self.event("flight", Severity.INFO if out.ok else Severity.WARNING,
                       f"flight ended: {out.phase.value}{': ' + out.reason if out.reason else ''}")
            return out
        if flight_task is not None:
            self.event("runtime", Severity.NOTICE, f"stopped during {self.director.phase.value}")
            self.director.outcome.phase = self.director.phase
            return self.director.outcome
        return None

    def _make_publisher(self) -> TelemetryPublisher:
        c = self.cfg
        params = ParameterRegistry([
            ParamSpec("estimator/backend", c.companion.estimator, read_only=True),
            ParamSpec("estimator/mode", c.estimator.mode, read_only=True),
            ParamSpec("companion/odometry_hz", float(c.companion.odometry_hz), unit="Hz", read_only=True),
            ParamSpec("companion/setpoint_hz", float(c.companion.setpoint_hz), unit="Hz", read_only=True),
            ParamSpec("flight/pattern", c.flight.pattern, read_only=True),
        ])

        async def land(_args: dict[str, Any]) -> dict[str, Any]:
            self.director.request_land()
            return {"phase": self.director.phase.value}

        commands: dict[str, Any] = {"land": land}
        if hasattr(self.failsafe, "ground_commands"):  # issue 6: the ground command stream (+ cmd/heartbeat)
            commands = self.failsafe.ground_commands(commands)  # type: ignore[union-attr]
        return TelemetryPublisher(c.telemetry, params=params, commands=commands,
                                  clock_us=self.vehicle_time_us, session=self._tel_session)

    # ----------------------------------------------------------------------------------- helpers
    def vehicle_time_us(self) -> int:
        """Vehicle time now (µs; loop time before the first IMU sample)."""
        link = self.link
        t = link.vehicle_time_us() if link is not None else None
        return int(t) if t is not None else loop_now_us()

    def count(self, key: str, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    def event(self, source: str, severity: int, text: str) -> None:
        t = self.vehicle_time_us()
        self.events.append({"t_us": t, "source": source, "severity": int(severity), "text": text})
        if self.recorder is not None:
            self.recorder.event(t, source, int(severity), text)
        if self.tel is not None:
            self.tel.publish_event(EventRecord(t, Severity(int(severity)), source[:32], text[:1024]))
        line = text if text.startswith(f"{source}: ") else f"{source}: {text}"  # "failsafe: ..." texts once
        (log.warning if severity <= Severity.WARNING else log.info)("%s", line)

    def estimate_position(self) -> tuple[float, float, float] | None:
        st = self.est.state
        if st is None:
            return None
        x = st.x
        return (float(x[0]), float(x[1]), float(x[2]))

    def estimate_ok(self) -> bool:
        return self.healthy and self.est.state is not None

    def failsafe_takes_landing(self) -> bool:
        """The flight director asks before NAV_LAND: True if the failsafe lands the vehicle (issue 6)."""
        fn = getattr(self.failsafe, "takes_landing", None)
        return bool(fn()) if fn is not None else False

    def send_setpoint_now(self) -> None:
        """Send the director's setpoint at once (the failsafe hands the setpoint stream back, issue 6)."""
        self._setpoint_tick(loop_now_us())

    def imu_age_us(self, now_us: int | None = None) -> int | None:
        if self._last_imu_loop_us is None:
            return None
        return (loop_now_us() if now_us is None else now_us) - self._last_imu_loop_us

    def reset_counter(self) -> int:
        return sum(self.est.monitor.resets.values()) + self.est_restarts

    def count_summary(self) -> dict[str, Any]:
        link = self.link
        h = self.est.health()
        out: dict[str, Any] = {
            "runtime": dict(sorted(self.counts.items())),
            "estimator_accepted": dict(h.accepted), "estimator_rejected": dict(sorted(h.rejected.items())),
            "estimator_resets": dict(sorted(h.resets.items())), "estimator_restarts": self.est_restarts,
        }
        if link is not None:
            out["link_rejected"] = dict(sorted(link.stats.rejected().items()))
            out["link_queue_drops"] = {k: v for k, v in link.queue_drops().items() if v}
            out["link_time_resets"] = link.stats.time_resets
            out["link_frames"] = link.stats.rx_frames
        if self._tap is not None:
            out["truth_samples"] = self._tap.samples
        return out

    # ----------------------------------------------------------------------------------- link events
    def _on_link_state(self, ev: LinkStateChanged) -> None:
        if ev.state == LinkState.LOST:
            age = (ev.t_us - (ev.last_heartbeat_us or ev.t_us)) / 1e6
            self.event("link", Severity.CRITICAL,
                       f"vehicle link lost: no HEARTBEAT for {age:.1f} s; estimate flagged")
        elif ev.state == LinkState.CONNECTED:
            if ev.previous == LinkState.LOST:
                self.event("link", Severity.NOTICE, "vehicle link back: estimator resumes")
            else:
                self.event("link", Severity.INFO, f"vehicle {ev.sysid} connected")
        self._prev_link = ev.state

    async def _request_origin(self) -> None:
        """GPS_GLOBAL_ORIGIN once (the ground-truth tap needs it); quietly gives up if PX4 refuses."""
        for _ in range(3):
            if self._tap is None or self._tap.origin is not None:
                return
            try:
                async with asyncio.timeout(self.command_timeout_s):
                    await self.link.request_message(49)
            except (CommandDenied, CommandTimeout, NotConnected, TimeoutError):
                pass
            await asyncio.sleep(1.0)

    def _on_truth(self, s: TruthSample) -> None:
        self.truth_samples += 1
        if self.recorder is not None:
            self.recorder.truth(s.t_us, s.position_m, s.velocity_m_s, s.q_wxyz)

    # ------------------------------------------------------------------------------------- estimator
    async def _estimator_loop(self, ready: asyncio.Event) -> None:
        q = self.link.imu
        meter = self.sched.event_task("estimator", self.cfg.link.imu_rate_hz)
        period = meter.period_us
        perf = time.perf_counter_ns
        link = self.link
        ready.set()
        while True:
            s: ImuSample | None = await q.get()
            n = 0
            while s is not None:
                t0 = perf()
                self._tick(s)
                now = loop_now_us()
                vt = link.vehicle_time_us()
                late = vt - s.t_us if vt is not None else 0
                if late > period:
                    meter.miss()
                meter.record(late, perf() - t0, now)
                n += 1
                if n >= BATCH:
                    await asyncio.sleep(0)  # a backlog: let the other tasks run (style §8 item 12)
                    n = 0
                s = q.get_nowait()

    def _tick(self, s: ImuSample) -> None:
        est = self.est
        link = self.link
        if est.t_us is not None and s.t_us < est.t_us - 1_000_000:
            self._restart_estimator(f"vehicle clock went back {(est.t_us - s.t_us) / 1e6:.1f} s (reboot?)")
            est = self.est
        if self._last_index is not None and s.index > self._last_index + 1:
            self.count("imu_dropped_in_queue", s.index - self._last_index - 1)
        self._last_index = s.index
        last = self._last_imu
        if last is not None and s.t_us - last.t_us > 1_500_000 / self.cfg.link.imu_rate_hz:
            self.count("imu_gaps")
        for u in link.uwb.drain():
            self._push_range(u)
        e = self._pending_esc or link.esc.get_nowait()
        esc_pushed = None
        if e is not None:
            if e.t_us <= s.t_us:
                self._push_esc(e)
                self._pending_esc = None
                esc_pushed = e
            else:
                self._pending_esc = e
        if not est.push_imu(s.t_us, s.gyro_flu_rad_s, s.accel_flu_m_s2):
            self.count("imu_rejected")
        rr = est.range_record
        if rr:
            tel = self.tel
            if tel is not None:
                gate = self._gate_nis
                for (t_r, anchor, r, ok, nu, S, reason) in rr:
                    tr = nu * nu / S / gate if S > 0 and math.isfinite(nu) else math.nan
                    tel.publish_range(RangeRecord(t_r, anchor, r, nu, S, tr, ok,
                                                  enum_from_name(RangeReason, reason, RangeReason.OTHER)))
            rr.clear()
        self._last_imu = s
        self._last_imu_loop_us = loop_now_us()
        if self._fs_on_imu is not None:  # issue 6: the propeller-loss detector runs at the IMU rate
            self._fs_on_imu(s, esc_pushed)

    def _push_range(self, u: UwbRange) -> None:
        if u.invalid:
            self.count("uwb_invalid")
            return
        idx = self.anchor_index.get(u.anchor_id)
        if idx is None:
            self.count("uwb_unknown_anchor")
            return
        if u.nlos_suspected:
            self.count("uwb_nlos_flagged")  # fused: the Mahalanobis gate decides
        self._last_range_t_us = u.t_us
        self.est.push_range(u.t_us, idx, u.range_m)  # rejections are counted by the estimator

    def _push_esc(self, e: Any) -> None:
        """The ESC speeds into the estimator's rotor input. Thrust follows the *air-relative* speed s = Ω + r
        (spec/failsafe.md §1.3); the ESCs report the body-relative |Ω|. With ``rotor_spin`` known (issue 6)
        the estimator gets | |Ω_i| + σ_i r |: the same in normal flight (r ≈ 0), but spinning at 20 rad/s
        after a propeller loss the body-relative speeds overstate the thrust by 4 % (measured: +0.3 m height
        bias of the estimate and a 0.7 m sag of the relaxed hover)."""
        n = len(self._rotor_w)
        spin = self.rotor_spin
        last = self._last_imu
        r = last.gyro_flu_rad_s[2] if spin is not None and last is not None else 0.0
        for k, w in enumerate(e.omega_rad_s):
            i = e.first_index + k
            if i < n:
                self._rotor_w[i] = abs(w) if spin is None or w == 0.0 else abs(abs(w) + spin[i] * r)
        if not self.est.push_esc(e.t_us, self._rotor_w):
            self.count("esc_rejected")

    def _restart_estimator(self, why: str) -> None:
        self.est = make_estimator(self.cfg)
        self.est_restarts += 1
        self._pending_esc = None
        self.event("estimator", Severity.WARNING, f"estimator restarted: {why}")

    # ------------------------------------------------------------------------------------- periodic
    def _flags(self, now_us: int) -> tuple[StateFlag, bool]:
        f = self._health_flags
        stale = False
        age = self.imu_age_us(now_us)
        if age is None or age > self.cfg.companion.imu_stale_s * 1e6:
            f |= StateFlag.IMU_STALE
            stale = True
        if self.link.state != LinkState.CONNECTED:
            f |= StateFlag.VEHICLE_LINK_LOST
            stale = True
        if self.est.phase is Phase.FLIGHT:
            f |= StateFlag.IN_FLIGHT
        if self.est.state is not None:
            f |= StateFlag.INITIALISED
        else:
            f &= ~StateFlag.INITIALISED
        if self.healthy and not stale and self.est.state is not None:
            f |= StateFlag.HEALTHY
        else:
            f &= ~StateFlag.HEALTHY
        return f, not stale

    def _odometry_tick(self, deadline_us: int) -> None:
        link = self.link
        e = self.est.estimate()
        if e is None:
            self.count("odometry_no_estimate")
            return
        if link.state != LinkState.CONNECTED:
            self.count("odometry_link_down")
            return
        vt = self.vehicle_time_us()
        age = vt - e.t_us
        if age > ODOMETRY_MAX_AGE_US:
            self.count("odometry_stale")
            return
        P = e.P
        R = quat_to_matrix(e.q_WB)
        Pv = R @ P[3:6, 3:6] @ R.T
        flags, fresh = self._flags(loop_now_us())
        quality = self._quality(e) if (flags & StateFlag.HEALTHY) else 0
        last = self._last_imu
        gyro = last.gyro_flu_rad_s if last is not None else None
        link.send_odometry(e.t_us, e.pos_W_m.tolist(), e.q_WB.tolist(), velocity_enu_m_s=e.vel_W_m_s.tolist(),
                           omega_flu_rad_s=gyro, position_var_enu_m2=[P[0, 0], P[1, 1], P[2, 2]],
                           attitude_var_flu_rad2=[P[6, 6], P[7, 7], P[8, 8]],
                           velocity_var_m2_s2=[Pv[0, 0], Pv[1, 1], Pv[2, 2]],
                           reset_counter=self.reset_counter() & 0xFF, quality=quality)
        self.count("odometry_sent")
        if self.recorder is not None:
            self.recorder.odometry(vt, age)

    @staticmethod
    def _quality(e: Estimate) -> int:
        """ODOMETRY quality 1..100 from the position standard deviation (100 at ≤ 1 cm, 1 at ≥ 1 m)."""
        sd = math.sqrt(max(float(e.P[0, 0]), float(e.P[1, 1]), float(e.P[2, 2]), 0.0))
        return int(max(1, min(100, round(100.0 * (1.0 - (sd - 0.01) / 0.99)))))

    def _setpoint_tick(self, deadline_us: int) -> None:
        if not self.fly:
            return  # estimation only: the companion does not command the vehicle
        if getattr(self.failsafe, "owns_setpoints", False):
            return  # issue 6: the failsafe commands the vehicle (rates + thrust or per-motor thrust)
        sp: Setpoint | None = self.director.setpoint(loop_now_us())
        if sp is None or self.link.state != LinkState.CONNECTED:
            return
        self.link.send_position_target(position_enu_m=sp.position_m, velocity_enu_m_s=sp.velocity_m_s,
                                       acceleration_enu_m_s2=sp.acceleration_m_s2, yaw_enu_rad=sp.yaw_rad)
        vt = self.vehicle_time_us()
        rp, rv, ra = sp.reference
        if self.recorder is not None:
            self.recorder.setpoint(vt, rp, rv, ra, sp.yaw_rad, sp.leg)
        if self.tel is not None:
            self.tel.publish_setpoint(SetpointRecord(vt, sp.position_m, sp.velocity_m_s, sp.acceleration_m_s2,
                                                     sp.yaw_rad, math.nan, sp.segment_id))

    def on_leg(self, leg: Leg, start_us: int, segment_id: int) -> None:
        """A new leg became active (called by the director from the setpoint task)."""
        if self.tel is not None:
            offset = self.vehicle_time_us() - loop_now_us()
            self.tel.publish_trajectory(TrajectoryRecord(
                start_us + offset, leg.duration_s, leg_coefficients(leg.trajectory), leg.yaw_rad, segment_id,
                leg.index, leg.count, leg.kind))

    def _health_tick(self, deadline_us: int) -> None:
        h = self.est.health()
        self.health = h
        self._health_flags = StateFlag.from_names(h.flags)
        now = loop_now_us()
        age = self.imu_age_us(now)
        fresh = age is not None and age <= self.cfg.companion.imu_stale_s * 1e6 \
            and self.link.state == LinkState.CONNECTED
        self.healthy = self._runtime_healthy(h, now)
        ok = self.healthy and fresh
        if ok != self._ok_prev:
            reasons = [] if fresh else ["IMU stale" if self.link.state == LinkState.CONNECTED
                                        else "vehicle link lost"]
            why = ", ".join(reasons + list(h.flags))
            if ok:
                self.event("estimator", Severity.INFO, "estimate healthy")
            elif self._ok_prev is not None:
                self.event("estimator", Severity.WARNING, f"estimate unhealthy: {why or 'not initialised'}")
            self._ok_prev = ok
        if self.tel is not None:
            self.tel.publish_health(HealthRecord.from_summary(h))
        if self.recorder is not None:
            self.recorder.health(self.vehicle_time_us(), ok, h.active_anchors, h.range_nis_mean)

    def _runtime_healthy(self, h: HealthSummary, now_us: int) -> bool:
        """`HealthSummary.healthy`, except that INCONSISTENT counts only once it has lasted
        ``INCONSISTENT_HOLD_S``: the estimator's running NIS mean includes *gated* ranges, so one correctly
        rejected 50 m outlier raised the flag for about a second (README, "INCONSISTENT counts only after 2 s")."""
        if not h.initialised:
            self._inconsistent.reset()
            return False
        return not (_UNHEALTHY & self._inconsistent.apply(set(h.flags), now_us))

    def _state_tick(self, deadline_us: int) -> None:
        e = self.est.estimate()
        if e is None:
            return
        flags, _ = self._flags(loop_now_us())
        last = self._last_imu
        gyro = last.gyro_flu_rad_s if last is not None else (0.0, 0.0, 0.0)
        h = self.health
        rec = state_record_from_estimate(e, omega_rad_s=gyro, flags=flags,
                                         anchors_active=h.active_anchors if h is not None else 0,
                                         mode=enum_from_name(EstimatorMode, self.cfg.estimator.mode,
                                                             EstimatorMode.UNKNOWN))
        if self.recorder is not None:
            self.recorder.estimate(e.t_us, rec.position_m, rec.velocity_m_s, rec.q_wxyz, rec.cov_diag,
                                   int(flags), _PHASE_CODE[e.phase], self.vehicle_time_us())
        if self.tel is not None:
            # the state task is the rate source (loop clock); the publisher's own limit runs on record time
            # (filter time), which drifts from the loop clock on a vehicle slower than real time
            self.tel.publish(rec, force=self._state_unlimited)

    def _vehicle_tick(self, deadline_us: int) -> None:
        link = self.link
        st = link.status
        lp = link.local_position.get_nowait()
        if lp is not None:
            self._vehicle_pos = lp.position_enu_m
        for txt in link.statustext.drain():
            self.event("vehicle", txt.severity, txt.text.strip())
        vt = self.vehicle_time_us()
        if st is None:
            return
        self._ground_phase(st)
        if st.mode != self._mode_name:
            self.event("vehicle", Severity.INFO, f"PX4 mode {st.mode}{' (armed)' if st.armed else ''}")
            self._mode_name = st.mode
        hb = link.core.last_heartbeat_us
        hb_age = (loop_now_us() - hb) / 1e6 if hb is not None else math.inf
        code = _LINK_CODE[link.state]
        if self.tel is not None:
            self.tel.publish_vehicle(VehicleRecord(
                time_us=vt, armed=st.armed, custom_mode=st.custom_mode,
                landed_state=enum_from_name(TLanded, st.landed_state.name, TLanded.UNDEFINED),
                link_state=TLink.CONNECTED if code == 1 else (TLink.LOST if code == 2 else TLink.UNKNOWN),
                system_status=st.system_status, battery_voltage_v=st.battery_voltage_v,
                battery_remaining=st.battery_remaining, heartbeat_age_s=hb_age, system_id=st.sysid))
            self.tel.set_status(flight=self.director.phase.value, link=link.state.value, mode=st.mode)
        if self.recorder is not None:
            self.recorder.vehicle(vt, st.custom_mode, st.armed, int(st.landed_state), code, self._vehicle_pos)

    def _ground_phase(self, st: Any) -> None:
        """Tell the estimator when the vehicle is on the floor during a landing.

        The flight model (6.9) has no ground reaction: a vehicle resting on the floor with 97 % hover thrust
        looks to it like one sinking at 0.2 m/s (thrust deficit against drag), and PX4 — flying on that
        velocity — keeps the hover thrust, so neither the estimator's thrust-based ground detection nor PX4's
        land detector ever fires. During PX4's landing (MAV_LANDED_STATE LANDING) an estimate within
        ``TOUCHDOWN_MARGIN_M`` of the height at arming is a touchdown: ``Ekf.set_landed(True)`` (ground model,
        zero-velocity updates) until PX4 takes off again. Disarming (after a landing, or the failsafe's kill after
        its crash landing) is a touchdown too, until the next arming: the stopped rotors would otherwise leave the
        estimator integrating a free fall for the thrust-based detection's hold time (0.5 s, ≈ 1.3 m).
        Otherwise automatic (thrust-based).
        """
        armed = bool(st.armed)
        was_armed = self._armed_prev
        pos = self.estimate_position()
        if armed and not was_armed and pos is not None:
            self.ground_z_m = pos[2]
        self._armed_prev = armed
        want: bool | None = None
        if armed and getattr(self.failsafe, "landed", False):
            want = True  # the failsafe's landing ended and it cut the motors
        elif not armed:
            if was_armed or self._landed_override:
                want = True  # disarmed (a landing, or the failsafe's kill): the motors are stopped
        elif not was_armed:
            want = None  # armed: automatic again (liftoff by thrust)
        elif st.landed_state == LandedState.LANDING:
            touch = pos is not None and self.ground_z_m is not None \
                and pos[2] <= self.ground_z_m + TOUCHDOWN_MARGIN_M
            if touch or self._landed_override:
                want = True
        elif st.landed_state == LandedState.ON_GROUND and self._landed_override:
            want = True  # landed, not yet disarmed
        if want != self._landed_override:
            self._landed_override = want
            self.est.set_landed(want)
            if want:
                self.event("estimator", Severity.INFO, "touchdown: estimator in ground mode" if armed
                           else "disarmed: estimator in ground mode")

    def _failsafe_tick(self, deadline_us: int) -> None:
        link = self.link
        now = loop_now_us()
        flags, fresh = self._flags(now)
        last = self._last_imu
        st = link.status
        hb = link.core.last_heartbeat_us
        age = self.imu_age_us(now)
        vt = self.vehicle_time_us()
        uwb_age = (vt - self._last_range_t_us) / 1e6 if self._last_range_t_us is not None else math.inf
        inputs = FailsafeInputs(
            t_us=vt, estimate=self.est.estimate(), health=self.health,
            healthy=self.healthy, positioning_ok=bool(flags & StateFlag.HEALTHY),
            link_state=link.state, heartbeat_age_s=(now - hb) / 1e6 if hb is not None else math.inf,
            imu_age_s=age / 1e6 if age is not None else math.inf,
            gyro_flu_rad_s=last.gyro_flu_rad_s if last is not None else (math.nan,) * 3,  # type: ignore[arg-type]
            accel_flu_m_s2=last.accel_flu_m_s2 if last is not None else (math.nan,) * 3,  # type: ignore[arg-type]
            armed=bool(st is not None and st.armed), in_air=bool(st is not None and st.in_air),
            uwb_age_s=uwb_age)
        self.failsafe_inputs = inputs
        if self.failsafe is not None:
            self.failsafe.step(inputs)

    def _sched_tick(self, deadline_us: int) -> None:
        for w in self.link.rate_warnings.drain():
            r = w.rate
            self.event("link", Severity.INFO if r.ok else Severity.WARNING,
                       f"{r.name} {'back at' if r.ok else 'arrives at'} {r.measured_hz:.1f} Hz "
                       f"(requested {r.requested_hz:.1f} Hz)")
        if self.tel is not None:
            self.tel.publish_sched(self.sched.sched_record(self.vehicle_time_us(),
                                                           1.0 / self.cfg.companion.sched_stats_hz))

    def _progress_tick(self, deadline_us: int) -> None:
        assert self.on_progress is not None
        st = self.link.status
        h = self.health
        pos = self.estimate_position()
        sd = max(h.pos_std_m) if h is not None and h.initialised else math.nan
        d = self.director
        leg = d.legs[d._active].name if d.phase == FlightPhase.PLAN and 0 <= d._active < len(d.legs) else ""
        self.on_progress(Progress(self.vehicle_time_us(), d.phase.value, st.mode if st else "",
                                  self.link.state.value, pos, sd, self.healthy, leg))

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
        })


def _snap_dict(s: TaskSnapshot) -> dict[str, Any]:
    """Loop-time figures only (deterministic in lockstep): no execution times."""
    return {"name": s.name, "target_rate_hz": s.target_rate_hz, "rate_hz": s.rate_hz,
            "lateness_p50_us": s.lateness_p50_us, "lateness_p99_us": s.lateness_p99_us,
            "lateness_max_us": s.lateness_max_us, "runs": s.runs, "missed": s.missed}


def _leaves(eg: BaseExceptionGroup) -> list[BaseException]:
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

    Keyword arguments go to `Companion` (``recorder``, ``failsafe``, ``telemetry_session``, ``fly``,
    ``on_progress``, ``truth``).
    """
    return await Companion(cfg, **kwargs).run(link_target, stop=stop)
