"""Rigid-body quadrocopter physics (pure core): airframes, rotor model, integrator, ground contact.

See ``sitl/physics/README.md`` for the contract.
"""

from sitl.physics.airframe import Airframe, AirframeError
from sitl.physics.quadrotor import ContactState, Quadrotor, RigidBodyState

__all__ = [
    "Airframe",
    "AirframeError",
    "ContactState",
    "Quadrotor",
    "RigidBodyState",
]
