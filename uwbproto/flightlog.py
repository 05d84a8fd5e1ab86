"""The vehicle's flight-log format, ``uwb-flightlog`` version 1 (``docs/flightlog.md``): schema, writer, reader.

One ``.npz`` file per flight: truth and every sensor sample with its time stamp, frames world ENU / body FLU, SI
units, times in integer µs. The vehicle writes it (``sitl.flightlog.FlightRecorder`` packs a run into a
:class:`FlightLog`, :meth:`FlightLog.save` writes it); the companion's tools read it (``uwb-eval``, the replay).
:func:`load_flightlog` checks the format name and version, every key's dtype and shape, that the arrays of a
stream have the same length and that time stamps are in order, and raises :class:`FlightLogError` with a clear
message otherwise.

The same log is also written as MCAP (:meth:`FlightLog.save` to a ``.mcap`` path; Foxglove / Lichtblick open
it), and :func:`load_flightlog` reads either form to equal arrays (``uwbproto.mcap_log``, ``docs/flightlog.md``).
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwbproto import mcap_log

__all__ = ["FORMAT", "VERSION", "FlightLog", "FlightLogError", "UwbKind", "load_flightlog"]

FORMAT = "uwb-flightlog"
VERSION = 1


class FlightLogError(ValueError):
    """The file is not a readable flight log of a known format and version."""


class UwbKind:
    """Values of `uwb_kind` (docs/flightlog.md)."""

    NOMINAL = 0
    SMALL_OUTLIER = 1    #: ~0.5 m
    MEDIUM_OUTLIER = 2   #: 3–5 m
    LARGE_OUTLIER = 3    #: > 20 m
    NLOS = 4             #: positive bias
    GARBAGE = 5          #: fault injection

    NAMES = {0: "nominal", 1: "small", 2: "medium", 3: "large", 4: "nlos", 5: "garbage"}


# key -> (dtype kind, trailing shape, stream). Trailing shape entries: int = fixed, str = shared symbol.
_SCHEMA: dict[str, tuple[str, tuple[int | str, ...], str]] = {
    "imu_t_us": ("i", (), "imu"),
    "imu_gyro_rad_s": ("f", (3,), "imu"),
    "imu_accel_m_s2": ("f", (3,), "imu"),
    "esc_t_us": ("i", (), "esc"),
    "esc_omega_rad_s": ("f", ("R",), "esc"),
    "esc_current_A": ("f", ("R",), "esc"),
    "motor_cmd_rad_s": ("f", ("R",), "esc"),
    "truth_t_us": ("i", (), "truth"),
    "truth_pos_m": ("f", (3,), "truth"),
    "truth_vel_m_s": ("f", (3,), "truth"),
    "truth_quat_wxyz": ("f", (4,), "truth"),
    "truth_omega_rad_s": ("f", (3,), "truth"),
    "truth_acc_m_s2": ("f", (3,), "truth"),
    "uwb_t_us": ("i", (), "uwb"),
    "uwb_rx_t_us": ("i", (), "uwb"),
    "uwb_anchor": ("i", (), "uwb"),
    "uwb_range_m": ("f", (), "uwb"),
    "uwb_true_range_m": ("f", (), "uwb"),
    "uwb_kind": ("i", (), "uwb"),
    "anchors_pos_m": ("f", (3,), "anchors"),
    "setpoint_t_us": ("i", (), "setpoint"),
    "setpoint_pos_m": ("f", (3,), "setpoint"),
    "setpoint_vel_m_s": ("f", (3,), "setpoint"),
    "setpoint_acc_m_s2": ("f", (3,), "setpoint"),
}
_OPTIONAL = {"esc_current_A": "esc_omega_rad_s", "uwb_rx_t_us": "uwb_t_us"}
"""Keys older writers may omit, and the key whose shape they take when missing (NaN currents; reception time =
measurement time)."""
_TIME_KEYS = ("imu_t_us", "esc_t_us", "truth_t_us", "uwb_t_us", "setpoint_t_us")

_RC = mcap_log.RawChannel
MCAP_RAW = (
    _RC("/imu", "uwb.Imu", "IMU samples, body frame FLU", (
        ("t_us", "imu_t_us", "sample time, µs"), ("gyro_rad_s", "imu_gyro_rad_s", "rate gyro, rad/s, body"),
        ("accel_m_s2", "imu_accel_m_s2", "specific force, m/s², body"))),
    _RC("/esc", "uwb.Esc", "ESC telemetry and motor commands, one entry per rotor", (
        ("t_us", "esc_t_us", "sample time, µs"), ("omega_rad_s", "esc_omega_rad_s", "rotor speed, rad/s"),
        ("current_A", "esc_current_A", "ESC current, A"), ("cmd_rad_s", "motor_cmd_rad_s", "commanded rotor speed, rad/s"))),
    _RC("/truth", "uwb.Truth", "ground truth of the centre of mass, world ENU / body FLU", (
        ("t_us", "truth_t_us", "time, µs"), ("pos_m", "truth_pos_m", "position, m, world"),
        ("vel_m_s", "truth_vel_m_s", "velocity, m/s, world"), ("quat_wxyz", "truth_quat_wxyz", "attitude R_WB"),
        ("omega_rad_s", "truth_omega_rad_s", "body rate, rad/s, body"),
        ("acc_m_s2", "truth_acc_m_s2", "acceleration, m/s², world"))),
    _RC("/uwb", "uwb.UwbRange", "UWB ranges, tag to anchor", (
        ("t_us", "uwb_t_us", "time the range refers to, µs"), ("rx_t_us", "uwb_rx_t_us", "time the tag has it, µs"),
        ("anchor", "uwb_anchor", "anchor index"), ("range_m", "uwb_range_m", "measured range, m"),
        ("true_range_m", "uwb_true_range_m", "true distance, m"),
        ("kind", "uwb_kind", "0 nominal, 1 small, 2 medium, 3 large outlier, 4 NLOS, 5 garbage"))),
    _RC("/anchors/positions", "uwb.AnchorPosition", "UWB anchor positions, one message per anchor index", (
        ("pos_m", "anchors_pos_m", "position, m, world"),), timed=False),
    _RC("/setpoint", "uwb.Setpoint", "reference trajectory the controller flew, world ENU", (
        ("t_us", "setpoint_t_us", "time, µs"), ("pos_m", "setpoint_pos_m", "position, m"),
        ("vel_m_s", "setpoint_vel_m_s", "velocity, m/s"), ("acc_m_s2", "setpoint_acc_m_s2", "acceleration, m/s²"))),
)
"""The lossless MCAP channels of the vehicle core's log (docs/flightlog.md, "MCAP")."""
_EVENT_LEVEL = {"crash": 5, "fault": 3}


@dataclass(frozen=True)
class FlightLog:
    """All streams of one flight (frames world ENU / body FLU, SI units, t in µs; docs/flightlog.md)."""

    meta: dict[str, Any]
    imu_t_us: NDArray[np.int64]
    imu_gyro_rad_s: NDArray[np.float64]
    imu_accel_m_s2: NDArray[np.float64]
    esc_t_us: NDArray[np.int64]
    esc_omega_rad_s: NDArray[np.float64]
    esc_current_A: NDArray[np.float64]
    motor_cmd_rad_s: NDArray[np.float64]
    truth_t_us: NDArray[np.int64]
    truth_pos_m: NDArray[np.float64]
    truth_vel_m_s: NDArray[np.float64]
    truth_quat_wxyz: NDArray[np.float64]
    truth_omega_rad_s: NDArray[np.float64]
    truth_acc_m_s2: NDArray[np.float64]
    uwb_t_us: NDArray[np.int64]
    uwb_rx_t_us: NDArray[np.int64]
    uwb_anchor: NDArray[np.int16]
    uwb_range_m: NDArray[np.float64]
    uwb_true_range_m: NDArray[np.float64]
    uwb_kind: NDArray[np.int8]
    anchors_pos_m: NDArray[np.float64]
    setpoint_t_us: NDArray[np.int64]
    setpoint_pos_m: NDArray[np.float64]
    setpoint_vel_m_s: NDArray[np.float64]
    setpoint_acc_m_s2: NDArray[np.float64]
    path: Path | None = field(default=None, compare=False)

    @property
    def vehicle(self) -> dict[str, Any]:
        """The `vehicle` object of the metadata."""
        return dict(self.meta.get("vehicle", {}))

    @property
    def events(self) -> list[dict[str, Any]]:
        return list(self.meta.get("events", []))

    def arrays(self) -> dict[str, np.ndarray]:
        """Every stream by key (what :meth:`save` writes beside ``meta_json``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("meta", "path")}

    def save(self, path: str | Path) -> Path:
        """Write the log: an uncompressed zip of ``.npy`` members with fixed timestamps, so a seeded run gives a
        byte-identical file; MCAP when the path ends in ``.mcap`` (:meth:`save_mcap`)."""
        path = Path(path)
        if path.suffix == ".mcap":
            return self.save_mcap(path)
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

    def save_mcap(self, path: str | Path) -> Path:
        """Write the log as MCAP: the lossless channels of :data:`MCAP_RAW`, Foxglove views (truth pose and
        transform ``world`` → ``base_link``, setpoint pose, a scene with the anchors, events as log messages)
        and metadata records (the metadata object, scenario, seed, vehicle, sensors, software version)."""
        arrays = self.arrays()
        t0 = int(self.truth_t_us[0]) if len(self.truth_t_us) else 0
        ids = self.meta.get("uwb", {}).get("anchor_ids") or list(range(len(self.anchors_pos_m)))
        if len(ids) != len(self.anchors_pos_m):
            ids = list(range(len(self.anchors_pos_m)))
        events = [(int(e.get("t_us", 0)), mcap_log.log_message(int(e.get("t_us", 0)),
                                                               _EVENT_LEVEL.get(str(e.get("kind")), 2),
                                                               "vehicle/" + str(e.get("kind", "event")),
                                                               str(e.get("detail", ""))))
                  for e in self.events if isinstance(e, dict)]
        views = [
            ("/truth/pose", "foxglove.PoseInFrame", mcap_log.pose_in_frame(self.truth_t_us, self.truth_pos_m,
                                                                           self.truth_quat_wxyz)),
            ("/tf", "foxglove.FrameTransform", mcap_log.frame_transform(self.truth_t_us, self.truth_pos_m,
                                                                        self.truth_quat_wxyz, "base_link")),
            ("/setpoint/pose", "foxglove.PoseInFrame", mcap_log.pose_in_frame(self.setpoint_t_us,
                                                                              self.setpoint_pos_m, None)),
            ("/anchors", "foxglove.SceneUpdate", [(t0, mcap_log.anchor_scene(t0, ids, self.anchors_pos_m))]),
            ("/events", "foxglove.Log", sorted(events, key=lambda e: e[0])),
        ]
        meta_json = json.dumps(self.meta, sort_keys=True)
        records = {
            "flightlog": {"format": FORMAT, "version": str(VERSION), "meta_json": meta_json},
            "run": {"scenario": str(self.meta.get("scenario", "")), "seed": str(self.meta.get("seed", "")),
                    "software_version": mcap_log.software_version()},
            "vehicle": {"json": json.dumps(self.meta.get("vehicle", {}), sort_keys=True)},
            "sensors": {k: json.dumps(self.meta.get(k, {}), sort_keys=True) for k in ("imu", "uwb")},
        }
        return mcap_log.write_mcap(path, MCAP_RAW, arrays, views, records)

    @classmethod
    def load(cls, path: str | Path) -> FlightLog:
        """:func:`load_flightlog`."""
        return load_flightlog(path)

    def duration_s(self) -> float:
        """Time span of the ground truth, s."""
        return float(self.truth_t_us[-1] - self.truth_t_us[0]) * 1e-6 if len(self.truth_t_us) > 1 else 0.0

    def peak_speed_m_s(self) -> float:
        """Largest true speed of the flight, m/s."""
        return float(np.max(np.linalg.norm(self.truth_vel_m_s, axis=1))) if len(self.truth_vel_m_s) else 0.0


def _load_meta(data: Any, path: Path) -> dict[str, Any]:
    if "meta_json" not in data:
        raise FlightLogError(f"{path}: not a flight log (no 'meta_json' array)")
    raw = np.asarray(data["meta_json"])
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise FlightLogError(f"{path}: 'meta_json' must be a uint8 vector, got {raw.dtype} {raw.shape}")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FlightLogError(f"{path}: 'meta_json' is not UTF-8 JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise FlightLogError(f"{path}: 'meta_json' must hold a JSON object")
    fmt = meta.get("format")
    if fmt != FORMAT:
        raise FlightLogError(f"{path}: format is {fmt!r}, expected {FORMAT!r}")
    version = meta.get("version")
    if not isinstance(version, int) or version < 1:
        raise FlightLogError(f"{path}: 'version' must be a positive integer, got {version!r}")
    if version > VERSION:
        raise FlightLogError(f"{path}: version {version} is newer than this reader knows ({VERSION}); "
                             "update the companion")
    return meta


def _load_mcap(path: Path) -> mcap_log.LogArrays:
    return mcap_log.load_log_arrays(path, MCAP_RAW, FlightLogError, "flight log")


def load_flightlog(path: str | Path) -> FlightLog:
    """Read and validate a flight log (written by :meth:`FlightLog.save` or any other writer), ``.npz`` or
    MCAP (told apart by the file's magic bytes), to the same arrays.

    Raises
    ------
    FlightLogError — unreadable file, wrong format or version, missing key, bad dtype/shape, streams of
        unequal length, time stamps out of order.
    """
    path = Path(path)
    try:
        data = _load_mcap(path) if path.suffix == ".mcap" or mcap_log.is_mcap(path) else np.load(path,
                                                                                                allow_pickle=False)
    except FlightLogError:
        raise
    except mcap_log.McapLogError as exc:
        raise FlightLogError(f"not a flight log: {exc}") from None
    except FileNotFoundError:
        raise FlightLogError(f"{path}: no such file") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise FlightLogError(f"{path}: not a flight log: cannot read as .npz ({exc})") from None
    with data:
        meta = _load_meta(data, path)
        arrays: dict[str, np.ndarray] = {}
        symbols: dict[str, int] = {}
        lengths: dict[str, tuple[str, int]] = {}
        for key, (kind, trailing, stream) in _SCHEMA.items():
            if key not in data and key in _OPTIONAL:
                like = arrays[_OPTIONAL[key]]
                arr = np.full(like.shape, np.nan) if kind == "f" else like.copy()
            elif key not in data:
                raise FlightLogError(f"{path}: missing array {key!r}")
            else:
                arr = np.asarray(data[key])
            ok_kind = arr.dtype.kind in (kind, "u" if kind == "i" else kind)
            if not ok_kind or (kind == "f" and arr.dtype != np.float64):
                raise FlightLogError(f"{path}: {key!r} has dtype {arr.dtype}, expected "
                                     f"{'float64' if kind == 'f' else 'an integer type'}")
            if arr.ndim != 1 + len(trailing):
                # an empty 2-D stream may have been saved as shape (0,)
                if arr.size == 0:
                    width = tuple(symbols.get(t, 0) if isinstance(t, str) else t for t in trailing)
                    arr = arr.reshape((0, *width))
                else:
                    raise FlightLogError(f"{path}: {key!r} has shape {arr.shape}, expected (N, "
                                         f"{', '.join(map(str, trailing))})")
            for dim, want in zip(arr.shape[1:], trailing, strict=True):
                if isinstance(want, str):
                    if want in symbols and symbols[want] != dim and arr.shape[0] > 0:
                        raise FlightLogError(f"{path}: {key!r} has {dim} columns, "
                                             f"other arrays have {symbols[want]}")
                    if arr.shape[0] > 0:
                        symbols.setdefault(want, dim)
                elif dim != want:
                    raise FlightLogError(f"{path}: {key!r} has shape {arr.shape}, expected (N, {want})")
            if stream != "anchors":
                if stream in lengths and lengths[stream][1] != arr.shape[0]:
                    other = lengths[stream][0]
                    raise FlightLogError(f"{path}: {key!r} has {arr.shape[0]} samples but {other!r} has "
                                         f"{lengths[stream][1]} (same stream)")
                lengths.setdefault(stream, (key, arr.shape[0]))
            arrays[key] = arr
    for key in _TIME_KEYS:
        t = arrays[key].astype(np.int64)
        if t.size > 1 and np.any(np.diff(t) < 0):
            raise FlightLogError(f"{path}: {key!r} is not in time order")
        arrays[key] = t
    anchors = arrays["anchors_pos_m"]
    if arrays["uwb_anchor"].size and (arrays["uwb_anchor"].min() < 0
                                      or arrays["uwb_anchor"].max() >= anchors.shape[0]):
        raise FlightLogError(f"{path}: 'uwb_anchor' indexes outside the {anchors.shape[0]} anchors")
    arrays["uwb_anchor"] = arrays["uwb_anchor"].astype(np.int16)
    arrays["uwb_kind"] = arrays["uwb_kind"].astype(np.int8)
    return FlightLog(meta=meta, path=path, **arrays)
