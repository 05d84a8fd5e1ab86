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
magnitudes. Feed the cumulative ``failed`` set to the supervisor.

References
----------
[P3] §2.1, docs/failsafe.md, [P3] §5.3; [P3] (3.3)–(3.5).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import GlrDetectorParams, MulticopterParams, PropellerLossParams

_NONE: frozenset[int] = frozenset()
_ZERO4 = (0.0, 0.0, 0.0, 0.0)

__all__ = ["GlrPropellerLossDetector", "PropellerLossDetector", "PropellerLossOutput", "glr_threshold",
           "glr_tail_probability"]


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


# ============================================================================ sequential (GLR) detector
def glr_tail_probability(h: float) -> float:
    """P(Λ > h) under H0 for one onset and hypothesis: Λ = ½ Z² counted only when the fitted amplitude is
    positive (Z > 0; a loss removes thrust), Z standard normal: ``½ erfc(√h)`` ≈ e^(−h)/(2√(πh))."""
    return 0.5 * math.erfc(math.sqrt(max(h, 0.0)))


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

    The same call contract as :class:`PropellerLossDetector` (``step``, ``failed``, ``reset_motor_model``).
    """

    def __init__(self, vehicle: MulticopterParams, params: GlrDetectorParams | None = None,
                 esc: PropellerLossParams | None = None, known_failed: frozenset[int] = frozenset()) -> None:
        self.vehicle = vehicle
        self.params = params or GlrDetectorParams()
        self.esc = esc or PropellerLossParams()
        p = self.params
        n_on = max(1, round(p.window_s * p.design_rate_hz))
        self._window = n_on
        self._w_gyro = 1.0 / np.square(np.asarray(p.gyro_sigma_rad_s, dtype=float))
        self._wg = tuple(float(x) for x in self._w_gyro)
        self._w_acc = 1.0 / float(p.accel_sigma_m_s2[2]) ** 2
        self._wn = tuple(float(x) for x in 2.0 * math.pi * np.array([p.anchor_hz, p.anchor_hz, p.anchor_slow_hz]))
        self._wn_slow = 2.0 * math.pi * p.anchor_slow_hz
        ages = np.arange(n_on, 0, -1, dtype=float)  # onset ages in samples, oldest onset first, the newest 1
        msum = ages * (ages + 1.0) * (2.0 * ages + 1.0) / 6.0  # Σ_{k=1..m} k²: the ramp's energy over m samples
        self._ages, self._msum = ages, msum
        self._tau_cmd_s = max(p.command_tau_s, vehicle.tau_motor_s)
        self._tau_motor_s = vehicle.tau_motor_s
        self._mass = float(vehicle.mass_kg)
        n = vehicle.n_rotors
        self._n = n
        self._omega_pred = [0.0] * n
        self._omega_lag = [0.0] * n  # the motor-lag prediction the ESC residual compares
        self._esc_count = [0] * n
        self._esc_bad_now = [False] * n
        self._esc_flagged = False  # some _esc_bad_now is set
        self._esc_seen = False
        self._w_hat: list[float] | None = None
        self._b_w = [0.0, 0.0, 0.0]
        self._b_a = 0.0
        self._wdot_pred = (0.0, 0.0, 0.0)
        self._force_pred = 0.0
        self._f_hat = [0.0] * n
        self._armed_s = 0.0
        self._hold_s = 0.0
        self._valid = 0
        self.threshold = 0.0
        self._set_failed(frozenset(known_failed))

    @property
    def failed(self) -> frozenset[int]:
        return self._failed

    @property
    def hypotheses(self) -> list[frozenset[int]]:
        return list(self._hyps)

    def reset_motor_model(self, motor_speed_rad_s: NDArray[np.float64]) -> None:
        """Initialise the motor-lag prediction (e.g. to the measured speeds at arming), signed rad/s."""
        self._omega_pred = [float(x) for x in np.asarray(motor_speed_rad_s, dtype=float)]
        self._omega_lag = list(self._omega_pred)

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
        model = self._model
        if model is None:
            return
        # the model as plain floats (the per-sample path is scalar Python: 3- and 4-element numpy calls cost more
        # than their arithmetic)
        act = model.active
        self._act = act
        self._kf = tuple(float(x) for x in model.kappa_f)
        self._arm = tuple(tuple(float(v) for v in row) for row in model.moment_arm)
        self._inertia = tuple(tuple(float(v) for v in row) for row in model.inertia)
        self._inertia_inv = tuple(tuple(float(v) for v in row) for row in model.inertia_inv)
        self._drag = tuple(tuple(float(v) for v in row) for row in model.drag)
        self._kappa_tau = float(model.kappa_tau)
        self._i_pzz = float(model.rotor_inertia_zz)
        # losing rotor j at the predicted force f_j: angular-acceleration ramp slope f_j u_j with
        # u_j = I⁻¹ (−(r_j × z_B) + z_B κ_τ/κ_fj) (the moment and reaction torque it no longer makes) and
        # specific-force step −f_j / m. Weighted: s_kᵀ W e_k = Σ_j f_j (u_j ⊙ w_g)·e, s_kᵀ W s_k from G = Uᵀ W_g U.
        n = veh.n_rotors
        u = np.zeros((n, 3))
        for k, j in enumerate(act):
            v = -model.moment_arm[k].copy()
            v[2] += model.kappa_tau / model.kappa_f[k]
            u[j] = model.inertia_inv @ v
        uw = u * self._w_gyro
        self._uw = tuple(tuple(float(v) for v in row) for row in uw)
        self._gram = tuple(tuple(float(v) for v in row) for row in uw @ u.T)
        n_h = self._n_h = max(len(self._hyps), 1)
        self._rotor_terms = tuple((j, self._kf[k], *self._arm[k]) for k, j in enumerate(act))
        self._singles = bool(self._members) and all(len(mem) == 1 for mem in self._members)
        self._single_terms = tuple((mem[0], self._uw[mem[0]], self._gram[mem[0]][mem[0]]) for mem in self._members) \
            if self._singles else ()
        # running onset sums, one column per onset (oldest first; the newest sample's onset at _end − 1): rows
        # 0..H−1 Δt·R_j, R_j = Σ_{k≥j} (k − j + 1) p_k, rows H..2H−1 Q_j = Σ_{k≥j} q_k; S_j = Δt R_j + Q_j
        self._cap = 8 * self._window + 8
        self._sums = np.zeros((2 * n_h, self._cap))
        self._sums_dt = 1e-3  # the Δt the ramp rows are scaled with
        self._end = 0
        self._incr_w = np.vstack((np.repeat(self._ages[None, :], n_h, axis=0), np.ones((n_h, self._window))))
        self._energy_w = np.vstack((self._msum, self._ages))
        self._tmp = np.empty((2 * n_h, self._window))

    def _reset_test(self) -> None:
        self._valid = 0
        self._armed_s = 0.0
        self._hold_s = 0.0

    def step(self, gyro_rad_s: NDArray[np.float64], accel_m_s2: NDArray[np.float64],
             motor_cmd_rad_s: NDArray[np.float64], dt_s: float, esc_speed_rad_s: NDArray[np.float64] | None = None,
             airborne: bool = True) -> PropellerLossOutput:
        """Advance one IMU sample (arguments as :meth:`PropellerLossDetector.step`)."""
        g = np.asarray(gyro_rad_s, dtype=float).tolist()
        a = np.asarray(accel_m_s2, dtype=float).tolist()
        esc = None if esc_speed_rad_s is None else np.asarray(esc_speed_rad_s, dtype=float).tolist()
        detected, source, best, lam_max, resid = self.advance(
            g[0], g[1], g[2], a[2], np.asarray(motor_cmd_rad_s, dtype=float).tolist(), float(dt_s), esc,
            bool(airborne), (a[0], a[1]))
        return PropellerLossOutput(failed=self._failed, detected_now=detected, source=source, best_candidate=best,
                                   match_ratio=self.threshold / lam_max if lam_max > 0 else float("inf"),
                                   signature_N_m=np.array(resid), statistic=lam_max)

    def advance(self, gx: float, gy: float, gz: float, az: float, cmd: list[float], dt_s: float,
                esc: list[float] | None = None, airborne: bool = True, a_xy: tuple[float, float] = (0.0, 0.0)
                ) -> tuple[frozenset[int], str, frozenset[int], float, tuple[float, float, float, float]]:
        """:meth:`step` on plain floats, without its output record (the runtime's call, every IMU sample): the
        gyro (rad/s, FLU), the z specific force (m/s²), ``cmd`` the R commanded signed speeds (rad/s), ``dt_s``,
        ``esc`` the R measured |Ω| or None; ``a_xy`` the accelerometer's x, y (only checked for finiteness).
        Returns (detected now, source, best hypothesis, largest statistic Λ, the residual: roll, pitch, yaw rate
        rad/s and z specific force m/s²)."""
        detected = best = _NONE
        source = ""
        lam_max = 0.0
        chk = gx + gy + gz + az + a_xy[0] + a_xy[1] + sum(cmd)  # inf or NaN anywhere: not finite
        if not (chk - chk == 0.0 and dt_s > 0.0 and dt_s - dt_s == 0.0):
            return detected, source, best, 0.0, _ZERO4
        dt = dt_s if dt_s <= 0.02 else 0.02
        n = self._n
        count, bad_now = self._esc_count, self._esc_bad_now

        # ESC residual (stopped motors), on the previous step's lag prediction
        if self._esc_flagged:
            for i in range(n):
                bad_now[i] = False
            self._esc_flagged = False
        if esc is not None and airborne and self.esc.use_esc:
            self._esc_seen = True
            ep = self.esc
            thr, rel, lag, persist = ep.esc_abs_threshold_rad_s, ep.esc_rel_threshold, self._omega_lag, \
                ep.esc_persistence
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

        # residuals: measured minus the anchored prediction
        model, wh = self._model, self._w_hat
        if wh is None or not airborne or model is None:
            self._w_hat = [gx, gy, gz]
            self._b_w = [0.0, 0.0, 0.0]
            self._valid = 0
            self._armed_s = 0.0
            if model is not None:
                self._b_a = az - self._force_pred / self._mass if not airborne else 0.0
            resid = _ZERO4
        else:
            bw, wd, wn = self._b_w, self._wdot_pred, self._wn
            m0 = wh[0] + dt * (wd[0] + bw[0])
            m1 = wh[1] + dt * (wd[1] + bw[1])
            m2 = wh[2] + dt * (wd[2] + bw[2])
            e0, e1, e2 = gx - m0, gy - m1, gz - m2
            self._w_hat = [m0 + min(2.0 * wn[0] * dt, 1.0) * e0, m1 + min(2.0 * wn[1] * dt, 1.0) * e1,
                           m2 + min(2.0 * wn[2] * dt, 1.0) * e2]
            self._b_w = [bw[0] + wn[0] * wn[0] * dt * e0, bw[1] + wn[1] * wn[1] * dt * e1,
                         bw[2] + wn[2] * wn[2] * dt * e2]
            ea = az - self._force_pred / self._mass - self._b_a
            self._b_a += min(self._wn_slow * dt, 1.0) * ea
            resid = (e0, e1, e2, ea)
            self._armed_s += dt
            if self._hyps and not detected:
                h, lam_max, gain = self._test(e0, e1, e2, ea, dt)
                best = self._hyps[h]
                p = self.params
                if lam_max >= self.threshold and p.min_gain <= gain <= p.max_gain and self._armed_s >= p.rearm_s:
                    flag = [bad_now[i] or count[i] > 0 for i in range(n)]
                    other = any(flag[i] for i in range(n) if i not in best)
                    mine = any(flag[i] for i in best)
                    if self._esc_seen and other and not mine and self._hold_s < p.esc_hold_s:
                        self._hold_s += dt  # the ESC disagrees: hold the decision one more window
                    else:
                        detected, source = best, "imu"

        # prediction for the next sample: the commands' average (command_tau_s ≥ the motor lag), (3.4), (3.3)
        a_c = min(dt / self._tau_cmd_s, 1.0)
        a_m = min(dt / self._tau_motor_s, 1.0)
        op = self._omega_pred = [o + a_c * (c - o) for o, c in zip(self._omega_pred, cmd, strict=True)]
        self._omega_lag = [o + a_m * (c - o) for o, c in zip(self._omega_lag, cmd, strict=True)]
        if model is not None:
            self._predict(op, gx, gy, gz)
        if detected:
            self._set_failed(self._failed | detected)
            self._wdot_pred = (0.0, 0.0, 0.0)
            self._w_hat = None  # re-anchor on the next sample (the model changed)
        return detected, source, best, lam_max, resid

    def _predict(self, op: list[float], w0: float, w1: float, w2: float) -> None:
        """The predicted propeller forces f̂ (3.4) on the air-relative speeds and the angular acceleration (3.3)
        they give at the body rate w (as `Multicopter.angular_acceleration`, in floats)."""
        f_hat = [0.0] * self._n
        fsum = ssum = ss = mx = my = mz = 0.0
        for j, kf, a0, a1, a2 in self._rotor_terms:
            s = op[j] + w2  # air-relative ([P3] §2.1)
            sa = s * abs(s)
            f = kf * sa
            if f > 0.0:  # else clipped to 0 N: no force, no speed (Multicopter.speed_from_force of 0)
                f_hat[j] = f
                fsum += f
                ssum += s
                ss += sa
                mx += a0 * f
                my += a1 * f
                mz += a2 * f
        mz -= self._kappa_tau * ss  # (3.5)
        wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = self._drag
        mx -= wn * (d00 * w0 + d01 * w1 + d02 * w2)  # (3.8)
        my -= wn * (d10 * w0 + d11 * w1 + d12 * w2)
        mz -= wn * (d20 * w0 + d21 * w1 + d22 * w2)
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._inertia
        h0 = i00 * w0 + i01 * w1 + i02 * w2
        h1 = i10 * w0 + i11 * w1 + i12 * w2
        h2 = i20 * w0 + i21 * w1 + i22 * w2 + self._i_pzz * ssum
        x0 = mx - (w1 * h2 - w2 * h1)  # − ω × (I_B ω + z_B I_Pzz Σ s_i)
        x1 = my - (w2 * h0 - w0 * h2)
        x2 = mz - (w0 * h1 - w1 * h0)
        (v00, v01, v02), (v10, v11, v12), (v20, v21, v22) = self._inertia_inv
        self._wdot_pred = (v00 * x0 + v01 * x1 + v02 * x2, v10 * x0 + v11 * x1 + v12 * x2,
                           v20 * x0 + v21 * x1 + v22 * x2)
        self._force_pred = fsum
        self._f_hat = f_hat

    def _window_stats(self, e0: float, e1: float, e2: float, ea: float, dt: float
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Push one residual; returns 2Λ where S > 0 (S|S|/E: negative where S ≤ 0, never the maximum), S and E
        per hypothesis (rows) and onset (columns, oldest first). A fixed number of numpy calls on (H, window)
        arrays: the onset sums are running sums (a new sample adds age·p and q to every onset's), not recomputed
        over the window."""
        f, wa, m = self._f_hat, self._w_acc, self._mass
        if self._singles:  # one rotor per hypothesis (the default)
            pv: list[float] = []
            qv: list[float] = []
            av: list[float] = []
            cv: list[float] = []
            dt2, wq = dt * dt, wa * ea
            for j, (u0, u1, u2), gjj in self._single_terms:
                x = f[j]
                c = -x / m
                pv.append(x * (u0 * e0 + u1 * e1 + u2 * e2) * dt)  # Δt s_kᵀ W_g e per unit ramp
                qv.append(c * wq)
                av.append(dt2 * (x * x * gjj))
                cv.append(c * c * wa)
            pv += qv
            pv += av
            pv += cv
            coef = np.array(pv)
            c2min = min(cv)
        else:
            uw, g = self._uw, self._gram
            pv, qv, av, cv = [], [], [], []
            for mem in self._members:
                pk = a2 = fsum = 0.0
                for a in mem:
                    u = uw[a]
                    pk += f[a] * (u[0] * e0 + u[1] * e1 + u[2] * e2)  # s_kᵀ W_g e per unit ramp
                    fsum += f[a]
                    for b in mem:
                        a2 += f[a] * f[b] * g[a][b]
                c = -fsum / m
                pv.append(pk * dt)
                qv.append(c * wa * ea)
                av.append(dt * dt * a2)
                cv.append(c * c * wa)
            coef = np.array(pv + qv + av + cv)
            c2min = min(cv)
        n_h = self._n_h
        w = self._window
        n = self._valid + 1 if self._valid < w else w
        end = self._end
        sums = self._sums
        if end >= self._cap:  # compact: the window's onsets to the front, the rest zero (new onsets start at 0)
            keep = n - 1
            sums[:, :keep] = sums[:, end - keep:end]
            sums[:, keep:] = 0.0
            end = keep
        win = sums[:, end - n + 1:end + 1]
        if dt != self._sums_dt:  # the ramp rows hold Δt·R with this sample's Δt (S = Δt R + Q for every onset)
            if n > 1:
                win[:n_h, :-1] *= dt / self._sums_dt
            self._sums_dt = dt
        ecoef = coef[2 * n_h:].reshape(2, n_h).T
        if n == w:  # the full window (in flight, but the first window_s after a (re)start)
            tmp = self._tmp
            np.multiply(coef[:2 * n_h, None], self._incr_w, out=tmp)
            win += tmp
            energy = np.dot(ecoef, self._energy_w)
        else:
            win += coef[:2 * n_h, None] * self._incr_w[:, w - n:]
            energy = np.dot(ecoef, self._energy_w[:, w - n:])
        self._end = end + 1
        self._valid = n
        s = win[:n_h] + win[n_h:]
        if not c2min > 1e-200:  # else E ≥ c² w_a > 1e-200 at every onset
            np.maximum(energy, 1e-300, out=energy)
        lam2 = np.abs(s)
        lam2 *= s
        lam2 /= energy
        return lam2, s, energy

    def _test(self, e0: float, e1: float, e2: float, ea: float, dt: float) -> tuple[int, float, float]:
        """(the best hypothesis' index, its largest Λ over the onsets, the fitted gain S/E there)."""
        lam2, s, energy = self._window_stats(e0, e1, e2, ea, dt)
        k = int(lam2.argmax())
        h, j = divmod(k, lam2.shape[1])
        top = float(lam2[h, j])
        if not top > 0.0:  # no onset with S > 0: Λ = 0 everywhere, report the first (as an argmax over zeros)
            return 0, 0.0, float(s[0, 0] / energy[0, 0])
        return h, 0.5 * top, float(s[h, j] / energy[h, j])

    def statistics(self, resid: NDArray[np.float64], dt: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Push one residual (roll, pitch, yaw rate rad/s; z specific force m/s²) and return Λ, S and E per
        hypothesis (rows, ``hypotheses``) and onset (columns, oldest first; the last is the newest sample)."""
        lam2, s, energy = self._window_stats(float(resid[0]), float(resid[1]), float(resid[2]), float(resid[3]),
                                             float(dt))
        return 0.5 * np.maximum(lam2, 0.0), s.copy(), energy
