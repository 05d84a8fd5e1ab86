/*
 * mp_motion_primitive.c — [P1] per-axis minimum-jerk primitive: closed-form coefficients (1.25),
 * (1.62)-(1.67), cost (1.26), end state (1.22). Mirrors companion/trajectory/motion_primitive.py
 * operation by operation, in float32.
 */
#include "mp.h"
#include "mp_internal.h"

void mp_axis_coefficients(int32_t end_case, float T, float p0, float v0, float a0, float pf, float vf, float af,
                          float *alpha, float *beta, float *gamma)
{
    const float T2 = T * T;
    const float T3 = T2 * T;
    const float T4 = T3 * T;
    const float T5 = T4 * T;
    /* deltas (1.24) */
    const float dp = pf - p0 - v0 * T - 0.5f * a0 * T2;
    const float dv = vf - v0 - a0 * T;
    const float da = af - a0;
    float al = 0.0f;
    float be = 0.0f;
    float ga = 0.0f;
    switch (end_case) {
    case MP_END_PVA: { /* (1.25); one division (the reference divides each numerator: <= 1 ulp apart) */
        const float r = 1.0f / T5;
        al = (720.0f * dp - 360.0f * T * dv + 60.0f * T2 * da) * r;
        be = (-360.0f * T * dp + 168.0f * T2 * dv - 24.0f * T3 * da) * r;
        ga = (60.0f * T2 * dp - 24.0f * T3 * dv + 3.0f * T4 * da) * r;
        break;
    }
    case MP_END_PV: { /* (1.62) */
        const float r = 1.0f / T5;
        al = (320.0f * dp - 120.0f * T * dv) * r;
        be = (-200.0f * T * dp + 72.0f * T2 * dv) * r;
        ga = (40.0f * T2 * dp - 12.0f * T3 * dv) * r;
        break;
    }
    case MP_END_PA: { /* (1.63) */
        const float r = 1.0f / (2.0f * T5);
        al = (90.0f * dp - 15.0f * T2 * da) * r;
        be = (-90.0f * T * dp + 15.0f * T3 * da) * r;
        ga = (30.0f * T2 * dp - 3.0f * T4 * da) * r;
        break;
    }
    case MP_END_VA: /* (1.64) */
        be = (-12.0f * dv + 6.0f * T * da) / T3;
        ga = (6.0f * T * dv - 2.0f * T2 * da) / T3;
        break;
    case MP_END_P: /* (1.65) */
        al = 20.0f * dp / T5;
        be = -20.0f * dp / T4;
        ga = 10.0f * dp / T3;
        break;
    case MP_END_V: /* (1.66) */
        be = -3.0f * dv / T3;
        ga = 3.0f * dv / T2;
        break;
    case MP_END_A: /* (1.67) */
        ga = da / T;
        break;
    default: /* nothing specified: j = 0 */
        break;
    }
    *alpha = al;
    *beta = be;
    *gamma = ga;
}

float mp_axis_cost(float T, float alpha, float beta, float gamma)
{
    const float T2 = T * T;
    const float T3 = T2 * T;
    const float T4 = T3 * T;
    return gamma * gamma + beta * gamma * T + (beta * beta + alpha * gamma) * T2 * MP_INV3 +
           alpha * beta * T3 * 0.25f + alpha * alpha * T4 * 0.05f; /* (1.26) */
}

void mp_end_values(float T, float p0, float v0, float a0, float alpha, float beta, float gamma, float *p, float *v,
                   float *a)
{
    *p = ((((alpha * MP_INV120 * T + beta * MP_INV24) * T + gamma * MP_INV6) * T + 0.5f * a0) * T + v0) * T + p0;
    *v = (((alpha * MP_INV24 * T + beta * MP_INV6) * T + 0.5f * gamma) * T + a0) * T + v0;
    *a = ((alpha * MP_INV6 * T + 0.5f * beta) * T + gamma) * T + a0;
}

int32_t mp_generate_primitive(mp_primitive_t *prim, const float p0[3], const float v0[3], const float a0[3],
                              float duration_s, const float pf[3], const float vf[3], const float af[3],
                              const float gravity[3])
{
    const float T = duration_s;
    int k;
    if (!(T > 0.0f && MP_ISFINITE(T))) {
        return MP_ERR_ARG;
    }
    for (k = 0; k < 3; ++k) {
        const float g = gravity ? gravity[k] : (k == 2 ? -MP_GRAVITY_M_S2 : 0.0f);
        const float fp = pf ? pf[k] : MP_NANF;
        const float fv = vf ? vf[k] : MP_NANF;
        const float fa = af ? af[k] : MP_NANF;
        /* NaN = free; an infinite end component is an error (Python: ValueError) */
        const int32_t cp = fp == fp;
        const int32_t cv = fv == fv;
        const int32_t ca = fa == fa;
        int32_t end_case;
        if (!(MP_ISFINITE(p0[k]) && MP_ISFINITE(v0[k]) && MP_ISFINITE(a0[k]) && MP_ISFINITE(g)) ||
            (cp && !MP_ISFINITE(fp)) || (cv && !MP_ISFINITE(fv)) || (ca && !MP_ISFINITE(fa))) {
            return MP_ERR_ARG;
        }
        end_case = 4 * cp + 2 * cv + ca;
        prim->p0[k] = p0[k];
        prim->v0[k] = v0[k];
        prim->a0[k] = a0[k];
        prim->gravity[k] = g;
        prim->end_cases[k] = (int8_t)end_case;
        prim->pf[k] = fp;
        prim->vf[k] = fv;
        prim->af[k] = fa;
        mp_axis_coefficients(end_case, T, p0[k], v0[k], a0[k], cp ? fp : 0.0f, cv ? fv : 0.0f, ca ? fa : 0.0f,
                             &prim->alpha[k], &prim->beta[k], &prim->gamma[k]);
    }
    prim->duration_s = T;
    return MP_OK;
}

float mp_cost(const mp_primitive_t *prim)
{
    const float T = prim->duration_s;
    return mp_axis_cost(T, prim->alpha[0], prim->beta[0], prim->gamma[0]) +
           mp_axis_cost(T, prim->alpha[1], prim->beta[1], prim->gamma[1]) +
           mp_axis_cost(T, prim->alpha[2], prim->beta[2], prim->gamma[2]);
}
