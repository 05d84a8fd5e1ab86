"""Evaluation metrics of a replayed flight against its ground truth.

Per axis mean / standard deviation / RMS of the position and velocity error (world frame) and of the Z-Y-X
attitude angles (yaw, pitch, roll differences, as Fig. 6.5 of P6), with ε_RMS² = ε_µ² + ε_σ² ([P6] §6.2).

Consistency: the normalised estimation error squared NEES = eᵀ P⁻¹ e over the 9 filter states, with
e = (x − x̂, ρ − ρ̂, δ) in the filter's own coordinates (ρ = R⁻¹ẋ body velocity, δ = log(R̂ᵀ R) the body-frame
rotation vector, P6's δ). For a consistent filter each sample is χ²₉ distributed: mean 9 and a two-sided
95 % band [2.70, 19.02]. `nees_in_band` is the fraction of samples inside that band (the samples are
correlated in time, so the band is a per-sample statement, not a test of the mean).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from uwbproto.rotation import (
    euler_zyx_from_matrix_batch,
    quat_conj_mul_batch,
    quat_to_matrix_batch,
    rotvec_from_quat_batch,
    wrap_pi_batch,
)

from .replay import ReplayResult

__all__ = ["AxisStats", "Evaluation", "truth_at", "evaluate", "state_errors", "nees_band", "sigma_bands",
           "Consistency", "ensemble_nees_band", "ensemble_consistency"]


def nees_band(dof: int = 9, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² band of one NEES sample with `dof` degrees of freedom."""
    a = 0.5 * (1.0 - confidence)
    return float(chi2.ppf(a, dof)), float(chi2.ppf(1.0 - a, dof))


@dataclass(frozen=True)
class AxisStats:
    """mean, std, rms per axis (tuples of 3), in the unit of the quantity."""

    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    rms: tuple[float, float, float]

    @classmethod
    def of(cls, e: NDArray[np.float64]) -> AxisStats:
        mean = e.mean(axis=0)
        std = e.std(axis=0)
        rms = np.sqrt(np.mean(e**2, axis=0))
        return cls(tuple(mean.tolist()), tuple(std.tolist()), tuple(rms.tolist()))  # type: ignore[arg-type]


@dataclass(frozen=True)
class Evaluation:
    """Metrics of one replay (errors are estimate − truth).

    Attributes
    ----------
    n : int — samples evaluated
    t_start_s, t_end_s : float — window, s
    pos : AxisStats — m, world x/y/z
    vel : AxisStats — m/s, world x/y/z
    att : AxisStats — rad, (yaw, pitch, roll) Z-Y-X
    nees_mean, nees_median : float
    nees_in_band : float — fraction of samples in the 95 % χ²₉ band
    nees_band : (float, float)
    nees_pos_mean : float — 3-DOF NEES of the position block alone (ideal 3)
    max_pos_error_m : float
    rejections : dict — rejected measurement counts by "sensor:reason"
    resets : dict
    """

    n: int
    t_start_s: float
    t_end_s: float
    pos: AxisStats
    vel: AxisStats
    att: AxisStats
    nees_mean: float
    nees_median: float
    nees_in_band: float
    nees_band: tuple[float, float]
    nees_pos_mean: float
    max_pos_error_m: float
    rejections: dict[str, int] = field(default_factory=dict)
    accepted: dict[str, int] = field(default_factory=dict)
    resets: dict[str, int] = field(default_factory=dict)

    @property
    def pos_horizontal_std_m(self) -> float:
        """Combined horizontal standard deviation √(σx² + σy²) (the thesis' '36 mm horizontally')."""
        return math.hypot(self.pos.std[0], self.pos.std[1])

    def table(self) -> str:
        """A human-readable summary (what the `uwb-eval` command prints)."""
        def row(name: str, s: AxisStats, scale: float, unit: str, axes: tuple[str, str, str]) -> list[str]:
            out = []
            for i, ax in enumerate(axes):
                out.append(f"  {name:<9}{ax:<6}{s.mean[i] * scale:>+10.1f}{s.std[i] * scale:>10.1f}"
                           f"{s.rms[i] * scale:>10.1f}  {unit}")
            return out
        lines = [f"evaluated {self.n} samples, t = {self.t_start_s:.1f} … {self.t_end_s:.1f} s",
                 f"  {'':<9}{'axis':<6}{'mean':>10}{'std':>10}{'rms':>10}"]
        lines += row("position", self.pos, 1e3, "mm", ("x", "y", "z"))
        lines += row("velocity", self.vel, 1e3, "mm/s", ("x", "y", "z"))
        lines += row("attitude", self.att, 180.0 / math.pi, "deg", ("yaw", "pitch", "roll"))
        lo, hi = self.nees_band
        lines.append(f"  horizontal std (combined) {self.pos_horizontal_std_m * 1e3:.1f} mm, "
                     f"max |position error| {self.max_pos_error_m * 1e3:.0f} mm")
        lines.append(f"  NEES (9 states): mean {self.nees_mean:.2f}, median {self.nees_median:.2f}, "
                     f"{100 * self.nees_in_band:.1f} % of samples in the 95 % chi-square band "
                     f"[{lo:.2f}, {hi:.2f}]; position-only NEES mean {self.nees_pos_mean:.2f} (ideal 3)")
        acc = ", ".join(f"{k} {v}" for k, v in sorted(self.accepted.items())) or "none"
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejections.items())) or "none"
        res = ", ".join(f"{k} {v}" for k, v in sorted(self.resets.items())) or "none"
        lines.append(f"  accepted: {acc}")
        lines.append(f"  rejected: {rej}")
        lines.append(f"  resets:   {res}")
        return "\n".join(lines)


def _nlerp(q0: NDArray[np.float64], q1: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    sign = np.where(np.sum(q0 * q1, axis=1) < 0.0, -1.0, 1.0)
    q = (1.0 - w)[:, None] * q0 + w[:, None] * sign[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def truth_at(log: Any, t_us: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                         NDArray[np.float64]]:
    """Ground truth (position, velocity, quaternion) at the times `t_us`, linearly interpolated (nlerp)."""
    tt = np.asarray(log.truth_t_us, dtype=np.int64)
    t = np.asarray(t_us, dtype=np.int64)
    pos = np.column_stack([np.interp(t, tt, log.truth_pos_m[:, i]) for i in range(3)])
    vel = np.column_stack([np.interp(t, tt, log.truth_vel_m_s[:, i]) for i in range(3)])
    k = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, max(tt.size - 2, 0))
    k1 = np.minimum(k + 1, tt.size - 1)
    span = np.maximum(tt[k1] - tt[k], 1)
    w = np.clip((t - tt[k]) / span, 0.0, 1.0)
    q = _nlerp(np.asarray(log.truth_quat_wxyz)[k], np.asarray(log.truth_quat_wxyz)[k1], w)
    return pos, vel, q


def _yaw_pitch_roll(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Z-Y-X angles of R (N, 3, 3) in the (yaw, pitch, roll) column order of this module's reports (`eval_cli`
    prints and plots them in that order); `uwbproto.rotation` returns (roll, pitch, yaw)."""
    return euler_zyx_from_matrix_batch(R)[:, ::-1]


def state_errors(result: ReplayResult, log: Any) -> dict[str, NDArray[np.float64]]:
    """Errors along the replay: world position/velocity, Z-Y-X angles, and the filter-state error e (N, 9)."""
    pos_t, vel_t, q_t = truth_at(log, result.t_us)
    R_hat = quat_to_matrix_batch(result.q)
    R_true = quat_to_matrix_batch(q_t)
    vel_hat = np.einsum("nij,nj->ni", R_hat, result.x[:, 3:6])
    rho_true = np.einsum("nji,nj->ni", R_true, vel_t)                     # R⁻¹ ẋ
    delta_true = rotvec_from_quat_batch(quat_conj_mul_batch(result.q, q_t))    # log(R̂ᵀ R)
    e_state = np.column_stack([pos_t - result.x[:, 0:3], rho_true - result.x[:, 3:6], delta_true])
    eul_hat = _yaw_pitch_roll(R_hat)
    eul_true = _yaw_pitch_roll(R_true)
    return {
        "t_s": result.t_us * 1e-6,
        "pos": result.x[:, 0:3] - pos_t,
        "vel": vel_hat - vel_t,
        "att": wrap_pi_batch(eul_hat - eul_true),
        "state": e_state,
        "pos_true": pos_t, "vel_true": vel_t, "eul_true": eul_true,
        "pos_hat": result.x[:, 0:3], "vel_hat": vel_hat, "eul_hat": eul_hat,
    }


def evaluate(result: ReplayResult, log: Any, *, t_start_s: float | None = None, t_end_s: float | None = None,
             settle_s: float = 10.0) -> Evaluation:
    """Metrics over [t_start_s, t_end_s] (default: from `settle_s` after the first flight-phase sample)."""
    if result.t_us.size == 0:
        raise ValueError("evaluate: the replay recorded no estimate (filter never initialised)")
    t_s = result.t_us * 1e-6
    if t_start_s is None:
        flight = np.flatnonzero(result.phase == "flight")
        t0 = t_s[flight[0]] if flight.size else t_s[0]
        t_start_s = float(t0 + settle_s)
    if t_end_s is None:
        t_end_s = float(t_s[-1])
    sel = (t_s >= t_start_s) & (t_s <= t_end_s)
    if not np.any(sel):
        raise ValueError(f"evaluate: no samples in [{t_start_s:.1f}, {t_end_s:.1f}] s")
    err = state_errors(result, log)
    e = err["state"][sel]
    P = result.P[sel]
    nees = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])
    ep = e[:, 0:3]
    nees_pos = np.einsum("ni,ni->n", ep, np.linalg.solve(P[:, 0:3, 0:3], ep[:, :, None])[:, :, 0])
    lo, hi = nees_band(9)
    h = result.final_health
    return Evaluation(
        n=int(sel.sum()), t_start_s=float(t_start_s), t_end_s=float(t_end_s),
        pos=AxisStats.of(err["pos"][sel]), vel=AxisStats.of(err["vel"][sel]),
        att=AxisStats.of(err["att"][sel]),
        nees_mean=float(np.mean(nees)), nees_median=float(np.median(nees)),
        nees_in_band=float(np.mean((nees >= lo) & (nees <= hi))), nees_band=(lo, hi),
        nees_pos_mean=float(np.mean(nees_pos)),
        max_pos_error_m=float(np.max(np.linalg.norm(err["pos"][sel], axis=1))),
        rejections=dict(h.rejected) if h else {}, accepted=dict(h.accepted) if h else {},
        resets=dict(h.resets) if h else {})


def sigma_bands(result: ReplayResult) -> dict[str, NDArray[np.float64]]:
    """1σ of the plotted quantities along a replay: position (world), velocity (world), Z-Y-X angles.

    v = R ρ, so δv = R δρ − R[ρ×] δ and Σ_v = J P_(ρ,δ) Jᵀ with J = [R, −R[ρ×]]. The Z-Y-X angle rates
    are W(φ, θ) ω for a body rate ω, so a small body rotation δ changes (φ, θ, ψ) by W δ:
    W = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]]; returned in (yaw, pitch, roll) order.
    """
    P = result.P
    R = quat_to_matrix_batch(result.q)
    rho = result.x[:, 3:6]
    S = np.zeros((rho.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 0] = -rho[:, 2], rho[:, 1], rho[:, 2]
    S[:, 1, 2], S[:, 2, 0], S[:, 2, 1] = -rho[:, 0], -rho[:, 1], rho[:, 0]
    J = np.concatenate([R, -R @ S], axis=2)                                  # (N, 3, 6)
    cov_v = J @ P[:, 3:9, 3:9] @ np.transpose(J, (0, 2, 1))
    ypr = _yaw_pitch_roll(R)
    th, ph = ypr[:, 1], ypr[:, 2]
    W = np.zeros((rho.shape[0], 3, 3))
    ct = np.maximum(np.cos(th), 1e-6)
    W[:, 0, 0] = 1.0
    W[:, 0, 1], W[:, 0, 2] = np.sin(ph) * np.tan(th), np.cos(ph) * np.tan(th)
    W[:, 1, 1], W[:, 1, 2] = np.cos(ph), -np.sin(ph)
    W[:, 2, 1], W[:, 2, 2] = np.sin(ph) / ct, np.cos(ph) / ct
    cov_e = W @ P[:, 6:9, 6:9] @ np.transpose(W, (0, 2, 1))                  # (roll, pitch, yaw)
    sd_e = np.sqrt(np.maximum(np.diagonal(cov_e, axis1=1, axis2=2), 0.0))
    return {
        "pos": np.sqrt(np.maximum(np.diagonal(P[:, 0:3, 0:3], axis1=1, axis2=2), 0.0)),
        "vel": np.sqrt(np.maximum(np.diagonal(cov_v, axis1=1, axis2=2), 0.0)),
        "att": sd_e[:, ::-1],
    }


def ensemble_nees_band(runs: int, dof: int = 3, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the NEES averaged over `runs` independent runs: χ²(runs·dof)/runs ([1.68, 4.70] for
    10 runs of the 3-DOF position NEES; Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to Tracking
    and Navigation*, §5.4)."""
    a = 0.5 * (1.0 - confidence)
    n = runs * dof
    return float(chi2.ppf(a, n)) / runs, float(chi2.ppf(1.0 - a, n)) / runs


@dataclass(frozen=True)
class Consistency:
    """Position consistency of an ensemble of replays over one common time window.

    Attributes
    ----------
    runs, steps : int — replays and time steps per replay compared
    anees : float — time mean of the run-averaged position NEES (ideal 3)
    band : (float, float) — 95 % band of the run-averaged NEES (`ensemble_nees_band`)
    in_band : float — fraction of time steps whose run-averaged NEES is inside the band
    rms_m : tuple of 3 float — RMS position error per world axis over all runs and steps, m
    sigma_m : tuple of 3 float — the filter's reported σ per axis, √(mean of P_ii), m
    sigma_ratio : tuple of 3 float — sigma_m / rms_m (1 = honest; > 1 pessimistic)
    mean_m : tuple of 3 float — mean position error (estimate − truth) per axis, m
    """

    runs: int
    steps: int
    anees: float
    band: tuple[float, float]
    in_band: float
    rms_m: tuple[float, float, float]
    sigma_m: tuple[float, float, float]
    sigma_ratio: tuple[float, float, float]
    mean_m: tuple[float, float, float]

    @property
    def anees_in_band(self) -> bool:
        return self.band[0] <= self.anees <= self.band[1]

    def row(self, name: str) -> str:
        """One line of a study table: name, runs, ANEES (band), % in band, RMS, σ and σ/RMS per axis."""
        r = " ".join(f"{v * 1e3:5.1f}" for v in self.rms_m)
        s = " ".join(f"{v * 1e3:5.1f}" for v in self.sigma_m)
        q = " ".join(f"{v:4.2f}" for v in self.sigma_ratio)
        m = " ".join(f"{v * 1e3:+6.1f}" for v in self.mean_m)
        return (f"{name:<26}{self.runs:>4}{self.anees:>7.2f} [{self.band[0]:.2f}, {self.band[1]:.2f}]"
                f"{100 * self.in_band:>6.0f} %   rms {r}   sigma {s}   ratio {q}   mean {m}")


def ensemble_consistency(runs: list[tuple[ReplayResult, Any]], *, t_start_s: float,
                         t_end_s: float | None = None) -> Consistency:
    """Run-averaged position NEES and σ/RMS per axis of replays (each with its log) over [t_start_s, t_end_s].

    The replays are compared step by step (the k-th sample of the window in each run; runs recorded on the
    same truth clock line up); each run is cut to the shortest window. Position error e = x − x̂ (world), its
    NEES eᵀ P_xx⁻¹ e; the per-step NEES averaged over the runs is χ²(3R)/R distributed for a consistent filter.
    """
    if not runs:
        raise ValueError("ensemble_consistency: no runs")
    es, Ps = [], []
    for result, log in runs:
        t_s = result.t_us * 1e-6
        sel = (t_s >= t_start_s) & (t_s <= (t_end_s if t_end_s is not None else math.inf))
        if not np.any(sel):
            raise ValueError(f"ensemble_consistency: a run has no samples from {t_start_s:.1f} s")
        pos_t, _, _ = truth_at(log, result.t_us[sel])
        es.append(pos_t - result.x[sel, 0:3])
        Ps.append(result.P[sel, 0:3, 0:3])
    n = min(e.shape[0] for e in es)
    e = np.stack([x[:n] for x in es])                                    # (R, n, 3)
    P = np.stack([x[:n] for x in Ps])                                    # (R, n, 3, 3)
    nees = np.einsum("rni,rni->rn", e, np.linalg.solve(P, e[..., None])[..., 0])
    avg = nees.mean(axis=0)
    lo, hi = ensemble_nees_band(len(runs), 3)
    rms = np.sqrt(np.mean(e**2, axis=(0, 1)))
    sig = np.sqrt(np.mean(np.diagonal(P, axis1=2, axis2=3), axis=(0, 1)))
    return Consistency(runs=len(runs), steps=n, anees=float(avg.mean()), band=(lo, hi),
                       in_band=float(np.mean((avg >= lo) & (avg <= hi))),
                       rms_m=tuple(rms.tolist()), sigma_m=tuple(sig.tolist()),  # type: ignore[arg-type]
                       sigma_ratio=tuple((sig / np.maximum(rms, 1e-12)).tolist()),  # type: ignore[arg-type]
                       mean_m=tuple((-e.mean(axis=(0, 1))).tolist()))  # type: ignore[arg-type]
