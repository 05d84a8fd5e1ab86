/*
 * ekf_core.c — prediction, scalar update, attitude reset and covariance hygiene of the P6 EKF
 * (mirrors companion/estimation/ekf.py one to one).
 *
 * State ξ = (x, ρ, δ) (6.12): position in W, body-frame velocity ρ = R⁻¹ẋ, attitude error δ (rotation
 * vector, body frame, R = R_ref (I + [δ×]) (6.13)); R_ref as a unit quaternion without covariance.
 *
 * Numerics (docs/firmware_port.md): sequential scalar updates only (no matrix inverse), P ← P − v vᵀ with
 * v = P Hᵀ/√s; P stored as its upper triangle (exactly symmetric by construction, half the work); the
 * prediction's F P Fᵀ from the 3×3 blocks of F (x row [I, R_refΔt, −R_ref[ρ×]Δt], ρ row [0, C, D],
 * δ row [0, 0, E]), never as dense 9×9 products; the reset as a rotation of the δ rows and columns only.
 */
#include "ekf_internal.h"
#include "ekf_math.h"

#define N EKF_STATE_DIM

/* sin and cos of x (rad) in float32: reduction by π/2 (Cody–Waite, three-part constant), then Taylor
 * polynomials on |r| ≤ π/4 (sin to r⁹, cos to r⁸: error < 3e-8, i.e. below 1 ulp of the result).
 * |x| > 1e6 or non-finite x gives NaN (hostile input; the caller's finiteness check then fires). */
void ekf_sincosf(float x, float *s, float *c)
{
    const float two_over_pi = 0.636619772367581343f;
    const float pio2_1 = 1.5703125f;
    const float pio2_2 = 4.837512969970703125e-4f;
    const float pio2_3 = 7.54978995489188216e-8f;
    float kf;
    float r;
    float r2;
    float sr;
    float cr;
    int32_t k;
    if (!(x <= 1.0e6f && x >= -1.0e6f)) {
        *s = EKF_NANF;
        *c = EKF_NANF;
        return;
    }
    k = (int32_t)(x * two_over_pi + (x >= 0.0f ? 0.5f : -0.5f));
    kf = (float)k;
    r = ((x - kf * pio2_1) - kf * pio2_2) - kf * pio2_3;
    r2 = r * r;
    sr = r + r * r2 * (-1.6666666666666666e-1f +
                       r2 * (8.3333333333333333e-3f +
                             r2 * (-1.9841269841269841e-4f + r2 * 2.7557319223985891e-6f)));
    cr = 1.0f + r2 * (-0.5f +
                      r2 * (4.1666666666666666e-2f +
                            r2 * (-1.3888888888888889e-3f + r2 * 2.4801587301587302e-5f)));
    switch ((uint32_t)k & 3u) {
    case 0u:
        *s = sr;
        *c = cr;
        break;
    case 1u:
        *s = cr;
        *c = -sr;
        break;
    case 2u:
        *s = -sr;
        *c = -cr;
        break;
    default:
        *s = -cr;
        *c = sr;
        break;
    }
}

/* ------------------------------------------------------------------------------------------------------ */
/* 3×3 block helpers (row major, leading dimension ld), straight-line: 27 multiply-adds each              */
/* ------------------------------------------------------------------------------------------------------ */
/* C = A B, or C += A B with acc */
EKF_KERNEL void mm3(const float *A, uint32_t lda, const float *B, uint32_t ldb, float *C, uint32_t ldc, int acc)
{
    uint32_t i;
    const float b00 = B[0], b01 = B[1], b02 = B[2];
    const float b10 = B[ldb], b11 = B[ldb + 1u], b12 = B[ldb + 2u];
    const float b20 = B[2u * ldb], b21 = B[2u * ldb + 1u], b22 = B[2u * ldb + 2u];
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        const float a0 = A[i * lda], a1 = A[i * lda + 1u], a2 = A[i * lda + 2u];
        const float c0 = a0 * b00 + a1 * b10 + a2 * b20;
        const float c1 = a0 * b01 + a1 * b11 + a2 * b21;
        const float c2 = a0 * b02 + a1 * b12 + a2 * b22;
        float *c = &C[i * ldc];
        if (acc) {
            c[0] += c0;
            c[1] += c1;
            c[2] += c2;
        } else {
            c[0] = c0;
            c[1] = c1;
            c[2] = c2;
        }
    }
}

/* C = A Bᵀ, or C += A Bᵀ with acc; upper: only the entries j ≥ i (a symmetric result) */
EKF_KERNEL void mmt3(const float *A, uint32_t lda, const float *B, uint32_t ldb, float *C, uint32_t ldc, int acc,
                     int upper)
{
    uint32_t i;
    const float b00 = B[0], b01 = B[1], b02 = B[2];
    const float b10 = B[ldb], b11 = B[ldb + 1u], b12 = B[ldb + 2u];
    const float b20 = B[2u * ldb], b21 = B[2u * ldb + 1u], b22 = B[2u * ldb + 2u];
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        const float a0 = A[i * lda], a1 = A[i * lda + 1u], a2 = A[i * lda + 2u];
        float *c = &C[i * ldc];
        const float c2 = a0 * b20 + a1 * b21 + a2 * b22;
        if (!upper || i == 0u) {
            const float c0 = a0 * b00 + a1 * b01 + a2 * b02;
            c[0] = acc ? c[0] + c0 : c0;
        }
        if (!upper || i <= 1u) {
            const float c1 = a0 * b10 + a1 * b11 + a2 * b12;
            c[1] = acc ? c[1] + c1 : c1;
        }
        c[2] = acc ? c[2] + c2 : c2;
    }
}

/* c0 I + c1 S + c2 S², S = [t×], S² = t tᵀ − |t|² I (_poly_s) */
static void poly_s(float c0, float c1, float c2, float t0, float t1, float t2, float M[9])
{
    const float n2 = t0 * t0 + t1 * t1 + t2 * t2;
    const float d = c0 - c2 * n2;
    const float a01 = c2 * t0 * t1;
    const float a02 = c2 * t0 * t2;
    const float a12 = c2 * t1 * t2;
    M[0] = d + c2 * t0 * t0;
    M[1] = -c1 * t2 + a01;
    M[2] = c1 * t1 + a02;
    M[3] = c1 * t2 + a01;
    M[4] = d + c2 * t1 * t1;
    M[5] = -c1 * t0 + a12;
    M[6] = -c1 * t1 + a02;
    M[7] = c1 * t0 + a12;
    M[8] = d + c2 * t2 * t2;
}

void ekf_quat_to_rotation(const float q[4], float R[9])
{
    const float w = q[0];
    const float x = q[1];
    const float y = q[2];
    const float z = q[3];
    const float xx = x * x;
    const float yy = y * y;
    const float zz = z * z;
    const float xy = x * y;
    const float xz = x * z;
    const float yz = y * z;
    const float wx = w * x;
    const float wy = w * y;
    const float wz = w * z;
    R[0] = 1.0f - 2.0f * (yy + zz);
    R[1] = 2.0f * (xy - wz);
    R[2] = 2.0f * (xz + wy);
    R[3] = 2.0f * (xy + wz);
    R[4] = 1.0f - 2.0f * (xx + zz);
    R[5] = 2.0f * (yz - wx);
    R[6] = 2.0f * (xz - wy);
    R[7] = 2.0f * (yz + wx);
    R[8] = 1.0f - 2.0f * (xx + yy);
}

/* a = sin φ/φ, b = (1 − cos φ)/φ² (exps_coefficients). b is evaluated as 2 sin²(φ/2)/φ²: the printed
 * (1 − cos φ)/φ² cancels catastrophically in float32 (12 % error at φ = 1e-3). */
void ekf_exps_coefficients(float phi, float *a, float *b)
{
    if (phi < EKF_SERIES_ANGLE) {
        const float p2 = phi * phi;
        *a = 1.0f - p2 * (1.0f / 6.0f) * (1.0f - p2 * (1.0f / 20.0f));
        *b = 0.5f - p2 * (1.0f / 24.0f) * (1.0f - p2 * (1.0f / 30.0f));
    } else {
        float sh;
        float ch;
        const float inv = 1.0f / phi;
        ekf_sincosf(0.5f * phi, &sh, &ch);
        *a = 2.0f * sh * ch * inv;
        *b = 2.0f * (sh * inv) * (sh * inv);
    }
}

/* q ← q ⊗ quat(exps(t)), renormalised, w ≥ 0: R_ref ← R_ref exps(δ̂) (_quat_times_rotvec_f). */
static void quat_times_rotvec(float q[4], float t0, float t1, float t2)
{
    const float phi = EKF_SQRTF(t0 * t0 + t1 * t1 + t2 * t2);
    float c;
    float s;
    float bx;
    float by;
    float bz;
    float nw;
    float nx;
    float ny;
    float nz;
    float inv;
    if (phi < EKF_SERIES_ANGLE) {
        const float p2 = phi * phi;
        c = 1.0f - p2 * (1.0f / 8.0f) * (1.0f - p2 * (1.0f / 48.0f));         /* cos(φ/2) */
        s = 0.5f * (1.0f - p2 * (1.0f / 24.0f) * (1.0f - p2 * (1.0f / 80.0f))); /* sin(φ/2)/φ */
    } else {
        float sh;
        ekf_sincosf(0.5f * phi, &sh, &c);
        s = sh / phi;
    }
    bx = s * t0;
    by = s * t1;
    bz = s * t2;
    nw = q[0] * c - q[1] * bx - q[2] * by - q[3] * bz;
    nx = q[0] * bx + q[1] * c + q[2] * bz - q[3] * by;
    ny = q[0] * by - q[1] * bz + q[2] * c + q[3] * bx;
    nz = q[0] * bz + q[1] * by - q[2] * bx + q[3] * c;
    inv = 1.0f / EKF_SQRTF(nw * nw + nx * nx + ny * ny + nz * nz);
    if (nw < 0.0f) {
        inv = -inv;
    }
    q[0] = nw * inv;
    q[1] = nx * inv;
    q[2] = ny * inv;
    q[3] = nz * inv;
}

#if EKF_SIZE_BUILD
/* Copy the upper triangle of P into the lower one (size builds, see EKF_PR). */
static void mirror_upper(float P[N][N])
{
    uint32_t i;
    uint32_t j;
    for (i = 1u; i < N; ++i) {
        for (j = 0u; j < i; ++j) {
            P[i][j] = P[j][i];
        }
    }
}
#endif

/* ------------------------------------------------------------------------------------------------------ */
/* Anchor-bias block (anchor_bias.py): b, Cov(ξ, b), Cov(b); untouched (and never read) while n_bias = 0     */
/* ------------------------------------------------------------------------------------------------------ */
/* Prediction: b constant with a random walk, F = diag(F₉, I): Cov(ξ, b) ← F Cov(ξ, b) from the blocks of F in
 * the scratch (x row [I, A, B], ρ row [0, C, D], δ row [0, 0, E]), Cov(b) += q_b Δt I (_predict_augmented). */
static EKF_NOINLINE void bias_predict(ekf_core_t *core, float dt, const ekf_params_t *params)
{
    const ekf_predict_scratch_t *w = &core->scratch;
    const float q = params->anchor_bias_rw_m2_s * dt;
    int32_t a;
    uint32_t i;
    for (a = 0; a < core->n_bias; ++a) {
        float c[N];
        for (i = 0u; i < N; ++i) {
            c[i] = core->Pxb[i][a];
        }
        for (i = 0u; i < 3u; ++i) {
            const uint32_t r = 3u * i;
            core->Pxb[i][a] = c[i] + w->A[r] * c[3] + w->A[r + 1u] * c[4] + w->A[r + 2u] * c[5] + w->B[r] * c[6] +
                              w->B[r + 1u] * c[7] + w->B[r + 2u] * c[8];
            core->Pxb[3u + i][a] = w->C[r] * c[3] + w->C[r + 1u] * c[4] + w->C[r + 2u] * c[5] + w->D[r] * c[6] +
                                   w->D[r + 1u] * c[7] + w->D[r + 2u] * c[8];
            core->Pxb[6u + i][a] = w->E[r] * c[6] + w->E[r + 1u] * c[7] + w->E[r + 2u] * c[8];
        }
        core->Pbb[a][a] += q;
    }
}

/* The b rows of a scalar update: core->phtb holds the b rows of P Hᵀ, core->pht already v = P Hᵀ/√s of the
 * nine states; b ← b + K_b ν, Cov(ξ, b) −= v v_bᵀ, Cov(b) −= v_b v_bᵀ. */
static EKF_NOINLINE void bias_apply(ekf_core_t *core, float k, float inv)
{
    float *vb = core->phtb;
    const float *v = core->pht;
    const int32_t nb = core->n_bias;
    int32_t a;
    int32_t c;
    uint32_t i;
    for (a = 0; a < nb; ++a) {
        core->b[a] += vb[a] * k;
        vb[a] *= inv;
    }
    for (i = 0u; i < N; ++i) {
        for (a = 0; a < nb; ++a) {
            core->Pxb[i][a] -= v[i] * vb[a];
        }
    }
    for (a = 0; a < nb; ++a) {
        for (c = 0; c < nb; ++c) {
            core->Pbb[a][c] -= vb[a] * vb[c];
        }
    }
}

/* ------------------------------------------------------------------------------------------------------ */
/* Prediction (6.14)–(6.17) + prediction reset                                                             */
/* ------------------------------------------------------------------------------------------------------ */
/* Below this |angle|² the S² term of a small rotation I + c1 S + c2 S² (c2 ≤ ½) is under 5e-9 relative,
 * i.e. below float32 resolution, and the rotation is applied as I + c1 S (skew products only). */
#define SMALL_ROT2 1e-8f

int ekf_predict(ekf_core_t *core, const float gyro_rad_s[3], const ekf_rotor_input_t *rotors, float dt_s,
                const ekf_params_t *params, int on_ground)
{
    const ekf_vehicle_params_t *veh = &params->vehicle;
    float *x = core->x;
    float (*restrict P)[N] = core->P;
    const float dt = dt_s;
    const float gx = gyro_rad_s[0];
    const float gy = gyro_rad_s[1];
    const float gz = gyro_rad_s[2];
    const float vx = x[EKF_STATE_PX];
    const float vy = x[EKF_STATE_PY];
    const float vz = x[EKF_STATE_PZ];
    /* Mode A is mode B with E = M = I; size builds run that one path (1·m + 0·m' = m for finite values:
     * the same numbers), speed builds skip the identity products. */
    const int mode_b = params->mode == EKF_MODE_B;
    const int e_products = mode_b || EKF_SIZE_BUILD;
    const float *acc_proc;
    ekf_predict_scratch_t *w = &core->scratch;
    float *restrict R = w->R;
    float *restrict A = w->A;  /* x row, ρ columns: R_ref Δt */
    float *restrict B = w->B;  /* x row, δ columns: −R_ref[ρ×] Δt */
    float *restrict C = w->C;  /* ρ row, ρ columns: I + ((θ̇Σ/m) K_aero − [ω×]) Δt */
    float *restrict D = w->D;  /* ρ row, δ columns: −‖g‖[a×]Δt = −[γ×] */
    float *restrict E = w->E;  /* δ row, δ columns: mode A I, mode B exps(−½θ)(I − ½[θ×]) */
    float *restrict M = w->M;  /* exps(−½θ): the δ block of the reset rotation T (noise columns) */
    float *restrict Nq = w->Nq; /* M diag(σ_g) */
    float *restrict Lg = w->Lg; /* gyro-noise columns of G on ρ: −[ρ×] diag(σ_g) */
    float (*restrict FP)[N] = w->FP;
    float npos[3];
    float nvel[3];
    float qn[4];
    float ga[3]; /* ρ row, δ columns: D = −‖g‖[a×]Δt = −[γ×], γ = ‖g‖Δt R_refᵀe3 */
    float kp;
    float ka;
    float f_m;
    float gg;
    float t0;
    float t1;
    float t2;
    float scale;
    float sg[3];
    float sa[3];
    uint32_t i;
    uint32_t j;

    if (!(dt > 0.0f) || !EKF_ISFINITE(dt)) {
        return EKF_ERR_ARG;
    }
    ekf_quat_to_rotation(core->q_ref, R);

    /* ---- mean ------------------------------------------------------------------------------------ */
    /* (6.14) ẋ = R_ref ρ */
    npos[0] = x[0] + dt * (R[0] * vx + R[1] * vy + R[2] * vz);
    npos[1] = x[1] + dt * (R[3] * vx + R[4] * vy + R[5] * vz);
    npos[2] = x[2] + dt * (R[6] * vx + R[7] * vy + R[8] * vz);
    if (on_ground) {
        /* ground phase: ρ̇ = −[ω×]ρ, no thrust, drag or gravity (the ground carries the weight) */
        kp = 0.0f;
        ka = 0.0f;
        f_m = 0.0f;
        gg = 0.0f;
        acc_proc = params->ground_process_var_m2_s4;
    } else {
        const float s_m = rotors->speed_sum_rad_s / veh->mass_kg;
        kp = s_m * veh->kappa_perp; /* (θ̇Σ/m) κ⊥ */
        ka = s_m * veh->kappa_par;  /* (θ̇Σ/m) κ‖ */
        f_m = rotors->thrust_N / veh->mass_kg;
        gg = veh->gravity_m_s2;
        acc_proc = params->accel_process_var_m2_s4;
    }
    /* (6.15) ρ̇ = (f/m)e3 + ((θ̇Σ/m)K − [ω×])ρ − ‖g‖ R_refᵀ e3  (R_refᵀ e3 = third row of R_ref) */
    nvel[0] = vx + dt * (kp * vx - (gy * vz - gz * vy) - gg * R[6]);
    nvel[1] = vy + dt * (kp * vy - (gz * vx - gx * vz) - gg * R[7]);
    nvel[2] = vz + dt * (f_m + ka * vz - (gx * vy - gy * vx) - gg * R[8]);
    /* (6.16) δ̂ = Δt ω̂, folded into R_ref at once (the prediction reset, (6.17)/(5.93)) */
    t0 = dt * gx;
    t1 = dt * gy;
    t2 = dt * gz;
    qn[0] = core->q_ref[0];
    qn[1] = core->q_ref[1];
    qn[2] = core->q_ref[2];
    qn[3] = core->q_ref[3];
    quat_times_rotvec(qn, t0, t1, t2);

    /* ---- F = T (I + AΔt), by blocks: x row [I, A, B], ρ row [0, C, D], δ row [0, 0, E] --------------- */
    EKF_UNROLL
    for (i = 0u; i < 9u; ++i) {
        A[i] = R[i] * dt;
    }
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) { /* −R[ρ×]Δt */
        B[3u * i + 0u] = A[3u * i + 2u] * vy - A[3u * i + 1u] * vz;
        B[3u * i + 1u] = A[3u * i + 0u] * vz - A[3u * i + 2u] * vx;
        B[3u * i + 2u] = A[3u * i + 1u] * vx - A[3u * i + 0u] * vy;
    }
    C[0] = 1.0f + kp * dt;
    C[1] = t2;
    C[2] = -t1;
    C[3] = -t2;
    C[4] = 1.0f + kp * dt;
    C[5] = t0;
    C[6] = t1;
    C[7] = -t0;
    C[8] = 1.0f + ka * dt;
    ga[0] = gg * dt * R[6];
    ga[1] = gg * dt * R[7];
    ga[2] = gg * dt * R[8];
    D[0] = 0.0f;
    D[1] = ga[2];
    D[2] = -ga[1];
    D[3] = -ga[2];
    D[4] = 0.0f;
    D[5] = ga[0];
    D[6] = ga[1];
    D[7] = -ga[0];
    D[8] = 0.0f;
    if (mode_b) {
        /* T·F on the δ block: exps(−½θ)(I − ½[θ×]) = I − c1 S + c2 S² (S = [θ×]), with
         * ea = sin(φ/2)/(φ/2), eb = (1 − cos(φ/2))/(φ/2)² (docs/estimation.md, (5.142)); M = exps(−½θ) */
        const float phi2 = t0 * t0 + t1 * t1 + t2 * t2;
        const float phi = EKF_SQRTF(phi2);
        float ea;
        float eb;
        float c1;
        float c2;
        ekf_exps_coefficients(0.5f * phi, &ea, &eb);
        c1 = 0.5f * (1.0f + ea) - eb * phi2 * 0.125f;
        c2 = phi2 < SMALL_ROT2 ? 0.0f : 0.25f * (ea + eb);
        poly_s(1.0f, -c1, c2, t0, t1, t2, E);
        poly_s(1.0f, ea, phi2 < SMALL_ROT2 ? 0.0f : eb, -0.5f * t0, -0.5f * t1, -0.5f * t2, M);
    } else {
        EKF_UNROLL
        for (i = 0u; i < 9u; ++i) {
            E[i] = (i % 4u == 0u) ? 1.0f : 0.0f;
            M[i] = E[i];
        }
    }

    /* ---- Q = (TG) Σ (TG)ᵀ · scale = L Lᵀ, L = TG √(Σ scale) (5.86); its position rows are 0 ----------- */
    scale = params->q_discretisation == EKF_Q_DT2 ? params->nominal_dt_s * dt : dt;
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        sg[i] = EKF_SQRTF(params->gyro_var_rad2_s2[i] * scale);
        sa[i] = EKF_SQRTF(acc_proc[i] * scale);
    }
    if (params->gyro_noise_in_rho) {
        /* gyro-noise column k of G on ρ: −[ρ×] e_k (ρ̇ = −[ω×]ρ, ω = z − η ⇒ ∂ρ̇/∂η = −[ρ×]), · σ_g */
        Lg[0] = 0.0f;
        Lg[1] = vz * sg[1];
        Lg[2] = -vy * sg[2];
        Lg[3] = -vz * sg[0];
        Lg[4] = 0.0f;
        Lg[5] = vx * sg[2];
        Lg[6] = vy * sg[0];
        Lg[7] = -vx * sg[1];
        Lg[8] = 0.0f;
    } else {
        EKF_UNROLL
        for (i = 0u; i < 9u; ++i) {
            Lg[i] = 0.0f;
        }
    }
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        EKF_UNROLL
        for (j = 0u; j < 3u; ++j) {
            Nq[3u * i + j] = M[3u * i + j] * sg[j];
        }
    }

    /* ---- P ← F P Fᵀ + Q: the upper triangle, from the upper triangle of P (size builds mirror it first) -- */
#if EKF_SIZE_BUILD
    mirror_upper(P);
#endif
    /* FP = F P (P read from its upper triangle): x rows (columns j ≥ i and 3..8), ρ rows (columns 3..8),
     * δ rows (columns 6..8): what the upper triangle of P' = FP Fᵀ needs */
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        const float a0 = A[3u * i], a1 = A[3u * i + 1u], a2 = A[3u * i + 2u];
        const float b0 = B[3u * i], b1 = B[3u * i + 1u], b2 = B[3u * i + 2u];
        EKF_UNROLL
        for (j = 0u; j < N; ++j) {
            FP[i][j] = EKF_PR(P, i, j) + a0 * EKF_PR(P, 3u, j) + a1 * EKF_PR(P, 4u, j) + a2 * EKF_PR(P, 5u, j) + b0 * EKF_PR(P, 6u, j) + b1 * EKF_PR(P, 7u, j) +
                       b2 * EKF_PR(P, 8u, j);
        }
    }
    EKF_UNROLL
    for (j = 3u; j < N; ++j) { /* D = −[γ×]: rows (0, −γ2, γ1)·(−1)… written out */
        FP[3][j] = C[0] * EKF_PR(P, 3u, j) + C[1] * EKF_PR(P, 4u, j) + C[2] * EKF_PR(P, 5u, j) + ga[2] * EKF_PR(P, 7u, j) - ga[1] * EKF_PR(P, 8u, j);
        FP[4][j] = C[3] * EKF_PR(P, 3u, j) + C[4] * EKF_PR(P, 4u, j) + C[5] * EKF_PR(P, 5u, j) - ga[2] * EKF_PR(P, 6u, j) + ga[0] * EKF_PR(P, 8u, j);
        FP[5][j] = C[6] * EKF_PR(P, 3u, j) + C[7] * EKF_PR(P, 4u, j) + C[8] * EKF_PR(P, 5u, j) + ga[1] * EKF_PR(P, 6u, j) - ga[0] * EKF_PR(P, 7u, j);
    }
    if (e_products) { /* FP[δ, δ] = E P_dd (P_dd symmetric, from its upper triangle) */
        float Pd[9];
        Pd[0] = P[6][6];
        Pd[1] = P[6][7];
        Pd[2] = P[6][8];
        Pd[3] = P[6][7];
        Pd[4] = P[7][7];
        Pd[5] = P[7][8];
        Pd[6] = P[6][8];
        Pd[7] = P[7][8];
        Pd[8] = P[8][8];
        mm3(E, 3u, Pd, 3u, &FP[6][6], N, 0);
    } else {
        EKF_UNROLL
        for (j = 6u; j < N; ++j) {
            FP[6][j] = EKF_PR(P, 6u, j);
            FP[7][j] = EKF_PR(P, 7u, j);
            FP[8][j] = EKF_PR(P, 8u, j);
        }
    }
    /* P' = FP Fᵀ, upper triangle, block by block (Fᵀ columns: [I A B]ᵀ, [0 C D]ᵀ, [0 0 E]ᵀ) */
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        EKF_UNROLL
        for (j = i; j < 3u; ++j) {
            P[i][j] = FP[i][j];
        }
    }
    mmt3(&FP[0][3], N, A, 3u, &P[0][0], N, 1, 1); /* P'xx = FPxx + FPxv Aᵀ + FPxd Bᵀ */
    mmt3(&FP[0][6], N, B, 3u, &P[0][0], N, 1, 1);
    mmt3(&FP[0][3], N, C, 3u, &P[0][3], N, 0, 0); /* P'xv = FPxv Cᵀ + FPxd Dᵀ */
    mmt3(&FP[0][6], N, D, 3u, &P[0][3], N, 1, 0);
    mmt3(&FP[3][3], N, C, 3u, &P[3][3], N, 0, 1); /* P'vv = FPvv Cᵀ + FPvd Dᵀ */
    mmt3(&FP[3][6], N, D, 3u, &P[3][3], N, 1, 1);
    if (e_products) { /* P'[·, δ] = FP[·, δ] Eᵀ (rows 0..5 whole, rows 6..8 upper) */
        mmt3(&FP[0][6], N, E, 3u, &P[0][6], N, 0, 0);
        mmt3(&FP[3][6], N, E, 3u, &P[3][6], N, 0, 0);
        mmt3(&FP[6][6], N, E, 3u, &P[6][6], N, 0, 1);
    } else {
        EKF_UNROLL
        for (i = 0u; i < N; ++i) {
            EKF_UNROLL
            for (j = i > 6u ? i : 6u; j < N; ++j) {
                P[i][j] = FP[i][j];
            }
        }
    }
    /* + Q (upper): Qvv = Lg Lgᵀ + diag(σ_a²), Qvd = −Lg Nᵀ, Qdd = N Nᵀ */
    mmt3(Lg, 3u, Lg, 3u, &P[3][3], N, 1, 1);
    P[3][3] += sa[0] * sa[0];
    P[4][4] += sa[1] * sa[1];
    P[5][5] += sa[2] * sa[2];
    EKF_UNROLL
    for (i = 0u; i < 3u; ++i) {
        EKF_UNROLL
        for (j = 0u; j < 3u; ++j) {
            P[3u + i][6u + j] -= Lg[3u * i] * Nq[3u * j] + Lg[3u * i + 1u] * Nq[3u * j + 1u] +
                                 Lg[3u * i + 2u] * Nq[3u * j + 2u];
        }
    }
    mmt3(Nq, 3u, Nq, 3u, &P[6][6], N, 1, 1);

    if (core->n_bias > 0) {
        bias_predict(core, dt, params);
    }
    /* ---- commit the mean -------------------------------------------------------------------------- */
    x[0] = npos[0];
    x[1] = npos[1];
    x[2] = npos[2];
    x[3] = nvel[0];
    x[4] = nvel[1];
    x[5] = nvel[2];
    x[6] = 0.0f;
    x[7] = 0.0f;
    x[8] = 0.0f;
    core->q_ref[0] = qn[0];
    core->q_ref[1] = qn[1];
    core->q_ref[2] = qn[2];
    core->q_ref[3] = qn[3];
    if (!ekf_all_finite(x, 6u) || !EKF_ISFINITE(qn[0])) {
        return EKF_ERR_NUMERIC;
    }
    return ekf_finalize(core, params, 1);
}

/* ------------------------------------------------------------------------------------------------------ */
/* Scalar update, reset, finalize                                                                          */
/* ------------------------------------------------------------------------------------------------------ */
/* P Hᵀ of a sparse row, read from the upper triangle, into core->pht; returns H P Hᵀ + r. */
static EKF_SIZE_NOINLINE float sparse_pht(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float r)
{
    float (*P)[N] = core->P;
    float *pht = core->pht;
    float s = r;
    uint32_t i;
    uint32_t k;
    EKF_UNROLL
    for (i = 0u; i < N; ++i) {
        pht[i] = 0.0f;
    }
    EKF_UNROLL
    for (k = 0u; k < n; ++k) {
        const uint32_t c = idx[k];
        const float hk = h[k];
        EKF_UNROLL
        for (i = 0u; i < c; ++i) {
            pht[i] += P[i][c] * hk;
        }
        EKF_UNROLL
        for (i = c; i < N; ++i) {
            pht[i] += P[c][i] * hk;
        }
    }
    EKF_UNROLL
    for (k = 0u; k < n; ++k) {
        s += h[k] * pht[idx[k]];
    }
    if (core->n_bias > 0) { /* the b rows of P Hᵀ (H on the nine states) */
        int32_t a;
        for (a = 0; a < core->n_bias; ++a) {
            float v = 0.0f;
            for (k = 0u; k < n; ++k) {
                v += core->Pxb[idx[k]][a] * h[k];
            }
            core->phtb[a] = v;
        }
    }
    return s;
}

/* x ← x + K ν, K = P Hᵀ/s; P ← P − v vᵀ, v = P Hᵀ/√s, upper triangle only (core->pht holds P Hᵀ).
 * The v vᵀ form is the cheap Joseph-equivalent of docs/firmware_port.md and keeps P symmetric. */
static EKF_SIZE_NOINLINE void apply_update_upper(ekf_core_t *core, float nu, float s)
{
    float *v = core->pht;
    float (*P)[N] = core->P;
    const float k = nu / s;
    const float inv = 1.0f / EKF_SQRTF(s);
    uint32_t i;
    uint32_t j;
    EKF_UNROLL
    for (i = 0u; i < N; ++i) {
        core->x[i] += v[i] * k; /* x + K ν */
        v[i] *= inv;
    }
    EKF_UNROLL
    for (i = 0u; i < N; ++i) {
        const float vi = v[i];
        EKF_UNROLL
        for (j = i; j < N; ++j) {
            P[i][j] -= vi * v[j]; /* P − K H P */
        }
    }
    if (core->n_bias > 0) {
        bias_apply(core, k, inv);
    }
}

int ekf_scalar_update(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float nu, float r,
                      float *s)
{
    uint32_t k;
    float sv;
    EKF_UNROLL
    for (k = 0u; k < n; ++k) {
        if (idx[k] >= N) {
            return EKF_ERR_ARG;
        }
    }
    sv = sparse_pht(core, idx, h, n, r);
    *s = sv;
    if (!(sv > 0.0f) || !EKF_ISFINITE(sv) || !EKF_ISFINITE(nu) || !ekf_all_finite(core->pht, N)) {
        return EKF_ERR_NUMERIC;
    }
    apply_update_upper(core, nu, sv);
    return EKF_OK;
}

#if !EKF_SIZE_BUILD
/* The b rows of the three sequential updates (one pass): W_b = Cov(b, ξ_block) Am, b += Cov(b, ξ_block) Am w,
 * Cov(ξ, b) −= W W_bᵀ, Cov(b) −= W_b W_bᵀ; W (the gains of the nine states) is in the scratch. */
static EKF_NOINLINE void bias_apply3(ekf_core_t *core, uint32_t c0, const float Am[9], const float aw[3])
{
    float (*W)[3] = core->scratch.W;
    float (*Wb)[3] = core->Wb;
    const int32_t nb = core->n_bias;
    int32_t a;
    int32_t c;
    uint32_t i;
    uint32_t m;
    for (a = 0; a < nb; ++a) {
        const float p0 = core->Pxb[c0][a];
        const float p1 = core->Pxb[c0 + 1u][a];
        const float p2 = core->Pxb[c0 + 2u][a];
        for (m = 0u; m < 3u; ++m) {
            Wb[a][m] = p0 * Am[m] + p1 * Am[3u + m] + p2 * Am[6u + m];
        }
        core->b[a] += p0 * aw[0] + p1 * aw[1] + p2 * aw[2];
    }
    for (i = 0u; i < N; ++i) {
        for (a = 0; a < nb; ++a) {
            core->Pxb[i][a] -= W[i][0] * Wb[a][0] + W[i][1] * Wb[a][1] + W[i][2] * Wb[a][2];
        }
    }
    for (a = 0; a < nb; ++a) {
        for (c = 0; c < nb; ++c) {
            core->Pbb[a][c] -= Wb[a][0] * Wb[c][0] + Wb[a][1] * Wb[c][1] + Wb[a][2] * Wb[c][2];
        }
    }
}
#endif

/* The three sequential updates on the upper triangle; EKF_ERR_NUMERIC before any change. */
static int sequential_update3_upper(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                                    const float r[3], float s[3], float nu_seq[3])
{
    float (*P)[N] = core->P;
    float s00;
    float s10;
    float s20;
    float s11;
    float s21;
    float s22;
    float l00;
    float l10;
    float l20;
    float d11;
    float l11;
    float l21;
    float d22;
#if !EKF_SIZE_BUILD
    float l22;
#endif
    uint32_t i;
    if (c0 > N - 3u) {
        return EKF_ERR_ARG;
    }
    /* S = H P_bb Hᵀ + diag(r) and its Cholesky pivots: the sequential innovation variances must be > 0
     * (Python's NumericalError); checked before anything changes. */
    {
        const float p00 = P[c0][c0];
        const float p10 = P[c0][c0 + 1u];
        const float p11 = P[c0 + 1u][c0 + 1u];
        const float p20 = P[c0][c0 + 2u];
        const float p21 = P[c0 + 1u][c0 + 2u];
        const float p22 = P[c0 + 2u][c0 + 2u];
        /* B = H P_bb, S = B Hᵀ + diag(r) (the reference's diagonal-H shortcut is the same sum) */
        float b[9];
        const float pb[9] = {p00, p10, p20, p10, p11, p21, p20, p21, p22};
        mm3(H, 3u, pb, 3u, b, 3u, 0); /* B = H P_bb */
        {
            float S[9];
            mmt3(b, 3u, H, 3u, S, 3u, 0, 1); /* S = B Hᵀ (+ diag r): upper triangle */
            s00 = S[0] + r[0];
            s10 = S[1];
            s20 = S[2];
            s11 = S[4] + r[1];
            s21 = S[5];
            s22 = S[8] + r[2];
        }
    }
    if (!(s00 > 0.0f) || !EKF_ISFINITE(s00)) {
        return EKF_ERR_NUMERIC;
    }
    l00 = EKF_SQRTF(s00);
    l10 = s10 / l00;
    l20 = s20 / l00;
    d11 = s11 - l10 * l10;
    if (!(d11 > 0.0f) || !EKF_ISFINITE(d11)) {
        return EKF_ERR_NUMERIC;
    }
    l11 = EKF_SQRTF(d11);
    l21 = (s21 - l20 * l10) / l11;
    d22 = s22 - l20 * l20 - l21 * l21;
    if (!(d22 > 0.0f) || !EKF_ISFINITE(d22)) {
        return EKF_ERR_NUMERIC;
    }
#if EKF_SIZE_BUILD
    /* size build: the three scalar updates one after the other (the same gains; shared helpers) */
    {
        float x0[3];
        float acc = 0.0f * nu[0] + 0.0f * nu[1] + 0.0f * nu[2];
        uint32_t k;
        (void)d22;
        for (k = 0u; k < 3u; ++k) {
            for (i = 0u; i < N; ++i) {
                acc += 0.0f * EKF_PU(P, i, c0 + k);
            }
            x0[k] = core->x[c0 + k];
        }
        if (!(acc == 0.0f)) {
            return EKF_ERR_NUMERIC;
        }
        for (k = 0u; k < 3u; ++k) { /* ν_k at the partly updated estimate: ν_k − H_k (x_b − x_b(prior)) */
            uint8_t idx[3];
            float h[3];
            uint32_t n = 0u;
            float nu_k = nu[k];
            for (i = 0u; i < 3u; ++i) {
                const float hk = H[3u * k + i];
                nu_k -= hk * (core->x[c0 + i] - x0[i]);
                if (hk != 0.0f) {
                    idx[n] = (uint8_t)(c0 + i);
                    h[n] = hk;
                    ++n;
                }
            }
            s[k] = sparse_pht(core, idx, h, n, r[k]);
            nu_seq[k] = nu_k;
            apply_update_upper(core, nu_k, s[k]);
        }
    }
#else
    l22 = EKF_SQRTF(d22);
    {
        /* One pass (as the reference): with S = L Lᵀ the sequential gains are the columns of
         * W = P[:, b] Hᵀ L⁻ᵀ (the k-th scalar update subtracts w_k w_kᵀ), s_k = L_kk², and the sequential
         * innovations are ν_k = L_kk (L⁻¹ν)_k. */
        const float i00 = 1.0f / l00;
        const float i11 = 1.0f / l11;
        const float i22 = 1.0f / l22;
        const float i10 = -l10 * i00 * i11;
        const float i21 = -l21 * i11 * i22;
        const float i20 = -(l20 * i00 + l21 * i10) * i22;
        const float w0 = nu[0] * i00;
        const float w1 = (nu[1] - l10 * w0) * i11;
        const float w2 = (nu[2] - l20 * w0 - l21 * w1) * i22;
        /* Am = Hᵀ L⁻ᵀ (3×3), and Am w */
        const float a00 = H[0] * i00, a01 = H[0] * i10 + H[3] * i11, a02 = H[0] * i20 + H[3] * i21 + H[6] * i22;
        const float a10 = H[1] * i00, a11 = H[1] * i10 + H[4] * i11, a12 = H[1] * i20 + H[4] * i21 + H[7] * i22;
        const float a20 = H[2] * i00, a21 = H[2] * i10 + H[5] * i11, a22 = H[2] * i20 + H[5] * i21 + H[8] * i22;
        const float aw0 = a00 * w0 + a01 * w1 + a02 * w2;
        const float aw1 = a10 * w0 + a11 * w1 + a12 * w2;
        const float aw2 = a20 * w0 + a21 * w1 + a22 * w2;
        float (*W)[3] = core->scratch.W;
        float acc = 0.0f * w0 + 0.0f * w1 + 0.0f * w2;
        uint32_t j;
        EKF_UNROLL
        for (i = 0u; i < N; ++i) {
            /* row i of P[:, b], read from the upper triangle */
            const float p0 = EKF_PR(P, i, c0);
            const float p1 = EKF_PR(P, i, c0 + 1u);
            const float p2 = EKF_PR(P, i, c0 + 2u);
            W[i][0] = p0 * a00 + p1 * a10 + p2 * a20;
            W[i][1] = p0 * a01 + p1 * a11 + p2 * a21;
            W[i][2] = p0 * a02 + p1 * a12 + p2 * a22;
            core->pht[i] = p0 * aw0 + p1 * aw1 + p2 * aw2; /* Σ K_k ν_k */
            acc += 0.0f * core->pht[i] + 0.0f * W[i][0] + 0.0f * W[i][1] + 0.0f * W[i][2];
        }
        if (!(acc == 0.0f)) {
            return EKF_ERR_NUMERIC; /* non-finite P column or ν: nothing changed */
        }
        EKF_UNROLL
        for (i = 0u; i < N; ++i) {
            const float wi0 = W[i][0];
            const float wi1 = W[i][1];
            const float wi2 = W[i][2];
            core->x[i] += core->pht[i]; /* x + Σ K_k ν_k */
            EKF_UNROLL
            for (j = i; j < N; ++j) {
                P[i][j] -= wi0 * W[j][0] + wi1 * W[j][1] + wi2 * W[j][2]; /* P − Σ w_k w_kᵀ */
            }
        }
        if (core->n_bias > 0) {
            const float Am[9] = {a00, a01, a02, a10, a11, a12, a20, a21, a22};
            const float aw[3] = {aw0, aw1, aw2};
            bias_apply3(core, c0, Am, aw);
        }
        s[0] = s00;
        s[1] = d11;
        s[2] = d22;
        nu_seq[0] = w0 * l00;
        nu_seq[1] = w1 * l11;
        nu_seq[2] = w2 * l22;
    }
#endif
    return EKF_OK;
}

int ekf_sequential_update3(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                           const float r[3], float s[3], float nu_seq[3])
{
    return sequential_update3_upper(core, c0, H, nu, r, s, nu_seq);
}

/* The reset on the upper triangle. */
static void reset_attitude_upper(ekf_core_t *core, const ekf_params_t *params)
{
    float *x = core->x;
    float (*P)[N] = core->P;
    const float t0 = x[EKF_STATE_D0];
    const float t1 = x[EKF_STATE_D1];
    const float t2 = x[EKF_STATE_D2];
    if (t0 == 0.0f && t1 == 0.0f && t2 == 0.0f) {
        return;
    }
    quat_times_rotvec(core->q_ref, t0, t1, t2); /* R_ref ← R_ref exps(δ̂) */
    x[EKF_STATE_D0] = 0.0f;
    x[EKF_STATE_D1] = 0.0f;
    x[EKF_STATE_D2] = 0.0f;
    if (params->mode == EKF_MODE_B && params->measurement_reset_cov) {
        /* T = diag(I₆, E), E = exps(h), h = −½ δ̂ (P5 (5.94) in rotation-vector form, docs/estimation.md):
         * only the δ rows and columns change, the trace is kept (T orthogonal) */
        const float h0 = -0.5f * t0;
        const float h1 = -0.5f * t1;
        const float h2 = -0.5f * t2;
        float a;
        float b;
        float E[9];
        float Pd[9];
        float EP[9];
        ekf_exps_coefficients(EKF_SQRTF(h0 * h0 + h1 * h1 + h2 * h2), &a, &b);
        poly_s(1.0f, a, b, h0, h1, h2, E);
        mmt3(&P[0][6], N, E, 3u, &P[0][6], N, 0, 0); /* P[0:6, δ] ← P[0:6, δ] Eᵀ (row-wise in place) */
        mmt3(&P[3][6], N, E, 3u, &P[3][6], N, 0, 0);
        /* P[δ, δ] ← E P_dd Eᵀ (P_dd from its upper triangle; upper triangle of the result) */
        Pd[0] = P[6][6];
        Pd[1] = P[6][7];
        Pd[2] = P[6][8];
        Pd[3] = P[6][7];
        Pd[4] = P[7][7];
        Pd[5] = P[7][8];
        Pd[6] = P[6][8];
        Pd[7] = P[7][8];
        Pd[8] = P[8][8];
        mm3(E, 3u, Pd, 3u, EP, 3u, 0);
        mmt3(EP, 3u, E, 3u, &P[6][6], N, 0, 1);
        if (core->n_bias > 0) { /* Cov(δ, b) ← E Cov(δ, b) (T = diag(I₆, E, I)) */
            int32_t k;
            for (k = 0; k < core->n_bias; ++k) {
                const float c0 = core->Pxb[6][k];
                const float c1 = core->Pxb[7][k];
                const float c2 = core->Pxb[8][k];
                core->Pxb[6][k] = E[0] * c0 + E[1] * c1 + E[2] * c2;
                core->Pxb[7][k] = E[3] * c0 + E[4] * c1 + E[5] * c2;
                core->Pxb[8][k] = E[6] * c0 + E[7] * c1 + E[8] * c2;
            }
        }
    }
}

void ekf_reset_attitude(ekf_core_t *core, const ekf_params_t *params)
{
    reset_attitude_upper(core, params);
}

/* Internal entry points for the measurement models (ekf_internal.h). */
int ekf_sequential_update3_upper(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                                 const float r[3], float s[3], float nu_seq[3])
{
    return sequential_update3_upper(core, c0, H, nu, r, s, nu_seq);
}

void ekf_reset_attitude_upper(ekf_core_t *core, const ekf_params_t *params)
{
    reset_attitude_upper(core, params);
}

float ekf_sparse_pht(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float r)
{
    return sparse_pht(core, idx, h, n, r);
}

void ekf_apply_update_upper(ekf_core_t *core, float nu, float s)
{
    apply_update_upper(core, nu, s);
}

void ekf_symmetric_copy(const float P[N][N], float out[N][N])
{
    uint32_t i;
    uint32_t j;
    for (i = 0u; i < N; ++i) {
        for (j = 0u; j < N; ++j) {
            out[i][j] = EKF_PU(P, i, j);
        }
    }
}

int ekf_finalize(ekf_core_t *core, const ekf_params_t *params, int ceiling)
{
    float (*P)[N] = core->P;
    float acc = 0.0f;
    uint32_t i;
    int32_t a;
    EKF_UNROLL
    for (i = 0u; i < N; ++i) {
        acc += 0.0f * P[i][i];
    }
    for (a = 0; a < core->n_bias; ++a) {
        acc += 0.0f * core->Pbb[a][a];
    }
    if (!(acc == 0.0f)) {
        return EKF_ERR_NUMERIC; /* a NaN/inf anywhere in P reaches the diagonal at the next F P Fᵀ */
    }
    EKF_UNROLL
    for (i = 0u; i < N; ++i) {
        if (P[i][i] < params->min_var) {
            P[i][i] = params->min_var;
        } else if (ceiling && P[i][i] > params->max_var) {
            P[i][i] = params->max_var;
        }
    }
    for (a = 0; a < core->n_bias; ++a) { /* the whole diagonal, as the reference */
        float *d = &core->Pbb[a][a];
        *d = *d < params->min_var ? params->min_var : ((ceiling && *d > params->max_var) ? params->max_var : *d);
    }
    return EKF_OK;
}
