"""`LockstepGcs`: pymavlink clients on a `SitlInstance`'s onboard and GCS links, in lockstep, in memory.

A real `SitlInstance` (physics, sensors, flight stack, MAVLink endpoint) wired to pymavlink on the other end
of in-memory pipes: `run` steps the instance one physics step at a time, pumps the pipes and parses what the
vehicle sent; a GCS heartbeat goes out every second. Time is the vehicle's simulated time: no sockets, no wall
clock, every run identical for a seed. The commands are the ones a GCS script or MAVSDK sends (arm, take-off,
mode, goto, offboard setpoints).

This is the stepping loop every lockstep client shares: `sitl.testing.LockstepGcs` (the test helper, adding
the flight track for the assertion helpers) extends it, `launcher.ball_catch` flies its closed loop on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from sitl.mavlink.transport import InMemoryTransport, pipe_pair
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario
from uwbproto.px4 import px4_custom_mode, px4_mode_name

__all__ = ["LockstepGcs", "Received", "NAV_STATE_HOLD"]

NAN = math.nan
#: PX4's (main mode, sub mode) of AUTO.LOITER ("Hold") in the commander's nav state
NAV_STATE_HOLD = (4, 3)
_HOLD_CUSTOM_MODE = px4_custom_mode(*NAV_STATE_HOLD)
_IN_AIR = 2  # MAV_LANDED_STATE_IN_AIR


@dataclass
class Received:
    """One message a client received: vehicle time, link ("onboard" or "gcs"), the pymavlink message."""

    t_us: int
    link: str
    msg: Any


@dataclass
class LockstepGcs:
    """Drives a `SitlInstance` with pymavlink clients on its onboard and GCS links (lockstep, in memory).

    Sends a GCS heartbeat every second (``heartbeat=False`` to test the GCS-loss failsafe), records every
    received message (``log``, ``messages(kind)``; ``keep_log=False`` keeps only the latest of each type,
    `latest`), and offers the commands a GCS sends.
    """

    instance: SitlInstance
    heartbeat: bool = True
    log: list[Received] = field(default_factory=list)
    #: called after every physics step with the instance (fault drivers, recorders); must be cheap
    step_hooks: list[Callable[[SitlInstance], None]] = field(default_factory=list)
    #: links ("onboard", "gcs") currently cut: every datagram in either direction is lost
    cut_links: set[str] = field(default_factory=set)
    #: keep every received message (``log``, `messages`); False: only the latest of each type and link
    keep_log: bool = True

    def __post_init__(self) -> None:
        self.pipes = {}
        self.ends = {}
        for link in ("onboard", "gcs"):
            vehicle_end, client_end = pipe_pair()
            self.pipes[link] = vehicle_end
            self.ends[link] = client_end
        self.transport = InMemoryTransport(self.instance.endpoint, self.pipes)
        self.by_type: dict[str, list[Received]] = {}
        self.last: dict[tuple[str, str], Received] = {}
        self.mav = {link: mav.MAVLink(None, srcSystem=255, srcComponent=190) for link in self.ends}
        for m in self.mav.values():
            m.robust_parsing = True
        self._next_hb_us = 0

    @classmethod
    def for_scenario(cls, name: str = "sitl_default", overrides: dict | None = None, **kw: Any) -> LockstepGcs:
        """A fresh vehicle of a bundled scenario (or a .toml path), with `overrides` merged into it."""
        return cls(SitlInstance(load_scenario(name, overrides)), **kw)

    # ------------------------------------------------------------------------------------------------ io
    @property
    def now_us(self) -> int:
        """Vehicle time, µs."""
        return self.instance.now_us

    @property
    def stack(self) -> Any:
        """The flight stack (`sitl.fc.stack.FlightStack`): commander, navigator, estimator state."""
        return self.instance.stack

    @property
    def armed(self) -> bool:
        """The commander's armed state (what the next HEARTBEAT will report)."""
        return bool(self.stack.cmdr.armed)

    def send(self, msg: Any, link: str = "gcs") -> None:
        data = msg.pack(self.mav[link])
        if link not in self.cut_links:
            self.ends[link].send(data)

    def command(self, command: int, *params: float, link: str = "gcs") -> None:
        """COMMAND_LONG to the autopilot (1, 1) with up to seven parameters."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p), link)

    def run(self, seconds: float, until: Callable[[], bool] | None = None, check_every_us: int = 10_000) -> bool:
        """Advance simulated time by up to `seconds`; stop early, returning True, once ``until()`` holds
        (checked every `check_every_us`). Without `until` it runs the whole time and returns True; with one
        that never held it returns False."""
        end = self.now_us + round(seconds * 1e6)
        while self.now_us < end:
            if self.heartbeat and self.now_us >= self._next_hb_us:
                self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                self._next_hb_us = self.now_us + 1_000_000
            self.instance.step()
            for hook in self.step_hooks:
                hook(self.instance)
            self.transport.pump(self.now_us)
            for link, end_ in self.ends.items():
                while (data := end_.recv_nowait()) is not None:
                    if link in self.cut_links:
                        continue
                    for msg in self.mav[link].parse_buffer(data) or []:
                        self._received(Received(self.now_us, link, msg))
            if until is not None and self.now_us % check_every_us == 0 and until():
                return True
        return until is None

    def _received(self, rec: Received) -> None:
        kind = rec.msg.get_type()
        if kind != "HEARTBEAT" or rec.msg.get_srcComponent() == 1:  # the autopilot's heartbeat, not a peer's
            self.last[(rec.link, kind)] = rec
        if self.keep_log:
            self.log.append(rec)
            self.by_type.setdefault(kind, []).append(rec)

    # ----------------------------------------------------------------------------------------- queries
    def latest(self, kind: str, link: str = "onboard") -> Any:
        """The last message of one type received on a link (for HEARTBEAT: the autopilot's), or None."""
        rec = self.last.get((link, kind))
        return None if rec is None else rec.msg

    def messages(self, kind: str, link: str | None = None, since_us: int = 0) -> list[Received]:
        """Received messages of one type (e.g. "COMMAND_ACK"), optionally of one link and since a time."""
        return [r for r in self.by_type.get(kind, ()) if r.t_us >= since_us and (link is None or r.link == link)]

    def acks(self, command: int, since_us: int = 0) -> list[int]:
        """The MAV_RESULTs of the COMMAND_ACKs for `command`."""
        return [r.msg.result for r in self.messages("COMMAND_ACK", since_us=since_us) if r.msg.command == command]

    def texts(self, since_us: int = 0) -> list[str]:
        """STATUSTEXTs on the GCS link, with PX4's 50-character chunks (same id) joined."""
        out: list[str] = []
        open_id = None
        for r in self.messages("STATUSTEXT", "gcs", since_us):
            m = r.msg
            if m.id and m.id == open_id and m.chunk_seq > 0:
                out[-1] += m.text
            else:
                out.append(m.text)
                open_id = m.id if m.id else None
        return out

    def custom_mode(self) -> int:
        """PX4's custom mode in the last autopilot HEARTBEAT on the GCS link (-1 before the first)."""
        hb = self.latest("HEARTBEAT", "gcs")
        return -1 if hb is None else int(hb.custom_mode)

    def mode_name(self) -> str:
        """The flight mode of the last autopilot HEARTBEAT, as pymavlink names it ("AUTO", "OFFBOARD", ...)."""
        hb = self.latest("HEARTBEAT", "gcs")
        return mavutil.mode_string_v10(hb) if hb is not None else ""

    def wait_for_mode(self, name: str, timeout_s: float) -> bool:
        """Run until an autopilot HEARTBEAT reports the mode `name` (pymavlink's names: "LOITER" for Hold,
        "TAKEOFF", "OFFBOARD", "POSCTL", "RTL", "LAND", "MISSION", ...); False if it did not within the time."""
        return self.mode_name() == name or self.run(timeout_s, until=lambda: self.mode_name() == name)

    def truth(self) -> tuple:
        """The simulated truth: (position, velocity, quaternion wxyz, body rates, acceleration), world ENU."""
        return self.instance.vehicle.quad.kinematics()

    def record(self, rate_hz: float = 100.0) -> None:
        """Record the truth at `rate_hz` and the commander's (mode, armed) changes from now on (``truth_rows``,
        ``states``: what `sitl.testing.LockstepGcs.track` and ``flight_log`` read)."""
        if getattr(self, "_truth_rows", None) is None:
            self._truth_rows: list[tuple] = []
            self._states: list[tuple[int, str, bool]] = []  # (t_us, PX4 mode, armed) at each change
            period_us = round(1e6 / rate_hz)

            def rec(inst: SitlInstance) -> None:
                cmdr = inst.stack.cmdr
                state = (cmdr.nav_mode, bool(cmdr.armed))
                if not self._states or state != self._last_state:
                    self._last_state = state
                    self._states.append((inst.now_us, px4_mode_name(px4_custom_mode(*state[0])), state[1]))
                if inst.now_us % period_us == 0:
                    self._truth_rows.append((inst.now_us, *inst.vehicle.quad.kinematics()))

            self.step_hooks.append(rec)

    # --------------------------------------------------------------------------------------- actions
    def arm(self) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self) -> None:
        """NAV_TAKEOFF with every parameter NaN (MIS_TAKEOFF_ALT above home), as MAVSDK sends it."""
        self.command(mav.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7))

    def set_mode(self, main: int, sub: int = 0) -> None:
        self.command(mav.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def fly_to_hold(self, timeout_s: float = 20.0, *, observed: bool = False) -> None:
        """Arm, take off with the default altitude and wait for Hold in the air (TimeoutError if it does not).

        ``observed=False`` waits on the flight stack itself (home set; Hold and not landed); ``observed=True``
        on what a GCS receives (HOME_POSITION; a HEARTBEAT in Hold and EXTENDED_SYS_STATE in the air), which
        lags the stack by up to a stream period."""
        if observed:
            def home() -> bool:
                return self.latest("HOME_POSITION", "gcs") is not None

            def hovering() -> bool:
                ext = self.latest("EXTENDED_SYS_STATE", "gcs")
                return self.custom_mode() == _HOLD_CUSTOM_MODE and ext is not None and ext.landed_state == _IN_AIR
        else:
            def home() -> bool:
                return self.stack.home_m is not None

            def hovering() -> bool:
                return self.stack.cmdr.nav_mode == NAV_STATE_HOLD and not self.stack.landdet.landed
        if not self.run(3.0, until=home):
            raise TimeoutError("no home position within 3 s (no position estimate?)")
        self.arm()
        self.takeoff()
        if not self.run(timeout_s, until=hovering):
            raise TimeoutError(f"not hovering in Hold {timeout_s:g} s after the takeoff command; "
                               f"STATUSTEXT: {self.texts()[-3:]}")

    def goto(self, north_m: float, east_m: float, up_m: float, link: str = "gcs") -> None:
        """MAVSDK's goto_location: COMMAND_INT DO_REPOSITION, frame 0 (as observed), p2 = 1 (change mode),
        AMSL altitude, to a point given in metres from the local origin."""
        proj = self.stack.projection
        lat, lon = proj.reproject(north_m, east_m)
        self.send(mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN,
                                                  int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                  proj.alt0_m + up_m), link)

    def setpoint_velocity(self, vn: float, ve: float, vd: float, link: str = "onboard") -> None:
        """SET_POSITION_TARGET_LOCAL_NED with a velocity only (MAVSDK's offboard velocity, NED)."""
        mask = 0b0000_1111_1100_0111  # velocity only (MAVSDK's 2503 without yaw rate)
        self.send(mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0), link)
