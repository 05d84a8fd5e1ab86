/*
 * mm_uwb.c — UWB range model with the Mahalanobis gate (P6 (6.10), §4.3; mirrors
 * companion/estimation/mm_uwb.py).
 *
 *     z_uwb,i = ‖p_i − x‖ + η_uwb                                                                  (6.10)
 *     h_i = ‖p_i − x̂‖,  H_uwb = [(x̂ − p_i)ᵀ/‖x̂ − p_i‖, 0₁ₓ₃, 0₁ₓ₃],  R = Var(η_uwb)
 *
 * A scalar update with three nonzeros in H (P Hᵀ = P[:, 0:3] u, 27 multiply-adds). The gate compares
 * ν² with gate_nis · s (no division, docs/firmware_port.md); gate_nis = gate (literal reading, ν²/s > 3) or gate²
 * (3σ). A late range (stamped delay_s before the filter time) is compared with x̂ − R_ref ρ̂ · delay.
 */
#include "ekf_internal.h"
#include "ekf_math.h"

static EKF_NOINLINE void reject(ekf_innovation_t *out, uint8_t reason, float nu, float s, float ratio)
{
    out->nu = nu;
    out->S = s;
    out->test_ratio = ratio;
    out->accepted = 0u;
    out->reason = reason;
}

void ekf_update_range(ekf_core_t *core, float range_m, const float anchor_W_m[3], const ekf_params_t *params,
                      float delay_s, float var_m2, int32_t bias_index, ekf_innovation_t *out)
{
    float (*P)[EKF_STATE_DIM] = core->P;
    float *pht = core->pht;
    float px = core->x[EKF_STATE_X];
    float py = core->x[EKF_STATE_Y];
    float pz = core->x[EKF_STATE_Z];
    const float r = var_m2;
    const float gate = params->uwb_gate_mode == EKF_GATE_SQUARED ? params->uwb_gate
                                                                 : params->uwb_gate * params->uwb_gate;
    float dx;
    float dy;
    float dz;
    float h;
    float u0;
    float u1;
    float u2;
    float nu;
    float s;
    uint32_t i;
    if (!EKF_ISFINITE(range_m)) {
        reject(out, EKF_REASON_NON_FINITE, EKF_NANF, EKF_NANF, EKF_NANF);
        return;
    }
    if (range_m < 0.0f || range_m > params->max_range_m) {
        reject(out, EKF_REASON_OUT_OF_RANGE, EKF_NANF, EKF_NANF, EKF_NANF);
        return;
    }
    if (delay_s != 0.0f) {
        /* first-order delay compensation: x̂(t − delay) = x̂ − R_ref ρ̂ delay (range_prediction) */
        float R[9];
        const float vx = core->x[EKF_STATE_PX];
        const float vy = core->x[EKF_STATE_PY];
        const float vz = core->x[EKF_STATE_PZ];
        ekf_quat_to_rotation(core->q_ref, R);
        px -= delay_s * (R[0] * vx + R[1] * vy + R[2] * vz);
        py -= delay_s * (R[3] * vx + R[4] * vy + R[5] * vz);
        pz -= delay_s * (R[6] * vx + R[7] * vy + R[8] * vz);
    }
    dx = px - anchor_W_m[0];
    dy = py - anchor_W_m[1];
    dz = pz - anchor_W_m[2];
    h = EKF_SQRTF(dx * dx + dy * dy + dz * dz);
    if (!EKF_ISFINITE(h)) {
        reject(out, EKF_REASON_NON_FINITE, EKF_NANF, EKF_NANF, EKF_NANF);
        return;
    }
    if (h < params->range_min_distance_m) {
        /* ‖p_i − x̂‖ < ε: the anchor sits on the vehicle, H_uwb undefined (docs/firmware_port.md) */
        reject(out, EKF_REASON_DEGENERATE, EKF_NANF, EKF_NANF, EKF_NANF);
        return;
    }
    u0 = dx / h;
    u1 = dy / h;
    u2 = dz / h;
    nu = range_m - h;
    /* P Hᵀ = P[:, 0:3] u, from the upper triangle */
#if EKF_SIZE_BUILD
    (void)P;
    (void)i;
    {
        static const uint8_t idx[3] = {0u, 1u, 2u};
        const float u[3] = {u0, u1, u2};
        (void)ekf_sparse_pht(core, idx, u, 3u, 0.0f); /* the same sums, one shared copy */
    }
#else
    pht[0] = P[0][0] * u0 + P[0][1] * u1 + P[0][2] * u2;
    pht[1] = P[0][1] * u0 + P[1][1] * u1 + P[1][2] * u2;
    pht[2] = P[0][2] * u0 + P[1][2] * u1 + P[2][2] * u2;
    EKF_UNROLL
    for (i = 3u; i < EKF_STATE_DIM; ++i) {
        pht[i] = P[0][i] * u0 + P[1][i] * u1 + P[2][i] * u2;
    }
#endif
    if (bias_index >= (int32_t)EKF_STATE_B0 && bias_index - (int32_t)EKF_STATE_B0 < core->n_bias) {
        /* H = [uᵀ, 0, 0, e_iᵀ]: h += b_i, P Hᵀ gains the bias column (anchor_bias.py) */
        const int32_t ai = bias_index - (int32_t)EKF_STATE_B0;
        int32_t a;
        nu -= core->b[ai];
        for (i = 0u; i < EKF_STATE_DIM; ++i) {
            pht[i] += core->Pxb[i][ai];
        }
        for (a = 0; a < core->n_bias; ++a) {
            core->phtb[a] = core->Pxb[0][a] * u0 + core->Pxb[1][a] * u1 + core->Pxb[2][a] * u2 + core->Pbb[ai][a];
        }
        s = u0 * pht[0] + u1 * pht[1] + u2 * pht[2] + core->phtb[ai] + r;
    } else {
        if (core->n_bias > 0) { /* the b rows of P Hᵀ for H = [uᵀ, 0, 0] */
            int32_t a;
            for (a = 0; a < core->n_bias; ++a) {
                core->phtb[a] = core->Pxb[0][a] * u0 + core->Pxb[1][a] * u1 + core->Pxb[2][a] * u2;
            }
        }
        s = u0 * pht[0] + u1 * pht[1] + u2 * pht[2] + r; /* H P Hᵀ + R */
    }
    if (!(s > 0.0f) || !EKF_ISFINITE(s) || !ekf_all_finite(pht, EKF_STATE_DIM)) {
        reject(out, EKF_REASON_NUMERIC, nu, s, EKF_NANF);
        return;
    }
    {
        const float ratio = nu * nu / (s * gate);
        if (nu * nu > gate * s) { /* Mahalanobis test, no division */
            reject(out, EKF_REASON_GATE, nu, s, ratio);
            return;
        }
        out->nu = nu;
        out->S = s;
        out->test_ratio = ratio;
    }
    /* x ← x + K ν, P ← P − v vᵀ (v = P Hᵀ/√s): ekf_scalar_update with H = [uᵀ, 0, 0] written out */
    ekf_apply_update_upper(core, nu, s);
    ekf_reset_attitude_upper(core, params);
    if (ekf_finalize(core, params, 0) != EKF_OK) {
        out->accepted = 0u;
        out->reason = EKF_REASON_NUMERIC;
        return;
    }
    out->accepted = 1u;
    out->reason = EKF_REASON_NONE;
}
