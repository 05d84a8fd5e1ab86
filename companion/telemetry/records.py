"""The telemetry record schema: one record type per topic, `encode_*`/`decode_*` pairs, `decode`.

Pure: standard library only (``struct``, ``json``, ``math``), so consumers and tools can decode without
zenoh. The byte-by-byte layout of every record is in ``docs/telemetry.md``; the short form:

* **Binary records** (every topic except ``est/health``) are little-endian, fixed layout, naturally aligned
  (they mirror a C struct, so a zenoh-pico publisher on the flight controller could emit the same bytes).
  Every one starts with the 8-byte header ``<BBHI``: ``version`` (= `RECORD_VERSION`), ``type``
  (`RecordType`), ``body_len`` (bytes after the header) and ``seq`` (per-topic publication counter,
  wraps at 2³²; consumers count gaps as losses). Two records have a variable tail: ``sched/stats``
  (a count of fixed 44-byte entries) and ``log/event`` (two length-prefixed UTF-8 strings).
* **Physical quantities are float32** (IEEE 754 binary32; NaN and ±inf pass unchanged; values beyond the
  float32 range become ±inf, as a C cast does). A record built from float64 values therefore decodes to
  the nearest float32 of each value; built from float32-representable values it round-trips exactly.
  Times are integer microseconds (``uint64``); trajectory coefficients and durations are float64.
* **Health** (``est/health``, ≤ 10 Hz) is JSON (UTF-8, standard: non-finite floats are the strings
  ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` as in the protobuf JSON mapping), with ``"v"``,
  ``"type"`` and ``"seq"`` keys in place of the binary header.

Decoding never raises anything but `DecodeError` (a `ValueError`): wrong version, wrong record type for
the key, truncated or over-long payloads, invalid enum codes, bad UTF-8 or bad JSON all say what they
found and what was expected. Encoding raises `EncodeError` naming the field that does not fit.

Frames and units follow docs/conventions.md: world W is ENU, body B is FLU, quaternions are scalar first
(w, x, y, z) and represent R_WB.
"""

from __future__ import annotations

import dataclasses
import json
import math
import operator
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum, IntEnum, IntFlag
from typing import Any, NamedTuple, TypeVar

from uwbproto.mavlink import LandedState as MavLandedState
from uwbproto.mavlink import MavSeverity
from uwbproto.px4 import px4_mode_name

from .keys import KeyExprError, Topic, parse_key

__all__ = [
    "RECORD_VERSION",
    "HEADER",
    "RecordType",
    "DecodeError",
    "EncodeError",
    "Header",
    "Decoded",
    # enums
    "StateFlag",
    "EstimatorPhase",
    "EstimatorMode",
    "RangeReason",
    "TrajectoryKind",
    "FailsafeMode",
    "FailsafeController",
    "FailsafeReason",
    "LinkState",
    "LandedState",
    "Severity",
    "enum_from_name",
    "px4_mode_name",
    "state_flag",
    # records
    "StateRecord",
    "AnchorHealthRecord",
    "HealthRecord",
    "RangeRecord",
    "TrajectoryRecord",
    "SetpointRecord",
    "FailsafeRecord",
    "VehicleRecord",
    "TaskStats",
    "SchedRecord",
    "EventRecord",
    "Record",
    # codec
    "encode_state",
    "decode_state",
    "encode_health",
    "decode_health",
    "encode_range",
    "decode_range",
    "encode_trajectory",
    "decode_trajectory",
    "encode_setpoint",
    "decode_setpoint",
    "encode_failsafe",
    "decode_failsafe",
    "encode_vehicle",
    "decode_vehicle",
    "encode_sched",
    "decode_sched",
    "encode_event",
    "decode_event",
    "encode",
    "decode",
    "decode_payload",
    "peek_header",
    "topic_of",
    "ENCODING",
    "RECORD_SIZE",
    "record_to_dict",
    "state_record_from_estimate",
]

#: Layout version carried in every record (binary header byte 0, JSON key ``"v"``).
RECORD_VERSION = 1

#: The 8-byte header of every binary record: version u8, type u8, body_len u16, seq u32.
HEADER = struct.Struct("<BBHI")

_U32 = 0xFFFFFFFF


class RecordType(IntEnum):
    """Header byte 1: which record the payload holds (checked against the key's topic)."""

    STATE = 1
    HEALTH = 2  #: JSON; the value is used only in the JSON ``"type"`` check
    RANGE = 3
    TRAJECTORY = 4
    SETPOINT = 5
    FAILSAFE = 6
    VEHICLE = 7
    SCHED = 8
    EVENT = 9


class DecodeError(ValueError):
    """A payload that is not a valid record of the expected topic and version."""


class EncodeError(ValueError):
    """A record whose fields do not fit the wire layout (wrong length, out-of-range integer, ...)."""


class Header(NamedTuple):
    """The decoded 8-byte binary header."""

    version: int
    type: int
    body_len: int
    seq: int


class Decoded(NamedTuple):
    """What `decode` returns: where the record came from, its sequence number and the record."""

    prefix: str
    vehicle: str
    topic: Topic
    seq: int
    record: Record


# ---------------------------------------------------------------------------------------------------
# enums (codes are part of the wire format; never renumber, only append)
# ---------------------------------------------------------------------------------------------------

E = TypeVar("E", bound=IntEnum)


def enum_from_name(cls: type[E], name: object, default: E | None = None) -> E:
    """Member of `cls` whose name matches `name` (an Enum member, its ``.name``, or its value string).

    Matching is case-insensitive on the member name, so ``Mode.EMERGENCY_HOVER``, ``"EMERGENCY_HOVER"`` and
    ``"emergency_hover"`` all map to ``FailsafeMode.EMERGENCY_HOVER``. Unknown names give `default`, or a
    `ValueError` when no default is given.
    """
    if isinstance(name, cls):
        return name
    try:
        ck = (cls, name.__class__, name)
        hit = _ENUM_CACHE.get(ck)
    except TypeError:  # an unhashable name: looked up every time
        ck = hit = None
    if hit is not None:
        return hit  # type: ignore[return-value]
    key = name.name if isinstance(name, Enum) else str(name)
    try:
        found = cls[key.upper()]
    except KeyError:
        found = None
        if isinstance(name, Enum) and isinstance(name.value, str):
            try:
                found = cls[name.value.upper()]
            except KeyError:
                pass
        if found is None:
            if default is not None:
                return default
            raise ValueError(f"{key!r} is not a {cls.__name__} (expected one of "
                             f"{', '.join(m.name.lower() for m in cls)})") from None
    if ck is not None:
        if len(_ENUM_CACHE) > 4096:
            _ENUM_CACHE.clear()
        _ENUM_CACHE[ck] = found
    return found


#: (enum class, type of the name, name) -> member: the names met so far (the runtime converts the estimator's
#: phase and range verdicts at up to the IMU rate); misses are not cached (they return the default each time)
_ENUM_CACHE: dict[tuple[type, type, object], Enum] = {}


class StateFlag(IntFlag):
    """``est/state`` flags (u32). The first seven mirror the estimator's health flags by name."""

    INITIALISED = 1 << 0        #: the filter is initialised (else the numbers are not an estimate)
    HEALTHY = 1 << 1            #: the estimate may be flown on (HealthSummary.healthy)
    ANCHOR_DROPOUT = 1 << 2     #: at least one anchor timed out
    DEGRADED_GEOMETRY = 1 << 3  #: fewer active anchors than needed
    NO_RANGES = 1 << 4          #: no anchor active: IMU/drag dead reckoning
    INCONSISTENT = 1 << 5       #: running mean NIS too high
    REJECTING = 1 << 6          #: every recent range rejected
    RECENT_RESET = 1 << 7       #: the filter was reset in the last second
    IN_FLIGHT = 1 << 8          #: flight phase (thrust model active)
    VEHICLE_LINK_LOST = 1 << 9  #: MAVLink link to the vehicle lost: estimate not reaching PX4
    IMU_STALE = 1 << 10         #: no IMU sample within the expected period: prediction stalled

    @classmethod
    def from_names(cls, names: Sequence[str]) -> StateFlag:
        """OR of the flags named in `names` (estimator `Flag` values, ``"no_ranges"``); unknown ignored."""
        out = cls(0)
        for n in names:
            member = cls.__members__.get(str(getattr(n, "value", n)).upper())
            if member is not None:
                out |= member
        return out


class EstimatorPhase(IntEnum):
    """``est/state`` byte 109: the estimator's life-cycle phase."""

    UNINITIALISED = 0
    GROUND = 1
    FLIGHT = 2


class EstimatorMode(IntEnum):
    """``est/state`` byte 110: estimator variant (docs/estimation.md)."""

    UNKNOWN = 0
    A = 1  #: thesis-faithful P6
    B = 2  #: P5-corrected


class RangeReason(IntEnum):
    """``uwb/range`` byte 35: why a range was not applied (names mirror the estimator's `Reason`)."""

    NONE = 0
    GATE = 1
    NON_FINITE = 2
    OUT_OF_RANGE = 3
    OUT_OF_ORDER = 4
    STALE = 5
    UNKNOWN_ANCHOR = 6
    DEGENERATE = 7
    NUMERIC = 8
    NOT_INITIALISED = 9
    QUEUE_OVERFLOW = 10
    BAD_SHAPE = 11
    OTHER = 255


class TrajectoryKind(IntEnum):
    """``traj/active`` byte 180: what the active segment is for."""

    NONE = 0       #: no active trajectory (coefficients meaningless)
    HOLD = 1
    TAKEOFF = 2
    GOTO = 3       #: [P1] rest-to-rest primitive
    PATTERN = 4    #: one leg of a pattern (rectangle, ...)
    LAND = 5
    INTERCEPT = 6  #: [P2] interception
    OTHER = 255


class FailsafeMode(IntEnum):
    """``failsafe/state`` byte 32 (names mirror companion.failsafe `Mode`)."""

    NORMAL = 0
    CONTROLLED_LANDING = 1
    EMERGENCY_HOVER = 2
    CRASH_LANDING = 3
    RELAXED_HOVER = 4
    RELAXED_LANDING = 5
    MOTORS_OFF = 6
    IDLE = 7
    DEGRADED = 8
    UNKNOWN = 255


class FailsafeController(IntEnum):
    """``failsafe/state`` byte 33 (names mirror companion.failsafe `Controller`)."""

    NORMAL = 0
    NORMAL_LANDING = 1
    EMERGENCY_HOVER = 2
    EMERGENCY_DESCENT = 3
    RELAXED_HOVER = 4
    RELAXED_DESCENT = 5
    MOTORS_OFF = 6
    UNKNOWN = 255


class FailsafeReason(IntEnum):
    """``failsafe/state`` byte 34 (names mirror companion.failsafe `Reason`; NONE = never left NORMAL)."""

    NONE = 0
    POSITIONING_LOST = 1
    COMMAND_STREAM_LOST = 2
    DATA_CHANNEL_LOST = 3
    PROPELLER_LOST = 4
    RELAXED_HOVER_INFEASIBLE = 5
    GATE_UPDATE_TOO_OLD = 6
    GATE_ANGLE = 7
    GATE_SPEED = 8
    HOVER_TIMEOUT = 9
    DESCENT_COMPLETE = 10
    CAUSE_CLEARED = 11
    DATA_CHANNEL_RESTORED = 12
    LANDED = 13
    RESET = 14
    INPUTS_LATE = 15
    INPUTS_ON_TIME = 16
    INPUTS_LATE_TOO_LONG = 17
    UNKNOWN = 255


class LinkState(IntEnum):
    """``vehicle/status`` byte 34: the companion's MAVLink link to the vehicle."""

    UNKNOWN = 0
    CONNECTED = 1
    LOST = 2


LandedState = MavLandedState
"""``vehicle/status`` byte 33: MAVLink MAV_LANDED_STATE (:class:`uwbproto.mavlink.LandedState`)."""

Severity = MavSeverity
"""``log/event`` byte 16: MAVLink MAV_SEVERITY (:class:`uwbproto.mavlink.MavSeverity`)."""


# ---------------------------------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]
_NAN = math.nan


@dataclass(frozen=True, slots=True)
class StateRecord:
    """``<p>/<v>/est/state`` (100–200 Hz): the estimate. 112 bytes.

    Attributes
    ----------
    time_us : int — filter time of the estimate, µs
    position_m : 3 floats — centre of mass, m, frame W (ENU)
    velocity_m_s : 3 floats — velocity, m/s, frame W (ENU) (the filter's ρ rotated by R_WB)
    q_wxyz : 4 floats — attitude R_WB, unit quaternion, scalar first
    omega_rad_s : 3 floats — body rate, rad/s, frame B (FLU)
    cov_diag : 9 floats — variances: position (W, m²), velocity (W, (m/s)²), attitude error δ (B, rad²)
    flags : StateFlag
    anchors_active : int — anchors with a recently accepted range (0–255)
    phase : EstimatorPhase
    mode : EstimatorMode
    """

    time_us: int
    position_m: Vec3
    velocity_m_s: Vec3
    q_wxyz: tuple[float, float, float, float]
    omega_rad_s: Vec3 = (0.0, 0.0, 0.0)
    cov_diag: tuple[float, ...] = (_NAN,) * 9
    flags: StateFlag = StateFlag(0)
    anchors_active: int = 0
    phase: EstimatorPhase = EstimatorPhase.UNINITIALISED
    mode: EstimatorMode = EstimatorMode.UNKNOWN

    @property
    def position_std_m(self) -> Vec3:
        """√ of the position variances, m."""
        return tuple(math.sqrt(v) if v >= 0.0 else _NAN for v in self.cov_diag[0:3])  # type: ignore[return-value]

    @property
    def velocity_std_m_s(self) -> Vec3:
        return tuple(math.sqrt(v) if v >= 0.0 else _NAN for v in self.cov_diag[3:6])  # type: ignore[return-value]

    @property
    def attitude_std_rad(self) -> Vec3:
        return tuple(math.sqrt(v) if v >= 0.0 else _NAN for v in self.cov_diag[6:9])  # type: ignore[return-value]

    @property
    def yaw_rad(self) -> float:
        """Yaw of the body x axis in W, from east towards north (ENU convention), rad."""
        w, x, y, z = self.q_wxyz
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True, slots=True)
class AnchorHealthRecord:
    """One anchor in `HealthRecord.anchors`; ``age_s`` is inf when no range was accepted yet."""

    index: int
    active: bool
    age_s: float
    accepted: int
    rejected: int
    last_test_ratio: float


@dataclass(frozen=True, slots=True)
class HealthRecord:
    """``<p>/<v>/est/health`` (1–10 Hz, JSON): the estimator's health summary.

    Field names follow companion.estimation `HealthSummary` (``t_us`` there is ``time_us`` here), so
    `from_summary` copies one into the other. Test ratios are ν²/(gate·S): > 1 means rejected.
    """

    time_us: int
    initialised: bool
    healthy: bool
    phase: str
    mode: str
    pos_std_m: Vec3
    vel_std_m_s: Vec3
    att_std_rad: Vec3
    range_test_ratio: float
    range_nis_mean: float
    accel_test_ratio: Vec3
    accepted: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    resets: dict[str, int] = field(default_factory=dict)
    active_anchors: int = 0
    anchors: tuple[AnchorHealthRecord, ...] = ()
    flags: tuple[str, ...] = ()

    @classmethod
    def from_summary(cls, summary: Any) -> HealthRecord:
        """Copy an estimator `HealthSummary` (read by attribute; nothing is imported)."""
        return cls(
            time_us=int(summary.t_us), initialised=bool(summary.initialised), healthy=bool(summary.healthy),
            phase=str(summary.phase), mode=str(summary.mode),
            pos_std_m=tuple(map(float, summary.pos_std_m)),  # type: ignore[arg-type]
            vel_std_m_s=tuple(map(float, summary.vel_std_m_s)),  # type: ignore[arg-type]
            att_std_rad=tuple(map(float, summary.att_std_rad)),  # type: ignore[arg-type]
            range_test_ratio=float(summary.range_test_ratio), range_nis_mean=float(summary.range_nis_mean),
            accel_test_ratio=tuple(map(float, summary.accel_test_ratio)),  # type: ignore[arg-type]
            accepted=dict(summary.accepted), rejected=dict(summary.rejected), resets=dict(summary.resets),
            active_anchors=int(summary.active_anchors),
            anchors=tuple(AnchorHealthRecord(int(a.index), bool(a.active), float(a.age_s), int(a.accepted),
                                             int(a.rejected), float(a.last_test_ratio))
                          for a in summary.anchors),
            flags=tuple(str(getattr(f, "value", f)) for f in summary.flags))


@dataclass(frozen=True, slots=True)
class RangeRecord:
    """``<p>/<v>/uwb/range`` (every range, ≤ 400 Hz): one UWB range and what the filter did with it. 40 bytes.

    Attributes
    ----------
    time_us : int — measurement time stamp, µs
    anchor_id : int — anchor index (0–65535)
    range_m : float — measured range, m
    innovation_m : float — ν = z − h(x̂), m (NaN if not computed)
    innovation_var_m2 : float — S = H P Hᵀ + R, m² (NaN if not computed)
    test_ratio : float — (ν²/S)/gate; > 1 rejected by the gate (NaN if not computed)
    accepted : bool — the update was applied
    reason : RangeReason — NONE when accepted
    """

    time_us: int
    anchor_id: int
    range_m: float
    innovation_m: float = _NAN
    innovation_var_m2: float = _NAN
    test_ratio: float = _NAN
    accepted: bool = False
    reason: RangeReason = RangeReason.NONE

    @property
    def nis(self) -> float:
        """ν²/S (NaN when S is not positive)."""
        s = self.innovation_var_m2
        return self.innovation_m ** 2 / s if s > 0.0 else _NAN


@dataclass(frozen=True, slots=True)
class TrajectoryRecord:
    """``<p>/<v>/traj/active`` (on change): the active trajectory segment, a quintic per axis. 184 bytes.

    ``p_k(τ) = Σ_{i=0..5} coeffs[k][i] τ^i`` for axis k ∈ (x, y, z) of W (ENU), τ = t − t_start in s,
    0 ≤ τ ≤ duration_s. A [P1] primitive (1.20) with α, β, γ and the initial state (p0, v0, a0) is
    ``(p0, v0, a0/2, γ/6, β/24, α/120)``. Coefficients are float64 (t⁵ terms cancel).

    Attributes
    ----------
    t_start_us : int — start of the segment, µs, on the filter clock
    duration_s : float — s
    coeffs : 3 × 6 floats — m/s^i
    yaw_rad : float — yaw setpoint of the segment (ENU, from east), NaN = not controlled
    segment_id : int — increases with every new segment of any plan (u32), detects replans
    segment_index, segment_count : int — position of the leg in its plan (u16)
    kind : TrajectoryKind
    """

    t_start_us: int
    duration_s: float
    coeffs: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
    yaw_rad: float = _NAN
    segment_id: int = 0
    segment_index: int = 0
    segment_count: int = 1
    kind: TrajectoryKind = TrajectoryKind.OTHER

    def evaluate(self, t_us: int) -> tuple[Vec3, Vec3, Vec3]:
        """(position m, velocity m/s, acceleration m/s²) in W at time `t_us` (τ clamped to the segment)."""
        tau = min(max((t_us - self.t_start_us) * 1e-6, 0.0), self.duration_s)
        p, v, a = [], [], []
        for c in self.coeffs:
            p.append(((((c[5] * tau + c[4]) * tau + c[3]) * tau + c[2]) * tau + c[1]) * tau + c[0])
            v.append((((5 * c[5] * tau + 4 * c[4]) * tau + 3 * c[3]) * tau + 2 * c[2]) * tau + c[1])
            a.append(((20 * c[5] * tau + 12 * c[4]) * tau + 6 * c[3]) * tau + 2 * c[2])
        return tuple(p), tuple(v), tuple(a)  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class SetpointRecord:
    """``<p>/<v>/traj/setpoint`` (50 Hz): the setpoint sent to the vehicle, frame W. 64 bytes."""

    time_us: int
    position_m: Vec3
    velocity_m_s: Vec3 = (0.0, 0.0, 0.0)
    acceleration_m_s2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = _NAN
    yaw_rate_rad_s: float = _NAN
    segment_id: int = 0


@dataclass(frozen=True, slots=True)
class FailsafeRecord:
    """``<p>/<v>/failsafe/state`` (on change, plus periodically): the supervisor's state. 40 bytes.

    Attributes
    ----------
    time_us : int — µs
    mode : FailsafeMode
    since_us : int — when the mode was entered, µs
    reason : FailsafeReason — why it was entered (NONE: never left NORMAL)
    controller : FailsafeController — what the runtime runs
    time_left_s : float — time to the end of a timed mode, s (inf otherwise)
    descent_accel_m_s2 : float — crash-landing descent acceleration, m/s² (0 otherwise)
    failed_propellers : frozenset of int — 0-based rotors handled by the relaxed-hover branch (0–7)
    motors_off : bool
    """

    time_us: int
    mode: FailsafeMode
    since_us: int
    reason: FailsafeReason = FailsafeReason.NONE
    controller: FailsafeController = FailsafeController.NORMAL
    time_left_s: float = math.inf
    descent_accel_m_s2: float = 0.0
    failed_propellers: frozenset[int] = frozenset()
    motors_off: bool = False


@dataclass(frozen=True, slots=True)
class VehicleRecord:
    """``<p>/<v>/vehicle/status`` (1–5 Hz and on change): what the companion knows of the vehicle. 40 bytes.

    Attributes
    ----------
    time_us : int — µs
    armed : bool
    custom_mode : int — PX4 HEARTBEAT custom_mode (u32; `px4_mode`)
    landed_state : LandedState
    link_state : LinkState
    system_status : int — MAV_STATE (u8)
    battery_voltage_v : float — V (NaN unknown)
    battery_remaining : float — fraction 0–1 (NaN unknown)
    heartbeat_age_s : float — time since the vehicle's last HEARTBEAT, s
    system_id : int — MAVLink system id of the vehicle (u8)
    """

    time_us: int
    armed: bool
    custom_mode: int
    landed_state: LandedState = LandedState.UNDEFINED
    link_state: LinkState = LinkState.UNKNOWN
    system_status: int = 0
    battery_voltage_v: float = _NAN
    battery_remaining: float = _NAN
    heartbeat_age_s: float = _NAN
    system_id: int = 1

    @property
    def px4_mode(self) -> str:
        return px4_mode_name(self.custom_mode)


@dataclass(frozen=True, slots=True)
class TaskStats:
    """One scheduler task in `SchedRecord` (44 bytes): rates in Hz, lateness in µs, cumulative counts."""

    name: str  #: ≤ 16 bytes UTF-8
    target_rate_hz: float
    rate_hz: float
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    runs: int = 0
    missed_deadlines: int = 0


@dataclass(frozen=True, slots=True)
class SchedRecord:
    """``<p>/<v>/sched/stats`` (1 Hz): per-task rate and lateness over ``window_s``. 24 + 44·n bytes."""

    time_us: int
    window_s: float
    tasks: tuple[TaskStats, ...] = ()


@dataclass(frozen=True, slots=True)
class EventRecord:
    """``<p>/<v>/log/event`` (as they happen): a flight-log event, STATUSTEXT-like. 20 + strings bytes."""

    time_us: int
    severity: Severity
    source: str  #: ≤ 32 bytes UTF-8, e.g. "failsafe", "link", "flight"
    text: str    #: ≤ 1024 bytes UTF-8


Record = (StateRecord | HealthRecord | RangeRecord | TrajectoryRecord | SetpointRecord | FailsafeRecord
          | VehicleRecord | SchedRecord | EventRecord)


# ---------------------------------------------------------------------------------------------------
# codec helpers
# ---------------------------------------------------------------------------------------------------

_FLT_MAX = 3.4028234663852886e38


def _f32(v: Any) -> Any:
    """Saturate a float that overflows binary32 to ±inf (a C cast); anything else unchanged."""
    if isinstance(v, float) or (hasattr(v, "__float__") and not isinstance(v, int)):
        f = float(v)
        if math.isfinite(f) and abs(f) > _FLT_MAX:
            # round-to-nearest: values within half an ulp above FLT_MAX still round down
            return math.copysign(_FLT_MAX if abs(f) < 3.4028235677973366e38 else math.inf, f)
        return f
    return v


def _pack(st: struct.Struct, what: str, rec: Any, values: tuple[Any, ...]) -> bytes:
    try:
        return st.pack(*values)
    except OverflowError:
        try:
            return st.pack(*map(_f32, values))
        except (struct.error, OverflowError, TypeError) as err:
            raise EncodeError(_diagnose(what, rec, err)) from None
    except (struct.error, TypeError) as err:
        raise EncodeError(_diagnose(what, rec, err)) from None


def _diagnose(what: str, rec: Any, err: Exception) -> str:
    """Name the field of `rec` that does not fit (slow path, only on failure)."""
    shapes = _SHAPES.get(type(rec), {})
    for f in dataclasses.fields(rec):
        v = getattr(rec, f.name)
        spec = shapes.get(f.name)
        if spec is None:
            continue
        kind, n = spec
        if n:
            try:
                vals = list(v)
            except TypeError:
                return f"{what}.{f.name} = {v!r}: expected {n} numbers"
            if len(vals) != n:
                return f"{what}.{f.name}: expected {n} numbers, got {len(vals)}"
        else:
            vals = [v]
        for x in vals:
            if kind == "f":
                try:
                    float(x)
                except (TypeError, ValueError):
                    return f"{what}.{f.name} = {v!r}: expected a number"
            else:
                lo, hi = kind
                try:
                    ok = lo <= operator.index(x) <= hi
                except TypeError:
                    ok = False
                if not ok:
                    return f"{what}.{f.name} = {x!r}: expected an integer in [{lo}, {hi}]"
    return f"{what}: cannot encode ({err})"


_U8, _U16, _U32R, _U64 = (0, 0xFF), (0, 0xFFFF), (0, _U32), (0, 0xFFFFFFFFFFFFFFFF)


def _as_bytes(payload: Any) -> bytes:
    if isinstance(payload, bytes):
        return payload
    if isinstance(payload, bytearray | memoryview):
        return bytes(payload)
    to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
    if callable(to_bytes):
        return bytes(to_bytes())
    raise DecodeError(f"payload of type {type(payload).__name__}: expected bytes")


def _header(payload: bytes, rtype: RecordType, topic: Topic, size: int, exact: bool = True) -> int:
    """Check the header against the expected type and size; return ``seq``."""
    n = len(payload)
    if n < HEADER.size:
        raise DecodeError(f"{topic.value}: payload of {n} bytes is shorter than the {HEADER.size}-byte "
                          "header")
    version, t, body_len, seq = HEADER.unpack_from(payload)
    if version != RECORD_VERSION:
        raise DecodeError(f"{topic.value}: record version {version} is not supported "
                          f"(this decoder reads version {RECORD_VERSION})")
    if t != rtype:
        try:
            other = RecordType(t).name.lower()
        except ValueError:
            other = "unknown"
        raise DecodeError(f"{topic.value}: payload holds record type {t} ({other}), expected {int(rtype)} "
                          f"({rtype.name.lower()})")
    if body_len != n - HEADER.size:
        what = "truncated" if body_len > n - HEADER.size else "trailing bytes"
        raise DecodeError(f"{topic.value}: header says {body_len} body bytes but the payload has "
                          f"{n - HEADER.size} ({what})")
    if exact and n != size:
        raise DecodeError(f"{topic.value}: payload is {n} bytes, expected {size} for version "
                          f"{RECORD_VERSION}")
    if not exact and n < size:
        raise DecodeError(f"{topic.value}: payload is {n} bytes, expected at least {size}")
    return seq


_BY_CODE: dict[type, dict[int, Any]] = {}


def _enum(cls: type[E], code: int, topic: Topic, what: str) -> E:
    table = _BY_CODE.get(cls)
    if table is None:
        table = _BY_CODE[cls] = {int(m): m for m in cls}
    m = table.get(code)
    if m is None:
        raise DecodeError(f"{topic.value}: {what} code {code} is not a {cls.__name__}")
    return m  # type: ignore[no-any-return]


_FLAGS: dict[int, StateFlag] = {}


def state_flag(v: int) -> StateFlag:
    """``StateFlag(v)`` from a cache of the values seen (an IntFlag construction is a Python-level enum call;
    the state flags are built at up to 500 Hz)."""
    f = _FLAGS.get(v)
    if f is None:
        if len(_FLAGS) > 4096:
            _FLAGS.clear()
        f = _FLAGS[v] = StateFlag(v)
    return f


_state_flag = state_flag


def _hdr(rtype: RecordType, size: int, seq: int) -> tuple[int, int, int, int]:
    return (RECORD_VERSION, int(rtype), size - HEADER.size, seq & _U32)


# ---------------------------------------------------------------------------------------------------
# est/state
# ---------------------------------------------------------------------------------------------------

_STATE = struct.Struct("<BBHIQ3f3f4f3f9fIBBBx")
assert _STATE.size == 112


def encode_state(rec: StateRecord, seq: int = 0) -> bytes:
    """`StateRecord` → 112 bytes (layout: docs/telemetry.md)."""
    return _pack(_STATE, "est/state", rec, (
        *_hdr(RecordType.STATE, _STATE.size, seq), rec.time_us, *rec.position_m, *rec.velocity_m_s,
        *rec.q_wxyz, *rec.omega_rad_s, *rec.cov_diag, int(rec.flags), rec.anchors_active, rec.phase,
        rec.mode))


def _decode_state(payload: bytes) -> tuple[int, StateRecord]:
    seq = _header(payload, RecordType.STATE, Topic.STATE, _STATE.size)
    v = _STATE.unpack(payload)
    return seq, StateRecord(
        v[4], v[5:8], v[8:11], v[11:15], v[15:18], v[18:27], _state_flag(v[27]), v[28],
        _enum(EstimatorPhase, v[29], Topic.STATE, "phase"), _enum(EstimatorMode, v[30], Topic.STATE, "mode"))


def decode_state(payload: bytes) -> StateRecord:
    return _decode_state(_as_bytes(payload))[1]


def state_record_from_estimate(est: Any, *, omega_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
                               flags: StateFlag | int = 0, anchors_active: int = 0,
                               mode: EstimatorMode | str = EstimatorMode.UNKNOWN) -> StateRecord:
    """Build a `StateRecord` from an estimator `Estimate` (read by attribute, nothing imported).

    Uses ``est.t_us``, ``est.pos_W_m``, ``est.vel_W_m_s``, ``est.q_WB``, the world-frame covariances
    ``est.pos_cov_W_m2``, ``est.vel_cov_W_m2_s2`` and ``est.att_cov_rad2`` (3 × 3, computed by the estimator)
    and ``est.phase``.
    """
    Pp, Pv, Pa = est.pos_cov_W_m2, est.vel_cov_W_m2_s2, est.att_cov_rad2
    phase = getattr(est, "phase", EstimatorPhase.UNINITIALISED)
    return StateRecord(
        time_us=int(est.t_us), position_m=_floats(est.pos_W_m),  # type: ignore[arg-type]
        velocity_m_s=_floats(est.vel_W_m_s),  # type: ignore[arg-type]
        q_wxyz=_floats(est.q_WB), omega_rad_s=_floats(omega_rad_s),  # type: ignore[arg-type]
        cov_diag=_diag3(Pp) + _diag3(Pv) + _diag3(Pa),
        flags=state_flag(int(flags)), anchors_active=int(anchors_active),
        phase=enum_from_name(EstimatorPhase, phase, EstimatorPhase.UNINITIALISED),
        mode=enum_from_name(EstimatorMode, mode, EstimatorMode.UNKNOWN))


def _floats(v: Any) -> tuple[float, ...]:
    """A vector as a tuple of Python floats (numpy's ``tolist`` when it has one: the same values, one call)."""
    if getattr(v, "ndim", 0) == 1 and v.dtype.kind == "f":
        return tuple(v.tolist())
    return tuple(map(float, v))


def _diag3(m: Any) -> tuple[float, float, float]:
    """The first three diagonal elements of a matrix (numpy array or nested sequences) as Python floats."""
    if getattr(m, "ndim", 0) == 2 and m.dtype.kind == "f":
        d = m.diagonal().tolist()
        return (d[0], d[1], d[2])
    return (float(m[0][0]), float(m[1][1]), float(m[2][2]))


# ---------------------------------------------------------------------------------------------------
# est/health (JSON)
# ---------------------------------------------------------------------------------------------------


def _jf(v: float) -> float | str:
    v = float(v)
    if math.isfinite(v):
        return v
    return "NaN" if math.isnan(v) else ("Infinity" if v > 0 else "-Infinity")


_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


class _J:
    """Typed reads from a decoded JSON object, raising `DecodeError` with the field's path."""

    def __init__(self, obj: Any, where: str) -> None:
        if not isinstance(obj, dict):
            raise DecodeError(f"{where}: expected a JSON object, got {type(obj).__name__}")
        self.obj, self.where = obj, where

    def _get(self, key: str) -> Any:
        try:
            return self.obj[key]
        except KeyError:
            raise DecodeError(f"{self.where}: missing field {key!r}") from None

    def float(self, key: str) -> float:
        return self._float(self._get(key), key)

    def _float(self, v: Any, key: str) -> float:
        if isinstance(v, bool):
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected a number")
        if isinstance(v, int | float):
            return float(v)
        if isinstance(v, str) and v in _NONFINITE:
            return _NONFINITE[v]
        raise DecodeError(f"{self.where}.{key} = {v!r}: expected a number or "
                          '"NaN"/"Infinity"/"-Infinity"')

    def vec3(self, key: str) -> Vec3:
        v = self._get(key)
        if not isinstance(v, list) or len(v) != 3:
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected a list of 3 numbers")
        return tuple(self._float(x, key) for x in v)  # type: ignore[return-value]

    def int(self, key: str) -> int:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected an integer")
        return v

    def bool(self, key: str) -> bool:
        v = self._get(key)
        if not isinstance(v, bool):
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected true or false")
        return v

    def str(self, key: str) -> str:
        v = self._get(key)
        if not isinstance(v, str):
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected a string")
        return v

    def counts(self, key: str) -> dict[str, int]:
        v = self._get(key)
        if not isinstance(v, dict) or not all(
                isinstance(c, int) and not isinstance(c, bool) for c in v.values()):
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected an object of integer counts")
        return dict(v)

    def list(self, key: str) -> list[Any]:
        v = self._get(key)
        if not isinstance(v, list):
            raise DecodeError(f"{self.where}.{key} = {v!r}: expected a list")
        return v


def encode_health(rec: HealthRecord, seq: int = 0) -> bytes:
    """`HealthRecord` → UTF-8 JSON (standard JSON; non-finite floats as strings)."""
    try:
        obj = {
            "v": RECORD_VERSION, "type": Topic.HEALTH.value, "seq": seq & _U32, "time_us": int(rec.time_us),
            "initialised": bool(rec.initialised), "healthy": bool(rec.healthy), "phase": str(rec.phase),
            "mode": str(rec.mode), "pos_std_m": [_jf(v) for v in _n(rec.pos_std_m, 3, "pos_std_m")],
            "vel_std_m_s": [_jf(v) for v in _n(rec.vel_std_m_s, 3, "vel_std_m_s")],
            "att_std_rad": [_jf(v) for v in _n(rec.att_std_rad, 3, "att_std_rad")],
            "range_test_ratio": _jf(rec.range_test_ratio), "range_nis_mean": _jf(rec.range_nis_mean),
            "accel_test_ratio": [_jf(v) for v in _n(rec.accel_test_ratio, 3, "accel_test_ratio")],
            "accepted": {str(k): int(c) for k, c in rec.accepted.items()},
            "rejected": {str(k): int(c) for k, c in rec.rejected.items()},
            "resets": {str(k): int(c) for k, c in rec.resets.items()},
            "active_anchors": int(rec.active_anchors),
            "anchors": [{"index": int(a.index), "active": bool(a.active), "age_s": _jf(a.age_s),
                         "accepted": int(a.accepted), "rejected": int(a.rejected),
                         "last_test_ratio": _jf(a.last_test_ratio)} for a in rec.anchors],
            "flags": [str(f) for f in rec.flags],
        }
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except EncodeError:
        raise
    except (TypeError, ValueError, AttributeError) as err:
        raise EncodeError(f"est/health: cannot encode ({err})") from None


def _n(v: Sequence[float], n: int, name: str) -> Sequence[float]:
    if len(v) != n:
        raise EncodeError(f"est/health.{name}: expected {n} numbers, got {len(v)}")
    return v


def _decode_health(payload: bytes) -> tuple[int, HealthRecord]:
    where = Topic.HEALTH.value
    if payload[:1] != b"{":
        if len(payload) >= HEADER.size and payload[0] == RECORD_VERSION:
            raise DecodeError(f"{where}: payload looks like a binary record, expected JSON")
        raise DecodeError(f"{where}: payload of {len(payload)} bytes is not a JSON object")
    try:
        obj = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DecodeError(f"{where}: not valid JSON ({err})") from None
    j = _J(obj, where)
    v = j.int("v")
    if v != RECORD_VERSION:
        raise DecodeError(f"{where}: record version {v} is not supported (this decoder reads version "
                          f"{RECORD_VERSION})")
    if j.str("type") != where:
        raise DecodeError(f"{where}: JSON holds type {obj['type']!r}, expected {where!r}")
    anchors = []
    for i, a in enumerate(j.list("anchors")):
        ja = _J(a, f"{where}.anchors[{i}]")
        anchors.append(AnchorHealthRecord(ja.int("index"), ja.bool("active"), ja.float("age_s"),
                                          ja.int("accepted"), ja.int("rejected"),
                                          ja.float("last_test_ratio")))
    flags = j.list("flags")
    if not all(isinstance(f, str) for f in flags):
        raise DecodeError(f"{where}.flags = {flags!r}: expected a list of strings")
    seq = j.int("seq")
    return seq, HealthRecord(
        time_us=j.int("time_us"), initialised=j.bool("initialised"), healthy=j.bool("healthy"),
        phase=j.str("phase"), mode=j.str("mode"), pos_std_m=j.vec3("pos_std_m"),
        vel_std_m_s=j.vec3("vel_std_m_s"), att_std_rad=j.vec3("att_std_rad"),
        range_test_ratio=j.float("range_test_ratio"), range_nis_mean=j.float("range_nis_mean"),
        accel_test_ratio=j.vec3("accel_test_ratio"), accepted=j.counts("accepted"),
        rejected=j.counts("rejected"), resets=j.counts("resets"), active_anchors=j.int("active_anchors"),
        anchors=tuple(anchors), flags=tuple(flags))


def decode_health(payload: bytes) -> HealthRecord:
    return _decode_health(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# uwb/range
# ---------------------------------------------------------------------------------------------------

_RANGE = struct.Struct("<BBHIQffffHBB4x")
assert _RANGE.size == 40


def encode_range(rec: RangeRecord, seq: int = 0) -> bytes:
    """`RangeRecord` → 40 bytes."""
    return _pack(_RANGE, "uwb/range", rec, (
        *_hdr(RecordType.RANGE, _RANGE.size, seq), rec.time_us, rec.range_m, rec.innovation_m,
        rec.innovation_var_m2, rec.test_ratio, rec.anchor_id, 1 if rec.accepted else 0, rec.reason))


def _decode_range(payload: bytes) -> tuple[int, RangeRecord]:
    seq = _header(payload, RecordType.RANGE, Topic.RANGE, _RANGE.size)
    v = _RANGE.unpack(payload)
    if v[10] & ~1:
        raise DecodeError(f"uwb/range: flags byte {v[10]:#04x} has reserved bits set")
    return seq, RangeRecord(v[4], v[9], v[5], v[6], v[7], v[8], bool(v[10]),
                            _enum(RangeReason, v[11], Topic.RANGE, "reason"))


def decode_range(payload: bytes) -> RangeRecord:
    return _decode_range(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# traj/active
# ---------------------------------------------------------------------------------------------------

_TRAJ = struct.Struct("<BBHIQd18dfIHHB3x")
assert _TRAJ.size == 184


def encode_trajectory(rec: TrajectoryRecord, seq: int = 0) -> bytes:
    """`TrajectoryRecord` → 184 bytes."""
    if len(rec.coeffs) != 3 or any(len(c) != 6 for c in rec.coeffs):
        raise EncodeError("traj/active.coeffs: expected 3 axes x 6 coefficients")
    return _pack(_TRAJ, "traj/active", rec, (
        *_hdr(RecordType.TRAJECTORY, _TRAJ.size, seq), rec.t_start_us, rec.duration_s, *rec.coeffs[0],
        *rec.coeffs[1], *rec.coeffs[2], rec.yaw_rad, rec.segment_id, rec.segment_index, rec.segment_count,
        rec.kind))


def _decode_trajectory(payload: bytes) -> tuple[int, TrajectoryRecord]:
    seq = _header(payload, RecordType.TRAJECTORY, Topic.TRAJECTORY, _TRAJ.size)
    v = _TRAJ.unpack(payload)
    return seq, TrajectoryRecord(v[4], v[5], (v[6:12], v[12:18], v[18:24]), v[24], v[25], v[26], v[27],
                                 _enum(TrajectoryKind, v[28], Topic.TRAJECTORY, "kind"))


def decode_trajectory(payload: bytes) -> TrajectoryRecord:
    return _decode_trajectory(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# traj/setpoint
# ---------------------------------------------------------------------------------------------------

_SETPOINT = struct.Struct("<BBHIQ3f3f3fffI")
assert _SETPOINT.size == 64


def encode_setpoint(rec: SetpointRecord, seq: int = 0) -> bytes:
    """`SetpointRecord` → 64 bytes."""
    return _pack(_SETPOINT, "traj/setpoint", rec, (
        *_hdr(RecordType.SETPOINT, _SETPOINT.size, seq), rec.time_us, *rec.position_m, *rec.velocity_m_s,
        *rec.acceleration_m_s2, rec.yaw_rad, rec.yaw_rate_rad_s, rec.segment_id))


def _decode_setpoint(payload: bytes) -> tuple[int, SetpointRecord]:
    seq = _header(payload, RecordType.SETPOINT, Topic.SETPOINT, _SETPOINT.size)
    v = _SETPOINT.unpack(payload)
    return seq, SetpointRecord(v[4], v[5:8], v[8:11], v[11:14], v[14], v[15], v[16])


def decode_setpoint(payload: bytes) -> SetpointRecord:
    return _decode_setpoint(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# failsafe/state
# ---------------------------------------------------------------------------------------------------

_FAILSAFE = struct.Struct("<BBHIQQffBBBBB3x")
assert _FAILSAFE.size == 40


def _mask(props: frozenset[int]) -> int:
    m = 0
    for p in props:
        if not isinstance(p, int) or not 0 <= p <= 7:
            raise EncodeError(f"failsafe/state.failed_propellers: rotor index {p!r} not in [0, 7]")
        m |= 1 << p
    return m


def encode_failsafe(rec: FailsafeRecord, seq: int = 0) -> bytes:
    """`FailsafeRecord` → 40 bytes."""
    return _pack(_FAILSAFE, "failsafe/state", rec, (
        *_hdr(RecordType.FAILSAFE, _FAILSAFE.size, seq), rec.time_us, rec.since_us, rec.time_left_s,
        rec.descent_accel_m_s2, rec.mode, rec.controller, rec.reason, _mask(rec.failed_propellers),
        1 if rec.motors_off else 0))


def _decode_failsafe(payload: bytes) -> tuple[int, FailsafeRecord]:
    t = Topic.FAILSAFE
    seq = _header(payload, RecordType.FAILSAFE, t, _FAILSAFE.size)
    v = _FAILSAFE.unpack(payload)
    if v[12] & ~1:
        raise DecodeError(f"failsafe/state: flags byte {v[12]:#04x} has reserved bits set")
    props = frozenset(i for i in range(8) if v[11] >> i & 1)
    return seq, FailsafeRecord(
        v[4], _enum(FailsafeMode, v[8], t, "mode"), v[5], _enum(FailsafeReason, v[10], t, "reason"),
        _enum(FailsafeController, v[9], t, "controller"), v[6], v[7], props, bool(v[12]))


def decode_failsafe(payload: bytes) -> FailsafeRecord:
    return _decode_failsafe(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# vehicle/status
# ---------------------------------------------------------------------------------------------------

_VEHICLE = struct.Struct("<BBHIQIfffBBBBB3x")
assert _VEHICLE.size == 40


def encode_vehicle(rec: VehicleRecord, seq: int = 0) -> bytes:
    """`VehicleRecord` → 40 bytes."""
    return _pack(_VEHICLE, "vehicle/status", rec, (
        *_hdr(RecordType.VEHICLE, _VEHICLE.size, seq), rec.time_us, rec.custom_mode, rec.battery_voltage_v,
        rec.battery_remaining, rec.heartbeat_age_s, 1 if rec.armed else 0, rec.landed_state, rec.link_state,
        rec.system_status, rec.system_id))


def _decode_vehicle(payload: bytes) -> tuple[int, VehicleRecord]:
    t = Topic.VEHICLE
    seq = _header(payload, RecordType.VEHICLE, t, _VEHICLE.size)
    v = _VEHICLE.unpack(payload)
    if v[9] & ~1:
        raise DecodeError(f"vehicle/status: flags byte {v[9]:#04x} has reserved bits set")
    return seq, VehicleRecord(v[4], bool(v[9]), v[5], _enum(LandedState, v[10], t, "landed_state"),
                              _enum(LinkState, v[11], t, "link_state"), v[12], v[6], v[7], v[8], v[13])


def decode_vehicle(payload: bytes) -> VehicleRecord:
    return _decode_vehicle(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# sched/stats
# ---------------------------------------------------------------------------------------------------

_SCHED = struct.Struct("<BBHIQfH2x")
_TASK = struct.Struct("<16s5f2I")
assert _SCHED.size == 24 and _TASK.size == 44
#: At most this many tasks per `SchedRecord`.
MAX_TASKS = 64


def encode_sched(rec: SchedRecord, seq: int = 0) -> bytes:
    """`SchedRecord` → 24 + 44·n bytes (n ≤ 64)."""
    n = len(rec.tasks)
    if n > MAX_TASKS:
        raise EncodeError(f"sched/stats.tasks: {n} tasks, at most {MAX_TASKS}")
    size = _SCHED.size + n * _TASK.size
    parts = [_pack(_SCHED, "sched/stats", rec, (*_hdr(RecordType.SCHED, size, seq), rec.time_us,
                                                rec.window_s, n))]
    for i, t in enumerate(rec.tasks):
        name = t.name.encode("utf-8")
        if len(name) > 16 or b"\0" in name:
            raise EncodeError(f"sched/stats.tasks[{i}].name = {t.name!r}: expected at most 16 bytes of "
                              "UTF-8, no NUL")
        parts.append(_pack(_TASK, f"sched/stats.tasks[{i}]", t, (
            name, t.target_rate_hz, t.rate_hz, t.lateness_p50_us, t.lateness_p99_us, t.lateness_max_us,
            t.runs, t.missed_deadlines)))
    return b"".join(parts)


def _decode_sched(payload: bytes) -> tuple[int, SchedRecord]:
    t = Topic.SCHED
    seq = _header(payload, RecordType.SCHED, t, _SCHED.size, exact=False)
    v = _SCHED.unpack_from(payload)
    n = v[6]
    if n > MAX_TASKS:
        raise DecodeError(f"sched/stats: {n} tasks, at most {MAX_TASKS}")
    if len(payload) != _SCHED.size + n * _TASK.size:
        raise DecodeError(f"sched/stats: payload is {len(payload)} bytes, expected {_SCHED.size} + 44 x {n}"
                          f" = {_SCHED.size + n * _TASK.size}")
    tasks = []
    for i in range(n):
        e = _TASK.unpack_from(payload, _SCHED.size + i * _TASK.size)
        raw = e[0]
        name_b = raw.rstrip(b"\0")
        if b"\0" in name_b:
            raise DecodeError(f"sched/stats: task {i} name has a NUL inside")
        try:
            name = name_b.decode("utf-8")
        except UnicodeDecodeError:
            raise DecodeError(f"sched/stats: task {i} name is not UTF-8") from None
        tasks.append(TaskStats(name, *e[1:6], e[6], e[7]))
    return seq, SchedRecord(v[4], v[5], tuple(tasks))


def decode_sched(payload: bytes) -> SchedRecord:
    return _decode_sched(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# log/event
# ---------------------------------------------------------------------------------------------------

_EVENT = struct.Struct("<BBHIQBBH")
assert _EVENT.size == 20
MAX_SOURCE_BYTES = 32
MAX_TEXT_BYTES = 1024


def encode_event(rec: EventRecord, seq: int = 0) -> bytes:
    """`EventRecord` → 20 + len(source) + len(text) bytes (UTF-8; source ≤ 32, text ≤ 1024 bytes)."""
    src = str(rec.source).encode("utf-8")
    txt = str(rec.text).encode("utf-8")
    if len(src) > MAX_SOURCE_BYTES:
        raise EncodeError(f"log/event.source = {rec.source!r}: at most {MAX_SOURCE_BYTES} bytes of UTF-8")
    if len(txt) > MAX_TEXT_BYTES:
        raise EncodeError(f"log/event.text: {len(txt)} bytes, at most {MAX_TEXT_BYTES} bytes of UTF-8")
    size = _EVENT.size + len(src) + len(txt)
    head = _pack(_EVENT, "log/event", rec, (*_hdr(RecordType.EVENT, size, seq), rec.time_us, rec.severity,
                                            len(src), len(txt)))
    return head + src + txt


def _decode_event(payload: bytes) -> tuple[int, EventRecord]:
    t = Topic.EVENT
    seq = _header(payload, RecordType.EVENT, t, _EVENT.size, exact=False)
    v = _EVENT.unpack_from(payload)
    ns, nt = v[6], v[7]
    if len(payload) != _EVENT.size + ns + nt:
        raise DecodeError(f"log/event: payload is {len(payload)} bytes, expected {_EVENT.size} + {ns} + {nt}")
    try:
        src = payload[_EVENT.size:_EVENT.size + ns].decode("utf-8")
        txt = payload[_EVENT.size + ns:].decode("utf-8")
    except UnicodeDecodeError:
        raise DecodeError("log/event: source or text is not UTF-8") from None
    return seq, EventRecord(v[4], _enum(Severity, v[5], t, "severity"), src, txt)


def decode_event(payload: bytes) -> EventRecord:
    return _decode_event(_as_bytes(payload))[1]


# ---------------------------------------------------------------------------------------------------
# dispatch
# ---------------------------------------------------------------------------------------------------

_ENCODERS: dict[type, tuple[Topic, Any]] = {
    StateRecord: (Topic.STATE, encode_state),
    HealthRecord: (Topic.HEALTH, encode_health),
    RangeRecord: (Topic.RANGE, encode_range),
    TrajectoryRecord: (Topic.TRAJECTORY, encode_trajectory),
    SetpointRecord: (Topic.SETPOINT, encode_setpoint),
    FailsafeRecord: (Topic.FAILSAFE, encode_failsafe),
    VehicleRecord: (Topic.VEHICLE, encode_vehicle),
    SchedRecord: (Topic.SCHED, encode_sched),
    EventRecord: (Topic.EVENT, encode_event),
}

_DECODERS: dict[Topic, Any] = {
    Topic.STATE: _decode_state,
    Topic.HEALTH: _decode_health,
    Topic.RANGE: _decode_range,
    Topic.TRAJECTORY: _decode_trajectory,
    Topic.SETPOINT: _decode_setpoint,
    Topic.FAILSAFE: _decode_failsafe,
    Topic.VEHICLE: _decode_vehicle,
    Topic.SCHED: _decode_sched,
    Topic.EVENT: _decode_event,
}

#: The encoding each publisher declares (zenoh ``Encoding`` string, ``type/subtype;schema``).
ENCODING: dict[Topic, str] = {
    t: ("application/json" if t is Topic.HEALTH else "application/octet-stream")
    + f";uwb.{t.value.replace('/', '.')}.v{RECORD_VERSION}"
    for t in Topic
}

#: Size in bytes of the fixed-size records (the variable ones give their fixed part).
RECORD_SIZE: dict[Topic, int] = {
    Topic.STATE: _STATE.size, Topic.RANGE: _RANGE.size, Topic.TRAJECTORY: _TRAJ.size,
    Topic.SETPOINT: _SETPOINT.size, Topic.FAILSAFE: _FAILSAFE.size, Topic.VEHICLE: _VEHICLE.size,
    Topic.SCHED: _SCHED.size, Topic.EVENT: _EVENT.size,
}


def topic_of(rec: Record) -> Topic:
    """The topic a record is published on."""
    try:
        return _ENCODERS[type(rec)][0]
    except KeyError:
        raise EncodeError(f"{type(rec).__name__} is not a telemetry record") from None


def encode(rec: Record, seq: int = 0) -> bytes:
    """Encode any record (the topic follows from its type)."""
    try:
        fn = _ENCODERS[type(rec)][1]
    except KeyError:
        raise EncodeError(f"{type(rec).__name__} is not a telemetry record") from None
    return fn(rec, seq)


def decode_payload(topic: Topic | str, payload: Any) -> tuple[int, Record]:
    """``(seq, record)`` of a payload known to belong to `topic`."""
    fn = _DECODERS.get(topic)  # type: ignore[call-overload]
    if fn is None:
        try:
            topic = Topic(topic)
        except ValueError:
            raise DecodeError(f"{topic!r} is not a telemetry topic") from None
        fn = _DECODERS[topic]
    try:
        return fn(_as_bytes(payload))  # type: ignore[no-any-return]
    except DecodeError:
        raise
    except (struct.error, ValueError, TypeError, IndexError, KeyError, OverflowError, RecursionError) as err:
        # defensive: every expected failure is checked above; anything else still becomes a DecodeError
        name = Topic(topic).value
        raise DecodeError(f"{name}: undecodable payload ({type(err).__name__}: {err})") from None


def decode(key: Any, payload: Any) -> Decoded:
    """Decode a sample of any telemetry key, e.g. ``decode("uwb/1/est/state", payload)``.

    Returns `Decoded` (prefix, vehicle, topic, seq, record). Raises `DecodeError` for an unknown key,
    a payload of another record type, version or size.
    """
    k = key if isinstance(key, str) else str(key)
    hit = _KEYS.get(k)
    if hit is None:
        try:
            parts = parse_key(k)
        except KeyExprError as err:
            raise DecodeError(str(err)) from None
        if parts.topic is None:
            raise DecodeError(f"key {k!r}: {parts.suffix!r} is not a record topic")
        if len(_KEYS) > 1024:
            _KEYS.clear()
        hit = _KEYS[k] = (parts.prefix, parts.vehicle, parts.topic)
    prefix, vehicle, topic = hit
    seq, rec = decode_payload(topic, payload)
    return Decoded(prefix, vehicle, topic, seq, rec)


_KEYS: dict[str, tuple[str, str, Topic]] = {}


def peek_header(payload: Any) -> Header:
    """The binary header of a payload (no checks beyond its length)."""
    b = _as_bytes(payload)
    if len(b) < HEADER.size:
        raise DecodeError(f"payload of {len(b)} bytes is shorter than the {HEADER.size}-byte header")
    return Header(*HEADER.unpack_from(b))


# ---------------------------------------------------------------------------------------------------
# JSON view of records (status snapshots, monitor --json)
# ---------------------------------------------------------------------------------------------------


def record_to_dict(rec: Any) -> Any:
    """JSON-safe view of a record: enums by lower-case name, flags as a list of names, tuples as lists,
    non-finite floats as ``"NaN"``/``"Infinity"``/``"-Infinity"``."""
    if isinstance(rec, IntFlag):
        return [m.name.lower() for m in type(rec) if m in rec and m.value]
    if isinstance(rec, Enum):
        return rec.name.lower()
    if isinstance(rec, bool) or isinstance(rec, int) or isinstance(rec, str) or rec is None:
        return rec
    if isinstance(rec, float):
        return _jf(rec)
    if dataclasses.is_dataclass(rec):
        return {f.name: record_to_dict(getattr(rec, f.name)) for f in dataclasses.fields(rec)}
    if isinstance(rec, Mapping):
        return {str(k): record_to_dict(v) for k, v in rec.items()}
    if isinstance(rec, frozenset | set):
        return sorted(record_to_dict(v) for v in rec)
    if isinstance(rec, tuple | list):
        return [record_to_dict(v) for v in rec]
    return str(rec)


# field -> ("f", n) for floats (n = 0 scalar) or ((lo, hi), n) for integers: used by `_diagnose`
_SHAPES: dict[type, dict[str, tuple[Any, int]]] = {
    StateRecord: {"time_us": (_U64, 0), "position_m": ("f", 3), "velocity_m_s": ("f", 3), "q_wxyz": ("f", 4),
                  "omega_rad_s": ("f", 3), "cov_diag": ("f", 9), "flags": (_U32R, 0),
                  "anchors_active": (_U8, 0), "phase": (_U8, 0), "mode": (_U8, 0)},
    RangeRecord: {"time_us": (_U64, 0), "anchor_id": (_U16, 0), "range_m": ("f", 0), "innovation_m": ("f", 0),
                  "innovation_var_m2": ("f", 0), "test_ratio": ("f", 0), "reason": (_U8, 0)},
    TrajectoryRecord: {"t_start_us": (_U64, 0), "duration_s": ("f", 0), "yaw_rad": ("f", 0),
                       "segment_id": (_U32R, 0), "segment_index": (_U16, 0), "segment_count": (_U16, 0),
                       "kind": (_U8, 0)},
    SetpointRecord: {"time_us": (_U64, 0), "position_m": ("f", 3), "velocity_m_s": ("f", 3),
                     "acceleration_m_s2": ("f", 3), "yaw_rad": ("f", 0), "yaw_rate_rad_s": ("f", 0),
                     "segment_id": (_U32R, 0)},
    FailsafeRecord: {"time_us": (_U64, 0), "since_us": (_U64, 0), "time_left_s": ("f", 0),
                     "descent_accel_m_s2": ("f", 0), "mode": (_U8, 0), "controller": (_U8, 0),
                     "reason": (_U8, 0)},
    VehicleRecord: {"time_us": (_U64, 0), "custom_mode": (_U32R, 0), "battery_voltage_v": ("f", 0),
                    "battery_remaining": ("f", 0), "heartbeat_age_s": ("f", 0), "landed_state": (_U8, 0),
                    "link_state": (_U8, 0), "system_status": (_U8, 0), "system_id": (_U8, 0)},
    SchedRecord: {"time_us": (_U64, 0), "window_s": ("f", 0)},
    TaskStats: {"target_rate_hz": ("f", 0), "rate_hz": ("f", 0), "lateness_p50_us": ("f", 0),
                "lateness_p99_us": ("f", 0), "lateness_max_us": ("f", 0), "runs": (_U32R, 0),
                "missed_deadlines": (_U32R, 0)},
    EventRecord: {"time_us": (_U64, 0), "severity": (_U8, 0)},
}
