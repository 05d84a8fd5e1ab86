"""The embedded launcher: the SITL and the companion in one event loop, over an in-memory MAVLink pipe.

Lockstep by default (`sitl.clock.VirtualTimeLoop`: integer-µs virtual time that jumps to the next timer when
every task waits, so a run is bit-reproducible for a seed and as fast as the CPU allows); with ``speed`` the
same loop runs on the wall clock times a speed factor (`sitl.clock.ScaledTimeLoop`), for real clients watching
over Zenoh. The SITL (`sitl.runner.run_lockstep`) wakes once per block (2 ms) and steps the vehicle up to
loop time, pumping real encoded MAVLink bytes through `sitl.mavlink.transport.pipe_pair`; the companion
(`companion.runtime.app.Companion`) is connected to the other end exactly as it would be to a UDP socket.

This module (with `launcher.cli`) is the only place that imports both ``sitl`` and ``companion``
(``tests/test_architecture.py``). What the companion gets from the scenario is **configuration**, as on a real
vehicle: the anchor positions, the airframe parameters of the estimator's model (mass, κ, K_aero), the initial
heading (no magnetometer indoors) and the pattern to fly. The emulated PX4 navigates on the companion's
ODOMETRY (``px4.aiding = "vision"``: EKF2_EV_CTRL = 15, GPS off). Ground truth is read from the simulation for
the flight log only (200 Hz), never by the companion.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from companion.runtime.app import Companion, Progress, RunReport
from companion.runtime.config import AnchorConfig, RuntimeConfig, VehicleModel
from companion.runtime.flightlog import FlightRecorder
from companion.runtime.scheduler import loop_now_us
from companion.telemetry.publisher import open_session
from launcher.estimators import estimator_factory
from sitl.clock import ScaledTimeLoop, VirtualTimeLoop, frozen_startup_heap
from sitl.mavlink.transport import PipeEnd, pipe_pair
from sitl.runner import SitlInstance, run_lockstep
from sitl.scenario import Scenario, load_scenario

__all__ = ["embedded_scenario", "runtime_config_for", "InterruptiblePipe", "EmbeddedResult", "fly_embedded",
           "fly_embedded_async", "TRUTH_PERIOD_US", "PATTERN_OVERHEAD_S", "failsafe_config_for",
           "failsafe_airframe"]

TRUTH_PERIOD_US = 5_000     # ground truth into the flight log at 200 Hz
PATTERN_OVERHEAD_S = 22.0   # arm + take-off + OFFBOARD + goto + land, for --duration → hover time
LANDING_GRACE_S = 60.0      # the run is stopped this long after the planned end at the latest


def embedded_scenario(name_or_path: str, *, seed: int | None = None, duration_s: float | None = None,
                      overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a scenario for a closed-loop companion flight: PX4 navigates on the companion's ODOMETRY."""
    ov: dict[str, Any] = {"px4": {"aiding": "vision"}}
    if seed is not None:
        ov["seed"] = seed
    if duration_s is not None:
        ov["duration_s"] = duration_s
    for k, v in (overrides or {}).items():
        if isinstance(v, dict) and isinstance(ov.get(k), dict):
            ov[k] = {**ov[k], **v}
        else:
            ov[k] = v
    return load_scenario(name_or_path, ov)


def runtime_config_for(scenario: Scenario, base: RuntimeConfig | None = None, *, hover_s: float | None = None,
                       laps: int | None = None) -> RuntimeConfig:
    """The companion's configuration for ``scenario``: anchors, airframe model, initial heading and pattern.

    ``hover_s`` defaults to the scenario's duration minus `PATTERN_OVERHEAD_S`; ``laps`` to the scenario's.
    Everything else (rates, link, telemetry) comes from ``base``.
    """
    base = base or RuntimeConfig()
    af = scenario.vehicle
    m = scenario.mission
    k_aero = [float(v) for v in af.k_aero_N_s_m]
    vehicle = VehicleModel(mass_kg=float(af.mass_kg), kappa_f_N_s2=float(af.kappa_f_N_s2),
                           kappa_perp=k_aero[0], kappa_par=k_aero[2], n_rotors=int(af.n_rotors))
    anchors = tuple(AnchorConfig(int(a.id), tuple(float(c) for c in a.position_m))  # type: ignore[arg-type]
                    for a in scenario.anchors)
    pattern = m.pattern if m.pattern in ("hover", "vertical_rectangle", "fast_rectangle") else "none"
    flight = replace(base.flight, pattern=pattern, center_m=tuple(float(c) for c in m.center_m),
                     yaw_rad=float(m.yaw_rad), laps=int(m.laps if laps is None else laps),
                     width_m=float(m.width_m), height_m=float(m.height_m), speed_m_s=float(m.speed_m_s),
                     edge_long_s=float(m.edge_long_s), edge_short_s=float(m.edge_short_s),
                     hover_s=float(hover_s if hover_s is not None
                                   else max(5.0, scenario.duration_s - PATTERN_OVERHEAD_S)))
    est = replace(base.estimator, yaw_prior_rad=float(scenario.initial_yaw_rad))
    return replace(base, vehicle=vehicle, anchors=anchors, flight=flight, estimator=est)


def failsafe_airframe(scenario: Scenario) -> Any:
    """The failsafe's airframe model (`companion.failsafe.MulticopterParams`) of the simulated airframe:
    what a real vehicle's ``[failsafe]`` table would state. The P3 airframe is exactly the cores' Hummingbird
    (whose relaxed-hover table is committed)."""
    import numpy as np

    from companion.failsafe import MulticopterParams, hummingbird

    af = scenario.vehicle
    pos = tuple(tuple(0.0 if abs(float(c)) < 1e-12 else float(c) for c in r) for r in af.rotor_positions_m)
    params = MulticopterParams(
        name=af.name, mass_kg=float(af.mass_kg),
        inertia_kg_m2=tuple(tuple(float(c) for c in row) for row in np.asarray(af.inertia_kg_m2)),
        rotor_positions_m=pos, rotor_spin=tuple(int(s) for s in af.rotor_spin),
        rotor_inertia_zz_kg_m2=float(af.rotor_inertia_zz_kg_m2), kappa_f_N_s2=float(af.kappa_f_N_s2),
        kappa_tau_N_m_s2=float(af.kappa_tau_N_m_s2),
        rot_drag_N_m_s2=tuple(tuple(float(c) for c in row)
                              for row in np.diag(np.asarray(af.rot_drag_N_m_s2))),
        thrust_min_N=float(af.thrust_min_N), thrust_max_N=float(af.thrust_max_N),
        tau_motor_s=float(af.tau_motor_s))
    ref = hummingbird()
    if params.with_changes(name=ref.name) == ref:
        return ref
    return params


def failsafe_config_for(scenario: Scenario, base: Any = None) -> Any:
    """The failsafe's configuration for ``scenario``: ``base`` (a `FailsafeConfig`) with its airframe."""
    from companion.failsafe_runtime import FailsafeConfig

    return replace(base if base is not None else FailsafeConfig(), airframe=failsafe_airframe(scenario))


class InterruptiblePipe:
    """Wraps the companion's pipe end; while a cut is active (loop time in ``[t0, t1)``, µs) every datagram in
    either direction is lost, like an unplugged cable. Tests and ``--link-cut`` use it."""

    def __init__(self, end: PipeEnd, cuts_us: Sequence[tuple[int, int]] = ()) -> None:
        self.end = end
        self.cuts_us = [(int(a), int(b)) for a, b in cuts_us]
        self.dropped_rx = 0
        self.dropped_tx = 0
        self.manual_cut = False

    def _cut(self) -> bool:
        if self.manual_cut:
            return True
        if not self.cuts_us:
            return False
        now = loop_now_us()
        return any(a <= now < b for a, b in self.cuts_us)

    def send(self, data: bytes) -> None:
        if self._cut():
            self.dropped_tx += 1
            return
        self.end.send(data)

    async def recv(self) -> bytes:
        while True:
            data = await self.end.recv()
            if not self._cut():
                return data
            self.dropped_rx += 1

    def recv_nowait(self) -> bytes | None:
        while True:
            data = self.end.recv_nowait()
            if data is None or not self._cut():
                return data
            self.dropped_rx += 1

    def __len__(self) -> int:
        return len(self.end)


_TRUTH_SEVERITY = {"crash": 2, "fault_on": 4, "fault_off": 5}  # MAV_SEVERITY: critical, warning, notice


@dataclass
class EmbeddedResult:
    """A finished embedded run."""

    report: RunReport
    recorder: FlightRecorder
    scenario: Scenario
    config: RuntimeConfig
    wall_s: float
    sim_s: float
    sitl_wall_s: float = 0.0   #: wall time spent in the SITL's physics step and transport pump
    #: the simulated truth's events (t_us, kind, detail): fault_on/off, liftoff, touchdown, crash (impact speed)
    vehicle_events: list[tuple[int, str, str]] = field(default_factory=list)
    #: the signal that stopped the run ("SIGINT", "SIGTERM"; "" if none), with ``handle_signals``
    stopped_by: str = ""

    @property
    def crashed(self) -> bool:
        return any(kind == "crash" for _, kind, _ in self.vehicle_events)

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")


async def fly_embedded_async(scenario: Scenario, cfg: RuntimeConfig, *,
                             recorder: FlightRecorder | None = None,
                             on_progress: Callable[[Progress], None] | None = None, progress_hz: float = 1.0,
                             link_cuts_s: Sequence[tuple[float, float]] = (), telemetry_session: Any = None,
                             pipe_wrapper: Callable[[PipeEnd], Any] | None = None,
                             max_sim_s: float | None = None, fly: bool = True, handle_signals: bool = False,
                             companion_kwargs: dict[str, Any] | None = None,
                             on_sitl_step: Callable[[SitlInstance], None] | None = None,
                             link_mode: str | None = None,
                             block_us: int | None = None,
                             sitl: SitlInstance | None = None) -> EmbeddedResult:
    """Run SITL + companion on the running loop until the companion's flight ends (or ``max_sim_s``).

    ``link_cuts_s``: (start, duration) pairs in simulated seconds during which the MAVLink pipe loses every
    datagram. ``pipe_wrapper(end)`` may wrap the companion's pipe end further (tests inject bad input there).
    ``handle_signals``: SIGINT/SIGTERM stop the run cleanly (the log is kept). ``on_sitl_step(sitl)`` is
    called after every physics step (tests inject faults with ``sitl.vehicle.apply_fault`` from it, e.g. when
    the truth crosses a line); it runs in the physics loop and must be cheap. ``block_us``: the SITL steps
    the vehicle in blocks of this much simulated time per wake (`sitl.runner.run_lockstep`; None: 2 ms in lockstep,
    one physics step on the wall clock). ``sitl``: the vehicle, built for ``scenario`` before the loop started
    (`fly_embedded` does so on the wall clock: its construction loads compiled kernels, which would otherwise
    take loop time the vehicle then catches up in a burst); None builds it here.
    """
    recorder = recorder if recorder is not None else FlightRecorder()
    sitl = sitl if sitl is not None else SitlInstance(scenario)
    # link_mode "typed" (default; "bytes" with a pipe_wrapper, which sees MAVLink bytes) or "bytes": sitl pipe_pair
    vehicle_end, companion_end = pipe_pair(link_mode or ("bytes" if pipe_wrapper is not None else "typed"))
    end: Any = companion_end
    if link_cuts_s:
        cuts = [(round(a * 1e6), round((a + d) * 1e6)) for a, d in link_cuts_s]
        end = InterruptiblePipe(companion_end, cuts)
    if pipe_wrapper is not None:
        end = pipe_wrapper(end)
    stop = asyncio.Event()
    signalled: list[str] = []
    if handle_signals:
        loop = asyncio.get_running_loop()

        def on_signal(sig: signal.Signals) -> None:
            signalled.append(sig.name)
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
    cap_us = round((max_sim_s if max_sim_s is not None else scenario.duration_s + LANDING_GRACE_S) * 1e6)
    perf = time.perf_counter
    sitl_wall = [0.0]
    n_events = [0]
    vehicle_us = [0]  # the vehicle's time at the last step before the companion finished

    def on_step(inst: SitlInstance) -> None:
        t = inst.now_us
        if companion.finished_us is not None:
            return  # the companion is shutting down (telemetry close takes wall time): nothing more to log
        vehicle_us[0] = t
        if t % TRUTH_PERIOD_US == 0:
            p, v, q, _w, _a = inst.vehicle.quad.kinematics()
            recorder.truth(t, p, v, q)
        vev = inst.vehicle.events  # the simulated truth: faults (scheduled or injected), liftoff, contacts
        if len(vev) > n_events[0]:
            for e in vev[n_events[0]:]:
                recorder.event(e.t_us, "sitl", _TRUTH_SEVERITY.get(e.kind, 6),
                               f"{e.kind}: {e.detail}" if e.detail else e.kind)
            n_events[0] = len(vev)
        if on_sitl_step is not None:
            on_sitl_step(inst)
        if t >= cap_us:
            stop.set()

    async def sitl_task() -> None:
        # run_lockstep with the time it spends stepping measured (the profile's "SITL" share)
        orig_step = sitl.step

        def timed_step() -> None:
            t0 = perf()
            orig_step()
            sitl_wall[0] += perf() - t0

        sitl.step = timed_step  # type: ignore[method-assign]
        await run_lockstep(sitl, {"onboard": vehicle_end}, on_step=on_step, block_us=block_us)

    kw: dict[str, Any] = {"estimator_factory": estimator_factory(cfg), **(companion_kwargs or {})}
    companion = Companion(cfg, recorder=recorder, telemetry_session=telemetry_session,
                          on_progress=on_progress, progress_hz=progress_hz, truth=False, fly=fly, **kw)
    wall0 = perf()
    t0_us = loop_now_us()
    try:
        async with asyncio.TaskGroup() as tg:  # the SITL's lifetime is the companion's run
            task = tg.create_task(sitl_task(), name="sitl")
            try:
                report = await companion.run(end, stop=stop)
            finally:
                task.cancel()
    except BaseExceptionGroup as eg:  # one error (the companion's: VehicleNotFound, a crash) is raised as is
        errors = [e for e in eg.exceptions if not isinstance(e, asyncio.CancelledError)]
        if len(errors) == 1 and isinstance(errors[0], Exception):
            raise errors[0] from None
        raise
    wall = perf() - wall0
    end_us = companion.finished_us if companion.finished_us is not None else loop_now_us()
    # simulated time: the loop's, or the vehicle's when the SITL stepped to a block boundary just ahead of it
    end_us = max(end_us, min(vehicle_us[0], end_us + 1))
    result = EmbeddedResult(report, recorder, scenario, cfg, wall, (end_us - t0_us) * 1e-6, sitl_wall[0],
                            [(e.t_us, e.kind, e.detail) for e in sitl.vehicle.events],
                            signalled[0] if signalled else "")
    if signalled and report.outcome is not None:
        report.outcome.reason = f"stopped by {signalled[0]} during {report.outcome.phase.value}"
        recorder.meta.get("flight", {})["reason"] = report.outcome.reason
    result.companion = companion  # type: ignore[attr-defined]
    result.sitl = sitl  # type: ignore[attr-defined]
    recorder.meta.setdefault("run", {}).update({
        "mode": "embedded", "scenario": scenario.name, "seed": scenario.seed,
        "scenario_duration_s": scenario.duration_s, "sim_s": result.sim_s,
        "link_cuts_s": [list(c) for c in link_cuts_s]})
    return result


def fly_embedded(scenario: Scenario, cfg: RuntimeConfig, *, speed: float | None = None,
                 **kwargs: Any) -> EmbeddedResult:
    """`fly_embedded_async` on a fresh loop: lockstep (``speed=None``, as fast as possible) or at ``speed``
    × the wall clock.

    The Zenoh session (if telemetry is on) is opened before the loop starts and closed after the run: opening
    takes wall time, which virtual time would otherwise race through, and which on the wall clock held the
    loop while the vehicle ran (its samples then reached the companion's estimator in a late burst). On the
    wall clock the vehicle and the estimator backend are also built before the loop starts, so their compiled
    kernels are loaded (once per process) before the clock runs. The objects that exist when the run starts are
    frozen out of the garbage collector's full collections for the run (`sitl.clock.frozen_startup_heap`).
    """
    session = kwargs.pop("telemetry_session", None)
    own_session = None
    if cfg.companion.telemetry and session is None:
        own_session = session = open_session(cfg.telemetry)  # a taken port: TelemetryError, before any flight
    factory: Callable[[], asyncio.AbstractEventLoop]
    if speed is None:
        factory = VirtualTimeLoop
    else:
        factory = lambda: ScaledTimeLoop(speed)  # noqa: E731
        if kwargs.get("sitl") is None:
            kwargs["sitl"] = SitlInstance(scenario)
        estimator_factory(cfg)(cfg)  # loads the backend's kernels; the companion builds its own estimator
    try:
        with frozen_startup_heap(), asyncio.Runner(loop_factory=factory) as runner:
            return runner.run(fly_embedded_async(scenario, cfg, telemetry_session=session, **kwargs))
    finally:
        if own_session is not None:
            with contextlib.suppress(Exception):
                own_session.close()
