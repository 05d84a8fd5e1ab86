/*
 * supervisor.c — health and divergence supervision (mirrors companion/estimation/supervisor.py) [I].
 *
 * ekf_check_state: finite mean/quaternion/diag(P), |x̂| and |ρ̂| bounds, standard-deviation bounds → the
 * runtime resets the filter on a fault. The monitor counts accepted and rejected measurements per sensor
 * and reason, resets per fault, per-anchor status, the last test ratios, a window of the range NIS and the
 * innovation-fail timer; ekf_health assembles the HealthSummary. Time is an argument; no clock.
 */
#include "ekf_internal.h"
#define EKF_DEFINE_HELPERS
#include "ekf_math.h"

int ekf_check_state(const ekf_core_t *core, const ekf_supervisor_params_t *params)
{
    const float *x = core->x;
    float acc = 0.0f;
    float lim;
    uint32_t i;
    for (i = 0u; i < EKF_STATE_DIM; ++i) {
        acc += 0.0f * x[i] + 0.0f * core->P[i][i];
    }
    for (i = 0u; i < 4u; ++i) {
        acc += 0.0f * core->q_ref[i];
    }
    for (i = 0u; i < (uint32_t)core->n_bias; ++i) { /* the whole mean and diagonal, as the reference */
        acc += 0.0f * core->b[i] + 0.0f * core->Pbb[i][i];
    }
    if (!(acc == 0.0f)) {
        return EKF_FAULT_NON_FINITE;
    }
    for (i = 0u; i < 6u; ++i) {
        lim = i < 3u ? params->max_position_m : params->max_velocity_m_s;
        if (x[i] > lim || x[i] < -lim) {
            return i < 3u ? EKF_FAULT_POSITION_BOUND : EKF_FAULT_VELOCITY_BOUND;
        }
    }
    if (params->reset_on_cov_bound) {
        const float pv = params->max_pos_std_m * params->max_pos_std_m;
        const float vv = params->max_vel_std_m_s * params->max_vel_std_m_s;
        const float av = params->max_att_std_rad * params->max_att_std_rad;
        for (i = 0u; i < 3u; ++i) {
            if (core->P[i][i] > pv || core->P[3u + i][3u + i] > vv || core->P[6u + i][6u + i] > av) {
                return EKF_FAULT_COVARIANCE_BOUND;
            }
        }
    }
    return EKF_FAULT_NONE;
}

/* ------------------------------------------------------------------------------------------------------ */
/* HealthMonitor                                                                                           */
/* ------------------------------------------------------------------------------------------------------ */
void ekf_monitor_init(ekf_monitor_t *m)
{
    uint8_t *bytes = (uint8_t *)m;
    uint32_t i;
    for (i = 0u; i < (uint32_t)sizeof(*m); ++i) {
        bytes[i] = 0u;
    }
    for (i = 0u; i < EKF_MAX_ANCHORS; ++i) {
        m->anchor_last_ok_us[i] = EKF_T_NONE;
        m->anchor_ratio[i] = EKF_NANF;
    }
    m->range_ratio = EKF_NANF;
    m->accel_ratio[0] = EKF_NANF;
    m->accel_ratio[1] = EKF_NANF;
    m->accel_ratio[2] = EKF_NANF;
    m->last_range_ok_us = EKF_T_NONE;
    m->first_reject_us = EKF_T_NONE;
    m->last_reset_us = EKF_T_NONE;
}

void ekf_monitor_reject(ekf_monitor_t *m, int32_t n_anchors, int32_t sensor, int32_t reason, int32_t anchor)
{
    if (sensor < 0 || sensor >= EKF_SENSOR_COUNT || reason < 0 || reason >= EKF_REASON_COUNT) {
        return;
    }
    m->rejected[sensor][reason] += 1u;
    if (anchor >= 0 && anchor < n_anchors) {
        m->anchor_rejected[anchor] += 1u;
    }
}

void ekf_monitor_record_range(ekf_monitor_t *m, const ekf_supervisor_params_t *p, int64_t t_us, int32_t anchor,
                              const ekf_innovation_t *inn)
{
    if (inn->accepted) {
        m->accepted[EKF_SENSOR_UWB] += 1u;
        m->anchor_accepted[anchor] += 1u;
        m->anchor_last_ok_us[anchor] = t_us;
        m->last_range_ok_us = t_us;
        m->first_reject_us = EKF_T_NONE;
    } else {
        m->rejected[EKF_SENSOR_UWB][inn->reason] += 1u;
        m->anchor_rejected[anchor] += 1u;
        if (inn->reason == EKF_REASON_GATE && m->first_reject_us == EKF_T_NONE) {
            m->first_reject_us = t_us;
        }
    }
    if (EKF_ISFINITE(inn->test_ratio)) {
        const uint32_t window = (uint32_t)p->nis_window;
        m->range_ratio = inn->test_ratio;
        m->anchor_ratio[anchor] = inn->test_ratio;
        /* clipped at NIS_CLIP: one gated outlier moves the mean by at most NIS_CLIP/window */
        const float nis = inn->nu * inn->nu / inn->S;
        m->nis[m->nis_head] = nis < EKF_NIS_CLIP ? nis : EKF_NIS_CLIP;
        m->nis_head = m->nis_head + 1u >= window ? 0u : m->nis_head + 1u;
        if (m->nis_len < window) {
            m->nis_len += 1u;
        }
    }
}

void ekf_monitor_record_accel(ekf_monitor_t *m, const ekf_innovation_t inn[3])
{
    uint32_t k;
    if (inn[0].accepted && inn[1].accepted && inn[2].accepted) {
        m->accepted[EKF_SENSOR_ACCEL] += 1u;
    } else {
        for (k = 0u; k < 3u; ++k) {
            if (!inn[k].accepted) {
                m->rejected[EKF_SENSOR_ACCEL][inn[k].reason] += 1u;
                break;
            }
        }
    }
    for (k = 0u; k < 3u; ++k) {
        m->accel_ratio[k] = inn[k].test_ratio;
    }
}

void ekf_monitor_record_reset(ekf_monitor_t *m, int64_t t_us, int32_t fault)
{
    if (fault > 0 && fault < EKF_FAULT_COUNT) {
        m->resets[fault] += 1u;
    }
    m->last_reset_us = t_us;
    m->first_reject_us = EKF_T_NONE;
    m->nis_len = 0u;
    m->nis_head = 0u;
}

int ekf_monitor_innovation_fail(const ekf_monitor_t *m, int64_t t_us, int64_t reject_timeout_us)
{
    return m->first_reject_us != EKF_T_NONE && t_us - m->first_reject_us > reject_timeout_us;
}

/* Running mean of the range NIS (summed here, at the low health rate, rather than kept as a running sum:
 * a float32 running sum drifts). NaN when empty. */
static float nis_mean(const ekf_monitor_t *m)
{
    float sum = 0.0f;
    uint32_t i;
    if (m->nis_len == 0u) {
        return EKF_NANF;
    }
    for (i = 0u; i < m->nis_len; ++i) {
        sum += m->nis[i];
    }
    return sum / (float)m->nis_len;
}

uint32_t ekf_monitor_flags(const ekf_monitor_t *m, const ekf_supervisor_params_t *p, int64_t t_us, int32_t n_anchors,
                           int64_t anchor_timeout_us)
{
    const uint32_t min_len = p->nis_window < 50 ? (uint32_t)p->nis_window : 50u;
    const float nis = nis_mean(m);
    uint32_t flags = 0u;
    int32_t n_active = 0;
    int32_t a;
    for (a = 0; a < n_anchors; ++a) {
        const int64_t last = m->anchor_last_ok_us[a];
        n_active += (last != EKF_T_NONE && t_us - last <= anchor_timeout_us) ? 1 : 0;
    }
    if (n_active < n_anchors) {
        flags |= EKF_FLAG_ANCHOR_DROPOUT;
    }
    if (n_active == 0) {
        flags |= EKF_FLAG_NO_RANGES;
    } else if (n_active < p->min_active_anchors) {
        flags |= EKF_FLAG_DEGRADED_GEOMETRY;
    }
    if (EKF_ISFINITE(nis) && m->nis_len >= min_len && nis > p->max_mean_nis) {
        flags |= EKF_FLAG_INCONSISTENT;
    }
    if (m->first_reject_us != EKF_T_NONE && t_us - m->first_reject_us > 250000) {
        flags |= EKF_FLAG_REJECTING;
    }
    return flags;
}

void ekf_health(const ekf_t *ekf, ekf_health_t *out)
{
    const ekf_monitor_t *m = &ekf->monitor;
    const ekf_supervisor_params_t *p = &ekf->cfg.supervisor;
    const int64_t t_us = ekf->t_us == EKF_T_NONE ? 0 : ekf->t_us;
    const int32_t n_a = ekf->cfg.n_anchors;
    const float nis = nis_mean(m);
    uint32_t flags = 0u;
    int32_t n_active = 0;
    int32_t a;
    uint32_t i;
    out->t_us = t_us;
    out->initialised = ekf->initialised;
    out->phase = ekf->phase;
    out->mode = ekf->cfg.ekf.mode;
    out->n_anchors = n_a;
    for (a = 0; a < n_a; ++a) { /* entries past n_anchors are left as they are */
        ekf_anchor_health_t *ah = &out->anchors[a];
        const int64_t last = m->anchor_last_ok_us[a];
        ah->active = (uint8_t)(last != EKF_T_NONE && t_us - last <= ekf->anchor_timeout_us);
        ah->age_s = last == EKF_T_NONE ? EKF_INFF : ekf_us_to_s(t_us - last);
        ah->accepted = m->anchor_accepted[a];
        ah->rejected = m->anchor_rejected[a];
        ah->last_test_ratio = m->anchor_ratio[a];
        n_active += ah->active;
    }
    out->active_anchors = n_active;
    if (!ekf->initialised) {
        flags |= EKF_FLAG_NOT_INITIALISED;
        for (i = 0u; i < 3u; ++i) {
            out->pos_std_m[i] = EKF_NANF;
            out->vel_std_m_s[i] = EKF_NANF;
            out->att_std_rad[i] = EKF_NANF;
        }
    } else {
        for (i = 0u; i < 3u; ++i) {
            const float dp = ekf->core.P[i][i];
            const float dv = ekf->core.P[3u + i][3u + i];
            const float dd = ekf->core.P[6u + i][6u + i];
            out->pos_std_m[i] = EKF_SQRTF(dp > 0.0f ? dp : 0.0f);
            out->vel_std_m_s[i] = EKF_SQRTF(dv > 0.0f ? dv : 0.0f);
            out->att_std_rad[i] = EKF_SQRTF(dd > 0.0f ? dd : 0.0f);
        }
        flags |= ekf_monitor_flags(m, p, t_us, n_a, ekf->anchor_timeout_us);
    }
    if (m->last_reset_us != EKF_T_NONE && t_us - m->last_reset_us < 1000000) {
        flags |= EKF_FLAG_RECENT_RESET;
    }
    out->range_test_ratio = m->range_ratio;
    out->range_nis_mean = nis;
    for (i = 0u; i < 3u; ++i) {
        out->accel_test_ratio[i] = m->accel_ratio[i];
    }
    /* accepted, rejected, resets: the same contiguous uint32 block in both structs */
    ekf_copy_bytes(out->accepted, m->accepted, (uint32_t)(sizeof(m->accepted) + sizeof(m->rejected) + sizeof(m->resets)));
    out->flags = flags;
}
