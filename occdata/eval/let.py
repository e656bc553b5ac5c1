"""Waymo's camera-only 3D detection metrics: LET-3D-AP, LET-3D-APL and LET-3D-APH, on the CPU.

Longitudinal Error Tolerant (LET) metrics, as waymo-open-dataset's op computes them when its config holds
``let_metric_config { enabled: true, sensor_location {x: 1.43 y: 0 z: 2.18}, longitudinal_tolerance_percentage:
0.1, min_longitudinal_tolerance_meter: 0.5, align_type: TYPE_RANGE_ALIGNED }`` (the configuration of
``compute_detection_let_metrics_main.cc``, the 3D Camera-Only Detection Challenge), written anew on numpy and
numba on the engine of the 3D metrics, :mod:`occdata.eval.waymo_matching` (its Hungarian matcher, score cutoffs
and integration, given the LET pair function below), with the inputs of :mod:`occdata.eval.waymo_inputs` (its
difficulty rules) and the 7-DoF IoU of :mod:`occdata.eval.waymo`. A camera estimates depth worst, so an error
along the line of sight is forgiven up to a tolerance:

- Both boxes are moved into the sensor's frame (the vehicle frame translated by ``-sensor_location``, the mean
  location of the cameras). The tolerance of a ground truth at range ``r`` (its centre's distance from the
  sensor) is ``max(0.1 r, 0.5 m)``, held in float32 as the op does.
- Longitudinal affinity of a pair: ``1 - min(|e| / tolerance, 1)`` with ``e = |P| cos(theta) - |G|`` the
  longitudinal error (``P``, ``G`` the centres from the sensor, ``theta`` the angle between them, ``cos`` clamped
  to [0, 1]); 1 for a perfect range, 0 at or beyond the tolerance.
- LET-IoU (``TYPE_RANGE_ALIGNED``): the prediction's centre is moved along its line of sight to the point closest
  to the ground truth centre, ``P' = (P . G) / |P|^2 P``, before Waymo's 7-DoF IoU (size and heading unchanged).
- A pair may match when its LET-IoU reaches the type's threshold (Vehicle 0.5, Pedestrian 0.3, Cyclist 0.3,
  Sign 0.3) and its affinity is above 0 (so within the tolerance). The Hungarian matcher maximises the sum of
  ``round(LET-IoU x affinity x 1e6)`` (float32 product): between a well-placed and a better-overlapping but
  further-off prediction, the product decides. Matching then runs, as for the plain metrics, per frame, breakdown
  shard and score cutoff.
- LET-3D-AP: the AP of these matches; LET-3D-APL: each true positive weighted by its affinity (precision
  ``sum(affinity) / (TP + FP)``), the camera-only challenge's primary metric; LET-3D-APH: weighted by heading
  accuracy as APH. Recall, FP (no-label zones), FN (LEVEL_1 / LEVEL_2), the score cutoffs and the integration
  are those of :mod:`occdata.eval.waymo`.

What was checked against the official op, and how: the alignment, affinity and LET-IoU follow the op's
``iou.cc``; the gate (affinity > 0, even where the quantized product rounds to 0) and the matching weight
(LET-IoU x affinity, not LET-IoU) were established with the op's ``match`` kernel on crafted pairs (one vehicle
20 m ahead: a prediction 0.8 m too far on the line of sight, LET-IoU 1 and affinity 0.6, loses against one at
the right range 0.45 m to the side, LET-IoU 0.63, and wins against one 0.55 m to the side, LET-IoU 0.57; one
2 m off never matches; one 1.999999 m off and 0.9 m to the side, LET-IoU 0.42 and affinity 1e-6, matches
though its quantized product is 0). ``benchmarks/eval_let_reference.py`` then compares whole evaluations
with the op's ``detection_metrics`` on random camera-like scenes: every LET-AP / APL / APH, precision-recall
point and TP / FP / FN count is identical. The float32 order of the product's quantization
(``float32(iou * affinity) * 1e6``) is this module's choice: it only decides between two matchings whose total
weights differ by less than a unit in 1e6, and the tie rules of :mod:`occdata.eval.waymo` apply.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numba
import numpy as np

from occdata.eval.waymo import iou3d
from occdata.eval.waymo_inputs import (
    RANGE_NAMES,
    REPORTED_TYPES,
    TYPE_IDS,
    FrameBoxes,
    PreparedInputs,
    checked_boxes,
    frame_arrays,
    prepare_inputs,
)
from occdata.eval.waymo_matching import (
    mean_average_precision,
    measure_frames,
    measure_timed,
    measurement_args,
    pr_curves,
    range_shard,
)

__all__ = [
    "CAMERA_LOCATION",
    "LET_IOU",
    "LONGITUDINAL_TOLERANCE_PERCENTAGE",
    "MIN_LONGITUDINAL_TOLERANCE_METER",
    "evaluate_let",
    "evaluate_let_arrays",
    "format_let",
    "let_pair_matrices",
]

#: The camera-only challenge's LET-IoU thresholds by type.
LET_IOU: dict[str, float] = {"VEHICLE": 0.5, "PEDESTRIAN": 0.3, "CYCLIST": 0.3, "SIGN": 0.3}
#: The cameras' mean location (x, y, z) in the vehicle frame, metres: where ranges are measured from.
CAMERA_LOCATION: tuple[float, float, float] = (1.43, 0.0, 2.18)
#: The longitudinal tolerance: this fraction of the ground truth's range, and at least this many metres.
LONGITUDINAL_TOLERANCE_PERCENTAGE = 0.1
MIN_LONGITUDINAL_TOLERANCE_METER = 0.5

_EPS = 1e-6  # kEpsilon of iou.cc: the smallest range (and squared range) it divides by


# --------------------------------------------------------------------------------------------------------------
# Pairs: longitudinal affinity and range-aligned LET-IoU (numba, double as iou.cc, cached as float32)
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _affinity(px, py, pz, gx, gy, gz, pct, min_m):
    # ComputeLongitudinalAffinity on centres already in the sensor frame; pct and min_m are the config's float32
    # values widened to double, and the tolerance is rounded to float32 as the op stores it.
    dot = (px * gx) + (py * gy) + (pz * gz)
    g_r = max(math.sqrt(gx * gx + gy * gy + gz * gz), _EPS)
    p_r = max(math.sqrt(px * px + py * py + pz * pz), _EPS)
    cos = min(max(dot / g_r / p_r, 0.0), 1.0)
    tol = np.float64(np.float32(max(pct * g_r, min_m)))
    err = abs((p_r * cos - g_r) / tol)
    return min(max(1.0 - err, 0.0), 1.0)


@numba.njit(cache=True)
def _let_iou_affinity(pd, gt, cfg, scratch, lazy):
    """(LET-IoU, affinity) of one prediction and one ground truth, both float32.

    ``cfg`` is (sensor x, y, z, tolerance percentage, minimum tolerance) as :func:`_config` makes them;
    ``scratch`` an (8, 64) float64 array (rows 6 and 7 hold the aligned boxes). With ``lazy`` the IoU of a pair
    beyond the tolerance (affinity 0: it can never match) is left at 0.
    """
    px = pd[0] - cfg[0]
    py = pd[1] - cfg[1]
    pz = pd[2] - cfg[2]
    gx = gt[0] - cfg[0]
    gy = gt[1] - cfg[1]
    gz = gt[2] - cfg[2]
    la = np.float32(_affinity(px, py, pz, gx, gy, gz, cfg[3], cfg[4]))
    if lazy and not la > 0:
        return np.float32(0.0), la
    bp = scratch[6]
    bg = scratch[7]
    # TYPE_RANGE_ALIGNED: the prediction slides along its line of sight to the point nearest the GT centre.
    mul = ((px * gx) + (py * gy) + (pz * gz)) / max(px * px + py * py + pz * pz, _EPS)
    bp[0] = px * mul
    bp[1] = py * mul
    bp[2] = pz * mul
    bg[0] = gx
    bg[1] = gy
    bg[2] = gz
    for k in range(3, 7):
        bp[k] = pd[k]
        bg[k] = gt[k]
    return np.float32(iou3d(bp, bg, scratch)), la


@numba.njit(cache=True)
def _let_pair(pd, gt, cfg, scratch):
    # The LET metrics' pair function for measure_frames: (LET-IoU, longitudinal affinity).
    return _let_iou_affinity(pd, gt, cfg, scratch, True)


@numba.njit(cache=True)
def _pair_matrices(pd_box, gt_box, cfg):
    n, m = pd_box.shape[0], gt_box.shape[0]
    iou = np.zeros((n, m), dtype=np.float32)
    la = np.zeros((n, m), dtype=np.float32)
    scratch = np.empty((8, 64))
    for a in range(n):
        for b in range(m):
            x, y = _let_iou_affinity(pd_box[a], gt_box[b], cfg, scratch, False)
            iou[a, b] = x
            la[a, b] = y
    return iou, la


def _config(
    sensor_location: Sequence[float], longitudinal_tolerance_percentage: float, min_longitudinal_tolerance_meter: float
) -> np.ndarray:
    # (5,) float64: the sensor location (proto doubles), then the tolerance's percentage and minimum (proto
    # floats: the op computes with their float32 values).
    sensor = np.asarray(sensor_location, dtype=np.float64).ravel()
    if sensor.size != 3 or not np.isfinite(sensor).all():
        raise ValueError(f"sensor_location must be 3 finite numbers (x, y, z), got {sensor_location!r}")
    if not longitudinal_tolerance_percentage >= 0 or not min_longitudinal_tolerance_meter > 0:
        raise ValueError("the longitudinal tolerance needs a percentage >= 0 and a minimum > 0 m")
    pct = float(np.float32(longitudinal_tolerance_percentage))
    min_m = float(np.float32(min_longitudinal_tolerance_meter))
    return np.array([sensor[0], sensor[1], sensor[2], pct, min_m], dtype=np.float64)


def let_pair_matrices(
    pred_boxes: np.ndarray,
    gt_boxes: np.ndarray,
    *,
    sensor_location: Sequence[float] = CAMERA_LOCATION,
    longitudinal_tolerance_percentage: float = LONGITUDINAL_TOLERANCE_PERCENTAGE,
    min_longitudinal_tolerance_meter: float = MIN_LONGITUDINAL_TOLERANCE_METER,
) -> tuple[np.ndarray, np.ndarray]:
    """Range-aligned LET-IoU and longitudinal affinity of every (prediction, ground truth) pair.

    Parameters
    ----------
    pred_boxes, gt_boxes : np.ndarray
        (P, 7) and (G, 7) boxes (x, y, z, l, w, h, heading) in the vehicle frame: centre and sizes in metres,
        heading in radians about z. Rounded to float32 first, as the op reads them.
    sensor_location : sequence of float
        (3,) where ranges and lines of sight start, in the vehicle frame (metres): the cameras' mean location.
    longitudinal_tolerance_percentage, min_longitudinal_tolerance_meter : float
        The tolerance ``max(percentage x range, minimum)`` of a ground truth at that range from the sensor.

    Returns
    -------
    tuple of np.ndarray
        ``iou`` (P, G) float32: IoU after moving each prediction along its line of sight to the point nearest the
        ground truth centre; ``affinity`` (P, G) float32 in [0, 1]: ``1 - min(|longitudinal error| / tolerance,
        1)``. Types are ignored here (the evaluator only pairs boxes of one type).
    """
    cfg = _config(sensor_location, longitudinal_tolerance_percentage, min_longitudinal_tolerance_meter)
    return _pair_matrices(checked_boxes(pred_boxes, "predictions"), checked_boxes(gt_boxes, "ground truth"), cfg)


# --------------------------------------------------------------------------------------------------------------
# The measurements
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _measure_let(gt_off, gt_box, gt_type, gt_lvl, gt_rng, pd_off, pd_box, pd_type, pd_k, pd_nlz, pd_rng, thr32, n_cut,
                 cfg, with_range, t_pairs, pairs_only):  # fmt: skip
    # measure_frames with the LET pair; the RANGE breakdown only if asked (it doubles the matching time).
    return measure_frames(
        gt_off, gt_box, gt_type, gt_lvl, gt_rng, pd_off, pd_box, pd_type, pd_k, pd_nlz, pd_rng, thr32, n_cut,
        _let_pair, cfg, with_range, t_pairs, pairs_only,
    )  # fmt: skip


def _shard_metrics(counts: tuple[np.ndarray, ...], fn: np.ndarray, s: int, cut: np.ndarray, recall_delta: float):
    # LET-AP / APL / APH of shard s at one level (fn: its false negatives), and its curves.
    tp, fp, _, _, sha, sla = counts
    cur = pr_curves(tp[s], fp[s], fn[s], sha[s])
    prec_la = pr_curves(tp[s], fp[s], fn[s], sla[s])["precision_ha"]  # the same formula, affinity for heading
    out = {
        "LET-AP": mean_average_precision(cur["precision"], cur["recall"], recall_delta),
        "LET-APL": mean_average_precision(prec_la, cur["recall"], recall_delta),
        "LET-APH": mean_average_precision(cur["precision_ha"], cur["recall"], recall_delta),
    }
    pr = {
        "score_cutoffs": cut.tolist(),
        "precision": cur["precision"].tolist(),
        "precision_la": prec_la.tolist(),
        **{k: cur[k].tolist() for k in ("precision_ha", "recall", "tp", "fp", "fn")},
    }
    return out, pr


def _result(
    counts: tuple[np.ndarray, ...],
    d: PreparedInputs,
    types: Sequence[str],
    recall_delta: float,
    ranges: bool,
    curves: bool,
) -> dict[str, Any]:
    # The result dict of evaluate_let_arrays from the measurement.
    result: dict[str, Any] = {}
    pr_all: dict[str, Any] = {}
    for level, fn in (("LEVEL_2", counts[3]), ("LEVEL_1", counts[2])):
        result[level] = {}
        pr_all[level] = {}
        for name in types:
            t = TYPE_IDS[str(name).upper()]
            entry, pr = _shard_metrics(counts, fn, t - 1, d.cutoffs, recall_delta)
            if ranges:
                entry["range"] = {}
                pr["range"] = {}
                for rb, rname in enumerate(RANGE_NAMES):
                    entry["range"][rname], pr["range"][rname] = _shard_metrics(
                        counts, fn, range_shard(t, rb), d.cutoffs, recall_delta
                    )
            result[level][name] = entry
            pr_all[level][name] = pr
    result["iou"] = {name: d.chosen[str(name).upper()] for name in types}
    if curves:
        result["pr"] = pr_all
    return result


# --------------------------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------------------------


def evaluate_let_arrays(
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
    sensor_location: Sequence[float] = CAMERA_LOCATION,
    longitudinal_tolerance_percentage: float = LONGITUDINAL_TOLERANCE_PERCENTAGE,
    min_longitudinal_tolerance_meter: float = MIN_LONGITUDINAL_TOLERANCE_METER,
    cutoffs: np.ndarray | None = None,
    recall_delta: float = 0.05,
    types: Sequence[str] = REPORTED_TYPES,
    ranges: bool = False,
    curves: bool = False,
    timings: dict[str, float] | None = None,
) -> dict[str, Any]:
    """LET-3D-AP, LET-3D-APL and LET-3D-APH of predictions against ground truth given as flat arrays (like the op).

    Parameters
    ----------
    gt_frame, gt_boxes, gt_types, gt_difficulty, pred_frame, pred_boxes, pred_types, pred_scores :
        As for :func:`occdata.eval.waymo.evaluate_waymo_arrays`: (G,) frame keys, (G, 7) boxes (x, y, z, l, w, h,
        heading) in each frame's vehicle frame (metres, radians), (G,) Waymo type ids or names, (G,) labelled
        level (1 / 2, 0 none); the same for the P predictions with (P,) scores in [0, 1]. For the camera-only
        challenge the ground truth boxes are the camera-synced ones.
    gt_num_points : np.ndarray, optional
        (G,) LiDAR points in each box (the challenge uses the top LiDAR's): boxes with none are dropped,
        unlabelled ones with <= 5 are LEVEL_2.
    pred_overlap_nlz : np.ndarray, optional
        (P,) bool: the prediction overlaps a no-label zone (never a false positive).
    iou_thresholds : mapping, optional
        Type name -> LET-IoU threshold, over :data:`LET_IOU` (0.5 / 0.3 / 0.3 / 0.3).
    sensor_location : sequence of float
        (3,) the camera location in the vehicle frame (metres) that ranges and lines of sight start from.
    longitudinal_tolerance_percentage, min_longitudinal_tolerance_meter : float
        The tolerance ``max(percentage x range, minimum)`` (0.1, 0.5 m).
    cutoffs, recall_delta, types :
        As for :func:`occdata.eval.waymo.evaluate_waymo_arrays` (score cutoffs 0:0.01:1, 0.05, the types
        reported: VEHICLE, PEDESTRIAN, CYCLIST by default).
    ranges : bool
        Also report the RANGE breakdown ([0, 30), [30, 50), [50, inf) m from the vehicle-frame origin, as the
        op's) under ``"range"`` of each type; it doubles the matching time.
    curves : bool
        Also return the precision-recall curves under ``"pr"``.
    timings : dict, optional
        Receives seconds in "prepare", "pairs" (LET-IoU and affinity of every same-frame pair of one type, timed
        in an extra pass that stops there), "match" (the full pass less "pairs") and "curves", and the number of
        same-frame box pairs ("n_pairs").

    Returns
    -------
    dict
        ``{"LEVEL_2": {"VEHICLE": {"LET-AP": a, "LET-APL": b, "LET-APH": c}, "PEDESTRIAN": ..., "CYCLIST": ...},
        "LEVEL_1": {...}, "iou": {"VEHICLE": 0.5, ...}}``, values in [0, 1]; with ``ranges`` each type also holds
        ``"range": {"0-30": {"LET-AP", "LET-APL", "LET-APH"}, "30-50": ..., "50+": ...}``; with ``curves``,
        ``"pr": {"LEVEL_2": {"VEHICLE": {"score_cutoffs", "precision", "precision_la", "precision_ha",
        "recall", "tp", "fp", "fn"}}}`` as lists.
    """
    t0 = time.perf_counter()
    cfg = _config(sensor_location, longitudinal_tolerance_percentage, min_longitudinal_tolerance_meter)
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
        LET_IOU,
    )
    t1 = time.perf_counter()
    args = (*measurement_args(d), cfg, bool(ranges))
    counts, t_pairs, t_full, n_pairs = measure_timed(_measure_let, args, timings is not None)
    t2 = time.perf_counter()
    result = _result(counts, d, types, recall_delta, ranges, curves)
    if timings is not None:
        timings["prepare"] = t1 - t0
        timings["pairs"] = t_pairs
        timings["match"] = max(t_full - t_pairs, 0.0)  # the full pass less its pair matrices, as waymo.py
        timings["curves"] = time.perf_counter() - t2
        timings["n_pairs"] = float(n_pairs)
    return result


def evaluate_let(frames: Iterable[FrameBoxes], **kwargs: Any) -> dict[str, Any]:
    """LET-3D-AP / APL / APH over frames (see :func:`evaluate_let_arrays` for the options and the output).

    Parameters
    ----------
    frames : iterable of FrameBoxes
        Each frame once (distinct, mutually comparable ids), boxes in the frame's vehicle frame; the result does
        not depend on the order of the frames.
    **kwargs
        ``iou_thresholds``, ``sensor_location``, ``longitudinal_tolerance_percentage``,
        ``min_longitudinal_tolerance_meter``, ``cutoffs``, ``recall_delta``, ``types``, ``ranges``, ``curves``,
        ``timings``.
    """
    args, extra = frame_arrays(frames)
    return evaluate_let_arrays(*args, **extra, **kwargs)


def format_let(result: Mapping[str, Any]) -> str:
    """A table of an :func:`evaluate_let` result: one row per level and type, LET-AP / APL / APH in percent.

    Parameters
    ----------
    result : mapping
        The dict returned by :func:`evaluate_let` or :func:`evaluate_let_arrays` (with or without ``ranges``).

    Returns
    -------
    str
        Lines of text, values in percent with two decimals, the LET-IoU threshold of each type in its row.
    """
    iou = result.get("iou", {})
    keys = ("LET-AP", "LET-APL", "LET-APH")
    head = ["level", "type", "LET-IoU", *keys]
    with_range = any("range" in m for level in ("LEVEL_2", "LEVEL_1") for m in result.get(level, {}).values())
    if with_range:
        head += [f"{k} {r}" for r in RANGE_NAMES for k in keys]
    rows = [head]
    for level in ("LEVEL_2", "LEVEL_1"):
        for name, m in result.get(level, {}).items():
            row = [level, name, f"{iou.get(name, float('nan')):.2f}", *(f"{100 * m[k]:.2f}" for k in keys)]
            if with_range:
                row += [f"{100 * m['range'][r][k]:.2f}" for r in RANGE_NAMES for k in keys]
            rows.append(row)
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = ["Waymo camera-only 3D detection, LET metrics (%)"]
    for k, row in enumerate(rows):
        lines.append(
            "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        )
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
