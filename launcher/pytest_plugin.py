"""The launcher's half of the pytest plugin (entry point ``pytest11``: ``uwb_companion``): it flies the
embedded SITL + companion for the ``uwb_companion`` fixture of `sitl.pytest_plugin` (only the launcher joins
the SITL and the companion). Provides the ``uwb_embedded_flyer`` fixture: ``fly(scenario, ...)`` ->
`EmbeddedFlight`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

__all__ = ["EmbeddedFlight", "fly_for_test"]


class EmbeddedFlight:
    """A finished embedded flight: ``result`` (`launcher.embedded.EmbeddedResult`), ``failsafe`` (the failsafe
    task's report, or None)."""

    def __init__(self, result: Any, failsafe: dict[str, Any] | None) -> None:
        self.result = result
        self.failsafe = failsafe

    @property
    def crashed(self) -> bool:
        return bool(self.result.crashed)

    @property
    def phase(self) -> str:
        """How the companion's flight ended ("landed", "aborted", ...; "" if it was stopped first)."""
        out = self.result.report.outcome
        return out.phase.value if out is not None else ""

    def save_log(self, path: Path) -> Path:
        """The companion's flight log (truth beside it) as ``.npz``."""
        return self.result.recorder.save(path)

    def summary(self) -> Any:
        """`companion.runtime.summary.summarize` of this flight (estimation and tracking errors)."""
        from companion.runtime.flightlog import CompanionLog
        from companion.runtime.summary import summarize

        rec = self.result.recorder
        return summarize(CompanionLog({**rec.meta, "events": rec.events}, rec.arrays()))

    def track_data(self) -> dict[str, Any]:
        """The fields of a `sitl.testing.FlightTrack`: truth and estimate (world ENU), the PX4 modes and armed
        state the companion saw, the failsafe's modes, ground contacts and the events."""
        from sitl.runner import impact_speed_m_s
        from uwbproto.px4 import px4_mode_name

        a = self.result.recorder.arrays()
        events: list[tuple[float, str, str]] = []
        modes: list[tuple[float, str]] = []
        armed: list[tuple[float, bool]] = []
        for tv, cm, arm in zip(a["vehicle_t_us"] * 1e-6, a["vehicle_custom_mode"], a["vehicle_armed"], strict=True):
            name = px4_mode_name(int(cm))
            if not modes or modes[-1][1] != name:
                modes.append((float(tv), name))
                events.append((float(tv), "mode", name))
            if not armed or armed[-1][1] != bool(arm):
                armed.append((float(tv), bool(arm)))
                events.append((float(tv), "armed" if arm else "disarmed", ""))
        fs_modes = []
        for e in (self.failsafe or {}).get("timeline", []):
            fs_modes.append((e["t_us"] * 1e-6, str(e["to"])))
        for e in self.result.recorder.events:
            if e["source"] != "sitl":  # the vehicle's own events come from vehicle_events below
                events.append((e["t_us"] * 1e-6, e["source"], e["text"]))
        contacts = []
        for tu, kind, detail in self.result.vehicle_events:
            events.append((tu * 1e-6, kind, detail))
            if kind in ("touchdown", "crash"):
                contacts.append((tu * 1e-6, kind, impact_speed_m_s(detail)))
        sc = self.result.scenario
        return {"t_s": a["truth_t_us"] * 1e-6, "position_m": a["truth_pos_m"], "velocity_m_s": a["truth_vel_m_s"],
                "estimate_t_s": a["est_t_us"] * 1e-6, "estimate_m": a["est_pos_m"], "modes": modes, "armed": armed,
                "failsafe_modes": fs_modes, "contacts": contacts, "events": events,
                "label": f"companion {sc.name} seed {sc.seed}"}


def fly_for_test(scenario: Any, *, on_sitl_step: Callable[[Any], None] | None = None, link: Any = None,
                 hover_s: float | None = None, laps: int | None = None, failsafe: bool = False,
                 failsafe_options: dict[str, Any] | None = None, max_sim_s: float | None = None,
                 config: Any = None) -> EmbeddedFlight:
    """One embedded lockstep flight of ``scenario`` (telemetry off). ``link``: an object whose ``set_link``
    attribute is set to a ``(link, cut)`` callable that cuts the companion's MAVLink pipe (a link-loss fault)."""
    from companion.runtime.config import RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder
    from launcher.embedded import InterruptiblePipe, failsafe_config_for, fly_embedded, runtime_config_for

    base = config if config is not None else RuntimeConfig()
    comp = replace(base.companion, telemetry=False)
    hook = None
    if failsafe:
        from launcher.estimators import failsafe_task

        fcfg = replace(failsafe_config_for(scenario), **(failsafe_options or {}))
        hook = failsafe_task(fcfg)  # the cores of failsafe_options' implementation (python or c)
        comp = replace(comp, failsafe_hz=fcfg.rate_hz)
    cfg = runtime_config_for(scenario, replace(base, companion=comp), hover_s=hover_s, laps=laps)
    pipes: list[InterruptiblePipe] = []

    def wrap(end: Any) -> InterruptiblePipe:
        pipes.append(InterruptiblePipe(end))
        return pipes[-1]

    if link is not None:
        link.set_link = lambda _name, cut: setattr(pipes[-1], "manual_cut", bool(cut))
    kw: dict[str, Any] = {"recorder": FlightRecorder(), "pipe_wrapper": wrap, "max_sim_s": max_sim_s,
                          "on_sitl_step": on_sitl_step}
    if hook is not None:
        kw["companion_kwargs"] = {"failsafe": hook}
    result = fly_embedded(scenario, cfg, **kw)
    return EmbeddedFlight(result, hook.report() if hook is not None else None)


@pytest.fixture
def uwb_embedded_flyer() -> Callable[..., EmbeddedFlight]:
    """`fly_for_test`, for the ``uwb_companion`` fixture of `sitl.pytest_plugin`."""
    return fly_for_test
