"""The emulated PX4 SITL in its own process on UDP, driven by the real clients: MAVSDK 4.1 and pymavlink.

The SITL runs at 4x real time: link-loss timeouts scale with the speed factor as PX4's SITL scripts scale them,
so MAVSDK's wall-clock heartbeats and 20 Hz setpoints stay valid. Instance numbers (ports) are picked free so the
test does not collide with anything else on the machine.

The MAVSDK flights take the pytest plugin's ``uwb_sitl`` fixture (``uwb-sitl serve`` on a free instance at
``--uwb-speed``, 4 by default; its teardown checks the clean stop: exit code 0, the stop line, ports free, no
thread left); the pymavlink GCS and two-instance tests start their processes by hand (a GCS port of their own,
two vehicles at once).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Iterator

import pytest
from pymavlink import mavutil

from sitl.testing import ServedSitl, serve_process
from tests.netutil import free_port, free_px4_instance, udp_port_free

pytestmark = pytest.mark.integration

SPEED = 4.0


@pytest.fixture
def served(uwb_sitl: ServedSitl) -> ServedSitl:
    """The plugin's served vehicle, checked as `sitl_process` checks its own (the clean stop: at teardown)."""
    assert uwb_sitl.speed == SPEED, f"written for --uwb-speed {SPEED:g} (the default), not {uwb_sitl.speed:g}"
    assert uwb_sitl.mavsdk_url.endswith(str(14540 + uwb_sitl.instance))
    assert any(f"udpin://0.0.0.0:{14540 + uwb_sitl.instance}" in b for b in uwb_sitl.banner), "".join(uwb_sitl.banner)
    return uwb_sitl


@contextlib.contextmanager
def sitl_process(instance: int, gcs_port: int, *extra: str) -> Iterator[ServedSitl]:
    with serve_process(instance, speed=SPEED, gcs_port=gcs_port, duration_s=400, extra=extra) as served:
        assert served.mavsdk_url.endswith(str(14540 + instance))
        assert any(f"udpin://0.0.0.0:{14540 + instance}" in b for b in served.banner), "".join(served.banner)
        yield served
    # clean shutdown on SIGTERM: exit code 0 and the stop line
    assert served.process.returncode == 0, served.output
    assert "uwb-sitl: stopped at" in served.output


async def _wait_for(agen, predicate, timeout_s: float):  # noqa: ANN001, ANN202
    async with asyncio.timeout(timeout_s):
        async for item in agen:
            if predicate(item):
                return item
    return None


def test_mavsdk_flies_the_px4_script_unchanged(served: ServedSitl):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, PositionNedYaw, VelocityNedYaw
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.info import Info  # noqa: F401 - imported for the Autopilot enum module side effects
    from mavsdk.system import Autopilot

    instance = served.instance
    async def main() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
            drone = await mavsdk.first_autopilot(timeout_s=10.0)
            assert drone is not None
            assert await drone.autopilot_type() == Autopilot.PX4
            tel, act, off, prm = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone), ParamAsync(drone)
            assert await _wait_for(tel.subscribe_health_all_ok(), bool, 20.0)
            # parameters: int and float, bytewise on the wire
            assert await prm.get_param_int("COM_DL_LOSS_T") == round(10 * SPEED)  # scaled like PX4's rcS
            await prm.set_param_int("COM_OBL_RC_ACT", 5)
            assert await prm.get_param_int("COM_OBL_RC_ACT") == 5
            await prm.set_param_float("MPC_XY_CRUISE", 4.5)
            assert await prm.get_param_float("MPC_XY_CRUISE") == pytest.approx(4.5)
            assert await act.get_takeoff_altitude() == pytest.approx(2.5)
            # arm and take off: TAKEOFF, then HOLD at 2.5 m
            await act.arm()
            modes: list[str] = []

            async def watch_modes() -> None:
                async for m in tel.subscribe_flight_mode():
                    if not modes or modes[-1] != m.name:
                        modes.append(m.name)

            watcher = asyncio.get_running_loop().create_task(watch_modes())
            await act.takeoff()
            await _wait_for(tel.subscribe_flight_mode(), lambda m: m.name == "HOLD" and "TAKEOFF" in modes,
                            20.0)
            await asyncio.sleep(3.0 / SPEED * 4)
            pos = await _wait_for(tel.subscribe_position(), lambda p: True, 5.0)
            assert pos.relative_altitude_m == pytest.approx(2.5, abs=0.2)
            assert modes[:2] == ["TAKEOFF", "HOLD"] or modes[1:3] == ["TAKEOFF", "HOLD"]
            home = await _wait_for(tel.subscribe_home(), lambda h: True, 5.0)
            # goto 8 m north: it must appear north in MAVSDK's position and velocity
            lat_north = home.latitude_deg + 8.0 / 111_195.0
            await act.goto_location(lat_north, home.longitude_deg, home.absolute_altitude_m + 3.0, float("nan"))
            saw_north_speed = await _wait_for(tel.subscribe_position_velocity_ned(),
                                              lambda pv: pv.velocity.north_m_s > 0.5, 10.0)
            assert saw_north_speed is not None and abs(saw_north_speed.velocity.east_m_s) < 0.3
            pv = await _wait_for(tel.subscribe_position_velocity_ned(),
                                 lambda pv: abs(pv.position.north_m - 8.0) < 0.3, 20.0)
            assert pv is not None and abs(pv.position.east_m) < 0.3
            p = await _wait_for(tel.subscribe_position(), lambda p: True, 5.0)
            assert p.latitude_deg > home.latitude_deg + 7.0 / 111_195.0
            # offboard: refused without a setpoint, velocity then position once one is set
            with pytest.raises(OffboardError):
                await off.start()
            await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
            await off.start()
            assert await _wait_for(tel.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD", 10.0)
            vn = await _wait_for(tel.subscribe_velocity_ned(), lambda v: v.north_m_s > 0.7, 10.0)
            assert vn is not None
            await off.set_position_ned(PositionNedYaw(4.0, 2.0, -3.0, 0.0))
            target = await _wait_for(tel.subscribe_position_velocity_ned(),
                                     lambda pv: math.hypot(pv.position.north_m - 4.0, pv.position.east_m - 2.0)
                                     < 0.3 and abs(pv.position.down_m + 3.0) < 0.3, 25.0)
            assert target is not None
            await off.stop()
            # land: on the ground and disarmed at the end
            await act.land()
            assert await _wait_for(tel.subscribe_in_air(), lambda a: not a, 40.0) is not None
            assert await _wait_for(tel.subscribe_armed(), lambda a: not a, 10.0) is not None
            watcher.cancel()

    asyncio.run(main())


@pytest.mark.uwb_scenario(params={"RTL_RETURN_ALT": 8})
def test_mavsdk_mission_then_return_to_launch(served: ServedSitl):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan

    instance = served.instance
    async def main() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
            drone = await mavsdk.first_autopilot(timeout_s=10.0)
            tel, act, mis = TelemetryAsync(drone), ActionAsync(drone), MissionAsync(drone)
            assert await _wait_for(tel.subscribe_health_all_ok(), bool, 20.0)
            home = await _wait_for(tel.subscribe_home(), lambda h: True, 5.0)
            dlat, dlon = 12.0 / 111_195.0, 12.0 / (111_195.0 * math.cos(math.radians(home.latitude_deg)))

            def item(lat: float, lon: float) -> MissionItem:
                return MissionItem(lat, lon, 5.0, float("nan"), False, float("nan"), float("nan"),
                                   MissionItem.CameraAction.NONE, float("nan"), float("nan"), float("nan"),
                                   float("nan"), float("nan"), MissionItem.VehicleAction.NONE)

            plan = MissionPlan([item(home.latitude_deg + dlat, home.longitude_deg),
                                item(home.latitude_deg + dlat, home.longitude_deg + dlon),
                                item(home.latitude_deg, home.longitude_deg + dlon)])
            await mis.set_return_to_launch_after_mission(False)
            await mis.upload_mission(plan)
            await act.arm()
            await mis.start_mission()
            progress = await _wait_for(mis.subscribe_mission_progress(), lambda p: p.current == p.total == 3,
                                       60.0)
            assert progress is not None
            assert await mis.is_mission_finished()
            await act.return_to_launch()
            assert await _wait_for(tel.subscribe_flight_mode(), lambda m: m.name == "RETURN_TO_LAUNCH", 10.0)
            assert await _wait_for(tel.subscribe_in_air(), lambda a: not a, 60.0) is not None
            p = await _wait_for(tel.subscribe_position(), lambda p: True, 5.0)
            north = (p.latitude_deg - home.latitude_deg) * 111_195.0
            east = (p.longitude_deg - home.longitude_deg) * 111_195.0 * math.cos(math.radians(home.latitude_deg))
            assert math.hypot(north, east) < 1.5  # back home
            assert await _wait_for(tel.subscribe_armed(), lambda a: not a, 10.0) is not None

    asyncio.run(main())


def test_pymavlink_as_a_gcs_sees_px4_modes_switches_to_takeoff_and_arms():
    instance = free_px4_instance(first=3)
    gcs_port = 14550 if udp_port_free(14550) else free_port()
    with sitl_process(instance, gcs_port):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
        try:
            hb = conn.wait_heartbeat(timeout=10)
            assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert conn.flightmode == "LOITER"
            assert "TAKEOFF" in conn.mode_mapping() and "OFFBOARD" in conn.mode_mapping()
            # wait until the estimate is valid (home set), then switch and arm
            deadline = time.monotonic() + 10
            while conn.recv_match(type="HOME_POSITION", blocking=True, timeout=1) is None:
                assert time.monotonic() < deadline
            conn.set_mode("TAKEOFF")
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
            assert ack is not None and ack.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE and ack.result == 0
            conn.arducopter_arm()
            deadline = time.monotonic() + 5
            while True:
                ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1)
                if ack is not None and ack.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    break
                assert time.monotonic() < deadline
            assert ack.result == 0
            deadline = time.monotonic() + 5
            while True:
                m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
                if m is not None and m.get_srcComponent() == 1 and conn.motors_armed():
                    break
                assert time.monotonic() < deadline
            assert conn.flightmode == "TAKEOFF"
        finally:
            conn.close()


def test_two_instances_run_side_by_side_with_distinct_sysids_and_ports():
    a = free_px4_instance(first=3)
    b = free_px4_instance({a}, first=3)
    with sitl_process(a, free_port()), sitl_process(b, free_port()):
        seen = {}
        for inst in (a, b):
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + inst}", source_system=245)
            try:
                hb = conn.wait_heartbeat(timeout=10)
                assert hb is not None
                seen[inst] = (hb.get_srcSystem(), hb.get_srcComponent())
            finally:
                conn.close()
        assert seen[a] == (1 + a, 1) and seen[b] == (1 + b, 1)
