"""``occdata synth kitti OUT --frames N`` and ``occdata synth nuscenes OUT``: synthetic sets with their truth.

See :mod:`occdata.synth.kitti` and :mod:`occdata.synth.nuscenes` for the scenes and the output layouts.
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
    nusc = sub.add_parser(
        "nuscenes",
        help="the official nuScenes layout (v1.0-mini tables, samples/, sweeps/, maps/) plus truth/",
        description="Write N simulated scenes of M key frames in nuScenes' official layout, version folder "
        "v1.0-mini, the scenes named as real mini scenes (alternately mini_train and mini_val), with LIDAR_TOP "
        "(20 Hz), the 6 cameras (12 Hz), annotations and the truth in truth/. Scene k is drawn from "
        "numpy.random.default_rng([SEED, k]).",
    )
    nusc.add_argument("out", metavar="OUT", help="the dataroot to create (new or empty)")
    nusc.add_argument("--scenes", type=int, default=2, metavar="N", help="number of scenes, 1 to 10 (default 2)")
    nusc.add_argument("--samples", type=int, default=4, metavar="M", help="key frames per scene (default 4)")
    nusc.add_argument("--seed", type=int, default=0, metavar="S", help="base seed (default 0)")
    nusc.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``occdata synth``; returns the exit status (raises OccDataError on bad arguments)."""
    fmt = getattr(args, "synth_format", None)
    if fmt not in ("kitti", "nuscenes"):
        print(
            "occdata synth: choose a format: occdata synth kitti OUT --frames N | occdata synth nuscenes OUT",
            file=sys.stderr,
        )
        return 2
    if fmt == "nuscenes":
        return _run_nuscenes(args)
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


def _run_nuscenes(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from occdata.converters.nuscenes.scene_splits import mini_scenes_interleaved
    from occdata.synth.nuscenes import CAMERA_PER_KEY, CAMERAS, LIDAR_PER_KEY, write_synthetic_nuscenes

    names = mini_scenes_interleaved()
    if not 1 <= args.scenes <= len(names):
        raise OccDataError(f"--scenes must be 1 to {len(names)} (v1.0-mini has {len(names)} scenes), got {args.scenes}")
    if args.samples < 1:
        raise OccDataError(f"--samples must be at least 1, got {args.samples}")
    per_scene = (args.samples - 1) * (LIDAR_PER_KEY + len(CAMERAS) * CAMERA_PER_KEY) + 1 + len(CAMERAS)
    with tqdm(total=args.scenes * per_scene, unit="file", file=sys.stderr, disable=args.no_progress) as bar:
        summary = write_synthetic_nuscenes(
            args.out, names[: args.scenes], samples=args.samples, seed=args.seed, progress=bar.update
        )
    print(
        f"wrote {len(summary.scenes)} scenes ({', '.join(summary.scenes)}) to {summary.root}: {summary.samples} "
        f"samples, {summary.sample_data} sample_data, {summary.annotations} annotations, {summary.points} LiDAR "
        f"points in {summary.seconds:.1f} s"
    )
    return 0
