"""The link against the SITL's full vehicle (physics, sensors, PX4-like flight stack, UWB tag) in lockstep."""

from __future__ import annotations

import asyncio

import pytest

from companion.link import LinkConfig, LinkState, MavResult, VehicleLink
from sitl.clock import VirtualTimeLoop
from sitl.mavlink.transport import pipe_pair
from sitl.runner import SitlInstance
from sitl.runner import run_lockstep as sitl_lockstep
from sitl.scenario import load_scenario

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


def test_the_hover_scenario_streams_imu_and_uwb_at_their_rates_and_takes_off_on_command():
    # GPS aiding: this test has no estimator sending ODOMETRY, so the vehicle needs its own position to arm
    scenario = load_scenario("hover", {"px4": {"aiding": "gps"}})
    uwb_hz = scenario.uwb.rate_hz
    cfg = LinkConfig(expected_rates_hz={"UWB_RANGE": uwb_hz})

    async def main():
        sitl = SitlInstance(scenario)
        vehicle_end, companion_end = pipe_pair()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(sitl_lockstep(sitl, {"onboard": vehicle_end}))
            async with VehicleLink.connect(companion_end, config=cfg) as link:
                async with asyncio.timeout(2.0):
                    await link.wait_connected()
                await asyncio.sleep(3.0)
                rates = link.rates()
                imu, uwb = link.imu.drain(), link.uwb.drain()
                arm = await link.arm()
                takeoff = await link.takeoff()
                await asyncio.sleep(5.0)
                status, pos = link.status, link.local_position.get_nowait()
                rejected, state = link.stats.rejected(), link.state
            task.cancel()
        return rates, imu, uwb, arm, takeoff, status, pos, rejected, state

    with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
        rates, imu, uwb, arm, takeoff, status, pos, rejected, state = runner.run(main())
    assert state == LinkState.CONNECTED and rejected == {}
    assert rates["HIGHRES_IMU"].ok and rates["HIGHRES_IMU"].measured_hz == pytest.approx(1000.0, rel=0.01)
    assert rates["UWB_RANGE"].ok and rates["UWB_RANGE"].measured_hz == pytest.approx(uwb_hz, rel=0.02)
    assert all(r.ok for r in rates.values()), {k: r.measured_hz for k, r in rates.items()}
    # on the ground, level: the accelerometer reads about +g along body z (FLU, up)
    assert sum(s.accel_flu_m_s2[2] for s in imu) / len(imu) == pytest.approx(9.81, abs=0.3)
    assert {u.anchor_id for u in uwb} == {a.id for a in scenario.anchors}
    assert all(0.0 < u.range_m < 50.0 for u in uwb if not u.invalid)
    assert arm.result == MavResult.ACCEPTED and takeoff.result == MavResult.ACCEPTED
    assert status.armed and status.in_air
    assert pos.position_enu_m[2] > 1.0  # climbing towards MIS_TAKEOFF_ALT, up is +z
