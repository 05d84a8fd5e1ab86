"""The lockstep virtual clock and the scaled wall clock."""

from __future__ import annotations

import asyncio
import time

import pytest

from sitl.clock import LoopClock, ScaledTimeLoop, VirtualTimeDeadlock, VirtualTimeLoop, new_event_loop


def _run(coro_fn, loop_factory=VirtualTimeLoop):
    with asyncio.Runner(loop_factory=loop_factory) as runner:
        return runner.run(coro_fn())


def test_virtual_time_jumps_to_the_next_timer_and_keeps_integer_microseconds():
    async def main():
        clock = LoopClock()
        seen = []

        async def ticker(period_us: int, n: int, name: str):
            t = clock.now_us()
            for _ in range(n):
                t += period_us
                await clock.sleep_until_us(t)
                seen.append((clock.now_us(), name))

        async with asyncio.TaskGroup() as tg:
            tg.create_task(ticker(1000, 3000, "imu"))
            tg.create_task(ticker(3333, 100, "slow"))
            tg.create_task(asyncio.sleep(3600.0))  # an hour of simulated time
        return seen, clock.now_us()

    t0 = time.perf_counter()
    seen, end_us = _run(main)
    assert time.perf_counter() - t0 < 30.0  # an hour of virtual time does not wait an hour
    assert end_us == 3_600_000_000
    imu_times = [t for t, name in seen if name == "imu"]
    assert imu_times == [1000 * (k + 1) for k in range(3000)]
    slow_times = [t for t, name in seen if name == "slow"]
    assert slow_times == [3333 * (k + 1) for k in range(100)]
    assert [t for t, _ in seen] == sorted(t for t, _ in seen)


def test_virtual_time_runs_are_reproducible():
    async def main():
        order = []

        async def worker(i: int):
            for k in range(50):
                await asyncio.sleep(0.001 * (1 + (i * k) % 3))
                order.append((i, k, asyncio.get_running_loop().time()))

        async with asyncio.TaskGroup() as tg:
            for i in range(4):
                tg.create_task(worker(i))
        return order

    assert _run(main) == _run(main)


def test_a_loop_with_nothing_left_to_wait_for_is_reported_as_a_deadlock():
    async def main():
        await asyncio.get_running_loop().create_future()  # never completed, no timer

    with pytest.raises(VirtualTimeDeadlock):
        _run(main)


def test_asyncio_timeouts_use_virtual_time():
    async def main():
        loop = asyncio.get_running_loop()
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(2.0):
                await asyncio.sleep(10.0)
        return loop.time()

    assert _run(main) == pytest.approx(2.0)


def test_the_scaled_wall_clock_runs_faster_by_its_speed_factor():
    async def main():
        loop = asyncio.get_running_loop()
        start_sim, start_wall = loop.time(), time.monotonic()
        await asyncio.sleep(2.0)  # 2 simulated seconds at 50x: 40 ms of wall time
        return loop.time() - start_sim, time.monotonic() - start_wall

    sim, wall = _run(main, lambda: ScaledTimeLoop(50.0))
    assert sim >= 2.0
    assert wall < 1.0  # far less than the 2 s an unscaled clock would take


def test_clock_modes_are_validated():
    assert isinstance(new_event_loop("lockstep"), VirtualTimeLoop)
    with pytest.raises(ValueError, match="speed factor"):
        ScaledTimeLoop(0.0)
    with pytest.raises(ValueError, match="clock mode"):
        new_event_loop("sundial")
