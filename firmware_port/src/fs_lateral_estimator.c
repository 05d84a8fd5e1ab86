/*
 * fs_lateral_estimator.c — the [P4] §4.1 onboard lateral estimator (mirrors
 * companion/failsafe/lateral_estimator.py): gyro dead-reckoning with a bias estimate (4.17)-(4.20) and the
 * delay-compensated offboard update (4.21)-(4.22), for both lateral axes, one call = one step of dt_s.
 * With params.drag_1_s = k_g > 0 (beyond the thesis; the rotor drag of [P6] (6.5)) (4.20) and (4.22) gain
 * the term -k(c) v with k(c) = k_g sqrt(c / g); drag_1_s = 0 is the thesis' drag-free (4.20).
 */
#include "fs_internal.h"

/* k(c) = drag_1_s sqrt(c / g), 1/s (0 without drag or for c <= 0). */
static float fs_drag_rate(const fs_lateral_estimator_params_t *p, float collective_m_s2)
{
    if (p->drag_1_s == 0.0f || collective_m_s2 <= 0.0f) {
        return 0.0f;
    }
    return p->drag_1_s * FS_SQRTF(collective_m_s2 / p->gravity_m_s2);
}

int32_t fs_lateral_estimator_init(fs_lateral_estimator_t *est, const fs_lateral_estimator_params_t *params,
                                  const float bias_rad_s[3])
{
    const fs_lateral_estimator_params_t *p = params;
    int32_t i;
    int32_t j;
    if (!(p->dt_s > 0.0f) || !FS_ISFINITE(p->dt_s) || p->delay_steps < 0 || p->delay_steps > FS_DELAY_STEPS_MAX
        || !(p->filter_lambda >= 0.0f && p->filter_lambda <= 1.0f)
        || (p->replay != FS_REPLAY_REPROPAGATE && p->replay != FS_REPLAY_STORED)
        || !(p->inertia_xx_kg_m2 > 0.0f) || !(p->inertia_yy_kg_m2 > 0.0f)
        || !(FS_ISFINITE(p->drag_1_s) && p->drag_1_s >= 0.0f)) {
        return FS_ERR_ARG;
    }
    if (bias_rad_s) {
        for (i = 0; i < 3; ++i) {
            if (!FS_ISFINITE(bias_rad_s[i])) {
                return FS_ERR_ARG;
            }
        }
    }
    est->params = *p;
    for (i = 0; i < 3; ++i) {
        est->bias_rad_s[i] = bias_rad_s ? bias_rad_s[i] : 0.0f;
    }
    for (i = 0; i < 2; ++i) {
        est->rate[i] = 0.0f;
        est->angle[i] = 0.0f;
        est->vel[i] = 0.0f;
    }
    est->yaw = 0.0f;
    est->height = 0.0f;
    est->steps_since_update = 0;
    for (i = 0; i < FS_DELAY_STEPS_MAX; ++i) {
        for (j = 0; j < FS_HIST_COLS; ++j) {
            est->hist[i][j] = 0.0f;
        }
    }
    est->hist_size = p->delay_steps > 1 ? p->delay_steps : 1;
    est->head = 0;
    est->filled = 0;
    return FS_OK;
}

void fs_lateral_estimator_set_bias(fs_lateral_estimator_t *est, const float bias_rad_s[3])
{
    int32_t i;
    for (i = 0; i < 3; ++i) {
        est->bias_rad_s[i] = bias_rad_s[i];
    }
}

void fs_lateral_estimator_reset(fs_lateral_estimator_t *est, const fs_offboard_update_t *update,
                                const float rates_rad_s[2])
{
    est->angle[0] = update->roll_rad;
    est->angle[1] = update->pitch_rad;
    est->vel[0] = update->velocity_x_m_s;
    est->vel[1] = update->velocity_y_m_s;
    est->yaw = update->yaw_rad;
    est->height = update->height_m;
    est->rate[0] = rates_rad_s ? rates_rad_s[0] : 0.0f;
    est->rate[1] = rates_rad_s ? rates_rad_s[1] : 0.0f;
    est->filled = 0;
    est->head = 0;
    est->steps_since_update = 0;
}

void fs_lateral_estimator_estimate(const fs_lateral_estimator_t *est, fs_lateral_estimate_t *out)
{
    out->roll_rad = est->angle[0];
    out->pitch_rad = est->angle[1];
    out->yaw_rad = est->yaw;
    out->roll_rate_rad_s = est->rate[0];
    out->pitch_rate_rad_s = est->rate[1];
    out->velocity_x_m_s = est->vel[0];
    out->velocity_y_m_s = est->vel[1];
    out->height_m = est->height;
    out->steps_since_update = est->steps_since_update;
}

void fs_lateral_estimator_propagate(fs_lateral_estimator_t *est, const float gyro_rad_s[3],
                                    const float model_accel_rad_s2[2], float collective_m_s2,
                                    fs_lateral_estimate_t *out)
{
    const float dt = est->params.dt_s;
    const float lam = est->params.filter_lambda;
    float *row = est->hist[est->head];
    float sphi;
    float cphi;
    float sth;
    float cth;
    float prior;
    float kd;
    float vx;
    float vy;
    int32_t i;
    /* store step k for the delay compensation (4.21)-(4.22) */
    row[FS_HIST_P] = est->rate[0];
    row[FS_HIST_Q] = est->rate[1];
    row[FS_HIST_PHI] = est->angle[0];
    row[FS_HIST_THETA] = est->angle[1];
    row[FS_HIST_C] = collective_m_s2;
    if (est->params.delay_steps > 0) {
        est->head = (est->head + 1) % est->hist_size;
        est->filled = est->filled + 1 < est->hist_size ? est->filled + 1 : est->hist_size;
    }
    fs_sincosf(est->angle[0], &sphi, &cphi);
    fs_sincosf(est->angle[1], &sth, &cth);
    /* (4.20) with the (4.16) coupling, on the angles of step k, and the drag term */
    kd = fs_drag_rate(&est->params, collective_m_s2);
    vx = est->vel[0];
    vy = est->vel[1];
    est->vel[0] = vx + (collective_m_s2 * sth * cphi - kd * vx) * dt;
    est->vel[1] = vy + (-collective_m_s2 * sphi - kd * vy) * dt;
    for (i = 0; i < 2; ++i) {
        /* (4.19): Euler integration with the rate of step k */
        est->angle[i] += est->rate[i] * dt;
        /* (4.17)-(4.18) */
        prior = est->rate[i] + dt * model_accel_rad_s2[i];
        est->rate[i] = lam * prior + (1.0f - lam) * (gyro_rad_s[i] - est->bias_rad_s[i]);
    }
    est->yaw += (gyro_rad_s[2] - est->bias_rad_s[2]) * dt;
    est->steps_since_update += 1;
    if (out) {
        fs_lateral_estimator_estimate(est, out);
    }
}

int32_t fs_lateral_estimator_apply_update(fs_lateral_estimator_t *est, const fs_offboard_update_t *update,
                                          int32_t age_steps, fs_lateral_estimate_t *out)
{
    const float dt = est->params.dt_s;
    const int32_t stored = est->params.replay == FS_REPLAY_STORED;
    float angle[2];
    float vel[2];
    float s_phi;
    float c_phi;
    float s_th;
    float c_th;
    int32_t n = age_steps == FS_AGE_DEFAULT ? est->params.delay_steps : age_steps;
    int32_t j;
    if (n < 0) {
        return FS_ERR_ARG;
    }
    n = n < est->filled ? n : est->filled;
    angle[0] = update->roll_rad;
    angle[1] = update->pitch_rad;
    vel[0] = update->velocity_x_m_s;
    vel[1] = update->velocity_y_m_s;
    for (j = 0; j < n; ++j) { /* oldest first: l = k-N ... k-1 */
        const float *row = est->hist[(est->head - n + j + est->hist_size) % est->hist_size];
        const float c = row[FS_HIST_C];
        const float kd = fs_drag_rate(&est->params, c);
        const float vx = vel[0];
        const float vy = vel[1];
        if (stored) { /* the literal (4.22): the stored angle estimates */
            fs_sincosf(row[FS_HIST_PHI], &s_phi, &c_phi);
            fs_sincosf(row[FS_HIST_THETA], &s_th, &c_th);
        } else {
            fs_sincosf(angle[0], &s_phi, &c_phi);
            fs_sincosf(angle[1], &s_th, &c_th);
        }
        vel[0] = vx + (c * s_th * c_phi - kd * vx) * dt; /* (4.22), with the drag term */
        vel[1] = vy + (-c * s_phi - kd * vy) * dt;
        angle[0] += row[FS_HIST_P] * dt; /* (4.21) */
        angle[1] += row[FS_HIST_Q] * dt;
    }
    est->angle[0] = angle[0];
    est->angle[1] = angle[1];
    est->vel[0] = vel[0];
    est->vel[1] = vel[1];
    est->yaw = update->yaw_rad;
    est->height = update->height_m;
    est->steps_since_update = n;
    if (out) {
        fs_lateral_estimator_estimate(est, out);
    }
    return FS_OK;
}

void fs_rate_loop_accel(const float rate_cmd_rad_s[2], const float rate_est_rad_s[2], float k_q_1_s,
                        float out[2])
{
    out[0] = k_q_1_s * (rate_cmd_rad_s[0] - rate_est_rad_s[0]);
    out[1] = k_q_1_s * (rate_cmd_rad_s[1] - rate_est_rad_s[1]);
}

void fs_moment_accel_from_forces(const float forces_N[4], const fs_lateral_estimator_params_t *params,
                                 float out[2])
{
    const float arm = params->arm_length_m;
    out[0] = arm * (forces_N[1] - forces_N[3]) / params->inertia_xx_kg_m2;
    out[1] = arm * (forces_N[2] - forces_N[0]) / params->inertia_yy_kg_m2;
}
