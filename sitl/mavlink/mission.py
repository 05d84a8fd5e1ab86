"""Mission protocol, vehicle side (sans-I/O): upload, download and clear of mission, fence and rally lists.

Protocol (mavlink.io mission microservice; PX4 ``src/modules/mavlink/mavlink_mission.cpp``):

- upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) <- MISSION_ITEM_INT ... -> MISSION_ACK; a client that
  answers with the legacy float MISSION_ITEM is served with legacy MISSION_REQUEST from then on;
- download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST(seq) -> the item as
  MISSION_ITEM_INT / MISSION_ITEM; the client's MISSION_ACK ends it; an empty list is just ``MISSION_COUNT 0``
  (QGC downloads all three types on connect);
- MISSION_CLEAR_ALL (type or 255 = all) -> MISSION_ACK ACCEPTED;
- retries: an unanswered request is repeated every ``MISSION_RETRY_TIMEOUT_US`` (0.25 s) and the transfer is
  abandoned after ``MISSION_PROTOCOL_TIMEOUT_US`` (5 s) without progress, as PX4 does; duplicates of items
  already received (client retries) are answered by requesting the next missing item again;
- items are validated (frame for their command, supported command) and a rejected upload leaves the stored list
  unchanged; a committed list is handed to ``VehicleCommands.mission_changed``.

Global coordinates are stored as MISSION_ITEM_INT does (degE7 integers); float MISSION_ITEMs are converted.

Out-of-range items (latitude beyond ±90°, longitude beyond ±180°, a non-finite or beyond ±10 km altitude, a
non-finite position) are ACKed as PX4 v1.16 ACKs them, but each carries a ``problem`` and the flight stack
refuses to start such a mission ("Mission start denied! No valid mission"), where PX4 arms and climbs. Every
stored item can be downloaded: a float MISSION_ITEM whose position does not fit MISSION_ITEM_INT (latitude
1e9, NaN) is stored clamped to the int32 range (NaN as 0), its ``problem`` recording the value it came with.
Unknown frames are refused at upload (MAV_MISSION_UNSUPPORTED_FRAME), as PX4 refuses them.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

from sitl.mavlink.outbox import Out
from sitl.mavlink.protocol import constants as C
from uwbproto import mavlink as M
from uwbproto.dialect import uwb as dialect

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_UNSUPPORTED_FRAME = 2
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_NO_SPACE = 4
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_DENIED = 14
MAV_MISSION_OPERATION_CANCELLED = 15

MAX_ITEMS = {M.MISSION_TYPE_MISSION: 2000, M.MISSION_TYPE_FENCE: 256, M.MISSION_TYPE_RALLY: 32}
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # GLOBAL, GLOBAL_RELATIVE_ALT, *_INT, TERRAIN_ALT(_INT)
MISSION_FRAME = 2  # MAV_FRAME_MISSION: non-positional items
LOCAL_FRAMES = frozenset({1, 7, 8, 9})

# Commands accepted per list type: navigation, DO_ and CONDITION_ items PX4 v1.16 runs on a multicopter and the
# ones MAVSDK 4.1 / QGC emit (waypoints, takeoff, land, RTL, loiter, delay, speed, jump, ROI, gimbal, camera).
MISSION_COMMANDS = frozenset({
    16, 17, 18, 19, 20, 21, 22, 84, 85, 93, 112, 113, 114, 115, 176, 177, 178, 179, 183, 184, 189, 194, 195, 196,
    197, 200, 201, 202, 203, 205, 206, 208, 211, 214, 216, 217, 220, 221, 222, 223, 530, 531, 1000, 1001, 2000,
    2001, 2003, 2004, 2500, 2501, 2502, 2503, 2504, 2505, 3000, 4000, 4001, 5000, 5001, 5002, 5003, 5004,
})
FENCE_COMMANDS = frozenset({5000, 5001, 5002, 5003, 5004})
RALLY_COMMANDS = frozenset({5100})
#: navigation commands whose x/y/z are a position the vehicle flies to (checked for range)
POSITION_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 84, 85})
ALTITUDE_LIMIT_M = 10_000.0   # |z| beyond this (relative, AMSL or local) is no altitude a quadrocopter flies
LOCAL_LIMIT_M = 1_000_000.0   # |x|, |y| of a local-frame item
INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored item in MISSION_ITEM_INT form (x/y degE7 for global frames, metres for local ones)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int | float
    y: int | float
    z: float
    mission_type: int = 0
    problem: str = ""  # why this item cannot be flown ("" = fine); a mission with one is never started

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7 if self.frame in GLOBAL_FRAMES else math.nan

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7 if self.frame in GLOBAL_FRAMES else math.nan


def _degE7(v: float) -> int:
    """A float degree value as the MISSION_ITEM_INT integer, clamped to int32 (NaN: 0)."""
    if not math.isfinite(v):
        return 0 if math.isnan(v) else (INT32_MAX if v > 0 else INT32_MIN)
    return max(INT32_MIN, min(INT32_MAX, int(round(v * 1e7))))


def range_problem(command: int, frame: int, lat_deg: float, lon_deg: float, x: float, y: float, z: float,
                  mission_type: int = 0) -> str:
    """Why a mission item's position cannot be flown ("" if it can): the values as they arrived."""
    if mission_type != M.MISSION_TYPE_MISSION or command not in POSITION_COMMANDS:
        return ""
    if frame in GLOBAL_FRAMES:
        if not (math.isfinite(lat_deg) and abs(lat_deg) <= 90.0):
            return f"latitude {lat_deg:g} deg out of range"
        if not (math.isfinite(lon_deg) and abs(lon_deg) <= 180.0):
            return f"longitude {lon_deg:g} deg out of range"
    elif frame in LOCAL_FRAMES:
        if not (math.isfinite(x) and math.isfinite(y) and abs(x) <= LOCAL_LIMIT_M and abs(y) <= LOCAL_LIMIT_M):
            return f"local position ({x:g}, {y:g}) m out of range"
    if command != 21 and not (math.isfinite(z) and abs(z) <= ALTITUDE_LIMIT_M):  # NAV_LAND may omit z
        return f"altitude {z:g} m out of range"
    return ""


def _item_from_msg(msg: Any, mission_type: int) -> MissionItem:
    is_int = msg.get_type() == "MISSION_ITEM_INT"
    x, y = msg.x, msg.y
    frame, command = int(msg.frame), int(msg.command)
    if frame in GLOBAL_FRAMES:
        lat, lon = (x * 1e-7, y * 1e-7) if is_int else (float(x), float(y))
        if not is_int:
            x, y = _degE7(x), _degE7(y)
    else:
        lat = lon = math.nan
    problem = range_problem(command, frame, lat, lon, float(msg.x), float(msg.y), float(msg.z), mission_type)
    return MissionItem(int(msg.seq), frame, command, int(msg.current), int(msg.autocontinue),
                       msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z, mission_type, problem)


def validate_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT for one item (ACCEPTED if fine)."""
    allowed = {M.MISSION_TYPE_MISSION: MISSION_COMMANDS, M.MISSION_TYPE_FENCE: FENCE_COMMANDS,
               M.MISSION_TYPE_RALLY: RALLY_COMMANDS}.get(item.mission_type, frozenset())
    if item.command not in allowed:
        return MAV_MISSION_UNSUPPORTED
    if item.frame not in GLOBAL_FRAMES | LOCAL_FRAMES | {MISSION_FRAME}:
        return MAV_MISSION_UNSUPPORTED_FRAME
    return MAV_MISSION_ACCEPTED


def opaque_id(items: tuple[MissionItem, ...]) -> int:
    """A checksum of a list (MISSION_COUNT/ACK ``opaque_id``, MISSION_CURRENT ``mission_id``); 0 when empty."""
    if not items:
        return 0
    crc = 0
    for it in items:
        crc = zlib.crc32(struct.pack("<HHBBffffddf", it.command, it.seq, it.frame, it.autocontinue, it.param1,
                                     it.param2, it.param3, it.param4, float(it.x), float(it.y), it.z), crc)
    return crc or 1


@dataclass(slots=True)
class _Upload:
    link: str
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    use_int: bool = True
    last_request_us: int = 0
    last_progress_us: int = 0


@dataclass(slots=True)
class _Download:
    link: str
    sysid: int
    compid: int
    mission_type: int
    last_activity_us: int = 0


class MissionService:
    """Mission microservice: ``on_message(rec, link, now_us)``, ``on_tick(now_us)``, both -> ``list[Out]``."""

    HANDLED = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                         "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                         "MISSION_SET_CURRENT"})

    def __init__(self, system_id: int, component_id: int = M.AUTOPILOT_COMPONENT_ID, vehicle: Any = None) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.vehicle = vehicle
        self.lists: dict[int, tuple[MissionItem, ...]] = {t: () for t in MAX_ITEMS}
        self._upload: _Upload | None = None
        self._downloads: dict[tuple[str, int, int], _Download] = {}

    # ------------------------------------------------------------------------------------------ accessors
    def items(self, mission_type: int = M.MISSION_TYPE_MISSION) -> tuple[MissionItem, ...]:
        return self.lists[mission_type]

    def count(self, mission_type: int = M.MISSION_TYPE_MISSION) -> int:
        return len(self.lists[mission_type])

    def opaque_id(self, mission_type: int = M.MISSION_TYPE_MISSION) -> int:
        return opaque_id(self.lists[mission_type])

    # ------------------------------------------------------------------------------------------- messages
    def _ack(self, link: str, sysid: int, compid: int, result: int, mission_type: int) -> Out:
        return Out(link, msg=dialect.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def _request(self, up: _Upload, seq: int) -> Out:
        cls = dialect.MAVLink_mission_request_int_message if up.use_int else dialect.MAVLink_mission_request_message
        return Out(up.link, msg=cls(up.sysid, up.compid, seq, up.mission_type))

    def _item_out(self, link: str, sysid: int, compid: int, it: MissionItem, as_int: bool) -> Out:
        if as_int:
            msg = dialect.MAVLink_mission_item_int_message(
                sysid, compid, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, int(it.x), int(it.y), it.z, it.mission_type)
        else:
            x = it.x * 1e-7 if it.frame in GLOBAL_FRAMES else float(it.x)
            y = it.y * 1e-7 if it.frame in GLOBAL_FRAMES else float(it.y)
            msg = dialect.MAVLink_mission_item_message(
                sysid, compid, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, x, y, it.z, it.mission_type)
        return Out(link, msg=msg)

    def _commit(self, mission_type: int, items: tuple[MissionItem, ...], now_us: int) -> None:
        self.lists[mission_type] = items
        if self.vehicle is not None:
            self.vehicle.mission_changed(mission_type, items, now_us)

    # --------------------------------------------------------------------------------------------------
    def on_message(self, rec: Any, link: str, now_us: int) -> list[Out]:
        msg = rec.msg
        kind = msg.get_type()
        if kind not in self.HANDLED:
            return []
        if getattr(msg, "target_system", 0) != self.system_id or getattr(
                msg, "target_component", 0) not in (self.component_id, 0):
            return []
        sysid, compid = rec.sysid, rec.compid
        mtype = int(getattr(msg, "mission_type", 0))
        if kind == "MISSION_SET_CURRENT":
            if self.vehicle is not None:
                self.vehicle.set_mission_current(int(msg.seq), now_us)
            return []
        if kind != "MISSION_ACK" and mtype not in self.lists and not (kind == "MISSION_CLEAR_ALL" and mtype == 255):
            return [self._ack(link, sysid, compid, MAV_MISSION_UNSUPPORTED, mtype)]

        if kind == "MISSION_COUNT":
            if msg.count > MAX_ITEMS[mtype]:
                return [self._ack(link, sysid, compid, MAV_MISSION_NO_SPACE, mtype)]
            if msg.count == 0:
                self._upload = None
                self._commit(mtype, (), now_us)
                return [self._ack(link, sysid, compid, MAV_MISSION_ACCEPTED, mtype)]
            self._upload = _Upload(link, sysid, compid, mtype, int(msg.count), last_request_us=now_us,
                                   last_progress_us=now_us)
            return [self._request(self._upload, 0)]

        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._upload
            if up is None or (sysid, compid, mtype) != (up.sysid, up.compid, up.mission_type):
                return [self._ack(link, sysid, compid, MAV_MISSION_DENIED if up else MAV_MISSION_ERROR, mtype)]
            up.use_int = kind == "MISSION_ITEM_INT"
            expected = len(up.items)
            if msg.seq != expected:
                if msg.seq < expected:  # a retry of an item we already have: ask again for the missing one
                    up.last_request_us = now_us
                    return [self._request(up, expected)]
                return [self._ack(link, sysid, compid, MAV_MISSION_INVALID_SEQUENCE, mtype)]
            item = _item_from_msg(msg, mtype)
            verdict = validate_item(item)
            if verdict != MAV_MISSION_ACCEPTED:
                self._upload = None
                return [self._ack(link, sysid, compid, verdict, mtype)]
            up.items.append(item)
            up.last_progress_us = up.last_request_us = now_us
            if len(up.items) < up.count:
                return [self._request(up, len(up.items))]
            self._upload = None
            self._commit(mtype, tuple(up.items), now_us)
            return [self._ack(link, sysid, compid, MAV_MISSION_ACCEPTED, mtype)]

        if kind == "MISSION_REQUEST_LIST":
            items = self.lists[mtype]
            if items:
                self._downloads[(link, sysid, compid)] = _Download(link, sysid, compid, mtype, now_us)
            return [Out(link, msg=dialect.MAVLink_mission_count_message(sysid, compid, len(items), mtype))]

        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.lists[mtype]
            if not 0 <= msg.seq < len(items):
                return [self._ack(link, sysid, compid, MAV_MISSION_INVALID_SEQUENCE, mtype)]
            dl = self._downloads.get((link, sysid, compid))
            if dl is not None:
                dl.last_activity_us = now_us
            return [self._item_out(link, sysid, compid, items[msg.seq], kind == "MISSION_REQUEST_INT")]

        if kind == "MISSION_ACK":
            self._downloads.pop((link, sysid, compid), None)
            return []

        # MISSION_CLEAR_ALL
        types = list(self.lists) if mtype == M.MISSION_TYPE_ALL else [mtype]
        for t in types:
            self._commit(t, (), now_us)
        return [self._ack(link, sysid, compid, MAV_MISSION_ACCEPTED, mtype)]

    @property
    def busy(self) -> bool:
        """Whether :meth:`on_tick` has anything to do (an upload or download under way)."""
        return self._upload is not None or bool(self._downloads)

    def on_tick(self, now_us: int) -> list[Out]:
        out: list[Out] = []
        up = self._upload
        if up is not None:
            if now_us - up.last_progress_us >= C.MISSION_PROTOCOL_TIMEOUT_US:
                self._upload = None
                out.append(self._ack(up.link, up.sysid, up.compid, MAV_MISSION_OPERATION_CANCELLED, up.mission_type))
            elif now_us - up.last_request_us >= C.MISSION_RETRY_TIMEOUT_US:
                up.last_request_us = now_us
                out.append(self._request(up, len(up.items)))
        for key, dl in list(self._downloads.items()):
            if now_us - dl.last_activity_us >= C.MISSION_PROTOCOL_TIMEOUT_US:
                del self._downloads[key]
        return out

    @property
    def uploading(self) -> bool:
        return self._upload is not None
