"""Unit quaternions (w, x, y, z), nuScenes' rotation format, as rotation matrices and poses.

Elementwise arithmetic in one written order (no BLAS norm): the same bits on every machine (schemas/README.md,
"Byte-identical on any machine settings").
"""

from __future__ import annotations

import numpy as np

from occdata.geometry.fixed_order import cos, sin
from occdata.geometry.rigid import homogeneous

__all__ = ["pose_from_quaternion", "quaternion_to_matrix", "yaw_quaternion"]


def quaternion_to_matrix(q) -> np.ndarray:
    """The (3, 3) float64 rotation of a quaternion (w, x, y, z), normalised first (as pyquaternion does).

    Raises ValueError for a quaternion that is not 4 finite numbers or is zero.
    """
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4))
    n2 = w * w + x * x + y * y + z * z
    if not np.isfinite(n2) or n2 < 1e-12:
        raise ValueError(f"a rotation quaternion must be 4 finite numbers, not zero: got {[w, x, y, z]}")
    s = 2.0 / n2
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
        ]
    )


def yaw_quaternion(yaw: float) -> list[float]:
    """The quaternion (w, x, y, z) of a rotation by ``yaw`` (rad) about +z."""
    return [float(cos(yaw / 2)), 0.0, 0.0, float(sin(yaw / 2))]


def pose_from_quaternion(translation, rotation) -> np.ndarray:
    """The (4, 4) float64 rigid transform x -> R x + t of a translation (3,) metres and a quaternion (w, x, y, z):
    a ``calibrated_sensor`` maps its sensor to the ego, an ``ego_pose`` the ego to the global frame."""
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    if not np.isfinite(t).all():
        raise ValueError(f"a translation must be 3 finite numbers, got {t.tolist()}")
    return homogeneous(quaternion_to_matrix(rotation), t)
