"""The nuScenes detection evaluation of a store's split: its ground truth as the devkit loads it, and predictions
kept to chosen cameras.

A nuScenes store holds one row per camera image of a key frame, each with every annotation of its sample
(``in_image`` where the devkit's ``BoxVisibility.ANY`` rule shows it in that camera) as nuScenes gives them
(global translation, size, rotation, the devkit's ``box_velocity``). The ground truth of a sample is then what
the devkit's ``load_gt`` makes of the sample: the annotations with a detection class, their attribute (one at
most), velocity (x, y), LiDAR + radar points, with the LiDAR key frame's ego position for the class ranges and
the sample's bicycle racks (``static_object.bicycle_rack``).

**Per camera** (``cameras``): a sample's ground truth is its annotations that the ANY rule shows in one of the
chosen cameras, and a prediction counts when the same rule shows its box (upright at its yaw, as results files
give boxes) in one of them: the devkit's own visibility rule, applied to both sides.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from occdata.errors import OccDataError
from occdata.eval.nuscenes import ATTRIBUTE_NAMES, DETECTION_NAMES, BikeRacks, NuscenesBoxes, quaternion_yaw
from occdata.geometry.fixed_order import cos, matmul, sin
from occdata.geometry.nuscenes_frame import visible_any
from occdata.geometry.rigid import invert, transform_points
from occdata.store import Store
from occdata.store.selection import camera_rows, split_rows

BIKE_RACK = "static_object.bicycle_rack"


@dataclass(frozen=True)
class NuscenesGroundTruth:
    """A split's samples and what the evaluation needs of them.

    Attributes
    ----------
    sample_tokens : (S,) the split's samples, in store order.
    boxes : their ground truth (global frame), ``sample`` indexing ``sample_tokens``.
    ego_translation : (S, 3) the ego position at each sample's LiDAR key frame, metres.
    racks : the samples' bicycle racks.
    rows : sample -> the store rows of its chosen cameras.
    """

    sample_tokens: list[str]
    boxes: NuscenesBoxes
    ego_translation: np.ndarray
    racks: BikeRacks
    rows: list[list[int]]


def ground_truth(store: Store, split: str, cameras: Sequence[str] | None = None) -> NuscenesGroundTruth:
    """The split's ground truth (module docstring); ``cameras`` None scores whole samples.

    Raises OccDataError for a store that is not a nuScenes one, or a split or camera it does not hold.
    """
    if store.dataset != "nuscenes":
        raise OccDataError(f"{store.root}: the nuScenes metric needs a nuScenes store, this one is {store.dataset}")
    rows = split_rows(store, split)
    if cameras:
        rows = rows[camera_rows(store, cameras)[rows]]
    tokens = np.asarray(store.column("sample_token")).astype(str)
    order: dict[str, list[int]] = {}
    for r in rows.tolist():
        order.setdefault(str(tokens[r]), []).append(int(r))
    label_of = {name: k for k, name in enumerate(DETECTION_NAMES)}
    attribute_of = {"": -1, **{name: k for k, name in enumerate(ATTRIBUTE_NAMES)}}
    gt: dict[str, list] = {k: [] for k in ("sample", "translation", "size", "yaw", "velocity", "label", "attr", "n")}
    racks: dict[str, list] = {k: [] for k in ("sample", "translation", "size", "rotation")}
    ego = np.zeros((len(order), 3))
    for s, sample_rows in enumerate(order.values()):
        first = store.objects_of(sample_rows[0])  # every row of a sample holds all its annotations
        ego[s] = store.matrix("lidar_ego_translation", sample_rows[0])
        shown = np.ones(len(first["class_name"]), dtype=bool)
        if cameras:
            shown = np.zeros(len(first["class_name"]), dtype=bool)
            for r in sample_rows:
                shown |= np.asarray(store.objects_of(r)["in_image"], dtype=bool)
        names = np.asarray(first["class_name"]).astype(str)
        scored = shown & np.isin(names, DETECTION_NAMES)
        gt["sample"].append(np.full(int(scored.sum()), s))
        gt["translation"].append(np.asarray(first["translation_global"])[scored])
        gt["size"].append(np.asarray(first["size_wlh"])[scored])
        gt["yaw"].append(quaternion_yaw(np.asarray(first["rotation_global"])[scored].reshape(-1, 4)))
        gt["velocity"].append(np.asarray(first["velocity_global"])[scored][:, :2])
        gt["label"].append([label_of[n] for n in names[scored]])
        gt["attr"].append([attribute_of[a] for a in np.asarray(first["attribute"]).astype(str)[scored]])
        gt["n"].append((np.asarray(first["num_lidar_pts"]) + np.asarray(first["num_radar_pts"]))[scored])
        rack = np.asarray(first["category"]).astype(str) == BIKE_RACK
        racks["sample"].append(np.full(int(rack.sum()), s))
        racks["translation"].append(np.asarray(first["translation_global"])[rack])
        racks["size"].append(np.asarray(first["size_wlh"])[rack])
        racks["rotation"].append(np.asarray(first["rotation_global"])[rack])

    def joined(parts: list, width: int | None = None) -> np.ndarray:
        tail = () if width is None else (width,)
        arrays = [np.asarray(p, dtype=np.float64).reshape(-1, *tail) for p in parts]
        return np.concatenate([np.zeros((0, *tail)), *arrays])

    boxes = NuscenesBoxes(
        sample=joined(gt["sample"]).astype(np.int64),
        translation=joined(gt["translation"], 3),
        size=joined(gt["size"], 3),
        yaw=joined(gt["yaw"]),
        velocity=joined(gt["velocity"], 2),
        label=joined(gt["label"]).astype(np.int64),
        attribute=joined(gt["attr"]).astype(np.int64),
        num_pts=joined(gt["n"]).astype(np.int64),
    )
    rack_boxes = BikeRacks(
        joined(racks["sample"]).astype(np.int64),
        joined(racks["translation"], 3),
        joined(racks["size"], 3),
        joined(racks["rotation"], 4),
    )
    return NuscenesGroundTruth(list(order), boxes, ego, rack_boxes, list(order.values()))


def shown_in_cameras(store: Store, truth: NuscenesGroundTruth, pred: NuscenesBoxes) -> np.ndarray:
    """(N,) bool: the predictions the devkit's ANY rule shows (their box upright at its yaw) in one of the
    chosen cameras of their sample (``truth.rows``)."""
    keep = np.zeros(len(pred), dtype=bool)
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=np.float64)
    for s, sample_rows in enumerate(truth.rows):
        idx = np.flatnonzero(pred.sample == s)
        if idx.size == 0:
            continue
        w, length, h = pred.size[idx].T
        c, sn = cos(pred.yaw[idx]), sin(pred.yaw[idx])
        local = signs[None] * np.stack([length / 2, w / 2, h / 2], axis=1)[:, None, :]
        x = c[:, None] * local[..., 0] - sn[:, None] * local[..., 1]
        y = sn[:, None] * local[..., 0] + c[:, None] * local[..., 1]
        world = np.stack([x, y, local[..., 2]], axis=2) + pred.translation[idx][:, None, :]
        for r in sample_rows:
            to_camera = matmul(invert(store.matrix("cam_to_frame", r)), store.matrix("global_to_frame", r))
            cam = transform_points(to_camera, world.reshape(-1, 3)).reshape(-1, 8, 3)
            keep[idx] |= visible_any(cam, store.matrix("K", r), store.image_size(r))
    return keep
