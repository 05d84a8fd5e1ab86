"""The one place where project frames (ENU world, FLU body) meet MAVLink frames (NED, FRD): the vehicle's
streams and the companion's link both convert here.

``docs/conventions.md``: ``p_NED = (p_y, p_x, -p_z)``, ``v_FRD = (v_x, -v_y, -v_z)``,
``R_NED_FRD = T_NED_ENU · R_ENU_FLU · T_FLU_FRD``, ``yaw_NED = π/2 − yaw_ENU``. A vehicle flying north has
``+y`` in ENU and ``+x`` in NED. Quaternions are scalar first ``(w, x, y, z)`` and represent body -> world.

Both frame changes are proper rotations of 180°, so each map is its own inverse:

- ``T_NED_ENU = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]`` (180° about ``(1, 1, 0)/√2``, ``q = (0, √½, √½, 0)``),
- ``T_FLU_FRD = diag(1, -1, -1)`` (180° about x, ``q = (0, 1, 0, 0)``).

Covariances transform as ``Σ' = M Σ Mᵀ``. MAVLink ODOMETRY carries two 6×6 covariances as the 21-element upper
triangle, row-major (``pose_covariance``: x, y, z, roll, pitch, yaw; ``velocity_covariance``: vx, vy, vz,
rollspeed, pitchspeed, yawspeed), NaN in the first element when unknown. The pose block is world position +
body attitude error (PX4: "orientation variance expressed in body frame"), so
``M = blkdiag(T_NED_ENU, T_FLU_FRD)``;
the velocity block uses ``T_NED_ENU`` for a world velocity or ``T_FLU_FRD`` for a body velocity, and
``T_FLU_FRD`` for the body rates.

Vector functions take and return plain tuples (numpy arrays are accepted as inputs): they run per message at
up to 1 kHz, where tuples are several times faster than small numpy arrays. Covariance functions use numpy.
Nothing here reads a clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwbproto.rotation import (
    euler_zyx_from_quat,
    quat_canonical,
    quat_from_euler_zyx,
    quat_mul,
    quat_rotate,
    wrap_pi,
    yaw_from_quat,
)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH
_S = math.sqrt(0.5)
Q_NED_ENU: Quat = (0.0, _S, _S, 0.0)
Q_FLU_FRD: Quat = (0.0, 1.0, 0.0, 0.0)
T_NED_ENU: NDArray[np.float64] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_FLU_FRD: NDArray[np.float64] = np.diag([1.0, -1.0, -1.0])
_UPPER = np.triu_indices(6)  # row-major upper triangle, the MAVLink order

__all__ = [
    "enu_to_ned", "ned_to_enu", "flu_to_frd", "frd_to_flu", "frd_xyz_to_flu", "ned_xyz_to_enu", "quat_mul",
    "quat_rotate",
    "quat_enu_flu_to_ned_frd", "quat_ned_frd_to_enu_flu", "quat_from_euler_zyx", "euler_zyx_from_quat",
    "yaw_enu_to_ned", "yaw_ned_to_enu", "yaw_rate_enu_to_ned", "yaw_rate_ned_to_enu", "wrap_pi",
    "quat_from_yaw_enu", "yaw_enu_from_quat",
    "pose_covariance_enu_flu_to_ned_frd", "pose_covariance_ned_frd_to_enu_flu",
    "velocity_covariance_to_mavlink", "covariance_to_upper_triangle", "covariance_from_upper_triangle",
    "diagonal_covariance", "pose_covariance_mavlink_triangle", "velocity_covariance_mavlink_triangle",
    "variances_mavlink_triangle", "ned_variances_to_enu", "LocalProjection", "EARTH_RADIUS_M",
]


# ---------------------------------------------------------------------------------------------------- vectors
def enu_to_ned(v: Sequence[float]) -> Vec3:
    """World vector ENU -> NED: ``(n, e, d) = (y, x, -z)``."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """World vector NED -> ENU: ``(e, n, u) = (y, x, -z)`` (the same map)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def frd_xyz_to_flu(x: float, y: float, z: float) -> Vec3:
    """Hot-path form of :func:`frd_to_flu` for three floats already unpacked from a payload."""
    return (x, -y, -z)


def ned_xyz_to_enu(x: float, y: float, z: float) -> Vec3:
    """Hot-path form of :func:`ned_to_enu` for three floats already unpacked from a payload."""
    return (y, x, -z)


def flu_to_frd(v: Sequence[float]) -> Vec3:
    """Body vector FLU -> FRD: ``(x, -y, -z)`` (also body rates p, q, r)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def frd_to_flu(v: Sequence[float]) -> Vec3:
    """Body vector FRD -> FLU: ``(x, -y, -z)``."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


# ------------------------------------------------------------------------------------------------ quaternions
def quat_enu_flu_to_ned_frd(q_enu_flu: Sequence[float]) -> Quat:
    """Attitude ``q_ENU_FLU`` -> ``q_NED_FRD`` (normalised, scalar part >= 0)."""
    return quat_canonical(quat_mul(quat_mul(Q_NED_ENU, q_enu_flu), Q_FLU_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd: Sequence[float]) -> Quat:
    """Attitude ``q_NED_FRD`` -> ``q_ENU_FLU`` (normalised, scalar part >= 0)."""
    return quat_canonical(quat_mul(quat_mul(Q_NED_ENU, q_ned_frd), Q_FLU_FRD))


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading ENU (from east towards north) -> NED (from north towards east), wrapped to [-π, π)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading NED -> ENU (the same formula)."""
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def yaw_rate_enu_to_ned(rate_rad_s: float) -> float:
    """Yaw rate about world up -> about world down."""
    return -float(rate_rad_s)


def yaw_rate_ned_to_enu(rate_rad_s: float) -> float:
    """Yaw rate about world down -> about world up."""
    return -float(rate_rad_s)


def quat_from_yaw_enu(yaw_enu_rad: float) -> Quat:
    """Level attitude with heading ``yaw_enu_rad`` (rotation about world up), ``q_ENU_FLU``."""
    return (math.cos(yaw_enu_rad / 2.0), 0.0, 0.0, math.sin(yaw_enu_rad / 2.0))


def yaw_enu_from_quat(q_enu_flu: Sequence[float]) -> float:
    """Heading (ENU yaw, rad) of an attitude ``q_ENU_FLU`` (ZYX Euler yaw)."""
    return yaw_from_quat(q_enu_flu)


# ------------------------------------------------------------------------------------------------ covariances
def _matrix6(cov: ArrayLike) -> NDArray[np.float64]:
    m = np.asarray(cov, dtype=np.float64)
    if m.shape != (6, 6):
        raise ValueError(f"covariance must have shape (6, 6), got {m.shape}")
    return m


class _SignedPermutation:
    """A signed permutation ``M`` (``(M v)_i = s_i v_{p_i}``), applied as ``M Σ Mᵀ`` by indexing, so that NaN
    entries (unknown variances) stay where they are instead of spreading through a matrix product."""

    def __init__(self, perm: tuple[int, ...], signs: tuple[float, ...]) -> None:
        self.perm = np.asarray(perm)
        self.signs = np.asarray(signs, dtype=np.float64)
        self.outer = np.outer(self.signs, self.signs)

    def congruence(self, m: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.outer * m[np.ix_(self.perm, self.perm)]


# (x, y, z) ENU -> NED: (y, x, -z); (a, b, c) FLU -> FRD: (a, -b, -c). Both maps are their own inverses.
_M_POSE = _SignedPermutation((1, 0, 2, 3, 4, 5), (1.0, 1.0, -1.0, 1.0, -1.0, -1.0))
_M_VEL_WORLD = _M_POSE
_M_VEL_BODY = _SignedPermutation((0, 1, 2, 3, 4, 5), (1.0, -1.0, -1.0, 1.0, -1.0, -1.0))


def pose_covariance_enu_flu_to_ned_frd(cov: ArrayLike) -> NDArray[np.float64]:
    """6×6 covariance of (position ENU, attitude error about body FLU axes) -> (position NED, attitude FRD)
    (a signed permutation, its own inverse)."""
    return _M_POSE.congruence(_matrix6(cov))


def pose_covariance_ned_frd_to_enu_flu(cov: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`pose_covariance_enu_flu_to_ned_frd` (the same map)."""
    return _M_POSE.congruence(_matrix6(cov))


def velocity_covariance_to_mavlink(cov: ArrayLike, *, body: bool) -> NDArray[np.float64]:
    """6×6 covariance of (velocity, body rates FLU) -> MAVLink frames.

    ``body=False``: velocity in world ENU (-> NED); ``body=True``: velocity in body FLU (-> FRD). Its own
    inverse.
    """
    return (_M_VEL_BODY if body else _M_VEL_WORLD).congruence(_matrix6(cov))


# The same congruences written straight into MAVLink's 21-element upper triangle (no 6×6 temporaries): the
# element (i, j), i <= j, of ``M Σ Mᵀ`` is ``s_i s_j Σ[p_i, p_j]``. Used per ODOMETRY message.
def _tri_plan(sp: _SignedPermutation) -> tuple[tuple[int, float], ...]:
    plan = []
    for i in range(6):
        for j in range(i, 6):
            plan.append((int(sp.perm[i]) * 6 + int(sp.perm[j]), float(sp.signs[i] * sp.signs[j])))
    return tuple(plan)


_TRI_POSE = _tri_plan(_M_POSE)
_TRI_VEL_WORLD = _tri_plan(_M_VEL_WORLD)
_TRI_VEL_BODY = _tri_plan(_M_VEL_BODY)
_TRI_DIAG = (0, 6, 11, 15, 18, 20)  # positions of the diagonal in the upper triangle


def _flat36(cov: ArrayLike) -> list[float]:
    if isinstance(cov, np.ndarray):
        if cov.shape != (6, 6):
            raise ValueError(f"covariance must have shape (6, 6), got {cov.shape}")
        return cov.ravel().tolist()  # type: ignore[no-any-return]
    return _matrix6(cov).ravel().tolist()  # type: ignore[no-any-return]


def pose_covariance_mavlink_triangle(cov: ArrayLike) -> list[float]:
    """ODOMETRY ``pose_covariance`` (NED/FRD upper triangle) of a 6×6 (position ENU, attitude FLU) covariance;
    equal to ``covariance_to_upper_triangle(pose_covariance_enu_flu_to_ned_frd(cov))``."""
    flat = _flat36(cov)
    return [s * flat[k] for k, s in _TRI_POSE]


def velocity_covariance_mavlink_triangle(cov: ArrayLike, *, body: bool) -> list[float]:
    """ODOMETRY ``velocity_covariance`` upper triangle of a 6×6 (velocity, body rates FLU) covariance."""
    flat = _flat36(cov)
    return [s * flat[k] for k, s in (_TRI_VEL_BODY if body else _TRI_VEL_WORLD)]


def variances_mavlink_triangle(first: Sequence[float] | None, second: Sequence[float] | None, *,
                               world_first: bool) -> list[float]:
    """Upper triangle of a diagonal covariance given as two 3-vectors of variances (None/NaN = unknown).

    ``world_first``: the first three are a world ENU vector's (permuted to NED); else a body FLU vector's
    (signs only, variances unchanged). The second three are always body FLU (attitude or rates).
    """
    tri = [0.0] * 21
    nan = math.nan
    a = (nan, nan, nan) if first is None else first
    b = (nan, nan, nan) if second is None else second
    d = ((float(a[1]), float(a[0]), float(a[2])) if world_first else (float(a[0]), float(a[1]), float(a[2])))
    for k, v in zip(_TRI_DIAG, d + (float(b[0]), float(b[1]), float(b[2])), strict=True):
        tri[k] = v
    return tri


def covariance_to_upper_triangle(cov: ArrayLike | None) -> list[float]:
    """21-element row-major upper triangle of a 6×6 covariance; ``None`` -> unknown (first element NaN)."""
    if cov is None:
        return [math.nan] + [0.0] * 20
    m = _matrix6(cov)
    return [float(x) for x in m[_UPPER]]


def covariance_from_upper_triangle(values: Sequence[float]) -> NDArray[np.float64]:
    """Symmetric 6×6 matrix from a 21-element row-major upper triangle."""
    if len(values) != 21:
        raise ValueError(f"an upper-triangle 6x6 covariance has 21 elements, got {len(values)}")
    m = np.zeros((6, 6))
    m[_UPPER] = np.asarray(values, dtype=np.float64)
    return m + np.triu(m, 1).T


def diagonal_covariance(first: Sequence[float] | None, second: Sequence[float] | None) -> NDArray[np.float64]:
    """6×6 diagonal covariance from two 3-vectors of variances (NaN/None entries -> NaN on the diagonal)."""
    d = [math.nan] * 6
    if first is not None:
        d[:3] = [float(x) for x in first]
    if second is not None:
        d[3:] = [float(x) for x in second]
    return np.diag(d)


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
