"""Parity of the C failsafe port (firmware_port/fs_backend.py) with companion/failsafe: the lateral estimator,
the emergency controller and the supervisor's switching logic on 10^4 random inputs each, and a replayed
closed-loop failsafe run (a positioning loss: emergency hover, crash landing) recorded from the Python cores.

Inputs are rounded to float32 before both sides see them, so the differences are the C port's float32
arithmetic only. Tolerances: 2e-5 absolute + 2e-5 relative on estimates and commands (float32 epsilon
1.2e-7 accumulated over up to 100 steps); mode, reason, row and propeller sets identical."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.failsafe import supervisor as S
from companion.failsafe.emergency_controller import emergency_command
from companion.failsafe.lateral_estimator import (
    LateralEstimate,
    LateralEstimator,
    OffboardUpdate,
    moment_accel_from_forces,
    rate_loop_accel,
)
from companion.failsafe.params import EmergencyParams, LateralEstimatorParams, SupervisorParams
from firmware_port import fs_backend as F

ATOL = 2e-5
RTOL = 2e-5
N_RANDOM = 10_000
_EST_FIELDS = ("roll_rad", "pitch_rad", "yaw_rad", "roll_rate_rad_s", "pitch_rate_rad_s", "velocity_x_m_s",
               "velocity_y_m_s", "height_m")


def f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _update(rng: np.random.Generator) -> OffboardUpdate:
    v = f32(rng.uniform(-3, 3, 6))
    return OffboardUpdate(v[0], v[1], v[2] * 0.3, v[3] * 0.3, v[4], abs(v[5]))


def _err(a: LateralEstimate, b: LateralEstimate) -> float:
    """Largest error beyond the tolerance (<= 0: within), and the step counters must agree."""
    assert a.steps_since_update == b.steps_since_update
    return max(abs(getattr(a, n) - getattr(b, n)) - ATOL - RTOL * abs(getattr(a, n)) for n in _EST_FIELDS)


@pytest.mark.parametrize(
    ("delay_steps", "replay", "drag_1_s"),
    [(21, "repropagate", 0.0), (21, "stored", 0.0), (7, "repropagate", 0.0), (0, "repropagate", 0.0),
     (21, "repropagate", 0.35), (21, "stored", 0.35)],  # with the rotor-drag term of (4.20)/(4.22) too
)
def test_lateral_estimator_matches_on_random_sequences(delay_steps: int, replay: str, drag_1_s: float) -> None:
    # 100 sequences of 25 steps (10^4 propagate steps over the four cases), an offboard update with a random
    # age (0..30, beyond the stored history too) every 5th step; compared after every call
    rng = np.random.default_rng(100 + delay_steps)
    params = LateralEstimatorParams(delay_steps=delay_steps, replay=replay, drag_1_s=drag_1_s)
    worst = -1.0
    for _ in range(100):
        bias = f32(rng.normal(0, 0.02, 3))
        py, c = LateralEstimator(params, bias), F.LateralEstimatorC(params, bias)
        u, rates = _update(rng), f32(rng.normal(0, 0.5, 2))
        py.reset(u, rates)
        c.reset(u, rates)
        for k in range(25):
            gyro, acc, coll = f32(rng.normal(0, 0.6, 3)), f32(rng.normal(0, 8, 2)), float(f32(rng.uniform(0, 20)))
            worst = max(worst, _err(py.propagate(gyro, acc, coll), c.propagate(gyro, acc, coll)))
            if k % 5 == 4:
                u, age = _update(rng), int(rng.integers(0, 31))
                worst = max(worst, _err(py.apply_update(u, age), c.apply_update(u, age)))
        u = _update(rng)
        worst = max(worst, _err(py.apply_update(u), c.apply_update(u)))  # the default age
    assert worst <= 0.0, f"largest error beyond {ATOL} + {RTOL}|x|: {worst}"


def test_lateral_estimator_state_layout_mirrors_the_python() -> None:
    rng = np.random.default_rng(7)
    params = LateralEstimatorParams(delay_steps=5)
    py, c = LateralEstimator(params), F.LateralEstimatorC(params)
    for _ in range(8):  # wraps the 5-row ring
        g, a, coll = f32(rng.normal(0, 0.5, 3)), f32(rng.normal(0, 3, 2)), float(f32(rng.uniform(5, 15)))
        py.propagate(g, a, coll)
        c.propagate(g, a, coll)
    s = c.state
    assert (s.hist_size, s.head, s.filled) == (py._hist.shape[0], py._head, py._filled) == (5, 3, 5)
    hist = np.array([[s.hist[i][j] for j in range(5)] for i in range(5)])
    np.testing.assert_allclose(hist, py._hist, atol=ATOL, rtol=RTOL)
    np.testing.assert_allclose(list(s.rate), py._rate, atol=ATOL, rtol=RTOL)
    np.testing.assert_allclose(list(s.angle), py._angle, atol=ATOL, rtol=RTOL)
    np.testing.assert_allclose(list(s.vel), py._vel, atol=ATOL, rtol=RTOL)


def test_model_accelerations_match() -> None:
    rng = np.random.default_rng(3)
    params = LateralEstimatorParams()
    for _ in range(200):
        f, cmd, est = f32(rng.uniform(0, 4, 4)), f32(rng.normal(0, 2, 2)), f32(rng.normal(0, 2, 2))
        np.testing.assert_allclose(F.moment_accel_from_forces(f, params), moment_accel_from_forces(f, params),
                                   atol=1e-3, rtol=RTOL)
        np.testing.assert_allclose(F.rate_loop_accel(cmd, est, 100.0), rate_loop_accel(cmd, est, 100.0),
                                   atol=ATOL * 100, rtol=RTOL)


def test_emergency_command_matches_on_random_estimates() -> None:
    # speeds to ±20 m/s (the 60° clip of (4.24) active), angles to ±1.5 rad (the 2g collective clamp and
    # the cos floor), both collectives, with and without tilt compensation of the descent
    rng = np.random.default_rng(11)
    params = (EmergencyParams(), EmergencyParams(tilt_compensate_descent=False, omega_n_rad_s=3.0, zeta=0.9))
    worst, clipped, clamped = -1.0, 0, 0
    for k in range(N_RANDOM):
        v = f32(rng.uniform(-1, 1, 5))
        est = LateralEstimate(v[0] * 1.5, v[1] * 1.5, 0.0, 0.0, 0.0, v[2] * 20, v[3] * 20, 1.0, 0)
        p, descend = params[k % 2], bool(v[4] > 0)
        a, b = emergency_command(est, p, descend=descend), F.emergency_command(est, p, descend=descend)
        xs = (*a.body_rate_rad_s, a.collective_m_s2, a.roll_des_rad, a.pitch_des_rad)
        ys = (*b.body_rate_rad_s, b.collective_m_s2, b.roll_des_rad, b.pitch_des_rad)
        worst = max(worst, max(abs(x - y) - ATOL - RTOL * abs(x) for x, y in zip(xs, ys, strict=True)))
        clipped += abs(a.pitch_des_rad) == p.angle_limit_rad
        clamped += a.collective_m_s2 == p.max_collective_m_s2
    assert worst <= 0.0, worst
    assert clipped > 500 and clamped > 500  # the limits were exercised


def test_rate_thrust_command_is_the_python_type() -> None:
    est = LateralEstimate(0.1, -0.2, 0.0, 0.0, 0.0, 1.0, -1.0, 1.0, 0)
    out = F.emergency_command(est, EmergencyParams())
    assert type(out) is type(emergency_command(est, EmergencyParams()))
    assert out.body_rate_rad_s[2] == 0.0


def _random_supervisor_case(rng: np.random.Generator, quantised: bool):
    modes, reasons = list(S.Mode), list(S.Reason)
    if quantised:  # times on a 1/64 s grid: exact in float32, so the thresholds are hit exactly too
        def t(lo: float, hi: float) -> float:
            return float(np.round(rng.uniform(lo, hi) * 64) / 64)
    else:
        def t(lo: float, hi: float) -> float:
            return float(f32(rng.uniform(lo, hi)))
    now = t(10, 20)
    props = [frozenset(), frozenset({0}), frozenset({1}), frozenset({0, 2}), frozenset({1, 3}), frozenset({0, 1}),
             frozenset({0, 1, 2}), frozenset({4})]
    deadline = math.inf if rng.random() < 0.3 else now + t(-1.0, 1.0)
    state = S.SupervisorState(
        mode=modes[int(rng.integers(len(modes)))],
        entered_s=now - t(0, 3),
        deadline_s=deadline,
        reason=None if rng.random() < 0.2 else reasons[int(rng.integers(len(reasons)))],
        failed_propellers=props[int(rng.integers(len(props)))] if rng.random() < 0.3 else frozenset(),
        descent_height_m=float(f32(rng.uniform(0, 3))),
        on_time_since_s=math.inf if rng.random() < 0.4 else now - t(0, 0.6),  # DEGRADED's hysteresis timer
    )
    inputs = S.SupervisorInputs(
        positioning_ok=bool(rng.random() < 0.6),
        last_ground_command_s=now - t(0, 1.0),
        last_update_s=now - t(0, 3.0),
        last_data_s=now - t(0, 1.0),
        roll_rad=float(f32(rng.uniform(-1.3, 1.3))),
        pitch_rad=float(f32(rng.uniform(-1.3, 1.3))),
        speed_m_s=t(0, 15),
        height_m=float(f32(rng.uniform(-0.5, 3.0))),
        failed_propellers=props[int(rng.integers(len(props)))] if rng.random() < 0.3 else frozenset(),
        airborne=bool(rng.random() < 0.85),
        armed=bool(rng.random() < 0.8),
        inputs_late=bool(rng.random() < 0.3),
    )
    return state, inputs, now


def _same_time(a: float, b: float) -> bool:
    return a == b or abs(a - b) <= 4e-6 * max(1.0, abs(a))


def _compare_step(py, c) -> None:
    (ps, pa), (cs, ca) = py, c
    assert (ps.mode, ps.reason, ps.failed_propellers) == (cs.mode, cs.reason, cs.failed_propellers)
    assert _same_time(ps.entered_s, cs.entered_s) and _same_time(ps.deadline_s, cs.deadline_s)
    assert _same_time(ps.on_time_since_s, cs.on_time_since_s)
    assert ps.descent_height_m == pytest.approx(cs.descent_height_m, abs=1e-6)
    assert (pa.mode, pa.controller, pa.motors_off, pa.failed_propellers) == (
        ca.mode, ca.controller, ca.motors_off, ca.failed_propellers)
    assert pa.descent_accel_m_s2 == ca.descent_accel_m_s2 and _same_time(pa.time_left_s, ca.time_left_s)
    assert [(e.from_mode, e.to_mode, e.reason, e.row) for e in pa.events] == [
        (e.from_mode, e.to_mode, e.reason, e.row) for e in ca.events]
    assert all(_same_time(x.time_s, y.time_s) for x, y in zip(pa.events, ca.events, strict=True))


def test_supervisor_switching_matches_on_random_inputs() -> None:
    rng = np.random.default_rng(2024)
    params = SupervisorParams()
    rows: set[int] = set()
    cascades = 0
    for k in range(N_RANDOM):
        state, inputs, now = _random_supervisor_case(rng, quantised=k % 2 == 0)
        py = S.step(state, inputs, now, params)
        _compare_step(py, F.step(state, inputs, now, params))
        rows |= {e.row for e in py[1].events}
        cascades += len(py[1].events) > 1
    assert rows == set(range(1, len(S.TRANSITIONS) + 1)) == set(range(1, 19))  # every row fired somewhere
    assert cascades > 100


@pytest.mark.parametrize(("stall_s", "modes"), [
    (0.5, [S.Mode.NORMAL, S.Mode.DEGRADED, S.Mode.NORMAL]),  # back on time: hands back after 0.3 s
    (3.5, [S.Mode.NORMAL, S.Mode.DEGRADED, S.Mode.CONTROLLED_LANDING, S.Mode.NORMAL]),  # late 3 s: lands
])
def test_supervisor_late_timeline_matches(stall_s: float, modes: list) -> None:
    # a companion stalled for stall_s in the air: every stream looks stale while it is behind (positioning
    # lost, no commands, no data), then it catches up; stepped at 128 Hz on both sides, compared every tick
    params = SupervisorParams()
    py = c = S.initial_state()
    seen, cut = [S.Mode.NORMAL], False
    for k in range(int((stall_s + 1.5) * 128)):
        now = 1.0 + k / 128  # exact in float32
        late = 1.5 <= now < 1.5 + stall_s
        fresh = 1.5 if late else now  # the streams' last samples stop at the stall
        inputs = S.SupervisorInputs(positioning_ok=not late, last_ground_command_s=fresh, last_update_s=fresh,
                                    last_data_s=fresh, height_m=1.5, inputs_late=late)
        a, b = S.step(py, inputs, now, params), F.step(c, inputs, now, params)
        _compare_step(a, b)
        (py, pa), (c, _) = a, b
        cut |= pa.motors_off
        if py.mode is not seen[-1]:
            seen.append(py.mode)
    assert seen == modes
    assert not cut  # never a motor cut in the air from late inputs


def test_supervisor_parameters_reach_the_c_table() -> None:
    # a different relaxed-hover set and gate: the C port reads them from the struct, not from constants
    params = SupervisorParams(relaxed_hover_cases=frozenset({frozenset({0, 1})}), gate_max_speed_m_s=3.0,
                              emergency_hover_s=0.5)
    st = S.initial_state()
    base = S.SupervisorInputs(True, 0.0, 0.0, 0.0, height_m=2.0)
    for inputs in (S.SupervisorInputs(True, 0.0, 0.0, 0.0, failed_propellers=frozenset({0, 1})),
                   S.SupervisorInputs(True, 0.0, 0.0, 0.0, failed_propellers=frozenset({0})),
                   S.SupervisorInputs(False, 0.0, 0.0, 0.0, speed_m_s=4.0),
                   S.SupervisorInputs(False, 0.0, 0.0, 0.0, speed_m_s=2.0, height_m=2.0), base):
        _compare_step(S.step(st, inputs, 0.25, params), F.step(st, inputs, 0.25, params))
    s1, _ = F.step(st, S.SupervisorInputs(False, 0.0, 0.0, 0.0, speed_m_s=2.0, height_m=2.0), 0.25, params)
    assert s1.mode is S.Mode.EMERGENCY_HOVER and s1.deadline_s == 0.75


# ------------------------------------------------------------------------------------------------------
# replayed closed-loop failsafe run
# ------------------------------------------------------------------------------------------------------
def _record_closed_loop(seed: int = 5, duration_s: float = 4.5):
    """Run the Python cores against a lateral plant ((4.16) with the rate loop (4.26), gyro noise and
    bias) through a positioning loss at 0.5 s: updates (age 21 ticks, 10 Hz) stop, the supervisor enters
    emergency hover (2 s), crash landing from 1.5 m (1.73 s), idle. Returns the per-tick inputs and the Python outputs."""
    rng = np.random.default_rng(seed)
    lp, ep, sp = LateralEstimatorParams(), EmergencyParams(), SupervisorParams()
    dt, g, kq = lp.dt_s, lp.gravity_m_s2, ep.k_q_1_s
    bias = np.array([0.01, -0.015, 0.004])
    est = LateralEstimator(lp, f32(bias + rng.normal(0, 0.002, 3)))
    ang, rate, vel = np.array([0.05, -0.08]), np.zeros(2), np.array([1.2, -0.7])
    hist_true: list[OffboardUpdate] = []
    state = S.initial_state()
    cmd = emergency_command(est.estimate, ep)
    ticks, out = [], []
    last_update_s = 0.0
    for k in range(int(duration_s / dt)):
        now = float(f32(k * dt))
        positioning = now < 0.5
        # plant (yawed frame): rate loop toward the command, (4.16) velocities; normal flight = hold level
        rate_cmd = np.array(cmd.body_rate_rad_s[:2]) if state.mode is not S.Mode.NORMAL else -4.0 * ang
        rate = rate + dt * kq * (rate_cmd - rate)
        c_true = g / (math.cos(ang[0]) * math.cos(ang[1]))
        vel = vel + dt * np.array([c_true * math.sin(ang[1]) * math.cos(ang[0]), -c_true * math.sin(ang[0])])
        ang = ang + dt * rate
        hist_true.append(OffboardUpdate(vel[0], vel[1], ang[1], ang[0], 0.0, 1.5))
        gyro = f32(np.array([rate[0], rate[1], 0.0]) + bias + rng.normal(0, 0.01, 3))
        model = f32(rate_loop_accel(rate_cmd, [est.estimate.roll_rate_rad_s, est.estimate.pitch_rate_rad_s], kq))
        coll = float(f32(cmd.collective_m_s2 if state.mode is not S.Mode.NORMAL else c_true))
        update = None
        if positioning and k % 80 == 79 and len(hist_true) > 21:
            u = hist_true[-22]
            update = OffboardUpdate(*(float(f32(getattr(u, n))) for n in (
                "velocity_x_m_s", "velocity_y_m_s", "pitch_rad", "roll_rad", "yaw_rad", "height_m")))
            last_update_s = now
        e = est.propagate(gyro, model, coll)
        if update is not None:
            e = est.apply_update(update, 21)
        inputs = S.SupervisorInputs(positioning, now, last_update_s, now, e.roll_rad, e.pitch_rad, e.speed_m_s,
                                    e.height_m)
        state, actions = S.step(state, inputs, now, sp)
        cmd = emergency_command(e, ep, descend=state.mode is S.Mode.CRASH_LANDING)
        ticks.append((now, gyro, model, coll, update, positioning, last_update_s))
        out.append((e, state, actions, cmd))
    return ticks, out


def test_replayed_closed_loop_failsafe_run_matches() -> None:
    ticks, ref = _record_closed_loop()
    lp, ep, sp = LateralEstimatorParams(), EmergencyParams(), SupervisorParams()
    est = F.LateralEstimatorC(lp, LateralEstimator(lp, f32(np.array([0.01, -0.015, 0.004]) + np.random.default_rng(5)
                                                              .normal(0, 0.002, 3))).bias_rad_s)
    state = S.initial_state()
    worst_est, worst_cmd = -1.0, -1.0
    modes_seen = []
    for (now, gyro, model, coll, update, positioning, last_update_s), (e_py, s_py, a_py, c_py) in zip(
            ticks, ref, strict=True):
        e = est.propagate(gyro, model, coll)
        if update is not None:
            e = est.apply_update(update, 21)
        worst_est = max(worst_est, _err(e_py, e))
        # the supervisor sees the C estimate (as on the flight controller), rounded like the Python one
        inputs = S.SupervisorInputs(positioning, now, last_update_s, now, e.roll_rad, e.pitch_rad, e.speed_m_s,
                                    e.height_m)
        state, actions = F.step(state, inputs, now, sp)
        assert (state.mode, actions.controller, [ev.row for ev in actions.events]) == (
            s_py.mode, a_py.controller, [ev.row for ev in a_py.events]), now
        cmd = F.emergency_command(e, ep, descend=state.mode is S.Mode.CRASH_LANDING)
        xs = (*c_py.body_rate_rad_s, c_py.collective_m_s2)
        ys = (*cmd.body_rate_rad_s, cmd.collective_m_s2)
        worst_cmd = max(worst_cmd, max(abs(x - y) - ATOL - RTOL * abs(x) for x, y in zip(xs, ys, strict=True)))
        if not modes_seen or modes_seen[-1] is not state.mode:
            modes_seen.append(state.mode)
    assert worst_est <= 0.0 and worst_cmd <= 0.0, (worst_est, worst_cmd)
    assert modes_seen == [S.Mode.NORMAL, S.Mode.EMERGENCY_HOVER, S.Mode.CRASH_LANDING, S.Mode.IDLE]
    # the emergency controller braked the lateral speed on the estimate (closed loop on the Python side)
    assert ref[-1][0].speed_m_s < 0.1 < ref[int(0.5 / lp.dt_s)][0].speed_m_s
