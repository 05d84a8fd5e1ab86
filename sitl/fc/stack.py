"""The emulated PX4 flight stack: estimator + commander + navigator + controllers behind ``VehicleCommands``.

:class:`FlightStack` is pure (no I/O, no clock): the runner feeds it sensor samples and calls :meth:`tick` once per
physics step with the simulated time; it returns the rotor speed commands. The MAVLink endpoint calls its
``VehicleCommands`` methods and :meth:`snapshot`.

Rates (integer µs, decimated from the physics step): estimator prediction 250 Hz on the averaged IMU samples,
rate control and allocation 500 Hz, attitude control 250 Hz, position control, navigator and commander 50 Hz —
PX4's order of magnitude (its rate loop follows the gyro, the position loop the estimator).

Fault injection (MAV_CMD_INJECT_FAILURE, PX4 ``SYS_FAILURE_EN``) maps onto the simulation through the ``faults``
callback the runner provides: motor off → the motor stops (the thesis' propeller loss), gyro/accel off or stuck →
IMU faults, GPS off, VIO off → external vision ignored, distance sensor (the UWB tag) off/garbage/intermittent.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sitl.constants import GRAVITY_M_S2
from sitl.fc.boot import boot_timeline
from sitl.fc.commander import (
    HOLD,
    LAND,
    MISSION,
    OFFBOARD,
    RTL,
    TAKEOFF,
    Commander,
    CommanderInputs,
)
from sitl.fc.control import (
    AttitudeController,
    ControlAllocator,
    PositionController,
    RateController,
    TrajectorySetpoint,
    quat_from_thrust_and_yaw,
)
from sitl.fc.estimator import NavEstimate, OnboardEstimator
from sitl.fc.land_detector import LandDetector
from sitl.fc.navigator import NavEvents, Navigator
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.vehicle_interface import (
    AttitudeTarget,
    AttitudeTargetState,
    BatteryState,
    CommandRequest,
    CommandResult,
    ExternalVisionSample,
    GeoPoint,
    GroundTruth,
    ImuSample,
    ManualControlInput,
    MissionProgress,
    MotorThrustSetpoint,
    PositionTarget,
    PositionTargetState,
    SensorHealth,
    StatusTextQueue,
    VehicleSnapshot,
    build_snapshot,
)
from sitl.physics.airframe import Airframe
from sitl.sensors.navsensors import Magnetometer
from uwbproto.frames import LocalProjection
from uwbproto.mavlink import MavResult, MavSeverity
from uwbproto.rotation import euler_zyx_from_quat, yaw_from_quat

__all__ = ["FlightStack", "FlightStackConfig", "FaultSink", "ParamView"]

Vec3 = tuple[float, float, float]
NAN = math.nan
FaultSink = Callable[[str, bool, dict], None]

# MAV_CMD_INJECT_FAILURE units and types (MAVLink common FAILURE_UNIT / FAILURE_TYPE)
UNIT_GYRO, UNIT_ACCEL, UNIT_MAG, UNIT_BARO, UNIT_GPS, UNIT_FLOW, UNIT_VIO, UNIT_DISTANCE = 0, 1, 2, 3, 4, 5, 6, 7
UNIT_BATTERY, UNIT_MOTOR = 100, 101
TYPE_OK, TYPE_OFF, TYPE_STUCK, TYPE_GARBAGE, TYPE_WRONG, TYPE_SLOW, TYPE_DELAYED, TYPE_INTERMITTENT = range(8)


class ParamView:
    """Cached float reads of the parameter table; ``version`` changes whenever any parameter does, so loops can
    cache their gains and refetch only then."""

    def __init__(self, table: ParameterTable) -> None:
        self.table = table
        self.version = 0
        self._cache: dict[str, float] = {}
        table.subscribe(self._changed)

    def _changed(self, name: str, _value: float | int) -> None:
        self._cache.pop(name, None)
        self.version += 1

    def __call__(self, name: str) -> float:
        v = self._cache.get(name)
        if v is None:
            v = self._cache[name] = float(self.table.get(name))
        return v


@dataclass(frozen=True, slots=True)
class FlightStackConfig:
    """How this vehicle navigates and behaves (set from the scenario's ``[px4]`` table)."""

    aiding: str = "gps"  # "gps" | "vision" (external vision from ODOMETRY, GPS off)
    profile: str = "headless"  # "headless" | "strict" (PX4 v1.16 SIH behaviour without manual control)
    home: GeoPoint = GeoPoint(47.397742, 8.545594, 488.0)
    battery_capacity_wh: float = 25.0
    battery_cells: int = 3
    battery_min_remaining: float = 0.5  # like PX4 SITL's SIM_BAT_MIN_PCT: the simulated drain stops here
    electrical_efficiency: float = 0.6
    allocation: str = "motor"  # torque normalisation: "motor" (thesis vehicles) | "px4" (PX4's; sitl.fc.control)
    boot: str = "fast"  # boot timeline: "fast" | "px4" (PX4 v1.16 SITL's; sitl.fc.boot)


@dataclass
class _OffboardInput:
    kind: str = ""  # "position" | "attitude" | "motors"
    position: PositionTarget | None = None
    attitude: AttitudeTarget | None = None
    motors: MotorThrustSetpoint | None = None
    last_us: int | None = None


@dataclass
class _Battery:
    remaining: float = 1.0
    consumed_wh: float = 0.0


@dataclass
class _Faults:
    vio_off: bool = False
    gps_off: bool = False
    mag_off: bool = False
    imu_off: bool = False
    motors_failed: set[int] = field(default_factory=set)


class FlightStack:
    """Implements :class:`sitl.mavlink.vehicle_interface.VehicleCommands` for one simulated vehicle."""

    def __init__(self, airframe: Airframe, params: ParameterTable, config: FlightStackConfig | None = None, *,
                 faults: FaultSink | None = None, start_position_m: Vec3 = (0.0, 0.0, 0.0),
                 start_yaw_rad: float = 0.0, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.af = airframe
        self.params = params
        self.cfg = config or FlightStackConfig()
        self._faults_sink = faults
        self.g = gravity_m_s2
        self.param = ParamView(params)
        self.texts = StatusTextQueue()
        self.projection = LocalProjection(self.cfg.home.lat_deg, self.cfg.home.lon_deg, self.cfg.home.alt_amsl_m)
        self.hover_thrust = airframe.mass_kg * gravity_m_s2 / (airframe.n_rotors * airframe.thrust_max_N)
        self.est = OnboardEstimator(position_m=start_position_m, yaw_rad=start_yaw_rad, gravity_m_s2=gravity_m_s2)
        self.pos_ctrl = PositionController(self.param, self.hover_thrust, gravity_m_s2)
        self.att_ctrl = AttitudeController(self.param)
        self.rate_ctrl = RateController(self.param)
        self.alloc = ControlAllocator(airframe, self.cfg.allocation)
        self.boot = boot_timeline(self.cfg.boot)
        # the airframe's rotor constants as plain floats for the 500 Hz rate loop (no numpy scalars per step)
        self._spin = tuple(float(x) for x in airframe.rotor_spin)
        self.rate_ctrl.bind(self.alloc, np.array(self._spin, dtype=float), float(airframe.thrust_min_N),
                            float(airframe.thrust_max_N), float(airframe.kappa_f_N_s2))
        self.landdet = LandDetector(self.param, self.hover_thrust)
        self.nav = Navigator(self.param, self._text, self.projection)
        self.cmdr = Commander(self.param, self._text)
        self.home_m: Vec3 | None = None
        self.home_yaw = 0.0
        self.offboard = _OffboardInput()
        self.manual: ManualControlInput | None = None
        self.battery = _Battery()
        self.faults = _Faults()
        self.now_us = 0
        self._imu_sum = [0.0] * 6
        self._imu_n = 0
        self._last_imu: ImuSample | None = None
        self._imu_raw: tuple[int, Vec3, Vec3] | None = None
        self._last_gyro: Vec3 = (0.0, 0.0, 0.0)
        self._esc_speed_rad_s: tuple[float, ...] = (0.0,) * airframe.n_rotors
        self._esc_current_A: tuple[float, ...] = ()
        self._next_est_us = 0
        self._next_rate_us = 0
        self._next_att_us = 0
        self._next_pos_us = 0
        self._q_sp: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self._thrust_sp = 0.0
        self._rate_sp: Vec3 = (0.0, 0.0, 0.0)
        self._yaw_rate_ff = 0.0
        self._motor_u = [0.0] * airframe.n_rotors
        self._control_kind = "off"  # off | idle | trajectory | attitude | rates | motors
        self._traj_sp: TrajectorySetpoint | None = None
        self._events = NavEvents()
        self._ground_truth: GroundTruth | None = None
        self._last_ev_us: int | None = None
        self._gcs_connected = False
        self._last_gcs_hb_us: int | None = None
        self._last_rotor_cmd = [0.0] * airframe.n_rotors
        self._prev_mode = self.cmdr.nav_mode
        self._attitude_fail_since_us: int | None = None
        self._snap_text_seq = -1
        self._snap_reached = 0
        self._outer_ticks = 0
        self._slow_key: tuple | None = None
        self._slow_fields: dict | None = None
        self.attitude_failure = False
        if self.cfg.aiding == "vision" and int(params.get("EKF2_EV_CTRL")) == 0:
            params.set("EKF2_EV_CTRL", 15)  # horizontal + vertical position, velocity, yaw
            params.set("EKF2_HGT_REF", 3)  # vision
        if self.cfg.profile == "headless" and int(params.get("COM_RC_IN_MODE")) != 4:
            params.set("COM_RC_IN_MODE", 4)  # no manual control expected: sticks count as centred

    # ---------------------------------------------------------------------------------------- utilities --
    def _text(self, severity: int, text: str) -> None:
        self.texts.push(MavSeverity(severity), text)

    def _inputs(self, landed: bool | None = None) -> CommanderInputs:
        est = self.est.estimate()
        return CommanderInputs(
            now_us=self.now_us,
            landed=self.landdet.landed if landed is None else landed,
            position_valid=est.position_valid and est.eph_m <= self.param("COM_POS_FS_EPH")
            and self.boot.position_ready(self.now_us),
            altitude_valid=est.altitude_valid,
            position_z_m=est.position_m[2],
            home_valid=self.home_m is not None,
            offboard_signal=self._offboard_signal(),
            gcs_connected=self._gcs_connected,
            last_gcs_heartbeat_us=self._last_gcs_hb_us,
            sensors_ok=not self.faults.imu_off and self._imu_raw is not None,
            battery_warning=self._battery_warning(),
            geofence_breached=self._geofence_breached(est),
            manual_control_present=self._manual_present(),
        )

    def _offboard_signal(self) -> bool:
        last = self.offboard.last_us
        return last is not None and self.now_us - last < self.param("COM_OF_LOSS_T") * 1e6

    def _manual_present(self) -> bool:
        return self.manual is not None and self.now_us - self.manual.time_us < self.param("COM_RC_LOSS_T") * 1e6

    def _battery_warning(self) -> int:
        r = self.battery.remaining
        if r <= self.param("BAT_EMERGEN_THR"):
            return 3
        if r <= self.param("BAT_CRIT_THR"):
            return 2
        if r <= self.param("BAT_LOW_THR"):
            return 1
        return 0

    def _geofence_breached(self, est: NavEstimate) -> bool:
        if self.home_m is None:
            return False
        hmax, vmax = self.param("GF_MAX_HOR_DIST"), self.param("GF_MAX_VER_DIST")
        dx, dy = est.position_m[0] - self.home_m[0], est.position_m[1] - self.home_m[1]
        return (hmax > 0 and math.hypot(dx, dy) > hmax) or (vmax > 0 and est.position_m[2] - self.home_m[2] > vmax)

    def set_link_status(self, gcs_connected: bool, last_gcs_heartbeat_us: int | None) -> None:
        """From the MAVLink endpoint (``gcs_link_status``), once per tick or so."""
        self._gcs_connected = gcs_connected
        self._last_gcs_hb_us = last_gcs_heartbeat_us

    # --------------------------------------------------------------------------------------- sensor input --
    def on_imu(self, t_us: int, gyro_rad_s: Vec3, accel_m_s2: Vec3) -> None:
        if self.faults.imu_off:
            return
        s = self._imu_sum
        s[0] += gyro_rad_s[0]
        s[1] += gyro_rad_s[1]
        s[2] += gyro_rad_s[2]
        s[3] += accel_m_s2[0]
        s[4] += accel_m_s2[1]
        s[5] += accel_m_s2[2]
        self._imu_n += 1
        self._last_gyro = gyro_rad_s
        self._imu_raw = (t_us, gyro_rad_s, accel_m_s2)  # the ImuSample record is built only for a snapshot

    def _imu_sample(self) -> ImuSample | None:
        raw = self._imu_raw
        if raw is None:
            return None
        last = self._last_imu
        if last is None or last.t_us != raw[0]:
            last = self._last_imu = ImuSample(*raw)
        return last

    def on_esc(self, speed_rad_s: tuple[float, ...], current_A: tuple[float, ...] = ()) -> None:
        """Measured rotor speed magnitudes |Ω_i| (rad/s) and currents (A) from the ESC telemetry, motor order."""
        self._esc_speed_rad_s = speed_rad_s
        self._esc_current_A = current_A

    def on_gps(self, t_us: int, position_m: Vec3, velocity_m_s: Vec3, eph_m: float) -> None:
        if self.faults.gps_off or self.cfg.aiding != "gps":
            return
        if self._ev_enabled() and self._last_ev_us is not None and t_us - self._last_ev_us < 500_000:
            return  # fresh external vision wins
        self.est.aid_position(t_us, position_m, velocity_m_s, "gps", eph_m)

    def on_mag(self, t_us: int, field_body: Vec3) -> None:
        if self.faults.mag_off:
            return
        R = self.est.rotation_matrix()
        # remove the yaw: R_tilt = Rz(−ψ) R
        psi = self.est.yaw_rad
        c, s = math.cos(-psi), math.sin(-psi)
        tilt = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
        self.est.aid_heading(t_us, Magnetometer.heading_from(field_body, tilt), "mag")

    def on_baro(self, t_us: int, altitude_m: float) -> None:
        self.est.aid_baro(t_us, altitude_m)

    def on_ground_truth(self, truth: GroundTruth) -> None:
        self._ground_truth = truth

    def on_vehicle_event(self, kind: str, detail: str) -> None:
        """Physical events from the simulation that a real autopilot would notice (an impact)."""
        if kind == "crash":
            self._text(MavSeverity.CRITICAL, f"Crash detected: {detail}\t" if detail else "Crash detected\t")

    def _failure_detector(self, est: NavEstimate) -> None:
        """PX4's attitude failure detector: roll or pitch beyond FD_FAIL_R / FD_FAIL_P for FD_FAIL_*_TTRI.
        With CBRK_FLIGHTTERM set (the v1.16 default) PX4 only reports it; so does this emulation."""
        roll_rad, pitch_rad, _ = euler_zyx_from_quat(est.q_wxyz)
        roll, pitch = math.degrees(roll_rad), math.degrees(pitch_rad)
        bad = self.cmdr.armed and (abs(roll) > self.param("FD_FAIL_R") or abs(pitch) > self.param("FD_FAIL_P"))
        if not bad:
            self._attitude_fail_since_us = None
            return
        if self._attitude_fail_since_us is None:
            self._attitude_fail_since_us = self.now_us
        ttri = min(self.param("FD_FAIL_R_TTRI"), self.param("FD_FAIL_P_TTRI"))
        if not self.attitude_failure and self.now_us - self._attitude_fail_since_us >= ttri * 1e6:
            self.attitude_failure = True
            self._text(MavSeverity.CRITICAL, f"Attitude failure detected (roll {roll:.0f} deg, pitch {pitch:.0f} deg)\t")

    def _ev_enabled(self) -> bool:
        return int(self.param("EKF2_EV_CTRL")) != 0

    # ---------------------------------------------------------------------------------------------- tick --
    def tick(self, now_us: int) -> list[float]:
        """Run the loops due at ``now_us``; returns rotor speed commands (magnitudes, rad/s)."""
        self.now_us = now_us
        if now_us >= self._next_est_us and self._imu_n:
            s, n = self._imu_sum, self._imu_n
            self.est.predict(now_us, (s[0] / n, s[1] / n, s[2] / n), (s[3] / n, s[4] / n, s[5] / n))
            self._imu_sum = [0.0] * 6
            self._imu_n = 0
            self._next_est_us = now_us + 4000
        if now_us >= self._next_pos_us:
            self._next_pos_us = now_us + 20000
            self._outer_loop(now_us)
        if now_us >= self._next_att_us:
            self._next_att_us = now_us + 4000
            self._attitude_loop()
        if now_us >= self._next_rate_us:
            dt = 0.002
            self._next_rate_us = now_us + 2000
            self._rate_loop(dt)
        return self._last_rotor_cmd

    def _outer_loop(self, now_us: int) -> None:
        self._outer_ticks += 1
        est = self.est.estimate()
        if self.home_m is None and est.position_valid and self.boot.home_allowed(now_us):
            self.home_m = est.position_m
            self.home_yaw = est.yaw_rad
            self.nav.set_home(self.home_m)
        self._drain_battery(0.02)
        self._failure_detector(est)
        cmd = self.cmdr
        # the land detector first: the commander's inputs carry its verdict of this tick (the other inputs do not
        # depend on it)
        landed = self.landdet.update(now_us, cmd.armed, est.position_m[2], est.velocity_m_s, est.omega_rad_s,
                                  self._thrust_sp if self._control_kind not in ("off", "idle") else 0.0)
        inp = self._inputs(landed)
        cmd.tick(inp)
        mode = cmd.nav_mode
        if mode != self._prev_mode:
            self._on_mode_entry(mode, est)
            self._prev_mode = mode
        ev = NavEvents()
        self._events = ev
        sp: TrajectorySetpoint | None = None
        kind = "trajectory"
        if not cmd.armed:
            kind = "off"
            self.pos_ctrl.reset()
        elif mode == TAKEOFF:
            sp = self.nav.takeoff_step(est, cmd.armed, now_us, ev)
            if sp is None:
                kind = "idle"
            if ev.takeoff_complete:
                cmd.user_mode = HOLD if cmd.user_mode == TAKEOFF else cmd.user_mode
                cmd.nav_mode = HOLD
                self._prev_mode = HOLD
                self.nav.hold_m = self.nav.hold_m  # keep the takeoff point as the hold point
        elif mode == HOLD:
            if landed and cmd.armed and self.nav.motion is None:
                kind = "idle"
            else:
                sp = self.nav.hold_step(est, now_us)
        elif mode == LAND:
            if cmd.descend_mode() and not est.position_valid:
                sp = TrajectorySetpoint((NAN, NAN, NAN), (NAN, NAN, -self.param("MPC_LAND_SPEED")),
                                        (0.0, 0.0, NAN), self.nav.hold_yaw)
                ev.landing = True
            else:
                sp = self.nav.land_step(est, ev, now_us)
            if landed:
                kind = "idle"
        elif mode == RTL:
            sp = self.nav.rtl_step(est, now_us, ev)
            if landed and ev.landing:
                kind = "idle"
        elif mode == MISSION:
            if landed and not self.nav.mission.climbing_first and self.nav.mission.finished:
                kind = "idle"
            else:
                sp = self.nav.mission_step(est, now_us, ev)
            if ev.mission_finished:
                cmd.user_mode = HOLD
                cmd.nav_mode = HOLD
                self._prev_mode = HOLD
        elif mode == OFFBOARD:
            kind = self._offboard_kind()
            if kind == "trajectory" and self.offboard.position is not None:
                p = self.offboard.position
                yaw = p.yaw_enu_rad if math.isfinite(p.yaw_enu_rad) else (
                    self.nav.hold_yaw if math.isfinite(self.nav.hold_yaw) else est.yaw_rad)
                sp = TrajectorySetpoint(p.position_enu_m, p.velocity_enu_m_s, p.acceleration_enu_m_s2, yaw,
                                        p.yaw_rate_enu_rad_s)
                if math.isfinite(p.yaw_rate_enu_rad_s) and not math.isfinite(p.yaw_enu_rad):
                    self.nav.hold_yaw = est.yaw_rad
        else:  # POSCTL, ALTCTL, STABILIZED, MANUAL, ACRO
            sp = self._manual_setpoint(est, mode, ev)
        if kind == "trajectory" and sp is None:
            sp = self.nav.hold_step(est, now_us)
        self._control_kind = kind
        self._traj_sp = sp
        cmd.update_landed_state(landed, ev.climbing, ev.landing)
        if kind == "trajectory" and sp is not None:
            thrust_w, collective = self.pos_ctrl.update(0.02, est.position_m, est.velocity_m_s,
                                                        est.acceleration_m_s2, sp)
            yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else est.yaw_rad
            if math.isfinite(sp.yaw_rate_rad_s) and not math.isfinite(sp.yaw_rad):
                yaw = est.yaw_rad + sp.yaw_rate_rad_s * 0.02
            n = math.sqrt(thrust_w[0] ** 2 + thrust_w[1] ** 2 + thrust_w[2] ** 2)
            z = (thrust_w[0] / n, thrust_w[1] / n, thrust_w[2] / n) if n > 1e-6 else (0.0, 0.0, 1.0)
            self._q_sp = quat_from_thrust_and_yaw(z, yaw)
            self._thrust_sp = collective
            self._yaw_rate_ff = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
        elif kind in ("idle", "off"):
            self._thrust_sp = 0.0
            self._q_sp = quat_from_thrust_and_yaw((0.0, 0.0, 1.0), est.yaw_rad)
            self.rate_ctrl.reset()

    def _on_mode_entry(self, mode, est: NavEstimate) -> None:  # noqa: ANN001
        if mode == HOLD:
            self.nav.enter_hold_braking(est, self.now_us)
        elif mode == LAND:
            self.nav.reset_land()
            self.nav.enter_land(est)
        elif mode == RTL:
            self.nav.reset_rtl()
            self.nav.reset_land()
            self.nav.enter_rtl(est)
        elif mode == OFFBOARD:
            self.nav.hold_yaw = est.yaw_rad
        elif mode == TAKEOFF:
            pass
        else:
            self.nav.enter_hold(est)

    def _offboard_kind(self) -> str:
        ob = self.offboard
        if ob.kind == "attitude" and ob.attitude is not None:
            return "rates" if ob.attitude.q_enu_flu is None else "attitude"
        if ob.kind == "motors" and ob.motors is not None:
            return "motors"
        return "trajectory"

    def _manual_setpoint(self, est: NavEstimate, mode, ev: NavEvents) -> TrajectorySetpoint:  # noqa: ANN001
        """Position/altitude-style modes from MANUAL_CONTROL sticks; without sticks, PX4 v1.16 ("strict") descends
        at MPC_LAND_SPEED holding xy (its flight task cannot run), the headless profile holds position."""
        P = self.param
        m = self.manual if self._manual_present() else None
        if m is None:
            if int(P("COM_RC_IN_MODE")) == 4:
                return self.nav.hold_step(est, self.now_us)
            hold = self.nav.hold_m or est.position_m
            return TrajectorySetpoint((hold[0], hold[1], NAN), (0.0, 0.0, -P("MPC_LAND_SPEED")), (NAN, NAN, NAN),
                                      self.nav.hold_yaw)
        yaw = est.yaw_rad
        fwd = 0.0 if math.isnan(m.x) else m.x
        right = 0.0 if math.isnan(m.y) else m.y
        thr = 0.5 if math.isnan(m.z) else m.z
        vmax = P("MPC_VEL_MANUAL")
        vx = vmax * (fwd * math.cos(yaw) + right * math.sin(yaw))
        vy = vmax * (fwd * math.sin(yaw) - right * math.cos(yaw))
        vz = (thr - 0.5) * 2 * (P("MPC_Z_VEL_MAX_UP") if thr > 0.5 else P("MPC_Z_VEL_MAX_DN"))
        yaw_rate = -math.radians(P("MPC_MAN_Y_MAX")) * (0.0 if math.isnan(m.r) else m.r)
        centred = abs(fwd) < 0.05 and abs(right) < 0.05 and abs(thr - 0.5) < 0.05
        if centred:
            return self.nav.hold_step(est, self.now_us)
        self.nav.hold_m = est.position_m
        return TrajectorySetpoint((NAN, NAN, NAN), (vx, vy, vz), (NAN, NAN, NAN), NAN, yaw_rate)

    def _attitude_loop(self) -> None:
        kind = self._control_kind
        est = self.est
        if kind in ("trajectory", "attitude"):
            if kind == "attitude":
                a = self.offboard.attitude
                assert a is not None and a.q_enu_flu is not None
                self._q_sp = a.q_enu_flu
                self._thrust_sp = a.thrust if math.isfinite(a.thrust) else self.hover_thrust
                self._yaw_rate_ff = 0.0
            self._rate_sp = self.att_ctrl.update(est.q, self._q_sp, self._yaw_rate_ff)
        elif kind == "rates":
            a = self.offboard.attitude
            assert a is not None
            self._rate_sp = tuple(0.0 if math.isnan(w) else w for w in a.body_rate_flu_rad_s)  # type: ignore
            self._thrust_sp = a.thrust if math.isfinite(a.thrust) else self.hover_thrust

    def _rate_loop(self, dt: float) -> None:
        af = self.af
        kind = self._control_kind
        if kind == "off" or self.cmdr.terminated:
            self._last_rotor_cmd = [0.0] * af.n_rotors
            self._motor_u = [0.0] * af.n_rotors
            return
        if kind == "idle":
            self._motor_u = [0.0] * af.n_rotors
            self._last_rotor_cmd = [af.omega_min_rad_s] * af.n_rotors
            return
        r = self._last_gyro[2]
        if kind == "motors":
            m = self.offboard.motors
            assert m is not None
            cmd = []
            for i, f in enumerate(m.thrust_n[: af.n_rotors]):
                if not math.isfinite(f) or f <= 0.0:
                    cmd.append(0.0)
                else:
                    s = math.sqrt(min(f, af.thrust_max_N) / af.kappa_f_N_s2)
                    cmd.append(abs(s - af.rotor_spin[i] * r))
            cmd += [0.0] * (af.n_rotors - len(cmd))
            self._last_rotor_cmd = cmd
            self._motor_u = [min(1.0, c / af.omega_max_rad_s) for c in cmd]
            return
        g, b = self._last_gyro, self.est.gyro_bias
        self._motor_u, self._last_rotor_cmd = self.rate_ctrl.step(dt, g[0] - b[0], g[1] - b[1], g[2] - b[2],
                                                                  self._rate_sp, self.landdet.landed,
                                                                  self._thrust_sp, r)

    def _drain_battery(self, dt_s: float) -> None:
        if not self.cmdr.armed:
            return
        # electrical power from the thrust the motors produce (ideal-rotor estimate from the hover power)
        thrust = sum(self._motor_u) * self.af.thrust_max_N
        hover_power_w = 9.2 * self.af.n_rotors  # ≈ P3 hover mechanical power 36.9 W
        mech = hover_power_w * (thrust / max(self.af.mass_kg * self.g, 1e-6)) ** 1.5
        elec = mech / self.cfg.electrical_efficiency
        self.battery.consumed_wh += elec * dt_s / 3600.0
        frac = 1.0 - self.battery.consumed_wh / self.cfg.battery_capacity_wh
        self.battery.remaining = max(self.cfg.battery_min_remaining, min(1.0, frac))

    # ------------------------------------------------------------------------------------- VehicleCommands --
    def arm(self, force: bool, now_us: int, reason: str = "external command") -> CommandResult:
        self.now_us = max(self.now_us, now_us)
        inp = self._inputs()
        res = self.cmdr.arm(force, inp, reason)
        if res.result == MavResult.ACCEPTED:
            est = self.est.estimate()
            self.landdet.reset_ground(est.position_m[2])
            if self.home_m is None or self.landdet.landed:
                if est.position_valid:
                    self.home_m = est.position_m
                    self.home_yaw = est.yaw_rad
                    self.nav.set_home(self.home_m)
            if self.cmdr.user_mode == TAKEOFF:
                self.nav.request_takeoff(self.nav.takeoff_alt_up_m if self.nav.takeoff_target_explicit else None)
            if self.cmdr.user_mode == MISSION and self.nav.mission_items:
                self.nav.start_mission(est, True, now_us)
        return res

    def disarm(self, force: bool, now_us: int) -> CommandResult:
        return self.cmdr.disarm(force, self._inputs())

    def set_mode(self, base_mode: int, main_mode: int, sub_mode: int, now_us: int) -> CommandResult:
        self.now_us = max(self.now_us, now_us)
        mode = (int(main_mode), int(sub_mode) if int(main_mode) == 4 else 0)
        if mode == (4, 0):
            mode = HOLD
        res = self.cmdr.request_mode(mode, self._inputs())
        if res.result == MavResult.ACCEPTED:
            est = self.est.estimate()
            if mode == MISSION:
                self.nav.start_mission(est, self.landdet.landed, now_us)
            elif mode == TAKEOFF:
                self.nav.request_takeoff(None)
        return res

    def takeoff(self, altitude_amsl_m: float | None, yaw_enu_rad: float | None, position: GeoPoint | None,
                now_us: int) -> CommandResult:
        self.now_us = max(self.now_us, now_us)
        inp = self._inputs()
        if not inp.position_valid:
            return CommandResult.denied("Takeoff denied! Please disarm and retry\t",
                                        result=MavResult.TEMPORARILY_REJECTED)
        alt_up = None
        if altitude_amsl_m is not None and math.isfinite(altitude_amsl_m) and self.home_m is not None:
            alt_up = altitude_amsl_m - (self.projection.alt0_m + self.home_m[2])
        self.nav.request_takeoff(alt_up)
        res = self.cmdr.request_mode(TAKEOFF, inp)
        return res

    def land(self, position: GeoPoint | None, yaw_enu_rad: float | None, now_us: int) -> CommandResult:
        self.now_us = max(self.now_us, now_us)
        self._text(MavSeverity.INFO, "Landing at current position\t")
        self.cmdr.user_mode = LAND
        self.cmdr.mode_changed_by_user_us = now_us
        self.cmdr._sticky.clear()  # noqa: SLF001 - a user mode change clears link-loss failsafes
        return CommandResult.accepted()

    def return_to_launch(self, now_us: int) -> CommandResult:
        self.now_us = max(self.now_us, now_us)
        if self.home_m is None:
            return CommandResult.denied("Return mode not available: no home position\t")
        return self.cmdr.request_mode(RTL, self._inputs())

    def reposition(self, position: GeoPoint | None, yaw_enu_rad: float | None, ground_speed_m_s: float | None,
                   change_mode: bool, now_us: int) -> CommandResult:
        self.now_us = max(self.now_us, now_us)
        est = self.est.estimate()
        if not self.cmdr.armed or self.landdet.landed:
            return CommandResult.denied("Reposition denied: vehicle not flying\t",
                                        result=MavResult.TEMPORARILY_REJECTED)
        if position is None:
            target = (NAN, NAN, NAN)
        else:
            lat, lon, alt = position.lat_deg, position.lon_deg, position.alt_amsl_m
            if math.isfinite(lat) and math.isfinite(lon):
                e, n, _ = self.projection.enu_from_global(lat, lon, 0.0)
            else:
                e, n = NAN, NAN
            up = alt - self.projection.alt0_m if math.isfinite(alt) else NAN
            target = (e, n, up)
        if change_mode or self.cmdr.nav_mode != HOLD:
            res = self.cmdr.request_mode(HOLD, self._inputs())
            if res.result != MavResult.ACCEPTED:
                return res
            self.nav.enter_hold(est)
            self._prev_mode = HOLD
        self.nav.request_reposition(est, target, yaw_enu_rad if yaw_enu_rad is not None else NAN, ground_speed_m_s,
                                    now_us)
        return CommandResult.accepted()

    def mission_start(self, first_item: int, last_item: int, now_us: int) -> CommandResult:
        """MAV_CMD_MISSION_START as PX4 v1.16's commander runs it: switch to AUTO.MISSION and arm ("Armed by
        mission start") if the pre-arm checks pass. Stricter than v1.16: a mission with an out-of-range item
        (``problem``, see sitl.mavlink.mission) is refused with PX4's "Mission start denied! No valid mission"."""
        self.now_us = max(self.now_us, now_us)
        items = self.nav.mission_items
        bad = next((it for it in items if getattr(it, "problem", "")), None)
        if not items or bad is not None:
            if bad is not None:
                self._text(MavSeverity.CRITICAL, f"Mission item {int(bad.seq)}: {bad.problem}\t")
            return CommandResult.denied("Mission start denied! No valid mission\t")
        res = self.cmdr.request_mode(MISSION, self._inputs())
        if res.result != MavResult.ACCEPTED:
            return res
        if not self.cmdr.armed:
            armed = self.arm(False, now_us, reason="mission start")  # starts the mission (user mode MISSION)
            if armed.result != MavResult.ACCEPTED:
                return CommandResult.denied("Mission start denied\t", result=MavResult.TEMPORARILY_REJECTED)
        else:
            self.nav.start_mission(self.est.estimate(), self.landdet.landed, now_us)
        if first_item > 0:
            self.nav.set_mission_current(first_item)
        return res

    def set_mission_current(self, seq: int, now_us: int) -> CommandResult:
        if self.nav.set_mission_current(seq):
            return CommandResult.accepted()
        return CommandResult.denied(result=MavResult.DENIED)

    def change_speed(self, speed_type: int, speed_m_s: float | None, now_us: int) -> CommandResult:
        if speed_m_s is None or not math.isfinite(speed_m_s) or speed_m_s <= 0:
            return CommandResult.accepted()
        self.nav.mission.speed_m_s = speed_m_s
        return CommandResult.accepted()

    def inject_failure(self, unit: int, failure_type: int, instance: int, now_us: int) -> CommandResult:
        if int(self.param("SYS_FAILURE_EN")) != 1:
            return CommandResult.denied("Failure injection disabled (SYS_FAILURE_EN = 0)\t")
        on = failure_type != TYPE_OK
        sink = self._faults_sink or (lambda *_: None)
        f = self.faults
        if unit == UNIT_MOTOR:
            rotors = [instance] if instance > 0 else list(range(1, self.af.n_rotors + 1))
            if any(r > self.af.n_rotors for r in rotors):
                return CommandResult.denied(result=MavResult.DENIED)
            for r in rotors:
                sink("motor_off", on, {"rotor": r})
                (f.motors_failed.add if on else f.motors_failed.discard)(r)
            self._text(MavSeverity.WARNING, f"Failure injection: motor {instance or 'all'} "
                                            f"{'off' if on else 'restored'}\t")
        elif unit in (UNIT_GYRO, UNIT_ACCEL):
            if failure_type in (TYPE_OFF, TYPE_OK):
                sink("imu_off", on, {})
                f.imu_off = on
            elif failure_type == TYPE_STUCK:
                sink("imu_stuck", on, {})
            else:
                return CommandResult.denied(result=MavResult.UNSUPPORTED)
        elif unit == UNIT_MAG:
            f.mag_off = on
        elif unit == UNIT_GPS:
            sink("gps_off", on, {})
            f.gps_off = on
        elif unit == UNIT_VIO:
            f.vio_off = on
        elif unit == UNIT_DISTANCE:  # the UWB ranging tag
            kind = {TYPE_OFF: "uwb_off", TYPE_OK: "uwb_off", TYPE_GARBAGE: "uwb_garbage",
                    TYPE_INTERMITTENT: "uwb_outliers"}.get(failure_type)
            if kind is None:
                return CommandResult.denied(result=MavResult.UNSUPPORTED)
            if failure_type == TYPE_OK:
                for k in ("uwb_off", "uwb_garbage"):
                    sink(k, False, {})
            else:
                sink(kind, True, {"size": "large", "rate": 0.5})
        else:
            return CommandResult.denied(result=MavResult.UNSUPPORTED)
        return CommandResult.accepted()

    def reboot(self, shutdown: bool, now_us: int) -> CommandResult:
        if self.cmdr.armed:
            return CommandResult.denied(result=MavResult.DENIED)
        return CommandResult.accepted()

    def terminate(self, now_us: int) -> CommandResult:
        self.cmdr.terminate()
        return CommandResult.accepted()

    def command(self, request: CommandRequest, now_us: int) -> CommandResult | None:
        return None

    def offboard_position_target(self, target: PositionTarget, now_us: int) -> None:
        self.offboard.kind, self.offboard.position, self.offboard.last_us = "position", target, now_us

    def offboard_attitude_target(self, target: AttitudeTarget, now_us: int) -> None:
        self.offboard.kind, self.offboard.attitude, self.offboard.last_us = "attitude", target, now_us

    def motor_thrust_setpoint(self, setpoint: MotorThrustSetpoint, now_us: int) -> None:
        self.offboard.kind, self.offboard.motors, self.offboard.last_us = "motors", setpoint, now_us

    def external_vision(self, sample: ExternalVisionSample, now_us: int) -> None:
        if self.faults.vio_off or not self._ev_enabled():
            return
        bits = int(self.param("EKF2_EV_CTRL"))
        var = sample.position_var_m2
        sigma = math.sqrt(max(v for v in var if math.isfinite(v))) if any(math.isfinite(v) for v in var) else \
            self.param("EKF2_EVP_NOISE")
        vel = sample.velocity_enu_m_s if bits & 4 else None
        if bits & 3 and self.est.aid_position(now_us, sample.position_enu_m, vel, "vision",
                                              max(sigma, self.param("EKF2_EVP_NOISE"))):
            self._last_ev_us = now_us
        if bits & 8 and sample.q_enu_flu is not None:
            self.est.aid_heading(now_us, yaw_from_quat(sample.q_enu_flu), "vision")

    def manual_control(self, control: ManualControlInput, now_us: int) -> None:
        self.manual = control

    def mission_changed(self, mission_type: int, items: tuple, now_us: int) -> None:
        if mission_type == 0:
            self.nav.set_mission(items)
            # an item out of range makes the mission unavailable (stricter than PX4 v1.16, which flies it)
            self.cmdr.set_mission_available(bool(items) and not any(getattr(it, "problem", "") for it in items))

    # ---------------------------------------------------------------------------------------- snapshot --
    def has_news(self, now_us: int) -> bool:
        """Whether a snapshot would carry something new besides the streams (a STATUSTEXT, mission progress)."""
        texts = self.texts.items
        return (bool(texts) and texts[-1].seq != self._snap_text_seq) or \
            self.nav.mission.reached_count != self._snap_reached

    def imu_sample(self, now_us: int) -> ImuSample | None:
        """The IMU sample :meth:`snapshot` would carry now (the endpoint's IMU-only streams read nothing else)."""
        return self._imu_sample()

    def actuator_state(self, now_us: int) -> tuple[bool, tuple[float, ...]]:
        """``(armed, actuator_outputs)`` as :meth:`snapshot` would carry them now (all SERVO_OUTPUT_RAW reads)."""
        return self.cmdr.armed, tuple(self._motor_u)

    def _slow_snapshot_fields(self, now_us: int) -> dict:
        """The parts of the snapshot that change at most at the commander's rate (50 Hz) or on an event:
        rebuilt only when the outer loop has run or a text was queued since."""
        cmd = self.cmdr
        # while disarmed the pre-arm verdict (SYS_STATUS pre-arm bit, HEARTBEAT UNINIT/STANDBY) is evaluated for
        # this very instant, with the inputs ARM would see: both agree at every step, not only every outer tick
        inp = None if cmd.armed else self._inputs()
        prearm = () if inp is None else tuple(cmd.preflight_failures(inp))
        key = (self._outer_ticks, self.texts.items[-1].seq if self.texts.items else -1, cmd.armed,
               cmd.nav_mode, cmd.user_mode, self.nav.mission.reached_count, prearm)
        if self._slow_key == key and self._slow_fields is not None:
            return self._slow_fields
        if inp is None:
            inp = self._inputs()
        cells = self.cfg.battery_cells
        voltage = cells * (self.param("BAT1_V_EMPTY") + (self.param("BAT1_V_CHARGED") - self.param("BAT1_V_EMPTY"))
                           * self.battery.remaining)
        warn = self._battery_warning()
        ev_fresh = self._last_ev_us is not None and now_us - self._last_ev_us < 500_000
        health = SensorHealth(
            gyro=inp.sensors_ok, accel=inp.sensors_ok, mag=not self.faults.mag_off,
            # PX4 reports the GPS healthy once its estimator's GPS checks pass (MAVSDK's position health reads it)
            gps=self.cfg.aiding == "gps" and not self.faults.gps_off and self.boot.position_ready(now_us),
            gps_present=self.cfg.aiding == "gps",
            vision_position=ev_fresh and not self.faults.vio_off, vision_present=self._ev_enabled(),
            motors=not self.faults.motors_failed, battery=warn < 2,
            prearm_ok=not cmd.preflight_failures(inp),  # armed: the checks of the current mode
            geofence_enabled=self.param("GF_MAX_HOR_DIST") > 0 or self.param("GF_MAX_VER_DIST") > 0,
            geofence_ok=not inp.geofence_breached,
        )
        main, sub = cmd.nav_mode if cmd.armed or cmd.in_failsafe else cmd.user_mode
        pos_ok = inp.position_valid
        self._slow_fields = {
            "position_valid": pos_ok, "velocity_valid": pos_ok, "global_valid": pos_ok,
            "origin": self.cfg.home, "home_enu_m": self.home_m, "home_yaw_enu_rad": self.home_yaw,
            "armed": cmd.armed, "main_mode": main, "sub_mode": sub, "system_status": cmd.system_status(inp),
            "landed_state": cmd.landed_state, "failsafe": cmd.in_failsafe,
            "battery": BatteryState(voltage_v=voltage, remaining=self.battery.remaining,
                                    consumed_mah=self.battery.consumed_wh / max(voltage, 1e-3) * 1000.0,
                                    cell_count=cells, warning=warn + 1 if warn else 1),
            "health": health,
            "mission": MissionProgress(current_seq=self.nav.mission_current_seq(),
                                       reached_seq=self.nav.mission.reached_seq,
                                       reached_count=self.nav.mission.reached_count),
            "statustexts": self.texts.items,
        }
        self._slow_key = key
        return self._slow_fields

    def snapshot(self, now_us: int) -> VehicleSnapshot:
        est = self.est.estimate()
        slow = self._slow_snapshot_fields(now_us)
        sp = self._traj_sp
        position_target = None
        if sp is not None and self._control_kind == "trajectory":
            position_target = PositionTargetState(sp.position_m, self.pos_ctrl.vel_sp, sp.acceleration_m_s2,
                                                  sp.yaw_rad, sp.yaw_rate_rad_s)
        self._snap_text_seq = self.texts.items[-1].seq if self.texts.items else -1
        self._snap_reached = self.nav.mission.reached_count
        return build_snapshot({  # VehicleSnapshot(**these), built by its slots' setters (3x cheaper)
            "time_us": now_us,
            "q_enu_flu": est.q_wxyz,
            "omega_flu_rad_s": est.omega_rad_s,
            "position_enu_m": est.position_m,
            "velocity_enu_m_s": est.velocity_m_s,
            "acceleration_enu_m_s2": est.acceleration_m_s2,
            "eph_m": min(est.eph_m, 1e3),
            "epv_m": min(est.epv_m, 1e3),
            "distance_to_ground_m": max(est.position_m[2], 0.0),
            "imu": self._imu_sample(),
            "esc_speed_rad_s": self._esc_speed_rad_s,
            "esc_current_A": self._esc_current_A,
            "actuator_outputs": tuple(self._motor_u),
            "attitude_target": AttitudeTargetState(self._q_sp, self._rate_sp, self._thrust_sp),
            "position_target": position_target,
            "ground_truth": self._ground_truth,
            **slow,
        })
