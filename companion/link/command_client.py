"""COMMAND_LONG client (sans-I/O): retries, IN_PROGRESS, PX4's double ACK of DO_SET_MODE, typed errors.

Rules (MAVSDK ``mavlink_command_sender``; PX4's command handling; ``constants``):

- a command is sent and waits ``COMMAND_TIMEOUT_US`` (0.5 s) for its COMMAND_ACK; without one it is re-sent up
  to ``COMMAND_RETRIES`` (3) times, then fails with TIMEOUT (after 4 sends, 2.0 s). Re-sends carry an
  incremented ``confirmation`` (MAVLink command protocol; PX4 ignores the field, the SITL de-duplicates
  identical retries), so they are recognisable on the wire;
- an ACK matches by command id, from the commanded system; one command per command id is in flight at a time
  (an ACK carries nothing else to match on), later ones with the same id wait in a FIFO;
- ``IN_PROGRESS`` stops the re-sends and extends the wait to ``COMMAND_IN_PROGRESS_TIMEOUT_US`` (3 s) per
  update; the final ACK decides;
- ``DO_SET_MODE``: PX4 first ACKs ACCEPTED (its MAVLink receiver), then the commander's verdict follows as a
  second ACK. After a first ACCEPTED the client waits ``DO_SET_MODE_SECOND_ACK_WINDOW_US`` for the verdict; a
  DENIED/TEMPORARILY_REJECTED there fails the command; no second ACK within the window -> ACCEPTED stands.

Outputs of every entry point: ``bytes`` (a frame to send), :class:`CommandProgress` and
:class:`CommandOutcome`. The shell turns an outcome into a return value or raises :func:`error_for`
(:class:`CommandDenied`, :class:`CommandTimeout`).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from companion.link import constants as C
from companion.link.messages import CommandAck, CommandOutcome, CommandProgress
from uwbproto import mavlink as M
from uwbproto.framing import SPEC_BY_NAME, FrameEncoder
from uwbproto.mavlink import MavResult

_COMMAND_LONG = SPEC_BY_NAME["COMMAND_LONG"]
Params = tuple[float, float, float, float, float, float, float]


class CommandError(Exception):
    """A command did not succeed. ``result`` is the MAV_RESULT (or TIMEOUT), ``call`` the API call."""

    def __init__(self, result: MavResult, call: str, message: str | None = None) -> None:
        self.result = MavResult(result)
        self.call = call
        super().__init__(message or f"{call}: {self.result.name}")


class CommandDenied(CommandError):
    """The vehicle answered with a result other than ACCEPTED (DENIED, TEMPORARILY_REJECTED, UNSUPPORTED,
    FAILED, CANCELLED), e.g. ``CommandDenied(MavResult.TEMPORARILY_REJECTED, "set_mode(OFFBOARD)")``."""


class CommandTimeout(CommandError):
    """No final ACK: every try timed out (or an IN_PROGRESS command stopped reporting)."""

    def __init__(self, call: str, sends: int) -> None:
        super().__init__(MavResult.TIMEOUT, call, f"{call}: TIMEOUT (no COMMAND_ACK after {sends} sends)")
        self.sends = sends


class NotConnected(CommandError):
    """No vehicle is connected, so nothing was sent."""

    def __init__(self, call: str) -> None:
        super().__init__(MavResult.TIMEOUT, call, f"{call}: no vehicle connected")


def error_for(outcome: CommandOutcome) -> CommandError | None:
    """The exception a shell raises for ``outcome`` (None when it succeeded)."""
    if outcome.result == MavResult.ACCEPTED:
        return None
    if outcome.result == MavResult.TIMEOUT:
        return CommandTimeout(outcome.call, outcome.sends)
    return CommandDenied(outcome.result, outcome.call)


def nan_params(*given: float | None) -> Params:
    """Seven COMMAND_LONG params; missing/None ones are NaN ("use the default", as MAVSDK sends them)."""
    if len(given) > 7:
        raise ValueError(f"COMMAND_LONG takes 7 params, got {len(given)}")
    vals = [math.nan if v is None else float(v) for v in given]
    vals += [math.nan] * (7 - len(vals))
    return tuple(vals)  # type: ignore[return-value]


@dataclass(slots=True)
class _Command:
    token: int
    command: int
    params: Params
    call: str
    target_system: int
    target_component: int
    sends: int = 0
    phase: str = "queued"  # queued | wait_ack | in_progress | wait_second
    deadline_us: int = 0
    progress: int = 0
    first_result: MavResult | None = None


@dataclass(slots=True)
class CommandStats:
    submitted: int = 0
    sends: int = 0
    retries: int = 0
    accepted: int = 0
    failed: int = 0
    timeouts: int = 0
    stale_acks: int = 0
    queued_max: int = 0
    by_result: dict[str, int] = field(default_factory=dict)


class CommandClient:
    """The command microservice; see the module docstring. Times are integer µs of the caller's clock."""

    def __init__(self, encoder: FrameEncoder, *, timeout_us: int = M.COMMAND_TIMEOUT_US,
                 retries: int = M.COMMAND_RETRIES,
                 in_progress_timeout_us: int = M.COMMAND_IN_PROGRESS_TIMEOUT_US,
                 second_ack_window_us: int = C.DO_SET_MODE_SECOND_ACK_WINDOW_US) -> None:
        self.encoder = encoder
        self.timeout_us = int(timeout_us)
        self.retries = int(retries)
        self.in_progress_timeout_us = int(in_progress_timeout_us)
        self.second_ack_window_us = int(second_ack_window_us)
        self.stats = CommandStats()
        self._next_token = 1
        self._active: dict[int, _Command] = {}
        self._waiting: dict[int, collections.deque[_Command]] = {}

    # --------------------------------------------------------------------------------------------- API
    def submit(self, command: int, params: Params, target_system: int, target_component: int, now_us: int,
               call: str) -> tuple[int, list[object]]:
        """Queue a command; returns its token and what to send now (its first frame unless one with the same
        command id is still in flight)."""
        if len(params) != 7:
            raise ValueError(f"COMMAND_LONG takes 7 params, got {len(params)}")
        token = self._next_token
        self._next_token += 1
        self.stats.submitted += 1
        cmd = _Command(token, int(command), tuple(float(p) for p in params), call,  # type: ignore[arg-type]
                       int(target_system), int(target_component))
        if cmd.command in self._active:
            q = self._waiting.setdefault(cmd.command, collections.deque())
            q.append(cmd)
            self.stats.queued_max = max(self.stats.queued_max, len(q))
            return token, []
        self._active[cmd.command] = cmd
        return token, [self._send(cmd, now_us)]

    def cancel(self, token: int, now_us: int) -> list[object]:
        """Forget a command without an outcome (e.g. a stream request when the vehicle is lost); if it was in
        flight, the next one with its command id goes out now."""
        for q in self._waiting.values():
            for c in q:
                if c.token == token:
                    q.remove(c)
                    return []
        for cmd in self._active.values():
            if cmd.token == token:
                del self._active[cmd.command]
                return self._start_next(cmd.command, now_us)
        return []

    def pending(self) -> int:
        """Commands in flight or waiting."""
        return len(self._active) + sum(len(q) for q in self._waiting.values())

    def next_deadline_us(self) -> int | None:
        if not self._active:
            return None
        return min(c.deadline_us for c in self._active.values())

    def on_ack(self, ack: CommandAck, now_us: int) -> list[object]:
        """A COMMAND_ACK addressed to us (the caller checked target_system/component)."""
        cmd = self._active.get(int(ack.command))
        if cmd is None or (cmd.target_system not in (0, ack.sysid)):
            self.stats.stale_acks += 1
            return []
        try:
            result = MavResult(int(ack.result))
        except ValueError:
            result = MavResult.FAILED  # an undefined result code is not a success
        if cmd.phase == "wait_second":
            return self._finish(cmd, result, now_us, ack)
        if result == MavResult.IN_PROGRESS:
            cmd.phase = "in_progress"
            cmd.progress = int(ack.progress)
            cmd.deadline_us = now_us + self.in_progress_timeout_us
            return [CommandProgress(cmd.token, cmd.command, cmd.call, cmd.progress, now_us)]
        if (cmd.command == M.MAV_CMD_DO_SET_MODE and result == MavResult.ACCEPTED and cmd.phase == "wait_ack"
                and self.second_ack_window_us > 0):
            cmd.phase = "wait_second"
            cmd.first_result = result
            cmd.deadline_us = now_us + self.second_ack_window_us
            return []
        return self._finish(cmd, result, now_us, ack)

    def on_tick(self, now_us: int) -> list[object]:
        """Re-sends and timeouts due at ``now_us``."""
        out: list[object] = []
        for cmd in [c for c in self._active.values() if c.deadline_us <= now_us]:
            if cmd.phase == "wait_ack":
                if cmd.sends <= self.retries:
                    self.stats.retries += 1
                    out.append(self._send(cmd, now_us))
                else:
                    out += self._finish(cmd, MavResult.TIMEOUT, now_us, None)
            elif cmd.phase == "in_progress":
                out += self._finish(cmd, MavResult.TIMEOUT, now_us, None)
            elif cmd.phase == "wait_second":
                out += self._finish(cmd, cmd.first_result or MavResult.ACCEPTED, now_us, None)
        return out

    # ------------------------------------------------------------------------------------------ internal
    def _send(self, cmd: _Command, now_us: int) -> bytes:
        confirmation = min(cmd.sends, 255)
        cmd.sends += 1
        cmd.phase = "wait_ack"
        cmd.deadline_us = now_us + self.timeout_us
        self.stats.sends += 1
        return self.encoder.encode(_COMMAND_LONG, _COMMAND_LONG.struct.pack(
            *cmd.params, cmd.command, cmd.target_system, cmd.target_component, confirmation))

    def _finish(self, cmd: _Command, result: MavResult, now_us: int, ack: CommandAck | None) -> list[object]:
        del self._active[cmd.command]
        name = result.name
        self.stats.by_result[name] = self.stats.by_result.get(name, 0) + 1
        if result == MavResult.ACCEPTED:
            self.stats.accepted += 1
        elif result == MavResult.TIMEOUT:
            self.stats.timeouts += 1
        else:
            self.stats.failed += 1
        out: list[object] = [CommandOutcome(cmd.token, cmd.command, cmd.call, result, cmd.sends,
                                            ack.progress if ack else cmd.progress,
                                            ack.result_param2 if ack else 0, now_us)]
        return out + self._start_next(cmd.command, now_us)

    def _start_next(self, command: int, now_us: int) -> list[object]:
        q = self._waiting.get(command)
        if not q:
            return []
        nxt = q.popleft()
        if not q:
            del self._waiting[command]
        self._active[nxt.command] = nxt
        return [self._send(nxt, now_us)]
