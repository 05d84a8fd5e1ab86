/*
 * budget_harness.c — drives the port with a deterministic synthetic hover for the budget check
 * (firmware_port/budget.py) and the benchmark (bench/bench_firmware_port.py). Host only.
 *
 *   budget_harness count N MODE   N calls of each measured function (valgrind --tool=callgrind
 *                                 --toggle-collect=<function> counts their instructions)
 *   budget_harness time N MODE    wall-clock ns per call of each, printed as "name ns"
 *
 * MODE is A or B. The inputs (gyro σ = 0.1 rad/s, accelerometer σ = 3 m/s² around the hover thrust, ESC at
 * the hover speed, ranges to the five P6 anchors with σ = 2.5 cm and a 0.5 ms delay) are precomputed
 * outside the measured calls. The filter is warmed up for 2000 steps first, so P is at its hover level.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "ekf.h"

#define N_MAX 20000

static uint32_t lcg = 12345u;
static float noise(void) /* approximately N(0, 1): sum of four uniforms, scaled */
{
    float s = 0.0f;
    int k;
    for (k = 0; k < 4; ++k) {
        lcg = lcg * 1664525u + 1013904223u;
        s += (float)(lcg >> 8) * (1.0f / 16777216.0f) - 0.5f;
    }
    return s * 1.7320508f;
}

static ekf_core_t core;
static ekf_params_t params;
static ekf_config_t cfg;
static ekf_t rt;
static ekf_rotor_input_t rotors;
static float gyro[N_MAX][3];
static float acc[N_MAX][3];
static float rng[N_MAX];
static int anc[N_MAX];
static ekf_innovation_t inn[3];

static void inputs(int n)
{
    const float pos[3] = {0.1f, -0.2f, 1.5f};
    int i;
    int k;
    for (i = 0; i < n; ++i) {
        float d = 0.0f;
        for (k = 0; k < 3; ++k) {
            gyro[i][k] = 0.1f * noise();
            acc[i][k] = 3.0f * noise();
        }
        acc[i][2] += rotors.thrust_N / params.vehicle.mass_kg;
        anc[i] = i % cfg.n_anchors;
        for (k = 0; k < 3; ++k) {
            const float e = pos[k] - cfg.anchors_W_m[anc[i]][k];
            d += e * e;
        }
        rng[i] = __builtin_sqrtf(d) + 0.025f * noise();
    }
}

/* The measured calls: noinline wrappers, so that callgrind's --toggle-collect counts exactly these N calls
 * (the warm-up and the runtime ticks call the same functions directly). */
__attribute__((noinline)) void bench_predict_accel(int i);
__attribute__((noinline)) void bench_range(int i);
__attribute__((noinline)) void bench_tick(int i, int64_t t_us);

static void predict_accel(int i)
{
    (void)ekf_predict(&core, gyro[i], &rotors, 0.001f, &params, 0);
    (void)ekf_update_accel(&core, acc[i], &rotors, 0.001f, &params, 0, inn);
}

static void range_update(int i)
{
    ekf_update_range(&core, rng[i], cfg.anchors_W_m[anc[i]], &params, 0.0005f, params.uwb_var_m2, -1, inn);
}

static void tick(int i, int64_t t_us)
{
    static const float w_hover[4] = {462.9f, 462.9f, 462.9f, 462.9f};
    (void)ekf_push_esc(&rt, t_us - 100, w_hover, 4);
    if (i % 5 == 0) {
        (void)ekf_push_range(&rt, t_us - 500, anc[i], rng[i], 0.0f);
    }
    (void)ekf_push_imu(&rt, t_us, gyro[i], acc[i]);
}

void bench_predict_accel(int i)
{
    predict_accel(i);
}

void bench_range(int i)
{
    range_update(i);
}

void bench_tick(int i, int64_t t_us)
{
    tick(i, t_us);
}

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
    const float pos[3] = {0.1f, -0.2f, 1.5f};
    const float cov[3][3] = {{0.0025f, 0.0f, 0.0f}, {0.0f, 0.0025f, 0.0f}, {0.0f, 0.0f, 0.0025f}};
    const float q[4] = {1.0f, 0.0f, 0.0f, 0.0f};
    const float zero[3] = {0.0f, 0.0f, 0.0f};
    const float w_hover[4] = {462.9f, 462.9f, 462.9f, 462.9f};
    int n;
    int i;
    int timing;
    int64_t t_us = 1000;
    if (argc < 4 || (strcmp(argv[1], "count") != 0 && strcmp(argv[1], "time") != 0)) {
        fprintf(stderr, "usage: %s count|time N A|B\n", argv[0]);
        return 2;
    }
    timing = strcmp(argv[1], "time") == 0;
    n = atoi(argv[2]);
    if (n < 1 || n > N_MAX) {
        return 2;
    }
    ekf_config_default(&cfg);
    cfg.ekf.mode = argv[3][0] == 'A' ? EKF_MODE_A : EKF_MODE_B;
    params = cfg.ekf;
    ekf_rotor_input(w_hover, 4, params.vehicle.kappa_f_N_s2, &rotors);
    inputs(N_MAX);
    ekf_initial_state(&core, pos, cov, q, &cfg.init, &params, 0.02f, zero, 0.1f, 0.3f);
    for (i = 0; i < 2000; ++i) { /* warm-up: P at its hover level */
        predict_accel(i);
        if (i % 5 == 0) {
            range_update(i);
        }
    }
    /* the runtime: at rest on the ground with ranges (initialises), then hover thrust (flight phase) */
    if (ekf_init(&rt, &cfg) != EKF_OK) {
        return 3;
    }
    for (i = 0; i < 600; ++i, t_us += 1000) {
        const float g_rest[3] = {0.0f, 0.0f, 0.0f};
        const float f_rest[3] = {0.0f, 0.0f, 9.81f};
        (void)ekf_push_range(&rt, t_us - 500, anc[i], rng[i], 0.0f);
        (void)ekf_push_imu(&rt, t_us, g_rest, f_rest);
    }
    for (i = 0; i < 2000; ++i, t_us += 1000) {
        tick(i, t_us);
    }
    if (!rt.initialised || rt.phase != EKF_PHASE_FLIGHT) {
        fprintf(stderr, "harness: runtime not in flight (initialised %d, phase %d)\n", rt.initialised, rt.phase);
        return 4;
    }
    if (!timing) {
        for (i = 0; i < n; ++i) {
            bench_predict_accel(i);
            bench_range(i);
        }
        for (i = 0; i < n; ++i, t_us += 1000) {
            bench_tick(i, t_us);
        }
        printf("ok %d\n", rt.phase);
        return 0;
    }
    {
        double t0 = now_ns();
        double t_pa;
        double t_r;
        double t_t;
        for (i = 0; i < n; ++i) {
            predict_accel(i);
        }
        t_pa = (now_ns() - t0) / n;
        t0 = now_ns();
        for (i = 0; i < n; ++i) {
            range_update(i);
        }
        t_r = (now_ns() - t0) / n;
        t0 = now_ns();
        for (i = 0; i < n; ++i, t_us += 1000) {
            tick(i, t_us);
        }
        t_t = (now_ns() - t0) / n;
        printf("predict_accel %.1f\nrange %.1f\ntick %.1f\n", t_pa, t_r, t_t);
    }
    return 0;
}
