"""The companion's link with MAVLink 2 signing: it signs what it sends, refuses unsigned or badly signed frames
of the vehicle (counted in ``stats.rejected()``), and its key file must be owner-only and well formed."""

from __future__ import annotations

import pytest

from companion.link import LinkConfig, VehicleLinkCore
from companion.link.signing import SigningKeyError, load_signing_key
from uwbproto.framing import SPEC_BY_NAME, FrameEncoder, FrameParser, SigningState

KEY = bytes(range(1, 33))
TS0 = 377_000_000_000  # 10 µs ticks since 2015 (early 2027)


def _heartbeat(enc: FrameEncoder) -> bytes:
    spec = SPEC_BY_NAME["HEARTBEAT"]
    return enc.encode(spec, spec.struct.pack(0, 2, 12, 0, 3, 3))  # custom_mode, type quad, autopilot PX4, ...


def test_the_link_signs_and_refuses_unsigned_frames_of_the_vehicle() -> None:
    core = VehicleLinkCore(LinkConfig(signing_key=KEY), signing_timestamp=TS0)
    unsigned = FrameEncoder(1, 1)
    out = core.receive(_heartbeat(unsigned), 1000)
    assert core.target_system is None and core.stats.rejected() == {"unsigned_rejected": 1}
    wrong = FrameEncoder(1, 1, SigningState(bytes(range(50, 82)), timestamp=TS0))
    core.receive(_heartbeat(wrong), 2000)
    assert core.target_system is None and core.stats.rejected()["bad_signature"] == 1
    good = FrameEncoder(1, 1, SigningState(KEY, timestamp=TS0 + 5))
    out = core.receive(_heartbeat(good), 3000)
    assert core.target_system == 1
    frames = [f for o in out + core.on_tick(4000) if isinstance(o, bytes) for f in FrameParser(SigningState(KEY)).feed(o)]
    assert frames and all(f.signed for f in frames)  # heartbeat and stream requests, all signed with our key
    hb = core.heartbeat()
    assert int.from_bytes(hb[-12:-6], "little") > TS0 + 5  # never behind what the vehicle used


def test_key_files_must_be_owner_only_and_well_formed(tmp_path) -> None:
    key = tmp_path / "k"
    key.write_text(KEY.hex())
    key.chmod(0o604)
    with pytest.raises(SigningKeyError, match="mode 0604 lets other users read it; restrict it to its owner"):
        load_signing_key(key)
    key.chmod(0o600)
    assert load_signing_key(key) == KEY
    key.write_text("00" * 32)
    with pytest.raises(SigningKeyError, match="all-zero"):
        load_signing_key(key)
    key.write_text("zz" * 32)
    with pytest.raises(SigningKeyError, match="64 hexadecimal digits"):
        load_signing_key(key)
    with pytest.raises(ValueError, match="32 bytes"):
        LinkConfig(signing_key=b"short")
    assert "signing_key=" not in repr(LinkConfig(signing_key=KEY))  # the key never reaches a log line
