"""Telemetry streams of PX4 v1.16 per link and the message builders (sans-I/O, integer-µs scheduling).

Default rates are PX4's ``configure_streams_to_default()`` for the two SITL links (``mavlink_main.cpp``; the GCS
link adds the ``mavlink stream`` overrides of ``px4-rc.mavlink``), checked against the v1.16 capture
(PX4 v1.16.0 SITL with SIH, observed on the wire: e.g. 48.94 Hz measured for 50 Hz, PX4's clock ran at 0.96–0.97× wall time).
``GPS_RAW_INT`` is "unlimited" on the onboard link in PX4 (sent per GPS sample); the SIH GPS gave 7.8 Hz, here
it is an 8 Hz stream. Streams the capture shows but whose definitions are not in the pinned ``common.xml``
(EVENT, CURRENT_EVENT_SEQUENCE, CURRENT_MODE, LINK_NODE_STATUS, TIME_ESTIMATE_TO_TARGET) and the Open Drone ID
pair are not emitted (docs/mavlink.md lists them).

Scheduling: each stream has an integer interval (µs) and a next-due time; when due it is sent and the next due
time advances by exactly one interval (no float accumulation). A stream that fell more than one interval behind
(a stalled caller) restarts from ``now`` instead of bursting.

Builders convert the ENU/FLU :class:`VehicleSnapshot` to NED/FRD with :mod:`uwbproto.frames` only.
"""

from __future__ import annotations

import inspect
import math
import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from sitl.mavlink.protocol import constants as C
from sitl.mavlink.vehicle_interface import ImuSample, VehicleSnapshot
from uwbproto import frames
from uwbproto import mavlink as M
from uwbproto import px4 as PX4
from uwbproto.dialect import uwb as d
from uwbproto.mavlink import RAD_S_PER_RPM, MavResult, SysStatusSensor

ONBOARD = "onboard"
GCS = "gcs"

# Configured PX4 rates (Hz) of the messages this SITL can produce, per link kind.
ONBOARD_DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "TIMESYNC": 10.0, "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 100.0,
    "ALTITUDE": 10.0, "DISTANCE_SENSOR": 10.0, "ESC_STATUS": 10.0, "ODOMETRY": 30.0,
    "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 10.0, "BATTERY_STATUS": 0.5, "ESTIMATOR_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0, "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 8.0, "HOME_POSITION": 0.5,
    "PING": 1.0, "POSITION_TARGET_LOCAL_NED": 10.0, "SERVO_OUTPUT_RAW": 10.0, "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0, "VFR_HUD": 10.0, "VIBRATION": 0.5, "SCALED_PRESSURE": 1.0, "MISSION_CURRENT": 1.0,
}
GCS_DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "ALTITUDE": 1.0, "ATTITUDE": 50.0, "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 50.0,
    "BATTERY_STATUS": 0.5, "DISTANCE_SENSOR": 0.5, "ESC_STATUS": 1.0, "ESTIMATOR_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 1.0, "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 5.0, "HOME_POSITION": 0.5,
    "LOCAL_POSITION_NED": 50.0, "PING": 0.1, "POSITION_TARGET_LOCAL_NED": 50.0, "SERVO_OUTPUT_RAW": 50.0,
    "SYS_STATUS": 1.0, "VFR_HUD": 4.0, "VIBRATION": 0.1, "SCALED_PRESSURE": 1.0, "MISSION_CURRENT": 1.0,
}
DEFAULT_RATES_BY_KIND = {ONBOARD: ONBOARD_DEFAULT_RATES_HZ, GCS: GCS_DEFAULT_RATES_HZ}
MIN_INTERVAL_US = 1000  # 1 kHz cap (HIGHRES_IMU on request)
FIXED_RATE = frozenset({"HEARTBEAT"})  # PX4 never re-rates HEARTBEAT

UINT16_MAX = 65535
INT16_MAX = 32767


def interval_us_from_hz(rate_hz: float) -> int:
    return max(MIN_INTERVAL_US, int(round(1e6 / rate_hz)))


def _i16(x: float) -> int:
    return int(max(-32768, min(32767, round(x)))) if math.isfinite(x) else 0


def _f(x: float) -> float:
    return float(x)


@dataclass(slots=True)
class BuildContext:
    """What the builders need besides the snapshot."""

    system_id: int
    mav_type: int = M.MAV_TYPE_QUADROTOR
    mission_count: int = 0
    unix_epoch_offset_us: int = 0  # SYSTEM_TIME: unix time = offset + vehicle time (0: unknown -> 0)
    ping_seq: int = 0
    _proj: frames.LocalProjection | None = None
    _proj_key: tuple[float, float, float] | None = None
    # conversions several builders share, computed once per snapshot (``_of`` is the snapshot they belong to)
    _of: VehicleSnapshot | None = None
    _q_ned: tuple[float, float, float, float] | None = None
    _euler_ned: tuple[float, float, float] | None = None
    _global: tuple[float, float, float] | None = None
    _global_done: bool = False

    def _for(self, s: VehicleSnapshot) -> None:
        if self._of is not s:
            self._of = s
            self._q_ned = self._euler_ned = self._global = None
            self._global_done = False

    def q_ned(self, s: VehicleSnapshot) -> tuple[float, float, float, float]:
        """``s.q_enu_flu`` as ``q_NED_FRD``."""
        self._for(s)
        q = self._q_ned
        if q is None:
            q = self._q_ned = frames.quat_enu_flu_to_ned_frd(s.q_enu_flu)
        return q

    def euler_ned(self, s: VehicleSnapshot) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of :meth:`q_ned`."""
        q = self.q_ned(s)
        e = self._euler_ned
        if e is None:
            e = self._euler_ned = frames.euler_zyx_from_quat(q)
        return e

    def global_position(self, s: VehicleSnapshot) -> tuple[float, float, float] | None:
        """(lat, lon, alt AMSL) of ``s.position_enu_m``, None without an origin."""
        self._for(s)
        if not self._global_done:
            proj = self.projection(s)
            self._global = None if proj is None else proj.global_from_enu(s.position_enu_m)
            self._global_done = True
        return self._global

    def projection(self, snap: VehicleSnapshot) -> frames.LocalProjection | None:
        o = snap.origin
        if o is None:
            return None
        key = (o.lat_deg, o.lon_deg, o.alt_amsl_m)
        if key != self._proj_key:
            self._proj = frames.LocalProjection(*key)
            self._proj_key = key
        return self._proj


# --------------------------------------------------------------------------------------------------- builders
# A builder returns ``(message class, constructor arguments)`` (or a list of them, or None): :func:`build` makes
# the pymavlink message objects (answers to MAV_CMD_REQUEST_MESSAGE), :func:`build_payloads` packs the payload
# straight from the arguments with the class's own ``struct`` (the streams' path: no message object per send).
Spec = tuple[type, tuple]
_isfinite = math.isfinite


def _msg(cls: type, *args: Any) -> Spec:
    return cls, args


def build_heartbeat(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return _msg(d.MAVLink_heartbeat_message, ctx.mav_type, M.MAV_AUTOPILOT_PX4, PX4.px4_base_mode(s.main_mode, s.armed),
                                       PX4.px4_custom_mode(s.main_mode, s.sub_mode), int(s.system_status),
                                       M.MAVLINK_VERSION_FIELD)


def sys_status_bits(s: VehicleSnapshot) -> tuple[int, int, int]:
    """(present, enabled, health) bitmasks: the v1.16 capture, adjusted by the snapshot's health flags."""
    h = s.health
    present, enabled, health = (C.SYS_STATUS_PRESENT_CAPTURED, C.SYS_STATUS_ENABLED_CAPTURED,
                                C.SYS_STATUS_HEALTH_CAPTURED)
    flags = ((SysStatusSensor.GYRO_3D, h.gyro), (SysStatusSensor.ACCEL_3D, h.accel),
             (SysStatusSensor.MAG_3D, h.mag), (SysStatusSensor.ABSOLUTE_PRESSURE, h.baro),
             (SysStatusSensor.GPS, h.gps and h.gps_present), (SysStatusSensor.MOTOR_OUTPUTS, h.motors),
             (SysStatusSensor.AHRS, h.ahrs), (SysStatusSensor.BATTERY, h.battery),
             (SysStatusSensor.PREARM_CHECK, h.prearm_ok),
             (SysStatusSensor.XY_POSITION_CONTROL, s.position_valid))
    for bit, ok in flags:
        if not ok:
            health &= ~int(bit)
    if not h.gps_present:
        present &= ~int(SysStatusSensor.GPS)
        enabled &= ~int(SysStatusSensor.GPS)
    if h.vision_present:
        present |= SysStatusSensor.VISION_POSITION
        enabled |= SysStatusSensor.VISION_POSITION
        if h.vision_position:
            health |= SysStatusSensor.VISION_POSITION
    if h.rc_present:
        present |= SysStatusSensor.RC_RECEIVER
        health |= SysStatusSensor.RC_RECEIVER
    if h.geofence_enabled:
        present |= SysStatusSensor.GEOFENCE
        enabled |= SysStatusSensor.GEOFENCE
        if h.geofence_ok:
            health |= SysStatusSensor.GEOFENCE
    return present, enabled, health


def build_sys_status(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    present, enabled, health = sys_status_bits(s)
    b = s.battery
    voltage = int(round(b.voltage_v * 1000)) if math.isfinite(b.voltage_v) else UINT16_MAX
    current = _i16(b.current_a * 100) if math.isfinite(b.current_a) else -1
    remaining = int(round(b.remaining * 100)) if math.isfinite(b.remaining) else -1
    load = int(max(0, min(1000, round(s.cpu_load * 1000))))
    return _msg(d.MAVLink_sys_status_message, present, enabled, health, load, max(0, min(UINT16_MAX, voltage)),
                                        current, max(-1, min(100, remaining)), 0, 0, 0, 0, 0, 0,
                                        0, 0, C.SYS_STATUS_HEALTH_EXTENDED_CAPTURED)


def build_extended_sys_state(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return _msg(d.MAVLink_extended_sys_state_message, 0, int(s.landed_state))


def _boot_ms(s: VehicleSnapshot) -> int:
    return (s.time_us // 1000) & 0xFFFFFFFF


def build_attitude(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    roll, pitch, yaw = ctx.euler_ned(s)
    p, qr, r = frames.flu_to_frd(s.omega_flu_rad_s)
    return _msg(d.MAVLink_attitude_message, _boot_ms(s), roll, pitch, yaw, p, qr, r)


def build_attitude_quaternion(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    q = ctx.q_ned(s)
    p, qr, r = frames.flu_to_frd(s.omega_flu_rad_s)
    return _msg(d.MAVLink_attitude_quaternion_message, _boot_ms(s), q[0], q[1], q[2], q[3], p, qr, r, [0.0] * 4)


def build_local_position_ned(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    x, y, z = frames.enu_to_ned(s.position_enu_m)
    vx, vy, vz = frames.enu_to_ned(s.velocity_enu_m_s)
    return _msg(d.MAVLink_local_position_ned_message, _boot_ms(s), x, y, z, vx, vy, vz)


def _global(s: VehicleSnapshot, ctx: BuildContext) -> tuple[float, float, float] | None:
    return ctx.global_position(s)


def _home_up(s: VehicleSnapshot) -> float:
    return s.home_enu_m[2] if s.home_enu_m is not None else 0.0


def _heading_cdeg(s: VehicleSnapshot, ctx: BuildContext) -> int:
    yaw = ctx.euler_ned(s)[2]
    if not math.isfinite(yaw):
        return UINT16_MAX
    return int(round(math.degrees(yaw) * 100)) % 36000


def build_global_position_int(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    if not s.global_valid:
        return None
    g = _global(s, ctx)
    if g is None:
        return None
    lat, lon, alt = g
    vx, vy, vz = frames.enu_to_ned(s.velocity_enu_m_s)
    return _msg(d.MAVLink_global_position_int_message,
        _boot_ms(s), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round((s.position_enu_m[2] - _home_up(s)) * 1000)), _i16(vx * 100), _i16(vy * 100), _i16(vz * 100),
        _heading_cdeg(s, ctx))


def build_gps_raw_int(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    if not s.health.gps_present:
        return None
    g = _global(s, ctx)
    if g is None:
        return None
    lat, lon, alt = g
    ve, vn, _vu = s.velocity_enu_m_s
    speed = math.hypot(ve, vn)
    cog = int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000 if speed > 0.1 else UINT16_MAX
    eph = int(min(UINT16_MAX, round(s.eph_m * 100)))
    epv = int(min(UINT16_MAX, round(s.epv_m * 100)))
    return _msg(d.MAVLink_gps_raw_int_message,
        s.time_us, s.gps_fix_type, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), eph, epv,
        int(min(UINT16_MAX - 1, round(speed * 100))), cog, s.gps_satellites, int(round(alt * 1000)),
        int(s.eph_m * 1000), int(s.epv_m * 1000), 200, 0, 0)


def build_home_position(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    proj = ctx.projection(s)
    if proj is None or s.home_enu_m is None:
        return None
    lat, lon, alt = proj.global_from_enu(s.home_enu_m)
    x, y, z = frames.enu_to_ned(s.home_enu_m)
    yaw = frames.yaw_enu_to_ned(s.home_yaw_enu_rad)
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    return _msg(d.MAVLink_home_position_message, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                           x, y, z, list(q), 0.0, 0.0, 0.0, s.time_us)


def build_gps_global_origin(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    o = s.origin
    if o is None:
        return None
    return _msg(d.MAVLink_gps_global_origin_message, int(round(o.lat_deg * 1e7)), int(round(o.lon_deg * 1e7)),
                                               int(round(o.alt_amsl_m * 1000)), s.time_us)


def build_battery_status(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    b = s.battery
    cells = [UINT16_MAX] * 10
    n = max(1, min(10, b.cell_count))
    if math.isfinite(b.voltage_v):
        cell_mv = int(round(b.voltage_v * 1000 / n))
        cells[:n] = [cell_mv] * n
    temp = _i16(b.temperature_c * 100) if math.isfinite(b.temperature_c) else INT16_MAX
    current = _i16(b.current_a * 100) if math.isfinite(b.current_a) else -1
    consumed = int(round(b.consumed_mah)) if math.isfinite(b.consumed_mah) else -1
    remaining = int(round(b.remaining * 100)) if math.isfinite(b.remaining) else -1
    return _msg(d.MAVLink_battery_status_message, 0, 0, 1, temp, cells, current, consumed, -1,
                                            max(-1, min(100, remaining)), 0, int(b.warning), [0] * 4, 0, 0)


def build_altitude(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    up = s.position_enu_m[2]
    origin_alt = s.origin.alt_amsl_m if s.origin is not None else 0.0
    mono = s.imu.pressure_alt_m if (s.imu is not None and math.isfinite(s.imu.pressure_alt_m)) else origin_alt + up
    return _msg(d.MAVLink_altitude_message, s.time_us, mono, origin_alt + up, up, up - _home_up(s), math.nan,
                                      s.distance_to_ground_m if math.isfinite(s.distance_to_ground_m) else math.nan)


def build_estimator_status(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    flags = 1  # ESTIMATOR_ATTITUDE
    if s.velocity_valid:
        flags |= 2 | 4  # VELOCITY_HORIZ | VELOCITY_VERT
    if s.position_valid:
        flags |= 8 | 32 | 256  # POS_HORIZ_REL | POS_VERT_ABS | PRED_POS_HORIZ_REL
        if s.global_valid:
            flags |= 16 | 512  # POS_HORIZ_ABS | PRED_POS_HORIZ_ABS
    return _msg(d.MAVLink_estimator_status_message, s.time_us, flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, s.eph_m, s.epv_m)


def build_highres_imu(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return highres_imu_spec(s.imu)


def highres_imu_spec(imu: ImuSample | None) -> Spec | None:
    """HIGHRES_IMU of one IMU sample (all it reads of the snapshot: see ``IMU_STREAMS``)."""
    if imu is None:
        return None
    ax, ay, az = frames.flu_to_frd(imu.accel_m_s2)
    gx, gy, gz = frames.flu_to_frd(imu.gyro_rad_s)
    mx, my, mz = frames.flu_to_frd(imu.mag_gauss)
    fields = 0b111111  # accel, gyro
    if math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz):
        fields |= 0b111 << 6
    fields |= 1 << 9 | 1 << 12  # abs pressure, temperature
    palt = imu.pressure_alt_m if math.isfinite(imu.pressure_alt_m) else math.nan
    if math.isfinite(palt):
        fields |= 1 << 11
    return _msg(d.MAVLink_highres_imu_message, imu.t_us, ax, ay, az, gx, gy, gz, mx, my, mz, imu.pressure_hpa, 0.0,
                                         palt, imu.temperature_c, fields, 0)


def build_esc_status(s: VehicleSnapshot, ctx: BuildContext) -> list[Any] | None:
    """ESC_STATUS per four motors, as PX4's stream fills it from esc_status: rpm, each ESC's voltage (here the
    battery's, V) and current (A; 0 where not measured, as PX4 sends an ESC without current telemetry)."""
    if not s.esc_speed_rad_s:
        return None
    out = []
    cur = s.esc_current_A
    volt = s.battery.voltage_v
    volt = float(volt) if math.isfinite(volt) else 0.0
    for index in range(0, len(s.esc_speed_rad_s), 4):
        # ESC_STATUS.rpm is the wire's unit: the one rad/s -> rpm conversion of the vehicle
        rpm = [int(round(w / RAD_S_PER_RPM)) if math.isfinite(w) else 0 for w in s.esc_speed_rad_s[index:index + 4]]
        k = len(rpm)
        amps = [float(c) if math.isfinite(c) else 0.0 for c in cur[index:index + k]]
        amps += [0.0] * (4 - len(amps))
        volts = [volt] * k + [0.0] * (4 - k)
        rpm += [0] * (4 - k)
        out.append(_msg(d.MAVLink_esc_status_message, index, s.time_us, rpm, volts, amps))
    return out


def build_odometry(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    q = ctx.q_ned(s)
    x, y, z = frames.enu_to_ned(s.position_enu_m)
    v_ned = frames.enu_to_ned(s.velocity_enu_m_s)
    inv = (q[0], -q[1], -q[2], -q[3])
    vx, vy, vz = frames.quat_rotate(inv, v_ned)  # PX4 sends velocity in body FRD (child frame)
    p, qr, r = frames.flu_to_frd(s.omega_flu_rad_s)
    pos_var = s.eph_m ** 2
    pose_cov = [math.nan] * 21
    pose_cov[0], pose_cov[6], pose_cov[11] = pos_var, pos_var, s.epv_m ** 2
    vel_cov = [math.nan] * 21
    return _msg(d.MAVLink_odometry_message, s.time_us, 1, 12, x, y, z, list(q), vx, vy, vz, p, qr, r, pose_cov, vel_cov,
                                      0, 0, 0)


def build_autopilot_version(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return _msg(d.MAVLink_autopilot_version_message,
        C.PX4_CAPABILITIES, C.PX4_FLIGHT_SW_VERSION, C.PX4_MIDDLEWARE_SW_VERSION, C.PX4_OS_SW_VERSION,
        C.PX4_BOARD_VERSION, list(C.PX4_FLIGHT_CUSTOM_VERSION), list(C.PX4_MIDDLEWARE_CUSTOM_VERSION),
        list(C.PX4_OS_CUSTOM_VERSION), C.PX4_VENDOR_ID, C.PX4_PRODUCT_ID,
        (C.PX4_UID + ctx.system_id - 1) & 0xFFFFFFFFFFFFFFFF, [0] * 18)


def build_ping(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    ctx.ping_seq = (ctx.ping_seq + 1) & 0xFFFFFFFF
    return _msg(d.MAVLink_ping_message, s.time_us, ctx.ping_seq, 0, 0)


def build_timesync(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return _msg(d.MAVLink_timesync_message, 0, s.time_us * 1000)


def build_mission_current(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    total = ctx.mission_count if ctx.mission_count > 0 else UINT16_MAX
    seq = s.mission.current_seq if ctx.mission_count > 0 else 0
    return _msg(d.MAVLink_mission_current_message, seq, total, s.mission.mission_state, 0)


def build_attitude_target(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    t = s.attitude_target
    q_src, rates, thrust = (t.q_enu_flu, t.body_rate_flu_rad_s, t.thrust) if t else (s.q_enu_flu, (0.0,) * 3, 0.0)
    q = frames.quat_enu_flu_to_ned_frd(q_src)
    p, qr, r = frames.flu_to_frd(rates)
    return _msg(d.MAVLink_attitude_target_message, _boot_ms(s), 0, list(q), p, qr, r, thrust)


def build_position_target_local_ned(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    t = s.position_target
    if t is None:
        pos, vel, acc, yaw, yr = s.position_enu_m, (0.0,) * 3, (0.0,) * 3, math.nan, math.nan
    else:
        pos, vel, acc, yaw, yr = (t.position_enu_m, t.velocity_enu_m_s, t.acceleration_enu_m_s2, t.yaw_enu_rad,
                                  t.yaw_rate_enu_rad_s)
    x, y, z = frames.enu_to_ned(pos)
    vx, vy, vz = frames.enu_to_ned(vel)
    ax, ay, az = frames.enu_to_ned(acc)
    yaw_ned = frames.yaw_enu_to_ned(yaw) if math.isfinite(yaw) else math.nan
    yr_ned = frames.yaw_rate_enu_to_ned(yr) if math.isfinite(yr) else math.nan
    return _msg(d.MAVLink_position_target_local_ned_message, _boot_ms(s), 1, 0, x, y, z, vx, vy, vz, ax, ay, az,
                                                       yaw_ned, yr_ned)


def build_servo_output_raw(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return servo_output_raw_spec(s.time_us, s.armed, s.actuator_outputs)


def servo_output_raw_spec(time_us: int, armed: bool, actuator_outputs: Sequence[float]) -> Spec:
    """SERVO_OUTPUT_RAW of the armed flag and the normalised motor outputs (all it reads of the snapshot)."""
    # 1000 + 1000 u clamped to [0, 1] (round() of a float is an int), 900 for a disarmed or non-finite output; a
    # plain loop (a comprehension is a function call in Python 3.11: 2.0 vs 1.1 us for four motors)
    pwm = [0] * 16
    i = 0
    if armed:
        for u in actuator_outputs[:16]:
            pwm[i] = round(1000 + 1000 * (0.0 if u < 0.0 else 1.0 if u > 1.0 else u)) if _isfinite(u) else 900
            i += 1
    else:
        for _u in actuator_outputs[:16]:
            pwm[i] = 900
            i += 1
    return _msg(d.MAVLink_servo_output_raw_message, time_us & 0xFFFFFFFF, 0, *pwm)


def build_vfr_hud(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    ve, vn, vu = s.velocity_enu_m_s
    ground = math.hypot(ve, vn)
    heading = _heading_cdeg(s, ctx)
    heading_deg = heading // 100 if heading != UINT16_MAX else 0
    origin_alt = s.origin.alt_amsl_m if s.origin is not None else 0.0
    thr = s.attitude_target.thrust if s.attitude_target is not None else 0.0
    return _msg(d.MAVLink_vfr_hud_message, ground, ground, int(heading_deg), int(round(100 * max(0.0, min(1.0, thr)))),
                                     origin_alt + s.position_enu_m[2], vu)


def build_scaled_pressure(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    press = s.imu.pressure_hpa if s.imu is not None else 1013.25
    temp = s.imu.temperature_c if s.imu is not None else 25.0
    return _msg(d.MAVLink_scaled_pressure_message, _boot_ms(s), press, 0.0, _i16(temp * 100), 0)


def build_vibration(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    return _msg(d.MAVLink_vibration_message, s.time_us, 0.0, 0.0, 0.0, 0, 0, 0)


def build_system_time(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    unix = ctx.unix_epoch_offset_us + s.time_us if ctx.unix_epoch_offset_us else 0
    return _msg(d.MAVLink_system_time_message, unix, _boot_ms(s))


def build_distance_sensor(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    dist = s.distance_to_ground_m
    if not math.isfinite(dist):
        return None
    return _msg(d.MAVLink_distance_sensor_message, _boot_ms(s), 10, 4000, int(round(dist * 100)), 0, 0, 25, 0,
                                             0.0, 0.0, [0.0] * 4, 0)


def build_hil_state_quaternion(s: VehicleSnapshot, ctx: BuildContext) -> Any:
    gt = s.ground_truth
    if gt is None:
        return None
    proj = ctx.projection(s)
    q = frames.quat_enu_flu_to_ned_frd(gt.q_enu_flu)
    p, qr, r = frames.flu_to_frd(gt.omega_flu_rad_s)
    lat, lon, alt = proj.global_from_enu(gt.position_enu_m) if proj is not None else (0.0, 0.0, 0.0)
    vx, vy, vz = frames.enu_to_ned(gt.velocity_enu_m_s)
    # body specific force (what an accelerometer measures), mG
    f_enu = (gt.acceleration_enu_m_s2[0], gt.acceleration_enu_m_s2[1], gt.acceleration_enu_m_s2[2] + 9.81)
    inv = (gt.q_enu_flu[0], -gt.q_enu_flu[1], -gt.q_enu_flu[2], -gt.q_enu_flu[3])
    fx, fy, fz = frames.flu_to_frd(frames.quat_rotate(inv, f_enu))
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    mg = 1000.0 / 9.81
    return _msg(d.MAVLink_hil_state_quaternion_message,
        s.time_us, list(q), p, qr, r, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        _i16(vx * 100), _i16(vy * 100), _i16(vz * 100), int(min(UINT16_MAX, speed * 100)),
        int(min(UINT16_MAX, speed * 100)), _i16(fx * mg), _i16(fy * mg), _i16(fz * mg))


BUILDERS = {
    "HEARTBEAT": build_heartbeat, "SYS_STATUS": build_sys_status, "EXTENDED_SYS_STATE": build_extended_sys_state,
    "ATTITUDE": build_attitude, "ATTITUDE_QUATERNION": build_attitude_quaternion,
    "LOCAL_POSITION_NED": build_local_position_ned, "GLOBAL_POSITION_INT": build_global_position_int,
    "GPS_RAW_INT": build_gps_raw_int, "HOME_POSITION": build_home_position,
    "GPS_GLOBAL_ORIGIN": build_gps_global_origin, "BATTERY_STATUS": build_battery_status,
    "ALTITUDE": build_altitude, "ESTIMATOR_STATUS": build_estimator_status, "HIGHRES_IMU": build_highres_imu,
    "ESC_STATUS": build_esc_status, "ODOMETRY": build_odometry, "AUTOPILOT_VERSION": build_autopilot_version,
    "PING": build_ping, "TIMESYNC": build_timesync, "MISSION_CURRENT": build_mission_current,
    "ATTITUDE_TARGET": build_attitude_target, "POSITION_TARGET_LOCAL_NED": build_position_target_local_ned,
    "SERVO_OUTPUT_RAW": build_servo_output_raw, "VFR_HUD": build_vfr_hud, "SCALED_PRESSURE": build_scaled_pressure,
    "VIBRATION": build_vibration, "SYSTEM_TIME": build_system_time, "DISTANCE_SENSOR": build_distance_sensor,
    "HIL_STATE_QUATERNION": build_hil_state_quaternion,
}
NAME_BY_ID: dict[int, str] = {cls.id: name for name, cls in
                              ((n, getattr(d, f"MAVLink_{n.lower()}_message")) for n in BUILDERS)}
ID_BY_NAME = {v: k for k, v in NAME_BY_ID.items()}


def build(name: str, snap: VehicleSnapshot, ctx: BuildContext) -> list[Any]:
    """Messages of stream ``name`` for ``snap`` (empty if not available now)."""
    m = BUILDERS[name](snap, ctx)
    if m is None:
        return []
    return [cls(*args) for cls, args in (m if isinstance(m, list) else [m])]


def payload_packer(cls: type) -> Callable[[tuple], bytes]:
    """``args -> payload`` for message class ``cls``: the bytes ``cls(*args).pack()`` puts in the frame (fields in
    wire order, arrays flattened, omitted trailing extension fields at their defaults), without the object."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    n = len(params)
    defaults = tuple(p.default for p in params)
    order = [cls.fieldnames.index(f) for f in cls.ordered_fieldnames]
    lengths = list(cls.array_lengths)
    st = cls.unpacker
    msgid, crc_extra, name = cls.id, cls.crc_extra, cls.msgname
    if not any(lengths):
        get = operator.itemgetter(*order)

        def payload(args: tuple) -> tuple[int, int, bytes]:
            if len(args) < n:
                args = args + defaults[len(args):]
            try:
                return msgid, crc_extra, st.pack(*get(args))
            except struct.error as exc:
                raise ValueError(f"cannot encode {name}: {exc}") from None
    else:
        layout = list(zip(order, lengths, strict=True))

        def payload(args: tuple) -> tuple[int, int, bytes]:
            if len(args) < n:
                args = args + defaults[len(args):]
            flat: list[Any] = []
            for i, length in layout:
                if length:
                    flat.extend(args[i][:length])  # too few values: struct.error, as pack() would fail
                else:
                    flat.append(args[i])
            try:
                return msgid, crc_extra, st.pack(*flat)
            except struct.error as exc:
                raise ValueError(f"cannot encode {name}: {exc}") from None
    return payload


_PACKERS: dict[type, Callable[[tuple], tuple[int, int, bytes]]] = {}
#: the packers of the light streams (built at every step or every other: looked up once)
_HIGHRES_IMU_PAYLOAD = _PACKERS[d.MAVLink_highres_imu_message] = payload_packer(d.MAVLink_highres_imu_message)
_SERVO_OUTPUT_RAW_PAYLOAD = _PACKERS[d.MAVLink_servo_output_raw_message] = payload_packer(
    d.MAVLink_servo_output_raw_message)
#: streams built from the IMU sample alone: when nothing else is due (and the vehicle has no news) the endpoint
#: builds them from ``vehicle.imu_sample(now_us)`` without taking a whole snapshot
IMU_STREAMS = frozenset({"HIGHRES_IMU"})
#: streams built from the vehicle's ``actuator_state(now_us)`` alone (armed flag, motor outputs), the other stream
#: the endpoint builds without a snapshot (the failsafe asks for it at 500 Hz)
ACTUATOR_STREAMS = frozenset({"SERVO_OUTPUT_RAW"})


def build_payloads(name: str, snap: VehicleSnapshot, ctx: BuildContext) -> list[tuple[int, int, bytes]]:
    """``(msgid, crc_extra, payload)`` of each message of stream ``name`` for ``snap`` (what
    ``uwbproto.framing.message_payload`` gives for the messages of :func:`build`, packed without the objects)."""
    return _pack(BUILDERS[name](snap, ctx))


def imu_stream_payloads(name: str, imu: ImuSample | None) -> list[tuple[int, int, bytes]]:
    """:func:`build_payloads` of an ``IMU_STREAMS`` stream from the IMU sample the snapshot would carry."""
    if name != "HIGHRES_IMU":
        raise ValueError(f"{name} is not built from the IMU sample alone")
    spec = highres_imu_spec(imu)
    return [] if spec is None else [_HIGHRES_IMU_PAYLOAD(spec[1])]


def actuator_stream_payloads(name: str, time_us: int, state: tuple[bool, Sequence[float]]
                             ) -> list[tuple[int, int, bytes]]:
    """:func:`build_payloads` of an ``ACTUATOR_STREAMS`` stream from ``(armed, actuator_outputs)`` at ``time_us``."""
    if name != "SERVO_OUTPUT_RAW":
        raise ValueError(f"{name} is not built from the actuator state alone")
    return [_SERVO_OUTPUT_RAW_PAYLOAD(servo_output_raw_spec(time_us, *state)[1])]


def _pack(m: Spec | list[Spec] | None) -> list[tuple[int, int, bytes]]:
    if m is None:
        return []
    out = []
    for cls, args in (m if isinstance(m, list) else [m]):
        packer = _PACKERS.get(cls)
        if packer is None:
            packer = _PACKERS[cls] = payload_packer(cls)
        out.append(packer(args))
    return out


#: `LinkStreams.due` checks streams with a shorter interval than this alone while no other stream is due
FAST_STREAM_US = 10_000


@dataclass(slots=True)
class _Stream:
    interval_us: int
    next_due_us: int


@dataclass(slots=True)
class LinkStreams:
    """The stream set of one link: per-message interval and next due time (integer µs)."""

    kind: str
    start_us: int = 0
    streams: dict[str, _Stream] = field(default_factory=dict)
    extra_rates_hz: dict[str, float] = field(default_factory=dict)
    next_any_us: int = 0  # earliest next_due_us over all streams (a fast "nothing due" check)
    #: the streams faster than `FAST_STREAM_US` as (name, stream) in ``streams`` order, and the earliest due time of
    #: all the others: a step before that checks the fast ones alone (HIGHRES_IMU is due every step, the other
    #: ~25 streams of a link at most every 10 ms). None: to be rebuilt (the stream set or an interval changed)
    _fast: list[tuple[str, _Stream]] | None = field(default=None, repr=False, compare=False)
    _slow_next_us: int = field(default=0, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.reset(self.start_us)

    def defaults(self) -> dict[str, float]:
        rates = dict(DEFAULT_RATES_BY_KIND[self.kind])
        rates.update(self.extra_rates_hz)
        return rates

    def reset(self, now_us: int) -> None:
        self.streams = {name: _Stream(interval_us_from_hz(hz), now_us) for name, hz in self.defaults().items()
                        if hz > 0}
        self.next_any_us = now_us
        self._fast = None

    def due(self, now_us: int) -> list[str]:
        """Names due at ``now_us`` (in ``streams`` order); advances their schedule by one interval."""
        if now_us < self.next_any_us:
            return []
        out = []
        fast = self._fast
        if fast is not None and now_us < self._slow_next_us:  # none of the slower streams is due: the fast alone
            earliest = self._slow_next_us
            for name, st in fast:
                if st.next_due_us <= now_us:
                    out.append(name)
                    st.next_due_us += st.interval_us
                    if st.next_due_us <= now_us:
                        st.next_due_us = now_us + st.interval_us
                if st.next_due_us < earliest:
                    earliest = st.next_due_us
            self.next_any_us = earliest
            return out
        earliest = None
        slow_next = None
        if fast is None:
            fast = self._fast = [(name, st) for name, st in self.streams.items() if st.interval_us < FAST_STREAM_US]
        for name, st in self.streams.items():
            if st.next_due_us <= now_us:
                out.append(name)
                st.next_due_us += st.interval_us
                if st.next_due_us <= now_us:  # fell behind by more than one interval: no burst
                    st.next_due_us = now_us + st.interval_us
            if earliest is None or st.next_due_us < earliest:
                earliest = st.next_due_us
            if st.interval_us >= FAST_STREAM_US and (slow_next is None or st.next_due_us < slow_next):
                slow_next = st.next_due_us
        self.next_any_us = earliest if earliest is not None else now_us + 1_000_000
        self._slow_next_us = slow_next if slow_next is not None else now_us + 1_000_000
        return out

    def set_interval(self, name: str, interval_us: float, now_us: int) -> MavResult:
        """SET_MESSAGE_INTERVAL semantics: -1 stop, 0 default, >0 interval in µs (capped at 1 kHz)."""
        self.next_any_us = min(self.next_any_us, now_us)
        self._fast = None
        if name in FIXED_RATE:
            return MavResult.ACCEPTED
        if interval_us < 0:
            self.streams.pop(name, None)
            return MavResult.ACCEPTED
        if interval_us == 0:
            hz = self.defaults().get(name, 0.0)
            if hz <= 0:
                self.streams.pop(name, None)
            else:
                self.streams[name] = _Stream(interval_us_from_hz(hz), now_us)
            return MavResult.ACCEPTED
        self.streams[name] = _Stream(max(MIN_INTERVAL_US, int(interval_us)), now_us)
        return MavResult.ACCEPTED

    def interval_us(self, name: str) -> int:
        st = self.streams.get(name)
        return st.interval_us if st is not None else -1
