"""One clock for everything: a lockstep virtual clock and a wall clock with a speed factor.

Both are asyncio event loops, so every task in the process (the SITL's physics and MAVLink endpoint, and the
companion's tasks when they share the process) uses the same time through the standard asyncio API —
``loop.time()``, ``asyncio.sleep``, ``loop.call_at``, ``asyncio.timeout`` — without importing this module.

- :class:`VirtualTimeLoop` (lockstep): time is an integer number of microseconds that only moves when every task
  is waiting. Whenever nothing is ready to run, the loop jumps straight to the earliest timer. A run is therefore
  as fast as the CPU allows and bit-reproducible: the same inputs give the same interleaving. Only in-memory
  transports belong in such a loop (real sockets would see simulated time race ahead).
- :class:`ScaledTimeLoop` (wall clock × speed factor): ``time()`` advances ``speed`` simulated seconds per wall
  second and timeouts are scaled accordingly; use it for separate processes and real clients over UDP.

:class:`Clock` is the small integer-microsecond interface the shells use (``now_us``, ``sleep_until_us``), with
:class:`LoopClock` implementing it over whichever loop is running.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import select
import selectors
import time
from collections.abc import Iterator
from typing import Protocol

__all__ = [
    "Clock",
    "LoopClock",
    "ScaledTimeLoop",
    "VirtualTimeLoop",
    "VirtualTimeDeadlock",
    "new_event_loop",
    "frozen_startup_heap",
]


#: a busy lockstep loop (callbacks ready every iteration) polls its file descriptors at least this often
BUSY_POLL_EVERY = 64


class VirtualTimeDeadlock(RuntimeError):
    """The lockstep loop has nothing to run and no timer pending: every task waits on something that never comes."""


class _VirtualSelector(selectors.DefaultSelector):  # type: ignore[misc, valid-type]
    """Polls real file descriptors without blocking; "waiting" advances the virtual clock instead."""

    def __init__(self) -> None:
        super().__init__()
        self.loop: VirtualTimeLoop | None = None
        self._busy = 0

    def select(self, timeout: float | None = None) -> list:  # type: ignore[override]
        if timeout == 0:
            # Callbacks are ready: the descriptors (the loop's self-pipe: signals, call_soon_threadsafe wake-ups)
            # are polled when the loop next waits, and at least every `BUSY_POLL_EVERY` busy iterations, instead
            # of one epoll call per iteration. The callbacks themselves are already queued when a thread wakes
            # the loop, so nothing runs later in virtual time; only a signal is seen up to that many iterations
            # later.
            self._busy += 1
            if self._busy < BUSY_POLL_EVERY:
                return []
        self._busy = 0
        events = super().select(0)
        if events or timeout == 0:
            return events
        loop = self.loop
        assert loop is not None
        if timeout is None:
            if loop._allow_idle_block:  # noqa: SLF001
                return super().select(None)
            raise VirtualTimeDeadlock("virtual-time loop is idle with no timer scheduled")
        # Jump to the earliest timer, computed from its deadline rather than from the float ``timeout`` so that
        # no rounding creeps in (1e-3 µs of slack absorbs the float noise of ``t_us / 1e6``).
        scheduled = loop._scheduled  # noqa: SLF001
        if scheduled:
            target = math.ceil(scheduled[0].when() * 1e6 - 1e-3)
        else:
            target = loop.now_us + math.ceil(timeout * 1e6 - 1e-3)
        loop._advance_us(target - loop.now_us)  # noqa: SLF001
        return []


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on virtual time in integer microseconds (lockstep, discrete-event).

    ``loop.time()`` returns ``now_us / 1e6``. Timers fire in time order, ties in scheduling order.
    """

    def __init__(self, start_us: int = 0, *, allow_idle_block: bool = False) -> None:
        selector = _VirtualSelector()
        super().__init__(selector)
        selector.loop = self
        #: the virtual time, integer µs (a plain attribute, read at every scheduling step; only `_advance_us`
        #: moves it)
        self.now_us = int(start_us)
        self._allow_idle_block = allow_idle_block
        # asyncio runs every timer due before time() + resolution: 1 ns (far below 1 µs, far above the float
        # noise of t_us / 1e6) so that a timer due at µs t never fires at t - 1 (the lockstep runner wakes
        # 1 µs before a block boundary and must run before the tasks due at the boundary)
        self._clock_resolution = 1e-9

    def time(self) -> float:
        return self.now_us / 1e6

    def _advance_us(self, dt_us: int) -> None:
        if dt_us > 0:
            self.now_us += dt_us

    def block_for_us(self, dt_us: int) -> None:
        """A blocking call in virtual time: ``dt_us`` µs pass while the calling task keeps the loop (nothing
        else runs meanwhile; timers due in between fire late). Tests model a starved process with it."""
        if not isinstance(dt_us, int) or dt_us < 0:
            raise ValueError(f"block_for_us: need a non-negative integer of µs, got {dt_us!r}")
        self._advance_us(dt_us)


class _ScaledSelector(selectors.DefaultSelector):  # type: ignore[misc, valid-type]
    """The default selector with wall-clock timeouts divided by the speed factor, waited on to the microsecond.

    epoll (Linux's default selector) takes its timeout in whole milliseconds, rounded up, so a timer due in
    1.0001 ms fired up to 1 ms late (measured on this loaded 2-core machine: a 1.7 ms ``call_at`` woke 415 µs
    late at p50, 4 ms at p90): every 1 kHz task on the wall clock was late by that much. With epoll the wait is
    done by ``select(2)`` (microsecond timeout) on the epoll descriptor, which becomes readable when any
    registered descriptor is ready, then the events are collected without blocking (measured: 100 µs p50,
    107 µs p90, the kernel's timer slack)."""

    def __init__(self, speed: float) -> None:
        super().__init__()
        self.speed = speed
        epoll = getattr(selectors, "EpollSelector", None)
        # kqueue (the BSDs' and macOS's default) waits to the nanosecond already
        self._wait_fd: int | None = self._selector.fileno() if epoll is not None and isinstance(self, epoll) else None

    def select(self, timeout: float | None = None) -> list:  # type: ignore[override]
        if timeout is None:
            return super().select(None)
        t = timeout / self.speed
        fd = self._wait_fd
        if fd is None or t <= 0:
            return super().select(t)
        try:
            select.select((fd,), (), (), t)
        except InterruptedError:  # a signal: the loop's self-pipe has the wake-up
            pass
        return super().select(0)


class ScaledTimeLoop(asyncio.SelectorEventLoop):
    """An asyncio loop whose clock runs at ``speed`` × wall time (1.0 = real time)."""

    def __init__(self, speed: float = 1.0) -> None:
        valid = isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0
        super().__init__(_ScaledSelector(float(speed) if valid else 1.0))
        if not valid:
            self.close()
            raise ValueError(f"speed factor must be a positive number, got {speed!r}")
        self.speed = float(speed)
        self._t0 = time.monotonic()

    def time(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    @property
    def now_us(self) -> int:
        return int(self.time() * 1e6)


def new_event_loop(mode: str = "lockstep", speed: float = 1.0) -> asyncio.AbstractEventLoop:
    """``"lockstep"`` → :class:`VirtualTimeLoop`; ``"wall"`` → :class:`ScaledTimeLoop` at ``speed``."""
    if mode == "lockstep":
        return VirtualTimeLoop()
    if mode == "wall":
        return ScaledTimeLoop(speed)
    raise ValueError(f"clock mode must be 'lockstep' or 'wall', got {mode!r}")


class Clock(Protocol):
    """Integer-microsecond time as the shells see it."""

    def now_us(self) -> int: ...

    async def sleep_until_us(self, t_us: int) -> None: ...


class LoopClock:
    """:class:`Clock` over the running asyncio loop (virtual, scaled or plain)."""

    def __init__(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self._loop = loop

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        return self._loop or asyncio.get_running_loop()

    def now_us(self) -> int:
        loop = self.loop
        now = getattr(loop, "now_us", None)
        return int(now) if now is not None else round(loop.time() * 1e6)

    async def sleep_until_us(self, t_us: int) -> None:
        loop = self.loop
        fut = loop.create_future()
        handle = loop.call_at(t_us / 1e6, _set_done, fut)
        try:
            await fut
        finally:
            handle.cancel()


def _set_done(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


@contextlib.contextmanager
def frozen_startup_heap() -> Iterator[None]:
    """Run a flight with the objects that exist at its start moved out of the cyclic garbage collector's reach
    (`gc.freeze`; `gc.unfreeze` after). A full collection otherwise walks every module, table and compiled
    kernel the process loaded: measured 117 ms for one such collection inside a 30 s hover (two per flight),
    which on the wall clock is 117 ms of every task late at once; frozen, 3.6 ms. The garbage made during the
    flight is collected as before."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
