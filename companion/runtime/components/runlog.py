"""`RunLog`: the run's events and counters, one place every component reports to.

An event goes to the run's list (the report), the flight log, telemetry (``events``) and the Python log; a
counter is a named integer in the report's ``counts.runtime``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from companion.runtime.flightlog import FlightRecorder
from companion.telemetry import EventRecord, Severity, TelemetryPublisher

__all__ = ["RunLog"]

log = logging.getLogger("companion.runtime")


class RunLog:
    """Events and counters of one run; ``clock_us`` stamps the events (vehicle time)."""

    def __init__(self, clock_us: Callable[[], int], recorder: FlightRecorder | None) -> None:
        self._clock_us = clock_us
        self._recorder = recorder
        self._publisher: TelemetryPublisher | None = None
        self._events: list[dict[str, Any]] = []
        self._counts: dict[str, int] = {}

    def attach_publisher(self, publisher: TelemetryPublisher | None) -> None:
        """Events go to this publisher from now on (None: no telemetry)."""
        self._publisher = publisher

    @property
    def events(self) -> list[dict[str, Any]]:
        """Every event so far (t_us, source, severity, text); a copy."""
        return list(self._events)

    @property
    def counts(self) -> dict[str, int]:
        """The counters, sorted by name; a copy."""
        return dict(sorted(self._counts.items()))

    def count(self, key: str, n: int = 1) -> None:
        self._counts[key] = self._counts.get(key, 0) + n

    def event(self, source: str, severity: int, text: str) -> None:
        t = self._clock_us()
        self._events.append({"t_us": t, "source": source, "severity": int(severity), "text": text})
        if self._recorder is not None:
            self._recorder.event(t, source, int(severity), text)
        if self._publisher is not None:
            self._publisher.publish_event(EventRecord(t, Severity(int(severity)), source[:32], text[:1024]))
        line = text if text.startswith(f"{source}: ") else f"{source}: {text}"  # "failsafe: ..." texts once
        (log.warning if severity <= Severity.WARNING else log.info)("%s", line)
