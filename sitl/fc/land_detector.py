"""PX4-like multicopter land detector (pure core), with PX4's LNDMC_* parameters.

PX4's ``MulticopterLandDetector`` chains *ground contact* → *maybe landed* → *landed*, each with a hysteresis.
Here: the vehicle is *landed* when, for ``LNDMC_TRIG_TIME``, the commanded collective thrust is low (below a third
of the way from MPC_THR_MIN to the hover thrust), the vertical speed is below ``LNDMC_Z_VEL_MAX``, the horizontal
speed below ``LNDMC_XY_VEL_MAX`` and the body rate below ``LNDMC_ROT_MAX``. It is *in the air* as soon as it rises
(0.1 m above where it was armed, or climbing faster than ``LNDMC_Z_VEL_MAX``) with thrust above the hover thrust's
half. A disarmed vehicle is landed. Speeds and rates are low-pass filtered (0.25 s) first, as PX4's detector sees
its estimator's filtered outputs and its filtered gyro.
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["LandDetector"]


class LandDetector:
    def __init__(self, params: Callable[[str], float], hover_thrust: float) -> None:
        self.param = params
        self.hover_thrust = hover_thrust
        self.landed = True
        self._landed_candidate_since_us: int | None = None
        self._ground_z: float | None = None
        self._lp: list[float] | None = None  # vz, vxy, rate
        self._last_us: int | None = None

    def reset_ground(self, z_m: float) -> None:
        """Remember the height the vehicle stands on (at arming)."""
        self._ground_z = z_m
        self.landed = True
        self._landed_candidate_since_us = None

    def update(self, now_us: int, armed: bool, z_m: float, velocity_m_s: tuple[float, float, float],
               body_rate_rad_s: tuple[float, float, float], thrust: float) -> bool:
        """Returns the landed flag."""
        P = self.param
        if not armed:
            self.landed = True
            self._landed_candidate_since_us = None
            return True
        raw = [velocity_m_s[2], math.hypot(velocity_m_s[0], velocity_m_s[1]),
               math.sqrt(sum(w * w for w in body_rate_rad_s))]
        if self._lp is None or self._last_us is None:
            self._lp = raw
        else:
            k = min(1.0, max(0.0, (now_us - self._last_us) * 1e-6) / 0.25)
            self._lp = [a + k * (b - a) for a, b in zip(self._lp, raw, strict=True)]
        self._last_us = now_us
        vz, vxy, rate = self._lp
        if self.landed:
            ground = self._ground_z if self._ground_z is not None else z_m
            rising = (z_m - ground > 0.1) or vz > P("LNDMC_Z_VEL_MAX")
            if rising and thrust > 0.5 * self.hover_thrust:
                self.landed = False
                self._landed_candidate_since_us = None
            return self.landed
        thr_min = P("MPC_THR_MIN")
        low_thrust = thrust <= thr_min + (self.hover_thrust - thr_min) * 0.3
        still = (abs(vz) < P("LNDMC_Z_VEL_MAX") and vxy < P("LNDMC_XY_VEL_MAX")
                 and rate < math.radians(P("LNDMC_ROT_MAX")))
        if low_thrust and still:
            if self._landed_candidate_since_us is None:
                self._landed_candidate_since_us = now_us
            elif now_us - self._landed_candidate_since_us >= P("LNDMC_TRIG_TIME") * 1e6:
                self.landed = True
                self._ground_z = z_m
                self._landed_candidate_since_us = None
        else:
            self._landed_candidate_since_us = None
        return self.landed
