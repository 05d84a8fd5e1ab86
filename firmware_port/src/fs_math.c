/*
 * fs_math.c — sin/cos of the failsafe port (float32, no libm): Cody-Waite reduction by π/2 to
 * r in [-π/4, π/4] and the Taylor polynomials of sin (to r^9) and cos (to r^10), truncation error below
 * 6e-9 and 1.2e-10 on that interval (under one float32 ulp of the results).
 */
#include "fs_internal.h"

#define FS_TWO_OVER_PI 0.636619772367581343f
#define FS_PIO2_HI 1.5703125f       /* π/2 to 8 significant bits: k·hi is exact for |k| < 2^16 */
#define FS_PIO2_MID 4.83826792e-4f  /* float32 of π/2 − hi */
#define FS_PIO2_LO 2.56328292e-12f  /* π/2 − hi − mid */

void fs_sincosf(float x, float *s, float *c)
{
    float r;
    float r2;
    float sp;
    float cp;
    int32_t k;
    if (!(x <= 1e5f && x >= -1e5f)) {
        *s = x - x; /* NaN for inf and NaN */
        *s = *s / *s;
        *c = *s;
        return;
    }
    k = (int32_t)(x * FS_TWO_OVER_PI + (x >= 0.0f ? 0.5f : -0.5f));
    r = (((x - (float)k * FS_PIO2_HI) - (float)k * FS_PIO2_MID) - (float)k * FS_PIO2_LO);
    r2 = r * r;
    sp = r + r * r2 * (-1.0f / 6.0f + r2 * (1.0f / 120.0f + r2 * (-1.0f / 5040.0f + r2 * (1.0f / 362880.0f))));
    cp = 1.0f + r2 * (-0.5f + r2 * (1.0f / 24.0f + r2 * (-1.0f / 720.0f + r2 * (1.0f / 40320.0f + r2 * (-1.0f / 3628800.0f)))));
    switch (k & 3) {
    case 0:
        *s = sp;
        *c = cp;
        break;
    case 1:
        *s = cp;
        *c = -sp;
        break;
    case 2:
        *s = -sp;
        *c = -cp;
        break;
    default:
        *s = -cp;
        *c = sp;
        break;
    }
}
