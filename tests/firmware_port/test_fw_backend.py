"""`CEkf` has the runtime interface of `companion.estimation.Ekf` (the companion selects it with
``--estimator c``), and its outputs have the reference's types and values."""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.estimation import Ekf, Estimate, EstimatorConfig, HealthSummary, Phase
from companion.estimation.params import P6_DEFAULT_ANCHORS_M
from companion.estimation.state import Innovation, Reason
from firmware_port import backend as C

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fw_helpers import HOVER_W, config, start  # noqa: E402

RUNTIME_METHODS = ("push_esc", "push_range", "push_imu", "set_landed", "estimate", "health")


def test_the_runtime_methods_have_the_reference_signatures() -> None:
    for name in RUNTIME_METHODS:
        ref, port = inspect.signature(getattr(Ekf, name)), inspect.signature(getattr(C.CEkf, name))
        assert list(ref.parameters) == list(port.parameters), name
    ref, port = inspect.signature(Ekf.__init__), inspect.signature(C.CEkf.__init__)
    assert list(port.parameters) == list(ref.parameters)
    c = C.CEkf(config(), record_ranges=True)
    for attr in (
        "config",
        "params",
        "anchors",
        "state",
        "t_us",
        "phase",
        "monitor",
        "range_record",
        "last_innovations",
    ):
        assert hasattr(c, attr), attr


def test_outputs_have_the_reference_types_and_values() -> None:
    c, p = C.CEkf(config(), record_ranges=True), Ekf(config(), record_ranges=True)
    assert c.estimate() is None and c.state is None and c.t_us is None and c.phase is Phase.UNINITIALISED
    h0 = c.health()
    assert isinstance(h0, HealthSummary) and h0.flags == ("not_initialised",) and not h0.healthy
    t = start([c, p])
    for est in (c, p):
        est.push_esc(t, [HOVER_W * 1.01] * 4)
        est.push_imu(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.91])
    ec, ep = c.estimate(), p.estimate()
    assert isinstance(ec, Estimate) and ec.phase is Phase.FLIGHT is ep.phase and ec.t_us == ep.t_us
    for a, b in zip(ec[1:6], ep[1:6], strict=True):
        assert a.dtype == np.float64 and a.shape == b.shape and np.allclose(a, b, atol=1e-5)
    hc, hp = c.health(), p.health()
    assert hc.as_dict().keys() == hp.as_dict().keys()
    assert hc.accepted == hp.accepted and hc.rejected == hp.rejected and hc.flags == hp.flags
    assert [a.active for a in hc.anchors] == [a.active for a in hp.anchors] and hc.healthy == hp.healthy
    assert c.monitor.resets == p.monitor.resets == {}
    assert len(c.range_record) == len(p.range_record) >= 20
    assert c.range_record[-1][:2] == p.range_record[-1][:2] and c.range_record[-1][6] == p.range_record[-1][6]
    assert isinstance(c.last_innovations["uwb"], Innovation)
    assert c.push_range(t, 9, 1.0) is Reason.UNKNOWN_ANCHOR


def test_state_is_cached_until_the_next_imu_sample_and_read_only() -> None:
    """`CEkf.state` is built once per filter tick: the same read-only object until the next IMU sample, then a
    new one equal to the C storage's float64 copy; `initialised` (read at 500 Hz by the runtime) says whether
    there is one, as the reference's does, without building it."""
    c, p = C.CEkf(config()), Ekf(config())
    assert c.state is None and c.state is None and not c.initialised and not p.initialised
    t = start([c, p])
    s1 = c.state
    assert s1 is c.state and s1 is not None and c.initialised and p.initialised
    for arr in s1:
        assert not arr.flags.writeable
    xv, Pv, qv = c.state_views()
    np.testing.assert_array_equal(s1.x[:xv.size], xv.astype(np.float64))
    np.testing.assert_array_equal(s1.P[:Pv.shape[0], :Pv.shape[0]], C.symmetric(Pv))
    np.testing.assert_array_equal(s1.q_ref, qv.astype(np.float64))
    c.push_imu(t, [0.01, -0.02, 0.0], [0.1, 0.0, 9.91])
    s2 = c.state
    assert s2 is not s1 and s2 is c.state
    assert not np.array_equal(s2.x, s1.x) and not np.array_equal(s2.P, s1.P)
    np.testing.assert_array_equal(s2.q_ref, qv.astype(np.float64))


def test_set_landed_overrides_the_phase() -> None:
    c = C.CEkf(config())
    t = start([c])
    c.push_esc(t, [HOVER_W * 1.05] * 4)
    c.set_landed(True)
    c.push_imu(t, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
    assert c.phase is Phase.GROUND
    c.set_landed(None)
    c.push_imu(t + 1000, [0.0, 0.0, 0.0], [0.0, 0.0, 9.81])
    assert c.phase is Phase.FLIGHT


def test_unsupported_options_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match="EKF only"):
        C.CEkf(config(), filter="ukfa")
    many = [list(a) for a in P6_DEFAULT_ANCHORS_M] * 2
    with pytest.raises(ValueError, match="at most 8"):
        C.CEkf(EstimatorConfig(anchors_W_m=many))


def test_the_struct_layouts_match_the_ctypes_mirrors() -> None:
    import ctypes

    lay = C.layout()
    checked = 0
    for key, value in lay.items():
        if "." in key:
            struct, fieldname = key.split(".")
            if struct in C.CTYPES_BY_C_NAME:
                assert getattr(C.CTYPES_BY_C_NAME[struct], fieldname).offset == value, key
                checked += 1
        elif key in C.CTYPES_BY_C_NAME:
            assert ctypes.sizeof(C.CTYPES_BY_C_NAME[key]) == value, key
            checked += 1
    assert checked >= 50 and lay["ekf_t"] > 9000
