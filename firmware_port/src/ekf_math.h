/*
 * ekf_math.h — private float32 helpers of the port: square root (the compiler builtin, a single
 * VSQRT.F32 on the Cortex-M4F with -fno-math-errno), own sin/cos approximations (no libm), finiteness.
 */
#ifndef EKF_MATH_H
#define EKF_MATH_H

#include <stdint.h>

#if defined(__GNUC__) || defined(__clang__)
#define EKF_SQRTF(x) __builtin_sqrtf(x)
#define EKF_ISFINITE(x) __builtin_isfinite(x)
#define EKF_INFF (__builtin_inff())
#define EKF_NANF (__builtin_nanf(""))
#else
#include <math.h>
#define EKF_SQRTF(x) sqrtf(x)
#define EKF_ISFINITE(x) isfinite(x)
#define EKF_INFF (INFINITY)
#define EKF_NANF (NAN)
#endif

#define EKF_PI_F 3.14159265358979323846f

/* Below this angle sin φ/φ and friends use their Taylor series (three terms: error < φ⁶/5040 ≈ 1e-14,
 * far below float32 resolution). The Python reference switches at 1e-3 rad with two terms; in float32
 * both give the same value to the last bit, and the series is cheaper than sin/cos. */
#define EKF_SERIES_ANGLE 0.02f

/* 1 if every one of the n values is finite: 0·v is 0 for finite v and NaN for NaN/inf, so one sum
 * carries the verdict (one multiply-add per value, no branch). */
static inline int ekf_all_finite(const float *v, uint32_t n)
{
    float acc = 0.0f;
    uint32_t i;
    for (i = 0u; i < n; ++i) {
        acc += 0.0f * v[i];
    }
    return acc == 0.0f;
}

/* sin and cos of x (rad), float32, no libm (defined in ekf_core.c). */
void ekf_sincosf(float x, float *s, float *c);

#if defined(__GNUC__) || defined(__clang__)
#define EKF_NOINLINE __attribute__((noinline))
#else
#define EKF_NOINLINE
#endif

/* Byte copy: a struct assignment this size would make the compiler call memcpy (no libc; the build also
 * passes -fno-tree-loop-distribute-patterns so that this loop is not turned into one). */
static inline void ekf_copy_bytes(void *dst, const void *src, uint32_t n)
{
    uint8_t *d = (uint8_t *)dst;
    const uint8_t *s = (const uint8_t *)src;
    uint32_t i;
    for (i = 0u; i < n; ++i) {
        d[i] = s[i];
    }
}

/* An int64 microsecond span as float seconds without the int64 → float library helper (__aeabi_l2f):
 * split into 2^20 µs units and a remainder, each converted from int32 (VCVT). Saturates at ±2^50 µs. */
static inline float ekf_us_to_s(int64_t us)
{
    const int64_t lim = (int64_t)1 << 50;
    int64_t m;
    float v;
    int neg;
    if (us > lim) {
        us = lim;
    } else if (us < -lim) {
        us = -lim;
    }
    neg = us < 0;
    m = neg ? -us : us;
    v = (float)(int32_t)(m >> 20) * 1.048576f + (float)(int32_t)(m & 0xFFFFF) * 1e-6f;
    return neg ? -v : v;
}

#endif /* EKF_MATH_H */
