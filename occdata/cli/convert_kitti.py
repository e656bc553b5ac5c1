"""``occdata convert kitti KITTI_ROOT STORE``: the KITTI subcommand of ``occdata convert``."""

from __future__ import annotations

import argparse
import functools
import time

from occdata.cli.convert_common import add_common, common_options, print_report


def add_parser(which) -> None:
    """Add ``kitti`` to the ``convert`` subparsers ``which``."""
    k = which.add_parser(
        "kitti",
        help="the KITTI 3D object benchmark",
        description="Convert a KITTI 3D object root (training/ and testing/ with image_2, velodyne, calib, label_2; "
        "ImageSets/ if present, else the standard split lists) into STORE. A folder holding part of the benchmark "
        "(a subset, a partial download) converts the frames it has of the standard lists; a list of the "
        "dataset's own (ImageSets/, --split-lists) must name only frames that are there. The first line says "
        "which split rule was used.",
    )
    k.add_argument("source", metavar="KITTI_ROOT")
    k.add_argument("store", metavar="STORE")
    k.add_argument(
        "--splits",
        nargs="+",
        choices=("train", "val", "trainval", "test"),
        default=None,
        help="splits to convert (default: every split found)",
    )
    k.add_argument(
        "--split-lists",
        default=None,
        metavar="DIR",
        help="take the split lists from DIR (train.txt, val.txt, trainval.txt, test.txt: one six-digit frame id "
        "a line) instead of ImageSets/ and the standard lists; the splits are those DIR has a list for",
    )
    k.add_argument(
        "--image-format",
        choices=("raw", "png"),
        default="raw",
        help="store decoded pixels, compressed (fast to load; default) or the original PNG bytes",
    )
    k.add_argument(
        "--points",
        choices=("front", "all"),
        default="front",
        help="which velodyne points to store. front (default): those whose segment from the sensor reaches "
        "x > 0 in the sample frame (ahead of the velodyne), every point a grid in front of the sensor and the "
        "camera need (about half the file); all: every row of each velodyne file, bit for bit and in file "
        "order, so that the file can be given back. The labels are made from the stored points, the same on "
        "any grid in front of the sensor (the paper's)",
    )
    add_common(k)
    k.set_defaults(run=run_kitti)


def run_kitti(args: argparse.Namespace) -> int:
    from occdata.converters.kitti.convert import convert_kitti

    t0 = time.perf_counter()
    report = convert_kitti(
        args.source,
        args.store,
        **common_options(args, "kitti"),
        splits=args.splits,
        image_format=args.image_format,
        points=args.points,
        split_lists=args.split_lists,
        notice=functools.partial(print, flush=True),  # before the progress bar, and before the work
    )
    print_report(args.store, report, time.perf_counter() - t0)
    return 0
