"""Dialect freshness and id range; endpoint instances; in-memory transport; setpoint and vision inputs."""

from __future__ import annotations

import math

from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.transport import InMemoryTransport, instance_system_id, pipe_pair, px4_sitl_links
from uwbproto.dialect import uwb as d


def test_px4_instance_ports_and_system_ids():
    assert [(c.name, c.bind_port, c.remote_port) for c in px4_sitl_links(0)] == [
        ("onboard", 14580, 14540), ("gcs", 18570, 14550)]
    assert [(c.bind_port, c.remote_port) for c in px4_sitl_links(3)] == [(14583, 14543), (18573, 14550)]
    assert px4_sitl_links(12)[0].remote_port == 14549 and instance_system_id(2) == 3


def test_two_endpoints_have_distinct_system_ids_and_uids(vehicle):
    eps = [MavlinkEndpoint(vehicle, ParameterTable.load(system_id=instance_system_id(i))) for i in (0, 1)]
    mav = d.MAVLink(None)
    hbs = [[mav.parse_buffer(b)[0] for _, b in ep.on_tick(0)] for ep in eps]
    assert {m.get_srcSystem() for m in hbs[0]} == {1} and {m.get_srcSystem() for m in hbs[1]} == {2}
    uids = [ep.request_message(148, "gcs", (), 0)[0].msg.uid for ep in eps]
    assert uids[1] - uids[0] == 1


def test_in_memory_transport_carries_real_bytes_both_ways(endpoint, vehicle):
    vehicle_end, companion_end = pipe_pair()
    transport = InMemoryTransport(endpoint, {"onboard": vehicle_end})
    mav = d.MAVLink(None, 1, 195)
    companion_end.send(d.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
    transport.pump(0)
    got = []
    while (data := companion_end.recv_nowait()) is not None:
        got += [m.get_type() for m in mav.parse_buffer(data)]
    assert got[0] == "COMMAND_ACK" and "HEARTBEAT" in got and vehicle.armed


def test_uwb_range_leaves_from_the_tag_component_on_the_onboard_link(endpoint):
    endpoint.send_uwb_range(anchor_id=3, range_m=4.25, time_us=1234, range_std_m=0.1)
    out = endpoint.on_tick(0)
    mav = d.MAVLink(None)
    uwb = [(link, mav.parse_buffer(b)[0]) for link, b in out if b[7:10] == (52800).to_bytes(3, "little")]
    assert len(uwb) == 1 and uwb[0][0] == "onboard"
    m = uwb[0][1]
    assert (m.get_srcComponent(), m.anchor_id, m.range_m, m.time_usec) == (158, 3, 4.25, 1234)


def test_offboard_velocity_setpoint_in_ned_reaches_vehicle_in_enu(api, vehicle):
    api.send(d.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2503, 0, 0, 0, 1.0, 0.0, -0.5,
                                                             0, 0, 0, 0.0, 0.0))
    t = vehicle.position_targets[-1]
    assert t.velocity_enu_m_s == (0.0, 1.0, 0.5) and not t.controls_position
    assert t.yaw_enu_rad == math.pi / 2  # yaw 0 (north) in NED


def test_position_setpoint_and_attitude_and_motor_setpoints(api, vehicle):
    api.send(d.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2552, 5.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0,
                                                             0.0, 0.0))
    assert vehicle.position_targets[-1].position_enu_m == (2.0, 5.0, 3.0)
    api.send(d.MAVLink_set_attitude_target_message(0, 1, 1, 0b10000111, [1, 0, 0, 0], 0, 0, 0, 0.6))
    assert vehicle.attitude_targets == []  # attitude and all rates ignored: no setpoint
    api.send(d.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0.6))
    a = vehicle.attitude_targets[-1]
    assert a.body_rate_flu_rad_s == pytest_approx32((0.1, -0.2, -0.3)) and a.thrust == pytest_approx32(0.6)
    api.send(d.MAVLink_motor_thrust_setpoint_message(5, [1.0, 2.0, math.nan, 4.0, 0, 0, 0, 0], 1, 1, 4))
    thrust = vehicle.motor_setpoints[-1].thrust_n
    assert thrust[:2] == (1.0, 2.0) and math.isnan(thrust[2]) and len(thrust) == 4


def test_odometry_input_is_converted_to_enu(api, vehicle):
    cov = [0.0] * 21
    cov[0], cov[6], cov[11] = 0.01, 0.04, 0.09
    api.send(d.MAVLink_odometry_message(77, 1, 12, 1.0, 2.0, -3.0, [1, 0, 0, 0], 1.0, 0, 0, 0, 0, 0, cov,
                                        [math.nan] * 21, 0, 0, 100))
    s = vehicle.vision[-1]
    assert s.position_enu_m == (2.0, 1.0, 3.0) and s.position_var_m2 == pytest_approx32((0.04, 0.01, 0.09))
    assert s.velocity_enu_m_s == pytest_approx((0.0, 1.0, 0.0)) and s.quality == 100


def pytest_approx(v):
    import pytest
    return pytest.approx(v, abs=1e-12)


def test_gcs_link_status_follows_heartbeats(endpoint, gcs):
    gcs.send(d.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), now_us=1_000_000)
    assert endpoint.gcs_link_status(2_000_000).gcs_connected
    assert not endpoint.gcs_link_status(3_600_000).gcs_connected  # 2.5 s after the last GCS heartbeat
    assert endpoint.gcs_link_status(3_600_000).last_gcs_heartbeat_us == 1_000_000


def pytest_approx32(v):
    import pytest
    return pytest.approx(v, rel=1e-6)
