"""PNG plots of a flight log (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uwbproto.flightlog import FlightLog

__all__ = ["plot_flight"]


def plot_flight(log: FlightLog, path: str | Path) -> Path:
    """Truth vs setpoint per axis, the path seen from above with the anchors, speed, and UWB range errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = log.truth_t_us * 1e-6
    ts = log.setpoint_t_us * 1e-6
    fig = plt.figure(figsize=(12, 8), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    for j, axis in enumerate("xyz"):
        ax = fig.add_subplot(grid[j, 0])
        ax.plot(ts, log.setpoint_pos_m[:, j], color="0.6", lw=1, label="setpoint")
        ax.plot(t, log.truth_pos_m[:, j], color="C0", lw=1, label="truth")
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(True, alpha=0.3)
        if j == 0:
            ax.legend(loc="upper right")
            ax.set_title(f"{log.meta.get('scenario')} (seed {log.meta.get('seed')})")
    ax.set_xlabel("time [s]")
    top = fig.add_subplot(grid[0:2, 1])
    top.plot(log.truth_pos_m[:, 0], log.truth_pos_m[:, 1], lw=0.8, label="truth path")
    top.scatter(log.anchors_pos_m[:, 0], log.anchors_pos_m[:, 1], marker="^", color="C3", label="anchors")
    for i, a in enumerate(log.anchors_pos_m):
        top.annotate(f"{i} ({a[2]:.1f} m)", a[:2], textcoords="offset points", xytext=(4, 4), fontsize=8)
    top.set_aspect("equal")
    top.set_xlabel("east x [m]")
    top.set_ylabel("north y [m]")
    top.grid(True, alpha=0.3)
    top.legend(loc="upper right")
    err = fig.add_subplot(grid[2, 1])
    nominal = log.uwb_kind == 0
    e = (log.uwb_range_m - log.uwb_true_range_m)[nominal]
    if len(e):
        err.hist(e * 1000, bins=80, color="C2")
        err.set_title(f"UWB range error (nominal): mean {np.mean(e) * 1000:+.1f} mm, std {np.std(e) * 1000:.1f} mm")
    err.set_xlabel("range error [mm]")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
