"""Test doubles of the MAVLink-layer tests: a small flight stack (a kinematic point that arms, takes off, holds and
lands) and `Client`, a pymavlink codec acting as a GCS against an endpoint in memory.

The flight stack implements :class:`sitl.mavlink.vehicle_interface.VehicleCommands` with PX4's wording for the few texts it
produces, so the MAVLink layer can be driven end to end by real clients without the real flight stack.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import replace

from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.vehicle_interface import (
    CommandResult,
    ImuSample,
    StatusTextQueue,
    VehicleSnapshot,
)
from uwbproto.dialect import uwb as dialect
from uwbproto.mavlink import LandedState, MavResult, MavSeverity, MavState
from uwbproto.px4 import Px4AutoSubMode as Sub
from uwbproto.px4 import Px4MainMode


class FakeVehicle:
    CLIMB_M_S = 1.5  # MPC_TKO_SPEED

    def __init__(self, params: ParameterTable) -> None:
        self.params = params
        self.t_us = 0
        self.armed = False
        self.main, self.sub = int(Px4MainMode.AUTO), int(Sub.LOITER)
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.landed = LandedState.ON_GROUND
        self.texts = StatusTextQueue()
        self.calls: list[tuple] = []
        self.position_targets: list = []
        self.attitude_targets: list = []
        self.vision: list = []
        self.motor_setpoints: list = []
        self.missions: dict[int, tuple] = {}
        self.takeoff_target_up: float | None = None
        self.last_setpoint_us: int | None = None

    # -------------------------------------------------------------------------------------- kinematics
    def step(self, now_us: int) -> None:
        dt = max(0, now_us - self.t_us) / 1e6
        self.t_us = max(self.t_us, now_us)
        if self.armed and self.main == Px4MainMode.AUTO and self.sub == Sub.TAKEOFF and self.takeoff_target_up:
            self.vel = [0.0, 0.0, self.CLIMB_M_S]
            self.landed = LandedState.TAKEOFF
            if self.pos[2] >= self.takeoff_target_up:
                self.vel = [0.0, 0.0, 0.0]
                self.sub = int(Sub.LOITER)
                self.landed = LandedState.IN_AIR
                self.takeoff_target_up = None
        elif self.armed and self.main == Px4MainMode.AUTO and self.sub == Sub.LAND:
            self.vel = [0.0, 0.0, -0.7]
            self.landed = LandedState.LANDING
            if self.pos[2] <= 0.0:
                self.pos[2], self.vel = 0.0, [0.0, 0.0, 0.0]
                self.landed, self.armed, self.sub = LandedState.ON_GROUND, False, int(Sub.LOITER)
                self.texts.push(MavSeverity.INFO, "Disarmed by landing\t")
        elif self.main != Px4MainMode.OFFBOARD:
            self.vel = [0.0, 0.0, 0.0]
        for i in range(3):
            self.pos[i] += self.vel[i] * dt
        self.pos[2] = max(0.0, self.pos[2])

    def snapshot(self, now_us: int) -> VehicleSnapshot:
        self.step(now_us)
        status = MavState.ACTIVE if self.armed else MavState.STANDBY
        return VehicleSnapshot(
            time_us=self.t_us, position_enu_m=tuple(self.pos), velocity_enu_m_s=tuple(self.vel),
            armed=self.armed, main_mode=self.main, sub_mode=self.sub, system_status=status,
            landed_state=self.landed, statustexts=self.texts.items,
            imu=ImuSample(self.t_us, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)), esc_speed_rad_s=(0.0,) * 4)

    # ---------------------------------------------------------------------------------------- commands
    def _log(self, *call: object) -> None:
        self.calls.append(call)

    def arm(self, force, now_us):
        self._log("arm", force)
        if not self.armed:
            self.armed = True
            self.texts.push(MavSeverity.INFO, "Armed by external command\t")
        if self.sub == Sub.TAKEOFF and self.takeoff_target_up is None:
            self.takeoff_target_up = self.params.get_float("MIS_TAKEOFF_ALT")
        return CommandResult(MavResult.ACCEPTED)

    def disarm(self, force, now_us):
        self._log("disarm", force)
        if self.landed != LandedState.ON_GROUND and not force:
            return CommandResult.denied("Disarming denied: not landed\t", result=MavResult.TEMPORARILY_REJECTED)
        self.armed = False
        return CommandResult(MavResult.ACCEPTED)

    def set_mode(self, base_mode, main_mode, sub_mode, now_us):
        self._log("set_mode", base_mode, main_mode, sub_mode)
        if main_mode == Px4MainMode.OFFBOARD and (
                self.last_setpoint_us is None or now_us - self.last_setpoint_us > 1_000_000):
            return CommandResult.denied("Switching to Offboard is currently not available\t",
                                        result=MavResult.TEMPORARILY_REJECTED)
        if main_mode not in {int(m) for m in Px4MainMode}:
            return CommandResult(MavResult.DENIED)
        self.main, self.sub = main_mode, sub_mode
        if main_mode == Px4MainMode.AUTO and sub_mode == Sub.TAKEOFF:
            self.takeoff_target_up = self.params.get_float("MIS_TAKEOFF_ALT")
        return CommandResult(MavResult.ACCEPTED)

    def takeoff(self, altitude_amsl_m, yaw_enu_rad, position, now_us):
        self._log("takeoff", altitude_amsl_m)
        alt = self.params.get_float("MIS_TAKEOFF_ALT")
        self.main, self.sub = int(Px4MainMode.AUTO), int(Sub.TAKEOFF)
        self.takeoff_target_up = alt
        if self.armed:
            self.texts.push(MavSeverity.INFO, f"Using default takeoff altitude: {alt:.1f} m\t")
        return CommandResult(MavResult.ACCEPTED)

    def land(self, position, yaw_enu_rad, now_us):
        self._log("land")
        self.main, self.sub = int(Px4MainMode.AUTO), int(Sub.LAND)
        return CommandResult.accepted("Landing at current position\t")

    def return_to_launch(self, now_us):
        self._log("rtl")
        self.main, self.sub = int(Px4MainMode.AUTO), int(Sub.RTL)
        return CommandResult(MavResult.ACCEPTED)

    def reposition(self, position, yaw_enu_rad, ground_speed_m_s, change_mode, now_us):
        self._log("reposition", position, yaw_enu_rad, ground_speed_m_s, change_mode)
        return CommandResult(MavResult.ACCEPTED)

    def mission_start(self, first_item, last_item, now_us):
        self._log("mission_start", first_item, last_item)
        if not self.missions.get(0):
            return CommandResult(MavResult.DENIED)
        self.main, self.sub = int(Px4MainMode.AUTO), int(Sub.MISSION)
        return CommandResult(MavResult.ACCEPTED)

    def set_mission_current(self, seq, now_us):
        self._log("set_mission_current", seq)
        return CommandResult(MavResult.ACCEPTED)

    def change_speed(self, speed_type, speed_m_s, now_us):
        self._log("change_speed", speed_type, speed_m_s)
        return CommandResult(MavResult.ACCEPTED)

    def inject_failure(self, unit, failure_type, instance, now_us):
        self._log("inject_failure", unit, failure_type, instance)
        if not self.params.get_bool("SYS_FAILURE_EN"):
            return CommandResult(MavResult.DENIED)
        return CommandResult(MavResult.ACCEPTED)

    def reboot(self, shutdown, now_us):
        self._log("reboot", shutdown)
        return CommandResult(MavResult.ACCEPTED)

    def terminate(self, now_us):
        self._log("terminate")
        return CommandResult(MavResult.ACCEPTED)

    def command(self, request, now_us):
        self._log("command", request.command)
        return None

    # ------------------------------------------------------------------------------------------ inputs
    def offboard_position_target(self, target, now_us):
        self.position_targets.append(target)
        self.last_setpoint_us = now_us
        if self.main == Px4MainMode.OFFBOARD and target.controls_velocity:
            self.vel = [0.0 if math.isnan(v) else v for v in target.velocity_enu_m_s]

    def offboard_attitude_target(self, target, now_us):
        self.attitude_targets.append(target)
        self.last_setpoint_us = now_us

    def motor_thrust_setpoint(self, setpoint, now_us):
        self.motor_setpoints.append(setpoint)

    def external_vision(self, sample, now_us):
        self.vision.append(sample)

    def manual_control(self, control, now_us):
        self._log("manual", control)

    def mission_changed(self, mission_type, items, now_us):
        self.missions[mission_type] = items


def snapshot_with(vehicle: FakeVehicle, now_us: int, **changes: object) -> VehicleSnapshot:
    return replace(vehicle.snapshot(now_us), **changes)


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


async def recv_match(conn, kind: str, cond=lambda m: True, timeout_s: float = 3.0):  # noqa: ANN001 - pymavlink
    """The next ``kind`` message on a pymavlink connection for which ``cond`` holds (polled off the event loop);
    AssertionError after ``timeout_s`` of wall time."""
    loop = asyncio.get_running_loop()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = await loop.run_in_executor(None, lambda: conn.recv_match(type=kind, blocking=True, timeout=0.2))
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind}")
