"""Trajectory generation pure core: [P1] motion primitives and the [P2] interception MPC.

Pure: numpy, scipy, the standard library and the QP solver (Clarabel) only; no I/O, no clocks, no global
state. World frame W is ENU (z up), gravity ``(0, 0, -9.81)`` m/s^2, SI units. See ``README.md`` in this
package for the contract and ``docs/trajectory.md`` for design notes and measured figures.

Entry points for the runtime
----------------------------
- :func:`plan_rest_to_rest` ``(p0, p1, limits) -> Trajectory``: goto move with the shortest
  guaranteed-feasible duration (1.52); :func:`plan_waypoints` chains such legs (rectangles).
- :class:`Trajectory`: ``duration_s``, ``sample(t) -> (pos, vel, acc)``, ``jerk``, ``thrust``, ``body_rates``.

[P1] building blocks
--------------------
- :func:`generate_primitive`, :class:`MotionPrimitive` (any end-state case), cost (1.26), evaluation.
- :func:`check_input_feasibility` -> :class:`InputFeasibility`; :func:`check_plane`, :func:`check_box`,
  :func:`check_affine`, :func:`plane_minimum`, :func:`section_bounds`.
- :func:`guaranteed_durations`, :func:`shortest_guaranteed_duration`, :func:`shortest_tested_duration`,
  :func:`rest_to_rest_extrema`.
- Batched twins: :func:`generate_batch` -> :class:`PrimitiveBatch`, :func:`check_input_feasibility_batch`,
  :func:`check_plane_batch`, :func:`check_box_batch`, :func:`check_affine_batch`, :func:`plane_minimum_batch`.
- :func:`select_best` over a :class:`GoalSet` (e.g. :func:`catch_goal_set`), Sec. 9.

[P2]
----
- :func:`conservative_boxes` -> :class:`AxisBox`, :func:`solve_axis`, :func:`solve_interception`,
  :func:`minimum_duration_interception` -> :class:`InterceptionResult`, :func:`check_guarantee`.
"""

from companion.trajectory.batch import (
    PrimitiveBatch,
    check_affine_batch,
    check_box_batch,
    check_input_feasibility_batch,
    check_plane_batch,
    generate_batch,
    plane_minimum_batch,
)
from companion.trajectory.feasibility import (
    DEFAULT_DTAU_S,
    InputFeasibility,
    SectionBounds,
    check_affine,
    check_box,
    check_input_feasibility,
    check_plane,
    plane_minimum,
    section_bounds,
)
from companion.trajectory.guarantees import (
    GuaranteedDurations,
    RestToRestExtrema,
    guaranteed_durations,
    rest_to_rest_extrema,
    shortest_guaranteed_duration,
    shortest_tested_duration,
)
from companion.trajectory.interception_mpc import (
    AxisBox,
    AxisSolution,
    GuaranteeReport,
    InterceptionResult,
    InterceptionTrajectory,
    QPStatus,
    check_guarantee,
    conservative_boxes,
    equal_split_acceleration,
    minimum_duration_interception,
    solve_axis,
    solve_interception,
)
from companion.trajectory.limits import GRAVITY_M_S2, GRAVITY_W, InputLimits
from companion.trajectory.motion_primitive import EndCase, MotionPrimitive, generate_primitive
from companion.trajectory.planner import plan_rest_to_rest, plan_waypoints
from companion.trajectory.sampler import (
    FramedTrajectory,
    GoalSet,
    Plane,
    Selection,
    box_planes,
    catch_goal_set,
    catch_times,
    select_best,
)
from companion.trajectory.trajectories import (
    HoldTrajectory,
    PrimitiveTrajectory,
    SequenceTrajectory,
    Trajectory,
)

__all__ = [
    "DEFAULT_DTAU_S",
    "GRAVITY_M_S2",
    "GRAVITY_W",
    "AxisBox",
    "AxisSolution",
    "EndCase",
    "FramedTrajectory",
    "GoalSet",
    "GuaranteeReport",
    "GuaranteedDurations",
    "HoldTrajectory",
    "InputFeasibility",
    "InputLimits",
    "InterceptionResult",
    "InterceptionTrajectory",
    "MotionPrimitive",
    "Plane",
    "PrimitiveBatch",
    "PrimitiveTrajectory",
    "QPStatus",
    "RestToRestExtrema",
    "SectionBounds",
    "Selection",
    "SequenceTrajectory",
    "Trajectory",
    "box_planes",
    "catch_goal_set",
    "catch_times",
    "check_affine",
    "check_affine_batch",
    "check_box",
    "check_box_batch",
    "check_guarantee",
    "check_input_feasibility",
    "check_input_feasibility_batch",
    "check_plane",
    "check_plane_batch",
    "conservative_boxes",
    "equal_split_acceleration",
    "generate_batch",
    "generate_primitive",
    "guaranteed_durations",
    "minimum_duration_interception",
    "plane_minimum_batch",
    "plan_rest_to_rest",
    "plan_waypoints",
    "plane_minimum",
    "rest_to_rest_extrema",
    "section_bounds",
    "select_best",
    "shortest_guaranteed_duration",
    "shortest_tested_duration",
    "solve_axis",
    "solve_interception",
]
