"""The one place of ``sitl`` where project frames (ENU world, FLU body) meet MAVLink frames (NED, FRD).

``docs/conventions.md``: ``p_NED = (p_y, p_x, -p_z)``, ``v_FRD = (v_x, -v_y, -v_z)``,
``R_NED_FRD = T_NED_ENU · R_ENU_FLU · T_FLU_FRD``, ``yaw_NED = π/2 − yaw_ENU``. A vehicle flying north has ``+y``
in ENU and ``+x`` in NED. Quaternions are scalar first ``(w, x, y, z)`` and represent body -> world.

Also here: the local tangent-plane projection between geodetic coordinates and a local frame around a reference
(home / global origin). It is PX4's ``MapProjection`` (azimuthal equidistant projection on a sphere of radius
6 371 000 m, ``src/lib/geo``), so positions round-trip exactly as PX4's would; over the few hundred metres of a
flight it coincides with the flat-earth (equirectangular) approximation to millimetres.

All functions are pure, take and return plain tuples of floats (numpy arrays are accepted as inputs), and never
read a clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH
_S = math.sqrt(0.5)
Q_NED_ENU: Quat = (0.0, _S, _S, 0.0)  # rotation taking ENU coordinates to NED (180° about (1,1,0)/√2)
Q_FLU_FRD: Quat = (0.0, 1.0, 0.0, 0.0)  # 180° about x


# ---------------------------------------------------------------------------------------------------- vectors
def enu_to_ned(v: Sequence[float]) -> Vec3:
    """World vector ENU -> NED: ``(n, e, d) = (y, x, -z)``."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """World vector NED -> ENU: ``(e, n, u) = (y, x, -z)`` (the map is its own inverse)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def flu_to_frd(v: Sequence[float]) -> Vec3:
    """Body vector FLU -> FRD: ``(x, -y, -z)`` (also for body rates p, q, r)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def frd_to_flu(v: Sequence[float]) -> Vec3:
    """Body vector FRD -> FLU: ``(x, -y, -z)``."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


# ------------------------------------------------------------------------------------------------ quaternions
def quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product ``a ⊗ b`` (scalar first)."""
    a0, a1, a2, a3 = (float(x) for x in a)
    b0, b1, b2, b3 = (float(x) for x in b)
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


def _canonical(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not (n > 0.0 and math.isfinite(n)):
        return q  # NaN/zero stay visible to the caller
    s = (1.0 if q[0] >= 0.0 else -1.0) / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def quat_enu_flu_to_ned_frd(q_enu_flu: Sequence[float]) -> Quat:
    """Attitude ``q_ENU_FLU`` (body FLU -> world ENU) to ``q_NED_FRD``; normalised, scalar part >= 0."""
    return _canonical(quat_mul(quat_mul(Q_NED_ENU, q_enu_flu), Q_FLU_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd: Sequence[float]) -> Quat:
    """Attitude ``q_NED_FRD`` to ``q_ENU_FLU`` (both rotations are their own inverses)."""
    return _canonical(quat_mul(quat_mul(Q_NED_ENU, q_ned_frd), Q_FLU_FRD))


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """Rotate vector ``v`` by unit quaternion ``q``: ``R(q) v``."""
    w, x, y, z = (float(c) for c in q)
    vx, vy, vz = (float(c) for c in v)
    # t = 2 q_vec × v ; v' = v + w t + q_vec × t
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


def quat_to_rotation_matrix(q: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """Rotation matrix (rows) of a unit quaternion."""
    w, x, y, z = (float(c) for c in q)
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def euler_zyx_from_quat(q: Sequence[float]) -> Vec3:
    """(roll, pitch, yaw) in rad of ``R = Rz(yaw) Ry(pitch) Rx(roll)``; for ``q_NED_FRD`` these are MAVLink's
    ATTITUDE angles (yaw from north towards east)."""
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> Quat:
    """Inverse of :func:`euler_zyx_from_quat`."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading: ENU yaw (from east towards north) -> NED yaw (from north towards east), wrapped."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Inverse of :func:`yaw_enu_to_ned` (the same formula)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def yaw_rate_enu_to_ned(rate_rad_s: float) -> float:
    """Yaw rate about world up -> about world down."""
    return -rate_rad_s


def ned_variances_to_enu(var_ned: Sequence[float]) -> Vec3:
    """Diagonal variances of a world vector (xx, yy, zz) NED -> ENU (a permutation; signs do not matter)."""
    return (float(var_ned[1]), float(var_ned[0]), float(var_ned[2]))


# ------------------------------------------------------------------------------------- geodetic projection
class LocalProjection:
    """PX4's map projection (azimuthal equidistant) around a reference point.

    Parameters
    ----------
    lat0_deg, lon0_deg : float — reference latitude and longitude, degrees (WGS-84 values on a sphere)
    alt0_m : float — reference altitude AMSL, m (local ``up = alt - alt0``)
    """

    __slots__ = ("lat0_deg", "lon0_deg", "alt0_m", "_lat0", "_lon0", "_sin0", "_cos0")

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float = 0.0) -> None:
        if not (-90.0 <= lat0_deg <= 90.0 and -180.0 <= lon0_deg <= 180.0):
            raise ValueError(f"reference outside the globe: lat {lat0_deg} deg, lon {lon0_deg} deg")
        self.lat0_deg, self.lon0_deg, self.alt0_m = float(lat0_deg), float(lon0_deg), float(alt0_m)
        self._lat0 = math.radians(lat0_deg)
        self._lon0 = math.radians(lon0_deg)
        self._sin0 = math.sin(self._lat0)
        self._cos0 = math.cos(self._lat0)

    def project(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Geodetic -> local ``(north_m, east_m)``."""
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_dlon = math.cos(lon - self._lon0)
        arg = max(-1.0, min(1.0, self._sin0 * sin_lat + self._cos0 * cos_lat * cos_dlon))
        c = math.acos(arg)
        k = c / math.sin(c) if abs(c) > 0.0 else 1.0
        north = k * (self._cos0 * sin_lat - self._sin0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
        east = k * cos_lat * math.sin(lon - self._lon0) * EARTH_RADIUS_M
        return (north, east)

    def reproject(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Local ``(north_m, east_m)`` -> geodetic ``(lat_deg, lon_deg)``."""
        x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if not abs(c) > 0.0:
            return (self.lat0_deg, self.lon0_deg)
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * self._sin0 + x * sin_c * self._cos0 / c)
        lon = self._lon0 + math.atan2(y * sin_c, c * self._cos0 * cos_c - x * self._sin0 * sin_c)
        return (math.degrees(lat), (math.degrees(lon) + 180.0) % 360.0 - 180.0)

    def enu_from_global(self, lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
        """Geodetic + AMSL altitude -> local ENU position, m."""
        north, east = self.project(lat_deg, lon_deg)
        return (east, north, alt_m - self.alt0_m)

    def global_from_enu(self, p_enu: Sequence[float]) -> tuple[float, float, float]:
        """Local ENU position, m -> ``(lat_deg, lon_deg, alt_amsl_m)``."""
        lat, lon = self.reproject(float(p_enu[1]), float(p_enu[0]))
        return (lat, lon, self.alt0_m + float(p_enu[2]))
