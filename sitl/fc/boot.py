"""The emulated PX4's boot timeline (pure): when MAVLink starts, when home is set, when the checks can pass.

PX4 v1.16.0 SITL with SIH, as observed (seconds after the process starts, 3 boots): first HEARTBEAT 1.34–1.47 s
(UNINIT), HOME_POSITION ≈ 2.4 s, ARM accepted from 3.89–4.01 s (refused before with "Arming denied: Resolve system
health failures first"), the first STANDBY HEARTBEAT and the first SYS_STATUS with the pre-arm bit 4.38–4.52 s (both
come at 1 Hz on the GCS link, so they trail the instant the checks pass by up to 1 s). Until the estimator has
converged PX4's arming checks report the position as invalid (EVENTs check_modes_local_pos / check_modes_global_pos
at boot, gone from the report once it is ready).

Two timelines (the scenario's ``[px4] boot``):

- ``"fast"`` (the default): MAVLink from the first step, home and the pre-arm checks as soon as the estimate is
  aided (GPS: ≈ 0.1 s) — every lockstep test and campaign flight starts without waiting;
- ``"px4"``: PX4's — no MAVLink output (and no input handled) before ``mavlink_start_us``, home not before
  ``home_us``, the position counted invalid by the commander (so ARM, HEARTBEAT STANDBY, SYS_STATUS's pre-arm bit
  and MAVSDK's health all wait) before ``ready_us``.

Times are the vehicle's (its clock starts at 0 with the process in lockstep; a served ``uwb-sitl`` starts it after
the Python start-up, a few hundred ms after the process).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BOOT_TIMELINES", "BootTimeline", "boot_timeline", "process_age_us"]


@dataclass(frozen=True, slots=True)
class BootTimeline:
    """Boot milestones in vehicle µs."""

    name: str
    mavlink_start_us: int  # the MAVLink endpoint sends and handles nothing before this
    home_us: int  # the home position is not set before this
    ready_us: int  # the commander counts the position invalid before this (pre-arm checks fail)

    def position_ready(self, now_us: int) -> bool:
        return now_us >= self.ready_us

    def home_allowed(self, now_us: int) -> bool:
        return now_us >= self.home_us

    def elapsed(self, elapsed_us: int) -> BootTimeline:
        """The same milestones for a clock that starts ``elapsed_us`` after the process did: a served vehicle's
        clock starts after the Python start-up, and PX4's figures count from the process start. Every milestone
        moves earlier by the start-up, at most by the MAVLink start: a start-up slower than that (a loaded
        machine) delays the first HEARTBEAT and keeps the gaps between the milestones, as a slow PX4 boot would."""
        e = min(max(0, int(elapsed_us)), self.mavlink_start_us)
        return BootTimeline(self.name, self.mavlink_start_us - e, self.home_us - e, self.ready_us - e)


BOOT_TIMELINES: dict[str, BootTimeline] = {
    "fast": BootTimeline("fast", 0, 0, 0),
    # observed on PX4 v1.16.0 SITL with SIH: first HEARTBEAT 1.34-1.47 s, HOME_POSITION 2.4 s, ARM accepted from
    # 3.89-4.01 s (the middle of each range)
    "px4": BootTimeline("px4", 1_400_000, 2_400_000, 3_950_000),
}


def boot_timeline(name: str) -> BootTimeline:
    """The named timeline (``"fast"`` or ``"px4"``); ValueError for another name."""
    try:
        return BOOT_TIMELINES[name]
    except KeyError:
        raise ValueError(f"unknown boot timeline {name!r}: expected one of {', '.join(BOOT_TIMELINES)}") from None


def process_age_us() -> int:
    """How long this process has been running, µs (Linux: /proc/self/stat's start time against /proc/uptime);
    0 where that is not available."""
    try:
        import os

        with open("/proc/self/stat", encoding="ascii") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime", encoding="ascii") as f:
            uptime_s = float(f.read().split()[0])
        age_s = uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0
    return max(0, round(age_s * 1e6)) if age_s < 3600.0 else 0
