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

#endif /* EKF_INTERNAL_H */
