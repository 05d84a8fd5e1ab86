"""The companion's own flight log: `.npz`, format ``uwb-companion-log`` v1 (README.md, "Flight log").

What the runtime estimated, commanded and saw, plus the ground truth when the vehicle is simulated:

======================= =============== ====================================================================
key                     dtype, shape    meaning
======================= =============== ====================================================================
``meta_json``           uint8 (n,)      UTF-8 JSON: format, version, config, anchors, events, scheduler, …
``est_t_us``            int64 (N,)      filter time of the estimate (vehicle time, µs)
``est_pos_m``           float64 (N, 3)  position, world ENU
``est_vel_m_s``         float64 (N, 3)  velocity R ρ, world ENU
``est_q_wxyz``          float64 (N, 4)  attitude R_WB
``est_var``             float64 (N, 9)  variances: position W (m²), velocity W ((m/s)²), attitude δ B (rad²)
``est_flags``           uint32 (N,)     ``StateFlag`` bits (docs/telemetry.md) at the record
``est_phase``           int8 (N,)       0 uninitialised, 1 ground, 2 flight
``est_loop_t_us``       int64 (N,)      vehicle time when the record was taken (≥ ``est_t_us``)
``setpoint_t_us``       int64 (S,)      vehicle time a setpoint was sent (50 Hz)
``setpoint_pos_m``      float64 (S, 3)  reference position then, world ENU (PX4 is sent the reference
                                        ``flight.setpoint_lead_s`` later, see the README)
``setpoint_vel_m_s``    float64 (S, 3)  reference velocity
``setpoint_acc_m_s2``   float64 (S, 3)  reference acceleration
``setpoint_yaw_rad``    float64 (S,)    yaw, ENU from east
``setpoint_leg``        int32 (S,)      index of the leg in ``meta.legs`` (−1: hold before the plan)
``truth_t_us``          int64 (K,)      ground-truth time (vehicle time; empty when no truth)
``truth_pos_m``         float64 (K, 3)  true position, world ENU
``truth_vel_m_s``       float64 (K, 3)  true velocity, world ENU
``truth_q_wxyz``        float64 (K, 4)  true attitude R_WB
``odom_t_us``           int64 (M,)      vehicle time an ODOMETRY was sent
``odom_age_us``         int64 (M,)      age of the estimate it carried (send time − filter time), µs
``vehicle_t_us``        int64 (V,)      vehicle status samples (10 Hz)
``vehicle_custom_mode`` uint32 (V,)     PX4 custom_mode (main mode byte 2, sub mode byte 3)
``vehicle_armed``       bool (V,)
``vehicle_landed``      uint8 (V,)      MAV_LANDED_STATE
``vehicle_link``        uint8 (V,)      0 searching, 1 connected, 2 lost
``vehicle_pos_m``       float64 (V, 3)  the vehicle's own estimate (LOCAL_POSITION_NED), world ENU
``health_t_us``         int64 (H,)      estimator health evaluations
``health_healthy``      bool (H,)
``health_active``       uint8 (H,)      active anchors
``health_nis``          float64 (H,)    running mean range NIS
======================= =============== ====================================================================

``meta_json`` holds ``format`` = ``"uwb-companion-log"``, ``version`` = 1, ``config`` (the `RuntimeConfig` as
a dict), ``anchors`` (id and position), ``legs`` (name, kind, start time, duration), ``events`` (time, source,
severity, text), ``scheduler`` (per-task runs, missed deadlines, rate and lateness over the run, in loop
time), ``counts`` (link rejects by reason, estimator rejects and resets, runtime counters) and free-form
``run`` information. Wall-clock figures (execution times, real-time factor) are **not** in the log, so a
lockstep run gives a byte-identical file for a seed: the archive is written with fixed zip timestamps.

Frames world ENU / body FLU, SI units, times integer µs of vehicle time (docs/conventions.md).

:meth:`FlightRecorder.save` writes MCAP instead when the path ends in ``.mcap`` (Foxglove / Lichtblick open it;
channel table in docs/flightlog.md, "MCAP"), and :func:`load_log` reads either form to equal arrays.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uwbproto import mcap_log

__all__ = ["FORMAT", "VERSION", "FlightRecorder", "CompanionLog", "CompanionLogError", "load_log", "KEYS"]

FORMAT = "uwb-companion-log"
VERSION = 1

#: key -> (dtype, trailing shape)
KEYS: dict[str, tuple[str, tuple[int, ...]]] = {
    "est_t_us": ("int64", ()), "est_pos_m": ("float64", (3,)), "est_vel_m_s": ("float64", (3,)),
    "est_q_wxyz": ("float64", (4,)), "est_var": ("float64", (9,)), "est_flags": ("uint32", ()),
    "est_phase": ("int8", ()), "est_loop_t_us": ("int64", ()),
    "setpoint_t_us": ("int64", ()), "setpoint_pos_m": ("float64", (3,)),
    "setpoint_vel_m_s": ("float64", (3,)), "setpoint_acc_m_s2": ("float64", (3,)),
    "setpoint_yaw_rad": ("float64", ()), "setpoint_leg": ("int32", ()),
    "truth_t_us": ("int64", ()), "truth_pos_m": ("float64", (3,)), "truth_vel_m_s": ("float64", (3,)),
    "truth_q_wxyz": ("float64", (4,)),
    "odom_t_us": ("int64", ()), "odom_age_us": ("int64", ()),
    "vehicle_t_us": ("int64", ()), "vehicle_custom_mode": ("uint32", ()), "vehicle_armed": ("bool", ()),
    "vehicle_landed": ("uint8", ()), "vehicle_link": ("uint8", ()), "vehicle_pos_m": ("float64", (3,)),
    "health_t_us": ("int64", ()), "health_healthy": ("bool", ()), "health_active": ("uint8", ()),
    "health_nis": ("float64", ()),
}
_STREAMS = {"est": "est_t_us", "setpoint": "setpoint_t_us", "truth": "truth_t_us", "odom": "odom_t_us",
            "vehicle": "vehicle_t_us", "health": "health_t_us"}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

_RC = mcap_log.RawChannel
MCAP_RAW = (
    _RC("/estimate", "uwb.Estimate", "the companion's estimate (EKF state and covariance diagonal), world ENU", (
        ("t_us", "est_t_us", "filter time, µs"), ("pos_m", "est_pos_m", "position, m, world"),
        ("vel_m_s", "est_vel_m_s", "velocity, m/s, world"), ("q_wxyz", "est_q_wxyz", "attitude R_WB"),
        ("var", "est_var", "variances: position m², velocity (m/s)², attitude error rad², body"),
        ("flags", "est_flags", "StateFlag bits"), ("phase", "est_phase", "0 uninitialised, 1 ground, 2 flight"),
        ("loop_t_us", "est_loop_t_us", "vehicle time of the record, µs"))),
    _RC("/setpoint", "uwb.CompanionSetpoint", "reference sent to the autopilot, world ENU", (
        ("t_us", "setpoint_t_us", "send time, µs"), ("pos_m", "setpoint_pos_m", "position, m"),
        ("vel_m_s", "setpoint_vel_m_s", "velocity, m/s"), ("acc_m_s2", "setpoint_acc_m_s2", "acceleration, m/s²"),
        ("yaw_rad", "setpoint_yaw_rad", "yaw, rad, ENU from east"), ("leg", "setpoint_leg", "leg index, -1 hold"))),
    _RC("/truth", "uwb.CompanionTruth", "ground truth of the simulated vehicle, world ENU", (
        ("t_us", "truth_t_us", "time, µs"), ("pos_m", "truth_pos_m", "position, m"),
        ("vel_m_s", "truth_vel_m_s", "velocity, m/s"), ("q_wxyz", "truth_q_wxyz", "attitude R_WB"))),
    _RC("/odometry", "uwb.OdometrySent", "ODOMETRY messages sent to the autopilot", (
        ("t_us", "odom_t_us", "send time, µs"), ("age_us", "odom_age_us", "age of the estimate carried, µs"))),
    _RC("/vehicle", "uwb.VehicleStatus", "the autopilot's status as received", (
        ("t_us", "vehicle_t_us", "time, µs"), ("custom_mode", "vehicle_custom_mode", "PX4 custom_mode"),
        ("armed", "vehicle_armed", "armed"), ("landed", "vehicle_landed", "MAV_LANDED_STATE"),
        ("link", "vehicle_link", "0 searching, 1 connected, 2 lost"),
        ("pos_m", "vehicle_pos_m", "the autopilot's own position estimate, m, world ENU"))),
    _RC("/health", "uwb.EstimatorHealth", "estimator health evaluations", (
        ("t_us", "health_t_us", "time, µs"), ("healthy", "health_healthy", "healthy"),
        ("active", "health_active", "active anchors"), ("nis", "health_nis", "running mean range NIS"))),
)
"""The lossless MCAP channels of the companion's log (docs/flightlog.md, "MCAP")."""


def _log_level(mav_severity: int) -> int:
    """MAV_SEVERITY (0 emergency … 7 debug) → foxglove.Log level (1 DEBUG … 5 FATAL)."""
    return 5 if mav_severity <= 2 else 4 if mav_severity == 3 else 3 if mav_severity == 4 else \
        2 if mav_severity <= 6 else 1


class CompanionLogError(ValueError):
    """Not a readable companion flight log of a known format and version (one-line message)."""


class FlightRecorder:
    """Collects the flight log while the runtime runs (appends only; cheap enough for 100 Hz records)."""

    def __init__(self) -> None:
        self._rows: dict[str, list[Any]] = {s: [] for s in _STREAMS}
        self.events: list[dict[str, Any]] = []
        self.meta: dict[str, Any] = {}

    # -- streams ------------------------------------------------------------------------------------------
    def estimate(self, t_us: int, pos: Any, vel: Any, q: Any, var9: Any, flags: int, phase: int,
                 loop_t_us: int) -> None:
        self._rows["est"].append((int(t_us), tuple(pos), tuple(vel), tuple(q), tuple(var9), int(flags),
                                  int(phase), int(loop_t_us)))

    def setpoint(self, t_us: int, pos: Any, vel: Any, acc: Any, yaw_rad: float, leg: int) -> None:
        row = (int(t_us), tuple(pos), tuple(vel), tuple(acc), float(yaw_rad), int(leg))
        self._rows["setpoint"].append(row)

    def truth(self, t_us: int, pos: Any, vel: Any, q: Any) -> None:
        self._rows["truth"].append((int(t_us), tuple(pos), tuple(vel), tuple(q)))

    def odometry(self, t_us: int, age_us: int) -> None:
        self._rows["odom"].append((int(t_us), int(age_us)))

    def vehicle(self, t_us: int, custom_mode: int, armed: bool, landed: int, link: int, pos: Any) -> None:
        self._rows["vehicle"].append((int(t_us), int(custom_mode), bool(armed), int(landed), int(link),
                                      tuple(pos)))

    def health(self, t_us: int, healthy: bool, active: int, nis: float) -> None:
        self._rows["health"].append((int(t_us), bool(healthy), int(active), float(nis)))

    def event(self, t_us: int, source: str, severity: int, text: str) -> None:
        self.events.append({"t_us": int(t_us), "source": source, "severity": int(severity), "text": text})

    def count(self, stream: str) -> int:
        return len(self._rows[stream])

    def last_truth(self) -> tuple[float, float, float] | None:
        """The latest true position recorded (progress displays), or None."""
        rows = self._rows["truth"]
        return rows[-1][1] if rows else None

    # -- output -------------------------------------------------------------------------------------------
    def arrays(self) -> dict[str, NDArray[Any]]:
        r = self._rows
        out: dict[str, NDArray[Any]] = {}

        def cols(rows: list[tuple[Any, ...]], names: list[str]) -> None:
            for j, name in enumerate(names):
                dtype, trailing = KEYS[name]
                if rows:
                    a = np.array([row[j] for row in rows], dtype=dtype)
                else:
                    a = np.zeros((0, *trailing), dtype=dtype)
                out[name] = a.reshape((len(rows), *trailing))

        cols(r["est"], ["est_t_us", "est_pos_m", "est_vel_m_s", "est_q_wxyz", "est_var", "est_flags",
                        "est_phase", "est_loop_t_us"])
        cols(r["setpoint"], ["setpoint_t_us", "setpoint_pos_m", "setpoint_vel_m_s", "setpoint_acc_m_s2",
                             "setpoint_yaw_rad", "setpoint_leg"])
        truth = sorted(r["truth"], key=lambda row: row[0])
        cols(truth, ["truth_t_us", "truth_pos_m", "truth_vel_m_s", "truth_q_wxyz"])
        cols(r["odom"], ["odom_t_us", "odom_age_us"])
        cols(r["vehicle"], ["vehicle_t_us", "vehicle_custom_mode", "vehicle_armed", "vehicle_landed",
                            "vehicle_link", "vehicle_pos_m"])
        cols(r["health"], ["health_t_us", "health_healthy", "health_active", "health_nis"])
        return out

    def save(self, path: str | Path) -> Path:
        """Write the log (deterministic bytes: fixed zip timestamps, sorted keys, no pickle); MCAP when the path
        ends in ``.mcap`` (:meth:`save_mcap`)."""
        p = Path(path)
        if p.suffix == ".mcap":
            return self.save_mcap(p)
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": VERSION, **self.meta, "events": self.events}
        arrays = {"meta_json": np.frombuffer(json.dumps(_clean(meta), sort_keys=True).encode("utf-8"),
                                             dtype=np.uint8), **self.arrays()}
        tmp = p.with_name(p.name + ".tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
            for name in sorted(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        tmp.replace(p)
        return p


    def save_mcap(self, path: str | Path) -> Path:
        """Write the log as MCAP: the lossless channels of :data:`MCAP_RAW`; Foxglove views (estimate, truth and
        setpoint poses, transforms ``world`` → ``estimate`` / ``base_link``, a scene with the anchors, events as
        log messages); metadata records (the metadata object, scenario, seed, config, software version)."""
        meta = _clean({"format": FORMAT, "version": VERSION, **self.meta, "events": self.events})
        a = self.arrays()
        tf = sorted(mcap_log.frame_transform(a["est_t_us"], a["est_pos_m"], a["est_q_wxyz"], "estimate")
                    + mcap_log.frame_transform(a["truth_t_us"], a["truth_pos_m"], a["truth_q_wxyz"], "base_link"),
                    key=lambda m: m[0])
        anchors = [x for x in meta.get("anchors", []) if isinstance(x, dict)]
        t0 = int(min((int(a[k][0]) for k in ("est_t_us", "truth_t_us", "setpoint_t_us") if len(a[k])), default=0))
        scene = mcap_log.anchor_scene(t0, [x.get("id", i) for i, x in enumerate(anchors)],
                                      np.array([x.get("position_m", [0, 0, 0]) for x in anchors],
                                               dtype=float).reshape(-1, 3))
        events = sorted(((int(e["t_us"]), mcap_log.log_message(int(e["t_us"]), _log_level(int(e["severity"])),
                                                               str(e["source"]), str(e["text"])))
                         for e in self.events), key=lambda m: m[0])
        views = [
            ("/estimate/pose", "foxglove.PoseInFrame", mcap_log.pose_in_frame(a["est_t_us"], a["est_pos_m"],
                                                                              a["est_q_wxyz"])),
            ("/truth/pose", "foxglove.PoseInFrame", mcap_log.pose_in_frame(a["truth_t_us"], a["truth_pos_m"],
                                                                           a["truth_q_wxyz"])),
            ("/setpoint/pose", "foxglove.PoseInFrame", mcap_log.pose_in_frame(a["setpoint_t_us"],
                                                                              a["setpoint_pos_m"], None)),
            ("/tf", "foxglove.FrameTransform", tf),
            ("/anchors", "foxglove.SceneUpdate", [(t0, scene)]),
            ("/events", "foxglove.Log", events),
        ]
        run = meta.get("run", {}) if isinstance(meta.get("run"), dict) else {}
        records = {
            "flightlog": {"format": FORMAT, "version": str(VERSION), "meta_json": json.dumps(meta, sort_keys=True)},
            "run": {"scenario": str(run.get("scenario", "")), "seed": str(run.get("seed", "")),
                    "software_version": mcap_log.software_version()},
            "config": {"json": json.dumps(meta.get("config", {}), sort_keys=True)},
        }
        return mcap_log.write_mcap(path, MCAP_RAW, a, views, records)


def _clean(v: Any) -> Any:
    """JSON-safe copy: NaN/inf as strings, tuples as lists, numpy scalars as Python numbers."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if math.isnan(v) else ("Infinity" if v > 0 else "-Infinity")
    return v


@dataclass(frozen=True)
class CompanionLog:
    """A loaded companion flight log: ``meta`` plus one attribute per key of `KEYS`."""

    meta: dict[str, Any]
    arrays: dict[str, NDArray[Any]] = field(repr=False)
    path: Path | None = None

    def __getattr__(self, name: str) -> NDArray[Any]:
        arrays = object.__getattribute__(self, "arrays")
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def events(self) -> list[dict[str, Any]]:
        return list(self.meta.get("events", []))

    @property
    def has_truth(self) -> bool:
        return self.arrays["truth_t_us"].size > 0


def _load_mcap(p: Path) -> mcap_log.LogArrays:
    return mcap_log.load_log_arrays(p, MCAP_RAW, CompanionLogError, "companion flight log")


def load_log(path: str | Path) -> CompanionLog:
    """Read and validate a companion flight log, ``.npz`` or MCAP (told apart by the file's magic bytes), to the
    same arrays (format, version, every key's dtype and shape, time order)."""
    p = Path(path)
    try:
        data = _load_mcap(p) if p.suffix == ".mcap" or mcap_log.is_mcap(p) else np.load(p, allow_pickle=False)
    except CompanionLogError:
        raise
    except mcap_log.McapLogError as exc:
        raise CompanionLogError(str(exc)) from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise CompanionLogError(f"{p}: cannot read as .npz ({exc})") from None
    with data:
        if "meta_json" not in data:
            raise CompanionLogError(f"{p}: not a companion flight log (no 'meta_json')")
        try:
            meta = json.loads(np.asarray(data["meta_json"]).tobytes().decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CompanionLogError(f"{p}: 'meta_json' is not UTF-8 JSON ({exc})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            got = meta.get("format") if isinstance(meta, dict) else None
            raise CompanionLogError(f"{p}: format is {got!r}, expected {FORMAT!r}")
        version = meta.get("version")
        if not isinstance(version, int) or not 1 <= version <= VERSION:
            raise CompanionLogError(f"{p}: version {version!r} is not one this reader knows (1..{VERSION})")
        arrays: dict[str, NDArray[Any]] = {}
        for key, (dtype, trailing) in KEYS.items():
            if key not in data:
                raise CompanionLogError(f"{p}: missing array {key!r}")
            a = np.asarray(data[key])
            if a.dtype != np.dtype(dtype) or a.shape[1:] != trailing:
                raise CompanionLogError(f"{p}: {key!r} is {a.dtype} {a.shape}, expected {dtype} (N, "
                                        f"{', '.join(map(str, trailing))})")
            arrays[key] = a
    for stream, tkey in _STREAMS.items():
        n = arrays[tkey].shape[0]
        for key in KEYS:
            if key.startswith(stream + "_") and arrays[key].shape[0] != n:
                raise CompanionLogError(f"{p}: {key!r} has {arrays[key].shape[0]} rows, {tkey!r} has {n}")
        if n > 1 and stream == "truth" and np.any(np.diff(arrays[tkey]) < 0):
            raise CompanionLogError(f"{p}: {tkey!r} is not in time order")
    return CompanionLog(meta=meta, arrays=arrays, path=p)
