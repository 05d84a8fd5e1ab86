"""Time-parametrised reference trajectories handed to the flight shell.

A :class:`Trajectory` has a ``duration_s`` and is sampled at times relative to its own start:
``sample(t_s) -> (position, velocity, acceleration)`` in the world frame W (ENU, z up; m, m/s, m/s^2).
Times are clamped to ``[0, duration_s]``: before the start it returns the start state, after the end the end
state (for rest-to-rest moves that is the hover at the goal). ``jerk`` is zero outside ``[0, duration_s]``.
The inputs follow from the flat outputs: thrust ``f = ||a - g||`` (1.9) and body rates with ``omega_3 = 0``
(1.12), see :meth:`Trajectory.thrust` and :meth:`Trajectory.body_rates`.

Implementations: :class:`PrimitiveTrajectory` ([P1] primitive), :class:`SequenceTrajectory` (segments one
after the other, e.g. rest-to-rest legs of a rectangle), :class:`HoldTrajectory` (a fixed point) and
``InterceptionTrajectory`` in :mod:`companion.trajectory.interception_mpc` ([P2]).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.trajectory.feasibility import InputFeasibility
from companion.trajectory.limits import GRAVITY_W
from companion.trajectory.motion_primitive import MotionPrimitive

__all__ = ["HoldTrajectory", "PrimitiveTrajectory", "SequenceTrajectory", "Trajectory"]

FArr = NDArray[np.float64]
State = tuple[FArr, FArr, FArr]


class Trajectory(ABC):
    """A reference trajectory in W over ``[0, duration_s]`` (see the module docstring for conventions)."""

    #: gravity vector the inputs are computed with, m/s^2, frame W
    gravity: FArr = GRAVITY_W

    @property
    @abstractmethod
    def duration_s(self) -> float:
        """Duration, s."""

    @abstractmethod
    def sample(self, t_s: ArrayLike) -> State:
        """``(position m, velocity m/s, acceleration m/s^2)`` at ``t_s`` (float -> (3,), (M,) -> (M, 3))."""

    @abstractmethod
    def jerk(self, t_s: ArrayLike) -> FArr:
        """Jerk, m/s^3, same shapes as :meth:`sample`."""

    def thrust(self, t_s: ArrayLike) -> FArr:
        """Mass-normalised thrust ``||a - g||`` (1.9), m/s^2, shape () or (M,)."""
        _, _, a = self.sample(t_s)
        return np.asarray(np.linalg.norm(a - self.gravity, axis=-1))

    def body_rates(self, t_s: ArrayLike) -> FArr:
        """Body rates with ``omega_3 = 0`` expressed in W, ``n x j / f`` (1.12), rad/s."""
        _, _, a = self.sample(t_s)
        u = a - self.gravity
        return np.cross(u, self.jerk(t_s)) / np.sum(u * u, axis=-1, keepdims=True)

    @property
    def start_state(self) -> State:
        """State at ``t = 0``."""
        return self.sample(0.0)

    @property
    def end_state(self) -> State:
        """State at ``t = duration_s``."""
        return self.sample(self.duration_s)


class PrimitiveTrajectory(Trajectory):
    """A [P1] :class:`~companion.trajectory.MotionPrimitive` as a :class:`Trajectory`.

    Parameters
    ----------
    primitive : MotionPrimitive
    input_feasibility : InputFeasibility or None
        The verdict of the input test if one was run (planners set it).
    """

    def __init__(self, primitive: MotionPrimitive, input_feasibility: InputFeasibility | None = None) -> None:
        self.primitive = primitive
        self.gravity = primitive.gravity
        self.input_feasibility = input_feasibility

    @property
    def duration_s(self) -> float:
        return self.primitive.duration_s

    def _clamp(self, t_s: ArrayLike) -> FArr:
        return np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.primitive.duration_s)

    def sample(self, t_s: ArrayLike) -> State:
        return self.primitive.sample(self._clamp(t_s))

    def jerk(self, t_s: ArrayLike) -> FArr:
        t = np.asarray(t_s, dtype=np.float64)
        inside = ((t >= 0.0) & (t <= self.primitive.duration_s))[..., None]
        return np.where(inside, self.primitive.jerk(self._clamp(t)), 0.0)

    @property
    def cost(self) -> float:
        """``J_Sigma`` (1.16) of the primitive, m^2/s^6."""
        return self.primitive.cost

    def __repr__(self) -> str:
        verdict = self.input_feasibility
        return f"PrimitiveTrajectory(duration_s={self.duration_s:.4f}, input_feasibility={verdict})"


class HoldTrajectory(Trajectory):
    """Rest at ``position`` for ``duration_s`` (``>= 0``); zero velocity, acceleration and jerk."""

    def __init__(self, position: ArrayLike, duration_s: float = 0.0, gravity: ArrayLike = GRAVITY_W) -> None:
        p = np.array(position, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position must be a finite array of shape (3,), got {position!r}")
        if not duration_s >= 0.0:
            raise ValueError(f"duration_s must be >= 0 s, got {duration_s}")
        self._p = p
        self._T = float(duration_s)
        self.gravity = np.array(gravity, dtype=np.float64)

    @property
    def duration_s(self) -> float:
        return self._T

    def sample(self, t_s: ArrayLike) -> State:
        shape = np.shape(t_s) + (3,)
        p = np.broadcast_to(self._p, shape).copy()
        return p, np.zeros(shape), np.zeros(shape)

    def jerk(self, t_s: ArrayLike) -> FArr:
        return np.zeros(np.shape(t_s) + (3,))


class SequenceTrajectory(Trajectory):
    """Segments flown one after the other; segment ``i`` starts at ``start_times_s[i]``.

    Parameters
    ----------
    segments : sequence of Trajectory
        At least one. Consecutive segments should join (end state of one = start state of the next);
        this is checked to 1e-6.
    """

    def __init__(self, segments: Sequence[Trajectory]) -> None:
        if not segments:
            raise ValueError("a SequenceTrajectory needs at least one segment")
        for i in range(len(segments) - 1):
            e = segments[i].end_state
            s = segments[i + 1].start_state
            for name, x, y in zip(("position", "velocity", "acceleration"), e, s, strict=True):
                if not np.allclose(x, y, rtol=0.0, atol=1e-6):
                    raise ValueError(f"segment {i} ends at {name} {x} but segment {i + 1} starts at {y}")
        self.segments = tuple(segments)
        self.gravity = np.array(segments[0].gravity, dtype=np.float64)
        durations = np.array([seg.duration_s for seg in self.segments])
        self.start_times_s = np.concatenate(([0.0], np.cumsum(durations)[:-1]))
        self._T = float(np.sum(durations))

    @property
    def duration_s(self) -> float:
        return self._T

    def _split(self, t_s: ArrayLike) -> tuple[NDArray[np.intp], FArr]:
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=np.float64)), 0.0, self._T)
        i = np.clip(np.searchsorted(self.start_times_s, t, side="right") - 1, 0, len(self.segments) - 1)
        return i, t - self.start_times_s[i]

    def sample(self, t_s: ArrayLike) -> State:
        i, tau = self._split(t_s)
        out = [np.empty((tau.size, 3)) for _ in range(3)]
        for k in np.unique(i):
            sel = i == k
            for o, v in zip(out, self.segments[k].sample(tau[sel]), strict=True):
                o[sel] = v
        if np.ndim(t_s) == 0:
            return out[0][0], out[1][0], out[2][0]
        return out[0], out[1], out[2]

    def jerk(self, t_s: ArrayLike) -> FArr:
        t = np.asarray(t_s, dtype=np.float64)
        i, tau = self._split(t)
        out = np.empty((tau.size, 3))
        for k in np.unique(i):
            sel = i == k
            out[sel] = self.segments[k].jerk(tau[sel])
        inside = ((np.atleast_1d(t) >= 0.0) & (np.atleast_1d(t) <= self._T))[:, None]
        out = np.where(inside, out, 0.0)
        return out[0] if t.ndim == 0 else out
