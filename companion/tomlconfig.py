"""The one error type and the one TOML reader of every companion configuration table.

`companion.runtime.config` (the ``[companion]``, ``[link]``, ... tables), `companion.telemetry.config`
(``[telemetry]``) and `companion.failsafe_runtime.config` (``[failsafe]``) read the same file; they share
`ConfigError` so that a caller catches one type, and `read_toml` so that a missing or malformed file gets the
same one-line message everywhere.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "read_toml"]


class ConfigError(ValueError):
    """A configuration value that is missing, of the wrong type or out of range (one-line message)."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """The parsed document of `path`; `ConfigError` naming the file when it is missing or not TOML."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML ({err})") from None
