"""`TelemetryComponent`: the Zenoh publisher of the run, its read-only parameters and ground commands."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.runtime.components.failsafe import CommandHandler, FailsafePort
from companion.runtime.config import RuntimeConfig
from companion.telemetry import ParameterRegistry, ParamSpec, TelemetryPublisher

__all__ = ["TelemetryComponent"]


class TelemetryComponent:
    """Builds the publisher (``cmd/land`` → ``request_land``, wrapped by the failsafe's ground stream) when
    telemetry is on; `publisher` is None otherwise and before `build`."""

    def __init__(self, cfg: RuntimeConfig, *, session: Any, clock_us: Callable[[], int]) -> None:
        self._cfg = cfg
        self._session = session
        self._clock_us = clock_us
        self._publisher: TelemetryPublisher | None = None

    @property
    def enabled(self) -> bool:
        return self._cfg.companion.telemetry

    @property
    def publisher(self) -> TelemetryPublisher | None:
        return self._publisher

    def build(self, request_land: Callable[[], str], failsafe: FailsafePort) -> TelemetryPublisher:
        """The publisher (not yet open: the runtime runs its ``serve`` in the TaskGroup)."""
        c = self._cfg
        params = ParameterRegistry([
            ParamSpec("estimator/backend", c.companion.estimator, read_only=True),
            ParamSpec("estimator/mode", c.estimator.mode, read_only=True),
            ParamSpec("companion/odometry_hz", float(c.companion.odometry_hz), unit="Hz", read_only=True),
            ParamSpec("companion/setpoint_hz", float(c.companion.setpoint_hz), unit="Hz", read_only=True),
            ParamSpec("flight/pattern", c.flight.pattern, read_only=True),
        ])

        async def land(_args: dict[str, Any]) -> dict[str, Any]:
            return {"phase": request_land()}

        commands: dict[str, CommandHandler] = failsafe.ground_commands({"land": land})
        self._publisher = TelemetryPublisher(c.telemetry, params=params, commands=commands,
                                             clock_us=self._clock_us, session=self._session)
        return self._publisher
