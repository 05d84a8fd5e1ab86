"""The asyncio shell of the link: ``async with VehicleLink.connect(url) as link:``.

It owns a transport and a :class:`~companion.link.vehicle_link.VehicleLinkCore` and runs two tasks in one
``asyncio.TaskGroup``:

- **rx**: ``await transport.recv()`` -> ``core.receive(data, now_us)`` -> dispatch;
- **tick**: sleeps until ``core.next_deadline_us()`` (woken early when a command starts) -> ``core.on_tick``:
  heartbeat, vehicle-loss watchdog, command retries/timeouts, stream requests, rate checks.

There is no tx task: every send is a non-blocking write into the transport (UDP ``sendto``, a pipe, a TCP
buffer bounded by the transport), so setpoints leave at the moment they are produced.

Time comes from the running loop only (``loop.now_us`` when the loop has it, as the SITL's virtual and scaled
loops do, else ``round(loop.time() * 1e6)``), so the link runs unchanged on a lockstep virtual-time loop, a
scaled wall clock, or plain asyncio.

**Queues** (one consumer each; ``async for x in link.imu``, ``await q.get()``, ``q.get_nowait()``,
``q.drain()``):

============== ================ ======= ==================================================================
queue          item             size    policy when full
============== ================ ======= ==================================================================
``imu``        ImuSample        2048    drop the oldest, count it in ``q.dropped`` and log a warning the first
                                        time; ``ImuSample.index`` has a gap where samples were lost
``uwb``        UwbRange         256     drop the oldest, counted (ranges of different anchors must not
                                        overwrite each other)
``statustext`` StatusText       64      drop the oldest, counted
``rate_warnings`` RateWarning   32      drop the oldest, counted (also logged)
``esc``        EscSample        1       latest wins, counted
``attitude``   AttitudeSample   1       latest wins, counted
``local_position`` LocalPosition 1      latest wins, counted
``status``     VehicleStatus    1       latest wins, counted (``link.status`` is always the latest)
============== ================ ======= ==================================================================

**Commands** are coroutines that return the :class:`CommandOutcome` or raise :class:`CommandDenied` /
:class:`CommandTimeout` / :class:`NotConnected` (MAVSDK style: ``CommandDenied(result, "arm()")``). Their
protocol timeouts (0.5 s × 4 tries, 3 s per IN_PROGRESS update) are built in; scope anything longer yourself
with ``asyncio.timeout``. Leaving the ``async with`` block cancels both tasks and closes the transport.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import time
from collections.abc import AsyncIterator, Callable, Sequence
from typing import Any, Generic, TypeVar

from companion.link import constants as C
from companion.link.command_client import error_for
from companion.link.messages import (
    AttitudeSample,
    CommandOutcome,
    CommandProgress,
    EscSample,
    ImuSample,
    LinkState,
    LinkStateChanged,
    LocalPosition,
    RateWarning,
    StatusText,
    StreamRate,
    UwbRange,
    VehicleStatus,
)
from companion.link.signing import load_signing_key, signing_timestamp_from_unix
from companion.link.transport import BytePipe, Transport, open_transport
from companion.link.urls import LinkUrl
from companion.link.vehicle_link import LinkConfig, LinkStats, VehicleLinkCore
from uwbproto import mavlink as M
from uwbproto import px4 as PX4

log = logging.getLogger("companion.link")
T = TypeVar("T")
RX_BATCH = 64  # datagrams handled before the rx task yields to the loop

IMU_QUEUE_SIZE = 2048
UWB_QUEUE_SIZE = 256


class SampleQueue(Generic[T]):
    """A bounded single-consumer queue that drops its **oldest** item when full and counts the drops.

    ``maxsize=1`` is "latest wins". Never blocks the producer (the link's rx task).
    """

    def __init__(self, name: str, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"queue {name}: maxsize must be >= 1, got {maxsize}")
        self.name = name
        self.maxsize = maxsize
        self.dropped = 0
        self.put_count = 0
        self._q: collections.deque[T] = collections.deque()
        # the consumer waiting in `get` (a bare future per wait, resolved by the first put after it: one
        # wake-up per burst, like an asyncio.Event, without the Event's waiter bookkeeping)
        self._waiter: asyncio.Future[None] | None = None
        self._warned = False

    def put(self, item: T) -> None:
        self.put_count += 1
        q = self._q
        if len(q) >= self.maxsize:
            q.popleft()
            self.dropped += 1
            if self.maxsize > 1 and not self._warned:
                self._warned = True
                log.warning("link queue %s full (%d): dropping the oldest items (counted in .dropped)",
                            self.name, self.maxsize)
        q.append(item)
        w = self._waiter
        if w is not None:
            self._waiter = None
            if not w.done():
                w.set_result(None)

    def qsize(self) -> int:
        return len(self._q)

    def get_nowait(self) -> T | None:
        return self._q.popleft() if self._q else None

    def drain(self) -> list[T]:
        """Everything waiting, oldest first."""
        items = list(self._q)
        self._q.clear()
        return items

    async def get(self) -> T:
        q = self._q
        while not q:
            w = self._waiter
            if w is None or w.done():
                w = self._waiter = asyncio.get_running_loop().create_future()
            await w
        return q.popleft()

    def __aiter__(self) -> AsyncIterator[T]:
        return self

    async def __anext__(self) -> T:
        return await self.get()


class VehicleLink:
    """The companion's link to its vehicle (use :meth:`connect`)."""

    def __init__(self, transport: Transport, config: LinkConfig, *, imu_queue_size: int = IMU_QUEUE_SIZE,
                 uwb_queue_size: int = UWB_QUEUE_SIZE) -> None:
        self._loop = asyncio.get_running_loop()
        self.transport = transport
        self.config = config
        self.core = VehicleLinkCore(config, now_us=self.now_us(),
                                    signing_timestamp=signing_timestamp_from_unix(time.time()))
        self.imu: SampleQueue[ImuSample] = SampleQueue("imu", imu_queue_size)
        self.uwb: SampleQueue[UwbRange] = SampleQueue("uwb", uwb_queue_size)
        self.esc: SampleQueue[EscSample] = SampleQueue("esc", 1)
        self.attitude: SampleQueue[AttitudeSample] = SampleQueue("attitude", 1)
        self.local_position: SampleQueue[LocalPosition] = SampleQueue("local_position", 1)
        self.status_updates: SampleQueue[VehicleStatus] = SampleQueue("status", 1)
        self.statustext: SampleQueue[StatusText] = SampleQueue("statustext", 64)
        self.rate_warnings: SampleQueue[RateWarning] = SampleQueue("rate_warnings", 32)
        self._queues: dict[type, SampleQueue[Any]] = {
            ImuSample: self.imu, UwbRange: self.uwb, EscSample: self.esc, AttitudeSample: self.attitude,
            LocalPosition: self.local_position, VehicleStatus: self.status_updates,
            StatusText: self.statustext, RateWarning: self.rate_warnings,
        }
        self._futures: dict[int, asyncio.Future[CommandOutcome]] = {}
        self._state_callbacks: list[Callable[[LinkStateChanged], None]] = []
        self._state_changed = asyncio.Event()
        self._wake = asyncio.Event()
        self.state_history: collections.deque[LinkStateChanged] = collections.deque(maxlen=64)

    # ------------------------------------------------------------------------------------------ connect
    @classmethod
    @contextlib.asynccontextmanager
    async def connect(cls, target: str | LinkUrl | BytePipe, *, config: LinkConfig | None = None,
                      imu_queue_size: int = IMU_QUEUE_SIZE,
                      uwb_queue_size: int = UWB_QUEUE_SIZE) -> AsyncIterator[VehicleLink]:
        """Open the transport (bind/connect errors are raised here), start the link, yield it; on exit stop
        both tasks and close the transport. ``target``: a URL (see :mod:`companion.link.urls`) or an in-memory
        pipe end. A ``config.signing_key_file`` is read first (:class:`~companion.link.signing.SigningKeyError`,
        a ValueError, if it is unusable: the link does not start)."""
        config = config or LinkConfig()
        if config.signing_key is None and config.signing_key_file:
            config = dataclasses.replace(config, signing_key=load_signing_key(config.signing_key_file))
        transport = open_transport(target)
        await transport.open()
        body_error: Exception | None = None
        try:
            link = cls(transport, config or LinkConfig(), imu_queue_size=imu_queue_size,
                       uwb_queue_size=uwb_queue_size)
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(link._rx_loop(), name="link-rx"),
                         tg.create_task(link._tick_loop(), name="link-tick")]
                try:
                    yield link
                except Exception as exc:  # noqa: BLE001 - re-raised below, unwrapped
                    # An error of the caller's block leaves as itself, not wrapped in the TaskGroup's
                    # ExceptionGroup; cancellation and the link's own failures go through the group.
                    body_error = exc
                finally:
                    for t in tasks:
                        t.cancel()
                    for fut in link._futures.values():
                        fut.cancel()
            if body_error is not None:
                raise body_error
        finally:
            with contextlib.suppress(Exception):
                async with asyncio.timeout(C.TRANSPORT_CLOSE_TIMEOUT_S):
                    await transport.close()

    # ------------------------------------------------------------------------------------------- time
    def now_us(self) -> int:
        """Loop time in integer µs."""
        n = getattr(self._loop, "now_us", None)
        if n.__class__ is int:
            return n  # type: ignore[return-value]
        return int(n) if n is not None else round(self._loop.time() * 1e6)

    def vehicle_time_us(self) -> int | None:
        """Estimated vehicle boot time now (from the HIGHRES_IMU stamps), µs; None before the first sample."""
        return self.core.vehicle_time_us(self.now_us())

    # ------------------------------------------------------------------------------------------- state
    @property
    def state(self) -> LinkState:
        return self.core.state

    @property
    def status(self) -> VehicleStatus | None:
        """Latest :class:`VehicleStatus` (None before the first HEARTBEAT)."""
        return self.core.status

    @property
    def stats(self) -> LinkStats:
        return self.core.stats

    @property
    def target_system(self) -> int | None:
        return self.core.target_system

    def rates(self) -> dict[str, StreamRate]:
        """Requested/expected vs measured message rates now."""
        return self.core.rates(self.now_us())

    def queue_drops(self) -> dict[str, int]:
        """Items dropped by each sample queue (consumer too slow)."""
        return {q.name: q.dropped for q in self._queues.values()}

    def on_state_change(self, callback: Callable[[LinkStateChanged], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on every state change (in the rx/tick task; keep it short). Returns a
        function that removes it."""
        self._state_callbacks.append(callback)
        return lambda: self._state_callbacks.remove(callback)

    async def wait_state(self, state: LinkState) -> None:
        """Wait until the link is in ``state`` (scope it with ``asyncio.timeout``)."""
        while self.core.state != state:
            self._state_changed.clear()
            await self._state_changed.wait()

    async def wait_connected(self) -> None:
        await self.wait_state(LinkState.CONNECTED)

    # ---------------------------------------------------------------------------------------- commands
    async def command_long(self, command: int, *params: float | None,
                           call: str | None = None) -> CommandOutcome:
        """Send COMMAND_LONG ``command`` (missing params NaN); return its outcome or raise its error."""
        token, outs = self.core.command(command, params, self.now_us(), call=call)
        fut: asyncio.Future[CommandOutcome] = self._loop.create_future()
        self._futures[token] = fut
        self._send(outs)
        self._wake.set()
        try:
            outcome = await fut
        finally:
            self._futures.pop(token, None)
        err = error_for(outcome)
        if err is not None:
            raise err
        return outcome

    async def arm(self, *, force: bool = False) -> CommandOutcome:
        return await self.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, *self.core.arm_params(True, force),
                                       call="arm()")

    async def disarm(self, *, force: bool = False) -> CommandOutcome:
        return await self.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, *self.core.arm_params(False, force),
                                       call="disarm()")

    async def set_mode(self, mode: str) -> CommandOutcome:
        """DO_SET_MODE to a PX4 mode by name (``"OFFBOARD"``, ``"AUTO.LOITER"``/``"HOLD"``, ``"AUTO.LAND"``…);
        waits for PX4's second ACK (the commander's verdict)."""
        params = self.core.set_mode_params(mode)
        name = PX4.px4_mode_name(PX4.px4_custom_mode(int(params[1]), int(params[2])))
        return await self.command_long(M.MAV_CMD_DO_SET_MODE, *params, call=f"set_mode({name})")

    async def takeoff(self, altitude_amsl_m: float | None = None) -> CommandOutcome:
        """NAV_TAKEOFF; without an altitude PX4 climbs to ``MIS_TAKEOFF_ALT`` above home (params NaN)."""
        return await self.command_long(M.MAV_CMD_NAV_TAKEOFF, None, None, None, None, None, None,
                                       altitude_amsl_m, call="takeoff()")

    async def land(self) -> CommandOutcome:
        """NAV_LAND at the current position (all params NaN)."""
        return await self.command_long(M.MAV_CMD_NAV_LAND, call="land()")

    async def request_message(self, msgid: int) -> CommandOutcome:
        """MAV_CMD_REQUEST_MESSAGE: ask the vehicle to send message ``msgid`` once."""
        return await self.command_long(M.MAV_CMD_REQUEST_MESSAGE, float(msgid),
                                       call=f"request_message({msgid})")

    # ------------------------------------------------------------------------------------------- sends
    def send_odometry(self, t_us: int, position_enu_m: Sequence[float],
                      q_enu_flu: Sequence[float] | None = None, **kwargs: Any) -> None:
        """ODOMETRY to the vehicle (external vision). ``t_us``: vehicle time of the estimate; position m ENU,
        attitude body FLU -> ENU, velocity (``velocity_enu_m_s`` or ``velocity_flu_m_s``), covariances and
        ``quality``: see :func:`companion.link.outbound.odometry_payload`."""
        self.transport.send(self.core.odometry(t_us, position_enu_m, q_enu_flu, **kwargs))

    def send_position_target(self, *, position_enu_m: Sequence[float] | None = None,
                             velocity_enu_m_s: Sequence[float] | None = None,
                             acceleration_enu_m_s2: Sequence[float] | None = None,
                             yaw_enu_rad: float | None = None,
                             yaw_rate_enu_rad_s: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED from an ENU setpoint (m, m/s, m/s², rad, rad/s; None = not set)."""
        self.transport.send(self.core.position_target(
            self.now_us(), position_enu_m=position_enu_m, velocity_enu_m_s=velocity_enu_m_s,
            acceleration_enu_m_s2=acceleration_enu_m_s2, yaw_enu_rad=yaw_enu_rad,
            yaw_rate_enu_rad_s=yaw_rate_enu_rad_s))

    def send_attitude_target(self, *, thrust: float, body_rate_flu_rad_s: Sequence[float] | None = None,
                             q_enu_flu: Sequence[float] | None = None) -> None:
        """SET_ATTITUDE_TARGET: collective thrust (normalised 0..1) with body rates (FLU, rad/s) and/or an
        attitude."""
        self.transport.send(self.core.attitude_target(self.now_us(), thrust=thrust,
                                                      body_rate_flu_rad_s=body_rate_flu_rad_s,
                                                      q_enu_flu=q_enu_flu))

    def send_motor_thrust(self, thrust_n: Sequence[float]) -> None:
        """MOTOR_THRUST_SETPOINT: thrust per motor in N (motor order, NaN = off)."""
        t = self.vehicle_time_us()
        self.transport.send(self.core.motor_thrust(t if t is not None else self.now_us(), thrust_n))

    # ------------------------------------------------------------------------------------------ internals
    def _send(self, outs: list[object]) -> None:
        for o in outs:
            if type(o) is bytes:
                self.transport.send(o)

    def _dispatch(self, outs: list[object]) -> None:
        send = self.transport.send
        queues = self._queues
        for o in outs:
            kind = type(o)
            if kind is bytes:
                send(o)  # type: ignore[arg-type]
                continue
            q = queues.get(kind)
            if q is not None:
                q.put(o)
                if kind is RateWarning:
                    self._log_rate(o)  # type: ignore[arg-type]
                continue
            if kind is CommandOutcome:
                fut = self._futures.get(o.token)  # type: ignore[attr-defined]
                if fut is not None and not fut.done():
                    fut.set_result(o)  # type: ignore[arg-type]
            elif kind is LinkStateChanged:
                self._on_state(o)  # type: ignore[arg-type]
            elif kind is CommandProgress:
                log.debug("%s in progress: %d %%", o.call, o.progress)  # type: ignore[attr-defined]

    def _on_state(self, ev: LinkStateChanged) -> None:
        self.state_history.append(ev)
        if ev.state == LinkState.LOST:
            log.warning("vehicle %d lost: no HEARTBEAT for %.1f s", ev.sysid,
                        (ev.t_us - (ev.last_heartbeat_us or ev.t_us)) / 1e6)
        else:
            log.info("vehicle %d/%d %s", ev.sysid, ev.compid, ev.state.value)
        self._state_changed.set()
        for cb in list(self._state_callbacks):
            cb(ev)

    @staticmethod
    def _log_rate(w: RateWarning) -> None:
        r = w.rate
        if r.ok:
            log.info("%s back at %.1f Hz (requested %.1f Hz)", r.name, r.measured_hz, r.requested_hz)
        else:
            log.warning("%s arrives at %.1f Hz, requested %.1f Hz", r.name, r.measured_hz, r.requested_hz)

    async def _rx_loop(self) -> None:
        """What the transport has: the first datagram awaited, then what is already waiting (at most
        `RX_BATCH` more) without a scheduler round-trip. The burst is decoded at one loop time into one output
        list and dispatched once: the same outputs in the same order as datagram by datagram (nothing else runs
        in between), except that a datagram which changed the link's state or deadline (a HEARTBEAT that
        connects, a COMMAND_ACK: ``core.deadline_changed``) has its outputs dispatched before the next one is
        decoded, so the state callbacks see the link as of that datagram."""
        tr = self.transport
        core = self.core
        receive = core.receive
        datagram = tr.datagram
        nowait = getattr(tr, "recv_nowait", None)
        while True:
            data = await tr.recv()
            now = self.now_us()
            out = receive(data, now, datagram=datagram)
            if nowait is not None:
                for _ in range(RX_BATCH):
                    more = nowait()
                    if more is None:
                        break
                    if core.deadline_changed:
                        self._dispatch(out)
                        out = []
                        self._rearm_tick()
                    receive(more, now, datagram=datagram, out=out)
                else:
                    self._dispatch(out)
                    out = []
                    await asyncio.sleep(0)  # a long burst: let the other tasks run
            self._dispatch(out)
            if core.deadline_changed:
                self._rearm_tick()

    def _rearm_tick(self) -> None:
        """Received input moved the core's next deadline: wake the tick task to re-arm its timer."""
        self.core.deadline_changed = False
        self._wake.set()

    async def _tick_loop(self) -> None:
        core = self.core
        while True:
            self._dispatch(core.on_tick(self.now_us()))
            delay_us = core.next_deadline_us() - self.now_us()
            if delay_us <= 0:
                await asyncio.sleep(0)
                continue
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay_us / 1e6):
                    await self._wake.wait()

