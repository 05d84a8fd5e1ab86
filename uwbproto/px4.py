"""PX4 v1.16's custom flight modes: the (main, sub) table, the one mode-name function, HEARTBEAT base_mode.

``HEARTBEAT.custom_mode = main << 16 | sub << 24`` (PX4 ``src/modules/commander/px4_custom_mode.h``). Mode names
are PX4's and QGroundControl's spelling (``"AUTO.LOITER"``); :data:`PX4_MODE_ALIASES` maps the other names people
use (MAVSDK ``FlightMode``, pymavlink ``px4_map``) onto them.
"""

from __future__ import annotations

from enum import IntEnum

from uwbproto import mavlink as M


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
"""PX4 mode name -> (main_mode, sub_mode)."""

PX4_MODE_ALIASES: dict[str, str] = {
    "HOLD": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "TAKEOFF": "AUTO.TAKEOFF", "LAND": "AUTO.LAND",
    "RTL": "AUTO.RTL", "RETURN": "AUTO.RTL", "MISSION": "AUTO.MISSION", "READY": "AUTO.READY",
    "POSITION": "POSCTL", "ALTITUDE": "ALTCTL", "STABILIZE": "STABILIZED", "PRECLAND": "AUTO.PRECLAND",
    "FOLLOWME": "AUTO.FOLLOW_TARGET", "ORBIT": "POSCTL.ORBIT",
}
"""Other names people use for :data:`PX4_MODES` entries."""

_MODE_BY_PAIR = {pair: name for name, pair in PX4_MODES.items()}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def px4_mode_from_custom(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`px4_custom_mode`: ``(main, sub)``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode name of a HEARTBEAT ``custom_mode``.

    ``"UNKNOWN"`` for 0 (no mode reported yet), ``"UNKNOWN(main.sub)"`` for a pair PX4 does not define. For main
    modes without sub modes PX4 leaves the sub byte 0; a non-AUTO main mode with an unknown sub mode is reported
    by its main mode.
    """
    main, sub = px4_mode_from_custom(custom_mode)
    if main == 0:
        return "UNKNOWN"
    name = _MODE_BY_PAIR.get((main, sub))
    if name is None and main != Px4MainMode.AUTO:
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


_AUTO_FLAGS = M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
_MANUAL_STAB = M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED

BASE_MODE_FLAGS_BY_MAIN_MODE: dict[int, int] = {
    Px4MainMode.MANUAL: _MANUAL_STAB,  # MC manual is attitude-stabilised
    Px4MainMode.ALTCTL: _MANUAL_STAB,
    Px4MainMode.POSCTL: _MANUAL_STAB,
    Px4MainMode.AUTO: _AUTO_FLAGS,
    Px4MainMode.ACRO: M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,  # rates only
    Px4MainMode.OFFBOARD: M.MAV_MODE_FLAG_STABILIZE_ENABLED,
    Px4MainMode.STABILIZED: _MANUAL_STAB,
    Px4MainMode.RATTITUDE_LEGACY: _MANUAL_STAB,
}
"""base_mode bits (without CUSTOM and ARMED) per main mode, from PX4 ``HEARTBEAT.hpp`` and the
vehicle_control_mode flags of each nav state of a multicopter. Captured on PX4 v1.16 SITL: AUTO.* 29/157,
OFFBOARD 17/145, POSCTL armed 209."""


def px4_base_mode(main: int, armed: bool) -> int:
    """HEARTBEAT.base_mode PX4 sends for a main mode (CUSTOM_MODE_ENABLED always set)."""
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | BASE_MODE_FLAGS_BY_MAIN_MODE.get(int(main), 0)
    return flags | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
