"""The C core functions against the Python reference, one step at a time, on seeded random states
(filterpy's procedure-form test, style guide §8 item 16).

The Python side gets the float32-rounded inputs, so the differences measure the float32 arithmetic only:
tolerances are relative 1e-5 on states (a few float32 ulps after a step) and 1e-5 of √(P_ii P_jj) on P.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation import ekf as py_ekf
from companion.estimation import init as py_init
from companion.estimation import mm_accel as py_accel
from companion.estimation import mm_uwb as py_uwb
from companion.estimation import supervisor as py_sup
from companion.estimation.params import (
    P6_DEFAULT_ANCHORS_M,
    EkfParams,
    GateMode,
    InitParams,
    Mode,
    QDiscretisation,
    SupervisorParams,
)
from companion.estimation.state import EkfState, ImuSample, Reason, RotorInput, rotor_input
from firmware_port import backend as C
from firmware_port.parity import quat_angle

ANCHORS = np.array(P6_DEFAULT_ANCHORS_M)
HOVER_W = 462.9


def f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def random_state(rng: np.random.Generator, *, tilt: float = 0.2, delta: bool = False) -> EkfState:
    """A hover-like state: position in the room, ρ ~ 1 m/s, small tilt, any yaw, a random SPD P."""
    x = np.zeros(9)
    x[0:3] = rng.uniform([-3, -2, 0.3], [3, 2, 2.5])
    x[3:6] = rng.normal(0, 1.0, 3)
    if delta:
        x[6:9] = rng.normal(0, 0.02, 3)
    yaw = rng.uniform(-math.pi, math.pi)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(0, tilt)
    q_t = np.r_[math.cos(ang / 2), math.sin(ang / 2) * axis]
    q_y = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    w1, v1, w2, v2 = q_y[0], q_y[1:], q_t[0], q_t[1:]
    q = np.r_[w1 * w2 - v1 @ v2, w1 * v2 + w2 * v1 + np.cross(v1, v2)]
    q = q if q[0] >= 0 else -q
    sd = np.r_[rng.uniform(0.01, 0.1, 3), rng.uniform(0.02, 0.3, 3), rng.uniform(0.005, 0.2, 3)]
    Lm = rng.normal(size=(9, 9)) * 0.3 + np.eye(9)
    Cm = Lm @ Lm.T
    d = np.sqrt(np.diag(Cm))
    P = (Cm / np.outer(d, d)) * np.outer(sd, sd)
    return EkfState(f32(x), f32(0.5 * (P + P.T)), f32(q / np.linalg.norm(q)))


def rotors(rng) -> RotorInput:
    w = HOVER_W * rng.uniform(0.8, 1.2, 4)
    r = rotor_input(f32(w), 6.41e-6)
    return RotorInput(float(np.float32(r.thrust_N)), float(np.float32(r.speed_sum_rad_s)))


def assert_state_close(c: EkfState, p: EkfState, rtol: float = 1e-5, prior: EkfState | None = None) -> None:
    """x to rtol (relative, floor 1e-2), q to 1e-6 rad, P to 2·rtol of √(P_ii P_jj) of the prior (the scale
    at which float32 cancels in a strong update) or of p."""
    scale = np.maximum(np.abs(p.x), 1e-2) if prior is None else np.maximum(np.abs(prior.x), 1e-2)
    assert np.all(np.abs(c.x - p.x) <= rtol * scale + 1e-7), np.abs(c.x - p.x) / scale
    assert quat_angle(c.q_ref[None], p.q_ref[None])[0] < 1e-6 and abs(np.linalg.norm(c.q_ref) - 1) < 1e-6
    d = np.sqrt(np.diag((p if prior is None else prior).P))
    rel = np.abs(c.P - p.P) / np.outer(d, d)
    assert rel.max() <= 2 * rtol, rel.max()
    assert np.array_equal(c.P, c.P.T)


PARAM_SETS = [
    EkfParams(mode=Mode.A),
    EkfParams(mode=Mode.B),
    EkfParams(mode=Mode.B, measurement_reset_cov=False),
    EkfParams(mode=Mode.B, q_discretisation=QDiscretisation.PSD, gyro_noise_in_rho=False),
    EkfParams(mode=Mode.A, uwb_gate_mode=GateMode.SIGMA),
]


@pytest.mark.parametrize(
    "params", PARAM_SETS, ids=lambda p: f"{p.mode}-{p.q_discretisation}-{p.measurement_reset_cov}"
)
@pytest.mark.parametrize("on_ground", [False, True])
def test_predict_matches_the_reference(params: EkfParams, on_ground: bool) -> None:
    rng = np.random.default_rng(11)
    for k in range(60):
        st = random_state(rng)
        gyro = f32(rng.normal(0, 0.5 if k % 3 else 8.0, 3))  # every third: fast rotation (trig path)
        dt = (1e-3, 0.02, 4e-4)[k % 3]
        ro = rotors(rng)
        imu = ImuSample(gyro, f32(rng.normal(0, 3, 3)))
        p = py_ekf.predict(st, imu, ro, dt, params, on_ground=on_ground)
        c = C.predict(st, imu, ro, dt, params, on_ground=on_ground)
        assert_state_close(c, p)


@pytest.mark.parametrize("params", PARAM_SETS[:3], ids=["A", "B", "B-noreset"])
@pytest.mark.parametrize("on_ground", [False, True])
@pytest.mark.parametrize("gated", [False, True])
def test_update_accel_matches_the_reference(params: EkfParams, on_ground: bool, gated: bool) -> None:
    rng = np.random.default_rng(12)
    params = params.replace(accel_gating=gated, accel_gate_nis=0.5 if gated else 25.0)
    for _ in range(60):
        st = random_state(rng)
        ro = rotors(rng)
        acc = f32(rng.normal(0, 3, 3) + (np.array([0, 0, 9.81]) if on_ground else [0, 0, ro.thrust_N / 0.56]))
        imu = ImuSample(f32(np.zeros(3)), acc)
        (p, ip), (c, ic) = (
            py_accel.update_accel(st, imu, ro, 1e-3, params, on_ground=on_ground),
            C.update_accel(st, imu, ro, 1e-3, params, on_ground=on_ground),
        )
        assert [i.accepted for i in ic] == [i.accepted for i in ip]
        assert [i.reason for i in ic] == [i.reason for i in ip]
        for a, b in zip(ic, ip, strict=True):
            assert a.nu == pytest.approx(b.nu, rel=1e-4, abs=1e-5) and a.S == pytest.approx(b.S, rel=1e-4)
        assert_state_close(c, p)


def test_update_zero_velocity_matches_the_reference() -> None:
    rng = np.random.default_rng(13)
    for params in PARAM_SETS[:2]:
        for _ in range(40):
            st = random_state(rng, tilt=0.05)
            (p, ip), (c, ic) = py_accel.update_zero_velocity(st, params), C.update_zero_velocity(st, params)
            assert_state_close(c, p, prior=st)  # r = 1e-4 against P_vv up to 0.1: strong update
            assert [i.nu for i in ic] == pytest.approx([i.nu for i in ip], rel=1e-4, abs=1e-6)


def test_touchdown_matches_the_reference() -> None:
    rng = np.random.default_rng(17)
    for params in PARAM_SETS[:2]:
        for _ in range(20):
            st = random_state(rng, tilt=0.05)
            p, c = py_accel.touchdown(st, params), C.touchdown(st, params)
            assert_state_close(c, p)
            assert np.all(c.x[3:6] == 0.0) and np.all(c.P[3:6, 0:3] == 0.0) and np.all(c.P[6:9, 3:6] == 0.0)


@pytest.mark.parametrize("params", PARAM_SETS, ids=lambda p: f"{p.mode}-{p.uwb_gate_mode}")
def test_update_range_matches_the_reference_including_the_gate(params: EkfParams) -> None:
    rng = np.random.default_rng(14)
    n_rejected = 0
    for k in range(300):
        st = random_state(rng)
        a = ANCHORS[k % 5]
        true = float(np.linalg.norm(st.x[0:3] - a))
        rng_m = float(np.float32(true + rng.normal(0, 0.2) + (rng.uniform(1, 5) if k % 7 == 0 else 0.0)))
        delay = (0.0, 5e-4, 0.03)[k % 3]
        (p, ip), (c, ic) = (
            py_uwb.update_range(st, rng_m, a, params, delay_s=delay),
            C.update_range(st, rng_m, a, params, delay_s=delay),
        )
        ratio_near_gate = abs(ip.test_ratio - 1.0) < 1e-4 if math.isfinite(ip.test_ratio) else False
        if not ratio_near_gate:
            assert ic.accepted == ip.accepted and ic.reason == ip.reason
        n_rejected += not ip.accepted
        assert ic.nu == pytest.approx(ip.nu, rel=1e-5, abs=1e-6)
        assert ic.test_ratio == pytest.approx(ip.test_ratio, rel=1e-4, abs=1e-5)
        if ic.accepted == ip.accepted:
            assert_state_close(c, p)
    assert n_rejected >= 30  # the outliers (k % 7 == 0) exercise the gate


def test_scalar_and_sequential_updates_match_the_reference() -> None:
    rng = np.random.default_rng(15)
    for k in range(100):
        st = random_state(rng)
        idx = tuple(sorted(rng.choice(9, size=1 + k % 3, replace=False).tolist()))
        h = tuple(f32(rng.normal(size=len(idx))).tolist())
        xp, Pp, sp = py_ekf.scalar_update(st.x, st.P, idx, h, 0.3, 0.01)
        xc, Pc, sc = C.scalar_update(st.x, st.P, idx, h, 0.3, 0.01)
        assert sc == pytest.approx(sp, rel=1e-5)
        assert_state_close(EkfState(xc, Pc, st.q_ref), EkfState(xp, Pp, st.q_ref))
        H = tuple(f32(rng.normal(size=9)).tolist())
        nu, r = (0.1, -0.2, 0.05), (0.02, 0.03, 0.04)
        c0 = (3, 6)[k % 2]
        xp, Pp, sp3, np3 = py_ekf.sequential_update3(st.x, st.P, c0, H, nu, r)
        xc, Pc, sc3, nc3 = C.sequential_update3(st.x, st.P, c0, H, nu, r)
        assert sc3 == pytest.approx(sp3, rel=1e-4) and nc3 == pytest.approx(np3, rel=1e-4, abs=1e-6)
        assert_state_close(EkfState(xc, Pc, st.q_ref), EkfState(xp, Pp, st.q_ref), rtol=3e-5)


def test_reset_attitude_and_finalize_match_the_reference() -> None:
    rng = np.random.default_rng(16)
    for params in PARAM_SETS[:3]:
        for _ in range(40):
            st = random_state(rng, delta=True)
            xp, Pp, qp = py_ekf.reset_attitude(st.x.copy(), st.P, st.q_ref, params)
            xc, Pc, qc = C.reset_attitude(st.x, st.P, st.q_ref, params)
            assert_state_close(EkfState(xc, Pc, qc), EkfState(xp, Pp, qp))
            assert np.all(xc[6:9] == 0.0)
            assert np.trace(Pc) == pytest.approx(np.trace(st.P), rel=1e-5)  # T orthogonal ([P5] §4.3)
    P = np.diag([1e-15, 1e-3, 200.0, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    p = EkfParams()
    assert np.diag(C.finalize(P, p, ceiling=True)).tolist() == pytest.approx(
        np.diag(py_ekf.finalize(P, p, ceiling=True)).tolist(), rel=1e-6
    )
    assert C.finalize(P, p)[2, 2] == pytest.approx(200.0)  # ceiling only after predicts
    with pytest.raises(py_ekf.NumericalError):
        C.finalize(np.diag([np.nan] + [1.0] * 8), p)


def test_check_state_finds_the_same_faults() -> None:
    rng = np.random.default_rng(17)
    sup = SupervisorParams()
    for k in range(60):
        st = random_state(rng)
        x, P, q = st.x.copy(), st.P.copy(), st.q_ref.copy()
        if k % 5 == 1:
            x[k % 3] = 150.0
        elif k % 5 == 2:
            x[3 + k % 3] = -25.0
        elif k % 5 == 3:
            P[7, 7] = 4.0
        elif k % 5 == 4:
            q[0] = np.nan
        s = EkfState(x, P, q)
        assert C.check_state(s, sup) == py_sup.check_state(s, sup)


def test_multilateration_matches_the_reference() -> None:
    rng = np.random.default_rng(18)
    for k in range(60):
        pos = rng.uniform([-3, -2, 0.0], [3, 2, 2.5])
        ranges = np.linalg.norm(ANCHORS - pos, axis=1) + rng.normal(0, 0.02, 5)
        x0 = None if k % 2 else pos + rng.normal(0, 0.3, 3)
        zmin = -0.5 if k % 3 == 0 else None
        p = py_init.multilaterate(ANCHORS, ranges, sigma_m=0.25, x0_W_m=x0, z_min_m=zmin)
        c = C.multilaterate(ANCHORS, ranges, sigma_m=0.25, x0_W_m=x0, z_min_m=zmin)
        assert c.ok == p.ok
        assert np.allclose(c.pos_W_m, p.pos_W_m, atol=2e-5)
        assert c.residual_rms_m == pytest.approx(p.residual_rms_m, abs=2e-5)
        assert np.allclose(c.cov_m2, p.cov_m2, rtol=1e-3, atol=1e-7)


def test_multilateration_mirror_ambiguity_with_coplanar_anchors() -> None:
    # four floor anchors (z = 0): the mirror ambiguity is resolved by the stated prior (above the plane)
    anchors = np.array([[-4, -3, 0], [4, -3, 0], [4, 3, 0], [-4, 3, 0.0]])
    pos = np.array([0.5, -0.4, 1.6])
    ranges = np.linalg.norm(anchors - pos, axis=1)
    # from the default start both take the in-plane point + the offset above the plane, and agree
    p = py_init.multilaterate(anchors, ranges, z_min_m=-0.5)
    c = C.multilaterate(anchors, ranges, z_min_m=-0.5)
    assert c.ok and p.ok and c.pos_W_m[2] == pytest.approx(1.6, abs=1e-4)
    assert np.allclose(c.pos_W_m, pos, atol=1e-4) and np.allclose(c.pos_W_m, p.pos_W_m, atol=1e-4)
    assert c.residual_rms_m == pytest.approx(p.residual_rms_m, abs=2e-5)
    assert np.allclose(c.cov_m2, p.cov_m2, rtol=1e-3, atol=1e-7)
    # the vertical is the weakly observed axis over floor anchors: its σ is the largest
    assert c.cov_m2[2, 2] > max(c.cov_m2[0, 0], c.cov_m2[1, 1])
    # the prior side −1 (below the plane) gives the mirror image, in both
    p = py_init.multilaterate(anchors, ranges, coplanar_side=-1.0)
    c = C.multilaterate(anchors, ranges, coplanar_side=-1.0)
    assert c.ok and p.ok and c.pos_W_m[2] == pytest.approx(-1.6, abs=1e-4)
    assert np.allclose(c.pos_W_m, p.pos_W_m, atol=1e-4)
    # an explicit start below the plane is honoured by both (the prior row sits at the start's offset; the
    # z_min mirror test is not applied over coplanar anchors)
    p = py_init.multilaterate(anchors, ranges, x0_W_m=[0.5, -0.4, -1.6], z_min_m=-0.5)
    c = C.multilaterate(anchors, ranges, x0_W_m=[0.5, -0.4, -1.6], z_min_m=-0.5)
    assert c.ok and p.ok and c.pos_W_m[2] == pytest.approx(-1.6, abs=1e-4)
    assert np.allclose(c.pos_W_m, p.pos_W_m, atol=1e-4)
    assert np.allclose(c.cov_m2, p.cov_m2, rtol=1e-3, atol=1e-7)


def test_multilateration_coplanar_and_nearly_coplanar_anchors_match_the_reference() -> None:
    # noisy ranges over anchors within a few cm of a (tilted) plane: the coplanar path in both
    rng = np.random.default_rng(23)
    base = np.array([[-4, -3, 0], [4, -3, 0], [4, 3, 0], [-4, 3, 0], [0, 3.5, 0], [-1, -3.5, 0.0]])
    for k in range(40):
        anchors = base[: 4 + k % 3].copy()
        anchors[:, 2] += rng.normal(0, 0.02, anchors.shape[0]) + 0.05 * anchors[:, 0] * (k % 2)
        pos = rng.uniform([-3, -2, 0.4], [3, 2, 2.5])
        ranges = np.linalg.norm(anchors - pos, axis=1) + rng.normal(0, 0.02, anchors.shape[0])
        _, _, off = py_init.anchor_plane(anchors)
        assert off < py_init.COPLANAR_TOL_M
        p = py_init.multilaterate(anchors, ranges, sigma_m=0.25, z_min_m=-0.5)
        c = C.multilaterate(anchors, ranges, sigma_m=0.25, z_min_m=-0.5)
        assert c.ok == p.ok and p.ok
        assert np.allclose(c.pos_W_m, p.pos_W_m, atol=2e-4)
        assert c.residual_rms_m == pytest.approx(p.residual_rms_m, abs=2e-5)
        assert np.allclose(c.cov_m2, p.cov_m2, rtol=2e-3, atol=1e-6)
        assert np.linalg.norm(c.pos_W_m - pos) < 0.5


def test_coplanar_initial_fix_matches_the_python() -> None:
    # was a strict xfail while the C port lacked the coplanar path (flash budget); now ported 1:1
    anchors = np.array([[-4, -3, 0], [4, -3, 0], [4, 3, 0], [-4, 3, 0.0]])
    ranges = np.linalg.norm(anchors - np.array([0.5, -0.4, 1.6]), axis=1)
    p = py_init.multilaterate(anchors, ranges, z_min_m=-0.5)
    c = C.multilaterate(anchors, ranges, z_min_m=-0.5)
    assert c.ok == p.ok and np.allclose(c.pos_W_m, p.pos_W_m, atol=1e-4)


def test_attitude_from_accel_and_initial_state_match_the_reference() -> None:
    rng = np.random.default_rng(19)
    for k in range(200):
        f = rng.normal(size=3) * (0.3 if k % 4 else 3.0) + [0, 0, 9.81 * (1 if k % 10 else -1)]
        yaw = rng.uniform(-4, 4)
        qp, qc = py_init.attitude_from_accel(f32(f), yaw), C.attitude_from_accel(f32(f), yaw)
        assert quat_angle(qp[None], qc[None])[0] < 1e-6
    with pytest.raises(ValueError):
        C.attitude_from_accel([0.0, 0.0, 0.0], 0.0)
    ini, p = InitParams(), EkfParams()
    for _ in range(20):
        st = random_state(rng)
        cov = st.P[0:3, 0:3] * 0.1
        a = py_init.initial_state(
            st.x[0:3],
            cov,
            st.q_ref,
            init=ini,
            params=p,
            tilt_std_rad=0.02,
            vel_B_m_s=st.x[3:6],
            vel_std_m_s=0.5,
            yaw_std_rad=0.3,
        )
        b = C.initial_state(
            st.x[0:3],
            cov,
            st.q_ref,
            init=ini,
            params=p,
            tilt_std_rad=0.02,
            vel_B_m_s=st.x[3:6],
            vel_std_m_s=0.5,
            yaw_std_rad=0.3,
        )
        assert_state_close(b, a)


def test_small_helpers_match() -> None:
    for w in ([462.9] * 4, [0.0, 100.0, 200.0, 300.0]):
        a, b = rotor_input(w, 6.41e-6), C.rotor_input(w, 6.41e-6)
        assert b.thrust_N == pytest.approx(a.thrust_N, rel=1e-6) and b.speed_sum_rad_s == pytest.approx(
            a.speed_sum_rad_s
        )
    for phi in np.r_[0.0, np.geomspace(1e-6, 3.0, 60)]:
        a, b = py_ekf.exps_coefficients(float(phi)), C.exps_coefficients(float(phi))
        assert b[0] == pytest.approx(a[0], rel=2e-7) and b[1] == pytest.approx(
            a[1], rel=3e-6 if phi > 1e-3 else 2e-7
        )
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    assert np.allclose(C.quat_to_rotation(*q), py_ekf.quat_to_rotation(*q), atol=2e-7)


def test_own_sin_cos_are_float32_accurate() -> None:
    xs = np.r_[np.linspace(-20, 20, 2001), np.geomspace(1e-8, 1e4, 200)]
    xs32 = [float(np.float32(x)) for x in xs if abs(x) < 100]
    err = max(max(abs(s - math.sin(x)), abs(c - math.cos(x))) for x in xs32 for s, c in [C.sincos(x)])
    assert err < 3e-7
    assert all(math.isnan(v) for v in C.sincos(1e7)) and all(math.isnan(v) for v in C.sincos(float("nan")))
    assert Reason.NONE.value == "none"
