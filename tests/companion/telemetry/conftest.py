"""Shared fixtures of the telemetry tests: free loopback ports and unique key prefixes.

Every test gets its own port and prefix, so tests never see each other's traffic (nor other people's tests
running on the machine at the same time). Sessions are peer mode, loopback, scouting off.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import pytest
from telemetry_helpers import free_port

from companion.telemetry import TelemetryConfig, TelemetryRates, zenoh_config

_counter = itertools.count()


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def prefix() -> str:
    return f"t{os.getpid()}n{next(_counter)}/uwb"


@pytest.fixture
def pub_config(endpoint: str, prefix: str) -> TelemetryConfig:
    return TelemetryConfig(prefix=prefix, vehicle="1", listen=(endpoint,), rates=TelemetryRates(state_hz=0.0))


@pytest.fixture
def consumer(endpoint: str, prefix: str) -> Iterator[object]:
    """A consumer zenoh session connecting to the publisher's endpoint (listens nowhere).

    It is usually opened before the publisher listens, so it retries every 20 ms (zenoh's default first
    retry is after 1 s) and does not wait in open() to keep the tests short; tests wait for the connection.
    """
    import zenoh

    conf = zenoh_config(TelemetryConfig(prefix=prefix, listen=(), connect=(endpoint,)), listen=())
    conf.insert_json5("connect/retry",
                      '{"period_init_ms": 20, "period_max_ms": 100, "period_increase_factor": 2}')
    conf.insert_json5("scouting/delay", "0")  # do not wait 0.5 s in open() for the (absent) peer
    s = zenoh.open(conf)
    yield s
    s.close()
