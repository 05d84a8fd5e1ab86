#!/usr/bin/env python3
"""Benchmark of the SITL vehicle core: simulated seconds per wall second, beside RotorPy, and integration error.

    python bench/bench_sitl_core.py [--seconds 20] [--rotorpy-seconds 3]

Measures, on one core, in the same run:
1. physics + sensors (1 kHz IMU, 1 kHz ESC, 200 Hz truth, 200 Hz UWB two-way ranging) of ``sitl.vehicle.SimVehicle``
   in lockstep, hovering, with the default Lie-group midpoint integrator and with RK4;
2. the same hover in RotorPy (pip ``rotorpy``): ``Multirotor.step`` at 1 kHz plus its ``Imu.measurement``
   (RotorPy integrates each step with scipy's ``solve_ivp``, RK45);
3. the integration error of both of our integrators at 1 kHz on a reference manoeuvre (opposing-propeller relaxed
   hover spinning at 24.5 rad/s, perturbed, with motor command steps) against RK4 at 10 kHz.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from sitl.airframes import load_airframe
from sitl.physics import Quadrotor, RigidBodyState
from sitl.scenario import load_scenario
from sitl.vehicle import SimVehicle


def hover_vehicle(integrator: str) -> SimVehicle:
    sc = load_scenario("hover", {"physics": {"integrator": integrator}, "initial": {"position_m": [0, 0, 1.5]}})
    v = SimVehicle(sc)
    w = sc.vehicle.hover_omega_rad_s()
    st = v.quad.state
    v.quad.reset(RigidBodyState(st.position_m, st.velocity_m_s, st.quat_wxyz, st.omega_rad_s,
                                sc.vehicle.rotor_spin * w))
    v.set_rotor_commands([w] * 4)
    return v


def time_ours(seconds: float, integrator: str) -> float:
    v = hover_vehicle(integrator)
    steps = round(seconds * 1000)
    t0 = time.perf_counter()
    for _ in range(steps):
        v.step()
    return seconds / (time.perf_counter() - t0)


def time_rotorpy(seconds: float) -> float | None:
    try:
        from rotorpy.sensors.imu import Imu
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    state = {"x": np.array([0.0, 0.0, 1.5]), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    vehicle = Multirotor(quad_params, initial_state=state)
    imu = Imu(sampling_rate=1000)
    control = {"cmd_motor_speeds": np.full(4, hover)}
    steps = round(seconds * 1000)
    t0 = time.perf_counter()
    for _ in range(steps):
        state = vehicle.step(state, control, 0.001)
        acc = vehicle.statedot(state, control, 0.001)
        imu.measurement(state, acc, with_noise=True)
    return seconds / (time.perf_counter() - t0)


def reference_manoeuvre(integrator: str, dt_s: float, seconds: float = 2.0) -> RigidBodyState:
    af = load_airframe("p3")
    start = RigidBodyState(np.array([0.0, 0.0, 2.0]), np.zeros(3), np.array([1.0, 0, 0, 0]),
                           np.array([0.8, -0.5, 24.52]), np.array([-643.1, 0.0, -643.1, 0.0]))
    quad = Quadrotor(af, start, integrator=integrator)
    quad.remove_propeller(1)
    quad.remove_propeller(3)
    steps = round(seconds / dt_s)
    for k in range(steps):
        t = k * dt_s
        # command steps every 0.25 s: exercises the motor lag and the yaw coupling
        bump = 20.0 if int(t / 0.25) % 2 else -20.0
        quad.set_rotor_commands([643.1 + bump, 0.0, 643.1 - bump, 0.0])
        quad.step(dt_s)
    return quad.state


def integration_errors() -> dict[str, tuple[float, float, float]]:
    ref = reference_manoeuvre("rk4", 1e-4)
    out = {}
    for integ in ("rk2", "rk4"):
        s = reference_manoeuvre(integ, 1e-3)
        angle = 2 * math.acos(min(1.0, abs(float(s.quat_wxyz @ ref.quat_wxyz))))
        out[integ] = (float(np.linalg.norm(s.position_m - ref.position_m)), angle,
                      float(np.linalg.norm(s.omega_rad_s - ref.omega_rad_s)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds for our vehicle")
    parser.add_argument("--rotorpy-seconds", type=float, default=3.0, help="simulated seconds for RotorPy")
    args = parser.parse_args()

    ours = time_ours(args.seconds, "rk2")
    ours_rk4 = time_ours(args.seconds, "rk4")
    rotorpy = time_rotorpy(args.rotorpy_seconds)
    print("SITL vehicle core, hover, physics + sensors at 1 kHz, one core")
    print(f"  ours (midpoint, default)  {ours:8.1f} x real time   (target >= 30 x)")
    print(f"  ours (RK4)                {ours_rk4:8.1f} x real time")
    if rotorpy is None:
        print("  RotorPy                   not installed (pip install rotorpy)")
    else:
        print(f"  RotorPy (solve_ivp RK45)  {rotorpy:8.1f} x real time")
        print(f"  ratio ours / RotorPy      {ours / rotorpy:8.1f}")
    print("Integration error at 1 kHz after 2 s of the reference manoeuvre (vs RK4 at 10 kHz):")
    for integ, (dp, da, dw) in integration_errors().items():
        print(f"  {integ}: position {dp * 1e3:.2e} mm, attitude {math.degrees(da):.2e} deg, "
              f"body rate {dw:.2e} rad/s")


if __name__ == "__main__":
    main()
