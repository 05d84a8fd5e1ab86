"""``uwb-companion fly`` exit paths: Ctrl-C (SIGINT) in the middle of a flight and the simulation raising both end
with a written, loadable flight log, the summary and a one-line reason, never a traceback."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.runtime.flightlog import load_log
from launcher.cli import main

pytestmark = [pytest.mark.integration]

CLI = [sys.executable, "-m", "launcher.cli"]


@pytest.mark.timeout(120)
def test_ctrl_c_during_a_flight_writes_the_log_and_says_so_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.Popen([*CLI, "fly", "--hover", "60", "--seed", "5", "--no-telemetry", "--no-plot",
                             "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    banner = proc.stdout.readline()
    assert "embedded SITL (lockstep)" in banner
    time.sleep(6.0)  # lockstep: well into the flight by now
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "Traceback" not in out
    reason_lines = [ln for ln in out.splitlines() if ln.startswith("uwb-companion: flight ")]
    assert len(reason_lines) == 1 and "stopped by SIGINT during " in reason_lines[0]
    stem = tmp_path / "companion_hover_seed5"
    log = load_log(stem.with_suffix(".npz"))
    assert log.meta["flight"]["reason"].startswith("stopped by SIGINT during ")
    assert log.est_loop_t_us.size > 100
    summary = json.loads(Path(f"{stem}_summary.json").read_text())
    assert summary["flight"]["reason"] == log.meta["flight"]["reason"]


@pytest.mark.timeout(120)
def test_the_simulation_raising_still_writes_the_log_and_one_line(tmp_path: Path, monkeypatch,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from sitl.runner import SitlInstance

    orig = SitlInstance.step
    steps = [0]

    def step(self) -> None:  # noqa: ANN001
        steps[0] += 1
        if steps[0] == 3000:  # 3 s into the run
            raise RuntimeError("injected SITL fault")
        orig(self)

    monkeypatch.setattr(SitlInstance, "step", step)
    code = main(["fly", "--hover", "20", "--seed", "5", "--no-telemetry", "--no-plot", "-q", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert code == 1 and "Traceback" not in out.err
    assert out.out.splitlines()[-1] == "uwb-companion: flight failed: run aborted: RuntimeError: injected SITL fault"
    log = load_log(tmp_path / "companion_hover_seed5.npz")
    assert log.meta["flight"]["reason"] == "run aborted: RuntimeError: injected SITL fault"
    assert log.est_loop_t_us.size > 100


@pytest.mark.timeout(60)
def test_a_taken_telemetry_port_is_one_clear_line_before_any_flight(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """A second `uwb-companion fly` beside a first one (or a zenoh router) finds the listen port taken: the run
    stops before it starts with exit code 3 and one line naming the endpoint, zenoh's reason and the way out; no
    traceback, no flight log of a flight that never was."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        cfg = tmp_path / "companion.toml"
        cfg.write_text(f'[telemetry]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
        out_dir = tmp_path / "out"
        code = main(["fly", "--config", str(cfg), "--no-plot", "-q", "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert code == 3
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("uwb-companion: cannot open the zenoh session")
    assert f"tcp/127.0.0.1:{port}" in lines[0] and "Address already in use" in lines[0] and "--no-telemetry" in lines[0]
    assert "Traceback" not in out + err and "run aborted" not in out + err and " at /" not in lines[0]
    assert not out_dir.exists()
