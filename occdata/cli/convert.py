"""``occdata convert kitti|waymo SOURCE STORE``."""

from __future__ import annotations

import argparse
import functools
import importlib
import time

from occdata.cli.info import summarize_skipped
from occdata.cli.label_options import add_label_options, label_config_from_args


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=1, metavar="N", help="processes converting in parallel (default 1)")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing store (the old one stays readable until the new one is committed)",
    )
    p.add_argument(
        "--skip-bad",
        action="store_true",
        help="convert the rest when a frame is unreadable; the manifest records what was skipped and why",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_label_options(p)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "convert",
        help="normalize a dataset (KITTI, Waymo) into a store",
        description="Convert a dataset into a store: Parquet tables and Zarr arrays with labels. Re-running on a "
        "finished store does nothing; on an interrupted one it finishes the missing parts.",
    )
    which = p.add_subparsers(dest="dataset", metavar="DATASET", required=True)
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
    _add_common(k)
    k.set_defaults(run=run_kitti)
    try:
        convert_waymo = importlib.import_module("occdata.cli.convert_waymo")
    except ModuleNotFoundError as e:
        if e.name != "occdata.cli.convert_waymo":
            raise
    else:
        convert_waymo.add_parser(which, _add_common)


def run_kitti(args: argparse.Namespace) -> int:
    from occdata.converters.kitti.convert import convert_kitti

    t0 = time.perf_counter()
    report = convert_kitti(
        args.source,
        args.store,
        splits=args.splits,
        label_config=label_config_from_args(args, "kitti"),
        label_set=args.label_set or "default",
        workers=args.workers,
        overwrite=args.overwrite,
        skip_bad=args.skip_bad,
        image_format=args.image_format,
        progress=not args.no_progress,
        split_lists=args.split_lists,
        notice=functools.partial(print, flush=True),  # before the progress bar, and before the work
    )
    print_report(args.store, report, time.perf_counter() - t0)
    return 0


def print_report(store: str, report, seconds: float) -> None:
    """One line of what a conversion did, then the skipped frames counted by reason (:func:`summarize_skipped`)."""
    rate = report.frames_written / seconds if seconds > 0 else 0.0
    print(
        f"{store}: {report.frames_written} frames written in {report.parts_written} parts "
        f"({rate:.1f} frames/s), {report.parts_reused} parts already done, {len(report.skipped)} skipped"
    )
    summary = summarize_skipped(report.skipped)
    if summary:
        print(f"skipped {summary[0]}", *summary[1:], sep="\n")
