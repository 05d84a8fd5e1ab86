/*
 * mp_polynomial.c — exact minimum of a polynomial of degree <= 5 on [0, 1] ([P1] §4.2), float32 mirror of
 * companion/trajectory/polynomial.py: roots isolated by the derivative cascade c''' (closed form) -> c''
 * -> c' (safeguarded Newton per monotone interval); nothing divides by a leading coefficient, and every
 * evaluation point lies in [0, 1].
 */
#include "mp.h"
#include "mp_internal.h"

static float h3(const float c[4], float x)
{
    return ((c[3] * x + c[2]) * x + c[1]) * x + c[0];
}

static float h4(const float c[5], float x)
{
    return (((c[4] * x + c[3]) * x + c[2]) * x + c[1]) * x + c[0];
}

static float h5(const float d[6], float x)
{
    return ((((d[5] * x + d[4]) * x + d[3]) * x + d[2]) * x + d[1]) * x + d[0];
}

/* Real roots of a s^2 + b s + c strictly inside (0, 1), ascending; 1 fills missing ones. */
static void quadratic_roots_01(float a, float b, float c, float *r1_out, float *r2_out)
{
    float r1 = 1.0f;
    float r2 = 1.0f;
    if (a == 0.0f) {
        if (b != 0.0f) {
            r1 = -c / b;
        }
    } else {
        const float disc = b * b - 4.0f * a * c;
        if (disc >= 0.0f) {
            const float q = -0.5f * (b + MP_COPYSIGNF(MP_SQRTF(disc), b));
            r1 = q / a;
            r2 = q != 0.0f ? c / q : r1;
        }
    }
    if (!(r1 > 0.0f && r1 < 1.0f)) {
        r1 = 1.0f;
    }
    if (!(r2 > 0.0f && r2 < 1.0f)) {
        r2 = 1.0f;
    }
    if (r2 < r1) {
        const float t = r1;
        r1 = r2;
        r2 = t;
    }
    *r1_out = r1;
    *r2_out = r2;
}

/* Root of the polynomial c (degree deg = 3 or 4, derivative dc) in [lo, hi] given a sign change
 * (rtsafe: Newton kept inside the sign bracket, else bisection). */
static float rtsafe(const float *c, const float *dc, int deg, float lo, float hi, float flo, float fhi)
{
    float xn;
    float xp;
    float x;
    int it;
    if (flo == 0.0f) {
        return lo;
    }
    if (fhi == 0.0f) {
        return hi;
    }
    if (flo < 0.0f) {
        xn = lo;
        xp = hi;
    } else {
        xn = hi;
        xp = lo;
    }
    x = 0.5f * (lo + hi);
    for (it = 0; it < MP_MAX_ITERATIONS; ++it) {
        const float fx = deg == 3 ? h3(c, x) : h4(c, x);
        float dfx;
        float blo;
        float bhi;
        float xnew;
        if (fx == 0.0f) {
            return x;
        }
        dfx = deg == 3 ? (dc[2] * x + dc[1]) * x + dc[0] : h3(dc, x);
        if (fx < 0.0f) {
            xn = x;
        } else {
            xp = x;
        }
        if (xn < xp) {
            blo = xn;
            bhi = xp;
        } else {
            blo = xp;
            bhi = xn;
        }
        if (dfx != 0.0f) {
            xnew = x - fx / dfx;
            if (!(blo < xnew && xnew < bhi)) {
                xnew = 0.5f * (xn + xp);
            }
        } else {
            xnew = 0.5f * (xn + xp);
        }
        if (MP_FABSF(xnew - x) <= MP_STEP_TOLERANCE) {
            return xnew;
        }
        x = xnew;
    }
    return x;
}

float mp_poly5_min_01(const float d[6], float *s_min)
{
    const float e[5] = {d[1], 2.0f * d[2], 3.0f * d[3], 4.0f * d[4], 5.0f * d[5]}; /* c' */
    const float f[4] = {2.0f * d[2], 6.0f * d[3], 12.0f * d[4], 20.0f * d[5]};     /* c'' */
    const float g[3] = {6.0f * d[3], 24.0f * d[4], 60.0f * d[5]};                  /* c''' */
    float r1;
    float r2;
    float b3[4];
    float fb[4];
    float b2[5];
    float eb[5];
    float best;
    float s_best;
    float c1;
    int i;
    quadratic_roots_01(g[2], g[1], g[0], &r1, &r2);
    /* roots of c'' in each interval of [0, r1, r2, 1]; a missing root is replaced by the interval start */
    b3[0] = 0.0f;
    b3[1] = r1;
    b3[2] = r2;
    b3[3] = 1.0f;
    fb[0] = f[0];
    fb[1] = h3(f, r1);
    fb[2] = h3(f, r2);
    fb[3] = f[0] + f[1] + f[2] + f[3];
    b2[0] = 0.0f;
    b2[4] = 1.0f;
    for (i = 0; i < 3; ++i) {
        const float lo = b3[i];
        const float flo = fb[i];
        const float fhi = fb[i + 1];
        if ((flo <= 0.0f && 0.0f <= fhi) || (flo >= 0.0f && 0.0f >= fhi)) {
            b2[i + 1] = rtsafe(f, g, 3, lo, b3[i + 1], flo, fhi);
        } else {
            b2[i + 1] = lo;
        }
    }
    eb[0] = e[0];
    eb[1] = h4(e, b2[1]);
    eb[2] = h4(e, b2[2]);
    eb[3] = h4(e, b2[3]);
    eb[4] = e[0] + e[1] + e[2] + e[3] + e[4];
    best = d[0];
    s_best = 0.0f;
    c1 = h5(d, 1.0f);
    if (c1 < best) {
        best = c1;
        s_best = 1.0f;
    }
    for (i = 0; i < 4; ++i) {
        const float elo = eb[i];
        const float ehi = eb[i + 1];
        if (elo <= 0.0f && 0.0f <= ehi) { /* c' rises through zero: a local minimum of c */
            const float s = rtsafe(e, f, 4, b2[i], b2[i + 1], elo, ehi);
            const float cs = h5(d, s);
            if (cs < best) {
                best = cs;
                s_best = s;
            }
        }
    }
    if (s_min) {
        *s_min = s_best;
    }
    return best;
}

int32_t mp_poly5_nonnegative_01(const float d[6])
{
    const float b5 = d[0] + d[1] + d[2] + d[3] + d[4] + d[5];
    float b1;
    float b2;
    float b3;
    float b4;
    if (d[0] < 0.0f || b5 < 0.0f) {
        return 0;
    }
    /* non-negative Bernstein coefficients bound c from below on [0, 1] */
    b1 = d[0] + 0.2f * d[1];
    b2 = d[0] + 0.4f * d[1] + 0.1f * d[2];
    b3 = d[0] + 0.6f * d[1] + 0.3f * d[2] + 0.1f * d[3];
    b4 = d[0] + 0.8f * d[1] + 0.6f * d[2] + 0.4f * d[3] + 0.2f * d[4];
    if (b1 >= 0.0f && b2 >= 0.0f && b3 >= 0.0f && b4 >= 0.0f) {
        return 1;
    }
    return mp_poly5_min_01(d, 0) >= 0.0f;
}
