"""Test harness of the link tests: the SITL's real vehicle-side MAVLink layer behind an in-memory pipe.

``MavlinkEndpoint`` + the fake vehicle of ``tests/sitl/mavlink`` (imported, not copied) + ``pipe_pair`` +
``InMemoryTransport``, pumped every millisecond of loop time. The vehicle-side pipe end is wrapped so that a
test can tap and filter what the companion sends and silence what the vehicle sends. Run scenarios on the
SITL's lockstep loop with :func:`run_lockstep`.
"""

from __future__ import annotations

import asyncio
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "sitl" / "mavlink"))

from mavlink_fake_vehicle import FakeVehicle  # noqa: E402

from sitl.clock import VirtualTimeLoop  # noqa: E402
from sitl.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from sitl.mavlink.params import ParameterTable  # noqa: E402
from sitl.mavlink.transport import InMemoryTransport, pipe_pair  # noqa: E402
from sitl.mavlink.vehicle_interface import CommandResult, ImuSample  # noqa: E402
from uwbproto.dialect import uwb as sitl_dialect  # noqa: E402

IMU_GYRO_FLU = (0.1, -0.2, 0.3)
IMU_ACCEL_FLU = (0.5, 1.5, 9.81)
ESC_RPM = (1000.0, 2000.0, 3000.0, 4000.0)
ESC_SPEED_RAD_S = tuple(r * 2 * math.pi / 60 for r in ESC_RPM)  # the vehicle's unit; ESC_STATUS carries rpm


class SensorVehicle(FakeVehicle):
    """The fake vehicle with a distinctive IMU (FLU, so frame errors show), ESC speeds, and a slow command.

    Command 31000 (MAV_CMD_USER_1) answers IN_PROGRESS; a test finishes it with ``endpoint.complete_command``.
    """

    def snapshot(self, now_us: int):  # noqa: ANN201
        snap = super().snapshot(now_us)
        from dataclasses import replace
        return replace(snap, imu=ImuSample(snap.time_us, IMU_GYRO_FLU, IMU_ACCEL_FLU), esc_speed_rad_s=ESC_SPEED_RAD_S)

    def command(self, request, now_us):  # noqa: ANN001, ANN201
        self._log("command", request.command)
        if request.command == 31000:
            from uwbproto.mavlink import MavResult
            return CommandResult(MavResult.IN_PROGRESS, progress=10)
        return None


class _TapPipe:
    """The vehicle's pipe end as ``InMemoryTransport`` sees it: taps/filters inbound, can go silent."""

    def __init__(self, end: Any, harness: LockstepSitl) -> None:
        self.end = end
        self.h = harness

    def recv_nowait(self) -> bytes | None:
        while (data := self.end.recv_nowait()) is not None:
            self.h.tap(data)
            if self.h.drop_inbound is not None and self.h.drop_inbound(data):
                self.h.dropped_inbound += 1
                continue
            return data
        return None

    def send(self, data: bytes) -> None:
        if self.h.silent:
            self.h.silenced += 1
            return
        self.end.send(data)


class LockstepSitl:
    """Vehicle side of the tests (see the module docstring); the link connects to ``companion_end``."""

    def __init__(self, vehicle_cls: type = SensorVehicle, *, tick_us: int = 1000,
                 **endpoint_kwargs: Any) -> None:
        self.params = ParameterTable.load()
        self.vehicle = vehicle_cls(self.params)
        self.endpoint = MavlinkEndpoint(self.vehicle, self.params, links={"onboard": "onboard"},
                                        **endpoint_kwargs)
        self.vehicle_end, self.companion_end = pipe_pair()
        self.transport = InMemoryTransport(self.endpoint, {"onboard": _TapPipe(self.vehicle_end, self)})
        self.tick_us = tick_us
        self.silent = False
        self.silenced = 0
        self.drop_inbound: Callable[[bytes], bool] | None = None
        self.dropped_inbound = 0
        self.received: list[tuple[int, Any]] = []  # what the companion sent: (time µs, pymavlink message)
        self._mav = sitl_dialect.MAVLink(None)
        self._mav.robust_parsing = True

    def now_us(self) -> int:
        return asyncio.get_running_loop().now_us  # type: ignore[attr-defined]

    def tap(self, data: bytes) -> None:
        for m in self._mav.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                self.received.append((self.now_us(), m))

    def sent(self, kind: str) -> list[tuple[int, Any]]:
        """What the companion sent of message ``kind``: (time µs, message)."""
        return [(t, m) for t, m in self.received if m.get_type() == kind]

    def inject(self, data: bytes) -> None:
        """Deliver raw bytes to the companion as one datagram from the vehicle side."""
        self.vehicle_end.send(data)

    async def run(self) -> None:
        while True:
            self.transport.pump(self.now_us())
            await asyncio.sleep(self.tick_us / 1e6)


def run_lockstep(main: Callable[[], Any], start_us: int = 0) -> Any:
    """Run ``main()`` on the SITL's virtual-time loop (integer µs, jumps to the next timer)."""
    with asyncio.Runner(loop_factory=lambda: VirtualTimeLoop(start_us)) as runner:
        return runner.run(main())


def frame(msg: Any, sysid: int = 1, compid: int = 1, seq: int = 0) -> bytes:
    """A MAVLink 2 frame of a pymavlink message of the SITL dialect."""
    mav = sitl_dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))


def highres_imu(t_us: int, accel_frd: tuple[float, float, float] = (0.0, 0.0, -9.81),
                gyro_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Any:
    nan = math.nan
    return sitl_dialect.MAVLink_highres_imu_message(t_us, *accel_frd, *gyro_frd, nan, nan, nan, 1013.0, 0.0,
                                                    nan, 25.0, 0x3F, 0)


d = sitl_dialect
