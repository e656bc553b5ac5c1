"""Dense depth from the sparse LiDAR depth map: a classical completion, on the CPU, without learned weights.

:func:`ip_basic_fast` is the fast variant of IP-Basic (Ku, Harakeh and Waslander, "In Defense of Classical
Image Processing: Fast Depth Completion on the CPU", CRV 2018), written again from the paper and its published
description: depths inverted (``max_depth - z``, so that morphology's maximum keeps the nearest surface), a
5 x 5 diamond dilation, a 5 x 5 closing, the holes left filled from a 7 x 7 dilation, a 5 x 5 median and a
bilateral filter (5, 1.5, 2.0), inverted back; no extrapolation to the top of the image (the function's
default). It is the baseline ``benchmarks/depth.py`` measures against.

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

import cv2
import numpy as np

MAX_DEPTH = 100.0
"""Depths are inverted about this (metres) so that a dilation (a maximum) keeps the nearer surface."""

_DIAMOND_5 = np.array(
    [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]], dtype=np.uint8
)
_FULL_5 = np.ones((5, 5), np.uint8)
_FULL_7 = np.ones((7, 7), np.uint8)
_VALID = 0.1  # IP-Basic's threshold between "a depth" and "empty" in the inverted map, metres


def _check_map(depth_map: np.ndarray) -> np.ndarray:
    d = np.asarray(depth_map)
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"a depth map must be (H, W) float, got {d.dtype} {d.shape}")
    return d.astype(np.float32, copy=True)


def ip_basic_fast(depth_map: np.ndarray, max_depth: float = MAX_DEPTH) -> np.ndarray:
    """IP-Basic's fast completion (module docstring) of a sparse (H, W) depth map; (H, W) float32 metres.

    Masked assignments are written as ``np.where`` and ``np.subtract(..., where=)`` over whole images (the same
    values as boolean indexing, without gathering index lists: benchmarks/README.md).
    """
    d = _check_map(depth_map)
    top = np.float32(max_depth)
    np.subtract(top, d, out=d, where=d > _VALID)
    d = cv2.dilate(d, _DIAMOND_5)
    d = cv2.morphologyEx(d, cv2.MORPH_CLOSE, _FULL_5)
    d = np.where(d < _VALID, cv2.dilate(d, _FULL_7), d)
    d = cv2.medianBlur(d, 5)
    d = cv2.bilateralFilter(d, 5, 1.5, 2.0)
    np.subtract(top, d, out=d, where=d > _VALID)
    return d


_BAND_MARGIN = 16
"""Rows kept around the rows holding values. The filters' reaches add up to 13 rows (dilation 2, closing 2 + 2,
hole fill 3, median 2, bilateral 2), and the band's edge rows that a kernel reads past the band (at most 3) must
still be zero at every step, so that OpenCV's borders at the band's edge give what the zeros beyond it give;
the bilateral filter's range table is built from the map's minimum and maximum, which the band keeps (its
edge rows are zero)."""


def _band_rows(nonzero: np.ndarray) -> tuple[int, int]:
    """The rows [lo, hi) the completion can give a value: the rows where the inverted map is nonzero (``nonzero``,
    (H, W) bool), widened by :data:`_BAND_MARGIN`; (0, 0) for none."""
    rows = np.flatnonzero(nonzero.any(axis=1))
    if rows.size == 0:
        return 0, 0
    return max(int(rows[0]) - _BAND_MARGIN, 0), min(int(rows[-1]) + 1 + _BAND_MARGIN, nonzero.shape[0])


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
    sparse = _check_map(depth_map)
    dense = np.zeros_like(sparse)
    # the inversion leaves a value nonzero unless it is 0 or exactly MAX_DEPTH
    lo, hi = _band_rows((sparse != 0) & (sparse != MAX_DEPTH))
    if hi > lo:
        band = ip_basic_fast(sparse[lo:hi])
        # the inversion's "empty" threshold leaves tiny values where the filters smeared zeros: no depth there
        keep = band > _VALID
        if valid_pixels is not None:
            keep &= np.asarray(valid_pixels, dtype=bool)[lo:hi]
        np.copyto(dense[lo:hi], band, where=keep)
    return dense
