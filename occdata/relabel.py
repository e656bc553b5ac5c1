"""Labels made again from what a store holds: the stored points, camera and image size of a frame.

``occdata labels`` adds a label set with this; the dataset reads the same points through
:func:`frame_points` before an augmentation recomputes labels.
"""

from __future__ import annotations

import numpy as np

from occdata.geometry.rigid import transform_points
from occdata.labels import LabelConfig, make_labels
from occdata.store import Store


def frame_points(store: Store, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame i's LiDAR points and their sensor origins, in the sample frame.

    Returns
    -------
    points : (N, 3) float64, the stored raw points mapped by ``lidar_to_frame`` (metres).
    origins : (3,) or (N, 3) float64, sample frame.
    """
    raw = store.read(i, "points")
    points = transform_points(store.matrix("lidar_to_frame", i), raw[:, :3])
    return points, store.point_origins(i, raw)


def stored_frame_labels(store: Store, i: int, config: LabelConfig) -> dict[str, np.ndarray]:
    """Frame i's labels for ``config``: {"depth_index", "voxel_occupancy"} (see :func:`make_labels`)."""
    points, origins = frame_points(store, i)
    return make_labels(
        points, origins, store.matrix("K", i), store.image_size(i), store.matrix("cam_to_frame", i), config
    )
