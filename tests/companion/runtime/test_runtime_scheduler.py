"""The scheduler on the lockstep virtual clock: integer-µs grid deadlines, measured rates, lateness, missed
deadlines, the sched/stats record (virtual time: deterministic, no sleeps)."""

from __future__ import annotations

import asyncio

import pytest

from companion.runtime.scheduler import Scheduler, TaskMeter, WakeableSleep, loop_now_us, percentile, sleep_until_us
from companion.telemetry import decode_payload, encode
from companion.telemetry.records import SchedRecord
from sitl.clock import VirtualTimeLoop

pytestmark = pytest.mark.timeout(30)


def run_virtual(coro_fn):  # noqa: ANN001, ANN201
    with asyncio.Runner(loop_factory=VirtualTimeLoop) as r:
        return r.run(coro_fn())


def test_a_50_hz_task_runs_on_the_integer_microsecond_grid_with_zero_lateness() -> None:
    times: list[int] = []

    async def main() -> Scheduler:
        sched = Scheduler()
        await sleep_until_us(3_333)  # start off the grid
        body = lambda d: times.append(loop_now_us())  # noqa: E731
        task = asyncio.ensure_future(sched.run_periodic("odometry", 50.0, body))
        await sleep_until_us(3_333 + 10_000_000)
        task.cancel()
        return sched

    sched = run_virtual(main)
    assert len(times) == 500
    assert times[0] == 20_000 and all(b - a == 20_000 for a, b in zip(times, times[1:], strict=False))
    tot = sched.totals(3_333 + 10_000_000)[0]
    assert tot.runs == 500 and tot.missed == 0
    assert tot.lateness_p50_us == 0.0 and tot.lateness_max_us == 0.0
    assert tot.rate_hz == pytest.approx(50.0, rel=1e-3)


def test_a_body_that_overruns_misses_whole_deadlines_and_resumes_on_the_grid() -> None:
    starts: list[int] = []

    async def slow(deadline_us: int) -> None:
        starts.append(loop_now_us())
        if len(starts) == 3:
            await asyncio.sleep(0.065)  # 65 ms: the 20 ms deadlines at +20, +40, +60 ms are missed

    async def main() -> Scheduler:
        sched = Scheduler()
        task = asyncio.ensure_future(sched.run_periodic("slow", 50.0, slow))
        await sleep_until_us(400_000)
        task.cancel()
        return sched

    sched = run_virtual(main)
    assert starts[:3] == [20_000, 40_000, 60_000]
    # the third run ended at 125 ms: the deadline of 80, 100 ms are missed, 120 ms runs 5 ms late
    assert starts[3] == 125_000 and starts[4] == 140_000
    m = sched.meters["slow"]
    assert m.missed == 2
    tot = sched.totals(400_000)[0]
    assert tot.lateness_max_us == 5_000.0 and tot.runs == len(starts)


def test_window_figures_rate_and_percentiles_reset_each_window() -> None:
    m = TaskMeter("estimator", 1000.0)
    m.start(0)
    for k in range(1000):
        m.record(lateness_us=k % 100, exec_ns=50_000, t_us=k * 1000)
    w = m.window(1_000_000)
    assert w.rate_hz == pytest.approx(1000.0) and w.runs == 1000
    assert w.lateness_p50_us == 49.0 and w.lateness_p99_us == 98.0 and w.lateness_max_us == 99.0
    assert w.exec_p50_us == pytest.approx(50.0)
    m.record(7, 1, 1_500_000)
    w2 = m.window(2_000_000)
    assert w2.rate_hz == pytest.approx(1.0) and w2.lateness_max_us == 7.0 and w2.runs == 1001


def test_percentile_is_nearest_rank() -> None:
    assert percentile([], 50) != percentile([], 50)  # NaN
    assert percentile([5], 99) == 5.0
    assert percentile(list(range(1, 101)), 99) == 99.0
    assert percentile(list(range(1, 101)), 50) == 50.0


def test_the_sched_record_carries_every_task_and_round_trips() -> None:
    async def main() -> SchedRecord:
        sched = Scheduler()
        tasks = [asyncio.ensure_future(sched.run_periodic(n, hz, lambda d: None))
                 for n, hz in (("odometry", 50.0), ("setpoint", 50.0), ("health", 5.0))]
        meter = sched.event_task("estimator", 1000.0)
        for k in range(1000):
            await sleep_until_us((k + 1) * 1000)
            meter.record(0, 1000, loop_now_us())
        rec = sched.sched_record(loop_now_us(), 1.0)
        for t in tasks:
            t.cancel()
        return rec

    rec = run_virtual(main)
    names = [t.name for t in rec.tasks]
    assert sorted(names) == ["estimator", "health", "odometry", "setpoint"]
    by = {t.name: t for t in rec.tasks}
    assert by["odometry"].rate_hz == pytest.approx(50.0, rel=0.03) and by["health"].target_rate_hz == 5.0
    assert by["estimator"].runs == 1000
    seq, back = decode_payload("sched/stats", encode(rec, 3))
    assert [t.name for t in back.tasks] == names and seq == 3


def test_the_sched_stats_window_has_the_loop_time_figures_of_the_full_window() -> None:
    a, b = TaskMeter("failsafe", 500.0), TaskMeter("failsafe", 500.0)
    for m in (a, b):
        m.start(0)
        for k in range(700):
            m.record(lateness_us=(k * 37) % 1000, exec_ns=1000 + k, t_us=k * 2000)
        m.miss(3)
    full, stats = a.window(1_400_000), b.window_stats(1_400_000)
    assert stats == full.as_task_stats()
    assert (stats.lateness_p50_us, stats.lateness_p99_us, stats.lateness_max_us) == (
        percentile([(k * 37) % 1000 for k in range(700)], 50),
        percentile([(k * 37) % 1000 for k in range(700)], 99), 999.0)
    assert stats.runs == 700 and stats.missed_deadlines == 3 and stats.rate_hz == pytest.approx(500.0)
    b.record(5, 1, 1_500_000)  # the next window starts empty
    nxt = b.window_stats(2_000_000)
    assert nxt.lateness_max_us == 5.0 and nxt.rate_hz == pytest.approx(1 / 0.6)


def test_a_wakeable_sleep_ends_at_its_time_or_at_the_wake_and_leaves_no_timer() -> None:
    """The flight director's plan poll (`FlightDirector.request_land` wakes it): 50 ms polls on the virtual
    clock end on time; a wake at 12.5 ms into a poll ends that poll then, and its timer is gone."""

    async def main() -> tuple[list[int], int, int]:
        loop = asyncio.get_running_loop()
        s = WakeableSleep()
        ends = []
        for k in range(1, 4):
            await s.until_us(k * 50_000)
            ends.append(loop_now_us())
        loop.call_at(0.1625, s.wake)  # 12.5 ms into the next poll
        await s.until_us(200_000)
        woke = loop_now_us()
        s.wake()  # no sleep running: nothing happens
        armed = [h for h in loop._scheduled if not h.cancelled()]  # noqa: SLF001 - the cut poll's timer
        return ends, woke, len(armed)

    ends, woke, armed = run_virtual(main)
    assert ends == [50_000, 100_000, 150_000]
    assert woke == 162_500
    assert armed == 0  # the 200 ms timer of the cut poll was cancelled, not left to fire
