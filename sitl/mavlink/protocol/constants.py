"""Protocol constants of the emulated PX4 v1.16.0 SITL and of the clients it must satisfy (MAVSDK 4.1, QGC).

Every number here is named once and cited. Sources (see ``/work/shared/reference``):

- ``px4-mavlink.md`` §0–§13 (MAVSDK/PX4 source reading and probes),
- ``px4-v1.16-sih-wire.md`` (capture of the real PX4 v1.16.0 SITL: HEARTBEAT, SYS_STATUS bits,
  AUTOPILOT_VERSION, per-link message rates),
- PX4 ``src/modules/mavlink/mavlink_main.cpp::configure_streams_to_default()`` for configured rates,
- PX4 ``src/modules/mavlink/mavlink_mission.h`` for the mission transfer timeouts.

Times for scheduling are integer microseconds (``*_US``); client-side timeouts are the clients' wall-clock
seconds (``*_S``).
"""

from __future__ import annotations

from enum import IntEnum

# ------------------------------------------------------------------------------------------
# Identity
# ------------------------------------------------------------------------------------------

DEFAULT_SYSTEM_ID = 1  # MAV_SYS_ID default; instance i uses 1 + i (PX4 px4-rc.mavlink)
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1; MAVSDK sets has_autopilot only for compid 1
UWB_TAG_COMPONENT_ID = 158  # MAV_COMP_ID_PERIPHERAL: a peripheral that does not implement the param service
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
MAVLINK_VERSION_FIELD = 3  # HEARTBEAT.mavlink_version

# Ground-station identities the clients use (for tests and link-status heuristics)
MAVSDK_GCS_SYSTEM_ID = 245  # MAVSDK ComponentType.GROUND_STATION
QGC_SYSTEM_ID = 255
MAV_COMP_ID_MISSIONPLANNER = 190
MAV_TYPE_GCS = 6

# ------------------------------------------------------------------------------------------
# UDP ports (PX4 ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink, instance i)
# ------------------------------------------------------------------------------------------

ONBOARD_BIND_PORT = 14580  # + i
ONBOARD_REMOTE_PORT = 14540  # + i, but 14549 for i > 9
GCS_BIND_PORT = 18570  # + i
GCS_REMOTE_PORT = 14550  # not offset by the instance


def onboard_remote_port(instance: int) -> int:
    """Remote (client) port of the onboard/API link of PX4 instance ``instance`` (px4-rc.mavlink)."""
    return ONBOARD_REMOTE_PORT + instance if instance <= 9 else 14549


# ------------------------------------------------------------------------------------------
# Client timing (MAVSDK 4.1; px4-mavlink.md §0, §6, §8, §13)
# ------------------------------------------------------------------------------------------

MAVSDK_COMMAND_TIMEOUT_S = 0.5  # per try; ACK must arrive within this wall-clock time
MAVSDK_COMMAND_RETRIES = 3  # resends with confirmation still 0, so handlers must be idempotent
MAVSDK_HEARTBEAT_TIMEOUT_S = 3.0  # is_connected drops after this
MAVSDK_MISSION_TIMEOUT_S = 0.5
MAVSDK_MISSION_RETRIES = 5
MAVSDK_OFFBOARD_RESEND_S = 0.05  # 20 Hz setpoint stream
MAVSDK_PING_INTERVAL_S = 5.0
MAVSDK_IN_PROGRESS_TIMEOUT_S = 3.0  # MAV_RESULT_IN_PROGRESS extends the wait to this per update

# ------------------------------------------------------------------------------------------
# Vehicle-side timing (PX4)
# ------------------------------------------------------------------------------------------

HEARTBEAT_INTERVAL_US = 1_000_000  # HEARTBEAT 1 Hz, never rate-adjusted (HEARTBEAT.hpp)
GCS_HEARTBEAT_TIMEOUT_US = 2_500_000  # a link counts as GCS-connected until 2.5 s after its last GCS heartbeat
#   (behaviour capture §6: loss declared COM_DL_LOSS_T + 2.5 s after the last heartbeat)
MISSION_PROTOCOL_TIMEOUT_US = 5_000_000  # mavlink_mission.h MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
MISSION_RETRY_TIMEOUT_US = 250_000  # mavlink_mission.h MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
PARAM_LIST_INTERVAL_US = 1_000  # ~1000 PARAM_VALUE/s: the capture streamed 917 in 0.9 s
DO_SET_MODE_SECOND_ACK_DELAY_US = 8_000  # commander's verdict 8–10 ms after the receiver's ACCEPTED
STATUSTEXT_MAX_LEN = 50  # STATUSTEXT.text; longer texts go out in 50-char chunks with one id

# ------------------------------------------------------------------------------------------
# PX4 custom modes (src/modules/commander/px4_custom_mode.h): custom_mode = main << 16 | sub << 24
# ------------------------------------------------------------------------------------------


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE_LEGACY = 8


class Px4AutoSubMode(IntEnum):
    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3  # "Hold"
    MISSION = 4
    RTL = 5
    LAND = 6
    RESERVED_7 = 7
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10


class Px4PosctlSubMode(IntEnum):
    POSCTL = 0
    ORBIT = 1


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def px4_mode_from_custom(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`px4_custom_mode`: ``(main, sub)``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# MAV_MODE_FLAG bits (common.xml)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_TEST_ENABLED = 2
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

_AUTO_FLAGS = MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
_MANUAL_STAB = MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED

# base_mode bits (without CUSTOM and ARMED) per main mode, from PX4 HEARTBEAT.hpp and the vehicle_control_mode
# flags of each nav state of a multicopter. Captured: AUTO.* 29/157, OFFBOARD 17/145, POSCTL armed 209.
BASE_MODE_FLAGS_BY_MAIN_MODE: dict[int, int] = {
    Px4MainMode.MANUAL: _MANUAL_STAB,  # MC manual is attitude-stabilised
    Px4MainMode.ALTCTL: _MANUAL_STAB,
    Px4MainMode.POSCTL: _MANUAL_STAB,
    Px4MainMode.AUTO: _AUTO_FLAGS,
    Px4MainMode.ACRO: MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,  # rates only
    Px4MainMode.OFFBOARD: MAV_MODE_FLAG_STABILIZE_ENABLED,
    Px4MainMode.STABILIZED: _MANUAL_STAB,
    Px4MainMode.RATTITUDE_LEGACY: _MANUAL_STAB,
}


def px4_base_mode(main: int, armed: bool) -> int:
    """HEARTBEAT.base_mode PX4 sends for a main mode (CUSTOM_MODE_ENABLED always set)."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | BASE_MODE_FLAGS_BY_MAIN_MODE.get(int(main), 0)
    return flags | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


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


class LandedState(IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavResult(IntEnum):
    """COMMAND_ACK.result (MAV_RESULT)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


class MavSeverity(IntEnum):
    """STATUSTEXT.severity (MAV_SEVERITY)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


# ------------------------------------------------------------------------------------------
# SYS_STATUS (MAV_SYS_STATUS_SENSOR bits) and the v1.16 SIH capture on the ground, disarmed
# ------------------------------------------------------------------------------------------


class SysStatusSensor(IntEnum):
    GYRO_3D = 1 << 0
    ACCEL_3D = 1 << 1
    MAG_3D = 1 << 2
    ABSOLUTE_PRESSURE = 1 << 3
    DIFFERENTIAL_PRESSURE = 1 << 4
    GPS = 1 << 5
    OPTICAL_FLOW = 1 << 6
    VISION_POSITION = 1 << 7
    LASER_POSITION = 1 << 8
    EXTERNAL_GROUND_TRUTH = 1 << 9
    ANGULAR_RATE_CONTROL = 1 << 10
    ATTITUDE_STABILIZATION = 1 << 11
    YAW_POSITION = 1 << 12
    Z_ALTITUDE_CONTROL = 1 << 13
    XY_POSITION_CONTROL = 1 << 14
    MOTOR_OUTPUTS = 1 << 15
    RC_RECEIVER = 1 << 16
    GYRO2_3D = 1 << 17
    ACCEL2_3D = 1 << 18
    MAG2_3D = 1 << 19
    GEOFENCE = 1 << 20
    AHRS = 1 << 21
    TERRAIN = 1 << 22
    REVERSE_MOTOR = 1 << 23
    LOGGING = 1 << 24
    BATTERY = 1 << 25
    PROXIMITY = 1 << 26
    SATCOM = 1 << 27
    PREARM_CHECK = 1 << 28
    OBSTACLE_AVOIDANCE = 1 << 29
    PROPULSION = 1 << 30


SYS_STATUS_PRESENT_CAPTURED = 0x0300402F
SYS_STATUS_ENABLED_CAPTURED = 0x0301402F
SYS_STATUS_HEALTH_CAPTURED = 0x1320C83F
SYS_STATUS_HEALTH_EXTENDED_CAPTURED = 0x00000001  # RECOVERY_SYSTEM healthy only
SYS_STATUS_LOAD_CAPTURED = 137  # d%

# ------------------------------------------------------------------------------------------
# AUTOPILOT_VERSION identity as captured from PX4 v1.16.0 (6ea3539157ca358c70a515878b77077af7d4611d)
# ------------------------------------------------------------------------------------------


class ProtocolCapability(IntEnum):
    MISSION_FLOAT = 1 << 0
    PARAM_FLOAT = 1 << 1
    MISSION_INT = 1 << 2
    COMMAND_INT = 1 << 3
    PARAM_ENCODE_BYTEWISE = 1 << 4
    FTP = 1 << 5
    SET_ATTITUDE_TARGET = 1 << 6
    SET_POSITION_TARGET_LOCAL_NED = 1 << 7
    SET_POSITION_TARGET_GLOBAL_INT = 1 << 8
    TERRAIN = 1 << 9
    RESERVED3 = 1 << 10
    FLIGHT_TERMINATION = 1 << 11
    COMPASS_CALIBRATION = 1 << 12
    MAVLINK2 = 1 << 13
    MISSION_FENCE = 1 << 14
    MISSION_RALLY = 1 << 15
    RESERVED2 = 1 << 16
    PARAM_ENCODE_C_CAST = 1 << 17
    COMPONENT_IMPLEMENTS_GIMBAL_MANAGER = 1 << 18


PX4_CAPABILITIES = 59647  # captured; equals the OR of the twelve bits PX4 sets (test_constants checks it)
PX4_FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 0xFF  # "1.16.0 type=0xff" = 17826047
PX4_MIDDLEWARE_SW_VERSION = PX4_FLIGHT_SW_VERSION
PX4_OS_SW_VERSION = (6 << 24) | (18 << 16) | (44 << 8) | 0xFF  # "6.18.44 type=0xff" = 101854463
PX4_BOARD_VERSION = 1
PX4_FLIGHT_CUSTOM_VERSION = (0, 0, 0, 87, 145, 83, 163, 110)  # git hash prefix 6ea3539157, reversed
PX4_MIDDLEWARE_CUSTOM_VERSION = PX4_FLIGHT_CUSTOM_VERSION
PX4_OS_CUSTOM_VERSION = (0,) * 8
PX4_VENDOR_ID = 0
PX4_PRODUCT_ID = 0
PX4_UID = 5283920058631409231  # captured uid of instance 0; PX4 SITL offsets it by sysid - 1
PX4_GIT_HASH = "6ea3539157ca358c70a515878b77077af7d4611d"

# ------------------------------------------------------------------------------------------
# MAVLink message ids used by the services (common.xml and the project dialect)
# ------------------------------------------------------------------------------------------

MSG_ID_HEARTBEAT = 0
MSG_ID_AUTOPILOT_VERSION = 148
MSG_ID_HOME_POSITION = 242
MSG_ID_EXTENDED_SYS_STATE = 245
MSG_ID_UWB_RANGE = 52800
MSG_ID_MOTOR_THRUST_SETPOINT = 52801

# MAV_CMD ids the command service itself implements (the rest go to the flight stack)
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_REQUEST_PROTOCOL_VERSION = 519

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_MISSION_START = 300
MAV_CMD_DO_SET_MISSION_CURRENT = 224
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_FLIGHTTERMINATION = 185
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
MAV_CMD_INJECT_FAILURE = 420
MAV_CMD_DO_SET_HOME = 179
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_DO_ORBIT = 34

ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force arm/disarm (skip checks; kill in air)

# MAV_MISSION_TYPE
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2
MISSION_TYPE_ALL = 255

# MAV_PARAM_TYPE used by PX4
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_HASH_CHECK_NAME = "_HASH_CHECK"
PARAM_HASH_CHECK_INDEX = 65535  # index -1 on the wire (uint16)

# MAVLink 2 signing: messages PX4 accepts unsigned while signing is on (mavlink_sign_control.cpp)
SIGNING_UNSIGNED_ALLOWED_MSG_IDS = frozenset({109, 246, 247})  # RADIO_STATUS, ADSB_VEHICLE, COLLISION
SIGNING_EPOCH_OFFSET_S = 1_420_070_400  # MAVLink signing timestamps count 10 µs since 2015-01-01 00:00 UTC
SIGNING_NEW_STREAM_WINDOW = 6_000_000  # 10 µs units: a new stream may lag our timestamp by at most 1 min
