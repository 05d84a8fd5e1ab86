"""MAVLink's log protocol (mavlink.io "Downloading Logs"), as PX4's ``mavlink_log_handler`` serves its ``.ulg`` files.

- LOG_REQUEST_LIST(start, end) → one LOG_ENTRY per log with ``start <= id <= end`` (ids 0..n-1, oldest first, as
  PX4 numbers them; ``num_logs``, ``last_log_num`` = n-1, ``time_utc`` = the file's modification time in s,
  ``size`` in bytes); with no logs a single LOG_ENTRY with ``id = num_logs = 0``.
- LOG_REQUEST_DATA(id, ofs, count) → LOG_DATA chunks of 90 bytes from ``ofs`` until ``count`` bytes (or the end of
  the file) are sent, ``chunks_per_tick`` per :meth:`LogService.on_tick` (the link's share, as PX4 paces them by
  link bandwidth); an offset at or past the end, or an unknown id, is answered with one LOG_DATA of count 0.
  A new request replaces the running one.
- LOG_REQUEST_END stops a transfer; LOG_ERASE stops it and deletes every finished log.

Sans-I/O apart from reading the files the :class:`LogStore` lists (the vehicle's :class:`sitl.ulog.VehicleLogger`);
without a store the vehicle has no logs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from sitl.mavlink.outbox import Out
from uwbproto.dialect import uwb as d

log = logging.getLogger("sitl.mavlink")

LOG_DATA_CHUNK_BYTES = 90


class LogStore(Protocol):
    def closed_logs(self) -> list[Path]: ...
    def erase(self) -> int: ...


@dataclass(slots=True)
class _Transfer:
    link: str
    log_id: int
    data: bytes
    ofs: int
    end: int


class LogService:
    """LOG_* requests addressed to ``system_id``/``component_id`` (or component 0)."""

    HANDLED = frozenset({"LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE"})

    def __init__(self, system_id: int, component_id: int, store: LogStore | None = None, *,
                 chunks_per_tick: int = 8) -> None:
        if chunks_per_tick < 1:
            raise ValueError(f"chunks_per_tick must be >= 1, got {chunks_per_tick}")
        self.system_id = system_id
        self.component_id = component_id
        self.store = store
        self.chunks_per_tick = chunks_per_tick
        self._transfer: _Transfer | None = None
        self.erased = 0

    def _logs(self) -> list[Path]:
        return self.store.closed_logs() if self.store is not None else []

    def _for_us(self, msg: Any) -> bool:
        return msg.target_system == self.system_id and msg.target_component in (self.component_id, 0)

    def on_message(self, rec: Any, link: str, now_us: int) -> list[Out]:
        msg = rec.msg
        if not self._for_us(msg):
            return []
        kind = msg.get_type()
        if kind == "LOG_REQUEST_LIST":
            return self._list(link, int(msg.start), int(msg.end))
        if kind == "LOG_REQUEST_DATA":
            return self._request_data(link, int(msg.id), int(msg.ofs), int(msg.count))
        if kind == "LOG_REQUEST_END":
            self._transfer = None
            return []
        # LOG_ERASE
        self._transfer = None
        if self.store is not None:
            self.erased += self.store.erase()
        return []

    def _list(self, link: str, start: int, end: int) -> list[Out]:
        logs = self._logs()
        n = len(logs)
        if n == 0:
            return [Out(link, msg=d.MAVLink_log_entry_message(0, 0, 0, 0, 0))]
        outs = []
        for i in range(max(start, 0), min(end, n - 1) + 1):
            try:
                st = logs[i].stat()
            except OSError:
                continue  # erased meanwhile
            outs.append(Out(link, msg=d.MAVLink_log_entry_message(i, n, n - 1, int(st.st_mtime) & 0xFFFFFFFF,
                                                                  st.st_size & 0xFFFFFFFF)))
        return outs

    def _request_data(self, link: str, log_id: int, ofs: int, count: int) -> list[Out]:
        logs = self._logs()
        self._transfer = None
        data = b""
        if 0 <= log_id < len(logs):
            try:
                data = logs[log_id].read_bytes()
            except OSError as err:
                log.warning("log %d could not be read: %s", log_id, err)
        if not data or ofs >= len(data):
            return [Out(link, msg=d.MAVLink_log_data_message(log_id & 0xFFFF, ofs & 0xFFFFFFFF, 0,
                                                             bytes(LOG_DATA_CHUNK_BYTES)))]
        self._transfer = _Transfer(link, log_id, data, ofs, min(len(data), ofs + max(count, 0)))
        return self.on_tick(0)

    def on_tick(self, now_us: int) -> list[Out]:
        tr = self._transfer
        if tr is None:
            return []
        outs = []
        for _ in range(self.chunks_per_tick):
            chunk = tr.data[tr.ofs:min(tr.ofs + LOG_DATA_CHUNK_BYTES, tr.end)]
            outs.append(Out(tr.link, msg=d.MAVLink_log_data_message(
                tr.log_id & 0xFFFF, tr.ofs, len(chunk), chunk.ljust(LOG_DATA_CHUNK_BYTES, b"\0"))))
            tr.ofs += len(chunk)
            if tr.ofs >= tr.end:
                self._transfer = None
                break
        return outs

    @property
    def transferring(self) -> bool:
        return self._transfer is not None
