"""The vehicle's flight recorder: collects truth and every sensor sample of a run into a flight log.

The format (``uwb-flightlog`` v1, ``docs/flightlog.md``), its writer and its reader are in
:mod:`uwbproto.flightlog`; :class:`FlightRecorder` packs a run into a :class:`~uwbproto.flightlog.FlightLog`.
Saved files are byte-for-byte reproducible: array order, dtypes and zip timestamps are fixed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sitl.sensors.esc import EscSample
from sitl.sensors.imu import ImuSample
from sitl.sensors.uwb import RangeMeasurement
from uwbproto.flightlog import FORMAT, VERSION, FlightLog

__all__ = ["FlightRecorder"]

class FlightRecorder:
    """Collects samples in Python lists (cheap appends) and packs them into a :class:`FlightLog`."""

    def __init__(self, n_rotors: int, anchors_pos_m: np.ndarray) -> None:
        self.n_rotors = n_rotors
        self.anchors_pos_m = np.asarray(anchors_pos_m, dtype=float).reshape(-1, 3)
        self.imu: list[tuple] = []
        self.esc: list[tuple] = []
        self.truth: list[tuple] = []
        self.uwb: list[tuple] = []
        self.setpoints: list[tuple] = []

    def add_imu(self, s: ImuSample) -> None:
        self.imu.append((s.t_us, *s.gyro_rad_s, *s.accel_m_s2))

    def add_esc(self, s: EscSample) -> None:
        self.esc.append((s.t_us, *s.omega_rad_s, *s.current_A, *s.cmd_rad_s))

    def add_truth(self, t_us: int, pos, vel, quat, omega, acc) -> None:  # noqa: ANN001 - float tuples
        self.truth.append((t_us, *pos, *vel, *quat, *omega, *acc))

    def add_range(self, m: RangeMeasurement) -> None:
        self.uwb.append((m.t_us, m.rx_t_us, m.anchor, m.range_m, m.true_range_m, int(m.kind)))

    def add_setpoint(self, t_us: int, pos, vel, acc) -> None:  # noqa: ANN001 - float tuples
        self.setpoints.append((t_us, *pos, *vel, *acc))

    def finish(self, meta: dict[str, Any]) -> FlightLog:
        n = self.n_rotors

        def table(rows: list[tuple], width: int) -> np.ndarray:
            return np.array(rows, dtype=float).reshape(-1, width)

        imu = table(self.imu, 7)
        esc = table(self.esc, 1 + 3 * n)
        truth = table(self.truth, 17)
        uwb = table(self.uwb, 6)
        sp = table(self.setpoints, 10)
        meta = {"format": FORMAT, "version": VERSION, **meta}
        return FlightLog(
            meta=meta,
            imu_t_us=imu[:, 0].astype(np.int64), imu_gyro_rad_s=imu[:, 1:4], imu_accel_m_s2=imu[:, 4:7],
            esc_t_us=esc[:, 0].astype(np.int64), esc_omega_rad_s=esc[:, 1:1 + n],
            esc_current_A=esc[:, 1 + n:1 + 2 * n], motor_cmd_rad_s=esc[:, 1 + 2 * n:1 + 3 * n],
            truth_t_us=truth[:, 0].astype(np.int64), truth_pos_m=truth[:, 1:4], truth_vel_m_s=truth[:, 4:7],
            truth_quat_wxyz=truth[:, 7:11], truth_omega_rad_s=truth[:, 11:14], truth_acc_m_s2=truth[:, 14:17],
            uwb_t_us=uwb[:, 0].astype(np.int64), uwb_rx_t_us=uwb[:, 1].astype(np.int64),
            uwb_anchor=uwb[:, 2].astype(np.int16), uwb_range_m=uwb[:, 3], uwb_true_range_m=uwb[:, 4],
            uwb_kind=uwb[:, 5].astype(np.int8), anchors_pos_m=self.anchors_pos_m,
            setpoint_t_us=sp[:, 0].astype(np.int64), setpoint_pos_m=sp[:, 1:4], setpoint_vel_m_s=sp[:, 4:7],
            setpoint_acc_m_s2=sp[:, 7:10],
        )
