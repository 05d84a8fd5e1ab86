"""Validated reading of TOML configuration (scenarios, airframes).

Every value is read through a :class:`Section`, which knows the dotted path of the key and the file it came from,
so a bad file gets one clear line naming the key, the value and what was expected, e.g.::

    scenarios/bad.toml: uwb.rate_hz = -200: expected a number > 0 (Hz)

Unknown keys are errors too (a typo must not be silently ignored), with the closest known key suggested.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ConfigError", "Section", "read_toml", "merge_overrides"]


class ConfigError(ValueError):
    """A configuration file or override is invalid. ``str(err)`` is a single line meant for users."""


_REQUIRED = object()


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning syntax errors and missing files into :class:`ConfigError`."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def merge_overrides(base: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """Deep-merge ``overrides`` over ``base`` (tables merge key by key; other values replace)."""
    out = dict(base)
    for key, value in (overrides or {}).items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_overrides(out[key], value)
        else:
            out[key] = value
    return out


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class Section:
    """One TOML table being read; records which keys were consumed so that leftovers can be reported."""

    def __init__(self, data: Mapping[str, Any], source: str, path: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: {path or 'top level'} = {_show(data)}: expected a table")
        self._data = data
        self._source = source
        self._path = path
        self._used: set[str] = set()

    # -- helpers -----------------------------------------------------------------------------------------------
    def _where(self, key: str) -> str:
        return f"{self._path}.{key}" if self._path else key

    def error(self, key: str, value: Any, expected: str) -> ConfigError:
        """Build the one-line error for ``key``."""
        return ConfigError(f"{self._source}: {self._where(key)} = {_show(value)}: expected {expected}")

    def _get(self, key: str, default: Any, expected: str) -> Any:
        self._used.add(key)
        if key in self._data:
            return self._data[key]
        if default is _REQUIRED:
            raise ConfigError(f"{self._source}: {self._where(key)} is missing: expected {expected}")
        return default

    def has(self, key: str) -> bool:
        return key in self._data

    def keys(self) -> list[str]:
        """The keys present in this table (for free-form tables such as parameter overrides)."""
        return list(self._data)

    # -- scalars -----------------------------------------------------------------------------------------------
    def number(
        self,
        key: str,
        unit: str,
        default: Any = _REQUIRED,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
    ) -> float:
        """A finite real number in ``unit``, optionally bounded (``gt``: strictly greater, ``ge``, ``le``)."""
        bounds = []
        if gt is not None:
            bounds.append(f"> {gt:g}")
        if ge is not None:
            bounds.append(f">= {ge:g}")
        if le is not None:
            bounds.append(f"<= {le:g}")
        unit_text = f" ({unit})" if unit else ""
        expected = f"a number{' ' + ' and '.join(bounds) if bounds else ''}{unit_text}"
        value = self._get(key, default, expected)
        if value is default and default is not _REQUIRED:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.error(key, value, expected)
        if (gt is not None and not value > gt) or (ge is not None and not value >= ge) or (
            le is not None and not value <= le
        ):
            raise self.error(key, value, expected)
        return float(value)

    def integer(self, key: str, default: Any = _REQUIRED, *, ge: int | None = None, le: int | None = None) -> int:
        bounds = [f">= {ge}" if ge is not None else "", f"<= {le}" if le is not None else ""]
        bound_text = " and ".join(b for b in bounds if b)
        expected = f"an integer{' ' + bound_text if bound_text else ''}"
        value = self._get(key, default, expected)
        if value is default and default is not _REQUIRED:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, value, expected)
        if (ge is not None and value < ge) or (le is not None and value > le):
            raise self.error(key, value, expected)
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self._get(key, default, "true or false")
        if not isinstance(value, bool):
            raise self.error(key, value, "true or false")
        return value

    def string(self, key: str, default: Any = _REQUIRED, *, choices: Sequence[str] | None = None) -> str:
        expected = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        value = self._get(key, default, expected)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            raise self.error(key, value, expected)
        return value

    def vector(
        self, key: str, n: int | None, unit: str, default: Any = _REQUIRED, *, ge: float | None = None
    ) -> np.ndarray:
        """A list of ``n`` finite numbers (any length if ``n`` is None) as a float64 array."""
        size = f"{n} " if n is not None else ""
        bound = f" each >= {ge:g}" if ge is not None else ""
        expected = f"a list of {size}numbers{bound} ({unit})" if unit else f"a list of {size}numbers{bound}"
        value = self._get(key, default, expected)
        if value is default and default is not _REQUIRED:
            return np.array(value, dtype=float)
        if not isinstance(value, list) or (n is not None and len(value) != n):
            raise self.error(key, value, expected)
        for item in value:
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                raise self.error(key, value, expected)
            if ge is not None and item < ge:
                raise self.error(key, value, expected)
        return np.array(value, dtype=float)

    def matrix(self, key: str, shape: tuple[int, int], unit: str, default: Any = _REQUIRED) -> np.ndarray:
        rows, cols = shape
        expected = f"a {rows}x{cols} list of lists of numbers ({unit})"
        value = self._get(key, default, expected)
        if value is default and default is not _REQUIRED:
            return np.array(value, dtype=float)
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise self.error(key, value, expected) from None
        if arr.shape != shape or not np.all(np.isfinite(arr)):
            raise self.error(key, value, expected)
        return arr

    # -- nesting -----------------------------------------------------------------------------------------------
    def table(self, key: str, *, required: bool = False) -> Section:
        """A sub-table (an empty one if absent and not required)."""
        value = self._get(key, _REQUIRED if required else {}, "a table")
        if not isinstance(value, Mapping):
            raise self.error(key, value, "a table")
        return Section(value, self._source, self._where(key))

    def tables(self, key: str) -> list[Section]:
        """An array of tables (``[[key]]``); empty if absent."""
        value = self._get(key, [], "an array of tables")
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.error(key, value, "an array of tables ([[...]])")
        return [Section(v, self._source, f"{self._where(key)}[{i}]") for i, v in enumerate(value)]

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        return self._get(key, default, "a value")

    def finish(self) -> None:
        """Raise on keys that were never read (typos, misplaced keys), suggesting the closest known one."""
        unknown = [k for k in self._data if k not in self._used]
        if unknown:
            key = unknown[0]
            close = difflib.get_close_matches(key, sorted(self._used), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            known = ", ".join(sorted(self._used))
            raise ConfigError(
                f"{self._source}: {self._where(key)} is not a known key{hint}; known keys here: {known}"
            )
