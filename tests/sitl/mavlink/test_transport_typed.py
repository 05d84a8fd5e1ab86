"""The typed in-memory pipe (``pipe_pair(mode="typed")``): the vehicle end hands over the Frame records a parser
would have returned for the bytes (same ids, sequence numbers, payloads, signed flags), the byte mode is
unchanged, and misuse is refused with a clear error."""

from __future__ import annotations

import asyncio

import pytest

from sitl.mavlink.transport import InMemoryTransport, PipeEnd, pipe_pair
from uwbproto.dialect import uwb as d
from uwbproto.framing import SPEC_BY_NAME, Frame, FrameEncoder, FrameParser, SigningState, frame_wire_length

KEY = bytes(range(32))


def _messages() -> list[object]:
    return [
        d.MAVLink_heartbeat_message(2, 12, 0x81, 0x60000, 4, 3),
        d.MAVLink_highres_imu_message(123_456_789, 0.1, -0.2, 9.81, 0.01, 0.02, -0.03, 0.0, 0.0, 0.0, 1013.25,
                                      0.0, 0.0, 21.5, 0x3F, 0),
        d.MAVLink_highres_imu_message(5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0),
        d.MAVLink_statustext_message(4, b"typed pipe", 0, 0),
        d.MAVLink_command_ack_message(176, 0, 0, 0, 1, 191),
    ]


@pytest.mark.parametrize("signed", [False, True])
def test_a_typed_frame_is_the_frame_the_parser_returns_for_the_encoded_bytes(signed: bool) -> None:
    sig_b = SigningState(KEY, timestamp=1000) if signed else None
    sig_t = SigningState(KEY, timestamp=1000) if signed else None
    enc_b, enc_t = FrameEncoder(1, 1, sig_b), FrameEncoder(1, 1, sig_t)
    parser = FrameParser(SigningState(KEY) if signed else None)
    for _ in range(300):  # past the 8-bit sequence wrap
        for msg in _messages():
            data = enc_b.encode_message(msg)
            (parsed,) = parser.feed(data)
            typed = enc_t.frame_message(msg)
            assert typed.__class__ is Frame and typed.raw == b""
            assert typed._replace(raw=b"") == parsed._replace(raw=b"")
            assert frame_wire_length(typed) == len(data)
    assert enc_b.seq == enc_t.seq == (300 * 5) & 0xFF
    if signed:  # the signing clock advances exactly as with real signatures
        assert sig_t.timestamp == sig_b.timestamp == 1000 + 300 * 5


def test_a_raw_payload_is_zero_extended_or_cut_to_the_message_size_as_on_the_wire() -> None:
    spec = SPEC_BY_NAME["HEARTBEAT"]
    enc_b, enc_t = FrameEncoder(1, 1), FrameEncoder(1, 1)
    parser = FrameParser()
    for payload in (b"\x05", spec.struct.pack(1, 2, 3, 4, 5, 3), spec.struct.pack(1, 2, 3, 4, 5, 3) + b"\x07\x08"):
        full = (payload + bytes(spec.size))[:spec.size]
        (parsed,) = parser.feed(enc_b.encode_payload(spec.msgid, spec.crc_extra, full))
        typed = enc_t.frame_payload(spec.msgid, spec.crc_extra, payload)
        assert typed.payload == parsed.payload and len(typed.payload) == spec.size
    with pytest.raises(ValueError, match="unknown message id 999999"):
        enc_t.frame_payload(999_999, 0, b"\x00")


def test_pipe_modes_and_what_each_end_may_send() -> None:
    v, c = pipe_pair()
    assert v.mode == c.mode == "bytes"
    frame = FrameEncoder(1, 1).frame_message(_messages()[0])
    with pytest.raises(TypeError, match="pipe_pair\\(mode='typed'\\)"):
        v.send(frame)
    v.send(bytearray(b"\xfd\x01"))
    assert c.recv_nowait() == b"\xfd\x01" and c.recv_nowait() is None
    v, c = pipe_pair("typed")
    v.send(frame)
    v.send(b"bytes still pass")
    assert len(c) == 2 and c.recv_nowait() is frame and c.recv_nowait() == b"bytes still pass"
    with pytest.raises(TypeError, match="only the vehicle end"):
        c.send(frame)  # the companion end sends bytes: the vehicle parses what it receives
    c.send(b"\xfd")
    assert v.recv_nowait() == b"\xfd" and v.sent == 2 and c.sent == 1
    with pytest.raises(ValueError, match="pipe mode must be one of bytes, typed; got 'json'"):
        pipe_pair("json")
    with pytest.raises(ValueError, match="pipe mode"):
        PipeEnd("")


def test_the_async_receive_of_a_typed_end_keeps_the_order() -> None:
    async def main() -> list[object]:
        v, c = pipe_pair("typed")
        enc = FrameEncoder(1, 1)
        frames = [enc.frame_message(m) for m in _messages()]

        async def producer() -> None:
            for f in frames:
                v.send(f)
                await asyncio.sleep(0)

        task = asyncio.create_task(producer())
        got = [await c.recv() for _ in frames]
        await task
        assert [f.seq for f in got] == list(range(len(frames)))
        return got

    got = asyncio.run(main())
    assert [f.msgid for f in got] == [m.get_msgId() for m in _messages()]  # type: ignore[attr-defined]


def test_the_in_memory_transport_makes_the_endpoint_hand_frames_to_a_typed_link_only() -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from mavlink_fake_vehicle import FakeVehicle

    from sitl.mavlink.endpoint import MavlinkEndpoint
    from sitl.mavlink.params import ParameterTable

    def run(mode: str) -> tuple[list[tuple[str, object]], MavlinkEndpoint]:
        params = ParameterTable.load(system_id=1)
        ep = MavlinkEndpoint(FakeVehicle(params), params)
        onboard_v, onboard_c = pipe_pair(mode)
        gcs_v, gcs_c = pipe_pair()  # the GCS link stays bytes
        tr = InMemoryTransport(ep, {"onboard": onboard_v, "gcs": gcs_v})
        got: list[tuple[str, object]] = []
        for k in range(1, 2001):
            if k % 100 == 0:
                ep.send_uwb_range(anchor_id=2, range_m=3.25, time_us=k * 1000)
            tr.pump(k * 1000)
            for name, end in (("onboard", onboard_c), ("gcs", gcs_c)):
                while (x := end.recv_nowait()) is not None:
                    got.append((name, x))
        return got, ep

    got_b, ep_b = run("bytes")
    got_t, ep_t = run("typed")
    assert ep_b.typed_links == frozenset() and ep_t.typed_links == {"onboard"}
    assert len(got_b) == len(got_t) > 100
    parsers = {"onboard": FrameParser(), "gcs": FrameParser()}
    n_frames = 0
    for (lb, xb), (lt, xt) in zip(got_b, got_t, strict=True):
        assert lb == lt and isinstance(xb, bytes)
        if lt == "gcs":
            assert xt == xb
            continue
        assert xt.__class__ is Frame
        (parsed,) = parsers[lb].feed(xb)
        assert xt._replace(raw=b"") == parsed._replace(raw=b"")
        n_frames += 1
    assert n_frames > 50 and ep_b.stats.sent == ep_t.stats.sent


def test_a_waiting_receiver_is_woken_once_per_burst_and_survives_a_cancelled_wait() -> None:
    from sitl.clock import VirtualTimeLoop

    async def main() -> tuple[list[bytes], int, int]:
        vehicle, companion = pipe_pair("bytes")
        got: list[bytes] = []
        wakes = 0

        async def reader() -> None:
            nonlocal wakes
            while True:
                got.append(await companion.recv())
                wakes += 1
                while (more := companion.recv_nowait()) is not None:
                    got.append(more)

        # a wait cancelled before anything arrives leaves the end usable
        first = asyncio.ensure_future(companion.recv())
        await asyncio.sleep(0.001)
        first.cancel()
        await asyncio.sleep(0.001)
        task = asyncio.ensure_future(reader())
        await asyncio.sleep(0.001)
        for burst in range(3):
            for k in range(5):
                vehicle.send(bytes([burst, k]))
            await asyncio.sleep(0.002)
        task.cancel()
        return got, wakes, len(companion)

    with asyncio.Runner(loop_factory=VirtualTimeLoop) as r:
        got, wakes, left = r.run(main())
    assert got == [bytes([b, k]) for b in range(3) for k in range(5)]
    assert wakes == 3 and left == 0  # one wake-up per burst of 5 datagrams, nothing lost or duplicated
