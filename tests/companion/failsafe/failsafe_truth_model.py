"""Closed-loop scaffolding for the failsafe tests: a small truth model (docs/failsafe.md) and plant adapters.

[P3] (3.1)–(3.8) with the air-relative propeller model ``f_i = κ_fi s_i|s_i|``, ``τ_i = −κ_τ s_i|s_i|``,
``s_i = Ω_i + r``; rotor inertia ``I_Pzz`` including the ``Σ I_P Ω̇_Pi z_B`` term of (3.3); rotational drag
``−‖ω‖K_d ω``; first-order motor lag (15 ms) on the body-relative speed; a removed propeller has no thrust, no
torque and no inertia (docs/failsafe.md). Semi-implicit Euler with the exponential map for the attitude, dt = 0.2 ms.
No ground, no noise, no translational drag (P3 neglects it, [P3] §2).

The closed-loop tests run against this model and, when importable, against the lead's
``sitl.physics.Quadrotor`` through the same :class:`Plant` interface (``make_plant("test" | "sitl", ...)``).
This is test scaffolding, not product code: it lives beside the tests, which import it by module name (so does
``bench/bench_failsafe.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.failsafe.params import MulticopterParams


def rotation_exp(w: np.ndarray, dt: float) -> np.ndarray:
    """exp([w×] dt) by Rodrigues (3.10)."""
    theta_vec = w * dt
    th = math.sqrt(float(theta_vec @ theta_vec))
    k = np.array(
        [
            [0.0, -theta_vec[2], theta_vec[1]],
            [theta_vec[2], 0.0, -theta_vec[0]],
            [-theta_vec[1], theta_vec[0], 0.0],
        ]
    )
    if th < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(th) / th * k + (1.0 - math.cos(th)) / th**2 * (k @ k)


@dataclass
class TruthState:
    """Mutable truth state: ENU position/velocity, R_WB, body rate, signed body-relative motor speeds."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    R_WB: np.ndarray
    body_rate_rad_s: np.ndarray
    motor_speed_rad_s: np.ndarray
    t_s: float = 0.0
    accel_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    body_accel_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))


class QuadTruthModel:
    """Integrates the multicopter of ``params`` with the propellers in ``failed`` (0-based) removed."""

    def __init__(
        self,
        params: MulticopterParams,
        failed: frozenset[int] = frozenset(),
        dt_s: float = 2e-4,
        tau_motor_s: float | None = None,
        gyro_bias_rad_s: np.ndarray | None = None,
    ) -> None:
        self.p = params
        self.dt = dt_s
        self.tau = params.tau_motor_s if tau_motor_s is None else tau_motor_s
        self.kf = params.kappa_f_signed
        self.kt = params.kappa_tau_N_m_s2
        self.r = params.rotor_positions_array
        self.arm = np.cross(self.r, np.array([0.0, 0.0, 1.0]))  # r_i × z
        self.inertia = params.inertia_array
        self.drag = params.rot_drag_array
        self.ipzz = params.rotor_inertia_zz_kg_m2
        self.mass = params.mass_kg
        self.g = params.gravity_m_s2
        self.disturbance_torque_N_m = np.zeros(3)  # unmodelled body torque ([P3] §5.3)
        self.set_failed(failed)

    def set_failed(self, failed: frozenset[int]) -> None:
        """Remove propellers (fault injection, effective immediately)."""
        self.active = np.array([0.0 if i in failed else 1.0 for i in range(self.p.n_rotors)])
        i_eff = self.inertia.copy()
        i_eff[2, 2] += self.ipzz * float(self.active.sum())
        self.i_eff_inv = np.linalg.inv(i_eff)

    def forces(self, state: TruthState) -> np.ndarray:
        s = state.motor_speed_rad_s + state.body_rate_rad_s[2]
        return self.active * self.kf * s * np.abs(s)

    def step(self, state: TruthState, omega_cmd: np.ndarray) -> None:
        dt = self.dt
        om_dot = (np.asarray(omega_cmd, dtype=float) - state.motor_speed_rad_s) / self.tau
        state.motor_speed_rad_s = state.motor_speed_rad_s + dt * om_dot  # motor lag (semi-implicit)
        w = state.body_rate_rad_s
        s = state.motor_speed_rad_s + w[2]  # air-relative ([P3] §2.1)
        ss = self.active * s * np.abs(s)
        f = self.kf * ss  # (3.4)
        m = self.arm.T @ f
        m[2] += -self.kt * float(ss.sum())  # (3.5)
        m -= math.sqrt(float(w @ w)) * (self.drag @ w)  # (3.8)
        m += self.disturbance_torque_N_m
        h = self.inertia @ w
        h[2] += self.ipzz * float((self.active * s).sum())
        rhs = m - np.cross(w, h)
        rhs[2] -= self.ipzz * float((self.active * om_dot).sum())  # Σ I_P Ω̇_Pi z_B of (3.3)
        w_dot = self.i_eff_inv @ rhs
        state.body_accel_rad_s2 = w_dot
        state.body_rate_rad_s = w + dt * w_dot
        state.R_WB = state.R_WB @ rotation_exp(state.body_rate_rad_s, dt)  # (3.2)
        acc = state.R_WB[:, 2] * (float(f.sum()) / self.mass)
        acc[2] -= self.g  # (3.1)
        state.accel_m_s2 = acc
        state.velocity_m_s = state.velocity_m_s + dt * acc
        state.position_m = state.position_m + dt * state.velocity_m_s
        state.t_s += dt


# ----------------------------------------------------------------------------------------------------
# Plants: one interface over this module's truth model and the lead's ``sitl.physics.Quadrotor`` (when
# present).
# ----------------------------------------------------------------------------------------------------

GRAVITY = 9.81


class Plant:
    """What the closed-loop tests need of a vehicle simulation."""

    def kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position W, velocity W, R_WB, body rate B)."""
        raise NotImplementedError

    def specific_force(self) -> np.ndarray:
        raise NotImplementedError

    def esc_speeds(self) -> np.ndarray:
        raise NotImplementedError

    def command(self, omega_signed: np.ndarray) -> None:
        raise NotImplementedError

    def advance(self, dt_s: float) -> None:
        raise NotImplementedError

    def remove_propeller(self, i: int) -> None:
        raise NotImplementedError

    def fail_motor(self, i: int) -> None:
        raise NotImplementedError

    def on_ground(self) -> bool:
        return False


class TruthPlant(Plant):
    """:class:`QuadTruthModel` with internal sub-steps of ``dt_s`` (0.2 ms by default, docs/failsafe.md)."""

    def __init__(
        self,
        params: MulticopterParams,
        position_m: np.ndarray,
        R_WB: np.ndarray,
        body_rate: np.ndarray,
        motor_speed: np.ndarray,
        dt_s: float = 2e-4,
    ) -> None:
        self.model = QuadTruthModel(params, dt_s=dt_s)
        self.state = TruthState(
            np.asarray(position_m, float).copy(),
            np.zeros(3),
            np.asarray(R_WB, float).copy(),
            np.asarray(body_rate, float).copy(),
            np.asarray(motor_speed, float).copy(),
        )
        self.failed: set[int] = set()
        self.stopped: set[int] = set()  # failed motors: the ESC reports 0
        self.cmd = self.state.motor_speed_rad_s.copy()

    def kinematics(self):  # noqa: ANN201
        s = self.state
        return s.position_m, s.velocity_m_s, s.R_WB, s.body_rate_rad_s

    def specific_force(self) -> np.ndarray:
        s = self.state
        return s.R_WB.T @ (s.accel_m_s2 + np.array([0.0, 0.0, GRAVITY]))

    def esc_speeds(self) -> np.ndarray:
        w = np.abs(self.state.motor_speed_rad_s)  # a detached propeller: the motor keeps turning
        w[list(self.stopped)] = 0.0
        return w

    def command(self, omega_signed: np.ndarray) -> None:
        self.cmd = np.asarray(omega_signed, float).copy()

    def advance(self, dt_s: float) -> None:
        for _ in range(max(1, int(round(dt_s / self.model.dt)))):
            self.model.step(self.state, self.cmd)

    def remove_propeller(self, i: int) -> None:
        self.failed.add(i)
        self.model.set_failed(frozenset(self.failed))

    def fail_motor(self, i: int) -> None:
        self.stopped.add(i)
        self.remove_propeller(i)

    def on_ground(self) -> bool:
        return bool(self.state.position_m[2] <= 0.0)


class SitlPlant(Plant):
    """``sitl.physics.Quadrotor`` (the lead's SITL rigid body, rk2 at ``dt_s``) behind the same interface."""

    def __init__(
        self,
        position_m: np.ndarray,
        R_WB: np.ndarray,
        body_rate: np.ndarray,
        motor_speed: np.ndarray,
        dt_s: float = 1e-3,
        thrust_max_N: float | None = None,
    ) -> None:
        from scipy.spatial.transform import Rotation

        from sitl.airframes import load_airframe
        from sitl.physics import Quadrotor, RigidBodyState

        self._rot = Rotation
        af = load_airframe("p3")
        if thrust_max_N is not None:
            af = af.with_changes(thrust_max_N=thrust_max_N)
        q = Rotation.from_matrix(np.asarray(R_WB, float)).as_quat(scalar_first=True)
        self.quad = Quadrotor(
            af,
            RigidBodyState(
                np.asarray(position_m, float),
                np.zeros(3),
                q,
                np.asarray(body_rate, float),
                np.asarray(motor_speed, float),
            ),
        )
        self.dt = dt_s
        self.spin = af.rotor_spin

    def kinematics(self):  # noqa: ANN201
        p, v, q, w, _ = self.quad.kinematics()
        return np.array(p), np.array(v), self._rot.from_quat(q, scalar_first=True).as_matrix(), np.array(w)

    def specific_force(self) -> np.ndarray:
        return np.array(self.quad.specific_force_body())

    def esc_speeds(self) -> np.ndarray:
        return np.array(self.quad.rotor_speeds())

    def command(self, omega_signed: np.ndarray) -> None:
        # the SITL takes magnitudes and spins each motor its own way; a reversed command means "stop"
        w = np.asarray(omega_signed, float) * self.spin
        self.quad.set_rotor_commands(np.maximum(w, 0.0))

    def advance(self, dt_s: float) -> None:
        for _ in range(max(1, int(round(dt_s / self.dt)))):
            self.quad.step(self.dt)

    def remove_propeller(self, i: int) -> None:
        self.quad.remove_propeller(i)

    def fail_motor(self, i: int) -> None:
        self.quad.fail_motor(i)

    def on_ground(self) -> bool:
        from sitl.physics import ContactState

        return self.quad.contact is not ContactState.AIRBORNE


def sitl_physics_available() -> bool:
    try:
        import sitl.physics  # noqa: F401
    except ImportError:
        return False
    return True


def make_plant(
    kind: str,
    params: MulticopterParams,
    position_m: np.ndarray,
    R_WB: np.ndarray,
    body_rate: np.ndarray,
    motor_speed: np.ndarray,
    thrust_max_N: float | None = None,
) -> Plant:
    """``kind`` = ``"test"`` (this module, dt 0.2 ms) or ``"sitl"`` (sitl.physics, dt 1 ms)."""
    if kind == "test":
        return TruthPlant(params, position_m, R_WB, body_rate, motor_speed)
    if kind == "sitl":
        return SitlPlant(position_m, R_WB, body_rate, motor_speed, thrust_max_N=thrust_max_N)
    raise ValueError(kind)


# ----------------------------------------------------------------------------------------------------
# Closed-loop runners
# ----------------------------------------------------------------------------------------------------


@dataclass
class FlightLog:
    """Samples at the controller rate."""

    t_s: np.ndarray
    position_m: np.ndarray
    body_rate_rad_s: np.ndarray
    z_B_W: np.ndarray  # thrust axis in the world
    modes: list = field(default_factory=list)
    detect_time_s: float | None = None
    detected: frozenset[int] = frozenset()
    ground_contact: bool = False
    events: list = field(default_factory=list)
    detections: list = field(default_factory=list)


def fly_relaxed_hover(
    plant: Plant,
    case,
    ref_position_m: np.ndarray,
    duration_s: float,  # noqa: ANN001
    control,
    ctrl_hz: float = 500.0,
) -> FlightLog:  # noqa: ANN001
    """Fly one failure case from the plant's current state with perfect state feedback at ``ctrl_hz``."""
    from companion.failsafe.relaxed_hover import (
        PositionReference,
        RelaxedHoverMemory,
        VehicleState,
        relaxed_hover_step,
    )

    ref = PositionReference(np.asarray(ref_position_m, float))
    mem = RelaxedHoverMemory()
    dt = 1.0 / ctrl_hz
    ts, ps, ws, zs = [], [], [], []
    for k in range(int(round(duration_s * ctrl_hz))):
        p, v, R, w = plant.kinematics()
        mem, cmd = relaxed_hover_step(case, mem, VehicleState(p, v, R, w), ref, control, dt)
        plant.command(cmd.speed_rad_s)
        ts.append(k * dt)
        ps.append(p.copy())
        ws.append(w.copy())
        zs.append(R[:, 2].copy())
        plant.advance(dt)
    return FlightLog(np.array(ts), np.array(ps), np.array(ws), np.array(zs))


def fly_propeller_loss(
    plant: Plant,
    fail: frozenset[int],
    *,
    t_fail_s: float = 1.0,
    duration_s: float = 10.0,
    failsafe_enabled: bool = True,
    detector_params=None,
    control=None,  # noqa: ANN001
    gyro_sigma_rad_s: float = 0.0,
    accel_sigma_m_s2: float = 0.0,
    rng: np.random.Generator | None = None,
    imu_hz: float = 1000.0,
    ctrl_hz: float = 500.0,
    stop_at_detection: bool = False,
    fault: str = "propeller",
    second_fail: tuple[float, frozenset[int]] | None = None,
    ref_step_m: tuple[float, np.ndarray] | None = None,
    detector=None,  # noqa: ANN001  (an object with the PropellerLossDetector call contract; None: that one)
) -> FlightLog:
    """Hover under the no-failure LQR ("normal control"), remove ``fail`` at ``t_fail_s``; the detector feeds
    supervisor, which switches the runtime to the relaxed-hover tick holding the position at detection."""
    from companion.failsafe.params import RelaxedHoverParams, SupervisorParams, hummingbird
    from companion.failsafe.propeller_loss import PropellerLossDetector
    from companion.failsafe.relaxed_hover import (
        PositionReference,
        RelaxedHoverMemory,
        VehicleState,
        relaxed_hover_step,
        relaxed_hover_tick,
    )
    from companion.failsafe.supervisor import Controller, SupervisorInputs, initial_state, step
    from companion.failsafe.tables import failure_table

    params = hummingbird()
    control = control or RelaxedHoverParams()
    table = failure_table()
    nominal = table[frozenset()]
    detector = detector if detector is not None else PropellerLossDetector(params, detector_params)
    detector.reset_motor_model(nominal.solution.rotor_speed_rad_s)
    sup_params = SupervisorParams()
    sup = initial_state(0.0)
    p0, _, _, _ = plant.kinematics()
    ref = PositionReference(p0.copy())
    mem = RelaxedHoverMemory()
    rng = rng or np.random.default_rng(0)
    n_ctrl = int(round(imu_hz / ctrl_hz))
    dt_imu, dt_ctrl = 1.0 / imu_hz, 1.0 / ctrl_hz
    log = FlightLog(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    ts, ps, ws, zs = [], [], [], []
    cmd_speed = nominal.solution.rotor_speed_rad_s.copy()
    failed_now: frozenset[int] = frozenset()
    for k in range(int(round(duration_s * imu_hz))):
        t = k * dt_imu
        if not failed_now and fail and t >= t_fail_s - 1e-9:
            for i in fail:
                plant.fail_motor(i) if fault == "motor" else plant.remove_propeller(i)
            failed_now = fail
        if second_fail is not None and abs(t - second_fail[0]) < 0.5 * dt_imu:
            for i in second_fail[1]:
                plant.remove_propeller(i)
        if ref_step_m is not None and abs(t - ref_step_m[0]) < 0.5 * dt_imu:
            ref = PositionReference(ref.position_m + ref_step_m[1])
        p, v, R, w = plant.kinematics()
        gyro = w + gyro_sigma_rad_s * rng.standard_normal(3)
        accel = plant.specific_force() + accel_sigma_m_s2 * rng.standard_normal(3)
        out = detector.step(gyro, accel, cmd_speed, dt_imu, esc_speed_rad_s=plant.esc_speeds())
        if out.detected_now:
            log.detections.append((t, out.detected_now, out.source))
            if log.detect_time_s is None:
                log.detect_time_s, log.detected = t, out.failed
                if stop_at_detection:
                    break
        if k % n_ctrl == 0:
            inputs = SupervisorInputs(
                positioning_ok=True,
                last_ground_command_s=t,
                last_update_s=t,
                last_data_s=t,
                height_m=float(p[2]),
                failed_propellers=out.failed if failsafe_enabled else frozenset(),
            )
            prev_mode = sup.mode
            sup, act = step(sup, inputs, t, sup_params)
            log.events += list(act.events)
            state = VehicleState(p, v, R, gyro)
            if act.controller is Controller.RELAXED_HOVER:
                if act.events:  # entered, or the failed set changed: start the relaxed hover (spin-up) afresh
                    if prev_mode is not sup.mode:
                        ref = PositionReference(p.copy())  # hold the point of the first detection
                    mem = RelaxedHoverMemory()
                mem, cmd = relaxed_hover_tick(table, act.failed_propellers, mem, state, ref, control, dt_ctrl)
            elif act.motors_off:
                cmd = None
            else:
                mem, cmd = relaxed_hover_step(nominal, mem, state, ref, control, dt_ctrl)
            cmd_speed = np.zeros(4) if cmd is None else cmd.speed_rad_s
            plant.command(cmd_speed)
            log.modes.append(sup.mode)
            ts.append(t)
            ps.append(p.copy())
            ws.append(w.copy())
            zs.append(R[:, 2].copy())
        plant.advance(dt_imu)
        if plant.on_ground():
            log.ground_contact = True
            break
    log.t_s, log.position_m, log.body_rate_rad_s, log.z_B_W = (
        np.array(ts),
        np.array(ps),
        np.array(ws),
        np.array(zs),
    )
    return log
