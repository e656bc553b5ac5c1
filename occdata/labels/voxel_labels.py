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


# Far below the largest double: with every coordinate (points, origins, grid planes) under this in magnitude,
# a plane minus an origin and a point minus an origin are finite, so no crossing parameter is NaN and the
# crossings along one axis are non-decreasing (rounding is monotone). The fast walk relies on both.
_SAFE = 1e300
# Rays whose set-up is done before any of them is walked: the walks then run back to back in _walk_batch.
_BATCH = 64


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _plane_base(st, i, n, forward, reverse):  # pragma: no cover - compiled
    """Where the walk of one axis from voxel i reads its planes: crossing k lies on ``table[base + k]``.

    ``forward`` and ``reverse`` are the offsets of the axis's planes in ascending and descending order in the
    table, so that the walk reads upwards whatever the direction (and the same floats as ``planes[...]``).
    """
    if st > 0:
        return forward + i + 1
    if st < 0:
        return reverse + n - i
    return forward


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _crossings_before(table, base, o, d, st, i, n, t1, lo, inv_vs):  # pragma: no cover - compiled
    """How many crossings of one axis the walk passes and goes on: those before t1 that stay in the grid.

    The count is exact: estimated from the voxel of the segment's end, then checked against the crossing
    parameters themselves (the same ``(table[base + k] - o) / d``), which are non-decreasing in k.
    """
    if st == 0:
        return 0
    last = n - 1 - i if st > 0 else i  # crossing ``last`` leaves the grid
    est = np.abs(np.floor((o + t1 * d - lo) * inv_vs) - i)
    k = int(est) if est < last else last
    while k > 0 and not (table[np.uint64(base + k - 1)] - o) / d < t1:
        k -= 1
    while k < last and (table[np.uint64(base + k)] - o) / d < t1:
        k += 1
    return k


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _walk(
    flat, table, f, t, t1, tnx, tny, tnz, ox, oy, oz, dx, dy, dz, bx, by, bz, lx, ly, lz, dfx, dfy, dfz
):  # pragma: no cover - compiled
    """The traversal of one segment whose crossing counts are known; number of voxels marked free.

    Same voxels, same choices and the same crossing parameters as the plain loop of :func:`_walk_exact`; the
    work per step is less:
    - the walk of axis a stops at a precomputed plane index l_a (:func:`_crossings_before`) instead of
      testing t1 and the grid bounds at every step: reaching it is the step whose crossing is >= t1 or leaves
      the grid, the last one;
    - each axis keeps its next crossing AND the one after (nn*): the division for a crossing is started one
      step of that axis early, off the compare that chooses the axis, so a mispredicted choice is resolved
      sooner (the same operands: the same floats);
    - x is chosen against min(tny, tnz), which changes only on y and z steps (tnx <= tny and tnx <= tnz);
    - the steps are counted as (crossings passed - voxels not marked), so marking costs no increment.
    """
    qx, qy, qz = bx, by, bz
    nnx = (table[np.uint64(qx + 1)] - ox) / dx
    nny = (table[np.uint64(qy + 1)] - oy) / dy
    nnz = (table[np.uint64(qz + 1)] - oz) / dz
    unmarked = 0
    myz = min(tny, tnz)
    while True:
        if tnx <= myz:
            if qx == lx:
                tn = tnx
                break
            if tnx > t:
                flat[np.uint64(f)] = 0
                t = tnx
            else:
                unmarked += 1
            f += dfx
            qx += 1
            tnx = nnx
            nnx = (table[np.uint64(qx + 1)] - ox) / dx
        elif tny <= tnz:
            if qy == ly:
                tn = tny
                break
            if tny > t:
                flat[np.uint64(f)] = 0
                t = tny
            else:
                unmarked += 1
            f += dfy
            qy += 1
            tny = nny
            nny = (table[np.uint64(qy + 1)] - oy) / dy
            myz = min(tny, tnz)
        else:
            if qz == lz:
                tn = tnz
                break
            if tnz > t:
                flat[np.uint64(f)] = 0
                t = tnz
            else:
                unmarked += 1
            f += dfz
            qz += 1
            tnz = nnz
            nnz = (table[np.uint64(qz + 1)] - oz) / dz
            myz = min(tny, tnz)
    steps = (qx - bx) + (qy - by) + (qz - bz) - unmarked
    # the last step: its crossing is >= t1 (the segment ends in this voxel) or leaves the grid
    te = tn if tn < t1 else t1
    if te > t:
        flat[np.uint64(f)] = 0
        steps += 1
    return steps


# Not inlined: a function of its own keeps the walk's state in registers (inlined into the kernel, the many
# values of the set-up loop were spilled inside the walk), and it runs the walks of a batch back to back.
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _walk_batch(flat, table, fp, ip, cnt):  # pragma: no cover - compiled
    steps = 0
    for r in range(cnt):
        steps += _walk(
            flat, table, ip[r, 0], fp[r, 0], fp[r, 1], fp[r, 2], fp[r, 3], fp[r, 4], fp[r, 5], fp[r, 6], fp[r, 7],
            fp[r, 8], fp[r, 9], fp[r, 10], ip[r, 1], ip[r, 2], ip[r, 3], ip[r, 4], ip[r, 5], ip[r, 6], ip[r, 7],
            ip[r, 8], ip[r, 9],
        )  # fmt: skip
    return steps


# error_model="numpy": no ZeroDivisionError test per division (every divisor here is non-zero by construction,
# but for the unused crossing after next of an axis the segment does not cross);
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
    # The fast walk's table: the planes of each axis ascending and descending, each padded so that the walk
    # may read the crossing after the last one it uses.
    pad = 5
    x_up, x_down = 0, nx + pad
    y_up, y_down = 2 * (nx + pad), 2 * (nx + pad) + ny + pad
    z_up, z_down = 2 * (nx + ny + 2 * pad), 2 * (nx + ny + 2 * pad) + nz + pad
    table = np.zeros(z_down + nz + pad)
    table[x_up : x_up + nx + 1] = planes_x
    table[x_down : x_down + nx + 1] = planes_x[::-1]
    table[y_up : y_up + ny + 1] = planes_y
    table[y_down : y_down + ny + 1] = planes_y[::-1]
    table[z_up : z_up + nz + 1] = planes_z
    table[z_down : z_down + nz + 1] = planes_z[::-1]
    safe_grid = np.max(np.abs(table)) < _SAFE
    # one row per ray of a batch: the fast walk's floats and integers
    fp = np.empty((_BATCH, 11))
    ip = np.empty((_BATCH, 10), dtype=np.int64)
    steps = 0
    dropped = 0
    rays = 0
    for k0 in range(0, n, _BATCH):
        cnt = 0
        for k in range(k0, min(n, k0 + _BATCH)):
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
            if not (safe_grid and max(abs(ox), abs(oy), abs(oz), abs(px), abs(py), abs(pz)) < _SAFE):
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
                continue
            bx = _plane_base(stx, ix, nx, x_up, x_down)
            by = _plane_base(sty, iy, ny, y_up, y_down)
            bz = _plane_base(stz, iz, nz, z_up, z_down)
            # (the estimate in _crossings_before may multiply by 1 / vs: it is checked exactly)
            fp[cnt, 0], fp[cnt, 1], fp[cnt, 2], fp[cnt, 3], fp[cnt, 4] = t0, t1, tnx, tny, tnz
            fp[cnt, 5], fp[cnt, 6], fp[cnt, 7], fp[cnt, 8], fp[cnt, 9], fp[cnt, 10] = ox, oy, oz, dx, dy, dz
            ip[cnt, 0], ip[cnt, 1], ip[cnt, 2], ip[cnt, 3] = f, bx, by, bz
            ip[cnt, 4] = bx + _crossings_before(table, bx, ox, dx, stx, ix, nx, t1, lox, 1.0 / vsx)
            ip[cnt, 5] = by + _crossings_before(table, by, oy, dy, sty, iy, ny, t1, loy, 1.0 / vsy)
            ip[cnt, 6] = bz + _crossings_before(table, bz, oz, dz, stz, iz, nz, t1, loz, 1.0 / vsz)
            ip[cnt, 7], ip[cnt, 8], ip[cnt, 9] = stx * sx, sty * sy, stz
            cnt += 1
        # Marking free is idempotent and occupied comes after every walk: the order of the walks is free.
        steps += _walk_batch(flat, table, fp, ip, cnt)
    # Occupied last, so that it wins over free. A point whose origin is not finite is dropped entirely.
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
