"""Command service: ACK rules, target filtering, retries, NaN defaults, double ACK of DO_SET_MODE, requests."""

from __future__ import annotations

import math

from sitl.mavlink.endpoint import MavlinkEndpoint
from uwbproto.dialect import uwb as d
from uwbproto.mavlink import MavResult

NAN = math.nan


def cmd(command, *p, ts=1, tc=1, confirmation=0):
    p = list(p) + [0.0] * (7 - len(p))
    return d.MAVLink_command_long_message(ts, tc, command, confirmation, *p)


def acks(msgs):
    return [m for m in msgs if m.get_type() == "COMMAND_ACK"]


def test_arm_is_acked_to_the_requester_with_statustext_first(gcs, vehicle):
    out = gcs.send(cmd(400, 1))
    assert [m.get_type() for m in out] == ["COMMAND_ACK"]  # STATUSTEXT comes with the snapshot queue
    a = out[0]
    assert (a.command, a.result, a.target_system, a.target_component) == (400, 0, 255, 190)
    assert vehicle.armed
    texts = [m.text for m in gcs.tick(0) if m.get_type() == "STATUSTEXT"]
    assert texts == []  # no GCS heartbeat seen on this link yet: PX4 sends no STATUSTEXT
    gcs.send(d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), now_us=3_000_000)
    gcs.send(cmd(400, 0), now_us=3_000_000)
    gcs.send(cmd(400, 1), now_us=3_100_000)  # outside the retry window: a new arm
    assert "Armed by external command\t" in [m.text for m in gcs.tick(3_200_000) if m.get_type() == "STATUSTEXT"]


def test_targets_zero_and_own_are_served_others_ignored(gcs):
    assert acks(gcs.send(cmd(400, 1, ts=0, tc=0)))
    assert acks(gcs.send(cmd(400, 1, ts=1, tc=0)))
    assert gcs.send(cmd(400, 1, ts=2, tc=1)) == []
    assert gcs.send(cmd(400, 1, ts=1, tc=50)) == []


def test_retry_with_same_confirmation_replays_the_ack_without_rerunning(gcs, endpoint, vehicle):
    first = acks(gcs.send(cmd(22, *([NAN] * 7)), now_us=0))
    calls = len(vehicle.calls)
    again = acks(gcs.send(cmd(22, *([NAN] * 7)), now_us=500_000))
    assert [a.result for a in first] == [a.result for a in again] == [0]
    assert len(vehicle.calls) == calls  # handler ran once
    acks(gcs.send(cmd(22, *([NAN] * 7)), now_us=3_000_000))  # after the retry window: a new command
    assert len(vehicle.calls) == calls + 1


def test_nan_params_reach_the_vehicle_as_defaults(gcs, vehicle):
    gcs.send(cmd(22, *([NAN] * 7)))
    assert vehicle.calls[-1] == ("takeoff", None)


def test_unknown_command_is_unsupported(gcs):
    assert acks(gcs.send(cmd(31999)))[0].result == MavResult.UNSUPPORTED


def test_disarm_in_air_is_temporarily_rejected_with_px4_text(gcs, vehicle):
    gcs.send(d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    vehicle.landed = 2
    out = gcs.send(cmd(400, 0))
    assert acks(out)[0].result == MavResult.TEMPORARILY_REJECTED
    assert [m.text for m in out if m.get_type() == "STATUSTEXT"] == ["Disarming denied: not landed\t"]


def test_do_set_mode_gets_two_acks_first_accepted_then_verdict(vehicle, params, gcs):
    ep = MavlinkEndpoint(vehicle, params)  # default: verdict 8 ms later
    gcs.ep = ep
    first = acks(gcs.send(cmd(176, 1, 6, 0), now_us=0))
    assert [a.result for a in first] == [MavResult.ACCEPTED]
    later = acks(gcs.tick(8_000))
    assert [a.result for a in later] == [MavResult.TEMPORARILY_REJECTED]  # offboard without setpoints


def test_inject_failure_ack_goes_to_zero_zero(gcs):
    a = acks(gcs.send(cmd(420, 101, 1, 1)))[0]
    assert (a.result, a.target_system, a.target_component) == (0, 0, 0)


def test_request_message_autopilot_version_and_legacy_520(api):
    out = api.send(cmd(512, 148))
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    v = out[1]
    assert v.capabilities == 59647 and v.flight_sw_version == 17826047 and v.os_sw_version == 101854463
    assert list(v.flight_custom_version) == [0, 0, 0, 87, 145, 83, 163, 110] and v.uid == 5283920058631409231
    out = api.send(cmd(520, 1))
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    home = api.send(cmd(512, 242))
    assert [m.get_type() for m in home] == ["COMMAND_ACK", "HOME_POSITION"]
    assert acks(api.send(cmd(512, 9999)))[0].result == MavResult.DENIED


def test_set_and_get_message_interval_per_link(api, endpoint):
    assert acks(api.send(cmd(511, 105, 1000)))[0].result == 0
    assert endpoint.stream_interval_us("onboard", "HIGHRES_IMU") == 1000
    assert endpoint.stream_interval_us("gcs", "HIGHRES_IMU") == -1  # other link untouched
    out = api.send(cmd(510, 105))
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "MESSAGE_INTERVAL"] and out[1].interval_us == 1000
    api.send(cmd(511, 105, -1))
    assert endpoint.stream_interval_us("onboard", "HIGHRES_IMU") == -1
    api.send(cmd(511, 105, 0))
    assert endpoint.stream_interval_us("onboard", "HIGHRES_IMU") == 20_000  # default 50 Hz


def test_command_int_reposition_converts_global_relative_frame_to_amsl_and_yaw_to_enu(gcs, vehicle):
    msg = d.MAVLink_command_int_message(1, 1, 6, 192, 0, 0, -1, 1, 0, 0.0, 473977420, 85455940, 10.0)
    assert acks(gcs.send(msg))[0].result == 0
    _, pos, yaw, speed, change = vehicle.calls[-1]
    assert pos.alt_amsl_m == 498.0 and abs(pos.lat_deg - 47.397742) < 1e-9
    assert abs(yaw - math.pi / 2) < 1e-12 and speed is None and change is True
