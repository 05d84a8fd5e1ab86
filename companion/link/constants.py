"""Protocol constants of the companion's MAVLink link, each named once with its source.

Sources (``/work/shared/reference/px4-mavlink.md``; MAVSDK ``cpp/src/mavsdk/core``; MAVLink ``common.xml``;
PX4 v1.16 ``src/modules/mavlink/mavlink_receiver.cpp`` and ``src/modules/commander/px4_custom_mode.h``):

- command protocol: 0.5 s per try, 3 retries (4 sends in all), IN_PROGRESS extends the wait to 3 s per update
  (MAVSDK ``mavlink_command_sender``, ``DEFAULT_TIMEOUT_S = 0.5``, ``DEFAULT_RETRIES = 3``);
- heartbeat: 1 Hz, a system is lost 3 s after its last HEARTBEAT (MAVSDK
  ``DEFAULT_HEARTBEAT_TIMEOUT_S = 3.0``);
- PX4 custom modes: ``custom_mode = main << 16 | sub << 24`` (px4-mavlink.md §3.2).

Times used for scheduling are integer microseconds (``*_US``).
"""

from __future__ import annotations

from enum import IntEnum

# ------------------------------------------------------------------------------------------------- identity
DEFAULT_COMPANION_SYSTEM_ID = 1  # a companion shares its vehicle's system id (MAVLink routing convention)
DEFAULT_COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the only component MAVSDK treats as an autopilot
UWB_TAG_COMPONENT_ID = 158  # MAV_COMP_ID_PERIPHERAL: the SITL's UWB tag (docs/mavlink.md)

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8  # "not an autopilot": what a companion puts in its HEARTBEAT
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_ACTIVE = 4
MAVLINK_VERSION_FIELD = 3

# ------------------------------------------------------------------------------------------------- timing
HEARTBEAT_INTERVAL_US = 1_000_000  # 1 Hz, like every MAVLink component
VEHICLE_TIMEOUT_US = 3_000_000  # vehicle lost 3 s after its last HEARTBEAT (MAVSDK)
COMMAND_TIMEOUT_US = 500_000  # per try (MAVSDK DEFAULT_TIMEOUT_S)
COMMAND_RETRIES = 3  # resends after the first try: 4 sends, TIMEOUT after 2.0 s
COMMAND_IN_PROGRESS_TIMEOUT_US = 3_000_000  # wait per IN_PROGRESS update (MAVSDK)
DO_SET_MODE_SECOND_ACK_WINDOW_US = 300_000
"""After PX4's first DO_SET_MODE ACK (ACCEPTED, from its MAVLink receiver) the commander's verdict follows as
a second ACK (8–10 ms later in the v1.16 capture, docs/mavlink.md). We wait this long for it; if none comes
the first ACCEPTED stands (older PX4 releases send one ACK only)."""
STREAM_RETRY_INTERVAL_US = 2_000_000  # re-send a SET_MESSAGE_INTERVAL that timed out
STREAM_REREQUEST_INTERVAL_US = 5_000_000  # re-send one whose measured rate is off (at most this often)
RATE_WINDOW_US = 2_000_000  # sliding window of the rate measurement
RATE_CHECK_INTERVAL_US = 500_000  # how often measured rates are compared with the requested ones
RATE_TOLERANCE = 0.10  # relative deviation allowed before a rate is flagged
VEHICLE_TIME_RESET_US = 1_000_000  # a timestamp this far backwards is a vehicle reboot, not reordering
FLOOD_FACTOR = 4.0  # a message arriving faster than this × its expected rate is a flood (excess dropped)
FLOOD_FLOOR_HZ = 400.0  # rate limit for messages without an expected rate
FLOOD_BURST_S = 0.25  # token-bucket depth in seconds of the limit (absorbs scheduling jitter)
FLOOD_BURST_MIN = 50
CLOCK_OFFSET_WINDOW_US = 5_000_000  # window of the vehicle-clock offset estimate (minimum latency)
TRANSPORT_CLOSE_TIMEOUT_S = 1.0  # bound on closing the transport when the link shuts down

# --------------------------------------------------------------------------------------------- message ids
MSG_ID_HEARTBEAT = 0
MSG_ID_SYS_STATUS = 1
MSG_ID_PING = 4
MSG_ID_ATTITUDE = 30
MSG_ID_ATTITUDE_QUATERNION = 31
MSG_ID_LOCAL_POSITION_NED = 32
MSG_ID_COMMAND_LONG = 76
MSG_ID_COMMAND_ACK = 77
MSG_ID_SET_ATTITUDE_TARGET = 82
MSG_ID_SET_POSITION_TARGET_LOCAL_NED = 84
MSG_ID_HIGHRES_IMU = 105
MSG_ID_TIMESYNC = 111
MSG_ID_EXTENDED_SYS_STATE = 245
MSG_ID_STATUSTEXT = 253
MSG_ID_ESC_STATUS = 291
MSG_ID_ODOMETRY = 331
MSG_ID_UWB_RANGE = 52800
MSG_ID_MOTOR_THRUST_SETPOINT = 52801

# ------------------------------------------------------------------------------------------------- commands
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force (skip checks / kill in air)


class MavResult(IntEnum):
    """COMMAND_ACK.result (MAV_RESULT), plus TIMEOUT (-1) for "no final ACK" (as MAVSDK reports it)."""

    TIMEOUT = -1
    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class LandedState(IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavState(IntEnum):
    """HEARTBEAT.system_status (MAV_STATE)."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7
    FLIGHT_TERMINATION = 8


# MAV_MODE_FLAG bits
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# MAV_FRAME values used here
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20

MAV_ESTIMATOR_TYPE_VISION = 4
"""PX4 v1.16 routes ODOMETRY with estimator_type UNKNOWN/NAIVE/VISION/VIO to ``vehicle_visual_odometry``
(EKF2's external-vision input) and MOCAP to ``vehicle_mocap_odometry``; NAIVE makes it ignore the
covariances."""

UWB_RANGE_FLAG_INVALID = 1
UWB_RANGE_FLAG_NLOS_SUSPECTED = 2

# SET_POSITION_TARGET_LOCAL_NED.type_mask (POSITION_TARGET_TYPEMASK)
POS_IGNORE = 0x1 | 0x2 | 0x4
VEL_IGNORE = 0x8 | 0x10 | 0x20
ACC_IGNORE = 0x40 | 0x80 | 0x100
YAW_IGNORE = 0x400
YAW_RATE_IGNORE = 0x800
# SET_ATTITUDE_TARGET.type_mask (ATTITUDE_TARGET_TYPEMASK)
ATT_ROLL_RATE_IGNORE = 0x1
ATT_PITCH_RATE_IGNORE = 0x2
ATT_YAW_RATE_IGNORE = 0x4
ATT_THROTTLE_IGNORE = 0x40
ATT_ATTITUDE_IGNORE = 0x80

# ------------------------------------------------------------------------------------------------- PX4 modes
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "POSCTL.ORBIT": (3, 1),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "AUTO.FOLLOW_TARGET": (4, 8),
    "AUTO.PRECLAND": (4, 9),
    "AUTO.VTOL_TAKEOFF": (4, 10),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
    "RATTITUDE": (8, 0),
}
"""PX4 mode name (``px4_custom_mode.h`` / QGC spelling) -> (main_mode, sub_mode)."""

PX4_MODE_ALIASES: dict[str, str] = {
    "HOLD": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "TAKEOFF": "AUTO.TAKEOFF", "LAND": "AUTO.LAND",
    "RTL": "AUTO.RTL", "RETURN": "AUTO.RTL", "MISSION": "AUTO.MISSION", "READY": "AUTO.READY",
    "POSITION": "POSCTL", "ALTITUDE": "ALTCTL", "STABILIZE": "STABILIZED", "PRECLAND": "AUTO.PRECLAND",
    "FOLLOWME": "AUTO.FOLLOW_TARGET", "ORBIT": "POSCTL.ORBIT",
}
"""Other names people use (MAVSDK ``FlightMode``, pymavlink ``px4_map``) for :data:`PX4_MODES` entries."""

_MODE_BY_PAIR = {pair: name for name, pair in PX4_MODES.items()}


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name of a HEARTBEAT ``custom_mode`` (``"UNKNOWN(main.sub)"`` if not a known mode).

    For main modes without sub modes PX4 leaves the sub byte 0; a non-AUTO main mode with an unknown sub mode
    is reported by its main mode.
    """
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = _MODE_BY_PAIR.get((main, sub))
    if name is None and main != 4:
        name = _MODE_BY_PAIR.get((main, 0))
    return name if name is not None else f"UNKNOWN({main}.{sub})"


def px4_mode(name: str) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 mode name or alias (case-insensitive); ValueError names the choices."""
    key = name.strip().upper()
    key = PX4_MODE_ALIASES.get(key, key)
    try:
        return PX4_MODES[key]
    except KeyError:
        choices = ", ".join(sorted(PX4_MODES) + sorted(PX4_MODE_ALIASES))
        raise ValueError(f"unknown PX4 mode {name!r}; expected one of: {choices}") from None


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24
