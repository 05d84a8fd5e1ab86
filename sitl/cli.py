"""``uwb-sitl``: the SITL vehicle's command line.

    uwb-sitl [serve] [--scenario NAME|FILE] [-i N] [--speed X] [--param NAME=VALUE ...]
             [--signing-key FILE] [--signing-state FILE] [--setup-signing-links gcs,onboard|none]
    uwb-sitl simulate [--scenario NAME|FILE] [--seed N] [--duration S] [--log PATH] [--plot PATH]
    uwb-sitl scenarios

``serve`` (the default) runs the emulated PX4 SITL on PX4's UDP ports until stopped: MAVSDK, pymavlink and
QGroundControl connect to it as to PX4 SITL. ``simulate`` flies a scenario offline with the truth-feedback
controller (no flight stack, no network), prints a summary and writes the flight log and a plot.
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


def _parse_params(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value) if any(c in value for c in ".eE") else int(value)
        except ValueError:
            raise ConfigError(f"--param {item!r}: expected NAME=VALUE with a number, e.g. COM_DL_LOSS_T=5") from None
    return out


def _cmd_serve(args: argparse.Namespace) -> int:
    import asyncio
    import signal
    from dataclasses import replace

    from sitl.clock import ScaledTimeLoop, frozen_startup_heap
    from sitl.fc.boot import process_age_us
    from sitl.mavlink.transport import SigningFileError, SigningStateFile, px4_sitl_links, read_key_file
    from sitl.runner import SitlInstance, serve_udp
    from sitl.scenario import load_scenario

    overrides: dict = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.profile:
        overrides.setdefault("px4", {})["profile"] = args.profile
    scenario = load_scenario(args.scenario, overrides or None)
    params = _parse_params(args.param)
    setup_links = tuple(n.strip() for n in args.setup_signing_links.split(",") if n.strip() not in ("", "none"))
    for n in setup_links:
        if n not in ("gcs", "onboard"):
            raise ConfigError(f"--setup-signing-links {args.setup_signing_links!r}: links are 'gcs' and 'onboard' "
                              "(comma-separated) or 'none'")
    try:
        key = read_key_file(args.signing_key) if args.signing_key else None
        state_path = args.signing_state or (f"{args.signing_key}.state" if args.signing_key else None)
        state = SigningStateFile(state_path, configured_key=key) if state_path else None
    except SigningFileError as err:
        raise ConfigError(str(err)) from None
    try:
        instance = SitlInstance(scenario, instance=args.instance, speed_factor=args.speed, signing_key=key,
                                signing_state=state, setup_signing_links=setup_links, log_dir=args.log_dir,
                                boot_elapsed_us=round(process_age_us() * args.speed))
    except OSError as err:
        raise ConfigError(f"--log-dir {args.log_dir}: {err.strerror or err}") from None
    for name, value in params.items():
        if name not in instance.params:
            raise ConfigError(f"--param {name}: not a PX4 v1.16 parameter")
        if not instance.params.set(name, value):
            raise ConfigError(f"--param {name}={value}: refused (out of range or wrong type)")

    async def main() -> int:
        links = px4_sitl_links(args.instance, bind_host=args.bind_host, remote_host=args.partner_host)
        if args.gcs_remote_port is not None:
            links = [replace(lk, remote_port=args.gcs_remote_port) if lk.name == "gcs" else lk for lk in links]
        server = await serve_udp(instance, links)
        live = None
        if args.foxglove is not None:
            from sitl.foxglove_live import LiveStreamError, VehicleStream
            try:
                live = VehicleStream(instance, port=args.foxglove)
            except LiveStreamError as err:
                await server.close()
                raise ConfigError(str(err)) from None
            live_task = asyncio.create_task(live.run())
        print(f"uwb-sitl: PX4 v1.16 SITL emulation, scenario {scenario.name}, instance {args.instance} "
              f"(MAV_SYS_ID {instance.params.get_int('MAV_SYS_ID')}), speed x{args.speed:g}")
        for line in server.client_urls():
            print(f"  {line}")
        if instance.endpoint.signing is not None:
            print("  MAVLink 2 signing required: unsigned frames are refused except RADIO_STATUS, ADSB_VEHICLE, "
                  "COLLISION")
        if instance.logger is not None:
            print(f"  ULog: one log_NNN.ulg per armed period in {instance.logger.log_dir} (MAVLink log download)")
        if live is not None:
            print(f"  Foxglove live stream (truth, anchors, events) on {live.url}")
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):  # before the banner's last line: a stop right after it is clean
            loop.add_signal_handler(sig, stop.set)
        print("  Ctrl-C to stop", flush=True)
        try:
            if args.duration is not None:
                try:
                    async with asyncio.timeout(args.duration):
                        await stop.wait()
                except TimeoutError:
                    pass
            else:
                await stop.wait()
        finally:
            if live is not None:
                live_task.cancel()
            await server.close()
            closed = instance.close_log()
            if closed is not None:
                print(f"uwb-sitl: closed the log of the armed period, {closed}", flush=True)
        print(f"uwb-sitl: stopped at t = {instance.now_us / 1e6:.1f} s", flush=True)
        report = instance.endpoint.signing_report()
        if instance.endpoint.signing is not None or any(v["signed"] for v in report.values()):
            print("uwb-sitl: signing " + ", ".join(
                f"{link}: {v['signed']} signed, {v['unsigned_rejected']} unsigned refused, "
                f"{v['bad_signature']} bad signature" for link, v in report.items()), flush=True)
        return 0

    with frozen_startup_heap(), asyncio.Runner(loop_factory=lambda: ScaledTimeLoop(args.speed)) as runner:
        return runner.run(main())  # the start-up heap frozen: no full collection walks it while serving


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
    sub = parser.add_subparsers(dest="command")
    srv = sub.add_parser("serve", help="run the emulated PX4 SITL on UDP (default)",
                         description="Run the emulated PX4 v1.16 SITL on PX4's UDP ports (onboard 14580 -> 14540, "
                         "GCS 18570 -> 14550, offset by the instance) until stopped with Ctrl-C or SIGTERM.")
    srv.add_argument("--scenario", default="sitl_default",
                     help="bundled scenario name or path to a .toml (default: sitl_default)")
    srv.add_argument("-i", "--instance", type=int, default=0, help="PX4 instance: ports and MAV_SYS_ID offset")
    srv.add_argument("--speed", type=float, default=1.0, help="speed factor (simulated s per wall s, default 1)")
    srv.add_argument("--seed", type=int, help="override the scenario's seed")
    srv.add_argument("--profile", choices=("headless", "strict"), help="override the scenario's PX4 profile")
    srv.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="set a PX4 parameter at boot (repeatable), e.g. --param COM_DL_LOSS_T=5")
    srv.add_argument("--bind-host", default="127.0.0.1", help="local address to bind (default 127.0.0.1)")
    srv.add_argument("--partner-host", default="127.0.0.1", help="initial partner address (default 127.0.0.1)")
    srv.add_argument("--gcs-remote-port", type=int, help="where the GCS link sends until a GCS talks to it "
                     "(default 14550, as PX4)")
    srv.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    srv.add_argument("--log-dir", metavar="DIR", help="write a ULog (log_NNN.ulg) per armed period to DIR and serve "
                     "them over MAVLink's log protocol (default: no logging)")
    srv.add_argument("--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
                     help="serve the vehicle's truth, anchors and events live to Foxglove / Lichtblick on "
                     "ws://127.0.0.1:PORT (default 8765; docs/telemetry.md)")
    srv.add_argument("--signing-key", metavar="FILE", help="require MAVLink 2 signing with the 32-byte key in FILE "
                     "(64 hex digits, readable by its owner only)")
    srv.add_argument("--signing-state", metavar="FILE", help="signing state file: the timestamp, and a key set by "
                     "SETUP_SIGNING, kept across restarts (default: the key file's name + .state)")
    srv.add_argument("--setup-signing-links", default="gcs", metavar="LINKS",
                     help="links on which SETUP_SIGNING may set the key: comma-separated 'gcs', 'onboard', or "
                     "'none' (default: gcs)")
    srv.set_defaults(func=_cmd_serve)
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
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["serve", *argv]  # `uwb-sitl` alone serves, like `make px4_sitl`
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
