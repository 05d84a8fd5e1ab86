"""Reduced-attitude linearisation (3.27) of [P3] §4.2 and its controllability tests ([P3] §4.2, [P3] §5.5).

The control frame C is fixed in the body with ``C_CB n = (0, 0, 1)`` (3.21); we take the minimal rotation [D]
([P3] §4.2), so A, B and K are reproducible. The state deviation (3.24) is::

    ξ = (η1, η2, α1, α2, α3 − w̄),   n_des^C = (η1, η2, η3),   ω^C = C_CB ω^B = (α1, α2, α3),   w̄ = n·ω̄

and the inputs follow (3.25)–(3.26): ``f_i = f̄_i + u_i`` for the first ``N_p − 1`` working propellers and the
last one takes ``−Σ u_i``, so the total thrust is constant; with one working propeller its force is the input
([P3] §5.3). ``A`` and ``B`` are **central finite differences** of the nonlinear model ([P3] §4.2; forces
are the inputs, ``Ω̇_Pi`` neglected, ``ṅ_des^E = 0``)::

    η̇ = −ω^C × η  (first two components),   α̇ = C_CB ω̇^B(f, ω^B)  with ω̇^B from (3.3)

The sign of B comes from the geometry, not from the printed (3.66) (sign erratum, [P3] §5.1).

References
----------
[P3] (3.21)–(3.27), (3.56)–(3.69), §4.2, §5.5; decisions in ``docs/failsafe.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.hover_solution import HoverSolution, minimal_rotation_to_z
from companion.failsafe.multicopter import Multicopter, cross3
from companion.failsafe.params import MulticopterParams

__all__ = [
    "ReducedAttitudeModel",
    "controllable_subspace_dim",
    "input_map",
    "linearise",
    "lqr_gain",
    "opposing_failure_simplified",
    "pbh_margin",
    "uncontrollable_eigenvalues",
]


@dataclass(frozen=True, eq=False)
class ReducedAttitudeModel:
    """The LTI reduced-attitude model (3.27) about one hover solution.

    Attributes
    ----------
    A : ndarray, shape (5, 5) — state matrix for ξ = (η1, η2, α1, α2, α3 − w̄).
    B : ndarray, shape (5, m) — input matrix, m = max(N_p − 1, 1), inputs in N.
    C_CB : ndarray, shape (3, 3) — rotation body → control frame.
    spin_rate_rad_s : float — w̄ = n·ω̄ = (C_CB ω̄)_z.
    input_map : ndarray, shape (N_p, m) — Δf = input_map @ u (3.25)–(3.26).
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C_CB: NDArray[np.float64]
    spin_rate_rad_s: float
    input_map: NDArray[np.float64]

    @property
    def n_inputs(self) -> int:
        return int(self.B.shape[1])


def input_map(n_active: int) -> NDArray[np.float64]:
    """Δf = E u: (3.25)–(3.26) for N_p ≥ 2 (E = [I; −1ᵀ]), the single force for N_p = 1. Shape (N_p, m)."""
    if n_active == 1:
        return np.ones((1, 1))
    return np.vstack([np.eye(n_active - 1), -np.ones((1, n_active - 1))])


def linearise(solution: HoverSolution, eps: float = 1e-6) -> ReducedAttitudeModel:
    """(3.27) about ``solution`` by central finite differences with step ``eps`` ([P3] §4.2)."""
    v: Multicopter = solution.vehicle
    f_bar = solution.thrust_N[list(v.active)]
    w_bar = solution.body_rate_rad_s
    c_cb = minimal_rotation_to_z(solution.thrust_direction_B)  # (3.21)
    spin = float((c_cb @ w_bar)[2])
    e_map = input_map(v.n_active)

    def model(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        eta = np.array([x[0], x[1], math.sqrt(max(1.0 - x[0] ** 2 - x[1] ** 2, 0.0))])
        w_c = x[2:5]
        f = f_bar + e_map @ u  # (3.25)-(3.26)
        eta_dot = -cross3(w_c, eta)  # (3.23) with n_des^E constant
        return np.r_[eta_dot[:2], c_cb @ v.angular_acceleration(f, c_cb.T @ w_c)]

    x0 = np.array([0.0, 0.0, 0.0, 0.0, spin])
    u0 = np.zeros(e_map.shape[1])
    a = np.column_stack([(model(x0 + d, u0) - model(x0 - d, u0)) / (2 * eps) for d in np.eye(5) * eps])
    b = np.column_stack([(model(x0, u0 + d) - model(x0, u0 - d)) / (2 * eps) for d in np.eye(u0.size) * eps])
    return ReducedAttitudeModel(A=a, B=b, C_CB=c_cb, spin_rate_rad_s=spin, input_map=e_map)


def lqr_gain(
    a: NDArray[np.float64], b: NDArray[np.float64], q: NDArray[np.float64], r: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Continuous-time LQR gain K = R⁻¹ Bᵀ P with P from the CARE ([P3] §5.3); u = −K ξ."""
    from scipy.linalg import solve_continuous_are  # imported at the first design: a flight uses committed tables

    p = solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ p)


def pbh_margin(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """min over the eigenvalues λ of A of σ_min([A − λI, B]): 0 iff (A, B) is not controllable (PBH test)."""
    n = a.shape[0]
    lam = np.linalg.eigvals(a)
    return float(min(np.linalg.svd(np.hstack([a - mu * np.eye(n), b]), compute_uv=False)[-1] for mu in lam))


def uncontrollable_eigenvalues(
    a: NDArray[np.float64], b: NDArray[np.float64], tol: float = 1e-6
) -> NDArray[np.complex128]:
    """Eigenvalues λ of A with σ_min([A − λI, B]) < tol·max(1, ‖[A B]‖) (PBH)."""
    n = a.shape[0]
    scale = max(1.0, float(np.linalg.norm(np.hstack([a, b]), 2)))
    out = [
        mu
        for mu in np.linalg.eigvals(a)
        if np.linalg.svd(np.hstack([a - mu * np.eye(n), b]), compute_uv=False)[-1] < tol * scale
    ]
    return np.array(out, dtype=complex)


def controllable_subspace_dim(a: NDArray[np.float64], b: NDArray[np.float64], tol: float = 1e-8) -> int:
    """Dimension of the controllable subspace (the rank of the controllability matrix), computed robustly.

    The raw controllability matrix of the quadrocopter is badly scaled (σ_min/σ_max ≈ 1e−5 although it is
    controllable, [P3] §5.5), so the Krylov subspace is built with orthonormalisation at every step: a new
    direction counts when its component outside the current basis exceeds ``tol`` relative to ‖A‖ (or 1).
    """
    n = a.shape[0]
    scale = max(1.0, float(np.linalg.norm(a, 2)))
    basis = np.zeros((n, 0))
    frontier = [
        b[:, j] / max(float(np.linalg.norm(b[:, j])), 1e-300)
        for j in range(b.shape[1])
        if np.linalg.norm(b[:, j]) > 0
    ]
    rel = [1.0] * len(frontier)
    while frontier:
        new = []
        for vec, ref in zip(frontier, rel, strict=True):
            resid = vec - basis @ (basis.T @ vec)
            resid = resid - basis @ (basis.T @ resid)
            norm = float(np.linalg.norm(resid))
            if norm > tol * ref and basis.shape[1] < n:
                basis = np.column_stack([basis, resid / norm])
                new.append(resid / norm)
        frontier = [a @ x / scale for x in new]
        rel = [max(float(np.linalg.norm(f)), 1e-300) for f in frontier]
        frontier = [f / r for f, r in zip(frontier, rel, strict=True)]
        rel = [1.0] * len(frontier)
    return int(basis.shape[1])


@dataclass(frozen=True, slots=True)
class SimplifiedOpposingModel:
    """The closed-form special case (3.56)–(3.66): two opposing propellers failed, equal speeds, C = B.

    Attributes
    ----------
    spin_rate_rad_s : float — r̄ of (3.60).
    air_speed_rad_s : float — |Ω̄1| = sqrt(m‖g‖/(2κ_f)) of (3.61) (under ‖ω‖ ≪ Ω, air- and body-relative
        agree).
    a11, a33, a12 : float — (3.62)–(3.64).
    b : float — q̇ gain of u = (f_P1 − f_P3)/2; magnitude 2l/I_xx (3.66), sign from the geometry (−).
    """

    spin_rate_rad_s: float
    air_speed_rad_s: float
    a11: float
    a33: float
    a12: float
    b: float

    def matrices(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(A, B) of (3.27) with (3.62)–(3.66), shape (5, 5) and (5, 1)."""
        w = self.spin_rate_rad_s
        a = np.array(
            [
                [0.0, w, 0.0, -1.0, 0.0],
                [-w, 0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, self.a11, self.a12, 0.0],
                [0.0, 0.0, -self.a12, self.a11, 0.0],
                [0.0, 0.0, 0.0, 0.0, self.a33],
            ]
        )
        return a, np.array([[0.0], [0.0], [0.0], [self.b], [0.0]])

    def reduced_matrices(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The 4-state, 1-input system without the uncontrollable, stable yaw rate ([P3] §5.5)."""
        a, b = self.matrices()
        return a[:4, :4], b[:4]


def opposing_failure_simplified(params: MulticopterParams) -> SimplifiedOpposingModel:
    """(3.60)–(3.66) for ``params``; assumes I_B = diag(I_xx, I_xx, I_zz), diagonal K_d ((3.51)–(3.55))."""
    inertia, drag = params.inertia_array, params.rot_drag_array
    i_xx, i_zz = float(inertia[0, 0]), float(inertia[2, 2])
    kd_xx, kd_zz = float(drag[0, 0]), float(drag[2, 2])
    kf, kt, ipzz = params.kappa_f_N_s2, params.kappa_tau_N_m_s2, params.rotor_inertia_zz_kg_m2
    weight = params.mass_kg * params.gravity_m_s2
    arm = float(np.linalg.norm(params.rotor_positions_array[0]))
    r_bar = math.sqrt(kt * weight / (kf * kd_zz))  # (3.60)
    a12 = math.sqrt(2 * weight) * ipzz / (math.sqrt(kf) * i_xx) + (i_xx - i_zz) * r_bar / i_xx  # (3.64)
    return SimplifiedOpposingModel(
        spin_rate_rad_s=r_bar,
        air_speed_rad_s=math.sqrt(weight / (2 * kf)),  # (3.61)
        a11=-kd_xx * r_bar / i_xx,  # (3.62)
        a33=-2 * kd_zz * r_bar / i_zz,  # (3.63)
        a12=a12,
        b=-2 * arm / i_xx,  # (3.66), sign from the geometry: M_y = l (f3 − f1) ([P3] §5.1)
    )
