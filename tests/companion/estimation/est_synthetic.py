"""Small synthetic flights in the documented `.npz` flight-log format, for the estimator tests.

An independent writer of docs/flightlog.md (the companion reader is tested against it) and a truth model
that is exactly the estimator's: point mass with thrust and the P6 drag model (6.1)/(6.5), equal rotor
speeds θ̇ = √(f/4κ), attitude from differential flatness (thrust direction + yaw), 1 kHz IMU with the thesis
noise variances per sample, 200 Hz round-robin UWB with σ = 0.025 m (docs/estimation.md). The vehicle starts on the
ground (slightly tilted), spools up, takes off with a quintic climb, then hovers with small smooth
"corrective" motions or flies the fast 4 × 3 m rectangle with quintic rest-to-rest edges.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

G = 9.81
ANCHORS = np.array([(-4.0, -3.0, 0.0), (4.0, -3.0, 0.0), (0.0, 4.0, 0.0), (-4.0, 3.0, 1.7), (4.0, 3.0, 1.7)])
MASS, KAPPA, KPERP, KPAR = 0.56, 6.41e-6, -0.00011, -0.00023


@dataclass
class SynthConfig:
    kind: str = "hover"                       # "hover" or "rectangle"
    duration_s: float = 40.0
    seed: int = 1
    yaw_rad: float = 0.0
    ground_tilt_rad: tuple[float, float] = (np.radians(1.0), np.radians(-0.5))   # roll, pitch on the ground
    rest_s: float = 2.0                       # idle on the ground
    spool_s: float = 1.0                      # rotor spool-up on the ground
    climb_s: float = 3.0
    hover_pos_m: tuple[float, float, float] = (0.0, 0.0, 1.5)
    wiggle_m: float = 0.08                    # amplitude of the corrective motions in hover
    laps: int = 2
    imu_rate_hz: int = 1000
    uwb_rate_hz: int = 200
    gyro_var: tuple[float, float, float] = (0.01, 0.01, 0.25)
    accel_var: tuple[float, float, float] = (9.0, 9.0, 81.0)
    uwb_sigma_m: float = 0.025
    anchor_bias_m: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    dropouts: list[tuple[float, float, tuple[int, ...]]] = field(default_factory=list)   # (t0, t1, anchors)
    # (t0, t1, size_m, kind)
    outliers: list[tuple[float, float, float, int]] = field(default_factory=list)


def _quintic(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.clip(s, 0.0, 1.0)
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4,
            60 * s - 180 * s**2 + 120 * s**3)


def _trajectory(cfg: SynthConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration (N, 3) of the centre of mass."""
    p = np.zeros((t.size, 3))
    v = np.zeros_like(p)
    a = np.zeros_like(p)
    t_to = cfg.rest_s + cfg.spool_s
    hx, hy, hz = cfg.hover_pos_m
    if cfg.kind == "rectangle":
        hx, hy = -2.0, -1.5                  # corner of the 4 x 3 m rectangle
    p[:, 0], p[:, 1] = hx, hy
    s, ds, dds = _quintic((t - t_to) / cfg.climb_s)
    p[:, 2] = hz * s
    v[:, 2] = hz * ds / cfg.climb_s
    a[:, 2] = hz * dds / cfg.climb_s**2
    t_h = t_to + cfg.climb_s + 1.0
    fly = t >= t_h
    tt = t[fly] - t_h
    if cfg.kind == "hover":
        rng = np.random.default_rng(cfg.seed + 1000)
        for axis in range(3):
            for _ in range(3):
                f = rng.uniform(0.05, 0.4)
                ph = rng.uniform(0, 2 * np.pi)
                amp = cfg.wiggle_m * (0.5 if axis == 2 else 1.0) / 3.0
                w = 2 * np.pi * f
                ramp = np.clip(tt / 2.0, 0, 1)   # fade in (value only; the jump is 0 at tt = 0 anyway)
                p[fly, axis] += amp * ramp * (np.sin(w * tt + ph) - np.sin(ph))
                v[fly, axis] += amp * ramp * w * np.cos(w * tt + ph)
                a[fly, axis] += -amp * ramp * w * w * np.sin(w * tt + ph)
    elif cfg.kind == "rectangle":
        corners = np.array([(-2.0, -1.5), (2.0, -1.5), (2.0, 1.5), (-2.0, 1.5)])
        durations = [2.2, 1.9, 2.2, 1.9]
        t_edge = 0.0
        for _ in range(cfg.laps):
            for k in range(4):
                c0, c1 = corners[k], corners[(k + 1) % 4]
                T = durations[k]
                on = (tt >= t_edge) & (tt < t_edge + T)
                s, ds, dds = _quintic((tt[on] - t_edge) / T)
                idx = np.flatnonzero(fly)[on]
                p[idx, 0:2] = c0 + np.outer(s, c1 - c0)
                v[idx, 0:2] = np.outer(ds / T, c1 - c0)
                a[idx, 0:2] = np.outer(dds / T**2, c1 - c0)
                t_edge += T
        after = fly.copy()
        after[fly] = tt >= t_edge
        p[after, 0:2] = corners[0]
    return p, v, a


def _rot_from_z_yaw(z: np.ndarray, yaw: float) -> np.ndarray:
    xc = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    y = np.cross(z, xc)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)          # columns x_B, y_B, z_B


def _quat_from_R(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    q[q[:, 0] < 0] *= -1
    return q


def _rotvec_between(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(np.einsum("nji,njk->nik", Ra, Rb)).as_rotvec()


def simulate(cfg: SynthConfig) -> dict[str, np.ndarray | dict]:
    """All arrays of a flight log (plus 'meta')."""
    rng = np.random.default_rng(cfg.seed)
    dt = 1.0 / cfg.imu_rate_hz
    n = int(round(cfg.duration_s * cfg.imu_rate_hz)) + 1
    t_us = (np.arange(n) * int(round(1e6 * dt))).astype(np.int64)
    t = t_us * 1e-6
    p, v, a = _trajectory(cfg, t)
    t_to = cfg.rest_s + cfg.spool_s
    ground = t < t_to
    # attitude and thrust by fixed-point iteration on m a = R (f e3 + K θΣ Rᵀ v) + m g
    F_W = MASS * (a - np.array([0.0, 0.0, -G]))
    z = F_W / np.linalg.norm(F_W, axis=1, keepdims=True)
    K = np.array([KPERP, KPERP, KPAR])
    for _ in range(8):
        R = _rot_from_z_yaw(z, cfg.yaw_rad)
        f = np.einsum("ni,ni->n", z, F_W)
        theta_sum = 4.0 * np.sqrt(np.maximum(f, 0.0) / (4 * KAPPA))
        fa_B = K * np.einsum("nji,nj->ni", R, v) * theta_sum[:, None]
        fa_perp_W = np.einsum("nij,nj->ni", R[:, :, 0:2], fa_B[:, 0:2])
        zz = F_W - fa_perp_W
        z = zz / np.linalg.norm(zz, axis=1, keepdims=True)
    R = _rot_from_z_yaw(z, cfg.yaw_rad)
    fa_B = K * np.einsum("nji,nj->ni", R, v) * theta_sum[:, None]
    f = np.einsum("nji,nj->ni", R, F_W)[:, 2] - fa_B[:, 2]
    # ground: tilted, at rest on the floor, rotors idle then spooling up
    # the ground tilt settles out during the spool-up, so that the vehicle is level at lift-off
    roll, pitch = cfg.ground_tilt_rad
    from scipy.spatial.transform import Rotation
    settle, _, _ = _quintic((t[ground] - cfg.rest_s) / cfg.spool_s)
    eul = np.column_stack([np.full(settle.size, cfg.yaw_rad), pitch * (1 - settle), roll * (1 - settle)])
    R_ground = Rotation.from_euler("ZYX", eul).as_matrix()
    R[ground] = R_ground
    hover_speed = np.sqrt(MASS * G / (4 * KAPPA))
    spool = np.clip((t - cfg.rest_s) / cfg.spool_s, 0.0, 1.0)
    omega_ground = np.where(t < cfg.rest_s, 0.0, hover_speed * np.sqrt(0.95 * spool))
    rotor = np.sqrt(np.maximum(f, 0.0) / (4 * KAPPA))
    rotor[ground] = omega_ground[ground]
    # specific force (body): flight = (f e3 + fa)/m; ground = Rᵀ (0, 0, g) (the floor carries the weight)
    spec = (fa_B + np.column_stack([np.zeros(n), np.zeros(n), f])) / MASS
    spec[ground] = np.einsum("nji,j->ni", R_ground, np.array([0.0, 0.0, G]))
    # gyro: rate over [t_{k−1}, t_k]
    omega = np.zeros((n, 3))
    omega[1:] = _rotvec_between(R[:-1], R[1:]) / dt
    gyro = omega + rng.normal(size=(n, 3)) * np.sqrt(cfg.gyro_var)
    accel = spec + rng.normal(size=(n, 3)) * np.sqrt(cfg.accel_var)
    q = _quat_from_R(R)
    # truth at 200 Hz
    step = cfg.imu_rate_hz // 200
    ti = np.arange(0, n, step)
    acc_W = a.copy()
    acc_W[ground] = 0.0
    # UWB round robin
    upd = cfg.imu_rate_hz // cfg.uwb_rate_hz
    ui = np.arange(upd, n, upd)
    anchor = (np.arange(ui.size) % len(ANCHORS)).astype(np.int16)
    true_r = np.linalg.norm(p[ui] - ANCHORS[anchor], axis=1)
    rng_m = true_r + rng.normal(size=ui.size) * cfg.uwb_sigma_m + np.asarray(cfg.anchor_bias_m)[anchor]
    kind = np.zeros(ui.size, dtype=np.int8)
    keep = np.ones(ui.size, dtype=bool)
    tu = t[ui]
    for t0, t1, anchors in cfg.dropouts:
        keep &= ~((tu >= t0) & (tu < t1) & np.isin(anchor, anchors))
    for t0, t1, size, k in cfg.outliers:
        sel = (tu >= t0) & (tu < t1) & (np.arange(ui.size) % 2 == 0)
        rng_m[sel] += size * rng.choice([-1.0, 1.0], size=int(sel.sum())) if k != 3 else size
        kind[sel] = k
    ui, anchor, true_r, rng_m, kind = ui[keep], anchor[keep], true_r[keep], rng_m[keep], kind[keep]
    meta = {
        "format": "uwb-flightlog", "version": 1, "scenario": f"synthetic-{cfg.kind}", "seed": cfg.seed,
        "vehicle": {"name": "p6", "mass_kg": MASS, "kappa_f_N_s2": KAPPA, "kappa_perp": KPERP,
                    "kappa_par": KPAR,
                    "rotor_positions_m": [[0.17, 0, 0], [0, 0.17, 0], [-0.17, 0, 0], [0, -0.17, 0]],
                    "rotor_spin": [-1, 1, -1, 1]},
        "imu": {"rate_hz": cfg.imu_rate_hz, "gyro_var_rad2_s2": list(cfg.gyro_var),
                "accel_var_m2_s4": list(cfg.accel_var)},
        "uwb": {"rate_hz": cfg.uwb_rate_hz, "sigma_m": cfg.uwb_sigma_m,
                "anchor_ids": list(range(len(ANCHORS)))},
        "events": [{"t_us": int(t_to * 1e6), "kind": "takeoff", "detail": "synthetic"}],
        "stats": {},
    }
    return {
        "meta": meta,
        "imu_t_us": t_us, "imu_gyro_rad_s": gyro, "imu_accel_m_s2": accel,
        "esc_t_us": t_us, "esc_omega_rad_s": np.repeat(rotor[:, None], 4, axis=1),
        "motor_cmd_rad_s": np.repeat(rotor[:, None], 4, axis=1),
        "truth_t_us": t_us[ti], "truth_pos_m": p[ti], "truth_vel_m_s": v[ti], "truth_quat_wxyz": q[ti],
        "truth_omega_rad_s": omega[ti], "truth_acc_m_s2": acc_W[ti],
        "uwb_t_us": t_us[ui], "uwb_anchor": anchor, "uwb_range_m": rng_m, "uwb_true_range_m": true_r,
        "uwb_kind": kind, "anchors_pos_m": ANCHORS.copy(),
        "setpoint_t_us": t_us[ti], "setpoint_pos_m": p[ti], "setpoint_vel_m_s": v[ti],
        "setpoint_acc_m_s2": a[ti],
    }


def write_flightlog(path: Path, data: dict) -> Path:
    """Write `simulate`'s output as a documented `.npz` flight log."""
    arrays = {k: v for k, v in data.items() if k != "meta"}
    meta = np.frombuffer(json.dumps(data["meta"]).encode("utf-8"), dtype=np.uint8)
    np.savez(path, meta_json=meta, **arrays)
    return Path(path)


def make_log(path: Path, **kwargs) -> Path:
    return write_flightlog(path, simulate(SynthConfig(**kwargs)))
