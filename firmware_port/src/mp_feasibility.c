/*
 * mp_feasibility.c — [P1] feasibility tests of a generated primitive, float32 mirror of
 * companion/trajectory/feasibility.py: the recursive input test (§4.1, the published code's logic,
 * `_check_code_fast`) and the plane test (§4.2, `check_plane` on the two halves of [0, T]).
 */
#include "mp.h"
#include "mp_internal.h"

void mp_stationary_times(float h2, float h1, float h0, float *r1, float *r2)
{
    float disc;
    float q;
    if (h2 == 0.0f) {
        *r1 = h1 == 0.0f ? MP_NANF : -h0 / h1;
        *r2 = MP_NANF;
        return;
    }
    disc = h1 * h1 - 4.0f * h2 * h0;
    if (disc < 0.0f) {
        *r1 = MP_NANF;
        *r2 = MP_NANF;
        return;
    }
    q = -0.5f * (h1 + MP_COPYSIGNF(MP_SQRTF(disc), h1));
    *r1 = q / h2;
    *r2 = q != 0.0f ? h0 / q : *r1;
}

/* Per-axis data of the input test: u_k = ((c3 t + c2) t + c1) t + c0 = x_ddot_k - g_k,
 * j_k = (h2 t + h1) t + h0, stationary times of u_k (r1, r2) and of j_k (tv) inside (0, T), else NaN. */
typedef struct {
    float c3, c2, c1, c0, h2, h1, h0, r1, r2, tv;
} mp_axis_t;

/* u_k and j_k at one section end */
typedef struct {
    float t;
    float u[3];
    float j[3];
} mp_end_t;

static void section_end(const mp_axis_t ax[3], float t, mp_end_t *e)
{
    int k;
    e->t = t;
    for (k = 0; k < 3; ++k) {
        const mp_axis_t *a = &ax[k];
        e->u[k] = ((a->c3 * t + a->c2) * t + a->c1) * t + a->c0;
        e->j[k] = (a->h2 * t + a->h1) * t + a->h0;
    }
}

/* (M_k, m_k, max j_k^2) on [t1, t2] from the end values of u_k, j_k (1.33), (1.34) */
static void axis_section(const mp_axis_t *a, float t1, float t2, float ua, float ub, float ja, float jb, float *M,
                         float *m, float *J)
{
    float hi;
    float lo;
    float hi2;
    float lo2;
    float mk;
    float jm;
    if (ua > ub) {
        hi = ua;
        lo = ub;
    } else {
        hi = ub;
        lo = ua;
    }
    if (t1 < a->r1 && a->r1 < t2) {
        const float r = a->r1;
        const float ur = ((a->c3 * r + a->c2) * r + a->c1) * r + a->c0;
        if (ur > hi) {
            hi = ur;
        } else if (ur < lo) {
            lo = ur;
        }
    }
    if (t1 < a->r2 && a->r2 < t2) {
        const float r = a->r2;
        const float ur = ((a->c3 * r + a->c2) * r + a->c1) * r + a->c0;
        if (ur > hi) {
            hi = ur;
        } else if (ur < lo) {
            lo = ur;
        }
    }
    hi2 = hi * hi;
    lo2 = lo * lo;
    if (hi2 > lo2) {
        *M = hi2;
        mk = lo2;
    } else {
        *M = lo2;
        mk = hi2;
    }
    if (!(lo > 0.0f || hi < 0.0f)) {
        mk = 0.0f;
    }
    *m = mk;
    ja *= ja;
    jb *= jb;
    jm = ja > jb ? ja : jb;
    if (t1 < a->tv && a->tv < t2) {
        float jv = (a->h2 * a->tv + a->h1) * a->tv + a->h0;
        jv *= jv;
        if (jv > jm) {
            jm = jv;
        }
    }
    *J = jm;
}

int32_t mp_check_input_feasibility(const mp_primitive_t *prim, const mp_input_limits_t *limits, float dtau_s,
                                   int32_t exhaustive)
{
    const float T = prim->duration_s;
    const float fmin2 = limits->f_min_m_s2 * limits->f_min_m_s2;
    const float fmax2 = limits->f_max_m_s2 * limits->f_max_m_s2;
    const float wmax2 = limits->w_max_rad_s * limits->w_max_rad_s;
    mp_axis_t ax[3];
    /* depth first without recursion: e1 is the current section's left end, stack[top - 1] its right end;
     * a split pushes the midpoint (first half first, (1.41)-(1.42)) */
    mp_end_t stack[MP_STACK_MAX];
    mp_end_t e1;
    int32_t top;
    int32_t indet = 0;
    int k;
    if (!(dtau_s > 0.0f)) {
        return MP_INPUT_INDETERMINABLE;
    }
    /* InputLimits' own validation: a NaN limit would make every comparison false (a false "feasible") */
    if (!(MP_ISFINITE(limits->f_min_m_s2) && MP_ISFINITE(limits->f_max_m_s2) && MP_ISFINITE(limits->w_max_rad_s) &&
          limits->f_min_m_s2 >= 0.0f && limits->f_max_m_s2 > limits->f_min_m_s2 && limits->w_max_rad_s > 0.0f)) {
        return MP_ERR_ARG;
    }
    for (k = 0; k < 3; ++k) {
        const float a = prim->alpha[k];
        const float b = prim->beta[k];
        const float h2 = 0.5f * a;
        float r1;
        float r2;
        float tv;
        mp_stationary_times(h2, b, prim->gamma[k], &r1, &r2);
        /* stationary times outside (0, T) can never fall inside a section: drop them once */
        if (!(0.0f < r1 && r1 < T)) {
            r1 = MP_NANF;
        }
        if (!(0.0f < r2 && r2 < T)) {
            r2 = MP_NANF;
        }
        tv = a != 0.0f ? -b / a : MP_NANF;
        if (!(0.0f < tv && tv < T)) {
            tv = MP_NANF;
        }
        ax[k].c3 = a * MP_INV6;
        ax[k].c2 = 0.5f * b;
        ax[k].c1 = prim->gamma[k];
        ax[k].c0 = prim->a0[k] - prim->gravity[k];
        ax[k].h2 = h2;
        ax[k].h1 = b;
        ax[k].h0 = prim->gamma[k];
        ax[k].r1 = r1;
        ax[k].r2 = r2;
        ax[k].tv = tv;
    }
    section_end(ax, 0.0f, &e1);
    section_end(ax, T, &stack[0]);
    top = 1;
    while (top > 0) {
        const mp_end_t *e2 = &stack[top - 1];
        const float t1 = e1.t;
        const float t2 = e2->t;
        float f1;
        float f2;
        float M0, m0, J0, M1, m1, J1, M2, m2, J2;
        float sM;
        float sm;
        if (t2 - t1 < dtau_s) {
            if (!exhaustive) {
                return MP_INPUT_INDETERMINABLE;
            }
            indet = 1;
            e1 = *e2;
            --top;
            continue;
        }
        f1 = e1.u[0] * e1.u[0] + e1.u[1] * e1.u[1] + e1.u[2] * e1.u[2]; /* exact f^2 at the section ends */
        f2 = e2->u[0] * e2->u[0] + e2->u[1] * e2->u[1] + e2->u[2] * e2->u[2];
        if (f1 > fmax2 || f2 > fmax2) {
            return MP_INPUT_INFEASIBLE_THRUST_HIGH;
        }
        if (f1 < fmin2 || f2 < fmin2) {
            return MP_INPUT_INFEASIBLE_THRUST_LOW;
        }
        axis_section(&ax[0], t1, t2, e1.u[0], e2->u[0], e1.j[0], e2->j[0], &M0, &m0, &J0);
        axis_section(&ax[1], t1, t2, e1.u[1], e2->u[1], e1.j[1], e2->j[1], &M1, &m1, &J1);
        axis_section(&ax[2], t1, t2, e1.u[2], e2->u[2], e1.j[2], e2->j[2], &M2, &m2, &J2);
        if (M0 > fmax2 || M1 > fmax2 || M2 > fmax2) { /* (1.35) */
            return MP_INPUT_INFEASIBLE_THRUST_HIGH;
        }
        sM = M0 + M1 + M2;
        sm = m0 + m1 + m2;
        if (sM < fmin2) {
            return MP_INPUT_INFEASIBLE_THRUST_LOW;
        }
        if (sm > fmax2) {
            return MP_INPUT_INFEASIBLE_THRUST_HIGH;
        }
        /* (1.36), (1.37), (1.40) */
        if (sm < fmin2 || sM > fmax2 || !(sm > 0.0f && J0 + J1 + J2 <= wmax2 * sm)) {
            if (top == MP_STACK_MAX) { /* deeper than the static stack: undecided */
                if (!exhaustive) {
                    return MP_INPUT_INDETERMINABLE;
                }
                indet = 1;
                e1 = *e2;
                --top;
                continue;
            }
            section_end(ax, (t1 + t2) * 0.5f, &stack[top]);
            ++top;
        } else {
            e1 = *e2;
            --top;
        }
    }
    return indet ? MP_INPUT_INDETERMINABLE : MP_INPUT_FEASIBLE;
}

void mp_primitive_end_state(const mp_primitive_t *prim, float pT[3], float vT[3], float aT[3])
{
    int k;
    for (k = 0; k < 3; ++k) {
        float p;
        float v;
        float a;
        const int32_t c = prim->end_cases[k];
        if (c == MP_END_PVA) { /* fully specified: the end state is known (the common case) */
            pT[k] = prim->pf[k];
            vT[k] = prim->vf[k];
            aT[k] = prim->af[k];
            continue;
        }
        mp_end_values(prim->duration_s, prim->p0[k], prim->v0[k], prim->a0[k], prim->alpha[k], prim->beta[k],
                      prim->gamma[k], &p, &v, &a);
        pT[k] = (c & 4) ? prim->pf[k] : p;
        vT[k] = (c & 2) ? prim->vf[k] : v;
        aT[k] = (c & 1) ? prim->af[k] : a;
    }
}

static float dot3(const float n[3], const float x[3])
{
    return n[0] * x[0] + n[1] * x[1] + n[2] * x[2];
}

void mp_plane_polynomial_halves(const mp_primitive_t *prim, const float point[3], const float normal[3],
                                float first[6], float second[6])
{
    const float T = prim->duration_s;
    const float h = 0.5f * T;
    const float h2 = h * h;
    const float h3 = h2 * h;
    const float h4 = h3 * h;
    const float h5 = h4 * h;
    const float na = dot3(normal, prim->alpha);
    const float nb = dot3(normal, prim->beta);
    const float ng = dot3(normal, prim->gamma);
    float pT[3];
    float vT[3];
    float aT[3];
    float nj;
    float ns;
    mp_primitive_end_state(prim, pT, vT, aT);
    first[0] = normal[0] * (prim->p0[0] - point[0]) + normal[1] * (prim->p0[1] - point[1]) +
               normal[2] * (prim->p0[2] - point[2]);
    first[1] = dot3(normal, prim->v0) * h;
    first[2] = dot3(normal, prim->a0) * 0.5f * h2;
    first[3] = ng * MP_INV6 * h3;
    first[4] = nb * MP_INV24 * h4;
    first[5] = na * MP_INV120 * h5;
    nj = (0.5f * na * T + nb) * T + ng; /* n . jerk(T) */
    ns = na * T + nb;                   /* n . snap(T) */
    second[0] = normal[0] * (pT[0] - point[0]) + normal[1] * (pT[1] - point[1]) + normal[2] * (pT[2] - point[2]);
    second[1] = -dot3(normal, vT) * h;
    second[2] = dot3(normal, aT) * 0.5f * h2;
    second[3] = -nj * MP_INV6 * h3;
    second[4] = ns * MP_INV24 * h4;
    second[5] = -na * MP_INV120 * h5;
}

int32_t mp_check_plane(const mp_primitive_t *prim, const float point[3], const float normal[3])
{
    float first[6];
    float second[6];
    int k;
    for (k = 0; k < 3; ++k) {
        if (!(MP_ISFINITE(point[k]) && MP_ISFINITE(normal[k]))) {
            return MP_ERR_ARG;
        }
    }
    if (normal[0] == 0.0f && normal[1] == 0.0f && normal[2] == 0.0f) {
        return MP_ERR_ARG;
    }
    mp_plane_polynomial_halves(prim, point, normal, first, second);
    return mp_poly5_nonnegative_01(first) && mp_poly5_nonnegative_01(second);
}

float mp_plane_minimum(const mp_primitive_t *prim, const float point[3], const float normal[3], float *t_min_s)
{
    float first[6];
    float second[6];
    float u1;
    float u2;
    float v1;
    float v2;
    const float h = 0.5f * prim->duration_s;
    mp_plane_polynomial_halves(prim, point, normal, first, second);
    v1 = mp_poly5_min_01(first, &u1);
    v2 = mp_poly5_min_01(second, &u2);
    if (v2 < v1) {
        if (t_min_s) {
            *t_min_s = prim->duration_s - u2 * h;
        }
        return v2;
    }
    if (t_min_s) {
        *t_min_s = u1 * h;
    }
    return v1;
}
