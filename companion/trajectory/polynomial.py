"""Exact minimum of a polynomial of degree <= 5 on [0, 1], scalar and batched twins.

The affine position test of [P1] Sec. 4.2 needs the range of ``c(t) = a^T sigma(t)``, a
polynomial of degree at most five, which means the real roots of its derivative (degree <= 4). The thesis
points to closed-form quartic formulas; those divide by the leading coefficient and lose real roots to
rounding, and the published code got exactly this wrong (C++ divides by a zero coefficient, Python
evaluates complex and out-of-interval roots, as reviewed for this port). Here the roots
are *isolated* instead, by the derivative cascade

* ``c'''`` (degree <= 2): closed form (numerically stable quadratic formula, any degree down to 0);
* ``c''`` (degree <= 3): one safeguarded Newton iteration per interval between roots of ``c'''``, on which
  ``c''`` is monotone, so each such interval holds at most one root, found when the signs at the ends differ;
* ``c'`` (degree <= 4): the same, between the roots of ``c''``; only the intervals where ``c'`` rises
  through zero hold a local minimum of ``c``.

Nothing divides by a leading coefficient, so vanishing or tiny leading coefficients simply lower the
effective degree, and roots at the interval ends are bracket ends. Every point at which ``c`` is evaluated
lies in ``[0, 1]``, so a negative value is always a real violation (no false "infeasible"); a missed
minimum would need a root lost by the bracketing, which only happens for roots of multiplicity >= 2 that
rounding turns into a complex pair, and there ``c`` has no strict minimum.

The Newton iteration (``rtsafe``: Newton steps kept inside the current sign bracket, else bisection) only
uses ``+ - * /`` and comparisons, and the batched twin applies the same operations element-wise with
masks, so both give bit-identical results (numpy float64 arithmetic is IEEE like Python's float).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BERNSTEIN_5",
    "poly5_min_01",
    "poly5_min_01_batch",
    "poly5_nonnegative_01",
    "poly5_nonnegative_01_batch",
]

#: Maximum Newton/bisection iterations per root; bisection alone reaches the tolerance in < 50.
MAX_ITERATIONS = 100
#: Absolute step tolerance on the normalised time s in [0, 1].
STEP_TOLERANCE = 1e-14

#: Monomial -> Bernstein (degree 5, [0, 1]) conversion: b_i = sum_k BERNSTEIN_5[i][k] d_k.
BERNSTEIN_5 = (
    (1.0,),
    (1.0, 0.2),
    (1.0, 0.4, 0.1),
    (1.0, 0.6, 0.3, 0.1),
    (1.0, 0.8, 0.6, 0.4, 0.2),
    (1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
)

Poly5 = tuple[float, float, float, float, float, float]
FArr = NDArray[np.float64]
BArr = NDArray[np.bool_]


# ----------------------------------------------------------------------------------------------------
# scalar
# ----------------------------------------------------------------------------------------------------


def _h3(c: tuple[float, float, float, float], x: float) -> float:
    return ((c[3] * x + c[2]) * x + c[1]) * x + c[0]


def _h4(c: tuple[float, float, float, float, float], x: float) -> float:
    return (((c[4] * x + c[3]) * x + c[2]) * x + c[1]) * x + c[0]


def _h5(d: Poly5, x: float) -> float:
    return ((((d[5] * x + d[4]) * x + d[3]) * x + d[2]) * x + d[1]) * x + d[0]


def _quadratic_roots_01(a: float, b: float, c: float) -> tuple[float, float]:
    """Real roots of ``a s^2 + b s + c`` strictly inside (0, 1), ascending; 1.0 fills missing ones."""
    r1 = 1.0
    r2 = 1.0
    if a == 0.0:
        if b != 0.0:
            r1 = -c / b
    else:
        disc = b * b - 4.0 * a * c
        if disc >= 0.0:
            sq = math.sqrt(disc)
            q = -0.5 * (b + math.copysign(sq, b))
            r1 = q / a
            r2 = c / q if q != 0.0 else r1
    if not (0.0 < r1 < 1.0):
        r1 = 1.0
    if not (0.0 < r2 < 1.0):
        r2 = 1.0
    if r2 < r1:
        r1, r2 = r2, r1
    return r1, r2


def _rtsafe3(c: tuple[float, float, float, float], dc: tuple[float, float, float], lo: float, hi: float,
             flo: float, fhi: float) -> float:
    """Root of the cubic ``c`` in ``[lo, hi]`` given a sign change ``flo, fhi``."""
    if flo == 0.0:
        return lo
    if fhi == 0.0:
        return hi
    if flo < 0.0:
        xn, xp = lo, hi
    else:
        xn, xp = hi, lo
    x = 0.5 * (lo + hi)
    for _ in range(MAX_ITERATIONS):
        fx = ((c[3] * x + c[2]) * x + c[1]) * x + c[0]
        if fx == 0.0:
            return x
        dfx = (dc[2] * x + dc[1]) * x + dc[0]
        if fx < 0.0:
            xn = x
        else:
            xp = x
        if xn < xp:
            blo, bhi = xn, xp
        else:
            blo, bhi = xp, xn
        if dfx != 0.0:
            xnew = x - fx / dfx
            if not (blo < xnew < bhi):
                xnew = 0.5 * (xn + xp)
        else:
            xnew = 0.5 * (xn + xp)
        if abs(xnew - x) <= STEP_TOLERANCE:
            return xnew
        x = xnew
    return x


def _rtsafe4(c: tuple[float, float, float, float, float], dc: tuple[float, float, float, float], lo: float,
             hi: float, flo: float, fhi: float) -> float:
    """Root of the quartic ``c`` in ``[lo, hi]`` given a sign change ``flo, fhi``."""
    if flo == 0.0:
        return lo
    if fhi == 0.0:
        return hi
    if flo < 0.0:
        xn, xp = lo, hi
    else:
        xn, xp = hi, lo
    x = 0.5 * (lo + hi)
    for _ in range(MAX_ITERATIONS):
        fx = (((c[4] * x + c[3]) * x + c[2]) * x + c[1]) * x + c[0]
        if fx == 0.0:
            return x
        dfx = ((dc[3] * x + dc[2]) * x + dc[1]) * x + dc[0]
        if fx < 0.0:
            xn = x
        else:
            xp = x
        if xn < xp:
            blo, bhi = xn, xp
        else:
            blo, bhi = xp, xn
        if dfx != 0.0:
            xnew = x - fx / dfx
            if not (blo < xnew < bhi):
                xnew = 0.5 * (xn + xp)
        else:
            xnew = 0.5 * (xn + xp)
        if abs(xnew - x) <= STEP_TOLERANCE:
            return xnew
        x = xnew
    return x


def poly5_min_01(d: Poly5) -> tuple[float, float]:
    """Minimum of ``c(s) = sum_i d_i s^i`` over ``s in [0, 1]`` and where it is attained.

    Parameters
    ----------
    d : tuple of 6 floats
        Monomial coefficients, lowest order first; any of them (including the leading ones) may be zero.

    Returns
    -------
    minimum, s_min : float
        ``min c`` and an ``s`` in ``[0, 1]`` attaining it (the first of equal candidates).
    """
    d0, d1, d2, d3, d4, d5 = d
    e = (d1, 2.0 * d2, 3.0 * d3, 4.0 * d4, 5.0 * d5)  # c'
    f = (2.0 * d2, 6.0 * d3, 12.0 * d4, 20.0 * d5)  # c''
    g = (6.0 * d3, 24.0 * d4, 60.0 * d5)  # c'''
    r1, r2 = _quadratic_roots_01(g[2], g[1], g[0])
    # roots of c'' in each interval of [0, r1, r2, 1]; a missing root is replaced by the interval start
    b3 = (0.0, r1, r2, 1.0)
    fb = (f[0], _h3(f, r1), _h3(f, r2), f[0] + f[1] + f[2] + f[3])
    q: list[float] = [0.0, 0.0, 0.0]
    for i in range(3):
        lo, hi, flo, fhi = b3[i], b3[i + 1], fb[i], fb[i + 1]
        if (flo <= 0.0 <= fhi) or (flo >= 0.0 >= fhi):
            q[i] = _rtsafe3(f, g, lo, hi, flo, fhi)
        else:
            q[i] = lo
    b2 = (0.0, q[0], q[1], q[2], 1.0)
    eb = (e[0], _h4(e, q[0]), _h4(e, q[1]), _h4(e, q[2]), e[0] + e[1] + e[2] + e[3] + e[4])
    best = d0
    s_best = 0.0
    c1 = _h5(d, 1.0)
    if c1 < best:
        best, s_best = c1, 1.0
    for i in range(4):
        lo, hi, elo, ehi = b2[i], b2[i + 1], eb[i], eb[i + 1]
        if elo <= 0.0 <= ehi:  # c' rises through zero: a local minimum of c
            s = _rtsafe4(e, f, lo, hi, elo, ehi)
            cs = _h5(d, s)
            if cs < best:
                best, s_best = cs, s
    return best, s_best


def poly5_nonnegative_01(d: Poly5) -> bool:
    """``min_{s in [0,1]} c(s) >= 0`` for ``c(s) = sum_i d_i s^i`` (touching zero counts as satisfied).

    Two exact shortcuts come first: a negative end value decides "violated"; non-negative Bernstein
    coefficients (their minimum is a lower bound of ``c`` on [0, 1]) decide "satisfied". Otherwise the exact
    minimum of :func:`poly5_min_01` decides.
    """
    d0, d1, d2, d3, d4, d5 = d
    b5 = d0 + d1 + d2 + d3 + d4 + d5
    if d0 < 0.0 or b5 < 0.0:
        return False
    b1 = d0 + 0.2 * d1
    b2 = d0 + 0.4 * d1 + 0.1 * d2
    b3 = d0 + 0.6 * d1 + 0.3 * d2 + 0.1 * d3
    b4 = d0 + 0.8 * d1 + 0.6 * d2 + 0.4 * d3 + 0.2 * d4
    if b1 >= 0.0 and b2 >= 0.0 and b3 >= 0.0 and b4 >= 0.0:
        return True
    return poly5_min_01(d)[0] >= 0.0


# ----------------------------------------------------------------------------------------------------
# batched twins (same operations, element-wise)
# ----------------------------------------------------------------------------------------------------


def _quadratic_roots_01_batch(a: FArr, b: FArr, c: FArr) -> tuple[FArr, FArr]:
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        lin = (a == 0.0) & (b != 0.0)
        quad = a != 0.0
        disc = b * b - 4.0 * a * c
        real = quad & (disc >= 0.0)
        sq = np.sqrt(np.where(real, disc, 0.0))
        q = -0.5 * (b + np.copysign(sq, b))
        r1q = q / a
        r2q = np.where(q != 0.0, c / q, r1q)
        r1 = np.where(lin, -c / b, np.where(real, r1q, 1.0))
        r2 = np.where(real, r2q, 1.0)
    r1 = np.where((r1 > 0.0) & (r1 < 1.0), r1, 1.0)
    r2 = np.where((r2 > 0.0) & (r2 < 1.0), r2, 1.0)
    return np.minimum(r1, r2), np.maximum(r1, r2)


def _rtsafe_batch(c: list[FArr], dc: list[FArr], lo: FArr, hi: FArr, flo: FArr, fhi: FArr) -> FArr:
    """Batched twin of ``_rtsafe3``/``_rtsafe4`` (degree = len(c) - 1); call only where signs differ."""
    deg = len(c) - 1

    def horner(coef: list[FArr], x: FArr) -> FArr:
        acc = coef[-1] * x + coef[-2]
        for k in range(len(coef) - 3, -1, -1):
            acc = acc * x + coef[k]
        return acc

    assert deg in (3, 4)
    out = np.where(flo == 0.0, lo, hi)
    active = (flo != 0.0) & (fhi != 0.0)
    neg_lo = flo < 0.0
    xn = np.where(neg_lo, lo, hi)
    xp = np.where(neg_lo, hi, lo)
    x = 0.5 * (lo + hi)
    idx = np.flatnonzero(active)
    c = [ci[idx] for ci in c]
    dc = [ci[idx] for ci in dc]
    xn, xp, x = xn[idx], xp[idx], x[idx]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(MAX_ITERATIONS):
            if idx.size == 0:
                break
            fx = horner(c, x)
            zero = fx == 0.0
            dfx = horner(dc, x)
            neg = fx < 0.0
            xn = np.where(neg, x, xn)
            xp = np.where(neg, xp, x)
            blo = np.minimum(xn, xp)
            bhi = np.maximum(xn, xp)
            xnew = x - fx / dfx
            ok = (dfx != 0.0) & (xnew > blo) & (xnew < bhi)
            xnew = np.where(ok, xnew, 0.5 * (xn + xp))
            done_step = np.abs(xnew - x) <= STEP_TOLERANCE
            result = np.where(zero, x, xnew)
            finished = zero | done_step
            out[idx[finished]] = result[finished]
            keep = ~finished
            idx = idx[keep]
            c = [ci[keep] for ci in c]
            dc = [ci[keep] for ci in dc]
            xn, xp, x = xn[keep], xp[keep], xnew[keep]
        if idx.size:
            out[idx] = x
    return out


def _h5_batch(d: list[FArr], x: FArr) -> FArr:
    return ((((d[5] * x + d[4]) * x + d[3]) * x + d[2]) * x + d[1]) * x + d[0]


def poly5_min_01_batch(D: FArr) -> tuple[FArr, FArr]:
    """Batched :func:`poly5_min_01`; ``D`` has shape (M, 6). Returns (minimum, s_min), shape (M,) each."""
    D = np.asarray(D, dtype=np.float64)
    d = [D[:, i] for i in range(6)]
    d0, d1, d2, d3, d4, d5 = d
    e = [d1, 2.0 * d2, 3.0 * d3, 4.0 * d4, 5.0 * d5]
    f = [2.0 * d2, 6.0 * d3, 12.0 * d4, 20.0 * d5]
    g = [6.0 * d3, 24.0 * d4, 60.0 * d5]
    r1, r2 = _quadratic_roots_01_batch(g[2], g[1], g[0])

    def h3(x: FArr) -> FArr:
        return ((f[3] * x + f[2]) * x + f[1]) * x + f[0]

    def h4(x: FArr) -> FArr:
        return (((e[4] * x + e[3]) * x + e[2]) * x + e[1]) * x + e[0]

    zeros = np.zeros_like(d0)
    ones = np.ones_like(d0)
    b3 = [zeros, r1, r2, ones]
    fb = [f[0], h3(r1), h3(r2), f[0] + f[1] + f[2] + f[3]]
    q: list[FArr] = []
    for i in range(3):
        lo, hi, flo, fhi = b3[i], b3[i + 1], fb[i], fb[i + 1]
        change = ((flo <= 0.0) & (fhi >= 0.0)) | ((flo >= 0.0) & (fhi <= 0.0))
        qi = lo.copy()
        sel = np.flatnonzero(change)
        if sel.size:
            qi[sel] = _rtsafe_batch([fk[sel] for fk in f], [gk[sel] for gk in g], lo[sel], hi[sel], flo[sel],
                                    fhi[sel])
        q.append(qi)
    b2 = [zeros, q[0], q[1], q[2], ones]
    eb = [e[0], h4(q[0]), h4(q[1]), h4(q[2]), e[0] + e[1] + e[2] + e[3] + e[4]]
    best = d0.copy()
    s_best = zeros.copy()
    c1 = _h5_batch(d, ones)
    better = c1 < best
    best = np.where(better, c1, best)
    s_best = np.where(better, 1.0, s_best)
    for i in range(4):
        lo, hi, elo, ehi = b2[i], b2[i + 1], eb[i], eb[i + 1]
        rising = (elo <= 0.0) & (ehi >= 0.0)
        sel = np.flatnonzero(rising)
        if sel.size == 0:
            continue
        s = _rtsafe_batch([ek[sel] for ek in e], [fk[sel] for fk in f], lo[sel], hi[sel], elo[sel], ehi[sel])
        cs = _h5_batch([dk[sel] for dk in d], s)
        better = cs < best[sel]
        upd = sel[better]
        best[upd] = cs[better]
        s_best[upd] = s[better]
    return best, s_best


def poly5_nonnegative_01_batch(D: FArr) -> BArr:
    """Batched :func:`poly5_nonnegative_01`; ``D`` has shape (M, 6). Returns shape (M,) bool."""
    D = np.asarray(D, dtype=np.float64)
    d0, d1, d2, d3, d4, d5 = (D[:, i] for i in range(6))
    b5 = d0 + d1 + d2 + d3 + d4 + d5
    violated_end = (d0 < 0.0) | (b5 < 0.0)
    b1 = d0 + 0.2 * d1
    b2 = d0 + 0.4 * d1 + 0.1 * d2
    b3 = d0 + 0.6 * d1 + 0.3 * d2 + 0.1 * d3
    b4 = d0 + 0.8 * d1 + 0.6 * d2 + 0.4 * d3 + 0.2 * d4
    bern_ok = (b1 >= 0.0) & (b2 >= 0.0) & (b3 >= 0.0) & (b4 >= 0.0)
    out = ~violated_end & bern_ok
    undecided = np.flatnonzero(~violated_end & ~bern_ok)
    if undecided.size:
        out[undecided] = poly5_min_01_batch(D[undecided])[0] >= 0.0
    return out
