"""The project's MAVLink dialect: ``uwb.xml`` (common.xml plus UWB_RANGE and MOTOR_THRUST_SETPOINT) and the
pymavlink module generated from it, ``uwb.py`` (do not edit; ``python -m uwbproto.dialect.regenerate``)."""
