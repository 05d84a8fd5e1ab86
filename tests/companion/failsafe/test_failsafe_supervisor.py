"""Switching logic ([P4] §4.3): every boundary on both sides, recovery, data-channel loss, gate only on entry,
the propeller-loss branch, and one test per row of the transition table."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from companion.failsafe.params import SupervisorParams
from companion.failsafe.supervisor import (
    TRANSITIONS,
    Controller,
    Mode,
    Reason,
    SupervisorInputs,
    SupervisorState,
    initial_state,
    step,
)

P = SupervisorParams()
T0 = 100.0  # the instant the trigger happens


def healthy(now: float, **kw: object) -> SupervisorInputs:
    """Inputs of a vehicle in good shape at ``now``: everything fresh, level, slow, 2 m high."""
    base = SupervisorInputs(
        positioning_ok=True,
        last_ground_command_s=now,
        last_update_s=now,
        last_data_s=now,
        roll_rad=0.0,
        pitch_rad=0.0,
        speed_m_s=0.0,
        height_m=2.0,
    )
    return replace(base, **kw)


def lost_commands(now: float, **kw: object) -> SupervisorInputs:
    """The ground stream has timed out at T0 (last command 0.501 s before); the last update is at T0."""
    return healthy(now, last_ground_command_s=T0 - P.command_timeout_s - 1e-3, last_update_s=T0, **kw)


def run(times: list[float], inputs_at, state: SupervisorState | None = None):  # noqa: ANN001, ANN201
    state = state or initial_state(0.0)
    events = []
    for t in times:
        state, act = step(state, inputs_at(t), t, P)
        events += act.events
    return state, act, events


# -- §6.5 item 1: command loss -> emergency hover -> crash landing -> idle
# -------------------------------------------


def test_command_loss_runs_hover_for_2_s_then_crash_lands_for_sqrt_2h_then_idles() -> None:
    # Arrange: commands stop; the timeout has expired at T0.
    s, a = step(initial_state(), healthy(T0 - 1.0), T0 - 1.0, P)
    assert a.mode is Mode.NORMAL
    # Act / Assert: the trigger
    s, a = step(s, lost_commands(T0), T0, P)
    assert a.mode is Mode.EMERGENCY_HOVER and a.controller is Controller.EMERGENCY_HOVER
    assert a.events[0].reason is Reason.COMMAND_STREAM_LOST
    # 2 s of emergency hover: 1.99 s still hovering, 2.01 s crash landing at g - 1 m/s^2
    s1, a1 = step(s, lost_commands(T0 + 1.99), T0 + 1.99, P)
    assert a1.mode is Mode.EMERGENCY_HOVER and a1.descent_accel_m_s2 == 0.0
    s2, a2 = step(s1, lost_commands(T0 + 2.01), T0 + 2.01, P)
    assert a2.mode is Mode.CRASH_LANDING and a2.controller is Controller.EMERGENCY_DESCENT
    assert a2.descent_accel_m_s2 == pytest.approx(1.0)  # c = g - 1 m/s^2 ([P4] §4.3)
    assert s2.entered_s == pytest.approx(T0 + 2.0)  # entered at the deadline, not at the tick
    # h = 2 m -> sqrt(2 h / 1 m/s^2) = 2 s of descent
    assert s2.deadline_s - s2.entered_s == pytest.approx(2.0)
    s3, a3 = step(s2, lost_commands(T0 + 3.99), T0 + 3.99, P)
    assert a3.mode is Mode.CRASH_LANDING and not a3.motors_off
    s4, a4 = step(s3, lost_commands(T0 + 4.01), T0 + 4.01, P)
    assert a4.mode is Mode.IDLE and a4.motors_off and a4.events[0].reason is Reason.DESCENT_COMPLETE


@pytest.mark.parametrize("height_m, descent_s", [(0.5, 1.0), (2.0, 2.0), (4.5, 3.0), (0.0, 0.0)])
def test_crash_landing_lasts_sqrt_2h_over_1_m_s2_from_the_last_height(
    height_m: float, descent_s: float
) -> None:
    s, _ = step(initial_state(), lost_commands(T0, height_m=height_m), T0, P)
    s, a = step(s, lost_commands(T0 + 2.0, height_m=height_m), T0 + 2.0, P)
    if descent_s == 0.0:
        assert a.mode is Mode.IDLE
    else:
        assert a.mode is Mode.CRASH_LANDING
        assert s.deadline_s - s.entered_s == pytest.approx(descent_s)
        assert s.descent_height_m == height_m


def test_a_late_tick_cascades_through_all_timed_states_with_deadline_timestamps() -> None:
    s, _ = step(initial_state(), lost_commands(T0), T0, P)
    s, a = step(s, lost_commands(T0 + 10.0), T0 + 10.0, P)
    assert [e.to_mode for e in a.events] == [Mode.CRASH_LANDING, Mode.IDLE]
    assert [e.time_s for e in a.events] == pytest.approx([T0 + 2.0, T0 + 4.0])


@pytest.mark.parametrize("age_s, expected", [(0.49, Mode.NORMAL), (0.51, Mode.EMERGENCY_HOVER)])
def test_command_stream_timeout_boundary(age_s: float, expected: Mode) -> None:
    now = T0 + age_s
    _, a = step(initial_state(), healthy(now, last_ground_command_s=T0), now, P)
    assert a.mode is expected


# -- §6.5 item 2: positioning lost flag
# ------------------------------------------------------------------------------


def test_positioning_lost_takes_the_same_emergency_path() -> None:
    def inputs(t: float) -> SupervisorInputs:
        return healthy(t, positioning_ok=False, last_update_s=T0)

    s, a, ev = run([T0, T0 + 2.01, T0 + 4.02], inputs)
    assert [e.to_mode for e in ev] == [Mode.EMERGENCY_HOVER, Mode.CRASH_LANDING, Mode.IDLE]
    assert ev[0].reason is Reason.POSITIONING_LOST


# -- §6.5 item 3: the entry gate, both sides of every boundary
# --------------------------------------------------------


@pytest.mark.parametrize(
    "field, good, bad, reason",
    [
        ("update_age", 1.99, 2.01, Reason.GATE_UPDATE_TOO_OLD),
        ("roll_rad", math.radians(59.0), math.radians(61.0), Reason.GATE_ANGLE),
        ("pitch_rad", math.radians(-59.0), math.radians(-61.0), Reason.GATE_ANGLE),
        ("speed_m_s", 9.9, 10.1, Reason.GATE_SPEED),
    ],
)
def test_entry_gate_boundaries_on_both_sides(field: str, good: float, bad: float, reason: Reason) -> None:
    def inputs(value: float) -> SupervisorInputs:
        if field == "update_age":
            return healthy(T0, positioning_ok=False, last_update_s=T0 - value)
        return healthy(T0, positioning_ok=False, **{field: value})

    _, a_good = step(initial_state(), inputs(good), T0, P)
    _, a_bad = step(initial_state(), inputs(bad), T0, P)
    assert a_good.mode is Mode.EMERGENCY_HOVER and not a_good.motors_off
    assert a_bad.mode is Mode.MOTORS_OFF and a_bad.motors_off  # immediately, in the same tick
    assert a_bad.events[0].reason is reason


# -- §6.5 item 4: recovery
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "t_recover, mode_before", [(T0 + 1.0, Mode.EMERGENCY_HOVER), (T0 + 3.0, Mode.CRASH_LANDING)]
)
def test_recovery_hands_back_to_normal_at_the_next_tick(t_recover: float, mode_before: Mode) -> None:
    s, _, _ = run([T0, t_recover - 0.004], lambda t: lost_commands(t))
    assert s.mode is mode_before
    s, a = step(s, healthy(t_recover), t_recover, P)  # commands are back
    assert a.mode is Mode.NORMAL and a.controller is Controller.NORMAL
    assert a.events[0].reason is Reason.CAUSE_CLEARED and a.events[0].time_s == t_recover


def test_recovery_needs_every_cause_cleared() -> None:
    # both the positioning and the command stream fail; only the commands come back
    s, _ = step(initial_state(), lost_commands(T0, positioning_ok=False), T0, P)
    s, a = step(s, healthy(T0 + 0.5, positioning_ok=False, last_update_s=T0), T0 + 0.5, P)
    assert a.mode is Mode.EMERGENCY_HOVER


def test_after_a_hand_back_a_new_episode_is_gated_again() -> None:
    s, _ = step(initial_state(), lost_commands(T0), T0, P)
    s, _ = step(s, healthy(T0 + 1.0), T0 + 1.0, P)
    assert s.mode is Mode.NORMAL
    s, a = step(s, healthy(T0 + 1.5, positioning_ok=False, roll_rad=math.radians(70)), T0 + 1.5, P)
    assert a.mode is Mode.MOTORS_OFF


# -- §6.5 item 5: data-channel loss alone
# ----------------------------------------------------------------------------------


def test_data_channel_loss_lands_under_normal_control_and_returns_when_back() -> None:
    s, a = step(initial_state(), healthy(T0 + 0.49, last_data_s=T0), T0 + 0.49, P)
    assert a.mode is Mode.NORMAL
    s, a = step(s, healthy(T0 + 0.51, last_data_s=T0), T0 + 0.51, P)
    assert a.mode is Mode.CONTROLLED_LANDING and a.controller is Controller.NORMAL_LANDING
    assert not a.motors_off and a.descent_accel_m_s2 == 0.0  # no emergency controller
    s, a = step(s, healthy(T0 + 0.6), T0 + 0.6, P)
    assert a.mode is Mode.NORMAL and a.events[0].reason is Reason.DATA_CHANNEL_RESTORED


def test_controlled_landing_ends_idle_on_touchdown() -> None:
    s, _ = step(initial_state(), healthy(T0 + 1.0, last_data_s=T0), T0 + 1.0, P)
    s, a = step(s, healthy(T0 + 5.0, last_data_s=T0, airborne=False), T0 + 5.0, P)
    assert a.mode is Mode.IDLE and a.events[0].reason is Reason.LANDED


# -- §6.5 item 6: the gate runs only on the first run
# -------------------------------------------------------------------


def test_gate_is_not_re_evaluated_inside_emergency_hover() -> None:
    s, a = step(initial_state(), lost_commands(T0), T0, P)
    assert a.mode is Mode.EMERGENCY_HOVER
    bad = lost_commands(T0 + 1.0, roll_rad=math.radians(75), speed_m_s=12.0)  # and the update is now 1 s old
    s, a = step(s, replace(bad, last_update_s=T0 - 1.5), T0 + 1.0, P)  # 2.5 s old
    assert a.mode is Mode.EMERGENCY_HOVER and not a.motors_off


def test_triggers_are_ignored_on_the_ground() -> None:
    _, a = step(initial_state(), lost_commands(T0, positioning_ok=False, airborne=False), T0, P)
    assert a.mode is Mode.NORMAL and a.events == ()


# -- propeller-loss branch
# -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("failed", [frozenset({0}), frozenset({3}), frozenset({1, 3})])
def test_a_flyable_propeller_loss_enters_relaxed_hover_from_any_flying_mode(failed: frozenset[int]) -> None:
    for start in (Mode.NORMAL, Mode.CONTROLLED_LANDING, Mode.EMERGENCY_HOVER, Mode.CRASH_LANDING):
        s0 = SupervisorState(mode=start, entered_s=T0, deadline_s=T0 + 5)
        _, a = step(s0, healthy(T0 + 0.1, failed_propellers=failed), T0 + 0.1, P)
        assert a.mode is Mode.RELAXED_HOVER and a.controller is Controller.RELAXED_HOVER
        assert a.failed_propellers == failed and a.events[0].reason is Reason.PROPELLER_LOST


@pytest.mark.parametrize("failed", [frozenset({2, 3}), frozenset({0, 1}), frozenset({1, 2, 3})])
def test_a_propeller_loss_without_a_flyable_hover_cuts_the_motors(failed: frozenset[int]) -> None:
    _, a = step(initial_state(), healthy(T0, failed_propellers=failed), T0, P)
    assert a.mode is Mode.MOTORS_OFF and a.motors_off and a.failed_propellers == failed


def test_relaxed_hover_descends_when_positioning_is_lost_and_then_idles() -> None:
    failed = frozenset({3})
    s, _ = step(initial_state(), healthy(T0, failed_propellers=failed), T0, P)
    s, a = step(
        s, healthy(T0 + 5.0, failed_propellers=failed, positioning_ok=False, height_m=2.0), T0 + 5.0, P
    )
    assert a.mode is Mode.RELAXED_LANDING and a.controller is Controller.RELAXED_DESCENT
    assert a.descent_accel_m_s2 == pytest.approx(1.0) and a.failed_propellers == failed
    s, a = step(s, healthy(T0 + 6.99, failed_propellers=failed, positioning_ok=False), T0 + 6.99, P)
    assert a.mode is Mode.RELAXED_LANDING
    s, a = step(s, healthy(T0 + 7.01, failed_propellers=failed, positioning_ok=False), T0 + 7.01, P)
    assert a.mode is Mode.IDLE and a.motors_off


def test_a_second_failure_in_relaxed_hover_switches_the_case_or_cuts() -> None:
    s, _ = step(initial_state(), healthy(T0, failed_propellers=frozenset({3})), T0, P)
    s, a = step(s, healthy(T0 + 1, failed_propellers=frozenset({1, 3})), T0 + 1, P)
    assert a.mode is Mode.RELAXED_HOVER and a.failed_propellers == frozenset({1, 3})
    s, a = step(s, healthy(T0 + 2, failed_propellers=frozenset({1, 2, 3})), T0 + 2, P)
    assert a.mode is Mode.MOTORS_OFF


def test_an_unchanged_failure_does_not_retrigger() -> None:
    f = frozenset({3})
    s, _ = step(initial_state(), healthy(T0, failed_propellers=f), T0, P)
    s, a = step(s, healthy(T0 + 1, failed_propellers=f), T0 + 1, P)
    assert a.mode is Mode.RELAXED_HOVER and a.events == ()


# -- every row of the transition table
# -------------------------------------------------------------------------------------


def _st(mode: Mode, deadline: float = math.inf, failed: frozenset[int] = frozenset()) -> SupervisorState:
    return SupervisorState(mode=mode, entered_s=T0 - 1.0, deadline_s=deadline, failed_propellers=failed)


# row: (state, inputs that fire it, target, inputs that do not fire it from the same state)
ROW_CASES = {
    1: (_st(Mode.NORMAL), healthy(T0, failed_propellers=frozenset({0})), Mode.RELAXED_HOVER),
    2: (
        _st(Mode.EMERGENCY_HOVER, T0 + 1),
        healthy(T0, failed_propellers=frozenset({0}), positioning_ok=False),
        Mode.RELAXED_LANDING,
    ),
    3: (_st(Mode.CRASH_LANDING, T0 + 1), healthy(T0, failed_propellers=frozenset({0, 1})), Mode.MOTORS_OFF),
    4: (_st(Mode.CRASH_LANDING, T0 + 1), healthy(T0), Mode.NORMAL),
    5: (_st(Mode.CONTROLLED_LANDING), healthy(T0, positioning_ok=False), Mode.EMERGENCY_HOVER),
    6: (_st(Mode.NORMAL), healthy(T0, positioning_ok=False, speed_m_s=11.0), Mode.MOTORS_OFF),
    7: (_st(Mode.EMERGENCY_HOVER, T0), lost_commands(T0), Mode.CRASH_LANDING),
    8: (_st(Mode.CRASH_LANDING, T0), lost_commands(T0), Mode.IDLE),
    9: (_st(Mode.NORMAL), healthy(T0, last_data_s=T0 - 1.0), Mode.CONTROLLED_LANDING),
    10: (_st(Mode.CONTROLLED_LANDING), healthy(T0), Mode.NORMAL),
    11: (
        _st(Mode.RELAXED_HOVER, failed=frozenset({2})),
        lost_commands(T0 + 1, failed_propellers=frozenset({2})),
        Mode.RELAXED_LANDING,
    ),
    12: (
        _st(Mode.RELAXED_LANDING, T0, frozenset({2})),
        healthy(T0, failed_propellers=frozenset({2})),
        Mode.IDLE,
    ),
    13: (_st(Mode.EMERGENCY_HOVER, T0 + 1), lost_commands(T0, airborne=False), Mode.IDLE),
    14: (_st(Mode.MOTORS_OFF), healthy(T0, airborne=False, armed=False), Mode.NORMAL),
    15: (_st(Mode.NORMAL), lost_commands(T0, positioning_ok=False, inputs_late=True), Mode.DEGRADED),
    16: (_st(Mode.DEGRADED, T0 + 1), healthy(T0, airborne=False), Mode.NORMAL),
    17: (replace(_st(Mode.DEGRADED, T0 + 1), on_time_since_s=T0 - 0.3), healthy(T0), Mode.NORMAL),
    18: (_st(Mode.DEGRADED, T0), healthy(T0, inputs_late=True), Mode.CONTROLLED_LANDING),
}


def test_every_row_of_the_table_has_a_case() -> None:
    assert sorted(ROW_CASES) == [t.row for t in TRANSITIONS]


@pytest.mark.parametrize("row", sorted(ROW_CASES))
def test_transition_table_row(row: int) -> None:
    state, inputs, target = ROW_CASES[row]
    now = max(T0, inputs.last_ground_command_s)
    _, a = step(state, inputs, now, P)
    assert a.events, "no transition fired"
    assert a.events[0].row == row
    assert a.events[0].to_mode is target
    # the event reads as a status text
    assert a.events[0].text().startswith(f"failsafe: {state.mode.value} -> {target.value}: ")


NEGATIVE = {
    1: healthy(T0),  # no failure
    2: healthy(T0, positioning_ok=False, last_update_s=T0),  # no failure
    3: healthy(T0, failed_propellers=frozenset({0})),  # a flyable failure
    4: lost_commands(T0),  # the cause persists
    5: healthy(T0),  # no cause
    6: healthy(T0, positioning_ok=False, speed_m_s=9.0),  # gate passes
    7: lost_commands(T0),  # timed rows are evaluated 10 ms before their deadline below
    8: lost_commands(T0),
    9: healthy(T0, last_data_s=T0 - 0.4),  # within the data timeout
    10: healthy(T0, last_data_s=T0 - 1.0),  # still lost
    11: healthy(T0, failed_propellers=frozenset({2})),  # positioning and commands fine
    12: healthy(T0, failed_propellers=frozenset({2})),
    13: lost_commands(T0),  # still airborne
    14: healthy(T0, airborne=False, armed=True),  # still armed
    15: lost_commands(T0),  # on time: the thesis' path (row 5)
    16: healthy(T0, inputs_late=True),  # still airborne
    17: healthy(T0, inputs_late=True),  # still late
    18: healthy(T0, inputs_late=True),  # evaluated 10 ms before the deadline below
}


@pytest.mark.parametrize("row", sorted(ROW_CASES))
def test_no_row_fires_without_its_condition(row: int) -> None:
    state, _, _ = ROW_CASES[row]
    quiet = NEGATIVE[row]
    now = T0 - 0.01 if row in (7, 8, 12, 18) else T0  # timed rows: just before their deadline
    _, a = step(state, quiet, now, P)
    assert all(e.row != row for e in a.events)


# -- timing: a late companion is not a lost sensor
# ------------------------------------------------------------------------


def _stall_timeline(stall_s: float, catch_up: float = 4.0, dt: float = 0.02):  # noqa: ANN202
    """Inputs of a vehicle hovering at 2 m whose companion stalls for ``stall_s`` at T0 (no failsafe tick at
    all), then catches up on its queued inputs ``catch_up`` times faster than real time: while it does, every
    age (ground commands, data, update) still reads ``stall_s`` old and positioning reads lost (IMU and UWB
    stale), with the late flag set; then everything is on time again."""
    backlog_end = T0 + stall_s + stall_s / catch_up
    ticks = [T0 - 1.0 + k * dt for k in range(round(1.0 / dt))]
    ticks += [T0 + stall_s + k * dt for k in range(round((backlog_end - T0 - stall_s) / dt) + 1)]
    ticks += [backlog_end + k * dt for k in range(1, round(2.0 / dt))]

    def inputs(t: float) -> SupervisorInputs:
        if t < T0:
            return healthy(t)
        if t <= backlog_end:
            return healthy(t, positioning_ok=False, last_ground_command_s=T0, last_update_s=T0, last_data_s=T0,
                           inputs_late=True)
        return healthy(t)

    return ticks, inputs


@pytest.mark.parametrize("stall_s", [0.5, 2.0])
def test_a_stalled_then_recovering_companion_in_the_air_never_cuts_the_motors(stall_s: float) -> None:
    ticks, inputs = _stall_timeline(stall_s)
    state = initial_state(0.0)
    modes, motors_off = [], []
    for t in ticks:
        state, act = step(state, inputs(t), t, P)
        modes.append(act.mode)
        motors_off.append(act.motors_off)
    assert not any(motors_off)
    assert set(modes) == {Mode.NORMAL, Mode.DEGRADED}  # never the emergency controller, never a landing
    # entered at the first late tick, back to NORMAL 0.3 s (the hysteresis) after the backlog is gone
    first_late = next(i for i, t in enumerate(ticks) if t >= T0)
    assert modes[first_late] is Mode.DEGRADED
    back = next(t for t, m in zip(ticks[first_late:], modes[first_late:], strict=True) if m is Mode.NORMAL)
    assert back - (T0 + stall_s * 1.25) == pytest.approx(P.late_recover_s, abs=0.021)
    assert modes[-1] is Mode.NORMAL


def test_the_same_stall_read_as_a_lost_sensor_takes_the_thesis_path() -> None:
    # without the late flag the 2 s stall is what the thesis sees: positioning lost with a 2 s old update ->
    # the entry gate fails -> motors off (the motor cut under CPU load this path replaces)
    ticks, inputs = _stall_timeline(2.0)
    state = initial_state(0.0)
    seen = set()
    for t in ticks:
        state, act = step(state, replace(inputs(t), inputs_late=False), t, P)
        seen.add(act.mode)
    assert Mode.MOTORS_OFF in seen


def test_late_inputs_flickering_stay_degraded_until_on_time_for_the_hysteresis() -> None:
    s, a = step(initial_state(), healthy(T0, inputs_late=True), T0, P)
    assert a.mode is Mode.DEGRADED and a.controller is Controller.NORMAL and not a.motors_off
    t = T0
    for k in range(40):  # on time 0.2 s, late 0.02 s, repeatedly: never 0.3 s on time
        t += 0.02
        s, a = step(s, healthy(t, inputs_late=(k % 11 == 10)), t, P)
        assert a.mode is Mode.DEGRADED
    for _ in range(16):
        t += 0.02
        s, a = step(s, healthy(t), t, P)
    assert a.mode is Mode.NORMAL


def test_late_too_long_lands_under_normal_control_and_a_real_cause_after_recovery_is_gated() -> None:
    s, _ = step(initial_state(), healthy(T0, inputs_late=True), T0, P)
    s, a = step(s, healthy(T0 + 3.01, inputs_late=True), T0 + 3.01, P)
    assert a.mode is Mode.CONTROLLED_LANDING and a.events[0].reason is Reason.INPUTS_LATE_TOO_LONG
    assert a.events[0].time_s == pytest.approx(T0 + P.late_max_s) and not a.motors_off
    # a real UWB loss found once on time again: the thesis' emergency hover, the gate on fresh ages
    s, _ = step(initial_state(), healthy(T0, inputs_late=True), T0, P)
    s, _ = step(s, healthy(T0 + 0.5, positioning_ok=False, last_update_s=T0 + 0.5), T0 + 0.5, P)
    s, a = step(s, healthy(T0 + 0.8, positioning_ok=False, last_update_s=T0 + 0.5), T0 + 0.8, P)
    assert [e.to_mode for e in a.events] == [Mode.NORMAL, Mode.EMERGENCY_HOVER]


def test_a_propeller_loss_while_degraded_is_flown_out() -> None:
    s, _ = step(initial_state(), healthy(T0, inputs_late=True), T0, P)
    _, a = step(s, healthy(T0 + 0.1, inputs_late=True, failed_propellers=frozenset({1})), T0 + 0.1, P)
    assert a.mode is Mode.RELAXED_HOVER
