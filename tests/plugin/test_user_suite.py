"""examples/user_suite — a user's suite on the plugin alone (no conftest) — runs green under pytest-xdist.

The whole suite (take-off/land over two seeds, a parameter, a mission, a condition-triggered GPS loss, the
propeller-loss failsafe and the estimation accuracy: two embedded companion flights) takes 29 s with two
workers on an idle two-core machine (47 s of CPU); on a machine shared with other runs (load 5-6) it took up
to 134 s, and 56 s inside a full run of this directory. Over the 60 s a default-run test may take, it is a
``slow`` study (``-m slow``); the default run has the plugin's own -n 2 session of ``docs/testing.md``'s example
(all three fixtures) and ``test_plugin_sessions.py``."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SUITE = ROOT / "examples" / "user_suite"


def _run(tmp_path: Path, *targets: str, timeout_s: float) -> tuple[int, dict[str, int], str]:
    p = subprocess.run([sys.executable, "-m", "pytest", *targets, "-n", "2", "-p", "no:randomly", "-v",
                        f"--basetemp={tmp_path / 'tmp'}"], capture_output=True, text=True, timeout=timeout_s,
                       cwd=ROOT)
    out = p.stdout + p.stderr
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|error|errors|skipped)", out)}
    return p.returncode, counts, out


def test_the_example_suite_has_no_conftest_and_is_not_collected_by_the_project_run() -> None:
    assert not list(SUITE.rglob("conftest.py"))
    assert sorted(p.name for p in SUITE.glob("test_*.py")) == [
        "test_estimation.py", "test_failsafe.py", "test_mission.py", "test_takeoff_land.py"]
    import tomllib

    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["testpaths"] == ["tests"]


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(900)
def test_the_whole_example_suite_passes_with_two_workers(tmp_path: Path) -> None:
    code, counts, out = _run(tmp_path, "examples/user_suite", timeout_s=880)
    assert code == 0 and counts == {"passed": 7}, out
    assert re.search(r"\[gw0\].* PASSED", out) and re.search(r"\[gw1\].* PASSED", out)
