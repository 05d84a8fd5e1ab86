"""The ground command stream: what the thesis' "command channel" is in this system, and its watchdog.

In the Flying Machine Arena the vehicle is flown from the ground: the offboard controller's commands arrive
over the command radio, and losing them leaves the vehicle without control ([P4] §3, failure 2). Here the
high-level controller runs **on the companion** and PX4 flies on its setpoints over the on-board MAVLink
link, so the stream that comes *from the ground* is the operator's: the ground station's requests to the
companion over Zenoh — the ``<prefix>/<vehicle>/cmd/*`` queryables (``cmd/heartbeat``, which a ground
station sends at ≥ 2 Hz, and every other command such as ``cmd/land``). That is the ground command stream.

- The watchdog is **armed by the first command** (a vehicle flown without a ground station is not failed by
  its absence, as PX4 treats manual control, NAV_RCL_ACT only after RC was seen while armed).
- It is lost when the last command is older than ``timeout_s`` (default 1 s = two missed 2 Hz heartbeats)
  and back with the next command.
- What happens then is configured (`GroundLossAction`): a controlled landing under normal control (default:
  the companion still has its UWB position and flies; the PX4 analogue is NAV_DLL_ACT = land), the thesis'
  emergency hover and crash landing (the supervisor's COMMAND_STREAM_LOST trigger: for deployments where the
  ground is in the control loop), or an event only.

The MAVLink GCS heartbeat is not used: on the companion's link PX4 does not forward the GCS's traffic (and PX4
runs its own GCS-loss failsafe, NAV_DLL_ACT / COM_DL_LOSS_T, on it).

Pure: times are arguments (vehicle time, s).
"""

from __future__ import annotations

import math

__all__ = ["GroundCommandWatchdog"]


class GroundCommandWatchdog:
    """Arrival times of ground commands → lost / present (module docstring)."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0 s, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.last_s = -math.inf
        self.count = 0
        self.by_command: dict[str, int] = {}

    @property
    def armed(self) -> bool:
        """A ground command has been seen (the watchdog is active)."""
        return self.count > 0

    def note(self, now_s: float, command: str = "heartbeat") -> None:
        """A command from the ground arrived at ``now_s``."""
        self.last_s = max(self.last_s, float(now_s))
        self.count += 1
        self.by_command[command] = self.by_command.get(command, 0) + 1

    def lost(self, now_s: float) -> bool:
        """Armed and silent for more than ``timeout_s``."""
        return self.armed and now_s - self.last_s > self.timeout_s

    def age_s(self, now_s: float) -> float:
        """Age of the last command, s (inf before the first)."""
        return now_s - self.last_s

    def deadline_s(self) -> float:
        """When the stream counts as lost if nothing more arrives, s (inf before the first command)."""
        return self.last_s + self.timeout_s
