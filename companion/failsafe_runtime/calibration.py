"""[P4] §5.2 calibration in the runtime: per-propeller thrust factors ((4.31)) and the offboard estimate's level
offset, both from stationary hover.

"In stationary hover the thrust vector points exactly against gravity": the commanded per-motor forces f_i^c,
averaged over a stationary window, give the factors γ_i with f_i = γ_i f_i^c from zero moments and total
thrust m g (`companion.failsafe.calibrate_thrust_factors`, (4.31)). The thesis runs it "automatically whenever
the vehicle is in stationary hover" ([P4] §5.2); so does the failsafe, in normal flight, on PX4's actuator
outputs (SERVO_OUTPUT_RAW), whenever the estimate is still (its speed below ``max_speed_m_s``) for ``window_s``.

What it corrects here: PX4's rate loop on a noisy gyro makes the motor commands jitter, and the motors' lag
averages the *speed*, so the mean thrust falls short of the mean commanded thrust (f ∝ Ω², Jensen): in the
SITL with the P6 IMU noise PX4 hovers with Σ f^c ≈ 1.04 m g. The emergency controller's open-loop collective
(4.30) would otherwise sink the vehicle at ≈ 0.2 m/s² during its 2 s of emergency hover. The factors scale the
SET_ATTITUDE_TARGET collective (by their mean: PX4 spreads the collective evenly) and the commanded forces of
the (4.17) model; the relaxed hover's per-motor thrust bypasses PX4's rate loop and is not scaled.

Pure (time is an argument); factors are clipped to [0.8, 1.25] and the (4.31) solve must be well posed.

**Level offset** (`HoverLevelCalibrator`, [D] beyond the thesis, same principle). The thesis' offboard estimate
is motion capture; ours is the companion EKF, which has no gyro-bias state: with a biased gyro (the scenario's
constant + random-walk model) its roll and pitch settle off the truth (measured on the P6 vehicle with
(0.01, −0.01, 0.005) rad/s + 0.0005 rad/s/√s: +1.5…2.0° roll, −1.8…2.0° pitch, in hover and at 4 m/s alike).
The [P4] estimator takes the attitude of the last update before the loss and dead-reckons from it, so the
emergency hover levels the vehicle to that error: g sin 1.8° = 0.31 m/s², ≈ 0.6 m/s after its 2 s (the
residual speed with gyro bias was 0.7–1.1 m/s from every v0). In stationary hover with calm air the thrust —
body z — points against gravity plus the horizontal acceleration, so the true tilt is known:
θ = (Δv_x/T + k v̄_x)/g, φ = −(Δv_y/T + k v̄_y)/g over a window of length T (yawed frame, k the vehicle's
drag rate). The window mean of the EKF's angles minus that is the EKF's level offset (a sliding window: the
freshest of a walking bias); the failsafe subtracts the latest one from every update's roll and pitch. An
offset above ``max_offset_rad`` (a steady wind tilts the vehicle for real) is rejected. Assumed: the error is
fixed in the yawed frame (a body-fixed bias at constant yaw). Since the runtime removes the gyro offset learned
at rest before the EKF sees a sample (companion/runtime/imu_calibration.py) the level offset is what the bias'
random walk and that offset's error leave (measured at the cut, 40 flights: roll −1.8…+1.0°, pitch −1.0…+1.1°)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from companion.failsafe import MulticopterParams, OffboardUpdate, calibrate_thrust_factors

__all__ = ["FlightGyroBiasEstimator", "HoverLevelCalibrator", "HoverThrustCalibrator"]

GAMMA_RANGE = (0.8, 1.25)


class HoverThrustCalibrator:
    """Block averages of the commanded forces over stationary windows → γ_i of (4.31).

    "Stationary" (the caller's test, per failsafe tick): airborne for 3 s and the estimate's speed below
    ``max_speed_m_s``. A speed held that low for ``window_s`` bounds the window's mean acceleration, and so its
    tilt, by ``2 max_speed_m_s / window_s`` (0.25 m/s²): the thrust points against gravity. There is no body-rate
    bound, as in `HoverLevelCalibrator`: PX4's hover at the P6 IMU noise jitters at the 0.3 rad/s such a bound had
    (the hover's body-rate p95 in truth), so a per-tick bound emptied the window at random. In `failsafe_uwb_cut`,
    seeds 1-12, it let 0 windows complete in 3 flights (γ = 1: the emergency hover sank 0.20, 0.42 and 0.30 m in
    its 2 s) and 1-3 in the others; without it every flight completed 3-5 windows and the emergency hover's height
    changed by -0.11 ... +0.21 m (RMS 0.12 m, 0.20 m with the bound).
    """

    def __init__(self, airframe: MulticopterParams, *, window_s: float = 2.0, max_speed_m_s: float = 0.25) -> None:
        self.airframe = airframe
        self.window_s = window_s
        self.max_speed_m_s = max_speed_m_s
        self.gamma: NDArray[np.float64] = np.ones(airframe.n_rotors)
        self.windows = 0
        self._sum = [0.0] * airframe.n_rotors  # floats: the same sums as a float64 array, without its per-call cost
        self._n = 0
        self._since_s: float | None = None
        arm = max(math.hypot(r[0], r[1]) for r in airframe.rotor_positions_m)
        self._plus = airframe.n_rotors == 4 and all(
            abs(math.hypot(r[0], r[1]) - arm) < 1e-9 for r in airframe.rotor_positions_m)
        self._arm = arm

    @property
    def collective_factor(self) -> float:
        """Mean γ: the actual collective per commanded collective."""
        return float(np.mean(self.gamma))

    def add(self, now_s: float, forces_N: list[float], stationary: bool) -> bool:
        """One sample of commanded forces (N); True when a window completed and γ was updated."""
        if not stationary:
            if self._n or self._since_s is not None:  # (else already reset: nothing to clear, every tick)
                self._sum = [0.0] * len(self._sum)
                self._n = 0
                self._since_s = None
            return False
        if self._since_s is None:
            self._since_s = now_s
        acc = self._sum
        if len(forces_N) != len(acc):
            raise ValueError(f"thrust calibration: {len(forces_N)} forces for {len(acc)} rotors")
        for i, x in enumerate(forces_N):
            acc[i] += x
        self._n += 1
        if now_s - self._since_s < self.window_s:
            return False
        f = np.array(acc) / self._n
        self._sum = [0.0] * len(acc)
        self._n = 0
        self._since_s = None
        af = self.airframe
        if self._plus:
            g = calibrate_thrust_factors(f, self._arm, af.torque_to_thrust_m, af.mass_kg, af.gravity_m_s2)
        else:  # the collective part of (4.31) only
            g = np.full(af.n_rotors, af.mass_kg * af.gravity_m_s2 / float(np.sum(f)))
        if not np.all(np.isfinite(g)) or np.any(g < GAMMA_RANGE[0]) or np.any(g > GAMMA_RANGE[1]):
            return False
        self.gamma = np.asarray(g, dtype=float)
        self.windows += 1
        return True


class HoverLevelCalibrator:
    """The offboard (EKF) estimate's roll/pitch and velocity offsets over sliding windows (module docstring).

    Every update in normal flight joins the flight window and every stationary one the hover window; once a
    window spans ``window_s`` its offset is recomputed from the last ``window_s`` at each update (the freshest
    estimate of a slowly walking bias); an update outside its condition empties the window and keeps the last
    offset. Velocity offset: the window's mean EKF velocity (trapezoid) minus its position change over T.

    Parameters
    ----------
    window_s : float — length of the windows, s.
    gravity_m_s2 : float
    drag_1_s : float — the vehicle's horizontal drag rate at hover (0: drag-free), 1/s.
    max_offset_rad : float — a level offset above this on either axis is discarded (a real tilt: wind).
    max_velocity_offset_m_s : float — a velocity offset above this on either axis is discarded.
    max_speed_m_s, max_tilt_rad : float — "stationary" for the caller: horizontal speed and EKF roll and pitch
        below these (vertical motion does not tilt the thrust; the window's own acceleration and drag are
        accounted for, so a slow drift still gives the offset; the tilt bound keeps the small-angle mean valid).
        No body-rate bound: at the P6 IMU noise PX4's hover itself jitters at 0.1-0.2 rad/s and the [P4]
        estimator's rate estimate exceeded 0.3 rad/s in 1 of 8 hover updates (90th percentile 0.34 rad/s, seed
        103), so a rate bound of 0.3 rad/s let no 2 s window complete in 2 of 7 diagnosis flights.
    """

    max_speed_m_s = 0.5
    max_tilt_rad = 0.2

    def __init__(self, *, window_s: float = 2.0, gravity_m_s2: float = 9.81, drag_1_s: float = 0.0,
                 max_offset_rad: float = 0.1, max_velocity_offset_m_s: float = 0.5) -> None:
        if not (window_s > 0.0 and gravity_m_s2 > 0.0 and drag_1_s >= 0.0 and max_offset_rad > 0.0
                and max_velocity_offset_m_s > 0.0):
            raise ValueError("window_s, gravity_m_s2 and the offset limits must be > 0 and drag_1_s >= 0")
        self.window_s = window_s
        self.gravity_m_s2 = gravity_m_s2
        self.drag_1_s = drag_1_s
        self.max_offset_rad = max_offset_rad
        self.max_velocity_offset_m_s = max_velocity_offset_m_s
        self.offset_rad = (0.0, 0.0)  # (roll, pitch) of the estimate minus the truth, rad
        self.velocity_offset_m_s = (0.0, 0.0)  # (x, y) yawed frame, the estimate minus its position's rate
        self.windows = 0   # level offset updates
        self.velocity_windows = 0
        self.rejected = 0
        # rows: t, roll, pitch, v_x, v_y, p_x, p_y (world: the yaw may turn within a window)
        self._hover: deque[tuple[float, ...]] = deque()
        self._flight: deque[tuple[float, ...]] = deque()

    def _push(self, win: deque[tuple[float, ...]], row: tuple[float, ...], ok: bool) -> float:
        """Append ``row`` (or empty the window); the span of the last ``window_s`` (0 when too short)."""
        if not ok or (win and row[0] <= win[-1][0]):
            win.clear()
            return 0.0
        win.append(row)
        while len(win) > 2 and row[0] - win[1][0] >= self.window_s:
            win.popleft()
        T = row[0] - win[0][0]
        return T if T >= self.window_s and len(win) >= 3 else 0.0

    def add(self, now_s: float, upd: OffboardUpdate, pos_W_m: tuple[float, float], *, stationary: bool,
            flying: bool = True) -> bool:
        """One offboard update (uncorrected) with the estimate's horizontal position (world); ``flying``: in
        normal flight (the velocity window), ``stationary``: also still (the level window). True when the
        level offset was updated."""
        c, s_ = math.cos(upd.yaw_rad), math.sin(upd.yaw_rad)
        vx, vy = upd.velocity_x_m_s, upd.velocity_y_m_s
        row = (now_s, upd.roll_rad, upd.pitch_rad, c * vx - s_ * vy, s_ * vx + c * vy, float(pos_W_m[0]),
               float(pos_W_m[1]))
        finite = all(math.isfinite(v) for v in row) and math.isfinite(c + s_)

        def yawed(wx: float, wy: float) -> tuple[float, float]:  # world -> this update's yawed frame
            return c * wx + s_ * wy, -s_ * wx + c * wy

        T = self._push(self._flight, row, finite and (flying or stationary))
        if T > 0.0:
            f = self._flight
            dv = yawed(*(self._trapezoid_mean(f, j) - (row[j + 2] - f[0][j + 2]) / T for j in (3, 4)))
            if max(abs(dv[0]), abs(dv[1])) <= self.max_velocity_offset_m_s:
                self.velocity_offset_m_s = dv
                self.velocity_windows += 1
        T = self._push(self._hover, row, finite and stationary)
        if T <= 0.0:
            return False
        w, n, g, k = self._hover, len(self._hover), self.gravity_m_s2, self.drag_1_s
        # the thrust's horizontal part: the velocity change plus the drag at the mean speed (the position's rate)
        ax, ay = yawed(*((row[j] - w[0][j]) / T + k * (row[j + 2] - w[0][j + 2]) / T for j in (3, 4)))
        d_phi = sum(r[1] for r in w) / n + math.asin(max(-1.0, min(1.0, ay / g)))  # v̇_y = −g sin φ
        d_theta = sum(r[2] for r in w) / n - math.asin(max(-1.0, min(1.0, ax / g)))  # v̇_x = g sin θ
        if abs(d_phi) > self.max_offset_rad or abs(d_theta) > self.max_offset_rad:
            self.rejected += 1
            return False
        self.offset_rad = (d_phi, d_theta)
        self.windows += 1
        return True

    @staticmethod
    def _trapezoid_mean(win: deque[tuple[float, ...]], j: int) -> float:
        area = sum(0.5 * (a[j] + b[j]) * (b[0] - a[0]) for a, b in zip(list(win)[:-1], list(win)[1:], strict=True))
        return area / (win[-1][0] - win[0][0])

    def corrected(self, upd: OffboardUpdate) -> OffboardUpdate:
        """``upd`` with the level offset removed from its roll and pitch and the velocity offset from its
        velocity."""
        d_phi, d_theta = self.offset_rad
        dvx, dvy = self.velocity_offset_m_s
        if d_phi == 0.0 and d_theta == 0.0 and dvx == 0.0 and dvy == 0.0:
            return upd
        return replace(upd, roll_rad=upd.roll_rad - d_phi, pitch_rad=upd.pitch_rad - d_theta,
                       velocity_x_m_s=upd.velocity_x_m_s - dvx, velocity_y_m_s=upd.velocity_y_m_s - dvy)


class FlightGyroBiasEstimator:
    """The gyro bias in normal flight: the mean gyro minus the mean body rate of the EKF's attitude over a window.

    The runtime removes the gyro offset learned at rest (companion/runtime/imu_calibration.py, [P4] §5.2) from every
    sample before the failsafe sees it; this estimates what is left: over the 2 s rest before arming at the P6 noise
    (σ 0.1 / 0.1 / 0.5 rad/s per 1 kHz sample) the offset is known to ±2.2 / 2.2 mrad/s (1σ; the yaw axis, ±11,
    is left 0), and the bias walks after it. In flight the EKF's attitude follows the truth up to an error that
    changes slowly (the level offset of `HoverLevelCalibrator`), so over a window of T seconds its body-frame
    rotation log(R₀ᵀR)/T is the true mean body rate to (δ(T) − δ(0))/T, and mean(gyro) − that is the bias:
    ±1.1 / 1.1 / 5.6 mrad/s from the noise over 8 s at 1 kHz. Windows span ``min_window_s`` … ``max_window_s`` of
    normal flight (the newest samples; a non-flying update empties the window and keeps the last estimate)."""

    def __init__(self, *, min_window_s: float = 4.0, max_window_s: float = 10.0) -> None:
        if not 0.0 < min_window_s <= max_window_s:
            raise ValueError("expected 0 < min_window_s <= max_window_s")
        self.min_window_s = min_window_s
        self.max_window_s = max_window_s
        self.bias_rad_s: NDArray[np.float64] | None = None  # None until a window of min_window_s
        self.updates = 0
        self._sum = [0.0, 0.0, 0.0]
        self._n = 0
        self._win: deque[tuple[float, NDArray[np.float64], tuple[float, float, float], int]] = deque()

    def add_gyro(self, gyro_rad_s: tuple[float, float, float] | NDArray[np.float64]) -> None:
        """Every raw gyro sample (body FLU, rad/s); non-finite samples are skipped."""
        g0, g1, g2 = float(gyro_rad_s[0]), float(gyro_rad_s[1]), float(gyro_rad_s[2])
        if math.isfinite(g0) and math.isfinite(g1) and math.isfinite(g2):
            s = self._sum
            s[0] += g0
            s[1] += g1
            s[2] += g2
            self._n += 1

    def add_attitude(self, t_s: float, R_WB: NDArray[np.float64], flying: bool) -> bool:
        """The EKF's attitude at its time ``t_s``; True when the bias estimate was updated."""
        win = self._win
        R = np.asarray(R_WB, dtype=float)
        if not flying or not math.isfinite(t_s) or not np.all(np.isfinite(R)) or (win and t_s <= win[-1][0]):
            win.clear()
            return False
        win.append((t_s, R, (self._sum[0], self._sum[1], self._sum[2]), self._n))
        while len(win) > 2 and t_s - win[1][0] >= self.max_window_s:
            win.popleft()
        t0, R0, s0, n0 = win[0]
        T, n = t_s - t0, self._n - n0
        if T < self.min_window_s or n < 100:
            return False
        dR = R0.T @ R  # body-frame rotation over the window: log(dR) / T = the mean body rate
        c = max(-1.0, min(1.0, 0.5 * (float(np.trace(dR)) - 1.0)))
        ang = math.acos(c)
        k = 0.5 if ang < 1e-9 else ang / (2.0 * math.sin(ang))
        rate = k * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / T
        self.bias_rad_s = np.array([(self._sum[j] - s0[j]) / n for j in range(3)]) - rate
        self.updates += 1
        return True
