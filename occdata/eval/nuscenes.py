"""nuScenes detection metrics (mAP, the five TP errors, NDS) as nuscenes-devkit's ``DetectionEval`` computes them.

The definitions are those of nuscenes-devkit 1.2.0 (``nuscenes/eval/detection/{evaluate,algo,data_classes}.py``,
``nuscenes/eval/common/{loaders,utils}.py``) with its configuration ``detection_cvpr_2019``, written anew on
numpy and numba over arrays:

- Filtering (``filter_eval_boxes``, for ground truth and predictions alike): a box is kept when its centre is
  nearer than its class range to the ego position of the sample's LiDAR key frame, measured in the x-y plane of
  the global frame (``ego_dist``); when it holds LiDAR or radar points (``num_pts != 0``; predictions carry -1,
  unknown, unless their file gives a count); and, for bicycles and motorcycles, when its centre is inside no
  bicycle-rack box of its sample (the devkit's corner-based ``points_in_box``, faces included).
- Matching (``accumulate``), per class and centre-distance threshold (0.5, 1, 2, 4 m): predictions in
  descending score, ties in descending position in the results file (the devkit sorts (score, index) pairs and
  reverses them); each takes the nearest ground truth of its sample and class not yet taken (BEV centre
  distance; the first of equal distances) and is a true positive when that distance is below the threshold.
- The 101-point curves: precision and confidence interpolated at recall 0, 0.01, ..., 1 (``np.interp``,
  0 beyond the highest recall); each TP error's cumulative mean over the matches (NaN-aware, all-NaN -> 1),
  interpolated at the curve's confidences. A class with no ground truth, or no match, gets the devkit's
  ``no_predictions`` curves (precision 0, errors 1).
- AP (``calc_ap``): the mean of ``max(precision - 0.1, 0)`` above recall 0.1, over 0.9. TP errors
  (``calc_tp``) at 2 m: the mean of the error curve from recall 0.11 to the highest recall reached, 1 when that
  is below 0.11. ``trans_err`` the BEV centre distance, ``scale_err`` 1 - the IoU of the sizes aligned,
  ``orient_err`` the smallest yaw difference (period pi for barriers), ``vel_err`` the BEV velocity difference
  (NaN, ignored, where the ground truth's velocity is unknown), ``attr_err`` 1 - attribute accuracy (NaN,
  ignored, where the ground truth has no attribute). Traffic cones have no orientation, velocity or attribute
  error and barriers no velocity or attribute error (NaN).
- mAP the mean over classes of the mean AP over thresholds; each mTP the NaN-mean over classes; NDS
  ``(5 mAP + sum(max(0, 1 - mTP))) / 10``.

The curves and summaries are computed with the devkit's numpy operations in its order, so that they agree with it
to the last bit where the inputs do; the per-pair values (distances, yaw from a quaternion) agree to float64
rounding (``benchmarks/eval_nuscenes_reference.py`` measures both). The results file lives in
:mod:`occdata.eval.nuscenes_files`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numba
import numpy as np

from occdata.classes import NUSCENES_DETECTION_CLASSES
from occdata.errors import OccDataError
from occdata.geometry.fixed_order import matmul

__all__ = [
    "ATTRIBUTE_NAMES",
    "ATTRIBUTE_OF",
    "DETECTION_CVPR_2019",
    "DETECTION_NAMES",
    "LABEL_OF",
    "TP_METRICS",
    "BikeRacks",
    "NuscenesBoxes",
    "NuscenesConfig",
    "calc_ap",
    "calc_tp",
    "evaluate_nuscenes",
    "filter_boxes",
    "format_nuscenes",
    "match_class",
    "metric_data",
    "quaternion_yaw",
]

DETECTION_NAMES: tuple[str, ...] = NUSCENES_DETECTION_CLASSES
"""The ten detection classes in the devkit's order; a box's ``label`` indexes this tuple."""

ATTRIBUTE_NAMES: tuple[str, ...] = (
    "pedestrian.moving", "pedestrian.sitting_lying_down", "pedestrian.standing", "cycle.with_rider",
    "cycle.without_rider", "vehicle.moving", "vehicle.parked", "vehicle.stopped",
)  # fmt: skip
"""The attribute names; a box's ``attribute`` indexes this tuple, -1 for none (the devkit's ``''``)."""

LABEL_OF: dict[str, int] = {name: k for k, name in enumerate(DETECTION_NAMES)}
"""Detection class name -> its index in :data:`DETECTION_NAMES` (a box's ``label``)."""

ATTRIBUTE_OF: dict[str, int] = {"": -1, **{name: k for k, name in enumerate(ATTRIBUTE_NAMES)}}
"""Attribute name ("" for none) -> its index in :data:`ATTRIBUTE_NAMES`, -1 for none (a box's ``attribute``)."""

TP_METRICS: tuple[str, ...] = ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")

_TP_SHORT = {"trans_err": "mATE", "scale_err": "mASE", "orient_err": "mAOE", "vel_err": "mAVE", "attr_err": "mAAE"}
# evaluate.py: the TP errors a class has no definition of (NaN, left out of the class mean)
_UNDEFINED_TP = {"traffic_cone": ("attr_err", "vel_err", "orient_err"), "barrier": ("attr_err", "vel_err")}
_CYCLES = (DETECTION_NAMES.index("bicycle"), DETECTION_NAMES.index("motorcycle"))
_BARRIER = DETECTION_NAMES.index("barrier")
N_POINTS = 101
"""Points of the curves: recall 0, 0.01, ..., 1."""


@dataclass(frozen=True)
class NuscenesConfig:
    """The detection evaluation's settings, as the devkit's ``DetectionConfig`` (``serialize`` gives its dict).

    ``class_range`` in metres by class name (every one of :data:`DETECTION_NAMES`), the centre-distance
    thresholds ``dist_ths`` (m) and the one of the TP errors ``dist_th_tp``, ``min_recall`` and ``min_precision``
    of AP and TP errors, the results file's ``max_boxes_per_sample``, and NDS's ``mean_ap_weight``.
    """

    class_range: Mapping[str, float]
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: int = 5

    def __post_init__(self):
        if set(self.class_range) != set(DETECTION_NAMES):
            raise OccDataError(f"nuScenes config: class_range must name exactly the classes {DETECTION_NAMES}")
        if self.dist_th_tp not in self.dist_ths:
            raise OccDataError(f"nuScenes config: dist_th_tp {self.dist_th_tp} is not one of dist_ths {self.dist_ths}")
        if not (0 <= self.min_precision < 1 and 0 <= self.min_recall <= 1):
            raise OccDataError("nuScenes config: min_precision must be in [0, 1) and min_recall in [0, 1]")

    def serialize(self) -> dict[str, Any]:
        """The devkit's ``DetectionConfig.serialize()`` (the ``cfg`` entry of ``metrics_summary.json``)."""
        return {
            "class_range": {name: self.class_range[name] for name in DETECTION_NAMES},
            "dist_fcn": "center_distance",
            "dist_ths": list(self.dist_ths),
            "dist_th_tp": self.dist_th_tp,
            "min_recall": self.min_recall,
            "min_precision": self.min_precision,
            "max_boxes_per_sample": self.max_boxes_per_sample,
            "mean_ap_weight": self.mean_ap_weight,
        }


DETECTION_CVPR_2019 = NuscenesConfig(
    class_range={
        "car": 50, "truck": 50, "bus": 50, "trailer": 50, "construction_vehicle": 50, "pedestrian": 40,
        "motorcycle": 40, "bicycle": 40, "traffic_cone": 30, "barrier": 30,
    },
)  # fmt: skip
"""The official configuration ``detection_cvpr_2019``."""


@dataclass(frozen=True)
class NuscenesBoxes:
    """Boxes of a split, ground truth or predictions, in the global frame; N boxes.

    Attributes
    ----------
    sample : (N,) int64, the box's sample (index into the split's samples). Predictions stay in their results
        file's order (it breaks ties of score); ground truth in its sample's annotation order.
    translation : (N, 3) float64, the box centre, metres.
    size : (N, 3) float64, width, length, height (nuScenes' ``wlh``), metres.
    yaw : (N,) float64, radians about z (:func:`quaternion_yaw` of the box's rotation).
    velocity : (N, 2) float64, m/s in x-y; NaN where unknown.
    label : (N,) int64, index into :data:`DETECTION_NAMES`.
    attribute : (N,) int64, index into :data:`ATTRIBUTE_NAMES`, -1 for none.
    score : (N,) float64, the detection score (-1 for ground truth, as the devkit).
    num_pts : (N,) int64, LiDAR + radar points inside (-1: unknown; predictions' default).
    """

    sample: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray
    label: np.ndarray
    attribute: np.ndarray
    score: np.ndarray = field(default=None)
    num_pts: np.ndarray = field(default=None)

    def __post_init__(self):
        n = len(self.sample)
        as_type = {"sample": np.int64, "label": np.int64, "attribute": np.int64, "num_pts": np.int64}
        shapes = {"translation": (n, 3), "size": (n, 3), "velocity": (n, 2)}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:  # score -1 and num_pts -1 by default, as the devkit's boxes
                value = np.full(n, -1, dtype=np.int64 if f.name == "num_pts" else np.float64)
            value = np.ascontiguousarray(value, dtype=as_type.get(f.name, np.float64))
            shape = shapes.get(f.name, (n,))
            if value.shape != shape:
                raise OccDataError(f"nuScenes boxes: {f.name} has shape {value.shape}, expected {shape}")
            object.__setattr__(self, f.name, value)

    def __len__(self) -> int:
        return len(self.sample)

    def select(self, keep: np.ndarray) -> NuscenesBoxes:
        """The boxes where ``keep`` ((N,) bool) is true, in their order."""
        return NuscenesBoxes(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})


@dataclass(frozen=True)
class BikeRacks:
    """The bicycle-rack annotations (``static_object.bicycle_rack``) of a split: R boxes, global frame.

    ``sample`` (R,) int64 index into the split's samples, ``translation`` (R, 3) metres, ``size`` (R, 3)
    width, length, height metres, ``rotation`` (R, 4) quaternion (w, x, y, z) as nuScenes stores it.
    """

    sample: np.ndarray
    translation: np.ndarray
    size: np.ndarray
    rotation: np.ndarray

    @classmethod
    def empty(cls) -> BikeRacks:
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))


# --------------------------------------------------------------------------------------------------------------
# Rotation: pyquaternion's normalisation and rotation matrix, the devkit's quaternion_yaw
# --------------------------------------------------------------------------------------------------------------


def _unit_quaternions(q: np.ndarray) -> np.ndarray:
    # (R, 4) float64, each normalised by _unit_quaternion
    q = np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 4))
    out = np.empty_like(q)
    _unit_quaternion_rows(q, out)
    return out


@numba.njit(cache=True)
def _unit_quaternion(w, x, y, z):
    # pyquaternion's _normalise: divided by the norm unless the sum of squares (added left to right, as its
    # np.dot of four numbers) is within 1e-14 of 1, or is 0
    ss = w * w + x * x + y * y + z * z
    n = math.sqrt(ss)
    if abs(1.0 - ss) >= 1e-14 and n > 0:
        return w / n, x / n, y / n, z / n
    return w, x, y, z


@numba.njit(cache=True)
def _unit_quaternion_rows(q, out):
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _unit_quaternion(q[i, 0], q[i, 1], q[i, 2], q[i, 3])


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """(R, 3, 3) float64 rotation matrices of (R, 4) quaternions (w, x, y, z), normalised as pyquaternion does."""
    w, x, y, z = _unit_quaternions(q).T
    return np.stack(
        [
            np.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], axis=-1),
        ],
        axis=1,
    )


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """The devkit's ``quaternion_yaw``: the heading of the box's x axis in the x-y plane.

    Parameters
    ----------
    q : (N, 4) quaternions (w, x, y, z), any norm (normalised as pyquaternion does; a zero one gives yaw 0).

    Returns
    -------
    (N,) float64 radians in [-pi, pi]: ``arctan2`` of the first column of the rotation matrix's x and y rows.
    """
    return _quaternion_yaw(np.ascontiguousarray(np.asarray(q, dtype=np.float64).reshape(-1, 4)))


@numba.njit(cache=True)
def _quaternion_yaw(q):
    # one pass without numpy's temporaries, which were most of a results file's read (benchmarks/README.md); the
    # terms in the order of pyquaternion's product of its 4x4 matrices
    out = np.empty(q.shape[0])
    for i in range(q.shape[0]):
        w, x, y, z = _unit_quaternion(q[i, 0], q[i, 1], q[i, 2], q[i, 3])
        out[i] = math.atan2(y * x + z * w + w * z + x * y, x * x + w * w - z * z - y * y)
    return out


# --------------------------------------------------------------------------------------------------------------
# Filtering (filter_eval_boxes)
# --------------------------------------------------------------------------------------------------------------


def ego_distance(boxes: NuscenesBoxes, ego_translation: np.ndarray) -> np.ndarray:
    """The devkit's ``ego_dist``: (N,) float64 metres from the box centre to its sample's ego position in x-y.

    ``ego_translation`` is (S, 2) or (S, 3): the global position of the ego pose of each sample's LiDAR key
    frame (``LIDAR_TOP``), metres.
    """
    ego = np.ascontiguousarray(np.asarray(ego_translation, dtype=np.float64)[:, :2])
    return _ego_distance(boxes.translation, boxes.sample, ego)


@numba.njit(cache=True)
def _ego_distance(centres, sample, ego):
    # sqrt(dx * dx + dy * dy): the devkit's np.sqrt(np.sum((a - b) ** 2)) of two terms, in one pass
    out = np.empty(centres.shape[0])
    for i in range(centres.shape[0]):
        dx = centres[i, 0] - ego[sample[i], 0]
        dy = centres[i, 1] - ego[sample[i], 1]
        out[i] = math.sqrt(dx * dx + dy * dy)
    return out


@numba.njit(cache=True)
def _in_any_rack(points, point_sample, rack_start, corners):
    # points_in_box: corners[r, 0] the reference, corners[r, 1:4] its edges' ends; 0 <= edge . v <= edge . edge
    out = np.zeros(points.shape[0], dtype=np.bool_)
    for n in range(points.shape[0]):
        s = point_sample[n]
        for r in range(rack_start[s], rack_start[s + 1]):
            inside = True
            for a in (1, 2, 3):
                av = 0.0
                aa = 0.0
                for c in range(3):
                    axis = corners[r, a, c] - corners[r, 0, c]
                    av += axis * (points[n, c] - corners[r, 0, c])
                    aa += axis * axis
                if not (0.0 <= av <= aa):
                    inside = False
                    break
            if inside:
                out[n] = True
                break
    return out


def in_bike_rack(centres: np.ndarray, sample: np.ndarray, racks: BikeRacks, n_samples: int) -> np.ndarray:
    """(N,) bool: the centre ((N, 3) float64, global, metres) is inside a bicycle-rack box of its sample
    ((N,) int64; faces included)."""
    if len(racks.sample) == 0 or len(sample) == 0:
        return np.zeros(len(sample), dtype=bool)
    order = np.argsort(racks.sample, kind="stable")
    rack_start = np.searchsorted(racks.sample[order], np.arange(n_samples + 1)).astype(np.int64)
    w, length, h = (np.asarray(racks.size, np.float64)[order] / 2).T
    # Box.corners 0 (+l, +w, +h), then the ends of its three edges: 4 (-l, +w, +h), 1 (+l, -w, +h), 3 (+l, +w, -h)
    local = np.stack(
        [np.stack(c, axis=-1) for c in ((length, w, h), (-length, w, h), (length, -w, h), (length, w, -h))], axis=1
    )
    rot = rotation_matrices(np.asarray(racks.rotation)[order])
    # R @ corner for each rack in a fixed order (numpy's einsum may contract with fused multiply-adds on some
    # processors, and a centre on a face would then fall either side of it)
    corners = matmul(local, np.swapaxes(rot, 1, 2)) + np.asarray(racks.translation, np.float64)[order][:, None, :]
    return _in_any_rack(centres, sample, rack_start, np.ascontiguousarray(corners))


def filter_boxes(
    boxes: NuscenesBoxes,
    ego_translation: np.ndarray,
    racks: BikeRacks | None = None,
    config: NuscenesConfig = DETECTION_CVPR_2019,
) -> np.ndarray:
    """The devkit's ``filter_eval_boxes`` as a mask: (N,) bool, the boxes the evaluation keeps.

    A box is kept when its :func:`ego_distance` is below its class range, its ``num_pts`` is not 0, and, for a
    bicycle or motorcycle, its centre is in no bicycle rack of its sample (``racks``; none when None).
    ``ego_translation`` is (S, 2) or (S, 3), one row per sample of the split.
    """
    limit = np.array([config.class_range[name] for name in DETECTION_NAMES], dtype=np.float64)
    keep = (ego_distance(boxes, ego_translation) < limit[boxes.label]) & (boxes.num_pts != 0)
    if racks is not None:
        cycle = np.isin(boxes.label, _CYCLES)
        idx = np.flatnonzero(cycle & keep)
        keep[idx] = ~in_bike_rack(boxes.translation[idx], boxes.sample[idx], racks, len(ego_translation))
    return keep


# --------------------------------------------------------------------------------------------------------------
# Matching (accumulate) and the per-match errors
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _greedy_match(pd_xy, pd_sample, gt_xy, gt_start, thresholds):
    # accumulate's loop at each threshold: per prediction (rows in matching order), the nearest ground truth of
    # its sample not yet taken; ground truth grouped by sample (sample s: rows gt_start[s]:gt_start[s + 1])
    matched = np.full((thresholds.size, pd_xy.shape[0]), -1, dtype=np.int64)
    for t in range(thresholds.size):
        taken = np.zeros(gt_xy.shape[0], dtype=np.bool_)
        for k in range(pd_xy.shape[0]):
            s = pd_sample[k]
            best = np.inf
            best_g = -1
            for g in range(gt_start[s], gt_start[s + 1]):
                if taken[g]:
                    continue
                dx = pd_xy[k, 0] - gt_xy[g, 0]
                dy = pd_xy[k, 1] - gt_xy[g, 1]
                d = math.sqrt(dx * dx + dy * dy)
                if d < best:
                    best = d
                    best_g = g
            if best < thresholds[t]:
                taken[best_g] = True
                matched[t, k] = best_g
    return matched


def score_order(score: np.ndarray) -> np.ndarray:
    """Indices in the devkit's order: descending score, equal scores in descending index."""
    # the devkit sorts (score, index) pairs ascending and reverses: a stable ascending sort, reversed
    return np.argsort(score, kind="stable")[::-1]


def match_class(
    gt: NuscenesBoxes,
    pred: NuscenesBoxes,
    label: int,
    thresholds: Sequence[float],
    n_samples: int,
    pred_kept: np.ndarray | None = None,
):
    """``accumulate``'s matching of one class at each centre-distance threshold.

    ``pred_kept`` ((N,) bool, None: all) marks the predictions that take part (the filter's mask): the others
    are left out as if removed, without a copy of the rest.

    Returns
    -------
    order : (P,) int64, the class's predictions (indices into ``pred``) in matching order.
    matched : (T, P) int64, at each of the T thresholds the ground truth (index into ``gt``) each prediction
        took, -1 for a false positive.
    """
    of_class = pred.label == label
    pd_idx = np.flatnonzero(of_class if pred_kept is None else of_class & pred_kept)
    order = pd_idx[score_order(pred.score[pd_idx])]
    gt_idx = np.flatnonzero(gt.label == label)
    gt_idx = gt_idx[np.argsort(gt.sample[gt_idx], kind="stable")]
    gt_start = np.searchsorted(gt.sample[gt_idx], np.arange(n_samples + 1)).astype(np.int64)
    # the class's rows gathered once, in the loop's order: the loop reads memory in sequence
    matched = _greedy_match(
        np.ascontiguousarray(pred.translation[order, :2]),
        pred.sample[order],
        np.ascontiguousarray(gt.translation[gt_idx, :2]),
        gt_start,
        np.asarray(thresholds, dtype=np.float64),
    )
    took = matched >= 0
    matched[took] = gt_idx[matched[took]]  # class rows -> indices into gt
    return order, matched


def _angle_diff(x: np.ndarray, y: np.ndarray, period: np.ndarray) -> np.ndarray:
    # common/utils.py angle_diff with numpy's (Python-signed) remainder
    diff = np.remainder(x - y + period / 2, period) - period / 2
    return np.where(diff > np.pi, diff - 2 * np.pi, diff)


def match_errors(gt: NuscenesBoxes, pred: NuscenesBoxes, gt_i: np.ndarray, pd_i: np.ndarray) -> dict[str, np.ndarray]:
    """The five TP errors of matched pairs (ground truth ``gt_i``, prediction ``pd_i``): (M,) float64 each."""
    d = pred.translation[pd_i, :2] - gt.translation[gt_i, :2]
    dv = pred.velocity[pd_i] - gt.velocity[gt_i]
    sa, sr = gt.size[gt_i], pred.size[pd_i]
    inter = np.prod(np.minimum(sa, sr), axis=1)
    iou = inter / (np.prod(sa, axis=1) + np.prod(sr, axis=1) - inter)
    period = np.where(gt.label[gt_i] == _BARRIER, np.pi, 2 * np.pi)
    ga, pa = gt.attribute[gt_i], pred.attribute[pd_i]
    return {
        "trans_err": np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]),
        "vel_err": np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]),
        "scale_err": 1 - iou,
        "orient_err": np.abs(_angle_diff(gt.yaw[gt_i], pred.yaw[pd_i], period)),
        "attr_err": np.where(ga < 0, np.nan, 1 - (ga == pa).astype(np.float64)),
    }


# --------------------------------------------------------------------------------------------------------------
# Curves, AP, TP errors
# --------------------------------------------------------------------------------------------------------------


def no_predictions() -> dict[str, np.ndarray]:
    """The devkit's ``DetectionMetricData.no_predictions()``: precision and confidence 0, every error 1."""
    md = {"recall": np.linspace(0, 1, N_POINTS), "precision": np.zeros(N_POINTS), "confidence": np.zeros(N_POINTS)}
    md.update({name: np.ones(N_POINTS) for name in TP_METRICS})
    return md


def _cummean(x: np.ndarray) -> np.ndarray:
    # common/utils.py cummean: NaN-aware running mean, all-NaN -> ones
    nan = np.isnan(x)
    if nan.all():
        return np.ones(len(x))
    sums = np.nancumsum(x.astype(float))
    counts = np.cumsum(~nan)
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def metric_data(scores: np.ndarray, is_tp: np.ndarray, n_gt: int, errors: Mapping[str, np.ndarray]) -> dict:
    """``accumulate``'s 101-point curves of one class and threshold.

    Parameters
    ----------
    scores : (P,) float64, the predictions' scores in matching order. is_tp : (P,) bool, matched or not.
    n_gt : the class's ground-truth boxes. errors : each of :data:`TP_METRICS` -> (M,) the matches' errors in
        matching order (M = is_tp.sum()).

    Returns
    -------
    dict of (101,) float64: ``recall``, ``precision``, ``confidence`` and the five error curves (the devkit's
    ``DetectionMetricData`` fields).
    """
    if n_gt == 0 or not is_tp.any():
        return no_predictions()
    tp = np.cumsum(is_tp.astype(np.int64)).astype(float)
    fp = np.cumsum((~is_tp).astype(np.int64)).astype(float)
    rec = tp / float(n_gt)
    rec_interp = np.linspace(0, 1, N_POINTS)
    md = {
        "recall": rec_interp,
        "precision": np.interp(rec_interp, rec, tp / (fp + tp), right=0),
        "confidence": np.interp(rec_interp, rec, scores, right=0),
    }
    match_conf = scores[is_tp][::-1]
    for name in TP_METRICS:
        md[name] = np.interp(md["confidence"][::-1], match_conf, _cummean(errors[name])[::-1])[::-1]
    return md


def calc_ap(md: Mapping[str, np.ndarray], min_recall: float, min_precision: float) -> float:
    """The devkit's ``calc_ap``: mean precision above ``min_recall`` less ``min_precision``, clipped, rescaled."""
    prec = np.copy(md["precision"])[round(100 * min_recall) + 1 :]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(md: Mapping[str, np.ndarray], min_recall: float, metric_name: str) -> float:
    """The devkit's ``calc_tp``: the error curve's mean from just above ``min_recall`` to the highest recall."""
    first = round(100 * min_recall) + 1
    nonzero = np.nonzero(md["confidence"])[0]
    last = nonzero[-1] if len(nonzero) else 0
    if last < first:
        return 1.0
    return float(np.mean(md[metric_name][first : last + 1]))


# --------------------------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------------------------


def check_boxes_per_sample(pred: NuscenesBoxes, n_samples: int, config: NuscenesConfig = DETECTION_CVPR_2019):
    """Refuse (OccDataError) more than ``config.max_boxes_per_sample`` predictions in a sample."""
    counts = np.bincount(pred.sample, minlength=n_samples)
    if len(counts) and counts.max() > config.max_boxes_per_sample:
        s = int(np.argmax(counts))
        raise OccDataError(
            f"nuScenes predictions: sample {s} has {counts[s]} boxes, at most {config.max_boxes_per_sample} are allowed"
        )


def summarize(label_aps: Mapping, label_tp_errors: Mapping, config: NuscenesConfig, eval_time: float | None):
    """The devkit's ``DetectionMetrics.serialize()`` from the per-class APs and TP errors (same keys, order)."""
    mean_dist_aps = {name: np.mean(list(d.values())) for name, d in label_aps.items()}
    mean_ap = float(np.mean(list(mean_dist_aps.values())))
    tp_errors = {m: float(np.nanmean([label_tp_errors[c][m] for c in DETECTION_NAMES])) for m in TP_METRICS}
    tp_scores = {m: max(0.0, 1.0 - tp_errors[m]) for m in TP_METRICS}
    nd_score = float(config.mean_ap_weight * mean_ap + np.sum(list(tp_scores.values())))
    nd_score = nd_score / float(config.mean_ap_weight + len(tp_scores))
    return {
        "label_aps": {c: dict(d) for c, d in label_aps.items()},
        "mean_dist_aps": mean_dist_aps,
        "mean_ap": mean_ap,
        "label_tp_errors": {c: dict(d) for c, d in label_tp_errors.items()},
        "tp_errors": tp_errors,
        "tp_scores": tp_scores,
        "nd_score": nd_score,
        "eval_time": eval_time,
        "cfg": config.serialize(),
    }


def evaluate_nuscenes(
    gt: NuscenesBoxes,
    pred: NuscenesBoxes,
    ego_translation: np.ndarray,
    racks: BikeRacks | None = None,
    config: NuscenesConfig = DETECTION_CVPR_2019,
    meta: Mapping[str, Any] | None = None,
    timings: dict[str, float] | None = None,
) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """nuScenes detection metrics of ``pred`` against ``gt``, as ``DetectionEval.evaluate`` on the same boxes.

    Parameters
    ----------
    gt, pred : the split's boxes (global frame; see :class:`NuscenesBoxes`), before filtering.
    ego_translation : (S, 2) or (S, 3) float64, metres: the ego position of each sample's LiDAR key frame.
    racks : the split's bicycle racks (None: none).
    config : the settings (default ``detection_cvpr_2019``).
    meta : the results file's ``meta``, copied into the summary as the devkit does.
    timings : if given, filled with the seconds of each stage (``filter``, ``match``, ``curves``).

    Returns
    -------
    summary : the devkit's ``metrics_summary.json`` content: ``label_aps`` {class: {threshold: AP}},
        ``mean_dist_aps``, ``mean_ap``, ``label_tp_errors`` {class: {metric: error}}, ``tp_errors``, ``tp_scores``,
        ``nd_score``, ``eval_time`` (s), ``cfg``, ``meta``.
    details : ``"class:threshold"`` -> the 101-point curves (``metrics_details.json``'s content, as arrays).

    Raises
    ------
    OccDataError
        a sample with more than ``config.max_boxes_per_sample`` predictions.
    """
    start = time.perf_counter()
    n_samples = len(ego_translation)
    check_boxes_per_sample(pred, n_samples, config)
    gt = gt.select(filter_boxes(gt, ego_translation, racks, config))
    pred_kept = filter_boxes(pred, ego_translation, racks, config)  # a mask: the predictions are not copied
    t_filter = time.perf_counter()
    t_curves = 0.0
    details: dict[str, dict[str, np.ndarray]] = {}
    label_aps: dict[str, dict[float, float]] = {}
    label_tp: dict[str, dict[str, float]] = {}
    for label, name in enumerate(DETECTION_NAMES):
        n_gt = int(np.count_nonzero(gt.label == label))
        label_aps[name] = {}
        order, matched_at = match_class(gt, pred, label, config.dist_ths, n_samples, pred_kept)
        scores = pred.score[order]
        for th, matched in zip(config.dist_ths, matched_at, strict=True):
            t0 = time.perf_counter()
            is_tp = matched >= 0
            errors = match_errors(gt, pred, matched[is_tp], order[is_tp])
            md = metric_data(scores, is_tp, n_gt, errors)
            details[f"{name}:{th}"] = md
            label_aps[name][th] = calc_ap(md, config.min_recall, config.min_precision)
            t_curves += time.perf_counter() - t0
        md = details[f"{name}:{config.dist_th_tp}"]
        undefined = _UNDEFINED_TP.get(name, ())
        label_tp[name] = {m: np.nan if m in undefined else calc_tp(md, config.min_recall, m) for m in TP_METRICS}
    end = time.perf_counter()
    if timings is not None:
        timings.update(filter=t_filter - start, match=end - t_filter - t_curves, curves=t_curves)
    summary = summarize(label_aps, label_tp, config, end - start)
    summary["meta"] = dict(meta) if meta is not None else {}
    return summary, details


def format_nuscenes(summary: Mapping[str, Any]) -> str:
    """The devkit's printout of a summary: mAP, the five mTP errors, NDS, the eval time, the per-class table."""
    lines = [f"mAP: {summary['mean_ap']:.4f}"]
    lines += [f"{_TP_SHORT[name]}: {value:.4f}" for name, value in summary["tp_errors"].items()]
    lines.append(f"NDS: {summary['nd_score']:.4f}")
    if summary.get("eval_time") is not None:
        lines.append(f"Eval time: {summary['eval_time']:.1f}s")
    lines += ["", "Per-class results:"]
    head = ("Object Class", "AP", "ATE", "ASE", "AOE", "AVE", "AAE")
    lines.append(f"{head[0]:<20s}\t" + "\t".join(f"{h:<6s}" for h in head[1:]))
    for name, ap in summary["mean_dist_aps"].items():
        tp = summary["label_tp_errors"][name]
        values = (ap, tp["trans_err"], tp["scale_err"], tp["orient_err"], tp["vel_err"], tp["attr_err"])
        lines.append(f"{name:<20s}\t" + "\t".join(f"{v:<6.3f}" for v in values))
    return "\n".join(lines) + "\n"


def details_json(details: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    """``metrics_details.json``'s content: every curve as a list, the devkit's field order."""
    keys = ("recall", "precision", "confidence", "trans_err", "vel_err", "scale_err", "orient_err", "attr_err")
    return {k: {f: md[f].tolist() for f in keys} for k, md in details.items()}
