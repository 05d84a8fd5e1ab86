"""The vehicle's per-step sensor arithmetic gives what the plain definitions give, value for value.

`EscTelemetry.measure_currents` (one loop per 1 kHz ESC sample): the model current plus the noise row,
quantised to the resolution (``floor(x / res + 0.5) * res``) when finite and below 1e6 A, at least 0 A, a NaN or
infinite current as it is; equal to that loop on edge values, with and without noise and resolution, and the noise
stream consumed row by row as before.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.sensors import EscParams, EscTelemetry


def _reference(currents: list[float], noise: list[float], res: float) -> tuple[float, ...]:
    out = []
    for c, e in zip(currents, noise, strict=False):
        x = c + e
        if x <= 0.0:
            x = 0.0
        elif res > 0.0 and x < 1e6:
            x = math.floor(x * (1.0 / res) + 0.5) * res
        out.append(x)
    return tuple(out)


EDGE = [0.0, -0.0, 2.66, 0.005, 0.015, -0.3, 1e6, 999_999.99, math.nan, math.inf, -math.inf, 1e-300]


def test_measure_currents_equals_the_loop() -> None:
    for noise_a, res_a in ((0.2, 0.01), (0.0, 0.01), (0.2, 0.0), (0.0, 0.0), (0.05, 0.25)):
        params = EscParams(current_noise_A=noise_a, current_resolution_A=res_a)
        esc = EscTelemetry(params, 4, np.random.default_rng(1), np.random.default_rng(2))
        twin = np.random.default_rng(2)  # the same current-noise stream, drawn as the block does
        block = twin.standard_normal((4096, 4)) * noise_a if noise_a > 0.0 else None
        rng = np.random.default_rng(7)
        for k in range(600):
            currents = [EDGE[(k + j) % len(EDGE)] if k < 100 else float(rng.uniform(-1.0, 30.0)) for j in range(4)]
            noise = block[k].tolist() if block is not None else [0.0] * 4
            got = esc.measure_currents(currents)
            want = _reference(currents, noise, res_a)
            assert len(got) == 4
            for g, w in zip(got, want, strict=True):
                assert (math.isnan(g) and math.isnan(w)) or g == w, (noise_a, res_a, currents, got, want)
                assert type(g) is float
