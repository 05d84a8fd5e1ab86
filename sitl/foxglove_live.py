"""A live Foxglove stream of the simulated vehicle (``uwb-sitl serve --foxglove[=PORT]``).

The Foxglove SDK's WebSocket server on loopback (off by default) with the vehicle's ground truth: ``/truth/pose``
(``foxglove.PoseInFrame``), ``/tf`` (``foxglove.FrameTransform`` ``world`` → ``base_link``), ``/anchors``
(``foxglove.SceneUpdate``, re-sent every second) and ``/events`` (``foxglove.Log``: contacts, crashes, faults
on and off, scheduled or injected over MAVLink). Topics and schemas are the companion's MCAP log's
(``uwbproto.mcap_log`` holds the one copy of each Foxglove schema), so both streams fit one Foxglove layout.

`VehicleStream.run` samples the instance at ``rate_hz`` of loop time in the serving event loop (the vehicle is
stepped in the same loop, so each sample is a consistent state); timestamps are vehicle time.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import numpy as np

from uwbproto import mcap_log

__all__ = ["VehicleStream", "LiveStreamError", "DEFAULT_PORT"]

DEFAULT_PORT = 8765
_ANCHOR_PERIOD_US = 1_000_000
#: vehicle event kind -> foxglove.Log level (2 INFO, 3 WARNING, 4 ERROR)
_LEVEL = {"crash": 4, "fault_on": 3, "fault_off": 2, "touchdown": 2, "liftoff": 2}


class LiveStreamError(ValueError):
    """The stream could not start (bad or taken port): one-line message."""


class VehicleStream:
    """The server and its four channels for one `sitl.runner.SitlInstance`."""

    TOPICS = (("/truth/pose", "foxglove.PoseInFrame"), ("/tf", "foxglove.FrameTransform"),
              ("/anchors", "foxglove.SceneUpdate"), ("/events", "foxglove.Log"))

    def __init__(self, instance: Any, *, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 rate_hz: float = 30.0) -> None:
        import foxglove

        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise LiveStreamError(f"--foxglove port {port!r}: expected 0..65535 (0: any free port)")
        if not rate_hz > 0:
            raise LiveStreamError(f"rate_hz = {rate_hz!r}: expected > 0")
        self.instance = instance
        self.host = host
        self.period_s = 1.0 / rate_hz
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="uwb-sitl", host=host, port=port, context=self.context)
        except RuntimeError as err:
            raise LiveStreamError(f"cannot start the Foxglove server on {host}:{port}: "
                                  f"{str(err).removeprefix('FoxgloveError: ')}") from None
        self.channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(
                name=schema, encoding="jsonschema", data=json.dumps(mcap_log.FOXGLOVE_SCHEMAS[schema]).encode()),
                message_encoding="json", context=self.context)
            for topic, schema in self.TOPICS}
        self.sent = {t: 0 for t, _ in self.TOPICS}
        self._n_vehicle_events = 0
        self._anchors_t_us: int | None = None

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _log(self, topic: str, t_us: int, msg: dict[str, Any] | bytes) -> None:
        data = msg if isinstance(msg, bytes) else json.dumps(msg).encode()
        self.channels[topic].log(data, log_time=max(int(t_us), 0) * 1000)
        self.sent[topic] += 1

    def sample(self) -> None:
        """Send the current truth, the anchors when due, and the events since the last sample."""
        inst = self.instance
        t_us = int(inst.now_us)
        st = inst.vehicle.state
        t = np.array([t_us], dtype=np.int64)
        p = np.asarray(st.position_m, dtype=float).reshape(1, 3)
        q = np.asarray(st.quat_wxyz, dtype=float).reshape(1, 4)
        for ts, msg in mcap_log.pose_in_frame(t, p, q):
            self._log("/truth/pose", ts, msg)
        for ts, msg in mcap_log.frame_transform(t, p, q, "base_link"):
            self._log("/tf", ts, msg)
        if self._anchors_t_us is None or not 0 <= t_us - self._anchors_t_us < _ANCHOR_PERIOD_US:
            self._anchors_t_us = t_us
            anchors = inst.scenario.anchors
            self._log("/anchors", t_us, mcap_log.anchor_scene(
                t_us, [a.id for a in anchors], np.array([a.position_m for a in anchors], dtype=float).reshape(-1, 3)))
        events = inst.vehicle.events
        for e in events[self._n_vehicle_events:]:
            self._log("/events", e.t_us, mcap_log.log_message(e.t_us, _LEVEL.get(e.kind, 2), "sitl",
                                                              f"{e.kind}: {e.detail}" if e.detail else e.kind))
        self._n_vehicle_events = len(events)

    async def run(self) -> None:
        """Sample until cancelled; the server stops on the way out."""
        try:
            while True:
                self.sample()
                await asyncio.sleep(self.period_s)
        finally:
            self.close()

    def close(self) -> None:
        srv, self.server = self.server, None
        if srv is not None:
            srv.stop()
