"""The vehicle's MAVLink endpoint under hostile input: it never raises and always answers the next valid frame."""

from __future__ import annotations

import math

import numpy as np

from uwbproto.dialect import uwb as d
from uwbproto.framing import FrameEncoder


def heartbeat():
    return d.MAVLink_heartbeat_message(2, 12, 29, 50593792, 3, 3)


def test_bounded_fuzz_never_raises_and_always_recovers(endpoint):
    """Seeded garbage into a live endpoint: random bytes, truncated and corrupted frames, unknown ids, NaN
    fields; after each datagram a valid PING must still be answered (no crash, no stall)."""
    rng = np.random.default_rng(8)
    enc = FrameEncoder(255, 190)
    valid = [enc.encode_message(m) for m in (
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
    ping = enc.encode_message(d.MAVLink_ping_message(123, 9, 0, 0))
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
