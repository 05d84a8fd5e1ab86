"""P5 attitude machinery against the thesis numbers ([P5], tests T5.1–T5.9)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation import attitude as at
from uwbproto import rotation

SINGLE_MU = np.array([0.1, 0.0, 0.0])               # (5.43)
SINGLE_SIGMA = np.diag([0.0, 10.0, 0.0]) * 1e-2     # (5.44)
# Exact post-reset covariance of the single example ([P5] §4.2): δ1 ≡ 0.1 is deterministic, so the
# post-reset error is linear in δ2.
EXACT_SIGMA_POST = 0.1 / 1.0201 * np.array([[0, 0, 0], [0, 1, -0.1], [0, -0.1, 0.01]])


def _random_rotvecs(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    """Rotation vectors with |v| < 0.9π (so principal-value inverses return them)."""
    v = rng.normal(size=(n, 3)) * scale
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(norm > 0.9 * np.pi, v / norm * 0.9 * np.pi * rng.uniform(size=(n, 1)), v)


# ---------------------------------------------------------------------------------------------------- T5.1
def test_rot_of_half_angle_rodrigues_equals_exps_of_rotation_vector() -> None:
    rng = np.random.default_rng(1)
    for v in _random_rotvecs(rng, 50, 1.0):
        d = at.rodrigues_from_rotvec(v)
        assert np.allclose(at.rot(d), at.exps(v), atol=1e-13)
        assert np.allclose(at.rotvec_from_rodrigues(d), v, atol=1e-12)


def test_rot_inv_inverts_rot_and_exps_is_orthonormal() -> None:
    rng = np.random.default_rng(2)
    for d in _random_rotvecs(rng, 50, 0.8):
        R = at.rot(d)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-13)
        assert np.isclose(np.linalg.det(R), 1.0, atol=1e-13)
        assert np.allclose(at.rot_inv(R), d, atol=1e-12)
        assert np.allclose(at.rot_inv_batch(R[None])[0], d, atol=1e-12)


def test_gibbs_composition_formula_matches_matrix_product() -> None:
    rng = np.random.default_rng(3)
    for a, b in zip(_random_rotvecs(rng, 30, 0.4), _random_rotvecs(rng, 30, 0.4), strict=True):
        assert np.allclose(at.rot(at.compose_rodrigues(a, b)), at.rot(a) @ at.rot(b), atol=1e-12)
        assert np.allclose(at.rot(-a), at.rot(a).T, atol=1e-13)


def test_exps_inverse_is_transpose_and_fixes_its_axis() -> None:
    rng = np.random.default_rng(4)
    for v in _random_rotvecs(rng, 30, 1.5):
        E = at.exps(v)
        assert np.allclose(np.linalg.inv(E), E.T, atol=1e-12)          # (5.10)
        assert np.allclose(E.T, at.exps(-v), atol=1e-13)                # (5.10)
        assert np.allclose(E @ v, v, atol=1e-13)                        # (5.11)
        assert np.allclose(at.logs(E), v, atol=1e-9)


def test_exps_equals_rot_of_half_vector_to_first_order() -> None:
    # Prop 6 (5.13): ‖exps(v) − rot(v/2)‖ = o(|v|): the ratio to |v| goes to zero (it is O(|v|²) in fact).
    v_dir = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    ratios = [np.linalg.norm(at.exps(s * v_dir) - at.rot(0.5 * s * v_dir)) / s for s in (1e-1, 1e-2, 1e-3)]
    assert ratios[1] < 0.02 * ratios[0] and ratios[2] < 0.02 * ratios[1]


def test_exps_small_angle_branch_is_continuous() -> None:
    v = np.array([1.0, 2.0, -2.0]) / 3.0
    for s in (0.999e-3, 1.001e-3):
        exact = np.eye(3) + np.sin(s) * at.skew(v) + (1 - np.cos(s)) * at.skew(v) @ at.skew(v)
        assert np.allclose(at.exps(s * v), exact, atol=1e-15)


def test_skew_is_the_cross_product_and_conjugates() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=3), rng.normal(size=3)
    assert np.allclose(at.skew(a) @ b, np.cross(a, b))
    R = at.exps(rng.normal(size=3))
    assert np.allclose(at.skew(R @ a), R @ at.skew(a) @ R.T, atol=1e-13)  # (5.3)
    # Prop 1
    assert np.allclose(np.sort(np.abs(np.linalg.eigvals(at.skew(a)))), [0, *[np.linalg.norm(a)] * 2])


def test_rot_inv_raises_at_180_degrees() -> None:
    with pytest.raises(ValueError, match="180"):
        at.rot_inv(at.exps(np.array([np.pi, 0.0, 0.0])))


# ---------------------------------------------------------------------------------------------------- T5.2
def test_rodrigues_kinematics_match_finite_differences() -> None:
    # (5.17): δ̇ = ½(ω + S(δ)ω + (ωᵀδ)δ) for R(t) = rot(δ(t)) with Ṙ = R S(ω)
    rng = np.random.default_rng(6)
    h = 1e-6
    for _ in range(20):
        d, w = rng.normal(size=3) * 0.5, rng.normal(size=3)
        fd = (at.rot_inv(at.rot(d) @ at.exps(w * h)) - at.rot_inv(at.rot(d) @ at.exps(-w * h))) / (2 * h)
        assert np.allclose(at.rodrigues_rate(d, w), fd, atol=1e-8)


# ---------------------------------------------------------------------------------------------------- T5.3
def test_theorem1_single_example_reproduces_5_49() -> None:
    R_post, S_post = at.reset_first_order(np.eye(3), SINGLE_MU, SINGLE_SIGMA)
    thesis_5_49 = np.array([[0, 0, 0], [0, 9.901, -0.993], [0, -0.993, 0.100]]) * 1e-2
    assert np.allclose(S_post, thesis_5_49, atol=0.0006e-2)             # 3 decimals of the ×10⁻² table
    assert np.allclose(S_post, np.array([[0, 0, 0], [0, 9.90050, -0.99253], [0, -0.99253, 0.09950]]) * 1e-2,
                       atol=1e-7)
    assert np.isclose(np.trace(S_post), 0.1, rtol=1e-14)                  # trace preserved
    assert np.allclose(R_post, at.rot(SINGLE_MU))                          # (5.28)


# ---------------------------------------------------------------------------------------------------- T5.4
def test_first_order_reset_error_is_ten_times_smaller_than_unchanged_covariance() -> None:
    _, S_post = at.reset_first_order(np.eye(3), SINGLE_MU, SINGLE_SIGMA)
    eps_first = at.eps_sigma(EXACT_SIGMA_POST, S_post, SINGLE_SIGMA)
    eps_unchanged = at.eps_sigma(EXACT_SIGMA_POST, SINGLE_SIGMA, SINGLE_SIGMA)
    assert eps_first == pytest.approx(0.009907, abs=1e-5)
    assert eps_unchanged == pytest.approx(0.104084, abs=1e-5)
    assert eps_unchanged / eps_first == pytest.approx(10.5, abs=0.05)


def test_first_order_reset_against_seeded_monte_carlo() -> None:
    # 10⁷ samples of δ_pre ~ N(µ, Σ), transformed by (5.45): δ_post = rot⁻¹(R_post⁻¹ rot(δ_pre)).
    R_post, S_post = at.reset_first_order(np.eye(3), SINGLE_MU, SINGLE_SIGMA)
    r_post = at.rot_inv(R_post)
    rng = np.random.default_rng(1234)
    s1 = np.zeros(3)
    s2 = np.zeros((3, 3))
    n = 0
    for _ in range(10):
        d = SINGLE_MU + rng.normal(size=(1_000_000, 3)) * np.sqrt(np.diag(SINGLE_SIGMA))
        dp = at.compose_rodrigues(-r_post, d)                  # rot(−r) rot(δ) = R_post⁻¹ rot(δ)
        s1 += dp.sum(axis=0)
        s2 += dp.T @ dp
        n += d.shape[0]
    mean = s1 / n
    var = s2 / n - np.outer(mean, mean)
    # the composition shortcut agrees with the matrix route of (5.45)
    dp_mat = at.rot_inv_batch(R_post.T @ at.rot_batch(d[:1000]))
    assert np.allclose(dp_mat, at.compose_rodrigues(-r_post, d[:1000]), atol=1e-14)
    assert at.eps_sigma(var, S_post, SINGLE_SIGMA) == pytest.approx(9.9e-3, abs=2e-3)
    assert at.eps_sigma(var, SINGLE_SIGMA, SINGLE_SIGMA) == pytest.approx(0.104, abs=2e-3)
    assert at.eps_mu(mean, np.zeros(3), SINGLE_MU) < 2e-3                # sampling noise of the mean ~1e-3


# ---------------------------------------------------------------------------------------------------- T5.5
def test_unscented_reset_single_example_is_exact() -> None:
    pts = at.sigma_points(SINGLE_MU, SINGLE_SIGMA)           # Σ is singular: eigen-square-root branch
    assert pts.shape == (6, 3)
    assert np.allclose(at.sigma_mean(pts), SINGLE_MU) and np.allclose(at.sigma_var(pts), SINGLE_SIGMA)
    res = at.unscented_reset(pts, np.eye(3))
    assert res.iterations == 2                               # one pass (i starts at 1)
    assert np.linalg.norm(at.sigma_mean(res.d_post)) < 1e-12
    S_post = at.sigma_var(res.d_post)
    assert np.allclose(S_post, EXACT_SIGMA_POST, atol=1e-12, rtol=0)
    # the same R_ref,post as Theorem 1 ([P5] §5.2)
    assert np.allclose(res.R_ref_post, at.reset_first_order(np.eye(3), SINGLE_MU, SINGLE_SIGMA)[0],
                       atol=1e-14)


def test_unscented_reset_error_against_the_thesis_monte_carlo() -> None:
    # (5.72)/(5.73): εΣ ≈ 3.6e-5 against the 10⁹-sample Monte Carlo printed in the thesis, ~270× below the
    # first-order reset's and ~2800× below the unchanged covariance's ([P5] §5.2).
    thesis_mc = np.array([[0, 0, 0], [0, 9.8033, -0.9803], [0, -0.9803, 0.0980]]) * 1e-2
    S_ukf = at.sigma_var(at.unscented_reset(at.sigma_points(SINGLE_MU, SINGLE_SIGMA), np.eye(3)).d_post)
    _, S_first = at.reset_first_order(np.eye(3), SINGLE_MU, SINGLE_SIGMA)
    e_ukf = at.eps_sigma(thesis_mc, S_ukf, SINGLE_SIGMA)
    e_first = at.eps_sigma(thesis_mc, S_first, SINGLE_SIGMA)
    e_unch = at.eps_sigma(thesis_mc, SINGLE_SIGMA, SINGLE_SIGMA)
    assert e_ukf == pytest.approx(3.6e-5, abs=0.6e-5)        # the printed MC has 4 decimals (±5e-7 → ±5e-6)
    assert 200 < e_first / e_ukf < 350
    assert 2300 < e_unch / e_ukf < 3500


def test_procedure1_stops_on_n_max_and_never_does_worse_than_theorem1() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        mu = rng.normal(size=3) * np.radians(10)
        s = rng.normal(size=(3, 3)) * np.radians(10)
        Sigma = s.T @ s
        pts = at.sigma_points(mu, Sigma)
        res = at.unscented_reset(pts, np.eye(3), n_max=10, e_min=1e-9)
        first = at.rot_inv_batch(at.rot(mu).T @ at.rot_batch(pts))
        assert res.iterations <= 10
        assert np.linalg.norm(at.sigma_mean(res.d_post)) <= np.linalg.norm(at.sigma_mean(first)) + 1e-15


# ---------------------------------------------------------------------------------------------------- T5.8
def test_ekfa_with_reset_equals_mekf_jacobian_to_first_order() -> None:
    # Gyro with bias (5.126)–(5.142): ‖T_reset(δ̂p) F − F_M‖ = O(Δt²)
    rng = np.random.default_rng(8)
    g, b = rng.normal(size=3), rng.normal(size=3) * 0.1
    errors = []
    for dt in (1e-2, 5e-3, 2.5e-3):
        w = (g - b) * dt
        # (5.137)
        F = np.block([[np.eye(3), np.zeros((3, 3))], [-0.5 * np.eye(3) * dt, np.eye(3) - 0.5 * at.skew(w)]])
        # (5.134)
        d_p = at.rot_inv(at.exps(w))
        T = at.t_reset(d_p, 3)
        # (5.133)
        F_M = np.block([[np.eye(3), np.zeros((3, 3))], [-0.5 * np.eye(3) * dt, np.eye(3) - at.skew(w)]])
        errors.append(np.linalg.norm(T @ F - F_M))
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.05)
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.05)


# ---------------------------------------------------------------------------------------------------- T5.9
def test_t_reset_is_orthogonal_and_keeps_the_trace() -> None:
    rng = np.random.default_rng(9)
    for _ in range(20):
        mu = rng.normal(size=3) * 0.3
        T = at.t_reset(mu, 6)
        assert np.allclose(T @ T.T, np.eye(9), atol=1e-14)
        a = rng.normal(size=(9, 9))
        P = a @ a.T
        x = rng.normal(size=9)
        x[6:9] = mu
        x_post, P_post, R_post = at.reset_full_state_first_order(x, P, np.eye(3))
        assert np.isclose(np.trace(P_post), np.trace(P), rtol=1e-13)                      # [P5] §4.3
        # ξ block untouched
        assert np.allclose(P_post[:6, :6], P[:6, :6])
        assert np.allclose(x_post[:6], x[:6]) and np.all(x_post[6:] == 0.0)                 # (5.55)
        assert np.allclose(R_post, at.rot(mu))                                              # (5.57)


# --------------------------------------------------------------------------------------- quaternion helpers
def test_quaternion_helpers_round_trip() -> None:
    rng = np.random.default_rng(10)
    for v in _random_rotvecs(rng, 20, 1.0):
        q = np.array(rotation.quat_from_rotvec(v))
        R = at.quat_to_matrix(q)
        assert np.allclose(R, at.exps(v), atol=1e-13)
        assert np.allclose(at.quat_from_matrix(R), q if q[0] >= 0 else -q, atol=1e-12)
        assert np.allclose(rotation.rotvec_from_quat(q), v, atol=1e-12)
        assert np.allclose(at.logs(R), v, atol=1e-12)
    p, q = rotation.quat_from_rotvec([0.1, 0.2, 0.3]), rotation.quat_from_rotvec([-0.3, 0.1, 0.5])
    assert np.allclose(at.quat_to_matrix(rotation.quat_mul(p, q)), at.quat_to_matrix(p) @ at.quat_to_matrix(q))
    rpy = rotation.euler_zyx_from_matrix_batch(at.quat_to_matrix(rotation.quat_from_euler_zyx(0.1, -0.2, 0.3))[None])
    assert np.allclose(rpy[0], [0.1, -0.2, 0.3])


# ------------------------------------------------------------------------------------- T5.6 / T5.7 (slow)
def _ensemble_instance(rng: np.random.Generator, rho_deg: float) -> tuple[np.ndarray, np.ndarray]:
    sd = np.radians(rho_deg)                    # "N(0, (ρπ/180) I)" read as a standard deviation ([P5] §4.2)
    mu = rng.normal(size=3) * sd
    s = rng.normal(size=(3, 3)) * sd            # rows s_k
    return mu, s.T @ s                          # Σ = Σ_k s_k s_kᵀ (5.52)


def _mc_post(rng: np.random.Generator, mu: np.ndarray, Sigma: np.ndarray, R_post: np.ndarray,
             n: int) -> np.ndarray:
    L = at.matrix_sqrt_rows(Sigma)
    d = mu + rng.normal(size=(n, 3)) @ L
    dp = at.compose_rodrigues(-at.rot_inv(R_post), d)
    return np.cov(dp.T, bias=True)


@pytest.mark.slow
def test_ensemble_rho1_first_order_vs_unchanged() -> None:
    """T5.6: ρ = 1°, 300 instances × 10⁶ samples (thesis Fig. 5.1: 0.005 vs 0.039, 86 % ≥ 5×)."""
    rng = np.random.default_rng(56)
    e_first, e_unch = [], []
    for _ in range(300):
        mu, Sigma = _ensemble_instance(rng, 1.0)
        R_post, S_post = at.reset_first_order(np.eye(3), mu, Sigma)
        var = _mc_post(rng, mu, Sigma, R_post, 1_000_000)
        e_first.append(at.eps_sigma(var, S_post, Sigma))
        e_unch.append(at.eps_sigma(var, Sigma, Sigma))
    e_first, e_unch = np.array(e_first), np.array(e_unch)
    assert np.percentile(e_first, 95) <= 0.006
    assert 0.033 <= np.percentile(e_unch, 95) <= 0.045
    assert 0.80 <= np.mean(e_unch / e_first >= 5.0) <= 0.92


@pytest.mark.slow
def test_ensemble_rho10_unscented_beats_first_order() -> None:
    """T5.7: ρ = 10°, 200 instances × 2·10⁵ samples; unscented better in ≥ 90 % (reference 94 %)."""
    rng = np.random.default_rng(57)
    better = []
    for _ in range(200):
        mu, Sigma = _ensemble_instance(rng, 10.0)
        R1, S1 = at.reset_first_order(np.eye(3), mu, Sigma)
        e1 = at.eps_sigma(_mc_post(rng, mu, Sigma, R1, 200_000), S1, Sigma)
        res = at.unscented_reset(at.sigma_points(mu, Sigma), np.eye(3))
        eu = at.eps_sigma(_mc_post(rng, mu, Sigma, res.R_ref_post, 200_000), at.sigma_var(res.d_post), Sigma)
        better.append(eu < e1)
    assert np.mean(better) >= 0.90
