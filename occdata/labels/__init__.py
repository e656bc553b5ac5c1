"""Occupancy labels from LiDAR: depth bins, depth-index maps, frustum and voxel occupancy.

Pure functions on numpy arrays; the semantics are those of ../shared/CONVENTIONS.md, to the pixel and voxel.
The names below are imported on first use: the configuration (:mod:`.config`, :mod:`.depth_bins`,
:mod:`.voxel_grid`) is plain data that the store reads without loading the compiled label kernels.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "LabelConfig": "occdata.labels.config",
    "make_labels": "occdata.labels.stage",
    "DepthBins": "occdata.labels.depth_bins",
    "depth_index_map": "occdata.labels.depth_index",
    "frustum_occupancy": "occdata.labels.depth_index",
    "KITTI_GRID": "occdata.labels.voxel_grid",
    "WAYMO_GRID": "occdata.labels.voxel_grid",
    "VoxelGrid": "occdata.labels.voxel_grid",
    "FREE": "occdata.labels.voxel_labels",
    "OCCUPIED": "occdata.labels.voxel_labels",
    "UNKNOWN": "occdata.labels.voxel_labels",
    "OccupancyStats": "occdata.labels.voxel_labels",
    "voxel_occupancy": "occdata.labels.voxel_labels",
    "voxel_occupancy_with_stats": "occdata.labels.voxel_labels",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'occdata.labels' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
