"""The contract between the MAVLink layer and the flight stack (pure data + a Protocol; no I/O, no clock).

Everything here is in **project frames (ENU world, FLU body) and SI units**; :mod:`uwbproto.frames` converts
to and from NED/FRD at the wire. Times are integer microseconds of vehicle (boot) time, ``t_us``/``time_us``.

- :class:`VehicleSnapshot` — what the streams publish, produced by the flight stack (frozen, cheap to build).
- :class:`VehicleCommands` — what the flight stack implements; every command returns a :class:`CommandResult`
  (a ``MAV_RESULT`` plus an optional STATUSTEXT worded like PX4), every setpoint/estimate input returns None.
- :class:`GcsLinkStatus` — heartbeats seen per link, for the flight stack's link-loss failsafes.

NaN in a float field means "not available / not controlled" (PX4 trajectory-setpoint semantics); command
arguments that the client left at NaN arrive as ``None`` ("use the default", as PX4's commander reads them).
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from typing import NamedTuple, Protocol, runtime_checkable

from uwbproto.mavlink import LandedState, MavResult, MavSeverity, MavState
from uwbproto.rotation import Quat, Vec3

NAN = math.nan
NAN3: Vec3 = (NAN, NAN, NAN)


# ------------------------------------------------------------------------------------------- snapshot parts
@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A WGS-84 position: latitude/longitude in degrees, altitude AMSL in m."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


class ImuSample(NamedTuple):
    """One IMU sample in body FLU: rate gyro (rad/s), accelerometer specific force (m/s²), magnetometer
    (gauss, NaN if none), static pressure (hPa), temperature (°C)."""

    t_us: int
    gyro_rad_s: Vec3
    accel_m_s2: Vec3
    mag_gauss: Vec3 = NAN3
    pressure_hpa: float = 1013.25
    temperature_c: float = 25.0
    pressure_alt_m: float = NAN


@dataclass(frozen=True, slots=True)
class BatteryState:
    """Battery as PX4's battery_status: voltage V, current A (NaN: not measured; PX4 SIH reports -1 cA),
    remaining fraction 0..1 (NaN unknown), consumed mAh, cells."""

    voltage_v: float = 16.2
    current_a: float = NAN
    remaining: float = 1.0
    consumed_mah: float = NAN
    cell_count: int = 4
    temperature_c: float = NAN
    warning: int = 0  # MAV_BATTERY_CHARGE_STATE: 0 undefined, 1 ok, 2 low, 3 critical, 4 emergency


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """Sensor presence/health as the commander sees it (drives SYS_STATUS).

    The defaults reproduce the v1.16 SIH capture on the ground (all healthy, pre-arm checks passing).
    ``local_position``/``global_position`` are the estimator's validity flags; MAVSDK's ``health_all_ok`` needs
    gyro, accel, mag, GPS (or vision) bits and a HOME_POSITION.
    """

    gyro: bool = True
    accel: bool = True
    mag: bool = True
    baro: bool = True
    gps: bool = True
    gps_present: bool = True
    vision_position: bool = False  # external vision (ODOMETRY) is fused
    vision_present: bool = False
    rc_present: bool = False
    motors: bool = True
    ahrs: bool = True
    battery: bool = True
    prearm_ok: bool = True
    geofence_enabled: bool = False
    geofence_ok: bool = True


@dataclass(frozen=True, slots=True)
class StatusText:
    """A STATUSTEXT to publish. ``seq`` increases by one per new text (the endpoint sends each seq once);
    PX4 ends its texts with a tab ("Armed by external command\\t") — pass the text as PX4 words it."""

    seq: int
    severity: MavSeverity
    text: str


@dataclass(frozen=True, slots=True)
class MissionProgress:
    """Mission execution state from the navigator. ``reached_count`` increments once per reached item
    (the endpoint emits MISSION_ITEM_REACHED ``reached_seq`` each time it changes)."""

    current_seq: int = 0
    reached_seq: int = -1
    reached_count: int = 0
    mission_state: int = 0  # MISSION_STATE (PX4 v1.16 sent 0)


class GroundTruth(NamedTuple):
    """True state from the physics (published as HIL_STATE_QUATERNION)."""

    q_enu_flu: Quat
    omega_flu_rad_s: Vec3
    position_enu_m: Vec3
    velocity_enu_m_s: Vec3
    acceleration_enu_m_s2: Vec3


@dataclass(frozen=True, slots=True)
class AttitudeTargetState:
    """Attitude controller setpoint (ATTITUDE_TARGET): q ENU/FLU, body rates FLU rad/s, thrust 0..1."""

    q_enu_flu: Quat = (1.0, 0.0, 0.0, 0.0)
    body_rate_flu_rad_s: Vec3 = (0.0, 0.0, 0.0)
    thrust: float = 0.0


@dataclass(frozen=True, slots=True)
class PositionTargetState:
    """Position controller setpoint (POSITION_TARGET_LOCAL_NED), ENU, NaN where not controlled."""

    position_enu_m: Vec3 = NAN3
    velocity_enu_m_s: Vec3 = NAN3
    acceleration_enu_m_s2: Vec3 = NAN3
    yaw_enu_rad: float = NAN
    yaw_rate_enu_rad_s: float = NAN


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """Everything the MAVLink streams publish, at one instant, in project frames.

    Position/velocity/acceleration are the vehicle's *estimate* in the local ENU frame whose origin is
    ``origin`` (PX4's global origin, set once at boot); ``home`` is the home position (local and global).
    """

    time_us: int
    # attitude and rates (estimate)
    q_enu_flu: Quat = (1.0, 0.0, 0.0, 0.0)
    omega_flu_rad_s: Vec3 = (0.0, 0.0, 0.0)
    # local position estimate
    position_enu_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    acceleration_enu_m_s2: Vec3 = (0.0, 0.0, 0.0)
    position_valid: bool = True
    velocity_valid: bool = True
    global_valid: bool = True
    eph_m: float = 0.5
    epv_m: float = 0.8
    origin: GeoPoint | None = GeoPoint(47.397742, 8.545594, 488.0)  # PX4 SITL default home
    home_enu_m: Vec3 | None = (0.0, 0.0, 0.0)
    home_yaw_enu_rad: float = 0.0
    distance_to_ground_m: float = NAN
    # commander state
    armed: bool = False
    main_mode: int = 4  # Px4MainMode.AUTO
    sub_mode: int = 3  # Px4AutoSubMode.LOITER ("Hold"), PX4's mode after boot
    system_status: MavState = MavState.STANDBY
    landed_state: LandedState = LandedState.ON_GROUND
    failsafe: bool = False
    # subsystems
    battery: BatteryState = BatteryState()
    health: SensorHealth = SensorHealth()
    imu: ImuSample | None = None
    gps_fix_type: int = 3  # GPS_FIX_TYPE_3D_FIX
    gps_satellites: int = 10
    esc_speed_rad_s: tuple[float, ...] = ()  # measured rotor speed magnitudes |Ω_i|, rad/s, motor order
    esc_current_A: tuple[float, ...] = ()  # measured motor currents, A, motor order (empty: not measured)
    actuator_outputs: tuple[float, ...] = ()  # motor commands normalised 0..1 (SERVO_OUTPUT_RAW)
    attitude_target: AttitudeTargetState | None = None
    position_target: PositionTargetState | None = None
    ground_truth: GroundTruth | None = None
    mission: MissionProgress = MissionProgress()
    statustexts: tuple[StatusText, ...] = ()
    cpu_load: float = 0.137  # SYS_STATUS.load fraction (capture: 137 d%)


#: each VehicleSnapshot field's slot setter in declaration order, and every field's default in the same order
#: (``time_us``, which has none, a placeholder that build_snapshot always overwrites)
_SNAPSHOT_SETTERS = tuple(getattr(VehicleSnapshot, f.name).__set__ for f in fields(VehicleSnapshot))
_SNAPSHOT_TEMPLATE = {f.name: None if f.default is MISSING else f.default for f in fields(VehicleSnapshot)}
_new = object.__new__


def build_snapshot(values: dict) -> VehicleSnapshot:
    """``VehicleSnapshot(**values)`` (``values`` must name ``time_us``; every other field has its default), built
    by the slots' setters: the same object for half the CPU time of the frozen dataclass's ``__init__`` (which sets
    each of the 34 fields through ``object.__setattr__``; 3.5 vs 6.7 us measured); the flight stack builds one per
    stream step, 124 per simulated second in a hover. An unknown name raises TypeError as the constructor would."""
    if "time_us" not in values:
        raise TypeError("build_snapshot() needs time_us")
    merged = {**_SNAPSHOT_TEMPLATE, **values}  # the template's order: a known name keeps its place
    if len(merged) != len(_SNAPSHOT_SETTERS):
        raise TypeError(f"VehicleSnapshot has no field(s) {sorted(set(values) - set(_SNAPSHOT_TEMPLATE))}")
    snap = _new(VehicleSnapshot)
    for setter, value in zip(_SNAPSHOT_SETTERS, merged.values(), strict=True):
        setter(snap, value)
    return snap


# -------------------------------------------------------------------------------------- command arguments
@dataclass(frozen=True, slots=True)
class CommandResult:
    """Outcome of a command: ``result`` (MAV_RESULT), optional STATUSTEXT (severity, text) sent with the ACK,
    ``progress`` for IN_PROGRESS (0–100, 255 unknown), ``result_param2`` for the ACK."""

    result: MavResult
    statustext: tuple[MavSeverity, str] | None = None
    progress: int = 0
    result_param2: int = 0

    @staticmethod
    def accepted(text: str | None = None, severity: MavSeverity = MavSeverity.INFO) -> CommandResult:
        return CommandResult(MavResult.ACCEPTED, (severity, text) if text else None)

    @staticmethod
    def denied(text: str | None = None, severity: MavSeverity = MavSeverity.CRITICAL,
               result: MavResult = MavResult.DENIED) -> CommandResult:
        return CommandResult(result, (severity, text) if text else None)


@dataclass(frozen=True, slots=True)
class CommandRequest:
    """A COMMAND_LONG/COMMAND_INT as received (wire values, NaN kept) for the generic fallback.

    For COMMAND_INT, ``x``/``y`` are the integer fields (degE7 for global frames) and ``frame`` is set."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    link: str
    is_int: bool = False
    frame: int = 0
    x: int = 0
    y: int = 0
    confirmation: int = 0


@dataclass(frozen=True, slots=True)
class PositionTarget:
    """An offboard trajectory setpoint in ENU (PX4 TrajectorySetpoint semantics: NaN = not controlled).

    Built from SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT after applying the type_mask and frame (body and
    offset frames are resolved against the current estimate). ``type_mask`` and ``frame`` are the wire values.
    """

    time_us: int
    position_enu_m: Vec3 = NAN3
    velocity_enu_m_s: Vec3 = NAN3
    acceleration_enu_m_s2: Vec3 = NAN3
    yaw_enu_rad: float = NAN
    yaw_rate_enu_rad_s: float = NAN
    type_mask: int = 0
    frame: int = 1

    @property
    def controls_position(self) -> bool:
        return not all(math.isnan(c) for c in self.position_enu_m)

    @property
    def controls_velocity(self) -> bool:
        return not all(math.isnan(c) for c in self.velocity_enu_m_s)

    @property
    def controls_acceleration(self) -> bool:
        return not all(math.isnan(c) for c in self.acceleration_enu_m_s2)


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """An offboard SET_ATTITUDE_TARGET in project frames: ``q_enu_flu`` None when the attitude is ignored,
    body rates FLU with NaN per ignored axis, collective ``thrust`` 0..1 (NaN if ignored) and, when the client
    sent the MAVLink 2 ``thrust_body`` extension, ``thrust_body_flu`` (normalised, FLU; else NaN)."""

    time_us: int
    q_enu_flu: Quat | None
    body_rate_flu_rad_s: Vec3
    thrust: float
    thrust_body_flu: Vec3 = NAN3
    type_mask: int = 0


@dataclass(frozen=True, slots=True)
class MotorThrustSetpoint:
    """Direct per-motor thrust setpoints (project dialect MOTOR_THRUST_SETPOINT), N, NaN = motor off."""

    time_us: int
    thrust_n: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class ExternalVisionSample:
    """External-vision estimate (ODOMETRY or VISION_POSITION_ESTIMATE), converted to ENU/FLU.

    Variances are the diagonal of the sender's covariance (NaN = unknown), in ENU for world vectors.
    ``velocity_enu_m_s`` is NaN when not sent (VISION_POSITION_ESTIMATE has none)."""

    time_us: int
    source: str  # "odometry" | "vision_position_estimate"
    position_enu_m: Vec3
    q_enu_flu: Quat | None
    velocity_enu_m_s: Vec3 = NAN3
    omega_flu_rad_s: Vec3 = NAN3
    position_var_m2: Vec3 = NAN3
    velocity_var_m2_s2: Vec3 = NAN3
    attitude_var_rad2: Vec3 = NAN3
    reset_counter: int = 0
    quality: int = 0
    sysid: int = 0
    compid: int = 0


@dataclass(frozen=True, slots=True)
class ManualControlInput:
    """MANUAL_CONTROL normalised: x pitch (forward +), y roll (right +), z throttle 0..1, r yaw (right +), all
    in -1..1 except z; NaN where the client sent INT16_MAX (axis invalid)."""

    time_us: int
    x: float
    y: float
    z: float
    r: float
    buttons: int = 0


@dataclass(frozen=True, slots=True)
class LinkHeartbeat:
    """Heartbeats from ground stations/companions seen on one link."""

    link: str
    last_gcs_heartbeat_us: int | None = None  # HEARTBEAT with type MAV_TYPE_GCS
    last_any_heartbeat_us: int | None = None  # any non-vehicle heartbeat (companion, GCS)
    gcs_connected: bool = False  # within GCS_HEARTBEAT_TIMEOUT_US of the last GCS heartbeat


@dataclass(frozen=True, slots=True)
class GcsLinkStatus:
    """Link status for the commander: GCS connection = any link with a recent GCS heartbeat."""

    time_us: int
    links: tuple[LinkHeartbeat, ...] = ()
    last_offboard_setpoint_us: int | None = None

    @property
    def gcs_connected(self) -> bool:
        return any(lk.gcs_connected for lk in self.links)

    @property
    def last_gcs_heartbeat_us(self) -> int | None:
        times = [lk.last_gcs_heartbeat_us for lk in self.links if lk.last_gcs_heartbeat_us is not None]
        return max(times) if times else None


# ----------------------------------------------------------------------------------------------- protocol
@runtime_checkable
class VehicleCommands(Protocol):
    """What the flight stack implements for the MAVLink layer (all frames ENU/FLU, SI, ``now_us`` µs).

    Commands return a :class:`CommandResult`; the MAVLink layer ACKs it to the requester in the same tick and
    sends its STATUSTEXT. Handlers must be idempotent: MAVSDK resends an unanswered command up to 3 times with
    the same ``confirmation`` (the endpoint replays the last result for an identical retry within 0.5 s, but a
    handler may also be called again after the dedup window).
    """

    def snapshot(self, now_us: int) -> VehicleSnapshot:
        """The current state for the streams."""
        ...

    # --- commander
    def arm(self, force: bool, now_us: int) -> CommandResult: ...
    def disarm(self, force: bool, now_us: int) -> CommandResult: ...
    def set_mode(self, base_mode: int, main_mode: int, sub_mode: int, now_us: int) -> CommandResult:
        """DO_SET_MODE (MAVSDK/pymavlink: base_mode with CUSTOM bit, PX4 main/sub)."""
        ...
    def takeoff(self, altitude_amsl_m: float | None, yaw_enu_rad: float | None,
                position: GeoPoint | None, now_us: int) -> CommandResult:
        """NAV_TAKEOFF; ``altitude_amsl_m`` None -> MIS_TAKEOFF_ALT above home."""
        ...
    def land(self, position: GeoPoint | None, yaw_enu_rad: float | None, now_us: int) -> CommandResult: ...
    def return_to_launch(self, now_us: int) -> CommandResult: ...
    def reposition(self, position: GeoPoint | None, yaw_enu_rad: float | None, ground_speed_m_s: float | None,
                   change_mode: bool, now_us: int) -> CommandResult:
        """DO_REPOSITION (goto_location); ``position`` fields may be NaN = keep current."""
        ...
    def mission_start(self, first_item: int, last_item: int, now_us: int) -> CommandResult: ...
    def set_mission_current(self, seq: int, now_us: int) -> CommandResult: ...
    def change_speed(self, speed_type: int, speed_m_s: float | None, now_us: int) -> CommandResult: ...
    def inject_failure(self, unit: int, failure_type: int, instance: int, now_us: int) -> CommandResult:
        """INJECT_FAILURE (FAILURE_UNIT, FAILURE_TYPE, instance 0 = all); honour SYS_FAILURE_EN."""
        ...
    def reboot(self, shutdown: bool, now_us: int) -> CommandResult: ...
    def terminate(self, now_us: int) -> CommandResult: ...
    def command(self, request: CommandRequest, now_us: int) -> CommandResult | None:
        """Any other COMMAND_LONG/COMMAND_INT; return None for UNSUPPORTED."""
        ...

    # --- inputs without ACK
    def offboard_position_target(self, target: PositionTarget, now_us: int) -> None: ...
    def offboard_attitude_target(self, target: AttitudeTarget, now_us: int) -> None: ...
    def motor_thrust_setpoint(self, setpoint: MotorThrustSetpoint, now_us: int) -> None: ...
    def external_vision(self, sample: ExternalVisionSample, now_us: int) -> None: ...
    def manual_control(self, control: ManualControlInput, now_us: int) -> None: ...
    def mission_changed(self, mission_type: int, items: tuple, now_us: int) -> None:
        """A mission/fence/rally list was uploaded or cleared (``items``: ``mission.MissionItem`` tuple)."""
        ...


@dataclass(slots=True)
class StatusTextQueue:
    """Helper for the flight stack: a bounded queue of :class:`StatusText` with increasing ``seq``.

    ``push`` a text, put ``queue.items`` into each snapshot; the endpoint sends every ``seq`` once.
    """

    maxlen: int = 32
    _next_seq: int = 0
    items: tuple[StatusText, ...] = field(default=())

    def push(self, severity: MavSeverity, text: str) -> StatusText:
        st = StatusText(self._next_seq, MavSeverity(severity), text)
        self._next_seq += 1
        self.items = (self.items + (st,))[-self.maxlen:]
        return st
