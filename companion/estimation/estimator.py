"""`Ekf`: the thin stateful wrapper the runtime drives — life cycle, time ordering, phases, supervision.

The numerics are the pure functions of `ekf`, `mm_accel`, `mm_uwb` (or `ukfa`, same interface); this class
only sequences them. It is still part of the pure core: no clock, no I/O, time stamps are arguments.

Life cycle
----------
1. **Uninitialised.** IMU samples and ranges are buffered. As soon as the vehicle is at rest (mean gyro
   norm and specific-force norm within `InitParams` limits over `accel_samples` samples) and at least
   `min_anchors` anchors have `ranges_per_anchor` ranges each, the filter is initialised (`init.py`):
   multilateration of the per-anchor median ranges, roll and pitch from the mean accelerometer, yaw from
   the stated prior.
2. **Ground phase.** While the rotor thrust (from the ESC speeds) is below `liftoff_thrust_ratio` · m‖g‖
   — or while the runtime says the vehicle is landed — the flight model (6.9)/(6.15) does not hold: the
   filter predicts without thrust/drag/gravity, applies the accelerometer as a gravity (tilt) measurement and
   a zero-velocity pseudo-measurement, and keeps fusing ranges.
3. **Flight phase.** P6: predict (6.14)–(6.17) at every IMU sample, accelerometer update (6.18), range
   updates with the Mahalanobis gate.

Per IMU sample (one "tick", the order of Mueller, PhD thesis, ETH Zurich 2018, [P6] Sec. 6.3): predict →
accelerometer → ranges due,
in time-stamp order. A range stamped t_r ≤ t is applied at the tick t with the first-order delay
compensation of `mm_uwb.update_range` (delay t − t_r); ranges older than `max_delay_s` behind the filter
time are rejected as STALE, ranges older than the last applied one as OUT_OF_ORDER, future ranges wait in a
bounded queue. NaN/inf, unknown anchors and impossible ranges are rejected with a counted reason before they
reach the filter.

Supervision: after every tick `supervisor.check_state` runs; on a fault (non-finite, position/velocity
bound, covariance bound) or when every range has been gated out for `reject_timeout_s`, the filter is reset
in flight: position re-multilaterated from the latest ranges, velocity kept with an inflated variance,
attitude kept with inflated variance. Anchor dropout is flagged (the covariance grows by itself) and the
anchor counts as active again as soon as one of its ranges is accepted. In the ground phase, an estimate that
stays unhealthy for `ground_reinit_s` while the vehicle is at rest is re-initialised from a fresh
multilateration (`_ground_recovery`; never in flight), so a fix captured by an outlier delays the arming instead
of preventing it. The fix's covariance uses the noise the ranges were queued with (the reported σ with
`UwbNoise.REPORTED`), so one outlier right after the fix is gated (docs/estimation.md §5).
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from enum import StrEnum
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from . import _kernels as _k
from . import ekf as ekf_core
from . import mm_accel, mm_uwb
from ._kernels import ensure_compiled
from .anchor_bias import BIAS0, augment_fix, ground_reference
from .attitude import quat_to_matrix
from .ekf import NumericalError
from .filter_core import FilterCore
from .init import attitude_from_accel, initial_state, multilaterate
from .params import EstimatorConfig
from .state import (
    EkfState,
    FloatArray,
    ImuSample,
    Innovation,
    Reason,
    RotorInput,
    accepted,
    innovation_test_ratio,
    rejected,
    rotor_input,
)
from .supervisor import Confidence, ConsistencyMonitor, Fault, HealthMonitor, HealthSummary, check_state
from .ukfa import UKFA_CORE

__all__ = ["Ekf", "Phase", "Estimate", "BlockResult", "FilterCore", "EKF_CORE", "make_estimate"]


class Phase(StrEnum):
    """Life-cycle phase of the estimator."""

    UNINITIALISED = "uninitialised"
    GROUND = "ground"
    FLIGHT = "flight"


_EST_FIELDS = ("t_us", "pos_W_m", "vel_W_m_s", "vel_B_m_s", "q_WB", "P", "phase", "pos_cov_W_m2", "vel_cov_W_m2_s2",
               "att_cov_rad2")
_F64 = np.dtype(np.float64)


class Estimate:
    """What the runtime publishes (ODOMETRY, `uwb/<id>/est/state`, the failsafe's inputs).

    The covariances are given in the frames the consumers need, so that no consumer rotates: the filter's
    velocity state is the body-frame ρ ([P6] Eq. 6.3), its world-frame covariance is R P_ρρ Rᵀ with R = R_WB.
    They are computed on first read (then kept): the failsafe takes an estimate at 500 Hz and reads only the
    time, position, velocity and attitude; the covariance readers (ODOMETRY, est/state) come at 50–100 Hz.

    A named tuple in use: the fields in this order (``_fields``), ``_replace``, ``_asdict``, iteration,
    indexing and slicing, ``==`` and pickling as a tuple of the ten values. Treated as immutable; the
    estimators' own estimates have read-only arrays (so have the covariances computed from a read-only P).

    Attributes
    ----------
    t_us : int — filter time, µs
    pos_W_m : ndarray (3,) — position, m, world ENU
    vel_W_m_s : ndarray (3,) — velocity R ρ, m/s, world ENU
    vel_B_m_s : ndarray (3,) — ρ, m/s, body FLU
    q_WB : ndarray (4,) — attitude, scalar first
    P : ndarray (9, 9) — the filter's covariance of (x, ρ, δ) (replay and parity studies)
    phase : Phase
    pos_cov_W_m2 : ndarray (3, 3) — position covariance, world ENU, m²
    vel_cov_W_m2_s2 : ndarray (3, 3) — velocity covariance R P_ρρ Rᵀ, world ENU, (m/s)²
    att_cov_rad2 : ndarray (3, 3) — attitude-error covariance (δ, body FLU rotation vector), rad²
    """

    __slots__ = ("t_us", "pos_W_m", "vel_W_m_s", "vel_B_m_s", "q_WB", "P", "phase", "_R", "_cov")
    _fields = _EST_FIELDS

    t_us: int
    pos_W_m: FloatArray
    vel_W_m_s: FloatArray
    vel_B_m_s: FloatArray
    q_WB: FloatArray
    P: FloatArray
    phase: Phase

    def __init__(self, t_us: int, pos_W_m: FloatArray, vel_W_m_s: FloatArray, vel_B_m_s: FloatArray,
                 q_WB: FloatArray, P: FloatArray, phase: Phase, pos_cov_W_m2: FloatArray | None = None,
                 vel_cov_W_m2_s2: FloatArray | None = None, att_cov_rad2: FloatArray | None = None) -> None:
        self.t_us, self.pos_W_m, self.vel_W_m_s, self.vel_B_m_s = t_us, pos_W_m, vel_W_m_s, vel_B_m_s
        self.q_WB, self.P, self.phase = q_WB, P, phase
        self._R: FloatArray | None = None
        given = (pos_cov_W_m2 is not None) + (vel_cov_W_m2_s2 is not None) + (att_cov_rad2 is not None)
        if given not in (0, 3):
            raise TypeError("Estimate: give all three covariances (pos_cov_W_m2, vel_cov_W_m2_s2, att_cov_rad2) "
                            "or none (then they are computed from P and q_WB when read)")
        self._cov: tuple[FloatArray, FloatArray, FloatArray] | None = (
            (pos_cov_W_m2, vel_cov_W_m2_s2, att_cov_rad2) if given else None)  # type: ignore[assignment]

    # ------------------------------------------------------------------------- the covariances, when read
    def _covariances(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        c = self._cov
        if c is None:
            Pm = np.asarray(self.P, dtype=float)
            R = self._R if self._R is not None else quat_to_matrix(np.asarray(self.q_WB, dtype=float))
            c = (Pm[0:3, 0:3].copy(), R @ Pm[3:6, 3:6] @ R.T, Pm[6:9, 6:9].copy())
            if not Pm.flags.writeable:
                for a in c:
                    a.flags.writeable = False
            self._cov = c
        return c

    @property
    def pos_cov_W_m2(self) -> FloatArray:
        return (self._cov or self._covariances())[0]

    @property
    def vel_cov_W_m2_s2(self) -> FloatArray:
        return (self._cov or self._covariances())[1]

    @property
    def att_cov_rad2(self) -> FloatArray:
        return (self._cov or self._covariances())[2]

    # --------------------------------------------------------------------------- the named-tuple protocol
    def _values(self) -> tuple[Any, ...]:
        c = self._cov or self._covariances()
        return (self.t_us, self.pos_W_m, self.vel_W_m_s, self.vel_B_m_s, self.q_WB, self.P, self.phase, *c)

    def __iter__(self) -> Iterator[Any]:
        return iter(self._values())

    def __len__(self) -> int:
        return 10

    def __getitem__(self, i: Any) -> Any:
        return self._values()[i]

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Estimate):
            return self._values() == other._values()
        if isinstance(other, tuple):
            return self._values() == other
        return NotImplemented

    def __hash__(self) -> int:
        return hash(self._values())

    def __reduce__(self) -> tuple[Any, ...]:
        return (Estimate, self._values())

    def __repr__(self) -> str:
        return "Estimate(" + ", ".join(f"{f}={v!r}" for f, v in zip(_EST_FIELDS, self._values(), strict=True)) + ")"

    @classmethod
    def _make(cls, values: Iterable[Any]) -> Estimate:
        v = tuple(values)
        if len(v) != 10:
            raise TypeError(f"Estimate._make: expected 10 values, got {len(v)}")
        return cls(*v)

    def _asdict(self) -> dict[str, Any]:
        return dict(zip(_EST_FIELDS, self._values(), strict=True))

    def _replace(self, **changes: Any) -> Estimate:
        """A copy with some fields replaced (as a named tuple's): covariances not yet computed stay lazy unless P or
        q_WB change (then the old ones are computed first: the other fields keep their values, as in a tuple)."""
        bad = changes.keys() - set(_EST_FIELDS)
        if bad:
            raise ValueError(f"Estimate._replace: unexpected field names {sorted(bad)!r}")
        lazy = self._cov is None and not (changes.keys() & {"P", "q_WB", "pos_cov_W_m2", "vel_cov_W_m2_s2",
                                                               "att_cov_rad2"})
        if lazy:
            new = Estimate(*(changes.get(f, getattr(self, f)) for f in _EST_FIELDS[:7]))
            new._R = self._R
            return new
        return Estimate(*(changes.get(f, v) for f, v in zip(_EST_FIELDS, self._values(), strict=True)))


def _f64_copy(v: ArrayLike) -> FloatArray:
    """A float64 copy (an ndarray's own ``copy`` when it is one already: the same values, less overhead)."""
    return v.copy() if type(v) is np.ndarray and v.dtype is _F64 else np.array(v, dtype=float)


def make_estimate(t_us: int, pos_W_m: ArrayLike, vel_B_m_s: ArrayLike, q_WB: ArrayLike, P: ArrayLike,
                  phase: Phase) -> Estimate:
    """An `Estimate` from the filter's state (x, ρ, q_ref, P), on copies of the arrays: the world velocity R ρ is
    computed here, the world-frame covariances when first read, once, for every consumer (every backend builds its
    estimate with this)."""
    return _estimate_on(int(t_us), _f64_copy(pos_W_m), _f64_copy(vel_B_m_s), _f64_copy(q_WB), _f64_copy(P), phase)


def _estimate_on(t_us: int, pos: FloatArray, rho: FloatArray, q: FloatArray, Pm: FloatArray, phase: Phase) -> Estimate:
    """`make_estimate` on arrays the estimate may keep (no copies)."""
    R = quat_to_matrix(q)
    e = Estimate(t_us, pos, R @ rho, rho, q, Pm, phase)
    e._R = R
    return e


class BlockResult(NamedTuple):
    """What `Ekf.push_imu_block` rejected: IMU samples (counted by reason in the health monitor) and ESC pushes."""

    imu_rejected: int
    esc_rejected: int


#: `_kernels.flight_block`'s range codes other than OK and GATE, as rejection reasons (`mm_uwb.update_range`)
_BLOCK_RANGE_REASON = {_k.RANGE_NON_FINITE: Reason.NON_FINITE, _k.RANGE_DEGENERATE: Reason.DEGENERATE,
                       _k.RANGE_NUMERIC: Reason.NUMERIC, _k.RANGE_OUT_OF_RANGE: Reason.OUT_OF_RANGE}


#: `push_imu_block`'s result when nothing was rejected (one object: a named tuple's keyword parse per block)
_NOTHING_REJECTED = BlockResult(0, 0)
#: a named tuple built from all its fields, without the keyword parse of its __new__
_new = tuple.__new__

_NO_INT = np.empty(0, dtype=np.int64)
_NO_FLOAT = np.empty(0)

EKF_CORE = FilterCore("ekf", ekf_core.predict, mm_accel.update_accel, mm_accel.update_zero_velocity,
                      mm_uwb.update_range)


def _core(name: str | FilterCore) -> FilterCore:
    if isinstance(name, FilterCore):
        return name
    if name == "ekf":
        return EKF_CORE
    if name == "ukfa":
        return UKFA_CORE
    raise ValueError(f"filter: expected 'ekf' or 'ukfa', got {name!r}")


class Ekf:
    """The estimator the runtime drives (P6 EKF, or the P5 UKFA with ``filter="ukfa"``).

    Parameters
    ----------
    config : EstimatorConfig
    filter : "ekf" or "ukfa"

    Examples
    --------
    >>> est = Ekf(EstimatorConfig())
    >>> est.push_esc(0, [0.0, 0.0, 0.0, 0.0])             # doctest: +SKIP
    >>> est.push_range(1000, anchor=2, range_m=4.1)       # doctest: +SKIP
    >>> est.push_imu(1000, gyro_rad_s, accel_m_s2)        # doctest: +SKIP
    >>> est.estimate(), est.health()                      # doctest: +SKIP
    """

    def __init__(self, config: EstimatorConfig | None = None, *, filter: str | FilterCore = "ekf",
                 record_ranges: bool = False) -> None:
        self.config = EstimatorConfig() if config is None else config
        self.params = self.config.ekf
        self.core = _core(filter)
        if self.core is EKF_CORE:
            # load (or compile) the EKF's compiled kernels now, not at the first IMU sample: on the wall clock
            # the 0.8 s cache load (10 s compile on a fresh checkout) would otherwise stall the 1 kHz loop
            ensure_compiled()
        self.anchors = self.config.anchors_W_m
        self._anchor_tuples = [tuple(a) for a in self.anchors.tolist()]
        n_a = self.anchors.shape[0]
        #: per-anchor range biases as states 9 … 9 + A − 1 (`anchor_bias.py`); the EKF core only
        self._bias = bool(self.params.anchor_bias)
        if self._bias and self.core is not EKF_CORE:
            raise ValueError("anchor_bias: the anchor-bias states are implemented for the EKF core only "
                             f"(filter {self.core.name!r})")
        #: the bias block (mean, covariance) kept across a re-initialisation (the anchors did not change)
        self._kept_bias: tuple[FloatArray, FloatArray] | None = None
        sup = self.config.supervisor
        self.monitor = HealthMonitor(n_a, sup)
        #: two-sided innovation test (over- and under-confidence) on every applied range
        self.consistency_monitor = ConsistencyMonitor(window=sup.nis_window, min_samples=min(50, sup.nis_window))
        self.state: EkfState | None = None
        self.t_us: int | None = None
        self.phase = Phase.UNINITIALISED
        self._flight_phase_guess = Phase.GROUND
        self._rotors = RotorInput(0.0, 0.0)
        self._esc_t_us: int | None = None
        self._queue: list[tuple[int, int, int, float, float]] = []
        self._seq = 0
        self._last_range_t_us: int | None = None
        self._landed_override: bool | None = None
        self._below_since_us: int | None = None
        #: since when the estimate has been unhealthy in the ground phase (`_ground_recovery`)
        self._unhealthy_since_us: int | None = None
        ini = self.config.init
        self._init_accel: deque[tuple[float, float, float]] = deque(maxlen=ini.accel_samples)
        self._init_gyro: deque[tuple[float, float, float]] = deque(maxlen=ini.accel_samples)
        #: the latest (t_us, range_m, Var(η_uwb)) per anchor, for the (re)initialisation's fix
        self._recent: list[deque[tuple[int, float, float]]] = [deque(maxlen=max(ini.ranges_per_anchor, 3))
                                                                for _ in range(n_a)]
        self.last_innovations: dict[str, Innovation | tuple[Innovation, ...]] = {}
        self._kept_q: FloatArray | None = None
        #: (t_us of the range, anchor, range_m, accepted, nu, S, reason) of every range applied, if enabled
        self.range_record: list[tuple[int, int, float, bool, float, float, str]] | None = \
            [] if record_ranges else None
        #: (state, t_us, phase, Estimate) of the last `estimate()`
        self._est_cache: tuple[EkfState, int, Phase, Estimate] | None = None
        self._anchor_array = np.array(self.anchors, dtype=np.float64).reshape(-1, 3)  # writable: one kernel type
        self._timers = np.zeros(_k._NTIMERS, dtype=np.int64)
        self._sup_key: tuple[EstimatorConfig, bool | None] | None = None
        self._sup_vec = np.zeros(_k._NSUP)
        self._rot_cache: tuple[RotorInput, int, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------------------------------------
    # inputs
    # ------------------------------------------------------------------------------------------------
    def push_esc(self, t_us: int, omega_rad_s: ArrayLike) -> bool:
        """Latest ESC-measured rotor speeds (magnitudes, rad/s); held until the next sample."""
        w = omega_rad_s.tolist() if isinstance(omega_rad_s, np.ndarray) else list(omega_rad_s)  # type: ignore
        if len(w) != self.params.vehicle.n_rotors or not all(type(v) is float or isinstance(v, (int, float))
                                                             for v in w):
            self.monitor.reject("esc", Reason.BAD_SHAPE)
            return False
        if not math.isfinite(sum(w)):
            self.monitor.reject("esc", Reason.NON_FINITE)
            return False
        if min(w) < 0.0:
            self.monitor.reject("esc", Reason.OUT_OF_RANGE)
            return False
        if self._esc_t_us is not None and t_us < self._esc_t_us:
            self.monitor.reject("esc", Reason.OUT_OF_ORDER)
            return False
        self._esc_t_us = int(t_us)
        self._rotors = rotor_input(w, self.params.vehicle.kappa_f_N_s2)
        return True

    def push_range(self, t_us: int, anchor: int, range_m: float, std_m: float = math.nan) -> Reason:
        """Queue one UWB range; returns `Reason.NONE` if queued, else the rejection reason (counted).

        ``std_m`` is the 1-sigma the radio reports for this range (UWB_RANGE.range_std_m; NaN: unknown). With
        `UwbNoise.REPORTED` it sets the range's Var(η_uwb) (`EkfParams.range_var_m2`); FIXED ignores it."""
        t_us = int(t_us)
        anchor = int(anchor)
        try:
            std_m = float(std_m)
        except (TypeError, ValueError):
            std_m = math.nan                      # a malformed σ is an unknown one (the configured default)
        sup = self.config.supervisor
        reason = Reason.NONE
        if not 0 <= anchor < self.anchors.shape[0]:
            reason = Reason.UNKNOWN_ANCHOR
        elif not math.isfinite(range_m):
            reason = Reason.NON_FINITE
        elif range_m < 0.0 or range_m > self.params.max_range_m:
            reason = Reason.OUT_OF_RANGE
        elif self.t_us is not None and self.t_us - t_us > sup.max_delay_s * 1e6:
            reason = Reason.STALE
        elif self._last_range_t_us is not None and t_us < self._last_range_t_us:
            reason = Reason.OUT_OF_ORDER
        if reason is not Reason.NONE:
            self.monitor.reject("uwb", reason, anchor if 0 <= anchor < self.anchors.shape[0] else None)
            return reason
        if len(self._queue) >= sup.queue_size:
            heapq.heappop(self._queue)
            self.monitor.reject("uwb", Reason.QUEUE_OVERFLOW)
        self._seq += 1
        heapq.heappush(self._queue, (t_us, self._seq, anchor, float(range_m), self.params.range_var_m2(std_m)))
        return Reason.NONE

    def set_landed(self, landed: bool | None) -> None:
        """Override the thrust-based ground detection (e.g. with PX4's land detector); None = automatic."""
        self._landed_override = landed

    def push_imu(self, t_us: int, gyro_rad_s: ArrayLike, accel_m_s2: ArrayLike) -> bool:
        """Run one filter tick at the IMU time stamp `t_us`. Returns False if the sample was rejected."""
        t_us = int(t_us)
        g = gyro_rad_s if type(gyro_rad_s) is np.ndarray and gyro_rad_s.dtype == np.float64 \
            else np.asarray(gyro_rad_s, dtype=float)
        a = accel_m_s2 if type(accel_m_s2) is np.ndarray and accel_m_s2.dtype == np.float64 \
            else np.asarray(accel_m_s2, dtype=float)
        if g.shape != (3,) or a.shape != (3,):
            self.monitor.reject("imu", Reason.BAD_SHAPE)
            return False
        gl, al = g.tolist(), a.tolist()
        if not math.isfinite(gl[0] + gl[1] + gl[2] + al[0] + al[1] + al[2]):
            self.monitor.reject("imu", Reason.NON_FINITE)
            return False
        if self.t_us is not None and t_us <= self.t_us:
            self.monitor.reject("imu", Reason.OUT_OF_ORDER)
            return False
        self.monitor.record_imu()
        imu = ImuSample(g, a)
        self._update_phase(t_us)
        if self.state is None:
            self._collect_for_init(t_us, gl, al)
            self.t_us = t_us
            return True
        sup = self.config.supervisor
        dt_s = (t_us - self.t_us) * 1e-6  # type: ignore[operator]
        if dt_s > 1.0:
            self._reset(t_us, Fault.IMU_GAP, reinitialise=True)
            self.t_us = t_us
            return True
        n_sub = 1 if dt_s <= sup.max_dt_s else int(math.ceil(dt_s / sup.max_dt_s))
        on_ground = self.phase is Phase.GROUND
        core = self.core
        try:
            st = self.state
            for _ in range(n_sub):
                st = core.predict(st, imu, self._rotors, dt_s / n_sub, self.params, on_ground=on_ground)
            st, acc = core.update_accel(st, imu, self._rotors, dt_s, self.params, on_ground=on_ground)
            self.monitor.record_accel(acc)
            if on_ground:
                st, _ = core.update_zero_velocity(st, self.params)
        except NumericalError:
            self.t_us = t_us
            self._reset(t_us, Fault.NON_FINITE)
            return True
        self.state = st
        self.t_us = t_us
        if on_ground:       # the last samples at rest, for the ground recovery's at-rest test and attitude
            self._init_gyro.append((gl[0], gl[1], gl[2]))
            self._init_accel.append((al[0], al[1], al[2]))
        self._apply_ranges(t_us)
        self._supervise(t_us)
        return True

    def push_imu_block(self, t_us: ArrayLike, gyro_rad_s: ArrayLike, accel_m_s2: ArrayLike,
                       esc: Sequence[tuple[int, int, ArrayLike]] = ()) -> BlockResult:
        """A block of IMU samples in one call, with the same result as `push_imu` per sample (bit-identical).

        ``t_us`` (N,), ``gyro_rad_s`` and ``accel_m_s2`` (N, 3): the samples in arrival order. ``esc``: ESC
        speeds ``(k, t_us, omega_rad_s)`` to `push_esc` just before sample k (k ascending). Ranges are the
        ones pushed so far (`push_range`), each applied at the first sample at or after its stamp, as per
        sample. The flight phase of the EKF (no accelerometer gating) runs as one compiled kernel call per run
        of samples (`_kernels.flight_block`: predict, accelerometer, ranges due, supervision); whatever needs
        the Python path (initialisation, the ground phase, a phase change, a rejected sample, a fault and its
        reset, the UKFA) takes `push_imu` for that sample and the kernel resumes after it.

        Returns the counts of rejected IMU samples and rejected ESC pushes (`BlockResult`)."""
        t_a = np.array(t_us, dtype=np.int64)              # a copy: the kernel reads it (np.array: the fastest)
        if t_a.ndim != 1:
            t_a = t_a.reshape(-1)
        t_l = t_a.tolist()                                # the stamps as ints, for the Python side
        g_a = np.ascontiguousarray(gyro_rad_s, dtype=np.float64)
        a_a = np.ascontiguousarray(accel_m_s2, dtype=np.float64)
        m = t_a.shape[0]
        if g_a.shape != (m, 3) or a_a.shape != (m, 3):
            raise ValueError(f"push_imu_block: expected t_us (N,), gyro and accel (N, 3); got {t_a.shape}, "
                             f"{g_a.shape}, {a_a.shape}")
        # the rotor input in force at each sample (push_esc only sets the rotor input: all pushed first)
        esc_bad = 0
        rot: list[RotorInput] | None = None
        if esc:
            rot = []
            ev = iter(esc)
            nxt = next(ev, None)
            for k in range(m):
                while nxt is not None and nxt[0] <= k:
                    if not self.push_esc(nxt[1], nxt[2]):
                        esc_bad += 1
                    nxt = next(ev, None)
                rot.append(self._rotors)
            while nxt is not None:                        # events past the block: pushed after it
                if not self.push_esc(nxt[1], nxt[2]):
                    esc_bad += 1
                nxt = next(ev, None)
        final_rotors = self._rotors
        imu_bad = 0
        fast = self.core is EKF_CORE and not self.params.accel_gating
        thrust = speed = None
        k = 0
        while k < m:
            ground = self.phase is Phase.GROUND
            if fast and self.state is not None and self._flight_phase_guess is self.phase and (
                    (not ground and self._landed_override is not True)
                    or (ground and self._landed_override is not False and not self.monitor.unhealthy(t_l[k]))):
                if thrust is None:
                    thrust, speed = self._rotor_arrays(rot, m, final_rotors)
                k, resume = self._flight_block(k, t_a, t_l, g_a, a_a, thrust, speed, ground)
                if k >= m:
                    break
                if resume:      # stopped after a ground sample with ranges: sample k is the kernel's again
                    continue
            if rot is not None:
                self._rotors = rot[k]
            if not self.push_imu(t_l[k], g_a[k], a_a[k]):
                imu_bad += 1
            k += 1
        self._rotors = final_rotors
        return BlockResult(imu_bad, esc_bad) if imu_bad or esc_bad else _NOTHING_REJECTED

    def _rotor_arrays(self, rot: list[RotorInput] | None, m: int, rotors: RotorInput) -> tuple[np.ndarray, np.ndarray]:
        """(thrust, θ̇Σ) per sample of a block; without an ESC push in the block the arrays of the last such block
        are reused while the rotor input and the length are the same (the kernel only reads them)."""
        if rot is not None:
            return np.array([r.thrust_N for r in rot]), np.array([r.speed_sum_rad_s for r in rot])
        c = self._rot_cache
        if c is not None and c[0] is rotors and c[1] == m:
            return c[2], c[3]
        thrust, speed = np.full(m, rotors.thrust_N), np.full(m, rotors.speed_sum_rad_s)
        self._rot_cache = (rotors, m, thrust, speed)
        return thrust, speed

    def _flight_block(self, k0: int, t_a: np.ndarray, t_l: list[int], g_a: np.ndarray, a_a: np.ndarray,
                      thrust: np.ndarray, speed: np.ndarray, ground: bool) -> tuple[int, bool]:
        """Samples k0, k0 + 1, … of a block through `_kernels.flight_block` (flight or, healthy, the ground phase):
        the first sample not processed, and whether the kernel may take it (True when the ground phase stopped
        *after* a sample with ranges for the ground recovery's Python health test, not before a sample that
        needs `push_imu`: the caller checks the fast-path conditions again and resumes the kernel there)."""
        st = self.state
        assert st is not None and self.t_us is not None
        q = self._queue
        t_hi = max(t_l[k0:])
        popped = []
        while q and q[0][0] <= t_hi:
            popped.append(heapq.heappop(q))
        n_r = len(popped)
        if n_r:
            rng_t = np.array([p[0] for p in popped], dtype=np.int64)
            rng_a = np.array([p[2] for p in popped], dtype=np.int64)
            rng_r = np.array([p[3] for p in popped], dtype=np.float64)
            rng_var = np.array([p[4] for p in popped], dtype=np.float64)
            status, tick = np.empty(n_r, dtype=np.int64), np.empty(n_r, dtype=np.int64)
            nu_a, s_a = np.empty(n_r), np.empty(n_r)
        else:                                             # no range due: the same empty arrays every time
            rng_t = rng_a = status = tick = _NO_INT
            rng_r = rng_var = nu_a = s_a = _NO_FLOAT
        mon = self.monitor
        timers = self._timers
        below, rej, last = self._below_since_us, mon.first_reject_us, self._last_range_t_us
        timers[0], timers[1] = (0, 0) if below is None else (1, below)
        timers[2], timers[3] = (0, 0) if rej is None else (1, rej)
        timers[4], timers[5] = (0, 0) if last is None else (1, last)
        timers[6] = self._healthy_until(t_l[k0]) if ground else 0
        n = st.P.shape[0]
        x_o, P_o, q_o = _k.empty(n), _k.empty((n, n)), _k.empty(4)
        k, n_used, n0, n1, n2, s0, s1, s2 = _k.K.flight_block(
            st.x, st.P, st.q_ref, x_o, P_o, q_o, t_a, g_a, a_a, thrust, speed, k0, self.t_us, rng_t, rng_a, rng_r,
            rng_var, self._anchor_array, BIAS0 if self._bias else -1, status, nu_a, s_a, tick, timers,
            self._supervision_vector(), _k.packed(self.params), 1 if ground else 0)
        for p in popped[n_used:]:                         # not due yet (or after the stop): back in the queue
            heapq.heappush(q, p)
        done = k - k0
        if done == 0:
            return k, False
        self.state = _new(EkfState, (x_o, P_o, q_o))
        self.t_us = t_l[k - 1]
        self._below_since_us = int(timers[1]) if timers[0] else None
        recover = ground and n_used > 0 and int(tick[n_used - 1]) == k - 1
        if not recover or done > 1:
            self._unhealthy_since_us = None               # healthy samples (a last one with ranges: see below)
        acc = mon.accepted
        acc["imu"] += done
        acc["accel"] += done
        gate = self.params.accel_gate_nis
        mon.accel_ratio = (n0 * n0 / (s0 * gate), n1 * n1 / (s1 * gate), n2 * n2 / (s2 * gate))
        if n_used:
            self._record_block_ranges(popped, n_used, status, nu_a, s_a, tick, t_l)
        if ground:          # the last samples at rest, for the ground recovery's at-rest test and attitude
            self._init_gyro.extend(map(tuple, g_a[k0:k].tolist()))
            self._init_accel.extend(map(tuple, a_a[k0:k].tolist()))
            if recover:
                self._ground_recovery(t_l[k - 1])         # the rest of `_supervise` for a sample with ranges
        return k, recover

    def _healthy_until(self, t_us: int) -> int:
        """The last stamp from `t_us` on at which the (healthy) estimate stays healthy without a new range: an
        active anchor times out after `anchor_timeout_s`, a gated range raises REJECTING after 0.25 s; nothing
        else in `HealthMonitor.unhealthy` moves without a range."""
        mon = self.monitor
        lim = int(math.floor(mon.params.anchor_timeout_s * 1e6))
        until = 2**62
        for t_ok in mon.anchor_last_ok_us:
            if t_ok is not None and t_us - t_ok <= lim:
                until = min(until, t_ok + lim)
        if mon.first_reject_us is not None:
            until = min(until, mon.first_reject_us + 250_000)
        return until

    def _record_block_ranges(self, popped: list, n_used: int, status: np.ndarray, nu_a: np.ndarray,
                             s_a: np.ndarray, tick: np.ndarray, t_l: list[int]) -> None:
        """The bookkeeping of `_apply_ranges` for the ranges the kernel consumed, in the same order."""
        mon = self.monitor
        cons = self.consistency_monitor
        rec = self.range_record
        gate = self.params.uwb_gate_nis
        st_l, nu_l, s_l, tk_l = status.tolist(), nu_a.tolist(), s_a.tolist(), tick.tolist()
        inn = None
        for j in range(n_used):
            t_r, _, anchor, r, var = popped[j]
            code = st_l[j]
            if code == _k.RANGE_OUT_OF_ORDER:
                mon.reject("uwb", Reason.OUT_OF_ORDER, anchor)
                continue
            self._last_range_t_us = t_r
            self._recent[anchor].append((t_r, r, var))
            nu, s = nu_l[j], s_l[j]
            if code == _k.RANGE_OK:
                inn = accepted(nu, s, innovation_test_ratio(nu, s, gate))
            elif code == _k.RANGE_GATE:
                inn = Innovation(nu, s, innovation_test_ratio(nu, s, gate), False, Reason.GATE)
            else:
                inn = rejected(_BLOCK_RANGE_REASON[code], nu, s)
            mon.record_range(t_l[tk_l[j]], anchor, inn)
            cons.record(inn.nu, inn.S, inn.accepted)
            if rec is not None:
                rec.append((t_r, anchor, r, inn.accepted, inn.nu, inn.S, inn.reason.value))
        if inn is not None:
            self.last_innovations["uwb"] = inn

    def _supervision_vector(self) -> np.ndarray:
        """The supervision and phase limits `_kernels.flight_block` reads (built once per configuration)."""
        key = (self.config, self._landed_override)
        if self._sup_key is not None and self._sup_key[0] is key[0] and self._sup_key[1] == key[1]:
            return self._sup_vec
        sup, ph = self.config.supervisor, self.config.phase
        v = np.zeros(_k._NSUP)
        v[_k._S_MAX_DT] = sup.max_dt_s
        v[_k._S_MAX_POS] = sup.max_position_m
        v[_k._S_MAX_VEL] = sup.max_velocity_m_s
        v[_k._S_COV_BOUND] = 1.0 if sup.reset_on_cov_bound else 0.0
        v[_k._S_PV], v[_k._S_VV], v[_k._S_AV] = sup.max_pos_std_m ** 2, sup.max_vel_std_m_s ** 2, \
            sup.max_att_std_rad ** 2
        v[_k._S_LANDED_RATIO] = ph.landed_thrust_ratio
        v[_k._S_LANDED_HOLD_US] = ph.landed_hold_s * 1e6
        v[_k._S_REJECT_US] = sup.reject_timeout_s * 1e6
        v[_k._S_OVERRIDE_FLIGHT] = 1.0 if self._landed_override is False else 0.0
        v[_k._S_OVERRIDE_GROUND] = 1.0 if self._landed_override is True else 0.0
        v[_k._S_LIFTOFF_RATIO] = ph.liftoff_thrust_ratio
        self._sup_key, self._sup_vec = key, v
        return v

    # ------------------------------------------------------------------------------------------------
    # outputs
    # ------------------------------------------------------------------------------------------------
    def estimate(self) -> Estimate | None:
        """The current estimate, or None before initialisation.

        Built when read and cached until the filter moves on (a new state, time or phase): the runtime reads it
        at 50–500 Hz, the filter ticks at 1 kHz. Its arrays are read-only (every reader gets the same object)."""
        st = self.state
        if st is None or self.t_us is None:
            return None
        c = self._est_cache
        if c is not None and c[0] is st and c[1] == self.t_us and c[2] is self.phase:
            return c[3]
        xs = st.x[0:6].copy()                             # one copy for x and ρ, read-only before the views
        xs.flags.writeable = False
        q = st.q_ref.copy()
        q.flags.writeable = False
        Pm = st.P[0:9, 0:9].copy()
        Pm.flags.writeable = False                        # the covariances computed from it: read-only too
        e = _estimate_on(self.t_us, xs[0:3], xs[3:6], q, Pm, self.phase)
        e.vel_W_m_s.flags.writeable = False
        self._est_cache = (st, self.t_us, self.phase, e)
        return e

    @property
    def initialised(self) -> bool:
        """Whether the filter has a state (False before the initial fix and after a reset)."""
        return self.state is not None

    def anchor_biases(self) -> tuple[FloatArray, FloatArray] | None:
        """(b̂, σ_b) per anchor, m — the estimated range biases and their standard deviations; None when the
        anchor-bias states are off (`EkfParams.anchor_bias`) or before initialisation."""
        if not self._bias or self.state is None:
            return None
        st = self.state
        return st.x[BIAS0:].copy(), np.sqrt(np.maximum(np.diag(st.P)[BIAS0:], 0.0))

    def consistency(self) -> Confidence:
        """Over-, under-confident or consistent: the two-sided range-innovation test (`ConsistencyMonitor`)."""
        return self.consistency_monitor.verdict()

    def health(self) -> HealthSummary:
        """The health snapshot at the current filter time."""
        return self.monitor.summary(self.t_us or 0, self.state, self.phase.value, self.params.mode.value)

    # ------------------------------------------------------------------------------------------------
    # internals
    # ------------------------------------------------------------------------------------------------
    def _thrust_ratio(self) -> float:
        veh = self.params.vehicle
        return self._rotors.thrust_N / (veh.mass_kg * veh.gravity_m_s2)

    def _update_phase(self, t_us: int) -> None:
        ph = self.config.phase
        if self._landed_override is not None:
            guess = Phase.GROUND if self._landed_override else Phase.FLIGHT
        else:
            ratio = self._thrust_ratio()
            guess = self._flight_phase_guess
            if guess is Phase.GROUND and ratio >= ph.liftoff_thrust_ratio:
                guess = Phase.FLIGHT
                self._below_since_us = None
            elif guess is Phase.FLIGHT:
                if ratio < ph.landed_thrust_ratio:
                    if self._below_since_us is None:
                        self._below_since_us = t_us
                    if t_us - self._below_since_us >= ph.landed_hold_s * 1e6:
                        guess = Phase.GROUND
                else:
                    self._below_since_us = None
        self._flight_phase_guess = guess
        if self.state is not None:
            if guess is Phase.GROUND and self.phase is Phase.FLIGHT:
                self.state = mm_accel.touchdown(self.state, self.params)  # the contact stops the vehicle
            elif guess is Phase.FLIGHT and self.phase is Phase.GROUND:
                self._init_gyro.clear()       # the ground recovery's samples are those since the last touchdown
                self._init_accel.clear()
            self.phase = guess

    def _pop_due_ranges(self, t_us: int) -> list[tuple[int, int, float, float]]:
        out = []
        q = self._queue
        while q and q[0][0] <= t_us:
            t_r, _, anchor, r, var = heapq.heappop(q)
            out.append((t_r, anchor, r, var))
        return out

    def _apply_ranges(self, t_us: int) -> None:
        st = self.state
        assert st is not None
        update = self.core.update_range
        bias = self._bias
        for t_r, anchor, r, var in self._pop_due_ranges(t_us):
            if self._last_range_t_us is not None and t_r < self._last_range_t_us:
                self.monitor.reject("uwb", Reason.OUT_OF_ORDER, anchor)
                continue
            self._last_range_t_us = t_r
            self._recent[anchor].append((t_r, r, var))
            if bias:
                st, inn = update(st, r, self._anchor_tuples[anchor], self.params, delay_s=(t_us - t_r) * 1e-6,
                                  var_m2=var, bias_index=BIAS0 + anchor)
            else:
                st, inn = update(st, r, self._anchor_tuples[anchor], self.params, delay_s=(t_us - t_r) * 1e-6,
                                  var_m2=var)
            self.monitor.record_range(t_us, anchor, inn)
            self.consistency_monitor.record(inn.nu, inn.S, inn.accepted)
            if self.range_record is not None:
                self.range_record.append((t_r, anchor, r, inn.accepted, inn.nu, inn.S, inn.reason.value))
            self.last_innovations["uwb"] = inn
        self.state = st

    def _supervise(self, t_us: int) -> None:
        assert self.state is not None
        fault = check_state(self.state, self.config.supervisor)
        if fault is None and self.monitor.innovation_fail(t_us):
            fault = Fault.INNOVATION_FAIL
        if fault is not None:
            self._reset(t_us, fault)
        elif self.phase is Phase.GROUND:
            self._ground_recovery(t_us)
        else:
            self._unhealthy_since_us = None

    def _collect_for_init(self, t_us: int, gyro: list[float], accel: list[float]) -> None:
        self._init_gyro.append((gyro[0], gyro[1], gyro[2]))
        self._init_accel.append((accel[0], accel[1], accel[2]))
        for t_r, anchor, r, var in self._pop_due_ranges(t_us):
            self._last_range_t_us = t_r
            self._recent[anchor].append((t_r, r, var))
        self._try_initialise(t_us)

    def _latest_ranges(self, t_us: int, max_age_s: float, min_count: int
                       ) -> tuple[list[int], list[float], float]:
        """Per anchor with ≥ ``min_count`` ranges no older than ``max_age_s``: the median range; and σ_fix, the
        standard deviation the fix's covariance σ² (JᵀJ)⁻¹ is computed with — the largest Var(η_uwb) of the ranges
        taken (the noise each range was queued with: `EkfParams.range_var_m2`, the radio's reported σ with
        `UwbNoise.REPORTED`, `uwb_var_m2` with FIXED), so P0 is as honest as the range noise model."""
        idx, rng = [], []
        var_max = 0.0
        lim = max_age_s * 1e6
        for a, buf in enumerate(self._recent):
            vals = [(r, v) for (t, r, v) in buf if t_us - t <= lim]
            if len(vals) >= min_count:
                idx.append(a)
                rng.append(float(np.median([r for r, _ in vals])))
                var_max = max(var_max, max(v for _, v in vals))
        return idx, rng, math.sqrt(var_max) if var_max > 0.0 else math.sqrt(self.params.uwb_var_m2)

    def _at_rest(self) -> tuple[bool, FloatArray]:
        """(at rest, mean specific force) over the last `InitParams.accel_samples` IMU samples: the norm of the
        mean gyro and the deviation of the mean specific force's norm from ‖g‖ within the `InitParams` limits."""
        ini = self.config.init
        acc = np.array(self._init_accel)
        f_mean = acc.mean(axis=0)
        at_rest = (float(np.linalg.norm(np.array(self._init_gyro).mean(axis=0))) <= ini.max_rest_gyro_rad_s
                   and abs(float(np.linalg.norm(f_mean)) - self.params.vehicle.gravity_m_s2)
                   <= ini.max_rest_accel_dev_m_s2)
        return at_rest, f_mean

    def _try_initialise(self, t_us: int) -> None:
        ini = self.config.init
        if len(self._init_accel) < ini.accel_samples:
            return
        at_rest, f_mean = self._at_rest()
        in_flight = self._flight_phase_guess is Phase.FLIGHT
        if not at_rest and not in_flight:
            return
        state = self._initial_fix(t_us, at_rest, f_mean, self._kept_bias)
        if state is None:
            return
        self.state = state
        self.phase = self._flight_phase_guess
        self.monitor.first_reject_us = None

    def _initial_fix(self, t_us: int, at_rest: bool, f_mean: FloatArray,
                     kept: tuple[FloatArray, FloatArray] | None) -> EkfState | None:
        """The initial state from a fresh multilateration of the latest ranges (None when there is no fix): at
        rest, the per-anchor medians of `ranges_per_anchor` ranges of the last 2 s and the attitude from the
        mean specific force; in flight, one range per anchor of the last 0.5 s and the kept attitude."""
        ini = self.config.init
        g = self.params.vehicle.gravity_m_s2
        idx, rng, sigma_m = self._latest_ranges(t_us, 2.0 if at_rest else 0.5,
                                                ini.ranges_per_anchor if at_rest else 1)
        if len(idx) < ini.min_anchors:
            return None
        rng = self._bias_corrected(idx, rng, kept)
        ml = multilaterate(self.anchors[idx], rng, sigma_m=sigma_m,
                           max_residual_m=ini.max_residual_m, z_min_m=float(self.anchors[:, 2].min()) - 0.5)
        if not ml.ok:
            return None
        if at_rest:
            q = attitude_from_accel(f_mean, ini.yaw_prior_rad)
            var_xy = max(self.params.ground_accel_var_m2_s4[0], self.params.ground_accel_var_m2_s4[1])
            tilt_std = math.sqrt(var_xy / len(self._init_accel)) / g
            vel_std = None
        else:
            # (re)initialisation in flight: the accelerometer does not see the tilt here (6.9); keep the last
            # attitude if there is one, else level, with a wide prior.
            q = self._kept_q if self._kept_q is not None else attitude_from_accel((0.0, 0.0, g),
                                                                                  ini.yaw_prior_rad)
            tilt_std = math.radians(10.0)
            vel_std = 2.0
        state = self._with_bias(initial_state(ml.pos_W_m, ml.cov_m2, q, init=ini, params=self.params,
                                              tilt_std_rad=tilt_std, vel_std_m_s=vel_std), kept, idx)
        if self._bias and at_rest:
            state = ground_reference(state, self.params)   # the known ground plane, once per fix at rest
        return state

    def _ground_recovery(self, t_us: int) -> None:
        """Ground phase: an estimate unhealthy for `ground_reinit_s` while the vehicle rests is re-initialised
        from a fresh multilateration (counted as the reset `ground_unhealthy`); without a fix (too few anchors)
        or not at rest the estimate is kept and the test repeats after the next `ground_reinit_s`."""
        if not self.monitor.unhealthy(t_us):
            self._unhealthy_since_us = None
            return
        if self._unhealthy_since_us is None:
            self._unhealthy_since_us = t_us
            return
        if t_us - self._unhealthy_since_us < self.config.supervisor.ground_reinit_s * 1e6:
            return
        self._unhealthy_since_us = t_us
        if len(self._init_accel) < self.config.init.accel_samples:
            return
        at_rest, f_mean = self._at_rest()
        if not at_rest:
            return
        kept = self._bias_of(self.state)
        state = self._initial_fix(t_us, True, f_mean, kept)
        if state is None:
            return
        self.monitor.record_reset(t_us, Fault.GROUND_UNHEALTHY)
        self.consistency_monitor.clear()
        self.state = state
        self._unhealthy_since_us = None

    def _reset(self, t_us: int, fault: Fault, *, reinitialise: bool = False) -> None:
        """Out-of-bounds / divergence reset (counted). In flight: re-multilaterate, keep attitude."""
        self.monitor.record_reset(t_us, fault)
        self.consistency_monitor.clear()
        old = self.state
        if reinitialise or old is None or not np.all(np.isfinite(old.q_ref)):
            self._reinitialise()
            return
        idx, rng, sigma_m = self._latest_ranges(t_us, 0.5, 1)
        if len(idx) < 4:
            self._reinitialise()
            return
        x0 = old.x[0:3] if np.all(np.isfinite(old.x[0:3])) else None
        kept = self._bias_of(old)
        rng = self._bias_corrected(idx, rng, kept)
        ml = multilaterate(self.anchors[idx], rng, sigma_m=sigma_m, x0_W_m=x0, max_residual_m=2.0)
        if not ml.ok:
            ml = multilaterate(self.anchors[idx], rng, sigma_m=sigma_m, max_residual_m=2.0,
                               z_min_m=float(self.anchors[:, 2].min()) - 0.5)
            if not ml.ok:
                self._reinitialise()
                return
        sup = self.config.supervisor
        rho = old.x[3:6].copy()
        if not (np.all(np.isfinite(rho)) and np.all(np.abs(rho) < sup.max_velocity_m_s)):
            rho = np.zeros(3)
        att_std = np.sqrt(np.clip(np.diag(old.P)[6:9], 0.0,
                                  None)) if np.all(np.isfinite(old.P)) else np.zeros(3)
        tilt = max(float(max(att_std[0], att_std[1])), math.radians(3.0))
        yaw = max(float(att_std[2]), math.radians(15.0))
        self.state = self._with_bias(initial_state(ml.pos_W_m, ml.cov_m2, old.q_ref, init=self.config.init,
                                                   params=self.params, tilt_std_rad=tilt, vel_B_m_s=rho,
                                                   vel_std_m_s=1.0, yaw_std_rad=yaw), kept, idx)
        self.monitor.first_reject_us = None

    def _with_bias(self, state: EkfState, kept: tuple[FloatArray, FloatArray] | None, used: list[int]) -> EkfState:
        """The 9-state `state` (a multilateration fix from the anchors ``used``) augmented by the anchor-bias
        block (the kept one, else the prior) and the fix's correlation with it, when enabled."""
        if not self._bias:
            return state
        return augment_fix(state, self.anchors.shape[0], self.params, self.anchors, used, kept)

    def _bias_corrected(self, idx: list[int], rng: list[float], kept: tuple[FloatArray, FloatArray] | None
                        ) -> list[float]:
        """The ranges with the kept bias estimate subtracted (unchanged when the bias states are off)."""
        if not self._bias or kept is None:
            return rng
        return [r - float(kept[0][a]) for a, r in zip(idx, rng, strict=True)]

    def _bias_of(self, state: EkfState | None) -> tuple[FloatArray, FloatArray] | None:
        """The bias block of a state, if it has one and it is finite (else the one kept before, if any)."""
        if not self._bias or state is None or state.x.shape[0] <= BIAS0:
            return self._kept_bias
        b, B = state.x[BIAS0:].copy(), state.P[BIAS0:, BIAS0:].copy()
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(B))):
            return self._kept_bias
        return b, B

    def _reinitialise(self) -> None:
        self._kept_bias = self._bias_of(self.state)
        if self.state is not None and np.all(np.isfinite(self.state.q_ref)):
            self._kept_q = self.state.q_ref.copy()
        self.state = None
        self.phase = Phase.UNINITIALISED
        self._init_accel.clear()
        self._init_gyro.clear()

