"""Streams: per-link message set and rates of the PX4 v1.16 capture over simulated time; builders in NED."""

from __future__ import annotations

import collections
import math
from dataclasses import replace

import pytest

from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.vehicle_interface import GroundTruth
from uwbproto.dialect import uwb as d

# Measured on PX4 v1.16.0 SITL with SIH (stream rates on the wire), Hz, for the messages this SITL emits.
CAPTURE_GCS = {"ALTITUDE": 1.0, "ATTITUDE": 48.94, "ATTITUDE_QUATERNION": 48.94, "ATTITUDE_TARGET": 48.94,
               "BATTERY_STATUS": 0.5, "ESTIMATOR_STATUS": 0.5, "EXTENDED_SYS_STATE": 1.0,
               "GLOBAL_POSITION_INT": 48.94, "GPS_RAW_INT": 4.9, "HEARTBEAT": 0.95, "HOME_POSITION": 0.5,
               "LOCAL_POSITION_NED": 48.94, "MISSION_CURRENT": 1.0, "PING": 0.1, "POSITION_TARGET_LOCAL_NED": 48.94,
               "SCALED_PRESSURE": 1.0, "SERVO_OUTPUT_RAW": 48.94, "SYS_STATUS": 1.0, "VFR_HUD": 3.95,
               "VIBRATION": 0.1}
CAPTURE_ONBOARD = {"ALTITUDE": 9.8, "ATTITUDE": 97.79, "ATTITUDE_QUATERNION": 48.89, "ATTITUDE_TARGET": 9.8,
                   "BATTERY_STATUS": 0.5, "ESTIMATOR_STATUS": 1.0, "EXTENDED_SYS_STATE": 4.9,
                   "GLOBAL_POSITION_INT": 48.89, "GPS_RAW_INT": 7.8, "HEARTBEAT": 0.95, "HIGHRES_IMU": 48.89,
                   "HOME_POSITION": 0.5, "LOCAL_POSITION_NED": 29.35, "MISSION_CURRENT": 1.0, "ODOMETRY": 29.35,
                   "PING": 1.0, "POSITION_TARGET_LOCAL_NED": 9.8, "SCALED_PRESSURE": 1.0, "SERVO_OUTPUT_RAW": 9.8,
                   "SYSTEM_TIME": 1.0, "SYS_STATUS": 4.9, "TIMESYNC": 9.8, "VFR_HUD": 9.8, "VIBRATION": 0.5}
# PX4's own clock ran at 0.96-0.97 of wall time in the capture, so its rates read ~3 % low; heartbeat 5 %.
REL_TOL = 0.06


def count_rates(endpoint, seconds=20, tick_us=1000):
    counts = {"gcs": collections.Counter(), "onboard": collections.Counter()}
    mav = d.MAVLink(None)
    for k in range(seconds * 1_000_000 // tick_us):
        for link, data in endpoint.on_tick(k * tick_us):
            counts[link][mav.parse_buffer(data)[0].get_type()] += 1
    return {link: {n: c / seconds for n, c in cnt.items()} for link, cnt in counts.items()}


@pytest.fixture(scope="module")
def rates():
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from mavlink_fake_vehicle import FakeVehicle

    from sitl.mavlink.params import ParameterTable
    params = ParameterTable.load()
    return count_rates(MavlinkEndpoint(FakeVehicle(params), params))


@pytest.mark.parametrize(("link", "capture"), [("gcs", CAPTURE_GCS), ("onboard", CAPTURE_ONBOARD)])
def test_stream_rates_match_the_capture(rates, link, capture):
    got = rates[link]
    for name, hz in capture.items():
        assert got.get(name, 0.0) == pytest.approx(hz, rel=REL_TOL), name
    extra = set(got) - set(capture) - {"ESC_STATUS"}  # ESC_STATUS: SIH has no ESC telemetry, we do
    assert extra == set()


def test_esc_status_at_px4_onboard_rate(rates):
    assert rates["onboard"]["ESC_STATUS"] == pytest.approx(10.0) and rates["gcs"]["ESC_STATUS"] == pytest.approx(1.0)


def test_highres_imu_at_1khz_on_request(endpoint, api):
    api.send(d.MAVLink_command_long_message(1, 1, 511, 0, 105, 1000, 0, 0, 0, 0, 0))
    n = sum(1 for k in range(1000) for m in api.tick(k * 1000) if m.get_type() == "HIGHRES_IMU")
    assert n == 1000


def test_vehicle_flying_north_appears_north_on_the_wire(endpoint, gcs, vehicle):
    yaw_north = math.pi / 2
    snap = replace(vehicle.snapshot(0), position_enu_m=(0.0, 10.0, 2.0), velocity_enu_m_s=(0.0, 3.0, 0.5),
                   q_enu_flu=(math.cos(yaw_north / 2), 0, 0, math.sin(yaw_north / 2)), omega_flu_rad_s=(0, 0, 0.2))
    msgs = {m.get_type(): m for m in gcs.decode(endpoint.on_tick(0, snap))}
    lp, gp, att = msgs["LOCAL_POSITION_NED"], msgs["GLOBAL_POSITION_INT"], msgs["ATTITUDE"]
    assert (lp.x, lp.y, lp.z) == pytest.approx((10.0, 0.0, -2.0)) and lp.vx == pytest.approx(3.0)
    assert lp.vz == pytest.approx(-0.5)
    assert gp.lat > int(47.397742e7) and gp.lon == pytest.approx(int(8.545594e7), abs=1)
    assert gp.vx == 300 and gp.relative_alt == 2000 and gp.hdg == 0
    assert att.yaw == pytest.approx(0.0, abs=1e-9) and att.yawspeed == pytest.approx(-0.2)


def test_heartbeat_and_sys_status_as_captured(endpoint, gcs):
    msgs = {m.get_type(): m for m in gcs.tick(0)}
    hb, ss = msgs["HEARTBEAT"], msgs["SYS_STATUS"]
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (2, 12, 29, 50593792, 3)
    assert (ss.onboard_control_sensors_present, ss.onboard_control_sensors_enabled,
            ss.onboard_control_sensors_health) == (0x0300402F, 0x0301402F, 0x1320C83F)
    assert ss.voltage_battery == 16200 and ss.battery_remaining == 100


def test_health_bits_drop_with_the_sensor(endpoint, gcs, vehicle):
    from sitl.mavlink.vehicle_interface import SensorHealth
    snap = replace(vehicle.snapshot(0), health=SensorHealth(mag=False, gps=False))
    ss = [m for m in gcs.decode(endpoint.on_tick(0, snap)) if m.get_type() == "SYS_STATUS"][0]
    assert not ss.onboard_control_sensors_health & 4 and not ss.onboard_control_sensors_health & 32


def test_ground_truth_as_hil_state_quaternion_on_request(params, vehicle, api):
    ep = MavlinkEndpoint(vehicle, params, extra_rates_hz={"onboard": {"HIL_STATE_QUATERNION": 25}})
    api.ep = ep
    gt = GroundTruth((1.0, 0, 0, 0), (0, 0, 0), (0.0, 5.0, 1.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0))
    msgs = [m for m in api.decode(ep.on_tick(0, replace(vehicle.snapshot(0), ground_truth=gt)))
            if m.get_type() == "HIL_STATE_QUATERNION"]
    assert msgs and msgs[0].vx == 100 and msgs[0].vy == 0 and msgs[0].zacc == pytest.approx(-1000, abs=1)


def test_long_statustext_is_chunked_with_one_id(endpoint, gcs, vehicle):
    gcs.send(d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    vehicle.texts.push(6, "RTL: start return at 520 m (30 m above destination)\t")
    texts = [m for m in gcs.tick(0) if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 2 and texts[0].id == texts[1].id != 0 and [t.chunk_seq for t in texts] == [0, 1]


def test_stream_payloads_are_the_message_objects_bytes():
    """The streams pack payloads straight from the builders' arguments: byte for byte what the pymavlink message
    object of the same stream packs, for every builder, on a vehicle flying (armed, hovering) and on the ground."""
    from sitl.mavlink import streams
    from sitl.runner import SitlInstance
    from sitl.scenario import load_scenario
    from uwbproto.framing import message_payload

    inst = SitlInstance(load_scenario("sitl_default"))
    inst.advance_to(3_000_000)
    snaps = [inst.stack.snapshot(inst.now_us)]
    inst.stack.arm(False, inst.now_us)
    inst.stack.takeoff(None, None, None, inst.now_us)
    inst.advance_to(6_000_000)
    snaps.append(inst.stack.snapshot(inst.now_us))
    ctx = streams.BuildContext(1)
    checked = 0
    for snap in snaps:
        for name in streams.BUILDERS:
            seq = ctx.ping_seq
            objs = [(type(m).id, m.crc_extra, message_payload(m)) for m in streams.build(name, snap, ctx)]
            ctx.ping_seq = seq  # PING numbers its builds: the same number for both
            assert streams.build_payloads(name, snap, ctx) == objs, name
            checked += len(objs)
    assert checked >= 2 * len(streams.BUILDERS) - 4  # (HIL_STATE_QUATERNION etc. may be absent on the ground)
    packer = streams.payload_packer(d.MAVLink_highres_imu_message)
    assert packer((5, *[0.5] * 13, 3)) == (105, 93, message_payload(d.MAVLink_highres_imu_message(5, *[0.5] * 13, 3)))
    with pytest.raises(ValueError, match="HIGHRES_IMU"):
        packer((-5, *[0.5] * 13, 3))  # a uint64 below zero: refused as pymavlink's pack refuses it


def test_build_snapshot_is_the_constructor():
    """The flight stack's cheap snapshot builder gives the dataclass the constructor gives: every field, its
    defaults, equality and hash; a missing time or an unknown field is a TypeError, as for the constructor."""
    from dataclasses import fields

    from sitl.mavlink.vehicle_interface import AttitudeTargetState, VehicleSnapshot, build_snapshot

    kw = {"time_us": 123_456, "q_enu_flu": (0.5, 0.5, 0.5, 0.5), "armed": True, "eph_m": 0.25,
          "actuator_outputs": (0.1, 0.2, 0.3, 0.4),
          "attitude_target": AttitudeTargetState((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.1), 0.5)}
    built, made = build_snapshot(kw), VehicleSnapshot(**kw)
    assert type(built) is VehicleSnapshot
    assert [getattr(built, f.name) for f in fields(VehicleSnapshot)] == [getattr(made, f.name)
                                                                         for f in fields(VehicleSnapshot)]
    assert built == made and built.gps_satellites == 10 and built.cpu_load == 0.137
    assert replace(built, eph_m=1.0).eph_m == 1.0
    with pytest.raises(AttributeError):
        built.armed = False  # still frozen
    with pytest.raises(TypeError, match="time_us"):
        build_snapshot({"armed": True})
    with pytest.raises(TypeError, match="no_such_field"):
        build_snapshot({"time_us": 1, "no_such_field": 2})
