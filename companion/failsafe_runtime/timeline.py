"""The failsafe timeline: transitions as STATUSTEXT-style events, ``failsafe/state`` records, log metadata.

Every supervisor transition (`companion.failsafe.TransitionEvent`) and every other failsafe decision the
runtime takes (detector verdicts, the ground command stream lost and back, motors killed, a landing handed to
the relaxed controller) becomes

- an **event** of source ``failsafe`` through the runtime (`Companion.event`): the flight log's events
  (``meta.events``), Zenoh ``log/event``, the Python log — text ``"failsafe: normal -> emergency_hover: UWB
  positioning lost / estimator unhealthy"`` (`TransitionEvent.text`), MAV_SEVERITY CRITICAL for an emergency
  entry, NOTICE for a hand-back, WARNING otherwise;
- an entry of the **timeline** (``meta.failsafe.timeline`` in the flight log: time, from, to, reason, detail,
  table row) — `uwb-companion fly`'s plot marks these transitions;
- a ``failsafe/state`` `FailsafeRecord` (docs/telemetry.md), published with ``force`` on every change and at
  the telemetry's ``failsafe_hz`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from companion.failsafe import Mode, SupervisorActions, SupervisorState, TransitionEvent
from companion.telemetry import (
    FailsafeController,
    FailsafeMode,
    FailsafeReason,
    FailsafeRecord,
    Severity,
    enum_from_name,
)

__all__ = ["RecordBuilder", "Timeline", "TimelineEntry", "failsafe_record", "severity_of"]

_EMERGENCY = {Mode.EMERGENCY_HOVER, Mode.CRASH_LANDING, Mode.RELAXED_HOVER, Mode.RELAXED_LANDING,
              Mode.MOTORS_OFF}


def severity_of(ev: TransitionEvent) -> Severity:
    """CRITICAL when an emergency state is entered from a normal one, NOTICE for a hand-back, else WARNING."""
    if ev.to_mode is Mode.NORMAL:
        return Severity.NOTICE
    if ev.to_mode in _EMERGENCY and ev.from_mode not in _EMERGENCY:
        return Severity.CRITICAL
    return Severity.WARNING


@dataclass(frozen=True, slots=True)
class TimelineEntry:
    """One timeline entry (vehicle time µs)."""

    t_us: int
    from_mode: str
    to_mode: str
    reason: str
    detail: str
    row: int

    def as_dict(self) -> dict[str, Any]:
        return {"t_us": self.t_us, "from": self.from_mode, "to": self.to_mode, "reason": self.reason,
                "detail": self.detail, "row": self.row}


@dataclass
class Timeline:
    """The transitions so far and the other failsafe notes (both plain data)."""

    transitions: list[TimelineEntry] = field(default_factory=list)
    notes: list[dict[str, Any]] = field(default_factory=list)

    def add(self, ev: TransitionEvent) -> TimelineEntry:
        e = TimelineEntry(round(ev.time_s * 1e6), ev.from_mode.value, ev.to_mode.value,
                          ev.reason.name.lower(),
                          ev.detail, ev.row)
        self.transitions.append(e)
        return e

    def note(self, t_us: int, kind: str, text: str, **extra: Any) -> None:
        self.notes.append({"t_us": int(t_us), "kind": kind, "text": text, **extra})

    def as_dict(self) -> dict[str, Any]:
        return {"timeline": [e.as_dict() for e in self.transitions], "notes": list(self.notes)}


def failsafe_record(t_us: int, state: SupervisorState, actions: SupervisorActions) -> FailsafeRecord:
    """The ``failsafe/state`` record of the supervisor after a tick."""
    return RecordBuilder().record(t_us, state, actions)


class RecordBuilder:
    """`failsafe_record` for a tick stream (500 Hz): the record's enum fields are converted once per supervisor
    state and controller, not on every tick (the same record field by field)."""

    def __init__(self) -> None:
        self._key: tuple[Any, ...] | None = None
        self._fields: tuple[Any, ...] = ()

    def change_key(self, state: SupervisorState, actions: SupervisorActions) -> tuple[Any, ...]:
        """The change key of the record `record` would build (the telemetry publisher's for the failsafe topic:
        mode, reason, controller, motors off, failed propellers), without building it."""
        self._convert(state, actions)
        mode, _since, reason, controller = self._fields
        return (mode, reason, controller, actions.motors_off, actions.failed_propellers)

    def record(self, t_us: int, state: SupervisorState, actions: SupervisorActions) -> FailsafeRecord:
        self._convert(state, actions)
        mode, since_us, reason, controller = self._fields
        return FailsafeRecord(  # positional, in the record's field order (time_us, mode, since_us, ...)
            int(t_us), mode, since_us, reason, controller, actions.time_left_s, actions.descent_accel_m_s2,
            actions.failed_propellers, actions.motors_off)

    def _convert(self, state: SupervisorState, actions: SupervisorActions) -> None:
        key = (state.mode, state.entered_s, state.reason, actions.controller)
        if key != self._key:
            self._key = key
            self._fields = (
                enum_from_name(FailsafeMode, state.mode, FailsafeMode.UNKNOWN), round(state.entered_s * 1e6),
                enum_from_name(FailsafeReason, state.reason, FailsafeReason.UNKNOWN)
                if state.reason is not None else FailsafeReason.NONE,
                enum_from_name(FailsafeController, actions.controller, FailsafeController.UNKNOWN))
