"""On-board failsafe cores (pure: numpy/scipy/stdlib, no I/O, no clocks, no global RNG).

- [P4] emergency hover and crash landing when the position feedback loop breaks: :class:`LateralEstimator`
  (gyro dead-reckoning with delay-compensated EKF updates), :func:`emergency_command` (braking law, (4.30)),
  the table-driven supervisor :func:`supervisor_step` (NORMAL → EMERGENCY_HOVER → CRASH_LANDING → IDLE /
  MOTORS_OFF, entry gate, hand-back, data-channel loss → controlled landing).
- [P3] relaxed hover after propeller loss: :class:`PropellerLossDetector`, the precomputed
  :func:`failure_table` (hover solution, reduced-attitude linearisation, LQR per failed set) and
  :func:`relaxed_hover_tick` (per-motor thrust / speed commands).

See ``companion/failsafe/README.md`` for the contract (rates, inputs, outputs) and ``docs/failsafe.md`` for
the decisions and measured figures.
"""

from companion.failsafe.emergency_controller import (
    RateThrustCommand,
    braking_closed_loop_poles,
    calibrate_thrust_factors,
    emergency_command,
)
from companion.failsafe.hover_solution import HoverGuess, HoverSolution, conventional_hover, solve_hover
from companion.failsafe.lateral_estimator import (
    GyroBiasCalibrator,
    LateralEstimate,
    LateralEstimator,
    OffboardUpdate,
    moment_accel_from_forces,
    rate_loop_accel,
    steady_rate_error,
)
from companion.failsafe.multicopter import Multicopter
from companion.failsafe.params import (
    GRAVITY_M_S2,
    EmergencyParams,
    LateralEstimatorParams,
    MulticopterParams,
    PropellerLossParams,
    RelaxedHoverParams,
    SupervisorParams,
    hummingbird,
)
from companion.failsafe.propeller_loss import PropellerLossDetector, PropellerLossOutput
from companion.failsafe.reduced_attitude import ReducedAttitudeModel, linearise
from companion.failsafe.relaxed_hover import (
    MotorCommand,
    PositionReference,
    RelaxedHoverMemory,
    RelaxedHoverPhase,
    VehicleState,
    relaxed_hover_step,
    relaxed_hover_tick,
)
from companion.failsafe.supervisor import (
    Controller,
    Mode,
    Reason,
    SupervisorActions,
    SupervisorInputs,
    SupervisorState,
    TransitionEvent,
    initial_state,
)
from companion.failsafe.supervisor import step as supervisor_step
from companion.failsafe.tables import FailureCase, failure_table, feasible_failure_sets

__all__ = [
    "GRAVITY_M_S2",
    "Controller",
    "EmergencyParams",
    "FailureCase",
    "GyroBiasCalibrator",
    "HoverGuess",
    "HoverSolution",
    "LateralEstimate",
    "LateralEstimator",
    "LateralEstimatorParams",
    "Mode",
    "MotorCommand",
    "Multicopter",
    "MulticopterParams",
    "OffboardUpdate",
    "PositionReference",
    "PropellerLossDetector",
    "PropellerLossOutput",
    "PropellerLossParams",
    "RateThrustCommand",
    "Reason",
    "ReducedAttitudeModel",
    "RelaxedHoverMemory",
    "RelaxedHoverParams",
    "RelaxedHoverPhase",
    "SupervisorActions",
    "SupervisorInputs",
    "SupervisorParams",
    "SupervisorState",
    "TransitionEvent",
    "VehicleState",
    "braking_closed_loop_poles",
    "calibrate_thrust_factors",
    "conventional_hover",
    "emergency_command",
    "failure_table",
    "feasible_failure_sets",
    "hummingbird",
    "initial_state",
    "linearise",
    "moment_accel_from_forces",
    "rate_loop_accel",
    "relaxed_hover_step",
    "relaxed_hover_tick",
    "solve_hover",
    "steady_rate_error",
    "supervisor_step",
]
