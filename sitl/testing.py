"""Helpers for integration tests against the emulated PX4 (for your tests as much as ours; `docs/testing.md`).

Two ways to put a vehicle under test:

* **Lockstep, in process** — `LockstepGcs`: a real `SitlInstance` (physics, sensors, flight stack, MAVLink
  endpoint) wired to pymavlink clients on its onboard and GCS links through in-memory pipes. Time is the
  vehicle's simulated time: no sockets, no wall clock, a minute of flight in a few seconds, every run identical
  for a seed. For the logic of a mission script, a failsafe reaction, a parameter's effect.
* **Over UDP, as its own process** — `serve_process`: ``uwb-sitl serve`` on PX4's ports for instance ``i``
  (``udpin://0.0.0.0:14540+i`` for MAVSDK, the GCS link towards ``gcs_port``), optionally faster than real
  time; for the real clients (MAVSDK, QGroundControl, your companion process). `free_px4_instance` picks an
  instance whose ports are free, so parallel test runs do not collide.

Example (lockstep)::

    from sitl.testing import LockstepGcs

    gcs = LockstepGcs.for_scenario("sitl_default")
    gcs.fly_to_hold()                                   # arm, take off to MIS_TAKEOFF_ALT, wait for Hold
    gcs.goto(5.0, 0.0, 2.5)                             # 5 m north, as MAVSDK's goto_location
    assert gcs.run(20.0, until=lambda: abs(gcs.truth()[0][1] - 5.0) < 0.3)  # truth is ENU: north = y
    assert gcs.wait_for_mode("LOITER", 2.0)             # the HEARTBEAT's mode (1 Hz), as a GCS sees it

More in `docs/testing.md`.
"""

from __future__ import annotations

import contextlib
import math
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from sitl.mavlink.transport import InMemoryTransport, pipe_pair
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario

__all__ = ["LockstepGcs", "Received", "ServedSitl", "free_port", "free_px4_instance", "serve_process",
           "udp_port_free", "upload_mission", "waypoint", "NAV_STATE_HOLD"]

NAN = math.nan
#: PX4's (main mode, sub mode) of AUTO.LOITER ("Hold") in the commander's nav state
NAV_STATE_HOLD = (4, 3)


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
    received message (``log``, ``messages(kind)``), and offers the commands a GCS script sends.
    """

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
        self.ends[link].send(msg.pack(self.mav[link]))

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

    def mode_name(self) -> str:
        """The flight mode of the last autopilot HEARTBEAT, as pymavlink names it ("AUTO", "OFFBOARD", ...)."""
        hb = [r for r in self.messages("HEARTBEAT", "gcs") if r.msg.get_srcComponent() == 1]
        return mavutil.mode_string_v10(hb[-1].msg) if hb else ""

    def wait_for_mode(self, name: str, timeout_s: float) -> bool:
        """Run until an autopilot HEARTBEAT reports the mode `name` (pymavlink's names: "LOITER" for Hold,
        "TAKEOFF", "OFFBOARD", "POSCTL", "RTL", "LAND", "MISSION", ...); False if it did not within the time."""
        return self.mode_name() == name or self.run(timeout_s, until=lambda: self.mode_name() == name)

    def truth(self) -> tuple:
        """The simulated truth: (position, velocity, quaternion wxyz, body rates, acceleration), world ENU."""
        return self.instance.vehicle.quad.kinematics()

    # --------------------------------------------------------------------------------------- actions
    def arm(self) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self) -> None:
        """NAV_TAKEOFF with every parameter NaN (MIS_TAKEOFF_ALT above home), as MAVSDK sends it."""
        self.command(mav.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7))

    def set_mode(self, main: int, sub: int = 0) -> None:
        self.command(mav.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def fly_to_hold(self, timeout_s: float = 20.0) -> None:
        """Arm, take off with the default altitude and wait for Hold in the air (TimeoutError if it does not)."""
        if not self.run(3.0, until=lambda: self.stack.home_m is not None):
            raise TimeoutError("no home position within 3 s (no position estimate?)")
        self.arm()
        self.takeoff()
        if not self.run(timeout_s, until=lambda: self.stack.cmdr.nav_mode == NAV_STATE_HOLD
                        and not self.stack.landdet.landed):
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


def waypoint(seq: int, lat_deg: float, lon_deg: float, rel_alt_m: float, acceptance_m: float = 1.0,
             hold_s: float = 0.0) -> Any:
    """A MISSION_ITEM_INT NAV_WAYPOINT as MAVSDK sends it (frame GLOBAL_RELATIVE_ALT_INT, yaw NaN)."""
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 1 if seq == 0 else 0, 1,
        hold_s, acceptance_m, 0.0, NAN, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), rel_alt_m, 0)


def upload_mission(gcs: LockstepGcs, items: list, link: str = "gcs", timeout_s: float = 5.0) -> int:
    """Mission upload with pymavlink over the lockstep link; returns the MISSION_ACK type (0 = accepted)."""
    start = gcs.now_us
    gcs.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0), link)
    sent: set[int] = set()

    def step() -> bool:
        for r in gcs.messages("MISSION_REQUEST_INT", link, start) + gcs.messages("MISSION_REQUEST", link, start):
            seq = r.msg.seq
            if seq not in sent:
                gcs.send(items[seq], link)
                sent.add(seq)
        return bool(gcs.messages("MISSION_ACK", link, start))

    if not gcs.run(timeout_s, until=step):
        raise TimeoutError(f"no MISSION_ACK within {timeout_s:g} s")
    return gcs.messages("MISSION_ACK", link, start)[-1].msg.type


# ------------------------------------------------------------------------------------------------ UDP
def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_px4_instance(exclude: frozenset[int] | set[int] = frozenset(), first: int = 2) -> int:
    """A PX4 SITL instance number (from `first`) whose onboard and GCS ports (1454x, 1458x, 1857x) are free."""
    for i in range(first, 10):
        if i not in exclude and all(udp_port_free(p) for p in (14540 + i, 14580 + i, 18570 + i)):
            return i
    raise RuntimeError("no free PX4 SITL instance: ports 1454x/1458x/1857x are all busy")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """An ephemeral loopback port of the given socket kind (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class ServedSitl:
    """A running ``uwb-sitl serve`` process (`serve_process`)."""

    process: subprocess.Popen
    instance: int
    speed: float
    banner: list[str]
    output: str = ""  #: everything it printed, filled in when it has stopped

    @property
    def mavsdk_url(self) -> str:
        """Where MAVSDK (or another onboard client) listens: ``udpin://127.0.0.1:14540+i``."""
        return f"udpin://127.0.0.1:{14540 + self.instance}"

    @property
    def system_id(self) -> int:
        """The vehicle's MAV_SYS_ID: 1 + instance, as PX4's SITL scripts set it."""
        return 1 + self.instance

    @property
    def pymavlink_url(self) -> str:
        return f"udpin:127.0.0.1:{14540 + self.instance}"


@contextlib.contextmanager
def serve_process(instance: int | None = None, *, speed: float = 1.0, scenario: str = "sitl_default",
                  gcs_port: int | None = None, duration_s: float = 3600.0, extra: tuple[str, ...] = (),
                  start_timeout_s: float = 30.0) -> Iterator[ServedSitl]:
    """Run ``uwb-sitl serve`` for the block; stop it (SIGTERM, then kill) on the way out.

    `instance` None picks a free one (`free_px4_instance`); `gcs_port` None an ephemeral port, so that no
    QGroundControl on 14550 receives test traffic. At ``speed`` > 1 PX4's link-loss timeouts scale with it, as
    PX4's SITL scripts scale them. Raises RuntimeError (with what it printed) if it does not come up.
    """
    inst = free_px4_instance() if instance is None else instance
    cmd = [sys.executable, "-m", "sitl", "serve", "-i", str(inst), "--speed", f"{speed:g}", "--scenario", scenario,
           "--gcs-remote-port", str(gcs_port if gcs_port is not None else free_port()),
           "--duration", f"{duration_s:g}", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    banner: list[str] = []
    served = ServedSitl(proc, inst, speed, banner)
    try:
        deadline = time.monotonic() + start_timeout_s
        up = False
        while time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            banner.append(line)
            if "Ctrl-C to stop" in line:
                up = True
                break
        if not up:
            raise RuntimeError("uwb-sitl serve did not start: " + "".join(banner)[-2000:])
        yield served
    finally:
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        served.output = "".join(banner) + (out or "")
