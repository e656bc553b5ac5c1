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
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

__all__ = [
    "TYPE_IDS",
    "TYPE_NAMES",
    "RANGE_NAMES",
    "WAYMO_IOU",
    "WAYMO_IOU_05",
    "WaymoFrame",
    "box3d_iou",
    "detection_levels",
    "evaluate_waymo",
    "evaluate_waymo_arrays",
    "format_waymo",
    "heading_accuracy",
    "match_hungarian",
    "mean_average_precision",
    "score_cutoffs",
]

#: Waymo's label.proto object types (TYPE_UNKNOWN = 0 is never scored).
TYPE_IDS: dict[str, int] = {"VEHICLE": 1, "PEDESTRIAN": 2, "SIGN": 3, "CYCLIST": 4}
TYPE_NAMES: dict[int, str] = {v: k for k, v in TYPE_IDS.items()}
#: The types reported by default, in the order of Waymo's tables.
REPORTED_TYPES: tuple[str, ...] = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
RANGE_NAMES: tuple[str, ...] = ("0-30", "30-50", "50+")
#: The official IoU thresholds by type, and the uniform 0.5 of the papers' second column.
WAYMO_IOU: dict[str, float] = {"VEHICLE": 0.7, "PEDESTRIAN": 0.5, "CYCLIST": 0.5, "SIGN": 0.5}
WAYMO_IOU_05: dict[str, float] = {"VEHICLE": 0.5, "PEDESTRIAN": 0.5, "CYCLIST": 0.5, "SIGN": 0.5}

_NUM_TYPES = 4
_NUM_SHARDS = _NUM_TYPES + 3 * _NUM_TYPES  # OBJECT_TYPE shards, then RANGE shards (3 per type)
_LEVEL2_MAX_POINTS = 5  # kDetectionLevel2NumPointsThreshold
_MAX_IOU = 1000000  # kMaxIoU: IoU is quantized to integers for the Hungarian matcher
_MIN_BOX_DIM = 1e-2
_MAX_BOX_DIM = 1e6


def score_cutoffs() -> np.ndarray:
    """The default configuration's score cutoffs.

    Returns
    -------
    np.ndarray
        (101,) float32: ``float32(i * 0.01)`` for i in 0..99, then 1.0, as the official config appends them.
    """
    return np.array([i * 0.01 for i in range(100)] + [1.0], dtype=np.float32)


# --------------------------------------------------------------------------------------------------------------
# Geometry: exact rotated-box intersection (numba)
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _corners(cx, cy, length, width, heading, xs, ys):
    # Counter-clockwise corners of the BEV rectangle.
    c = math.cos(heading)
    s = math.sin(heading)
    hl = 0.5 * length
    hw = 0.5 * width
    dx = (hl * c, -hl * c, -hl * c, hl * c)
    dy = (hl * s, -hl * s, -hl * s, hl * s)
    ex = (-hw * s, -hw * s, hw * s, hw * s)
    ey = (hw * c, hw * c, -hw * c, -hw * c)
    for k in range(4):
        xs[k] = cx + dx[k] + ex[k]
        ys[k] = cy + dy[k] + ey[k]


@numba.njit(cache=True)
def _clip(px, py, n, ax, ay, bx, by, ox, oy):
    # Sutherland-Hodgman: keep the part of polygon (px, py)[:n] left of the directed line a -> b.
    m = 0
    ux = bx - ax
    uy = by - ay
    prev = n - 1
    dp = ux * (py[prev] - ay) - uy * (px[prev] - ax)
    for i in range(n):
        dc = ux * (py[i] - ay) - uy * (px[i] - ax)
        if dc >= 0.0:
            if dp < 0.0:
                t = dp / (dp - dc)
                ox[m] = px[prev] + t * (px[i] - px[prev])
                oy[m] = py[prev] + t * (py[i] - py[prev])
                m += 1
            ox[m] = px[i]
            oy[m] = py[i]
            m += 1
        elif dp >= 0.0:
            t = dp / (dp - dc)
            ox[m] = px[prev] + t * (px[i] - px[prev])
            oy[m] = py[prev] + t * (py[i] - py[prev])
            m += 1
        prev = i
        dp = dc
    return m


@numba.njit(cache=True)
def _bev_intersection(b1, b2):
    """Exact intersection area (m^2) of the BEV rectangles of two (x, y, z, l, w, h, heading) boxes."""
    # Rectangles whose circumscribed circles are apart cannot meet: most pairs of a frame stop here.
    dx = b1[0] - b2[0]
    dy = b1[1] - b2[1]
    r = 0.5 * (math.sqrt(b1[3] * b1[3] + b1[4] * b1[4]) + math.sqrt(b2[3] * b2[3] + b2[4] * b2[4]))
    if dx * dx + dy * dy > r * r:
        return 0.0
    ax = np.empty(16)
    ay = np.empty(16)
    bx = np.empty(16)
    by = np.empty(16)
    qx = np.empty(4)
    qy = np.empty(4)
    _corners(b1[0], b1[1], b1[3], b1[4], b1[6], ax, ay)
    _corners(b2[0], b2[1], b2[3], b2[4], b2[6], qx, qy)
    n = 4
    for k in range(4):
        kn = (k + 1) % 4
        if k % 2 == 0:
            n = _clip(ax, ay, n, qx[k], qy[k], qx[kn], qy[kn], bx, by)
        else:
            n = _clip(bx, by, n, qx[k], qy[k], qx[kn], qy[kn], ax, ay)
        if n == 0:
            return 0.0
    # After 4 clips the polygon is back in (ax, ay).
    area = 0.0
    for i in range(n):
        j = (i + 1) % n
        area += ax[i] * ay[j] - ax[j] * ay[i]
    return max(0.5 * area, 0.0)


@numba.njit(cache=True)
def _iou3d(b1, b2):
    # iou.cc ComputeIoU(TYPE_3D), in double.
    for k in (3, 4, 5):
        if b1[k] >= _MAX_BOX_DIM or b2[k] >= _MAX_BOX_DIM:
            return 0.0
        if b1[k] <= _MIN_BOX_DIM or b2[k] <= _MIN_BOX_DIM:
            return 0.0
    zmin = max(b1[2] - b1[5] * 0.5, b2[2] - b2[5] * 0.5)
    zmax = min(b1[2] + b1[5] * 0.5, b2[2] + b2[5] * 0.5)
    if zmin > zmax:
        return 0.0
    inter = _bev_intersection(b1, b2) * (zmax - zmin)
    union = b1[3] * b1[4] * b1[5] + b2[3] * b2[4] * b2[5] - inter
    if union <= 1e-6:
        return 0.0
    return max(min(inter / union, 1.0), 0.0)


@numba.njit(cache=True)
def _iou_matrix(a, b):
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i, j] = _iou3d(a[i], b[j])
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


# --------------------------------------------------------------------------------------------------------------
# Heading accuracy, quantized IoU (float32 like the op)
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _normalize_angle(rad):
    # metrics_utils.cc NormalizeAngle: wrap to [-pi, pi) with its PositiveModulo.
    y = 2.0 * math.pi
    x = rad + math.pi
    t = math.trunc(x * (1.0 / y))
    mod = x - t * y
    if mod < 0.0:
        shifted = y + mod
        mod = 0.0 if shifted >= y else shifted
    return mod - math.pi


@numba.njit(cache=True)
def _heading_accuracy32(h_pd, h_gt):
    a = np.float32(_normalize_angle(h_pd))
    b = np.float32(_normalize_angle(h_gt))
    d = np.float32(abs(np.float32(a - b)))
    dd = np.float64(d)
    if dd > math.pi:
        dd = np.float64(np.float32(2.0 * math.pi - dd))
    return np.float32(min(1.0, max(0.0, 1.0 - dd / math.pi)))


@numba.njit(cache=True)
def _heading_accuracy_vec(h_pd, h_gt):
    out = np.empty(h_pd.shape[0], dtype=np.float32)
    for i in range(h_pd.shape[0]):
        out[i] = _heading_accuracy32(h_pd[i], h_gt[i])
    return out


def heading_accuracy(pred_heading: np.ndarray, gt_heading: np.ndarray) -> np.ndarray:
    """APH's weight of a true positive: ``1 - min(|dh|, 2 pi - |dh|) / pi``.

    Parameters
    ----------
    pred_heading, gt_heading : np.ndarray
        (N,) headings in radians (any range; both are wrapped to [-pi, pi) first).

    Returns
    -------
    np.ndarray
        (N,) float32 in [0, 1]: 1 for the same heading, 0 for opposite headings.
    """
    p = np.ascontiguousarray(pred_heading, dtype=np.float64).ravel()
    g = np.ascontiguousarray(gt_heading, dtype=np.float64).ravel()
    return _heading_accuracy_vec(p, g)


@numba.njit(cache=True)
def _quantize(iou32):
    # Matcher::QuantizedIoU: std::round(float iou * kMaxIoU) with the product in float32.
    prod = np.float64(np.float32(iou32 * np.float32(_MAX_IOU)))
    return np.int64(math.floor(prod + 0.5))


# --------------------------------------------------------------------------------------------------------------
# Hungarian matching, one prediction (row) at a time
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _hungarian_add_row(cost, i, u, v, p, way, minv, used):
    """Adds row i (1-based) to a min-cost assignment of rows 1..i-1 kept in (u, v, p): successive shortest paths.

    ``cost`` is (rows + 1, m + 1) int64 with 1-based rows and columns; ``p[j]`` is the row of column j (0 free).
    After the call the assignment of rows 1..i is of minimum cost among all assignments of those rows, which is
    what lets one pass over the predictions in decreasing score give the optimal matching at every score cutoff.
    """
    m = p.shape[0] - 1
    big = np.int64(1) << 60
    p[0] = i
    j0 = 0
    for j in range(m + 1):
        minv[j] = big
        used[j] = False
    while True:
        used[j0] = True
        i0 = p[j0]
        delta = big
        j1 = 0
        for j in range(1, m + 1):
            if not used[j]:
                cur = cost[i0, j] - u[i0] - v[j]
                if cur < minv[j]:
                    minv[j] = cur
                    way[j] = j0
                if minv[j] < delta:
                    delta = minv[j]
                    j1 = j
        for j in range(m + 1):
            if used[j]:
                u[p[j]] += delta
                v[j] -= delta
            else:
                minv[j] -= delta
        j0 = j1
        if p[j0] == 0:
            break
    while True:
        j1 = way[j0]
        p[j0] = p[j1]
        j0 = j1
        if j0 == 0:
            break


@numba.njit(cache=True)
def _match_weights(weights):
    # Maximum-weight matching of a (R, G) int64 weight matrix (0 = no edge): rows may stay unmatched.
    r, g = weights.shape
    m = g + r  # one zero-cost dummy column per row: "unmatched"
    cost = np.zeros((r + 1, m + 1), dtype=np.int64)
    k = min(r, g)
    scale = k * (r * (g + 1) + g) + 1  # ties: earlier row, then earlier column (as in _measure_shard)
    for i in range(r):
        for j in range(g):
            if weights[i, j] > 0:
                cost[i + 1, j + 1] = -(weights[i, j] * scale + (r - i) * (g + 1) + (g - j))
    u = np.zeros(r + 1, dtype=np.int64)
    v = np.zeros(m + 1, dtype=np.int64)
    p = np.zeros(m + 1, dtype=np.int64)
    way = np.zeros(m + 1, dtype=np.int64)
    minv = np.zeros(m + 1, dtype=np.int64)
    used = np.zeros(m + 1, dtype=np.bool_)
    for i in range(1, r + 1):
        _hungarian_add_row(cost, i, u, v, p, way, minv, used)
    out = np.full(r, -1, dtype=np.int64)
    for j in range(1, g + 1):
        if p[j] != 0 and cost[p[j], j] < 0:
            out[p[j] - 1] = j - 1
    return out


def match_hungarian(iou: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The official matcher: maximise the sum of quantized IoUs over pairs whose IoU reaches ``threshold``.

    Ties go to the earlier prediction, then to the earlier ground truth (see the module's notes).

    Parameters
    ----------
    iou : np.ndarray
        (P, G) IoU of predictions (rows) and ground truth (columns), in [0, 1].
    threshold : float
        The IoU a pair needs to be matched (compared in float32, as the op does).

    Returns
    -------
    tuple of np.ndarray
        ``pred_match`` (P,) int64, the matched ground truth index or -1, and ``gt_match`` (G,) int64, the
        matched prediction index or -1.
    """
    iou32 = np.asarray(iou, dtype=np.float32).reshape(np.shape(iou)[0] if np.ndim(iou) else 0, -1)
    thr = np.float32(threshold)
    q = np.floor(np.float32(iou32 * np.float32(_MAX_IOU)).astype(np.float64) + 0.5).astype(np.int64)
    w = np.where(iou32 >= thr, q, 0).astype(np.int64)
    pred_match = _match_weights(np.ascontiguousarray(w))
    gt_match = np.full(iou32.shape[1], -1, dtype=np.int64)
    for i, j in enumerate(pred_match):
        if j >= 0:
            gt_match[j] = i
    return pred_match, gt_match


# --------------------------------------------------------------------------------------------------------------
# The measurements: TP, FP, FN, sum of heading accuracy, per shard and score cutoff
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _measure_shard(
    s,
    pl,
    gl,
    adm,
    wq,
    ha32,
    la32,
    pd_k,
    pd_nlz,
    gt_lvl,
    n_cut,
    tp,
    fp,
    fn1,
    fn2,
    sha,
    sla,
):
    """Adds one frame's measurements of one shard (predictions ``pl``, ground truth ``gl``: local indices).

    ``adm[a, b]`` says whether the pair may be matched, ``wq[a, b]`` is its quantized matching weight (the
    Hungarian maximises their sum), ``ha32`` / ``la32`` the per-pair values summed over true positives into
    ``sha`` / ``sla`` (heading accuracy; longitudinal affinity for the LET metrics), all (frame preds, frame gt).
    """
    npd = pl.shape[0]
    ngt = gl.shape[0]
    n_gt1 = 0
    for b in range(ngt):
        if gt_lvl[gl[b]] <= 1:
            n_gt1 += 1
    # Predictions (not in a no-label zone) present at each cutoff: suffix sums of a histogram of k.
    hist = np.zeros(n_cut + 1, dtype=np.int64)
    for a in range(npd):
        if not pd_nlz[pl[a]]:
            hist[pd_k[pl[a]]] += 1
    npres = np.zeros(n_cut, dtype=np.int64)
    acc = 0
    for c in range(n_cut - 1, -1, -1):
        acc += hist[c + 1]
        npres[c] = acc
    # Rows: predictions with at least one admissible pair; columns: ground truth with one.
    row_ok = np.zeros(npd, dtype=np.bool_)
    col_ok = np.zeros(ngt, dtype=np.bool_)
    for a in range(npd):
        for b in range(ngt):
            if adm[pl[a], gl[b]]:
                row_ok[a] = True
                col_ok[b] = True
    nr = 0
    for a in range(npd):
        if row_ok[a] and pd_k[pl[a]] > 0:
            nr += 1
    if nr == 0:
        for c in range(n_cut):
            fp[s, c] += npres[c]
            fn1[s, c] += n_gt1
            fn2[s, c] += ngt
        return
    rows = np.empty(nr, dtype=np.int64)  # positions in pl, in the frame's order
    t = 0
    for a in range(npd):
        if row_ok[a] and pd_k[pl[a]] > 0:
            rows[t] = a
            t += 1
    ncol = 0
    for b in range(ngt):
        if col_ok[b]:
            ncol += 1
    cols = np.empty(ncol, dtype=np.int64)
    t = 0
    for b in range(ngt):
        if col_ok[b]:
            cols[t] = b
            t += 1
    # Rows join the assignment in decreasing k (the number of cutoffs a prediction passes).
    keys = np.empty(nr, dtype=np.int64)
    for r in range(nr):
        keys[r] = -pd_k[pl[rows[r]]]
    order = np.argsort(keys, kind="mergesort")
    m = ncol + nr
    cost = np.zeros((nr + 1, m + 1), dtype=np.int64)
    rank = np.empty(nr, dtype=np.int64)  # row r joins as the rank[r]+1-th row of the assignment
    for q in range(nr):
        rank[order[q]] = q
    # Ties of the total quantized IoU go, as the op's Kuhn-Munkres resolves the common ones, to the prediction
    # earlier in the frame and then to the earlier ground truth: a bonus below one unit of quantized IoU.
    k = min(nr, ncol)
    scale = k * (nr * (ncol + 1) + ncol) + 1
    if k * scale > (np.int64(1) << 61) // _MAX_IOU:  # no room for the bonus (thousands of rows): plain IoU
        scale = 0
    for r in range(nr):
        ia = pl[rows[r]]
        for cc in range(ncol):
            ib = gl[cols[cc]]
            if adm[ia, ib]:
                bonus = (nr - r) * (ncol + 1) + (ncol - cc) if scale > 0 else 0
                cost[rank[r] + 1, cc + 1] = -(wq[ia, ib] * max(scale, 1) + bonus)
    u = np.zeros(nr + 1, dtype=np.int64)
    v = np.zeros(m + 1, dtype=np.int64)
    p = np.zeros(m + 1, dtype=np.int64)
    way = np.zeros(m + 1, dtype=np.int64)
    minv = np.zeros(m + 1, dtype=np.int64)
    used = np.zeros(m + 1, dtype=np.bool_)
    col_of = np.full(nr + 1, -1, dtype=np.int64)  # by join rank (1-based): matched column or -1
    added = 0
    c_tp = 0
    c_tp_free = 0
    c_m1 = 0
    c_m = 0
    c_sha = np.float32(0.0)
    c_sla = np.float32(0.0)
    for c in range(n_cut - 1, -1, -1):
        changed = False
        while added < nr and pd_k[pl[rows[order[added]]]] > c:
            added += 1
            _hungarian_add_row(cost, added, u, v, p, way, minv, used)
            changed = True
        if changed:
            for q in range(1, nr + 1):
                col_of[q] = -1
            for j in range(1, ncol + 1):
                if p[j] != 0 and cost[p[j], j] < 0:
                    col_of[p[j]] = j - 1
            c_tp = 0
            c_tp_free = 0
            c_m1 = 0
            c_m = 0
            c_sha = np.float32(0.0)
            c_sla = np.float32(0.0)
            # In the frame's prediction order, as the op sums heading accuracy (in float32).
            for r in range(nr):
                q = rank[r] + 1
                if q > added or col_of[q] < 0:
                    continue
                ia = pl[rows[r]]
                ib = gl[cols[col_of[q]]]
                c_tp += 1
                if not pd_nlz[ia]:
                    c_tp_free += 1
                c_m += 1
                if gt_lvl[ib] <= 1:
                    c_m1 += 1
                c_sha = np.float32(c_sha + ha32[ia, ib])
                c_sla = np.float32(c_sla + la32[ia, ib])
        tp[s, c] += c_tp
        fp[s, c] += npres[c] - c_tp_free
        fn1[s, c] += n_gt1 - c_m1
        fn2[s, c] += ngt - c_m
        sha[s, c] = np.float32(sha[s, c] + c_sha)
        sla[s, c] = np.float32(sla[s, c] + c_sla)


@numba.njit(cache=True)
def _measure_frame(
    g0,
    ng,
    p0,
    npd,
    gt_type,
    gt_rng,
    pd_type,
    pd_rng,
    adm,
    wq,
    ha32,
    la32,
    kk,
    nlz,
    lvl,
    n_cut,
    tp,
    fp,
    fn1,
    fn2,
    sha,
    sla,
    with_range,
):
    """Adds one frame's measurements to every OBJECT_TYPE shard, and to the RANGE shards if ``with_range``.

    The frame's boxes are ``gt_*[g0:g0 + ng]`` and ``pd_*[p0:p0 + npd]``; the (npd, ng) pair matrices, ``kk``,
    ``nlz`` and ``lvl`` are the frame's own (local indices). Pairs of different types are never considered.
    """
    for typ in range(1, _NUM_TYPES + 1):
        n_p = 0
        for a in range(npd):
            if pd_type[p0 + a] == typ:
                n_p += 1
        n_g = 0
        for b in range(ng):
            if gt_type[g0 + b] == typ:
                n_g += 1
        if n_p == 0 and n_g == 0:
            continue
        pl = np.empty(n_p, dtype=np.int64)
        gl = np.empty(n_g, dtype=np.int64)
        t = 0
        for a in range(npd):
            if pd_type[p0 + a] == typ:
                pl[t] = a
                t += 1
        t = 0
        for b in range(ng):
            if gt_type[g0 + b] == typ:
                gl[t] = b
                t += 1
        _measure_shard(typ - 1, pl, gl, adm, wq, ha32, la32, kk, nlz, lvl, n_cut, tp, fp, fn1, fn2, sha, sla)
        if not with_range:
            continue
        for rb in range(3):
            n_pr = 0
            for a in range(n_p):
                if pd_rng[p0 + pl[a]] == rb:
                    n_pr += 1
            n_gr = 0
            for b in range(n_g):
                if gt_rng[g0 + gl[b]] == rb:
                    n_gr += 1
            if n_pr == 0 and n_gr == 0:
                continue
            plr = np.empty(n_pr, dtype=np.int64)
            glr = np.empty(n_gr, dtype=np.int64)
            t = 0
            for a in range(n_p):
                if pd_rng[p0 + pl[a]] == rb:
                    plr[t] = pl[a]
                    t += 1
            t = 0
            for b in range(n_g):
                if gt_rng[g0 + gl[b]] == rb:
                    glr[t] = gl[b]
                    t += 1
            s = _NUM_TYPES + 3 * (typ - 1) + rb
            _measure_shard(s, plr, glr, adm, wq, ha32, la32, kk, nlz, lvl, n_cut, tp, fp, fn1, fn2, sha, sla)


@numba.njit(cache=True)
def _measure_all(
    gt_off,
    gt_box,
    gt_type,
    gt_lvl,
    gt_rng,
    pd_off,
    pd_box,
    pd_type,
    pd_k,
    pd_nlz,
    pd_rng,
    thr32,
    n_cut,
    t_iou,
    iou_only,
):
    """Accumulates the measurements of every frame (frames in the given order) into per-shard arrays.

    ``t_iou[0]`` receives the number of box pairs; with ``iou_only`` the pass stops after the IoUs (profiling).
    """
    tp = np.zeros((_NUM_SHARDS, n_cut), dtype=np.int64)
    fp = np.zeros((_NUM_SHARDS, n_cut), dtype=np.int64)
    fn1 = np.zeros((_NUM_SHARDS, n_cut), dtype=np.int64)
    fn2 = np.zeros((_NUM_SHARDS, n_cut), dtype=np.int64)
    sha = np.zeros((_NUM_SHARDS, n_cut), dtype=np.float32)
    sla = np.zeros((_NUM_SHARDS, n_cut), dtype=np.float32)  # unused here: the plain metrics have no affinity
    n_frames = gt_off.shape[0] - 1
    for f in range(n_frames):
        g0, g1 = gt_off[f], gt_off[f + 1]
        p0, p1 = pd_off[f], pd_off[f + 1]
        ng = g1 - g0
        npd = p1 - p0
        if ng == 0 and npd == 0:
            continue
        # IoU and heading accuracy of the frame's same-type pairs (0 across types: never matched); admissible
        # pairs reach their type's threshold, and weigh their quantized IoU in the matching.
        adm = np.zeros((npd, ng), dtype=np.bool_)
        wq = np.zeros((npd, ng), dtype=np.int64)
        ha32 = np.zeros((npd, ng), dtype=np.float32)
        for a in range(npd):
            for b in range(ng):
                if pd_type[p0 + a] == gt_type[g0 + b]:
                    x = np.float32(_iou3d(pd_box[p0 + a], gt_box[g0 + b]))
                    if x >= thr32[pd_type[p0 + a]]:
                        adm[a, b] = True
                        wq[a, b] = _quantize(x)
                        if x > 0:
                            ha32[a, b] = _heading_accuracy32(pd_box[p0 + a, 6], gt_box[g0 + b, 6])
        t_iou[0] += npd * ng
        if iou_only:
            continue
        _measure_frame(
            g0,
            ng,
            p0,
            npd,
            gt_type,
            gt_rng,
            pd_type,
            pd_rng,
            adm,
            wq,
            ha32,
            ha32,
            pd_k[p0:p1],
            pd_nlz[p0:p1],
            gt_lvl[g0:g1],
            n_cut,
            tp,
            fp,
            fn1,
            fn2,
            sha,
            sla,
            True,
        )
    return tp, fp, fn1, fn2, sha


# --------------------------------------------------------------------------------------------------------------
# Precision / recall and the official integration
# --------------------------------------------------------------------------------------------------------------


def mean_average_precision(precisions: Sequence[float], recalls: Sequence[float], recall_delta: float = 0.05) -> float:
    """Waymo's area under a precision-recall curve (``ComputeMeanAveragePrecision``), in float32 as the op.

    The points are keyed by recall (the highest precision kept per recall) with (recall 0, precision 1) added;
    walking from the highest recall down, precision becomes the highest precision at that recall or above, and
    points are inserted every ``recall_delta`` wherever two recalls are further apart (with the precision of
    the higher one); the point at recall 0 takes the precision of its neighbour; the area is the trapezoidal
    sum. There is no point above the highest recall reached, so a curve that stops at recall 0.6 has area
    <= 0.6. The float32 sum is capped at 1 (the op's can exceed it by one rounding).

    Parameters
    ----------
    precisions, recalls : sequence of float
        (K,) the curve's points (one per score cutoff), each in [0, 1].
    recall_delta : float
        The largest recall step of the integration (``desired_recall_delta``, 0.05).

    Returns
    -------
    float
        The area, in [0, 1] (a float32 value).
    """
    p = np.asarray(precisions, dtype=np.float32).ravel()
    r = np.asarray(recalls, dtype=np.float32).ravel()
    if p.size != r.size:
        raise ValueError(f"precisions ({p.size}) and recalls ({r.size}) differ in length")
    if p.size == 0:
        return 0.0
    best: dict[float, np.float32] = {0.0: np.float32(1.0)}
    for pi, ri in zip(p.tolist(), r.tolist(), strict=True):  # float32 values, exact as Python floats
        best[ri] = max(best.get(ri, np.float32(0.0)), np.float32(pi))
    keys = sorted(best)
    delta = np.float32(recall_delta)
    gap = np.float32(delta + np.float32(1e-6))
    curve: list[tuple[np.float32, np.float32]] = []  # (precision, recall), recall decreasing
    last = np.float32(keys[0])
    max_p = np.float32(0.0)
    for key in reversed(keys):
        k = np.float32(key)
        while np.float32(last - k) > gap:
            last = np.float32(last - delta)
            curve.append((max_p, last))
        max_p = max(best[key], max_p)
        curve.append((max_p, k))
        last = k
    if len(curve) < 2:  # no recall above 0: nothing to integrate
        return 0.0
    curve[-1] = (curve[-2][0], curve[-1][1])
    area = np.float32(0.0)
    for (p1, r1), (p2, r2) in zip(curve[:-1], curve[1:], strict=True):
        term = 0.5 * float(np.float32(r1 - r2)) * float(np.float32(p1 + p2))
        area = np.float32(float(area) + term)
    # float32 sums of a full curve can end a rounding above 1 (the op reports 1.0000001): keep [0, 1].
    return min(float(area), 1.0)


def _curves(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray, sha: np.ndarray) -> dict[str, np.ndarray]:
    # ToDetectionMetrics: float32 precision / recall per cutoff; precision 1 where recall is 0.
    tp32 = tp.astype(np.float32)
    pos = tp + fp
    gts = tp + fn
    with np.errstate(divide="ignore", invalid="ignore"):
        prec = np.where(pos > 0, tp32 / pos.astype(np.float32), np.float32(0)).astype(np.float32)
        prec_ha = np.where(pos > 0, sha.astype(np.float32) / pos.astype(np.float32), np.float32(0)).astype(np.float32)
        rec = np.where(gts > 0, tp32 / gts.astype(np.float32), np.float32(0)).astype(np.float32)
    prec = np.where(rec == 0, np.float32(1), prec)
    prec_ha = np.where(rec == 0, np.float32(1), prec_ha)
    return {"precision": prec, "precision_ha": prec_ha, "recall": rec, "tp": tp, "fp": fp, "fn": fn}


# --------------------------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------------------------


def _type_ids(types: Any, n: int, what: str) -> np.ndarray:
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
    if out.size and (out.min() < 0 or out.max() > _NUM_TYPES):
        raise ValueError(
            f"{what}: type ids must be Waymo's label types 0..4 (1 VEHICLE, 2 PEDESTRIAN, 3 SIGN, 4 CYCLIST)"
        )
    return out


def _boxes(boxes: Any, what: str) -> np.ndarray:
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


def _range_bin(boxes: np.ndarray) -> np.ndarray:
    # BreakdownGeneratorRange: 3D distance of the centre, in double.
    r = np.sqrt(boxes[:, 0] * boxes[:, 0] + boxes[:, 1] * boxes[:, 1] + boxes[:, 2] * boxes[:, 2])
    return np.where(r < 30.0, 0, np.where(r < 50.0, 1, 2)).astype(np.int64)


def _thresholds(
    iou_thresholds: Mapping[str, float] | None, defaults: Mapping[str, float] = WAYMO_IOU
) -> tuple[np.ndarray, dict[str, float]]:
    chosen = dict(defaults)
    if iou_thresholds is not None:
        for k, v in iou_thresholds.items():
            name = str(k).upper().removeprefix("TYPE_")
            if name not in TYPE_IDS:
                raise ValueError(f"iou_thresholds: unknown type {k!r}")
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"iou_thresholds: {k} = {v} is outside [0, 1]")
            chosen[name] = float(v)
    thr = np.zeros(_NUM_TYPES + 1, dtype=np.float32)
    for name, t in TYPE_IDS.items():
        thr[t] = np.float32(chosen[name])
    return thr, chosen


def _frame_offsets(frame_of: np.ndarray, order_keys: np.ndarray) -> np.ndarray:
    counts = np.bincount(frame_of, minlength=order_keys.size)
    off = np.zeros(order_keys.size + 1, dtype=np.int64)
    np.cumsum(counts, out=off[1:])
    return off


# --------------------------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------------------------


@dataclass
class _Prepared:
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
    thr: np.ndarray  # (5,) float32 IoU threshold by type id
    chosen: dict[str, float]  # type name -> IoU threshold
    cutoffs: np.ndarray  # (C,) float32


def _prepare(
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
    default_iou: Mapping[str, float] = WAYMO_IOU,
) -> _Prepared:
    # The inputs of evaluate_waymo_arrays, checked; boxes and scores rounded to float32 as the op reads them.
    gb = _boxes(gt_boxes, "ground truth")
    pb = _boxes(pred_boxes, "predictions")
    ng, npd = gb.shape[0], pb.shape[0]
    gt_t = _type_ids(gt_types, ng, "ground truth")
    pd_t = _type_ids(pred_types, npd, "predictions")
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
    thr, chosen = _thresholds(iou_thresholds, default_iou)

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
    gt_off = _frame_offsets(g_of, keys)
    pd_off = _frame_offsets(p_of, keys)
    # k: how many cutoffs a prediction passes (score >= cutoff), i.e. it takes part at cutoffs 0..k-1.
    pd_k = np.searchsorted(cut, scores, side="right").astype(np.int64)
    return _Prepared(gt_off, gb, gt_t, lvl, pd_off, pb, pd_t, pd_k, nlz, thr, chosen, cut)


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
    import time

    t0 = time.perf_counter()
    d = _prepare(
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
    )
    gt_off, gb, gt_t, lvl, pd_off, pb, pd_t = d.gt_off, d.gt_box, d.gt_type, d.gt_lvl, d.pd_off, d.pd_box, d.pd_type
    pd_k, nlz, thr, chosen, cut = d.pd_k, d.pd_nlz, d.thr, d.chosen, d.cutoffs
    t1 = time.perf_counter()

    args = (gt_off, gb, gt_t, lvl, _range_bin(gb), pd_off, pb, pd_t, pd_k, nlz, _range_bin(pb), thr, int(cut.size))
    pairs = np.zeros(1, dtype=np.int64)
    t_iou = 0.0
    if timings is not None:  # profiling: the same pass stopped after the IoUs
        _measure_all(*args, np.zeros(1, dtype=np.int64), True)
        t_iou = time.perf_counter() - t1
        t1 = time.perf_counter()
    tp, fp, fn1, fn2, sha = _measure_all(*args, pairs, False)
    t2 = time.perf_counter()

    result: dict[str, Any] = {}
    pr: dict[str, Any] = {}
    for level, fn in (("LEVEL_1", fn1), ("LEVEL_2", fn2)):
        result[level] = {}
        pr[level] = {}
        for name in types:
            t = TYPE_IDS[str(name).upper()]
            entry: dict[str, Any] = {}
            cur = _curves(tp[t - 1], fp[t - 1], fn[t - 1], sha[t - 1])
            entry["AP"] = mean_average_precision(cur["precision"], cur["recall"], recall_delta)
            entry["APH"] = mean_average_precision(cur["precision_ha"], cur["recall"], recall_delta)
            pr_entry = {"score_cutoffs": cut.tolist(), **{k: v.tolist() for k, v in cur.items()}, "range": {}}
            entry["range"] = {}
            for rb, rname in enumerate(RANGE_NAMES):
                s = _NUM_TYPES + 3 * (t - 1) + rb
                rc = _curves(tp[s], fp[s], fn[s], sha[s])
                entry["range"][rname] = {
                    "AP": mean_average_precision(rc["precision"], rc["recall"], recall_delta),
                    "APH": mean_average_precision(rc["precision_ha"], rc["recall"], recall_delta),
                }
                pr_entry["range"][rname] = {k: v.tolist() for k, v in rc.items()}
            result[level][name] = entry
            pr[level][name] = pr_entry
    result["iou"] = {name: chosen[str(name).upper()] for name in types}
    if curves:
        result["pr"] = pr
    if timings is not None:
        timings["prepare"] = t1 - t0 - t_iou
        timings["iou"] = t_iou
        timings["match"] = t2 - t1 - t_iou
        timings["curves"] = time.perf_counter() - t2
        timings["pairs"] = float(pairs[0])
    return result


@dataclass
class WaymoFrame:
    """One frame's ground truth and predictions for :func:`evaluate_waymo`.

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


def _frame_arrays(frames: Iterable[WaymoFrame]) -> tuple[tuple[Any, ...], dict[str, Any]]:
    # WaymoFrame list -> the positional and keyword inputs of evaluate_waymo_arrays (shared with the LET metrics).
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
        np.concatenate([_type_ids(f.gt_types, n, "ground truth") for f, n in zip(frames, gt_n, strict=True)])
        if frames
        else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.gt_difficulty, np.int64).ravel(), (0,)).astype(np.int64),
        np.repeat(id_arr, pd_n) if frames else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.pred_boxes, np.float64).reshape(-1, 7), (0, 7)),
        np.concatenate([_type_ids(f.pred_types, n, "predictions") for f, n in zip(frames, pd_n, strict=True)])
        if frames
        else np.zeros(0, np.int64),
        cat(lambda f: np.asarray(f.pred_scores, np.float32).ravel(), (0,)),
    ), {
        "gt_num_points": cat(lambda f: np.asarray(f.gt_num_points, np.int64).ravel(), (0,))
        if all(has_pts) and frames
        else None,
        "pred_overlap_nlz": nlz,
    }


def evaluate_waymo(frames: Iterable[WaymoFrame], **kwargs: Any) -> dict[str, Any]:
    """Waymo 3D detection AP / APH over frames (see :func:`evaluate_waymo_arrays` for options and output).

    Parameters
    ----------
    frames : iterable of WaymoFrame
        Each frame once; frame ids must be distinct and mutually comparable (all ints or all strings). The
        result does not depend on the order of the frames.
    **kwargs
        ``iou_thresholds``, ``cutoffs``, ``recall_delta``, ``types``, ``curves``, ``timings``.
    """
    args, extra = _frame_arrays(frames)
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
