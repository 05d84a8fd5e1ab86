"""Framing: our frames are what pymavlink/the SITL decode, and the parser recovers every intact frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uwbproto.dialect import uwb as d
from uwbproto.framing import SPEC_BY_NAME, FrameEncoder, FrameParser, SigningState, crc16_mcrf4xx, encode_v1


def _pymavlink_decode(data: bytes):
    mav = d.MAVLink(None)
    mav.robust_parsing = True
    return [m for m in mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def _imu(t: int):
    return d.MAVLink_highres_imu_message(t, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, math.nan, math.nan, math.nan,
                                         1013.0, 0.0, math.nan, 25.0, 0x3F, 0)


def test_crc_is_crc16_mcrf4xx():
    assert crc16_mcrf4xx(b"123456789") == 0x6F91  # the catalogue check value of CRC-16/MCRF4XX


def test_our_frames_decode_with_pymavlink_and_trim_trailing_zeros():
    enc = FrameEncoder(1, 191)
    spec = SPEC_BY_NAME["COMMAND_LONG"]
    raw = enc.pack("COMMAND_LONG", 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 400, 1, 1, 0)
    assert raw[1] < spec.size  # MAVLink 2 drops the trailing zero bytes of the payload
    raw2 = enc.pack("HEARTBEAT", 0, 18, 8, 0, 4, 3)
    (m1,), (m2,) = _pymavlink_decode(raw), _pymavlink_decode(raw2)
    assert m1.get_type() == "COMMAND_LONG" and m1.command == 400 and m1.param1 == 1.0 and m1.confirmation == 0
    assert (m1.get_srcSystem(), m1.get_srcComponent(), m1.get_seq()) == (1, 191, 0)
    assert m2.get_type() == "HEARTBEAT" and m2.type == 18 and m2.get_seq() == 1
    with pytest.raises(ValueError, match="1..255"):
        FrameEncoder(0, 191)


def test_parser_reads_mavlink_1_and_2_signed_frames_and_zero_extends_payloads():
    v2 = bytes(_imu(42).pack(d.MAVLink(None, 1, 1)))
    v1 = encode_v1(d.MAVLink_attitude_message(7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), 1, 1)
    signed = FrameEncoder(1, 1, SigningState(bytes(range(32)))).encode_message(_imu(43))
    p = FrameParser()
    frames = p.feed(v2 + v1 + signed)
    assert [(f.msgid, f.version, f.signed) for f in frames] == [(105, 2, False), (30, 1, False),
                                                                (105, 2, True)]
    assert all(len(f.payload) == SPEC_BY_NAME[n].size for f, n in zip(frames, ["HIGHRES_IMU", "ATTITUDE",
                                                                               "HIGHRES_IMU"], strict=True))
    assert SPEC_BY_NAME["HIGHRES_IMU"].struct.unpack(frames[0].payload)[0] == 42
    assert p.stats.frames == 3 and p.stats.signed == 1 and p.stats.bytes_discarded == 0


def test_garbage_claiming_a_long_frame_does_not_swallow_the_frames_behind_it():
    good = [bytes(_imu(t).pack(d.MAVLink(None, 1, 1))) for t in range(5)]
    false_start = bytes([0xFD, 250, 0, 0, 0, 1, 1, 105, 0, 0])  # a v2 header claiming 250 payload bytes
    unknown = bytes([0xFD, 3, 0, 0, 0, 1, 1, 0x40, 0x9C, 0, 1, 2, 3, 0, 0])  # msgid 40000: not in the dialect
    bad_flags = bytes([0xFD, 3, 0x80, 0, 0, 1, 1, 0, 0, 0, 1, 2, 3, 0, 0])
    corrupt = bytearray(good[0])
    corrupt[15] ^= 1
    data = (false_start + good[1] + unknown + good[2] + bad_flags + bytes(corrupt) + good[3] + b"\xfe\x09"
            + good[4])
    data += good[0][:20]  # a datagram that ends inside a frame
    p = FrameParser()
    frames = p.feed(data)
    ts = [SPEC_BY_NAME["HIGHRES_IMU"].struct.unpack(f.payload)[0] for f in frames]
    assert ts == [1, 2, 3, 4]
    assert p.stats.bad_crc >= 1 and p.stats.unknown_id >= 1 and p.stats.bad_header >= 1
    assert p.stats.truncated >= 1


def test_a_byte_stream_split_anywhere_yields_every_frame_once():
    frames = [bytes(_imu(t).pack(d.MAVLink(None, 1, 1))) for t in range(50)]
    stream = b"".join(frames)
    rng = np.random.default_rng(7)
    cuts = np.sort(rng.choice(np.arange(1, len(stream)), size=120, replace=False))
    p = FrameParser()
    got = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)], strict=True):
        got += p.feed(stream[a:b], datagram=False)
    assert [SPEC_BY_NAME["HIGHRES_IMU"].struct.unpack(f.payload)[0] for f in got] == list(range(50))
    assert p.stats.truncated == 0 and p.stats.bytes_discarded == 0


def test_seeded_fuzz_never_raises_and_recovers_every_intact_frame():
    rng = np.random.default_rng(11)
    p = FrameParser()
    lost = 0
    for trial in range(300):
        n = int(rng.integers(1, 12))
        frames = [bytes(_imu(1000 * trial + k).pack(d.MAVLink(None, 1, 1))) for k in range(n)]
        damaged = set(rng.choice(n, size=int(rng.integers(0, n + 1)), replace=False).tolist())
        parts = []
        for k, f in enumerate(frames):
            if k in damaged:
                b = bytearray(f)
                for i in rng.choice(len(b), size=int(rng.integers(1, 6)), replace=False):
                    b[i] = int(rng.integers(0, 256))
                if rng.random() < 0.3:
                    b = b[: int(rng.integers(1, len(b)))]
                f = bytes(b)
            if rng.random() < 0.2:
                parts.append(rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
            parts.append(f)
        got = {SPEC_BY_NAME["HIGHRES_IMU"].struct.unpack(fr.payload)[0] for fr in p.feed(b"".join(parts))
               if fr.msgid == 105}
        intact = {1000 * trial + k for k in range(n) if k not in damaged}
        lost += len(intact - got)
    assert lost == 0
    assert p.stats.frames > 500
