"""Labels made again from what a store holds: the stored points, camera and image size of a frame.

``occdata labels`` adds a label set with this; the dataset reads the same points through
:func:`frame_points` before an augmentation recomputes labels.
"""

from __future__ import annotations

import numpy as np

from occdata.geometry.rigid import transform_points
from occdata.geometry.rolling_shutter import points_at_capture
from occdata.labels.config import LabelConfig
from occdata.labels.make import make_image_labels, ray_origins
from occdata.labels.voxel_labels import voxel_occupancy
from occdata.store import Store


def uncovered_reason(config: LabelConfig, store: Store) -> str | None:
    """Why the stored points may not give ``config``'s labels exactly, or None if they do.

    A store that kept every point in front of the sensor (KITTI; Waymo with ``--points all``) serves any
    forward label set. One that kept only the points its own label sets need (Waymo ``--points grid``:
    segments that meet those grids, points in the camera window within those depth ranges) serves a set only
    if one of its committed sets covers it: the same ray origin, a grid inside that set's grid, a depth range
    inside its depth range. One that kept only the camera window's points (Waymo ``--points camera``, the
    default) serves none: its voxel grids were made from points it does not hold.
    """
    if "point_selection" not in store.frames.column_names or not len(store):
        return None
    kept = sorted(set(store.column("point_selection").tolist()) - {"all"})
    if not kept:
        return None
    if "camera" in kept:
        return (
            "it stores only the points in the camera window (--points camera; its voxel grids were made at "
            "conversion from every point whose ray meets them, which are not stored); convert again with "
            "--points grid to make label sets inside the conversion's grids, or --points all for any grid"
        )
    lo, hi = np.asarray(config.grid.range_min), np.asarray(config.grid.range_max)
    for have in store.label_sets.values():
        if (
            have.ray_origin == config.ray_origin
            and np.all(lo >= np.asarray(have.grid.range_min) - 1e-9)
            and np.all(hi <= np.asarray(have.grid.range_max) + 1e-9)
            and config.bins.depth_min >= have.bins.depth_min
            and config.bins.depth_max <= have.bins.depth_max
        ):
            return None
    return (
        f"its points were selected for its own label sets (--points {'/'.join(kept)}): only the points whose "
        "rays meet those grids, or that the camera sees within their depth ranges, are stored, and this set "
        f"(grid {list(config.grid.range_min)} .. {list(config.grid.range_max)}, depth "
        f"{config.bins.depth_min} .. {config.bins.depth_max} m, rays from {config.ray_origin}) is not inside "
        "any of them (same ray origin, grid and depth range inside); convert again with --points all to "
        "make label sets on other grids"
    )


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


def image_points(store: Store, i: int, points: np.ndarray) -> np.ndarray | None:
    """Frame i's points where its image shows them, or None if the store has no rolling-shutter timing.

    Parameters
    ----------
    points : (N, 3) float64, the frame's points in the sample frame (:func:`frame_points`).

    Returns
    -------
    (M, 3) float64, sample frame: the points the camera saw (finite ``capture_time``), each displaced by the
    camera's motion to its capture (:func:`occdata.geometry.rolling_shutter.points_at_capture`); the
    depth-index map and the frustum are made from these (a static camera: the points themselves).
    """
    if "capture_time" not in store.arrays:
        return None
    t = store.read(i, "capture_time").astype(np.float64)
    q = points_at_capture(
        points,
        t,
        store.matrix("cam_to_frame", i)[:3, 3],
        store.matrix("camera_velocity", i),
        store.matrix("camera_angular_velocity", i),
    )
    return q[np.isfinite(t)]


def stored_frame_labels(store: Store, i: int, config: LabelConfig) -> dict[str, np.ndarray]:
    """Frame i's labels for ``config``: {"depth_index", "voxel_occupancy"} (see :func:`make_labels`): the depth
    index from the points where the image shows them (:func:`image_points`), the voxel grid from the points."""
    points, origins = frame_points(store, i)
    seen = image_points(store, i, points)
    cam_to_frame = store.matrix("cam_to_frame", i)
    return {
        "depth_index": make_image_labels(
            points if seen is None else seen, store.matrix("K", i), store.image_size(i), cam_to_frame, config
        ),
        "voxel_occupancy": voxel_occupancy(points, ray_origins(config, origins, cam_to_frame), config.grid),
    }
