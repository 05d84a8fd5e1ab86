"""Parity of the C port's ESC current cross-check (``include/fs_glr.h``: ``fs_glr_detector_note_esc_current``,
``fs_glr_detector_set_current``) with `GlrPropellerLossDetector`'s (`EscCurrentCheck`, `note_esc_current`).

Both detectors get the same IMU samples, commands, ESC speeds and ESC currents. On the truth plant of the failsafe
tests (a propeller lost in hover at the P6 IMU noise; the SITL's current model I = κ_τ Ω²/k_t + 0.3 A, the idle
current alone without the propeller, σ 0.2 A, 10 mA steps, an ESC sample every 5 IMU samples):

* a loss only the GLR's lower gain band with the current catches (min_gain raised above the fitted gain ≈ 1):
  "imu+current" at the same sample in both, and neither detects it without the currents;
* a loss only the current catches (the GLR's re-arm time beyond the flight): "esc_current" after two low ESC
  samples, the same sample in both;
* an in-band GLR decision held esc_hold_s while the current names another rotor, then taken: the same sample.

And 10⁴ random samples (ground/air switching, missing, NaN, zero and short current samples, glitches, a rotor's
current at idle, a known-failed rotor, parameters replaced in flight). The decisions (sample, propeller set,
source) are identical; the current model (A_i, B_i) agrees within float32 tolerance after every ESC sample, the
learned-sample and low-current counts exactly.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.failsafe.params import GlrDetectorParams, PropellerLossParams, hummingbird
from companion.failsafe.propeller_loss import EscCurrentParams, GlrPropellerLossDetector

fb = pytest.importorskip("firmware_port.fs_backend")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fw_helpers import P6_ACCEL, P6_GYRO, DetectorPair  # noqa: E402

QUAD = hummingbird()
K_CUR = 1.1e-7 / 0.01  # the SITL's current per speed² (κ_τ / k_t), A s²/rad²
IDLE_A = 0.3
SIGMA_A = 0.2
#: the current model's sums A_i (up to ~2.5e8 A rad²/s²) and B_i (~2e13 rad⁴/s⁴) accumulated in float32 against
#: float64 over ≤ 6600 samples with forgetting λ = 0.995 .. 0.998: measured ≤ 1.2e-5 relative; compared at 1e-4
CUR_RTOL = 1e-4


def _params(**kw: Any) -> GlrDetectorParams:
    return GlrDetectorParams(gyro_sigma_rad_s=tuple(P6_GYRO), accel_sigma_m_s2=tuple(P6_ACCEL), **kw)


def _currents(speed: np.ndarray, rng: np.random.Generator, lost: frozenset[int]) -> list[float]:
    c = K_CUR * np.asarray(speed, dtype=float) ** 2 + IDLE_A
    c[sorted(lost)] = IDLE_A
    c = c + SIGMA_A * rng.standard_normal(c.size)
    return [max(0.0, round(x * 100.0) / 100.0) for x in c]


class CurrentTwin(DetectorPair):
    """The Python detector (whose output drives the plant) and the C port, stepped with the same inputs; with
    ESC currents every ``esc_every`` samples (``lost_at(k)``: the rotors whose current reads idle at sample k),
    the current model compared after each."""

    def __init__(self, params: GlrDetectorParams, current: EscCurrentParams | None = None, *, esc_every: int = 5,
                 lost_at: Any = None, seed: int = 0, esc: PropellerLossParams | None = None, vehicle: Any = QUAD
                 ) -> None:
        super().__init__(GlrPropellerLossDetector(vehicle, params, esc, current=current),
                         fb.GlrDetectorC(vehicle, params, esc, current=current))
        self.esc_every = esc_every
        self.lost_at = lost_at
        self.rng = np.random.default_rng(seed)
        self.k = 0
        self.n_compared = 0
        self.cur_err = 0.0

    def compare_current_state(self) -> None:
        chk, s = self.py._cur_check, self.c.state  # noqa: SLF001
        for i in range(4):
            assert s.cur_samples[i] == chk.samples[i], (self.k, i)
            assert s.cur_count[i] == self.py._cur_count[i], (self.k, i)  # noqa: SLF001
            for ref, got in ((chk._a[i], s.cur_a[i]), (chk._b[i], s.cur_b[i])):  # noqa: SLF001
                err = abs(got - ref) / max(abs(ref), 1e-30) if ref else abs(got)
                self.cur_err = max(self.cur_err, err)
        self.n_compared += 1

    def note(self, speed: Any, current: Any, airborne: bool) -> None:
        self.py.note_esc_current(speed, current, airborne)
        self.c.note_esc_current(speed, current, airborne)
        self.compare_current_state()

    def record(self, a: Any, b: Any) -> None:
        k = self.k
        self.lam.append((a[3], b[3]))
        if a[0]:
            self.det_py.append((k, a[0], a[1]))
        if b[0]:
            self.det_c.append((k, b[0], b[1]))
        assert self.py.failed == self.c.failed, k
        self.k += 1

    def step(self, gyro: Any, accel: Any, cmd: Any, dt: float, esc_speed_rad_s: Any = None, airborne: bool = True
             ) -> Any:
        """The truth model's call: currents from the ESC speeds every esc_every samples."""
        cur = None
        if esc_speed_rad_s is not None and self.k % self.esc_every == 0:
            lost = self.lost_at(self.k) if self.lost_at else frozenset()
            cur = _currents(esc_speed_rad_s, self.rng, lost)
            self.note(list(map(float, esc_speed_rad_s)), cur, airborne)
        out = self.py.step(gyro, accel, cmd, dt, esc_speed_rad_s=esc_speed_rad_s, airborne=airborne)
        b = self.c.step(gyro, accel, cmd, dt, esc_speed_rad_s=esc_speed_rad_s, airborne=airborne)
        self.record((out.detected_now, out.source, None, out.statistic), (b.detected_now, b.source, None, b.statistic))
        return out

    def check(self) -> None:
        self.check_parity()
        assert self.cur_err <= CUR_RTOL, self.cur_err
        assert self.n_compared > 0


def _truth() -> Any:
    here = str(Path(__file__).resolve().parents[1] / "companion" / "failsafe")
    if here not in sys.path:
        sys.path.insert(0, here)
    from failsafe_truth_model import fly_propeller_loss
    from test_failsafe_propeller_loss import hover_plant

    return fly_propeller_loss, hover_plant


MISMATCH = replace(QUAD, kappa_f_N_s2=1.6 * QUAD.kappa_f_N_s2, kappa_tau_N_m_s2=1.6 * QUAD.kappa_tau_N_m_s2)
K_FAIL = 1500  # the loss at 1.5 s (300 ESC current samples learned before it)


def _fly(twin: CurrentTwin, fail: frozenset[int], duration_s: float = 1.7) -> Any:
    fly_propeller_loss, hover_plant = _truth()
    return fly_propeller_loss(hover_plant(), fail, t_fail_s=K_FAIL / 1000.0, duration_s=duration_s,
                              gyro_sigma_rad_s=P6_GYRO, accel_sigma_m_s2=P6_ACCEL,
                              rng=np.random.default_rng(sorted(fail)[0] + 30), detector=twin)


def test_a_loss_only_the_lower_gain_band_with_the_current_catches_is_decided_at_the_same_sample() -> None:
    fail = frozenset({3})
    # a model mismatch: the detector's thrust and torque coefficients 1.6x the plant's, so it predicts a loss
    # signature 1.6x the true one and fits a gain ≈ 1/1.6 = 0.63, below min_gain 0.9 and above confirm_min_gain
    # 0.15; the current alone would need 100 low samples
    params = _params(rearm_s=0.3, min_gain=0.9)
    cur = EscCurrentParams(persistence=100)
    twin = CurrentTwin(params, cur, lost_at=lambda k: fail if k >= K_FAIL else frozenset(), seed=1, vehicle=MISMATCH)
    log = _fly(twin, fail)
    twin.check()
    assert log.detected == fail
    k, rotors, source = twin.det_c[0]
    assert (rotors, source) == (fail, "imu+current") and K_FAIL <= k <= K_FAIL + 40, twin.det_c
    # without the currents neither detector isolates it in the 200 ms after the loss
    blind = CurrentTwin(params, cur, esc_every=10**9, seed=1, vehicle=MISMATCH)
    blind.k = 1  # no sample index is a multiple of esc_every: no current ever
    log = _fly(blind, fail)
    assert blind.n_compared == 0 and blind.det_c == blind.det_py == [] and not log.detected


def test_a_loss_only_the_current_catches_is_declared_at_the_same_sample() -> None:
    fail = frozenset({1})
    params = _params(rearm_s=10.0)  # the GLR never re-arms in this flight: the current alone decides
    twin = CurrentTwin(params, EscCurrentParams(), lost_at=lambda k: fail if k >= K_FAIL else frozenset(), seed=2)
    log = _fly(twin, fail, duration_s=1.6)
    twin.check()
    assert log.detected == fail
    # the first ESC sample at or after the loss is low, the second (5 ms later) declares it
    assert twin.det_c == [(K_FAIL + 5, fail, "esc_current")], twin.det_c


def test_an_in_band_decision_held_while_the_current_names_another_rotor_is_taken_at_the_same_sample() -> None:
    fail = frozenset({3})
    params = _params(rearm_s=0.3)
    cur = EscCurrentParams(persistence=1000)  # the current alone never declares here
    other = frozenset({1})  # rotor 2's current reads idle from the loss on; the GLR names rotor 4

    def run(lost_at: Any) -> CurrentTwin:
        twin = CurrentTwin(params, cur, esc_every=1, lost_at=lost_at, seed=3)
        _fly(twin, fail, duration_s=1.6)
        twin.check()
        return twin

    plain = run(lambda k: fail if k >= K_FAIL else frozenset())
    # rotor 2's current at idle for the 12 ESC samples from the loss on: the decision waits while it reads low
    # (here the whole esc_hold_s is not used up: the statistic's fitted gain leaves the band [0.5, 3] 12 ms after
    # the loss if the hold lasts longer, and the loss is missed, in both ports alike)
    held = run(lambda k: other if K_FAIL <= k < K_FAIL + 12 else frozenset())
    assert plain.det_c[0][1:] == (fail, "imu") and held.det_c[0][1:] == (fail, "imu")
    assert plain.det_c[0][0] == K_FAIL + 8 and held.det_c[0][0] == K_FAIL + 12, (plain.det_c, held.det_c)


def test_random_samples_with_missing_bad_and_low_currents_ground_air_switching_and_replaced_parameters() -> None:
    rng = np.random.default_rng(23)
    params = _params(rearm_s=0.05, esc_hold_s=0.005, min_gain=0.6)
    twin = CurrentTwin(params, EscCurrentParams(learn_samples=50, memory_samples=200.0, min_load_A=1.2),
                       esc=PropellerLossParams(esc_persistence=4))
    hover = np.array([437.4, -437.4, 437.4, -437.4])
    twin.reset_motor_model(hover)
    airborne = True
    for k in range(10_000):
        if k % 1700 == 0:
            airborne = not airborne if k else True
        if k == 5000:  # the parameters replaced in flight (the learned model stays)
            new = EscCurrentParams(persistence=3, ratio_threshold=0.45, learn_samples=20)
            twin.py.current = new
            twin.c.current = new
        cmd = hover * (1.0 + rng.normal(0.0, 0.05, 4))
        esc = None if k % 3 == 0 else np.abs(cmd) * (1.0 + rng.normal(0.0, 0.02, 4))
        if esc is not None:
            lost = frozenset({0}) if 2500 <= k < 2600 or 7000 <= k < 7100 else frozenset()
            cur: Any = _currents(esc, rng, lost)
            r = k % 97
            if r == 0:
                cur = None
            elif r == 1:
                cur = [math.nan] * 4
            elif r == 2:
                cur = [0.0] * 4
            elif r == 3:
                cur = cur[:2]  # a short sample: as one without currents
            elif r == 4:
                cur[int(rng.integers(4))] = math.inf
            elif r == 5:
                cur[int(rng.integers(4))] = 0.0  # a one-sample glitch
            speed = esc.tolist()
            if k % 89 == 0:
                speed[int(rng.integers(4))] = 50.0  # too slow to test
            if cur is not None:
                twin.note(speed, cur, airborne)
        gyro = rng.normal(0.0, 1.0, 3) * P6_GYRO
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 1.0, 3) * P6_ACCEL
        dt = 1e-3 if k % 101 else float(rng.choice([0.0, 0.05, 2e-3]))
        a = twin.py.advance(*gyro, accel[2], cmd.tolist(), dt, None if esc is None else esc.tolist(), airborne,
                            (accel[0], accel[1]))
        b = twin.c.advance(*gyro, accel[2], cmd.tolist(), dt, None if esc is None else esc.tolist(), airborne,
                           (accel[0], accel[1]))
        twin.record(a, b)
    twin.check()
    # rotor 1's first idle stretch falls on the ground (nothing), the second in the air after the parameters
    # were replaced (persistence 3): declared on the third low ESC sample
    assert twin.det_c == [(7003, frozenset({0}), "esc_current")], twin.det_c
    assert twin.n_compared > 6000


def test_known_failed_rotors_and_bad_current_parameters() -> None:
    det = fb.GlrDetectorC(QUAD, _params(), known_failed=frozenset({2}))
    ref = GlrPropellerLossDetector(QUAD, _params(), known_failed=frozenset({2}))
    speed = [437.4] * 4
    for _ in range(150):
        cur = [K_CUR * 437.4 ** 2 + IDLE_A] * 4
        det.note_esc_current(speed, cur, True)
        ref.note_esc_current(speed, cur, True)
    assert list(det.state.cur_samples) == ref._cur_check.samples == [150, 150, 0, 150]  # noqa: SLF001
    assert det.current == EscCurrentParams()
    with pytest.raises(ValueError, match="EscCurrentParams"):
        det.current = replace  # type: ignore[assignment]
    # values the dataclass would refuse, forced past its validation, are refused by the C port too
    for field, val in (("ratio_threshold", 1.5), ("idle_current_A", math.inf), ("persistence", 0),
                       ("memory_samples", 0.5), ("confirm_min_gain", math.nan), ("min_load_A", 0.0)):
        bad = EscCurrentParams()
        object.__setattr__(bad, field, val)
        with pytest.raises(ValueError, match="outside the C port's domain"):
            det.current = bad
    assert det.current == EscCurrentParams()  # unchanged


def test_the_core_log_records_the_currents_and_the_c_cores_replay_the_same_decisions() -> None:
    from companion.failsafe_runtime.cores import PYTHON_CORES, CoreRecorder, replay_core_log

    rec = CoreRecorder()
    det = rec.cores().glr_detector(QUAD, _params(rearm_s=10.0), None)
    hover = [437.4, -437.4, 437.4, -437.4]
    det.reset_motor_model(hover)
    rng = np.random.default_rng(5)
    speed = [abs(w) for w in hover]
    decided = []
    for k in range(2000):
        if k % 10 == 0:  # ESC_STATUS at 100 Hz; rotor 3's current at idle from 1.5 s
            det.note_esc_current(speed, _currents(np.array(speed), rng, frozenset({2}) if k >= 1500 else frozenset()),
                                 True)
        r = det.advance(0.0, 0.0, 0.0, 9.81, hover, 1e-3, speed if k % 10 == 0 else None, True, (0.0, 0.0))
        if r[0]:
            decided.append((k, r[0], r[1]))
    assert decided == [(1510, frozenset({2}), "esc_current")]  # the second low ESC sample
    assert sum(c[0] == "detector_current" for c in rec.calls) == 200
    for cores in (PYTHON_CORES, replace(PYTHON_CORES, glr_detector=fb.GlrDetectorC)):
        rep = replay_core_log(rec.calls, cores)
        assert [(k, r[0], r[1]) for k, (_, r) in enumerate(rep.detector) if r[0]] == decided


@pytest.mark.slow
def test_the_c_cores_isolate_the_campaign_loss_at_1_9x_the_p6_noise_with_the_currents() -> None:
    """Closed loop (~12 s CPU per flight): variation v46 of examples/campaigns/failsafe_propeller_loss.toml (rotor 3
    lost at 19.187 s on the rectangle, 2.9 m up, 1.4 m/s, IMU at 1.9x the P6 noise), seed 2, on the C cores: rotor
    3 isolated within 30 ms (measured 18 ms, the current alone), no crash; without the currents (the C cores
    before the port) they named rotor 1 at 20.024 s and crashed at 7.57 m/s."""
    from launcher.campaign import parse_campaign, run_one

    variation = {
        "name": "v46_rotor3_h2.97m_t19.19s_noise0.96",
        "faults": [{"t_s": 19.187, "kind": "propeller_loss", "rotor": 3}],
        "scenario": {"mission": {"center_m": [0.0, 0.0, 2.972]},
                     "imu": {"gyro_noise_var_rad2_s2": [0.0323742, 0.0323742, 0.722416],
                             "accel_noise_var_m2_s4": [26.9621, 26.9621, 224.548]}},
        "failsafe": {"imu_gyro_noise_rad_s": [0.179928, 0.179928, 0.84995],
                     "imu_accel_noise_m_s2": [5.1925, 5.1925, 14.9849], "implementation": "c"},
    }
    camp = parse_campaign({"campaign": {"name": "v46_c", "scenarios": ["failsafe_propeller_loss_speed"], "seeds": [2]},
                           "run": {"duration_s": 60.0, "laps": 2, "max_sim_s": 30.0, "failsafe": "on"},
                           "variation": [variation]})
    rec = run_one(camp.runs[0])
    det = rec["failsafe_detections"]
    assert [d["propellers"] for d in det] == [[3]], det
    assert 19_187_000 <= det[0]["t_us"] <= 19_217_000, det
    assert not rec["crashed"] and rec["contact_speed_m_s"] == 0.0
    assert [t["to"] for t in rec["failsafe_transitions"]] == ["relaxed_hover"]
