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

For test suites: a fault schedule (`faults`: time- or condition-triggered, the scenario's ``[[faults]]`` kinds
plus a harness link loss; `FaultDriver` applies the runtime ones from a physics-step hook), `FlightTrack` (a
flight as truth, estimate, modes, contacts and a timeline) and assertion helpers that print the timeline when
they fail (`assert_landed_and_disarmed`, `assert_inside_box`, `assert_position_error_below`,
`assert_entered_mode`, `assert_no_ground_contact_above`). The pytest plugin (`sitl.pytest_plugin`) builds its
fixtures from these.

More in `docs/testing.md`.
"""

from __future__ import annotations

import contextlib
import math
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sitl.lockstep_gcs import NAV_STATE_HOLD, Received
from sitl.lockstep_gcs import LockstepGcs as _LockstepGcs
from sitl.runner import SitlInstance, impact_speed_m_s
from sitl.scenario import FAULT_KINDS, FaultEvent, ScenarioError
from uwbproto.px4 import PX4_MODE_ALIASES, PX4_MODES, px4_mode

__all__ = ["LockstepGcs", "Received", "ServedSitl", "free_port", "free_px4_instance", "serve_process",
           "udp_port_free", "upload_mission", "waypoint", "NAV_STATE_HOLD",
           "Fault", "FaultDriver", "FaultSchedule", "FlightTrack", "TruthState", "LINK_FAULTS", "faults",
           "assert_entered_mode", "assert_inside_box", "assert_landed_and_disarmed",
           "assert_no_ground_contact_above", "assert_position_error_below", "plot_track"]

NAN = math.nan


@dataclass
class LockstepGcs(_LockstepGcs):
    """`sitl.lockstep_gcs.LockstepGcs` (pymavlink on a `SitlInstance`'s links, lockstep, in memory) with the
    flight as the assertion helpers read it (`track`) and as a flight log (`flight_log`); call `record` first.

    Sends a GCS heartbeat every second (``heartbeat=False`` to test the GCS-loss failsafe), records every
    received message (``log``, ``messages(kind)``), and offers the commands a GCS script sends.
    """

    def track(self) -> FlightTrack:
        """What happened so far, for the assertion helpers: the recorded truth (`record`), the commander's
        modes and armed state as they changed, STATUSTEXTs, and the vehicle's events (faults, contacts)."""
        rows = getattr(self, "_truth_rows", None) or []
        t = np.array([r[0] for r in rows], dtype=float) * 1e-6
        pos = np.array([r[1] for r in rows], dtype=float).reshape(-1, 3)
        vel = np.array([r[2] for r in rows], dtype=float).reshape(-1, 3)
        modes: list[tuple[float, str]] = []
        armed: list[tuple[float, bool]] = []
        events: list[tuple[float, str, str]] = []
        for t_us, name, is_armed in getattr(self, "_states", None) or []:  # the commander's, as it changes
            if not modes or modes[-1][1] != name:
                modes.append((t_us * 1e-6, name))
                events.append((t_us * 1e-6, "mode", name))
            if not armed or armed[-1][1] != is_armed:
                armed.append((t_us * 1e-6, is_armed))
                events.append((t_us * 1e-6, "armed" if is_armed else "disarmed", ""))
        stext = self.messages("STATUSTEXT", "gcs")
        for r, text in zip(stext, _joined_texts(stext), strict=False):
            if text is not None:
                events.append((r.t_us * 1e-6, "statustext", text.rstrip("\t")))
        for e in self.instance.vehicle.events:
            events.append((e.t_us * 1e-6, e.kind, e.detail))
        events.extend(getattr(self, "harness_events", ()))  # a FaultDriver's link faults
        contacts = [(e.t_us * 1e-6, e.kind, impact_speed_m_s(e.detail)) for e in self.instance.vehicle.events
                    if e.kind in ("touchdown", "crash")]
        events.sort(key=lambda e: e[0])
        return FlightTrack(t, pos, vel, modes=modes, armed=armed, events=events, contacts=contacts,
                           label=f"lockstep {self.instance.scenario.name} seed {self.instance.scenario.seed}")

    def flight_log(self) -> Any:
        """The recorded truth as a vehicle flight log (`uwbproto.flightlog.FlightLog`, truth streams only)."""
        from sitl.flightlog import FlightRecorder

        sc = self.instance.scenario
        rec = FlightRecorder(sc.vehicle.n_rotors, np.array([a.position_m for a in sc.anchors]))
        for row in getattr(self, "_truth_rows", None) or []:
            rec.add_truth(*row)
        return rec.finish({"scenario": sc.name, "seed": sc.seed, "source": "sitl.testing.LockstepGcs"})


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


# ------------------------------------------------------------------------------------ fault schedule
#: faults that are not the vehicle's (scenario ``[[faults]]``) but the test harness's: it drops the link's bytes
LINK_FAULTS: dict[str, str] = {
    "link_loss": "link (onboard|gcs|all): every MAVLink datagram of the link is lost, both directions",
}


@dataclass(frozen=True)
class TruthState:
    """What a fault's ``when`` condition sees, every 10 ms of simulated time (world ENU, SI)."""

    t_s: float
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    armed: bool
    landed: bool


@dataclass(frozen=True)
class Fault:
    """One fault of a schedule: a scenario fault kind (`sitl.scenario.FAULT_KINDS`, the TOML ``[[faults]]``
    keys as ``options``) or a harness fault (`LINK_FAULTS`), switched on at ``at_s`` or at the first 10 ms tick
    where ``when(TruthState)`` holds, for ``duration_s`` (None: until the end). Build them with `faults`."""

    kind: str
    at_s: float | None = None
    when: Callable[[TruthState], bool] | None = None
    duration_s: float | None = None
    options: tuple[tuple[str, Any], ...] = ()
    label: str = ""  #: what ``when`` means, for the timeline (default: the function's name)

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS and self.kind not in LINK_FAULTS:
            raise ScenarioError(f"unknown fault kind {self.kind!r}: expected one of "
                                f"{', '.join(sorted([*FAULT_KINDS, *LINK_FAULTS]))}")
        if (self.at_s is None) == (self.when is None):
            raise ScenarioError(f"fault {self.kind}: give exactly one of at_s (a time, s) or when (a condition)")
        if self.at_s is not None and not (isinstance(self.at_s, int | float) and math.isfinite(self.at_s)
                                          and self.at_s >= 0):
            raise ScenarioError(f"fault {self.kind}: at_s = {self.at_s!r}: expected a time >= 0 s")
        if self.when is not None and not callable(self.when):
            raise ScenarioError(f"fault {self.kind}: when = {self.when!r}: expected a callable(TruthState) -> bool")
        if self.duration_s is not None and not (isinstance(self.duration_s, int | float) and self.duration_s > 0):
            raise ScenarioError(f"fault {self.kind}: duration_s = {self.duration_s!r}: expected a duration > 0 s")
        if self.kind == "link_loss":
            link = dict(self.options).get("link", "onboard")
            if link not in ("onboard", "gcs", "all") or set(dict(self.options)) - {"link"}:
                raise ScenarioError(f"fault link_loss: options {dict(self.options)!r}: expected link = "
                                    f"'onboard', 'gcs' or 'all'")

    @property
    def vehicle_fault(self) -> bool:
        return self.kind in FAULT_KINDS

    @property
    def timed(self) -> bool:
        return self.at_s is not None

    def toml(self, t_s: float | None = None) -> dict[str, Any]:
        """The scenario ``[[faults]]`` table of this fault (at ``t_s``, default `at_s`)."""
        if not self.vehicle_fault:
            raise ScenarioError(f"fault {self.kind} is a harness fault, not a scenario [[faults]] kind")
        out: dict[str, Any] = {"kind": self.kind, "t_s": float(self.at_s if t_s is None else t_s)}
        if self.duration_s is not None:
            out["duration_s"] = float(self.duration_s)
        for k, v in self.options:
            out[k] = list(v) if isinstance(v, tuple) else v
        return out

    def describe(self) -> str:
        opts = " ".join(f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in self.options)
        trig = f"at {self.at_s:g} s" if self.at_s is not None else \
            f"when {self.label or getattr(self.when, '__name__', 'condition')}"
        dur = f" for {self.duration_s:g} s" if self.duration_s is not None else ""
        return f"{self.kind}{' ' + opts if opts else ''} {trig}{dur}"

    @classmethod
    def from_toml(cls, table: dict[str, Any]) -> Fault:
        """A fault from its scenario ``[[faults]]`` table (``kind``, ``t_s``, ``duration_s`` and the kind's keys)."""
        if not isinstance(table, dict) or "kind" not in table:
            raise ScenarioError(f"fault {table!r}: expected a table with 'kind' and 't_s'")
        rest = {k: v for k, v in table.items() if k not in ("kind", "t_s", "duration_s")}
        return cls(str(table["kind"]), at_s=table.get("t_s", 0.0), duration_s=table.get("duration_s"),
                   options=tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in rest.items()))


def _fault(kind: str, at_s: float | None, when: Callable[[TruthState], bool] | None, duration_s: float | None,
           label: str = "", **options: Any) -> Fault:
    return Fault(kind, at_s, when, duration_s, tuple((k, tuple(v) if isinstance(v, list | tuple) else v)
                                                     for k, v in options.items() if v is not None), label)


class faults:  # noqa: N801 - a namespace, read as ``faults.propeller_loss(...)``
    """Builders of `Fault`: each takes ``at_s=`` (a time) or ``when=`` (a condition on `TruthState`) and an
    optional ``duration_s``. The vehicle faults are the scenario's ``[[faults]]`` kinds (the same validation);
    ``link_loss`` is done by the harness (the lockstep GCS's links, the embedded companion's pipe)."""

    @staticmethod
    def propeller_loss(rotor: int, *, at_s: float | None = None, when: Callable | None = None,
                       duration_s: float | None = None, label: str = "") -> Fault:
        return _fault("propeller_loss", at_s, when, duration_s, label, rotor=rotor)

    @staticmethod
    def motor_off(rotor: int, *, at_s: float | None = None, when: Callable | None = None,
                  duration_s: float | None = None, label: str = "") -> Fault:
        return _fault("motor_off", at_s, when, duration_s, label, rotor=rotor)

    @staticmethod
    def uwb_cut(*, at_s: float | None = None, when: Callable | None = None, duration_s: float | None = None,
                label: str = "") -> Fault:
        """The UWB tag stops ranging (``uwb_off``)."""
        return _fault("uwb_off", at_s, when, duration_s, label)

    @staticmethod
    def anchor_dropout(anchors: list[int] | tuple[int, ...], *, at_s: float | None = None,
                       when: Callable | None = None, duration_s: float | None = None, label: str = "") -> Fault:
        """No replies from these anchor ids (``uwb_dropout``)."""
        return _fault("uwb_dropout", at_s, when, duration_s, label, anchors=tuple(anchors))

    @staticmethod
    def imu_failure(*, at_s: float | None = None, when: Callable | None = None, duration_s: float | None = None,
                    label: str = "") -> Fault:
        """No IMU samples (``imu_off``)."""
        return _fault("imu_off", at_s, when, duration_s, label)

    @staticmethod
    def gps_loss(*, at_s: float | None = None, when: Callable | None = None, duration_s: float | None = None,
                 label: str = "") -> Fault:
        """No GPS fixes (``gps_off``)."""
        return _fault("gps_off", at_s, when, duration_s, label)

    @staticmethod
    def link_loss(link: str = "onboard", *, at_s: float | None = None, when: Callable | None = None,
                  duration_s: float | None = None, label: str = "") -> Fault:
        """Every MAVLink datagram of ``link`` ("onboard": the companion's / 14540's, "gcs", "all") is lost."""
        return _fault("link_loss", at_s, when, duration_s, label, link=link)

    @staticmethod
    def of(kind: str, *, at_s: float | None = None, when: Callable | None = None, duration_s: float | None = None,
           label: str = "", **options: Any) -> Fault:
        """Any kind of `sitl.scenario.FAULT_KINDS` with its TOML keys, e.g. ``faults.of("wind", at_s=5,
        velocity_m_s=[2, 0, 0])``."""
        return _fault(kind, at_s, when, duration_s, label, **options)


def as_fault(item: Any) -> Fault:
    """A `Fault`, or a scenario ``[[faults]]`` table (dict) turned into one; ScenarioError otherwise."""
    if isinstance(item, Fault):
        return item
    if isinstance(item, dict):
        return Fault.from_toml(item)
    raise ScenarioError(f"fault {item!r}: expected a sitl.testing.Fault (faults.propeller_loss(...), ...) "
                        f"or a [[faults]] table such as {{'kind': 'uwb_off', 't_s': 5.0}}")


class FaultSchedule:
    """A list of faults, split into what the scenario does (timed vehicle faults become its ``[[faults]]``)
    and what a `FaultDriver` does during the run (conditional vehicle faults, link faults)."""

    def __init__(self, items: Any = ()) -> None:
        self.faults = [as_fault(f) for f in (items or ())]

    def scenario_faults(self, existing: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
        return [*(existing or []), *(f.toml() for f in self.faults if f.vehicle_fault and f.timed)]

    def runtime_faults(self) -> list[Fault]:
        return [f for f in self.faults if not (f.vehicle_fault and f.timed)]

    def bind(self, load: Callable[[list[dict[str, Any]]], Any],
             existing: list[dict[str, Any]] | None = None) -> tuple[Any, FaultDriver]:
        """``load(faults_tables)`` -> Scenario. Validates every fault with the scenario parser and returns the
        scenario (its file's ``existing`` faults and the timed vehicle faults in it) and the driver of the
        others."""
        scenario = load(self.scenario_faults(existing))
        runtime = self.runtime_faults()
        vehicle = [f for f in runtime if f.vehicle_fault]
        events: list[FaultEvent] = list(load([f.toml(t_s=0.0) for f in vehicle]).faults) if vehicle else []
        it = iter(events)
        bound = [(f, next(it) if f.vehicle_fault else None) for f in runtime]
        return scenario, FaultDriver(bound)


class FaultDriver:
    """Switches the runtime faults on (and off after their duration) from a physics-step hook.

    ``set_link(link, cut)`` does a link loss ("onboard", "gcs" or "all"); `applied` lists what was done."""

    def __init__(self, bound: list[tuple[Fault, FaultEvent | None]],
                 set_link: Callable[[str, bool], None] | None = None) -> None:
        self.pending = list(bound)
        self.active: list[tuple[int, Fault, FaultEvent | None]] = []
        self.set_link = set_link
        self.applied: list[tuple[float, str, str]] = []

    def __bool__(self) -> bool:
        return bool(self.pending or self.active)

    def _switch(self, inst: SitlInstance, f: Fault, ev: FaultEvent | None, on: bool) -> None:
        t = inst.now_us
        if ev is not None:
            inst.vehicle.apply_fault(FaultEvent(t, ev.kind, ev.duration_us, ev.rotor, ev.anchors, ev.bias_m,
                                                ev.size, ev.rate, ev.vector), on)
        else:
            if self.set_link is None:
                raise ScenarioError(f"fault {f.kind}: this vehicle has no link the harness can cut")
            self.set_link(str(dict(f.options).get("link", "onboard")), on)
            self.applied.append((t * 1e-6, "fault_on" if on else "fault_off", f.describe()))

    def __call__(self, inst: SitlInstance) -> None:
        t = inst.now_us
        if t % 10_000:
            return
        for item in list(self.active):
            if t >= item[0]:
                self.active.remove(item)
                self._switch(inst, item[1], item[2], False)
        if not self.pending:
            return
        state = None
        for f, ev in list(self.pending):
            if f.at_s is not None:
                due = t >= round(f.at_s * 1e6)
            else:
                if state is None:
                    p, v, *_ = inst.vehicle.quad.kinematics()
                    state = TruthState(t * 1e-6, tuple(map(float, p)), tuple(map(float, v)),
                                       bool(inst.stack.cmdr.armed), bool(inst.stack.landdet.landed))
                due = bool(f.when(state))  # type: ignore[misc]
            if due:
                self.pending.remove((f, ev))
                self._switch(inst, f, ev, True)
                if f.duration_s is not None:
                    self.active.append((t + round(f.duration_s * 1e6), f, ev))


# ------------------------------------------------------------------------------ track and assertions
@dataclass
class FlightTrack:
    """One flight as the assertion helpers read it: the truth (world ENU), the estimate if there is one, the
    autopilot's modes and armed state, the failsafe's modes, ground contacts and a timeline of events."""

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    estimate_t_s: np.ndarray | None = None
    estimate_m: np.ndarray | None = None
    modes: list[tuple[float, str]] = field(default_factory=list)
    armed: list[tuple[float, bool]] = field(default_factory=list)
    failsafe_modes: list[tuple[float, str]] = field(default_factory=list)
    contacts: list[tuple[float, str, float]] = field(default_factory=list)  #: (t, touchdown|crash, impact m/s)
    events: list[tuple[float, str, str]] = field(default_factory=list)     #: (t, kind, detail), time order
    label: str = ""

    def timeline(self, around_s: float | None = None, window_s: float = 5.0, limit: int = 40) -> str:
        """The events as text lines, optionally only those within ``window_s`` of ``around_s``."""
        evs = self.events
        if around_s is not None:
            evs = [e for e in evs if abs(e[0] - around_s) <= window_s]
        lines = [f"  {t:9.3f} s  {kind:<12} {detail}".rstrip() for t, kind, detail in evs]
        if len(lines) > limit:
            lines = lines[:limit // 2] + [f"  ... {len(lines) - limit} more ..."] + lines[-limit // 2:]
        head = f"timeline of {self.label or 'the flight'}"
        head += f" (within {window_s:g} s of {around_s:.3f} s):" if around_s is not None else ":"
        return "\n".join([head, *(lines or ["  (no events)"])])

    def at(self, t_s: float) -> np.ndarray:
        """The true position at the sample nearest ``t_s``."""
        if not len(self.t_s):
            return np.full(3, np.nan)
        return self.position_m[int(np.clip(np.searchsorted(self.t_s, t_s), 0, len(self.t_s) - 1))]


def _track(flight: Any) -> FlightTrack:
    if isinstance(flight, FlightTrack):
        return flight
    if hasattr(flight, "track"):
        return flight.track()
    raise TypeError(f"expected a FlightTrack or something with .track() (LockstepGcs, a companion flight), "
                    f"got {type(flight).__name__}")


def _fail(track: FlightTrack, message: str, around_s: float | None = None) -> None:
    __tracebackhide__ = True
    raise AssertionError(f"{message}\n{track.timeline(around_s)}")


def assert_landed_and_disarmed(flight: Any, within_s: float, *, since_s: float = 0.0,
                               max_height_m: float = 0.15) -> float:
    """The vehicle disarmed within ``within_s`` after ``since_s`` (simulated s), standing (height below
    ``max_height_m``) when it did. Returns the disarm time."""
    __tracebackhide__ = True
    tr = _track(flight)
    was_armed = any(a for t, a in tr.armed if t <= since_s) or any(a for _, a in tr.armed)
    dis = [t for t, a in tr.armed if not a and t >= since_s]
    if not was_armed:
        _fail(tr, "never armed: nothing to land")
    if not dis or dis[0] > since_s + within_s:
        end = tr.position_m[-1] if len(tr.t_s) else np.full(3, np.nan)
        when = f"disarmed only at {dis[0]:.3f} s" if dis else "still armed at the end"
        _fail(tr, f"not landed and disarmed within {within_s:g} s of {since_s:g} s: {when}; height at the "
                  f"end {end[2]:.2f} m (t = {tr.t_s[-1] if len(tr.t_s) else float('nan'):.2f} s)")
    h = float(tr.at(dis[0])[2])
    if not h <= max_height_m:
        _fail(tr, f"disarmed at {dis[0]:.3f} s but {h:.2f} m above the floor (> {max_height_m:g} m)", dis[0])
    return dis[0]


def assert_inside_box(flight: Any, lo_m: Any, hi_m: Any, *, since_s: float = 0.0,
                      until_s: float = math.inf) -> None:
    """The true position stayed inside the axis-aligned box [lo_m, hi_m] (world ENU, m) in the time window."""
    __tracebackhide__ = True
    tr = _track(flight)
    lo, hi = np.asarray(lo_m, float), np.asarray(hi_m, float)
    sel = (tr.t_s >= since_s) & (tr.t_s <= until_s)
    if not sel.any():
        _fail(tr, f"no truth samples between {since_s:g} s and {until_s:g} s")
    p = tr.position_m[sel]
    out = np.any((p < lo) | (p > hi), axis=1)
    if out.any():
        i = int(np.argmax(out))
        t = float(tr.t_s[sel][i])
        axes = [("xyz"[j], float(p[i, j])) for j in range(3) if not lo[j] <= p[i, j] <= hi[j]]
        worst = np.max(np.maximum(lo - p, p - hi))
        _fail(tr, f"left the box {lo.tolist()} .. {hi.tolist()} m at {t:.3f} s at {np.round(p[i], 3).tolist()} m "
                  f"({', '.join(f'{a} = {v:.3f} m' for a, v in axes)}); worst excursion {worst:.3f} m", t)


def assert_position_error_below(flight: Any, max_m: float, *, since_s: float = 0.0, until_s: float = math.inf,
                                stat: str = "max") -> float:
    """The estimate's position error against the truth (norm, m) stayed below ``max_m`` in the window;
    ``stat`` "max" (every sample) or "rms". Returns that statistic."""
    __tracebackhide__ = True
    tr = _track(flight)
    if stat not in ("max", "rms"):
        raise ValueError(f"stat = {stat!r}: expected 'max' or 'rms'")
    if tr.estimate_t_s is None or tr.estimate_m is None or not len(tr.estimate_t_s):
        _fail(tr, "this flight has no position estimate to compare (the embedded companion records one)")
    te = tr.estimate_t_s
    sel = (te >= since_s) & (te <= until_s) & (te >= tr.t_s[0]) & (te <= tr.t_s[-1])
    if not sel.any():
        _fail(tr, f"no estimates between {since_s:g} s and {until_s:g} s")
    truth = np.column_stack([np.interp(te[sel], tr.t_s, tr.position_m[:, j]) for j in range(3)])
    err = np.linalg.norm(tr.estimate_m[sel] - truth, axis=1)
    value = float(err.max() if stat == "max" else np.sqrt(np.mean(err ** 2)))
    if not value < max_m:
        i = int(np.argmax(err))
        t = float(te[sel][i])
        _fail(tr, f"position error {stat} {value:.4f} m >= {max_m:g} m over {float(te[sel][0]):.2f}.."
                  f"{float(te[sel][-1]):.2f} s; worst {err[i]:.4f} m at {t:.3f} s (estimate "
                  f"{np.round(tr.estimate_m[sel][i], 3).tolist()} vs truth {np.round(truth[i], 3).tolist()})", t)
    return value


def _mode_key(name: str) -> tuple[str, Any]:
    try:
        return "px4", px4_mode(name)
    except ValueError:
        return "failsafe", name.strip().lower()


def assert_entered_mode(flight: Any, mode: str, within_s: float, *, since_s: float = 0.0) -> float:
    """The autopilot (a PX4 mode name or alias: "AUTO.LAND", "LAND", "HOLD", ...) or the companion's failsafe
    (its modes: "relaxed_hover", "emergency_hover", ...) entered ``mode`` within ``within_s`` after ``since_s``.
    Returns the entry time."""
    __tracebackhide__ = True
    tr = _track(flight)
    kind, key = _mode_key(mode)
    if kind == "px4":
        seen = [(t, m) for t, m in tr.modes if m in PX4_MODES and PX4_MODES[m] == key]
        history = tr.modes
    else:
        seen = [(t, m) for t, m in tr.failsafe_modes if m.lower() == key]
        history = tr.failsafe_modes
        if not tr.failsafe_modes and key not in {n.lower() for n in PX4_MODE_ALIASES}:
            _fail(tr, f"{mode!r} is not a PX4 mode and this flight has no failsafe modes")
    hit = [t for t, _ in seen if since_s <= t <= since_s + within_s]
    if not hit:
        modes = ", ".join(f"{m} at {t:.2f} s" for t, m in history) or "none"
        _fail(tr, f"did not enter {mode} within {within_s:g} s of {since_s:g} s; {kind} modes: {modes}",
              since_s + within_s)
    return hit[0]


def assert_no_ground_contact_above(flight: Any, speed_m_s: float, *, since_s: float = 0.0) -> None:
    """No touchdown or crash after ``since_s`` hit the ground faster than ``speed_m_s``."""
    __tracebackhide__ = True
    tr = _track(flight)
    hard = [(t, k, v) for t, k, v in tr.contacts if t >= since_s and (k == "crash" or not v <= speed_m_s)]
    if hard:
        t, k, v = hard[0]
        _fail(tr, f"ground contact faster than {speed_m_s:g} m/s: {k} at {t:.3f} s, impact {v:.2f} m/s"
                  + (f" (and {len(hard) - 1} more)" if len(hard) > 1 else ""), t)


def plot_track(track: FlightTrack, path: Any) -> Any:
    """PNG: truth (and estimate) per axis with the timeline's mode changes and faults marked, and the path
    seen from above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(12, 7), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    marks = [(t, k, d) for t, k, d in track.events if k in ("mode", "fault_on", "crash", "touchdown", "disarmed")]
    for j, axis in enumerate("xyz"):
        ax = fig.add_subplot(grid[j, 0])
        ax.plot(track.t_s, track.position_m[:, j], lw=1, label="truth")
        if track.estimate_t_s is not None and track.estimate_m is not None and len(track.estimate_t_s):
            ax.plot(track.estimate_t_s, track.estimate_m[:, j], lw=0.8, ls="--", label="estimate")
        for t, k, d in marks:
            ax.axvline(t, color="C3" if k in ("fault_on", "crash") else "0.7", lw=0.6)
            if j == 0:
                ax.annotate(d or k, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=6,
                            va="top")
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(True, alpha=0.3)
        if j == 0:
            ax.legend(loc="lower right", fontsize=7)
            ax.set_title(track.label)
    ax.set_xlabel("time [s]")
    top = fig.add_subplot(grid[:, 1])
    top.plot(track.position_m[:, 0], track.position_m[:, 1], lw=0.8)
    top.set_aspect("equal", adjustable="datalim")
    top.set_title("seen from above")
    top.set_xlabel("east x [m]")
    top.set_ylabel("north y [m]")
    top.grid(True, alpha=0.3)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _joined_texts(records: list[Received]) -> list[str | None]:
    """STATUSTEXT records -> their texts with PX4's chunks joined (None for a continuation chunk)."""
    out: list[str | None] = []
    open_i, open_id = -1, None
    for r in records:
        m = r.msg
        if m.id and m.id == open_id and m.chunk_seq > 0:
            out[open_i] = (out[open_i] or "") + m.text
            out.append(None)
        else:
            out.append(m.text)
            open_i, open_id = len(out) - 1, (m.id if m.id else None)
    return out


def live_threads() -> set[threading.Thread]:
    """The threads alive now (fixtures compare before and after a test: nothing may be left running)."""
    return {t for t in threading.enumerate() if t.is_alive()}
