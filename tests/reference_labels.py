"""Brute-force references of the label semantics of ../shared/CONVENTIONS.md, written without occdata.

Nothing here imports ``occdata.labels``: the formulas are written again from the contract, as slowly and
plainly as affordable, so that a test comparing them with occdata checks the semantics and not a copy of the
implementation.

- Depth bins: the bin index is computed in exact arithmetic (``fractions.Fraction`` for UD and LID, 60-digit
  ``decimal`` logarithms for SID) on the exact binary values of the floats given, so it is the contract's
  ``floor(formula)`` without rounding; float code can only differ from it within a few ulps of a bin edge.
- Depth-index map: project with K by the homogeneous division ``(u, v, 1) ~ K p``, pixel
  ``(floor(v + 0.5), floor(u + 0.5))`` inside the image, then one Python loop over those points: cell
  ``(r // s, c // s)``, smallest valid bin.
- Frustum occupancy: three nested loops.
- Voxel occupancy: for every segment, the parameters t of its crossings with EVERY plane of the grid (plus
  t = 0 and t = 1) are sorted; each consecutive pair ta < tb whose midpoint lies in the open grid box and in
  no grid plane marks the voxel of that midpoint free (the segment passes through that voxel's interior
  there); each point marks its own voxel occupied, and occupied wins. A segment lying in a grid plane
  passes through no voxel interior (its midpoints lie on the plane), and a zero-length segment
  (point == origin) marks nothing free.

Also a few lines that read the KITTI files (calib, velodyne, label_2, the PNG header) without occdata.
"""

from __future__ import annotations

import math
import struct
from decimal import Decimal, localcontext
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

UNKNOWN, FREE, OCCUPIED = -1, 0, 1
DEPTH_MODES = ("UD", "LID", "SID")


class RefStats(NamedTuple):
    """What :func:`ref_voxel_occupancy` found.

    n_dropped : points with a non-finite coordinate in the point or its origin; n_rays_in_grid : segments
    that pass through at least one voxel interior; n_steps : (segment, voxel) passages, summed.
    """

    n_dropped: int
    n_rays_in_grid: int
    n_steps: int


# --------------------------------------------------------------------------------------------------------
# KITTI files


def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray]:
    """Parse a KITTI ``calib/*.txt``: P0..P3 (3, 4), R0_rect (3, 3), Tr_velo_to_cam (3, 4), float64."""
    shapes = {
        "P0": (3, 4),
        "P1": (3, 4),
        "P2": (3, 4),
        "P3": (3, 4),
        "R0_rect": (3, 3),
        "Tr_velo_to_cam": (3, 4),
    }
    out: dict[str, np.ndarray] = {}
    for line in Path(path).read_text().splitlines():
        if ":" not in line:
            continue
        key, values = line.split(":", 1)
        if key.strip() in shapes:
            out[key.strip()] = np.array([float(v) for v in values.split()]).reshape(shapes[key.strip()])
    missing = set(shapes) - set(out)
    if missing:
        raise ValueError(f"{path}: missing {sorted(missing)}")
    return out


def read_kitti_velodyne(path: str | Path) -> np.ndarray:
    """(N, 3) float64 velodyne xyz of a KITTI ``velodyne/*.bin`` (float32 x, y, z, reflectance)."""
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)[:, :3].astype(np.float64)


def read_kitti_labels(path: str | Path) -> dict[str, np.ndarray]:
    """The objects of a KITTI ``label_2/*.txt`` except DontCare.

    Returns bbox (M, 4) x1 y1 x2 y2, dimensions_hwl (M, 3), location (M, 3), rotation_y (M,), alpha (M,).
    """
    rows = [line.split() for line in Path(path).read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r[0] != "DontCare"]
    a = np.array([[float(v) for v in r[1:15]] for r in rows], dtype=np.float64).reshape(-1, 14)
    return {
        "alpha": a[:, 2],
        "bbox": a[:, 3:7],
        "dimensions_hwl": a[:, 7:10],
        "location": a[:, 10:13],
        "rotation_y": a[:, 13],
    }


def png_size(path: str | Path) -> tuple[int, int]:
    """(H, W) of a PNG, from its IHDR chunk."""
    head = Path(path).read_bytes()[:24]
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a PNG")
    w, h = struct.unpack(">II", head[16:24])
    return int(h), int(w)


def velo_to_cam(calib: dict[str, np.ndarray]) -> np.ndarray:
    """(4, 4) velodyne -> image-2 camera, ``[I | K^-1 P2[:, 3]] R0_rect Tr_velo_to_cam`` (CONVENTIONS.md)."""
    K = calib["P2"][:, :3]
    rect_to_cam = np.eye(4)
    rect_to_cam[:3, 3] = np.linalg.solve(K, calib["P2"][:, 3])
    r0 = np.eye(4)
    r0[:3, :3] = calib["R0_rect"]
    tr = np.vstack([calib["Tr_velo_to_cam"], [0.0, 0.0, 0.0, 1.0]])
    return rect_to_cam @ r0 @ tr


def affine_terms(M: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N, 3) float64 ``M[:3, :3] p + M[:3, 3]`` of (N, 3) points, M (3, 4) or (4, 4), written out term by term
    (elementwise products and sums in one order): no BLAS kernel, whose order or FMA may differ by machine, so an
    exact comparison made with it passes or fails alike everywhere."""
    M = np.asarray(M, dtype=np.float64)
    q = np.asarray(p, dtype=np.float64)
    return q[:, 0:1] * M[:3, 0] + q[:, 1:2] * M[:3, 1] + q[:, 2:3] * M[:3, 2] + M[:3, 3]


def rigid_inverse_terms(T: np.ndarray) -> np.ndarray:
    """(4, 4) inverse of a rigid transform, ``[R^T | -R^T t]``, written out term by term (no LAPACK)."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -(R[0] * t[0] + R[1] * t[1] + R[2] * t[2])
    return out


def compose_terms(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(4, 4) ``A B`` of two 4 x 4 transforms, written out term by term (no BLAS)."""
    A, B = np.asarray(A, dtype=np.float64), np.asarray(B, dtype=np.float64)
    return A[:, 0:1] * B[0] + A[:, 1:2] * B[1] + A[:, 2:3] * B[2] + A[:, 3:4] * B[3]


# --------------------------------------------------------------------------------------------------------
# Depth bins


def _ln(x: Decimal) -> Decimal:
    return x.ln()


def ref_depth_bin(depth: float, mode: str, num_bins: int, depth_min: float, depth_max: float) -> int:
    """The contract's bin index of one depth, in exact arithmetic; -1 if invalid.

    UD: floor((d - dmin) D / (dmax - dmin)). LID: floor(-0.5 + 0.5 sqrt(1 + 8 (d - dmin) / bin)) with
    bin = 2 (dmax - dmin) / (D (1 + D)), i.e. the largest k with k (k + 1) <= 2 (d - dmin) / bin (no index if
    the square root's argument is below 1, which puts the index below 0). SID: floor(D (ln(1 + d) -
    ln(1 + dmin)) / (ln(1 + dmax) - ln(1 + dmin))). Valid iff finite and in [0, D).
    """
    mode = mode.upper()
    if mode not in DEPTH_MODES:
        raise ValueError(f"unknown mode {mode!r}")
    d = float(depth)
    if not math.isfinite(d):
        return -1
    n = int(num_bins)
    fd, lo, hi = Fraction(d), Fraction(float(depth_min)), Fraction(float(depth_max))
    if mode == "UD":
        k = math.floor((fd - lo) * n / (hi - lo))
    elif mode == "LID":
        q = 2 * (fd - lo) * n * (n + 1) / (2 * (hi - lo))  # 2 (d - dmin) / bin
        if q < 0:
            return -1
        k = int(math.isqrt(int(4 * q) + 1) // 2)  # a close guess, corrected exactly below
        while k > 0 and k * (k + 1) > q:
            k -= 1
        while (k + 1) * (k + 2) <= q:
            k += 1
    else:
        if d <= -1.0:
            return -1
        with localcontext() as ctx:
            ctx.prec = 60
            one = Decimal(1)
            a = _ln(one + Decimal(d)) - _ln(one + Decimal(float(depth_min)))
            b = _ln(one + Decimal(float(depth_max))) - _ln(one + Decimal(float(depth_min)))
            k = math.floor(Decimal(n) * a / b)
    return int(k) if 0 <= k < n else -1


def ref_continuous_index(depth: float, mode: str, num_bins: int, depth_min: float, depth_max: float) -> float:
    """The contract's real-valued bin coordinate (before floor), in 60-digit decimal arithmetic (NaN: NaN)."""
    n = int(num_bins)
    if math.isnan(depth):
        return math.nan
    with localcontext() as ctx:
        ctx.prec = 60
        d, lo, hi = Decimal(float(depth)), Decimal(float(depth_min)), Decimal(float(depth_max))
        if mode.upper() == "UD":
            return float((d - lo) / ((hi - lo) / n))
        if mode.upper() == "LID":
            size = 2 * (hi - lo) / (n * (1 + n))
            arg = 1 + 8 * (d - lo) / size
            return float(-Decimal("0.5") + Decimal("0.5") * arg.sqrt()) if arg >= 0 else math.nan
        if d <= -1:
            return math.nan
        one = Decimal(1)
        return float(n * (_ln(one + d) - _ln(one + lo)) / (_ln(one + hi) - _ln(one + lo)))


def ref_depth_bins(depths, mode: str, num_bins: int, depth_min: float, depth_max: float) -> np.ndarray:
    """:func:`ref_depth_bin` of every depth, int64 with the input's shape.

    For speed the formula is first evaluated in float64 (written again from CONVENTIONS.md); every depth
    whose float index lies within 1e-6 of an integer (a bin edge) is then recomputed exactly. Float64
    evaluation is off by far less than 1e-6 bins, so the result is the exact one everywhere.
    """
    d = np.asarray(depths, dtype=np.float64)
    flat = d.reshape(-1)
    n = int(num_bins)
    lo, hi = float(depth_min), float(depth_max)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if mode.upper() == "UD":
            c = (flat - lo) * n / (hi - lo)
        elif mode.upper() == "LID":
            c = -0.5 + 0.5 * np.sqrt(1.0 + 4.0 * n * (n + 1) * (flat - lo) / (hi - lo))
        else:
            c = n * (np.log(1.0 + flat) - math.log(1.0 + lo)) / (math.log(1.0 + hi) - math.log(1.0 + lo))
    k = np.floor(c)
    out = np.where(np.isfinite(c) & (k >= 0) & (k < n), k, -1).astype(np.int64)
    with np.errstate(invalid="ignore"):
        near = ~np.isfinite(c) | (np.abs(c - np.rint(c)) < 1e-6) | (np.abs(flat) > 1e12) | (np.abs(flat) < 1e-12)
    for i in np.flatnonzero(near):
        out[i] = ref_depth_bin(float(flat[i]), mode, n, lo, hi)
    return out.reshape(d.shape)


# --------------------------------------------------------------------------------------------------------
# Depth-index map and frustum occupancy


def ref_pixels(p: np.ndarray, K: np.ndarray, image_size: tuple[int, int]):
    """(row, col, ok) of camera-frame points (N, 3): the projection (u, v, 1) ~ K p, vectorised, then the pixel
    (floor(v + 0.5), floor(u + 0.5)); ``ok`` where the point is finite, in front and inside the image.

    K p is written out term by term (elementwise products and sums in one order), not as a matrix product: a
    BLAS kernel's summation order or FMA may differ by machine, and a pixel's edge is decided by the last bit."""
    h, w = image_size
    Km = np.asarray(K, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        hom = p[:, 0:1] * Km[:, 0] + p[:, 1:2] * Km[:, 1] + p[:, 2:3] * Km[:, 2]
        u, v = hom[:, 0] / hom[:, 2], hom[:, 1] / hom[:, 2]
        ok = np.all(np.isfinite(p), axis=1) & (p[:, 2] > 0) & np.isfinite(u) & np.isfinite(v)
        r = np.where(ok, np.floor(v + 0.5), -1.0)
        c = np.where(ok, np.floor(u + 0.5), -1.0)
    return r, c, ok & (r >= 0) & (r < h) & (c >= 0) & (c < w)


def ref_depth_index_map(
    points_cam: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    stride: int,
    mode: str,
    num_bins: int,
    depth_min: float,
    depth_max: float,
    bins_of_points: np.ndarray | None = None,
) -> np.ndarray:
    """Smallest valid bin of the points of each (ceil(H/s), ceil(W/s)) cell, -1 if none; int16, by a loop.

    ``bins_of_points`` (N,) may give the precomputed :func:`ref_depth_bins` of the points' depths (z).
    """
    h, w = int(image_size[0]), int(image_size[1])
    s = int(stride)
    hf, wf = (h + s - 1) // s, (w + s - 1) // s
    out = np.full((hf, wf), -1, dtype=np.int16)
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    r, c, ok = ref_pixels(p, K, (h, w))
    for i in np.flatnonzero(ok):
        if bins_of_points is not None:
            k = int(bins_of_points[i])
        else:
            k = ref_depth_bin(float(p[i, 2]), mode, num_bins, depth_min, depth_max)
        if k < 0:
            continue
        ri, ci = int(r[i]) // s, int(c[i]) // s
        if out[ri, ci] < 0 or k < out[ri, ci]:
            out[ri, ci] = k
    return out


def ref_frustum_occupancy(depth_index: np.ndarray, num_bins: int) -> np.ndarray:
    """(D, Hf, Wf) int8: 1 at d == index, 0 for d < index (index >= 0), -1 otherwise; by loops."""
    di = np.asarray(depth_index)
    hf, wf = di.shape
    out = np.full((int(num_bins), hf, wf), -1, dtype=np.int8)
    for d in range(int(num_bins)):
        for i in range(hf):
            for j in range(wf):
                k = int(di[i, j])
                if k >= 0 and d == k:
                    out[d, i, j] = 1
                elif k >= 0 and d < k:
                    out[d, i, j] = 0
    return out


# --------------------------------------------------------------------------------------------------------
# Voxel occupancy


def grid_shape(range_min, range_max, voxel_size) -> tuple[int, int, int]:
    """(X, Y, Z) = round((range_max - range_min) / voxel_size)."""
    lo, hi, vs = (np.asarray(v, dtype=np.float64).reshape(3) for v in (range_min, range_max, voxel_size))
    return tuple(int(round(float(n))) for n in (hi - lo) / vs)


def ref_voxel_occupancy(
    points: np.ndarray,
    origins: np.ndarray,
    range_min,
    range_max,
    voxel_size,
    batch: int = 2048,
) -> tuple[np.ndarray, RefStats]:
    """Voxel occupancy by sorting every segment's crossings with every grid plane.

    Parameters
    ----------
    points : (N, 3) float, sample frame.
    origins : (3,) or (N, 3) ray origins.
    range_min, range_max, voxel_size : the grid (3 values each; a scalar voxel size applies to all axes).
    batch : rays per vectorised batch.

    Returns
    -------
    (X, Y, Z) int8 labels and a :class:`RefStats`. A point with a non-finite coordinate, in itself or in its
    origin, is dropped: it contributes nothing, neither free space nor its own voxel.
    """
    lo = np.asarray(range_min, dtype=np.float64).reshape(3)
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,)).copy()
    shape = grid_shape(lo, range_max, vs)
    n_axis = np.asarray(shape)
    planes = [lo[a] + np.arange(shape[a] + 1) * vs[a] for a in range(3)]  # plane i of axis a: lo + i vs
    upper = np.array([planes[a][-1] for a in range(3)])
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(origins, dtype=np.float64)
    o = np.broadcast_to(o.reshape(1, 3), p.shape) if o.size == 3 else o.reshape(-1, 3)
    keep = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(o), axis=1)
    n_dropped = int(np.count_nonzero(~keep))
    p, o = p[keep], o[keep]
    free = np.zeros(shape, dtype=bool)
    n_rays = n_steps = 0
    # A segment whose bounding box misses the grid box cannot pass through a voxel: skip it (speed only).
    reach = np.all((np.maximum(p, o) > lo) & (np.minimum(p, o) < upper), axis=1) & np.any(p != o, axis=1)
    pr, orr = p[reach], o[reach]
    for start in range(0, len(pr), batch):
        pb, ob = pr[start : start + batch], orr[start : start + batch]
        d = pb - ob
        ts = [np.zeros((len(pb), 1)), np.ones((len(pb), 1))]
        with np.errstate(divide="ignore", invalid="ignore"):
            for a in range(3):
                t = (planes[a][None, :] - ob[:, a : a + 1]) / d[:, a : a + 1]
                ts.append(np.where(np.isfinite(t) & (t > 0) & (t < 1), t, 1.0))
        t = np.sort(np.concatenate(ts, axis=1), axis=1)
        ta, tb = t[:, :-1], t[:, 1:]
        mid = (ta + tb) / 2
        ok = tb > ta
        f = np.empty(mid.shape + (3,), dtype=np.int64)
        for a in range(3):
            x = ob[:, a : a + 1] + mid * d[:, a : a + 1]
            ok &= (x > lo[a]) & (x < upper[a])
            # The midpoint lies in a plane of this axis only if the segment does (d = 0 there): then it
            # passes through no voxel interior. For d != 0 the open interval between consecutive crossings
            # holds no plane of this axis.
            k = np.clip(np.rint((x - lo[a]) / vs[a]), 0, shape[a]).astype(np.int64)
            ok &= x != planes[a][k]
            fa = np.floor((x - lo[a]) / vs[a])
            ok &= (fa >= 0) & (fa < shape[a])
            f[..., a] = np.where(ok, fa, 0)
        n_rays += int(np.count_nonzero(ok.any(axis=1)))
        n_steps += int(np.count_nonzero(ok))
        idx = f[ok]
        free[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    out = np.full(shape, UNKNOWN, dtype=np.int8)
    out[free] = FREE
    f = np.floor((p - lo) / vs)
    inside = np.all((f >= 0) & (f < n_axis), axis=1)
    idx = f[inside].astype(np.int64)
    out[idx[:, 0], idx[:, 1], idx[:, 2]] = OCCUPIED
    return out, RefStats(n_dropped, n_rays, n_steps)


# --------------------------------------------------------------------------------------------------------
# A KITTI frame for the tests (this part uses occdata.geometry, the code that builds the sample frame)


class KittiSample(NamedTuple):
    """One real KITTI frame: its raw files and its sample frame."""

    calib: dict[str, np.ndarray]
    frame: object  # occdata.geometry.KittiFrame
    points_velo: np.ndarray  # (N, 3)
    points_frame: np.ndarray  # (N, 3) sample frame
    image_size: tuple[int, int]  # (H, W) of image_2
    labels: dict[str, np.ndarray]


def load_kitti_sample(root: str | Path, frame_id: str, split: str = "training") -> KittiSample:
    """Read calib, velodyne, label_2 and the image size of a frame; map the points to the sample frame."""
    from occdata.geometry import KittiCalibration, kitti_frame, transform_points

    base = Path(root) / split
    calib = read_kitti_calib(base / "calib" / f"{frame_id}.txt")
    frame = kitti_frame(KittiCalibration(**calib))
    velo = read_kitti_velodyne(base / "velodyne" / f"{frame_id}.bin")
    label_path = base / "label_2" / f"{frame_id}.txt"
    labels = read_kitti_labels(label_path) if label_path.exists() else {}
    return KittiSample(
        calib=calib,
        frame=frame,
        points_velo=velo,
        points_frame=transform_points(frame.lidar_to_frame, velo),
        image_size=png_size(base / "image_2" / f"{frame_id}.png"),
        labels=labels,
    )


def ref_depth_map(points_cam: np.ndarray, K: np.ndarray, image_size: tuple[int, int], valid=None) -> np.ndarray:
    """Smallest z of the points of each pixel, 0 where none; (H, W) float32, by a loop.

    ``valid`` (H, W) bool: the pixels that may hold a point (the image's content after a zoom-out); default all.
    """
    h, w = int(image_size[0]), int(image_size[1])
    best = np.full((h, w), np.inf)
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    r, c, ok = ref_pixels(p, K, (h, w))
    for i in np.flatnonzero(ok):
        ri, ci = int(r[i]), int(c[i])
        if valid is not None and not valid[ri, ci]:
            continue
        best[ri, ci] = min(best[ri, ci], p[i, 2])
    return np.where(np.isinf(best), 0.0, best).astype(np.float32)
