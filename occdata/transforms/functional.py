"""Pure per-leaf functions of the augmentations: a flip, and an affine crop/resize of a sample.

A *sample* is a dict of numpy arrays (before the dataset converts it to torch tensors). The keys known here,
with their shapes, dtypes and frames (../shared/CONVENTIONS.md):

==================== ============== ======= ============================================================
key                  shape          dtype   meaning
==================== ============== ======= ============================================================
image                (H, W, 3)      uint8   RGB image
image_size           (2,)           int     (H, W) of the image; follows a crop / resize
K                    (3, 3)         float64 intrinsics of the image (required)
cam_to_frame         (4, 4)         float64 image camera (OpenCV axes) -> sample frame
lidar_to_frame       (4, 4)         float64 raw LiDAR -> sample frame (determinant -1 after a flip)
boxes_3d             (M, 7)         float64 (x, y, z, l, w, h, yaw), sample frame, metres / radians
boxes_2d             (M, 4)         float64 (x1, y1, x2, y2), pixels (pixel centres on integers)
rotation_y, alpha    (M,)           float64 KITTI angles, radians in [-pi, pi)
visible_fraction     (M,)           float64 area of the clipped 2D box / area of the whole one
labels, ...          (M, ...)       any     other per-object arrays: follow the object filter
ignore_boxes_2d      (G, 4)         float64 DontCare regions, pixels
source_extent        (4,)           float64 the source image's edges (x1, y1, x2, y2) in this image's pixels:
                                            image labels are made only where it shows the source image
                                            (occdata.labels.image_content); follows a flip / crop like a
                                            2D box, never clipped
points               (N, 3)         float64 LiDAR points, sample frame, metres (extra columns allowed)
point_origins        (3,) / (N, 3)  float64 the sensor origin of each point, sample frame, metres
depth_index          (Hf, Wf)       int16   CONVENTIONS 'Depth-index map'
frustum_occupancy    (D, Hf, Wf)    int8    CONVENTIONS 'Depth-index map and frustum occupancy'
voxel_occupancy      (X, Y, Z)      int8    CONVENTIONS 'Voxel occupancy'
label_config         --             --      occdata.labels.LabelConfig; never transformed
==================== ============== ======= ============================================================

Any key may be absent except ``K`` and one of ``image`` / ``image_size`` (a sample without pixels is
transformed all the same: its size says what the image would be); only what is present is transformed.
Keys not listed pass through unchanged (``index``, ``frame_id``, ...), except that an unknown array whose
first dimension equals the number of objects M is taken to be a per-object array and follows the object
filter (see :func:`object_keys`).

Every function returns a new dict and never writes into its input; leaves that a transform does not change
are shared with the input, not copied.

Labels are never warped: ``depth_index`` and ``frustum_occupancy`` are recomputed from the sample's points
with its new K and image size (:func:`recompute_image_labels`); ``voxel_occupancy`` is reversed along Y by a
flip only when the grid's y range is symmetric, and recomputed from the mirrored points otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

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
from occdata.geometry.rigid import MIRROR_Y, check_transform
from occdata.labels.config import LabelConfig
from occdata.labels.depth_index import frustum_occupancy
from occdata.labels.make import make_image_labels, ray_origins
from occdata.labels.voxel_labels import voxel_occupancy

Sample = dict[str, Any]

OBJECT_KEYS = (
    "boxes_3d",
    "boxes_2d",
    "rotation_y",
    "alpha",
    "visible_fraction",
    "labels",
    "difficulty",
    "truncation",
    "occlusion",
    "num_points",
)
"""Per-object arrays (M, ...) known by name. The first one present defines M."""

NON_OBJECT_KEYS = frozenset(
    {
        "image",
        "image_size",
        "index",
        "frame_id",
        "K",
        "cam_to_frame",
        "lidar_to_frame",
        "ignore_boxes_2d",
        "source_extent",
        "points",
        "point_origins",
        "image_points",
        "depth_index",
        "frustum_occupancy",
        "voxel_occupancy",
        "label_config",
    }
)
"""Sample-level leaves: never treated as per-object arrays, whatever their length."""

DEFAULT_MIN_VISIBLE = 0.1
"""Objects whose clipped 2D box keeps less than this fraction of its area are dropped (see
:func:`affine_sample_leaves`)."""

# A flip keeps cam_to_frame only if the frame's y axis is -x_cam and its origin lies in x_cam = 0; the frames
# built by occdata.geometry satisfy this to the last bit, so a looser match means a foreign frame.
_FLIP_PLANE_TOLERANCE = 1e-9


# --- sample structure ---------------------------------------------------------------------------------


def check_image(image: np.ndarray) -> tuple[int, int]:
    """Return ``(H, W)`` of an (H, W) or (H, W, C) image, or raise ValueError."""
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"image must be an (H, W) or (H, W, C) array, got shape {image.shape}")
    return int(image.shape[0]), int(image.shape[1])


def image_size(sample: Mapping[str, Any]) -> tuple[int, int]:
    """``(H, W)`` of the sample's image, from ``image`` or, for a sample without pixels, ``image_size``.

    Raises ValueError if the sample has no K, neither an image nor an image size, or two sizes that disagree.
    """
    if "K" not in sample:
        raise ValueError(f"a sample must hold 'K'; it has {sorted(sample)}")
    if "image" in sample:
        size = check_image(sample["image"])
        if "image_size" in sample and _size_of(sample["image_size"]) != size:
            raise ValueError(f"image_size {sample['image_size']!r} disagrees with the image's {size}")
        return size
    if "image_size" in sample:
        return _size_of(sample["image_size"])
    raise ValueError(f"a sample must hold 'image' (or 'image_size'); it has {sorted(sample)}")


def _size_of(value) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (H, W), got {value!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"image_size must be positive, got {value!r}")
    return h, w


def _with_size(value, size: tuple[int, int]):
    """``size`` in the container type of ``value`` (tuple, list or numpy array of the same dtype)."""
    if isinstance(value, np.ndarray):
        return np.array(size, dtype=value.dtype)
    return type(value)(size) if isinstance(value, (tuple, list)) else size


def num_objects(sample: Mapping[str, Any]) -> int | None:
    """M, the number of objects: the length of the first :data:`OBJECT_KEYS` array present (None if none).

    Raises ValueError if the known per-object arrays disagree on M.
    """
    lengths = {}
    for k in OBJECT_KEYS:
        if k in sample:
            shape = np.shape(sample[k])
            if not shape:
                raise ValueError(f"the per-object array {k!r} must have a first dimension M, got a scalar")
            lengths[k] = shape[0]
    if not lengths:
        return None
    values = set(lengths.values())
    if len(values) != 1:
        raise ValueError(f"the per-object arrays disagree on the number of objects: {lengths}")
    return values.pop()


def object_keys(sample: Mapping[str, Any]) -> list[str]:
    """The keys of the sample's per-object arrays, which an object filter must index together.

    These are the :data:`OBJECT_KEYS` present, and every other key (not in :data:`NON_OBJECT_KEYS`) whose
    value is a numpy array of at least one dimension with M rows. A sample-level array that may happen to
    have M rows must therefore not be stored under an unknown key.
    """
    m = num_objects(sample)
    if m is None:
        return []
    keys = [k for k in OBJECT_KEYS if k in sample]
    for k, v in sample.items():
        if k in NON_OBJECT_KEYS or k in OBJECT_KEYS:
            continue
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == m:
            keys.append(k)
    return keys


def filter_objects(sample: Mapping[str, Any], keep: np.ndarray) -> Sample:
    """Keep the objects where the boolean mask ``keep`` (M,) is True, in every per-object array."""
    keep = np.asarray(keep, dtype=bool)
    out = dict(sample)
    for k in object_keys(sample):
        v = np.asarray(sample[k])
        if len(v) != len(keep):
            raise ValueError(f"{k!r} has {len(v)} rows, the mask {len(keep)}")
        out[k] = v[keep]
    return out


def _label_config(sample: Mapping[str, Any], needed_for: str) -> LabelConfig:
    config = sample.get("label_config")
    if not isinstance(config, LabelConfig):
        raise ValueError(f"{needed_for} must be recomputed, which needs sample['label_config'] (a LabelConfig)")
    return config


def _require(sample: Mapping[str, Any], keys: tuple[str, ...], needed_for: str) -> None:
    missing = [k for k in keys if k not in sample]
    if missing:
        raise ValueError(f"{needed_for} must be recomputed, which needs {missing} in the sample")


# --- labels recomputed from the sample's own points ------------------------------------------------------


def recompute_image_labels(sample: Mapping[str, Any]) -> Sample:
    """Recompute ``depth_index`` and ``frustum_occupancy`` (whichever are present) from the sample's points.

    Uses the sample's own ``points`` (sample frame; ``image_points`` instead where present: each point where a
    rolling-shutter image shows it), ``K``, image size, ``cam_to_frame`` and
    ``source_extent`` (if present: points count only where the image shows the source image) with the stride
    and bins of ``label_config``: the labels of an augmented sample are those made afresh from it
    (CONVENTIONS, 'Invariants'). A warped or mirrored label map is not exact: a flip moves the cell
    boundaries whenever W is not a multiple of the stride, and a resize moves them always.

    Returns a new dict; raises ValueError if a label is present but the sample lacks what recomputing it
    needs.
    """
    out = dict(sample)
    wanted = [k for k in ("depth_index", "frustum_occupancy") if k in sample]
    if not wanted:
        return out
    config = _label_config(sample, " and ".join(wanted))
    _require(sample, ("points", "cam_to_frame"), " and ".join(wanted))
    # a rolling-shutter camera: the points where the image shows them (occdata.geometry.rolling_shutter)
    points = np.asarray(sample.get("image_points", sample["points"]), dtype=np.float64)
    di = make_image_labels(
        points[:, :3], sample["K"], image_size(sample), sample["cam_to_frame"], config, sample.get("source_extent")
    )
    if "depth_index" in sample:
        out["depth_index"] = di
    if "frustum_occupancy" in sample:
        out["frustum_occupancy"] = frustum_occupancy(di, config.bins.num_bins)
    return out


def recompute_voxel_occupancy(sample: Mapping[str, Any]) -> np.ndarray:
    """Voxel occupancy (X, Y, Z) int8 made afresh from the sample's points, ray origins and grid.

    Raises ValueError if the sample says its points cannot make it (``voxels_from_points`` False: a Waymo
    store converted with ``--points camera`` keeps only the camera window's points, while its voxel grids were
    made from every ray that meets them).
    """
    if sample.get("voxels_from_points", True) is False:
        raise ValueError(
            "voxel_occupancy must be recomputed, but the sample's points are only those of the camera window "
            "(a Waymo store converted with --points camera): its voxel grid was made from rays it does not "
            "hold; convert with --points grid to recompute voxel grids (or flip y-symmetric grids without "
            "recompute_voxels)"
        )
    config = _label_config(sample, "voxel_occupancy")
    keys = ("points", "cam_to_frame") if config.ray_origin == "camera" else ("points", "point_origins")
    _require(sample, keys, "voxel_occupancy")
    points = np.asarray(sample["points"], dtype=np.float64)[:, :3]
    origins = ray_origins(config, sample.get("point_origins"), sample.get("cam_to_frame"))
    return voxel_occupancy(points, origins, config.grid)


# --- flip ------------------------------------------------------------------------------------------------


def _check_flip_plane(cam_to_frame: np.ndarray) -> None:
    """Raise unless the mirror y -> -y of the frame is the image flip, i.e. cam_to_frame survives a flip.

    The flipped camera sees the mirrored scene with x_cam negated, so the flipped sample's cam_to_frame is
    MIRROR_Y @ C @ diag(-1, 1, 1, 1); it equals C exactly when the frame's y axis is along x_cam (row 1 of
    the rotation is (+-1, 0, 0), so rows 0 and 2 have no x_cam component) and the frame's origin lies in
    x_cam = 0 (translation y = 0). CONVENTIONS' frame (y = -x_cam, origin in x_cam = 0) is such a frame, and
    the ones occdata.geometry builds satisfy it to the last bit (the entries are exact zeros).
    """
    C = check_transform(cam_to_frame, "cam_to_frame")
    mirrored = MIRROR_Y @ C @ np.diag([-1.0, 1.0, 1.0, 1.0])
    if not np.allclose(mirrored, C, rtol=0.0, atol=_FLIP_PLANE_TOLERANCE):
        raise ValueError(
            "cam_to_frame does not put the sample frame's plane y = 0 on the camera plane x_cam = 0 (with "
            "y = -x_cam), so an image flip is not the mirror y -> -y of the frame (CONVENTIONS, 'The sample "
            "frame')"
        )


def _mirror_y(points: np.ndarray) -> np.ndarray:
    # Negation is exact in floating point, so mirrored points equal MIRROR_Y @ lidar_to_frame applied to
    # the raw points bit for bit (the y row of that matrix is the negated row).
    out = np.array(points, dtype=np.float64, copy=True)
    out[..., 1] = -out[..., 1]
    return out


def _mirror_image(image: np.ndarray) -> np.ndarray:
    """Mirror an (H, W, C) image left-right: a C-contiguous copy equal to ``image[:, ::-1]``."""
    if image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] <= 4 and image.size:
        return cv2.flip(np.ascontiguousarray(image), 1)
    return np.ascontiguousarray(image[:, ::-1])


def flip_sample_leaves(sample: Mapping[str, Any], recompute_voxels: bool = False) -> Sample:
    """Flip a sample horizontally: the image u -> W - 1 - u, the scene y -> -y (CONVENTIONS, 'Boxes').

    Parameters
    ----------
    sample : dict
        A sample (see the module docstring). Not modified.
    recompute_voxels : bool
        Recompute voxel_occupancy from the mirrored points even when the grid is y-symmetric. The reversal
        is exact in real arithmetic; in floating point the two could differ only where a point or a ray's
        crossing lies within an ulp of a voxel plane (never seen on real scans), at the price of one ray
        traversal of the scan (benchmarks/README.md). Only when the sample's points are all its voxel grid's
        (not a Waymo ``--points camera`` store: :func:`recompute_voxel_occupancy` refuses).

    Returns
    -------
    dict
        A new sample, with

        - image: ``image[:, ::-1]`` (C-contiguous copy); image_size unchanged;
        - K: :func:`~occdata.geometry.flip_intrinsics` (cx -> W - 1 - cx; closed form, exact);
        - boxes_2d, ignore_boxes_2d, source_extent: (x1, x2) -> (W - 1 - x2, W - 1 - x1);
        - boxes_3d: y -> -y, yaw -> -yaw; rotation_y, alpha: a -> pi - a, wrapped to [-pi, pi);
        - points, point_origins: y -> -y; lidar_to_frame: MIRROR_Y @ lidar_to_frame (determinant -1);
        - cam_to_frame: unchanged (checked: raises ValueError if the frame does not satisfy CONVENTIONS);
        - voxel_occupancy: Y axis reversed if the grid's y range is symmetric, else recomputed from the
          mirrored points and origins;
        - depth_index, frustum_occupancy: recomputed from the mirrored points with the new K.
    """
    h, w = image_size(sample)
    num_objects(sample)  # a flip drops nothing, but per-object arrays that disagree are a broken sample
    out = dict(sample)
    if "image" in sample:
        # cv2.flip gives the same pixels as image[:, ::-1] (tested), faster than numpy's strided copy (see
        # benchmarks/README.md)
        out["image"] = _mirror_image(np.asarray(sample["image"]))
    out["K"] = flip_intrinsics(sample["K"], w)
    if "cam_to_frame" in sample:
        _check_flip_plane(sample["cam_to_frame"])
    if "lidar_to_frame" in sample:
        out["lidar_to_frame"] = MIRROR_Y @ check_transform(sample["lidar_to_frame"], "lidar_to_frame")
    for key in ("boxes_2d", "ignore_boxes_2d"):
        if key in sample:
            out[key] = flip_boxes_2d(sample[key], w)
    if "source_extent" in sample:
        out["source_extent"] = flip_boxes_2d(sample["source_extent"], w).reshape(4)
    if "boxes_3d" in sample:
        out["boxes_3d"] = flip_boxes_3d(sample["boxes_3d"])
    for key in ("rotation_y", "alpha"):
        if key in sample:
            out[key] = wrap_angle(np.pi - np.asarray(sample[key], dtype=np.float64))
    for key in ("points", "point_origins", "image_points"):
        if key in sample:
            out[key] = _mirror_y(sample[key])
    if "voxel_occupancy" in sample:
        config = _label_config(sample, "voxel_occupancy")
        vox = np.asarray(sample["voxel_occupancy"])
        if vox.shape != config.grid.shape:
            raise ValueError(f"voxel_occupancy has shape {vox.shape}, the label_config grid {config.grid.shape}")
        if config.grid.is_y_symmetric() and not recompute_voxels:
            # Voxel iy covers [ymin + iy s, ymin + (iy+1) s); with ymin = -ymax its mirror is voxel Y-1-iy.
            out["voxel_occupancy"] = np.ascontiguousarray(vox[:, ::-1, :])
        else:
            out["voxel_occupancy"] = recompute_voxel_occupancy(out)
    return recompute_image_labels(out)


# --- affine crop / resize --------------------------------------------------------------------------------


def check_affine(A: np.ndarray) -> np.ndarray:
    """Return A as float64 (3, 3), or raise ValueError unless it is ``[[a, 0, b], [0, e, c], [0, 0, 1]]``.

    a, e > 0: an axis-aligned crop and/or resize without flip (the transforms here make a = e).
    """
    A = np.asarray(A, dtype=np.float64)
    if A.shape != (3, 3) or not np.all(np.isfinite(A)):
        raise ValueError(f"A must be a finite (3, 3) matrix, got shape {A.shape}")
    if A[0, 1] != 0 or A[1, 0] != 0 or A[2, 0] != 0 or A[2, 1] != 0 or A[2, 2] != 1:
        raise ValueError(f"A must be [[a, 0, b], [0, a, c], [0, 0, 1]], got {A.tolist()}")
    if A[0, 0] <= 0 or A[1, 1] <= 0:
        raise ValueError(f"A's scale must be positive (a flip is flip_sample_leaves), got {A.tolist()}")
    return A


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


def affine_sample_leaves(
    sample: Mapping[str, Any],
    A: np.ndarray,
    out_size: tuple[int, int],
    min_visible: float = DEFAULT_MIN_VISIBLE,
) -> Sample:
    """Crop and/or resize a sample by the pixel map A to an image of ``out_size``.

    Parameters
    ----------
    sample : dict
        A sample (see the module docstring). Not modified.
    A : (3, 3) float
        ``[[a, 0, b], [0, a, c], [0, 0, 1]]``, input pixel -> output pixel (pixel centres on integers).
    out_size : (H_out, W_out)
        Output image size, pixels.
    min_visible : float in [0, 1]
        Object filter threshold (below).

    Returns
    -------
    dict
        A new sample, with

        - image: ``cv2.warpAffine(image, A[:2], (W_out, H_out), INTER_LINEAR, BORDER_CONSTANT, 0)``; OpenCV
          samples dst(x) = src(A^-1 x) at integer pixel coordinates, which is the pixel-centre convention;
          image_size: out_size (in the input's container type);
        - K: ``A @ K``;
        - boxes_2d: A applied, then clipped to the output's extent [-0.5, W_out - 0.5] x [-0.5, H_out - 0.5];
        - visible_fraction (M,) float64: the clipped box's area over the unclipped one's, multiplied into any
          earlier value, so that it stays the fraction of the object's original 2D box that is in the image
          (areas scale by a^2 uniformly, so the product is exact);
        - object filter: an object is DROPPED from every per-object array (:func:`object_keys`) if its clipped
          box has no area (x2 <= x1 or y2 <= y1), or if its visible_fraction is below ``min_visible``. Without
          boxes_2d no object is dropped (3D boxes alone do not say what the image shows).
        - ignore_boxes_2d: A applied, clipped; regions left without area are dropped;
        - source_extent: A applied, not clipped (the output's padding is where it does not reach);
        - depth_index, frustum_occupancy: recomputed from the points with the new K, out_size and
          source_extent;
        - boxes_3d, points, voxel_occupancy, the 4x4 transforms: unchanged (a crop or resize is a change of
          the image's pixel coordinates only).
    """
    A = check_affine(A)
    h_out, w_out = (int(v) for v in out_size)
    if h_out < 1 or w_out < 1:
        raise ValueError(f"out_size must be positive (H, W), got {out_size!r}")
    if not 0.0 <= min_visible <= 1.0:
        raise ValueError(f"min_visible must lie in [0, 1], got {min_visible!r}")
    image_size(sample)
    out = dict(sample)
    if "image" in sample:
        out["image"] = cv2.warpAffine(
            np.ascontiguousarray(sample["image"]),
            A[:2],
            (w_out, h_out),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
    if "image_size" in sample:
        out["image_size"] = _with_size(sample["image_size"], (h_out, w_out))
    out["K"] = affine_intrinsics(check_intrinsics(sample["K"]), A)
    if "ignore_boxes_2d" in sample:
        ign = clip_boxes_2d(affine_boxes_2d(sample["ignore_boxes_2d"], A), (h_out, w_out))
        out["ignore_boxes_2d"] = ign[_area(ign) > 0]
    if "source_extent" in sample:
        out["source_extent"] = affine_boxes_2d(sample["source_extent"], A).reshape(4)
    if "boxes_2d" in sample:
        full = affine_boxes_2d(sample["boxes_2d"], A)
        clipped = clip_boxes_2d(full, (h_out, w_out))
        full_area, clipped_area = _area(full), _area(clipped)
        with np.errstate(invalid="ignore", divide="ignore"):
            fraction = np.where(full_area > 0, clipped_area / full_area, 0.0)
        if "visible_fraction" in sample:
            fraction = fraction * np.asarray(sample["visible_fraction"], dtype=np.float64)
        out["boxes_2d"] = clipped
        out["visible_fraction"] = fraction
        keep = (clipped_area > 0) & (fraction >= min_visible)
        out = filter_objects(out, keep)
    return recompute_image_labels(out)
