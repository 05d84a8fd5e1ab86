"""Replay a recorded flight through the estimator (offline, deterministic).

`replay` takes any object with the flight-log arrays as attributes (`uwbproto.flightlog.FlightLog`, or
an object of the same shape; docs/flightlog.md) — duck typed. Streams are
merged in time order (each range pushed with the log's nominal range σ, `meta["uwb"]["sigma_m"]`, as the vehicle
reports it in UWB_RANGE.range_std_m): before the IMU sample at t is processed, every ESC sample and every UWB range stamped
≤ t has been pushed (ranges are then applied at that tick with the delay compensation of `mm_uwb`).

The estimate is recorded after every IMU tick at or past each truth time stamp (200 Hz by default), so that
`evaluate.evaluate` can compare it with the ground truth at (almost) the same instant.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .estimator import Ekf
from .params import EstimatorConfig, VehicleParams
from .supervisor import HealthSummary

__all__ = ["ReplayResult", "replay", "config_for_log"]


@dataclass
class ReplayResult:
    """Estimator output along a replayed flight.

    Attributes
    ----------
    t_us : ndarray (N,) — filter time of each record, µs
    x : ndarray (N, 9) — state mean (δ = 0)
    q : ndarray (N, 4) — R_ref quaternions
    P : ndarray (N, 9, 9) — covariances
    phase : ndarray (N,) of str — life-cycle phase at each record
    health : list of HealthSummary — snapshots every `health_every_s`
    final_health : HealthSummary
    mode, filter : str
    """

    t_us: NDArray[np.int64]
    x: NDArray[np.float64]
    q: NDArray[np.float64]
    P: NDArray[np.float64]
    phase: NDArray[np.str_]
    health: list[HealthSummary] = field(default_factory=list)
    final_health: HealthSummary | None = None
    mode: str = "B"
    filter: str = "ekf"
    #: per applied range: t_us, anchor, range_m, accepted (0/1), nu, S — shape (M, 6), if recorded
    ranges: NDArray[np.float64] | None = None
    #: estimated anchor range biases b̂ and their σ at each record, m — shape (N, A), with `EkfParams.anchor_bias`
    bias_m: NDArray[np.float64] | None = None
    bias_std_m: NDArray[np.float64] | None = None


def config_for_log(log: Any, base: EstimatorConfig | None = None) -> EstimatorConfig:
    """An `EstimatorConfig` with the log's anchors and vehicle (mass, κ, κ⊥, κ‖) replacing the defaults."""
    base = EstimatorConfig() if base is None else base
    ekf = base.ekf
    vehicle_meta = log.meta.get("vehicle") if hasattr(log, "meta") else None
    if vehicle_meta:
        ekf = ekf.replace(vehicle=VehicleParams.from_meta(vehicle_meta))
    return EstimatorConfig(ekf=ekf, init=base.init, supervisor=base.supervisor, phase=base.phase,
                           anchors_W_m=np.asarray(log.anchors_pos_m, dtype=float))


def replay(log: Any, config: EstimatorConfig | None = None, *, filter: str = "ekf",
           record_t_us: NDArray[np.int64] | None = None, health_every_s: float = 1.0,
           t_end_us: int | None = None, progress: Callable[[float], None] | None = None,
           on_tick: Callable[[Ekf], None] | None = None, record_ranges: bool = False,
           estimator: Callable[[EstimatorConfig], Any] | None = None) -> ReplayResult:
    """Run the estimator over a flight log.

    Parameters
    ----------
    log : flight-log-like object (attributes as in docs/flightlog.md)
    config : EstimatorConfig, optional — default: `config_for_log(log)`
    filter : "ekf" or "ukfa"
    record_t_us : ndarray, optional — when to record (default: the truth time stamps)
    health_every_s : float — period of the health snapshots, s
    t_end_us : int, optional — stop after this IMU time
    progress : callable(fraction), optional — called about 100 times
    on_tick : callable(Ekf), optional — called after every IMU tick (tests use it to inject faults)
    record_ranges : bool — keep the outcome of every applied range in `ReplayResult.ranges`
    estimator : callable(EstimatorConfig), optional — builds another estimator with `Ekf`'s runtime interface
        (e.g. `firmware_port.backend.CEkf`) in place of ``Ekf(cfg, filter=filter, record_ranges=...)``
    """
    cfg = config_for_log(log) if config is None else config
    est = Ekf(cfg, filter=filter, record_ranges=record_ranges) if estimator is None else estimator(cfg)
    imu_t = np.asarray(log.imu_t_us, dtype=np.int64)
    gyro = np.asarray(log.imu_gyro_rad_s, dtype=float)
    acc = np.asarray(log.imu_accel_m_s2, dtype=float)
    esc_t = np.asarray(log.esc_t_us, dtype=np.int64)
    esc_w = np.asarray(log.esc_omega_rad_s, dtype=float)
    uwb_t = np.asarray(log.uwb_t_us, dtype=np.int64)
    uwb_a = np.asarray(log.uwb_anchor).astype(int).tolist()
    uwb_r = np.asarray(log.uwb_range_m, dtype=float).tolist()
    # the ranging model the vehicle reports with each range (UWB_RANGE.range_std_m): the log's nominal σ
    uwb_meta = log.meta.get("uwb", {}) if hasattr(log, "meta") else {}
    std_m = float(uwb_meta.get("sigma_m", math.nan)) if isinstance(uwb_meta, dict) else math.nan
    rec_t = np.asarray(log.truth_t_us if record_t_us is None else record_t_us, dtype=np.int64)
    n_imu = imu_t.size
    if t_end_us is not None:
        n_imu = int(np.searchsorted(imu_t, t_end_us, side="right"))
    # how many ESC / UWB samples are due at each IMU tick
    esc_upto = np.searchsorted(esc_t, imu_t[:n_imu], side="right")
    uwb_upto = np.searchsorted(uwb_t, imu_t[:n_imu], side="right")
    rec_upto = np.searchsorted(rec_t, imu_t[:n_imu], side="right")
    uwb_tl = uwb_t.tolist()
    imu_tl = imu_t.tolist()
    i_esc = i_uwb = i_rec = 0
    xs, qs, Ps, ts, phases = [], [], [], [], []
    bs: list[NDArray[np.float64]] = []
    bsd: list[NDArray[np.float64]] = []
    health: list[HealthSummary] = []
    next_health = imu_tl[0] if n_imu else 0
    step = max(1, n_imu // 100)
    for k in range(n_imu):
        t = imu_tl[k]
        e_hi = int(esc_upto[k])
        if e_hi > i_esc:
            est.push_esc(int(esc_t[e_hi - 1]), esc_w[e_hi - 1])
            i_esc = e_hi
        u_hi = int(uwb_upto[k])
        while i_uwb < u_hi:
            est.push_range(uwb_tl[i_uwb], uwb_a[i_uwb], uwb_r[i_uwb], std_m)
            i_uwb += 1
        est.push_imu(t, gyro[k], acc[k])
        if on_tick is not None:
            on_tick(est)
        r_hi = int(rec_upto[k])
        if r_hi > i_rec:
            i_rec = r_hi
            st = est.state
            if st is not None:
                ts.append(t)
                xs.append(st.x[0:9])
                qs.append(st.q_ref)
                Ps.append(st.P[0:9, 0:9])
                phases.append(est.phase.value)
                if st.x.shape[0] > 9:
                    bs.append(st.x[9:].copy())
                    bsd.append(np.sqrt(np.maximum(np.diag(st.P)[9:], 0.0)))
        if t >= next_health:
            health.append(est.health())
            next_health = t + int(health_every_s * 1e6)
        if progress is not None and k % step == 0:
            progress(k / max(n_imu, 1))
    if progress is not None:
        progress(1.0)
    n = len(ts)
    rr = getattr(est, "range_record", None)
    return ReplayResult(
        t_us=np.asarray(ts, dtype=np.int64),
        x=np.asarray(xs, dtype=float).reshape(n, 9),
        q=np.asarray(qs, dtype=float).reshape(n, 4),
        P=np.asarray(Ps, dtype=float).reshape(n, 9, 9),
        phase=np.asarray(phases, dtype=str),
        health=health, final_health=est.health(), mode=cfg.ekf.mode.value, filter=filter,
        ranges=None if rr is None else
        np.array([(t, a, r, float(ok), nu, s) for (t, a, r, ok, nu, s, _) in rr], dtype=float).reshape(-1, 6),
        bias_m=np.asarray(bs, dtype=float) if bs and len(bs) == n else None,
        bias_std_m=np.asarray(bsd, dtype=float) if bsd and len(bsd) == n else None)

