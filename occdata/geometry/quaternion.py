"""Unit quaternions (w, x, y, z), nuScenes' rotation format, as rotation matrices and poses."""

from __future__ import annotations

import numpy as np

__all__ = ["pose_from_quaternion", "quaternion_to_matrix", "yaw_quaternion"]


def quaternion_to_matrix(q) -> np.ndarray:
    """The (3, 3) float64 rotation of a quaternion (w, x, y, z) (normalised first, as pyquaternion does)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(np.asarray(q, dtype=np.float64))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_quaternion(yaw: float) -> list[float]:
    """The quaternion (w, x, y, z) of a rotation by ``yaw`` (rad) about +z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def pose_from_quaternion(translation, rotation) -> np.ndarray:
    """The (4, 4) float64 rigid transform x -> R x + t of a translation (3,) and a quaternion (w, x, y, z)."""
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(rotation)
    T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T
