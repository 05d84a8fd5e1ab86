"""The protocol layer both the vehicle (``sitl``) and the companion import: I/O-free, no clock.

- :mod:`uwbproto.dialect` — the project's MAVLink dialect (one generated module, reproducible from its XML);
- :mod:`uwbproto.framing` — the one MAVLink 1/2 frame parser and MAVLink 2 encoder, with signing;
- :mod:`uwbproto.mavlink` — the MAVLink enums and ids the project uses (MAV_STATE, MAV_LANDED_STATE, ...);
- :mod:`uwbproto.px4` — PX4 v1.16's custom-mode table and the one mode-name function;
- :mod:`uwbproto.frames` — world ENU / body FLU <-> MAVLink's NED / FRD, covariances included;
- :mod:`uwbproto.rotation` — quaternion <-> matrix <-> Euler, one argument order, scalar and batched;
- :mod:`uwbproto.flightlog` — the vehicle's flight-log format (schema, reader, writer).

The layers above it (``sitl``, ``companion``) never redefine these concepts; ``tests/test_architecture.py``
checks that no second copy appears.
"""
