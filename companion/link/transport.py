"""Thin asyncio transports of the link: UDP in/out, TCP client/server, serial, and an in-memory byte pipe.

Every transport has the same small interface (:class:`Transport`)::

    await t.open()              # bind / connect; errors reach the caller (LinkError with the URL)
    data = await t.recv()       # next datagram (UDP, memory) or chunk of a byte stream (TCP, serial)
    t.send(data)                # never blocks; drops (counted in t.stats) when there is nowhere to send
    await t.close()
    t.datagram                  # True: recv() returns whole datagrams

Receive paths buffer in a bounded deque (``RX_QUEUE_DATAGRAMS``); if the consumer falls that far behind, the
oldest datagrams are dropped and counted (``stats.rx_dropped``). The time of a datagram is taken when the link
decodes it, from the running loop.

**In-memory pipe.** :class:`PipeTransport` wraps any object with ``send(bytes)`` and ``async recv() -> bytes``
(one datagram each); ``recv_nowait() -> bytes | None`` is used when present to drain a burst without a
scheduler round-trip. ``sitl.mavlink.transport.pipe_pair()`` ends satisfy it as they are (duck typing, no
import). Pass the end itself to ``VehicleLink.connect`` or register it under a name for ``memory://NAME``.
The end of a typed pipe (``pipe_pair(mode="typed")``) may also return :class:`uwbproto.framing.Frame` records:
the link consumes them without parsing (``VehicleLinkCore.receive``); ``stats.rx_bytes`` counts for them the
bytes the encoded frame would have had (:func:`uwbproto.framing.frame_wire_length`), so the counters of both
modes agree.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from companion.link.urls import LinkUrl, parse_url
from uwbproto.framing import Frame, frame_wire_length

RX_QUEUE_DATAGRAMS = 4096
TCP_WRITE_BUFFER_LIMIT = 1 << 20  # bytes queued in the socket before sends are dropped
TCP_RECONNECT_INTERVAL_S = 1.0
READ_CHUNK = 65536


class LinkError(ConnectionError):
    """A transport could not be opened or used; the message names the URL."""


@runtime_checkable
class BytePipe(Protocol):
    """What an in-memory pipe end must offer (the SITL's ``PipeEnd`` does)."""

    def send(self, data: bytes) -> None: ...

    async def recv(self) -> bytes: ...


@dataclass(slots=True)
class TransportStats:
    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_dropped: int = 0
    tx_datagrams: int = 0
    tx_bytes: int = 0
    tx_dropped: int = 0
    tx_errors: int = 0
    reconnects: int = 0


class Transport(Protocol):
    datagram: bool
    stats: TransportStats
    url: str

    async def open(self) -> None: ...

    async def recv(self) -> bytes: ...

    def send(self, data: bytes) -> None: ...

    async def close(self) -> None: ...


class _RxBuffer:
    """Bounded FIFO of received chunks with an awaitable ``get`` (drop-oldest, counted)."""

    def __init__(self, stats: TransportStats, maxlen: int = RX_QUEUE_DATAGRAMS) -> None:
        self._q: collections.deque[bytes] = collections.deque()
        self._maxlen = maxlen
        self._waiter: asyncio.Future[None] | None = None  # the consumer waiting in `get` (one future per wait)
        self._stats = stats
        self._error: BaseException | None = None

    def _wake(self) -> None:
        w = self._waiter
        if w is not None:
            self._waiter = None
            if not w.done():
                w.set_result(None)

    def put(self, data: bytes) -> None:
        st = self._stats
        st.rx_datagrams += 1
        st.rx_bytes += len(data)
        if len(self._q) >= self._maxlen:
            self._q.popleft()
            st.rx_dropped += 1
        self._q.append(data)
        self._wake()

    def fail(self, exc: BaseException) -> None:
        self._error = exc
        self._wake()

    def get_nowait(self) -> bytes | None:
        return self._q.popleft() if self._q else None

    async def get(self) -> bytes:
        while not self._q:
            if self._error is not None:
                raise self._error
            w = self._waiter
            if w is None or w.done():
                w = self._waiter = asyncio.get_running_loop().create_future()
            await w
        return self._q.popleft()


# ------------------------------------------------------------------------------------------------------ UDP
class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self.owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.: keep going
        self.owner.stats.tx_errors += 1


class UdpTransport:
    """``udpin`` (bind, answer the latest sender) or ``udpout`` (send to a fixed address)."""

    datagram = True

    def __init__(self, url: LinkUrl) -> None:
        if url.scheme not in ("udpin", "udpout"):
            raise ValueError(f"not a UDP URL: {url}")
        self.url = str(url)
        self._parsed = url
        self.stats = TransportStats()
        self._rx = _RxBuffer(self.stats)
        self._transport: asyncio.DatagramTransport | None = None
        self.peer: tuple[Any, ...] | None = (url.host, url.port) if url.scheme == "udpout" else None
        self.local_address: tuple[Any, ...] | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        u = self._parsed
        try:
            if u.scheme == "udpin":
                transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self),
                                                                   local_addr=(u.host, u.port))
            else:
                transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self),
                                                                   remote_addr=(u.host, u.port))
        except OSError as exc:
            raise LinkError(f"{self.url}: cannot open UDP socket: {exc.strerror or exc}") from exc
        self._transport = transport
        self.local_address = transport.get_extra_info("sockname")

    def _received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        if self._parsed.scheme == "udpin":
            self.peer = addr  # answer whoever talks to us (PX4 and MAVSDK do the same)
        self._rx.put(data)

    async def recv(self) -> bytes:
        return await self._rx.get()

    def recv_nowait(self) -> bytes | None:
        return self._rx.get_nowait()

    def send(self, data: bytes) -> None:
        st = self.stats
        if self._transport is None or self.peer is None or self._transport.is_closing():
            st.tx_dropped += 1
            return
        try:
            if self._parsed.scheme == "udpout":
                self._transport.sendto(data)
            else:
                self._transport.sendto(data, self.peer)
        except OSError:
            st.tx_errors += 1
            return
        st.tx_datagrams += 1
        st.tx_bytes += len(data)

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


# ------------------------------------------------------------------------------------------------------ TCP
class _StreamTransport:
    datagram = False

    def __init__(self, url: LinkUrl) -> None:
        self.url = str(url)
        self._parsed = url
        self.stats = TransportStats()
        self._rx = _RxBuffer(self.stats)
        self._writer: asyncio.StreamWriter | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    def send(self, data: bytes) -> None:
        w = self._writer
        st = self.stats
        if w is None or w.is_closing() or w.transport.get_write_buffer_size() > TCP_WRITE_BUFFER_LIMIT:
            st.tx_dropped += 1
            return
        w.write(data)
        st.tx_datagrams += 1
        st.tx_bytes += len(data)

    async def recv(self) -> bytes:
        return await self._rx.get()

    def recv_nowait(self) -> bytes | None:
        return self._rx.get_nowait()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while data := await reader.read(READ_CHUNK):
                self._rx.put(data)
        except (ConnectionError, OSError):
            pass
        finally:
            if self._writer is writer:
                self._writer = None
            writer.close()

    def _spawn(self, coro: Any) -> None:
        # Transport-internal I/O tasks; they are owned here and cancelled in close() (the link's TaskGroup
        # owns the tasks that consume them).
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def close(self) -> None:
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        if tasks:
            # Joins the cancelled I/O tasks without swallowing a cancellation of close() itself (awaiting a child
            # inside `suppress(CancelledError)` would also eat ours).
            await asyncio.wait(tasks)
            for task in tasks:
                if not task.cancelled():
                    task.exception()  # retrieved: a failed reader is reported by the link, not as a warning
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class TcpClientTransport(_StreamTransport):
    """``tcpout``: connects once in :meth:`open` (errors reach the caller), reconnects every second after a
    drop."""

    async def open(self) -> None:
        reader, writer = await self._connect()
        self._writer = writer
        self._spawn(self._run(reader, writer))

    async def _connect(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        try:
            return await asyncio.open_connection(self._parsed.host, self._parsed.port)
        except OSError as exc:
            raise LinkError(f"{self.url}: cannot connect: {exc.strerror or exc}") from exc

    async def _run(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while True:
            await self._pump(reader, writer)
            while True:
                await asyncio.sleep(TCP_RECONNECT_INTERVAL_S)
                try:
                    reader, writer = await self._connect()
                except LinkError:
                    continue
                self.stats.reconnects += 1
                self._writer = writer
                break


class TcpServerTransport(_StreamTransport):
    """``tcpin``: listens; the latest accepted connection is the vehicle."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(url)
        self._server: asyncio.Server | None = None
        self.local_address: tuple[Any, ...] | None = None

    async def open(self) -> None:
        try:
            self._server = await asyncio.start_server(self._accepted, self._parsed.host, self._parsed.port)
        except OSError as exc:
            raise LinkError(f"{self.url}: cannot listen: {exc.strerror or exc}") from exc
        self.local_address = self._server.sockets[0].getsockname()

    async def _accepted(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        old = self._writer
        self._writer = writer
        if old is not None:
            old.close()
        self.stats.reconnects += 1
        await self._pump(reader, writer)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        await super().close()


# --------------------------------------------------------------------------------------------------- serial
class SerialTransport:
    """``serial``: a POSIX serial port through pyserial (optional), read via ``loop.add_reader``."""

    datagram = False

    def __init__(self, url: LinkUrl) -> None:
        self.url = str(url)
        self._parsed = url
        self.stats = TransportStats()
        self._rx = _RxBuffer(self.stats)
        self._port: Any = None

    async def open(self) -> None:
        try:
            import serial  # type: ignore[import-not-found]
        except ImportError:
            raise LinkError(f"{self.url}: serial links need pyserial, which is not installed "
                            "(pip install pyserial)") from None
        try:
            self._port = serial.Serial(self._parsed.device, self._parsed.baud, timeout=0, write_timeout=0)
        except (OSError, ValueError, serial.SerialException) as exc:
            raise LinkError(f"{self.url}: cannot open serial port: {exc}") from exc
        asyncio.get_running_loop().add_reader(self._port.fileno(), self._readable)

    def _readable(self) -> None:
        try:
            data = self._port.read(max(1, self._port.in_waiting))
        except Exception as exc:  # noqa: BLE001 - pyserial raises its own types; the link reports it
            asyncio.get_running_loop().remove_reader(self._port.fileno())
            self._rx.fail(LinkError(f"{self.url}: serial port failed: {exc}"))
            return
        if data:
            self._rx.put(bytes(data))

    async def recv(self) -> bytes:
        return await self._rx.get()

    def recv_nowait(self) -> bytes | None:
        return self._rx.get_nowait()

    def send(self, data: bytes) -> None:
        if self._port is None:
            self.stats.tx_dropped += 1
            return
        try:
            n = self._port.write(data)
        except Exception:  # noqa: BLE001 - a full buffer (write timeout 0) or a vanished device
            self.stats.tx_dropped += 1
            return
        self.stats.tx_datagrams += 1
        self.stats.tx_bytes += int(n or 0)

    async def close(self) -> None:
        if self._port is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._port.fileno())
            self._port.close()
            self._port = None


# ----------------------------------------------------------------------------------------------- memory
_PIPES: dict[str, BytePipe] = {}


def register_pipe(name: str, end: BytePipe) -> None:
    """Make ``end`` reachable as ``memory://name`` (one registration per name)."""
    if not isinstance(end, BytePipe):
        raise TypeError(f"a memory pipe needs send(bytes) and async recv(); got {type(end).__name__}")
    if name in _PIPES and _PIPES[name] is not end:
        raise ValueError(f"memory://{name} is already registered")
    _PIPES[name] = end


def unregister_pipe(name: str) -> None:
    _PIPES.pop(name, None)


@contextlib.contextmanager
def registered_pipe(name: str, end: BytePipe) -> Iterator[str]:
    """``with registered_pipe("sitl", end) as url:`` -> ``"memory://sitl"`` for the duration of the block."""
    register_pipe(name, end)
    try:
        yield f"memory://{name}"
    finally:
        unregister_pipe(name)


class PipeTransport:
    """Adapter for an in-memory pipe end (see the module docstring)."""

    datagram = True

    def __init__(self, end: BytePipe, url: str = "memory://<pipe>") -> None:
        if not isinstance(end, BytePipe):
            raise TypeError(f"a memory pipe needs send(bytes) and async recv(); got {type(end).__name__}")
        self.url = url
        self.end = end
        self.stats = TransportStats()
        self._nowait = getattr(end, "recv_nowait", None)

    async def open(self) -> None:
        return None

    async def recv(self) -> bytes:
        data = await self.end.recv()
        self.stats.rx_datagrams += 1
        self.stats.rx_bytes += frame_wire_length(data) if data.__class__ is Frame else len(data)
        return data

    def recv_nowait(self) -> bytes | None:
        if self._nowait is None:
            return None
        data = self._nowait()
        if data is not None:
            self.stats.rx_datagrams += 1
            self.stats.rx_bytes += frame_wire_length(data) if data.__class__ is Frame else len(data)
        return data

    def send(self, data: bytes) -> None:
        self.end.send(data)
        self.stats.tx_datagrams += 1
        self.stats.tx_bytes += len(data)

    async def close(self) -> None:
        return None


def open_transport(target: str | LinkUrl | BytePipe) -> Transport:
    """The transport for a URL (string or parsed) or a pipe end (not yet opened)."""
    if isinstance(target, (str, LinkUrl)):
        url = parse_url(target) if isinstance(target, str) else target
        if url.scheme in ("udpin", "udpout"):
            return UdpTransport(url)
        if url.scheme == "tcpout":
            return TcpClientTransport(url)
        if url.scheme == "tcpin":
            return TcpServerTransport(url)
        if url.scheme == "serial":
            return SerialTransport(url)
        end = _PIPES.get(url.name or "")
        if end is None:
            known = ", ".join(sorted(_PIPES)) or "none"
            raise LinkError(f"{url}: no in-memory pipe registered under {url.name!r} (registered: {known}); "
                            "use companion.link.transport.register_pipe(name, end)")
        return PipeTransport(end, str(url))
    return PipeTransport(target)
