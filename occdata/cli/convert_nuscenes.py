"""``occdata convert nuscenes ROOT STORE``: the nuScenes subcommand of ``occdata convert``."""

from __future__ import annotations

import argparse
import time

from occdata.cli.convert_common import add_common, common_options, print_report
from occdata.formats.nuscenes_tables import CAMERAS


def add_parser(which) -> None:
    """Add ``nuscenes`` to the ``convert`` subparsers ``which``."""
    n = which.add_parser(
        "nuscenes",
        help="nuScenes (the official layout: v1.0-*/ tables, samples/, sweeps/)",
        description="Convert a nuScenes dataroot into STORE, read with occdata's own readers (no devkit needed): "
        "every key frame's image of each camera asked for is a sample of its own, id <sample_token>/<CHANNEL>, with "
        "its K, image, the key frame's LIDAR_TOP sweep (and --sweeps previous ones) moved through each reading's own "
        "ego pose (LIDAR_TOP -> ego -> global -> ego at the camera's time -> camera, in float64), the annotations "
        "the devkit's get_sample_data(camera, BoxVisibility.ANY) keeps, in the sample frame, with detection "
        "class, attribute, velocity and point counts, and the depth index and voxel grid. A part is a scene: "
        "resumable and parallel. Splits are the devkit's scene lists (train/val, test, mini_train/mini_val).",
    )
    n.add_argument("source", metavar="ROOT", help="the dataroot (holding v1.0-*/, samples/, sweeps/)")
    n.add_argument("store", metavar="STORE")
    n.add_argument(
        "--version",
        choices=("v1.0-trainval", "v1.0-test", "v1.0-mini"),
        default="v1.0-trainval",
        help="the version folder to read (default v1.0-trainval)",
    )
    n.add_argument(
        "--cameras", nargs="+", choices=CAMERAS, default=list(CAMERAS), metavar="CAM",
        help="the cameras whose images become samples (default: all six; CAM_FRONT for front only)",
    )  # fmt: skip
    n.add_argument(
        "--sweeps",
        type=int,
        default=0,
        metavar="N",
        help="add the N previous LiDAR sweeps to each key frame's, each moved through its own ego pose (denser "
        "depth labels from the 32-beam scan; default 0)",
    )
    n.add_argument(
        "--points",
        choices=("camera", "all"),
        default="camera",
        help="the points each sample stores: camera (default): those in front of its camera that project into its "
        "image grown by half its size on every side, what crops can show (about a sixth of the sweep); all: every "
        "point of the sweeps, so that voxel grids can be made again. The labels are made from every point either way",
    )
    n.add_argument(
        "--splits", nargs="+", default=None, choices=("train", "val", "test", "mini_train", "mini_val"),
        help="splits to convert (default: every split of the version)",
    )  # fmt: skip
    add_common(n)
    n.set_defaults(run=run_nuscenes)


def run_nuscenes(args: argparse.Namespace) -> int:
    from occdata.converters.nuscenes.convert import convert_nuscenes

    t0 = time.perf_counter()
    report = convert_nuscenes(
        args.source,
        args.store,
        **common_options(args, "nuscenes"),
        version=args.version,
        cameras=tuple(args.cameras),
        sweeps=args.sweeps,
        points=args.points,
        splits=args.splits,
    )
    print_report(args.store, report, time.perf_counter() - t0, unit="samples")
    return 0
