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

from companion.telemetry import TelemetryConfig, TelemetryRates, open_session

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
    """A consumer zenoh session connected to the publisher's endpoint (listens nowhere)."""
    s = open_session(TelemetryConfig(prefix=prefix, listen=(), connect=(endpoint,)))
    yield s
    s.close()
