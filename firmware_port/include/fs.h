/*
 * fs.h — C99 float32 port of the [P4] failsafe core (companion/failsafe): the onboard lateral estimator
 * (lateral_estimator.py, [P4] (4.17)-(4.22)), the emergency controller (emergency_controller.py, [P4]
 * (4.24), (4.30)) and the switching logic of the supervisor (supervisor.py: the transition table of [P4]
 * §4.3 plus the [P3] propeller-loss branch). Static memory only: caller-owned structs, no heap, no
 * recursion, no double, no libm (own sin/cos, the compiler's single-instruction square root).
 *
 * Names mirror the Python reference 1:1 with an `fs_` prefix: LateralEstimator -> fs_lateral_estimator_t
 * (propagate, apply_update, reset, set_bias), rate_loop_accel -> fs_rate_loop_accel,
 * moment_accel_from_forces -> fs_moment_accel_from_forces, emergency_command -> fs_emergency_command,
 * supervisor.step -> fs_supervisor_step, initial_state -> fs_supervisor_initial_state. The parameter structs
 * and enums are generated from the Python dataclasses (fs_generated.h). Sets of propellers are uint32 bit
 * masks (bit i = propeller i, 0-based); sets of modes are bit masks of FS_MODE_* values.
 *
 * Times are float32 seconds on the caller's clock: the resolution is ulp(t), 61 µs at t = 1000 s and 2 ms
 * at 10 h; a runtime running for longer re-bases its clock (all times are compared as differences).
 * Frames and units as the Python reference: yawed frame Y for the lateral state, body FLU rates, SI units.
 */
#ifndef FS_H
#define FS_H

#include <stdint.h>

#include "fs_generated.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FS_OK 0
#define FS_ERR_ARG (-1) /* argument outside its domain (see each function) */

/* lateral_estimator.OffboardUpdate: same fields, same order. */
typedef struct {
    float velocity_x_m_s;
    float velocity_y_m_s;
    float pitch_rad;
    float roll_rad;
    float yaw_rad;
    float height_m;
} fs_offboard_update_t;

/* lateral_estimator.LateralEstimate: same fields, same order. */
typedef struct {
    float roll_rad;
    float pitch_rad;
    float yaw_rad;
    float roll_rate_rad_s;
    float pitch_rate_rad_s;
    float velocity_x_m_s;
    float velocity_y_m_s;
    float height_m;
    int32_t steps_since_update;
} fs_lateral_estimate_t;

/* History columns of the delay compensation (lateral_estimator._P ... _C). */
enum { FS_HIST_P = 0, FS_HIST_Q = 1, FS_HIST_PHI = 2, FS_HIST_THETA = 3, FS_HIST_C = 4, FS_HIST_COLS = 5 };

/* lateral_estimator.LateralEstimator: the same state, the same layout (rate = p̂, q̂; angle = φ̂, θ̂;
 * vel = v̂_x, v̂_y; hist a ring of hist_size = max(delay_steps, 1) rows, head the next slot to write). */
typedef struct {
    fs_lateral_estimator_params_t params;
    float bias_rad_s[3];
    float rate[2];
    float angle[2];
    float vel[2];
    float yaw;
    float height;
    int32_t steps_since_update;
    float hist[FS_DELAY_STEPS_MAX][FS_HIST_COLS];
    int32_t hist_size;
    int32_t head;
    int32_t filled;
} fs_lateral_estimator_t;

/* FS_OK, or FS_ERR_ARG (parameters outside LateralEstimatorParams' domain, delay_steps >
 * FS_DELAY_STEPS_MAX, a non-finite bias). bias_rad_s NULL: zeros. */
int32_t fs_lateral_estimator_init(fs_lateral_estimator_t *est, const fs_lateral_estimator_params_t *params,
                                  const float bias_rad_s[3]);
void fs_lateral_estimator_set_bias(fs_lateral_estimator_t *est, const float bias_rad_s[3]);
/* rates_rad_s NULL: zero rates. */
void fs_lateral_estimator_reset(fs_lateral_estimator_t *est, const fs_offboard_update_t *update,
                                const float rates_rad_s[2]);
void fs_lateral_estimator_estimate(const fs_lateral_estimator_t *est, fs_lateral_estimate_t *out);
/* One step of dt_s (4.17)-(4.20); out may be NULL. */
void fs_lateral_estimator_propagate(fs_lateral_estimator_t *est, const float gyro_rad_s[3],
                                    const float model_accel_rad_s2[2], float collective_m_s2,
                                    fs_lateral_estimate_t *out);
/* (4.21)-(4.22) with an update age_steps old; FS_AGE_DEFAULT = params.delay_steps. FS_ERR_ARG for
 * age_steps < 0 (other than FS_AGE_DEFAULT): the state is unchanged. out may be NULL. */
#define FS_AGE_DEFAULT (-1)
int32_t fs_lateral_estimator_apply_update(fs_lateral_estimator_t *est, const fs_offboard_update_t *update,
                                          int32_t age_steps, fs_lateral_estimate_t *out);
/* (4.26) model acceleration of (p, q) from the rate loop; out[2]. */
void fs_rate_loop_accel(const float rate_cmd_rad_s[2], const float rate_est_rad_s[2], float k_q_1_s,
                        float out[2]);
/* (ṗ, q̇) from the "+" quadrocopter's commanded forces via (4.4); out[2]. */
void fs_moment_accel_from_forces(const float forces_N[4], const fs_lateral_estimator_params_t *params,
                                 float out[2]);

/* emergency_controller.RateThrustCommand: same fields, same order. */
typedef struct {
    float body_rate_rad_s[3];
    float collective_m_s2;
    float roll_des_rad;
    float pitch_des_rad;
} fs_rate_thrust_command_t;

/* (4.24) on both axes with the angle limit and (4.30); descend != 0: the crash-landing collective. */
void fs_emergency_command(const fs_lateral_estimate_t *est, const fs_emergency_params_t *params,
                          int32_t descend, fs_rate_thrust_command_t *out);

/* supervisor.SupervisorInputs: same fields, same order (failed_propellers a bit mask; bools 0/1). */
typedef struct {
    uint8_t positioning_ok;
    float last_ground_command_s;
    float last_update_s;
    float last_data_s;
    float roll_rad;
    float pitch_rad;
    float speed_m_s;
    float height_m;
    uint32_t failed_propellers;
    uint8_t airborne;
    uint8_t armed;
    uint8_t inputs_late;
} fs_supervisor_inputs_t;

/* supervisor.SupervisorState: same fields, same order (reason FS_REASON_NONE for None; deadline and
 * on_time_since_s +inf when unset). */
typedef struct {
    int32_t mode;
    float entered_s;
    float deadline_s;
    int32_t reason;
    uint32_t failed_propellers;
    float descent_height_m;
    float on_time_since_s;
} fs_supervisor_state_t;

/* supervisor.TransitionEvent without the text detail (row of supervisor.TRANSITIONS, 1-based). */
typedef struct {
    float time_s;
    int32_t from_mode;
    int32_t to_mode;
    int32_t reason;
    int32_t row;
} fs_transition_event_t;

/* supervisor.SupervisorActions: same fields, same order; events[0 .. n_events-1]. */
typedef struct {
    int32_t mode;
    int32_t controller;
    uint8_t motors_off;
    float descent_accel_m_s2;
    uint32_t failed_propellers;
    float time_left_s;
    int32_t n_events;
    fs_transition_event_t events[FS_ROW_COUNT];
} fs_supervisor_actions_t;

void fs_supervisor_initial_state(fs_supervisor_state_t *state, float now_s);
/* Advance the supervisor to now_s (pure: state in, state out; the same bounded cascade as the Python).
 * params NULL: the defaults. state may not alias actions. */
void fs_supervisor_step(fs_supervisor_state_t *state, const fs_supervisor_inputs_t *inputs, float now_s,
                        const fs_supervisor_params_t *params, fs_supervisor_actions_t *actions);

/* One failsafe tick as the runtime would run it (the budget's unit): propagate the estimator, step the
 * supervisor with the estimate's angles and speed, and compute the emergency command (descend in
 * CRASH_LANDING). */
void fs_tick(fs_lateral_estimator_t *est, const float gyro_rad_s[3], const float model_accel_rad_s2[2],
             float collective_m_s2, fs_supervisor_state_t *state, fs_supervisor_inputs_t *inputs, float now_s,
             const fs_supervisor_params_t *sup_params, const fs_emergency_params_t *em_params,
             fs_supervisor_actions_t *actions, fs_rate_thrust_command_t *cmd);

#ifdef __cplusplus
}
#endif

#endif /* FS_H */
