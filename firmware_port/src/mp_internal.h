/*
 * mp_internal.h — private float32 helpers of the motion-primitive port (compiler builtins: one
 * instruction each on the Cortex-M4F with -fno-math-errno; no libm).
 */
#ifndef MP_INTERNAL_H
#define MP_INTERNAL_H

#if defined(__GNUC__) || defined(__clang__)
#define MP_SQRTF(x) __builtin_sqrtf(x)
#define MP_FABSF(x) __builtin_fabsf(x)
#define MP_COPYSIGNF(x, y) __builtin_copysignf(x, y)
#define MP_ISFINITE(x) __builtin_isfinite(x)
#define MP_NANF (__builtin_nanf(""))
#else
#include <math.h>
#define MP_SQRTF(x) sqrtf(x)
#define MP_FABSF(x) fabsf(x)
#define MP_COPYSIGNF(x, y) copysignf(x, y)
#define MP_ISFINITE(x) isfinite(x)
#define MP_NANF (NAN)
#endif

/* Reciprocals of the Taylor denominators: a multiply instead of a divide (14 cycles on the Cortex-M4F);
 * the reference divides, the results differ by <= 1 ulp. */
#define MP_INV3 0.33333333f
#define MP_INV6 0.16666667f
#define MP_INV24 0.041666668f
#define MP_INV120 0.0083333333f

#endif /* MP_INTERNAL_H */
