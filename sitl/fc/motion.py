"""Straight-line setpoint generator for the auto modes (pure): trapezoidal speed along a segment.

PX4's auto modes follow jerk-limited trajectories (MPC_JERK_AUTO, MPC_ACC_HOR, MPC_XY_CRUISE); this emulation uses
the simpler acceleration-limited profile: accelerate at ``acc`` up to ``speed``, cruise, decelerate, stop exactly at
the end. Position, velocity and acceleration are the feed-forward for the position controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LineMotion", "TakeoffClimb", "WaypointMotion", "max_speed_from_distance", "max_speed_in_turn"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class LineMotion:
    start_m: Vec3
    end_m: Vec3
    speed_m_s: float
    acc_m_s2: float
    t0_us: int

    @property
    def length_m(self) -> float:
        return math.dist(self.start_m, self.end_m)

    def _profile(self) -> tuple[float, float, float]:
        """(peak speed, acceleration time, cruise time)."""
        d, v, a = self.length_m, max(self.speed_m_s, 1e-3), max(self.acc_m_s2, 1e-3)
        if d <= v * v / a:  # triangle
            v = math.sqrt(d * a)
            return v, v / a, 0.0
        return v, v / a, (d - v * v / a) / v

    @property
    def duration_s(self) -> float:
        v, ta, tc = self._profile()
        return 2 * ta + tc

    def at(self, now_us: int) -> tuple[Vec3, Vec3, Vec3]:
        d = self.length_m
        if d < 1e-9:
            return self.end_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        u = tuple((e - s) / d for s, e in zip(self.start_m, self.end_m, strict=True))
        v, ta, tc = self._profile()
        a = v / ta if ta > 0 else 0.0
        t = max(0.0, (now_us - self.t0_us) * 1e-6)
        if t < ta:
            s, sd, sdd = 0.5 * a * t * t, a * t, a
        elif t < ta + tc:
            s, sd, sdd = 0.5 * a * ta * ta + v * (t - ta), v, 0.0
        elif t < 2 * ta + tc:
            tr = 2 * ta + tc - t
            s, sd, sdd = d - 0.5 * a * tr * tr, a * tr, -a
        else:
            s, sd, sdd = d, 0.0, 0.0
        pos = tuple(p + s * ui for p, ui in zip(self.start_m, u, strict=True))
        return pos, tuple(sd * ui for ui in u), tuple(sdd * ui for ui in u)  # type: ignore[return-value]

    def done(self, now_us: int) -> bool:
        return (now_us - self.t0_us) * 1e-6 >= self.duration_s


def max_speed_from_distance(jerk_m_s3: float, acc_m_s2: float, distance_m: float, final_speed_m_s: float) -> float:
    """The highest speed from which a jerk- and acceleration-limited brake still ends at ``final_speed_m_s`` after
    ``distance_m`` (PX4 v1.16 ``math::trajectory::computeMaxSpeedFromDistance``, re-derived): the root of
    v² + (4 a²/j) v − (2 a d + v_f²) = 0."""
    b = 4.0 * acc_m_s2 * acc_m_s2 / max(jerk_m_s3, 1e-3)
    c = -2.0 * acc_m_s2 * max(distance_m, 0.0) - final_speed_m_s * final_speed_m_s
    return 0.5 * (-b + math.sqrt(b * b - 4.0 * c))


def max_speed_in_turn(turn_rad: float, acc_m_s2: float, acceptance_m: float) -> float:
    """Speed through a waypoint whose legs meet at ``turn_rad`` (0: straight on, π: reverse), PX4 v1.16
    ``computeMaxSpeedInWaypoint``: sqrt(a d tan(α/2)) with α = π − turn the angle between the legs."""
    alpha = min(max(math.pi - turn_rad, 0.0), math.pi - 1e-6)
    return math.sqrt(max(acc_m_s2 * acceptance_m * math.tan(alpha / 2.0), 0.0))


#: the leg counts as flown when the reference is this close to its end (the vehicle's acceptance radius decides
#: when the waypoint is reached)
WAYPOINT_DONE_M = 0.1


class WaypointMotion:
    """PX4 v1.16's auto-mode leg (``FlightTaskAuto`` + ``PositionSmoothing`` + ``VelocitySmoothing``, re-derived):
    a jerk-limited (``jerk_m_s3`` = MPC_JERK_AUTO, ``acc_m_s2`` = MPC_ACC_HOR) reference along the straight line
    whose target speed is the cruise speed capped by the speed from which it can still brake to ``exit_m_s`` at
    the end (`max_speed_from_distance`). While the vehicle lags the reference by ``err_max_m`` (MPC_XY_ERR_MAX)
    the reference's time runs slower, 1 − lag / err_max, as PX4's time stretch. ``v0_m_s``: the speed along the
    line at the start (Hold's braking); ``done_m``: how close to the end the reference counts as done. Same interface
    as `LineMotion` (``at``, ``done``); stateful: ``at`` integrates from the previous call in 10 ms steps.

    ``reversible``: the reference may move backwards along the line — it starts from ``v0_m_s`` and ``a0_m_s2`` of
    either sign (a reference already moving, e.g. away from the point it must now stop on) and heads back onto the
    end if it passes it, as PX4's smoothed reference continues from its state when the target changes within the
    same flight task (Hold → Land: ``FlightTaskAuto`` keeps its ``PositionSmoothing`` state)."""

    STEP_US = 10_000

    def __init__(self, start_m: Vec3, end_m: Vec3, speed_m_s: float, acc_m_s2: float, jerk_m_s3: float,
                 t0_us: int, exit_m_s: float = 0.0, err_max_m: float = 0.0, v0_m_s: float = 0.0,
                 done_m: float = WAYPOINT_DONE_M, a0_m_s2: float = 0.0, reversible: bool = False) -> None:
        self.start_m, self.end_m, self.t0_us = start_m, end_m, t0_us
        self.done_m = done_m
        self.reversible = reversible
        self.speed_m_s = max(speed_m_s, 1e-3)
        self.acc_m_s2, self.jerk_m_s3 = max(acc_m_s2, 1e-3), max(jerk_m_s3, 1e-3)
        self.exit_m_s = min(max(exit_m_s, 0.0), self.speed_m_s)
        self.err_max_m = err_max_m
        self.length_m = math.dist(start_m, end_m)
        self._u = tuple((e - s) / self.length_m for s, e in zip(start_m, end_m, strict=True)) \
            if self.length_m > 1e-9 else (0.0, 0.0, 0.0)
        self._t_us = t0_us
        self.s_m = self.a_m_s2 = 0.0
        self.v_m_s = 0.0
        if self.length_m > 1e-9:  # along the line (braking onto a point)
            self.v_m_s = v0_m_s if reversible else max(v0_m_s, 0.0)
            self.a_m_s2 = a0_m_s2 if reversible else 0.0

    def _step(self, dt_s: float) -> None:
        rem = self.length_m - self.s_m
        if self.reversible:
            self._step_reversible(dt_s, rem)
            return
        v_t = min(self.speed_m_s, max_speed_from_distance(self.jerk_m_s3, self.acc_m_s2, rem, self.exit_m_s))
        self.a_m_s2 = _jerk_limited_acc(self.v_m_s, self.a_m_s2, v_t, self.acc_m_s2, self.jerk_m_s3, dt_s)
        v_new = max(self.v_m_s + self.a_m_s2 * dt_s, 0.0)
        self.s_m = min(self.s_m + 0.5 * (self.v_m_s + v_new) * dt_s, self.length_m)
        self.v_m_s = v_new
        if self.s_m >= self.length_m:
            self.v_m_s = self.a_m_s2 = 0.0

    def _step_reversible(self, dt_s: float, rem: float) -> None:
        """The same jerk-limited law with signed speeds: the target speed points at the end from either side."""
        v_t = math.copysign(min(self.speed_m_s, max_speed_from_distance(self.jerk_m_s3, self.acc_m_s2, abs(rem),
                                                                        self.exit_m_s)), rem)
        self.a_m_s2 = _jerk_limited_acc(self.v_m_s, self.a_m_s2, v_t, self.acc_m_s2, self.jerk_m_s3, dt_s)
        v_new = self.v_m_s + self.a_m_s2 * dt_s
        self.s_m += 0.5 * (self.v_m_s + v_new) * dt_s
        self.v_m_s = v_new

    def at(self, now_us: int, vehicle_m: Vec3 | None = None) -> tuple[Vec3, Vec3, Vec3]:
        stretch = 1.0
        if vehicle_m is not None and self.err_max_m > 0.0 and self.length_m > 1e-9:
            ref = tuple(p + self.s_m * ui for p, ui in zip(self.start_m, self._u, strict=True))
            lag = sum((r - q) * ui for r, q, ui in zip(ref, vehicle_m, self._u, strict=True))  # vehicle behind: > 0
            err = math.hypot(ref[0] - vehicle_m[0], ref[1] - vehicle_m[1])
            if lag >= 0.0:
                stretch = 1.0 - min(max(err / self.err_max_m, 0.0), 1.0)
        while self._t_us + self.STEP_US <= now_us:
            self._t_us += self.STEP_US
            if self.length_m > 1e-9:
                self._step(self.STEP_US * 1e-6 * stretch)
        pos = tuple(p + self.s_m * ui for p, ui in zip(self.start_m, self._u, strict=True))
        return (pos, tuple(self.v_m_s * ui for ui in self._u),  # type: ignore[return-value]
                tuple(self.a_m_s2 * ui for ui in self._u))

    def done(self, now_us: int) -> bool:  # noqa: ARG002 - LineMotion's interface
        if self.reversible:
            return abs(self.length_m - self.s_m) <= self.done_m and abs(self.v_m_s) <= 0.05
        return self.length_m - self.s_m <= self.done_m


def _jerk_limited_acc(v_m_s: float, a_m_s2: float, v_target_m_s: float, acc_m_s2: float, jerk_m_s3: float,
                      dt_s: float) -> float:
    """The next acceleration towards ``v_target_m_s``: the acceleration from which the jerk limit still reaches the
    target speed with zero acceleration, approached at the jerk limit (PX4's VelocitySmoothing, re-derived)."""
    dv = v_target_m_s - v_m_s
    a_des = math.copysign(min(acc_m_s2, math.sqrt(2.0 * jerk_m_s3 * abs(dv))), dv)
    da = jerk_m_s3 * dt_s
    return a_m_s2 + min(max(a_des - a_m_s2, -da), da)


class TakeoffClimb:
    """PX4 v1.16's take-off climb from the ground (re-derived from ``FlightTaskAuto`` takeoff constraints,
    ``TakeoffHandling`` and the position controller's take-off states), as a vertical velocity setpoint (up > 0):

    - for COM_SPOOLUP_TIME after arming the motors idle (`at` returns None);
    - then the take-off ramp (MPC_TKO_RAMP_T) raises the upward velocity limit from −g / MPC_Z_VEL_P_ACC (no
      thrust) to MPC_TKO_SPEED, and no vertical acceleration feed-forward is given while it runs;
    - the smoothed reference starts from FlightTaskAuto's on-ground state (``reActivate``: 0.7 m/s downward, zero
      acceleration; FlightModeManager re-applies it until the take-off state reaches the ramp; the ramp starts at
      the end of the spool-up, as PX4 SIH's "Takeoff detected" 0.9 s later shows) and accelerates upward, jerk-limited
      (MPC_JERK_AUTO), at MPC_TKO_SPEED / MPC_TKO_RAMP_T, to MPC_TKO_SPEED, slowing onto the target altitude with
      the same acceleration (`max_speed_from_distance`); its altitude follows the vehicle's (PX4 pins it there
      while climbing near the ground), so the position error plays no part.

    ``at(now_us, z_m)`` returns (vertical velocity setpoint, vertical acceleration feed-forward or NaN), or None
    while the motors idle."""

    STEP_US = 10_000
    V0_DOWN_M_S = 0.7  # FlightTaskAuto::reActivate: the reference on the ground moves 0.7 m/s downward

    def __init__(self, target_z_m: float, t0_us: int, *, spoolup_s: float, speed_m_s: float, ramp_s: float,
                 jerk_m_s3: float, z_vel_p_acc: float, gravity_m_s2: float = 9.80665) -> None:
        self.target_z_m = target_z_m
        self.t_ramp_us = t0_us + round(max(spoolup_s, 0.0) * 1e6)
        self.speed_m_s, self.ramp_s = max(speed_m_s, 1e-3), max(ramp_s, 0.0)
        self.acc_m_s2 = self.speed_m_s / self.ramp_s if self.ramp_s > 0 else 1e3
        self.jerk_m_s3 = max(jerk_m_s3, 1e-3)
        self.v_init_m_s = -gravity_m_s2 / max(z_vel_p_acc, 0.01)  # TakeoffHandling: the ramp starts at no thrust
        self._t_us = self.t_ramp_us
        self.v_m_s, self.a_m_s2 = -self.V0_DOWN_M_S, 0.0

    def ramp_limit_m_s(self, now_us: int) -> float:
        if self.ramp_s <= 0:
            return self.speed_m_s
        progress = min(max((now_us - self.t_ramp_us) * 1e-6 / self.ramp_s, 0.0), 1.0)
        return self.v_init_m_s + progress * (self.speed_m_s - self.v_init_m_s)

    def at(self, now_us: int, z_m: float) -> tuple[float, float] | None:
        if now_us < self.t_ramp_us:
            return None
        while self._t_us + self.STEP_US <= now_us:
            self._t_us += self.STEP_US
            dt = self.STEP_US * 1e-6
            v_t = min(self.speed_m_s, max_speed_from_distance(self.jerk_m_s3, self.acc_m_s2, self.target_z_m - z_m,
                                                              0.0))
            self.a_m_s2 = _jerk_limited_acc(self.v_m_s, self.a_m_s2, v_t, self.acc_m_s2, self.jerk_m_s3, dt)
            self.v_m_s += self.a_m_s2 * dt
        in_ramp = now_us < self.t_ramp_us + round(self.ramp_s * 1e6)
        return min(self.v_m_s, self.ramp_limit_m_s(now_us)), (math.nan if in_ramp else self.a_m_s2)
