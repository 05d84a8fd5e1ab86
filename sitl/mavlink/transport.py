"""Thin transports for :class:`~sitl.mavlink.endpoint.MavlinkEndpoint`: asyncio UDP links like PX4 SITL, and an
in-memory byte pipe for lockstep runs in one event loop.

UDP (PX4 ``px4-rc.mavlink``): instance ``i`` binds the onboard link to ``14580 + i`` and sends to
``14540 + i`` (14549 for i > 9), binds the GCS link to ``18570 + i`` and sends to ``14550``; ``MAV_SYS_ID`` is
``1 + i``. Like PX4, the vehicle starts sending to the default partner (127.0.0.1) and then answers whoever
talks to it (the source address of the latest datagram). Bind and partner hosts are configurable; port 0 binds
an ephemeral port (tests).

In-memory (:func:`pipe_pair`): a pair of :class:`PipeEnd` objects carrying whole datagrams in both directions,
standard library only. ``pipe_pair(mode="bytes")`` (the default) carries real encoded MAVLink bytes both ways.
``pipe_pair(mode="typed")`` is the in-process fast path: the vehicle's output is handed over as
:class:`uwbproto.framing.Frame` records (what the companion's parser would have returned for the bytes: ids,
sequence number, the full payload, the signed flag; ``raw`` is empty) instead of being framed, checksummed and
parsed again; what the companion sends stays bytes (its ODOMETRY, setpoints, commands and heartbeats are a few
dozen messages a second). Sequence numbers, order and every drop rule of the companion's link are unchanged;
bypassed in memory are the CRC, trailing-zero trimming on the wire (the record's payload is the zero-extended one
the parser would give) and the HMAC of signing (the signing timestamp still advances and signed frames are
marked signed, but nothing computes or checks a signature: the peer is in this process). Everything that tests
bytes, CRCs, resynchronisation or signatures uses the byte mode, as the UDP path always does. The pipe
interface a companion needs is just::

    end.send(data: bytes) -> None          # one datagram (a typed end also takes a Frame)
    end.recv_nowait() -> bytes | None      # next datagram or None (a typed end may return a Frame)
    await end.recv() -> bytes              # waits for the next datagram (or Frame)
    len(end)                               # datagrams waiting
    end.mode                               # "bytes" or "typed"

:class:`InMemoryTransport.pump(now_us)` moves everything that is waiting into the endpoint and the endpoint's
output for ``now_us`` back out, so a discrete-event scheduler can step vehicle and companion deterministically.

Signing files (the shell side of the endpoint's MAVLink 2 signing): :func:`read_key_file` reads a 32-byte key
(64 hex digits) from a file only its owner can read; :class:`SigningStateFile` is the small JSON state file that
keeps the reserved signing timestamp (and a key set by SETUP_SIGNING) across restarts. The UDP transport moves
the signing timestamp forward to the wall clock on every tick.
"""

from __future__ import annotations

import asyncio
import collections
import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.protocol import constants as C
from sitl.mavlink.streams import GCS, ONBOARD
from uwbproto.framing import Frame, SigningFileError, load_signing_key, signing_timestamp_from_unix

read_key_file = load_signing_key
"""The vehicle's signing key file reader (:func:`uwbproto.framing.load_signing_key`)."""


class SigningStateFile:
    """``{"timestamp": reserved_ticks, "key_hex": "..."}`` in a file written atomically (mode 600).

    ``key_hex`` is present only when a SETUP_SIGNING changed the key (it then wins over the key file on the next
    start) or is ``""`` when SETUP_SIGNING switched signing off.
    """

    def __init__(self, path: str | os.PathLike[str], *, configured_key: bytes | None = None) -> None:
        self.path = Path(path)
        self.configured_key = configured_key
        self.timestamp = 0
        self.key: bytes | None = configured_key
        self.saves = 0
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
            self.timestamp = int(doc.get("timestamp", 0))
            if "key_hex" in doc:
                self.key = bytes.fromhex(doc["key_hex"]) if doc["key_hex"] else None
                if self.key is not None and len(self.key) != 32:
                    raise ValueError("key_hex is not 64 hex digits")
        except (OSError, ValueError, TypeError, AttributeError) as err:
            raise SigningFileError(f"signing state file {self.path}: unreadable ({err}); remove it only if "
                                   "no GCS still holds its timestamps") from None
        if self.timestamp < 0:
            raise SigningFileError(f"signing state file {self.path}: negative timestamp {self.timestamp}")

    def initial_timestamp(self, unix_s: float | None = None) -> int:
        """Where the signing clock starts: the wall clock, or the saved reservation if that is later."""
        wall = signing_timestamp_from_unix(time.time() if unix_s is None else unix_s)
        return max(wall, self.timestamp)

    def save(self, key: bytes | None, timestamp: int) -> None:
        self.timestamp = max(self.timestamp, int(timestamp))
        doc: dict[str, object] = {"timestamp": self.timestamp}
        if key != self.configured_key:
            doc["key_hex"] = key.hex() if key is not None else ""
        self.key = key
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self.saves += 1


@dataclass(frozen=True, slots=True)
class UdpLinkConfig:
    """One UDP link: name, stream kind, local bind address, initial partner address."""

    name: str
    kind: str
    bind_host: str
    bind_port: int
    remote_host: str
    remote_port: int


def px4_sitl_links(instance: int = 0, *, bind_host: str = "127.0.0.1", remote_host: str = "127.0.0.1",
                   ephemeral: bool = False) -> list[UdpLinkConfig]:
    """PX4 SITL's two links for instance ``instance`` (``ephemeral``: bind port 0 for tests)."""
    return [
        UdpLinkConfig("onboard", ONBOARD, bind_host, 0 if ephemeral else C.ONBOARD_BIND_PORT + instance,
                      remote_host, C.onboard_remote_port(instance)),
        UdpLinkConfig("gcs", GCS, bind_host, 0 if ephemeral else C.GCS_BIND_PORT + instance,
                      remote_host, C.GCS_REMOTE_PORT),
    ]


def instance_system_id(instance: int) -> int:
    """MAV_SYS_ID of PX4 SITL instance ``instance``."""
    return C.DEFAULT_SYSTEM_ID + instance


class _LinkProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport, name: str) -> None:
        self.owner = owner
        self.name = name
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.owner._received(self.name, data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.: keep going
        self.owner.send_errors += 1


class UdpTransport:
    """Runs an endpoint on UDP sockets; ``clock_us()`` gives vehicle time (wall clock × speed factor)."""

    def __init__(self, endpoint: MavlinkEndpoint, links: list[UdpLinkConfig], clock_us: Callable[[], int],
                 *, tick_us: int = 1000, self_tick: bool = True) -> None:
        """``self_tick``: tick the endpoint from an own task every ``tick_us``; False when the owner calls
        :meth:`tick` itself (e.g. once per physics step, so no stream is ever skipped)."""
        self.endpoint = endpoint
        self.self_tick = self_tick
        self.configs = {c.name: c for c in links}
        self.clock_us = clock_us
        self.tick_us = tick_us
        self.partners: dict[str, tuple[str, int]] = {c.name: (c.remote_host, c.remote_port) for c in links}
        self.local_ports: dict[str, int] = {}
        self._protocols: dict[str, _LinkProtocol] = {}
        self.send_errors = 0
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for name, cfg in self.configs.items():
            transport, proto = await loop.create_datagram_endpoint(
                lambda n=name: _LinkProtocol(self, n), local_addr=(cfg.bind_host, cfg.bind_port))
            self._protocols[name] = proto
            self.local_ports[name] = transport.get_extra_info("sockname")[1]
        if self.self_tick:
            self._task = asyncio.get_running_loop().create_task(self._run())

    def tick(self, now_us: int) -> None:
        """Send everything due at ``now_us`` (for owners that drive the endpoint themselves)."""
        self.endpoint.set_signing_time(signing_timestamp_from_unix(time.time()))
        self._send(self.endpoint.on_tick(now_us))

    def _send(self, out: list[tuple[str, bytes]]) -> None:
        for link, data in out:
            proto = self._protocols.get(link)
            if proto is None or proto.transport is None:
                continue
            try:
                proto.transport.sendto(data, self.partners[link])
            except OSError:
                self.send_errors += 1

    def _received(self, link: str, data: bytes, addr: tuple[str, int]) -> None:
        self.partners[link] = (addr[0], addr[1])  # answer whoever talks to us (PX4 "partner IP")
        self._send(self.endpoint.on_bytes(link, data, self.clock_us()))

    async def _run(self) -> None:
        while True:
            self.tick(self.clock_us())
            await asyncio.sleep(self.tick_us / 1e6)

    async def close(self) -> None:
        if self._task is not None:
            task, self._task = self._task, None
            task.cancel()
            # Joins the ticker without swallowing a cancellation of close() itself.
            await asyncio.wait([task])
            if not task.cancelled():
                task.exception()  # retrieved; the ticker only ends by cancellation or a send error
        for proto in self._protocols.values():
            if proto.transport is not None:
                proto.transport.close()
        self._protocols.clear()

    async def __aenter__(self) -> UdpTransport:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


PIPE_MODES = ("bytes", "typed")
"""``pipe_pair`` modes: encoded MAVLink bytes both ways, or Frame records from the vehicle (module docstring)."""


class PipeEnd:
    """One end of an in-memory datagram pipe (see module docstring)."""

    def __init__(self, mode: str = "bytes") -> None:
        if mode not in PIPE_MODES:
            raise ValueError(f"pipe mode must be one of {', '.join(PIPE_MODES)}; got {mode!r}")
        self.mode = mode
        self._inbox: collections.deque[bytes | Frame] = collections.deque()
        # the receiver waiting in `recv` (a bare future: one per wait, resolved by the first datagram after it,
        # so a burst of sends costs one wake-up, as an asyncio.Event would, without the Event's waiter list)
        self._waiter: asyncio.Future[None] | None = None
        self.peer: PipeEnd | None = None
        self.sent = 0
        self.frames_out = False  # set on the vehicle end of a typed pair: it may send Frame records

    def send(self, data: bytes | Frame) -> None:
        peer = self.peer
        if peer is None:
            raise RuntimeError("pipe end is not connected")
        if data.__class__ is Frame:
            if not self.frames_out:
                raise TypeError("this pipe end sends bytes; only the vehicle end of pipe_pair(mode='typed') "
                                "sends Frame records")
        elif data.__class__ is not bytes:
            data = bytes(data)  # type: ignore[arg-type]
        self.sent += 1
        peer._inbox.append(data)
        w = peer._waiter
        if w is not None:
            peer._waiter = None
            if not w.done():
                w.set_result(None)

    def recv_nowait(self) -> bytes | Frame | None:
        return self._inbox.popleft() if self._inbox else None

    async def recv(self) -> bytes | Frame:
        while not self._inbox:
            w = self._waiter
            if w is None or w.done():
                w = self._waiter = asyncio.get_running_loop().create_future()
            await w
        return self._inbox.popleft()

    def __len__(self) -> int:
        return len(self._inbox)


def pipe_pair(mode: str = "bytes") -> tuple[PipeEnd, PipeEnd]:
    """Two connected pipe ends: what one sends, the other receives, datagram by datagram. ``mode``: ``"bytes"``
    (encoded MAVLink both ways) or ``"typed"`` (the vehicle end's output as Frame records, see the module
    docstring). The first end is the vehicle's: in typed mode only it may send Frame records."""
    a, b = PipeEnd(mode), PipeEnd(mode)
    a.peer, b.peer = b, a
    a.frames_out = mode == "typed"
    return a, b


class InMemoryTransport:
    """Connects an endpoint's links to pipe ends for lockstep runs (``pump`` once per scheduler step)."""

    def __init__(self, endpoint: MavlinkEndpoint, pipes: Mapping[str, PipeEnd]) -> None:
        """A link whose pipe is the vehicle end of a typed pair gets the endpoint's output as Frame records; a
        link of the endpoint without a pipe here is detached (``endpoint.detached_links``): its streams and
        broadcasts, which `pump` would drop, are not built (the embedded launcher attaches the onboard link
        only, so the GCS link's ~20 streams at up to 50 Hz cost nothing)."""
        self.endpoint = endpoint
        self.pipes = dict(pipes)
        typed = {link for link, pipe in self.pipes.items() if getattr(pipe, "frames_out", False)}
        endpoint.typed_links = frozenset(endpoint.typed_links | typed)
        # a link without a pipe is detached: `pump` would drop its output, so the endpoint does not build it
        endpoint.detached_links = frozenset(set(endpoint.links) - set(self.pipes))

    def pump(self, now_us: int) -> int:
        """Deliver waiting datagrams to the endpoint, then send its answers and due output; returns datagrams
        sent."""
        sent = 0
        for link, pipe in self.pipes.items():
            while (data := pipe.recv_nowait()) is not None:
                for out_link, out in self.endpoint.on_bytes(link, data, now_us):
                    self.pipes[out_link].send(out)
                    sent += 1
        for out_link, out in self.endpoint.on_tick(now_us):
            if out_link in self.pipes:
                self.pipes[out_link].send(out)
                sent += 1
        return sent
