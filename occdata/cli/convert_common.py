"""What ``occdata convert kitti|waymo|nuscenes`` share: the common options, read back, and the report."""

from __future__ import annotations

import argparse

from occdata.cli.info import summarize_empty_views, summarize_skipped
from occdata.cli.label_options import add_label_options, label_config_from_args


def add_common(p: argparse.ArgumentParser) -> None:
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


def common_options(args: argparse.Namespace, dataset: str) -> dict:
    """The converters' keyword arguments from the options :func:`add_common` added (label set and its config for
    ``dataset``, workers, overwrite, skip-bad, progress)."""
    return {
        "label_config": label_config_from_args(args, dataset),
        "label_set": args.label_set or "default",
        "workers": args.workers,
        "overwrite": args.overwrite,
        "skip_bad": args.skip_bad,
        "progress": not args.no_progress,
    }


def print_report(store: str, report, seconds: float, unit: str = "frames") -> None:
    """One line of what a conversion did, then the skipped frames counted by reason (:func:`summarize_skipped`)
    and the samples written with no LiDAR point in view (:func:`summarize_empty_views`).

    ``unit``: what a store row is ("frames"; "samples" for a store of several cameras' images of a frame)."""
    rate = report.frames_written / seconds if seconds > 0 else 0.0
    print(
        f"{store}: {report.frames_written} {unit} written in {report.parts_written} parts "
        f"({rate:.1f} {unit}/s), {report.parts_reused} parts already done, {len(report.skipped)} skipped"
    )
    summary = summarize_skipped(report.skipped)
    if summary:
        print(f"skipped {summary[0]}", *summary[1:], sep="\n")
    empty = summarize_empty_views(report.empty_views)
    if empty:
        print(*empty, sep="\n")
