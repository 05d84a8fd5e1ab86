"""SimVehicle's fast paths: step_block equals repeated step, plain-float attitude paths equal the ndarray ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.scenario import load_scenario
from sitl.sensors.navsensors import Magnetometer, MagParams
from sitl.vehicle import SimVehicle


def _flying(integrator: str = "rk2") -> SimVehicle:
    sc = load_scenario("hover", {"physics": {"integrator": integrator}, "uwb": {"orientation_bias_m": 0.1},
                                 "faults": [{"t_s": 0.3, "kind": "propeller_loss", "rotor": 2}]})
    v = SimVehicle(sc)
    v.set_rotor_commands([sc.vehicle.hover_omega_rad_s() * 1.05] * 4)
    return v


def _key(out):  # everything a step returns, as comparable values
    return (out.t_us, out.imu, out.esc, out.truth, out.ranges, [(e.kind, e.detail) for e in out.events], out.gps,
            out.mag_gauss, out.baro_alt_m)


@pytest.mark.parametrize("integrator", ["rk2", "rk4"])
def test_step_block_gives_exactly_the_outputs_of_repeated_step(integrator: str):
    a, b = _flying(integrator), _flying(integrator)
    ref = [_key(a.step()) for _ in range(600)]
    got = []
    for n in (1, 7, 0, 92, 500):
        block = b.step_block(n)
        assert len(block) == n
        got += [_key(o) for o in block]
    assert got == ref
    assert b.t_us == a.t_us == 600_000
    kinds = [e[0] for k in ref for e in k[5]]
    assert kinds == ["liftoff", "fault_on", "crash"]  # the run covered lift-off, a scheduled fault, a crash
    assert sum(len(k[4]) for k in ref) > 100  # and UWB ranges with the orientation bias
    assert np.array_equal(a.state.position_m, b.state.position_m)


@pytest.mark.parametrize("n", [-1, 2.5, True, "3"])
def test_step_block_rejects_a_bad_count(n):
    v = _flying()
    with pytest.raises(ValueError, match="step_block"):
        v.step_block(n)
    assert v.t_us == 0


def test_magnetometer_rows_and_ndarray_give_the_same_field():
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    ma, mb = Magnetometer(MagParams(), rng_a), Magnetometer(MagParams(), rng_b)
    v = _flying()
    for _ in range(300):
        v.step()
    rows = v.quad.rotation_rows()
    r = v.quad.state.rotation_matrix()
    assert np.allclose(np.array(rows), r, rtol=0, atol=1e-15)
    fa, fb = ma.sample(rows), mb.sample(r)
    assert fa == pytest.approx(fb, abs=1e-15)
    # the field magnitude is the configured 0.5 G within the 0.005 G noise
    assert math.sqrt(sum(c * c for c in fa)) == pytest.approx(0.5, abs=0.03)


def test_esc_takes_signed_or_magnitude_speeds_alike():
    from sitl.sensors import EscParams, EscTelemetry

    for params in (EscParams(), EscParams(speed_noise_rad_s=2.0), EscParams(speed_resolution_rad_s=0.0)):
        a = EscTelemetry(params, 4, np.random.default_rng(9))
        b = EscTelemetry(params, 4, np.random.default_rng(9))
        signed, mags = [-600.3, 600.3, -0.0, 12.7], [600.3, 600.3, 0.0, 12.7]
        sa, sb = a.sample(5, signed, [1.0] * 4, [600.0] * 4), b.sample(5, mags, [1.0] * 4, [600.0] * 4)
        assert sa == sb
        assert sa.omega_rad_s[2] == 0.0 and all(w >= 0.0 for w in sa.omega_rad_s)
        if params.speed_resolution_rad_s > 0 and params.speed_noise_rad_s == 0:
            rpm = [w / params.speed_resolution_rad_s for w in sa.omega_rad_s]
            assert rpm == pytest.approx([5732.0, 5732.0, 0.0, 121.0], abs=1e-6)  # whole rpm


_RUN_FLIGHT = """
import hashlib, math, sys
from sitl.scenario import load_scenario
from sitl.vehicle import SimVehicle
sc = load_scenario("hover", {"physics": {"integrator": sys.argv[1]},
                             "imu": {"gyro_bias_random_walk_rad_s_sqrt_s": 0.01, "gyro_scale_error": [0.01, 0, 0]},
                             "esc": {"speed_noise_rpm": 20.0},
                             "faults": [{"t_s": 0.25, "kind": "propeller_loss", "rotor": 2},
                                        {"t_s": 0.1, "kind": "imu_stuck", "duration_s": 0.02},
                                        {"t_s": 0.15, "kind": "wind", "velocity_m_s": [2.0, 1.0, 0.0]}]})
v = SimVehicle(sc)
w = sc.vehicle.hover_omega_rad_s()
h = hashlib.sha256()
for k in range(int(sys.argv[2])):
    if k % 4 == 0:
        v.set_rotor_commands([w * (1.08 + 0.01 * math.sin(k / 30)) * (1 + 0.003 * (j % 2)) for j in range(4)])
    o = v.step()
    h.update(repr((o.t_us, o.imu, o.esc, o.truth, o.ranges, [(e.kind, e.detail) for e in o.events])).encode())
print(h.hexdigest(), v.t_us, ",".join(e.kind for e in v.events))
"""


@pytest.mark.parametrize("integrator", ["rk2", "rk4"])
def test_the_compiled_kernels_give_the_floats_of_the_interpreted_ones(integrator: str):
    # the same flight (lift-off, a stuck IMU, wind, a lost propeller; bias walk and ESC noise) with the kernels
    # compiled and with NUMBA_DISABLE_JIT=1 (the plain-Python fallback): every output of every step is the same float
    import os
    import subprocess
    import sys

    from sitl import _kernels

    steps = "450"
    runs = {}
    for jit in ("compiled", "interpreted"):
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}
        if jit == "interpreted":
            env["NUMBA_DISABLE_JIT"] = "1"
        res = subprocess.run([sys.executable, "-c", _RUN_FLIGHT, integrator, steps], env=env, capture_output=True,
                             text=True, timeout=120, check=True)
        runs[jit] = res.stdout.split()
    assert runs["compiled"] == runs["interpreted"]
    # the flight covered lift-off, the faults on and off, the loss of the propeller
    assert runs["compiled"][1:] == ["450000", "liftoff,fault_on,fault_off,fault_on,fault_on"]
    assert _kernels.ensure_compiled().startswith("numba")


def test_step_block_equals_step_across_noise_block_refills():
    # 9 s of open-loop hover at 1.5 m: the IMU noise block (4096 rows) is refilled twice inside step_block's
    # compiled stretches, with the bias walk and ESC noise on; every output equals the step-by-step run's
    from sitl.physics import RigidBodyState

    def hovering() -> SimVehicle:
        sc = load_scenario("hover", {"initial": {"position_m": [0, 0, 1.5]},
                                     "imu": {"accel_bias_random_walk_m_s2_sqrt_s": 0.02},
                                     "esc": {"speed_noise_rpm": 10.0}})
        v = SimVehicle(sc)
        w = sc.vehicle.hover_omega_rad_s()
        st = v.quad.state
        v.quad.reset(RigidBodyState(st.position_m, st.velocity_m_s, st.quat_wxyz, st.omega_rad_s,
                                    sc.vehicle.rotor_spin * w))
        v.set_rotor_commands([w] * 4)
        return v

    a, b = hovering(), hovering()
    ref = [_key(a.step()) for _ in range(9000)]
    got = [_key(o) for _ in range(450) for o in b.step_block(20)]
    assert got == ref
    assert a.quad.contact is b.quad.contact is a.quad.contact.AIRBORNE  # the whole run in the compiled stretch
    assert sum(o[1] is not None for o in ref) == 9000 and sum(len(o[4]) for o in ref) > 1700
    assert a.imu.bias() == b.imu.bias() and a.imu.bias() != ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_setting_the_same_rotor_commands_every_step_changes_nothing_and_an_edited_list_is_taken():
    # the closed loop sets the commands every step (a new list every other step): an equal list is skipped (no
    # new command version, no refresh), a list edited in place and set again is a new command
    a, b = _flying(), _flying()
    w = a.scenario.vehicle.hover_omega_rad_s()
    cmd = [w * 1.05] * 4
    ref, got = [], []
    for k in range(400):
        if k % 2 == 0:
            cmd = [w * (1.05 + 0.02 * math.sin(k / 25)) * (1 + 0.01 * j) for j in range(4)]
            a.set_rotor_commands(list(cmd))  # only on change
        version = b.quad._cmd_version
        b.set_rotor_commands(list(cmd))  # every step, an equal copy on the odd steps
        assert (b.quad._cmd_version == version) == (k % 2 == 1)
        ref.append(_key(a.step()))
        got.append(_key(b.step()))
    assert got == ref
    assert a.quad._last_cmd == b.quad._last_cmd
    held = list(cmd)
    b.set_rotor_commands(held)
    held[1] = 0.5 * held[1]  # edited in place: the copy kept for the comparison still holds the old value
    b.set_rotor_commands(held)
    b.step()
    assert b.quad._last_cmd[1] == pytest.approx(0.5 * cmd[1])
    b.set_rotor_commands([float("nan")] * 4)  # unequal to itself: never skipped, counts as 0
    b.step()
    assert b.quad._last_cmd == [0.0] * 4
