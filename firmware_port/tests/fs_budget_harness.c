/*
 * fs_budget_harness.c — drives the failsafe port for the budget check (firmware_port/budget.py) and the
 * benchmark (bench/bench_firmware_port.py). Host only.
 *
 *   fs_budget_harness count N   N calls of bench_fs_tick, then N / 80 of bench_fs_update (valgrind
 *                               --tool=callgrind --toggle-collect=bench_fs_tick --toggle-collect=bench_fs_update
 *                               counts their instructions)
 *   fs_budget_harness time N    CPU ns per call of the same loops, printed as "bench_fs_tick ns" and
 *                               "bench_fs_update ns"
 *
 * bench_fs_tick = one 800 Hz failsafe tick (fs_tick: lateral-estimator propagate, supervisor step,
 * emergency command) of a positioning loss: NORMAL -> EMERGENCY_HOVER at the first tick, 2 s of emergency
 * hover (1600 ticks), then CRASH_LANDING from 1.5 m; bench_fs_update = one delay-compensated offboard
 * update (4.21)-(4.22) over the thesis' N = 21 stored steps. Inputs come from a fixed LCG, precomputed
 * outside the measured calls.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fs.h"

#define N_MAX 20000

static uint32_t lcg = 2024u;
static float uniform(float lo, float hi)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lo + (hi - lo) * ((float)(lcg >> 8) * (1.0f / 16777216.0f));
}

static float gyro[N_MAX][3];
static float accel[N_MAX][2];
static float coll[N_MAX];
static fs_offboard_update_t upd[N_MAX];
static fs_lateral_estimator_t est;
static fs_lateral_estimator_params_t lat_params;
static fs_supervisor_params_t sup_params;
static fs_emergency_params_t em_params;
static fs_supervisor_state_t state;
static fs_supervisor_inputs_t inputs;
static fs_supervisor_actions_t actions;
static fs_rate_thrust_command_t cmd;
static volatile float sink;

__attribute__((noinline)) void bench_fs_tick(int i);
__attribute__((noinline)) void bench_fs_update(int i);

void bench_fs_tick(int i)
{
    fs_tick(&est, gyro[i], accel[i], coll[i], &state, &inputs, (float)i * 1.25e-3f, &sup_params, &em_params, &actions,
            &cmd);
    sink = cmd.collective_m_s2;
}

void bench_fs_update(int i)
{
    fs_lateral_estimate_t e;
    (void)fs_lateral_estimator_apply_update(&est, &upd[i], FS_AGE_DEFAULT, &e);
    sink = e.velocity_x_m_s;
}

static void setup(int n)
{
    int i;
    fs_lateral_estimator_params_default(&lat_params);
    fs_supervisor_params_default(&sup_params);
    fs_emergency_params_default(&em_params);
    (void)fs_lateral_estimator_init(&est, &lat_params, 0);
    fs_supervisor_initial_state(&state, 0.0f);
    inputs.positioning_ok = 0u;
    inputs.last_ground_command_s = 0.0f;
    inputs.last_update_s = 0.0f;
    inputs.last_data_s = 0.0f;
    inputs.height_m = 1.5f;
    inputs.failed_propellers = 0u;
    inputs.airborne = 1u;
    inputs.armed = 1u;
    for (i = 0; i < n; ++i) {
        gyro[i][0] = uniform(-0.5f, 0.5f);
        gyro[i][1] = uniform(-0.5f, 0.5f);
        gyro[i][2] = uniform(-0.1f, 0.1f);
        accel[i][0] = uniform(-5.0f, 5.0f);
        accel[i][1] = uniform(-5.0f, 5.0f);
        coll[i] = uniform(9.0f, 10.5f);
        upd[i].velocity_x_m_s = uniform(-1.0f, 1.0f);
        upd[i].velocity_y_m_s = uniform(-1.0f, 1.0f);
        upd[i].pitch_rad = uniform(-0.3f, 0.3f);
        upd[i].roll_rad = uniform(-0.3f, 0.3f);
        upd[i].yaw_rad = uniform(-3.0f, 3.0f);
        upd[i].height_m = uniform(0.5f, 2.0f);
    }
}

static void run(int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        bench_fs_tick(i);
    }
    for (i = 0; i < n / 80; ++i) {
        bench_fs_update(i);
    }
}

int main(int argc, char **argv)
{
    int n;
    if (argc < 3) {
        fprintf(stderr, "usage: %s count|time N\n", argv[0]);
        return 2;
    }
    n = atoi(argv[2]);
    if (n < 80 || n > N_MAX) {
        fprintf(stderr, "N must be in 80..%d\n", N_MAX);
        return 2;
    }
    setup(n);
    if (argv[1][0] == 'c') {
        run(n);
        return 0;
    }
    {
        struct timespec t0;
        struct timespec t1;
        double best_tick = 1e30;
        double best_update = 1e30;
        int rep;
        int i;
        for (rep = 0; rep < 5; ++rep) {
            double ns;
            setup(n);
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t0);
            for (i = 0; i < n; ++i) {
                bench_fs_tick(i);
            }
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
            ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / n;
            best_tick = ns < best_tick ? ns : best_tick;
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t0);
            for (i = 0; i < n / 80; ++i) {
                bench_fs_update(i);
            }
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
            ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (n / 80);
            best_update = ns < best_update ? ns : best_update;
        }
        printf("bench_fs_tick %.2f\nbench_fs_update %.2f\n", best_tick, best_update);
    }
    return 0;
}
