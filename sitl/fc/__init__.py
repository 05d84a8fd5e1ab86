"""The emulated PX4 flight stack (pure core): on-board estimator, commander, navigator, cascaded control.

``FlightStack`` implements the MAVLink layer's ``VehicleCommands``; ``sitl.runner`` drives it with the simulated
vehicle. Parameters are PX4 v1.16's (``sitl/mavlink/data/px4_v1_16_params.tsv``).
"""

from sitl.fc.stack import FlightStack, FlightStackConfig

__all__ = ["FlightStack", "FlightStackConfig"]
