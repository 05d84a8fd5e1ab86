"""The companion's link against the SITL's real vehicle-side MAVLink layer, in lockstep (virtual time).

``MavlinkEndpoint`` + the fake vehicle of ``tests/sitl/mavlink`` behind ``pipe_pair``/``InMemoryTransport``,
all on ``sitl.clock.VirtualTimeLoop``: times below are exact loop microseconds, the SITL pumps every 1 ms.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from link_harness import (
    ESC_RPM,
    IMU_ACCEL_FLU,
    IMU_GYRO_FLU,
    LockstepSitl,
    d,
    frame,
    highres_imu,
    run_lockstep,
)

from companion.link import (
    CommandDenied,
    CommandTimeout,
    LinkConfig,
    LinkState,
    MavResult,
    NotConnected,
    StreamState,
    VehicleLink,
    registered_pipe,
)
from sitl.mavlink.vehicle_interface import CommandResult
from uwbproto import frames as F
from uwbproto.mavlink import MavResult as SitlResult

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


async def _with_link(h: LockstepSitl, body, config: LinkConfig | None = None, target=None):
    async with asyncio.TaskGroup() as tg:
        sitl = tg.create_task(h.run())
        async with VehicleLink.connect(h.companion_end if target is None else target, config=config) as link:
            result = await body(link)
        sitl.cancel()
    return result


def _loop_us() -> int:
    return asyncio.get_running_loop().now_us  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------------------- discovery
def test_link_discovers_the_autopilot_and_both_sides_exchange_heartbeats():
    h = LockstepSitl()
    changes = []

    async def body(link: VehicleLink):
        link.on_state_change(changes.append)
        async with asyncio.timeout(2.0):
            await link.wait_connected()
        t_connected = _loop_us()
        await asyncio.sleep(5.0)
        seen_by_vehicle = h.endpoint.gcs_link_status(_loop_us()).links[0].last_any_heartbeat_us
        return t_connected, seen_by_vehicle, link.status, link.target_system, _loop_us()

    t_connected, seen_by_vehicle, status, target, end_us = run_lockstep(lambda: _with_link(h, body))
    # the SITL's first HEARTBEAT (t = 0) discovers the vehicle
    assert t_connected == 0 and target == 1
    assert [(c.previous, c.state) for c in changes] == [(LinkState.SEARCHING, LinkState.CONNECTED)]
    # the companion's heartbeats: 1 Hz from 1/191, an onboard controller, not an autopilot
    hbs = h.sent("HEARTBEAT")
    assert len(hbs) == 6  # t = 0, 1, ..., 5 s
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 191 for _, m in hbs)
    assert all(m.type == 18 and m.autopilot == 8 and m.system_status == 4 for _, m in hbs)
    gaps = np.diff([t for t, _ in hbs])
    assert np.all(np.abs(gaps - 1_000_000) <= 1000)  # within one SITL pump period
    assert end_us - seen_by_vehicle <= 1_001_000
    # the vehicle as PX4 describes itself
    assert status.autopilot == 12 and status.mav_type == 2 and status.compid == 1
    assert status.mode == "AUTO.LOITER" and not status.armed and status.landed_state == 1
    assert status.sensors_health is not None and status.battery_voltage_v == pytest.approx(16.2, abs=0.01)


def test_link_works_over_a_memory_url_with_a_configured_identity():
    h = LockstepSitl()
    cfg = LinkConfig(system_id=1, component_id=197, stream_rates_hz={"HIGHRES_IMU": 100.0})

    async def main():
        with registered_pipe("sitl-test", h.companion_end) as url:
            async def body(link):
                async with asyncio.timeout(2.0):
                    await link.wait_connected()
                await asyncio.sleep(1.5)
                return link.imu.drain()
            return await _with_link(h, body, cfg, target=url)

    imu = run_lockstep(main)
    assert {m.get_srcComponent() for _, m in h.sent("HEARTBEAT")} == {197}
    assert 140 <= len(imu) <= 151  # 50 Hz default for ~0 s, then 100 Hz as requested


# -------------------------------------------------------------------------------------- samples, rates
def test_streams_are_requested_honoured_and_the_measured_rates_are_right():
    h = LockstepSitl()
    cfg = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 250.0, "ESC_STATUS": 50.0, "ATTITUDE": 20.0,
                                      "LOCAL_POSITION_NED": 30.0, "GLOBAL_POSITION_INT": 0.0},
                     expected_rates_hz={"UWB_RANGE": 40.0})

    async def uwb_tag():
        k = 0
        while True:
            await asyncio.sleep(0.025)
            k += 1
            h.endpoint.send_uwb_range(anchor_id=k % 4, range_m=2.0 + 0.01 * k, time_us=_loop_us(),
                                      range_std_m=0.1)

    async def body(link: VehicleLink):
        tag = asyncio.get_running_loop().create_task(uwb_tag())
        await asyncio.sleep(3.0)
        rates = link.rates()
        imu = link.imu.drain()
        uwb = link.uwb.drain()
        esc = link.esc.get_nowait()
        tag.cancel()
        return rates, imu, uwb, esc

    rates, imu, uwb, esc = run_lockstep(lambda: _with_link(h, body, cfg))
    ep = h.endpoint
    assert ep.stream_interval_us("onboard", "HIGHRES_IMU") == 4000
    assert ep.stream_interval_us("onboard", "ESC_STATUS") == 20000
    assert ep.stream_interval_us("onboard", "ATTITUDE") == 50000
    assert ep.stream_interval_us("onboard", "LOCAL_POSITION_NED") == 33333
    assert ep.stream_interval_us("onboard", "GLOBAL_POSITION_INT") == -1  # 0 Hz: stopped
    requests = [m for _, m in h.sent("COMMAND_LONG") if m.command == 511]
    assert sorted((int(m.param1), round(m.param2)) for m in requests) == sorted(
        [(105, 4000), (291, 20000), (30, 50000), (32, 33333), (33, -1)])
    expected = {"HIGHRES_IMU": 250.0, "ESC_STATUS": 50.0, "ATTITUDE": 20.0, "LOCAL_POSITION_NED": 30.0,
                "GLOBAL_POSITION_INT": 0.0, "UWB_RANGE": 40.0}
    for name, hz in expected.items():
        r = rates[name]
        assert r.requested_hz == hz
        assert r.measured_hz == pytest.approx(hz, abs=max(0.02 * hz, 0.5)), name
        assert r.ok is True, name
    assert rates["UWB_RANGE"].state == StreamState.EXPECTED
    assert rates["HIGHRES_IMU"].state == StreamState.ACCEPTED
    # samples in project frames and SI units
    assert [s.index for s in imu] == list(range(imu[0].index, imu[0].index + len(imu)))
    s = imu[-1]
    assert s.gyro_flu_rad_s == pytest.approx(IMU_GYRO_FLU, abs=1e-6)
    assert s.accel_flu_m_s2 == pytest.approx(IMU_ACCEL_FLU, abs=1e-6)
    assert all(b.t_us > a.t_us for a, b in zip(imu, imu[1:], strict=False))
    assert esc.omega_rad_s == pytest.approx([r * 2 * math.pi / 60 for r in ESC_RPM])
    assert esc.rpm == tuple(int(r) for r in ESC_RPM)
    assert len(uwb) == 119  # 40 Hz for 3 s, the first one at 25 ms
    assert [u.anchor_id for u in uwb[:5]] == [1, 2, 3, 0, 1]
    assert uwb[0].range_m == pytest.approx(2.01, abs=1e-6) and uwb[0].range_std_m == pytest.approx(0.1)
    assert {u.compid for u in uwb} == {158}


def test_a_stream_changed_behind_our_back_is_flagged_rerequested_and_recovers():
    h = LockstepSitl()
    cfg = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 200.0, "ESC_STATUS": 50.0})

    async def body(link: VehicleLink):
        await asyncio.sleep(3.0)
        assert link.rates()["ESC_STATUS"].ok is True
        # another client re-rates ESC_STATUS on the vehicle to 20 Hz
        h.endpoint.links["onboard"].streams.set_interval("ESC_STATUS", 50_000, _loop_us())
        t_tamper = _loop_us()
        first = await link.rate_warnings.get()
        t_flagged = _loop_us()
        second = await link.rate_warnings.get()
        t_recovered = _loop_us()
        return t_tamper, first, t_flagged, second, t_recovered

    t_tamper, first, t_flagged, second, t_recovered = run_lockstep(lambda: _with_link(h, body, cfg))
    assert first.rate.name == "ESC_STATUS" and first.rate.ok is False
    assert first.rate.requested_hz == 50.0
    assert 20.0 <= first.rate.measured_hz < 45.0  # the window straddles the change
    assert t_flagged - t_tamper <= 1_000_000  # the next check that sees it outside 10 %
    assert second.rate.ok is True and second.rate.measured_hz == pytest.approx(50.0, abs=1.0)
    rerequests = [t for t, m in h.sent("COMMAND_LONG") if m.command == 511 and int(m.param1) == 291]
    assert len(rerequests) == 2 and rerequests[1] >= 5_000_000  # at most every 5 s
    assert h.endpoint.stream_interval_us("onboard", "ESC_STATUS") == 20000
    assert t_recovered - rerequests[1] <= 2_600_000  # one full window after the re-request


# ---------------------------------------------------------------------------------------------- commands
def test_commands_succeed_retry_time_out_and_fail_with_typed_errors():
    h = LockstepSitl()  # default second-ACK delay of DO_SET_MODE: 8 ms
    log: dict[str, object] = {}

    async def body(link: VehicleLink):
        async with asyncio.timeout(2.0):
            await link.wait_connected()
        await asyncio.sleep(0.2)
        out = await link.arm()
        log["arm"] = (out.result, out.sends, h.vehicle.armed)
        await link.disarm()

        # the first two tries are lost on the way to the vehicle
        lost = []
        h.drop_inbound = lambda data: (b := data) and _is_arm(b) and len(lost) < 2 and not lost.append(1)
        t0 = _loop_us()
        out = await link.arm()
        log["retry"] = (out.result, out.sends, _loop_us() - t0)
        log["retry_wire"] = [(t - t0, m.confirmation) for t, m in h.sent("COMMAND_LONG")
                             if m.command == 400 and m.param1 == 1.0 and t >= t0]
        await link.disarm()

        # every try is lost
        h.drop_inbound = _is_arm
        t0 = _loop_us()
        with pytest.raises(CommandTimeout) as exc:
            await link.arm()
        log["timeout"] = (exc.value.result, exc.value.sends, _loop_us() - t0, str(exc.value))
        h.drop_inbound = None

        # DO_SET_MODE: ACCEPTED from the receiver, then the commander's refusal (no setpoints yet)
        t0 = _loop_us()
        with pytest.raises(CommandDenied) as exc:
            await link.set_mode("OFFBOARD")
        log["offboard_refused"] = (exc.value.result, exc.value.call, _loop_us() - t0)

        # with a setpoint stream the same switch is accepted and shows in the next HEARTBEAT
        async def setpoints():
            while True:
                link.send_position_target(velocity_enu_m_s=(0.0, 0.0, 0.0))
                await asyncio.sleep(0.05)
        sp = asyncio.get_running_loop().create_task(setpoints())
        # (> 2 s later: the SITL treats an identical command within 2 s as a retry and replays only the
        # first ACK of DO_SET_MODE, without running it again)
        await asyncio.sleep(2.1)
        t0 = _loop_us()
        out = await link.set_mode("OFFBOARD")
        log["offboard"] = (out.result, _loop_us() - t0)
        await asyncio.sleep(1.1)
        log["mode"] = link.status.mode
        out = await link.set_mode("HOLD")
        sp.cancel()

        with pytest.raises(CommandDenied) as exc:
            await link.command_long(31001, call="user_2()")
        log["unsupported"] = (exc.value.result, exc.value.call)

        # IN_PROGRESS stops the retries; the final ACK comes 2.5 s later (past the 2 s of four tries)
        async def finish():
            await asyncio.sleep(2.5)
            h.endpoint.complete_command(31000, CommandResult(SitlResult.ACCEPTED))
        fin = asyncio.get_running_loop().create_task(finish())
        t0 = _loop_us()
        out = await link.command_long(31000, call="user_1()")
        log["in_progress"] = (out.result, out.sends, _loop_us() - t0)
        await fin

        # takeoff, then PX4 refuses to disarm in the air
        await link.arm()
        await link.takeoff()
        await asyncio.sleep(3.0)
        log["airborne"] = (link.status.mode, link.status.in_air)
        with pytest.raises(CommandDenied) as exc:
            await link.disarm()
        log["disarm_in_air"] = exc.value.result
        await link.land()
        await asyncio.sleep(1.1)
        log["landing"] = link.status.mode

    run_lockstep(lambda: _with_link(h, body))
    assert log["arm"] == (MavResult.ACCEPTED, 1, True)
    assert log["retry"][:2] == (MavResult.ACCEPTED, 3)
    assert 1_000_000 <= log["retry"][2] <= 1_002_000
    wire = log["retry_wire"]
    assert [c for _, c in wire] == [0, 1, 2]
    assert wire[0][0] <= 1000  # tapped at the SITL's next 1 ms pump
    assert [round((t - wire[0][0]) / 1000) for t, _ in wire] == [0, 500, 1000]
    assert log["timeout"][:2] == (MavResult.TIMEOUT, 4)
    assert log["timeout"][2] == 2_000_000
    assert "arm(): TIMEOUT" in log["timeout"][3]
    assert log["offboard_refused"][:2] == (MavResult.TEMPORARILY_REJECTED, "set_mode(OFFBOARD)")
    assert 8_000 <= log["offboard_refused"][2] <= 10_000  # the second ACK, 8 ms after the first
    assert log["offboard"][0] == MavResult.ACCEPTED and log["offboard"][1] <= 10_000
    assert log["mode"] == "OFFBOARD"
    assert log["unsupported"] == (MavResult.UNSUPPORTED, "user_2()")
    assert log["in_progress"][:2] == (MavResult.ACCEPTED, 1)
    assert 2_500_000 <= log["in_progress"][2] <= 2_502_000
    assert log["airborne"] == ("AUTO.LOITER", True)
    assert log["disarm_in_air"] == MavResult.TEMPORARILY_REJECTED
    assert log["landing"] == "AUTO.LAND"
    # the fake vehicle ran each command once per distinct request (the SITL replays ACKs of retries)
    assert sum(1 for c in h.vehicle.calls if c[0] == "set_mode" and c[2] == 6) == 2


def _is_arm(data: bytes) -> bool:
    mav = d.MAVLink(None)
    mav.robust_parsing = True
    return any(m.get_type() == "COMMAND_LONG" and m.command == 400 and m.param1 == 1.0
               for m in mav.parse_buffer(data) or [])


def test_commands_before_the_vehicle_is_there_fail_at_once():
    h = LockstepSitl()
    h.silent = True

    async def body(link: VehicleLink):
        with pytest.raises(NotConnected, match=r"arm\(\): no vehicle connected"):
            await link.arm()
        await asyncio.sleep(1.0)
        return link.state

    assert run_lockstep(lambda: _with_link(h, body)) == LinkState.SEARCHING


# ----------------------------------------------------------------------------------- what the vehicle gets
def test_odometry_arrives_at_the_vehicle_as_the_same_enu_estimate():
    h = LockstepSitl()
    q = F.quat_mul(F.quat_from_yaw_enu(0.5), (math.cos(0.05), math.sin(0.05), 0.0, 0.0))  # yaw 0.5, roll 0.1
    cov = np.diag([0.01, 0.04, 0.09, 0.001, 0.002, 0.003])
    cov[0, 1] = cov[1, 0] = 0.005  # east-north
    cov[0, 2] = cov[2, 0] = 0.003  # east-up
    cov[3, 5] = cov[5, 3] = 0.0004  # roll-yaw

    async def body(link: VehicleLink):
        async with asyncio.timeout(2.0):
            await link.wait_connected()
        link.send_odometry(123_456, (1.0, 2.0, 3.0), q, velocity_enu_m_s=(0.1, 0.2, -0.3),
                           omega_flu_rad_s=(0.01, 0.02, 0.03), pose_covariance=cov,
                           velocity_var_m2_s2=(0.001, 0.002, 0.003), quality=80, reset_counter=2)
        await asyncio.sleep(0.01)
        link.send_odometry(123_999, (1.0, 2.0, 3.0), q, velocity_flu_m_s=(1.0, 0.0, 0.0),
                           position_var_enu_m2=(0.01, 0.04, 0.09))
        await asyncio.sleep(0.01)

    run_lockstep(lambda: _with_link(h, body))
    world, body_v = h.vehicle.vision[-2:]
    assert world.time_us == 123_456 and world.source == "odometry"
    assert world.position_enu_m == pytest.approx((1.0, 2.0, 3.0), abs=1e-6)
    assert np.allclose(world.q_enu_flu, q, atol=1e-6) or np.allclose(world.q_enu_flu, -np.array(q), atol=1e-6)
    assert world.velocity_enu_m_s == pytest.approx((0.1, 0.2, -0.3), abs=1e-6)
    assert world.omega_flu_rad_s == pytest.approx((0.01, 0.02, 0.03), abs=1e-6)
    assert world.position_var_m2 == pytest.approx((0.01, 0.04, 0.09), rel=1e-6)
    assert world.velocity_var_m2_s2 == pytest.approx((0.001, 0.002, 0.003), rel=1e-6)
    assert world.attitude_var_rad2 == pytest.approx((0.001, 0.002, 0.003), rel=1e-6)
    assert world.quality == 80 and world.reset_counter == 2
    # a body-frame velocity is rotated into the world by the vehicle: forward at yaw 0.5 rad
    assert body_v.velocity_enu_m_s == pytest.approx(F.quat_rotate(q, (1.0, 0.0, 0.0)), abs=1e-6)
    # on the wire: the frames PX4 v1.16 accepts, VISION estimator, the NED covariance upper triangle
    (_, m1), (_, m2) = h.sent("ODOMETRY")[-2:]
    assert (m1.frame_id, m1.child_frame_id, m1.estimator_type) == (20, 20, 4)
    assert (m2.frame_id, m2.child_frame_id) == (20, 12)
    assert (m1.x, m1.y, m1.z) == pytest.approx((2.0, 1.0, -3.0))
    pc = m1.pose_covariance
    assert pc[0] == pytest.approx(0.04) and pc[6] == pytest.approx(0.01) and pc[11] == pytest.approx(0.09)
    assert pc[1] == pytest.approx(0.005)  # north-east
    assert pc[7] == pytest.approx(-0.003)  # east-down
    assert pc[17] == pytest.approx(-0.0004)  # roll-yaw: yaw flips sign FLU -> FRD
    assert math.isnan(m2.velocity_covariance[0])  # not given: unknown


def test_setpoints_arrive_at_the_vehicle_in_enu_one_metre_north_is_plus_y():
    h = LockstepSitl()

    async def body(link: VehicleLink):
        async with asyncio.timeout(2.0):
            await link.wait_connected()
        link.send_position_target(position_enu_m=(0.0, 1.0, 2.0))
        await asyncio.sleep(0.005)
        link.send_position_target(position_enu_m=(0.0, 1.0, 2.0), velocity_enu_m_s=(0.0, 0.5, 0.1),
                                  acceleration_enu_m_s2=(0.2, 0.0, 0.0), yaw_enu_rad=math.pi / 2)
        await asyncio.sleep(0.005)
        link.send_attitude_target(thrust=0.6, body_rate_flu_rad_s=(0.1, 0.2, 0.3))
        await asyncio.sleep(0.005)
        link.send_motor_thrust([1.0, 2.0, 3.0, float("nan")])
        await asyncio.sleep(0.005)

    run_lockstep(lambda: _with_link(h, body))
    pos_only, full = h.vehicle.position_targets[-2:]
    assert pos_only.position_enu_m == pytest.approx((0.0, 1.0, 2.0))
    assert not pos_only.controls_velocity and math.isnan(pos_only.yaw_enu_rad)
    assert full.position_enu_m == pytest.approx((0.0, 1.0, 2.0))
    assert full.velocity_enu_m_s == pytest.approx((0.0, 0.5, 0.1))
    assert full.acceleration_enu_m_s2 == pytest.approx((0.2, 0.0, 0.0))
    assert full.yaw_enu_rad == pytest.approx(math.pi / 2)
    (_, w1), (_, w2) = h.sent("SET_POSITION_TARGET_LOCAL_NED")[-2:]
    assert (w1.x, w1.y, w1.z) == pytest.approx((1.0, 0.0, -2.0))  # north, east, down
    assert w1.coordinate_frame == 1
    assert w1.type_mask == 0x8 | 0x10 | 0x20 | 0x40 | 0x80 | 0x100 | 0x400 | 0x800
    assert w2.type_mask == 0x800 and w2.yaw == pytest.approx(0.0)  # heading north
    att = h.vehicle.attitude_targets[-1]
    assert att.q_enu_flu is None and att.thrust == pytest.approx(0.6)
    assert att.body_rate_flu_rad_s == pytest.approx((0.1, 0.2, 0.3))
    mt = h.vehicle.motor_setpoints[-1]
    assert mt.thrust_n[:3] == pytest.approx((1.0, 2.0, 3.0)) and math.isnan(mt.thrust_n[3])


# ------------------------------------------------------------------------------------------ vehicle loss
def test_vehicle_loss_is_detected_3_s_after_the_last_heartbeat_and_the_link_recovers():
    h = LockstepSitl()
    cfg = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 200.0})
    changes = []

    async def body(link: VehicleLink):
        link.on_state_change(changes.append)
        await asyncio.sleep(2.5)
        h.silent = True  # the vehicle stops talking (its last HEARTBEAT was at t = 2 s)
        async with asyncio.timeout(4.0):
            await link.wait_state(LinkState.LOST)
        lost_at = _loop_us()
        link.imu.drain()
        with pytest.raises(NotConnected):
            await link.arm()
        await asyncio.sleep(2.0)
        imu_while_lost = link.imu.qsize()
        requests_before = len([1 for _, m in h.sent("COMMAND_LONG") if m.command == 511])
        h.silent = False
        resumed_at = _loop_us()
        async with asyncio.timeout(1.5):
            await link.wait_connected()
        back_at = _loop_us()
        await asyncio.sleep(3.0)
        requests_after = len([1 for _, m in h.sent("COMMAND_LONG") if m.command == 511])
        return (lost_at, imu_while_lost, resumed_at, back_at, requests_before, requests_after,
                link.rates()["HIGHRES_IMU"], link.imu.drain())

    lost_at, imu_lost, resumed_at, back_at, req_before, req_after, rate, imu = run_lockstep(
        lambda: _with_link(h, body, cfg))
    assert [c.state for c in changes] == [LinkState.CONNECTED, LinkState.LOST, LinkState.CONNECTED]
    lost = changes[1]
    assert lost.last_heartbeat_us == 2_000_000
    assert lost_at - lost.last_heartbeat_us == 3_000_000  # exactly the 3 s timeout
    assert imu_lost == 0
    assert back_at - resumed_at <= 1_000_000  # the vehicle's next HEARTBEAT
    assert req_after == req_before + 1  # streams requested again on reconnect
    assert rate.ok is True and rate.measured_hz == pytest.approx(200.0, abs=2.0)
    assert len(imu) > 500


# -------------------------------------------------------------------------------------------- bad input
def test_garbage_nan_wrong_sysid_reordering_and_floods_are_counted_and_survived():
    h = LockstepSitl()
    rng = np.random.default_rng(5)
    injected = {}

    async def body(link: VehicleLink):
        async with asyncio.timeout(2.0):
            await link.wait_connected()
        await asyncio.sleep(1.0)
        now = _loop_us()
        good = frame(highres_imu(now + 10))
        # garbage, a truncated frame, a frame with one flipped payload bit
        h.inject(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
        h.inject(good[:-5])
        bad = bytearray(good)
        bad[20] ^= 0x10
        h.inject(bytes(bad))
        # NaN accelerometer and gyro fields from the vehicle itself
        for k in range(5):
            h.inject(frame(highres_imu(now + 20 + k, accel_frd=(math.nan, 0.0, -9.81))))
        h.inject(frame(highres_imu(now + 30, gyro_frd=(0.0, math.inf, 0.0))))
        # another system: a second autopilot and its IMU
        for k in range(3):
            h.inject(frame(d.MAVLink_heartbeat_message(2, 12, 29, 0, 3, 3), sysid=7))
            h.inject(frame(highres_imu(now + 40 + k), sysid=7))
        # samples from the past (0.5 s old: reordering, not a reboot)
        for k in range(4):
            h.inject(frame(highres_imu(now - 500_000 + k)))
        # a flood of 5000 ATTITUDE in one burst
        att = frame(d.MAVLink_attitude_message(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        for _ in range(5000):
            h.inject(att)
        injected["t"] = _loop_us()
        await asyncio.sleep(0.5)
        link.imu.drain()
        link.attitude.drain()
        await asyncio.sleep(1.0)
        out = await link.arm()
        return link.stats.rejected(), link.imu.drain(), link.attitude.get_nowait(), out, link.state

    rejected, imu, att, arm, state = run_lockstep(lambda: _with_link(h, body))
    assert rejected["nan"] == 6
    assert rejected["wrong_sysid"] == 6
    assert rejected["out_of_order"] == 4
    assert rejected["bad_crc"] >= 1
    assert rejected["truncated"] >= 1
    assert 4940 <= rejected["flood"] <= 5000  # the ATTITUDE bucket holds 50 tokens
    # still alive: connected, commands work, samples keep coming in order
    assert state == LinkState.CONNECTED and arm.result == MavResult.ACCEPTED
    assert len(imu) >= 900 and all(b.t_us > a.t_us for a, b in zip(imu, imu[1:], strict=False))
    assert all(math.isfinite(sum(s.accel_flu_m_s2)) for s in imu)
    assert att is not None and att.rx_us > injected["t"] + 500_000


# ------------------------------------------------------------------------------------------ cancellation
def test_leaving_the_block_cancels_the_link_cleanly_and_errors_keep_their_type():
    h = LockstepSitl()

    async def main():
        async with asyncio.TaskGroup() as tg:
            sitl = tg.create_task(h.run())
            base = {t for t in asyncio.all_tasks() if t is not asyncio.current_task()}
            # an error in the caller's block comes out as itself, and the link's tasks are gone
            with pytest.raises(KeyError, match="boom"):
                async with VehicleLink.connect(h.companion_end) as link:
                    await link.wait_connected()
                    raise KeyError("boom")
            await asyncio.sleep(0)
            after_error = {t for t in asyncio.all_tasks() if t is not asyncio.current_task()} - base
            # a timeout scoped around the block cancels a pending command and the link
            t0 = _loop_us()
            with pytest.raises(TimeoutError):
                async with asyncio.timeout(1.5):
                    async with VehicleLink.connect(h.companion_end) as link:
                        await link.wait_connected()  # the SITL's next HEARTBEAT, at 1 s
                        h.drop_inbound = _is_arm
                        await link.arm()  # never answered: would take 2 s
            h.drop_inbound = None
            t_cancelled = _loop_us() - t0
            arms = [t for t, m in h.sent("COMMAND_LONG") if m.command == 400]
            await asyncio.sleep(0)
            after_timeout = {t for t in asyncio.all_tasks() if t is not asyncio.current_task()} - base
            hb_before = len(h.sent("HEARTBEAT"))
            await asyncio.sleep(2.0)
            hb_after = len(h.sent("HEARTBEAT"))
            sitl.cancel()
        return after_error, after_timeout, t_cancelled, arms, hb_before, hb_after

    after_error, after_timeout, t_cancelled, arms, hb_before, hb_after = run_lockstep(main)
    assert after_error == set() and after_timeout == set()
    assert 1_500_000 <= t_cancelled <= 1_502_000
    assert 1_000_000 <= arms[0] <= 1_003_000  # the arm was in flight when the scope ran out
    assert len(arms) <= 2 and arms[-1] <= 1_501_000  # (its first retry falls due at 1.5 s too)
    assert hb_after == hb_before  # nothing of the closed links is still running
