/*
 * ekf_core.c — prediction, scalar update, attitude reset and covariance hygiene of the P6 EKF
 * (mirrors companion/estimation/ekf.py one to one).
 *
 * State ξ = (x, ρ, δ) (6.12): position in W, body-frame velocity ρ = R⁻¹ẋ, attitude error δ (rotation
 * vector, body frame, R = R_ref (I + [δ×]) (6.13)); R_ref as a unit quaternion without covariance.
 *
 * Numerics (spec/estimation.md §4): sequential scalar updates only (no matrix inverse), P ← P − v vᵀ with
 * v = P Hᵀ/√s, only the upper triangle computed and mirrored (P stays exactly symmetric), the prediction's
 * F P Fᵀ from the 3×3 blocks of F (x row [I, R_refΔt, −R_ref[ρ×]Δt], ρ row [0, C, D], δ row [0, 0, E]),
 * never as dense 9×9 products, the reset as a rotation of the δ rows and columns only.
 */
#include "ekf.h"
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
/* 3×3 block helpers (row major, leading dimension ld; inlined with constant strides)                       */
/* ------------------------------------------------------------------------------------------------------ */
/* C = A B (+ C if acc) */
static inline void mm3(const float *A, uint32_t lda, const float *B, uint32_t ldb, float *C, uint32_t ldc,
                       int acc)
{
    uint32_t i;
    uint32_t j;
    for (i = 0u; i < 3u; ++i) {
        for (j = 0u; j < 3u; ++j) {
            const float v = A[i * lda] * B[j] + A[i * lda + 1u] * B[ldb + j] + A[i * lda + 2u] * B[2u * ldb + j];
            C[i * ldc + j] = acc ? C[i * ldc + j] + v : v;
        }
    }
}

/* C = A Bᵀ (+ C if acc) */
static inline void mmt3(const float *A, uint32_t lda, const float *B, uint32_t ldb, float *C, uint32_t ldc,
                        int acc)
{
    uint32_t i;
    uint32_t j;
    for (i = 0u; i < 3u; ++i) {
        for (j = 0u; j < 3u; ++j) {
            const float v = A[i * lda] * B[j * ldb] + A[i * lda + 1u] * B[j * ldb + 1u] +
                            A[i * lda + 2u] * B[j * ldb + 2u];
            C[i * ldc + j] = acc ? C[i * ldc + j] + v : v;
        }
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

/* Copy the upper triangle of P into the lower one (P exactly symmetric). */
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

/* ------------------------------------------------------------------------------------------------------ */
/* Prediction (6.14)–(6.17) + prediction reset                                                             */
/* ------------------------------------------------------------------------------------------------------ */
int ekf_predict(ekf_core_t *core, const float gyro_rad_s[3], const ekf_rotor_input_t *rotors, float dt_s,
                const ekf_params_t *params, int on_ground)
{
    const ekf_vehicle_params_t *veh = &params->vehicle;
    float *x = core->x;
    float (*P)[N] = core->P;
    const float dt = dt_s;
    const float gx = gyro_rad_s[0];
    const float gy = gyro_rad_s[1];
    const float gz = gyro_rad_s[2];
    const float vx = x[EKF_STATE_PX];
    const float vy = x[EKF_STATE_PY];
    const float vz = x[EKF_STATE_PZ];
    const int mode_b = params->mode == EKF_MODE_B;
    const float *acc_proc;
    ekf_predict_scratch_t *w = &core->scratch;
    float *R = w->R;
    float *A = w->A;
    float *B = w->B;
    float *C = w->C;
    float *D = w->D;
    float *E = w->E;
    float *M = w->M;
    float *Uv = w->Uv;
    float *Ud = w->Ud;
    float *Vv = w->Vv;
    float *Vd = w->Vd;
    float *Wd = w->Wd;
    float *Ux = w->Ux;
    float *Nq = w->Nq;
    float *Lg = w->Lg;
    float npos[3];
    float nvel[3];
    float qn[4];
    float kp;
    float ka;
    float f_m;
    float gg;
    float cx;
    float cy;
    float cz;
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
    /* ω × ρ */
    cx = gy * vz - gz * vy;
    cy = gz * vx - gx * vz;
    cz = gx * vy - gy * vx;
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
    nvel[0] = vx + dt * (kp * vx - cx - gg * R[6]);
    nvel[1] = vy + dt * (kp * vy - cy - gg * R[7]);
    nvel[2] = vz + dt * (f_m + ka * vz - cz - gg * R[8]);
    /* (6.16) δ̂ = Δt ω̂, folded into R_ref at once (the prediction reset, (6.17)/(5.93)) */
    t0 = dt * gx;
    t1 = dt * gy;
    t2 = dt * gz;
    qn[0] = core->q_ref[0];
    qn[1] = core->q_ref[1];
    qn[2] = core->q_ref[2];
    qn[3] = core->q_ref[3];
    quat_times_rotvec(qn, t0, t1, t2);

    /* ---- F = T (I + AΔt), by blocks ------------------------------------------------------------------ */
    for (i = 0u; i < 9u; ++i) {
        A[i] = R[i] * dt;
    }
    /* −R[ρ×]Δt, column by column */
    for (i = 0u; i < 3u; ++i) {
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
    {
        const float ga0 = gg * dt * R[6];
        const float ga1 = gg * dt * R[7];
        const float ga2 = gg * dt * R[8];
        D[0] = 0.0f;
        D[1] = ga2;
        D[2] = -ga1;
        D[3] = -ga2;
        D[4] = 0.0f;
        D[5] = ga0;
        D[6] = ga1;
        D[7] = -ga0;
        D[8] = 0.0f;
    }
    if (mode_b) {
        /* T·F on the δ block: exps(−½θ)(I − ½[θ×]) = I − c1 S + c2 S² (S = [θ×]), with
         * ea = sin(φ/2)/(φ/2), eb = (1 − cos(φ/2))/(φ/2)² (spec §3.10, (5.142)) */
        const float phi = EKF_SQRTF(t0 * t0 + t1 * t1 + t2 * t2);
        float ea;
        float eb;
        float c1;
        float c2;
        ekf_exps_coefficients(0.5f * phi, &ea, &eb);
        c1 = 0.5f * (1.0f + ea) - eb * phi * phi * 0.125f;
        c2 = 0.25f * (ea + eb);
        poly_s(1.0f, -c1, c2, t0, t1, t2, E);
        /* M = exps(−½θ) = I + ea S(−½θ) + eb S(−½θ)² */
        poly_s(1.0f, ea, eb, -0.5f * t0, -0.5f * t1, -0.5f * t2, M);
    } else {
        for (i = 0u; i < 9u; ++i) {
            E[i] = (i % 4u == 0u) ? 1.0f : 0.0f;
            M[i] = E[i];
        }
    }

    /* ---- Q = (TG) Σ (TG)ᵀ · scale = L Lᵀ, L = TG √(Σ scale) (5.86); its position rows are 0 ----------- */
    scale = params->q_discretisation == EKF_Q_DT2 ? params->nominal_dt_s * dt : dt;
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
        for (i = 0u; i < 9u; ++i) {
            Lg[i] = 0.0f;
        }
    }
    for (i = 0u; i < 3u; ++i) {
        for (j = 0u; j < 3u; ++j) {
            Nq[3u * i + j] = M[3u * i + j] * sg[j];
        }
    }

    /* ---- P ← F P Fᵀ + Q from the blocks (upper triangle, then mirrored) ---------------------------------- */
    /* (F P) rows: x = [Ux, Uv, Ud] = [I A B] P;  ρ = [·, Vv, Vd] = [0 C D] P;  δ = [·, ·, Wd] = [0 0 E] P */
    mmt3(A, 3u, &P[0][3], N, Ux, 3u, 0);       /* A Pvx = A Pxvᵀ */
    mmt3(B, 3u, &P[0][6], N, Ux, 3u, 1);       /* + B Pdx = B Pxdᵀ */
    mm3(A, 3u, &P[3][3], N, Uv, 3u, 0);        /* A Pvv */
    mmt3(B, 3u, &P[3][6], N, Uv, 3u, 1);       /* + B Pdv = B Pvdᵀ */
    mm3(A, 3u, &P[3][6], N, Ud, 3u, 0);        /* A Pvd */
    mm3(B, 3u, &P[6][6], N, Ud, 3u, 1);        /* + B Pdd */
    for (i = 0u; i < 3u; ++i) {
        for (j = 0u; j < 3u; ++j) {
            Ux[3u * i + j] += P[i][j];
            Uv[3u * i + j] += P[i][3u + j];
            Ud[3u * i + j] += P[i][6u + j];
        }
    }
    mm3(C, 3u, &P[3][3], N, Vv, 3u, 0);        /* C Pvv */
    mmt3(D, 3u, &P[3][6], N, Vv, 3u, 1);       /* + D Pdv */
    mm3(C, 3u, &P[3][6], N, Vd, 3u, 0);        /* C Pvd */
    mm3(D, 3u, &P[6][6], N, Vd, 3u, 1);        /* + D Pdd */
    if (mode_b) {
        mm3(E, 3u, &P[6][6], N, Wd, 3u, 0);    /* E Pdd */
    }
    /* new blocks (F P Fᵀ: Fᵀ columns are [I A B]ᵀ, [0 C D]ᵀ, [0 0 E]ᵀ) */
    mmt3(Uv, 3u, A, 3u, Ux, 3u, 1);            /* P'xx = Ux + Uv Aᵀ + Ud Bᵀ */
    mmt3(Ud, 3u, B, 3u, Ux, 3u, 1);
    mmt3(Uv, 3u, C, 3u, &P[0][3], N, 0);       /* P'xv = Uv Cᵀ + Ud Dᵀ */
    mmt3(Ud, 3u, D, 3u, &P[0][3], N, 1);
    mmt3(Vv, 3u, C, 3u, &P[3][3], N, 0);       /* P'vv = Vv Cᵀ + Vd Dᵀ */
    mmt3(Vd, 3u, D, 3u, &P[3][3], N, 1);
    if (mode_b) {
        mmt3(Ud, 3u, E, 3u, &P[0][6], N, 0);   /* P'xd = Ud Eᵀ */
        mmt3(Vd, 3u, E, 3u, &P[3][6], N, 0);   /* P'vd = Vd Eᵀ */
        mmt3(Wd, 3u, E, 3u, &P[6][6], N, 0);   /* P'dd = E Pdd Eᵀ */
    } else {
        for (i = 0u; i < 3u; ++i) {
            for (j = 0u; j < 3u; ++j) {
                P[i][6u + j] = Ud[3u * i + j];
                P[3u + i][6u + j] = Vd[3u * i + j];
            }
        }
    }
    for (i = 0u; i < 3u; ++i) {
        for (j = i; j < 3u; ++j) {
            P[i][j] = Ux[3u * i + j];
        }
    }
    /* + Q: Qvv = Lg Lgᵀ + diag(σ_a²), Qvd = −Lg Nᵀ, Qdd = N Nᵀ */
    for (i = 0u; i < 3u; ++i) {
        for (j = 0u; j < 3u; ++j) {
            const float lv = Lg[3u * i] * Lg[3u * j] + Lg[3u * i + 1u] * Lg[3u * j + 1u] +
                             Lg[3u * i + 2u] * Lg[3u * j + 2u];
            const float ld = Lg[3u * i] * Nq[3u * j] + Lg[3u * i + 1u] * Nq[3u * j + 1u] +
                             Lg[3u * i + 2u] * Nq[3u * j + 2u];
            const float dd = Nq[3u * i] * Nq[3u * j] + Nq[3u * i + 1u] * Nq[3u * j + 1u] +
                             Nq[3u * i + 2u] * Nq[3u * j + 2u];
            P[3u + i][3u + j] += lv + (i == j ? sa[i] * sa[i] : 0.0f);
            P[3u + i][6u + j] -= ld;
            P[6u + i][6u + j] += dd;
        }
    }
    mirror_upper(P);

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
/* s = H P Hᵀ + r; K = P Hᵀ/s; x ← x + K ν; P ← P − v vᵀ, v = P Hᵀ/√s (core->pht holds P Hᵀ on entry).
 * The v vᵀ form keeps P exactly symmetric (only the upper triangle is computed). */
static void apply_update(ekf_core_t *core, float nu, float s)
{
    float *v = core->pht;
    float (*P)[N] = core->P;
    const float k = nu / s;
    const float inv = 1.0f / EKF_SQRTF(s);
    uint32_t i;
    uint32_t j;
    for (i = 0u; i < N; ++i) {
        core->x[i] += v[i] * k; /* x + K ν */
        v[i] *= inv;
    }
    for (i = 0u; i < N; ++i) {
        const float vi = v[i];
        for (j = i; j < N; ++j) {
            P[i][j] -= vi * v[j]; /* P − K H P */
        }
    }
    mirror_upper(P);
}

/* P Hᵀ for a sparse row, into core->pht; returns H P Hᵀ + r. */
static float sparse_pht(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float r)
{
    float *pht = core->pht;
    float s = r;
    uint32_t i;
    uint32_t k;
    for (i = 0u; i < N; ++i) {
        float acc = 0.0f;
        for (k = 0u; k < n; ++k) {
            acc += core->P[i][idx[k]] * h[k];
        }
        pht[i] = acc;
    }
    for (k = 0u; k < n; ++k) {
        s += h[k] * pht[idx[k]];
    }
    return s;
}

int ekf_scalar_update(ekf_core_t *core, const uint8_t *idx, const float *h, uint32_t n, float nu, float r,
                      float *s)
{
    uint32_t k;
    float sv;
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
    apply_update(core, nu, sv);
    return EKF_OK;
}

int ekf_sequential_update3(ekf_core_t *core, uint32_t c0, const float H[9], const float nu[3],
                           const float r[3], float s[3], float nu_seq[3])
{
    float (*P)[N] = core->P;
    float x0[3];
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
    uint32_t i;
    uint32_t k;
    if (c0 > N - 3u) {
        return EKF_ERR_ARG;
    }
    /* S = H P_bb Hᵀ + diag(r) and its Cholesky pivots: the sequential innovation variances must be > 0
     * (Python's NumericalError); checked before anything changes. */
    {
        const float p00 = P[c0][c0];
        const float p10 = P[c0 + 1u][c0];
        const float p11 = P[c0 + 1u][c0 + 1u];
        const float p20 = P[c0 + 2u][c0];
        const float p21 = P[c0 + 2u][c0 + 1u];
        const float p22 = P[c0 + 2u][c0 + 2u];
        if (H[1] == 0.0f && H[2] == 0.0f && H[3] == 0.0f && H[5] == 0.0f && H[6] == 0.0f && H[7] == 0.0f) {
            /* diagonal H (the flight accelerometer) */
            s00 = H[0] * H[0] * p00 + r[0];
            s10 = H[4] * H[0] * p10;
            s20 = H[8] * H[0] * p20;
            s11 = H[4] * H[4] * p11 + r[1];
            s21 = H[8] * H[4] * p21;
            s22 = H[8] * H[8] * p22 + r[2];
        } else {
            float b[9];
            const float pb[9] = {p00, p10, p20, p10, p11, p21, p20, p21, p22};
            mm3(H, 3u, pb, 3u, b, 3u, 0); /* B = H P_bb */
            s00 = b[0] * H[0] + b[1] * H[1] + b[2] * H[2] + r[0];
            s10 = b[3] * H[0] + b[4] * H[1] + b[5] * H[2];
            s20 = b[6] * H[0] + b[7] * H[1] + b[8] * H[2];
            s11 = b[3] * H[3] + b[4] * H[4] + b[5] * H[5] + r[1];
            s21 = b[6] * H[3] + b[7] * H[4] + b[8] * H[5];
            s22 = b[6] * H[6] + b[7] * H[7] + b[8] * H[8] + r[2];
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
    /* the three columns of the block and ν must be finite, then every later P Hᵀ is */
    {
        float acc = 0.0f * nu[0] + 0.0f * nu[1] + 0.0f * nu[2];
        for (i = 0u; i < N; ++i) {
            acc += 0.0f * P[i][c0] + 0.0f * P[i][c0 + 1u] + 0.0f * P[i][c0 + 2u];
        }
        if (!(acc == 0.0f)) {
            return EKF_ERR_NUMERIC;
        }
    }
    for (k = 0u; k < 3u; ++k) {
        x0[k] = core->x[c0 + k];
    }
    /* = three scalar updates, rows k of H; ν_k at the partly updated estimate (the model is linear in the
     * block): ν_k = ν_k(prior) − H_k (x_b − x_b(prior)) */
    for (k = 0u; k < 3u; ++k) {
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
        apply_update(core, nu_k, s[k]);
    }
    return EKF_OK;
}

void ekf_reset_attitude(ekf_core_t *core, const ekf_params_t *params)
{
    float *x = core->x;
    float (*P)[N] = core->P;
    const float t0 = x[EKF_STATE_D0];
    const float t1 = x[EKF_STATE_D1];
    const float t2 = x[EKF_STATE_D2];
    uint32_t i;
    uint32_t j;
    if (t0 == 0.0f && t1 == 0.0f && t2 == 0.0f) {
        return;
    }
    quat_times_rotvec(core->q_ref, t0, t1, t2); /* R_ref ← R_ref exps(δ̂) */
    x[EKF_STATE_D0] = 0.0f;
    x[EKF_STATE_D1] = 0.0f;
    x[EKF_STATE_D2] = 0.0f;
    if (params->mode == EKF_MODE_B && params->measurement_reset_cov) {
        /* T = diag(I₆, E), E = exps(h), h = −½ δ̂ (P5 (5.94) in rotation-vector form, spec §3.10):
         * only the δ rows and columns change, the trace is kept (T orthogonal) */
        const float h0 = -0.5f * t0;
        const float h1 = -0.5f * t1;
        const float h2 = -0.5f * t2;
        float a;
        float b;
        float E[9];
        float Pd[9];
        ekf_exps_coefficients(EKF_SQRTF(h0 * h0 + h1 * h1 + h2 * h2), &a, &b);
        poly_s(1.0f, a, b, h0, h1, h2, E);
        for (i = 0u; i < 6u; ++i) { /* P[0:6, δ] ← P[0:6, δ] Eᵀ */
            const float p0 = P[i][6];
            const float p1 = P[i][7];
            const float p2 = P[i][8];
            for (j = 0u; j < 3u; ++j) {
                P[i][6u + j] = p0 * E[3u * j] + p1 * E[3u * j + 1u] + p2 * E[3u * j + 2u];
            }
        }
        mm3(E, 3u, &P[6][6], N, Pd, 3u, 0); /* P[δ, δ] ← E P_dd Eᵀ */
        mmt3(Pd, 3u, E, 3u, &P[6][6], N, 0);
        for (i = 0u; i < 3u; ++i) {
            for (j = 0u; j < 9u; ++j) {
                if (j < 6u + i) {
                    P[6u + i][j] = P[j][6u + i];
                }
            }
        }
    }
}

int ekf_finalize(ekf_core_t *core, const ekf_params_t *params, int ceiling)
{
    float (*P)[N] = core->P;
    float acc = 0.0f;
    uint32_t i;
    for (i = 0u; i < N; ++i) {
        acc += 0.0f * P[i][i];
    }
    if (!(acc == 0.0f)) {
        return EKF_ERR_NUMERIC; /* a NaN/inf anywhere in P reaches the diagonal at the next F P Fᵀ */
    }
    for (i = 0u; i < N; ++i) {
        if (P[i][i] < params->min_var) {
            P[i][i] = params->min_var;
        } else if (ceiling && P[i][i] > params->max_var) {
            P[i][i] = params->max_var;
        }
    }
    return EKF_OK;
}
