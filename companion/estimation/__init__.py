"""UWB + IMU state estimation (pure core): the P6 EKF with the P5 attitude-reset correction, and the UKFA.

See `README.md` in this folder for the contract. Public API (mirrored by the C port, `firmware_port/`):

* state layout: `StateIdx`, `EkfState`, `ImuSample`, `RotorInput`, `Innovation`, `Reason`, `rotor_input`
* core verbs: `predict`, `update_accel`, `update_zero_velocity`, `update_range`, `scalar_update`,
  `sequential_update3`, `reset_attitude`, `finalize`
* runtime: `Ekf` (life cycle, time ordering, ground/flight phase, supervision), `Estimate`, `Phase`,
  `HealthSummary`
* configuration: `EstimatorConfig`, `EkfParams`, `VehicleParams`, `InitParams`, `SupervisorParams`,
  `PhaseParams`, `Mode`, `GateMode`, `QDiscretisation`, `UwbNoise`, `ekf_profile` (named tunings)
* offline: `replay`, `evaluate`
"""

from .ekf import NumericalError, finalize, predict, reset_attitude, scalar_update, sequential_update3
from .estimator import Ekf, Estimate, Phase
from .mm_accel import update_accel, update_zero_velocity
from .mm_uwb import update_range
from .params import (
    EKF_PROFILES,
    EkfParams,
    EstimatorConfig,
    GateMode,
    InitParams,
    Mode,
    PhaseParams,
    QDiscretisation,
    SupervisorParams,
    UwbNoise,
    VehicleParams,
    ekf_profile,
)
from .state import EkfState, ImuSample, Innovation, Reason, RotorInput, StateIdx, rotor_input
from .supervisor import HealthSummary

__all__ = [
    "StateIdx", "EkfState", "ImuSample", "RotorInput", "Innovation", "Reason", "rotor_input",
    "predict", "update_accel", "update_zero_velocity", "update_range", "scalar_update", "sequential_update3",
    "reset_attitude", "finalize", "NumericalError",
    "Ekf", "Estimate", "Phase", "HealthSummary",
    "EstimatorConfig", "EkfParams", "VehicleParams", "InitParams", "SupervisorParams", "PhaseParams", "Mode",
    "GateMode", "QDiscretisation", "UwbNoise", "EKF_PROFILES", "ekf_profile",
]
