"""Parity of the C GLR propeller-loss detector (``include/fs_glr.h``) with `GlrPropellerLossDetector`.

Both detectors get the same IMU samples, commands and ESC speeds: on the truth plant of the failsafe tests
(a propeller lost in hover at the P6 IMU noise, then the test restarted on the remaining three; a fault-free
hover long enough to cycle the onset ring) and on 10⁴ random samples (ground/air switching, ESC faults, bad
input). The decisions (sample, propeller set, source) are identical; the statistic Λ agrees within the float32
tolerance stated below, the residuals within 2e-4 of their scale. Its own budget line (flash, RAM, stack,
instructions per 1 kHz sample).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.failsafe.params import GlrDetectorParams, PropellerLossParams, hummingbird
from companion.failsafe.propeller_loss import GlrPropellerLossDetector

fb = pytest.importorskip("firmware_port.fs_backend")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fw_helpers import P6_ACCEL, P6_GYRO, DetectorPair  # noqa: E402

QUAD = hummingbird()
RES_ATOL = 2e-4  # residuals (rad/s, m/s²): float32 filter states


def _params(k: float = 1.0, **kw: Any) -> GlrDetectorParams:
    return GlrDetectorParams(gyro_sigma_rad_s=tuple(k * P6_GYRO), accel_sigma_m_s2=tuple(k * P6_ACCEL), **kw)


class Twin(DetectorPair):
    """Steps the Python detector (whose output drives the plant) and the C port with the same inputs."""

    def __init__(self, params: GlrDetectorParams, esc: PropellerLossParams | None = None) -> None:
        super().__init__(GlrPropellerLossDetector(QUAD, params, esc), fb.GlrDetectorC(QUAD, params, esc))
        self.res_err = 0.0

    def step(self, *args: Any, **kwargs: Any) -> Any:
        a = self.py.step(*args, **kwargs)
        b = self.c.step(*args, **kwargs)
        k = len(self.lam)
        self.lam.append((a.statistic, b.statistic))
        if a.detected_now:
            self.det_py.append((k, a.detected_now, a.source))
        if b.detected_now:
            self.det_c.append((k, b.detected_now, b.source))
        assert a.failed == b.failed, k
        if a.statistic > 1.0:  # the best hypothesis is meaningful where Λ is above the noise floor
            assert a.best_candidate == b.best_candidate, k
        self.res_err = max(self.res_err, float(np.max(np.abs(a.signature_N_m - b.signature_N_m))))
        return a

    def check(self) -> float:
        lam = self.check_parity()
        assert self.res_err <= RES_ATOL, self.res_err
        return float(lam[:, 0].max())


def _truth() -> Any:
    here = str(Path(__file__).resolve().parents[1] / "companion" / "failsafe")
    if here not in sys.path:
        sys.path.insert(0, here)
    from failsafe_truth_model import fly_propeller_loss
    from test_failsafe_propeller_loss import hover_plant

    return fly_propeller_loss, hover_plant


@pytest.mark.parametrize("fail, k_noise", [(frozenset({3}), 1.0), (frozenset({0}), 2.0)])
def test_a_loss_and_the_restart_after_it_are_decided_at_the_same_sample(fail: frozenset[int], k_noise: float
                                                                        ) -> None:
    fly_propeller_loss, hover_plant = _truth()
    twin = Twin(_params(k_noise, rearm_s=0.3))
    log = fly_propeller_loss(hover_plant(), fail, t_fail_s=1.0, duration_s=1.25,
                             gyro_sigma_rad_s=k_noise * P6_GYRO, accel_sigma_m_s2=k_noise * P6_ACCEL,
                             rng=np.random.default_rng(sorted(fail)[0] + 10), detector=twin)
    lam_max = twin.check()
    assert log.detected == fail and twin.det_c[0][1] == fail and twin.det_c[0][2] == "imu"
    assert 1000 <= twin.det_c[0][0] <= 1030  # within 30 ms of the loss at sample 1000
    assert lam_max > twin.c.threshold and twin.c.threshold == pytest.approx(twin.py.threshold, rel=1e-6)
    assert twin.c.state.n_hyps == 3  # both went on testing the remaining propellers


def test_a_fault_free_hover_longer_than_the_onset_ring_agrees_and_raises_nothing() -> None:
    fly_propeller_loss, hover_plant = _truth()
    twin = Twin(_params(2.0, rearm_s=0.3))
    fly_propeller_loss(hover_plant(), frozenset(), t_fail_s=99.0, duration_s=1.6,
                       gyro_sigma_rad_s=2.0 * P6_GYRO, accel_sigma_m_s2=2.0 * P6_ACCEL,
                       rng=np.random.default_rng(21), detector=twin)
    assert twin.check() < twin.c.threshold and not twin.det_c
    assert twin.c.state.valid == twin.c.state.window == 150  # the ring cycled ten times


def test_random_samples_with_ground_air_switching_esc_faults_and_bad_input() -> None:
    rng = np.random.default_rng(18)
    twin = Twin(_params(rearm_s=0.05, esc_hold_s=0.005), PropellerLossParams(esc_persistence=2))
    hover = np.array([437.4, -437.4, 437.4, -437.4])
    twin.reset_motor_model(hover)
    n = 10_000
    airborne = True
    dead: int | None = None
    for k in range(n):
        if k % 1500 == 0:
            airborne = not airborne if k else True
        if k == 4000:
            dead = 2  # an ESC reports motor 3 stopped
        cmd = hover * (1.0 + rng.normal(0.0, 0.05, 4))
        esc = None if k % 3 == 0 else np.abs(cmd) * (1.0 + rng.normal(0.0, 0.02, 4))
        if esc is not None and dead is not None and dead not in twin.failed:
            esc[dead] = 0.0
        gyro = rng.normal(0.0, 1.0, 3) * P6_GYRO + (rng.normal(0.0, 2.0, 3) if k % 997 == 0 else 0.0)
        accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 1.0, 3) * P6_ACCEL
        dt = 1e-3 if k % 101 else float(rng.choice([0.0, -1e-3, 0.05, 2e-3]))
        if k % 2003 == 0:
            gyro[int(rng.integers(3))] = float(rng.choice([np.nan, np.inf]))
        twin.step(gyro, accel, cmd, dt, esc_speed_rad_s=esc, airborne=airborne)
    twin.check()
    assert any(s == "esc" and d == frozenset({2}) for _, d, s in twin.det_c)
    assert twin.c.failed == twin.py.failed


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="single propellers"):
        fb.GlrDetectorC(QUAD, _params(opposing_pairs=True))
    with pytest.raises(ValueError, match="capacity"):
        fb.GlrDetectorC(QUAD, _params(window_s=0.5))
    det = fb.GlrDetectorC(QUAD, _params())
    with pytest.raises(ValueError, match="4 values"):
        det.advance(0.0, 0.0, 0.0, 9.81, [1.0, 2.0], 1e-3)


def test_the_detector_module_budget(tmp_path: Path) -> None:
    from firmware_port import budget as B

    try:
        m = B.measure_glr(tmp_path)
    except B.ToolMissing as exc:
        pytest.fail(f"budget check cannot run: {exc}")
    report = B.check(m, B.load_budget())
    print("\n".join(report.lines))
    assert report.failures == [], "\n".join(report.lines)
    v = m.values
    assert v["glr_static_ram_bytes"] == 0 and v["glr_flash_bytes"] <= 4096 and v["glr_stack_bytes"] <= 512
    assert v["instr_glr_sample"] <= 8000
    assert m.undefined == [] and m.double_helpers == [] and m.f64_instructions == 0
    assert m.info["glr_cpu_load_pct"] < 7.5  # 1 kHz samples on the 168 MHz Cortex-M4F
