"""The engine of Waymo's detection metrics: per-frame Hungarian matching at every score cutoff, and the AP.

One frame loop serves the 3D metrics (:mod:`occdata.eval.waymo`) and the camera-only LET metrics
(:mod:`occdata.eval.let`); they differ only in their pair function, given to :func:`measure_frames`: for one
prediction and one ground truth box of the same type it returns ``(overlap, weight)``, both float32. A pair may
be matched when its weight is above 0 and its overlap reaches the type's threshold; the Hungarian matcher
maximises the sum of ``round(float32(overlap x weight) x 1e6)``; a matched pair adds its heading accuracy
(APH) and its weight (LET-APL) to the sums of the true positives. The 3D metrics weigh every pair 1.

Matching runs per frame, breakdown shard (OBJECT_TYPE, then RANGE: 3 bins per type) and score cutoff, with
the op's float32 steps; ties are resolved as :mod:`occdata.eval.waymo` describes. Then precision and recall per
cutoff (:func:`pr_curves`) and the official integration (:func:`mean_average_precision`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numba
import numpy as np

from occdata.eval.waymo_inputs import NUM_TYPES, PreparedInputs

__all__ = [
    "MAX_IOU",
    "NUM_SHARDS",
    "heading_accuracy",
    "heading_accuracy32",
    "match_hungarian",
    "mean_average_precision",
    "measure_frames",
    "measure_timed",
    "measurement_args",
    "pr_curves",
    "quantize_iou",
    "range_shard",
]

NUM_SHARDS = NUM_TYPES + 3 * NUM_TYPES  # OBJECT_TYPE shards, then RANGE shards (3 per type)
MAX_IOU = 1000000  # kMaxIoU: IoU is quantized to integers for the Hungarian matcher
_SCRATCH_ROWS = 8  # rows 0-5: rect_intersection's; 6-7: free for a pair function


def range_shard(type_id: int, range_bin: int) -> int:
    """The shard index of one type's RANGE bin (``range_bin`` 0, 1, 2) in the measurement arrays."""
    return NUM_TYPES + 3 * (type_id - 1) + range_bin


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
def heading_accuracy32(h_pd, h_gt):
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
        out[i] = heading_accuracy32(h_pd[i], h_gt[i])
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
def quantize_iou(iou32):
    # Matcher::QuantizedIoU: std::round(float iou * kMaxIoU) with the product in float32.
    prod = np.float64(np.float32(iou32 * np.float32(MAX_IOU)))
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
    scale = k * (r * (g + 1) + g) + 1  # ties: earlier row, then earlier column (as in _shard_costs)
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
    iou32 = np.asarray(iou, dtype=np.float32)
    if iou32.ndim != 2:  # a (P,) row of IoUs with one ground truth; a (0, G) matrix stays as it is
        iou32 = iou32.reshape(iou32.shape[0] if iou32.ndim else 0, -1)
    thr = np.float32(threshold)
    q = np.floor(np.float32(iou32 * np.float32(MAX_IOU)).astype(np.float64) + 0.5).astype(np.int64)
    w = np.where(iou32 >= thr, q, 0).astype(np.int64)
    pred_match = _match_weights(np.ascontiguousarray(w))
    gt_match = np.full(iou32.shape[1], -1, dtype=np.int64)
    for i, j in enumerate(pred_match):
        if j >= 0:
            gt_match[j] = i
    return pred_match, gt_match


# --------------------------------------------------------------------------------------------------------------
# The measurements: TP, FP, FN, sums of heading accuracy and of pair weight, per shard and score cutoff
# --------------------------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _present_per_cutoff(pl, pd_k, pd_nlz, n_cut):
    # Predictions (not in a no-label zone) present at each cutoff: suffix sums of a histogram of k.
    hist = np.zeros(n_cut + 1, dtype=np.int64)
    for a in range(pl.shape[0]):
        if not pd_nlz[pl[a]]:
            hist[pd_k[pl[a]]] += 1
    npres = np.zeros(n_cut, dtype=np.int64)
    acc = 0
    for c in range(n_cut - 1, -1, -1):
        acc += hist[c + 1]
        npres[c] = acc
    return npres


@numba.njit(cache=True)
def _matchable(pl, gl, adm, pd_k):
    """Rows: positions in ``pl`` of predictions with an admissible pair that pass a cutoff; columns: positions
    in ``gl`` of ground truth with an admissible pair. Both in the frame's order."""
    npd = pl.shape[0]
    ngt = gl.shape[0]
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
    rows = np.empty(nr, dtype=np.int64)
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
    return rows, cols


@numba.njit(cache=True)
def _shard_costs(pl, gl, rows, cols, adm, wq, pd_k):
    """The order rows join the assignment (decreasing k: the cutoffs a prediction passes), each row's rank in
    it, and the (rows + 1, cols + rows + 1) int64 cost matrix (1-based; one dummy column per row)."""
    nr = rows.shape[0]
    ncol = cols.shape[0]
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
    if k * scale > (np.int64(1) << 61) // MAX_IOU:  # no room for the bonus (thousands of rows): plain IoU
        scale = 0
    for r in range(nr):
        ia = pl[rows[r]]
        for cc in range(ncol):
            ib = gl[cols[cc]]
            if adm[ia, ib]:
                bonus = (nr - r) * (ncol + 1) + (ncol - cc) if scale > 0 else 0
                cost[rank[r] + 1, cc + 1] = -(wq[ia, ib] * max(scale, 1) + bonus)
    return order, rank, cost


@numba.njit(cache=True)
def _count_matches(p, cost, added, rank, rows, cols, pl, gl, ha32, la32, pd_nlz, gt_lvl, col_of):
    """Counts of the assignment of the first ``added`` rows: (TP, TP outside no-label zones, matched LEVEL_1
    ground truth, matched ground truth, float32 sums of heading accuracy and of pair weight)."""
    nr = rows.shape[0]
    ncol = cols.shape[0]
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
    return c_tp, c_tp_free, c_m1, c_m, c_sha, c_sla


@numba.njit(cache=True)
def _sweep_cutoffs(s, pl, gl, rows, cols, adm, wq, ha32, la32, pd_k, pd_nlz, gt_lvl, npres, n_gt1, out):
    """From the highest cutoff down, adds the rows that pass it to the assignment and its counts to ``out``."""
    tp, fp, fn1, fn2, sha, sla = out
    n_cut = tp.shape[1]
    nr = rows.shape[0]
    ngt = gl.shape[0]
    order, rank, cost = _shard_costs(pl, gl, rows, cols, adm, wq, pd_k)
    m = cols.shape[0] + nr
    u = np.zeros(nr + 1, dtype=np.int64)
    v = np.zeros(m + 1, dtype=np.int64)
    p = np.zeros(m + 1, dtype=np.int64)
    way = np.zeros(m + 1, dtype=np.int64)
    minv = np.zeros(m + 1, dtype=np.int64)
    used = np.zeros(m + 1, dtype=np.bool_)
    col_of = np.full(nr + 1, -1, dtype=np.int64)  # by join rank (1-based): matched column or -1
    added = 0
    c_tp, c_tp_free, c_m1, c_m, c_sha, c_sla = 0, 0, 0, 0, np.float32(0.0), np.float32(0.0)
    for c in range(n_cut - 1, -1, -1):
        changed = False
        while added < nr and pd_k[pl[rows[order[added]]]] > c:
            added += 1
            _hungarian_add_row(cost, added, u, v, p, way, minv, used)
            changed = True
        if changed:
            c_tp, c_tp_free, c_m1, c_m, c_sha, c_sla = _count_matches(
                p, cost, added, rank, rows, cols, pl, gl, ha32, la32, pd_nlz, gt_lvl, col_of
            )
        tp[s, c] += c_tp
        fp[s, c] += npres[c] - c_tp_free
        fn1[s, c] += n_gt1 - c_m1
        fn2[s, c] += ngt - c_m
        sha[s, c] = np.float32(sha[s, c] + c_sha)
        sla[s, c] = np.float32(sla[s, c] + c_sla)


@numba.njit(cache=True)
def _measure_shard(s, pl, gl, adm, wq, ha32, la32, pd_k, pd_nlz, gt_lvl, out):
    """Adds one frame's measurements of shard ``s`` (predictions ``pl``, ground truth ``gl``: local indices).

    ``adm[a, b]`` says whether the pair may be matched, ``wq[a, b]`` is its quantized matching weight (the
    Hungarian maximises their sum), ``ha32`` / ``la32`` the per-pair values summed over true positives (heading
    accuracy; the pair weight), all (frame preds, frame gt); ``out`` is (tp, fp, fn1, fn2, sha, sla), each
    (shards, cutoffs).
    """
    tp, fp, fn1, fn2, sha, sla = out
    n_gt1 = 0
    for b in range(gl.shape[0]):
        if gt_lvl[gl[b]] <= 1:
            n_gt1 += 1
    npres = _present_per_cutoff(pl, pd_k, pd_nlz, tp.shape[1])
    rows, cols = _matchable(pl, gl, adm, pd_k)
    if rows.shape[0] == 0:
        for c in range(tp.shape[1]):
            fp[s, c] += npres[c]
            fn1[s, c] += n_gt1
            fn2[s, c] += gl.shape[0]
        return
    _sweep_cutoffs(s, pl, gl, rows, cols, adm, wq, ha32, la32, pd_k, pd_nlz, gt_lvl, npres, n_gt1, out)


@numba.njit(cache=True)
def _subset(idx, labels, base, value):
    # The entries of idx whose label (labels[base + idx[k]]) is value, in order.
    n = 0
    for k in range(idx.shape[0]):
        if labels[base + idx[k]] == value:
            n += 1
    out = np.empty(n, dtype=np.int64)
    t = 0
    for k in range(idx.shape[0]):
        if labels[base + idx[k]] == value:
            out[t] = idx[k]
            t += 1
    return out


@numba.njit(cache=True)
def _measure_frame(g0, ng, p0, npd, gt_type, gt_rng, pd_type, pd_rng, pairs, kk, nlz, lvl, with_range, out):
    """Adds one frame's measurements to every OBJECT_TYPE shard, and to the RANGE shards if ``with_range``.

    The frame's boxes are ``gt_*[g0:g0 + ng]`` and ``pd_*[p0:p0 + npd]``; ``pairs`` its (npd, ng) matrices
    (admissible, quantized weight, heading accuracy, pair weight); ``kk``, ``nlz`` and ``lvl`` are the frame's
    own (local indices). Pairs of different types are never considered.
    """
    adm, wq, ha32, la32 = pairs
    all_p = np.arange(npd)
    all_g = np.arange(ng)
    for typ in range(1, NUM_TYPES + 1):
        pl = _subset(all_p, pd_type, p0, typ)
        gl = _subset(all_g, gt_type, g0, typ)
        if pl.shape[0] == 0 and gl.shape[0] == 0:
            continue
        _measure_shard(typ - 1, pl, gl, adm, wq, ha32, la32, kk, nlz, lvl, out)
        if not with_range:
            continue
        for rb in range(3):
            plr = _subset(pl, pd_rng, p0, rb)
            glr = _subset(gl, gt_rng, g0, rb)
            if plr.shape[0] == 0 and glr.shape[0] == 0:
                continue
            s = NUM_TYPES + 3 * (typ - 1) + rb
            _measure_shard(s, plr, glr, adm, wq, ha32, la32, kk, nlz, lvl, out)


@numba.njit(inline="always")  # inlined in each metric's cached entry, which binds its pair function
def measure_frames(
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
    pair,
    pair_cfg,
    with_range,
    t_pairs,
    pairs_only,
):
    """Accumulates the measurements of every frame (in the given order) into per-shard arrays.

    The leading inputs are :func:`measurement_args`; ``pair(pred_box, gt_box, pair_cfg, scratch)`` is the metric's
    pair function (the module's notes; ``scratch`` an (8, 64) float64 array, rows 0-5 for
    :func:`occdata.eval.rotated_iou.rect_intersection`), ``pair_cfg`` a float64 array of its parameters.
    A metric calls it from a jitted function of its own that names its pair function: numba inlines this one
    there (its cache cannot hold a function that receives a function at run time). ``t_pairs[0]`` receives
    the number of box pairs; with ``pairs_only`` the pass stops after the pair matrices
    (profiling). Returns TP, FP, FN at LEVEL_1, FN at LEVEL_2 (int64), the sums of heading accuracy and of pair
    weight (float32), each (shards, cutoffs).
    """
    tp = np.zeros((NUM_SHARDS, n_cut), dtype=np.int64)
    fp = np.zeros((NUM_SHARDS, n_cut), dtype=np.int64)
    fn1 = np.zeros((NUM_SHARDS, n_cut), dtype=np.int64)
    fn2 = np.zeros((NUM_SHARDS, n_cut), dtype=np.int64)
    sha = np.zeros((NUM_SHARDS, n_cut), dtype=np.float32)
    sla = np.zeros((NUM_SHARDS, n_cut), dtype=np.float32)
    out = (tp, fp, fn1, fn2, sha, sla)
    scratch = np.empty((_SCRATCH_ROWS, 64))
    for f in range(gt_off.shape[0] - 1):
        g0, g1 = gt_off[f], gt_off[f + 1]
        p0, p1 = pd_off[f], pd_off[f + 1]
        ng = g1 - g0
        npd = p1 - p0
        if ng == 0 and npd == 0:
            continue
        # The frame's (npd, ng) pair matrices: admissible (same type, weight > 0, overlap >= the type's
        # threshold), quantized matching weight, heading accuracy and pair weight (0 where not admissible).
        adm = np.zeros((npd, ng), dtype=np.bool_)
        wq = np.zeros((npd, ng), dtype=np.int64)
        ha32 = np.zeros((npd, ng), dtype=np.float32)
        la32 = np.zeros((npd, ng), dtype=np.float32)
        for a in range(npd):
            for b in range(ng):
                if pd_type[p0 + a] != gt_type[g0 + b]:
                    continue
                x, la = pair(pd_box[p0 + a], gt_box[g0 + b], pair_cfg, scratch)
                if la > 0 and x >= thr32[pd_type[p0 + a]]:
                    adm[a, b] = True
                    la32[a, b] = la
                    wq[a, b] = quantize_iou(np.float32(x * la))
                    if x > 0:
                        ha32[a, b] = heading_accuracy32(pd_box[p0 + a, 6], gt_box[g0 + b, 6])
        t_pairs[0] += npd * ng
        if pairs_only:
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
            (adm, wq, ha32, la32),
            pd_k[p0:p1],
            pd_nlz[p0:p1],
            gt_lvl[g0:g1],
            with_range,
            out,
        )
    return out


def measurement_args(d: PreparedInputs) -> tuple[Any, ...]:
    """The leading arguments of :func:`measure_frames` (boxes by frame, levels, range bins, cutoffs) for ``d``."""
    return (
        d.gt_off,
        d.gt_box,
        d.gt_type,
        d.gt_lvl,
        d.gt_rng,
        d.pd_off,
        d.pd_box,
        d.pd_type,
        d.pd_k,
        d.pd_nlz,
        d.pd_rng,
        d.thr,
        int(d.cutoffs.size),
    )


def measure_timed(
    measure: Callable[..., tuple[np.ndarray, ...]], args: tuple[Any, ...], profile: bool
) -> tuple[tuple[np.ndarray, ...], float, float, int]:
    """Runs a metric's measurement ``measure(*args, t_pairs, pairs_only)`` (one :func:`measure_frames` with its
    pair function bound); with ``profile``, first a pass stopped after the pair matrices to time them.

    Returns
    -------
    tuple
        The measurement arrays, the seconds of the pairs-only pass (0 without ``profile``), the seconds of the
        full pass, and the number of same-frame box pairs.
    """
    pairs = np.zeros(1, dtype=np.int64)
    t_pairs = 0.0
    if profile:
        t0 = time.perf_counter()
        measure(*args, np.zeros(1, dtype=np.int64), True)
        t_pairs = time.perf_counter() - t0
    t1 = time.perf_counter()
    counts = measure(*args, pairs, False)
    return counts, t_pairs, time.perf_counter() - t1, int(pairs[0])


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


def pr_curves(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray, sha: np.ndarray) -> dict[str, np.ndarray]:
    """ToDetectionMetrics: float32 precision, heading-weighted precision and recall per cutoff, from (C,) TP,
    FP, FN and the float32 sum of the true positives' heading accuracy (or of any other weight in [0, 1]);
    precision is 1 where recall is 0. Returns those three and the counts, keyed as the result's "pr" lists."""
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
