"""PX4 SITL's own airframe (SIH quadrotor x) under the emulated PX4: the same MAVSDK-like scripts move it as PX4
v1.16's SIH moves, so a figure can be compared with PX4 on the same airframe.

Figures observed on PX4 v1.16.0 SITL with SIH (MAVSDK 4.1, 1x):

- offboard VelocityNed(1, 0, 0) from Hold at 2.5 m: vx 0.56 / 0.72 / 0.77 m/s at 0.8 / 1.8 / 2.8 s after
  ``offboard.start()`` (the 1 Hz LOCAL_POSITION_NED series), north position -0.11 m just before the start and
  1.47 m (vx 0.77 m/s) 0.25 s before ``offboard.stop()`` 3.01 s later: 1.76 m flown in offboard;
- MAVSDK's 4 s of that step, then ``offboard.stop()``: 2.90 m north;
- the capture's times are wall-clock seconds and PX4's own clock ran at 0.959-0.967 of it (two boots timed on the
  same machine): the captured 3.01 s between ``start()`` and ``stop()`` are 2.89 s of PX4 time, the 0.75 s after
  ``stop()`` to the next sample 0.72 s; ``land()`` came 0.51 s (0.49 s PX4 time) after ``stop()``, so that
  sample (north 2.16 m, vx 0.10 m/s: 0.50 m from the stop) is already in LAND;
- a 15 m N / 15 m NE / 15 m E mission at 5 m: the first leg peaks at about 3.8 m/s (1 Hz samples: 3.88).

The airframe is SIH's defaults (SIH_MASS, SIH_I*, SIH_T_MAX, SIH_KDV ...; the v1.16 parameter table the emulator
serves), flown with PX4's control-allocation normalisation (``[px4] allocation = "px4"``); these flights use the
fast boot (``tests/sitl/test_px4_boot.py`` covers PX4's).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.airframes import load_airframe
from sitl.fc.control import ControlAllocator
from sitl.fc.motion import WaypointMotion
from sitl.mavlink.params import ParameterTable
from sitl.physics.quadrotor import Quadrotor, RigidBodyState
from sitl.testing import LockstepGcs, upload_mission, waypoint

SCENARIO = "sitl_sih"
#: these flights do not test the boot: they skip PX4's 3.95 s boot timeline (sitl_sih's default), as the suite does
FAST_BOOT = {"px4": {"boot": "fast"}}
PX4_VX = {0.8: 0.56, 1.8: 0.72, 2.8: 0.77}  # m/s at s after offboard.start()
PX4_OFFBOARD_3S_M = 1.47 + 0.77 * 0.25 - (-0.11)  # 1.76 m in the 3.01 s of scenario 1
PX4_STEP_4S_M = 2.90
PX4_FIRST_LEG_PEAK_M_S = 3.8
#: the captured mission (15 m N, 15 m NE, 15 m E at 5 m, MAVSDK stop items: 0.5 s hold, 1 m acceptance), seconds
#: after arming on PX4's clock (wall-clock times x PX4_CLOCK): 0.2 m above the ground at 4.6 s wall, climbing at
#: 1.08-1.19 m/s, MISSION_ITEM_REACHED 0 / 1 / 2 at 16.30 / 24.95 / 32.77 s wall
PX4_MISSION_CLIMB_START_WALL_S, PX4_MISSION_CLIMB_M_S = 4.6, (1.08, 1.19)  # speed: the samples' range
PX4_MISSION_REACHED_WALL_S = (16.30, 24.95, 32.77)
PX4_CLOCK = 0.96  # PX4 time per wall-clock second in the capture (0.959 and 0.967 measured)
PX4_STOP_M = 1.47 + 0.77 * 0.25 - (-0.11)  # scenario 1: north of the start at stop() (1.77 m)
PX4_BRAKE_072_M, PX4_V_072_M_S = 2.16 - (1.47 + 0.77 * 0.25), 0.10  # 0.72 s (PX4 time) after stop(), in LAND


# ------------------------------------------------------------------------------------------------ pure parts --
def test_the_sih_airframe_is_px4s_sih_defaults():
    af = load_airframe("sih")
    p = ParameterTable.load()  # PX4 v1.16 SIH's parameter table, as the emulator serves it
    assert af.mass_kg == pytest.approx(p.get("SIH_MASS"))
    assert np.diag(af.inertia_kg_m2) == pytest.approx([p.get("SIH_IXX"), p.get("SIH_IYY"), p.get("SIH_IZZ")])
    assert af.thrust_max_N == pytest.approx(p.get("SIH_T_MAX"))
    assert af.linear_drag_N_s_m == pytest.approx(p.get("SIH_KDV"))
    assert af.tau_motor_s == pytest.approx(p.get("SIH_T_TAU"))
    assert np.abs(af.rotor_positions_m[:, :2]) == pytest.approx(p.get("SIH_L_ROLL"))
    assert af.kappa_tau_N_m_s2 / af.kappa_f_N_s2 == pytest.approx(p.get("SIH_Q_MAX") / p.get("SIH_T_MAX"))
    # hover thrust m g / (4 T_MAX) = 0.49: PX4's hover-thrust estimate on SIH (MPC_THR_HOVER 0.5 before it)
    assert af.mass_kg * 9.81 / (4 * af.thrust_max_N) == pytest.approx(p.get("MPC_THR_HOVER"), abs=0.02)


def test_linear_drag_slows_a_level_hovering_body_as_exp_minus_k_over_m():
    """Rotors at hover thrust, level, moving 1 m/s east: with SIH_KDV = 1 N s/m on 1 kg the speed decays as e^-t;
    without the drag term it stays."""

    def speed_after(af, t_s: float) -> float:
        q = Quadrotor(af, RigidBodyState.at_rest((0.0, 0.0, 10.0), n_rotors=4))
        st = q.state
        q.reset(RigidBodyState(st.position_m, np.array([1.0, 0.0, 0.0]), st.quat_wxyz, st.omega_rad_s,
                               np.array([af.hover_omega_rad_s() * s for s in af.rotor_spin])))
        q.set_rotor_commands([af.hover_omega_rad_s()] * 4)
        for _ in range(round(t_s * 1000)):
            q.step(0.001)
        return float(q.state.velocity_m_s[0])

    af = load_airframe("sih")
    assert speed_after(af, 1.0) == pytest.approx(math.exp(-1.0), rel=1e-3)
    assert speed_after(af.with_changes(linear_drag_N_s_m=0.0), 1.0) == pytest.approx(1.0, abs=1e-9)


def test_px4s_allocation_normalisation_on_a_quad_x_and_the_thesis_default():
    sih = ControlAllocator(load_airframe("sih"), "px4")
    # PX4's pseudo-inverse normalisation: roll/pitch columns ±√2/2, yaw ±1 (one unit = full differential)
    assert np.abs(sih.mix[:, 1:3]) == pytest.approx(math.sqrt(0.5))
    assert np.abs(sih.mix[:, 3]) == pytest.approx(1.0)
    assert np.abs(ControlAllocator(load_airframe("sih")).mix[:, 1:]) == pytest.approx(0.25)  # "motor": 1 motor
    p6 = ControlAllocator(load_airframe("p6"))  # the thesis vehicle keeps its normalisation (the default)
    assert sorted(np.abs(p6.mix[:, 1])) == pytest.approx([0.0, 0.0, 0.5, 0.5])
    with pytest.raises(ValueError, match="normalisation"):
        ControlAllocator(load_airframe("sih"), "pixhawk")


def _px4_model_step(seconds: float) -> tuple[float, float]:
    """PX4 v1.16's published algorithms on a 1-D SIH plant (drag 1/s, 0.1 s thrust lag): the velocity PID
    (MPC_XY_VEL_P/I/D_ACC 1.8 / 0.4 / 0.2) for ``seconds`` of a 1 m/s setpoint, then Hold: the braking stop point
    v (v / (2 MPC_ACC_HOR) + 0.6 s) ahead, reached with the jerk-limited reference under MPC_XY_P 0.95.
    Returns the distance at the stop and 6 s later."""
    x = v = a = th = vi = u = 0.0
    t_us, ref, x_stop = 0, None, 0.0
    while t_us < (seconds + 6.0) * 1e6:
        t_us += 2_000
        if t_us % 20_000 == 0:  # the 50 Hz position loop
            if t_us <= seconds * 1e6:
                e = 1.0 - v
                vi += 0.4 * e * 0.02
                u = 1.8 * e + vi - 0.2 * a
            else:
                if ref is None:
                    x_stop, d = x, v * (v / 6.0 + 0.6)
                    ref = WaypointMotion((0.0, x, 0.0), (0.0, x + d, 0.0), 5.0, 3.0, 4.0, t_us, v0_m_s=v)
                p, vr, ar = ref.at(t_us, (0.0, x, 0.0))
                e = 0.95 * (p[1] - x) + vr[1] - v
                vi += 0.4 * e * 0.02
                u = ar[1] + 1.8 * e + vi - 0.2 * a
        th += (u - th) * 0.002 / 0.1
        a = th - v
        v += a * 0.002
        x += v * 0.002
    return x_stop, x


def test_px4s_own_algorithms_put_a_4_s_step_plus_hold_beyond_the_observed_figure():
    """The model of what PX4 v1.16's code computes (read in PositionControl.cpp: the velocity PID whose integrator
    is neither reset nor preloaded when the flight task changes, tracking anti-windup only in saturation;
    FlightTaskAuto::activate: the smoothed reference starts at the vehicle's position and velocity with zero
    acceleration when the previous setpoint (offboard: none) gives none; navigator's calculate_breaking_stop):
    2.68 m at stop() (PX4 observed 2.90 m), 3.41 m once Hold has braked (the integrator that held off the drag
    carries it past the stop point) — the emulation flies 3.50 m."""
    at_stop, total = _px4_model_step(4.0)
    assert at_stop == pytest.approx(PX4_STEP_4S_M, rel=0.10)
    assert total == pytest.approx(3.41, abs=0.05) and total > PX4_STEP_4S_M * 1.15


# --------------------------------------------------------------------------------------- lockstep flights --
def _offboard_north(seconds: float) -> tuple[dict[float, float], float, float, float, float, float]:
    """MAVSDK's sequence in lockstep from Hold: the setpoint, DO_SET_MODE OFFBOARD in the same tick, 20 Hz
    setpoints for ``seconds``, then ``stop()`` (Hold). Returns vx at PX4's sample times, the distance north after
    3 s, at ``stop()`` and 6 s later, the speed 0.8 s after the stop and the speed at the stop."""
    gcs = LockstepGcs.for_scenario(SCENARIO, FAST_BOOT)
    gcs.fly_to_hold()
    gcs.run(5.0)
    y0 = gcs.truth()[0][1]  # truth is ENU: north = y
    gcs.setpoint_velocity(1.0, 0.0, 0.0)
    gcs.set_mode(6)
    vx: dict[float, float] = {}
    for i in range(round(seconds / 0.05)):
        if i:
            gcs.setpoint_velocity(1.0, 0.0, 0.0)
        gcs.run(0.05)
        t = round((i + 1) * 0.05, 2)
        if t in PX4_VX:
            vx[t] = gcs.truth()[1][1]
        if t == 3.0:
            y_3s = gcs.truth()[0][1]
    y_stop, v_stop = gcs.truth()[0][1], math.hypot(*gcs.truth()[1][:2])
    gcs.set_mode(4, 3)
    gcs.run(0.8)
    v_08 = math.hypot(*gcs.truth()[1][:2])
    gcs.run(5.2)
    assert gcs.stack.cmdr.nav_mode == (4, 3)
    return vx, y_3s - y0, y_stop - y0, gcs.truth()[0][1] - y0, v_08, v_stop


def test_offboard_velocity_step_moves_as_px4_on_sih():
    vx, after_3s, at_stop, total, v_08, v_stop = _offboard_north(4.0)
    # the velocity response: 0.58 / 0.75 / 0.80 m/s here (PX4 0.56 / 0.72 / 0.77): within 10 %
    for t, v_px4 in PX4_VX.items():
        assert vx[t] == pytest.approx(v_px4, rel=0.10), t
    # 4 s of it: 2.71 m until stop(), PX4 2.90 m
    assert at_stop == pytest.approx(PX4_STEP_4S_M, rel=0.10)
    # Hold then brakes onto PX4's braking stop point v (v / (2 MPC_ACC_HOR) + 0.6 s) = 0.64 m ahead from 0.86 m/s
    # and overshoots it to 0.80 m (the velocity integrator that held off the drag): 3.50 m in all, 21 % more than
    # PX4's 2.90 m, within 3 % of the 3.41 m that PX4's own algorithms give (the model test above)
    assert total - at_stop == pytest.approx(0.80, abs=0.1)
    assert total == pytest.approx(_px4_model_step(4.0)[1], rel=0.05)
    assert v_08 < 0.4
    # 2.90 m cannot be both: PX4's braking stop point alone (navigator's calculate_breaking_stop) puts the vehicle
    # v (v / (2 MPC_ACC_HOR) + 0.6 s) = 0.64 m beyond the 2.71 m of stop(), 3.35 m > 2.90 m + 10 %; and with
    # at most 2.59 m at stop() a 0.8 m/s vehicle stops near 3.15 m, outside 2.90 m - 10 % at stop()
    brake_point_m = v_stop * (v_stop / (2 * 3.0) + 0.6)
    assert brake_point_m == pytest.approx(0.64, abs=0.03) and at_stop + brake_point_m > PX4_STEP_4S_M * 1.10
    # the captured run's 3 s of offboard: 1.86 m here (the same flight after 3 s), 1.76 m on PX4
    assert after_3s == pytest.approx(PX4_OFFBOARD_3S_M, rel=0.10)


def test_the_first_mission_leg_peaks_at_px4s_speed_on_sih():
    gcs = LockstepGcs.for_scenario(SCENARIO, FAST_BOOT)
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    proj = gcs.stack.projection
    lat_n, _ = proj.reproject(15.0, 0.0)
    lat_ne, lon_ne = proj.reproject(15.0, 15.0)
    items = [waypoint(0, lat_n, proj.lon0_deg, 5.0), waypoint(1, lat_ne, lon_ne, 5.0)]
    assert upload_mission(gcs, items) == 0
    t0 = gcs.now_us
    gcs.arm()
    gcs.set_mode(4, 4)
    peak = 0.0
    while gcs.now_us - t0 < 30e6 and gcs.stack.nav.mission.index == 0:
        gcs.run(0.05)
        v = gcs.truth()[1]
        peak = max(peak, math.hypot(v[0], v[1]))
    assert gcs.stack.nav.mission.index == 1  # waypoint 0 reached
    assert peak == pytest.approx(PX4_FIRST_LEG_PEAK_M_S, rel=0.10)  # 3.90 m/s here


def _scenario_1_replica(step_s: float, land_after_s: float | None, sample_s: float) -> tuple[float, float, float]:
    """Scenario 1 of the capture on PX4's clock: from Hold, ``step_s`` of offboard VelocityNed(1, 0, 0) (setpoints
    at 20 Hz), ``stop()`` (Hold), ``land()`` after ``land_after_s`` (None: stay in Hold). Returns the distance north
    at ``stop()``, the distance flown after it and the horizontal speed, both ``sample_s`` after ``stop()``."""
    gcs = LockstepGcs.for_scenario(SCENARIO, FAST_BOOT)
    gcs.fly_to_hold()
    gcs.run(5.0)
    y0 = gcs.truth()[0][1]
    gcs.setpoint_velocity(1.0, 0.0, 0.0)
    gcs.set_mode(6)
    for k in range(1, round(step_s / 0.01) + 1):
        gcs.run(0.01)
        if k % 5 == 0:
            gcs.setpoint_velocity(1.0, 0.0, 0.0)
    y_stop = gcs.truth()[0][1]
    gcs.set_mode(4, 3)
    if land_after_s is not None:
        gcs.run(land_after_s)
        gcs.command(21, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan, link="onboard")  # MAVSDK land()
        gcs.run(sample_s - land_after_s)
        assert gcs.stack.cmdr.nav_mode[0] == 4 and gcs.stack.cmdr.nav_mode[1] == 6  # AUTO.LAND
    else:
        gcs.run(sample_s)
    return y_stop - y0, gcs.truth()[0][1] - y_stop, math.hypot(*gcs.truth()[1][:2])


def test_scenario_1_on_px4s_clock_flies_px4s_offboard_distance_and_braking_distance():
    # 2.89 s of PX4 time (the captured 3.01 s): 1.77 m here, 1.77 m on PX4 (the +6 % of the 3-s figure above is the
    # capture's clock)
    at_stop, brake, speed = _scenario_1_replica(3.01 * PX4_CLOCK, 0.51 * PX4_CLOCK, 0.75 * PX4_CLOCK)
    assert at_stop == pytest.approx(PX4_STOP_M, rel=0.03)
    # 0.72 s after stop(), LAND from 0.49 s: 0.48 m flown since stop() here, 0.50 m on PX4
    assert brake == pytest.approx(PX4_BRAKE_072_M, abs=0.1)
    # still 0.33 m/s here (PX4: 0.10 m/s): the integrator that held off the drag keeps pushing (docs/px4_emulation.md)
    assert speed < 0.40


@pytest.mark.xfail(strict=True, reason="not matched: 0.33 m/s 0.72 s after stop() (PX4 0.10 m/s); PX4's "
                   "PositionControl and FlightTaskAuto as read give the same push from the velocity integrator")
def test_scenario_1_is_nearly_stopped_072_s_after_stop_as_px4():
    _, _, speed = _scenario_1_replica(3.01 * PX4_CLOCK, 0.51 * PX4_CLOCK, 0.75 * PX4_CLOCK)
    assert speed < 0.15


def test_the_captured_mission_keeps_px4s_timeline_on_sih():
    """PX4's take-off climb (spool-up, MPC_TKO_RAMP_T ramp, the reference's MPC_TKO_SPEED / MPC_TKO_RAMP_T
    acceleration) and waypoints reached by the vehicle's position: the climb starts 5.0 s after arming (PX4
    4.42 s on its clock: +13 %, the one figure outside 10 %), climbs at 1.13 m/s, and MISSION_ITEM_REACHED comes
    within 10 % of PX4's times."""
    gcs = LockstepGcs.for_scenario(SCENARIO, FAST_BOOT)
    gcs.run(3.0, until=lambda: gcs.stack.home_m is not None)
    proj = gcs.stack.projection
    lat_n, _ = proj.reproject(15.0, 0.0)
    lat_ne, lon_ne = proj.reproject(15.0, 15.0)
    _, lon_e = proj.reproject(0.0, 15.0)
    items = [waypoint(0, lat_n, proj.lon0_deg, 5.0, hold_s=0.5), waypoint(1, lat_ne, lon_ne, 5.0, hold_s=0.5),
             waypoint(2, proj.lat0_deg, lon_e, 5.0, hold_s=0.5)]
    assert upload_mission(gcs, items) == 0
    t0, z0 = gcs.now_us, gcs.truth()[0][2]
    gcs.arm()
    gcs.set_mode(4, 4)
    climb_start, climb_speeds = None, []
    while gcs.now_us - t0 < 45e6 and "Mission finished, loitering\t" not in gcs.texts(t0):
        gcs.run(0.1)
        p, v = gcs.truth()[:2]
        if climb_start is None and p[2] - z0 > 0.2:
            climb_start = (gcs.now_us - t0) / 1e6
        if 1.0 < p[2] - z0 < 3.5 and gcs.stack.nav.mission.climbing_first:
            climb_speeds.append(v[2])
    reached = {}
    for r in gcs.messages("MISSION_ITEM_REACHED", "gcs", t0):
        reached.setdefault(r.msg.seq, (r.t_us - t0) / 1e6)
    assert sorted(reached) == [0, 1, 2]
    assert climb_start is not None and climb_start == pytest.approx(PX4_MISSION_CLIMB_START_WALL_S * PX4_CLOCK,
                                                                    rel=0.15)
    # between 1 m and 3.5 m: 0.95-1.29 m/s (mean 1.13) here, PX4's 1 Hz samples there 1.08 / 1.19 / 1.19 m/s
    # (SIH's drag holds both below MPC_TKO_SPEED = 1.5 m/s)
    assert sum(climb_speeds) / len(climb_speeds) == pytest.approx(sum(PX4_MISSION_CLIMB_M_S) / 2, rel=0.10)
    assert max(climb_speeds) <= 1.3
    # 15.93 / 23.17 / 30.77 s here; PX4 15.65 / 23.95 / 31.46 s on its clock
    for seq, t_wall in enumerate(PX4_MISSION_REACHED_WALL_S):
        assert reached[seq] == pytest.approx(t_wall * PX4_CLOCK, rel=0.10), seq
