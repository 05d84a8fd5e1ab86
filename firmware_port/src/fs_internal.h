/*
 * fs_internal.h — private float32 helpers of the failsafe port: square root (the compiler builtin, one
 * VSQRT.F32 on the Cortex-M4F with -fno-math-errno), infinity, finiteness and its own sin/cos (no libm;
 * the module shares no symbol with the estimator or the motion primitive).
 */
#ifndef FS_INTERNAL_H
#define FS_INTERNAL_H

#include "fs.h"

#if defined(__GNUC__) || defined(__clang__)
#define FS_SQRTF(x) __builtin_sqrtf(x)
#define FS_ISFINITE(x) __builtin_isfinite(x)
#define FS_INFF (__builtin_inff())
#else
#include <math.h>
#define FS_SQRTF(x) sqrtf(x)
#define FS_ISFINITE(x) isfinite(x)
#define FS_INFF (INFINITY)
#endif

/* sin and cos of x (rad), float32: within 2 ulp for |x| <= 100 rad (the
 * angles here stay within ±π), degrading with |x|; NaN for |x| > 1e5 rad, inf or NaN. */
void fs_sincosf(float x, float *s, float *c);

#endif /* FS_INTERNAL_H */
