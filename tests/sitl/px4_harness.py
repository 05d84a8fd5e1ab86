"""A lockstep GCS for the emulated PX4: the real SITL instance, in-memory links, pymavlink as the client.

Time is the vehicle's simulated time; no sockets, no wall clock: a minute of flight takes a few seconds and every
run is identical.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from sitl.mavlink.transport import InMemoryTransport, pipe_pair
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario

NAN = math.nan


@dataclass
class Received:
    t_us: int
    link: str
    msg: object


@dataclass
class LockstepGcs:
    """Drives a :class:`SitlInstance` with pymavlink clients on its onboard and GCS links."""

    instance: SitlInstance
    heartbeat: bool = True
    log: list[Received] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.pipes = {}
        self.ends = {}
        for link in ("onboard", "gcs"):
            vehicle_end, client_end = pipe_pair()
            self.pipes[link] = vehicle_end
            self.ends[link] = client_end
        self.transport = InMemoryTransport(self.instance.endpoint, self.pipes)
        self.by_type: dict[str, list[Received]] = {}
        self.mav = {link: mav.MAVLink(None, srcSystem=255, srcComponent=190) for link in self.ends}
        for m in self.mav.values():
            m.robust_parsing = True
        self._next_hb_us = 0

    @classmethod
    def for_scenario(cls, name: str = "sitl_default", overrides: dict | None = None, **kw: object) -> LockstepGcs:
        return cls(SitlInstance(load_scenario(name, overrides)), **kw)  # type: ignore[arg-type]

    # ------------------------------------------------------------------------------------------------ io
    @property
    def now_us(self) -> int:
        return self.instance.now_us

    @property
    def stack(self):  # noqa: ANN201
        return self.instance.stack

    def send(self, msg: object, link: str = "gcs") -> None:
        self.ends[link].send(msg.pack(self.mav[link]))  # type: ignore[attr-defined]

    def command(self, command: int, *params: float, link: str = "gcs") -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p), link)

    def run(self, seconds: float, until: Callable[[], bool] | None = None, check_every_us: int = 10_000) -> bool:
        """Advance simulated time; stop early (returning True) once ``until()`` holds (checked every 10 ms)."""
        end = self.now_us + round(seconds * 1e6)
        while self.now_us < end:
            if self.heartbeat and self.now_us >= self._next_hb_us:
                self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                self._next_hb_us = self.now_us + 1_000_000
            self.instance.step()
            self.transport.pump(self.now_us)
            for link, end_ in self.ends.items():
                while (data := end_.recv_nowait()) is not None:
                    for msg in self.mav[link].parse_buffer(data) or []:
                        rec = Received(self.now_us, link, msg)
                        self.log.append(rec)
                        self.by_type.setdefault(msg.get_type(), []).append(rec)
            if until is not None and self.now_us % check_every_us == 0 and until():
                return True
        return until is None

    # ----------------------------------------------------------------------------------------- queries
    def messages(self, kind: str, link: str | None = None, since_us: int = 0) -> list[Received]:
        return [r for r in self.by_type.get(kind, ()) if r.t_us >= since_us and (link is None or r.link == link)]

    def acks(self, command: int, since_us: int = 0) -> list[int]:
        return [r.msg.result for r in self.messages("COMMAND_ACK", since_us=since_us)  # type: ignore[attr-defined]
                if r.msg.command == command]  # type: ignore[attr-defined]

    def texts(self, since_us: int = 0) -> list[str]:
        """STATUSTEXTs on the GCS link, with PX4's 50-character chunks (same id) joined."""
        out: list[str] = []
        open_id = None
        for r in self.messages("STATUSTEXT", "gcs", since_us):
            m = r.msg
            if m.id and m.id == open_id and m.chunk_seq > 0:  # type: ignore[attr-defined]
                out[-1] += m.text  # type: ignore[attr-defined]
            else:
                out.append(m.text)  # type: ignore[attr-defined]
                open_id = m.id if m.id else None  # type: ignore[attr-defined]
        return out

    def mode_name(self) -> str:
        hb = [r for r in self.messages("HEARTBEAT", "gcs") if r.msg.get_srcComponent() == 1]  # type: ignore
        return mavutil.mode_string_v10(hb[-1].msg) if hb else ""

    def truth(self) -> tuple:
        return self.instance.vehicle.quad.kinematics()

    # --------------------------------------------------------------------------------------- actions
    def arm(self) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self) -> None:
        self.command(mav.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7))

    def set_mode(self, main: int, sub: int = 0) -> None:
        self.command(mav.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def fly_to_hold(self) -> None:
        """Arm, take off with the default altitude and wait for Hold."""
        self.run(3.0, until=lambda: self.stack.home_m is not None)
        self.arm()
        self.takeoff()
        assert self.run(20.0, until=lambda: self.stack.cmdr.nav_mode == (4, 3) and not self.stack.landdet.landed)

    def goto(self, north_m: float, east_m: float, up_m: float, link: str = "gcs") -> None:
        """MAVSDK's goto_location: COMMAND_INT DO_REPOSITION, frame 0 (as observed), p2 = 1 (change mode),
        AMSL altitude, to a point given in metres from the local origin."""
        proj = self.stack.projection
        lat, lon = proj.reproject(north_m, east_m)
        self.send(mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN,
                                                  int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                  proj.alt0_m + up_m), link)

    def setpoint_velocity(self, vn: float, ve: float, vd: float, link: str = "onboard") -> None:
        mask = 0b0000_1111_1100_0111  # velocity only (MAVSDK's 2503 without yaw rate)
        self.send(mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0), link)


def waypoint(seq: int, lat_deg: float, lon_deg: float, rel_alt_m: float, acceptance_m: float = 1.0,
             hold_s: float = 0.0) -> object:
    """A MISSION_ITEM_INT NAV_WAYPOINT as MAVSDK sends it (frame GLOBAL_RELATIVE_ALT_INT, yaw NaN)."""
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
        hold_s, acceptance_m, 0.0, NAN, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), rel_alt_m, 0)


def upload_mission(gcs: LockstepGcs, items: list, link: str = "gcs", timeout_s: float = 5.0) -> int:
    """Mission upload with pymavlink over the lockstep link; returns the MISSION_ACK type."""
    start = gcs.now_us
    gcs.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0), link)
    sent: set[int] = set()

    def step() -> bool:
        for r in gcs.messages("MISSION_REQUEST_INT", link, start) + gcs.messages("MISSION_REQUEST", link, start):
            seq = r.msg.seq  # type: ignore[attr-defined]
            if seq not in sent:
                gcs.send(items[seq], link)
                sent.add(seq)
        return bool(gcs.messages("MISSION_ACK", link, start))

    assert gcs.run(timeout_s, until=step), "no MISSION_ACK"
    return gcs.messages("MISSION_ACK", link, start)[-1].msg.type  # type: ignore[attr-defined]
