"""Waymo Open Dataset 3D detection metrics (AP, APH at LEVEL_1 / LEVEL_2, by type and by range), on the CPU.

The definitions are those of waymo-open-dataset's ``metrics/`` (``detection_metrics.cc``, ``metrics_utils.cc``,
``matcher.cc``, ``iou.cc``, ``breakdown_generator.cc`` and the default configuration of
``compute_detection_metrics_main.cc`` / ``wod_detection_evaluator.py``), written anew on numpy and numba:

- 7-DoF IoU: the exact area of the rotated-rectangle (bird's-eye view) intersection times the overlap along z,
  over the union volume; boxes with a side <= 1 cm or >= 1e6 m have IoU 0; inputs are rounded to float32 as
  the official op reads them, and the IoU is kept as a float32 as its matcher caches it.
- Matching per frame and breakdown shard and score cutoff: Hungarian, maximising the sum of the IoUs quantized
  to integers (``round(iou * 1e6)``), over the pairs of one type whose IoU reaches that type's threshold
  (Vehicle 0.7, Pedestrian 0.5, Cyclist 0.5, Sign 0.5 by default).
- A matched prediction is a true positive (whatever the difficulty of its ground truth), weighted for APH by its
  heading accuracy ``1 - min(|dh|, 2 pi - |dh|) / pi``; an unmatched prediction is a false positive unless it
  overlaps a no-label zone; an unmatched ground truth is a false negative at level L when its level is <= L,
  so that LEVEL_2 counts the ground truth of both levels.
- Score cutoffs 0, 0.01, ..., 0.99, 1.0 (a prediction takes part at cutoff s when its score >= s); precision
  and recall per cutoff, then the official integration: precision made monotone from the right, the curve
  filled so that no recall step exceeds ``desired_recall_delta`` (0.05), the trapezoidal area.
- Breakdowns: OBJECT_TYPE, and RANGE by the distance of the box centre from the vehicle-frame origin,
  ``sqrt(x^2 + y^2 + z^2)`` (``breakdown_generator.cc``: 3D, not in the x-y plane), in [0, 30), [30, 50),
  [50, inf) m. The range breakdown splits predictions and ground truth alike, each by its own centre, and
  matches inside each range bin (a prediction at 29 m never matches a ground truth at 31 m in that breakdown).
- Ground truth difficulty: boxes with no LiDAR point are dropped; a box without a labelled level (0) is
  LEVEL_2 when it holds <= 5 points, LEVEL_1 otherwise; a labelled level is kept
  (``compute_detection_metrics_main.cc``).

The arithmetic follows the official op's float32 steps (IoU, quantization, heading accuracy, the sums of
heading accuracy accumulated per frame and then over frames in ascending frame id, precision, recall and the
integration), so that the results agree with the op to float32 rounding. Where two matchings have the same total
quantized IoU (two predictions at exactly the same quantized IoU of one ground truth: a few in a Waymo-sized
set), the prediction earlier in its frame is matched, then the earlier ground truth, which is how the op's
Kuhn-Munkres resolves such a pair. Ties of other shapes (different pairs whose quantized IoUs sum alike) may be
resolved otherwise; a different choice keeps the number of true positives, and changes APH (by the headings)
and AP (only when one of the two predictions overlaps a no-label zone).

This module holds the 3D metric's definitions: its IoU thresholds and the 7-DoF IoU, its pair function. The
inputs live in :mod:`occdata.eval.waymo_inputs` and the matching and integration in
:mod:`occdata.eval.waymo_matching`, both shared with the LET metrics (:mod:`occdata.eval.let`); the rotated-box
intersection lives in :mod:`occdata.eval.rotated_iou`, shared with the KITTI metric.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numba
import numpy as np

from occdata.eval.rotated_iou import box3d_intersection
from occdata.eval.waymo_inputs import (
    RANGE_NAMES,
    REPORTED_TYPES,
    TYPE_IDS,
    TYPE_NAMES,
    FrameBoxes,
    PreparedInputs,
    detection_levels,
    frame_arrays,
    prepare_inputs,
    score_cutoffs,
)
from occdata.eval.waymo_matching import (
    heading_accuracy,
    match_hungarian,
    mean_average_precision,
    measure_frames,
    measure_timed,
    measurement_args,
    pr_curves,
    range_shard,
)

__all__ = [
    "TYPE_IDS",
    "TYPE_NAMES",
    "RANGE_NAMES",
    "REPORTED_TYPES",
    "WAYMO_IOU",
    "WAYMO_IOU_05",
    "FrameBoxes",
    "box3d_iou",
    "detection_levels",
    "evaluate_waymo",
    "evaluate_waymo_arrays",
    "format_waymo",
    "heading_accuracy",
    "iou3d",
    "match_hungarian",
    "mean_average_precision",
    "score_cutoffs",
]

#: The official IoU thresholds by type, and the uniform 0.5 of the papers' second column.
WAYMO_IOU: dict[str, float] = {"VEHICLE": 0.7, "PEDESTRIAN": 0.5, "CYCLIST": 0.5, "SIGN": 0.5}
WAYMO_IOU_05: dict[str, float] = {"VEHICLE": 0.5, "PEDESTRIAN": 0.5, "CYCLIST": 0.5, "SIGN": 0.5}

_MIN_BOX_DIM = 1e-2
_MAX_BOX_DIM = 1e6
_MIN_UNION = 1e-6  # iou.cc: a smaller union volume gives IoU 0


# --------------------------------------------------------------------------------------------------------------
# The pair function: Waymo's 7-DoF IoU (numba)
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def iou3d(b1, b2, scratch):
    """iou.cc ComputeIoU(TYPE_3D) of two (7,) boxes, in double; ``scratch`` a (6, 64) float64 array or larger.

    The intersection is :func:`occdata.eval.rotated_iou.box3d_intersection` in the boxes' own coordinates;
    boxes with a side <= 1 cm or >= 1e6 m have IoU 0, and so has a union below 1e-6 m^3.
    """
    for k in (3, 4, 5):
        if b1[k] >= _MAX_BOX_DIM or b2[k] >= _MAX_BOX_DIM:
            return 0.0
        if b1[k] <= _MIN_BOX_DIM or b2[k] <= _MIN_BOX_DIM:
            return 0.0
    inter = box3d_intersection(b1, b2, 0.0, 0.0, scratch)
    union = b1[3] * b1[4] * b1[5] + b2[3] * b2[4] * b2[5] - inter
    if union <= _MIN_UNION:
        return 0.0
    return max(min(inter / union, 1.0), 0.0)


@numba.njit(cache=True)
def _iou_pair(pd, gt, cfg, scratch):
    # The 3D metric's pair: (IoU as the op's matcher caches it, float32; weight 1).
    return np.float32(iou3d(pd, gt, scratch)), np.float32(1.0)


@numba.njit(cache=True)
def _iou_matrix(a, b):
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
    scratch = np.empty((6, 64))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i, j] = iou3d(a[i], b[j], scratch)
    return out


def box3d_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Waymo's 7-DoF IoU of every pair of boxes.

    Parameters
    ----------
    a, b : np.ndarray
        (N, 7) and (M, 7) boxes (x, y, z, l, w, h, heading): centre in metres, sizes in metres (l along the
        heading), heading in radians about z. Any frame, the same for both.

    Returns
    -------
    np.ndarray
        (N, M) float64 IoU in [0, 1], computed in double on the boxes as given (the evaluator rounds boxes to
        float32 first, as the official op does).
    """
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 7)
    return _iou_matrix(a, b)


@numba.njit(cache=True)
def _measure_3d(gt_off, gt_box, gt_type, gt_lvl, gt_rng, pd_off, pd_box, pd_type, pd_k, pd_nlz, pd_rng, thr32, n_cut,
                t_pairs, pairs_only):  # fmt: skip
    # measure_frames with the 3D IoU as the pair (it has no parameters), every breakdown.
    return measure_frames(
        gt_off, gt_box, gt_type, gt_lvl, gt_rng, pd_off, pd_box, pd_type, pd_k, pd_nlz, pd_rng, thr32, n_cut,
        _iou_pair, np.zeros(0), True, t_pairs, pairs_only,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------------------------


def _type_result(counts: tuple[np.ndarray, ...], fn: np.ndarray, t: int, cut: np.ndarray, recall_delta: float):
    # One level's AP / APH of type id t, overall and by range, and its curves.
    tp, fp, _, _, sha, _ = counts
    cur = pr_curves(tp[t - 1], fp[t - 1], fn[t - 1], sha[t - 1])
    entry: dict[str, Any] = {
        "AP": mean_average_precision(cur["precision"], cur["recall"], recall_delta),
        "APH": mean_average_precision(cur["precision_ha"], cur["recall"], recall_delta),
        "range": {},
    }
    pr_entry = {"score_cutoffs": cut.tolist(), **{k: v.tolist() for k, v in cur.items()}, "range": {}}
    for rb, rname in enumerate(RANGE_NAMES):
        s = range_shard(t, rb)
        rc = pr_curves(tp[s], fp[s], fn[s], sha[s])
        entry["range"][rname] = {
            "AP": mean_average_precision(rc["precision"], rc["recall"], recall_delta),
            "APH": mean_average_precision(rc["precision_ha"], rc["recall"], recall_delta),
        }
        pr_entry["range"][rname] = {k: v.tolist() for k, v in rc.items()}
    return entry, pr_entry


def _result(
    counts: tuple[np.ndarray, ...], d: PreparedInputs, types: Sequence[str], recall_delta: float, curves: bool
) -> dict[str, Any]:
    # The result dict of evaluate_waymo_arrays from the measurement.
    result: dict[str, Any] = {}
    pr: dict[str, Any] = {}
    for level, fn in (("LEVEL_1", counts[2]), ("LEVEL_2", counts[3])):
        result[level] = {}
        pr[level] = {}
        for name in types:
            entry, pr_entry = _type_result(counts, fn, TYPE_IDS[str(name).upper()], d.cutoffs, recall_delta)
            result[level][name] = entry
            pr[level][name] = pr_entry
    result["iou"] = {name: d.chosen[str(name).upper()] for name in types}
    if curves:
        result["pr"] = pr
    return result


def evaluate_waymo_arrays(
    gt_frame: np.ndarray,
    gt_boxes: np.ndarray,
    gt_types: Any,
    gt_difficulty: np.ndarray,
    pred_frame: np.ndarray,
    pred_boxes: np.ndarray,
    pred_types: Any,
    pred_scores: np.ndarray,
    *,
    gt_num_points: np.ndarray | None = None,
    pred_overlap_nlz: np.ndarray | None = None,
    iou_thresholds: Mapping[str, float] | None = None,
    cutoffs: np.ndarray | None = None,
    recall_delta: float = 0.05,
    types: Sequence[str] = REPORTED_TYPES,
    curves: bool = False,
    timings: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Waymo 3D detection AP / APH of predictions against ground truth given as flat arrays (like the op).

    Parameters
    ----------
    gt_frame : np.ndarray
        (G,) frame key of each ground truth box: integers or strings; frames are taken in ascending key order.
    gt_boxes : np.ndarray
        (G, 7) (x, y, z, l, w, h, heading) in the vehicle frame of that frame: centre and sizes in metres,
        heading in radians about z from +x toward +y. The range breakdown measures from this frame's origin.
    gt_types : array-like
        (G,) Waymo type ids (1 VEHICLE, 2 PEDESTRIAN, 3 SIGN, 4 CYCLIST; 0 unknown, never scored) or names.
    gt_difficulty : np.ndarray
        (G,) labelled detection difficulty, 1 / 2 (0: none; see :func:`detection_levels`).
    pred_frame, pred_boxes, pred_types : as for ground truth, (P,) / (P, 7) / (P,).
    pred_scores : np.ndarray
        (P,) confidence in [0, 1].
    gt_num_points : np.ndarray, optional
        (G,) LiDAR points in each box: boxes with none are dropped, unlabelled ones with <= 5 are LEVEL_2.
    pred_overlap_nlz : np.ndarray, optional
        (P,) bool: the prediction overlaps a no-label zone (never a false positive).
    iou_thresholds : mapping, optional
        Type name -> IoU threshold, over the defaults of :data:`WAYMO_IOU` (:data:`WAYMO_IOU_05`: all 0.5).
    cutoffs : np.ndarray, optional
        Ascending score cutoffs; the default is :func:`score_cutoffs` (0 to 1 by 0.01).
    recall_delta : float
        ``desired_recall_delta`` of the integration.
    types : sequence of str
        The types reported (default VEHICLE, PEDESTRIAN, CYCLIST; "SIGN" may be added).
    curves : bool
        Also return the precision-recall curves under the key ``"pr"``.
    timings : dict, optional
        If given, receives seconds spent in "prepare" (checks, sorting by frame), "iou" (the IoUs of every
        same-frame pair, timed in an extra pass that stops there), "match" (Hungarian matching at every cutoff
        and counting: the full pass less "iou") and "curves" (precision, recall, integration), and the number
        of same-frame box pairs ("pairs").

    Returns
    -------
    dict
        ``{"LEVEL_1": {"VEHICLE": {"AP": a, "APH": b, "range": {"0-30": {"AP", "APH"}, "30-50": ..., "50+":
        ...}}, ...}, "LEVEL_2": {...}, "iou": {"VEHICLE": 0.7, ...}}``, values in [0, 1]; with ``curves`` also
        ``"pr": {"LEVEL_1": {"VEHICLE": {"score_cutoffs", "precision", "precision_ha", "recall", "tp", "fp",
        "fn", "range": {...}}}}`` as lists.
    """
    t0 = time.perf_counter()
    d = prepare_inputs(
        gt_frame,
        gt_boxes,
        gt_types,
        gt_difficulty,
        pred_frame,
        pred_boxes,
        pred_types,
        pred_scores,
        gt_num_points,
        pred_overlap_nlz,
        iou_thresholds,
        cutoffs,
        WAYMO_IOU,
    )
    t1 = time.perf_counter()
    counts, t_iou, t_full, n_pairs = measure_timed(_measure_3d, measurement_args(d), timings is not None)
    t2 = time.perf_counter()
    result = _result(counts, d, types, recall_delta, curves)
    if timings is not None:
        timings["prepare"] = t1 - t0
        timings["iou"] = t_iou
        timings["match"] = t_full - t_iou
        timings["curves"] = time.perf_counter() - t2
        timings["pairs"] = float(n_pairs)
    return result


def evaluate_waymo(frames: Iterable[FrameBoxes], **kwargs: Any) -> dict[str, Any]:
    """Waymo 3D detection AP / APH over frames (see :func:`evaluate_waymo_arrays` for options and output).

    Parameters
    ----------
    frames : iterable of FrameBoxes
        Each frame once; frame ids must be distinct and mutually comparable (all ints or all strings). The
        result does not depend on the order of the frames.
    **kwargs
        ``iou_thresholds``, ``cutoffs``, ``recall_delta``, ``types``, ``curves``, ``timings``.
    """
    args, extra = frame_arrays(frames)
    return evaluate_waymo_arrays(*args, **extra, **kwargs)


def format_waymo(result: Mapping[str, Any]) -> str:
    """A table of a :func:`evaluate_waymo` result: one row per level and type, AP / APH overall and by range.

    Parameters
    ----------
    result : mapping
        The dict returned by :func:`evaluate_waymo` or :func:`evaluate_waymo_arrays`.

    Returns
    -------
    str
        Lines of text, values in percent with two decimals, IoU thresholds in the header.
    """
    iou = result.get("iou", {})
    head = ["level", "type", "IoU", "AP", "APH"]
    for r in RANGE_NAMES:
        head += [f"AP {r}", f"APH {r}"]
    rows = [head]
    for level in ("LEVEL_1", "LEVEL_2"):
        for name, m in result.get(level, {}).items():
            row = [level, name, f"{iou.get(name, float('nan')):.2f}", f"{100 * m['AP']:.2f}", f"{100 * m['APH']:.2f}"]
            for r in RANGE_NAMES:
                rm = m["range"][r]
                row += [f"{100 * rm['AP']:.2f}", f"{100 * rm['APH']:.2f}"]
            rows.append(row)
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = ["Waymo 3D detection (%)"]
    for k, row in enumerate(rows):
        lines.append(
            "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        )
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
