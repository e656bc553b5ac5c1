"""The sample frame: x forward, y left, z up, with y = 0 the image camera's vertical plane.

See ../shared/CONVENTIONS.md, 'The sample frame (3D)'. Because the frame's y axis is exactly -x of the image
camera and its origin lies in the plane x_cam = 0, a horizontal image flip is exactly the mirror y -> -y, and
``cam_to_frame`` is the same matrix before and after a flip.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from occdata.geometry.fixed_order import matmul, norm, solve3
from occdata.geometry.rigid import homogeneous, invert


def cam_to_frame_from_up(up_cam: np.ndarray, reference_origin_cam: np.ndarray) -> np.ndarray:
    """Build the camera -> sample frame transform.

    Parameters
    ----------
    up_cam : (3,) float
        The dataset's vertical direction, in the OpenCV image-camera frame (need not be unit length, nor
        orthogonal to the camera x axis: it is made orthogonal here).
    reference_origin_cam : (3,) float
        Origin of the dataset's reference frame (KITTI velodyne, Waymo vehicle) in the camera frame, metres.
        The sample frame's origin is its projection along the camera x axis onto the plane x_cam = 0, which
        keeps its height exactly.

    Returns
    -------
    (4, 4) float64, maps camera-frame points to the sample frame; a proper rotation plus translation.
    """
    up = np.asarray(up_cam, dtype=np.float64).reshape(3)
    y_axis = np.array([-1.0, 0.0, 0.0])
    z_axis = up - up[0] * np.array([1.0, 0.0, 0.0])
    length = float(norm(z_axis))
    if not np.isfinite(length) or length < 1e-6:
        raise ValueError(f"the up direction {up.tolist()} is parallel to the camera x axis")
    z_axis = z_axis / length
    x_axis = np.cross(y_axis, z_axis)
    R = np.stack([x_axis, y_axis, z_axis])  # rows: frame axes in camera coordinates
    origin = np.asarray(reference_origin_cam, dtype=np.float64).reshape(3).copy()
    origin[0] = 0.0
    return homogeneous(R, -matmul(R, origin))


@dataclass(frozen=True)
class KittiCalibration:
    """The KITTI calibration of one frame, as given in its ``calib/*.txt`` (all float64).

    P0..P3 : (3, 4) projection matrices of the rectified cameras; R0_rect : (3, 3);
    Tr_velo_to_cam : (3, 4), velodyne -> reference camera (before rectification), metres;
    Tr_imu_to_velo : (3, 4), IMU (OXTS) -> velodyne, metres, or None when the file has none (some KITTI-style
    exports lack it). No geometry here uses it: it is kept so that a calibration can be given back.
    """

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: np.ndarray | None = None


@dataclass(frozen=True)
class KittiFrame:
    """The sample-frame geometry of a KITTI frame, derived from its calibration.

    Attributes
    ----------
    K : (3, 3) intrinsics of image_2, ``P2[:, :3]``.
    rect_to_cam : (4, 4) rectified reference camera -> image camera (translation t = K^-1 P2[:, 3]).
    cam_to_frame : (4, 4) image camera -> sample frame.
    lidar_to_frame : (4, 4) velodyne -> sample frame.
    rect_to_frame : (4, 4) rectified reference camera (where label_2 lives) -> sample frame.
    """

    K: np.ndarray
    rect_to_cam: np.ndarray
    cam_to_frame: np.ndarray
    lidar_to_frame: np.ndarray
    rect_to_frame: np.ndarray

    @property
    def lidar_origin(self) -> np.ndarray:
        """(3,) position of the velodyne in the sample frame, metres."""
        return self.lidar_to_frame[:3, 3].copy()

    @property
    def camera_origin(self) -> np.ndarray:
        """(3,) position of the image camera's optical centre in the sample frame, metres."""
        return self.cam_to_frame[:3, 3].copy()


def kitti_frame(calib: KittiCalibration) -> KittiFrame:
    """Derive the sample frame of a KITTI frame (CONVENTIONS.md, 'Pixels and cameras' and 'The sample frame').

    Up is -y of the rectified camera, which is orthogonal to the camera x axis already, so the frame is the
    rectified camera's axes permuted: exact, no rotation estimated.
    """
    P2 = np.asarray(calib.P2, dtype=np.float64)
    K = P2[:, :3].copy()
    t = solve3(K, P2[:, 3])
    rect_to_cam = homogeneous(np.eye(3), t)
    velo_to_rect = matmul(
        homogeneous(np.asarray(calib.R0_rect, dtype=np.float64), np.zeros(3)),
        np.vstack([np.asarray(calib.Tr_velo_to_cam, dtype=np.float64), [0, 0, 0, 1]]),
    )
    velo_to_cam = matmul(rect_to_cam, velo_to_rect)
    velo_origin_cam = velo_to_cam[:3, 3]
    cam_to_frame = cam_to_frame_from_up(np.array([0.0, -1.0, 0.0]), velo_origin_cam)
    return KittiFrame(
        K=K,
        rect_to_cam=rect_to_cam,
        cam_to_frame=cam_to_frame,
        lidar_to_frame=matmul(cam_to_frame, velo_to_cam),
        rect_to_frame=matmul(cam_to_frame, rect_to_cam),
    )


def frame_to_cam(cam_to_frame: np.ndarray) -> np.ndarray:
    """Inverse of ``cam_to_frame``: sample frame -> OpenCV image camera."""
    return invert(cam_to_frame)
