"""Attitude machinery of P5 ("Kalman filtering with an attitude"): operators, parametrisations, resets.

Conventions (docs/conventions.md): rotation matrices map the frame of the rotated body to the reference
frame (``R_WB``), quaternions are scalar first ``(w, x, y, z)``. Two attitude-error parametrisations appear:

* the **rotation vector** v (full angle), ``exps(v) = exp(S(v))`` (5.4) — P6's δ and the MEKF's;
* the **Rodrigues (Gibbs) parameters** δ = tan(|v|/2) v̂ (half angle) (5.12), ``rot(δ)`` (5.5) — P5's δ.

``rot(δ) = exps(v)`` under that map, and δ ≈ v/2 for small angles. Never mix them without the factor 2.

Every function works on one vector / matrix; the ``*_batch`` variants take a leading sample axis (for the
Monte Carlo studies and the UKFA sigma points). Quaternions, Euler angles and their conversions are not here:
they are `uwbproto.rotation`, the project's one rotation module.

References
----------
[P5] M. W. Mueller, M. Hehn, R. D'Andrea, "Covariance correction step for Kalman filtering with an attitude",
thesis Paper P5: operators (5.2)–(5.13) §2.1–§2.3, kinematics (5.15)–(5.17) §2.4, Theorem 1
(5.28)–(5.29) §4.1, T_reset (5.53)–(5.57) §4.3, unscented reset (5.58)–(5.67) and
Procedure 1 §5.1–§5.2, Procedure 2 §5.3.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uwbproto import rotation

FloatArray = NDArray[np.float64]

_SMALL_ANGLE_RAD = 1e-3


def _vec3(v: ArrayLike, name: str = "v") -> FloatArray:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {arr.shape}")
    return arr


def _mat3(R: ArrayLike, name: str = "R") -> FloatArray:
    arr = np.asarray(R, dtype=float)
    if arr.shape != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3), got {arr.shape}")
    return arr


# ----------------------------------------------------------------------------------------------------------
# Operators (5.2)–(5.13)
# ----------------------------------------------------------------------------------------------------------
def skew(v: ArrayLike) -> FloatArray:
    """S(v) = [v×], the cross-product matrix (5.2) / (6.3): ``skew(a) @ b == cross(a, b)``.

    Parameters
    ----------
    v : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    x, y, z = _vec3(v).tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def skew_batch(v: ArrayLike) -> FloatArray:
    """S(v) for each row of v, shape (N, 3) → (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def vee(S: ArrayLike) -> FloatArray:
    """Inverse of `skew` for a skew-symmetric matrix: (S32, S13, S21) of its antisymmetric part."""
    S = _mat3(S, "S")
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def exps_coefficients(theta: float) -> tuple[float, float]:
    """(sin θ/θ, (1 − cos θ)/θ²) of exps, with the series below 1e-3 rad so 0/0 is never evaluated."""
    if theta < _SMALL_ANGLE_RAD:
        t2 = theta * theta
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    return math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)


def exps(v: ArrayLike) -> FloatArray:
    """exps(v) := exp(S(v)) (5.4): the rotation by |v| about v (Fact 2).

    Closed form I + (sin θ/θ) S + ((1 − cos θ)/θ²) S², θ = |v| (Rodrigues' formula).

    Parameters
    ----------
    v : array_like, shape (3,) — rotation vector, rad

    Returns
    -------
    ndarray, shape (3, 3) — rotation matrix
    """
    v = _vec3(v)
    a, b = exps_coefficients(float(np.linalg.norm(v)))
    S = skew(v)
    return np.eye(3) + a * S + b * (S @ S)


def exps_batch(v: ArrayLike) -> FloatArray:
    """exps for each row of v, shape (N, 3) → (N, 3, 3)."""
    v = np.asarray(v, dtype=float)
    theta = np.linalg.norm(v, axis=-1)
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    S = skew_batch(v)
    return np.eye(3) + a[..., None, None] * S + b[..., None, None] * (S @ S)


def logs(R: ArrayLike) -> FloatArray:
    """The rotation vector v with exps(v) = R (principal value, |v| ≤ π); inverse of `exps`.

    Parameters
    ----------
    R : array_like, shape (3, 3) — rotation matrix

    Returns
    -------
    ndarray, shape (3,) — rotation vector, rad
    """
    return np.array(rotation.rotvec_from_quat(rotation.quat_from_matrix(_mat3(R))))


def rot(d: ArrayLike) -> FloatArray:
    """rot(δ) := (I + S(δ))(I − S(δ))⁻¹ (5.5), the Cayley transform of the Rodrigues parameters δ (Fact 3).

    Evaluated in the inverse-free closed form I + 2/(1 + |δ|²) (S + S²) ([P5] §2.3).

    Parameters
    ----------
    d : array_like, shape (3,) — Rodrigues parameters (half angle: tan(θ/2) about the axis)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    d = _vec3(d, "d")
    S = skew(d)
    return np.eye(3) + (2.0 / (1.0 + float(d @ d))) * (S + S @ S)


def rot_batch(d: ArrayLike) -> FloatArray:
    """rot for each row of d, shape (N, 3) → (N, 3, 3)."""
    d = np.asarray(d, dtype=float)
    S = skew_batch(d)
    c = 2.0 / (1.0 + np.einsum("...i,...i->...", d, d))
    return np.eye(3) + c[..., None, None] * (S + S @ S)


def rot_inv(R: ArrayLike) -> FloatArray:
    """rot⁻¹(R) = (R32 − R23, R13 − R31, R21 − R12)/(1 + tr R) (5.9), the Rodrigues parameters of R.

    Singular at a rotation by 180° (tr R = −1); raises ``ValueError`` there (explicit branch).

    Parameters
    ----------
    R : array_like, shape (3, 3) — rotation matrix

    Returns
    -------
    ndarray, shape (3,)
    """
    R = _mat3(R)
    den = 1.0 + float(np.trace(R))
    if den <= 1e-12:
        raise ValueError(f"rot_inv: rotation of 180° (1 + tr R = {den:.3g}) has no Rodrigues parameters")
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / den


def rot_inv_batch(R: ArrayLike) -> FloatArray:
    """rot⁻¹ for each matrix of R, shape (N, 3, 3) → (N, 3) (no 180° guard: callers check)."""
    R = np.asarray(R, dtype=float)
    den = 1.0 + np.trace(R, axis1=-2, axis2=-1)
    num = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0,
                                                                                               1]], axis=-1)
    return num / den[..., None]


def rodrigues_from_rotvec(v: ArrayLike) -> FloatArray:
    """δ = tan(|v|/2) v/|v| for v ≠ 0, else 0 (5.12): the Rodrigues parameters of the rotation exps(v)."""
    v = np.asarray(v, dtype=float)
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    scale = np.where(small, 0.5 + theta**2 / 24.0, np.tan(0.5 * safe) / safe)
    return scale * v


def rotvec_from_rodrigues(d: ArrayLike) -> FloatArray:
    """v = 2 atan(|δ|) δ/|δ|: the rotation vector of rot(δ) (inverse of `rodrigues_from_rotvec`)."""
    d = np.asarray(d, dtype=float)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    small = n < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, n)
    scale = np.where(small, 2.0 - (2.0 / 3.0) * n**2, 2.0 * np.arctan(safe) / safe)
    return scale * d


def compose_rodrigues(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Gibbs composition: rot(a) rot(b) = rot((a + b + a × b)/(1 − a·b)) ([P5] §2.3).

    Works on one vector or on rows (broadcasting). Singular when a·b = 1 (a 180° result).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    den = 1.0 - np.einsum("...i,...i->...", a, b)
    return (a + b + np.cross(a, b)) / den[..., None]


def rodrigues_rate(d: ArrayLike, omega: ArrayLike) -> FloatArray:
    """Rodrigues kinematics δ̇ = ½ (ω + S(δ) ω + (ωᵀδ) δ) (5.17) for Ṙ = R S(ω), ω in the frame of R.

    Parameters
    ----------
    d : array_like, shape (3,) — Rodrigues parameters of R
    omega : array_like, shape (3,) — angular velocity, rad/s

    Returns
    -------
    ndarray, shape (3,) — dδ/dt, 1/s
    """
    d = _vec3(d, "d")
    omega = _vec3(omega, "omega")
    return 0.5 * (omega + np.cross(d, omega) + float(omega @ d) * d)


# ----------------------------------------------------------------------------------------------------------
# First-order reset: Theorem 1 and the full-state T_reset (5.28)–(5.29), (5.53)–(5.57)
# ----------------------------------------------------------------------------------------------------------
def reset_first_order(R_ref_pre: ArrayLike, mu_pre: ArrayLike, Sigma_pre: ArrayLike) -> tuple[FloatArray,
                                                                                              FloatArray]:
    """Theorem 1: move the mean attitude error into the reference attitude, to first order.

    R_ref,post = R_ref,pre rot(µ_pre) (5.28) and Σ_post = rot(−½ µ_pre) Σ_pre rot(−½ µ_pre)ᵀ (5.29); the
    post-reset mean error is 0 (5.27).

    Parameters
    ----------
    R_ref_pre : array_like, shape (3, 3)
    mu_pre : array_like, shape (3,) — mean Rodrigues error E(δ_pre)
    Sigma_pre : array_like, shape (3, 3) — Var(δ_pre)

    Returns
    -------
    R_ref_post : ndarray, shape (3, 3)
    Sigma_post : ndarray, shape (3, 3)
    """
    R_ref_pre = _mat3(R_ref_pre, "R_ref_pre")
    mu = _vec3(mu_pre, "mu_pre")
    Sigma = _mat3(Sigma_pre, "Sigma_pre")
    T = rot(-0.5 * mu)
    return R_ref_pre @ rot(mu), T @ Sigma @ T.T


def t_reset(mu: ArrayLike, n_xi: int) -> FloatArray:
    """T_reset(δ) := diag(I_nξ, rot(−½ δ)) (5.53)/(5.94); δ is Rodrigues, the last three states are δ.

    Returns
    -------
    ndarray, shape (n_xi + 3, n_xi + 3) — orthogonal (T5.9)
    """
    if n_xi < 0:
        raise ValueError(f"n_xi: expected ≥ 0, got {n_xi}")
    T = np.eye(n_xi + 3)
    T[n_xi:, n_xi:] = rot(-0.5 * _vec3(mu, "mu"))
    return T


def reset_full_state_first_order(x_pre: ArrayLike, P_pre: ArrayLike, R_ref_pre: ArrayLike
                                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Full-state first-order reset (5.54)–(5.57): x_post = (ξ, 0), P_post = T P Tᵀ, R_post = R_pre rot(E δ).

    Parameters
    ----------
    x_pre : array_like, shape (n,) — (ξ, δ), δ Rodrigues in the last three entries
    P_pre : array_like, shape (n, n)
    R_ref_pre : array_like, shape (3, 3)
    """
    x = np.array(x_pre, dtype=float)
    P = np.asarray(P_pre, dtype=float)
    n = x.shape[0]
    if n < 3 or P.shape != (n, n):
        raise ValueError(f"expected x of shape (n ≥ 3,) and P of shape (n, n), got {x.shape} and {P.shape}")
    mu = x[n - 3:].copy()
    T = t_reset(mu, n - 3)
    x[n - 3:] = 0.0                                   # (5.54)/(5.55)
    return x, T @ P @ T.T, _mat3(R_ref_pre) @ rot(mu)  # (5.56), (5.57)


# ----------------------------------------------------------------------------------------------------------
# Unscented reset: sigma points (5.58)–(5.61), Procedure 1, Procedure 2
# ----------------------------------------------------------------------------------------------------------
def matrix_sqrt_rows(M: ArrayLike) -> FloatArray:
    """A matrix A with AᵀA = M for symmetric positive semi-definite M; the rows of A are the offsets.

    Uses the lower Cholesky factor (A = Lᵀ, rows of A = columns of L) and falls back to the symmetric
    eigen-square-root when M is singular (the single example of (5.43) is; [P5] §5.1) [I].
    """
    M = np.asarray(M, dtype=float)
    try:
        return np.linalg.cholesky(M).T
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(0.5 * (M + M.T))
        return (V * np.sqrt(np.clip(w, 0.0, None))).T


def sigma_points(mu: ArrayLike, Sigma: ArrayLike) -> FloatArray:
    """GenerateSigmaPoints (5.58)–(5.59)/(5.109)–(5.110): s[i] = µ ± (√(nΣ))ᵀ_i, 2n equally weighted points.

    Returns
    -------
    ndarray, shape (2n, n) — rows are the points
    """
    mu = np.asarray(mu, dtype=float)
    n = mu.shape[0]
    A = matrix_sqrt_rows(n * np.asarray(Sigma, dtype=float))
    return np.concatenate([mu + A, mu - A], axis=0)


def sigma_mean(s: ArrayLike) -> FloatArray:
    """Eσ = (1/2n) Σ s[i] (5.60); s has shape (2n, m)."""
    return np.mean(np.asarray(s, dtype=float), axis=0)


def sigma_var(s: ArrayLike) -> FloatArray:
    """Varσ = (1/2n) Σ (s[i] − Eσ)(s[i] − Eσ)ᵀ (5.61) — note the 1/(2n) normaliser."""
    s = np.asarray(s, dtype=float)
    e = s - s.mean(axis=0)
    return e.T @ e / s.shape[0]


class UnscentedResetResult(NamedTuple):
    """Output of Procedure 1: the post-reset sigma points, reference attitude and the passes it took."""

    d_post: FloatArray
    R_ref_post: FloatArray
    iterations: int


def unscented_reset(d_pre: ArrayLike, R_ref_pre: ArrayLike, n_max: int = 10, e_min: float = 1e-9
                    ) -> UnscentedResetResult:
    """Procedure 1 ([P5] §5.2): choose R_ref,post so that the transformed points have zero mean.

    δ_post[k] = rot⁻¹(R⁻¹ R_pre rot(δ_pre[k])) (5.65); the iteration counter starts at 1 and the loop stops
    when |mean| ≤ e_min or i ≥ n_max (so at most n_max − 1 passes); the first pass is Theorem 1's step.
    Defaults N_max = 10, e_min = 10⁻⁹ ([P5] Fig. 5.2 caption).

    Parameters
    ----------
    d_pre : array_like, shape (2n, 3) — Rodrigues sigma points
    R_ref_pre : array_like, shape (3, 3)

    Returns
    -------
    UnscentedResetResult — Σ_post = sigma_var(d_post) (5.67); `iterations` is the final value of i.
    """
    d_pre = np.asarray(d_pre, dtype=float)
    R_pre = _mat3(R_ref_pre, "R_ref_pre")
    rot_pre = R_pre @ rot_batch(d_pre)              # R_pre rot(δ_pre[k]), fixed
    R_post = R_pre
    d_best = d_pre
    best_norm = float(np.linalg.norm(d_best.mean(axis=0)))
    kappa = 1.0
    i = 1
    while True:
        i += 1
        R = R_post @ rot(kappa * d_best.mean(axis=0))
        d_new = rot_inv_batch(R.T @ rot_pre)        # R⁻¹ = Rᵀ
        new_norm = float(np.linalg.norm(d_new.mean(axis=0)))
        if new_norm < best_norm:
            d_best, R_post, best_norm = d_new, R, new_norm
        else:
            kappa *= 0.5
        if best_norm <= e_min or i >= n_max:
            break
    return UnscentedResetResult(d_best, R_post, i)


def unscented_reset_full_state(x_pre: ArrayLike, R_ref_pre: ArrayLike, n_max: int = 10, e_min: float = 1e-9
                               ) -> UnscentedResetResult:
    """Procedure 2 ([P5] §5.3): the ξ parts of each point pass unchanged (5.77), the δ parts (last three
    columns) go through Procedure 1. Returns the full points in `d_post`."""
    x_pre = np.asarray(x_pre, dtype=float)
    res = unscented_reset(x_pre[:, -3:], R_ref_pre, n_max, e_min)
    x_post = x_pre.copy()
    x_post[:, -3:] = res.d_post
    return UnscentedResetResult(x_post, res.R_ref_post, res.iterations)


# ----------------------------------------------------------------------------------------------------------
# Error metrics of the reset validation (5.50)–(5.51)
# ----------------------------------------------------------------------------------------------------------
def eps_mu(mean_post: ArrayLike, mu_bar: ArrayLike, mu_pre: ArrayLike) -> float:
    """εµ(µ̄) := |E(δ_mc,post) − µ̄| / |µ_pre| (5.50)."""
    return float(np.linalg.norm(np.asarray(mean_post) - np.asarray(mu_bar)) / np.linalg.norm(mu_pre))


def eps_sigma(var_post: ArrayLike, Sigma_bar: ArrayLike, Sigma_pre: ArrayLike) -> float:
    """εΣ(Σ̄) := σ̄(Var(δ_mc,post) − Σ̄) / σ̄(Σ_pre) (5.51), σ̄ the largest singular value."""
    diff = np.asarray(var_post, dtype=float) - np.asarray(Sigma_bar, dtype=float)
    return float(np.linalg.norm(diff, 2) / np.linalg.norm(np.asarray(Sigma_pre, dtype=float), 2))


# ----------------------------------------------------------------------------------------------------------
# Quaternions: the one implementation is `uwbproto.rotation` (Hamilton, scalar first, q_WB). The two names this
# package's array code and its neighbours import from here:
# ----------------------------------------------------------------------------------------------------------
quat_to_matrix = rotation.quat_to_matrix


def quat_from_matrix(R: ArrayLike) -> FloatArray:
    """`uwbproto.rotation.quat_from_matrix` (unit, w ≥ 0) of a (3, 3) matrix, as the ndarray `EkfState` holds."""
    return np.array(rotation.quat_from_matrix(_mat3(R)))
