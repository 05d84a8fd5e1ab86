"""The emulated PX4's velocity and mission kinematics against what PX4 v1.16.0 SITL with SIH shows.

Observed on PX4 v1.16.0 SITL with SIH (MAVSDK): offboard VelocityNed(1, 0, 0) for 4 s, then ``offboard.stop()``
(Hold) moves 2.90 m north; in offboard vx reaches 0.56 / 0.72 / 0.77 m/s at 0.8 / 1.8 / 2.8 s and falls to
0.1 m/s within 0.8 s of the stop. The first leg of a 15 m N / 15 m NE / 15 m E mission at 5 m peaks at about
3.8 m/s and the legs take about 8 s (reached 16.30 / 24.95 / 32.77 s). SIH's airframe is 1 kg with a linear drag
of 1 N s/m (SIH_MASS, SIH_KDV); the thesis vehicle flown here has no comparable translational drag, which is what
the remaining differences come from (docs/px4_emulation.md). The same figures on SIH's airframe (scenario
``sitl_sih``) are asserted in tests/sitl/test_px4_sih.py.
"""

from __future__ import annotations

import math

import pytest

from sitl.fc.motion import TakeoffClimb, WaypointMotion, max_speed_from_distance, max_speed_in_turn
from sitl.testing import LockstepGcs, upload_mission, waypoint

JERK, ACC, CRUISE = 4.0, 3.0, 5.0  # MPC_JERK_AUTO, MPC_ACC_HOR, MPC_XY_CRUISE (v1.16 defaults)


# ------------------------------------------------------------------------------------------------ pure core --
def test_max_speed_from_distance_is_the_jerk_limited_braking_speed():
    # v² + (4a²/j) v − 2ad = 0 with a = 3, j = 4, d = 15: v² + 9v − 90 = 0 → v = 6
    assert max_speed_from_distance(JERK, ACC, 15.0, 0.0) == pytest.approx(6.0)
    assert max_speed_from_distance(JERK, ACC, 0.0, 0.0) == pytest.approx(0.0)
    # PX4's form is conservative: at the waypoint it asks for less than the exit speed, v² + 9v − 4 = 0
    assert max_speed_from_distance(JERK, ACC, 0.0, 2.0) == pytest.approx(0.5 * (-9.0 + math.sqrt(97.0)))
    assert max_speed_from_distance(JERK, ACC, -1.0, 0.0) == 0.0  # past the end: stop
    # the 90° turn of the mission at NAV_ACC_RAD = 2 m with MPC_XY_TRAJ_P · MPC_ACC_HOR = 1.5 m/s²: √(1.5·2·1)
    assert max_speed_in_turn(math.pi / 2, 1.5, 2.0) == pytest.approx(math.sqrt(3.0))
    assert max_speed_in_turn(math.pi, 1.5, 2.0) == pytest.approx(0.0, abs=1e-3)  # reversing: stop
    assert max_speed_in_turn(0.0, 1.5, 2.0) > 1e3  # straight on: no limit from the turn


def test_the_waypoint_reference_respects_jerk_acceleration_and_cruise_and_ends_at_the_waypoint():
    m = WaypointMotion((0.0, 0.0, 5.0), (0.0, 15.0, 5.0), CRUISE, ACC, JERK, 0)
    dt_us, t, prev_a = 20_000, 0, 0.0
    vs, jerks = [], []
    while not m.done(t) and t < 30_000_000:
        t += dt_us
        pos, vel, acc = m.at(t)
        assert pos[0] == 0.0 and pos[2] == 5.0  # on the line
        vs.append(vel[1])
        jerks.append(abs(acc[1] - prev_a) / (dt_us * 1e-6))
        assert abs(acc[1]) <= ACC + 1e-9 and vel[1] >= 0.0 and vel[1] <= CRUISE + 0.05
        prev_a = acc[1]
    assert max(jerks) <= JERK + 1e-6
    assert m.done(t) and 14.9 <= m.at(t)[0][1] <= 15.0
    # the reference peaks just above the braking limit it meets (the trapezoid before reached MPC_XY_CRUISE)
    assert max(vs) == pytest.approx(5.0, abs=0.1)
    assert 8.0 < t / 1e6 < 10.5


def test_a_reversible_reference_brakes_from_its_own_state_and_settles_on_a_point_behind_it():
    """Hold's braking reference continued into LAND: moving at 1 m/s away from the point 1 m behind it, it brakes
    within the jerk and acceleration limits (from 1 m/s with zero acceleration: jerk-limited, ≤ 0.5 m), turns back and
    settles on the point without passing it."""
    m = WaypointMotion((0.0, 0.0, 0.0), (0.0, -1.0, 0.0), CRUISE, ACC, JERK, 0, v0_m_s=-1.0, done_m=0.005,
                       reversible=True)
    t, prev_a, y_max, y_min, jerk_max, acc_max = 0, 0.0, 0.0, 0.0, 0.0, 0.0
    while not m.done(t) and t < 20_000_000:
        t += 20_000
        pos, _, acc = m.at(t)
        y_max, y_min = max(y_max, pos[1]), min(y_min, pos[1])
        jerk_max, acc_max = max(jerk_max, abs(acc[1] - prev_a) / 0.02), max(acc_max, abs(acc[1]))
        prev_a = acc[1]
    assert 0.3 < y_max <= 0.5  # 0.47 m
    assert jerk_max <= JERK + 1e-6 and acc_max <= ACC
    assert m.done(t) and m.at(t)[0][1] == pytest.approx(-1.0, abs=0.006) and y_min >= -1.0 - 1e-3
    # not reversible (a mission leg): the same start clamps the speed along the line to >= 0
    assert WaypointMotion((0.0, 0.0, 0.0), (0.0, -1.0, 0.0), CRUISE, ACC, JERK, 0, v0_m_s=-1.0).v_m_s == 0.0


def test_the_takeoff_climb_is_px4s_spoolup_ramp_and_gentle_reference():
    """COM_SPOOLUP_TIME 1 s idle, then the MPC_TKO_RAMP_T 3 s ramp of the upward velocity limit from −g / MPC_Z_VEL_P_ACC
    (no thrust) to MPC_TKO_SPEED 1.5 m/s without vertical feed-forward, and a reference that starts 0.7 m/s
    downward and accelerates at MPC_TKO_SPEED / MPC_TKO_RAMP_T = 0.5 m/s²."""
    c = TakeoffClimb(5.0, 0, spoolup_s=1.0, speed_m_s=1.5, ramp_s=3.0, jerk_m_s3=JERK, z_vel_p_acc=4.0,
                     gravity_m_s2=9.81)
    assert c.at(990_000, 0.0) is None
    vz, az = c.at(1_000_000, 0.0)
    assert vz == pytest.approx(-9.81 / 4.0) and math.isnan(az)
    assert c.ramp_limit_m_s(2_500_000) == pytest.approx(-2.4525 + 0.5 * (1.5 + 2.4525))
    vz, az = c.at(3_000_000, 0.0)  # the ramp limits; the reference: −0.7 + 0.5 · 2 s less the jerk-limited start
    assert vz == pytest.approx(c.ramp_limit_m_s(3_000_000)) == pytest.approx(0.1825) and math.isnan(az)
    assert c.v_m_s == pytest.approx(0.27, abs=0.03)
    vz, az = c.at(5_000_000, 0.0)
    assert vz == pytest.approx(1.27, abs=0.03) and az == pytest.approx(0.5, abs=1e-6)  # the ramp is over
    assert c.at(9_000_000, 0.0)[0] == pytest.approx(1.5, abs=1e-3)  # capped at MPC_TKO_SPEED
    # near the altitude it slows with the same 0.5 m/s²: 0.25 m short, v² + 0.25 v = 0.25
    for t_us in range(9_000_000, 12_000_000, 10_000):
        vz, _ = c.at(t_us, 4.75)
    assert vz == pytest.approx(0.5 * (-0.25 + math.sqrt(0.0625 + 1.0)), abs=0.02)


def test_on_an_sih_like_airframe_the_reference_gives_px4s_first_leg_peak():
    """The generator under PX4's position/velocity gains (MPC_XY_P, MPC_XY_VEL_*_ACC) on a 1-D plant with SIH's
    linear drag (1 / s) and a 0.1 s thrust lag: the vehicle's peak is within 10 % of the observed 3.8 m/s; on a
    drag-free plant it is not (the thesis vehicle's case)."""

    def peak(drag_1_s: float) -> float:
        m = WaypointMotion((0.0, 0.0, 0.0), (0.0, 15.0, 0.0), CRUISE, ACC, JERK, 0, err_max_m=2.0)
        x = v = a = th = vi = u = 0.0
        best, t_us = 0.0, 0
        while t_us < 20_000_000:
            t_us += 2_000
            if t_us % 20_000 == 0:  # the 50 Hz position loop
                p, vr, ar = m.at(t_us, (0.0, x, 0.0))
                e = 0.95 * (p[1] - x) + vr[1] - v
                vi += 0.4 * e * 0.02
                u = ar[1] + 1.8 * e + vi - 0.2 * a
            th += (u - th) * 0.002 / 0.1
            a = th - drag_1_s * v
            v += a * 0.002
            x += v * 0.002
            best = max(best, v)
        assert x == pytest.approx(15.0, abs=0.15)
        return best

    assert peak(1.0) == pytest.approx(3.8, rel=0.10)
    assert peak(0.0) > 3.8 * 1.25


# --------------------------------------------------------------------------------------- lockstep flights --
def _mission_legs(jerk_limited: bool) -> tuple[list[float], list[float]]:
    """Fly the captured mission; per leg the peak horizontal speed and the time between MISSION_ITEM_REACHED."""
    gcs = LockstepGcs.for_scenario()
    gcs.stack.nav.jerk_limited_legs = jerk_limited
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    proj = gcs.stack.projection
    lat_n, _ = proj.reproject(15.0, 0.0)
    lat_ne, lon_ne = proj.reproject(15.0, 15.0)
    _, lon_e = proj.reproject(0.0, 15.0)
    items = [waypoint(0, lat_n, proj.lon0_deg, 5.0), waypoint(1, lat_ne, lon_ne, 5.0),
             waypoint(2, proj.lat0_deg, lon_e, 5.0)]
    assert upload_mission(gcs, items) == 0
    t0 = gcs.now_us
    gcs.arm()
    gcs.set_mode(4, 4)
    peaks = [0.0, 0.0, 0.0]
    while gcs.now_us - t0 < 60e6 and "Mission finished, loitering\t" not in gcs.texts(t0):
        gcs.run(0.05)
        v = gcs.truth()[1]
        k = min(gcs.stack.nav.mission.index, 2)
        peaks[k] = max(peaks[k], math.hypot(v[0], v[1]))
    reached = {}
    for r in gcs.messages("MISSION_ITEM_REACHED", "gcs", t0):
        reached.setdefault(r.msg.seq, r.t_us)
    assert sorted(reached) == [0, 1, 2]
    return peaks, [(reached[1] - reached[0]) / 1e6, (reached[2] - reached[1]) / 1e6]


def test_mission_legs_follow_px4s_jerk_limited_profile():
    peaks, legs = _mission_legs(True)
    # 5.98 s and 6.16 s since a waypoint counts as reached once the vehicle is within its acceptance radius, as on
    # PX4 (8.0 s and 9.6 s while the reference also had to creep onto it); PX4 v1.16 SIH 8.65 s and 7.82 s with
    # MAVSDK's 0.5 s hold and the SIH airframe's drag (tests/sitl/test_px4_sih.py); the acceleration-limited line
    # before took 4.7 s each
    assert legs[0] == pytest.approx(5.98, abs=0.5) and legs[1] == pytest.approx(6.16, abs=0.5)
    # first leg: 4.55 m/s here (5.06 with the line before); PX4 on SIH 3.8 m/s, lower by the airframe's drag
    assert 4.2 <= peaks[0] <= 4.8
    assert all(p <= CRUISE for p in peaks)


def test_the_acceleration_limited_line_stays_available_behind_the_switch():
    peaks, legs = _mission_legs(False)
    assert peaks[0] == pytest.approx(CRUISE, abs=0.15)  # the trapezoid reaches MPC_XY_CRUISE
    assert legs[0] < 6.0


def _offboard_north(brake_on_hold: bool) -> tuple[list[float], tuple, tuple, list]:
    """MAVSDK's sequence replayed in lockstep: the setpoint is set (first SET_POSITION_TARGET_LOCAL_NED), start
    sends DO_SET_MODE OFFBOARD in the same tick, 20 Hz stream for 4 s, stop switches to Hold and ends the stream.
    Returns north speeds in offboard, the start and stop positions and 6 s of (position, velocity) after stop."""
    gcs = LockstepGcs.for_scenario()
    gcs.stack.nav.brake_on_hold = brake_on_hold
    gcs.fly_to_hold()
    gcs.run(5.0)
    p0 = gcs.truth()[0]
    gcs.setpoint_velocity(1.0, 0.0, 0.0)
    gcs.set_mode(6)
    vn = []
    for i in range(80):
        if i:
            gcs.setpoint_velocity(1.0, 0.0, 0.0)
        gcs.run(0.05)
        vn.append(gcs.truth()[1][1])  # north = ENU y
        if i == 0:
            assert gcs.stack.cmdr.nav_mode == (6, 0)  # OFFBOARD within the first 50 ms, as PX4 (40 ms telemetry)
    stop = gcs.truth()[0]
    gcs.set_mode(4, 3)
    after = []
    for _ in range(120):
        gcs.run(0.05)
        after.append(gcs.truth()[:2])
    assert gcs.stack.cmdr.nav_mode == (4, 3)
    return vn, p0, stop, after


def test_mavsdk_offboard_north_then_hold_brakes_onto_px4s_braking_stop_point():
    vn, p0, stop, after = _offboard_north(True)
    # no translational drag: vx 0.7 / 0.95 / 0.97 at 0.8 / 1.8 / 2.8 s (PX4 SIH 0.56 / 0.72 / 0.77)
    assert vn[15] == pytest.approx(0.70, abs=0.08) and vn[35] == pytest.approx(0.95, abs=0.06)
    assert stop[1] - p0[1] == pytest.approx(3.31, abs=0.15)
    # Hold: the braking stop v (v / (2 MPC_ACC_HOR) + 0.6 s) ahead = 0.77 m at 1 m/s; no return to the stop point
    end = after[-1][0]
    assert end[1] - stop[1] == pytest.approx(0.77, abs=0.15)
    assert min(s[0][1] for s in after[20:]) > stop[1] + 0.6
    assert abs(end[0] - stop[0]) < 0.2
    # the whole manoeuvre: 4.18 m here, 2.90 m on PX4 v1.16 SIH (the airframe's drag; docs/px4_emulation.md)
    assert end[1] - p0[1] == pytest.approx(4.18, abs=0.2)
    assert max(math.hypot(s[1][0], s[1][1]) for s in after[40:]) < 0.15  # GPS-aided hover after 2 s (PX4: 0.8 s)


def test_hold_without_braking_holds_where_the_stop_came():
    _, p0, stop, after = _offboard_north(False)
    end = after[-1][0]
    assert math.dist(stop, end) < 0.15 and end[1] - p0[1] == pytest.approx(3.34, abs=0.2)
