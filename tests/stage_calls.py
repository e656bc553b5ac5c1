"""The label stage called on plain arrays, as the tests state their expectations: one frame's points and camera.

Thin calls of :func:`occdata.labels.stage.make_labels` (the one place labels are made), so that a test can say
"the labels made afresh from these points with this camera" in one line.
"""

from __future__ import annotations

import numpy as np

from occdata.labels.config import LabelConfig
from occdata.labels.stage import STORED_LABELS, make_labels
from occdata.sample import Camera, Points


def depth_index_of(
    points: np.ndarray, K: np.ndarray, image_size, cam_to_frame: np.ndarray, config: LabelConfig, extent=None
) -> np.ndarray:
    """(Hf, Wf) int16: the depth-index map of sample-frame ``points`` (N, 3) seen by this camera."""
    camera = Camera(K, cam_to_frame, image_size, extent)
    return make_labels(["depth_index"], config, camera, Points(points, np.zeros(3)))["depth_index"]


def labels_of(
    points: np.ndarray, origins: np.ndarray, K: np.ndarray, image_size, cam_to_frame: np.ndarray, config: LabelConfig
) -> dict[str, np.ndarray]:
    """{"depth_index", "voxel_occupancy"} of one frame's sample-frame points and their sensor origins."""
    return make_labels(STORED_LABELS, config, Camera(K, cam_to_frame, image_size), Points(points, origins))
