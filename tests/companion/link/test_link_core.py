"""The sans-I/O core on a fake clock (MAVSDK's FakeTime style): bytes and µs in, frames and events out."""

from __future__ import annotations

import math

import pytest
from link_harness import d, frame, highres_imu

from companion.link import (
    CommandOutcome,
    ImuSample,
    LinkConfig,
    LinkState,
    LinkStateChanged,
    MavResult,
    NotConnected,
    RateWarning,
    StatusText,
    StreamState,
    UwbRange,
    VehicleLinkCore,
)
from companion.link.command_client import CommandDenied, CommandTimeout, error_for

MS = 1000
S = 1_000_000


def _decode(outs):
    mav = d.MAVLink(None)
    mav.robust_parsing = True
    msgs = []
    for o in outs:
        if isinstance(o, bytes):
            msgs += [m for m in mav.parse_buffer(o) or [] if m.get_type() != "BAD_DATA"]
    return msgs


def _events(outs, kind):
    return [o for o in outs if isinstance(o, kind)]


def _hb(sysid=1, compid=1, mav_type=2, autopilot=12, custom=0x03040000, base=29):
    return frame(d.MAVLink_heartbeat_message(mav_type, autopilot, base, custom, 3, 3), sysid, compid)


def _ack(command, result, sysid=1, compid=1, progress=0, target=(1, 191)):
    return frame(d.MAVLink_command_ack_message(command, result, progress, 0, *target), sysid, compid)


def _connected(config: LinkConfig | None = None, now_us: int = 0) -> VehicleLinkCore:
    core = VehicleLinkCore(config or LinkConfig(stream_rates_hz={}), now_us=now_us)
    core.receive(_hb(), now_us)
    assert core.state == LinkState.CONNECTED
    return core


# ----------------------------------------------------------------------------------------- heartbeat
def test_heartbeats_go_out_every_second_without_bursting_after_a_stall():
    core = VehicleLinkCore(LinkConfig(stream_rates_hz={}))
    (hb,) = _decode(core.on_tick(0))
    assert hb.get_type() == "HEARTBEAT" and (hb.type, hb.autopilot, hb.system_status) == (18, 8, 4)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert core.next_deadline_us() == 1 * S
    assert _decode(core.on_tick(999_999)) == []
    assert len(_decode(core.on_tick(1 * S))) == 1
    assert len(_decode(core.on_tick(5_500_000))) == 1  # stalled 3.5 s: one heartbeat, not four
    assert core.next_deadline_us() == 6_500_000


# ---------------------------------------------------------------------------------- discovery, watchdog
def test_only_an_autopilot_heartbeat_discovers_the_vehicle():
    core = VehicleLinkCore(LinkConfig(stream_rates_hz={}))
    core.receive(frame(highres_imu(10)), 0)
    core.receive(_hb(sysid=255, compid=190, mav_type=6, autopilot=8), 0)  # a GCS
    core.receive(_hb(sysid=1, compid=1, mav_type=18, autopilot=8), 0)  # a companion on compid 1
    assert core.state == LinkState.SEARCHING and core.target_system is None
    assert core.stats.dropped == {"no_vehicle": 1, "not_autopilot": 1}
    outs = core.receive(_hb(sysid=3), 5 * MS)
    (ev,) = _events(outs, LinkStateChanged)
    assert (ev.state, ev.previous, ev.sysid, ev.t_us) == (LinkState.CONNECTED, LinkState.SEARCHING, 3, 5 * MS)
    assert core.target_system == 3
    core.receive(frame(highres_imu(10), sysid=4), 6 * MS)
    assert core.stats.dropped["wrong_sysid"] == 1


def test_a_configured_target_system_ignores_other_autopilots():
    core = VehicleLinkCore(LinkConfig(target_system=2, stream_rates_hz={}))
    core.receive(_hb(sysid=1), 0)
    assert core.state == LinkState.SEARCHING
    core.receive(_hb(sysid=2), 0)
    assert core.state == LinkState.CONNECTED and core.target_system == 2


def test_the_vehicle_is_lost_exactly_3_s_after_its_last_heartbeat_and_found_again():
    core = VehicleLinkCore(LinkConfig(stream_rates_hz={"HIGHRES_IMU": 100.0}))
    core.receive(_hb(), 0)
    core.receive(_hb(), 1 * S)
    assert core.next_deadline_us() <= 4 * S
    assert _events(core.on_tick(3_999_999), LinkStateChanged) == []
    (lost,) = _events(core.on_tick(4 * S), LinkStateChanged)
    assert (lost.state, lost.previous, lost.last_heartbeat_us) == (LinkState.LOST, LinkState.CONNECTED, 1 * S)
    with pytest.raises(NotConnected):
        core.command(400, (1.0,), 4 * S, call="arm()")
    outs = core.receive(_hb(), 6 * S)
    (back,) = _events(outs, LinkStateChanged)
    assert (back.state, back.previous) == (LinkState.CONNECTED, LinkState.LOST)
    requests = [m for m in _decode(outs) if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, int(m.param1), m.param2) for m in requests] == [(511, 105, 10000.0)]


# -------------------------------------------------------------------------------------------- commands
def test_retries_are_half_a_second_apart_with_increasing_confirmation_then_timeout():
    core = _connected()
    token, outs = core.command(400, (1.0, 0.0), 0, call="arm()")
    sends = [(0, _decode(outs))]
    for t in range(100 * MS, 2_000 * MS, 100 * MS):
        msgs = [m for m in _decode(core.on_tick(t)) if m.get_type() == "COMMAND_LONG"]
        if msgs:
            sends.append((t, msgs))
    assert [(t, m[0].confirmation) for t, m in sends] == [(0, 0), (500 * MS, 1), (1000 * MS, 2),
                                                          (1500 * MS, 3)]
    (out,) = [o for o in core.on_tick(2 * S) if isinstance(o, CommandOutcome)]
    assert (out.token, out.result, out.sends, out.call) == (token, MavResult.TIMEOUT, 4, "arm()")
    assert isinstance(error_for(out), CommandTimeout)


def test_do_set_mode_waits_for_the_second_ack():
    core = _connected()
    base, main, sub = core.set_mode_params("OFFBOARD")[:3]
    assert (base, main, sub) == (1.0, 6.0, 0.0)
    token, _ = core.command(176, (base, main, sub), 0, call="set_mode(OFFBOARD)")
    assert _events(core.receive(_ack(176, 0), 2 * MS), CommandOutcome) == []  # the receiver's ACCEPTED
    (out,) = _events(core.receive(_ack(176, 1), 10 * MS), CommandOutcome)  # the commander's verdict
    assert out.result == MavResult.TEMPORARILY_REJECTED and out.t_us == 10 * MS
    err = error_for(out)
    assert isinstance(err, CommandDenied) and err.result == MavResult.TEMPORARILY_REJECTED
    assert str(err) == "set_mode(OFFBOARD): TEMPORARILY_REJECTED"
    # a PX4 that sends one ACK only: the first ACCEPTED stands after the 0.3 s window, without re-sends
    core.command(176, (1.0, 4.0, 3.0), 20 * MS)
    core.receive(_ack(176, 0), 21 * MS)
    assert core.commands.next_deadline_us() == 321 * MS
    assert [m for m in _decode(core.on_tick(320 * MS)) if m.get_type() == "COMMAND_LONG"] == []
    (out,) = _events(core.on_tick(321 * MS), CommandOutcome)
    assert out.result == MavResult.ACCEPTED and out.sends == 1


def test_in_progress_stops_retries_and_extends_the_wait_to_3_s_per_update():
    core = _connected()
    core.command(31000, (), 0)
    core.receive(_ack(31000, 5, progress=10), 100 * MS)
    assert core.commands.next_deadline_us() == 3_100 * MS
    assert [m for m in _decode(core.on_tick(2_900 * MS)) if m.get_type() == "COMMAND_LONG"] == []
    core.receive(_ack(31000, 5, progress=60), 2_900 * MS)
    (out,) = _events(core.receive(_ack(31000, 0), 5_800 * MS), CommandOutcome)
    assert (out.result, out.sends) == (MavResult.ACCEPTED, 1)
    core.command(31000, (), 6 * S)
    core.receive(_ack(31000, 5), 6_100 * MS)
    (out,) = _events(core.on_tick(9_100 * MS), CommandOutcome)
    assert out.result == MavResult.TIMEOUT


def test_commands_with_the_same_id_queue_and_acks_are_matched_strictly():
    core = _connected()
    t1, o1 = core.command(400, (1.0,), 0)
    t2, o2 = core.command(400, (0.0,), 0)
    t3, o3 = core.command(22, (), 0)
    assert len(_decode(o1)) == 1 and o2 == [] and len(_decode(o3)) == 1
    core.receive(_ack(400, 0, target=(1, 99)), 1 * MS)  # for another component
    core.receive(_ack(400, 0, sysid=9), 1 * MS)  # from another system
    core.receive(_ack(178, 0), 1 * MS)  # nothing of ours is waiting for it
    assert core.stats.dropped == {"not_for_us": 1, "wrong_sysid": 1}
    assert core.commands.stats.stale_acks == 1
    outs = core.receive(_ack(400, 0), 2 * MS)
    (done,) = _events(outs, CommandOutcome)
    assert done.token == t1
    (nxt,) = [m for m in _decode(outs) if m.get_type() == "COMMAND_LONG"]
    assert nxt.command == 400 and nxt.param1 == 0.0  # the queued disarm goes out now
    (done,) = _events(core.receive(_ack(400, 77), 3 * MS), CommandOutcome)  # an undefined result code
    assert done.token == t2 and done.result == MavResult.FAILED


# --------------------------------------------------------------------------------------------- streams
def test_stream_requests_are_retried_until_acked_and_refusals_are_kept():
    core = VehicleLinkCore(LinkConfig(stream_rates_hz={"HIGHRES_IMU": 500.0, "ESC_STATUS": 50.0}))
    outs = core.receive(_hb(), 0)
    first = [m for m in _decode(outs) if m.get_type() == "COMMAND_LONG"]
    assert [(int(m.param1), m.param2) for m in first] == [(105, 2000.0)]  # one SET_MESSAGE_INTERVAL at a time
    for t in range(500 * MS, 2_001 * MS, 500 * MS):  # no ACK: four tries, then TIMEOUT
        core.receive(_hb(), t)
        core.on_tick(t)
    sent = [m for m in _decode(core.receive(_ack(511, 2), 2_001 * MS)) if m.get_type() == "COMMAND_LONG"]
    assert sent == []  # the ESC request went out at 2.0 s when the IMU one timed out: this DENIES it
    rates = core.rates(2_001 * MS)
    assert rates["ESC_STATUS"].state == StreamState.REFUSED
    assert rates["HIGHRES_IMU"].state == StreamState.PENDING
    core.receive(_hb(), 3 * S)
    msgs = _decode(core.on_tick(4 * S))  # 2 s after the timeout: the IMU request again
    assert [(m.command, int(m.param1)) for m in msgs if m.get_type() == "COMMAND_LONG"] == [(511, 105)]
    core.receive(_ack(511, 0), 4_001 * MS)
    assert core.rates(4_001 * MS)["HIGHRES_IMU"].state == StreamState.ACCEPTED
    assert core.rates(4_001 * MS)["ESC_STATUS"].state == StreamState.REFUSED  # never re-sent
    core.receive(_hb(), 6 * S)
    assert all(int(m.param1) != 291 for m in _decode(core.on_tick(8 * S)) if m.get_type() == "COMMAND_LONG")


def test_rate_verdicts_use_the_full_window_and_flag_a_slow_stream_once():
    core = VehicleLinkCore(LinkConfig(stream_rates_hz={"HIGHRES_IMU": 100.0}))
    core.receive(_hb(), 0)
    core.receive(_ack(511, 0), 1 * MS)
    warnings = []
    early = None
    t_imu = 0
    for t in range(2 * MS, 6 * S, MS):
        if t % 10_000 == 2_000 and (t < 3 * S or t % 20_000 == 2_000):  # 100 Hz, then 50 Hz from 3 s
            t_imu += 1
            core.receive(frame(highres_imu(t_imu)), t)
        if t % 500_000 == 0:
            core.receive(_hb(), t)
        warnings += _events(core.on_tick(t), RateWarning)
        if t == 1_500 * MS:
            assert core.rates(t)["HIGHRES_IMU"].ok is None  # the window after the ACK is not full yet
        if t == 2_500 * MS:
            early = core.rates(t)["HIGHRES_IMU"]
    assert early.ok is True and early.measured_hz == pytest.approx(100.0, abs=1.0)
    (w,) = warnings
    assert w.rate.ok is False and w.rate.requested_hz == 100.0
    assert 3_000 * MS < w.t_us <= 4_000 * MS  # flagged once the window has lost > 10 %
    assert 50.0 <= w.rate.measured_hz < 90.0
    assert core.rates(6 * S)["HIGHRES_IMU"].measured_hz == pytest.approx(50.0, abs=1.0)


# ---------------------------------------------------------------------------------------------- samples
def test_imu_samples_are_flu_checked_for_nan_order_instance_and_reboots():
    core = _connected()
    ok = _events(core.receive(frame(highres_imu(1000, accel_frd=(1.0, 2.0, -9.0), gyro_frd=(0.1, 0.2, 0.3))),
                              1 * MS), ImuSample)
    assert ok[0].accel_flu_m_s2 == pytest.approx((1.0, -2.0, 9.0)) and ok[0].gyro_flu_rad_s == pytest.approx(
        (0.1, -0.2, -0.3))
    assert ok[0].index == 0 and math.isnan(ok[0].mag_flu_gauss[0])
    cases = [highres_imu(2000, accel_frd=(math.nan, 0, 0)), highres_imu(500), highres_imu(1000)]
    for m in cases:
        assert _events(core.receive(frame(m), 2 * MS), ImuSample) == []
    other = highres_imu(3000)
    other.id = 1
    assert _events(core.receive(frame(other), 3 * MS), ImuSample) == []
    assert core.stats.dropped == {"nan": 1, "out_of_order": 1, "duplicate": 1, "other_instance": 1}
    core.receive(frame(highres_imu(5_000_000)), 4 * MS)
    (reboot,) = _events(core.receive(frame(highres_imu(100)), 5 * MS), ImuSample)  # 5 s backwards: a reboot
    assert reboot.index == 2 and core.stats.time_resets == 1


def test_uwb_ranges_keep_flags_and_reject_nonsense():
    core = _connected()
    def uwb(t, rng, seq, flags=0, std=0.1):
        return frame(d.MAVLink_uwb_range_message(t, rng, std, math.nan, 2, seq, flags), 1, 158)
    (a,) = _events(core.receive(uwb(100, 3.5, 1), 1 * MS), UwbRange)
    assert (a.anchor_id, a.range_m, a.compid, a.invalid) == (2, 3.5, 158, False)
    (b,) = _events(core.receive(uwb(100, 3.6, 2), 1 * MS), UwbRange)  # same µs, another exchange
    assert b.seq == 2
    assert _events(core.receive(uwb(100, 3.6, 2), 1 * MS), UwbRange) == []  # the same exchange again
    assert _events(core.receive(uwb(200, math.nan, 3), 1 * MS), UwbRange) == []
    assert _events(core.receive(uwb(300, -1.0, 4), 1 * MS), UwbRange) == []
    (c,) = _events(core.receive(uwb(400, math.nan, 5, flags=1), 1 * MS), UwbRange)  # the tag says: failed
    assert c.invalid and math.isnan(c.range_m)
    assert core.stats.dropped == {"duplicate": 1, "nan": 2}


def test_a_flood_is_cut_to_the_token_bucket_and_normal_traffic_continues():
    core = _connected(LinkConfig(stream_rates_hz={"HIGHRES_IMU": 1000.0}))
    outs = []
    for k in range(10_000):
        outs += core.receive(frame(highres_imu(1 + k)), 10 * MS)
    accepted = len(_events(outs, ImuSample))
    assert accepted == 1000  # 4 kHz limit, 0.25 s of burst
    assert core.stats.dropped["flood"] == 9000
    assert len(_events(core.receive(frame(highres_imu(20_000)), 11 * MS), ImuSample)) == 1  # 1 ms refills 4


# -------------------------------------------------------------------------------------- answers, texts
def test_ping_timesync_commands_to_us_statustext_and_echoes():
    core = _connected()
    (pong,) = _decode(core.receive(frame(d.MAVLink_ping_message(77, 5, 0, 0)), 1 * MS))
    assert (pong.get_type(), pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (
        "PING", 77, 5, 1, 1)
    # no vehicle time known yet: no answer
    assert _decode(core.receive(frame(d.MAVLink_timesync_message(0, 123)), 1 * MS)) == []
    for k, latency in enumerate((900, 300, 700)):  # vehicle clock 5 ms ahead of ours, variable latency
        t_rx = 100 * MS + 10 * MS * k
        core.receive(frame(highres_imu(t_rx + 5 * MS - latency)), t_rx)
    assert core.vehicle_time_us(200 * MS) == 200 * MS + 5 * MS - 300  # the least-delayed sample wins
    (ts,) = _decode(core.receive(frame(d.MAVLink_timesync_message(0, 999)), 200 * MS))
    assert (ts.tc1, ts.ts1) == ((200 * MS + 4700) * 1000, 999)
    (nack,) = _decode(core.receive(frame(d.MAVLink_command_long_message(1, 191, 520, 0, 1, 0, 0, 0, 0, 0, 0)),
                                   1 * MS))
    assert (nack.get_type(), nack.command, nack.result, nack.target_component) == ("COMMAND_ACK", 520, 3, 1)
    texts = []
    for k, chunk in enumerate([b"A" * 50, b"B" * 50, b"end"]):
        msg = d.MAVLink_statustext_message(4, chunk, 7, k)
        texts += _events(core.receive(frame(msg), 1 * MS), StatusText)
    texts += _events(core.receive(frame(d.MAVLink_statustext_message(6, b"Armed by external command\t")),
                                  1 * MS), StatusText)
    assert [t.text for t in texts] == ["A" * 50 + "B" * 50 + "end", "Armed by external command\t"]
    assert texts[0].severity == 4
    core.receive(_hb(sysid=1, compid=191, mav_type=18, autopilot=8), 1 * MS)
    assert core.stats.dropped == {"own_echo": 1}


def test_config_is_validated_with_clear_messages():
    with pytest.raises(ValueError, match="unknown MAVLink message 'HIGHRES_IMUX'"):
        VehicleLinkCore(LinkConfig(stream_rates_hz={"HIGHRES_IMUX": 10.0}))
    with pytest.raises(ValueError, match="rate of ESC_STATUS must be a finite number of Hz >= 0"):
        VehicleLinkCore(LinkConfig(stream_rates_hz={"ESC_STATUS": -1.0}))
    with pytest.raises(ValueError, match="odometry_frame must be MAV_FRAME_LOCAL_FRD"):
        LinkConfig(odometry_frame=18)
    with pytest.raises(ValueError, match="1..255"):
        LinkConfig(component_id=0)


def test_command_params_are_nan_padded_and_never_more_than_seven():
    core = _connected()
    _, outs = core.command(400, (1.0,), 0)
    (m,) = _decode(outs)
    assert m.param1 == 1.0 and all(math.isnan(p) for p in (m.param2, m.param3, m.param4, m.param5, m.param6,
                                                             m.param7))
    with pytest.raises(ValueError, match="7 params, got 8"):
        core.command(22, (0.0,) * 8, 0)


def test_set_decoder_adds_a_decoder_for_a_message_the_link_ignores_even_after_it_was_seen():
    core = _connected()
    servo = frame(d.MAVLink_servo_output_raw_message(1000, 0, *([1500] * 8)), 1, 1)
    ignored = core.stats.ignored
    core.receive(servo, 1000)
    assert core.stats.ignored == ignored + 1  # not decoded by the link itself
    got = []
    core.set_decoder(36, lambda f, now_us, out: (got.append((f.msgid, now_us)), out.append("servo")))
    assert core.receive(servo, 2000) == ["servo"] and got == [(36, 2000)]
    other = frame(d.MAVLink_servo_output_raw_message(1000, 0, *([1500] * 8)), 7, 1)  # another system
    core.receive(other, 3000)
    assert got == [(36, 2000)]  # the sysid check still applies
