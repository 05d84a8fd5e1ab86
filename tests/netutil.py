"""Loopback port helpers shared by the tests that start SITL processes (so they never collide with each other
or with a SITL someone else runs on instances 0 and 1). The implementations are public: `sitl.testing`."""

from __future__ import annotations

import socket

from sitl.testing import free_px4_instance, udp_port_free

__all__ = ["free_port", "free_px4_instance", "udp_port_free"]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """An ephemeral loopback port of the given socket kind."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
