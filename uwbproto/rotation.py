"""Rotations — the one implementation of quaternions, rotation matrices, rotation vectors and Euler angles.

Convention (``docs/conventions.md``), stated once for every function in this module:

* Quaternions are **Hamilton, scalar first**: ``q = (w, x, y, z)``. ``q_WB`` maps body vectors to world vectors,
  ``v_W = q ⊗ (0, v_B) ⊗ q* = R(q) v_B``, and products compose like matrices: ``R(p ⊗ q) = R(p) R(q)``.
* Rotation matrices are ``R_WB`` in the same sense; the hot-path form is 9 floats, row major
  ``(r00, r01, r02, r10, …, r22)``.
* A rotation vector ``v = θ n`` (rad) is the rotation by ``θ`` about the unit axis ``n``: ``R = exp([v×])``,
  ``q = (cos θ/2, sin θ/2 n)``. Its inverse returns the principal value ``|v| ≤ π``.
* Euler angles are **(roll, pitch, yaw)** in rad, always in this order, Z-Y-X intrinsic:
  ``R = Rz(yaw) Ry(pitch) Rx(roll)`` — yaw about the frame's z first, then pitch about the new y, then roll about
  the new x. This is the aerospace convention PX4 (``matrix::Eulerf``) and MAVLink (``ATTITUDE``) use. The formula
  is frame agnostic: applied to ``q_NED_FRD`` it gives the MAVLink angles, applied to ``q_ENU_FLU`` the project's
  (yaw from east towards north).
* Angles are wrapped to ``[-π, π)``.

Types: the single-rotation functions take floats or any 3-/4-sequence (tuples, lists, numpy arrays) and return
tuples of floats (``numpy.float64`` where the input held numpy scalars) — they run per sample at up to 1 kHz,
where a tuple is several times cheaper than a small numpy array. The exception is :func:`quat_to_matrix`, which
returns a 3×3 ``ndarray`` for linear-algebra callers. The ``*_batch`` functions take a leading sample axis,
``(..., 4)`` / ``(..., 3, 3)`` / ``(..., 3)``, and return arrays. Quaternion inputs are assumed unit norm unless a
function says otherwise (``quat_normalize``, ``quat_canonical``).

Pure: ``math`` and ``numpy`` only, no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Quat", "Vec3", "IDENTITY",
    "quat_mul", "quat_conj", "quat_normalize", "quat_canonical", "quat_rotate", "quat_rotate_inverse",
    "quat_to_matrix9", "quat_to_matrix", "quat_to_matrix_batch", "quat_from_matrix",
    "quat_from_rotvec", "quat_mul_rotvec", "rotvec_from_quat", "rotvec_from_quat_batch", "quat_conj_mul_batch",
    "quat_from_euler_zyx", "euler_zyx_from_quat", "euler_zyx_from_matrix_batch", "yaw_from_quat",
    "wrap_pi", "wrap_pi_batch",
]

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
FloatArray = NDArray[np.float64]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)

#: Below this angle (rad) the rotation-vector maps use their Taylor series (error < 1e-15), so 0/0 never occurs.
_SMALL_ANGLE_RAD = 1e-3
_SMALL_ANGLE2_RAD2 = _SMALL_ANGLE_RAD * _SMALL_ANGLE_RAD
_NAN_QUAT: Quat = (math.nan, math.nan, math.nan, math.nan)
#: |sin pitch| from which the Z-Y-X decomposition is treated as gimbal-locked (|cos pitch| < 1.5e-6).
_GIMBAL_LOCK_SIN = 1.0 - 1e-12


# ------------------------------------------------------------------------------------------- quaternion algebra
def quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(q: Sequence[float]) -> Quat:
    """Conjugate ``q* = (w, −x, −y, −z)``: the inverse rotation of a unit quaternion."""
    w, x, y, z = q
    return (w, -x, -y, -z)


def quat_normalize(q: Sequence[float]) -> Quat:
    """``q / |q|``. A zero or non-finite ``q`` is no rotation: returns NaNs, so the fault stays visible."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        return _NAN_QUAT
    inv = 1.0 / n
    return (float(w * inv), float(x * inv), float(y * inv), float(z * inv))


def quat_canonical(q: Sequence[float]) -> Quat:
    """The unit quaternion ``±q/|q|`` with ``w ≥ 0`` (q and −q are the same rotation). NaNs as `quat_normalize`."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        return _NAN_QUAT
    inv = (1.0 if w >= 0.0 else -1.0) / n
    return (float(w * inv), float(x * inv), float(y * inv), float(z * inv))


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """``R(q) v`` (body → world for ``q_WB``), without forming R: ``v + 2w (u × v) + 2 u × (u × v)``."""
    w, x, y, z = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


def quat_rotate_inverse(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """``R(q)ᵀ v`` (world → body for ``q_WB``)."""
    w, x, y, z = q
    return quat_rotate((w, -x, -y, -z), v)


# ------------------------------------------------------------------------------------------ rotation matrices
def quat_to_matrix9(w: float, x: float, y: float, z: float) -> tuple[float, float, float, float, float, float,
                                                                      float, float, float]:
    """``R(q)`` as 9 floats, row major — the hot-path form (the EKF, the physics), no numpy."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


_F64 = np.dtype(np.float64)


def quat_to_matrix(q: Sequence[float]) -> FloatArray:
    """``R(q)`` as a 3×3 ndarray (a float64 array's components by one ``tolist``, others by ``float``: the same
    floats either way, without a generator per call)."""
    w, x, y, z = q.tolist() if type(q) is np.ndarray and q.dtype is _F64 else map(float, q)
    return np.array(quat_to_matrix9(w, x, y, z)).reshape(3, 3)


def quat_to_matrix_batch(q: ArrayLike) -> FloatArray:
    """``R(q)`` for each quaternion, shape (..., 4) → (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[..., 0, 1] = 2.0 * (x * y - w * z)
    R[..., 0, 2] = 2.0 * (x * z + w * y)
    R[..., 1, 0] = 2.0 * (x * y + w * z)
    R[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[..., 1, 2] = 2.0 * (y * z - w * x)
    R[..., 2, 0] = 2.0 * (x * z - w * y)
    R[..., 2, 1] = 2.0 * (y * z + w * x)
    R[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def quat_from_matrix(R: Any) -> Quat:
    """The unit quaternion (``w ≥ 0``) of a rotation matrix given as 3 rows (nested sequences or a 3×3 array).

    Shepperd's method: the largest of w², x², y², z² is taken from the diagonal, so the division is always by a
    number ≥ ½ — accurate at every angle, including 180°. A slightly non-orthogonal R gives the nearest unit q.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return quat_canonical(q)


# ---------------------------------------------------------------------------------------- rotation vectors
def _half_angle_coefficients(theta2: float) -> tuple[float, float]:
    """(cos(θ/2), sin(θ/2)/θ) from θ², with the series below 1e-3 rad."""
    if theta2 < _SMALL_ANGLE2_RAD2:
        return 1.0 - theta2 / 8.0, 0.5 - theta2 / 48.0
    theta = math.sqrt(theta2)
    return math.cos(0.5 * theta), math.sin(0.5 * theta) / theta


def quat_from_rotvec(v: Sequence[float]) -> Quat:
    """The unit quaternion of the rotation vector ``v`` (rad): ``(cos θ/2, sin(θ/2)/θ · v)``, θ = |v|."""
    v0, v1, v2 = v
    c, s = _half_angle_coefficients(v0 * v0 + v1 * v1 + v2 * v2)
    return (c, s * v0, s * v1, s * v2)


def quat_mul_rotvec(w: float, x: float, y: float, z: float, t0: float, t1: float, t2: float) -> Quat:
    """``q ⊗ quat_from_rotvec(t)`` on plain floats — the hot path of attitude propagation and resets.

    ``R(q) exp([t×])``: the body-frame rotation ``t`` applied after ``q``. Not renormalised: the result is unit to
    rounding for a unit ``q``; callers that integrate for long renormalise (`quat_normalize`/`quat_canonical`).
    """
    theta2 = t0 * t0 + t1 * t1 + t2 * t2
    if theta2 < _SMALL_ANGLE2_RAD2:        # `_half_angle_coefficients`, inlined: a hot path
        c, s = 1.0 - theta2 / 8.0, 0.5 - theta2 / 48.0
    else:
        theta = math.sqrt(theta2)
        c, s = math.cos(0.5 * theta), math.sin(0.5 * theta) / theta
    bx, by, bz = s * t0, s * t1, s * t2
    return (w * c - x * bx - y * by - z * bz,
            w * bx + x * c + y * bz - z * by,
            w * by - x * bz + y * c + z * bx,
            w * bz + x * by - y * bx + z * c)


def rotvec_from_quat(q: Sequence[float]) -> Vec3:
    """The rotation vector (|v| ≤ π, rad) of a unit quaternion; ``q`` and ``−q`` give the same vector."""
    w, x, y, z = (float(c) for c in q)
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 * math.atan2(n, w) / n if n >= 1e-12 else 2.0 / max(w, 1e-300)
    return (scale * x, scale * y, scale * z)


def rotvec_from_quat_batch(q: ArrayLike) -> FloatArray:
    """`rotvec_from_quat` for each quaternion, shape (..., 4) → (..., 3)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0.0, -q, q)
    n = np.linalg.norm(q[..., 1:], axis=-1)
    ang = 2.0 * np.arctan2(n, q[..., 0])
    scale = np.where(n >= 1e-12, ang / np.maximum(n, 1e-300), 2.0 / np.maximum(q[..., 0], 1e-300))
    return scale[..., None] * q[..., 1:]


def quat_conj_mul_batch(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``a* ⊗ b`` for each pair, shape (..., 4): the rotation from ``a`` to ``b`` in the frame of ``a``."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], -a[..., 1], -a[..., 2], -a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


# ------------------------------------------------------------------------------------------------ Euler angles
def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> Quat:
    """The quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)``; angles in rad, in the order (roll, pitch, yaw)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_zyx_from_quat(q: Sequence[float]) -> Vec3:
    """(roll, pitch, yaw) in rad of a unit quaternion, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    pitch ∈ [−π/2, π/2] (its sine is clipped, so a quaternion a few ulp off unit norm never leaves asin's domain);
    roll and yaw ∈ [−π, π]. At gimbal lock (|sin pitch| within 1e-12 of 1, where roll's atan2 arguments are
    rounding noise) only roll ∓ yaw is defined: roll is set to 0 and yaw carries the rotation, as PX4's
    ``matrix::Euler`` does.
    """
    w, x, y, z = (float(c) for c in q)
    sinp = 2.0 * (w * y - z * x)
    if abs(sinp) >= _GIMBAL_LOCK_SIN:
        r02, r12 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x)
        if sinp > 0.0:
            return (0.0, 0.5 * math.pi, math.atan2(r12, r02))
        return (0.0, -0.5 * math.pi, math.atan2(-r12, -r02))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(sinp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def yaw_from_quat(q: Sequence[float]) -> float:
    """The Z-Y-X yaw (rad) of a unit quaternion — ``euler_zyx_from_quat(q)[2]`` without roll and pitch."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_zyx_from_matrix_batch(R: ArrayLike) -> FloatArray:
    """(roll, pitch, yaw) in rad of each ``R = Rz(yaw) Ry(pitch) Rx(roll)``, shape (..., 3, 3) → (..., 3).

    Same ranges and gimbal-lock rule as `euler_zyx_from_quat`.
    """
    R = np.asarray(R, dtype=float)
    sinp = np.clip(-R[..., 2, 0], -1.0, 1.0)
    lock = np.abs(sinp) >= _GIMBAL_LOCK_SIN
    sign = np.where(sinp > 0.0, 1.0, -1.0)
    roll = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    pitch = np.where(lock, sign * (0.5 * np.pi), np.arcsin(sinp))
    yaw = np.where(lock, np.arctan2(sign * R[..., 1, 2], sign * R[..., 0, 2]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


# ------------------------------------------------------------------------------------------------------ angles
def wrap_pi(a: float) -> float:
    """The angle ``a`` (rad) wrapped to ``[-π, π)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def wrap_pi_batch(a: ArrayLike) -> FloatArray:
    """`wrap_pi` elementwise on an array."""
    return np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
