"""Decoders the link installs on request for messages only some consumers need (``VehicleLinkCore.set_decoder``).

They are part of the MAVLink boundary, so they live here with the rest of it: NED/FRD and wire units are
converted to world ENU / body FLU and SI units before anything leaves this module.

- `TruthTap`: the simulator's ground truth, HIL_STATE_QUATERNION (position as lat/lon/alt around
  GPS_GLOBAL_ORIGIN, PX4's map projection) -> `TruthSample` in world ENU. Evaluation only: a real vehicle does not
  send it.
- `ActuatorTap`: PX4's motor outputs, SERVO_OUTPUT_RAW (PWM µs per output; the emulated PX4 sends
  ``1000 + 1000 u`` with u the allocator's normalised thrust 0…1, 900 when disarmed) -> `ActuatorOutputs`
  (normalised u per motor, NaN when disarmed). ACTUATOR_OUTPUT_STATUS is not streamed by the SITL.

A consumer requests the stream at the rate it needs (``LinkConfig.stream_rates_hz``) so that the link's flood limit
and rate verification know it, then calls ``tap.install(link)``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from uwbproto import frames
from uwbproto.framing import SPEC_BY_NAME, Frame

__all__ = ["ActuatorOutputs", "ActuatorTap", "SERVO_OUTPUT_RAW", "TruthSample", "TruthTap"]

_HIL = SPEC_BY_NAME["HIL_STATE_QUATERNION"]
_ORIGIN = SPEC_BY_NAME["GPS_GLOBAL_ORIGIN"]
SERVO_OUTPUT_RAW = SPEC_BY_NAME["SERVO_OUTPUT_RAW"]


@dataclass(frozen=True, slots=True)
class TruthSample:
    """True state at vehicle time ``t_us``: position m, velocity m/s (world ENU), attitude R_WB (wxyz)."""

    t_us: int
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]


class TruthTap:
    """Decodes HIL_STATE_QUATERNION (and GPS_GLOBAL_ORIGIN) from the vehicle into `TruthSample` s.

    ``on_truth(sample)`` is called from the link's rx task; samples before the origin is known are counted in
    ``waiting_for_origin`` and dropped.
    """

    def __init__(self, on_truth: Callable[[TruthSample], None]) -> None:
        self.on_truth = on_truth
        self.origin: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
        self._projection: frames.LocalProjection | None = None  # PX4's map projection around the origin
        self.samples = 0
        self.waiting_for_origin = 0
        self.rejected = 0

    def install(self, link: object) -> None:
        """Register the decoders on ``link.core`` (a `companion.link.VehicleLink`, its `set_decoder` hook)."""
        core = link.core  # type: ignore[attr-defined]
        core.set_decoder(_HIL.msgid, self._on_hil_state)
        core.set_decoder(_ORIGIN.msgid, self._on_origin)

    def _on_origin(self, f: Frame, now_us: int, out: list[object]) -> None:
        lat, lon, alt, _t = _ORIGIN.struct.unpack(f.payload)
        try:
            proj = frames.LocalProjection(lat * 1e-7, lon * 1e-7, alt * 1e-3)
        except ValueError:  # an origin off the globe: keep the last good one
            self.rejected += 1
            return
        self.origin = (proj.lat0_deg, proj.lon0_deg, proj.alt0_m)
        self._projection = proj

    def _on_hil_state(self, f: Frame, now_us: int, out: list[object]) -> None:
        (t, qw, qx, qy, qz, _p, _q, _r, lat, lon, alt, vx, vy, vz, *_rest) = _HIL.struct.unpack(f.payload)
        proj = self._projection
        if proj is None:
            self.waiting_for_origin += 1
            return
        if not math.isfinite(qw + qx + qy + qz):
            self.rejected += 1
            return
        pos = proj.enu_from_global(lat * 1e-7, lon * 1e-7, alt * 1e-3)
        vel = frames.ned_xyz_to_enu(vx * 0.01, vy * 0.01, vz * 0.01)
        q = frames.quat_ned_frd_to_enu_flu((qw, qx, qy, qz))
        self.samples += 1
        self.on_truth(TruthSample(int(t), pos, vel, q))


@dataclass(frozen=True, slots=True)
class ActuatorOutputs:
    """One SERVO_OUTPUT_RAW: ``u`` normalised motor outputs 0…1 (motor order), NaN when disarmed (PWM below
    the minimum); ``rx_us`` loop time of the decode, ``t_us`` the vehicle's 32-bit stamp unwrapped."""

    t_us: int
    rx_us: int
    u: tuple[float, ...]

    @property
    def armed(self) -> bool:
        for x in self.u:
            if x != x:  # NaN
                return False
        return True


class ActuatorTap:
    """Decodes SERVO_OUTPUT_RAW into `ActuatorOutputs` (``latest``); PWM → u with the configured range.

    The last `HISTORY` outputs are kept (``history``, oldest first) so that a consumer of a block of IMU samples
    pairs each sample with the output the vehicle had sent by its stamp (`at`), whatever the block's length."""

    HISTORY = 32  #: outputs kept: 64 ms at PX4's 500 Hz, more than any block of IMU samples

    def __init__(self, pwm_min_us: int = 1000, pwm_max_us: int = 2000, n_motors: int = 4) -> None:
        self.pwm_min = pwm_min_us
        self.span = float(pwm_max_us - pwm_min_us)
        self.n = n_motors
        self.latest: ActuatorOutputs | None = None
        self.history: deque[ActuatorOutputs] = deque(maxlen=self.HISTORY)
        self.samples = 0
        self._link: object | None = None
        self._last_t32: int | None = None
        self._wraps = 0

    def install(self, link: object) -> None:
        """Register the decoder on ``link.core`` (a `companion.link.VehicleLink`); module docstring."""
        link.core.set_decoder(SERVO_OUTPUT_RAW.msgid, self._on_servo)  # type: ignore[attr-defined]
        self._link = link

    def _on_servo(self, f: Frame, now_us: int, out: list[object]) -> None:
        vals = SERVO_OUTPUT_RAW.struct.unpack(f.payload)
        t32, pwm = int(vals[0]), vals[1:9]
        if self._last_t32 is not None and t32 < self._last_t32 - (1 << 31):
            self._wraps += 1  # the 32-bit µs stamp wrapped (every 71.6 min)
        self._last_t32 = t32
        lo, span = self.pwm_min, self.span
        u = tuple([(p - lo) / span if p >= lo else math.nan for p in pwm[: self.n]])
        self.record(ActuatorOutputs(t32 + (self._wraps << 32), now_us, u))

    def record(self, a: ActuatorOutputs) -> None:
        """One decoded output: the new ``latest``, appended to ``history``."""
        self.samples += 1
        self.latest = a
        self.history.append(a)

    def at(self, t_us: int) -> ActuatorOutputs | None:
        """The newest output received with a stamp at or before ``t_us`` (the oldest kept when every one is
        newer, None before the first): ``latest`` when the outputs are no newer than ``t_us``."""
        a = self.latest
        if a is None or a.t_us <= t_us:
            return a
        h = self.history
        if not h or h[-1] is not a:  # ``latest`` set from outside (a test's stand-in): nothing to search
            return a
        for k in range(len(h) - 2, -1, -1):
            if h[k].t_us <= t_us:
                return h[k]
        return h[0]
