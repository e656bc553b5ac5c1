"""Pictures of a sample: boxes on the image, the depth-index overlay, a bird's-eye view of the voxel grid.

Pure functions: numpy RGB images in, numpy RGB images out (uint8 (H, W, 3)); writing files is the caller's.
"""

from __future__ import annotations

import cv2
import numpy as np

from occdata.geometry import box_corners, invert, transform_points
from occdata.labels import VoxelGrid

# one colour a class index (RGB), cycling
PALETTE = np.array(
    [[255, 64, 64], [64, 160, 255], [255, 200, 0], [170, 90, 255], [0, 220, 140], [255, 120, 200]], np.uint8
)
OCCUPIED_RGB = (250, 250, 250)
FREE_RGB = (40, 120, 70)
UNKNOWN_RGB = (25, 25, 35)

# corner pairs of the 12 edges (corner order of occdata.geometry.box_corners: top face 0-3, bottom 4-7)
_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
_NEAR = 0.1  # m: edges are clipped to z_cam >= this before projection


def _colour(label: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in PALETTE[int(label) % len(PALETTE)])


def draw_boxes(
    image: np.ndarray,
    K: np.ndarray,
    cam_to_frame: np.ndarray,
    boxes_3d: np.ndarray,
    boxes_2d: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    ignore_boxes_2d: np.ndarray | None = None,
) -> np.ndarray:
    """Image with the 3D boxes' wireframes (projected with K and the camera) and the 2D boxes (thin).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB.
    K : (3, 3); cam_to_frame : (4, 4); boxes_3d : (M, 7) sample frame; boxes_2d : (M, 4) pixels;
    labels : (M,) class indices (colours); ignore_boxes_2d : (G, 4) DontCare regions, drawn grey.
    """
    out = np.ascontiguousarray(image.copy())
    m = len(boxes_3d)
    labels = np.zeros(m, np.int64) if labels is None else np.asarray(labels)
    if ignore_boxes_2d is not None:
        for x1, y1, x2, y2 in np.asarray(ignore_boxes_2d).reshape(-1, 4):
            cv2.rectangle(out, (round(x1), round(y1)), (round(x2), round(y2)), (128, 128, 128), 1)
    if boxes_2d is not None:
        for k, (x1, y1, x2, y2) in enumerate(np.asarray(boxes_2d).reshape(-1, 4)):
            cv2.rectangle(out, (round(x1), round(y1)), (round(x2), round(y2)), _colour(labels[k]), 1)
    if m:
        corners = box_corners(boxes_3d).reshape(-1, 3)
        cam = transform_points(invert(cam_to_frame), corners).reshape(m, 8, 3)
        for k in range(m):
            for a, b in _EDGES:
                p, q = cam[k, a].copy(), cam[k, b].copy()
                if p[2] < _NEAR and q[2] < _NEAR:
                    continue
                if p[2] < _NEAR or q[2] < _NEAR:  # clip the edge at the near plane
                    s = (_NEAR - p[2]) / (q[2] - p[2])
                    r = p + s * (q - p)
                    p, q = (r, q) if p[2] < _NEAR else (p, r)
                u1 = K @ p
                u2 = K @ q
                pt1 = (round(u1[0] / u1[2]), round(u1[1] / u1[2]))
                pt2 = (round(u2[0] / u2[2]), round(u2[1] / u2[2]))
                if max(abs(v) for v in pt1 + pt2) > 1e5:
                    continue
                cv2.line(out, pt1, pt2, _colour(labels[k]), 2, cv2.LINE_AA)
    return out


def depth_overlay(image: np.ndarray, depth_index: np.ndarray, stride: int, num_bins: int) -> np.ndarray:
    """Image darkened, with each feature cell that holds a LiDAR bin coloured by its bin (near: warm)."""
    h, w = image.shape[:2]
    di = np.asarray(depth_index)
    valid = di >= 0
    scaled = np.where(valid, 255 - (di.astype(np.float64) * 255 / max(1, num_bins - 1)), 0).astype(np.uint8)
    colour = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)[..., ::-1]
    big = np.repeat(np.repeat(colour, stride, axis=0), stride, axis=1)[:h, :w]
    mask = np.repeat(np.repeat(valid, stride, axis=0), stride, axis=1)[:h, :w]
    out = (image.astype(np.float32) * 0.35).astype(np.uint8)
    out[mask] = big[mask]
    return out


def bev_occupancy(
    voxel_occupancy: np.ndarray,
    grid: VoxelGrid,
    boxes_3d: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    pixels_per_voxel: int = 2,
) -> np.ndarray:
    """Bird's-eye view of a voxel grid: forward (+x) up, left (+y) left.

    A column is occupied if any of its voxels is, else free if any is free, else unknown; three colours.
    Box footprints are drawn on top.
    """
    occ = np.asarray(voxel_occupancy)
    occupied = (occ == 1).any(axis=2)
    free = (occ == 0).any(axis=2) & ~occupied
    X, Y = occupied.shape
    img = np.empty((X, Y, 3), np.uint8)
    img[:] = UNKNOWN_RGB
    img[free] = FREE_RGB
    img[occupied] = OCCUPIED_RGB
    img = img[::-1, ::-1]  # row 0 = far x, column 0 = +y (left)
    s = int(pixels_per_voxel)
    img = np.ascontiguousarray(np.repeat(np.repeat(img, s, axis=0), s, axis=1))
    if boxes_3d is not None and len(boxes_3d):
        labels = np.zeros(len(boxes_3d), np.int64) if labels is None else np.asarray(labels)
        lo, vs = grid.origin, grid.size
        for k, c in enumerate(box_corners(boxes_3d)[:, :4, :2]):
            col = (Y - (c[:, 1] - lo[1]) / vs[1]) * s
            row = (X - (c[:, 0] - lo[0]) / vs[0]) * s
            pts = np.stack([col, row], axis=1).round().astype(np.int32)
            cv2.polylines(img, [pts], True, _colour(labels[k]), 1, cv2.LINE_AA)
    return img


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """The image with a caption bar on top; the text wraps onto as many lines as the width needs."""
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.5
    width = image.shape[1] - 12
    lines, line = [], ""
    for word in text.split(" "):
        trial = f"{line} {word}".strip()
        if line and cv2.getTextSize(trial, font, scale, 1)[0][0] > width:
            lines.append(line)
            line = word
        else:
            line = trial
    lines.append(line)
    bar = np.full((8 + 18 * len(lines), image.shape[1], 3), 20, np.uint8)
    for k, text_line in enumerate(lines):
        cv2.putText(bar, text_line, (6, 18 + 18 * k), font, scale, (230, 230, 230), 1, cv2.LINE_AA)
    return np.concatenate([bar, image], axis=0)


def stack_vertical(images: list[np.ndarray]) -> np.ndarray:
    """Stack RGB images top to bottom, padding narrower ones on the right with black."""
    w = max(im.shape[1] for im in images)
    rows = [np.pad(im, ((0, 0), (0, w - im.shape[1]), (0, 0))) for im in images]
    return np.concatenate(rows, axis=0)


def sample_figure(sample: dict, grid: VoxelGrid, stride: int, num_bins: int, classes=()) -> np.ndarray:
    """One picture of a numpy sample: boxes on the image, depth-index overlay, bird's-eye voxel view."""
    image = sample["image"]
    labels = sample.get("labels")
    name = str(sample.get("frame_id", ""))
    counts = (
        ", ".join(f"{(labels == k).sum()} {c}" for k, c in enumerate(classes)) if labels is not None else ""
    )
    panels = [
        caption(
            draw_boxes(
                image,
                sample["K"],
                sample["cam_to_frame"],
                sample.get("boxes_3d", np.zeros((0, 7))),
                sample.get("boxes_2d"),
                labels,
                sample.get("ignore_boxes_2d"),
            ),
            f"{name}: 3D boxes (thick) and 2D boxes (thin); {counts}",
        )
    ]
    if "depth_index" in sample:
        di = sample["depth_index"]
        panels.append(
            caption(
                depth_overlay(image, di, stride, num_bins),
                f"depth-index map, stride {stride}: {(di >= 0).sum()} of {di.size} cells hold a bin "
                "(near: red, far: blue)",
            )
        )
    if "voxel_occupancy" in sample:
        vo = sample["voxel_occupancy"]
        bev = bev_occupancy(vo, grid, sample.get("boxes_3d"), labels)
        frac = [(vo == v).mean() * 100 for v in (1, 0, -1)]
        panels.append(
            caption(
                bev,
                f"voxel grid {vo.shape}, bird's-eye: occupied {frac[0]:.1f}% (white), "
                f"free {frac[1]:.1f}% (green), unknown {frac[2]:.1f}% (dark)",
            )
        )
    return stack_vertical(panels)


def write_png(path, image: np.ndarray) -> None:
    """Write an RGB image as PNG."""
    if not cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1])):
        raise OSError(f"could not write {path}")
