"""MAVLink framing: bytes in -> messages out, messages in -> bytes out (sans-I/O, no clock).

The payload layout of every message comes from the generated project dialect (``dialect/uwb.py``, pymavlink),
but framing, CRC checking, resynchronisation and signing are done here, so that

- garbage never stalls the stream: a bad CRC, an unknown message id or impossible header flags make the parser
  step one byte past the false start marker and scan again, so a spurious ``0xFD``/``0xFE`` that claims a long
  frame cannot swallow the valid frames behind it (pymavlink's own parser drops the whole claimed length);
- a UDP datagram is parsed on its own (``feed(data, datagram=True)``): an incomplete frame at its end is
  truncated garbage, not something to wait for;
- MAVLink 1 and 2 frames are both accepted; frames are always sent as MAVLink 2 (PX4 ``MAV_PROTO_VER`` 2);
- MAVLink 2 signing (HMAC-SHA256 truncated to 48 bit, per-stream timestamps) is verified and produced here, with
  PX4's rule for unsigned frames while signing is on (only RADIO_STATUS, ADSB_VEHICLE, COLLISION pass);
- the exact 4 payload bytes of every frame are kept (``raw_payload`` of :class:`Received`), which the parameter
  service needs for the bytewise INT32 encoding (a float round trip would quieten signalling-NaN bit patterns).

Units: ``now_us`` is the caller's time in integer microseconds; signing timestamps are MAVLink's 10 µs ticks.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import fastcrc

from uwbproto.dialect import uwb as dialect
from uwbproto.mavlink import SIGNING_NEW_STREAM_WINDOW, SIGNING_UNSIGNED_ALLOWED_MSG_IDS

STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_BUFFER_BYTES = 1 << 16

_mcrf4xx = fastcrc.crc16.mcrf4xx
MESSAGE_CLASSES: dict[int, type] = dict(dialect.mavlink_map)
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_SIG_TS = struct.Struct("<Q")


def crc_x25(data: bytes, crc_extra: int) -> int:
    """MAVLink checksum (CRC-16/MCRF4XX) over ``data`` followed by the message's CRC_EXTRA byte."""
    return _mcrf4xx(bytes(data) + bytes((crc_extra,)), 0xFFFF)


@dataclass(slots=True)
class SigningState:
    """Shared MAVLink 2 signing state of one endpoint (key, our timestamp, the streams we have seen).

    ``timestamp`` counts 10 µs ticks since 2015-01-01; the shell seeds it from the wall clock
    (``initial_timestamp``), the pure code only ever moves it forward (own sends, accepted incoming frames).
    ``accept_unsigned(msgid)`` decides which unsigned frames are let through while signing is on.
    """

    secret_key: bytes
    link_id: int = 0
    timestamp: int = 0
    sign_outgoing: bool = True
    accept_unsigned: Callable[[int], bool] = field(
        default=lambda msgid: msgid in SIGNING_UNSIGNED_ALLOWED_MSG_IDS)
    stream_timestamps: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(self.secret_key)}")

    def next_timestamp(self) -> int:
        self.timestamp += 1
        return self.timestamp

    def signature(self, frame_without_sig: bytes, link_id: int, timestamp: int) -> bytes:
        """13-byte signature block for a frame (header .. CRC)."""
        block = bytes((link_id,)) + _SIG_TS.pack(timestamp)[:6]
        digest = hashlib.sha256(self.secret_key + frame_without_sig + block).digest()[:6]
        return block + digest

    def verify(self, frame: bytes, sysid: int, compid: int) -> bool:
        """Check the signature of a complete signed frame; updates the stream table when it passes."""
        body, block = frame[:-SIGNATURE_LEN], frame[-SIGNATURE_LEN:]
        link_id = block[0]
        timestamp = int.from_bytes(block[1:7], "little")
        expected = hashlib.sha256(self.secret_key + body + block[:7]).digest()[:6]
        if expected != block[7:]:
            return False
        key = (link_id, sysid, compid)
        last = self.stream_timestamps.get(key)
        if last is not None:
            if timestamp <= last:
                return False  # replay or reordering
        elif timestamp + SIGNING_NEW_STREAM_WINDOW < self.timestamp:
            return False  # a "new" stream more than a minute behind us
        self.stream_timestamps[key] = timestamp
        self.timestamp = max(self.timestamp, timestamp)
        return True


@dataclass(slots=True)
class Received:
    """One decoded frame.

    ``msg`` is the pymavlink message object (``msg.get_type()``, fields as attributes); ``raw_payload`` is the
    payload zero-extended to the message's full length (MAVLink 2 trims trailing zeros on the wire).
    """

    msg: Any
    msgid: int
    sysid: int
    compid: int
    seq: int
    signed: bool
    version: int
    raw_payload: bytes


@dataclass(slots=True)
class ParserStats:
    frames: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    bad_flags: int = 0
    bad_signature: int = 0
    unsigned_rejected: int = 0
    decode_errors: int = 0
    truncated: int = 0
    bytes_discarded: int = 0


class MavlinkParser:
    """Incremental MAVLink 1/2 parser that never raises on input and never stalls.

    Parameters
    ----------
    signing : SigningState or None
        When given, incoming frames must carry a valid signature, except those ``signing.accept_unsigned``
        lets through.
    """

    def __init__(self, signing: SigningState | None = None) -> None:
        self.signing = signing
        self.stats = ParserStats()
        self._buf = bytearray()
        self._decoder = dialect.MAVLink(None)  # payload decoding only; it never checks signatures (no key)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes, *, datagram: bool = False) -> list[Received]:
        """Parse ``data``; return every complete valid frame in order.

        With ``datagram=True`` the data is one UDP datagram: leftovers of a previous call are dropped first and
        an incomplete frame at the end is discarded instead of awaited.
        """
        if datagram and self._buf:
            self.stats.truncated += 1
            self.stats.bytes_discarded += len(self._buf)
            self._buf.clear()
        self._buf += data
        out: list[Received] = []
        buf = self._buf
        pos = 0
        n = len(buf)
        while pos < n:
            b = buf[pos]
            if b != STX_V2 and b != STX_V1:
                nxt_v2 = buf.find(b"\xfd", pos)
                nxt_v1 = buf.find(b"\xfe", pos)
                cands = [i for i in (nxt_v1, nxt_v2) if i >= 0]
                nxt = min(cands) if cands else n
                self.stats.bytes_discarded += nxt - pos
                pos = nxt
                continue
            result = self._try_frame(buf, pos, n)
            if result is None:  # incomplete
                if datagram:
                    self.stats.truncated += 1
                    self.stats.bytes_discarded += 1
                    pos += 1  # the candidate may be garbage hiding a complete frame behind it
                    continue
                break
            consumed, rec = result
            if rec is None:
                self.stats.bytes_discarded += 1
                pos += 1
            else:
                out.append(rec)
                pos += consumed
        del buf[:pos]
        if len(buf) > MAX_BUFFER_BYTES:  # cannot happen with well-formed lengths; a hard bound all the same
            self.stats.bytes_discarded += len(buf)
            buf.clear()
        return out

    # ------------------------------------------------------------------------------------------
    def _try_frame(self, buf: bytearray, pos: int, n: int) -> tuple[int, Received | None] | None:
        """Inspect a candidate frame at ``pos``; None if incomplete, (length, None) if invalid."""
        stx = buf[pos]
        if stx == STX_V2:
            if n - pos < HEADER_LEN_V2:
                return None
            plen = buf[pos + 1]
            iflags = buf[pos + 2]
            if iflags & ~IFLAG_SIGNED:
                self.stats.bad_flags += 1
                return (1, None)
            total = HEADER_LEN_V2 + plen + 2 + (SIGNATURE_LEN if iflags & IFLAG_SIGNED else 0)
            if n - pos < total:
                return None
            seq, sysid, compid = buf[pos + 4], buf[pos + 5], buf[pos + 6]
            msgid = buf[pos + 7] | buf[pos + 8] << 8 | buf[pos + 9] << 16
            hlen = HEADER_LEN_V2
            version = 2
        else:
            if n - pos < HEADER_LEN_V1:
                return None
            plen = buf[pos + 1]
            iflags = 0
            total = HEADER_LEN_V1 + plen + 2
            if n - pos < total:
                return None
            seq, sysid, compid, msgid = buf[pos + 2], buf[pos + 3], buf[pos + 4], buf[pos + 5]
            hlen = HEADER_LEN_V1
            version = 1
        cls = MESSAGE_CLASSES.get(msgid)
        if cls is None:
            self.stats.unknown_id += 1
            return (1, None)
        crc_end = pos + hlen + plen
        crc_rx = buf[crc_end] | buf[crc_end + 1] << 8
        if _mcrf4xx(bytes(buf[pos + 1:crc_end]) + bytes((cls.crc_extra,)), 0xFFFF) != crc_rx:
            self.stats.bad_crc += 1
            return (1, None)
        frame = bytes(buf[pos:pos + total])
        signed = bool(iflags & IFLAG_SIGNED)
        if self.signing is not None:
            if signed:
                if not self.signing.verify(frame, sysid, compid):
                    self.stats.bad_signature += 1
                    return (1, None)
            elif not self.signing.accept_unsigned(msgid):
                self.stats.unsigned_rejected += 1
                return (total, None)
        try:
            msg = self._decoder.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - any decode failure is bad data, never a crash
            self.stats.decode_errors += 1
            return (1, None)
        size = cls.unpacker.size
        payload = frame[hlen:hlen + plen]
        raw = payload[:size] + bytes(max(0, size - len(payload)))
        msg._signed = signed and self.signing is not None
        self.stats.frames += 1
        return (total, Received(msg, msgid, sysid, compid, seq, msg._signed, version, raw))


def _capture_payload(_mav: Any, _crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    return payload


def message_payload(msg: Any) -> bytes:
    """The full (untrimmed) payload bytes of a pymavlink message object."""
    msg._pack = _capture_payload  # the generated pack() calls self._pack(mav, crc_extra, payload)
    try:
        return type(msg).pack(msg, None)
    except struct.error as exc:
        raise ValueError(f"cannot encode {msg.get_type()}: {exc}") from None
    finally:
        del msg._pack


class MavlinkEncoder:
    """Frames messages as MAVLink 2 from one (sysid, compid) with its own sequence counter.

    One encoder per (link, component), as PX4 keeps one sequence per MAVLink channel.
    """

    def __init__(self, sysid: int, compid: int, signing: SigningState | None = None) -> None:
        self.sysid = sysid
        self.compid = compid
        self.signing = signing
        self.seq = 0

    def encode(self, msg: Any) -> bytes:
        """Encode a pymavlink message object."""
        return self.encode_payload(msg.get_msgId(), msg.crc_extra, message_payload(msg))

    def encode_payload(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        """Encode a raw payload (full length; trailing zeros are trimmed as MAVLink 2 allows)."""
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        signing = self.signing if (self.signing is not None and self.signing.sign_outgoing) else None
        header = _V2_HEADER.pack(STX_V2, plen, IFLAG_SIGNED if signing else 0, 0, self.seq, self.sysid,
                                 self.compid, msgid & 0xFFFF, msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = header + payload[:plen]
        crc = _mcrf4xx(body[1:] + bytes((crc_extra,)), 0xFFFF)
        frame = body + struct.pack("<H", crc)
        if signing is not None:
            frame += signing.signature(frame, signing.link_id, signing.next_timestamp())
        return frame


def encode_v1(msg: Any, sysid: int, compid: int, seq: int = 0) -> bytes:
    """A MAVLink 1 frame of ``msg`` (for tests and for clients that still speak v1; id must be < 256)."""
    if msg.get_msgId() > 255:
        raise ValueError(f"{msg.get_type()} (id {msg.get_msgId()}) cannot be sent as MAVLink 1")
    payload = message_payload(msg)
    body = bytes((STX_V1, len(payload), seq & 0xFF, sysid, compid, msg.get_msgId())) + payload
    return body + struct.pack("<H", _mcrf4xx(body[1:] + bytes((msg.crc_extra,)), 0xFFFF))
