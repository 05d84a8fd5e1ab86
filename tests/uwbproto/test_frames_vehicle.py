"""Frames: ENU/FLU <-> NED/FRD vectors, quaternions, yaw; PX4 map projection round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uwbproto import frames as f


def test_north_in_enu_is_north_in_ned():
    assert f.enu_to_ned((0.0, 1.0, 0.0)) == (1.0, 0.0, -0.0)
    assert f.enu_to_ned((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)  # east
    assert f.enu_to_ned((0.0, 0.0, 2.0)) == (0.0, 0.0, -2.0)  # up is -down


def test_vector_maps_are_involutions():
    rng = np.random.default_rng(1)
    for v in rng.normal(size=(20, 3)):
        assert np.allclose(f.ned_to_enu(f.enu_to_ned(v)), v)
        assert np.allclose(f.frd_to_flu(f.flu_to_frd(v)), v)


def test_quaternion_conversion_matches_the_matrix_definition():
    """R_NED_FRD = T_NED_ENU · R_ENU_FLU · T_FLU_FRD (docs/conventions.md)."""
    T_ned_enu = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    T_flu_frd = np.diag([1, -1, -1])
    for q in Rotation.random(50, random_state=3).as_quat(scalar_first=True):
        R_enu_flu = Rotation.from_quat(q, scalar_first=True).as_matrix()
        q_ned = f.quat_enu_flu_to_ned_frd(q)
        R_ned_frd = Rotation.from_quat(q_ned, scalar_first=True).as_matrix()
        assert np.allclose(R_ned_frd, T_ned_enu @ R_enu_flu @ T_flu_frd, atol=1e-12)
        assert np.allclose(np.abs(f.quat_ned_frd_to_enu_flu(q_ned)), np.abs(q), atol=1e-12)


def test_level_vehicle_facing_north_has_ned_yaw_zero_and_identity_quaternion():
    yaw_enu = math.pi / 2  # facing north
    q_enu = (math.cos(yaw_enu / 2), 0.0, 0.0, math.sin(yaw_enu / 2))
    q_ned = f.quat_enu_flu_to_ned_frd(q_enu)
    assert np.allclose(q_ned, (1, 0, 0, 0), atol=1e-12)
    roll, pitch, yaw = f.euler_zyx_from_quat(q_ned)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12 and abs(yaw) < 1e-12


@pytest.mark.parametrize(("yaw_enu", "yaw_ned"), [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2)])
def test_yaw_conversion(yaw_enu, yaw_ned):
    assert f.yaw_enu_to_ned(yaw_enu) == pytest.approx(yaw_ned)
    assert f.yaw_ned_to_enu(f.yaw_enu_to_ned(yaw_enu)) == pytest.approx(f.wrap_pi(yaw_enu))
    q = f.quat_enu_flu_to_ned_frd((math.cos(yaw_enu / 2), 0, 0, math.sin(yaw_enu / 2)))
    assert f.wrap_pi(f.euler_zyx_from_quat(q)[2] - yaw_ned) == pytest.approx(0.0, abs=1e-12)


def test_body_rates_flu_to_frd():
    assert f.flu_to_frd((0.1, 0.2, 0.3)) == (0.1, -0.2, -0.3)


def test_map_projection_round_trip_and_scale():
    proj = f.LocalProjection(47.397742, 8.545594, 488.0)
    north, east = proj.project(47.397742 + 1e-4, 8.545594)
    assert north == pytest.approx(6_371_000 * math.radians(1e-4), rel=1e-9) and abs(east) < 1e-6
    for n, e in [(15.0, 0.0), (15.0, 15.0), (-250.0, 120.0), (0.0, 0.0)]:
        lat, lon = proj.reproject(n, e)
        assert np.allclose(proj.project(lat, lon), (n, e), atol=1e-6)
    lat, lon, alt = proj.global_from_enu((10.0, 20.0, 5.0))
    assert np.allclose(proj.enu_from_global(lat, lon, alt), (10.0, 20.0, 5.0), atol=1e-6)
    assert lat > 47.397742 and lon > 8.545594 and alt == pytest.approx(493.0)


def test_projection_rejects_off_globe_reference():
    with pytest.raises(ValueError, match="outside the globe"):
        f.LocalProjection(91.0, 0.0)
