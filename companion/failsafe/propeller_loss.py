"""Propeller-loss detector from IMU and ESC speed residuals (the thesis leaves detection open, [P3] §5).

**IMU residual** (model-based fault isolation). Each tick the detector predicts what the working propellers
should produce from the **commanded** motor speeds: a first-order motor lag (τ of the airframe, 15 ms) gives
the predicted body-relative speeds ``Ω̂_i``, the air-relative ``ŝ_i = Ω̂_i + r`` gives ``f̂_i = κ_fi
ŝ_i|ŝ_i|`` and (3.3) gives the predicted angular acceleration and specific force. It compares them with the
gyro (difference quotient) and the accelerometer (z_B specific force)::

    ΔM = I_B (ω̇_meas − ω̇_pred),   ΔF = m a_z,meas − Σ f̂_i,    S = LPF_τ( ΔM_x, ΔM_y, ΔM_z, l ΔF )   [N m]

Losing the set F of propellers produces the signature ``S_F = −Σ_{j∈F} ((r_j × z_B) f̂_j + z_B τ̂_j, l
f̂_j)``. The best-matching candidate (every set of up to ``max_simultaneous`` working propellers) is declared
lost when ``‖S − S_F‖ < (1 − imu_match_fraction) ‖S_F‖`` holds for ``imu_persistence_s``. The specific-force
component separates two opposing propellers failing together (their moments cancel; the thrust drop does not).

**ESC residual**. A motor whose measured speed magnitude leaves the lag prediction by more than
``abs + rel·|Ω̂|`` for ``esc_persistence`` consecutive ESC samples is declared lost (a motor that stops, or a
motor racing after its propeller came off). An ESC that regulates speed hides a detached propeller, so the IMU
residual is the primary detector.

**Latency** (measured, ``tests/companion/failsafe/test_failsafe_propeller_loss.py`` and
``bench/bench_failsafe.py``): the filtered residual reaches the match fraction after ≈ τ ln 2 ≈ 3 ms, then the
persistence adds 4 ms: 7–8 ms from the loss at 1 kHz, noise-free or with 0.01 rad/s gyro noise (50 seeded
runs: median 7.5 ms, max 8.0 ms).

Runtime: call :meth:`PropellerLossDetector.step` at the IMU rate (≥ 250 Hz, 1 kHz preferred) with the gyro,
the accelerometer, the commanded signed motor speeds and, when a new ESC sample exists, the measured speed
magnitudes. Feed the cumulative ``failed`` set to the supervisor. :class:`GlrPropellerLossDetector` also takes a
block of samples at once (:meth:`GlrPropellerLossDetector.advance_block`, the failsafe runtime's call).

References
----------
[P3] §2.1, docs/failsafe.md, [P3] §5.3; [P3] (3.3)–(3.5).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.failsafe import _glr_kernels as _gk
from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import GlrDetectorParams, MulticopterParams, PropellerLossParams

_NONE: frozenset[int] = frozenset()
_ZERO4 = (0.0, 0.0, 0.0, 0.0)

__all__ = ["EscCurrentParams", "GlrPropellerLossDetector", "PropellerLossDetector", "PropellerLossOutput",
           "EscCurrentCheck", "advance_rows", "glr_threshold", "glr_tail_probability"]


@dataclass(frozen=True, slots=True)
class PropellerLossOutput:
    """Result of one detector step.

    Attributes
    ----------
    failed : frozenset of int — every propeller known lost so far (0-based); feed to the supervisor.
    detected_now : frozenset of int — propellers declared lost at this step.
    source : str — ``"imu"``, ``"esc"`` or ``""``.
    best_candidate : frozenset of int — the IMU residual's best-matching candidate (may be empty).
    match_ratio : float — ‖S − S_F‖/‖S_F‖ of the best candidate (< 1 − match fraction fires); inf if none.
    signature_N_m : ndarray, shape (4,) — the filtered residual S (the GLR detector: its residual, roll/pitch/
        yaw rate in rad/s and z specific force in m/s²).
    statistic : float — the GLR detector's largest statistic Λ at this step (0 for the residual detector).
    """

    failed: frozenset[int]
    detected_now: frozenset[int]
    source: str
    best_candidate: frozenset[int]
    match_ratio: float
    signature_N_m: NDArray[np.float64]
    statistic: float = 0.0


class PropellerLossDetector:
    """Deterministic propeller-loss detector (no clock: each call advances by ``dt_s``).

    Parameters
    ----------
    vehicle : MulticopterParams — the airframe model (positions, spins, κ_f, κ_τ, I_B, I_Pzz, K_d, τ_motor).
    params : PropellerLossParams
    known_failed : frozenset of int — propellers already known lost.
    """

    def __init__(
        self,
        vehicle: MulticopterParams,
        params: PropellerLossParams | None = None,
        known_failed: frozenset[int] = frozenset(),
    ) -> None:
        self.vehicle = vehicle
        self.params = params or PropellerLossParams()
        self._arm_ref = float(np.max(np.linalg.norm(vehicle.rotor_positions_array, axis=1)))
        self._omega_pred = np.zeros(vehicle.n_rotors)
        self._esc_count = np.zeros(vehicle.n_rotors, dtype=int)
        self._signature = np.zeros(4)
        self._prev_gyro: NDArray[np.float64] | None = None
        self._prev_wdot_pred = np.zeros(3)
        self._prev_force_pred = 0.0
        self._prev_sig_single = np.zeros((vehicle.n_rotors, 4))
        self._candidate: frozenset[int] = frozenset()
        self._candidate_time_s = 0.0
        self._set_failed(frozenset(known_failed))

    @property
    def failed(self) -> frozenset[int]:
        return self._failed

    def _set_failed(self, failed: frozenset[int]) -> None:
        self._failed = failed
        if len(failed) >= self.vehicle.n_rotors:  # nothing left to model: report, stop isolating
            self._candidates = []
            return
        self._model = Multicopter.from_params(self.vehicle, failed)
        self._signature[:] = 0.0
        self._candidate, self._candidate_time_s = frozenset(), 0.0
        working = self._model.active
        k = min(self.params.max_simultaneous, len(working))
        self._candidates = [frozenset(c) for n in range(1, k + 1) for c in itertools.combinations(working, n)]
        # incidence matrix: S_F = incidence @ per-propeller signatures, for all candidates at once
        self._incidence = np.array(
            [[1.0 if i in c else 0.0 for i in range(self.vehicle.n_rotors)] for c in self._candidates]
        ).reshape(len(self._candidates), self.vehicle.n_rotors)

    def reset_motor_model(self, motor_speed_rad_s: NDArray[np.float64]) -> None:
        """Initialise the motor-lag prediction (e.g. to the measured speeds at arming), signed rad/s."""
        self._omega_pred = np.asarray(motor_speed_rad_s, dtype=float).copy()

    def step(
        self,
        gyro_rad_s: NDArray[np.float64],
        accel_m_s2: NDArray[np.float64],
        motor_cmd_rad_s: NDArray[np.float64],
        dt_s: float,
        esc_speed_rad_s: NDArray[np.float64] | None = None,
        airborne: bool = True,
    ) -> PropellerLossOutput:
        """Advance one IMU sample.

        Parameters
        ----------
        gyro_rad_s : ndarray, shape (3,) — body rate, FLU, rad/s (bias-corrected if known).
        accel_m_s2 : ndarray, shape (3,) — accelerometer specific force, body FLU, m/s².
        motor_cmd_rad_s : ndarray, shape (R,) — commanded body-relative motor speeds, signed (σ_i Ω > 0),
            rad/s.
        dt_s : float — time since the previous sample, s.
        esc_speed_rad_s : ndarray, shape (R,), optional — measured |Ω| per motor if a new ESC sample arrived.
        airborne : bool — both residuals are evaluated only in flight (ground contact forces are unmodelled,
            and motors spin up on arming); the motor-lag prediction keeps running.
        """
        p, veh, model = self.params, self.vehicle, self._model
        gyro = np.asarray(gyro_rad_s, dtype=float)
        cmd = np.asarray(motor_cmd_rad_s, dtype=float)
        detected: frozenset[int] = frozenset()
        source = ""

        # ESC residual on the lag prediction of the previous step (the speeds the ESC should report now)
        if p.use_esc and airborne and esc_speed_rad_s is not None:
            meas = np.abs(np.asarray(esc_speed_rad_s, dtype=float))
            pred = np.abs(self._omega_pred)
            bad = np.abs(meas - pred) > p.esc_abs_threshold_rad_s + p.esc_rel_threshold * pred
            self._esc_count = np.where(bad, self._esc_count + 1, 0)
            hits = (
                frozenset(int(i) for i in np.flatnonzero(self._esc_count >= p.esc_persistence)) - self._failed
            )
            if hits:
                detected, source = hits, "esc"

        # IMU residual: measured minus predicted (prediction made from the previous step's state)
        best: frozenset[int] = frozenset()
        ratio = float("inf")
        if p.use_imu and airborne and self._prev_gyro is not None and not detected:
            wdot_meas = (gyro - self._prev_gyro) / dt_s
            d_m = model.inertia @ (wdot_meas - self._prev_wdot_pred)
            d_f = veh.mass_kg * float(accel_m_s2[2]) - self._prev_force_pred
            raw = np.array([d_m[0], d_m[1], d_m[2], self._arm_ref * d_f])
            self._signature += min(dt_s / p.imu_filter_tau_s, 1.0) * (raw - self._signature)
            if self._candidates:
                s_f = self._incidence @ self._prev_sig_single  # (n_candidates, 4)
                norm_f = np.sqrt(np.einsum("ij,ij->i", s_f, s_f))
                diff = s_f - self._signature
                cost = np.sqrt(np.einsum("ij,ij->i", diff, diff)) / np.maximum(norm_f, 1e-300)
                cost[norm_f < p.imu_min_signature_N_m] = np.inf
                j = int(np.argmin(cost))
                ratio = float(cost[j])
                if math.isfinite(ratio):
                    best = self._candidates[j]
            if best and ratio < 1.0 - p.imu_match_fraction:
                if best != self._candidate:
                    self._candidate, self._candidate_time_s = best, 0.0
                else:
                    self._candidate_time_s += dt_s
                if self._candidate_time_s >= p.imu_persistence_s:
                    detected, source = best, "imu"
            else:
                self._candidate, self._candidate_time_s = frozenset(), 0.0
        elif not airborne:
            self._signature[:] = 0.0

        # prediction for the next step from the commands and the motor-lag model
        alpha = min(dt_s / veh.tau_motor_s, 1.0)
        self._omega_pred = self._omega_pred + alpha * (cmd - self._omega_pred)
        active = list(model.active)
        s = self._omega_pred[active] + gyro[2]  # air-relative ([P3] §2.1)
        f = np.maximum(model.force_from_speed(s), 0.0)
        self._prev_wdot_pred = model.angular_acceleration(f, gyro)
        self._prev_force_pred = float(np.sum(f))
        sig_single = np.zeros((veh.n_rotors, 4))
        torque = -(model.kappa_tau / model.kappa_f) * f  # τ_j = −(κ_τ/κ_fj) f_j
        sig_single[active, :3] = -(model.moment_arm * f[:, None])
        sig_single[active, 2] -= torque
        sig_single[active, 3] = -self._arm_ref * f
        self._prev_sig_single = sig_single
        self._prev_gyro = gyro.copy()

        if detected:
            self._set_failed(self._failed | detected)
        return PropellerLossOutput(
            failed=self._failed,
            detected_now=detected,
            source=source,
            best_candidate=best,
            match_ratio=ratio,
            signature_N_m=self._signature.copy(),
        )


# ============================================================================ ESC current cross-check
@dataclass(frozen=True, slots=True)
class EscCurrentParams:
    """The ESC current cross-check of :class:`GlrPropellerLossDetector` (docs/failsafe.md §3, "The ESC current
    cross-check"). All values [D]; the thesis leaves detection open ([P3] §5).

    A motor that loses its propeller keeps following its speed command unloaded: its speed says nothing, its current
    falls to the idle (no-load) current. A loaded motor draws ``I = I_0 + m_i Ω²`` (the reaction torque κ_τ Ω² of
    [P3] (3.5) over the motor's torque constant, plus the no-load current); :class:`EscCurrentCheck` learns each
    rotor's ``m_i`` in flight (least squares with forgetting on the measured speed and current) and calls rotor i
    *low* on an ESC sample when ``I < I_0 + ratio_threshold · m_i Ω²`` while the expected load current ``m_i Ω²``
    is at least ``min_load_A``.

    Attributes
    ----------
    use_current : bool — run the cross-check (when the ESCs report currents).
    idle_current_A : float — the motors' no-load current I_0, A (the SITL airframes' 0.3 A; a motor's data sheet).
    ratio_threshold : float — low below this fraction of the expected load current (0.5: the midpoint between a
        loaded motor and one without its propeller).
    min_load_A : float — the test runs for a rotor only when its expected load current is at least this, A (the
        midpoint then lies 0.8 A = 4 σ of a 0.2 A current noise from both; at the P6 hover, 2.4 A, 5.9 σ).
    min_speed_rad_s : float — rotors slower than this (measured) are neither tested nor learned, rad/s.
    learn_samples : int — ESC samples a rotor's ratio is learned from before its test starts.
    memory_samples : float — the learning's forgetting time constant, in ESC samples.
    persistence : int — consecutive low ESC samples that declare the rotor lost on the current alone.
    confirm_min_gain : float — a GLR decision (Λ ≥ h) whose fitted gain is in [confirm_min_gain, min_gain) is
        taken when the ESC current of every rotor it names is low on the latest ESC sample.
    """

    use_current: bool = True
    idle_current_A: float = 0.3
    ratio_threshold: float = 0.5
    min_load_A: float = 1.6
    min_speed_rad_s: float = 100.0
    learn_samples: int = 100
    memory_samples: float = 500.0
    persistence: int = 2
    confirm_min_gain: float = 0.15

    def __post_init__(self) -> None:
        nums = (self.idle_current_A, self.ratio_threshold, self.min_load_A, self.min_speed_rad_s,
                self.memory_samples, self.confirm_min_gain)
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in nums):
            raise ValueError("ESC current cross-check: the thresholds must be finite numbers")
        if not (self.idle_current_A >= 0.0 and 0.0 < self.ratio_threshold < 1.0 and self.min_load_A > 0.0
                and self.min_speed_rad_s >= 0.0 and self.memory_samples >= 1.0 and 0.0 < self.confirm_min_gain < 1.0):
            raise ValueError("ESC current cross-check: need idle_current_A >= 0 A, 0 < ratio_threshold < 1, "
                             "min_load_A > 0 A, min_speed_rad_s >= 0 rad/s, memory_samples >= 1, "
                             "0 < confirm_min_gain < 1")
        for name in ("persistence", "learn_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ESC current cross-check: {name} must be an integer >= 1, got {v!r}")


class EscCurrentCheck:
    """The per-rotor current model ``I = I_0 + m_i Ω²`` learned in flight and the low-current test (pure: no
    clock; one :meth:`test` per ESC sample). ``m_i = A_i / B_i`` with ``A_i ← λ A_i + (I_i − I_0) Ω_i²``,
    ``B_i ← λ B_i + Ω_i⁴`` (least squares through the origin, forgetting λ = 1 − 1/memory_samples), updated
    only on samples where the rotor is not low (a loss is not learned)."""

    def __init__(self, n_rotors: int) -> None:
        self._n = n_rotors
        self.reset()

    def reset(self) -> None:
        n = self._n
        self._a = [0.0] * n
        self._b = [0.0] * n
        self.samples = [0] * n

    def ratio(self, i: int) -> float:
        """The learned m_i, A s²/rad² (NaN before any sample)."""
        return self._a[i] / self._b[i] if self._b[i] > 0.0 else math.nan

    def test(self, speed_rad_s: Sequence[float], current_A: Sequence[float], working: Sequence[int],
             p: EscCurrentParams) -> list[int] | None:
        """One ESC sample: per rotor (motor order) 1 low, 0 not low, −1 not tested (too slow, too light a load,
        still learning, or not in ``working``); None when the sample carries no current (a value not finite, or
        every current ≤ 0: an ESC without current telemetry sends zeros)."""
        n = self._n
        if len(current_A) < n or len(speed_rad_s) < n:
            return None
        ok_any = False
        for i in range(n):
            c = current_A[i]
            if not (c - c == 0.0):  # NaN or inf
                return None
            if c > 0.0:
                ok_any = True
        if not ok_any:
            return None
        lam = 1.0 - 1.0 / p.memory_samples
        i0 = p.idle_current_A
        out = [-1] * n
        a, b, samples = self._a, self._b, self.samples
        for i in working:
            w = abs(speed_rad_s[i])
            if not (w >= p.min_speed_rad_s and w - w == 0.0):
                continue
            w2 = w * w
            c = current_A[i]
            low = False
            if samples[i] >= p.learn_samples and b[i] > 0.0:
                load = a[i] / b[i] * w2
                if load >= p.min_load_A:
                    low = c < i0 + p.ratio_threshold * load
                    out[i] = 1 if low else 0
            if not low:
                a[i] = lam * a[i] + (c - i0) * w2
                b[i] = lam * b[i] + w2 * w2
                samples[i] += 1
        return out


# ============================================================================ sequential (GLR) detector
def glr_tail_probability(h: float) -> float:
    """P(Λ > h) under H0 for one onset and hypothesis: Λ = ½ Z² counted only when the fitted amplitude is
    positive (Z > 0; a loss removes thrust), Z standard normal: ``½ erfc(√h)`` ≈ e^(−h)/(2√(πh))."""
    return 0.5 * math.erfc(math.sqrt(max(h, 0.0)))


def _match_ratio(threshold: float, lam: float) -> float:
    """The GLR's reported match ratio h/Λ of a test (below 1 when Λ passed the threshold h); inf for Λ ≤ 0."""
    return threshold / lam if lam > 0 else math.inf


def glr_threshold(false_alarms: float, duration_s: float, rate_hz: float, n_onsets: int, n_hypotheses: int
                  ) -> float:
    """The threshold h for an expected ``false_alarms`` over ``duration_s`` of samples at ``rate_hz``, each
    testing ``n_onsets`` × ``n_hypotheses`` (union bound: p = false_alarms / tests, P(Λ > h) = p)."""
    tests = duration_s * rate_hz * n_onsets * n_hypotheses
    p = min(false_alarms / max(tests, 1.0), 0.5)
    lo, hi = 0.0, 200.0  # erfc(√h) decreases in h
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if glr_tail_probability(mid) > p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class GlrPropellerLossDetector:
    """Propeller-loss detector for vibration-level IMU noise: a GLR test per loss hypothesis on an undifferen-
    tiated residual (docs/failsafe.md §3, "Detection at the P6 IMU noise"; the thesis leaves detection open).

    **Residual** (every IMU sample). The commanded speeds pass the motor lag (τ_motor, as in
    :class:`PropellerLossDetector`) to the predicted forces ``f̂_i`` and (3.3) to the predicted angular
    acceleration ``ω̇̂``. The predicted rate integrates it and is anchored to the gyro by a critically damped
    complementary filter with an angular-acceleration bias state (natural frequency ω_n: ``anchor_hz`` on roll
    and pitch, ``anchor_slow_hz`` on yaw)::

        ω̂⁻_k = ω̂_{k−1} + Δt (ω̇̂_{k−1} + b),   e_k = ω_k − ω̂⁻_k,   ω̂_k = ω̂⁻_k + 2ω_n Δt e_k,  b += ω_n² Δt e_k

    and the z specific force residual ``e_a = a_z − Σ f̂ / m − b_a`` (b_a a first-order ``anchor_slow_hz``
    bias). The predicted speeds are the commands' ``command_tau_s`` average (see :class:`GlrDetectorParams`).
    Losing the set F at sample k0 adds a ramp ``α_F (k − k0 + 1) Δt`` to ``e`` (α_F = I⁻¹ of F's moment,
    −Σ_{j∈F} (r_j × z_B) f̂_j + z_B τ̂_j) and a step ``c_F = −Σ_{j∈F} f̂_j / m`` to ``e_a``.

    **Test**. For each hypothesis (every single working propeller, and every pair whose roll/pitch moments
    cancel: the opposing pairs) and each onset in the last ``window_s``, with the signature s_k, the residual
    weighted by the inverse noise variances W = diag(σ_gx⁻², σ_gy⁻², σ_gz⁻², σ_az⁻²)::

        S = Σ_k s_kᵀ W e_k,   E = Σ_k s_kᵀ W s_k,   Λ = S² / (2E)  (S > 0),   gain = S / E

    Under H0 (white noise) Λ is ½χ²₁ for each onset and hypothesis; the threshold ``h`` is derived for
    ``false_alarms`` expected over ``design_duration_s`` by a union bound (:func:`glr_threshold`). The
    hypothesis with the largest Λ ≥ h whose fitted gain is in [min_gain, max_gain] is declared lost.

    **ESC**. A stopped motor is caught by the ESC residual of :class:`PropellerLossDetector` (``esc_*`` of
    :class:`PropellerLossParams`); with ESC telemetry an IMU decision is held ``esc_hold_s`` when another
    rotor's ESC is off its prediction and the named rotor's is not.

    **ESC current** (:class:`EscCurrentParams`; mirrored by the C port's `fs_glr_detector_note_esc_current`). Each
    new ESC sample's currents (:meth:`note_esc_current`, before the IMU sample's :meth:`advance`) are tested by
    :class:`EscCurrentCheck`: a
    rotor low on ``persistence`` consecutive ESC samples is declared lost (source ``"esc_current"``), and a GLR decision
    whose gain is in the lower band [``confirm_min_gain``, ``min_gain``) is taken when the current of its rotor is
    low on the latest sample (source ``"imu+current"``). A low current also counts as an ESC disagreement for
    ``esc_hold_s``. Without currents (none reported, or ``use_current``/``use_esc`` off) nothing changes.

    The same call contract as :class:`PropellerLossDetector` (``step``, ``failed``, ``reset_motor_model``).
    """

    def __init__(self, vehicle: MulticopterParams, params: GlrDetectorParams | None = None,
                 esc: PropellerLossParams | None = None, known_failed: frozenset[int] = frozenset(),
                 current: EscCurrentParams | None = None) -> None:
        self.vehicle = vehicle
        self.params = params or GlrDetectorParams()
        self.esc = esc or PropellerLossParams()
        #: the ESC current cross-check's parameters (may be replaced before the flight)
        self.current = current or EscCurrentParams()
        p = self.params
        n_on = max(1, round(p.window_s * p.design_rate_hz))
        self._window = n_on
        self._w_gyro = 1.0 / np.square(np.asarray(p.gyro_sigma_rad_s, dtype=float))
        ages = np.arange(n_on, 0, -1, dtype=float)  # onset ages in samples, oldest onset first, the newest 1
        msum = ages * (ages + 1.0) * (2.0 * ages + 1.0) / 6.0  # Σ_{k=1..m} k²: the ramp's energy over m samples
        self._ages, self._msum = ages, msum
        n = vehicle.n_rotors
        self._n = n
        #: the kernels' state (companion.failsafe._glr_kernels: layout there): filter, test and motor-model state
        self._st = np.zeros(_gk.state_size(n))
        self._cmd_at = _gk.cmd_at(n)
        self._cmd_end = self._cmd_at + n
        k = self._k = np.zeros(_gk.K_N)
        k[_gk.K_WN0:_gk.K_WN2 + 1] = 2.0 * math.pi * np.array([p.anchor_hz, p.anchor_hz, p.anchor_slow_hz])
        k[_gk.K_WN_SLOW] = 2.0 * math.pi * p.anchor_slow_hz
        k[_gk.K_MASS] = float(vehicle.mass_kg)
        k[_gk.K_TAU_CMD] = max(p.command_tau_s, vehicle.tau_motor_s)
        k[_gk.K_TAU_MOTOR] = vehicle.tau_motor_s
        k[_gk.K_WACC] = 1.0 / float(p.accel_sigma_m_s2[2]) ** 2
        k[_gk.K_MIN_GAIN], k[_gk.K_MAX_GAIN], k[_gk.K_REARM] = p.min_gain, p.max_gain, p.rearm_s
        self.kernels = _gk.ensure_compiled()  # once per process (numba's cache after the first), never in the loop
        self._advance = _gk.K.advance
        self._run = _gk.K.advance_run
        self._esc_count = [0] * n
        self._esc_bad_now = [False] * n
        self._esc_flagged = False  # some _esc_bad_now is set
        self._esc_seen = False
        self._hold_s = 0.0
        self._cur_check = EscCurrentCheck(n)  # the learned current model, kept across detections
        self._cur_count = [0] * n  # consecutive low-current ESC samples per rotor (0: not low on the latest)
        self._cur_hits: list[int] = []  # rotors the current alone declares at the next advance
        #: (best hypothesis index, Λ, fitted gain) of the last `advance` that ran the test, else None
        self.last_test: tuple[int, float, float] | None = None
        self.threshold = 0.0
        # the model's arrays (rebuilt by _set_failed; these placeholders stay when every rotor is known lost)
        self._rt = np.zeros((0, 5))
        self._ug = np.zeros((n, 3 + n))
        self._hidx = np.full((1, 1), -1, dtype=np.int64)
        self._n_h, self._singles = 1, False
        self._sums = np.zeros((2, 8 * n_on + 8))
        self._wts = np.ones((4, n_on))
        self._out = np.zeros((3, n_on))
        self._set_failed(frozenset(known_failed))

    @property
    def failed(self) -> frozenset[int]:
        return self._failed

    @property
    def hypotheses(self) -> list[frozenset[int]]:
        return list(self._hyps)

    @property
    def _armed_s(self) -> float:
        """Time since the test (re)started, s (the rearm time counts from here)."""
        return float(self._st[_gk.S_ARMED])

    @property
    def _end(self) -> int:
        """The running sums' column after the newest onset (compacted to the front when the buffer is full)."""
        return int(self._st[_gk.S_END])

    def reset_motor_model(self, motor_speed_rad_s: NDArray[np.float64]) -> None:
        """Initialise the motor-lag prediction (e.g. to the measured speeds at arming), signed rad/s."""
        w = np.asarray(motor_speed_rad_s, dtype=float)
        n, st = self._n, self._st
        st[_gk.omega_pred_at(n):_gk.omega_pred_at(n) + n] = w
        st[_gk.omega_lag_at(n):_gk.omega_lag_at(n) + n] = w

    def _set_failed(self, failed: frozenset[int]) -> None:
        self._failed = failed
        veh = self.vehicle
        self._reset_test()
        self._hyps: list[frozenset[int]] = []
        self._members: list[tuple[int, ...]] = []
        if len(failed) >= veh.n_rotors - 1:
            self._model = Multicopter.from_params(veh, failed) if len(failed) < veh.n_rotors else None
        else:
            self._model = Multicopter.from_params(veh, failed)
            working = self._model.active
            arm = {j: self._model.moment_arm[k] for k, j in enumerate(working)}
            single = min(float(np.linalg.norm(a[:2])) for a in arm.values())
            hyps = [frozenset({j}) for j in working]
            for a, b in itertools.combinations(working, 2) if self.params.opposing_pairs else ():
                if np.linalg.norm((arm[a] + arm[b])[:2]) < 0.25 * single:
                    hyps.append(frozenset({a, b}))
            self._hyps = hyps
            self._members = [tuple(sorted(h)) for h in hyps]
            self.threshold = glr_threshold(self.params.false_alarms, self.params.design_duration_s,
                                           self.params.design_rate_hz, self._window, max(len(hyps), 1))
        self._k[_gk.K_THRESH] = self.threshold
        model = self._model
        if model is None:
            return
        # the model for the kernels: per working rotor (index, κ_f, (r × z_B) and the reaction torque's sign row)
        act = model.active
        self._rt = np.array([(j, float(model.kappa_f[k]), *map(float, model.moment_arm[k])) for k, j in enumerate(act)],
                            dtype=float).reshape(len(act), 5)
        k = self._k
        k[_gk.K_KTAU] = float(model.kappa_tau)
        k[_gk.K_IPZZ] = float(model.rotor_inertia_zz)
        k[_gk.K_DRAG:_gk.K_DRAG + 9] = np.asarray(model.drag, dtype=float).ravel()
        k[_gk.K_INERTIA:_gk.K_INERTIA + 9] = np.asarray(model.inertia, dtype=float).ravel()
        k[_gk.K_INERTIA_INV:_gk.K_INERTIA_INV + 9] = np.asarray(model.inertia_inv, dtype=float).ravel()
        # losing rotor j at the predicted force f_j: angular-acceleration ramp slope f_j u_j with
        # u_j = I⁻¹ (−(r_j × z_B) + z_B κ_τ/κ_fj) (the moment and reaction torque it no longer makes) and
        # specific-force step −f_j / m. Weighted: s_kᵀ W e_k = Σ_j f_j (u_j ⊙ w_g)·e, s_kᵀ W s_k from G = Uᵀ W_g U.
        n = veh.n_rotors
        u = np.zeros((n, 3))
        for kk, j in enumerate(act):
            v = -model.moment_arm[kk].copy()
            v[2] += model.kappa_tau / model.kappa_f[kk]
            u[j] = model.inertia_inv @ v
        uw = u * self._w_gyro
        self._ug = np.hstack((uw, uw @ u.T))  # (n, 3 + n): u_j ⊙ w_g, then the Gram row G_j
        n_h = self._n_h = max(len(self._hyps), 1)
        self._singles = bool(self._members) and all(len(mem) == 1 for mem in self._members)
        width = max((len(mem) for mem in self._members), default=1)
        self._hidx = np.full((n_h, width), -1, dtype=np.int64)
        for h, mem in enumerate(self._members):
            self._hidx[h, :len(mem)] = mem
        # running onset sums, one column per onset (oldest first; the newest sample's onset at end − 1): rows
        # 0..H−1 Δt·R_j, R_j = Σ_{k≥j} (k − j + 1) p_k, rows H..2H−1 Q_j = Σ_{k≥j} q_k; S_j = Δt R_j + Q_j
        w = self._window
        self._sums = np.zeros((2 * n_h, 8 * w + 8))
        self._st[_gk.S_SUMS_DT] = 1e-3  # the Δt the ramp rows are scaled with
        self._st[_gk.S_END] = 0.0
        # per-onset weights: the new sample's increments (age·p for the ramp rows, q for the step rows) and the
        # energy's (Σ k² for the ramp, the count for the step)
        self._wts = np.vstack((np.repeat(self._ages[None, :], n_h, axis=0), np.ones((n_h, w)), self._msum[None, :],
                               self._ages[None, :]))
        self._out = np.zeros((3 * n_h, w))  # 2Λ, S, E of the last sample

    def _reset_test(self) -> None:
        self._st[_gk.S_VALID] = 0.0
        self._st[_gk.S_ARMED] = 0.0
        self._hold_s = 0.0
        self._cur_count = [0] * self._n
        self._cur_hits = []

    def note_esc_current(self, speed_rad_s: Sequence[float], current_A: Sequence[float] | None,
                         airborne: bool = True) -> None:
        """A new ESC sample's measured speed magnitudes (rad/s) and currents (A), motor order: the current test
        (:meth:`EscCurrentCheck.test`); call it before that IMU sample's :meth:`advance`. Ignored without currents
        (None, a non-finite value, all zero), with ``use_current`` or the ESC (``use_esc``) off, or on the
        ground (the counts restart)."""
        p = self.current
        count = self._cur_count
        if not (p.use_current and self.esc.use_esc) or current_A is None:
            return
        n = self._n
        low = self._cur_check.test(speed_rad_s, current_A, [i for i in range(n) if i not in self._failed], p) \
            if airborne else None
        if low is None:
            for i in range(n):
                count[i] = 0
            return
        hits = []
        for i in range(n):
            if low[i] == 1:
                count[i] += 1
                if count[i] >= p.persistence:
                    hits.append(i)
            else:
                count[i] = 0
        self._cur_hits = hits

    def step(self, gyro_rad_s: NDArray[np.float64], accel_m_s2: NDArray[np.float64],
             motor_cmd_rad_s: NDArray[np.float64], dt_s: float, esc_speed_rad_s: NDArray[np.float64] | None = None,
             airborne: bool = True, esc_current_A: NDArray[np.float64] | None = None) -> PropellerLossOutput:
        """Advance one IMU sample (arguments as :meth:`PropellerLossDetector.step`; ``esc_current_A`` the new ESC
        sample's currents, A, with its speeds: :meth:`note_esc_current`)."""
        g = np.asarray(gyro_rad_s, dtype=float).tolist()
        a = np.asarray(accel_m_s2, dtype=float).tolist()
        esc = None if esc_speed_rad_s is None else np.asarray(esc_speed_rad_s, dtype=float).tolist()
        if esc is not None and esc_current_A is not None:
            self.note_esc_current(esc, np.asarray(esc_current_A, dtype=float).tolist(), bool(airborne))
        detected, source, best, lam_max, resid = self.advance(
            g[0], g[1], g[2], a[2], np.asarray(motor_cmd_rad_s, dtype=float).tolist(), float(dt_s), esc,
            bool(airborne), (a[0], a[1]))
        return PropellerLossOutput(failed=self._failed, detected_now=detected, source=source, best_candidate=best,
                                   match_ratio=_match_ratio(self.threshold, lam_max),
                                   signature_N_m=np.array(resid), statistic=lam_max)

    def advance(self, gx: float, gy: float, gz: float, az: float, cmd: Sequence[float], dt_s: float,
                esc: Sequence[float] | None = None, airborne: bool = True, a_xy: tuple[float, float] = (0.0, 0.0)
                ) -> tuple[frozenset[int], str, frozenset[int], float, tuple[float, float, float, float]]:
        """:meth:`step` on plain floats, without its output record (the runtime's call, every IMU sample): the
        gyro (rad/s, FLU), the z specific force (m/s²), ``cmd`` the R commanded signed speeds (rad/s), ``dt_s``,
        ``esc`` the R measured |Ω| or None; ``a_xy`` the accelerometer's x, y (only checked for finiteness).
        Returns (detected now, source, best hypothesis, largest statistic Λ, the residual: roll, pitch, yaw rate
        rad/s and z specific force m/s²)."""
        detected = best = _NONE
        source = ""
        self.last_test = None
        n = self._n
        if len(cmd) != n or (esc is not None and len(esc) < n):
            raise ValueError(f"GLR detector: cmd needs {n} values and esc at least {n} (got {len(cmd)}"
                             + ("" if esc is None else f" and {len(esc)}") + ")")
        chk = gx + gy + gz + az + a_xy[0] + a_xy[1] + sum(cmd)  # inf or NaN anywhere: not finite
        if not (chk - chk == 0.0 and dt_s > 0.0 and dt_s - dt_s == 0.0):
            return detected, source, best, 0.0, _ZERO4
        dt = dt_s if dt_s <= _gk.MAX_DT_S else _gk.MAX_DT_S
        count, bad_now = self._esc_count, self._esc_bad_now

        # ESC residual (stopped motors), on the previous step's lag prediction
        if self._esc_flagged:
            self._clear_esc_flags()
        if esc is not None and airborne and self.esc.use_esc:
            self._esc_seen = True
            ep = self.esc
            thr, rel, persist = ep.esc_abs_threshold_rad_s, ep.esc_rel_threshold, ep.esc_persistence
            lag = self._st[_gk.omega_lag_at(n):_gk.omega_lag_at(n) + n].tolist()
            hit = []
            for i in range(n):
                pred = abs(lag[i])
                if abs(abs(esc[i]) - pred) > thr + rel * pred:
                    bad_now[i] = self._esc_flagged = True
                    count[i] += 1
                    if count[i] >= persist and i not in self._failed:
                        hit.append(i)
                else:
                    count[i] = 0
            if hit:
                detected, source = frozenset(hit), "esc"
        cur_hits = self._cur_hits
        if cur_hits:  # the ESC current alone (persistence consecutive low samples)
            self._cur_hits = []
            new = [i for i in cur_hits if i not in self._failed]
            if new and not detected and airborne:
                detected, source = frozenset(new), "esc_current"

        # the kernel: residual (measured minus the anchored prediction), the test, the next sample's prediction
        st = self._st
        i = self._cmd_at
        for c in cmd:  # element by element: a slice assignment from a list converts it to an array first
            st[i] = c
            i += 1
        model = self._model
        tested, h, lam_max, gain, cand, e0, e1, e2, ea = self._advance(
            st, self._k, self._rt, self._ug, self._hidx, self._sums, self._wts, self._out, gx, gy, gz, az, dt,
            airborne is True or bool(airborne), model is not None, bool(self._hyps) and not detected, self._singles,
            n, self._n_h, self._window)
        resid = (e0, e1, e2, ea)
        if tested:
            self.last_test = (h, lam_max, gain)
            best = self._hyps[h]
            if cand or lam_max >= self.threshold:  # nothing was detected before a test
                detected, source = self._decide(best, lam_max, gain, cand, dt)
        if detected:
            self._fail(detected)
        return detected, source, best, lam_max, resid

    def _clear_esc_flags(self) -> None:
        """The previous sample's ESC residual flags are cleared before a sample runs (`advance`, `advance_block`)."""
        bad_now = self._esc_bad_now
        for i in range(self._n):
            bad_now[i] = False
        self._esc_flagged = False

    def _decide(self, best: frozenset[int], lam_max: float, gain: float, cand: bool, dt: float
                ) -> tuple[frozenset[int], str]:
        """The decision on a sample whose test ran (best hypothesis ``best``; ``cand``: Λ ≥ h with the gain in
        [min_gain, max_gain] and the rearm time passed): (detected, source), or (empty, "")."""
        n = self._n
        if cand:
            count, bad_now, cur = self._esc_count, self._esc_bad_now, self._cur_count
            flag = [bad_now[i] or count[i] > 0 or cur[i] > 0 for i in range(n)]
            other = any(flag[i] for i in range(n) if i not in best)
            mine = any(flag[i] for i in best)
            if self._esc_seen and other and not mine and self._hold_s < self.params.esc_hold_s:
                self._hold_s += dt  # the ESC disagrees: hold the decision one more window
            else:
                return best, "imu"
        elif lam_max >= self.threshold and self.current.confirm_min_gain <= gain < self.params.min_gain \
                and self._st[_gk.S_ARMED] >= self.params.rearm_s and all(self._cur_count[i] > 0 for i in best):
            return best, "imu+current"  # the lower gain band, confirmed by the ESC current
        return _NONE, ""

    def _fail(self, detected: frozenset[int]) -> None:
        """Add ``detected`` to the lost set: the model and the test restart on the remaining propellers."""
        self._set_failed(self._failed | detected)
        st = self._st
        st[_gk.S_WD0] = st[_gk.S_WD1] = st[_gk.S_WD2] = 0.0
        st[_gk.S_HAS_W] = 0.0  # re-anchor on the next sample (the model changed)

    def advance_block(self, rows: NDArray[np.float64], esc: Sequence[Sequence[float] | None] | None = None,
                      current: Sequence[Sequence[float] | None] | None = None
                      ) -> list[tuple[int, frozenset[int], str, float, frozenset[int]]]:
        """:meth:`advance` for a block of IMU samples in time order, exactly as sample by sample, each with its
        :meth:`note_esc_current` first when it has an ESC sample and currents (the runtime's call, once per
        block).

        ``rows`` (m, ``_glr_kernels.row_size(R)``): one sample per row, the columns ``_glr_kernels.B_*`` (the
        gyro, rad/s; the accelerometer, m/s², both FLU; Δt, s; airborne 1.0 or 0.0; the R commanded signed
        speeds, rad/s); ``esc[i]``: sample i's measured |Ω| (R values) or None; ``current[i]``: its currents (A)
        for the current check, or None. Returns one (row, detected now, source, match ratio h/Λ or inf, the
        lost set after it) per row that detected something.

        Why: per sample, :meth:`advance` is a few µs of Python around a compiled kernel call. Here the rows
        without an ESC sample run in one compiled call (`_glr_kernels.advance_run`) until one needs a decision of
        the test (a candidate, the current-confirmed band), which is taken in Python as in :meth:`advance`; a row
        with an ESC sample, with a current hit pending, or with an input the kernel does not take as plain (not
        finite or ≥ 1e300 in magnitude, Δt ≤ 0) goes through :meth:`advance` itself."""
        m = len(rows)
        n = self._n
        if rows.ndim != 2 or rows.shape[1] != _gk.row_size(n) or (esc is not None and len(esc) != m) \
                or (current is not None and len(current) != m):
            raise ValueError(f"GLR detector: advance_block needs rows of shape (m, {_gk.row_size(n)}) and m ESC and "
                             f"current entries (got {rows.shape}"
                             + ("" if esc is None else f", {len(esc)}") + ("" if current is None else f", {len(current)}")
                             + ")")
        out = []
        run = self._run
        i = 0
        while i < m:
            e = None if esc is None else esc[i]
            if e is None and not self._cur_hits:
                j = i + 1
                while j < m and (esc is None or esc[j] is None):
                    j += 1
                done, tested, h, lam, gain, cand, decide = run(
                    self._st, self._k, self._rt, self._ug, self._hidx, self._sums, self._wts, self._out, rows, i, j,
                    self._model is not None, bool(self._hyps), self._singles, n, self._n_h, self._window,
                    self.threshold, self.current.confirm_min_gain)
                if done > i:
                    if self._esc_flagged:  # what advance does first on a sample it runs
                        self._clear_esc_flags()
                    self.last_test = (h, lam, gain) if tested else None
                    if decide:
                        dt = float(rows[done - 1, _gk.B_DT])
                        dt = dt if dt <= _gk.MAX_DT_S else _gk.MAX_DT_S
                        detected, source = self._decide(self._hyps[h], lam, gain, cand, dt)
                        if detected:
                            self._fail(detected)
                            out.append((done - 1, detected, source, _match_ratio(self.threshold, lam), self._failed))
                    i = done
                    continue
            _advance_row(self, rows, i, e, None if current is None else current[i], out)
            i += 1
        return out

    def statistics(self, resid: NDArray[np.float64], dt: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Push one residual (roll, pitch, yaw rate rad/s; z specific force m/s²) and return Λ, S and E per
        hypothesis (rows, ``hypotheses``) and onset (columns, oldest first; the last is the newest sample)."""
        n_h = self._n_h
        nv = _gk.K.window_only(self._st, self._k, self._ug, self._hidx, self._sums, self._wts, self._out,
                               float(resid[0]), float(resid[1]), float(resid[2]), float(resid[3]), float(dt),
                               self._singles, self._n, n_h, self._window)
        out = self._out
        return (0.5 * np.maximum(out[:n_h, :nv], 0.0), out[n_h:2 * n_h, :nv].copy(),
                out[2 * n_h:3 * n_h, :nv].copy())


def advance_rows(det: Any, rows: NDArray[np.float64], esc: Sequence[Sequence[float] | None] | None = None,
                 current: Sequence[Sequence[float] | None] | None = None
                 ) -> list[tuple[int, frozenset[int], str, float, frozenset[int]]]:
    """`GlrPropellerLossDetector.advance_block` sample by sample, for any detector with its ``advance`` and
    ``note_esc_current`` (the C port's has no block entry): the same arguments, the same result."""
    out: list[tuple[int, frozenset[int], str, float, frozenset[int]]] = []
    for i in range(len(rows)):
        _advance_row(det, rows, i, None if esc is None else esc[i], None if current is None else current[i], out)
    return out


def _advance_row(det: Any, rows: NDArray[np.float64], i: int, esc: Sequence[float] | None,
                 current: Sequence[float] | None, out: list[tuple[int, frozenset[int], str, float, frozenset[int]]]
                 ) -> None:
    """Row i of a block (`GlrPropellerLossDetector.advance_block`) through the per-sample calls: the current
    check first when the row has an ESC sample and currents, then ``advance``; a detection appended to out."""
    r = rows[i].tolist()
    air = r[_gk.B_AIR] != 0.0
    if esc is not None and current is not None:
        det.note_esc_current(esc, current, air)
    detected, source, _, lam, _ = det.advance(r[_gk.B_GX], r[_gk.B_GY], r[_gk.B_GZ], r[_gk.B_AZ], r[_gk.B_CMD:],
                                              r[_gk.B_DT], esc, air, (r[_gk.B_AX], r[_gk.B_AY]))
    if detected:
        out.append((i, detected, source, _match_ratio(det.threshold, lam), det.failed))
