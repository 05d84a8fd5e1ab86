/*
 * mp.h — C99 float32 port of the [P1] motion primitive (companion/trajectory): per-axis minimum-jerk
 * generation (1.21)-(1.26), (1.61)-(1.67), the recursive input feasibility test ([P1] §4.1, the published
 * code's logic, companion/trajectory/feasibility.py `logic="code"`) and the plane (position) test
 * ([P1] §4.2, both halves of [0, T] expanded about their own end state). Static memory only: no heap, no
 * recursion, no double, no libm.
 *
 * Names mirror the Python reference 1:1 with an `mp_` prefix (generate_primitive -> mp_generate_primitive,
 * axis_coefficients -> mp_axis_coefficients, axis_cost -> mp_axis_cost, end_values -> mp_end_values,
 * stationary_times -> mp_stationary_times, check_input_feasibility -> mp_check_input_feasibility,
 * plane_polynomial_halves -> mp_plane_polynomial_halves, primitive_end_state -> mp_primitive_end_state,
 * check_plane -> mp_check_plane, plane_minimum -> mp_plane_minimum, poly5_min_01 -> mp_poly5_min_01,
 * poly5_nonnegative_01 -> mp_poly5_nonnegative_01). mp_primitive_t holds one row of
 * companion.trajectory.PrimitiveBatch, same field names, same order.
 *
 * Frames and units: world frame W (ENU, z up), SI units (m, s); gravity is a parameter.
 */
#ifndef MP_H
#define MP_H

#include <stdint.h>

#include "mp_generated.h"

#ifdef __cplusplus
extern "C" {
#endif

#define MP_OK 0
#define MP_ERR_ARG (-1) /* argument outside its domain (T <= 0 or not finite, non-finite state, zero normal) */

/* Step tolerance of the root isolation on s in [0, 1]. The Python reference uses 1e-14 (float64); float32
 * resolves s to 6e-8 near 1, so the iteration stops at 4 ulp(1). MP_MAX_ITERATIONS still bounds it. */
#define MP_STEP_TOLERANCE 4.8e-7f

/* One primitive: a row of PrimitiveBatch. pf, vf, af are the specified end components, NaN where free
 * (end_cases says which); the plane test reads them as the exact end state. */
typedef struct {
    float duration_s;
    float p0[3];
    float v0[3];
    float a0[3];
    float alpha[3]; /* m/s^5 (1.21) */
    float beta[3];  /* m/s^4 */
    float gamma[3]; /* m/s^3 */
    float gravity[3];
    int8_t end_cases[3]; /* MP_END_* per axis */
    float pf[3];
    float vf[3];
    float af[3];
} mp_primitive_t;

/* ---- motion_primitive.py ---- */
void mp_axis_coefficients(int32_t end_case, float T, float p0, float v0, float a0, float pf, float vf, float af,
                          float *alpha, float *beta, float *gamma);
float mp_axis_cost(float T, float alpha, float beta, float gamma);
void mp_end_values(float T, float p0, float v0, float a0, float alpha, float beta, float gamma, float *p, float *v,
                   float *a);
/* pf, vf, af: NaN = free component (NULL = all free); gravity NULL = (0, 0, -MP_GRAVITY_M_S2).
 * Returns MP_OK, or MP_ERR_ARG (T not finite and > 0, a non-finite state, an infinite end component). */
int32_t mp_generate_primitive(mp_primitive_t *prim, const float p0[3], const float v0[3], const float a0[3],
                              float duration_s, const float pf[3], const float vf[3], const float af[3],
                              const float gravity[3]);
float mp_cost(const mp_primitive_t *prim);

/* ---- polynomial.py ---- */
float mp_poly5_min_01(const float d[6], float *s_min);
int32_t mp_poly5_nonnegative_01(const float d[6]);

/* ---- feasibility.py ---- */
void mp_stationary_times(float h2, float h1, float h0, float *r1, float *r2);
/* Returns MP_INPUT_*; exhaustive as in the Python reference. A primitive needing more than MP_STACK_MAX
 * nested sections (T / dtau_s > 2^14) is INDETERMINABLE. dtau_s must be > 0 (else INDETERMINABLE); limits
 * outside InputLimits' domain (non-finite, f_min < 0, f_max <= f_min, w_max <= 0) give MP_ERR_ARG. */
int32_t mp_check_input_feasibility(const mp_primitive_t *prim, const mp_input_limits_t *limits, float dtau_s,
                                   int32_t exhaustive);
void mp_primitive_end_state(const mp_primitive_t *prim, float pT[3], float vT[3], float aT[3]);
void mp_plane_polynomial_halves(const mp_primitive_t *prim, const float point[3], const float normal[3],
                                float first[6], float second[6]);
/* 1: n . (x(t) - P) >= 0 on all of [0, T] (touching allowed); 0: violated; MP_ERR_ARG: zero normal or a
 * non-finite point / normal. */
int32_t mp_check_plane(const mp_primitive_t *prim, const float point[3], const float normal[3]);
/* Exact minimum of n . (x(t) - P) on [0, T] (float32) and a time attaining it. */
float mp_plane_minimum(const mp_primitive_t *prim, const float point[3], const float normal[3], float *t_min_s);

/* ---- batch entry point (generate + input test + plane test of n candidates) ----
 * Arrays are row-major n x 3 (p0, v0, a0, pf, vf, af; pf/vf/af may be NULL = all free), duration_s n.
 * For candidate i: input_verdict[i] = MP_INPUT_* (or -1: invalid arguments), plane_ok[i] = 1/0 (0 when
 * invalid), cost[i] = J_Sigma (may be NULL). point/normal NULL: no plane test (plane_ok = 1). Returns the
 * number of invalid candidates. */
int32_t mp_evaluate_batch(int32_t n, const float *p0, const float *v0, const float *a0, const float *duration_s,
                          const float *pf, const float *vf, const float *af, const float gravity[3],
                          const mp_input_limits_t *limits, float dtau_s, const float point[3], const float normal[3],
                          int8_t *input_verdict, uint8_t *plane_ok, float *cost);

#ifdef __cplusplus
}
#endif

#endif /* MP_H */
