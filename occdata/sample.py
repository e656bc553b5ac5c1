"""A sample as typed leaves: what the dataset reads from the store, the transforms move and the labels use.

A sample is a dict whose values are either typed leaves (the classes below) or plain metadata (``index``,
``frame_id``: never transformed). Each transform draws its parameters once and applies one kernel per leaf
type (:mod:`occdata.transforms.functional`); the labels are made once, after the transforms, from the leaves
(:mod:`occdata.labels.stage`). A leaf is immutable: a kernel returns a new one (sharing the arrays it does
not change).

Frames and units are those of ../shared/CONVENTIONS.md: the *sample frame* (x forward, y left, z up, metres)
and pixel coordinates with pixel centres on integers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occdata.geometry.camera import check_extent, check_image_size, full_extent


@dataclass(frozen=True, eq=False)
class Image:
    """The camera image: ``pixels`` (H, W, 3) uint8 RGB."""

    pixels: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        return int(self.pixels.shape[0]), int(self.pixels.shape[1])


@dataclass(frozen=True, eq=False)
class DenseDepth:
    """A stored dense depth map, carried by the transforms like the image: ``depth`` (H, W) float32, metres, 0
    where none (a label set made with ``depth_dense``, :class:`occdata.labels.LabelConfig`)."""

    depth: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        return int(self.depth.shape[0]), int(self.depth.shape[1])


@dataclass(frozen=True, eq=False)
class Camera:
    """The image's camera.

    Attributes
    ----------
    K : (3, 3) float64, intrinsics of the image as it is now.
    cam_to_frame : (4, 4) float64, image camera (OpenCV axes) -> sample frame.
    image_size : (H, W) of the image as it is now (a sample without pixels still has one).
    source_extent : (4,) float64, the source image's outer edges (x1, y1, x2, y2) in this image's pixels:
        labels are made only where the image shows the source image (:mod:`occdata.labels.image_content`);
        default: the whole image (an image no transform has moved).
    """

    K: np.ndarray
    cam_to_frame: np.ndarray
    image_size: tuple[int, int]
    source_extent: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_size", check_image_size(self.image_size))
        extent = full_extent(self.image_size) if self.source_extent is None else check_extent(self.source_extent)
        object.__setattr__(self, "source_extent", extent)

    def same_as(self, other: Camera) -> bool:
        """True if both cameras project the same points to the same pixels of the same image (every value)."""
        return (
            self.image_size == other.image_size
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.cam_to_frame, other.cam_to_frame)
            and np.array_equal(self.source_extent, other.source_extent)
        )


@dataclass(frozen=True, eq=False)
class LidarPose:
    """``lidar_to_frame`` (4, 4) float64: raw LiDAR -> sample frame (determinant -1 after a flip)."""

    lidar_to_frame: np.ndarray


@dataclass(frozen=True, eq=False)
class Points:
    """The LiDAR points of the sample.

    Attributes
    ----------
    xyz : (N, 3) float64, sample frame, metres.
    origins : float64, sample frame: (3,) the one sensor's origin, (N, 3) each point's, or with ``laser`` (L, 3)
        each LiDAR's.
    seen : (N', 3) float64 or None: the points where a rolling-shutter image shows them (each displaced by the
        camera's motion to its capture time; the image labels are made from these); None: the camera is
        static, the image shows ``xyz``.
    complete : False when the points are only those of the camera window (a Waymo store converted with
        ``--points camera``): the voxel grid was made from rays they do not hold, so it cannot be made again.
    laser : (N,) integers or None: the row of ``origins`` of each point's LiDAR (a store with several LiDARs).
        A flip then mirrors L origins, not N; :attr:`point_origins` gives each point's.
    """

    xyz: np.ndarray
    origins: np.ndarray
    seen: np.ndarray | None = None
    complete: bool = True
    laser: np.ndarray | None = None

    @property
    def point_origins(self) -> np.ndarray:
        """(3,) or (N, 3) float64: each point's sensor origin (the one sensor's for all)."""
        return self.origins if self.laser is None else self.origins[np.asarray(self.laser, dtype=np.intp)]

    @property
    def in_image(self) -> np.ndarray:
        """(N', 3): the points as the image shows them."""
        return self.xyz if self.seen is None else self.seen


@dataclass(frozen=True, eq=False)
class Objects:
    """Per-object columns, each (M, ...), kept together: a filter takes the same rows of every column.

    ``columns`` holds ``boxes_3d`` (M, 7) (x, y, z, l, w, h, yaw) sample frame, ``boxes_2d`` (M, 4) pixels,
    ``rotation_y`` and ``alpha`` (M,) radians, ``visible_fraction`` (M,) after a crop, and any other
    per-object column (labels, difficulty, truncation, ...), which the kernels carry unchanged.
    """

    columns: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        lengths = {k: np.shape(v)[0] if np.ndim(v) else None for k, v in self.columns.items()}
        if None in lengths.values() or len(set(lengths.values())) > 1:
            raise ValueError(f"per-object columns must share their first dimension M, got {lengths}")
        object.__setattr__(self, "columns", dict(self.columns))

    def __len__(self) -> int:
        return next((len(v) for v in self.columns.values()), 0)

    def take(self, keep: np.ndarray) -> Objects:
        """The objects where the boolean mask ``keep`` (M,) is True, in every column."""
        keep = np.asarray(keep, dtype=bool)
        if len(keep) != len(self):
            raise ValueError(f"the object mask has {len(keep)} rows, the objects {len(self)}")
        return Objects({k: np.asarray(v)[keep] for k, v in self.columns.items()})

    def with_columns(self, **columns: np.ndarray) -> Objects:
        """These objects with the given columns replaced or added."""
        return Objects({**self.columns, **columns})


@dataclass(frozen=True, eq=False)
class IgnoreRegions:
    """``boxes_2d`` (G, 4) float64: regions of the image not to be scored (KITTI's DontCare), pixels."""

    boxes_2d: np.ndarray


@dataclass(frozen=True, eq=False)
class StoredLabels:
    """The labels the store holds for this frame, and the camera and LiDAR pose they were made with.

    Never transformed: the label stage uses a stored label only while the sample's camera and pose (image
    labels) or pose (voxel grid) are still those it was made with, and makes it again otherwise
    (:func:`occdata.labels.stage.make_labels`).
    """

    camera: Camera
    lidar_to_frame: np.ndarray
    depth_index: np.ndarray | None = None
    voxel_occupancy: np.ndarray | None = None


LEAF_TYPES = (Image, DenseDepth, Camera, LidarPose, Points, Objects, IgnoreRegions, StoredLabels)


def find_leaf(sample: Mapping[str, Any], leaf_type: type) -> Any:
    """The sample's leaf of ``leaf_type``, None if it holds none; a sample holds at most one of each type."""
    leaves = [v for v in sample.values() if isinstance(v, leaf_type)]
    if len(leaves) > 1:
        raise ValueError(f"a sample holds at most one {leaf_type.__name__} leaf, this one {len(leaves)}")
    return leaves[0] if leaves else None


def sample_camera(sample: Mapping[str, Any]) -> Camera:
    """The sample's :class:`Camera` (every sample has exactly one), checked against its image's size."""
    camera = find_leaf(sample, Camera)
    if camera is None:
        raise ValueError(f"a sample holds one Camera leaf, this one none (keys {sorted(sample)})")
    for v in sample.values():
        if isinstance(v, (Image, DenseDepth)) and v.size != camera.image_size:
            what = "image" if isinstance(v, Image) else "dense depth map"
            raise ValueError(f"the {what} is {v.size} (H, W) but the camera's image size {camera.image_size}")
    return camera


def check_sample(sample: Mapping[str, Any]) -> None:
    """Raise TypeError for an array put straight into a sample: it would pass every transform unchanged."""
    for key, value in sample.items():
        if isinstance(value, np.ndarray):
            raise TypeError(
                f"sample[{key!r}] is a bare numpy array; a transform moves only typed leaves "
                f"({', '.join(t.__name__ for t in LEAF_TYPES)} of occdata.sample): wrap it in one, or register a "
                "kernel for a leaf type of your own (occdata.transforms.functional.register_kernel)"
            )


__all__ = [
    "LEAF_TYPES",
    "Camera",
    "DenseDepth",
    "IgnoreRegions",
    "Image",
    "LidarPose",
    "Objects",
    "Points",
    "StoredLabels",
    "check_sample",
    "find_leaf",
    "sample_camera",
]
