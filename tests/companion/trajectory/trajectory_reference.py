"""Independent reference computations for the trajectory tests (not used by the package).

- Sec. 8 sampling of [P1].
- Dense 1 ms sampling of thrust, true body rates and plane distances of batched primitives, written
  directly from (1.22) in t (not through the package's evaluation helpers).
- An LP feasibility check of the [P2] per-axis problem in its textbook state-space form
  ((2.22)-(2.29) with explicit matrix powers), solved by scipy's HiGHS.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

G = 9.81


def sec8_samples(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """[P1] Sec. 8: rest at the origin; pf in a 4 m box, vf, af in [-2, 2] per component; T in [0.2, 10] s."""
    return {
        "pf": rng.uniform(-2.0, 2.0, (n, 3)),
        "vf": rng.uniform(-2.0, 2.0, (n, 3)),
        "af": rng.uniform(-2.0, 2.0, (n, 3)),
        "T": rng.uniform(0.2, 10.0, n),
    }


def dense_extrema(batch, planes=(), step_s: float = 1e-3, chunk: int = 64):
    """Per primitive: min/max thrust, max true rate ||n x j||/f and min plane distance on a 1 ms grid.

    The grid is 0, step, 2 step, ... plus T itself. Returns arrays of shape (N,) and (N, len(planes)).
    """
    n = len(batch)
    fmin = np.empty(n)
    fmax = np.empty(n)
    wmax = np.empty(n)
    dmin = np.empty((n, len(planes)))
    order = np.argsort(batch.duration_s)
    for start in range(0, n, chunk):
        idx = order[start : start + chunk]
        T = batch.duration_s[idx]
        S = int(np.ceil(T.max() / step_s)) + 1
        t = np.minimum(np.arange(S)[None, :] * step_s, T[:, None])  # (M, S); padded with T
        t = np.concatenate([t, T[:, None]], axis=1)[:, :, None]  # always include T
        al, be, ga = batch.alpha[idx][:, None, :], batch.beta[idx][:, None, :], batch.gamma[idx][:, None, :]
        p0, v0, a0 = batch.p0[idx][:, None, :], batch.v0[idx][:, None, :], batch.a0[idx][:, None, :]
        g = batch.gravity[idx][:, None, :]
        t2 = t * t
        t3 = t2 * t
        jerk = al * t2 / 2 + be * t + ga
        acc = al * t3 / 6 + be * t2 / 2 + ga * t + a0
        u = acc - g
        f = np.sqrt(np.sum(u * u, axis=-1))
        nrm = u / f[..., None]
        w = np.linalg.norm(np.cross(nrm, jerk), axis=-1) / f
        fmin[idx] = f.min(axis=1)
        fmax[idx] = f.max(axis=1)
        wmax[idx] = w.max(axis=1)
        if planes:
            pos = al * t3 * t2 / 120 + be * t2 * t2 / 24 + ga * t3 / 6 + a0 * t2 / 2 + v0 * t + p0
            for j, (point, normal) in enumerate(planes):
                dmin[idx, j] = np.min(np.sum((pos - np.asarray(point)) * np.asarray(normal), axis=-1), axis=1)
    return fmin, fmax, wmax, dmin


def lp_feasible(
    z0, zf, n_steps: int, acc_min: float, acc_max: float, jerk_max: float, dt: float = 0.02
) -> bool:
    """Exact feasibility of the per-axis [P2] problem as an LP in the jerk sequence (state-space form)."""
    N = n_steps
    Ad = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Bd = np.array([dt**3 / 6, dt * dt / 2, dt])
    powers = [np.eye(3)]
    for _ in range(N):
        powers.append(Ad @ powers[-1])
    G_end = np.stack([powers[N - 1 - k] @ Bd for k in range(N)], axis=1)  # (3, N)
    b_end = np.asarray(zf, float) - powers[N] @ np.asarray(z0, float)
    a0 = float(np.asarray(z0, float)[2])
    if not (acc_min <= a0 <= acc_max and acc_min <= zf[2] <= acc_max):
        return False
    # decision x = j / jerk_max in [-1, 1]; rows scaled to unit max coefficient
    A_eq = G_end * jerk_max
    scale = np.abs(A_eq).max(axis=1)
    A_eq, b_eq = A_eq / scale[:, None], b_end / scale
    A_ub = b_ub = None
    if N > 1:
        # acceleration at k = 1..N-1 is a0 + dt * sum_{i<k} j[i]
        L = np.tril(np.ones((N, N)))[:-1] * dt * jerk_max
        A_ub = np.vstack([L, -L])
        b_ub = np.concatenate([np.full(N - 1, acc_max - a0), np.full(N - 1, a0 - acc_min)])
    res = linprog(
        np.zeros(N), A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=[(-1.0, 1.0)] * N, method="highs"
    )
    return bool(res.status == 0)
