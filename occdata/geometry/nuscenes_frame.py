"""The sample frame of a nuScenes camera sample, and the transforms that tie it to nuScenes' records.

nuScenes gives every sensor reading (``sample_data``) its own sensor calibration (``calibrated_sensor``: sensor ->
ego) and its own ego pose (``ego_pose``: ego -> global) at the reading's timestamp: the LiDAR sweep and each camera's
image are taken at different times of a moving vehicle. A LiDAR point reaches a camera's image through

    LIDAR_TOP -> ego at the LiDAR's time -> global -> ego at the camera's time -> camera,

as the devkit's ``map_pointcloud_to_image`` defines it (which rounds the points to float32 at global coordinates,
where a metre is 2^-14 m coarse at 1,000 m from the map's origin; composed here in float64, exactly). Leaving out the
global step is not a rounding: it moves the points by the vehicle's motion between the two timestamps.

A camera sample's frame is CONVENTIONS.md's sample frame with the **ego vehicle at the camera's timestamp** as the
dataset's reference frame (x forward, y left, z up): up is the ego's z made orthogonal to the camera's x axis, the
origin the ego origin moved along the camera's x axis onto the camera's vertical plane. nuScenes' camera frame is
already OpenCV's (x right, y down, z forward). Boxes (global centre, size (w, l, h), rotation) keep their centre and
size exactly in the sample frame; their yaw is the heading projected on the frame's x-y plane (an annotation's up is
the global z, which the ego's tilts from by its pitch and roll).

Pure functions of float64 arrays, in fixed order (:mod:`occdata.geometry.fixed_order`): the same bits on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from occdata.geometry.fixed_order import arctan2, matmul
from occdata.geometry.frame import cam_to_frame_from_up
from occdata.geometry.quaternion import quaternion_to_matrix
from occdata.geometry.rigid import invert, transform_points


@dataclass(frozen=True)
class CameraSampleGeometry:
    """What ties a camera sample's frame to nuScenes' records (all (4, 4) float64).

    Attributes
    ----------
    cam_to_frame : the camera (OpenCV axes) -> the sample frame.
    lidar_to_frame : the LiDAR sweep's sensor frame -> the sample frame, through the global frame (module docstring).
    global_to_frame : the global frame -> the sample frame (the annotations' frame).
    """

    cam_to_frame: np.ndarray
    lidar_to_frame: np.ndarray
    global_to_frame: np.ndarray


def camera_sample_geometry(
    camera_to_ego: np.ndarray,
    camera_ego_to_global: np.ndarray,
    lidar_to_ego: np.ndarray,
    lidar_ego_to_global: np.ndarray,
) -> CameraSampleGeometry:
    """The sample frame of one camera image and the transforms into it.

    Parameters
    ----------
    camera_to_ego : (4, 4) the camera's ``calibrated_sensor`` (``pose_from_quaternion`` of its record).
    camera_ego_to_global : (4, 4) the ``ego_pose`` of the camera's ``sample_data``.
    lidar_to_ego : (4, 4) the LiDAR's ``calibrated_sensor``.
    lidar_ego_to_global : (4, 4) the ``ego_pose`` of the LiDAR sweep's ``sample_data``.
    """
    ego_to_camera = invert(camera_to_ego)
    up_cam = matmul(ego_to_camera[:3, :3], np.array([0.0, 0.0, 1.0]))
    cam_to_frame = cam_to_frame_from_up(up_cam, ego_to_camera[:3, 3])
    global_to_frame = matmul(matmul(cam_to_frame, ego_to_camera), invert(camera_ego_to_global))
    lidar_to_frame = matmul(matmul(global_to_frame, lidar_ego_to_global), lidar_to_ego)
    return CameraSampleGeometry(cam_to_frame, lidar_to_frame, global_to_frame)


def annotation_boxes(
    translations: np.ndarray, sizes_wlh: np.ndarray, rotations: np.ndarray, global_to_frame: np.ndarray
) -> np.ndarray:
    """``sample_annotation`` boxes in the sample frame, CONVENTIONS.md's (x, y, z, l, w, h, yaw): (M, 7) float64.

    Parameters
    ----------
    translations : (M, 3) box centres in the global frame, metres.
    sizes_wlh : (M, 3) nuScenes' size order: width, length, height, metres.
    rotations : (M, 4) quaternions (w, x, y, z), box -> global.
    global_to_frame : (4, 4) :attr:`CameraSampleGeometry.global_to_frame`.
    """
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(sizes_wlh, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(rotations, dtype=np.float64).reshape(-1, 4)
    if not (len(t) == len(size) == len(q)):
        raise ValueError(
            f"translations, sizes and rotations must have one row a box, got {len(t)}, {len(size)}, {len(q)}"
        )
    out = np.empty((len(t), 7))
    out[:, :3] = transform_points(global_to_frame, t)
    out[:, 3], out[:, 4], out[:, 5] = size[:, 1], size[:, 0], size[:, 2]
    for k in range(len(t)):
        heading = matmul(global_to_frame[:3, :3], quaternion_to_matrix(q[k])[:, 0])  # the box's x: its length
        out[k, 6] = float(arctan2(heading[1], heading[0]))
    return out


def view_points(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of camera-frame points (..., 3) in the devkit's order of operations (``view_points``: K p, then the
    division by depth), so that a point on an image edge falls on the side the devkit puts it."""
    x, y, z = points_cam[..., 0], points_cam[..., 1], points_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (K[0, 0] * x + K[0, 1] * y + K[0, 2] * z) / z, (K[1, 1] * y + K[1, 2] * z) / z


def visible_any(corners_cam: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(M,) bool: the devkit's ``box_in_image(..., BoxVisibility.ANY)`` of (M, 8, 3) corners in the camera frame:
    a corner at least 1 m in front and inside the image (open bounds), and every corner 0.1 m in front. ``size``
    is (H, W)."""
    h, w = size
    z = corners_cam[..., 2]
    u, v = view_points(corners_cam, K)
    inside = (u > 0) & (u < w) & (v > 0) & (v < h) & (z > 1)
    return inside.any(axis=1) & (z > 0.1).all(axis=1)
