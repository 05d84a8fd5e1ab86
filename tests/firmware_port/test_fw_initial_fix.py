"""The C port's initial fix and ground recovery against the Python reference (docs/estimation.md §5): the same P0
from the reported range noise, the same gate decision on an outlier as the first range after the fix, and the same
re-initialisation decision (the tick, the counted reason, the state after it) for an estimate unhealthy at rest on
the ground — and none in flight, when turned by hand, or without a fresh fix.

Both estimators are fed the identical seeded stream of `est_rest` (a vehicle resting on the floor)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "companion" / "estimation"))

from est_rest import TRUE_POS, RestRun, hover_rotor_speed_rad_s  # noqa: E402

from companion.estimation import Ekf  # noqa: E402
from companion.estimation.params import EstimatorConfig, SupervisorParams, ekf_profile  # noqa: E402
from firmware_port.backend import CEkf  # noqa: E402

SEED21_OFFSET_M = (-0.23, -0.35, 0.15)


def _config(profile: str = "reported", **supervisor: float) -> EstimatorConfig:
    return EstimatorConfig(ekf=ekf_profile(profile), supervisor=SupervisorParams(**supervisor))


@pytest.mark.parametrize("profile", ["reported", "thesis"])
def test_c_p0_and_the_gate_on_the_first_range_after_the_fix_match_python(profile: str) -> None:
    out = {}
    for cls in (Ekf, CEkf):
        est = cls(_config(profile), record_ranges=True)
        run = RestRun(est)
        run.after_fix_offset_m = -0.40
        t_fix = run.until_initialised()
        P0 = est.estimate().P.copy()
        run.step(100)
        first = [r for r in est.range_record if r[0] > t_fix][0]
        out[cls] = (t_fix, P0, first)
    (t_py, P_py, r_py), (t_c, P_c, r_c) = out[Ekf], out[CEkf]
    assert t_py == t_c
    sd_py, sd_c = np.sqrt(np.diag(P_py)), np.sqrt(np.diag(P_c))
    np.testing.assert_allclose(sd_c, sd_py, rtol=1e-4)
    np.testing.assert_allclose(P_c[0:3, 0:3], P_py[0:3, 0:3], rtol=1e-4, atol=1e-9)
    assert r_py[0:2] == r_c[0:2]
    assert (r_c[3], r_c[6]) == (r_py[3], r_py[6]) == ((False, "gate") if profile == "reported" else (True, "none"))
    assert abs(r_c[4] - r_py[4]) < 1e-5 and abs(r_c[5] / r_py[5] - 1.0) < 1e-4


def _recovery(cls: type, cfg: EstimatorConfig, **kw: bool) -> tuple[list[tuple[int, dict[str, int]]], np.ndarray]:
    """Displace the estimate at rest (seed 21's captured state) and record the changes of the reset counts."""
    est = cls(cfg)
    run = RestRun(est)
    if kw.get("flight"):
        run.esc_rad_s = hover_rotor_speed_rad_s()
    run.until_initialised()
    run.step(800)
    if kw.get("turning"):
        run.gyro_mean_rad_s = np.array([0.0, 0.0, 0.3])
    if kw.get("silent"):
        run.silent = {0, 1}
    run.displace(SEED21_OFFSET_M)
    changes: list[tuple[int, dict[str, int]]] = []

    def on_tick(t: int) -> None:            # sampled every 10 ms (the C port's counts come with a health snapshot)
        if t % 10_000:
            return
        r = dict(est.monitor.resets)
        if not changes or changes[-1][1] != r:
            changes.append((t, r))

    run.step(5000, on_tick)
    return changes, est.estimate().pos_W_m


@pytest.mark.parametrize("reinit_s", [2.5, 1.0])
def test_c_reinitialises_an_unhealthy_estimate_at_rest_when_python_does(reinit_s: float) -> None:
    cfg = _config(ground_reinit_s=reinit_s)
    (ch_py, pos_py), (ch_c, pos_c) = (_recovery(cls, cfg) for cls in (Ekf, CEkf))
    assert ch_py == ch_c
    assert [r for _, r in ch_c] == [{}, {"ground_unhealthy": 1}]
    t_reset = ch_c[1][0]
    # displaced at 1.0 s, unhealthy from 1.35 s, re-initialised ground_reinit_s later (sampled every 10 ms)
    assert 1.35e6 + reinit_s * 1e6 <= t_reset <= 1.38e6 + reinit_s * 1e6, t_reset
    assert np.abs(pos_c - pos_py).max() < 1e-3
    assert np.abs(pos_c - TRUE_POS).max() < 0.02


@pytest.mark.parametrize("case", ["flight", "turning", "silent"])
def test_c_keeps_the_estimate_where_python_does(case: str) -> None:
    cfg = _config(ground_reinit_s=1.0) if case == "flight" else _config()
    (ch_py, pos_py), (ch_c, pos_c) = (_recovery(cls, cfg, **{case: True}) for cls in (Ekf, CEkf))
    assert ch_py == ch_c == [(ch_py[0][0], {})]
    assert np.abs(pos_c - pos_py).max() < 2e-3
