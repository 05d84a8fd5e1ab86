"""The C backend class (`CEkf`) flown through the same offline replay as the Python estimator meets the same
error bounds (T6.6 hover, T6.8 fast rectangle, dropout without divergence) and matches its metrics."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation.evaluate import evaluate, state_errors
from companion.estimation.replay import replay as replay_py
from firmware_port.backend import replay as replay_c

pytestmark = pytest.mark.integration

START_S = 8.0


@pytest.fixture(scope="module")
def replays(parity_logs):
    return {name: (replay_py(log), replay_c(log)) for name, log in parity_logs.items()}


def test_hover_meets_the_thesis_bounds_with_the_c_backend(replays, parity_logs) -> None:
    py, c = replays["hover"]
    log = parity_logs["hover"]
    ev_c, ev_py = evaluate(c, log, t_start_s=START_S), evaluate(py, log, t_start_s=START_S)
    assert ev_c.pos.std[0] <= 0.036 and ev_c.pos.std[1] <= 0.036 and ev_c.pos.std[2] <= 0.053, ev_c.table()
    assert max(abs(v) for v in ev_c.pos.mean) <= 0.050
    assert ev_c.resets == {}
    # the same numbers as the reference, to float32 precision
    assert np.allclose(ev_c.pos.std, ev_py.pos.std, atol=1e-5)
    assert np.allclose(ev_c.pos.mean, ev_py.pos.mean, atol=1e-5)
    assert ev_c.nees_mean == pytest.approx(ev_py.nees_mean, rel=1e-2)


def test_fast_rectangle_meets_the_thesis_bounds_with_the_c_backend(replays, parity_logs) -> None:
    py, c = replays["rect"]
    log = parity_logs["rect"]
    v = np.linalg.norm(log.setpoint_vel_m_s, axis=1)
    assert v.max() == pytest.approx(3.41, abs=0.01)
    ev_c, ev_py = evaluate(c, log, t_start_s=START_S), evaluate(py, log, t_start_s=START_S)
    assert max(ev_c.pos.std) <= 0.123 and max(abs(m) for m in ev_c.pos.mean) <= 0.060, ev_c.table()
    assert np.allclose(ev_c.pos.std, ev_py.pos.std, atol=1e-5)
    assert ev_c.resets == {}


def test_anchor_dropout_is_flagged_and_survived_with_the_c_backend(replays, parity_logs) -> None:
    py, c = replays["dropout"]
    log = parity_logs["dropout"]
    err = state_errors(c, log)
    t, pos_err = err["t_s"], np.linalg.norm(err["pos"], axis=1)
    h = {round(s.t_us * 1e-6): s for s in c.health}
    assert (
        "anchor_dropout" in h[14].flags and "degraded_geometry" in h[14].flags and h[14].active_anchors == 3
    )
    assert "anchor_dropout" not in h[19].flags and h[19].active_anchors == 5
    assert np.all(pos_err[(t > 11) & (t < 17)] < 0.25) and c.final_health.resets == {}
    assert [s.flags for s in c.health] == [s.flags for s in py.health]


def test_health_snapshots_agree_through_the_outlier_bursts(replays) -> None:
    py, c = replays["outliers"]
    assert len(c.health) == len(py.health) >= 17
    for hp, hc in zip(py.health, c.health, strict=True):
        assert hc.flags == hp.flags and hc.rejected == hp.rejected and hc.accepted == hp.accepted
        assert hc.range_nis_mean == pytest.approx(hp.range_nis_mean, rel=1e-3, nan_ok=True)
    # each range's NIS enters the mean clipped at supervisor.NIS_CLIP (10): a burst of 50 % outliers in the
    # 200-range window lifts the mean to about 5 in both, not to ~1e3
    assert 2.0 < np.nanmax([h.range_nis_mean for h in c.health]) < 10.0
