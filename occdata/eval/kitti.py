"""The KITTI 3D object evaluation (AP_R40, AP_R11, AOS) as the devkit defines it, on per-frame numpy arrays.

This is the devkit as ported in ``kitti_object_eval_python`` (OpenPCDet, mmdetection3d), rewritten for the CPU:
the same difficulty and ignore rules (``clean_data``), the same greedy matching and false-positive counting
(``compute_statistics_jit``), the same 41 score thresholds (``get_thresholds``), the same precision with the
maximum to the right, and the same sums (``get_mAP`` / ``get_mAP_R40``). Differences, all deliberate:

- overlaps are computed exactly in float64 (:mod:`occdata.eval.rotated_iou`) where the port uses float32 on
  a GPU, so a pair lying within ~1e-7 of a threshold may be decided the other way;
- the port splits frames into parts to bound GPU memory; nothing here depends on the order of the frames or on
  any split (sums are integers, the AOS sum is compensated);
- a precision or AOS of 0 / 0 (impossible but for degenerate inputs) is 0 here, NaN in the port;
- float32 inputs (the store's dtype) of 2D boxes and truncation are widened through their shortest decimal
  form, so that a truncation of 0.15 or a 40-pixel-high box read from label_2 text decides the difficulty
  exactly as the devkit's float64 parse of the same text does.

The devkit's quirks are kept, because published numbers carry them: a detection whose 2D box is lower than the
difficulty's minimum height is "ignored" whatever its class (it can absorb a ground-truth box without a true
positive); DontCare regions discount false positives in the 2D (bbox) metric only; and precision slot i is the
i-th threshold, not recall i/40, so a class with fewer than 41 valid ground-truth boxes cannot reach AP 100
(two boxes found perfectly give AP_R40 = 2.5, AP_R11 = 9.09).

Per-frame inputs (one dict per frame, ground truth and detections in the same order)
------------------------------------------------------------------------------------
Ground truth, G rows (every label_2 object of the frame, DontCare, Van, Person_sitting, Misc... included):

- ``names`` (G,) str: label_2 type; compared case-insensitively, except ``"DontCare"`` (exact, as the devkit).
- ``boxes_2d`` (G, 4) float: x1, y1, x2, y2 in pixels (label_2's bbox).
- ``truncation`` (G,) float: label_2's truncated, in [0, 1].
- ``occlusion`` (G,) int: label_2's occluded, 0 / 1 / 2 / 3.
- ``boxes_3d`` (G, 7) float: sample frame (x, y, z, l, w, h, yaw), geometric centre, z up (CONVENTIONS.md);
  any finite value for DontCare rows.
- ``alpha`` (G,) float: observation angle, radians.
- ``ignore_boxes_2d`` (optional, (R, 4) float): DontCare regions given apart from the rows (as ``OccDataset``
  gives them); they act exactly as rows named DontCare.

Detections, D rows:

- ``names`` (D,) str: class name; ``scores`` (D,) float (any scale; higher is more confident).
- ``boxes_2d`` (D, 4) float, pixels: required. The devkit uses it for the bbox metric and, for every metric,
  to ignore detections lower than the difficulty's minimum height. A detector without 2D boxes must give the
  projections of its 3D boxes (:func:`project_boxes_2d`); a frame without the key is an error naming it.
- ``boxes_3d`` (D, 7) float: sample frame, as the ground truth.
- ``alpha`` (optional, (D,) float, radians): needed for AOS (:func:`observation_angle` derives it from the 3D
  box). Without it in every frame that has detections, or with -10 everywhere (what KITTI result files of
  detectors without orientation hold), AOS is not computed and reported as None.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba
import numpy as np

from occdata.eval.rotated_iou import rect_intersection, vertical_overlap
from occdata.geometry.boxes import box_corners, boxes_to_kitti, check_boxes, wrap_angle
from occdata.geometry.camera import check_image_size, check_intrinsics
from occdata.geometry.rigid import invert, transform_points

__all__ = [
    "DEFAULT_CLASSES",
    "DIFFICULTIES",
    "METRICS",
    "MIN_OVERLAPS",
    "N_SAMPLE_PTS",
    "OVERLAP_SETS",
    "KittiCurves",
    "format_kitti",
    "highest_ap",
    "image_box_overlap",
    "kitti_ap",
    "kitti_evaluate",
    "kitti_pr_curves",
    "observation_angle",
    "project_boxes_2d",
]

DEFAULT_CLASSES = ("Car", "Pedestrian", "Cyclist")
METRICS = ("bbox", "bev", "3d")
OVERLAP_SETS = ("strict", "loose")
DIFFICULTIES = ("easy", "moderate", "hard")

MIN_OVERLAPS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    # class: (strict (bbox, bev, 3d), loose (bbox, bev, 3d)), OpenPCDet's get_official_eval_result table
    "Car": ((0.7, 0.7, 0.7), (0.7, 0.5, 0.5)),
    "Pedestrian": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Cyclist": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Van": ((0.7, 0.7, 0.7), (0.7, 0.5, 0.5)),
    "Person_sitting": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Truck": ((0.7, 0.7, 0.7), (0.5, 0.5, 0.5)),
    # not in the port: a rigid vehicle, given Van's thresholds
    "Tram": ((0.7, 0.7, 0.7), (0.7, 0.5, 0.5)),
}
"""Minimum overlaps by class: (strict, loose), each (bbox, bev, 3d). AOS uses the bbox value."""

_NEIGHBOURS = {"car": "van", "pedestrian": "person_sitting"}
"""Ground truth of the neighbour class is ignored (neither a miss nor a false positive's target)."""

MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
N_SAMPLE_PTS = 41
_NO_DETECTION = -10000000.0


# --- input -------------------------------------------------------------------------------------------------


def _widen(x: np.ndarray) -> np.ndarray:
    """float64 copy; float32 / float16 values go through their shortest decimal form (see the module doc)."""
    x = np.asarray(x)
    if x.dtype not in (np.float32, np.float16):
        return x.astype(np.float64)
    flat = x.reshape(-1)
    v = flat.astype(np.float64)
    out = v.copy()
    todo = np.flatnonzero(np.isfinite(v))
    for k in range(13):
        if todo.size == 0:
            break
        # rint(v 10^k) / 10^k is the float64 nearest to a k-decimal number, as parsing its text gives
        r = np.round(v[todo], k)
        ok = r.astype(x.dtype) == flat[todo]
        out[todo[ok]] = r[ok]
        todo = todo[~ok]
    out = out.reshape(x.shape)
    return out


def _field(frame: Mapping, key: str, where: str, shape_tail: tuple[int, ...], n: int | None) -> np.ndarray:
    if key not in frame:
        extra = (
            " (give the projections of the 3D boxes: occdata.eval.kitti.project_boxes_2d)"
            if key == "boxes_2d" and where.startswith("detections")
            else ""
        )
        raise ValueError(f"{where}: missing key {key!r}{extra}")
    arr = np.asarray(frame[key])
    if arr.size == 0:
        arr = arr.reshape((0, *shape_tail))
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail or (n is not None and len(arr) != n):
        want = f"({n if n is not None else 'N'}{''.join(f', {s}' for s in shape_tail)})"
        raise ValueError(f"{where}: {key!r} must have shape {want}, got {arr.shape}")
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{where}: {key!r} must be numeric, got {arr.dtype}")
    return arr


def _check_finite(arr: np.ndarray, off: np.ndarray, what: str, key: str) -> None:
    """Name the first frame whose rows hold a NaN or an infinity (checked once on the concatenation: fast)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        row = int(np.flatnonzero(bad.reshape(len(arr), -1).any(axis=1))[0])
        frame = int(np.searchsorted(off, row, side="right") - 1)
        raise ValueError(f"{what} of frame {frame}: {key!r} has non-finite values")


def _names(frame: Mapping, where: str) -> np.ndarray:
    if "names" not in frame:
        raise ValueError(f"{where}: missing key 'names'")
    names = np.asarray(frame["names"])
    if names.size == 0:
        names = names.reshape(0).astype(str)
    if names.ndim != 1 or names.dtype.kind not in "UO":
        raise ValueError(f"{where}: 'names' must be a 1-D array of str, got {names.dtype} {names.shape}")
    return names.astype(str)


@dataclass
class _Packed:
    """All frames concatenated; rows of frame f are [off[f], off[f + 1])."""

    gt_off: np.ndarray
    dt_off: np.ndarray
    dc_off: np.ndarray
    gt_code: np.ndarray  # (G,) index into `lower_names` of the lower-cased name
    dt_code: np.ndarray
    lower_names: list[str]
    gt_box2d: np.ndarray
    gt_trunc: np.ndarray
    gt_occ: np.ndarray
    gt_box3d: np.ndarray
    gt_alpha: np.ndarray
    dt_box2d: np.ndarray
    dt_box3d: np.ndarray
    dt_alpha: np.ndarray | None
    dt_score: np.ndarray
    dc_box2d: np.ndarray


def _offsets(counts: list[int]) -> np.ndarray:
    off = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=off[1:])
    return off


def _cat(parts: list[np.ndarray], tail: tuple[int, ...], dtype=None) -> np.ndarray:
    if not parts:
        return np.zeros((0, *tail), dtype=dtype or np.float64)
    return np.concatenate(parts, axis=0)


def _detection_alpha(parts: list[np.ndarray], with_alpha: list[bool]) -> np.ndarray | None:
    if not with_alpha or not all(with_alpha):
        return None
    alpha = np.ascontiguousarray(_cat(parts, ()), dtype=np.float64)
    # KITTI result files of detectors without orientation write alpha = -10: no AOS then, as the devkit port
    if alpha.size and np.all(alpha == -10):
        return None
    return alpha


def _pack(gt: Sequence[Mapping], dt: Sequence[Mapping]) -> _Packed:
    if len(gt) != len(dt):
        raise ValueError(f"ground truth and detections must list the same frames: {len(gt)} != {len(dt)}")
    g_names, g2d, gtr, goc, g3d, gal, d_names, d2d, d3d, dal, dsc, dc = ([] for _ in range(12))
    g_counts, d_counts, dc_counts = [], [], []
    # a frame without detections needs no alpha
    with_alpha = ["alpha" in f or len(np.asarray(f.get("names", ()))) == 0 for f in dt]
    if not any("alpha" in f for f in dt):
        with_alpha = [False] * len(dt)
    if any(with_alpha) and not all(with_alpha):
        missing = [i for i, a in enumerate(with_alpha) if not a][:5]
        raise ValueError(f"detections: 'alpha' is given in some frames but not in frames {missing}")
    for i, (g, d) in enumerate(zip(gt, dt, strict=True)):
        w = f"ground truth of frame {i}"
        names = _names(g, w)
        n = len(names)
        g_names.append(names)
        g2d.append(_field(g, "boxes_2d", w, (4,), n))
        gtr.append(_field(g, "truncation", w, (), n))
        goc.append(_field(g, "occlusion", w, (), n))
        g3d.append(_field(g, "boxes_3d", w, (7,), n))
        gal.append(_field(g, "alpha", w, (), n))
        is_dc = names == "DontCare"
        dcs = [g2d[-1][is_dc]]
        if "ignore_boxes_2d" in g:
            dcs.append(_field(g, "ignore_boxes_2d", w, (4,), None))
        dc.extend(dcs)
        dc_counts.append(sum(len(x) for x in dcs))
        g_counts.append(n)
        w = f"detections of frame {i}"
        names = _names(d, w)
        n = len(names)
        d_names.append(names)
        d2d.append(_field(d, "boxes_2d", w, (4,), n))
        d3d.append(_field(d, "boxes_3d", w, (7,), n))
        dsc.append(_field(d, "scores", w, (), n))
        if with_alpha[i] and "alpha" in d:
            dal.append(_field(d, "alpha", w, (), n))
        d_counts.append(n)
    all_names = np.concatenate([np.zeros(0, dtype=str), *g_names, *d_names])
    uniq, inverse = np.unique(all_names, return_inverse=True)
    lower = [str(u).lower() for u in uniq]
    # codes by lower-cased name, so that "car" and "Car" are one class as in the devkit
    lower_names = sorted(set(lower))
    remap = np.array([lower_names.index(s) for s in lower], dtype=np.int64)
    codes = remap[inverse] if len(uniq) else np.zeros(0, dtype=np.int64)
    n_gt = sum(g_counts)
    gt_off, dt_off, dc_off = _offsets(g_counts), _offsets(d_counts), _offsets(dc_counts)
    packed = _Packed(
        gt_off=gt_off,
        dt_off=dt_off,
        dc_off=dc_off,
        gt_code=np.ascontiguousarray(codes[:n_gt]),
        dt_code=np.ascontiguousarray(codes[n_gt:]),
        lower_names=lower_names,
        gt_box2d=np.ascontiguousarray(_widen(_cat(g2d, (4,)))),
        gt_trunc=_widen(_cat(gtr, ())),
        gt_occ=_cat(goc, ()).astype(np.float64),
        gt_box3d=np.ascontiguousarray(_cat(g3d, (7,)), dtype=np.float64),
        gt_alpha=np.ascontiguousarray(_cat(gal, ()), dtype=np.float64),
        dt_box2d=np.ascontiguousarray(_widen(_cat(d2d, (4,)))),
        dt_box3d=np.ascontiguousarray(_cat(d3d, (7,)), dtype=np.float64),
        dt_alpha=_detection_alpha(dal, with_alpha),
        dt_score=np.ascontiguousarray(_cat(dsc, ()), dtype=np.float64),
        dc_box2d=np.ascontiguousarray(_widen(_cat(dc, (4,)))),
    )
    for what, off, fields in (
        (
            "ground truth",
            gt_off,
            (
                ("boxes_2d", packed.gt_box2d),
                ("truncation", packed.gt_trunc),
                ("occlusion", packed.gt_occ),
                ("boxes_3d", packed.gt_box3d),
                ("alpha", packed.gt_alpha),
            ),
        ),
        (
            "detections",
            dt_off,
            (
                ("boxes_2d", packed.dt_box2d),
                ("boxes_3d", packed.dt_box3d),
                ("scores", packed.dt_score),
                ("alpha", packed.dt_alpha),
            ),
        ),
        ("DontCare regions", dc_off, (("boxes_2d", packed.dc_box2d),)),
    ):
        for key, arr in fields:
            if arr is not None:
                _check_finite(arr, off, what, key)
    return packed


# --- overlaps ------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _image_overlap(b, n, q, k, criterion):  # pragma: no cover - compiled
    """The devkit's image_box_overlap for boxes b[n], q[k], in its order of operations (bit-identical)."""
    iw = min(b[n, 2], q[k, 2]) - max(b[n, 0], q[k, 0])
    if iw > 0:
        ih = min(b[n, 3], q[k, 3]) - max(b[n, 1], q[k, 1])
        if ih > 0:
            if criterion == -1:
                ua = (b[n, 2] - b[n, 0]) * (b[n, 3] - b[n, 1]) + (q[k, 2] - q[k, 0]) * (q[k, 3] - q[k, 1]) - iw * ih
            elif criterion == 0:
                ua = (b[n, 2] - b[n, 0]) * (b[n, 3] - b[n, 1])
            elif criterion == 1:
                ua = (q[k, 2] - q[k, 0]) * (q[k, 3] - q[k, 1])
            else:
                ua = 1.0
            if ua > 0:
                return iw * ih / ua
    return 0.0


@numba.njit(cache=True)
def _image_matrix(b, q, criterion, out):  # pragma: no cover - compiled
    for n in range(b.shape[0]):
        for k in range(q.shape[0]):
            out[n, k] = _image_overlap(b, n, q, k, criterion)


def image_box_overlap(a: np.ndarray, b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Overlaps of axis-aligned image boxes, as the devkit's ``image_box_overlap``.

    Parameters
    ----------
    a : (N, 4) float
        Boxes x1, y1, x2, y2, pixels.
    b : (K, 4) float
        Boxes x1, y1, x2, y2, pixels.
    criterion : int
        -1 IoU; 0 intersection over the area of ``a[n]`` (the devkit's DontCare test, detections as ``a``);
        1 over the area of ``b[k]``; 2 the intersection area (px^2).

    Returns
    -------
    (N, K) float64.
    """
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 4))
    b = np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1, 4))
    if criterion not in (-1, 0, 1, 2):
        raise ValueError(f"criterion must be -1, 0, 1 or 2, got {criterion!r}")
    out = np.zeros((len(a), len(b)))
    _image_matrix(a, b, int(criterion), out)
    return out


@numba.njit(cache=True)
def _all_overlaps(
    gt_off, dt_off, ov_off, dc_off, dcov_off, g2d, d2d, g3d, d3d, dc2d, out2d, outbev, out3d, outdc
):  # pragma: no cover - compiled
    """Per frame, (D, G) bbox IoU, BEV IoU and 3D IoU, and (D, R) detection-over-DontCare (criterion 0)."""
    buf = np.empty((6, 64))
    for f in range(gt_off.shape[0] - 1):
        g0 = gt_off[f]
        ng = gt_off[f + 1] - g0
        d0 = dt_off[f]
        nd = dt_off[f + 1] - d0
        base = ov_off[f]
        for j in range(nd):
            dj = d0 + j
            area_d = abs(d3d[dj, 3] * d3d[dj, 4])
            vol_d = area_d * abs(d3d[dj, 5])
            for i in range(ng):
                gi = g0 + i
                k = base + j * ng + i
                out2d[k] = _image_overlap(d2d, dj, g2d, gi, -1)
                inter = rect_intersection(
                    d3d[dj, 0],
                    d3d[dj, 1],
                    d3d[dj, 3],
                    d3d[dj, 4],
                    d3d[dj, 6],
                    g3d[gi, 0],
                    g3d[gi, 1],
                    g3d[gi, 3],
                    g3d[gi, 4],
                    g3d[gi, 6],
                    d3d[dj, 0],
                    d3d[dj, 1],
                    buf,
                )
                if inter > 0.0:
                    area_g = abs(g3d[gi, 3] * g3d[gi, 4])
                    outbev[k] = inter / (area_d + area_g - inter)
                    ih = vertical_overlap(d3d[dj, 2], d3d[dj, 5], g3d[gi, 2], g3d[gi, 5])
                    if ih > 0.0:
                        inc = inter * ih
                        out3d[k] = inc / (vol_d + area_g * abs(g3d[gi, 5]) - inc)
        c0 = dc_off[f]
        nc = dc_off[f + 1] - c0
        cbase = dcov_off[f]
        for j in range(nd):
            for c in range(nc):
                outdc[cbase + j * nc + c] = _image_overlap(d2d, d0 + j, dc2d, c0 + c, 0)


# --- statistics --------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _tp_scores(gt_off, dt_off, ov_off, ov, ign_gt, ign_dt, scores, min_overlap, out):  # pragma: no cover
    """The devkit's first pass (compute_fp=False): scores of the true positives, matched by highest score."""
    n_out = 0
    max_d = 0
    for f in range(dt_off.shape[0] - 1):
        max_d = max(max_d, dt_off[f + 1] - dt_off[f])
    assigned = np.zeros(max_d, dtype=np.bool_)
    for f in range(gt_off.shape[0] - 1):
        g0 = gt_off[f]
        ng = gt_off[f + 1] - g0
        d0 = dt_off[f]
        nd = dt_off[f + 1] - d0
        base = ov_off[f]
        assigned[:nd] = False
        for i in range(ng):
            if ign_gt[g0 + i] == -1:
                continue
            det_idx = -1
            valid = _NO_DETECTION
            for j in range(nd):
                if ign_dt[d0 + j] == -1 or assigned[j]:
                    continue
                s = scores[d0 + j]
                if ov[base + j * ng + i] > min_overlap and s > valid:
                    det_idx = j
                    valid = s
            if valid == _NO_DETECTION:
                continue
            assigned[det_idx] = True
            if ign_gt[g0 + i] == 0 and ign_dt[d0 + det_idx] == 0:
                out[n_out] = scores[d0 + det_idx]
                n_out += 1
    return n_out


@numba.njit(cache=True)
def _thresholds(scores, num_gt):  # pragma: no cover - compiled
    """The devkit's get_thresholds (41 sample points): scores at which recall passes 0, 1/40, ..., 1."""
    s = np.sort(scores)[::-1]
    out = np.empty(s.shape[0])
    n = 0
    current_recall = 0.0
    for i in range(s.shape[0]):
        l_recall = (i + 1) / num_gt
        if i < s.shape[0] - 1:
            r_recall = (i + 2) / num_gt
        else:
            r_recall = l_recall
        if (r_recall - current_recall) < (current_recall - l_recall) and i < s.shape[0] - 1:
            continue
        out[n] = s[i]
        n += 1
        current_recall += 1 / (N_SAMPLE_PTS - 1.0)
    return out[:n]


@numba.njit(cache=True)
def _frame_counts(
    n_g,
    n_d,
    rel_g,
    rel_d,
    cand_off,
    cand,
    cand_ov,
    dc_hit,
    assigned,
    g0,
    d0,
    ign_gt,
    ign_dt,
    scores,
    gt_alpha,
    dt_alpha,
    compute_aos,
    thresh,
):  # pragma: no cover - compiled
    """compute_statistics_jit(compute_fp=True) of one frame at one threshold: (tp, fp, fn, similarity).

    ``cand[cand_off[ii]:cand_off[ii + 1]]`` are the detections (positions in ``rel_d``, in order) overlapping
    ground truth ``rel_g[ii]`` by more than min_overlap, with their overlaps ``cand_ov``: the only ones the
    devkit's loop can pick, visited in its order. ``dc_hit[jj]``: detection ``rel_d[jj]`` covers a DontCare
    region by more than min_overlap of its area (bbox metric only; False otherwise).
    """
    for jj in range(n_d):
        assigned[jj] = False
    tp = 0
    fp = 0
    fn = 0
    sim = 0.0
    for ii in range(n_g):
        i = g0 + rel_g[ii]
        det = -1
        valid = _NO_DETECTION
        max_overlap = 0.0
        assigned_ignored = False
        for k in range(cand_off[ii], cand_off[ii + 1]):
            jj = cand[k]
            j = d0 + rel_d[jj]
            if assigned[jj] or scores[j] < thresh:
                continue
            o = cand_ov[k]
            if (o > max_overlap or assigned_ignored) and ign_dt[j] == 0:
                max_overlap = o
                det = jj
                valid = 1.0
                assigned_ignored = False
            elif valid == _NO_DETECTION and ign_dt[j] == 1:
                det = jj
                valid = 1.0
                assigned_ignored = True
        if valid == _NO_DETECTION:
            if ign_gt[i] == 0:
                fn += 1
        elif ign_gt[i] == 1 or ign_dt[d0 + rel_d[det]] == 1:
            assigned[det] = True
        else:
            tp += 1
            if compute_aos:
                sim += (1.0 + math.cos(gt_alpha[i] - dt_alpha[d0 + rel_d[det]])) / 2.0
            assigned[det] = True
    # false positives: valid detections above the threshold left unassigned; those over a DontCare region
    # are the devkit's "nstuff", subtracted (the order of its DontCare loop cannot change the count)
    for jj in range(n_d):
        j = d0 + rel_d[jj]
        if not (assigned[jj] or ign_dt[j] == 1 or scores[j] < thresh or dc_hit[jj]):
            fp += 1
    return tp, fp, fn, sim


@numba.njit(cache=True)
def _kept_rows(ign, start, n, out):  # pragma: no cover - compiled
    """Writes to ``out`` the frame-local indices of the rows ``start .. start + n - 1`` that the devkit does not
    skip (``ign != -1``), in order; returns how many."""
    k = 0
    for i in range(n):
        if ign[start + i] != -1:
            out[k] = i
            k += 1
    return k


@numba.njit(cache=True)
def _candidates(ov, base, ng, rel_g, n_g, rel_d, n_d, min_overlap, cand_off, cand, cand_ov):  # pragma: no cover
    """For each kept ground truth, the kept detections overlapping it by more than ``min_overlap``, in order."""
    n_c = 0
    for ii in range(n_g):
        cand_off[ii] = n_c
        for jj in range(n_d):
            o = ov[base + rel_d[jj] * ng + rel_g[ii]]
            if o > min_overlap:
                cand[n_c] = jj
                cand_ov[n_c] = o
                n_c += 1
    cand_off[n_g] = n_c


@numba.njit(cache=True)
def _dontcare_hits(dcov, cbase, nc, rel_d, n_d, use_dc, min_overlap, dc_hit):  # pragma: no cover - compiled
    """``dc_hit[jj]``: kept detection jj covers a DontCare region by more than ``min_overlap`` of its area."""
    for jj in range(n_d):
        hit = False
        if use_dc:
            for c in range(nc):
                if dcov[cbase + rel_d[jj] * nc + c] > min_overlap:
                    hit = True
                    break
        dc_hit[jj] = hit


@numba.njit(cache=True)
def _scores_decreasing(scores, d0, rel_d, n_d, active):  # pragma: no cover - compiled
    # The scores of the frame's kept detections, decreasing (insertion sort: a few dozen values).
    for jj in range(n_d):
        s = scores[d0 + rel_d[jj]]
        k = jj
        while k > 0 and active[k - 1] < s:
            active[k] = active[k - 1]
            k -= 1
        active[k] = s


@numba.njit(cache=True)
def _add_frame(pr, sim_comp, t, tp, fp, fn, sim):  # pragma: no cover - compiled
    # pr[t] += (tp, fp, fn, sim), the similarity with Neumaier's compensation kept in sim_comp[t].
    pr[t, 0] += tp
    pr[t, 1] += fp
    pr[t, 2] += fn
    total = pr[t, 3]
    new = total + sim
    if abs(total) >= abs(sim):
        sim_comp[t] += (total - new) + sim
    else:
        sim_comp[t] += (sim - new) + total
    pr[t, 3] = new


@numba.njit(cache=True)
def _pr_counts(
    gt_off,
    dt_off,
    ov_off,
    ov,
    dc_off,
    dcov_off,
    dcov,
    use_dc,
    ign_gt,
    ign_dt,
    scores,
    gt_alpha,
    dt_alpha,
    compute_aos,
    min_overlap,
    thresholds,
    pr,
):  # pragma: no cover - compiled
    """The devkit's second pass (compute_fp=True) at every threshold: pr[t] += (tp, fp, fn, similarity).

    Only the frame's rows that the devkit does not skip (ignored != -1) are visited, in their order, so the
    matching is the devkit's exactly. ``thresholds`` must decrease (get_thresholds' order). The similarity
    sum is compensated (Neumaier): independent of the order of the frames.
    """
    nt = thresholds.shape[0]
    max_g = 0
    max_d = 0
    for f in range(gt_off.shape[0] - 1):
        max_g = max(max_g, gt_off[f + 1] - gt_off[f])
        max_d = max(max_d, dt_off[f + 1] - dt_off[f])
    rel_g = np.empty(max_g, dtype=np.int64)
    rel_d = np.empty(max_d, dtype=np.int64)
    cand_off = np.empty(max_g + 1, dtype=np.int64)
    cand = np.empty(max_g * max_d, dtype=np.int64)
    cand_ov = np.empty(max_g * max_d)
    dc_hit = np.zeros(max_d, dtype=np.bool_)
    active = np.empty(max_d)
    assigned = np.zeros(max_d, dtype=np.bool_)
    sim_comp = np.zeros(nt)
    for f in range(gt_off.shape[0] - 1):
        g0 = gt_off[f]
        ng = gt_off[f + 1] - g0
        d0 = dt_off[f]
        nd = dt_off[f + 1] - d0
        n_g = _kept_rows(ign_gt, g0, ng, rel_g)
        n_d = _kept_rows(ign_dt, d0, nd, rel_d)
        if n_g == 0 and n_d == 0:
            continue
        _candidates(ov, ov_off[f], ng, rel_g, n_g, rel_d, n_d, min_overlap, cand_off, cand, cand_ov)
        nc = dc_off[f + 1] - dc_off[f]
        _dontcare_hits(dcov, dcov_off[f], nc, rel_d, n_d, use_dc, min_overlap, dc_hit)
        _scores_decreasing(scores, d0, rel_d, n_d, active)
        n_active = 0
        prev_active = -1
        tp = 0
        fp = 0
        fn = 0
        sim = 0.0
        for t in range(nt):
            thresh = thresholds[t]
            while n_active < n_d and active[n_active] >= thresh:
                n_active += 1
            # Thresholds decrease, so the detections at or above them only grow: the same count means the
            # same set, hence the same matching as at the previous threshold.
            if n_active != prev_active:
                prev_active = n_active
                tp, fp, fn, sim = _frame_counts(
                    n_g,
                    n_d,
                    rel_g,
                    rel_d,
                    cand_off,
                    cand,
                    cand_ov,
                    dc_hit,
                    assigned,
                    g0,
                    d0,
                    ign_gt,
                    ign_dt,
                    scores,
                    gt_alpha,
                    dt_alpha,
                    compute_aos,
                    thresh,
                )
            _add_frame(pr, sim_comp, t, tp, fp, fn, sim)
    for t in range(nt):
        pr[t, 3] += sim_comp[t]


# --- evaluation --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KittiCurves:
    """The devkit's curves, sampled at its 41 score thresholds.

    Attributes
    ----------
    classes : tuple of str
        Evaluated classes, in order.
    min_overlaps : (2, 3, C) float64
        [overlap set (strict, loose), metric (bbox, bev, 3d), class].
    precision, recall, thresholds : dict metric -> (C, 3, 2, 41) float64
        [class, difficulty (easy, moderate, hard), overlap set, slot]. Slot i holds the values at the i-th
        threshold (the score at which recall passes about i/40), with the maximum to the right taken as the
        devkit does (for recall too, as its eval_class returns it); slots past the last threshold hold 0
        (thresholds: NaN).
    measured_recall : dict metric -> (C, 3, 2, 41) float64
        The recall at each threshold, tp / (tp + fn), before the maximum to the right.
    orientation : (C, 3, 2, 41) float64 or None
        The AOS curve (bbox matching), None without detection alphas.
    num_valid_gt : (C, 3) int64
        Ground-truth boxes that count (not ignored) per class and difficulty.
    """

    classes: tuple[str, ...]
    min_overlaps: np.ndarray
    precision: dict[str, np.ndarray]
    recall: dict[str, np.ndarray]
    measured_recall: dict[str, np.ndarray]
    thresholds: dict[str, np.ndarray]
    orientation: np.ndarray | None
    num_valid_gt: np.ndarray

    def curve(self, cls: str, overlap_set: str = "strict", metric: str = "3d") -> dict[str, np.ndarray]:
        """One curve set for plots.

        Returns
        -------
        dict with ``recall_positions`` (41,) the devkit's nominal recall of each slot, i/40 (what its plots
        put on the x axis); ``recall`` and ``precision`` (3, 41) by difficulty (easy, moderate, hard), the
        measured recall (:attr:`measured_recall`) and the precision (maximum to the right) at each slot;
        ``thresholds`` (3, 41) the scores; ``num_slots`` (3,) how many slots hold a threshold; ``min_overlap``.
        ``metric`` may also be ``"aos"``: ``precision`` is then the orientation similarity curve.
        """
        c = self.classes.index(cls)
        k = OVERLAP_SETS.index(overlap_set)
        m = "bbox" if metric == "aos" else metric
        if metric == "aos" and self.orientation is None:
            raise ValueError("AOS was not computed: the detections have no alpha")
        prec = self.orientation if metric == "aos" else self.precision[m]
        return {
            "recall_positions": np.arange(N_SAMPLE_PTS) / (N_SAMPLE_PTS - 1.0),
            "recall": self.measured_recall[m][c, :, k].copy(),
            "precision": prec[c, :, k].copy(),
            "thresholds": self.thresholds[m][c, :, k].copy(),
            "num_slots": np.count_nonzero(np.isfinite(self.thresholds[m][c, :, k]), axis=-1),
            "min_overlap": float(self.min_overlaps[k, METRICS.index(m), c]),
        }


def _resolve_classes(classes: Sequence[str], min_overlaps: Mapping | None) -> tuple[list[str], np.ndarray]:
    table = {k.lower(): (k, v) for k, v in MIN_OVERLAPS.items()}
    for k, v in (min_overlaps or {}).items():
        table[k.lower()] = (table.get(k.lower(), (k, None))[0], v)
    if isinstance(classes, str):
        classes = (classes,)
    names, arr = [], []
    for cls in classes:
        key = str(cls).lower()
        if key == "dontcare" or key not in table:
            raise ValueError(
                f"unknown KITTI class {cls!r}: known {sorted(v[0] for v in table.values())} "
                "(give min_overlaps for another)"
            )
        name, ov = table[key]
        ov = np.asarray(ov, dtype=np.float64)
        if ov.shape != (2, 3) or not np.all((ov >= 0) & (ov <= 1)):
            raise ValueError(
                f"min_overlaps of {name} must be ((bbox, bev, 3d) strict, (bbox, bev, 3d) loose) "
                f"in [0, 1], got {ov.tolist()}"
            )
        if name in names:
            raise ValueError(f"class {name} is listed twice")
        names.append(name)
        arr.append(ov)
    mo = np.stack(arr, axis=-1) if arr else np.zeros((2, 3, 0))
    return names, mo


def _max_to_right(x: np.ndarray, n: int) -> None:
    if n:
        x[:n] = np.maximum.accumulate(x[:n][::-1])[::-1]


def _safe_div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros_like(a, dtype=np.float64)
    np.divide(a, b, out=out, where=b > 0)
    return out


def _overlaps(p: _Packed) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, np.ndarray]:
    # Every frame's (D, G) overlaps by metric and (D, R) detection-over-DontCare, flat, with their offsets.
    g_n = np.diff(p.gt_off)
    d_n = np.diff(p.dt_off)
    c_n = np.diff(p.dc_off)
    ov_off = _offsets((g_n * d_n).tolist())
    dcov_off = _offsets((c_n * d_n).tolist())
    ov = {m: np.zeros(ov_off[-1]) for m in METRICS}
    dcov = np.zeros(dcov_off[-1])
    _all_overlaps(
        p.gt_off,
        p.dt_off,
        ov_off,
        p.dc_off,
        dcov_off,
        p.gt_box2d,
        p.dt_box2d,
        p.gt_box3d,
        p.dt_box3d,
        p.dc_box2d,
        ov["bbox"],
        ov["bev"],
        ov["3d"],
        dcov,
    )
    return ov_off, ov, dcov_off, dcov


def _ignore_flags(
    p: _Packed, cls_code: int, nb_code: int, d: int, g_height: np.ndarray, d_height: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    # clean_data for one class and difficulty: 0 counts, 1 ignored (neither TP nor FN), -1 another class (skipped)
    g_valid = np.where(p.gt_code == cls_code, 1, np.where(p.gt_code == nb_code, 0, -1))
    ignore = (p.gt_occ > MAX_OCCLUSION[d]) | (p.gt_trunc > MAX_TRUNCATION[d]) | (g_height <= MIN_HEIGHT[d])
    ign_gt = np.where((g_valid == 1) & ~ignore, 0, np.where((g_valid == 0) | (g_valid == 1), 1, -1))
    ign_dt = np.where(d_height < MIN_HEIGHT[d], 1, np.where(p.dt_code == cls_code, 0, -1))
    return ign_gt.astype(np.int8), ign_dt.astype(np.int8)


def _statistics(
    p: _Packed,
    overlaps: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    use_dc: bool,
    ign: tuple[np.ndarray, np.ndarray],
    n_valid: int,
    dt_alpha: np.ndarray,
    aos: bool,
    min_ov: float,
    tp_buf: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The devkit's two passes for one class, difficulty, metric and overlap: its thresholds (T,) and
    ``pr`` (T, 4) (tp, fp, fn, similarity) at each; ``overlaps`` are (ov_off, ov of the metric, dcov_off, dcov)."""
    ov_off, ov, dcov_off, dcov = overlaps
    ign_gt, ign_dt = ign
    n_tp = _tp_scores(p.gt_off, p.dt_off, ov_off, ov, ign_gt, ign_dt, p.dt_score, min_ov, tp_buf)
    th = _thresholds(tp_buf[:n_tp].copy(), n_valid) if n_tp else np.zeros(0)
    th = th[:N_SAMPLE_PTS]  # cannot exceed 41 (the port would fail on an index past 40)
    pr = np.zeros((len(th), 4))
    if len(th):
        _pr_counts(
            p.gt_off,
            p.dt_off,
            ov_off,
            ov,
            p.dc_off,
            dcov_off,
            dcov,
            use_dc,
            ign_gt,
            ign_dt,
            p.dt_score,
            p.gt_alpha,
            dt_alpha,
            aos,
            min_ov,
            th,
            pr,
        )
    return th, pr


def _store_curve(
    curves: dict[str, dict[str, np.ndarray]],
    orientation: np.ndarray | None,
    m: str,
    at: tuple[int, int, int],
    th: np.ndarray,
    pr: np.ndarray,
) -> None:
    # Writes one curve (class, difficulty, overlap set ``at``) of metric m: recall and precision with the
    # maximum to the right, the measured recall, the thresholds, and the AOS curve when ``orientation`` is given.
    n = len(th)
    tp, fp, fn = pr[:, 0], pr[:, 1], pr[:, 2]
    rec = curves["recall"][m][at]
    prec = curves["precision"][m][at]
    rec[:n] = _safe_div(tp, tp + fn)
    curves["measured"][m][at][:n] = rec[:n]
    prec[:n] = _safe_div(tp, tp + fp)
    _max_to_right(rec, n)
    _max_to_right(prec, n)
    curves["thresholds"][m][at][:n] = th
    if orientation is not None:
        o = orientation[at]
        o[:n] = _safe_div(pr[:, 3], tp + fp)
        _max_to_right(o, n)


def kitti_pr_curves(
    gt: Sequence[Mapping],
    dt: Sequence[Mapping],
    classes: Sequence[str] = DEFAULT_CLASSES,
    min_overlaps: Mapping[str, Sequence[Sequence[float]]] | None = None,
    timings: dict[str, float] | None = None,
) -> KittiCurves:
    """Precision, recall and AOS curves of the devkit (``eval_class`` for bbox, bev and 3d).

    Parameters
    ----------
    gt, dt : sequences of per-frame dicts, the same frames in the same order (keys: the module docstring).
    classes : class names to evaluate (case-insensitive; result keys use :data:`MIN_OVERLAPS`' spelling).
    min_overlaps : optional {class: ((bbox, bev, 3d) strict, (bbox, bev, 3d) loose)}, overriding or adding to
        :data:`MIN_OVERLAPS`.
    timings : optional dict, filled with the seconds spent in "pack", "iou", "statistics" and "curves".

    Returns
    -------
    :class:`KittiCurves`.
    """
    t0 = time.perf_counter()
    names, mo = _resolve_classes(classes, min_overlaps)
    p = _pack(gt, dt)
    t1 = time.perf_counter()
    ov_off, ov, dcov_off, dcov = _overlaps(p)
    t2 = time.perf_counter()

    n_c = len(names)
    shape = (n_c, 3, 2, N_SAMPLE_PTS)
    curves = {
        "precision": {m: np.zeros(shape) for m in METRICS},
        "recall": {m: np.zeros(shape) for m in METRICS},
        "measured": {m: np.zeros(shape) for m in METRICS},
        "thresholds": {m: np.full(shape, np.nan) for m in METRICS},
    }
    compute_aos = p.dt_alpha is not None
    orientation = np.zeros(shape) if compute_aos else None
    dt_alpha = p.dt_alpha if compute_aos else np.zeros(len(p.dt_score))
    num_valid = np.zeros((n_c, 3), dtype=np.int64)
    code = {s: i for i, s in enumerate(p.lower_names)}
    g_height = p.gt_box2d[:, 3] - p.gt_box2d[:, 1]
    d_height = np.abs(p.dt_box2d[:, 3] - p.dt_box2d[:, 1])
    tp_buf = np.empty(len(p.gt_code))
    t_stats = 0.0
    for c, name in enumerate(names):
        key = name.lower()
        cls_code = code.get(key, -1)
        nb_code = code.get(_NEIGHBOURS.get(key, ""), -2)
        for d in range(3):
            ign = _ignore_flags(p, cls_code, nb_code, d, g_height, d_height)
            n_valid = int(np.count_nonzero(ign[0] == 0))
            num_valid[c, d] = n_valid
            for m_i, m in enumerate(METRICS):
                aos_here = compute_aos and m == "bbox"
                for k in range(2):
                    ts = time.perf_counter()
                    overlaps = (ov_off, ov[m], dcov_off, dcov)
                    min_ov = float(mo[k, m_i, c])
                    th, pr = _statistics(p, overlaps, m == "bbox", ign, n_valid, dt_alpha, aos_here, min_ov, tp_buf)
                    t_stats += time.perf_counter() - ts
                    _store_curve(curves, orientation if aos_here else None, m, (c, d, k), th, pr)
    t3 = time.perf_counter()
    if timings is not None:
        n_f = len(p.gt_off) - 1
        timings.update(pack=t1 - t0, iou=t2 - t1, statistics=t_stats, curves=(t3 - t2) - t_stats, frames=float(n_f))
    return KittiCurves(
        tuple(names),
        mo,
        curves["precision"],
        curves["recall"],
        curves["measured"],
        curves["thresholds"],
        orientation,
        num_valid,
    )


def _ap_r11(prec: np.ndarray) -> float:
    s = 0.0
    for i in range(0, N_SAMPLE_PTS, 4):  # slots 0, 4, ..., 40: the port's get_mAP, in its order
        s = s + prec[i]
    return float(s / 11 * 100)


def _ap_r40(prec: np.ndarray) -> float:
    s = 0.0
    for i in range(1, N_SAMPLE_PTS):  # slots 1..40: the port's get_mAP_R40
        s = s + prec[i]
    return float(s / 40 * 100)


def highest_ap(num_gt: int) -> tuple[float, float]:
    """The highest AP_R40 and AP_R11 (percent) a class can reach with ``num_gt`` valid ground-truth boxes.

    The devkit's get_thresholds picks one score threshold per true positive, at most 41, and precision slot i
    belongs to the i-th threshold: with n < 41 boxes only slots 0 .. n-1 can hold a precision, the rest are
    0, so AP_R40 (slots 1..40) is at most (n - 1) / 40 and AP_R11 (slots 0, 4, .., 40) at most ceil(n / 4) / 11.
    Computed here by the rule itself on a perfect detection (n true positives, no false positive: precision 1
    at each threshold), with the sums the AP uses; a run of fewer true positives has fewer thresholds.

    Returns
    -------
    (AP_R40, AP_R11), Python floats; (100.0, 100.0) from 41 boxes on, (0.0, 0.0) for none.
    """
    n = int(num_gt)
    if n < 0:
        raise ValueError(f"num_gt must be >= 0, got {n}")
    slots = len(_thresholds(np.arange(n, 0, -1, dtype=np.float64), n)[:N_SAMPLE_PTS]) if n else 0
    precision = np.zeros(N_SAMPLE_PTS)
    precision[:slots] = 1.0
    return _ap_r40(precision), _ap_r11(precision)


def kitti_ap(curves: KittiCurves) -> dict:
    """AP_R40 and AP_R11 (percent) from :func:`kitti_pr_curves`, nested as the issue's JSON.

    Returns
    -------
    ``{class: {"num_gt": [easy, moderate, hard], "strict" | "loose": {"bbox" | "bev" | "3d" | "aos":
    {"AP_R40": [easy, moderate, hard], "AP_R11": [easy, moderate, hard]}}}}``, Python floats; ``num_gt`` the
    valid (not ignored) ground-truth boxes per difficulty, ints (:func:`highest_ap` of each is the AP it can
    reach); AOS lists hold None when it was not computed.
    """
    out: dict = {}
    for c, name in enumerate(curves.classes):
        out[name] = {"num_gt": [int(v) for v in curves.num_valid_gt[c]]}
        for k, s in enumerate(OVERLAP_SETS):
            entry = {}
            for m in METRICS:
                prec = curves.precision[m][c, :, k]
                entry[m] = {
                    "AP_R40": [_ap_r40(prec[d]) for d in range(3)],
                    "AP_R11": [_ap_r11(prec[d]) for d in range(3)],
                }
            if curves.orientation is None:
                entry["aos"] = {"AP_R40": [None] * 3, "AP_R11": [None] * 3}
            else:
                o = curves.orientation[c, :, k]
                entry["aos"] = {
                    "AP_R40": [_ap_r40(o[d]) for d in range(3)],
                    "AP_R11": [_ap_r11(o[d]) for d in range(3)],
                }
            out[name][s] = entry
    return out


def kitti_evaluate(
    gt: Sequence[Mapping],
    dt: Sequence[Mapping],
    classes: Sequence[str] = DEFAULT_CLASSES,
    min_overlaps: Mapping[str, Sequence[Sequence[float]]] | None = None,
) -> dict:
    """The KITTI 3D object evaluation: AP_R40 / AP_R11 of bbox, BEV, 3D and AOS, in percent.

    Parameters
    ----------
    gt, dt : sequences of per-frame dicts (module docstring), the same frames in the same order.
    classes : classes to evaluate; default Car, Pedestrian, Cyclist (also Van, Person_sitting, Truck, Tram).
    min_overlaps : optional overrides of :data:`MIN_OVERLAPS`.

    Returns
    -------
    dict, as :func:`kitti_ap`: ``result["Car"]["strict"]["3d"]["AP_R40"][1]`` is Car 3D AP_R40 at IoU 0.7,
    moderate.
    """
    return kitti_ap(kitti_pr_curves(gt, dt, classes, min_overlaps))


def format_kitti(result: Mapping, min_overlaps: Mapping[str, Sequence[Sequence[float]]] | None = None) -> str:
    """Print a :func:`kitti_evaluate` result as the devkit port does.

    Per class and overlap set: ``Car AP_R11@0.70, 0.70, 0.70:`` then ``bbox AP:...``, ``bev  AP:...``,
    ``3d   AP:...`` (4 decimals) and ``aos  AP:...`` (2 decimals; absent without AOS), then the same block for
    ``AP_R40``. The port titles the R11 block ``AP@``; it is named ``AP_R11@`` here so that the two are not
    confused. ``min_overlaps`` gives the thresholds of classes evaluated with overrides. A result with
    ``num_gt`` gets, after each class, a note on every difficulty with fewer than 41 valid ground-truth boxes
    and the highest AP it can reach (:func:`highest_ap`).
    """
    table = {k.lower(): v for k, v in MIN_OVERLAPS.items()}
    table.update({k.lower(): v for k, v in (min_overlaps or {}).items()})
    lines = []
    for cls, sets in result.items():
        ov = table.get(cls.lower())
        for k, s in enumerate(OVERLAP_SETS):
            if s not in sets:
                continue
            r = sets[s]
            head = ", ".join(f"{v:.2f}" for v in ov[k]) if ov is not None else s
            for ap in ("AP_R11", "AP_R40"):
                lines.append(f"{cls} {ap}@{head}:")
                for m, label in (("bbox", "bbox"), ("bev", "bev "), ("3d", "3d  ")):
                    lines.append(f"{label} AP:" + ", ".join(f"{v:.4f}" for v in r[m][ap]))
                aos = r.get("aos", {}).get(ap)
                if aos is not None and all(v is not None for v in aos):
                    lines.append("aos  AP:" + ", ".join(f"{v:.2f}" for v in aos))
        lines.extend(_few_boxes_note(cls, sets.get("num_gt")))
    return "\n".join(lines) + "\n"


def _few_boxes_note(cls: str, num_gt: Sequence[int] | None) -> list[str]:
    """The lines that say which difficulties of a class cannot reach AP 100, and what they can reach."""
    few = [(d, int(n)) for d, n in zip(DIFFICULTIES, num_gt or (), strict=True) if int(n) < N_SAMPLE_PTS]
    if not few:
        return []
    lines = [
        f"note: {cls} has fewer than {N_SAMPLE_PTS} valid ground-truth boxes here (the devkit's {N_SAMPLE_PTS} "
        "sampled thresholds keep its AP below 100):"
    ]
    for d, n in few:
        r40, r11 = highest_ap(n)
        if n == 0:
            lines.append(f"  {d}: no box, AP 0 whatever the predictions")
        else:
            lines.append(f"  {d}: {n} box{'es' if n > 1 else ''}, AP_R40 at most {r40:.2f}, AP_R11 at most {r11:.2f}")
    return lines


# --- helpers for detections that lack 2D boxes or alpha ----------------------------------------------------

_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


def project_boxes_2d(
    boxes_3d: np.ndarray, K: np.ndarray, cam_to_frame: np.ndarray, image_size: Sequence[int], near: float = 0.1
) -> np.ndarray:
    """2D boxes of 3D boxes: the bounds of their projected outline, clipped to the image.

    Parameters
    ----------
    boxes_3d : (M, 7) float
        Sample-frame boxes (x, y, z, l, w, h, yaw), metres / radians.
    K : (3, 3) float
        Intrinsics of the image.
    cam_to_frame : (4, 4) float
        Image camera (OpenCV axes) -> sample frame.
    image_size : (H, W)
        Image size, pixels.
    near : float
        The box is cut by the plane z_cam = near (metres) first, so that parts behind the camera do not fold
        over; a box entirely behind it gets a zero-size box at the origin (below any minimum height: the
        devkit ignores it).

    Returns
    -------
    (M, 4) float64, x1, y1, x2, y2 in pixels, clipped to [0, W-1] x [0, H-1] (pixel centres on integers).
    """
    b = check_boxes(boxes_3d)
    K = check_intrinsics(K)
    h, w = check_image_size(image_size)
    if len(b) == 0:
        return np.zeros((0, 4))
    corners = transform_points(invert(cam_to_frame), box_corners(b).reshape(-1, 3)).reshape(-1, 8, 3)
    pa = corners[:, _EDGES[:, 0]]  # (M, 12, 3)
    pb = corners[:, _EDGES[:, 1]]
    za, zb = pa[..., 2], pb[..., 2]
    crosses = (za - near) * (zb - near) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crosses, (near - za) / (zb - za), 0.0)
    cut = pa + t[..., None] * (pb - pa)
    pts = np.concatenate([corners, cut], axis=1)  # (M, 20, 3)
    keep = np.concatenate([corners[..., 2] >= near, crosses], axis=1)
    z = np.where(keep, pts[..., 2], 1.0)
    u = (K[0, 0] * pts[..., 0] + K[0, 1] * pts[..., 1]) / z + K[0, 2]
    v = K[1, 1] * pts[..., 1] / z + K[1, 2]
    out = np.zeros((len(b), 4))
    any_kept = keep.any(axis=1)
    inf = np.inf
    out[:, 0] = np.where(keep, u, inf).min(axis=1)
    out[:, 1] = np.where(keep, v, inf).min(axis=1)
    out[:, 2] = np.where(keep, u, -inf).max(axis=1)
    out[:, 3] = np.where(keep, v, -inf).max(axis=1)
    out[~any_kept] = 0.0
    out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, w - 1.0)
    out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, h - 1.0)
    return out


def observation_angle(boxes_3d: np.ndarray, rect_to_frame: np.ndarray) -> np.ndarray:
    """KITTI's alpha of sample-frame boxes: ``rotation_y - atan2(x, z)`` of the box in the camera.

    Parameters
    ----------
    boxes_3d : (M, 7) float
        Sample-frame boxes.
    rect_to_frame : (4, 4) float
        The camera whose viewing ray defines alpha -> sample frame (KITTI: the rectified reference camera,
        where label_2's locations live, ``KittiFrame.rect_to_frame``).

    Returns
    -------
    (M,) float64, radians in [-pi, pi).
    """
    loc, _, ry = boxes_to_kitti(boxes_3d, rect_to_frame)
    return wrap_angle(ry - np.arctan2(loc[:, 0], loc[:, 2]))
