"""The companion's one ENU/FLU <-> NED/FRD module: vectors, attitudes, headings and ODOMETRY covariances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uwbproto import frames as F


def test_a_vehicle_flying_north_and_up_is_plus_x_and_minus_z_in_ned():
    assert F.enu_to_ned((0.0, 1.0, 0.0)) == (1.0, 0.0, -0.0)
    assert F.enu_to_ned((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)  # east
    assert F.enu_to_ned((0.0, 0.0, 2.0)) == (0.0, 0.0, -2.0)  # up is negative down
    assert F.flu_to_frd((0.0, 1.0, 0.0)) == (0.0, -1.0, -0.0)  # left is negative right
    assert F.ned_xyz_to_enu(1.0, 2.0, 3.0) == F.ned_to_enu((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert F.frd_xyz_to_flu(1.0, 2.0, 3.0) == F.frd_to_flu((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    v = (0.3, -1.2, 2.5)
    assert F.ned_to_enu(F.enu_to_ned(v)) == pytest.approx(v)
    assert F.frd_to_flu(F.flu_to_frd(v)) == pytest.approx(v)


def test_attitude_conversion_is_t_ned_enu_r_t_flu_frd_for_random_attitudes():
    rng = np.random.default_rng(1)
    for q in Rotation.random(200, random_state=rng).as_quat(scalar_first=True):
        r_enu_flu = Rotation.from_quat(q, scalar_first=True).as_matrix()
        expected = F.T_NED_ENU @ r_enu_flu @ F.T_FLU_FRD
        q_ned = F.quat_enu_flu_to_ned_frd(q)
        assert q_ned[0] >= 0.0 and math.isclose(np.linalg.norm(q_ned), 1.0, rel_tol=1e-12)
        got = Rotation.from_quat(q_ned, scalar_first=True).as_matrix()
        assert np.allclose(got, expected, atol=1e-12)
        back = F.quat_ned_frd_to_enu_flu(q_ned)
        assert np.allclose(back, q, atol=1e-12) or np.allclose(back, -q, atol=1e-12)
        # a body vector rotated to the world agrees in both conventions
        v_flu = rng.normal(size=3)
        assert np.allclose(F.enu_to_ned(F.quat_rotate(q, v_flu)), F.quat_rotate(q_ned, F.flu_to_frd(v_flu)))


def test_headings_yaw_ned_is_pi_half_minus_yaw_enu():
    # level, nose north: ENU yaw pi/2, MAVLink yaw 0; nose east: ENU yaw 0, MAVLink yaw pi/2
    for yaw_enu, yaw_ned in ((math.pi / 2, 0.0), (0.0, math.pi / 2), (math.pi, -math.pi / 2), (-math.pi / 2,
                                                                                                 -math.pi)):
        assert F.yaw_enu_to_ned(yaw_enu) == pytest.approx(yaw_ned)
        assert F.yaw_ned_to_enu(yaw_ned) == pytest.approx(F.wrap_pi(yaw_enu))
        q_ned = F.quat_enu_flu_to_ned_frd(F.quat_from_yaw_enu(yaw_enu))
        roll, pitch, yaw = F.euler_zyx_from_quat(q_ned)
        assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-12)
        assert F.wrap_pi(yaw - yaw_ned) == pytest.approx(0.0, abs=1e-12)
        yaw_back = F.yaw_enu_from_quat(F.quat_from_yaw_enu(yaw_enu))
        assert F.wrap_pi(yaw_back - yaw_enu) == pytest.approx(0.0, abs=1e-12)
    assert F.yaw_rate_enu_to_ned(0.2) == -0.2 and F.yaw_rate_ned_to_enu(-0.2) == 0.2
    # Euler round trip of MAVLink ATTITUDE angles
    q = F.quat_from_euler_zyx(0.1, -0.2, 2.5)
    assert F.euler_zyx_from_quat(q) == pytest.approx((0.1, -0.2, 2.5))


def _random_spd(rng, n=6):
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def test_pose_covariance_transform_is_the_congruence_of_the_vector_maps():
    rng = np.random.default_rng(2)
    cov = _random_spd(rng)
    m = np.zeros((6, 6))
    m[:3, :3] = F.T_NED_ENU
    m[3:, 3:] = F.T_FLU_FRD
    assert np.allclose(F.pose_covariance_enu_flu_to_ned_frd(cov), m @ cov @ m.T)
    assert np.allclose(F.pose_covariance_ned_frd_to_enu_flu(F.pose_covariance_enu_flu_to_ned_frd(cov)), cov)
    # statistically: transform samples with the vector functions, compare the empirical covariance
    xs = rng.multivariate_normal(np.zeros(6), cov, size=40000)
    ys = np.array([F.enu_to_ned(x[:3]) + F.flu_to_frd(x[3:]) for x in xs])
    assert np.allclose(np.cov(ys.T), F.pose_covariance_enu_flu_to_ned_frd(cov), atol=0.25)
    # velocity: world ENU -> NED, or body FLU -> FRD; rates FLU -> FRD
    mb = np.diag([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
    assert np.allclose(F.velocity_covariance_to_mavlink(cov, body=True), mb @ cov @ mb.T)
    assert np.allclose(F.velocity_covariance_to_mavlink(cov, body=False), m @ cov @ m.T)


def test_unknown_variances_stay_where_they_are_and_the_upper_triangle_is_row_major():
    diag = F.diagonal_covariance((0.01, np.nan, 0.09), None)
    ned = F.pose_covariance_enu_flu_to_ned_frd(diag)
    assert math.isnan(ned[0, 0]) and ned[1, 1] == 0.01 and ned[2, 2] == 0.09  # north unknown, east known
    assert np.isnan(ned[3:, 3:].diagonal()).all()
    off = ned[~np.eye(6, dtype=bool)]
    assert np.all(off == 0.0)  # no NaN leaks into the cross terms
    tri = F.covariance_to_upper_triangle(np.arange(36.0).reshape(6, 6))
    assert len(tri) == 21
    assert tri[:6] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0] and tri[6:11] == [7.0, 8.0, 9.0, 10.0, 11.0]
    assert [tri[i] for i in (0, 6, 11, 15, 18, 20)] == [0.0, 7.0, 14.0, 21.0, 28.0, 35.0]  # the diagonal
    rng = np.random.default_rng(3)
    cov = _random_spd(rng)
    assert np.allclose(F.covariance_from_upper_triangle(F.covariance_to_upper_triangle(cov)), cov)
    unknown = F.covariance_to_upper_triangle(None)
    assert math.isnan(unknown[0]) and len(unknown) == 21
    with pytest.raises(ValueError, match=r"shape \(6, 6\), got \(3, 3\)"):
        F.pose_covariance_enu_flu_to_ned_frd(np.eye(3))
    with pytest.raises(ValueError, match="21 elements, got 20"):
        F.covariance_from_upper_triangle([0.0] * 20)


def test_the_direct_triangle_paths_equal_the_matrix_route():
    rng = np.random.default_rng(4)
    for _ in range(20):
        cov = _random_spd(rng)
        assert F.pose_covariance_mavlink_triangle(cov) == pytest.approx(
            F.covariance_to_upper_triangle(F.pose_covariance_enu_flu_to_ned_frd(cov)), abs=1e-15)
        for body in (False, True):
            assert F.velocity_covariance_mavlink_triangle(cov.tolist(), body=body) == pytest.approx(
                F.covariance_to_upper_triangle(F.velocity_covariance_to_mavlink(cov, body=body)), abs=1e-15)
    pos, att = (0.01, 0.04, 0.09), (0.001, 0.002, 0.003)
    assert F.variances_mavlink_triangle(pos, att, world_first=True) == F.covariance_to_upper_triangle(
        F.pose_covariance_enu_flu_to_ned_frd(F.diagonal_covariance(pos, att)))
    assert F.variances_mavlink_triangle(pos, None, world_first=False) == pytest.approx(
        F.covariance_to_upper_triangle(F.velocity_covariance_to_mavlink(F.diagonal_covariance(pos, None),
                                                                         body=True)), nan_ok=True)
