"""Homogeneous 4x4 transforms applied to point arrays."""

from __future__ import annotations

import numba
import numpy as np

from occdata.geometry.fixed_order import inv3, matmul


def check_transform(T: np.ndarray, name: str = "transform") -> np.ndarray:
    """Return T as float64 (4, 4), or raise ValueError."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a (4, 4) homogeneous matrix, got shape {T.shape}")
    # np.allclose(T[3], (0, 0, 0, 1)) written out: it runs on every transform of every sample (~0.3 ms a call)
    off = [abs(a - b) > 1e-8 + 1e-5 * b for a, b in zip(T[3].tolist(), (0.0, 0.0, 0.0, 1.0), strict=True)]
    if not np.isfinite(T).all() or any(off):
        raise ValueError(f"{name} must be finite with last row (0, 0, 0, 1)")
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 3) points by a 4x4 transform; returns float64 (N, 3)."""
    T = check_transform(T)
    p = np.asarray(points)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array, got shape {p.shape}")
    out = np.empty((len(p), 3), dtype=np.float64)
    _transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), p, out)
    return out


@numba.njit(cache=True, nogil=True)
def rigid_point(R, t, x, y, z):  # pragma: no cover - compiled
    """R (x, y, z) + t of one float64 point, each coordinate ``R[r, 0] x + R[r, 1] y + R[r, 2] z + t[r]`` left to
    right. Written out rather than a BLAS matmul, in one fixed order of operations (no fused multiply-add):
    bit-identical on every machine. Compiled; the one definition :func:`transform_points` and the label
    kernels that move points on the fly call."""
    return (
        R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0],
        R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1],
        R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2],
    )


@numba.njit(cache=True, nogil=True)
def _transform(R, t, p, out):  # pragma: no cover - compiled
    # one pass over the points (float32 read as float64 exactly) instead of numpy's dozen temporaries
    for k in range(p.shape[0]):
        x, y, z = np.float64(p[k, 0]), np.float64(p[k, 1]), np.float64(p[k, 2])
        out[k, 0], out[k, 1], out[k, 2] = rigid_point(R, t, x, y, z)


def mirror_y(points: np.ndarray) -> np.ndarray:
    """(..., 3) points mirrored y -> -y, as a new float64 array (negation is exact: the values
    :func:`transform_points` gives with ``MIRROR_Y`` composed into its transform)."""
    p = np.asarray(points)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points must be a (..., 3) array, got shape {p.shape}")
    flat = np.ascontiguousarray(p.reshape(-1, 3), dtype=np.float64)
    out = np.empty(flat.shape, dtype=np.float64)
    _mirror_y(flat, out)  # one pass: numpy's copy and strided negation were two over 2.8 MB (a KITTI scan)
    return out.reshape(p.shape)


@numba.njit(cache=True, nogil=True)
def _mirror_y(p, out):  # pragma: no cover - compiled
    for k in range(p.shape[0]):
        out[k, 0] = p[k, 0]
        out[k, 1] = -p[k, 1]
        out[k, 2] = p[k, 2]


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of an affine 4x4 transform (rotation, reflection or general linear part)."""
    T = check_transform(T)
    out = np.eye(4)
    Linv = inv3(T[:3, :3])  # closed form, not LAPACK: the same bits whatever the BLAS kernel (fixed_order)
    out[:3, :3] = Linv
    out[:3, 3] = -matmul(Linv, T[:3, 3])
    return out


def homogeneous(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build a 4x4 transform from a (3, 3) linear part and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


MIRROR_Y = np.diag([1.0, -1.0, 1.0, 1.0])
"""The sample-frame mirror y -> -y that a horizontal image flip is (CONVENTIONS.md, 'The sample frame')."""


def mirrored_transform(T: np.ndarray, name: str = "transform") -> np.ndarray:
    """``MIRROR_Y @ T`` exactly: T (4, 4) with its row y negated. Not a BLAS product, whose zeros' signs and
    last bits depend on the kernel. ``name``: T's, for the error if it is not a transform."""
    out = check_transform(T, name).copy()
    out[1] = -out[1]
    return out
