"""Image-space panels: the boxes on the image, the depth-index map over it, and the depth colour bar.

Pure functions: numpy RGB uint8 (H, W, 3) in, a new RGB uint8 image out. Geometry follows CONVENTIONS.md:
pixel centres on integers, boxes (x, y, z, l, w, h, yaw) in the sample frame, ``cam_to_frame`` the camera's
pose in it, (u, v, 1) ~ K (x, y, z) in the OpenCV camera frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from occdata.geometry import box_corners, invert, transform_points
from occdata.labels import DepthBins
from occdata.viz.colours import (
    BACKGROUND_RGB,
    DONTCARE_RGB,
    TEXT_RGB,
    class_names,
    depth_bin_colours,
    label_colours,
    text_colour_on,
)
from occdata.viz.text import SMALL, corner_brackets, dashed_rectangle, hatch, put_text, text_width

# corner pairs of the 12 edges (corner order of occdata.geometry.box_corners: top face 0-3 counter-clockwise
# from front-left, bottom face 4-7 likewise), and the front face's diagonals, which mark the heading
_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))
_FRONT_CROSS = ((0, 5), (1, 4))
_NEAR = 0.1  # m: edges are clipped to z_cam >= this before projection
_DIM = 0.35  # brightness of the image under the depth-index map
HATCH_RGB = (120, 120, 130)


def _project_segment(K: np.ndarray, p: np.ndarray, q: np.ndarray):
    """Pixel end points (x, y) of camera-frame segment p-q clipped to z >= _NEAR, or None if behind."""
    if p[2] < _NEAR and q[2] < _NEAR:
        return None
    if p[2] < _NEAR or q[2] < _NEAR:
        s = (_NEAR - p[2]) / (q[2] - p[2])
        r = p + s * (q - p)
        p, q = (r, q) if p[2] < _NEAR else (p, r)
    a, b = K @ p, K @ q
    pa, pb = (a[0] / a[2], a[1] / a[2]), (b[0] / b[2], b[1] / b[2])
    if max(abs(v) for v in pa + pb) > 1e5:  # OpenCV's int coordinates; such a line crosses no pixel anyway
        return None
    return (round(pa[0]), round(pa[1])), (round(pb[0]), round(pb[1]))


def _tag(image: np.ndarray, text: str, x: float, y: float, colour) -> None:
    """A small filled label with ``text`` whose lower left corner is at (x, y), kept inside the image."""
    h, w = image.shape[:2]
    tw = text_width(text, SMALL) + 6
    th = 15
    x0 = int(np.clip(round(x), 0, max(0, w - tw)))
    y1 = int(np.clip(round(y), th, h))
    cv2.rectangle(image, (x0, y1 - th), (x0 + tw, y1), colour, -1)
    put_text(image, text, (x0 + 3, y1 - 4), text_colour_on(colour), SMALL)


def draw_boxes(
    image: np.ndarray,
    K: np.ndarray,
    cam_to_frame: np.ndarray,
    boxes_3d: np.ndarray,
    boxes_2d: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    ignore_boxes_2d: np.ndarray | None = None,
    classes: Sequence[str] | None = None,
    tags: bool = True,
) -> np.ndarray:
    """The image with the 3D boxes as wireframes, the 2D boxes as corner brackets and DontCare in grey.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB.
    K : (3, 3) intrinsics of this image.
    cam_to_frame : (4, 4) camera pose in the sample frame.
    boxes_3d : (M, 7) sample frame (x, y, z, l, w, h, yaw), metres and radians; the front face carries a cross.
    boxes_2d : (M, 4) (x1, y1, x2, y2) pixels, or None.
    labels : (M,) int class indices into ``classes`` (the colours, :data:`occdata.viz.CLASS_COLOURS`).
    ignore_boxes_2d : (G, 4) pixels: DontCare regions, grey and dashed.
    classes : class names the labels index; None: "class k".
    tags : label each object with its class and the forward distance x of its centre (m).

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    out = np.ascontiguousarray(np.array(image, dtype=np.uint8, copy=True))
    boxes_3d = np.asarray(boxes_3d, dtype=np.float64).reshape(-1, 7)
    m = len(boxes_3d)
    if boxes_2d is not None:
        boxes_2d = np.asarray(boxes_2d, dtype=np.float64).reshape(-1, 4)
    n = max(m, 0 if boxes_2d is None else len(boxes_2d))
    labels = np.zeros(n, np.int64) if labels is None else np.asarray(labels, dtype=np.int64).reshape(-1)
    if len(labels) != n:
        raise ValueError(f"{len(labels)} labels for {m} 3D boxes and {n if boxes_2d is not None else 0} 2D boxes")
    names = class_names(classes, labels)
    colours = label_colours(labels, names)
    if ignore_boxes_2d is not None and len(ignore_boxes_2d):
        shade = out.copy()
        for x1, y1, x2, y2 in np.asarray(ignore_boxes_2d, dtype=np.float64).reshape(-1, 4):
            cv2.rectangle(shade, (round(x1), round(y1)), (round(x2), round(y2)), DONTCARE_RGB, -1)
        out = cv2.addWeighted(out, 0.55, shade, 0.45, 0)
        for x1, y1, x2, y2 in np.asarray(ignore_boxes_2d, dtype=np.float64).reshape(-1, 4):
            dashed_rectangle(out, (x1, y1), (x2, y2), (200, 200, 200), 1)
    anchors = np.full((m, 2), np.nan)  # where each object's tag goes: its 2D box's, else its wireframe's top left
    if m:
        cam = transform_points(invert(cam_to_frame), box_corners(boxes_3d).reshape(-1, 3)).reshape(m, 8, 3)
        order = np.argsort(-cam[:, :, 2].mean(axis=1))  # far first: near boxes are drawn over far ones
        for k in order:
            ends = []
            for a, b in _EDGES + _FRONT_CROSS:
                seg = _project_segment(K, cam[k, a], cam[k, b])
                if seg is not None:
                    thick = 1 if (a, b) in _FRONT_CROSS else 2
                    cv2.line(out, seg[0], seg[1], colours[k], thick, cv2.LINE_AA)
                    ends.extend(seg)
            if ends:
                anchors[k] = np.min(np.asarray(ends, np.float64), axis=0) - (0, 1)
    if boxes_2d is not None:
        for k, box in enumerate(boxes_2d):
            if np.all(np.isfinite(box)):
                corner_brackets(out, box, colours[k], 2)
                if k < m:
                    anchors[k] = (box[0], box[1] - 1)
    if tags:
        for k in range(m):
            if np.all(np.isfinite(anchors[k])):
                name = names[labels[k]] if 0 <= labels[k] < len(names) else f"class {labels[k]}"
                _tag(out, f"{name} {boxes_3d[k, 0]:.0f} m", anchors[k][0], anchors[k][1], colours[k])
    return out


def upsample_cells(cells: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    """A (Hf, Wf) feature-cell map as an (H, W) pixel map: cell (i, j) covers pixels [i s, (i+1) s)."""
    s = int(stride)
    big = np.repeat(np.repeat(np.asarray(cells), s, axis=0), s, axis=1)
    return big[: shape[0], : shape[1]]


def depth_overlay(
    image: np.ndarray,
    depth_index: np.ndarray,
    stride: int,
    num_bins: int,
    invalid: np.ndarray | None = None,
) -> np.ndarray:
    """The image darkened, each feature cell that holds a LiDAR bin painted in its bin's colour.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB.
    depth_index : (Hf, Wf) int, the smallest bin of the cell's points, -1 for none (Hf = ceil(H / stride)).
    stride : the feature stride, px.
    num_bins : D, for the colours (:func:`occdata.viz.colours.depth_bin_colours`: near red, far blue).
    invalid : (H, W) bool or None: pixels that do not show the source image (padding), hatched.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    h, w = image.shape[:2]
    di = np.asarray(depth_index).astype(np.int64)
    valid = di >= 0
    table = depth_bin_colours(num_bins)
    colour = table[np.clip(di, 0, len(table) - 1)]
    big = upsample_cells(colour, stride, (h, w))
    mask = upsample_cells(valid, stride, (h, w))
    out = (np.asarray(image, dtype=np.float32) * _DIM).astype(np.uint8)
    out[mask] = big[mask]
    if invalid is not None:
        hatch(out, np.asarray(invalid, dtype=bool), HATCH_RGB)
    return out


def depth_map_overlay(
    image: np.ndarray, depth_map: np.ndarray, bins: DepthBins, invalid: np.ndarray | None = None, dot: int = 3
) -> np.ndarray:
    """The image darkened, each pixel with a depth painted in its depth's colour, ``dot`` x ``dot`` px so that
    a sparse map's point shows (the nearest wins where two squares meet; ``dot=1`` for a dense map).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB.
    depth_map : (H, W) float, metres, 0 where no point.
    bins : the colours' scale (the depth-index map's bins: near red, far blue; depths beyond the range take
        the end colours).
    invalid : (H, W) bool or None: pixels that do not show the source image (padding), hatched.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    dm = np.asarray(depth_map, dtype=np.float32)
    near = np.where(dm > 0, dm, np.inf)
    if dot > 1:
        near = cv2.erode(near, np.ones((dot, dot), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    has = np.isfinite(near)
    table = depth_bin_colours(bins.num_bins)
    k = np.zeros(dm.shape, dtype=np.int64)
    k[has] = np.clip(np.floor(bins.continuous_index(near[has].astype(np.float64))), 0, bins.num_bins - 1)
    out = (np.asarray(image, dtype=np.float32) * _DIM).astype(np.uint8)
    out[has] = table[k[has]]
    if invalid is not None:
        hatch(out, np.asarray(invalid, dtype=bool), HATCH_RGB)
    return out


_BAR_LABEL = "depth"
_BAR_TOP, _BAR_BOTTOM = 8, 24  # rows of the bar in the colour bar's strip


def _bar_span(width: int) -> tuple[int, int]:
    """First column and length (px) of the bar in a colour bar ``width`` px wide."""
    x0 = 12 + text_width(_BAR_LABEL) + 12
    return x0, max(1, width - 28 - x0)


def depth_ticks(bins: DepthBins, width: int, min_gap: float = 46.0) -> list[tuple[float, int]]:
    """The ticks of :func:`depth_colour_bar` ``(width, bins)``: (depth m, column px) pairs, left to right.

    The depths are the range's ends and round numbers between, at least ``min_gap`` px apart; each sits at
    its bin coordinate, ``x0 + continuous_index(d) / D * length``.
    """
    x0, length = _bar_span(width)
    candidates = [1, 2, 3, 5, 10, 15, 20, 30, 40, 50, 60, 80, 100, 150, 200]
    lo, hi = bins.depth_min, bins.depth_max
    depths = [lo] + [float(d) for d in candidates if lo < d < hi] + [hi]
    pos = [float(bins.continuous_index(d)) / bins.num_bins * length for d in depths]
    keep = [0]
    for k in range(1, len(depths) - 1):  # a round depth too close to its neighbour or to the far end is left out
        if pos[k] - pos[keep[-1]] >= min_gap and pos[-1] - pos[k] >= min_gap:
            keep.append(k)
    keep.append(len(depths) - 1)
    return [(depths[k], x0 + min(int(round(pos[k])), length - 1)) for k in keep]


def _fmt_m(d: float) -> str:
    return f"{d:.0f}" if abs(d - round(d)) < 1e-9 else f"{d:.1f}"


def depth_colour_bar(width: int, bins: DepthBins) -> np.ndarray:
    """A colour bar of the depth bins, ticks labelled in metres at their bins' places.

    The bar runs over the bins (bin k at k / D of its length); the labels are depths placed at their own bin
    coordinate (:meth:`DepthBins.continuous_index`, see :func:`depth_ticks`), so non-uniform (LID, SID) bins
    show as uneven spacing of round depths.

    Returns
    -------
    (48, width, 3) uint8 RGB.
    """
    out = np.empty((48, width, 3), np.uint8)
    out[:] = BACKGROUND_RGB
    x0, length = _bar_span(width)
    table = depth_bin_colours(bins.num_bins)
    ks = np.minimum((np.arange(length) + 0.5) / length * bins.num_bins, bins.num_bins - 1).astype(np.int64)
    y0, y1 = _BAR_TOP, _BAR_BOTTOM
    out[y0:y1, x0 : x0 + length] = table[ks][None]
    put_text(out, _BAR_LABEL, (12, y1 - 2))
    for d, x in depth_ticks(bins, width):
        cv2.line(out, (x, y0 - 3), (x, y1 + 2), TEXT_RGB, 1)
        text = f"{_fmt_m(d)} m"
        tx = int(np.clip(x - text_width(text, SMALL) // 2, 0, width - text_width(text, SMALL) - 1))
        put_text(out, text, (tx, y1 + 17), TEXT_RGB, SMALL)
    return out
