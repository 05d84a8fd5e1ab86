"""`Estimate`: covariances computed when first read, with the values and the named-tuple behaviour of the eager build."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from companion.estimation.estimator import Estimate, Phase, make_estimate
from uwbproto.rotation import quat_to_matrix, quat_to_matrix9


def _state(seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=13)
    A = rng.normal(size=(13, 13))
    q = rng.normal(size=4)
    return x, A @ A.T, q / np.linalg.norm(q)


def _eager(t_us: int, x: np.ndarray, P: np.ndarray, q: np.ndarray) -> tuple:
    """The estimate's ten values as the eager build computed them (the formula of the named tuple before)."""
    w, qx, qy, qz = (float(c) for c in q)
    R = np.array(quat_to_matrix9(w, qx, qy, qz)).reshape(3, 3)
    Pm = np.array(P[0:9, 0:9], dtype=float)
    return (t_us, x[0:3].copy(), R @ x[3:6], x[3:6].copy(), q.copy(), Pm, Phase.FLIGHT, Pm[0:3, 0:3].copy(),
            R @ Pm[3:6, 3:6] @ R.T, Pm[6:9, 6:9].copy())


def test_lazy_covariances_equal_the_eager_build_bit_for_bit() -> None:
    x, P, q = _state()
    e = make_estimate(1_234, x[0:3], x[3:6], q, P[0:9, 0:9], Phase.FLIGHT)
    assert e._cov is None                                    # nothing rotated until a covariance is read
    ref = _eager(1_234, x, P, q)
    for f, a, b in zip(Estimate._fields, e, ref, strict=True):
        assert (np.array_equal(a, b) if isinstance(b, np.ndarray) else a == b), f
    assert e.vel_cov_W_m2_s2 is e.vel_cov_W_m2_s2            # computed once, then kept
    P[:] = 0.0                                               # the estimate holds copies of its inputs
    assert np.array_equal(e.P, ref[5]) and np.array_equal(e.pos_cov_W_m2, ref[7])


def test_named_tuple_protocol() -> None:
    x, P, q = _state(5)
    e = make_estimate(7, x[0:3], x[3:6], q, P[0:9, 0:9], Phase.GROUND)
    assert len(e) == 10 and e._fields[7:] == ("pos_cov_W_m2", "vel_cov_W_m2_s2", "att_cov_rad2")
    t_us, pos, *rest = e
    assert t_us == 7 and pos is e.pos_W_m and len(rest) == 8 and e[-1] is e.att_cov_rad2
    assert [a is b for a, b in zip(e[1:6], (e.pos_W_m, e.vel_W_m_s, e.vel_B_m_s, e.q_WB, e.P), strict=True)] == [True] * 5
    assert list(e._asdict()) == list(Estimate._fields)
    back = pickle.loads(pickle.dumps(e))
    assert isinstance(back, Estimate) and back.phase is Phase.GROUND and back.t_us == 7
    assert all(np.array_equal(a, b) for a, b in zip(back[1:6], e[1:6], strict=True))
    assert np.array_equal(back.vel_cov_W_m2_s2, e.vel_cov_W_m2_s2)
    lazy = make_estimate(7, x[0:3], x[3:6], q, P[0:9, 0:9], Phase.GROUND)
    r = lazy._replace(vel_W_m_s=np.zeros(3))                 # as the C port does: covariances stay lazy
    assert r._cov is None and np.array_equal(r.vel_W_m_s, np.zeros(3)) and r.P is lazy.P
    assert np.array_equal(r.vel_cov_W_m2_s2, e.vel_cov_W_m2_s2)
    f = make_estimate(7, x[0:3], x[3:6], q, P[0:9, 0:9], Phase.GROUND)
    g = f._replace(P=np.eye(9))                              # a tuple keeps the other fields: the old covariances
    assert np.array_equal(g.pos_cov_W_m2, P[0:3, 0:3]) and np.array_equal(g.P, np.eye(9))
    with pytest.raises(ValueError, match="unexpected field"):
        e._replace(speed=1.0)
    with pytest.raises(TypeError, match="all three covariances"):
        Estimate(0, pos, pos, pos, q, P, Phase.FLIGHT, np.eye(3))
    eager = Estimate(*ref_values(e))
    assert eager._cov is not None and eager.att_cov_rad2 is e.att_cov_rad2


def ref_values(e: Estimate) -> tuple:
    return tuple(e)


def test_a_read_only_p_gives_read_only_covariances() -> None:
    x, P, q = _state(8)
    Pm = P[0:9, 0:9].copy()
    Pm.flags.writeable = False
    e = Estimate(1, x[0:3], x[3:6], x[3:6], q, Pm, Phase.FLIGHT)
    for c in (e.pos_cov_W_m2, e.vel_cov_W_m2_s2, e.att_cov_rad2):
        with pytest.raises(ValueError):
            c[0, 0] = 1.0
    R = quat_to_matrix(q)
    assert np.array_equal(e.vel_cov_W_m2_s2, R @ Pm[3:6, 3:6] @ R.T)


@pytest.mark.parametrize("conv", [np.asarray, list, tuple, lambda v: np.asarray(v, dtype=np.float32)])
def test_quat_to_matrix_is_the_same_for_every_input_form(conv) -> None:
    q = _state(11)[2]
    v = conv(q)
    w, x, y, z = (float(c) for c in v)                       # the former per-component conversion
    want = np.array(quat_to_matrix9(w, x, y, z)).reshape(3, 3)
    got = quat_to_matrix(v)
    assert got.shape == (3, 3) and got.dtype == np.float64 and np.array_equal(got, want)
    with pytest.raises((ValueError, TypeError)):
        quat_to_matrix(q[:3])
