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
from companion.failsafe.params import MulticopterParams, PropellerLossParams

__all__ = ["PropellerLossDetector", "PropellerLossOutput"]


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
    signature_N_m : ndarray, shape (4,) — the filtered residual S.
    """

    failed: frozenset[int]
    detected_now: frozenset[int]
    source: str
    best_candidate: frozenset[int]
    match_ratio: float
    signature_N_m: NDArray[np.float64]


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
