"""A label set's configuration: plain data (grid, depth bins, stride, ray origin) and its key.

A store caches label sets keyed by this configuration (and imports this module, never the label kernels);
:mod:`occdata.labels.stage` makes the labels it describes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

from occdata.labels.depth_bins import DepthBins
from occdata.labels.voxel_grid import KITTI_GRID, NUSCENES_GRID, WAYMO_GRID, VoxelGrid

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
    depth_dense : also store each frame's dense depth map (``depth_dense``, made at conversion from the frame's
        sparse map): the dataset then carries it through the transforms like the image, instead of completing
        each sample's final sparse map at load (:mod:`occdata.labels.stage`).
    """

    grid: VoxelGrid = field(default_factory=lambda: KITTI_GRID)
    bins: DepthBins = field(default_factory=DepthBins)
    stride: int = 4
    ray_origin: str = "lidar"
    depth_dense: bool = False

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
        if not isinstance(self.depth_dense, bool):
            raise ValueError(f"depth_dense must be True or False, got {self.depth_dense!r}")

    def to_dict(self) -> dict:
        d = {
            "grid": self.grid.to_dict(),
            "bins": self.bins.to_dict(),
            "stride": self.stride,
            "ray_origin": self.ray_origin,
        }
        if self.depth_dense:  # only then: a set without dense maps keeps its key and its stored bytes
            d["depth_dense"] = True
        return d

    @classmethod
    def from_dict(cls, d: dict) -> LabelConfig:
        try:
            return cls(
                grid=VoxelGrid(**d["grid"]),
                bins=DepthBins(**d["bins"]),
                stride=d["stride"],
                ray_origin=d["ray_origin"],
                depth_dense=d.get("depth_dense", False),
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
        if dataset == "nuscenes":  # no paper setting: occdata's (NUSCENES_GRID), the bins to the grid's depth
            return cls(grid=NUSCENES_GRID, bins=DepthBins("LID", 80, 2.0, 53.2))
        raise ValueError(f"no paper default for dataset {dataset!r} (known: kitti, waymo, nuscenes)")
