"""Rigid-body multicopter dynamics with the thesis rotor and aerodynamic models (pure core).

Model (frames: world ENU, body FLU; ``docs/conventions.md``):

- Translation, [P3] (3.1) plus the [P6] aerodynamic force (6.5)::

      m ẍ = R (Σ f_i e3 + f_a) + m g,      f_a = K_aero θ̇Σ Rᵀ (ẋ − w),   θ̇Σ = Σ |Ω_i|

  with ``w`` the wind velocity (zero by default) so that ``Rᵀ(ẋ − w)`` is the air-relative velocity in body axes.
- Attitude (3.2): ``Ṙ = R [ω×]``, integrated on the unit quaternion and renormalised every step.
- Rotation (3.3) with the propeller angular momenta, I_P = diag(0, 0, I_Pzz) per attached propeller::

      (I_B + N_p I_P) ω̇ = M − ω × (I_B ω + Σ I_Pzz (Ω_i + r) e3) − I_Pzz Σ Ω̇_i e3
      M = Σ r_i × (f_i e3) + Σ τ_i e3 − ‖ω‖ K_d ω                                  (3.8)

- Propellers (3.4)/(3.5) on the **air-relative** speed ``s_i = Ω_i + r`` ([P3] §2.1)::

      f_i = σ_i κ_f s_i |s_i|,    τ_i = −κ_τ s_i |s_i|

- Motors: first-order lag ``Ω̇_i = (Ω_cmd,i − Ω_i)/τ_m`` (15 ms, [P3] §5.3). Commands are speed magnitudes; the motor
  spins with the sign σ_i of its rotor. A running motor is held to the static thrust range of the airframe
  (``thrust_min_N`` … ``thrust_max_N``, [P3] §5.1); a zero command stops it.
- Propeller loss (`docs/failsafe.md` §1): a removed propeller produces no thrust, torque or inertia; its motor
  keeps following its command (unloaded), so ESC speed telemetry still shows it turning while the ESC current drops.
  A failed motor (``fail_motor``) additionally stops turning.
- Optional linear drag ``−k (ẋ − w)`` in world axes (``Airframe.linear_drag_N_s_m``; the PX4 SIH airframe's
  first-order drag ``SIH_KDV``; zero, and skipped, for the thesis airframes).
- Ground contact: a flat floor at z = 0. The vehicle rests on it while the net vertical force does not lift it;
  touching down faster than ``crash_speed_m_s`` or tilted beyond ``crash_tilt_rad`` is a crash (motors stop,
  vehicle stays down). The impact speed of the last touch-down is recorded.

Integration: a fixed-step explicit Runge–Kutta method on (x, ẋ, q, ω, Ω) at the caller's step (1 kHz by default),
the quaternion renormalised after each step. The default ``integrator="rk2"`` is a Lie-group midpoint rule
(second order, two model evaluations per step): the motor lag is integrated in closed form and the attitude is
advanced by the exponential map of the midpoint body rate, so a vehicle spinning at 25 rad/s accumulates no
rotation error of its own. ``"rk4"`` is the classical fourth-order method at twice the cost.
``bench/bench_sitl_core.py`` states the error of both against a 10 kHz RK4 reference. The arithmetic of a step
(the model's accelerations and both integrators) is compiled with numba in ``sitl/_kernels.py`` and works on small
float64 arrays held here (the state, the signed commands, the model constants); plain float lists of the state are
kept beside them for the cheap accessors (``kinematics()``, ``state``) and the floor logic, which stay Python.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from sitl import _kernels as _k
from sitl._kernels import K
from sitl.constants import GRAVITY_M_S2
from sitl.physics.airframe import Airframe
from uwbproto import rotation
from uwbproto.rotation import quat_to_matrix9

__all__ = ["ContactState", "Quadrotor", "RigidBodyState"]


class ContactState(enum.Enum):
    """Ground-contact state of the vehicle."""

    AIRBORNE = "airborne"
    RESTING = "resting"  # on the floor, weight carried by the ground
    CRASHED = "crashed"  # hit the floor too hard or too tilted; motors stopped


@dataclass(frozen=True, slots=True)
class RigidBodyState:
    """A snapshot of the vehicle state.

    Attributes
    ----------
    position_m : ndarray, shape (3,) — centre of mass, world ENU, m.
    velocity_m_s : ndarray, shape (3,) — world, m/s.
    quat_wxyz : ndarray, shape (4,) — attitude R_WB, scalar first.
    omega_rad_s : ndarray, shape (3,) — body rate, body FLU, rad/s.
    rotor_omega_rad_s : ndarray, shape (R,) — signed body-relative motor speeds Ω_i, rad/s.
    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    quat_wxyz: np.ndarray
    omega_rad_s: np.ndarray
    rotor_omega_rad_s: np.ndarray

    @staticmethod
    def at_rest(position_m: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw_rad: float = 0.0,
                n_rotors: int = 4) -> RigidBodyState:
        """Level, still, motors stopped, at ``position_m`` with heading ``yaw_rad`` (from east towards north)."""
        return RigidBodyState(
            position_m=np.array(position_m, dtype=float),
            velocity_m_s=np.zeros(3),
            quat_wxyz=np.array(rotation.quat_from_euler_zyx(0.0, 0.0, yaw_rad)),
            omega_rad_s=np.zeros(3),
            rotor_omega_rad_s=np.zeros(n_rotors),
        )

    def rotation_matrix(self) -> np.ndarray:
        """R_WB (body → world)."""
        return quat_to_matrix(self.quat_wxyz)


# module constants for the hot path: an enum member read through its class costs ~0.1 µs on Python 3.11
_AIRBORNE = ContactState.AIRBORNE
_CRASHED = ContactState.CRASHED


#: Rotation matrix of a unit quaternion ``q_wxyz`` (the one implementation, `uwbproto.rotation`).
quat_to_matrix = rotation.quat_to_matrix


class Quadrotor:
    """The vehicle's rigid-body dynamics; holds the integrated state and the fault flags.

    Parameters
    ----------
    airframe : Airframe
    state : RigidBodyState, optional — initial state (default: at rest at the origin).
    integrator : {"rk2", "rk4"} — Lie-group midpoint (default) or classical RK4.
    crash_speed_m_s : float — touch-down speed above which contact is a crash.
    crash_tilt_rad : float — tilt of the thrust axis from vertical above which contact is a crash.
    wind_m_s : array_like, shape (3,) — constant wind velocity, world.
    """

    def __init__(
        self,
        airframe: Airframe,
        state: RigidBodyState | None = None,
        *,
        integrator: str = "rk2",
        crash_speed_m_s: float = 3.0,
        crash_tilt_rad: float = math.radians(60.0),
        wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        gravity_m_s2: float = GRAVITY_M_S2,
    ) -> None:
        if integrator not in ("rk4", "rk2"):
            raise ValueError(f"integrator must be 'rk4' or 'rk2', got {integrator!r}")
        _k.ensure_compiled()  # compile or load the step's kernels now, not inside the first timed step
        self.airframe = airframe
        self.integrator = integrator
        self._rk4 = 1 if integrator == "rk4" else 0
        self.crash_speed_m_s = float(crash_speed_m_s)
        self.crash_tilt_rad = float(crash_tilt_rad)
        n = airframe.n_rotors
        self._n = n
        # the kernels' arrays: state, step acceleration, signed commands, constants, per-rotor rows, scratch
        self._ya = np.zeros(13 + n)
        self._acca = np.zeros(3)
        self._cmda = np.zeros(n)
        self._par = np.zeros(_k.P_N)
        self._rotors = np.zeros((n, _k.R_N))
        self._work = np.zeros((5, 13 + n))
        self._dy = np.zeros(13 + n)
        self._par[_k.P_G] = self.gravity_m_s2 = float(gravity_m_s2)
        self._par[_k.P_LAG_H] = math.nan
        self.wind_m_s = tuple(float(w) for w in wind_m_s)
        self._rx = [float(v) for v in airframe.rotor_positions_m[:, 0]]
        self._ry = [float(v) for v in airframe.rotor_positions_m[:, 1]]
        self._spin = [float(v) for v in airframe.rotor_spin]
        self._attached = [True] * n  # propeller on the motor
        self._motor_ok = [True] * n  # motor able to turn
        self._stopped = False  # all motors forced off (crash, kill)
        self._cmd = [0.0] * n  # commanded speed magnitudes, rad/s
        self._cmd_in: list | None = None  # a copy of the last command list as given (set_rotor_commands' skip)
        self._last_cmd = [0.0] * n  # what the motors were driven with in the last step
        self._last_cmd_tuple = (0.0,) * n
        self._cmd_version = 0
        self._ok_version = 0  # bumped whenever _motor_ok changes (part of the effective-command cache key)
        # cache key of the effective commands (_refresh_cmd): command version, kill state, motor-fault version
        self._key_cmd, self._key_stopped, self._key_ok = -1, False, -1
        self._lag_h = math.nan  # step of the closed-form motor-lag factors in the constants
        self._cmd_signed: list[float] = [0.0] * n
        self._update_inertia()
        self.contact = ContactState.RESTING
        self.impact_speed_m_s: float | None = None
        self._acc = [0.0, 0.0, 0.0]  # world acceleration of the last step
        self._y: list[float] = []
        self.reset(state or RigidBodyState.at_rest(n_rotors=n))

    # ------------------------------------------------------------------------------------------------ set-up --
    def _update_inertia(self) -> None:
        af = self.airframe
        n_p = sum(self._attached)
        J = af.inertia_kg_m2.copy()
        J[2, 2] += n_p * af.rotor_inertia_zz_kg_m2
        self._IB = [float(v) for v in af.inertia_kg_m2.ravel()]
        self._inv_tau = 1.0 / af.tau_motor_s
        self._kt = float(af.kappa_tau_N_m_s2)
        # plain floats: numpy scalars are several times slower in scalar arithmetic
        self._mass = float(af.mass_kg)
        self._ipzz = float(af.rotor_inertia_zz_kg_m2)
        self._ka = tuple(float(v) for v in af.k_aero_N_s_m)
        self._has_aero = any(v != 0.0 for v in self._ka)
        self._kd = tuple(float(v) for v in af.rot_drag_N_m_s2)
        self._wmin, self._wmax = af.omega_min_rad_s, af.omega_max_rad_s
        self._Jinv = [float(v) for v in np.linalg.inv(J).ravel()]
        self._rotor_status = tuple(0 if not ok else 2 if att else 1 for ok, att in zip(self._motor_ok, self._attached,
                                                                                       strict=True))
        off = (1, 2, 3, 5, 6, 7)
        self._diag_inertia = all(self._IB[k] == 0.0 and self._Jinv[k] == 0.0 for k in off)
        self._kdv_m = float(af.linear_drag_N_s_m) / self._mass  # SIH-like linear drag per unit mass, 1/s
        # the constants of the kernels (sitl/_kernels.py has the layout)
        par, k = self._par, _k
        par[k.P_INV_TAU], par[k.P_KT], par[k.P_IPZZ], par[k.P_MASS] = self._inv_tau, self._kt, self._ipzz, self._mass
        par[k.P_KA0:k.P_KA2 + 1] = self._ka
        par[k.P_HAS_AERO] = 1.0 if self._has_aero else 0.0
        par[k.P_KD0:k.P_KD2 + 1] = self._kd
        par[k.P_IB:k.P_IB + 9] = self._IB
        par[k.P_JI:k.P_JI + 9] = self._Jinv
        par[k.P_DIAG] = 1.0 if self._diag_inertia else 0.0
        par[k.P_KDV] = self._kdv_m
        par[k.P_ESC_KA], par[k.P_ESC_IDLE] = af.esc_torque_constant_N_m_A, af.esc_idle_current_A
        par[k.P_TWO] = 2.0
        rows = self._rotors
        for i in range(self._n):
            rows[i, k.R_ATT] = 1.0 if self._attached[i] else 0.0
            rows[i, k.R_SKF] = self._spin[i] * af.kappa_f_N_s2
            rows[i, k.R_RX], rows[i, k.R_RY] = self._rx[i], self._ry[i]
            rows[i, k.R_STATUS] = self._rotor_status[i]

    @property
    def wind_m_s(self) -> tuple[float, float, float]:
        """Constant wind velocity, world ENU, m/s (settable: the ``wind`` fault)."""
        return self._wind

    @wind_m_s.setter
    def wind_m_s(self, value) -> None:  # noqa: ANN001 - any 3 numbers
        self._wind = tuple(float(w) for w in value)
        self._par[_k.P_W0:_k.P_W2 + 1] = self._wind

    def _sync_after_ground_step(self) -> None:
        """After a step on the floor: only the rotor speeds changed, unless it lifted off."""
        if self.contact is _AIRBORNE:
            self._sync_arrays()
            return
        self._ya[13:] = self._y[13:]

    def _sync_arrays(self) -> None:
        """Copy the float lists of the state (changed by the Python floor logic or ``reset``) into the arrays."""
        self._ya[:] = self._y
        self._acca[:] = self._acc

    def reset(self, state: RigidBodyState) -> None:
        """Set the state (and clear contact/crash records). A state at or below z = 0 starts resting."""
        q = np.asarray(state.quat_wxyz, dtype=float)
        q = q / np.linalg.norm(q)
        rotor = np.asarray(state.rotor_omega_rad_s, dtype=float)
        if rotor.shape != (self._n,):
            raise ValueError(f"rotor_omega_rad_s must have shape ({self._n},), got {rotor.shape}")
        self._y = [
            *map(float, state.position_m),
            *map(float, state.velocity_m_s),
            *map(float, q),
            *map(float, state.omega_rad_s),
            *map(float, rotor),
        ]
        self.impact_speed_m_s = None
        self._stopped = False
        self.contact = ContactState.RESTING if self._y[2] <= 0.0 else ContactState.AIRBORNE
        if self.contact is ContactState.RESTING:
            self._y[2] = 0.0
            self._settle_on_ground()
        self._acc = [0.0, 0.0, 0.0]
        self._sync_arrays()

    # ---------------------------------------------------------------------------------------------- faults --
    def remove_propeller(self, i: int) -> None:
        """Propeller ``i`` (0-based) comes off: no thrust, torque or inertia; the motor still turns."""
        self._attached[i] = False
        self._update_inertia()

    def fail_motor(self, i: int) -> None:
        """Motor ``i`` stops (PX4 ``INJECT_FAILURE`` motor off): treated like a removed propeller, speed 0."""
        self._motor_ok[i] = False
        self._ok_version += 1
        self._attached[i] = False
        self._update_inertia()

    def restore_rotor(self, i: int) -> None:
        """Undo :meth:`remove_propeller` / :meth:`fail_motor` for rotor ``i``."""
        self._attached[i] = True
        self._motor_ok[i] = True
        self._ok_version += 1
        self._update_inertia()

    def stop_motors(self) -> None:
        """Cut all motors (kill switch); they spin down with the motor lag."""
        self._stopped = True

    def release_motors(self) -> None:
        """Allow the motors to run again after :meth:`stop_motors` (not after a crash)."""
        if self.contact is not ContactState.CRASHED:
            self._stopped = False

    @property
    def propeller_attached(self) -> tuple[bool, ...]:
        return tuple(self._attached)

    @property
    def motor_ok(self) -> tuple[bool, ...]:
        return tuple(self._motor_ok)

    # --------------------------------------------------------------------------------------------- queries --
    @property
    def state(self) -> RigidBodyState:
        y, n = self._y, self._n
        return RigidBodyState(
            position_m=np.array(y[0:3]),
            velocity_m_s=np.array(y[3:6]),
            quat_wxyz=np.array(y[6:10]),
            omega_rad_s=np.array(y[10:13]),
            rotor_omega_rad_s=np.array(y[13 : 13 + n]),
        )

    @property
    def acceleration_m_s2(self) -> np.ndarray:
        """World acceleration over the last step (zero while resting)."""
        return np.array(self._acc)

    def specific_force_body(self) -> tuple[float, float, float]:
        """What an ideal accelerometer at the centre of mass reads: ``R_WBᵀ(a − g)``, body frame."""
        ax, ay, az = self._acc
        az += self.gravity_m_s2
        y = self._y
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_matrix9(y[6], y[7], y[8], y[9])
        # Rᵀ v
        return (
            r00 * ax + r10 * ay + r20 * az,
            r01 * ax + r11 * ay + r21 * az,
            r02 * ax + r12 * ay + r22 * az,
        )

    def rotation_rows(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                     tuple[float, float, float]]:
        """R_WB (body → world) as three rows of plain floats (cheap; no arrays)."""
        y = self._y
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_to_matrix9(y[6], y[7], y[8], y[9])
        return (r00, r01, r02), (r10, r11, r12), (r20, r21, r22)

    def kinematics(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                  tuple[float, float, float, float], tuple[float, float, float],
                                  tuple[float, float, float]]:
        """(position, velocity, quat_wxyz, body rate, acceleration) as plain float tuples (cheap; no arrays)."""
        y = self._y
        return ((y[0], y[1], y[2]), (y[3], y[4], y[5]), (y[6], y[7], y[8], y[9]), (y[10], y[11], y[12]),
                (self._acc[0], self._acc[1], self._acc[2]))

    def body_rate(self) -> tuple[float, float, float]:
        y = self._y
        return (y[10], y[11], y[12])

    def rotor_speeds(self) -> list[float]:
        """Measured motor speed magnitudes |Ω_i| (what the ESCs report), rad/s."""
        return [abs(w) for w in self._y[13 : 13 + self._n]]

    def rotor_commands(self) -> list[float]:
        """Commanded speed magnitudes of the last step, rad/s (after limits and faults)."""
        return list(self._last_cmd)

    def motor_currents_A(self) -> list[float]:
        """Synthesised ESC current per motor from the reaction torque: |τ_i|/k_t + idle current (zero for a failed
        motor, the idle current for one turning without its propeller)."""
        out = np.empty(self._n)
        K.motor_currents(self._ya, self._par, self._rotors, out)
        return out.tolist()

    def thrusts_N(self) -> list[float]:
        """Current thrust of each propeller along +z_B (zero for removed ones), N."""
        kf = self.airframe.kappa_f_N_s2
        r = self._y[12]
        out = []
        for i, w in enumerate(self._y[13 : 13 + self._n]):
            s = w + r
            out.append(self._spin[i] * kf * s * abs(s) if self._attached[i] else 0.0)
        return out

    def mechanical_power_W(self) -> float:
        """Σ P_Pi = Σ −τ_i Ω_i over attached propellers (3.7)."""
        kt = self.airframe.kappa_tau_N_m_s2
        r = self._y[12]
        total = 0.0
        for i, w in enumerate(self._y[13 : 13 + self._n]):
            if self._attached[i]:
                s = w + r
                total += kt * s * abs(s) * w
        return total

    # ------------------------------------------------------------------------------------------- dynamics --
    def set_rotor_commands(self, omega_cmd_rad_s) -> None:  # noqa: ANN001 - any sequence of floats
        """Commanded motor speed magnitudes (rad/s, ≥ 0), one per rotor; NaN/inf or negative count as 0.

        A list equal to the last one set changes nothing (the closed loop sets the commands every physics step and
        its rate loop changes them every other step): one list comparison, no new command version."""
        if type(omega_cmd_rad_s) is list and omega_cmd_rad_s == self._cmd_in:
            return
        cmd = []
        for c in omega_cmd_rad_s:
            c = float(c)
            cmd.append(c if math.isfinite(c) and c > 0.0 else 0.0)
        if len(cmd) != self._n:
            raise ValueError(f"expected {self._n} rotor commands, got {len(cmd)}")
        self._cmd = cmd
        self._cmd_in = list(omega_cmd_rad_s) if type(omega_cmd_rad_s) is list else None
        self._cmd_version += 1

    def _refresh_cmd(self) -> None:
        """Recompute the effective commands (after limits and faults); ``step`` calls it when its key changed:
        commands change at the controller's rate, not every step."""
        self._key_cmd, self._key_stopped, self._key_ok = self._cmd_version, self._stopped, self._ok_version
        cmd = self._last_cmd = self._compute_effective_cmd()
        self._last_cmd_tuple = tuple(cmd)  # what the ESC telemetry reports, built once per command change
        signed = self._cmd_signed = []  # loops, not comprehensions: a comprehension is a function call in 3.11
        for s, c in zip(self._spin, cmd):  # noqa: B905 - both have n
            signed.append(s * c)
        self._cmda[:] = signed

    def _compute_effective_cmd(self) -> list[float]:
        if self._stopped:
            return [0.0] * self._n
        wmin, wmax = self._wmin, self._wmax
        # min(max(c, wmin), wmax) as conditionals (the same float; the builtins cost ~10x more at 1 kHz)
        out = []
        for c, ok in zip(self._cmd, self._motor_ok):  # noqa: B905 - both have n
            out.append((wmax if wmax < (m := (wmin if wmin > c else c)) else m) if ok and c > 0.0 else 0.0)
        return out

    def _rhs(self, y: list[float], cmd_signed: list[float]) -> list[float]:
        """d/dt of the flat state ``y`` (position, velocity, quat_wxyz, body rate, rotor speeds): the kernel's."""
        ya, dy = np.array(y, dtype=float), self._dy
        K.rhs(ya, np.array(cmd_signed, dtype=float), self._par, self._rotors, dy)
        return dy.tolist()

    def _set_lag(self, h: float) -> None:
        """The closed-form motor-lag factors over h/2 and h (the midpoint rule's), into the constants."""
        e_half = math.exp(-0.5 * h / self.airframe.tau_motor_s)
        self._lag_h = h
        self._par[_k.P_E_HALF], self._par[_k.P_E_FULL], self._par[_k.P_LAG_H] = e_half, e_half * e_half, h

    def step(self, dt_s: float) -> None:
        """Advance the state by ``dt_s`` with the current rotor commands held constant."""
        if (self._cmd_version != self._key_cmd or self._stopped is not self._key_stopped
                or self._ok_version != self._key_ok):
            self._refresh_cmd()
        if self.contact is not _AIRBORNE:
            self._step_on_ground(dt_s, self._cmd_signed)
            self._sync_after_ground_step()
            return
        if dt_s != self._lag_h:
            self._set_lag(dt_s)
        touched = K.physics_step(self._ya, self._acca, self._cmda, self._par, self._rotors, self._work, dt_s,
                                 self._rk4)
        self._y = self._ya.tolist()
        self._acc = self._acca.tolist()
        if touched:
            self._touch_down()
            self._sync_arrays()

    def state_derivative(self) -> np.ndarray:
        """d/dt of the flat state (position, velocity, quat_wxyz, body rate, rotor speeds) at the current state
        and commands: the model's right-hand side, for tests and linearisation."""
        cmd = self._compute_effective_cmd()
        return np.array(self._rhs(self._y, [self._spin[i] * c for i, c in enumerate(cmd)]))

    # ----------------------------------------------------------------------------------------- the floor --
    def _tilt_rad(self) -> float:
        r22 = quat_to_matrix9(*self._y[6:10])[8]
        return math.acos(max(-1.0, min(1.0, r22)))

    def _touch_down(self) -> None:
        y = self._y
        speed = -y[5]
        self.impact_speed_m_s = speed
        crashed = speed > self.crash_speed_m_s or self._tilt_rad() > self.crash_tilt_rad
        y[2] = 0.0
        if crashed:
            self.contact = ContactState.CRASHED
            self._stopped = True
        else:
            self.contact = ContactState.RESTING
        self._settle_on_ground()

    def _settle_on_ground(self) -> None:
        """Stand the vehicle on its landing gear: level, still, heading kept (a crash keeps its tilt)."""
        y = self._y
        y[3] = y[4] = y[5] = 0.0
        y[10] = y[11] = y[12] = 0.0
        self._acc = [0.0, 0.0, 0.0]
        if self.contact is ContactState.CRASHED:
            return
        qw, qz = y[6], y[9]
        norm = math.hypot(qw, qz)
        if norm < 1e-9:  # upside down exactly: pick heading 0
            qw, qz, norm = 1.0, 0.0, 1.0
        y[6], y[7], y[8], y[9] = qw / norm, 0.0, 0.0, qz / norm

    def _step_on_ground(self, dt_s: float, cmd_signed: list[float]) -> None:
        y = self._y
        n = self._n
        decay = math.exp(-dt_s / self.airframe.tau_motor_s)
        for i in range(n):
            y[13 + i] = cmd_signed[i] + (y[13 + i] - cmd_signed[i]) * decay
        if self.contact is _CRASHED:
            return
        # Lift-off when thrust (vehicle level on the floor) exceeds the weight.
        lift = sum(self.thrusts_N())
        if lift > self.airframe.mass_kg * self.gravity_m_s2:
            self.contact = ContactState.AIRBORNE
            self.impact_speed_m_s = None
            self.step_airborne_from_ground(dt_s, cmd_signed)

    def step_airborne_from_ground(self, dt_s: float, cmd_signed: list[float]) -> None:
        """First airborne step after lift-off (rotor speeds already advanced; integrate the body only)."""
        y0 = self._y
        k1 = self._rhs(y0, cmd_signed)
        y1 = list(y0)
        for j in range(13):
            y1[j] = y0[j] + dt_s * k1[j]
        y1[2] = max(y1[2], 0.0)
        self._y = y1
        self._acc = [k1[3], k1[4], k1[5]]
