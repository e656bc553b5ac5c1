"""The one function that makes every label of a frame from a :class:`~occdata.labels.config.LabelConfig`.

The converters store these labels and the dataset recomputes the image-space ones after an augmentation with
the same configuration, so both go through :func:`make_labels` / :func:`make_image_labels`.
"""

from __future__ import annotations

import numpy as np

from occdata.geometry.rigid import invert, transform_points
from occdata.labels.config import LabelConfig
from occdata.labels.depth_index import depth_index_map
from occdata.labels.voxel_labels import voxel_occupancy


def ray_origins(config: LabelConfig, point_origins: np.ndarray, cam_to_frame: np.ndarray) -> np.ndarray:
    """The ray origin(s) of a label set: the points' own sensors, or the camera centre. (3,) or (N, 3)."""
    if config.ray_origin == "camera":
        return np.asarray(cam_to_frame, dtype=np.float64)[:3, 3].copy()
    return np.asarray(point_origins, dtype=np.float64)


def make_image_labels(
    points_frame: np.ndarray,
    K: np.ndarray,
    image_size,
    cam_to_frame: np.ndarray,
    config: LabelConfig,
    extent=None,
) -> np.ndarray:
    """Depth-index map (ceil(H/s), ceil(W/s)) int16 of sample-frame points seen by the camera (K, cam_to_frame),
    counting only points whose pixel shows the source image (``extent``, default: all of it; see
    :mod:`occdata.labels.image_content`)."""
    points_cam = transform_points(invert(cam_to_frame), points_frame)
    return depth_index_map(points_cam, K, image_size, config.stride, config.bins, extent)


def make_labels(
    points_frame: np.ndarray,
    point_origins: np.ndarray,
    K: np.ndarray,
    image_size,
    cam_to_frame: np.ndarray,
    config: LabelConfig,
) -> dict[str, np.ndarray]:
    """All stored labels of one frame.

    Parameters
    ----------
    points_frame : (N, 3) LiDAR points in the sample frame, metres.
    point_origins : (3,) or (N, 3) the sensor origin of each point in the sample frame.
    K : (3, 3) intrinsics; image_size : (H, W); cam_to_frame : (4, 4).
    config : LabelConfig.

    Returns
    -------
    {"depth_index": (Hf, Wf) int16, "voxel_occupancy": (X, Y, Z) int8}. Frustum occupancy is not stored: it
    follows from the depth index (:func:`occdata.labels.frustum_occupancy`).
    """
    return {
        "depth_index": make_image_labels(points_frame, K, image_size, cam_to_frame, config),
        "voxel_occupancy": voxel_occupancy(points_frame, ray_origins(config, point_origins, cam_to_frame), config.grid),
    }
