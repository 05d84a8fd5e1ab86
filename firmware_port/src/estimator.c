/*
 * estimator.c — the runtime around the core: life cycle, ground/flight phase, time ordering, supervision
 * and resets (mirrors the `Ekf` class of companion/estimation/estimator.py method by method) [I].
 *
 * Life cycle: uninitialised (IMU samples and ranges buffered until the vehicle is at rest and ≥ min_anchors
 * anchors have ranges_per_anchor ranges: multilateration + attitude from the accelerometer + yaw prior) →
 * ground phase (ρ̇ = −[ω×]ρ, gravity accelerometer model, ρ = 0 pseudo-measurement) ⇄ flight phase (P6).
 * Per IMU sample (one tick): predict → accelerometer → ranges due (time order, first-order delay
 * compensation) → check_state / innovation-fail → reset if needed.
 * Integer microseconds throughout; a float only for each step's Δt (≤ 1 s) and delays (≤ max_delay_s).
 */
#include <stddef.h>

#include "ekf_internal.h"
#include "ekf_math.h"

#define DEG2RAD (EKF_PI_F / 180.0f)

/* floor(v · 1e6) for a non-negative duration in seconds (the reference compares integer µs against the
 * float64 product; the float32 product of the decimal parameters rounds to the same integer). */
static EKF_NOINLINE int64_t seconds_to_us(float v)
{
    const float us = v * 1e6f;
    if (!(us < 2.0e9f)) {
        return (int64_t)1 << 52; /* "never" on any flight time scale */
    }
    return (int64_t)(int32_t)us;
}

static int positive(float v)
{
    return EKF_ISFINITE(v) && v > 0.0f;
}

#define CFG_OFF(f) ((uint16_t)offsetof(ekf_config_t, f))
/* Every float parameter that must be finite and > 0 (the dataclasses' __post_init__ checks). */
static const uint16_t POSITIVE_FLOATS[] = {
    CFG_OFF(ekf.vehicle.mass_kg), CFG_OFF(ekf.vehicle.kappa_f_N_s2), CFG_OFF(ekf.vehicle.gravity_m_s2),
    CFG_OFF(ekf.gyro_var_rad2_s2[0]), CFG_OFF(ekf.gyro_var_rad2_s2[1]), CFG_OFF(ekf.gyro_var_rad2_s2[2]),
    CFG_OFF(ekf.accel_var_m2_s4[0]), CFG_OFF(ekf.accel_var_m2_s4[1]), CFG_OFF(ekf.accel_var_m2_s4[2]),
    CFG_OFF(ekf.accel_process_var_m2_s4[0]), CFG_OFF(ekf.accel_process_var_m2_s4[1]),
    CFG_OFF(ekf.accel_process_var_m2_s4[2]), CFG_OFF(ekf.uwb_var_m2), CFG_OFF(ekf.uwb_gate),
    CFG_OFF(ekf.nominal_dt_s), CFG_OFF(ekf.accel_gate_nis), CFG_OFF(ekf.ground_accel_var_m2_s4[0]),
    CFG_OFF(ekf.ground_accel_var_m2_s4[1]), CFG_OFF(ekf.ground_accel_var_m2_s4[2]),
    CFG_OFF(ekf.ground_velocity_var_m2_s2), CFG_OFF(ekf.ground_process_var_m2_s4[0]),
    CFG_OFF(ekf.ground_process_var_m2_s4[1]), CFG_OFF(ekf.ground_process_var_m2_s4[2]), CFG_OFF(ekf.min_var),
    CFG_OFF(ekf.max_var), CFG_OFF(ekf.max_abs_cov), CFG_OFF(ekf.range_min_distance_m), CFG_OFF(ekf.max_range_m),
    CFG_OFF(init.yaw_prior_std_rad), CFG_OFF(init.max_rest_gyro_rad_s), CFG_OFF(init.max_rest_accel_dev_m_s2),
    CFG_OFF(init.pos_std_floor_m), CFG_OFF(init.vel_std_m_s), CFG_OFF(init.tilt_std_floor_rad),
    CFG_OFF(init.max_residual_m), CFG_OFF(supervisor.max_position_m), CFG_OFF(supervisor.max_velocity_m_s),
    CFG_OFF(supervisor.max_pos_std_m), CFG_OFF(supervisor.max_vel_std_m_s), CFG_OFF(supervisor.max_att_std_rad),
    CFG_OFF(supervisor.anchor_timeout_s), CFG_OFF(supervisor.reject_timeout_s), CFG_OFF(supervisor.max_mean_nis),
    CFG_OFF(supervisor.max_delay_s), CFG_OFF(supervisor.max_dt_s), CFG_OFF(phase.landed_thrust_ratio),
    CFG_OFF(phase.liftoff_thrust_ratio), CFG_OFF(ekf.anchor_bias_std_m), CFG_OFF(ekf.anchor_bias_ground_std_m),
    CFG_OFF(supervisor.ground_reinit_s),
};

/* An int32 parameter within [lo, hi]. */
typedef struct {
    uint16_t off;
    int16_t lo;
    int16_t hi;
} int_range_t;

static const int_range_t INT_RANGES[] = {
    {CFG_OFF(ekf.mode), EKF_MODE_A, EKF_MODE_B},
    {CFG_OFF(ekf.uwb_gate_mode), EKF_GATE_SQUARED, EKF_GATE_SIGMA},
    {CFG_OFF(ekf.q_discretisation), EKF_Q_DT2, EKF_Q_PSD},
    {CFG_OFF(ekf.vehicle.n_rotors), 1, EKF_MAX_ROTORS},
    {CFG_OFF(init.min_anchors), 4, EKF_MAX_ANCHORS},
    {CFG_OFF(init.ranges_per_anchor), 1, EKF_RECENT_MAX},
    {CFG_OFF(init.accel_samples), 1, EKF_INIT_SAMPLES_MAX},
    {CFG_OFF(supervisor.nis_window), 1, EKF_NIS_WINDOW_MAX},
    {CFG_OFF(supervisor.queue_size), 1, EKF_QUEUE_MAX},
    {CFG_OFF(supervisor.min_active_anchors), 1, 32767},
    {CFG_OFF(n_anchors), 1, EKF_MAX_ANCHORS},
};

int ekf_config_check(const ekf_config_t *cfg)
{
    const uint8_t *base = (const uint8_t *)cfg;
    const ekf_params_t *e = &cfg->ekf;
    uint32_t i;
    int ok = 1;
    for (i = 0u; i < sizeof(POSITIVE_FLOATS) / sizeof(POSITIVE_FLOATS[0]); ++i) {
        float v;
        ekf_copy_bytes(&v, base + POSITIVE_FLOATS[i], (uint32_t)sizeof(v));
        ok = ok && positive(v);
    }
    for (i = 0u; i < sizeof(INT_RANGES) / sizeof(INT_RANGES[0]); ++i) {
        int32_t v;
        ekf_copy_bytes(&v, base + INT_RANGES[i].off, (uint32_t)sizeof(v));
        ok = ok && v >= INT_RANGES[i].lo && v <= INT_RANGES[i].hi;
    }
    /* drag coefficients ≤ 0, min_var < max_var, 0 < landed < liftoff, hold ≥ 0, finite yaw prior */
    ok = ok && EKF_ISFINITE(e->vehicle.kappa_perp) && e->vehicle.kappa_perp <= 0.0f;
    ok = ok && EKF_ISFINITE(e->vehicle.kappa_par) && e->vehicle.kappa_par <= 0.0f;
    ok = ok && e->min_var < e->max_var && cfg->phase.landed_thrust_ratio < cfg->phase.liftoff_thrust_ratio;
    ok = ok && EKF_ISFINITE(cfg->phase.landed_hold_s) && cfg->phase.landed_hold_s >= 0.0f;
    ok = ok && EKF_ISFINITE(cfg->init.yaw_prior_rad);
    ok = ok && EKF_ISFINITE(e->anchor_bias_rw_m2_s) && e->anchor_bias_rw_m2_s >= 0.0f && e->anchor_bias <= 1u;
    ok = ok && !(e->anchor_bias_ground_z_m > 3.0e38f || e->anchor_bias_ground_z_m < -3.0e38f); /* NaN: unknown */
    for (i = 0u; ok && i < (uint32_t)cfg->n_anchors; ++i) {
        ok = ekf_all_finite(cfg->anchors_W_m[i], 3u);
    }
    return ok ? EKF_OK : EKF_ERR_CONFIG;
}

int ekf_init(ekf_t *ekf, const ekf_config_t *cfg)
{
    uint8_t *bytes = (uint8_t *)ekf;
    uint32_t i;
    if (ekf_config_check(cfg) != EKF_OK) {
        return EKF_ERR_CONFIG;
    }
    for (i = 0u; i < (uint32_t)sizeof(*ekf); ++i) {
        bytes[i] = 0u;
    }
    ekf_copy_bytes(&ekf->cfg, cfg, (uint32_t)sizeof(*cfg));
    ekf->initialised = 0u;
    ekf->phase = EKF_PHASE_UNINITIALISED;
    ekf->flight_phase_guess = EKF_PHASE_GROUND;
    ekf->t_us = EKF_T_NONE;
    ekf->esc_t_us = EKF_T_NONE;
    ekf->last_range_t_us = EKF_T_NONE;
    ekf->landed_override = -1;
    ekf->below_since_us = EKF_T_NONE;
    ekf->unhealthy_since_us = EKF_T_NONE;
    ekf_monitor_init(&ekf->monitor);
    ekf->ground_reinit_us = seconds_to_us(cfg->supervisor.ground_reinit_s);
    ekf->anchor_timeout_us = seconds_to_us(cfg->supervisor.anchor_timeout_s);
    ekf->reject_timeout_us = seconds_to_us(cfg->supervisor.reject_timeout_s);
    ekf->max_delay_us = seconds_to_us(cfg->supervisor.max_delay_s);
    ekf->max_dt_us = seconds_to_us(cfg->supervisor.max_dt_s);
    ekf->landed_hold_us = seconds_to_us(cfg->phase.landed_hold_s);
    if (ekf->max_dt_us < 1) {
        ekf->max_dt_us = 1;
    }
    ekf->last_range_innovation.nu = EKF_NANF;
    ekf->last_range_innovation.S = EKF_NANF;
    ekf->last_range_innovation.test_ratio = EKF_NANF;
    for (i = 0u; i < 3u; ++i) {
        ekf->last_accel_innovation[i] = ekf->last_range_innovation;
    }
    return EKF_OK;
}

void ekf_set_range_hook(ekf_t *ekf, ekf_range_hook_t hook, void *ctx)
{
    ekf->range_hook = hook;
    ekf->range_hook_ctx = ctx;
}

void ekf_reject(ekf_t *ekf, int32_t sensor, int32_t reason, int32_t anchor)
{
    ekf_monitor_reject(&ekf->monitor, ekf->cfg.n_anchors, sensor, reason, anchor);
}

void ekf_set_landed(ekf_t *ekf, int32_t landed)
{
    ekf->landed_override = landed < 0 ? -1 : (landed ? 1 : 0);
}

/* ------------------------------------------------------------------------------------------------------ */
/* inputs                                                                                                  */
/* ------------------------------------------------------------------------------------------------------ */
int ekf_push_esc(ekf_t *ekf, int64_t t_us, const float *omega_rad_s, int32_t n)
{
    float sum = 0.0f;
    float lo = 0.0f;
    int32_t i;
    if (omega_rad_s == 0 || n != ekf->cfg.ekf.vehicle.n_rotors) {
        ekf_reject(ekf, EKF_SENSOR_ESC, EKF_REASON_BAD_SHAPE, -1);
        return 0;
    }
    for (i = 0; i < n; ++i) {
        sum += omega_rad_s[i];
        lo = (i == 0 || omega_rad_s[i] < lo) ? omega_rad_s[i] : lo;
    }
    if (!EKF_ISFINITE(sum)) {
        ekf_reject(ekf, EKF_SENSOR_ESC, EKF_REASON_NON_FINITE, -1);
        return 0;
    }
    if (lo < 0.0f) {
        ekf_reject(ekf, EKF_SENSOR_ESC, EKF_REASON_OUT_OF_RANGE, -1);
        return 0;
    }
    if (ekf->esc_t_us != EKF_T_NONE && t_us < ekf->esc_t_us) {
        ekf_reject(ekf, EKF_SENSOR_ESC, EKF_REASON_OUT_OF_ORDER, -1);
        return 0;
    }
    ekf->esc_t_us = t_us;
    ekf_rotor_input(omega_rad_s, n, ekf->cfg.ekf.vehicle.kappa_f_N_s2, &ekf->rotors);
    return 1;
}

void ekf_rotor_input(const float *omega_rad_s, int32_t n, float kappa_f_N_s2, ekf_rotor_input_t *out)
{
    /* f = κ Σ θ̇ᵢ² (6.4), θ̇Σ = Σ |θ̇ᵢ| (6.7); (6.18) prints the square lost */
    float s2 = 0.0f;
    float s1 = 0.0f;
    int32_t i;
    for (i = 0; i < n; ++i) {
        const float w = omega_rad_s[i];
        s2 += w * w;
        s1 += w >= 0.0f ? w : -w;
    }
    out->thrust_N = kappa_f_N_s2 * s2;
    out->speed_sum_rad_s = s1;
}

/* Insert into the queue sorted by t_us (stable); full: drop the earliest (a heap's heappop). */
static void queue_push(ekf_t *ekf, int64_t t_us, int32_t anchor, float range_m, float var_m2)
{
    uint32_t pos;
    uint32_t i;
    if (ekf->queue_len >= (uint32_t)ekf->cfg.supervisor.queue_size) {
        for (i = 1u; i < ekf->queue_len; ++i) {
            ekf->queue[i - 1u] = ekf->queue[i];
        }
        ekf->queue_len -= 1u;
        ekf_reject(ekf, EKF_SENSOR_UWB, EKF_REASON_QUEUE_OVERFLOW, -1);
    }
    pos = ekf->queue_len; /* insert after the equal stamps: first in, first out, as the heap's (t, seq) */
    while (pos > 0u && ekf->queue[pos - 1u].t_us > t_us) {
        ekf->queue[pos] = ekf->queue[pos - 1u];
        --pos;
    }
    ekf->queue[pos].t_us = t_us;
    ekf->queue[pos].range_m = range_m;
    ekf->queue[pos].var_m2 = var_m2;
    ekf->queue[pos].anchor = anchor;
    ekf->queue_len += 1u;
}

int ekf_push_range(ekf_t *ekf, int64_t t_us, int32_t anchor, float range_m, float var_m2)
{
    int32_t reason = EKF_REASON_NONE;
    if (anchor < 0 || anchor >= ekf->cfg.n_anchors) {
        reason = EKF_REASON_UNKNOWN_ANCHOR;
    } else if (!EKF_ISFINITE(range_m)) {
        reason = EKF_REASON_NON_FINITE;
    } else if (range_m < 0.0f || range_m > ekf->cfg.ekf.max_range_m) {
        reason = EKF_REASON_OUT_OF_RANGE;
    } else if (ekf->t_us != EKF_T_NONE && ekf->t_us - t_us > ekf->max_delay_us) {
        reason = EKF_REASON_STALE;
    } else if (ekf->last_range_t_us != EKF_T_NONE && t_us < ekf->last_range_t_us) {
        reason = EKF_REASON_OUT_OF_ORDER;
    }
    if (reason != EKF_REASON_NONE) {
        ekf_reject(ekf, EKF_SENSOR_UWB, reason, reason == EKF_REASON_UNKNOWN_ANCHOR ? -1 : anchor);
        return reason;
    }
    if (!(var_m2 > 0.0f)) { /* NaN or ≤ 0: the configured Var(η_uwb); inf: rejected as NUMERIC at the update */
        var_m2 = ekf->cfg.ekf.uwb_var_m2;
    }
    queue_push(ekf, t_us, anchor, range_m, var_m2);
    return EKF_REASON_NONE;
}

/* ------------------------------------------------------------------------------------------------------ */
/* internals                                                                                               */
/* ------------------------------------------------------------------------------------------------------ */
static void update_phase(ekf_t *ekf, int64_t t_us)
{
    const ekf_phase_params_t *ph = &ekf->cfg.phase;
    int32_t guess = ekf->flight_phase_guess;
    if (ekf->landed_override >= 0) {
        guess = ekf->landed_override ? EKF_PHASE_GROUND : EKF_PHASE_FLIGHT;
    } else {
        const ekf_vehicle_params_t *veh = &ekf->cfg.ekf.vehicle;
        const float ratio = ekf->rotors.thrust_N / (veh->mass_kg * veh->gravity_m_s2);
        if (guess == EKF_PHASE_GROUND && ratio >= ph->liftoff_thrust_ratio) {
            guess = EKF_PHASE_FLIGHT;
            ekf->below_since_us = EKF_T_NONE;
        } else if (guess == EKF_PHASE_FLIGHT) {
            if (ratio < ph->landed_thrust_ratio) {
                if (ekf->below_since_us == EKF_T_NONE) {
                    ekf->below_since_us = t_us;
                }
                if (t_us - ekf->below_since_us >= ekf->landed_hold_us) {
                    guess = EKF_PHASE_GROUND;
                }
            } else {
                ekf->below_since_us = EKF_T_NONE;
            }
        }
    }
    ekf->flight_phase_guess = guess;
    if (ekf->initialised) {
        if (guess == EKF_PHASE_GROUND && ekf->phase == EKF_PHASE_FLIGHT) {
            ekf_touchdown(&ekf->core, &ekf->cfg.ekf); /* the contact stops the vehicle (mm_accel.touchdown) */
        } else if (guess == EKF_PHASE_FLIGHT && ekf->phase == EKF_PHASE_GROUND) {
            ekf->init_len = 0u; /* the ground recovery's samples are those since the last touchdown */
            ekf->init_head = 0u;
        }
        ekf->phase = guess;
    }
}

static void recent_append(ekf_t *ekf, int32_t anchor, int64_t t_us, float range_m, float var_m2)
{
    const uint32_t cap = (uint32_t)(ekf->cfg.init.ranges_per_anchor > 3 ? ekf->cfg.init.ranges_per_anchor : 3);
    const uint32_t head = ekf->recent_head[anchor];
    ekf->recent[anchor][head].t_us = t_us;
    ekf->recent[anchor][head].range_m = range_m;
    ekf->recent[anchor][head].var_m2 = var_m2;
    ekf->recent_head[anchor] = head + 1u >= cap ? 0u : head + 1u;
    if (ekf->recent_len[anchor] < cap) {
        ekf->recent_len[anchor] += 1u;
    }
}

/* Per anchor with ≥ min_count ranges no older than max_age_us: the median range (_latest_ranges).
 * Returns the number of anchors; idx/anchors/rng filled in anchor order; *var_max: the largest Var(η_uwb) of
 * the ranges taken (the fix's σ²). */
static int32_t latest_ranges(ekf_t *ekf, int64_t t_us, int64_t max_age_us, int32_t min_count,
                             float anchors[][3], float *rng, float *var_max)
{
    int32_t count = 0;
    int32_t a;
    float vmax = 0.0f;
    for (a = 0; a < ekf->cfg.n_anchors; ++a) {
        float vals[EKF_RECENT_MAX];
        int32_t nv = 0;
        uint32_t i;
        int32_t j;
        float va = 0.0f;
        for (i = 0u; i < ekf->recent_len[a]; ++i) {
            /* the ring's entries in insertion order do not matter for a median */
            const ekf_recent_range_t *e = &ekf->recent[a][i];
            if (t_us - e->t_us <= max_age_us) {
                va = (e->var_m2 > va && EKF_ISFINITE(e->var_m2)) ? e->var_m2 : va; /* inf: the update rejects it */
                /* insertion sort */
                j = nv;
                while (j > 0 && vals[j - 1] > e->range_m) {
                    vals[j] = vals[j - 1];
                    --j;
                }
                vals[j] = e->range_m;
                ++nv;
            }
        }
        if (nv >= min_count && nv > 0) {
            vmax = va > vmax ? va : vmax;
            anchors[count][0] = ekf->cfg.anchors_W_m[a][0];
            anchors[count][1] = ekf->cfg.anchors_W_m[a][1];
            anchors[count][2] = ekf->cfg.anchors_W_m[a][2];
            rng[count] = (nv % 2 == 1) ? vals[nv / 2] : 0.5f * (vals[nv / 2 - 1] + vals[nv / 2]);
            ekf->ml_index[count] = a;
            if (ekf->core.n_bias > 0) {
                rng[count] -= ekf->core.b[a]; /* the kept bias estimate (_bias_corrected) */
            }
            ++count;
        }
    }
    *var_max = vmax;
    return count;
}

/* How many anchors the last fix used (ekf->ml_index[0..n)). */
static int32_t fix_anchors(const ekf_t *ekf)
{
    return ekf->ml_count;
}

static float min_anchor_z(const ekf_t *ekf)
{
    float z = ekf->cfg.anchors_W_m[0][2];
    int32_t a;
    for (a = 1; a < ekf->cfg.n_anchors; ++a) {
        z = ekf->cfg.anchors_W_m[a][2] < z ? ekf->cfg.anchors_W_m[a][2] : z;
    }
    return z;
}

/* latest_ranges + multilaterate into ekf->ml: the fix both the initialisation and the in-flight reset use.
 * 1 if ekf->ml holds a usable fix. */
static EKF_NOINLINE int fix_from_ranges(ekf_t *ekf, int64_t t_us, int64_t max_age_us, int32_t min_count,
                                        int32_t min_anchors, const float *x0, float max_residual_m, int mirror)
{
    float var_max;
    const int32_t n = latest_ranges(ekf, t_us, max_age_us, min_count, ekf->ml_anchors, ekf->ml_ranges, &var_max);
    const float z_min = min_anchor_z(ekf) - 0.5f;
    ekf->ml_count = n;
    if (n < min_anchors) {
        return 0;
    }
    /* σ of the fix's covariance σ²(JᵀJ)⁻¹: the noise the ranges were queued with (an honest P0) */
    return ekf_multilaterate((const float(*)[3])ekf->ml_anchors, ekf->ml_ranges, n,
                             EKF_SQRTF(var_max > 0.0f ? var_max : ekf->cfg.ekf.uwb_var_m2), x0, 20, max_residual_m,
                             mirror ? &z_min : 0, 1.0f, 1.0f, &ekf->ml) == EKF_OK &&
           ekf->ml.ok;
}

static void reinitialise(ekf_t *ekf)
{
    if (ekf->initialised && ekf_all_finite(ekf->core.q_ref, 4u)) {
        uint32_t i;
        for (i = 0u; i < 4u; ++i) {
            ekf->kept_q[i] = ekf->core.q_ref[i];
        }
        ekf->has_kept_q = 1u;
    }
    ekf->initialised = 0u;
    ekf->phase = EKF_PHASE_UNINITIALISED;
    ekf->init_len = 0u;
    ekf->init_head = 0u;
}

/* The mean specific force of the IMU ring into fm; 1 when the vehicle is at rest (the norm of the mean gyro and
 * the deviation of the mean specific force's norm from ‖g‖ within the InitParams limits; Ekf._at_rest). */
static EKF_NOINLINE int rest_test(const ekf_t *ekf, float fm[3])
{
    const ekf_init_params_t *ini = &ekf->cfg.init;
    float gm[3] = {0.0f, 0.0f, 0.0f};
    float dev;
    uint32_t i;
    uint32_t k;
    fm[0] = 0.0f;
    fm[1] = 0.0f;
    fm[2] = 0.0f;
    for (i = 0u; i < ekf->init_len; ++i) {
        for (k = 0u; k < 3u; ++k) {
            fm[k] += ekf->init_accel[i][k];
            gm[k] += ekf->init_gyro[i][k];
        }
    }
    for (k = 0u; k < 3u; ++k) {
        fm[k] /= (float)ekf->init_len;
        gm[k] /= (float)ekf->init_len;
    }
    dev = EKF_SQRTF(fm[0] * fm[0] + fm[1] * fm[1] + fm[2] * fm[2]) - ekf->cfg.ekf.vehicle.gravity_m_s2;
    return EKF_SQRTF(gm[0] * gm[0] + gm[1] * gm[1] + gm[2] * gm[2]) <= ini->max_rest_gyro_rad_s &&
           (dev >= 0.0f ? dev : -dev) <= ini->max_rest_accel_dev_m_s2;
}

/* The initial state from the fix in ekf->ml (Ekf._initial_fix after the multilateration): at rest the attitude
 * from the mean specific force fm, in flight the kept attitude; P0; the anchor-bias block. 1 on success. */
static EKF_NOINLINE int state_from_fix(ekf_t *ekf, int at_rest, const float fm[3])
{
    const ekf_init_params_t *ini = &ekf->cfg.init;
    const ekf_params_t *p = &ekf->cfg.ekf;
    const float g = p->vehicle.gravity_m_s2;
    const ekf_multilateration_t *ml = &ekf->ml;
    float q[4];
    float tilt_std;
    float vel_std;
    static const float zero3[3] = {0.0f, 0.0f, 0.0f};
    if (!at_rest && ekf->has_kept_q) {
        /* (re)initialisation in flight: the accelerometer does not see the tilt (6.9): keep the last
         * attitude (else level), with a wide prior */
        ekf_copy_bytes(q, ekf->kept_q, (uint32_t)sizeof(q));
    } else {
        const float up[3] = {0.0f, 0.0f, g};
        if (ekf_attitude_from_accel(at_rest ? fm : up, ini->yaw_prior_rad, q) != EKF_OK) {
            return 0;
        }
    }
    if (at_rest) {
        const float var_xy = p->ground_accel_var_m2_s4[0] > p->ground_accel_var_m2_s4[1]
                                 ? p->ground_accel_var_m2_s4[0]
                                 : p->ground_accel_var_m2_s4[1];
        tilt_std = EKF_SQRTF(var_xy / (float)ekf->init_len) / g;
        vel_std = -1.0f;
    } else {
        tilt_std = 10.0f * DEG2RAD;
        vel_std = 2.0f;
    }
    ekf_initial_state(&ekf->core, ml->pos_W_m, (const float(*)[3])ml->cov_m2, q, ini, p, tilt_std, zero3, vel_std,
                      -1.0f);
    if (p->anchor_bias) {
        ekf_augment_fix(&ekf->core, p, (const float(*)[3])ekf->cfg.anchors_W_m, ekf->cfg.n_anchors, ekf->ml_index,
                        fix_anchors(ekf));
        if (at_rest && EKF_ISFINITE(p->anchor_bias_ground_z_m)) { /* the known ground plane, once per fix at rest */
            static const uint8_t iz[1] = {(uint8_t)EKF_STATE_Z};
            static const float hz[1] = {1.0f};
            float s;
            if (ekf_scalar_update(&ekf->core, iz, hz, 1u, p->anchor_bias_ground_z_m - ekf->core.x[EKF_STATE_Z],
                                  p->anchor_bias_ground_std_m * p->anchor_bias_ground_std_m, &s) == EKF_OK) {
                (void)ekf_finalize(&ekf->core, p, 0);
            }
        }
    }
    return 1;
}

static EKF_NOINLINE void try_initialise(ekf_t *ekf, int64_t t_us)
{
    const ekf_init_params_t *ini = &ekf->cfg.init;
    float fm[3];
    int at_rest;
    if (ekf->init_len < (uint32_t)ini->accel_samples) {
        return;
    }
    at_rest = rest_test(ekf, fm);
    if (!at_rest && ekf->flight_phase_guess != EKF_PHASE_FLIGHT) {
        return;
    }
    if (!fix_from_ranges(ekf, t_us, at_rest ? 2000000 : 500000, at_rest ? ini->ranges_per_anchor : 1,
                         ini->min_anchors, 0, ini->max_residual_m, 1) ||
        !state_from_fix(ekf, at_rest, fm)) {
        return;
    }
    ekf->initialised = 1u;
    ekf->phase = ekf->flight_phase_guess;
    ekf->monitor.first_reject_us = EKF_T_NONE;
}

/* Ground phase (Ekf._ground_recovery): an estimate unhealthy for ground_reinit_s while the vehicle rests is
 * re-initialised from a fresh multilateration (reset EKF_FAULT_GROUND_UNHEALTHY); without a fix or not at rest
 * it is kept and the test repeats after the next ground_reinit_s. */
static EKF_NOINLINE void ground_recovery(ekf_t *ekf, int64_t t_us)
{
    const ekf_init_params_t *ini = &ekf->cfg.init;
    float fm[3];
    if ((ekf_monitor_flags(&ekf->monitor, &ekf->cfg.supervisor, t_us, ekf->cfg.n_anchors, ekf->anchor_timeout_us) &
         EKF_FLAGS_UNHEALTHY) == 0u) {
        ekf->unhealthy_since_us = EKF_T_NONE;
        return;
    }
    if (ekf->unhealthy_since_us == EKF_T_NONE) {
        ekf->unhealthy_since_us = t_us;
        return;
    }
    if (t_us - ekf->unhealthy_since_us < ekf->ground_reinit_us) {
        return;
    }
    ekf->unhealthy_since_us = t_us;
    if (ekf->init_len < (uint32_t)ini->accel_samples || !rest_test(ekf, fm) ||
        !fix_from_ranges(ekf, t_us, 2000000, ini->ranges_per_anchor, ini->min_anchors, 0, ini->max_residual_m, 1)) {
        return;
    }
    ekf_monitor_record_reset(&ekf->monitor, t_us, EKF_FAULT_GROUND_UNHEALTHY);
    (void)state_from_fix(ekf, 1, fm);
    ekf->unhealthy_since_us = EKF_T_NONE;
}

/* Out-of-bounds / divergence reset (counted). In flight: re-multilaterate, keep velocity and attitude.
 * `old` = the state the reset keeps from: the current one, or the pre-tick backup after a failed step. */
static EKF_NOINLINE void reset(ekf_t *ekf, int64_t t_us, int32_t fault, int reinit, int from_backup)
{
    const ekf_params_t *p = &ekf->cfg.ekf;
    const ekf_supervisor_params_t *sup = &ekf->cfg.supervisor;
    const ekf_multilateration_t *ml = &ekf->ml;
    float *q = ekf->core.q_ref;
    float pos_old[3];
    float rho[3];
    float att_std[3];
    float tilt;
    float yaw;
    int p_finite;
    int rho_ok;
    uint32_t i;
    ekf_monitor_record_reset(&ekf->monitor, t_us, fault);
    if (ekf->core.n_bias > 0) { /* a non-finite bias block is not kept: the next start takes the prior */
        int32_t a;
        float acc = 0.0f;
        for (a = 0; a < ekf->core.n_bias; ++a) {
            acc += 0.0f * ekf->core.b[a] + 0.0f * ekf->core.Pbb[a][a];
        }
        ekf->core.n_bias = acc == 0.0f ? ekf->core.n_bias : 0;
    }
    /* what the reset keeps: the pre-tick copy after a failed step (put back), else the current state */
    if (from_backup) {
        ekf_copy_bytes(q, ekf->backup_q, (uint32_t)sizeof(ekf->backup_q));
        ekf_copy_bytes(ekf->core.x, ekf->backup_x, (uint32_t)sizeof(ekf->backup_x));
    }
    for (i = 0u; i < 3u; ++i) {
        pos_old[i] = ekf->core.x[i];
        rho[i] = ekf->core.x[3u + i];
        att_std[i] = from_backup ? ekf->backup_att_var[i] : ekf->core.P[6u + i][6u + i];
    }
    p_finite = ekf_all_finite(att_std, 3u); /* the pre-tick P passed finalize: its diagonal was finite */
    for (i = 0u; !from_backup && i < EKF_STATE_DIM; ++i) { /* the upper triangle (the stored part) */
        p_finite = p_finite && ekf_all_finite(&ekf->core.P[i][i], EKF_STATE_DIM - i);
    }
    if (reinit || !ekf->initialised || !ekf_all_finite(q, 4u) ||
        /* re-multilaterate from the latest ranges, from the old position, then without it (mirror test) */
        (!fix_from_ranges(ekf, t_us, 500000, 1, 4, ekf_all_finite(pos_old, 3u) ? pos_old : 0, 2.0f, 0) &&
         !fix_from_ranges(ekf, t_us, 500000, 1, 4, 0, 2.0f, 1))) {
        reinitialise(ekf);
        return;
    }
    rho_ok = ekf_all_finite(rho, 3u);
    for (i = 0u; i < 3u; ++i) {
        rho_ok = rho_ok && rho[i] < sup->max_velocity_m_s && rho[i] > -sup->max_velocity_m_s;
        att_std[i] = p_finite && att_std[i] > 0.0f ? EKF_SQRTF(att_std[i]) : 0.0f;
    }
    if (!rho_ok) {
        rho[0] = 0.0f;
        rho[1] = 0.0f;
        rho[2] = 0.0f;
    }
    tilt = att_std[0] > att_std[1] ? att_std[0] : att_std[1];
    tilt = tilt > 3.0f * DEG2RAD ? tilt : 3.0f * DEG2RAD;
    yaw = att_std[2] > 15.0f * DEG2RAD ? att_std[2] : 15.0f * DEG2RAD;
    ekf_initial_state(&ekf->core, ml->pos_W_m, (const float(*)[3])ml->cov_m2, q, &ekf->cfg.init, p, tilt, rho,
                      1.0f, yaw);
    if (p->anchor_bias) { /* the bias block is kept (the anchors did not change), its correlations renewed */
        ekf_augment_fix(&ekf->core, p, (const float(*)[3])ekf->cfg.anchors_W_m, ekf->cfg.n_anchors, ekf->ml_index,
                        fix_anchors(ekf));
    }
    ekf->monitor.first_reject_us = EKF_T_NONE;
}

static EKF_NOINLINE void emit_range(ekf_t *ekf, int64_t t_r, int32_t anchor, float range_m, const ekf_innovation_t *inn)
{
    ekf_range_record_t rec;
    if (ekf->range_hook == 0) {
        return;
    }
    rec.t_us = t_r;
    rec.anchor = anchor;
    rec.range_m = range_m;
    rec.nu = inn->nu;
    rec.S = inn->S;
    rec.test_ratio = inn->test_ratio;
    rec.accepted = inn->accepted;
    rec.reason = inn->reason;
    ekf->range_hook(ekf->range_hook_ctx, &rec);
}

/* Pop every queued range stamped ≤ t_us, in (t_us, seq) order; `apply` selects the filter update
 * (initialised) or only the buffering for the initialisation. */
static EKF_NOINLINE void take_due_ranges(ekf_t *ekf, int64_t t_us, int apply)
{
    uint32_t taken = 0u;
    uint32_t i;
    while (taken < ekf->queue_len && ekf->queue[taken].t_us <= t_us) {
        const ekf_queued_range_t e = ekf->queue[taken];
        ++taken;
        if (!apply) {
            ekf->last_range_t_us = e.t_us;
            recent_append(ekf, e.anchor, e.t_us, e.range_m, e.var_m2);
            continue;
        }
        if (ekf->last_range_t_us != EKF_T_NONE && e.t_us < ekf->last_range_t_us) {
            ekf_reject(ekf, EKF_SENSOR_UWB, EKF_REASON_OUT_OF_ORDER, e.anchor);
            continue;
        }
        ekf->last_range_t_us = e.t_us;
        recent_append(ekf, e.anchor, e.t_us, e.range_m, e.var_m2);
        {
            ekf_innovation_t inn;
            const float delay_s = ekf_us_to_s(t_us - e.t_us);
            ekf_update_range(&ekf->core, e.range_m, ekf->cfg.anchors_W_m[e.anchor], &ekf->cfg.ekf, delay_s, e.var_m2,
                             ekf->core.n_bias > 0 ? (int32_t)EKF_STATE_B0 + e.anchor : -1, &inn);
            ekf_monitor_record_range(&ekf->monitor, &ekf->cfg.supervisor, t_us, e.anchor, &inn);
            emit_range(ekf, e.t_us, e.anchor, e.range_m, &inn);
            ekf->last_range_innovation = inn;
        }
    }
    for (i = taken; i < ekf->queue_len; ++i) {
        ekf->queue[i - taken] = ekf->queue[i];
    }
    ekf->queue_len -= taken;
}

static void supervise(ekf_t *ekf, int64_t t_us)
{
    int32_t fault = ekf_check_state(&ekf->core, &ekf->cfg.supervisor);
    if (fault == EKF_FAULT_NONE && ekf_monitor_innovation_fail(&ekf->monitor, t_us, ekf->reject_timeout_us)) {
        fault = EKF_FAULT_INNOVATION_FAIL;
    }
    if (fault != EKF_FAULT_NONE) {
        reset(ekf, t_us, fault, 0, 0);
    } else if (ekf->phase == EKF_PHASE_GROUND) {
        ground_recovery(ekf, t_us);
    } else {
        ekf->unhealthy_since_us = EKF_T_NONE;
    }
}

/* Append one IMU sample to the ring of the last accel_samples samples. */
static void ring_append(ekf_t *ekf, const float gyro[3], const float accel[3])
{
    const uint32_t cap = (uint32_t)ekf->cfg.init.accel_samples;
    const uint32_t head = ekf->init_head;
    uint32_t k;
    for (k = 0u; k < 3u; ++k) {
        ekf->init_gyro[head][k] = gyro[k];
        ekf->init_accel[head][k] = accel[k];
    }
    ekf->init_head = head + 1u >= cap ? 0u : head + 1u;
    if (ekf->init_len < cap) {
        ekf->init_len += 1u;
    }
}

static EKF_NOINLINE void collect_for_init(ekf_t *ekf, int64_t t_us, const float gyro[3], const float accel[3])
{
    ring_append(ekf, gyro, accel);
    take_due_ranges(ekf, t_us, 0);
    try_initialise(ekf, t_us);
}

/* The ground phase's ρ = 0 pseudo-measurement (its innovations are not reported, as in the reference). */
static EKF_NOINLINE int ground_zero_velocity(ekf_t *ekf)
{
    ekf_innovation_t zv[3];
    return ekf_update_zero_velocity(&ekf->core, &ekf->cfg.ekf, zv);
}

/* One tick of the initialised filter (push_imu after the checks): predict (sub-stepped over long gaps) →
 * accelerometer (→ zero velocity on the ground) → ranges due → supervision; a failed step resets. */
static EKF_NOINLINE void tick_initialised(ekf_t *ekf, int64_t t_us, const float gyro_rad_s[3], const float accel_m_s2[3])
{
    const ekf_params_t *p = &ekf->cfg.ekf;
    int64_t dt_us;
    int32_t n_sub;
    int32_t k;
    int on_ground;
    float dt_s;
    uint32_t i;
    int status = EKF_OK;
    dt_us = t_us - ekf->t_us;
    if (dt_us > 1000000) {
        reset(ekf, t_us, EKF_FAULT_IMU_GAP, 1, 0);
        ekf->t_us = t_us;
        return;
    }
    /* sub-step gaps longer than max_dt_s */
    if (dt_us <= ekf->max_dt_us) {
        n_sub = 1;
    } else { /* here max_dt_us < dt_us ≤ 1 s: int32 division (no int64 library helper) */
        const int32_t d = (int32_t)dt_us;
        const int32_t m = (int32_t)ekf->max_dt_us;
        n_sub = (d + m - 1) / m;
    }
    dt_s = (float)(int32_t)dt_us * 1e-6f;
    on_ground = ekf->phase == EKF_PHASE_GROUND;
    ekf_copy_bytes(ekf->backup_x, ekf->core.x, (uint32_t)sizeof(ekf->backup_x));
    ekf_copy_bytes(ekf->backup_q, ekf->core.q_ref, (uint32_t)sizeof(ekf->backup_q));
    for (i = 0u; i < 3u; ++i) {
        ekf->backup_att_var[i] = ekf->core.P[6u + i][6u + i];
    }
    for (k = 0; k < n_sub && status == EKF_OK; ++k) {
        status = ekf_predict(&ekf->core, gyro_rad_s, &ekf->rotors, dt_s / (float)n_sub, p, on_ground);
    }
    if (status == EKF_OK) {
        (void)ekf_update_accel(&ekf->core, accel_m_s2, &ekf->rotors, dt_s, p, on_ground, ekf->last_accel_innovation);
        ekf_monitor_record_accel(&ekf->monitor, ekf->last_accel_innovation);
        if (on_ground) {
            status = ground_zero_velocity(ekf);
        }
    }
    if (status != EKF_OK) {
        ekf->t_us = t_us;
        reset(ekf, t_us, EKF_FAULT_NON_FINITE, 0, 1);
        return;
    }
    ekf->t_us = t_us;
    if (on_ground) { /* the last samples at rest, for the ground recovery's at-rest test and attitude */
        ring_append(ekf, gyro_rad_s, accel_m_s2);
    }
    take_due_ranges(ekf, t_us, 1);
    supervise(ekf, t_us);
}

int ekf_push_imu(ekf_t *ekf, int64_t t_us, const float gyro_rad_s[3], const float accel_m_s2[3])
{
    if (!ekf_all_finite(gyro_rad_s, 3u) || !ekf_all_finite(accel_m_s2, 3u)) {
        ekf_reject(ekf, EKF_SENSOR_IMU, EKF_REASON_NON_FINITE, -1);
        return 0;
    }
    if (ekf->t_us != EKF_T_NONE && t_us <= ekf->t_us) {
        ekf_reject(ekf, EKF_SENSOR_IMU, EKF_REASON_OUT_OF_ORDER, -1);
        return 0;
    }
    ekf->monitor.accepted[EKF_SENSOR_IMU] += 1u;
    update_phase(ekf, t_us);
    if (!ekf->initialised) {
        collect_for_init(ekf, t_us, gyro_rad_s, accel_m_s2);
        ekf->t_us = t_us;
        return 1;
    }
    tick_initialised(ekf, t_us, gyro_rad_s, accel_m_s2);
    return 1;
}

/* ------------------------------------------------------------------------------------------------------ */
/* outputs                                                                                                 */
/* ------------------------------------------------------------------------------------------------------ */
int32_t ekf_anchor_biases(const ekf_t *ekf, float *bias_m, float *std_m)
{
    int32_t a;
    if (!ekf->initialised || !ekf->cfg.ekf.anchor_bias) {
        return 0;
    }
    for (a = 0; a < ekf->core.n_bias; ++a) {
        const float v = ekf->core.Pbb[a][a];
        bias_m[a] = ekf->core.b[a];
        std_m[a] = v > 0.0f ? EKF_SQRTF(v) : 0.0f;
    }
    return ekf->core.n_bias;
}

int ekf_get_state(const ekf_t *ekf, ekf_estimate_t *out)
{
    float R[9];
    uint32_t i;
    const float *x = ekf->core.x;
    if (!ekf->initialised || ekf->t_us == EKF_T_NONE) {
        return 0;
    }
    ekf_quat_to_rotation(ekf->core.q_ref, R);
    out->t_us = ekf->t_us;
    for (i = 0u; i < 3u; ++i) {
        out->pos_W_m[i] = x[i];
        out->vel_B_m_s[i] = x[3u + i];
        out->vel_W_m_s[i] = R[3u * i] * x[3] + R[3u * i + 1u] * x[4] + R[3u * i + 2u] * x[5];
    }
    for (i = 0u; i < 4u; ++i) {
        out->q_WB[i] = ekf->core.q_ref[i];
    }
    ekf_symmetric_copy((const float(*)[EKF_STATE_DIM])ekf->core.P, out->P);
    out->phase = ekf->phase;
    return 1;
}
