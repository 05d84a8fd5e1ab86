"""The companion's components: one per concern, each owning its state behind a narrow, typed interface.

`companion.runtime.app.Companion` builds them, wires them with explicit references (no component reads
another's private attributes) and starts and stops their tasks in one `asyncio.TaskGroup`:

================== ======================================================================================
module             component
================== ======================================================================================
`runlog`           `RunLog`: the run's events and counters (the log, telemetry and the Python log)
`estimator_task`   `EstimatorTask`: IMU samples (in blocks) → the injected estimator; ranges, ESC speeds
`health`           `HealthMonitorTask`: health, the runtime's healthy flag, est/state and the log's estimate
`senders`          `OdometrySender`, `SetpointSender`: ODOMETRY and the flight director's setpoints
`vehicle`          `VehicleMonitor`: vehicle status, PX4 modes, STATUSTEXTs, link events, touchdown
`failsafe`         `FailsafePort` (the failsafe's protocol), `NullFailsafe`, `FailsafeInputs`, `FailsafeHost`
`failsafe_slot`    `FailsafeSlot`: the ``failsafe`` task, builds the inputs and steps the port
`telemetry`        `TelemetryComponent`: the Zenoh publisher, its parameters and ground commands
================== ======================================================================================
"""
