"""Flight logs: truth + every sensor sample with timestamps, in the documented ``.npz`` format.

The format is defined in ``docs/flightlog.md`` (format ``uwb-flightlog``, version 1). :class:`FlightRecorder`
collects samples during a run; :meth:`FlightLog.save` writes them and :meth:`FlightLog.load` reads them back.
Saved files are byte-for-byte reproducible: array order, dtypes and zip timestamps are fixed.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from sitl.sensors.esc import EscSample
from sitl.sensors.imu import ImuSample
from sitl.sensors.uwb import RangeMeasurement

__all__ = ["FORMAT", "VERSION", "FlightLog", "FlightLogError", "FlightRecorder"]

FORMAT = "uwb-flightlog"
VERSION = 1


class FlightLogError(ValueError):
    """A file is not a flight log this code can read."""


@dataclass(frozen=True)
class FlightLog:
    """All streams of one flight (see ``docs/flightlog.md`` for every field's frame and unit)."""

    meta: dict[str, Any]
    imu_t_us: np.ndarray
    imu_gyro_rad_s: np.ndarray
    imu_accel_m_s2: np.ndarray
    esc_t_us: np.ndarray
    esc_omega_rad_s: np.ndarray
    esc_current_A: np.ndarray
    motor_cmd_rad_s: np.ndarray
    truth_t_us: np.ndarray
    truth_pos_m: np.ndarray
    truth_vel_m_s: np.ndarray
    truth_quat_wxyz: np.ndarray
    truth_omega_rad_s: np.ndarray
    truth_acc_m_s2: np.ndarray
    uwb_t_us: np.ndarray
    uwb_rx_t_us: np.ndarray
    uwb_anchor: np.ndarray
    uwb_range_m: np.ndarray
    uwb_true_range_m: np.ndarray
    uwb_kind: np.ndarray
    anchors_pos_m: np.ndarray
    setpoint_t_us: np.ndarray
    setpoint_pos_m: np.ndarray
    setpoint_vel_m_s: np.ndarray
    setpoint_acc_m_s2: np.ndarray

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "meta"}

    def save(self, path: str | Path) -> Path:
        """Write the log (an uncompressed zip of ``.npy`` members with fixed timestamps)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        members = {"meta_json": np.frombuffer(json.dumps(self.meta, sort_keys=True).encode(), dtype=np.uint8)}
        members.update(self.arrays())
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
            for name, arr in members.items():
                buf = io.BytesIO()
                np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        return path

    @classmethod
    def load(cls, path: str | Path) -> FlightLog:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except FileNotFoundError:
            raise FlightLogError(f"{path}: no such file") from None
        except (OSError, ValueError, zipfile.BadZipFile) as err:
            raise FlightLogError(f"{path}: not a flight log ({err})") from None
        if "meta_json" not in data:
            raise FlightLogError(f"{path}: not a flight log (no meta_json)")
        meta = json.loads(bytes(data.pop("meta_json")).decode())
        if meta.get("format") != FORMAT:
            raise FlightLogError(f"{path}: format {meta.get('format')!r} is not {FORMAT!r}")
        if int(meta.get("version", 0)) > VERSION:
            raise FlightLogError(f"{path}: version {meta.get('version')} is newer than this reader ({VERSION})")
        missing = [f.name for f in fields(cls) if f.name != "meta" and f.name not in data]
        if missing:
            raise FlightLogError(f"{path}: missing streams {', '.join(missing)}")
        return cls(meta=meta, **{f.name: data[f.name] for f in fields(cls) if f.name != "meta"})

    def duration_s(self) -> float:
        return float(self.truth_t_us[-1] - self.truth_t_us[0]) * 1e-6 if len(self.truth_t_us) > 1 else 0.0

    def peak_speed_m_s(self) -> float:
        return float(np.max(np.linalg.norm(self.truth_vel_m_s, axis=1))) if len(self.truth_vel_m_s) else 0.0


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
