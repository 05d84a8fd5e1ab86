"""The companion runtime: the asyncio process that closes the loop — MAVLink link, the EKF on every
IMU sample, ODOMETRY to PX4, P1 trajectories in OFFBOARD, Zenoh telemetry, the flight log.

    from companion.runtime import Companion, FlightRecorder, RuntimeConfig, load_config, run

    rec = FlightRecorder()
    report = await run(load_config("vehicle.toml"), "udpin://0.0.0.0:14540", recorder=rec)
    rec.save("flight.npz")

See ``README.md`` in this folder (tasks, rates, decisions, the flight-log format).
"""

from companion.runtime.app import Companion, Progress, RunReport, VehicleNotFound, run
from companion.runtime.components.failsafe import (
    FailsafeHost,
    FailsafeInputs,
    FailsafePort,
    FailsafeSettings,
    NullFailsafe,
)
from companion.runtime.config import (
    ESTIMATOR_BACKENDS,
    AnchorConfig,
    CompanionConfig,
    ConfigError,
    EstimatorSettings,
    FlightConfig,
    LinkSettings,
    RuntimeConfig,
    VehicleModel,
    config_from_mapping,
    load_config,
)
from companion.runtime.estimators import EstimatorFactory, EstimatorLike, estimator_config, python_estimator
from companion.runtime.flight import FlightDirector, FlightOutcome, FlightPhase, Setpoint
from companion.runtime.flightlog import CompanionLog, CompanionLogError, FlightRecorder, load_log
from companion.runtime.mission import Leg, pattern_legs, plan_goto
from companion.runtime.scheduler import Scheduler, TaskMeter, TaskSnapshot
from companion.runtime.summary import FlightSummary, plot, summarize

__all__ = [
    "Companion", "FailsafeHost", "FailsafeInputs", "FailsafePort", "FailsafeSettings", "NullFailsafe", "Progress",
    "RunReport", "VehicleNotFound", "run", "EstimatorFactory", "EstimatorLike", "estimator_config",
    "python_estimator", "ESTIMATOR_BACKENDS", "AnchorConfig", "CompanionConfig", "ConfigError",
    "EstimatorSettings", "FlightConfig", "LinkSettings", "RuntimeConfig", "VehicleModel",
    "config_from_mapping", "load_config", "FlightDirector", "FlightOutcome", "FlightPhase", "Setpoint",
    "CompanionLog", "CompanionLogError", "FlightRecorder", "load_log", "Leg", "pattern_legs", "plan_goto",
    "Scheduler", "TaskMeter", "TaskSnapshot", "FlightSummary", "plot", "summarize",
]
