"""The bird's-eye view of a voxel grid: metre axes, the ego vehicle, the camera's field of view, the boxes.

Forward (+x) is up and left (+y) is left: the road seen from above, as on a navigation map turned to the
heading. The panel fills the width it is given: the scale (px per metre) follows from the width, the height
from the scale.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from occdata.geometry import box_corners
from occdata.labels import VoxelGrid
from occdata.viz.colours import (
    BACKGROUND_RGB,
    CAMERA_FOV_RGB,
    EGO_RGB,
    FREE_RGB,
    MUTED_RGB,
    OCCUPIED_RGB,
    TEXT_RGB,
    UNKNOWN_RGB,
    class_names,
    label_colours,
)
from occdata.viz.text import SMALL, dashed_line, put_text, text_width

EGO_LENGTH = 4.6
EGO_WIDTH = 1.8
"""The ego vehicle's outline (m): a car's size, centred on the sample-frame origin (which sits, to centimetres,
at the reference frame's origin: KITTI's Velodyne on the roof, Waymo's vehicle frame origin). A marker of where
the car is and where it heads, not its exact footprint."""

# margins (px) around the plot area: tick labels left and below, the axis title on top
_LEFT, _RIGHT, _TOP, _BOTTOM = 46, 16, 26, 40
_TICK = 10.0  # m between ticks and grid lines


@dataclass(frozen=True)
class BevView:
    """The map between sample-frame metres (x forward, y left) and the panel's pixels.

    Attributes
    ----------
    x_lo, x_hi, y_lo, y_hi : metres shown: x from ``x_lo`` (bottom) to ``x_hi`` (top), y from ``y_hi`` (left)
        to ``y_lo`` (right).
    ppm : pixels per metre, the same on both axes.
    left, top : the plot area's first column and row in the panel, px.
    width, height : the panel's size, px.
    """

    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float
    ppm: float
    left: int
    top: int
    width: int
    height: int

    @property
    def plot_width(self) -> int:
        return self.width - self.left - _RIGHT

    @property
    def plot_height(self) -> int:
        return self.height - self.top - _BOTTOM

    def pixel(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Panel pixel coordinates (column, row), float, of sample-frame points (x, y) m; pixel centres on
        integers (the plot area's outer edge is at ``left - 0.5``, ``top - 0.5``)."""
        col = self.left - 0.5 + (self.y_hi - np.asarray(y, np.float64)) * self.ppm
        row = self.top - 0.5 + (self.x_hi - np.asarray(x, np.float64)) * self.ppm
        return col, row

    def metres(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Sample-frame (x, y) m of panel pixel centres (column, row): the inverse of :meth:`pixel`."""
        y = self.y_hi - (np.asarray(col, np.float64) - self.left + 0.5) / self.ppm
        x = self.x_hi - (np.asarray(row, np.float64) - self.top + 0.5) / self.ppm
        return x, y


def bev_view(grid: VoxelGrid, width: int) -> BevView:
    """The view of a panel ``width`` px wide showing the whole grid and the ego vehicle.

    The grid's y extent fills the plot width; x extends below the grid to show the ego vehicle at the origin
    (KITTI's and Waymo's grids start at x = 2 m) with 1 m to spare.
    """
    lo, hi = grid.origin, grid.upper
    x_lo = min(float(lo[0]), -EGO_LENGTH / 2 - 1.0)
    x_hi = max(float(hi[0]), EGO_LENGTH / 2 + 1.0)
    y_lo = min(float(lo[1]), -EGO_WIDTH)
    y_hi = max(float(hi[1]), EGO_WIDTH)
    plot_w = int(width) - _LEFT - _RIGHT
    if plot_w < 50:
        raise ValueError(f"a bird's-eye panel needs at least {50 + _LEFT + _RIGHT} px of width, got {width}")
    ppm = plot_w / (y_hi - y_lo)
    plot_h = int(math.ceil((x_hi - x_lo) * ppm))
    return BevView(x_lo, x_hi, y_lo, y_hi, ppm, _LEFT, _TOP, int(width), _TOP + plot_h + _BOTTOM)


def column_states(voxel_occupancy: np.ndarray) -> np.ndarray:
    """(X, Y) int8 state of each vertical column of an (X, Y, Z) grid: 1 if any voxel is occupied, else 0 if
    any is free, else -1 (unknown)."""
    occ = np.asarray(voxel_occupancy)
    occupied = (occ == 1).any(axis=2)
    free = (occ == 0).any(axis=2)
    return np.where(occupied, 1, np.where(free, 0, -1)).astype(np.int8)


def _pts(col: np.ndarray, row: np.ndarray) -> np.ndarray:
    return np.stack([col, row], axis=-1).round().astype(np.int32)


def _grid_lines(image: np.ndarray, view: BevView, colour, alpha: float) -> None:
    """Faint grid lines every _TICK metres over the plot area, in place."""
    overlay = image.copy()
    x0, y0 = view.left, view.top
    x1, y1 = view.left + view.plot_width - 1, view.top + view.plot_height - 1
    for x in np.arange(math.ceil(view.x_lo / _TICK) * _TICK, view.x_hi + 1e-9, _TICK):
        _, r = view.pixel(x, 0.0)
        cv2.line(overlay, (x0, int(round(float(r)))), (x1, int(round(float(r)))), colour, 1)
    for y in np.arange(math.ceil(view.y_lo / _TICK) * _TICK, view.y_hi + 1e-9, _TICK):
        c, _ = view.pixel(0.0, y)
        cv2.line(overlay, (int(round(float(c))), y0), (int(round(float(c))), y1), colour, 1)
    cv2.addWeighted(overlay, alpha, image, 1 - alpha, 0, dst=image)


def _axes(image: np.ndarray, view: BevView) -> None:
    """Ticks and labels in metres: x on the left edge, y along the bottom; axis titles. In place."""
    x0, y0 = view.left, view.top
    x1, y1 = view.left + view.plot_width - 1, view.top + view.plot_height - 1
    cv2.rectangle(image, (x0 - 1, y0 - 1), (x1 + 1, y1 + 1), MUTED_RGB, 1)
    for x in np.arange(math.ceil(view.x_lo / _TICK) * _TICK, view.x_hi + 1e-9, _TICK):
        _, r = view.pixel(x, 0.0)
        r = int(round(float(r)))
        cv2.line(image, (x0 - 6, r), (x0 - 1, r), TEXT_RGB, 1)
        text = f"{x:.0f}"
        put_text(image, text, (x0 - 9 - text_width(text, SMALL), r + 5), TEXT_RGB, SMALL)
    for y in np.arange(math.ceil(view.y_lo / _TICK) * _TICK, view.y_hi + 1e-9, _TICK):
        c, _ = view.pixel(0.0, y)
        c = int(round(float(c)))
        cv2.line(image, (c, y1 + 1), (c, y1 + 6), TEXT_RGB, 1)
        text = f"{y:.0f}"
        put_text(image, text, (c - text_width(text, SMALL) // 2, y1 + 20), TEXT_RGB, SMALL)
    # axis titles: x above the left axis with an arrow up, y under the bottom axis with an arrow to the left
    cv2.arrowedLine(image, (x0 - 28, y0 + 60), (x0 - 28, y0 - 20), TEXT_RGB, 1, cv2.LINE_AA, tipLength=0.12)
    put_text(image, "x forward (m)", (x0 - 18, y0 - 9), TEXT_RGB)
    title = "y left (m)"
    cx = x0 + view.plot_width // 2
    put_text(image, title, (cx - text_width(title) // 2, y1 + 36), TEXT_RGB)
    ax = cx - text_width(title) // 2 - 10
    cv2.arrowedLine(image, (ax, y1 + 31), (ax - 70, y1 + 31), TEXT_RGB, 1, cv2.LINE_AA, tipLength=0.15)


def _camera_fov(image: np.ndarray, view: BevView, K: np.ndarray, cam_to_frame: np.ndarray, image_size) -> None:
    """The image's left and right edge rays from the camera centre, dashed, clipped to the plot. In place."""
    h, w = (int(v) for v in image_size)
    K = np.asarray(K, np.float64)
    pose = np.asarray(cam_to_frame, np.float64)
    centre = pose[:3, 3]
    c0, r0 = view.pixel(centre[0], centre[1])
    rect = (view.left, view.top, view.plot_width, view.plot_height)
    reach = 4 * (view.x_hi - view.x_lo + view.y_hi - view.y_lo)  # m: beyond any edge of the view
    for u in (-0.5, w - 0.5):
        ray = pose[:3, :3] @ np.linalg.solve(K, np.array([u, K[1, 2], 1.0]))
        flat = ray[:2] / max(1e-12, float(np.hypot(ray[0], ray[1])))
        far = centre[:2] + flat * reach
        c1, r1 = view.pixel(far[0], far[1])
        ok, p, q = cv2.clipLine(rect, (int(round(float(c0))), int(round(float(r0)))),
                                (int(round(float(c1))), int(round(float(r1)))))  # fmt: skip
        if ok:  # dark under light: visible on the white of occupied columns and on the dark of unknown ones
            dashed_line(image, p, q, (0, 0, 0), 3, dash=8, gap=6)
            dashed_line(image, p, q, CAMERA_FOV_RGB, 1, dash=8, gap=6)


def _ego(image: np.ndarray, view: BevView) -> None:
    """The ego vehicle: a car-sized outline centred on the origin, a chevron at its front, the origin dot and
    an arrow "forward" beside it. In place."""
    hl, hw = EGO_LENGTH / 2, EGO_WIDTH / 2
    c, r = view.pixel(np.array([hl, hl, -hl, -hl]), np.array([hw, -hw, -hw, hw]))
    poly = _pts(c, r)
    cv2.fillPoly(image, [poly], (70, 74, 96), cv2.LINE_AA)
    cv2.polylines(image, [poly], True, EGO_RGB, 2, cv2.LINE_AA)
    # chevron pointing forward, in the front third of the car
    c, r = view.pixel(np.array([hl - 1.4, hl - 0.35, hl - 1.4]), np.array([hw * 0.7, 0.0, -hw * 0.7]))
    cv2.polylines(image, [_pts(c, r)], False, EGO_RGB, 2, cv2.LINE_AA)
    oc, orow = view.pixel(0.0, 0.0)
    cv2.circle(image, (int(round(float(oc))), int(round(float(orow)))), 3, EGO_RGB, -1, cv2.LINE_AA)
    # "forward" arrow to the right of the car, below the grid's near edge where there is room, and far enough
    # out that the field of view's rays (from the camera, ~0.3 m ahead of the origin) pass above its tip
    ac, _ = view.pixel(0.0, -hw - 3.0)
    _, ar0 = view.pixel(-hl, 0.0)
    _, ar1 = view.pixel(hl, 0.0)
    ac = int(round(float(ac)))
    cv2.arrowedLine(image, (ac, int(round(float(ar0)))), (ac, int(round(float(ar1)))), EGO_RGB, 2, cv2.LINE_AA,
                    tipLength=0.25)  # fmt: skip
    put_text(image, "forward (+x)", (ac + 8, int(round(float(ar0 + ar1) / 2)) + 5), EGO_RGB)
    put_text(image, "ego", (int(round(float(view.pixel(0.0, hw)[0]))) - 34, int(round(float(orow))) + 5), EGO_RGB)


def bev_panel(
    voxel_occupancy: np.ndarray,
    grid: VoxelGrid,
    width: int,
    boxes_3d: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    classes: Sequence[str] | None = None,
    K: np.ndarray | None = None,
    cam_to_frame: np.ndarray | None = None,
    image_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """Bird's-eye view of a voxel grid, ``width`` px wide, with metre axes, the ego vehicle and the boxes.

    A column is drawn occupied if any of its voxels is, else free if any is, else unknown (three colours:
    :data:`occdata.viz.colours.OCCUPIED_RGB`, ``FREE_RGB``, ``UNKNOWN_RGB``). Each pixel shows the column
    its centre falls in, so the picture is exact at any scale.

    Parameters
    ----------
    voxel_occupancy : (X, Y, Z) int8 of ``grid`` (1 occupied, 0 free, -1 unknown).
    grid : the VoxelGrid (sample frame, metres).
    width : the panel's width, px; the height follows (see :func:`bev_view`).
    boxes_3d : (M, 7) sample frame; drawn as footprints with a line from the centre to the front.
    labels, classes : (M,) class indices into ``classes`` (names), for the colours.
    K, cam_to_frame, image_size : the camera (3, 3), its pose (4, 4) and (H, W): the field of view, dashed.

    Returns
    -------
    (H, width, 3) uint8 RGB, H = :func:`bev_view` ``(grid, width).height``.
    """
    view = bev_view(grid, width)
    out = np.empty((view.height, view.width, 3), np.uint8)
    out[:] = BACKGROUND_RGB
    states = column_states(voxel_occupancy)
    if states.shape != grid.shape[:2]:
        raise ValueError(f"voxel_occupancy of shape {np.shape(voxel_occupancy)} is not of the grid {grid.shape}")
    cols = np.arange(view.left, view.left + view.plot_width)
    rows = np.arange(view.top, view.top + view.plot_height)
    x, _ = view.metres(view.left, rows)
    _, y = view.metres(cols, view.top)
    ix = np.floor((x - grid.origin[0]) / grid.size[0]).astype(np.int64)
    iy = np.floor((y - grid.origin[1]) / grid.size[1]).astype(np.int64)
    # one palette lookup for the plot area: state 0, 1, -1 (index 2), and 3 outside the grid
    code = np.full((len(ix), len(iy)), 3, np.int8)
    in_x = np.flatnonzero((ix >= 0) & (ix < states.shape[0]))
    in_y = np.flatnonzero((iy >= 0) & (iy < states.shape[1]))
    if len(in_x) and len(in_y):
        block = states[ix[in_x]][:, iy[in_y]]
        code[in_x[0] : in_x[-1] + 1, in_y[0] : in_y[-1] + 1] = np.where(block < 0, 2, block)
    palette = np.array([FREE_RGB, OCCUPIED_RGB, UNKNOWN_RGB, BACKGROUND_RGB], np.uint8)
    out[view.top : view.top + view.plot_height, view.left : view.left + view.plot_width] = palette[code]
    _grid_lines(out, view, (150, 150, 175), 0.35)
    if K is not None and cam_to_frame is not None and image_size is not None:
        _camera_fov(out, view, K, cam_to_frame, image_size)
    _ego(out, view)
    if boxes_3d is not None and len(boxes_3d):
        boxes = np.asarray(boxes_3d, np.float64).reshape(-1, 7)
        labels = np.zeros(len(boxes), np.int64) if labels is None else np.asarray(labels, np.int64).reshape(-1)
        colours = label_colours(labels, class_names(classes, labels))
        corners = box_corners(boxes)[:, :4, :2]  # top face: front-left, front-right, rear-right, rear-left
        shade = out.copy()
        polys = []
        for k in range(len(boxes)):
            c, r = view.pixel(corners[k, :, 0], corners[k, :, 1])
            polys.append(_pts(c, r))
            cv2.fillPoly(shade, [polys[-1]], colours[k], cv2.LINE_AA)
        cv2.addWeighted(shade, 0.45, out, 0.55, 0, dst=out)
        for k in range(len(boxes)):
            cv2.polylines(out, [polys[k]], True, colours[k], 2, cv2.LINE_AA)
            front = corners[k, :2].mean(axis=0)
            c, r = view.pixel(np.array([boxes[k, 0], front[0]]), np.array([boxes[k, 1], front[1]]))
            cv2.line(out, tuple(_pts(c, r)[0]), tuple(_pts(c, r)[1]), colours[k], 2, cv2.LINE_AA)
    # boxes and rays beyond the view stop at the plot area's edge: the margins are the axes'
    out[: view.top] = BACKGROUND_RGB
    out[view.top + view.plot_height :] = BACKGROUND_RGB
    out[:, : view.left] = BACKGROUND_RGB
    out[:, view.left + view.plot_width :] = BACKGROUND_RGB
    _axes(out, view)
    return out
