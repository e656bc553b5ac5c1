"""Exact overlaps of rotated rectangles and of upright 3D boxes, on the CPU (numba).

The KITTI devkit port (``kitti_object_eval_python``) computes these with numba.cuda only, in float32. Here the
intersection of two rectangles is the convex polygon obtained by clipping one by the four half-planes of the
other (Sutherland-Hodgman), in float64, with its area by the shoelace formula: exact up to rounding.

Conventions
-----------
A BEV rectangle is ``(x, y, l, w, yaw)``: centre, length along the heading, width across it, in metres (any unit
works), in a right-handed plane; the heading is ``(cos yaw, sin yaw)`` (counter-clockwise from +x). Negative
sizes are taken by their magnitude; a zero size gives an empty rectangle (every overlap with it is 0, never
NaN). KITTI's camera-frame rectangle ``(x, z, l, w, rotation_y)`` has heading ``(cos ry, -sin ry)`` in the
(x, z) plane: pass it as ``(x, -z, l, w, ry)`` (a mirror, which keeps every overlap).

A 3D box is occdata's sample-frame box ``(x, y, z, l, w, h, yaw)`` (CONVENTIONS.md, 'Boxes'): geometric centre,
z up, so its vertical extent is ``[z - h/2, z + h/2]``; its footprint is the BEV rectangle
``(x, y, l, w, yaw)``. The sample frame's x-y plane is KITTI's camera x-z plane up to a rigid motion, so the
overlaps equal the devkit's.

Criteria (the devkit's ``criterion`` argument), for rows ``a`` and columns ``b``:
``-1`` intersection over union; ``0`` intersection over the area (volume) of ``a``'s box; ``1`` over that of
``b``'s box; ``2`` the intersection itself (area or volume). The devkit's GPU kernel swaps the roles of 0 and 1
for BEV (it passes the query box first) and returns 1 for 3D criterion 2; its evaluation uses only -1 for BEV
and 3D, and 2 for the BEV intersection inside the 3D overlap, which is ``bev_iou(a, b, criterion=2)`` here.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "CRITERIA",
    "bev_intersection",
    "bev_iou",
    "box3d_intersection",
    "box3d_iou",
    "rect_intersection",
    "vertical_overlap",
]

CRITERIA = (-1, 0, 1, 2)


@numba.njit(cache=True)
def _corners(x, y, l, w, yaw, out_x, out_y):  # pragma: no cover - compiled
    """Counter-clockwise corners of a rectangle, relative to the origin already subtracted from (x, y)."""
    c = np.cos(yaw)
    s = np.sin(yaw)
    hl = 0.5 * abs(l)
    hw = 0.5 * abs(w)
    # (+l, +w), (-l, +w), (-l, -w), (+l, -w): counter-clockwise for any yaw
    sx = (hl, -hl, -hl, hl)
    sy = (hw, hw, -hw, -hw)
    for i in range(4):
        out_x[i] = x + c * sx[i] - s * sy[i]
        out_y[i] = y + s * sx[i] + c * sy[i]


@numba.njit(cache=True)
def _clip(px, py, n, ax, ay, bx, by, qx, qy):  # pragma: no cover - compiled
    """Clip the polygon (px, py)[:n] to the closed left half-plane of the directed line a -> b; return its size."""
    ex = bx - ax
    ey = by - ay
    m = 0
    if n == 0:
        return 0
    prev_x = px[n - 1]
    prev_y = py[n - 1]
    prev_s = ex * (prev_y - ay) - ey * (prev_x - ax)
    for i in range(n):
        cx = px[i]
        cy = py[i]
        cur_s = ex * (cy - ay) - ey * (cx - ax)
        if cur_s >= 0.0:
            if prev_s < 0.0:
                t = prev_s / (prev_s - cur_s)
                qx[m] = prev_x + t * (cx - prev_x)
                qy[m] = prev_y + t * (cy - prev_y)
                m += 1
            qx[m] = cx
            qy[m] = cy
            m += 1
        elif prev_s >= 0.0:
            # leaving the half-plane: the crossing point (prev_s > 0 here, or prev lies on the line and is kept)
            if prev_s > 0.0:
                t = prev_s / (prev_s - cur_s)
                qx[m] = prev_x + t * (cx - prev_x)
                qy[m] = prev_y + t * (cy - prev_y)
                m += 1
        prev_x = cx
        prev_y = cy
        prev_s = cur_s
    return m


@numba.njit(cache=True)
def rect_intersection(x1, y1, l1, w1, yaw1, x2, y2, l2, w2, yaw2, origin_x, origin_y, buf):  # pragma: no cover
    """Area of the intersection of two rectangles; ``buf`` is scratch space, a (6, 64) float64 array or larger.

    The corners are computed relative to ``(origin_x, origin_y)``: the KITTI metric passes the first centre
    (coordinates stay small, rounding stays relative to the boxes' size), the Waymo metrics the frame's origin
    (0, 0), the coordinates their numbers have always been computed in.
    """
    l1 = abs(l1)
    w1 = abs(w1)
    l2 = abs(l2)
    w2 = abs(w2)
    if l1 == 0.0 or w1 == 0.0 or l2 == 0.0 or w2 == 0.0:
        return 0.0
    dx = x2 - x1
    dy = y2 - y1
    r = 0.5 * (np.sqrt(l1 * l1 + w1 * w1) + np.sqrt(l2 * l2 + w2 * w2))
    if dx * dx + dy * dy >= r * r:  # the circumscribed circles do not overlap
        return 0.0
    px = buf[0]
    py = buf[1]
    qx = buf[2]
    qy = buf[3]
    _corners(x1 - origin_x, y1 - origin_y, l1, w1, yaw1, px, py)
    cx = buf[4]
    cy = buf[5]
    _corners(x2 - origin_x, y2 - origin_y, l2, w2, yaw2, cx, cy)
    n = 4
    for e in range(4):
        f = (e + 1) % 4
        n = _clip(px, py, n, cx[e], cy[e], cx[f], cy[f], qx, qy)
        if n == 0:
            return 0.0
        px, qx = qx, px
        py, qy = qy, py
    area = 0.0
    for i in range(n):
        j = (i + 1) % n
        area += px[i] * py[j] - px[j] * py[i]
    area *= 0.5
    return area if area > 0.0 else 0.0


@numba.njit(cache=True)
def _ratio(inter, size_a, size_b, criterion):  # pragma: no cover - compiled
    if criterion == -1:
        den = size_a + size_b - inter
    elif criterion == 0:
        den = size_a
    elif criterion == 1:
        den = size_b
    else:
        return inter
    if inter <= 0.0 or den <= 0.0:
        return 0.0
    return inter / den


@numba.njit(cache=True)
def _bev_matrix(a, b, criterion, out):  # pragma: no cover - compiled
    buf = np.empty((6, 64))
    for i in range(a.shape[0]):
        area_a = abs(a[i, 2] * a[i, 3])
        for j in range(b.shape[0]):
            ai, bj = a[i], b[j]
            inter = rect_intersection(
                ai[0], ai[1], ai[2], ai[3], ai[4], bj[0], bj[1], bj[2], bj[3], bj[4], ai[0], ai[1], buf
            )
            out[i, j] = _ratio(inter, area_a, abs(b[j, 2] * b[j, 3]), criterion)


@numba.njit(cache=True)
def vertical_overlap(za, ha, zb, hb):  # pragma: no cover - compiled
    """Length of the overlap of [za - |ha|/2, za + |ha|/2] and [zb - |hb|/2, zb + |hb|/2] (0 if disjoint)."""
    ha = 0.5 * abs(ha)
    hb = 0.5 * abs(hb)
    top = min(za + ha, zb + hb)
    bottom = max(za - ha, zb - hb)
    return top - bottom if top > bottom else 0.0


@numba.njit(cache=True)
def box3d_intersection(a, b, origin_x, origin_y, buf):  # pragma: no cover - compiled
    """Intersection volume of two upright boxes ``a``, ``b`` ((7,) (x, y, z, l, w, h, yaw)): the BEV
    intersection (:func:`rect_intersection` about the origin given) times the vertical overlap; 0 if disjoint."""
    ih = vertical_overlap(a[2], a[5], b[2], b[5])
    if ih <= 0.0:
        return 0.0
    return rect_intersection(a[0], a[1], a[3], a[4], a[6], b[0], b[1], b[3], b[4], b[6], origin_x, origin_y, buf) * ih


@numba.njit(cache=True)
def box3d_overlap(a, i, b, j, criterion, buf):  # pragma: no cover - compiled
    """Overlap of box ``a[i]`` and ``b[j]`` ((., 7) sample-frame boxes) under ``criterion``."""
    inter = box3d_intersection(a[i], b[j], a[i, 0], a[i, 1], buf)
    vol_a = abs(a[i, 3] * a[i, 4] * a[i, 5])
    vol_b = abs(b[j, 3] * b[j, 4] * b[j, 5])
    return _ratio(inter, vol_a, vol_b, criterion)


@numba.njit(cache=True)
def _box3d_matrix(a, b, criterion, out):  # pragma: no cover - compiled
    buf = np.empty((6, 64))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i, j] = box3d_overlap(a, i, b, j, criterion, buf)


def _as_boxes(x: np.ndarray, cols: int, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0:
        arr = arr.reshape(0, cols)
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name} must be an (N, {cols}) array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values")
    return np.ascontiguousarray(arr)


def _check_criterion(criterion: int) -> int:
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    return int(criterion)


def bev_iou(a: np.ndarray, b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Overlaps of rotated rectangles.

    Parameters
    ----------
    a : (N, 5) float
        Rectangles (x, y, l, w, yaw) in one right-handed metric plane: centre and sizes in metres, yaw in
        radians, counter-clockwise from +x (for occdata boxes: columns 0, 1, 3, 4, 6 of the sample-frame box).
    b : (K, 5) float
        Rectangles in the same plane.
    criterion : int
        -1 intersection over union (the default), 0 over the area of ``a[i]``, 1 over that of ``b[j]``,
        2 the intersection area itself (m^2).

    Returns
    -------
    (N, K) float64; 0 where the rectangles do not overlap, touch only along an edge, or either has zero area.
    """
    a = _as_boxes(a, 5, "a")
    b = _as_boxes(b, 5, "b")
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
    if out.size:
        _bev_matrix(a, b, _check_criterion(criterion), out)
    return out


def bev_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of (N, 5) and (K, 5) rectangles as in :func:`bev_iou`: (N, K) float64, m^2."""
    return bev_iou(a, b, criterion=2)


def box3d_iou(a: np.ndarray, b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Overlaps of upright 3D boxes: the BEV intersection times the vertical overlap.

    Parameters
    ----------
    a : (N, 7) float
        Sample-frame boxes (x, y, z, l, w, h, yaw): geometric centre (m), sizes (m), yaw about z (rad), z up.
    b : (K, 7) float
        Boxes in the same frame.
    criterion : int
        -1 volume IoU (the default), 0 intersection over the volume of ``a[i]``, 1 over that of ``b[j]``,
        2 the intersection volume itself (m^3).

    Returns
    -------
    (N, K) float64; 0 for disjoint, face-touching or zero-volume boxes.
    """
    a = _as_boxes(a, 7, "a")
    b = _as_boxes(b, 7, "b")
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.float64)
    if out.size:
        _box3d_matrix(a, b, _check_criterion(criterion), out)
    return out
