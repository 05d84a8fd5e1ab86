"""MAVLink framing: bytes in -> frames out, payloads or messages in -> bytes out (sans-I/O, no clock).

The one framer/parser and encoder of the project; the vehicle and the companion both use it. The layout of every
message (id, CRC_EXTRA, payload struct) comes from the generated project dialect (:mod:`uwbproto.dialect.uwb`,
pymavlink), but framing, CRC checking, resynchronisation and signing are done here, so that

- **garbage never stalls the stream and nothing raises on input.** A bad CRC, an unknown message id or
  impossible header flags make the parser step one byte past the false start marker and scan again, so a
  spurious ``0xFD``/``0xFE`` that claims a long frame cannot swallow the valid frames behind it (pymavlink's own
  parser drops the whole claimed length). Every byte that does not end up in a frame is counted in
  :class:`ParserStats`.
- **datagram mode** (UDP, the in-memory pipe): each datagram is parsed on its own; an incomplete frame at its end
  is truncated garbage, not something to wait for. Stream mode (TCP, serial) keeps the tail for the next chunk.
- **pre-filtered decoding.** The parser hands out raw :class:`Frame` s (header fields, the payload zero-extended
  to the message's full length, the frame's bytes); a consumer unpacks only what it needs (the companion's link
  unpacks straight into its sample types with one ``struct.unpack``), or asks :func:`decode_message` for a
  pymavlink message object (the vehicle's services). ``Frame.payload`` keeps the exact bytes, which the parameter
  service needs for the bytewise INT32 encoding (a float round trip would quieten signalling-NaN bit patterns).
- MAVLink 1 and 2 frames are both accepted; frames are always sent as MAVLink 2 (PX4 ``MAV_PROTO_VER`` 2) with
  trailing payload zeros trimmed, as MAVLink 2 allows.
- **MAVLink 2 signing** (HMAC-SHA256 truncated to 48 bit, per-stream timestamps; mavlink.io "Message signing") is
  verified and produced here when a :class:`SigningState` is given, with PX4's rule for unsigned frames while
  signing is on (only RADIO_STATUS, ADSB_VEHICLE, COLLISION pass). Without one, signed frames are accepted
  unverified (counted in ``stats.signed``), as any MAVLink component without the key does.

Units: signing timestamps are MAVLink's 10 µs ticks since 2015-01-01.
"""

from __future__ import annotations

import hashlib
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import fastcrc

from uwbproto.dialect import uwb as dialect
from uwbproto.mavlink import SIGNING_EPOCH_OFFSET_S, SIGNING_NEW_STREAM_WINDOW, SIGNING_UNSIGNED_ALLOWED_MSG_IDS

__all__ = [
    "Frame", "FrameEncoder", "FrameParser", "MessageParser", "MessageSpec", "ParserStats", "Received", "SPECS",
    "SPEC_BY_NAME", "SigningState", "crc16_mcrf4xx", "decode_message", "encode_v1", "message_payload",
    "signing_timestamp_from_unix", "parse_signing_key", "key_permission_problem", "frame_wire_length",
]

STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_BUFFER_BYTES = 1 << 16

_mcrf4xx = fastcrc.crc16.mcrf4xx
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIG_TS = struct.Struct("<Q")


def crc16_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``."""
    return int(_mcrf4xx(bytes(data), crc))


# ------------------------------------------------------------------------------------------------ message specs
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
    return {msgid: MessageSpec(msgid, cls.msgname, cls.crc_extra, cls.unpacker.size, cls.unpacker,
                               tuple(cls.ordered_fieldnames))
            for msgid, cls in dialect.mavlink_map.items()}


SPECS: dict[int, MessageSpec] = _specs()
SPEC_BY_NAME: dict[str, MessageSpec] = {s.name: s for s in SPECS.values()}
_CRC_EXTRA = {msgid: s.crc_extra for msgid, s in SPECS.items()}
_SIZE = {msgid: s.size for msgid, s in SPECS.items()}


# ------------------------------------------------------------------------------------------------ signing
@dataclass(slots=True)
class SigningState:
    """MAVLink 2 signing state of one endpoint (key, our timestamp, the streams we have seen).

    ``timestamp`` counts 10 µs ticks since 2015-01-01; the shell seeds it from the wall clock, the pure code only
    ever moves it forward (own sends, accepted incoming frames). ``accept_unsigned(msgid)`` decides which unsigned
    frames are let through while signing is on.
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


def signing_timestamp_from_unix(unix_s: float) -> int:
    """MAVLink signing timestamp (10 µs ticks since 2015-01-01) of a unix time in s (0 before 2015)."""
    return max(0, int((unix_s - SIGNING_EPOCH_OFFSET_S) * 100_000))


def parse_signing_key(data: bytes) -> bytes:
    """The 32-byte key of a key file: 64 hexadecimal digits (surrounding whitespace ignored) or 32 raw bytes.

    Raises ``ValueError`` with a one-line reason otherwise (an all-zero key is refused: MAVLink uses it to
    switch signing off).
    """
    text = data.strip()
    key: bytes | None = None
    if len(text) == 64:
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = None
    if key is None and len(data) == 32:
        key = bytes(data)
    if key is None:
        raise ValueError(f"a signing key file must hold 64 hexadecimal digits (or 32 raw bytes), got {len(data)} "
                         "bytes")
    if not any(key):
        raise ValueError("an all-zero signing key is not a key (MAVLink uses it to switch signing off)")
    return key


def key_permission_problem(mode: int) -> str | None:
    """Why a key file with POSIX mode bits ``mode`` must not be used (None: only its owner can read it)."""
    if mode & 0o077:
        return (f"mode {mode & 0o777:04o} lets other users read it; restrict it to its owner "
                "(chmod 600)")
    return None


class SigningFileError(ValueError):
    """A signing key (or signing state) file that must not be used; the message names the file and the reason."""


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The key in the file ``path`` (64 hexadecimal digits, owner-only permissions on POSIX).

    The one key-file reader of both ends (the vehicle's ``--signing-key``, the companion's
    ``[link] signing_key_file``); :class:`SigningFileError` if the file is missing, malformed or readable by others.
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
        data = p.read_bytes()
    except OSError as err:
        raise SigningFileError(f"signing key file {p}: {err.strerror or err}") from None
    problem = key_permission_problem(mode) if os.name == "posix" else None
    if problem is not None:
        raise SigningFileError(f"signing key file {p}: {problem}")
    try:
        return parse_signing_key(data)
    except ValueError as err:
        raise SigningFileError(f"signing key file {p}: {err}") from None


# ------------------------------------------------------------------------------------------------ parser
class Frame(NamedTuple):
    """One valid frame.

    ``payload`` is zero-extended (or cut) to the message's full size (MAVLink 2 trims trailing zeros on the wire);
    ``raw`` is the frame as received. ``signed``: the frame carried a signature — verified when the parser has a
    :class:`SigningState`, taken on trust otherwise.
    """

    msgid: int
    sysid: int
    compid: int
    seq: int
    payload: bytes
    version: int
    signed: bool
    raw: bytes


@dataclass(slots=True)
class ParserStats:
    """What the parser saw; every byte that did not end up in a valid frame is counted somewhere."""

    frames: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    bad_header: int = 0
    bad_signature: int = 0
    unsigned_rejected: int = 0
    truncated: int = 0
    bytes_discarded: int = 0
    signed: int = 0


class FrameParser:
    """Incremental MAVLink 1/2 frame parser that never raises on input and never stalls.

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

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes, *, datagram: bool = True) -> list[Frame]:
        """Parse ``data``; return every complete valid frame in order (see the module docstring).

        With ``datagram=True`` (the default: UDP and the in-memory pipe) the data is one datagram: leftovers of a
        previous stream-mode call are dropped and an incomplete frame at the end is discarded, not awaited.
        """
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
        signing = self.signing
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
            hlen = HEADER_LEN_V2 if b == STX_V2 else HEADER_LEN_V1
            if n - pos < hlen:  # not even a whole header: incomplete, or garbage at the end of a datagram
                if datagram:
                    st.truncated += 1
                    st.bytes_discarded += 1
                    pos += 1
                    continue
                break
            plen = buf[pos + 1]
            if b == STX_V2:
                iflags = buf[pos + 2]
                if iflags & ~IFLAG_SIGNED:
                    st.bad_header += 1
                    st.bytes_discarded += 1
                    pos += 1
                    continue
                signed = iflags & IFLAG_SIGNED
                total = HEADER_LEN_V2 + plen + 2 + (SIGNATURE_LEN if signed else 0)
                msgid = buf[pos + 7] | buf[pos + 8] << 8 | buf[pos + 9] << 16
                version = 2
            else:
                signed = 0
                total = HEADER_LEN_V1 + plen + 2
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
            if _mcrf4xx(body + bytes((extra,)), 0xFFFF) != crc_rx:
                st.bad_crc += 1
                st.bytes_discarded += 1
                pos += 1
                continue
            raw = bytes(buf[pos:pos + total])
            if version == 2:
                sysid, compid, seq = buf[pos + 5], buf[pos + 6], buf[pos + 4]
            else:
                sysid, compid, seq = buf[pos + 3], buf[pos + 4], buf[pos + 2]
            if signing is not None:
                if signed:
                    if not signing.verify(raw, sysid, compid):
                        st.bad_signature += 1
                        st.bytes_discarded += 1
                        pos += 1
                        continue
                elif not signing.accept_unsigned(msgid):
                    st.unsigned_rejected += 1
                    st.bytes_discarded += total
                    pos += total
                    continue
            size = sizes[msgid]
            payload = body[hlen - 1:]
            if plen < size:
                payload += bytes(size - plen)
            elif plen > size:
                payload = payload[:size]
            if signed:
                st.signed += 1
            out.append(Frame(msgid, sysid, compid, seq, payload, version, bool(signed), raw))
            st.frames += 1
            pos += total
        if not datagram:
            del self._buf[:pos]
            if len(self._buf) > MAX_BUFFER_BYTES:  # cannot happen with well-formed lengths; a hard bound all the same
                st.bytes_discarded += len(self._buf)
                self._buf.clear()
        return out


    def accept(self, frame: Frame) -> bool:
        """Count a frame handed over in memory by the typed pipe (no bytes, no CRC) as :meth:`feed` counts a
        parsed one, with the same rule for unsigned frames while signing is on; False if refused. A signed typed
        frame is taken as verified: its sender is in this process."""
        st = self.stats
        signing = self.signing
        if signing is not None and not frame.signed and not signing.accept_unsigned(frame.msgid):
            st.unsigned_rejected += 1
            st.bytes_discarded += frame_wire_length(frame)
            return False
        if frame.signed:
            st.signed += 1
        st.frames += 1
        return True


_DECODER = dialect.MAVLink(None)  # payload decoding only; it never checks signatures (no key)


def decode_message(frame: Frame) -> Any:
    """The pymavlink message object of a frame (``msg.get_type()``, fields as attributes).

    Raises ``ValueError`` if pymavlink cannot decode the payload (a frame the parser accepted always has a valid
    CRC, so this means a payload pymavlink's generated code rejects).
    """
    try:
        msg = _DECODER.decode(bytearray(frame.raw))
    except Exception as exc:  # noqa: BLE001 - any decode failure is bad data, reported as one error type
        raise ValueError(f"cannot decode message id {frame.msgid}: {exc}") from None
    msg._signed = frame.signed
    return msg


class Received(NamedTuple):
    """A decoded frame: the pymavlink message object and the frame it came in."""

    msg: Any
    frame: Frame

    @property
    def sysid(self) -> int:
        return self.frame.sysid

    @property
    def compid(self) -> int:
        return self.frame.compid

    @property
    def signed(self) -> bool:
        return self.frame.signed

    @property
    def raw_payload(self) -> bytes:
        """The payload zero-extended to the message's full length (the exact wire bytes)."""
        return self.frame.payload


class MessageParser:
    """:class:`FrameParser` plus :func:`decode_message`: bytes in, pymavlink message objects out.

    For consumers that handle many message types by their fields (the vehicle's MAVLink services); a frame
    pymavlink cannot decode is counted in ``decode_errors`` and skipped, never raised.
    """

    def __init__(self, signing: SigningState | None = None) -> None:
        self.frames = FrameParser(signing)
        self.decode_errors = 0

    @property
    def stats(self) -> ParserStats:
        return self.frames.stats

    def feed(self, data: bytes, *, datagram: bool = True) -> list[Received]:
        out = []
        for frame in self.frames.feed(data, datagram=datagram):
            try:
                out.append(Received(decode_message(frame), frame))
            except ValueError:
                self.decode_errors += 1
        return out


# ------------------------------------------------------------------------------------------------ encoder
def _capture_payload(_mav: Any, _crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    return payload


def message_payload(msg: Any) -> bytes:
    """The full (untrimmed) payload bytes of a pymavlink message object; ValueError if it cannot be encoded."""
    msg._pack = _capture_payload  # the generated pack() calls self._pack(mav, crc_extra, payload)
    try:
        return type(msg).pack(msg, None)
    except struct.error as exc:
        raise ValueError(f"cannot encode {msg.get_type()}: {exc}") from None
    finally:
        del msg._pack


_new_frame = tuple.__new__  # Frame(...) without the NamedTuple's Python-level __new__ (the typed pipe's hot path)


class FrameEncoder:
    """Frames payloads as MAVLink 2 from one (sysid, compid) with its own sequence counter.

    One encoder per (link, component), as PX4 keeps one sequence per MAVLink channel. With a
    :class:`SigningState` whose ``sign_outgoing`` is set, every frame is signed.
    """

    def __init__(self, sysid: int, compid: int, signing: SigningState | None = None) -> None:
        if not (1 <= sysid <= 255 and 0 <= compid <= 255):
            raise ValueError(f"MAVLink system id must be 1..255 and component id 0..255, got {sysid}/{compid}")
        self.sysid = sysid
        self.compid = compid
        self.signing = signing
        self.seq = 0

    def encode_payload(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        """One MAVLink 2 frame of a full-length ``payload`` (trailing zeros are trimmed as MAVLink 2 allows)."""
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        signing = self.signing if (self.signing is not None and self.signing.sign_outgoing) else None
        header = _V2_HEADER.pack(STX_V2, plen, IFLAG_SIGNED if signing else 0, 0, self.seq, self.sysid,
                                 self.compid, msgid & 0xFFFF, msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = header + payload[:plen]
        frame = body + _CRC.pack(_mcrf4xx(body[1:] + bytes((crc_extra,)), 0xFFFF))
        if signing is not None:
            frame += signing.signature(frame, signing.link_id, signing.next_timestamp())
        return frame

    def encode(self, spec: MessageSpec, payload: bytes) -> bytes:
        """One MAVLink 2 frame of a full-length ``payload`` of message ``spec``."""
        return self.encode_payload(spec.msgid, spec.crc_extra, payload)

    def pack(self, name: str, *values: Any) -> bytes:
        """Encode message ``name`` from its field values in wire order (arrays flattened)."""
        spec = SPEC_BY_NAME[name]
        return self.encode_payload(spec.msgid, spec.crc_extra, spec.struct.pack(*values))

    def encode_message(self, msg: Any) -> bytes:
        """Encode a pymavlink message object; ValueError if a field does not fit its wire type."""
        return self.encode_payload(msg.get_msgId(), msg.crc_extra, message_payload(msg))

    # -------------------------------------------------------------------------------- typed (in-process) frames
    def frame_payload(self, msgid: int, crc_extra: int, payload: bytes) -> Frame:
        """The :class:`Frame` a parser would return for ``encode_payload(msgid, crc_extra, payload)``, without
        the wire bytes (``raw`` is ``b""``): for the in-process typed pipe, which hands frames over instead of
        bytes. Takes the next sequence number like :meth:`encode_payload`; with signing on it advances the signing
        timestamp and marks the frame signed but computes no signature (nothing in memory could forge or check
        one). ``crc_extra`` is unused (no CRC in memory); it keeps the signature of :meth:`encode_payload`."""
        size = _SIZE.get(msgid)
        if size is None:
            raise ValueError(f"unknown message id {msgid}")
        if len(payload) != size:  # as the wire would: trailing zeros trimmed, zero-extended to the full size
            payload = (bytes(payload) + bytes(size))[:size]
        return self._frame(msgid, payload if payload.__class__ is bytes else bytes(payload))

    def frame_message(self, msg: Any) -> Frame:
        """:meth:`frame_payload` of a pymavlink message object; ValueError if a field does not fit its wire
        type (as :meth:`encode_message`)."""
        return self._frame(type(msg).id, message_payload(msg))  # the class's id: an instance may have an "id" field

    def _frame(self, msgid: int, payload: bytes) -> Frame:
        signing = self.signing
        signed = signing is not None and signing.sign_outgoing
        if signed:
            signing.next_timestamp()  # type: ignore[union-attr]
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        return _new_frame(Frame, (msgid, self.sysid, self.compid, seq, payload, 2, signed, b""))


def frame_wire_length(frame: Frame) -> int:
    """The bytes ``frame`` takes as a MAVLink 2 frame from :class:`FrameEncoder` (header, trimmed payload, CRC,
    signature): what the byte link would have counted for a frame the typed pipe handed over."""
    plen = len(frame.payload.rstrip(b"\0")) or 1
    return HEADER_LEN_V2 + plen + 2 + (SIGNATURE_LEN if frame.signed else 0)


def encode_v1(msg: Any, sysid: int, compid: int, seq: int = 0) -> bytes:
    """A MAVLink 1 frame of ``msg`` (for tests and for clients that still speak v1; id must be < 256)."""
    if msg.get_msgId() > 255:
        raise ValueError(f"{msg.get_type()} (id {msg.get_msgId()}) cannot be sent as MAVLink 1")
    payload = message_payload(msg)
    body = bytes((STX_V1, len(payload), seq & 0xFF, sysid, compid, msg.get_msgId())) + payload
    return body + _CRC.pack(_mcrf4xx(body[1:] + bytes((msg.crc_extra,)), 0xFFFF))
