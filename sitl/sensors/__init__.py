"""Sensor models (pure core): IMU, ESC telemetry, ground truth, and the UWB two-way-ranging tag.

Every model takes its own ``numpy.random.Generator`` (one child stream per sensor), so adding a sensor never
changes the samples of another.
"""

from sitl.sensors.esc import EscParams, EscSample, EscTelemetry
from sitl.sensors.imu import Imu, ImuParams, ImuSample
from sitl.sensors.uwb import Anchor, RangeKind, RangeMeasurement, UwbParams, UwbTag

__all__ = [
    "Anchor",
    "EscParams",
    "EscSample",
    "EscTelemetry",
    "Imu",
    "ImuParams",
    "ImuSample",
    "RangeKind",
    "RangeMeasurement",
    "UwbParams",
    "UwbTag",
]
