"""End-of-flight summary and plot of a companion flight log (`companion.runtime.flightlog`).

- **estimation error** (estimate − truth, world ENU, per axis mean / std / RMS, and the fraction of samples
  inside ±3σ) over the evaluation window, the truth linearly interpolated to the estimate's filter time;
- **tracking error** (truth − setpoint position, per axis RMS and max, and the norm) over the same window, the
  truth interpolated to the setpoint times; without truth the tracking error is measured against the
  estimate (what the vehicle could know);
- rates and lateness of every task (from the log's scheduler figures), ODOMETRY age, link and estimator
counts.

The evaluation window is the pattern (after the goto to its start and the settle hold), ended by the first failsafe
take-over, unless given.
`plot(log, path)` draws truth, estimate, ±3σ and setpoint per axis (matplotlib, Agg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.runtime.components.estimator_task import DEADLINE_US
from companion.runtime.flightlog import CompanionLog

__all__ = ["AxisError", "FlightSummary", "summarize", "plot", "evaluation_window_us"]


@dataclass(frozen=True)
class AxisError:
    """Per-axis (x, y, z) statistics of an error signal, m."""

    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    rms: tuple[float, float, float]
    max_abs: tuple[float, float, float]
    n: int

    @classmethod
    def of(cls, e: NDArray[np.float64]) -> AxisError:
        if e.shape[0] == 0:
            nan3 = (math.nan,) * 3
            return cls(nan3, nan3, nan3, nan3, 0)  # type: ignore[arg-type]
        t = lambda a: tuple(float(v) for v in a)  # noqa: E731
        return cls(t(e.mean(axis=0)), t(e.std(axis=0)), t(np.sqrt((e * e).mean(axis=0))),
                   t(np.abs(e).max(axis=0)), int(e.shape[0]))

    def as_dict(self) -> dict[str, Any]:
        return {"mean_m": list(self.mean), "std_m": list(self.std), "rms_m": list(self.rms),
                "max_abs_m": list(self.max_abs), "n": self.n}


@dataclass
class FlightSummary:
    """Numbers of one flight (see the module docstring)."""

    window_us: tuple[int, int] | None
    estimation: AxisError | None
    within_3sigma: tuple[float, float, float] | None
    tracking: AxisError | None
    tracking_norm_rms_m: float
    tracking_norm_max_m: float
    tracking_reference: str
    odometry_age_p50_us: float
    odometry_age_p99_us: float
    odometry_rate_hz: float
    scheduler: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, Any] = field(default_factory=dict)
    flight: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    #: the gyro offset learned at rest (the log's ``meta.imu_calibration``; companion/runtime/imu_calibration.py)
    imu_calibration: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "window_us": list(self.window_us) if self.window_us else None,
            "estimation_error": self.estimation.as_dict() if self.estimation else None,
            "within_3sigma": list(self.within_3sigma) if self.within_3sigma else None,
            "tracking_error": self.tracking.as_dict() if self.tracking else None,
            "tracking_reference": self.tracking_reference,
            "tracking_norm_rms_m": self.tracking_norm_rms_m, "tracking_norm_max_m": self.tracking_norm_max_m,
            "odometry_age_p50_us": self.odometry_age_p50_us, "odometry_age_p99_us": self.odometry_age_p99_us,
            "odometry_rate_hz": self.odometry_rate_hz, "scheduler": self.scheduler, "counts": self.counts,
            "flight": self.flight, "imu_calibration": self.imu_calibration, **self.extra,
        }

    def text(self) -> str:
        """A human-readable block for the end of a run."""
        lines: list[str] = []
        f = self.flight
        lines.append(f"flight: {f.get('phase')}" + (f" ({f.get('reason')})" if f.get("reason") else ""))
        if self.window_us:
            a, b = self.window_us
            lines.append(f"evaluation window: {a / 1e6:.1f}–{b / 1e6:.1f} s ({(b - a) / 1e6:.1f} s)")
        mm = lambda v: " ".join(f"{1000 * x:7.1f}" for x in v)  # noqa: E731
        if self.estimation is not None and self.estimation.n:
            e = self.estimation
            lines.append("estimation error vs truth (mm)      x       y       z")
            lines.append(f"  mean                          {mm(e.mean)}")
            lines.append(f"  std                           {mm(e.std)}")
            lines.append(f"  RMS                           {mm(e.rms)}")
            if self.within_3sigma:
                pct = " ".join(f"{100 * x:7.1f}" for x in self.within_3sigma)
                lines.append(f"  inside ±3σ (%)                {pct}")
        else:
            lines.append("estimation error: no ground truth available")
        if self.tracking is not None and self.tracking.n:
            t = self.tracking
            lines.append(f"tracking error ({self.tracking_reference} − setpoint, mm)")
            nrms, nmax = 1000 * self.tracking_norm_rms_m, 1000 * self.tracking_norm_max_m
            lines.append(f"  RMS                           {mm(t.rms)}   |e| RMS {nrms:.1f}")
            lines.append(f"  max                           {mm(t.max_abs)}   |e| max {nmax:.1f}")
        ic = self.imu_calibration
        if ic and ic.get("enabled") is False:
            lines.append("gyro offset at rest: not learned (companion.gyro_calibration = false)")
        elif ic:
            b = ic.get("offset_rad_s") or [0.0, 0.0, 0.0]
            lines.append(f"gyro offset at rest: ({b[0]:+.4f}, {b[1]:+.4f}, {b[2]:+.4f}) rad/s over "
                         f"{ic.get('samples', 0)} samples ({ic.get('updates', 0)} updates, "
                         f"{ic.get('rejected_windows', 0)} windows rejected as moving)")
        lines.append(f"ODOMETRY: {self.odometry_rate_hz:.1f} Hz, estimate age p50 "
                     f"{self.odometry_age_p50_us:.0f} µs, p99 {self.odometry_age_p99_us:.0f} µs")
        if self.scheduler:
            lines.append("task           target Hz  rate Hz  late p50 µs  p99 µs   max µs   runs  missed")
            for s in self.scheduler:
                lines.append(f"  {s['name']:<12} {s['target_rate_hz']:8.1f} {s['rate_hz']:8.2f} "
                             f"{_f(s['lateness_p50_us']):>11} {_f(s['lateness_p99_us']):>7} "
                             f"{_f(s['lateness_max_us']):>8} {s['runs']:>6} {s['missed']:>7}")
        c = self.counts
        est = next((s for s in self.scheduler if s["name"] == "estimator"), None)
        if est is not None and est["runs"]:
            lines.append(f"estimator deadlines (a block within {DEADLINE_US / 1e3:g} ms of its newest sample): "
                         f"{100.0 * est['missed'] / est['runs']:.2f} % of {est['runs']} samples missed; lateness "
                         f"p50 {_f(est['lateness_p50_us'])} µs, p99 {_f(est['lateness_p99_us'])} µs, "
                         f"max {_f(est['lateness_max_us'])} µs")
        tm = c.get("timing")
        if tm:
            rt = c.get("runtime", {})
            lines.append(f"companion late: {tm['late_episodes']} episode(s), worst lateness "
                         f"{tm['worst_lateness_us'] / 1e3:.1f} ms; ODOMETRY sent {rt.get('odometry_sent', 0)}, "
                         f"late {rt.get('odometry_late', 0)}, not sent (stale) {rt.get('odometry_stale', 0)}")
        rej = {**{f"link:{k}": v for k, v in c.get("link_rejected", {}).items()},
               **{f"est:{k}": v for k, v in c.get("estimator_rejected", {}).items()}}
        if rej:
            lines.append("rejected input: " + ", ".join(f"{k} {v}" for k, v in rej.items()))
        if c.get("estimator_resets"):
            resets = ", ".join(f"{k} {v}" for k, v in c["estimator_resets"].items())
            lines.append(f"estimator resets: {resets}")
        for k, v in self.extra.items():
            if isinstance(v, int | float | str):
                lines.append(f"{k}: {v:.3g}" if isinstance(v, float) else f"{k}: {v}")
        return "\n".join(lines)


def _f(v: Any) -> str:
    try:
        return f"{float(v):.0f}" if math.isfinite(float(v)) else "-"
    except (TypeError, ValueError):
        return "-"


def evaluation_window_us(log: CompanionLog) -> tuple[int, int] | None:
    """The pattern's legs (kind ``pattern`` and flown), in vehicle time, up to the first failsafe take-over
    (the pattern is not flown after it; the failsafe's own figures are reported apart) and the end of the log."""
    legs = [leg for leg in log.meta.get("legs", []) if leg.get("kind") == "pattern" and leg.get("flown")]
    if not legs:
        return None
    off = int(log.meta.get("loop_to_vehicle_us", 0))
    a, b = legs[0]["start_us"] + off, legs[-1]["start_us"] + legs[-1]["duration_us"] + off
    for e in log.events:
        t = int(e.get("t_us", -1))
        if a < t < b and e.get("source") == "failsafe" and str(e.get("text", "")).startswith("failsafe: normal -> "):
            b = t
            break
    if log.est_t_us.size:
        b = min(b, int(log.est_t_us[-1]))
    return (a, b) if b > a else None


def _gaps_as_nan(t_us: NDArray[np.int64], v: NDArray[np.float64], max_gap_us: int = 200_000
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times (µs, as floats) and values with a NaN row inserted at every gap longer than `max_gap_us`, so that a
    plotted line breaks where the stream paused (e.g. the setpoints while the failsafe commands)."""
    if t_us.size < 2:
        return t_us.astype(float), v
    cut = np.flatnonzero(np.diff(t_us) > max_gap_us) + 1
    t = np.insert(t_us.astype(float), cut, np.nan)
    return t, np.insert(v, cut, np.nan, axis=0)


def _interp(t_src: NDArray[np.int64], v: NDArray[np.float64], t: NDArray[np.int64]) -> NDArray[np.float64]:
    return np.stack([np.interp(t, t_src, v[:, k]) for k in range(v.shape[1])], axis=1)


def summarize(log: CompanionLog, window_us: tuple[int, int] | None = None) -> FlightSummary:
    """The `FlightSummary` of a log over ``window_us`` (default `evaluation_window_us`)."""
    win = window_us if window_us is not None else evaluation_window_us(log)
    t_est = log.est_t_us
    sel = np.ones(t_est.size, bool) if win is None else (t_est >= win[0]) & (t_est <= win[1])
    est = None
    inside = None
    if log.has_truth and sel.any():
        tt = log.truth_t_us
        sel &= (t_est >= tt[0]) & (t_est <= tt[-1])
        truth = _interp(tt, log.truth_pos_m, t_est[sel])
        e = log.est_pos_m[sel] - truth
        est = AxisError.of(e)
        sd = np.sqrt(np.maximum(log.est_var[sel, 0:3], 0.0))
        inside = tuple(float(v) for v in (np.abs(e) <= 3 * sd).mean(axis=0))
    t_sp = log.setpoint_t_us
    ssel = np.ones(t_sp.size, bool) if win is None else (t_sp >= win[0]) & (t_sp <= win[1])
    track = None
    ref = "truth" if log.has_truth else "estimate"
    nrms = nmax = math.nan
    src_t, src_p = (log.truth_t_us, log.truth_pos_m) if log.has_truth else (t_est, log.est_pos_m)
    if ssel.any() and src_t.size > 1:
        ssel &= (t_sp >= src_t[0]) & (t_sp <= src_t[-1])
        if ssel.any():
            e = _interp(src_t, src_p, t_sp[ssel]) - log.setpoint_pos_m[ssel]
            track = AxisError.of(e)
            norm = np.linalg.norm(e, axis=1)
            nrms, nmax = float(np.sqrt((norm ** 2).mean())), float(norm.max())
    age = log.odom_age_us
    t_od = log.odom_t_us
    if win is not None:
        osel = (t_od >= win[0]) & (t_od <= win[1])
        age, t_od = age[osel], t_od[osel]
    od_rate = (t_od.size - 1) / ((t_od[-1] - t_od[0]) * 1e-6) if t_od.size > 1 else math.nan
    p50 = float(np.percentile(age, 50)) if age.size else math.nan
    p99 = float(np.percentile(age, 99)) if age.size else math.nan
    return FlightSummary(win, est, inside, track, nrms, nmax, ref, p50, p99, od_rate,
                         list(log.meta.get("scheduler", [])), dict(log.meta.get("counts", {})),
                         dict(log.meta.get("flight", {})), imu_calibration=log.meta.get("imu_calibration"))


def plot(log: CompanionLog, path: str | Path, *, window_us: tuple[int, int] | None = None) -> Path:
    """PNG: per axis truth, estimate with ±3σ band and setpoint; a fourth panel with the estimation error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    t0 = int(log.est_t_us[0]) if log.est_t_us.size else 0
    ts = lambda t: (np.asarray(t) - t0) * 1e-6  # noqa: E731
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    sd = np.sqrt(np.maximum(log.est_var[:, 0:3], 0.0))
    for k, name in enumerate("xyz"):
        ax = axes[k]
        if log.has_truth:
            ax.plot(ts(log.truth_t_us), log.truth_pos_m[:, k], color="k", lw=1.0, label="truth")
        ax.plot(ts(log.est_t_us), log.est_pos_m[:, k], color="tab:blue", lw=0.8, label="estimate")
        lo, hi = log.est_pos_m[:, k] - 3 * sd[:, k], log.est_pos_m[:, k] + 3 * sd[:, k]
        ax.fill_between(ts(log.est_t_us), lo, hi, color="tab:blue", alpha=0.2, lw=0, label="±3σ")
        if log.setpoint_t_us.size:
            t_sp, p_sp = _gaps_as_nan(log.setpoint_t_us, log.setpoint_pos_m)
            ax.plot(ts(t_sp), p_sp[:, k], color="tab:orange", lw=0.8, ls="--", label="setpoint")
        ax.set_ylabel(f"{name} (m)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    ax = axes[3]
    if log.has_truth and log.est_t_us.size:
        sel = (log.est_t_us >= log.truth_t_us[0]) & (log.est_t_us <= log.truth_t_us[-1])
        e = log.est_pos_m[sel] - _interp(log.truth_t_us, log.truth_pos_m, log.est_t_us[sel])
        for k, (name, c) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:purple"), strict=True)):
            ax.plot(ts(log.est_t_us[sel]), 1000 * e[:, k], color=c, lw=0.7, label=f"e_{name}")
            ax.plot(ts(log.est_t_us[sel]), 3000 * sd[sel, k], color=c, lw=0.5, ls=":")
            ax.plot(ts(log.est_t_us[sel]), -3000 * sd[sel, k], color=c, lw=0.5, ls=":")
        ax.set_ylim(-200, 200)
        ax.legend(loc="upper right", ncol=3, fontsize=8)
    ax.set_ylabel("error (mm), ±3σ dotted")
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    win = window_us if window_us is not None else evaluation_window_us(log)
    if win is not None:
        for a in axes:
            a.axvspan(ts(win[0]), ts(win[1]), color="0.9", zorder=-1)
    for e in log.events:  # the failsafe's transitions ("failsafe: normal -> emergency_hover: ...")
        text = str(e.get("text", ""))
        if e.get("source") == "failsafe" and text.startswith("failsafe: ") and " -> " in text:
            x = float(ts(e["t_us"]))
            for a in axes:
                a.axvline(x, color="tab:red", lw=0.8, ls="-.", alpha=0.7)
            axes[0].annotate(text.split(" -> ", 1)[1].split(":", 1)[0], (x, 0.98),
                             xycoords=("data", "axes fraction"), rotation=90, fontsize=7, color="tab:red",
                             va="top", ha="right")
    for e in log.events:  # the simulated truth's faults and contacts (embedded runs)
        text = str(e.get("text", ""))
        if e.get("source") == "sitl" and text.split(":", 1)[0] in ("fault_on", "fault_off", "crash"):
            x = float(ts(e["t_us"]))
            for a in axes:
                a.axvline(x, color="k", lw=0.8, ls=":", alpha=0.7)
            axes[0].annotate(text.replace("fault_on: ", "").replace("fault_off: ", "end ")[:28], (x, 0.02),
                             xycoords=("data", "axes fraction"), rotation=90, fontsize=7, color="k",
                             va="bottom", ha="right")
    run = log.meta.get("run", {})
    fig.suptitle(f"uwb-companion: {run.get('scenario', '')} seed {run.get('seed', '')} — truth, estimate "
                 "±3σ, setpoint (grey: evaluation window; red: failsafe, black dotted: simulated faults and contacts)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
