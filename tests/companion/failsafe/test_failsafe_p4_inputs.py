"""The [P4] estimator's inputs in the runtime (`FailsafeTask`): which EKF estimates become updates (only while
the EKF is UWB-aided) and which gyro value each 500 Hz tick integrates (the mean of every 1 kHz sample since the
previous tick). Stand-in runtime of ``tests/companion/failsafe_e2e/fake_runtime.py``."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "failsafe_e2e"))
from fake_runtime import FakeCompanion, estimate, imu, inputs  # noqa: E402

import companion.failsafe_runtime.task as task_mod  # noqa: E402
from companion.failsafe import hummingbird  # noqa: E402
from companion.failsafe_runtime import FailsafeConfig, FailsafeTask  # noqa: E402

TICK_US = 2000  # 500 Hz


@pytest.fixture()
def task(monkeypatch: pytest.MonkeyPatch) -> tuple[FailsafeTask, FakeCompanion]:
    comp = FakeCompanion(telemetry=False)
    monkeypatch.setattr(task_mod, "_loop_us", lambda: comp.t_us)
    fs = FailsafeTask(FailsafeConfig(airframe=hummingbird()))
    fs.attach(comp)
    return fs, comp


def _run(fs: FailsafeTask, comp: FakeCompanion, seconds: float, *, gyros: tuple[tuple[float, float, float], ...]
         = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), uwb_age_s: float = 0.005, armed: bool = True) -> None:
    """Ticks at 500 Hz, the IMU samples ``gyros`` between ticks (1 ms apart), the estimate 1 ms old."""
    for _ in range(round(seconds * 1e6 / TICK_US)):
        comp.t_us += TICK_US
        t = comp.t_us
        for k, g in enumerate(gyros):
            fs.on_imu(imu(t - 1000 * (len(gyros) - 1 - k), gyro=g), None)
        fs.step(inputs(t, est=estimate(t - 1000), uwb_age_s=uwb_age_s, armed=armed, in_air=armed))


def test_an_estimate_newer_than_the_last_range_by_more_than_30_ms_is_no_update(task) -> None:  # noqa: ANN001
    fs, comp = task
    _run(fs, comp, 1.0, armed=False)
    _run(fs, comp, 1.0)
    seen: list[int] = []
    orig = fs.lateral.apply_update
    fs.lateral.apply_update = lambda upd, age=None: seen.append(comp.t_us) or orig(upd, age)  # type: ignore
    _run(fs, comp, 0.5, uwb_age_s=0.025)  # estimate 24 ms after the last range: still UWB-aided
    assert len(seen) == 5
    seen.clear()
    # ranges stopped 41 ms ago (positioning not yet lost: the timeout is 0.1 s): the EKF dead-reckons
    _run(fs, comp, 0.5, uwb_age_s=0.042)
    assert seen == [] and fs.state.mode.value == "normal"
    assert fs.cfg.update_max_range_age_s == pytest.approx(0.03)


def test_each_tick_integrates_the_mean_of_the_gyro_samples_since_the_previous_one(task) -> None:  # noqa: ANN001
    fs, comp = task
    _run(fs, comp, 1.0, armed=False)
    got: list[np.ndarray] = []
    orig = fs.lateral.propagate
    fs.lateral.propagate = lambda g, m, c: got.append(np.array(g, dtype=float)) or orig(g, m, c)  # type: ignore
    _run(fs, comp, 0.01, gyros=((0.1, -0.2, 0.0), (0.3, 0.0, 0.4)))
    assert len(got) == 5 and np.allclose(got, [0.2, -0.1, 0.2])
    got.clear()
    _run(fs, comp, 0.01, gyros=((0.1, -0.2, 0.0), (float("nan"), 0.0, 0.4)))  # a NaN sample is skipped
    assert np.allclose(got, [0.1, -0.2, 0.0])
    got.clear()
    _run(fs, comp, 0.01, gyros=())  # no sample since the previous tick: the last mean
    assert np.allclose(got, [0.1, -0.2, 0.0])
