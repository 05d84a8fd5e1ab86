"""PX4-like navigator (pure core): what the auto modes fly — takeoff, hold, goto, land, return, mission.

Each auto mode turns the estimate into a :class:`~sitl.fc.control.TrajectorySetpoint` per control step and reports
events the commander reacts to (takeoff complete, mission finished, landing phase). Parameters and texts are PX4's
(as observed on PX4 v1.16.0 SITL with SIH):

- **Takeoff** (AUTO.TAKEOFF): after the spool-up (COM_SPOOLUP_TIME) climb at up to MPC_TKO_SPEED, ramped over
  MPC_TKO_RAMP_T, to MIS_TAKEOFF_ALT above home ("Using default takeoff altitude: 2.5 m"); complete within
  NAV_MC_ALT_RAD of it → Hold.
- **Hold** (AUTO.LOITER): hold the position where the mode began (entered while moving: brake onto PX4's braking
  stop point); a reposition (goto) flies a straight line at MPC_XY_CRUISE (or the requested speed) with MPC_ACC_HOR.
- **Land** (AUTO.LAND): descend at MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, blending to MPC_LAND_SPEED at
  MPC_LAND_ALT2 and MPC_LAND_CRWL below MPC_LAND_ALT3 (the floor distance is known, like SIH's distance sensor),
  holding the horizontal position.
- **Return** (AUTO.RTL): if farther than RTL_MIN_DIST from home climb to RTL_RETURN_ALT above home, fly home,
  descend to RTL_DESCEND_ALT, land ("RTL: start return at … m (… m above destination)", "RTL: land at
  destination").
- **Mission** (AUTO.MISSION): NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, NAV_LOITER_TIME,
  NAV_LOITER_UNLIM, NAV_DELAY, DO_CHANGE_SPEED; from the ground it first climbs to the first item's altitude
  ("Climb to 5.0 meters above home") with PX4's take-off climb (`TakeoffClimb`); an item is reached once the
  vehicle is within its acceptance radius (else NAV_ACC_RAD) and NAV_MC_ALT_RAD, then its hold time; "Mission
  finished, loitering" at the end.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from sitl.fc.control import TrajectorySetpoint
from sitl.fc.estimator import NavEstimate
from sitl.fc.motion import LineMotion, TakeoffClimb, WaypointMotion, max_speed_in_turn
from uwbproto import frames
from uwbproto.frames import LocalProjection
from uwbproto.mavlink import MavSeverity

__all__ = ["MissionTarget", "NavEvents", "Navigator"]

Vec3 = tuple[float, float, float]
NAN = math.nan
#: Hold's braking reference is followed until it is this close to the braking stop point (then the point itself)
HOLD_DONE_M = 0.005

NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
DO_CHANGE_SPEED = 178
FIRST_NON_NAV_COMMAND = 112  # MAV_CMD_CONDITION_DELAY: CONDITION_ and DO_ items from here on
RELATIVE_ALT_FRAMES = {3, 6}
AMSL_FRAMES = {0, 5}
LOCAL_NED_FRAMES = {1}


@dataclass(frozen=True, slots=True)
class MissionTarget:
    """A mission item resolved into the local frame (ENU, m)."""

    seq: int
    command: int
    position_m: Vec3
    acceptance_m: float
    hold_s: float
    yaw_rad: float
    speed_m_s: float = NAN
    #: the seq MISSION_ITEM_REACHED reports for this item: PX4 v1.16 reports the last DO_/CONDITION_ item that
    #: follows a navigation item (MAVSDK's DO_CHANGE_SPEED after waypoint 0 -> "reached 1"), else its own seq
    reached_seq: int = -1


@dataclass(slots=True)
class NavEvents:
    takeoff_complete: bool = False
    mission_finished: bool = False
    landing: bool = False  # in a landing descent (LAND or RTL's land phase)
    rtl_landing_started: bool = False
    climbing: bool = False  # mission climb or takeoff climb in progress (landed_state TAKEOFF)


@dataclass
class _RtlPlan:
    phase: str  # "climb" | "return" | "descend" | "land"
    return_alt_m: float
    motion: LineMotion | None = None


@dataclass
class _MissionState:
    targets: list[MissionTarget] = field(default_factory=list)
    index: int = 0
    motion: LineMotion | WaypointMotion | None = None
    arrived_us: int | None = None
    reached_seq: int = -1
    reached_count: int = 0
    climbing_first: bool = False
    climb: TakeoffClimb | None = None  # the climb to the first item's altitude (PX4's take-off climb)
    climb_xy: tuple[float, float] = (0.0, 0.0)
    finished: bool = False
    speed_m_s: float = NAN


class Navigator:
    """The auto modes. ``params(name)`` reads a PX4 parameter; ``text(severity, text)`` queues a STATUSTEXT."""

    def __init__(self, params: Callable[[str], float], text: Callable[[int, str], None],
                 projection: LocalProjection) -> None:
        self.param = params
        self.text = text
        self.projection = projection
        self.home_m: Vec3 = (0.0, 0.0, 0.0)
        self.hold_m: Vec3 | None = None
        self.hold_yaw: float = NAN
        self.motion: LineMotion | None = None
        self.takeoff_alt_up_m: float | None = None  # above home
        self._takeoff_started_us: int | None = None
        self._takeoff_announced = False
        self.takeoff_target_explicit = False
        self._rtl: _RtlPlan | None = None
        self._land_xy: tuple[float, float] | None = None
        self._land_from: WaypointMotion | None = None  # Hold's braking reference still running when LAND began
        self._land_motion: WaypointMotion | None = None
        self.mission = _MissionState()
        self.mission_items: tuple = ()
        self.speed_override_m_s: float = NAN
        #: mission legs follow PX4 v1.16's jerk-limited auto trajectory (`WaypointMotion`); False: `LineMotion`
        self.jerk_limited_legs = True
        #: Hold entered while moving brakes onto PX4's braking stop point (`enter_hold_braking`)
        self.brake_on_hold = True
        #: a mission item counts as reached once the vehicle is within its acceptance radius (PX4); False: also
        #: wait until the reference has arrived (the emulation before)
        self.reach_by_position = True

    # ------------------------------------------------------------------------------------------ requests --
    def set_home(self, home_m: Vec3) -> None:
        self.home_m = home_m

    def request_takeoff(self, alt_up_m: float | None) -> None:
        """Takeoff to ``alt_up_m`` above home (None: MIS_TAKEOFF_ALT)."""
        self.takeoff_target_explicit = alt_up_m is not None
        self.takeoff_alt_up_m = alt_up_m if alt_up_m is not None else self.param("MIS_TAKEOFF_ALT")
        self._takeoff_started_us = None
        self._takeoff_announced = False
        self.motion = None

    def request_reposition(self, est: NavEstimate, target_m: Vec3, yaw_rad: float, speed_m_s: float | None,
                           now_us: int) -> None:
        start = self.hold_m if self.hold_m is not None else est.position_m
        tgt = tuple(t if math.isfinite(t) else s for t, s in zip(target_m, start, strict=True))
        speed = speed_m_s if speed_m_s and speed_m_s > 0 else self.param("MPC_XY_CRUISE")
        self.motion = LineMotion(start, tgt, speed, self.param("MPC_ACC_HOR"), now_us)  # type: ignore[arg-type]
        self.hold_m = tgt  # type: ignore[assignment]
        if math.isfinite(yaw_rad):
            self.hold_yaw = yaw_rad

    def set_mission(self, items: tuple) -> None:
        self.mission_items = items
        self.mission = _MissionState()

    # ------------------------------------------------------------------------------------------- entries --
    def enter_hold(self, est: NavEstimate) -> None:
        self.hold_m = est.position_m
        self.hold_yaw = est.yaw_rad
        self.motion = None

    def enter_hold_braking(self, est: NavEstimate, now_us: int) -> None:
        """Hold (AUTO.LOITER) entered in the air: PX4 v1.16 loiters at the braking stop point
        (``Navigator::calculate_breaking_stop``: v (v / (2 MPC_ACC_HOR) + 0.6 MPC_JERK_AUTO / MPC_JERK_AUTO) ahead
        along the course) and brakes onto it with the auto trajectory, so a vehicle flying at 1 m/s stops about
        0.77 m further on within about 1 s; with ``brake_on_hold`` False it holds where it is."""
        self.enter_hold(est)
        vx, vy = est.velocity_m_s[0], est.velocity_m_s[1]
        v = math.hypot(vx, vy)
        if not self.brake_on_hold or v < 0.2:
            return
        P = self.param
        acc, jerk = P("MPC_ACC_HOR"), P("MPC_JERK_AUTO")
        d = v * (v / (2.0 * acc) + 0.6)  # 0.6 jerk / jerk: PX4's accel_delay_max = 0.6 MPC_JERK_AUTO
        p = est.position_m
        stop = (p[0] + d * vx / v, p[1] + d * vy / v, p[2])
        self.hold_m = stop
        # followed to its end (PX4's smoothed reference converges onto the point; no step onto it 0.1 m early)
        self.motion = WaypointMotion(p, stop, max(P("MPC_XY_CRUISE"), v), acc, jerk, now_us, v0_m_s=v,
                                     done_m=HOLD_DONE_M)

    def enter_land(self, est: NavEstimate) -> None:
        """LAND at the current position (PX4: navigator's land item at the vehicle's position). If Hold's braking
        reference is still running, the horizontal reference continues from its state onto the landing point
        (`land_step`), as PX4's FlightTaskAuto keeps its smoothed trajectory when the target changes to the land
        item (Loiter and Land are the same flight task); else the landing point is held at once."""
        self._land_xy = (est.position_m[0], est.position_m[1])
        self._land_from = self.motion if isinstance(self.motion, WaypointMotion) else None
        self._land_motion = None
        self.hold_yaw = est.yaw_rad

    def enter_rtl(self, est: NavEstimate) -> None:
        home = self.home_m
        dist = math.hypot(est.position_m[0] - home[0], est.position_m[1] - home[1])
        up = est.position_m[2] - home[2]
        ret_alt = max(up, self.param("RTL_RETURN_ALT")) if dist > self.param("RTL_MIN_DIST") else up
        self._rtl = _RtlPlan("climb", ret_alt)
        alt_amsl = self.projection.alt0_m + home[2] + ret_alt
        self.text(MavSeverity.INFO, f"RTL: start return at {alt_amsl:.0f} m ({ret_alt:.0f} m above destination)\t")
        self.hold_yaw = est.yaw_rad

    def start_mission(self, est: NavEstimate, landed: bool, now_us: int) -> bool:
        targets = self._resolve_mission()
        if not targets:
            return False
        m = _MissionState(targets=targets, reached_seq=self.mission.reached_seq,
                          reached_count=self.mission.reached_count)
        self.text(MavSeverity.INFO, "Executing Mission\t")
        first = targets[0]
        if landed and first.command != NAV_TAKEOFF:
            m.climbing_first = True
            up = first.position_m[2] - self.home_m[2]
            self.text(MavSeverity.INFO, f"Climb to {up:.1f} meters above home\t")
        self.mission = m
        self.hold_yaw = est.yaw_rad
        return True

    # ------------------------------------------------------------------------------------------- helpers --
    def _resolve_mission(self) -> list[MissionTarget]:
        out: list[MissionTarget] = []
        home_alt_amsl = self.projection.alt0_m + self.home_m[2]
        last = self.home_m
        speed = NAN
        for it in self.mission_items:
            cmd = int(it.command)
            if cmd >= FIRST_NON_NAV_COMMAND and out:  # a DO_/CONDITION_ item: reached with the item before it
                out[-1] = replace(out[-1], reached_seq=int(it.seq))
            if cmd == DO_CHANGE_SPEED:
                speed = float(it.param2) if math.isfinite(it.param2) and it.param2 > 0 else NAN
                continue
            if cmd not in (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
                           NAV_TAKEOFF, NAV_DELAY):
                continue  # unsupported DO_* items are skipped, as PX4 skips what it cannot execute
            frame = int(it.frame)
            if cmd in (NAV_RETURN_TO_LAUNCH, NAV_DELAY):
                pos = last
            elif frame in RELATIVE_ALT_FRAMES | AMSL_FRAMES:
                lat, lon = it.x * 1e-7, it.y * 1e-7
                alt = float(it.z) + (home_alt_amsl if frame in RELATIVE_ALT_FRAMES else 0.0)
                if it.x == 0 and it.y == 0:  # no position: keep the last one (e.g. takeoff without lat/lon)
                    pos = (last[0], last[1], alt - self.projection.alt0_m)
                else:
                    pos = self.projection.enu_from_global(lat, lon, alt)
            elif frame in LOCAL_NED_FRAMES:
                pos = frames.ned_to_enu((it.x, it.y, it.z))   # the MAVLink boundary's one conversion
            else:
                continue
            accept = float(it.param2) if cmd == NAV_WAYPOINT and math.isfinite(it.param2) and it.param2 > 0 \
                else self.param("NAV_ACC_RAD")
            hold = float(it.param1) if cmd in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_DELAY) and \
                math.isfinite(it.param1) else 0.0
            yaw_ned_deg = float(it.param4) if cmd == NAV_WAYPOINT else NAN    # MAV_CMD_NAV_WAYPOINT param4
            yaw = frames.yaw_ned_to_enu(math.radians(yaw_ned_deg)) if math.isfinite(yaw_ned_deg) else NAN
            out.append(MissionTarget(int(it.seq), cmd, pos, accept, hold, yaw, speed))
            last = pos
        return out

    def takeoff_climb(self, target_z_m: float, now_us: int) -> TakeoffClimb:
        """PX4's take-off climb from the ground to ``target_z_m`` (`TakeoffClimb`) with this vehicle's parameters."""
        P = self.param
        return TakeoffClimb(target_z_m, now_us, spoolup_s=P("COM_SPOOLUP_TIME"), speed_m_s=P("MPC_TKO_SPEED"),
                            ramp_s=P("MPC_TKO_RAMP_T"), jerk_m_s3=P("MPC_JERK_AUTO"),
                            z_vel_p_acc=P("MPC_Z_VEL_P_ACC"))

    def _line_to(self, start: Vec3, end: Vec3, now_us: int, speed: float | None = None) -> LineMotion:
        horiz = math.hypot(end[0] - start[0], end[1] - start[1])
        vert = end[2] - start[2]
        v_h = speed if speed and math.isfinite(speed) and speed > 0 else self.param("MPC_XY_CRUISE")
        v_z = self.param("MPC_Z_V_AUTO_UP") if vert > 0 else self.param("MPC_Z_V_AUTO_DN")
        length = math.hypot(horiz, vert)
        if length < 1e-6:
            return LineMotion(start, end, 1.0, 1.0, now_us)
        # the speed along the line that respects both the horizontal and the vertical limit
        v = min(v_h * length / horiz if horiz > 1e-6 else math.inf, v_z * length / abs(vert) if abs(vert) > 1e-6
                else math.inf)
        acc = self.param("MPC_ACC_HOR") if horiz >= abs(vert) else self.param("MPC_ACC_UP_MAX")
        return LineMotion(start, end, v, acc, now_us)

    def _leg_to(self, start: Vec3, tgt: MissionTarget, nxt: MissionTarget | None, now_us: int,
                speed: float | None) -> LineMotion | WaypointMotion:
        """A mission leg. Mostly horizontal legs follow PX4 v1.16's auto trajectory (`WaypointMotion`: jerk
        MPC_JERK_AUTO, acceleration MPC_ACC_HOR, the speed limit from the distance to the waypoint and the speed
        through it, time stretch at MPC_XY_ERR_MAX); with ``jerk_limited_legs`` False the acceleration-limited line of
        `LineMotion` (the emulation before), as mostly vertical legs always are."""
        P = self.param
        end = tgt.position_m
        horiz = math.hypot(end[0] - start[0], end[1] - start[1])
        if horiz < abs(end[2] - start[2]) or not self.jerk_limited_legs:
            return self._line_to(start, end, now_us, speed)
        line = self._line_to(start, end, now_us, speed)  # the speed along the line within both limits
        exit_m_s = 0.0
        if nxt is not None and tgt.hold_s <= 0.0 and nxt.command == NAV_WAYPOINT and \
                abs(nxt.position_m[2] - end[2]) < P("NAV_MC_ALT_RAD"):
            a = (end[0] - start[0], end[1] - start[1])
            b = (nxt.position_m[0] - end[0], nxt.position_m[1] - end[1])
            nb = math.hypot(*b)
            if nb > tgt.acceptance_m:
                turn = math.acos(max(-1.0, min(1.0, (a[0] * b[0] + a[1] * b[1]) / (horiz * nb))))
                exit_m_s = max_speed_in_turn(turn, P("MPC_XY_TRAJ_P") * P("MPC_ACC_HOR"), tgt.acceptance_m)
        return WaypointMotion(start, end, line.speed_m_s, P("MPC_ACC_HOR"), P("MPC_JERK_AUTO"), now_us,
                              exit_m_s=exit_m_s, err_max_m=P("MPC_XY_ERR_MAX"))

    def _land_speed(self, height_m: float) -> float:
        P = self.param
        alt1, alt2, alt3 = P("MPC_LAND_ALT1"), P("MPC_LAND_ALT2"), P("MPC_LAND_ALT3")
        fast, slow, crawl = P("MPC_Z_V_AUTO_DN"), P("MPC_LAND_SPEED"), P("MPC_LAND_CRWL")
        if height_m > alt1:
            return fast
        if height_m > alt2:
            return slow + (fast - slow) * (height_m - alt2) / max(alt1 - alt2, 1e-3)
        if height_m > alt3:
            return slow
        return crawl

    # ---------------------------------------------------------------------------------------------- step --
    def takeoff_step(self, est: NavEstimate, armed: bool, now_us: int, ev: NavEvents) -> TrajectorySetpoint | None:
        P = self.param
        if not armed:
            return None
        if self._takeoff_started_us is None:
            self._takeoff_started_us = now_us
            if not self.takeoff_target_explicit and not self._takeoff_announced:
                self.text(MavSeverity.INFO, f"Using default takeoff altitude: {self.takeoff_alt_up_m:.1f} m\t")
            self._takeoff_announced = True
            self.hold_m = est.position_m
            self.hold_yaw = est.yaw_rad
        assert self.hold_m is not None
        t = (now_us - self._takeoff_started_us) * 1e-6
        spool = P("COM_SPOOLUP_TIME")
        x0, y0 = self.hold_m[0], self.hold_m[1]
        target_z = self.home_m[2] + (self.takeoff_alt_up_m or P("MIS_TAKEOFF_ALT"))
        ev.climbing = True
        if t < spool:
            return None  # spool-up: motors idle
        if self.motion is None:
            start = (x0, y0, est.position_m[2])
            speed = P("MPC_TKO_SPEED")
            acc = speed / max(P("MPC_TKO_RAMP_T"), 0.1)
            self.motion = LineMotion(start, (x0, y0, target_z), speed, acc, now_us)
        pos, vel, acc = self.motion.at(now_us)
        if est.position_m[2] >= target_z - P("NAV_MC_ALT_RAD") and self.motion.done(now_us - 500_000):
            ev.takeoff_complete = True
            self.hold_m = (x0, y0, target_z)
            self.motion = None
        return TrajectorySetpoint(pos, vel, acc, self.hold_yaw)

    def hold_step(self, est: NavEstimate, now_us: int) -> TrajectorySetpoint:
        if self.hold_m is None:
            self.enter_hold(est)
        assert self.hold_m is not None
        if self.motion is not None:
            pos, vel, acc = self.motion.at(now_us)
            if self.motion.done(now_us):
                self.motion = None
            return TrajectorySetpoint(pos, vel, acc, self.hold_yaw)
        return TrajectorySetpoint(self.hold_m, (0.0, 0.0, 0.0), (NAN, NAN, NAN), self.hold_yaw)

    def _land_reference(self, now_us: int, vz: float) -> TrajectorySetpoint | None:
        """The horizontal reference continued from Hold's braking onto the landing point (None once it is there)."""
        assert self._land_xy is not None
        if self._land_from is not None:
            pos, vel, acc = self._land_from.at(now_us)
            self._land_from, self.motion = None, None
            dx, dy = self._land_xy[0] - pos[0], self._land_xy[1] - pos[1]
            d = math.hypot(dx, dy)
            if d > 1e-3:
                ux, uy = dx / d, dy / d
                v0, a0 = vel[0] * ux + vel[1] * uy, acc[0] * ux + acc[1] * uy
                P = self.param
                self._land_motion = WaypointMotion(
                    pos, (self._land_xy[0], self._land_xy[1], pos[2]), max(P("MPC_XY_CRUISE"), abs(v0)),
                    P("MPC_ACC_HOR"), P("MPC_JERK_AUTO"), now_us, v0_m_s=v0, a0_m_s2=a0, done_m=HOLD_DONE_M,
                    reversible=True)
        if self._land_motion is None:
            return None
        pos, vel, acc = self._land_motion.at(now_us)
        if self._land_motion.done(now_us):
            self._land_motion = None
        return TrajectorySetpoint((pos[0], pos[1], NAN), (vel[0], vel[1], vz), (acc[0], acc[1], NAN), self.hold_yaw)

    def land_step(self, est: NavEstimate, ev: NavEvents, now_us: int | None = None) -> TrajectorySetpoint:
        if self._land_xy is None:
            self.enter_land(est)
        assert self._land_xy is not None
        ev.landing = True
        height = max(est.position_m[2], 0.0)
        vz = -self._land_speed(height)
        if now_us is not None:
            sp = self._land_reference(now_us, vz)
            if sp is not None:
                return sp
        return TrajectorySetpoint((self._land_xy[0], self._land_xy[1], NAN), (0.0, 0.0, vz), (NAN, NAN, NAN),
                                  self.hold_yaw)

    def rtl_step(self, est: NavEstimate, now_us: int, ev: NavEvents) -> TrajectorySetpoint:
        if self._rtl is None:
            self.enter_rtl(est)
        plan = self._rtl
        assert plan is not None
        home = self.home_m
        alt_z = home[2] + plan.return_alt_m
        if plan.phase == "climb":
            if plan.motion is None:
                plan.motion = self._line_to(est.position_m, (est.position_m[0], est.position_m[1], alt_z), now_us)
            if plan.motion.done(now_us) or est.position_m[2] >= alt_z - self.param("NAV_MC_ALT_RAD"):
                plan.phase, plan.motion = "return", None
        if plan.phase == "return":
            if plan.motion is None:
                start = (est.position_m[0], est.position_m[1], max(est.position_m[2], alt_z))
                plan.motion = self._line_to(start, (home[0], home[1], alt_z), now_us)
            dist = math.hypot(est.position_m[0] - home[0], est.position_m[1] - home[1])
            if plan.motion.done(now_us) and dist < self.param("NAV_ACC_RAD"):
                plan.phase, plan.motion = "descend", None
        if plan.phase == "descend":
            descend_to = home[2] + min(plan.return_alt_m, self.param("RTL_DESCEND_ALT"))
            if est.position_m[2] <= descend_to + self.param("NAV_MC_ALT_RAD"):
                plan.phase = "land"
                self._land_xy = (home[0], home[1])
                self.text(MavSeverity.INFO, "RTL: land at destination\t")
                ev.rtl_landing_started = True
            else:
                if plan.motion is None:
                    plan.motion = self._line_to(est.position_m, (home[0], home[1], descend_to), now_us)
        if plan.phase == "land":
            return self.land_step(est, ev)
        assert plan.motion is not None
        pos, vel, acc = plan.motion.at(now_us)
        return TrajectorySetpoint(pos, vel, acc, self.hold_yaw)

    def mission_step(self, est: NavEstimate, now_us: int, ev: NavEvents) -> TrajectorySetpoint:
        m = self.mission
        P = self.param
        if not m.targets or m.finished:
            return self.hold_step(est, now_us)
        tgt = m.targets[m.index]
        if m.climbing_first:
            ev.climbing = True
            climb_z = tgt.position_m[2]
            if m.climb is None:
                m.climb_xy = (est.position_m[0], est.position_m[1])
                m.climb = self.takeoff_climb(climb_z, now_us)
            if est.position_m[2] >= climb_z - P("NAV_MC_ALT_RAD"):
                m.climbing_first = False
                m.climb = None
            else:
                out = m.climb.at(now_us, est.position_m[2])
                if out is None:  # spool-up: PX4 sends no thrust (a large downward acceleration)
                    return TrajectorySetpoint((NAN, NAN, NAN), (NAN, NAN, NAN), (0.0, 0.0, -100.0), self.hold_yaw)
                vz, az = out
                return TrajectorySetpoint((m.climb_xy[0], m.climb_xy[1], NAN), (0.0, 0.0, vz), (NAN, NAN, az),
                                          self.hold_yaw)
        if tgt.command == NAV_RETURN_TO_LAUNCH:
            return self.rtl_step(est, now_us, ev)
        if tgt.command == NAV_LAND:
            if m.motion is None:
                above = (tgt.position_m[0], tgt.position_m[1], est.position_m[2])
                m.motion = self._line_to(est.position_m, above, now_us, m.speed_m_s)
            if not m.motion.done(now_us):
                pos, vel, acc = m.motion.at(now_us)
                return TrajectorySetpoint(pos, vel, acc, self.hold_yaw)
            self._land_xy = (tgt.position_m[0], tgt.position_m[1])
            return self.land_step(est, ev)
        if m.motion is None:
            speed = tgt.speed_m_s if math.isfinite(tgt.speed_m_s) else m.speed_m_s
            start = m.targets[m.index - 1].position_m if m.index > 0 else est.position_m
            if math.dist(start, est.position_m) > 2 * tgt.acceptance_m:
                start = est.position_m
            m.motion = self._leg_to(start, tgt, m.targets[m.index + 1] if m.index + 1 < len(m.targets) else None,
                                    now_us, speed)
            if math.isfinite(tgt.yaw_rad):
                self.hold_yaw = tgt.yaw_rad
        pos, vel, acc = m.motion.at(now_us, est.position_m) if isinstance(m.motion, WaypointMotion) \
            else m.motion.at(now_us)
        horiz = math.hypot(est.position_m[0] - tgt.position_m[0], est.position_m[1] - tgt.position_m[1])
        vert = abs(est.position_m[2] - tgt.position_m[2])
        if tgt.command == NAV_TAKEOFF:
            ev.climbing = True
        # PX4 (MissionBlock::is_mission_item_reached): the vehicle within the item's acceptance radius and
        # NAV_MC_ALT_RAD, then its hold time; the reference need not have crept onto the point
        reached = horiz <= tgt.acceptance_m and vert <= P("NAV_MC_ALT_RAD")
        if reached and (self.reach_by_position or m.motion.done(now_us)):
            if m.arrived_us is None:
                m.arrived_us = now_us
            if tgt.command == NAV_LOITER_UNLIM:
                return TrajectorySetpoint(tgt.position_m, (0.0, 0.0, 0.0), (NAN, NAN, NAN), self.hold_yaw)
            if (now_us - m.arrived_us) * 1e-6 >= tgt.hold_s:
                m.reached_seq = tgt.reached_seq if tgt.reached_seq >= 0 else tgt.seq
                m.reached_count += 1
                m.arrived_us = None
                m.motion = None
                if m.index + 1 < len(m.targets):
                    m.index += 1
                else:
                    m.finished = True
                    ev.mission_finished = True
                    self.hold_m = tgt.position_m
                    self.text(MavSeverity.INFO, "Mission finished, loitering\t")
        return TrajectorySetpoint(pos, vel, acc, self.hold_yaw)

    def mission_current_seq(self) -> int:
        m = self.mission
        if m.targets and not m.finished:
            return m.targets[m.index].seq
        return m.targets[-1].seq if m.targets else 0

    def set_mission_current(self, seq: int) -> bool:
        m = self.mission
        if not m.targets:
            m.targets = self._resolve_mission()
        for k, t in enumerate(m.targets):
            if t.seq >= seq:
                m.index, m.motion, m.finished, m.arrived_us = k, None, False, None
                return True
        return False

    def reset_rtl(self) -> None:
        self._rtl = None

    def reset_land(self) -> None:
        self._land_xy = None
        self._land_from = self._land_motion = None
