"""3D boxes in the sample frame, their corners, flips, and the exact KITTI label conversion.

A box is (x, y, z, l, w, h, yaw): geometric centre (m), length along the heading, width across it, height
along z (m), yaw about z from +x toward +y (rad). See ../shared/CONVENTIONS.md, 'Boxes'.
"""

from __future__ import annotations

import numpy as np

from occdata.geometry.fixed_order import arctan2, cos, hypot, matmul, sin
from occdata.geometry.rigid import check_transform, invert, transform_points

_CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, -1, 1],
        [-1, -1, 1],
        [-1, 1, 1],
        [1, 1, -1],
        [1, -1, -1],
        [-1, -1, -1],
        [-1, 1, -1],
    ],
    dtype=np.float64,
)
"""Signs of (l/2, w/2, h/2) of the 8 corners: top face (+h/2) first, counter-clockwise seen from above
starting at front-left, then the bottom face in the same order."""


def check_boxes(boxes: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim == 1 and b.size == 0:
        b = b.reshape(0, 7)
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"boxes must be an (M, 7) array (x, y, z, l, w, h, yaw), got shape {b.shape}")
    return b


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of (M, 7) boxes: (M, 8, 3) float64, centre + Rz(yaw) (+-l/2, +-w/2, +-h/2)."""
    b = check_boxes(boxes)
    half = b[:, None, 3:6] * 0.5 * _CORNER_SIGNS[None]
    c, s = cos(b[:, 6])[:, None], sin(b[:, 6])[:, None]
    x = c * half[..., 0] - s * half[..., 1]
    y = s * half[..., 0] + c * half[..., 1]
    return np.stack([x, y, half[..., 2]], axis=-1) + b[:, None, :3]


def flip_boxes_3d(boxes: np.ndarray) -> np.ndarray:
    """Mirror boxes by y -> -y: centre y and yaw change sign."""
    out = check_boxes(boxes).copy()
    out[:, 1] = -out[:, 1]
    out[:, 6] = wrap_angle(-out[:, 6])
    return out


def transform_boxes(boxes: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Boxes (M, 7) moved by a rigid transform T (4, 4) into another z-up frame (CONVENTIONS.md, 'Boxes').

    The centre is mapped exactly, the size kept; the yaw is that of the heading direction (cos h, sin h, 0)
    after T's rotation, projected onto the new frame's x-y plane. Exact when T keeps z; between frames that
    tilt by a fraction of a degree (Waymo's vehicle frame and the sample frame) the yaw moves by that
    tilt's square, ~1e-4 rad, and the corners by millimetres.
    """
    b = check_boxes(boxes)
    T = check_transform(T, "T")
    centre = transform_points(T, b[:, :3])
    heading = matmul(np.stack([cos(b[:, 6]), sin(b[:, 6]), np.zeros(len(b))], axis=1), T[:3, :3].T)
    yaw = arctan2(heading[:, 1], heading[:, 0])
    return np.concatenate([centre, b[:, 3:6], yaw[:, None]], axis=1)


def kitti_to_boxes(
    location: np.ndarray, dimensions_hwl: np.ndarray, rotation_y: np.ndarray, rect_to_frame: np.ndarray
) -> np.ndarray:
    """Convert KITTI label_2 boxes to sample-frame boxes.

    Parameters
    ----------
    location : (M, 3) bottom centre in the rectified reference camera, metres.
    dimensions_hwl : (M, 3) height, width, length, metres (KITTI's order).
    rotation_y : (M,) yaw about the camera y axis, radians.
    rect_to_frame : (4, 4) rectified reference camera -> sample frame.

    Returns
    -------
    (M, 7) float64 boxes. The heading (cos ry, 0, -sin ry) of the camera is mapped by the frame's rotation,
    so for KITTI (whose frame is the camera's axes permuted) yaw = -ry - pi/2 exactly.
    """
    T = check_transform(rect_to_frame, "rect_to_frame")
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    hwl = np.asarray(dimensions_hwl, dtype=np.float64).reshape(-1, 3)
    ry = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
    centre_rect = loc - np.stack([np.zeros_like(ry), hwl[:, 0] / 2, np.zeros_like(ry)], axis=1)
    centre = transform_points(T, centre_rect)
    heading_rect = np.stack([cos(ry), np.zeros_like(ry), -sin(ry)], axis=1)
    heading = matmul(heading_rect, T[:3, :3].T)
    yaw = arctan2(heading[:, 1], heading[:, 0])
    return np.concatenate([centre, hwl[:, [2, 1, 0]], yaw[:, None]], axis=1)


def boxes_to_kitti(boxes: np.ndarray, rect_to_frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`kitti_to_boxes`: (location (M, 3), dimensions_hwl (M, 3), rotation_y (M,))."""
    b = check_boxes(boxes)
    F = invert(rect_to_frame)
    centre_rect = transform_points(F, b[:, :3])
    heading = matmul(np.stack([cos(b[:, 6]), sin(b[:, 6]), np.zeros(len(b))], axis=1), F[:3, :3].T)
    ry = arctan2(-heading[:, 2], heading[:, 0])
    loc = centre_rect + np.stack([np.zeros(len(b)), b[:, 5] / 2, np.zeros(len(b))], axis=1)
    return loc, b[:, [5, 4, 3]].copy(), ry


def kitti_corners_rect(location: np.ndarray, dimensions_hwl: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    """Corners of KITTI boxes computed directly in the rectified camera, as KITTI's devkit does: (M, 8, 3).

    Independent of the sample frame; tests compare it with :func:`box_corners` mapped back to the camera.
    Same corner order as :func:`box_corners`.
    """
    loc = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    h, w, l = (np.asarray(dimensions_hwl, dtype=np.float64).reshape(-1, 3)[:, i] for i in range(3))
    ry = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
    # object frame: x along heading (length), z across (width, camera's right-hand side is -y_frame), y down
    sx = _CORNER_SIGNS[:, 0] * 0.5
    sw = _CORNER_SIGNS[:, 1] * 0.5
    sh = _CORNER_SIGNS[:, 2] * 0.5
    x = l[:, None] * sx
    # The devkit's object z axis, R_y(ry) e_z = (sin ry, 0, cos ry), is up x heading: the box's left side.
    z = w[:, None] * sw
    y = -h[:, None] * sh - h[:, None] / 2  # bottom centre at y = 0, up is -y
    c, s = cos(ry)[:, None], sin(ry)[:, None]
    xr = c * x + s * z
    zr = -s * x + c * z
    return np.stack([xr, y, zr], axis=-1) + loc[:, None, :]


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Count the (N, 3) points inside each of the (M, 7) boxes (closed box): int64 (M,)."""
    b = check_boxes(boxes)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    counts = np.zeros(len(b), dtype=np.int64)
    for m, (x, y, z, l, w, h, yaw) in enumerate(b):
        r = hypot(l, w) / 2
        near = (np.abs(p[:, 0] - x) <= r) & (np.abs(p[:, 1] - y) <= r) & (np.abs(p[:, 2] - z) <= h / 2)
        q = p[near] - (x, y, z)
        c, s = cos(yaw), sin(yaw)
        lx = c * q[:, 0] + s * q[:, 1]
        ly = -s * q[:, 0] + c * q[:, 1]
        counts[m] = int(np.count_nonzero((np.abs(lx) <= l / 2) & (np.abs(ly) <= w / 2)))
    return counts
