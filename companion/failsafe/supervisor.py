"""Failsafe supervisor: the [P4] §4.3 switching logic plus the [P3] propeller-loss branch, as a table-driven
state machine with a pure ``step(state, inputs, now_s) -> (state, actions)``.

The structure (states × conditions × timeouts in one ordered table) follows the idea of Crazyflie's
supervisor; no code is taken from it (GPL). Triggers are named for this system (docs/failsafe.md): the thesis' *motion
capture lost* is **UWB positioning lost / estimator unhealthy**, its *command channel* is the **command stream
from the ground** (Zenoh setpoints or GCS heartbeat), its *data channel* is the **estimator-update stream**
that feeds the onboard lateral estimator.

Conditions (evaluated at ``now_s``)::

    COMMAND_LOST      now − last_ground_command_s > command_timeout_s                       [D: 0.5 s]
    POSITIONING_LOST  not positioning_ok
    CAUSE             COMMAND_LOST or POSITIONING_LOST      (the emergency trigger, [P4] §4.3)
    DATA_LOST         now − last_data_s > data_timeout_s and not CAUSE                      [D: 0.5 s]
    GATE_OK           now − last_update_s < 2 s, |φ̂| < 60°, |θ̂| < 60°, speed < 10 m/s     ([P4] §4.3)
    LATE              inputs_late: the companion itself is behind its inputs (IMU samples queued, ticks
                      skipped), not a sensor that stopped                                    [D]
    ON_TIME           not LATE for late_recover_s (the hysteresis)                           [D: 0.3 s]
    PROP_LOST         failed_propellers non-empty and not the set being handled
    FEASIBLE          failed_propellers ∈ relaxed_hover_cases

Transition table (first matching row wins; after a transition the rows are evaluated again, so the entry gate
and timer cascades resolve within one call; timed rows enter the new state at the deadline, not at ``now``).
States: N NORMAL, CL CONTROLLED_LANDING, EH EMERGENCY_HOVER, CR CRASH_LANDING, RH RELAXED_HOVER,
RL RELAXED_LANDING, MO MOTORS_OFF, ID IDLE, DG DEGRADED; "air" = airborne::

    #   from             condition                           to   reason
    1   N CL EH CR RH DG air, PROP_LOST, FEASIBLE, pos. ok    RH   PROPELLER_LOST
    2   N CL EH CR RH RL DG air, PROP_LOST, FEASIBLE          RL   PROPELLER_LOST
    3   N CL EH CR RH RL DG air, PROP_LOST, not FEASIBLE      MO   RELAXED_HOVER_INFEASIBLE
    4   EH CR            not CAUSE                            N    CAUSE_CLEARED
    5   N CL             air, not LATE, CAUSE, GATE_OK        EH   the cause
    6   N CL             air, not LATE, CAUSE, not GATE_OK    MO   the failed gate check
    7   EH               now ≥ entry + 2 s                    CR   HOVER_TIMEOUT
    8   CR               now ≥ entry + sqrt(2h / 1 m s⁻²)     ID   DESCENT_COMPLETE
    9   N                air, not LATE, DATA_LOST             CL   DATA_CHANNEL_LOST
    10  CL               not DATA_LOST, not CAUSE, not LATE   N    DATA_CHANNEL_RESTORED
    11  RH               CAUSE                                RL   the cause
    12  RL               now ≥ entry + sqrt(2h / 1 m s⁻²)     ID   DESCENT_COMPLETE
    13  CL EH CR RH RL   not air                              ID   LANDED
    14  ID MO            not air, not armed                   N    RESET
    15  N                air, LATE                            DG   INPUTS_LATE
    16  DG               not air                              N    LANDED
    17  DG               ON_TIME                              N    INPUTS_ON_TIME
    18  DG               now ≥ entry + late_max_s             CL   INPUTS_LATE_TOO_LONG

Notes:

- The gate (rows 5/6) is evaluated only when the emergency controller is entered (its "first run", [P4] §4.3);
  later degradation inside EMERGENCY_HOVER is handled by the 60° limit of the controller, not by a motor cut
  ([P4] §4.3). Each new emergency episode (after a hand-back) is gated again [D].
- h is the last measured height (the lateral estimator's height from the last offboard update), latched on
  entry.
- Recovery (row 4) hands back at the first tick at which the cause is gone ([P4] §4.3). IDLE and MOTORS_OFF
  are not recovered in flight [D]; they reset to NORMAL once the vehicle is on the ground and disarmed (row
  14).
- Data-channel loss alone lands under normal control ([P4] §3) and returns to NORMAL when it is back.
- Relaxed hover holds the position at detection; without positioning (or without ground commands) it descends
  at 1 m/s² for sqrt(2h) s with the relaxed controller [D]. A propeller loss outside ``relaxed_hover_cases``
  cuts the motors [D] (the adjacent and three-failure solutions need 6.9 / 7.4 N > 3.8 N, [P3] §5.2).
- Triggers act only while ``airborne`` [D].
- Timing [D] (beyond the thesis): a late companion is not a lost sensor. While ``inputs_late`` the stream
  timeouts (ground commands, data channel) and the positioning cause are not acted on from NORMAL: the
  vehicle stays under normal control in DEGRADED (PX4 keeps flying its last setpoint on its own attitude
  estimate), back to NORMAL once the inputs have been on time for ``late_recover_s`` — then the causes are
  evaluated again (the cascade) with fresh ages — and landing under normal control (CL, PX4's landing) if that
  takes ``late_max_s``. No path from DEGRADED cuts the motors in the air; only a propeller loss without a
  flyable relaxed hover (row 3) does, as from every flying state.

References
----------
[P4] §4.3 (Fig. 4.4, the state machine). Decisions: ``docs/failsafe.md``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from companion.failsafe.params import SupervisorParams

__all__ = [
    "Controller",
    "Mode",
    "Reason",
    "SupervisorActions",
    "SupervisorInputs",
    "SupervisorState",
    "TRANSITIONS",
    "TransitionEvent",
    "initial_state",
    "normal_actions",
    "quiet_normal",
    "step",
]


class Mode(enum.Enum):
    """Supervisor states."""

    NORMAL = "normal"  #: normal (offboard) control
    CONTROLLED_LANDING = "controlled_landing"  #: data channel lost: land under normal control
    EMERGENCY_HOVER = "emergency_hover"  #: [P4] emergency controller on the onboard estimate, 2 s
    CRASH_LANDING = "crash_landing"  #: [P4] descend at 1 m/s² for sqrt(2h) s
    RELAXED_HOVER = "relaxed_hover"  #: [P3] relaxed hover after propeller loss, holding position
    RELAXED_LANDING = "relaxed_landing"  #: [P3] relaxed controller descending at 1 m/s² for sqrt(2h) s
    MOTORS_OFF = "motors_off"  #: motors cut at once (bad estimate or infeasible failure): ballistic fall
    IDLE = "idle"  #: motors off after a completed landing
    DEGRADED = "degraded"  #: inputs late (the companion behind, not a lost sensor): normal control, waiting


class Controller(enum.Enum):
    """What the runtime must run in a mode."""

    NORMAL = "normal"
    NORMAL_LANDING = "normal_landing"
    EMERGENCY_HOVER = "emergency_hover"
    EMERGENCY_DESCENT = "emergency_descent"
    RELAXED_HOVER = "relaxed_hover"
    RELAXED_DESCENT = "relaxed_descent"
    MOTORS_OFF = "motors_off"


_CONTROLLER = {
    Mode.NORMAL: Controller.NORMAL,
    Mode.CONTROLLED_LANDING: Controller.NORMAL_LANDING,
    Mode.EMERGENCY_HOVER: Controller.EMERGENCY_HOVER,
    Mode.CRASH_LANDING: Controller.EMERGENCY_DESCENT,
    Mode.RELAXED_HOVER: Controller.RELAXED_HOVER,
    Mode.RELAXED_LANDING: Controller.RELAXED_DESCENT,
    Mode.MOTORS_OFF: Controller.MOTORS_OFF,
    Mode.IDLE: Controller.MOTORS_OFF,
    Mode.DEGRADED: Controller.NORMAL,
}


class Reason(enum.Enum):
    """Why a transition happened (reported as a STATUSTEXT-style event)."""

    POSITIONING_LOST = "UWB positioning lost / estimator unhealthy"
    COMMAND_STREAM_LOST = "command stream from the ground lost"
    DATA_CHANNEL_LOST = "data channel (estimator updates) lost"
    PROPELLER_LOST = "propeller lost"
    RELAXED_HOVER_INFEASIBLE = "propeller loss without a flyable relaxed hover"
    GATE_UPDATE_TOO_OLD = "entry gate: last estimator update too old"
    GATE_ANGLE = "entry gate: estimated angle too large"
    GATE_SPEED = "entry gate: estimated speed too high"
    HOVER_TIMEOUT = "emergency hover time elapsed"
    DESCENT_COMPLETE = "crash-landing descent time elapsed"
    CAUSE_CLEARED = "emergency cause cleared"
    DATA_CHANNEL_RESTORED = "data channel restored"
    LANDED = "landed"
    RESET = "on the ground and disarmed"
    INPUTS_LATE = "inputs late (companion behind its inputs, not a lost sensor)"
    INPUTS_ON_TIME = "inputs on time again"
    INPUTS_LATE_TOO_LONG = "inputs late too long: landing under normal control"


@dataclass(frozen=True, slots=True)
class SupervisorInputs:
    """What the supervisor sees at one tick (times are on the same clock as ``now_s``).

    Attributes
    ----------
    positioning_ok : bool — UWB positioning valid and estimator healthy.
    last_ground_command_s : float — arrival time of the last command / heartbeat from the ground, s.
    last_update_s : float — time of the last valid estimator update applied to the lateral estimator, s (gate
        age).
    last_data_s : float — arrival time of the last message on the estimator-update stream (data channel), s.
    roll_rad, pitch_rad : float — onboard estimate (lateral estimator).
    speed_m_s : float — onboard horizontal speed estimate.
    height_m : float — last measured height above the floor.
    failed_propellers : frozenset of int — from the propeller-loss detector (0-based).
    airborne : bool — the vehicle is in the air (PX4 land detector).
    armed : bool
    inputs_late : bool — the companion itself is behind its inputs (IMU samples queued but not yet processed,
        failsafe ticks skipped): the ages above say "late", not "lost".
    """

    positioning_ok: bool
    last_ground_command_s: float
    last_update_s: float
    last_data_s: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    speed_m_s: float = 0.0
    height_m: float = 0.0
    failed_propellers: frozenset[int] = frozenset()
    airborne: bool = True
    armed: bool = True
    inputs_late: bool = False


@dataclass(frozen=True, slots=True)
class TransitionEvent:
    """One transition: the failsafe timeline entry (for Zenoh and the flight log); ``row`` of the table."""

    time_s: float
    from_mode: Mode
    to_mode: Mode
    reason: Reason
    detail: str = ""
    row: int = 0

    def text(self) -> str:
        """STATUSTEXT-style one-liner."""
        extra = f" ({self.detail})" if self.detail else ""
        return f"failsafe: {self.from_mode.value} -> {self.to_mode.value}: {self.reason.value}{extra}"


@dataclass(frozen=True, slots=True)
class SupervisorState:
    """Supervisor memory.

    Attributes
    ----------
    mode : Mode
    entered_s : float — when the mode was entered, s.
    deadline_s : float — end of a timed mode (EMERGENCY_HOVER, CRASH_LANDING, RELAXED_LANDING), s; inf
        otherwise.
    reason : Reason | None — why the mode was entered.
    failed_propellers : frozenset of int — the failure being handled by the relaxed-hover branch.
    descent_height_m : float — the height latched for the current descent.
    on_time_since_s : float — in DEGRADED: since when the inputs have been on time, s (inf while late).
    """

    mode: Mode = Mode.NORMAL
    entered_s: float = 0.0
    deadline_s: float = math.inf
    reason: Reason | None = None
    failed_propellers: frozenset[int] = field(default_factory=frozenset)
    descent_height_m: float = 0.0
    on_time_since_s: float = math.inf


@dataclass(frozen=True, slots=True)
class SupervisorActions:
    """What the runtime must do after a tick.

    Attributes
    ----------
    mode : Mode
    controller : Controller — which controller to run.
    motors_off : bool — stop all motors now.
    descent_accel_m_s2 : float — descent acceleration of a crash landing (1 m/s²), 0 otherwise.
    failed_propellers : frozenset of int — selects the relaxed-hover failure case.
    time_left_s : float — time to the end of a timed mode, s (inf otherwise).
    events : tuple of TransitionEvent — the transitions of this tick, in order.
    """

    mode: Mode
    controller: Controller
    motors_off: bool
    descent_accel_m_s2: float
    failed_propellers: frozenset[int]
    time_left_s: float
    events: tuple[TransitionEvent, ...]


@dataclass(frozen=True, slots=True)
class _Ctx:
    state: SupervisorState
    inputs: SupervisorInputs
    now_s: float
    params: SupervisorParams

    @property
    def command_lost(self) -> bool:
        return self.now_s - self.inputs.last_ground_command_s > self.params.command_timeout_s

    @property
    def cause(self) -> Reason | None:
        if not self.inputs.positioning_ok:
            return Reason.POSITIONING_LOST
        if self.command_lost:
            return Reason.COMMAND_STREAM_LOST
        return None

    @property
    def data_lost(self) -> bool:
        return self.now_s - self.inputs.last_data_s > self.params.data_timeout_s and self.cause is None

    def gate_failure(self) -> tuple[Reason, str] | None:
        """The entry gate ([P4] §4.3); strict inequalities."""
        p, i = self.params, self.inputs
        age = self.now_s - i.last_update_s
        if not age < p.gate_max_update_age_s:
            return Reason.GATE_UPDATE_TOO_OLD, f"update age {age:.3f} s >= {p.gate_max_update_age_s:g} s"
        worst = max(abs(i.roll_rad), abs(i.pitch_rad))
        if not worst < p.gate_max_angle_rad:
            return Reason.GATE_ANGLE, (
                f"angle {math.degrees(worst):.1f} deg >= {math.degrees(p.gate_max_angle_rad):g} deg"
            )
        if not i.speed_m_s < p.gate_max_speed_m_s:
            return Reason.GATE_SPEED, f"speed {i.speed_m_s:.2f} m/s >= {p.gate_max_speed_m_s:g} m/s"
        return None

    @property
    def prop_lost(self) -> bool:
        f = self.inputs.failed_propellers
        return bool(f) and f != self.state.failed_propellers

    @property
    def feasible(self) -> bool:
        return self.inputs.failed_propellers in self.params.relaxed_hover_cases

    def descent_time_s(self, height_m: float) -> float:
        """sqrt(2h/a) ([P4] §4.3); 0 for h ≤ 0."""
        return math.sqrt(2.0 * max(height_m, 0.0) / self.params.descent_accel_m_s2)


Guard = Callable[[_Ctx], "tuple[Reason, str] | None"]


@dataclass(frozen=True, slots=True)
class Transition:
    """One row of the table: from ``sources``, if ``guard`` returns a reason, go to ``target``.

    ``timed`` rows fire on the state's deadline and enter ``target`` at that deadline.
    """

    row: int
    sources: frozenset[Mode]
    guard: Guard
    target: Mode
    timed: bool = False


def _r(reason: Reason | None, detail: str = "") -> tuple[Reason, str] | None:
    return None if reason is None else (reason, detail)


def _propellers(c: _Ctx) -> str:
    return "propellers " + ",".join(str(i + 1) for i in sorted(c.inputs.failed_propellers)) + " (1-based)"


_M = Mode
_FLYING_CTRL = frozenset({_M.NORMAL, _M.CONTROLLED_LANDING, _M.EMERGENCY_HOVER, _M.CRASH_LANDING, _M.DEGRADED})
_PROP_SOURCES_HOVER = _FLYING_CTRL | {_M.RELAXED_HOVER}
_PROP_SOURCES = _PROP_SOURCES_HOVER | {_M.RELAXED_LANDING}

TRANSITIONS: tuple[Transition, ...] = (
    Transition(
        1,
        _PROP_SOURCES_HOVER,
        lambda c: (Reason.PROPELLER_LOST, _propellers(c))
        if c.inputs.airborne and c.prop_lost and c.feasible and c.inputs.positioning_ok
        else None,
        _M.RELAXED_HOVER,
    ),
    Transition(
        2,
        _PROP_SOURCES,
        lambda c: (Reason.PROPELLER_LOST, _propellers(c) + ", no positioning")
        if c.inputs.airborne and c.prop_lost and c.feasible
        else None,
        _M.RELAXED_LANDING,
    ),
    Transition(
        3,
        _PROP_SOURCES,
        lambda c: (Reason.RELAXED_HOVER_INFEASIBLE, _propellers(c))
        if c.inputs.airborne and c.prop_lost and not c.feasible
        else None,
        _M.MOTORS_OFF,
    ),
    Transition(
        4,
        frozenset({_M.EMERGENCY_HOVER, _M.CRASH_LANDING}),
        lambda c: _r(Reason.CAUSE_CLEARED if c.cause is None else None),
        _M.NORMAL,
    ),
    Transition(
        5,
        frozenset({_M.NORMAL, _M.CONTROLLED_LANDING}),
        lambda c: _r(
            c.cause
            if c.inputs.airborne and not c.inputs.inputs_late and c.cause is not None and c.gate_failure() is None
            else None
        ),
        _M.EMERGENCY_HOVER,
    ),
    Transition(
        6,
        frozenset({_M.NORMAL, _M.CONTROLLED_LANDING}),
        lambda c: c.gate_failure() if c.inputs.airborne and not c.inputs.inputs_late and c.cause is not None else None,
        _M.MOTORS_OFF,
    ),
    Transition(
        7,
        frozenset({_M.EMERGENCY_HOVER}),
        lambda c: _r(Reason.HOVER_TIMEOUT if c.now_s >= c.state.deadline_s else None),
        _M.CRASH_LANDING,
        timed=True,
    ),
    Transition(
        8,
        frozenset({_M.CRASH_LANDING}),
        lambda c: _r(Reason.DESCENT_COMPLETE if c.now_s >= c.state.deadline_s else None),
        _M.IDLE,
        timed=True,
    ),
    Transition(
        9,
        frozenset({_M.NORMAL}),
        lambda c: _r(
            Reason.DATA_CHANNEL_LOST if c.inputs.airborne and not c.inputs.inputs_late and c.data_lost else None
        ),
        _M.CONTROLLED_LANDING,
    ),
    Transition(
        10,
        frozenset({_M.CONTROLLED_LANDING}),
        lambda c: _r(
            Reason.DATA_CHANNEL_RESTORED
            if not c.data_lost and c.cause is None and not c.inputs.inputs_late
            else None
        ),
        _M.NORMAL,
    ),
    Transition(11, frozenset({_M.RELAXED_HOVER}), lambda c: _r(c.cause), _M.RELAXED_LANDING),
    Transition(
        12,
        frozenset({_M.RELAXED_LANDING}),
        lambda c: _r(Reason.DESCENT_COMPLETE if c.now_s >= c.state.deadline_s else None),
        _M.IDLE,
        timed=True,
    ),
    Transition(
        13,
        frozenset(
            {
                _M.CONTROLLED_LANDING,
                _M.EMERGENCY_HOVER,
                _M.CRASH_LANDING,
                _M.RELAXED_HOVER,
                _M.RELAXED_LANDING,
            }
        ),
        lambda c: _r(Reason.LANDED if not c.inputs.airborne else None),
        _M.IDLE,
    ),
    Transition(
        14,
        frozenset({_M.IDLE, _M.MOTORS_OFF}),
        lambda c: _r(Reason.RESET if not c.inputs.airborne and not c.inputs.armed else None),
        _M.NORMAL,
    ),
    Transition(
        15,
        frozenset({_M.NORMAL}),
        lambda c: _r(Reason.INPUTS_LATE if c.inputs.airborne and c.inputs.inputs_late else None),
        _M.DEGRADED,
    ),
    Transition(16, frozenset({_M.DEGRADED}), lambda c: _r(Reason.LANDED if not c.inputs.airborne else None), _M.NORMAL),
    Transition(
        17,
        frozenset({_M.DEGRADED}),
        lambda c: _r(
            Reason.INPUTS_ON_TIME if c.now_s - c.state.on_time_since_s >= c.params.late_recover_s - 1e-9 else None
        ),
        _M.NORMAL,
    ),
    Transition(
        18,
        frozenset({_M.DEGRADED}),
        lambda c: _r(Reason.INPUTS_LATE_TOO_LONG if c.now_s >= c.state.deadline_s else None),
        _M.CONTROLLED_LANDING,
        timed=True,
    ),
)


#: the rows that can fire from each mode, in table order (one lookup per evaluation instead of 14 set tests)
_ROWS_FROM: dict[Mode, tuple[Transition, ...]] = {m: tuple(t for t in TRANSITIONS if m in t.sources) for m in Mode}
_MOTORS_OFF_MODES = frozenset({Mode.MOTORS_OFF, Mode.IDLE})
_DESCENT_MODES = frozenset({Mode.CRASH_LANDING, Mode.RELAXED_LANDING})
# the same tables keyed by the member's name (a str hash; an Enum member's hash is a Python-level call, and `step`
# runs at the failsafe rate): the rows out of a mode, and its (controller, descends, motors off)
_ROWS_BY_NAME = {m._name_: rows for m, rows in _ROWS_FROM.items()}
_OUT_BY_NAME = {m._name_: (_CONTROLLER[m], m in _DESCENT_MODES, m in _MOTORS_OFF_MODES) for m in Mode}


def initial_state(now_s: float = 0.0) -> SupervisorState:
    """The supervisor at power-on: NORMAL."""
    return SupervisorState(mode=Mode.NORMAL, entered_s=now_s)


def _enter(c: _Ctx, t: Transition, reason: Reason) -> SupervisorState:
    s, i, p = c.state, c.inputs, c.params
    at = s.deadline_s if t.timed else c.now_s
    failed = s.failed_propellers
    deadline = math.inf
    height = s.descent_height_m
    if reason in (Reason.PROPELLER_LOST, Reason.RELAXED_HOVER_INFEASIBLE):
        failed = i.failed_propellers
    if t.target is Mode.NORMAL:
        failed = frozenset()
    if t.target is Mode.EMERGENCY_HOVER:
        deadline = at + p.emergency_hover_s
    elif t.target is Mode.DEGRADED:
        deadline = at + p.late_max_s
    elif t.target in (Mode.CRASH_LANDING, Mode.RELAXED_LANDING):
        height = i.height_m  # the last measured height ([P4] §4.3)
        deadline = at + c.descent_time_s(height)
    return SupervisorState(
        mode=t.target,
        entered_s=at,
        deadline_s=deadline,
        reason=reason,
        failed_propellers=failed,
        descent_height_m=height,
    )


def quiet_normal(state: SupervisorState, now_s: float, params: SupervisorParams, positioning_ok: bool,
                 last_ground_command_s: float, last_data_s: float, failed_propellers: frozenset[int],
                 airborne: bool, inputs_late: bool) -> bool:
    """True if ``state`` is NORMAL and no row out of NORMAL (1, 2, 3, 5, 6, 9, 15) fires on these inputs (the
    fields of `SupervisorInputs` the rows read): `step` then returns ``state`` unchanged with `normal_actions`.
    The monitoring case of every tick in normal flight, decided without the table's per-row guard calls."""
    if state.mode is not Mode.NORMAL:
        return False
    if not airborne:  # every row out of NORMAL needs airborne
        return True
    if failed_propellers and failed_propellers != state.failed_propellers:  # rows 1-3: PROP_LOST
        return False
    if inputs_late:  # row 15
        return False
    if not positioning_ok or now_s - last_ground_command_s > params.command_timeout_s:  # rows 5/6: CAUSE
        return False
    return not now_s - last_data_s > params.data_timeout_s  # row 9: DATA_LOST (CAUSE is None here)


_NORMAL_ACTIONS: dict[tuple[frozenset[int], float], SupervisorActions] = {}


_LAST_NORMAL: list[object] = [None, None]  # (state, its actions): a quiet NORMAL state stays the same object


def normal_actions(state: SupervisorState, now_s: float) -> SupervisorActions:
    """The actions of a NORMAL ``state`` after a tick without transitions (one frozen object per failed set and
    time left; NORMAL has no deadline, so the time left is inf)."""
    last = _LAST_NORMAL
    if last[0] is state and state.deadline_s == math.inf and now_s - now_s == 0.0:  # (a finite now: inf left)
        return last[1]  # type: ignore[return-value]
    left = max(state.deadline_s - now_s, 0.0)
    key = (state.failed_propellers, left)
    act = _NORMAL_ACTIONS.get(key) if left == math.inf else None
    if act is None:
        act = SupervisorActions(mode=Mode.NORMAL, controller=Controller.NORMAL, motors_off=False,
                                descent_accel_m_s2=0.0, failed_propellers=state.failed_propellers,
                                time_left_s=left, events=())
        if left == math.inf and len(_NORMAL_ACTIONS) < 64:
            _NORMAL_ACTIONS[key] = act
    if left == math.inf:
        last[0], last[1] = state, act
    return act


def step(
    state: SupervisorState, inputs: SupervisorInputs, now_s: float, params: SupervisorParams | None = None
) -> tuple[SupervisorState, SupervisorActions]:
    """Advance the supervisor to ``now_s`` (pure). See the module docstring for the transition table."""
    params = params or SupervisorParams()
    i = inputs
    if quiet_normal(state, now_s, params, i.positioning_ok, i.last_ground_command_s, i.last_data_s,
                    i.failed_propellers, i.airborne, i.inputs_late):
        return state, normal_actions(state, now_s)
    events: list[TransitionEvent] = []
    if state.mode is Mode.DEGRADED:  # the hysteresis timer: since when the inputs have been on time
        if inputs.inputs_late:
            if state.on_time_since_s != math.inf:
                state = replace(state, on_time_since_s=math.inf)
        elif state.on_time_since_s == math.inf:
            state = replace(state, on_time_since_s=now_s)
    for _ in range(len(TRANSITIONS)):  # bounded cascade
        ctx = _Ctx(state, inputs, now_s, params)
        fired = None
        for t in _ROWS_BY_NAME[state.mode._name_]:
            hit = t.guard(ctx)
            if hit is not None:
                fired = (t, hit)
                break
        if fired is None:
            break
        t, (reason, detail) = fired
        new = _enter(ctx, t, reason)
        events.append(TransitionEvent(new.entered_s, state.mode, new.mode, reason, detail, t.row))
        state = new
    mode = state.mode
    controller, descends, motors_off = _OUT_BY_NAME[mode._name_]
    descent = params.descent_accel_m_s2 if descends else 0.0
    actions = SupervisorActions(
        mode=mode,
        controller=controller,
        motors_off=motors_off,
        descent_accel_m_s2=descent,
        failed_propellers=state.failed_propellers,
        time_left_s=max(state.deadline_s - now_s, 0.0),
        events=tuple(events),
    )
    return state, actions
