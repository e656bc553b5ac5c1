"""Dense depth from the sparse LiDAR depth map: a classical completion, on the CPU, without learned weights.

:func:`ip_basic_fast` is the fast variant of IP-Basic (Ku, Harakeh and Waslander, "In Defense of Classical
Image Processing: Fast Depth Completion on the CPU", CRV 2018), written again from the paper and its published
description: depths inverted (``max_depth - z``, so that morphology's maximum keeps the nearest surface), a
5 x 5 diamond dilation, a 5 x 5 closing, the holes left filled from a 7 x 7 dilation, a 5 x 5 median and a
bilateral filter (5, 1.5, 2.0, by OpenCV's baseline kernel: the same bytes on every processor), inverted
back; no extrapolation to the top of the image (the function's default). It is the baseline
``benchmarks/depth.py`` measures against.

:func:`complete_depth` is the dense map occdata serves (``depth_dense``): IP-Basic's fast variant on the
sample's final sparse map (the map made after the augmentation, so that the dense map is exact under it by
definition), with nothing outside the pixels that show the source image (a zoom-out's padding stays 0, as in
the sparse map) and 0 where the completion reaches no value (above the LiDAR's highest beam, far from any
point). A pixel that holds a LiDAR point takes IP-Basic's value there, which its median and bilateral filters
move from the point's depth: keeping the measured depth instead scored worse at withheld points
(benchmarks/README.md, ``depth.py``).

Pure functions of (H, W) float32 maps in metres, 0 meaning "no value".
"""

from __future__ import annotations

import threading

import cv2
import numba
import numpy as np

MAX_DEPTH = 100.0
"""Depths are inverted about this (metres) so that a dilation (a maximum) keeps the nearer surface."""

_DIAMOND_5 = np.array(
    [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]], dtype=np.uint8
)
_FULL_5 = np.ones((5, 5), np.uint8)
_FULL_7 = np.ones((7, 7), np.uint8)
_VALID = 0.1  # IP-Basic's threshold between "a depth" and "empty" in the inverted map, metres


def _check_map(depth_map: np.ndarray, copy: bool) -> np.ndarray:
    # the map as C-ordered float32 (a copy when asked: it is then written in place), or ValueError
    d = np.asarray(depth_map)
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"a depth map must be (H, W) float, got {d.dtype} {d.shape}")
    return d.astype(np.float32, order="C", copy=True) if copy else np.ascontiguousarray(d, dtype=np.float32)


def ip_basic_fast(depth_map: np.ndarray, max_depth: float = MAX_DEPTH) -> np.ndarray:
    """IP-Basic's fast completion (module docstring) of a sparse (H, W) depth map; (H, W) float32 metres.

    Masked assignments are written as ``np.where`` and ``np.subtract(..., where=)`` over whole images (the same
    values as boolean indexing, without gathering index lists: benchmarks/README.md).
    """
    d = _check_map(depth_map, copy=True)
    top = np.float32(max_depth)
    np.subtract(top, d, out=d, where=d > _VALID)
    d = _filter_inverted(d, np.empty_like(d), np.empty_like(d))
    np.subtract(top, d, out=d, where=d > _VALID)
    return d


def _filter_inverted(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """IP-Basic's filters on the inverted map ``a``: the diamond dilation, the closing, the 7 x 7 hole fill, the
    median and the bilateral filter, through the scratch maps ``b`` and ``c`` of its shape (float32, C order);
    returns ``b``, which holds the result (``a`` and ``c`` are overwritten)."""
    cv2.dilate(a, _DIAMOND_5, dst=b)
    cv2.morphologyEx(b, cv2.MORPH_CLOSE, _FULL_5, dst=c)
    cv2.dilate(c, _FULL_7, dst=b)
    _fill_holes(c, b)
    cv2.medianBlur(c, 5, dst=a)
    _bilateral_baseline(a, b)
    return b


_BASELINE_LOCK = threading.Lock()


def _bilateral_baseline(src: np.ndarray, dst: np.ndarray) -> None:
    """IP-Basic's bilateral filter (5, 1.5, 2.0) by OpenCV's baseline kernel, the same on every processor.

    OpenCV picks its float kernels by the processor's instruction sets (AVX2, AVX-512, ...), and those round
    differently: on the real KITTI frames ~40 % of a dense map's pixels moved, by up to 8e-5 m, between this
    machine's AVX2 kernel and the baseline one. A stored map (``--depth-dense``) must not depend on where it was
    converted, so dispatch is turned off for this call (``cv2.setUseOptimized``: process-wide, hence the lock and
    the restore; 3x the optimized filter's time). The other steps are minima, maxima and order statistics:
    exact on every path."""
    with _BASELINE_LOCK:
        optimized = cv2.useOptimized()
        cv2.setUseOptimized(False)
        try:
            cv2.bilateralFilter(src, 5, 1.5, 2.0, dst=dst)
        finally:
            cv2.setUseOptimized(optimized)


_BAND_MARGIN = 16
"""Rows kept around the rows holding values. The filters' reaches add up to 13 rows (dilation 2, closing 2 + 2,
hole fill 3, median 2, bilateral 2), and the band's edge rows that a kernel reads past the band (at most 3) must
still be zero at every step, so that OpenCV's borders at the band's edge give what the zeros beyond it give;
the bilateral filter's range table is built from the map's minimum and maximum, which the band keeps (its
edge rows are zero)."""

_VALID32 = np.float32(_VALID)  # what numpy compares a float32 map with (NEP 50): the compiled passes use it too
_TOP32 = np.float32(MAX_DEPTH)


@numba.njit(cache=True, nogil=True)
def _band_rows(sparse: np.ndarray) -> tuple[int, int]:
    # the rows [lo, hi) the completion can give a value: those whose inverted value is nonzero (not 0, not exactly
    # MAX_DEPTH), widened by _BAND_MARGIN; (0, 0) for none
    first, last = -1, -1
    for i in range(sparse.shape[0]):
        for j in range(sparse.shape[1]):
            v = sparse[i, j]
            if v != 0 and v != _TOP32:
                if first < 0:
                    first = i
                last = i
                break
    if first < 0:
        return 0, 0
    return max(first - _BAND_MARGIN, 0), min(last + 1 + _BAND_MARGIN, sparse.shape[0])


@numba.njit(cache=True, nogil=True)
def _invert(src: np.ndarray, out: np.ndarray) -> None:
    # IP-Basic's inversion, max_depth - z where z > 0.1 m (float32 arithmetic, as numpy's)
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            v = src[i, j]
            out[i, j] = _TOP32 - v if v > _VALID32 else v


@numba.njit(cache=True, nogil=True)
def _fill_holes(d: np.ndarray, dilated: np.ndarray) -> None:
    # the empty pixels of d take the 7 x 7 dilation's value (np.where(d < 0.1, dilated, d), in place)
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            if d[i, j] < _VALID32:
                d[i, j] = dilated[i, j]


@numba.njit(cache=True, nogil=True)
def _invert_back(d: np.ndarray, valid: np.ndarray, use_valid: bool, out: np.ndarray) -> None:
    # inverted back; written where it is a depth (> 0.1 m) and the pixel shows the source image
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            v = d[i, j]
            if v > _VALID32:
                v = _TOP32 - v
            if v > _VALID32 and (not use_valid or valid[i, j]):
                out[i, j] = v


_SCRATCH = threading.local()


def _scratch(shape: tuple[int, int]) -> list[np.ndarray]:
    """Three float32 maps of ``shape``, kept per thread and reused: fresh 2 MB maps cost page faults each time,
    as much as a filter (benchmarks/README.md, ``depth.py``)."""
    cached = getattr(_SCRATCH, "maps", None)
    if cached is None or cached[0].shape != shape:
        cached = [np.empty(shape, dtype=np.float32) for _ in range(3)]
        _SCRATCH.maps = cached
    return cached


def complete_depth(depth_map: np.ndarray, valid_pixels: np.ndarray | None = None) -> np.ndarray:
    """The dense depth map of a sparse one (module docstring).

    Parameters
    ----------
    depth_map : (H, W) float, metres, 0 where no point (:func:`occdata.labels.depth_index.depth_map`).
    valid_pixels : (H, W) bool, the pixels that show the source image (default: all).

    Returns
    -------
    (H, W) float32 metres: IP-Basic's fast completion in the valid pixels, 0 where it gives none (a value of
    0.1 m or less) and outside the valid pixels.

    Notes
    -----
    Only the band of rows that hold points, widened by every filter's reach, is completed (the rows above a
    LiDAR's highest beam stay 0 through every filter): the same values as :func:`ip_basic_fast` of the whole
    map, to the bit (``tests/test_labels_depth_dense.py``), in less time where the scan leaves the top of the
    image empty (benchmarks/README.md, ``depth.py``).
    """
    sparse = _check_map(depth_map, copy=False)
    dense = np.zeros(sparse.shape, dtype=np.float32)
    lo, hi = _band_rows(sparse)
    if hi > lo:
        a, b, c = (m[: hi - lo] for m in _scratch(sparse.shape))
        _invert(sparse[lo:hi], a)
        filtered = _filter_inverted(a, b, c)
        valid = np.ones((1, 1), dtype=bool)
        if valid_pixels is not None:
            valid = np.asarray(valid_pixels, dtype=bool)
            if valid.shape != sparse.shape:
                raise ValueError(f"valid_pixels is {valid.shape}, the depth map {sparse.shape}")
            valid = valid[lo:hi]
        _invert_back(filtered, valid, valid_pixels is not None, dense[lo:hi])
    return dense
