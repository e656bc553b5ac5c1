"""A store's frame read into a typed sample (:mod:`occdata.sample`): the first step of the one path
store -> sample -> transforms -> labels -> tensors.

The dataset reads its samples with :func:`read_sample`; ``occdata labels`` reads the same leaves to make a new
label set with the label stage.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from occdata.geometry.rigid import transform_points
from occdata.geometry.rolling_shutter import points_at_capture
from occdata.sample import Camera, DenseDepth, IgnoreRegions, Image, LidarPose, Objects, Points, StoredLabels
from occdata.store import Store

OBJECT_COLUMNS = {
    "boxes_3d": "box_3d",
    "boxes_2d": "box_2d",
    "difficulty": "difficulty",
    "truncation": "truncation",
    "occlusion": "occlusion",
    "alpha": "alpha",
    "rotation_y": "rotation_y",
    "num_points": "num_lidar_points",
}
"""The per-object columns of a sample (sample name -> objects-table column), besides ``labels``."""

OBJECT_KEYS = (*OBJECT_COLUMNS, "labels", "visible_fraction", "boxes_kitti")
"""The per-object fields of a sample, (M, ...) each, as the dataset names them (``collate`` pads them)."""


def read_camera(store: Store, i: int) -> Camera:
    """Frame i's camera as stored: K, cam_to_frame, image size, and the whole image as source extent."""
    return Camera(store.matrix("K", i), store.matrix("cam_to_frame", i), store.image_size(i))


def read_points(store: Store, i: int, cam_to_frame: np.ndarray) -> Points:
    """Frame i's LiDAR points in the sample frame (the stored raw points mapped by ``lidar_to_frame``), their
    sensor origins, and, for a rolling-shutter camera, where the image shows them.

    ``seen`` (rolling shutter, a store with ``capture_time``): the points the camera saw (finite capture time),
    each displaced by the camera's motion to its capture
    (:func:`occdata.geometry.rolling_shutter.points_at_capture`). ``complete`` is False for a store that kept
    only the camera window's points (Waymo ``--points camera``).
    """
    raw = store.read(i, "points")
    xyz = transform_points(store.matrix("lidar_to_frame", i), raw[:, :3])
    seen = None
    if "capture_time" in store.arrays:
        t = store.read(i, "capture_time").astype(np.float64)
        q = points_at_capture(
            xyz,
            t,
            np.asarray(cam_to_frame)[:3, 3],
            store.matrix("camera_velocity", i),
            store.matrix("camera_angular_velocity", i),
        )
        finite = np.isfinite(t)
        # rows kept by np.compress: a boolean index of an (N, 3) array takes 4x as long (benchmarks/README.md)
        seen = q if finite.all() else np.compress(finite, q, axis=0)
    complete = "point_selection" not in store.frames.column_names or store.column("point_selection")[i] != "camera"
    origins, laser = store.lidar_origins(i, raw)
    return Points(xyz, origins, seen, bool(complete), laser)


def read_objects(store: Store, i: int, classes: Sequence[str]) -> tuple[Objects, IgnoreRegions]:
    """Frame i's objects of ``classes`` (``labels`` index into it) and its ignore regions (DontCare): those its
    image shows (a store whose rows also hold annotations out of the image flags them, ``in_image``: nuScenes)."""
    cols = store.objects_of(i)
    if "in_image" in cols:
        shown = np.asarray(cols["in_image"], dtype=bool)
        cols = {name: np.asarray(col)[shown] for name, col in cols.items()}
    names = np.asarray(cols["class_name"]).astype(str)
    ignore = np.asarray(cols["ignore"], dtype=bool)
    class_index = {c: k for k, c in enumerate(classes)}
    labels = np.array([class_index.get(n, -1) for n in names], dtype=np.int64)
    keep = (labels >= 0) & ~ignore
    columns = {name: np.asarray(cols[col])[keep] for name, col in OBJECT_COLUMNS.items() if col in cols}
    columns["labels"] = labels[keep]
    regions = np.asarray(cols["box_2d"], dtype=np.float64)[ignore].reshape(-1, 4)
    return Objects(columns), IgnoreRegions(regions)


def read_sample(
    store: Store,
    i: int,
    label_set: str | None = None,
    image: bool = True,
    classes: Sequence[str] | None = None,
    points: bool = False,
    stored: Sequence[str] = (),
) -> dict:
    """Store frame ``i`` as a typed sample.

    Parameters
    ----------
    label_set : the label set whose ``stored`` labels are read (needed only with ``stored``).
    image : read the image (else the sample has only its camera's image size).
    classes : read the objects of these classes (None: no objects).
    points : read the points.
    stored : names of stored labels to read (``depth_index``, ``voxel_occupancy``; ``depth_dense``, the
        transforms' to carry, becomes a leaf of its own).

    Returns
    -------
    {"index": i, "frame_id": str, "camera": Camera, "lidar_pose": LidarPose, and as asked "image": Image,
    "objects": Objects, "ignore_regions": IgnoreRegions, "points": Points, "stored_labels": StoredLabels,
    "stored_depth_dense": DenseDepth}.
    """
    camera = read_camera(store, i)
    sample: dict = {"index": i, "frame_id": store.frame_id(i), "camera": camera}
    sample["lidar_pose"] = LidarPose(store.matrix("lidar_to_frame", i))
    if image:
        sample["image"] = Image(store.image(i))
    if classes is not None:
        sample["objects"], sample["ignore_regions"] = read_objects(store, i, classes)
    if points:
        sample["points"] = read_points(store, i, camera.cam_to_frame)
    arrays = {name: store.read(i, f"labels/{label_set}/{name}") for name in stored}
    if "depth_dense" in arrays:
        sample["stored_depth_dense"] = DenseDepth(arrays.pop("depth_dense"))
    if arrays:
        sample["stored_labels"] = StoredLabels(camera, sample["lidar_pose"].lidar_to_frame, **arrays)
    return sample
