"""Occupancy labels from LiDAR: depth bins, depth-index maps, frustum and voxel occupancy.

Pure functions on numpy arrays; the semantics are those of ../shared/CONVENTIONS.md, to the pixel and voxel.
"""

from occdata.labels.config import LabelConfig, make_image_labels, make_labels
from occdata.labels.depth_bins import DepthBins
from occdata.labels.depth_index import depth_index_map, frustum_occupancy
from occdata.labels.voxel_grid import KITTI_GRID, WAYMO_GRID, VoxelGrid
from occdata.labels.voxel_occupancy import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    OccupancyStats,
    voxel_occupancy,
    voxel_occupancy_with_stats,
)

__all__ = [
    "FREE",
    "KITTI_GRID",
    "OCCUPIED",
    "UNKNOWN",
    "WAYMO_GRID",
    "DepthBins",
    "LabelConfig",
    "OccupancyStats",
    "VoxelGrid",
    "depth_index_map",
    "frustum_occupancy",
    "make_image_labels",
    "make_labels",
    "voxel_occupancy",
    "voxel_occupancy_with_stats",
]
