"""Health and divergence supervision of the estimator [I].

Not in the thesis. The structure follows Crazyflie's kalman supervisor (bounds on position and velocity,
reset when exceeded) and PX4's per-sensor innovation test ratios; the code is re-derived, none is copied.

* `check_state` — pure bounds checks on a state: finite, |x̂| and |ρ̂| within bounds, standard deviations
  within bounds. A violation makes the runtime reset the filter (counted, with the reason).
* `HealthMonitor` — an accumulator the runtime feeds with every innovation and rejection: counts per sensor
  and reason, the last test ratio per sensor, a running mean of the range NIS, the time each anchor last had
  a range accepted (dropout detection), and the innovation-fail timer (every range rejected for too long).
  It takes time as an argument and reads no clock.
* `ConsistencyMonitor` — a two-sided innovation test: the mean NIS of the last ranges against a band around 1,
  so it flags an over-confident filter (NIS too large) *and* an under-confident one (NIS too small: the
  covariance is pessimistic, e.g. the thesis' σ_uwb = 0.25 m against a 0.025 m radio).
* `HealthSummary` — the frozen snapshot the runtime publishes (`uwb/<id>/est/health`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from .params import SupervisorParams
from .state import EkfState, Innovation, Reason, all_finite

__all__ = ["Fault", "Flag", "UNHEALTHY_FLAGS", "check_state", "HealthMonitor", "HealthSummary", "AnchorHealth",
           "Confidence", "ConsistencyMonitor"]



NIS_CLIP = 10.0
"""Cap on one range's ν²/s in the running NIS mean (a robust mean: isolated outliers do not flag the filter)."""

class Fault(StrEnum):
    """Why the state was found unusable (the runtime resets the filter)."""

    NON_FINITE = "non_finite"
    POSITION_BOUND = "position_bound"
    VELOCITY_BOUND = "velocity_bound"
    COVARIANCE_BOUND = "covariance_bound"
    INNOVATION_FAIL = "innovation_fail"
    IMU_GAP = "imu_gap"
    #: unhealthy for `SupervisorParams.ground_reinit_s` at rest on the ground: re-initialised from a fresh fix
    GROUND_UNHEALTHY = "ground_unhealthy"


class Flag(StrEnum):
    """Conditions the health summary reports (the estimate is still used)."""

    NOT_INITIALISED = "not_initialised"
    ANCHOR_DROPOUT = "anchor_dropout"          #: at least one configured anchor has timed out
    DEGRADED_GEOMETRY = "degraded_geometry"    #: fewer than `min_active_anchors` anchors active
    NO_RANGES = "no_ranges"                    #: no anchor active at all: IMU/drag dead reckoning only
    INCONSISTENT = "inconsistent"              #: running mean of the range NIS above `max_mean_nis`
    REJECTING = "rejecting"                    #: every recent range rejected
    RECENT_RESET = "recent_reset"              #: the filter was reset in the last second


#: The flags `HealthSummary.healthy` counts against an estimate (ANCHOR_DROPOUT and RECENT_RESET do not).
UNHEALTHY_FLAGS = frozenset({Flag.NOT_INITIALISED.value, Flag.DEGRADED_GEOMETRY.value, Flag.NO_RANGES.value,
                             Flag.INCONSISTENT.value, Flag.REJECTING.value})


def check_state(state: EkfState, params: SupervisorParams) -> Fault | None:
    """Bounds check of a filter state; None when usable, else the first fault found.

    Finiteness is checked on the mean, the quaternion and the covariance diagonal (a NaN anywhere in P
    reaches the diagonal at the next F P Fᵀ); scalar code, cheap enough for every tick.
    """
    xl = state.x.tolist()
    d = state.P.diagonal().tolist()
    ql = state.q_ref.tolist()
    if not (all_finite(xl) and all_finite(d) and all_finite(ql)):
        return Fault.NON_FINITE
    lim = params.max_position_m
    if xl[0] > lim or xl[0] < -lim or xl[1] > lim or xl[1] < -lim or xl[2] > lim or xl[2] < -lim:
        return Fault.POSITION_BOUND
    lim = params.max_velocity_m_s
    if xl[3] > lim or xl[3] < -lim or xl[4] > lim or xl[4] < -lim or xl[5] > lim or xl[5] < -lim:
        return Fault.VELOCITY_BOUND
    if params.reset_on_cov_bound:
        pv, vv, av = params.max_pos_std_m ** 2, params.max_vel_std_m_s ** 2, params.max_att_std_rad ** 2
        if max(d[0:3]) > pv or max(d[3:6]) > vv or max(d[6:9]) > av:
            return Fault.COVARIANCE_BOUND
    return None


@dataclass(frozen=True, slots=True)
class AnchorHealth:
    """Per-anchor status. `age_s` is the time since the last accepted range (inf if none yet)."""

    index: int
    active: bool
    age_s: float
    accepted: int
    rejected: int
    last_test_ratio: float


@dataclass(frozen=True, slots=True)
class HealthSummary:
    """Snapshot of the estimator's health, for telemetry (low rate, JSON-friendly via `as_dict`).

    Attributes
    ----------
    t_us : int — filter time, µs
    initialised : bool
    phase : str — "ground" or "flight" (or "uninitialised")
    mode : str — "A" or "B"
    pos_std_m, vel_std_m_s, att_std_rad : tuple of 3 float — √diag(P) blocks (ρ and δ in body axes)
    range_test_ratio : float — last UWB test ratio (> 1: rejected)
    range_nis_mean : float — running mean of ν²/s (each clipped at NIS_CLIP) over the last `nis_window` accepted
        or gated ranges
    accel_test_ratio : tuple of 3 float — last accelerometer test ratios (against `accel_gate_nis`)
    accepted : dict — accepted count per sensor ("uwb", "accel", "imu")
    rejected : dict — rejected count per "sensor:reason"
    resets : dict — reset count per fault reason
    anchors : tuple of AnchorHealth
    active_anchors : int
    flags : tuple of str — `Flag` values currently raised
    """

    t_us: int
    initialised: bool
    phase: str
    mode: str
    pos_std_m: tuple[float, float, float]
    vel_std_m_s: tuple[float, float, float]
    att_std_rad: tuple[float, float, float]
    range_test_ratio: float
    range_nis_mean: float
    accel_test_ratio: tuple[float, float, float]
    accepted: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    resets: dict[str, int] = field(default_factory=dict)
    anchors: tuple[AnchorHealth, ...] = ()
    active_anchors: int = 0
    flags: tuple[str, ...] = ()

    @property
    def healthy(self) -> bool:
        """Initialised and no flag other than an anchor dropout with enough anchors left."""
        return self.initialised and not UNHEALTHY_FLAGS.intersection(self.flags)

    def as_dict(self) -> dict[str, object]:
        """Plain dict (JSON-serialisable) of the summary."""
        def clean(v: float) -> float | None:
            return None if not math.isfinite(v) else v
        return {
            "t_us": self.t_us, "initialised": self.initialised, "phase": self.phase, "mode": self.mode,
            "pos_std_m": list(self.pos_std_m), "vel_std_m_s": list(self.vel_std_m_s),
            "att_std_rad": list(self.att_std_rad), "range_test_ratio": clean(self.range_test_ratio),
            "range_nis_mean": clean(self.range_nis_mean),
            "accel_test_ratio": [clean(v) for v in self.accel_test_ratio],
            "accepted": dict(self.accepted), "rejected": dict(self.rejected), "resets": dict(self.resets),
            "anchors": [{"index": a.index, "active": a.active, "age_s": clean(a.age_s),
                         "accepted": a.accepted,
                         "rejected": a.rejected, "last_test_ratio": clean(a.last_test_ratio)}
                        for a in self.anchors],
            "active_anchors": self.active_anchors, "flags": list(self.flags),
        }


class HealthMonitor:
    """Counts and timers behind `HealthSummary`. Fed by the runtime; no clock, time is an argument.

    Parameters
    ----------
    n_anchors : int
    params : SupervisorParams
    """

    def __init__(self, n_anchors: int, params: SupervisorParams) -> None:
        self.params = params
        self.n_anchors = n_anchors
        self.accepted: dict[str, int] = {"imu": 0, "accel": 0, "uwb": 0}
        self.rejected: dict[str, int] = {}
        self.resets: dict[str, int] = {}
        self.anchor_last_ok_us: list[int | None] = [None] * n_anchors
        self.anchor_accepted = [0] * n_anchors
        self.anchor_rejected = [0] * n_anchors
        self.anchor_ratio = [math.nan] * n_anchors
        self.range_ratio = math.nan
        self.accel_ratio = (math.nan, math.nan, math.nan)
        self._nis: deque[float] = deque(maxlen=params.nis_window)
        self._nis_sum = 0.0
        self.last_range_ok_us: int | None = None
        self.first_reject_us: int | None = None
        self.last_reset_us: int | None = None

    # -- feeding ---------------------------------------------------------------------------------------
    def reject(self, sensor: str, reason: Reason, anchor: int | None = None) -> None:
        """Count a measurement that was not applied."""
        key = f"{sensor}:{reason.value}"
        self.rejected[key] = self.rejected.get(key, 0) + 1
        if anchor is not None and 0 <= anchor < self.n_anchors:
            self.anchor_rejected[anchor] += 1

    def record_range(self, t_us: int, anchor: int, inn: Innovation) -> None:
        """Record the outcome of one range update (accepted or gated)."""
        if inn.accepted:
            self.accepted["uwb"] += 1
            self.anchor_accepted[anchor] += 1
            self.anchor_last_ok_us[anchor] = t_us
            self.last_range_ok_us = t_us
            self.first_reject_us = None
        else:
            self.reject("uwb", inn.reason, anchor)
            if inn.reason is Reason.GATE and self.first_reject_us is None:
                self.first_reject_us = t_us
        if math.isfinite(inn.test_ratio):
            self.range_ratio = inn.test_ratio
            self.anchor_ratio[anchor] = inn.test_ratio
            # clipped: one gated outlier (a 50 m range has ν²/s ~ 1e4) moves the mean by at most NIS_CLIP/window,
            # while a filter that gates everything still drives the mean to NIS_CLIP > max_mean_nis
            nis = min(inn.nu * inn.nu / inn.S, NIS_CLIP)
            if len(self._nis) == self._nis.maxlen:
                self._nis_sum -= self._nis[0]
            self._nis.append(nis)
            self._nis_sum += nis

    def record_accel(self, innovations: tuple[Innovation, ...]) -> None:
        """Record the three accelerometer innovations of one sample."""
        if all(i.accepted for i in innovations):
            self.accepted["accel"] += 1
        else:
            for i in innovations:
                if not i.accepted:
                    self.reject("accel", i.reason)
                    break
        self.accel_ratio = tuple(i.test_ratio for i in innovations)  # type: ignore[assignment]

    def record_imu(self) -> None:
        self.accepted["imu"] += 1

    def record_reset(self, t_us: int, fault: Fault) -> None:
        self.resets[fault.value] = self.resets.get(fault.value, 0) + 1
        self.last_reset_us = t_us
        self.first_reject_us = None
        self._nis.clear()
        self._nis_sum = 0.0

    # -- queries ---------------------------------------------------------------------------------------
    def innovation_fail(self, t_us: int) -> bool:
        """True when every range since `reject_timeout_s` ago has been gated out."""
        return (self.first_reject_us is not None
                and t_us - self.first_reject_us > self.params.reject_timeout_s * 1e6)

    def active_anchors(self, t_us: int) -> list[bool]:
        lim = self.params.anchor_timeout_s * 1e6
        return [t is not None and t_us - t <= lim for t in self.anchor_last_ok_us]

    def nis_mean(self) -> float:
        return self._nis_sum / len(self._nis) if self._nis else math.nan

    def _estimate_flags(self, t_us: int, active: list[bool]) -> list[str]:
        """The flags of an initialised estimate at `t_us` (everything but NOT_INITIALISED and RECENT_RESET)."""
        flags: list[str] = []
        n_active = sum(active)
        if not all(active):
            flags.append(Flag.ANCHOR_DROPOUT.value)
        if n_active == 0:
            flags.append(Flag.NO_RANGES.value)
        elif n_active < self.params.min_active_anchors:
            flags.append(Flag.DEGRADED_GEOMETRY.value)
        nis = self.nis_mean()
        if math.isfinite(nis) and len(self._nis) >= min(50, self.params.nis_window) \
                and nis > self.params.max_mean_nis:
            flags.append(Flag.INCONSISTENT.value)
        if self.first_reject_us is not None and t_us - self.first_reject_us > 0.25e6:
            flags.append(Flag.REJECTING.value)
        return flags

    def unhealthy(self, t_us: int) -> bool:
        """An initialised estimate raises a flag of `UNHEALTHY_FLAGS` at `t_us` (the test of
        `HealthSummary.healthy`, without building the summary)."""
        return not UNHEALTHY_FLAGS.isdisjoint(self._estimate_flags(t_us, self.active_anchors(t_us)))

    def summary(self, t_us: int, state: EkfState | None, phase: str, mode: str) -> HealthSummary:
        """The snapshot at filter time `t_us`."""
        active = self.active_anchors(t_us)
        n_active = sum(active)
        flags: list[str] = []
        if state is None:
            flags.append(Flag.NOT_INITIALISED.value)
            pos = vel = att = (math.nan, math.nan, math.nan)
        else:
            sd = np.sqrt(np.maximum(np.diag(state.P), 0.0)).tolist()
            pos, vel, att = tuple(sd[0:3]), tuple(sd[3:6]), tuple(sd[6:9])
            flags = self._estimate_flags(t_us, active)
        if self.last_reset_us is not None and t_us - self.last_reset_us < 1e6:
            flags.append(Flag.RECENT_RESET.value)
        anchors = tuple(
            AnchorHealth(i, active[i],
                         math.inf if self.anchor_last_ok_us[i] is None
                         else (t_us - self.anchor_last_ok_us[i]) * 1e-6,  # type: ignore[operator]
                         self.anchor_accepted[i], self.anchor_rejected[i], self.anchor_ratio[i])
            for i in range(self.n_anchors))
        return HealthSummary(
            t_us=t_us, initialised=state is not None, phase=phase, mode=mode,
            pos_std_m=pos, vel_std_m_s=vel, att_std_rad=att,  # type: ignore[arg-type]
            range_test_ratio=self.range_ratio, range_nis_mean=self.nis_mean(),
            accel_test_ratio=self.accel_ratio, accepted=dict(self.accepted), rejected=dict(self.rejected),
            resets=dict(self.resets), anchors=anchors, active_anchors=n_active, flags=tuple(flags))


class Confidence(StrEnum):
    """Verdict of `ConsistencyMonitor`."""

    UNKNOWN = "unknown"              #: fewer than `min_samples` ranges in the window
    CONSISTENT = "consistent"        #: mean NIS inside [low, high]
    OVERCONFIDENT = "overconfident"  #: mean NIS above `high` (or too many gated): the covariance is too small
    UNDERCONFIDENT = "underconfident"  #: mean NIS below `low`: the covariance is too large


class ConsistencyMonitor:
    """Two-sided innovation consistency test over a sliding window of range updates [I].

    For a consistent filter each accepted range's normalised innovation squared ν²/s is χ²₁ distributed
    (mean 1; 0.97 inside a 3σ gate). The monitor keeps the last `window` applied ranges and compares the mean
    NIS of the accepted ones (each clipped at NIS_CLIP) with [low, high]; ranges the gate rejected do not
    enter the mean (an outlier burst is the radio's fault, not the filter's), but when more than
    `max_gated_fraction` of the window was gated the filter no longer explains its measurements and reads
    over-confident. The defaults [0.4, 2.5] are wider than the χ² band of independent samples (±0.3 at 200
    samples, 99 %) because a flight's innovations are correlated in time; they are a factor ~1.6 in σ either
    way and separate the thesis tuning (mean NIS ≈ 0.05) from the reported-noise one (≈ 1) with a wide margin
    (docs/estimation.md). Pure: no clock, fed with (ν, s, accepted).
    """

    def __init__(self, window: int = 200, low: float = 0.4, high: float = 2.5, min_samples: int = 50,
                 max_gated_fraction: float = 0.8) -> None:
        if window < 1 or not 1 <= min_samples <= window:
            raise ValueError("ConsistencyMonitor: expected window ≥ 1 and 1 ≤ min_samples ≤ window")
        if not (0.0 < low < 1.0 < high and math.isfinite(high)):
            raise ValueError(f"ConsistencyMonitor: expected 0 < low < 1 < high, got {low}, {high}")
        if not 0.0 < max_gated_fraction <= 1.0:
            raise ValueError(f"ConsistencyMonitor: max_gated_fraction must be in (0, 1], got {max_gated_fraction}")
        self.low, self.high, self.min_samples = float(low), float(high), int(min_samples)
        self.max_gated_fraction = float(max_gated_fraction)
        self._win: deque[float] = deque(maxlen=window)    # clipped NIS of accepted ranges, NaN for gated ones
        self._sum = 0.0
        self._n_ok = 0

    def record(self, nu: float, s: float, accepted: bool = True) -> None:
        """Add one applied range: innovation ν (m), its variance s (m²), whether the gate accepted it.
        A non-finite ν or s ≤ 0 (a range rejected before the gate) is ignored."""
        if not (math.isfinite(nu) and math.isfinite(s) and s > 0.0):
            return
        v = min(nu * nu / s, NIS_CLIP) if accepted else math.nan
        if len(self._win) == self._win.maxlen:
            old = self._win[0]
            if old == old:
                self._sum -= old
                self._n_ok -= 1
        self._win.append(v)
        if accepted:
            self._sum += v
            self._n_ok += 1

    def clear(self) -> None:
        self._win.clear()
        self._sum = 0.0
        self._n_ok = 0

    @property
    def mean_nis(self) -> float:
        """Mean clipped NIS of the accepted ranges in the window (NaN when none)."""
        return self._sum / self._n_ok if self._n_ok else math.nan

    @property
    def gated_fraction(self) -> float:
        """Fraction of the window's ranges the gate rejected (NaN when empty)."""
        return 1.0 - self._n_ok / len(self._win) if self._win else math.nan

    def verdict(self) -> Confidence:
        if len(self._win) < self.min_samples:
            return Confidence.UNKNOWN
        if self.gated_fraction > self.max_gated_fraction:
            return Confidence.OVERCONFIDENT
        m = self.mean_nis
        if m > self.high:
            return Confidence.OVERCONFIDENT
        if m < self.low:
            return Confidence.UNDERCONFIDENT
        return Confidence.CONSISTENT
