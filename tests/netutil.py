"""Loopback port helpers shared by the tests that start SITL processes (so they never collide with each other
or with a SITL someone else runs on instances 0 and 1)."""

from __future__ import annotations

import socket

import pytest


def udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_px4_instance(exclude: frozenset[int] | set[int] = frozenset(), first: int = 2) -> int:
    """A PX4 SITL instance number whose onboard and GCS ports (1454x, 1458x, 1857x) are all free."""
    for i in range(first, 10):
        if i not in exclude and all(udp_port_free(p) for p in (14540 + i, 14580 + i, 18570 + i)):
            return i
    pytest.fail("no free PX4 SITL instance: ports 1454x/1458x/1857x are busy")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """An ephemeral loopback port of the given socket kind."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
