"""Launchers that put the SITL and the companion together (the only package importing both).

- `launcher.embedded`: SITL + companion in one event loop over an in-memory MAVLink pipe (lockstep by
default);
- `launcher.cli`: ``uwb-companion fly`` (embedded by default, ``--connect URL`` for an external vehicle).
"""
