/*
 * fs_glr_detector.c — the GLR propeller-loss detector (mirrors companion/failsafe/propeller_loss.py
 * GlrPropellerLossDetector.advance, single-propeller hypotheses): ESC residual on the motor-lag prediction;
 * the critically damped complementary filter anchoring the predicted rate (bias state) and the z specific-force
 * residual; per hypothesis j and onset, S = Δt R + Q and E = a2 Σk² + c2 k from running onset sums, Λ = S²/(2E)
 * for S > 0 (the best found by cross-multiplication: one division per sample); the decision with the gain range,
 * the re-arm time and the ESC hold; then the next sample's prediction ((3.4) forces, (3.3) angular acceleration).
 * The ESC current cross-check (EscCurrentCheck.test, note_esc_current): per rotor the current model
 * I = I0 + m_i Ω² by least squares with forgetting, a low-current count, and its two uses in the decision.
 */
#include "fs_glr.h"
#include "fs_internal.h"

static float fs_glr_min(float a, float b)
{
    return a < b ? a : b;
}

static float fs_glr_abs(float a)
{
    return a < 0.0f ? -a : a;
}

/* struct copy as a loop (no memcpy call in the freestanding object); src NULL: all bits zero (0.0f, 0) */
static void fs_glr_copy(void *dst, const void *src, uint32_t n)
{
    uint8_t *d = (uint8_t *)dst;
    const uint8_t *s = (const uint8_t *)src;
    uint32_t i;
    for (i = 0; i < n; ++i) {
        d[i] = s ? s[i] : 0u;
    }
}

/* _set_failed: the model of the working propellers, the hypotheses, the threshold; restarts the test. */
static void fs_glr_set_failed(fs_glr_detector_t *d, uint32_t failed)
{
    const fs_glr_vehicle_t *v = &d->vehicle;
    const int32_t n = v->n_rotors;
    int32_t n_failed = 0;
    int32_t i;
    int32_t k;
    d->failed = failed;
    d->valid = 0; /* _reset_test */
    d->armed_s = 0.0f;
    d->hold_s = 0.0f;
    d->cur_hits = 0u;
    d->head = 0;
    d->n_act = 0;
    for (i = 0; i < n; ++i) {
        d->cur_count[i] = 0;
        if (failed >> i & 1u) {
            ++n_failed;
        } else {
            d->act[d->n_act++] = i;
        }
    }
    d->has_model = n_failed < n;
    d->n_hyps = 0;
    if (n_failed < n - 1) { /* hypotheses: every working propeller (no opposing pairs) */
        for (k = 0; k < d->n_act; ++k) {
            d->hyp[d->n_hyps++] = d->act[k];
        }
        d->threshold = d->thresholds[d->n_hyps - 1];
    }
    for (i = 0; i < n; ++i) { /* u_j = I⁻¹ (−(r_j × z_B) + z_B κ_τ/κ_fj), weighted by W_g */
        const float *r = v->rotor_positions_m[i];
        float m[3];
        float u[3];
        m[0] = -r[1];
        m[1] = r[0];
        m[2] = v->kappa_f[i] != 0.0f ? v->kappa_tau_N_m_s2 / v->kappa_f[i] : 0.0f;
        d->gjj[i] = 0.0f;
        for (k = 0; k < 3; ++k) {
            u[k] = v->inertia_inv[k][0] * m[0] + v->inertia_inv[k][1] * m[1] + v->inertia_inv[k][2] * m[2];
            d->uw[i][k] = u[k] * d->w_gyro[k];
            d->gjj[i] += d->uw[i][k] * u[k];
        }
    }
}

int32_t fs_glr_detector_init(fs_glr_detector_t *det, const fs_glr_detector_params_t *params,
                             const fs_propeller_loss_params_t *esc, const fs_glr_vehicle_t *vehicle,
                             const float thresholds[FS_GLR_ROTORS_MAX], uint32_t known_failed)
{
    const float two_pi = 6.283185307179586f;
    const float win = params->window_s * params->design_rate_hz;
    int32_t i;
    if (vehicle->n_rotors < 1 || vehicle->n_rotors > FS_GLR_ROTORS_MAX || params->opposing_pairs
        || !(win >= 0.5f && win < (float)FS_GLR_WINDOW_MAX + 0.5f) || !(vehicle->mass_kg > 0.0f)
        || !(vehicle->tau_motor_s > 0.0f) || !(params->command_tau_s > 0.0f)
        || (known_failed >> vehicle->n_rotors) != 0u) {
        return FS_ERR_ARG;
    }
    for (i = 0; i < 3; ++i) {
        if (!(params->gyro_sigma_rad_s[i] > 0.0f) || !(params->accel_sigma_m_s2[i] > 0.0f)) {
            return FS_ERR_ARG;
        }
    }
    fs_glr_copy(det, 0, (uint32_t)sizeof *det); /* every running state and the current model start at zero */
    fs_glr_copy(&det->params, params, (uint32_t)sizeof *params);
    fs_glr_copy(&det->esc, esc, (uint32_t)sizeof *esc);
    fs_glr_copy(&det->vehicle, vehicle, (uint32_t)sizeof *vehicle);
    fs_glr_copy(det->thresholds, thresholds, (uint32_t)sizeof det->thresholds);
    det->window = (int32_t)(win + 0.5f); /* round(window_s design_rate_hz) (ties: the reference rounds to even) */
    for (i = 0; i < 3; ++i) {
        det->w_gyro[i] = 1.0f / (params->gyro_sigma_rad_s[i] * params->gyro_sigma_rad_s[i]);
    }
    det->w_acc = 1.0f / (params->accel_sigma_m_s2[2] * params->accel_sigma_m_s2[2]);
    det->wn[0] = two_pi * params->anchor_hz;
    det->wn[1] = two_pi * params->anchor_hz;
    det->wn[2] = two_pi * params->anchor_slow_hz;
    det->wn_slow = two_pi * params->anchor_slow_hz;
    det->tau_cmd_s = params->command_tau_s > vehicle->tau_motor_s ? params->command_tau_s : vehicle->tau_motor_s;
    fs_esc_current_params_default(&det->current);
    fs_glr_set_failed(det, known_failed);
    return FS_OK;
}

int32_t fs_glr_detector_set_current(fs_glr_detector_t *det, const fs_esc_current_params_t *c)
{
    /* NaN fails every comparison; an infinite min_load_A, min_speed_rad_s or memory_samples is safe (no test, no
     * forgetting), an infinite idle current is not (every rotor low). Not checked, as safe at any value: a
     * min_speed_rad_s < 0 (a stopped rotor's expected load is 0, below min_load_A) and learn_samples < 1 (the
     * test waits for B_i > 0). */
    if (!(c->idle_current_A >= 0.0f && c->idle_current_A < FS_INFF && c->ratio_threshold > 0.0f
          && c->ratio_threshold < 1.0f && c->min_load_A > 0.0f && c->memory_samples >= 1.0f
          && c->confirm_min_gain > 0.0f && c->confirm_min_gain < 1.0f && c->persistence >= 1)) {
        return FS_ERR_ARG;
    }
    fs_glr_copy(&det->current, c, (uint32_t)sizeof *c);
    return FS_OK;
}

void fs_glr_detector_note_esc_current(fs_glr_detector_t *det, const float speed_rad_s[], const float current_A[],
                                      int32_t airborne)
{
    const fs_esc_current_params_t *p = &det->current;
    const int32_t n = det->vehicle.n_rotors;
    uint32_t hits = 0u;
    int32_t ok = 0;
    int32_t i;
    if (!p->use_current || !det->esc.use_esc || !current_A) {
        return;
    }
    for (i = 0; i < n && airborne; ++i) { /* a sample without currents: NaN or inf anywhere, or all <= 0 A */
        const float c = current_A[i];
        if (!(c - c == 0.0f)) {
            ok = -n;
        }
        ok += c > 0.0f;
    }
    for (i = 0; i < n; ++i) { /* without a test (ok <= 0) the counts restart */
        const float w = fs_glr_abs(speed_rad_s[i]);
        const float w2 = w * w;
        const float c = current_A[i];
        int32_t low = 0;
        if (ok > 0 && !(det->failed >> i & 1u) && w >= p->min_speed_rad_s && w - w == 0.0f) {
            if (det->cur_samples[i] >= p->learn_samples && det->cur_b[i] > 0.0f) {
                const float load = det->cur_a[i] / det->cur_b[i] * w2;
                low = load >= p->min_load_A && c < p->idle_current_A + p->ratio_threshold * load;
            }
            if (!low) { /* learn (a loss is not learned) */
                const float lam = 1.0f - 1.0f / p->memory_samples;
                det->cur_a[i] = lam * det->cur_a[i] + (c - p->idle_current_A) * w2;
                det->cur_b[i] = lam * det->cur_b[i] + w2 * w2;
                det->cur_samples[i] += det->cur_samples[i] < 2147483647;
            }
        }
        if (low) {
            det->cur_count[i] += 1;
            if (det->cur_count[i] >= p->persistence) {
                hits |= 1u << i;
            }
        } else {
            det->cur_count[i] = 0;
        }
    }
    if (ok > 0) {
        det->cur_hits = hits;
    }
}

void fs_glr_detector_reset_motor_model(fs_glr_detector_t *det, const float motor_speed_rad_s[])
{
    int32_t i;
    for (i = 0; i < det->vehicle.n_rotors; ++i) {
        det->omega_pred[i] = motor_speed_rad_s[i];
        det->omega_lag[i] = motor_speed_rad_s[i];
    }
}

/* _predict: f̂ (3.4) on the air-relative speeds and the angular acceleration (3.3) at the body rate w. */
static void fs_glr_predict(fs_glr_detector_t *d, float w0, float w1, float w2)
{
    const fs_glr_vehicle_t *v = &d->vehicle;
    float fsum = 0.0f;
    float ssum = 0.0f;
    float ss = 0.0f;
    float mx = 0.0f;
    float my = 0.0f;
    float mz = 0.0f;
    float wn;
    float h[3];
    float x[3];
    int32_t i;
    int32_t k;
    for (i = 0; i < FS_GLR_ROTORS_MAX; ++i) {
        d->f_hat[i] = 0.0f;
    }
    for (k = 0; k < d->n_act; ++k) {
        const int32_t j = d->act[k];
        const float s = d->omega_pred[j] + w2; /* air-relative ([P3] §2.1) */
        const float sa = s * fs_glr_abs(s);
        const float f = v->kappa_f[j] * sa;
        if (f > 0.0f) { /* else clipped to 0 N */
            d->f_hat[j] = f;
            fsum += f;
            ssum += s;
            ss += sa;
            mx += v->rotor_positions_m[j][1] * f; /* (r_j × z_B) f */
            my += -v->rotor_positions_m[j][0] * f;
        }
    }
    mz -= v->kappa_tau_N_m_s2 * ss; /* (3.5) */
    wn = FS_SQRTF(w0 * w0 + w1 * w1 + w2 * w2);
    mx -= wn * (v->rot_drag_N_m_s2[0][0] * w0 + v->rot_drag_N_m_s2[0][1] * w1 + v->rot_drag_N_m_s2[0][2] * w2);
    my -= wn * (v->rot_drag_N_m_s2[1][0] * w0 + v->rot_drag_N_m_s2[1][1] * w1 + v->rot_drag_N_m_s2[1][2] * w2);
    mz -= wn * (v->rot_drag_N_m_s2[2][0] * w0 + v->rot_drag_N_m_s2[2][1] * w1 + v->rot_drag_N_m_s2[2][2] * w2);
    for (k = 0; k < 3; ++k) {
        h[k] = v->inertia_kg_m2[k][0] * w0 + v->inertia_kg_m2[k][1] * w1 + v->inertia_kg_m2[k][2] * w2;
    }
    h[2] += v->rotor_inertia_zz_kg_m2 * ssum;
    x[0] = mx - (w1 * h[2] - w2 * h[1]); /* − ω × (I_B ω + z_B I_Pzz Σ s_i) */
    x[1] = my - (w2 * h[0] - w0 * h[2]);
    x[2] = mz - (w0 * h[1] - w1 * h[0]);
    for (k = 0; k < 3; ++k) {
        d->wdot_pred[k] = v->inertia_inv[k][0] * x[0] + v->inertia_inv[k][1] * x[1] + v->inertia_inv[k][2] * x[2];
    }
    d->force_pred = fsum;
}

/* One hypothesis over the ring segment col0 .. col0 + len − 1 holding the onsets of ages a0, a0 − 1, ... (oldest
 * first): add age·p to R and q to Q, then S = Δt R + Q, E = a2 Σ_{k≤age} k² + c2 age; keep the largest
 * S²/E with S > 0 (compared by cross-multiplication). msum enters as Σ_{k≤a0} k² and is returned for the next
 * segment. */
typedef struct {
    int32_t h;
    float s;
    float e;
    float key; /* S² */
} fs_glr_best_t;

static float fs_glr_segment(float *sr, float *sq, int32_t len, float age, float msum, float p, float q, float a2,
                            float c2, float dt, int32_t h, fs_glr_best_t *best)
{
    int32_t i;
    if (!(a2 > 0.0f || c2 > 0.0f)) { /* E = 0 (no predicted force): no statistic, the sums only */
        for (i = 0; i < len; ++i) {
            sr[i] += age * p;
            sq[i] += q;
            msum -= age * age;
            age -= 1.0f;
        }
        return msum;
    }
    for (i = 0; i < len; ++i) {
        const float r = sr[i] + age * p;
        const float qq = sq[i] + q;
        const float s = dt * r + qq;
        sr[i] = r;
        sq[i] = qq;
        if (s > 0.0f) {
            const float e = a2 * msum + c2 * age; /* > 0 */
            const float key = s * s;
            if (key * best->e > best->key * e) { /* best starts at S² = 0, E = 1: any S > 0 wins */
                best->h = h;
                best->s = s;
                best->e = e;
                best->key = key;
            }
        }
        msum -= age * age;
        age -= 1.0f;
    }
    return msum;
}

/* _window_stats + _test: push one residual, return the best hypothesis' index, its Λ and the fitted gain. */
static int32_t fs_glr_test(fs_glr_detector_t *d, float e0, float e1, float e2, float ea, float dt, float *lam,
                           float *gain)
{
    const int32_t w = d->window;
    const int32_t n = d->valid < w ? d->valid + 1 : w;
    const float m = d->vehicle.mass_kg;
    const float wq = d->w_acc * ea;
    const float fn = (float)n;
    const float msum_n = fn * (fn + 1.0f) * (2.0f * fn + 1.0f) * (1.0f / 6.0f); /* Σ_{k≤n} k², exact */
    fs_glr_best_t best = {-1, 0.0f, 1.0f, 0.0f};
    int32_t oldest;
    int32_t first_len;
    int32_t h;
    float s0 = 0.0f;
    float en0 = 0.0f;
    d->head = d->head + 1 < w ? d->head + 1 : 0;
    oldest = d->head - n + 1; /* the ring column of the oldest onset (age n) */
    oldest = oldest < 0 ? oldest + w : oldest;
    first_len = oldest + n <= w ? n : w - oldest; /* the ring wraps after first_len onsets */
    for (h = 0; h < d->n_hyps; ++h) {
        const int32_t j = d->hyp[h];
        const float x = d->f_hat[j];
        const float c = -x / m;
        const float p = x * (d->uw[j][0] * e0 + d->uw[j][1] * e1 + d->uw[j][2] * e2); /* s_kᵀ W_g e per unit ramp */
        const float q = c * wq;
        const float a2 = dt * dt * (x * x * d->gjj[j]);
        const float c2 = c * c * d->w_acc;
        float *sr = d->sum_r[h];
        float *sq = d->sum_q[h];
        float msum;
        sr[d->head] = 0.0f; /* the newest onset starts empty */
        sq[d->head] = 0.0f;
        msum = fs_glr_segment(sr + oldest, sq + oldest, first_len, fn, msum_n, p, q, a2, c2, dt, h, &best);
        (void)fs_glr_segment(sr, sq, n - first_len, fn - (float)first_len, msum, p, q, a2, c2, dt, h, &best);
        if (h == 0) { /* the oldest onset of the first hypothesis (the reference's report when no S > 0) */
            s0 = dt * sr[oldest] + sq[oldest];
            en0 = a2 * msum_n + c2 * fn;
        }
    }
    d->valid = n;
    if (best.h < 0) { /* no onset with S > 0: Λ = 0 */
        *lam = 0.0f;
        *gain = en0 > 0.0f ? s0 / en0 : 0.0f;
        return 0;
    }
    *lam = 0.5f * best.key / best.e;
    *gain = best.s / best.e;
    return best.h;
}

void fs_glr_detector_advance(fs_glr_detector_t *det, float gx, float gy, float gz, float az, const float cmd[],
                             float dt_s, const float esc[], int32_t airborne, const float a_xy[2],
                             fs_glr_output_t *out)
{
    const int32_t n = det->vehicle.n_rotors;
    const fs_glr_detector_params_t *p = &det->params;
    uint32_t detected = 0u;
    float chk = gx + gy + gz + az + (a_xy ? a_xy[0] + a_xy[1] : 0.0f);
    float dt;
    float a_c;
    float a_m;
    int32_t i;
    out->detected_now = 0u;
    out->source = FS_GLR_SOURCE_NONE;
    out->best = 0u;
    out->statistic = 0.0f;
    out->match_ratio = FS_INFF;
    for (i = 0; i < 4; ++i) {
        out->residual[i] = 0.0f;
    }
    for (i = 0; i < n; ++i) {
        chk += cmd[i];
    }
    if (!(chk - chk == 0.0f && dt_s > 0.0f && dt_s - dt_s == 0.0f)) { /* inf or NaN anywhere */
        return;
    }
    dt = dt_s <= 0.02f ? dt_s : 0.02f;
    /* ESC residual (stopped motors), on the previous step's lag prediction */
    if (det->esc_flagged) {
        for (i = 0; i < n; ++i) {
            det->esc_bad_now[i] = 0u;
        }
        det->esc_flagged = 0u;
    }
    if (esc && airborne && det->esc.use_esc) {
        const float thr = det->esc.esc_abs_threshold_rad_s;
        const float rel = det->esc.esc_rel_threshold;
        det->esc_seen = 1u;
        for (i = 0; i < n; ++i) {
            const float pred = fs_glr_abs(det->omega_lag[i]);
            if (fs_glr_abs(fs_glr_abs(esc[i]) - pred) > thr + rel * pred) {
                det->esc_bad_now[i] = 1u;
                det->esc_flagged = 1u;
                det->esc_count[i] += 1;
                if (det->esc_count[i] >= det->esc.esc_persistence && !(det->failed >> i & 1u)) {
                    detected |= 1u << i;
                }
            } else {
                det->esc_count[i] = 0;
            }
        }
        if (detected) {
            out->source = FS_GLR_SOURCE_ESC;
        }
    }
    if (det->cur_hits) { /* the ESC current alone (persistence consecutive low samples) */
        const uint32_t fresh = det->cur_hits & ~det->failed;
        det->cur_hits = 0u;
        if (fresh && !detected && airborne) {
            detected = fresh;
            out->source = FS_GLR_SOURCE_ESC_CURRENT;
        }
    }
    /* residuals: measured minus the anchored prediction */
    if (!det->has_w_hat || !airborne || !det->has_model) {
        det->w_hat[0] = gx;
        det->w_hat[1] = gy;
        det->w_hat[2] = gz;
        det->has_w_hat = 1u;
        for (i = 0; i < 3; ++i) {
            det->b_w[i] = 0.0f;
        }
        det->valid = 0;
        det->armed_s = 0.0f;
        if (det->has_model) {
            det->b_a = !airborne ? az - det->force_pred / det->vehicle.mass_kg : 0.0f;
        }
    } else {
        const float g[3] = {gx, gy, gz};
        float e[3];
        float ea;
        for (i = 0; i < 3; ++i) {
            const float mi = det->w_hat[i] + dt * (det->wdot_pred[i] + det->b_w[i]);
            const float wn = det->wn[i];
            e[i] = g[i] - mi;
            det->w_hat[i] = mi + fs_glr_min(2.0f * wn * dt, 1.0f) * e[i];
            det->b_w[i] += wn * wn * dt * e[i];
        }
        ea = az - det->force_pred / det->vehicle.mass_kg - det->b_a;
        det->b_a += fs_glr_min(det->wn_slow * dt, 1.0f) * ea;
        out->residual[0] = e[0];
        out->residual[1] = e[1];
        out->residual[2] = e[2];
        out->residual[3] = ea;
        det->armed_s += dt;
        if (det->n_hyps > 0 && !detected) {
            float lam;
            float gain;
            const int32_t h = fs_glr_test(det, e[0], e[1], e[2], ea, dt, &lam, &gain);
            const uint32_t best = 1u << det->hyp[h];
            out->best = best;
            out->statistic = lam;
            if (!(lam >= det->threshold && det->armed_s >= p->rearm_s)) {
                /* no decision */
            } else if (p->min_gain <= gain && gain <= p->max_gain) {
                int32_t other = 0;
                int32_t mine = 0;
                for (i = 0; i < n; ++i) {
                    const int32_t flag = det->esc_bad_now[i] || det->esc_count[i] > 0 || det->cur_count[i] > 0;
                    if (best >> i & 1u) {
                        mine |= flag;
                    } else {
                        other |= flag;
                    }
                }
                if (det->esc_seen && other && !mine && det->hold_s < p->esc_hold_s) {
                    det->hold_s += dt; /* the ESC disagrees: hold the decision one more window */
                } else {
                    detected = best;
                    out->source = FS_GLR_SOURCE_IMU;
                }
            } else if (det->current.confirm_min_gain <= gain && gain < p->min_gain && det->cur_count[det->hyp[h]] > 0) {
                detected = best; /* the lower gain band, confirmed by the ESC current */
                out->source = FS_GLR_SOURCE_IMU_CURRENT;
            }
        }
    }
    /* prediction for the next sample: the commands' average, the motor lag, (3.4), (3.3) */
    a_c = fs_glr_min(dt / det->tau_cmd_s, 1.0f);
    a_m = fs_glr_min(dt / det->vehicle.tau_motor_s, 1.0f);
    for (i = 0; i < n; ++i) {
        det->omega_pred[i] += a_c * (cmd[i] - det->omega_pred[i]);
        det->omega_lag[i] += a_m * (cmd[i] - det->omega_lag[i]);
    }
    if (det->has_model) {
        fs_glr_predict(det, gx, gy, gz);
    }
    out->match_ratio = out->statistic > 0.0f ? det->threshold / out->statistic : FS_INFF;
    if (detected) {
        fs_glr_set_failed(det, det->failed | detected);
        for (i = 0; i < 3; ++i) {
            det->wdot_pred[i] = 0.0f;
        }
        det->has_w_hat = 0u; /* re-anchor on the next sample (the model changed) */
    }
    out->detected_now = detected;
}
