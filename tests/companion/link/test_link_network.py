"""The link over real sockets at 1× wall time: loopback UDP (both directions of set-up) and TCP, against the
SITL's vehicle-side endpoint; plus the errors of transports that cannot open. Few and short (~1.5 s each)."""

from __future__ import annotations

import asyncio
import contextlib
import time

import pytest
from link_harness import SensorVehicle

from companion.link import LinkConfig, LinkError, MavResult, VehicleLink
from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.transport import UdpLinkConfig, UdpTransport

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CFG = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 100.0, "ESC_STATUS": 20.0}, rate_window_us=1_000_000)


def _wall_us():
    t0 = time.monotonic_ns()
    return lambda: (time.monotonic_ns() - t0) // 1000


def _vehicle():
    params = ParameterTable.load()
    vehicle = SensorVehicle(params)
    return vehicle, MavlinkEndpoint(vehicle, params, links={"onboard": "onboard"})


async def _exercise(link: VehicleLink, vehicle) -> dict:
    async with asyncio.timeout(3.0):
        await link.wait_connected()
    out = await link.arm()
    link.send_position_target(position_enu_m=(0.0, 1.0, 2.0))
    link.send_odometry(1_000, (1.0, 2.0, 3.0), velocity_enu_m_s=(0.0, 0.5, 0.0),
                       position_var_enu_m2=(0.01,) * 3)
    await asyncio.sleep(1.4)
    return {"arm": out.result, "armed": vehicle.armed, "rates": link.rates(), "imu": link.imu.drain(),
            "target": vehicle.position_targets[-1].position_enu_m if vehicle.position_targets else None,
            "vision": vehicle.vision[-1].position_enu_m if vehicle.vision else None,
            "rejected": link.stats.rejected()}


def _check(r: dict) -> None:
    assert r["arm"] == MavResult.ACCEPTED and r["armed"]
    assert r["target"] == pytest.approx((0.0, 1.0, 2.0))  # 1 m north arrives as +y ENU
    assert r["vision"] == pytest.approx((1.0, 2.0, 3.0))
    imu = r["rates"]["HIGHRES_IMU"]
    assert imu.ok is not None and imu.measured_hz == pytest.approx(100.0, rel=0.15)  # wall-clock jitter
    assert r["imu"] and r["imu"][-1].accel_flu_m_s2 == pytest.approx((0.5, 1.5, 9.81), abs=1e-6)
    assert set(r["rejected"]) <= {"no_vehicle"}  # streams that beat the vehicle's first HEARTBEAT to us


async def test_udpout_reaches_the_vehicle_and_the_vehicle_answers_our_address():
    vehicle, ep = _vehicle()
    links = [UdpLinkConfig("onboard", "onboard", "127.0.0.1", 0, "127.0.0.1", 9)]  # no partner known yet
    async with UdpTransport(ep, links, _wall_us()) as sitl:
        url = f"udpout://127.0.0.1:{sitl.local_ports['onboard']}"
        async with VehicleLink.connect(url, config=CFG) as link:
            r = await _exercise(link, vehicle)
            ours = link.transport.local_address
            assert sitl.partners["onboard"] == (ours[0], ours[1])
    _check(r)


async def test_udpin_listens_and_answers_the_vehicle_that_sends_to_it():
    vehicle, ep = _vehicle()
    async with VehicleLink.connect("udpin://127.0.0.1:0", config=CFG) as link:
        port = link.transport.local_address[1]
        links = [UdpLinkConfig("onboard", "onboard", "127.0.0.1", 0, "127.0.0.1", port)]
        async with UdpTransport(ep, links, _wall_us()):
            r = await _exercise(link, vehicle)
    _check(r)


class _TcpBridge:
    """The SITL endpoint behind one TCP byte stream (what a serial/TCP PX4 link looks like)."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep
        self.clock = _wall_us()

    async def serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        async def ticks():
            while True:
                for _, data in self.ep.on_tick(self.clock()):
                    writer.write(data)
                await asyncio.sleep(0.001)
        task = asyncio.get_running_loop().create_task(ticks())
        try:
            while data := await reader.read(65536):
                for _, out in self.ep.on_bytes("onboard", data, self.clock(), datagram=False):
                    writer.write(out)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            writer.close()


async def test_tcpout_connects_to_a_tcp_vehicle_and_mode_changes_get_both_acks():
    vehicle, ep = _vehicle()
    bridge = _TcpBridge(ep)
    server = await asyncio.start_server(bridge.serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        async with VehicleLink.connect(f"tcpout://127.0.0.1:{port}", config=CFG) as link:
            r = await _exercise(link, vehicle)
            t0 = time.monotonic()
            out = await link.set_mode("AUTO.TAKEOFF")
            elapsed = time.monotonic() - t0
    finally:
        server.close()
    _check(r)
    assert out.result == MavResult.ACCEPTED and elapsed < 0.25  # the second ACK ended the wait
    assert ("set_mode", 1 | 128, 4, 2) in vehicle.calls  # CUSTOM | ARMED, AUTO.TAKEOFF


async def test_tcpin_serves_a_vehicle_that_connects_to_us():
    vehicle, ep = _vehicle()
    bridge = _TcpBridge(ep)
    async with VehicleLink.connect("tcpin://127.0.0.1:0", config=CFG) as link:
        port = link.transport.local_address[1]
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        task = asyncio.get_running_loop().create_task(bridge.serve(reader, writer))
        try:
            r = await _exercise(link, vehicle)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    _check(r)


async def test_transports_that_cannot_open_fail_with_the_url_in_one_line():
    with pytest.raises(LinkError, match=r"serial:///dev/ttyUSB9:57600: serial links need pyserial"):
        async with VehicleLink.connect("serial:///dev/ttyUSB9:57600"):
            pass
    with pytest.raises(LinkError, match=r"tcpout://127.0.0.1:1: cannot connect"):
        async with VehicleLink.connect("tcpout://127.0.0.1:1"):
            pass
    with pytest.raises(LinkError, match=r"memory://nowhere: no in-memory pipe registered under 'nowhere'"):
        async with VehicleLink.connect("memory://nowhere"):
            pass
    async with VehicleLink.connect("udpin://127.0.0.1:0") as link:
        port = link.transport.local_address[1]
        with pytest.raises(LinkError, match=rf"udpin://127.0.0.1:{port}: cannot open UDP socket"):
            async with VehicleLink.connect(f"udpin://127.0.0.1:{port}"):
                pass


class _FakeSerialModule:
    """Stands in for pyserial (not installed here): ``Serial(device, baud)`` opens ``device`` (a pty) raw and
    non-blocking, with pyserial's ``read``/``write``/``in_waiting``/``fileno``/``close``."""

    class SerialException(OSError):
        pass

    class Serial:
        def __init__(self, device, baud, timeout=None, write_timeout=None):
            import os
            import termios
            import tty
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            tty.setraw(self.fd)
            termios.tcflush(self.fd, termios.TCIOFLUSH)
            self.baud = baud

        @property
        def in_waiting(self):
            import fcntl
            import struct
            import termios
            return struct.unpack("i", fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0"))[0]

        def read(self, n):
            import os
            return os.read(self.fd, n)

        def write(self, data):
            import os
            return os.write(self.fd, data)

        def fileno(self):
            return self.fd

        def close(self):
            import os
            os.close(self.fd)


async def test_serial_links_read_and_write_a_tty(monkeypatch):
    import os
    import sys
    import tty
    monkeypatch.setitem(sys.modules, "serial", _FakeSerialModule)
    vehicle, ep = _vehicle()
    master, slave = os.openpty()
    tty.setraw(master)
    os.set_blocking(master, False)
    device = os.ttyname(slave)
    clock = _wall_us()
    loop = asyncio.get_running_loop()

    def vehicle_reads():
        try:
            data = os.read(master, 65536)
        except BlockingIOError:
            return
        for _, out in ep.on_bytes("onboard", data, clock(), datagram=False):
            os.write(master, out)

    async def vehicle_ticks():
        while True:
            for _, data in ep.on_tick(clock()):
                os.write(master, data)
            await asyncio.sleep(0.001)

    loop.add_reader(master, vehicle_reads)
    ticks = loop.create_task(vehicle_ticks())
    cfg = LinkConfig(stream_rates_hz={"HIGHRES_IMU": 50.0}, rate_window_us=1_000_000)
    try:
        async with VehicleLink.connect(f"serial://{device}:921600", config=cfg) as link:
            async with asyncio.timeout(3.0):
                await link.wait_connected()
            out = await link.arm()
            await asyncio.sleep(1.2)
            rate = link.rates()["HIGHRES_IMU"]
    finally:
        ticks.cancel()
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)
    assert out.result == MavResult.ACCEPTED and vehicle.armed
    assert rate.measured_hz == pytest.approx(50.0, rel=0.15)
