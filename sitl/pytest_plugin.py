"""The pytest plugin (entry point ``pytest11``: ``uwb``): fixtures for HIL-style suites in your own repository.

Installing the package registers it; no conftest is needed. Three fixtures, one per level of ``docs/testing.md``:

* ``uwb_vehicle`` — a `sitl.testing.LockstepGcs`: the SITL in process with pymavlink GCS and onboard clients,
  lockstep (simulated time), truth recorded for the assertion helpers;
* ``uwb_sitl`` — a `sitl.testing.ServedSitl`: ``uwb-sitl serve`` on a free PX4 instance (``mavsdk_url``,
  ``pymavlink_url``), ``--uwb-speed`` × real time;
* ``uwb_companion`` — a `CompanionRig`: ``rig.fly(...)`` runs the embedded SITL + companion (EKF, planner,
  optionally the failsafe) in lockstep and returns a `CompanionFlight`.

Each is configured by the marker ``@pytest.mark.uwb_scenario(name, seed=..., params={...}, faults=[...],
overrides={...})`` or by indirect parametrisation with `uwb_spec` (``@pytest.mark.parametrize("uwb_vehicle",
[uwb_spec("sitl_default", seed=s) for s in (1, 2)], indirect=True)``); a parameter overrides the marker field by
field. Faults are `sitl.testing.faults` (or scenario ``[[faults]]`` tables). A wrong scenario, fault, seed,
PX4 parameter or key is reported at collection time, naming the test and the value.

Teardown checks that nothing is left: no new thread, the served process ended, its ports free. When a test
fails (or with ``--uwb-keep-logs``) its flight log, plot and timeline are written under the test's
``tmp_path`` and their paths printed in the report.

The embedded flight itself is done by ``launcher.pytest_plugin`` (the second entry point, ``uwb_companion``):
only the launcher joins ``sitl`` and ``companion``; this module reaches it through that plugin's
``uwb_embedded_flyer`` fixture, never by import. Heavy imports happen when a fixture is used, so loading the
plugin costs nothing.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest

__all__ = ["CompanionFlight", "CompanionRig", "UwbSpec", "uwb_spec", "FIXTURES", "DEFAULT_SCENARIOS"]

FIXTURES = ("uwb_vehicle", "uwb_sitl", "uwb_companion")
DEFAULT_SCENARIOS = {"uwb_vehicle": "sitl_default", "uwb_sitl": "sitl_default", "uwb_companion": "hover"}
_SAVERS = pytest.StashKey[list]()
_SECTION = "uwb flight logs"
_LOCK_FILE = Path(tempfile.gettempdir()) / "uwb-sitl-instances.lock"


class UwbSpecError(ValueError):
    """A fixture's scenario, seed, parameters or faults are invalid (one-line message)."""


@dataclass(frozen=True)
class UwbSpec:
    """What a fixture flies: a scenario (bundled name or .toml path), a seed, PX4 parameters, a fault list
    (`sitl.testing.Fault` or ``[[faults]]`` tables) and other scenario overrides (a nested dict)."""

    scenario: str | None = None
    seed: int | None = None
    params: dict[str, float] = field(default_factory=dict)
    faults: tuple[Any, ...] = ()
    overrides: dict[str, Any] = field(default_factory=dict)

    def merged(self, other: UwbSpec) -> UwbSpec:
        """``other``'s fields where it sets them, this one's elsewhere."""
        return UwbSpec(other.scenario or self.scenario, other.seed if other.seed is not None else self.seed,
                       {**self.params, **other.params}, other.faults or self.faults,
                       {**self.overrides, **other.overrides})

    def __str__(self) -> str:
        bits = [self.scenario or "default"]
        if self.seed is not None:
            bits.append(f"seed{self.seed}")
        return "-".join(bits)


_SPEC_KEYS = tuple(f.name for f in fields(UwbSpec))


def uwb_spec(scenario: str | None = None, *, seed: int | None = None, params: dict[str, float] | None = None,
             faults: Any = (), overrides: dict[str, Any] | None = None) -> UwbSpec:
    """A fixture parameter for indirect parametrisation (the same fields as the ``uwb_scenario`` marker)."""
    return _check_spec(UwbSpec(scenario, seed, dict(params or {}), tuple(faults or ()), dict(overrides or {})))


def _check_spec(spec: UwbSpec) -> UwbSpec:
    if spec.scenario is not None and not isinstance(spec.scenario, str | os.PathLike):
        raise UwbSpecError(f"scenario = {spec.scenario!r}: expected a bundled scenario name or a .toml path")
    if spec.seed is not None and (not isinstance(spec.seed, int) or isinstance(spec.seed, bool) or spec.seed < 0):
        raise UwbSpecError(f"seed = {spec.seed!r}: expected an integer >= 0")
    if not isinstance(spec.params, dict):
        raise UwbSpecError(f"params = {spec.params!r}: expected a dict of PX4 parameter name -> value")
    if not isinstance(spec.overrides, dict):
        raise UwbSpecError(f"overrides = {spec.overrides!r}: expected a nested dict of scenario keys")
    return spec


def _to_spec(value: Any, what: str) -> UwbSpec:
    if isinstance(value, UwbSpec):
        return _check_spec(value)
    if isinstance(value, str | os.PathLike):
        return _check_spec(UwbSpec(str(value)))
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(_SPEC_KEYS))
        if unknown:
            raise UwbSpecError(f"{what}: unknown key(s) {', '.join(map(repr, unknown))}; expected "
                               f"{', '.join(_SPEC_KEYS)}")
        return uwb_spec(**value)
    raise UwbSpecError(f"{what} = {value!r}: expected uwb_spec(...), a scenario name or a dict of "
                       f"{', '.join(_SPEC_KEYS)}")


def _marker_spec(marker: Any) -> UwbSpec:
    if marker is None:
        return UwbSpec()
    if len(marker.args) > 1:
        raise UwbSpecError(f"uwb_scenario{marker.args!r}: one positional argument (the scenario) expected")
    kw = dict(marker.kwargs)
    if marker.args:
        if "scenario" in kw:
            raise UwbSpecError("uwb_scenario: the scenario given twice (positional and scenario=)")
        kw["scenario"] = marker.args[0]
    return _to_spec(kw, "uwb_scenario")


# --------------------------------------------------------------------------------------------- resolving
@dataclass
class Resolved:
    scenario: Any        #: sitl.scenario.Scenario, with the timed vehicle faults
    driver: Any          #: sitl.testing.FaultDriver of the others
    spec: UwbSpec
    path: Path           #: the scenario file


def resolve(spec: UwbSpec, fixture: str, cli_seed: int | None = None) -> Resolved:
    """Load and validate what ``fixture`` will fly; UwbSpecError (one line) if anything is wrong."""
    from sitl.config import ConfigError, read_toml
    from sitl.scenario import ScenarioError, load_scenario, scenario_path
    from sitl.testing import FaultSchedule

    name = str(spec.scenario or DEFAULT_SCENARIOS[fixture])
    ov: dict[str, Any] = copy.deepcopy(spec.overrides)
    seed = spec.seed if spec.seed is not None else cli_seed
    if seed is not None:
        ov["seed"] = seed
    if spec.params:
        ov["px4"] = {**ov.get("px4", {}), "params": {**ov.get("px4", {}).get("params", {}), **spec.params}}
    if fixture == "uwb_companion":  # as launcher.embedded.embedded_scenario: PX4 navigates on the companion
        ov["px4"] = {"aiding": "vision", **ov.get("px4", {})}
    try:
        path = scenario_path(name)
        existing = list(read_toml(path).get("faults", []))
        schedule = FaultSchedule(spec.faults)
        scenario, driver = schedule.bind(lambda fl: load_scenario(name, {**ov, "faults": fl}), existing)
    except (ScenarioError, ConfigError) as err:
        raise UwbSpecError(str(err)) from None
    runtime = [f.kind + "(" + str(dict(f.options).get("link", "")) + ")" for f in schedule.runtime_faults()]
    if fixture == "uwb_sitl" and runtime:
        raise UwbSpecError(f"the served vehicle (its own process) takes time-triggered vehicle faults only; "
                           f"not {', '.join(runtime)}")
    if fixture == "uwb_companion":
        bad = [f for f in schedule.runtime_faults() if f.kind == "link_loss"
               and dict(f.options).get("link", "onboard") == "gcs"]
        if bad:
            raise UwbSpecError("link_loss(link='gcs'): the embedded companion has one link, 'onboard' (or 'all')")
    return Resolved(scenario, driver, spec, path)


def _item_spec(node: Any, fixture: str, param: Any = None, has_param: bool = False) -> UwbSpec:
    spec = _marker_spec(node.get_closest_marker("uwb_scenario"))
    if has_param:
        spec = spec.merged(_to_spec(param, f"{fixture} parameter"))
    return spec


# ------------------------------------------------------------------------------------------------ hooks
def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("uwb", "UWB companion stack (SITL / companion fixtures)")
    g.addoption("--uwb-seed", type=int, default=None, metavar="N",
                help="seed of every uwb fixture whose marker or parameter does not set one (default: the "
                     "scenario's)")
    g.addoption("--uwb-speed", type=float, default=4.0, metavar="X",
                help="speed factor of the uwb_sitl process (simulated s per wall s, default 4)")
    g.addoption("--uwb-keep-logs", action="store_true", default=False,
                help="keep the flight log, plot and timeline of every uwb test, not only of failed ones")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "uwb_scenario(scenario, *, seed=None, params=None, faults=(), overrides=None): what the "
                   "uwb_vehicle / uwb_sitl / uwb_companion fixtures fly (sitl.testing.faults for faults)")
    speed = config.getoption("--uwb-speed", 4.0)
    if speed is not None and not speed > 0:
        raise pytest.UsageError(f"--uwb-speed {speed:g}: expected a speed factor > 0")
    seed = config.getoption("--uwb-seed", None)
    if seed is not None and seed < 0:
        raise pytest.UsageError(f"--uwb-seed {seed}: expected an integer >= 0")


def _indirect_values(metafunc: pytest.Metafunc, fixture: str) -> list[Any]:
    out = []
    for mark in metafunc.definition.iter_markers("parametrize"):
        names = mark.args[0] if mark.args else mark.kwargs.get("argnames", "")
        names = [n.strip() for n in names.split(",")] if isinstance(names, str) else list(names)
        if fixture not in names:
            continue
        values = mark.args[1] if len(mark.args) > 1 else mark.kwargs.get("argvalues", [])
        k = names.index(fixture)
        for v in values:
            v = v.values if hasattr(v, "values") and hasattr(v, "marks") else v  # pytest.param(...)
            out.append(v[k] if len(names) > 1 else (v[0] if isinstance(v, tuple) and len(v) == 1 else v))
    return out


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """Collection-time check of every uwb fixture's scenario, seed, parameters and faults."""
    used = [f for f in FIXTURES if f in metafunc.fixturenames]
    if not used:
        return
    cli_seed = metafunc.config.getoption("--uwb-seed", None)
    where = metafunc.definition.nodeid
    for fixture in used:
        try:
            params = _indirect_values(metafunc, fixture)
            for p in params or [None]:
                resolve(_item_spec(metafunc.definition, fixture, p, bool(params)), fixture, cli_seed)
        except UwbSpecError as err:
            pytest.fail(f"{where}: {fixture}: {err}", pytrace=False)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Any:
    rep = yield
    savers = item.stash.get(_SAVERS, [])
    keep = item.config.getoption("--uwb-keep-logs", False)
    if savers and (rep.when == "call" or rep.failed) and (rep.failed or keep):
        lines = []
        for save in savers:
            with contextlib.suppress(Exception):
                lines.extend(save())
        if lines:
            rep.sections.append((_SECTION, "\n".join(lines)))
        item.stash[_SAVERS] = []
    return rep


def pytest_terminal_summary(terminalreporter: Any) -> None:
    kept = [(r.nodeid, text) for reports in terminalreporter.stats.values() for r in reports
            if hasattr(r, "sections") for name, text in r.sections if name == _SECTION]
    if kept:
        terminalreporter.section("uwb: kept flight logs")
        for nodeid, text in kept:
            terminalreporter.write_line(nodeid)
            for line in text.splitlines():
                if line.startswith("  log ") or line.startswith("  plot ") or line.startswith("  timeline "):
                    terminalreporter.write_line(line)


# ---------------------------------------------------------------------------------------------- helpers
def _resolve_for(request: pytest.FixtureRequest, fixture: str) -> Resolved:
    has_param = hasattr(request, "param")
    spec = _item_spec(request.node, fixture, getattr(request, "param", None), has_param)
    try:
        return resolve(spec, fixture, request.config.getoption("--uwb-seed", None))
    except UwbSpecError as err:  # normally caught at collection already
        pytest.fail(f"{fixture}: {err}", pytrace=False)


def _register(request: pytest.FixtureRequest, save: Callable[[], list[str]]) -> None:
    request.node.stash.setdefault(_SAVERS, []).append(save)


def _check_no_threads_left(before: set, what: str, grace_s: float = 2.0) -> None:
    from sitl.testing import live_threads

    deadline = time.monotonic() + grace_s
    while True:
        left = [t for t in live_threads() - before if t.is_alive()]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    if left:
        pytest.fail(f"{what} left {len(left)} thread(s) running: {', '.join(t.name for t in left)}", pytrace=False)


def _save_track(track: Any, out: Path, stem: str, log_writer: Callable[[Path], Any] | None) -> list[str]:
    from sitl.testing import plot_track

    out.mkdir(parents=True, exist_ok=True)
    lines = [f"{track.label}:"]
    if log_writer is not None:
        lines.append(f"  log {log_writer(out / f'{stem}.npz')}")
    lines.append(f"  plot {plot_track(track, out / f'{stem}.png')}")
    tl = out / f"{stem}.timeline.txt"
    tl.write_text(track.timeline(limit=10_000) + "\n", encoding="utf-8")
    lines.append(f"  timeline {tl}")
    lines.append(track.timeline(limit=30))
    return lines


# --------------------------------------------------------------------------------------- lockstep vehicle
@pytest.fixture
def uwb_vehicle(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    """The SITL in process with pymavlink clients (`sitl.testing.LockstepGcs`), lockstep, truth recorded;
    faults of the ``uwb_scenario`` marker applied (time- or condition-triggered, link losses on its links)."""
    from sitl.runner import SitlInstance
    from sitl.testing import LockstepGcs, live_threads

    before = live_threads()
    r = _resolve_for(request, "uwb_vehicle")
    gcs = LockstepGcs(SitlInstance(r.scenario))
    gcs.record()

    def set_link(link: str, cut: bool) -> None:
        for name in ("onboard", "gcs") if link == "all" else (link,):
            (gcs.cut_links.add if cut else gcs.cut_links.discard)(name)

    r.driver.set_link = set_link
    gcs.harness_events = r.driver.applied  # type: ignore[attr-defined]
    if r.driver:
        gcs.step_hooks.append(r.driver)
    gcs.resolved = r  # type: ignore[attr-defined]
    _register(request, lambda: _save_track(gcs.track(), tmp_path / "uwb", "vehicle",
                                           lambda p: gcs.flight_log().save(p)))
    yield gcs
    gcs.step_hooks.clear()
    _check_no_threads_left(before, "uwb_vehicle")


# ------------------------------------------------------------------------------------------- served SITL
@contextlib.contextmanager
def _instance_lock() -> Iterator[None]:
    """One machine-wide lock while a served SITL picks its instance and binds its ports (xdist workers and
    concurrent sessions never take the same instance)."""
    with open(_LOCK_FILE, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if isinstance(v, int) or np.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise UwbSpecError(f"cannot write {v!r} to a scenario file")


def _toml(data: dict[str, Any], prefix: str = "") -> str:
    """A scenario table as TOML (scalars, arrays, tables, arrays of tables)."""
    head, tables = [], []
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            tables.append(f"\n[{key}]\n" + _toml(v, key))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for x in v:
                tables.append(f"\n[[{key}]]\n" + _toml(x, key))
        else:
            head.append(f"{k} = {_toml_value(v)}")
    return "\n".join(head) + "".join(tables) + "\n"


def served_scenario_file(r: Resolved, out_dir: Path) -> str:
    """The scenario file ``uwb-sitl serve`` loads for ``r``: the bundled file itself, or, when the spec changes
    it (overrides, PX4 parameters, timed faults), that file with the changes written to ``out_dir``. The seed
    goes on the command line."""
    from sitl.config import merge_overrides, read_toml
    from sitl.testing import FaultSchedule

    spec = r.spec
    if not (spec.faults or spec.overrides or spec.params):
        return str(r.path)
    data = merge_overrides(read_toml(r.path), spec.overrides)
    if spec.params:
        px4 = dict(data.get("px4", {}))
        px4["params"] = {**px4.get("params", {}), **spec.params}
        data["px4"] = px4
    if spec.faults:
        data["faults"] = FaultSchedule(spec.faults).scenario_faults(list(data.get("faults", [])))
    f = out_dir / "scenario.toml"
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text(_toml(data), encoding="utf-8")
    return str(f)


@pytest.fixture
def uwb_sitl(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    """``uwb-sitl serve`` on a free PX4 instance at ``--uwb-speed`` (`sitl.testing.ServedSitl`: ``mavsdk_url``,
    ``pymavlink_url``, ``instance``, ``system_id``). The scenario (its seed, parameters, timed faults) is written
    to a file under ``tmp_path`` when it differs from the bundled one."""
    from sitl.testing import live_threads, serve_process, udp_port_free

    before = live_threads()
    r = _resolve_for(request, "uwb_sitl")
    speed = float(request.config.getoption("--uwb-speed", 4.0))
    scenario_arg = served_scenario_file(r, tmp_path / "uwb")
    extra: tuple[str, ...] = ("--seed", str(r.scenario.seed))
    cm = serve_process(speed=speed, scenario=scenario_arg, extra=extra)
    with _instance_lock():
        try:
            served = cm.__enter__()
        except RuntimeError as err:  # it did not come up: say what it printed, no traceback
            pytest.fail(f"uwb_sitl: {err}", pytrace=False)
    served.scenario = r.scenario  # type: ignore[attr-defined]

    def save() -> list[str]:
        out = tmp_path / "uwb"
        out.mkdir(parents=True, exist_ok=True)
        p = out / "serve.log"
        p.write_text(served.output or "".join(served.banner), encoding="utf-8")
        return [f"uwb-sitl serve -i {served.instance} ({r.scenario.name}, seed {r.scenario.seed}):", f"  log {p}"]

    try:
        yield served
    finally:
        cm.__exit__(None, None, None)
        _register(request, save)
        inst = served.instance
        problems = []
        if served.process.returncode is None:
            problems.append(f"process {served.process.pid} still running")
        elif served.process.returncode != 0 or "uwb-sitl: stopped at" not in served.output:
            # SIGTERM is a clean stop: it closes its links and its log, prints its stop line and exits 0
            tail = " | ".join(served.output.strip().splitlines()[-3:])
            problems.append(f"no clean stop (exit code {served.process.returncode}; last output: {tail})")
        deadline = time.monotonic() + 3.0
        busy = [p for p in (14580 + inst, 18570 + inst) if not udp_port_free(p)]
        while busy and time.monotonic() < deadline:
            time.sleep(0.05)
            busy = [p for p in busy if not udp_port_free(p)]
        if busy:
            problems.append(f"port(s) {busy} still bound")
        if problems:
            pytest.fail(f"uwb_sitl teardown: {'; '.join(problems)}", pytrace=False)
        _check_no_threads_left(before, "uwb_sitl")


# -------------------------------------------------------------------------------------- embedded companion
class CompanionFlight:
    """One finished embedded flight (what ``uwb_companion.fly`` returns): ``track()`` for the assertion helpers;
    everything else (``result``: the launcher's `EmbeddedResult`, ``failsafe``: the failsafe's report or None,
    ``phase``, ``crashed``, ``summary()``) is the launcher's flight object."""

    def __init__(self, raw: Any, harness_events: list[tuple[float, str, str]]) -> None:
        self.raw = raw
        self.harness_events = harness_events

    def __getattr__(self, name: str) -> Any:
        return getattr(object.__getattribute__(self, "raw"), name)

    def track(self) -> Any:
        from sitl.testing import FlightTrack

        data = self.raw.track_data()
        events = sorted([*data.pop("events"), *self.harness_events], key=lambda e: e[0])
        return FlightTrack(events=events, **data)


class CompanionRig:
    """The embedded SITL + companion for one scenario; ``fly`` runs a flight (as often as the test wants)."""

    def __init__(self, resolved: Resolved, flyer: Callable[..., Any],
                 register: Callable[[CompanionFlight], None]) -> None:
        self.resolved = resolved
        self.scenario = resolved.scenario
        self._flyer = flyer
        self._register = register
        self.flights: list[CompanionFlight] = []

    def fly(self, *, hover_s: float | None = None, laps: int | None = None, failsafe: bool = False,
            failsafe_options: dict[str, Any] | None = None, max_sim_s: float | None = None,
            config: Any = None, on_sitl_step: Callable[[Any], None] | None = None) -> CompanionFlight:
        """Fly the scenario's pattern with the companion (telemetry off; ``failsafe`` adds the [P3]/[P4]
        failsafe task with ``failsafe_options`` over its defaults; ``config`` a base `RuntimeConfig`); stops
        at the companion's end or after ``max_sim_s`` of simulated time. The marker's faults happen once per
        flight. ``on_sitl_step(sitl)`` is called after every physics step with the `SitlInstance` (after the
        fault driver; it must be cheap)."""
        from sitl.testing import FaultDriver

        driver = FaultDriver(list(self.resolved.driver.pending))
        step = driver if driver else None
        if on_sitl_step is not None:
            def step(sitl: Any, _driver: Any = step, _user: Callable[[Any], None] = on_sitl_step) -> None:
                if _driver is not None:
                    _driver(sitl)
                _user(sitl)
        raw = self._flyer(self.scenario, on_sitl_step=step, link=driver,
                          hover_s=hover_s, laps=laps, failsafe=failsafe, failsafe_options=failsafe_options,
                          max_sim_s=max_sim_s, config=config)
        flight = CompanionFlight(raw, driver.applied)
        self.flights.append(flight)
        self._register(flight)
        return flight


@pytest.fixture
def uwb_companion(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[CompanionRig]:
    """The embedded SITL + companion (`CompanionRig`): ``flight = uwb_companion.fly(hover_s=10)``; then the
    assertion helpers of `sitl.testing` on ``flight`` (truth, the companion's estimate, modes, failsafe).

    The flying itself is the launcher's (``uwb_embedded_flyer``, from ``launcher.pytest_plugin``: only the
    launcher joins the SITL and the companion)."""
    from sitl.testing import live_threads

    before = live_threads()
    r = _resolve_for(request, "uwb_companion")
    flyer = request.getfixturevalue("uwb_embedded_flyer")
    n = [0]

    def register(flight: CompanionFlight) -> None:
        n[0] += 1
        stem = f"companion{n[0]}"
        _register(request, lambda: _save_track(flight.track(), tmp_path / "uwb", stem, flight.save_log))

    yield CompanionRig(r, flyer, register)
    _check_no_threads_left(before, "uwb_companion")
