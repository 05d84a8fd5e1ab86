"""The failsafe cores the task runs, injectable like the estimator backend: `FailsafeCores`, `PYTHON_CORES`.

``[failsafe] implementation`` / ``uwb-companion fly --failsafe-impl``: ``"python"`` runs the reference cores of
`companion.failsafe`; ``"c"`` runs the C99 float32 port of ``firmware_port`` (the launcher builds it,
`launcher.estimators.failsafe_cores`: the companion never imports ``firmware_port``). Both have the same call
signatures and return the same types, so `FailsafeTask` (``task.py``) does not know which one it drives.

`CoreRecorder` wraps a set of cores and keeps every call with its inputs and results (a *core log*);
`replay_core_log` feeds such a log, recorded in a closed-loop flight, through any set of cores: the lateral
estimator, the switching logic and the emergency controller each on their own replayed state (the supervisor sees
the replayed estimate's angles and speed), and returns their outputs next to the recorded ones.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from companion.failsafe import (
    LateralEstimate,
    LateralEstimator,
    emergency_command,
    relaxed_hover_tick,
    supervisor_step,
)
from companion.failsafe.propeller_loss import GlrPropellerLossDetector

__all__ = ["IMPLEMENTATIONS", "PYTHON_CORES", "CoreRecorder", "CoreReplay", "FailsafeCores", "replay_core_log",
           "select_cores"]

IMPLEMENTATIONS = ("python", "c")


@dataclass(frozen=True)
class FailsafeCores:
    """One implementation of the failsafe cores (the callables have the reference's signatures).

    Attributes
    ----------
    name : str — ``"python"`` | ``"c"`` (``[failsafe] implementation``).
    lateral_estimator : ``(params, bias_rad_s=None) -> estimator`` with ``propagate``, ``apply_update``,
        ``reset``, ``set_bias``, ``estimate``, ``bias_rad_s`` (`companion.failsafe.LateralEstimator`).
    emergency_command : `companion.failsafe.emergency_command`.
    supervisor_step : `companion.failsafe.supervisor_step`.
    relaxed_hover_tick : `companion.failsafe.relaxed_hover_tick`.
    glr_detector : ``(vehicle, params, esc) -> detector`` with ``advance``, ``step``, ``failed``, ``threshold``,
        ``reset_motor_model`` (`companion.failsafe.propeller_loss.GlrPropellerLossDetector`; the ``"glr"`` kind).
    """

    name: str
    lateral_estimator: Callable[..., Any]
    emergency_command: Callable[..., Any]
    supervisor_step: Callable[..., Any]
    relaxed_hover_tick: Callable[..., Any]
    glr_detector: Callable[..., Any] = GlrPropellerLossDetector


PYTHON_CORES = FailsafeCores("python", LateralEstimator, emergency_command, supervisor_step, relaxed_hover_tick,
                             GlrPropellerLossDetector)


class _RecordingEstimator:
    def __init__(self, rec: CoreRecorder, index: int, inner: Any) -> None:
        self._rec, self._i, self._inner = rec, index, inner

    @property
    def estimate(self) -> LateralEstimate:
        return self._inner.estimate

    @property
    def bias_rad_s(self) -> Any:
        return self._inner.bias_rad_s

    @property
    def params(self) -> Any:
        return self._inner.params

    def set_bias(self, bias_rad_s: Any) -> None:
        self._rec.calls.append(("set_bias", self._i, tuple(map(float, bias_rad_s))))
        self._inner.set_bias(bias_rad_s)

    def reset(self, update: Any, rates_rad_s: Any = None) -> None:
        rates = None if rates_rad_s is None else tuple(map(float, rates_rad_s))
        self._rec.calls.append(("reset", self._i, update, rates))
        self._inner.reset(update, rates_rad_s)

    def propagate(self, gyro_rad_s: Any, model_accel_rad_s2: Any, collective_m_s2: float) -> LateralEstimate:
        out = self._inner.propagate(gyro_rad_s, model_accel_rad_s2, collective_m_s2)
        self._rec.calls.append(("propagate", self._i, tuple(map(float, gyro_rad_s)),
                                tuple(map(float, model_accel_rad_s2)), float(collective_m_s2), out))
        return out

    def apply_update(self, update: Any, age_steps: int | None = None) -> LateralEstimate:
        out = self._inner.apply_update(update, age_steps)
        self._rec.calls.append(("apply_update", self._i, update, age_steps, out))
        return out


class _RecordingDetector:
    def __init__(self, rec: CoreRecorder, inner: Any) -> None:
        self._rec, self._inner = rec, inner

    @property
    def failed(self) -> frozenset[int]:
        return self._inner.failed

    @property
    def threshold(self) -> float:
        return self._inner.threshold

    def reset_motor_model(self, motor_speed_rad_s: Any) -> None:
        self._rec.calls.append(("detector_reset", tuple(map(float, motor_speed_rad_s))))
        self._inner.reset_motor_model(motor_speed_rad_s)

    def note_esc_current(self, speed_rad_s: Any, current_A: Any, airborne: bool = True) -> None:
        self._rec.calls.append(("detector_current", tuple(map(float, speed_rad_s)),
                                None if current_A is None else tuple(map(float, current_A)), bool(airborne)))
        self._inner.note_esc_current(speed_rad_s, current_A, airborne)

    def advance(self, gx: float, gy: float, gz: float, az: float, cmd: Any, dt_s: float, esc: Any = None,
                airborne: bool = True, a_xy: tuple[float, float] = (0.0, 0.0)) -> Any:
        out = self._inner.advance(gx, gy, gz, az, cmd, dt_s, esc, airborne, a_xy)
        self._rec.calls.append(("detector", (float(gx), float(gy), float(gz), float(az)), tuple(map(float, cmd)),
                                float(dt_s), None if esc is None else tuple(map(float, esc)), bool(airborne),
                                (float(a_xy[0]), float(a_xy[1])), out))
        return out


class CoreRecorder:
    """A `FailsafeCores` that forwards to ``inner`` and records every call in ``calls`` (the core log).

    Records: ``("estimator", i, params, bias)``, ``("set_bias", i, bias)``, ``("reset", i, update, rates)``,
    ``("propagate", i, gyro, model_accel, collective, estimate)``, ``("apply_update", i, update, age, estimate)``,
    ``("supervisor", state, inputs, now_s, params, new_state, actions)``,
    ``("emergency", estimate, params, descend, command)``; ``i`` numbers the estimators in creation order;
    ``("relaxed_table", table)`` once per table, then ``("relaxed", failed, memory, state, ref, params, dt_s,
    new_memory, command, chained)``; ``("glr_detector", vehicle, params, esc)``, ``("detector_reset", speeds)``,
    ``("detector_current", speeds, currents, airborne)`` (the GLR's ``note_esc_current``),
    ``("detector", (gx, gy, gz, az), cmd, dt_s, esc, airborne, a_xy, result)`` (the GLR's ``advance``).
    """

    def __init__(self, inner: FailsafeCores = PYTHON_CORES) -> None:
        self.inner = inner
        self.calls: list[tuple[Any, ...]] = []
        self._n = 0
        self._table: Any = None
        self._last_memory: Any = None

    def cores(self) -> FailsafeCores:
        """The recording cores to inject (``FailsafeTask(cfg, cores=recorder.cores())``)."""
        return replace(self.inner, lateral_estimator=self._estimator, emergency_command=self._emergency,
                       supervisor_step=self._supervisor, relaxed_hover_tick=self._relaxed,
                       glr_detector=self._detector)

    def _relaxed(self, table: Any, failed: frozenset[int], memory: Any, state: Any, ref: Any, params: Any,
                 dt_s: float) -> Any:
        if table is not self._table:
            self._table = table
            self.calls.append(("relaxed_table", table))
        new, cmd = self.inner.relaxed_hover_tick(table, failed, memory, state, ref, params, dt_s)
        chained = memory is self._last_memory  # the previous tick's memory (else a new episode's)
        self._last_memory = new
        self.calls.append(("relaxed", failed, memory, state, ref, params, float(dt_s), new, cmd, chained))
        return new, cmd

    def _detector(self, vehicle: Any, params: Any = None, esc: Any = None) -> _RecordingDetector:
        self.calls.append(("glr_detector", vehicle, params, esc))
        return _RecordingDetector(self, self.inner.glr_detector(vehicle, params, esc))

    def _estimator(self, params: Any, bias_rad_s: Any = None) -> _RecordingEstimator:
        bias = None if bias_rad_s is None else tuple(map(float, bias_rad_s))
        self.calls.append(("estimator", self._n, params, bias))
        self._n += 1
        return _RecordingEstimator(self, self._n - 1, self.inner.lateral_estimator(params, bias_rad_s))

    def _emergency(self, est: LateralEstimate, params: Any, *, descend: bool = False) -> Any:
        out = self.inner.emergency_command(est, params, descend=descend)
        self.calls.append(("emergency", est, params, bool(descend), out))
        return out

    def _supervisor(self, state: Any, inputs: Any, now_s: float, params: Any = None) -> Any:
        new, act = self.inner.supervisor_step(state, inputs, now_s, params)
        self.calls.append(("supervisor", state, inputs, float(now_s), params, new, act))
        return new, act


@dataclass
class CoreReplay:
    """Outputs of `replay_core_log`, call by call, each next to the recorded output (same order)."""

    estimates: list[tuple[LateralEstimate, LateralEstimate]]  # (recorded, replayed) per propagate / update
    supervisor: list[tuple[Any, Any]]                          # (recorded, replayed) SupervisorActions per step
    commands: list[tuple[Any, Any]]                            # (recorded, replayed) RateThrustCommand
    relaxed: list[tuple[Any, Any]] = field(default_factory=list)   # (recorded, replayed) (memory, MotorCommand)
    detector: list[tuple[Any, Any]] = field(default_factory=list)  # (recorded, replayed) GLR advance results


def replay_core_log(calls: list[tuple[Any, ...]], cores: FailsafeCores) -> CoreReplay:
    """Feed a core log (`CoreRecorder.calls`) through ``cores``, each core on its own replayed state.

    The estimators get the recorded inputs (gyro, model acceleration, collective, updates); the supervisor
    chains its own state and sees the recorded inputs with roll, pitch and speed taken from the replayed
    estimate (as the flight controller's ``fs_tick`` does); the emergency controller runs on the replayed
    estimate of the estimator most recently created; the relaxed-hover controller chains its own memory on the
    recorded states; the detector gets the recorded samples.
    """
    ests: list[Any] = []
    state: Any = None
    table: Any = None
    memory: Any = None
    det: Any = None
    out = CoreReplay([], [], [])
    for call in calls:
        kind = call[0]
        if kind == "estimator":
            ests.append(cores.lateral_estimator(call[2], call[3]))
        elif kind == "set_bias":
            ests[call[1]].set_bias(call[2])
        elif kind == "reset":
            ests[call[1]].reset(call[2], call[3])
        elif kind == "propagate":
            out.estimates.append((call[5], ests[call[1]].propagate(call[2], call[3], call[4])))
        elif kind == "apply_update":
            out.estimates.append((call[4], ests[call[1]].apply_update(call[2], call[3])))
        elif kind == "supervisor":
            if state is None:
                state = call[1]
            inputs = call[2]
            if ests:
                e = ests[-1].estimate
                inputs = replace(inputs, roll_rad=e.roll_rad, pitch_rad=e.pitch_rad, speed_m_s=e.speed_m_s)
            state, act = cores.supervisor_step(state, inputs, call[3], call[4])
            out.supervisor.append((call[6], act))
        elif kind == "emergency":
            est = ests[-1].estimate if ests else call[1]
            out.commands.append((call[4], cores.emergency_command(est, call[2], descend=call[3])))
        elif kind == "relaxed_table":
            table = call[1]
        elif kind == "relaxed":
            mem = memory if call[9] and memory is not None else call[2]  # a new episode starts from the log's
            memory, cmd = cores.relaxed_hover_tick(table, call[1], mem, call[3], call[4], call[5], call[6])
            out.relaxed.append(((call[7], call[8]), (memory, cmd)))
        elif kind == "glr_detector":
            det = cores.glr_detector(call[1], call[2], call[3])
        elif kind == "detector_reset":
            det.reset_motor_model(call[1])
        elif kind == "detector_current":
            det.note_esc_current(list(call[1]), None if call[2] is None else list(call[2]), call[3])
        elif kind == "detector":
            g = call[1]
            out.detector.append((call[7], det.advance(g[0], g[1], g[2], g[3], list(call[2]), call[3],
                                                      None if call[4] is None else list(call[4]), call[5],
                                                      call[6])))
    return out


def select_cores(implementation: str, cores: FailsafeCores | None) -> FailsafeCores:
    """The cores a `FailsafeTask` runs: ``cores`` if given (it must be the configured implementation), else the
    Python reference; ``"c"`` without injected cores is a `ConfigError` naming the launcher's entry point."""
    from companion.tomlconfig import ConfigError

    if cores is None:
        if implementation == "python":
            return PYTHON_CORES
        raise ConfigError(f"failsafe.implementation = {implementation!r}: the C failsafe is injected by the "
                          "launcher (launcher.estimators.failsafe_task, uwb-companion fly --failsafe-impl c); "
                          "this FailsafeTask was built without it")
    if cores.name != implementation:
        raise ConfigError(f"failsafe.implementation = {implementation!r} but the injected cores are "
                          f"{cores.name!r}")
    return cores
