"""The gyro offset calibration in the runtime (`EstimatorTask`): learned from the blocks while PX4 reports
disarmed, on the ground and the rotors stopped; subtracted from the gyro the estimator *and* the IMU observer
(the failsafe) get; frozen while armed; the pre-arm wait ends when it is learned or after `IMU_CAL_WAIT_S`."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from companion.link import EscSample, ImuSample, LandedState
from companion.runtime.components.estimator_task import IMU_CAL_WAIT_S, EstimatorTask
from companion.runtime.components.runlog import RunLog
from companion.runtime.config import RuntimeConfig

BIAS = (0.02, -0.015, 0.0)


class _Queue:
    def __init__(self) -> None:
        self.items: list[Any] = []

    def get_nowait(self) -> Any:
        return self.items.pop(0) if self.items else None

    def drain(self) -> list[Any]:
        out, self.items = self.items, []
        return out


@dataclass
class _Link:
    status: Any = None
    imu: _Queue = field(default_factory=_Queue)
    uwb: _Queue = field(default_factory=_Queue)
    esc: _Queue = field(default_factory=_Queue)

    def vehicle_time_us(self) -> int | None:
        return None


class _Est:
    """Records the gyro it is given (block path)."""

    def __init__(self) -> None:
        self.params = SimpleNamespace(uwb_gate_nis=9.0)
        self.t_us: int | None = None
        self.state = None
        self.initialised = False
        self.range_record: list[Any] = []
        self.gyro: list[np.ndarray] = []

    def push_imu_block(self, t_l: list[int], gyro: np.ndarray, accel: np.ndarray, esc: list[Any]) -> Any:
        self.gyro.append(gyro.copy())
        self.t_us = t_l[-1]
        return SimpleNamespace(esc_rejected=0, imu_rejected=0)

    def push_esc(self, t_us: int, w: Any) -> bool:
        return True


class _Meter:
    def miss(self, n: int) -> None: ...

    def record_block(self, *a: Any) -> None: ...


def _task() -> tuple[EstimatorTask, _Link, _Est, list[ImuSample], RunLog]:
    est = _Est()
    link = _Link()
    seen: list[ImuSample] = []
    runlog = RunLog(lambda: 0, None)
    task = EstimatorTask(RuntimeConfig(), lambda cfg: est, link, runlog=runlog,
                         telemetry=SimpleNamespace(publisher=None), on_imu=lambda s, e: seen.append(s))
    return task, link, est, seen, runlog


def _fly(task: EstimatorTask, rng: np.random.Generator, k0: int, n: int, *, rate: float = 0.0) -> int:
    """``n`` samples at rest (P6-like noise on x/y, quiet z) from sample index ``k0``, in blocks of 32 (on a
    running loop: the task stamps blocks with its time)."""
    async def go() -> None:
        for start in range(k0, k0 + n, 32):
            block = []
            for k in range(start, min(start + 32, k0 + n)):
                g = np.array(BIAS) + rng.normal(size=3) * np.array([0.1, 0.1, 0.01]) + np.array([rate, 0.0, 0.0])
                a = np.array([0.0, 0.0, 9.81]) + rng.normal(size=3) * 3.0
                block.append(ImuSample(1_000 * k, 0, tuple(g.tolist()), tuple(a.tolist()), index=k))
            task.process_block(block, _Meter())

    asyncio.run(go())
    return k0 + n


def _status(armed: bool, landed: LandedState = LandedState.ON_GROUND) -> Any:
    return SimpleNamespace(armed=armed, landed_state=landed)


def test_the_offset_is_subtracted_for_the_estimator_and_the_failsafe_and_frozen_when_armed() -> None:
    rng = np.random.default_rng(2)
    task, link, est, seen, runlog = _task()
    link.status = _status(False)
    k = _fly(task, rng, 0, 1984)  # just under 2 s: not yet learned, the samples pass raw
    assert not task.imu_calibration.ready and not task.imu_calibration_settled()
    assert np.allclose(np.concatenate(est.gyro)[:, 0].mean(), BIAS[0], atol=0.01)
    k = _fly(task, rng, k, 3000)
    cal = task.imu_calibration
    assert cal.ready and task.imu_calibration_settled()
    off = cal.offset_rad_s.copy()
    assert np.all(np.abs(off[:2] - BIAS[:2]) <= 4 * 0.1 / np.sqrt(cal.samples))
    assert any(e["source"] == "imu" and "gyro offset at rest" in e["text"] for e in runlog.events)
    # from the block that learned it on, both consumers see gyro − offset: the same floats
    g_est = np.concatenate(est.gyro)[-1000:]
    g_obs = np.array([s.gyro_flu_rad_s for s in seen[-1000:]])
    assert np.array_equal(g_est, g_obs)
    assert np.all(np.abs(g_est[:, :2].mean(axis=0)) <= 0.015)
    # armed: frozen, whatever the gyro does
    link.status = _status(True)
    k = _fly(task, rng, k, 3000, rate=0.05)
    assert np.array_equal(cal.offset_rad_s, off) and not cal.learning
    # disarmed on the ground again, a new bias: learned again
    link.status = _status(False)
    k = _fly(task, rng, k, 2500, rate=0.03)
    assert abs(cal.offset_rad_s[0] - (BIAS[0] + 0.03)) <= 4 * 0.1 / np.sqrt(cal.samples)


def test_not_learned_while_the_rotors_turn_or_in_the_air() -> None:
    rng = np.random.default_rng(3)
    task, link, est, seen, _ = _task()
    link.status = _status(False, LandedState.IN_AIR)
    k = _fly(task, rng, 0, 3000)
    assert not task.imu_calibration.ready
    link.status = _status(False)
    link.esc.items.append(EscSample(k * 1000, 0, 0, (100.0, 100.0, 100.0, 100.0), (955, 955, 955, 955)))
    _fly(task, rng, k, 3000)  # disarmed but the rotors spin (PX4 reports the arming late)
    assert not task.imu_calibration.ready and task.imu_calibration.samples == 0


def test_the_pre_arm_wait_gives_up_after_its_timeout_with_a_warning() -> None:
    rng = np.random.default_rng(4)
    task, link, est, seen, runlog = _task()
    link.status = _status(False)
    k = _fly(task, rng, 0, 2000, rate=0.5)  # turning at 0.5 rad/s: never at rest
    assert not task.imu_calibration_settled()
    _fly(task, rng, k, round(IMU_CAL_WAIT_S * 1000), rate=0.5)
    assert task.imu_calibration_settled() and not task.imu_calibration.ready
    assert any(e["severity"] == 4 and "arming without a gyro offset" in e["text"] for e in runlog.events)
    assert np.all(task.imu_calibration.offset_rad_s == 0.0)


def test_switched_off_it_never_learns_and_the_pre_arm_wait_is_over_at_once() -> None:
    from dataclasses import replace

    import pytest

    from companion.runtime.config import ConfigError, config_from_mapping

    base = RuntimeConfig()
    cfg = replace(base, companion=replace(base.companion, gyro_calibration=False))
    est, link = _Est(), _Link()
    seen: list[ImuSample] = []
    task = EstimatorTask(cfg, lambda c: est, link, runlog=RunLog(lambda: 0, None),
                         telemetry=SimpleNamespace(publisher=None), on_imu=lambda s, e: seen.append(s))
    link.status = _status(False)
    assert task.imu_calibration_settled()  # before any sample: no wait
    _fly(task, np.random.default_rng(5), 0, 3000)  # 3 s at rest with the biased gyro
    assert not task.imu_calibration.learning and task.imu_calibration.updates == 0
    assert np.all(task.imu_calibration.offset_rad_s == 0.0) and task.imu_calibration.report()["enabled"] is False
    g = np.vstack(est.gyro)
    assert abs(float(g[:, 0].mean()) - BIAS[0]) < 0.01  # the raw gyro reaches the estimator, offset not removed
    with pytest.raises(ConfigError, match="companion.gyro_calibration"):
        config_from_mapping({"companion": {"gyro_calibration": "no"}})


def test_a_sample_with_a_wrong_vector_length_is_rejected_not_shifted_into_the_block() -> None:
    """A block with one sample whose gyro or accelerometer has 4 (or 2) values goes sample by sample: that
    sample is rejected and counted (``imu:bad_shape``), the others are filtered with their own values; the IMU
    observer (the failsafe, which unpacks three axes) gets the good samples only; a 4-value and a 2-value vector in
    one block (3 m values in all) are both caught."""
    from companion.runtime.estimators import python_estimator

    for bad in (dict(g=(0.0, 0.0, 0.0, 0.5)), dict(a=(0.0, 0.0, 9.81, 1.0)), dict(g=(0.0, 0.0)),
                dict(g=(0.0, 0.0, 0.0, 0.5), short=True)):
        link = _Link()
        seen: list[int] = []
        task = EstimatorTask(RuntimeConfig(), python_estimator, link, runlog=RunLog(lambda: 0, None),
                             telemetry=SimpleNamespace(publisher=None),
                             on_imu=lambda s, e, seen=seen: seen.append(s.index))
        block = [ImuSample(1_000 * (k + 1), 0, bad.get("g", (0.0, 0.0, 0.0)) if k == 3 else (0.0, 0.0, 0.0),
                           bad.get("a", (0.0, 0.0, 9.81)) if k == 3 else (0.0, 0.0, 9.81), index=k)
                 for k in range(8)]
        if bad.get("short"):  # and a 2-value gyro later: 3 values per sample on average, still two bad samples
            block[5] = block[5]._replace(gyro_flu_rad_s=(0.0, 0.0))

        async def go(b: list[ImuSample] = block, t: EstimatorTask = task) -> None:
            t.process_block(b, _Meter())

        asyncio.run(go())
        n_bad = 2 if bad.get("short") else 1
        assert task.health().rejected == {"imu:bad_shape": n_bad}, bad
        assert task._est.t_us == 8_000  # the samples after the bad one were filtered
        assert seen == [k for k in range(8) if k != 3 and not (n_bad == 2 and k == 5)]
        assert task.last_imu is not None and task.last_imu.index == 7
