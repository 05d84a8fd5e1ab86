"""Consumer helpers: subscribe to one or many vehicles, decode every sample, track presence.

* `FleetState` — a plain, thread-safe model of what was received per vehicle (last record per topic,
  counts, sequence gaps, receive rates, decode errors, presence, last status snapshot). No zenoh in it:
  feed it `Decoded` records (or raw ``key, payload``) and render it; the monitor's view is a pure function
  of it, so it is tested from recorded records.
* `TelemetrySubscriber` — declares the zenoh subscribers (``<prefix>/<vehicle|*>/**``), the liveliness
  subscriber (``<prefix>/<vehicle|*>/alive``, with history so already-present vehicles are reported) and
  offers the queries (status, parameters, commands). Callbacks run on zenoh threads and only update the
  model under its lock (and call the optional ``on_message``); `asyncio_queue` bridges decoded records
  into an event loop through a bounded drop-oldest queue.

Loss accounting: ``lost`` is the sum of gaps in ``seq`` between consecutive records of a topic (the
publisher numbers every record it accepts, so its own hand-off drops show up here too). A ``seq`` that
goes backwards is counted as a publisher restart, not as loss.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from .keys import KeyExprError, Topic, alive_key, cmd_key, param_key, parse_key, status_key
from .records import (
    Decoded,
    DecodeError,
    EventRecord,
    RangeRecord,
    Record,
    decode,
    record_to_dict,
)

__all__ = [
    "FleetState", "VehicleView", "TopicView", "TelemetrySubscriber", "QueryError", "RATE_WINDOW_S",
    "open_session",
]

#: Receive rates are measured over this window, s.
RATE_WINDOW_S = 2.0


class QueryError(RuntimeError):
    """A status/param/cmd query got an error reply (``reply``: the decoded JSON) or no reply at all."""

    def __init__(self, message: str, reply: Any = None) -> None:
        super().__init__(message)
        self.reply = reply


@dataclass(slots=True)
class TopicView:
    """What was received on one topic of one vehicle."""

    count: int = 0
    lost: int = 0
    restarts: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    last_rx_s: float | None = None
    rx_s: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    def add(self, seq: int, now_s: float) -> None:
        if self.last_seq is not None:
            gap = (seq - self.last_seq) & 0xFFFFFFFF
            if gap == 0 or gap > 0x7FFFFFFF:
                self.restarts += 1  # duplicate or backwards: the publisher restarted
            else:
                self.lost += gap - 1
        else:
            self.first_seq = seq
        self.last_seq = seq
        self.count += 1
        self.last_rx_s = now_s
        self.rx_s.append(now_s)

    def rate_hz(self, now_s: float, window_s: float = RATE_WINDOW_S) -> float:
        """Receive rate over the last `window_s` (0 when fewer than two samples in it)."""
        n, first = 0, None
        for t in reversed(self.rx_s):
            if t < now_s - window_s:
                break
            n += 1
            first = t
        if n < 2 or first is None or self.last_rx_s is None or self.last_rx_s <= first:
            return 0.0
        return (n - 1) / (self.last_rx_s - first)

    @property
    def loss_ratio(self) -> float:
        """lost / (received + lost)."""
        total = self.count + self.lost
        return self.lost / total if total else 0.0


@dataclass(slots=True)
class VehicleView:
    """Everything known about one vehicle."""

    vehicle: str
    prefix: str = ""
    alive: bool | None = None          #: None: no liveliness information yet
    alive_changed_s: float | None = None
    appeared: int = 0
    disappeared: int = 0
    last: dict[Topic, Record] = field(default_factory=dict)
    topics: dict[Topic, TopicView] = field(default_factory=dict)
    anchors: dict[int, RangeRecord] = field(default_factory=dict)
    events: deque[EventRecord] = field(default_factory=lambda: deque(maxlen=8))
    decode_errors: int = 0
    last_error: str = ""
    status: dict[str, Any] | None = None
    status_rx_s: float | None = None
    last_rx_s: float | None = None

    def topic(self, t: Topic) -> TopicView:
        v = self.topics.get(t)
        if v is None:
            v = self.topics[t] = TopicView()
        return v

    def age_s(self, now_s: float) -> float | None:
        """Time since anything was last received from this vehicle."""
        return None if self.last_rx_s is None else max(0.0, now_s - self.last_rx_s)


class FleetState:
    """Per-vehicle model of the received telemetry. All methods are thread-safe (one lock)."""

    def __init__(self, vehicles: Iterable[str] | None = None) -> None:
        self.lock = threading.RLock()
        self.vehicles: dict[str, VehicleView] = {}
        self.only = set(vehicles) if vehicles else None
        self.unknown_keys = 0
        self.received = 0

    def view(self, vehicle: str, prefix: str = "") -> VehicleView:
        with self.lock:
            v = self.vehicles.get(vehicle)
            if v is None:
                v = self.vehicles[vehicle] = VehicleView(vehicle, prefix)
            return v

    def _wanted(self, vehicle: str) -> bool:
        return self.only is None or vehicle in self.only

    def on_sample(self, key: str, payload: Any, now_s: float) -> Decoded | None:
        """Decode and record one sample; decode errors are counted on the vehicle (never raised)."""
        try:
            d = decode(key, payload)
        except DecodeError as err:
            with self.lock:
                try:
                    parts = parse_key(key)
                except KeyExprError:
                    self.unknown_keys += 1
                    return None
                if not self._wanted(parts.vehicle):
                    return None
                v = self.view(parts.vehicle, parts.prefix)
                v.decode_errors += 1
                v.last_error = str(err)
            return None
        self.on_decoded(d, now_s)
        return d

    def on_decoded(self, d: Decoded, now_s: float) -> None:
        with self.lock:
            if not self._wanted(d.vehicle):
                return
            self.received += 1
            v = self.view(d.vehicle, d.prefix)
            v.topic(d.topic).add(d.seq, now_s)
            v.last[d.topic] = d.record
            v.last_rx_s = now_s if v.last_rx_s is None else max(v.last_rx_s, now_s)
            if d.topic is Topic.RANGE:
                v.anchors[d.record.anchor_id] = d.record  # type: ignore[union-attr]
            elif d.topic is Topic.EVENT:
                v.events.append(d.record)  # type: ignore[arg-type]

    def on_liveliness(self, vehicle: str, alive: bool, now_s: float, prefix: str = "") -> None:
        with self.lock:
            if not self._wanted(vehicle):
                return
            v = self.view(vehicle, prefix)
            if v.alive is not alive:
                if alive:
                    v.appeared += 1
                else:
                    v.disappeared += 1
                v.alive_changed_s = now_s
            v.alive = alive

    def on_status(self, vehicle: str, status: dict[str, Any], now_s: float, prefix: str = "") -> None:
        with self.lock:
            if not self._wanted(vehicle):
                return
            v = self.view(vehicle, prefix)
            v.status = status
            v.status_rx_s = now_s

    def summary(self, now_s: float) -> dict[str, Any]:
        """JSON-able per-vehicle statistics (what ``uwb-monitor --json`` prints)."""
        with self.lock:
            out: dict[str, Any] = {}
            for name, v in sorted(self.vehicles.items()):
                out[name] = {
                    "prefix": v.prefix, "alive": v.alive, "appeared": v.appeared,
                    "disappeared": v.disappeared,
                    "decode_errors": v.decode_errors, "last_error": v.last_error,
                    "age_s": v.age_s(now_s),
                    "topics": {t.value: {"count": tv.count, "lost": tv.lost, "restarts": tv.restarts,
                                         "first_seq": tv.first_seq, "last_seq": tv.last_seq,
                                         "rate_hz": round(tv.rate_hz(now_s), 3),
                                         "loss_ratio": tv.loss_ratio}
                               for t, tv in v.topics.items()},
                    "last": {t.value: record_to_dict(r) for t, r in v.last.items()},
                }
            return out


class TelemetrySubscriber:
    """Subscribes to the telemetry of one, several or all vehicles under a prefix.

    Parameters
    ----------
    session : zenoh.Session — open session (see `open_session`)
    prefix : str
    vehicles : iterable of str, optional — default: every vehicle (``*``)
    fleet : FleetState, optional — the model to update (a new one by default)
    on_message : ``callback(Decoded)``, optional — called on a zenoh thread after the model update
    clock : ``() -> float`` — receive-time clock, s (default `time.monotonic`)
    """

    def __init__(self, session: Any, *, prefix: str = "uwb", vehicles: Iterable[str] | None = None,
                 fleet: FleetState | None = None, on_message: Callable[[Decoded], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.session = session
        self.prefix = prefix
        self.vehicles = list(vehicles) if vehicles else []
        self.fleet = fleet if fleet is not None else FleetState(self.vehicles or None)
        self.on_message = on_message
        self.clock = clock
        self._subs: list[Any] = []
        self._bridges: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue[Decoded], list[int]]] = []

    # -- life cycle -------------------------------------------------------------------------------------
    def start(self) -> TelemetrySubscriber:
        sel = self.vehicles or ["*"]
        for v in sel:
            self._subs.append(self.session.declare_subscriber(f"{self.prefix}/{v}/**", self._on_sample))
            self._subs.append(self.session.liveliness().declare_subscriber(
                alive_key(self.prefix, v), self._on_alive, history=True))
        return self

    def close(self) -> None:
        """Undeclare every subscriber and drop the asyncio bridges (no callback reaches a queue after this)."""
        subs, self._subs = self._subs, []
        self._bridges = []
        for s in subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - the session may already be closed; undeclare is then a no-op
                pass

    def __enter__(self) -> TelemetrySubscriber:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- callbacks (zenoh threads) ---------------------------------------------------------------------
    def _on_sample(self, sample: Any) -> None:
        d = self.fleet.on_sample(str(sample.key_expr), sample.payload.to_bytes(), self.clock())
        if d is None:
            return
        if self.on_message is not None:
            self.on_message(d)
        for loop, q, dropped in self._bridges:
            try:
                loop.call_soon_threadsafe(_offer, q, d, dropped)
            except RuntimeError:
                pass  # loop closed

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        try:
            parts = parse_key(str(sample.key_expr))
        except KeyExprError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        self.fleet.on_liveliness(parts.vehicle, alive, self.clock(), parts.prefix)

    # -- asyncio bridge --------------------------------------------------------------------------------
    def asyncio_queue(self, maxsize: int = 256) -> tuple[asyncio.Queue[Decoded], list[int]]:
        """A bounded queue of decoded records on the running loop, and a one-element drop counter.

        When the queue is full the oldest record is dropped (and counted), so a slow consumer never
        stalls zenoh's threads.
        """
        loop = asyncio.get_running_loop()
        q: asyncio.Queue[Decoded] = asyncio.Queue(maxsize)
        dropped = [0]
        self._bridges.append((loop, q, dropped))
        return q, dropped

    # -- queries ---------------------------------------------------------------------------------------
    def _get(self, selector: str, payload: Any, timeout_s: float) -> list[tuple[str, Any, bool]]:
        out = []
        for r in self.session.get(selector, payload=payload, timeout=timeout_s):
            if r.ok is not None:
                out.append((str(r.ok.key_expr), _json(r.ok.payload.to_bytes()), True))
            else:
                out.append(("", _json(r.err.payload.to_bytes()), False))
        return out

    def query_status(self, timeout_s: float = 1.0) -> dict[str, dict[str, Any]]:
        """Status snapshots of the selected vehicles (also stored in the model), by vehicle id."""
        out: dict[str, dict[str, Any]] = {}
        for v in self.vehicles or ["*"]:
            for key, obj, ok in self._get(status_key(self.prefix, v), None, timeout_s):
                if not ok or not isinstance(obj, dict):
                    continue
                try:
                    parts = parse_key(key)
                except KeyExprError:
                    continue
                out[parts.vehicle] = obj
                self.fleet.on_status(parts.vehicle, obj, self.clock(), parts.prefix)
        return out

    def query_alive(self, timeout_s: float = 1.0) -> list[str]:
        """Vehicle ids whose liveliness token is currently present."""
        found = []
        for v in self.vehicles or ["*"]:
            for r in self.session.liveliness().get(alive_key(self.prefix, v), timeout=timeout_s):
                if r.ok is not None:
                    try:
                        found.append(parse_key(str(r.ok.key_expr)).vehicle)
                    except KeyExprError:
                        pass
        return sorted(set(found))

    def get_params(self, vehicle: str, name: str = "**", timeout_s: float = 1.0) -> dict[str, dict[str, Any]]:
        """Parameter descriptions (``value``, ``default``, ``unit``, ...) by name."""
        base = param_key(self.prefix, vehicle, "")
        out = {}
        for key, obj, ok in self._get(param_key(self.prefix, vehicle, name), None, timeout_s):
            if not ok:
                raise QueryError(f"get {name}: {_reason(obj)}", obj)
            out[key[len(base):]] = obj
        return out

    def set_param(self, vehicle: str, name: str, value: Any, timeout_s: float = 1.0) -> dict[str, Any]:
        """Set one parameter; returns the reply or raises `QueryError` with the refusal reason."""
        replies = self._get(param_key(self.prefix, vehicle, name), json.dumps(value), timeout_s)
        return _single(replies, f"set {name} = {value!r}")

    def command(self, vehicle: str, name: str, args: dict[str, Any] | None = None,
                timeout_s: float = 5.0) -> dict[str, Any]:
        """Run a command on the vehicle; returns the reply or raises `QueryError`."""
        replies = self._get(cmd_key(self.prefix, vehicle, name), json.dumps(args or {}), timeout_s)
        return _single(replies, f"command {name}")


def _offer(q: asyncio.Queue[Decoded], d: Decoded, dropped: list[int]) -> None:
    if q.full():
        q.get_nowait()
        dropped[0] += 1
    q.put_nowait(d)


def _json(b: bytes) -> Any:
    try:
        return json.loads(b.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return {"error": b.decode("utf-8", errors="replace")}


def _reason(obj: Any) -> str:
    return str(obj.get("error", obj)) if isinstance(obj, dict) else str(obj)


def _single(replies: list[tuple[str, Any, bool]], what: str) -> dict[str, Any]:
    if not replies:
        raise QueryError(f"{what}: no reply (vehicle absent or query timed out)")
    _, obj, ok = replies[0]
    if not ok:
        raise QueryError(f"{what}: refused: {_reason(obj)}", obj)
    return obj  # type: ignore[no-any-return]


def open_session(config: Any, *, listen: tuple[str, ...] | None = ()) -> Any:
    """Open a zenoh session for a consumer from a `TelemetryConfig` (no listening by default)."""
    import zenoh

    from .config import zenoh_config

    return zenoh.open(zenoh_config(config, listen=listen))
