"""Entry points for the companion runtime: goto moves and waypoint sequences (rest-to-rest [P1] primitives).

``plan_rest_to_rest(p0, p1, limits)`` returns a :class:`~companion.trajectory.Trajectory` from rest at ``p0``
to rest at ``p1`` with the *shortest duration guaranteed feasible* by (1.52): it needs no iteration, and
the path stays on the straight segment (1.55), so any convex flight space containing both ends is respected.
``mode="tested"`` instead takes the shortest duration on a 1 ms grid that passes the input test ([P1]
Sec. 7; about half the guaranteed duration, still provably feasible by the test). ``plan_waypoints`` chains
rest-to-rest legs (the thesis' rectangles and similar patterns).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from companion.trajectory.feasibility import DEFAULT_DTAU_S, InputFeasibility, check_input_feasibility
from companion.trajectory.guarantees import shortest_guaranteed_duration, shortest_tested_duration
from companion.trajectory.limits import GRAVITY_W, InputLimits
from companion.trajectory.motion_primitive import generate_primitive
from companion.trajectory.trajectories import (
    HoldTrajectory,
    PrimitiveTrajectory,
    SequenceTrajectory,
    Trajectory,
)

__all__ = ["plan_rest_to_rest", "plan_waypoints"]

Mode = Literal["guaranteed", "tested"]


def plan_rest_to_rest(
    p0: ArrayLike,
    p1: ArrayLike,
    limits: InputLimits,
    *,
    mode: Mode = "guaranteed",
    duration_s: float | None = None,
    dtau_s: float = DEFAULT_DTAU_S,
    gravity: ArrayLike = GRAVITY_W,
) -> Trajectory:
    """Plan a goto move from rest at ``p0`` to rest at ``p1``.

    Parameters
    ----------
    p0, p1 : array_like, shape (3,)
        Start and goal positions, m, frame W.
    limits : InputLimits
        Thrust and rate limits; ``mode="guaranteed"`` needs ``0 < f_min < |g| < f_max``.
    mode : {"guaranteed", "tested"}
        ``"guaranteed"``: ``T = max{T_fmin, T_fmax, T_wmax}`` (1.52). ``"tested"``: the shortest ``T`` on a
        1 ms grid that the input test proves feasible (Sec. 7).
    duration_s : float, optional
        Use this duration instead; the input test must then prove it feasible.
    dtau_s : float
        Minimum section length of the input test, s.
    gravity : array_like, shape (3,)
        m/s^2, frame W.

    Returns
    -------
    Trajectory
        A :class:`~companion.trajectory.PrimitiveTrajectory` (``input_feasibility`` is FEASIBLE), or a
        zero-length :class:`~companion.trajectory.HoldTrajectory` when ``p0 == p1``.

    Raises
    ------
    ValueError
        If ``duration_s`` is given and the input test does not prove it feasible, or for bad arguments.
    """
    a = np.asarray(p0, dtype=np.float64)
    b = np.asarray(p1, dtype=np.float64)
    g = np.asarray(gravity, dtype=np.float64)
    if a.shape != (3,) or b.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError(f"p0 and p1 must be finite arrays of shape (3,), got {p0!r}, {p1!r}")
    distance = float(np.linalg.norm(b - a))
    if distance == 0.0 and duration_s is None:
        return HoldTrajectory(a, 0.0, gravity=g)
    if duration_s is not None:
        T = float(duration_s)
    elif mode == "guaranteed":
        T = shortest_guaranteed_duration(distance, limits, gravity_m_s2=float(np.linalg.norm(g)))
    elif mode == "tested":
        T = shortest_tested_duration(a, b, limits, dtau_s=dtau_s, gravity=g)
    else:
        raise ValueError(f"mode must be 'guaranteed' or 'tested', got {mode!r}")
    zeros = np.zeros(3)
    prim = generate_primitive(a, zeros, zeros, T, pf=b, vf=zeros, af=zeros, gravity=g)
    verdict = check_input_feasibility(prim, limits, dtau_s=dtau_s)
    if verdict is not InputFeasibility.FEASIBLE:
        # the guaranteed duration satisfies the sufficient tests by construction; only an explicit
        # duration can get here (or a guarantee violated by rounding, which the tests would catch)
        raise ValueError(
            f"rest-to-rest move of {distance:.3f} m in {T:.4f} s is not proven feasible: {verdict.name}"
        )
    return PrimitiveTrajectory(prim, verdict)


def plan_waypoints(
    waypoints: ArrayLike,
    limits: InputLimits,
    *,
    mode: Mode = "guaranteed",
    dwell_s: float = 0.0,
    dtau_s: float = DEFAULT_DTAU_S,
    gravity: ArrayLike = GRAVITY_W,
) -> SequenceTrajectory:
    """Rest-to-rest legs through ``waypoints`` (shape (K, 3), K >= 2), stopping at each one.

    Each leg is :func:`plan_rest_to_rest`; with ``dwell_s > 0`` the vehicle hovers that long at every
    intermediate waypoint. A closed pattern (a rectangle) repeats its first corner at the end.
    """
    pts = np.asarray(waypoints, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (K, 3) with K >= 2, got {pts.shape}")
    if dwell_s < 0.0:
        raise ValueError(f"dwell_s must be >= 0 s, got {dwell_s}")
    segments: list[Trajectory] = []
    for i in range(pts.shape[0] - 1):
        if i > 0 and dwell_s > 0.0:
            segments.append(HoldTrajectory(pts[i], dwell_s, gravity=gravity))
        segments.append(
            plan_rest_to_rest(pts[i], pts[i + 1], limits, mode=mode, dtau_s=dtau_s, gravity=gravity)
        )
    return SequenceTrajectory(segments)
