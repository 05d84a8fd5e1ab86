"""The supervisor's monitoring shortcut (`quiet_normal`, `normal_actions`) against the transition table.

`step` returns early when the state is NORMAL and no row out of NORMAL fires; the runtime's tick uses the same
predicate to skip building `SupervisorInputs`. Both must agree with the table's guards on every input, including
the boundary values of the timeouts and NaN times.
"""

from __future__ import annotations

import math

import numpy as np

from companion.failsafe import SupervisorInputs, SupervisorParams, initial_state
from companion.failsafe.supervisor import (
    _ROWS_FROM,
    Controller,
    Mode,
    Reason,
    SupervisorActions,
    SupervisorState,
    _Ctx,
    normal_actions,
    quiet_normal,
    step,
)


def _table_fires(state: SupervisorState, inp: SupervisorInputs, now_s: float, params: SupervisorParams) -> bool:
    ctx = _Ctx(state, inp, now_s, params)
    return any(t.guard(ctx) is not None for t in _ROWS_FROM[state.mode])


def _draw(rng: np.random.Generator, params: SupervisorParams, now_s: float) -> SupervisorInputs:
    def age(timeout: float) -> float:  # around the timeout, exactly at it, or NaN / inf
        k = rng.integers(6)
        return [now_s - timeout, now_s - timeout * rng.uniform(0, 2), math.nan, -math.inf, now_s,
                now_s - timeout - 1e-12][k]

    failed = [frozenset(), frozenset({0}), frozenset({1, 3})][rng.integers(3)]
    return SupervisorInputs(
        positioning_ok=bool(rng.integers(2)), last_ground_command_s=age(params.command_timeout_s),
        last_update_s=now_s - rng.uniform(0, 3), last_data_s=age(params.data_timeout_s),
        roll_rad=rng.normal(0, 0.8), pitch_rad=rng.normal(0, 0.8), speed_m_s=rng.uniform(0, 12),
        height_m=rng.uniform(0, 3), failed_propellers=failed, airborne=bool(rng.integers(2)),
        armed=bool(rng.integers(2)), inputs_late=bool(rng.integers(4) == 0))


def test_quiet_normal_is_the_table_over_random_inputs() -> None:
    rng = np.random.default_rng(7)
    params = SupervisorParams(relaxed_hover_cases=frozenset({frozenset({0})}))
    states = [initial_state(0.0), SupervisorState(mode=Mode.NORMAL, entered_s=1.0, failed_propellers=frozenset({0})),
              SupervisorState(mode=Mode.EMERGENCY_HOVER, entered_s=1.0, deadline_s=3.0),
              SupervisorState(mode=Mode.DEGRADED, entered_s=1.0, deadline_s=9.0)]
    quiet = fired = 0
    for k in range(4000):
        state = states[k % len(states)]
        now = 5.0 + rng.uniform(0, 1)
        inp = _draw(rng, params, now)
        q = quiet_normal(state, now, params, inp.positioning_ok, inp.last_ground_command_s, inp.last_data_s,
                         inp.failed_propellers, inp.airborne, inp.inputs_late)
        if state.mode is not Mode.NORMAL:
            assert not q
            continue
        assert q == (not _table_fires(state, inp, now, params)), (state, inp, now)
        quiet += q
        fired += not q
        new, act = step(state, inp, now, params)
        if q:
            assert new is state and act.events == () and act.controller is Controller.NORMAL
        else:
            assert act.events  # the table's path: at least one transition
    assert quiet > 500 and fired > 500  # both branches exercised


def test_normal_actions_equal_the_tables_actions() -> None:
    params = SupervisorParams()
    state = initial_state(0.0)
    inp = SupervisorInputs(positioning_ok=True, last_ground_command_s=10.0, last_update_s=10.0, last_data_s=10.0)
    new, act = step(state, inp, 10.1, params)
    expect = SupervisorActions(mode=Mode.NORMAL, controller=Controller.NORMAL, motors_off=False,
                               descent_accel_m_s2=0.0, failed_propellers=frozenset(), time_left_s=math.inf,
                               events=())
    assert new is state and act == expect == normal_actions(state, 10.1)
    # a NORMAL entered back from a landing (row 14) has the same actions and no deadline
    back = SupervisorState(mode=Mode.NORMAL, entered_s=3.0, reason=Reason.RESET)
    assert normal_actions(back, 4.0) == expect
    # a NORMAL state with a finite deadline (not produced by the table) keeps its time left
    odd = SupervisorState(mode=Mode.NORMAL, deadline_s=12.0)
    assert normal_actions(odd, 10.0).time_left_s == 2.0 and normal_actions(odd, 13.0).time_left_s == 0.0


def test_normal_actions_repeat_for_the_same_state_and_follow_a_non_finite_time() -> None:
    state = initial_state(0.0)
    a1, a2 = normal_actions(state, 1.0), normal_actions(state, 2.0)
    assert a1 is a2 and a1.time_left_s == math.inf
    assert math.isnan(normal_actions(state, math.nan).time_left_s)  # as the table's max(deadline - now, 0)
    assert math.isnan(normal_actions(state, math.inf).time_left_s)
    assert normal_actions(state, 3.0).time_left_s == math.inf
