/*
 * mp_budget_harness.c — drives the motion-primitive port for the budget check (firmware_port/budget.py)
 * and the benchmark (bench/bench_trajectory.py). Host only.
 *
 *   mp_budget_harness count N   N calls of bench_mp_primitive (valgrind --tool=callgrind
 *                               --toggle-collect=bench_mp_primitive counts their instructions)
 *   mp_budget_harness time N    CPU ns per primitive of the same loop, printed as "bench_mp_primitive ns"
 *
 * One call = generate + input feasibility test + one plane test of one primitive of the [P1] Sec. 8
 * distribution: from rest at the origin to pf, vf, af uniform in [-2, 2]^3, T uniform in [0.2, 10] s, limits
 * 5 / 25 m/s^2 and 20 rad/s, dtau 0.02 s, the floor plane z >= -2 m. The inputs are precomputed outside
 * the measured calls (a fixed LCG).
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "mp.h"

#define N_MAX 20000

static uint32_t lcg = 2024u;
static float uniform(float lo, float hi)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lo + (hi - lo) * ((float)(lcg >> 8) * (1.0f / 16777216.0f));
}

static float pf[N_MAX][3];
static float vf[N_MAX][3];
static float af[N_MAX][3];
static float T[N_MAX];
static const float zero[3] = {0.0f, 0.0f, 0.0f};
static const float point[3] = {0.0f, 0.0f, -2.0f};
static const float normal[3] = {0.0f, 0.0f, 1.0f};
static const mp_input_limits_t limits = {5.0f, 25.0f, 20.0f};
static volatile int32_t sink;

__attribute__((noinline)) void bench_mp_primitive(int i);

void bench_mp_primitive(int i)
{
    mp_primitive_t prim;
    int32_t v;
    (void)mp_generate_primitive(&prim, zero, zero, zero, T[i], pf[i], vf[i], af[i], 0);
    v = mp_check_input_feasibility(&prim, &limits, MP_DEFAULT_DTAU_S, 0);
    sink = v + 4 * mp_check_plane(&prim, point, normal);
}

int main(int argc, char **argv)
{
    int n;
    int i;
    int k;
    if (argc < 3) {
        fprintf(stderr, "usage: %s count|time N\n", argv[0]);
        return 2;
    }
    n = atoi(argv[2]);
    if (n < 1 || n > N_MAX) {
        fprintf(stderr, "N must be in 1..%d\n", N_MAX);
        return 2;
    }
    for (i = 0; i < n; ++i) {
        for (k = 0; k < 3; ++k) {
            pf[i][k] = uniform(-2.0f, 2.0f);
            vf[i][k] = uniform(-2.0f, 2.0f);
            af[i][k] = uniform(-2.0f, 2.0f);
        }
        T[i] = uniform(0.2f, 10.0f);
    }
    if (argv[1][0] == 'c') {
        for (i = 0; i < n; ++i) {
            bench_mp_primitive(i);
        }
        return 0;
    }
    {
        struct timespec t0;
        struct timespec t1;
        double best = 1e30;
        int rep;
        for (rep = 0; rep < 5; ++rep) {
            double ns;
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t0);
            for (i = 0; i < n; ++i) {
                bench_mp_primitive(i);
            }
            clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
            ns = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / n;
            if (ns < best) {
                best = ns;
            }
        }
        printf("bench_mp_primitive %.2f\n", best);
    }
    return 0;
}
