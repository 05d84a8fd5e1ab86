"""``uwb-monitor``: a live terminal view of one or more vehicles' Zenoh telemetry.

::

    uwb-monitor                                  # peer, connects to tcp/127.0.0.1:7447, all vehicles
    uwb-monitor --connect tcp/192.168.1.10:7447 --vehicle 1 --vehicle 2
    uwb-monitor --config companion/telemetry/zenoh_router.example.toml
    uwb-monitor --once                           # print one view after 1.5 s and exit
    uwb-monitor --duration 10 --json             # collect for 10 s, print per-vehicle statistics as JSON

On a terminal the view refreshes in place (plain ANSI escapes, no curses); when stdout is not a terminal
it prints one line per vehicle per refresh instead. Ctrl-C (or SIGTERM) exits cleanly with status 0.
Exit status: 0 done / interrupted; 1 ``--once`` saw no vehicle; 2 bad arguments or configuration, or the
session could not be opened.

`render` and `render_lines` are pure functions of a `FleetState` and the time, so the view is tested from
recorded records without a network.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from .config import DEFAULT_ENDPOINT, ConfigError, TelemetryConfig, check_endpoint, load_config, zenoh_config
from .keys import KeyExprError, Topic, check_chunk, check_prefix
from .records import (
    FailsafeMode,
    FailsafeRecord,
    HealthRecord,
    LinkState,
    RangeRecord,
    SchedRecord,
    SetpointRecord,
    StateFlag,
    StateRecord,
    TrajectoryRecord,
    VehicleRecord,
)
from .subscriber import FleetState, TelemetrySubscriber, VehicleView

__all__ = ["main", "render", "render_lines", "build_parser"]

_RESET, _BOLD, _DIM = "\x1b[0m", "\x1b[1m", "\x1b[2m"
_RED, _GREEN, _YELLOW, _CYAN = "\x1b[31m", "\x1b[32m", "\x1b[33m", "\x1b[36m"

_RATE_TOPICS = (Topic.STATE, Topic.RANGE, Topic.SETPOINT, Topic.HEALTH, Topic.FAILSAFE, Topic.VEHICLE,
                Topic.SCHED)
_SHORT = {Topic.STATE: "state", Topic.RANGE: "range", Topic.SETPOINT: "setpoint", Topic.HEALTH: "health",
          Topic.FAILSAFE: "failsafe", Topic.VEHICLE: "vehicle", Topic.SCHED: "sched",
          Topic.TRAJECTORY: "traj", Topic.EVENT: "event"}


# ---------------------------------------------------------------------------------------------------
# rendering (pure)
# ---------------------------------------------------------------------------------------------------


def _n(x: float, fmt: str = "{:.2f}") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _c(on: bool, code: str, text: str) -> str:
    return f"{code}{text}{_RESET}" if on else text


def _age(v: VehicleView, t: Topic, now_s: float) -> str:
    tv = v.topics.get(t)
    if tv is None or tv.last_rx_s is None:
        return "never"
    return f"{max(0.0, now_s - tv.last_rx_s):.2f} s ago"


def _views(fleet: FleetState | Mapping[str, VehicleView]) -> list[VehicleView]:
    vs = fleet.vehicles if isinstance(fleet, FleetState) else fleet
    return [vs[k] for k in sorted(vs, key=lambda s: (len(s), s))]


def _presence(v: VehicleView, color: bool) -> str:
    if v.alive is True:
        return _c(color, _GREEN + _BOLD, "ALIVE")
    if v.alive is False:
        return _c(color, _RED + _BOLD, "GONE")
    return _c(color, _YELLOW, "no token")


def _block(v: VehicleView, now_s: float, color: bool) -> list[str]:
    name = f"{v.prefix}/{v.vehicle}" if v.prefix else v.vehicle
    age = v.age_s(now_s)
    head = (f"{_c(color, _BOLD, name)}  {_presence(v, color)}   last update "
            f"{'never' if age is None else f'{age:.2f} s ago'}")
    if v.alive is False and v.alive_changed_s is not None:
        head += f"   (gone {max(0.0, now_s - v.alive_changed_s):.1f} s)"
    out = [head]

    st = v.last.get(Topic.STATE)
    if isinstance(st, StateRecord):
        p, vel, sd = st.position_m, st.velocity_m_s, st.position_std_m
        f7, f3 = "{:7.3f}", "{:.3f}"
        out.append(f"  estimate  t {st.time_us * 1e-6:.3f} s  pos E {_n(p[0], f7)} N {_n(p[1], f7)} "
                   f"U {_n(p[2], f7)} m  σ {_n(sd[0], f3)} {_n(sd[1], f3)} {_n(sd[2], f3)} m")
        yaw = math.degrees(st.yaw_rad) if all(math.isfinite(q) for q in st.q_wxyz) else math.nan
        out.append(f"            vel E {_n(vel[0])} N {_n(vel[1])} U {_n(vel[2])} m/s  "
                   f"yaw {_n(yaw, '{:.1f}')}°  phase {st.phase.name.lower()}  mode {st.mode.name}  "
                   f"anchors {st.anchors_active}")
        names = [f.name for f in StateFlag if f in st.flags and f.value]
        healthy = bool(st.flags & StateFlag.HEALTHY)
        flags = " ".join(n for n in names if n != "HEALTHY") or "-"
        word = _c(color, _GREEN if healthy else _RED, "HEALTHY" if healthy else "UNHEALTHY")
        out.append(f"  state     {word}  flags {flags}")
    else:
        out.append(f"  estimate  {_c(color, _DIM, 'no state received')}")

    h = v.last.get(Topic.HEALTH)
    if isinstance(h, HealthRecord):
        rej = sum(h.rejected.values())
        line = (f"  health    {'healthy' if h.healthy else _c(color, _YELLOW, 'unhealthy')}  {h.phase} "
                f"mode {h.mode}  range ratio {_n(h.range_test_ratio)}  NIS {_n(h.range_nis_mean)}  "
                f"anchors {h.active_anchors}/{len(h.anchors)}  rejected {rej}  "
                f"resets {sum(h.resets.values())}")
        if h.flags:
            line += f"  [{' '.join(h.flags)}]"
        out.append(line)

    if v.anchors:
        parts = []
        for aid in sorted(v.anchors)[:8]:
            r: RangeRecord = v.anchors[aid]
            mark = "ok" if r.accepted else r.reason.name.lower()
            parts.append(f"#{aid} {_n(r.range_m, '{:.3f}')} m {mark}")
        out.append("  ranges    " + "  ".join(parts))

    fs = v.last.get(Topic.FAILSAFE)
    if isinstance(fs, FailsafeRecord):
        normal = fs.mode is FailsafeMode.NORMAL
        mode = _c(color, _GREEN if normal else _RED + _BOLD, fs.mode.name)
        line = (f"  failsafe  {mode} ({fs.controller.name.lower()}) "
                f"for {(fs.time_us - fs.since_us) * 1e-6:.1f} s  reason {fs.reason.name.lower()}")
        if math.isfinite(fs.time_left_s):
            line += f"  left {fs.time_left_s:.1f} s"
        if fs.failed_propellers:
            line += f"  failed rotors {sorted(fs.failed_propellers)}"
        if fs.motors_off:
            line += "  MOTORS OFF"
        out.append(line)

    vh = v.last.get(Topic.VEHICLE)
    if isinstance(vh, VehicleRecord):
        link = vh.link_state.name.lower()
        if vh.link_state is not LinkState.CONNECTED:
            link = _c(color, _RED, link)
        batt = f"{_n(vh.battery_voltage_v)} V"
        if math.isfinite(vh.battery_remaining):
            batt += f" {vh.battery_remaining * 100:.0f} %"
        out.append(f"  vehicle   {'ARMED' if vh.armed else 'disarmed'}  {vh.px4_mode}  "
                   f"{vh.landed_state.name.lower()}  battery {batt}  link {link}  heartbeat "
                   f"{_n(vh.heartbeat_age_s)} s")

    tr = v.last.get(Topic.TRAJECTORY)
    sp = v.last.get(Topic.SETPOINT)
    if isinstance(tr, TrajectoryRecord) or isinstance(sp, SetpointRecord):
        line = "  traj      "
        if isinstance(tr, TrajectoryRecord):
            if isinstance(sp, SetpointRecord):
                t_now = sp.time_us
            else:
                t_now = st.time_us if isinstance(st, StateRecord) else tr.t_start_us
            el = min(max((t_now - tr.t_start_us) * 1e-6, 0.0), tr.duration_s)
            line += (f"{tr.kind.name} leg {tr.segment_index + 1}/{tr.segment_count} (#{tr.segment_id})  "
                     f"t {el:.2f}/{tr.duration_s:.2f} s  ")
        if isinstance(sp, SetpointRecord):
            q = sp.position_m
            line += f"setpoint E {_n(q[0])} N {_n(q[1])} U {_n(q[2])} m"
        out.append(line.rstrip())

    rates = []
    for t in _RATE_TOPICS:
        tv = v.topics.get(t)
        if tv is not None and tv.count:
            rates.append(f"{_SHORT[t]} {tv.rate_hz(now_s):.1f}")
    lost = sum(tv.lost for tv in v.topics.values())
    line = f"  rates Hz  {'  '.join(rates) or '-'}   lost {lost}  decode errors {v.decode_errors}"
    out.append(line if not (lost or v.decode_errors) else _c(color, _YELLOW, line))
    if v.last_error:
        out.append(f"  error     {v.last_error}")

    sc = v.last.get(Topic.SCHED)
    if isinstance(sc, SchedRecord) and sc.tasks:
        parts = [f"{t.name} {t.rate_hz:.0f}/{t.target_rate_hz:.0f} Hz p99 {t.lateness_p99_us:.0f} µs "
                 f"max {t.lateness_max_us:.0f} µs missed {t.missed_deadlines}" for t in sc.tasks[:4]]
        out.append("  sched     " + " | ".join(parts))

    if v.status is not None:
        topics = v.status.get("topics", {})
        dropped = sum(int(d.get("dropped", 0)) for d in topics.values() if isinstance(d, dict))
        extra = json.dumps(v.status.get("status", {}), separators=(",", ":"))[:60]
        out.append(f"  status    uptime {_n(v.status.get('uptime_s'), '{:.1f}')} s  "
                   f"dropped at source {dropped}  {extra}")

    for e in list(v.events)[-3:]:
        sev = e.severity.name
        if e.severity <= 3:
            sev = _c(color, _RED, sev)
        elif e.severity == 4:
            sev = _c(color, _YELLOW, sev)
        text = e.text if e.text.startswith(f"{e.source}: ") else f"{e.source}: {e.text}"  # the source once
        out.append(f"  event     {e.time_us * 1e-6:.3f} s [{sev}] {text}")
    return out


def render(fleet: FleetState | Mapping[str, VehicleView], now_s: float, *, color: bool = False,
           title: str = "") -> str:
    """The multi-line view of every vehicle (pure; `now_s` on the same clock as the receive times)."""
    lock = fleet.lock if isinstance(fleet, FleetState) else None
    if lock is not None:
        lock.acquire()
    try:
        views = _views(fleet)
        lines = [_c(color, _CYAN, title)] if title else []
        if not views:
            lines.append("no vehicle seen yet")
        for v in views:
            lines.extend(_block(v, now_s, color))
            lines.append("")
        return "\n".join(lines).rstrip("\n") + "\n"
    finally:
        if lock is not None:
            lock.release()


def render_lines(fleet: FleetState | Mapping[str, VehicleView], now_s: float) -> list[str]:
    """One plain line per vehicle (the non-terminal output)."""
    lock = fleet.lock if isinstance(fleet, FleetState) else None
    if lock is not None:
        lock.acquire()
    try:
        out = []
        for v in _views(fleet):
            alive = {True: "alive", False: "gone", None: "?"}[v.alive]
            parts = [f"{v.prefix}/{v.vehicle}" if v.prefix else v.vehicle, alive]
            st = v.last.get(Topic.STATE)
            stv = v.topics.get(Topic.STATE)
            if isinstance(st, StateRecord):
                p = st.position_m
                parts.append(f"state {stv.rate_hz(now_s) if stv else 0.0:.1f}Hz "
                             f"pos {_n(p[0])},{_n(p[1])},{_n(p[2])} sd {_n(st.position_std_m[0], '{:.3f}')} "
                             f"{'healthy' if st.flags & StateFlag.HEALTHY else 'UNHEALTHY'}")
            fs = v.last.get(Topic.FAILSAFE)
            if isinstance(fs, FailsafeRecord):
                parts.append(f"failsafe={fs.mode.name.lower()}")
            vh = v.last.get(Topic.VEHICLE)
            if isinstance(vh, VehicleRecord):
                parts.append(f"{'armed' if vh.armed else 'disarmed'} {vh.px4_mode} "
                             f"link={vh.link_state.name.lower()}")
            age = v.age_s(now_s)
            parts.append("age never" if age is None else f"age {age:.2f}s")
            parts.append(f"lost {sum(tv.lost for tv in v.topics.values())} errors {v.decode_errors}")
            out.append(" ".join(parts))
        return out
    finally:
        if lock is not None:
            lock.release()


# ---------------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uwb-monitor",
        description="Live terminal view of UWB companions' Zenoh telemetry (presence, estimate, health, "
                    "rates, failsafe, vehicle status).",
        epilog="Exit status: 0 ok or interrupted, 1 --once saw no vehicle, 2 bad arguments/config/session.")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT}, or the "
                        "config's connect list)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="also listen on this endpoint (repeatable; default: do not listen)")
    p.add_argument("--mode", choices=("peer", "client"), help="zenoh mode (default peer, or the config's)")
    p.add_argument("--config", metavar="FILE",
                   help="telemetry TOML ([telemetry] table: prefix, mode, connect)")
    p.add_argument("--prefix", help="key prefix (default uwb, or the config's)")
    p.add_argument("--vehicle", action="append", metavar="ID",
                   help="vehicle id to show (repeatable; default all)")
    p.add_argument("--once", action="store_true",
                   help="collect for --duration (default 1.5 s), print one view, exit")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--interval", type=float, default=0.5, metavar="S", help="refresh period (default 0.5 s)")
    p.add_argument("--json", action="store_true",
                   help="no live view; print per-vehicle statistics as JSON at the end")
    p.add_argument("--no-color", action="store_true", help="no ANSI colours")
    p.add_argument("--web", action="store_true",
                   help="serve the web dashboard (floor map, health, failsafe timeline, plots) instead of the "
                        "terminal view; docs/telemetry.md")
    p.add_argument("--host", default="127.0.0.1", help="--web: address to serve on (default 127.0.0.1, loopback)")
    p.add_argument("--port", type=int, default=8080, help="--web: TCP port (default 8080)")
    p.add_argument("--anchors", metavar="FILE",
                   help="--web: TOML with [[anchors]] id, position_m (e.g. the companion configuration) for the map")
    return p


def _config(args: argparse.Namespace) -> TelemetryConfig:
    if args.config:
        base = load_config(args.config)
    else:
        base = TelemetryConfig(listen=(), connect=(DEFAULT_ENDPOINT,))
    prefix = args.prefix if args.prefix is not None else base.prefix
    try:
        check_prefix(prefix, "--prefix")
        for v in args.vehicle or []:
            check_chunk(v, "--vehicle")
    except KeyExprError as err:
        raise ConfigError(str(err)) from None
    connect = tuple(args.connect) if args.connect else (base.connect or (DEFAULT_ENDPOINT,))
    listen = tuple(args.listen or ())
    for ep in (*connect, *listen):
        check_endpoint(ep, "--connect" if ep in connect else "--listen")
    mode = args.mode or base.mode
    return base.with_(prefix=prefix, mode=mode, connect=connect,
                      listen=listen if mode == "peer" else (), listen_all_interfaces=True)


def _serve_web(args: argparse.Namespace, cfg: TelemetryConfig, session: Any, anchors: tuple[Any, ...]) -> int:
    from .web.server import serve

    sel = ",".join(args.vehicle) if args.vehicle else "*"
    try:
        serve(session, prefix=cfg.prefix, vehicles=args.vehicle, host=args.host, port=args.port, anchors=anchors,
              title=f"uwb-monitor {cfg.prefix}/{sel}", duration_s=args.duration,
              on_ready=lambda url: print(f"uwb-monitor: dashboard of {cfg.prefix}/{sel}/** on {url}", flush=True))
    except OSError as e:
        print(f"uwb-monitor: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0


def _on_term(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    err = sys.stderr
    if args.interval <= 0 or (args.duration is not None and args.duration < 0):
        print("uwb-monitor: error: --interval must be > 0 and --duration >= 0 (seconds)", file=err)
        return 2
    try:
        cfg = _config(args)
    except ConfigError as e:
        print(f"uwb-monitor: error: {e}", file=err)
        return 2
    anchors: tuple[Any, ...] = ()
    if args.web:
        from .web.model import anchors_from_file

        if not 0 <= args.port <= 65535:
            print(f"uwb-monitor: error: --port {args.port}: expected 0..65535", file=err)
            return 2
        if args.anchors:
            try:
                anchors = anchors_from_file(args.anchors)
            except ValueError as e:
                print(f"uwb-monitor: error: {str(e).splitlines()[0]}", file=err)
                return 2
    import zenoh

    try:
        session = zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as e:
        print(f"uwb-monitor: error: cannot open the zenoh session (connect {list(cfg.connect)}): "
              f"{str(e).split(' at /')[0]}", file=err)
        return 2
    if args.web:
        return _serve_web(args, cfg, session, anchors)
    previous = signal.signal(signal.SIGTERM, _on_term)
    tty = sys.stdout.isatty() and not args.json and not args.once
    color = sys.stdout.isatty() and not args.no_color and not args.json
    duration = args.duration if args.duration is not None else (1.5 if args.once else None)
    sel = ",".join(args.vehicle) if args.vehicle else "*"
    title = f"uwb-monitor  {cfg.prefix}/{sel}  via {', '.join(cfg.connect)}"
    sub = TelemetrySubscriber(session, prefix=cfg.prefix, vehicles=args.vehicle)
    t0 = time.monotonic()
    interrupted = False
    try:
        sub.start()
        print(f"uwb-monitor: subscribed to {cfg.prefix}/{sel}/** via {', '.join(cfg.connect)}", file=err,
              flush=True)
        if tty:
            sys.stdout.write("\x1b[?25l")
        next_status = t0
        while True:
            now = time.monotonic()
            if now >= next_status:
                sub.query_status(timeout_s=0.3)
                next_status = now + 5.0
            if duration is not None and now - t0 >= duration:
                break
            if not (args.json or args.once):
                now = time.monotonic()
                if tty:
                    sys.stdout.write("\x1b[H\x1b[J" + render(sub.fleet, now, color=color, title=title))
                else:
                    stamp = time.strftime("%H:%M:%S")
                    for line in render_lines(sub.fleet, now) or ["no vehicle seen yet"]:
                        sys.stdout.write(f"{stamp} {line}\n")
                sys.stdout.flush()
            left = args.interval
            if duration is not None:
                left = min(left, duration - (time.monotonic() - t0))
            time.sleep(max(left, 0.0))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if tty:
            sys.stdout.write("\x1b[?25h\n")
        signal.signal(signal.SIGTERM, previous)
    now = time.monotonic()
    try:
        if args.json:
            sys.stdout.write(json.dumps({"duration_s": round(now - t0, 3), "interrupted": interrupted,
                                         "vehicles": sub.fleet.summary(now)}) + "\n")
        elif args.once:
            sys.stdout.write(render(sub.fleet, now, color=color, title=title))
        sys.stdout.flush()
    finally:
        sub.close()
        session.close()
    if args.once and not sub.fleet.vehicles:
        print(f"uwb-monitor: no vehicle seen under {cfg.prefix}/{sel} within {duration:g} s", file=err)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
