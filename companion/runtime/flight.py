"""The flight task: take off, fly the plan in OFFBOARD on the companion's own estimate, land.

Sequence (`FlightDirector.fly`), every step bounded by a timeout on the loop clock:

1. **wait for the estimate** — initialised and healthy (the vehicle navigates on our ODOMETRY, so nothing
   moves before it is);
2. **arm** — ``arm()``, repeated every second while PX4 refuses it (its pre-flight checks need the vision
   position that our ODOMETRY provides);
3. **take off** — NAV_TAKEOFF (PX4 climbs to ``MIS_TAKEOFF_ALT``) and wait for PX4 to report the climb done
   (AUTO.LOITER, in the air);
4. **OFFBOARD** — hold the current estimate as the setpoint (the setpoint task streams it at 50 Hz, so PX4
   sees the offboard signal before the switch, ``COM_OF_LOSS_T``), then DO_SET_MODE OFFBOARD;
5. **the plan** — the legs of `companion.runtime.mission.pattern_legs` (goto with the shortest guaranteed-
   feasible [P1] primitive, then the pattern), each leg starting exactly when the previous one ends (integer
   µs of loop time). The setpoint task samples the active leg: position, velocity and acceleration
   feed-forward, yaw. If PX4 leaves OFFBOARD (its own failsafe, a pilot) the plan is abandoned: the companion
   does not fight the autopilot;
6. **land** — NAV_LAND, wait until PX4 reports on ground and disarmed.

The director is I/O-free except through the companion it is given (link commands, estimate, events).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from companion.link import CommandDenied, CommandTimeout, LandedState, LinkState, NotConnected
from companion.runtime.config import FlightConfig
from companion.runtime.mission import Leg, pattern_legs
from companion.runtime.scheduler import WakeableSleep, loop_now_us

__all__ = ["FlightPhase", "FlightOutcome", "FlightError", "FlightInterrupted", "Setpoint", "FlightDirector",
           "FlightContext"]

log = logging.getLogger("companion.flight")

ESTIMATE_TIMEOUT_S = 30.0
ARM_TIMEOUT_S = 20.0
TAKEOFF_TIMEOUT_S = 30.0
OFFBOARD_HOLD_S = 0.5      # setpoints at the hold point before DO_SET_MODE OFFBOARD
MODE_CONFIRM_S = 3.0
LAND_TIMEOUT_S = 40.0
MODE_GRACE_S = 0.5         # how long PX4 may report another mode before the plan counts as interrupted
POLL_S = 0.05
LINK_LOST_ABORT_S = 10.0   # a step waiting on the vehicle gives up once the link has been lost this long


class FlightPhase(StrEnum):
    IDLE = "idle"
    WAIT_ESTIMATE = "wait_estimate"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    PLAN = "plan"
    LANDING = "landing"
    LANDED = "landed"
    INTERRUPTED = "interrupted"
    FAILED = "failed"


class FlightError(RuntimeError):
    """A step of the flight did not complete (one line: what and why)."""


#: outside OFFBOARD PX4 ignores setpoints: they follow the estimate so that a switch is smooth
_TRACK_ESTIMATE = frozenset({FlightPhase.IDLE, FlightPhase.WAIT_ESTIMATE, FlightPhase.ARMING,
                             FlightPhase.TAKEOFF, FlightPhase.LANDING, FlightPhase.LANDED,
                             FlightPhase.INTERRUPTED, FlightPhase.FAILED})


class FlightInterrupted(FlightError):
    """The vehicle left OFFBOARD during the plan."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the setpoint task sends: world ENU, m, m/s, m/s², yaw ENU rad; the leg it samples (−1: hold)."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    acceleration_m_s2: tuple[float, float, float]
    yaw_rad: float
    leg: int
    segment_id: int
    #: the plan at the send time (position, velocity, acceleration): what the vehicle should be doing now;
    #: the fields above are the plan ``setpoint_lead_s`` later (what PX4 is told), see FlightConfig
    reference: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] = (
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


@dataclass
class FlightOutcome:
    """How the flight went; times in loop µs (``None``: the step was not reached)."""

    phase: FlightPhase
    reason: str = ""
    armed_us: int | None = None
    takeoff_done_us: int | None = None
    offboard_us: int | None = None
    plan_start_us: int | None = None
    plan_end_us: int | None = None
    landed_us: int | None = None
    legs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.phase in (FlightPhase.LANDED, FlightPhase.PLAN)

    def pattern_window_us(self) -> tuple[int, int] | None:
        """(start, end) loop µs of the pattern legs (after the goto/settle), if flown."""
        pat = [leg for leg in self.legs if leg["kind"] == "pattern" and leg.get("flown")]
        if not pat:
            return None
        return pat[0]["start_us"], pat[-1]["start_us"] + pat[-1]["duration_us"]


class FlightContext(Protocol):
    """What the director needs of the runtime (`companion.runtime.app.Companion` provides it)."""

    link: Any
    command_timeout_s: float

    def estimate_position(self) -> Sequence[float] | None: ...

    def estimate_ok(self) -> bool: ...

    def event(self, source: str, severity: int, text: str) -> None: ...

    def on_leg(self, leg: Leg, start_us: int, segment_id: int) -> None: ...

    def failsafe_takes_landing(self) -> bool: ...


class FlightDirector:
    """Flies a `FlightConfig` (module docstring); `setpoint(now_us)` is what the setpoint task sends."""

    def __init__(self, cfg: FlightConfig, ctx: FlightContext) -> None:
        self.cfg = cfg
        self.ctx = ctx
        self.phase = FlightPhase.IDLE
        self.outcome = FlightOutcome(FlightPhase.IDLE)
        self.legs: list[Leg] = []
        self.leg_starts_us: list[int] = []
        self._hold: tuple[float, float, float] | None = None
        self._hold_yaw = cfg.yaw_rad
        self._active = -1
        self._segment_id = 0
        self._land_requested = asyncio.Event()
        self._poll = WakeableSleep()  # the plan watch's sleep until its next poll, cut short by `request_land`
        self._lead_us = round(cfg.setpoint_lead_s * 1e6)

    # ----------------------------------------------------------------------------------- setpoints
    def setpoint(self, now_us: int) -> Setpoint | None:
        """The setpoint at loop time ``now_us``: the plan sampled ``setpoint_lead_s`` ahead (the reference at
        ``now_us`` rides along for the log), or the hold point, or None."""
        if self.legs and self.leg_starts_us and now_us >= self.leg_starts_us[0] \
                and self.phase == FlightPhase.PLAN:
            k, p, v, a = self._sample(now_us)
            if k != self._active:
                self._active = k
                self._segment_id += 1
                self.outcome.legs[k]["flown"] = True
                self.ctx.on_leg(self.legs[k], self.leg_starts_us[k], self._segment_id)
            _, ps, vs, as_ = self._sample(now_us + self._lead_us)
            ref = (_t3(p), _t3(v), _t3(a))
            return Setpoint(_t3(ps), _t3(vs), _t3(as_), self.legs[k].yaw_rad, k, self._segment_id, ref)
        if self.phase in _TRACK_ESTIMATE:
            # PX4 ignores setpoints outside OFFBOARD; keep them at the vehicle so a switch is smooth
            pos = self.ctx.estimate_position()
            if pos is None or not all(math.isfinite(float(c)) for c in pos):
                return None
            self._hold = _t3(pos)
        if self._hold is None:
            return None
        z = (0.0, 0.0, 0.0)
        return Setpoint(self._hold, z, z, self._hold_yaw, -1, self._segment_id, (self._hold, z, z))

    def _sample(self, t_us: int) -> tuple[int, Any, Any, Any]:
        """(leg index, position, velocity, acceleration) of the plan at loop time ``t_us``."""
        k = max(self._active, 0)
        starts = self.leg_starts_us
        while k + 1 < len(self.legs) and t_us >= starts[k + 1]:
            k += 1
        p, v, a = self.legs[k].trajectory.sample((t_us - starts[k]) * 1e-6)
        return k, p, v, a

    @property
    def active_leg_name(self) -> str:
        """The name of the leg being flown ("" outside the plan)."""
        if self.phase == FlightPhase.PLAN and 0 <= self._active < len(self.legs):
            return self.legs[self._active].name
        return ""

    def request_land(self) -> None:
        """Cut the plan short and land (telemetry command ``land``, the failsafe's ground-stream loss): at once,
        not at the plan watch's next poll."""
        self._land_requested.set()
        self._poll.wake()

    # --------------------------------------------------------------------------------------- flight
    async def fly(self) -> FlightOutcome:
        out = self.outcome
        try:
            await self._fly()
        except FlightInterrupted as err:
            self._set(FlightPhase.INTERRUPTED)
            out.reason = str(err)
            self.ctx.event("flight", 4, f"plan abandoned: {err}")
            await self._after_interruption()
        except FlightError as err:
            self._fail(str(err))
        except NotConnected as err:  # any link call the steps above do not wrap
            self._fail(f"vehicle link lost during {self.phase.value}: {err}")
        except Exception as err:  # noqa: BLE001 - every exit of the flight ends in an outcome with a reason
            log.debug("flight task failed", exc_info=True)
            self._fail(f"{type(err).__name__} during {self.phase.value}: {err}")
        out.phase = self.phase
        return out

    def _fail(self, reason: str) -> None:
        """End the flight as FAILED with a one-line ``reason``."""
        reason = " ".join(reason.split()) or "unknown error"
        self._set(FlightPhase.FAILED)
        self.outcome.reason = reason
        self.ctx.event("flight", 3, f"flight failed: {reason}")

    def _set(self, phase: FlightPhase) -> None:
        if phase != self.phase:
            log.info("flight: %s -> %s", self.phase.value, phase.value)
        self.phase = phase

    async def _fly(self) -> None:
        ctx, cfg, out = self.ctx, self.cfg, self.outcome
        link = ctx.link
        t_start = loop_now_us()
        self._set(FlightPhase.WAIT_ESTIMATE)
        await self._until(lambda: ctx.estimate_ok() and link.state == LinkState.CONNECTED, ESTIMATE_TIMEOUT_S,
                          "the estimate did not become healthy")
        ctx.event("flight", 6, "estimate healthy: arming")

        self._set(FlightPhase.ARMING)
        await self._arm()
        out.armed_us = loop_now_us()

        self._set(FlightPhase.TAKEOFF)
        await self._command(link.takeoff(), "takeoff()")
        await self._until(lambda: self._mode() == "AUTO.TAKEOFF" or self._in_air(), MODE_CONFIRM_S,
                          "PX4 did not start the take-off")
        await self._until(lambda: self._mode() == "AUTO.LOITER" and self._in_air(), TAKEOFF_TIMEOUT_S,
                          "PX4 did not finish the take-off")
        out.takeoff_done_us = loop_now_us()
        ctx.event("flight", 6, "take-off complete")

        # hold where we are, let PX4 see the setpoint stream, then switch
        self._set(FlightPhase.OFFBOARD)
        pos = ctx.estimate_position()
        if pos is None:
            raise FlightError("no estimate before OFFBOARD")
        self._hold = _t3(pos)
        await asyncio.sleep(OFFBOARD_HOLD_S)
        await self._command(link.set_mode("OFFBOARD"), "set_mode(OFFBOARD)")
        await self._until(lambda: self._mode() == "OFFBOARD", MODE_CONFIRM_S, "PX4 did not enter OFFBOARD")
        out.offboard_us = loop_now_us()
        ctx.event("flight", 6, "OFFBOARD")

        legs = pattern_legs(cfg, self._hold)
        t0 = loop_now_us()
        if cfg.max_flight_s > 0:
            legs = _fit(legs, (t_start + round(cfg.max_flight_s * 1e6) - t0) * 1e-6 - 8.0)
        self.legs = legs
        starts, t = [], t0
        for leg in legs:
            starts.append(t)
            t += round(leg.duration_s * 1e6)
        out.legs = [{"name": leg.name, "kind": leg.kind.name.lower(), "start_us": s,
                     "duration_us": round(leg.duration_s * 1e6), "lap": leg.lap, "flown": False}
                    for leg, s in zip(legs, starts, strict=True)]
        self.leg_starts_us = starts
        self._active = -1
        self._set(FlightPhase.PLAN)
        out.plan_start_us = t0
        ctx.event("flight", 6, f"plan: {len(legs)} legs, {(t - t0) * 1e-6:.1f} s ({cfg.pattern})")
        await self._watch_offboard_until(t)
        out.plan_end_us = loop_now_us()
        self._hold = _t3(legs[-1].end_m) if legs else self._hold
        ctx.event("flight", 6, "plan complete")

        if cfg.land:
            await self._land()

    async def _watch_offboard_until(self, t_end_us: int) -> None:
        off_since: int | None = None
        lost_since: int | None = None
        while True:
            now = loop_now_us()
            if now >= t_end_us or self._land_requested.is_set():
                return
            # the last reported mode goes stale while the link is down: after LINK_LOST_ABORT_S the plan is over
            if self.ctx.link.state == LinkState.LOST:
                lost_since = now if lost_since is None else lost_since
                if now - lost_since >= LINK_LOST_ABORT_S * 1e6:
                    raise FlightInterrupted(f"vehicle link lost for {LINK_LOST_ABORT_S:g} s during the plan")
            else:
                lost_since = None
            if self._mode() != "OFFBOARD":
                off_since = now if off_since is None else off_since
                if now - off_since >= MODE_GRACE_S * 1e6:
                    raise FlightInterrupted(f"PX4 left OFFBOARD for {self._mode() or 'no heartbeat'}")
            else:
                off_since = None
            await self._poll.until_us(min(t_end_us, now + round(POLL_S * 1e6)))


    async def _land(self) -> None:
        ctx, out = self.ctx, self.outcome
        pos = ctx.estimate_position()
        self._hold = _t3(pos) if pos is not None else self._hold
        self._set(FlightPhase.LANDING)
        if ctx.failsafe_takes_landing():  # after a propeller loss the failsafe lands, not PX4
            ctx.event("flight", 5, "landing handed to the failsafe")
        else:
            await self._command(ctx.link.land(), "land()")
        ctx.event("flight", 6, "landing")
        await self._until(lambda: self._landed_and_disarmed(), LAND_TIMEOUT_S, "PX4 did not land and disarm")
        out.landed_us = loop_now_us()
        self._set(FlightPhase.LANDED)
        ctx.event("flight", 6, "landed and disarmed")

    async def _after_interruption(self) -> None:
        """The autopilot took the vehicle out of OFFBOARD: the plan is over. Land it (NAV_LAND, retried while
        the link is down) unless it is on the ground already, and wait (bounded) until it is down and
        disarmed. The companion does not try to resume the plan."""
        ctx = self.ctx
        try:
            async with asyncio.timeout(LAND_TIMEOUT_S):
                while not self._landed_and_disarmed():
                    if self._mode() != "AUTO.LAND" and ctx.link.state == LinkState.CONNECTED:
                        try:
                            async with asyncio.timeout(ctx.command_timeout_s):
                                await ctx.link.land()
                            ctx.event("flight", 5, "landing after the interruption")
                        except (CommandDenied, CommandTimeout, NotConnected, TimeoutError) as err:
                            log.info("land(): %s; retrying", err or "no answer")
                    await asyncio.sleep(1.0)
            self.outcome.landed_us = loop_now_us()
            ctx.event("flight", 6, "vehicle on the ground after the interruption")
        except TimeoutError:
            ctx.event("flight", 4, f"vehicle not on the ground {LAND_TIMEOUT_S:g} s after the interruption")

    # ------------------------------------------------------------------------------------- helpers
    def _mode(self) -> str:
        st = self.ctx.link.status
        return "" if st is None else st.mode

    def _in_air(self) -> bool:
        st = self.ctx.link.status
        return st is not None and st.armed and st.landed_state == LandedState.IN_AIR

    def _landed_and_disarmed(self) -> bool:
        st = self.ctx.link.status
        return st is not None and not st.armed and st.landed_state in (LandedState.ON_GROUND,
                                                                       LandedState.UNDEFINED)

    async def _until(self, cond: Any, timeout_s: float, what: str) -> None:
        """Wait for ``cond()``; FlightError after ``timeout_s``, or once the vehicle link has been lost for
        LINK_LOST_ABORT_S (nothing the vehicle does can be seen or commanded then)."""
        lost_since: int | None = None
        try:
            async with asyncio.timeout(timeout_s):
                while not cond():
                    if self.ctx.link.state == LinkState.LOST:
                        now = loop_now_us()
                        lost_since = now if lost_since is None else lost_since
                        if now - lost_since >= LINK_LOST_ABORT_S * 1e6:
                            raise FlightError(f"vehicle link lost for {LINK_LOST_ABORT_S:g} s during "
                                              f"{self.phase.value} ({what})")
                    else:
                        lost_since = None
                    await asyncio.sleep(POLL_S)
        except TimeoutError:
            raise FlightError(f"{what} within {timeout_s:g} s{self._link_note()}") from None

    def _link_note(self) -> str:
        """" (vehicle link lost)" while the link is down: the likely reason a step timed out."""
        return " (vehicle link lost)" if self.ctx.link.state == LinkState.LOST else ""

    async def _command(self, coro: Any, call: str) -> None:
        try:
            async with asyncio.timeout(self.ctx.command_timeout_s):
                await coro
        except TimeoutError:
            raise FlightError(f"{call}: no answer within {self.ctx.command_timeout_s:g} s") from None
        except (CommandDenied, CommandTimeout, NotConnected) as err:
            text = str(err)
            raise FlightError((text if text.startswith(call) else f"{call}: {text}") + self._link_note()) from None

    async def _arm(self) -> None:
        link = self.ctx.link
        try:
            async with asyncio.timeout(ARM_TIMEOUT_S):
                while True:
                    try:
                        async with asyncio.timeout(self.ctx.command_timeout_s):
                            await link.arm()
                        return
                    except (CommandDenied, CommandTimeout, TimeoutError) as err:
                        log.info("arm(): %s; retrying", err or "no answer")
                    except NotConnected:
                        raise FlightError("arm(): vehicle link lost while arming") from None
                    await asyncio.sleep(1.0)
        except TimeoutError:
            raise FlightError(f"arm(): refused for {ARM_TIMEOUT_S:g} s{self._link_note()}") from None


def _fit(legs: list[Leg], budget_s: float) -> list[Leg]:
    """Drop whole laps (and shorten a hover) so that the plan fits in ``budget_s``."""
    from companion.trajectory.trajectories import HoldTrajectory

    out: list[Leg] = []
    t, i = 0.0, 0
    while i < len(legs):
        leg = legs[i]
        if leg.lap > 0:
            lap = [lg for lg in legs[i:] if lg.lap == leg.lap]
            d = sum(lg.duration_s for lg in lap)
            if t + d > budget_s:
                break
            out += lap
            t += d
            i += len(lap)
            continue
        if leg.name == "hover" and t + leg.duration_s > budget_s:
            leg = Leg(leg.name, leg.kind, HoldTrajectory(leg.end_m, max(0.0, budget_s - t)), leg.yaw_rad)
        out.append(leg)
        t += leg.duration_s
        i += 1
    n = len(out)
    return [Leg(lg.name, lg.kind, lg.trajectory, lg.yaw_rad, lg.lap, k, n) for k, lg in enumerate(out)]


def _t3(v: Any) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float).reshape(3)
    x, y, z = (float(c) for c in a)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise FlightError(f"non-finite setpoint {a.tolist()}")
    return (x, y, z)
