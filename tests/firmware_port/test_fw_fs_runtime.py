"""The C failsafe in the companion runtime: ``[failsafe] implementation = "c"`` / ``--failsafe-impl c``.

The launcher injects the C99 float32 cores of ``firmware_port`` (`launcher.estimators.failsafe_task`; the
companion never imports ``firmware_port``). Checked here: the setting and its errors; a closed-loop [P4] UWB-cut
flight (embedded lockstep SITL, P6 vehicle hovering at 1.5 m, tag off for good at 9 s) gives the same outcome
with the C cores as with the Python ones; and the core log recorded in each flight, replayed through both
implementations, agrees within float32 tolerance with identical modes at every tick.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from companion.failsafe import Mode
from companion.failsafe_runtime import FailsafeConfig, FailsafeTask, failsafe_config_from_mapping
from companion.failsafe_runtime.cores import PYTHON_CORES, CoreReplay, replay_core_log
from companion.tomlconfig import ConfigError

TICK_S = 1.0 / FailsafeConfig().rate_hz
#: the float32 tolerance of the C port's parity tests (docs/firmware_port.md §6b): 2e-5 absolute + 2e-5 relative
ATOL, RTOL = 2e-5, 2e-5
_EST_FIELDS = ("roll_rad", "pitch_rad", "yaw_rad", "roll_rate_rad_s", "pitch_rate_rad_s", "velocity_x_m_s",
               "velocity_y_m_s", "height_m")


# ------------------------------------------------------------------------------------------ the setting
def test_the_setting_accepts_python_and_c_and_refuses_anything_else() -> None:
    assert FailsafeConfig().implementation == "python"
    assert failsafe_config_from_mapping({"implementation": "c"}).implementation == "c"
    with pytest.raises(ConfigError, match="failsafe.implementation = 'fortran': expected 'python' or 'c'"):
        failsafe_config_from_mapping({"implementation": "fortran"})
    assert FailsafeConfig(implementation="c").as_dict()["implementation"] == "c"


def test_c_without_the_launcher_is_a_clear_error_and_the_launcher_injects_the_c_cores() -> None:
    from firmware_port.fs_backend import LateralEstimatorC
    from launcher.estimators import failsafe_task

    with pytest.raises(ConfigError, match="injected by the launcher"):
        FailsafeTask(FailsafeConfig(implementation="c"))
    with pytest.raises(ConfigError, match="injected cores are 'python'"):
        FailsafeTask(FailsafeConfig(implementation="c"), cores=PYTHON_CORES)
    task = failsafe_task(FailsafeConfig(implementation="c"))
    assert task.cores.name == "c" and isinstance(task.lateral, LateralEstimatorC)
    py = failsafe_task(FailsafeConfig())
    assert py.cores is PYTHON_CORES and not isinstance(py.lateral, LateralEstimatorC)


def test_an_unbuilt_c_library_is_a_config_error_naming_the_cause(monkeypatch: pytest.MonkeyPatch) -> None:
    from firmware_port import fs_backend
    from launcher.estimators import failsafe_task

    def missing() -> Any:
        raise RuntimeError("firmware_port: no host library installed and no C sources to build it")

    monkeypatch.setattr(fs_backend, "library", missing)
    with pytest.raises(ConfigError, match="C failsafe library is not available .*no host library"):
        failsafe_task(FailsafeConfig(implementation="c"))

    def broken() -> Any:
        import subprocess

        raise subprocess.CalledProcessError(1, ["cc"], stderr="src/fs_supervisor.c:1: error: expected ';'\nmore")

    monkeypatch.setattr(fs_backend, "library", broken)
    with pytest.raises(ConfigError, match="its build failed: src/fs_supervisor.c:1: error: expected ';'\\);"):
        failsafe_task(FailsafeConfig(implementation="c"))


def test_the_cli_flag_selects_the_cores_and_overrides_the_config(tmp_path: Any) -> None:
    from companion.runtime.config import RuntimeConfig
    from launcher import cli

    ap = cli.build_parser()
    assert ap.parse_args(["fly", "--failsafe-impl", "c"]).failsafe_impl == "c"
    assert ap.parse_args(["fly"]).failsafe_impl is None
    with pytest.raises(SystemExit) as exc:
        ap.parse_args(["fly", "--failsafe-impl", "fortran"])
    assert exc.value.code == 2
    conf = tmp_path / "c.toml"
    conf.write_text('[failsafe]\nimplementation = "c"\n')
    for impl, config, want in ((None, None, "python"), ("c", None, "c"), (None, str(conf), "c"),
                               ("python", str(conf), "python")):
        args = argparse.Namespace(failsafe="on", failsafe_impl=impl, config=config)
        cfg, kw = cli._failsafe(args, RuntimeConfig())
        assert kw["failsafe"].cores.name == want, (impl, config)
        assert cfg.companion.failsafe_hz == kw["failsafe"].cfg.rate_hz


# ------------------------------------------------------------------------------------------ closed loop
@pytest.fixture(scope="module")
def flights() -> dict[str, dict[str, Any]]:
    from fs_runtime_jobs import fly_both

    return fly_both(record=True)


def _transition(flight: dict[str, Any], to: str) -> float:
    return next(e["t_us"] for e in flight["report"]["timeline"] if e["to"] == to) * 1e-6


def _truth_at(flight: dict[str, Any], t_s: float) -> tuple[np.ndarray, np.ndarray]:
    i = min(int(np.searchsorted(flight["truth_t_us"], round(t_s * 1e6))), flight["truth_t_us"].size - 1)
    return flight["truth_pos_m"][i], flight["truth_vel_m_s"][i]


def _touchdown(flight: dict[str, Any]) -> tuple[float, float]:
    from fs_runtime_jobs import CUT_S

    t_us, _, detail = next(e for e in flight["vehicle_events"] if e[1] == "touchdown" and e[0] > CUT_S * 1e6)
    return t_us * 1e-6, float(detail.split()[1])


def test_the_c_failsafe_flies_the_uwb_cut_as_the_python_one(flights: dict[str, dict[str, Any]]) -> None:
    from fs_runtime_jobs import CUT_S

    py, c = flights["python"], flights["c"]
    assert (py["impl"], c["impl"]) == ("python", "c")
    for f in (py, c):  # the [P4] sequence, each flight on its own
        assert [(e["from"], e["to"]) for e in f["report"]["timeline"]] == [
            ("normal", "emergency_hover"), ("emergency_hover", "crash_landing"), ("crash_landing", "idle")]
        assert not f["crashed"]
        take_over = _transition(f, "emergency_hover")
        # uwb_timeout_s (0.1 s) after the last range (ranges at ~150 Hz: the last one up to 7 ms before the cut)
        assert CUT_S + 0.1 - 0.01 <= take_over <= CUT_S + 0.1 + TICK_S
        assert _transition(f, "crash_landing") - take_over == pytest.approx(2.0, abs=1e-6)
        _, v = _truth_at(f, take_over + 2.0)
        assert math.hypot(v[0], v[1]) <= 0.3  # the thesis' hover mean from rest ([P4] §4.11)
    # the same outcome within float32: take-over, hover end and landing at the same tick
    for to in ("emergency_hover", "crash_landing", "idle"):
        assert _transition(c, to) == pytest.approx(_transition(py, to), abs=1e-9), to
    t0 = _transition(py, "emergency_hover")
    (p_py, v_py), (p_c, v_c) = _truth_at(py, t0 + 2.0), _truth_at(c, t0 + 2.0)
    assert abs(math.hypot(*v_c[:2]) - math.hypot(*v_py[:2])) <= 1e-3  # residual speed 2 s after, m/s
    assert np.linalg.norm(p_c - p_py) <= 1e-3
    (td_py, imp_py), (td_c, imp_c) = _touchdown(py), _touchdown(c)
    assert td_c == pytest.approx(td_py, abs=0.01) and imp_c == pytest.approx(imp_py, abs=0.02)
    n = min(py["truth_t_us"].size, c["truth_t_us"].size)
    assert n > 400
    assert np.abs(c["truth_pos_m"][:n] - py["truth_pos_m"][:n]).max() <= 1e-3  # the whole trajectory, m


# ---------------------------------------------------------------------------------------------- replay
def _worst(rep: CoreReplay) -> tuple[float, int, float]:
    est = max(max(abs(getattr(a, f) - getattr(b, f)) - RTOL * abs(getattr(a, f)) for f in _EST_FIELDS)
              for a, b in rep.estimates)
    modes = sum(a.mode is not b.mode or a.controller is not b.controller
                or a.failed_propellers != b.failed_propellers for a, b in rep.supervisor)
    cmd = max(max(abs(a.collective_m_s2 - b.collective_m_s2) - RTOL * abs(a.collective_m_s2),
                  *(abs(x - y) - RTOL * abs(x) for x, y in zip(a.body_rate_rad_s, b.body_rate_rad_s, strict=True)))
              for a, b in rep.commands)
    return est, modes, cmd


def _check_detector_and_relaxed(rep: CoreReplay) -> None:
    """The GLR's decisions and best hypothesis identical, Λ within the detector port's float32 tolerance
    (test_fw_fs_glr.py); the relaxed hover's phase and case identical, thrusts within 2e-5 + 2e-5 relative."""
    for (a, b) in rep.detector:
        assert (a[0], a[1]) == (b[0], b[1])  # detected now, source
        assert abs(a[3] - b[3]) <= 2e-3 + 2e-3 * abs(a[3])  # Λ
        if a[3] > 1.0:
            assert a[2] == b[2]  # the best hypothesis
    for (ma, ca), (mb, cb) in rep.relaxed:
        assert ma.phase is mb.phase and ca.failed_set == cb.failed_set and ca.saturated == cb.saturated
        assert float(np.max(np.abs(ca.thrust_N - cb.thrust_N) - ATOL - RTOL * np.abs(ca.thrust_N))) <= 0.0


@pytest.mark.parametrize("source", ["python", "c"])
def test_the_recorded_core_log_replays_through_both_implementations(flights: dict[str, dict[str, Any]],
                                                                    source: str) -> None:
    from launcher.estimators import c_failsafe_cores

    calls = flights[source]["calls"]
    kinds = [c[0] for c in calls]
    assert kinds.count("propagate") > 5000 and kinds.count("apply_update") > 50
    assert kinds.count("emergency") > 1500 and kinds.count("supervisor") > 6000
    own = PYTHON_CORES if source == "python" else c_failsafe_cores()
    other = c_failsafe_cores() if source == "python" else PYTHON_CORES
    same = replay_core_log(calls, own)  # the log is complete: its own cores reproduce it bit for bit
    assert all(a == b for a, b in same.estimates) and all(a == b for a, b in same.commands)
    assert all(a == b for a, b in same.supervisor)
    rep = replay_core_log(calls, other)
    est, modes, cmd = _worst(rep)
    assert modes == 0  # the same mode, controller and propeller set at every tick
    assert est <= ATOL and cmd <= ATOL
    modes_seen = {a.mode for a, _ in rep.supervisor}
    assert {Mode.NORMAL, Mode.EMERGENCY_HOVER, Mode.CRASH_LANDING, Mode.IDLE} <= modes_seen
    assert len(rep.commands) == kinds.count("emergency") and len(rep.supervisor) == kinds.count("supervisor")
    assert len(rep.detector) == kinds.count("detector") > 5000  # the GLR ran in flight until the cut
    _check_detector_and_relaxed(rep)


def test_replay_with_the_cores_swapped_in_a_flight_uses_no_hidden_state() -> None:
    """Two estimators of one flight (created before and after ``attach``) stay separate in the log."""
    from companion.failsafe import LateralEstimatorParams, OffboardUpdate
    from companion.failsafe_runtime.cores import CoreRecorder

    rec = CoreRecorder()
    cores = rec.cores()
    a = cores.lateral_estimator(LateralEstimatorParams(dt_s=0.002, delay_steps=5))
    b = cores.lateral_estimator(replace(LateralEstimatorParams(dt_s=0.002, delay_steps=5), drag_1_s=0.3),
                                (0.01, 0.0, 0.0))
    b.reset(OffboardUpdate(0.5, -0.2, 0.05, 0.02, 0.3, 1.5))
    for k in range(40):
        a.propagate((0.1, 0.0, 0.0), (0.0, 0.0), 9.81)
        b.propagate((0.02, -0.01, 0.0), (0.1, -0.1), 9.81)
        if k % 10 == 9:
            b.apply_update(OffboardUpdate(0.4, -0.1, 0.04, 0.01, 0.3, 1.4), 3)
    rep = replay_core_log(rec.calls, PYTHON_CORES)
    assert len(rep.estimates) == 84
    assert all(x == y for x, y in rep.estimates)


@pytest.mark.slow
def test_the_c_detector_and_relaxed_hover_fly_the_p3_loss_as_the_python_ones() -> None:
    """``failsafe_hover_p6_imu`` (P3 Hummingbird at 2 m, P6 IMU noise), propeller 4 lost at 12 s: the C cores'
    GLR detector and relaxed hover against the Python ones (~25 s CPU for the two flights)."""
    from fs_runtime_jobs import P3_FAIL_S, fly_both_p3

    r = fly_both_p3()
    py, c = r["python"], r["c"]
    assert (py["detector"], c["detector"]) == ("GlrPropellerLossDetector", "GlrDetectorC")
    for f in (py, c):
        det = f["report"]["detections"]
        assert len(det) == 1 and det[0]["propellers"] == [3] and det[0]["source"] == "imu"
        assert P3_FAIL_S * 1e6 <= det[0]["t_us"] <= P3_FAIL_S * 1e6 + 30_000  # isolated within 30 ms
        assert [(e["from"], e["to"]) for e in f["report"]["timeline"]] == [("normal", "relaxed_hover")]
        assert not f["crashed"] and f["truth_pos_m"][:, 2].min() > 0.5  # no ground contact
    assert c["report"]["detections"][0]["t_us"] == py["report"]["detections"][0]["t_us"]  # the same sample
    assert c["report"]["detections"][0]["match_ratio"] == pytest.approx(py["report"]["detections"][0]["match_ratio"],
                                                                        rel=1e-3)
    assert _transition(c, "relaxed_hover") == _transition(py, "relaxed_hover")
    n = min(py["truth_t_us"].size, c["truth_t_us"].size)
    assert n > 600
    assert np.abs(c["truth_pos_m"][:n] - py["truth_pos_m"][:n]).max() <= 1e-3  # the relaxed hover, m
    from launcher.estimators import c_failsafe_cores

    for src, other in (("python", c_failsafe_cores()), ("c", PYTHON_CORES)):  # each core log through the other
        rep = replay_core_log(r[src]["calls"], other)
        assert len(rep.detector) > 15000 and len(rep.relaxed) > 3000
        assert sum(bool(a[0]) for a, _ in rep.detector) == 1  # the one detection, replayed
        _check_detector_and_relaxed(rep)
        assert all(a.mode is b.mode for a, b in rep.supervisor)
