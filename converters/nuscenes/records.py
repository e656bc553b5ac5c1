"""One nuScenes camera sample -> one store record (CONVENTIONS.md).

A sample (a key frame) gives one store row per camera, id ``<sample_token>/<CHANNEL>``, each with its own K, image
size, sample frame (:mod:`occdata.geometry.nuscenes_frame`: the ego at the camera's timestamp, levelled onto the
camera's vertical plane), points and labels:

- **points**: the sample's LIDAR_TOP key frame sweep (``samples/LIDAR_TOP/*.pcd.bin``: x, y, z, intensity, ring as
  float32), stored as x, y, z, intensity in its sensor frame, and with ``sweeps`` the previous N sweeps of its
  prev chain, each moved through its own ego pose and calibration into the key sweep's sensor frame (stored after
  the key sweep's points, in chain order). ``laser`` is each point's sweep (0 the key sweep), ``lidar_origins`` each
  sweep's sensor origin in the sample frame: the voxel grid's rays start where each sweep was taken.
  ``lidar_to_frame`` maps the key sweep's sensor frame to the sample frame through the global frame.
- **objects**: every annotation of the sample, ``in_image`` where the devkit's ``get_sample_data(camera,
  BoxVisibility.ANY)`` keeps it (a corner at least 1 m in front inside the image, every corner 0.1 m in front):
  the dataset serves those, the evaluation scores whole samples. In the sample frame (centre and size exact,
  yaw the heading projected), and as nuScenes gives them (global translation, size, rotation, velocity);
  ``class_name`` the detection class (the devkit's category mapping), or the category where it has none
  (``ignore`` then); the category, attribute, visibility level, ``num_lidar_pts``, ``num_radar_pts``, the
  velocity as the devkit's ``box_velocity`` defines it (centred difference of the instance's neighbouring
  annotations within 1.5 s, 3 s centred; NaN where none), the 2D box of the projected corners clipped to the
  image, and the annotation and instance tokens.
- **image**: the camera's JPEG, as published (``image_bytes``).

By default (``points="camera"``) a record stores only the points in front of its camera that project into its
image grown by half its size on every side (:func:`camera_window`: what crops and zoom-outs can show), and makes
its labels from every point, as a Waymo ``--points camera`` store does: a sample then holds about a sixth of the
sweep instead of the whole of it six times a key frame. Its voxel grid cannot be made again from the stored
points (a flip of the default, y-symmetric grid reverses it instead); ``points="all"`` stores every point.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from occdata.classes import NUSCENES_DETECTION_OF_CATEGORY
from occdata.errors import InputError
from occdata.formats.nuscenes_tables import SceneRecords
from occdata.geometry.boxes import points_in_boxes
from occdata.geometry.fixed_order import matmul
from occdata.geometry.nuscenes_frame import (
    CameraSampleGeometry,
    annotation_boxes,
    camera_sample_geometry,
    view_points,
    visible_any,
)
from occdata.geometry.quaternion import pose_from_quaternion, quaternion_to_matrix
from occdata.geometry.rigid import invert, transform_points
from occdata.labels.config import LabelConfig
from occdata.labels.stage import make_labels, stored_labels
from occdata.sample import Camera, Points

LIDAR = "LIDAR_TOP"

POINT_SELECTIONS = ("camera", "all")
"""What a record stores of its sweeps' points (``--points``): the camera window's, or all."""

CAMERA_WINDOW_MARGIN = 0.5
"""The camera window is the image grown by this share of its width and height on every side, in front of the
camera: what a zoom-out crop (``RandomCropScale``, up to 1.4 W wide) can bring into a training image, where the
depth labels are made again from the stored points."""

MAX_VELOCITY_GAP = 1.5
"""Seconds between two annotations of an instance beyond which the devkit gives no velocity (twice for a centred
difference)."""


def read_lidar_sweep(path: Path) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity of a ``*.pcd.bin`` sweep (5 float32 a point; the ring index dropped).

    Raises InputError naming the file when it is missing, not a whole number of points, or not finite.
    """
    try:
        data = np.fromfile(path, dtype="<f4")
    except OSError as e:
        raise InputError(path, f"cannot read the LiDAR sweep: {e.strerror}") from None
    if data.size % 5:
        raise InputError(path, f"a LiDAR sweep holds 5 float32 a point; {data.size} values are not whole points")
    points = data.reshape(-1, 5)[:, :4]
    if not np.isfinite(points).all():
        raise InputError(path, f"{int((~np.isfinite(points)).any(axis=1).sum())} points are not finite")
    return np.ascontiguousarray(points)


def camera_window(
    points_frame: np.ndarray, cam_to_frame: np.ndarray, K: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """(N,) bool: the points in front of the camera whose projection falls in the image grown by
    :data:`CAMERA_WINDOW_MARGIN` on every side (and one pixel of slack: a point kept in doubt is harmless)."""
    h, w = size
    cam = transform_points(invert(cam_to_frame), points_frame)
    z = cam[:, 2]
    u, v = view_points(cam, K)
    mu, mv = CAMERA_WINDOW_MARGIN * w + 1.5, CAMERA_WINDOW_MARGIN * h + 1.5
    return (z > 0) & (u >= -mu) & (u < w + mu) & (v >= -mv) & (v < h + mv)


def _pose(record: Mapping) -> np.ndarray:
    return pose_from_quaternion(record["translation"], record["rotation"])


def _chain(scene: SceneRecords, sample_data_token: str) -> tuple[np.ndarray, np.ndarray]:
    """(sensor -> ego, ego -> global) of a sample_data."""
    sd = scene.sample_data[sample_data_token]
    return _pose(scene.calibrated_sensor[sd["calibrated_sensor_token"]]), _pose(scene.ego_pose[sd["ego_pose_token"]])


def _sweep_tokens(scene: SceneRecords, key_token: str, sweeps: int) -> list[str]:
    """The key sweep and up to ``sweeps`` previous ones of its prev chain (within the scene), in that order."""
    tokens = [key_token]
    while len(tokens) <= sweeps:
        prev = scene.sample_data[tokens[-1]]["prev"]
        if not prev or prev not in scene.sample_data:
            break
        tokens.append(prev)
    return tokens


def sample_points(
    scene: SceneRecords, root: Path, geometry: CameraSampleGeometry, lidar_token: str, sweeps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (N, 4) float32 in the key sweep's sensor frame, laser (N,) uint8, lidar_origins (S, 3) float64 in
    the sample frame) of a sample's key sweep and its previous ``sweeps`` sweeps (module docstring)."""
    frame_to_key = invert(geometry.lidar_to_frame)
    parts, lasers, origins = [], [], []
    for k, token in enumerate(_sweep_tokens(scene, lidar_token, sweeps)):
        xyzi = read_lidar_sweep(root / scene.sample_data[token]["filename"])
        if k == 0:
            sweep_to_frame = geometry.lidar_to_frame
        else:
            to_ego, ego_to_global = _chain(scene, token)
            sweep_to_frame = matmul(matmul(geometry.global_to_frame, ego_to_global), to_ego)
            moved = transform_points(matmul(frame_to_key, sweep_to_frame), xyzi[:, :3])
            xyzi = np.column_stack([moved, xyzi[:, 3]]).astype(np.float32)
        parts.append(xyzi)
        lasers.append(np.full(len(xyzi), k, dtype=np.uint8))
        origins.append(sweep_to_frame[:3, 3].copy())
    return np.concatenate(parts), np.concatenate(lasers), np.stack(origins)


def _box_corners_camera(scene: SceneRecords, tokens: list[str], global_to_camera: np.ndarray) -> np.ndarray:
    """(M, 8, 3) the annotations' true corners (their own up) in the camera frame, the devkit's ``Box.corners``."""
    out = np.empty((len(tokens), 8, 3))
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=np.float64)
    for m, token in enumerate(tokens):
        a = scene.sample_annotation[token]
        w, length, h = (float(v) for v in a["size"])
        local = signs * np.array([length / 2, w / 2, h / 2])
        world = matmul(local, quaternion_to_matrix(a["rotation"]).T) + np.asarray(a["translation"], dtype=np.float64)
        out[m] = transform_points(global_to_camera, world)
    return out


def _velocity(scene: SceneRecords, token: str) -> np.ndarray:
    """The devkit's ``box_velocity`` of an annotation, global frame (3,), NaN where it gives none."""
    current = scene.sample_annotation[token]
    prev, nxt = current["prev"], current["next"]
    prev = prev if prev in scene.sample_annotation else ""
    nxt = nxt if nxt in scene.sample_annotation else ""
    if not prev and not nxt:
        return np.full(3, np.nan)
    first = scene.sample_annotation[prev] if prev else current
    last = scene.sample_annotation[nxt] if nxt else current
    time_of = {s["token"]: 1e-6 * s["timestamp"] for s in scene.samples}
    gap = time_of[last["sample_token"]] - time_of[first["sample_token"]]
    if gap > (2 * MAX_VELOCITY_GAP if prev and nxt else MAX_VELOCITY_GAP):
        return np.full(3, np.nan)
    return (np.asarray(last["translation"], dtype=np.float64) - np.asarray(first["translation"])) / gap


def objects_columns(
    scene: SceneRecords,
    sample_token: str,
    geometry: CameraSampleGeometry,
    K: np.ndarray,
    size: tuple[int, int],
    points_frame: np.ndarray,
) -> dict[str, np.ndarray]:
    """Every annotation of the sample, flagged ``in_image`` where the devkit's ANY rule keeps it for this camera
    (module docstring): equal-length columns, M rows in the sample's annotation order. The annotations the
    image does not show are kept for the evaluation, which scores a whole sample (the dataset serves only those
    ``in_image``); their ``box_2d`` is NaN."""
    tokens = list(scene.annotations_of.get(sample_token, []))
    global_to_camera = matmul(invert(geometry.cam_to_frame), geometry.global_to_frame)
    corners = _box_corners_camera(scene, tokens, global_to_camera)
    in_image = visible_any(corners, K, size) if tokens else np.zeros(0, dtype=bool)
    anns = [scene.sample_annotation[t] for t in tokens]
    translations = np.array([a["translation"] for a in anns], dtype=np.float64).reshape(-1, 3)
    sizes = np.array([a["size"] for a in anns], dtype=np.float64).reshape(-1, 3)
    rotations = np.array([a["rotation"] for a in anns], dtype=np.float64).reshape(-1, 4)
    boxes = annotation_boxes(translations, sizes, rotations, geometry.global_to_frame)
    categories = [scene.category_name(t) for t in tokens]
    velocity = np.array([_velocity(scene, t) for t in tokens]).reshape(-1, 3)
    velocity_frame = matmul(velocity, geometry.global_to_frame[:3, :3].T) if len(tokens) else velocity
    h, w = size
    u, v = view_points(corners, K)
    box_2d = np.stack(
        [np.clip(u.min(axis=1), 0, w - 1), np.clip(v.min(axis=1), 0, h - 1),
         np.clip(u.max(axis=1), 0, w - 1), np.clip(v.max(axis=1), 0, h - 1)], axis=1,
    ).reshape(-1, 4)  # fmt: skip
    box_2d[~in_image] = np.nan
    attributes = [scene.attribute_names(t) for t in tokens]
    return {
        "class_name": np.array([NUSCENES_DETECTION_OF_CATEGORY.get(c, c) for c in categories], dtype=object),
        "category": np.array(categories, dtype=object),
        "box_3d": boxes,
        "box_2d": box_2d,
        "in_image": in_image,
        "ignore": np.array([c not in NUSCENES_DETECTION_OF_CATEGORY for c in categories], dtype=bool),
        "difficulty": np.full(len(tokens), -1, dtype=np.int8),
        "num_lidar_points": np.asarray(points_in_boxes(points_frame, boxes), dtype=np.int32),
        "num_lidar_pts": np.array([a["num_lidar_pts"] for a in anns], dtype=np.int32),
        "num_radar_pts": np.array([a["num_radar_pts"] for a in anns], dtype=np.int32),
        "attribute": np.array([names[0] if names else "" for names in attributes], dtype=object),
        "visibility": np.array([scene.visibility_level(t) or "" for t in tokens], dtype=object),
        "velocity": velocity_frame,
        "translation_global": translations,
        "size_wlh": sizes,
        "rotation_global": rotations,
        "velocity_global": velocity,
        "annotation_token": np.array(tokens, dtype=object),
        "instance_token": np.array([a["instance_token"] for a in anns], dtype=object),
    }


def _camera_image(root: Path, cam_sd: Mapping) -> tuple[np.ndarray, tuple[int, int]]:
    """A camera sample_data's file as stored (its JPEG bytes) and its (H, W), checked: it reads, decodes, and is
    of the size its record says (InputError naming the file otherwise)."""
    image_path = root / cam_sd["filename"]
    try:
        jpeg = np.fromfile(image_path, dtype=np.uint8)
    except OSError as e:
        raise InputError(image_path, f"cannot read the image: {e.strerror}") from None
    decoded = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
    if decoded is None:
        raise InputError(image_path, "the image does not decode")
    height, width = decoded.shape[:2]
    if (width, height) != (cam_sd["width"], cam_sd["height"]):
        raise InputError(
            image_path, f"the image is {width} x {height}, its sample_data says {cam_sd['width']} x {cam_sd['height']}"
        )
    return jpeg, (height, width)


def camera_sample_record(
    scene: SceneRecords,
    root: Path,
    sample: Mapping,
    channel: str,
    split: str,
    label_sets: Mapping[str, LabelConfig],
    sweeps: int = 0,
    points: str = "camera",
) -> dict:
    """The store record of one camera image of a key frame (module docstring).

    ``points``: "camera" stores the points of the camera window (:func:`camera_window`), "all" every point of the
    sweeps. The labels and the objects' point counts are made from every point either way.

    Raises
    ------
    InputError
        Naming the file or the record: a missing channel in the key frame, an image that does not decode or is
        not of the size its sample_data says, a bad LiDAR sweep.
    """
    root = Path(root)
    frames = scene.key_frames.get(sample["token"], {})
    if channel not in frames or LIDAR not in frames:
        missing = channel if channel not in frames else LIDAR
        raise InputError(root / "sample_data.json", f"sample {sample['token']} has no {missing} key frame")
    cam_token, lidar_token = frames[channel], frames[LIDAR]
    cam_sd = scene.sample_data[cam_token]
    cam_cs = scene.calibrated_sensor[cam_sd["calibrated_sensor_token"]]
    K = np.asarray(cam_cs["camera_intrinsic"], dtype=np.float64).reshape(3, 3)
    camera_to_ego, camera_ego = _chain(scene, cam_token)
    lidar_to_ego, lidar_ego = _chain(scene, lidar_token)
    geometry = camera_sample_geometry(camera_to_ego, camera_ego, lidar_to_ego, lidar_ego)

    jpeg, (height, width) = _camera_image(root, cam_sd)
    if points not in POINT_SELECTIONS:
        raise ValueError(f"points must be one of {', '.join(POINT_SELECTIONS)}, got {points!r}")
    xyzi, laser, origins = sample_points(scene, root, geometry, lidar_token, sweeps)
    points_frame = transform_points(geometry.lidar_to_frame, xyzi[:, :3])
    point_origins = origins[laser.astype(np.intp)] if len(origins) > 1 else origins[0]
    camera = Camera(K, geometry.cam_to_frame, (height, width))
    arrays: dict[str, np.ndarray] = {"image_bytes": jpeg}
    for name, config in label_sets.items():
        labels = make_labels(stored_labels(config), config, camera, Points(points_frame, point_origins))
        for key, value in labels.items():
            arrays[f"labels/{name}/{key}"] = value
    objects = objects_columns(scene, sample["token"], geometry, K, (height, width), points_frame)
    if points == "camera":
        keep = camera_window(points_frame, geometry.cam_to_frame, K, (height, width))
        xyzi, laser = np.ascontiguousarray(xyzi[keep]), laser[keep]
    arrays.update(points=xyzi, laser=laser)

    frame_id = f"{sample['token']}/{channel}"
    lidar_sd = scene.sample_data[lidar_token]
    lidar_ego_translation = np.asarray(scene.ego_pose[lidar_sd["ego_pose_token"]]["translation"], dtype=np.float64)
    row = {
        "frame_id": frame_id,
        "camera": channel,
        "split": split,
        "sequence": scene.name,
        "timestamp": np.int64(cam_sd["timestamp"]),
        "image_height": np.int32(height),
        "image_width": np.int32(width),
        "K": K,
        "lidar_to_frame": geometry.lidar_to_frame,
        "cam_to_frame": geometry.cam_to_frame,
        "global_to_frame": geometry.global_to_frame,
        "lidar_origins": origins,
        "num_points": np.int64(len(xyzi)),
        "num_points_raw": np.int64(len(points_frame)),
        "point_selection": points,
        "camera_margin": np.float64(CAMERA_WINDOW_MARGIN),
        "num_objects": np.int32(len(objects["class_name"])),
        "sample_token": sample["token"],
        "camera_token": cam_token,
        "lidar_token": lidar_token,
        "lidar_timestamp": np.int64(lidar_sd["timestamp"]),
        "lidar_ego_translation": lidar_ego_translation,
        "sweeps": np.int32(len(origins) - 1),
        "sweeps_asked": np.int32(sweeps),
        "location": scene.log.get("location", ""),
    }
    calibration = {
        "frame_id": frame_id,
        "camera_to_ego": camera_to_ego,
        "camera_ego_to_global": camera_ego,
        "lidar_to_ego": lidar_to_ego,
        "lidar_ego_to_global": lidar_ego,
    }
    return {"frame": row, "calibration": calibration, "objects": objects, "arrays": arrays}
