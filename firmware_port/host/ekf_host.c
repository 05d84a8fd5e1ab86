/*
 * ekf_host.c — host-only glue of the shared library that Python loads with ctypes (not part of the MCU
 * build): the build hash of the C sources (so the loader can tell a stale library), the sizes and field
 * offsets of the public structs (so the ctypes mirrors are checked against the compiler's layout) and the
 * block entry point of the IMU path (one foreign call per block of samples).
 */
#include <stddef.h>

#include "ekf.h"

#ifndef EKF_BUILD_HASH
#define EKF_BUILD_HASH "unknown"
#endif

const char *ekf_host_build_hash(void);
size_t ekf_host_layout(size_t i, const char **name);
int32_t ekf_push_imu_block(ekf_t *ekf, int32_t n, const int64_t *t_us, const float *gyro_rad_s,
                           const float *accel_m_s2);

/* n IMU samples in one foreign call, each exactly as ekf_push_imu (t_us[k], gyro_rad_s[3k..3k+2],
 * accel_m_s2[3k..3k+2]): the host's block path (CEkf.push_imu_block). Host-only: on the MCU the IMU driver
 * calls ekf_push_imu per sample, so the firmware's call depth (the stack budget) stays as it is. The number of
 * samples used (the others rejected and counted). */
int32_t ekf_push_imu_block(ekf_t *ekf, int32_t n, const int64_t *t_us, const float *gyro_rad_s,
                           const float *accel_m_s2)
{
    int32_t k;
    int32_t used = 0;
    for (k = 0; k < n; ++k) {
        used += ekf_push_imu(ekf, t_us[k], &gyro_rad_s[3 * k], &accel_m_s2[3 * k]);
    }
    return used;
}

const char *ekf_host_build_hash(void)
{
    return EKF_BUILD_HASH;
}

#define SIZE(T) {#T, sizeof(T)}
#define OFF(T, f) {#T "." #f, offsetof(T, f)}

typedef struct {
    const char *name;
    size_t value;
} entry_t;

static const entry_t LAYOUT[] = {
    SIZE(ekf_config_t), SIZE(ekf_params_t), SIZE(ekf_vehicle_params_t), SIZE(ekf_init_params_t),
    SIZE(ekf_supervisor_params_t), SIZE(ekf_phase_params_t), SIZE(ekf_rotor_input_t), SIZE(ekf_innovation_t),
    SIZE(ekf_core_t), SIZE(ekf_predict_scratch_t), SIZE(ekf_multilateration_t), SIZE(ekf_range_record_t),
    SIZE(ekf_estimate_t), SIZE(ekf_anchor_health_t), SIZE(ekf_health_t), SIZE(ekf_monitor_t), SIZE(ekf_t),
    OFF(ekf_config_t, ekf), OFF(ekf_config_t, init), OFF(ekf_config_t, supervisor), OFF(ekf_config_t, phase),
    OFF(ekf_config_t, n_anchors), OFF(ekf_config_t, anchors_W_m),
    OFF(ekf_params_t, vehicle), OFF(ekf_params_t, uwb_gate_mode), OFF(ekf_params_t, gyro_noise_in_rho),
    OFF(ekf_params_t, max_range_m), OFF(ekf_supervisor_params_t, anchor_timeout_s),
    OFF(ekf_supervisor_params_t, queue_size), OFF(ekf_innovation_t, accepted), OFF(ekf_innovation_t, reason),
    OFF(ekf_core_t, x), OFF(ekf_core_t, P), OFF(ekf_core_t, q_ref), OFF(ekf_core_t, pht), OFF(ekf_core_t, scratch),
    OFF(ekf_multilateration_t, cov_m2), OFF(ekf_multilateration_t, residual_rms_m),
    OFF(ekf_multilateration_t, iterations), OFF(ekf_multilateration_t, ok),
    OFF(ekf_range_record_t, anchor), OFF(ekf_range_record_t, range_m), OFF(ekf_range_record_t, test_ratio),
    OFF(ekf_range_record_t, accepted), OFF(ekf_range_record_t, reason),
    OFF(ekf_estimate_t, pos_W_m), OFF(ekf_estimate_t, q_WB), OFF(ekf_estimate_t, P), OFF(ekf_estimate_t, phase),
    OFF(ekf_anchor_health_t, accepted), OFF(ekf_anchor_health_t, active),
    OFF(ekf_health_t, initialised), OFF(ekf_health_t, phase), OFF(ekf_health_t, pos_std_m),
    OFF(ekf_health_t, range_nis_mean), OFF(ekf_health_t, accepted), OFF(ekf_health_t, rejected),
    OFF(ekf_health_t, resets), OFF(ekf_health_t, n_anchors), OFF(ekf_health_t, anchors),
    OFF(ekf_health_t, active_anchors), OFF(ekf_health_t, flags),
    OFF(ekf_t, cfg), OFF(ekf_t, core), OFF(ekf_t, initialised), OFF(ekf_t, phase), OFF(ekf_t, t_us),
    OFF(ekf_t, last_range_innovation), OFF(ekf_t, last_accel_innovation),
};

/* The i-th (name, value) entry: a struct size ("ekf_t") or a field offset ("ekf_t.core"); 0 past the end. */
size_t ekf_host_layout(size_t i, const char **name)
{
    if (i >= sizeof(LAYOUT) / sizeof(LAYOUT[0])) {
        *name = 0;
        return 0u;
    }
    *name = LAYOUT[i].name;
    return LAYOUT[i].value;
}
