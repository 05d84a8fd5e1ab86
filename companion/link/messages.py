"""What the link hands to the rest of the companion: decoded inbound samples and link events.

Every value is in **project frames** (world ENU, body FLU) and **SI units**; names carry the unit
(``gyro_flu_rad_s``, ``range_m``). Two times travel with each sample:

- ``t_us`` — the sender's timestamp (vehicle boot time, µs: HIGHRES_IMU/ESC_STATUS/UWB_RANGE ``time_usec``,
  ``time_boot_ms`` × 1000 for ATTITUDE/LOCAL_POSITION_NED); the estimator runs on these;
- ``rx_us`` — the companion's loop time when the frame was decoded (µs; virtual time in lockstep runs).

All types are immutable (safe to share between tasks): the per-sample ones (`ImuSample`, `EscSample`,
`UwbRange`, built at up to 1 kHz) are named tuples — one tuple construction each, a third of the cost of a
frozen dataclass's field-by-field ``__init__`` — the others frozen dataclasses with slots. Read them by
attribute; the tuple behaviour of the sample types (unpacking, ``==`` with a plain tuple) is not part of the
interface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

from uwbproto.mavlink import LandedState, MavResult
from uwbproto.rotation import Quat, Vec3

NAN = math.nan
NAN3: Vec3 = (NAN, NAN, NAN)


# ------------------------------------------------------------------------------------------------- samples
class ImuSample(NamedTuple):
    """One HIGHRES_IMU sample, body FLU.

    ``index`` counts the IMU samples the link accepted (0, 1, 2, …); a gap seen by a consumer means samples
    were dropped between the link and the consumer (queue overflow, counted in ``SampleQueue.dropped``).
    ``mag_flu_gauss`` is NaN unless the vehicle flagged the magnetometer fields as updated.
    """

    t_us: int
    rx_us: int
    gyro_flu_rad_s: Vec3
    accel_flu_m_s2: Vec3
    mag_flu_gauss: Vec3 = NAN3
    pressure_hpa: float = NAN
    temperature_c: float = NAN
    fields_updated: int = 0
    index: int = 0


class EscSample(NamedTuple):
    """One ESC_STATUS message: up to four ESCs starting at ``first_index`` (motor order).

    ``omega_rad_s`` is the reported rotor speed converted from rpm (× 2π/60), signed as reported (negative for
    reverse rotation); ``rpm`` the raw integers; voltage in V and current in A (NaN if not measured).
    """

    t_us: int
    rx_us: int
    first_index: int
    omega_rad_s: tuple[float, float, float, float]
    rpm: tuple[int, int, int, int]
    voltage_v: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN)
    current_a: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN)


class UwbRange(NamedTuple):
    """One UWB_RANGE (project dialect): a two-way-ranging result of the vehicle's tag to anchor ``anchor_id``.

    ``range_std_m``/``rssi_dbm`` are NaN when the tag does not know them. Ranges the tag flagged ``invalid``
    (failed exchange) are passed on, flagged, so a consumer can count failed exchanges; never fuse them.
    ``seq`` is the tag's exchange counter (gaps = lost measurements), ``compid`` the tag's component id.
    """

    t_us: int
    rx_us: int
    anchor_id: int
    range_m: float
    range_std_m: float = NAN
    rssi_dbm: float = NAN
    seq: int = 0
    flags: int = 0
    compid: int = 0

    @property
    def invalid(self) -> bool:
        return bool(self.flags & 1)

    @property
    def nlos_suspected(self) -> bool:
        return bool(self.flags & 2)


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """ATTITUDE (the vehicle's own attitude estimate) for monitoring: ``q_enu_flu`` (body FLU -> world ENU),
    body rates FLU in rad/s, heading ``yaw_enu_rad`` (from east towards north)."""

    t_us: int
    rx_us: int
    q_enu_flu: Quat
    omega_flu_rad_s: Vec3
    yaw_enu_rad: float


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED (the vehicle's own position estimate) in world ENU, m and m/s."""

    t_us: int
    rx_us: int
    position_enu_m: Vec3
    velocity_enu_m_s: Vec3


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """The autopilot's state from HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE (latest of each).

    ``mode`` is the PX4 mode name (``"OFFBOARD"``, ``"AUTO.LOITER"``, … see ``constants.PX4_MODES``);
    ``system_status`` is MAV_STATE; SYS_STATUS fields are None / NaN until the first SYS_STATUS arrives;
    ``battery_remaining`` is a fraction 0..1 (NaN unknown), ``load`` the CPU load fraction.
    """

    rx_us: int
    sysid: int
    compid: int
    armed: bool
    mode: str
    main_mode: int
    sub_mode: int
    base_mode: int
    custom_mode: int
    system_status: int
    mav_type: int
    autopilot: int
    landed_state: LandedState = LandedState.UNDEFINED
    sensors_present: int | None = None
    sensors_enabled: int | None = None
    sensors_health: int | None = None
    battery_voltage_v: float = NAN
    battery_remaining: float = NAN
    load: float = NAN

    @property
    def in_air(self) -> bool:
        return self.landed_state in _IN_AIR


_IN_AIR = frozenset((LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING))


@dataclass(frozen=True, slots=True)
class StatusText:
    """A STATUSTEXT (chunked texts reassembled); ``severity`` is MAV_SEVERITY (0 emergency … 7 debug)."""

    rx_us: int
    sysid: int
    compid: int
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class CommandAck:
    """A COMMAND_ACK addressed to the companion (also routed to the command client)."""

    rx_us: int
    sysid: int
    compid: int
    command: int
    result: int
    progress: int = 0
    result_param2: int = 0


# --------------------------------------------------------------------------------------------------- events
class LinkState(StrEnum):
    """Connection to the vehicle: no autopilot seen yet, connected (HEARTBEATs arriving), or lost."""

    SEARCHING = "searching"
    CONNECTED = "connected"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class LinkStateChanged:
    """The link changed state at ``t_us`` (loop time); ``last_heartbeat_us``: the vehicle's last HEARTBEAT."""

    t_us: int
    state: LinkState
    previous: LinkState
    sysid: int
    compid: int
    last_heartbeat_us: int | None


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """How a command ended: ``result`` (MAV_RESULT, or TIMEOUT), the number of sends, and the call text."""

    token: int
    command: int
    call: str
    result: MavResult
    sends: int
    progress: int = 0
    result_param2: int = 0
    t_us: int = 0

    @property
    def ok(self) -> bool:
        return self.result == MavResult.ACCEPTED


@dataclass(frozen=True, slots=True)
class CommandProgress:
    """An IN_PROGRESS update of a running command (``progress`` 0–100, 255 unknown)."""

    token: int
    command: int
    call: str
    progress: int
    t_us: int


class StreamState(StrEnum):
    """Where a stream request stands."""

    PENDING = "pending"  # not yet requested / request in flight
    ACCEPTED = "accepted"  # SET_MESSAGE_INTERVAL ACKed ACCEPTED
    REFUSED = "refused"  # ACKed with an error (DENIED, UNSUPPORTED, …): not retried
    EXPECTED = "expected"  # not requested (e.g. UWB_RANGE, event driven), only verified


@dataclass(frozen=True, slots=True)
class StreamRate:
    """Rate verification of one message: requested vs measured over the sliding window.

    ``ok`` is None while the window is not yet full after the request was accepted (no verdict yet).
    """

    name: str
    requested_hz: float
    measured_hz: float
    state: StreamState
    ok: bool | None
    window_s: float


@dataclass(frozen=True, slots=True)
class RateWarning:
    """A verified stream left its tolerance (``rate.ok`` False) or came back (``rate.ok`` True)."""

    t_us: int
    rate: StreamRate
