"""The companion's MAVLink link to its vehicle, sans-I/O: bytes and time in, frames and events out.

In-process (the embedded launcher's typed pipe, ``sitl.mavlink.transport.pipe_pair(mode="typed")``) the vehicle
hands over :class:`~uwbproto.framing.Frame` records instead of bytes; :meth:`VehicleLinkCore.receive` takes
them past the parser (no CRC, no HMAC in memory; the unsigned-frame rule of signing still applies) into the same
checks, decoders and counters as parsed frames.

:class:`VehicleLinkCore` composes the microservices of a MAVLink client (the MAVSDK core split):

- **heartbeat**: a HEARTBEAT every second as a companion component (``MAV_TYPE_ONBOARD_CONTROLLER``, autopilot
  INVALID, default sysid/compid 1/191);
- **discovery and watchdog**: the vehicle is the first autopilot (compid 1, autopilot ≠ INVALID, not a GCS or
  companion) whose HEARTBEAT arrives (or the configured ``target_system``). It is LOST ``VEHICLE_TIMEOUT_US``
  (3 s) after its last HEARTBEAT and CONNECTED again with the next one (:class:`LinkStateChanged`);
- **streams**: :class:`~companion.link.stream_rates.StreamManager` (requests on every (re)connect, retries,
  rate verification);
- **commands**: :class:`~companion.link.command_client.CommandClient`;
- **decoding** of the consumed messages straight from the payload into project-frame samples
  (:mod:`companion.link.messages`), with every rejected frame counted by reason in ``stats.dropped``:

  ============== =========================================================================================
  reason         frame dropped because
  ============== =========================================================================================
  own_echo       it carries our own sysid/compid (a loopback)
  no_vehicle     no vehicle discovered yet and it is not a discovering HEARTBEAT
  wrong_sysid    it comes from another system than the vehicle (GCS traffic forwarded, a second vehicle)
  flood          its message arrives faster than ``flood_factor`` × the expected rate (token bucket)
  nan            a required field is NaN/inf (IMU accel/gyro, attitude, position, range)
  out_of_order   its timestamp is older than the last accepted one of its stream
  duplicate      its timestamp equals the last accepted one (a repeated sample)
  other_instance HIGHRES_IMU of another IMU than ``imu_instance``
  not_for_us     a COMMAND_ACK addressed to another component
  not_autopilot  a HEARTBEAT of the vehicle's system from a non-autopilot type on the autopilot's compid
  ============== =========================================================================================

  plus the parser's ``bad_crc``, ``unknown_id``, ``bad_header``, ``truncated`` and, with signing on,
  ``bad_signature`` (wrong key, replayed or stale) and ``unsigned_rejected`` (``stats.parser``). A backwards
  jump of more than ``VEHICLE_TIME_RESET_US`` is a vehicle reboot: accepted, counted in ``stats.time_resets``.
- **answers**: PING requests, TIMESYNC requests (with the estimated vehicle time, see
  :meth:`vehicle_time_us`), and ACK UNSUPPORTED to commands addressed to the companion;
- **outbound encoders** for ODOMETRY and the setpoints (:mod:`companion.link.outbound`).

Every entry point returns a list whose ``bytes`` items are frames to send and whose other items are events:
samples (:class:`ImuSample`, :class:`EscSample`, :class:`UwbRange`, :class:`AttitudeSample`,
:class:`LocalPosition`, :class:`VehicleStatus`, :class:`StatusText`, :class:`CommandAck`),
:class:`LinkStateChanged`, :class:`CommandOutcome`, :class:`CommandProgress`, :class:`RateWarning`.
Time is the caller's clock in integer µs; nothing here reads a clock. Call :meth:`on_tick` at
:meth:`next_deadline_us` (or more often).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from companion.link import constants as C
from companion.link import outbound
from companion.link.command_client import CommandClient, NotConnected, Params, nan_params
from companion.link.messages import (
    NAN3,
    AttitudeSample,
    CommandAck,
    CommandOutcome,
    EscSample,
    ImuSample,
    LinkState,
    LinkStateChanged,
    LocalPosition,
    StatusText,
    StreamRate,
    UwbRange,
    VehicleStatus,
)
from companion.link.stream_rates import StreamManager
from uwbproto import frames
from uwbproto import mavlink as M
from uwbproto import px4 as PX4
from uwbproto.framing import (
    SPEC_BY_NAME,
    SPECS,
    Frame,
    FrameEncoder,
    FrameParser,
    ParserStats,
    SigningState,
    frame_wire_length,
)
from uwbproto.mavlink import LandedState

DEFAULT_STREAM_RATES_HZ: Mapping[str, float] = {
    "HIGHRES_IMU": 1000.0,  # the estimator's prediction rate (1 kHz IMU)
    "ESC_STATUS": 100.0,  # rotor speeds for the drag model
    "ATTITUDE": 50.0,  # monitoring (PX4's onboard default is 100 Hz)
    "LOCAL_POSITION_NED": 30.0,  # monitoring: what PX4 makes of our ODOMETRY
    "EXTENDED_SYS_STATE": 5.0,
    "SYS_STATUS": 5.0,
}
"""What the companion asks for by default (SET_MESSAGE_INTERVAL on every (re)connect)."""

_UINT16_MAX = 65535
_IMU = SPEC_BY_NAME["HIGHRES_IMU"].struct
_ESC = SPEC_BY_NAME["ESC_STATUS"].struct
_UWB = SPEC_BY_NAME["UWB_RANGE"].struct
_ATT = SPEC_BY_NAME["ATTITUDE"].struct
_LPOS = SPEC_BY_NAME["LOCAL_POSITION_NED"].struct
_HB = SPEC_BY_NAME["HEARTBEAT"].struct
_SYS = SPEC_BY_NAME["SYS_STATUS"].struct
_EXT = SPEC_BY_NAME["EXTENDED_SYS_STATE"].struct
_TEXT = SPEC_BY_NAME["STATUSTEXT"].struct
_ACK_SPEC = SPEC_BY_NAME["COMMAND_ACK"]
_CMD = SPEC_BY_NAME["COMMAND_LONG"].struct
_TSYNC_SPEC = SPEC_BY_NAME["TIMESYNC"]
_PING_SPEC = SPEC_BY_NAME["PING"]
_new = tuple.__new__  # the sample named tuples built from all their fields, without the keyword parse of __new__
_MAG_FIELDS = 0x1C0  # HIGHRES_IMU fields_updated bits 6..8: xmag, ymag, zmag
_NOT_AUTOPILOT_TYPES = frozenset({M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER})


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Configuration of the link (all times integer µs, rates Hz).

    ``stream_rates_hz``: messages to request (0 Hz = ask the vehicle to stop sending it);
    ``expected_rates_hz``: messages to verify without requesting (e.g. ``{"UWB_RANGE": 40.0}``);
    ``target_system`` None = the first autopilot seen; ``odometry_frame``: ``MAV_FRAME_LOCAL_FRD`` (default)
    or ``MAV_FRAME_LOCAL_NED``. ``signing_key``: 32 bytes = MAVLink 2 signing on (every frame sent is signed,
    unsigned frames received are refused except RADIO_STATUS, ADSB_VEHICLE, COLLISION; counted in
    ``stats.rejected()``); ``signing_key_file``: read by :meth:`VehicleLink.connect
    <companion.link.client.VehicleLink.connect>` when ``signing_key`` is not given
    (:func:`companion.link.signing.load_signing_key`); ``signing_link_id``: the link id in our signatures.
    """

    system_id: int = C.DEFAULT_COMPANION_SYSTEM_ID
    component_id: int = C.DEFAULT_COMPANION_COMPONENT_ID
    target_system: int | None = None
    target_component: int = M.AUTOPILOT_COMPONENT_ID
    stream_rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_STREAM_RATES_HZ))
    expected_rates_hz: Mapping[str, float] = field(default_factory=dict)
    odometry_frame: int = M.MAV_FRAME_LOCAL_FRD
    imu_instance: int = 0
    heartbeat_interval_us: int = M.HEARTBEAT_INTERVAL_US
    vehicle_timeout_us: int = M.HEARTBEAT_TIMEOUT_US
    command_timeout_us: int = M.COMMAND_TIMEOUT_US
    command_retries: int = M.COMMAND_RETRIES
    rate_window_us: int = C.RATE_WINDOW_US
    rate_tolerance: float = C.RATE_TOLERANCE
    flood_factor: float = C.FLOOD_FACTOR
    flood_floor_hz: float = C.FLOOD_FLOOR_HZ
    answer_timesync: bool = True
    signing_key: bytes | None = field(default=None, repr=False)
    signing_key_file: str = ""
    signing_link_id: int = 0

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(self.signing_key)}")
        if not 0 <= self.signing_link_id <= 255:
            raise ValueError(f"signing_link_id must be 0..255, got {self.signing_link_id}")
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError(f"system_id and component_id must be 1..255, "
                             f"got {self.system_id}/{self.component_id}")
        if self.target_system is not None and not 1 <= self.target_system <= 255:
            raise ValueError(f"target_system must be 1..255 or None, got {self.target_system}")
        if self.odometry_frame not in outbound.ODOMETRY_FRAMES:
            raise ValueError(f"odometry_frame must be MAV_FRAME_LOCAL_FRD (20) or MAV_FRAME_LOCAL_NED (1), "
                             f"got {self.odometry_frame}")
        for name in ("heartbeat_interval_us", "vehicle_timeout_us", "command_timeout_us", "rate_window_us"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be > 0 µs, got {getattr(self, name)}")
        if self.command_retries < 0 or self.flood_factor <= 1 or self.flood_floor_hz <= 0:
            raise ValueError("command_retries must be >= 0, flood_factor > 1 and flood_floor_hz > 0")


@dataclass(slots=True)
class LinkStats:
    """Counters of the link (read them any time; they never reset)."""

    rx_bytes: int = 0
    rx_chunks: int = 0
    rx_frames: int = 0
    samples: int = 0
    time_resets: int = 0
    ignored: int = 0  # valid frames of messages the link does not consume
    dropped: dict[str, int] = field(default_factory=dict)
    by_msgid: dict[int, int] = field(default_factory=dict)
    parser: ParserStats = field(default_factory=ParserStats)

    def drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def rejected(self) -> dict[str, int]:
        """Every reason a frame or byte run was rejected, link and parser together."""
        p = self.parser
        out = dict(self.dropped)
        for name in ("bad_crc", "unknown_id", "bad_header", "truncated", "bad_signature", "unsigned_rejected"):
            v = getattr(p, name)
            if v:
                out[name] = v
        return out

    def by_message(self) -> dict[str, int]:
        return {SPECS[k].name: v for k, v in sorted(self.by_msgid.items()) if k in SPECS}


class _PerMessage:
    """Per message id: its flood token bucket (``rate`` tokens/µs, ``cap`` tokens), its rate-verification
    arrivals (or None) and its decoder (or None). One dict lookup per frame finds all three."""

    __slots__ = ("rate", "cap", "tokens", "last_us", "arrivals", "window_us", "handler")

    def __init__(self, rate_hz: float, now_us: int, arrivals: collections.deque[int] | None, window_us: int,
                 handler: Callable[[Frame, int, list[object]], None] | None) -> None:
        self.rate = rate_hz * 1e-6  # tokens per µs
        self.cap = max(float(C.FLOOD_BURST_MIN), rate_hz * C.FLOOD_BURST_S)
        self.tokens = self.cap
        self.last_us = now_us
        self.arrivals = arrivals
        self.window_us = window_us
        self.handler = handler


class _ClockOffset:
    """Vehicle time − receive time, as the maximum of ``t_sample − t_rx`` over two alternating windows
    (the sample with the least latency is the closest to the true offset)."""

    __slots__ = ("window_us", "block_start", "cur", "prev", "_est")

    def __init__(self, window_us: int) -> None:
        self.window_us = window_us
        self.block_start: int | None = None
        self.cur: int | None = None
        self.prev: int | None = None
        self._est: int | None = None  # max(cur, prev), kept up to date by `add` (read far more often)

    def add(self, t_vehicle_us: int, rx_us: int) -> None:
        if self.block_start is None or rx_us - self.block_start >= self.window_us:
            self.prev, self.cur, self.block_start = self.cur, None, rx_us
            self._est = self.prev
        s = t_vehicle_us - rx_us
        if self.cur is None or s > self.cur:
            self.cur = s
            e = self._est
            if e is None or s > e:
                self._est = s

    def reset(self) -> None:
        self.block_start = self.cur = self.prev = self._est = None

    def estimate(self) -> int | None:
        return self._est


class VehicleLinkCore:
    """See the module docstring."""

    def __init__(self, config: LinkConfig | None = None, *, now_us: int = 0, signing_timestamp: int = 0) -> None:
        """``signing_timestamp``: the signing clock's start (10 µs ticks since 2015; the shell passes wall time)."""
        self.config = cfg = config if config is not None else LinkConfig()
        self.signing = (SigningState(cfg.signing_key, link_id=cfg.signing_link_id, timestamp=signing_timestamp)
                        if cfg.signing_key is not None else None)
        self.encoder = FrameEncoder(cfg.system_id, cfg.component_id, self.signing)
        self.parser = FrameParser(self.signing)
        self.stats = LinkStats(parser=self.parser.stats)
        self.commands = CommandClient(self.encoder, timeout_us=cfg.command_timeout_us,
                                      retries=cfg.command_retries)
        self.streams = StreamManager(cfg.stream_rates_hz, cfg.expected_rates_hz, window_us=cfg.rate_window_us,
                                     tolerance=cfg.rate_tolerance)
        self.state = LinkState.SEARCHING
        self.target_system: int | None = cfg.target_system
        self.target_component = cfg.target_component
        self.last_heartbeat_us: int | None = None
        self.status: VehicleStatus | None = None
        self.deadline_changed = False
        """Set when received input moved :meth:`next_deadline_us` earlier; the shell clears it and re-arms its
        timer."""
        self._next_heartbeat_us = int(now_us)
        self._last_t: dict[object, int] = {}
        self._last_uwb_seq: dict[int, int] = {}
        self._per_msg: dict[int, _PerMessage] = {}
        self._imu_index = 0
        self._offset = _ClockOffset(C.CLOCK_OFFSET_WINDOW_US)
        # custom_mode, type, autopilot, base_mode, system_status, compid of the last autopilot HEARTBEAT
        self._hb: tuple[int, int, int, int, int, int] | None = None
        self._sys: tuple[int, int, int, float, float, float] | None = None
        self._landed = LandedState.UNDEFINED
        self._text_parts: dict[tuple[int, int, int], dict[int, str]] = {}
        self._handlers = {
            M.MSG_ID_HIGHRES_IMU: self._on_highres_imu,
            M.MSG_ID_UWB_RANGE: self._on_uwb_range,
            M.MSG_ID_ESC_STATUS: self._on_esc_status,
            M.MSG_ID_HEARTBEAT: self._on_heartbeat,
            M.MSG_ID_SYS_STATUS: self._on_sys_status,
            M.MSG_ID_EXTENDED_SYS_STATE: self._on_extended_sys_state,
            M.MSG_ID_ATTITUDE: self._on_attitude,
            M.MSG_ID_LOCAL_POSITION_NED: self._on_local_position,
            M.MSG_ID_STATUSTEXT: self._on_statustext,
            M.MSG_ID_COMMAND_ACK: self._on_command_ack,
            M.MSG_ID_COMMAND_LONG: self._on_command_long,
            M.MSG_ID_TIMESYNC: self._on_timesync,
            M.MSG_ID_PING: self._on_ping,
        }

    # ============================================================================================ input
    def set_decoder(self, msgid: int, handler: Callable[[Frame, int, list[object]], None]) -> None:
        """Decode message `msgid` with ``handler(frame, now_us, out)`` from now on (replacing the built-in one,
        if any). The frame has passed the vehicle, flood and sysid checks; ``out`` collects what the handler
        wants returned from `receive`. The hook for consumers of messages the link does not decode itself
        (the truth tap's HIL_STATE_QUATERNION, the failsafe's SERVO_OUTPUT_RAW)."""
        self._handlers[msgid] = handler
        pm = self._per_msg.get(msgid)
        if pm is not None:  # already seen: its cached handler too
            pm.handler = handler

    def receive(self, data: bytes | Frame, now_us: int, *, datagram: bool = True,
                out: list[object] | None = None) -> list[object]:
        """Feed received bytes (one datagram, or a chunk of a byte stream with ``datagram=False``), or one
        :class:`~uwbproto.framing.Frame` handed over by the in-process typed pipe: that one skips the parser
        (no CRC or signature to check in memory) but is counted as the parser counts a frame (``stats.parser``,
        ``rx_bytes`` as its encoded length) and passes every check of the link as a parsed one would.

        ``out``: the list to append the outputs to (and return), so that a burst of datagrams received together
        gives one list, in order (the shell's rx task dispatches it once); a new list when None."""
        st = self.stats
        st.rx_chunks += 1
        if out is None:
            out = []
        if data.__class__ is Frame:
            st.rx_bytes += frame_wire_length(data)  # type: ignore[arg-type]
            if self.parser.accept(data):  # type: ignore[arg-type]
                self._frame(data, now_us, out)  # type: ignore[arg-type]
            return out
        st.rx_bytes += len(data)
        for f in self.parser.feed(data, datagram=datagram):
            self._frame(f, now_us, out)
        return out

    def on_frame(self, frame: Frame, now_us: int) -> list[object]:
        """One parsed frame (the ``on_message`` of the microservice pattern)."""
        out: list[object] = []
        self._frame(frame, now_us, out)
        return out

    def _frame(self, f: Frame, now_us: int, out: list[object]) -> None:
        st = self.stats
        st.rx_frames += 1
        msgid = f.msgid
        if f.sysid == self.config.system_id and f.compid == self.config.component_id:
            st.drop("own_echo")
            return
        tgt = self.target_system
        if tgt is None:
            if msgid == M.MSG_ID_HEARTBEAT:
                st.by_msgid[msgid] = st.by_msgid.get(msgid, 0) + 1
                self._on_heartbeat(f, now_us, out)
            else:
                st.drop("no_vehicle")
            return
        if f.sysid != tgt:
            st.drop("wrong_sysid")
            return
        pm = self._per_msg.get(msgid)
        if pm is None:
            pm = self._per_msg[msgid] = self._new_per_message(msgid, now_us)
        dt = now_us - pm.last_us  # flood control: token bucket
        if dt > 0:
            tokens = pm.tokens + dt * pm.rate
            pm.tokens = tokens if tokens < pm.cap else pm.cap
            pm.last_us = now_us
        if pm.tokens < 1.0:
            st.drop("flood")
            return
        pm.tokens -= 1.0
        st.by_msgid[msgid] = st.by_msgid.get(msgid, 0) + 1
        arr = pm.arrivals
        if arr is not None:  # rate verification
            arr.append(now_us)
            limit = now_us - pm.window_us
            while arr[0] <= limit:
                arr.popleft()
        handler = pm.handler
        if handler is None:
            st.ignored += 1
            return
        handler(f, now_us, out)

    def _new_per_message(self, msgid: int, now_us: int) -> _PerMessage:
        cfg = self.config
        hz = self.streams.expected_hz(msgid)
        limit = cfg.flood_floor_hz if not hz else max(cfg.flood_floor_hz / 4, hz * cfg.flood_factor)
        return _PerMessage(limit, now_us, self.streams.arrivals(msgid), self.streams.window_us,
                           self._handlers.get(msgid))

    def _in_order(self, key: object, t_us: int) -> str | None:
        """None if ``t_us`` may follow the last accepted time of stream ``key``, else the drop reason."""
        last = self._last_t.get(key)
        if last is None or t_us > last:
            self._last_t[key] = t_us
            return None
        if t_us == last:
            return "duplicate"
        if last - t_us > C.VEHICLE_TIME_RESET_US:
            self.stats.time_resets += 1
            self._last_t[key] = t_us
            return None
        return "out_of_order"

    # ---------------------------------------------------------------------------------------- samples
    def _on_highres_imu(self, f: Frame, now_us: int, out: list[object]) -> None:
        (t, ax, ay, az, gx, gy, gz, mx, my, mz, pabs, _pdiff, _palt, temp, fields,
         instance) = _IMU.unpack(f.payload)
        st = self.stats
        if instance != self.config.imu_instance:
            st.drop("other_instance")
            return
        if not math.isfinite(ax + ay + az + gx + gy + gz):
            st.drop("nan")
            return
        reason = self._in_order("imu", t)
        if reason is not None:
            st.drop(reason)
            return
        mag = frames.frd_xyz_to_flu(mx, my, mz) if fields & _MAG_FIELDS == _MAG_FIELDS else NAN3
        out.append(_new(ImuSample, (t, now_us, frames.frd_xyz_to_flu(gx, gy, gz), frames.frd_xyz_to_flu(ax, ay, az),
                                    mag, pabs, temp, fields, self._imu_index)))
        self._imu_index += 1
        self._offset.add(t, now_us)
        st.samples += 1

    def _on_uwb_range(self, f: Frame, now_us: int, out: list[object]) -> None:
        t, rng, std, rssi, anchor, seq, flags = _UWB.unpack(f.payload)
        st = self.stats
        if not flags & M.UWB_RANGE_FLAG_INVALID and not (math.isfinite(rng) and rng >= 0.0):
            st.drop("nan")
            return
        key = ("uwb", f.compid)
        last = self._last_t.get(key)
        if last is not None and t == last and self._last_uwb_seq.get(f.compid) != seq:
            pass  # two exchanges completed in the same microsecond: both are new
        else:
            reason = self._in_order(key, t)
            if reason is not None:
                st.drop(reason)
                return
        self._last_uwb_seq[f.compid] = seq
        out.append(_new(UwbRange, (t, now_us, anchor, rng, std, rssi, seq, flags, f.compid)))
        st.samples += 1

    def _on_esc_status(self, f: Frame, now_us: int, out: list[object]) -> None:
        (t, r0, r1, r2, r3, v0, v1, v2, v3, c0, c1, c2, c3, index) = _ESC.unpack(f.payload)
        reason = self._in_order(("esc", index), t)
        if reason is not None:
            self.stats.drop(reason)
            return
        k = M.RAD_S_PER_RPM  # ESC_STATUS.rpm: the companion's one rpm -> rad/s conversion
        out.append(_new(EscSample, (t, now_us, index, (r0 * k, r1 * k, r2 * k, r3 * k), (r0, r1, r2, r3),
                                    (v0, v1, v2, v3), (c0, c1, c2, c3))))
        self.stats.samples += 1

    def _on_attitude(self, f: Frame, now_us: int, out: list[object]) -> None:
        t_ms, roll, pitch, yaw, p, q, r = _ATT.unpack(f.payload)
        if not math.isfinite(roll + pitch + yaw + p + q + r):
            self.stats.drop("nan")
            return
        q_enu = frames.quat_ned_frd_to_enu_flu(frames.quat_from_euler_zyx(roll, pitch, yaw))
        out.append(AttitudeSample(t_ms * 1000, now_us, q_enu, frames.frd_xyz_to_flu(p, q, r),
                                  frames.yaw_ned_to_enu(yaw)))

    def _on_local_position(self, f: Frame, now_us: int, out: list[object]) -> None:
        t_ms, x, y, z, vx, vy, vz = _LPOS.unpack(f.payload)
        if not math.isfinite(x + y + z + vx + vy + vz):
            self.stats.drop("nan")
            return
        out.append(LocalPosition(t_ms * 1000, now_us, frames.ned_xyz_to_enu(x, y, z),
                                 frames.ned_xyz_to_enu(vx, vy, vz)))

    # ------------------------------------------------------------------------------------ vehicle state
    def _on_heartbeat(self, f: Frame, now_us: int, out: list[object]) -> None:
        custom, mav_type, autopilot, base, sys_status, _ver = _HB.unpack(f.payload)
        if f.compid != self.target_component:
            return  # another component of the vehicle (camera, tag, ...): not the autopilot's heartbeat
        if autopilot == M.MAV_AUTOPILOT_INVALID or mav_type in _NOT_AUTOPILOT_TYPES:
            self.stats.drop("not_autopilot")
            return
        if self.target_system is None:
            if self.config.target_system is not None and f.sysid != self.config.target_system:
                self.stats.drop("wrong_sysid")
                return
            self.target_system = f.sysid
        self.last_heartbeat_us = now_us
        self._hb = (custom, mav_type, autopilot, base, sys_status, f.compid)
        if self.state != LinkState.CONNECTED:
            previous = self.state
            self.state = LinkState.CONNECTED
            if previous == LinkState.LOST:
                self._last_t.clear()  # the vehicle may have rebooted: its clock may restart
                self._offset.reset()
            self.streams.on_connected(now_us)
            self.deadline_changed = True
            out.append(LinkStateChanged(now_us, LinkState.CONNECTED, previous, f.sysid, f.compid, now_us))
            self._submit_stream_requests(now_us, out)
        self._emit_status(now_us, out)

    def _on_sys_status(self, f: Frame, now_us: int, out: list[object]) -> None:
        vals = _SYS.unpack(f.payload)
        present, enabled, health, load, voltage_mv, _current, *_rest = vals
        remaining = vals[12]
        self._sys = (present, enabled, health,
                     load / 1000.0,
                     voltage_mv / 1000.0 if voltage_mv != _UINT16_MAX else math.nan,
                     remaining / 100.0 if remaining >= 0 else math.nan)

    def _on_extended_sys_state(self, f: Frame, now_us: int, out: list[object]) -> None:
        _vtol, landed = _EXT.unpack(f.payload)
        try:
            state = LandedState(landed)
        except ValueError:
            state = LandedState.UNDEFINED
        if state != self._landed:
            self._landed = state
            if self._hb is not None:
                self._emit_status(now_us, out)

    def _emit_status(self, now_us: int, out: list[object]) -> None:
        if self._hb is None:
            return
        custom, mav_type, autopilot, base, sys_status, compid = self._hb
        present = enabled = health = None
        load = voltage = remaining = math.nan
        if self._sys is not None:
            present, enabled, health, load, voltage, remaining = self._sys
        self.status = VehicleStatus(
            now_us, self.target_system or 0, compid, bool(base & M.MAV_MODE_FLAG_SAFETY_ARMED),
            PX4.px4_mode_name(custom), (custom >> 16) & 0xFF, (custom >> 24) & 0xFF, base, custom, sys_status,
            mav_type, autopilot, self._landed, present, enabled, health, voltage, remaining, load)
        out.append(self.status)

    def _on_statustext(self, f: Frame, now_us: int, out: list[object]) -> None:
        severity, raw, text_id, chunk = _TEXT.unpack(f.payload)
        end = raw.find(b"\0")
        complete = end >= 0
        text = (raw[:end] if complete else raw).decode("utf-8", errors="replace")
        if text_id == 0:
            out.append(StatusText(now_us, f.sysid, f.compid, severity, text))
            return
        key = (f.sysid, f.compid, text_id)
        parts = self._text_parts.setdefault(key, {})
        parts[chunk] = text
        if complete or len(parts) >= 20:  # 20 chunks × 50 bytes: the longest text we reassemble
            del self._text_parts[key]
            text = "".join(parts[k] for k in sorted(parts))
            out.append(StatusText(now_us, f.sysid, f.compid, severity, text))
        while len(self._text_parts) > 16:  # texts whose last chunk never came
            del self._text_parts[next(iter(self._text_parts))]

    # ------------------------------------------------------------------------------------------- answers
    def _on_command_ack(self, f: Frame, now_us: int, out: list[object]) -> None:
        command, result, progress, param2, tsys, tcomp = _ACK_SPEC.struct.unpack(f.payload)
        if tsys not in (0, self.config.system_id) or tcomp not in (0, self.config.component_id):
            self.stats.drop("not_for_us")
            return
        ack = CommandAck(now_us, f.sysid, f.compid, command, result, progress, param2)
        out.append(ack)
        self.deadline_changed = True  # a command may now wait for a second ACK, or the next one may start
        self._route(self.commands.on_ack(ack, now_us), now_us, out)

    def _on_command_long(self, f: Frame, now_us: int, out: list[object]) -> None:
        vals = _CMD.unpack(f.payload)
        command, tsys, tcomp = vals[7], vals[8], vals[9]
        if tsys == self.config.system_id and tcomp == self.config.component_id:
            out.append(self.encoder.encode(_ACK_SPEC, _ACK_SPEC.struct.pack(
                command, int(M.MavResult.UNSUPPORTED), 0, 0, f.sysid, f.compid)))

    def _on_timesync(self, f: Frame, now_us: int, out: list[object]) -> None:
        tc1, ts1 = _TSYNC_SPEC.struct.unpack(f.payload)
        if tc1 != 0 or not self.config.answer_timesync:
            return
        t = self.vehicle_time_us(now_us)
        if t is not None:
            out.append(self.encoder.encode(_TSYNC_SPEC, _TSYNC_SPEC.struct.pack(t * 1000, ts1)))

    def _on_ping(self, f: Frame, now_us: int, out: list[object]) -> None:
        t, seq, tsys, tcomp = _PING_SPEC.struct.unpack(f.payload)
        if tsys == 0 and tcomp == 0:
            out.append(self.encoder.encode(_PING_SPEC, _PING_SPEC.struct.pack(t, seq, f.sysid, f.compid)))

    # ============================================================================================ time
    def on_tick(self, now_us: int) -> list[object]:
        """Heartbeat, vehicle-loss watchdog, command retries/timeouts, stream requests and rate checks."""
        out: list[object] = []
        if now_us >= self._next_heartbeat_us:
            out.append(self.heartbeat())
            self._next_heartbeat_us += self.config.heartbeat_interval_us
            if self._next_heartbeat_us <= now_us:  # the caller stalled: no burst of heartbeats
                self._next_heartbeat_us = now_us + self.config.heartbeat_interval_us
        if (self.state == LinkState.CONNECTED and self.last_heartbeat_us is not None
                and now_us - self.last_heartbeat_us >= self.config.vehicle_timeout_us):
            self.state = LinkState.LOST
            for token in self.streams.on_lost():
                out += self.commands.cancel(token, now_us)
            out.append(LinkStateChanged(now_us, LinkState.LOST, LinkState.CONNECTED, self.target_system or 0,
                                        self.target_component, self.last_heartbeat_us))
        self._route(self.commands.on_tick(now_us), now_us, out)
        if self.state == LinkState.CONNECTED:
            self._submit_stream_requests(now_us, out)
            out += self.streams.on_tick(now_us)
        return out

    def next_deadline_us(self) -> int:
        """When :meth:`on_tick` has something to do next."""
        t = self._next_heartbeat_us
        if self.state == LinkState.CONNECTED and self.last_heartbeat_us is not None:
            t = min(t, self.last_heartbeat_us + self.config.vehicle_timeout_us)
        c = self.commands.next_deadline_us()
        if c is not None:
            t = min(t, c)
        if self.state == LinkState.CONNECTED:
            s = self.streams.next_deadline_us()
            if s is not None:
                t = min(t, s)
        return t

    def vehicle_time_us(self, now_us: int) -> int | None:
        """Estimated vehicle (boot) time at ``now_us``, from the HIGHRES_IMU stamps (None before any)."""
        off = self._offset.estimate()
        return None if off is None else now_us + off

    def rates(self, now_us: int) -> dict[str, StreamRate]:
        """Requested/expected vs measured rates (see :class:`~companion.link.stream_rates.StreamManager`)."""
        return self.streams.rates(now_us)

    # ======================================================================================== commands
    def command(self, command: int, params: Params | Sequence[float | None], now_us: int, *,
                call: str | None = None) -> tuple[int, list[object]]:
        """Submit a COMMAND_LONG to the vehicle; returns ``(token, outputs)``; the :class:`CommandOutcome`
        with that token ends it. Raises :class:`NotConnected` unless the vehicle is connected."""
        call = call or f"command({command})"
        if self.state != LinkState.CONNECTED or self.target_system is None:
            raise NotConnected(call)
        p = nan_params(*params) if len(params) < 7 or any(v is None for v in params) else tuple(params)
        token, outs = self.commands.submit(command, p, self.target_system, self.target_component,  # type: ignore
                                           now_us, call)
        return token, outs

    def _submit_stream_requests(self, now_us: int, out: list[object]) -> None:
        if self.target_system is None:
            return
        for name, msgid, interval_us in self.streams.due_requests(now_us):
            token, outs = self.commands.submit(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                               nan_params(msgid, interval_us, 0.0), self.target_system,
                                               self.target_component, now_us, f"set_message_interval({name})")
            self.streams.request_submitted(name, token)
            out += outs

    def _route(self, outs: list[object], now_us: int, out: list[object]) -> None:
        for o in outs:
            if isinstance(o, CommandOutcome) and self.streams.on_outcome(o, now_us):
                continue  # one of our stream requests: not an event for the user
            out.append(o)

    # ================================================================================ command helpers
    @staticmethod
    def arm_params(arm: bool = True, force: bool = False) -> Params:
        return nan_params(1.0 if arm else 0.0, float(M.ARM_FORCE_MAGIC) if force else 0.0)

    def set_mode_params(self, name: str) -> Params:
        """DO_SET_MODE params for a PX4 mode name (base_mode: CUSTOM, plus ARMED while armed, as MAVSDK)."""
        main, sub = PX4.px4_mode(name)
        armed = self.status is not None and self.status.armed
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return nan_params(float(base), float(main), float(sub))

    # ================================================================================ outbound frames
    def _target(self) -> tuple[int, int]:
        return (self.target_system or 0, self.target_component)

    def _framed(self, spec_name: str, payload: bytes) -> bytes:
        return self.encoder.encode(SPEC_BY_NAME[spec_name], payload)

    def heartbeat(self) -> bytes:
        """The companion's HEARTBEAT frame."""
        return self._framed("HEARTBEAT", outbound.heartbeat_payload())

    def odometry(self, t_us: int, position_enu_m: Sequence[float], q_enu_flu: Sequence[float] | None = None,
                 **kwargs: object) -> bytes:
        """ODOMETRY frame (external vision); arguments of :func:`companion.link.outbound.odometry_payload`
        (the frame id comes from ``config.odometry_frame``)."""
        return self._framed("ODOMETRY", outbound.odometry_payload(
            t_us, position_enu_m, q_enu_flu, frame_id=self.config.odometry_frame, **kwargs))  # type: ignore

    def position_target(self, now_us: int, **kwargs: object) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED frame; arguments of
        :func:`companion.link.outbound.position_target_payload` (ENU)."""
        return self._framed("SET_POSITION_TARGET_LOCAL_NED",
                            outbound.position_target_payload(now_us, *self._target(), **kwargs))  # type: ignore

    def attitude_target(self, now_us: int, *, thrust: float,
                        body_rate_flu_rad_s: Sequence[float] | None = None,
                        q_enu_flu: Sequence[float] | None = None) -> bytes:
        """SET_ATTITUDE_TARGET frame (rates FLU rad/s and/or attitude, thrust 0..1)."""
        return self._framed("SET_ATTITUDE_TARGET", outbound.attitude_target_payload(
            now_us, *self._target(), thrust=thrust, body_rate_flu_rad_s=body_rate_flu_rad_s,
            q_enu_flu=q_enu_flu))

    def motor_thrust(self, t_us: int, thrust_n: Sequence[float]) -> bytes:
        """MOTOR_THRUST_SETPOINT frame (N per motor, NaN = off)."""
        return self._framed("MOTOR_THRUST_SETPOINT",
                            outbound.motor_thrust_payload(t_us, *self._target(), thrust_n))

