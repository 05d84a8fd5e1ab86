"""Filter initialisation: least-squares multilateration of the first ranges and the attitude at rest.

The thesis gives no initial state or P0 ([P6] §6.1; `docs/estimation.md` §1 item 11); this module is the stated choice [I]:

* position: Gauss–Newton least squares on the ranges (one averaged range per anchor), started from the
  closed-form linear solution (differences of squared ranges); covariance σ² (JᵀJ)⁻¹ with σ² the ranges'
  Var(η_uwb) (the estimator passes the largest of the ranges in the fix: the reported noise with
  `UwbNoise.REPORTED`, an honest P0), floored at `InitParams.pos_std_floor_m`;
* coplanar (or nearly coplanar) anchors: the linear solution has no information along the plane normal n, and in
  the plane the vertical is unobservable to first order. The start is then the in-plane least-squares point plus
  the offset h = √mean(r_i² − d_i²) along n on the stated prior side: the vehicle is above the anchors'
  plane (n oriented towards +z; `coplanar_side`). A weak prior row on n·(x − c) = h with σ `coplanar_prior_std_m`
  keeps the normal equations regular, so the fix (with a large vertical σ) exists even in the plane;
* `dilution_of_precision`: √diag((JᵀJ)⁻¹) per world axis at a position — the geometry check;
* roll and pitch from the mean accelerometer at rest (the specific force is R⁻¹(0, 0, ‖g‖) there),
  standard deviation σ_acc/(‖g‖√N) floored at `tilt_std_floor_rad`;
* yaw from a stated prior (`InitParams.yaw_prior_rad` ± `yaw_prior_std_rad`): yaw is not observable at rest;
  in flight the drag model and the ranges make it observable (P6 abstract);
* velocity zero (at rest) with `vel_std_m_s`.

The attitude covariance is given in world axes (tilt, tilt, yaw) and mapped to the body-frame δ of the
filter: R = exps(θ_W) R̂ = R̂ exps(R̂ᵀθ_W), so Var(δ) = R̂ᵀ Σ_W R̂.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from uwbproto.rotation import quat_from_euler_zyx

from .attitude import quat_to_matrix
from .ekf import make_state
from .params import EkfParams, InitParams
from .state import EkfState, FloatArray

__all__ = ["MultilaterationResult", "multilaterate", "attitude_from_accel", "initial_state", "anchor_plane",
           "dilution_of_precision"]


class MultilaterationResult(NamedTuple):
    """Outcome of `multilaterate`.

    Attributes
    ----------
    pos_W_m : ndarray, shape (3,) — m, frame W
    cov_m2 : ndarray, shape (3, 3) — σ²(JᵀJ)⁻¹, m²
    residual_rms_m : float — RMS of the range residuals at the solution, m
    iterations : int — Gauss–Newton iterations used
    ok : bool — converged, well conditioned and residual below the limit
    """

    pos_W_m: FloatArray
    cov_m2: FloatArray
    residual_rms_m: float
    iterations: int
    ok: bool


#: Anchors whose RMS distance from their best-fit plane is below this count as coplanar, m [I].
COPLANAR_TOL_M = 0.05


def anchor_plane(anchors_W_m: ArrayLike) -> tuple[FloatArray, FloatArray, float]:
    """Best-fit plane of the anchors: (centroid, unit normal with n_z ≥ 0, RMS distance from the plane in m)."""
    p = np.asarray(anchors_W_m, dtype=float)
    c = p.mean(axis=0)
    _, sv, Vt = np.linalg.svd(p - c)
    n = Vt[-1] if Vt[-1][2] >= 0.0 else -Vt[-1]
    off = float(sv[-1]) / math.sqrt(p.shape[0]) if sv.size == 3 else 0.0
    return c, n, off


def dilution_of_precision(anchors_W_m: ArrayLike, pos_W_m: ArrayLike) -> tuple[float, float, float]:
    """Per-axis DOP √diag((JᵀJ)⁻¹) of range measurements to the anchors at `pos_W_m` (J: unit line-of-sight
    rows); σ_axis ≈ DOP · σ_range. inf on an axis the geometry does not observe (to first order)."""
    p = np.asarray(anchors_W_m, dtype=float)
    x = np.asarray(pos_W_m, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or x.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(x))):
        raise ValueError("dilution_of_precision: expected finite anchors (A, 3) and a position (3,)")
    d = x - p
    J = d / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
    w, V = np.linalg.eigh(J.T @ J)
    weak = w <= 1e-12 * max(float(w[-1]), 1e-300)
    var = [math.inf if np.any(weak & (np.abs(V[a]) > 1e-6)) else float(np.sum(V[a] ** 2 / np.where(weak, 1.0, w)))
           for a in range(3)]
    return tuple(float(math.sqrt(v)) if math.isfinite(v) else math.inf for v in var)  # type: ignore[return-value]


def _coplanar_start(p: FloatArray, r: FloatArray, c: FloatArray, n: FloatArray, side: float) -> tuple[FloatArray, float]:
    """In-plane least squares from the range differences, then the offset h along n on `side` (±1)."""
    _, _, Vt = np.linalg.svd(p - c)
    E = Vt[0:2].T                                        # in-plane basis (3, 2)
    q = (p - c) @ E                                      # anchors in plane coordinates (A, 2)
    A = 2.0 * (q[1:] - q[0])
    b = np.sum(q[1:] ** 2, axis=1) - np.sum(q[0] ** 2) - r[1:] ** 2 + r[0] ** 2
    u, *_ = np.linalg.lstsq(A, b, rcond=None)
    h2 = float(np.mean(r**2 - np.sum((q - u) ** 2, axis=1)))
    h = math.sqrt(max(h2, 0.0))
    return c + E @ u + side * h * n, h


def multilaterate(anchors_W_m: ArrayLike, ranges_m: ArrayLike, *, sigma_m: float = 0.25,
                  x0_W_m: ArrayLike | None = None, max_iterations: int = 20, max_residual_m: float = 0.5,
                  z_min_m: float | None = None, coplanar_side: float = 1.0,
                  coplanar_prior_std_m: float = 1.0) -> MultilaterationResult:
    """Least-squares position from ranges to ≥ 4 anchors.

    Parameters
    ----------
    anchors_W_m : array_like, shape (A, 3) — anchor positions, m, frame W
    ranges_m : array_like, shape (A,) — one range per anchor, m
    sigma_m : float — range standard deviation for the covariance, m
    x0_W_m : array_like, shape (3,), optional — start point; default: the linear solution
    z_min_m : float, optional — when the geometry leaves a mirror ambiguity (all anchors nearly coplanar),
        prefer the solution with z ≥ z_min_m
    coplanar_side : float — coplanar anchors: +1 the vehicle is above their plane (the stated prior), −1 below
    coplanar_prior_std_m : float — coplanar anchors: σ of the prior on the offset from the plane, m

    Returns
    -------
    MultilaterationResult
    """
    p = np.asarray(anchors_W_m, dtype=float)
    r = np.asarray(ranges_m, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or r.shape != (p.shape[0],):
        raise ValueError(f"multilaterate: expected anchors (A, 3) and ranges (A,), "
                         f"got {p.shape} and {r.shape}")
    if p.shape[0] < 4:
        raise ValueError(f"multilaterate: 3-D position needs ≥ 4 anchors, got {p.shape[0]}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise ValueError("multilaterate: anchors and ranges must be finite")
    c, n, off = anchor_plane(p)
    coplanar = off < COPLANAR_TOL_M
    h_prior = 0.0
    if x0_W_m is not None:
        x = np.array(x0_W_m, dtype=float)
        h_prior = float((x - c) @ n)
    elif coplanar:
        x, h_prior = _coplanar_start(p, r, c, n, 1.0 if coplanar_side >= 0.0 else -1.0)
        h_prior *= 1.0 if coplanar_side >= 0.0 else -1.0
    else:
        # linear solution: 2 (p_i − p_0)ᵀ x = |p_i|² − |p_0|² − r_i² + r_0²
        A = 2.0 * (p[1:] - p[0])
        b = np.sum(p[1:] ** 2, axis=1) - np.sum(p[0] ** 2) - r[1:] ** 2 + r[0] ** 2
        x, *_ = np.linalg.lstsq(A, b, rcond=None)
    # coplanar: one prior row w nᵀ(x − c) = w h_prior (w = σ/σ_prior, weak) keeps JᵀJ regular in the plane
    w = sigma_m / coplanar_prior_std_m if coplanar else 0.0
    it = 0
    J = np.zeros((p.shape[0], 3))
    for it in range(1, max_iterations + 1):  # noqa: B007 (`it` is reported)
        d = x - p
        dist = np.linalg.norm(d, axis=1)
        dist = np.maximum(dist, 1e-9)
        J = d / dist[:, None]
        res = r - dist
        if coplanar:
            J = np.vstack([J, w * n])
            res = np.append(res, w * (h_prior - float((x - c) @ n)))
        step, *_ = np.linalg.lstsq(J, res, rcond=None)
        x = x + step
        if np.linalg.norm(step) < 1e-9:
            break
    if coplanar and x0_W_m is None and (float((x - c) @ n) * coplanar_side) < 0.0:
        x = x - 2.0 * float((x - c) @ n) * n        # stay on the prior side of the plane (mirror image)
    dist = np.linalg.norm(x - p, axis=1)
    res = r - dist
    J = (x - p) / np.maximum(dist, 1e-9)[:, None]
    JtJ = J.T @ J + (w * w) * np.outer(n, n)
    cond = np.linalg.cond(JtJ)
    if z_min_m is not None and x[2] < z_min_m and not coplanar:
        # mirror the solution through the best-fit anchor plane and keep it if it fits as well
        centroid = p.mean(axis=0)
        _, _, Vt = np.linalg.svd(p - centroid)
        nrm = Vt[-1]
        mirrored = x - 2.0 * float((x - centroid) @ nrm) * nrm
        alt = multilaterate(p, r, sigma_m=sigma_m, x0_W_m=mirrored, max_iterations=max_iterations,
                            max_residual_m=max_residual_m)
        if alt.pos_W_m[2] >= z_min_m and alt.residual_rms_m <= max(float(np.sqrt(np.mean(res**2))),
                                                                   1e-3) * 1.5:
            return alt
    rms = float(np.sqrt(np.mean(res**2)))
    ok = bool(np.isfinite(cond) and cond < 1e8 and rms <= max_residual_m and np.all(np.isfinite(x)))
    cov = sigma_m**2 * np.linalg.pinv(JtJ)
    return MultilaterationResult(x, cov, rms, it, ok)


def attitude_from_accel(accel_mean_m_s2: ArrayLike, yaw_rad: float) -> FloatArray:
    """Quaternion (w, x, y, z) of R_WB from the mean specific force at rest and a yaw.

    At rest the accelerometer measures f_B = R⁻¹(0, 0, ‖g‖) = ‖g‖(−sin θ, sin φ cos θ, cos φ cos θ) for
    R = Rz(ψ) Ry(θ) Rx(φ), so φ = atan2(f_y, f_z) and θ = atan2(−f_x, √(f_y² + f_z²)).
    """
    f = np.asarray(accel_mean_m_s2, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)) or np.linalg.norm(f) < 1e-6:
        raise ValueError(f"attitude_from_accel: expected a finite non-zero specific force (3,), got {f!r}")
    roll = math.atan2(f[1], f[2])
    pitch = math.atan2(-f[0], math.hypot(f[1], f[2]))
    return np.array(quat_from_euler_zyx(roll, pitch, yaw_rad))


def initial_state(pos_W_m: ArrayLike, pos_cov_m2: ArrayLike, q_WB: ArrayLike, *, init: InitParams,
                  params: EkfParams, tilt_std_rad: float, vel_B_m_s: ArrayLike = (0.0, 0.0, 0.0),
                  vel_std_m_s: float | None = None, yaw_std_rad: float | None = None) -> EkfState:
    """Assemble x̂(0) = (x, ρ, 0), R_ref(0) and P0 = blockdiag(Σ_x, σ_v² I, R̂ᵀ diag(σ_t², σ_t², σ_ψ²) R̂).

    `pos_cov_m2` is floored at `init.pos_std_floor_m`² on its diagonal.
    """
    pos_cov = np.array(pos_cov_m2, dtype=float)
    floor = init.pos_std_floor_m**2
    pos_cov = 0.5 * (pos_cov + pos_cov.T) + np.diag(np.maximum(floor - np.diag(pos_cov), 0.0))
    q = np.asarray(q_WB, dtype=float)
    q = q / np.linalg.norm(q)
    R = quat_to_matrix(q)
    s_t = max(tilt_std_rad, init.tilt_std_floor_rad)
    s_y = init.yaw_prior_std_rad if yaw_std_rad is None else yaw_std_rad
    s_v = init.vel_std_m_s if vel_std_m_s is None else vel_std_m_s
    P = np.zeros((9, 9))
    P[0:3, 0:3] = pos_cov
    P[3:6, 3:6] = np.eye(3) * s_v**2
    P[6:9, 6:9] = R.T @ np.diag([s_t**2, s_t**2, s_y**2]) @ R
    np.fill_diagonal(P, np.maximum(np.diag(P), params.min_var))
    return make_state(np.asarray(pos_W_m, dtype=float), np.asarray(vel_B_m_s, dtype=float), q, P)
