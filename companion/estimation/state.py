"""State layout and the small value types the estimator core passes around.

The layout is the contract with the C port (`firmware_port/`): `StateIdx` mirrors the C enum
``EKF_STATE_X ... EKF_STATE_DIM`` one to one.

State ξ = (x, ρ, δ) of P6 (6.12) plus a reference attitude R_ref without covariance:

========  =====  ======================================================================
index     name   meaning
========  =====  ======================================================================
0, 1, 2   X..Z   position x of the centre of mass, world frame W (ENU), m
3, 4, 5   PX..PZ ρ = R⁻¹ẋ, velocity expressed in the body frame B (FLU), m/s
6, 7, 8   D0..D2 δ, attitude error, **rotation vector** (full angle), body frame, rad;
                 R = R_ref (I + [δ×]) (6.13). Zero outside the core functions (reset).
========  =====  ======================================================================

`q_ref` is R_ref as a unit quaternion, scalar first, R_WB (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum, StrEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class StateIdx(IntEnum):
    """Index of each entry of the 9-D stochastic state (Crazyflie's kalman_core naming: X.., PX.., D0..)."""

    X = 0
    Y = 1
    Z = 2
    PX = 3
    PY = 4
    PZ = 5
    D0 = 6
    D1 = 7
    D2 = 8
    DIM = 9


#: Slices of the three 3-D blocks.
POS = slice(StateIdx.X, StateIdx.Z + 1)
VEL = slice(StateIdx.PX, StateIdx.PZ + 1)
ATT = slice(StateIdx.D0, StateIdx.D2 + 1)


class EkfState(NamedTuple):
    """The filter state passed into and returned by every core function (treated as immutable).

    Attributes
    ----------
    x : ndarray, shape (9,) — mean of ξ, layout `StateIdx`; δ = 0 between steps
    P : ndarray, shape (9, 9) — covariance of ξ, symmetric
    q_ref : ndarray, shape (4,) — R_ref as a unit quaternion (w, x, y, z), R_WB
    """

    x: FloatArray
    P: FloatArray
    q_ref: FloatArray


class ImuSample(NamedTuple):
    """One IMU sample, body frame B.

    Attributes
    ----------
    gyro_rad_s : ndarray, shape (3,) — rate gyro z_gyro, rad/s (6.8); used as ω̂ (6.11)
    accel_m_s2 : ndarray, shape (3,) — accelerometer z_acc, specific force, m/s² (6.9)
    """

    gyro_rad_s: FloatArray
    accel_m_s2: FloatArray


class RotorInput(NamedTuple):
    """What the filter needs of the rotor speeds: f = κ Σ θ̇ᵢ² (6.4) and θ̇Σ = Σ |θ̇ᵢ| (6.7).

    Attributes
    ----------
    thrust_N : float — static thrust f along body +z, N
    speed_sum_rad_s : float — θ̇Σ, rad/s
    """

    thrust_N: float
    speed_sum_rad_s: float


class Reason(StrEnum):
    """Why a measurement was not applied (rejection reasons are counted by the health supervisor)."""

    NONE = "none"                        #: accepted
    GATE = "gate"                        #: Mahalanobis test failed (outlier)
    NON_FINITE = "non_finite"            #: NaN or inf in the measurement
    OUT_OF_RANGE = "out_of_range"        #: physically impossible value (negative or too long range)
    OUT_OF_ORDER = "out_of_order"        #: time stamp earlier than the last applied sample of the stream
    STALE = "stale"                      #: older than the bounded delay window
    UNKNOWN_ANCHOR = "unknown_anchor"    #: anchor index not in the configured set
    DEGENERATE = "degenerate"            #: ‖p_i − x̂‖ < ε: H_uwb undefined
    NUMERIC = "numeric"                  #: innovation variance not positive / result not finite
    NOT_INITIALISED = "not_initialised"  #: filter not yet initialised
    QUEUE_OVERFLOW = "queue_overflow"    #: pending-measurement queue full
    BAD_SHAPE = "bad_shape"              #: wrong vector length


class Innovation(NamedTuple):
    """Diagnostics of one scalar update (filterpy's y/S plus PX4's innovation test ratio).

    Attributes
    ----------
    nu : float — innovation z − h(x̂), measurement unit
    S : float — innovation variance H P Hᵀ + R, measurement unit squared
    test_ratio : float — (ν²/S) / gate_nis; > 1 means the gate rejects it
    accepted : bool — whether the update was applied
    reason : Reason — `Reason.NONE` when accepted
    """

    nu: float
    S: float
    test_ratio: float
    accepted: bool
    reason: Reason = Reason.NONE

    @property
    def nis(self) -> float:
        """Normalised innovation squared ν²/S."""
        return self.nu * self.nu / self.S if self.S > 0.0 else float("nan")


def innovation_test_ratio(nu: float, S: float, gate_nis: float) -> float:
    """The innovation test ratio (ν²/S)/gate_nis: the normalised innovation squared over the χ² gate, as PX4's
    EKF2 reports it (> 1: the gate rejects). NaN when S ≤ 0 or ν is not finite. The one implementation: the
    range update, the dense baseline and the runtime's range telemetry all call it."""
    if not (S > 0.0 and math.isfinite(nu)):
        return math.nan
    return nu * nu / (S * gate_nis)


def all_finite(values: Sequence[float]) -> bool:
    """True when no value is NaN or ±inf — the one input finiteness check of the estimation core.

    Sums first (a NaN or inf anywhere makes the sum non-finite; one C loop, cheap per sample) and checks each
    value only when the sum is not finite, so finite values whose sum overflows are still accepted.
    """
    if math.isfinite(sum(values)):
        return True
    return all(math.isfinite(v) for v in values)


def accepted(nu: float, S: float, test_ratio: float) -> Innovation:
    """An accepted `Innovation` (built without the NamedTuple keyword machinery: it is on the hot path)."""
    return _tuple_new(Innovation, (nu, S, test_ratio, True, Reason.NONE))


_tuple_new = tuple.__new__


def rejected(reason: Reason, nu: float = float("nan"), S: float = float("nan")) -> Innovation:
    """An `Innovation` for a measurement that was not applied."""
    return Innovation(nu, S, float("nan"), False, reason)


def rotor_input(omega_rad_s: NDArray[np.float64] | list[float] | tuple[float, ...], kappa_f_N_s2: float
                ) -> RotorInput:
    """f = κ Σ θ̇ᵢ² (6.4) and θ̇Σ = Σ|θ̇ᵢ| (6.7) from the rotor speeds (ESC-measured, rad/s).

    The thesis' (6.18) prints "κ Σ θ̇ᵢ" with the square lost; (6.4) has it (`docs/estimation.md` §1 item 7).
    """
    s2 = 0.0
    s1 = 0.0
    for w in (omega_rad_s.tolist() if isinstance(omega_rad_s, np.ndarray) else omega_rad_s):
        s2 += w * w
        s1 += abs(w)
    return RotorInput(kappa_f_N_s2 * s2, s1)
