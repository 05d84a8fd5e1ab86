"""The estimator backends the launcher can inject into the companion (`companion.runtime.estimators`).

``[companion] estimator`` / ``--estimator``: ``python`` → `companion.runtime.estimators.python_estimator` (the
reference EKF, or the UKFA with ``[estimator] filter = "ukfa"``); ``c`` → `firmware_port.backend.c_estimator`
(the C99 float32 port of the EKF; its host library is loaded only when selected).
"""

from __future__ import annotations

from companion.runtime.config import ConfigError, RuntimeConfig
from companion.runtime.estimators import EstimatorFactory, EstimatorLike, estimator_config, python_estimator

__all__ = ["estimator_factory", "c_estimator"]


def c_estimator(cfg: RuntimeConfig) -> EstimatorLike:
    """The C port for ``cfg`` (EKF only: ``[estimator] filter = "ukfa"`` is refused by the port)."""
    from firmware_port.backend import c_estimator as make

    return make(estimator_config(cfg), filter=cfg.estimator.filter)  # type: ignore[return-value]


def estimator_factory(cfg: RuntimeConfig) -> EstimatorFactory:
    """The factory of the backend ``cfg.companion.estimator`` names."""
    backend = cfg.companion.estimator
    if backend == "python":
        return python_estimator
    if backend == "c":
        return c_estimator
    raise ConfigError(f"companion.estimator = {backend!r}: expected 'python' or 'c'")
