"""Codec: round trips with pymavlink, MAVLink 1 and 2, garbage resistance (bounded seeded fuzz), signing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.mavlink.codec import MavlinkEncoder, MavlinkParser, SigningState, encode_v1
from uwbproto.dialect import uwb as d

KEY = bytes(range(32))


def heartbeat():
    return d.MAVLink_heartbeat_message(2, 12, 29, 50593792, 3, 3)


def test_encoded_frames_decode_in_pymavlink_with_sequence_and_ids():
    enc = MavlinkEncoder(7, 1)
    mav = d.MAVLink(None)
    msgs = [mav.parse_buffer(enc.encode(heartbeat()))[0] for _ in range(300)]
    assert [m.get_seq() for m in msgs[:3]] == [0, 1, 2]
    assert msgs[256].get_seq() == 0  # wraps at 256
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(7, 1)}
    assert msgs[0].custom_mode == 50593792 and msgs[0].autopilot == 12


def test_parser_accepts_mavlink1_and_mavlink2_and_keeps_raw_payload():
    p = MavlinkParser()
    v1 = encode_v1(heartbeat(), 3, 4)
    v2 = MavlinkEncoder(5, 6).encode(d.MAVLink_param_set_message(1, 1, b"COM_DL_LOSS_T", 9.8e-45, 6))
    recs = p.feed(v1 + v2, datagram=True)
    assert [(r.version, r.sysid, r.compid) for r in recs] == [(1, 3, 4), (2, 5, 6)]
    assert recs[1].raw_payload[:4] == (7).to_bytes(4, "little")  # bytewise int 7 survives exactly


def test_nan_and_inf_fields_round_trip():
    msg = d.MAVLink_command_long_message(1, 1, 22, 0, *([math.nan] * 6), math.inf)
    rec = MavlinkParser().feed(MavlinkEncoder(255, 190).encode(msg))[0]
    assert all(math.isnan(getattr(rec.msg, f"param{i}")) for i in range(1, 7))
    assert rec.msg.param7 == math.inf


def test_a_false_start_marker_does_not_swallow_the_frames_behind_it():
    good = MavlinkEncoder(1, 1).encode(heartbeat())
    garbage = bytes([0xFD, 200, 0, 0, 0, 1, 1, 0, 0, 0])  # claims a 200-byte payload
    recs = MavlinkParser().feed(garbage + good + good, datagram=True)
    assert len(recs) == 2


def test_stream_mode_waits_for_the_rest_of_a_split_frame():
    good = MavlinkEncoder(1, 1).encode(heartbeat())
    p = MavlinkParser()
    assert p.feed(good[:7]) == []
    assert len(p.feed(good[7:])) == 1


def test_bad_crc_unknown_id_and_truncation_are_counted_not_raised():
    good = MavlinkEncoder(1, 1).encode(heartbeat())
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    unknown = bytearray(good)
    unknown[7] = 0xEE  # msgid 0xEE... unknown in the dialect
    p = MavlinkParser()
    assert p.feed(bad_crc, datagram=True) == []
    assert p.feed(bytes(unknown), datagram=True) == []
    assert p.feed(good[:-3], datagram=True) == []
    assert len(p.feed(good, datagram=True)) == 1
    assert p.stats.bad_crc >= 1 and p.stats.unknown_id >= 1 and p.stats.truncated >= 1


def test_bounded_fuzz_never_raises_and_always_recovers(endpoint):
    """Seeded garbage into a live endpoint: random bytes, truncated and corrupted frames, unknown ids, NaN
    fields; after each datagram a valid PING must still be answered (no crash, no stall)."""
    rng = np.random.default_rng(8)
    enc = MavlinkEncoder(255, 190)
    valid = [enc.encode(m) for m in (
        heartbeat(), d.MAVLink_command_long_message(1, 1, 400, 0, math.nan, math.inf, -math.inf, 0, 0, 0, 0),
        d.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0),
        d.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", math.nan, 9),
        d.MAVLink_param_request_read_message(1, 1, b"\xff" * 16, 30000),
        d.MAVLink_mission_count_message(1, 1, 65535, 7),
        d.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, *([math.nan] * 11)),
        d.MAVLink_odometry_message(0, 1, 12, *([math.nan] * 3), [math.nan] * 4, *([math.inf] * 6),
                                   [math.nan] * 21, [math.nan] * 21, 0, 0, 0),
        d.MAVLink_command_long_message(7, 7, 400, 0, 1, 0, 0, 0, 0, 0, 0),  # wrong target
    )]
    ping = enc.encode(d.MAVLink_ping_message(123, 9, 0, 0))
    t = 0
    for i in range(1500):
        kind = i % 5
        if kind == 0:
            data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        elif kind == 1:
            f = valid[int(rng.integers(len(valid)))]
            data = f[: int(rng.integers(1, len(f)))]
        elif kind == 2:
            f = bytearray(valid[int(rng.integers(len(valid)))])
            f[int(rng.integers(len(f)))] ^= int(rng.integers(1, 256))
            data = bytes(f)
        elif kind == 3:
            data = valid[int(rng.integers(len(valid)))]
        else:
            data = bytes(rng.integers(0, 256, 20, dtype=np.uint8)) + valid[int(rng.integers(len(valid)))]
        t += 1000
        endpoint.on_bytes("gcs", data, t)
        endpoint.on_tick(t)
        replies = endpoint.on_bytes("gcs", ping, t)
        assert any(d.MAVLink(None).parse_buffer(b)[0].get_type() == "PING" for _, b in replies)


def test_signing_accepts_signed_and_refuses_unsigned_commands():
    signer = SigningState(KEY, link_id=1, timestamp=1000)
    enc = MavlinkEncoder(255, 190, signer)
    cmd = d.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    p = MavlinkParser(SigningState(KEY, timestamp=0))
    signed = enc.encode(cmd)
    recs = p.feed(signed, datagram=True)
    assert len(recs) == 1 and recs[0].signed
    assert p.feed(MavlinkEncoder(255, 190).encode(cmd), datagram=True) == []  # unsigned refused
    assert p.stats.unsigned_rejected == 1
    assert p.feed(signed, datagram=True) == []  # replay (same timestamp) refused
    wrong = MavlinkEncoder(255, 190, SigningState(bytes(32), timestamp=5000)).encode(cmd)
    assert p.feed(wrong, datagram=True) == [] and p.stats.bad_signature >= 1
    radio = MavlinkEncoder(3, 68).encode(d.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7))
    assert len(p.feed(radio, datagram=True)) == 1  # PX4 lets RADIO_STATUS through unsigned


def test_pymavlink_verifies_our_signature():
    enc = MavlinkEncoder(1, 1, SigningState(KEY, timestamp=10))
    mav = d.MAVLink(None)
    mav.signing.secret_key = KEY
    msg = mav.parse_buffer(enc.encode(heartbeat()))[0]
    assert msg.get_type() == "HEARTBEAT" and msg.get_signed()


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        SigningState(b"short")
