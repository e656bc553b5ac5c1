"""The pinhole camera of a sample: projection, and the closed-form effect of flips, crops and resizes.

Conventions (../shared/CONVENTIONS.md): OpenCV camera frame (x right, y down, z forward); pixel centres on
integers, so pixel (r, c) covers [c-0.5, c+0.5) x [r-0.5, r+0.5); image size is always (H, W).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from occdata.geometry.fixed_order import matmul


def check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """Return points as an array, or raise ValueError unless it is (N, 3)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {points.shape}")
    return points


def check_intrinsics(K: np.ndarray) -> np.ndarray:
    """Return K as a float64 (3, 3) array, or raise ValueError if it is not a pinhole intrinsic matrix."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a (3, 3) intrinsic matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K has non-finite entries")
    if K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1 or K[1, 0] != 0:
        raise ValueError(f"K must be upper triangular with K[2, 2] = 1, got {K.tolist()}")
    return K


def check_image_size(image_size) -> tuple[int, int]:
    """Return ``(H, W)`` as ints, or raise ValueError."""
    try:
        h, w = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (H, W), got {image_size!r}") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"image_size must be positive, got (H, W) = ({h}, {w})")
    return h, w


def check_extent(extent) -> np.ndarray:
    """Return ``extent`` as a (4,) float64 array ``(x1, y1, x2, y2)``, or raise ValueError."""
    e = np.asarray(extent, dtype=np.float64)
    if e.shape != (4,) or not np.all(np.isfinite(e)):
        raise ValueError(f"a source extent must be 4 finite numbers (x1, y1, x2, y2), got {extent!r}")
    return e


def full_extent(image_size) -> np.ndarray:
    """The extent (4,) float64 ``(-0.5, -0.5, W - 0.5, H - 0.5)`` of an un-augmented (H, W) image: its outer
    pixel edges (:mod:`occdata.labels.image_content`)."""
    h, w = check_image_size(image_size)
    return np.array([-0.5, -0.5, w - 0.5, h - 0.5], dtype=np.float64)


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points into the image.

    Parameters
    ----------
    points_cam : (N, 3) float
        Points in the OpenCV camera frame, metres.
    K : (3, 3) float
        Intrinsics.

    Returns
    -------
    uv : (N, 2) float64
        Image coordinates (u, v) in pixels; meaningless where depth <= 0.
    depth : (N,) float64
        Camera-frame z, metres.
    """
    p = np.ascontiguousarray(check_points(points_cam, "points_cam"), dtype=np.float64)
    K = check_intrinsics(K)
    uv = np.empty((len(p), 2), dtype=np.float64)
    depth = np.empty(len(p), dtype=np.float64)
    _project(p, K, uv, depth)
    return uv, depth


@numba.njit(cache=True, nogil=True, error_model="numpy")
def project_point(K, x, y, z):  # pragma: no cover - compiled
    """(u, v) of the camera-frame point (x, y, z): u = K00 x / z + K02 (+ K01 y / z when K01 != 0, so that 0 * inf
    does not turn a finite u into NaN), v = K11 y / z + K12, each product and sum rounded apart (no fused
    multiply-add). Compiled; the one definition :func:`project` and the label kernels call."""
    xn = x / z
    yn = y / z
    u = K[0, 0] * xn + K[0, 2]
    if K[0, 1] != 0:
        u = u + K[0, 1] * yn
    return u, K[1, 1] * yn + K[1, 2]


@numba.njit(cache=True, nogil=True)
def _project(p, K, uv, depth):  # pragma: no cover - compiled
    for k in range(p.shape[0]):
        uv[k, 0], uv[k, 1] = project_point(K, p[k, 0], p[k, 1], p[k, 2])
        depth[k] = p[k, 2]


def pixel_of(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (row, col) holding each image point: (floor(v + 0.5), floor(u + 0.5)), as int64.

    Non-finite coordinates map to a large negative index so that any in-image test rejects them.
    """
    uv = np.asarray(uv, dtype=np.float64)
    finite = np.all(np.isfinite(uv), axis=1)
    safe = np.where(finite[:, None], uv, -1e9)
    safe = np.clip(safe, -1e9, 1e9)
    col = np.floor(safe[:, 0] + 0.5).astype(np.int64)
    row = np.floor(safe[:, 1] + 0.5).astype(np.int64)
    return row, col


def feature_shape(image_size, stride: int) -> tuple[int, int]:
    """Feature-map size ``(ceil(H/s), ceil(W/s))`` of an ``(H, W)`` image at stride ``s``."""
    h, w = check_image_size(image_size)
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride!r}")
    s = int(stride)
    return -(-h // s), -(-w // s)


# --- flips ----------------------------------------------------------------------------------------------


def flip_matrix(width: int) -> np.ndarray:
    """The pixel map of a horizontal flip of a ``width``-pixel image: u -> W - 1 - u, as a 3x3 matrix."""
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """Intrinsics of the horizontally flipped image, for the mirrored scene (x_cam -> -x_cam).

    ``K' = F K diag(-1, 1, 1)`` with F the pixel flip: for zero skew this is cx -> W - 1 - cx and nothing
    else; a skew term changes sign. Exact, closed form: no refit from correspondences.
    """
    K = check_intrinsics(K)
    return matmul(matmul(flip_matrix(width), K), np.diag([-1.0, 1.0, 1.0]))


def flip_boxes_2d(boxes: np.ndarray, width: int) -> np.ndarray:
    """Flip (M, 4) boxes (x1, y1, x2, y2): (x1, x2) -> (W-1-x2, W-1-x1)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    out = b.copy()
    out[:, 0] = width - 1.0 - b[:, 2]
    out[:, 2] = width - 1.0 - b[:, 0]
    return out


# --- crops and resizes: affine maps of pixel coordinates ----------------------------------------------


def crop_resize_affine(x0: float, y0: float, scale: float) -> np.ndarray:
    """Affine pixel map of cropping at top-left pixel edge (x0, y0) (in original pixels) then scaling.

    A crop whose window starts at the pixel edge x0 - 0.5 ... keeps pixel centres: a point u maps to
    ``u' = scale * (u - x0 + 0.5) - 0.5``. With x0 = y0 = 0 it is a plain resize, u' = s (u + 0.5) - 0.5.

    Returns
    -------
    A : (3, 3) float64, ``[[a, 0, b], [0, a, c], [0, 0, 1]]``.
    """
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    s = float(scale)
    return np.array([[s, 0.0, s * (0.5 - x0) - 0.5], [0.0, s, s * (0.5 - y0) - 0.5], [0.0, 0.0, 1.0]], dtype=np.float64)


def affine_intrinsics(K: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Intrinsics after the pixel map A (crop and/or resize): ``K' = A K``."""
    return matmul(A, check_intrinsics(K))  # stored (Waymo's scaled K): fixed order, not BLAS


def affine_points_2d(uv: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Apply a pixel map A (3, 3) to (N, 2) image points."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    A = np.asarray(A, dtype=np.float64)
    return matmul(uv, A[:2, :2].T) + A[:2, 2]


def affine_boxes_2d(boxes: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Apply an axis-aligned pixel map A (no flip) to (M, 4) boxes (x1, y1, x2, y2)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    p1 = affine_points_2d(b[:, :2], A)
    p2 = affine_points_2d(b[:, 2:], A)
    return np.concatenate([p1, p2], axis=1)
