"""Hostile inputs leave the C port in a defined state, reported through its health flags and counters — the
same verdicts as the Python reference, which runs beside it on the same inputs."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.estimation import Ekf
from companion.estimation.params import EkfParams
from companion.estimation.state import EkfState, ImuSample, Reason, RotorInput
from firmware_port import backend as C

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fw_helpers import ANCHORS, HOVER_W, config, start  # noqa: E402

NAN, INF = float("nan"), float("inf")


def defined(est: C.CEkf) -> None:
    """The state is usable or explicitly uninitialised: finite, unit quaternion, symmetric PD covariance."""
    st = est.state
    if st is None:
        assert "not_initialised" in est.health().flags
        return
    assert np.all(np.isfinite(st.x)) and np.all(np.isfinite(st.P)) and np.all(np.isfinite(st.q_ref))
    assert abs(np.linalg.norm(st.q_ref) - 1.0) < 1e-5
    assert np.array_equal(st.P, st.P.T) and np.linalg.eigvalsh(st.P).min() > 0.0


@pytest.fixture()
def pair():
    c, p = C.CEkf(config()), Ekf(config())
    t = start([c, p])
    assert c.state is not None and p.state is not None
    return c, p, t


def both(pair, method: str, *args):
    c, p, _ = pair
    rc, rp = getattr(c, method)(*args), getattr(p, method)(*args)
    assert rc == rp, (method, args, rc, rp)
    return rc


def test_non_finite_imu_samples_are_rejected_and_counted(pair) -> None:
    c, p, t = pair
    x0 = c.state.x.copy()
    for gyro, acc in (([NAN, 0, 0], [0, 0, 9.81]), ([0, 0, 0], [0, INF, 9.81]), ([0, -INF, 0], [0, 0, NAN])):
        assert both(pair, "push_imu", t, gyro, acc) is False
    assert np.array_equal(c.state.x, x0)  # nothing applied
    assert c.health().rejected["imu:non_finite"] == 3 == p.health().rejected["imu:non_finite"]
    defined(c)


def test_zero_and_negative_dt_are_out_of_order(pair) -> None:
    c, p, t = pair
    last = c.t_us
    assert both(pair, "push_imu", last, [0, 0, 0], [0, 0, 9.81]) is False  # dt = 0
    assert both(pair, "push_imu", last - 5000, [0, 0, 0], [0, 0, 9.81]) is False  # dt < 0
    assert c.t_us == last and c.health().rejected["imu:out_of_order"] == 2
    assert both(pair, "push_imu", last + 1000, [0, 0, 0], [0, 0, 9.81]) is True  # and it goes on
    defined(c)


def test_bad_ranges_are_rejected_with_their_reason(pair) -> None:
    c, p, t = pair
    cases = [
        (t, 0, NAN, Reason.NON_FINITE),
        (t, 1, INF, Reason.NON_FINITE),
        (t, 2, 1e6, Reason.OUT_OF_RANGE),
        (t, 3, -0.5, Reason.OUT_OF_RANGE),
        (t, 99, 3.0, Reason.UNKNOWN_ANCHOR),
        (t, -1, 3.0, Reason.UNKNOWN_ANCHOR),
        (c.t_us - 60_000, 0, 4.0, Reason.STALE),
    ]
    for t_r, a, r, reason in cases:
        assert both(pair, "push_range", t_r, a, r) is reason
    assert both(pair, "push_range", t, 0, 4.0) is Reason.NONE
    assert both(pair, "push_range", t - 2000, 0, 4.0) is Reason.OUT_OF_ORDER
    hc, hp = c.health(), p.health()
    assert hc.rejected == hp.rejected
    assert hc.rejected["uwb:non_finite"] == 2 and hc.rejected["uwb:unknown_anchor"] == 2
    defined(c)


def test_bad_esc_samples_are_rejected(pair) -> None:
    c, p, t = pair
    assert both(pair, "push_esc", t, [NAN, 1.0, 1.0, 1.0]) is False
    assert both(pair, "push_esc", t, [-1.0, 1.0, 1.0, 1.0]) is False
    assert both(pair, "push_esc", t, [1.0, 1.0, 1.0]) is False
    assert both(pair, "push_esc", t, ["x", 1.0, 1.0, 1.0]) is False
    assert both(pair, "push_esc", t, [HOVER_W] * 4) is True
    assert both(pair, "push_esc", t - 10, [HOVER_W] * 4) is False
    assert c.health().rejected == p.health().rejected
    assert c.health().rejected == {
        "esc:non_finite": 1,
        "esc:out_of_range": 1,
        "esc:bad_shape": 2,
        "esc:out_of_order": 1,
    }


def test_queue_overflow_drops_the_oldest(pair) -> None:
    c, p, t = pair
    for k in range(70):
        assert both(pair, "push_range", t + 100_000 + k, k % 5, 4.0) is Reason.NONE
    assert c.health().rejected["uwb:queue_overflow"] == 6 == p.health().rejected["uwb:queue_overflow"]


def test_huge_gyro_resets_the_filter_to_a_defined_state(pair) -> None:
    c, p, t = pair
    for k in range(3):
        c.push_imu(t + 1000 * k, [1e20, -3e19, 1e18], [0, 0, 9.81])
        p.push_imu(t + 1000 * k, [1e20, -3e19, 1e18], [0, 0, 9.81])
    hc, hp = c.health(), p.health()
    assert sum(hc.resets.values()) >= 1 and sum(hp.resets.values()) >= 1  # both reset
    assert "recent_reset" in hc.flags
    defined(c)


def test_imu_gap_over_a_second_reinitialises(pair) -> None:
    c, p, t = pair
    assert both(pair, "push_imu", t + 2_000_000, [0, 0, 0], [0, 0, 9.81]) is True
    assert c.state is None and p.state is None
    hc = c.health()
    assert hc.resets == {"imu_gap": 1} == p.health().resets and "not_initialised" in hc.flags
    assert "recent_reset" in hc.flags and c.estimate() is None
    # and it initialises again from fresh data at rest
    start([c, p], t0_us=t + 2_001_000)
    assert c.state is not None and p.state is not None
    defined(c)


def test_anchor_on_top_of_the_vehicle_is_degenerate_and_changes_nothing() -> None:
    st = EkfState(np.r_[1.0, 2.0, 1.5, np.zeros(6)], np.eye(9) * 0.01, np.array([1.0, 0, 0, 0]))
    for anchor in (st.x[0:3], st.x[0:3] + 4e-4):
        state, inn = C.update_range(st, 0.0, anchor, EkfParams())
        assert inn.reason is Reason.DEGENERATE and not inn.accepted and state is st
    state, inn = C.update_range(st, 1e-3, st.x[0:3] + [0.0, 0.0, 2e-3], EkfParams())
    assert inn.accepted  # just above ε = 1 mm


def test_core_api_rejects_zero_negative_and_nan_dt_leaving_the_state_unchanged() -> None:
    st = EkfState(np.r_[1.0, 2.0, 1.5, 0.3, 0, 0, 0, 0, 0], np.eye(9) * 0.01, np.array([1.0, 0, 0, 0]))
    imu, rot = ImuSample(np.zeros(3), np.array([0, 0, 9.81])), RotorInput(5.5, 1850.0)
    for dt in (0.0, -1e-3, NAN, INF):
        with pytest.raises(ValueError, match="dt_s"):
            C.predict(st, imu, rot, dt, EkfParams())
        out, inns = C.update_accel(st, imu, rot, dt, EkfParams())
        assert out is st and all(i.reason is Reason.NUMERIC for i in inns)
    out, inns = C.update_accel(st, ImuSample(np.zeros(3), np.array([NAN, 0, 0])), rot, 1e-3, EkfParams())
    assert out is st and all(i.reason is Reason.NON_FINITE for i in inns)


def test_non_finite_covariance_is_reported_not_propagated() -> None:
    P = np.eye(9) * 0.01
    P[4, 7] = P[7, 4] = NAN
    st = EkfState(np.r_[1.0, 2.0, 1.5, 0.3, 0, 0, 0, 0, 0], P, np.array([1.0, 0, 0, 0]))
    out, inns = C.update_accel(
        st, ImuSample(np.zeros(3), np.array([0.1, 0, 5.0])), RotorInput(5.5, 1850.0), 1e-3, EkfParams()
    )
    assert out is st and all(i.reason is Reason.NUMERIC for i in inns)  # S check + column check
    with pytest.raises(C.NumericalError):
        C.predict(
            EkfState(st.x, np.diag([NAN] + [0.01] * 8), st.q_ref),
            ImuSample(np.zeros(3), np.zeros(3)),
            RotorInput(5.5, 1850.0),
            1e-3,
            EkfParams(),
        )
    assert math.isnan(C.update_range(st, NAN, ANCHORS[0], EkfParams())[1].nu)


def test_innovation_fail_reset_takes_the_same_path_as_the_reference() -> None:
    """2 s of ranges all 3 m too long: every one gated; after 1.5 s the filter is reset in place
    (re-multilaterated from the latest ranges, velocity and attitude kept) — the C state after the reset
    matches the reference's."""
    c, p = C.CEkf(config()), Ekf(config())
    t = start([c, p])
    dist = np.linalg.norm(ANCHORS - np.array([0.2, -0.1, 0.05]), axis=1)
    for k in range(2000):
        for est in (c, p):
            if k % 5 == 0:
                a = (k // 5) % 5
                est.push_range(t - 200, a, float(dist[a] + 3.0))
            est.push_imu(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
        t += 1000
        sc, sp = c.state, p.state
        assert (sc is None) == (sp is None)
        if sc is not None:
            assert np.abs(sc.x - sp.x).max() < 1e-4, k
            assert np.abs(sc.P - sp.P).max() < 1e-4 * max(1.0, np.abs(sp.P).max()), k
    hc, hp = c.health(), p.health()
    assert hc.resets == hp.resets and hc.resets.get("innovation_fail", 0) >= 1
    assert hc.rejected == hp.rejected and hc.flags == hp.flags
    defined(c)
