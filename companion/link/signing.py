"""The companion's MAVLink 2 signing key file: the names the link uses for the one key-file reader of
:mod:`uwbproto.framing` (the vehicle uses the same one).

A key file holds the 32-byte key as 64 hexadecimal digits and must be readable by its owner only (``chmod 600``):
:func:`load_signing_key` refuses anything else with a one-line :class:`SigningKeyError` naming the file.
"""

from __future__ import annotations

from uwbproto.framing import SigningFileError, load_signing_key, signing_timestamp_from_unix

__all__ = ["SigningKeyError", "load_signing_key", "signing_timestamp_from_unix"]

SigningKeyError = SigningFileError
"""The companion's name for :class:`uwbproto.framing.SigningFileError` (one reader, one error type)."""
