"""Fixtures of the MAVLink-layer tests: a fake vehicle behind a real endpoint, and a pymavlink client codec."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mavlink_fake_vehicle import Client, FakeVehicle  # noqa: E402

from sitl.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from sitl.mavlink.params import ParameterTable  # noqa: E402


@pytest.fixture
def params() -> ParameterTable:
    return ParameterTable.load()


@pytest.fixture
def vehicle(params) -> FakeVehicle:
    return FakeVehicle(params)


@pytest.fixture
def endpoint(vehicle, params) -> MavlinkEndpoint:
    return MavlinkEndpoint(vehicle, params, second_ack_delay_us=0)


@pytest.fixture
def gcs(endpoint) -> Client:
    return Client(endpoint, "gcs")


@pytest.fixture
def api(endpoint) -> Client:
    return Client(endpoint, "onboard", 245, 190)
