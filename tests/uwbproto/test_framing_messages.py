"""Message framing: round trips with pymavlink, MAVLink 1 and 2, garbage resistance, signing."""

from __future__ import annotations

import math

import pytest

from uwbproto.dialect import uwb as d
from uwbproto.framing import FrameEncoder, MessageParser, SigningState, encode_v1

KEY = bytes(range(32))


def heartbeat():
    return d.MAVLink_heartbeat_message(2, 12, 29, 50593792, 3, 3)


def test_encoded_frames_decode_in_pymavlink_with_sequence_and_ids():
    enc = FrameEncoder(7, 1)
    mav = d.MAVLink(None)
    msgs = [mav.parse_buffer(enc.encode_message(heartbeat()))[0] for _ in range(300)]
    assert [m.get_seq() for m in msgs[:3]] == [0, 1, 2]
    assert msgs[256].get_seq() == 0  # wraps at 256
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(7, 1)}
    assert msgs[0].custom_mode == 50593792 and msgs[0].autopilot == 12


def test_parser_accepts_mavlink1_and_mavlink2_and_keeps_raw_payload():
    p = MessageParser()
    v1 = encode_v1(heartbeat(), 3, 4)
    v2 = FrameEncoder(5, 6).encode_message(d.MAVLink_param_set_message(1, 1, b"COM_DL_LOSS_T", 9.8e-45, 6))
    recs = p.feed(v1 + v2, datagram=True)
    assert [(r.frame.version, r.sysid, r.compid) for r in recs] == [(1, 3, 4), (2, 5, 6)]
    assert recs[1].raw_payload[:4] == (7).to_bytes(4, "little")  # bytewise int 7 survives exactly


def test_nan_and_inf_fields_round_trip():
    msg = d.MAVLink_command_long_message(1, 1, 22, 0, *([math.nan] * 6), math.inf)
    rec = MessageParser().feed(FrameEncoder(255, 190).encode_message(msg))[0]
    assert all(math.isnan(getattr(rec.msg, f"param{i}")) for i in range(1, 7))
    assert rec.msg.param7 == math.inf


def test_a_false_start_marker_does_not_swallow_the_frames_behind_it():
    good = FrameEncoder(1, 1).encode_message(heartbeat())
    garbage = bytes([0xFD, 200, 0, 0, 0, 1, 1, 0, 0, 0])  # claims a 200-byte payload
    recs = MessageParser().feed(garbage + good + good, datagram=True)
    assert len(recs) == 2


def test_stream_mode_waits_for_the_rest_of_a_split_frame():
    good = FrameEncoder(1, 1).encode_message(heartbeat())
    p = MessageParser()
    assert p.feed(good[:7], datagram=False) == []
    assert len(p.feed(good[7:], datagram=False)) == 1


def test_bad_crc_unknown_id_and_truncation_are_counted_not_raised():
    good = FrameEncoder(1, 1).encode_message(heartbeat())
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    unknown = bytearray(good)
    unknown[7] = 0xEE  # msgid 0xEE... unknown in the dialect
    p = MessageParser()
    assert p.feed(bad_crc, datagram=True) == []
    assert p.feed(bytes(unknown), datagram=True) == []
    assert p.feed(good[:-3], datagram=True) == []
    assert len(p.feed(good, datagram=True)) == 1
    assert p.stats.bad_crc >= 1 and p.stats.unknown_id >= 1 and p.stats.truncated >= 1


def test_signing_accepts_signed_and_refuses_unsigned_commands():
    signer = SigningState(KEY, link_id=1, timestamp=1000)
    enc = FrameEncoder(255, 190, signer)
    cmd = d.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    p = MessageParser(SigningState(KEY, timestamp=0))
    signed = enc.encode_message(cmd)
    recs = p.feed(signed, datagram=True)
    assert len(recs) == 1 and recs[0].signed
    assert p.feed(FrameEncoder(255, 190).encode_message(cmd), datagram=True) == []  # unsigned refused
    assert p.stats.unsigned_rejected == 1
    assert p.feed(signed, datagram=True) == []  # replay (same timestamp) refused
    wrong = FrameEncoder(255, 190, SigningState(bytes(32), timestamp=5000)).encode_message(cmd)
    assert p.feed(wrong, datagram=True) == [] and p.stats.bad_signature >= 1
    radio = FrameEncoder(3, 68).encode_message(d.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7))
    assert len(p.feed(radio, datagram=True)) == 1  # PX4 lets RADIO_STATUS through unsigned


def test_pymavlink_verifies_our_signature():
    enc = FrameEncoder(1, 1, SigningState(KEY, timestamp=10))
    mav = d.MAVLink(None)
    mav.signing.secret_key = KEY
    msg = mav.parse_buffer(enc.encode_message(heartbeat()))[0]
    assert msg.get_type() == "HEARTBEAT" and msg.get_signed()


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        SigningState(b"short")
