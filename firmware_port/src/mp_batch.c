/*
 * mp_batch.c — one call for n candidates: generate, input test and plane test each (the C counterpart of
 * companion/trajectory/batch.py's generate_batch + check_input_feasibility_batch + check_plane_batch).
 */
#include "mp.h"

int32_t mp_evaluate_batch(int32_t n, const float *p0, const float *v0, const float *a0, const float *duration_s,
                          const float *pf, const float *vf, const float *af, const float gravity[3],
                          const mp_input_limits_t *limits, float dtau_s, const float point[3], const float normal[3],
                          int8_t *input_verdict, uint8_t *plane_ok, float *cost)
{
    int32_t i;
    int32_t invalid = 0;
    mp_primitive_t prim;
    for (i = 0; i < n; ++i) {
        const int32_t o = 3 * i;
        int32_t plane = 1;
        if (mp_generate_primitive(&prim, p0 + o, v0 + o, a0 + o, duration_s[i], pf ? pf + o : 0, vf ? vf + o : 0,
                                  af ? af + o : 0, gravity) != MP_OK) {
            input_verdict[i] = -1;
            plane_ok[i] = 0u;
            if (cost) {
                cost[i] = 0.0f;
            }
            ++invalid;
            continue;
        }
        input_verdict[i] = (int8_t)mp_check_input_feasibility(&prim, limits, dtau_s, 0);
        if (input_verdict[i] < 0) { /* invalid limits */
            ++invalid;
        }
        if (point && normal) {
            plane = mp_check_plane(&prim, point, normal);
            if (plane < 0) {
                if (input_verdict[i] >= 0) {
                    ++invalid;
                }
                input_verdict[i] = -1;
                plane = 0;
            }
        }
        plane_ok[i] = (uint8_t)plane;
        if (cost) {
            cost[i] = mp_cost(&prim);
        }
    }
    return invalid;
}
