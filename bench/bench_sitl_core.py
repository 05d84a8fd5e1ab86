#!/usr/bin/env python3
"""Benchmark of the SITL vehicle core: simulated seconds per CPU-second, beside RotorPy and a baseline commit, and
the integration error.

    python bench/bench_sitl_core.py [--seconds 20] [--rotorpy-seconds 3] [--repeats 3] [--baseline cc840d0]

Measures, in the same run (speeds are simulated s per CPU-second of the process running the loop,
``time.process_time``, so that other load on the machine counts little; median of ``--repeats`` interleaved runs):
1. physics + sensors (1 kHz IMU, 1 kHz ESC, 200 Hz truth, 200 Hz UWB two-way ranging) of ``sitl.vehicle.SimVehicle``
   in lockstep, hovering, with the default Lie-group midpoint integrator (``step()`` by ``step()`` and through
   ``step_block(20)``) and with RK4;
2. the "before" figure: the same loop, same source, at the baseline commit (``--baseline``, default cc840d0, the
   last pure-Python vehicle core, before its compiled kernels; 47d2dd3 is the one before the plain-float work) in
   a temporary ``git worktree``, in a subprocess; ``--baseline ''`` skips it;
3. the same hover in RotorPy (pip ``rotorpy``, the ``bench`` extra): ``Multirotor.step`` at 1 kHz plus its
   ``Imu.measurement`` (RotorPy integrates each step with scipy's ``solve_ivp``, RK45);
4. the integration error of both of our integrators at 1 kHz on a reference manoeuvre (opposing-propeller relaxed
   hover spinning at 24.5 rad/s, perturbed, with motor command steps) against RK4 at 10 kHz.
"""

from __future__ import annotations

import argparse
import inspect
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sitl.airframes import load_airframe
from sitl.physics import Quadrotor, RigidBodyState
from sitl.scenario import load_scenario
from sitl.vehicle import SimVehicle

REPO = Path(__file__).resolve().parent.parent


def hover_vehicle(integrator: str) -> SimVehicle:
    sc = load_scenario("hover", {"physics": {"integrator": integrator}, "initial": {"position_m": [0, 0, 1.5]}})
    v = SimVehicle(sc)
    w = sc.vehicle.hover_omega_rad_s()
    st = v.quad.state
    v.quad.reset(RigidBodyState(st.position_m, st.velocity_m_s, st.quat_wxyz, st.omega_rad_s,
                                sc.vehicle.rotor_spin * w))
    v.set_rotor_commands([w] * 4)
    return v


def time_hover(seconds: float, integrator: str = "rk2", block: int = 0) -> float:
    """Simulated s per CPU-second of hovering ``seconds`` (``block`` > 0: through ``step_block(block)``)."""
    v = hover_vehicle(integrator)
    steps = round(seconds * 1000)
    t0 = time.process_time()
    if block:
        for _ in range(steps // block):
            v.step_block(block)
    else:
        for _ in range(steps):
            v.step()
    return seconds / (time.process_time() - t0)


def time_ours(seconds: float, integrator: str) -> float:
    return time_hover(seconds, integrator)


class Baseline:
    """A temporary ``git worktree`` of ``commit``; :meth:`time_hover` runs this file's hover loop (its source,
    which uses only API both commits have) there, in a subprocess."""

    def __init__(self, commit: str) -> None:
        self.commit = commit
        self._dir = tempfile.TemporaryDirectory(prefix="bench_sitl_core_base_")
        self.path = Path(self._dir.name) / "tree"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet", str(self.path), commit],
                       check=True, capture_output=True, text=True)
        self._script = "\n".join([
            "from __future__ import annotations", "import sys, time",
            "from sitl.physics import RigidBodyState", "from sitl.scenario import load_scenario",
            "from sitl.vehicle import SimVehicle", inspect.getsource(hover_vehicle), inspect.getsource(time_hover),
            "print(time_hover(float(sys.argv[1]), sys.argv[2]))",
        ])

    def time_hover(self, seconds: float, integrator: str = "rk2") -> float:
        env = dict(os.environ, PYTHONPATH=str(self.path))
        out = subprocess.run([sys.executable, "-c", self._script, str(seconds), integrator], cwd=self.path, env=env,
                             check=True, capture_output=True, text=True)
        return float(out.stdout.strip().splitlines()[-1])

    def close(self) -> None:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(self.path)],
                       check=False, capture_output=True)
        self._dir.cleanup()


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
    t0 = time.process_time()
    for _ in range(steps):
        state = vehicle.step(state, control, 0.001)
        acc = vehicle.statedot(state, control, 0.001)
        imu.measurement(state, acc, with_noise=True)
    return seconds / (time.process_time() - t0)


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
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per figure (median)")
    parser.add_argument("--baseline", default="cc840d0", help="commit of the 'before' figure ('' to skip)")
    args = parser.parse_args()
    if not (args.seconds > 0 and args.rotorpy_seconds > 0 and args.repeats >= 1):
        parser.error("--seconds and --rotorpy-seconds must be > 0 and --repeats >= 1")

    baseline = None
    if args.baseline:
        try:
            baseline = Baseline(args.baseline)
        except (subprocess.CalledProcessError, OSError) as exc:
            print(f"baseline {args.baseline}: no worktree ({exc}); no before figure")
    runs: dict[str, list[float]] = {"ours": [], "block": [], "rk4": [], "rotorpy": [], "before": []}
    try:
        for _ in range(args.repeats):  # interleaved: a change of machine load hits every figure alike
            runs["ours"].append(time_hover(args.seconds, "rk2"))
            runs["block"].append(time_hover(args.seconds, "rk2", block=20))
            runs["rk4"].append(time_hover(args.seconds, "rk4"))
            rp = time_rotorpy(args.rotorpy_seconds)
            if rp is not None:
                runs["rotorpy"].append(rp)
            if baseline is not None:
                runs["before"].append(baseline.time_hover(args.seconds, "rk2"))
    finally:
        if baseline is not None:
            baseline.close()
    med = {k: statistics.median(v) for k, v in runs.items() if v}
    ours = med["ours"]
    print(f"SITL vehicle core, hover, physics + sensors at 1 kHz, simulated s per CPU-second "
          f"(median of {args.repeats})")
    print(f"  ours (midpoint, default)  {ours:8.1f} x real time   (target >= 100 x)")
    print(f"  ours, step_block(20)      {med['block']:8.1f} x real time")
    print(f"  ours (RK4)                {med['rk4']:8.1f} x real time")
    if "before" in med:
        print(f"  before: {args.baseline:<17s} {med['before']:8.1f} x real time   "
              f"(speed-up {ours / med['before']:.2f} x)")
    if "rotorpy" not in med:
        print("  RotorPy                   not installed (pip install rotorpy, the bench extra)")
    else:
        print(f"  RotorPy (solve_ivp RK45)  {med['rotorpy']:8.2f} x real time")
        print(f"  ratio ours / RotorPy      {ours / med['rotorpy']:8.1f}   (target >= 20)")
    print("Integration error at 1 kHz after 2 s of the reference manoeuvre (vs RK4 at 10 kHz):")
    for integ, (dp, da, dw) in integration_errors().items():
        print(f"  {integ}: position {dp * 1e3:.2e} mm, attitude {math.degrees(da):.2e} deg, "
              f"body rate {dw:.2e} rad/s")


if __name__ == "__main__":
    main()
