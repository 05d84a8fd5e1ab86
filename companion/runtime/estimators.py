"""The estimator backend as an injected dependency: `EstimatorLike`, `EstimatorFactory`, the Python factory.

The runtime never chooses an implementation by name: it is given an `EstimatorFactory` (a callable
``RuntimeConfig → EstimatorLike``) and calls it at start and on a restart. `python_estimator` builds the
reference `companion.estimation.Ekf` (the P6 EKF, or the P5 UKFA with ``[estimator] filter = "ukfa"``);
other backends (the C99 port in ``firmware_port``) provide their own factory and the launcher
(`launcher.estimators`) maps ``--estimator`` / ``[companion] estimator`` to one — ``companion`` never imports
them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from numpy.typing import ArrayLike

from companion.estimation import Ekf, EkfParams, EstimatorConfig, InitParams, Mode, VehicleParams
from companion.estimation.estimator import Estimate, Phase
from companion.estimation.params import ekf_profile
from companion.estimation.supervisor import HealthSummary
from companion.runtime.config import RuntimeConfig

__all__ = ["EstimatorLike", "EstimatorFactory", "estimator_config", "python_estimator"]


class _Resets(Protocol):
    @property
    def resets(self) -> Mapping[str, int]: ...


class EstimatorLike(Protocol):
    """What the runtime drives: the interface of `companion.estimation.Ekf` (and of the C port's ``CEkf``)."""

    params: EkfParams
    t_us: int | None
    phase: Phase
    state: Any
    #: ``state is not None``, without building the state (a backend's ``state`` may copy it out: the C port's)
    initialised: bool
    monitor: _Resets
    #: (t_us, anchor, range_m, accepted, nu, S, reason) of every applied range (the factory enables it)
    range_record: list[tuple[int, int, float, bool, float, float, str]] | None

    def push_imu(self, t_us: int, gyro_rad_s: ArrayLike, accel_m_s2: ArrayLike) -> bool: ...

    def push_esc(self, t_us: int, omega_rad_s: ArrayLike) -> bool: ...

    def push_range(self, t_us: int, anchor: int, range_m: float, std_m: float = math.nan) -> Any: ...

    def set_landed(self, landed: bool | None) -> None: ...

    def estimate(self) -> Estimate | None: ...

    def health(self) -> HealthSummary: ...


EstimatorFactory = Callable[[RuntimeConfig], EstimatorLike]


def estimator_config(cfg: RuntimeConfig) -> EstimatorConfig:
    """The estimator's configuration from the runtime's: airframe model, mode, yaw prior, anchors."""
    v = cfg.vehicle
    vehicle = VehicleParams(mass_kg=v.mass_kg, kappa_f_N_s2=v.kappa_f_N_s2, kappa_perp=v.kappa_perp,
                            kappa_par=v.kappa_par, n_rotors=v.n_rotors)
    ekf = ekf_profile(cfg.estimator.profile, mode=Mode(cfg.estimator.mode), vehicle=vehicle,
                      anchor_bias=cfg.estimator.anchor_bias,
                      anchor_bias_ground_z_m=(math.nan if cfg.estimator.anchor_bias_ground_z_m is None
                                              else float(cfg.estimator.anchor_bias_ground_z_m)))
    init = InitParams(yaw_prior_rad=cfg.estimator.yaw_prior_rad)
    return EstimatorConfig(ekf=ekf, init=init, anchors_W_m=[a.position_m for a in cfg.anchors])


def python_estimator(cfg: RuntimeConfig) -> Ekf:
    """The reference estimator (`companion.estimation.Ekf`, ``filter`` from ``[estimator]``), ranges recorded."""
    return Ekf(estimator_config(cfg), filter=cfg.estimator.filter, record_ranges=True)
