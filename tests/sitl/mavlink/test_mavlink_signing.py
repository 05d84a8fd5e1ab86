"""MAVLink 2 signing on the vehicle: a pymavlink GCS with its own ``setup_signing`` talks to it both ways, unsigned
commands of a third client are refused and counted, SETUP_SIGNING only on allowed links, the signing timestamp
survives restarts without reuse, and the key file options of ``uwb-sitl serve`` refuse unsafe files."""

from __future__ import annotations

import asyncio
import json
import os
import time

import pytest
from mavlink_fake_vehicle import Client, FakeVehicle, recv_match

from sitl import cli
from sitl.mavlink.endpoint import SIGNING_RESERVE_TICKS, MavlinkEndpoint
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.transport import (
    SigningFileError,
    SigningStateFile,
    UdpLinkConfig,
    UdpTransport,
    read_key_file,
)
from sitl.testing import free_port
from uwbproto.dialect import uwb as d
from uwbproto.framing import FrameEncoder, FrameParser, SigningState, signing_timestamp_from_unix

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


def _ts_of(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def _signed_endpoint(**kw) -> tuple[MavlinkEndpoint, FakeVehicle]:
    params = ParameterTable.load()
    vehicle = FakeVehicle(params)
    ts0 = signing_timestamp_from_unix(time.time())
    return MavlinkEndpoint(vehicle, params, signing_key=KEY, signing_initial_timestamp=ts0, second_ack_delay_us=0,
                           **kw), vehicle


def _arm_cmd() -> d.MAVLink_command_long_message:
    return d.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def _setpoint() -> d.MAVLink_set_position_target_local_ned_message:
    return d.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b110111111000, 1.0, 2.0, -3.0,
                                                           0, 0, 0, 0, 0, 0, 0, 0)


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_a_pymavlink_gcs_with_signing_talks_to_the_vehicle_both_ways_over_udp():
    from pymavlink import mavutil

    endpoint, vehicle = _signed_endpoint()
    port = free_port()
    links = [UdpLinkConfig("onboard", "onboard", "127.0.0.1", 0, "127.0.0.1", free_port()),
             UdpLinkConfig("gcs", "gcs", "127.0.0.1", 0, "127.0.0.1", port)]
    t0 = time.monotonic_ns()

    async def scenario():
        async with UdpTransport(endpoint, links, lambda: (time.monotonic_ns() - t0) // 1000):
            gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
            async def recv(kind, cond=lambda m: True, timeout_s=3.0):
                return await recv_match(gcs, kind, cond, timeout_s)

            await recv("HEARTBEAT")  # mavutil switches its codec to MAVLink 2 on the first v2 frame: sign after it
            gcs.setup_signing(KEY, sign_outgoing=True)
            hb = await recv("HEARTBEAT")
            assert hb._signed  # pymavlink checked the vehicle's signature with its own key
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            gcs.arducopter_arm()
            ack = await recv("COMMAND_ACK", lambda m: m.command == 400)
            assert ack.result == 0 and ack._signed and vehicle.armed
            gcs.close()

    asyncio.run(scenario())
    rep = endpoint.signing_report()["gcs"]
    assert rep["signed"] >= 2 and rep["unsigned_rejected"] == 0 and rep["bad_signature"] == 0


def test_unsigned_commands_and_setpoints_of_a_third_client_are_refused_and_counted():
    endpoint, vehicle = _signed_endpoint()
    intruder = Client(endpoint, "onboard", sysid=42, compid=191)  # pymavlink codec without a key
    assert intruder.send(_arm_cmd(), 1000) == []  # no COMMAND_ACK: the frame never reached the command service
    assert intruder.send(_setpoint(), 2000) == []
    assert not vehicle.armed and vehicle.position_targets == []
    radio = d.MAVLink_radio_status_message(200, 190, 80, 10, 5, 0, 0)
    intruder.send(radio, 3000)  # the spec's exception: RADIO_STATUS passes unsigned
    assert endpoint.stats.received == 1
    # a frame signed with another key is counted as a bad signature, not executed
    wrong = FrameEncoder(42, 191, SigningState(OTHER_KEY, timestamp=signing_timestamp_from_unix(time.time())))
    endpoint.on_bytes("onboard", wrong.encode_message(_arm_cmd()), 4000)
    assert not vehicle.armed
    rep = endpoint.signing_report()["onboard"]
    assert rep == {"signed": 0, "unsigned_rejected": 2, "bad_signature": 1}
    # the same command signed with the right key is executed and answered with a signed ACK
    good = FrameEncoder(42, 191, SigningState(KEY, timestamp=signing_timestamp_from_unix(time.time())))
    out = endpoint.on_bytes("onboard", good.encode_message(_arm_cmd()), 5000)
    assert vehicle.armed and out
    parser = FrameParser(SigningState(KEY))
    frames = [f for _, data in out for f in parser.feed(data)]
    assert [f.msgid for f in frames] == [77] and frames[0].signed
    # a replay of an accepted frame is refused
    replay = good.encode_message(_arm_cmd())
    endpoint.on_bytes("onboard", replay, 6000)
    endpoint.on_bytes("onboard", replay, 7000)
    assert endpoint.signing_report()["onboard"]["bad_signature"] == 2


def test_setup_signing_is_honoured_only_on_the_allowed_link():
    params = ParameterTable.load()
    vehicle = FakeVehicle(params)
    endpoint = MavlinkEndpoint(vehicle, params, second_ack_delay_us=0)  # no key yet
    ts = signing_timestamp_from_unix(time.time())
    msg = d.MAVLink_setup_signing_message(1, 1, KEY, ts)
    Client(endpoint, "onboard", sysid=42, compid=191).send(msg, 1000)
    assert endpoint.signing is None and endpoint.stats.setup_signing_refused == 1
    gcs = Client(endpoint, "gcs")
    gcs.send(msg, 2000)
    assert endpoint.signing is not None and endpoint.signing.secret_key == KEY
    assert endpoint.signing.timestamp >= ts and endpoint.stats.setup_signing_accepted == 1
    # from now on the vehicle signs, and an unsigned arm from the GCS is refused
    gcs.send(_arm_cmd(), 3000)
    assert not vehicle.armed and endpoint.signing_report()["gcs"]["unsigned_rejected"] == 1
    out = endpoint.on_tick(1_000_000)
    assert out and all(FrameParser(SigningState(KEY)).feed(data)[0].signed for _, data in out[:5])
    # a signed SETUP_SIGNING with the all-zero key switches signing off again
    enc = FrameEncoder(255, 190, SigningState(KEY, timestamp=endpoint.signing.timestamp + 10))
    endpoint.on_bytes("gcs", enc.encode_message(d.MAVLink_setup_signing_message(1, 1, bytes(32), 0)), 4000)
    assert endpoint.signing is None and endpoint.stats.setup_signing_accepted == 2


def test_a_restart_never_reuses_signing_timestamps_even_when_the_wall_clock_goes_back(tmp_path):
    path = tmp_path / "vehicle.key.state"
    wall = 1_800_000_000.0  # unix s; the vehicle's clock at the first start
    last_used = []
    for run in range(3):
        state = SigningStateFile(path, configured_key=KEY)
        ts0 = state.initial_timestamp(unix_s=wall - 3600.0 * run)  # every restart the RTC is an hour earlier
        params = ParameterTable.load()
        endpoint = MavlinkEndpoint(FakeVehicle(params), params, signing_key=state.key, signing_initial_timestamp=ts0,
                                   signing_store=state)
        used = []
        for k in range(1, 300):  # 3 s of vehicle time, ticked at 100 Hz
            used += [_ts_of(data) for _, data in endpoint.on_tick(k * 10_000)]
            endpoint.set_signing_time(signing_timestamp_from_unix(wall - 3600.0 * run) + k * 1000)
        assert used == sorted(used) and len(set(used)) == len(used)  # strictly increasing within a run
        if last_used:
            assert min(used) > max(last_used[-1])  # the restart starts after every timestamp used before
        last_used.append(used)
        saved = json.loads(path.read_text())["timestamp"]
        assert saved > max(used) and saved - max(used) <= SIGNING_RESERVE_TICKS
        assert "key_hex" not in json.loads(path.read_text())  # the configured key is not copied
        assert os.stat(path).st_mode & 0o077 == 0


def test_key_files_must_be_owner_only_and_well_formed(tmp_path, capsys):
    key = tmp_path / "vehicle.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o644)
    with pytest.raises(SigningFileError, match="chmod 600"):
        read_key_file(key)
    assert cli.main(["serve", "--signing-key", str(key), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uwb-sitl: error: signing key file") and "\n" not in err
    key.chmod(0o600)
    assert read_key_file(key) == KEY
    key.write_text("abc")
    with pytest.raises(SigningFileError, match="64 hexadecimal digits"):
        read_key_file(key)
    with pytest.raises(SigningFileError, match="No such file"):
        read_key_file(tmp_path / "missing.key")
    bad_state = tmp_path / "bad.state"
    bad_state.write_text("{not json")
    with pytest.raises(SigningFileError, match="unreadable"):
        SigningStateFile(bad_state)
    assert cli.main(["serve", "--setup-signing-links", "radio"]) == 2
