/*
 * mm_accel.c — accelerometer measurement model (P6 (6.18)) and the ground-phase models
 * (mirrors companion/estimation/mm_accel.py).
 *
 * In flight the accelerometer sees thrust plus drag only (6.9); subtracting the static thrust from the ESC
 * rotor speeds leaves a measurement linear in ρ:
 *     z̃_acc = z_acc − (1/m) e3 κ Σ θ̇ᵢ² = (1/m) K_aero θ̇Σ ρ + η_acc                               (6.18)
 * H_acc = [0₃, (θ̇Σ/m) K_aero, 0₃] (diagonal: one nonzero per row), R_acc = Var(η_acc)·Δt₀/Δt; three
 * sequential scalar updates, then one measurement reset.
 * On the ground the accelerometer measures the reaction R⁻¹(0, 0, ‖g‖): h(δ) = ‖g‖ (I − [δ×]) R_refᵀ e3,
 * H_δ = ‖g‖ [a×], a = R_refᵀ e3; plus the ρ = 0 pseudo-measurement [I].
 */
#include "ekf_internal.h"
#include "ekf_math.h"

static void set3(ekf_innovation_t out[3], uint8_t reason)
{
    uint32_t k;
    EKF_UNROLL
    for (k = 0u; k < 3u; ++k) {
        out[k].nu = EKF_NANF;
        out[k].S = EKF_NANF;
        out[k].test_ratio = EKF_NANF;
        out[k].accepted = 0u;
        out[k].reason = reason;
    }
}

/* The same three scalar updates one by one, each gated at accel_gate_nis (_update_accel_gated). */
static int update_accel_gated(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                              const float r[3], const ekf_params_t *params, ekf_innovation_t out[3])
{
    float x0[3];
    uint32_t k;
    uint32_t j;
    int applied = 0;
    EKF_UNROLL
    for (j = 0u; j < 3u; ++j) {
        x0[j] = core->x[c0 + j];
    }
    EKF_UNROLL
    for (k = 0u; k < 3u; ++k) {
        uint8_t idx[3];
        float h[3];
        uint32_t n = 0u;
        uint32_t a;
        uint32_t b;
        float nu_k = nu[k];
        float s_pred = r[k];
        float ratio;
        float s;
        EKF_UNROLL
        for (j = 0u; j < 3u; ++j) {
            const float hj = H[3u * k + j];
            nu_k -= hj * (core->x[c0 + j] - x0[j]); /* ν at the partly updated estimate */
            if (hj != 0.0f) {
                idx[n] = (uint8_t)(c0 + j);
                h[n] = hj;
                ++n;
            }
        }
        EKF_UNROLL
        for (a = 0u; a < n; ++a) {
            EKF_UNROLL
            for (b = 0u; b < n; ++b) {
                s_pred += h[a] * h[b] * EKF_PU(core->P, idx[a], idx[b]);
            }
        }
        ratio = nu_k * nu_k / (s_pred * params->accel_gate_nis);
        out[k].nu = nu_k;
        out[k].S = s_pred;
        out[k].test_ratio = ratio;
        if (ratio > 1.0f) {
            out[k].accepted = 0u;
            out[k].reason = EKF_REASON_GATE;
            continue;
        }
        if (ekf_scalar_update(core, idx, h, n, nu_k, r[k], &s) != EKF_OK) {
            out[k].accepted = 0u;
            out[k].reason = EKF_REASON_NUMERIC;
            continue;
        }
        out[k].S = s;
        out[k].accepted = 1u;
        out[k].reason = EKF_REASON_NONE;
        applied = 1;
    }
    if (!applied) {
        return EKF_OK;
    }
    ekf_reset_attitude(core, params);
    return ekf_finalize(core, params, 0);
}

int ekf_update_accel(ekf_core_t *core, const float accel_m_s2[3], const ekf_rotor_input_t *rotors, float dt_s,
                     const ekf_params_t *params, int on_ground, ekf_innovation_t out[3])
{
    const ekf_vehicle_params_t *veh = &params->vehicle;
    const float *var;
    float r[3];
    float H[9];
    float nu[3];
    float s[3];
    float nu_seq[3];
    float rate;
    float gate;
    uint32_t c0;
    uint32_t k;
    if (!ekf_all_finite(accel_m_s2, 3u)) {
        set3(out, EKF_REASON_NON_FINITE);
        return EKF_REASON_NON_FINITE;
    }
    if (!(dt_s > 0.0f) || !EKF_ISFINITE(dt_s)) {
        set3(out, EKF_REASON_NUMERIC); /* Δt₀/Δt undefined: nothing applied */
        return EKF_REASON_NUMERIC;
    }
    rate = params->nominal_dt_s / dt_s; /* R_acc = Var(η_acc) Δt₀/Δt ([P6] §4 rate scaling) */
    var = on_ground ? params->ground_accel_var_m2_s4 : params->accel_var_m2_s4;
    EKF_UNROLL
    for (k = 0u; k < 3u; ++k) {
        r[k] = var[k] * rate;
        H[3u * k] = 0.0f;
        H[3u * k + 1u] = 0.0f;
        H[3u * k + 2u] = 0.0f;
    }
    if (on_ground) {
        /* gravity model: h = ‖g‖ a, a = R_refᵀ e3 (third row of R_ref), H_δ = ‖g‖ [a×] */
        float R[9];
        const float g = veh->gravity_m_s2;
        ekf_quat_to_rotation(core->q_ref, R);
        c0 = EKF_STATE_D0;
        H[1] = -g * R[8];
        H[2] = g * R[7];
        H[3] = g * R[8];
        H[5] = -g * R[6];
        H[6] = -g * R[7];
        H[7] = g * R[6];
        nu[0] = accel_m_s2[0] - g * R[6];
        nu[1] = accel_m_s2[1] - g * R[7];
        nu[2] = accel_m_s2[2] - g * R[8];
    } else {
        const float s_m = rotors->speed_sum_rad_s / veh->mass_kg;
        const float k0 = s_m * veh->kappa_perp;
        const float k2 = s_m * veh->kappa_par;
        c0 = EKF_STATE_PX;
        H[0] = k0;
        H[4] = k0;
        H[8] = k2;
        nu[0] = accel_m_s2[0] - k0 * core->x[EKF_STATE_PX];                                  /* (6.18) */
        nu[1] = accel_m_s2[1] - k0 * core->x[EKF_STATE_PY];
        nu[2] = accel_m_s2[2] - rotors->thrust_N / veh->mass_kg - k2 * core->x[EKF_STATE_PZ];
    }
    if (params->accel_gating) {
        if (update_accel_gated(core, c0, H, nu, r, params, out) != EKF_OK) {
            set3(out, EKF_REASON_NUMERIC);
            return EKF_REASON_NUMERIC;
        }
        return EKF_OK;
    }
    if (ekf_sequential_update3_upper(core, c0, H, nu, r, s, nu_seq) != EKF_OK) {
        set3(out, EKF_REASON_NUMERIC);
        return EKF_REASON_NUMERIC;
    }
    ekf_reset_attitude_upper(core, params);
    if (ekf_finalize(core, params, 0) != EKF_OK) {
        set3(out, EKF_REASON_NUMERIC);
        return EKF_REASON_NUMERIC;
    }
    gate = params->accel_gate_nis;
    EKF_UNROLL
    for (k = 0u; k < 3u; ++k) {
        out[k].nu = nu_seq[k];
        out[k].S = s[k];
        out[k].test_ratio = nu_seq[k] * nu_seq[k] / (s[k] * gate);
        out[k].accepted = 1u;
        out[k].reason = EKF_REASON_NONE;
    }
    return EKF_OK;
}

void ekf_touchdown(ekf_core_t *core, const ekf_params_t *params)
{
    uint32_t i;
    uint32_t j;
    for (j = (uint32_t)EKF_STATE_PX; j <= (uint32_t)EKF_STATE_PZ; ++j) {
        core->x[j] = 0.0f;
        for (i = 0u; i < (uint32_t)EKF_STATE_DIM; ++i) {
            core->P[i][j] = 0.0f;
            core->P[j][i] = 0.0f;
        }
        core->P[j][j] = params->ground_velocity_var_m2_s2;
        for (i = 0u; i < (uint32_t)core->n_bias; ++i) {
            core->Pxb[j][i] = 0.0f; /* Cov(ρ, b) = 0 too */
        }
    }
}

int ekf_update_zero_velocity(ekf_core_t *core, const ekf_params_t *params, ekf_innovation_t out[3])
{
    static const float I3[9] = {1.0f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 0.0f, 1.0f};
    const float rv = params->ground_velocity_var_m2_s2;
    const float r[3] = {rv, rv, rv};
    float nu[3];
    float s[3];
    float nu_seq[3];
    uint32_t k;
    int status;
    nu[0] = -core->x[EKF_STATE_PX];
    nu[1] = -core->x[EKF_STATE_PY];
    nu[2] = -core->x[EKF_STATE_PZ];
    status = ekf_sequential_update3_upper(core, EKF_STATE_PX, I3, nu, r, s, nu_seq);
    if (status != EKF_OK) {
        set3(out, EKF_REASON_NUMERIC);
        return status;
    }
    ekf_reset_attitude_upper(core, params);
    status = ekf_finalize(core, params, 0);
    EKF_UNROLL
    for (k = 0u; k < 3u; ++k) {
        out[k].nu = nu_seq[k];
        out[k].S = s[k];
        out[k].test_ratio = 0.0f;
        out[k].accepted = status == EKF_OK ? 1u : 0u;
        out[k].reason = status == EKF_OK ? EKF_REASON_NONE : EKF_REASON_NUMERIC;
    }
    return status;
}
