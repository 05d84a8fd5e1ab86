"""PX4-like commander (pure core): arming, modes, landed state and the failsafe framework.

Emulates PX4 v1.16's observable behaviour (as observed on PX4 v1.16.0 SITL with SIH, `docs/px4_emulation.md`):

- **Arming** with pre-arm checks (sensors, battery, the mode's requirements: position for position modes, a
  recent offboard signal for OFFBOARD, a GCS link when NAV_DLL_ACT is enabled); refusals are ACKed
  TEMPORARILY_REJECTED with STATUSTEXT "Preflight Fail: …" and "Arming denied: Resolve system health failures
  first"; the force value 21196 skips the checks. "Armed by external command".
- **Disarming** only when landed ("Disarming denied: not landed" otherwise, TEMPORARILY_REJECTED); the force value
  disarms in the air (kill). Auto-disarm: COM_DISARM_LAND after "Landing detected" ("Disarmed by landing"), and
  COM_SPOOLUP_TIME + COM_DISARM_PRFLT after arming without a takeoff ("Disarmed by auto preflight disarming").
- **Modes**: the user's intended mode and the effective (navigation) mode, which a failsafe may override.
  OFFBOARD needs a setpoint within COM_OF_LOSS_T ("Switching to Offboard is currently not available").
  AUTO.TAKEOFF → Hold when the climb is done; mission end → Hold; disarm after AUTO.LAND/RTL → Hold.
- **Failsafes** (PX4's failsafe framework, simplified): each tick the active conditions give an action; the most
  severe wins. Mode fallbacks (offboard loss → COM_OBL_RC_ACT, position loss → Descend) act at once and clear
  when the condition clears; link-loss actions (GCS loss → NAV_DLL_ACT after COM_DL_LOSS_T, manual-control loss
  → NAV_RCL_ACT after COM_RC_LOSS_T, battery → COM_LOW_BAT_ACT, geofence → GF_ACTION) first hold for
  COM_FAIL_ACT_T and clear on a mode change or disarm.
  "Failsafe activated" (CRITICAL) when one engages; HEARTBEAT system_status CRITICAL while active.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import NamedTuple

from sitl.mavlink.vehicle_interface import CommandResult
from uwbproto.mavlink import LandedState, MavResult, MavSeverity, MavState
from uwbproto.px4 import Px4AutoSubMode as Sub
from uwbproto.px4 import Px4MainMode as Main

__all__ = ["Action", "Commander", "CommanderInputs", "Mode", "MODE_NAMES"]

Mode = tuple[int, int]
HOLD: Mode = (int(Main.AUTO), int(Sub.LOITER))
TAKEOFF: Mode = (int(Main.AUTO), int(Sub.TAKEOFF))
MISSION: Mode = (int(Main.AUTO), int(Sub.MISSION))
RTL: Mode = (int(Main.AUTO), int(Sub.RTL))
LAND: Mode = (int(Main.AUTO), int(Sub.LAND))
OFFBOARD: Mode = (int(Main.OFFBOARD), 0)
POSCTL: Mode = (int(Main.POSCTL), 0)
ALTCTL: Mode = (int(Main.ALTCTL), 0)
STABILIZED: Mode = (int(Main.STABILIZED), 0)
MANUAL: Mode = (int(Main.MANUAL), 0)
ACRO: Mode = (int(Main.ACRO), 0)

MODE_NAMES: dict[Mode, str] = {
    MANUAL: "Manual", ALTCTL: "Altitude", POSCTL: "Position", ACRO: "Acro", OFFBOARD: "Offboard",
    STABILIZED: "Stabilized", HOLD: "Hold", TAKEOFF: "Takeoff", MISSION: "Mission", RTL: "Return", LAND: "Land",
}
NEEDS_POSITION = {POSCTL, HOLD, TAKEOFF, MISSION, RTL, OFFBOARD}
FORCE_MAGIC = 21196


class Action(enum.IntEnum):
    """Failsafe actions in PX4's order of severity."""

    NONE = 0
    WARN = 1
    FALLBACK_POSCTL = 2
    FALLBACK_ALTCTL = 3
    FALLBACK_STAB = 4
    HOLD = 5
    RTL = 6
    LAND = 7
    DESCEND = 8
    DISARM = 9
    TERMINATE = 10


ACTION_MODE: dict[Action, Mode] = {
    Action.FALLBACK_POSCTL: POSCTL, Action.FALLBACK_ALTCTL: ALTCTL, Action.FALLBACK_STAB: STABILIZED,
    Action.HOLD: HOLD, Action.RTL: RTL, Action.LAND: LAND, Action.DESCEND: LAND,  # DESCEND shows as AUTO.LAND
}


class CommanderInputs(NamedTuple):
    """What the commander reads each tick."""

    now_us: int
    landed: bool
    position_valid: bool
    altitude_valid: bool
    position_z_m: float
    home_valid: bool
    offboard_signal: bool  # a setpoint within COM_OF_LOSS_T
    gcs_connected: bool
    last_gcs_heartbeat_us: int | None
    sensors_ok: bool
    battery_warning: int  # 0 none, 1 low, 2 critical, 3 emergency
    geofence_breached: bool
    manual_control_present: bool


class Commander:
    """Arming, modes and failsafes. ``params(name)`` reads a PX4 parameter; ``text(sev, s)`` queues a STATUSTEXT."""

    def __init__(self, params: Callable[[str], float], text: Callable[[int, str], None]) -> None:
        self.param = params
        self.text = text
        self.armed = False
        self.armed_us: int | None = None
        self.took_off_since_arming = False
        self.user_mode: Mode = HOLD
        self.nav_mode: Mode = HOLD
        self.failsafe_action = Action.NONE
        self.failsafe_since_us: int | None = None
        self._deferred_until_us: int | None = None
        self._sticky: set[str] = set()  # link-loss style conditions that clear on mode change / disarm
        self.landed_state = LandedState.ON_GROUND
        self._landed_since_us: int | None = None
        self._prev_landed = True
        self._gcs_lost_since_us: int | None = None
        self.terminated = False
        self.prearm_failures: list[str] = []
        self.mode_changed_by_user_us = 0
        self._manual_seen = False

    # ------------------------------------------------------------------------------------------- checks --
    def preflight_failures(self, inp: CommanderInputs, mode: Mode | None = None) -> list[str]:
        mode = mode or self.user_mode
        out = []
        if not inp.sensors_ok:
            out.append("Accel/gyro sensor failure")
        if inp.battery_warning >= 2:
            out.append("Battery unhealthy")
        if mode in NEEDS_POSITION and not inp.position_valid:
            out.append("No valid position estimate")
        if mode == OFFBOARD and not inp.offboard_signal:
            out.append("No offboard signal")
        if mode == LAND:
            out.append("Mode not suitable for arming")
        if int(self.param("NAV_DLL_ACT")) != 0 and not inp.gcs_connected:
            out.append("No connection to the ground control station")
        return out

    def system_status(self, inp: CommanderInputs) -> MavState:
        if self.terminated:
            return MavState.FLIGHT_TERMINATION
        if self.armed:
            return MavState.CRITICAL if self.failsafe_action >= Action.FALLBACK_POSCTL else MavState.ACTIVE
        return MavState.UNINIT if self.preflight_failures(inp) else MavState.STANDBY

    # ---------------------------------------------------------------------------------------- commands --
    def arm(self, force: bool, inp: CommanderInputs, reason: str = "external command") -> CommandResult:
        if self.armed:
            return CommandResult.accepted()
        if not force:
            fails = self.preflight_failures(inp)
            if fails:
                for f in fails:
                    self.text(MavSeverity.CRITICAL, f"Preflight Fail: {f}\t")
                return CommandResult.denied("Arming denied: Resolve system health failures first\t",
                                            result=MavResult.TEMPORARILY_REJECTED)
        self.armed = True
        self.armed_us = inp.now_us
        self.took_off_since_arming = False
        self.text(MavSeverity.INFO, f"Armed by {reason}\t")  # PX4 arm_disarm_reason_str: "mission start", ...
        return CommandResult.accepted()

    def disarm(self, force: bool, inp: CommanderInputs, reason: str = "external command") -> CommandResult:
        if not self.armed:
            return CommandResult.accepted()
        if not force and not inp.landed:
            return CommandResult.denied("Disarming denied: not landed\t", result=MavResult.TEMPORARILY_REJECTED)
        self._do_disarm(reason)
        return CommandResult.accepted()

    def _do_disarm(self, reason: str) -> None:
        self.armed = False
        self.armed_us = None
        self.text(MavSeverity.INFO, f"Disarmed by {reason}\t")
        if self.user_mode in (LAND, RTL) or self.nav_mode in (LAND, RTL):
            self.user_mode = HOLD
        self._clear_failsafe()
        self.landed_state = LandedState.ON_GROUND

    def request_mode(self, mode: Mode, inp: CommanderInputs, *, announce: bool = True) -> CommandResult:
        name = MODE_NAMES.get(mode)
        if name is None:
            return CommandResult.denied(result=MavResult.UNSUPPORTED)
        ok = True
        if mode == OFFBOARD and not inp.offboard_signal:
            ok = False
        if mode in NEEDS_POSITION and mode != OFFBOARD and not inp.position_valid and self.armed:
            ok = False
        if mode == MISSION and not self._mission_available:
            ok = False
        if not ok:
            if announce:
                self.text(MavSeverity.CRITICAL, f"Switching to {name} is currently not available\t")
            return CommandResult(MavResult.TEMPORARILY_REJECTED)
        self.user_mode = mode
        self.mode_changed_by_user_us = inp.now_us
        self._sticky.clear()  # user takeover clears link-loss failsafes (ClearCondition::OnModeChangeOrDisarm)
        if self.failsafe_action in (Action.HOLD, Action.RTL, Action.LAND) and not self._fallback_condition(inp):
            self._clear_failsafe()
        return CommandResult.accepted()

    _mission_available = False

    def set_mission_available(self, available: bool) -> None:
        self._mission_available = available

    def terminate(self) -> None:
        self.terminated = True
        self.armed = False
        self.text(MavSeverity.CRITICAL, "Flight termination active\t")

    # -------------------------------------------------------------------------------------------- tick --
    def _fallback_condition(self, inp: CommanderInputs) -> bool:
        return (self.user_mode == OFFBOARD and not inp.offboard_signal) or (
            self.user_mode in NEEDS_POSITION and not inp.position_valid)

    def _clear_failsafe(self) -> None:
        self.failsafe_action = Action.NONE
        self.failsafe_since_us = None
        self._deferred_until_us = None
        self._sticky.clear()

    def _offboard_loss_action(self) -> Action:
        return {0: Action.FALLBACK_POSCTL, 1: Action.FALLBACK_ALTCTL, 2: Action.FALLBACK_STAB, 3: Action.RTL,
                4: Action.LAND, 5: Action.HOLD, 6: Action.TERMINATE, 7: Action.DISARM}.get(
            int(self.param("COM_OBL_RC_ACT")), Action.FALLBACK_POSCTL)

    @staticmethod
    def _link_loss_action(value: int) -> Action:
        return {1: Action.HOLD, 2: Action.RTL, 3: Action.LAND, 5: Action.TERMINATE, 6: Action.DISARM}.get(
            value, Action.NONE)

    def _conditions(self, inp: CommanderInputs) -> tuple[Action, bool]:
        """(most severe action, whether it may be deferred by COM_FAIL_ACT_T)."""
        P = self.param
        action, deferrable = Action.NONE, False
        now = inp.now_us
        # GCS link loss: COM_DL_LOSS_T after the link counted as lost (the endpoint's 2.5 s heartbeat timeout)
        dll_act = int(P("NAV_DLL_ACT"))
        if not inp.gcs_connected:
            if self._gcs_lost_since_us is None:
                self._gcs_lost_since_us = now
                if self.armed:
                    self.text(MavSeverity.CRITICAL, "Connection to ground station lost\t")
        else:
            if self._gcs_lost_since_us is not None and self.armed:
                self.text(MavSeverity.INFO, "Data link regained\t")
            self._gcs_lost_since_us = None
            self._sticky.discard("gcs")
        gcs_lost = self._gcs_lost_since_us is not None and now - self._gcs_lost_since_us >= P("COM_DL_LOSS_T") * 1e6
        if gcs_lost and dll_act != 0 and self.armed and self.user_mode != LAND:
            self._sticky.add("gcs")
        if "gcs" in self._sticky:
            a = self._link_loss_action(dll_act)
            if a > action:
                action, deferrable = a, True
        # manual-control (RC / joystick) loss: only if manual control was present while armed (PX4 ignores its loss
        # when the vehicle was armed without it) and COM_RC_IN_MODE does not disable manual control
        if self.armed and inp.manual_control_present:
            self._manual_seen = True
        if not self.armed:
            self._manual_seen = False
        rc_mode = int(P("COM_RC_IN_MODE"))
        if self._manual_seen and not inp.manual_control_present and rc_mode != 4 and not inp.landed:
            a = self._link_loss_action(int(P("NAV_RCL_ACT")))
            if a > action:
                action, deferrable = a, True
        # battery
        if inp.battery_warning >= 2 and self.armed and not inp.landed:
            act = int(P("COM_LOW_BAT_ACT"))
            if inp.battery_warning == 2:
                a = {2: Action.LAND, 3: Action.RTL, 1: Action.RTL}.get(act, Action.WARN)
            else:
                a = {2: Action.LAND, 3: Action.LAND, 1: Action.RTL}.get(act, Action.WARN)
            if a > action:
                action, deferrable = a, True
        # geofence
        if inp.geofence_breached and self.armed and not inp.landed:
            a = {2: Action.HOLD, 3: Action.RTL, 4: Action.TERMINATE, 5: Action.LAND}.get(int(P("GF_ACTION")),
                                                                                         Action.WARN)
            if a > action:
                action, deferrable = a, False
        # mode fallbacks: act at once, clear when the condition clears
        if self.armed and not inp.landed:
            if self.user_mode == OFFBOARD and not inp.offboard_signal:
                a = self._offboard_loss_action()
                if a > action:
                    action, deferrable = a, False
            effective = ACTION_MODE.get(action, self.user_mode)
            if effective in NEEDS_POSITION and not inp.position_valid:
                a = Action.DESCEND if effective != POSCTL else (
                    Action.FALLBACK_ALTCTL if inp.altitude_valid else Action.FALLBACK_STAB)
                if a > action:
                    action, deferrable = a, False
        return action, deferrable

    def tick(self, inp: CommanderInputs) -> None:
        """Advance the landed state, auto-disarm and the failsafe framework."""
        P = self.param
        now = inp.now_us
        # landed detector edges
        if self._prev_landed and not inp.landed and self.armed:
            self.text(MavSeverity.INFO, "Takeoff detected\t")
            self.took_off_since_arming = True
        if not self._prev_landed and inp.landed and self.armed:
            self.text(MavSeverity.INFO, "Landing detected\t")
            self._landed_since_us = now
        if not inp.landed:
            self._landed_since_us = None
        self._prev_landed = inp.landed
        # auto-disarm
        if self.armed and inp.landed:
            if self.took_off_since_arming and self._landed_since_us is not None and \
                    now - self._landed_since_us >= P("COM_DISARM_LAND") * 1e6 and P("COM_DISARM_LAND") > 0:
                self._do_disarm("landing")
            elif not self.took_off_since_arming and self.armed_us is not None and P("COM_DISARM_PRFLT") > 0 and \
                    now - self.armed_us >= (P("COM_SPOOLUP_TIME") + P("COM_DISARM_PRFLT")) * 1e6:
                self._do_disarm("auto preflight disarming")
        # failsafe framework
        action, deferrable = self._conditions(inp)
        if action <= Action.WARN:
            if self.failsafe_action > Action.WARN:
                self._clear_failsafe()
            self.nav_mode = self.user_mode
            return
        if self.failsafe_action <= Action.WARN:
            self.failsafe_since_us = now
            self.text(MavSeverity.CRITICAL, "Failsafe activated\t")
            hold_t = P("COM_FAIL_ACT_T")
            self._deferred_until_us = now + round(hold_t * 1e6) if deferrable and hold_t > 0 and \
                action in (Action.RTL, Action.LAND) else None
        self.failsafe_action = action
        if action == Action.DISARM:
            self._do_disarm("failsafe")
            return
        if action == Action.TERMINATE:
            self.terminate()
            return
        if self._deferred_until_us is not None and now < self._deferred_until_us:
            self.nav_mode = HOLD
        else:
            self.nav_mode = ACTION_MODE.get(action, self.user_mode)

    def update_landed_state(self, landed: bool, climbing: bool, landing: bool) -> LandedState:
        """EXTENDED_SYS_STATE landed_state from the detector and the navigator's phase."""
        if landed or not self.armed:
            self.landed_state = LandedState.ON_GROUND
        elif landing:
            self.landed_state = LandedState.LANDING
        elif climbing:
            self.landed_state = LandedState.TAKEOFF
        else:
            self.landed_state = LandedState.IN_AIR
        return self.landed_state

    @property
    def in_failsafe(self) -> bool:
        return self.failsafe_action >= Action.FALLBACK_POSCTL

    def descend_mode(self) -> bool:
        return self.failsafe_action == Action.DESCEND and self.nav_mode == LAND
