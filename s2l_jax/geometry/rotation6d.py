"""Rotation conversions in numpy: axis-angle ↔ matrix ↔ 6-D (first two rows), and 7-D ↔ 10-D actions."""

from __future__ import annotations

import numpy as np

_SMALL = 1e-8


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: (..., 3) rotation vectors (axis · angle in rad) → (..., 3, 3) matrices."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1)[..., None, None]
    k = np.zeros((*v.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k = k - np.swapaxes(k, -1, -2)  # skew-symmetric cross-product matrix of v
    small = angle < _SMALL
    safe = np.where(small, 1.0, angle)
    # sin(θ)/θ and (1 − cos θ)/θ² with their Taylor limits at θ → 0
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_quaternion(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → (..., 4) unit quaternions (w, x, y, z) with w ≥ 0.

    Uses the largest of the four squared components as the pivot, so it is stable at every angle.
    """
    m = np.asarray(matrix, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    sq = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    pivot = np.argmax(sq, axis=-1)
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s21, s02, s10 = m[..., 2, 1] + m[..., 1, 2], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1]
    # each row is 4·q·q_pivot for one choice of pivot component
    candidates = np.stack(
        [
            np.stack([sq[..., 0], d21, d02, d10], -1),
            np.stack([d21, sq[..., 1], s10, s02], -1),
            np.stack([d02, s10, sq[..., 2], s21], -1),
            np.stack([d10, s02, s21, sq[..., 3]], -1),
        ],
        -2,
    )
    q = np.take_along_axis(candidates, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices → (..., 3) rotation vectors with angle in [0, π]."""
    q = matrix_to_quaternion(matrix)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    small = sin_half < _SMALL
    factor = np.where(small, 2.0, angle / np.where(small, 1.0, sin_half))  # θ / sin(θ/2) → 2 as θ → 0
    return q[..., 1:] * factor


def matrix_to_rot6d(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) → (..., 6): the first two rows of the matrix, row-major."""
    m = np.asarray(matrix)
    return m[..., :2, :].reshape(*m.shape[:-2], 6)


def rot6d_to_matrix(rot6d: np.ndarray) -> np.ndarray:
    """(..., 6) → (..., 3, 3) by Gram–Schmidt on the two rows; exact inverse of ``matrix_to_rot6d`` on
    rotation matrices, and the nearest-in-that-sense rotation for any other (non-degenerate) input."""
    d = np.asarray(rot6d, dtype=np.float64)
    r1 = d[..., :3] / np.linalg.norm(d[..., :3], axis=-1, keepdims=True)
    r2 = d[..., 3:] - np.sum(r1 * d[..., 3:], axis=-1, keepdims=True) * r1
    r2 = r2 / np.linalg.norm(r2, axis=-1, keepdims=True)
    return np.stack([r1, r2, np.cross(r1, r2)], axis=-2)


def axis_angle_to_rot6d(rotvec: np.ndarray) -> np.ndarray:
    return matrix_to_rot6d(axis_angle_to_matrix(rotvec))


def rot6d_to_axis_angle(rot6d: np.ndarray) -> np.ndarray:
    return matrix_to_axis_angle(rot6d_to_matrix(rot6d))


def axis_angle_action_to_rot6d(actions: np.ndarray) -> np.ndarray:
    """(..., 7k) actions [pos 3, axis-angle 3, gripper 1] per arm → (..., 10k) [pos 3, rot6d 6, gripper 1]."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] % 7:
        raise ValueError(f"expected 7 action dims per arm, got {a.shape[-1]}")
    arms = a.reshape(*a.shape[:-1], -1, 7)
    out = np.concatenate([arms[..., :3], axis_angle_to_rot6d(arms[..., 3:6]), arms[..., 6:]], axis=-1)
    return out.reshape(*a.shape[:-1], -1)


def rot6d_action_to_axis_angle(actions: np.ndarray) -> np.ndarray:
    """Inverse of ``axis_angle_action_to_rot6d``: (..., 10k) → (..., 7k), e.g. to step an absolute-OSC env."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1] % 10:
        raise ValueError(f"expected 10 action dims per arm, got {a.shape[-1]}")
    arms = a.reshape(*a.shape[:-1], -1, 10)
    out = np.concatenate([arms[..., :3], rot6d_to_axis_angle(arms[..., 3:9]), arms[..., 9:]], axis=-1)
    return out.reshape(*a.shape[:-1], -1)
