"""The longer failsafe study (``-m slow``, ≈ 3 min on two cores): the [P4] straight-flight protocol over
five more seeds per speed (the thesis' figures are means of 10 runs), and the P3 propeller loss for the other
single propellers and the other opposing pair. ``bench/bench_failsafe_e2e.py --p4-seeds`` prints the same."""

from __future__ import annotations

import math

import numpy as np
import pytest
from failsafe_jobs import P4_BOUNDS_M_S, SLOW_SEEDS, ke_ratio_at_contact, spin_about_n

from companion.failsafe import failure_table

pytestmark = [pytest.mark.slow, pytest.mark.integration, pytest.mark.timeout(1800)]

S = 1e6


def _speed_after_2s(log, info) -> float:  # noqa: ANN001
    eh = next(e for e in info["failsafe"]["timeline"] if e["to"] == "emergency_hover")["t_us"]
    i = int(np.searchsorted(log.truth_t_us, eh + 2_000_000))
    return math.hypot(*log.truth_vel_m_s[i, :2])


@pytest.mark.parametrize("v0", list(P4_BOUNDS_M_S))
def test_over_more_seeds_the_mean_speed_after_2_s_stays_within_the_thesis_mean(
        failsafe_slow_flights, v0: float) -> None:  # noqa: ANN001
    speeds = [_speed_after_2s(*failsafe_slow_flights[f"p4s_v{int(v0)}_s{s}"]) for s in SLOW_SEEDS]
    assert np.mean(speeds) <= P4_BOUNDS_M_S[v0], speeds
    assert max(speeds) <= 1.5 * P4_BOUNDS_M_S[v0], speeds  # no single run far out
    for s in SLOW_SEEDS:
        _, info = failsafe_slow_flights[f"p4s_v{int(v0)}_s{s}"]
        modes = [e["to"] for e in info["failsafe"]["timeline"]]
        assert modes[:3] == ["emergency_hover", "crash_landing", "idle"]
        assert info["phase"] == "landed"


def test_over_more_seeds_from_8_m_s_the_kinetic_energy_at_contact_stays_below_20_percent(
        failsafe_slow_flights) -> None:  # noqa: ANN001
    for s in SLOW_SEEDS:
        _, info = failsafe_slow_flights[f"p4s_v8_s{s}"]
        # the truth of the last physics step before the first contact (a log sample after it reads zero)
        ratio = ke_ratio_at_contact(info)
        assert 0.0 < ratio <= 0.20, ratio


@pytest.mark.parametrize("rotors", [(1,), (2,), (3,), (1, 3)])
def test_every_flyable_loss_is_detected_and_held(failsafe_slow_flights, rotors: tuple[int, ...]) -> None:  # noqa: ANN001
    log, info = failsafe_slow_flights[f"p3s_{'_'.join(map(str, rotors))}"]
    failed = frozenset(r - 1 for r in rotors)
    fs = info["failsafe"]
    (det,) = fs["detections"]
    assert frozenset(det["propellers"]) == failed and 0 < det["t_us"] - info["fail_us"] <= 12_000
    assert [e["to"] for e in fs["timeline"]] == ["relaxed_hover"]
    t = log.truth_t_us / S
    p = log.truth_pos_m
    p0 = np.array(info["fail_state"])
    hold = (t >= info["fail_us"] / S + 5.0) & (t <= info["fail_us"] / S + 25.0)
    assert np.hypot(p[hold, 0] - p0[0], p[hold, 1] - p0[1]).max() < 0.3
    assert not [c for c in info["contacts"] if c[0] > info["fail_us"]]
    w_bar = failure_table()[failed].solution.spin_rate_rad_s
    w = spin_about_n(log, failed, info["fail_us"] / S + 5.0, info["fail_us"] / S + 25.0)
    assert abs(w - w_bar) <= 0.1 * abs(w_bar)
