"""The kernels of the augmentations: one per (transform, leaf type), pure, registered in a table.

A transform draws its parameters once and calls :func:`flip` or :func:`affine` on every leaf of the sample
(:mod:`occdata.sample`); each dispatches on the leaf's type to the kernel registered for it
(:func:`register_kernel`), and returns any other leaf unchanged. A new leaf type is one kernel per
transform, registered beside its class.

The kernels move geometry only: labels are never warped, they are made after the transforms from the moved
points and camera (:mod:`occdata.labels.stage`). What each kernel does (CONVENTIONS, 'Boxes'):

=============== ================================================ ===============================================
leaf            flip (image u -> W - 1 - u, scene y -> -y)       affine A (crop / resize to out_size)
=============== ================================================ ===============================================
Image           ``pixels[:, ::-1]`` (C-contiguous)               ``cv2.warpAffine``, bilinear, zero padding
DenseDepth      ``depth[:, ::-1]``                               ``cv2.warpAffine``, nearest, zero padding
Camera          K: cx -> W - 1 - cx; source extent flipped;      K: ``A @ K``; source extent: A applied, never
                cam_to_frame unchanged (checked)                 clipped; image size: out_size
LidarPose       ``MIRROR_Y @ lidar_to_frame`` (determinant -1)   unchanged
Points          xyz, origins, seen: y -> -y                      unchanged
Objects         boxes_2d flipped; boxes_3d y -> -y, yaw -> -yaw; boxes_2d: A, clipped; visible_fraction; the
                rotation_y, alpha: a -> pi - a, wrapped          objects filter (:func:`affine_objects`)
IgnoreRegions   flipped                                          A, clipped; regions without area dropped
=============== ================================================ ===============================================

StoredLabels and metadata have no kernel: they pass unchanged (the label stage tells whether a stored label
still applies). Every kernel returns a new leaf and never writes into its input.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

import cv2
import numpy as np

from occdata.geometry.boxes import flip_boxes_3d, wrap_angle
from occdata.geometry.camera import (
    affine_boxes_2d,
    affine_intrinsics,
    check_intrinsics,
    flip_boxes_2d,
    flip_intrinsics,
)
from occdata.geometry.rigid import mirror_y, mirrored_transform
from occdata.sample import Camera, DenseDepth, IgnoreRegions, Image, LidarPose, Objects, Points

Leaf = TypeVar("Leaf")

DEFAULT_MIN_VISIBLE = 0.1
"""Objects whose clipped 2D box keeps less than this fraction of its area are dropped (see
:func:`affine_objects`)."""

# A flip keeps cam_to_frame only if the frame's y axis is -x_cam and its origin lies in x_cam = 0; the frames
# built by occdata.geometry satisfy this to the last bit, so a looser match means a foreign frame.
_FLIP_PLANE_TOLERANCE = 1e-9

_KERNELS: dict[Callable, dict[type, Callable]] = {}


def register_kernel(functional: Callable, leaf_type: type) -> Callable[[Callable], Callable]:
    """Register the decorated function as ``functional``'s kernel for leaves of ``leaf_type``.

    ``@register_kernel(flip, MyLeaf)`` on ``def flip_my_leaf(leaf, width) -> MyLeaf`` makes every RandomFlip
    flip ``MyLeaf`` values too; the kernel takes the leaf and the functional's parameters.
    """

    def decorate(kernel: Callable) -> Callable:
        _KERNELS.setdefault(functional, {})[leaf_type] = kernel
        return kernel

    return decorate


def _kernel(functional: Callable, leaf: Any) -> Callable | None:
    return _KERNELS.get(functional, {}).get(type(leaf))


def _dispatch(functional: Callable, leaf: Any, *params) -> Any:
    kernel = _kernel(functional, leaf)
    return leaf if kernel is None else kernel(leaf, *params)


def flip(leaf: Leaf, width: int) -> Leaf:
    """The leaf after a horizontal flip of an image ``width`` pixels wide (unchanged if it has no kernel)."""
    return _dispatch(flip, leaf, int(width))


def affine(leaf: Leaf, A: np.ndarray, out_size: tuple[int, int], min_visible: float = DEFAULT_MIN_VISIBLE) -> Leaf:
    """The leaf after the pixel map A (3, 3) to an image of ``out_size`` (H, W) (:func:`check_affine`; a leaf
    without a kernel comes back unchanged, unchecked)."""
    kernel = _kernel(affine, leaf)
    return leaf if kernel is None else kernel(leaf, check_affine(A), check_out_size(out_size), min_visible)


# --- flip --------------------------------------------------------------------------------------------------


def _check_flip_plane(cam_to_frame: np.ndarray) -> None:
    """Raise unless the mirror y -> -y of the frame is the image flip, i.e. cam_to_frame survives a flip.

    The flipped camera sees the mirrored scene with x_cam negated, so the flipped sample's cam_to_frame is
    MIRROR_Y @ C @ diag(-1, 1, 1, 1); it equals C exactly when the frame's y axis is along x_cam (row 1 of
    the rotation is (+-1, 0, 0), so rows 0 and 2 have no x_cam component) and the frame's origin lies in
    x_cam = 0 (translation y = 0). CONVENTIONS' frame (y = -x_cam, origin in x_cam = 0) is such a frame, and
    the ones occdata.geometry builds satisfy it to the last bit (the entries are exact zeros).
    """
    mirrored = mirrored_transform(cam_to_frame, "cam_to_frame")
    C = np.asarray(cam_to_frame, dtype=np.float64)  # checked by mirrored_transform
    mirrored[:, 0] = -mirrored[:, 0]  # @ diag(-1, 1, 1, 1)
    if not np.abs(mirrored - C).max() <= _FLIP_PLANE_TOLERANCE:
        raise ValueError(
            "cam_to_frame does not put the sample frame's plane y = 0 on the camera plane x_cam = 0 (with "
            "y = -x_cam), so an image flip is not the mirror y -> -y of the frame (CONVENTIONS, 'The sample "
            "frame')"
        )


@register_kernel(flip, Image)
def flip_image(image: Image, width: int) -> Image:
    """``pixels[:, ::-1]`` as a C-contiguous copy (cv2.flip for uint8 colour: the same pixels, faster than
    numpy's strided copy, benchmarks/README.md)."""
    p = image.pixels
    if p.dtype == np.uint8 and p.ndim == 3 and p.shape[2] <= 4 and p.size:
        return Image(cv2.flip(np.ascontiguousarray(p), 1))
    return Image(np.ascontiguousarray(p[:, ::-1]))


@register_kernel(flip, DenseDepth)
def flip_dense_depth(dense: DenseDepth, width: int) -> DenseDepth:
    """``depth[:, ::-1]``: the map's pixel u moves to W - 1 - u, with the image's (cv2.flip: the same values)."""
    return DenseDepth(cv2.flip(np.ascontiguousarray(dense.depth, dtype=np.float32), 1))


@register_kernel(flip, Camera)
def flip_camera(camera: Camera, width: int) -> Camera:
    _check_flip_plane(camera.cam_to_frame)
    return replace(
        camera,
        K=flip_intrinsics(camera.K, width),
        source_extent=flip_boxes_2d(camera.source_extent, width).reshape(4),
    )


@register_kernel(flip, LidarPose)
def flip_lidar_pose(pose: LidarPose, width: int) -> LidarPose:
    return LidarPose(mirrored_transform(pose.lidar_to_frame, "lidar_to_frame"))


@register_kernel(flip, Points)
def flip_points(points: Points, width: int) -> Points:
    seen = None if points.seen is None else mirror_y(points.seen)
    return replace(points, xyz=mirror_y(points.xyz), origins=mirror_y(points.origins), seen=seen)


_ANGLE_COLUMNS = ("rotation_y", "alpha")


@register_kernel(flip, Objects)
def flip_objects(objects: Objects, width: int) -> Objects:
    cols = objects.columns
    out = {}
    if "boxes_2d" in cols:
        out["boxes_2d"] = flip_boxes_2d(cols["boxes_2d"], width)
    if "boxes_3d" in cols:
        out["boxes_3d"] = flip_boxes_3d(cols["boxes_3d"])
    for key in _ANGLE_COLUMNS:
        if key in cols:
            out[key] = wrap_angle(np.pi - np.asarray(cols[key], dtype=np.float64))
    return objects.with_columns(**out)


@register_kernel(flip, IgnoreRegions)
def flip_ignore_regions(regions: IgnoreRegions, width: int) -> IgnoreRegions:
    return IgnoreRegions(flip_boxes_2d(regions.boxes_2d, width))


# --- affine crop / resize ----------------------------------------------------------------------------------


def check_affine(A: np.ndarray) -> np.ndarray:
    """Return A as float64 (3, 3), or raise ValueError unless it is ``[[a, 0, b], [0, e, c], [0, 0, 1]]``.

    a, e > 0: an axis-aligned crop and/or resize without flip (the transforms here make a = e).
    """
    A = np.asarray(A, dtype=np.float64)
    if A.shape != (3, 3):
        raise ValueError(f"A must be a finite (3, 3) matrix, got shape {A.shape}")
    (a, z01, _), (z10, e, _), (z20, z21, one) = rows = A.tolist()  # Python floats: checked in microseconds
    if not all(math.isfinite(v) for row in rows for v in row):
        raise ValueError(f"A must be a finite (3, 3) matrix, got {rows}")
    if z01 != 0 or z10 != 0 or z20 != 0 or z21 != 0 or one != 1:
        raise ValueError(f"A must be [[a, 0, b], [0, a, c], [0, 0, 1]], got {rows}")
    if a <= 0 or e <= 0:
        raise ValueError(f"A's scale must be positive (a flip is RandomFlip), got {rows}")
    return A


def check_out_size(out_size) -> tuple[int, int]:
    """Return ``out_size`` as two positive ints (H, W), or raise ValueError."""
    try:
        h, w = (int(v) for v in out_size)
    except (TypeError, ValueError):
        raise ValueError(f"out_size must be (H, W), got {out_size!r}") from None
    if h < 1 or w < 1 or (h, w) != tuple(out_size):
        raise ValueError(f"out_size must be two positive integers (H, W), got {out_size!r}")
    return h, w


def crop_scale_matrix(centre: tuple[float, float], crop_width: float, out_size: tuple[int, int]) -> np.ndarray:
    """The pixel map of a crop centred at ``centre`` and ``crop_width`` wide, rescaled to ``out_size``.

    Parameters
    ----------
    centre : (u, v)
        Centre of the crop window in the input image, pixels (pixel centres on integers: the centre of a
        W x H image is ((W - 1) / 2, (H - 1) / 2)).
    crop_width : float
        Width of the crop window in input pixels. As in GUPNet's ``get_affine_transform``, only the width sets
        the scale; the window's height is ``H_out / a``.
    out_size : (H_out, W_out)

    Returns
    -------
    A : (3, 3) float64
        ``[[a, 0, b], [0, a, c], [0, 0, 1]]`` with ``a = W_out / crop_width``, mapping the window centre to
        the output's centre ((W_out - 1) / 2, (H_out - 1) / 2): the window's horizontal extent, ``crop_width``
        pixels about the centre, maps onto the output's [-0.5, W_out - 0.5], pixel centres kept (CONVENTIONS,
        'Boxes').
    """
    h_out, w_out = (int(v) for v in out_size)
    if h_out < 1 or w_out < 1:
        raise ValueError(f"out_size must be positive (H, W), got {out_size!r}")
    if not (np.isfinite(crop_width) and crop_width > 0):
        raise ValueError(f"crop_width must be positive and finite, got {crop_width!r}")
    a = w_out / float(crop_width)
    cu, cv = (float(x) for x in centre)
    return np.array(
        [[a, 0.0, (w_out - 1) / 2 - a * cu], [0.0, a, (h_out - 1) / 2 - a * cv], [0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def resize_matrix(in_size: tuple[int, int], out_size: tuple[int, int]) -> np.ndarray:
    """The pixel map of resizing a whole image of ``in_size`` (H, W) to out_size by one scale a = W_out / W.

    The image is centred vertically: rows beyond the output are cut, missing rows padded (with zeros by the
    image warp). ``u' = a (u + 0.5) - 0.5``; ``v' = a (v - (H - 1) / 2) + (H_out - 1) / 2``.
    """
    h, w = (int(v) for v in in_size)
    return crop_scale_matrix(((w - 1) / 2, (h - 1) / 2), w, out_size)


def clip_boxes_2d(boxes: np.ndarray, out_size: tuple[int, int]) -> np.ndarray:
    """Clip (M, 4) boxes to the image's extent [-0.5, W - 0.5] x [-0.5, H - 0.5] (its outer pixel edges)."""
    h, w = out_size
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    lo = np.array([-0.5, -0.5, -0.5, -0.5])
    hi = np.array([w - 0.5, h - 0.5, w - 0.5, h - 0.5])
    return np.clip(b, lo, hi)


def _area(boxes: np.ndarray) -> np.ndarray:
    return np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)


def _warp(pixels: np.ndarray, A: np.ndarray, out_size: tuple[int, int], interpolation: int) -> np.ndarray:
    """``cv2.warpAffine(pixels, A[:2], (W_out, H_out), interpolation, BORDER_CONSTANT, 0)``: OpenCV samples
    dst(x) = src(A^-1 x) at integer pixel coordinates, which is the pixel-centre convention."""
    h_out, w_out = out_size
    return cv2.warpAffine(
        np.ascontiguousarray(pixels), A[:2], (w_out, h_out), flags=interpolation, borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )  # fmt: skip


@register_kernel(affine, Image)
def affine_image(image: Image, A: np.ndarray, out_size: tuple[int, int], min_visible: float) -> Image:
    """The image warped bilinearly (:func:`_warp`), zeros outside the source."""
    return Image(_warp(image.pixels, A, out_size, cv2.INTER_LINEAR))


@register_kernel(affine, DenseDepth)
def affine_dense_depth(dense: DenseDepth, A: np.ndarray, out_size: tuple[int, int], min_visible: float) -> DenseDepth:
    """Each pixel takes the value of the source pixel nearest to its preimage ``A^-1 x`` (:func:`_warp` with
    INTER_NEAREST: a depth, never a blend of the two sides of an edge), 0 where that falls outside the map."""
    return DenseDepth(_warp(np.asarray(dense.depth, dtype=np.float32), A, out_size, cv2.INTER_NEAREST))


@register_kernel(affine, Camera)
def affine_camera(camera: Camera, A: np.ndarray, out_size: tuple[int, int], min_visible: float) -> Camera:
    return replace(
        camera,
        K=affine_intrinsics(check_intrinsics(camera.K), A),
        image_size=out_size,
        source_extent=affine_boxes_2d(camera.source_extent, A).reshape(4),
    )


@register_kernel(affine, Objects)
def affine_objects(objects: Objects, A: np.ndarray, out_size: tuple[int, int], min_visible: float) -> Objects:
    """boxes_2d: A applied, then clipped to the output's extent [-0.5, W_out - 0.5] x [-0.5, H_out - 0.5].

    ``visible_fraction`` (M,) float64: the clipped box's area over the unclipped one's, multiplied into any
    earlier value, so that it stays the fraction of the object's original 2D box that is in the image (areas
    scale by a^2 uniformly, so the product is exact). An object is dropped from every column if its clipped box
    has no area, or if its visible_fraction is below ``min_visible``. Without boxes_2d nothing changes (3D boxes
    alone do not say what the image shows); boxes_3d and the angles never change (a crop or resize is a change
    of the image's pixel coordinates only).
    """
    if "boxes_2d" not in objects.columns:
        return objects
    full = affine_boxes_2d(objects.columns["boxes_2d"], A)
    clipped = clip_boxes_2d(full, out_size)
    full_area, clipped_area = _area(full), _area(clipped)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(full_area > 0, clipped_area / full_area, 0.0)
    if "visible_fraction" in objects.columns:
        fraction = fraction * np.asarray(objects.columns["visible_fraction"], dtype=np.float64)
    moved = objects.with_columns(boxes_2d=clipped, visible_fraction=fraction)
    return moved.take((clipped_area > 0) & (fraction >= min_visible))


@register_kernel(affine, IgnoreRegions)
def affine_ignore_regions(
    regions: IgnoreRegions, A: np.ndarray, out_size: tuple[int, int], min_visible: float
) -> IgnoreRegions:
    boxes = clip_boxes_2d(affine_boxes_2d(regions.boxes_2d, A), out_size)
    return IgnoreRegions(boxes[_area(boxes) > 0])
