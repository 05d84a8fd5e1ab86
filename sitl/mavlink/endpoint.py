"""``MavlinkEndpoint``: codec + microservices + streams of one emulated PX4 vehicle (sans-I/O, no clock).

Usage (the transport calls these; ``now_us`` is vehicle time in integer µs)::

    ep = MavlinkEndpoint(vehicle, ParameterTable.load(system_id=1))
    replies = ep.on_bytes("onboard", datagram, now_us)     # -> [(link, frame_bytes), ...]  (ACKs etc.)
    frames = ep.on_tick(now_us)                            # -> [(link, frame_bytes), ...]  (streams, retries)
    ep.send_uwb_range(anchor_id=2, range_m=3.1, time_us=now_us)   # queued for the next on_tick
    status = ep.gcs_link_status(now_us)                    # heartbeats per link, for link-loss failsafes

Links are named; their kind (``"onboard"`` or ``"gcs"``) selects PX4's stream set and default rates. Incoming
messages are routed to the command, parameter and mission services, setpoints and external vision are converted
to project frames and handed to :class:`VehicleCommands`; PING and TIMESYNC are answered here.
STATUSTEXT goes only to links with a current GCS heartbeat (PX4 behaviour, capture §6), unless
``statustext_requires_gcs=False``.

MAVLink 2 signing (mavlink.io "Message signing"; stricter than PX4 v1.16, as ArduPilot): with a key every frame
sent is signed and every unsigned frame received is refused (counted per link, :meth:`signing_report`) except
RADIO_STATUS, ADSB_VEHICLE and COLLISION. SETUP_SIGNING is honoured only on the links in
``setup_signing_links`` (default the GCS link; once signing is on it must itself be signed): it sets the key
(all zeros: signing off) and moves the timestamp forward to its ``initial_timestamp``. The signing timestamp
only moves forward: own sends (+1 tick), accepted incoming frames, :meth:`set_signing_time` (the shell's wall
clock). A ``signing_store`` (``save(key, timestamp)``) is given a timestamp *reserved ahead* of the one in use
(``SIGNING_RESERVE_TICKS``) whenever the one in use comes within ``SIGNING_RENEW_TICKS`` of the last reservation,
and on every key change, so a restarted vehicle that starts at the saved value never reuses a timestamp.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from sitl.mavlink.commands import CommandService
from sitl.mavlink.log_service import LogService
from sitl.mavlink.mission import MissionService
from sitl.mavlink.outbox import Out
from sitl.mavlink.params import ParameterTable, ParamService
from sitl.mavlink.protocol import constants as C
from sitl.mavlink.streams import (
    ACTUATOR_STREAMS,
    GCS,
    ID_BY_NAME,
    IMU_STREAMS,
    NAME_BY_ID,
    ONBOARD,
    BuildContext,
    LinkStreams,
    actuator_stream_payloads,
    build,
    build_payloads,
    imu_stream_payloads,
    payload_packer,
)
from sitl.mavlink.vehicle_interface import (
    NAN3,
    AttitudeTarget,
    CommandResult,
    ExternalVisionSample,
    GcsLinkStatus,
    ImuSample,
    LinkHeartbeat,
    ManualControlInput,
    MotorThrustSetpoint,
    PositionTarget,
    VehicleCommands,
    VehicleSnapshot,
)
from uwbproto import frames
from uwbproto import mavlink as M
from uwbproto.dialect import uwb as d
from uwbproto.framing import FrameEncoder, MessageParser, Received, SigningState
from uwbproto.mavlink import MavResult

log = logging.getLogger("sitl.mavlink")

DEFAULT_LINKS: Mapping[str, str] = {"onboard": ONBOARD, "gcs": GCS}
#: MISSION_ITEM_REACHED is sent when an item is reached and then re-sent this many times, once a second
#: (PX4 v1.16 ``MavlinkMissionManager``: 11 copies at ~1 Hz seen on the wire)
REACHED_REPEATS = 10
REACHED_REPEAT_INTERVAL_US = 1_000_000
_MISSION_ERROR_ANSWERED = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                                     "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL"})
Datagram = tuple[str, bytes]
#: a saved signing timestamp is this far ahead of the one in use (10 µs ticks: 10 s) and renewed when the one in
#: use comes within SIGNING_RENEW_TICKS of it; well inside the 60 s a new stream may lag (SIGNING_NEW_STREAM_WINDOW)
SIGNING_RESERVE_TICKS = 1_000_000
SIGNING_RENEW_TICKS = 500_000


class SigningStore(Protocol):
    """Where the shell persists the signing key and the reserved timestamp (e.g. a state file)."""

    def save(self, key: bytes | None, timestamp: int) -> None: ...

_POS_IGNORE = (0x1, 0x2, 0x4)
_VEL_IGNORE = (0x8, 0x10, 0x20)
_ACC_IGNORE = (0x40, 0x80, 0x100)
_FORCE_SET = 0x200
_YAW_IGNORE = 0x400
_YAW_RATE_IGNORE = 0x800
_LOCAL_FRAMES = {1: "local", 7: "local_offset", 8: "body", 9: "body"}


@dataclass(slots=True)
class _LinkState:
    name: str
    kind: str
    streams: LinkStreams
    parser: MessageParser
    encoders: dict[int, FrameEncoder] = field(default_factory=dict)
    last_gcs_heartbeat_us: int | None = None
    last_any_heartbeat_us: int | None = None
    #: the streams' framer (the autopilot component's encoder, typed or bytes) and the ``typed_links`` it is for
    stream_framer: tuple[frozenset[str], Any] | None = None


@dataclass(slots=True)
class EndpointStats:
    received: int = 0
    sent: int = 0
    unhandled: int = 0  # messages nobody handles, or whose handling raised: counted, never fatal
    handler_errors: int = 0  # messages whose handler raised (answered with an error where the protocol has one)
    last_error: str = ""  # what the last failing handler raised, for diagnosis
    setup_signing_accepted: int = 0
    setup_signing_refused: int = 0  # SETUP_SIGNING on a link not allowed to set keys (or not for us)
    dropped_before_start: int = 0  # datagrams that arrived before the MAVLink module started (``start_us``)


class MavlinkEndpoint:
    """The MAVLink side of one vehicle.

    Parameters
    ----------
    vehicle : VehicleCommands — the flight stack (commands, setpoints, snapshots)
    params : ParameterTable — shared with the flight stack; MAV_SYS_ID gives the system id
    links : mapping link name -> kind (``"onboard"`` / ``"gcs"``), default PX4 SITL's two links
    signing_key : 32-byte MAVLink 2 signing key or None; when set, unsigned frames are refused (PX4's exceptions)
    signing_initial_timestamp : signing clock seed in 10 µs ticks since 2015 (the shell passes the larger of
        wall time and the stored reservation)
    signing_store : persists key changes and timestamp reservations (see the module docstring), or None
    setup_signing_links : links on which SETUP_SIGNING may set the key (default: the GCS link only)
    unix_epoch_offset_us : SYSTEM_TIME offset (unix µs at vehicle time 0), 0 = unknown
    extra_rates_hz : per-link-kind extra default streams, e.g. ``{"onboard": {"HIL_STATE_QUATERNION": 25}}``
    start_us : when the MAVLink module starts (PX4 v1.16 SITL: ≈ 1.4 s after boot, ``sitl.fc.boot``): nothing is
        sent before it, and what arrives before it is dropped (counted), as no PX4 module listens yet
    """

    def __init__(self, vehicle: VehicleCommands, params: ParameterTable, *,
                 links: Mapping[str, str] = DEFAULT_LINKS, signing_key: bytes | None = None,
                 signing_initial_timestamp: int = 0, unix_epoch_offset_us: int = 0,
                 extra_rates_hz: Mapping[str, Mapping[str, float]] | None = None,
                 statustext_requires_gcs: bool = True, signing_store: SigningStore | None = None,
                 setup_signing_links: Collection[str] = ("gcs",),
                 second_ack_delay_us: int = C.DO_SET_MODE_SECOND_ACK_DELAY_US,
                 start_us: int = 0) -> None:
        self.vehicle = vehicle
        self.params = params
        self.start_us = int(start_us)
        self.system_id = params.get_int("MAV_SYS_ID")
        self.component_id = M.AUTOPILOT_COMPONENT_ID
        self.signing = (SigningState(signing_key, timestamp=signing_initial_timestamp)
                        if signing_key is not None else None)
        self.signing_store = signing_store
        self.setup_signing_links = frozenset(setup_signing_links)
        self._signing_timestamp = signing_initial_timestamp  # kept while signing is off (SETUP_SIGNING resumes)
        self._signing_reserved = -1
        self._signing_dirty = signing_store is not None
        extra = extra_rates_hz or {}
        self.links: dict[str, _LinkState] = {
            name: _LinkState(name, kind, LinkStreams(kind, start_us, extra_rates_hz=dict(extra.get(kind, {}))),
                             MessageParser(self.signing))
            for name, kind in links.items()}
        self.ctx = BuildContext(self.system_id, mav_type=params.get_int("MAV_TYPE"),
                                unix_epoch_offset_us=unix_epoch_offset_us)
        self.commands = CommandService(vehicle, self, self.system_id, self.component_id,
                                       second_ack_delay_us=second_ack_delay_us)
        self.param_service = ParamService(params, self.system_id, self.component_id, tuple(self.links))
        self.mission = MissionService(self.system_id, self.component_id, vehicle)
        self.log_service = LogService(self.system_id, self.component_id)  # the shell sets its store
        # whether a service may have work (the four ``busy`` checks are due): a service only becomes busy by what
        # arrives (on_bytes), a command completed later (complete_command) or a parameter changed locally (its
        # broadcast); the tick clears the flag once every service reports idle
        self._services_dirty = True
        params.subscribe(self._mark_services)
        self.statustext_requires_gcs = statustext_requires_gcs
        # a link counts as GCS-connected until this long after its last GCS heartbeat (PX4: 2.5 s; a launcher
        # running faster than real time scales it, as PX4's SITL scripts scale the link-loss parameters)
        self.gcs_heartbeat_timeout_us = C.GCS_HEARTBEAT_TIMEOUT_US
        self.stats = EndpointStats()
        self._queued: list[Out] = []
        self._last_statustext_seq = -1
        self._statustext_id = 0
        self._last_reached_count = 0
        self._reached_seq = -1
        self._reached_repeats_left = 0
        self._reached_next_us = 0
        self._last_offboard_us: int | None = None
        self._last_snapshot: VehicleSnapshot | None = None
        self._uwb_seq = 0
        #: links whose output is handed over as ``uwbproto.framing.Frame`` records instead of bytes (set by the
        #: in-memory transport for a typed pipe; the frames are what a parser would return for the bytes)
        self.typed_links: frozenset[str] = frozenset()
        #: links with nothing attached (set by the in-memory transport for a link it has no pipe for): their
        #: output would be dropped, so it is not built. Their stream schedules still advance (a link attached
        #: later starts in phase) and their PING builds still count (the PING sequence of the other links is
        #: unchanged), but their streams take no snapshot and no STATUSTEXT is framed for them
        self.detached_links: frozenset[str] = frozenset()
        self._link_list = list(self.links.values())
        self._onboard_names = [n for n, lk in self.links.items() if lk.kind == ONBOARD]
        self._has_news = getattr(vehicle, "has_news", None)
        #: optional ``imu_sample(now_us)``: the IMU sample a snapshot would carry (IMU-only steps take no snapshot)
        self._imu_of = getattr(vehicle, "imu_sample", None)
        #: optional ``actuator_state(now_us)``: (armed, actuator outputs) as a snapshot would carry them; with it
        #: (and ``imu_sample``) steps where only HIGHRES_IMU and SERVO_OUTPUT_RAW are due take no snapshot either
        self._actuators_of = getattr(vehicle, "actuator_state", None)
        self._light = IMU_STREAMS | ACTUATOR_STREAMS if self._actuators_of is not None else IMU_STREAMS
        #: the last step took no snapshot where one was taken before the actuator streams were light: a setpoint
        #: arriving next that reads no snapshot value takes none (`_current`), as it then used that snapshot
        self._snapshot_skipped = False
        #: a snapshot was taken outside `on_tick` (`_snapshot`) since its last one: its news (a STATUSTEXT, mission
        #: progress) may not be reported by ``has_news`` any more, so an actuator stream's step takes a snapshot
        self._outside_snapshot = False

    # ---------------------------------------------------------------------------------------------- encoding
    def _encoder(self, link: _LinkState, compid: int) -> FrameEncoder:
        enc = link.encoders.get(compid)
        if enc is None:
            enc = link.encoders[compid] = FrameEncoder(self.system_id, compid, self.signing)
        return enc

    def _gcs_connected(self, link: _LinkState, now_us: int) -> bool:
        t = link.last_gcs_heartbeat_us
        return t is not None and now_us - t <= self.gcs_heartbeat_timeout_us

    def _emit(self, outs: list[Out], now_us: int) -> list[Datagram]:
        result: list[Datagram] = []
        for o in outs:
            is_text = o.msg is not None and o.msg.get_type() == "STATUSTEXT"
            targets = [self.links[o.link]] if o.link is not None else self._attached_links()
            for lk in targets:
                if is_text and o.link is None and self.statustext_requires_gcs and not self._gcs_connected(
                        lk, now_us):
                    continue
                enc = self._encoder(lk, o.compid)
                if lk.name in self.typed_links:  # the in-process typed pipe: a Frame record, no bytes
                    data = enc.frame_message(o.msg) if o.msg is not None else enc.frame_payload(*o.raw)  # type: ignore
                else:
                    data = enc.encode_message(o.msg) if o.msg is not None else enc.encode_payload(*o.raw)  # type: ignore
                result.append((lk.name, data))
        self.stats.sent += len(result)
        return result

    # ------------------------------------------------------------------------------------------------ input
    def on_bytes(self, link: str, data: bytes, now_us: int, *, datagram: bool = True) -> list[Datagram]:
        """Feed received bytes of ``link`` (one UDP datagram, or a chunk of a byte stream with
        ``datagram=False``); returns the immediate answers (ACKs, PARAM_VALUEs, mission requests, ...)."""
        lk = self.links[link]
        if now_us < self.start_us:
            self.stats.dropped_before_start += 1
            return []
        self._services_dirty = True
        outs: list[Out] = []
        try:
            for rec in lk.parser.feed(data, datagram=datagram):
                self.stats.received += 1
                try:
                    outs.extend(self._handle(rec, lk, now_us))
                except Exception as err:  # noqa: BLE001 - the guard: no exception escapes a datagram handler
                    outs.extend(self._handler_failed(rec, lk, err))
        except Exception as err:  # noqa: BLE001 - a parser fault loses this datagram, never the vehicle
            self.stats.unhandled += 1
            self.stats.handler_errors += 1
            self.stats.last_error = f"parser: {type(err).__name__}: {err}"
            log.warning("MAVLink parser failed on %d bytes from %s: %s", len(data), link, self.stats.last_error)
        try:
            return self._emit(outs, now_us)
        except Exception as err:  # noqa: BLE001 - an answer that cannot be encoded is dropped and counted
            self.stats.handler_errors += 1
            self.stats.last_error = f"encode: {type(err).__name__}: {err}"
            log.warning("an answer could not be encoded: %s", self.stats.last_error)
            return []
        finally:
            self._persist_signing()

    # ---------------------------------------------------------------------------------------------- signing
    def set_signing_time(self, timestamp: int) -> None:
        """Move the signing timestamp forward to ``timestamp`` (10 µs ticks since 2015; never backwards)."""
        if self.signing is not None:
            self.signing.timestamp = max(self.signing.timestamp, int(timestamp))
        self._signing_timestamp = max(self._signing_timestamp, int(timestamp))

    @property
    def signing_timestamp(self) -> int:
        return self.signing.timestamp if self.signing is not None else self._signing_timestamp

    def _persist_signing(self) -> None:
        store = self.signing_store
        if store is None:
            return
        ts = self.signing_timestamp
        if self._signing_dirty or ts + SIGNING_RENEW_TICKS >= self._signing_reserved:
            self._signing_reserved = max(self._signing_reserved, ts + SIGNING_RESERVE_TICKS)
            self._signing_dirty = False
            try:
                store.save(self.signing.secret_key if self.signing is not None else None, self._signing_reserved)
            except Exception as err:  # noqa: BLE001 - a full disk must not stop the vehicle; counted and logged
                self.stats.handler_errors += 1
                self.stats.last_error = f"signing store: {type(err).__name__}: {err}"
                log.warning("the signing state could not be saved: %s", self.stats.last_error)

    def _set_signing(self, state: SigningState | None) -> None:
        self.signing = state
        for lk in self.links.values():
            lk.parser.frames.signing = state
            for enc in lk.encoders.values():
                enc.signing = state

    def _on_setup_signing(self, rec: Received, lk: _LinkState) -> list[Out]:
        msg = rec.msg
        if lk.name not in self.setup_signing_links or msg.target_system != self.system_id:
            self.stats.setup_signing_refused += 1
            log.warning("SETUP_SIGNING from %d/%d on %s refused (%s)", rec.sysid, rec.compid, lk.name,
                        "not for us" if msg.target_system != self.system_id else "link may not set keys")
            return []
        key = bytes(msg.secret_key)
        ts = max(self.signing_timestamp, int(msg.initial_timestamp))
        self._signing_timestamp = ts
        self._set_signing(SigningState(key, timestamp=ts) if any(key) else None)
        self._signing_dirty = True
        self.stats.setup_signing_accepted += 1
        log.info("SETUP_SIGNING on %s: signing %s", lk.name, "on" if any(key) else "off")
        return []

    def signing_report(self) -> dict[str, dict[str, int]]:
        """Per link: signed frames accepted, unsigned frames refused, frames with a bad signature or replayed."""
        return {name: {"signed": lk.parser.stats.signed, "unsigned_rejected": lk.parser.stats.unsigned_rejected,
                       "bad_signature": lk.parser.stats.bad_signature} for name, lk in self.links.items()}

    def _handler_failed(self, rec: Received, lk: _LinkState, err: Exception) -> list[Out]:
        """Log and count a handler that raised; answer with the protocol's error where it has one:
        COMMAND_ACK FAILED for commands, MISSION_ACK ERROR for mission transfers (PARAM_* has none)."""
        msg = rec.msg
        kind = msg.get_type()
        self.stats.unhandled += 1
        self.stats.handler_errors += 1
        self.stats.last_error = f"{kind}: {type(err).__name__}: {err}"
        log.warning("handling %s from %d/%d on %s failed: %s", kind, rec.sysid, rec.compid, lk.name,
                    self.stats.last_error)
        try:
            if kind in CommandService.HANDLED and self._targets_us(msg):
                ack = d.MAVLink_command_ack_message(int(msg.command) & 0xFFFF, int(MavResult.FAILED), 0, 0,
                                                    rec.sysid, rec.compid)
                return [Out(lk.name, msg=ack)]
            if kind in _MISSION_ERROR_ANSWERED and getattr(msg, "target_system", 0) == self.system_id:
                mtype = int(getattr(msg, "mission_type", 0)) & 0xFF
                return [Out(lk.name, msg=d.MAVLink_mission_ack_message(rec.sysid, rec.compid, 1, mtype))]
        except Exception:  # noqa: BLE001 - a message too broken to even answer
            return []
        return []

    def _handle(self, rec: Received, lk: _LinkState, now_us: int) -> list[Out]:
        msg = rec.msg
        kind = msg.get_type()
        if rec.sysid == self.system_id and rec.compid in (self.component_id, M.UWB_TAG_COMPONENT_ID):
            return []  # our own echo (e.g. a loopback) is never a command
        if kind == "SETUP_SIGNING":
            return self._on_setup_signing(rec, lk)
        if kind == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:
                lk.last_gcs_heartbeat_us = now_us
            lk.last_any_heartbeat_us = now_us
            return []
        if kind in CommandService.HANDLED:
            return self.commands.on_message(rec, lk.name, now_us)
        if kind in ParamService.HANDLED:
            return self.param_service.on_message(rec, lk.name, now_us)
        if kind in MissionService.HANDLED:
            return self.mission.on_message(rec, lk.name, now_us)
        if kind in LogService.HANDLED:
            return self.log_service.on_message(rec, lk.name, now_us)
        if kind == "PING":
            if msg.target_system == 0 and msg.target_component == 0:
                return [Out(lk.name, msg=d.MAVLink_ping_message(msg.time_usec, msg.seq, rec.sysid, rec.compid))]
            return []
        if kind == "TIMESYNC":
            if msg.tc1 == 0:
                return [Out(lk.name, msg=d.MAVLink_timesync_message(now_us * 1000, msg.ts1))]
            return []
        handler = _INPUT_HANDLERS.get(kind)
        if handler is None:
            self.stats.unhandled += 1
            return []
        handler(self, rec, now_us)
        return []

    # --------------------------------------------------------------------------------------------- output
    def on_tick(self, now_us: int, snapshot: VehicleSnapshot | None = None) -> list[Datagram]:
        """Everything due at ``now_us``: streams, STATUSTEXT, MISSION_ITEM_REACHED, param list, retries.

        The vehicle's snapshot is only taken when something needs it: a stream is due, or the vehicle reports news
        (a new STATUSTEXT or mission progress) through an optional ``has_news(now_us)`` method.
        """
        if now_us < self.start_us:
            return []
        if self.signing_store is None:
            return self._on_tick(now_us, snapshot)
        try:
            return self._on_tick(now_us, snapshot)
        finally:
            self._persist_signing()

    def _on_tick(self, now_us: int, snapshot: VehicleSnapshot | None) -> list[Datagram]:
        links = self._link_list
        busy = False
        if self._services_dirty:
            busy = self._services_dirty = (self.commands.busy or self.param_service.busy or self.mission.busy
                                           or self.log_service.transferring)
        if snapshot is None and not self._queued and self._reached_repeats_left == 0 and not busy:
            # the common step: nothing queued, no service busy; one comparison per link decides
            for lk in links:
                if now_us >= lk.streams.next_any_us:
                    break
            else:
                if self._has_news is not None and not self._has_news(now_us):
                    return []
        outs: list[Out] = []
        if self._queued:
            outs, self._queued = self._queued, outs
        if busy:
            if self.commands.busy:
                outs += self.commands.on_tick(now_us)
            if self.param_service.busy:
                outs += self.param_service.on_tick(now_us)
            if self.mission.busy:
                outs += self.mission.on_tick(now_us)
            if self.log_service.transferring:
                outs += self.log_service.on_tick(now_us)
        if self._reached_repeats_left > 0 and now_us >= self._reached_next_us:
            self._reached_repeats_left -= 1
            self._reached_next_us += REACHED_REPEAT_INTERVAL_US
            outs.append(Out(None, msg=d.MAVLink_mission_item_reached_message(self._reached_seq)))
        due = []
        imu_only = True  # every stream due is light: an IMU stream (or an actuator stream, with actuator_state)
        light = self._light
        detached = self.detached_links
        detached_pings: list[int] = []  # per detached PING due: the position in `due` its build would have had
        for lk in links:
            if now_us >= lk.streams.next_any_us:
                names = lk.streams.due(now_us)
                if names:
                    if detached and lk.name in detached:  # nothing attached: the schedule advances, no build
                        if "PING" in names:
                            detached_pings.append(len(due))
                        continue
                    due.append((lk, names))
                    if imu_only and not light.issuperset(names):
                        imu_only = False
        news = self._has_news is None or self._has_news(now_us)
        if snapshot is None and not due and not news:
            if detached_pings:
                self.ctx.ping_seq = (self.ctx.ping_seq + len(detached_pings)) & 0xFFFFFFFF
            return self._emit(outs, now_us) if outs else []
        imu: ImuSample | None = None
        actuators: tuple[bool, tuple[float, ...]] | None = None
        if snapshot is None and not news and imu_only and self._imu_of is not None:
            # only light streams due and no news: their builders read the IMU sample or the actuator state alone,
            # no snapshot is taken (a setpoint arriving next takes a fresh one if it needs one: ``_current``)
            actuator_step = False
            if self._actuators_of is not None:
                for _lk, names in due:
                    if not ACTUATOR_STREAMS.isdisjoint(names):
                        actuator_step = True
                        break
            if actuator_step and self._outside_snapshot:
                imu_only = False  # news a snapshot outside on_tick took may be pending: the snapshot path
            else:
                snap = None
                imu = self._imu_of(now_us)
                if actuator_step:
                    actuators = self._actuators_of(now_us)  # type: ignore[misc]
                self._last_snapshot = None
                self._snapshot_skipped = actuator_step
        else:
            imu_only = False
        if not imu_only:
            self.ctx.mission_count = self.mission.count()  # what the snapshot's builders read of the mission service
            snap = snapshot if snapshot is not None else self.vehicle.snapshot(now_us)
            self._last_snapshot = snap
            self._snapshot_skipped = self._outside_snapshot = False
            outs += self._statustexts(snap)
            if snap.mission.reached_count != self._last_reached_count:
                self._last_reached_count = snap.mission.reached_count
                self._reached_seq = max(0, snap.mission.reached_seq) & 0xFFFF
                self._reached_repeats_left = REACHED_REPEATS
                self._reached_next_us = now_us + REACHED_REPEAT_INTERVAL_US
                outs.append(Out(None, msg=d.MAVLink_mission_item_reached_message(self._reached_seq)))
        result = self._emit(outs, now_us) if outs else []
        # streams: built and packed once per snapshot, framed per link (no Out records; the autopilot component).
        # A stream due on both links in this step sends the same payload on both (PING keeps one count per build).
        ctx = self.ctx
        n_emitted = len(result)
        packed: dict[str, list[tuple[int, int, bytes]]] = {}
        for k, (lk, names) in enumerate(due):
            if detached_pings and detached_pings[0] == k:  # a detached link's PING, built before this link's
                while detached_pings and detached_pings[0] == k:
                    del detached_pings[0]
                    ctx.ping_seq = (ctx.ping_seq + 1) & 0xFFFFFFFF
            framer = lk.stream_framer
            if framer is None or framer[0] is not self.typed_links:
                enc = self._encoder(lk, self.component_id)
                framer = lk.stream_framer = (self.typed_links, enc.frame_payload if lk.name in self.typed_links
                                             else enc.encode_payload)
            frame = framer[1]
            name_of_link = lk.name
            for name in names:
                try:
                    payloads = packed.get(name)
                    if payloads is None:
                        payloads = (build_payloads(name, snap, ctx) if snap is not None
                                    else imu_stream_payloads(name, imu) if name in IMU_STREAMS
                                    else actuator_stream_payloads(name, now_us, actuators))  # type: ignore[arg-type]
                        if name not in _BUILT_PER_LINK:
                            packed[name] = payloads
                    for msgid, crc_extra, payload in payloads:
                        result.append((name_of_link, frame(msgid, crc_extra, payload)))
                except Exception as err:  # noqa: BLE001 - one stream that cannot be built never stops the others
                    self.stats.handler_errors += 1
                    self.stats.last_error = f"stream {name}: {type(err).__name__}: {err}"
                    log.warning("building %s failed: %s", name, self.stats.last_error)
        if detached_pings:  # after this step's builds: where the detached link's PING build would have counted
            ctx.ping_seq = (ctx.ping_seq + len(detached_pings)) & 0xFFFFFFFF
        self.stats.sent += len(result) - n_emitted
        return result

    def _attached_links(self) -> list[_LinkState]:
        """The links a message for every link goes to (all but the detached ones)."""
        if not self.detached_links:
            return self._link_list
        return [lk for lk in self._link_list if lk.name not in self.detached_links]

    def _statustexts(self, snap: VehicleSnapshot) -> list[Out]:
        out: list[Out] = []
        for st in snap.statustexts:
            if st.seq <= self._last_statustext_seq:
                continue
            self._last_statustext_seq = st.seq
            out += self.statustext_outs(int(st.severity), st.text)
        return out

    def statustext_outs(self, severity: int, text: str) -> list[Out]:
        """STATUSTEXT messages for ``text``: one if it fits 50 bytes, else 50-byte chunks sharing an id."""
        raw = text.encode("utf-8", errors="replace")
        if len(raw) <= C.STATUSTEXT_MAX_LEN:
            return [Out(None, msg=d.MAVLink_statustext_message(severity, raw, 0, 0))]
        self._statustext_id = (self._statustext_id % 0xFFFF) + 1
        chunks = [raw[i:i + C.STATUSTEXT_MAX_LEN] for i in range(0, len(raw), C.STATUSTEXT_MAX_LEN)]
        return [Out(None, msg=d.MAVLink_statustext_message(severity, c, self._statustext_id, i))
                for i, c in enumerate(chunks)]

    # ------------------------------------------------------------------------------- API for flight stack
    def send_uwb_range(self, anchor_id: int, range_m: float, time_us: int, *, range_std_m: float = math.nan,
                       rssi_dbm: float = math.nan, flags: int = 0, link: str | None = None) -> None:
        """Queue a UWB_RANGE from the tag component (sent at the next ``on_tick`` on the onboard links; none before
        ``start_us``)."""
        if time_us < self.start_us:
            return
        self._uwb_seq = (self._uwb_seq + 1) & 0xFFFF
        raw = _UWB_RANGE_PAYLOAD((int(time_us), float(range_m), float(range_std_m), float(rssi_dbm), int(anchor_id),
                                  self._uwb_seq, int(flags)))
        # Out(link, raw=raw, compid=UWB tag) per target, as one tuple construction each
        for t in ((link,) if link is not None else self._onboard_names):
            self._queued.append(_new(Out, (t, None, raw, _UWB_COMPID)))

    def send_statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT outside the snapshot queue (e.g. from the launcher)."""
        self._queued += self.statustext_outs(severity, text)

    def complete_command(self, command: int, result: CommandResult) -> None:
        """Final ACK for a command previously answered IN_PROGRESS."""
        self._services_dirty = True
        self._queued += self.commands.finish(command, result)

    def _mark_services(self, *_args: object) -> None:
        self._services_dirty = True

    def gcs_link_status(self, now_us: int) -> GcsLinkStatus:
        links = tuple(LinkHeartbeat(lk.name, lk.last_gcs_heartbeat_us, lk.last_any_heartbeat_us,
                                    self._gcs_connected(lk, now_us)) for lk in self.links.values())
        return GcsLinkStatus(now_us, links, self._last_offboard_us)

    def parser_stats(self) -> dict[str, Any]:
        return {name: lk.parser.stats for name, lk in self.links.items()}

    # ---------------------------------------------------------------- MessageProvider (command service)
    def _snapshot(self, now_us: int) -> VehicleSnapshot:
        self._outside_snapshot = True
        return self.vehicle.snapshot(now_us)

    def request_message(self, msgid: int, link: str, params: tuple[float, ...], now_us: int) -> list[Out] | None:
        name = NAME_BY_ID.get(msgid)
        if name is None:
            return None
        self.ctx.mission_count = self.mission.count()
        msgs = build(name, self._snapshot(now_us), self.ctx)
        if not msgs:
            return None
        return [Out(link, msg=m) for m in msgs]

    def set_message_interval(self, link: str, msgid: int, interval_us: float, now_us: int) -> MavResult:
        name = NAME_BY_ID.get(msgid)
        if name is None:
            return MavResult.DENIED
        return self.links[link].streams.set_interval(name, interval_us, now_us)

    def get_message_interval(self, link: str, msgid: int) -> int:
        name = NAME_BY_ID.get(msgid)
        if name is None:
            return 0
        return self.links[link].streams.interval_us(name)

    def stream_interval_us(self, link: str, name: str) -> int:
        return self.links[link].streams.interval_us(name)

    # --------------------------------------------------------------------------- setpoints / estimates in
    def _targets_us(self, msg: Any) -> bool:
        return (getattr(msg, "target_system", 0) in (0, self.system_id)
                and getattr(msg, "target_component", 0) in (0, self.component_id))

    def _current(self, now_us: int, reads: bool = True) -> VehicleSnapshot | None:
        """The snapshot of the last step, else a fresh one. ``reads=False``: the caller reads no value of it; then
        after a step that skipped the snapshot only for light actuator streams there is none (None), as the
        snapshot such a step took before was merely kept, not read (a fresh one would also consume news)."""
        if self._last_snapshot is not None:
            return self._last_snapshot
        if self._snapshot_skipped and not reads:
            return None
        return self._snapshot(now_us)

    def _on_set_position_target_local_ned(self, rec: Received, now_us: int) -> None:
        msg = rec.msg
        if not self._targets_us(msg):
            return
        frame = _LOCAL_FRAMES.get(int(msg.coordinate_frame))
        if frame is None:
            return
        tm = int(msg.type_mask)
        pos = _masked((msg.x, msg.y, msg.z), tm, _POS_IGNORE)
        vel = _masked((msg.vx, msg.vy, msg.vz), tm, _VEL_IGNORE)
        acc = _masked((msg.afx, msg.afy, msg.afz), tm, _ACC_IGNORE)
        if tm & _FORCE_SET and not all(math.isnan(c) for c in acc):
            return  # PX4: "SET_POSITION_TARGET_LOCAL_NED force not supported"
        snap = self._current(now_us, reads=frame != "local")
        if frame in ("body",):
            yaw = frames.euler_zyx_from_quat(frames.quat_enu_flu_to_ned_frd(snap.q_enu_flu))[2]
            pos, vel, acc = (_rotate_yaw(v, yaw) for v in (pos, vel, acc))
        pos_enu = frames.ned_to_enu(pos)
        if frame in ("local_offset", "body"):
            pos_enu = tuple(p + c for p, c in zip(pos_enu, snap.position_enu_m, strict=True))
        self._offboard_position(PositionTarget(
            now_us, pos_enu, frames.ned_to_enu(vel), frames.ned_to_enu(acc),
            math.nan if tm & _YAW_IGNORE else frames.yaw_ned_to_enu(msg.yaw),
            math.nan if tm & _YAW_RATE_IGNORE else frames.yaw_rate_enu_to_ned(msg.yaw_rate),
            tm, int(msg.coordinate_frame)), now_us)

    def _on_set_position_target_global_int(self, rec: Received, now_us: int) -> None:
        msg = rec.msg
        if not self._targets_us(msg):
            return
        frame = int(msg.coordinate_frame)
        if frame not in (0, 3, 5, 6, 10, 11):
            return
        tm = int(msg.type_mask)
        snap = self._current(now_us)
        proj = self.ctx.projection(snap)
        pos_enu = NAN3
        if proj is not None and not (tm & 0x3) == 0x3:
            north, east = proj.project(msg.lat_int * 1e-7, msg.lon_int * 1e-7)
            up = msg.alt - proj.alt0_m
            if frame in (3, 6):
                up = msg.alt + (snap.home_enu_m[2] if snap.home_enu_m is not None else 0.0)
            pos_enu = (math.nan if tm & 0x1 else east, math.nan if tm & 0x2 else north, math.nan if tm & 0x4 else up)
        vel = _masked((msg.vx, msg.vy, msg.vz), tm, _VEL_IGNORE)
        acc = _masked((msg.afx, msg.afy, msg.afz), tm, _ACC_IGNORE)
        self._offboard_position(PositionTarget(
            now_us, pos_enu, frames.ned_to_enu(vel), frames.ned_to_enu(acc),
            math.nan if tm & _YAW_IGNORE else frames.yaw_ned_to_enu(msg.yaw),
            math.nan if tm & _YAW_RATE_IGNORE else frames.yaw_rate_enu_to_ned(msg.yaw_rate), tm, frame), now_us)

    def _offboard_position(self, target: PositionTarget, now_us: int) -> None:
        if not (target.controls_position or target.controls_velocity or target.controls_acceleration):
            return
        self._last_offboard_us = now_us
        self.vehicle.offboard_position_target(target, now_us)

    def _on_set_attitude_target(self, rec: Received, now_us: int) -> None:
        msg = rec.msg
        if not self._targets_us(msg):
            return
        tm = int(msg.type_mask)
        q = None if tm & 0x80 else frames.quat_ned_frd_to_enu_flu(msg.q)
        rates_frd = tuple(math.nan if tm & bit else float(v) for bit, v in
                          zip((0x1, 0x2, 0x4), (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                              strict=True))
        thrust = math.nan if tm & 0x40 else float(msg.thrust)
        thrust_body = NAN3
        tb = getattr(msg, "thrust_body", None)
        if tm & 0x20 and tb is not None:
            thrust_body = frames.frd_to_flu(tb)
        if q is None and all(math.isnan(r) for r in rates_frd):
            return
        self._last_offboard_us = now_us
        self.vehicle.offboard_attitude_target(AttitudeTarget(
            now_us, q, frames.frd_to_flu(rates_frd), thrust, thrust_body, tm), now_us)

    def _on_motor_thrust_setpoint(self, rec: Received, now_us: int) -> None:
        msg = rec.msg
        if not self._targets_us(msg):
            return
        n = max(0, min(8, int(msg.motor_count)))
        self._last_offboard_us = now_us
        self.vehicle.motor_thrust_setpoint(MotorThrustSetpoint(int(msg.time_usec), tuple(msg.thrust_n[:n])), now_us)

    def _on_odometry(self, rec: Received, now_us: int) -> None:
        """ODOMETRY as PX4 v1.16's receiver takes it: pose in MAV_FRAME_LOCAL_NED (1), LOCAL_ENU (4), LOCAL_FRD
        (20) or LOCAL_FLU (21); other frames (e.g. VISION_NED 16, ESTIM_NED 18) are ignored. Velocity in the same
        kind of frame or in the body (BODY_FRD 12)."""
        msg = rec.msg
        frame = int(msg.frame_id)
        if frame not in _EV_NED_FRAMES and frame not in _EV_ENU_FRAMES:
            return
        ned = frame in _EV_NED_FRAMES
        pos = frames.ned_to_enu((msg.x, msg.y, msg.z)) if ned else (float(msg.x), float(msg.y), float(msg.z))
        if not math.isfinite(msg.q[0]):
            q = None
        else:
            q = frames.quat_ned_frd_to_enu_flu(msg.q) if ned else tuple(float(c) for c in msg.q)
        child = int(msg.child_frame_id)
        vel = NAN3
        if child in _EV_NED_FRAMES:
            vel = frames.ned_to_enu((msg.vx, msg.vy, msg.vz))
        elif child in _EV_ENU_FRAMES:
            vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        elif child == 12 and q is not None:  # body FRD -> world
            vel = frames.quat_rotate(q, frames.frd_to_flu((msg.vx, msg.vy, msg.vz)))
        pc, vc = msg.pose_covariance, msg.velocity_covariance
        self.vehicle.external_vision(ExternalVisionSample(
            int(msg.time_usec), "odometry", pos, q, vel, frames.frd_to_flu((msg.rollspeed, msg.pitchspeed,
                                                                           msg.yawspeed)),
            frames.ned_variances_to_enu((pc[0], pc[6], pc[11])), frames.ned_variances_to_enu((vc[0], vc[6], vc[11])),
            (pc[15], pc[18], pc[20]), int(msg.reset_counter), int(msg.quality), rec.sysid, rec.compid), now_us)

    def _on_vision_position_estimate(self, rec: Received, now_us: int) -> None:
        msg = rec.msg
        pos = frames.ned_to_enu((msg.x, msg.y, msg.z))
        q_ned = frames.quat_from_euler_zyx(msg.roll, msg.pitch, msg.yaw)
        q = frames.quat_ned_frd_to_enu_flu(q_ned) if math.isfinite(q_ned[0]) else None
        cov = msg.covariance
        self.vehicle.external_vision(ExternalVisionSample(
            int(msg.usec), "vision_position_estimate", pos, q,
            position_var_m2=frames.ned_variances_to_enu((cov[0], cov[6], cov[11])),
            attitude_var_rad2=(cov[15], cov[18], cov[20]), reset_counter=int(msg.reset_counter),
            sysid=rec.sysid, compid=rec.compid), now_us)

    def _on_manual_control(self, rec: Received, now_us: int) -> None:
        msg = rec.msg
        if msg.target not in (0, self.system_id):
            return

        def axis(v: int, scale: float = 1000.0) -> float:
            return math.nan if v == 0x7FFF else max(-1.0, min(1.0, v / scale))
        self.vehicle.manual_control(ManualControlInput(now_us, axis(msg.x), axis(msg.y), axis(msg.z),
                                                       axis(msg.r), int(msg.buttons)), now_us)


#: UWB_RANGE's (msgid, crc_extra, payload) from its constructor arguments (queued as raw payloads: no object)
_UWB_RANGE_PAYLOAD = payload_packer(d.MAVLink_uwb_range_message)
_UWB_COMPID = M.UWB_TAG_COMPONENT_ID
_new = tuple.__new__  # an Out (a named tuple) without its keyword-argument parse (UWB_RANGE, at the ranging rate)
#: streams whose builder keeps state per message (PING's sequence): built again for every link
_BUILT_PER_LINK = frozenset({"PING"})
_EV_NED_FRAMES = frozenset({1, 20})  # MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD
_EV_ENU_FRAMES = frozenset({4, 21})  # MAV_FRAME_LOCAL_ENU, MAV_FRAME_LOCAL_FLU


def _masked(v: tuple[float, float, float], mask: int, bits: tuple[int, int, int]) -> tuple[float, float, float]:
    return tuple(math.nan if mask & b else float(x) for x, b in zip(v, bits, strict=True))  # type: ignore


def _rotate_yaw(v: tuple[float, float, float], yaw_ned: float) -> tuple[float, float, float]:
    """Rotate a NED vector given in the vehicle's heading frame (BODY_NED) into NED."""
    c, s = math.cos(yaw_ned), math.sin(yaw_ned)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


_INPUT_HANDLERS = {
    "SET_POSITION_TARGET_LOCAL_NED": MavlinkEndpoint._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": MavlinkEndpoint._on_set_position_target_global_int,
    "SET_ATTITUDE_TARGET": MavlinkEndpoint._on_set_attitude_target,
    "MOTOR_THRUST_SETPOINT": MavlinkEndpoint._on_motor_thrust_setpoint,
    "ODOMETRY": MavlinkEndpoint._on_odometry,
    "VISION_POSITION_ESTIMATE": MavlinkEndpoint._on_vision_position_estimate,
    "MANUAL_CONTROL": MavlinkEndpoint._on_manual_control,
}
_ = ID_BY_NAME  # re-exported for users of the endpoint
