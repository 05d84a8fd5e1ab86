"""The failsafe's "armed" event in the flight log is the same for the same configuration, however long the
relaxed-hover table took to build (its wall time goes to the process log only): a seed's flight log is the same
in a fresh process (the table built) and in a later flight of the same process (the table cached)."""

from __future__ import annotations

import logging

from fake_runtime import FakeCompanion

from companion.failsafe import hummingbird
from companion.failsafe_runtime import FailsafeConfig, FailsafeTask


def _armed_event(slow_s: float, monkeypatch) -> str:
    import companion.failsafe_runtime.task as task_mod

    clock = iter([100.0, 100.0 + slow_s] + [200.0] * 50)
    monkeypatch.setattr(task_mod.time, "perf_counter", lambda: next(clock))
    comp = FakeCompanion(telemetry=True)
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird()))
    fs.attach(comp)
    monkeypatch.undo()
    armed = [text for (_t, _src, _sev, text) in comp.events if text.startswith("failsafe armed")]
    assert len(armed) == 1
    return armed[0]


def test_the_armed_event_does_not_carry_the_table_build_time(monkeypatch, caplog):
    with caplog.at_level(logging.DEBUG, logger="companion.failsafe"):
        slow = _armed_event(2.7, monkeypatch)       # a cold first build in a fresh process
        fast = _armed_event(0.0, monkeypatch)       # the cached table of a later flight
    assert "relaxed-hover table for" in slow and "flyable failure sets" in slow
    assert slow == fast
    assert any("ready in 2.7 s" in r.getMessage() for r in caplog.records)   # the time is still said, in the log
