"""`RecordBuilder.record` builds the ``failsafe/state`` record positionally (500 Hz): every field lands by name
where the supervisor's state and actions put it, for a timed descent with failed propellers."""

from __future__ import annotations

import dataclasses

from companion.failsafe.supervisor import Controller, Mode, Reason, SupervisorActions, SupervisorState
from companion.failsafe_runtime.timeline import RecordBuilder
from companion.telemetry import FailsafeController, FailsafeMode, FailsafeReason
from companion.telemetry.records import FailsafeRecord


def test_record_fields_by_name() -> None:
    assert [f.name for f in dataclasses.fields(FailsafeRecord)] == [
        "time_us", "mode", "since_us", "reason", "controller", "time_left_s", "descent_accel_m_s2",
        "failed_propellers", "motors_off"]
    state = SupervisorState(mode=Mode.RELAXED_LANDING, entered_s=12.5, deadline_s=14.0, reason=Reason.POSITIONING_LOST,
                            failed_propellers=frozenset({2}))
    act = SupervisorActions(mode=Mode.RELAXED_LANDING, controller=Controller.RELAXED_DESCENT, motors_off=False,
                            descent_accel_m_s2=1.0, failed_propellers=frozenset({2}), time_left_s=0.75, events=())
    r = RecordBuilder().record(13_250_000, state, act)
    assert r == FailsafeRecord(time_us=13_250_000, mode=FailsafeMode.RELAXED_LANDING, since_us=12_500_000,
                               reason=FailsafeReason.POSITIONING_LOST, controller=FailsafeController.RELAXED_DESCENT,
                               time_left_s=0.75, descent_accel_m_s2=1.0, failed_propellers=frozenset({2}),
                               motors_off=False)
