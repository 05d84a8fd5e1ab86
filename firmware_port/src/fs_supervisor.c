/*
 * fs_supervisor.c — the switching logic of the failsafe supervisor (mirrors
 * companion/failsafe/supervisor.py `step`): the [P4] §4.3 state machine plus the [P3] propeller-loss
 * branch as an ordered table (fs_transitions, generated from supervisor.TRANSITIONS: sources, target,
 * timed) whose guards are the switch below; first matching row wins, then the rows are evaluated again
 * (bounded by the row count), timed rows enter their target at the deadline. Pure: no clock, no I/O.
 * Rows 15-18 (beyond the thesis): a late companion (inputs_late) is not a lost sensor: DEGRADED keeps normal
 * control, hands back to NORMAL after late_recover_s on time (state.on_time_since_s, the hysteresis) and lands
 * under normal control after late_max_s; rows 5, 6, 9 and 10 do not act while the inputs are late.
 */
#include "fs_internal.h"

#define FS_BIT(mode) (1u << (uint32_t)(mode))

typedef struct {
    const fs_supervisor_state_t *state;
    const fs_supervisor_inputs_t *inputs;
    float now_s;
    const fs_supervisor_params_t *params;
} fs_ctx_t;

static int32_t fs_cause(const fs_ctx_t *c)
{
    if (!c->inputs->positioning_ok) {
        return FS_REASON_POSITIONING_LOST;
    }
    if (c->now_s - c->inputs->last_ground_command_s > c->params->command_timeout_s) {
        return FS_REASON_COMMAND_STREAM_LOST;
    }
    return FS_REASON_NONE;
}

static int32_t fs_data_lost(const fs_ctx_t *c, int32_t cause)
{
    return c->now_s - c->inputs->last_data_s > c->params->data_timeout_s && cause == FS_REASON_NONE;
}

/* The entry gate ([P4] §4.3), strict inequalities: FS_REASON_NONE when it passes. */
static int32_t fs_gate_failure(const fs_ctx_t *c)
{
    const fs_supervisor_inputs_t *i = c->inputs;
    const float roll = i->roll_rad < 0.0f ? -i->roll_rad : i->roll_rad;
    const float pitch = i->pitch_rad < 0.0f ? -i->pitch_rad : i->pitch_rad;
    const float worst = roll > pitch ? roll : pitch;
    if (!(c->now_s - i->last_update_s < c->params->gate_max_update_age_s)) {
        return FS_REASON_GATE_UPDATE_TOO_OLD;
    }
    if (!(worst < c->params->gate_max_angle_rad)) {
        return FS_REASON_GATE_ANGLE;
    }
    if (!(i->speed_m_s < c->params->gate_max_speed_m_s)) {
        return FS_REASON_GATE_SPEED;
    }
    return FS_REASON_NONE;
}

static int32_t fs_feasible(const fs_ctx_t *c)
{
    int32_t k;
    int32_t n = c->params->n_relaxed_hover_cases;
    n = n < FS_RELAXED_CASES_MAX ? n : FS_RELAXED_CASES_MAX;
    for (k = 0; k < n; ++k) {
        if (c->params->relaxed_hover_cases[k] == c->inputs->failed_propellers) {
            return 1;
        }
    }
    return 0;
}

/* The guard of row (1-based): the reason, or FS_REASON_NONE. */
static int32_t fs_guard(int32_t row, const fs_ctx_t *c)
{
    const fs_supervisor_inputs_t *i = c->inputs;
    const int32_t air = i->airborne != 0u;
    const int32_t late = i->inputs_late != 0u;
    const int32_t prop_lost = i->failed_propellers != 0u && i->failed_propellers != c->state->failed_propellers;
    const int32_t cause = fs_cause(c);
    const int32_t timed_out = c->now_s >= c->state->deadline_s;
    switch (row) {
    case 1:
        return air && prop_lost && i->positioning_ok && fs_feasible(c) ? FS_REASON_PROPELLER_LOST : FS_REASON_NONE;
    case 2:
        return air && prop_lost && fs_feasible(c) ? FS_REASON_PROPELLER_LOST : FS_REASON_NONE;
    case 3:
        return air && prop_lost && !fs_feasible(c) ? FS_REASON_RELAXED_HOVER_INFEASIBLE : FS_REASON_NONE;
    case 4:
        return cause == FS_REASON_NONE ? FS_REASON_CAUSE_CLEARED : FS_REASON_NONE;
    case 5:
        return air && !late && cause != FS_REASON_NONE && fs_gate_failure(c) == FS_REASON_NONE ? cause
                                                                                              : FS_REASON_NONE;
    case 6:
        return air && !late && cause != FS_REASON_NONE ? fs_gate_failure(c) : FS_REASON_NONE;
    case 7:
        return timed_out ? FS_REASON_HOVER_TIMEOUT : FS_REASON_NONE;
    case 8:
    case 12:
        return timed_out ? FS_REASON_DESCENT_COMPLETE : FS_REASON_NONE;
    case 9:
        return air && !late && fs_data_lost(c, cause) ? FS_REASON_DATA_CHANNEL_LOST : FS_REASON_NONE;
    case 10:
        return !fs_data_lost(c, cause) && cause == FS_REASON_NONE && !late ? FS_REASON_DATA_CHANNEL_RESTORED
                                                                          : FS_REASON_NONE;
    case 11:
        return cause;
    case 13:
        return !air ? FS_REASON_LANDED : FS_REASON_NONE;
    case 14:
        return !air && !i->armed ? FS_REASON_RESET : FS_REASON_NONE;
    case 15:
        return air && late ? FS_REASON_INPUTS_LATE : FS_REASON_NONE;
    case 16:
        return !air ? FS_REASON_LANDED : FS_REASON_NONE;
    case 17: /* on time for late_recover_s (-inf while late: never) */
        return c->now_s - c->state->on_time_since_s >= c->params->late_recover_s - 1e-9f ? FS_REASON_INPUTS_ON_TIME
                                                                                        : FS_REASON_NONE;
    case 18:
        return timed_out ? FS_REASON_INPUTS_LATE_TOO_LONG : FS_REASON_NONE;
    default:
        return FS_REASON_NONE;
    }
}

/* sqrt(2h/a) ([P4] §4.3); 0 for h <= 0. */
static float fs_descent_time_s(float height_m, const fs_supervisor_params_t *params)
{
    const float h = height_m > 0.0f ? height_m : 0.0f;
    return FS_SQRTF(2.0f * h / params->descent_accel_m_s2);
}

void fs_supervisor_initial_state(fs_supervisor_state_t *state, float now_s)
{
    state->mode = FS_MODE_NORMAL;
    state->entered_s = now_s;
    state->deadline_s = FS_INFF;
    state->reason = FS_REASON_NONE;
    state->failed_propellers = 0u;
    state->descent_height_m = 0.0f;
    state->on_time_since_s = FS_INFF;
}

void fs_supervisor_step(fs_supervisor_state_t *state, const fs_supervisor_inputs_t *inputs, float now_s,
                        const fs_supervisor_params_t *params, fs_supervisor_actions_t *actions)
{
    fs_supervisor_params_t defaults;
    fs_ctx_t ctx;
    int32_t pass;
    int32_t n_events = 0;
    int32_t mode;
    if (!params) {
        fs_supervisor_params_default(&defaults);
        params = &defaults;
    }
    ctx.state = state;
    ctx.inputs = inputs;
    ctx.now_s = now_s;
    ctx.params = params;
    if (state->mode == FS_MODE_DEGRADED) { /* the hysteresis timer: since when the inputs have been on time */
        if (inputs->inputs_late) {
            state->on_time_since_s = FS_INFF;
        } else if (state->on_time_since_s == FS_INFF) {
            state->on_time_since_s = now_s;
        }
    }
    for (pass = 0; pass < FS_ROW_COUNT; ++pass) { /* bounded cascade */
        const fs_transition_t *t = 0;
        int32_t reason = FS_REASON_NONE;
        int32_t row;
        float at;
        for (row = 0; row < FS_ROW_COUNT; ++row) {
            if (fs_transitions[row].sources & FS_BIT(state->mode)) {
                reason = fs_guard(row + 1, &ctx);
                if (reason != FS_REASON_NONE) {
                    t = &fs_transitions[row];
                    break;
                }
            }
        }
        if (!t) {
            break;
        }
        at = t->timed ? state->deadline_s : now_s;
        actions->events[n_events].time_s = at;
        actions->events[n_events].from_mode = state->mode;
        actions->events[n_events].to_mode = t->target;
        actions->events[n_events].reason = reason;
        actions->events[n_events].row = row + 1;
        ++n_events;
        if (reason == FS_REASON_PROPELLER_LOST || reason == FS_REASON_RELAXED_HOVER_INFEASIBLE) {
            state->failed_propellers = inputs->failed_propellers;
        }
        if (t->target == FS_MODE_NORMAL) {
            state->failed_propellers = 0u;
        }
        state->deadline_s = FS_INFF;
        state->on_time_since_s = FS_INFF;
        if (t->target == FS_MODE_EMERGENCY_HOVER) {
            state->deadline_s = at + params->emergency_hover_s;
        } else if (t->target == FS_MODE_DEGRADED) {
            state->deadline_s = at + params->late_max_s;
        } else if (t->target == FS_MODE_CRASH_LANDING || t->target == FS_MODE_RELAXED_LANDING) {
            state->descent_height_m = inputs->height_m; /* the last measured height ([P4] §4.3) */
            state->deadline_s = at + fs_descent_time_s(state->descent_height_m, params);
        }
        state->mode = t->target;
        state->entered_s = at;
        state->reason = reason;
    }
    mode = state->mode;
    actions->mode = mode;
    actions->controller = fs_mode_controller[mode];
    actions->motors_off = (FS_MOTORS_OFF_MODES & FS_BIT(mode)) != 0u;
    actions->descent_accel_m_s2 = (FS_DESCENT_MODES & FS_BIT(mode)) ? params->descent_accel_m_s2 : 0.0f;
    actions->failed_propellers = state->failed_propellers;
    actions->time_left_s = state->deadline_s - now_s > 0.0f ? state->deadline_s - now_s : 0.0f;
    actions->n_events = n_events;
}

void fs_tick(fs_lateral_estimator_t *est, const float gyro_rad_s[3], const float model_accel_rad_s2[2],
             float collective_m_s2, fs_supervisor_state_t *state, fs_supervisor_inputs_t *inputs, float now_s,
             const fs_supervisor_params_t *sup_params, const fs_emergency_params_t *em_params,
             fs_supervisor_actions_t *actions, fs_rate_thrust_command_t *cmd)
{
    fs_lateral_estimate_t e;
    fs_lateral_estimator_propagate(est, gyro_rad_s, model_accel_rad_s2, collective_m_s2, &e);
    inputs->roll_rad = e.roll_rad;
    inputs->pitch_rad = e.pitch_rad;
    inputs->speed_m_s = FS_SQRTF(e.velocity_x_m_s * e.velocity_x_m_s + e.velocity_y_m_s * e.velocity_y_m_s);
    fs_supervisor_step(state, inputs, now_s, sup_params, actions);
    fs_emergency_command(&e, em_params, state->mode == FS_MODE_CRASH_LANDING, cmd);
}
