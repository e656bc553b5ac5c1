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
from occdata.eval.nuscenes import ATTRIBUTE_OF, DETECTION_NAMES, LABEL_OF, BikeRacks, NuscenesBoxes, quaternion_yaw
from occdata.geometry.boxes import box_corners
from occdata.geometry.fixed_order import arctan2, cos, matmul, sin
from occdata.geometry.nuscenes_frame import visible_any
from occdata.geometry.rigid import invert, transform_points
from occdata.store import Store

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
    rows = store.frame_indices(split)
    if cameras:
        rows = rows[store.camera_rows(cameras)[rows]]
    tokens = np.asarray(store.column("sample_token")).astype(str)
    order: dict[str, list[int]] = {}
    for r in rows.tolist():
        order.setdefault(str(tokens[r]), []).append(int(r))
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
        gt["label"].append([LABEL_OF[n] for n in names[scored]])
        gt["attr"].append([ATTRIBUTE_OF[a] for a in np.asarray(first["attribute"]).astype(str)[scored]])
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
    # CONVENTIONS' box (x, y, z, l, w, h, yaw) of each prediction, global frame; nuScenes' size is (w, l, h)
    boxes = np.column_stack([pred.translation, pred.size[:, [1, 0, 2]], pred.yaw])
    for s, sample_rows in enumerate(truth.rows):
        idx = np.flatnonzero(pred.sample == s)
        if idx.size == 0:
            continue
        world = box_corners(boxes[idx])
        for r in sample_rows:
            to_camera = matmul(invert(store.matrix("cam_to_frame", r)), store.matrix("global_to_frame", r))
            cam = transform_points(to_camera, world.reshape(-1, 3)).reshape(-1, 8, 3)
            keep[idx] |= visible_any(cam, store.matrix("K", r), store.image_size(r))
    return keep


class NuscenesSubmission:
    """Predictions made on a nuScenes store's camera samples, gathered into a results file's boxes.

    A detector that runs on the store's samples gives boxes in each sample's frame (``boxes_3d`` of the dataset:
    x, y, z, l, w, h, yaw); :meth:`add` moves them to the global frame exactly (the sample's ``global_to_frame``
    inverted; the yaw is the heading turned into the global frame, projected on its x-y plane), under the
    sample's sample token. Several cameras' boxes of one object stay several boxes: merging them (NMS across
    cameras, as FCOS3D does) is the detector's business. :meth:`write` writes the results JSON (a submission),
    :meth:`evaluate` scores it against the split.
    """

    def __init__(self, store: Store, split: str):
        self.store = store
        self.split = split
        self.truth = ground_truth(store, split)
        self._sample_of = {t: k for k, t in enumerate(self.truth.sample_tokens)}
        self._row_of = {store.frame_id(int(r)): int(r) for rows in self.truth.rows for r in rows}
        self._parts: list[NuscenesBoxes] = []

    def add(
        self,
        frame_id: str,
        boxes_3d: np.ndarray,
        scores: np.ndarray,
        names: Sequence[str],
        velocity: np.ndarray | None = None,
        attributes: Sequence[str] | None = None,
    ) -> None:
        """Add one camera sample's predictions.

        Parameters
        ----------
        frame_id : the store sample (``<sample_token>/<CHANNEL>``) the boxes were predicted on.
        boxes_3d : (M, 7) x, y, z, l, w, h, yaw in that sample's frame (metres, radians).
        scores : (M,) detection scores.
        names : (M,) detection class names (``car``, ``pedestrian``, ...).
        velocity : (M, 2) or (M, 3) m/s in the sample frame (x, y[, z]); None: unknown (NaN).
        attributes : (M,) attribute names ("" for none); None: none.
        """
        if frame_id not in self._row_of:
            raise OccDataError(f"{self.store.root}: no sample {frame_id!r} in split {self.split!r}")
        row = self._row_of[frame_id]
        b = np.asarray(boxes_3d, dtype=np.float64).reshape(-1, 7)
        m = len(b)
        frame_to_global = invert(self.store.matrix("global_to_frame", row))
        heading = np.stack([cos(b[:, 6]), sin(b[:, 6]), np.zeros(m)], axis=1)
        heading = matmul(heading, frame_to_global[:3, :3].T)
        v = np.full((m, 3), np.nan) if velocity is None else np.asarray(velocity, dtype=np.float64)
        v = v.reshape(m, v.shape[-1] if v.ndim == 2 else 3)
        if v.shape[1] == 2:
            v = np.concatenate([v, np.zeros((m, 1))], axis=1)
        v_global = matmul(v, frame_to_global[:3, :3].T)
        unknown = sorted({n for n in names if n not in LABEL_OF})
        if unknown:
            raise OccDataError(f"unknown detection classes {unknown}; nuScenes has {', '.join(DETECTION_NAMES)}")
        attrs = [""] * m if attributes is None else list(attributes)
        self._parts.append(
            NuscenesBoxes(
                sample=np.full(m, self._sample_of[str(self.store.column("sample_token")[row])]),
                translation=transform_points(frame_to_global, b[:, :3]),
                size=b[:, [4, 3, 5]],
                yaw=arctan2(heading[:, 1], heading[:, 0]),
                velocity=v_global[:, :2],
                label=[LABEL_OF[n] for n in names],
                attribute=[ATTRIBUTE_OF[a] for a in attrs],
                score=np.asarray(scores, dtype=np.float64).reshape(m),
            )
        )

    def boxes(self) -> NuscenesBoxes:
        """Every box added, in the order added."""
        names = ("sample", "translation", "size", "yaw", "velocity", "label", "attribute", "score")
        empty = {"translation": (0, 3), "size": (0, 3), "velocity": (0, 2)}
        return NuscenesBoxes(
            **{f: np.concatenate([np.zeros(empty.get(f, (0,))), *(getattr(p, f) for p in self._parts)]) for f in names}
        )

    def write(self, path, meta: dict | None = None) -> None:
        """The results JSON of every sample of the split (those without predictions with none)."""
        from occdata.eval.nuscenes_files import write_nuscenes_results

        write_nuscenes_results(path, self.truth.sample_tokens, self.boxes(), meta)

    def evaluate(self) -> dict:
        """The devkit's metrics summary of the boxes added, against the split's ground truth."""
        from occdata.eval.nuscenes import evaluate_nuscenes

        t = self.truth
        return evaluate_nuscenes(t.boxes, self.boxes(), t.ego_translation, t.racks)[0]
