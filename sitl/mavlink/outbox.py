"""What the sans-I/O services hand back: messages to send, addressed to a link (or all links)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from uwbproto.mavlink import AUTOPILOT_COMPONENT_ID

ALL_LINKS: str | None = None


@dataclass(frozen=True, slots=True)
class Out:
    """One outgoing message.

    ``link`` is the link name (``"onboard"``, ``"gcs"``, ...) or ``None`` for every link. Either ``msg`` (a
    pymavlink message object of the project dialect) or ``raw`` = ``(msgid, crc_extra, payload)`` is set; raw
    payloads carry exact bytes (bytewise parameter values). ``compid`` is the sending component.
    """

    link: str | None
    msg: Any = None
    raw: tuple[int, int, bytes] | None = None
    compid: int = AUTOPILOT_COMPONENT_ID
