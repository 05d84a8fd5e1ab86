"""A live Foxglove stream of the companion's flight-log channels (``uwb-companion fly --foxglove[=PORT]``).

The Foxglove SDK's WebSocket server (``foxglove-sdk``; loopback only, off by default) with the channels of the
MCAP flight log, fed while the flight runs: the same topics and the same schemas (``uwbproto.mcap_log`` is the
one copy of the Foxglove well-known schemas, the flight-log format module gives the raw channels), so a layout
made on a log works live and the other way round:

- raw channels (``/estimate``, ``/setpoint``, ``/truth``, ``/odometry``, ``/vehicle``, ``/health``): one JSON
  message per record, fields as in the log;
- views: ``/estimate/pose``, ``/truth/pose``, ``/setpoint/pose`` (``foxglove.PoseInFrame``), ``/tf``
  (``foxglove.FrameTransform`` ``world`` → ``estimate`` / ``base_link``) at most :data:`LIVE_VIEW_HZ` of vehicle
  time each; ``/anchors`` (``foxglove.SceneUpdate``, re-sent every second so a client that joins late sees them);
  ``/events`` (``foxglove.Log``).

`LiveRecorder` wraps the run's flight recorder: each record goes to the recorder and to the stream, everything
else (``meta``, ``save``, ...) is the recorder's. Timestamps are vehicle time. The stream is meant for runs on the
wall clock (``--speed 1``): an embedded lockstep run goes far faster than real time and a viewer then sees the
flight go by in seconds (the server drops what a slow client cannot take; the log is unaffected).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

import numpy as np

from uwbproto import mcap_log

__all__ = ["FoxgloveLive", "LiveRecorder", "live_recorder", "LiveStreamError", "DEFAULT_PORT", "LIVE_VIEW_HZ",
           "check_port"]

DEFAULT_PORT = 8765
"""Foxglove's default WebSocket port."""
LIVE_VIEW_HZ = 30.0
"""Pose and transform views are sent at most at this rate (vehicle time); raw channels carry every record."""
_ANCHOR_PERIOD_US = 1_000_000

#: recorder method -> raw channel topic of the flight log (the method's positional arguments are the fields)
_METHOD_TOPIC = {"estimate": "/estimate", "setpoint": "/setpoint", "truth": "/truth", "odometry": "/odometry",
                 "vehicle": "/vehicle", "health": "/health"}


class LiveStreamError(ValueError):
    """The live stream could not start (port taken, bad port, SDK missing): one-line message."""


def check_port(port: int) -> int:
    """``port`` if it is a TCP port number (0 = any free port), else `LiveStreamError` (one line)."""
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise LiveStreamError(f"--foxglove port {port!r}: expected 0..65535 (0: any free port)")
    return port


class FoxgloveLive:
    """The WebSocket server and its channels (own ``foxglove.Context``, so several can run in one process).

    ``raw`` are the raw channel definitions (``mcap_log.RawChannel``) and ``keys`` their arrays' dtypes and
    trailing shapes (key -> (dtype, shape)); from them come the same JSON schemas as in the MCAP log."""

    def __init__(self, *, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "uwb-companion",
                 raw: Sequence[mcap_log.RawChannel] = (), keys: dict[str, tuple[str, tuple[int, ...]]] | None = None,
                 views: Sequence[tuple[str, str]] = ()) -> None:
        try:
            import foxglove
        except ImportError as err:  # pragma: no cover - a dependency of the project
            raise LiveStreamError(f"the Foxglove SDK is not installed ({err}); pip install foxglove-sdk") from None
        check_port(port)
        self._fg = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except RuntimeError as err:
            raise LiveStreamError(f"cannot start the Foxglove server on {host}:{port}: "
                                  f"{str(err).removeprefix('FoxgloveError: ')}") from None
        self.host = host
        self.channels: dict[str, Any] = {}
        self.fields: dict[str, tuple[str, ...]] = {}
        keys = keys or {}
        for ch in raw:
            zero = {k: np.zeros((0, *keys[k][1]), dtype=keys[k][0]) for _, k, _ in ch.fields}
            self._add(ch.topic, ch.schema, mcap_log.raw_schema(ch, zero))
            self.fields[ch.topic] = tuple(f[0] for f in ch.fields)
        for topic, schema in views:
            self._add(topic, schema, mcap_log.FOXGLOVE_SCHEMAS[schema])
        self.sent: dict[str, int] = {t: 0 for t in self.channels}

    def _add(self, topic: str, schema_name: str, schema: dict[str, Any]) -> None:
        fg = self._fg
        sch = fg.Schema(name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode())
        self.channels[topic] = fg.Channel(topic, schema=sch, message_encoding="json", context=self.context)

    @property
    def port(self) -> int:
        """The port the server listens on (the free one chosen when started with port 0)."""
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def wanted(self, topic: str) -> bool:
        """A client is subscribed to ``topic`` (nothing is encoded for a channel nobody watches)."""
        return bool(self.channels[topic].has_sinks())

    def log(self, topic: str, t_us: int, msg: dict[str, Any] | bytes) -> None:
        """Send one message (a dict, or JSON already encoded) on ``topic`` at vehicle time ``t_us``."""
        ch = self.channels[topic]
        if not ch.has_sinks():
            return
        data = msg if isinstance(msg, bytes) else mcap_log._dumps(msg)  # the log's JSON (NaN as null)
        ch.log(data, log_time=max(int(t_us), 0) * 1000)
        self.sent[topic] += 1

    def log_fields(self, topic: str, args: Sequence[Any]) -> None:
        """A raw-channel message from the recorder's positional arguments (first: time in µs)."""
        if not self.wanted(topic):
            return
        names = self.fields[topic]
        row = {n: (list(v) if isinstance(v, tuple | list | np.ndarray) else v)
               for n, v in zip(names, args, strict=False)}
        self.log(topic, int(args[0]), {n: _plain(v) for n, v in row.items()})

    def close(self) -> None:
        """Stop the server (idempotent)."""
        srv, self.server = self.server, None
        if srv is not None:
            srv.stop()


def _plain(v: Any) -> Any:
    if isinstance(v, list):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


class LiveRecorder:
    """The flight recorder plus the live stream: records go to both; anything else is the recorder's.

    ``log_format`` is the flight-log format module (``companion.runtime.flightlog``: ``MCAP_RAW``, ``KEYS`` and
    its severity → ``foxglove.Log`` level mapping), passed in by the launcher so the channel definitions stay
    where the log defines them. ``anchors`` (objects with ``id`` and ``position_m``, e.g. the runtime
    configuration's) give the scene; without them the recorder's ``meta["anchors"]`` is used once set."""

    def __init__(self, recorder: Any, log_format: ModuleType, *, port: int = DEFAULT_PORT,
                 host: str = "127.0.0.1", view_hz: float = LIVE_VIEW_HZ, anchors: Sequence[Any] = ()) -> None:
        self._rec = recorder
        self._anchor_list = [{"id": a.id, "position_m": list(a.position_m)} for a in anchors]
        self._level: Callable[[int], int] = log_format._log_level
        views = [("/estimate/pose", "foxglove.PoseInFrame"), ("/truth/pose", "foxglove.PoseInFrame"),
                 ("/setpoint/pose", "foxglove.PoseInFrame"), ("/tf", "foxglove.FrameTransform"),
                 ("/anchors", "foxglove.SceneUpdate"), ("/events", "foxglove.Log")]
        self.live = FoxgloveLive(port=port, host=host, raw=log_format.MCAP_RAW, keys=log_format.KEYS, views=views)
        self._min_dt_us = round(1e6 / view_hz)
        self._last_view: dict[str, int] = {}
        self._anchors_t_us: int | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rec, name)

    @property
    def meta(self) -> dict[str, Any]:
        return self._rec.meta  # type: ignore[no-any-return]

    def _due(self, view: str, t_us: int) -> bool:
        last = self._last_view.get(view)
        if last is not None and 0 <= t_us - last < self._min_dt_us:
            return False
        self._last_view[view] = t_us
        return True

    def _anchors(self, t_us: int) -> None:
        if (self._anchors_t_us is not None and 0 <= t_us - self._anchors_t_us < _ANCHOR_PERIOD_US) \
                or not self.live.wanted("/anchors"):
            return
        anchors = self._anchor_list or [a for a in self._rec.meta.get("anchors", []) if isinstance(a, dict)]
        if not anchors:
            return
        self._anchors_t_us = t_us
        pos = np.array([a.get("position_m", [0.0, 0.0, 0.0]) for a in anchors], dtype=float).reshape(-1, 3)
        self.live.log("/anchors", t_us, mcap_log.anchor_scene(t_us, [a.get("id", i) for i, a in enumerate(anchors)],
                                                              pos))

    def _pose(self, topic: str, t_us: int, pos: Any, q: Any, child: str | None) -> None:
        if not (self.live.wanted(topic) or (child is not None and self.live.wanted("/tf"))) or not self._due(topic, t_us):
            return
        t = np.array([t_us], dtype=np.int64)
        p = np.asarray(pos, dtype=float).reshape(1, 3)
        qq = None if q is None else np.asarray(q, dtype=float).reshape(1, 4)
        for ts, msg in mcap_log.pose_in_frame(t, p, qq):
            self.live.log(topic, ts, msg)
        if child is not None and qq is not None:
            for ts, msg in mcap_log.frame_transform(t, p, qq, child):
                self.live.log("/tf", ts, msg)

    # -- the recorder's record methods ------------------------------------------------------------------
    def estimate(self, *args: Any) -> None:
        self._rec.estimate(*args)
        self.live.log_fields("/estimate", args)
        self._pose("/estimate/pose", int(args[0]), args[1], args[3], "estimate")
        self._anchors(int(args[0]))

    def setpoint(self, *args: Any) -> None:
        self._rec.setpoint(*args)
        self.live.log_fields("/setpoint", args)
        self._pose("/setpoint/pose", int(args[0]), args[1], None, None)

    def truth(self, *args: Any) -> None:
        self._rec.truth(*args)
        self.live.log_fields("/truth", args)
        self._pose("/truth/pose", int(args[0]), args[1], args[3], "base_link")

    def odometry(self, *args: Any) -> None:
        self._rec.odometry(*args)
        self.live.log_fields("/odometry", args)

    def vehicle(self, *args: Any) -> None:
        self._rec.vehicle(*args)
        self.live.log_fields("/vehicle", args)

    def health(self, *args: Any) -> None:
        self._rec.health(*args)
        self.live.log_fields("/health", args)

    def event(self, t_us: int, source: str, severity: int, text: str) -> None:
        self._rec.event(t_us, source, severity, text)
        self.live.log("/events", t_us, mcap_log.log_message(t_us, self._level(int(severity)), source, text))

    def close(self) -> None:
        self.live.close()


def live_recorder(recorder: Any, port: int | None, log_format: ModuleType, *, host: str = "127.0.0.1",
                  anchors: Sequence[Any] = (), announce: Callable[[str], None] | None = None) -> Any:
    """``recorder`` itself when ``port`` is None (no stream), else a `LiveRecorder` around it serving on
    ``host:port`` (``announce`` gets a one-line notice with the URL; default: printed)."""
    if port is None:
        return recorder
    rec = LiveRecorder(recorder, log_format, port=check_port(port), host=host, anchors=anchors)
    (announce or _print)(f"Foxglove live stream on {rec.live.url} (Foxglove / Lichtblick: open connection, "
                         "Foxglove WebSocket); best watched at --speed 1")
    return rec


def _print(line: str) -> None:
    print(line, flush=True)
