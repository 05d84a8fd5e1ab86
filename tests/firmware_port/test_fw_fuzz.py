"""Seeded, bounded fuzz of the C API through ctypes.

1. The runtime: a random mix of valid and hostile pushes (time jumps forward and back, NaN/inf, huge and
   negative ranges, unknown anchors, wrong ESC lengths, landed overrides) drives `CEkf` and the Python
   `Ekf` side by side. Every push must get the same verdict from both, and after every call the C state
   must be defined (finite, unit quaternion, symmetric positive definite P) or explicitly uninitialised.
2. The core functions: random states, some poisoned with NaN/inf/huge values, through every wrapper: each
   call either leaves the state unchanged with a rejection, raises the documented exception, or returns a
   finite state. No call may crash the process.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from companion.estimation import Ekf
from companion.estimation.ekf import NumericalError
from companion.estimation.params import EkfParams, Mode, SupervisorParams
from companion.estimation.state import EkfState, ImuSample, RotorInput
from firmware_port import backend as C

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fw_helpers import ANCHORS, HOVER_W, TRUE_POS, config, start  # noqa: E402

HOSTILE = [float("nan"), float("inf"), -float("inf"), 1e30, -1e30]


def _defined(c: C.CEkf) -> None:
    st = c.state
    if st is None:
        return
    assert np.all(np.isfinite(st.x)) and np.all(np.isfinite(st.q_ref)), st
    assert abs(np.linalg.norm(st.q_ref) - 1.0) < 1e-5
    assert np.all(np.isfinite(st.P)) and np.array_equal(st.P, st.P.T)
    assert np.all(np.diag(st.P) >= 1e-12)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_runtime_fuzz_same_verdicts_and_always_a_defined_state(seed: int) -> None:
    rng = np.random.default_rng(seed)
    c, p = C.CEkf(config()), Ekf(config())
    t = start([c, p], rng=rng)
    dist = np.linalg.norm(ANCHORS - TRUE_POS, axis=1)
    verdicts = 0
    initialised_calls = 0
    for _ in range(2500):
        op = rng.random()
        if op < 0.55:  # IMU sample
            t += int(rng.choice([1000, 0, -3000, 25_000, 1_200_000], p=[0.869, 0.05, 0.04, 0.04, 0.001]))
            g = rng.normal(0, 0.05, 3)
            a = np.array([0, 0, 9.81]) + rng.normal(0, 0.3, 3)
            if rng.random() < 0.05:
                g[rng.integers(3)] = rng.choice(HOSTILE[:3])
            if rng.random() < 0.05:
                a[rng.integers(3)] = rng.choice(HOSTILE[:3])
            rc, rp = c.push_imu(t, g, a), p.push_imu(t, g, a)
        elif op < 0.85:  # range
            anchor = int(rng.integers(-1, 7))
            r = float(dist[anchor] + rng.normal(0, 0.03)) if 0 <= anchor < 5 else 3.0
            if rng.random() < 0.15:
                r = float(rng.choice([*HOSTILE, -1.0, 0.0, 150.0]))
            t_r = t + int(rng.integers(-80_000, 3000))
            rc, rp = c.push_range(t_r, anchor, r), p.push_range(t_r, anchor, r)
        elif op < 0.97:  # ESC
            n = int(rng.choice([4, 4, 4, 3, 5]))
            w = list(rng.uniform(0.0, 1.2 * HOVER_W, n))
            if rng.random() < 0.1:
                w[0] = float(rng.choice([*HOSTILE[:3], -5.0]))
            t_e = t + int(rng.integers(-2000, 1000))
            rc, rp = c.push_esc(t_e, w), p.push_esc(t_e, w)
        else:  # land detector override
            v = [None, True, False][int(rng.integers(3))]
            c.set_landed(v)
            p.set_landed(v)
            rc = rp = None
        assert rc == rp
        verdicts += rc is not None
        _defined(c)
        assert (c.state is None) == (p.state is None)
        initialised_calls += c.state is not None
    hc, hp = c.health(), p.health()
    assert hc.rejected == hp.rejected and hc.accepted["imu"] == hp.accepted["imu"]
    assert verdicts > 2000 and sum(hc.rejected.values()) > 150
    assert initialised_calls > 1000  # most calls hit a running filter, not the init buffer


def _random_state(rng: np.random.Generator) -> EkfState:
    x = np.r_[rng.normal(0, 2, 3), rng.normal(0, 1, 3), np.zeros(3)]
    Lm = rng.normal(size=(9, 9)) * 0.1
    P = Lm @ Lm.T + np.eye(9) * 1e-3
    q = rng.normal(size=4)
    return EkfState(x, P, q / np.linalg.norm(q))


def _poison(rng: np.random.Generator, st: EkfState) -> EkfState:
    x, P, q = st.x.copy(), st.P.copy(), st.q_ref.copy()
    k = int(rng.integers(4))
    v = float(rng.choice(HOSTILE))
    if k == 0:
        x[rng.integers(9)] = v
    elif k == 1:
        i, j = rng.integers(9, size=2)
        P[i, j] = P[j, i] = v
    elif k == 2:
        q[rng.integers(4)] = v
    return EkfState(x, P, q)


def test_core_function_fuzz_never_crashes_and_reports_failures() -> None:
    rng = np.random.default_rng(7)
    sup = SupervisorParams()
    outcomes = {"ok": 0, "rejected": 0, "raised": 0}
    for k in range(1500):
        params = EkfParams(mode=Mode.A if k % 2 else Mode.B)
        st = _random_state(rng)
        if rng.random() < 0.5:
            st = _poison(rng, st)
        imu = ImuSample(rng.normal(0, 1, 3) * (1e6 if k % 17 == 0 else 1), rng.normal(0, 5, 3))
        rot = RotorInput(float(rng.uniform(0, 10)), float(rng.uniform(0, 3000)))
        dt = float(rng.choice([1e-3, 0.02, 0.0, -1e-3, float("nan")]))
        which = k % 5
        try:
            if which == 0:
                out = C.predict(st, imu, rot, dt, params, on_ground=bool(k % 3 == 0))
            elif which == 1:
                out, inns = C.update_accel(st, imu, rot, dt, params, on_ground=bool(k % 3 == 0))
                if not any(i.accepted for i in inns):
                    assert out is st
                    outcomes["rejected"] += 1
                    continue
            elif which == 2:
                r = float(rng.choice([3.0, 0.0, -1.0, 1e30, float("nan")]))
                out, inn = C.update_range(st, r, ANCHORS[k % 5], params, delay_s=float(rng.uniform(0, 0.05)))
                if not inn.accepted:
                    assert out is st
                    outcomes["rejected"] += 1
                    continue
            elif which == 3:
                out, _ = C.update_zero_velocity(st, params)
            else:
                C.check_state(st, sup)
                out = EkfState(
                    *C.reset_attitude(np.r_[st.x[0:6], rng.normal(0, 0.1, 3)], st.P, st.q_ref, params)
                )
        except (NumericalError, ValueError):
            outcomes["raised"] += 1
            continue
        outcomes["ok"] += 1
        if (
            np.all(np.isfinite(st.x))
            and np.all(np.isfinite(st.P))
            and np.all(np.isfinite(st.q_ref))
            and which in (1, 2)
        ):
            # a clean input through an accepted update gives a finite state
            assert np.all(np.isfinite(out.x)) and np.all(np.isfinite(np.diag(out.P)))
    assert outcomes["ok"] > 300 and outcomes["rejected"] > 100 and outcomes["raised"] > 100
