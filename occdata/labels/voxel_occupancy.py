"""Exact voxel occupancy by ray traversal, CONVENTIONS.md 'Voxel occupancy'.

Every open segment ray-origin -> point is clipped to the grid and walked voxel by voxel (Amanatides & Woo,
"A Fast Voxel Traversal Algorithm", 1987); each voxel whose interior the segment passes through is free,
each voxel holding a point is occupied, and occupied wins. No sampling along the ray: the crossing
parameters are computed from the grid planes themselves (not accumulated), and a voxel that the segment only
touches along an edge or corner (zero length inside it) is not marked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from occdata.labels.voxel_grid import VoxelGrid

UNKNOWN, FREE, OCCUPIED = -1, 0, 1


@dataclass(frozen=True)
class OccupancyStats:
    """What a :func:`voxel_occupancy` call did.

    n_points : points given; n_dropped : points (or their origins) with a non-finite coordinate, ignored;
    n_rays_in_grid : segments that reach into the grid; n_steps : voxels visited by the traversal.
    """

    n_points: int
    n_dropped: int
    n_rays_in_grid: int
    n_steps: int


@numba.njit(cache=True, nogil=True, fastmath=False)
def _occupancy_kernel(points, origins, lo, hi, vs, shape, out):  # pragma: no cover - compiled
    n = points.shape[0]
    per_point_origin = origins.shape[0] != 1
    nx, ny, nz = shape[0], shape[1], shape[2]
    sx = ny * nz
    sy = nz
    flat = out.reshape(-1)
    steps = 0
    dropped = 0
    rays = 0
    o = np.empty(3)
    d = np.empty(3)
    idx = np.empty(3, np.int64)
    step = np.empty(3, np.int64)
    tnext = np.empty(3)
    strides = np.array([sx, sy, 1], np.int64)
    for k in range(n):
        j = k if per_point_origin else 0
        finite = True
        for a in range(3):
            pa = points[k, a]
            oa = origins[j, a]
            if not (np.isfinite(pa) and np.isfinite(oa)):
                finite = False
            o[a] = oa
            d[a] = pa - oa
        if not finite:
            dropped += 1
            continue
        # Clip the segment o + t d, t in (0, 1), to the grid box (slab method).
        t0 = 0.0
        t1 = 1.0
        hit = True
        for a in range(3):
            if d[a] == 0.0:
                # parallel to the slab: inside only if strictly between its planes
                if not (lo[a] < o[a] < hi[a]):
                    hit = False
                    break
            else:
                ta = (lo[a] - o[a]) / d[a]
                tb = (hi[a] - o[a]) / d[a]
                if ta > tb:
                    ta, tb = tb, ta
                if ta > t0:
                    t0 = ta
                if tb < t1:
                    t1 = tb
        if not hit or t0 >= t1:
            continue
        rays += 1
        # Entry voxel: the point at t0 (on the box boundary if the segment starts outside), clamped.
        for a in range(3):
            x = o[a] + t0 * d[a]
            i = int(np.floor((x - lo[a]) / vs[a]))
            na = shape[a]
            if i < 0:
                i = 0
            elif i >= na:
                i = na - 1
            idx[a] = i
            if d[a] > 0.0:
                step[a] = 1
                tnext[a] = (lo[a] + (i + 1) * vs[a] - o[a]) / d[a]
            elif d[a] < 0.0:
                step[a] = -1
                tnext[a] = (lo[a] + i * vs[a] - o[a]) / d[a]
            else:
                step[a] = 0
                tnext[a] = np.inf
        f = idx[0] * sx + idx[1] * sy + idx[2]
        t = t0
        while True:
            a = 0
            if tnext[1] < tnext[a]:
                a = 1
            if tnext[2] < tnext[a]:
                a = 2
            te = tnext[a]
            if te > t1:
                te = t1
            if te > t:
                flat[f] = 0
                steps += 1
                t = te
            if tnext[a] >= t1:
                break
            i = idx[a] + step[a]
            if i < 0 or i >= shape[a]:
                break
            idx[a] = i
            f += step[a] * strides[a]
            tnext[a] = (lo[a] + (i + (1 if step[a] > 0 else 0)) * vs[a] - o[a]) / d[a]
    # Occupied last, so that it wins over free.
    for k in range(n):
        inside = True
        f = 0
        for a in range(3):
            pa = points[k, a]
            if not np.isfinite(pa):
                inside = False
                break
            i = np.floor((pa - lo[a]) / vs[a])
            if i < 0 or i >= shape[a]:
                inside = False
                break
            f += int(i) * strides[a]
        if inside:
            flat[f] = 1
    return steps, dropped, rays


def _check_points(points: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {p.shape}")
    if not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
        raise ValueError(f"{name} must be numeric, got dtype {p.dtype}")
    return np.ascontiguousarray(p, dtype=np.float64)


def voxel_occupancy_with_stats(
    points: np.ndarray, origins: np.ndarray, grid: VoxelGrid
) -> tuple[np.ndarray, OccupancyStats]:
    """:func:`voxel_occupancy`, also returning an :class:`OccupancyStats`."""
    if not isinstance(grid, VoxelGrid):
        raise ValueError(f"grid must be a VoxelGrid, got {type(grid).__name__}")
    p = _check_points(points, "points")
    o = np.asarray(origins)
    if o.shape == (3,):
        o = o.reshape(1, 3)
    elif o.ndim != 2 or o.shape != (len(p), 3):
        raise ValueError(f"origins must be (3,) or ({len(p)}, 3) to match the points, got shape {o.shape}")
    o = _check_points(o, "origins")
    out = np.full(grid.shape, UNKNOWN, dtype=np.int8)
    if len(p) == 0:
        return out, OccupancyStats(0, 0, 0, 0)
    steps, dropped, rays = _occupancy_kernel(
        p, o, grid.origin, grid.upper, grid.size, np.asarray(grid.shape, dtype=np.int64), out
    )
    return out, OccupancyStats(len(p), int(dropped), int(rays), int(steps))


def voxel_occupancy(points: np.ndarray, origins: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """Voxel occupancy of a LiDAR sweep.

    Parameters
    ----------
    points : (N, 3) float
        Points in the sample frame, metres.
    origins : (3,) or (N, 3) float
        Ray origin of every point (the LiDAR that measured it, or the camera centre), sample frame, metres.
    grid : VoxelGrid

    Returns
    -------
    (X, Y, Z) int8: 1 occupied (holds a point), 0 free (a segment origin -> point passes through the
    voxel's interior, and it holds no point), -1 unknown. Points or origins with a non-finite coordinate
    are dropped (see :func:`voxel_occupancy_with_stats` for the count).
    """
    return voxel_occupancy_with_stats(points, origins, grid)[0]
