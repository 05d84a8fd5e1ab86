"""The failsafe task: the cores of `companion.failsafe` wired into the runtime (`companion.runtime.app`).

`FailsafeTask` is the runtime's `FailsafePort` (``Companion(cfg, failsafe=FailsafeTask(fs_cfg))``); it sees the
runtime only through the `FailsafeHost` given to ``attach``. The runtime drives it through five calls (all on its
one event loop, no threads):

=================== ================ ======================================================================
call                when             what
=================== ================ ======================================================================
``attach(host)``    link connected   installs the SERVO_OUTPUT_RAW decoder, builds the parameter sets and
                                     the relaxed-hover table, checks ``companion.failsafe_hz == rate_hz``
``serve()``         in the TaskGroup the failsafe's commands that need an ACK (OFFBOARD on take-over, the
                                     mode back on hand-back, force-disarm = kill), from a bounded queue
``on_imu(s, esc)``  every IMU sample gyro-bias calibration at rest; the propeller-loss detector at
                                     ``detector_hz`` (every n-th sample) with the commanded motor speeds;
                                     ``on_imu_block(samples, escs)``: the same for the estimator task's block
``step(inputs)``    ``rate_hz``      [P4] lateral estimator (EKF updates at ``update_hz`` with delay
                                     compensation), supervisor, the active controller's command, timeline
``ground_commands`` telemetry open   wraps the Zenoh ``cmd/*`` handlers (adds ``cmd/heartbeat``): the
                                     ground command stream (`companion.failsafe_runtime.ground`)
=================== ================ ======================================================================

plus three queries: ``owns_setpoints`` (the setpoint task pauses while the failsafe commands the vehicle),
``landed`` (its landing ended, motors cut: the estimator's ground model) and ``takes_landing()`` (the flight
director hands its landing to the relaxed controller after a propeller loss).

**Trigger mapping** (docs/failsafe.md §6): the thesis' *motion capture lost* = UWB positioning lost (no range
for ``uwb_timeout_s``) or the estimate unhealthy (`FailsafeInputs.positioning_ok`: initialised, healthy, IMU
fresh, link up); *command channel* = the ground command stream (action ``emergency`` only; ``land`` and
``report`` are handled here, outside the supervisor); *data channel* = the EKF → onboard-estimator update
stream (an estimate newer than the last one); *propeller lost* = the detector's set.

**Outputs by controller**: NORMAL — nothing (the flight director's setpoints); NORMAL_LANDING — the director
lands (PX4 NAV_LAND); EMERGENCY_HOVER / _DESCENT — SET_ATTITUDE_TARGET body rates (FLU → FRD in the link) and
thrust ``m c / thrust_full`` every tick; RELAXED_HOVER / _DESCENT — MOTOR_THRUST_SETPOINT per-motor thrust (N)
every tick; MOTORS_OFF — zero per-motor thrust every tick and one force-disarm (kill). The first failsafe
command switches PX4 to OFFBOARD if it is not (take-off, landing, hold); hand-back resumes the director's
setpoints at once and restores the mode the failsafe left.

**Inputs of the [P4] estimator** per tick: the raw gyro (calibrated bias subtracted inside), the model
angular acceleration (4.17) from the commanded motor forces — PX4's actuator outputs, lagged by the motor
time constant — or, without actuator outputs, the rate-loop model (4.26) of the commanded rates; the
collective c: the commanded one in an emergency state, Σf/m of the actuator outputs otherwise.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from companion.estimation.attitude import quat_to_matrix
from companion.estimation.supervisor import Flag
from companion.failsafe import (
    Controller,
    GyroBiasCalibrator,
    LateralEstimatorParams,
    Mode,
    MotorCommand,
    OffboardUpdate,
    PositionReference,
    PropellerLossDetector,
    RelaxedHoverMemory,
    SupervisorInputs,
    SupervisorParams,
    VehicleState,
    failure_table,
    feasible_failure_sets,
    initial_state,
    moment_accel_from_forces,
    rate_loop_accel,
)
from companion.failsafe.propeller_loss import GlrPropellerLossDetector, advance_rows
from companion.failsafe.supervisor import SupervisorActions, normal_actions, quiet_normal
from companion.failsafe.supervisor import step as supervisor_step
from companion.failsafe.tables import FailureCase
from companion.failsafe_runtime.actuators import ActuatorTap, MotorModel
from companion.failsafe_runtime.calibration import (
    FlightGyroBiasEstimator,
    HoverLevelCalibrator,
    HoverThrustCalibrator,
)
from companion.failsafe_runtime.config import (
    GLR_MAX_ACCEL_NOISE_M_S2,
    GLR_MAX_GYRO_NOISE_RAD_S,
    FailsafeConfig,
    GroundLossAction,
)
from companion.failsafe_runtime.cores import FailsafeCores, select_cores
from companion.failsafe_runtime.ground import GroundCommandWatchdog
from companion.failsafe_runtime.timeline import RecordBuilder, Timeline, severity_of
from companion.link.messages import LinkState
from companion.runtime.components.failsafe import FailsafeHost, FailsafeInputs
from companion.runtime.components.health import INCONSISTENT_HOLD_S, FlagHold
from companion.runtime.scheduler import loop_now_us
from companion.telemetry import Severity, Topic

__all__ = ["FailsafeTask", "TaskCost"]

log = logging.getLogger("companion.failsafe")

ACTUATOR_MAX_AGE_US = 50_000   # actuator outputs older than this are not used as the commanded motor state
QUEUE_SIZE = 8                 # failsafe commands waiting for the serve task (mode switches, kill)
KILL_HOLD_S = 3.0              # after a kill the vehicle counts as airborne this long (it may still fall)
_OWNING = {Controller.EMERGENCY_HOVER, Controller.EMERGENCY_DESCENT, Controller.RELAXED_HOVER,
           Controller.RELAXED_DESCENT, Controller.MOTORS_OFF}
_RELAXED = {Controller.RELAXED_HOVER, Controller.RELAXED_DESCENT}
_EMERGENCY = {Controller.EMERGENCY_HOVER, Controller.EMERGENCY_DESCENT}
# the detector feed runs at the IMU rate: enum members as module constants (an Enum class attribute or set lookup
# costs a Python-level call each)
_NORMAL, _MOTORS_OFF = Controller.NORMAL, Controller.MOTORS_OFF
_RELAXED_HOVER, _RELAXED_DESCENT = Controller.RELAXED_HOVER, Controller.RELAXED_DESCENT
_DEGRADED_FLAGS = {Flag.ANCHOR_DROPOUT.value, Flag.DEGRADED_GEOMETRY.value}  # anchors out, nothing else
_NORMAL_LANDING = Controller.NORMAL_LANDING
_NO_FAILURE: frozenset[int] = frozenset()
_TICK_KEY = {c: f"tick_{c.value}" for c in Controller}  # TaskCost kinds per controller
_TICK_NORMAL = _TICK_KEY[Controller.NORMAL]


class TaskCost:
    """Execution time of the failsafe's calls by kind (perf_counter ns: wall-clock, not in the log)."""

    CAP = 200_000  # values kept per kind

    def __init__(self) -> None:
        self.ns: dict[str, list[int]] = {}

    def add(self, kind: str, ns: int) -> None:
        lst = self.ns.get(kind)
        if lst is None:
            lst = self.ns[kind] = []
        if len(lst) < TaskCost.CAP:
            lst.append(ns)

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for k, v in sorted(self.ns.items()):
            a = np.sort(np.asarray(v, dtype=float)) * 1e-3
            out[k] = {"n": int(a.size), "mean_us": float(a.mean()), "p50_us": float(a[a.size // 2]),
                      "p99_us": float(a[min(a.size - 1, int(0.99 * a.size))]), "max_us": float(a[-1])}
        return out


class FailsafeTask:
    """The runtime's failsafe hook (module docstring). One instance per run.

    Parameters
    ----------
    cfg : FailsafeConfig
    record_detector : bool — keep the detector's inputs (gyro, accel, commanded speeds, ESC) for offline study
    trace : bool — keep (t_us, mode, lateral estimate, rate command, collective) per tick for offline study
    """

    def __init__(self, cfg: FailsafeConfig | None = None, *, record_detector: bool = False,
                 trace: bool = False, cores: FailsafeCores | None = None) -> None:
        self.cfg = cfg = cfg or FailsafeConfig()
        self.cores = select_cores(cfg.implementation, cores)  # injected by the launcher for "c" (cores.py)
        self.host: FailsafeHost | None = None
        self.link: Any = None
        self.motor = MotorModel(cfg.airframe)
        self.tap = ActuatorTap(cfg.pwm_min_us, cfg.pwm_max_us, cfg.airframe.n_rotors)
        #: what the runtime requests from the vehicle for the failsafe (merged into the link's stream rates)
        self.stream_rates_hz: dict[str, float] = {"SERVO_OUTPUT_RAW": min(cfg.rate_hz, 500.0)}
        self.ground = GroundCommandWatchdog(cfg.ground_timeout_s)
        self.timeline = Timeline()
        self._records = RecordBuilder()
        self.cost = TaskCost()
        self.state = initial_state(0.0)
        self.actions: SupervisorActions | None = None
        self.failed: frozenset[int] = frozenset()
        self.detections: list[dict[str, Any]] = []
        self.detector_record: list[tuple[Any, ...]] | None = [] if record_detector else None
        self.commands_sent: dict[str, int] = {}
        self.trace: list[tuple[Any, ...]] | None = [] if trace else None
        self._dt_s = 1.0 / cfg.rate_hz
        self._tick_us = round(1e6 / cfg.rate_hz)
        af = cfg.airframe
        arm = float(max(math.hypot(r[0], r[1]) for r in af.rotor_positions_m))
        self._lat_params = LateralEstimatorParams(
            dt_s=self._dt_s, delay_steps=max(1, LateralEstimatorParams.delay_steps_for(0.05, cfg.rate_hz)),
            inertia_xx_kg_m2=af.inertia_kg_m2[0][0], inertia_yy_kg_m2=af.inertia_kg_m2[1][1],
            arm_length_m=arm,
            gravity_m_s2=af.gravity_m_s2)
        self.lateral = self.cores.lateral_estimator(self._lat_params)
        # the reference supervisor: its monitoring case (NORMAL, no row fires) is decided without a SupervisorInputs
        # (quiet_normal); other cores (the C port, a recorder) get every call
        self._python_supervisor = self.cores.supervisor_step is supervisor_step
        self.calibrator = GyroBiasCalibrator()
        self.thrust_cal = HoverThrustCalibrator(cfg.airframe)
        self.level_cal = HoverLevelCalibrator(gravity_m_s2=af.gravity_m_s2)  # the EKF's level offset
        self.flight_bias = FlightGyroBiasEstimator()  # the gyro bias refined in flight
        self._imu_sq = np.zeros(6)  # Σ gyro², Σ accel² at rest (the detector's noise check)
        self._gyro_tick = [0.0, 0.0, 0.0, 0]  # Σ gyro and count of the samples since the last tick ([P4] estimator)
        self._gyro_mean: tuple[float, float, float] | None = None
        self._imu_sum = np.zeros(6)
        self.imu_noise: tuple[float, ...] | None = None  # σ gyro (3), accel (3) at rest
        self._bias = np.zeros(3)
        self._bias_f = (0.0, 0.0, 0.0)  # the same as floats (the detector feed, every IMU sample)
        self._calibrated = False
        self._table: dict[frozenset[int], FailureCase] | None = None
        self._sup_params = SupervisorParams(command_timeout_s=cfg.ground_timeout_s,
                                            data_timeout_s=cfg.data_timeout_s,
                                            relaxed_hover_cases=frozenset())
        self.detector: PropellerLossDetector | GlrPropellerLossDetector | None = None
        self._det_every = 1
        self._det_count = 0
        self._det_prev_t_us: int | None = None
        self._holdoff_us = cfg.airborne_holdoff_s * 1e6  # the detector's airborne hold-off, µs (float, as before)
        self._airborne_since_us: int | None = None
        self._airborne = False
        self._armed = False
        # lateral estimator feed
        self._updated_once = False
        self._next_update_us = 0
        self._last_update_s = -math.inf
        self._last_est_t_us: int | None = None
        self._last_data_s = -math.inf
        self._forces_lagged = [0.0] * af.n_rotors
        self._alpha_motor = min(self._dt_s / af.tau_motor_s, 1.0)
        # (4.4) for the "+" quadrocopter: roll from f2 − f4, pitch from f3 − f1 (moment_accel_from_forces)
        self._plus = af.n_rotors == 4
        self._roll_gain = arm / af.inertia_kg_m2[0][0]
        self._pitch_gain = arm / af.inertia_kg_m2[1][1]
        # controller memory
        self._owns = False
        self._relaxed_mem = RelaxedHoverMemory()
        self._relaxed_set: frozenset[int] | None = None
        self._hold_m: np.ndarray | None = None
        self._relaxed_landing_since_s: float | None = None
        self._relaxed_cmd: MotorCommand | None = None
        self._rate_cmd = np.zeros(3)
        self._collective = af.gravity_m_s2
        self._killed_at_s: float | None = None
        self._mode_before: str | None = None
        self._requested_land = False
        self._ground_lost = False
        self._degraded = False
        self._inconsistent = FlagHold(Flag.INCONSISTENT.value, INCONSISTENT_HOLD_S)
        self._queue: asyncio.Queue[tuple[str, Any]] | None = None
        self._queue_drops = 0
        self._ground_z_m: float | None = None
        self._last_mode_name = ""
        # timing: the companion behind its inputs (not a lost sensor)
        self._prev_tick_us: int | None = None
        self._late = False
        self.late_ticks = 0
        self.late_episodes = 0
        self.max_backlog_s = 0.0

    # ================================================================================ runtime hook surface
    @property
    def owns_setpoints(self) -> bool:
        """The failsafe is commanding the vehicle: the runtime's setpoint task sends nothing."""
        return self._owns

    @property
    def landed(self) -> bool:
        """The failsafe landed the vehicle and cut its motors (IDLE): the runtime puts the estimator in its ground
        model at once (PX4's disarm reaches it with the next 1 Hz HEARTBEAT)."""
        return self.state.mode is Mode.IDLE

    def attach(self, host: FailsafeHost) -> None:
        """Called by the runtime once the vehicle link is connected (before the periodic tasks start)."""
        self.host = host
        self.link = host.link
        self.tap.install(self.link)
        settings = host.settings
        if len(self.cfg.airframe.rotor_spin) == settings.n_rotors:
            host.set_rotor_spin(self.cfg.airframe.rotor_spin)  # the estimator's air-relative rotor speeds
        hz = settings.failsafe_hz
        if abs(hz - self.cfg.rate_hz) > 1e-9:
            raise ValueError(f"companion.failsafe_hz = {hz:g} Hz but the failsafe runs at "
                             f"{self.cfg.rate_hz:g} "
                             "Hz (set companion.failsafe_hz to failsafe.rate_hz)")
        imu_hz = self._imu_hz = settings.imu_rate_hz
        af = self.cfg.airframe  # the estimator's drag model (6.6): vertical drag at hover thrust
        speed_sum = af.n_rotors * math.sqrt(af.mass_kg * af.gravity_m_s2 / (af.n_rotors * af.kappa_f_N_s2))
        self._vertical_drag_1_s = max(0.0, -settings.kappa_par * speed_sum / af.mass_kg)
        # the [P4] estimator's horizontal drag rate at hover (the vehicle's κ⊥ of (6.5)): a = κ⊥ θ̇Σ v / m
        drag = max(0.0, -float(getattr(settings, "kappa_perp", 0.0)) * speed_sum / af.mass_kg)
        self.level_cal.drag_1_s = drag
        if self.cfg.lateral_drag and drag != self._lat_params.drag_1_s:
            self._lat_params = replace(self._lat_params, drag_1_s=drag)
            self.lateral = self.cores.lateral_estimator(self._lat_params, self.lateral.bias_rad_s)
        glr = self.cfg.detector_kind == "glr"
        self._det_every = 1 if glr else max(1, round(imu_hz / self.cfg.detector_hz))  # the GLR: every sample
        cfg = self.cfg
        cases: frozenset[frozenset[int]] = frozenset()
        table_note = "relaxed hover off"
        if cfg.propeller_loss and cfg.relaxed_hover != "off":
            t0 = time.perf_counter()
            self._table = _table_for(cfg)
            if self._table is not None:
                cases = feasible_failure_sets(cfg.airframe, cfg.relaxed)
                table_note = (f"relaxed-hover table for {cfg.airframe.name} ({len(cases)} flyable failure "
                              "sets)")
                # the wall time it took goes to the process log only: the flight log stays the same for a seed
                log.debug("relaxed-hover table for %s ready in %.1f s", cfg.airframe.name, time.perf_counter() - t0)
            else:
                table_note = (f"no precomputed relaxed-hover table for airframe {cfg.airframe.name} "
                              f"(m = {cfg.airframe.mass_kg:g} kg): a detected propeller loss cuts the "
                              "motors; "
                              "failsafe.relaxed_hover = 'solve' computes one at start-up")
        self._sup_params = replace(self._sup_params, relaxed_hover_cases=cases)
        if cfg.propeller_loss:
            if glr:  # noise weights from the configuration (the P6 thesis IMU by default), not the scenario
                gp = replace(cfg.glr, gyro_sigma_rad_s=tuple(map(float, cfg.imu_gyro_noise_rad_s)),
                             accel_sigma_m_s2=tuple(map(float, cfg.imu_accel_noise_m_s2)),
                             design_rate_hz=float(imu_hz))
                self.detector = self.cores.glr_detector(cfg.airframe, gp, cfg.detector)
            else:
                self.detector = PropellerLossDetector(cfg.airframe, cfg.detector)
        self._event(Severity.INFO if self._table is not None or not cfg.propeller_loss else Severity.WARNING,
                    f"failsafe armed: {cfg.rate_hz:g} Hz, EKF updates {cfg.update_hz:g} Hz, detector "
                    f"{imu_hz / self._det_every:g} Hz" + ("" if cfg.propeller_loss else " (off)")
                    + f", ground stream {cfg.ground_timeout_s:g} s -> {cfg.ground_action.value}; "
                    + table_note)
        self._meta()

    async def serve(self) -> None:
        """Runs the failsafe's acknowledged commands (in the runtime's TaskGroup; never raises on refusal)."""
        from companion.link import CommandDenied, CommandTimeout, NotConnected

        self._queue = asyncio.Queue(QUEUE_SIZE)
        timeout = self.host.settings.command_timeout_s if self.host is not None else 5.0
        while True:
            kind, arg = await self._queue.get()
            try:
                async with asyncio.timeout(timeout):
                    if kind == "mode":
                        await self.link.set_mode(arg)
                    elif kind == "kill":
                        await self.link.disarm(force=True)
                self._count(f"ack_{kind}")
            except (CommandDenied, CommandTimeout, NotConnected, TimeoutError) as err:
                self._event(Severity.WARNING, f"{kind} {arg or ''}: {err or 'no answer'}".replace("  ", " "))

    def ground_commands(self, commands: Mapping[str, Callable[[dict[str, Any]], Awaitable[Any]]]
                        ) -> dict[str, Callable[[dict[str, Any]], Awaitable[Any]]]:
        """The runtime's Zenoh command handlers, each noting the ground command stream, plus ``heartbeat``."""
        out: dict[str, Callable[[dict[str, Any]], Awaitable[Any]]] = {}

        def wrap(name: str, fn: Callable[[dict[str, Any]], Awaitable[Any]]) -> Callable[..., Awaitable[Any]]:
            async def handler(args: dict[str, Any]) -> Any:
                self.note_ground_command(name)
                return await fn(args)
            return handler

        async def heartbeat(_args: dict[str, Any]) -> dict[str, Any]:
            return {"failsafe": self.state.mode.value, "ground_timeout_s": self.cfg.ground_timeout_s}

        for name, fn in {**commands, "heartbeat": heartbeat}.items():
            out[name] = wrap(name, fn)
        return out

    def note_ground_command(self, name: str = "heartbeat", t_us: int | None = None) -> None:
        """A command from the ground arrived (vehicle time ``t_us``, default now)."""
        if t_us is None:
            t_us = self.host.vehicle_time_us() if self.host is not None else 0
        was_lost = self._ground_lost
        self.ground.note(t_us * 1e-6, name)
        if was_lost:
            self._ground_lost = False
            self._event(Severity.NOTICE, "failsafe: ground command stream back", t_us=t_us)
            self.timeline.note(t_us, "ground_stream_back", "ground command stream back")

    def takes_landing(self) -> bool:
        """The flight director wants to land: True if the failsafe lands instead (after a propeller loss the
        relaxed controller descends to the floor and cuts the motors; PX4's landing cannot fly it)."""
        c = self.actions.controller if self.actions is not None else Controller.NORMAL
        if c in _RELAXED:
            if self._relaxed_landing_since_s is None:
                self._relaxed_landing_since_s = self._now_s
                self._event(Severity.WARNING, "failsafe: landing with the relaxed-hover controller")
                self.timeline.note(round(self._now_s * 1e6), "relaxed_landing", "landing requested")
            return True
        return c in _OWNING

    # ====================================================================================== IMU rate
    def on_imu(self, s: Any, esc: Any) -> None:
        """Every IMU sample (`companion.link.ImuSample`) and the ESC sample pushed with it (or None)."""
        self.on_imu_block((s,), (esc,))

    def on_imu_block(self, samples: Sequence[Any], escs: Sequence[Any]) -> None:
        """A block of IMU samples in time order with the ESC sample pushed with each (or None): the same as
        ``on_imu(s, esc)`` for each pair in turn (the estimator task hands its blocks over at once). What does not
        change within a block is looked up once: the controller, the actuator outputs and the commanded speeds
        at r = 0 derived from them (no step, no link input runs between the samples of a block), except PX4's
        actuator outputs: each sample is paired with the newest one sent by its stamp (`ActuatorTap.at`), so a
        block of any length sees the commands a per-sample run would have seen."""
        n_s = len(samples)
        if len(escs) != n_s:
            raise ValueError(f"on_imu_block: {n_s} IMU samples but {len(escs)} ESC entries")
        if not n_s:
            return
        t0 = time.perf_counter_ns()
        cfg = self.cfg
        n_rot = self.motor.n
        add_gyro = self.flight_bias.add_gyro
        acc_g = self._gyro_tick
        # the signed commanded body-relative motor speeds: ours in the relaxed/off states, else PX4's outputs
        c = self.actions.controller if self.actions is not None else _NORMAL
        r0: list[float] | None = None
        fixed: Any = None  # an array of commanded speeds that does not depend on r (None: zeros per sample)
        tap_at: Any = None  # PX4's outputs by each sample's stamp (`ActuatorTap.at`), when they are the command
        if c is _MOTORS_OFF:
            pass
        elif (c is _RELAXED_HOVER or c is _RELAXED_DESCENT) and self._relaxed_cmd is not None:
            fixed = self._relaxed_cmd.speed_rad_s
        elif self.host is not None:
            tap_at = self.tap.at
        paused = c is not _NORMAL
        holdoff_us = self._holdoff_us
        since = self._airborne_since_us
        flying = self._airborne and since is not None
        det = self.detector
        glr = det is not None and not isinstance(det, PropellerLossDetector)  # the GLR (of the configured cores)
        b0, b1, b2 = self._bias_f
        record = self.detector_record
        current = cfg.esc_current_check
        # the GLR's inputs, one row per sample (advance_block's layout), given to it in one call after the loop
        rows: list[Any] = []
        esc_ws: list[Any] = []
        currents: list[Any] = []
        stamps: list[int] = []
        for s, esc in zip(samples, escs):  # noqa: B905 (lengths checked above)
            g = s.gyro_flu_rad_s
            add_gyro(g)
            g0, g1, g2 = g
            if g0 == g0 and g1 == g1 and g2 == g2:  # finite (NaN != NaN; inf is caught by the mean's check)
                acc_g[0] += g0
                acc_g[1] += g1
                acc_g[2] += g2
                acc_g[3] += 1
            if not self._calibrated:
                if not self._armed:
                    if self.calibrator.samples < cfg.calibration_s * self._imu_hz and not self._airborne:
                        ga = np.asarray(g)
                        self.calibrator.add(ga)
                        x = np.concatenate((ga, np.asarray(s.accel_flu_m_s2)))
                        self._imu_sum += x
                        self._imu_sq += x * x
                else:
                    if stamps:  # the samples so far to the detector it had
                        self._advance_glr(det, rows, esc_ws, currents, stamps)
                        rows, esc_ws, currents, stamps = [], [], [], []
                    self._finish_calibration()  # may switch the detector off and sets the bias
                    det = self.detector
                    glr = det is not None and not isinstance(det, PropellerLossDetector)
                    b0, b1, b2 = self._bias_f
            if det is None:
                continue
            self._det_count += 1
            if self._det_count < self._det_every:
                continue
            self._det_count = 0
            prev = self._det_prev_t_us
            t_us = s.t_us
            self._det_prev_t_us = t_us
            if prev is None or t_us <= prev:
                continue
            dt = (t_us - prev) * 1e-6
            acc = s.accel_flu_m_s2
            gx, gy, gz = g[0] - b0, g[1] - b1, g[2] - b2  # floats: no 3-element numpy
            if tap_at is not None:  # the output PX4 had sent by this sample (`_actuator_armed` caches its speeds)
                a = tap_at(t_us)
                r0 = self._cmd_at_r0 if a is not None and self._actuator_armed(a) else None
            if r0 is not None:
                cmd: Any = [x - gz if x != 0.0 else 0.0 for x in r0]
            elif fixed is not None:
                cmd = fixed
            else:
                cmd = np.zeros(self.motor.n)
            esc_w = None
            if esc is not None and esc.first_index == 0:
                esc_w = [abs(float(w)) for w in esc.omega_rad_s[:n_rot]]
            airborne = flying and t_us - since >= holdoff_us  # type: ignore[operator]
            if glr and paused:
                # the GLR's rate model is validated on PX4-flown flight only: while the failsafe's own controllers
                # fly ([P4] emergency hover, the relaxed hover after a loss, their landings) it pauses; a second
                # loss in the relaxed hover is not detected (in the SITL it false-alarmed there, rotor 4 at 2.4 s)
                airborne = False
            if record is not None:
                record.append((t_us, (gx, gy, gz), tuple(map(float, acc)), tuple(map(float, cmd)),
                               None if esc_w is None else tuple(esc_w), airborne))
            if glr:  # collected: the block goes to the detector after the loop
                rows.extend((gx, gy, gz, acc[0], acc[1], acc[2], dt, 1.0 if airborne else 0.0))
                rows.extend(cmd)
                esc_ws.append(esc_w)
                currents.append(esc.current_a[:n_rot] if esc_w is not None and current else None)  # the current check
                stamps.append(t_us)
            else:
                out = det.step(np.array((gx, gy, gz)), np.asarray(acc, dtype=float), np.asarray(cmd, dtype=float),
                               dt, esc_speed_rad_s=None if esc_w is None else np.array(esc_w), airborne=airborne)
                if out.detected_now:
                    self._detected(t_us, out.detected_now, out.source, out.match_ratio, det.failed)
        if stamps:
            self._advance_glr(det, rows, esc_ws, currents, stamps)
        self.cost.add("detector", (time.perf_counter_ns() - t0) // n_s)  # per IMU sample, averaged over the block

    def _advance_glr(self, det: Any, rows: list[Any], esc_ws: list[Any], currents: list[Any], stamps: list[int]
                     ) -> None:
        """The GLR detector on the samples `on_imu_block` collected (``rows`` flat, `advance_block`'s layout),
        in one `advance_block` call: the same as `advance` per sample (with `note_esc_current` first on an ESC
        sample with currents)."""
        m = len(stamps)
        block = np.array(rows, dtype=float).reshape(m, len(rows) // m)
        run = getattr(det, "advance_block", None)  # a core without the block entry (the C port's): per sample
        for i, detected, source, ratio, failed in (run(block, esc_ws, currents) if run is not None
                                                   else advance_rows(det, block, esc_ws, currents)):
            self._detected(stamps[i], detected, source, ratio, failed)

    def _detected(self, t_us: int, detected: frozenset[int], source: str, ratio: float, failed: frozenset[int]
                  ) -> None:
        """The detector declared ``detected`` lost at the sample ``t_us`` (``failed``: every propeller lost now)."""
        self.failed = failed
        props = ",".join(str(i + 1) for i in sorted(detected))
        self.detections.append({"t_us": t_us, "propellers": sorted(detected), "source": source, "match_ratio": ratio})
        self._event(Severity.CRITICAL, f"failsafe: propeller loss detected: propeller(s) {props} (1-based, "
                                       f"{source} residual)", t_us=t_us)
        self.timeline.note(t_us, "propeller_loss_detected", props, source=source)
        self._meta()

    def _positioning(self, inputs: Any, now_us: int) -> bool:
        """The runtime's positioning_ok, or anchors out with the rest still fused and the covariance small:
        fly on (reported once per episode).

        The estimator calls fewer than `min_active_anchors` (4) anchors *degraded geometry* and so unhealthy;
        with three anchors the P6 EKF still holds the position to a few cm (anchor_dropout scenario: 58 mm
        worst, σ ≤ 0.11 m), better than the [P4] gyro dead reckoning the emergency hover would switch to.
        """
        if inputs.positioning_ok:
            if self._degraded:
                self._event(Severity.INFO, "failsafe: positioning restored", t_us=now_us)
                self._degraded = False
            return True
        cfg = self.cfg
        h = inputs.health
        ok = False
        if h is not None and h.initialised and cfg.degraded_max_pos_std_m > 0.0 \
                and inputs.link_state is LinkState.CONNECTED and inputs.imu_age_s < 0.05:
            flags = self._inconsistent.apply(set(h.flags), now_us)  # the runtime's 2 s hold, as on its path
            ok = (bool(flags) and flags <= _DEGRADED_FLAGS and h.active_anchors >= cfg.degraded_min_anchors
                  and max(h.pos_std_m) <= cfg.degraded_max_pos_std_m)
        if ok and not self._degraded:
            self._event(Severity.WARNING, f"failsafe: positioning degraded ({h.active_anchors} anchors active, position "
                                          f"σ {max(h.pos_std_m):.2f} m): flying on", t_us=now_us)
            self.timeline.note(now_us, "positioning_degraded", f"{h.active_anchors} anchors",
                               pos_std_m=float(max(h.pos_std_m)))
        self._degraded = ok
        return ok

    def _finish_calibration(self) -> None:
        n = self.calibrator.samples
        # the runtime's gyro offset at rest is already out of the samples (settings.gyro_offset_upstream): its
        # window overlaps this one, whose samples are partly raw, partly corrected, so this one is not applied
        upstream = self.host is not None and bool(getattr(self.host.settings, "gyro_offset_upstream", False))
        if n and not upstream:
            self._bias = self.calibrator.bias_rad_s
            self._bias_f = tuple(float(x) for x in self._bias)
            self.lateral.set_bias(self._bias)
        self._calibrated = True
        b = self._bias
        if upstream:
            self._event(Severity.INFO, "failsafe: gyro offset at rest removed by the runtime (IMU calibration)")
        else:
            self._event(Severity.INFO, f"failsafe: gyro bias calibrated over {n} samples: "
                                       f"({b[0]:+.4f}, {b[1]:+.4f}, {b[2]:+.4f}) rad/s")
        if n >= 100:  # the detector's noise check at rest
            mean = self._imu_sum / n
            sd = np.sqrt(np.maximum(self._imu_sq / n - mean * mean, 0.0))
            self.imu_noise = tuple(float(x) for x in sd)
            cfg = self.cfg
            if cfg.detector_kind == "glr":  # validated up to 2x the configured sigma and 2x the P6 noise
                lim = np.minimum(2.0 * np.concatenate((cfg.imu_gyro_noise_rad_s, cfg.imu_accel_noise_m_s2)),
                                 np.concatenate((GLR_MAX_GYRO_NOISE_RAD_S, GLR_MAX_ACCEL_NOISE_M_S2)))
                too_noisy = bool(np.any(sd > lim))
                lim_g, lim_a = float(max(lim[:3])), float(max(lim[3:]))
            else:
                too_noisy = bool(max(sd[:3]) > cfg.detector_max_gyro_noise_rad_s
                                 or max(sd[3:]) > cfg.detector_max_accel_noise_m_s2)
                lim_g, lim_a = cfg.detector_max_gyro_noise_rad_s, cfg.detector_max_accel_noise_m_s2
            if self.detector is not None and too_noisy:
                self.detector = None
                self._event(Severity.WARNING,
                            "failsafe: propeller-loss detector off: IMU noise at rest gyro "
                            f"{max(sd[:3]):.3f} rad/s, accelerometer {max(sd[3:]):.2f} m/s² (1 sigma per "
                            "sample) "
                            f"exceeds its validated range ({lim_g:g} rad/s, {lim_a:g} m/s²)")
                self.timeline.note(0, "detector_off", "IMU noise", gyro_sd=float(max(sd[:3])),
                                   accel_sd=float(max(sd[3:])))
            self._meta()

    def _actuator_armed(self, a: Any) -> bool:
        """Whether the SERVO_OUTPUT_RAW ``a`` is armed; its per-motor thrust (``_cmd_thrust``, N) and speeds at r = 0
        (``_cmd_at_r0``, σ_i sqrt(f_i/κ_f), 0 for a motor at 0 N) computed once per sample, not per tick."""
        if a is not self._cmd_src:
            self._cmd_src = a
            self._cmd_armed = a.armed
            self._cmd_thrust, self._cmd_at_r0 = self.motor.thrust_and_speed_N(a.u)
        return self._cmd_armed

    # ===================================================================================== tick
    def step(self, inputs: FailsafeInputs) -> None:
        """One failsafe tick (`FailsafeInputs`)."""
        t0 = time.perf_counter_ns()
        cfg = self.cfg
        now_us = int(inputs.t_us)
        now = now_us * 1e-6
        self._now_s = now
        comp = self.host
        if inputs.armed and not self._armed and self._ground_z_m is None:
            pos = comp.estimate_position() if comp is not None else None
            self._ground_z_m = pos[2] if pos is not None else 0.0
        if inputs.armed and not self._calibrated:
            self._finish_calibration()
        self._armed = bool(inputs.armed)
        airborne = bool(inputs.in_air and inputs.armed)
        if airborne and not self._airborne:
            self._airborne_since_us = now_us
        self._airborne = airborne
        e = inputs.estimate
        # data channel: the EKF -> failsafe update stream
        if e is not None and (self._last_est_t_us is None or e.t_us > self._last_est_t_us):
            self._last_est_t_us = e.t_us
            self._last_data_s = now
        late = self._inputs_late(now_us)
        if late:  # the IMU and UWB ages say "queued", not "stopped": the estimate's own health decides
            positioning_ok = bool(inputs.healthy and e is not None and inputs.link_state is LinkState.CONNECTED)
        else:
            positioning_ok = self._positioning(inputs, now_us)
            positioning_ok = positioning_ok and getattr(inputs, "uwb_age_s", 0.0) < cfg.uwb_timeout_s
        ground_z = self._ground_z_m if self._ground_z_m is not None else 0.0
        # an update is the EKF aided by UWB: after the last range it dead-reckons on the raw gyro (no bias state)
        aided = e is not None and e.t_us * 1e-6 - (now - getattr(inputs, "uwb_age_s", 0.0)) \
            <= cfg.update_max_range_age_s
        if positioning_ok and aided and now_us >= self._next_update_us:
            self._apply_update(e, now_us, ground_z)
        # the ground command stream
        ground_lost = self.ground.lost(now)
        if ground_lost and not self._ground_lost:
            self._ground_lost = True
            self._on_ground_lost(now_us)
        if cfg.ground_action is GroundLossAction.EMERGENCY and self.ground.armed:
            last_ground = self.ground.last_s
        else:
            last_ground = now
        # supervisor
        lat = self.lateral.estimate
        self._lat = lat
        sup_airborne = airborne or (self._killed_at_s is not None and now - self._killed_at_s < KILL_HOLD_S)
        mode = self.state.mode
        on_floor = e is not None and float(e.pos_W_m[2]) <= ground_z + cfg.touchdown_margin_m
        if on_floor and (self._relaxed_landing_since_s is not None or (
                mode is Mode.CRASH_LANDING and cfg.descent_height == "dead_reckoned")):
            sup_airborne = False  # a descent reached the floor: LANDED -> IDLE (motors off)
        height = lat.height_m  # the thesis: the last measured height (the last update's)
        if cfg.descent_height == "dead_reckoned" and e is not None and inputs.imu_age_s < 0.05 and (
                (mode is Mode.EMERGENCY_HOVER and now >= self.state.deadline_s - 1e-9)
                or (mode is Mode.RELAXED_HOVER and not positioning_ok)):
            height = self._descent_height(e, ground_z)  # only when a descent can start at this tick
        failed = self.failed if self.detector is not None else _NO_FAILURE
        prev_controller = self.actions.controller if self.actions is not None else Controller.NORMAL
        if self._python_supervisor and quiet_normal(self.state, now, self._sup_params, positioning_ok, last_ground,
                                                    self._last_data_s, failed, sup_airborne, late):
            act = normal_actions(self.state, now)  # what supervisor_step returns here, without its inputs record
        else:
            sin = SupervisorInputs(
                positioning_ok=positioning_ok, last_ground_command_s=last_ground,
                last_update_s=self._last_update_s,
                last_data_s=self._last_data_s, roll_rad=lat.roll_rad, pitch_rad=lat.pitch_rad,
                speed_m_s=lat.speed_m_s, height_m=height,
                failed_propellers=failed,
                airborne=sup_airborne, armed=bool(inputs.armed), inputs_late=late)
            self.state, act = self.cores.supervisor_step(self.state, sin, now, self._sup_params)
        self.actions = act
        for ev in act.events:
            self._transition(ev, now_us)
        if act.events or (comp is not None and comp.publishing):
            self._publish(now_us, force=bool(act.events))
        # the controller of the mode
        c = act.controller
        gyro = inputs.gyro_flu_rad_s
        if not (math.isfinite(gyro[0]) and math.isfinite(gyro[1]) and math.isfinite(gyro[2])):
            gyro = (0.0, 0.0, 0.0)
        normal = c is _NORMAL  # the common case, by identity (an Enum's hash, for the set lookups, is Python code)
        owning = not normal and c in _OWNING
        relaxed = c is _RELAXED_HOVER or c is _RELAXED_DESCENT
        if owning and not self._owns:
            self._take_over()
        elif not owning and self._owns:
            self._hand_back(now_us)
        if normal:
            pass
        elif c in _EMERGENCY:
            self._emergency(c is Controller.EMERGENCY_DESCENT)
        elif relaxed:
            b = self._bias
            gyro_c = np.array((gyro[0] - b[0], gyro[1] - b[1], gyro[2] - b[2]))
            self._relaxed(act, e, gyro_c, now, ground_z, positioning_ok, prev_controller)
        elif c is Controller.MOTORS_OFF:
            self._motors_off(now)
        elif c is _NORMAL_LANDING and not self._requested_land:
            self._requested_land = True
            if comp is not None:
                comp.request_land()
        acc = self._gyro_tick
        if acc[3]:  # the [P4] estimator integrates the mean of every gyro sample since the last tick
            n = acc[3]
            m = (acc[0] / n, acc[1] / n, acc[2] / n)
            self._gyro_mean = m if math.isfinite(m[0] + m[1] + m[2]) else None
            acc[0] = acc[1] = acc[2] = 0.0
            acc[3] = 0
        if not relaxed:
            self._relaxed_cmd = None
            self._propagate(self._gyro_mean if self._gyro_mean is not None else gyro, inputs, c, lat)
        if c is not _NORMAL_LANDING:
            self._requested_land = False
        if self.trace is not None:
            le = self.lateral.estimate
            self.trace.append((now_us, self.state.mode.value, le.roll_rad, le.pitch_rad, le.velocity_x_m_s,
                               le.velocity_y_m_s, le.height_m, *self._rate_cmd.tolist(), self._collective))
        self.cost.add(_TICK_NORMAL if normal else _TICK_KEY[c], time.perf_counter_ns() - t0)

    def _inputs_late(self, now_us: int) -> bool:
        """The companion itself is behind its inputs: the IMU samples queued but not yet processed span more
        than ``late_after_s``, or this tick came more than ``late_after_s`` after its grid slot (the loop
        stalled). A sensor that stopped leaves the queue empty: it is *not* late, its ages grow (the thesis'
        positioning-lost path)."""
        cfg = self.cfg
        prev = self._prev_tick_us
        self._prev_tick_us = now_us
        late = prev is not None and now_us - prev > self._tick_us + cfg.late_after_s * 1e6
        q = getattr(self.link, "imu", None)
        src = self._late_src
        if src[0] is not q or src[1] is not self.host:  # the IMU queue's size and the host's lateness looked up
            self._late_src = (q, self.host)             # once per queue and host (not per tick)
            qsize = getattr(q, "qsize", None)
            host_late = getattr(self.host, "companion_late", None)  # the runtime's own lateness state, if it has one
            self._late_fns = (qsize if callable(qsize) else None, host_late if callable(host_late) else None)
        qsize, host_late = self._late_fns
        backlog_s = (qsize() / self._imu_hz) if qsize is not None else 0.0
        if backlog_s > self.max_backlog_s:
            self.max_backlog_s = backlog_s
        late = late or backlog_s > cfg.late_after_s
        if host_late is not None and host_late():
            late = True
        if late:
            self.late_ticks += 1
            if not self._late:
                self.late_episodes += 1
        self._late = late
        return late

    # ------------------------------------------------------------------------------- [P4] estimator
    def _apply_update(self, e: Any, now_us: int, ground_z: float) -> None:
        R_WB = quat_to_matrix(e.q_WB)
        upd = OffboardUpdate.from_world(e.vel_W_m_s, R_WB, float(e.pos_W_m[2]) - ground_z)
        if self.cfg.flight_calibration:  # level/velocity offsets and the gyro bias in normal flight (calibration.py)
            since = self._airborne_since_us
            flying = self._airborne and since is not None and (
                self.actions is None or self.actions.controller is Controller.NORMAL)
            still = flying and now_us - since > 3_000_000 \
                and math.hypot(upd.velocity_x_m_s, upd.velocity_y_m_s) < self.level_cal.max_speed_m_s \
                and max(abs(upd.roll_rad), abs(upd.pitch_rad)) < self.level_cal.max_tilt_rad
            self.level_cal.add(now_us * 1e-6, upd, (float(e.pos_W_m[0]), float(e.pos_W_m[1])), stationary=still,
                               flying=flying)
            upd = self.level_cal.corrected(upd)
            if self.flight_bias.add_attitude(e.t_us * 1e-6, R_WB, flying):
                self.lateral.set_bias(self.flight_bias.bias_rad_s)  # type: ignore[arg-type]
        if not self._updated_once:
            self.lateral.reset(upd)
            self._updated_once = True
        else:
            age = max(0, round((now_us - e.t_us) / self._tick_us))  # the estimate's age in ticks (4.21)
            self.lateral.apply_update(upd, age)
        self._last_update_s = now_us * 1e-6
        self._next_update_us = now_us + round(1e6 / self.cfg.update_hz)

    def _propagate(self, gyro: tuple[float, float, float], inputs: Any, c: Controller, est: Any) -> None:
        af = self.cfg.airframe
        a = self.tap.latest
        fresh = a is not None and self._actuator_armed(a) and _loop_us() - a.rx_us <= ACTUATOR_MAX_AGE_US
        f_cmd = self._cmd_thrust if fresh else None
        model: Any
        if fresh and c is _NORMAL and self._airborne_since_us is not None and self._airborne:
            e = inputs.estimate
            still = e is not None and math.hypot(*e.vel_W_m_s.tolist()) < self.thrust_cal.max_speed_m_s \
                and inputs.t_us - self._airborne_since_us > 3_000_000
            if self.thrust_cal.add(inputs.t_us * 1e-6, f_cmd, still):  # type: ignore[arg-type]
                if self.thrust_cal.windows == 1:
                    g = self.thrust_cal.gamma
                    self._event(Severity.INFO, "failsafe: thrust factors (4.31) from stationary hover: "
                                               + ", ".join(f"{x:.3f}" for x in g))
        g_arr = self.thrust_cal.gamma  # as floats (the same products as on the array, without numpy scalars), listed
        if g_arr is not self._gamma_src:  # once per calibrated γ (the calibrator assigns a new array), not per tick
            self._gamma_src, self._gamma = g_arr, g_arr.tolist()
        gamma = self._gamma
        if fresh and self._plus:
            alpha, fl = self._alpha_motor, self._forces_lagged
            for i, f in enumerate(f_cmd):  # type: ignore[arg-type]
                fl[i] += alpha * (gamma[i] * f - fl[i])  # calibrated (4.31), the motor lag, then (4.4)
            # (4.17) from the commanded forces, (4.4) (= moment_accel_from_forces, in floats)
            model = (self._roll_gain * (fl[1] - fl[3]), self._pitch_gain * (fl[2] - fl[0]))
            collective = (fl[0] + fl[1] + fl[2] + fl[3]) / af.mass_kg
        elif fresh:
            alpha, fl = self._alpha_motor, self._forces_lagged
            for i, f in enumerate(f_cmd):  # type: ignore[arg-type]
                fl[i] += alpha * (gamma[i] * f - fl[i])
            model = moment_accel_from_forces(np.array(fl), self._lat_params)
            collective = sum(fl) / af.mass_kg
        else:
            model = rate_loop_accel(self._rate_cmd[:2], np.array([est.roll_rate_rad_s, est.pitch_rate_rad_s]),
                                    self.cfg.emergency.k_q_1_s)  # (4.26)
            az = float(inputs.accel_flu_m_s2[2])
            collective = az if math.isfinite(az) else af.gravity_m_s2
        if c is not _NORMAL and c in _EMERGENCY:
            collective = self._collective  # (4.20): the commanded collective
        elif not inputs.armed:
            collective = 0.0
        self.lateral.propagate(gyro, model, collective)

    def _descent_height(self, e: Any, ground_z: float) -> float:
        """The equivalent height h (T = sqrt(2h/a)) of the dead-reckoned descent: from the EKF's height z and
        vertical speed w, the time T to the floor under z̈ = −a − k ż (a the descent acceleration, k the
        estimator's vertical drag −κ∥ θ̇Σ/m at hover thrust), with a 20 % margin; h = ½ a (1.2 T)²."""
        a = self.cfg.emergency.descent_accel_m_s2
        z = max(float(e.pos_W_m[2]) - ground_z, 0.0)
        w = float(e.vel_W_m_s[2])
        k = self._vertical_drag_1_s
        if k < 1e-6:
            T = (w + math.sqrt(w * w + 2 * a * z)) / a
        else:
            v_inf = -a / k  # z(t) = z + v∞ t + (w − v∞)(1 − e^{−kt})/k; Newton from the drag-free time
            T = (w + math.sqrt(w * w + 2 * a * z)) / a
            for _ in range(20):
                ex = math.exp(-k * T)
                f = z + v_inf * T + (w - v_inf) * (1 - ex) / k
                df = v_inf + (w - v_inf) * ex
                if df >= 0.0:
                    break
                step = f / df
                T = max(T - step, 1e-3)
                if abs(step) < 1e-6:
                    break
        T *= 1.2
        return 0.5 * a * T * T

    # ------------------------------------------------------------------------------------ controllers
    def _emergency(self, descend: bool) -> None:
        cmd = self.cores.emergency_command(self._lat, self.cfg.emergency, descend=descend)
        self._rate_cmd = np.array(cmd.body_rate_rad_s)
        self._collective = cmd.collective_m_s2
        # normalised thrust: m c over the full thrust, corrected by the hover calibration (4.31)
        full = self.cfg.full_thrust_N * self.thrust_cal.collective_factor
        thrust = min(1.0, max(0.0, self.cfg.airframe.mass_kg * cmd.collective_m_s2 / full))
        self.link.send_attitude_target(thrust=thrust, body_rate_flu_rad_s=cmd.body_rate_rad_s)
        self._count("set_attitude_target")

    def _relaxed(self, act: SupervisorActions, e: Any, gyro: np.ndarray, now: float, ground_z: float,
                 positioning_ok: bool, prev: Controller) -> None:
        table = self._table
        if table is None or e is None:  # cannot happen: the supervisor enters only feasible, tabled cases
            self._motors_off(now)
            return
        failed = act.failed_propellers
        pos = np.asarray(e.pos_W_m, dtype=float)
        if prev not in _RELAXED or failed != self._relaxed_set:
            self._relaxed_mem = RelaxedHoverMemory()  # start (or restart with the larger set) the spin-up
            if prev not in _RELAXED or self._hold_m is None:
                self._hold_m = pos.copy()  # hold the point of the first detection
            self._relaxed_set = failed
        assert self._hold_m is not None
        if act.controller is Controller.RELAXED_DESCENT:
            ref = PositionReference(self._hold_m, vertical_accel_m_s2=-act.descent_accel_m_s2,
                                    use_position_feedback=positioning_ok)
        elif self._relaxed_landing_since_s is not None:
            v = self.cfg.relaxed_landing_speed_m_s
            z = max(ground_z, float(self._hold_m[2]) - v * (now - self._relaxed_landing_since_s))
            vz = -v if z > ground_z else 0.0
            ref = PositionReference(np.array([self._hold_m[0], self._hold_m[1], z]),
                                    velocity_m_s=np.array([0.0, 0.0, vz]),
                                    use_position_feedback=positioning_ok)
        else:
            ref = PositionReference(self._hold_m, use_position_feedback=positioning_ok)
        state = VehicleState(pos, np.asarray(e.vel_W_m_s, dtype=float), quat_to_matrix(e.q_WB), gyro)
        self._relaxed_mem, cmd = self.cores.relaxed_hover_tick(table, failed, self._relaxed_mem, state, ref,
                                                    self.cfg.relaxed, self._dt_s)
        self._relaxed_cmd = cmd
        self.link.send_motor_thrust(cmd.thrust_N.tolist())
        self._count("motor_thrust_setpoint")

    def _motors_off(self, now: float) -> None:
        self.link.send_motor_thrust([0.0] * self.cfg.airframe.n_rotors)
        self._count("motor_thrust_setpoint_zero")
        if self._killed_at_s is None and self._armed:
            self._killed_at_s = now
            self._submit("kill", None)
            self._event(Severity.CRITICAL, "failsafe: motors off (kill: zero motor thrust, force disarm)")
            self.timeline.note(round(now * 1e6), "kill", "motors off")
            if self.host is not None:
                self.host.request_land()  # end the plan: the director waits for disarmed

    def _take_over(self) -> None:
        self._owns = True
        st = self.link.status if self.link is not None else None
        mode = st.mode if st is not None else ""
        if mode != "OFFBOARD":
            self._mode_before = mode or None
            self._submit("mode", "OFFBOARD")
            self._event(Severity.WARNING, f"failsafe: PX4 in {mode or 'unknown mode'}: switching to OFFBOARD")

    def _hand_back(self, now_us: int) -> None:
        self._owns = False
        self._relaxed_landing_since_s = None
        comp = self.host
        if comp is not None:
            comp.send_setpoint_now()  # the director's setpoint at once: hand-back within the tick
        if self._mode_before is not None and self._armed and self._killed_at_s is None:
            self._submit("mode", self._mode_before)
        self._mode_before = None

    # ----------------------------------------------------------------------------------- ground stream
    def _on_ground_lost(self, now_us: int) -> None:
        act = self.cfg.ground_action
        age = self.ground.age_s(now_us * 1e-6)
        text = (f"failsafe: ground command stream lost ({age:.2f} s since the last command): action "
                f"{act.value}")
        self._event(Severity.CRITICAL if act is not GroundLossAction.REPORT else Severity.WARNING, text,
                    t_us=now_us)
        self.timeline.note(now_us, "ground_stream_lost", act.value, age_s=age)
        if act is GroundLossAction.LAND and self._airborne and self.host is not None:
            self.host.request_land()

    # ------------------------------------------------------------------------------------------ helpers
    def _transition(self, ev: Any, now_us: int) -> None:
        self.timeline.add(ev)
        self._event(severity_of(ev), ev.text(), t_us=round(ev.time_s * 1e6))
        if ev.to_mode is Mode.NORMAL:
            self._killed_at_s = None if not self._armed else self._killed_at_s
        self._meta()

    def _publish(self, now_us: int, *, force: bool) -> None:
        comp = self.host
        act = self.actions
        if comp is None or not comp.publishing or act is None:
            return
        st = self.state
        rb = self._records
        if not force:   # a record the topic's rate would drop (same change key, not due) is not built
            decimates = getattr(comp, "decimates", None)
            if decimates is not None and decimates(Topic.FAILSAFE, now_us, rb.change_key(st, act)):
                return
        comp.publish(rb.record(now_us, st, act), force=force)
        if force:
            comp.set_status(failsafe=self.state.mode.value)

    def _event(self, severity: int, text: str, *, t_us: int | None = None) -> None:
        comp = self.host
        if comp is not None:
            comp.event("failsafe", severity, text)
        else:
            log.info("%s", text)

    def _submit(self, kind: str, arg: Any) -> None:
        q = self._queue
        if q is None or q.full():
            self._queue_drops += 1
            self._event(Severity.WARNING, f"failsafe: {kind} {arg or ''} not sent (command queue)")
            return
        q.put_nowait((kind, arg))

    def _count(self, key: str) -> None:
        self.commands_sent[key] = self.commands_sent.get(key, 0) + 1

    def _meta(self) -> None:
        comp = self.host
        if comp is None:
            return
        comp.set_meta("failsafe", {"config": self.cfg.as_dict(), **self.timeline.as_dict(),
                                   "detections": list(self.detections), "failed_propellers": sorted(self.failed)})

    def report(self) -> dict[str, Any]:
        """Figures of the run (counts, detections, timeline, cost; wall-clock cost is not deterministic)."""
        return {"timeline": [e.as_dict() for e in self.timeline.transitions],
                "notes": list(self.timeline.notes),
                "detections": list(self.detections), "commands": dict(self.commands_sent),
                "ground": {"armed": self.ground.armed, "count": self.ground.count,
                           "by_command": dict(self.ground.by_command)},
                "bias_rad_s": self._bias.tolist(), "calibration_samples": self.calibrator.samples,
                "imu_noise_at_rest": self.imu_noise, "detector_on": self.detector is not None,
                "thrust_factors": self.thrust_cal.gamma.tolist(), "thrust_windows": self.thrust_cal.windows,
                "level_offset_rad": list(self.level_cal.offset_rad), "level_windows": self.level_cal.windows,
                "velocity_offset_m_s": list(self.level_cal.velocity_offset_m_s),
                "flight_gyro_bias_rad_s": None if self.flight_bias.bias_rad_s is None
                else self.flight_bias.bias_rad_s.tolist(),
                "queue_drops": self._queue_drops, "late": {"ticks": self.late_ticks, "episodes": self.late_episodes,
                                                           "max_imu_backlog_s": self.max_backlog_s},
                "cost": self.cost.summary()}

    _now_s = 0.0
    _imu_hz = 1000.0
    _cmd_src: Any = None  # the actuator outputs _cmd_armed, _cmd_thrust and _cmd_at_r0 were computed from
    _cmd_armed = False
    _cmd_thrust: list[float] = []
    _cmd_at_r0: list[float] = []
    _vertical_drag_1_s = 0.0
    _gamma_src: Any = None  # the thrust calibrator's γ array _gamma (floats) was listed from
    _gamma: list[float] = []
    _late_src: tuple[Any, Any] = (None, None)  # the (IMU queue, host) _late_fns were looked up on
    _late_fns: tuple[Any, Any] = (None, None)


def _loop_us() -> int:
    return loop_now_us()


def _table_for(cfg: FailsafeConfig) -> dict[frozenset[int], FailureCase] | None:
    """The relaxed-hover table: the committed one (the default airframe), or solved when configured."""
    from companion.failsafe import hover_table_data

    if cfg.relaxed_hover == "auto" and hover_table_data.PARAMS_REPR != repr(cfg.airframe):
        return None
    return failure_table(cfg.airframe, cfg.relaxed)
