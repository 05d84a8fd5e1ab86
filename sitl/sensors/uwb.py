"""UWB two-way-ranging tag with the repeated-reply algorithm of [P6] §5 (pure core).

Protocol ([P6] (6.19)–(6.21), §5). The tag (on the vehicle) sends M0 at
``Q_tx0`` on its own clock. The anchor timestamps its reception, waits its fixed reply delay δ = 1 ms **on its own
clock**, sends M1, waits δ again and sends the repeated reply M2. The tag timestamps ``Q_rx1`` and ``Q_rx2`` and
computes, in its clock ticks::

    z_δQ  = Q_rx2 − Q_rx1                         = δ_Q + n2 − n1          (6.19)
    δ̂_Q  ← low-pass(z_δQ)                         (one filter per anchor)
    z_TOF = (Q_rx1 − Q_tx0 − δ̂_Q) / 2              = f + (n1 + n0)/2        (6.20)
    z_uwb = c z_TOF                                 = ‖p_i − x‖ + η_uwb      (6.21)

Emulation choices ([I], recorded here):

- Every radio has a clock with a rate offset ε (initially uniform in ±``clock_ppm_max``) that drifts as a random walk
  (``clock_random_walk_ppm_sqrt_s``). Clocks are 40-bit counters of DW1000 ticks (1/(128·499.2 MHz) ≈ 15.65 ps)
  that wrap every 17.2 s; the tag does its timestamp arithmetic on integers modulo 2⁴⁰.
- Each reception timestamp gets Gaussian noise of σ = 0.17 ns/√2, so that n2 − n1 and n1 + n0 both have
  σ = 0.17 ns ([P6] §5.1) and the range noise is c·0.17 ns/2 ≈ 0.0255 m.
- δ̂_Q is a first-order low-pass (gain ``delta_q_filter_gain`` per exchange with that anchor, a running mean for
  the first 1/gain exchanges) with a gate that rejects z_δQ more than ``delta_q_gate_s`` from the estimate
  (the Fig. 6.3 outliers of n2 − n1). ``compensate_delta_q = False`` uses the nominal δ instead, which leaves the
  bias c·ε·δ/2 that the repeated reply exists to remove (≈ 3 m at 20 ppm).
- Timing: an exchange starts at its slot time ``t0``; the range is valid at ``t0 + δ/2`` (the midpoint of the two
  legs it measures) and available at ``t0 + 2δ + processing_delay_s``. The vehicle moves during the exchange
  (each leg uses the position at its own time).
- Field faults (the systematic bias discussed in [P6] §6.2): per-anchor constant bias, an orientation-dependent bias
  ``orientation_bias_m · (1 − |cos θ|)`` with θ the angle between the tag antenna axis (body z) and the line of
  sight (the thesis' suspected antenna group delay), outliers of three sizes at configurable rates (small ±0.3–0.7 m,
  medium +3–5 m, large +20–100 m), NLOS (positive bias) and dropouts per anchor, and garbage.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sitl import _kernels as _k
from sitl._kernels import K
from sitl.constants import SPEED_OF_LIGHT_M_S
from sitl.sensors.noise import GaussianBlock

__all__ = [
    "Anchor",
    "DW_TICK_S",
    "P6_DEFAULT_ANCHORS",
    "RangeKind",
    "RangeMeasurement",
    "UwbParams",
    "UwbTag",
]

DW_TICK_S = _k.DW_TICK_S
"""DW1000 timestamp resolution, 1/(128·499.2 MHz) ≈ 15.65 ps."""
_WRAP = _k.WRAP  # 2⁴⁰

P6_DEFAULT_ANCHORS = (
    (-4.0, -3.0, 0.0),
    (4.0, -3.0, 0.0),
    (0.0, 4.0, 0.0),
    (-4.0, 3.0, 1.7),
    (4.0, 3.0, 1.7),
)
"""Five anchors as described in [P6] §6 (three on the floor in an approximately isosceles triangle, two
at about 1.7 m). The thesis gives no coordinates; these are invented ones [I] in an 8 × 7 m room, world ENU, m.
The floor triangle has sides 8.00, 8.06 and 8.06 m."""


class RangeKind(enum.IntEnum):
    """What produced a range (ground truth for tests; a real tag cannot know)."""

    NOMINAL = 0
    OUTLIER_SMALL = 1
    OUTLIER_MEDIUM = 2
    OUTLIER_LARGE = 3
    NLOS = 4
    GARBAGE = 5


@dataclass(frozen=True, slots=True)
class Anchor:
    """A fixed UWB anchor. ``bias_m`` is a constant range bias (e.g. antenna delay miscalibration)."""

    id: int
    position_m: tuple[float, float, float]
    bias_m: float = 0.0


@dataclass(frozen=True, slots=True)
class UwbParams:
    """Two-way-ranging configuration (defaults: [P6] §5 and §6.1)."""

    rate_hz: float = 200.0  # ranging requests per second, round-robin over the anchors ([P6] §6)
    reply_delay_s: float = 1e-3  # δ ([P6] §5.1)
    timestamp_noise_s: float = 0.17e-9 / math.sqrt(2.0)  # per reception; σ(n2 − n1) = 0.17 ns ([P6] §5.1)
    clock_ppm_max: float = 20.0
    clock_random_walk_ppm_sqrt_s: float = 0.002
    delta_q_filter_gain: float = 0.01
    delta_q_gate_s: float = 1e-9
    compensate_delta_q: bool = True
    processing_delay_s: float = 100e-6
    outlier_rate_small: float = 0.0
    outlier_rate_medium: float = 0.0
    outlier_rate_large: float = 0.0
    timestamp_outlier_rate: float = 0.0  # outliers of n2 − n1 (Fig. 6.3), absorbed by the δ̂_Q gate
    orientation_bias_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"uwb rate_hz must be > 0, got {self.rate_hz}")
        if not 0 < self.delta_q_filter_gain <= 1:
            raise ValueError("uwb delta_q_filter_gain must be in (0, 1]")
        for name in ("outlier_rate_small", "outlier_rate_medium", "outlier_rate_large", "timestamp_outlier_rate"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"uwb {name} must be in [0, 1]")
        slot_s = 1.0 / self.rate_hz
        if 2 * self.reply_delay_s + self.processing_delay_s >= slot_s:
            raise ValueError(
                f"uwb exchange (2 x reply_delay_s + processing_delay_s = "
                f"{2 * self.reply_delay_s + self.processing_delay_s:g} s) must fit in one slot (1/rate_hz = {slot_s:g} s)"
            )

    @property
    def sigma_m(self) -> float:
        """Nominal range noise c·σ(n1 + n0)/2 (≈ 0.0255 m with the defaults, [P6] §5.1)."""
        return SPEED_OF_LIGHT_M_S * self.timestamp_noise_s * math.sqrt(2.0) / 2.0


class RangeMeasurement(NamedTuple):
    """One range produced by the tag (immutable; a named tuple).

    ``t_us``: time the range refers to (validity); ``rx_t_us``: when the tag has it; ``anchor``: index into the
    tag's anchor list; ``kind``: ground truth of what produced it.
    """

    t_us: int
    rx_t_us: int
    anchor: int
    range_m: float
    true_range_m: float
    kind: RangeKind


_NOMINAL = RangeKind.NOMINAL  # hot path: an enum member read through its class costs ~0.1 µs on Python 3.11
_OUTLIER_SIZES = (RangeKind.OUTLIER_LARGE, RangeKind.OUTLIER_MEDIUM, RangeKind.OUTLIER_SMALL)  # the draw order
_new = tuple.__new__  # RangeMeasurement without the keyword-argument parse of its __new__


def _clock_rows(rng: np.random.Generator, n: int, ppm: float,
                rw_ppm_sqrt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``n`` free-running 40-bit tick counters with drifting rate offsets (the tag's, then one per anchor): integer
    rows (phase ticks, time µs) and float rows (fractional ticks, ε, σ_rw) for the kernels (``clock_advance``,
    ``clock_stamp``, ``clock_time_of`` in ``sitl/_kernels.py``); ε starts uniform in ±``ppm``, the phase uniform."""
    ci = np.zeros((n, 2), dtype=np.int64)
    cf = np.zeros((n, 3))
    for k in range(n):
        cf[k, _k.C_EPS] = float(rng.uniform(-ppm, ppm)) * 1e-6
        ci[k, _k.C_PHASE] = int(rng.integers(0, _WRAP)) % _WRAP
        cf[k, _k.C_RW] = rw_ppm_sqrt_s * 1e-6
    return ci, cf


@dataclass
class _DeltaQFilter:
    estimate_ticks: float = 0.0
    count: int = 0
    rejected_in_row: int = 0
    rejected: int = 0


@dataclass
class UwbFaults:
    """Fault state switched by the scenario schedule or MAVLink failure injection."""

    off: bool = False
    garbage: bool = False
    dropped: set[int] = field(default_factory=set)  # anchor indices
    nlos_bias_m: dict[int, float] = field(default_factory=dict)
    extra_outlier_rate: dict[str, float] = field(default_factory=dict)  # size -> rate


class UwbTag:
    """The vehicle's ranging radio. Call :meth:`due` / :meth:`exchange` from the simulation loop."""

    def __init__(self, params: UwbParams, anchors: list[Anchor], rng: np.random.Generator) -> None:
        if not anchors:
            raise ValueError("the UWB tag needs at least one anchor")
        self.params = params
        self.anchors = list(anchors)
        self._rng = rng
        sigma = params.timestamp_noise_s
        self._noise = GaussianBlock(rng, 3, scale=(sigma, sigma, sigma))  # n0, n1, n2 in s
        _k.ensure_compiled()
        # clock 0 the tag's, clock 1 + i anchor i's; their time (µs) mirrored here: a clock that advances draws
        # its random-walk step from ``rng`` (tag first, then the anchor), in the model's order
        self._clk_i, self._clk_f = _clock_rows(rng, 1 + len(anchors), params.clock_ppm_max,
                                               params.clock_random_walk_ppm_sqrt_s)
        self._clk_t_us = [0] * (1 + len(anchors))
        self._clk_walks = params.clock_random_walk_ppm_sqrt_s * 1e-6 > 0.0
        self._randn = rng.standard_normal
        self._anchor_xyz = [tuple(float(v) for v in a.position_m) for a in anchors]
        self._filters = [_DeltaQFilter() for _ in anchors]
        self._reply_ticks = round(params.reply_delay_s / DW_TICK_S)
        self._slot_us = round(1e6 / params.rate_hz)
        self._valid_after_us = round(0.5e6 * params.reply_delay_s)  # the range refers to the exchange's midpoint
        self._rx_after_us = math.ceil((2 * params.reply_delay_s + params.processing_delay_s) * 1e6)
        self._outlier_rates = (params.outlier_rate_large, params.outlier_rate_medium, params.outlier_rate_small)
        self._outliers_configured = any(r != 0.0 for r in self._outlier_rates)
        self._random = rng.random
        self._gate_ticks = params.delta_q_gate_s / DW_TICK_S
        self._mid_s = 0.5 * params.reply_delay_s
        self._next_slot_us = 0
        self._slot = 0
        self.faults = UwbFaults()
        self.exchanges = 0
        self.dropouts = 0

    # ------------------------------------------------------------------------------------------- queries --
    def clock_offsets_ppm(self) -> tuple[float, list[float]]:
        """Current rate offsets (tag, anchors) in ppm (ground truth)."""
        eps = (self._clk_f[:, _k.C_EPS] * 1e6).tolist()
        return eps[0], eps[1:]

    def delta_q_estimates_s(self) -> list[float]:
        """The tag's current δ̂_Q per anchor, s (NaN before the first exchange)."""
        return [f.estimate_ticks * DW_TICK_S if f.count else math.nan for f in self._filters]

    def delta_q_rejections(self) -> list[int]:
        return [f.rejected for f in self._filters]

    def due(self, t_us: int) -> bool:
        """Whether a ranging slot starts at or before ``t_us``."""
        return t_us >= self._next_slot_us

    # ------------------------------------------------------------------------------------------ exchange --
    def exchange(self, t_us: int, position_m: tuple[float, float, float], velocity_m_s: tuple[float, float, float],
                 r_wb: np.ndarray | None = None) -> RangeMeasurement | None:
        """Run the slot due at ``t_us`` (round-robin anchor) with the vehicle at ``position_m`` moving at
        ``velocity_m_s``; ``r_wb`` (body → world) is needed only for the orientation-dependent bias.

        Returns the measurement (available at its ``rx_t_us``) or None if the anchor did not answer.
        """
        p = self.params
        t0_us = self._next_slot_us if self._next_slot_us <= t_us else t_us
        self._next_slot_us = t0_us + self._slot_us
        i = self._slot % len(self.anchors)
        self._slot += 1
        self.exchanges += 1
        faults = self.faults
        if faults.off or i in faults.dropped:
            self.dropouts += 1
            return None
        anchor = self.anchors[i]
        ax, ay, az = self._anchor_xyz[i]
        px, py, pz = position_m
        vx, vy, vz = velocity_m_s
        c = SPEED_OF_LIGHT_M_S

        # the draws, in the model's order: the clocks' random-walk steps (tag, anchor; when they advance), the
        # reception noise row, a timestamp outlier of M2; then the exchange's timestamps, compiled
        clk_t, k = self._clk_t_us, 1 + i
        draw_tag = draw_anc = 0.0
        if t0_us > clk_t[0]:
            clk_t[0] = t0_us
            if self._clk_walks:
                draw_tag = self._randn()
        if t0_us > clk_t[k]:
            clk_t[k] = t0_us
            if self._clk_walks:
                draw_anc = self._randn()
        row = self._noise.take()
        n2_extra = 0.0
        if p.timestamp_outlier_rate > 0.0 and self._rng.random() < p.timestamp_outlier_rate:
            n2_extra = float(self._rng.uniform(2e-9, 10e-9))  # a late first-path detection on M2 (Fig. 6.3)
        z_dq, round_trip, true_range = K.uwb_legs(
            self._clk_i, self._clk_f, k, t0_us, draw_tag, draw_anc, self._noise.arr, row, n2_extra,
            float(px), float(py), float(pz), float(vx), float(vy), float(vz), ax, ay, az, self._reply_ticks,
            self._mid_s, 2.0)
        z_dq, round_trip, true_range = int(z_dq), int(round_trip), float(true_range)  # (numpy scalars when interpreted)

        # --- what the tag computes, in integer ticks modulo 2^40 ---
        # z_dq = Q_rx2 − Q_rx1 (6.19)
        delta_q = self._filter_delta_q(i, z_dq) if p.compensate_delta_q else float(self._reply_ticks)
        range_m = c * 0.5 * (round_trip - delta_q) * DW_TICK_S  # (6.20), (6.21)

        t_valid_us = t0_us + self._valid_after_us
        mid = self._mid_s
        range_m += anchor.bias_m
        if p.orientation_bias_m != 0.0 and r_wb is not None and true_range > 0.0:
            dx = (ax - (px + vx * mid)) / true_range
            dy = (ay - (py + vy * mid)) / true_range
            dz = (az - (pz + vz * mid)) / true_range
            # (R_WBᵀ d)_z: the body z axis (third column of R_WB) against the unit line of sight
            cos_theta = float(r_wb[0][2] * dx + r_wb[1][2] * dy + r_wb[2][2] * dz)
            range_m += p.orientation_bias_m * (1.0 - abs(cos_theta))
        kind = _NOMINAL
        if i in faults.nlos_bias_m:
            range_m += faults.nlos_bias_m[i] * (1.0 + 0.5 * float(self._rng.random()))
            kind = RangeKind.NLOS
        if self._outliers_configured or faults.extra_outlier_rate:
            kind, range_m = self._outliers(kind, range_m)
        if faults.garbage:
            range_m = float(self._rng.uniform(-10.0, 200.0))
            kind = RangeKind.GARBAGE
        return _new(RangeMeasurement, (t_valid_us, t0_us + self._rx_after_us, i, range_m, true_range, kind))

    def _filter_delta_q(self, i: int, z_ticks: int) -> float:
        f = self._filters[i]
        if f.count >= 10 and abs(z_ticks - f.estimate_ticks) > self._gate_ticks:
            f.rejected += 1
            f.rejected_in_row += 1
            if f.rejected_in_row < 20:
                return f.estimate_ticks
            f.count = 0  # persistent disagreement: the clock jumped, start again
        f.rejected_in_row = 0
        f.count += 1
        gain = max(self.params.delta_q_filter_gain, 1.0 / f.count)
        f.estimate_ticks += gain * (z_ticks - f.estimate_ticks)
        return f.estimate_ticks

    def _outliers(self, kind: RangeKind, range_m: float) -> tuple[RangeKind, float]:
        extra = self.faults.extra_outlier_rate
        r_large, r_medium, r_small = self._outlier_rates
        if extra:
            r_large += extra.get("large", 0.0)
            r_medium += extra.get("medium", 0.0)
            r_small += extra.get("small", 0.0)
        if r_large == 0.0 and r_medium == 0.0 and r_small == 0.0:
            return kind, range_m
        u = self._random()
        # one uniform draw picks the size: large, then medium, then small (cumulative rates)
        acc = 0.0
        for k, rate in zip(_OUTLIER_SIZES, (r_large, r_medium, r_small)):  # noqa: B905 - both have 3
            acc += rate
            if u < acc:
                if k is RangeKind.OUTLIER_SMALL:
                    size = float(self._rng.uniform(0.3, 0.7)) * (1.0 if self._rng.random() < 0.5 else -1.0)
                elif k is RangeKind.OUTLIER_MEDIUM:
                    size = float(self._rng.uniform(3.0, 5.0))
                else:
                    size = float(self._rng.uniform(20.0, 100.0))
                return k, range_m + size
        return kind, range_m
