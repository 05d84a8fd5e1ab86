"""Real clients against the endpoint behind real UDP sockets (loopback, ephemeral ports, 1x wall time).

A fake vehicle (kinematic point) stands in for the flight stack. MAVSDK 4.1 (``mavsdk.asyncio``) on the onboard
link and pymavlink ``mavutil`` as a GCS on the GCS link.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from mavlink_fake_vehicle import FakeVehicle, recv_match

from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.transport import UdpLinkConfig, UdpTransport
from sitl.testing import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def wall_clock_us():
    t0 = time.monotonic_ns()
    return lambda: (time.monotonic_ns() - t0) // 1000


async def first(stream, predicate, timeout_s):
    async def run():
        async for x in stream:
            if predicate(x):
                return x
    return await asyncio.wait_for(run(), timeout_s)


async def test_mavsdk_discovers_a_healthy_px4_sets_params_arms_takes_off_and_uploads_a_mission():
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import FlightMode

    params = ParameterTable.load()
    vehicle = FakeVehicle(params)
    endpoint = MavlinkEndpoint(vehicle, params)
    port = free_port()
    links = [UdpLinkConfig("onboard", "onboard", "127.0.0.1", 0, "127.0.0.1", port),
             UdpLinkConfig("gcs", "gcs", "127.0.0.1", 0, "127.0.0.1", free_port())]
    async with UdpTransport(endpoint, links, wall_clock_us()):
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            drone = await mavsdk.first_autopilot(timeout_s=5.0)
            assert drone is not None
            autopilot = await drone.autopilot_type()
            assert autopilot.name == "PX4"
            tel, act, par, mis = TelemetryAsync(drone), ActionAsync(drone), ParamAsync(drone), MissionAsync(drone)
            assert await first(tel.subscribe_health_all_ok(), bool, 10.0)

            assert await par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            assert await par.get_param_int("COM_DL_LOSS_T") == 10
            await par.set_param_int("COM_DL_LOSS_T", 7)
            await par.set_param_float("MIS_TAKEOFF_ALT", 3.0)
            assert params.get_int("COM_DL_LOSS_T") == 7 and params.get_float("MIS_TAKEOFF_ALT") == 3.0
            assert await par.get_param_int("COM_DL_LOSS_T") == 7

            assert await first(tel.subscribe_flight_mode(), lambda m: True, 3.0) == FlightMode.HOLD
            await act.arm()
            assert vehicle.armed
            await act.takeoff()
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF, 3.0)
            assert await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 6.0)
            pos = await first(tel.subscribe_position(), lambda p: True, 2.0)
            assert pos.relative_altitude_m == pytest.approx(3.0, abs=0.2)  # MIS_TAKEOFF_ALT set above

            items = [MissionItem(47.3977 + 1.35e-4 * i, 8.5456, 5.0, 2.0, True, float("nan"), float("nan"),
                                 MissionItem.CameraAction.NONE, float("nan"), float("nan"), 1.0, float("nan"),
                                 float("nan"), MissionItem.VehicleAction.NONE) for i in range(3)]
            await mis.upload_mission(MissionPlan(items))
            assert len(vehicle.missions[0]) >= 3 and endpoint.mission.count() >= 3


def test_pymavlink_gcs_sees_px4_modes_sets_takeoff_and_arms():
    from pymavlink import mavutil

    params = ParameterTable.load()
    vehicle = FakeVehicle(params)
    endpoint = MavlinkEndpoint(vehicle, params)
    port = free_port()
    links = [UdpLinkConfig("onboard", "onboard", "127.0.0.1", 0, "127.0.0.1", free_port()),
             UdpLinkConfig("gcs", "gcs", "127.0.0.1", 0, "127.0.0.1", port)]

    async def scenario():
        async with UdpTransport(endpoint, links, wall_clock_us()):
            gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
            async def recv(kind, cond=lambda m: True, timeout_s=3.0):
                return await recv_match(gcs, kind, cond, timeout_s)

            await recv("HEARTBEAT")
            assert gcs.flightmode == "LOITER" and "TAKEOFF" in gcs.mode_mapping()
            gcs.set_mode("TAKEOFF")
            ack = await recv("COMMAND_ACK", lambda m: m.command == 176)
            assert ack.result == 0
            await recv("HEARTBEAT", lambda m: (m.custom_mode >> 24) == 2)
            gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            assert gcs.flightmode == "TAKEOFF"
            gcs.arducopter_arm()
            ack = await recv("COMMAND_ACK", lambda m: m.command == 400)
            assert ack.result == 0 and vehicle.armed
            await recv("HEARTBEAT", lambda m: m.base_mode & 128)
            assert gcs.motors_armed()
            gcs.close()

    asyncio.run(scenario())
