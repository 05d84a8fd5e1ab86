"""Constants of the emulated PX4 v1.16.0 vehicle side: its ports, timing, and the identity and SYS_STATUS
bits captured from a real PX4 v1.16.0 SITL (SIH airframe). Every number here is named once and cited.

The MAVLink enums, ids and flags both ends use are in :mod:`uwbproto.mavlink`, PX4's custom modes in
:mod:`uwbproto.px4`. Sources: PX4 ``src/modules/mavlink/mavlink_main.cpp::configure_streams_to_default()`` for
configured rates, ``src/modules/mavlink/mavlink_mission.h`` for the mission transfer timeouts,
``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink`` for ports, and a wire capture of PX4 v1.16.0 SITL
(HEARTBEAT, SYS_STATUS bits, AUTOPILOT_VERSION, per-link message rates; see docs/px4_emulation.md).

Times for scheduling are integer microseconds (``*_US``).
"""

from __future__ import annotations

# ------------------------------------------------------------------------------------------
# Identity
# ------------------------------------------------------------------------------------------

DEFAULT_SYSTEM_ID = 1  # MAV_SYS_ID default; instance i uses 1 + i (PX4 px4-rc.mavlink)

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
# Vehicle-side timing (PX4)
# ------------------------------------------------------------------------------------------

GCS_HEARTBEAT_TIMEOUT_US = 2_500_000  # a link counts as GCS-connected until 2.5 s after its last GCS heartbeat
#   (PX4 v1.16 SITL, measured: loss declared COM_DL_LOSS_T + 2.5 s after the last heartbeat)
MISSION_PROTOCOL_TIMEOUT_US = 5_000_000  # mavlink_mission.h MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
MISSION_RETRY_TIMEOUT_US = 250_000  # mavlink_mission.h MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
PARAM_LIST_INTERVAL_US = 1_000  # ~1000 PARAM_VALUE/s: the capture streamed 917 in 0.9 s
DO_SET_MODE_SECOND_ACK_DELAY_US = 8_000  # commander's verdict 8–10 ms after the receiver's ACCEPTED
STATUSTEXT_MAX_LEN = 50  # STATUSTEXT.text; longer texts go out in 50-char chunks with one id

# SYS_STATUS on the ground, disarmed, as captured from PX4 v1.16.0 SIH SITL
SYS_STATUS_PRESENT_CAPTURED = 0x0300402F
SYS_STATUS_ENABLED_CAPTURED = 0x0301402F
SYS_STATUS_HEALTH_CAPTURED = 0x1320C83F
SYS_STATUS_HEALTH_EXTENDED_CAPTURED = 0x00000001  # RECOVERY_SYSTEM healthy only
SYS_STATUS_LOAD_CAPTURED = 137  # d%

# ------------------------------------------------------------------------------------------
# AUTOPILOT_VERSION identity as captured from PX4 v1.16.0 (6ea3539157ca358c70a515878b77077af7d4611d)
# ------------------------------------------------------------------------------------------
PX4_CAPABILITIES = 59647  # captured; equals the OR of the twelve ProtocolCapability bits PX4 sets (tested)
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

# PX4's parameter-hash pseudo parameter (QGroundControl's cache check)
PARAM_HASH_CHECK_NAME = "_HASH_CHECK"
PARAM_HASH_CHECK_INDEX = 65535  # index -1 on the wire (uint16)
