/*
 * fs_glr_budget_harness.c — drives the GLR propeller-loss detector port for the budget check
 * (firmware_port/budget.py) and the benchmark. Host only.
 *
 *   fs_glr_budget_harness count N   N calls of bench_glr_sample (valgrind --tool=callgrind
 *                                   --toggle-collect=bench_glr_sample counts its instructions)
 *   fs_glr_budget_harness time N    CPU ns per call, printed as "bench_glr_sample ns"
 *
 * bench_glr_sample = one 1 kHz IMU sample of fs_glr_detector_advance in fault-free hover at the P6 IMU noise
 * (gyro σ 0.1 / 0.1 / 0.5 rad/s, accelerometer σ 3 / 3 / 9 m/s²), the default parameters and the P3
 * Hummingbird, ESC telemetry with currents every sample (fs_glr_detector_note_esc_current first: the ESC current
 * cross-check learns, then tests every rotor): after the first 150 samples every call tests 4 hypotheses over the
 * full 150-onset window (the steady-state cost). Inputs from a fixed LCG, precomputed outside the calls.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fs_glr.h"

#define N_MAX 20000

static uint32_t lcg = 2027u;
static float uniform(float lo, float hi)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lo + (hi - lo) * ((float)(lcg >> 8) * (1.0f / 16777216.0f));
}

/* roughly normal: the sum of three uniforms, variance 1 */
static float noise(void)
{
    return uniform(-1.0f, 1.0f) + uniform(-1.0f, 1.0f) + uniform(-1.0f, 1.0f);
}

static float gyro[N_MAX][3];
static float accel[N_MAX][3];
static float cmd[N_MAX][4];
static float esc[N_MAX][4];
static float current[N_MAX][4];
static fs_glr_detector_t det;
static fs_glr_detector_params_t params;
static fs_propeller_loss_params_t esc_params;
static fs_glr_output_t out;
static volatile float sink;

__attribute__((noinline)) void bench_glr_sample(int i);

void bench_glr_sample(int i)
{
    fs_glr_detector_note_esc_current(&det, esc[i], current[i], 1);
    fs_glr_detector_advance(&det, gyro[i][0], gyro[i][1], gyro[i][2], accel[i][2], cmd[i], 1e-3f, esc[i], 1,
                            accel[i], &out);
    sink = out.statistic;
}

static void setup(int n)
{
    static const float hover[4] = {437.38f, -437.38f, 437.38f, -437.38f};
    int i;
    int j;
    fs_glr_detector_params_default(&params);
    fs_propeller_loss_params_default(&esc_params);
    (void)fs_glr_detector_init(&det, &params, &esc_params, &fs_glr_vehicle_default, fs_glr_thresholds_default, 0u);
    fs_glr_detector_reset_motor_model(&det, hover);
    for (i = 0; i < n; ++i) {
        for (j = 0; j < 3; ++j) {
            gyro[i][j] = 0.1f * noise();
        }
        gyro[i][2] *= 5.0f;
        accel[i][0] = 3.0f * noise();
        accel[i][1] = 3.0f * noise();
        accel[i][2] = 9.81f + 9.0f * noise();
        for (j = 0; j < 4; ++j) {
            cmd[i][j] = hover[j] * (1.0f + 0.02f * noise());
            esc[i][j] = (hover[j] < 0.0f ? -hover[j] : hover[j]) * (1.0f + 0.01f * noise());
            current[i][j] = 1.1e-5f * esc[i][j] * esc[i][j] + 0.3f + 0.2f * noise(); /* κ_τ Ω²/k_t + idle */
        }
    }
}

int main(int argc, char **argv)
{
    int n;
    int i;
    if (argc < 3) {
        fprintf(stderr, "usage: %s count|time N\n", argv[0]);
        return 2;
    }
    n = atoi(argv[2]);
    if (n < 1 || n > N_MAX) {
        fprintf(stderr, "N must be in 1..%d\n", N_MAX);
        return 2;
    }
    setup(n);
    if (argv[1][0] == 'c') {
        for (i = 0; i < n; ++i) {
            bench_glr_sample(i);
        }
        return det.failed == 0u ? 0 : 3; /* fault-free: no (false) detection */
    }
    {
        struct timespec t0;
        struct timespec t1;
        double best = 1e30;
        int rep;
        for (rep = 0; rep < 5; ++rep) {
            double ns;
            setup(n);
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t0);
            for (i = 0; i < n; ++i) {
                bench_glr_sample(i);
            }
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
            ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / n;
            best = ns < best ? ns : best;
        }
        printf("bench_glr_sample %.2f\n", best);
    }
    return 0;
}
