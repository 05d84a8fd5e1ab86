"""The [P3] multicopter model pieces the hover solver, the linearisation and the controller need ([P3] §2).

A failed propeller is treated as **removed**: no thrust, no reaction torque, no inertia (docs/failsafe.md). A
:class:`Multicopter` therefore holds only the working propellers, and remembers which rotor of the airframe
each one is (``active``).

Propeller model (3.4)–(3.5) on the **air-relative** speed ``s_i = Ω_i + r`` ([P3] §2.1)::

    f_i = κ_fi s_i |s_i|          τ_i = −κ_τ s_i |s_i|  (= −(κ_τ/κ_fi) f_i)        P_i = −τ_i Ω_i   (3.7)

Rotational dynamics (3.3) with the rotor inertia ``I_P = diag(0, 0, I_Pzz)`` and ``Ω̇_Pi`` neglected
([P3] §4.2)::

    I_B ω̇ = Σ (r_i × z_B) f_i + z_B Σ τ_i − ‖ω‖ K_d ω − ω × (I_B ω + z_B I_Pzz Σ s_i)

References
----------
[P3] eq. (3.3)–(3.8), §2; decisions in ``docs/failsafe.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.failsafe.params import MulticopterParams

__all__ = ["Multicopter", "Z_AXIS", "cross3"]

Z_AXIS = np.array([0.0, 0.0, 1.0])


def cross3(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a × b for 3-vectors (``np.cross`` costs ~40 µs per call at this size; this ~2 µs)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True, eq=False)
class Multicopter:
    """The working part of a multicopter (failed propellers removed). Build with :meth:`from_params`.

    Attributes
    ----------
    params : MulticopterParams — the whole airframe.
    failed : frozenset of int — 0-based indices of the removed propellers.
    active : tuple of int — 0-based airframe indices of the working propellers, in order.
    r_m : ndarray, shape (N, 3) — positions of the working propellers, m, body frame.
    kappa_f : ndarray, shape (N,) — signed κ_fi, N s²/rad².
    inertia : ndarray, shape (3, 3) — I_B, kg m². ``inertia_inv`` its inverse.
    drag : ndarray, shape (3, 3) — K_d, N m s²/rad².
    """

    params: MulticopterParams
    failed: frozenset[int]
    active: tuple[int, ...]
    r_m: NDArray[np.float64]
    kappa_f: NDArray[np.float64]
    inertia: NDArray[np.float64]
    inertia_inv: NDArray[np.float64]
    drag: NDArray[np.float64]
    moment_arm: NDArray[np.float64]

    @classmethod
    def from_params(
        cls, params: MulticopterParams, failed: frozenset[int] | set[int] | tuple[int, ...] = ()
    ) -> Multicopter:
        """The vehicle ``params`` with the propellers in ``failed`` (0-based) removed."""
        failed_set = frozenset(int(i) for i in failed)
        if any(i < 0 or i >= params.n_rotors for i in failed_set):
            raise ValueError(f"failed propellers {sorted(failed_set)} out of range 0..{params.n_rotors - 1}")
        active = tuple(i for i in range(params.n_rotors) if i not in failed_set)
        if not active:
            raise ValueError("at least one propeller must remain")
        r = params.rotor_positions_array[list(active)]
        inertia = params.inertia_array
        return cls(
            params=params,
            failed=failed_set,
            active=active,
            r_m=r,
            kappa_f=params.kappa_f_signed[list(active)],
            inertia=inertia,
            inertia_inv=np.linalg.inv(inertia),
            drag=params.rot_drag_array,
            moment_arm=np.cross(r, Z_AXIS),  # row i: r_i × z_B
        )

    @property
    def n_active(self) -> int:
        return len(self.active)

    @property
    def mass_kg(self) -> float:
        return self.params.mass_kg

    @property
    def gravity_m_s2(self) -> float:
        return self.params.gravity_m_s2

    @property
    def kappa_tau(self) -> float:
        return self.params.kappa_tau_N_m_s2

    @property
    def rotor_inertia_zz(self) -> float:
        return self.params.rotor_inertia_zz_kg_m2

    def speed_from_force(self, f: NDArray[np.float64]) -> NDArray[np.float64]:
        """Air-relative speed s with κ_fi s|s| = f (inverse of (3.4)), rad/s, shape (N,)."""
        q = np.asarray(f, dtype=float) / self.kappa_f
        return np.sign(q) * np.sqrt(np.abs(q))

    def force_from_speed(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """(3.4): f_i = κ_fi s_i |s_i|, N, shape (N,)."""
        s = np.asarray(s, dtype=float)
        return self.kappa_f * s * np.abs(s)

    def body_moment(self, f: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Propeller and drag moment in B: Σ (r_i × z) f_i + z Σ τ_i + τ_d, N m ((3.3), (3.8))."""
        s = self.speed_from_force(f)
        m = self.moment_arm.T @ f
        m[2] -= self.kappa_tau * float(np.dot(s, np.abs(s)))  # (3.5)
        return m - float(np.sqrt(w @ w)) * (self.drag @ w)  # (3.8)

    def angular_acceleration(self, f: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        """ω̇ from (3.3) for propeller forces f (N, shape (N,)) and body rate w (rad/s, shape (3,)), rad/s².

        ``Ω̇_Pi`` is neglected ([P3] §4.2) and the propeller angular momentum is ``I_Pzz s_i z_B``.
        """
        w = np.asarray(w, dtype=float)
        s = self.speed_from_force(f)
        h = self.inertia @ w
        h[2] += self.rotor_inertia_zz * float(np.sum(s))
        return self.inertia_inv @ (self.body_moment(f, w) - cross3(w, h))  # (3.3)

    def hover_residual(self, f: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        """(3.15) without the division and (3.17): shape (4,), [N rad/s, rad/s²]. Zero at a hover solution."""
        w = np.asarray(w, dtype=float)
        g = self.gravity_m_s2
        return np.r_[
            np.sum(f) * abs(w[2]) - self.mass_kg * g * np.linalg.norm(w), self.angular_acceleration(f, w)
        ]

    def mechanical_power(self, s: NDArray[np.float64], w: NDArray[np.float64]) -> float:
        """(3.7): P_Σ = Σ −τ_i Ω_i = Σ κ_τ s_i|s_i| (s_i − r), W; Ω_i = s_i − r is body-relative."""
        s = np.asarray(s, dtype=float)
        return float(np.sum(self.kappa_tau * s * np.abs(s) * (s - float(w[2]))))

    def full_vector(self, values: NDArray[np.float64], fill: float = 0.0) -> NDArray[np.float64]:
        """Scatter per-working-propeller values into a vector over all airframe rotors (failed = ``fill``)."""
        out = np.full(self.params.n_rotors, fill, dtype=float)
        out[list(self.active)] = values
        return out
