"""uwbproto.rotation against scipy's Rotation (scalar_first=True), round trips, batch == scalar, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uwbproto import rotation as rot

RNG = np.random.default_rng(20180601)
QUATS = Rotation.random(200, random_state=RNG).as_quat(scalar_first=True)
ROTVECS = RNG.normal(size=(200, 3)) * RNG.uniform(0.0, 3.0, size=(200, 1))
# edge cases: identity, 180° about each axis and a diagonal, tiny angles, w < 0
SPECIAL = np.array([
    [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
    [0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0], [math.cos(1e-9), math.sin(1e-9), 0.0, 0.0],
    [-0.5, 0.5, -0.5, 0.5], [math.cos(2e-4), 0.0, 0.0, -math.sin(2e-4)],
])


def _same_rotation(p, q, atol: float = 1e-12) -> bool:
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    return bool(np.allclose(p, q, atol=atol) or np.allclose(p, -q, atol=atol))


@pytest.mark.parametrize("q", [*QUATS[:50], *SPECIAL])
def test_matrix_forms_agree_with_scipy(q) -> None:
    R_ref = Rotation.from_quat(q, scalar_first=True).as_matrix()
    assert np.allclose(rot.quat_to_matrix(q), R_ref, atol=1e-14)
    assert np.allclose(np.array(rot.quat_to_matrix9(*q)).reshape(3, 3), R_ref, atol=1e-14)
    assert _same_rotation(rot.quat_from_matrix(R_ref), q)
    assert rot.quat_from_matrix(R_ref)[0] >= 0.0
    assert rot.quat_from_matrix(tuple(map(tuple, R_ref))) == pytest.approx(rot.quat_from_matrix(R_ref), abs=1e-15)


def test_product_composes_like_matrices_and_matches_scipy() -> None:
    for p, q in zip(QUATS[:100], QUATS[100:], strict=True):
        pq = rot.quat_mul(p, q)
        ref = (Rotation.from_quat(p, scalar_first=True) * Rotation.from_quat(q, scalar_first=True))
        assert _same_rotation(pq, ref.as_quat(scalar_first=True))
        assert np.allclose(rot.quat_to_matrix(pq), rot.quat_to_matrix(p) @ rot.quat_to_matrix(q), atol=1e-14)
        assert rot.quat_mul(q, rot.quat_conj(q)) == pytest.approx(rot.IDENTITY, abs=1e-15)


def test_rotate_is_body_to_world_and_inverse_is_transpose() -> None:
    v = (0.3, -1.2, 2.5)
    for q in (*QUATS[:50], *SPECIAL):
        R = Rotation.from_quat(q, scalar_first=True)
        assert np.allclose(rot.quat_rotate(q, v), R.apply(v), atol=1e-14)
        assert np.allclose(rot.quat_rotate_inverse(q, v), R.inv().apply(v), atol=1e-14)
    # a yaw of +90° (about world up) turns body forward into world +y
    q_yaw = rot.quat_from_euler_zyx(0.0, 0.0, math.pi / 2)
    assert rot.quat_rotate(q_yaw, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)


def test_rotation_vector_round_trips_and_scipy() -> None:
    for v in (*ROTVECS, (0.0, 0.0, 0.0), (1e-9, -2e-9, 0.0), (4e-4, 5e-4, -6e-4), (math.pi, 0.0, 0.0)):
        q = rot.quat_from_rotvec(v)
        assert _same_rotation(q, Rotation.from_rotvec(v).as_quat(scalar_first=True), atol=1e-14)
        assert math.sqrt(sum(c * c for c in q)) == pytest.approx(1.0, abs=1e-14)
        back = rot.rotvec_from_quat(q)
        # principal value: |v| ≤ π; a vector longer than π comes back as the equivalent shorter one
        assert np.allclose(back, Rotation.from_quat(q, scalar_first=True).as_rotvec(), atol=1e-12)
        if np.linalg.norm(v) < math.pi:
            assert np.allclose(back, v, atol=1e-12)
    assert rot.rotvec_from_quat(rot.IDENTITY) == (0.0, 0.0, 0.0)
    # 180°: the angle is π either sign of the axis
    assert np.linalg.norm(rot.rotvec_from_quat((0.0, 0.0, 1.0, 0.0))) == pytest.approx(math.pi, abs=1e-15)


def test_series_branch_is_continuous_at_the_switch() -> None:
    axis = np.array([0.36, -0.48, 0.8])
    v_below, v_above = axis * (1e-3 * (1 - 1e-9)), axis * (1e-3 * (1 + 1e-9))
    below, above = rot.quat_from_rotvec(v_below), rot.quat_from_rotvec(v_above)
    assert below == pytest.approx(above, abs=1e-12)
    # the series' truncation error (θ⁴/384) is below 1e-14 at the switch
    assert below == pytest.approx(tuple(Rotation.from_rotvec(v_below).as_quat(scalar_first=True)), abs=1e-14)
    assert above == pytest.approx(tuple(Rotation.from_rotvec(v_above).as_quat(scalar_first=True)), abs=1e-15)


def test_quat_mul_rotvec_equals_product_with_rotvec_quaternion() -> None:
    for q, v in zip(QUATS[:100], ROTVECS[:100], strict=True):
        fused = rot.quat_mul_rotvec(*q, *v)
        assert fused == pytest.approx(rot.quat_mul(q, rot.quat_from_rotvec(v)), abs=1e-15)
        # R(q) exp([v×]): v is a body-frame rotation applied after q
        ref = Rotation.from_quat(q, scalar_first=True) * Rotation.from_rotvec(v)
        assert _same_rotation(fused, ref.as_quat(scalar_first=True), atol=1e-14)


def test_normalize_and_canonical() -> None:
    q = (-2.0, 0.0, 2.0, 0.0)
    assert rot.quat_normalize(q) == pytest.approx((-math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0), abs=1e-15)
    assert rot.quat_canonical(q) == pytest.approx((math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0), abs=1e-15)
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 0.0)):
        assert all(math.isnan(c) for c in rot.quat_normalize(bad))
        assert all(math.isnan(c) for c in rot.quat_canonical(bad))
    # a non-unit matrix input (scaled rotation) still gives the unit quaternion of its rotation
    R = Rotation.from_quat(QUATS[0], scalar_first=True).as_matrix()
    assert _same_rotation(rot.quat_from_matrix(R * (1 + 1e-9)), QUATS[0], atol=1e-9)


def test_euler_order_is_roll_pitch_yaw_zyx_intrinsic() -> None:
    for roll, pitch, yaw in RNG.uniform([-math.pi, -1.5, -math.pi], [math.pi, 1.5, math.pi], size=(100, 3)):
        q = rot.quat_from_euler_zyx(roll, pitch, yaw)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat(scalar_first=True)  # scipy: intrinsic Z-Y-X
        assert _same_rotation(q, ref, atol=1e-14)
        R = Rotation.from_euler("z", yaw).as_matrix() @ Rotation.from_euler("y", pitch).as_matrix() \
            @ Rotation.from_euler("x", roll).as_matrix()
        assert np.allclose(rot.quat_to_matrix(q), R, atol=1e-14)
        assert rot.euler_zyx_from_quat(q) == pytest.approx((roll, pitch, yaw), abs=1e-12)
        assert rot.yaw_from_quat(q) == pytest.approx(yaw, abs=1e-12)
        assert tuple(rot.euler_zyx_from_matrix_batch(R)) == pytest.approx((roll, pitch, yaw), abs=1e-12)
    # a pure roll of +0.3 rad tilts body +y towards world +z
    assert rot.euler_zyx_from_quat(rot.quat_from_euler_zyx(0.3, 0.0, 0.0)) == pytest.approx((0.3, 0.0, 0.0))
    assert rot.quat_rotate(rot.quat_from_euler_zyx(0.3, 0.0, 0.0), (0.0, 1.0, 0.0))[2] == pytest.approx(
        math.sin(0.3))


def test_euler_gimbal_lock_keeps_pitch_and_the_rotation() -> None:
    q = rot.quat_from_euler_zyx(0.2, math.pi / 2, -0.7)
    roll, pitch, yaw = rot.euler_zyx_from_quat(q)
    assert pitch == pytest.approx(math.pi / 2, abs=1e-7)
    assert _same_rotation(rot.quat_from_euler_zyx(roll, pitch, yaw), q, atol=1e-7)
    assert rot.euler_zyx_from_quat(q) == pytest.approx(tuple(rot.euler_zyx_from_matrix_batch(rot.quat_to_matrix(q))),
                                                     abs=1e-7)
    q_down = rot.quat_from_euler_zyx(-0.4, -math.pi / 2, 1.1)
    roll, pitch, yaw = rot.euler_zyx_from_quat(q_down)
    assert (roll, pitch) == (0.0, -math.pi / 2)
    assert _same_rotation(rot.quat_from_euler_zyx(roll, pitch, yaw), q_down, atol=1e-7)
    # a quaternion a few ulp over unit norm at pitch 90° must not leave asin's domain
    over = tuple(c * (1 + 4e-16) for c in rot.quat_from_euler_zyx(0.0, math.pi / 2, 0.0))
    assert math.isfinite(rot.euler_zyx_from_quat(over)[1])


def test_batch_versions_equal_the_scalar_ones() -> None:
    q = np.vstack([QUATS, SPECIAL])
    R = rot.quat_to_matrix_batch(q)
    assert R.shape == (q.shape[0], 3, 3)
    assert np.array_equal(R, np.stack([rot.quat_to_matrix(x) for x in q]))
    assert np.allclose(rot.rotvec_from_quat_batch(q), np.array([rot.rotvec_from_quat(x) for x in q]), atol=1e-15)
    assert np.allclose(rot.euler_zyx_from_matrix_batch(R), np.array([rot.euler_zyx_from_quat(x) for x in q]),
                       atol=1e-9)
    a, b = QUATS[:100], QUATS[100:]
    assert np.allclose(rot.quat_conj_mul_batch(a, b), np.array([rot.quat_mul(rot.quat_conj(x), y)
                                                                for x, y in zip(a, b, strict=True)]), atol=1e-15)
    # leading axes beyond one
    assert rot.quat_to_matrix_batch(q[:8].reshape(2, 4, 4)).shape == (2, 4, 3, 3)


def test_wrap_pi() -> None:
    for a, w in ((0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi / 2, -math.pi / 2),
                 (-7.0, -7.0 + 2 * math.pi), (100.0, 100.0 - 32 * math.pi)):
        assert rot.wrap_pi(a) == pytest.approx(w, abs=1e-12)
    a = RNG.uniform(-50, 50, size=100)
    wrapped = rot.wrap_pi_batch(a)
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))
    assert np.allclose(wrapped, [rot.wrap_pi(x) for x in a], atol=1e-12)
    assert np.allclose(np.cos(wrapped), np.cos(a)) and np.allclose(np.sin(wrapped), np.sin(a))
