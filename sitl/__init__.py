"""Python SITL vehicle emulating a Pixhawk running PX4: physics, sensors, UWB radio, flight stack, MAVLink.

Pure cores (``sitl.physics``, ``sitl.sensors``) take arrays, parameters and RNGs; shells do I/O. See
``docs/conventions.md`` for frames and units. This package never imports ``companion``.
"""
