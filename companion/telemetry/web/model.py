"""What the web dashboard shows, as plain JSON: a pure function of the received telemetry (no zenoh, no clock).

`Tracks` keeps, per vehicle, what the page plots and the failsafe timeline (fed with decoded records, from any
thread); `fleet_json` turns a `FleetState` plus the tracks into the JSON document the page polls
(``GET /api/fleet``). Quantities keep the records' SI units and frames (world ENU, m; times µs of vehicle time).

The 3-sigma ellipse on the floor map is axis-aligned: the state record carries the covariance diagonal only
(variances of east and north), so its semi-axes are 3·σ_east and 3·σ_north. The plotted "tracking error" is the
horizontal distance between the estimate and the latest setpoint; the active trajectory (``traj/active``) is
drawn as its position polynomial sampled at `TRAJECTORY_POINTS` + 1 instants; an estimation error needs the truth, which the
fleet bus does not carry.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..keys import Topic
from ..records import (
    Decoded,
    FailsafeRecord,
    HealthRecord,
    SetpointRecord,
    StateRecord,
    TrajectoryRecord,
    VehicleRecord,
    px4_mode_name,
)
from ..subscriber import FleetState

__all__ = ["Tracks", "VehicleTrack", "Anchor", "fleet_json", "HISTORY_LEN", "HISTORY_HZ", "load_anchors",
           "anchors_from_file"]

HISTORY_LEN = 600
"""Samples kept per vehicle for the plots and the map's track (60 s at `HISTORY_HZ`)."""
HISTORY_HZ = 10.0
"""At most this many plot samples per second of vehicle time."""
TIMELINE_LEN = 64


@dataclass(frozen=True)
class Anchor:
    id: int
    position_m: tuple[float, float, float]


def _num(x: float) -> float | None:
    """A JSON number, or None for NaN / ±inf (the page shows a dash)."""
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else None


@dataclass
class VehicleTrack:
    """History of one vehicle: plot samples and failsafe transitions."""

    t_s: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    x_m: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    y_m: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    sigma3_m: deque[float | None] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    track_err_m: deque[float | None] = field(default_factory=lambda: deque(maxlen=HISTORY_LEN))
    timeline: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=TIMELINE_LEN))
    last_t_us: int | None = None
    setpoint: SetpointRecord | None = None
    failsafe: FailsafeRecord | None = None
    trajectory: TrajectoryRecord | None = None

    def on_state(self, rec: StateRecord) -> None:
        t = int(rec.time_us)
        if self.last_t_us is not None and 0 <= t - self.last_t_us < 1e6 / HISTORY_HZ:
            return
        self.last_t_us = t
        self.t_s.append(t * 1e-6)
        x, y = float(rec.position_m[0]), float(rec.position_m[1])
        self.x_m.append(x)
        self.y_m.append(y)
        vx, vy = rec.cov_diag[0], rec.cov_diag[1]
        self.sigma3_m.append(_num(3.0 * math.sqrt(max(vx, vy))) if math.isfinite(vx + vy) and min(vx, vy) >= 0
                             else None)
        sp = self.setpoint
        self.track_err_m.append(_num(math.hypot(x - sp.position_m[0], y - sp.position_m[1])) if sp else None)

    def on_failsafe(self, rec: FailsafeRecord) -> None:
        prev = self.failsafe
        self.failsafe = rec
        if prev is None and rec.mode.name == "NORMAL":
            return  # the first record of a normal flight is not a transition
        if prev is None or prev.mode != rec.mode or prev.controller != rec.controller:
            self.timeline.append({
                "t_us": int(rec.since_us if rec.since_us else rec.time_us),
                "from": prev.mode.name if prev is not None else None, "mode": rec.mode.name,
                "reason": rec.reason.name, "controller": rec.controller.name,
                "failed_propellers": sorted(rec.failed_propellers), "motors_off": bool(rec.motors_off)})


class Tracks:
    """Per-vehicle `VehicleTrack` (thread-safe: zenoh callbacks feed it, the web server reads it)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.by_vehicle: dict[str, VehicleTrack] = {}

    def on_decoded(self, d: Decoded) -> None:
        with self.lock:
            tr = self.by_vehicle.setdefault(d.vehicle, VehicleTrack())
            r = d.record
            if isinstance(r, StateRecord):
                tr.on_state(r)
            elif isinstance(r, SetpointRecord):
                tr.setpoint = r
            elif isinstance(r, FailsafeRecord):
                tr.on_failsafe(r)
            elif isinstance(r, TrajectoryRecord):
                tr.trajectory = r


_APERIODIC = (Topic.EVENT, Topic.TRAJECTORY)
"""Topics sent as things happen (bursts): the page shows their counts, not a receive rate."""


def _state(r: StateRecord) -> dict[str, Any]:
    cd = [_num(v) for v in r.cov_diag]
    sig = [None if v is None or v < 0 else math.sqrt(v) for v in cd[:3]]
    return {"t_us": int(r.time_us), "position_m": [_num(v) for v in r.position_m],
            "velocity_m_s": [_num(v) for v in r.velocity_m_s], "pos_std_m": sig,
            "flags": [f.name for f in type(r.flags) if f in r.flags and f.value], "phase": r.phase.name,
            "mode": r.mode.name, "anchors_active": int(r.anchors_active)}


def _health(r: HealthRecord | None, state: StateRecord | None) -> dict[str, Any]:
    if r is None:
        return {"status": "NO DATA", "healthy": None, "flags": [], "active_anchors": None}
    ok = bool(r.healthy and r.initialised)
    return {"status": "OK" if ok else ("INITIALISING" if not r.initialised else "UNHEALTHY"), "healthy": ok,
            "flags": list(r.flags), "active_anchors": int(r.active_anchors),
            "range_nis_mean": _num(r.range_nis_mean), "phase": r.phase, "mode": r.mode}


TRAJECTORY_POINTS = 40
"""Points of the active trajectory segment drawn on the map (its position polynomial, evenly in time)."""


def _trajectory(r: TrajectoryRecord | None) -> dict[str, Any] | None:
    if r is None or not r.duration_s > 0 or not math.isfinite(r.duration_s):
        return None
    n = TRAJECTORY_POINTS
    pts = []
    for i in range(n + 1):
        p, _, _ = r.evaluate(r.t_start_us + round(1e6 * r.duration_s * i / n))
        pts.append([_num(p[0]), _num(p[1]), _num(p[2])])
    return {"t_start_us": int(r.t_start_us), "duration_s": float(r.duration_s), "kind": r.kind.name,
            "segment_index": int(r.segment_index), "segment_count": int(r.segment_count), "points_m": pts}


def _vehicle(r: VehicleRecord | None) -> dict[str, Any] | None:
    if r is None:
        return None
    return {"armed": bool(r.armed), "mode": px4_mode_name(int(r.custom_mode)), "landed": r.landed_state.name,
            "link": r.link_state.name, "battery_v": _num(r.battery_voltage_v)}


def fleet_json(fleet: FleetState, tracks: Tracks, now_s: float, anchors: Iterable[Anchor] = ()) -> dict[str, Any]:
    """The page's document: anchors and, per vehicle, presence, estimate, health, link rates, failsafe state
    and timeline, recent events and the plot history."""
    out: dict[str, Any] = {"anchors": [{"id": a.id, "position_m": list(a.position_m)} for a in anchors],
                           "vehicles": {}}
    with fleet.lock, tracks.lock:
        for name, v in sorted(fleet.vehicles.items()):
            st = v.last.get(Topic.STATE)
            hl = v.last.get(Topic.HEALTH)
            tr = tracks.by_vehicle.get(name, VehicleTrack())
            age = v.age_s(now_s)
            fs = tr.failsafe
            sp = tr.setpoint
            out["vehicles"][name] = {
                "alive": v.alive, "appeared": v.appeared, "disappeared": v.disappeared,
                "age_s": None if age is None else round(age, 3),
                "state": _state(st) if isinstance(st, StateRecord) else None,
                "setpoint_m": [_num(x) for x in sp.position_m] if sp is not None else None,
                "trajectory": _trajectory(tr.trajectory),
                "health": _health(hl if isinstance(hl, HealthRecord) else None,
                                  st if isinstance(st, StateRecord) else None),
                "vehicle": _vehicle(v.last.get(Topic.VEHICLE)),  # type: ignore[arg-type]
                "rates_hz": {t.value: round(tv.rate_hz(now_s), 1) for t, tv in sorted(v.topics.items())
                             if t not in _APERIODIC},
                "counts": {t.value: tv.count for t, tv in sorted(v.topics.items())},
                "lost": {t.value: tv.lost for t, tv in v.topics.items() if tv.lost},
                "failsafe": None if fs is None else {"mode": fs.mode.name, "reason": fs.reason.name,
                                                     "controller": fs.controller.name,
                                                     "time_left_s": _num(fs.time_left_s)},
                "timeline": list(tr.timeline),
                "events": [{"t_us": int(e.time_us), "severity": e.severity.name, "source": e.source, "text": e.text}
                           for e in list(v.events)[-8:]],
                "history": {"t_s": list(tr.t_s), "x_m": list(tr.x_m), "y_m": list(tr.y_m),
                            "sigma3_m": list(tr.sigma3_m), "track_err_m": list(tr.track_err_m)},
            }
    return out


def load_anchors(doc: Mapping[str, Any], what: str = "anchors") -> tuple[Anchor, ...]:
    """Anchors from a parsed TOML document's ``[[anchors]]`` tables (``id``, ``position_m``: m, world ENU), as
    in the companion configuration; ValueError naming the entry otherwise."""
    data = doc.get("anchors")
    if not isinstance(data, list) or not data:
        raise ValueError(f"{what}: expected [[anchors]] tables with id and position_m")
    out = []
    for i, a in enumerate(data):
        try:
            aid = int(a["id"])
            p = tuple(float(x) for x in a["position_m"])
            if len(p) != 3 or not all(math.isfinite(x) for x in p):
                raise ValueError
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{what}: anchors[{i}] needs id (integer) and position_m (3 finite numbers, m)") from None
        out.append(Anchor(aid, p))  # type: ignore[arg-type]
    return tuple(out)


def anchors_from_file(path: str) -> tuple[Anchor, ...]:
    """`load_anchors` of a TOML file; ValueError (one line) when it cannot be read or parsed."""
    import tomllib

    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except OSError as err:
        raise ValueError(f"--anchors {path}: {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"--anchors {path}: not TOML ({err})") from None
    return load_anchors(doc, f"--anchors {path}")
