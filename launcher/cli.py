"""``uwb-companion``: fly the companion — on an embedded lockstep SITL by default, or on an external vehicle.

    uwb-companion fly                                   # embedded SITL, bundled hover scenario, lockstep
    uwb-companion fly --scenario fast_rectangle --seed 3 --out out/
    uwb-companion fly --speed 1                         # embedded on the wall clock (watch with uwb-monitor)
    uwb-companion fly --connect udpin://0.0.0.0:14540 --config vehicle.toml   # PX4's onboard port

At the end it prints a summary (estimation error vs truth when the vehicle is simulated, tracking error, rates,
lateness) and writes the flight log (``.npz`` and/or MCAP with ``--log-format``; companion/runtime/README.md
"Flight log"), a PNG (truth, estimate, ±3σ, setpoint) and the summary as JSON. Exit status: 0 flight completed (or
stopped), 1 the flight failed, was interrupted by the autopilot, or (embedded) the simulated vehicle crashed, 2 bad
arguments or configuration, 3 no vehicle / no telemetry.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.runtime import flightlog
from companion.runtime.app import Companion, Progress, RunReport, VehicleNotFound
from companion.runtime.config import ESTIMATOR_BACKENDS, ConfigError, RuntimeConfig, load_config
from companion.runtime.flight import FlightPhase
from companion.runtime.flightlog import FlightRecorder, load_log
from companion.runtime.summary import plot, summarize
from companion.telemetry.foxglove_live import live_recorder
from companion.telemetry.publisher import TelemetryError
from launcher.estimators import estimator_factory

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="uwb-companion",
        description="UWB-navigation companion for PX4-class quadrocopters: MAVLink to the vehicle, the P6 "
                    "UWB + IMU EKF at the IMU rate, ODOMETRY as external vision, P1 trajectories flown in "
                    "OFFBOARD, Zenoh telemetry.")
    sub = ap.add_subparsers(dest="command", required=True)
    fly = sub.add_parser(
        "fly", help="take off, fly the scenario's pattern on the companion's estimate, land",
        description="Fly: embedded lockstep SITL by default (as fast as the CPU allows, bit-reproducible "
                    "for a seed); an external vehicle with --connect. Prints progress and a summary; writes "
                    "the "
                    "flight log, a plot and the summary.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  uwb-companion fly\n  uwb-companion fly --scenario fast_rectangle --laps 3\n"
               "  uwb-companion fly --estimator c                       # the C99 EKF of firmware_port\n"
               "  uwb-companion fly --scenario failsafe_uwb_cut         # [P4] emergency hover, crash landing\n"
               "  uwb-companion fly --scenario failsafe_uwb_cut --failsafe-impl c  # ... on the C99 failsafe\n"
               "  uwb-companion fly --scenario failsafe_propeller_loss  # [P3] relaxed hover (--failsafe off: crash)\n"
               "  uwb-companion fly --speed 1 &  uwb-monitor\n"
               "  uwb-sitl serve --scenario my_vision.toml -i 1 &\n"
               "  uwb-companion fly --connect udpin://127.0.0.1:14541 --scenario my_vision.toml")
    fly.add_argument("--scenario", default="hover",
                     help="bundled scenario name or path to a .toml (default: hover); with --connect it "
                          "supplies the anchors, airframe model and pattern unless --config does")
    fly.add_argument("--connect", metavar="URL",
                     help="fly an external vehicle instead of the embedded SITL, e.g. udpin://0.0.0.0:14540, "
                          "udpout://HOST:14580, tcpout://HOST:5760, serial:///dev/ttyACM0:921600")
    fly.add_argument("--config", metavar="FILE",
                     help="companion configuration (TOML, companion/runtime/README.md)")
    fly.add_argument("--seed", type=int, help="override the scenario's seed (embedded)")
    fly.add_argument("--speed", type=float,
                     help="run on the wall clock at this speed factor (embedded default: lockstep, as fast "
                          "as possible; external default: 1)")
    fly.add_argument("--duration", type=float, metavar="S",
                     help="simulated seconds of the scenario (default: the scenario's); the hover time "
                          "follows from it")
    fly.add_argument("--hover", type=float, metavar="S", help="hover time of the hover pattern, s")
    fly.add_argument("--laps", type=int, help="laps of a rectangle pattern (default: the scenario's)")
    fly.add_argument("--out", default="out", metavar="DIR", help="directory for the log, plot and summary")
    fly.add_argument("--estimator", choices=ESTIMATOR_BACKENDS, default="python",
                     help="estimator backend (default python)")
    fly.add_argument("--no-telemetry", action="store_true", help="do not open a Zenoh session")
    fly.add_argument("--link-cut", action="append", default=[], metavar="T:D",
                     help="embedded: lose every MAVLink datagram from T s for D s (repeatable)")
    fly.add_argument("--failsafe", choices=("on", "off"), default="on",
                     help="the on-board failsafe (docs/failsafe.md): [P4] emergency hover and crash "
                          "landing, [P3] relaxed hover after a propeller loss; [failsafe] table of --config "
                          "(default on)")
    fly.add_argument("--failsafe-impl", choices=("python", "c"), default=None,
                     help="failsafe cores: python, or c = the C99 float32 port of firmware_port (docs/"
                          "firmware_port.md); default: [failsafe] implementation of --config, else python")
    fly.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    fly.add_argument("--log-format", choices=("npz", "mcap", "both"), default="npz",
                     help="flight log as .npz, as MCAP (Foxglove / Lichtblick, docs/flightlog.md) or both "
                          "(default npz)")
    fly.add_argument("--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
                     help="serve the log's channels live to Foxglove / Lichtblick on ws://127.0.0.1:PORT (default "
                          "8765; docs/telemetry.md); for --speed 1 runs (lockstep goes far faster than real time)")
    fly.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    camp = sub.add_parser(
        "campaign", help="a seeded Monte Carlo study of embedded flights on dask.distributed (docs/campaigns.md)",
        description="Run scenarios x fault variations x seeds of embedded lockstep flights on a dask cluster "
                    "(a LocalCluster, one worker process per core, or --scheduler); results are stored as "
                    "they finish (a rerun skips finished runs), then aggregated into report.json and "
                    "report.png.")
    camp.add_argument("campaign", metavar="CAMPAIGN.toml", help="the campaign file (docs/campaigns.md)")
    camp.add_argument("--out", default="out/campaign", metavar="DIR",
                      help="folder for runs.jsonl and the report (default out/campaign)")
    camp.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler, e.g. tcp://host:8786")
    camp.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes (default: cores)")
    camp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    return ap


class _ProgressPrinter:
    def __init__(self, quiet: bool, recorder: FlightRecorder | None) -> None:
        self.quiet = quiet
        self.recorder = recorder
        self.tty = sys.stdout.isatty()
        self.wall0 = time.perf_counter()
        self.last_wall = -1.0
        self.last_t = -1e9

    def __call__(self, p: Progress) -> None:
        if self.quiet:
            return
        wall = time.perf_counter() - self.wall0
        if not self.tty and p.t_us * 1e-6 - self.last_t < 5.0:
            return
        if self.tty and wall - self.last_wall < 0.2:
            return
        self.last_wall, self.last_t = wall, p.t_us * 1e-6
        lost = p.link_state == "lost"  # the vehicle is gone: its last mode and the frozen estimate mean nothing
        pos = "(  -  ,   -  ,   -  )" if p.position_m is None or lost else \
            "({:+6.2f},{:+6.2f},{:+6.2f})".format(*p.position_m)
        err = ""
        if self.recorder is not None and p.position_m is not None and not lost:
            tr = self.recorder.last_truth()
            if tr is not None:
                err = f" err {1000 * math.dist(tr, p.position_m):5.0f} mm"
        sd = f" σ {1000 * p.pos_std_m:4.0f} mm" if math.isfinite(p.pos_std_m) else ""
        mode = "LOST" if lost else p.vehicle_mode
        sd = "" if lost else sd
        line = (f"t {p.t_us * 1e-6:6.1f} s  {p.flight_phase:<13} {mode:<12} {pos}{sd}{err}"
                f"{'' if p.healthy else '  UNHEALTHY'}{'  ' + p.leg if p.leg else ''}  [{wall:5.1f} s wall]")
        if self.tty:
            print("\r" + line.ljust(120)[:150], end="", flush=True)
        else:
            print(line, flush=True)

    def done(self) -> None:
        if self.tty and not self.quiet:
            print()


def _parse_cuts(values: list[str]) -> list[tuple[float, float]]:
    out = []
    for v in values:
        try:
            a, d = v.split(":")
            t0, dur = float(a), float(d)
            if not (t0 >= 0 and dur > 0):
                raise ValueError
        except ValueError:
            raise ConfigError(f"--link-cut {v!r}: expected START:DURATION in s, e.g. 30:5") from None
        out.append((t0, dur))
    return out


def _config(args: argparse.Namespace) -> RuntimeConfig:
    base = load_config(args.config) if args.config else RuntimeConfig()
    comp = replace(base.companion, estimator=args.estimator,
                   telemetry=base.companion.telemetry and not args.no_telemetry)
    return replace(base, companion=comp)


def _failsafe(args: argparse.Namespace, cfg: RuntimeConfig, scenario: Any = None
              ) -> tuple[RuntimeConfig, dict[str, Any]]:
    """The failsafe hook (``--failsafe on``) and the runtime configuration that schedules it at its rate."""
    if args.failsafe == "off":
        return cfg, {}
    from companion.failsafe_runtime import FailsafeConfig, load_failsafe_config
    from launcher.estimators import failsafe_task

    fs = load_failsafe_config(args.config) if args.config else FailsafeConfig()
    if scenario is not None and not (args.config and _has_failsafe_airframe(args.config)):
        from launcher.embedded import failsafe_config_for

        fs = failsafe_config_for(scenario, fs)  # the simulated airframe's model
    if getattr(args, "failsafe_impl", None):
        fs = replace(fs, implementation=args.failsafe_impl)
    if not fs.enabled:
        return cfg, {}
    cfg = replace(cfg, companion=replace(cfg.companion, failsafe_hz=fs.rate_hz))
    return cfg, {"failsafe": failsafe_task(fs)}


def _fs_label(kw: dict[str, Any]) -> str:
    hook = kw.get("failsafe")
    return f"on ({hook.cores.name})" if hook is not None else "off"


def _print_failsafe(kw: dict[str, Any]) -> None:
    hook = kw.get("failsafe")
    if hook is None:
        return
    rep = hook.report()
    tl = rep["timeline"]
    print(f"failsafe: {len(tl)} transition(s)" + ("" if tl else " (stayed normal)")
          + (f", detector {'on' if rep['detector_on'] else 'off'}"))
    for e in tl:
        print(f"  t {e['t_us'] * 1e-6:8.3f} s  {e['from']} -> {e['to']}: {e['reason']}"
              + (f" ({e['detail']})" if e["detail"] else ""))


def _print_truth(events: list[tuple[int, str, str]]) -> None:
    """The simulated vehicle's own account: faults, contacts (a crash is the flight's outcome, whatever the
    autopilot reports after it)."""
    shown = [e for e in events if e[1] != "liftoff"]
    if not shown:
        return
    print("simulated vehicle (truth):")
    for t, kind, detail in shown:
        print(f"  t {t * 1e-6:8.3f} s  {'CRASH' if kind == 'crash' else kind}" + (f": {detail}" if detail else ""))


def _has_failsafe_airframe(path: str) -> bool:
    import tomllib

    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    table = doc.get("failsafe", {})
    return isinstance(table, dict) and "airframe" in table


def _write_outputs(recorder: FlightRecorder, out_dir: Path, stem: str, plot_png: bool,
                   extra: dict[str, Any], log_format: str = "npz") -> tuple[Path, Path | None, Path, Any]:
    out_dir.mkdir(parents=True, exist_ok=True)
    if log_format in ("mcap", "both"):
        path = recorder.save(out_dir / f"{stem}.mcap")
        if log_format == "both":
            print(f"MCAP flight log {path}")
    if log_format != "mcap":
        path = recorder.save(out_dir / f"{stem}.npz")
    log = load_log(path)
    summary = summarize(log)
    summary.extra.update(extra)
    png = plot(log, out_dir / f"{stem}.png") if plot_png else None
    js = out_dir / f"{stem}_summary.json"
    js.write_text(json.dumps(_json_safe(summary.as_dict()), indent=1, sort_keys=True))
    return path, png, js, summary


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _wall_profile(report: RunReport) -> dict[str, Any]:
    return {s.name: {"exec_p50_us": round(s.exec_p50_us, 1), "exec_max_us": round(s.exec_max_us, 1)}
            for s in report.scheduler}


def _outcome_line(report: RunReport) -> str:
    """How the run ended, in one line (no traceback whatever the exit path)."""
    out = report.outcome
    if out is None:
        return "uwb-companion: run ended (no flight)"
    return f"uwb-companion: flight {out.phase.value}" + (f": {out.reason}" if out.reason else "")


def _exit_code(report: RunReport, stopped: bool) -> int:
    out = report.outcome
    if out is None or stopped:
        return 0
    return 0 if out.phase in (FlightPhase.LANDED, FlightPhase.PLAN) else 1


def _cmd_fly(args: argparse.Namespace) -> int:
    cfg = _config(args)
    cuts = _parse_cuts(args.link_cut)
    if args.connect:
        return _fly_external(args, cfg)
    from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

    scenario = embedded_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
    cfg = runtime_config_for(scenario, cfg, hover_s=args.hover, laps=args.laps)
    cfg, kw = _failsafe(args, cfg, scenario)
    recorder = live_recorder(FlightRecorder(), args.foxglove, flightlog, anchors=cfg.anchors)
    printer = _ProgressPrinter(args.quiet, recorder)
    mode = "lockstep" if args.speed is None else f"wall clock x{args.speed:g}"
    tel = cfg.telemetry
    print(f"uwb-companion: embedded SITL ({mode}), scenario {scenario.name}, seed {scenario.seed}, pattern "
          f"{cfg.flight.pattern}, estimator {cfg.companion.estimator}"
          + (f", telemetry {tel.prefix}/{tel.vehicle} on {', '.join(tel.listen)}"
             if cfg.companion.telemetry else "") + f", failsafe {_fs_label(kw)}", flush=True)
    stem = f"companion_{scenario.name}_seed{scenario.seed}"
    try:
        res = fly_embedded(scenario, cfg, speed=args.speed, recorder=recorder, on_progress=printer,
                           link_cuts_s=cuts, handle_signals=True, companion_kwargs=kw)
    except (VehicleNotFound, TelemetryError, ConfigError):
        raise
    except Exception as err:  # noqa: BLE001 - the simulation itself failed: keep what was recorded
        printer.done()
        return _salvage(recorder, Path(args.out), stem, err)
    printer.done()
    extra = {"wall_s": res.wall_s, "sim_s": res.sim_s, "real_time_factor": res.real_time_factor,
             "sitl_wall_s": res.sitl_wall_s, "task_exec_us": _wall_profile(res.report)}
    if kw:
        extra["failsafe"] = kw["failsafe"].report()
    extra["vehicle_events"] = [{"t_us": t, "kind": k, "detail": d} for t, k, d in res.vehicle_events]
    path, png, js, summary = _write_outputs(recorder, Path(args.out), stem, not args.no_plot, extra,
                                            args.log_format)
    print(summary.text())
    _print_failsafe(kw)
    _print_truth(res.vehicle_events)
    print(f"flight log {path}" + (f", plot {png}" if png else "") + f", summary {js}")
    print(_outcome_line(res.report))
    return 1 if res.crashed else _exit_code(res.report, bool(res.stopped_by))


def _salvage(recorder: FlightRecorder, out_dir: Path, stem: str, err: Exception) -> int:
    """The run raised outside the companion (the SITL): write the log recorded so far, say why in one line."""
    reason = " ".join(f"{type(err).__name__}: {err}".split())
    recorder.meta["flight"] = {"phase": "failed", "reason": f"run aborted: {reason}"}
    try:
        path, _png, js, summary = _write_outputs(recorder, out_dir, stem, False, {})
        print(summary.text())
        print(f"flight log {path}, summary {js}")
    except Exception as werr:  # noqa: BLE001 - nothing usable was recorded
        print(f"uwb-companion: no flight log written ({type(werr).__name__}: {werr})", file=sys.stderr)
    print(f"uwb-companion: flight failed: run aborted: {reason}")
    return 1


def _fly_external(args: argparse.Namespace, cfg: RuntimeConfig) -> int:
    if args.config is None:  # take anchors, airframe and pattern from the scenario (our own SITL, typically)
        from launcher.embedded import embedded_scenario, runtime_config_for

        scenario = embedded_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
        cfg = runtime_config_for(scenario, cfg, hover_s=args.hover, laps=args.laps)
        name = scenario.name
    else:
        scenario = None
        fl = cfg.flight
        cfg = replace(cfg, flight=replace(fl, hover_s=args.hover if args.hover is not None else fl.hover_s,
                                          laps=args.laps if args.laps is not None else fl.laps))
        name = Path(args.config).stem
    speed = args.speed if args.speed is not None else 1.0
    cfg, kw = _failsafe(args, cfg, scenario if args.config is None else None)
    recorder = live_recorder(FlightRecorder(), args.foxglove, flightlog, anchors=cfg.anchors)
    printer = _ProgressPrinter(args.quiet, recorder)
    print(f"uwb-companion: vehicle at {args.connect} (wall clock x{speed:g}), pattern {cfg.flight.pattern}, "
          f"estimator {cfg.companion.estimator}, failsafe {_fs_label(kw)}", flush=True)
    from sitl.clock import ScaledTimeLoop, frozen_startup_heap

    est_factory = estimator_factory(cfg)
    est_factory(cfg)  # loads the backend's compiled kernels before the clock runs (not while the vehicle streams)
    stopped = [False]

    async def main() -> RunReport:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()

        def on_signal() -> None:
            stopped[0] = True
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal)
        comp = Companion(cfg, recorder=recorder, on_progress=printer, truth=True,
                         estimator_factory=est_factory, **kw)
        return await comp.run(args.connect, stop=stop)

    wall0 = time.perf_counter()
    with frozen_startup_heap(), asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(speed)) as runner:
        report = runner.run(main())
    printer.done()
    recorder.meta.setdefault("run", {}).update({"mode": "external", "url": args.connect, "speed": speed,
                                                "scenario": name})
    extra = {"wall_s": time.perf_counter() - wall0, "task_exec_us": _wall_profile(report)}
    if kw:
        extra["failsafe"] = kw["failsafe"].report()
    path, png, js, summary = _write_outputs(recorder, Path(args.out), f"companion_{name}_external",
                                            not args.no_plot, extra, args.log_format)
    print(summary.text())
    _print_failsafe(kw)
    print(f"flight log {path}" + (f", plot {png}" if png else "") + f", summary {js}")
    print(_outcome_line(report))
    return _exit_code(report, stopped[0])


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "fly":
            return _cmd_fly(args)
        if args.command == "campaign":
            from launcher.campaign import main_campaign

            return main_campaign(args.campaign, args.out, args.scheduler, args.workers, args.quiet)
    except (ConfigError, ValueError) as err:
        print(f"uwb-companion: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    except VehicleNotFound as err:
        print(f"\nuwb-companion: {err}", file=sys.stderr)
        return 3
    except TelemetryError as err:
        print(f"\nuwb-companion: {err} (use --no-telemetry, or another [telemetry] listen endpoint)",
              file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("\nuwb-companion: interrupted", file=sys.stderr)
        return 130
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
