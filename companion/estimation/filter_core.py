"""`FilterCore`: the four pure functions a filter provides to the `Ekf` sequencer.

One small module that both filters import (`estimator` for the P6 EKF, `ukfa` for the P5 UKFA), so neither
imports the other: ``predict``, ``update_accel``, ``update_zero_velocity`` and ``update_range`` take and return
the same `EkfState` (the body-frame attitude error δ of Mueller, PhD thesis, ETH Zurich 2018, [P6] Eq. 6.3).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FilterCore"]


@dataclass(frozen=True, slots=True)
class FilterCore:
    """The four core functions of one filter (the EKF in `ekf`/`mm_accel`/`mm_uwb`, the UKFA in `ukfa`)."""

    name: str
    predict: object
    update_accel: object
    update_zero_velocity: object
    update_range: object
