/*
 * fs_relaxed_hover.c — the [P3] relaxed-hover controller (mirrors companion/failsafe/relaxed_hover.py):
 * position loop ([P3] §4.1) -> (3.20) f_Σ and n_des -> ξ of (3.24) -> u = −K ξ -> §3.8 motor forces ->
 * inverse (3.4) speeds, body-relative (Ω = s − r); the spin-up schedule of select_case first flies the
 * untilted case of tables.spin_up_set (precomputed per case in the table: `spin_up`), with the gain
 * scheduled on the measured spin (relaxed_hover.spin_up_gain; the designs are the table's `spin_up_gain`).
 */
#include "fs_internal.h"
#include "fs_relaxed.h"

void fs_relaxed_memory_init(fs_relaxed_memory_t *memory)
{
    int32_t i;
    for (i = 0; i < 3; ++i) {
        memory->position_error_integral_m_s[i] = 0.0f;
    }
    memory->phase = FS_RH_PHASE_SPIN_UP;
    memory->in_band_s = 0.0f;
    memory->has_spin_up_failed = 0u;
    memory->spin_up_failed = 0u;
}

int32_t fs_relaxed_find_case(const fs_failure_table_t *table, uint32_t failed)
{
    int32_t k;
    int32_t n = table->n_cases < FS_RH_CASES_MAX ? table->n_cases : FS_RH_CASES_MAX;
    for (k = 0; k < n; ++k) {
        if (table->cases[k].failed == failed) {
            return k;
        }
    }
    return -1;
}

static float fs_rh_clip(float x, float lim)
{
    return x > lim ? lim : (x < -lim ? -lim : x);
}

void fs_relaxed_desired_acceleration(const fs_vehicle_state_t *state, const fs_position_reference_t *ref,
                                     const fs_relaxed_hover_params_t *params, fs_relaxed_memory_t *memory,
                                     float dt_s, float accel_des_m_s2[3])
{
    const float wn = params->position_omega_n_rad_s;
    const float zeta = params->position_zeta;
    const float kp = wn * wn;
    int32_t i;
    for (i = 0; i < 3; ++i) {
        const float err = state->position_m[i] - ref->position_m[i];
        float a = 0.0f; /* no position estimate: thrust direction vertical */
        if (ref->use_position_feedback) {
            a = ref->accel_m_s2[i] - 2.0f * zeta * wn * (state->velocity_m_s[i] - ref->velocity_m_s[i]) - kp * err;
            if (params->position_integral_gain_1_s > 0.0f) {
                const float ki = params->position_integral_gain_1_s * kp;
                float a_int;
                memory->position_error_integral_m_s[i] += err * dt_s;
                a_int = fs_rh_clip(ki * memory->position_error_integral_m_s[i], params->integral_limit_m_s2);
                memory->position_error_integral_m_s[i] = a_int / ki;
                a -= a_int;
            }
        }
        accel_des_m_s2[i] = a;
    }
    if (ref->has_vertical_accel) {
        accel_des_m_s2[2] = ref->vertical_accel_m_s2;
    }
}

float fs_relaxed_thrust_and_direction(const float accel_des_m_s2[3], const fs_failure_table_t *table,
                                      const fs_failure_case_t *fcase, const fs_relaxed_hover_params_t *params,
                                      float n_des_W[3])
{
    float t[3];
    float s;
    float c;
    float horiz;
    float max_h;
    float norm;
    t[0] = accel_des_m_s2[0];
    t[1] = accel_des_m_s2[1];
    t[2] = accel_des_m_s2[2] + table->gravity_m_s2; /* ã_des − g */
    horiz = FS_SQRTF(t[0] * t[0] + t[1] * t[1]);
    t[2] = t[2] > 1e-3f ? t[2] : 1e-3f;
    fs_sincosf(params->max_tilt_rad, &s, &c);
    max_h = t[2] * (s / c);
    if (horiz > max_h) { /* keep the vertical component, shorten the horizontal one */
        t[0] = t[0] * max_h / horiz;
        t[1] = t[1] * max_h / horiz;
    }
    norm = FS_SQRTF(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    n_des_W[0] = t[0] / norm;
    n_des_W[1] = t[1] / norm;
    n_des_W[2] = t[2] / norm;
    return table->mass_kg * norm / fcase->thrust_direction_B[2]; /* (3.20) */
}

void fs_relaxed_reduced_attitude_error(const fs_failure_case_t *fcase, const float R_WB[3][3],
                                       const float body_rate_rad_s[3], const float n_des_W[3], float xi[5])
{
    float nb[3];
    float eta[3];
    float alpha[3];
    int32_t i;
    int32_t j;
    for (i = 0; i < 3; ++i) { /* R_WBᵀ n_des^E */
        nb[i] = R_WB[0][i] * n_des_W[0] + R_WB[1][i] * n_des_W[1] + R_WB[2][i] * n_des_W[2];
    }
    for (i = 0; i < 3; ++i) {
        eta[i] = 0.0f;
        alpha[i] = 0.0f;
        for (j = 0; j < 3; ++j) {
            eta[i] += fcase->C_CB[i][j] * nb[j];                 /* (3.23) */
            alpha[i] += fcase->C_CB[i][j] * body_rate_rad_s[j];  /* (3.22) */
        }
    }
    xi[0] = eta[0];
    xi[1] = eta[1];
    xi[2] = alpha[0];
    xi[3] = alpha[1];
    xi[4] = alpha[2] - fcase->model_spin_rate_rad_s;
}

int32_t fs_relaxed_motor_command(const fs_failure_table_t *table, const fs_failure_case_t *fcase,
                                 float total_thrust_N, const float u_N[], float yaw_rate_rad_s,
                                 const fs_relaxed_hover_params_t *params, float thrust_N[], float speed_rad_s[])
{
    const float scale = total_thrust_N / fcase->f_bar_sum_N;
    const float lo = table->thrust_min_N;
    const float hi = table->thrust_max_N;
    int32_t saturated = 0;
    int32_t i;
    int32_t j;
    for (i = 0; i < table->n_rotors && i < FS_RH_ROTORS_MAX; ++i) {
        thrust_N[i] = 0.0f;
        speed_rad_s[i] = 0.0f;
    }
    for (i = 0; i < fcase->n_active; ++i) {
        float f = fcase->f_bar_N[i] * scale; /* (3.25)-(3.26), §3.8 */
        float q;
        float s;
        for (j = 0; j < fcase->n_inputs; ++j) {
            f += fcase->input_map[i][j] * u_N[j];
        }
        if (params->saturate_thrust) {
            const float clipped = f < lo ? lo : (f > hi ? hi : f);
            saturated |= clipped != f;
            f = clipped;
        } else if (f < 0.0f) {
            f = 0.0f;
        }
        q = f / fcase->kappa_f[i]; /* inverse of (3.4): s = sgn(q) sqrt(|q|) */
        s = q < 0.0f ? -FS_SQRTF(-q) : (q > 0.0f ? FS_SQRTF(q) : 0.0f);
        thrust_N[fcase->active[i]] = f;
        speed_rad_s[fcase->active[i]] = s - yaw_rate_rad_s; /* body-relative */
    }
    return saturated;
}

/* relaxed_hover_step with the gain rows `gain` (the case's own, or the spin-up schedule's). */
static void fs_rh_step(const fs_failure_table_t *table, int32_t case_index, fs_relaxed_memory_t *memory,
                       const fs_vehicle_state_t *state, const fs_position_reference_t *ref,
                       const fs_relaxed_hover_params_t *params, float dt_s, const float (*gain)[5],
                       fs_motor_command_t *out)
{
    const fs_failure_case_t *fc = &table->cases[case_index];
    int32_t i;
    int32_t j;
    fs_relaxed_desired_acceleration(state, ref, params, memory, dt_s, out->accel_des_m_s2);
    out->total_thrust_N = fs_relaxed_thrust_and_direction(out->accel_des_m_s2, table, fc, params, out->n_des_W);
    fs_relaxed_reduced_attitude_error(fc, state->R_WB, state->body_rate_rad_s, out->n_des_W, out->xi);
    out->n_inputs = fc->n_inputs;
    for (i = 0; i < FS_RH_INPUTS_MAX; ++i) {
        out->u_N[i] = 0.0f;
    }
    for (i = 0; i < fc->n_inputs; ++i) { /* u = −K ξ */
        float u = 0.0f;
        for (j = 0; j < 5; ++j) {
            u -= gain[i][j] * out->xi[j];
        }
        out->u_N[i] = u;
    }
    out->saturated = (uint8_t)fs_relaxed_motor_command(table, fc, out->total_thrust_N, out->u_N,
                                                       state->body_rate_rad_s[2], params, out->thrust_N,
                                                       out->speed_rad_s);
    out->failed_set = fc->failed;
}

void fs_relaxed_hover_step(const fs_failure_table_t *table, int32_t case_index, fs_relaxed_memory_t *memory,
                           const fs_vehicle_state_t *state, const fs_position_reference_t *ref,
                           const fs_relaxed_hover_params_t *params, float dt_s, fs_motor_command_t *out)
{
    fs_rh_step(table, case_index, memory, state, ref, params, dt_s, table->cases[case_index].gain, out);
}

/* relaxed_hover.spin_up_gain: the spin-up case's gain row at the measured spin |n·ω|, linear between the
 * designs of its schedule in the table (the lowest below its rate); 0 (use the case's gain) from the last
 * design up or without a schedule. */
static int32_t fs_rh_spin_up_gain(const fs_failure_table_t *table, const fs_failure_case_t *fc,
                                  const float body_rate_rad_s[3], float gain[5])
{
    const int32_t s = fc->spin_up_schedule;
    const float *rate;
    float w = fc->thrust_direction_B[0] * body_rate_rad_s[0] + fc->thrust_direction_B[1] * body_rate_rad_s[1]
              + fc->thrust_direction_B[2] * body_rate_rad_s[2];
    float a;
    int32_t k = 0;
    int32_t j;
    if (s < 0 || s >= table->n_spin_up_schedules) {
        return 0;
    }
    rate = table->spin_up_rate_rad_s[s];
    w = w < 0.0f ? -w : w;
    if (w >= rate[FS_RH_SPIN_UP_GAINS - 1]) {
        return 0;
    }
    while (k < FS_RH_SPIN_UP_GAINS - 2 && rate[k + 1] < w) { /* searchsorted(rates, w) − 1, clipped */
        ++k;
    }
    a = (w - rate[k]) / (rate[k + 1] - rate[k]);
    a = a < 0.0f ? 0.0f : (a > 1.0f ? 1.0f : a);
    for (j = 0; j < 5; ++j) {
        gain[j] = (1.0f - a) * table->spin_up_gain[s][k][j] + a * table->spin_up_gain[s][k + 1][j];
    }
    return 1;
}

int32_t fs_relaxed_select_case(const fs_failure_table_t *table, uint32_t failed, fs_relaxed_memory_t *memory,
                               const float body_rate_rad_s[3], const fs_relaxed_hover_params_t *params,
                               float dt_s)
{
    const int32_t target = fs_relaxed_find_case(table, failed);
    int32_t spin;
    const fs_failure_case_t *sc;
    float w;
    float w_bar;
    float dw;
    float band;
    if (target < 0) {
        return -1;
    }
    if (!params->use_spin_up || memory->phase == FS_RH_PHASE_HOVER) {
        memory->phase = FS_RH_PHASE_HOVER;
        return target;
    }
    if (!memory->has_spin_up_failed || (failed & ~memory->spin_up_failed) != 0u) { /* not failed ⊆ spin set */
        memory->spin_up_failed = table->cases[target].spin_up;
        memory->has_spin_up_failed = 1u;
    }
    if (memory->spin_up_failed == failed) {
        memory->phase = FS_RH_PHASE_HOVER;
        return target;
    }
    spin = fs_relaxed_find_case(table, memory->spin_up_failed);
    if (spin < 0) {
        return -1;
    }
    sc = &table->cases[spin];
    w_bar = sc->solution_spin_rate_rad_s;
    w = sc->thrust_direction_B[0] * body_rate_rad_s[0] + sc->thrust_direction_B[1] * body_rate_rad_s[1]
        + sc->thrust_direction_B[2] * body_rate_rad_s[2];
    dw = w - w_bar < 0.0f ? w_bar - w : w - w_bar;
    band = params->spin_up_band * (w_bar < 0.0f ? -w_bar : w_bar);
    memory->in_band_s = dw < band ? memory->in_band_s + dt_s : 0.0f;
    if (memory->in_band_s >= params->spin_up_hold_s) {
        memory->phase = FS_RH_PHASE_HOVER;
        return target;
    }
    return spin;
}

int32_t fs_relaxed_hover_tick(const fs_failure_table_t *table, uint32_t failed, fs_relaxed_memory_t *memory,
                              const fs_vehicle_state_t *state, const fs_position_reference_t *ref,
                              const fs_relaxed_hover_params_t *params, float dt_s, fs_motor_command_t *out)
{
    fs_relaxed_memory_t m = *memory;
    const int32_t k = fs_relaxed_select_case(table, failed, &m, state->body_rate_rad_s, params, dt_s);
    const float (*gain)[5];
    float g[1][5]; /* a scheduled case has one input */
    if (k < 0) {
        return FS_ERR_ARG;
    }
    gain = table->cases[k].gain;
    if (m.phase == FS_RH_PHASE_SPIN_UP && table->cases[k].failed != failed
        && table->cases[fs_relaxed_find_case(table, failed)].spin_up == table->cases[k].failed
        && fs_rh_spin_up_gain(table, &table->cases[k], state->body_rate_rad_s, g[0])) {
        gain = (const float (*)[5])g;
    }
    fs_rh_step(table, k, &m, state, ref, params, dt_s, gain, out);
    *memory = m;
    return FS_OK;
}
