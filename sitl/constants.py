"""Physical constants used across ``sitl`` (one definition each)."""

GRAVITY_M_S2 = 9.81
"""Gravity magnitude. The thesis never states a value; 9.81 reproduces its tables ([P3] §5.1)."""

SPEED_OF_LIGHT_M_S = 299_792_458.0
"""Speed of light in vacuum, used by the two-way-ranging emulator."""
