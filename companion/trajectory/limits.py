"""Input limits of the quadrocopter model and the gravity constant used by the planner.

The model is the thesis' rigid body with mass-normalised collective thrust ``f`` and body rates ``omega``
as inputs ([P1] (1.1)-(1.5), [P2] (2.1)-(2.10)). World frame ``W`` is ENU with z up, so gravity is
``(0, 0, -GRAVITY_M_S2)`` (docs/conventions.md).

References
----------
.. [P1] Mueller, Hehn, D'Andrea, "A computationally efficient motion primitive for quadrocopter
   trajectory generation", IEEE T-RO 31(6), 2015 (thesis Paper P1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["GRAVITY_M_S2", "GRAVITY_W", "InputLimits"]

#: Magnitude of gravity, m/s^2. The thesis never states it; 9.81 reproduces the [P2] numbers
#: 7.31, 16.80 and 8.81 ([P1] §2.1, docs/conventions.md).
GRAVITY_M_S2: float = 9.81


def _gravity_w() -> NDArray[np.float64]:
    g = np.array([0.0, 0.0, -GRAVITY_M_S2])
    g.flags.writeable = False
    return g


#: Gravity vector in the world frame W (ENU, z up), m/s^2, shape (3,). Read-only.
GRAVITY_W: NDArray[np.float64] = _gravity_w()


@dataclass(frozen=True, slots=True)
class InputLimits:
    """Input limits (1.4)-(1.5) / (2.9)-(2.10).

    Parameters
    ----------
    f_min_m_s2 : float
        Minimum mass-normalised collective thrust, m/s^2, ``>= 0``. The rest-to-rest guarantee (1.51)
        and the [P2] rate box (2.17) need it strictly positive.
    f_max_m_s2 : float
        Maximum mass-normalised collective thrust, m/s^2, ``> f_min_m_s2``.
    w_max_rad_s : float
        Bound on the Euclidean norm of the body rates, rad/s, ``> 0`` (1.5).
    """

    f_min_m_s2: float
    f_max_m_s2: float
    w_max_rad_s: float

    def __post_init__(self) -> None:
        for name in ("f_min_m_s2", "f_max_m_s2", "w_max_rad_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"InputLimits.{name} must be a finite number, got {value!r}")
        if self.f_min_m_s2 < 0.0:
            raise ValueError(f"InputLimits.f_min_m_s2 must be >= 0 m/s^2, got {self.f_min_m_s2}")
        if not self.f_max_m_s2 > self.f_min_m_s2:
            raise ValueError(
                f"InputLimits.f_max_m_s2 ({self.f_max_m_s2} m/s^2) must exceed f_min_m_s2 "
                f"({self.f_min_m_s2} m/s^2)"
            )
        if not self.w_max_rad_s > 0.0:
            raise ValueError(f"InputLimits.w_max_rad_s must be > 0 rad/s, got {self.w_max_rad_s}")

    @classmethod
    def thesis_p1_experiments(cls) -> InputLimits:
        """Limits of the [P1] computation-time experiment and demos: 5, 25 m/s^2, 20 rad/s ([P1] §8, §9)."""
        return cls(5.0, 25.0, 20.0)

    @classmethod
    def thesis_p2_flight(cls) -> InputLimits:
        """Limits of the [P2] flight experiments: 5, 20 m/s^2, 25 rad/s ((2.30)-(2.32))."""
        return cls(5.0, 20.0, 25.0)
