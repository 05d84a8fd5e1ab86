"""``uwb-sitl``: the SITL vehicle's command line.

    uwb-sitl simulate [--scenario NAME|FILE] [--seed N] [--duration S] [--log PATH] [--plot PATH]
    uwb-sitl scenarios

``simulate`` flies a scenario offline with the truth-feedback controller (no flight stack, no network), prints a
summary and writes the flight log and a plot.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from sitl.config import ConfigError

__all__ = ["main"]


def _progress_printer(label: str, stream=sys.stderr):  # noqa: ANN001, ANN202
    start = time.perf_counter()

    def report(fraction: float) -> None:
        elapsed = time.perf_counter() - start
        stream.write(f"\r{label}: {fraction * 100:5.1f} %  ({elapsed:5.1f} s wall)")
        if fraction >= 1.0:
            stream.write("\n")
        stream.flush()

    return report


def _cmd_simulate(args: argparse.Namespace) -> int:
    from sitl.flight import fly, summarise
    from sitl.scenario import load_scenario

    overrides: dict = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.duration is not None:
        overrides["duration_s"] = args.duration
    scenario = load_scenario(args.scenario, overrides or None)
    progress = None if args.quiet else _progress_printer(f"simulating {scenario.name}")
    t0 = time.perf_counter()
    log = fly(scenario, progress=progress)
    wall = time.perf_counter() - t0
    summary = summarise(log)
    print("\n".join(summary.lines()))
    print(f"  real-time factor {scenario.duration_s / wall:.1f}x ({wall:.1f} s wall)")
    out_dir = Path(args.out)
    log_path = Path(args.log) if args.log else out_dir / f"{scenario.name}_seed{scenario.seed}.npz"
    log.save(log_path)
    print(f"  flight log: {log_path}")
    if not args.no_plot:
        from sitl.plot import plot_flight

        plot_path = Path(args.plot) if args.plot else log_path.with_suffix(".png")
        plot_flight(log, plot_path)
        print(f"  plot: {plot_path}")
    return 1 if summary.crashed and not args.allow_crash else 0


def _cmd_scenarios(_: argparse.Namespace) -> int:
    from sitl.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        print(f"{name:22s} {sc.duration_s:6.0f} s  {sc.vehicle.name}  {sc.description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uwb-sitl",
        description="Python SITL quadrocopter with the thesis rotor/aero models, 1 kHz IMU and a UWB "
        "two-way-ranging tag.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="fly a scenario offline and record a flight log",
                         description="Fly a scenario with the truth-feedback controller, print a summary, "
                         "write the flight log (.npz, docs/flightlog.md) and a PNG plot.")
    sim.add_argument("--scenario", default="hover", help="bundled scenario name or path to a .toml (default: hover)")
    sim.add_argument("--seed", type=int, help="override the scenario's seed")
    sim.add_argument("--duration", type=float, help="override the scenario's duration, s")
    sim.add_argument("--out", default="out", help="directory for the log and plot (default: out/)")
    sim.add_argument("--log", help="flight log path (default: OUT/<scenario>_seed<N>.npz)")
    sim.add_argument("--plot", help="plot path (default: next to the log, .png)")
    sim.add_argument("--no-plot", action="store_true", help="do not write a plot")
    sim.add_argument("--allow-crash", action="store_true", help="exit 0 even if the vehicle crashed")
    sim.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    sim.set_defaults(func=_cmd_simulate)
    lst = sub.add_parser("scenarios", help="list the bundled scenarios")
    lst.set_defaults(func=_cmd_scenarios)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as err:
        print(f"uwb-sitl: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("uwb-sitl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
