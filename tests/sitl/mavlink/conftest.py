"""Fixtures of the MAVLink-layer tests: a fake vehicle behind a real endpoint, and a pymavlink client codec."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mavlink_fake_vehicle import FakeVehicle  # noqa: E402

from sitl.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from sitl.mavlink.params import ParameterTable  # noqa: E402
from uwbproto.dialect import uwb as dialect  # noqa: E402


class Client:
    """A pymavlink codec acting as a GCS (sysid 255, compid 190) talking to an endpoint in memory."""

    def __init__(self, endpoint: MavlinkEndpoint, link: str = "gcs", sysid: int = 255, compid: int = 190) -> None:
        self.ep = endpoint
        self.link = link
        self.mav = dialect.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        self.now_us = 0

    def send(self, msg, now_us: int | None = None) -> list:
        if now_us is not None:
            self.now_us = now_us
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return self.decode(self.ep.on_bytes(self.link, data, self.now_us))

    def tick(self, now_us: int) -> list:
        self.now_us = now_us
        return self.decode(self.ep.on_tick(now_us))

    def decode(self, datagrams) -> list:
        out = []
        for link, data in datagrams:
            if link != self.link:
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    out.append(m)
        return out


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
