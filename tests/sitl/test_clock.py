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


def test_scaled_loop_waits_at_least_its_timeout_and_wakes_at_once_on_a_ready_descriptor():
    """The scaled loop's selector waits with select(2) on epoll's descriptor (microsecond timeouts instead of
    epoll's whole milliseconds rounded up): a timeout is still waited in full (scaled by the speed factor), and
    a descriptor that becomes ready ends the wait with its event."""
    import socket
    import threading

    loop = ScaledTimeLoop(2.0)
    try:
        sel = loop._selector  # noqa: SLF001
        a, b = socket.socketpair()
        with a, b:
            a.setblocking(False)
            import selectors
            sel.register(a, selectors.EVENT_READ)
            for timeout_s in (0.0015, 0.004):  # loop seconds: 0.75 ms and 2 ms of wall time at 2x
                t0 = time.perf_counter()
                assert sel.select(timeout_s) == []
                assert time.perf_counter() - t0 >= timeout_s / 2.0 - 50e-6  # the clocks' granularity
            threading.Timer(0.05, b.send, args=(b"x",)).start()
            t0 = time.perf_counter()
            events = sel.select(20.0)  # 10 s of wall time at most: woken by the datagram after ~50 ms
            assert time.perf_counter() - t0 < 5.0
            assert [key.fileobj for key, _ in events] == [a]
            assert sel.select(0) != []  # still readable: nothing was consumed by the wait
            sel.unregister(a)
    finally:
        loop.close()


def test_the_sitl_runner_steps_in_2_ms_blocks_in_lockstep_and_one_step_per_wake_on_the_wall_clock():
    """run_lockstep's default block: 2 ms (two physics steps) on a VirtualTimeLoop, so the lockstep flight is
    unchanged; one physics step on a ScaledTimeLoop, so each sample reaches the companion one step's compute
    after its stamp. Checked on the wake times the runner asks for (1 µs before each block boundary)."""
    from sitl.mavlink.transport import pipe_pair
    from sitl.runner import LOCKSTEP_BLOCK_US, WALL_BLOCK_US, SitlInstance, run_lockstep
    from sitl.scenario import load_scenario

    assert (LOCKSTEP_BLOCK_US, WALL_BLOCK_US) == (2_000, 1_000)
    scenario = load_scenario("hover")

    def wakes(loop_factory, until_us: int) -> list[int]:
        asked: list[int] = []

        async def main() -> None:
            loop = asyncio.get_running_loop()
            call_at = loop.call_at

            def spy(when, cb, *args, **kw):
                asked.append(round(when * 1e6))
                return call_at(when, cb, *args, **kw)

            loop.call_at = spy  # type: ignore[method-assign]
            vehicle_end, _companion_end = pipe_pair("typed")
            await run_lockstep(sitl, {"onboard": vehicle_end}, until_us=until_us)
            assert sitl.now_us == until_us

        sitl = SitlInstance(scenario)  # before the loop: its start-up takes no loop time
        with asyncio.Runner(loop_factory=loop_factory) as runner:
            runner.run(main())
        return asked

    lockstep = wakes(VirtualTimeLoop, 40_000)
    # every boundary 1 µs early, none skipped, up to the one after the end (the wake that sees until_us reached)
    assert lockstep == [k * 2_000 - 1 for k in range(1, 22)]
    wall = wakes(ScaledTimeLoop, 200_000)  # 0.2 s of wall time
    assert wall and all((t + 1) % 1_000 == 0 for t in wall)
    assert any((t + 1) % 2_000 for t in wall)  # odd milliseconds too: one step per wake


def test_frozen_startup_heap_freezes_the_objects_of_the_start_and_unfreezes_after():
    import gc

    from sitl.clock import frozen_startup_heap

    before = gc.get_freeze_count()
    with frozen_startup_heap():
        frozen = gc.get_freeze_count()
        made = [[k] for k in range(1000)]          # made during the run: not frozen, still collectable
        # nothing made during the run joins the frozen set; frozen objects freed meanwhile (a frame, a cache entry)
        # leave it, so the count may drop (by 2 in one CI run), never grow by the 1000 lists
        assert gc.get_freeze_count() <= frozen
        gc.collect()
    assert frozen > before + 1000                   # every module, table and function that existed at the start
    assert gc.get_freeze_count() == 0               # unfrozen after the run (also on an exception: see below)
    try:
        with frozen_startup_heap():
            raise RuntimeError("flight failed")
    except RuntimeError:
        pass
    assert gc.get_freeze_count() == 0 and len(made) == 1000
