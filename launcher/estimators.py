"""The estimator backends the launcher can inject into the companion (`companion.runtime.estimators`).

``[companion] estimator`` / ``--estimator``: ``python`` → `companion.runtime.estimators.python_estimator` (the
reference EKF, or the UKFA with ``[estimator] filter = "ukfa"``); ``c`` → `firmware_port.backend.c_estimator`
(the C99 float32 port of the EKF; its host library is loaded only when selected).

``[failsafe] implementation`` / ``--failsafe-impl``: ``python`` → `companion.failsafe_runtime.cores.PYTHON_CORES`;
``c`` → `c_failsafe_cores` (``firmware_port.fs_backend``: the C99 float32 [P4] lateral estimator, emergency
controller and switching logic, the [P3] relaxed-hover controller on the runtime's failure table, the GLR
propeller-loss detector (single propellers); the ``"residual"`` detector kind stays the Python one).
`failsafe_task` builds the runtime's `FailsafeTask` with the configured cores.
"""

from __future__ import annotations

from typing import Any

from companion.failsafe_runtime.config import FailsafeConfig
from companion.failsafe_runtime.cores import PYTHON_CORES, FailsafeCores
from companion.failsafe_runtime.task import FailsafeTask
from companion.runtime.config import ConfigError, RuntimeConfig
from companion.runtime.estimators import EstimatorFactory, EstimatorLike, estimator_config, python_estimator

__all__ = ["c_estimator", "c_failsafe_cores", "estimator_factory", "failsafe_cores", "failsafe_task"]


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


def c_failsafe_cores() -> FailsafeCores:
    """The C port's failsafe cores; a `ConfigError` if its host library cannot be loaded (not built)."""
    import subprocess

    try:
        from firmware_port import fs_backend

        fs_backend.library()
    except (ImportError, OSError, RuntimeError, subprocess.CalledProcessError) as err:
        why = f"its build failed: {err.stderr.splitlines()[0] if err.stderr else err}" \
            if isinstance(err, subprocess.CalledProcessError) else str(err)
        raise ConfigError(f"failsafe.implementation = 'c': the C failsafe library is not available ({why}); "
                          "build it with pip install -e . (a C compiler is needed) or use 'python'") from None
    return FailsafeCores("c", fs_backend.LateralEstimatorC, fs_backend.emergency_command, fs_backend.step,
                         fs_backend.relaxed_hover_tick, fs_backend.GlrDetectorC)


def failsafe_cores(fs: FailsafeConfig) -> FailsafeCores:
    """The cores ``fs.implementation`` names."""
    if fs.implementation == "python":
        return PYTHON_CORES
    if fs.implementation == "c":
        return c_failsafe_cores()
    raise ConfigError(f"failsafe.implementation = {fs.implementation!r}: expected 'python' or 'c'")


def failsafe_task(fs: FailsafeConfig, **kw: Any) -> FailsafeTask:
    """`FailsafeTask(fs, **kw)` running the cores of ``fs.implementation``."""
    return FailsafeTask(fs, cores=failsafe_cores(fs), **kw)
