"""Rotation helpers against hand-written rotations: quarter and half turns, the identity, compositions."""

import numpy as np
import pytest

from s2l_jax.geometry.rotation6d import (
    axis_angle_action_to_rot6d,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rot6d,
    rot6d_action_to_axis_angle,
    rot6d_to_matrix,
)

RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # +90° about z: x → y
RX180 = np.diag([1.0, -1.0, -1.0])
RY90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # +90° about y: z → x


def test_axis_angle_to_matrix_hand_made():
    np.testing.assert_allclose(axis_angle_to_matrix([0, 0, np.pi / 2]), RZ90, atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix([np.pi, 0, 0]), RX180, atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix([0, np.pi / 2, 0]), RY90, atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix(np.zeros(3)), np.eye(3), atol=1e-15)
    # 120° about (1,1,1)/√3 cycles the axes x → y → z → x
    cycle = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(
        axis_angle_to_matrix(np.full(3, 2 * np.pi / 3 / np.sqrt(3))), cycle, atol=1e-12
    )


def test_matrix_to_axis_angle_hand_made_including_half_turns():
    np.testing.assert_allclose(matrix_to_axis_angle(RZ90), [0, 0, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(np.eye(3)), np.zeros(3), atol=1e-15)
    v = matrix_to_axis_angle(RX180)  # ±π x are the same rotation
    np.testing.assert_allclose(np.abs(v), [np.pi, 0, 0], atol=1e-12)
    np.testing.assert_allclose(matrix_to_quaternion(RZ90), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_round_trips_on_random_and_tiny_rotations():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi - 1e-6, 197), [0.0, 1e-10, np.pi - 1e-9]])
    rotvec = axes * angles[:, None]
    mats = axis_angle_to_matrix(rotvec)
    np.testing.assert_allclose(
        mats @ np.swapaxes(mats, -1, -2), np.broadcast_to(np.eye(3), mats.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(mats), 1.0, atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix(matrix_to_axis_angle(mats)), mats, atol=1e-9)
    np.testing.assert_allclose(matrix_to_axis_angle(mats[:197]), rotvec[:197], atol=1e-9)
    np.testing.assert_allclose(rot6d_to_matrix(matrix_to_rot6d(mats)), mats, atol=1e-12)


def test_rot6d_is_first_two_rows_and_gram_schmidt():
    np.testing.assert_array_equal(matrix_to_rot6d(RZ90), [0, -1, 0, 1, 0, 0])
    # scaled, non-orthogonal rows: first row's direction kept, second made orthogonal, third = cross
    np.testing.assert_allclose(rot6d_to_matrix([0, -3, 0, 2, 5, 0]), RZ90, atol=1e-12)
    comp = RZ90 @ RY90  # composition stays consistent through 6-D
    np.testing.assert_allclose(rot6d_to_matrix(matrix_to_rot6d(comp)), comp, atol=1e-12)


def test_action_conversion_7_to_10_and_back():
    a7 = np.array([[0.1, -0.2, 0.3, 0.0, 0.0, np.pi / 2, -1.0]])
    a10 = axis_angle_action_to_rot6d(a7)
    np.testing.assert_allclose(a10, [[0.1, -0.2, 0.3, 0, -1, 0, 1, 0, 0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(rot6d_action_to_axis_angle(a10), a7, atol=1e-12)
    two_arms = np.concatenate([a7, a7], axis=-1)
    assert axis_angle_action_to_rot6d(two_arms).shape == (1, 20)
    with pytest.raises(ValueError, match="7 action dims per arm"):
        axis_angle_action_to_rot6d(np.zeros((2, 8)))
