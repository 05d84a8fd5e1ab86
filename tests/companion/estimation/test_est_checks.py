"""The estimation core's one test ratio and one finiteness check, and that the range update reports the former."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.ekf import make_state
from companion.estimation.mm_uwb import update_range
from companion.estimation.params import EkfParams
from companion.estimation.state import Reason, all_finite, innovation_test_ratio


def test_innovation_test_ratio_is_nis_over_the_gate() -> None:
    assert innovation_test_ratio(0.3, 0.01, 9.0) == pytest.approx(0.09 / 0.01 / 9.0, rel=1e-15)  # = 1: at the gate
    assert innovation_test_ratio(-0.1, 0.04, 4.0) == pytest.approx(0.0625, rel=1e-15)
    for nu, S in ((math.nan, 1.0), (math.inf, 1.0), (0.1, 0.0), (0.1, -1.0), (0.1, math.nan)):
        assert math.isnan(innovation_test_ratio(nu, S, 9.0))


def test_all_finite() -> None:
    assert all_finite((0.0, -1.5, 2e300)) and all_finite(())
    assert all_finite((1e308, 1e308, -1e308))            # the sum overflows, every value is finite
    for bad in ((math.nan,), (1.0, math.inf), (-math.inf, math.inf), (1.0, 2.0, math.nan)):
        assert not all_finite(bad)


def test_range_update_reports_the_shared_test_ratio() -> None:
    p = EkfParams()
    st = make_state(np.array([1.0, 2.0, 1.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.eye(9) * 1e-2)
    anchor = np.array([4.0, 6.0, 1.0])                   # 5 m away
    for r, expect in ((5.05, True), (5.6, False)):      # accepted, then gated
        new, inn = update_range(st, r, anchor, p)
        assert inn.accepted is expect
        assert inn.nu == pytest.approx(r - 5.0, abs=1e-12)
        assert inn.test_ratio == innovation_test_ratio(inn.nu, inn.S, p.uwb_gate_nis)
        assert inn.accepted == (inn.test_ratio <= 1.0)
        assert (inn.reason is Reason.GATE) == (not inn.accepted)
