"""A minimal Foxglove WebSocket protocol client for the tests (the `websockets` package).

The protocol: JSON text frames ``serverInfo`` and ``advertise`` (channels with topic, encoding, schemaName,
schema) from the server; the client sends ``subscribe``; the server then sends binary ``messageData`` frames
(opcode 0x01, subscription id uint32 LE, log time uint64 LE ns, payload). The SDK speaks it under the
subprotocol name ``foxglove.sdk.v1``, the same protocol earlier published as ``foxglove.websocket.v1``; the
client offers both.
"""

from __future__ import annotations

import asyncio
import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")


@dataclass
class Received:
    subprotocol: str = ""
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic -> advertised channel
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # topic -> [(log_time_ns, json)]


async def collect(url: str, want: set[str], timeout_s: float, connect_timeout_s: float = 20.0,
                  enough: Callable[[Received], bool] | None = None) -> Received:
    """Connect (retrying until the server is up), subscribe to every advertised channel, collect messages
    until each topic of ``want`` has one (or ``enough(received)`` is true) or ``timeout_s`` passes."""
    import websockets

    out = Received()
    t0 = time.monotonic()
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=list(SUBPROTOCOLS), max_size=None, open_timeout=2)
            break
        except (OSError, websockets.exceptions.InvalidHandshake, TimeoutError):
            if time.monotonic() - t0 > connect_timeout_s:
                raise
            await asyncio.sleep(0.1)
    out.subprotocol = ws.subprotocol or ""
    by_sub: dict[int, str] = {}
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if enough(out) if enough is not None else (want and all(out.messages.get(t) for t in want)):
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), max(0.05, deadline - time.monotonic()))
            except (TimeoutError, websockets.exceptions.ConnectionClosed):
                break  # nothing more in time, or the server went away: return what was received
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    out.server_info = msg
                elif msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        out.channels[ch["topic"]] = ch
                        sid = len(by_sub) + 1
                        by_sub[sid] = ch["topic"]
                        subs.append({"id": sid, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[:1] == b"\x01":
                sid, t_ns = struct.unpack_from("<IQ", frame, 1)
                topic = by_sub.get(sid, "?")
                out.messages.setdefault(topic, []).append((t_ns, json.loads(frame[13:])))
    finally:
        await ws.close()
    return out
