"""PX4-like cascaded multicopter control (pure core), with PX4's parameter names and defaults.

    position (P) → velocity (PID) → acceleration → thrust vector / attitude (P on the quaternion error, tilt before
    yaw) → body rate (PID) → control allocation with saturation handling → per-motor thrust

Follows the structure of PX4's ``PositionControl``, ``AttitudeControl``, ``RateControl`` and the multirotor control
allocation (MC_AIRMODE = 0). Units are PX4's: normalised thrust 0…1 (1 = every motor at its maximum) and normalised
torque (1 = the largest torque one motor at full thrust produces about that axis). Frames: world ENU, body FLU.

The hover thrust is taken from the airframe (m g / (N f_max)) — the value PX4's hover-thrust estimator
(MPC_USE_HTE) converges to — rather than the SIH default MPC_THR_HOVER = 0.5.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sitl.constants import GRAVITY_M_S2
from sitl.physics.airframe import Airframe
from uwbproto.rotation import quat_conj, quat_from_matrix, quat_mul, quat_rotate, quat_rotate_inverse

__all__ = [
    "AttitudeController",
    "ControlAllocator",
    "PositionController",
    "RateController",
    "TrajectorySetpoint",
    "quat_from_thrust_and_yaw",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
NAN = math.nan
ParamGetter = Callable[[str], float]


@dataclass(frozen=True, slots=True)
class TrajectorySetpoint:
    """PX4 ``trajectory_setpoint`` in world ENU: NaN where an axis is not controlled at that level."""

    position_m: Vec3 = (NAN, NAN, NAN)
    velocity_m_s: Vec3 = (NAN, NAN, NAN)
    acceleration_m_s2: Vec3 = (NAN, NAN, NAN)
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _nz(x: float) -> float:
    return 0.0 if math.isnan(x) else x


def quat_from_thrust_and_yaw(z_w: Vec3, yaw_rad: float) -> Quat:
    """Attitude whose body z is the unit vector ``z_w`` and whose heading is ``yaw_rad`` (PX4 bodyzToAttitude)."""
    zx, zy, zz = z_w
    yc = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)  # y of the yaw-only frame
    # x = yc × z, then y = z × x
    xx, xy, xz = yc[1] * zz - yc[2] * zy, yc[2] * zx - yc[0] * zz, yc[0] * zy - yc[1] * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if n < 1e-6:  # thrust horizontal and along the heading: pick x up
        xx, xy, xz = 0.0, 0.0, 1.0
        n = 1.0
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    R = ((xx, yx, zx), (xy, yy, zy), (xz, yz, zz))
    return quat_from_matrix(R)


_E3: Vec3 = (0.0, 0.0, 1.0)


def _body_z(q: Quat) -> Vec3:
    """The body z axis (thrust direction) in world axes, R(q) e3."""
    return quat_rotate(q, _E3)


class PositionController:
    """PX4 ``PositionControl``: P on position, PID on velocity, acceleration → thrust vector."""

    def __init__(self, params: ParamGetter, hover_thrust: float, gravity_m_s2: float = GRAVITY_M_S2) -> None:
        self.param = params
        self.hover_thrust = hover_thrust
        self.g = gravity_m_s2
        self.vel_int = [0.0, 0.0, 0.0]
        self.vel_sp: Vec3 = (0.0, 0.0, 0.0)
        self.acc_sp: Vec3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]

    def update(self, dt_s: float, position_m: Vec3, velocity_m_s: Vec3, acceleration_m_s2: Vec3,
               sp: TrajectorySetpoint) -> tuple[Vec3, float]:
        """Returns (thrust vector in world ENU, normalised: its norm is the collective thrust 0…1; tilt-limited)."""
        P = self.param
        xy_p, z_p = P("MPC_XY_P"), P("MPC_Z_P")
        vel_ff = [_nz(v) for v in sp.velocity_m_s]
        vel_sp = list(vel_ff)
        for j in range(3):
            if not math.isnan(sp.position_m[j]):
                vel_sp[j] = (xy_p if j < 2 else z_p) * (sp.position_m[j] - position_m[j]) + vel_ff[j]
        # velocity limits (PX4: horizontal norm, vertical up/down)
        vmax_xy = P("MPC_XY_VEL_MAX")
        vh = math.hypot(vel_sp[0], vel_sp[1])
        if vh > vmax_xy:
            vel_sp[0] *= vmax_xy / vh
            vel_sp[1] *= vmax_xy / vh
        vel_sp[2] = _clip(vel_sp[2], -P("MPC_Z_VEL_MAX_DN"), P("MPC_Z_VEL_MAX_UP"))
        # axes with neither position nor velocity control are not controlled by the velocity loop
        controlled = [not (math.isnan(sp.position_m[j]) and math.isnan(sp.velocity_m_s[j])) for j in range(3)]
        gains = ((P("MPC_XY_VEL_P_ACC"), P("MPC_XY_VEL_I_ACC"), P("MPC_XY_VEL_D_ACC")),) * 2 + (
            (P("MPC_Z_VEL_P_ACC"), P("MPC_Z_VEL_I_ACC"), P("MPC_Z_VEL_D_ACC")),)
        acc_sp = [_nz(a) for a in sp.acceleration_m_s2]
        for j in range(3):
            if not controlled[j]:
                continue
            kp, ki, kd = gains[j]
            err = vel_sp[j] - velocity_m_s[j]
            acc_sp[j] += kp * err + ki * self.vel_int[j] - kd * acceleration_m_s2[j]
        # acceleration → thrust: collective ∝ |a + g e3| with the hover thrust as the scale
        tx, ty, tz = (self.hover_thrust / self.g) * acc_sp[0], (self.hover_thrust / self.g) * acc_sp[1], \
            (self.hover_thrust / self.g) * (acc_sp[2] + self.g)
        thr_min, thr_max = P("MPC_THR_MIN"), P("MPC_THR_MAX")
        tz = max(tz, thr_min)
        # tilt limit
        tilt_max = math.radians(P("MPC_TILTMAX_AIR"))
        th = math.hypot(tx, ty)
        if th > tz * math.tan(tilt_max):
            s = tz * math.tan(tilt_max) / th
            tx, ty = tx * s, ty * s
            th *= s
        # total thrust limit: keep the vertical part, give the horizontal part what is left (MPC_THR_XY_MARG)
        if tz > thr_max:
            tz = thr_max
        th_max = math.sqrt(max(thr_max * thr_max - tz * tz, 0.0))
        th_marg = P("MPC_THR_XY_MARG") * thr_max
        if th > th_max and th_max < th_marg:
            tz = max(math.sqrt(max(thr_max * thr_max - th_marg * th_marg, 0.0)), thr_min)
            th_max = th_marg
        saturated_xy = th > th_max
        if saturated_xy:
            tx, ty = tx * th_max / th, ty * th_max / th
        # integrators with anti-windup: stop integrating an axis that is saturated
        for j in range(3):
            if not controlled[j]:
                continue
            err = vel_sp[j] - velocity_m_s[j]
            if j < 2 and saturated_xy:
                continue
            ki = gains[j][1]
            self.vel_int[j] = _clip(self.vel_int[j] + err * dt_s, -10.0 / max(ki, 1e-3), 10.0 / max(ki, 1e-3))
        self.vel_sp = (vel_sp[0], vel_sp[1], vel_sp[2])
        self.acc_sp = (acc_sp[0], acc_sp[1], acc_sp[2])
        return (tx, ty, tz), math.sqrt(tx * tx + ty * ty + tz * tz)


class AttitudeController:
    """PX4 ``AttitudeControl``: rate setpoint from the quaternion error, tilt prioritised over yaw."""

    def __init__(self, params: ParamGetter) -> None:
        self.param = params
        self._const_version: object = None
        self._const: tuple[tuple[float, float, float], float, tuple[float, float, float]] | None = None

    def _constants(self) -> tuple[tuple[float, float, float], float, tuple[float, float, float]]:
        """(gains, yaw weight, rate limits in rad/s), read again whenever the parameter table changed."""
        version = getattr(self.param, "version", None)
        if self._const is None or version is None or version != self._const_version:
            P = self.param
            self._const = ((P("MC_ROLL_P"), P("MC_PITCH_P"), P("MC_YAW_P")), _clip(P("MC_YAW_WEIGHT"), 0.0, 1.0),
                           (math.radians(P("MC_ROLLRATE_MAX")), math.radians(P("MC_PITCHRATE_MAX")),
                            math.radians(P("MC_YAWRATE_MAX"))))
            self._const_version = version
        return self._const

    def update(self, q: Quat, q_sp: Quat, yaw_rate_ff_rad_s: float = 0.0) -> Vec3:
        gains, yaw_w, lim = self._constants()
        e_z = _body_z(q)
        e_z_d = _body_z(q_sp)
        # reduced attitude: the shortest rotation from the current thrust axis to the desired one (world frame)
        cx = e_z[1] * e_z_d[2] - e_z[2] * e_z_d[1]
        cy = e_z[2] * e_z_d[0] - e_z[0] * e_z_d[2]
        cz = e_z[0] * e_z_d[1] - e_z[1] * e_z_d[0]
        dot = e_z[0] * e_z_d[0] + e_z[1] * e_z_d[1] + e_z[2] * e_z_d[2]
        if dot > -0.999999:
            qr = (1.0 + dot, cx, cy, cz)
        else:
            qr = (0.0, 1.0, 0.0, 0.0)
        n = math.sqrt(sum(c * c for c in qr))
        qr = tuple(c / n for c in qr)
        q_red = quat_mul(qr, q)  # type: ignore[arg-type]
        # the remaining yaw rotation, scaled by the yaw weight
        q_mix = quat_mul(quat_conj(q_red), q_sp)
        w = _clip(q_mix[0], -1.0, 1.0)
        if w < 0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
            w = -w
        angle_w = math.acos(_clip(w, -1.0, 1.0)) * yaw_w
        sz = q_mix[3]
        q_mix = (math.cos(angle_w), 0.0, 0.0, math.sin(angle_w) * (1.0 if sz >= 0 else -1.0))
        q_d = quat_mul(q_red, q_mix)
        qe = quat_mul(quat_conj(q), q_d)
        sign = 1.0 if qe[0] >= 0 else -1.0
        e = (2 * sign * qe[1], 2 * sign * qe[2], 2 * sign * qe[3])
        rate = [gains[0] * e[0], gains[1] * e[1], gains[2] * e[2]]
        # yaw-rate feed-forward (world z in body axes)
        if yaw_rate_ff_rad_s and math.isfinite(yaw_rate_ff_rad_s):
            zb = quat_rotate_inverse(q, _E3)  # Rᵀ e3
            for j in range(3):
                rate[j] += zb[j] * yaw_rate_ff_rad_s
        return (_clip(rate[0], -lim[0], lim[0]), _clip(rate[1], -lim[1], lim[1]), _clip(rate[2], -lim[2], lim[2]))


class RateController:
    """PX4 ``RateControl``: PID on the body rate, output normalised torque."""

    _NAMES = (("MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_ROLLRATE_K", "MC_ROLLRATE_FF", "MC_RR_INT_LIM"),
              ("MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_PITCHRATE_K", "MC_PITCHRATE_FF",
               "MC_PR_INT_LIM"),
              ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAWRATE_K", "MC_YAWRATE_FF", "MC_YR_INT_LIM"))

    def __init__(self, params: ParamGetter) -> None:
        self.param = params
        self.integral = [0.0, 0.0, 0.0]
        self._last_rate: Vec3 | None = None
        self._gain_version: object = object()
        self._gain_cache: list[tuple[float, ...]] = []

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self._last_rate = None

    def _gains(self) -> list[tuple[float, ...]]:
        version = getattr(self.param, "version", None)
        if version is None or version != self._gain_version:
            self._gain_cache = [tuple(self.param(n) for n in names) for names in self._NAMES]
            self._gain_version = version
        return self._gain_cache

    def update(self, dt_s: float, rate: Vec3, rate_sp: Vec3, landed: bool, saturated: tuple[bool, bool, bool]) -> Vec3:
        last = self._last_rate or rate
        self._last_rate = rate
        out = []
        gains = self._gains()
        for j in range(3):
            kp, ki, kd, k, ff, ilim = gains[j]
            err = rate_sp[j] - rate[j]
            deriv = (rate[j] - last[j]) / dt_s if dt_s > 0 else 0.0
            torque = k * (kp * err + self.integral[j] - kd * deriv) + ff * rate_sp[j]
            if not landed and not saturated[j]:
                self.integral[j] = _clip(self.integral[j] + k * ki * err * dt_s, -ilim, ilim)
            elif landed:
                self.integral[j] = 0.0
            out.append(torque)
        return (out[0], out[1], out[2])


class ControlAllocator:
    """Per-motor normalised thrust u_i ∈ [0, 1] from collective thrust and normalised torque.

    Effectiveness from the airframe geometry (f_i = u_i f_max): roll r_y f, pitch −r_x f, yaw −(κ_τ/κ_f) σ_i f.
    What a normalised torque of 1 means (``normalisation``):

    - ``"motor"`` (the thesis vehicles' default): the largest torque one motor at full thrust produces about that
      axis;
    - ``"px4"``: PX4 v1.16's ``ControlAllocationPseudoInverse`` normalisation (re-derived): the pseudo-inverse's
      roll and pitch columns share the scale √(max(‖m_roll‖², ‖m_pitch‖²) / (N/2)), the yaw column is scaled by
      its largest entry — so PX4's rate gains (MC_*RATE_P/I/D) give the loop gain they give on PX4 (on a quad x:
      √2/2 of full thrust differential per unit roll, 2.8 times the ``"motor"`` torque).

    Saturation handling as PX4 with MC_AIRMODE = 0: roll and pitch come before yaw; the collective is lowered
    (never raised) to make room; what still does not fit is scaled down. Reports per-axis saturation for the rate
    controllers' anti-windup.
    """

    NORMALISATIONS = ("motor", "px4")

    def __init__(self, airframe: Airframe, normalisation: str = "motor") -> None:
        if normalisation not in self.NORMALISATIONS:
            raise ValueError(f"normalisation must be one of {self.NORMALISATIONS}, got {normalisation!r}")
        r = airframe.rotor_positions_m
        k = airframe.kappa_tau_N_m_s2 / airframe.kappa_f_N_s2
        eff = np.vstack([r[:, 1], -r[:, 0], -k * airframe.rotor_spin])  # torque per unit thrust, N m / N
        if normalisation == "px4":
            m = np.linalg.pinv(np.vstack([np.ones(airframe.n_rotors), eff]))  # u per (thrust, torque in N m / N)
            s_rp = math.sqrt(max(float(m[:, 1] @ m[:, 1]), float(m[:, 2] @ m[:, 2])) / (airframe.n_rotors / 2.0))
            s_yaw = float(np.max(m[:, 3]))
            # normalised torque 1 = the physical torque per unit thrust that the scaled column produces
            self.scale = np.array([1.0 / s_rp if s_rp > 0 else 1.0, 1.0 / s_rp if s_rp > 0 else 1.0,
                                   1.0 / s_yaw if s_yaw > 0 else 1.0])
        else:
            self.scale = np.max(np.abs(eff), axis=1)
            self.scale[self.scale == 0] = 1.0
        eff_n = eff / self.scale[:, None]  # normalised torque per u (u in units of f_max)
        B = np.vstack([np.full(airframe.n_rotors, 1.0 / airframe.n_rotors), eff_n])
        self.mix = np.linalg.pinv(B)  # u = mix @ [thrust, roll, pitch, yaw]
        self.n = airframe.n_rotors
        self._rp = [[float(self.mix[i, 1]), float(self.mix[i, 2])] for i in range(self.n)]
        self._yaw = [float(self.mix[i, 3]) for i in range(self.n)]
        self._thr = [float(self.mix[i, 0]) for i in range(self.n)]

    def allocate(self, thrust: float, torque: Vec3) -> tuple[list[float], tuple[bool, bool, bool]]:
        # plain loops at 500 Hz; each comparison is written as the min()/max() it stands for (same result, also
        # for ties and signed zeros: max(a, b) is a unless b > a, min(a, b) is a unless b < a)
        thrust = _clip(thrust, 0.0, 1.0)
        t0, t1, t2 = torque
        rp: list[float] = []
        base: list[float] = []
        top = -math.inf
        for (a, b), c in zip(self._rp, self._thr, strict=True):
            x = a * t0 + b * t1
            bb = c * thrust
            rp.append(x)
            base.append(bb)
            if bb + x > top:
                top = bb + x
        # lower the collective (never raise it) until the largest motor fits, then scale roll/pitch down until the
        # smallest one does
        shift = top - 1.0 if top - 1.0 > 0.0 else 0.0
        scale = 1.0
        for i, x in enumerate(rp):
            bb = base[i] - shift
            base[i] = bb
            if x < 0.0:
                r = (0.0 if 0.0 > bb else bb) / -x
                if r < scale:
                    scale = r
        u: list[float] = []
        for bb, x in zip(base, rp, strict=True):
            v = bb + scale * x
            v = 0.0 if 0.0 > v else v
            u.append(1.0 if 1.0 < v else v)
        sat_rp = scale < 1.0
        # yaw with what is left
        yaw = [c * t2 for c in self._yaw]
        k_yaw = 1.0
        for ui, y in zip(u, yaw, strict=True):
            if y > 0:
                room = 1.0 - ui
                r = (room if room > 0.0 else 0.0) / y
            elif y < 0:
                r = (ui if ui > 0.0 else 0.0) / -y
            else:
                continue
            if r < k_yaw:
                k_yaw = r
        for i, y in enumerate(yaw):
            v = u[i] + k_yaw * y
            v = 0.0 if 0.0 > v else v
            u[i] = 1.0 if 1.0 < v else v
        return u, (sat_rp, sat_rp, k_yaw < 1.0)
