/*
 * ekf_port_cortex_m4.c — example MCU glue for an STM32F4-class Cortex-M4F (not part of the estimator object
 * the budget measures): one static estimator instance in the zero-wait-state CCM data RAM, the calls the
 * IMU/UWB/ESC drivers make, and on-target cycle measurement with the DWT cycle counter (the ground truth the
 * host instruction counts of docs/firmware_port.md only estimate).
 *
 * Integration: call ekf_port_init() once, ekf_port_on_esc/on_range from the ESC-telemetry and UWB drivers
 * (they only queue), ekf_port_on_imu() from the 1 kHz IMU task (it runs the filter tick). Nothing here is
 * reentrant: call all of it from one task, or guard it with the RTOS's mutex. Time stamps are the
 * microsecond clock of the flight controller, as int64.
 */
#include <stdint.h>

#include "ekf.h"

#if defined(__GNUC__)
#define EKF_CCM __attribute__((section(".ccmram")))
#else
#define EKF_CCM
#endif

/* Cortex-M debug registers (ARMv7-M ARM, C1.6 and C1.8) */
#define DEMCR (*(volatile uint32_t *)0xE000EDFCu)
#define DWT_CTRL (*(volatile uint32_t *)0xE0001000u)
#define DWT_CYCCNT (*(volatile uint32_t *)0xE0001004u)
#define DEMCR_TRCENA (1u << 24)
#define DWT_CTRL_CYCCNTENA 1u

static EKF_CCM ekf_t g_ekf;

typedef struct {
    uint32_t last;
    uint32_t max;
    uint64_t sum;
    uint32_t n;
} ekf_port_cycles_t;

static ekf_port_cycles_t g_tick_cycles;

int ekf_port_init(const ekf_config_t *cfg);
void ekf_port_on_esc(int64_t t_us, const float omega_rad_s[4]);
int ekf_port_on_range(int64_t t_us, int32_t anchor, float range_m);
int ekf_port_on_imu(int64_t t_us, const float gyro_rad_s[3], const float accel_m_s2[3]);
const ekf_t *ekf_port_instance(void);
void ekf_port_tick_cycles(uint32_t *last, uint32_t *max, uint32_t *mean);

int ekf_port_init(const ekf_config_t *cfg)
{
    ekf_config_t defaults;
    DEMCR |= DEMCR_TRCENA;
    DWT_CYCCNT = 0u;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;
    if (cfg == 0) {
        ekf_config_default(&defaults);
        cfg = &defaults;
    }
    return ekf_init(&g_ekf, cfg);
}

void ekf_port_on_esc(int64_t t_us, const float omega_rad_s[4])
{
    (void)ekf_push_esc(&g_ekf, t_us, omega_rad_s, 4);
}

int ekf_port_on_range(int64_t t_us, int32_t anchor, float range_m)
{
    return ekf_push_range(&g_ekf, t_us, anchor, range_m, 0.0f); /* 0: the configured Var(η_uwb) */
}

int ekf_port_on_imu(int64_t t_us, const float gyro_rad_s[3], const float accel_m_s2[3])
{
    const uint32_t c0 = DWT_CYCCNT;
    const int used = ekf_push_imu(&g_ekf, t_us, gyro_rad_s, accel_m_s2);
    const uint32_t dc = DWT_CYCCNT - c0;
    g_tick_cycles.last = dc;
    g_tick_cycles.max = dc > g_tick_cycles.max ? dc : g_tick_cycles.max;
    g_tick_cycles.sum += dc;
    g_tick_cycles.n += 1u;
    return used;
}

const ekf_t *ekf_port_instance(void)
{
    return &g_ekf;
}

void ekf_port_tick_cycles(uint32_t *last, uint32_t *max, uint32_t *mean)
{
    *last = g_tick_cycles.last;
    *max = g_tick_cycles.max;
    *mean = g_tick_cycles.n ? (uint32_t)(g_tick_cycles.sum / g_tick_cycles.n) : 0u;
}
