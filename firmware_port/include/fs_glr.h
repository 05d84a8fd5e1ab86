/*
 * fs_glr.h — C99 float32 port of the GLR propeller-loss detector (companion/failsafe/propeller_loss.py,
 * GlrPropellerLossDetector; docs/failsafe.md §3): every IMU sample, the anchored angular-rate residual and the
 * z specific-force residual against the commanded motors' prediction ((3.3), (3.4)), a one-sided GLR test per
 * single-propeller hypothesis over the onsets of the last window_s, the ESC residual, and the ESC current
 * cross-check (EscCurrentCheck: the per-rotor current model I = I0 + m_i Omega^2 learned in flight; a rotor low
 * on `persistence` consecutive ESC samples is lost, source ESC_CURRENT; a GLR decision in the lower gain band
 * [confirm_min_gain, min_gain) is taken when its rotor's current is low, source IMU_CURRENT; a low current
 * counts as an ESC disagreement for esc_hold_s). Static memory only (a caller-owned fs_glr_detector_t of
 * ~7 KB, running onset sums in a ring), no heap, no double.
 *
 * Names mirror the reference: GlrPropellerLossDetector -> fs_glr_detector_t, __init__ -> fs_glr_detector_init,
 * advance -> fs_glr_detector_advance, reset_motor_model -> fs_glr_detector_reset_motor_model, note_esc_current
 * -> fs_glr_detector_note_esc_current, the `current` parameters -> fs_glr_detector_set_current, failed ->
 * the `failed` mask. The thresholds h of glr_threshold (an erfc inversion, done offline) are an input: one per
 * number of hypotheses (fs_glr_thresholds_default for the default parameters). Only single-propeller
 * hypotheses (GlrDetectorParams.opposing_pairs = false, the default): init refuses opposing pairs.
 * Sets of propellers are bit masks (bit i = propeller i, 0-based). Frames and units: body FLU, SI.
 */
#ifndef FS_GLR_H
#define FS_GLR_H

#include <stdint.h>

#include "fs.h"
#include "fs_glr_generated.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Which residual fired (PropellerLossOutput.source: "", "esc", "imu", "esc_current", "imu+current"). */
enum {
    FS_GLR_SOURCE_NONE = 0,
    FS_GLR_SOURCE_ESC = 1,
    FS_GLR_SOURCE_IMU = 2,
    FS_GLR_SOURCE_ESC_CURRENT = 3,
    FS_GLR_SOURCE_IMU_CURRENT = 4
};

typedef struct {
    /* configuration (init) */
    fs_glr_detector_params_t params;
    fs_propeller_loss_params_t esc;
    fs_glr_vehicle_t vehicle;
    float thresholds[FS_GLR_ROTORS_MAX]; /* h for 1 .. FS_GLR_ROTORS_MAX hypotheses */
    int32_t window;                      /* onsets: round(window_s design_rate_hz) */
    float w_gyro[3];                     /* 1 / σ_g² */
    float w_acc;                         /* 1 / σ_az² */
    float wn[3];                         /* anchor natural frequencies (roll, pitch, yaw), rad/s */
    float wn_slow;
    float tau_cmd_s;                     /* max(command_tau_s, tau_motor_s) */
    /* the model of the working propellers (_set_failed) */
    uint32_t failed;
    uint8_t has_model;
    int32_t n_act;
    int32_t act[FS_GLR_ROTORS_MAX];
    int32_t n_hyps;
    int32_t hyp[FS_GLR_ROTORS_MAX];      /* the rotor of each single-propeller hypothesis */
    float uw[FS_GLR_ROTORS_MAX][3];      /* u_j ⊙ w_g, u_j = I⁻¹ (−(r_j × z_B) + z_B κ_τ/κ_fj) */
    float gjj[FS_GLR_ROTORS_MAX];        /* u_jᵀ W_g u_j */
    float threshold;
    /* running state */
    float omega_pred[FS_GLR_ROTORS_MAX];
    float omega_lag[FS_GLR_ROTORS_MAX];
    int32_t esc_count[FS_GLR_ROTORS_MAX];
    uint8_t esc_bad_now[FS_GLR_ROTORS_MAX];
    uint8_t esc_flagged;
    uint8_t esc_seen;
    uint8_t has_w_hat;
    float w_hat[3];
    float b_w[3];
    float b_a;
    float wdot_pred[3];
    float force_pred;
    float f_hat[FS_GLR_ROTORS_MAX];
    float armed_s;
    float hold_s;
    int32_t valid;
    int32_t head;                        /* ring column of the newest onset */
    /* the ESC current cross-check (EscCurrentCheck; its model is kept across detections) */
    fs_esc_current_params_t current;
    float cur_a[FS_GLR_ROTORS_MAX];      /* A_i = Σ λ^k (I − I0) Ω² */
    float cur_b[FS_GLR_ROTORS_MAX];      /* B_i = Σ λ^k Ω⁴; m_i = A_i / B_i */
    int32_t cur_samples[FS_GLR_ROTORS_MAX]; /* samples learned (saturating at INT32_MAX) */
    int32_t cur_count[FS_GLR_ROTORS_MAX];   /* consecutive low-current ESC samples (0: not low on the latest) */
    uint32_t cur_hits;                   /* rotors the current alone declares at the next advance */
    float sum_r[FS_GLR_ROTORS_MAX][FS_GLR_WINDOW_MAX]; /* R = Σ_{k≥j} (k − j + 1) p_k per onset j */
    float sum_q[FS_GLR_ROTORS_MAX][FS_GLR_WINDOW_MAX]; /* Q = Σ_{k≥j} q_k */
} fs_glr_detector_t;

/* advance's outputs (PropellerLossOutput without the record fields). */
typedef struct {
    uint32_t detected_now;
    int32_t source;        /* FS_GLR_SOURCE_* */
    uint32_t best;         /* the best hypothesis (0 if none was tested) */
    float statistic;       /* the largest Λ */
    float match_ratio;     /* threshold / Λ (+inf for Λ = 0) */
    float residual[4];     /* roll, pitch, yaw rate rad/s; z specific force m/s² */
} fs_glr_output_t;

/* FS_OK, or FS_ERR_ARG: more rotors than FS_GLR_ROTORS_MAX, a window above FS_GLR_WINDOW_MAX, opposing pairs,
 * non-positive sigmas or time constants. known_failed: a bit mask. The ESC current cross-check starts with
 * fs_esc_current_params_default and an empty current model. */
int32_t fs_glr_detector_init(fs_glr_detector_t *det, const fs_glr_detector_params_t *params,
                             const fs_propeller_loss_params_t *esc, const fs_glr_vehicle_t *vehicle,
                             const float thresholds[FS_GLR_ROTORS_MAX], uint32_t known_failed);
/* Replaces the ESC current cross-check's parameters (the learned model is kept). FS_OK, or FS_ERR_ARG (nothing
 * changed) unless 0 <= idle_current_A < inf, 0 < ratio_threshold < 1, min_load_A > 0, memory_samples >= 1,
 * 0 < confirm_min_gain < 1 and persistence >= 1 (EscCurrentParams also refuses min_speed_rad_s < 0 and
 * learn_samples < 1, harmless here: no rotor is tested without a learned load of at least min_load_A). */
int32_t fs_glr_detector_set_current(fs_glr_detector_t *det, const fs_esc_current_params_t *current);
/* A new ESC sample's measured speed magnitudes (rad/s) and currents (A), n_rotors values each: the current test;
 * call it before that IMU sample's fs_glr_detector_advance. current NULL (no current telemetry), use_current or
 * use_esc off: nothing. A sample without currents (a value not finite, or all <= 0) or on the ground (airborne
 * 0) restarts the low-current counts. */
void fs_glr_detector_note_esc_current(fs_glr_detector_t *det, const float speed_rad_s[], const float current_A[],
                                      int32_t airborne);
/* The motor-lag prediction (e.g. the measured speeds at arming), signed rad/s, vehicle.n_rotors values. */
void fs_glr_detector_reset_motor_model(fs_glr_detector_t *det, const float motor_speed_rad_s[]);
/* One IMU sample: gyro (rad/s, FLU), z specific force az (m/s²), the commanded signed speeds cmd (rad/s,
 * n_rotors values), dt_s, the measured |Ω| esc (NULL: none), airborne 0/1, a_xy (finiteness check only, may be
 * NULL). A non-finite input or dt_s <= 0 changes nothing and reports nothing. */
void fs_glr_detector_advance(fs_glr_detector_t *det, float gx, float gy, float gz, float az, const float cmd[],
                             float dt_s, const float esc[], int32_t airborne, const float a_xy[2],
                             fs_glr_output_t *out);

#ifdef __cplusplus
}
#endif

#endif /* FS_GLR_H */
