"""Zenoh key expressions of the telemetry layer: ``<prefix>/<vehicle>/<topic>``.

Every key this package publishes, declares or serves is built here, and `parse_key` is the one inverse.

==========================  ==============  ==================================================
key                         kind            payload
==========================  ==============  ==================================================
<p>/<v>/est/state           put             `StateRecord`, fixed layout (records.py)
<p>/<v>/est/health          put             `HealthRecord`, JSON
<p>/<v>/uwb/range           put             `RangeRecord`, fixed layout
<p>/<v>/traj/active         put             `TrajectoryRecord`, fixed layout
<p>/<v>/traj/setpoint       put             `SetpointRecord`, fixed layout
<p>/<v>/failsafe/state      put             `FailsafeRecord`, fixed layout
<p>/<v>/vehicle/status      put             `VehicleRecord`, fixed layout
<p>/<v>/sched/stats         put             `SchedRecord`, fixed layout (count + entries)
<p>/<v>/log/event           put             `EventRecord`, fixed layout (+ UTF-8 strings)
<p>/<v>/alive               liveliness      token held while the publisher session is open
<p>/<v>/status              queryable       JSON snapshot
<p>/<v>/param/<name>        queryable       JSON get / set (payload = new value)
<p>/<v>/cmd/<name>          queryable       JSON command (payload = arguments)
==========================  ==============  ==================================================

Zenoh's rules for a chunk: non-empty, no ``/``, none of ``* $ ? #``. The prefix may have several chunks
(``lab/uwb``); the vehicle id is exactly one chunk.
"""

from __future__ import annotations

from enum import StrEnum
from typing import NamedTuple

__all__ = [
    "Topic",
    "KeyParts",
    "ALIVE",
    "STATUS",
    "PARAM",
    "CMD",
    "check_chunk",
    "check_prefix",
    "topic_key",
    "alive_key",
    "status_key",
    "param_key",
    "cmd_key",
    "parse_key",
    "KeyExprError",
]

ALIVE = "alive"
STATUS = "status"
PARAM = "param"
CMD = "cmd"

_FORBIDDEN = set("*$?#/")


class Topic(StrEnum):
    """The published streams; the value is the key suffix after ``<prefix>/<vehicle>/``."""

    STATE = "est/state"
    HEALTH = "est/health"
    RANGE = "uwb/range"
    TRAJECTORY = "traj/active"
    SETPOINT = "traj/setpoint"
    FAILSAFE = "failsafe/state"
    VEHICLE = "vehicle/status"
    SCHED = "sched/stats"
    EVENT = "log/event"


class KeyParts(NamedTuple):
    """A parsed key: ``prefix`` (one or more chunks), ``vehicle`` (one chunk), ``suffix`` (the rest)."""

    prefix: str
    vehicle: str
    suffix: str

    @property
    def topic(self) -> Topic | None:
        """The `Topic` of the suffix, or None for alive/status/param/cmd keys."""
        try:
            return Topic(self.suffix)
        except ValueError:
            return None


class KeyExprError(ValueError):
    """A key expression or chunk that does not follow the telemetry layout."""


def check_chunk(value: str, what: str) -> str:
    """Return `value` if it is a valid single key chunk, else raise `KeyExprError` naming `what`."""
    if not isinstance(value, str) or not value:
        raise KeyExprError(f"{what} = {value!r}: expected a non-empty key chunk")
    bad = sorted(_FORBIDDEN.intersection(value))
    if bad:
        raise KeyExprError(f"{what} = {value!r}: a key chunk may not contain {' '.join(bad)}")
    if value != value.strip():
        raise KeyExprError(f"{what} = {value!r}: a key chunk may not start or end with white space")
    return value


def check_prefix(prefix: str, what: str = "prefix") -> str:
    """Return `prefix` if it is one or more valid chunks joined by ``/``."""
    if not isinstance(prefix, str) or not prefix:
        raise KeyExprError(f"{what} = {prefix!r}: expected key chunks like 'uwb' or 'lab/uwb'")
    for chunk in prefix.split("/"):
        if not chunk:
            raise KeyExprError(f"{what} = {prefix!r}: no leading, trailing or double '/' allowed")
        try:
            check_chunk(chunk, what)
        except KeyExprError as err:
            raise KeyExprError(f"{what} = {prefix!r}: {str(err).split(': ', 1)[1]}") from None
    return prefix


def topic_key(prefix: str, vehicle: str, topic: Topic) -> str:
    """``<prefix>/<vehicle>/<topic>``, e.g. ``uwb/1/est/state``."""
    return f"{prefix}/{vehicle}/{Topic(topic).value}"


def alive_key(prefix: str, vehicle: str) -> str:
    """Liveliness token key ``<prefix>/<vehicle>/alive`` (``vehicle='*'`` for all)."""
    return f"{prefix}/{vehicle}/{ALIVE}"


def status_key(prefix: str, vehicle: str) -> str:
    """Status queryable ``<prefix>/<vehicle>/status``."""
    return f"{prefix}/{vehicle}/{STATUS}"


def param_key(prefix: str, vehicle: str, name: str = "**") -> str:
    """Parameter queryable ``<prefix>/<vehicle>/param/<name>`` (``**`` = all)."""
    return f"{prefix}/{vehicle}/{PARAM}/{name}"


def cmd_key(prefix: str, vehicle: str, name: str = "**") -> str:
    """Command queryable ``<prefix>/<vehicle>/cmd/<name>``."""
    return f"{prefix}/{vehicle}/{CMD}/{name}"


_SUFFIXES = sorted([t.value for t in Topic] + [ALIVE, STATUS], key=len, reverse=True)


def parse_key(key: str) -> KeyParts:
    """Split a concrete key into prefix, vehicle and suffix.

    The suffix is a `Topic` value, ``alive``, ``status``, ``param/<name>`` or ``cmd/<name>``. Raises
    `KeyExprError` for anything else.
    """
    key = str(key)
    chunks = key.split("/")
    for suffix in _SUFFIXES:
        n = suffix.count("/") + 1
        if len(chunks) >= n + 2 and "/".join(chunks[-n:]) == suffix:
            head = chunks[:-n]
            return KeyParts("/".join(head[:-1]), head[-1], suffix)
    for i in range(2, len(chunks) - 1):
        if chunks[i] in (PARAM, CMD):
            return KeyParts("/".join(chunks[: i - 1]), chunks[i - 1], "/".join(chunks[i:]))
    raise KeyExprError(f"key {key!r}: not <prefix>/<vehicle>/<topic> with a known topic "
                    f"({', '.join(t.value for t in Topic)}, alive, status, param/*, cmd/*)")
