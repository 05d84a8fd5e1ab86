"""The compiled kernels (`companion/estimation/_kernels.py`) against the dense reference and their own source.

- on random states (9 states, modes A and B, flight and ground), the compiled predict, accelerometer and range
  updates agree with `dense.py` (full matrices, Joseph form) to rounding;
- the anchor-bias augmented covariance (n > 9) follows F = diag(F₉, I), Q_bb = q_b Δt I exactly, and its 9×9 part
  equals the 9-state prediction;
- the compiled kernels and their interpreted source give the same numbers (the fallback without numba);
- without numba the estimator still runs (interpreted), says so in one log line and gives the same step.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.estimation import _kernels, dense
from companion.estimation.anchor_bias import augment
from companion.estimation.attitude import exps
from companion.estimation.ekf import jacobians, make_state, predict
from companion.estimation.mm_accel import update_accel
from companion.estimation.mm_uwb import update_range
from companion.estimation.params import P6_DEFAULT_ANCHORS_M, EkfParams, Mode
from companion.estimation.state import EkfState, ImuSample, RotorInput, rotor_input

ROOT = Path(__file__).resolve().parents[3]
HOVER_RAD_S = math.sqrt(0.56 * 9.81 / (4 * 6.41e-6))


def _random_state(rng: np.random.Generator) -> EkfState:
    A = rng.normal(size=(9, 9)) * 0.05
    P = A @ A.T + np.diag([0.01] * 3 + [0.02] * 3 + [1e-3] * 3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return make_state(rng.normal(size=3) + np.array([0.0, 0.0, 1.5]), rng.normal(size=3) * 0.5, q, P)


def _close(a: np.ndarray, b: np.ndarray, rel: float = 1e-11) -> float:
    """max |a − b| relative to max |b|; asserts it is below `rel`."""
    err = float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) / max(1.0, float(np.max(np.abs(b))))
    assert err < rel
    return err


@pytest.mark.parametrize("mode", [Mode.A, Mode.B])
@pytest.mark.parametrize("on_ground", [False, True])
def test_compiled_predict_and_updates_match_the_dense_reference(mode: Mode, on_ground: bool) -> None:
    params = EkfParams(mode=mode)
    rng = np.random.default_rng(17 + 2 * int(on_ground) + (mode is Mode.B))
    anchors = np.array(P6_DEFAULT_ANCHORS_M)
    for _ in range(25):
        st = _random_state(rng)
        imu = ImuSample(rng.normal(size=3) * 0.8, np.array([0.0, 0.0, 9.81]) + rng.normal(size=3))
        rotors = rotor_input(np.full(4, HOVER_RAD_S) + rng.normal(size=4) * 50.0, params.vehicle.kappa_f_N_s2)
        dt = float(rng.uniform(5e-4, 4e-3))
        fast = predict(st, imu, rotors, dt, params, on_ground=on_ground)
        ref = dense.predict_dense(st, imu, rotors, dt, params, on_ground=on_ground)
        _close(fast.x, ref.x)
        _close(fast.P, ref.P)
        _close(fast.q_ref, ref.q_ref)
        assert np.array_equal(fast.P, fast.P.T)                       # symmetrised exactly
        fast_a, inn = update_accel(fast, imu, rotors, dt, params, on_ground=on_ground)
        ref_a, S = dense.update_accel_dense(fast, imu, rotors, dt, params, on_ground=on_ground)
        assert all(i.accepted for i in inn)
        _close(fast_a.x, ref_a.x, 1e-10)
        _close(fast_a.P, ref_a.P, 1e-10)
        _close(fast_a.q_ref, ref_a.q_ref)
        # the first sequential innovation variance is S₀₀ of the vector update
        assert inn[0].S == pytest.approx(float(S[0, 0]), rel=1e-12)
        a = anchors[int(rng.integers(len(anchors)))]
        r = float(np.linalg.norm(fast_a.x[0:3] - a)) + float(rng.normal()) * 0.05
        fast_r, inn_r = update_range(fast_a, r, a, params)
        ref_r, inn_d = dense.update_range_dense(fast_a, r, a, params)
        assert inn_r.accepted == inn_d.accepted
        assert inn_r.nu == pytest.approx(inn_d.nu, rel=1e-12, abs=1e-15)
        assert inn_r.S == pytest.approx(inn_d.S, rel=1e-12)
        _close(fast_r.x, ref_r.x, 1e-10)
        _close(fast_r.P, ref_r.P, 1e-10)


def test_augmented_prediction_keeps_the_bias_block_and_matches_the_9_state_part() -> None:
    params = EkfParams(anchor_bias=True)
    rng = np.random.default_rng(5)
    st9 = _random_state(rng)
    aug = augment(st9, 5, params, bias_m=rng.normal(size=5) * 0.1)
    C = rng.normal(size=(9, 5)) * 1e-3                                # some position–bias correlation
    aug.P[0:9, 9:] = C
    aug.P[9:, 0:9] = C.T
    imu = ImuSample(np.array([0.3, -0.2, 0.5]), np.array([0.0, 0.0, 9.81]))
    rotors = rotor_input(np.full(4, HOVER_RAD_S), params.vehicle.kappa_f_N_s2)
    dt = 2e-3
    out = predict(aug, imu, rotors, dt, params)
    out9 = predict(EkfState(aug.x[:9].copy(), aug.P[:9, :9].copy(), aug.q_ref), imu, rotors, dt, params)
    _close(out.P[:9, :9], out9.P, 1e-14)
    _close(out.x[:9], out9.x, 1e-15)
    assert np.array_equal(out.x[9:], aug.x[9:])                       # the biases are constant
    # Q_bb = q_b Δt I, P_bb otherwise unchanged; P₉b = F₉ P₉b with F₉ from the dense Jacobian
    np.testing.assert_allclose(out.P[9:, 9:], aug.P[9:, 9:] + np.eye(5) * params.anchor_bias_rw_m2_s * dt,
                               rtol=0, atol=1e-18)
    A, _ = jacobians(aug, imu.gyro_rad_s, rotors, params)
    F = np.eye(9) + A * dt
    if params.mode is Mode.B:                                         # the prediction reset's T folded into F
        T = np.eye(9)
        T[6:9, 6:9] = exps(-0.5 * dt * np.asarray(imu.gyro_rad_s))
        F = T @ F
    _close(out.P[:9, 9:], F @ C, 1e-13)
    assert np.array_equal(out.P, out.P.T)


def test_compiled_kernels_equal_their_interpreted_source() -> None:
    """The fallback without numba runs the same source: same numbers to the last bits (no fast-math)."""
    assert _kernels.ensure_compiled().startswith("numba")
    rng = np.random.default_rng(23)
    params = EkfParams()
    pp = _kernels.packed(params)
    py = _kernels._PY
    st = _random_state(rng)
    for n in (9, 11):
        x = np.concatenate([st.x, rng.normal(size=n - 9) * 0.1])
        P = np.eye(n) * 1e-3
        P[:9, :9] = st.P
        outs = []
        for fn in (_kernels.K.predict, py["predict"]):
            xo, Po, qo = np.empty(n), np.empty((n, n)), np.empty(4)
            status = fn(x, P, st.q_ref, xo, Po, qo, 0.4, -0.3, 0.2, 5.4, 4 * HOVER_RAD_S, 1e-3, False, pp)
            outs.append((status, xo, Po, qo))
        assert outs[0][0] == outs[1][0] == 0
        for a, b in zip(outs[0][1:], outs[1][1:], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-15, atol=1e-18)
        res = []
        for fn in (_kernels.K.range_update, py["range_update"]):
            xo, Po, qo = np.empty(n), np.empty((n, n)), np.empty(4)
            rng_m = float(np.linalg.norm(x[0:3] - np.array([1.0, -2.0, 0.5]))) + 0.05
            status, nu, s = fn(x, P, st.q_ref, xo, Po, qo, rng_m, 1.0, -2.0, 0.5, 0.0, 0.0625,
                               n - 1 if n > 9 else -1, pp)
            res.append((status, nu, s, xo, Po, qo))
        assert res[0][0] == res[1][0] == _kernels.RANGE_OK
        assert res[0][1] == pytest.approx(res[1][1], rel=1e-15)
        for a, b in zip(res[0][3:], res[1][3:], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-15, atol=1e-18)


def test_without_numba_the_filter_runs_interpreted_with_one_log_line() -> None:
    code = (
        "import sys, logging, numpy as np\n"
        "sys.modules['numba'] = None\n"                               # import numba -> ImportError
        "from companion.estimation import _kernels\n"
        "from companion.estimation.ekf import make_state, predict\n"
        "from companion.estimation.params import EkfParams\n"
        "from companion.estimation.state import ImuSample, RotorInput\n"
        "st = make_state(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.eye(9) * 0.01)\n"
        "out = predict(st, ImuSample(np.array([0.1, 0, 0]), np.zeros(3)), RotorInput(5.5, 3000.0), 1e-3,"
        " EkfParams())\n"
        "print(_kernels.BACKEND)\n"
        "print(repr(float(out.P[3, 3])), repr(float(out.q_ref[1])))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT),
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    backend, values = proc.stdout.strip().splitlines()[-2:]
    assert backend.startswith("python (numba is not installed")
    warnings = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(warnings) == 1 and "interpreted" in warnings[0]
    st = make_state(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.eye(9) * 0.01)
    ref = predict(st, ImuSample(np.array([0.1, 0, 0]), np.zeros(3)), RotorInput(5.5, 3000.0), 1e-3, EkfParams())
    p33, q1 = (float(v) for v in values.split())
    assert p33 == pytest.approx(float(ref.P[3, 3]), rel=1e-15)
    assert q1 == pytest.approx(float(ref.q_ref[1]), rel=1e-15)


@pytest.mark.slow
def test_without_a_writable_cache_the_kernels_compile_in_process_with_one_log_line() -> None:
    """No cache directory anywhere (every numba locator refuses): compiled per process (~10 s CPU), not
    interpreted, and one log line names NUMBA_CACHE_DIR."""
    code = (
        "import numba.core.caching as c\n"
        "def refuse(self):\n"
        "    raise OSError('read-only')\n"
        "c._CacheLocator.ensure_cache_path = refuse\n"
        "from companion.estimation import _kernels\n"
        "print(_kernels.ensure_compiled())\n"
        "print(type(_kernels.K.predict).__name__)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT),
                          timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    backend, kind = proc.stdout.strip().splitlines()[-2:]
    assert backend.startswith("numba") and kind == "CPUDispatcher"
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "NUMBA_CACHE_DIR" in lines[0]
