"""The precomputed failure tables: committed data is fresh, feasibility flags, the supervisor's default."""

from __future__ import annotations

import numpy as np
import pytest

from companion.failsafe import hover_table_data
from companion.failsafe.hover_solution import solve_hover
from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import SupervisorParams, hummingbird
from companion.failsafe.tables import (
    _stored_solutions,
    build_failure_case,
    failure_sets,
    failure_table,
    feasible_failure_sets,
    spin_up_set,
)


def test_the_table_covers_every_failure_set_leaving_a_propeller() -> None:
    assert len(failure_sets(4)) == 15
    assert set(failure_table()) == set(failure_sets(4))
    assert hover_table_data.PARAMS_REPR == repr(hummingbird())


@pytest.mark.parametrize("failed", [(), (3,), (1, 3), (2, 3), (1, 2, 3), (0, 1)])
def test_committed_hover_solutions_are_fresh(failed: tuple[int, ...]) -> None:
    # Regenerate with: .venv/bin/python -m companion.failsafe.regenerate_tables >
    # companion/failsafe/hover_table_data.py
    stored = failure_table()[frozenset(failed)].solution
    fresh = solve_hover(Multicopter.from_params(hummingbird(), failed))
    assert fresh.power_W == pytest.approx(stored.power_W, rel=1e-6)
    assert fresh.body_rate_rad_s == pytest.approx(stored.body_rate_rad_s, abs=1e-4)
    assert fresh.air_speed_rad_s == pytest.approx(stored.air_speed_rad_s, abs=1e-3)


def test_the_stored_solutions_satisfy_the_hover_constraints() -> None:
    for failed, case in failure_table().items():
        assert case.solution.residual < 1e-9, failed


def test_only_single_and_opposing_failures_are_flyable_on_the_platform() -> None:
    feasible = feasible_failure_sets()
    assert feasible == frozenset({frozenset({i}) for i in range(4)} | {frozenset({0, 2}), frozenset({1, 3})})
    assert (
        SupervisorParams().relaxed_hover_cases == feasible
    )  # the supervisor's default agrees with the table
    for failed, case in failure_table().items():
        thrust = case.solution.thrust_N[list(case.solution.vehicle.active)]
        assert case.solution.infeasible_on_platform == bool(np.any(thrust > 3.8) or np.any(thrust < 0.2)), (
            failed
        )


def test_spin_up_flies_the_opposing_pair_after_a_single_failure() -> None:
    table = failure_table()
    assert spin_up_set(table, frozenset({3})) == frozenset({1, 3})
    assert spin_up_set(table, frozenset({0})) == frozenset({0, 2})
    assert spin_up_set(table, frozenset({1, 3})) == frozenset({1, 3})  # already untilted
    assert spin_up_set(table, frozenset({2, 3})) == frozenset({2, 3})  # no flyable untilted superset


def test_the_committed_data_is_used_only_for_the_airframe_it_was_made_for() -> None:
    heavier = hummingbird().with_changes(mass_kg=0.55)
    assert _stored_solutions(hummingbird()) is not None
    assert _stored_solutions(heavier) is None  # failure_table(heavier) solves instead (slow, once)
    case = build_failure_case(solve_hover(Multicopter.from_params(heavier, (1, 3)), n_random=2))
    s_bar = np.sqrt(0.55 * 9.81 / (2 * 6.41e-6))  # (3.61)
    assert np.abs(case.solution.air_speed_rad_s) == pytest.approx([s_bar, s_bar], rel=1e-6)
    assert case.hurwitz and case.controllable_dim == 4
