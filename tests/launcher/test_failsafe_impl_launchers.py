"""The campaign runner and the pytest plugin's embedded flyer build the failsafe through the launcher, so
``[failsafe] implementation = "c"`` reaches them too (the C99 cores of firmware_port, `launcher.estimators`)."""

from __future__ import annotations

import pytest

import launcher.estimators as E
from companion.failsafe_runtime.task import FailsafeTask
from launcher.pytest_plugin import fly_for_test
from sitl.scenario import load_scenario

pytestmark = pytest.mark.integration


def test_the_plugin_flyer_runs_the_c_failsafe_cores_when_asked(monkeypatch) -> None:
    built: list[FailsafeTask] = []
    real = E.failsafe_task

    def spy(fs, **kw):  # noqa: ANN001, ANN202
        built.append(real(fs, **kw))
        return built[-1]

    monkeypatch.setattr(E, "failsafe_task", spy)
    flight = fly_for_test(load_scenario("failsafe_uwb_cut"), failsafe=True, failsafe_options={"implementation": "c"},
                          max_sim_s=4.0)
    (task,) = built
    assert task.cores.name == "c" and task.cores is not E.PYTHON_CORES
    assert task.cores.lateral_estimator.__module__.startswith("firmware_port")   # the C99 port's binding
    assert flight.failsafe is not None and flight.result.sim_s == pytest.approx(4.0, abs=0.01)


def test_the_python_cores_stay_the_default_of_the_plugin_flyer(monkeypatch) -> None:
    built: list[FailsafeTask] = []
    real = E.failsafe_task
    monkeypatch.setattr(E, "failsafe_task", lambda fs, **kw: built.append(real(fs, **kw)) or built[-1])
    fly_for_test(load_scenario("failsafe_uwb_cut"), failsafe=True, max_sim_s=1.0)
    assert [t.cores.name for t in built] == ["python"] and built[0].cores is E.PYTHON_CORES
