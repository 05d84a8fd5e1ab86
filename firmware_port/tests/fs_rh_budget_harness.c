/*
 * fs_rh_budget_harness.c — drives the [P3] relaxed-hover port for the budget check (firmware_port/budget.py)
 * and the benchmark. Host only.
 *
 *   fs_rh_budget_harness count N   N calls of bench_rh_tick (valgrind --tool=callgrind
 *                                  --toggle-collect=bench_rh_tick counts its instructions)
 *   fs_rh_budget_harness time N    CPU ns per call, printed as "bench_rh_tick ns"
 *
 * bench_rh_tick = one 500 Hz relaxed-hover tick (fs_relaxed_hover_tick on the committed table) after the
 * loss of propeller 4: the spin-up on the opposing pair while the spin rate ramps up over the first 0.5 s,
 * the hand-over, then the minimum-power hover, with the integral term on and a position error, attitude
 * and rates drawn from a fixed LCG, precomputed outside the measured calls.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "fs_relaxed.h"

#define N_MAX 20000

static uint32_t lcg = 2026u;
static float uniform(float lo, float hi)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lo + (hi - lo) * ((float)(lcg >> 8) * (1.0f / 16777216.0f));
}

static fs_vehicle_state_t states[N_MAX];
static fs_position_reference_t ref;
static fs_relaxed_hover_params_t params;
static fs_relaxed_memory_t memory;
static fs_motor_command_t cmd;
static volatile float sink;

__attribute__((noinline)) void bench_rh_tick(int i);

void bench_rh_tick(int i)
{
    (void)fs_relaxed_hover_tick(&fs_relaxed_table_default, 0x8u, &memory, &states[i], &ref, &params, 2e-3f, &cmd);
    sink = cmd.thrust_N[0];
}

static void setup(int n)
{
    int i;
    int j;
    const int32_t k = fs_relaxed_find_case(&fs_relaxed_table_default, 0xau); /* the spin-up pair {1, 3} */
    const fs_failure_case_t *sc = &fs_relaxed_table_default.cases[k];
    fs_relaxed_hover_params_default(&params);
    params.position_integral_gain_1_s = 0.3f;
    fs_relaxed_memory_init(&memory);
    for (j = 0; j < 3; ++j) {
        ref.position_m[j] = 0.0f;
        ref.velocity_m_s[j] = 0.0f;
        ref.accel_m_s2[j] = 0.0f;
    }
    ref.position_m[2] = 2.0f;
    ref.has_vertical_accel = 0u;
    ref.vertical_accel_m_s2 = 0.0f;
    ref.use_position_feedback = 1u;
    for (i = 0; i < n; ++i) {
        const float ramp = i < 250 ? (float)i / 250.0f : 1.0f;
        const float a = uniform(-0.1f, 0.1f);
        const float b = uniform(-0.1f, 0.1f);
        fs_vehicle_state_t *s = &states[i];
        for (j = 0; j < 3; ++j) {
            s->position_m[j] = uniform(-0.3f, 0.3f);
            s->velocity_m_s[j] = uniform(-0.3f, 0.3f);
            s->body_rate_rad_s[j] = sc->thrust_direction_B[j] * sc->solution_spin_rate_rad_s * ramp
                                    + uniform(-0.5f, 0.5f);
        }
        s->position_m[2] += 2.0f;
        /* a small tilt (first order in a, b; the controller takes any matrix) */
        s->R_WB[0][0] = 1.0f;
        s->R_WB[0][1] = 0.0f;
        s->R_WB[0][2] = b;
        s->R_WB[1][0] = 0.0f;
        s->R_WB[1][1] = 1.0f;
        s->R_WB[1][2] = -a;
        s->R_WB[2][0] = -b;
        s->R_WB[2][1] = a;
        s->R_WB[2][2] = 1.0f;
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
            bench_rh_tick(i);
        }
        return memory.phase == FS_RH_PHASE_HOVER ? 0 : 3; /* the run must reach the hover phase */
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
                bench_rh_tick(i);
            }
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
            ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / n;
            best = ns < best ? ns : best;
        }
        printf("bench_rh_tick %.2f\n", best);
    }
    return 0;
}
