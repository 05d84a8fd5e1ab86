"""`MotorModel.thrust_N` clips with conditional expressions: the same numbers, signs and NaN handling as
``max(f_min, min(1, max(0, u)) f_max)`` on edge values (±0, ±inf, NaN, just beyond 0, 1 and f_min/f_max)."""

from __future__ import annotations

import math

import numpy as np

from companion.failsafe import hummingbird
from companion.failsafe_runtime.actuators import MotorModel


def test_thrust_clip_equals_the_min_max_formulation() -> None:
    m = MotorModel(hummingbird())
    fmin, fmax = m.f_min, m.f_max
    assert 0.0 < fmin < fmax
    edge = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1.0, -1e-300, 1e-300, math.nextafter(1.0, 2.0),
            math.nextafter(1.0, 0.0), fmin / fmax, math.nextafter(fmin / fmax, 1.0), math.nextafter(fmin / fmax, 0.0)]
    rng = np.random.default_rng(4)
    n = 0
    for _ in range(5000):
        u = tuple(float(edge[rng.integers(len(edge))]) if rng.random() < 0.4 else float(rng.uniform(-0.5, 1.5))
                  for _ in range(m.n))
        ref = [0.0 if x != x else max(fmin, min(1.0, max(0.0, x)) * fmax) for x in u]
        got = m.thrust_N(u)
        assert got == ref and [math.copysign(1.0, x) for x in got] == [math.copysign(1.0, x) for x in ref]
        f, w = m.thrust_and_speed_N(u)
        assert f == ref and w == m.speed_rad_s(ref, 0.0)
        n += sum(x == fmin for x in got)
    assert n > 1000  # the lower clip was exercised
    assert m.thrust_N((0.5, math.nan, 2.0, -1.0)) == [0.5 * fmax, 0.0, fmax, fmin]
