"""Command-line options that define a label set, shared by ``occdata convert`` and ``occdata labels``, and
the readable name a set gets from its configuration (:func:`readable_name`)."""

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
        help="name of the label set (default: 'default' on convert; on labels, a name saying how the "
        "configuration differs from the paper's, e.g. vox0.2 or lid64_d2to40_s8)",
    )
    g.add_argument(
        "--voxel-size",
        type=float,
        default=None,
        metavar="M",
        help="voxel edge in metres; with the default grid, its extent is rounded up to whole voxels (y kept symmetric)",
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
    g.add_argument("--depth-max", type=float, default=None, metavar="M", help="far end of the bins (exclusive)")
    g.add_argument("--stride", type=int, default=None, metavar="S", help="feature stride of the depth-index map")
    g.add_argument(
        "--ray-origin",
        choices=("lidar", "camera"),
        default=None,
        help="where free-space rays start: each point's LiDAR (default) or the camera centre",
    )
    g.add_argument(
        "--depth-dense",
        action="store_true",
        help="also store each frame's dense depth map (IP-Basic's completion of its LiDAR depth, float32, "
        "~0.7 MiB a KITTI frame, roughly 1.5 MiB a megapixel of image): OccDataset's depth_dense field then "
        "carries it through the augmentations "
        "like the image (a flip mirrors it, a crop or resize takes each pixel's nearest source pixel) instead "
        "of completing each sample's final sparse map at load (~7 ms a sample)",
    )


def _snap_range(lo: float, hi: float, size: float, symmetric: bool) -> tuple[float, float]:
    """Grow [lo, hi] to a whole number of voxels: outward from lo, or about 0 when symmetric."""
    if symmetric:
        half = round(math.ceil(round(hi / size, 6)) * size, 9)
        return -half, half
    n = math.ceil(round((hi - lo) / size, 6))
    return lo, round(lo + n * size, 9)


def default_grid(dataset: str, voxel_size: float | tuple[float, float, float]) -> VoxelGrid:
    """The paper's grid of the dataset with voxels of ``voxel_size`` (one edge, or x, y, z): its extent grown
    to whole voxels, y kept symmetric (so that a flip stays the reversal of the Y axis)."""
    grid = LabelConfig.paper_default(dataset).grid
    size = tuple(float(v) for v in (voxel_size if isinstance(voxel_size, (tuple, list)) else (voxel_size,) * 3))
    lo, hi = grid.range_min, grid.range_max
    snapped = [_snap_range(lo[a], hi[a], size[a], a == 1) for a in range(3)]
    return VoxelGrid(tuple(r[0] for r in snapped), tuple(r[1] for r in snapped), size)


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
            grid = default_grid(dataset, size)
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
        depth_dense=args.depth_dense,
    )


MAX_NAME = 100
"""The longest label set name (:func:`occdata.store.manifest.check_label_set_name`)."""


def readable_name(config: LabelConfig, dataset: str) -> str:
    """A label set name saying how ``config`` differs from the dataset's paper default, deterministically.

    Parts, in this order and only where they differ: ``vox0.2`` (voxel edge; ``vox0.2x0.2x0.1`` if not
    cubic), ``x0to40`` / ``y-20to20`` / ``z-3to1`` (an axis whose range is not the paper's extent at this
    voxel size, :func:`default_grid`), ``ud64`` (depth mode and bins), ``d1to60`` (depth range, metres),
    ``s8`` (stride), ``camerarays`` (ray origin), ``dense`` (dense depth maps stored); joined by ``_``. The
    paper default itself is ``paper``.
    Numbers are written exactly (shortest round-trip form), so two configurations have the same name only if
    they are equal, unless the name is longer than :data:`MAX_NAME` characters: it is then cut, and the
    configuration's key (:attr:`LabelConfig.key`) appended. Letters, digits, ``.``, ``-`` and ``_`` only: a
    valid Zarr node and file name.

    Raises
    ------
    ValueError
        A dataset without a paper default (known: kitti, waymo).
    """
    base = LabelConfig.paper_default(dataset)
    g, b, d = config.grid, config.bins, base.bins
    parts = []
    if g.voxel_size != base.grid.voxel_size:
        vs = g.voxel_size
        parts.append("vox" + (_word(vs[0]) if len(set(vs)) == 1 else "x".join(map(_word, vs))))
    expect = default_grid(dataset, g.voxel_size)
    for axis, lo, hi, elo, ehi in zip("xyz", g.range_min, g.range_max, expect.range_min, expect.range_max, strict=True):
        if (lo, hi) != (elo, ehi):
            parts.append(f"{axis}{_word(lo)}to{_word(hi)}")
    if (b.mode, b.num_bins) != (d.mode, d.num_bins):
        parts.append(f"{b.mode.lower()}{b.num_bins}")
    if (b.depth_min, b.depth_max) != (d.depth_min, d.depth_max):
        parts.append(f"d{_word(b.depth_min)}to{_word(b.depth_max)}")
    if config.stride != base.stride:
        parts.append(f"s{config.stride}")
    if config.ray_origin != base.ray_origin:
        parts.append(f"{config.ray_origin}rays")
    if config.depth_dense:
        parts.append("dense")
    name = "_".join(parts) or "paper"
    if len(name) > MAX_NAME:
        name = f"{name[: MAX_NAME - 9]}-{config.key[:8]}"
    return name


def _word(value: float) -> str:
    """A number as a name part: its shortest exact form, without a trailing ".0" (2.0 -> "2")."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text
