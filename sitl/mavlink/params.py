"""PX4 v1.16 parameter table and the MAVLink parameter service (sans-I/O).

:class:`ParameterTable` is the single store the flight stack reads (typed getters, change notifications). It is
loaded from ``data/px4_v1_16_params.tsv`` (all 916 parameters of the v1.16.0 SIH capture with their types and
fresh-boot defaults; PX4 metadata ranges for the subset the flight stack reads, see ``data/derive_params.py``).

:class:`ParamService` speaks PX4's flavour of the classic parameter protocol (PX4
``src/modules/mavlink/mavlink_parameters.cpp``; observed on PX4 v1.16.0 SITL with SIH, ``data/README.md``):

- bytewise encoding: an INT32 travels as its 4 raw bytes in the float field (``PARAM_ENCODE_BYTEWISE``);
- stable indices: alphabetical (byte order), ``param_count`` constant (916 for the full table);
- PARAM_REQUEST_LIST streams every parameter at about 1 kHz, then ``_HASH_CHECK`` (index 65535, UINT32, a CRC32
  over names and values); PARAM_SET ``_HASH_CHECK`` stops a running stream (QGC's cache trick);
- PARAM_REQUEST_READ by name (index -1, also ``_HASH_CHECK``) or by index; unknown names get no answer;
- PARAM_SET (target system must be ours, component ours or 0): the new value is echoed as PARAM_VALUE with the
  same type and bit-identical value on the requesting link and on every other link (PX4 broadcasts changes);
  unknown name or type mismatch: no PARAM_VALUE, a STATUSTEXT worded like PX4's ``[pm]`` messages;
  **out of range** (project rule, PX4 itself would accept): the *current* value is echoed, so MAVSDK/QGC see the
  set fail, plus a STATUSTEXT;
- changes made by the flight stack (``table.set``) are broadcast as PARAM_VALUE on every link.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sitl.mavlink.outbox import ALL_LINKS, Out
from sitl.mavlink.protocol.constants import PARAM_HASH_CHECK_INDEX, PARAM_HASH_CHECK_NAME, PARAM_LIST_INTERVAL_US
from uwbproto.dialect import uwb as dialect
from uwbproto.mavlink import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_UINT32, MavSeverity

DATA_FILE = Path(__file__).resolve().parent / "data" / "px4_v1_16_params.tsv"
# Parameters PX4 marks volatile (excluded from the hash). Only COM_FLIGHT_UUID is known from the metadata read
# (commander_params.yaml); PX4's own hash of the capture (1045241811) therefore differs from ours.
VOLATILE = frozenset({"COM_FLIGHT_UUID"})

_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_PARAM_VALUE = struct.Struct("<4sHH16sB")  # wire order of PARAM_VALUE: value, count, index, id, type
PARAM_VALUE_ID = dialect.MAVLINK_MSG_ID_PARAM_VALUE
PARAM_VALUE_CRC_EXTRA = dialect.MAVLink_param_value_message.crc_extra


def float32(x: float) -> float:
    """Round a Python float to the nearest float32 (what PX4 stores)."""
    return _F32.unpack(_F32.pack(x))[0]


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter's metadata: PX4 name, type ``"INT32"``/``"REAL32"``, default, optional range and allowed
    values, and the metadata source of the range."""

    name: str
    ptype: str
    default: float | int
    min: float | None = None
    max: float | None = None
    values: frozenset[int] | None = None
    source: str = ""

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.ptype == "INT32" else MAV_PARAM_TYPE_REAL32

    def check(self, value: float | int) -> str | None:
        """None if ``value`` is acceptable, else the reason."""
        if self.ptype == "INT32":
            if not (-(2**31) <= int(value) < 2**31):
                return "out of int32 range"
        elif not math.isfinite(value):
            return "not finite"
        if self.values is not None and int(value) not in self.values:
            return f"not one of {sorted(self.values)}"
        if self.min is not None and value < self.min:
            return f"below min {self.min:g}"
        if self.max is not None and value > self.max:
            return f"above max {self.max:g}"
        return None


ChangeCallback = Callable[[str, "float | int"], None]


class ParameterTable:
    """The vehicle's parameters (PX4 names, types, defaults) with typed reads and change notifications."""

    def __init__(self, specs: list[ParamSpec]) -> None:
        self._specs = {s.name: s for s in sorted(specs, key=lambda s: s.name.encode())}
        self._names = list(self._specs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float | int] = {}
        for s in self._specs.values():
            bad = s.check(s.default)
            if bad:
                raise ValueError(f"default of {s.name} ({s.default}) {bad}")
            self._values[s.name] = int(s.default) if s.ptype == "INT32" else float32(float(s.default))
        self._subscribers: list[ChangeCallback] = []

    # ------------------------------------------------------------------------------------------ construction
    @classmethod
    def load(cls, path: Path = DATA_FILE, *, overrides: dict[str, float | int] | None = None,
             system_id: int | None = None) -> ParameterTable:
        """Load the committed PX4 v1.16 table; ``system_id`` sets MAV_SYS_ID (instance ``i`` -> ``1 + i``)."""
        specs: list[ParamSpec] = []
        for line in path.read_text().splitlines()[1:]:
            if not line.strip():
                continue
            name, ptype, default, lo, hi, values, source = line.split("\t")
            specs.append(ParamSpec(
                name, ptype, int(default) if ptype == "INT32" else float(default),
                float(lo) if lo else None, float(hi) if hi else None,
                frozenset(int(v) for v in values.split(",")) if values else None, source))
        table = cls(specs)
        for name, value in (overrides or {}).items():
            if not table.set(name, value):
                raise ValueError(f"override {name}={value!r} refused: {table.spec(name).check(value)}")
        if system_id is not None:
            table.set("MAV_SYS_ID", int(system_id))
        return table

    # ----------------------------------------------------------------------------------------------- reading
    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._names)

    @property
    def names(self) -> list[str]:
        """Names in PX4's index order."""
        return list(self._names)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise KeyError(f"no PX4 parameter named {name!r}") from None

    def index_of(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str:
        return self._names[index]

    def get(self, name: str) -> float | int:
        self.spec(name)
        return self._values[name]

    def get_int(self, name: str) -> int:
        if self.spec(name).ptype != "INT32":
            raise TypeError(f"{name} is REAL32, use get_float")
        return int(self._values[name])

    def get_float(self, name: str) -> float:
        if self.spec(name).ptype != "REAL32":
            raise TypeError(f"{name} is INT32, use get_int")
        return float(self._values[name])

    def get_bool(self, name: str) -> bool:
        return self.get_int(name) != 0

    # ----------------------------------------------------------------------------------------------- writing
    def subscribe(self, callback: ChangeCallback) -> Callable[[], None]:
        """Call ``callback(name, value)`` after every change; returns an unsubscribe function."""
        self._subscribers.append(callback)
        return lambda: self._subscribers.remove(callback)

    def set(self, name: str, value: float | int) -> bool:
        """Set a value (validated against type and range); False if refused. Notifies on change only."""
        spec = self.spec(name)
        if spec.ptype == "INT32":
            if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
                return False
            value = int(value)
        else:
            value = float32(float(value))
        if spec.check(value) is not None:
            return False
        old = self._values[name]
        if _same(old, value):
            return True
        self._values[name] = value
        for cb in list(self._subscribers):
            cb(name, value)
        return True

    # ------------------------------------------------------------------------------------------ wire helpers
    def wire_bytes(self, name: str) -> bytes:
        """The 4 bytes of ``param_value`` for ``name`` (bytewise: INT32 as its int bit pattern)."""
        v = self._values[name]
        return _I32.pack(int(v)) if self._specs[name].ptype == "INT32" else _F32.pack(float(v))

    def hash_check(self) -> int:
        """PX4's ``param_hash_check()``: CRC32 (table-driven, no pre/post inversion) over name + value bytes of
        every non-volatile parameter in index order."""
        crc = 0
        for name in self._names:
            if name in VOLATILE:
                continue
            crc = _crc32part(name.encode() + self.wire_bytes(name), crc)
        return crc


def _same(a: float | int, b: float | int) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def _crc32part(data: bytes, crc: int) -> int:
    # zlib.crc32 inverts before and after; PX4's crc32part does not.
    return (~zlib.crc32(data, (~crc) & 0xFFFFFFFF)) & 0xFFFFFFFF


def decode_wire_value(mav_type: int, raw4: bytes) -> float | int:
    """Value of a bytewise-encoded ``param_value`` field."""
    if mav_type in (MAV_PARAM_TYPE_INT32,):
        return _I32.unpack(raw4)[0]
    if mav_type == MAV_PARAM_TYPE_UINT32:
        return _U32.unpack(raw4)[0]
    return _F32.unpack(raw4)[0]


def encode_wire_value(mav_type: int, value: float | int) -> bytes:
    """Inverse of :func:`decode_wire_value`."""
    if mav_type == MAV_PARAM_TYPE_INT32:
        return _I32.pack(int(value))
    if mav_type == MAV_PARAM_TYPE_UINT32:
        return _U32.pack(int(value))
    return _F32.pack(float(value))


def param_value_payload(name: str, raw4: bytes, mav_type: int, count: int, index: int) -> bytes:
    return _PARAM_VALUE.pack(raw4, count & 0xFFFF, index & 0xFFFF, name.encode()[:16], mav_type)


@dataclass(slots=True)
class _ListTransfer:
    next_index: int
    next_due_us: int


class ParamService:
    """MAVLink parameter microservice of the autopilot component (sans-I/O).

    ``on_message(rec, link, now_us) -> list[Out]`` for PARAM_* messages, ``on_tick(now_us) -> list[Out]`` for
    list streaming and broadcasts of local changes.
    """

    HANDLED = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})

    def __init__(self, table: ParameterTable, system_id: int, component_id: int, links: tuple[str, ...]) -> None:
        self.table = table
        self.system_id = system_id
        self.component_id = component_id
        self.links = links
        self._transfers: dict[str, _ListTransfer] = {}
        self._pending_broadcast: list[str] = []
        self._echoing: str | None = None
        table.subscribe(self._on_local_change)

    # ---------------------------------------------------------------------------------------------- helpers
    def _value_out(self, link: str | None, name: str) -> Out:
        t = self.table
        payload = param_value_payload(name, t.wire_bytes(name), t.spec(name).mav_type, len(t), t.index_of(name))
        return Out(link, raw=(PARAM_VALUE_ID, PARAM_VALUE_CRC_EXTRA, payload))

    def _hash_out(self, link: str) -> Out:
        payload = param_value_payload(PARAM_HASH_CHECK_NAME, _U32.pack(self.table.hash_check()),
                                      MAV_PARAM_TYPE_UINT32, len(self.table), PARAM_HASH_CHECK_INDEX)
        return Out(link, raw=(PARAM_VALUE_ID, PARAM_VALUE_CRC_EXTRA, payload))

    def _text(self, link: str, severity: MavSeverity, text: str) -> Out:
        return Out(link, msg=dialect.MAVLink_statustext_message(int(severity), text.encode()[:50]))

    def _on_local_change(self, name: str, _value: float | int) -> None:
        if self._echoing != name:
            self._pending_broadcast.append(name)

    def _for_us(self, msg: object) -> bool:
        return (getattr(msg, "target_system", -1) == self.system_id
                and getattr(msg, "target_component", -1) in (self.component_id, 0))

    # ------------------------------------------------------------------------------------------ microservice
    def on_message(self, rec: object, link: str, now_us: int) -> list[Out]:
        msg = rec.msg  # type: ignore[attr-defined]
        kind = msg.get_type()
        if kind not in self.HANDLED or not self._for_us(msg):
            return []
        if kind == "PARAM_REQUEST_LIST":
            self._transfers[link] = _ListTransfer(0, now_us)
            return self.on_tick(now_us)
        name = _param_id(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index < 0:
                if name == PARAM_HASH_CHECK_NAME:
                    return [self._hash_out(link)]
                return [self._value_out(link, name)] if name in self.table else []
            if msg.param_index < len(self.table):
                return [self._value_out(link, self.table.name_at(msg.param_index))]
            return []
        # PARAM_SET
        if name == PARAM_HASH_CHECK_NAME:
            self._transfers.pop(link, None)
            return []
        if name not in self.table:
            return [self._text(link, MavSeverity.INFO, f"[pm] unknown param: {name}\t")]
        spec = self.table.spec(name)
        if msg.param_type != spec.mav_type:
            return [self._text(link, MavSeverity.INFO, f"[pm] param types mismatch param: {name}\t")]
        raw4 = rec.raw_payload[0:4]  # type: ignore[attr-defined]
        value = decode_wire_value(msg.param_type, raw4)
        self._echoing = name
        try:
            ok = self.table.set(name, value)
        finally:
            self._echoing = None
        if not ok:
            return [self._value_out(link, name),
                    self._text(link, MavSeverity.WARNING, f"[pm] value out of range: {name}\t")]
        return [self._value_out(link, name)] + [self._value_out(lk, name) for lk in self.links if lk != link]

    @property
    def busy(self) -> bool:
        """Whether :meth:`on_tick` has anything to do (a broadcast or a PARAM list transfer under way)."""
        return bool(self._pending_broadcast or self._transfers)

    def on_tick(self, now_us: int) -> list[Out]:
        out: list[Out] = []
        while self._pending_broadcast:
            out.append(self._value_out(ALL_LINKS, self._pending_broadcast.pop(0)))
        n = len(self.table)
        for link, tr in list(self._transfers.items()):
            while tr.next_due_us <= now_us:
                if tr.next_index < n:
                    out.append(self._value_out(link, self.table.name_at(tr.next_index)))
                    tr.next_index += 1
                    tr.next_due_us += PARAM_LIST_INTERVAL_US
                else:
                    out.append(self._hash_out(link))
                    del self._transfers[link]
                    break
        return out

    def streaming(self, link: str) -> bool:
        return link in self._transfers


def _param_id(raw: bytes | str) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]
