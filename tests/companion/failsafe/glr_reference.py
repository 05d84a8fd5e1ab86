"""Test oracle: the per-sample GLR propeller-loss detector as it was before the running-sum rewrite (numpy on
every sample: the onset sums recomputed by reverse cumulative sums over the whole window, the signatures and
(3.3) by small matrix products). ``test_propeller_loss_blocks.py`` checks that
`companion.failsafe.propeller_loss.GlrPropellerLossDetector` takes the same decisions at the same samples with
the same statistic (to rounding) on the truth plant and on recorded closed-loop inputs. Not used at run time."""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import GlrDetectorParams, MulticopterParams, PropellerLossParams
from companion.failsafe.propeller_loss import PropellerLossOutput, glr_threshold

__all__ = ["ReferenceGlrDetector"]


class ReferenceGlrDetector:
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
        self._w_acc = 1.0 / float(p.accel_sigma_m_s2[2]) ** 2
        self._omega_pred = np.zeros(vehicle.n_rotors)
        self._omega_lag = np.zeros(vehicle.n_rotors)  # the motor-lag prediction the ESC residual compares
        self._esc_count = np.zeros(vehicle.n_rotors, dtype=int)
        self._esc_bad_now = np.zeros(vehicle.n_rotors, dtype=bool)
        self._esc_seen = False
        self._w_hat: NDArray[np.float64] | None = None
        self._b_w = np.zeros(3)
        self._b_a = 0.0
        self._wdot_pred = np.zeros(3)
        self._force_pred = 0.0
        self._f_hat = np.zeros(vehicle.n_rotors)
        self._armed_s = 0.0
        self._hold_s = 0.0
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
        self._omega_pred = np.asarray(motor_speed_rad_s, dtype=float).copy()
        self._omega_lag = self._omega_pred.copy()

    def _set_failed(self, failed: frozenset[int]) -> None:
        self._failed = failed
        veh = self.vehicle
        self._reset_test()
        if len(failed) >= veh.n_rotors - 1:
            self._hyps: list[frozenset[int]] = []
            self._model = Multicopter.from_params(veh, failed) if len(failed) < veh.n_rotors else None
            return
        self._model = Multicopter.from_params(veh, failed)
        working = self._model.active
        arm = {j: self._model.moment_arm[k] for k, j in enumerate(working)}
        single = min(float(np.linalg.norm(a[:2])) for a in arm.values())
        hyps = [frozenset({j}) for j in working]
        for a, b in itertools.combinations(working, 2) if self.params.opposing_pairs else ():
            if np.linalg.norm((arm[a] + arm[b])[:2]) < 0.25 * single:
                hyps.append(frozenset({a, b}))
        self._hyps = hyps
        self._inc = np.array([[1.0 if i in h else 0.0 for i in range(veh.n_rotors)] for h in hyps])
        self.threshold = glr_threshold(self.params.false_alarms, self.params.design_duration_s,
                                       self.params.design_rate_hz, self._window, max(len(hyps), 1))

    def _reset_test(self) -> None:
        n_h = max(len(getattr(self, "_hyps", [])), 6)
        self._p = np.zeros((n_h, self._window))
        self._q = np.zeros((n_h, self._window))
        self._valid = 0
        self._armed_s = 0.0
        self._hold_s = 0.0

    def step(self, gyro_rad_s: NDArray[np.float64], accel_m_s2: NDArray[np.float64],
             motor_cmd_rad_s: NDArray[np.float64], dt_s: float, esc_speed_rad_s: NDArray[np.float64] | None = None,
             airborne: bool = True) -> PropellerLossOutput:
        """Advance one IMU sample (arguments as :meth:`PropellerLossDetector.step`)."""
        p, veh, model = self.params, self.vehicle, self._model
        gyro = np.asarray(gyro_rad_s, dtype=float)
        cmd = np.asarray(motor_cmd_rad_s, dtype=float)
        detected: frozenset[int] = frozenset()
        source = ""
        best: frozenset[int] = frozenset()
        lam_max = 0.0
        resid = np.zeros(4)
        if not (math.isfinite(dt_s) and dt_s > 0) or not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(cmd))
                                                          and np.all(np.isfinite(accel_m_s2))):
            return PropellerLossOutput(self._failed, detected, source, best, float("inf"), resid, 0.0)
        dt = min(dt_s, 0.02)

        # ESC residual (stopped motors), on the previous step's lag prediction
        self._esc_bad_now[:] = False
        if self.esc.use_esc and airborne and esc_speed_rad_s is not None:
            self._esc_seen = True
            meas = np.abs(np.asarray(esc_speed_rad_s, dtype=float))
            pred = np.abs(self._omega_lag)
            bad = np.abs(meas - pred) > self.esc.esc_abs_threshold_rad_s + self.esc.esc_rel_threshold * pred
            self._esc_bad_now = bad
            self._esc_count = np.where(bad, self._esc_count + 1, 0)
            hits = frozenset(int(i) for i in np.flatnonzero(self._esc_count >= self.esc.esc_persistence)) \
                - self._failed
            if hits:
                detected, source = hits, "esc"

        # residuals: measured minus the anchored prediction
        if self._w_hat is None or not airborne or model is None:
            self._w_hat = gyro.copy()
            self._b_w[:] = 0.0
            self._valid = 0
            self._armed_s = 0.0
            if model is not None:
                self._b_a = float(accel_m_s2[2]) - self._force_pred / veh.mass_kg if not airborne else 0.0
        else:
            wn = 2.0 * math.pi * np.array([p.anchor_hz, p.anchor_hz, p.anchor_slow_hz])
            w_minus = self._w_hat + dt * (self._wdot_pred + self._b_w)
            e = gyro - w_minus
            self._w_hat = w_minus + np.minimum(2.0 * wn * dt, 1.0) * e
            self._b_w += wn * wn * dt * e
            ea = float(accel_m_s2[2]) - self._force_pred / veh.mass_kg - self._b_a
            self._b_a += min(2.0 * math.pi * p.anchor_slow_hz * dt, 1.0) * ea
            resid = np.array([e[0], e[1], e[2], ea])
            self._armed_s += dt
            if self._hyps and not detected:
                best, lam_max, gain = self._test(resid, dt)
                if best and lam_max >= self.threshold and p.min_gain <= gain <= p.max_gain \
                        and self._armed_s >= p.rearm_s:
                    other = bool(np.any(np.delete(self._esc_bad_now | (self._esc_count > 0), sorted(best))))
                    mine = bool(np.any((self._esc_bad_now | (self._esc_count > 0))[sorted(best)]))
                    if self._esc_seen and other and not mine and self._hold_s < p.esc_hold_s:
                        self._hold_s += dt  # the ESC disagrees: hold the decision one more window
                    else:
                        detected, source = best, "imu"

        # prediction for the next sample: the commands' average (command_tau_s ≥ the motor lag), (3.4), (3.3)
        alpha = min(dt / max(p.command_tau_s, veh.tau_motor_s), 1.0)
        self._omega_pred = self._omega_pred + alpha * (cmd - self._omega_pred)
        self._omega_lag = self._omega_lag + min(dt / veh.tau_motor_s, 1.0) * (cmd - self._omega_lag)
        if model is not None:
            active = list(model.active)
            f = np.maximum(model.force_from_speed(self._omega_pred[active] + gyro[2]), 0.0)
            self._wdot_pred = model.angular_acceleration(f, gyro)
            self._force_pred = float(np.sum(f))
            self._f_hat[:] = 0.0
            self._f_hat[active] = f
        if detected:
            self._set_failed(self._failed | detected)
            self._wdot_pred = np.zeros(3)
            self._w_hat = None  # re-anchor on the next sample (the model changed)
        return PropellerLossOutput(failed=self._failed, detected_now=detected, source=source, best_candidate=best,
                                   match_ratio=self.threshold / lam_max if lam_max > 0 else float("inf"),
                                   signature_N_m=resid, statistic=lam_max)

    def _signatures(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per hypothesis: the ramp slope α (rad/s², shape (H, 3)) and the specific-force step c (m/s², (H,))."""
        model = self._model
        assert model is not None
        active = list(model.active)
        f = self._f_hat[active]
        m_single = np.zeros((self.vehicle.n_rotors, 3))
        m_single[active] = -(model.moment_arm * f[:, None])
        m_single[active, 2] += (model.kappa_tau / model.kappa_f) * f  # minus the lost reaction torque τ_j
        moments = self._inc @ m_single
        alpha = moments @ model.inertia_inv.T
        c = -(self._inc @ self._f_hat) / self.vehicle.mass_kg
        return alpha, c

    def _test(self, resid: NDArray[np.float64], dt: float) -> tuple[frozenset[int], float, float]:
        lam, s, energy = self.statistics(resid, dt)
        h, j = np.unravel_index(int(np.argmax(lam)), lam.shape)
        return self._hyps[h], float(lam[h, j]), float(s[h, j] / energy[h, j])

    def statistics(self, resid: NDArray[np.float64], dt: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Push one residual (roll, pitch, yaw rate rad/s; z specific force m/s²) and return Λ, S and E per
        hypothesis (rows, ``hypotheses``) and onset (columns, oldest first; the last is the newest sample)."""
        alpha, c = self._signatures()
        n_h = len(self._hyps)
        pk = (alpha * self._w_gyro) @ resid[:3]  # (H,)  s-direction correlation per unit ramp
        qk = c * self._w_acc * resid[3]
        self._p[:n_h, :-1] = self._p[:n_h, 1:]
        self._q[:n_h, :-1] = self._q[:n_h, 1:]
        self._p[:n_h, -1] = pk
        self._q[:n_h, -1] = qk
        self._valid = min(self._valid + 1, self._window)
        n = self._valid
        pw, qw = self._p[:n_h, -n:], self._q[:n_h, -n:]
        idx = np.arange(n, dtype=float)
        a_rev = np.cumsum(pw[:, ::-1], axis=1)[:, ::-1]           # Σ_{k≥j} p_k
        b_rev = np.cumsum((pw * idx)[:, ::-1], axis=1)[:, ::-1]   # Σ_{k≥j} k p_k
        q_rev = np.cumsum(qw[:, ::-1], axis=1)[:, ::-1]
        s = dt * (b_rev - (idx - 1.0) * a_rev) + q_rev            # onset j: ramp weight (k − j + 1) Δt
        m = n - idx                                               # samples since onset j
        a2 = np.einsum("hi,hi,i->h", alpha, alpha, self._w_gyro)
        c2 = c * c * self._w_acc
        energy = dt * dt * a2[:, None] * (m * (m + 1.0) * (2.0 * m + 1.0) / 6.0) + c2[:, None] * m
        energy = np.maximum(energy, 1e-300)
        lam = np.where(s > 0.0, s * s / (2.0 * energy), 0.0)
        return lam, s, energy
