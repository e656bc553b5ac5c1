"""Command-line options that define a label set, shared by ``occdata convert`` and ``occdata labels``."""

from __future__ import annotations

import argparse
import math

from occdata.labels import DepthBins, LabelConfig, VoxelGrid


def add_label_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group(
        "label set",
        "What the labels are made with. Defaults: the paper's grid of the dataset at 0.16 m (KITTI "
        "[2, 46.8] x [-30.08, 30.08] x [-3, 1]; Waymo [2, 59.6] x [-25.6, 25.6] x [-2, 2]), LID 80 bins from "
        "2 m to the grid's depth, stride 4, rays from the LiDAR.",
    )
    g.add_argument(
        "--label-set",
        default=None,
        metavar="NAME",
        help="name of the label set (default: 'default' on convert, the config's key on labels)",
    )
    g.add_argument(
        "--voxel-size",
        type=float,
        default=None,
        metavar="M",
        help="voxel edge in metres; with the default grid, its extent is rounded up to whole voxels "
        "(y kept symmetric)",
    )
    g.add_argument(
        "--grid",
        type=float,
        nargs=6,
        default=None,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX"),
        help="grid range in the sample frame, metres (must be whole voxels)",
    )
    g.add_argument("--depth-mode", choices=("UD", "LID", "SID"), default=None, help="depth discretisation")
    g.add_argument("--num-bins", type=int, default=None, metavar="D", help="number of depth bins")
    g.add_argument("--depth-min", type=float, default=None, metavar="M", help="nearest depth of the bins")
    g.add_argument(
        "--depth-max", type=float, default=None, metavar="M", help="far end of the bins (exclusive)"
    )
    g.add_argument(
        "--stride", type=int, default=None, metavar="S", help="feature stride of the depth-index map"
    )
    g.add_argument(
        "--ray-origin",
        choices=("lidar", "camera"),
        default=None,
        help="where free-space rays start: each point's LiDAR (default) or the camera centre",
    )


def _snap_range(lo: float, hi: float, size: float, symmetric: bool) -> tuple[float, float]:
    """Grow [lo, hi] to a whole number of voxels: outward from lo, or about 0 when symmetric."""
    if symmetric:
        half = round(math.ceil(round(hi / size, 6)) * size, 9)
        return -half, half
    n = math.ceil(round((hi - lo) / size, 6))
    return lo, round(lo + n * size, 9)


def label_config_from_args(args: argparse.Namespace, dataset: str) -> LabelConfig:
    """The label configuration the options ask for, starting from the dataset's paper default."""
    base = LabelConfig.paper_default(dataset)
    grid = base.grid
    if args.grid is not None or args.voxel_size is not None:
        size = args.voxel_size if args.voxel_size is not None else grid.voxel_size[0]
        if args.grid is not None:
            x0, x1, y0, y1, z0, z1 = args.grid
            grid = VoxelGrid((x0, y0, z0), (x1, y1, z1), (size, size, size))
        else:
            lo, hi = grid.range_min, grid.range_max
            x = _snap_range(lo[0], hi[0], size, False)
            y = _snap_range(lo[1], hi[1], size, True)
            z = _snap_range(lo[2], hi[2], size, False)
            grid = VoxelGrid((x[0], y[0], z[0]), (x[1], y[1], z[1]), (size, size, size))
    b = base.bins
    bins = DepthBins(
        mode=args.depth_mode or b.mode,
        num_bins=args.num_bins if args.num_bins is not None else b.num_bins,
        depth_min=args.depth_min if args.depth_min is not None else b.depth_min,
        depth_max=args.depth_max if args.depth_max is not None else b.depth_max,
    )
    return LabelConfig(
        grid=grid,
        bins=bins,
        stride=args.stride if args.stride is not None else base.stride,
        ray_origin=args.ray_origin or base.ray_origin,
    )
