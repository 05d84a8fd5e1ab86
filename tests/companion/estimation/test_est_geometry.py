"""Any anchor geometry: the initial fix over coplanar anchors (the vehicle on the stated prior side, above the
plane), the per-axis dilution of precision, and a SITL hover over four anchors at z = 0 (sitl/scenarios/
coplanar_anchors.toml) that initialises at once and keeps a consistent covariance with the vertical σ the largest."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.evaluate import ensemble_consistency, ensemble_nees_band
from companion.estimation.init import anchor_plane, dilution_of_precision, multilaterate
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EstimatorConfig, ekf_profile
from companion.estimation.replay import config_for_log, replay

FLOOR4 = np.array([(-4.0, -3.0, 0.0), (4.0, -3.0, 0.0), (4.0, 4.0, 0.0), (-4.0, 4.0, 0.0)])


@pytest.mark.parametrize("z_m", [0.0, 0.05, 0.5, 1.5, 3.0])
def test_coplanar_fix_is_on_the_prior_side_and_close(z_m: float) -> None:
    rng = np.random.default_rng(int(z_m * 100) + 3)
    x = np.array([0.4, -0.7, z_m])
    r = np.linalg.norm(FLOOR4 - x, axis=1) + rng.normal(size=4) * 0.025
    ml = multilaterate(FLOOR4, r, sigma_m=0.25, z_min_m=-0.5)
    assert ml.ok and ml.pos_W_m[2] >= 0.0                              # above the anchors' plane (the prior)
    sd = np.sqrt(np.diag(ml.cov_m2))
    assert np.all(np.abs(ml.pos_W_m[0:2] - x[0:2]) < 0.1)
    assert abs(ml.pos_W_m[2] - z_m) < max(3.0 * sd[2], 0.1)            # vertical within its (large) 3σ
    assert sd[2] > sd[0] and sd[2] > sd[1]                              # the weak axis has the large σ
    # a nearly coplanar set (2 cm out of plane) takes the same path
    tilted = FLOOR4 + np.array([[0, 0, 0.02], [0, 0, -0.02], [0, 0, 0.02], [0, 0, -0.02]])
    r2 = np.linalg.norm(tilted - x, axis=1)
    ml2 = multilaterate(tilted, r2, sigma_m=0.25, z_min_m=-0.5)
    assert ml2.ok and ml2.pos_W_m[2] >= -0.05 and np.all(np.abs(ml2.pos_W_m[0:2] - x[0:2]) < 0.05)


def test_coplanar_prior_side_below_mirrors_the_fix() -> None:
    x = np.array([0.4, -0.7, 1.5])
    r = np.linalg.norm(FLOOR4 - x, axis=1)
    up = multilaterate(FLOOR4, r, sigma_m=0.025)
    down = multilaterate(FLOOR4, r, sigma_m=0.025, coplanar_side=-1.0)
    assert up.pos_W_m == pytest.approx(x, abs=1e-3) and down.pos_W_m == pytest.approx(x * (1, 1, -1), abs=1e-3)


def test_dilution_of_precision_per_axis() -> None:
    c, n, off = anchor_plane(FLOOR4)
    assert off == pytest.approx(0.0, abs=1e-12) and n == pytest.approx((0, 0, 1)) and c == pytest.approx((0, 0.5, 0))
    dx, dy, dz = dilution_of_precision(FLOOR4, (0.0, 0.5, 0.0))       # in the plane: vertical unobservable
    # closed form at the centre: 4 rows with u_x² = 16/28.25 and u_y² = 12.25/28.25 (anchors at (±4, ±3.5) from it)
    assert math.isinf(dz) and dx == pytest.approx(math.sqrt(28.25 / 64.0)) and dy == pytest.approx(math.sqrt(28.25 / 49.0))
    dop_hi = dilution_of_precision(FLOOR4, (0.0, 0.5, 1.5))
    dop_p6 = dilution_of_precision(P6_DEFAULT_ANCHORS_M, (0.0, 0.0, 1.5))
    assert dop_hi[2] > 1.5 * max(dop_hi[0:2])                          # weak vertical over floor anchors
    assert dop_hi[2] > dop_p6[2] * 0.9 and all(0.5 < v < 1.0 for v in dop_p6[0:2])
    with pytest.raises(ValueError):
        dilution_of_precision(FLOOR4, (0.0, math.nan, 1.0))


def test_hover_over_four_coplanar_anchors() -> None:
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    sc = load_scenario("coplanar_anchors", {"duration_s": 30.0})
    assert np.ptp(np.array([a.position_m for a in sc.anchors])[:, 2]) == 0.0 and len(sc.anchors) == 4
    log = fly(sc)
    res = replay(log, config_for_log(log, EstimatorConfig(ekf=ekf_profile("reported"))))
    assert res.t_us.size and res.t_us[0] <= 2_000_000                     # initialised within 2 s
    assert res.final_health is not None and res.final_health.resets == {}  # held: no reset
    c = ensemble_consistency([(res, log)], t_start_s=12.0)
    lo, hi = ensemble_nees_band(10, 3)
    assert lo <= c.anees <= hi and c.in_band > 0.8, c.row("coplanar")
    assert all(0.7 <= q <= 1.3 for q in c.sigma_ratio), c.row("coplanar")
    assert c.sigma_m[2] > 1.3 * max(c.sigma_m[0:2])                       # vertical σ reported larger
    assert max(c.rms_m) <= 0.025
