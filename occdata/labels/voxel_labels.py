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

from occdata.geometry.slab import clip_to_slab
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


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _axis_setup(o, d, t0, lo, vs, n):  # pragma: no cover - compiled
    """Entry index, step and first crossing parameter of one axis, for the point at t0."""
    i = int(np.floor((o + t0 * d - lo) / vs))
    # the entry point lies on the box boundary when the segment starts outside: clamp into the grid
    if i < 0:
        i = 0
    elif i >= n:
        i = n - 1
    if d > 0.0:
        return i, 1, (lo + (i + 1) * vs - o) / d
    if d < 0.0:
        return i, -1, (lo + i * vs - o) / d
    return i, 0, np.inf


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clip(o, d, lo, hi, vs, t0, t1):  # pragma: no cover - compiled
    """Clip the parameter interval (t0, t1) of o + t d to the slab lo < x < hi (t0 >= t1: empty).

    A segment parallel to the slab that lies in one of its grid planes passes through no voxel's interior.
    """
    if d == 0.0:
        if lo < o < hi and lo + np.round((o - lo) / vs) * vs != o:
            return t0, t1
        return 1.0, 0.0
    return clip_to_slab(o, d, lo, hi, t0, t1)


# error_model="numpy": no ZeroDivisionError test per division (every divisor here is non-zero by construction);
# indices are cast to unsigned so that numba emits no negative-index wraparound per store (benchmarks/README.md,
# labels.py: what made the kernel faster).
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _occupancy_kernel(points, origins, lo, hi, vs, shape, out):  # pragma: no cover - compiled
    n = points.shape[0]
    per_point_origin = origins.shape[0] != 1
    nx, ny, nz = shape[0], shape[1], shape[2]
    lox, loy, loz = lo[0], lo[1], lo[2]
    vsx, vsy, vsz = vs[0], vs[1], vs[2]
    sx = ny * nz
    sy = nz
    flat = out.reshape(-1)
    # Plane positions looked up, not recomputed: the same floats (lo + i * vs) off the step's critical path.
    planes_x = lox + np.arange(nx + 1) * vsx
    planes_y = loy + np.arange(ny + 1) * vsy
    planes_z = loz + np.arange(nz + 1) * vsz
    steps = 0
    dropped = 0
    rays = 0
    for k in range(n):
        j = k if per_point_origin else 0
        ox, oy, oz = origins[j, 0], origins[j, 1], origins[j, 2]
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        if not (
            np.isfinite(px)
            and np.isfinite(py)
            and np.isfinite(pz)
            and np.isfinite(ox)
            and np.isfinite(oy)
            and np.isfinite(oz)
        ):
            dropped += 1
            continue
        dx, dy, dz = px - ox, py - oy, pz - oz
        # Clip the open segment o + t d, t in (0, 1), to the grid box (slab method).
        t0, t1 = _clip(ox, dx, lox, hi[0], vsx, 0.0, 1.0)
        t0, t1 = _clip(oy, dy, loy, hi[1], vsy, t0, t1)
        t0, t1 = _clip(oz, dz, loz, hi[2], vsz, t0, t1)
        if t0 >= t1:
            continue
        rays += 1
        ix, stx, tnx = _axis_setup(ox, dx, t0, lox, vsx, nx)
        iy, sty, tny = _axis_setup(oy, dy, t0, loy, vsy, ny)
        iz, stz, tnz = _axis_setup(oz, dz, t0, loz, vsz, nz)
        f = ix * sx + iy * sy + iz
        t = t0
        # Crossing parameters are recomputed from the plane positions (not accumulated) so that rounding
        # does not drift along long rays; a voxel is marked only if the segment spends t > 0 inside it.
        while True:
            if tnx <= tny and tnx <= tnz:
                te = tnx if tnx < t1 else t1
                if te > t:
                    flat[np.uint64(f)] = 0
                    steps += 1
                    t = te
                if tnx >= t1:
                    break
                ix += stx
                if ix < 0 or ix >= nx:
                    break
                f += stx * sx
                tnx = (planes_x[np.uint64(ix + (stx > 0))] - ox) / dx
            elif tny <= tnz:
                te = tny if tny < t1 else t1
                if te > t:
                    flat[np.uint64(f)] = 0
                    steps += 1
                    t = te
                if tny >= t1:
                    break
                iy += sty
                if iy < 0 or iy >= ny:
                    break
                f += sty * sy
                tny = (planes_y[np.uint64(iy + (sty > 0))] - oy) / dy
            else:
                te = tnz if tnz < t1 else t1
                if te > t:
                    flat[np.uint64(f)] = 0
                    steps += 1
                    t = te
                if tnz >= t1:
                    break
                iz += stz
                if iz < 0 or iz >= nz:
                    break
                f += stz
                tnz = (planes_z[np.uint64(iz + (stz > 0))] - oz) / dz
    # Occupied last, so that it wins over free.
    _mark_occupied(points, origins, lo, vs, shape, flat)
    return steps, dropped, rays


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mark_occupied(points, origins, lo, vs, shape, flat):  # pragma: no cover - compiled
    """Mark 1 the voxel of every finite point of finite origin (a point whose origin is not finite is dropped
    entirely, as its ray is)."""
    n = points.shape[0]
    per_point_origin = origins.shape[0] != 1
    nx, ny, nz = shape[0], shape[1], shape[2]
    lox, loy, loz = lo[0], lo[1], lo[2]
    vsx, vsy, vsz = vs[0], vs[1], vs[2]
    sx = ny * nz
    sy = nz
    for k in range(n):
        j = k if per_point_origin else 0
        px, py, pz = points[k, 0], points[k, 1], points[k, 2]
        if not (
            np.isfinite(px)
            and np.isfinite(py)
            and np.isfinite(pz)
            and np.isfinite(origins[j, 0])
            and np.isfinite(origins[j, 1])
            and np.isfinite(origins[j, 2])
        ):
            continue
        fx = np.floor((px - lox) / vsx)
        fy = np.floor((py - loy) / vsy)
        fz = np.floor((pz - loz) / vsz)
        if 0 <= fx < nx and 0 <= fy < ny and 0 <= fz < nz:
            flat[int(fx) * sx + int(fy) * sy + int(fz)] = 1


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
