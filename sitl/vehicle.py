"""The simulated vehicle: physics + sensors + fault schedule, stepped in integer microseconds.

:class:`SimVehicle` is the one object every simulation front end drives: the offline flight of ``sitl.flight``,
and the lockstep or wall-clock SITL behind the MAVLink endpoint. It is deterministic for a given scenario seed:
each sensor draws from its own child stream of ``numpy.random.SeedSequence(scenario.seed)``.

Each :meth:`SimVehicle.step` advances the physics by one step (``physics.rate_hz``, 1 kHz by default) with the
rotor commands last set, applies the faults due, and returns the sensor samples due at the new time;
:meth:`SimVehicle.step_block` does ``n`` of them (same outputs). The step is the simulator's hot path: one call of
the compiled kernel ``sitl._kernels.vehicle_step`` does the physics step and the IMU and ESC samples on the models'
float64 arrays (sensor noise pre-drawn in blocks from each sensor's generator, in the order the models drew it
before), then the outputs are built as named tuples, the step's :class:`StepOutput` last, in one tuple construction
(``bench/bench_sitl_core.py`` has the speed). The rotor commands are set every step by the closed loop; an equal
list is skipped (``Quadrotor.set_rotor_commands``), so the effective commands are refreshed only when they change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sitl import _kernels as _k
from sitl._kernels import K
from sitl.physics.quadrotor import ContactState, Quadrotor, RigidBodyState
from sitl.scenario import FaultEvent, Scenario
from sitl.sensors.esc import EscSample, EscTelemetry
from sitl.sensors.imu import Imu, ImuSample
from sitl.sensors.navsensors import Barometer, Gps, GpsSample, Magnetometer
from sitl.sensors.uwb import RangeMeasurement, UwbTag

__all__ = ["SimVehicle", "StepOutput", "TruthSample", "VehicleEvent", "impact_speed_m_s"]

_NEVER_US = 1 << 62  # "no fault due": later than any simulated time
_new = tuple.__new__  # a named tuple without its keyword-argument parse (the hot path)
_AIRBORNE = ContactState.AIRBORNE


class TruthSample(NamedTuple):
    """Ground truth ("motion capture"), world ENU / body FLU (immutable; a named tuple)."""

    t_us: int
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    omega_rad_s: tuple[float, float, float]
    acceleration_m_s2: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleEvent:
    t_us: int
    kind: str  # "fault_on" | "fault_off" | "touchdown" | "crash" | "liftoff"
    detail: str


def impact_speed_m_s(detail: str) -> float:
    """The vertical impact speed, m/s, of a touchdown or crash event's ``detail`` ("impact 1.25 m/s", written by
    `SimVehicle`); NaN when it carries none (a lift-off, a contact without a speed)."""
    if not detail.startswith("impact "):
        return math.nan
    try:
        return float(detail.split()[1])
    except (IndexError, ValueError):
        return math.nan


class StepOutput(NamedTuple):
    """What one step produced (immutable; a named tuple, built with one tuple construction per step): the samples
    due at ``t_us`` (None when not due), the ranges received and the vehicle events, as tuples (empty: none)."""

    t_us: int
    imu: ImuSample | None = None
    esc: EscSample | None = None
    truth: TruthSample | None = None
    ranges: tuple[RangeMeasurement, ...] = ()
    events: tuple[VehicleEvent, ...] = ()
    gps: GpsSample | None = None
    mag_gauss: tuple[float, float, float] | None = None
    baro_alt_m: float | None = None


class _NoBiasWalk:
    """Stands in for the IMU's bias-walk noise block when the walk is off (the kernel's argument is never read)."""

    arr = np.zeros((1, 6))


class SimVehicle:
    """Physics, sensors and faults of one vehicle for one scenario."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        # one child stream per sensor; appending children keeps the earlier ones' samples unchanged
        seeds = np.random.SeedSequence(scenario.seed).spawn(9)
        (self.rng_imu, self.rng_esc, self.rng_uwb, self.rng_misc, rng_gps, rng_mag,
         rng_baro, rng_imu_bias, rng_esc_current) = (np.random.default_rng(s) for s in seeds)
        af = scenario.vehicle
        ph = scenario.physics
        start = RigidBodyState.at_rest(scenario.initial_position_m, scenario.initial_yaw_rad, af.n_rotors)
        self.quad = Quadrotor(af, start, integrator=ph.integrator, crash_speed_m_s=ph.crash_speed_m_s,
                              crash_tilt_rad=ph.crash_tilt_rad, wind_m_s=ph.wind_m_s)
        self.imu = Imu(scenario.imu, self.rng_imu, rng_imu_bias)
        self.esc = EscTelemetry(scenario.esc, af.n_rotors, self.rng_esc, rng_esc_current)
        self.uwb = UwbTag(scenario.uwb, list(scenario.anchors), self.rng_uwb)
        self.gps = Gps(scenario.gps, rng_gps)
        self.mag = Magnetometer(scenario.mag, rng_mag)
        self.baro = Barometer(scenario.baro, rng_baro)
        self._gps_period_us = round(1e6 / scenario.gps.rate_hz)
        self._mag_period_us = 20_000
        self._baro_period_us = 20_000
        self.dt_us = ph.dt_us
        self._dt_s = self.dt_us * 1e-6
        self._imu_period_us = round(1e6 / scenario.imu.rate_hz)
        self._esc_period_us = round(1e6 / scenario.esc.rate_hz)
        self._truth_period_us = round(1e6 / scenario.mocap_rate_hz)
        self.t_us = 0
        self._pending_ranges: list[RangeMeasurement] = []
        self._schedule: list[tuple[int, bool, FaultEvent]] = []
        for ev in scenario.faults:
            self._schedule.append((ev.t_us, True, ev))
            if ev.duration_us is not None:
                self._schedule.append((ev.t_us + ev.duration_us, False, ev))
        self._schedule.sort(key=lambda item: (item[0], not item[1]))
        self._next_fault = 0
        self._next_fault_us = self._schedule[0][0] if self._schedule else _NEVER_US
        self.events: list[VehicleEvent] = []
        self._contact = self.quad.contact
        # the per-step kernel's flags and arrays (sitl/_kernels.py): the physics step, the IMU sample (and its bias
        # walk), the ESC sample (and its noise); the noise blocks are refilled in place, so references stay valid
        self._phys_flags = _k.F_PHYSICS | (_k.F_RK4 if ph.integrator == "rk4" else 0)
        self._imu_flags = _k.F_IMU | (_k.F_BIAS_WALK if self.imu._bias_noise is not None else 0)
        self._esc_flags = _k.F_ESC | (_k.F_ESC_NOISE if self.esc.noisy else 0)
        self._n = n = af.n_rotors
        self._ny = ny = 13 + n
        self._out = np.zeros(6 + 2 * n)
        # one arena holds every array the kernel reads (one argument instead of sixteen): the models' arrays are
        # replaced by views of it (they only ever write into them in place, so the views stay theirs)
        q, imu, esc = self.quad, self.imu, self.esc
        bias_holder = imu._bias_noise if imu._bias_noise is not None else _NoBiasWalk()
        owners = [(q, "_ya"), (q, "_acca"), (self, "_out"), (q, "_cmda"), (q, "_par"), (q, "_rotors"), (q, "_work"),
                  (imu, "ipar"), (imu, "bias_state"), (esc, "kpar"), (imu._noise, "arr"), (bias_holder, "arr"),
                  (esc._noise, "arr")]
        self._arena, views = _k.pack([getattr(o, a) for o, a in owners], n)
        for (o, a), view in zip(owners, views, strict=True):
            setattr(o, a, view)
        # y | acc | out are contiguous at the arena's start: one tolist() reads a step's results
        self._head = self._arena[:ny + 3 + 6 + 2 * n]
        self._rows = np.zeros((64, ny + 3 + 6 + 2 * n + 1))  # step_block: one step's head and sample flags per row

    # ----------------------------------------------------------------------------------------- control --
    def set_rotor_commands(self, omega_cmd_rad_s: list[float]) -> None:
        """Commanded rotor speed magnitudes, rad/s (held until the next call)."""
        self.quad.set_rotor_commands(omega_cmd_rad_s)

    @property
    def state(self) -> RigidBodyState:
        return self.quad.state

    @property
    def crashed(self) -> bool:
        return self.quad.contact is ContactState.CRASHED

    # ------------------------------------------------------------------------------------------ faults --
    def apply_fault(self, ev: FaultEvent, on: bool) -> VehicleEvent:
        """Switch a fault on or off now (used by the schedule and by MAVLink failure injection)."""
        q, uwb, imu = self.quad, self.uwb, self.imu
        k = ev.kind
        idx = {self.scenario.anchor_index(a) for a in ev.anchors} if ev.anchors else set()
        if k == "propeller_loss":
            (q.remove_propeller if on else q.restore_rotor)(ev.rotor - 1)  # type: ignore[operator]
        elif k == "motor_off":
            (q.fail_motor if on else q.restore_rotor)(ev.rotor - 1)  # type: ignore[operator]
        elif k == "uwb_dropout":
            uwb.faults.dropped = uwb.faults.dropped | idx if on else uwb.faults.dropped - idx
        elif k == "uwb_nlos":
            for i in idx:
                if on:
                    uwb.faults.nlos_bias_m[i] = ev.bias_m
                else:
                    uwb.faults.nlos_bias_m.pop(i, None)
        elif k == "uwb_outliers":
            rates = uwb.faults.extra_outlier_rate
            rates[ev.size] = rates.get(ev.size, 0.0) + (ev.rate if on else -ev.rate)
        elif k == "uwb_off":
            uwb.faults.off = on
        elif k == "uwb_garbage":
            uwb.faults.garbage = on
        elif k == "imu_off":
            imu.off = on
        elif k == "imu_stuck":
            imu.stuck = on
        elif k == "gyro_bias":
            sign = 1.0 if on else -1.0
            imu.add_bias(gyro_rad_s=tuple(sign * v for v in ev.vector))  # type: ignore[arg-type]
        elif k == "accel_bias":
            sign = 1.0 if on else -1.0
            imu.add_bias(accel_m_s2=tuple(sign * v for v in ev.vector))  # type: ignore[arg-type]
        elif k == "wind":
            q.wind_m_s = ev.vector if on else (0.0, 0.0, 0.0)
        elif k == "gps_off":
            self.gps.off = on or not self.scenario.gps.enabled
        else:  # pragma: no cover - kinds are validated when the scenario is parsed
            raise ValueError(f"unknown fault kind {k!r}")
        event = VehicleEvent(self.t_us, "fault_on" if on else "fault_off", ev.describe())
        self.events.append(event)
        return event

    # -------------------------------------------------------------------------------------------- step --
    def step(self) -> StepOutput:
        """Advance one physics step and return what the sensors produced at the new time."""
        q = self.quad
        self.t_us = t = self.t_us + self.dt_us
        events: list[VehicleEvent] | None = None
        # the samples due now; their noise rows are taken whether or not a fault silences the sensor
        sflags = i_imu = i_bias = i_esc = 0
        if t % self._imu_period_us == 0:
            imu = self.imu
            sflags = self._imu_flags
            i_imu = imu._noise.take()
            if sflags & _k.F_BIAS_WALK:
                i_bias = imu._bias_noise.take()  # type: ignore[union-attr]
        if t % self._esc_period_us == 0:
            sflags |= self._esc_flags
            i_esc = self.esc.take_noise()
        if (q._cmd_version != q._key_cmd or q._stopped is not q._key_stopped
                or q._ok_version != q._key_ok):
            q._refresh_cmd()
        # sample in the same kernel call unless a fault is due (the faults act before this step's samples)
        fault_due = t >= self._next_fault_us
        if q.contact is _AIRBORNE:
            dt_s = self._dt_s
            if dt_s != q._lag_h:
                q._set_lag(dt_s)
            flags = self._phys_flags if fault_due else self._phys_flags | sflags
            touched = K.vehicle_step_packed(self._arena, flags, i_imu, i_bias, i_esc)
            head = self._head.tolist()
            ny = self._ny
            q._y = head[:ny]
            q._acc = head[ny:ny + 3]
            if touched:
                q._touch_down()
                q._sync_arrays()
        else:
            q._step_on_ground(self._dt_s, q._cmd_signed)
            q._sync_after_ground_step()
            flags = touched = 0
        if fault_due:
            sched = self._schedule
            events = []
            while self._next_fault < len(sched) and sched[self._next_fault][0] <= t:
                _, on, ev = sched[self._next_fault]
                self._next_fault += 1
                events.append(self.apply_fault(ev, on))
            self._next_fault_us = sched[self._next_fault][0] if self._next_fault < len(sched) else _NEVER_US
        if sflags and (touched or not flags & sflags):  # not sampled yet: the sensors alone
            K.vehicle_step_packed(self._arena, sflags, i_imu, i_bias, i_esc)
            head = self._head.tolist()
        return self._finish(t, events, head if sflags else None, sflags)

    def _finish(self, t: int, events: list[VehicleEvent] | None, head: list[float] | None,
                sflags: int) -> StepOutput:
        """The rest of a step at ``t``, after its physics and kernel samples (``head``: y | acc | outputs, the
        samples of ``sflags``; ``events``: the step's fault events so far, or None): contact events, the IMU and ESC
        samples, truth, GPS, magnetometer, barometer, UWB; returns the step's output."""
        q = self.quad
        imu_s = esc_s = truth = gps = mag = baro = None
        contact = q.contact
        if contact is not self._contact:
            kind = {ContactState.CRASHED: "crash", ContactState.RESTING: "touchdown",
                    ContactState.AIRBORNE: "liftoff"}[contact]
            speed = q.impact_speed_m_s
            detail = f"impact {speed:.2f} m/s" if speed is not None and kind != "liftoff" else ""
            event = VehicleEvent(t, kind, detail)
            self.events.append(event)
            if events is None:
                events = []
            events.append(event)
            self._contact = contact
        # the integrated state, read without copies (position, velocity, quaternion, body rate, rotor speeds): the
        # vehicle and its physics are one unit; the accessors (kinematics(), state) copy, at 1 kHz that shows
        y = q._y
        if sflags:
            assert head is not None
            o = self._ny + 3  # the sensor outputs' start in head
            if sflags & _k.F_IMU:
                imu = self.imu
                gyro, accel = (head[o], head[o + 1], head[o + 2]), (head[o + 3], head[o + 4], head[o + 5])
                if imu.off or imu.stuck:
                    imu_s = imu.emit(t, gyro, accel)
                else:
                    imu_s = imu._last = _new(ImuSample, (t, gyro, accel))
            if sflags & _k.F_ESC:
                n, o = self._n, o + 6
                esc_s = _new(EscSample, (t, tuple(head[o:o + n]), self.esc.measure_currents(head[o + n:o + 2 * n]),
                                         q._last_cmd_tuple))
        if t % self._truth_period_us == 0:
            acc = q._acc
            truth = _new(TruthSample, (t, (y[0], y[1], y[2]), (y[3], y[4], y[5]), (y[6], y[7], y[8], y[9]),
                                           (y[10], y[11], y[12]), (acc[0], acc[1], acc[2])))
        if t % self._gps_period_us == 0 and not self.gps.off:
            gps = self.gps.sample(t, (y[0], y[1], y[2]), (y[3], y[4], y[5]))
        if t % self._mag_period_us == 0 and not self.mag.off:
            mag = self.mag.sample(q.rotation_rows())
        if t % self._baro_period_us == 0 and not self.baro.off:
            baro = self.baro.sample(t, y[2])
        uwb = self.uwb
        if uwb.due(t):
            r_wb = q.rotation_rows() if uwb.params.orientation_bias_m else None
            m = uwb.exchange(t, (y[0], y[1], y[2]), (y[3], y[4], y[5]), r_wb)
            if m is not None:
                self._pending_ranges.append(m)
        ranges = ()
        pending = self._pending_ranges
        if pending and pending[0].rx_t_us <= t:
            received, later = [], []
            for m in pending:
                (received if m.rx_t_us <= t else later).append(m)
            ranges = tuple(received)
            self._pending_ranges = later
        return _new(StepOutput, (t, imu_s, esc_s, truth, ranges, tuple(events) if events else (), gps, mag, baro))

    def step_block(self, n: int) -> list[StepOutput]:
        """``n`` consecutive :meth:`step` calls (same rotor commands throughout); their outputs in order.

        The fast path: airborne stretches without a fault due run in one ``vehicle_block`` kernel call per up to
        64 steps; the steps it leaves (on the floor, a fault due, a noise block used up) go through :meth:`step`.
        The outputs are those of :meth:`step`, float for float (``tests/sitl/test_vehicle_core.py``)."""
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"step_block needs a whole number of steps >= 0, got {n!r}")
        outs: list[StepOutput] = []
        q, imu, esc = self.quad, self.imu, self.esc
        imu_noise, bias_noise, esc_noise = imu._noise, imu._bias_noise, esc._noise
        ny, dt_us, block_rows = self._ny, self.dt_us, self._rows
        while len(outs) < n:
            if q.contact is not _AIRBORNE:
                outs.append(self.step())
                continue
            if (q._cmd_version != q._key_cmd or q._stopped is not q._key_stopped
                    or q._ok_version != q._key_ok):
                q._refresh_cmd()
            if self._dt_s != q._lag_h:
                q._set_lag(self._dt_s)
            done, touched, i_imu, i_bias, i_esc = K.vehicle_block(
                self._arena, block_rows, min(n - len(outs), block_rows.shape[0]), self.t_us, dt_us,
                self._imu_period_us, self._esc_period_us, self._phys_flags, self._imu_flags, self._esc_flags,
                imu_noise._i, bias_noise._i if bias_noise is not None else 0, esc_noise._i, self._next_fault_us)
            if done == 0:
                outs.append(self.step())
                continue
            imu_noise._i, esc_noise._i = i_imu, i_esc
            if bias_noise is not None:
                bias_noise._i = i_bias
            rows = block_rows[:done].tolist()
            for j, head in enumerate(rows):
                self.t_us = t = self.t_us + dt_us
                sflags = int(head[-1])
                q._y = head[:ny]
                q._acc = head[ny:ny + 3]
                if touched and j == done - 1:  # below the floor: settle, then this step's samples
                    q._touch_down()
                    q._sync_arrays()
                    if sflags:
                        K.vehicle_step_packed(self._arena, sflags, i_imu, i_bias, i_esc)
                        head = self._head.tolist()
                        if sflags & _k.F_IMU:
                            imu_noise._i = i_imu + 1
                            if bias_noise is not None:
                                bias_noise._i = i_bias + 1
                        if sflags & _k.F_ESC and esc.noisy:
                            esc_noise._i = i_esc + 1
                outs.append(self._finish(t, None, head, sflags))
        return outs
