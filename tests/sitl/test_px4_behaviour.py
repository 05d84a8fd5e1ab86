"""The emulated PX4's behaviour against the v1.16 timelines (reference/px4-v1.16-sih-behaviour.md), in lockstep.

pymavlink is the client on the vehicle's in-memory links; simulated time only, so each flight takes seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from tests.sitl.px4_harness import LockstepGcs, upload_mission, waypoint

ACCEPTED, TEMPORARILY_REJECTED, DENIED = 0, 1, 2
HOLD, TAKEOFF, LAND, RTL, MISSION = (4, 3), (4, 2), (4, 6), (4, 5), (4, 4)
POSCTL = (3, 0)


def _hb(gcs: LockstepGcs) -> list:
    return [r.msg for r in gcs.messages("HEARTBEAT", "gcs") if r.msg.get_srcComponent() == 1]


def _mode(hb) -> tuple[int, int]:  # noqa: ANN001
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


@pytest.fixture
def gcs() -> LockstepGcs:
    return LockstepGcs.for_scenario()


def test_takeoff_climbs_to_the_default_altitude_then_holds(gcs: LockstepGcs):
    gcs.run(3.0)
    t0 = gcs.now_us
    gcs.arm()
    gcs.takeoff()
    gcs.run(1.0)
    assert gcs.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, t0) == [ACCEPTED]
    assert gcs.acks(mav.MAV_CMD_NAV_TAKEOFF, t0) == [ACCEPTED]
    assert gcs.run(15.0, until=lambda: gcs.stack.cmdr.nav_mode == HOLD)
    gcs.run(4.0)
    texts = gcs.texts(t0)
    assert texts[:3] == ["Armed by external command\t", "Using default takeoff altitude: 2.5 m\t",
                         "Takeoff detected\t"]
    modes = [_mode(h) for h in _hb(gcs) if h.base_mode & 128]
    assert modes[0] == TAKEOFF and modes[-1] == HOLD and TAKEOFF not in modes[modes.index(HOLD):]
    states = [r.msg.landed_state for r in gcs.messages("EXTENDED_SYS_STATE", "gcs", t0)]
    assert mav.MAV_LANDED_STATE_TAKEOFF in states and states[-1] == mav.MAV_LANDED_STATE_IN_AIR
    heights = []
    for _ in range(30):
        gcs.run(0.1)
        heights.append(gcs.truth()[0][2])
    assert np.mean(heights) == pytest.approx(2.5, abs=0.2)  # MIS_TAKEOFF_ALT


def test_disarm_in_air_is_refused_and_land_disarms_on_the_ground(gcs: LockstepGcs):
    gcs.fly_to_hold()
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, t0) == [TEMPORARILY_REJECTED]
    assert "Disarming denied: not landed\t" in gcs.texts(t0)
    assert gcs.stack.cmdr.armed
    t1 = gcs.now_us
    gcs.command(mav.MAV_CMD_NAV_LAND, *([math.nan] * 7))
    assert gcs.run(40.0, until=lambda: not gcs.stack.cmdr.armed)
    gcs.run(1.5)
    texts = gcs.texts(t1)
    assert texts[0] == "Landing at current position\t"
    assert texts.index("Landing detected\t") < texts.index("Disarmed by landing\t")
    detected = next(r.t_us for r in gcs.messages("STATUSTEXT", "gcs", t1) if r.msg.text == "Landing detected\t")
    disarmed = next(r.t_us for r in gcs.messages("STATUSTEXT", "gcs", t1) if r.msg.text == "Disarmed by landing\t")
    assert (disarmed - detected) / 1e6 == pytest.approx(2.0, abs=0.1)  # COM_DISARM_LAND
    assert mav.MAV_LANDED_STATE_LANDING in [r.msg.landed_state for r in gcs.messages("EXTENDED_SYS_STATE", "gcs", t1)]
    last = _hb(gcs)[-1]
    assert _mode(last) == HOLD and not last.base_mode & 128 and last.system_status == mav.MAV_STATE_STANDBY
    assert gcs.truth()[0][2] == 0.0 and not gcs.instance.vehicle.crashed


def test_arming_and_doing_nothing_disarms_after_spoolup_plus_com_disarm_prflt(gcs: LockstepGcs):
    gcs.run(3.0)
    t0 = gcs.now_us
    gcs.arm()
    assert gcs.run(15.0, until=lambda: not gcs.stack.cmdr.armed)
    when = next(r.t_us for r in gcs.messages("STATUSTEXT", "gcs", t0)
                if r.msg.text == "Disarmed by auto preflight disarming\t")
    assert (when - t0) / 1e6 == pytest.approx(11.0, abs=0.1)  # COM_SPOOLUP_TIME 1 s + COM_DISARM_PRFLT 10 s


def test_offboard_without_a_setpoint_stream_is_refused_with_the_double_ack(gcs: LockstepGcs):
    gcs.fly_to_hold()
    t0 = gcs.now_us
    gcs.set_mode(6)
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_DO_SET_MODE, t0) == [ACCEPTED, TEMPORARILY_REJECTED]
    assert "Switching to Offboard is currently not available\t" in gcs.texts(t0)
    gcs.run(1.5)
    assert _mode(_hb(gcs)[-1]) == HOLD
    t1 = gcs.now_us
    gcs.set_mode(4, 6)  # AUTO.LAND: allowed, no text, two ACCEPTED
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_DO_SET_MODE, t1) == [ACCEPTED, ACCEPTED]


def test_offboard_velocity_flies_north_and_its_loss_falls_back_to_position_mode(gcs: LockstepGcs):
    gcs.fly_to_hold()
    north0 = gcs.truth()[0][1]
    t0 = gcs.now_us
    for _ in range(4):  # the stream must be current before the switch
        gcs.setpoint_velocity(1.0, 0.0, 0.0)
        gcs.run(0.05)
    gcs.set_mode(6)
    for _ in range(60):  # 3 s at 20 Hz
        gcs.setpoint_velocity(1.0, 0.0, 0.0)
        gcs.run(0.05)
    assert gcs.acks(mav.MAV_CMD_DO_SET_MODE, t0) == [ACCEPTED, ACCEPTED]
    assert gcs.stack.cmdr.nav_mode == (6, 0)
    _, vel, _, _, _ = gcs.truth()
    assert gcs.truth()[0][1] - north0 > 1.0 and vel[1] > 0.5  # north is +y in ENU
    last_sp = gcs.now_us - 50_000  # the last setpoint went out before the final 50 ms step
    assert gcs.run(3.0, until=lambda: gcs.stack.cmdr.nav_mode == POSCTL)
    lost_after = (gcs.now_us - last_sp) / 1e6
    # COM_OF_LOSS_T = 1.0 s (+ one 20 ms commander period); COM_OBL_RC_ACT = 0 (Position mode)
    assert 1.0 <= lost_after <= 1.03
    gcs.run(2.0)
    assert "Failsafe activated\t" in gcs.texts(last_sp)
    hb = _hb(gcs)[-1]
    assert _mode(hb) == POSCTL and hb.system_status == mav.MAV_STATE_CRITICAL


def test_gcs_link_loss_holds_for_com_fail_act_t_then_returns(gcs: LockstepGcs):
    gcs.stack.params.set("NAV_DLL_ACT", 2)
    gcs.stack.params.set("COM_DL_LOSS_T", 5)
    gcs.fly_to_hold()
    gcs.set_mode(4, 3)
    gcs.heartbeat = False
    last_hb = max(r.t_us for r in gcs.log if r.link == "gcs") - 1  # the harness sent its last heartbeat before
    last_hb = gcs._next_hb_us - 1_000_000  # noqa: SLF001
    assert gcs.run(12.0, until=lambda: gcs.stack.cmdr.failsafe_action != 0)
    declared = (gcs.now_us - last_hb) / 1e6
    assert declared == pytest.approx(7.5, abs=0.1)  # 2.5 s heartbeat timeout + COM_DL_LOSS_T 5 s
    assert gcs.stack.cmdr.nav_mode == HOLD
    t_hold = gcs.now_us
    assert gcs.run(8.0, until=lambda: gcs.stack.cmdr.nav_mode == RTL)
    assert (gcs.now_us - t_hold) / 1e6 == pytest.approx(5.0, abs=0.1)  # COM_FAIL_ACT_T
    assert gcs.run(60.0, until=lambda: not gcs.stack.cmdr.armed)
    home = gcs.stack.home_m
    assert math.hypot(gcs.truth()[0][0] - home[0], gcs.truth()[0][1] - home[1]) < 1.0


def test_a_three_waypoint_mission_flies_reports_progress_and_finishes(gcs: LockstepGcs):
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    proj = gcs.stack.projection
    lat0, lon0 = proj.lat0_deg, proj.lon0_deg
    lat_n, _ = proj.reproject(15.0, 0.0)
    lat_ne, lon_ne = proj.reproject(15.0, 15.0)
    _, lon_e = proj.reproject(0.0, 15.0)
    items = [waypoint(0, lat_n, lon0, 5.0), waypoint(1, lat_ne, lon_ne, 5.0), waypoint(2, lat0, lon_e, 5.0)]
    assert upload_mission(gcs, items) == mav.MAV_MISSION_ACCEPTED
    t0 = gcs.now_us
    gcs.arm()
    gcs.set_mode(4, 4)
    assert gcs.run(90.0, until=lambda: any(t == "Mission finished, loitering\t" for t in gcs.texts(t0)))
    texts = gcs.texts(t0)
    assert texts.index("Executing Mission\t") < texts.index("Climb to 5.0 meters above home\t")
    reached = [r.msg.seq for r in gcs.messages("MISSION_ITEM_REACHED", "gcs", t0)]
    assert reached == [0, 1, 2]
    gcs.run(2.0)
    assert _mode(_hb(gcs)[-1]) == HOLD
    pos = gcs.truth()[0]
    assert math.hypot(pos[0] - 15.0, pos[1] - 0.0) < 1.5 and abs(pos[2] - 5.0) < 0.8


def test_return_to_launch_climbs_flies_home_and_lands(gcs: LockstepGcs):
    gcs.fly_to_hold()
    gcs.stack.params.set("RTL_RETURN_ALT", 10.0)
    t_goto = gcs.now_us
    gcs.goto(15.0, 0.0, 5.0)  # 15 m north, 5 m up
    gcs.run(15.0)
    assert gcs.acks(mav.MAV_CMD_DO_REPOSITION, t_goto) == [ACCEPTED]
    pos = gcs.truth()[0]
    assert pos[1] == pytest.approx(15.0, abs=0.5) and abs(pos[0]) < 0.5 and pos[2] == pytest.approx(5.0, abs=0.3)
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert gcs.run(90.0, until=lambda: not gcs.stack.cmdr.armed)
    texts = gcs.texts(t0)
    assert any(t.startswith("RTL: start return at") and "(10 m above destination)" in t for t in texts)
    assert "RTL: land at destination\t" in texts
    pos = gcs.truth()[0]
    home = gcs.stack.home_m
    assert math.hypot(pos[0] - home[0], pos[1] - home[1]) < 1.0 and pos[2] == 0.0


def test_motor_failure_injection_makes_the_uncontrolled_vehicle_crash_and_is_reported(gcs: LockstepGcs):
    assert gcs.stack.params.get_int("SYS_FAILURE_EN") == 1  # as in the v1.16 SIH capture
    gcs.fly_to_hold()
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_INJECT_FAILURE, 101, 1, 1)  # FAILURE_UNIT_SYSTEM_MOTOR, OFF, motor 1
    assert gcs.run(10.0, until=lambda: gcs.instance.vehicle.crashed)
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_INJECT_FAILURE, t0) == [ACCEPTED]
    texts = gcs.texts(t0)
    assert any(t.startswith("Crash detected") for t in texts)
    assert any(t.startswith("Attitude failure detected") for t in texts)


def test_failure_injection_is_refused_when_sys_failure_en_is_off(gcs: LockstepGcs):
    gcs.stack.params.set("SYS_FAILURE_EN", 0)
    gcs.run(1.0)
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_INJECT_FAILURE, 101, 1, 1)
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_INJECT_FAILURE, t0) == [DENIED]
    assert gcs.instance.vehicle.quad.motor_ok == (True,) * 4
