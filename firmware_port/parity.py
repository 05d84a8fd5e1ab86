"""Lockstep replay of a flight log through the Python reference (`companion.estimation.Ekf`) and the C port
(`firmware_port.backend.CEkf`), with the per-tick differences (used by tests/parity and the benchmark).

Both estimators receive exactly the same pushes in the same order (the stream merge of
`companion.estimation.replay.replay`). After every IMU tick the two states are recorded; the comparison is
done afterwards, vectorised. Range outcomes are matched one by one (the gate decisions).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.estimator import Ekf
from companion.estimation.params import EstimatorConfig
from companion.estimation.replay import config_for_log
from companion.estimation.supervisor import HealthSummary

from .backend import CEkf

__all__ = ["LockstepResult", "lockstep", "quat_angle"]


@dataclass
class LockstepResult:
    """Per-tick states of both estimators (rows where both are initialised) and the range outcomes."""

    t_us: NDArray[np.int64]
    x_py: NDArray[np.float64]
    x_c: NDArray[np.float64]
    q_py: NDArray[np.float64]
    q_c: NDArray[np.float64]
    P_py: NDArray[np.float64]  # every `p_every`-th row
    P_c: NDArray[np.float64]
    P_rows: NDArray[np.int64]  # row indices of the P samples
    init_tick_py: int | None
    init_tick_c: int | None
    phase_py: list[str]
    phase_c: list[str]
    ranges_py: list[tuple]  # (t, anchor, r, accepted, nu, S, reason)
    ranges_c: list[tuple]
    health_py: HealthSummary | None = None
    health_c: HealthSummary | None = None
    push_mismatches: list[tuple] = field(default_factory=list)
    n_ticks: int = 0

    # ---- comparisons ---------------------------------------------------------------------------------
    def pos_err(self) -> NDArray[np.float64]:
        return np.abs(self.x_c[:, 0:3] - self.x_py[:, 0:3])

    def vel_err(self) -> NDArray[np.float64]:
        return np.abs(self.x_c[:, 3:6] - self.x_py[:, 3:6])

    def att_err(self) -> NDArray[np.float64]:
        return quat_angle(self.q_c, self.q_py)

    def cov_rel_err(self) -> NDArray[np.float64]:
        """max_ij |ΔP_ij| / √(P_ii P_jj) per sample (differences relative to the correlation scale)."""
        d = np.sqrt(np.einsum("nii->ni", self.P_py))
        scale = d[:, :, None] * d[:, None, :]
        return np.max(np.abs(self.P_c - self.P_py) / scale, axis=(1, 2))

    def gate_decisions(self) -> tuple[int, int, list[tuple[tuple, tuple]]]:
        """(ranges compared, decisions that differ, the differing pairs)."""
        n = min(len(self.ranges_py), len(self.ranges_c))
        diff = [
            (self.ranges_py[i], self.ranges_c[i])
            for i in range(n)
            if bool(self.ranges_py[i][3]) != bool(self.ranges_c[i][3])
        ]
        return n, len(diff), diff


def quat_angle(qa: NDArray[np.float64], qb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation angle between quaternions (rows, normalised here), rad, sign-invariant.

    4·atan2(|a − s b|, |a + s b|), s = sign(a·b): exact near zero, where 2·arccos(a·b) loses half the digits
    (a float32 quaternion's norm alone would read as ~1e-4 rad).
    """
    a = np.asarray(qa, dtype=float)
    b = np.asarray(qb, dtype=float)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    s = np.where(np.sum(a * b, axis=1) < 0.0, -1.0, 1.0)[:, None]
    return 4.0 * np.arctan2(np.linalg.norm(a - s * b, axis=1), np.linalg.norm(a + s * b, axis=1))


def lockstep(
    log: Any, config: EstimatorConfig | None = None, *, p_every: int = 10, t_end_us: int | None = None
) -> LockstepResult:
    """Replay `log` through both estimators in lockstep (same pushes, same order)."""
    cfg = config_for_log(log) if config is None else config
    py = Ekf(cfg, record_ranges=True)
    c = CEkf(cfg, record_ranges=True)
    xv, Pv, qv = c.state_views()
    imu_t = np.asarray(log.imu_t_us, dtype=np.int64)
    n_imu = imu_t.size if t_end_us is None else int(np.searchsorted(imu_t, t_end_us, side="right"))
    gl = np.asarray(log.imu_gyro_rad_s, dtype=float).tolist()
    al = np.asarray(log.imu_accel_m_s2, dtype=float).tolist()
    esc_t = np.asarray(log.esc_t_us, dtype=np.int64)
    esc_w = np.asarray(log.esc_omega_rad_s, dtype=float)
    uwb_t = np.asarray(log.uwb_t_us, dtype=np.int64).tolist()
    uwb_a = np.asarray(log.uwb_anchor).astype(int).tolist()
    uwb_r = np.asarray(log.uwb_range_m, dtype=float).tolist()
    esc_upto = np.searchsorted(esc_t, imu_t[:n_imu], side="right").tolist()
    uwb_upto = np.searchsorted(np.asarray(log.uwb_t_us, dtype=np.int64), imu_t[:n_imu], side="right").tolist()
    imu_tl = imu_t.tolist()
    ts, xp, xc, qp, qc, Pp, Pc, prow = [], [], [], [], [], [], [], []
    ph_p, ph_c = [], []
    mism: list[tuple] = []
    init_p = init_c = None
    i_esc = i_uwb = 0
    for k in range(n_imu):
        t = imu_tl[k]
        e_hi = esc_upto[k]
        if e_hi > i_esc:
            w = esc_w[e_hi - 1]
            a, b = py.push_esc(int(esc_t[e_hi - 1]), w), c.push_esc(int(esc_t[e_hi - 1]), w)
            if a != b:
                mism.append(("esc", t, a, b))
            i_esc = e_hi
        while i_uwb < uwb_upto[k]:
            a, b = (
                py.push_range(uwb_t[i_uwb], uwb_a[i_uwb], uwb_r[i_uwb]),
                c.push_range(uwb_t[i_uwb], uwb_a[i_uwb], uwb_r[i_uwb]),
            )
            if a != b:
                mism.append(("range", t, a, b))
            i_uwb += 1
        a, b = py.push_imu(t, gl[k], al[k]), c.push_imu(t, gl[k], al[k])
        if a != b:
            mism.append(("imu", t, a, b))
        sp = py.state
        ci = c._initialised.value  # noqa: SLF001 - cheap flag read
        if sp is not None and init_p is None:
            init_p = k
        if ci and init_c is None:
            init_c = k
        if sp is not None and ci:
            row = len(ts)
            ts.append(t)
            xp.append(sp.x)
            xc.append(xv.copy())
            qp.append(sp.q_ref)
            qc.append(qv.copy())
            if row % p_every == 0:
                prow.append(row)
                Pp.append(sp.P)
                Pc.append(Pv.copy())
            ph_p.append(py.phase.value)
            ph_c.append(c.phase.value)
    from .backend import symmetric

    n = len(ts)
    return LockstepResult(
        t_us=np.asarray(ts, dtype=np.int64),
        x_py=np.asarray(xp, dtype=float).reshape(n, 9),
        x_c=np.asarray(xc, dtype=float).reshape(n, 9),
        q_py=np.asarray(qp, dtype=float).reshape(n, 4),
        q_c=np.asarray(qc, dtype=float).reshape(n, 4),
        P_py=np.asarray(Pp, dtype=float).reshape(-1, 9, 9),
        P_c=np.asarray([symmetric(p) for p in Pc], dtype=float).reshape(-1, 9, 9),
        P_rows=np.asarray(prow, dtype=np.int64),
        init_tick_py=init_p,
        init_tick_c=init_c,
        phase_py=ph_p,
        phase_c=ph_c,
        ranges_py=list(py.range_record or []),
        ranges_c=list(c.range_record or []),
        health_py=py.health(),
        health_c=c.health(),
        push_mismatches=mism,
        n_ticks=n_imu,
    )
