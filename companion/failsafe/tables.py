"""Precomputed relaxed-hover failure cases: hover solution, linearisation and LQR gain per failed set.

The thesis recommends storing the hover solutions and gains per failure case and computing them offline (spec
§8).
The minimum-power hover solutions are the expensive part (≈ 15 s of SLSQP multi-starts for the 15 quadrocopter
cases), so for the default airframe they are **committed** in :mod:`companion.failsafe.hover_table_data`,
generated
by one command::

    .venv/bin/python -m companion.failsafe.regenerate_tables > companion/failsafe/hover_table_data.py

The linearisation and the LQR gain are cheap (milliseconds) and are recomputed from the stored solution when
the
table is built. :func:`failure_table` caches its result per ``(params, control)``; any other airframe is
solved on
first use. ``tests/companion/failsafe/test_failsafe_tables.py`` checks that the committed data is fresh.

References
----------
[P3] §5.2–§5.3, L6280–L6467; spec/failsafe.md §2.4, §3.7, §8.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.hover_solution import HoverSolution, hover_solution_from_state, solve_hover
from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import MulticopterParams, RelaxedHoverParams, hummingbird
from companion.failsafe.reduced_attitude import (
    ReducedAttitudeModel,
    controllable_subspace_dim,
    linearise,
    lqr_gain,
    uncontrollable_eigenvalues,
)

__all__ = [
    "FailureCase",
    "build_failure_case",
    "failure_sets",
    "failure_table",
    "feasible_failure_sets",
    "render_table_module",
    "spin_up_set",
]


@dataclass(frozen=True, eq=False)
class FailureCase:
    """Everything the relaxed-hover controller needs for one set of failed propellers.

    Attributes
    ----------
    solution : HoverSolution — the minimum-power hover solution (spec §2.3).
    model : ReducedAttitudeModel — (3.27) about it.
    gain : ndarray, shape (m, 5) — LQR gain, u = −K ξ (spec §3.7).
    weights : ndarray, shape (5,) — the diagonal of Q used.
    closed_loop_eigenvalues : ndarray, shape (5,) — eig(A − BK).
    controllable_dim : int — dimension of the controllable subspace of (A, B) (5 = controllable).
    """

    solution: HoverSolution
    model: ReducedAttitudeModel
    gain: NDArray[np.float64]
    weights: NDArray[np.float64]
    closed_loop_eigenvalues: NDArray[np.complex128]
    controllable_dim: int

    @property
    def failed(self) -> frozenset[int]:
        return self.solution.failed

    @property
    def stabilisable(self) -> bool:
        """Every uncontrollable mode is asymptotically stable (L6457–L6467)."""
        unc = uncontrollable_eigenvalues(self.model.A, self.model.B)
        return bool(np.all(unc.real < 0))

    @property
    def hurwitz(self) -> bool:
        return bool(np.all(self.closed_loop_eigenvalues.real < 0))

    @property
    def feasible_on_platform(self) -> bool:
        return not self.solution.infeasible_on_platform


def failure_sets(n_rotors: int = 4) -> list[frozenset[int]]:
    """All failed-propeller sets that leave at least one propeller, ordered by size (0-based indices)."""
    return [frozenset(c) for k in range(n_rotors) for c in itertools.combinations(range(n_rotors), k)]


def build_failure_case(solution: HoverSolution, control: RelaxedHoverParams | None = None) -> FailureCase:
    """Linearise about ``solution`` and design the LQR with Q = diag(q_η, q_η, q_ω, q_ω, q_ω), R = r I (§3.7).

    When the solution does not spin (w̄ = 0, the conventional hover) the yaw-rate mode is marginal with zero
    weight, so ``control.q_yaw_rate_nominal`` is put on α3 in that case only [D].
    """
    control = control or RelaxedHoverParams()
    model = linearise(solution, control.linearisation_step)
    weights = np.array([control.q_eta, control.q_eta, control.q_rate, control.q_rate, control.q_rate])
    if abs(model.spin_rate_rad_s) < 1e-6:
        weights[4] = max(weights[4], control.q_yaw_rate_nominal)
    r = control.r_input_1_N2 * np.eye(model.n_inputs)
    gain = lqr_gain(model.A, model.B, np.diag(weights), r)
    return FailureCase(
        solution=solution,
        model=model,
        gain=gain,
        weights=weights,
        closed_loop_eigenvalues=np.linalg.eigvals(model.A - model.B @ gain),
        controllable_dim=controllable_subspace_dim(model.A, model.B),
    )


def _stored_solutions(params: MulticopterParams) -> dict[frozenset[int], HoverSolution] | None:
    from companion.failsafe import hover_table_data as data

    if data.PARAMS_REPR != repr(params):
        return None
    out = {}
    for failed, (s, w) in data.CASES.items():
        v = Multicopter.from_params(params, failed)
        sol = hover_solution_from_state(v, np.array(s), np.array(w))
        if sol.residual > 1e-6:  # stale or corrupted data: solve instead
            return None
        out[frozenset(failed)] = sol
    return out


def _solve_all(params: MulticopterParams) -> dict[frozenset[int], HoverSolution]:
    return {
        failed: solve_hover(Multicopter.from_params(params, failed))
        for failed in failure_sets(params.n_rotors)
    }


@lru_cache(maxsize=8)
def failure_table(
    params: MulticopterParams | None = None, control: RelaxedHoverParams | None = None
) -> dict[frozenset[int], FailureCase]:
    """The failure cases of ``params`` (default: the Hummingbird) keyed by the failed set (0-based).

    Uses the committed hover solutions when ``params`` is the default airframe, otherwise solves (slow, once).
    """
    params = params or hummingbird()
    control = control or RelaxedHoverParams()
    solutions = _stored_solutions(params) or _solve_all(params)
    return {failed: build_failure_case(sol, control) for failed, sol in solutions.items()}


def feasible_failure_sets(
    params: MulticopterParams | None = None, control: RelaxedHoverParams | None = None
) -> frozenset[frozenset[int]]:
    """Failed sets (excluding no failure) whose hover solution is flyable on the platform and stabilisable."""
    table = failure_table(params, control)
    return frozenset(
        f
        for f, case in table.items()
        if f and case.feasible_on_platform and case.stabilisable and case.hurwitz
    )


def spin_up_set(
    table: dict[frozenset[int], FailureCase], failed: frozenset[int], max_tilt_rad: float = 1e-3
) -> frozenset[int]:
    """The failed set to fly while spinning up after losing ``failed`` [D].

    ``failed`` itself if its hover solution is untilted (n = z_B); otherwise the smallest superset in
    ``table`` whose
    solution is untilted, flyable on the platform and Hurwitz under the LQR (a single failure of the
    quadrocopter:
    also stop the opposite propeller, the p̄ = q̄ = 0 choice of L6762–L6768). Falls back to ``failed``.
    """
    case = table[failed]
    if case.solution.tilt_rad <= max_tilt_rad:
        return failed
    supersets = [
        f
        for f, c in table.items()
        if failed < f and c.solution.tilt_rad <= max_tilt_rad and c.feasible_on_platform and c.hurwitz
    ]
    return min(supersets, key=lambda f: (len(f), sorted(f))) if supersets else failed


def render_table_module(params: MulticopterParams | None = None) -> str:
    """Source text of :mod:`companion.failsafe.hover_table_data` for ``params`` (solves every case)."""
    params = params or hummingbird()
    solutions = _solve_all(params)
    lines = [
        '"""Committed minimum-power hover solutions (generated; do not edit).',
        "",
        "Regenerate with:",
        "    .venv/bin/python -m companion.failsafe.regenerate_tables \\",
        "        > companion/failsafe/hover_table_data.py",
        "Keys: failed propellers (0-based). Values: (air-relative speeds s_i of the working propellers,",
        "rad/s; body rate (p, q, r), rad/s). Freshness: tests/companion/failsafe/test_failsafe_tables.py.",
        '"""',
        "",
        "PARAMS_REPR = (",
    ]
    text = repr(params)
    while text:
        cut = len(text) if len(text) <= 100 else text.rfind(" ", 0, 100) + 1
        lines.append(f"    {text[:cut]!r}")
        text = text[cut:]
    lines += [
        ")",
        "",
        "CASES: dict[tuple[int, ...], tuple[tuple[float, ...], tuple[float, float, float]]] = {",
    ]
    for failed, sol in solutions.items():
        s = tuple(float(x) for x in sol.air_speed_rad_s)
        w = tuple(float(x) for x in sol.body_rate_rad_s)
        lines += [f"    {tuple(sorted(failed))!r}: (", f"        {s!r},", f"        {w!r},", "    ),"]
    lines.append("}")
    return "\n".join(lines) + "\n"
