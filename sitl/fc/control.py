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
from sitl.fc import _kernels as _k
from sitl.physics.airframe import Airframe
from uwbproto.rotation import quat_from_matrix, quat_rotate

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

_k.load()  # at import, before a served vehicle measures its start-up (sitl.fc.boot.process_age_us)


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
        _k.load()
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
        return _k.attitude(q[0], q[1], q[2], q[3], q_sp[0], q_sp[1], q_sp[2], q_sp[3], yaw_rate_ff_rad_s,
                           gains[0], gains[1], gains[2], yaw_w, lim[0], lim[1], lim[2])


class RateController:
    """PX4 ``RateControl``: PID on the body rate, output normalised torque."""

    _NAMES = (("MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_ROLLRATE_K", "MC_ROLLRATE_FF", "MC_RR_INT_LIM"),
              ("MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_PITCHRATE_K", "MC_PITCHRATE_FF",
               "MC_PR_INT_LIM"),
              ("MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAWRATE_K", "MC_YAWRATE_FF", "MC_YR_INT_LIM"))

    def __init__(self, params: ParamGetter) -> None:
        _k.load()
        self.param = params
        self._gain_version: object = object()
        self._gain_cache: list[tuple[float, ...]] = []
        # the compiled loop's one array (layout `_kernels.RS_*`): gains, integrators, previous rate, saturation;
        # bound to an allocator by `bind` (until then without motors)
        self._arena = np.zeros(_k.RS_MIX)
        self._n = 0
        self._out = self._arena[_k.RS_MIX:]

    @property
    def integral(self) -> np.ndarray:
        """The three integrators (roll, pitch, yaw), a view of the loop's state."""
        return self._arena[_k.RS_INT:_k.RS_INT + 3]

    def reset(self) -> None:
        self._arena[_k.RS_INT:_k.RS_INT + 3] = 0.0
        self._arena[_k.RS_HAS_LAST] = 0.0

    def bind(self, alloc: ControlAllocator, spin: np.ndarray, f_min_n: float, f_max_n: float, kappa_f: float) -> None:
        """Hand the fused loop (:meth:`step`) the allocator's mix, the spin directions σ_i and the rotor thrust
        range f_min..f_max (N) with κ_f (N s²), keeping the controller's state."""
        n = alloc.n
        a = np.zeros(_k.RS_MIX + 7 * n)
        a[:_k.RS_MIX] = self._arena[:_k.RS_MIX]
        a[_k.RS_FMIN], a[_k.RS_FMAX], a[_k.RS_KF] = f_min_n, f_max_n, kappa_f
        roll, pitch, thr, yaw = alloc._cols  # noqa: SLF001 - the allocator's mix, handed to the fused kernel
        m = _k.RS_MIX
        for j, col in enumerate((roll, pitch, thr, yaw, np.asarray(spin, dtype=float))):
            a[m + j * n:m + (j + 1) * n] = col
        self._arena, self._n = a, n
        self._out = a[m + 5 * n:]  # u then the rotor speed commands
        self._gain_version = object()  # the gains into the new array at the next call

    def _gains(self) -> list[tuple[float, ...]]:
        version = getattr(self.param, "version", None)
        if version is None or version != self._gain_version:
            self._gain_cache = [tuple(self.param(n) for n in names) for names in self._NAMES]
            self._arena[:18] = [g for axis in self._gain_cache for g in axis]
            self._gain_version = version
        return self._gain_cache

    def update(self, dt_s: float, rate: Vec3, rate_sp: Vec3, landed: bool, saturated: tuple[bool, bool, bool]) -> Vec3:
        a = self._arena
        last = (float(a[_k.RS_LAST]), float(a[_k.RS_LAST + 1]), float(a[_k.RS_LAST + 2])) \
            if a[_k.RS_HAS_LAST] else rate
        a[_k.RS_LAST:_k.RS_LAST + 3] = rate
        a[_k.RS_HAS_LAST] = 1.0
        self._gains()
        t0, t1, t2, i0, i1, i2 = _k.rate_pid(
            a[:18], dt_s, rate[0], rate[1], rate[2], last[0], last[1], last[2], rate_sp[0], rate_sp[1],
            rate_sp[2], a[_k.RS_INT], a[_k.RS_INT + 1], a[_k.RS_INT + 2], bool(landed), bool(saturated[0]),
            bool(saturated[1]), bool(saturated[2]))
        a[_k.RS_INT], a[_k.RS_INT + 1], a[_k.RS_INT + 2] = i0, i1, i2
        return (t0, t1, t2)

    def step(self, dt_s: float, r0: float, r1: float, r2: float, rate_sp: Vec3, landed: bool, thrust: float,
             yaw_rate_rad_s: float) -> tuple[list[float], list[float]]:
        """:meth:`update` (with the previous step's saturation), then the bound allocator's allocation of
        ``thrust`` and the torque, then the rotor speed commands |Ω_i| (rad/s) for u_i f_max (at least f_min) with
        the spin directions and the body yaw rate, in one compiled call on one array: (u per motor, rotor speed
        commands). Requires :meth:`bind`."""
        self._gains()
        n = self._n
        _k.rate_step(self._arena, n, dt_s, r0, r1, r2, rate_sp[0], rate_sp[1], rate_sp[2], bool(landed), thrust,
                     yaw_rate_rad_s)
        out = self._out.tolist()
        return out[:n], out[n:]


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
        # the mix's columns as contiguous float64 vectors for the kernel, and its output buffer
        self._cols = tuple(np.ascontiguousarray(self.mix[:, j], dtype=float) for j in (1, 2, 0, 3))
        self._u = np.zeros(self.n)
        _k.load()

    def allocate(self, thrust: float, torque: Vec3) -> tuple[list[float], tuple[bool, bool, bool]]:
        """(u_i per motor, (roll, pitch, yaw) saturated) for collective ``thrust`` and normalised ``torque``."""
        roll, pitch, thr, yaw = self._cols
        sat_rp, sat_yaw = _k.allocate(thrust, torque[0], torque[1], torque[2], roll, pitch, thr, yaw, self._u)
        return self._u.tolist(), (sat_rp, sat_rp, sat_yaw)
