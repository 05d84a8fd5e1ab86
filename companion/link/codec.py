"""MAVLink framing for the companion: bytes -> frames, payloads -> bytes (sans-I/O, no clock).

The layout of every message (id, CRC_EXTRA, payload struct) comes from the project dialect
(:mod:`uwbproto.dialect.uwb`, pymavlink-generated), but framing and decoding are done here:

- **pre-filtered decoding.** The parser checks header and CRC and hands out raw :class:`Frame` s; only the
  messages the link consumes are unpacked (one ``struct.unpack`` straight into a project dataclass, see
  :mod:`companion.link.vehicle_link`). pymavlink's own parser builds a Python message object, with per-field
  attribute assignment, for every frame — the benchmark (``bench/bench_link.py``) measures the difference.
- **never stalls, never raises.** A bad CRC, an unknown message id or impossible header flags make the parser
  step one byte past the false start and scan again, so garbage that claims a long frame cannot swallow the
  valid frames behind it.
- **datagram mode** (UDP, in-memory pipe): each datagram is parsed on its own; an incomplete frame at its end
  is truncated garbage, not something to wait for. Stream mode (TCP, serial) keeps the tail for the next
  chunk.
- MAVLink 1 and 2 are accepted; frames are sent as MAVLink 2 with trailing payload zeros trimmed. Signed
  frames are accepted without verifying the signature (the companion holds no key; counted in
  ``stats.signed``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, NamedTuple

from uwbproto.dialect import uwb as dialect

try:  # the same C CRC pymavlink uses when present
    import fastcrc

    _mcrf4xx = fastcrc.crc16.mcrf4xx
except ImportError:  # pragma: no cover - exercised only without fastcrc
    _mcrf4xx = None

STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_BUFFER_BYTES = 1 << 16


def _crc_python(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def crc16_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(bytes(data), crc))
    return _crc_python(data, crc)


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """Wire layout of one message: id, name, CRC_EXTRA, full payload size and its ``struct`` (wire order)."""

    msgid: int
    name: str
    crc_extra: int
    size: int
    struct: struct.Struct
    fields: tuple[str, ...]  # wire order (pymavlink ``ordered_fieldnames``); arrays flattened in ``struct``


def _specs() -> dict[int, MessageSpec]:
    out = {}
    for msgid, cls in dialect.mavlink_map.items():
        out[msgid] = MessageSpec(msgid, cls.msgname, cls.crc_extra, cls.unpacker.size, cls.unpacker,
                                 tuple(cls.ordered_fieldnames))
    return out


SPECS: dict[int, MessageSpec] = _specs()
SPEC_BY_NAME: dict[str, MessageSpec] = {s.name: s for s in SPECS.values()}
_CRC_EXTRA = {msgid: s.crc_extra for msgid, s in SPECS.items()}
_SIZE = {msgid: s.size for msgid, s in SPECS.items()}


class Frame(NamedTuple):
    """One valid frame: header fields and the payload zero-extended (or cut) to the message's full size."""

    msgid: int
    sysid: int
    compid: int
    seq: int
    payload: bytes
    version: int
    signed: bool


@dataclass(slots=True)
class ParserStats:
    """What the parser saw; every byte that did not end up in a valid frame is counted somewhere."""

    frames: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    bad_header: int = 0
    truncated: int = 0
    bytes_discarded: int = 0
    signed: int = 0


class FrameParser:
    """Incremental MAVLink 1/2 frame parser that never raises on input and never stalls."""

    def __init__(self) -> None:
        self.stats = ParserStats()
        self._buf = bytearray()

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes, *, datagram: bool = True) -> list[Frame]:
        """Parse ``data``; return every complete valid frame in order (see the module docstring)."""
        st = self.stats
        if datagram:
            if self._buf:
                st.truncated += 1
                st.bytes_discarded += len(self._buf)
                self._buf.clear()
            buf: bytes | bytearray = data
        else:
            self._buf += data
            buf = self._buf
        out: list[Frame] = []
        n = len(buf)
        pos = 0
        crc_extra = _CRC_EXTRA
        sizes = _SIZE
        while pos < n:
            b = buf[pos]
            if b != STX_V2 and b != STX_V1:
                nxt_v2 = buf.find(b"\xfd", pos)
                nxt_v1 = buf.find(b"\xfe", pos)
                if nxt_v2 < 0:
                    nxt = nxt_v1 if nxt_v1 >= 0 else n
                elif nxt_v1 < 0:
                    nxt = nxt_v2
                else:
                    nxt = min(nxt_v1, nxt_v2)
                st.bytes_discarded += nxt - pos
                pos = nxt
                continue
            if b == STX_V2:
                if n - pos < HEADER_LEN_V2:
                    if datagram:
                        st.truncated += 1
                        st.bytes_discarded += 1
                        pos += 1
                        continue
                    break
                plen = buf[pos + 1]
                iflags = buf[pos + 2]
                if iflags & ~IFLAG_SIGNED:
                    st.bad_header += 1
                    st.bytes_discarded += 1
                    pos += 1
                    continue
                signed = iflags & IFLAG_SIGNED
                total = HEADER_LEN_V2 + plen + 2 + (SIGNATURE_LEN if signed else 0)
                hlen = HEADER_LEN_V2
                msgid = buf[pos + 7] | buf[pos + 8] << 8 | buf[pos + 9] << 16
                version = 2
            else:
                if n - pos < HEADER_LEN_V1:
                    if datagram:
                        st.truncated += 1
                        st.bytes_discarded += 1
                        pos += 1
                        continue
                    break
                plen = buf[pos + 1]
                signed = 0
                total = HEADER_LEN_V1 + plen + 2
                hlen = HEADER_LEN_V1
                msgid = buf[pos + 5]
                version = 1
            if n - pos < total:
                if datagram:  # the candidate may be garbage hiding a complete frame behind it
                    st.truncated += 1
                    st.bytes_discarded += 1
                    pos += 1
                    continue
                break
            extra = crc_extra.get(msgid)
            if extra is None:
                st.unknown_id += 1
                st.bytes_discarded += 1
                pos += 1
                continue
            crc_end = pos + hlen + plen
            crc_rx = buf[crc_end] | buf[crc_end + 1] << 8
            body = bytes(buf[pos + 1:crc_end])
            if crc16_mcrf4xx(body + bytes((extra,))) != crc_rx:
                st.bad_crc += 1
                st.bytes_discarded += 1
                pos += 1
                continue
            size = sizes[msgid]
            payload = body[hlen - 1:]
            if plen < size:
                payload += bytes(size - plen)
            elif plen > size:
                payload = payload[:size]
            if signed:
                st.signed += 1
            if version == 2:
                frame = Frame(msgid, buf[pos + 5], buf[pos + 6], buf[pos + 4], payload, 2, bool(signed))
            else:
                frame = Frame(msgid, buf[pos + 3], buf[pos + 4], buf[pos + 2], payload, 1, False)
            out.append(frame)
            st.frames += 1
            pos += total
        if not datagram:
            del self._buf[:pos]
            if len(self._buf) > MAX_BUFFER_BYTES:  # a hard bound all the same
                st.bytes_discarded += len(self._buf)
                self._buf.clear()
        return out


_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class FrameEncoder:
    """Frames payloads as MAVLink 2 from one (sysid, compid) with its own sequence counter."""

    def __init__(self, sysid: int, compid: int) -> None:
        if not (1 <= sysid <= 255 and 0 <= compid <= 255):
            raise ValueError(f"MAVLink system id must be 1..255 and component id 0..255, "
                             f"got {sysid}/{compid}")
        self.sysid = sysid
        self.compid = compid
        self.seq = 0

    def encode(self, spec: MessageSpec, payload: bytes) -> bytes:
        """One MAVLink 2 frame of a full-length ``payload`` of message ``spec``."""
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        header = _V2_HEADER.pack(STX_V2, plen, 0, 0, self.seq, self.sysid, self.compid, spec.msgid & 0xFFFF,
                                 spec.msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = header + payload[:plen]
        return body + _CRC.pack(crc16_mcrf4xx(body[1:] + bytes((spec.crc_extra,))))

    def pack(self, name: str, *values: Any) -> bytes:
        """Encode message ``name`` from its field values in wire order (arrays flattened)."""
        spec = SPEC_BY_NAME[name]
        return self.encode(spec, spec.struct.pack(*values))


def encode_message(msg: Any, sysid: int, compid: int, seq: int = 0) -> bytes:
    """A MAVLink 2 frame of a pymavlink message object (tests and rarely used messages)."""
    mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))
