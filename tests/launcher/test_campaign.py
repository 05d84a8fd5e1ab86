"""`uwb-companion campaign`: seeded Monte Carlo studies of embedded flights on dask.distributed.

The default-run test flies six short hover flights (4.5 s simulated each: arming, lift-off, climb) on a
two-worker LocalCluster, kills one worker process after the first result, and checks that every run still
finishes (the killed run rescheduled and counted), that the report's numbers equal a sequential in-process run
of the same seeds bit for bit, and that a rerun skips every finished run. The 100-flight study (two
campaigns, one with a worker killed half-way, and the sequential run) is tests/launcher/test_campaign_100.py,
behind ``slow``.
"""

from __future__ import annotations

import json
import os
import signal
import tomllib
from pathlib import Path
from typing import Any

import pytest

from launcher.campaign import SUMMARY_KEYS, CampaignError, load_campaign, parse_campaign, read_results, run_campaign, run_one
from launcher.cli import main

SIM_S = 4.5  # simulated seconds per flight of the default-run campaign (arm, lift-off at 1.5 s, climb)
EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "campaigns"


def _write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, key", [
    ("[run]\nhoverr = 2.0\n", "run.hoverr"),
    ("[campaign]\nseed = [1]\n", "campaign.seed"),
    ("[[variation]]\nname = 'a'\nfault = []\n", "variation[0].fault"),
    ("[dask]\nretry = 1\n", "dask.retry"),
    ("[runs]\n", "'runs'"),
])
def test_unknown_keys_are_refused_before_any_run(tmp_path: Path, text: str, key: str,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(CampaignError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_campaign(p)
    assert main(["campaign", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key.strip("'") in err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


@pytest.mark.parametrize("text, words", [
    ("[campaign]\nseeds = [1, 1]\n", "duplicates"),
    ("[campaign]\nseeds = [-1]\n", "integers >= 0"),
    ("[run]\nmax_sim_s = -1.0\n", "run.max_sim_s"),
    ("[run]\nfailsafe = 'maybe'\n", "run.failsafe"),
    ("[run]\nhover_s = 'long'\n", "wrong type"),
    ("[[variation]]\nname = 'x'\nfaults = [{t_s = 1.0, kind = 'no_such_fault'}]\n", "variation 'x'"),
    ("[[variation]]\nname = 'x'\nlink_cuts_s = [[1.0]]\n", "link_cuts_s"),
    ("[[variation]]\nname = 'x'\nfaults = ['uwb_off']\n", "faults entries are tables"),
    ("[[variation]]\nname = 'x'\nfaults = [{t_s = 1.0, kind = 'uwb_off', duraton_s = 2.0}]\n", "duraton_s"),
    ("[campaign]\nscenarios = ['hovr']\n", "unknown scenario 'hovr'"),
    ("[campaign]\nscenarios = ['no_such_dir/study.toml']\n", "no such file"),
    ("[campaign\n", "campaign file"),
])
def test_bad_campaign_files_get_one_line_errors(tmp_path: Path, text: str, words: str) -> None:
    with pytest.raises(CampaignError, match=words) as ei:
        load_campaign(_write(tmp_path, text))
    assert "\n" not in str(ei.value)


def test_plan_is_scenarios_x_variations_x_seeds(tmp_path: Path) -> None:
    p = _write(tmp_path, "[campaign]\nscenarios = ['hover']\nseeds = [4, 7]\n[[variation]]\nname = 'a'\n"
                         "[[variation]]\nname = 'cut'\nlink_cuts_s = [[10.0, 2.0]]\n")
    c = load_campaign(p)
    assert [r.run_id for r in c.runs] == ["hover/a/seed4", "hover/a/seed7", "hover/cut/seed4", "hover/cut/seed7"]
    assert c.runs[2].link_cuts_s == ((10.0, 2.0),)
    assert c.runs[3].replay_command().startswith("uwb-companion fly --scenario hover --seed 7")
    assert "--link-cut 10:2" in c.runs[3].replay_command()


def _numbers(rec: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps({k: rec.get(k) for k in SUMMARY_KEYS}, sort_keys=True))


def test_parallel_campaign_survives_a_killed_worker_matches_sequential_and_resumes(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    doc = tomllib.loads((EXAMPLES / "hover_smoke.toml").read_text())
    doc["run"]["max_sim_s"] = SIM_S  # shorter than the example's 6 s: keeps this test inside its time budget
    campaign = parse_campaign(doc, "hover_smoke")
    assert len(campaign.runs) == 6
    out = tmp_path / "out"
    killed: list[int] = []

    def kill_a_busy_worker(rec: dict[str, Any], client: Any) -> None:
        if killed:
            return
        busy = [addr for addr, keys in client.processing().items() if keys]
        assert busy, "no worker busy after the first result"
        pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    report = run_campaign(campaign, out, n_workers=2, progress=False, on_result=kill_a_busy_worker)
    assert killed
    assert "failsafe armed" not in capfd.readouterr().err  # no flight's events on the terminal (workers' stderr)
    assert report["n_finished"] == 6 and report["missing"] == []
    assert report["stats"]["ran"] == 6 and report["stats"]["skipped"] == 0
    assert report["stats"]["retried_runs"] >= 1          # the run on the killed worker was run again
    assert sum(report["attempts"].values()) >= 2
    recs = read_results(out)
    assert len({r["worker_pid"] for r in recs.values()}) >= 2
    assert killed[0] not in {r["worker_pid"] for r in recs.values() if r.get("attempts", 1) > 1}
    # every run flew: a take-off with an estimate compared against the truth
    for r in recs.values():
        assert r["sim_s"] == pytest.approx(SIM_S, abs=0.01) and not r["crashed"]
        assert r["estimation_error"]["n"] > 250
        assert all(0 < v < 0.1 for v in r["estimation_error"]["rms_m"])
    assert report["crashes"] == 0 and sum(report["outcomes"].values()) == 6
    assert len(report["estimation_rms_m"]["x"]["sorted"]) == 6
    assert (out / "report.png").stat().st_size > 10_000
    assert json.loads((out / "report.json").read_text())["runs"] == report["runs"]

    # the same seeds flown one after the other in this process: the same numbers, bit for bit
    for spec in campaign.runs:
        assert _numbers(run_one(spec)) == _numbers(report["runs"][spec.run_id]), spec.run_id
    seeds = {r["seed"] for r in recs.values()}
    assert seeds == {1, 2, 3, 4, 5, 6}
    assert len({json.dumps(r["estimation_error"]) for r in recs.values()}) == 6  # different seeds differ

    # a rerun skips every finished run (no cluster is started) and reports the same numbers
    lines_before = (out / "runs.jsonl").read_text()
    again = run_campaign(campaign, out, n_workers=2, progress=False)
    assert again["stats"]["skipped"] == 6 and again["stats"]["ran"] == 0
    assert again["stats"]["wall_s"] < 2.0
    assert again["runs"] == report["runs"]
    assert (out / "runs.jsonl").read_text() == lines_before


def test_a_torn_last_line_is_ignored_and_that_run_is_redone(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs.jsonl").write_text('{"run_id": "hover/nominal/seed1", "x": 1}\n{"run_id": "hover/nomi')
    assert list(read_results(out)) == ["hover/nominal/seed1"]


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.stem)
def test_example_campaigns_parse(path: Path) -> None:
    c = load_campaign(path)
    assert c.runs and len({r.run_id for r in c.runs}) == len(c.runs)


def test_an_unreachable_scheduler_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    import launcher.campaign as campaign_mod

    monkeypatch.setattr(campaign_mod, "SCHEDULER_TIMEOUT_S", 1.0)
    p = _write(tmp_path, "[campaign]\nseeds = [1]\n[run]\nmax_sim_s = 2.0\n")
    assert main(["campaign", str(p), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9",
                 "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--scheduler tcp://127.0.0.1:9: cannot connect" in err
    assert read_results(tmp_path / "out") == {}
    assert main(["campaign", str(p), "--workers", "0"]) == 2
