"""The emulated PX4's behaviour against the timelines observed on PX4 v1.16.0 SITL with SIH, in lockstep.

pymavlink is the client on the vehicle's in-memory links; simulated time only, so each flight takes seconds.
The vehicle is the pytest plugin's ``uwb_vehicle`` fixture (`sitl.testing.LockstepGcs`, ``sitl_default``
unless a test's ``uwb_scenario`` marker names another scenario or overrides), torn down with its thread check.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from sitl.pytest_plugin import uwb_spec
from sitl.testing import LockstepGcs, upload_mission, waypoint

ACCEPTED, TEMPORARILY_REJECTED, DENIED = 0, 1, 2
HOLD, TAKEOFF, LAND, RTL, MISSION = (4, 3), (4, 2), (4, 6), (4, 5), (4, 4)
POSCTL = (3, 0)


def _hb(gcs: LockstepGcs) -> list:
    return [r.msg for r in gcs.messages("HEARTBEAT", "gcs") if r.msg.get_srcComponent() == 1]


def _mode(hb) -> tuple[int, int]:  # noqa: ANN001
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


@pytest.fixture
def gcs(uwb_vehicle: LockstepGcs) -> LockstepGcs:
    """The plugin's lockstep vehicle: ``sitl_default`` or the test's ``uwb_scenario`` marker."""
    return uwb_vehicle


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
    # each reached item is announced at once and then repeated at 1 Hz (PX4 v1.16): first copies in order
    assert list(dict.fromkeys(reached)) == [0, 1, 2]
    t0_copies = [r.t_us for r in gcs.messages("MISSION_ITEM_REACHED", "gcs", t0) if r.msg.seq == 0]
    assert len(t0_copies) >= 3 and all(abs(b - a - 1_000_000) <= 25_000 for a, b in
                                       zip(t0_copies, t0_copies[1:], strict=False))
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


def _odometry(gcs: LockstepGcs) -> None:
    """External vision from the truth (what the companion's EKF provides), ODOMETRY in LOCAL_FRD (PX4 v1.16)."""
    pos, vel, q, _, _ = gcs.truth()
    qw, qx, qy, qz = q
    # ENU/FLU -> NED/FRD: position (y, x, -z); attitude q_ned_frd = q_ned_enu ⊗ q ⊗ q_flu_frd
    s = math.sqrt(0.5)
    a = (0.0, s, s, 0.0)  # NED <- ENU

    def mul(p, r):  # noqa: ANN001, ANN202
        return (p[0] * r[0] - p[1] * r[1] - p[2] * r[2] - p[3] * r[3], p[0] * r[1] + p[1] * r[0] + p[2] * r[3] - p[3] * r[2],
                p[0] * r[2] - p[1] * r[3] + p[2] * r[0] + p[3] * r[1], p[0] * r[3] + p[1] * r[2] - p[2] * r[1] + p[3] * r[0])

    q_ned = mul(mul(a, (qw, qx, qy, qz)), (0.0, 1.0, 0.0, 0.0))
    cov = [float("nan")] * 21
    cov[0] = cov[6] = cov[11] = 0.01
    gcs.send(mav.MAVLink_odometry_message(gcs.now_us, 20, 20, pos[1], pos[0], -pos[2], q_ned, vel[1], vel[0], -vel[2],
                                          0, 0, 0, cov, cov, 0, mav.MAV_ESTIMATOR_TYPE_VISION, 100), "onboard")


@pytest.mark.uwb_scenario("hover", overrides={"px4": {"aiding": "vision"}})
def test_losing_external_vision_in_vision_mode_triggers_position_loss_and_a_descent(gcs: LockstepGcs):
    assert gcs.stack.params.get_int("EKF2_EV_CTRL") == 15
    assert gcs.run(2.0)
    assert gcs.stack.home_m is None  # no GPS: no position until vision arrives
    for _ in range(100):
        _odometry(gcs)
        gcs.run(0.03)
    assert gcs.stack.home_m is not None
    gcs.arm()
    gcs.takeoff()
    for _ in range(400):  # 12 s with ODOMETRY at 33 Hz
        _odometry(gcs)
        gcs.run(0.03)
    assert gcs.stack.cmdr.nav_mode == HOLD and gcs.truth()[0][2] == pytest.approx(2.5, abs=0.3)
    t0 = gcs.now_us
    assert gcs.run(8.0, until=lambda: gcs.stack.cmdr.failsafe_action != 0)
    # EKF2_NOAID_TOUT = 5 s without aiding -> the position is invalid -> Hold cannot run -> Descend (AUTO.LAND)
    assert (gcs.now_us - t0) / 1e6 == pytest.approx(5.0, abs=0.1)
    assert gcs.stack.cmdr.nav_mode == LAND
    assert "Failsafe activated\t" in gcs.texts(t0)
    z0 = gcs.truth()[0][2]
    gcs.run(2.0)
    assert gcs.truth()[0][2] < z0 - 0.5  # descending


@pytest.mark.uwb_scenario(overrides={"px4": {"battery_capacity_wh": 0.15, "battery_min_remaining": 0.0}})
def test_a_critical_battery_triggers_the_low_battery_action(gcs: LockstepGcs):
    gcs.fly_to_hold()
    assert gcs.stack.params.get_int("COM_LOW_BAT_ACT") == 3  # Return, then land (v1.16 default)
    t0 = gcs.now_us
    assert gcs.run(60.0, until=lambda: gcs.stack.cmdr.nav_mode in (RTL, LAND))
    assert gcs.stack.battery.remaining <= gcs.stack.params.get_float("BAT_CRIT_THR")
    assert "Failsafe activated\t" in gcs.texts(t0)
    levels = [r.msg.battery_remaining for r in gcs.messages("BATTERY_STATUS", "gcs", t0)]
    assert levels[0] > levels[-1] >= 0


def test_geofence_breach_triggers_gf_action(gcs: LockstepGcs):
    gcs.stack.params.set("GF_MAX_HOR_DIST", 6.0)
    gcs.stack.params.set("GF_ACTION", 3)  # Return
    gcs.fly_to_hold()
    t0 = gcs.now_us
    gcs.goto(12.0, 0.0, 3.0)
    assert gcs.run(20.0, until=lambda: gcs.stack.cmdr.nav_mode == RTL)
    assert "Failsafe activated\t" in gcs.texts(t0)
    home = gcs.stack.home_m
    pos = gcs.truth()[0]
    assert 5.0 < math.hypot(pos[0] - home[0], pos[1] - home[1]) < 9.0  # caught just past the fence


@pytest.mark.parametrize(("uwb_vehicle", "descends"),
                         [(uwb_spec(overrides={"px4": {"profile": profile}}), descends)
                          for profile, descends in (("strict", True), ("headless", False))],
                         indirect=["uwb_vehicle"], ids=["strict", "headless"])
def test_position_mode_without_sticks_descends_in_the_strict_profile_and_holds_headless(gcs: LockstepGcs, descends):
    gcs.fly_to_hold()
    gcs.set_mode(3)  # POSCTL, no MANUAL_CONTROL
    gcs.run(0.5)
    z0 = gcs.truth()[0][2]
    gcs.run(3.0)
    dz = gcs.truth()[0][2] - z0
    if descends:  # PX4 v1.16 SIH: "Matching flight task was not able to run", ~0.6-0.7 m/s down
        assert dz == pytest.approx(-0.7 * 3.0, abs=0.6)
    else:
        assert abs(dz) < 0.3


KEY_HEX = "00" * 31 + "2a"


@pytest.mark.uwb_scenario(overrides={"px4": {"signing_key_hex": KEY_HEX}})
def test_signed_links_refuse_unsigned_commands(gcs: LockstepGcs):
    gcs.run(3.0)
    gcs.arm()  # unsigned
    gcs.run(1.0)
    assert not gcs.stack.cmdr.armed
    assert gcs.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == []


def test_garbage_and_hostile_messages_never_crash_or_stall_the_flying_vehicle(gcs: LockstepGcs):
    rng = np.random.default_rng(20261213)
    gcs.fly_to_hold()
    good = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0).pack(gcs.mav["gcs"])
    hostile = [
        mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, *([float("nan")] * 11)),
        mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, float("inf"), -1e30, 1e30, *([0.0] * 8)),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [float("nan")] * 4, float("inf"), 0, 0, 5.0),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 99, 77, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, *([float("inf")] * 7)),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_REPOSITION, 0, -5, 1, 0, float("nan"), 1e9, -1e9, 1e9),
        mav.MAVLink_command_long_message(1, 1, 31999, 0, *([1.0] * 7)),  # unknown command
        mav.MAVLink_command_long_message(7, 9, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),  # wrong target
        mav.MAVLink_param_set_message(1, 1, b"MPC_XY_CRUISE", float("nan"), 9),
        mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9),
        mav.MAVLink_mission_count_message(1, 1, 65535, 0),
        mav.MAVLink_manual_control_message(1, 32767, -32768, 5000, 1000, 0),
    ]
    answered_pings = 0
    for k in range(300):
        choice = rng.integers(4)
        link = "gcs" if rng.random() < 0.5 else "onboard"
        if choice == 0:
            gcs.ends[link].send(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        elif choice == 1:
            data = bytearray(good)
            data[int(rng.integers(len(data)))] ^= 0xFF  # bad CRC or corrupted field
            gcs.ends[link].send(bytes(data[: int(rng.integers(1, len(data) + 1))]))  # maybe truncated
        elif choice == 2:
            gcs.send(hostile[int(rng.integers(len(hostile)))], link)
        else:
            gcs.send(mav.MAVLink_ping_message(gcs.now_us, k, 0, 0), "gcs")
        gcs.run(0.01)
    gcs.run(1.0)
    answered_pings = len([r for r in gcs.messages("PING", "gcs") if r.msg.target_system == 255])
    assert answered_pings > 50
    assert not gcs.instance.vehicle.crashed and gcs.stack.cmdr.armed
    assert gcs.truth()[0][2] > 1.0  # still flying
    hb_times = [r.t_us for r in gcs.messages("HEARTBEAT", "gcs") if r.msg.get_srcComponent() == 1]
    assert max(np.diff(hb_times[-5:])) <= 1_000_000  # heartbeats kept coming at 1 Hz
    assert gcs.instance.endpoint.stats.unhandled == 0, gcs.instance.endpoint.stats.last_error


@pytest.mark.uwb_scenario(overrides={"px4": {"profile": "strict"}})
def test_manual_control_loss_after_flying_with_sticks_triggers_nav_rcl_act(gcs: LockstepGcs):
    gcs.stack.params.set("COM_RC_IN_MODE", 1)
    gcs.fly_to_hold()
    gcs.set_mode(3)  # POSCTL, sticks centred: holds
    for _ in range(100):
        gcs.send(mav.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
        gcs.run(0.02)
    z0 = gcs.truth()[0][2]
    assert gcs.stack.cmdr.nav_mode == POSCTL and abs(z0 - 2.5) < 0.4
    t0 = gcs.now_us
    assert gcs.run(10.0, until=lambda: gcs.stack.cmdr.nav_mode == RTL)  # NAV_RCL_ACT = 2 (Return)
    # COM_RC_LOSS_T 0.5 s, then Hold for COM_FAIL_ACT_T 5 s, then Return
    assert (gcs.now_us - t0) / 1e6 == pytest.approx(0.5 + 5.0, abs=0.1)


def test_offboard_body_rates_and_per_motor_thrust_setpoints_drive_the_vehicle(gcs: LockstepGcs):
    gcs.fly_to_hold()
    af = gcs.instance.scenario.vehicle
    hover_thrust = gcs.stack.hover_thrust
    # SET_ATTITUDE_TARGET: body rates (ignore attitude, bit 7) + hover thrust -> a roll rate to the right (FRD +x)
    for _ in range(10):
        gcs.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 0b1000_0000, [1, 0, 0, 0], 0.0, 0, 0,
                                                         hover_thrust), "onboard")
        gcs.run(0.02)
    gcs.set_mode(6)
    for _ in range(15):
        gcs.send(mav.MAVLink_set_attitude_target_message(0, 1, 1, 0b1000_0000, [1, 0, 0, 0], 0.5, 0, 0,
                                                         hover_thrust), "onboard")
        gcs.run(0.02)
    _, _, _, omega, _ = gcs.truth()
    assert omega[0] == pytest.approx(0.5, abs=0.15)  # FRD roll rate +0.5 = FLU +0.5 about x
    # MOTOR_THRUST_SETPOINT (project dialect): equal thrusts of m g / 4 hold the vehicle up for a moment
    from uwbproto.dialect import uwb as dialect

    dm = dialect.MAVLink(None, 255, 190)
    each = af.mass_kg * 9.81 / 4
    for _ in range(50):
        msg = dialect.MAVLink_motor_thrust_setpoint_message(gcs.now_us, [each] * 4 + [math.nan] * 4, 1, 1, 4)
        gcs.ends["onboard"].send(msg.pack(dm))
        gcs.run(0.004)
    assert gcs.stack._control_kind == "motors"  # noqa: SLF001
    thrusts = gcs.instance.vehicle.quad.thrusts_N()
    assert sum(thrusts) == pytest.approx(af.mass_kg * 9.81, rel=0.05)


# ------------------------------------------------------------------ mission semantics (PX4 v1.16 capture)
_REF = __import__("json").loads((__import__("pathlib").Path(__file__).parent / "mavlink" / "data"
                                 / "px4_v1_16_mission_reference.json").read_text())
INT32_MAX, INT32_MIN = 2 ** 31 - 1, -(2 ** 31)


def _do_change_speed(seq: int, speed_m_s: float):  # noqa: ANN202 - as MAVSDK inserts it (frame MISSION)
    return mav.MAVLink_mission_item_int_message(1, 1, seq, 2, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1.0, speed_m_s,
                                                -1.0, 0.0, 0, 0, 0.0, 0)


def _reached(gcs: LockstepGcs, t0: int) -> list:
    return [(r.t_us, r.msg.seq) for r in gcs.messages("MISSION_ITEM_REACHED", "gcs", t0)]


def test_mission_start_arms_reports_do_item_seqs_and_repeats_reached_at_1_hz(gcs: LockstepGcs):
    ref = _REF["mission_item_reached"]
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    proj = gcs.stack.projection
    lat_n, lon0 = proj.reproject(8.0, 0.0)
    lat_ne, lon_ne = proj.reproject(8.0, 8.0)
    items = [waypoint(0, lat_n, lon0, 4.0), _do_change_speed(1, 3.0), waypoint(2, lat_ne, lon_ne, 4.0)]
    assert upload_mission(gcs, items) == mav.MAV_MISSION_ACCEPTED
    assert not gcs.armed
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_MISSION_START, 0, 0)  # no arm command: PX4 v1.16 arms on the mission start
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_MISSION_START, t0) == [ACCEPTED] and gcs.armed
    texts = gcs.texts(t0)
    assert texts[:2] == [_REF["mission_start"]["armed_text"], "Executing Mission\t"]
    assert gcs.run(60.0, until=lambda: "Mission finished, loitering\t" in gcs.texts(t0))
    t_end = gcs.now_us
    gcs.run(ref["copies_per_reached_item"] * ref["repeat_interval_s"] + 1.0)
    reached = _reached(gcs, t0)
    seqs = [s for _, s in reached]
    # waypoint 0 is reported with the seq of the DO_CHANGE_SPEED after it, never 0
    assert 0 not in seqs and list(dict.fromkeys(seqs)) == [ref["reported_seq_for_waypoint_0"], 2]
    last = [t for t, s in reached if s == 2]
    assert len(last) == ref["copies_per_reached_item"] and last[0] <= t_end
    gaps_s = [(b - a) / 1e6 for a, b in zip(last, last[1:], strict=False)]
    assert all(g == pytest.approx(ref["repeat_interval_s"], abs=0.02) for g in gaps_s)
    first = [t for t, s in reached if s == 1]
    assert first and first[-1] < last[0] and len(first) <= ref["copies_per_reached_item"]


def test_mission_start_does_not_arm_when_the_prearm_checks_fail(gcs: LockstepGcs):
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    lat_n, lon0 = gcs.stack.projection.reproject(8.0, 0.0)
    assert upload_mission(gcs, [waypoint(0, lat_n, lon0, 4.0)]) == mav.MAV_MISSION_ACCEPTED
    gcs.stack.params.set("NAV_DLL_ACT", 2)  # the GCS-connection pre-arm check now applies
    gcs.heartbeat = False
    gcs.run(4.0)  # 2.5 s after the last GCS heartbeat the link no longer counts as connected
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_MISSION_START, 0, 0)
    gcs.run(1.0)
    assert gcs.acks(mav.MAV_CMD_MISSION_START, t0) == [TEMPORARILY_REJECTED]
    assert not gcs.armed


def _item_int(x: int, y: int, z: float, frame: int = 6):  # noqa: ANN202
    return mav.MAVLink_mission_item_int_message(1, 1, 0, frame, mav.MAV_CMD_NAV_WAYPOINT, 1, 1, 0.0, 1.0, 0.0,
                                                math.nan, x, y, z, 0)


def _item_float(lat: float, lon: float, z: float, frame: int = 3):  # noqa: ANN202
    return mav.MAVLink_mission_item_message(1, 1, 0, frame, mav.MAV_CMD_NAV_WAYPOINT, 1, 1, 0.0, 1.0, 0.0,
                                            math.nan, lat, lon, z, 0)


OUT_OF_RANGE = {
    "latitude 1e9 (float)": lambda: _item_float(1e9, 8.5, 5.0),
    "latitude NaN (float)": lambda: _item_float(math.nan, 8.5, 5.0),
    "longitude 200 (float)": lambda: _item_float(47.4, 200.0, 5.0),
    "x int32 max": lambda: _item_int(INT32_MAX, 85_000_000, 5.0),
    "y int32 min": lambda: _item_int(473_977_000, INT32_MIN, 5.0),
    "altitude NaN": lambda: _item_int(473_977_000, 85_456_000, math.nan),
    "altitude inf": lambda: _item_int(473_977_000, 85_456_000, math.inf),
    "altitude 1e6 m": lambda: _item_int(473_977_000, 85_456_000, 1e6),
    "local x 1e9 m": lambda: _item_float(1e9, 0.0, -5.0, frame=1),
}


@pytest.mark.parametrize("case", list(OUT_OF_RANGE))
def test_an_out_of_range_item_is_acked_downloads_and_its_mission_start_is_refused(gcs: LockstepGcs, case: str):
    ref = _REF["mission_start"]
    gcs.run(1.0)
    assert upload_mission(gcs, [OUT_OF_RANGE[case]()]) == _REF["out_of_range_items"]["px4_mission_ack"]
    # every stored item downloads (clamped to what MISSION_ITEM_INT carries)
    t0 = gcs.now_us
    gcs.send(mav.MAVLink_mission_request_int_message(1, 1, 0, 0))
    gcs.run(0.2)
    got = gcs.messages("MISSION_ITEM_INT", "gcs", t0)
    assert len(got) == 1 and INT32_MIN <= got[0].msg.x <= INT32_MAX
    t0 = gcs.now_us
    gcs.command(mav.MAV_CMD_MISSION_START, 0, 0)
    gcs.run(1.0)
    assert gcs.acks(mav.MAV_CMD_MISSION_START, t0) == [DENIED]
    texts = gcs.texts(t0)
    assert ref["denied_no_valid_mission_text"] in texts and any(t.startswith("Mission item 0:") for t in texts)
    assert not gcs.armed and gcs.stack.cmdr.user_mode != MISSION
    t0 = gcs.now_us
    gcs.set_mode(4, 4)  # DO_SET_MODE AUTO.MISSION is refused as well
    gcs.run(0.5)
    assert gcs.acks(mav.MAV_CMD_DO_SET_MODE, t0)[-1] == TEMPORARILY_REJECTED


def test_an_unknown_frame_is_refused_at_upload_as_px4_does(gcs: LockstepGcs):
    gcs.run(1.0)
    assert upload_mission(gcs, [_item_int(473_977_000, 85_456_000, 5.0, frame=42)]) == \
        mav.MAV_MISSION_UNSUPPORTED_FRAME
