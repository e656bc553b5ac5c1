"""``Evaluator``: predictions of one split of a store against the store's own ground truth.

Predictions come in the sample frame exactly as :class:`~occdata.OccDataset` gives its (un-augmented) samples,
one call of :meth:`Evaluator.add` per frame, or from the files users already have (a KITTI folder of
``<frame_id>.txt``, a Waymo ``metrics_pb2.Objects`` file, or the ``NNNNNN.txt`` of a store exported by ``occdata
export kitti`` with its ``frame_ids.txt``, on either store). KITTI predictions are kept in the sample frame,
Waymo ones in the vehicle frame (the frame of their files and of the official metric), so that a file read
and written again is the same file. Frame ids that match nothing in the split are counted and shown, never
scored as misses; frames of the split without predictions are scored as frames without detections (and counted too).
Evaluators built on several DDP ranks merge (:meth:`Evaluator.merge`, :meth:`Evaluator.gather`) to the
single-process result.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occdata.classes import DEFAULT_CLASSES, WAYMO_CLASS_OF_KITTI_NAME
from occdata.errors import OccDataError
from occdata.eval.kitti import KittiCurves, kitti_ap, kitti_pr_curves, observation_angle, project_boxes_2d
from occdata.eval.kitti_files import (
    KNOWN_CLASSES,
    read_frame_ids,
    read_kitti_folder,
    write_kitti_folder,
)
from occdata.eval.let import LET_IOU, evaluate_let
from occdata.eval.waymo import WAYMO_IOU, FrameBoxes, evaluate_waymo
from occdata.eval.waymo_files import CAMERA_NUMBERS, TYPE_OF_CLASS, read_waymo_objects, write_waymo_objects
from occdata.geometry.boxes import boxes_to_kitti, check_boxes, kitti_to_boxes, transform_boxes
from occdata.geometry.frame import KittiCalibration, kitti_frame
from occdata.geometry.rigid import invert
from occdata.store import Store

METRICS = {"kitti": "kitti", "waymo": "waymo", "waymo-let": "waymo"}
"""metric -> the dataset whose ground truth it needs."""

_CALIBRATION_KEYS = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam")
_EXAMPLES = 5


class Evaluator:
    """Collects predictions for one split of a store and scores them by the benchmark's definition.

    Parameters
    ----------
    source : a store's path, or an :class:`~occdata.OccDataset` (its store, split and classes are used).
    split : the split to score (default: the dataset's, else "val"); "trainval" is every training frame.
    metric : "kitti" (the devkit's AP_R40 / AP_R11 and AOS, :mod:`occdata.eval.kitti`) or "waymo" (3D AP / APH
        at LEVEL_1 / LEVEL_2 by type and range, :mod:`occdata.eval.waymo`) or "waymo-let" (the camera-only
        LET-3D-AP / APL / APH, :mod:`occdata.eval.let`); default: the store's dataset's own.
    classes : the class names ``labels`` index into (default: the dataset's, else the store's defaults).
    iou : Waymo only: IoU thresholds by type (default Vehicle 0.7, Pedestrian and Cyclist 0.5; LET: 0.5 / 0.3 /
        0.3), e.g. ``{"VEHICLE": 0.5}`` for the paper's second column.
    """

    def __init__(
        self,
        source: str | os.PathLike | Any,
        split: str | None = None,
        metric: str | None = None,
        classes: Sequence[str] | None = None,
        iou: dict[str, float] | None = None,
    ):
        if isinstance(source, (str, os.PathLike)):
            self.root = os.fspath(source)
            split = split or "val"
        else:  # an OccDataset
            self.root = source.root
            split = split or source.split
            classes = classes if classes is not None else source.classes
        store = Store(self.root)
        self.dataset = store.dataset
        self.metric = metric or self.dataset
        if self.metric not in METRICS:
            raise OccDataError(f"unknown metric {self.metric!r}; this evaluator computes {', '.join(METRICS)}")
        if self.metric == "kitti" and self.dataset == "waymo":
            # the devkit's Easy / Moderate / Hard need occlusion (Waymo labels none: the export writes 0),
            # truncation (0) and 2D heights whose 40 / 25 px bounds are for KITTI's 375-px images
            raise OccDataError(
                f"{self.root} is a waymo store: the kitti metric needs KITTI's difficulty (occlusion, truncation, "
                "2D height bounds for KITTI's images), which Waymo's objects do not have; score a Waymo store's "
                "KITTI-format predictions with --metric waymo or waymo-let (LEVEL_1 / LEVEL_2)"
            )
        if METRICS[self.metric] != self.dataset:
            raise OccDataError(
                f"{self.root} is a {self.dataset} store: the {self.metric} metric needs {METRICS[self.metric]} "
                "ground truth"
            )
        defaults = LET_IOU if self.metric == "waymo-let" else WAYMO_IOU
        self.iou = {**defaults, **{k.upper(): float(v) for k, v in (iou or {}).items()}}
        self._waymo = self.dataset == "waymo"
        self.split = split
        self.classes = tuple(classes) if classes is not None else DEFAULT_CLASSES.get(self.dataset, ())
        self._rows = store.frame_indices(split)  # the splits a split name stands for, as the dataset reads them
        ids = store.column("frame_id").astype(str)
        self._row_of = {str(ids[r]): int(r) for r in self._rows}
        self._store: Store | None = store
        self.predictions: dict[str, dict[str, np.ndarray]] = {}
        self.unmatched: list[str] = []
        self.unmapped: list[str] = []
        """KITTI-format prediction files (their stems) that the ``frame_ids.txt`` given does not name."""
        self.other_camera = 0
        self.dropped: Counter = Counter()
        """Prediction lines (KITTI) or objects (Waymo) of unknown classes left out, by class name."""

    # --- the store, reopened where needed (a pickled evaluator: DDP gather) ----------------------------------

    @property
    def store(self) -> Store:
        if self._store is None:
            self._store = Store(self.root)
        return self._store

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_store": None}

    @property
    def frame_ids(self) -> list[str]:
        """The split's frame ids, in store order."""
        return list(self._row_of)

    # --- adding predictions ------------------------------------------------------------------------------

    def add(
        self,
        frame_id: str,
        boxes_3d: Any,
        scores: Any,
        labels: Any,
        boxes_2d: Any = None,
    ) -> None:
        """The predictions of one frame (a second call for the same frame replaces the first: DDP samplers
        pad an epoch by giving some frames twice).

        Parameters
        ----------
        frame_id : the dataset's frame id (``sample["frame_id"]``).
        boxes_3d : (D, 7) sample frame (x, y, z, l, w, h, yaw), metres / radians, as ``OccDataset`` gives the
            un-augmented sample's boxes. Tensors are accepted.
        scores : (D,) confidence (any scale: only the order counts).
        labels : (D,) indices into ``classes``, or class names.
        boxes_2d : (D, 4) pixels, optional: without them the 3D boxes' projections into the image are used
            (the devkit needs a 2D box for its height rule and its bbox metric).
        """
        frame_id = str(frame_id)
        if frame_id not in self._row_of:
            self.unmatched.append(frame_id)
            return
        boxes = check_boxes(_numpy(boxes_3d))
        n = len(boxes)
        scores = _numpy(scores).astype(np.float64).reshape(-1)
        names = self._names(_numpy(labels).reshape(-1))
        if len(scores) != n or len(names) != n:
            raise OccDataError(
                f"frame {frame_id}: {n} boxes, {len(scores)} scores and {len(names)} labels: one each per box"
            )
        row = self._row_of[frame_id]
        if self._waymo:
            vehicle = transform_boxes(boxes, invert(self.store.matrix("lidar_to_frame", row)))
            self.predictions[frame_id] = {"boxes": vehicle, "types": _waymo_types(names), "scores": scores}
            return
        if boxes_2d is None:
            K = self.store.matrix("K", row)
            boxes2d = project_boxes_2d(boxes, K, self.store.matrix("cam_to_frame", row), self.store.image_size(row))
        else:
            boxes2d = _numpy(boxes_2d).astype(np.float64).reshape(n, 4)
        self.predictions[frame_id] = {
            "names": names,
            "scores": scores,
            "boxes_3d": boxes,
            "boxes_2d": boxes2d,
            "alpha": observation_angle(boxes, self._rect_to_frame(row)),
        }

    def _names(self, labels: np.ndarray) -> np.ndarray:
        if labels.dtype.kind in "iu":
            if len(labels) and (labels.min() < 0 or labels.max() >= len(self.classes)):
                raise OccDataError(
                    f"labels must index the classes {self.classes}, got {labels.min()} .. {labels.max()}"
                )
            return np.asarray(self.classes, dtype=str)[labels] if len(labels) else np.zeros(0, dtype=str)
        return labels.astype(str)

    def _rect_to_frame(self, row: int) -> np.ndarray:
        calib = self.store.calibration_of(row)
        return kitti_frame(KittiCalibration(**{k: calib[k] for k in _CALIBRATION_KEYS})).rect_to_frame

    def add_waymo_objects(self, path: str | Path, drop_unknown_classes: bool = False) -> None:
        """Add the predictions of a Waymo ``metrics_pb2.Objects`` file (boxes in the vehicle frame).

        An object of an unknown type (TYPE_UNKNOWN, or a number outside ``Label.Type``) is refused, or with
        ``drop_unknown_classes`` left out and counted in :attr:`dropped`. A FRONT-only store takes the objects of
        FRONT (or of no named camera); a store of several cameras (frame ids ``<context>/<timestamp>/<CAMERA>``)
        gives each object to the sample of its ``camera_name``. Objects of a camera the store does not hold are
        left out and counted in :meth:`report`."""
        self._require_waymo()
        by_camera = any(f.count("/") == 2 for f in self._row_of)
        frames = {f.rsplit("/", 1)[0] for f in self._row_of} if by_camera else self._row_of
        dropped: Counter = Counter()
        read = read_waymo_objects(path, drop_unknown_classes, dropped)
        self.dropped.update(dropped)
        for frame_id, p in read.items():
            if frame_id not in frames:
                self.unmatched.append(frame_id)
                continue
            if not by_camera:
                mine = (p["camera_name"] == 0) | (p["camera_name"] == _FRONT)
                self.other_camera += int((~mine).sum())
                self.predictions[frame_id] = {key: p[key][mine] for key in ("boxes", "types", "scores")}
                continue
            for camera in np.unique(p["camera_name"]):
                mine = p["camera_name"] == camera
                fid = f"{frame_id}/{_CAMERA_OF.get(int(camera), '')}"
                if fid in self._row_of:
                    self.predictions[fid] = {key: p[key][mine] for key in ("boxes", "types", "scores")}
                else:  # a camera the store does not hold, or none named
                    self.other_camera += int(mine.sum())

    def write_waymo_objects(self, path: str | Path) -> None:
        """Write the predictions as one Waymo ``metrics_pb2.Objects`` file (the submission format)."""
        self._require_waymo()
        write_waymo_objects(path, self.predictions)

    def _require_waymo(self) -> None:
        if not self._waymo:
            raise OccDataError(f"Waymo files need a Waymo evaluator; this one scores {self.metric}")

    def _require(self, metric: str) -> None:
        if self.metric != metric:
            raise OccDataError(f"{metric} files need a {metric} evaluator; this one scores {self.metric}")

    def add_kitti_folder(
        self, folder: str | Path, drop_unknown_classes: bool = False, frame_ids: str | Path | None = None
    ) -> None:
        """Add every ``<frame_id>.txt`` of a KITTI prediction folder (label_2 columns and the score).

        Parameters
        ----------
        folder : the prediction folder.
        drop_unknown_classes : a line of a class the metric does not know is refused, or with this left out and
            counted in :attr:`dropped`. Known: a KITTI store's
            :data:`~occdata.eval.kitti_files.KNOWN_CLASSES`; a Waymo store's ``Car`` (Vehicle), ``Pedestrian``,
            ``Cyclist`` (:data:`occdata.classes.WAYMO_CLASS_OF_KITTI_NAME`).
        frame_ids : the ``frame_ids.txt`` of an ``occdata export kitti`` folder
            (:func:`~occdata.eval.kitti_files.read_frame_ids`): a file ``NNNNNN.txt`` is then the store frame the
            mapping gives ``NNNNNN``; files it does not name are counted in :attr:`unmapped`, never scored.
            Without it a file's stem is the store frame id (a KITTI store only: Waymo frame ids name no file).

        A Waymo store's boxes go back as the export defines them: to the sample frame with
        ``kitti_to_boxes(location, dimensions_hwl, rotation_y, cam_to_frame)``, then to the vehicle frame with
        the inverse of ``lidar_to_frame`` (:meth:`add`). Nothing is added unless the mapping and the whole folder
        read."""
        if self._waymo and frame_ids is None:
            raise OccDataError(
                f"{folder}: KITTI-format predictions of a Waymo store need the export's mapping (--frame-ids "
                "OUT/frame_ids.txt): a Waymo frame id names no file"
            )
        mapping = None
        if frame_ids is not None:
            mapping = read_frame_ids(frame_ids, self.store.column("frame_id").astype(str).tolist())
        dropped: Counter = Counter()
        known = WAYMO_CLASS_OF_KITTI_NAME if self._waymo else KNOWN_CLASSES
        read = read_kitti_folder(folder, drop_unknown_classes, dropped, known)
        unmapped, unmatched, frames = [], [], {}
        for stem, p in read.items():
            if mapping is not None and stem not in mapping:
                unmapped.append(stem)
                continue
            frame_id = stem if mapping is None else mapping[stem]
            if frame_id not in self._row_of:
                unmatched.append(frame_id)
                continue
            row = self._row_of[frame_id]
            rect_to_frame = self.store.matrix("cam_to_frame", row) if self._waymo else self._rect_to_frame(row)
            boxes = kitti_to_boxes(p["location"], p["dimensions_hwl"], p["rotation_y"], rect_to_frame)
            frames[frame_id] = {**p, "boxes_3d": check_boxes(boxes)}
        self.dropped.update(dropped)
        self.unmapped.extend(unmapped)
        self.unmatched.extend(unmatched)
        for frame_id, p in frames.items():
            if self._waymo:
                names = np.asarray([WAYMO_CLASS_OF_KITTI_NAME[n] for n in p["names"].tolist()], dtype=str)
                self.add(frame_id, p["boxes_3d"], p["scores"], names)
                continue
            self.predictions[frame_id] = {
                "names": p["names"],
                "scores": p["scores"],
                "boxes_3d": p["boxes_3d"],
                "boxes_2d": p["boxes_2d"],
                "alpha": p["alpha"],
            }

    def write_kitti_folder(self, folder: str | Path, all_frames: bool = True) -> None:
        """Write the predictions as KITTI files (one per frame of the split with ``all_frames``, empty where a
        frame has none: what the KITTI server wants)."""
        self._require("kitti")
        out = {}
        for frame_id in self.frame_ids if all_frames else list(self.predictions):
            p = self.predictions.get(frame_id, _no_predictions())
            location, hwl, ry = boxes_to_kitti(p["boxes_3d"], self._rect_to_frame(self._row_of[frame_id]))
            out[frame_id] = {
                "names": p["names"],
                "boxes_2d": p["boxes_2d"],
                "alpha": p["alpha"],
                "dimensions_hwl": hwl,
                "location": location,
                "rotation_y": ry,
                "scores": p["scores"],
            }
        write_kitti_folder(folder, out)

    # --- several processes ---------------------------------------------------------------------------------

    def merge(self, other: Evaluator) -> Evaluator:
        """Take another evaluator's predictions (same store and split) into this one; returns self."""
        if (other.root, other.split, other.metric) != (self.root, self.split, self.metric):
            raise OccDataError("can only merge evaluators of the same store, split and metric")
        self.predictions.update(other.predictions)
        self.unmatched.extend(other.unmatched)
        self.unmapped.extend(other.unmapped)
        self.other_camera += other.other_camera
        self.dropped.update(other.dropped)
        return self

    def gather(self) -> Evaluator:
        """Under ``torch.distributed``: every rank's predictions merged into this evaluator (a collective:
        call it on every rank). Without an initialised process group, nothing to do."""
        import torch.distributed as dist

        if not (dist.is_available() and dist.is_initialized()):
            return self
        states: list = [None] * dist.get_world_size()
        mine = (self.predictions, self.unmatched, self.unmapped, self.other_camera, self.dropped)
        dist.all_gather_object(states, mine)
        self.predictions, self.unmatched, self.unmapped, self.other_camera, self.dropped = {}, [], [], 0, Counter()
        for predictions, unmatched, unmapped, other_camera, dropped in states:
            self.predictions.update(predictions)
            self.unmatched.extend(unmatched)
            self.unmapped.extend(unmapped)
            self.other_camera += other_camera
            self.dropped.update(dropped)
        return self

    # --- scoring -----------------------------------------------------------------------------------------

    def ground_truth(self) -> list[dict[str, np.ndarray]]:
        """The split's ground truth, one dict a frame in :attr:`frame_ids` order: occdata.eval.kitti's keys, or
        for Waymo ``boxes`` (G, 7) in the vehicle frame, ``types``, ``difficulty`` (1 / 2), ``num_points``."""
        out = []
        for row in self._rows:
            o = self.store.objects_of(int(row))
            boxes = np.asarray(o["box_3d"], dtype=np.float64).reshape(-1, 7)
            if self._waymo:
                out.append(
                    {
                        # the store's boxes are in the sample frame, tilted from the vehicle's by the camera's
                        # roll: back in the vehicle frame their yaw differs by ~1e-4 rad (transform_boxes)
                        "boxes": transform_boxes(boxes, invert(self.store.matrix("lidar_to_frame", int(row)))),
                        "types": _waymo_types(np.asarray(o["class_name"]).astype(str)),
                        "difficulty": np.asarray(o["difficulty"], dtype=np.int64),
                        "num_points": np.asarray(o["num_lidar_points"], dtype=np.int64),
                    }
                )
                continue
            out.append(
                {
                    "names": np.asarray(o["class_name"]).astype(str),
                    "boxes_2d": np.asarray(o["box_2d"], dtype=np.float64).reshape(-1, 4),
                    "truncation": np.asarray(o["truncation"]),
                    "occlusion": np.asarray(o["occlusion"]),
                    "boxes_3d": np.where(np.isfinite(boxes), boxes, 0.0),  # DontCare rows have none
                    "alpha": np.asarray(o["alpha"], dtype=np.float64),
                }
            )
        return out

    def missing(self) -> list[str]:
        """Frames of the split without predictions (scored as frames without detections)."""
        return [f for f in self._row_of if f not in self.predictions]

    def report(self) -> str:
        """One line on what was matched: predictions of unknown frames and frames without predictions."""
        parts = [f"{len(self.predictions)} of {len(self._row_of)} {self.split} frames have predictions"]
        if self.dropped:
            what = "objects of unknown types" if self._waymo else "lines of unknown classes"
            names = ", ".join(f"{name}: {count}" for name, count in sorted(self.dropped.items()))
            parts.append(f"{self.dropped.total()} prediction {what} dropped ({names})")
        if self.other_camera:
            parts.append(f"{self.other_camera} predictions of cameras the store does not hold left out")
        if self.unmapped:
            ex = ", ".join(f"{stem}.txt" for stem in sorted(set(self.unmapped))[:_EXAMPLES])
            parts.append(f"{len(set(self.unmapped))} prediction files are not in frame_ids.txt (e.g. {ex}): not scored")
        if self.unmatched:
            ex = ", ".join(sorted(set(self.unmatched))[:_EXAMPLES])
            parts.append(f"{len(set(self.unmatched))} predicted frame ids are not in the split (e.g. {ex}): not scored")
        missing = self.missing()
        if missing:
            parts.append(f"{len(missing)} frames without predictions (e.g. {', '.join(missing[:_EXAMPLES])})")
        return "; ".join(parts)

    def curves(self) -> KittiCurves:
        """KITTI's precision-recall curves (:func:`occdata.eval.kitti.kitti_pr_curves`)."""
        self._require("kitti")
        gt = self.ground_truth()
        dt = [self.predictions.get(f, _no_predictions()) for f in self._row_of]
        return kitti_pr_curves(gt, dt, self.classes)

    def compute(self, curves: KittiCurves | None = None) -> dict:
        """The metric's result: for "kitti" :func:`occdata.eval.kitti.kitti_evaluate`'s dict, in percent (from
        ``curves`` if given: the ones :meth:`curves` returned); for "waymo"
        :func:`occdata.eval.waymo.evaluate_waymo`'s, in [0, 1]."""
        if self._waymo:
            return self._waymo_result(curves=False)
        return kitti_ap(curves if curves is not None else self.curves())

    def _waymo_result(self, curves: bool) -> dict:
        none = {"boxes": np.zeros((0, 7)), "types": np.zeros(0, np.int64), "scores": np.zeros(0)}
        frames = [
            FrameBoxes(
                frame_id=f,
                gt_boxes=gt["boxes"],
                gt_types=gt["types"],
                gt_difficulty=gt["difficulty"],
                gt_num_points=gt["num_points"],
                pred_boxes=self.predictions.get(f, none)["boxes"],
                pred_types=self.predictions.get(f, none)["types"],
                pred_scores=self.predictions.get(f, none)["scores"],
            )
            for f, gt in zip(self._row_of, self.ground_truth(), strict=True)
        ]
        evaluate = evaluate_let if self.metric == "waymo-let" else evaluate_waymo
        return evaluate(frames, iou_thresholds=self.iou, curves=curves)

    def waymo_curves(self) -> dict:
        """Waymo: the result with its precision-recall curves under ``"pr"``."""
        self._require_waymo()
        return self._waymo_result(curves=True)


_FRONT = 1  # CameraName.FRONT
_CAMERA_OF = {number: name for name, number in CAMERA_NUMBERS.items()}


def _waymo_types(names: np.ndarray) -> np.ndarray:
    unknown = sorted({n for n in names.tolist() if n not in TYPE_OF_CLASS})
    if unknown:
        raise OccDataError(f"not Waymo classes: {unknown}; Waymo's are {', '.join(TYPE_OF_CLASS)}")
    return np.asarray([TYPE_OF_CLASS[n] for n in names.tolist()], dtype=np.int64)


def _no_predictions() -> dict[str, np.ndarray]:
    return {
        "names": np.zeros(0, dtype=str),
        "scores": np.zeros(0),
        "boxes_3d": np.zeros((0, 7)),
        "boxes_2d": np.zeros((0, 4)),
        "alpha": np.zeros(0),
    }


def _numpy(x: Any) -> np.ndarray:
    """An array or tensor (any device) as numpy."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


__all__ = ["METRICS", "Evaluator"]
