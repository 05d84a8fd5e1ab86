/*
 * ekf.h — the UWB + IMU EKF of P6 with the P5 attitude-reset correction, C99 for a Cortex-M4F flight
 * controller. The one public header of firmware_port (the C port of companion/estimation).
 *
 * It mirrors the Python reference function by function (ekf_ prefix, same names, same state layout, same
 * parameter fields, same equations); tests/parity replays recorded flights through both.
 *
 *   Python (companion.estimation)       C
 *   ekf.predict                          ekf_predict              (6.14)–(6.17), F = I + AΔt, (5.86), (5.92)
 *   ekf.scalar_update                    ekf_scalar_update        one scalar update, sparse H row
 *   ekf.sequential_update3               ekf_sequential_update3   three scalar updates on one 3-block
 *   ekf.reset_attitude                   ekf_reset_attitude       R_ref ← R_ref exps(δ̂); mode B: T P Tᵀ (5.94)
 *   ekf.finalize                         ekf_finalize             clamp diag(P), finiteness check
 *   mm_accel.update_accel                ekf_update_accel         (6.18); gravity model on the ground
 *   mm_accel.update_zero_velocity        ekf_update_zero_velocity ρ = 0 pseudo-measurement (ground)
 *   mm_accel.touchdown                   ekf_touchdown            flight → ground: ρ reset to 0, decorrelated
 *   mm_uwb.update_range                  ekf_update_range         (6.10) + Mahalanobis gate ([P6] §4.3)
 *   supervisor.check_state               ekf_check_state          bounds / finiteness
 *   supervisor.HealthMonitor/.summary    ekf_monitor_t / ekf_health
 *   init.multilaterate                   ekf_multilaterate        least squares from ≥ 4 ranges
 *   init.attitude_from_accel             ekf_attitude_from_accel  roll/pitch at rest + yaw prior
 *   init.initial_state                   ekf_initial_state        x̂(0), R_ref(0), P0
 *   anchor_bias.augment_fix              ekf_augment_fix          the bias block + the fix's correlation with it
 *   estimator.Ekf                        ekf_t: ekf_init, ekf_push_esc, ekf_push_range, ekf_push_imu,
 *                                        ekf_set_landed, ekf_get_state (= estimate()), ekf_health
 *
 * Frames and units (docs/conventions.md): world W = ENU (z up), body B = FLU (z along thrust),
 * g = (0, 0, −‖g‖); quaternions scalar first (w, x, y, z) representing R_WB; SI units; time stamps are
 * integer microseconds (int64_t t_us), never accumulated floats.
 *
 * Rules of the implementation: C99, float32 only (no double anywhere: -Wdouble-promotion -Wfloat-conversion
 * -Werror, and the budget check fails on any __aeabi_d* helper), no heap, no recursion, no libc (own
 * sin/cos approximations, sqrtf as the compiler builtin), the whole state in one caller-owned struct
 * (ekf_t, or ekf_core_t for the core functions), no static data, time as an argument.
 *
 * References: [P6] M. W. Mueller, M. Hamer, R. D'Andrea, "Fusing ultra-wideband range measurements with
 * accelerometers and rate gyroscopes for quadrocopter state estimation", ICRA 2015;
 * [P5] M. W. Mueller, M. Hehn, R. D'Andrea, "Covariance correction step for Kalman filtering with an
 * attitude", JGCD 2017; both are papers of the thesis cited in docs/references.md. Port decisions and
 * figures: docs/firmware_port.md.
 */
#ifndef EKF_H
#define EKF_H

#include <stdint.h>

#include "ekf_generated.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------------------------------------------ */
/* Status codes                                                                                            */
/* ------------------------------------------------------------------------------------------------------ */
#define EKF_OK 0
#define EKF_ERR_ARG (-1)     /* argument outside its domain (dt ≤ 0 or not finite, bad index): nothing changed */
#define EKF_ERR_NUMERIC (-2) /* innovation variance not positive / result not finite (Python: NumericalError) */
#define EKF_ERR_CONFIG (-3)  /* configuration invalid or above the compile-time capacities */

/* "No time stamp yet" (Python: None) for the int64 time fields. */
#define EKF_T_NONE INT64_MIN

/* ------------------------------------------------------------------------------------------------------ */
/* Value types (state.py)                                                                                  */
/* ------------------------------------------------------------------------------------------------------ */
/* RotorInput: f = κ Σ θ̇ᵢ² (6.4), N, and θ̇Σ = Σ |θ̇ᵢ| (6.7), rad/s. */
typedef struct {
    float thrust_N;
    float speed_sum_rad_s;
} ekf_rotor_input_t;

/* Innovation: ν = z − h(x̂), S = H P Hᵀ + R, test_ratio = ν²/(S · gate_nis) (> 1: gated), reason EKF_REASON_*. */
typedef struct {
    float nu;
    float S;
    float test_ratio;
    uint8_t accepted;
    uint8_t reason;
} ekf_innovation_t;

/* Scratch of ekf_predict (and of ekf_sequential_update3), kept here rather than on the stack: the 3×3
 * blocks of F (x row [I, A, B], ρ row [0, C, D], δ row [0, 0, E]), the reset rotation M, the noise
 * factors, the product F P, and the three sequential gains. */
typedef struct {
    float R[9];
    float A[9];
    float B[9];
    float C[9];
    float D[9];
    float E[9];
    float M[9];
    float Nq[9];
    float Lg[9];
    float FP[EKF_STATE_DIM][EKF_STATE_DIM];
    float W[EKF_STATE_DIM][3]; /* the three gains of ekf_sequential_update3 */
} ekf_predict_scratch_t;

/* EkfState: mean x (layout ekf_state_idx_t, δ = 0 between steps), covariance P, R_ref as a unit quaternion;
 * plus the scratch of the steps (no N×N stack temporaries). P is kept as its UPPER TRIANGLE (P[i][j],
 * j ≥ i): every function reads and writes only that half, the lower half is scratch. ekf_get_state and
 * ekf_initial_state deal in the full symmetric matrix. */
typedef struct {
    float x[EKF_STATE_DIM];
    float P[EKF_STATE_DIM][EKF_STATE_DIM];
    float q_ref[4];
    float pht[EKF_STATE_DIM]; /* scratch: P Hᵀ of the scalar update in progress */
    ekf_predict_scratch_t scratch;
    /* Anchor-bias states (EkfParams.anchor_bias, companion/estimation/anchor_bias.py): the reference's state
     * entries EKF_STATE_B0 + i, i < n_bias, kept as separate blocks so that the 9-state filter's code and cost
     * are unchanged when they are off (n_bias = 0). b_i: range bias of anchor i, m; Pxb = Cov(ξ, b) (9 × A);
     * Pbb = Cov(b), both halves maintained; phtb, Wb: the b rows of P Hᵀ and of the three sequential gains. */
    int32_t n_bias;
    float b[EKF_MAX_ANCHORS];
    float Pxb[EKF_STATE_DIM][EKF_MAX_ANCHORS];
    float Pbb[EKF_MAX_ANCHORS][EKF_MAX_ANCHORS];
    float phtb[EKF_MAX_ANCHORS];
    float Wb[EKF_MAX_ANCHORS][3];
} ekf_core_t;

/* MultilaterationResult. */
typedef struct {
    float pos_W_m[3];
    float cov_m2[3][3];
    float residual_rms_m;
    int32_t iterations;
    uint8_t ok;
} ekf_multilateration_t;

/* ------------------------------------------------------------------------------------------------------ */
/* Core functions (ekf.py, mm_accel.py, mm_uwb.py): pure, on a caller-owned ekf_core_t                      */
/* ------------------------------------------------------------------------------------------------------ */
/* Fills cfg with EstimatorConfig() (generated from params.py: src/ekf_defaults.c). */
void ekf_config_default(ekf_config_t *cfg);

/* Validates cfg like the dataclasses' __post_init__ plus the compile-time capacities. EKF_OK or
 * EKF_ERR_CONFIG. */
int ekf_config_check(const ekf_config_t *cfg);

/* rotor_input: thrust and speed sum of n rotor speeds (rad/s). */
void ekf_rotor_input(const float *omega_rad_s, int32_t n, float kappa_f_N_s2, ekf_rotor_input_t *out);

/* R_WB of a unit quaternion, 9 floats row major (quat_to_rotation). */
void ekf_quat_to_rotation(const float q[4], float R[9]);

/* (sin φ/φ, (1 − cos φ)/φ²) of exps (exps_coefficients; half-angle form, float32-safe). */
void ekf_exps_coefficients(float phi, float *a, float *b);

/* One prediction step of dt_s with the gyro as input and the prediction reset (predict). EKF_ERR_ARG for
 * dt_s ≤ 0 or not finite (state unchanged); EKF_ERR_NUMERIC when the result is not finite (the state is
 * then invalid: the runtime resets the filter, as Python's NumericalError does). */
int ekf_predict(ekf_core_t *core, const float gyro_rad_s[3], const ekf_rotor_input_t *rotors, float dt_s,
                const ekf_params_t *params, int on_ground);

/* One scalar update with the sparse H row (h[k] at column idx[k], k < n) (scalar_update). *s receives
 * H P Hᵀ + r. EKF_ERR_NUMERIC (state unchanged) when s ≤ 0 or P Hᵀ/ν is not finite. */
int ekf_scalar_update(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float nu, float r,
                      float *s);

/* Three sequential scalar updates with the 3×3 block H (row major) on columns [c0, c0 + 3), diagonal
 * R = diag(r), innovations nu at the prior (sequential_update3). s and nu_seq receive the sequential
 * innovation variances and innovations. EKF_ERR_NUMERIC (state unchanged) if S is not positive definite. */
int ekf_sequential_update3(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                           const float r[3], float s[3], float nu_seq[3]);

/* Measurement reset (reset_attitude): R_ref ← R_ref exps(δ̂), δ̂ ← 0; mode B (with measurement_reset_cov)
 * also P ← T P Tᵀ, T = diag(I₆, exps(−½ δ̂)). */
void ekf_reset_attitude(ekf_core_t *core, const ekf_params_t *params);

/* Clamp diag(P) to [min_var, max_var] (the ceiling only with `ceiling`) (finalize). EKF_ERR_NUMERIC when
 * the diagonal is not finite. */
int ekf_finalize(ekf_core_t *core, const ekf_params_t *params, int ceiling);

/* Accelerometer update (update_accel): (6.18) in flight, gravity model on the ground; then the reset.
 * Returns EKF_OK, or the reason of a rejection also written to all three innovations. */
int ekf_update_accel(ekf_core_t *core, const float accel_m_s2[3], const ekf_rotor_input_t *rotors, float dt_s,
                     const ekf_params_t *params, int on_ground, ekf_innovation_t out[3]);

/* Ground phase: ρ = 0 pseudo-measurement (update_zero_velocity). EKF_ERR_NUMERIC if S is not PD. */
int ekf_update_zero_velocity(ekf_core_t *core, const ekf_params_t *params, ekf_innovation_t out[3]);

/* Flight → ground (touchdown): ρ := 0, Var(ρ) = ground_velocity_var I, Cov(ρ, ·) = 0 — a reset of the
 * velocity the contact stopped, not a measurement (which would move x by Cov(x, ρ) Var(ρ)⁻¹ ρ). */
void ekf_touchdown(ekf_core_t *core, const ekf_params_t *params);

/* One UWB range update with the Mahalanobis gate, then the reset (update_range). The state is unchanged
 * unless out->accepted. delay_s ≥ 0: how long before the filter time the range was taken; var_m2: its
 * Var(η_uwb) (EkfParams.range_var_m2); bias_index: EKF_STATE_B0 + anchor to include that anchor's bias state
 * (h = ‖p_i − x̂‖ + b_i), −1 for the 9-state model (Python's None). */
void ekf_update_range(ekf_core_t *core, float range_m, const float anchor_W_m[3], const ekf_params_t *params,
                      float delay_s, float var_m2, int32_t bias_index, ekf_innovation_t *out);

/* Bounds check (check_state): EKF_FAULT_NONE or the first fault found. */
int ekf_check_state(const ekf_core_t *core, const ekf_supervisor_params_t *params);

/* Least-squares position from n ≥ 4 ranges (multilaterate). x0 and z_min_m may be NULL. Coplanar anchors:
 * coplanar_side +1 the vehicle is above their plane (the stated prior), −1 below; coplanar_prior_std_m the σ
 * of the prior on the offset from the plane, m (the reference's defaults: 1, 1). */
int ekf_multilaterate(const float anchors_W_m[][3], const float *ranges_m, int32_t n, float sigma_m,
                      const float *x0_W_m, int32_t max_iterations, float max_residual_m, const float *z_min_m,
                      float coplanar_side, float coplanar_prior_std_m, ekf_multilateration_t *out);

/* Quaternion of R_WB from the mean specific force at rest and a yaw (attitude_from_accel). */
int ekf_attitude_from_accel(const float accel_mean_m_s2[3], float yaw_rad, float q[4]);

/* x̂(0) = (x, ρ, 0), R_ref(0) = q, P0 = blockdiag(Σ_x floored, σ_v² I, R̂ᵀ diag(σ_t², σ_t², σ_ψ²) R̂)
 * (initial_state). vel_std_m_s / yaw_std_rad < 0 select the InitParams defaults (Python's None). */
void ekf_initial_state(ekf_core_t *core, const float pos_W_m[3], const float pos_cov_m2[3][3], const float q[4],
                       const ekf_init_params_t *init, const ekf_params_t *params, float tilt_std_rad,
                       const float vel_B_m_s[3], float vel_std_m_s, float yaw_std_rad);

/* After ekf_initial_state from a fix of the anchors used[0..n_used): n_anchors bias states (the block the core
 * holds when core->n_bias > 0 and it is finite, else the prior 0 ± anchor_bias_std_m) and the fix's dependence
 * on them, Cov(e_x) += G Σ_b Gᵀ, Cov(e_x, e_b) = −G Σ_b, G = (JᵀJ)⁻¹Jᵀ (anchor_bias.augment_fix). */
void ekf_augment_fix(ekf_core_t *core, const ekf_params_t *params, const float anchors_W_m[][3], int32_t n_anchors,
                     const int32_t *used, int32_t n_used);

/* ------------------------------------------------------------------------------------------------------ */
/* Runtime (estimator.py Ekf, supervisor.py HealthMonitor)                                                  */
/* ------------------------------------------------------------------------------------------------------ */
typedef struct {
    int64_t t_us;
    float range_m;
    float var_m2; /* Var(η_uwb) of this range */
    int32_t anchor;
} ekf_queued_range_t;

typedef struct {
    int64_t t_us;
    float range_m;
    float var_m2; /* the Var(η_uwb) it was queued with: the (re)initialisation's fix takes the largest */
} ekf_recent_range_t;

/* HealthMonitor: counters and timers (time stamps EKF_T_NONE = never). */
typedef struct {
    int64_t last_range_ok_us;
    int64_t first_reject_us;
    int64_t last_reset_us;
    uint32_t nis_len;
    uint32_t nis_head;
    float range_ratio;
    float accel_ratio[3];
    uint32_t accepted[3]; /* EKF_SENSOR_IMU, _ACCEL, _UWB; accepted, rejected, resets are one block */
    uint32_t rejected[EKF_SENSOR_COUNT][EKF_REASON_COUNT];
    uint32_t resets[EKF_FAULT_COUNT];
    int64_t anchor_last_ok_us[EKF_MAX_ANCHORS];
    uint32_t anchor_accepted[EKF_MAX_ANCHORS];
    uint32_t anchor_rejected[EKF_MAX_ANCHORS];
    float anchor_ratio[EKF_MAX_ANCHORS];
    float nis[EKF_NIS_WINDOW_MAX]; /* ring of the last nis_window ν²/S */
} ekf_monitor_t;

/* One applied range (Ekf.range_record): stamp of the range, anchor, range, outcome. */
typedef struct {
    int64_t t_us;
    int32_t anchor;
    float range_m;
    float nu;
    float S;
    float test_ratio;
    uint8_t accepted;
    uint8_t reason;
} ekf_range_record_t;

/* Called synchronously for every applied range (telemetry hook; may be NULL). */
typedef void (*ekf_range_hook_t)(void *ctx, const ekf_range_record_t *record);

/* The estimator: everything in one caller-owned struct (no heap, no static data). The small, hot fields
 * come first and the big buffers last, so that most fields sit within the short load offsets of Thumb-2. */
typedef struct {
    uint8_t initialised; /* Python: state is not None */
    uint8_t has_kept_q;
    int32_t phase;       /* EKF_PHASE_* */
    int32_t flight_phase_guess;
    int32_t landed_override; /* −1 automatic, 0 flying, 1 landed */
    uint32_t queue_len;
    uint32_t init_len;
    uint32_t init_head;
    int64_t t_us;
    int64_t esc_t_us;
    int64_t last_range_t_us;
    int64_t below_since_us;
    int64_t unhealthy_since_us; /* since when the estimate is unhealthy on the ground (ground recovery) */
    /* integer-µs forms of the _s parameters (computed once by ekf_init) */
    int64_t ground_reinit_us;
    int64_t anchor_timeout_us;
    int64_t reject_timeout_us;
    int64_t max_delay_us;
    int64_t max_dt_us;
    int64_t landed_hold_us;
    ekf_rotor_input_t rotors;
    float kept_q[4];
    /* pre-tick copy of what an in-flight reset keeps (Python keeps the pre-tick EkfState object) */
    float backup_x[6];
    float backup_q[4];
    float backup_att_var[3];
    ekf_innovation_t last_range_innovation;
    ekf_innovation_t last_accel_innovation[3];
    ekf_range_hook_t range_hook;
    void *range_hook_ctx;
    ekf_config_t cfg;
    ekf_core_t core;
    ekf_monitor_t monitor;
    uint32_t recent_len[EKF_MAX_ANCHORS];
    uint32_t recent_head[EKF_MAX_ANCHORS];
    ekf_recent_range_t recent[EKF_MAX_ANCHORS][EKF_RECENT_MAX];
    /* scratch of the (re)initialisation: the anchors with recent ranges, their median ranges, the fix */
    float ml_anchors[EKF_MAX_ANCHORS][3];
    float ml_ranges[EKF_MAX_ANCHORS];
    int32_t ml_index[EKF_MAX_ANCHORS]; /* their anchor indices */
    int32_t ml_count;
    ekf_multilateration_t ml;
    ekf_queued_range_t queue[EKF_QUEUE_MAX]; /* sorted by t_us, FIFO among equal stamps: a heap's pop order */
    /* ring of the last accel_samples IMU samples: before the initialisation, and in the ground phase since the
     * last touchdown (the ground recovery's at-rest test and attitude) */
    float init_gyro[EKF_INIT_SAMPLES_MAX][3];
    float init_accel[EKF_INIT_SAMPLES_MAX][3];
} ekf_t;

/* Estimate (Ekf.estimate()). */
typedef struct {
    int64_t t_us;
    float pos_W_m[3];
    float vel_W_m_s[3];
    float vel_B_m_s[3];
    float q_WB[4];
    float P[EKF_STATE_DIM][EKF_STATE_DIM];
    int32_t phase;
} ekf_estimate_t;

/* AnchorHealth. age_s = +inf when the anchor never had a range accepted. */
typedef struct {
    float age_s;
    float last_test_ratio;
    uint32_t accepted;
    uint32_t rejected;
    uint8_t active;
} ekf_anchor_health_t;

/* HealthSummary (flags: EKF_FLAG_* bits; counters as in ekf_monitor_t). */
typedef struct {
    int64_t t_us;
    uint8_t initialised;
    int32_t phase;
    int32_t mode;
    float pos_std_m[3];
    float vel_std_m_s[3];
    float att_std_rad[3];
    float range_test_ratio;
    float range_nis_mean;
    float accel_test_ratio[3];
    uint32_t accepted[3];
    uint32_t rejected[EKF_SENSOR_COUNT][EKF_REASON_COUNT];
    uint32_t resets[EKF_FAULT_COUNT];
    int32_t n_anchors;
    ekf_anchor_health_t anchors[EKF_MAX_ANCHORS];
    int32_t active_anchors;
    uint32_t flags;
} ekf_health_t;

/* Validates cfg (ekf_config_check), copies it and starts uninitialised. EKF_OK or EKF_ERR_CONFIG. */
int ekf_init(ekf_t *ekf, const ekf_config_t *cfg);

void ekf_set_range_hook(ekf_t *ekf, ekf_range_hook_t hook, void *ctx);

/* Latest ESC rotor speeds (magnitudes, rad/s, n = n_rotors); held until the next. 1 if taken, else 0
 * (rejection counted: BAD_SHAPE, NON_FINITE, OUT_OF_RANGE, OUT_OF_ORDER). */
int ekf_push_esc(ekf_t *ekf, int64_t t_us, const float *omega_rad_s, int32_t n);

/* Queue one range; EKF_REASON_NONE if queued, else the (counted) rejection reason. */
/* var_m2: this range's Var(η_uwb) (the caller applies the noise model, EkfParams.range_var_m2); NaN or ≤ 0:
 * the configured uwb_var_m2. */
int ekf_push_range(ekf_t *ekf, int64_t t_us, int32_t anchor, float range_m, float var_m2);

/* One filter tick at the IMU stamp: predict → accelerometer → ranges due → supervision. 1 if the sample
 * was used, 0 if rejected (NON_FINITE, OUT_OF_ORDER: counted). */
int ekf_push_imu(ekf_t *ekf, int64_t t_us, const float gyro_rad_s[3], const float accel_m_s2[3]);

/* Override the thrust-based ground detection: 1 landed, 0 flying, −1 automatic. */
void ekf_set_landed(ekf_t *ekf, int32_t landed);

/* The current estimate; 1 if there is one, 0 before initialisation. */
int ekf_get_state(const ekf_t *ekf, ekf_estimate_t *out);

/* The estimated anchor range biases and their σ, m (Ekf.anchor_biases): the count written (n_anchors), 0 when
 * the bias states are off or before initialisation. */
int32_t ekf_anchor_biases(const ekf_t *ekf, float *bias_m, float *std_m);

/* The health snapshot at the current filter time. */
void ekf_health(const ekf_t *ekf, ekf_health_t *out);

/* Count a measurement the shell rejected before it reached the filter (HealthMonitor.reject); anchor < 0:
 * none. */
void ekf_reject(ekf_t *ekf, int32_t sensor, int32_t reason, int32_t anchor);

#ifdef __cplusplus
}
#endif

#endif /* EKF_H */
