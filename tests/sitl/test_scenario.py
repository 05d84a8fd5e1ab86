"""Scenario files: every bundled one loads; bad files get one clear line naming key, value and expectation."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sitl.cli import main as cli_main
from sitl.scenario import ScenarioError, list_scenarios, load_scenario

GOOD = """
name = "t"
seed = 3
duration_s = 5.0
vehicle = "p6"
[uwb]
rate_hz = 200
[[faults]]
t_s = 1.0
kind = "uwb_dropout"
anchors = [0, 1]
duration_s = 0.5
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", list_scenarios())
def test_every_bundled_scenario_loads(name: str):
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.duration_s > 0 and len(sc.anchors) >= 4


def test_the_bundled_scenarios_cover_the_thesis_experiments():
    assert {"hover", "vertical_rectangle", "fast_rectangle", "anchor_dropout", "outlier_burst", "anchor_bias",
            "propeller_loss"} <= set(list_scenarios())
    fast = load_scenario("fast_rectangle").mission
    assert (fast.width_m, fast.height_m, fast.edge_long_s, fast.edge_short_s) == (4.0, 3.0, 2.2, 1.9)
    slow = load_scenario("vertical_rectangle").mission
    assert (slow.width_m, slow.height_m, slow.speed_m_s) == (3.5, 3.0, 1.0)


def test_a_good_file_and_overrides(tmp_path: Path):
    sc = load_scenario(_write(tmp_path, GOOD), {"seed": 9, "uwb": {"anchor_bias_m": [0.1, 0, 0, 0, 0]}})
    assert sc.seed == 9
    assert sc.anchors[0].bias_m == 0.1
    assert sc.faults[0].kind == "uwb_dropout" and sc.faults[0].t_us == 1_000_000
    assert sc.faults[0].duration_us == 500_000


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        (GOOD.replace('vehicle = "p6"\n', ""), ["vehicle is missing", "expected"]),
        (GOOD.replace("rate_hz = 200", 'rate_hz = "200 Hz"'), ["uwb.rate_hz", "'200 Hz'", "(Hz)"]),
        (GOOD.replace("rate_hz = 200", "rate_hz = -200"), ["uwb.rate_hz", "-200", "> 0", "(Hz)"]),
        (GOOD.replace("duration_s = 5.0", "duration = 5.0"), ["duration_s is missing"]),
        (GOOD.replace("rate_hz = 200", "rate_hz = 200\nrate_hzz = 3"), ["uwb.rate_hzz", "did you mean 'rate_hz'"]),
        (GOOD.replace('kind = "uwb_dropout"', 'kind = "meteor"'), ["faults[0].kind", "'meteor'", "one of"]),
        (GOOD.replace("anchors = [0, 1]", "anchors = [7]"), ["faults[0].anchors", "[7]", "anchor ids"]),
        (GOOD.replace('vehicle = "p6"', 'vehicle = "blimp"'), ["vehicle", "'blimp'", "p3, p6"]),
        (GOOD.replace("seed = 3", "seed = 1.5"), ["seed", "1.5", "an integer"]),
        (GOOD + "\n[initial]\nposition_m = [0, 0]\n", ["initial.position_m", "3 numbers", "(m)"]),
        ("name = 'x'\nseed = [", ["not valid TOML"]),
    ],
)
def test_bad_files_get_one_line_naming_key_value_and_expectation(tmp_path: Path, text: str, fragments: list[str]):
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message


def test_unknown_scenario_name_lists_the_bundled_ones():
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'.*hover"):
        load_scenario("nope")


def test_the_cli_reports_a_bad_file_in_one_line_and_exits_2(tmp_path: Path, capsys):
    path = _write(tmp_path, GOOD.replace("rate_hz = 200", "rate_hz = -1"))
    assert cli_main(["simulate", "--scenario", str(path), "--quiet", "--no-plot"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uwb-sitl: error: ") and "uwb.rate_hz = -1" in err and "\n" not in err


def test_the_cli_has_help():
    out = subprocess.run([sys.executable, "-m", "sitl", "simulate", "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert "--scenario" in out and "--seed" in out and "--plot" in out
