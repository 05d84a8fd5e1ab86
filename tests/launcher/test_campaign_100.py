"""The 100-flight study of `uwb-companion campaign` (``slow``: about 30 CPU-minutes).

One hundred seeded hover flights (the bundled ``hover`` scenario, seeds 1..100), each stopped at 8 s simulated:
arming, lift-off at 1.5 s, the take-off climb to 1.5 m complete at 7.0 s, then one second of hover in AUTO.LOITER
before the offboard plan — the shortest flight that is still a take-off and a hover, with the estimator's
position error against the simulated truth and the tracking error of the hover. (A few seeds are still on the
ground at 8 s, waiting for a healthy estimate: counted, not hidden.)

1. A campaign on a two-worker LocalCluster finishes every run and writes its report; its terminal output is the
   progress bar only (no flight's events).
2. A second campaign into a fresh folder, where one worker process is SIGKILLed after half of the runs have
   finished, still finishes all 100 runs: the runs that were on the killed worker are rescheduled and counted.
3. Both reports' numbers equal a sequential run of the same seeds, bit for bit: every run flown one after the
   other in one separate process (no dask), started with the first campaign so that it flies alongside them.

docs/campaigns.md quotes the figures this test prints (run it with ``-s`` to see them).
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from launcher.campaign import SUMMARY_KEYS, parse_campaign, read_results, run_campaign, run_one

N_FLIGHTS = 100
SIM_S = 8.0  # take-off complete at 7.0 s, then 1 s of hover


def study(n: int = N_FLIGHTS, sim_s: float = SIM_S) -> dict[str, Any]:
    return {"campaign": {"name": "hover100", "scenarios": ["hover"], "first_seed": 1, "n_seeds": n},
            "run": {"duration_s": 30.0, "hover_s": 2.0, "max_sim_s": sim_s}, "dask": {"n_workers": 2}}


def _numbers(rec: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps({k: rec.get(k) for k in SUMMARY_KEYS}, sort_keys=True))


def _sequential(specs: tuple[Any, ...]) -> dict[str, dict[str, Any]]:
    """Every run flown one after the other in this process (no dask): run id -> its numbers."""
    return {spec.run_id: _numbers(run_one(spec)) for spec in specs}


def _quiet(err: str, name: str) -> list[str]:
    """The lines of a campaign's terminal output that are not its progress bar."""
    lines = [ln.strip() for chunk in err.split("\n") for ln in chunk.split("\r")]
    return [ln for ln in lines if ln and not ln.startswith(f"{name}:")]


def _say(capfd: pytest.CaptureFixture[str], text: str) -> None:
    with capfd.disabled():
        print(f"\n100-flight study: {text}", flush=True)


def fly_study(tmp_path: Path, capfd: pytest.CaptureFixture[str], n: int = N_FLIGHTS,
              sim_s: float = SIM_S) -> dict[str, Any]:
    """The three parts of the study; returns the figures (wall times, retried runs, the comparison)."""
    campaign = parse_campaign(study(n, sim_s), "hover100")
    assert len(campaign.runs) == n
    capfd.readouterr()
    # 3. (started first) the same seeds one after the other in one process of its own
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
    t_seq = time.perf_counter()
    seq_future = pool.submit(_sequential, campaign.runs)

    # 1. a plain two-worker campaign
    t0 = time.perf_counter()
    plain = run_campaign(campaign, tmp_path / "plain", progress=True)
    plain_wall = time.perf_counter() - t0
    out, err = capfd.readouterr()
    assert _quiet(err, campaign.name) == [] and out == ""   # the progress bar only
    assert plain["n_finished"] == n and plain["missing"] == [] and plain["stats"]["ran"] == n
    _say(capfd, f"2 workers: {n} runs in {plain_wall:.1f} s wall")

    # 2. the same campaign with one worker process killed half-way
    killed: list[int] = []

    def kill_a_busy_worker(rec: dict[str, Any], client: Any) -> None:
        if killed or len(read_results(tmp_path / "killed")) < n // 2:
            return
        busy = [addr for addr, keys in client.processing().items() if keys]
        assert busy, "no worker busy half-way"
        pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    t0 = time.perf_counter()
    hit = run_campaign(campaign, tmp_path / "killed", progress=False, on_result=kill_a_busy_worker)
    killed_wall = time.perf_counter() - t0
    out, err = capfd.readouterr()
    assert killed, "no worker was killed"
    _say(capfd, f"2 workers, one killed after {n // 2} runs: {hit['n_finished']} runs in {killed_wall:.1f} s wall, "
         f"{hit['stats']['retried_runs']} retried")
    assert hit["n_finished"] == n and hit["missing"] == [] and hit["stats"]["ran"] == n
    assert hit["stats"]["retried_runs"] >= 1 and sum(hit["attempts"].values()) >= 2
    recs = read_results(tmp_path / "killed")
    assert killed[0] not in {r["worker_pid"] for r in recs.values() if r.get("attempts", 1) > 1}
    assert len({r["worker_pid"] for r in recs.values()}) >= 3  # two workers, then the killed one's successor

    # every run flew its 8 s without a crash, an estimate compared against the truth; nearly every run took off
    # and hovered. Measured on seeds 1..100: 97 did; seeds 21 and 29 were still waiting on the ground for a
    # healthy estimate at 8 s (an outlier range taken in right after the initial fix, fixed since:
    # docs/estimation.md §5); seed 64 is still in its take-off climb when the 8 s are up.
    for r in recs.values():
        assert r["sim_s"] == pytest.approx(sim_s, abs=0.01) and not r["crashed"]
        assert r["outcome"] in ("offboard", "wait_estimate", "takeoff"), r["run_id"]
        assert r["estimation_error"]["n"] > 500
    flew = [r for r in recs.values() if r["outcome"] == "offboard"]  # the take-off completed, hovering
    assert len(flew) >= 0.9 * n
    for r in flew:
        assert all(0 < v < 0.1 for v in r["estimation_error"]["rms_m"]), r["run_id"]
        assert 0 < r["tracking_norm_rms_m"] < 0.1, r["run_id"]
    assert hit["crashes"] == 0 and hit["outcomes"].get("offboard", 0) == len(flew)
    assert hit["estimation_rms_m"]["z"]["p90"] < 0.1
    assert len(hit["worst_runs"]) == 5
    assert (tmp_path / "killed" / "report.png").stat().st_size > 10_000

    # 3. the sequential run: the same numbers, bit for bit
    seq = seq_future.result()
    seq_wall = time.perf_counter() - t_seq
    pool.shutdown()
    assert list(seq) == [spec.run_id for spec in campaign.runs]
    plain_same = all(_numbers(plain["runs"][k]) == v for k, v in seq.items())
    killed_same = all(_numbers(hit["runs"][k]) == v for k, v in seq.items())
    assert plain_same and killed_same
    assert plain["estimation_rms_m"] == hit["estimation_rms_m"]
    assert len({json.dumps(v["estimation_error"]) for v in seq.values()}) == n  # different seeds differ
    return {"flights": n, "sim_s": sim_s, "plain_wall_s": round(plain_wall, 1),
            "killed_wall_s": round(killed_wall, 1), "sequential_wall_s": round(seq_wall, 1),
            "killed_after": n // 2, "retried_runs": hit["stats"]["retried_runs"],
            "extra_attempts": hit["stats"]["extra_attempts"], "bit_for_bit": plain_same and killed_same,
            "rms_m_median": {ax: hit["estimation_rms_m"][ax]["median"] for ax in "xyz"},
            "rms_m_p90": {ax: hit["estimation_rms_m"][ax]["p90"] for ax in "xyz"},
            "tracking_norm_rms_m_max": max(r["tracking_norm_rms_m"] for r in flew), "outcomes": hit["outcomes"],
            "load_average": os.getloadavg()[0]}


@pytest.mark.slow
@pytest.mark.timeout(4 * 3600)
def test_hundred_hover_flights_on_two_workers_survive_a_killed_worker_bit_for_bit(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    figures = fly_study(tmp_path, capfd)
    _say(capfd, json.dumps(figures, sort_keys=True))
    assert figures["bit_for_bit"] and figures["retried_runs"] >= 1
