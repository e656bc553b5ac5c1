"""``occdata convert waymo WAYMO_ROOT STORE``: the Waymo subcommand of ``occdata convert``."""

from __future__ import annotations

import argparse
import time

from occdata.cli.convert_common import add_common, common_options, print_report

DESCRIPTION = """\
Convert a Waymo Open Dataset root into STORE, for the FRONT camera (or any of the five, --cameras): v1
(training/, validation/, testing/ of segment-*.tfrecord files) or v2 ({split}/{component}/{segment}.parquet),
detected from the files. One part per segment, so an interrupted run resumes at the next unfinished segment.
Per frame and camera, a sample: the undistorted image (scaled by --image-scale, K scaled exactly), the points
of the five LiDARs (vehicle frame, the TOP LiDAR's pixel poses applied) in front of the sample frame's
origin, the label set (depth labels where the rolling-shutter camera saw each point), and the laser boxes
of Vehicle, Pedestrian, Cyclist and Sign that reach into the image (difficulty = Waymo LEVEL 1 / 2).

  occdata convert waymo WAYMO_ROOT STORE --one-third             the paper's training set + full validation
  occdata convert waymo WAYMO_ROOT STORE --one-third --workers 2
  occdata convert waymo WAYMO_ROOT STORE --cameras all              a sample per camera image
  occdata convert waymo WAYMO_ROOT STORE --dask local --workers 8
  occdata convert waymo WAYMO_ROOT STORE --dask tcp://scheduler:8786   (workers must see STORE's folder)

Read it with OccDataset(STORE, split="train", classes=("Vehicle", "Pedestrian", "Cyclist")).
"""


def _positive_int(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return n


def _cameras(text: str) -> tuple[str, ...]:
    from occdata.converters.waymo.records import CAMERAS

    names = CAMERAS if text.strip().lower() == "all" else tuple(n.strip().upper() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in CAMERAS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown camera {', '.join(unknown) or repr(text)}: give all, or a comma-separated list of "
            + ", ".join(CAMERAS)
        )
    return names


def _scale(text: str) -> float:
    s = float(text)
    if not (0.0 < s <= 1.0):
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return s


def add_parser(which) -> None:
    """Add ``waymo`` to the ``convert`` subparsers ``which``."""
    w = which.add_parser(
        "waymo",
        help="the Waymo Open Dataset (v1 TFRecords or v2 Parquet), FRONT camera or all five",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    w.add_argument("source", metavar="WAYMO_ROOT")
    w.add_argument("store", metavar="STORE")
    w.add_argument(
        "--splits",
        nargs="+",
        choices=("train", "val", "test"),
        default=None,
        help="splits to convert (training -> train, validation -> val, testing -> test; default: every split found)",
    )
    g = w.add_argument_group("frames")
    g.add_argument(
        "--one-third",
        action="store_true",
        help="keep every third frame of each training segment (frame index %% 3 == 0): the paper's "
        "training set; same as --sample-interval 3",
    )
    g.add_argument(
        "--sample-interval",
        type=_positive_int,
        default=None,
        metavar="N",
        help="keep every N-th frame of each training segment (default 1)",
    )
    g.add_argument(
        "--val-sample-interval",
        type=_positive_int,
        default=1,
        metavar="N",
        help="keep every N-th frame of each validation/testing segment (default 1: all)",
    )
    g = w.add_argument_group("image and points")
    g.add_argument(
        "--image-scale",
        type=_scale,
        default=0.5,
        metavar="S",
        help="stored image size / raw size (default 0.5: 960 x 640, the paper's input; 1 keeps "
        "1920 x 1280); K is scaled exactly (u' = S (u + 0.5) - 0.5)",
    )
    g.add_argument(
        "--image-format",
        choices=("jpeg", "raw"),
        default="jpeg",
        help="store the undistorted image re-encoded as JPEG (default; ~5x smaller than raw at "
        "equal load time) or as decoded pixels",
    )
    g.add_argument("--jpeg-quality", type=int, default=95, metavar="Q", help="JPEG quality (default 95)")
    g.add_argument("--second-return", action="store_true", help="store the second LiDAR return too")
    g.add_argument(
        "--point-quantum",
        type=float,
        default=0.004,
        metavar="M",
        help="round point coordinates to multiples of the largest power of two <= M metres (default 0.004 -> "
        "1/256 m: error <= 2 mm, 1/80 of a voxel, far below the LiDAR's noise; points ~5x smaller); "
        "the labels are made from the rounded points; 0: exact float32",
    )
    g.add_argument(
        "--points",
        choices=("camera", "grid", "all"),
        default="camera",
        help="which points to store; the labels are made from every point that can change them in all three "
        "cases. camera (default, smallest): those that project into the camera window within the depth "
        "range, all the dataset needs to make the depth index again after an augmentation; grid: also every "
        "point whose ray meets the voxel grid, so that 'occdata labels' can make label sets inside it later; "
        "all: every point, for label sets on other grids",
    )
    g.add_argument(
        "--camera-margin",
        type=float,
        default=0.5,
        metavar="F",
        help="the camera window is the stored image grown by F of its width and height on every side "
        "(default 0.5: what the default RandomCropScale can warp into a training image)",
    )
    g.add_argument(
        "--intensity-bits",
        type=int,
        default=7,
        metavar="B",
        help="round intensities to B mantissa bits (1..22) for a smaller store: default 7, relative error "
        "<= 0.4 %% (no label uses intensities; exact ones cost ~2 B a point more); 0: exact",
    )
    g.add_argument(
        "--camera-at-frame-time",
        action="store_true",
        help="place the FRONT camera by its calibration alone, as a global shutter; by default it is placed "
        "where it was at the picture's timestamp (the ego motion since the LiDAR timestamp, ~0.5 m at 10-15 "
        "m/s, in cam_to_frame), so that the depth labels land where the image shows the surface",
    )
    g.add_argument(
        "--cameras",
        type=_cameras,
        default=("FRONT",),
        metavar="LIST",
        help="the cameras whose images become samples: FRONT (default, the paper's), all, or a comma-separated "
        "list of FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT; each image is a sample of its own, "
        "frame_id <segment>/<timestamp>/<CAMERA> (FRONT-only stores keep <segment>/<timestamp>)",
    )
    g.add_argument(
        "--global-shutter",
        action="store_true",
        help="make the depth labels with the camera at its pose timestamp for the whole image; by default each "
        "point is placed where the rolling-shutter camera saw it, at its own capture time (the readout of "
        "~44 ms moves points near the image's sides by ~30 px at 10 m and 15 m/s)",
    )
    g.add_argument(
        "--no-synced-boxes",
        action="store_true",
        help="use the laser boxes as labelled, not camera_synced_box",
    )
    g = w.add_argument_group("scale-out")
    g.add_argument(
        "--dask",
        default=None,
        metavar="ADDRESS",
        help="run each segment as a task on a dask.distributed scheduler at ADDRESS, or 'local' for "
        "a LocalCluster of --workers workers; the workers must see STORE at the same path",
    )
    add_common(w)
    w.set_defaults(run=run_waymo)


def run_waymo(args: argparse.Namespace) -> int:
    """Run the conversion; print what was done."""
    from occdata.converters.waymo.convert import convert_waymo
    from occdata.converters.waymo.records import RecordOptions
    from occdata.errors import OccDataError

    try:
        options = RecordOptions(
            image_scale=args.image_scale,
            image_format=args.image_format,
            jpeg_quality=args.jpeg_quality,
            returns=(0, 1) if args.second_return else (0,),
            use_synced=not args.no_synced_boxes,
            point_quantum=args.point_quantum,
            points=args.points,
            camera_margin=args.camera_margin,
            intensity_bits=args.intensity_bits,
            camera_at_exposure=not args.camera_at_frame_time,
            rolling_shutter=not (args.global_shutter or args.camera_at_frame_time),
            cameras=args.cameras,
        )
    except ValueError as e:  # e.g. --jpeg-quality 0
        raise OccDataError(str(e)) from None
    t0 = time.perf_counter()
    report = convert_waymo(
        args.source,
        args.store,
        **common_options(args, "waymo"),
        splits=args.splits,
        one_third=args.one_third,
        sample_interval=args.sample_interval,
        val_sample_interval=args.val_sample_interval,
        options=options,
        dask=args.dask,
    )
    unit = "frames" if args.cameras == ("FRONT",) else "samples"  # a sample per camera image
    print_report(args.store, report, time.perf_counter() - t0, unit)
    return 0
