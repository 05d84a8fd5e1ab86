"""``uwb-companion campaign CAMPAIGN.toml``: a seeded Monte Carlo study of embedded flights on dask.distributed.

A campaign is scenarios x fault variations x seeds; every combination is one **run**: the embedded lockstep
flight of `launcher.embedded` (the same `embedded_scenario` / `runtime_config_for` / `fly_embedded` that
``uwb-companion fly`` uses), bit-reproducible for its seed, reduced to the numbers of its run summary
(`companion.runtime.summary.summarize`: estimation error per axis, the flight's outcome, the failsafe's
transitions, whether the simulated vehicle crashed).

The runs are submitted to a dask.distributed cluster — a `LocalCluster` with one single-threaded worker process
per core by default, or an existing scheduler — with ``retries=`` for runs that raise; a run whose worker
process dies is rescheduled by the scheduler onto another worker. Every finished run is appended as one JSON
line to ``OUT/runs.jsonl`` as soon as it arrives (resumable: a rerun skips the runs already there); at the end
``OUT/report.json`` and ``OUT/report.png`` aggregate all runs (error CDFs per axis, outcomes, failsafe
transitions, crashes, the worst runs with their seeds). docs/campaigns.md describes the campaign file.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

__all__ = ["CampaignError", "RunSpec", "Campaign", "load_campaign", "parse_campaign", "run_one",
           "run_campaign", "read_results", "build_report", "RESULTS_NAME", "SUMMARY_KEYS"]

RESULTS_NAME = "runs.jsonl"
SCHEDULER_TIMEOUT_S = 10.0  #: connecting to an existing scheduler (--scheduler) gives up after this
#: the keys of a run record that are the flight's numbers (bit-reproducible); the rest is bookkeeping
SUMMARY_KEYS = ("outcome", "reason", "crashed", "sim_s", "estimation_error", "within_3sigma",
                "tracking_norm_rms_m", "failsafe_transitions", "vehicle_events", "fault_truth",
                "failsafe_detections", "failsafe_detector_on", "contact_speed_m_s", "settle_s", "end_position_m")

#: after the companion's flight ends with the motors cut by its failsafe (IDLE, MOTORS_OFF) while the vehicle is
#: still in the air (the [P4] crash landing cuts them when its timer, not the floor, says landed), the simulated
#: vehicle is flown on alone until it rests on the floor, for at most this long: its contact speed decides the crash
SETTLE_MAX_S = 5.0
_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: the worker processes of our LocalCluster: no statistical profiler (it samples the task thread's stack every
#: 10 ms and holds the GIL doing so: a lockstep flight ran 3-4x slower with it)
_WORKER_ENV = {**_THREAD_ENV, "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"}


class CampaignError(ValueError):
    """A bad campaign file or option (one line, names the key)."""


# -- the campaign file --------------------------------------------------------------------------------------

_KEYS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "campaign": {"name": str, "scenarios": list, "seeds": list, "first_seed": int, "n_seeds": int},
    "run": {"duration_s": (int, float), "hover_s": (int, float), "max_sim_s": (int, float), "laps": int,
            "estimator": str, "failsafe": str},
    "dask": {"retries": int, "n_workers": int},
}
_VARIATION_KEYS: dict[str, type | tuple[type, ...]] = {"name": str, "faults": list, "link_cuts_s": list,
                                                       "scenario": dict, "failsafe": dict}
#: scenario keys a variation's ``scenario`` table may not set: the campaign sets them (seed, duration, faults)
_RESERVED_SCENARIO_KEYS = ("seed", "duration_s", "faults")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: plain data (it travels to the worker)."""

    run_id: str
    scenario: str
    variation: str
    seed: int
    faults: tuple[dict[str, Any], ...] = ()
    link_cuts_s: tuple[tuple[float, float], ...] = ()
    duration_s: float | None = None
    hover_s: float | None = None
    max_sim_s: float | None = None
    laps: int | None = None
    estimator: str = "python"
    failsafe: bool = True
    #: the variation's ``scenario`` table, merged over the scenario file's tables (validated by its parser)
    scenario_overrides: dict[str, Any] = field(default_factory=dict)
    #: the variation's ``failsafe`` table: keys of the companion configuration's [failsafe] table over the defaults
    failsafe_overrides: dict[str, Any] = field(default_factory=dict)

    def replay_command(self) -> str:
        """The ``uwb-companion fly`` command of the same scenario and seed (see docs/campaigns.md for what it
        does not carry over: a variation's faults, scenario and failsafe tables, and ``max_sim_s``)."""
        parts = ["uwb-companion fly", f"--scenario {self.scenario}", f"--seed {self.seed}"]
        if self.duration_s is not None:
            parts.append(f"--duration {self.duration_s:g}")
        if self.hover_s is not None:
            parts.append(f"--hover {self.hover_s:g}")
        if self.laps is not None:
            parts.append(f"--laps {self.laps}")
        parts += [f"--link-cut {a:g}:{d:g}" for a, d in self.link_cuts_s]
        if self.estimator != "python":
            parts.append(f"--estimator {self.estimator}")
        if not self.failsafe:
            parts.append("--failsafe off")
        return " ".join(parts)


@dataclass(frozen=True)
class Campaign:
    name: str
    runs: tuple[RunSpec, ...]
    retries: int = 2
    n_workers: int | None = None
    source: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file (every run's scenario is loaded, so a bad fault fails here)."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise CampaignError(f"campaign file {p}: not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise CampaignError(f"campaign file {p}: {' '.join(str(err).split())}") from None
    return parse_campaign(doc, str(p))


def _check(table: Any, where: str, keys: dict[str, type | tuple[type, ...]], src: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise CampaignError(f"{src}: [{where}] must be a table")
    for k, v in table.items():
        if k not in keys:
            raise CampaignError(f"{src}: unknown key '{where}.{k}' (known: {', '.join(keys)})")
        t = keys[k]
        if isinstance(v, bool) or not isinstance(v, t):
            raise CampaignError(f"{src}: '{where}.{k}' has the wrong type ({type(v).__name__})")
    return table


def parse_campaign(doc: dict[str, Any], source: str = "<campaign>") -> Campaign:
    """A `Campaign` from a parsed TOML document; unknown keys are refused (one line naming the key)."""
    from sitl.scenario import ScenarioError

    for k in doc:
        if k not in (*_KEYS, "variation"):
            raise CampaignError(f"{source}: unknown key '{k}' (known: campaign, run, variation, dask)")
    camp = _check(doc.get("campaign", {}), "campaign", _KEYS["campaign"], source)
    run = _check(doc.get("run", {}), "run", _KEYS["run"], source)
    dsk = _check(doc.get("dask", {}), "dask", _KEYS["dask"], source)
    variations = doc.get("variation", [{"name": "nominal"}])
    if not isinstance(variations, list) or not variations:
        raise CampaignError(f"{source}: [[variation]] must be an array of tables")
    vars_ = [_check(v, f"variation[{i}]", _VARIATION_KEYS, source) for i, v in enumerate(variations)]
    scenarios = camp.get("scenarios", ["hover"])
    if not scenarios or not all(isinstance(s, str) and s for s in scenarios):
        raise CampaignError(f"{source}: 'campaign.scenarios' must be a non-empty list of scenario names or paths")
    if "seeds" in camp and ("first_seed" in camp or "n_seeds" in camp):
        raise CampaignError(f"{source}: give 'campaign.seeds' or 'campaign.first_seed'/'n_seeds', not both")
    if "seeds" in camp:
        seeds = camp["seeds"]
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
            raise CampaignError(f"{source}: 'campaign.seeds' must be a non-empty list of integers >= 0")
    else:
        first, n = camp.get("first_seed", 1), camp.get("n_seeds", 1)
        if first < 0 or n < 1:
            raise CampaignError(f"{source}: 'campaign.first_seed' must be >= 0 and 'campaign.n_seeds' >= 1")
        seeds = list(range(first, first + n))
    if len(set(seeds)) != len(seeds):
        raise CampaignError(f"{source}: 'campaign.seeds' has duplicates")
    for k in ("duration_s", "hover_s", "max_sim_s"):
        if k in run and not (math.isfinite(run[k]) and run[k] > 0):
            raise CampaignError(f"{source}: 'run.{k}' must be > 0")
    if run.get("failsafe", "on") not in ("on", "off"):
        raise CampaignError(f"{source}: 'run.failsafe' must be \"on\" or \"off\"")
    from companion.runtime.config import ESTIMATOR_BACKENDS

    if run.get("estimator", "python") not in ESTIMATOR_BACKENDS:
        raise CampaignError(f"{source}: 'run.estimator' must be one of {', '.join(ESTIMATOR_BACKENDS)}")
    if dsk.get("retries", 2) < 0 or dsk.get("n_workers", 1) < 1:
        raise CampaignError(f"{source}: 'dask.retries' must be >= 0 and 'dask.n_workers' >= 1")
    names = [str(v.get("name", f"v{i}")) for i, v in enumerate(vars_)]
    if len(set(names)) != len(names):
        raise CampaignError(f"{source}: variation names must be unique")
    runs: list[RunSpec] = []
    for scen in scenarios:
        for name, var in zip(names, vars_, strict=True):
            cuts = []
            for c in var.get("link_cuts_s", []):
                if not (isinstance(c, list) and len(c) == 2 and all(isinstance(x, int | float) for x in c)
                        and c[0] >= 0 and c[1] > 0):
                    raise CampaignError(f"{source}: variation '{name}': link_cuts_s entries are [start_s, "
                                        "duration_s] with start >= 0, duration > 0")
                cuts.append((float(c[0]), float(c[1])))
            if not all(isinstance(f, dict) for f in var.get("faults", [])):
                raise CampaignError(f"{source}: variation '{name}': faults entries are tables such as "
                                    "{ t_s = 14.0, kind = \"uwb_off\", duration_s = 2.0 }")
            faults = tuple(dict(f) for f in var.get("faults", []))
            scen_ov = var.get("scenario", {})
            for k in _RESERVED_SCENARIO_KEYS:
                if k in scen_ov:
                    hint = "the variation's 'faults'" if k == "faults" else "the [campaign] and [run] keys"
                    raise CampaignError(f"{source}: variation '{name}': 'scenario.{k}' is set by the campaign "
                                        f"(use {hint})")
            for seed in seeds:
                spec = RunSpec(f"{Path(scen).stem}/{name}/seed{seed}", scen, name, int(seed), faults,
                               tuple(cuts), run.get("duration_s"), run.get("hover_s"), run.get("max_sim_s"),
                               run.get("laps"), run.get("estimator", "python"), run.get("failsafe", "on") == "on",
                               scen_ov, var.get("failsafe", {}))
                runs.append(spec)
            try:  # validate the scenario with this variation's faults once, before any run starts
                scenario = _scenario(runs[-1])
                _failsafe_config(runs[-1], scenario)
            except (ScenarioError, ValueError) as err:
                raise CampaignError(f"{source}: scenario {scen!r}, variation '{name}': "
                                    f"{str(err).splitlines()[0]}") from None
    return Campaign(str(camp.get("name", Path(source).stem)), tuple(runs), int(dsk.get("retries", 2)),
                    dsk.get("n_workers"), source)


# -- one run ------------------------------------------------------------------------------------------------

def _scenario(spec: RunSpec) -> Any:
    from launcher.embedded import embedded_scenario

    overrides: dict[str, Any] = dict(spec.scenario_overrides)
    if spec.faults:
        overrides["faults"] = [dict(f) for f in spec.faults]
    return embedded_scenario(spec.scenario, seed=spec.seed, duration_s=spec.duration_s, overrides=overrides)


def _failsafe_config(spec: RunSpec, scenario: Any) -> Any:
    """The failsafe's configuration of a run: the defaults for the scenario's airframe, the variation's table over
    them (checked as the [failsafe] table of a companion configuration file)."""
    from companion.failsafe_runtime.config import failsafe_config_from_mapping
    from launcher.embedded import failsafe_config_for

    fs = failsafe_config_for(scenario)
    if spec.failsafe_overrides:
        fs = failsafe_config_from_mapping(spec.failsafe_overrides, base=fs, where="failsafe")
    return fs


def _finite(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


#: the loggers a flight reports its events to (the companion's run log, the failsafe, the simulated vehicle)
_FLIGHT_LOGGERS = ("companion", "sitl", "launcher")


@contextlib.contextmanager
def _quiet_flight() -> Any:
    """No flight event reaches the terminal through Python's last-resort handler while a run flies.

    A flight's events (e.g. the failsafe's "failsafe armed ..." warning, one per flight) are kept in its record
    and flight log; unconfigured, `logging` prints every WARNING to stderr (``logging.lastResort``), dozens of
    lines in a campaign's output. A `NullHandler` on the flight's loggers stops only that fallback: a handler
    the user (or pytest's caplog) configured still receives every record.
    """
    null = logging.NullHandler()
    loggers = [logging.getLogger(n) for n in _FLIGHT_LOGGERS]
    for lg in loggers:
        lg.addHandler(null)
    try:
        yield
    finally:
        for lg in loggers:
            lg.removeHandler(null)


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Fly one run (embedded, lockstep) and return its record: plain JSON-able data (quiet: see _quiet_flight)."""
    with _quiet_flight():
        return _run_one(spec)


def _run_one(spec: RunSpec) -> dict[str, Any]:
    for k, v in _THREAD_ENV.items():
        os.environ.setdefault(k, v)
    from companion.runtime.config import CompanionConfig, RuntimeConfig
    from companion.runtime.flightlog import CompanionLog, FlightRecorder
    from companion.runtime.summary import summarize
    from launcher.embedded import fly_embedded, runtime_config_for

    scenario = _scenario(spec)
    base = RuntimeConfig(companion=CompanionConfig(telemetry=False, estimator=spec.estimator))
    cfg = runtime_config_for(scenario, base, hover_s=spec.hover_s, laps=spec.laps)
    kw: dict[str, Any] = {}
    if spec.failsafe:
        from launcher.estimators import failsafe_task

        fs = _failsafe_config(spec, scenario)
        if fs.enabled:
            cfg = replace(cfg, companion=replace(cfg.companion, failsafe_hz=fs.rate_hz))
            kw["failsafe"] = failsafe_task(fs)  # the cores of [failsafe] implementation (python or c)
    from sitl.runner import SitlInstance

    recorder = FlightRecorder()
    sitl = SitlInstance(scenario)
    res = fly_embedded(scenario, cfg, recorder=recorder, link_cuts_s=spec.link_cuts_s, max_sim_s=spec.max_sim_s,
                       companion_kwargs=kw, sitl=sitl)
    arrays = recorder.arrays()
    log = CompanionLog({**recorder.meta, "events": recorder.events}, arrays)
    summary = summarize(log)
    out = res.report.outcome
    est = summary.estimation
    fs_report = kw["failsafe"].report() if kw else {"timeline": [], "detections": []}
    timeline = fs_report["timeline"]
    settle_s = 0.0
    if timeline and timeline[-1]["to"] in ("idle", "motors_off"):
        settle_s = fly_to_rest(sitl, SETTLE_MAX_S)
    events = [(e.t_us, e.kind, e.detail) for e in sitl.vehicle.events]
    rec = {
        "run_id": spec.run_id, "scenario": spec.scenario, "variation": spec.variation, "seed": spec.seed,
        "outcome": out.phase.value if out is not None else None, "reason": out.reason if out is not None else "",
        "crashed": any(k == "crash" for _, k, _ in events), "sim_s": res.sim_s, "settle_s": settle_s,
        "estimation_error": est.as_dict() if est is not None and est.n else None,
        "within_3sigma": list(summary.within_3sigma) if summary.within_3sigma else None,
        "tracking_norm_rms_m": summary.tracking_norm_rms_m,
        "failsafe_transitions": [{"t_us": e["t_us"], "from": e["from"], "to": e["to"], "reason": e["reason"]}
                                 for e in timeline],
        "vehicle_events": [[t, k, d] for t, k, d in events],
        "fault_truth": fault_truth(events, arrays),
        "failsafe_detections": [{"t_us": int(d["t_us"]), "propellers": [int(i) + 1 for i in d["propellers"]]}
                                for d in fs_report["detections"]],
        # the propeller-loss detector still on after its noise check at rest (None: no failsafe task)
        "failsafe_detector_on": fs_report.get("detector_on"),
        "contact_speed_m_s": contact_speed_m_s(events),
        "end_position_m": [float(x) for x in sitl.vehicle.quad.kinematics()[0]],  # where it rests (or flies)
        "wall_s": res.wall_s, "worker_pid": os.getpid(),
        "replay": spec.replay_command(),
    }
    return _finite(rec)


def fly_to_rest(sitl: Any, max_s: float) -> float:
    """Step the vehicle (physics and flight stack, no companion) while it is airborne, at most ``max_s``
    simulated seconds; returns the simulated seconds stepped (0 when it already rests or crashed)."""
    events = sitl.vehicle.events  # the vehicle's own record: liftoff, touchdown, crash (appended as they happen)
    t0 = sitl.now_us
    end_us = t0 + round(max_s * 1e6)
    while _airborne(events) and sitl.now_us < end_us:
        sitl.step()
    return (sitl.now_us - t0) * 1e-6


def _airborne(events: Any) -> bool:
    """Whether the vehicle's last ground-contact event is a lift-off (no contact event yet: at rest)."""
    for e in reversed(events):
        if e.kind in ("liftoff", "touchdown", "crash"):
            return bool(e.kind == "liftoff")
    return False


def fault_truth(vehicle_events: Any, arrays: dict[str, Any]) -> list[dict[str, Any]]:
    """The simulated truth when each fault came on: its time and text, the height above the floor, the horizontal
    speed and the position (the 200 Hz truth sample at or just before the fault), and the lowest height from the
    fault to the next ground contact or the log's end (``min_height_m``: how far a recovery fell). None without
    truth samples."""
    import numpy as np

    t = arrays["truth_t_us"]
    out = []
    for t_us, kind, detail in vehicle_events:
        if kind != "fault_on":
            continue
        rec: dict[str, Any] = {"t_us": int(t_us), "fault": str(detail), "height_m": None, "speed_h_m_s": None,
                               "position_m": None, "min_height_m": None}
        i = int(np.searchsorted(t, t_us, side="right")) - 1
        if 0 <= i < len(t):
            p, v = arrays["truth_pos_m"][i], arrays["truth_vel_m_s"][i]
            rec["height_m"] = float(p[2])
            rec["speed_h_m_s"] = float(math.hypot(float(v[0]), float(v[1])))
            rec["position_m"] = [float(x) for x in p]
            contact = min((tc for tc, k, _ in vehicle_events if k in ("touchdown", "crash") and tc > t_us),
                          default=None)
            stop = len(t) if contact is None else int(np.searchsorted(t, contact, side="left"))
            rec["min_height_m"] = float(np.min(arrays["truth_pos_m"][i:max(stop, i + 1), 2]))
        out.append(rec)
    return out


def contact_speed_m_s(vehicle_events: Any) -> float | None:
    """The largest vertical speed of the vehicle's ground contacts (touchdown or crash; None without one)."""
    from sitl.runner import impact_speed_m_s

    speeds = [v for _t, kind, detail in vehicle_events if kind in ("touchdown", "crash")
              and not math.isnan(v := impact_speed_m_s(detail))]
    return max(speeds) if speeds else None


# -- results file -------------------------------------------------------------------------------------------

def read_results(out_dir: str | Path) -> dict[str, dict[str, Any]]:
    """The finished runs in ``OUT/runs.jsonl`` by run id (a torn last line, from a killed client, is ignored)."""
    p = Path(out_dir) / RESULTS_NAME
    done: dict[str, dict[str, Any]] = {}
    if not p.exists():
        return done
    for line in p.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and "run_id" in rec:
            done[rec["run_id"]] = rec
    return done


def _append(out_dir: Path, rec: dict[str, Any]) -> None:
    with open(out_dir / RESULTS_NAME, "a") as fh:
        fh.write(json.dumps(rec, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


# -- the cluster --------------------------------------------------------------------------------------------

def _attempts_on_scheduler(dask_scheduler: Any, keys: list[str], retries: int) -> dict[str, int]:
    """Attempts per task: 1 + worker deaths while it ran (``suspicious``) + retries spent on exceptions."""
    out = {}
    for k in keys:
        ts = dask_scheduler.tasks.get(k)
        if ts is not None:
            out[k] = 1 + int(ts.suspicious) + max(0, retries - int(ts.retries or 0))
    return out


def run_campaign(campaign: Campaign, out_dir: str | Path, *, scheduler: str | None = None,
                 n_workers: int | None = None, client: Any = None, progress: bool = True,
                 on_result: Callable[[dict[str, Any], Any], None] | None = None) -> dict[str, Any]:
    """Run every unfinished run of ``campaign`` on dask, append each record as it finishes, write the report.

    ``client``: an existing `distributed.Client`; else ``scheduler`` (an address) or a fresh `LocalCluster` of
    ``n_workers`` single-threaded processes (default: the campaign's, else one per core).
    ``on_result(record, client)`` is called on the client for each finished run (tests kill workers from it).
    Returns the report (also written to ``OUT/report.json`` and ``OUT/report.png``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done = read_results(out)
    todo = [r for r in campaign.runs if r.run_id not in done]
    stats = {"skipped": len(campaign.runs) - len(todo), "ran": 0, "retried_runs": 0, "extra_attempts": 0}
    wall0 = time.perf_counter()
    if todo:
        own: list[Any] = []
        try:
            if client is None:
                from distributed import Client, LocalCluster

                if scheduler:
                    try:
                        client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
                    except (OSError, TimeoutError, ValueError) as err:
                        raise CampaignError(f"--scheduler {scheduler}: cannot connect "
                                            f"({' '.join(str(err).split()) or type(err).__name__})") from None
                else:
                    n = n_workers or campaign.n_workers or os.cpu_count() or 1
                    # quiet: no dashboard, and its HTTP server on a free port (two clusters at once would
                    # warn about 8787); only CRITICAL log lines (a worker's heartbeat failing while the
                    # cluster shuts down is logged as an ERROR; a run's own failure reaches us as its result)
                    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=None, env=dict(_WORKER_ENV),
                                           silence_logs=logging.CRITICAL,
                                           scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"})
                    own.append(cluster)
                    client = Client(cluster)
                own.insert(0, client)
            _submit_all(campaign, todo, out, client, stats, progress, on_result)
        finally:
            for o in own:
                o.close()
    stats["wall_s"] = time.perf_counter() - wall0
    report = build_report(campaign, read_results(out), stats)
    (out / "report.json").write_text(json.dumps(report, indent=1, sort_keys=True))
    plot_report(report, out / "report.png")
    return report


def _submit_all(campaign: Campaign, todo: list[RunSpec], out: Path, client: Any, stats: dict[str, Any],
                progress: bool, on_result: Callable[[dict[str, Any], Any], None] | None) -> None:
    from distributed import as_completed
    from tqdm import tqdm

    futures = {client.submit(run_one, spec, key=f"campaign-{campaign.name}-{spec.run_id}", pure=False,
                             retries=campaign.retries): spec for spec in todo}
    bar = tqdm(total=len(campaign.runs), initial=len(campaign.runs) - len(todo), unit="run", file=sys.stderr,
               disable=not progress, desc=campaign.name)
    try:
        for fut in as_completed(futures):
            rec = fut.result()
            try:
                att = client.run_on_scheduler(_attempts_on_scheduler, keys=[fut.key],
                                              retries=campaign.retries).get(fut.key, 1)
            except Exception:  # noqa: BLE001 - bookkeeping only (a scheduler without the task state)
                att = 1
            rec["attempts"] = att
            if att > 1:
                stats["retried_runs"] += 1
                stats["extra_attempts"] += att - 1
            _append(out, rec)
            stats["ran"] += 1
            bar.update(1)
            if on_result is not None:
                on_result(rec, client)
            del futures[fut]
    finally:
        bar.close()
        for fut in futures:
            fut.cancel()


# -- the report ---------------------------------------------------------------------------------------------

def _norm_rms(rec: dict[str, Any]) -> float:
    e = rec.get("estimation_error")
    if not e or any(v is None for v in e["rms_m"]):
        return math.inf
    return math.sqrt(sum(v * v for v in e["rms_m"]))


def build_report(campaign: Campaign, results: dict[str, dict[str, Any]], stats: dict[str, Any] | None = None,
                 n_worst: int = 5) -> dict[str, Any]:
    """The aggregate of the campaign's runs (in the campaign's order, whatever order they finished in)."""
    recs = [results[r.run_id] for r in campaign.runs if r.run_id in results]
    missing = [r.run_id for r in campaign.runs if r.run_id not in results]
    rms = {ax: sorted(rec["estimation_error"]["rms_m"][i] for rec in recs
                      if rec.get("estimation_error") and rec["estimation_error"]["rms_m"][i] is not None)
           for i, ax in enumerate("xyz")}
    fs_final = Counter(rec["failsafe_transitions"][-1]["to"] if rec["failsafe_transitions"] else "normal"
                       for rec in recs)
    worst = sorted(recs, key=lambda r: (not r["crashed"], -_norm_rms(r), r["run_id"]))[:n_worst]
    return {
        "campaign": campaign.name, "source": campaign.source, "n_runs": len(campaign.runs),
        "n_finished": len(recs), "missing": missing,
        "crashes": sum(1 for r in recs if r["crashed"]),
        "outcomes": dict(sorted(Counter(str(r["outcome"]) for r in recs).items())),
        "failsafe_final_state": dict(sorted(fs_final.items())),
        "failsafe_runs_with_transitions": sum(1 for r in recs if r["failsafe_transitions"]),
        "estimation_rms_m": {ax: {"median": _q(v, 0.5), "p90": _q(v, 0.9), "max": v[-1] if v else None,
                                  "sorted": v} for ax, v in rms.items()},
        "worst_runs": [{"run_id": r["run_id"], "seed": r["seed"], "scenario": r["scenario"],
                        "variation": r["variation"], "crashed": r["crashed"], "outcome": r["outcome"],
                        "estimation_norm_rms_m": _finite(_norm_rms(r)), "replay": r["replay"]} for r in worst],
        "runs": {r["run_id"]: {k: r.get(k) for k in SUMMARY_KEYS} for r in recs},
        "attempts": {r["run_id"]: r.get("attempts", 1) for r in recs if r.get("attempts", 1) > 1},
        "stats": stats or {},
    }


def _q(v: list[float], q: float) -> float | None:
    if not v:
        return None
    import numpy as np

    return float(np.quantile(np.asarray(v), q))


def plot_report(report: dict[str, Any], path: str | Path) -> Path:
    """PNG: CDF across runs of the per-axis RMS estimation error; outcomes and failsafe final states."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = Path(path)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    for axn, c in zip("xyz", ("tab:red", "tab:green", "tab:purple"), strict=True):
        v = report["estimation_rms_m"][axn]["sorted"]
        if v:
            ax.step([1000 * x for x in v], [(i + 1) / len(v) for i in range(len(v))], where="post", color=c,
                    label=f"{axn} (median {1000 * report['estimation_rms_m'][axn]['median']:.1f} mm)")
    ax.set_xlabel("RMS estimation error of a run (mm)")
    ax.set_ylabel("fraction of runs")
    ax.set_title("estimation error CDF per axis")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    for ax, key, title in ((axes[1], "outcomes", "flight outcome"),
                           (axes[2], "failsafe_final_state", "failsafe final state")):
        items = report[key]
        ax.bar(list(items), list(items.values()), color="tab:blue")
        ax.set_title(title)
        ax.set_ylabel("runs")
        ax.tick_params(axis="x", rotation=20)
    worst = report["worst_runs"][:3]
    fig.suptitle(f"campaign {report['campaign']}: {report['n_finished']}/{report['n_runs']} runs, "
                 f"{report['crashes']} crash(es); worst: "
                 + ", ".join(f"{w['run_id']}" for w in worst), fontsize=10)
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p


def summary_text(report: dict[str, Any]) -> str:
    lines = [f"campaign {report['campaign']}: {report['n_finished']}/{report['n_runs']} runs finished "
             f"({report['stats'].get('skipped', 0)} skipped as already done, {report['stats'].get('ran', 0)} run, "
             f"{report['stats'].get('retried_runs', 0)} retried), {report['crashes']} crash(es)",
             "outcomes: " + ", ".join(f"{k} {v}" for k, v in report["outcomes"].items()),
             "failsafe final state: " + ", ".join(f"{k} {v}" for k, v in report["failsafe_final_state"].items())]
    for ax, s in report["estimation_rms_m"].items():
        if s["median"] is not None:
            lines.append(f"RMS estimation error {ax}: median {1000 * s['median']:.1f} mm, p90 "
                         f"{1000 * s['p90']:.1f} mm, max {1000 * s['max']:.1f} mm")
    lines.append("worst runs:")
    for w in report["worst_runs"]:
        e = w["estimation_norm_rms_m"]
        err = "-" if e is None else f"{1000 * e:.1f} mm"
        lines.append(f"  {w['run_id']}: {w['outcome']}{' CRASH' if w['crashed'] else ''}, |e| RMS {err}"
                     f" — {w['replay']}")
    return "\n".join(lines)


def main_campaign(path: str, out_dir: str, scheduler: str | None, n_workers: int | None, quiet: bool) -> int:
    """The ``campaign`` subcommand: exit 0 when every run finished, 1 otherwise."""
    if n_workers is not None and n_workers < 1:
        raise CampaignError(f"--workers {n_workers}: must be >= 1")
    campaign = load_campaign(path)
    report = run_campaign(campaign, out_dir, scheduler=scheduler, n_workers=n_workers, progress=not quiet)
    print(summary_text(report))
    print(f"results {Path(out_dir) / RESULTS_NAME}, report {Path(out_dir) / 'report.json'}, "
          f"plot {Path(out_dir) / 'report.png'}")
    return 0 if not report["missing"] else 1

