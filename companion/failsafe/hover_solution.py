"""Relaxed hover solutions of [P3] §3 for any set of failed propellers.

A relaxed hover keeps the body rates and propeller speeds constant in the body frame while the average
acceleration is zero ((3.9)–(3.19)). There are ``N_p + 6`` unknowns and 7 constraints; the ``N_p − 1`` free
degrees of freedom are fixed by **minimum mechanical power** ([P3] §5.2).

Formulation (implementation-grade reconstruction, [P3] §3.1): the unknowns are the signed air-relative
speeds ``s_i`` of the working propellers, the body-fixed unit thrust direction ``n = (n_x, n_y, sqrt(1 − n_x²
− n_y²))`` and the spin rate ``w`` about it, ``ω̄ = w n`` (so ``n ∥ ω̄`` with ``n·z_B > 0``, [P3] §4.1). The
constraints are

- (3.15) ``Σ f̄_i · n_z = m‖g‖`` (the average thrust carries the weight; well defined at ``w → 0``), and
- (3.17) ``ω̇(f̄, ω̄) = 0`` from (3.3).

For ``N_p ≥ 2`` the mechanical power (3.7) is minimised with SLSQP from several starting points; for ``N_p =
1`` the system is square and is solved by least squares. Of all converged local solutions the one with least
power wins; a mirror solution with equal power (the adjacent failure, [P3] (3.43)–(3.46)) is broken in favour of the
larger speed on the lowest-numbered working propeller (the thesis' "|Ω1| > |Ω2|", [P3] §5.2).

References
----------
[P3] (3.9)–(3.19), (3.31)–(3.50), §3–§5.2; decisions in ``docs/failsafe.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.multicopter import Z_AXIS, Multicopter

__all__ = [
    "HoverGuess",
    "HoverSolution",
    "circle_radius_m",
    "conventional_hover",
    "default_guesses",
    "hover_solution_from_state",
    "minimal_rotation_to_z",
    "solve_hover",
    "solve_hover_branches",
]

_S_REF = 500.0  # rad/s, scaling of the speeds in the optimiser
_W_REF = 20.0  # rad/s, scaling of the spin rate
_RESIDUAL_TOL = 1e-7


@dataclass(frozen=True, slots=True)
class HoverGuess:
    """A starting point: air-relative speeds (rad/s, signed, one per working propeller), body rate (rad/s)."""

    air_speed_rad_s: tuple[float, ...]
    body_rate_rad_s: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class HoverSolution:
    """One relaxed hover solution (all vectors in the body frame B).

    Attributes
    ----------
    vehicle : Multicopter — the vehicle it belongs to (failed propellers removed).
    air_speed_rad_s : ndarray, shape (N,) — s̄_i = Ω̄_i + r̄, signed, working propellers only.
    body_rate_rad_s : ndarray, shape (3,) — ω̄ = (p̄, q̄, r̄).
    thrust_N : ndarray, shape (R,) — f̄_i over all airframe rotors (0 for failed ones).
    rotor_speed_rad_s : ndarray, shape (R,) — body-relative Ω̄_i, signed, all rotors (0 for failed).
    power_W : float — P̄_Σ (3.7).
    thrust_direction_B : ndarray, shape (3,) — n, unit, parallel to ω̄, n·z_B > 0.
    residual : float — norm of the hover constraints at the solution.
    """

    vehicle: Multicopter
    air_speed_rad_s: NDArray[np.float64]
    body_rate_rad_s: NDArray[np.float64]
    thrust_N: NDArray[np.float64]
    rotor_speed_rad_s: NDArray[np.float64]
    power_W: float
    thrust_direction_B: NDArray[np.float64]
    residual: float

    @property
    def failed(self) -> frozenset[int]:
        return self.vehicle.failed

    @property
    def rotor_speed_table_rad_s(self) -> NDArray[np.float64]:
        """The thesis' sign-normalised Ω = (−Ω_P1, Ω_P2, −Ω_P3, Ω_P4) = σ_i Ω_i ([P3] §5.2), rad/s."""
        return self.vehicle.params.rotor_spin_array * self.rotor_speed_rad_s

    @property
    def total_thrust_N(self) -> float:
        return float(np.sum(self.thrust_N))

    @property
    def spin_rate_rad_s(self) -> float:
        """w̄ = n·ω̄, the spin rate about the thrust direction (signed), rad/s."""
        return float(self.thrust_direction_B @ self.body_rate_rad_s)

    @property
    def tilt_rad(self) -> float:
        """Angle between n and z_B, rad (12.4° for a single failure)."""
        return float(math.acos(min(1.0, float(self.thrust_direction_B[2]))))

    @property
    def circle_radius_m(self) -> float:
        """r̄_hvr of (3.19), m: radius of the horizontal circle the vehicle flies in hover."""
        return circle_radius_m(self.body_rate_rad_s, self.vehicle.gravity_m_s2)

    @property
    def period_s(self) -> float:
        """T_hvr = 2π/‖ω̄‖ ([P3] §3.1), s; ``inf`` for a conventional hover."""
        norm = float(np.linalg.norm(self.body_rate_rad_s))
        return math.inf if norm == 0.0 else 2.0 * math.pi / norm

    @property
    def initial_attitude(self) -> NDArray[np.float64]:
        """A C_EB(0) with C_EB(0) n = (0, 0, 1) ([P3] §3.1 step 5): the minimal rotation."""
        return minimal_rotation_to_z(self.thrust_direction_B)

    @property
    def infeasible_on_platform(self) -> bool:
        """A working propeller's thrust lies outside the platform's static range ([P3] §5.1, §5.2)."""
        p = self.vehicle.params
        f = self.thrust_N[list(self.vehicle.active)]
        return bool(np.any(f > p.thrust_max_N) or np.any(f < p.thrust_min_N))

    def summary(self) -> dict[str, object]:
        """Plain-number view for printing and tables."""
        return {
            "failed_1based": sorted(i + 1 for i in self.failed),
            "omega_table_rad_s": np.round(self.rotor_speed_table_rad_s, 1).tolist(),
            "body_rate_rad_s": np.round(self.body_rate_rad_s, 2).tolist(),
            "power_W": round(self.power_W, 2),
            "circle_radius_mm": round(1e3 * self.circle_radius_m, 1),
            "thrust_N": np.round(self.thrust_N, 2).tolist(),
            "n_B": np.round(self.thrust_direction_B, 3).tolist(),
            "infeasible_on_platform": self.infeasible_on_platform,
        }


def circle_radius_m(body_rate_rad_s: NDArray[np.float64], gravity_m_s2: float) -> float:
    """(3.19): r̄_hvr = ‖g‖/‖ω̄‖² sqrt((‖ω̄‖/(z_B·ω̄))² − 1), m (0 for ω̄ = 0 or ω̄ ∥ z_B)."""
    w = np.asarray(body_rate_rad_s, dtype=float)
    norm = float(np.linalg.norm(w))
    if norm == 0.0 or w[2] == 0.0:
        return 0.0
    return gravity_m_s2 / norm**2 * math.sqrt(max((norm / w[2]) ** 2 - 1.0, 0.0))


def minimal_rotation_to_z(n: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation C with C n = (0, 0, 1) of least angle (Rodrigues; [P3] §4.2), shape (3, 3)."""
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n)
    a = np.cross(n, Z_AXIS)
    c = float(n @ Z_AXIS)
    sa = float(np.linalg.norm(a))
    if sa < 1e-12:
        if c > 0:
            return np.eye(3)
        return np.diag([1.0, -1.0, -1.0])
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + k + k @ k * ((1.0 - c) / sa**2)


def _unpack(v: Multicopter, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    n_act = v.n_active
    s = x[:n_act] * _S_REF
    nx, ny = float(x[n_act]), float(x[n_act + 1])
    nz = math.sqrt(max(1.0 - nx * nx - ny * ny, 1e-12))
    return s, np.array([nx, ny, nz]), float(x[n_act + 2]) * _W_REF


def _constraints(v: Multicopter, x: NDArray[np.float64]) -> NDArray[np.float64]:
    s, n, w = _unpack(v, x)
    f = v.force_from_speed(s)
    weight = v.mass_kg * v.gravity_m_s2
    return np.r_[float(np.sum(f)) * n[2] - weight, 0.1 * v.angular_acceleration(f, w * n)]  # (3.15), (3.17)


def _power(v: Multicopter, x: NDArray[np.float64]) -> float:
    s, n, w = _unpack(v, x)
    return 0.1 * v.mechanical_power(s, w * n)  # (3.7)


def _pack(v: Multicopter, guess: HoverGuess) -> NDArray[np.float64]:
    w = np.asarray(guess.body_rate_rad_s, dtype=float)
    norm = float(np.linalg.norm(w))
    if norm < 1e-9:
        n, spin = Z_AXIS.copy(), 0.0
    else:
        n = w / norm * (1.0 if w[2] >= 0 else -1.0)
        spin = float(n @ w)
    s = np.asarray(guess.air_speed_rad_s, dtype=float)
    if s.shape != (v.n_active,):
        raise ValueError(f"guess has {s.shape[0]} speeds, the vehicle has {v.n_active} working propellers")
    return np.r_[s / _S_REF, n[0], n[1], spin / _W_REF]


def hover_solution_from_state(
    v: Multicopter, air_speed_rad_s: NDArray[np.float64], body_rate_rad_s: NDArray[np.float64]
) -> HoverSolution:
    """Build a :class:`HoverSolution` (derived quantities, residual) from speeds and body rates."""
    s = np.asarray(air_speed_rad_s, dtype=float)
    w = np.asarray(body_rate_rad_s, dtype=float)
    f = v.force_from_speed(s)
    norm = float(np.linalg.norm(w))
    n = Z_AXIS.copy() if norm < 1e-12 else w / norm * (1.0 if w[2] >= 0 else -1.0)
    g = v.gravity_m_s2
    residual = np.r_[float(np.sum(f)) * n[2] - v.mass_kg * g, v.angular_acceleration(f, w)]
    return HoverSolution(
        vehicle=v,
        air_speed_rad_s=s,
        body_rate_rad_s=w,
        thrust_N=v.full_vector(f),
        rotor_speed_rad_s=v.full_vector(s - w[2]),
        power_W=v.mechanical_power(s, w),
        thrust_direction_B=n,
        residual=float(np.linalg.norm(residual)),
    )


def _solve_from(v: Multicopter, x0: NDArray[np.float64], max_iter: int) -> HoverSolution | None:
    # imported at the first solve: a flight uses the committed tables (`companion.failsafe.hover_table_data`)
    from scipy.optimize import least_squares, minimize

    n_act = v.n_active
    if n_act == 1:
        res = least_squares(
            lambda x: _constraints(v, x), x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=max_iter
        )
        x = res.x
    else:
        bounds = [(None, None)] * n_act + [(-0.995, 0.995)] * 2 + [(None, None)]
        res = minimize(
            lambda x: _power(v, x),
            x0,
            method="SLSQP",
            constraints=[{"type": "eq", "fun": lambda x: _constraints(v, x)}],
            bounds=bounds,
            options={"maxiter": max_iter, "ftol": 1e-14},
        )
        x = res.x
    if not np.all(np.isfinite(x)) or float(np.linalg.norm(_constraints(v, x))) > _RESIDUAL_TOL:
        return None
    s, n, w = _unpack(v, x)
    sol = hover_solution_from_state(v, s, w * n)
    if sol.residual > 1e-5:
        return None
    return sol


def default_guesses(v: Multicopter, n_random: int = 16, seed: int = 0) -> list[HoverGuess]:
    """Starting points: the conventional hover, equal speeds spinning either way, and seeded random ones."""
    sigma = np.sign(v.kappa_f)
    weight = v.mass_kg * v.gravity_m_s2
    s_eq = math.sqrt(weight / (v.n_active * v.params.kappa_f_N_s2))
    guesses = [HoverGuess(tuple(sigma * s_eq), (0.0, 0.0, 0.0))]
    for spin in (20.0, -20.0):
        guesses.append(HoverGuess(tuple(sigma * s_eq * 1.3), (0.0, 0.0, spin)))
    rng = np.random.default_rng(seed)  # local, seeded: results are reproducible
    for _ in range(n_random):
        s0 = sigma * rng.uniform(300.0, 1100.0, v.n_active)
        tilt, azimuth = rng.uniform(0.0, 0.9), rng.uniform(0.0, 2.0 * math.pi)
        n = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
        w = n * rng.uniform(-40.0, 40.0)
        guesses.append(HoverGuess(tuple(s0), (float(w[0]), float(w[1]), float(w[2]))))
    return guesses


def _distinct(solutions: Iterable[HoverSolution]) -> list[HoverSolution]:
    out: list[HoverSolution] = []
    for sol in sorted(solutions, key=lambda h: h.power_W):
        if any(
            abs(sol.power_W - o.power_W) < 1e-4 * max(1.0, o.power_W)
            and np.allclose(sol.body_rate_rad_s, o.body_rate_rad_s, atol=1e-3)
            and np.allclose(sol.air_speed_rad_s, o.air_speed_rad_s, atol=1e-2)
            for o in out
        ):
            continue
        out.append(sol)
    return out


def solve_hover_branches(
    v: Multicopter,
    guesses: Sequence[HoverGuess] | None = None,
    *,
    n_random: int = 16,
    seed: int = 0,
    max_iter: int = 200,
) -> list[HoverSolution]:
    """All distinct converged local hover solutions from the starting points, sorted by power (W).

    Solutions with a working propeller producing negative thrust are discarded (a propeller does not reverse).
    """
    starts = list(guesses) if guesses is not None else default_guesses(v, n_random=n_random, seed=seed)
    found = []
    for guess in starts:
        sol = _solve_from(v, _pack(v, guess), max_iter)
        if sol is not None and np.all(sol.thrust_N[list(v.active)] > 0.0):
            found.append(sol)
    return _distinct(found)


def conventional_hover(v: Multicopter) -> HoverSolution | None:
    """The conventional hover (ω̄ = 0, z_B up, Σf = m‖g‖, zero moments; [P3] §3.1), if it exists.

    The moment and weight balance is linear in the forces; its least-squares (minimum-norm) solution is used
    and accepted when it is exact and every working propeller pushes (f > 0). For four propellers it is
    unique.
    """
    mix = np.vstack([v.moment_arm.T[:2], -v.kappa_tau / v.kappa_f, np.ones(v.n_active)])  # M_x, M_y, M_z, Σf
    rhs = np.array([0.0, 0.0, 0.0, v.mass_kg * v.gravity_m_s2])
    f, *_ = np.linalg.lstsq(mix, rhs, rcond=None)
    if float(np.linalg.norm(mix @ f - rhs)) > 1e-9 or np.any(f <= 0.0):
        return None
    sol = hover_solution_from_state(v, v.speed_from_force(f), np.zeros(3))
    return sol if sol.residual < 1e-9 else None


def _preference_key(sol: HoverSolution) -> tuple[float, ...]:
    # Among equal-power solutions (the adjacent mirror pair): the larger |s| on the lowest-numbered working
    # propeller ([P3] §5.2).
    return tuple(-abs(float(x)) for x in sol.air_speed_rad_s)


def solve_hover(
    v: Multicopter,
    guesses: Sequence[HoverGuess] | None = None,
    *,
    n_random: int = 16,
    seed: int = 0,
    max_iter: int = 200,
) -> HoverSolution:
    """The minimum-power relaxed hover solution of ``v`` ([P3] §3.1).

    Parameters
    ----------
    v : Multicopter — the vehicle with its failed propellers removed.
    guesses : sequence of HoverGuess, optional — starting points; default :func:`default_guesses`.
    n_random : int — number of seeded random starting points added to the structured ones.
    seed : int — seed of the local random generator for the starting points.
    max_iter : int — iteration limit per start.

    Raises
    ------
    ValueError — if no starting point converged to a hover solution.

    If a conventional hover exists and needs no more power than the best relaxed solution, it is returned
    (the no-failure minimum is the conventional hover, [P3] (3.31)–(3.34)).
    """
    branches = solve_hover_branches(v, guesses, n_random=n_random, seed=seed, max_iter=max_iter)
    conventional = conventional_hover(v)
    if conventional is not None and (
        not branches or conventional.power_W <= branches[0].power_W * (1 + 1e-6)
    ):
        # The relaxed optimum degenerates to ω̄ → 0 here; return the exact conventional solution instead.
        return conventional
    if not branches:
        raise ValueError(f"no relaxed hover solution found with propellers {sorted(v.failed)} removed")
    best_power = branches[0].power_W
    ties = [b for b in branches if b.power_W <= best_power * (1.0 + 1e-4)]
    return min(ties, key=_preference_key)
