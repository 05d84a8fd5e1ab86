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

/* P(i, j) of a covariance stored as its upper triangle (the lower triangle is scratch): with constant
 * indices (unrolled loops) the choice is made at compile time. */
#define EKF_PU(P, i, j) ((i) <= (j) ? (P)[i][j] : (P)[j][i])

/* Size builds (-Os, the MCU object) mirror P into its lower triangle before the predict and the
 * accelerometer's gains and then read it plainly: with run-time indices EKF_PU would cost a branch per
 * read. The values read are the same, so both builds compute bit-identical results (tested). */
#if defined(__OPTIMIZE_SIZE__)
#define EKF_SIZE_BUILD 1
#define EKF_PR(P, i, j) ((P)[i][j])
#else
#define EKF_SIZE_BUILD 0
#define EKF_PR(P, i, j) EKF_PU(P, i, j)
#endif

/* Below this angle sin φ/φ and friends use their Taylor series (three terms: error < φ⁶/5040 ≈ 1e-14,
 * far below float32 resolution). The Python reference switches at 1e-3 rad with two terms; in float32
 * both give the same value to the last bit, and the series is cheaper than sin/cos. */
#define EKF_SERIES_ANGLE 0.02f

/* 1 if every one of the n values is finite: 0·v is 0 for finite v and NaN for NaN/inf, so one sum
 * carries the verdict (one multiply-add per value, no branch). Inlined in speed builds; one out-of-line copy
 * (supervisor.c) in size builds, like ekf_copy_bytes and ekf_us_to_s below. */
#if defined(__OPTIMIZE_SIZE__)
int ekf_all_finite(const float *v, uint32_t n);
void ekf_copy_bytes(void *dst, const void *src, uint32_t n);
float ekf_us_to_s(int64_t us);
#define EKF_SHARED_HELPERS 0
#else
#define EKF_SHARED_HELPERS 1
#endif

#if EKF_SHARED_HELPERS || defined(EKF_DEFINE_HELPERS)
#if EKF_SHARED_HELPERS
#define EKF_HELPER static inline
#else
#define EKF_HELPER
#endif
EKF_HELPER int ekf_all_finite(const float *v, uint32_t n)
{
    float acc = 0.0f;
    uint32_t i;
    for (i = 0u; i < n; ++i) {
        acc += 0.0f * v[i];
    }
    return acc == 0.0f;
}

/* Byte copy: a struct assignment this size would make the compiler call memcpy (no libc; the build also
 * passes -fno-tree-loop-distribute-patterns so that this loop is not turned into one). */
EKF_HELPER void ekf_copy_bytes(void *dst, const void *src, uint32_t n)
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
EKF_HELPER float ekf_us_to_s(int64_t us)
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
#endif

/* sin and cos of x (rad), float32, no libm (defined in ekf_core.c). */
void ekf_sincosf(float x, float *s, float *c);

#if defined(__GNUC__) || defined(__clang__)
#define EKF_NOINLINE __attribute__((noinline))
#else
#define EKF_NOINLINE
#endif

/* Small-kernel inlining: forced in speed builds (the 3×3 helpers then see constant strides and flags),
 * left to the compiler in size builds (one out-of-line copy each). */
#if defined(__GNUC__) && !defined(__OPTIMIZE_SIZE__)
#define EKF_KERNEL static inline __attribute__((always_inline))
#else
#define EKF_KERNEL static
#endif

/* Out of line in size builds only (a helper with several callers), inlined in speed builds. */
#if defined(__OPTIMIZE_SIZE__)
#define EKF_SIZE_NOINLINE EKF_NOINLINE
#else
#define EKF_SIZE_NOINLINE
#endif

/* Unroll the fixed-length 9-element loops in speed builds (GCC ≥ 8); size builds (-Os, the MCU object)
 * keep them as loops. */
#define EKF_PRAGMA(x) _Pragma(#x)
#if defined(__GNUC__) && !defined(__clang__) && !defined(__OPTIMIZE_SIZE__) && __GNUC__ >= 8
#define EKF_UNROLL EKF_PRAGMA(GCC unroll 9)
#else
#define EKF_UNROLL
#endif

#endif /* EKF_MATH_H */
