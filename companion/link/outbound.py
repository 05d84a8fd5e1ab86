"""Payloads of what the companion sends: external-vision ODOMETRY and offboard setpoints (pure functions).

Inputs are in project frames (world ENU, body FLU) and SI units; :mod:`uwbproto.frames` converts them to
NED/FRD. Each builder returns the full-length payload of its message; the link frames it
(:class:`~companion.link.codec.FrameEncoder`).

ODOMETRY as PX4 v1.16 expects it (``mavlink_receiver.cpp::handle_message_odometry``, EKF2
``aid_sources/external_vision``; the decision is recorded in ``companion/link/README.md``):

- ``frame_id``: ``MAV_FRAME_LOCAL_FRD`` (20, default) or ``MAV_FRAME_LOCAL_NED`` (1). PX4 v1.16 accepts only
  LOCAL_NED/LOCAL_ENU/LOCAL_FRD/LOCAL_FLU for the pose (VISION_NED/ESTIM_NED/MOCAP_NED of older releases are
  ignored). LOCAL_FRD becomes EKF2 ``POSE_FRAME_FRD`` ("arbitrary heading reference"): with EV yaw fusion
  (``EKF2_EV_CTRL`` bit 3) EKF2 adopts our heading and fuses the position as sent, without it EKF2 rotates
  it by its own estimate of the frame offset. LOCAL_NED (``POSE_FRAME_NED``) is fused only while EKF2's
  heading is aligned to true north (``yaw_align``, from a magnetometer or GNSS): use it only for anchor frames
  surveyed in true ENU on vehicles with a north reference;
- ``child_frame_id``: ``MAV_FRAME_BODY_FRD`` (12) for a body-frame velocity, or the pose frame for a
  world-frame velocity (PX4: velocity frame FRD/NED);
- ``estimator_type``: ``MAV_ESTIMATOR_TYPE_VISION`` (NAIVE would make PX4 ignore the covariances, MOCAP would
  route it past EKF2);
- ``pose_covariance``/``velocity_covariance``: PX4 reads the diagonal (indices 0, 6, 11, 15, 18, 20); the
  full upper triangle is sent; NaN first element = unknown (EKF2 then uses ``EKF2_EVP_NOISE`` etc.);
- ``quality``: −1 failed, 0 unknown, 1..100 (EKF2 drops samples below ``EKF2_EV_QMIN``, default 0);
- ``time_usec``: the vehicle time the estimate refers to (the companion answers PX4's TIMESYNC with its
  estimate of vehicle time, so once PX4's timesync converges the stamp passes through unchanged; before that
  PX4 stamps arrival time). EKF2 wants samples less than 200 ms apart (send at 30–50 Hz).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from numpy.typing import ArrayLike

from uwbproto import frames
from uwbproto import mavlink as M
from uwbproto.framing import SPEC_BY_NAME

ODOMETRY = SPEC_BY_NAME["ODOMETRY"]
SET_POSITION_TARGET_LOCAL_NED = SPEC_BY_NAME["SET_POSITION_TARGET_LOCAL_NED"]
SET_ATTITUDE_TARGET = SPEC_BY_NAME["SET_ATTITUDE_TARGET"]
MOTOR_THRUST_SETPOINT = SPEC_BY_NAME["MOTOR_THRUST_SETPOINT"]
HEARTBEAT = SPEC_BY_NAME["HEARTBEAT"]

ODOMETRY_FRAMES = (M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_LOCAL_NED)
NAN = math.nan


def _vec3(v: Sequence[float] | None, what: str) -> tuple[float, float, float] | None:
    if v is None:
        return None
    if len(v) != 3:
        raise ValueError(f"{what} must have 3 components, got {len(v)}")
    return (float(v[0]), float(v[1]), float(v[2]))


def time_boot_ms(now_us: int) -> int:
    """``time_boot_ms`` field (uint32) from a time in µs."""
    return (int(now_us) // 1000) & 0xFFFFFFFF


def heartbeat_payload(mav_type: int = M.MAV_TYPE_ONBOARD_CONTROLLER) -> bytes:
    """A companion's HEARTBEAT: not an autopilot, ACTIVE."""
    return HEARTBEAT.struct.pack(0, mav_type, M.MAV_AUTOPILOT_INVALID, 0, M.MavState.ACTIVE,
                                 M.MAVLINK_VERSION_FIELD)


def odometry_payload(t_us: int, position_enu_m: Sequence[float], q_enu_flu: Sequence[float] | None = None, *,
                     velocity_enu_m_s: Sequence[float] | None = None,
                     velocity_flu_m_s: Sequence[float] | None = None,
                     omega_flu_rad_s: Sequence[float] | None = None,
                     pose_covariance: ArrayLike | None = None,
                     velocity_covariance: ArrayLike | None = None,
                     position_var_enu_m2: Sequence[float] | None = None,
                     attitude_var_flu_rad2: Sequence[float] | None = None,
                     velocity_var_m2_s2: Sequence[float] | None = None,
                     reset_counter: int = 0, quality: int = 0,
                     frame_id: int = M.MAV_FRAME_LOCAL_FRD) -> bytes:
    """ODOMETRY (external vision) from an estimate in project frames.

    Parameters
    ----------
    t_us : int — vehicle time the estimate refers to, µs
    position_enu_m : (3,) — position, m, world ENU
    q_enu_flu : (4,) or None — attitude (w, x, y, z), body FLU -> world ENU; None = not sent (NaN)
    velocity_enu_m_s : (3,) — velocity, m/s, world ENU (child frame = ``frame_id``), or
    velocity_flu_m_s : (3,) — velocity, m/s, body FLU (child frame BODY_FRD); at most one of the two
    omega_flu_rad_s : (3,) or None — body rates, rad/s, FLU
    pose_covariance : (6, 6) — covariance of (position ENU m, attitude error about body FLU axes rad), or
    position_var_enu_m2 / attitude_var_flu_rad2 : (3,) — its diagonal (NaN entries = unknown)
    velocity_covariance : (6, 6) — covariance of (velocity in the frame given, body rates FLU), or
    velocity_var_m2_s2 : (3,) — velocity variances in the frame the velocity is given in
    reset_counter : int — incremented by the estimator on every reset (PX4 resets its EV state)
    quality : int — −1 failed, 0 unknown, 1..100
    frame_id : MAV_FRAME_LOCAL_FRD (default) or MAV_FRAME_LOCAL_NED (see the module docstring)
    """
    if frame_id not in ODOMETRY_FRAMES:
        raise ValueError(f"ODOMETRY frame_id must be MAV_FRAME_LOCAL_FRD (20) or MAV_FRAME_LOCAL_NED (1), "
                         f"got {frame_id}")
    if velocity_enu_m_s is not None and velocity_flu_m_s is not None:
        raise ValueError("give the velocity either in world ENU or in body FLU, not both")
    p = _vec3(position_enu_m, "position_enu_m")
    x, y, z = frames.enu_to_ned(p)  # type: ignore[arg-type]
    if q_enu_flu is None:
        q = (NAN, NAN, NAN, NAN)
    else:
        if len(q_enu_flu) != 4:
            raise ValueError(f"q_enu_flu must be a quaternion (w, x, y, z), got {len(q_enu_flu)} values")
        q = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    body = velocity_flu_m_s is not None
    if body:
        v = frames.flu_to_frd(_vec3(velocity_flu_m_s, "velocity_flu_m_s"))  # type: ignore[arg-type]
        child = M.MAV_FRAME_BODY_FRD
    else:
        ve = _vec3(velocity_enu_m_s, "velocity_enu_m_s")
        v = frames.enu_to_ned(ve) if ve is not None else (NAN, NAN, NAN)
        child = frame_id
    w = _vec3(omega_flu_rad_s, "omega_flu_rad_s")
    rates = frames.flu_to_frd(w) if w is not None else (NAN, NAN, NAN)

    if pose_covariance is not None:
        pose_cov = frames.pose_covariance_mavlink_triangle(pose_covariance)
    elif position_var_enu_m2 is not None or attitude_var_flu_rad2 is not None:
        pose_cov = frames.variances_mavlink_triangle(position_var_enu_m2, attitude_var_flu_rad2,
                                                     world_first=True)
    else:
        pose_cov = frames.covariance_to_upper_triangle(None)
    if velocity_covariance is not None:
        vel_cov = frames.velocity_covariance_mavlink_triangle(velocity_covariance, body=body)
    elif velocity_var_m2_s2 is not None:
        vel_cov = frames.variances_mavlink_triangle(velocity_var_m2_s2, None, world_first=not body)
    else:
        vel_cov = frames.covariance_to_upper_triangle(None)
    q_int = max(-1, min(100, int(quality)))
    return ODOMETRY.struct.pack(int(t_us), x, y, z, *q, *v, *rates, *pose_cov, *vel_cov, frame_id, child,
                                int(reset_counter) & 0xFF, M.MAV_ESTIMATOR_TYPE_VISION, q_int)


def _masked(v: tuple[float, float, float] | None,
            bits: tuple[int, int, int]) -> tuple[tuple[float, ...], int]:
    """Values for the wire and the ignore bits of the components that are None/NaN."""
    if v is None:
        return (0.0, 0.0, 0.0), bits[0] | bits[1] | bits[2]
    mask = 0
    out = []
    for c, b in zip(v, bits, strict=True):
        if math.isfinite(c):
            out.append(c)
        else:
            out.append(0.0)
            mask |= b
    return tuple(out), mask


def position_target_payload(now_us: int, target_system: int, target_component: int, *,
                            position_enu_m: Sequence[float] | None = None,
                            velocity_enu_m_s: Sequence[float] | None = None,
                            acceleration_enu_m_s2: Sequence[float] | None = None,
                            yaw_enu_rad: float | None = None,
                            yaw_rate_enu_rad_s: float | None = None) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) from an ENU setpoint.

    Any of position (m), velocity (m/s), acceleration feed-forward (m/s²), all world ENU, and heading (ENU yaw
    from east towards north, rad) or yaw rate (about world up, rad/s). Missing groups and NaN components get
    their POSITION_TARGET_TYPEMASK ignore bits; the force bit is never set (PX4 refuses force setpoints).
    """
    pos = _vec3(position_enu_m, "position_enu_m")
    vel = _vec3(velocity_enu_m_s, "velocity_enu_m_s")
    acc = _vec3(acceleration_enu_m_s2, "acceleration_enu_m_s2")
    if pos is None and vel is None and acc is None:
        raise ValueError("a position target needs a position, a velocity or an acceleration")
    p, m1 = _masked(frames.enu_to_ned(pos) if pos is not None else None, (0x1, 0x2, 0x4))
    v, m2 = _masked(frames.enu_to_ned(vel) if vel is not None else None, (0x8, 0x10, 0x20))
    a, m3 = _masked(frames.enu_to_ned(acc) if acc is not None else None, (0x40, 0x80, 0x100))
    mask = m1 | m2 | m3
    if yaw_enu_rad is None or not math.isfinite(yaw_enu_rad):
        yaw, mask = 0.0, mask | M.YAW_IGNORE
    else:
        yaw = frames.yaw_enu_to_ned(yaw_enu_rad)
    if yaw_rate_enu_rad_s is None or not math.isfinite(yaw_rate_enu_rad_s):
        yaw_rate, mask = 0.0, mask | M.YAW_RATE_IGNORE
    else:
        yaw_rate = frames.yaw_rate_enu_to_ned(yaw_rate_enu_rad_s)
    return SET_POSITION_TARGET_LOCAL_NED.struct.pack(time_boot_ms(now_us), *p, *v, *a, yaw, yaw_rate, mask,
                                                     target_system, target_component, M.MAV_FRAME_LOCAL_NED)


def attitude_target_payload(now_us: int, target_system: int, target_component: int, *, thrust: float,
                            body_rate_flu_rad_s: Sequence[float] | None = None,
                            q_enu_flu: Sequence[float] | None = None) -> bytes:
    """SET_ATTITUDE_TARGET: collective ``thrust`` (normalised 0..1) with body rates (FLU, rad/s) and/or an
    attitude (body FLU -> world ENU). Omitted parts get their ATTITUDE_TARGET_TYPEMASK ignore bits."""
    if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        raise ValueError(f"thrust must be a normalised value in [0, 1], got {thrust!r}")
    if body_rate_flu_rad_s is None and q_enu_flu is None:
        raise ValueError("an attitude target needs body rates or an attitude")
    mask = 0
    if q_enu_flu is None:
        q = (1.0, 0.0, 0.0, 0.0)
        mask |= M.ATT_ATTITUDE_IGNORE
    else:
        if len(q_enu_flu) != 4:
            raise ValueError(f"q_enu_flu must be a quaternion (w, x, y, z), got {len(q_enu_flu)} values")
        q = frames.quat_enu_flu_to_ned_frd(q_enu_flu)
    rates_in = _vec3(body_rate_flu_rad_s, "body_rate_flu_rad_s")
    rates, rmask = _masked(frames.flu_to_frd(rates_in) if rates_in is not None else None,
                           (M.ATT_ROLL_RATE_IGNORE, M.ATT_PITCH_RATE_IGNORE, M.ATT_YAW_RATE_IGNORE))
    mask |= rmask
    return SET_ATTITUDE_TARGET.struct.pack(time_boot_ms(now_us), *q, *rates, float(thrust), target_system,
                                           target_component, mask)


def motor_thrust_payload(t_us: int, target_system: int, target_component: int,
                         thrust_n: Sequence[float]) -> bytes:
    """MOTOR_THRUST_SETPOINT (project dialect): thrust per motor in N, motor order, NaN = motor off, ≤ 8."""
    n = len(thrust_n)
    if not 1 <= n <= 8:
        raise ValueError(f"MOTOR_THRUST_SETPOINT carries 1..8 motors, got {n}")
    vals = [float(t) for t in thrust_n]
    if any(math.isfinite(t) and t < 0 for t in vals):
        raise ValueError(f"motor thrusts must be >= 0 N (NaN = off), got {vals}")
    vals += [NAN] * (8 - n)
    return MOTOR_THRUST_SETPOINT.struct.pack(int(t_us), *vals, target_system, target_component, n)
