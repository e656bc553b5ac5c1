"""The points of a Waymo record, fast: range images -> (N, 4) float32 in one compiled pass, and the selection.

:func:`.range_image.range_image_to_points` is the readable reference (numpy, every attribute); the converter
needs fewer attributes of many more points, so here:

- :func:`frame_points` writes x, y, z (vehicle frame at the frame's timestamp), intensity and the laser row
  of every return pixel straight into one preallocated array, laser by laser, with the SAME float64
  arithmetic as the reference in the same order (the per-column tables ``a``, ``b``, ``o`` and the per-row
  ``cos``/``sin`` of the inclination are the reference's; the tests check bit equality), optionally rounding
  x, y, z to a power-of-two quantum in the same pass;
- :func:`point_flags` tells, per point, whether its segment from its ray origin reaches a label set's voxel
  grid, and whether it projects into a window around the stored image within that set's depth range: the
  only points that can change that set's labels (CONVENTIONS.md: a point outside the image or the depth
  range is ignored by the depth index; a segment that misses the grid frees and occupies nothing).

Both are pure functions of their inputs; the kernels are numba-compiled (``cache=True``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from occdata.geometry import invert
from occdata.geometry.fixed_order import cos, sin
from occdata.geometry.slab import clip_to_slab
from occdata.labels import LabelConfig

from .model import WaymoFrame
from .range_image import beam_inclinations, check_scans, column_azimuths, range_image_to_points, sensor_to_frame_time

__all__ = [
    "CAMERA_WINDOW_MARGIN",
    "FINITE",
    "SELECTIONS",
    "Selected",
    "SelectionGeometry",
    "camera_bit",
    "frame_points",
    "grid_bit",
    "point_flags",
    "round_mantissa",
    "select_points",
    "selection_bits",
    "selection_mask",
]

SELECTIONS = ("grid", "camera", "all")
"""Which points a record stores (``RecordOptions.points``): see :func:`selection_mask`."""

CAMERA_WINDOW_MARGIN = 0.5
"""The camera window is the stored image grown by this fraction of its width and height on every side: the
default ``RandomCropScale`` (window up to 1.4 W wide, centre shifted up to 0.2 W) warps pixels up to 0.4 W
beyond the image's sides into the training image (zero-filled there), and recomputes the depth index from
the stored points after the warp; the points there must be stored for that depth index to be the one an
all-points store gives."""

_GRID_MARGIN = 1e-3
"""Metres added to every side of a grid for the segment test: the test runs on the stored float32 values
with float64 arithmetic like the labels do, so its only disagreement with the voxel kernel is rounding
(~1e-12 m); the margin makes the selection conservative (a point kept in doubt is harmless)."""

_DEPTH_MARGIN = 1e-3
"""Metres added to both ends of a depth range for the camera test (same reason)."""

FINITE = 1
"""Bit 0 of :func:`point_flags`: the point's coordinates are finite (a non-finite point is never stored)."""

MAX_LABEL_SETS = 15


def grid_bit(s: int) -> int:
    """The :func:`point_flags` bit of label set ``s``'s grid test."""
    return 1 << (1 + 2 * s)


def camera_bit(s: int) -> int:
    """The :func:`point_flags` bit of label set ``s``'s camera test."""
    return 1 << (2 + 2 * s)


# ----------------------------------------------------------------------------------------------------------
# Range images -> points


@numba.njit(cache=True, nogil=True)
def _points_kernel(ri, ci, si, a, b, o, quantum, laser_row, out, laser_out, start):  # pragma: no cover
    """Write the points of one range image into ``out[start:]``; return the next free row.

    ri (H, W, C) float32; ci, si (H,) float64 cos/sin of the row inclinations; a, b, o (W, 3) float64
    per-column tables (see :func:`_column_tables`); quantum float32 (0: none); out (N, 4) float32;
    laser_out (N,) uint8.
    """
    H, W, C = ri.shape
    k = start
    for r in range(H):
        cr = ci[r]
        sr = si[r]
        for c in range(W):
            rng = ri[r, c, 0]
            if rng > 0:
                rr = np.float64(rng)
                u = cr * rr
                v = sr * rr
                for j in range(3):
                    x = np.float32(u * a[c, j] + v * b[c, j] + o[c, j])
                    if quantum > 0:
                        x = np.float32(np.rint(x / quantum) * quantum)
                    out[k, j] = x
                out[k, 3] = ri[r, c, 1] if C > 1 else np.float32(0.0)
                laser_out[k] = laser_row
                k += 1
    return k


def _column_tables(range_image: np.ndarray, calib, pixel_pose, frame_pose, source):
    """(ci, si, a, b, o) of one return, or None when the pixel poses vary within columns.

    With d = (cos az cos incl, sin az cos incl, sin incl) the beam direction and [M | o] the LiDAR -> vehicle
    transform of the column, p = r cos(incl) (M[:, 0] cos az + M[:, 1] sin az) + r sin(incl) M[:, 2] + o:
    exactly the reference's factorisation (:func:`.range_image.range_image_to_points`).
    """
    H, W = range_image.shape[:2]
    incl = beam_inclinations(calib, H, source)
    az = column_azimuths(calib.extrinsic, W)
    E = np.asarray(calib.extrinsic, dtype=np.float64)[:3, :4]
    if pixel_pose is None:
        A = np.broadcast_to(E, (W, 3, 4))
    else:
        pp = np.asarray(pixel_pose)
        if pp.shape != (H, W, 6) or not np.array_equal(pp, np.broadcast_to(pp[:1], pp.shape)):
            return None  # the reference handles per-pixel poses (and reports a bad shape)
        A = sensor_to_frame_time(E, pp[0].astype(np.float64), frame_pose)
    cos_az, sin_az = cos(az), sin(az)
    a = np.ascontiguousarray(A[:, :, 0] * cos_az[:, None] + A[:, :, 1] * sin_az[:, None])
    b, o = np.ascontiguousarray(A[:, :, 2]), np.ascontiguousarray(A[:, :, 3])
    return cos(incl), sin(incl), a, b, o


def frame_points(
    frame: WaymoFrame, returns: tuple[int, ...], row_of: Mapping[int, int], quantum: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Every return pixel of the frame's LiDARs as points, before any selection.

    Parameters
    ----------
    frame : the decoded frame (its range images, calibrations, TOP pixel poses, pose).
    returns : (0,) first return, (0, 1) both.
    row_of : LaserName -> the ``lidar_origins`` row stored in ``laser``.
    quantum : 0, or a power of two (metres): x, y, z rounded to its multiples (half to even), in float32.

    Returns
    -------
    points : (N, 4) float32
        x, y, z in the vehicle frame at the frame's timestamp (metres), the dataset's intensity; the same
        points in the same order (lasers by name, then returns, then row-major pixels) and the same float32
        values as :func:`.frame.lidar_points` (before rounding).
    laser : (N,) uint8
        ``row_of[LaserName]`` of each point.

    Raises
    ------
    InputError
        Range images inconsistent with their calibration (naming the frame's file and record).
    """
    check_scans(frame.lasers, frame.laser_calibrations, frame.source)
    jobs = []
    for name in sorted(frame.lasers):
        scan = frame.lasers[name]
        calib = frame.laser_calibrations[name]
        for k in returns:
            ret = scan.returns[k]
            if ret is None:
                continue
            ri = np.asarray(ret.range_image)
            if ri.ndim == 2:
                ri = ri[..., None]
            count = int(np.count_nonzero(ri[..., 0] > 0))
            jobs.append((name, calib, scan.pixel_pose, ri, count))
    total = sum(j[-1] for j in jobs)
    out = np.empty((total, 4), dtype=np.float32)
    laser = np.empty(total, dtype=np.uint8)
    q = np.float32(quantum)
    pos = 0
    for name, calib, pixel_pose, ri, count in jobs:
        pose = frame.pose if pixel_pose is not None else None
        tables = _column_tables(ri, calib, pixel_pose, pose, frame.source)
        if tables is None:
            p, _o, rows, cols = range_image_to_points(ri, calib, pixel_pose, pose, frame.source)
            block = out[pos : pos + count]
            block[:, :3] = p
            if q > 0:
                block[:, :3] = np.round(block[:, :3] / q) * q
            block[:, 3] = ri[rows, cols, 1] if ri.shape[2] > 1 else 0.0
            laser[pos : pos + count] = row_of[name]
            pos += count
            continue
        ci, si, a, b, o = tables
        end = _points_kernel(np.ascontiguousarray(ri), ci, si, a, b, o, q, row_of[name], out, laser, pos)
        assert end == pos + count
        pos = end
    return out, laser


def round_mantissa(values: np.ndarray, bits: int) -> np.ndarray:
    """Round float32 values in place to ``bits`` mantissa bits (of 23), half away from zero on the magnitude.

    Parameters
    ----------
    values : (N,) float32, any strides (e.g. a column of the points).
    bits : 1..23; 23 leaves the values unchanged.

    Returns
    -------
    ``values``. The relative error is <= 2^-(bits + 1); infinities and NaN stay, zeros stay zero; a carry into
    the exponent is the correct rounding up to the next power of two (a value that close to float32's largest
    rounds to infinity).
    """
    if values.dtype != np.float32:
        raise ValueError(f"values must be float32, got {values.dtype}")
    if not (1 <= int(bits) <= 23):
        raise ValueError(f"bits must be in 1..23, got {bits!r}")
    drop = 23 - int(bits)
    if drop:
        u = values.view(np.uint32)
        finite = np.isfinite(values)
        rounded = (u + np.uint32(1 << (drop - 1))) & np.uint32((0xFFFFFFFF << drop) & 0xFFFFFFFF)
        u[finite] = rounded[finite]
    return values


# ----------------------------------------------------------------------------------------------------------
# Which points can change the labels


@dataclass(frozen=True)
class SelectionGeometry:
    """What :func:`point_flags` tests against, for S label sets (pure data, float64).

    Attributes
    ----------
    lidar_to_frame : (4, 4) vehicle -> sample frame.
    lidar_origins : (L, 3) the LiDAR positions in the sample frame (the rows of ``laser``).
    camera_origin : (3,) the camera centre in the sample frame.
    frame_to_cam : (4, 4) sample frame -> OpenCV camera of the stored image.
    K : (3, 3) the stored image's intrinsics.
    window : (4,) u_min, u_max, v_min, v_max (pixels) of the camera window.
    box_lo, box_hi : (S, 3) each set's grid, grown by the margin.
    ray_from_camera : (S,) bool, the set's rays start at the camera centre (else at each point's LiDAR).
    depth_lo, depth_hi : (S,) each set's depth range, grown by the margin.
    """

    lidar_to_frame: np.ndarray
    lidar_origins: np.ndarray
    camera_origin: np.ndarray
    frame_to_cam: np.ndarray
    K: np.ndarray
    window: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    ray_from_camera: np.ndarray
    depth_lo: np.ndarray
    depth_hi: np.ndarray

    @classmethod
    def of(
        cls,
        label_sets: Mapping[str, LabelConfig],
        lidar_to_frame: np.ndarray,
        lidar_origins: np.ndarray,
        cam_to_frame: np.ndarray,
        K: np.ndarray,
        image_size: tuple[int, int],
        window_margin: float = CAMERA_WINDOW_MARGIN,
    ) -> SelectionGeometry:
        """The geometry of a record: its label sets, transforms, camera and stored image size (H, W)."""
        if len(label_sets) > MAX_LABEL_SETS:
            raise ValueError(f"at most {MAX_LABEL_SETS} label sets can be made at conversion, got {len(label_sets)}")
        configs = list(label_sets.values())
        h, w = image_size
        mu, mv = window_margin * w, window_margin * h
        # pixel (r, c) covers [c - 0.5, c + 0.5): the image spans [-0.5, W - 0.5); one more pixel of slack
        window = np.array([-0.5 - mu - 1.0, w - 0.5 + mu + 1.0, -0.5 - mv - 1.0, h - 0.5 + mv + 1.0])
        lo = np.array([np.asarray(c.grid.range_min, dtype=np.float64) - _GRID_MARGIN for c in configs])
        hi = np.array([np.asarray(c.grid.range_max, dtype=np.float64) + _GRID_MARGIN for c in configs])
        return cls(
            lidar_to_frame=np.asarray(lidar_to_frame, dtype=np.float64),
            lidar_origins=np.ascontiguousarray(lidar_origins, dtype=np.float64).reshape(-1, 3),
            camera_origin=np.asarray(cam_to_frame, dtype=np.float64)[:3, 3].copy(),
            frame_to_cam=invert(cam_to_frame),
            K=np.asarray(K, dtype=np.float64),
            window=window,
            box_lo=lo.reshape(-1, 3),
            box_hi=hi.reshape(-1, 3),
            ray_from_camera=np.array([c.ray_origin == "camera" for c in configs], dtype=np.bool_),
            depth_lo=np.array([c.bins.depth_min - _DEPTH_MARGIN for c in configs], dtype=np.float64),
            depth_hi=np.array([c.bins.depth_max + _DEPTH_MARGIN for c in configs], dtype=np.float64),
        )


@numba.njit(cache=True, nogil=True, inline="always")
def _inside(x, y, z, b, s):  # pragma: no cover - compiled
    """(x, y, z) in the closed box b[s] = (lo x, lo y, lo z, hi x, hi y, hi z); without branches (& on bools):
    faster than chained comparisons on points that fall either side at random (benchmarks/README.md)."""
    return (b[s, 0] <= x) & (x <= b[s, 3]) & (b[s, 1] <= y) & (y <= b[s, 4]) & (b[s, 2] <= z) & (z <= b[s, 5])


@numba.njit(cache=True, nogil=True, inline="always")
def _slab(t0, t1, o, d, lo, hi):  # pragma: no cover - compiled
    """Clip [t0, t1] of o + t d to lo <= x <= hi (empty: t0 > t1)."""
    if d == 0.0:
        return (t0, t1) if lo <= o <= hi else (1.0, 0.0)
    return clip_to_slab(o, d, lo, hi, t0, t1)


@numba.njit(cache=True, nogil=True, inline="always")
def _segment_meets_box(o0, o1, o2, p0, p1, p2, b, s):  # pragma: no cover - compiled
    """Whether the closed segment o -> p meets the closed box b[s]: either end inside (the usual cases, a
    point in the grid or a LiDAR inside it, need no division), else the slab test."""
    if _inside(p0, p1, p2, b, s) or _inside(o0, o1, o2, b, s):
        return True
    # both ends beyond one face (points behind the car, above the grid, ...): no division either
    if (
        (p0 < b[s, 0] and o0 < b[s, 0])
        or (p0 > b[s, 3] and o0 > b[s, 3])
        or (p1 < b[s, 1] and o1 < b[s, 1])
        or (p1 > b[s, 4] and o1 > b[s, 4])
        or (p2 < b[s, 2] and o2 < b[s, 2])
        or (p2 > b[s, 5] and o2 > b[s, 5])
    ):
        return False
    t0, t1 = _slab(0.0, 1.0, o0, p0 - o0, b[s, 0], b[s, 3])
    if t0 > t1:
        return False
    t0, t1 = _slab(t0, t1, o1, p1 - o1, b[s, 1], b[s, 4])
    if t0 > t1:
        return False
    t0, t1 = _slab(t0, t1, o2, p2 - o2, b[s, 2], b[s, 5])
    return t0 <= t1


@numba.njit(cache=True, nogil=True)
def _flags_kernel(
    xyz, laser, L, origins, cam_o, C, K, window, box, from_cam, dlo, dhi, camera_only, out
):  # pragma: no cover
    n = xyz.shape[0]
    S = box.shape[0]
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    for k in range(n):
        x = np.float64(xyz[k, 0])
        y = np.float64(xyz[k, 1])
        z = np.float64(xyz[k, 2])
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            out[k] = 0
            continue
        p0 = L[0, 0] * x + L[0, 1] * y + L[0, 2] * z + L[0, 3]
        p1 = L[1, 0] * x + L[1, 1] * y + L[1, 2] * z + L[1, 3]
        p2 = L[2, 0] * x + L[2, 1] * y + L[2, 2] * z + L[2, 3]
        zc = C[2, 0] * p0 + C[2, 1] * p1 + C[2, 2] * p2 + C[2, 3]
        in_window = False
        if zc > 0:
            xc = C[0, 0] * p0 + C[0, 1] * p1 + C[0, 2] * p2 + C[0, 3]
            yc = C[1, 0] * p0 + C[1, 1] * p1 + C[1, 2] * p2 + C[1, 3]
            u = fx * (xc / zc) + skew * (yc / zc) + cx
            v = fy * (yc / zc) + cy
            in_window = window[0] <= u <= window[1] and window[2] <= v <= window[3]
        f = np.uint32(1)
        for s in range(S):
            if from_cam[s]:
                o0, o1, o2 = cam_o[0], cam_o[1], cam_o[2]
            else:
                row = laser[k]
                o0, o1, o2 = origins[row, 0], origins[row, 1], origins[row, 2]
            if not camera_only and _segment_meets_box(o0, o1, o2, p0, p1, p2, box, s):
                f |= np.uint32(1) << np.uint32(1 + 2 * s)
            if in_window and dlo[s] <= zc <= dhi[s]:
                f |= np.uint32(1) << np.uint32(2 + 2 * s)
        out[k] = f


def point_flags(
    points: np.ndarray, laser: np.ndarray, geometry: SelectionGeometry, camera_only: bool = False
) -> np.ndarray:
    """Per point, which label sets it can change (bit flags).

    Parameters
    ----------
    points : (N, >=3) float32, x, y, z in the vehicle frame (the stored values); float64 is taken as it is
        (points already in the sample frame, with a ``geometry`` whose ``lidar_to_frame`` is the identity).
    laser : (N,) uint8, the row of ``geometry.lidar_origins`` of each point.
    geometry : the record's :class:`SelectionGeometry`.
    camera_only : only the :data:`FINITE` and camera bits (no grid test: the costlier half).

    Returns
    -------
    (N,) uint32: :data:`FINITE` if the point is finite; :func:`grid_bit` (s) if its segment from set s's ray
    origin meets set s's (closed, grown) grid; :func:`camera_bit` (s) if it lies in front of the camera,
    projects into the camera window and its depth is within set s's (grown) range. A finite point without
    set s's two bits changes none of set s's labels: the depth index ignores points outside the image or the
    depth range, and the voxel kernel clips every segment to the grid.
    """
    out = np.empty(len(points), dtype=np.uint32)
    g = geometry
    _flags_kernel(
        # (N, 4) as is: no copy of [:, :3]
        np.ascontiguousarray(points, dtype=np.float64 if points.dtype == np.float64 else np.float32),
        np.ascontiguousarray(laser),
        np.ascontiguousarray(g.lidar_to_frame),
        g.lidar_origins,
        g.camera_origin,
        np.ascontiguousarray(g.frame_to_cam),
        g.K,
        g.window,
        np.ascontiguousarray(np.concatenate([g.box_lo, g.box_hi], axis=1)),
        g.ray_from_camera,
        g.depth_lo,
        g.depth_hi,
        bool(camera_only),
        out,
    )
    return out


def selection_bits(selection: str, n_sets: int) -> int:
    """The :func:`point_flags` bits of which at least one keeps a point (see :func:`selection_mask`)."""
    if selection == "all":
        return FINITE
    if selection not in ("grid", "camera"):
        raise ValueError(f"selection must be one of {', '.join(SELECTIONS)}, got {selection!r}")
    bits = 0
    for s in range(n_sets):
        bits |= camera_bit(s) | (grid_bit(s) if selection == "grid" else 0)
    return bits


@numba.njit(cache=True, nogil=True)
def _select_kernel(
    points, laser, flags, bits, L, origins, out, laser_out, flags_out, frame_out, origin_out
):  # pragma: no cover
    m = 0
    for k in range(points.shape[0]):
        if flags[k] & bits:
            for j in range(4):
                out[m, j] = points[k, j]
            x = np.float64(points[k, 0])
            y = np.float64(points[k, 1])
            z = np.float64(points[k, 2])
            # the operations of occdata.geometry.transform_points, in its order: bit-equal results
            for r in range(3):
                frame_out[m, r] = L[r, 0] * x + L[r, 1] * y + L[r, 2] * z + L[r, 3]
            row = laser[k]
            for j in range(3):
                origin_out[m, j] = origins[row, j]
            laser_out[m] = row
            flags_out[m] = flags[k]
            m += 1
    return m


@dataclass(frozen=True)
class Selected:
    """The stored points of a record and what the labels need of them (M points).

    Attributes
    ----------
    points : (M, 4) float32, as stored (vehicle frame, intensity).
    laser : (M,) uint8, ``lidar_origins`` row.
    flags : (M,) uint32, :func:`point_flags`.
    points_frame : (M, 3) float64, ``transform_points(lidar_to_frame, points[:, :3])`` (bit-equal).
    origins : (M, 3) float64, ``lidar_origins[laser]``.
    """

    points: np.ndarray
    laser: np.ndarray
    flags: np.ndarray
    points_frame: np.ndarray
    origins: np.ndarray


def select_points(
    points: np.ndarray, laser: np.ndarray, flags: np.ndarray, selection: str, geometry: SelectionGeometry
) -> Selected:
    """Keep the points of ``selection`` (:func:`selection_mask`) and map them to the sample frame, in one pass
    (rather than a mask, four gathers and a transform in numpy: benchmarks/README.md)."""
    n_sets = len(geometry.depth_lo)
    bits = np.uint32(selection_bits(selection, n_sets))
    n = int(np.count_nonzero(flags & bits))
    out = Selected(
        points=np.empty((n, 4), dtype=np.float32),
        laser=np.empty(n, dtype=np.uint8),
        flags=np.empty(n, dtype=np.uint32),
        points_frame=np.empty((n, 3), dtype=np.float64),
        origins=np.empty((n, 3), dtype=np.float64),
    )
    m = _select_kernel(
        np.ascontiguousarray(points, dtype=np.float32),
        np.ascontiguousarray(laser),
        flags,
        bits,
        np.ascontiguousarray(geometry.lidar_to_frame),
        geometry.lidar_origins,
        out.points,
        out.laser,
        out.flags,
        out.points_frame,
        out.origins,
    )
    assert m == n
    return out


def selection_mask(flags: np.ndarray, selection: str, n_sets: int) -> np.ndarray:
    """The points a record stores, from :func:`point_flags`.

    - ``"grid"``: finite, and able to change some label set (its segment meets the grid, or it lies in the
      camera window within the depth range): the stored labels are those of all the points;
    - ``"camera"``: finite, in the camera window within some set's depth range (a record made with it still
      makes its labels from the ``"grid"`` points, and stores these);
    - ``"all"``: every finite point.
    """
    bits = selection_bits(selection, n_sets)
    return (flags & np.uint32(bits)) != 0
