/*
 * init.c — filter initialisation: least-squares multilateration, attitude at rest, P0 (mirrors
 * companion/estimation/init.py) [I].
 *
 * The thesis gives no initial state or P0 ([P6] §6.1). Position: Gauss–Newton on the ranges, started from
 * the linear difference-of-squares solution; covariance σ²(JᵀJ)⁻¹. numpy's lstsq/pinv/cond/svd become one
 * 3×3 symmetric eigen-decomposition (cyclic Jacobi, a bounded number of sweeps, square roots only):
 * lstsq(J, r) = pinv(JᵀJ) Jᵀ r (the minimum-norm solution), cond(JᵀJ) = λmax/λmin, and the anchor-plane
 * normal of the mirror test is the eigenvector of the smallest eigenvalue of the anchors' scatter matrix.
 * float32 differences from the float64 reference (documented in docs/firmware_port.md): eigenvalues below
 * 1e-6 λmax count as zero in the pseudo-inverses, the Gauss–Newton loop stops at a step below 1 µm (the
 * reference at 1 nm, below float32 resolution of a position in metres).
 *
 * Coplanar (or nearly coplanar) anchors (RMS distance from their best-fit plane below COPLANAR_TOL_M): the
 * start is the in-plane least-squares point (the linear solution on the anchors projected into the plane)
 * plus the offset h = √mean(r_i² − d_i²) along the plane normal n (n_z ≥ 0) on the stated prior side
 * (coplanar_side, +1: above the plane); a weak prior row w nᵀ(x − c) = w h (w = σ/coplanar_prior_std_m)
 * keeps JᵀJ regular in the plane, and a fix from the default start that ends on the other side is mirrored
 * back. The z_min mirror test is skipped for such anchors (as in the reference).
 */
#include "ekf.h"
#include "ekf_math.h"

#define PINV_RCOND 1e-6f
#define GN_STOP_STEP_M 1e-6f
#define JACOBI_SWEEPS 12u
/* anchors whose RMS distance from their best-fit plane is below this count as coplanar, m (init.COPLANAR_TOL_M) */
#define COPLANAR_TOL_M 0.05f

/* The anchors' best-fit plane (centroid c, unit normal n) and the weak prior row w nᵀ(x − c) = w h of the
 * coplanar path (w = 0 otherwise); flip ≠ 0: mirror a fix on the side −flip of the plane back to side flip. */
typedef struct {
    float c[3];
    float n[3];
    float w;
    float h;
    float flip;
} plane_prior_t;

static EKF_NOINLINE float plane_offset(const plane_prior_t *pl, const float x[3])
{
    return (x[0] - pl->c[0]) * pl->n[0] + (x[1] - pl->c[1]) * pl->n[1] + (x[2] - pl->c[2]) * pl->n[2];
}

/* out = x − 2 nᵀ(x − c) n: the mirror image of x through the plane (out may alias x) */
static void reflect(const plane_prior_t *pl, const float x[3], float out[3])
{
    const float proj = plane_offset(pl, x);
    uint32_t a;
    for (a = 0u; a < 3u; ++a) {
        out[a] = x[a] - 2.0f * proj * pl->n[a];
    }
}

/* The plane rotation (c, s) of lines p, q of a 3×3 matrix: M[r, p], M[r, q] ← c M[r, p] − s M[r, q],
 * s M[r, p] + c M[r, q] with M[r, k] = m[sr r + sk k] (sr = 3, sk = 1: columns; sr = 1, sk = 3: rows). */
static EKF_NOINLINE void rotate(float m[9], uint32_t sr, uint32_t sk, uint32_t p, uint32_t q, float c, float s)
{
    uint32_t r;
    for (r = 0u; r < 3u; ++r) {
        float *mp = &m[sr * r + sk * p];
        float *mq = &m[sr * r + sk * q];
        const float ap = *mp;
        const float aq = *mq;
        *mp = c * ap - s * aq;
        *mq = s * ap + c * aq;
    }
}

/* Eigen-decomposition of a symmetric 3×3 matrix (row major): A = V diag(w) Vᵀ, eigenvectors as the
 * columns of V. Cyclic Jacobi: each rotation J in the (p, q) plane zeroes a_pq, A ← Jᵀ A J, V ← V J
 * (a bounded number of sweeps; square roots only). */
static void sym3_eigen(const float A[9], float w[3], float V[9])
{
    float a[9];
    uint32_t i;
    uint32_t sweep;
    uint32_t k;
    for (i = 0u; i < 9u; ++i) {
        a[i] = A[i];
        V[i] = (i % 4u == 0u) ? 1.0f : 0.0f;
    }
    for (sweep = 0u; sweep < JACOBI_SWEEPS; ++sweep) {
        for (k = 0u; k < 3u; ++k) {
            const uint32_t p = k == 2u ? 1u : 0u;
            const uint32_t q = k == 0u ? 1u : 2u;
            const float apq = a[3u * p + q];
            float theta;
            float t;
            float c;
            float s;
            if (apq == 0.0f) {
                continue;
            }
            theta = (a[4u * q] - a[4u * p]) / (2.0f * apq);
            t = 1.0f / ((theta >= 0.0f ? theta : -theta) + EKF_SQRTF(theta * theta + 1.0f));
            t = theta < 0.0f ? -t : t; /* tan of the rotation angle (the smaller root) */
            c = 1.0f / EKF_SQRTF(t * t + 1.0f);
            s = t * c;
            rotate(a, 3u, 1u, p, q, c, s); /* columns p, q of A J */
            rotate(V, 3u, 1u, p, q, c, s); /* columns p, q of V J */
            rotate(a, 1u, 3u, p, q, c, s); /* rows p, q of Jᵀ (A J) */
        }
    }
    w[0] = a[0];
    w[1] = a[4];
    w[2] = a[8];
}

/* out = pinv(A) for symmetric A; returns the condition number λmax/λmin (inf when λmin ≤ 0). */
static float sym3_pinv(const float A[9], float out[9])
{
    float w[3];
    float V[9];
    float inv[3];
    float wmax;
    float wmin;
    uint32_t i;
    uint32_t j;
    sym3_eigen(A, w, V);
    wmax = w[0];
    wmin = w[0];
    for (i = 1u; i < 3u; ++i) {
        wmax = w[i] > wmax ? w[i] : wmax;
        wmin = w[i] < wmin ? w[i] : wmin;
    }
    for (i = 0u; i < 3u; ++i) {
        inv[i] = (w[i] > PINV_RCOND * wmax && w[i] > 0.0f) ? 1.0f / w[i] : 0.0f;
    }
    for (i = 0u; i < 9u; ++i) {
        out[i] = 0.0f;
        for (j = 0u; j < 3u; ++j) {
            out[i] += V[3u * (i / 3u) + j] * inv[j] * V[3u * (i % 3u) + j];
        }
    }
    if (!(wmin > 0.0f)) {
        return EKF_INFF;
    }
    return wmax / wmin;
}

/* AᵀA += row rowᵀ, Aᵀb += row · b (one row of a least-squares system). */
static EKF_NOINLINE void accumulate(float AtA[9], float Atb[3], const float row[3], float b)
{
    uint32_t a;
    uint32_t c;
    for (a = 0u; a < 3u; ++a) {
        Atb[a] += row[a] * b;
        for (c = 0u; c < 3u; ++c) {
            AtA[3u * a + c] += row[a] * row[c];
        }
    }
}

static void clear12(float AtA[9], float Atb[3])
{
    uint32_t a;
    for (a = 0u; a < 9u; ++a) {
        AtA[a] = 0.0f;
    }
    Atb[0] = 0.0f;
    Atb[1] = 0.0f;
    Atb[2] = 0.0f;
}

/* out = Pi v (3×3 times 3) */
static void mv3(const float Pi[9], const float v[3], float out[3])
{
    uint32_t a;
    for (a = 0u; a < 3u; ++a) {
        out[a] = Pi[3u * a] * v[0] + Pi[3u * a + 1u] * v[1] + Pi[3u * a + 2u] * v[2];
    }
}

/* JᵀJ and Jᵀ res of the range residuals at x (res_i = r_i − ‖x − p_i‖, J_i = (x − p_i)/‖x − p_i‖);
 * returns Σ res_i². */
static float normal_equations(const float p[][3], const float *r, int32_t n, const plane_prior_t *pl,
                              const float x[3], float JtJ[9], float Jtr[3])
{
    float ss = 0.0f;
    float row[3];
    int32_t i;
    uint32_t a;
    clear12(JtJ, Jtr);
    for (a = 0u; a < 3u; ++a) { /* the prior row (zero unless coplanar); not part of the range residuals */
        row[a] = pl->w * pl->n[a];
    }
    accumulate(JtJ, Jtr, row, pl->w * (pl->h - plane_offset(pl, x)));
    for (i = 0; i < n; ++i) {
        float d[3];
        float dist;
        float res;
        for (a = 0u; a < 3u; ++a) {
            d[a] = x[a] - p[i][a];
        }
        dist = EKF_SQRTF(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        dist = dist > 1e-9f ? dist : 1e-9f;
        res = r[i] - dist;
        ss += res * res;
        for (a = 0u; a < 3u; ++a) {
            d[a] /= dist;
        }
        accumulate(JtJ, Jtr, d, res);
    }
    return ss;
}

/* One multilateration from a start point (the reference's body without the mirror test): Gauss–Newton,
 * step = lstsq(J, res) = pinv(JᵀJ) Jᵀ res, until a step below GN_STOP_STEP_M or max_iterations; then the
 * coplanar side check and σ² (JᵀJ + w² n nᵀ)⁻¹ at the solution (the same normal equations, one more pass). */
static void solve_from(const float p[][3], const float *r, int32_t n, float sigma_m, const plane_prior_t *pl,
                       const float x_start[3], int32_t max_iterations, float max_residual_m,
                       ekf_multilateration_t *out)
{
    float JtJ[9];
    float Jtr[3];
    float Pi[9];
    float step[3];
    float ss;
    float cond;
    float *x = out->pos_W_m;
    int32_t k = 0;
    int done = max_iterations <= 0;
    uint32_t a;
    for (a = 0u; a < 3u; ++a) {
        x[a] = x_start[a];
    }
    for (;;) {
        if (done && plane_offset(pl, x) * pl->flip < 0.0f) { /* stay on the prior side of the plane */
            reflect(pl, x, x);
        }
        ss = normal_equations(p, r, n, pl, x, JtJ, Jtr);
        cond = sym3_pinv(JtJ, Pi);
        if (done) {
            break;
        }
        mv3(Pi, Jtr, step);
        ++k;
        for (a = 0u; a < 3u; ++a) {
            x[a] += step[a];
        }
        done = step[0] * step[0] + step[1] * step[1] + step[2] * step[2] < GN_STOP_STEP_M * GN_STOP_STEP_M ||
               k >= max_iterations;
    }
    out->iterations = k;
    out->residual_rms_m = EKF_SQRTF(ss / (float)n);
    for (a = 0u; a < 9u; ++a) {
        out->cov_m2[a / 3u][a % 3u] = sigma_m * sigma_m * Pi[a]; /* σ² (JᵀJ)⁻¹ */
    }
    out->ok = (uint8_t)(EKF_ISFINITE(cond) && cond < 1e8f && out->residual_rms_m <= max_residual_m &&
                        ekf_all_finite(x, 3u));
}

/* Start point: the linear difference-of-squares solution 2 (p_i − p_0)ᵀ x = |p_i|² − |p_0|² − r_i² + r_0²,
 * least squares (minimum norm). */
static EKF_NOINLINE void linear_solution(const float p[][3], const float *ranges_m, int32_t n, float x[3])
{
    float AtA[9];
    float Atb[3];
    float Pi[9];
    const float n0 = p[0][0] * p[0][0] + p[0][1] * p[0][1] + p[0][2] * p[0][2];
    int32_t i;
    uint32_t a;
    clear12(AtA, Atb);
    for (i = 1; i < n; ++i) {
        float row[3];
        const float bi = p[i][0] * p[i][0] + p[i][1] * p[i][1] + p[i][2] * p[i][2] - n0 -
                         ranges_m[i] * ranges_m[i] + ranges_m[0] * ranges_m[0];
        for (a = 0u; a < 3u; ++a) {
            row[a] = 2.0f * (p[i][a] - p[0][a]);
        }
        accumulate(AtA, Atb, row, bi);
    }
    (void)sym3_pinv(AtA, Pi);
    mv3(Pi, Atb, x);
}

/* The solution lies below z_min: mirror it through the best-fit anchor plane and keep the mirrored solution
 * if it fits as well. */
static void mirror_test(const float p[][3], const float *ranges_m, int32_t n, float sigma_m,
                                     const plane_prior_t *pl, int32_t max_iterations, float max_residual_m,
                                     float z_min_m, const float x_start[3], ekf_multilateration_t *out)
{
    float x[3];
    float rms;
    reflect(pl, out->pos_W_m, x);
    rms = out->residual_rms_m > 1e-3f ? out->residual_rms_m : 1e-3f;
    /* solve the mirrored start into out; if it does not fit as well, solve the original start again (the
     * same deterministic result as before, and no second result struct on the stack) */
    solve_from(p, ranges_m, n, sigma_m, pl, x, max_iterations, max_residual_m, out);
    if (!(out->pos_W_m[2] >= z_min_m && out->residual_rms_m <= rms * 1.5f)) {
        solve_from(p, ranges_m, n, sigma_m, pl, x_start, max_iterations, max_residual_m, out);
    }
}

/* Best-fit plane of the anchors (anchor_plane): centroid, unit normal = eigenvector of the smallest
 * eigenvalue of the scatter matrix (the SVD's last right vector) with n_z ≥ 0; returns that eigenvalue
 * (the squared smallest singular value: RMS distance² · n). */
static float anchor_plane(const float p[][3], int32_t n, plane_prior_t *pl)
{
    float S[9];
    float w[3];
    float V[9];
    float sgn;
    uint32_t kmin = 0u;
    int32_t i;
    uint32_t a;
    clear12(S, pl->c);
    for (i = 0; i < n; ++i) { /* c = mean p_i (S: scratch here) */
        accumulate(S, pl->c, p[i], 1.0f / (float)n);
    }
    clear12(S, w);
    for (i = 0; i < n; ++i) {
        float d[3];
        for (a = 0u; a < 3u; ++a) {
            d[a] = p[i][a] - pl->c[a];
        }
        accumulate(S, w, d, 0.0f);
    }
    sym3_eigen(S, w, V);
    for (a = 1u; a < 3u; ++a) {
        if (w[a] < w[kmin]) {
            kmin = a;
        }
    }
    sgn = V[6u + kmin] >= 0.0f ? 1.0f : -1.0f;
    for (a = 0u; a < 3u; ++a) {
        pl->n[a] = sgn * V[3u * a + kmin];
    }
    return w[kmin];
}

/* Coplanar start (_coplanar_start): the linear solution u on the anchors projected into the plane (relative
 * to c, so u ⊥ n), h = √max(mean(r_i² − ‖q_i − u‖²), 0), x = c + u + side h n; the prior offset pl->h = side h. */
static void coplanar_start(const float p[][3], const float *ranges_m, int32_t n, float side,
                                        plane_prior_t *pl, float x[3])
{
    float q[EKF_MAX_ANCHORS][3];
    float h2 = 0.0f;
    int32_t i;
    uint32_t a;
    for (i = 0; i < n; ++i) {
        const float off = plane_offset(pl, p[i]);
        for (a = 0u; a < 3u; ++a) {
            q[i][a] = p[i][a] - pl->c[a] - off * pl->n[a];
        }
    }
    linear_solution((const float(*)[3])q, ranges_m, n, x);
    for (i = 0; i < n; ++i) {
        float d2 = ranges_m[i] * ranges_m[i];
        for (a = 0u; a < 3u; ++a) {
            d2 -= (q[i][a] - x[a]) * (q[i][a] - x[a]);
        }
        h2 += d2;
    }
    h2 /= (float)n;
    pl->h = side * EKF_SQRTF(h2 > 0.0f ? h2 : 0.0f);
    for (a = 0u; a < 3u; ++a) {
        x[a] += pl->c[a] + pl->h * pl->n[a];
    }
}

int ekf_multilaterate(const float anchors_W_m[][3], const float *ranges_m, int32_t n, float sigma_m,
                      const float *x0_W_m, int32_t max_iterations, float max_residual_m, const float *z_min_m,
                      float coplanar_side, float coplanar_prior_std_m, ekf_multilateration_t *out)
{
    const float(*p)[3] = anchors_W_m;
    const float side = coplanar_side >= 0.0f ? 1.0f : -1.0f;
    plane_prior_t pl;
    float x[3];
    int coplanar;
    int32_t i;
    if (n < 4 || n > EKF_MAX_ANCHORS) {
        return EKF_ERR_ARG;
    }
    for (i = 0; i < n; ++i) {
        if (!ekf_all_finite(p[i], 3u) || !EKF_ISFINITE(ranges_m[i])) {
            return EKF_ERR_ARG;
        }
    }
    coplanar = anchor_plane(p, n, &pl) < (float)n * (COPLANAR_TOL_M * COPLANAR_TOL_M);
    pl.w = coplanar ? sigma_m / coplanar_prior_std_m : 0.0f;
    pl.h = 0.0f;
    pl.flip = 0.0f;
    if (x0_W_m != 0) {
        x[0] = x0_W_m[0];
        x[1] = x0_W_m[1];
        x[2] = x0_W_m[2];
        pl.h = plane_offset(&pl, x);
    } else if (coplanar) {
        coplanar_start(p, ranges_m, n, side, &pl, x);
        pl.flip = coplanar_side;
    } else {
        linear_solution(p, ranges_m, n, x);
    }
    solve_from(p, ranges_m, n, sigma_m, &pl, x, max_iterations, max_residual_m, out);
    if (z_min_m != 0 && out->pos_W_m[2] < *z_min_m && !coplanar) {
        mirror_test(p, ranges_m, n, sigma_m, &pl, max_iterations, max_residual_m, *z_min_m, x, out);
    }
    return EKF_OK;
}

/* (cos(α/2), sin(α/2)) of the angle α = atan2(s, c) ∈ (−π, π] given c = cos α, s = sin α (no atan2). */
static void half_angle(float c, float s, float *ch, float *sh)
{
    if (c >= 0.0f) {
        *ch = EKF_SQRTF(0.5f * (1.0f + c));
        *sh = s / (2.0f * *ch);
    } else {
        *sh = EKF_SQRTF(0.5f * (1.0f - c));
        if (s < 0.0f) {
            *sh = -*sh;
        }
        *ch = s / (2.0f * *sh);
    }
}

int ekf_attitude_from_accel(const float accel_mean_m_s2[3], float yaw_rad, float q[4])
{
    /* At rest f_B = R⁻¹(0, 0, ‖g‖) = ‖g‖(−sin θ, sin φ cos θ, cos φ cos θ) for R = Rz(ψ) Ry(θ) Rx(φ):
     * φ = atan2(f_y, f_z), θ = atan2(−f_x, √(f_y² + f_z²)); the half angles come from the vector directly. */
    const float fx = accel_mean_m_s2[0];
    const float fy = accel_mean_m_s2[1];
    const float fz = accel_mean_m_s2[2];
    const float n1 = EKF_SQRTF(fy * fy + fz * fz);
    const float nf = EKF_SQRTF(fx * fx + fy * fy + fz * fz);
    float cr;
    float sr;
    float cp;
    float sp;
    float cy;
    float sy;
    if (!ekf_all_finite(accel_mean_m_s2, 3u) || !(nf >= 1e-6f) || !EKF_ISFINITE(yaw_rad)) {
        return EKF_ERR_ARG;
    }
    if (n1 > 0.0f) {
        half_angle(fz / n1, fy / n1, &cr, &sr); /* roll */
    } else {
        cr = 1.0f;
        sr = 0.0f;
    }
    half_angle(n1 / nf, -fx / nf, &cp, &sp); /* pitch */
    ekf_sincosf(0.5f * yaw_rad, &sy, &cy);
    /* quat_from_euler_zyx */
    q[0] = cr * cp * cy + sr * sp * sy;
    q[1] = sr * cp * cy - cr * sp * sy;
    q[2] = cr * sp * cy + sr * cp * sy;
    q[3] = cr * cp * sy - sr * sp * cy;
    return EKF_OK;
}

void ekf_initial_state(ekf_core_t *core, const float pos_W_m[3], const float pos_cov_m2[3][3], const float q[4],
                       const ekf_init_params_t *init, const ekf_params_t *params, float tilt_std_rad,
                       const float vel_B_m_s[3], float vel_std_m_s, float yaw_std_rad)
{
    const float floor = init->pos_std_floor_m * init->pos_std_floor_m;
    const float s_t = tilt_std_rad > init->tilt_std_floor_rad ? tilt_std_rad : init->tilt_std_floor_rad;
    const float s_y = yaw_std_rad < 0.0f ? init->yaw_prior_std_rad : yaw_std_rad;
    const float s_v = vel_std_m_s < 0.0f ? init->vel_std_m_s : vel_std_m_s;
    const float var[3] = {s_t * s_t, s_t * s_t, s_y * s_y};
    float (*P)[EKF_STATE_DIM] = core->P;
    float R[9];
    float inv;
    uint32_t i;
    uint32_t j;
    inv = 1.0f / EKF_SQRTF(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    for (i = 0u; i < 4u; ++i) {
        core->q_ref[i] = q[i] * inv;
    }
    ekf_quat_to_rotation(core->q_ref, R);
    for (i = 0u; i < EKF_STATE_DIM; ++i) {
        core->x[i] = i < 3u ? pos_W_m[i] : (i < 6u ? vel_B_m_s[i - 3u] : 0.0f);
        for (j = i; j < EKF_STATE_DIM; ++j) {
            float v = 0.0f;
            if (j < 3u) { /* position block: symmetrised */
                v = 0.5f * (pos_cov_m2[i][j] + pos_cov_m2[j][i]);
            } else if (i >= 3u && j < 6u) {
                v = i == j ? s_v * s_v : 0.0f;
            } else if (i >= 6u) { /* Var δ = R̂ᵀ diag(σ_t², σ_t², σ_ψ²) R̂ (world-axes attitude prior) */
                const uint32_t a = i - 6u;
                const uint32_t b = j - 6u;
                v = R[a] * var[0] * R[b] + R[3u + a] * var[1] * R[3u + b] + R[6u + a] * var[2] * R[6u + b];
            }
            if (i == j) {
                v = (i < 3u && v < floor) ? floor : v; /* position diagonal floored */
                v = v < params->min_var ? params->min_var : v;
            }
            P[i][j] = v;
            P[j][i] = v;
        }
    }
}

/* The anchor-bias block after ekf_initial_state (anchor_bias.augment_fix): the kept block (core->n_bias > 0)
 * or the prior b = 0, Σ_b = σ_b² I; Cov(ξ, b) = 0 except the position rows, which carry the fix's dependence
 * on the biases: e_x = −G e_b, G = (JᵀJ)⁻¹Jᵀ over the anchors used, J's rows the unit vectors u_iᵀ at x̂. */
void ekf_augment_fix(ekf_core_t *core, const ekf_params_t *params, const float anchors_W_m[][3], int32_t n_anchors,
                     const int32_t *used, int32_t n_used)
{
    float (*P)[EKF_STATE_DIM] = core->P;
    float U[EKF_MAX_ANCHORS][3];
    float JtJ[9];
    float Ji[9];
    float G[3][EKF_MAX_ANCHORS];
    float GS[3][EKF_MAX_ANCHORS];
    float det;
    float tr;
    int32_t a;
    int32_t c;
    int32_t k;
    uint32_t i;
    uint32_t j;
    if (core->n_bias != n_anchors) { /* a new filter: the prior */
        const float v = params->anchor_bias_std_m * params->anchor_bias_std_m;
        for (a = 0; a < EKF_MAX_ANCHORS; ++a) {
            core->b[a] = 0.0f;
            for (c = 0; c < EKF_MAX_ANCHORS; ++c) {
                core->Pbb[a][c] = (a == c && a < n_anchors) ? v : 0.0f;
            }
        }
        core->n_bias = n_anchors;
    }
    for (i = 0u; i < EKF_STATE_DIM; ++i) {
        for (a = 0; a < EKF_MAX_ANCHORS; ++a) {
            core->Pxb[i][a] = 0.0f;
        }
    }
    if (n_used < 3) {
        return;
    }
    for (k = 0; k < n_used; ++k) {
        const float *p = anchors_W_m[used[k]];
        const float dx = core->x[0] - p[0];
        const float dy = core->x[1] - p[1];
        const float dz = core->x[2] - p[2];
        const float d = EKF_SQRTF(dx * dx + dy * dy + dz * dz);
        const float inv = d > 0.0f ? 1.0f / d : 0.0f;
        U[k][0] = dx * inv;
        U[k][1] = dy * inv;
        U[k][2] = dz * inv;
    }
    for (i = 0u; i < 3u; ++i) {
        for (j = 0u; j < 3u; ++j) {
            float v = 0.0f;
            for (k = 0; k < n_used; ++k) {
                v += U[k][i] * U[k][j];
            }
            JtJ[3u * i + j] = v;
        }
    }
    /* (JᵀJ)⁻¹ by the adjugate; an ill-conditioned geometry keeps the uncorrelated start (as the reference) */
    Ji[0] = JtJ[4] * JtJ[8] - JtJ[5] * JtJ[7];
    Ji[1] = JtJ[2] * JtJ[7] - JtJ[1] * JtJ[8];
    Ji[2] = JtJ[1] * JtJ[5] - JtJ[2] * JtJ[4];
    Ji[3] = JtJ[5] * JtJ[6] - JtJ[3] * JtJ[8];
    Ji[4] = JtJ[0] * JtJ[8] - JtJ[2] * JtJ[6];
    Ji[5] = JtJ[2] * JtJ[3] - JtJ[0] * JtJ[5];
    Ji[6] = JtJ[3] * JtJ[7] - JtJ[4] * JtJ[6];
    Ji[7] = JtJ[1] * JtJ[6] - JtJ[0] * JtJ[7];
    Ji[8] = JtJ[0] * JtJ[4] - JtJ[1] * JtJ[3];
    det = JtJ[0] * Ji[0] + JtJ[1] * Ji[3] + JtJ[2] * Ji[6];
    tr = JtJ[0] + JtJ[4] + JtJ[8];
    if (!(det > 1e-6f * tr * tr * tr) || !EKF_ISFINITE(det)) {
        return;
    }
    for (i = 0u; i < 3u; ++i) { /* G = (JᵀJ)⁻¹ Jᵀ on the used anchors' columns, 0 elsewhere */
        for (a = 0; a < EKF_MAX_ANCHORS; ++a) {
            G[i][a] = 0.0f;
        }
        for (k = 0; k < n_used; ++k) {
            G[i][used[k]] = (Ji[3u * i] * U[k][0] + Ji[3u * i + 1u] * U[k][1] + Ji[3u * i + 2u] * U[k][2]) / det;
        }
    }
    for (i = 0u; i < 3u; ++i) { /* GS = G Σ_b; Cov(e_x, e_b) = −GS */
        for (a = 0; a < n_anchors; ++a) {
            float v = 0.0f;
            for (c = 0; c < n_anchors; ++c) {
                v += G[i][c] * core->Pbb[c][a];
            }
            GS[i][a] = v;
            core->Pxb[i][a] = -v;
        }
    }
    for (i = 0u; i < 3u; ++i) { /* Cov(e_x) += G Σ_b Gᵀ (upper triangle and its mirror) */
        for (j = i; j < 3u; ++j) {
            float v = 0.0f;
            for (a = 0; a < n_anchors; ++a) {
                v += GS[i][a] * G[j][a];
            }
            P[i][j] += v;
            P[j][i] = P[i][j];
        }
    }
}
