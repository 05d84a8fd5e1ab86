"""MAVSDK's log_files plugin downloads the emulated PX4's ULog over UDP (`uwb-sitl serve --log-dir`) byte for byte."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from pyulog import ULog

from sitl.testing import serve_process
from tests.netutil import free_port, free_px4_instance

pytestmark = pytest.mark.integration

SPEED = 2.0


def test_mavsdk_lists_downloads_and_erases_the_log_of_an_armed_period(tmp_path: Path):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.log_files import LogFilesAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    log_dir = tmp_path / "vehicle_logs"
    instance = free_px4_instance(first=3)
    got = tmp_path / "downloaded.ulg"
    with serve_process(instance, speed=SPEED, gcs_port=free_port(), duration_s=120,
                       extra=("--log-dir", str(log_dir))) as served:
        async def main() -> tuple[list, list, bytes]:
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(cfg) as mavsdk:
                await mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
                drone = await mavsdk.first_autopilot(timeout_s=10.0)
                assert drone is not None
                tel, act, logs = TelemetryAsync(drone), ActionAsync(drone), LogFilesAsync(drone)
                async with asyncio.timeout(20.0):
                    async for ok in tel.subscribe_health_all_ok():
                        if ok:
                            break
                await act.arm()
                await asyncio.sleep(2.0 / SPEED)
                await act.disarm()
                await asyncio.sleep(0.5)
                entries = await logs.get_entries()
                progress = []
                async with asyncio.timeout(60.0):
                    async for _result, data in logs.download_log_file(entries[0], str(got)):
                        progress.append(data.progress)
                on_vehicle = [p.read_bytes() for p in sorted(log_dir.glob("*.ulg"))]
                await logs.erase_all_log_files()
                await asyncio.sleep(0.5)
                return entries, progress, on_vehicle

        entries, progress, on_vehicle = asyncio.run(main())
    files = sorted(log_dir.glob("*.ulg"))
    assert files == []  # erased by MAVSDK
    assert len(on_vehicle) == 1 and got.read_bytes() == on_vehicle[0]  # byte for byte
    assert len(entries) == 1 and entries[0].size_bytes == got.stat().st_size and progress[-1] == pytest.approx(1.0)
    ulog = ULog(str(got))  # what MAVSDK saved is a complete log
    assert {d.name for d in ulog.data_list} >= {"vehicle_local_position", "vehicle_status"}
    assert ulog.initial_parameters["MAV_SYS_ID"] == instance + 1
    assert "closed the log" not in served.output  # disarmed before the shutdown: nothing left open
