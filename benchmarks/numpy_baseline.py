"""Straightforward pure-numpy implementations of the labels, for benchmarks/labels.py to measure against.

Same semantics as ``occdata.labels`` (../shared/CONVENTIONS.md), no numba and nothing from occdata.labels:

- :func:`voxel_occupancy_numpy`: every segment origin -> point is clipped to the grid box; the parameters t
  of its crossings with the interior grid planes between its entry and exit are generated for all rays of a
  batch at once (ragged arrays: ``np.repeat`` of the per-ray plane counts), sorted per ray together with the
  entry and exit (``np.lexsort``), and each consecutive pair ta < tb marks the voxel of its midpoint free
  (the segment passes through that voxel's interior there). Each point occupies its own voxel; occupied
  wins. A segment lying in a grid plane passes through no interior, a zero-length one marks nothing free,
  and a point whose coordinates or origin are not finite is dropped altogether.
- :func:`depth_index_map_numpy`: project with K (homogeneous division), keep the points in front and inside
  the image, LID / UD / SID bin by the formula, then the smallest bin per cell by a sort on (cell, bin).

Sampling-free and exact up to ties: the crossing parameters are computed from the plane positions
``range_min + i * voxel_size`` directly, as occdata's traversal does.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

UNKNOWN, FREE, OCCUPIED = -1, 0, 1


class NumpyStats(NamedTuple):
    """n_dropped: non-finite points or origins; n_rays_in_grid: segments passing through a voxel interior;
    n_steps: (segment, voxel) passages."""

    n_dropped: int
    n_rays_in_grid: int
    n_steps: int


def _clip_to_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The interval (t0, t1) of o + t d, t in (0, 1), in the open box lo < x < hi (empty if t0 >= t1)."""
    t0 = np.zeros(len(o))
    t1 = np.ones(len(o))
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            moving = d[:, a] != 0
            ta = (lo[a] - o[:, a]) / d[:, a]
            tb = (hi[a] - o[:, a]) / d[:, a]
            near, far = np.minimum(ta, tb), np.maximum(ta, tb)
            inside = (o[:, a] > lo[a]) & (o[:, a] < hi[a])
            t0 = np.where(moving, np.maximum(t0, near), np.where(inside, t0, 1.0))
            t1 = np.where(moving, np.minimum(t1, far), np.where(inside, t1, 0.0))
    return t0, t1


def voxel_occupancy_numpy(
    points: np.ndarray,
    origins: np.ndarray,
    range_min,
    voxel_size,
    shape,
    batch: int = 8192,
) -> tuple[np.ndarray, NumpyStats]:
    """Voxel occupancy (CONVENTIONS.md 'Voxel occupancy') in vectorised numpy.

    Parameters
    ----------
    points : (N, 3) float, sample frame, metres.
    origins : (3,) or (N, 3) float, the ray origin of every point.
    range_min, voxel_size : 3 floats each; shape : (X, Y, Z) voxel counts.
    batch : rays processed at once (memory ~ batch x crossings per ray).

    Returns
    -------
    (X, Y, Z) int8 labels (1 occupied, 0 free, -1 unknown) and :class:`NumpyStats`.
    """
    lo = np.asarray(range_min, dtype=np.float64).reshape(3)
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,)).copy()
    n_axis = np.asarray(shape, dtype=np.int64).reshape(3)
    hi = lo + n_axis * vs  # the last grid plane of each axis, computed like every plane
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(origins, dtype=np.float64)
    o = np.broadcast_to(o.reshape(1, 3), p.shape) if o.size == 3 and len(p) != 1 else o.reshape(-1, 3)
    keep = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(o), axis=1)
    n_dropped = int(len(p) - np.count_nonzero(keep))
    p, o = p[keep], o[keep]
    d = p - o

    # a segment contained in a grid plane (d = 0 on an axis where the origin lies on a plane) frees nothing
    with np.errstate(invalid="ignore"):
        k = np.rint((o - lo) / vs)
    in_plane = np.any((d == 0) & (o == lo + k * vs), axis=1)
    t0, t1 = _clip_to_box(o, d, lo, hi)
    live = np.flatnonzero((t0 < t1) & ~in_plane & np.any(d != 0, axis=1))

    free = np.zeros(int(np.prod(n_axis)), dtype=bool)
    strides = np.array([n_axis[1] * n_axis[2], n_axis[2], 1], dtype=np.int64)
    n_rays = n_steps = 0
    for start in range(0, len(live), batch):
        r = live[start : start + batch]
        ob, db, ta, tb = o[r], d[r], t0[r], t1[r]
        m = len(r)
        ray_ids = [np.arange(m), np.arange(m)]
        ts = [ta, tb]
        for a in range(3):
            xa = ob[:, a] + ta * db[:, a]
            xb = ob[:, a] + tb * db[:, a]
            # candidate interior planes between entry and exit, one extra on each side against rounding
            below = np.floor((np.minimum(xa, xb) - lo[a]) / vs[a])
            above = np.floor((np.maximum(xa, xb) - lo[a]) / vs[a]) + 1
            first = np.clip(below, 1, n_axis[a]).astype(np.int64)
            last = np.clip(above, 0, n_axis[a] - 1).astype(np.int64)
            count = np.where(db[:, a] != 0, np.maximum(last - first + 1, 0), 0)
            ray = np.repeat(np.arange(m), count)
            offset = np.arange(len(ray)) - np.repeat(np.cumsum(count) - count, count)
            plane = first[ray] + offset
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (lo[a] + plane * vs[a] - ob[ray, a]) / db[ray, a]
            inside = (t > ta[ray]) & (t < tb[ray])
            ray_ids.append(ray[inside])
            ts.append(t[inside])
        ray = np.concatenate(ray_ids)
        t = np.concatenate(ts)
        order = np.lexsort((t, ray))
        ray, t = ray[order], t[order]
        same = ray[1:] == ray[:-1]
        ra, t_a, t_b = ray[1:][same], t[:-1][same], t[1:][same]
        positive = t_b > t_a
        ra, mid = ra[positive], (t_a[positive] + t_b[positive]) / 2
        x = ob[ra] + mid[:, None] * db[ra]
        f = np.floor((x - lo) / vs)
        ok = np.all((x > lo) & (x < hi) & (f >= 0) & (f < n_axis), axis=1)
        n_rays += len(np.unique(ra[ok]))
        n_steps += int(np.count_nonzero(ok))
        free[f[ok].astype(np.int64) @ strides] = True

    out = np.full(int(np.prod(n_axis)), UNKNOWN, dtype=np.int8)
    out[free] = FREE
    f = np.floor((p - lo) / vs)
    inside = np.all((f >= 0) & (f < n_axis), axis=1)
    out[f[inside].astype(np.int64) @ strides] = OCCUPIED
    return out.reshape(tuple(int(v) for v in n_axis)), NumpyStats(n_dropped, n_rays, n_steps)


def depth_bin_numpy(depth: np.ndarray, mode: str, num_bins: int, depth_min: float, depth_max: float) -> np.ndarray:
    """CaDDN's UD / LID / SID bin of each depth (floor of the formula), -1 outside [0, D) or non-finite."""
    d = np.asarray(depth, dtype=np.float64)
    n, lo, hi = int(num_bins), float(depth_min), float(depth_max)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if mode == "UD":
            c = (d - lo) / ((hi - lo) / n)
        elif mode == "LID":
            c = -0.5 + 0.5 * np.sqrt(1.0 + 8.0 * (d - lo) / (2.0 * (hi - lo) / (n * (1 + n))))
        elif mode == "SID":
            c = n * (np.log1p(d) - math.log1p(lo)) / (math.log1p(hi) - math.log1p(lo))
        else:
            raise ValueError(f"unknown depth-bin mode {mode!r} (UD, LID or SID)")
        k = np.floor(c)
    return np.where(np.isfinite(k) & (k >= 0) & (k < n), k, -1).astype(np.int64)


def depth_index_map_numpy(
    points_cam: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    stride: int,
    mode: str = "LID",
    num_bins: int = 80,
    depth_min: float = 2.0,
    depth_max: float = 46.8,
) -> np.ndarray:
    """(ceil(H/s), ceil(W/s)) int16: the smallest valid bin of the points in each cell, -1 if none."""
    h, w = int(image_size[0]), int(image_size[1])
    s = int(stride)
    hf, wf = -(-h // s), -(-w // s)
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        front = p[np.isfinite(p).all(axis=1) & (p[:, 2] > 0)]
        hom = front @ np.asarray(K, dtype=np.float64).T
        col = np.floor(hom[:, 0] / hom[:, 2] + 0.5)
        row = np.floor(hom[:, 1] / hom[:, 2] + 0.5)
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    b = depth_bin_numpy(front[inside, 2], mode, num_bins, depth_min, depth_max)
    valid = b >= 0
    cell = (row[inside][valid].astype(np.int64) // s) * wf + col[inside][valid].astype(np.int64) // s
    b = b[valid]
    order = np.lexsort((b, cell))
    cell, b = cell[order], b[order]
    first = np.ones(len(cell), dtype=bool)
    first[1:] = cell[1:] != cell[:-1]
    out = np.full(hf * wf, -1, dtype=np.int16)
    out[cell[first]] = b[first]
    return out.reshape(hf, wf)
