"""Depth-index map and frustum occupancy, CONVENTIONS.md 'Depth-index map and frustum occupancy'."""

from __future__ import annotations

import numpy as np

from occdata.geometry.camera import check_image_size, feature_shape, pixel_of, project
from occdata.labels.depth_bins import DepthBins

NO_POINT = -1


def depth_index_map(
    points_cam: np.ndarray, K: np.ndarray, image_size, stride: int, bins: DepthBins
) -> np.ndarray:
    """Smallest valid depth bin of the LiDAR points falling in each feature-map cell.

    Parameters
    ----------
    points_cam : (N, 3) float
        Points in the OpenCV image-camera frame, metres. Points with non-positive or non-finite depth, or
        that project outside the image, are ignored.
    K : (3, 3) float
        Intrinsics of the image.
    image_size : (H, W)
        Image size in pixels.
    stride : int
        Feature stride s; pixel (r, c) belongs to cell (r // s, c // s).
    bins : DepthBins
        The depth discretisation.

    Returns
    -------
    (ceil(H/s), ceil(W/s)) int16: the smallest valid bin index among the cell's points, -1 if none.
    """
    if not isinstance(bins, DepthBins):
        raise ValueError(f"bins must be a DepthBins, got {type(bins).__name__}")
    h, w = check_image_size(image_size)
    hf, wf = feature_shape((h, w), stride)
    uv, depth = project(points_cam, K)
    with np.errstate(invalid="ignore"):
        in_front = np.isfinite(depth) & (depth > 0)
    row, col = pixel_of(uv)
    keep = in_front & (row >= 0) & (row < h) & (col >= 0) & (col < w)
    index = bins.index(depth[keep])
    valid = index >= 0
    cell = (row[keep][valid] // stride) * wf + col[keep][valid] // stride
    flat = np.full(hf * wf, np.iinfo(np.int16).max, dtype=np.int16)
    np.minimum.at(flat, cell, index[valid].astype(np.int16))
    flat[flat == np.iinfo(np.int16).max] = NO_POINT
    return flat.reshape(hf, wf)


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
    d = np.arange(int(num_bins), dtype=np.int32)[:, None, None]
    di32 = di.astype(np.int32)[None]
    out = np.full((int(num_bins),) + di.shape, -1, dtype=np.int8)
    out[d < di32] = 0
    out[d == di32] = 1
    return out
