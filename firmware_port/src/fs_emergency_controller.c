/*
 * fs_emergency_controller.c — the [P4] §4.2 emergency controller (mirrors
 * companion/failsafe/emergency_controller.py): (4.24) on both axes on the onboard estimate, the desired
 * angles clipped to the angle limit, r_c = 0, and the collective (4.30) c = g / (cos θ̂ cos φ̂) (crash
 * landing: g − descent acceleration, tilt-compensated unless disabled), clamped to max_collective_m_s2.
 */
#include "fs_internal.h"

static float fs_clip(float x, float lim)
{
    return x > lim ? lim : (x < -lim ? -lim : x);
}

void fs_emergency_command(const fs_lateral_estimate_t *est, const fs_emergency_params_t *params,
                          int32_t descend, fs_rate_thrust_command_t *out)
{
    const float g = params->gravity_m_s2;
    const float zeta = params->zeta;
    const float wn = params->omega_n_rad_s;
    const float lim = params->angle_limit_rad;
    float pitch_des = fs_clip(-wn * est->velocity_x_m_s / (2.0f * zeta * g), lim); /* (4.24), limited */
    float roll_des = fs_clip(wn * est->velocity_y_m_s / (2.0f * zeta * g), lim);   /* roll axis, sign flip */
    float s;
    float c_pitch;
    float c_roll;
    float tilt;
    float base;
    float c;
    fs_sincosf(est->pitch_rad, &s, &c_pitch);
    fs_sincosf(est->roll_rad, &s, &c_roll);
    tilt = c_pitch * c_roll;
    base = descend ? g - params->descent_accel_m_s2 : g;
    if (descend && !params->tilt_compensate_descent) {
        c = base;
    } else {
        c = base / (tilt > 1e-3f ? tilt : 1e-3f); /* (4.30) */
    }
    if (c > params->max_collective_m_s2) {
        c = params->max_collective_m_s2;
    }
    out->body_rate_rad_s[0] = -2.0f * zeta * wn * (est->roll_rad - roll_des);
    out->body_rate_rad_s[1] = -2.0f * zeta * wn * (est->pitch_rad - pitch_des);
    out->body_rate_rad_s[2] = 0.0f;
    out->collective_m_s2 = c;
    out->roll_des_rad = roll_des;
    out->pitch_des_rad = pitch_des;
}
