"""The inputs of Waymo's detection metrics: flat per-box arrays checked, filtered and grouped by frame.

Shared by the 3D metrics (:mod:`occdata.eval.waymo`) and the camera-only LET metrics (:mod:`occdata.eval.let`):
Waymo's label types, the ground truth difficulty rules (``compute_detection_metrics_main.cc``), the RANGE
breakdown bins, the IoU thresholds by type, the default score cutoffs, and :class:`FrameBoxes`, one frame's
ground truth and predicted boxes for the frame-by-frame entry points. Boxes and scores are rounded to float32
as the official op reads them, and frames are taken in ascending key order as the op's ``std::set`` does.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "NUM_TYPES",
    "RANGE_NAMES",
    "REPORTED_TYPES",
    "TYPE_IDS",
    "TYPE_NAMES",
    "FrameBoxes",
    "PreparedInputs",
    "checked_boxes",
    "detection_levels",
    "frame_arrays",
    "prepare_inputs",
    "range_bins",
    "score_cutoffs",
    "thresholds_by_type",
    "type_ids",
]

#: Waymo's label.proto object types (TYPE_UNKNOWN = 0 is never scored).
TYPE_IDS: dict[str, int] = {"VEHICLE": 1, "PEDESTRIAN": 2, "SIGN": 3, "CYCLIST": 4}
TYPE_NAMES: dict[int, str] = {v: k for k, v in TYPE_IDS.items()}
#: The types reported by default, in the order of Waymo's tables.
REPORTED_TYPES: tuple[str, ...] = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
#: The RANGE breakdown's bins of the centre's 3D distance from the vehicle-frame origin.
RANGE_NAMES: tuple[str, ...] = ("0-30", "30-50", "50+")
NUM_TYPES = 4
_LEVEL2_MAX_POINTS = 5  # kDetectionLevel2NumPointsThreshold


def score_cutoffs() -> np.ndarray:
    """The default configuration's score cutoffs.

    Returns
    -------
    np.ndarray
        (101,) float32: ``float32(i * 0.01)`` for i in 0..99, then 1.0, as the official config appends them.
    """
    return np.array([i * 0.01 for i in range(100)] + [1.0], dtype=np.float32)


def type_ids(types: Any, n: int, what: str) -> np.ndarray:
    """(n,) int64 Waymo type ids from ids (0..4) or names ("VEHICLE", "TYPE_VEHICLE", any case); ``what`` names
    the boxes in the error message (ValueError) of a wrong count or an unknown type."""
    arr = np.asarray(types).ravel()
    if arr.size != n:
        raise ValueError(f"{what}: {arr.size} types for {n} boxes")
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind in "US" or arr.dtype == object:
        out = np.empty(arr.size, dtype=np.int64)
        for i, t in enumerate(arr.tolist()):
            name = str(t).upper().removeprefix("TYPE_")
            if name not in TYPE_IDS:
                raise ValueError(f"{what}: unknown type {t!r} (expected one of {sorted(TYPE_IDS)})")
            out[i] = TYPE_IDS[name]
        return out
    out = arr.astype(np.int64)
    if out.size and (out.min() < 0 or out.max() > NUM_TYPES):
        raise ValueError(
            f"{what}: type ids must be Waymo's label types 0..4 (1 VEHICLE, 2 PEDESTRIAN, 3 SIGN, 4 CYCLIST)"
        )
    return out


def checked_boxes(boxes: Any, what: str) -> np.ndarray:
    """(N, 7) float64 boxes (x, y, z, l, w, h, heading) holding float32 values, as the op reads them; a wrong
    shape or a non-finite value is a ValueError naming ``what``."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 7), dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"{what}: boxes must be (N, 7) (x, y, z, l, w, h, heading), got {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"{what}: boxes hold non-finite values")
    # The op reads float32 tensors: round as it does, compute in double.
    return np.ascontiguousarray(b.astype(np.float32).astype(np.float64))


def detection_levels(difficulty: np.ndarray, num_points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which ground truth boxes are scored, and at which level (``compute_detection_metrics_main.cc``).

    Parameters
    ----------
    difficulty : np.ndarray
        (G,) the labelled detection difficulty: 1 LEVEL_1, 2 LEVEL_2, 0 none.
    num_points : np.ndarray or None
        (G,) LiDAR points in each box. When given, boxes with no point are dropped and a box with no labelled
        level is LEVEL_2 if it holds <= 5 points, LEVEL_1 otherwise; a labelled level is kept. When None (the
        op's own inputs), every box is kept and level 0 counts as LEVEL_1.

    Returns
    -------
    tuple of np.ndarray
        ``keep`` (G,) bool and ``level`` (G,) int64 in {1, 2}.
    """
    d = np.asarray(difficulty, dtype=np.int64).ravel()
    if d.size and (d.min() < 0 or d.max() > 2):
        raise ValueError("difficulty must be 0 (none), 1 (LEVEL_1) or 2 (LEVEL_2)")
    if num_points is None:
        return np.ones(d.size, dtype=bool), np.where(d == 2, 2, 1).astype(np.int64)
    n = np.asarray(num_points, dtype=np.int64).ravel()
    if n.size != d.size:
        raise ValueError(f"num_points ({n.size}) and difficulty ({d.size}) differ in length")
    level = np.where(d == 0, np.where(n <= _LEVEL2_MAX_POINTS, 2, 1), d).astype(np.int64)
    return n > 0, level


def range_bins(boxes: np.ndarray) -> np.ndarray:
    """(N,) int64 RANGE bin (0, 1, 2: :data:`RANGE_NAMES`) of (N, 7) boxes by their centre's 3D distance."""
    # BreakdownGeneratorRange: 3D distance of the centre, in double.
    r = np.sqrt(boxes[:, 0] * boxes[:, 0] + boxes[:, 1] * boxes[:, 1] + boxes[:, 2] * boxes[:, 2])
    return np.where(r < 30.0, 0, np.where(r < 50.0, 1, 2)).astype(np.int64)


def thresholds_by_type(
    iou_thresholds: Mapping[str, float] | None, defaults: Mapping[str, float]
) -> tuple[np.ndarray, dict[str, float]]:
    """The IoU thresholds: ``defaults`` (type name -> IoU) updated by ``iou_thresholds``; returns (5,) float32
    indexed by type id (0 unused) and the dict of the chosen values by name."""
    chosen = dict(defaults)
    if iou_thresholds is not None:
        for k, v in iou_thresholds.items():
            name = str(k).upper().removeprefix("TYPE_")
            if name not in TYPE_IDS:
                raise ValueError(f"iou_thresholds: unknown type {k!r}")
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"iou_thresholds: {k} = {v} is outside [0, 1]")
            chosen[name] = float(v)
    thr = np.zeros(NUM_TYPES + 1, dtype=np.float32)
    for name, t in TYPE_IDS.items():
        thr[t] = np.float32(chosen[name])
    return thr, chosen


def frame_offsets(frame_of: np.ndarray, order_keys: np.ndarray) -> np.ndarray:
    """(F + 1,) int64 offsets of each frame's boxes, from the (N,) sorted frame index of each box."""
    counts = np.bincount(frame_of, minlength=order_keys.size)
    off = np.zeros(order_keys.size + 1, dtype=np.int64)
    np.cumsum(counts, out=off[1:])
    return off


@dataclass
class PreparedInputs:
    """Checked inputs sorted by frame (ascending key), as the measurement passes take them."""

    gt_off: np.ndarray  # (F + 1,) offsets of each frame's ground truth
    gt_box: np.ndarray  # (G, 7) float64 of float32 values
    gt_type: np.ndarray  # (G,) int64 type ids (1..4)
    gt_lvl: np.ndarray  # (G,) int64 level (1 / 2)
    pd_off: np.ndarray  # (F + 1,)
    pd_box: np.ndarray  # (P, 7)
    pd_type: np.ndarray  # (P,)
    pd_k: np.ndarray  # (P,) number of score cutoffs each prediction passes
    pd_nlz: np.ndarray  # (P,) bool
    gt_rng: np.ndarray  # (G,) int64 RANGE bin (0, 1, 2)
    pd_rng: np.ndarray  # (P,) int64 RANGE bin
    thr: np.ndarray  # (5,) float32 IoU threshold by type id
    chosen: dict[str, float]  # type name -> IoU threshold
    cutoffs: np.ndarray  # (C,) float32


def prepare_inputs(
    gt_frame: np.ndarray,
    gt_boxes: np.ndarray,
    gt_types: Any,
    gt_difficulty: np.ndarray,
    pred_frame: np.ndarray,
    pred_boxes: np.ndarray,
    pred_types: Any,
    pred_scores: np.ndarray,
    gt_num_points: np.ndarray | None,
    pred_overlap_nlz: np.ndarray | None,
    iou_thresholds: Mapping[str, float] | None,
    cutoffs: np.ndarray | None,
    default_iou: Mapping[str, float],
) -> PreparedInputs:
    """The inputs of :func:`occdata.eval.waymo.evaluate_waymo_arrays` (same names and shapes), checked (a
    ValueError says what is wrong), boxes and scores rounded to float32, unknown types and dropped ground truth
    left out, sorted by frame; ``default_iou`` is the metric's table of IoU thresholds by type name."""
    gb = checked_boxes(gt_boxes, "ground truth")
    pb = checked_boxes(pred_boxes, "predictions")
    ng, npd = gb.shape[0], pb.shape[0]
    gt_t = type_ids(gt_types, ng, "ground truth")
    pd_t = type_ids(pred_types, npd, "predictions")
    keep, lvl = detection_levels(gt_difficulty, gt_num_points)
    if lvl.size != ng:
        raise ValueError(f"ground truth: {lvl.size} difficulties for {ng} boxes")
    scores = np.asarray(pred_scores, dtype=np.float32).ravel()
    if scores.size != npd:
        raise ValueError(f"predictions: {scores.size} scores for {npd} boxes")
    if npd and (not np.isfinite(scores).all()):
        raise ValueError("predictions: non-finite scores")
    nlz = np.zeros(npd, dtype=bool) if pred_overlap_nlz is None else np.asarray(pred_overlap_nlz, bool).ravel()
    if nlz.size != npd:
        raise ValueError(f"predictions: {nlz.size} overlap_nlz flags for {npd} boxes")
    gf = np.asarray(gt_frame).ravel()
    pf = np.asarray(pred_frame).ravel()
    if gf.size != ng or pf.size != npd:
        raise ValueError("one frame key per box is needed (gt_frame, pred_frame)")
    cut = score_cutoffs() if cutoffs is None else np.asarray(cutoffs, dtype=np.float32).ravel()
    if cut.size == 0 or np.any(np.diff(cut) < 0):
        raise ValueError("score cutoffs must be a non-empty ascending sequence")
    thr, chosen = thresholds_by_type(iou_thresholds, default_iou)

    # Unknown types and dropped ground truth take no part in any shard.
    gsel = keep & (gt_t > 0)
    psel = pd_t > 0
    gb, gt_t, lvl, gf = gb[gsel], gt_t[gsel], lvl[gsel], gf[gsel]
    pb, pd_t, scores, nlz, pf = pb[psel], pd_t[psel], scores[psel], nlz[psel], pf[psel]

    # Frames in ascending key order (std::set<int64> in the op); boxes keep their order inside a frame.
    if gf.size + pf.size:
        keys, inv = np.unique(np.concatenate([gf, pf]), return_inverse=True)
    else:
        keys, inv = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    g_of, p_of = inv[: gf.size].astype(np.int64), inv[gf.size :].astype(np.int64)
    go = np.argsort(g_of, kind="stable")
    po = np.argsort(p_of, kind="stable")
    gb, gt_t, lvl, g_of = gb[go], gt_t[go], lvl[go], g_of[go]
    pb, pd_t, scores, nlz, p_of = pb[po], pd_t[po], scores[po], nlz[po], p_of[po]
    gt_off = frame_offsets(g_of, keys)
    pd_off = frame_offsets(p_of, keys)
    # k: how many cutoffs a prediction passes (score >= cutoff), i.e. it takes part at cutoffs 0..k-1.
    pd_k = np.searchsorted(cut, scores, side="right").astype(np.int64)
    return PreparedInputs(
        gt_off, gb, gt_t, lvl, pd_off, pb, pd_t, pd_k, nlz, range_bins(gb), range_bins(pb), thr, chosen, cut
    )


@dataclass
class FrameBoxes:
    """One frame's ground truth and predicted boxes, for :func:`occdata.eval.waymo.evaluate_waymo` and
    :func:`occdata.eval.let.evaluate_let`.

    Boxes are (N, 7) (x, y, z, l, w, h, heading) in the frame's vehicle frame (metres, radians); types are
    Waymo ids or names; ``gt_difficulty`` is 1 / 2 (0 none), ``gt_num_points`` the LiDAR points in each box
    (optional), ``pred_scores`` in [0, 1].
    """

    frame_id: Any
    gt_boxes: np.ndarray
    gt_types: Any
    gt_difficulty: np.ndarray
    pred_boxes: np.ndarray
    pred_types: Any
    pred_scores: np.ndarray
    gt_num_points: np.ndarray | None = None
    pred_overlap_nlz: np.ndarray | None = None


def frame_arrays(frames: Iterable[FrameBoxes]) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """The positional and keyword inputs of the flat-array entry points (``evaluate_waymo_arrays``,
    ``evaluate_let_arrays``) from frames given once each (a ValueError if an id repeats)."""
    frames = list(frames)
    ids = [f.frame_id for f in frames]
    if len(set(ids)) != len(ids):
        raise ValueError("frame ids repeat: give each frame once")

    def cat(get, shape):
        parts = [np.asarray(get(f)) for f in frames]
        parts = [p.reshape(shape) if p.size == 0 else p for p in parts]
        return np.concatenate(parts) if parts else np.zeros(shape)

    def nbox(b):
        return int(np.asarray(b).reshape(-1, 7).shape[0]) if np.asarray(b).size else 0

    gt_n = [nbox(f.gt_boxes) for f in frames]
    pd_n = [nbox(f.pred_boxes) for f in frames]
    id_arr = np.asarray(ids)
    has_pts = [f.gt_num_points is not None for f in frames]
    if any(has_pts) and not all(has_pts):
        raise ValueError("gt_num_points: give it for every frame or for none")
    nlz = None
    if any(f.pred_overlap_nlz is not None for f in frames):
        nlz = (
            np.concatenate(
                [
                    np.zeros(n, bool) if f.pred_overlap_nlz is None else np.asarray(f.pred_overlap_nlz, bool).ravel()
                    for f, n in zip(frames, pd_n, strict=True)
                ]
            )
            if frames
            else None
        )
    return (
        np.repeat(id_arr, gt_n) if frames else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.gt_boxes, np.float64).reshape(-1, 7), (0, 7)),
        np.concatenate([type_ids(f.gt_types, n, "ground truth") for f, n in zip(frames, gt_n, strict=True)])
        if frames
        else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.gt_difficulty, np.int64).ravel(), (0,)).astype(np.int64),
        np.repeat(id_arr, pd_n) if frames else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.pred_boxes, np.float64).reshape(-1, 7), (0, 7)),
        np.concatenate([type_ids(f.pred_types, n, "predictions") for f, n in zip(frames, pd_n, strict=True)])
        if frames
        else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.pred_scores, np.float32).ravel(), (0,)),
    ), {
        "gt_num_points": cat(lambda f: np.asarray(f.gt_num_points, np.int64).ravel(), (0,))
        if all(has_pts) and frames
        else None,
        "pred_overlap_nlz": nlz,
    }
