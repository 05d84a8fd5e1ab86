"""Ground truth from a simulator's HIL_STATE_QUATERNION, for evaluation only (never used in the loop).

The emulated PX4 (like PX4 SITL with its simulator) streams the simulated vehicle's true state as
HIL_STATE_QUATERNION on the onboard link (25 Hz) with the position as latitude/longitude/altitude. A real
vehicle sends none, and then the summary simply has no estimation error. The global position is mapped to the
local world frame with PX4's map projection (azimuthal equidistant on a sphere of radius 6 371 000 m) around
the vehicle's GPS_GLOBAL_ORIGIN (requested once with MAV_CMD_REQUEST_MESSAGE); vectors and the attitude go
through `uwbproto.frames` (the only NED/FRD ↔ ENU/FLU module).

`companion.link` decodes only the messages the runtime consumes and counts the rest as ``ignored``; this
module registers two extra decoders on the link's sans-I/O core (`TruthTap.install`, through
`VehicleLinkCore.set_decoder`). Resolution of
the wire format: 1e-7° ≈ 11 mm north, 7.5 mm east at 47° latitude, 1 mm up, 1 cm/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from uwbproto import frames
from uwbproto.framing import SPEC_BY_NAME, Frame

__all__ = ["TruthSample", "TruthTap", "local_from_global", "EARTH_RADIUS_M"]

EARTH_RADIUS_M = 6_371_000.0  # PX4 map projection (lib/geo)
_HIL = SPEC_BY_NAME["HIL_STATE_QUATERNION"]
_ORIGIN = SPEC_BY_NAME["GPS_GLOBAL_ORIGIN"]


@dataclass(frozen=True, slots=True)
class TruthSample:
    """True state at vehicle time ``t_us``: position m, velocity m/s (world ENU), attitude R_WB (wxyz)."""

    t_us: int
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]


def local_from_global(lat_deg: float, lon_deg: float, lat0_deg: float,
                      lon0_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to a reference: azimuthal equidistant (PX4 lib/geo)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    sin0, cos0 = math.sin(lat0), math.cos(lat0)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_dlon = math.cos(lon - lon0)
    arg = max(-1.0, min(1.0, sin0 * sin_lat + cos0 * cos_lat * cos_dlon))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 0.0 else 1.0
    north = k * (cos0 * sin_lat - sin0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east


class TruthTap:
    """Decodes HIL_STATE_QUATERNION (and GPS_GLOBAL_ORIGIN) from the vehicle into `TruthSample` s.

    ``on_truth(sample)`` is called from the link's rx task; samples before the origin is known are counted in
    ``waiting_for_origin`` and dropped.
    """

    def __init__(self, on_truth: Callable[[TruthSample], None]) -> None:
        self.on_truth = on_truth
        self.origin: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL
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
        self.origin = (lat * 1e-7, lon * 1e-7, alt * 1e-3)

    def _on_hil_state(self, f: Frame, now_us: int, out: list[object]) -> None:
        (t, qw, qx, qy, qz, _p, _q, _r, lat, lon, alt, vx, vy, vz, *_rest) = _HIL.struct.unpack(f.payload)
        if self.origin is None:
            self.waiting_for_origin += 1
            return
        if not math.isfinite(qw + qx + qy + qz):
            self.rejected += 1
            return
        lat0, lon0, alt0 = self.origin
        north, east = local_from_global(lat * 1e-7, lon * 1e-7, lat0, lon0)
        pos = frames.ned_xyz_to_enu(north, east, -(alt * 1e-3 - alt0))
        vel = frames.ned_xyz_to_enu(vx * 0.01, vy * 0.01, vz * 0.01)
        q = frames.quat_ned_frd_to_enu_flu((qw, qx, qy, qz))
        self.samples += 1
        self.on_truth(TruthSample(int(t), pos, vel, q))
