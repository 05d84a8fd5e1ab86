"""A typed, validated, thread-safe parameter registry, served over Zenoh as ``<prefix>/<vehicle>/param/**``.

The runtime declares its tunables once (`ParamSpec`), reads them with `ParameterRegistry.get` on its own
thread and learns about changes through the publisher's ``on_param_change`` callback (delivered on the
event loop). Sets arrive on Zenoh threads; validation is pure and done under a lock, so a value is
either applied whole or refused with a reason (`ParameterError`).

Rules
-----
* The type is the type of the default: ``bool``, ``int``, ``float`` or ``str``. A float parameter takes
  any finite JSON number, an int parameter only integral numbers (``3`` or ``3.0``), a bool only
  ``true``/``false``, a str only strings. NaN and ±inf are always refused.
* ``minimum``/``maximum`` are inclusive bounds (numbers); ``choices`` a closed set of allowed values.
* ``read_only`` parameters can be read but never set.
* An optional ``validator(name, value) -> str | None`` per registry sees the candidate value and the
  current snapshot (``registry.snapshot()`` with the candidate in place) and returns a reason to refuse,
  for rules between parameters. It must be pure and fast (it runs on a Zenoh thread, under the lock).
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["ParamSpec", "ParameterRegistry", "ParameterError", "ParamValue"]

ParamValue = bool | int | float | str

_NAME = re.compile(r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$")


class ParameterError(ValueError):
    """A parameter get/set that was refused; ``reason`` is the one-line why."""

    def __init__(self, name: str, value: object, reason: str) -> None:
        super().__init__(f"{name} = {value!r}: {reason}")
        self.name, self.value, self.reason = name, value, reason


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: its name (key chunks, e.g. ``ekf/sigma_range_m``), default and constraints."""

    name: str
    default: ParamValue
    unit: str = ""
    description: str = ""
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[ParamValue, ...] = ()
    read_only: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"parameter name {self.name!r}: expected chunks of [A-Za-z0-9_.-] joined by '/'")
        if not isinstance(self.default, bool | int | float | str):
            raise ValueError(f"parameter {self.name}: default {self.default!r} is not bool, int, float or "
                             "str")
        err = self._check(self.default)
        if err:
            raise ValueError(f"parameter {self.name}: default {self.default!r} is invalid: {err}")

    @property
    def type_name(self) -> str:
        return type(self.default).__name__

    def coerce(self, value: object) -> ParamValue:
        """The candidate converted to the parameter's type, or `ParameterError` with the reason."""
        t = type(self.default)
        if t is bool:
            if not isinstance(value, bool):
                raise ParameterError(self.name, value, "expected true or false")
            v: ParamValue = value
        elif t is int:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParameterError(self.name, value, "expected an integer")
            if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
                raise ParameterError(self.name, value, "expected an integer")
            v = int(value)
        elif t is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParameterError(self.name, value, f"expected a number{self._unit()}")
            v = float(value)
        else:
            if not isinstance(value, str):
                raise ParameterError(self.name, value, "expected a string")
            v = value
        err = self._check(v)
        if err:
            raise ParameterError(self.name, value, err)
        return v

    def _unit(self) -> str:
        return f" in {self.unit}" if self.unit else ""

    def _check(self, v: ParamValue) -> str | None:
        if isinstance(v, float) and not math.isfinite(v):
            return "not a finite number"
        if self.choices and v not in self.choices:
            return f"expected one of {', '.join(map(repr, self.choices))}"
        if not isinstance(v, bool) and isinstance(v, int | float):
            if self.minimum is not None and v < self.minimum:
                return f"below the minimum {self.minimum:g}{self._unit()}"
            if self.maximum is not None and v > self.maximum:
                return f"above the maximum {self.maximum:g}{self._unit()}"
        return None

    def describe(self, value: ParamValue) -> dict[str, Any]:
        """The JSON object a get returns."""
        return {"name": self.name, "value": value, "default": self.default, "type": self.type_name,
                "unit": self.unit, "min": self.minimum, "max": self.maximum, "choices": list(self.choices),
                "read_only": self.read_only, "description": self.description}


class ParameterRegistry:
    """The parameters of one vehicle. Thread-safe; `get` is lock-free (a dict read under the GIL)."""

    def __init__(self, specs: Iterable[ParamSpec],
                 validator: Callable[[str, ParamValue, Mapping[str, ParamValue]], str | None] | None = None
                 ) -> None:
        self._specs: dict[str, ParamSpec] = {}
        for s in specs:
            if s.name in self._specs:
                raise ValueError(f"parameter {s.name} declared twice")
            self._specs[s.name] = s
        self._values: dict[str, ParamValue] = {s.name: s.default for s in self._specs.values()}
        self._lock = threading.Lock()
        self._validator = validator
        self._listeners: list[Callable[[str, ParamValue], None]] = []

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._specs)

    def names(self) -> list[str]:
        return list(self._specs)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ParameterError(name, None, "unknown parameter") from None

    def get(self, name: str) -> ParamValue:
        try:
            return self._values[name]
        except KeyError:
            raise ParameterError(name, None, "unknown parameter") from None

    def snapshot(self) -> dict[str, ParamValue]:
        with self._lock:
            return dict(self._values)

    def describe(self, name: str) -> dict[str, Any]:
        return self.spec(name).describe(self.get(name))

    def set(self, name: str, value: object) -> ParamValue:
        """Validate and apply; returns the stored value or raises `ParameterError` (nothing changes)."""
        spec = self.spec(name)
        if spec.read_only:
            raise ParameterError(name, value, "read-only parameter")
        v = spec.coerce(value)
        with self._lock:
            if self._validator is not None:
                candidate = dict(self._values)
                candidate[name] = v
                reason = self._validator(name, v, candidate)
                if reason:
                    raise ParameterError(name, value, reason)
            changed = self._values[name] != v or type(self._values[name]) is not type(v)
            self._values[name] = v
            listeners = list(self._listeners)
        if changed:
            for cb in listeners:
                cb(name, v)
        return v

    def add_listener(self, callback: Callable[[str, ParamValue], None]) -> Callable[[], None]:
        """Call ``callback(name, value)`` after every change (on the setter's thread); returns a remover."""
        with self._lock:
            self._listeners.append(callback)

        def remove() -> None:
            with self._lock:
                if callback in self._listeners:
                    self._listeners.remove(callback)
        return remove
