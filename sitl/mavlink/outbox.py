"""What the sans-I/O services hand back: messages to send, addressed to a link (or all links)."""

from __future__ import annotations

from typing import Any, NamedTuple

from uwbproto.mavlink import AUTOPILOT_COMPONENT_ID

ALL_LINKS: str | None = None


class Out(NamedTuple):
    """One outgoing message (immutable; a named tuple: one tuple construction, where a frozen dataclass set its
    four fields one ``object.__setattr__`` at a time).

    ``link`` is the link name (``"onboard"``, ``"gcs"``, ...) or ``None`` for every link. Either ``msg`` (a
    pymavlink message object of the project dialect) or ``raw`` = ``(msgid, crc_extra, payload)`` is set; raw
    payloads carry exact bytes (bytewise parameter values). ``compid`` is the sending component.
    """

    link: str | None
    msg: Any = None
    raw: tuple[int, int, bytes] | None = None
    compid: int = AUTOPILOT_COMPONENT_ID
