"""``occdata synth kitti OUT --frames N``: write a synthetic KITTI-format dataset with its truth.

See :mod:`occdata.synth.kitti` for the scene, the split and the output layout.
"""

from __future__ import annotations

import argparse
import sys

from occdata.errors import OccDataError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``synth`` (with its ``kitti`` subcommand) on the main parser's subparsers."""
    parser = subparsers.add_parser(
        "synth",
        help="write a synthetic dataset in a source dataset's format, with its truth",
        description="Write a synthetic dataset in a source dataset's own file format, with the truth it was "
        "made from (for tests and benchmarks).",
    )
    sub = parser.add_subparsers(dest="synth_format", metavar="FORMAT")
    kitti = sub.add_parser(
        "kitti",
        help="a KITTI 3D object layout (training/, testing/, ImageSets/) plus truth/",
        description="Write N simulated frames in KITTI's exact formats: the last --test-frames (default "
        "N // 3) go to testing/, the others to training/ (alternately train and val). Frame i is drawn from "
        "numpy.random.default_rng(SEED + i). 14999 frames with --test-frames 7518 give KITTI's split sizes.",
    )
    kitti.add_argument("out", metavar="OUT", help="the KITTI root to create")
    kitti.add_argument("--frames", type=int, required=True, metavar="N", help="number of frames in all")
    kitti.add_argument("--seed", type=int, default=0, metavar="S", help="base seed (default 0)")
    kitti.add_argument(
        "--test-frames",
        type=int,
        default=None,
        metavar="T",
        help="frames that go to testing/ (default N // 3)",
    )
    kitti.add_argument("--workers", type=int, default=1, metavar="W", help="processes generating frames (default 1)")
    kitti.add_argument("--overwrite", action="store_true", help="write into an existing KITTI layout")
    kitti.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``occdata synth``; returns the exit status (raises OccDataError on bad arguments)."""
    if getattr(args, "synth_format", None) != "kitti":
        print("occdata synth: choose a format: occdata synth kitti OUT --frames N", file=sys.stderr)
        return 2
    from tqdm import tqdm

    from occdata.synth.kitti import write_synthetic_kitti

    if args.frames < 1:
        raise OccDataError(f"--frames must be at least 1, got {args.frames}")
    with tqdm(total=args.frames, unit="frame", file=sys.stderr, disable=args.no_progress) as bar:
        summary = write_synthetic_kitti(
            args.out,
            frames=args.frames,
            seed=args.seed,
            test_frames=args.test_frames,
            workers=args.workers,
            overwrite=args.overwrite,
            progress=bar.update,
        )
    sizes = ", ".join(f"{k} {v}" for k, v in summary.splits.items())
    print(
        f"wrote {args.frames} frames to {summary.root} ({sizes}; {summary.points} LiDAR points) in "
        f"{summary.seconds:.1f} s, {summary.frames_per_second:.1f} frames/s"
    )
    return 0
