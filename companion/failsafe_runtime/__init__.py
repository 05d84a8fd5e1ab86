"""The on-board failsafe in the companion runtime: the cores of `companion.failsafe` at fixed rates.

- `FailsafeTask` (`task.py`): the runtime's `FailsafePort` — supervisor, [P4] lateral estimator and emergency
  controller, [P3] relaxed hover, propeller-loss detector, taking over and handing back the setpoint stream;
- `FailsafeConfig` (`config.py`): rates, timeouts, the trigger mapping's parameters, the ``[failsafe]`` table;
- `GroundCommandWatchdog` (`ground.py`): the ground command stream (Zenoh ``cmd/*``) and its timeout;
- `ActuatorTap` / `MotorModel` (`actuators.py`): PX4's motor outputs (SERVO_OUTPUT_RAW) as commanded thrust
  and motor speed;
- `Timeline` (`timeline.py`): transitions as events, ``failsafe/state`` records, the log's timeline;
- `straight_flight` (`straight_flight.py`): the [P4] §4.11 straight-flight experiment plan.

Contract and decisions: ``docs/failsafe.md`` §6; the cores: ``companion/failsafe/README.md``.
"""

from companion.failsafe_runtime.actuators import ActuatorOutputs, ActuatorTap, MotorModel
from companion.failsafe_runtime.config import (
    FailsafeConfig,
    GroundLossAction,
    failsafe_config_from_mapping,
    load_failsafe_config,
)
from companion.failsafe_runtime.ground import GroundCommandWatchdog
from companion.failsafe_runtime.task import FailsafeTask
from companion.failsafe_runtime.timeline import Timeline, failsafe_record

__all__ = ["ActuatorOutputs", "ActuatorTap", "FailsafeConfig", "FailsafeTask", "GroundCommandWatchdog",
           "GroundLossAction", "MotorModel", "Timeline", "failsafe_config_from_mapping", "failsafe_record",
           "load_failsafe_config"]
