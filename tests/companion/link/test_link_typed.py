"""The link on the typed in-process pipe: Frame records handed over by the vehicle are counted, ordered and
dropped exactly as the same frames parsed from bytes; the typed path keeps the unsigned-frame rule of signing;
a real SITL vehicle in lockstep gives the same events and statistics in both pipe modes."""

from __future__ import annotations

import asyncio
import math

from link_harness import d

from companion.link import LinkConfig, LinkState, VehicleLink, VehicleLinkCore
from companion.link.transport import PipeTransport
from sitl.mavlink.transport import InMemoryTransport, pipe_pair
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario
from uwbproto.framing import FrameEncoder, SigningState

KEY = bytes(range(100, 132))
MS = 1000


def _imu(t_us: int, ax: float = 0.1, instance: int = 0) -> object:
    return d.MAVLink_highres_imu_message(t_us, ax, -0.2, -9.81, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0,
                                         20.0, 0x1FF, instance)


def _traffic() -> list[tuple[int, int, object]]:
    """(sysid, compid, message) in arrival order: every drop rule of the link gets at least one case."""
    hb = d.MAVLink_heartbeat_message(2, 12, 29, 0x03040000, 3, 3)
    out: list[tuple[int, int, object]] = [(1, 1, _imu(1000)), (1, 1, hb)]  # no_vehicle, then discovery
    for k in range(1, 40):
        out.append((1, 1, _imu(1000 + k * 1000)))
    out += [
        (1, 1, _imu(20_000)),                       # out_of_order
        (1, 1, _imu(40_000)),                       # duplicate
        (1, 1, _imu(50_000, ax=math.nan)),          # nan
        (1, 1, _imu(51_000, instance=1)),           # other_instance
        (42, 1, _imu(52_000)),                      # wrong_sysid
        (1, 191, _imu(53_000)),                     # own_echo
        (1, 1, d.MAVLink_esc_status_message(0, 60_000, [1000, 2000, 3000, 4000], [0.0] * 4, [0.0] * 4)),
        (1, 1, d.MAVLink_uwb_range_message(61_000, 3.25, 0.1, -80, 2, 7, 0)),
        (1, 1, d.MAVLink_servo_output_raw_message(62_000, 0, *([1500] * 8))),  # not consumed: ignored
        (1, 1, d.MAVLink_statustext_message(4, b"typed", 0, 0)),
        (1, 1, d.MAVLink_command_ack_message(176, 0, 0, 0, 1, 77)),           # not_for_us
    ]
    out += [(1, 1, d.MAVLink_attitude_message(70 + k, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)) for k in range(400)]  # flood
    return out


def _run(typed: bool, config: LinkConfig, signing: SigningState | None = None,
         unsigned: range = range(0)) -> tuple[VehicleLinkCore, list[str]]:
    core = VehicleLinkCore(config)
    encoders: dict[tuple[int, int], FrameEncoder] = {}
    trace: list[str] = []
    for k, (sysid, compid, msg) in enumerate(_traffic()):
        enc = encoders.get((sysid, compid))
        if enc is None:
            enc = encoders[(sysid, compid)] = FrameEncoder(sysid, compid, signing if sysid == 1 else None)
        if signing is not None:
            signing.sign_outgoing = k not in unsigned
        data = enc.frame_message(msg) if typed else enc.encode_message(msg)
        trace += [repr(o) for o in core.receive(data, 10 * MS + k * 100)]
    return core, trace


def _stats(core: VehicleLinkCore) -> tuple[object, ...]:
    s, p = core.stats, core.stats.parser
    return (s.rx_bytes, s.rx_chunks, s.rx_frames, s.samples, s.ignored, s.time_resets, dict(s.dropped),
            dict(s.by_msgid), p.frames, p.signed, p.unsigned_rejected, p.bytes_discarded)


def test_typed_frames_are_counted_and_dropped_as_the_same_frames_parsed_from_bytes() -> None:
    cfg = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 1000.0, "ATTITUDE": 50.0})
    core_b, trace_b = _run(False, cfg)
    core_t, trace_t = _run(True, cfg)
    assert core_t.state == LinkState.CONNECTED
    assert trace_t == trace_b and len(trace_t) > 40
    assert _stats(core_t) == _stats(core_b)
    dropped = core_t.stats.dropped
    for reason in ("no_vehicle", "out_of_order", "duplicate", "nan", "other_instance", "wrong_sysid", "own_echo",
                   "not_for_us", "flood"):
        assert dropped.get(reason, 0) >= 1, (reason, dropped)
    assert core_t.stats.ignored == 1 and core_t.stats.samples == 39 + 1 + 1  # 39 IMU, ESC, UWB
    assert core_t.stats.rx_bytes > 0 and core_t.stats.parser.bytes_discarded == 0


def test_signing_the_typed_path_refuses_unsigned_frames_as_the_parser_does() -> None:
    cfg = LinkConfig(stream_rates_hz={}, signing_key=KEY)
    # the vehicle leaves 20 IMU messages after the discovering HEARTBEAT unsigned: refused, as the stranger's one
    core_b, trace_b = _run(False, cfg, SigningState(KEY, timestamp=5000), unsigned=range(2, 22))
    core_t, trace_t = _run(True, cfg, SigningState(KEY, timestamp=5000), unsigned=range(2, 22))
    assert trace_t == trace_b
    st_b, st_t = _stats(core_b), _stats(core_t)
    assert st_t == st_b
    p = core_t.stats.parser
    assert p.unsigned_rejected == 20 + 1 and p.signed == p.frames > 100  # + the other system's unsigned IMU
    assert core_t.stats.rejected()["unsigned_rejected"] == 21
    assert core_t.stats.samples == 39 - 20 + 2  # the signed IMU samples, ESC, UWB


def _lockstep(mode: str, seconds: float) -> tuple[VehicleLinkCore, list[str], PipeTransport]:
    inst = SitlInstance(load_scenario("hover"))
    vehicle_end, companion_end = pipe_pair(mode)
    transport = InMemoryTransport(inst.endpoint, {"onboard": vehicle_end})
    link = PipeTransport(companion_end)
    core = VehicleLinkCore(LinkConfig(expected_rates_hz={"UWB_RANGE": 40.0}))
    trace: list[str] = []

    def handle(outs: list[object]) -> None:
        for o in outs:
            if isinstance(o, bytes):
                link.send(o)
            else:
                trace.append(repr(o))

    for _ in range(round(seconds * 1000)):
        inst.step()
        now = inst.now_us
        transport.pump(now)
        while (data := link.recv_nowait()) is not None:
            handle(core.receive(data, now))
        handle(core.on_tick(now))
    return core, trace, link


def test_a_sitl_vehicle_gives_the_same_events_and_statistics_over_both_pipe_modes() -> None:
    core_b, trace_b, link_b = _lockstep("bytes", 3.0)
    core_t, trace_t, link_t = _lockstep("typed", 3.0)
    assert core_t.state == LinkState.CONNECTED
    assert trace_t == trace_b
    assert _stats(core_t) == _stats(core_b)
    assert link_t.stats == link_b.stats  # the pipe transport counts the encoded length for a Frame too
    by = core_t.stats.by_message()
    assert by["HIGHRES_IMU"] > 2500 and by["UWB_RANGE"] > 80 and by["HEARTBEAT"] >= 3, by
    assert sum(1 for line in trace_t if line.startswith("ImuSample(")) > 2500
    assert core_t.stats.dropped == core_b.stats.dropped


def test_receive_into_one_list_gives_the_outputs_of_receive_per_frame() -> None:
    """`receive(..., out=)` (one list for a burst, as the shell's rx task uses it) appends exactly what separate
    calls return, in order, with the same statistics."""
    cfg = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 1000.0, "ATTITUDE": 50.0})
    core_1, core_2 = VehicleLinkCore(cfg), VehicleLinkCore(cfg)
    enc = FrameEncoder(1, 1)
    frames = [enc.frame_message(msg) for sysid, _, msg in _traffic() if sysid == 1]
    per_frame: list[object] = []
    burst: list[object] = []
    for k, f in enumerate(frames):
        now = 10 * MS + (k // 4) * 100                       # bursts of four at one loop time
        per_frame += core_1.receive(f, now)
        assert core_2.receive(f, now, out=burst) is burst
    assert [repr(o) for o in burst] == [repr(o) for o in per_frame] and len(burst) > 40
    assert _stats(core_2) == _stats(core_1)


def test_a_burst_is_dispatched_with_state_callbacks_as_of_their_frame() -> None:
    """Frames waiting together are decoded in one rx wake-up; the HEARTBEAT that connects has its outputs
    dispatched before the IMU frames after it are decoded: its state callback sees no sample yet, and the
    IMU queue gets every sample of the burst in order."""
    async def main() -> tuple[list[tuple[object, int, int | None]], list[int]]:
        vehicle, companion = pipe_pair("typed")
        enc = FrameEncoder(1, 1)
        seen: list[tuple[object, int, int | None]] = []
        async with VehicleLink.connect(companion, config=LinkConfig(stream_rates_hz={})) as link:
            link.on_state_change(lambda ev: seen.append((ev.state, link.stats.samples, link.vehicle_time_us())))
            burst = [_imu(1000), d.MAVLink_heartbeat_message(2, 12, 29, 0x03040000, 3, 3)]
            burst += [_imu(1000 + k * 1000) for k in range(1, 6)]
            for msg in burst:
                vehicle.send(enc.frame_message(msg))
            await link.wait_connected()
            while link.imu.qsize() < 5:
                await asyncio.sleep(0)
            return seen, [s.t_us for s in link.imu.drain()]

    seen, stamps = asyncio.run(main())
    assert seen == [(LinkState.CONNECTED, 0, None)]
    assert stamps == [2000, 3000, 4000, 5000, 6000]
