"""The companion computer: MAVLink link, UWB + IMU EKF, failsafe, trajectory planning, Zenoh telemetry.

Works against real PX4 too, so it never imports ``sitl``.
"""
