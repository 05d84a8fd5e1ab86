"""The companion's MAVLink 2 signing key file (the I/O edge; parsing and the permission rule are in
:mod:`uwbproto.framing`).

A key file holds the 32-byte key as 64 hexadecimal digits and must be readable by its owner only (``chmod 600``):
:func:`load_signing_key` refuses anything else with a one-line :class:`SigningKeyError` naming the file.
"""

from __future__ import annotations

import os
from pathlib import Path

from uwbproto.framing import key_permission_problem, parse_signing_key, signing_timestamp_from_unix

__all__ = ["SigningKeyError", "load_signing_key", "signing_timestamp_from_unix"]


class SigningKeyError(ValueError):
    """A signing key file that must not be used (the message names the file and the reason)."""


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """The key in ``path``; :class:`SigningKeyError` if it is missing, malformed or readable by others."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        data = p.read_bytes()
    except OSError as err:
        raise SigningKeyError(f"signing key file {p}: {err.strerror or err}") from None
    problem = key_permission_problem(mode) if os.name == "posix" else None
    if problem is not None:
        raise SigningKeyError(f"signing key file {p}: {problem}")
    try:
        return parse_signing_key(data)
    except ValueError as err:
        raise SigningKeyError(f"signing key file {p}: {err}") from None
