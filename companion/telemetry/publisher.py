"""`TelemetryPublisher`: the companion's side of the Zenoh telemetry bus.

It owns the zenoh session and, while open:

* one zenoh publisher per `Topic` under ``<prefix>/<vehicle>/``, each declaring its `ENCODING`, with
  ``CongestionControl.DROP`` and the session's ``wait_before_drop`` set to ``config.drop_wait_us`` (0 by
  default) so a congested link drops at once instead of stalling the caller. ``express`` is off: with it
  every message takes a whole batch of zenoh's two-batch transmit queue and bursts were dropped on this
  machine (0.5–50 % at 1.5 kHz), while batching lost none and was as fast (bench/bench_telemetry.py);
* the liveliness token ``<prefix>/<vehicle>/alive``;
* the queryables ``<prefix>/<vehicle>/status`` (JSON snapshot), ``<prefix>/<vehicle>/param/**`` (get/set of
  a `ParameterRegistry`, if given) and ``<prefix>/<vehicle>/cmd/**`` (async command handlers, if given).

Publishing never blocks the caller
----------------------------------
``publish_*`` is a plain function that never calls zenoh. It applies the topic's rate limit (on the
record's own time stamp, so it is deterministic in lockstep runs), encodes the record with the next
sequence number and appends it to the topic's bounded hand-off queue; the first record queued since the last
flush schedules one flush on the event loop (``loop.call_soon``: a plain callback, no task to wake). When the
queue is full the **oldest** entry is dropped and counted (``dropped``); depth 1 (state, health, setpoint,
vehicle, sched) is "latest wins", the event-like streams keep a few (ranges 32, events 64, trajectory and
failsafe 4) so a burst in one tick is not lost. The flush hands every queued payload to zenoh (``put`` ≈ 1 µs
with DROP) once the publishing callers have returned to the loop. Consumers see drops as gaps in ``seq``.
Calling ``publish_*`` from a thread other than the event loop's is allowed (it is forwarded with
``call_soon_threadsafe``).

Usage (the runtime)::

    async with TelemetryPublisher(cfg, params=registry, commands={"land": land},
                                  on_param_change=apply_param) as tel:
        ... # in the estimator task, every tick (the rate limit decimates):
        tel.publish_state(state_record_from_estimate(est, omega_rad_s=gyro, flags=flags))
        tel.publish_range(RangeRecord(...))                 # every range, after the update
        tel.publish_health(HealthRecord.from_summary(ekf.health()))
        tel.publish_failsafe(...); tel.publish_vehicle(...); tel.publish_setpoint(...)
        tel.publish_trajectory(...)                         # on every new segment
        tel.publish_sched(...); tel.publish_event(...)
        tel.set_status(flight="hover")                      # extra fields of the status snapshot

Rates are in `TelemetryRates`; failsafe and vehicle records are also sent at once when their mode or state
changes. Closing flushes the queues, undeclares the token (monitors see the vehicle disappear) and closes
the session, each step bounded by ``close_timeout_s``.
"""

from __future__ import annotations

import asyncio
import functools
import json
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any

from .config import TelemetryConfig, zenoh_config
from .keys import Topic, alive_key, cmd_key, param_key, status_key, topic_key
from .params import ParameterError, ParameterRegistry, ParamValue
from .records import (
    ENCODING,
    RECORD_VERSION,
    EventRecord,
    FailsafeRecord,
    HealthRecord,
    RangeRecord,
    Record,
    SchedRecord,
    SetpointRecord,
    Severity,
    StateRecord,
    TrajectoryRecord,
    VehicleRecord,
    encode,
    record_to_dict,
    topic_of,
)

__all__ = [
    "TelemetryPublisher",
    "TelemetryError",
    "open_session",
    "CommandError",
    "CommandHandler",
    "TopicStats",
    "QUEUE_DEPTH",
]

#: Hand-off depth per topic (1 = latest wins; larger = keep the newest N, drop the oldest).
QUEUE_DEPTH: dict[Topic, int] = {
    Topic.STATE: 1, Topic.HEALTH: 1, Topic.RANGE: 32, Topic.TRAJECTORY: 4, Topic.SETPOINT: 1,
    Topic.FAILSAFE: 4, Topic.VEHICLE: 1, Topic.SCHED: 1, Topic.EVENT: 64,
}

#: zenoh ``express`` (skip batching) on every publisher; see docs/telemetry.md "Decisions".
EXPRESS = False

#: Drain order (and zenoh priority): safety-relevant streams first.
_ORDER = (Topic.STATE, Topic.FAILSAFE, Topic.VEHICLE, Topic.SETPOINT, Topic.RANGE, Topic.TRAJECTORY,
          Topic.HEALTH, Topic.EVENT, Topic.SCHED)
_HIGH = {Topic.STATE, Topic.FAILSAFE, Topic.VEHICLE, Topic.SETPOINT, Topic.RANGE}

_RATE_FIELD = {Topic.STATE: "state_hz", Topic.SETPOINT: "setpoint_hz", Topic.HEALTH: "health_hz",
               Topic.VEHICLE: "vehicle_hz", Topic.FAILSAFE: "failsafe_hz", Topic.SCHED: "sched_hz"}

#: Records whose change is published at once, whatever the rate limit.
_CHANGE_KEY: dict[Topic, Callable[[Any], object]] = {
    Topic.FAILSAFE: lambda r: (r.mode, r.reason, r.controller, r.motors_off, r.failed_propellers),
    Topic.VEHICLE: lambda r: (r.armed, r.custom_mode, r.landed_state, r.link_state, r.system_status),
}

CommandHandler = Callable[[dict[str, Any]], Awaitable[Any]]
_COMMAND_QUEUE = 8


class TelemetryError(RuntimeError):
    """The telemetry session could not be opened (the message names the endpoints and zenoh's reason)."""


def open_session(config: TelemetryConfig) -> Any:
    """A zenoh session for ``config`` (blocking); zenoh's refusal (a taken port, a bad endpoint) is a
    `TelemetryError` naming the endpoints and zenoh's reason in one line."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(config))
    except zenoh.ZError as err:
        raise TelemetryError(f"cannot open the zenoh session ({_where(config)}): {_first_line(err)}") from None


def _where(c: TelemetryConfig) -> str:
    return f"mode {c.mode}, listen {list(c.listen)}, connect {list(c.connect)}"


class CommandError(Exception):
    """Raised by a command handler to refuse a command; the message is sent back as the error reason."""


@dataclass(slots=True)
class TopicStats:
    """Counters of one topic (owned by the event-loop thread; read anywhere)."""

    offered: int = 0      #: publish calls
    decimated: int = 0    #: skipped by the rate limit
    queued: int = 0       #: encoded and put into the hand-off queue (= sequence numbers used)
    dropped: int = 0      #: overwritten in the hand-off before the flush sent them
    sent: int = 0         #: handed to zenoh
    errors: int = 0       #: zenoh refused the put
    closed: int = 0       #: offered while the publisher was not open
    last_time_us: int | None = None
    max_put_us: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"offered": self.offered, "decimated": self.decimated, "queued": self.queued,
                "dropped": self.dropped, "sent": self.sent, "errors": self.errors, "closed": self.closed,
                "last_time_us": self.last_time_us, "max_put_us": round(self.max_put_us, 1)}


class _Lane:
    __slots__ = ("topic", "key", "queue", "period_us", "next_due_us", "seq", "stats", "last", "pub",
                 "change_key", "last_change")

    def __init__(self, topic: Topic, key: str, depth: int, rate_hz: float) -> None:
        self.topic = topic
        self.key = key
        self.queue: deque[bytes] = deque(maxlen=depth)
        self.period_us = int(round(1e6 / rate_hz)) if rate_hz > 0 else 0
        self.next_due_us: int | None = None
        self.seq = 0
        self.stats = TopicStats()
        self.last: Record | None = None
        self.pub: Any = None
        self.change_key = _CHANGE_KEY.get(topic)
        self.last_change: object = None


def _time_of(rec: Any) -> int:
    t = getattr(rec, "time_us", None)
    return int(t if t is not None else rec.t_start_us)


class TelemetryPublisher:
    """Publishes telemetry records, presence, status, parameters and commands of one vehicle.

    Parameters
    ----------
    config : TelemetryConfig
    params : ParameterRegistry, optional — served under ``param/**``
    commands : mapping of name → ``async def handler(args: dict) -> JSON-able``, optional — ``cmd/<name>``
    on_param_change : ``callback(name, value)``, optional — called on the event loop after a remote set
    clock_us : ``() -> int``, optional — the runtime's clock (µs), stamps the events this class emits
    session : zenoh.Session, optional — use an open session instead of opening one (not closed on exit)
    """

    def __init__(self, config: TelemetryConfig | None = None, *, params: ParameterRegistry | None = None,
                 commands: Mapping[str, CommandHandler] | None = None,
                 on_param_change: Callable[[str, ParamValue], None] | None = None,
                 clock_us: Callable[[], int] | None = None, session: Any = None) -> None:
        self.config = config or TelemetryConfig()
        self.params = params
        self.commands = dict(commands or {})
        self._on_param_change = on_param_change
        self._clock_us = clock_us or (lambda: time.monotonic_ns() // 1000)
        self._external_session = session
        self.session: Any = None
        c = self.config
        self._lanes: dict[Topic, _Lane] = {
            t: _Lane(t, topic_key(c.prefix, c.vehicle, t), QUEUE_DEPTH[t],
                     getattr(c.rates, _RATE_FIELD[t]) if t in _RATE_FIELD else 0.0)
            for t in _ORDER
        }
        self._order = [self._lanes[t] for t in _ORDER]
        self._open = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._flush_handle: asyncio.Handle | None = None  # the flush scheduled by the first record queued
        self._zerror: type[BaseException] = Exception   # zenoh.ZError once open
        self._tg: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._token: Any = None
        self._declared: list[Any] = []
        self._extra: dict[str, Any] = {}
        self._opened_at = 0.0
        self._cmd_queue: asyncio.Queue[tuple[str, dict[str, Any], Any]] | None = None
        self._remove_listener: Callable[[], None] | None = None
        self.query_errors = 0
        self.command_counts: dict[str, int] = {}
        #: threads of blocking zenoh calls (open, close) that outlived their timeout (left as daemons)
        self.stray_threads: list[threading.Thread] = []

    # -- life cycle -------------------------------------------------------------------------------------
    async def __aenter__(self) -> TelemetryPublisher:
        import zenoh

        if self._open:
            raise RuntimeError("TelemetryPublisher is already open")
        c = self.config
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        if self._external_session is not None:
            self.session = self._external_session
        else:
            try:
                async with asyncio.timeout(c.open_timeout_s):
                    self.session = await self._blocking(open_session, c)
            except TimeoutError:
                raise TelemetryError(f"opening the zenoh session ({_where(c)}) timed out after "
                                     f"{c.open_timeout_s:g} s") from None
        try:
            self._declare(zenoh)
        except BaseException:
            await self._close_session()
            raise
        self._zerror = zenoh.ZError
        self._cmd_queue = asyncio.Queue(_COMMAND_QUEUE)
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()
        self._tasks = []
        if self.commands:
            self._tasks.append(self._tg.create_task(self._command_worker(), name="telemetry-commands"))
        self._opened_at = time.monotonic()
        self._open = True
        return self

    def _declare(self, zenoh: Any) -> None:
        c, s = self.config, self.session
        for lane in self._order:
            lane.pub = s.declare_publisher(
                lane.key, encoding=zenoh.Encoding(ENCODING[lane.topic]),
                congestion_control=zenoh.CongestionControl.DROP, express=EXPRESS,
                priority=zenoh.Priority.DATA_HIGH if lane.topic in _HIGH else zenoh.Priority.DATA)
            self._declared.append(lane.pub)
        self._declared.append(s.declare_queryable(status_key(c.prefix, c.vehicle), self._on_status))
        if self.params is not None:
            self._declared.append(s.declare_queryable(param_key(c.prefix, c.vehicle), self._on_param))
            self._remove_listener = self.params.add_listener(self._param_changed_threadsafe)
        if self.commands:
            self._declared.append(s.declare_queryable(cmd_key(c.prefix, c.vehicle), self._on_cmd))
        self._token = s.liveliness().declare_token(alive_key(c.prefix, c.vehicle))

    async def __aexit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        await self.aclose(exc_type, exc, tb)

    async def aclose(self, exc_type: Any = None, exc: Any = None, tb: Any = None) -> None:
        """Flush, stop the tasks, undeclare everything and close the session (bounded by close_timeout_s)."""
        if not self._open:
            return
        self._flush()
        self._open = False
        if self._flush_handle is not None:
            self._flush_handle.cancel()
            self._flush_handle = None
        if self._remove_listener is not None:
            self._remove_listener()
        for t in self._tasks:
            t.cancel()
        tg, self._tg = self._tg, None
        try:
            if tg is not None:
                await tg.__aexit__(exc_type, exc, tb)
        finally:
            self._fail_pending_commands()
            await self._close_session()

    async def _close_session(self) -> None:
        token, declared, self._token, self._declared = self._token, self._declared, None, []
        session = self.session
        own = self._external_session is None

        def shutdown() -> None:
            if token is not None:
                token.undeclare()
            if own and session is not None:
                session.close()
            else:
                for d in declared:
                    d.undeclare()

        try:
            async with asyncio.timeout(self.config.close_timeout_s):
                await self._blocking(shutdown)
        except TimeoutError:
            pass  # the thread is left to finish as a daemon (`stray_threads`); never hang the shutdown
        for lane in self._order:
            lane.pub = None

    async def _blocking(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a blocking zenoh call in a thread of its own and join that thread when the call has returned
        (it is then about to exit). If the awaiting task is cancelled first (a timeout), the thread is left to
        finish as a daemon and counted in `stray_threads` — joining it would hang the caller's shutdown."""
        fut, thread, finished = _start_thread(fn, *args)
        try:
            return await fut
        finally:
            if finished.is_set():
                thread.join()
            else:
                self.stray_threads.append(thread)

    @property
    def is_open(self) -> bool:
        return self._open

    async def serve(self, ready: asyncio.Event | None = None) -> None:
        """Open, set `ready`, stay open until cancelled, then close: the runtime's ``telemetry_pub`` task.

        ``tg.create_task(tel.serve(ready)); await ready.wait()``. Other tasks call
        ``tel.publish_*`` meanwhile (before `ready` they return False and are counted as ``closed``).
        """
        async with self:
            if ready is not None:
                ready.set()
            await asyncio.Event().wait()

    # -- publishing (never blocks) ---------------------------------------------------------------------
    def decimates(self, topic: Topic, t_us: int, change: object = None) -> bool:
        """True if `publish` (not forced) would rate-limit a record of ``topic`` stamped ``t_us`` whose change key
        (a topic with one: the failsafe's and the vehicle's) is ``change``: then it is counted as offered and
        decimated, exactly as `publish` counts it, so a producer far above the topic's rate (the failsafe's 500 Hz
        tick for a 2 Hz topic) need not build the record. False otherwise (build it and `publish` it), and always
        False off the loop's thread."""
        if not self._open or (self._loop_thread is not None and threading.get_ident() != self._loop_thread):
            return False
        lane = self._lanes[topic]
        if lane.change_key is not None and change != lane.last_change:
            return False
        period, nd = lane.period_us, lane.next_due_us
        if not period or nd is None or t_us >= nd or t_us < nd - 2 * period:
            return False
        st = lane.stats
        st.offered += 1
        st.decimated += 1
        return True

    def publish(self, rec: Record, *, force: bool = False) -> bool:
        """Queue any record for its topic. True if accepted (not rate-limited, publisher open).

        `force` bypasses the rate limit (the record is still subject to the hand-off's drop policy).
        """
        if self._loop_thread is not None and threading.get_ident() != self._loop_thread:
            loop = self._loop
            if loop is None or loop.is_closed():
                return False
            loop.call_soon_threadsafe(functools.partial(self.publish, rec, force=force))
            return True
        lane = self._lanes[topic_of(rec)]
        st = lane.stats
        st.offered += 1
        if not self._open:
            st.closed += 1
            return False
        t = _time_of(rec)
        if lane.change_key is not None:
            k = lane.change_key(rec)
            if k != lane.last_change:
                lane.last_change = k
                force = True
        period = lane.period_us
        if period:
            nd = lane.next_due_us
            if force:
                lane.next_due_us = t + period  # periodic copies resume one period after a forced one
            elif nd is None or t >= nd or t < nd - 2 * period:
                lane.next_due_us = nd + period if nd is not None and nd <= t < nd + period else t + period
            else:
                st.decimated += 1
                return False
        payload = encode(rec, lane.seq)
        lane.seq = (lane.seq + 1) & 0xFFFFFFFF
        q = lane.queue
        if len(q) == q.maxlen:
            st.dropped += 1
        q.append(payload)
        st.queued += 1
        st.last_time_us = t
        lane.last = rec
        if self._flush_handle is None and self._loop is not None:
            self._flush_handle = self._loop.call_soon(self._flush_soon)
        return True

    def publish_state(self, rec: StateRecord) -> bool:
        return self.publish(rec)

    def publish_health(self, rec: HealthRecord) -> bool:
        return self.publish(rec)

    def publish_range(self, rec: RangeRecord) -> bool:
        return self.publish(rec)

    def publish_trajectory(self, rec: TrajectoryRecord) -> bool:
        return self.publish(rec)

    def publish_setpoint(self, rec: SetpointRecord) -> bool:
        return self.publish(rec)

    def publish_failsafe(self, rec: FailsafeRecord) -> bool:
        return self.publish(rec)

    def publish_vehicle(self, rec: VehicleRecord) -> bool:
        return self.publish(rec)

    def publish_sched(self, rec: SchedRecord) -> bool:
        return self.publish(rec)

    def publish_event(self, rec: EventRecord) -> bool:
        return self.publish(rec)

    def set_status(self, **fields: Any) -> None:
        """Add or replace JSON-able fields of the status snapshot (``"status"`` object)."""
        self._extra = {**self._extra, **fields}

    # -- flush -----------------------------------------------------------------------------------------
    def _flush_soon(self) -> None:
        self._flush_handle = None
        self._flush()

    def _flush(self) -> None:
        zerror = self._zerror
        perf = time.perf_counter_ns
        for lane in self._order:
            q = lane.queue
            pub = lane.pub
            if pub is None:
                continue
            st = lane.stats
            while q:
                payload = q.popleft()
                t0 = perf()
                try:
                    pub.put(payload)
                except zerror:
                    st.errors += 1
                    continue
                dt = (perf() - t0) * 1e-3
                if dt > st.max_put_us:
                    st.max_put_us = dt
                st.sent += 1

    # -- introspection ---------------------------------------------------------------------------------
    def stats(self) -> dict[str, TopicStats]:
        """Counters per topic (the live objects)."""
        return {lane.topic.value: lane.stats for lane in self._order}

    def pending(self, topic: Topic) -> int:
        """Payloads waiting in the hand-off queue of `topic`."""
        return len(self._lanes[Topic(topic)].queue)

    def has_subscribers(self, topic: Topic) -> bool:
        """Whether zenoh knows a subscriber matching `topic`'s key (False when closed)."""
        pub = self._lanes[Topic(topic)].pub
        if pub is None:
            return False
        m = pub.matching_status
        return bool(getattr(m, "matching", m))

    @property
    def zid(self) -> str:
        return str(self.session.zid()) if self.session is not None else ""

    def status_snapshot(self) -> dict[str, Any]:
        """The JSON object the ``status`` queryable returns (callable from any thread)."""
        c = self.config
        lanes = list(self._order)
        times = [lane.stats.last_time_us for lane in lanes if lane.stats.last_time_us is not None]
        return {
            "v": RECORD_VERSION, "type": "status", "prefix": c.prefix, "vehicle": c.vehicle, "zid": self.zid,
            "open": self._open,
            "uptime_s": round(time.monotonic() - self._opened_at, 3) if self._open else 0.0,
            "time_us": max(times) if times else None,
            "topics": {lane.topic.value: lane.stats.as_dict() for lane in lanes},
            "last": {lane.topic.value: record_to_dict(lane.last) for lane in lanes
                     if lane.last is not None and lane.topic is not Topic.EVENT},
            "params": len(self.params) if self.params is not None else 0,
            "commands": sorted(self.commands),
            "status": dict(self._extra),
        }

    # -- queryables (zenoh threads) --------------------------------------------------------------------
    def _on_status(self, query: Any) -> None:
        try:
            body = json.dumps(self.status_snapshot(), allow_nan=False)
        except (TypeError, ValueError) as err:
            self.query_errors += 1
            _reply_err(query, {"error": f"status not serialisable: {err}"})
            return
        _reply(query, status_key(self.config.prefix, self.config.vehicle), body)

    def _on_param(self, query: Any) -> None:
        import zenoh

        reg = self.params
        c = self.config
        assert reg is not None
        base = param_key(c.prefix, c.vehicle, "")
        key = str(query.key_expr)
        name = key[len(base):] if key.startswith(base) else ""
        try:
            value, is_set = _query_value(query)
        except ValueError as err:
            _reply_err(query, {"name": name, "error": str(err)})
            return
        if not is_set:
            ke = zenoh.KeyExpr(key)
            names = [n for n in reg.names() if ke.intersects(param_key(c.prefix, c.vehicle, n))]
            if not names:
                _reply_err(query, {"name": name, "error": "no parameter matches"})
                return
            for n in names:
                _reply(query, param_key(c.prefix, c.vehicle, n), json.dumps(reg.describe(n)))
            return
        if not name or any(ch in name for ch in "*$"):
            _reply_err(query, {"name": name, "value": value, "error": "a set needs one parameter name"})
            return
        try:
            v = reg.set(name, value)
        except ParameterError as err:
            _reply_err(query, {"name": name, "value": value, "error": err.reason})
            return
        _reply(query, key, json.dumps({**reg.describe(name), "value": v, "ok": True}))

    def _param_changed_threadsafe(self, name: str, value: ParamValue) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(self._param_changed, name, value)
        except RuntimeError:
            pass  # loop shutting down

    def _param_changed(self, name: str, value: ParamValue) -> None:
        self.publish_event(EventRecord(int(self._clock_us()), Severity.INFO, "param", f"{name} = {value!r}"))
        if self._on_param_change is not None:
            self._on_param_change(name, value)

    def _on_cmd(self, query: Any) -> None:
        c = self.config
        base = cmd_key(c.prefix, c.vehicle, "")
        key = str(query.key_expr)
        name = key[len(base):] if key.startswith(base) else ""
        if name not in self.commands:
            _reply_err(query, {"command": name, "error": "unknown command",
                               "commands": sorted(self.commands)})
            return
        try:
            args, _ = _query_value(query)
        except ValueError as err:
            _reply_err(query, {"command": name, "error": str(err)})
            return
        if args is None:
            args = {}
        if not isinstance(args, dict):
            _reply_err(query, {"command": name, "error": "arguments must be a JSON object"})
            return
        loop = self._loop
        try:
            if loop is None or not self._open:
                raise RuntimeError
            loop.call_soon_threadsafe(self._enqueue_cmd, name, args, query)
        except RuntimeError:
            _reply_err(query, {"command": name, "error": "telemetry is shutting down"})

    def _enqueue_cmd(self, name: str, args: dict[str, Any], query: Any) -> None:
        q = self._cmd_queue
        if q is None or not self._open:
            _reply_err(query, {"command": name, "error": "telemetry is shutting down"})
            return
        try:
            q.put_nowait((name, args, query))
        except asyncio.QueueFull:
            _reply_err(query, {"command": name, "error": f"busy: {q.maxsize} commands pending"})

    async def _command_worker(self) -> None:
        q = self._cmd_queue
        assert q is not None
        while True:
            name, args, query = await q.get()
            self.command_counts[name] = self.command_counts.get(name, 0) + 1
            try:
                async with asyncio.timeout(self.config.command_timeout_s):
                    result = await self.commands[name](args)
            except TimeoutError:
                _reply_err(query, {"command": name, "error": f"timed out after "
                                                            f"{self.config.command_timeout_s:g} s"})
            except CommandError as err:
                _reply_err(query, {"command": name, "error": str(err)})
            except BaseException as err:
                _reply_err(query, {"command": name, "error": f"{type(err).__name__}: {err}"})
                raise
            else:
                try:
                    body = json.dumps({"command": name, "ok": True, "result": result}, allow_nan=False)
                except (TypeError, ValueError) as err:
                    _reply_err(query, {"command": name, "error": f"result not serialisable: {err}"})
                else:
                    _reply(query, str(query.key_expr), body)
            finally:
                del query

    def _fail_pending_commands(self) -> None:
        q = self._cmd_queue
        while q is not None and not q.empty():
            name, _, query = q.get_nowait()
            _reply_err(query, {"command": name, "error": "telemetry is shutting down"})


# -- helpers ---------------------------------------------------------------------------------------------

def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.split(" at /")[0].splitlines()[0] if text else type(err).__name__


def _query_value(query: Any) -> tuple[Any, bool]:
    """(value, given): the JSON payload of a query, else its ``value=`` selector parameter, else none."""
    payload = query.payload
    raw: str | None = None
    if payload is not None and len(payload) > 0:
        raw = payload.to_bytes().decode("utf-8", errors="replace")
    else:
        p = query.parameters.get("value")
        if p is not None:
            raw = p
    if raw is None:
        return None, False
    try:
        return json.loads(raw), True
    except json.JSONDecodeError:
        if query.payload is None or len(query.payload) == 0:
            return raw, True  # ?value=hover : a bare string from the selector
        raise ValueError(f"payload is not JSON: {raw[:40]!r}") from None


def _reply(query: Any, key: str, body: str) -> None:
    import zenoh

    try:
        query.reply(key, body, encoding=zenoh.Encoding.APPLICATION_JSON)
    except zenoh.ZError:
        pass  # the querier is gone or the session closing: nothing to tell


def _reply_err(query: Any, obj: dict[str, Any]) -> None:
    import zenoh

    try:
        query.reply_err(json.dumps(obj, default=str), encoding=zenoh.Encoding.APPLICATION_JSON)
    except zenoh.ZError:
        pass


def _start_thread(fn: Callable[..., Any], *args: Any
                  ) -> tuple[asyncio.Future[Any], threading.Thread, threading.Event]:
    """Start ``fn(*args)`` in a daemon thread: (future resolved on the running loop, the thread, an event set
    when ``fn`` has returned)."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[Any] = loop.create_future()
    finished = threading.Event()

    def settle(ok: bool, value: Any) -> None:
        if not fut.done():
            if ok:
                fut.set_result(value)
            else:
                fut.set_exception(value)

    def run() -> None:
        try:
            result = fn(*args)
        except BaseException as err:  # delivered to the awaiting task
            ok, value = False, err
        else:
            ok, value = True, result
        finished.set()
        try:
            loop.call_soon_threadsafe(settle, ok, value)
        except RuntimeError:
            pass  # loop closed: nobody is waiting

    thread = threading.Thread(target=run, name=f"telemetry-{getattr(fn, '__name__', 'call')}", daemon=True)
    thread.start()
    return fut, thread, finished
