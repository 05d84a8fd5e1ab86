"""Loopback port helpers shared by the tests that start SITL processes (so they never collide with each other
or with a SITL someone else runs on instances 0 and 1). The implementations are public: `sitl.testing`."""

from __future__ import annotations

from sitl.testing import free_port, free_px4_instance, udp_port_free

__all__ = ["free_port", "free_px4_instance", "udp_port_free"]
