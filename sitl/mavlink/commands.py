"""COMMAND_LONG / COMMAND_INT dispatch of the autopilot component (sans-I/O).

Rules (PX4 ``src/modules/mavlink/mavlink_receiver.cpp`` and commander, as observed on PX4 v1.16.0 SITL with SIH):

- accepted if ``target_system`` is 0 or ours and ``target_component`` is 0 or ours; others are ignored;
- every accepted command is answered with COMMAND_ACK (same ``command``, ``target_*`` = the requester) on the
  link it came from, in the same call; a STATUSTEXT of the handler goes out first (PX4 order);
- ``DO_SET_MODE`` is ACKed twice: ACCEPTED at once (PX4's MAVLink receiver), then the commander's verdict
  ``DO_SET_MODE_SECOND_ACK_DELAY_US`` later (``on_tick``);
- ``INJECT_FAILURE`` is ACKed to 0/0, as the capture shows;
- MAVSDK retries with an unchanged ``confirmation``: an identical command from the same source within the retry
  window (``MAVSDK_COMMAND_TIMEOUT_S * (RETRIES + 1)``) is answered by replaying the first result; the handler
  runs once. A refusal (TEMPORARILY_REJECTED, DENIED, FAILED, UNSUPPORTED) is not replayed: the command is
  evaluated again, as PX4 evaluates every COMMAND_LONG (an ARM refused while the pre-arm checks fail is accepted
  by the first retry after they pass);
- NaN parameters mean "default" and reach the flight stack as ``None``;
- unknown commands are ``UNSUPPORTED``; ``IN_PROGRESS`` results can be finished later with :meth:`finish`;
- REQUEST_MESSAGE (512), legacy REQUEST_AUTOPILOT_CAPABILITIES (520), REQUEST_PROTOCOL_VERSION (519),
  SET_MESSAGE_INTERVAL (511) and GET_MESSAGE_INTERVAL (510) are served here through a :class:`MessageProvider`
  (the stream scheduler); the flight-stack commands go to :class:`VehicleCommands`.

Yaw arguments arrive in radians about NED (as MAVSDK sends them and PX4 reads them) and are handed on as ENU yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from sitl.mavlink.outbox import ALL_LINKS, Out
from sitl.mavlink.protocol import constants as C
from sitl.mavlink.vehicle_interface import CommandRequest, CommandResult, GeoPoint, VehicleCommands
from uwbproto import frames
from uwbproto import mavlink as M
from uwbproto.dialect import uwb as dialect
from uwbproto.mavlink import MavResult, MavSeverity

_REFUSALS = frozenset({int(MavResult.TEMPORARILY_REJECTED), int(MavResult.DENIED), int(MavResult.FAILED),
                       int(MavResult.UNSUPPORTED)})
RETRY_WINDOW_US = int(M.COMMAND_TIMEOUT_US / 1e6 * (M.COMMAND_RETRIES + 1) * 1e6)

# MAV_FRAME values of global COMMAND_INT frames and whether z is relative to home
_GLOBAL_FRAMES = {0: False, 3: True, 5: False, 6: True, 10: False, 11: False}


class MessageProvider(Protocol):
    """What the command service needs from the stream scheduler."""

    def request_message(self, msgid: int, link: str, params: tuple[float, ...], now_us: int) -> list[Out] | None:
        """Build the requested message(s) for ``link``; None if this message cannot be produced."""
        ...

    def set_message_interval(self, link: str, msgid: int, interval_us: float, now_us: int) -> MavResult: ...

    def get_message_interval(self, link: str, msgid: int) -> int:
        """Current interval in µs (-1 disabled, 0 not available)."""
        ...


def _opt(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(slots=True)
class _Answered:
    key: tuple
    until_us: int
    outs: list[Out]


@dataclass(slots=True)
class _Pending:
    due_us: int
    out: list[Out]


class CommandService:
    """Command microservice: ``on_message(rec, link, now_us) -> list[Out]``, ``on_tick(now_us) -> list[Out]``."""

    HANDLED = frozenset({"COMMAND_LONG", "COMMAND_INT"})

    def __init__(self, vehicle: VehicleCommands, messages: MessageProvider, system_id: int,
                 component_id: int = M.AUTOPILOT_COMPONENT_ID, *,
                 second_ack_delay_us: int = C.DO_SET_MODE_SECOND_ACK_DELAY_US) -> None:
        self.vehicle = vehicle
        self.messages = messages
        self.system_id = system_id
        self.component_id = component_id
        self.second_ack_delay_us = second_ack_delay_us
        self._answered: list[_Answered] = []
        self._deferred: list[Out] = []
        self._pending: list[_Pending] = []
        self._in_progress: dict[int, tuple[str, int, int]] = {}  # command -> (link, sysid, compid)
        self.handler_calls = 0

    # --------------------------------------------------------------------------------------------------
    def _ack(self, link: str, command: int, result: CommandResult | MavResult, sysid: int, compid: int) -> Out:
        if isinstance(result, MavResult):
            result = CommandResult(result)
        msg = dialect.MAVLink_command_ack_message(command, int(result.result), int(result.progress) & 0xFF,
                                                  int(result.result_param2), sysid, compid)
        return Out(link, msg=msg)

    def _text(self, severity: MavSeverity, text: str) -> list[Out]:
        """STATUSTEXT of a handler's verdict; a text longer than 50 bytes goes out in chunks sharing an id, as PX4
        sends "Arming denied: Resolve system health failures first\\t" (52 bytes)."""
        chunked = getattr(self.messages, "statustext_outs", None)
        if chunked is not None:
            return chunked(int(severity), text)
        return [Out(ALL_LINKS, msg=dialect.MAVLink_statustext_message(int(severity), text.encode()[:50]))]

    @property
    def busy(self) -> bool:
        """Whether :meth:`on_tick` has anything to do (delayed ACKs, or answered commands to forget)."""
        return bool(self._pending or self._answered)

    def on_tick(self, now_us: int) -> list[Out]:
        out: list[Out] = []
        keep: list[_Pending] = []
        for p in self._pending:
            if p.due_us <= now_us:
                out.extend(p.out)
            else:
                keep.append(p)
        self._pending = keep
        self._answered = [a for a in self._answered if a.until_us > now_us]
        return out

    def finish(self, command: int, result: CommandResult) -> list[Out]:
        """Send the final ACK of a command that was answered IN_PROGRESS."""
        who = self._in_progress.pop(command, None)
        if who is None:
            return []
        link, sysid, compid = who
        out = self._text(*result.statustext) if result.statustext else []
        return out + [self._ack(link, command, result, sysid, compid)]

    # --------------------------------------------------------------------------------------------------
    def on_message(self, rec: Any, link: str, now_us: int) -> list[Out]:
        msg = rec.msg
        kind = msg.get_type()
        if kind not in self.HANDLED:
            return []
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return []
        sysid, compid = rec.sysid, rec.compid
        is_int = kind == "COMMAND_INT"
        cmd = int(msg.command)
        if is_int:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            request = CommandRequest(cmd, params, sysid, compid, link, True, int(msg.frame), int(msg.x),
                                     int(msg.y), 0)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            request = CommandRequest(cmd, params, sysid, compid, link, False, 0, 0, 0, int(msg.confirmation))

        builtin = self._builtin(request, link, sysid, compid, now_us)
        if builtin is not None:
            return builtin

        key = (link, sysid, compid, kind, cmd, tuple(_key_float(p) for p in params), request.frame)
        for a in self._answered:
            if a.key == key and a.until_us > now_us:
                return [o for o in a.outs if o.msg is not None and o.msg.get_type() == "COMMAND_ACK"]

        self._deferred = []
        out = self._dispatch(request, link, sysid, compid, now_us)
        answer = out + self._deferred
        # a retry replays every ACK of the first answer, including DO_SET_MODE's deferred verdict; a refusal is
        # not replayed: it changed nothing, and PX4 evaluates every COMMAND_LONG afresh, so an ARM sent again
        # 100 ms after "Arming denied" is accepted as soon as the pre-arm checks pass (and refused with the text
        # again while they fail)
        verdict = [o.msg.result for o in answer if o.msg is not None and o.msg.get_type() == "COMMAND_ACK"]
        if not (verdict and verdict[-1] in _REFUSALS):
            self._answered.append(_Answered(key, now_us + RETRY_WINDOW_US, answer))
        return out

    # --------------------------------------------------------------------------------------------------
    def _builtin(self, r: CommandRequest, link: str, sysid: int, compid: int, now_us: int) -> list[Out] | None:
        p = r.params
        if r.command in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                         M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            if r.command == M.MAV_CMD_REQUEST_MESSAGE:
                msgid = int(p[0]) if math.isfinite(p[0]) else -1
            elif r.command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                msgid = M.MSG_ID_AUTOPILOT_VERSION
            else:
                msgid = 300  # PROTOCOL_VERSION (not in the pinned common.xml: answered DENIED)
            msgs = self.messages.request_message(msgid, link, tuple(p[1:]), now_us) if msgid >= 0 else None
            if msgs is None:
                return [self._ack(link, r.command, MavResult.DENIED, sysid, compid)]
            return [self._ack(link, r.command, MavResult.ACCEPTED, sysid, compid)] + msgs
        if r.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return [self._ack(link, r.command, MavResult.DENIED, sysid, compid)]
            result = self.messages.set_message_interval(link, int(p[0]), p[1], now_us)
            return [self._ack(link, r.command, result, sysid, compid)]
        if r.command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]):
                return [self._ack(link, r.command, MavResult.DENIED, sysid, compid)]
            interval = self.messages.get_message_interval(link, int(p[0]))
            reply = Out(link, msg=dialect.MAVLink_message_interval_message(int(p[0]), int(interval)))
            return [self._ack(link, r.command, MavResult.ACCEPTED, sysid, compid), reply]
        return None

    def _dispatch(self, r: CommandRequest, link: str, sysid: int, compid: int, now_us: int) -> list[Out]:
        self.handler_calls += 1
        v = self.vehicle
        p = r.params
        cmd = r.command
        ack_sys, ack_comp = sysid, compid
        result: CommandResult | None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = math.isfinite(p[1]) and int(round(p[1])) == M.ARM_FORCE_MAGIC
            result = v.arm(force, now_us) if (math.isfinite(p[0]) and p[0] > 0.5) else v.disarm(force, now_us)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            base = int(p[0]) if math.isfinite(p[0]) else 0
            main = int(p[1]) if math.isfinite(p[1]) else 0
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            verdict = v.set_mode(base, main, sub, now_us)
            first = self._ack(link, cmd, MavResult.ACCEPTED, sysid, compid)
            second = (self._text(*verdict.statustext) if verdict.statustext else []) + [
                self._ack(link, cmd, verdict, sysid, compid)]
            if self.second_ack_delay_us > 0:
                self._pending.append(_Pending(now_us + self.second_ack_delay_us, second))
                self._deferred = second
                return [first]
            return [first] + second
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result = v.takeoff(_opt(p[6]), self._yaw(p[3]), self._geo(r, p[4], p[5], math.nan, now_us), now_us)
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = v.land(self._geo(r, p[4], p[5], p[6], now_us), self._yaw(p[3]), now_us)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = v.return_to_launch(now_us)
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            change_mode = math.isfinite(p[1]) and (int(p[1]) & 1) == 1
            speed = _opt(p[0])
            speed = speed if speed is not None and speed > 0 else None
            result = v.reposition(self._geo(r, p[4], p[5], p[6], now_us), self._yaw(p[3]), speed, change_mode,
                                  now_us)
        elif cmd == M.MAV_CMD_MISSION_START:
            first = int(p[0]) if math.isfinite(p[0]) else 0
            last = int(p[1]) if math.isfinite(p[1]) else -1
            result = v.mission_start(first, last, now_us)
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            result = v.set_mission_current(int(p[0]) if math.isfinite(p[0]) else -1, now_us)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            speed = _opt(p[1])
            result = v.change_speed(int(p[0]) if math.isfinite(p[0]) else 1,
                                    speed if speed is not None and speed >= 0 else None, now_us)
        elif cmd == M.MAV_CMD_INJECT_FAILURE:
            vals = [int(x) if math.isfinite(x) else 0 for x in p[:3]]
            result = v.inject_failure(vals[0], vals[1], vals[2], now_us)
            ack_sys, ack_comp = 0, 0  # as captured from PX4 v1.16
        elif cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            what = int(p[0]) if math.isfinite(p[0]) else 0
            result = v.reboot(what == 2, now_us) if what in (1, 2) else CommandResult(MavResult.ACCEPTED)
        elif cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            result = v.terminate(now_us) if (math.isfinite(p[0]) and p[0] > 0.5) else CommandResult(
                MavResult.ACCEPTED)
        else:
            result = v.command(r, now_us)
            if result is None:
                result = CommandResult(MavResult.UNSUPPORTED)
        if result.result == MavResult.IN_PROGRESS:
            self._in_progress[cmd] = (link, ack_sys, ack_comp)
        out = self._text(*result.statustext) if result.statustext else []
        return out + [self._ack(link, cmd, result, ack_sys, ack_comp)]

    # --------------------------------------------------------------------------------------------------
    @staticmethod
    def _yaw(yaw_ned_rad: float) -> float | None:
        y = _opt(yaw_ned_rad)
        return None if y is None else frames.yaw_ned_to_enu(y)

    def _geo(self, r: CommandRequest, lat: float, lon: float, alt: float, now_us: int) -> GeoPoint | None:
        """Target position of a command (AMSL); None if nothing is set. Unset fields are NaN.

        COMMAND_INT carries degE7 integers (0 = unset, as MAVSDK/QGC send) in a global frame; relative-altitude
        frames (3, 6) are converted to AMSL with the home altitude of the current snapshot.
        """
        if r.is_int:
            if r.frame not in _GLOBAL_FRAMES:
                return None
            lat_d = r.x * 1e-7 if r.x != 0 else math.nan
            lon_d = r.y * 1e-7 if r.y != 0 else math.nan
            alt_v = alt if math.isfinite(alt) else math.nan
            if _GLOBAL_FRAMES[r.frame] and math.isfinite(alt_v):
                alt_v += self._home_alt_amsl(now_us)
        else:
            lat_d, lon_d, alt_v = (x if math.isfinite(x) else math.nan for x in (lat, lon, alt))
        if all(math.isnan(c) for c in (lat_d, lon_d, alt_v)):
            return None
        return GeoPoint(lat_d, lon_d, alt_v)

    def _home_alt_amsl(self, now_us: int) -> float:
        snap = self.vehicle.snapshot(now_us)
        if snap.origin is None:
            return math.nan
        home_up = snap.home_enu_m[2] if snap.home_enu_m is not None else 0.0
        return snap.origin.alt_amsl_m + home_up


def _key_float(x: float) -> float | str:
    return "nan" if isinstance(x, float) and math.isnan(x) else x
