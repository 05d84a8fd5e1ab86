"""MAVLink enums, ids and flags the project uses, each named once (values from MAVLink ``common.xml`` and the
project dialect ``uwbproto/dialect/uwb.xml``), plus the client timing contract both ends are built to.

The vehicle (``sitl``) and the companion import these; neither redefines them. Side-specific constants (PX4's
ports and captured identity, the companion's link tuning) stay with their side.

Times used for scheduling are integer microseconds (``*_US``).
"""

from __future__ import annotations

import math
from enum import IntEnum

# ------------------------------------------------------------------------------------------------ components
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: the only component MAVSDK treats as an autopilot
UWB_TAG_COMPONENT_ID = 158  # MAV_COMP_ID_PERIPHERAL: the vehicle's UWB tag (no parameter service)
MAV_COMP_ID_MISSIONPLANNER = 190
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAVSDK_GCS_SYSTEM_ID = 245  # MAVSDK ComponentType.GROUND_STATION
QGC_SYSTEM_ID = 255

# HEARTBEAT fields
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8  # "not an autopilot": what a companion or GCS puts in its HEARTBEAT
MAV_AUTOPILOT_PX4 = 12
MAVLINK_VERSION_FIELD = 3  # HEARTBEAT.mavlink_version

# ------------------------------------------------------------------------------------------------ client timing
# The command and heartbeat contract of MAVSDK 4.1 (``mavlink_command_sender``, ``DEFAULT_TIMEOUT_S = 0.5``,
# ``DEFAULT_RETRIES = 3``, ``DEFAULT_HEARTBEAT_TIMEOUT_S = 3.0``): the vehicle must answer within it, the
# companion's own command client uses it.
HEARTBEAT_INTERVAL_US = 1_000_000  # HEARTBEAT 1 Hz, never rate-adjusted
HEARTBEAT_TIMEOUT_US = 3_000_000  # a system counts as lost this long after its last HEARTBEAT
COMMAND_TIMEOUT_US = 500_000  # per try; the ACK must arrive within this time
COMMAND_RETRIES = 3  # resends with confirmation still 0 (4 sends in all), so handlers must be idempotent
COMMAND_IN_PROGRESS_TIMEOUT_US = 3_000_000  # MAV_RESULT_IN_PROGRESS extends the wait to this per update

# ------------------------------------------------------------------------------------------------ message ids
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
MSG_ID_AUTOPILOT_VERSION = 148
MSG_ID_HOME_POSITION = 242
MSG_ID_EXTENDED_SYS_STATE = 245
MSG_ID_STATUSTEXT = 253
MSG_ID_ESC_STATUS = 291
MSG_ID_ODOMETRY = 331
MSG_ID_UWB_RANGE = 52800
MSG_ID_MOTOR_THRUST_SETPOINT = 52801

# ------------------------------------------------------------------------------------------------ commands
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_ORBIT = 34
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_SET_HOME = 179
MAV_CMD_DO_FLIGHTTERMINATION = 185
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_DO_SET_MISSION_CURRENT = 224
MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_INJECT_FAILURE = 420
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_PROTOCOL_VERSION = 519
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force arm/disarm (skip checks; kill in air)


class MavResult(IntEnum):
    """COMMAND_ACK.result (MAV_RESULT), plus TIMEOUT (-1): "no final ACK", a client-side verdict that never
    goes on the wire (MAVSDK reports it as CommandResult.TIMEOUT)."""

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


# ------------------------------------------------------------------------------------------------ flags
# MAV_MODE_FLAG bits (HEARTBEAT.base_mode)
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_TEST_ENABLED = 2
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

# MAV_FRAME values used here
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20

MAV_ESTIMATOR_TYPE_VISION = 4
"""PX4 v1.16 routes ODOMETRY with estimator_type UNKNOWN/NAIVE/VISION/VIO to ``vehicle_visual_odometry``
(EKF2's external-vision input) and MOCAP to ``vehicle_mocap_odometry``; NAIVE makes it ignore the
covariances."""

# UWB_RANGE.flags (UWB_RANGE_FLAGS, project dialect)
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


class SysStatusSensor(IntEnum):
    """SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR)."""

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


class ProtocolCapability(IntEnum):
    """AUTOPILOT_VERSION.capabilities bits (MAV_PROTOCOL_CAPABILITY)."""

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


# MAV_MISSION_TYPE
MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2
MISSION_TYPE_ALL = 255

# MAV_PARAM_TYPE used by PX4
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

# ------------------------------------------------------------------------------------------------ signing
# MAVLink 2 message signing (mavlink.io "Message Signing"; PX4 mavlink_sign_control.cpp)
SIGNING_UNSIGNED_ALLOWED_MSG_IDS = frozenset({109, 246, 247})  # RADIO_STATUS, ADSB_VEHICLE, COLLISION (PX4)
SIGNING_EPOCH_OFFSET_S = 1_420_070_400  # signing timestamps count 10 µs since 2015-01-01 00:00 UTC
SIGNING_NEW_STREAM_WINDOW = 6_000_000  # 10 µs units: a new stream may lag our timestamp by at most 1 min

# ------------------------------------------------------------------------------------------------ units on the wire
RAD_S_PER_RPM = 2.0 * math.pi / 60.0
"""ESC_STATUS.rpm is the only place rotor speed is in rpm: the vehicle converts at encode, the companion at
decode; inside the program rotor speed is rad/s."""
