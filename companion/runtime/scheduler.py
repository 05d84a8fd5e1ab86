"""Fixed-rate tasks on the injectable clock, with measured rates, lateness and missed deadlines.

The clock is the **running event loop's**: ``loop.now_us`` when the loop has it (the SITL's
lockstep `VirtualTimeLoop` and `ScaledTimeLoop`), else ``round(loop.time() · 10⁶)``. The scheduler never reads
the wall clock for scheduling; it reads ``time.perf_counter_ns`` only to measure how long a task's body took
(the CPU profile, never logged into the deterministic flight log).

Deadlines are integer microseconds on a fixed grid: run k of a task with period T is due at ``t0 + k·T`` (no
accumulated floats, no drift). After each run the task sleeps until its next deadline (``loop.call_at``). When
it wakes ``lateness = now − deadline`` (µs, loop time) is recorded; if it wakes a whole period late or more,
the deadlines it slept through are **missed** (counted, not run in a burst) and the task resumes on the grid.

Event-driven tasks (the estimator runs once per block of IMU samples) use :meth:`Scheduler.event_task` and report
their runs themselves (`TaskMeter.record_block`: n samples, one lateness per block).

Per task: runs, missed deadlines, the rate over the last statistics window, lateness p50/p99/max over the
window and over the whole run, and the body's execution time (wall, µs). `Scheduler.sched_record` builds the
``sched/stats`` telemetry record (`companion.telemetry.SchedRecord`).
"""

from __future__ import annotations

import asyncio
import inspect
import math
import time
from array import array
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from companion.telemetry.records import SchedRecord, TaskStats

__all__ = ["loop_now_us", "sleep_until_us", "WakeableSleep", "TaskMeter", "TaskSnapshot", "Scheduler", "percentile"]


def loop_now_us(loop: asyncio.AbstractEventLoop | None = None) -> int:
    """The running loop's time in integer µs."""
    lp = loop or _running_loop()
    try:
        n = lp.now_us  # type: ignore[attr-defined]
    except AttributeError:
        return round(lp.time() * 1e6)
    if n.__class__ is int:
        return n
    return int(n) if n is not None else round(lp.time() * 1e6)


_running_loop = asyncio.get_running_loop


async def sleep_until_us(t_us: int) -> None:
    """Sleep until loop time ``t_us`` (returns at once if it has passed)."""
    loop = asyncio.get_running_loop()
    if t_us <= loop_now_us(loop):
        await asyncio.sleep(0)
        return
    fut = loop.create_future()
    handle = loop.call_at(t_us / 1e6, _wake, fut)
    try:
        await fut
    except BaseException:
        handle.cancel()  # woken otherwise (cancelled): the timer must not stay armed; after it fired there is none
        raise


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class WakeableSleep:
    """`sleep_until_us` that another task (or a callback in the loop) can cut short with `wake` — one timer per
    sleep, like `sleep_until_us`, so the loop runs the same callbacks in the same order when nothing wakes it."""

    def __init__(self) -> None:
        self._fut: asyncio.Future[None] | None = None

    async def until_us(self, t_us: int) -> None:
        """Sleep until loop time ``t_us`` or the next `wake`, whichever comes first."""
        loop = asyncio.get_running_loop()
        if t_us <= loop_now_us(loop):
            await asyncio.sleep(0)
            return
        self._fut = fut = loop.create_future()
        handle = loop.call_at(t_us / 1e6, _wake, fut)
        try:
            await fut
        finally:
            handle.cancel()  # woken early (or cancelled): the timer must not stay armed
            self._fut = None

    def wake(self) -> None:
        """End the current sleep now (nothing when none is running)."""
        if self._fut is not None:
            _wake(self._fut)


def percentile(values: array | list[int] | list[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100]) of ``values``; NaN if empty."""
    n = len(values)
    if n == 0:
        return math.nan
    s = sorted(values)
    k = min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1))
    return float(s[k])


def _p50_p99_max(values: array) -> tuple[float, float, float]:
    """`percentile` 50 and 99 and the maximum of ``values`` from one sort (NaN if empty)."""
    n = len(values)
    if n == 0:
        return math.nan, math.nan, math.nan
    s = sorted(values)
    return (float(s[min(n - 1, max(0, math.ceil(0.5 * n) - 1))]),
            float(s[min(n - 1, max(0, math.ceil(0.99 * n) - 1))]), float(s[-1]))


@dataclass(frozen=True, slots=True)
class TaskSnapshot:
    """Figures of one task: over the last window (``rate_hz``, ``lateness_*_us``) and cumulative (``runs``,
    ``missed``, ``run_*``). Lateness in µs of loop time; execution time in µs of wall time."""

    name: str
    target_rate_hz: float
    rate_hz: float
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    runs: int
    missed: int
    exec_p50_us: float
    exec_max_us: float

    def as_task_stats(self) -> TaskStats:
        return TaskStats(self.name[:16], self.target_rate_hz, self.rate_hz, self.lateness_p50_us,
                         self.lateness_p99_us, self.lateness_max_us, self.runs, self.missed)


class TaskMeter:
    """Counters of one task. ``record(lateness_us, exec_ns, t_us)`` after each run."""

    __slots__ = ("name", "target_rate_hz", "period_us", "runs", "missed", "first_us",
                 "_win_runs", "_win_lateness", "_win_start_us", "_all_lateness", "_all_exec", "_keep_all")

    def __init__(self, name: str, target_rate_hz: float, *, keep_all: bool = True) -> None:
        self.name = name
        self.target_rate_hz = float(target_rate_hz)
        self.period_us = int(round(1e6 / target_rate_hz)) if target_rate_hz > 0 else 0
        self.runs = 0
        self.missed = 0
        self.first_us: int | None = None
        self._win_runs = 0
        self._win_lateness: array = array("q")
        self._win_start_us: int | None = None
        self._keep_all = keep_all
        self._all_lateness: array = array("q")
        self._all_exec: array = array("q")

    def start(self, t_us: int) -> None:
        if self._win_start_us is None:
            self._win_start_us = t_us
        if self.first_us is None:
            self.first_us = t_us

    def record(self, lateness_us: int, exec_ns: int, t_us: int) -> None:
        self.runs += 1
        self._win_runs += 1
        self._win_lateness.append(lateness_us)
        if self._win_start_us is None:
            self._win_start_us = t_us
        if self.first_us is None:
            self.first_us = t_us
        if self._keep_all:
            self._all_lateness.append(lateness_us)
            self._all_exec.append(exec_ns)

    def record_block(self, n: int, lateness_us: int, exec_ns: int, t_us: int) -> None:
        """``n`` runs handled as one block (one lateness and one execution time for the block)."""
        self.runs += n - 1
        self._win_runs += n - 1
        self.record(lateness_us, exec_ns, t_us)

    def miss(self, n: int = 1) -> None:
        self.missed += n

    def window(self, now_us: int) -> TaskSnapshot:
        """Figures over the window since the last call (then a new window starts)."""
        rate, p50, p99, mx = self._next_window(now_us)
        return TaskSnapshot(self.name, self.target_rate_hz, rate, p50, p99, mx, self.runs, self.missed,
                            self._exec_percentile(50), self._exec_max())

    def window_stats(self, now_us: int) -> TaskStats:
        """`window` as the ``sched/stats`` entry (loop-time figures only: the run's execution-time percentile,
        a sort of every run so far, is not computed)."""
        rate, p50, p99, mx = self._next_window(now_us)
        return TaskStats(self.name[:16], self.target_rate_hz, rate, p50, p99, mx, self.runs, self.missed)

    def _next_window(self, now_us: int) -> tuple[float, float, float, float]:
        start = self._win_start_us
        dt = (now_us - start) * 1e-6 if start is not None else 0.0
        rate = self._win_runs / dt if dt > 0 else math.nan
        p50, p99, mx = _p50_p99_max(self._win_lateness)
        self._win_runs = 0
        self._win_lateness = array("q")
        self._win_start_us = now_us
        return rate, p50, p99, mx

    def total(self, duration_s: float) -> TaskSnapshot:
        """Figures over the whole run (``duration_s`` of loop time since the task started)."""
        lat = self._all_lateness
        rate = self.runs / duration_s if duration_s > 0 else math.nan
        return TaskSnapshot(self.name, self.target_rate_hz, rate, percentile(lat, 50), percentile(lat, 99),
                            float(max(lat)) if lat else math.nan, self.runs, self.missed,
                            self._exec_percentile(50), self._exec_max())

    def exec_us(self) -> array:
        return self._all_exec

    def _exec_percentile(self, q: float) -> float:
        return percentile(self._all_exec, q) * 1e-3 if self._all_exec else math.nan

    def _exec_max(self) -> float:
        return max(self._all_exec) * 1e-3 if self._all_exec else math.nan


Body = Callable[[int], Awaitable[None] | None]


class Scheduler:
    """Runs fixed-rate task bodies on the loop clock and keeps their `TaskMeter` s.

    ``await sched.run_periodic("odometry", 50.0, body)`` runs ``body(deadline_us)`` every 20 ms until
    cancelled (use it as a TaskGroup task). Bodies may be plain functions or coroutines; they must not block.
    """

    def __init__(self) -> None:
        self.meters: dict[str, TaskMeter] = {}
        self.started_us: int | None = None
        self._order: list[str] = []

    def meter(self, name: str, target_rate_hz: float) -> TaskMeter:
        m = self.meters.get(name)
        if m is None:
            m = self.meters[name] = TaskMeter(name, target_rate_hz)
            self._order.append(name)
        return m

    def event_task(self, name: str, target_rate_hz: float) -> TaskMeter:
        """A meter for a task that runs on events (it calls ``meter.record`` itself)."""
        return self.meter(name, target_rate_hz)

    async def run_periodic(self, name: str, rate_hz: float, body: Body, *,
                           ready: asyncio.Event | None = None, phase_us: int = 0) -> None:
        """Run ``body(deadline_us)`` at ``rate_hz`` on the grid ``k · period + phase_us`` of loop time."""
        m = self.meter(name, rate_hz)
        period = m.period_us
        if period <= 0:
            raise ValueError(f"task {name}: rate must be > 0 Hz, got {rate_hz}")
        now = loop_now_us()
        if self.started_us is None:
            self.started_us = now
        m.start(now)
        deadline = ((now - phase_us) // period + 1) * period + phase_us
        is_coro = inspect.iscoroutinefunction(body)
        perf = time.perf_counter_ns
        if ready is not None:
            ready.set()
        while True:
            await sleep_until_us(deadline)
            now = loop_now_us()
            late = now - deadline
            if late >= period:
                skipped = late // period
                m.miss(skipped)
                deadline += skipped * period
                late = now - deadline
            t0 = perf()
            if is_coro:
                await body(deadline)  # type: ignore[misc]
            else:
                body(deadline)
            m.record(late, perf() - t0, now)
            deadline += period

    def windows(self, now_us: int) -> list[TaskSnapshot]:
        """Per-task figures over the window since the last call (the ``sched/stats`` period)."""
        return [self.meters[n].window(now_us) for n in self._order]

    def totals(self, now_us: int) -> list[TaskSnapshot]:
        """Per-task figures over the whole run (each task since its own start)."""
        out = []
        for n in self._order:
            m = self.meters[n]
            t0 = m.first_us if m.first_us is not None else now_us
            out.append(m.total((now_us - t0) * 1e-6))
        return out

    def sched_record(self, now_us: int, window_s: float) -> SchedRecord:
        """``sched/stats`` record of the current window (starts a new window)."""
        tasks = tuple(self.meters[n].window_stats(now_us) for n in self._order)
        return SchedRecord(int(now_us), float(window_s), tasks)
