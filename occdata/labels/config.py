"""A label set's configuration, and the one function that makes every label of a frame from it.

A store caches label sets keyed by this configuration; the dataset recomputes the image-space labels with the
same configuration after an augmentation, so both go through :func:`make_labels`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from occdata.geometry.rigid import invert, transform_points
from occdata.labels.depth_bins import DepthBins
from occdata.labels.depth_index import depth_index_map
from occdata.labels.voxel_grid import KITTI_GRID, WAYMO_GRID, VoxelGrid
from occdata.labels.voxel_occupancy import voxel_occupancy

RAY_ORIGINS = ("lidar", "camera")


@dataclass(frozen=True)
class LabelConfig:
    """Everything that determines a frame's labels besides its data.

    Parameters
    ----------
    grid : the voxel grid (sample frame).
    bins : the depth bins of the depth-index map.
    stride : feature stride of the depth-index map.
    ray_origin : "lidar" (each point's own sensor: where free space was seen; the default) or "camera"
        (the image camera's centre, the paper's wording).
    """

    grid: VoxelGrid = field(default_factory=lambda: KITTI_GRID)
    bins: DepthBins = field(default_factory=DepthBins)
    stride: int = 4
    ray_origin: str = "lidar"

    def __post_init__(self):
        if not isinstance(self.grid, VoxelGrid):
            raise ValueError(f"grid must be a VoxelGrid, got {type(self.grid).__name__}")
        if not isinstance(self.bins, DepthBins):
            raise ValueError(f"bins must be a DepthBins, got {type(self.bins).__name__}")
        if isinstance(self.stride, bool) or int(self.stride) != self.stride or self.stride < 1:
            raise ValueError(f"stride must be a positive integer, got {self.stride!r}")
        object.__setattr__(self, "stride", int(self.stride))
        if self.ray_origin not in RAY_ORIGINS:
            raise ValueError(f"ray_origin must be one of {', '.join(RAY_ORIGINS)}, got {self.ray_origin!r}")

    def to_dict(self) -> dict:
        return {
            "grid": self.grid.to_dict(),
            "bins": self.bins.to_dict(),
            "stride": self.stride,
            "ray_origin": self.ray_origin,
        }

    @classmethod
    def from_dict(cls, d: dict) -> LabelConfig:
        try:
            return cls(
                grid=VoxelGrid(**d["grid"]),
                bins=DepthBins(**d["bins"]),
                stride=d["stride"],
                ray_origin=d["ray_origin"],
            )
        except (KeyError, TypeError) as e:
            raise ValueError(f"not a label configuration: {d!r} ({e})") from None

    @property
    def key(self) -> str:
        """A short stable hash of the configuration: equal configurations share a key."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:12]

    @classmethod
    def paper_default(cls, dataset: str) -> LabelConfig:
        """The paper's setting: KITTI or Waymo grid at 0.16 m, LID 80 bins up to the grid's depth, stride 4."""
        dataset = dataset.lower()
        if dataset == "kitti":
            return cls(grid=KITTI_GRID, bins=DepthBins("LID", 80, 2.0, 46.8))
        if dataset == "waymo":
            return cls(grid=WAYMO_GRID, bins=DepthBins("LID", 80, 2.0, 59.6))
        raise ValueError(f"no paper default for dataset {dataset!r} (known: kitti, waymo)")


def ray_origins(config: LabelConfig, point_origins: np.ndarray, cam_to_frame: np.ndarray) -> np.ndarray:
    """The ray origin(s) of a label set: the points' own sensors, or the camera centre. (3,) or (N, 3)."""
    if config.ray_origin == "camera":
        return np.asarray(cam_to_frame, dtype=np.float64)[:3, 3].copy()
    return np.asarray(point_origins, dtype=np.float64)


def make_image_labels(
    points_frame: np.ndarray,
    K: np.ndarray,
    image_size,
    cam_to_frame: np.ndarray,
    config: LabelConfig,
    extent=None,
) -> np.ndarray:
    """Depth-index map (ceil(H/s), ceil(W/s)) int16 of sample-frame points seen by the camera (K, cam_to_frame),
    counting only points whose pixel shows the source image (``extent``, default: all of it; see
    :mod:`occdata.labels.image_content`)."""
    points_cam = transform_points(invert(cam_to_frame), points_frame)
    return depth_index_map(points_cam, K, image_size, config.stride, config.bins, extent)


def make_labels(
    points_frame: np.ndarray,
    point_origins: np.ndarray,
    K: np.ndarray,
    image_size,
    cam_to_frame: np.ndarray,
    config: LabelConfig,
) -> dict[str, np.ndarray]:
    """All stored labels of one frame.

    Parameters
    ----------
    points_frame : (N, 3) LiDAR points in the sample frame, metres.
    point_origins : (3,) or (N, 3) the sensor origin of each point in the sample frame.
    K : (3, 3) intrinsics; image_size : (H, W); cam_to_frame : (4, 4).
    config : LabelConfig.

    Returns
    -------
    {"depth_index": (Hf, Wf) int16, "voxel_occupancy": (X, Y, Z) int8}. Frustum occupancy is not stored: it
    follows from the depth index (:func:`occdata.labels.frustum_occupancy`).
    """
    return {
        "depth_index": make_image_labels(points_frame, K, image_size, cam_to_frame, config),
        "voxel_occupancy": voxel_occupancy(
            points_frame, ray_origins(config, point_origins, cam_to_frame), config.grid
        ),
    }
