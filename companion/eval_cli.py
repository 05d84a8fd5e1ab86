"""`uwb-eval`: replay a flight log through the estimator and report how well it did.

Prints per-axis mean / std / RMS of the position and velocity error (world frame) and of the Z-Y-X attitude
angles, the NEES with its 95 % χ² band, and the accepted / rejected measurement counts with reasons; writes a
PNG of truth vs estimate with ±3σ bands (matplotlib) and optionally the numbers as JSON.

    uwb-eval flight.npz                       # mode B EKF, plot next to the log
    uwb-eval flight.npz --mode A --plot a.png --json a.json
    uwb-eval flight.npz --filter ukfa --t-end 30
    uwb-eval flight.mcap                      # the same log written as MCAP (FlightLog.save("x.mcap"))
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from companion.estimation.evaluate import Evaluation, evaluate, sigma_bands, state_errors
from companion.estimation.params import (
    EkfParams,
    EstimatorConfig,
    GateMode,
    InitParams,
    Mode,
    QDiscretisation,
)
from companion.estimation.replay import ReplayResult, config_for_log, replay
from uwbproto.flightlog import FlightLog, FlightLogError, load_flightlog

__all__ = ["main", "build_parser", "plot"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="uwb-eval",
        description="Replay a flight log (.npz or .mcap, docs/flightlog.md) through the UWB + IMU estimator and "
                    "report "
                    "estimation errors, NEES and rejection counts; plot truth vs estimate ±3σ.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Errors are estimate − truth. Attitude errors are differences of Z-Y-X (yaw, pitch, roll) "
               "angles.")
    ap.add_argument("log", type=Path, help="flight log file (.npz or .mcap)")
    ap.add_argument("--filter", choices=("ekf", "ukfa"), default="ekf", help="estimator (default ekf)")
    ap.add_argument("--mode", choices=("A", "B"), default="B",
                    help="A: thesis-faithful P6 resets; B: P5-corrected (default)")
    ap.add_argument("--gate", type=float, default=EkfParams().uwb_gate,
                    help="UWB Mahalanobis threshold (default 3)")
    ap.add_argument("--gate-mode", choices=[g.value for g in GateMode], default=GateMode.SQUARED.value,
                    help="'squared': reject ν²/s > gate (literal, default); 'sigma': reject |ν|/√s > gate")
    ap.add_argument("--uwb-var", type=float, default=EkfParams().uwb_var_m2,
                    help="UWB range variance in m² (default 0.0625, the thesis value)")
    ap.add_argument("--q-discretisation", choices=[q.value for q in QDiscretisation],
                    default=QDiscretisation.DT2.value, help="process-noise discretisation (default dt2)")
    ap.add_argument("--yaw-prior-deg", type=float, default=math.degrees(InitParams().yaw_prior_rad),
                    help="initial yaw prior, degrees from east towards north (default 0)")
    ap.add_argument("--yaw-prior-std-deg", type=float, default=math.degrees(InitParams().yaw_prior_std_rad),
                    help="standard deviation of the yaw prior, degrees (default 20)")
    ap.add_argument("--t-start", type=float, default=None,
                    help="start of the evaluation window, s (default: 10 s after the first flight sample)")
    ap.add_argument("--t-end", type=float, default=None, help="stop the replay at this time, s")
    ap.add_argument("--plot", type=Path, default=None, help="PNG to write (default: <log>.eval.png)")
    ap.add_argument("--no-plot", action="store_true", help="do not write a plot")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    ap.add_argument("--quiet", action="store_true", help="no progress output")
    return ap


def plot(result: ReplayResult, log: FlightLog, path: Path, ev: Evaluation) -> Path:
    """3 × 3 grid: position, velocity (world) and Z-Y-X angles, truth vs estimate with ±3σ."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = state_errors(result, log)
    sd = sigma_bands(result)
    t = err["t_s"]
    fig, axes = plt.subplots(3, 3, figsize=(15, 9), sharex=True)
    rows = (("position", "pos", 1.0, "m", ("x", "y", "z")),
            ("velocity", "vel", 1.0, "m/s", ("x", "y", "z")),
            ("attitude", "eul", 180 / math.pi, "deg", ("yaw", "pitch", "roll")))
    for i, (name, key, scale, unit, labels) in enumerate(rows):
        hat = err[f"{key}_hat"] * scale
        true = err[f"{key}_true"] * scale
        band = sd["att" if key == "eul" else key] * scale * 3.0
        for j in range(3):
            ax = axes[i, j]
            ax.fill_between(t, hat[:, j] - band[:, j], hat[:, j] + band[:, j], color="tab:blue", alpha=0.2,
                            lw=0, label="estimate ±3σ")
            ax.plot(t, true[:, j], color="k", lw=0.8, label="truth")
            ax.plot(t, hat[:, j], color="tab:blue", lw=0.8, label="estimate")
            ax.set_ylabel(f"{name} {labels[j]} [{unit}]")
            ax.axvline(ev.t_start_s, color="0.6", lw=0.6, ls="--")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    scen = log.meta.get("scenario", "?")
    fig.suptitle(f"{scen} (seed {log.meta.get('seed', '?')}): {result.filter.upper()} mode {result.mode}; "
                 "position std " + "/".join(f"{v * 1e3:.0f}" for v in ev.pos.std) + " mm, "
                 f"mean NEES {ev.nees_mean:.1f}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _progress(frac: float) -> None:
    sys.stderr.write(f"\rreplaying … {100 * frac:5.1f} %")
    if frac >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        log = load_flightlog(args.log)
        ekf = EkfParams(mode=Mode(args.mode), uwb_gate=args.gate, uwb_gate_mode=GateMode(args.gate_mode),
                        uwb_var_m2=args.uwb_var, q_discretisation=QDiscretisation(args.q_discretisation))
        init = InitParams(yaw_prior_rad=math.radians(args.yaw_prior_deg),
                          yaw_prior_std_rad=math.radians(args.yaw_prior_std_deg))
    except (FlightLogError, ValueError) as exc:
        print(f"uwb-eval: {exc}", file=sys.stderr)
        return 2
    cfg = config_for_log(log, EstimatorConfig(ekf=ekf, init=init))
    t_end_us = None if args.t_end is None else int(args.t_end * 1e6)
    res = replay(log, cfg, filter=args.filter, t_end_us=t_end_us, progress=None if args.quiet else _progress)
    try:
        ev = evaluate(res, log, t_start_s=args.t_start, t_end_s=args.t_end)
    except ValueError as exc:
        print(f"uwb-eval: {exc}", file=sys.stderr)
        return 1
    print(f"{args.log}: scenario {log.meta.get('scenario', '?')}, seed {log.meta.get('seed', '?')}, "
          f"{args.filter.upper()} mode {args.mode}, gate {args.gate:g} ({args.gate_mode})")
    print(ev.table())
    if not args.no_plot:
        out = args.plot or args.log.with_suffix(".eval.png")
        print(f"plot: {plot(res, log, out, ev)}")
    if args.json:
        data = asdict(ev)
        data["pos_horizontal_std_m"] = ev.pos_horizontal_std_m
        args.json.write_text(json.dumps(data, indent=2,
                                        default=lambda o: float(o) if np.isscalar(o) else str(o)))
        print(f"json: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
