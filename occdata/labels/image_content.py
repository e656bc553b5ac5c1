"""Where an augmented image shows the source image: its extent, the valid pixels and the valid cells.

A crop that reaches past the source image (a zoom-out ``RandomCropScale``, a taller ``Resize``) fills the
rest with black padding. Image labels must not be made there (CONVENTIONS, 'Depth-index map and frustum
occupancy', with the rule below), and a loss needs to know where the image is padding.

The *source extent* is the source image's outer pixel edges ``(x1, y1, x2, y2)`` expressed in the current
image's pixel coordinates: ``(-0.5, -0.5, W - 0.5, H - 0.5)`` before any augmentation, then mapped by each
flip and crop like a 2D box (never clipped). Flips and axis-aligned crops keep it a rectangle.

The rule, at pixel granularity so that the labels and the masks a loss uses agree exactly:

- pixel (r, c) of the current image is *valid* when its centre (c, r) lies in the source extent,
  ``x1 <= c < x2`` and ``y1 <= r < y2``: it maps back onto a pixel of the source image;
- a LiDAR point labels the depth-index map (and so the frustum) only if the pixel it falls in is valid;
- a feature cell is *valid* when at least one of its pixels is. A cell that straddles the border therefore
  takes the smallest bin of the points in its valid pixels only; a cell entirely in padding is -1 (no point:
  frustum unknown); a cell entirely inside the image is unchanged. ``depth_index >= 0`` implies a valid cell.

Applying this rule to the sample as augmented gives the same labels whichever order of flips and crops led
there: labels still commute with augmentation (the extent is one more leaf of the sample, like its K).
"""

from __future__ import annotations

import numpy as np

from occdata.geometry.camera import check_extent, check_image_size, feature_shape


def _valid_lines(lo: float, hi: float, n: int) -> np.ndarray:
    """(n,) bool: which pixel centres 0 .. n-1 lie in [lo, hi)."""
    centres = np.arange(n, dtype=np.float64)
    return (centres >= lo) & (centres < hi)


def valid_pixels(extent, image_size) -> np.ndarray:
    """Pixels of an (H, W) image that show the source image: (H, W) bool (see the module docstring)."""
    h, w = check_image_size(image_size)
    x1, y1, x2, y2 = check_extent(extent)
    return _valid_lines(y1, y2, h)[:, None] & _valid_lines(x1, x2, w)[None, :]


def valid_cells(extent, image_size, stride: int) -> np.ndarray:
    """Feature cells holding at least one valid pixel: (ceil(H/s), ceil(W/s)) bool."""
    h, w = check_image_size(image_size)
    hf, wf = feature_shape((h, w), stride)
    x1, y1, x2, y2 = check_extent(extent)
    s = int(stride)

    def any_per_cell(lines: np.ndarray, nf: int) -> np.ndarray:
        padded = np.zeros(nf * s, dtype=bool)
        padded[: len(lines)] = lines
        return padded.reshape(nf, s).any(axis=1)

    rows = any_per_cell(_valid_lines(y1, y2, h), hf)
    cols = any_per_cell(_valid_lines(x1, x2, w), wf)
    return rows[:, None] & cols[None, :]
