"""Structured lifetimes: starting and stopping the stack leaves no thread and no asyncio task behind.

The embedded lockstep companion + SITL is started and stopped 50 times through its four exit paths (normal
end, cancellation from outside, the vehicle never answering, a crash inside the link), and the telemetry
publisher opens and closes its own Zenoh session (peer mode, loopback) 10 times. After each run the set of
`threading.enumerate()` and of `asyncio.all_tasks()` must be what it was before.
"""

from __future__ import annotations

import asyncio
import threading
from dataclasses import replace
from typing import Any

import pytest

from companion.runtime.app import VehicleNotFound
from companion.runtime.config import RuntimeConfig
from launcher.embedded import embedded_scenario, fly_embedded_async, runtime_config_for
from sitl.clock import VirtualTimeLoop

RUNS = 50


class _Boom(RuntimeError):
    pass


class _CrashingPipe:
    """The companion's pipe end, raising once ``after`` datagrams have been received (a crash in the link)."""

    def __init__(self, end: Any, after: int) -> None:
        self.end, self.after, self.n = end, after, 0

    def send(self, data: bytes) -> None:
        self.end.send(data)

    async def recv(self) -> bytes:
        data = await self.end.recv()
        self._count()
        return data

    def recv_nowait(self) -> bytes | None:
        data = self.end.recv_nowait()
        if data is not None:
            self._count()
        return data

    def _count(self) -> None:
        self.n += 1
        if self.n > self.after:
            raise _Boom("link crashed")

    def __len__(self) -> int:
        return len(self.end)


class _SilentPipe:
    """A pipe end on which no vehicle ever answers."""

    def __init__(self, end: Any) -> None:
        self.end = end

    def send(self, data: bytes) -> None:
        pass

    async def recv(self) -> bytes:
        await asyncio.Event().wait()
        raise AssertionError("unreachable")

    def recv_nowait(self) -> bytes | None:
        return None

    def __len__(self) -> int:
        return 0


def _config() -> tuple[Any, RuntimeConfig]:
    scenario = embedded_scenario("hover", seed=1, duration_s=30.0)
    base = RuntimeConfig()
    base = replace(base, companion=replace(base.companion, telemetry=False, connect_timeout_s=0.5))
    return scenario, runtime_config_for(scenario, base)


async def _one(kind: str, scenario: Any, cfg: RuntimeConfig) -> str:
    kw: dict[str, Any] = {"fly": False, "max_sim_s": 0.4}
    if kind == "crash":
        kw["pipe_wrapper"] = lambda end: _CrashingPipe(end, 200)
    elif kind == "lost":
        kw["pipe_wrapper"] = _SilentPipe
    run = asyncio.ensure_future(fly_embedded_async(scenario, cfg, **kw))
    if kind == "cancel":
        await asyncio.sleep(0.25)  # virtual time: connected and streaming
        run.cancel()
    try:
        res = await run
    except asyncio.CancelledError:
        if kind != "cancel":
            raise
        outcome = "cancelled"
    except VehicleNotFound:
        outcome = "lost"
    except _Boom:
        outcome = "crash"
    else:
        assert res.sim_s >= 0.4 - 1e-9
        outcome = "ended"
    left = asyncio.all_tasks() - {asyncio.current_task()}
    assert not left, f"{kind}: tasks left behind: {sorted(t.get_name() for t in left)}"
    return outcome


def test_fifty_embedded_runs_in_every_exit_path_leave_no_thread_and_no_task() -> None:
    scenario, cfg = _config()
    kinds = ["end", "cancel", "lost", "crash"]
    baseline = set(threading.enumerate())
    seen: dict[str, int] = {}
    for i in range(RUNS):
        kind = kinds[i % len(kinds)]
        with asyncio.Runner(loop_factory=VirtualTimeLoop) as runner:
            outcome = runner.run(_one(kind, scenario, cfg))
        seen[outcome] = seen.get(outcome, 0) + 1
        assert set(threading.enumerate()) == baseline, f"run {i} ({kind}): threads left behind"
    assert seen == {"ended": 13, "cancelled": 13, "lost": 12, "crash": 12}


def test_the_telemetry_publisher_opens_and_closes_its_zenoh_session_without_leaving_threads() -> None:
    pytest.importorskip("zenoh")
    import socket

    from companion.telemetry import TelemetryConfig, TelemetryPublisher
    from sitl.testing import free_port

    baseline = set(threading.enumerate())
    foreign: set[str] = set()

    async def cycle(port: int) -> None:
        cfg = TelemetryConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
        tel = TelemetryPublisher(cfg)
        ready = asyncio.Event()
        task = asyncio.ensure_future(tel.serve(ready))
        await ready.wait()
        assert tel.is_open
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task  # serve re-raises its cancellation after closing the session
        assert not tel.is_open and not tel.stray_threads
        assert asyncio.all_tasks() == {asyncio.current_task()}

    for _ in range(10):
        asyncio.run(cycle(free_port(socket.SOCK_STREAM)))
        now = set(threading.enumerate())
        ours = {t for t in now - baseline if not isinstance(t, threading._DummyThread)}  # type: ignore[attr-defined]
        for t in ours:  # zenoh's callback thread ("pyo3-closure") may still be returning from the closed session
            t.join(timeout=2.0)
        ours = {t for t in ours if t.is_alive()}
        assert not ours, f"Python threads left behind (alive 2 s after close): {[t.name for t in ours]}"
        foreign |= {t.name for t in set(threading.enumerate()) - baseline}  # after the joins above
    # zenoh's own (Rust) runtime threads are not Python threads: none of them may show up here either
    assert not foreign, f"foreign threads registered with Python: {sorted(foreign)}"
