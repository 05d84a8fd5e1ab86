"""`FailsafeTask.on_imu_block` is `on_imu` sample by sample: two tasks on the same inputs, one fed per sample, one
per block of 1–12 samples (the estimator task's blocks), with the same 500 Hz ticks in between, record the same
detector inputs, detect the same propeller at the same sample from the same source, and leave the same [P4]
estimator, gyro mean and supervisor state behind."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from fake_runtime import FakeCompanion, estimate, imu, inputs

import companion.failsafe_runtime.task as task_mod
from companion.failsafe import hummingbird
from companion.failsafe_runtime import FailsafeConfig, FailsafeTask
from companion.failsafe_runtime.actuators import ActuatorOutputs

TICK_US = 2000


@pytest.fixture(autouse=True)
def _restore_the_loop_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(task_mod, "_loop_us", task_mod._loop_us)


def _esc(omega: list[float], current: list[float]) -> SimpleNamespace:
    return SimpleNamespace(first_index=0, omega_rad_s=omega, current_a=current)


def _schedule(seed: int, seconds: float, loss_s: float) -> list[tuple[int, list[tuple], bool, bool]]:
    """(tick time, the IMU samples (sample, ESC) delivered before that tick, armed, in air) for `seconds`: 1 kHz
    noisy IMU, ESC samples at 250 Hz; rotor 1's ESC reads 0 rad/s and 0 A from `loss_s` on."""
    rng = np.random.default_rng(seed)
    hover = 520.0  # |Ω| of the outputs 0.45 (rad/s)
    out = []
    t_imu = 0
    pending: list[tuple] = []
    t = 0
    while t < seconds * 1e6:
        t += TICK_US
        while t_imu + 1000 <= t:
            t_imu += 1000
            g = tuple(0.05 * rng.standard_normal(3))
            a = (0.3 * rng.standard_normal(), 0.3 * rng.standard_normal(), 9.81 + 0.5 * rng.standard_normal())
            esc = None
            if t_imu % 4000 == 0:
                w = [hover + 5.0 * rng.standard_normal() for _ in range(4)]
                c = [3.0 + 0.1 * rng.standard_normal() for _ in range(4)]
                if t_imu >= loss_s * 1e6:
                    w[0], c[0] = 0.0, 0.0
                esc = _esc(w, c)
            pending.append((imu(t_imu, gyro=g, accel=a), esc))
        # the estimator task hands over what arrived: a block of 0..12 samples before this tick
        k = len(pending) if rng.random() < 0.7 else int(rng.integers(0, len(pending) + 1))
        block, pending = pending[:k], pending[k:]
        armed = t >= 1_000_000
        out.append((t, block, armed, armed))
    return out


def _fly(schedule: list, blocks: bool) -> FailsafeTask:
    comp = FakeCompanion(telemetry=True)
    task_mod._loop_us = lambda: comp.t_us
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird()), record_detector=True, trace=True)
    fs.attach(comp)
    rng = np.random.default_rng(11)  # the actuator outputs (the same in both runs)
    split = np.random.default_rng(12)  # the block sizes
    for t, block, armed, in_air in schedule:
        comp.t_us = t
        u = tuple(0.45 + 0.01 * rng.standard_normal() for _ in range(4)) if armed else (math.nan,) * 4
        fs.tap.latest = ActuatorOutputs(t, t, u)
        if blocks:
            # the estimator task's blocks: split further at random (1..12 samples per call)
            i = 0
            while i < len(block):
                n = int(split.integers(1, 13))
                fs.on_imu_block([s for s, _ in block[i:i + n]], [e for _, e in block[i:i + n]])
                i += n
        else:
            for s, e in block:
                fs.on_imu(s, e)
        fs.step(inputs(t, est=estimate(t - 1000), armed=armed, in_air=in_air))
    return fs


def test_blocks_give_the_per_sample_detector_inputs_detection_and_state() -> None:
    sched = _schedule(seed=5, seconds=4.0, loss_s=3.0)
    a, b = _fly(sched, blocks=False), _fly(sched, blocks=True)
    assert a.detector_record is not None and b.detector_record is not None
    assert len(a.detector_record) > 2500  # the detector ran on the airborne samples
    assert a.detector_record == b.detector_record
    assert a.detections == b.detections and len(a.detections) == 1  # the ESC residual on rotor 1
    assert a.detections[0]["propellers"] == [0] and a.detections[0]["t_us"] > 3_000_000
    assert a.failed == b.failed == frozenset({0})
    assert a.trace == b.trace  # the [P4] estimator and the commands, tick by tick
    assert a.state == b.state and a.actions == b.actions and a.state.mode.value == "relaxed_hover"
    assert a._gyro_tick == b._gyro_tick and a._gyro_mean == b._gyro_mean
    assert a.flight_bias._sum == b.flight_bias._sum and a.flight_bias._n == b.flight_bias._n
    assert a.calibrator.samples == b.calibrator.samples == 999  # the samples before the arming tick at 1 s
    assert a.report()["bias_rad_s"] == b.report()["bias_rad_s"]


def test_a_block_with_mismatched_esc_entries_is_refused() -> None:
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird()))
    with pytest.raises(ValueError, match="2 IMU samples but 1 ESC"):
        fs.on_imu_block([imu(1000), imu(2000)], [None])
    fs.on_imu_block([], [])  # an empty block is nothing
    assert fs._gyro_tick == [0.0, 0.0, 0.0, 0]
