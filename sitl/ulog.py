"""PX4's ULog flight-log format: a writer, and the vehicle logger that writes one ``.ulg`` per armed period.

:class:`ULogWriter` writes the format as PX4's "ULog File Format" documentation defines it (version 1): the
16-byte file header (magic ``ULog\\x01\\x12\\x35``, version, start time µs), the flag-bits message (no
compatible/incompatible flags, no appended data), then the definitions — message formats (``F``), information
(``I``) and parameters (``P``) — and the data section: subscriptions (``A``), data (``D``), logged strings (``L``)
and sync markers (``S``). Every message is ``uint16 size, uint8 type, payload`` little-endian; data payloads are
the packed fields of their format (no padding: every field is declared).

:class:`VehicleLogger` is the file-I/O shell fed by :meth:`sitl.runner.SitlInstance.step`: like PX4's logger with
its default ``SDLOG_MODE`` (from arming until disarming) it opens ``log_NNN.ulg`` in its folder when the vehicle
arms and closes it when it disarms, logging the default topics the emulated vehicle has, in PX4's frames (local
NED, body FRD) and at PX4's default logging intervals or slower (``logged_topics.cpp``):

=========================  ==========  ==================================================================
topic                      interval    content
=========================  ==========  ==================================================================
vehicle_local_position     100 ms      estimate x/y/z, vx/vy/vz, ax/ay/az (NED, m), heading, reference
vehicle_attitude           50 ms       estimate quaternion FRD→NED (w, x, y, z)
sensor_combined            10 ms       gyro (rad/s) and accelerometer (m/s²), body FRD
actuator_outputs           100 ms      motor commands, normalised 0..1 (SITL outputs are not PWM)
vehicle_status             on change   arming_state, nav_state, failsafe, system id — at least once a second
=========================  ==========  ==================================================================

The header carries the vehicle's whole parameter table (``P``: INT32 as ``int32_t``, REAL32 as ``float``) and the
information ``sys_name``, ``ver_hw``, ``ver_sw``, ``ver_sw_release``, ``sys_uuid``. ``closed_logs()`` and
``erase()`` serve MAVLink's log protocol (:mod:`sitl.mavlink.log_service`).
"""

from __future__ import annotations

import logging
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from uwbproto import frames

log = logging.getLogger("sitl.ulog")

__all__ = ["ULOG_MAGIC", "ULogWriter", "VehicleLogger", "LOGGED_TOPICS", "px4_nav_state"]

ULOG_MAGIC = b"ULog\x01\x12\x35"
ULOG_VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
_TYPE_CODES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
               "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}
_FIELD = re.compile(r"^([a-z0-9_]+)(?:\[(\d+)\])?$")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_MAX_PAYLOAD = 0xFFFF


def _message(msg_type: bytes, payload: bytes) -> bytes:
    if len(payload) > _MAX_PAYLOAD:
        raise ValueError(f"ULog message {msg_type!r} too long: {len(payload)} bytes > {_MAX_PAYLOAD}")
    return struct.pack("<HB", len(payload), msg_type[0]) + payload


def _key_value(ctype: str, name: str, value: Any) -> tuple[str, bytes]:
    """(``"type name"`` key, packed value) of an information or parameter message."""
    if not _NAME.match(name):
        raise ValueError(f"ULog key name {name!r} is not an identifier")
    if ctype == "char":
        raw = value.encode("utf-8") if isinstance(value, str) else bytes(value)
        return f"char[{len(raw)}] {name}", raw
    code = _TYPE_CODES.get(ctype)
    if code is None or code == "c":
        raise ValueError(f"unknown ULog type {ctype!r}")
    return f"{ctype} {name}", struct.pack("<" + code, value)


@dataclass(frozen=True, slots=True)
class _Format:
    name: str
    struct: struct.Struct


class ULogWriter:
    """Writes one ULog file to a binary stream. Definitions (:meth:`add_format`, :meth:`add_info`,
    :meth:`add_parameter`) must come before the first :meth:`subscribe`; :meth:`write` packs one sample.

    ``fields`` of a format are ``(type, name)`` pairs with ULog types (``"float"``, ``"uint64_t"``,
    ``"float[3]"``, ``"bool"``, ...); the first must be ``("uint64_t", "timestamp")`` (µs, vehicle time).
    """

    def __init__(self, fp: BinaryIO, start_us: int) -> None:
        if start_us < 0:
            raise ValueError(f"start_us must be >= 0, got {start_us}")
        self.fp = fp
        self._formats: dict[str, _Format] = {}
        self._subs: dict[int, _Format] = {}
        self._in_data = False
        fp.write(ULOG_MAGIC + bytes((ULOG_VERSION,)) + struct.pack("<Q", int(start_us)))
        # flag bits: compat_flags[8], incompat_flags[8] (none: no appended data), appended_offsets[3]
        fp.write(_message(b"B", bytes(16) + bytes(24)))

    def _definition(self, what: str) -> None:
        if self._in_data:
            raise RuntimeError(f"ULog {what} after the data section started (subscribe) is not allowed")

    def add_format(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        self._definition("format")
        if not _NAME.match(name) or name in self._formats:
            raise ValueError(f"bad or duplicate ULog format name {name!r}")
        if not fields or tuple(fields[0]) != ("uint64_t", "timestamp"):
            raise ValueError(f"format {name}: the first field must be ('uint64_t', 'timestamp')")
        code = "<"
        for ctype, fname in fields:
            m = _FIELD.match(ctype)
            if m is None or m.group(1) not in _TYPE_CODES or not _NAME.match(fname):
                raise ValueError(f"format {name}: bad field {ctype!r} {fname!r}")
            n = int(m.group(2) or 1)
            code += f"{n}s" if m.group(1) == "char" else _TYPE_CODES[m.group(1)] * n
        text = name + ":" + "".join(f"{t} {f};" for t, f in fields)
        self.fp.write(_message(b"F", text.encode("ascii")))
        self._formats[name] = _Format(name, struct.Struct(code))

    def add_info(self, ctype: str, name: str, value: Any) -> None:
        self._definition("information")
        key, raw = _key_value(ctype, name, value)
        kb = key.encode("ascii")
        self.fp.write(_message(b"I", bytes((len(kb),)) + kb + raw))

    def add_parameter(self, name: str, value: float | int, *, is_int: bool) -> None:
        """A parameter in the header (``int32_t`` or ``float``, as PX4 logs them)."""
        self._definition("parameter")
        if len(name) > 16:
            raise ValueError(f"PX4 parameter names have at most 16 characters: {name!r}")
        key, raw = _key_value("int32_t" if is_int else "float", name, int(value) if is_int else float(value))
        kb = key.encode("ascii")
        self.fp.write(_message(b"P", bytes((len(kb),)) + kb + raw))

    def subscribe(self, name: str, multi_id: int = 0) -> int:
        """Start logging format ``name`` (instance ``multi_id``); returns the msg_id for :meth:`write`."""
        fmt = self._formats.get(name)
        if fmt is None:
            raise KeyError(f"no ULog format {name!r}")
        self._in_data = True
        msg_id = len(self._subs)
        self._subs[msg_id] = fmt
        self.fp.write(_message(b"A", struct.pack("<BH", int(multi_id), msg_id) + name.encode("ascii")))
        return msg_id

    def write(self, msg_id: int, values: Sequence[Any]) -> None:
        """One sample: ``values`` flattened in field order (arrays element by element), timestamp first."""
        fmt = self._subs[msg_id]
        self.fp.write(_message(b"D", struct.pack("<H", msg_id) + fmt.struct.pack(*values)))

    def log_string(self, level: int, t_us: int, text: str) -> None:
        """A logged string (``L``; level '0'..'7' as syslog, e.g. 6 = info) at vehicle time ``t_us``."""
        self._in_data = True
        self.fp.write(_message(b"L", struct.pack("<BQ", 0x30 + int(level), int(t_us)) + text.encode("utf-8")))

    def sync(self) -> None:
        self._in_data = True
        self.fp.write(_message(b"S", SYNC_MAGIC))


# ------------------------------------------------------------------------------------------- the vehicle logger
#: PX4 ``vehicle_status.nav_state`` of a (main mode, sub mode) pair of the custom mode
_NAV_STATE = {(1, 0): 0, (2, 0): 1, (3, 0): 2, (3, 1): 2, (3, 2): 2, (4, 4): 3, (4, 3): 4, (4, 5): 5,
              (5, 0): 10, (6, 0): 14, (7, 0): 15, (4, 2): 17, (4, 6): 18, (4, 8): 19, (4, 9): 20}
_NAV_STATE_UNKNOWN = 255


def px4_nav_state(main_mode: int, sub_mode: int) -> int:
    """PX4's ``nav_state`` for a custom mode (255 for combinations PX4 has no navigation state for)."""
    return _NAV_STATE.get((int(main_mode), int(sub_mode)), _NAV_STATE_UNKNOWN)


#: (topic, logging interval µs (0: on change), ULog fields)
LOGGED_TOPICS: tuple[tuple[str, int, tuple[tuple[str, str], ...]], ...] = (
    ("vehicle_local_position", 100_000, (
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("bool", "xy_valid"), ("bool", "z_valid"),
        ("bool", "v_xy_valid"), ("bool", "v_z_valid"), ("float", "x"), ("float", "y"), ("float", "z"),
        ("float", "vx"), ("float", "vy"), ("float", "vz"), ("float", "ax"), ("float", "ay"), ("float", "az"),
        ("float", "heading"), ("bool", "xy_global"), ("bool", "z_global"), ("double", "ref_lat"),
        ("double", "ref_lon"), ("float", "ref_alt"), ("float", "dist_bottom"), ("float", "eph"), ("float", "epv"))),
    ("vehicle_attitude", 50_000, (
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float[4]", "q"))),
    ("sensor_combined", 10_000, (
        ("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("uint32_t", "gyro_integral_dt"),
        ("int32_t", "accelerometer_timestamp_relative"), ("float[3]", "accelerometer_m_s2"),
        ("uint32_t", "accelerometer_integral_dt"))),
    ("actuator_outputs", 100_000, (
        ("uint64_t", "timestamp"), ("uint32_t", "noutputs"), ("float[16]", "output"))),
    ("vehicle_status", 0, (
        ("uint64_t", "timestamp"), ("uint64_t", "armed_time"), ("uint8_t", "arming_state"),
        ("uint8_t", "nav_state"), ("bool", "failsafe"), ("uint8_t", "system_type"), ("uint8_t", "system_id"),
        ("uint8_t", "component_id"))),
)
_STATUS_MAX_INTERVAL_US = 1_000_000
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2


class _Params(Protocol):
    @property
    def names(self) -> list[str]: ...
    def get(self, name: str) -> float | int: ...
    def spec(self, name: str) -> Any: ...


class VehicleLogger:
    """One ``log_NNN.ulg`` per armed period in ``log_dir`` (created if missing); numbering continues after the
    logs already there, so a restarted vehicle never overwrites one. Fed once per physics step by
    :meth:`on_step` with the flight stack (``cmdr.armed`` and ``snapshot(t_us)``); the snapshot is only taken when
    a topic is due. A file that cannot be written stops logging (counted in ``errors``), never the vehicle."""

    def __init__(self, log_dir: str | Path, params: _Params, *, sys_name: str = "PX4", ver_hw: str = "PX4_SITL",
                 ver_sw: str = "uwb-sitl", system_id: int = 1) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.params = params
        self.info = {"sys_name": sys_name, "ver_hw": ver_hw, "ver_sw": ver_sw}
        self.system_id = int(system_id)
        self.errors = 0
        self.last_error = ""
        self._fp: BinaryIO | None = None
        self._writer: ULogWriter | None = None
        self._path: Path | None = None
        self._ids: dict[str, int] = {}
        self._next_us: dict[str, int] = {}
        self._status_key: tuple | None = None
        self._armed_time_us = 0
        self.written: list[Path] = []

    # ------------------------------------------------------------------------------------------- files
    def _next_index(self) -> int:
        nums = [int(m.group(1)) for p in self.log_dir.glob("log_*.ulg") if (m := re.match(r"log_(\d+)\.ulg$", p.name))]
        return max(nums, default=-1) + 1

    @property
    def current(self) -> Path | None:
        """The log being written (None while disarmed)."""
        return self._path

    def closed_logs(self) -> list[Path]:
        """The finished logs in the folder, oldest first (the one being written is not listed)."""
        paths = sorted(self.log_dir.glob("log_*.ulg"), key=lambda p: (len(p.name), p.name))
        return [p for p in paths if p != self._path]

    def erase(self) -> int:
        """Delete every finished log (MAVLink LOG_ERASE); returns how many were deleted."""
        n = 0
        for p in self.closed_logs():
            try:
                p.unlink()
                n += 1
            except OSError as err:
                self._error(f"erase {p.name}: {err}")
        return n

    def _error(self, text: str) -> None:
        self.errors += 1
        self.last_error = text
        log.warning("ULog logger: %s", text)

    def _open(self, t_us: int) -> None:
        path = self.log_dir / f"log_{self._next_index():03d}.ulg"
        fp = open(path, "wb")  # noqa: SIM115 - held open for the armed period, closed in close()
        w = ULogWriter(fp, t_us)
        w.add_info("char", "sys_name", self.info["sys_name"])
        w.add_info("char", "ver_hw", self.info["ver_hw"])
        w.add_info("char", "ver_sw", self.info["ver_sw"])
        w.add_info("uint32_t", "ver_sw_release", 0x01100000)  # v1.16.0, development build type
        w.add_info("char", "sys_uuid", f"uwb-sitl-{self.system_id:03d}")
        w.add_info("char", "sys_toolchain", "python")
        for name in self.params.names:
            w.add_parameter(name, self.params.get(name), is_int=self.params.spec(name).ptype == "INT32")
        for topic, _interval, fields in LOGGED_TOPICS:
            w.add_format(topic, fields)
        self._ids = {topic: w.subscribe(topic) for topic, _i, _f in LOGGED_TOPICS}
        self._next_us = {topic: t_us for topic, _i, _f in LOGGED_TOPICS}
        self._status_key = None
        self._armed_time_us = t_us
        w.log_string(6, t_us, f"logging: opening log file {path.name}")
        self._fp, self._writer, self._path = fp, w, path
        log.info("ULog: writing %s", path)

    def close(self) -> Path | None:
        """Close the log being written (disarm or shutdown); returns its path."""
        fp, path = self._fp, self._path
        self._fp = self._writer = self._path = None
        if fp is None:
            return None
        try:
            fp.close()
        except OSError as err:
            self._error(f"close {path}: {err}")
        if path is not None:
            self.written.append(path)
        return path

    # -------------------------------------------------------------------------------------------- feed
    def on_step(self, t_us: int, stack: Any) -> None:
        """Called after every physics step with the flight stack."""
        armed = bool(stack.cmdr.armed)
        try:
            if armed and self._writer is None:
                self._open(t_us)
            w = self._writer
            if w is None:
                return
            if not any(t_us >= nxt for nxt in self._next_us.values()) and armed:
                return
            self._write(w, t_us, stack.snapshot(t_us), force_status=not armed)
            if not armed:
                w.log_string(6, t_us, "logging: closing log file")
                self.close()
        except Exception as err:  # noqa: BLE001 - a log that cannot be written never stops the vehicle
            self._error(f"{type(err).__name__}: {err}")
            if self._fp is not None:
                self.close()

    def _write(self, w: ULogWriter, t: int, s: Any, *, force_status: bool) -> None:
        due = {k for k, nxt in self._next_us.items() if t >= nxt}
        for topic, interval, _f in LOGGED_TOPICS:
            if topic in due and interval:
                self._next_us[topic] = max(self._next_us[topic] + interval, t)
        ids = self._ids
        if "vehicle_local_position" in due:
            p, v, a = (frames.enu_to_ned(s.position_enu_m), frames.enu_to_ned(s.velocity_enu_m_s),
                       frames.enu_to_ned(s.acceleration_enu_m_s2))
            o = s.origin
            w.write(ids["vehicle_local_position"], (
                t, t, s.position_valid, s.position_valid, s.velocity_valid, s.velocity_valid, *p, *v, *a,
                frames.yaw_enu_to_ned(frames.yaw_enu_from_quat(s.q_enu_flu)), o is not None, o is not None,
                o.lat_deg if o else float("nan"), o.lon_deg if o else float("nan"),
                o.alt_amsl_m if o else float("nan"), s.distance_to_ground_m, s.eph_m, s.epv_m))
        if "vehicle_attitude" in due:
            w.write(ids["vehicle_attitude"], (t, t, *frames.quat_enu_flu_to_ned_frd(s.q_enu_flu)))
        if "sensor_combined" in due and s.imu is not None:
            imu = s.imu
            w.write(ids["sensor_combined"], (int(imu.t_us), *frames.flu_to_frd(imu.gyro_rad_s), 0, 0,
                                             *frames.flu_to_frd(imu.accel_m_s2), 0))
        if "actuator_outputs" in due:
            u = list(s.actuator_outputs)[:16]
            w.write(ids["actuator_outputs"], (t, len(u), *u, *([0.0] * (16 - len(u)))))
        key = (bool(s.armed), px4_nav_state(s.main_mode, s.sub_mode), bool(s.failsafe))
        nxt = self._next_us["vehicle_status"]
        if force_status or key != self._status_key or t >= nxt:
            self._status_key = key
            self._next_us["vehicle_status"] = t + _STATUS_MAX_INTERVAL_US
            w.write(ids["vehicle_status"], (t, self._armed_time_us,
                                            ARMING_STATE_ARMED if key[0] else ARMING_STATE_DISARMED, key[1], key[2],
                                            2, self.system_id, 1))
