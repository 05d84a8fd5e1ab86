/*
 * ekf_internal.h — functions shared between the port's source files, not part of the public API
 * (the HealthMonitor methods of supervisor.py).
 */
#ifndef EKF_INTERNAL_H
#define EKF_INTERNAL_H

#include "ekf.h"

void ekf_monitor_init(ekf_monitor_t *m);
void ekf_monitor_reject(ekf_monitor_t *m, int32_t n_anchors, int32_t sensor, int32_t reason, int32_t anchor);
void ekf_monitor_record_range(ekf_monitor_t *m, const ekf_supervisor_params_t *p, int64_t t_us, int32_t anchor,
                              const ekf_innovation_t *inn);
void ekf_monitor_record_accel(ekf_monitor_t *m, const ekf_innovation_t inn[3]);
void ekf_monitor_record_reset(ekf_monitor_t *m, int64_t t_us, int32_t fault);
int ekf_monitor_innovation_fail(const ekf_monitor_t *m, int64_t t_us, int64_t reject_timeout_us);
/* The EKF_FLAG_* of an initialised estimate at t_us (all but NOT_INITIALISED and RECENT_RESET;
 * HealthMonitor._estimate_flags); anchor_timeout_us: SupervisorParams.anchor_timeout_s in µs. */
uint32_t ekf_monitor_flags(const ekf_monitor_t *m, const ekf_supervisor_params_t *p, int64_t t_us, int32_t n_anchors,
                           int64_t anchor_timeout_us);
/* The flags HealthSummary.healthy counts against an estimate (supervisor.UNHEALTHY_FLAGS). */
#define EKF_FLAGS_UNHEALTHY                                                                                        \
    ((uint32_t)EKF_FLAG_NOT_INITIALISED | (uint32_t)EKF_FLAG_DEGRADED_GEOMETRY | (uint32_t)EKF_FLAG_NO_RANGES |     \
     (uint32_t)EKF_FLAG_INCONSISTENT | (uint32_t)EKF_FLAG_REJECTING)

/* Internal entry points of ekf_core.c shared with the measurement models. */
int ekf_sequential_update3_upper(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                                 const float r[3], float s[3], float nu_seq[3]);
void ekf_reset_attitude_upper(ekf_core_t *core, const ekf_params_t *params);
void ekf_apply_update_upper(ekf_core_t *core, float nu, float s);
float ekf_sparse_pht(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float r);
/* out = the full symmetric matrix of an upper-triangle covariance. */
void ekf_symmetric_copy(const float P[EKF_STATE_DIM][EKF_STATE_DIM], float out[EKF_STATE_DIM][EKF_STATE_DIM]);

#endif /* EKF_INTERNAL_H */
