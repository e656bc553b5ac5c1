"""Camera and sample-frame geometry: pure functions on numpy arrays (CONVENTIONS.md)."""

from occdata.geometry.boxes import (
    box_corners,
    boxes_to_kitti,
    flip_boxes_3d,
    kitti_corners_rect,
    kitti_to_boxes,
    points_in_boxes,
    wrap_angle,
)
from occdata.geometry.camera import (
    affine_boxes_2d,
    affine_intrinsics,
    affine_points_2d,
    crop_resize_affine,
    feature_shape,
    flip_boxes_2d,
    flip_intrinsics,
    flip_matrix,
    pixel_of,
    project,
)
from occdata.geometry.frame import (
    KittiCalibration,
    KittiFrame,
    cam_to_frame_from_up,
    frame_to_cam,
    kitti_frame,
)
from occdata.geometry.rigid import MIRROR_Y, homogeneous, invert, transform_points

__all__ = [
    "MIRROR_Y",
    "KittiCalibration",
    "KittiFrame",
    "affine_boxes_2d",
    "affine_intrinsics",
    "affine_points_2d",
    "box_corners",
    "boxes_to_kitti",
    "cam_to_frame_from_up",
    "crop_resize_affine",
    "feature_shape",
    "flip_boxes_2d",
    "flip_boxes_3d",
    "flip_intrinsics",
    "flip_matrix",
    "frame_to_cam",
    "homogeneous",
    "invert",
    "kitti_corners_rect",
    "kitti_frame",
    "kitti_to_boxes",
    "pixel_of",
    "points_in_boxes",
    "project",
    "transform_points",
    "wrap_angle",
]
