"""The labels of the points' camera depths in the image: the depth-index map and the frustum occupancy it
implies (CONVENTIONS.md 'Depth-index map and frustum occupancy'), and the sparse depth map.

Both maps put a point in the pixel (floor(v + 0.5), floor(u + 0.5)) of its projection, when it lies in front
of the camera, inside the image, and the pixel shows the source image (its centre inside the extent); the
depth map keeps each pixel's smallest depth, the depth-index map each cell's smallest valid bin.
"""

from __future__ import annotations

import numba
import numpy as np

from occdata.geometry.camera import (
    check_extent,
    check_image_size,
    check_intrinsics,
    check_points,
    feature_shape,
    full_extent,
    project_point,
)
from occdata.geometry.rigid import check_transform, rigid_point
from occdata.labels.depth_bins import DepthBins

NO_POINT = -1


def depth_index_map(
    points_cam: np.ndarray, K: np.ndarray, image_size, stride: int, bins: DepthBins, extent=None, to_camera=None
) -> np.ndarray:
    """Smallest valid depth bin of the LiDAR points falling in each feature-map cell.

    Parameters
    ----------
    points_cam : (N, 3) float
        Points in the OpenCV image-camera frame, metres (or in the frame ``to_camera`` maps to it). Points with
        non-positive or non-finite depth, or that project outside the image, are ignored.
    K : (3, 3) float
        Intrinsics of the image.
    image_size : (H, W)
        Image size in pixels.
    stride : int
        Feature stride s; pixel (r, c) belongs to cell (r // s, c // s).
    bins : DepthBins
        The depth discretisation.
    extent : (4,) float, optional
        The source image's extent (x1, y1, x2, y2) in this image's pixels (:mod:`occdata.labels.image_content`):
        a point counts only if the centre of its pixel lies inside it. Default: the whole image (every pixel).
    to_camera : (4, 4) float, optional
        The transform from the points' frame to the camera's (e.g. the inverse of ``cam_to_frame`` for
        sample-frame points), applied to each point on the way exactly as
        :func:`~occdata.geometry.rigid.transform_points` applies it (no (N, 3) copy). Default: the points are
        in the camera frame.

    Returns
    -------
    (ceil(H/s), ceil(W/s)) int16: the smallest valid bin index among the cell's points, -1 if none.
    """
    if not isinstance(bins, DepthBins):
        raise ValueError(f"bins must be a DepthBins, got {type(bins).__name__}")
    hf, wf = feature_shape(check_image_size(image_size), stride)
    cell, depth = _point_cells(points_cam, K, image_size, int(stride), extent, to_camera)
    flat = np.full(hf * wf, NO_POINT, dtype=np.int16)
    _min_reduce(cell, bins.index(depth), flat)
    return flat.reshape(hf, wf)


def _point_cells(points, K, image_size, stride: int, extent, to_camera) -> tuple[np.ndarray, np.ndarray]:
    """(n,) int64 feature cell at ``stride`` (1: the pixel) and (n,) float64 camera depth of each point the image
    shows (:func:`_cells`), in the points' order: the pixel rule both maps share."""
    h, w = check_image_size(image_size)
    wf = feature_shape((h, w), stride)[1]
    x1, y1, x2, y2 = full_extent((h, w)) if extent is None else check_extent(extent)
    p = check_points(points, "points_cam")
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    T = np.eye(4) if to_camera is None else check_transform(to_camera, "to_camera")
    R, t = np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3])
    # the cell of pixel (r, c) is row_cell[r] + col_cell[c]: two loads where two integer divisions were
    row_cell = (np.arange(h, dtype=np.int64) // stride) * wf
    col_cell = np.arange(w, dtype=np.int64) // stride
    cell = np.empty(len(p), dtype=np.int64)
    depth = np.empty(len(p), dtype=np.float64)
    n = _cells(p, to_camera is not None, R, t, check_intrinsics(K), row_cell, col_cell, x1, y1, x2, y2, cell, depth)
    return cell[:n], depth[:n]


@numba.njit(cache=True, nogil=True)
def _cells(p, move, R, t, K, row_cell, col_cell, x1, y1, x2, y2, cell, depth):  # pragma: no cover - compiled
    """The points in front of the camera and inside the (H, W) image (``row_cell`` (H,), ``col_cell`` (W,))
    whose pixel centre lies in the extent [x1, x2) x [y1, y2), in one pass: their feature cells
    ``row_cell[r] + col_cell[c]`` ((r // s) * Wf + c // s) and camera depths written to the front of ``cell``
    and ``depth``; returns how many. Each point (float32 read as float64 exactly) is moved
    by ``R, t`` first when ``move`` (:func:`~occdata.geometry.rigid.rigid_point`), then projected as
    :func:`occdata.geometry.camera.project` does.

    Pixel (r, c) = (floor(v + 0.5), floor(u + 0.5)) as in :func:`occdata.geometry.camera.pixel_of`.
    """
    h, w = row_cell.shape[0], col_cell.shape[0]
    n = 0
    for k in range(p.shape[0]):
        x, y, z = np.float64(p[k, 0]), np.float64(p[k, 1]), np.float64(p[k, 2])
        if move:
            x, y, z = rigid_point(R, t, x, y, z)
        if not (z > 0 and np.isfinite(z)):  # behind the camera: no projection (a scan's points come in runs)
            continue
        u, v = project_point(K, x, y, z)
        if np.isfinite(u) and np.isfinite(v):
            c = np.floor(u + 0.5)
            r = np.floor(v + 0.5)
            if 0 <= r < h and 0 <= c < w and x1 <= c < x2 and y1 <= r < y2:
                cell[n] = row_cell[int(r)] + col_cell[int(c)]
                depth[n] = z
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _min_reduce(cell, index, flat):  # pragma: no cover - compiled
    """flat[cell] = the smallest valid (>= 0) index among the points of the cell; -1 stays where none."""
    for k in range(cell.shape[0]):
        b = index[k]
        if b >= 0:
            f = cell[k]
            if flat[f] < 0 or b < flat[f]:
                flat[f] = b


def depth_map(points_cam: np.ndarray, K: np.ndarray, image_size, extent=None, to_camera=None) -> np.ndarray:
    """Smallest camera depth z of the points falling in each pixel (the sparse LiDAR depth map).

    Parameters
    ----------
    points_cam : (N, 3) float
        Points in the OpenCV image-camera frame, metres. Points with non-positive or non-finite depth, or
        that project outside the image, are ignored.
    K : (3, 3) float
        Intrinsics of the image.
    image_size : (H, W)
        Image size in pixels.
    extent : (4,) float, optional
        The source image's extent (see :func:`depth_index_map`); default: the whole image.
    to_camera : (4, 4) float, optional
        The transform from the points' frame to the camera's (see :func:`depth_index_map`).

    Returns
    -------
    (H, W) float32, metres: the smallest z (float64, then rounded once to float32) of the points whose pixel
    is (r, c), 0 where none. Every depth range counts (no bins); the pixel rule is the depth-index map's, so
    ``depth_index`` of a cell is the bin of the smallest nonzero ``depth_map`` value of its pixels whenever
    that depth lies in the bins' range.
    """
    h, w = check_image_size(image_size)
    pixel, depth = _point_cells(points_cam, K, (h, w), 1, extent, to_camera)
    flat = np.zeros(h * w, dtype=np.float32)
    _min_depth(pixel, depth, flat)
    return flat.reshape(h, w)


@numba.njit(cache=True, nogil=True)
def _min_depth(pixel, depth, flat):  # pragma: no cover - compiled
    """flat[pixel] = the smallest depth among the points of the pixel, in float32; 0 stays where none.
    Rounding is monotonic, so the smallest of the rounded depths is the rounded smallest."""
    for k in range(pixel.shape[0]):
        f = pixel[k]
        z = max(np.float32(depth[k]), np.float32(1e-45))  # a positive depth stays a point
        if flat[f] == 0 or z < flat[f]:
            flat[f] = z


def frustum_occupancy(depth_index: np.ndarray, num_bins: int) -> np.ndarray:
    """Frustum occupancy implied by a depth-index map.

    Parameters
    ----------
    depth_index : (Hf, Wf) int
        A depth-index map (-1: no point).
    num_bins : int
        D.

    Returns
    -------
    (D, Hf, Wf) int8: 1 at the cell's bin, 0 in the bins in front of it, -1 behind it and in empty cells.
    """
    di = np.asarray(depth_index)
    if di.ndim != 2:
        raise ValueError(f"depth_index must be a 2-D (Hf, Wf) map, got shape {di.shape}")
    if not np.issubdtype(di.dtype, np.integer):
        raise ValueError(f"depth_index must hold integers, got dtype {di.dtype}")
    if int(num_bins) != num_bins or num_bins < 1:
        raise ValueError(f"num_bins must be a positive integer, got {num_bins!r}")
    if di.size and (di.max() >= num_bins or di.min() < NO_POINT):
        raise ValueError(f"depth_index values must lie in [-1, {num_bins}), got {di.min()} .. {di.max()}")
    out = np.empty((int(num_bins),) + di.shape, dtype=np.int8)
    _frustum_kernel(np.ascontiguousarray(di, dtype=np.int32), out)
    return out


@numba.njit(cache=True, nogil=True)
def _frustum_kernel(di, out):  # pragma: no cover - compiled
    for d in range(out.shape[0]):
        for i in range(di.shape[0]):
            for j in range(di.shape[1]):
                b = di[i, j]
                out[d, i, j] = 1 if d == b else (0 if d < b else -1)
