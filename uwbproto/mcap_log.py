"""MCAP encoding of the flight logs (``docs/flightlog.md``, "MCAP"): Foxglove well-known schemas plus lossless raw channels.

An MCAP flight log holds the same arrays as the ``.npz`` form, as JSON messages (``message_encoding`` ``json``,
schema encoding ``jsonschema``), one message per sample, ``log_time`` = ``publish_time`` = the sample's time in
ns and ``sequence`` = the row index:

- **raw channels** (schema ``uwb.*``, self-describing JSON schemas generated from :class:`RawChannel`): every
  array of the log, field by field, so a reader rebuilds the arrays exactly (floats are written with Python's
  shortest round-trip ``repr``; NaN as ``null``, ±∞ as ``"Infinity"`` / ``"-Infinity"``);
- **view channels** with Foxglove well-known schemas (``foxglove.PoseInFrame``, ``foxglove.FrameTransform``,
  ``foxglove.SceneUpdate``, ``foxglove.Log``) so Foxglove / Lichtblick show poses, frames, anchors and events
  without configuration. Readers of this project ignore them: they are derived from the raw channels, poses and
  transforms at most :data:`VIEW_MAX_HZ` (enough to display; it halves the writing cost of a flight).

Metadata records: ``flightlog`` (``format``, ``version``, ``meta_json`` — the whole metadata object of the
``.npz`` form), ``arrays`` (each array's dtype and shape, so empty streams and integer widths round-trip) and
readable summaries (``run``: scenario, seed, software version; writers add more). Writing goes through the
``mcap`` library into a file the caller names, as the ``.npz`` writer goes through ``zipfile``; nothing here
opens sockets, starts threads or reads a clock, so a seeded run gives a byte-identical file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAGIC", "RawChannel", "McapLogError", "FOXGLOVE_SCHEMAS", "is_mcap", "write_mcap", "read_mcap",
           "arrays_from_channels", "load_log_arrays", "LogArrays", "raw_schema", "view_indices", "VIEW_MAX_HZ",
           "pose_in_frame", "frame_transform", "anchor_scene", "log_message", "software_version"]

MAGIC = b"\x89MCAP0\r\n"
WORLD_FRAME = "world"
"""Frame id of the world frame (ENU, docs/conventions.md) in the Foxglove view channels."""


class McapLogError(ValueError):
    """Not a readable MCAP flight log (one-line message)."""


@dataclass(frozen=True)
class RawChannel:
    """One lossless channel: ``fields`` are (JSON field, array key, description with unit and frame); the first
    field is the sample time in µs, which also gives the message's ``log_time``."""

    topic: str
    schema: str
    description: str
    fields: tuple[tuple[str, str, str], ...]
    timed: bool = True
    """False: the first field is not a time; every message has ``log_time`` 0 (static data)."""


# ---- Foxglove well-known schemas (JSON-schema forms, field names as documented by Foxglove) ------------------
_NUM = {"type": "number"}
_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                          "nsec": {"type": "integer", "minimum": 0,
                                                                   "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {"sec": {"type": "integer"},
                                                                  "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "title": "foxglove.Vector3", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "title": "foxglove.Pose", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "title": "foxglove.Color", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
_ARR: dict[str, Any] = {"type": "array", "items": {"type": "object"}}
_SPHERE = {"type": "object", "title": "foxglove.SpherePrimitive",
           "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}
_TEXT = {"type": "object", "title": "foxglove.TextPrimitive",
         "properties": {"pose": _POSE, "billboard": {"type": "boolean"}, "font_size": _NUM,
                        "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}}
_ENTITY = {"type": "object", "title": "foxglove.SceneEntity",
           "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                          "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
                          "metadata": {"type": "array", "items": {"type": "object", "properties": {
                              "key": {"type": "string"}, "value": {"type": "string"}}}},
                          "arrows": _ARR, "cubes": _ARR, "spheres": {"type": "array", "items": _SPHERE},
                          "cylinders": _ARR, "lines": _ARR, "triangles": _ARR,
                          "texts": {"type": "array", "items": _TEXT}, "models": _ARR}}
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object or reference frame",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}},
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "description": "A transform between two reference frames",
        "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}},
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate", "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {"deletions": _ARR, "entities": {"type": "array", "items": _ENTITY}}},
    "foxglove.Log": {
        "title": "foxglove.Log", "description": "A log message", "type": "object",
        "properties": {"timestamp": _TIME,
                       "level": {"type": "integer", "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, "
                                                                   "4 ERROR, 5 FATAL"},
                       "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                       "line": {"type": "integer", "minimum": 0}}},
}


def _time(t_us: int) -> dict[str, int]:
    t = max(int(t_us), 0)
    return {"sec": t // 1_000_000, "nsec": (t % 1_000_000) * 1000}


def _quat_xyzw(q_wxyz: Sequence[float]) -> dict[str, float]:
    return {"x": q_wxyz[1], "y": q_wxyz[2], "z": q_wxyz[3], "w": q_wxyz[0]}


_POSE_T = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":%s,"pose":{"position":{"x":%r,"y":%r,"z":%r},'
           '"orientation":{"x":%r,"y":%r,"z":%r,"w":%r}}}')
_TF_T = ('{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":%s,"child_frame_id":%s,'
         '"translation":{"x":%r,"y":%r,"z":%r},"rotation":{"x":%r,"y":%r,"z":%r,"w":%r}}')


VIEW_MAX_HZ = 50.0
"""The Foxglove pose and transform views keep at most this rate (display; the raw channels keep every sample)."""


def view_indices(t_us: NDArray[Any], max_hz: float = VIEW_MAX_HZ) -> NDArray[np.intp]:
    """Indices of the samples a view keeps: the first, then each one at least 1/``max_hz`` after the last kept
    (times in µs, in order)."""
    min_dt = round(1e6 / max_hz)
    keep: list[int] = []
    last = None
    for i, t in enumerate(np.asarray(t_us, dtype=np.int64).tolist()):
        if last is None or t - last >= min_dt:
            keep.append(i)
            last = t
    return np.array(keep, dtype=np.intp)


def _finite(*arrays: NDArray[Any]) -> bool:
    return all(bool(np.isfinite(a).all()) for a in arrays)


def _sec_nsec(t_us: NDArray[Any]) -> list[tuple[int, int]]:
    t = np.maximum(np.asarray(t_us, dtype=np.int64), 0)
    return list(zip((t // 1_000_000).tolist(), ((t % 1_000_000) * 1000).tolist(), strict=True))


def pose_in_frame(t_us: NDArray[Any], pos_m: NDArray[Any], q_wxyz: NDArray[Any] | None,
                  frame_id: str = WORLD_FRAME) -> list[tuple[int, dict[str, Any] | bytes]]:
    """``foxglove.PoseInFrame`` messages at :func:`view_indices` (identity orientation where ``q_wxyz`` is None);
    already JSON-encoded (a fast template) when every number is finite."""
    q = np.asarray(q_wxyz, dtype=float) if q_wxyz is not None else np.tile([1.0, 0.0, 0.0, 0.0], (len(t_us), 1))
    k = view_indices(t_us)
    t_us, pos_m, q = np.asarray(t_us)[k], np.asarray(pos_m, dtype=float).reshape(-1, 3)[k], q.reshape(-1, 4)[k]
    if _finite(pos_m, q):
        fid = json.dumps(frame_id)
        return [(t, (_POSE_T % (s, ns, fid, *p, qq[1], qq[2], qq[3], qq[0])).encode())
                for t, (s, ns), p, qq in zip(t_us.tolist(), _sec_nsec(t_us), pos_m.tolist(), q.tolist(), strict=True)]
    return [(t, {"timestamp": _time(t), "frame_id": frame_id,
                 "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": _quat_xyzw(qq)}})
            for t, p, qq in zip(t_us.tolist(), pos_m.tolist(), q.tolist(), strict=True)]


def frame_transform(t_us: NDArray[Any], pos_m: NDArray[Any], q_wxyz: NDArray[Any], child: str,
                    parent: str = WORLD_FRAME) -> list[tuple[int, dict[str, Any] | bytes]]:
    """``foxglove.FrameTransform`` messages parent → child at :func:`view_indices` (translation world, rotation
    R_WB); already JSON-encoded when every number is finite."""
    k = view_indices(t_us)
    t_us = np.asarray(t_us)[k]
    pos_m, q_wxyz = np.asarray(pos_m, dtype=float).reshape(-1, 3)[k], np.asarray(q_wxyz, dtype=float).reshape(-1, 4)[k]
    if _finite(pos_m, q_wxyz):
        pj, cj = json.dumps(parent), json.dumps(child)
        return [(t, (_TF_T % (s, ns, pj, cj, *p, q[1], q[2], q[3], q[0])).encode())
                for t, (s, ns), p, q in zip(t_us.tolist(), _sec_nsec(t_us), pos_m.tolist(), q_wxyz.tolist(),
                                            strict=True)]
    return [(t, {"timestamp": _time(t), "parent_frame_id": parent, "child_frame_id": child,
                 "translation": {"x": p[0], "y": p[1], "z": p[2]}, "rotation": _quat_xyzw(q)})
            for t, p, q in zip(t_us.tolist(), pos_m.tolist(), q_wxyz.tolist(), strict=True)]


def anchor_scene(t_us: int, ids: Sequence[Any], pos_m: NDArray[Any], radius_m: float = 0.15) -> dict[str, Any]:
    """One ``foxglove.SceneUpdate``: a sphere and a label per UWB anchor, in the world frame."""
    entities = []
    for aid, p in zip(ids, np.asarray(pos_m, dtype=float).tolist(), strict=True):
        pose = {"position": {"x": p[0], "y": p[1], "z": p[2]}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0,
                                                                              "w": 1.0}}
        label = {"position": {"x": p[0], "y": p[1], "z": p[2] + 2 * radius_m}, "orientation": pose["orientation"]}
        entities.append({
            "timestamp": _time(t_us), "frame_id": WORLD_FRAME, "id": f"anchor_{aid}",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": "anchor_id", "value": str(aid)}],
            "arrows": [], "cubes": [], "cylinders": [], "lines": [], "triangles": [], "models": [],
            "spheres": [{"pose": pose, "size": {"x": 2 * radius_m, "y": 2 * radius_m, "z": 2 * radius_m},
                         "color": {"r": 1.0, "g": 0.5, "b": 0.0, "a": 1.0}}],
            "texts": [{"pose": label, "billboard": True, "font_size": 14.0, "scale_invariant": True,
                       "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}, "text": f"anchor {aid}"}]})
    return {"deletions": [], "entities": entities}


def log_message(t_us: int, level: int, name: str, text: str) -> dict[str, Any]:
    """One ``foxglove.Log`` message (level 1 DEBUG … 5 FATAL)."""
    return {"timestamp": _time(t_us), "level": int(level), "message": text, "name": name, "file": "", "line": 0}


def software_version() -> str:
    """The installed version of this project (``unknown`` outside an installed tree)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("uwb-companion-stack")
    except PackageNotFoundError:
        return "unknown"


# ---- raw channels -------------------------------------------------------------------------------------------
def _json_type(dtype: np.dtype[Any]) -> str:
    return {"b": "boolean", "i": "integer", "u": "integer"}.get(dtype.kind, "number")


def raw_schema(ch: RawChannel, arrays: dict[str, NDArray[Any]]) -> dict[str, Any]:
    """The self-describing JSON schema of a raw channel (types and widths from the arrays written)."""
    props: dict[str, Any] = {}
    for name, key, desc in ch.fields:
        a = arrays[key]
        item: dict[str, Any] = {"type": _json_type(a.dtype)}
        for width in reversed(a.shape[1:]):
            item = {"type": "array", "items": item, "minItems": width, "maxItems": width}
        props[name] = {**item, "description": f"{desc} (array {key}, {a.dtype})"}
    return {"title": ch.schema, "description": ch.description, "type": "object", "properties": props,
            "required": [f[0] for f in ch.fields]}


def _clean(v: Any) -> Any:
    if isinstance(v, list):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("Infinity" if v > 0 else "-Infinity")
    return v


def _dumps(obj: Any) -> bytes:
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:
        return json.dumps({k: _clean(v) for k, v in obj.items()}, separators=(",", ":")).encode()


def _encode_column(a: NDArray[Any]) -> list[str] | None:
    """Each row of ``a`` as JSON text (a fast template), or None where the slow path must do it (non-finite
    floats, more than two dimensions)."""
    if a.ndim > 2 or (a.dtype.kind == "f" and not np.isfinite(a).all()):
        return None
    if a.dtype.kind == "b":
        a = a.astype(np.int8)
        conv = ("false", "true")
        if a.ndim == 1:
            return [conv[x] for x in a.tolist()]
        return ["[" + ",".join(conv[x] for x in row) + "]" for row in a.tolist()]
    one = "%r" if a.dtype.kind == "f" else "%d"
    if a.ndim == 1:
        return [one % x for x in a.tolist()]
    fmt = "[" + ",".join([one] * a.shape[1]) + "]"
    return [fmt % tuple(row) for row in a.tolist()]


def _encode_rows(ch: RawChannel, arrays: dict[str, NDArray[Any]]) -> list[bytes]:
    cols = [_encode_column(arrays[f[1]]) for f in ch.fields]
    if all(c is not None for c in cols):
        tmpl = "{" + ",".join(f"{json.dumps(f[0])}:%s" for f in ch.fields) + "}"
        return [(tmpl % parts).encode() for parts in zip(*cols, strict=True)]  # type: ignore[misc]
    names = [f[0] for f in ch.fields]
    return [_dumps(dict(zip(names, row, strict=True)))
            for row in zip(*(arrays[f[1]].tolist() for f in ch.fields), strict=True)]


def is_mcap(path: Path) -> bool:
    """True when the file starts with the MCAP magic."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def write_mcap(path: str | Path, raw: Sequence[RawChannel], arrays: dict[str, NDArray[Any]],
               views: Iterable[tuple[str, str, list[tuple[int, dict[str, Any] | bytes]]]],
               metadata: dict[str, dict[str, str]]) -> Path:
    """Write an MCAP flight log: the raw channels from ``arrays``, the view channels (topic, Foxglove schema
    name, [(t_us, message dict or JSON bytes)]), and the metadata records (``arrays`` is added: each array's
    dtype and shape). The file is written beside ``path`` and renamed into place."""
    from mcap.writer import CompressionType, Writer

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    shapes = {k: json.dumps([str(a.dtype), list(a.shape)]) for k, a in sorted(arrays.items())}
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="uwb-companion-stack " + software_version())
        for ch in raw:
            sid = w.register_schema(ch.schema, "jsonschema", json.dumps(raw_schema(ch, arrays)).encode())
            cid = w.register_channel(ch.topic, "json", sid)
            times = (np.maximum(arrays[ch.fields[0][1]].astype(np.int64), 0) * 1000).tolist() if ch.timed else None
            for seq, data in enumerate(_encode_rows(ch, arrays)):
                t_ns = times[seq] if times is not None else 0
                w.add_message(cid, t_ns, data, t_ns, seq)
        schema_ids: dict[str, int] = {}
        for topic, schema, msgs in views:
            if schema not in schema_ids:
                schema_ids[schema] = w.register_schema(schema, "jsonschema",
                                                       json.dumps(FOXGLOVE_SCHEMAS[schema]).encode())
            cid = w.register_channel(topic, "json", schema_ids[schema])
            for seq, (t_us, msg) in enumerate(msgs):
                t_ns = max(int(t_us), 0) * 1000
                w.add_message(cid, t_ns, msg if isinstance(msg, bytes) else _dumps(msg), t_ns, seq)
        for name, record in {**metadata, "arrays": shapes}.items():
            w.add_metadata(name, {str(k): str(v) for k, v in record.items()})
        w.finish()
    tmp.replace(p)
    return p


def read_mcap(path: str | Path, topics: Iterable[str] | None = None
              ) -> tuple[dict[str, tuple[str, list[dict[str, Any]]]], dict[str, dict[str, str]]]:
    """Read an MCAP file: {topic: (schema name, messages in sequence order)} for ``topics`` (all when None),
    and the metadata records. Raises :class:`McapLogError` on an unreadable file."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    p = Path(path)
    want = None if topics is None else set(topics)
    chans: dict[str, tuple[str, list[tuple[int, dict[str, Any]]]]] = {}
    try:
        with open(p, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    if want is None or ch.topic in want:
                        sch = summary.schemas.get(ch.schema_id)
                        chans[ch.topic] = (sch.name if sch else "", [])
            for schema, channel, msg in reader.iter_messages(topics=None if want is None else sorted(want),
                                                             log_time_order=False):
                entry = chans.setdefault(channel.topic, (schema.name if schema else "", []))
                entry[1].append((msg.sequence, json.loads(msg.data)))
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except FileNotFoundError:
        raise McapLogError(f"{p}: no such file") from None
    except (OSError, McapError, ValueError, EOFError, KeyError) as exc:
        raise McapLogError(f"{p}: cannot read as MCAP ({type(exc).__name__}: {exc})") from None
    out = {t: (s, [m for _, m in sorted(rows, key=lambda r: r[0])]) for t, (s, rows) in chans.items()}
    return out, meta


class LogArrays(dict):  # type: ignore[type-arg]
    """The arrays of an MCAP log by key, usable like the ``NpzFile`` of the ``.npz`` form (``in``, ``[]``,
    ``with``)."""

    def __enter__(self) -> LogArrays:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def arrays_from_channels(path: Path, raw: Sequence[RawChannel], chans: dict[str, tuple[str, list[dict[str, Any]]]],
                         meta: dict[str, dict[str, str]]) -> LogArrays:
    """Rebuild the arrays of the raw channels (dtype and trailing shape from the ``arrays`` metadata record).
    A key absent from the file is absent from the result (the format's reader decides whether it may be)."""
    shapes = meta.get("arrays", {})
    out = LogArrays()
    for ch in raw:
        msgs = chans.get(ch.topic, ("", []))[1]
        for name, key, _ in ch.fields:
            if key not in shapes:
                continue
            try:
                dtype_s, shape = json.loads(shapes[key])
                dtype = np.dtype(dtype_s)
                trailing = tuple(int(s) for s in shape[1:])
            except (ValueError, TypeError) as exc:
                raise McapLogError(f"{path}: bad 'arrays' metadata for {key!r} ({exc})") from None
            try:
                if msgs:
                    a = np.array([m[name] for m in msgs], dtype=dtype)
                else:
                    a = np.zeros((0, *trailing), dtype=dtype)
            except KeyError:
                raise McapLogError(f"{path}: a message on {ch.topic} has no field {name!r}") from None
            except (ValueError, TypeError) as exc:
                raise McapLogError(f"{path}: field {name!r} on {ch.topic} does not fit {dtype} "
                                   f"{trailing}: {exc}") from None
            if a.shape[1:] != trailing:
                raise McapLogError(f"{path}: field {name!r} on {ch.topic} has shape {a.shape[1:]}, "
                                   f"expected {trailing}")
            out[key] = a
    return out


def load_log_arrays(path: Path, raw: Sequence[RawChannel], error: type[Exception], what: str) -> LogArrays:
    """The arrays of a flight log written as MCAP (its raw channels plus ``meta_json`` from the ``flightlog``
    metadata record), for the format's own reader to validate; ``error(f"... not a {what} ...")`` if the file
    has no such record."""
    chans, meta = read_mcap(path, [c.topic for c in raw])
    if "flightlog" not in meta or "meta_json" not in meta["flightlog"]:
        raise error(f"{path}: not a {what} (MCAP without a 'flightlog' metadata record)")
    data = arrays_from_channels(path, raw, chans, meta)
    data["meta_json"] = np.frombuffer(meta["flightlog"]["meta_json"].encode("utf-8"), dtype=np.uint8)
    return data
