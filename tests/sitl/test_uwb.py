"""The two-way-ranging tag: the [P6] §5 statistics (repeated-reply TWR) and the field faults."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.constants import SPEED_OF_LIGHT_M_S as C
from sitl.sensors.uwb import DW_TICK_S, P6_DEFAULT_ANCHORS, Anchor, RangeKind, UwbParams, UwbTag

ANCHORS = [Anchor(i, p) for i, p in enumerate(P6_DEFAULT_ANCHORS)]
POS = (0.3, -0.2, 1.5)


def _run(params: UwbParams, seconds: float, seed: int = 1, pos=POS, vel=(0.0, 0.0, 0.0)):
    tag = UwbTag(params, ANCHORS, np.random.default_rng(seed))
    slot = round(1e6 / params.rate_hz)
    out = []
    for k in range(round(seconds * params.rate_hz)):
        m = tag.exchange(k * slot, pos, vel)
        if m is not None:
            out.append(m)
    return tag, out


def test_default_anchor_set_is_three_on_the_floor_in_an_isosceles_triangle_and_two_at_1_7_m():
    floor = [np.array(p) for p in P6_DEFAULT_ANCHORS if p[2] == 0.0]
    raised = [p for p in P6_DEFAULT_ANCHORS if p[2] != 0.0]
    assert len(floor) == 3 and len(raised) == 2 and all(p[2] == 1.7 for p in raised)
    sides = sorted(np.linalg.norm(floor[i] - floor[(i + 1) % 3]) for i in range(3))
    assert sides[1] == pytest.approx(sides[2])  # two equal sides


def test_round_robin_at_200_hz_over_the_anchors_with_validity_and_arrival_times():
    params = UwbParams()
    _, ms = _run(params, 1.0)
    assert len(ms) == 200
    assert [m.anchor for m in ms[:10]] == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4]
    assert all(m.t_us == k * 5000 + 500 for k, m in enumerate(ms))  # exchange start + δ/2
    assert all(m.rx_t_us == k * 5000 + 2100 for k, m in enumerate(ms))  # + 2δ + processing


def test_t6_5_settled_range_noise_and_bias_with_20_ppm_clocks():
    params = UwbParams(clock_ppm_max=20.0)
    assert params.reply_delay_s == 1e-3 and params.timestamp_noise_s * np.sqrt(2) == pytest.approx(0.17e-9)
    for seed in (1, 2, 3):
        tag, ms = _run(params, 40.0, seed=seed)
        tag_ppm, anchor_ppm = tag.clock_offsets_ppm()
        assert max(abs(p - tag_ppm) for p in anchor_ppm) > 5.0  # the clocks really disagree
        settled = [m for m in ms if m.t_us > 10e6]
        for i in range(len(ANCHORS)):
            err = np.array([m.range_m - m.true_range_m for m in settled if m.anchor == i])
            assert 0.022 <= np.std(err) <= 0.029
            assert abs(np.mean(err)) < 0.005


def test_without_delta_q_compensation_the_bias_is_c_eps_delta_over_2():
    params = UwbParams(compensate_delta_q=False, clock_random_walk_ppm_sqrt_s=0.0)
    tag, ms = _run(params, 10.0, seed=5)
    tag_ppm, anchor_ppm = tag.clock_offsets_ppm()
    for i in range(len(ANCHORS)):
        err = np.mean([m.range_m - m.true_range_m for m in ms if m.anchor == i])
        eps = (tag_ppm - anchor_ppm[i]) * 1e-6
        expected = C * eps * params.reply_delay_s / 2  # about 3 m at 20 ppm ([P6] §5)
        assert err == pytest.approx(expected, abs=0.01)
    assert max(abs(np.mean([m.range_m - m.true_range_m for m in ms if m.anchor == i])) for i in range(5)) > 0.5


def test_the_tag_estimates_each_anchors_delay_in_its_own_clock():
    params = UwbParams(clock_random_walk_ppm_sqrt_s=0.0)
    tag, _ = _run(params, 20.0, seed=2)
    tag_ppm, anchor_ppm = tag.clock_offsets_ppm()
    for est, a_ppm in zip(tag.delta_q_estimates_s(), anchor_ppm, strict=True):
        true_dq = 1e-3 * (1 + tag_ppm * 1e-6) / (1 + a_ppm * 1e-6)
        assert est == pytest.approx(true_dq, abs=5 * DW_TICK_S)


def test_timestamp_outliers_are_rejected_by_the_delta_q_gate():
    params = UwbParams(timestamp_outlier_rate=0.05)
    tag, ms = _run(params, 30.0)
    assert sum(tag.delta_q_rejections()) > 0.03 * len(ms)
    settled = np.array([m.range_m - m.true_range_m for m in ms if m.t_us > 10e6])
    assert np.std(settled) < 0.029 and abs(np.mean(settled)) < 0.005


def test_outliers_have_the_three_field_sizes_and_their_rates():
    params = UwbParams(outlier_rate_small=0.05, outlier_rate_medium=0.03, outlier_rate_large=0.02)
    _, ms = _run(params, 100.0)
    n = len(ms)
    by = {k: [m.range_m - m.true_range_m for m in ms if m.kind == k] for k in RangeKind}
    for kind, rate in ((RangeKind.OUTLIER_SMALL, 0.05), (RangeKind.OUTLIER_MEDIUM, 0.03),
                       (RangeKind.OUTLIER_LARGE, 0.02)):
        assert len(by[kind]) / n == pytest.approx(rate, abs=4 * np.sqrt(rate / n))
    assert all(0.2 < abs(e) < 0.8 for e in by[RangeKind.OUTLIER_SMALL])
    assert all(2.9 < e < 5.1 for e in by[RangeKind.OUTLIER_MEDIUM])
    assert all(e > 19.9 for e in by[RangeKind.OUTLIER_LARGE])


def test_dropouts_nlos_and_per_anchor_bias():
    anchors = [Anchor(a.id, a.position_m, bias_m=0.15 if a.id % 2 == 0 else -0.15) for a in ANCHORS]
    tag = UwbTag(UwbParams(), anchors, np.random.default_rng(4))
    tag.faults.dropped = {1}
    tag.faults.nlos_bias_m = {2: 0.5}
    ms = [m for k in range(4000) if (m := tag.exchange(k * 5000, POS, (0, 0, 0))) is not None]
    assert {m.anchor for m in ms} == {0, 2, 3, 4}
    assert tag.dropouts == 800
    late = [m for m in ms if m.t_us > 5e6]
    err = {i: np.mean([m.range_m - m.true_range_m for m in late if m.anchor == i]) for i in (0, 2, 3, 4)}
    assert err[0] == pytest.approx(0.15, abs=0.01) and err[3] == pytest.approx(-0.15, abs=0.01)
    assert 0.6 < err[2] < 0.9  # 0.15 bias + NLOS 0.5 m × (1 … 1.5)
    assert all(m.kind == RangeKind.NLOS for m in ms if m.anchor == 2)


def test_orientation_dependent_bias_follows_the_angle_to_the_antenna_axis():
    tag = UwbTag(UwbParams(orientation_bias_m=0.2, timestamp_noise_s=0.0), [Anchor(0, (5.0, 0.0, 1.5)),
                                                                             Anchor(1, (0.0, 0.0, 6.5))],
                 np.random.default_rng(0))
    level = np.eye(3)
    errs = {0: [], 1: []}
    for k in range(400):
        m = tag.exchange(k * 5000, (0.0, 0.0, 1.5), (0, 0, 0), level)
        if k > 100:
            errs[m.anchor].append(m.range_m - m.true_range_m)
    assert np.mean(errs[0]) == pytest.approx(0.2, abs=0.005)  # horizontal line of sight: full bias
    assert np.mean(errs[1]) == pytest.approx(0.0, abs=0.005)  # along the antenna axis: none


def test_a_moving_tag_measures_the_range_at_the_validity_time():
    params = UwbParams(timestamp_noise_s=0.0)
    _, ms = _run(params, 5.0, vel=(3.0, 0.0, 0.0), pos=(-2.0, 0.0, 1.5))
    # true_range_m refers to the position at t0 + δ/2 of each exchange; the measured range agrees to ~mm
    err = np.array([m.range_m - m.true_range_m for m in ms[200:]])
    assert np.max(np.abs(err)) < 0.005


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="fit in one slot"):
        UwbParams(rate_hz=600.0)
    with pytest.raises(ValueError, match="rate_hz"):
        UwbParams(rate_hz=-1.0)
    with pytest.raises(ValueError, match="at least one anchor"):
        UwbTag(UwbParams(), [], np.random.default_rng(0))
