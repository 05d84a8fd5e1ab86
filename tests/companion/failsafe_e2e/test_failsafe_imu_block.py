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


def _fly_outputs_between(block_ms: int) -> FailsafeTask:
    """The P3 vehicle armed and in the air from 1 s; PX4's outputs change every 2 ms (odd ms, as the SITL streams
    them); the IMU samples reach the task in blocks of ``block_ms`` samples, after the outputs of the whole block
    arrived; the 500 Hz ticks run on time."""
    comp = FakeCompanion(telemetry=True)
    task_mod._loop_us = lambda: comp.t_us
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird()), record_detector=True)
    fs.attach(comp)
    rng = np.random.default_rng(4)
    t = 0
    pending = []
    for t_ms in range(1, 4001):
        t = t_ms * 1000
        armed = t > 1_000_000
        if t_ms % 2 == 1:  # SERVO_OUTPUT_RAW at 500 Hz, a new command each time
            u = tuple(0.45 + 0.05 * rng.standard_normal() for _ in range(4)) if armed else (math.nan,) * 4
            fs.tap.record(ActuatorOutputs(t, t, u))
        pending.append(imu(t, gyro=tuple(0.05 * rng.standard_normal(3))))
        if len(pending) == block_ms:
            fs.on_imu_block(pending, [None] * len(pending))
            pending = []
        if t_ms % 2 == 0:  # the 500 Hz tick (with a 10 ms block, before the block's samples arrive)
            comp.t_us = t
            fs.step(inputs(t, est=estimate(t - 1000), armed=armed, in_air=armed))
    return fs


def test_each_sample_of_a_long_block_is_paired_with_the_output_sent_by_its_stamp() -> None:
    """A 10-sample block carries five different commands: each sample gets the output PX4 had sent by its stamp
    (`ActuatorTap.at`), as with 2-sample blocks, not the block's newest for all (which fed the detector up to 9 ms
    of stale commands and, in a 10 ms lockstep block, flagged a propeller loss at a touchdown)."""
    two, ten = _fly_outputs_between(2), _fly_outputs_between(10)
    assert two.detector_record is not None and ten.detector_record is not None
    assert len(two.detector_record) > 2500
    # the commanded speeds at r = 0 (the record's command is them minus the sample's bias-corrected yaw rate, and
    # the two runs' at-rest gyro bias differs: their ticks saw the arming at different samples)
    def at_r0(fs: FailsafeTask) -> dict[int, tuple[float, ...]]:
        return {row[0]: tuple(round(c + row[1][2], 9) for c in row[3]) for row in fs.detector_record}

    cmd2, cmd10 = at_r0(two), at_r0(ten)
    common = sorted(t for t in set(cmd2) & set(cmd10) if t > 1_500_000)  # well after the arming
    assert len(common) > 2400 and all(cmd2[t] == cmd10[t] for t in common)
    # and the commands really change within a block: the newest output for all would differ
    assert len({cmd10[t] for t in common[:10]}) >= 5


def test_the_actuator_tap_answers_the_output_sent_by_a_stamp() -> None:
    from companion.link.taps import ActuatorTap

    tap = ActuatorTap()
    assert tap.at(5_000) is None  # nothing received yet
    outs = [ActuatorOutputs(t, t, (0.4,) * 4) for t in range(1_000, 100_000, 2_000)]  # 50 outputs, 32 kept
    for a in outs:
        tap.record(a)
    assert len(tap.history) == ActuatorTap.HISTORY and tap.samples == 50
    assert tap.at(99_500) is outs[-1] and tap.at(200_000) is outs[-1]  # newest at or before the stamp
    assert tap.at(98_999) is outs[-2] and tap.at(97_000) is outs[-2]
    assert tap.at(0) is tap.history[0] is outs[-ActuatorTap.HISTORY]  # older than every kept one: the oldest
    stand_in = ActuatorOutputs(150_000, 150_000, (0.5,) * 4)
    tap.latest = stand_in  # set from outside (not recorded): no history to search
    assert tap.at(10_000) is stand_in
