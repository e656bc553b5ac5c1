"""One KITTI frame -> one store record: the pure part of the KITTI converter (reading at the edge).

The record holds the frame-table row, the source calibration as given, the objects in the sample frame, and
the arrays (image, raw velodyne points, labels of every requested label set).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from occdata.converters.kitti.layout import KittiEntry
from occdata.errors import InputError
from occdata.formats.kitti_files import KittiObjects, read_calib, read_image, read_labels, read_velodyne
from occdata.geometry import kitti_frame, kitti_to_boxes, points_in_boxes, transform_points
from occdata.labels.config import LabelConfig
from occdata.labels.stage import make_labels, stored_labels
from occdata.sample import Camera, Points

# KITTI's difficulty levels (devkit): min 2D height (px), max occlusion level, max truncation
_DIFFICULTY_RULES = ((40.0, 0, 0.15), (25.0, 1, 0.30), (25.0, 2, 0.50))
EASY, MODERATE, HARD, NO_DIFFICULTY = 0, 1, 2, -1


def kitti_difficulty(bbox: np.ndarray, occluded: np.ndarray, truncated: np.ndarray) -> np.ndarray:
    """KITTI easy (0) / moderate (1) / hard (2) per object, -1 for none of them.

    Parameters
    ----------
    bbox : (M, 4) 2D boxes (x1, y1, x2, y2), pixels; occluded : (M,) int; truncated : (M,) float in [0, 1].

    Returns
    -------
    (M,) int8: the easiest level whose three limits the object meets (height >= 40/25/25 px, occlusion
    <= 0/1/2, truncation <= 0.15/0.3/0.5).
    """
    bbox = np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
    height = bbox[:, 3] - bbox[:, 1]
    out = np.full(len(bbox), NO_DIFFICULTY, dtype=np.int8)
    for level in (HARD, MODERATE, EASY):  # easiest last, so it wins
        min_h, max_occ, max_trunc = _DIFFICULTY_RULES[level]
        ok = (height >= min_h) & (np.asarray(occluded) <= max_occ) & (np.asarray(truncated) <= max_trunc)
        out[ok] = level
    return out


POINT_SELECTIONS = ("front", "all")
"""Which velodyne rows a record stores (``occdata convert kitti --points``): ``front`` (default) those of
:func:`keep_points`, ``all`` every row of the file, in file order."""


def check_point_selection(points: str) -> None:
    """Raise ValueError unless ``points`` is one of :data:`POINT_SELECTIONS`."""
    if points not in POINT_SELECTIONS:
        raise ValueError(f"points must be one of {', '.join(POINT_SELECTIONS)}, got {points!r}")


def keep_points(points_frame: np.ndarray, origin_frame: np.ndarray) -> np.ndarray:
    """Mask of the points kept in the store by default (``--points front``): those whose segment from the
    sensor reaches x > 0.

    x > 0 is the half-space in front of the sample frame's origin; it contains every forward grid (the paper's
    start at x = 2 m) and everything the camera sees, so any such label set can be made again from the store.
    """
    p = points_frame
    # column by column: np.all(..., axis=1) over rows of 3 is slower (benchmarks/README.md)
    finite = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1]) & np.isfinite(p[:, 2])
    return finite & ((p[:, 0] > 0) | (origin_frame[0] > 0))


def objects_columns(
    objects: KittiObjects, rect_to_frame: np.ndarray, points_frame: np.ndarray, frame_id: str
) -> dict[str, np.ndarray]:
    """The objects-table columns of one frame (DontCare rows kept, flagged ``ignore``, with NaN 3D boxes)."""
    n = len(objects)
    ignore = np.asarray(objects.type) == "DontCare"
    boxes = kitti_to_boxes(objects.location, objects.dimensions_hwl, objects.rotation_y, rect_to_frame)
    boxes[ignore] = np.nan
    num_points = np.zeros(n, dtype=np.int32)
    if np.any(~ignore):
        num_points[~ignore] = points_in_boxes(points_frame, boxes[~ignore]).astype(np.int32)
    difficulty = kitti_difficulty(objects.bbox, objects.occluded, objects.truncated)
    difficulty[ignore] = NO_DIFFICULTY
    return {
        "frame_id": np.full(n, frame_id, dtype=object),
        "class_name": np.asarray(objects.type, dtype=object),
        "box_3d": boxes,
        "box_2d": np.asarray(objects.bbox, dtype=np.float64),
        "truncation": np.asarray(objects.truncated, dtype=np.float32),
        "occlusion": np.asarray(objects.occluded, dtype=np.int8),
        "alpha": np.asarray(objects.alpha, dtype=np.float64),
        "rotation_y": np.asarray(objects.rotation_y, dtype=np.float64),
        "dimensions_hwl": np.asarray(objects.dimensions_hwl, dtype=np.float64),
        "location": np.asarray(objects.location, dtype=np.float64),
        "difficulty": difficulty,
        "num_lidar_points": num_points,
        "ignore": ignore,
    }


def frame_record(
    entry: KittiEntry, label_sets: dict[str, LabelConfig], image_format: str = "raw", points: str = "front"
) -> dict:
    """Read and convert one KITTI frame.

    Parameters
    ----------
    entry : the frame's files.
    label_sets : name -> configuration of every label set to make.
    image_format : "raw" (decoded RGB pixels, compressed by the store) or "png" (the original file bytes).
    points : which velodyne rows to store (:data:`POINT_SELECTIONS`): "front" (:func:`keep_points`) or "all"
        (every row, in file order; the frame row then records ``point_selection = "all"``). The labels and
        the objects' point counts are made from the stored points: for every grid in front of the sensor
        (the paper's) the points ``all`` adds change none of them (their segments never reach x > 0).

    Returns
    -------
    A store FrameRecord: {"frame": row, "calibration": row, "objects": columns, "arrays": name -> array}.

    Raises
    ------
    InputError naming the file, for any unreadable or inconsistent input (NaN points included).
    """
    check_point_selection(points)
    calib = read_calib(entry.calib)
    geometry = kitti_frame(calib)
    raw = read_velodyne(entry.velodyne)
    bad = ~(np.isfinite(raw[:, 0]) & np.isfinite(raw[:, 1]) & np.isfinite(raw[:, 2]) & np.isfinite(raw[:, 3]))
    if np.any(bad):
        raise InputError(entry.velodyne, f"{int(bad.sum())} of {len(raw)} points have NaN or infinite values")
    image = read_image(entry.image)
    height, width = image.shape[:2]
    points_frame = transform_points(geometry.lidar_to_frame, raw[:, :3])
    origin = geometry.lidar_origin
    if points == "front":
        keep = keep_points(points_frame, origin)
        # np.compress: a boolean row index of these arrays takes 5x as long (benchmarks/README.md, convert.py)
        points_frame, stored = np.compress(keep, points_frame, axis=0), np.compress(keep, raw, axis=0)
    else:
        stored = raw  # every row, as the file holds it
    objects = read_labels(entry.label) if entry.label is not None else None

    arrays: dict[str, np.ndarray] = {"points": stored}
    if image_format == "png":
        arrays["image_bytes"] = np.frombuffer(Path(entry.image).read_bytes(), dtype=np.uint8)
    elif image_format == "raw":
        arrays["image"] = image
    else:
        raise ValueError(f"image_format must be 'raw' or 'png', got {image_format!r}")
    camera, lidar = Camera(geometry.K, geometry.cam_to_frame, (height, width)), Points(points_frame, origin)
    for name, config in label_sets.items():
        labels = make_labels(stored_labels(config), config, camera, lidar)
        for key, value in labels.items():
            arrays[f"labels/{name}/{key}"] = value

    frame = {
        "frame_id": entry.frame_id,
        "split": entry.split,
        "sequence": "",
        "timestamp": np.int64(-1),
        "image_height": np.int32(height),
        "image_width": np.int32(width),
        "K": geometry.K,
        "lidar_to_frame": geometry.lidar_to_frame,
        "cam_to_frame": geometry.cam_to_frame,
        "lidar_origins": origin.reshape(1, 3),
        "num_points": np.int64(len(stored)),
        "num_points_raw": np.int64(len(raw)),
        "num_objects": np.int32(0 if objects is None else len(objects)),
        "source_image": str(Path(entry.image).name),
        "source_velodyne": str(Path(entry.velodyne).name),
        "source_calib": str(Path(entry.calib).name),
        "source_label": "" if entry.label is None else str(Path(entry.label).name),
    }
    if points == "all":  # a default store has no such column (its rows as before): absent means "front"
        frame["point_selection"] = points
    calibration = {
        "frame_id": entry.frame_id,
        "P0": calib.P0,
        "P1": calib.P1,
        "P2": calib.P2,
        "P3": calib.P3,
        "R0_rect": calib.R0_rect,
        "Tr_velo_to_cam": calib.Tr_velo_to_cam,
        # NaN for a file without it: one column type for every row (an Arrow null would read back as zeros)
        "Tr_imu_to_velo": np.full((3, 4), np.nan) if calib.Tr_imu_to_velo is None else calib.Tr_imu_to_velo,
    }
    if objects is None:
        objects = KittiObjects.empty()
    columns = objects_columns(objects, geometry.rect_to_frame, points_frame, entry.frame_id)
    return {"frame": frame, "calibration": calibration, "objects": columns, "arrays": arrays}
