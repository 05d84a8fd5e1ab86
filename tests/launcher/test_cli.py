"""``uwb-companion``: help, one-line errors with exit status 2, and a short embedded flight that writes the
flight log, the plot and the summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.runtime.flightlog import load_log
from launcher.cli import main

CLI = [sys.executable, "-m", "launcher.cli"]


def test_help_lists_the_documented_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["fly", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--scenario", "--connect", "--seed", "--speed", "--duration", "--out", "--estimator",
                "--no-telemetry", "--link-cut"):
        assert opt in out
    assert "{python,c}" in out  # the Python reference and the firmware_port C99 EKF


@pytest.mark.parametrize(("argv", "message"), [
    (["fly", "--scenario", "no_such_scenario", "--no-telemetry"], "no_such_scenario"),
    (["fly", "--link-cut", "5", "--no-telemetry"], "--link-cut '5': expected START:DURATION in s"),
    (["fly", "--connect", "udp://1.2.3.4:5", "--no-telemetry"], "udp://1.2.3.4:5"),
])
def test_bad_arguments_exit_2_with_one_line(argv: list[str], message: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uwb-companion: ") and message in err and "\n" not in err


def test_an_unknown_estimator_backend_is_refused_by_argparse(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["fly", "--estimator", "fortran"])
    assert info.value.code == 2
    assert "invalid choice: 'fortran'" in capsys.readouterr().err


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_short_embedded_flight_prints_a_summary_and_writes_log_plot_and_json(tmp_path: Path) -> None:
    r = subprocess.run([*CLI, "fly", "--hover", "2", "--duration", "60", "--seed", "4", "--no-telemetry",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=110)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "embedded SITL (lockstep), scenario hover, seed 4" in out
    assert "flight: landed" in out and "estimation error vs truth (mm)" in out and "tracking error" in out
    assert "estimator      1000.0" in out  # the task table
    stem = tmp_path / "companion_hover_seed4"
    log = load_log(stem.with_suffix(".npz"))
    assert log.meta["run"]["seed"] == 4 and log.has_truth
    assert stem.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    summary = json.loads(Path(f"{stem}_summary.json").read_text())
    assert summary["flight"]["phase"] == "landed"
    assert max(summary["estimation_error"]["std_m"]) < 0.036
    assert summary["real_time_factor"] > 1.0 and summary["sim_s"] > 20


@pytest.mark.integration
@pytest.mark.timeout(180)
def test_a_crash_of_the_simulated_vehicle_is_reported_and_exits_1(tmp_path: Path) -> None:
    # propeller 4 off at 15 s on the P6-noise P3 scenario with the failsafe off (with it on, the propeller-loss
    # detector now catches the loss at this noise and the relaxed hover saves the vehicle): PX4 lands the wreck
    # and disarms ("landed"), but the simulated truth saw the impact; the CLI says so and fails
    r = subprocess.run([*CLI, "fly", "--scenario", "propeller_loss", "--no-telemetry", "-q", "--no-plot",
                        "--failsafe", "off", "--out", str(tmp_path)], capture_output=True, text=True, timeout=170)
    assert r.returncode == 1, r.stdout[-2000:] + r.stderr
    assert "simulated vehicle (truth):" in r.stdout
    assert "  t   15.000 s  fault_on: propeller_loss rotor 4" in r.stdout
    crash = [ln for ln in r.stdout.splitlines() if "CRASH: impact" in ln]
    assert len(crash) == 1 and 15.0 < float(crash[0].split()[1]) < 17.0
    summary = json.loads((tmp_path / "companion_propeller_loss_seed1_summary.json").read_text())
    kinds = [e["kind"] for e in summary["vehicle_events"]]
    assert kinds[:3] == ["liftoff", "fault_on", "crash"]
    log = load_log(tmp_path / "companion_propeller_loss_seed1.npz")
    texts = [e["text"] for e in log.events if e["source"] == "sitl"]
    assert "fault_on: propeller_loss rotor 4" in texts and any(t.startswith("crash: impact") for t in texts)
