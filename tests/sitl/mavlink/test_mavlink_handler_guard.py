"""No exception escapes a datagram handler: every inbound handler is made to raise (monkeypatch) and the
vehicle logs it, counts it, answers with the protocol's error where there is one, and keeps answering."""

from __future__ import annotations

import logging

import pytest

from sitl.mavlink import endpoint as endpoint_module
from uwbproto.dialect import uwb as d

MAV_RESULT_FAILED = 4
MAV_MISSION_ERROR = 1


class Boom(RuntimeError):
    pass


def _raise(*_a, **_k):
    raise Boom("injected")


def _inbound_messages() -> dict[str, object]:
    """One message per inbound handler, addressed to the vehicle (1/1)."""
    nan = float("nan")
    return {
        "COMMAND_LONG": d.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        "COMMAND_INT": d.MAVLink_command_int_message(1, 1, 0, 192, 0, 0, -1, 1, 0, nan, 0, 0, 10.0),
        "PARAM_REQUEST_READ": d.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1),
        "PARAM_REQUEST_LIST": d.MAVLink_param_request_list_message(1, 1),
        "PARAM_SET": d.MAVLink_param_set_message(1, 1, b"MPC_XY_CRUISE", 4.0, 9),
        "MISSION_COUNT": d.MAVLink_mission_count_message(1, 1, 2, 0),
        "MISSION_ITEM_INT": d.MAVLink_mission_item_int_message(1, 1, 0, 3, 16, 0, 1, 0, 1, 0, nan, 473977000,
                                                               85456000, 5.0, 0),
        "MISSION_REQUEST_LIST": d.MAVLink_mission_request_list_message(1, 1, 0),
        "MISSION_REQUEST_INT": d.MAVLink_mission_request_int_message(1, 1, 0, 0),
        "MISSION_CLEAR_ALL": d.MAVLink_mission_clear_all_message(1, 1, 0),
        "SET_POSITION_TARGET_LOCAL_NED": d.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0b110111111000, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0),
        "SET_ATTITUDE_TARGET": d.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5),
        "MANUAL_CONTROL": d.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0),
        "VISION_POSITION_ESTIMATE": d.MAVLink_vision_position_estimate_message(0, 1.0, 2.0, -3.0, 0, 0, 0),
    }


def _ping(gcs, seq: int) -> list:
    return [m for m in gcs.send(d.MAVLink_ping_message(123, seq, 0, 0)) if m.get_type() == "PING"]


def test_every_inbound_handler_raising_is_answered_counted_and_the_vehicle_keeps_answering(
        gcs, endpoint, monkeypatch, caplog):
    for svc in (endpoint.commands, endpoint.param_service, endpoint.mission):
        monkeypatch.setattr(svc, "on_message", _raise)
    for kind in list(endpoint_module._INPUT_HANDLERS):  # noqa: SLF001
        monkeypatch.setitem(endpoint_module._INPUT_HANDLERS, kind, _raise)  # noqa: SLF001
    msgs = _inbound_messages()
    caplog.set_level(logging.WARNING, logger="sitl.mavlink")
    for n, (kind, msg) in enumerate(msgs.items()):
        answers = gcs.send(msg)  # must not raise
        if kind.startswith("COMMAND_"):
            acks = [m for m in answers if m.get_type() == "COMMAND_ACK"]
            assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == [
                (msg.command, MAV_RESULT_FAILED, 255, 190)]
        elif kind.startswith("MISSION_"):
            acks = [m for m in answers if m.get_type() == "MISSION_ACK"]
            assert [(a.type, a.target_system) for a in acks] == [(MAV_MISSION_ERROR, 255)]
        else:
            assert answers == []  # PARAM_* and streams in have no error answer
        assert endpoint.stats.handler_errors == n + 1
        assert endpoint.stats.last_error == f"{kind}: Boom: injected"
        assert len(_ping(gcs, n)) == 1  # the vehicle still answers
    assert sum("Boom: injected" in r.getMessage() for r in caplog.records) == len(msgs)
    # the streams keep flowing
    assert any(m.get_type() == "HEARTBEAT" for m in gcs.tick(5_000_000))


def test_a_raising_dispatch_never_escapes_on_bytes(gcs, endpoint, monkeypatch):
    monkeypatch.setattr(endpoint, "_handle", _raise)
    for msg in _inbound_messages().values():
        gcs.send(msg)
    assert endpoint.stats.handler_errors == len(_inbound_messages())
    assert any(m.get_type() == "HEARTBEAT" for m in gcs.tick(5_000_000))


@pytest.mark.parametrize("stage", ["parser", "encode"])
def test_parser_or_encoder_faults_are_contained(gcs, endpoint, monkeypatch, stage):
    if stage == "parser":
        monkeypatch.setattr(endpoint.links["gcs"].parser, "feed", _raise)
    else:
        monkeypatch.setattr(endpoint, "_emit", _raise)
    assert gcs.send(d.MAVLink_ping_message(1, 1, 0, 0)) == []
    assert endpoint.stats.handler_errors == 1 and endpoint.stats.last_error.startswith(stage)


def test_a_stream_that_cannot_be_built_does_not_stop_the_others(gcs, endpoint, monkeypatch):
    orig = endpoint_module.build_payloads  # the streams' builder (packs payloads without message objects)

    def build(name, snap, ctx):  # noqa: ANN001, ANN202
        if name == "ATTITUDE":
            raise Boom("injected")
        return orig(name, snap, ctx)

    monkeypatch.setattr(endpoint_module, "build_payloads", build)
    kinds = {m.get_type() for t in range(0, 3_000_000, 100_000) for m in gcs.tick(t)}
    assert "ATTITUDE" not in kinds and {"HEARTBEAT", "SYS_STATUS"} <= kinds
    assert endpoint.stats.handler_errors >= 2 and endpoint.stats.last_error == "stream ATTITUDE: Boom: injected"
