"""Stream requests and rate verification (sans-I/O).

:class:`StreamManager` keeps the message rates the companion wants from the vehicle:

- each requested stream gets a ``MAV_CMD_SET_MESSAGE_INTERVAL`` (param1 msgid, param2 interval µs; a rate of
  0 Hz asks for the stream to stop, interval −1) whenever the vehicle (re)connects. A request that timed out
  is sent again after ``STREAM_RETRY_INTERVAL_US`` until it is ACKed; an ACK other than ACCEPTED marks it
  REFUSED;
- every tracked message (requested, or merely *expected* such as the event-driven UWB_RANGE) has its arrivals
  counted over a sliding window of ``RATE_WINDOW_US``. Once the window after acceptance is full, the measured
  rate is compared with the requested one: ``|measured − requested| ≤ max(tolerance · requested, 1.5/window)``
  (the absolute term is ±1.5 messages per window, the quantisation of a count). A verdict that turns bad, and
  one that recovers, produces a :class:`RateWarning`; a stream that stays off is requested again at most every
  ``STREAM_REREQUEST_INTERVAL_US`` (another client may have changed it on the vehicle).

Arrival times are the caller's receive times (µs), so the measured rate is what the companion actually gets.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from companion.link import constants as C
from companion.link.messages import CommandOutcome, RateWarning, StreamRate, StreamState
from uwbproto.framing import SPEC_BY_NAME
from uwbproto.mavlink import MavResult


def _check_names(rates: Mapping[str, float], what: str) -> dict[str, float]:
    out = {}
    for name, hz in rates.items():
        if name not in SPEC_BY_NAME:
            raise ValueError(f"{what}: unknown MAVLink message {name!r} (not in the project dialect)")
        if not (isinstance(hz, (int, float)) and math.isfinite(hz) and hz >= 0):
            raise ValueError(f"{what}: rate of {name} must be a finite number of Hz >= 0, got {hz!r}")
        out[name] = float(hz)
    return out


@dataclass(slots=True)
class _Tracked:
    name: str
    hz: float
    requested: bool
    state: StreamState
    arrivals: collections.deque[int] = field(default_factory=collections.deque)
    accepted_us: int | None = None
    last_request_us: int | None = None
    due_us: int | None = None  # when to (re)send the request
    token: int | None = None
    ok: bool | None = None


class StreamManager:
    """See the module docstring. ``requested``/``expected``: message name -> rate in Hz."""

    def __init__(self, requested: Mapping[str, float], expected: Mapping[str, float] | None = None, *,
                 window_us: int = C.RATE_WINDOW_US, tolerance: float = C.RATE_TOLERANCE,
                 check_interval_us: int = C.RATE_CHECK_INTERVAL_US,
                 retry_interval_us: int = C.STREAM_RETRY_INTERVAL_US,
                 rerequest_interval_us: int = C.STREAM_REREQUEST_INTERVAL_US) -> None:
        req = _check_names(requested, "stream_rates_hz")
        exp = _check_names(expected or {}, "expected_rates_hz")
        if window_us <= 0 or not (0 < tolerance < 1):
            raise ValueError(f"rate window must be > 0 µs and tolerance in (0, 1), "
                             f"got {window_us}, {tolerance}")
        self.window_us = int(window_us)
        self.tolerance = float(tolerance)
        self.check_interval_us = int(check_interval_us)
        self.retry_interval_us = int(retry_interval_us)
        self.rerequest_interval_us = int(rerequest_interval_us)
        self._tracked: dict[str, _Tracked] = {}
        for name, hz in exp.items():
            self._tracked[name] = _Tracked(name, hz, False, StreamState.EXPECTED)
        for name, hz in req.items():
            self._tracked[name] = _Tracked(name, hz, True, StreamState.PENDING)
        self._by_msgid = {SPEC_BY_NAME[n].msgid: t for n, t in self._tracked.items()}
        self._by_token: dict[int, _Tracked] = {}
        self._next_check_us: int | None = None

    # ------------------------------------------------------------------------------------------ queries
    def expected_hz(self, msgid: int) -> float | None:
        """The rate a message should arrive at (requested or expected), None if not tracked."""
        t = self._by_msgid.get(msgid)
        return t.hz if t is not None else None

    def tracks(self, msgid: int) -> bool:
        return msgid in self._by_msgid

    def arrivals(self, msgid: int) -> collections.deque[int] | None:
        """The arrival-time deque of a tracked message, for a caller that appends to it directly (and prunes
        entries older than ``window_us``, as :meth:`on_arrival` does); None if not tracked."""
        t = self._by_msgid.get(msgid)
        return t.arrivals if t is not None else None

    def rates(self, now_us: int) -> dict[str, StreamRate]:
        """Requested/expected vs measured rate of every tracked message."""
        return {name: self._rate(t, now_us) for name, t in self._tracked.items()}

    def next_deadline_us(self) -> int | None:
        times = [t.due_us for t in self._tracked.values() if t.due_us is not None]
        if self._next_check_us is not None:
            times.append(self._next_check_us)
        return min(times) if times else None

    # ------------------------------------------------------------------------------------------ events
    def on_arrival(self, msgid: int, now_us: int) -> None:
        """One valid frame of a tracked message arrived (call only when :meth:`tracks`)."""
        t = self._by_msgid[msgid]
        arr = t.arrivals
        arr.append(now_us)
        limit = now_us - self.window_us
        while arr[0] <= limit:
            arr.popleft()

    def on_connected(self, now_us: int) -> None:
        """The vehicle (re)appeared: request every stream again, restart the verification windows."""
        for t in self._tracked.values():
            t.ok = None
            t.arrivals.clear()
            if t.requested:
                t.state = StreamState.PENDING
                t.accepted_us = None
                t.due_us = now_us
                t.token = None
            else:
                t.accepted_us = now_us
        self._next_check_us = now_us + self.check_interval_us

    def on_lost(self) -> list[int]:
        """The vehicle went away: stop requesting until it is back; returns the tokens of requests in flight
        (the caller cancels them)."""
        tokens = []
        for t in self._tracked.values():
            t.due_us = None
            if t.token is not None:
                tokens.append(t.token)
                self._by_token.pop(t.token, None)
                t.token = None
        self._next_check_us = None
        return tokens

    def due_requests(self, now_us: int) -> list[tuple[str, int, float]]:
        """Requests to submit now: ``(name, msgid, interval_us)`` (interval −1 = stop the stream)."""
        out = []
        for t in self._tracked.values():
            if t.requested and t.due_us is not None and t.due_us <= now_us and t.token is None:
                t.due_us = None
                t.last_request_us = now_us
                interval = -1.0 if t.hz == 0 else 1e6 / t.hz
                out.append((t.name, SPEC_BY_NAME[t.name].msgid, interval))
        return out

    def request_submitted(self, name: str, token: int) -> None:
        t = self._tracked[name]
        t.token = token
        self._by_token[token] = t

    def on_outcome(self, outcome: CommandOutcome, now_us: int) -> bool:
        """Outcome of a SET_MESSAGE_INTERVAL; returns False if it was not one of ours."""
        t = self._by_token.pop(outcome.token, None)
        if t is None:
            return False
        t.token = None
        if outcome.result == MavResult.ACCEPTED:
            t.state = StreamState.ACCEPTED
            t.accepted_us = now_us
            t.arrivals.clear()
        elif outcome.result == MavResult.TIMEOUT:
            t.due_us = now_us + self.retry_interval_us
        else:
            t.state = StreamState.REFUSED
        return True

    def on_tick(self, now_us: int) -> list[object]:
        """Rate verdicts due at ``now_us``: a :class:`RateWarning` when a verdict turns bad and when it
        recovers."""
        if self._next_check_us is None or now_us < self._next_check_us:
            return []
        self._next_check_us = now_us + self.check_interval_us
        out: list[object] = []
        for t in self._tracked.values():
            rate = self._rate(t, now_us)
            if rate.ok is None:
                continue
            if (rate.ok is False and t.ok is not False) or (rate.ok is True and t.ok is False):
                out.append(RateWarning(now_us, rate))
            t.ok = rate.ok
            # a rate that stays off is requested again now and then (another client may have changed it)
            if (not rate.ok and t.requested and t.token is None and t.due_us is None
                    and (t.last_request_us is None
                         or now_us - t.last_request_us >= self.rerequest_interval_us)):
                t.due_us = now_us
        return out

    # ------------------------------------------------------------------------------------------ internal
    def _rate(self, t: _Tracked, now_us: int) -> StreamRate:
        limit = now_us - self.window_us
        arr = t.arrivals
        while arr and arr[0] <= limit:
            arr.popleft()
        window_s = self.window_us / 1e6
        measured = len(arr) / window_s
        verdict: bool | None = None
        settled = (t.accepted_us is not None and now_us - t.accepted_us >= self.window_us
                   and t.state in (StreamState.ACCEPTED, StreamState.EXPECTED))
        if settled:
            allowed = max(self.tolerance * t.hz, 1.5 / window_s)
            verdict = abs(measured - t.hz) <= allowed
        return StreamRate(t.name, t.hz, measured, t.state, verdict, window_s)
