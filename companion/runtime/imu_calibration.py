"""The companion's gyro offset calibration at rest: learned while the vehicle is disarmed, on the ground and
still, subtracted from every gyro sample before the estimator and the failsafe see it, frozen while armed.

Why: the companion's EKF has no gyro-bias state (Mueller, PhD thesis, ETH Zurich 2018, [P6] §6.1: the state is
position, velocity and attitude), so it integrates a biased gyro: with (0.01, −0.01, 0.005) rad/s its roll and
pitch settle ≈ 2° off and its yaw drifts, and the [P4] failsafe takes its initial attitude and velocity from it.
PX4 does the same at the autopilot: its gyro calibration averages the gyro of a vehicle at rest and rejects
the calibration when the vehicle moves (PX4 user guide, "Gyroscope calibration"); EKF2 then estimates the
remaining delta-angle bias in flight.

How (pure: the time is the samples' stamps; no clock, no I/O):

- the samples come in blocks (`add_block`); they are split into *windows* of ``window_s``. A window is *at
  rest* when every sample is finite, the gyro's mean norm is below ``max_rate_rad_s`` (a turning vehicle, or a
  bias no calibration should absorb), the mean specific force's norm is within ``max_accel_dev_m_s2`` of g
  (no sustained acceleration) — both plus ``rest_sigmas`` standard errors of a window mean (the noise, from
  the window's own spread) — and its means of gyro and accelerometer agree with the previous window's to
  ``rest_sigmas`` standard errors of the difference (plus a floor ``min_step_rad_s`` / ``min_step_m_s2``): a
  vehicle carried about changes its rates and attitude from window to window; the noise alone does not. A run
  whose mean gyro norm exceeds ``max_rate_rad_s`` (a steady turn) is dropped.
- consecutive rest windows form a *rest run*; a window that fails the test, a non-finite sample, arming or
  leaving the ground ends it. The offset of a rest run is the mean gyro of its newest ``max_rest_s``
  (the freshest of a walking bias); it replaces the applied offset once the run spans ``min_rest_s``, and then
  after every further window.
- per axis, the offset is applied only when it is *significant*: at least ``significant_sigmas`` standard errors
  σ_j/√N (σ_j the samples' spread about the window means). A smaller mean cannot be told from the noise of the
  mean, and applying it would add that noise as a bias the EKF integrates: at the [P6] IMU noise (σ 0.1 / 0.1 /
  0.5 rad/s per 1 kHz sample) 2 s of rest know roll and pitch to ±2.2 mrad/s and yaw to ±11 mrad/s; on a
  gyro without bias a 1.6σ roll offset (3.6 mrad/s) applied took the EKF's dead reckoning over a 2 s UWB
  outage from 0.12 to 0.31 m (measured, hover seed 1). A 10 mrad/s bias is 4.5σ: applied; a 5 mrad/s yaw
  bias is not (it needs 30 s of rest at that noise).
- while armed nothing is learned and the applied offset is frozen; the next rest (disarmed, landed) learns it
  again (a new run; the offset is kept until the new run spans ``min_rest_s``).

Limits: a vehicle turned at a constant rate below ``max_rate_rad_s`` while not accelerating passes the test (it
would be learned as an offset); the at-rest test needs ``min_rest_s`` of stillness before arming (the runtime's
pre-arm wait, `ready`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["GyroOffsetCalibration", "ImuCalibrationParams"]


@dataclass(frozen=True)
class ImuCalibrationParams:
    """Parameters of `GyroOffsetCalibration` (SI units)."""

    window_s: float = 0.25            # rest-test window
    min_rest_s: float = 2.0           # a rest run replaces the applied offset once it spans this
    max_rest_s: float = 30.0          # the offset is the mean of the newest this-long of the run
    max_rate_rad_s: float = 0.1       # a window's mean gyro norm above this (+ the noise), or the run's: turning
    max_accel_dev_m_s2: float = 0.5   # | ‖mean specific force‖ − g | above this (+ the noise): accelerating
    rest_sigmas: float = 5.0          # window-to-window change of the means, in standard errors of the change
    min_step_rad_s: float = 0.005     # ... plus this floor (gyro)
    min_step_m_s2: float = 0.05       # ... and this (accelerometer)
    significant_sigmas: float = 2.5   # an axis' offset is applied when it is at least this many σ/√N
    gravity_m_s2: float = 9.81
    imu_rate_hz: float = 1000.0       # the nominal rate: the window in samples (stamps decide the span)
    enabled: bool = True              # false: never learns (offset zero; `ready` stays False)

    def __post_init__(self) -> None:
        for name in ("window_s", "min_rest_s", "max_rest_s", "max_rate_rad_s", "max_accel_dev_m_s2",
                     "rest_sigmas", "significant_sigmas", "gravity_m_s2", "imu_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"ImuCalibrationParams.{name} must be a finite number > 0, got {v!r}")
        for name in ("min_step_rad_s", "min_step_m_s2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuCalibrationParams.{name} must be a finite number >= 0, got {v!r}")
        if self.max_rest_s < self.min_rest_s:
            raise ValueError("ImuCalibrationParams: max_rest_s must be >= min_rest_s")


class GyroOffsetCalibration:
    """The gyro offset learned at rest (module docstring); `offset_rad_s` is what to subtract (body FLU, rad/s)."""

    def __init__(self, params: ImuCalibrationParams | None = None) -> None:
        self.params = p = params if params is not None else ImuCalibrationParams()
        self._n_win = max(2, round(p.window_s * p.imu_rate_hz))
        #: the applied offset (zeros until a rest run spans min_rest_s), rad/s
        self.offset_rad_s: NDArray[np.float64] = np.zeros(3)
        self.offset_tuple: tuple[float, float, float] = (0.0, 0.0, 0.0)
        #: the offset is +0.0 on every axis: subtracting it changes no sample, bit for bit (consumers skip it)
        self.offset_zero = True
        #: its per-axis standard error σ/√N (inf: not learned), rad/s
        self.std_error_rad_s: NDArray[np.float64] = np.full(3, math.inf)
        #: the rest run's mean gyro behind it, every axis (applied or not), rad/s
        self.mean_rad_s: NDArray[np.float64] = np.zeros(3)
        self.samples = 0          # samples behind the applied offset
        self.updates = 0          # times the applied offset was replaced
        self.rejected_windows = 0  # windows that failed the rest test
        self.nonfinite = 0        # non-finite samples seen while learning
        self.learning = False     # disarmed and on the ground (set_vehicle_state)
        self._buf_g: list[NDArray[np.float64]] = []
        self._buf_a: list[NDArray[np.float64]] = []
        self._buf_n = 0
        self._t_first: int | None = None
        # the current rest run: per window (t_first_us, t_last_us, n, Σg, Σ(g − ḡ_w)², mean a)
        self._run: list[tuple[int, int, int, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]] = []

    # ---------------------------------------------------------------------------------------------- inputs
    def set_vehicle_state(self, armed: bool, on_ground: bool) -> None:
        """The vehicle's state: learning only while disarmed and on the ground; arming or leaving the ground
        ends the rest run (the applied offset is kept, frozen)."""
        learn = self.params.enabled and (not armed) and on_ground
        if not learn and self.learning:
            self._end_run()
        self.learning = learn

    def add_block(self, t_us: Any, gyro_rad_s: NDArray[np.float64], accel_m_s2: NDArray[np.float64]) -> bool:
        """A block of raw samples (stamps, (m, 3) gyro body FLU rad/s, (m, 3) specific force m/s²), in order.
        Ignored unless learning. True when the applied offset was replaced."""
        if not self.learning:
            return False
        g = np.asarray(gyro_rad_s, dtype=float)
        a = np.asarray(accel_m_s2, dtype=float)
        if g.ndim != 2 or g.shape[1] != 3 or a.shape != g.shape or len(t_us) != g.shape[0]:
            raise ValueError("add_block: expected stamps (m,), gyro (m, 3) and accel (m, 3)")
        ok = np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1)
        if not ok.all():
            # a non-finite sample: the window it falls in is not trusted (the run ends at it)
            bad = int(np.count_nonzero(~ok))
            self.nonfinite += bad
            first_bad = int(np.argmin(ok))
            changed = self.add_block(t_us[:first_bad], g[:first_bad], a[:first_bad]) if first_bad else False
            self._end_run()
            rest = first_bad + 1
            return self.add_block(t_us[rest:], g[rest:], a[rest:]) or changed if rest < g.shape[0] else changed
        changed = False
        k = 0
        m = g.shape[0]
        while k < m:
            take = min(self._n_win - self._buf_n, m - k)
            if self._t_first is None:
                self._t_first = int(t_us[k])
            self._buf_g.append(g[k:k + take].copy())  # the caller may reuse its arrays
            self._buf_a.append(a[k:k + take].copy())
            self._buf_n += take
            k += take
            if self._buf_n >= self._n_win:
                changed = self._close_window(int(t_us[k - 1])) or changed
        return changed

    # ---------------------------------------------------------------------------------------------- report
    @property
    def ready(self) -> bool:
        """An offset has been learned (a rest run spanned ``min_rest_s``)."""
        return self.updates > 0

    def report(self) -> dict[str, Any]:
        """Plain data for the run summary and the flight log."""
        return {"enabled": bool(self.params.enabled), "offset_rad_s": self.offset_rad_s.tolist(),
                "mean_rad_s": self.mean_rad_s.tolist(),
                "std_error_rad_s": [None if not math.isfinite(x) else float(x) for x in self.std_error_rad_s],
                "samples": self.samples, "updates": self.updates, "rejected_windows": self.rejected_windows,
                "nonfinite_samples": self.nonfinite}

    def end_run(self) -> None:
        """Forget the current rest run (e.g. the vehicle rebooted: its clock restarted); the offset is kept."""
        self._end_run()

    # ------------------------------------------------------------------------------------------- internals
    def _end_run(self) -> None:
        self._run.clear()
        self._buf_g.clear()
        self._buf_a.clear()
        self._buf_n = 0
        self._t_first = None

    def _close_window(self, t_last: int) -> bool:
        p = self.params
        g = np.concatenate(self._buf_g)
        a = np.concatenate(self._buf_a)
        t_first = self._t_first if self._t_first is not None else t_last
        self._buf_g.clear()
        self._buf_a.clear()
        self._buf_n = 0
        self._t_first = None
        n = g.shape[0]
        gm = g.mean(axis=0)
        am = a.mean(axis=0)
        g_ss = ((g - gm) ** 2).sum(axis=0)
        a_sd = a.std(axis=0)
        g_sd = np.sqrt(g_ss / max(n - 1, 1))
        k = p.rest_sigmas / math.sqrt(n)   # the noise of a window mean, in standard errors
        rest = float(np.linalg.norm(gm)) <= p.max_rate_rad_s + k * float(g_sd.max()) \
            and abs(float(np.linalg.norm(am)) - p.gravity_m_s2) <= p.max_accel_dev_m_s2 + k * float(a_sd.max())
        if rest and self._run:
            _, _, n0, s0, ss0, am0 = self._run[-1]
            gm0 = s0 / n0
            g_se = np.sqrt(ss0 / max(n0 - 1, 1) / n0 + g_ss / max(n - 1, 1) / n)
            a_se = a_sd * math.sqrt(2.0 / n)
            rest = bool(np.all(np.abs(gm - gm0) <= p.rest_sigmas * g_se + p.min_step_rad_s)
                        and np.all(np.abs(am - am0) <= p.rest_sigmas * a_se + p.min_step_m_s2))
        if not rest:
            self.rejected_windows += 1
            self._run.clear()
            return False
        self._run.append((t_first, t_last, n, gm * n, g_ss, am))
        while len(self._run) > 1 and (t_last - self._run[1][0]) * 1e-6 >= p.max_rest_s:
            self._run.pop(0)
        N = sum(w[2] for w in self._run)
        if N < p.min_rest_s * p.imu_rate_hz * (1.0 - 1e-9):  # the run's length in samples (stamps may jitter)
            return False
        mean = sum(w[3] for w in self._run) / N
        if float(np.linalg.norm(mean)) > p.max_rate_rad_s:  # a steady turn (or a gyro no offset should hide)
            self.rejected_windows += 1
            self._run.clear()
            return False
        var = sum(w[4] for w in self._run) / max(N - len(self._run), 1)  # spread about the window means
        se = np.sqrt(var / N)
        self.offset_rad_s = np.where(np.abs(mean) >= p.significant_sigmas * se, mean, 0.0)
        self.offset_tuple = (float(self.offset_rad_s[0]), float(self.offset_rad_s[1]), float(self.offset_rad_s[2]))
        self.offset_zero = all(b == 0.0 and math.copysign(1.0, b) > 0 for b in self.offset_tuple)
        self.std_error_rad_s = se
        self.mean_rad_s = mean
        self.samples = N
        self.updates += 1
        return True
