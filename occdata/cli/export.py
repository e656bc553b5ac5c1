"""``occdata export kitti STORE OUT``: a store written out as a KITTI 3D object folder."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser(
        "export",
        help="write a store out as a KITTI object folder, for codebases that read only KITTI",
        description="Write a store in another dataset's layout, so that codebases that read only that layout "
        "train on it.",
    )
    which = p.add_subparsers(dest="layout", metavar="LAYOUT", required=True)
    k = which.add_parser(
        "kitti",
        help="KITTI's 3D object folder (training/, testing/, ImageSets/)",
        description="Write STORE as KITTI's 3D object folder OUT: training/ and testing/ with image_2 (PNG), calib "
        "(P0-P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo), velodyne (float32 x, y, z, intensity), label_2 (KITTI's "
        "15 fields) and label_2_extra (difficulty, LiDAR points, Waymo id and speed, one line per label_2 line), "
        "optionally depth_2 (uint16 PNG, metres x 256); ImageSets/{train,val,trainval,test}.txt; frame_ids.txt "
        "(`NNNNNN <store frame id>` a line) and a README.txt of the mapping. A KITTI store gives back its KITTI files "
        "(ids, pixels, velodyne rows, calibration and label numbers); a Waymo store becomes the CaDDN / DID-M3D "
        "protocol's folder (P2 = [K | 0], R0_rect = I, Vehicle as Car, Pedestrian, Cyclist; numbers exact), one "
        "KITTI frame per camera sample. OUT appears only when complete.",
    )
    k.add_argument("store", metavar="STORE")
    k.add_argument("out", metavar="OUT", help="the folder to write (must not exist, unless --overwrite)")
    k.add_argument(
        "--split", action="append", default=None, metavar="S", help="export only split S (repeatable; default: all)"
    )
    k.add_argument(
        "--cameras", nargs="+", default=None, metavar="CAM", help="export only these cameras' samples (Waymo)"
    )
    k.add_argument(
        "--depth",
        choices=("sparse", "dense"),
        default=None,
        help="also write depth_2: the sparse LiDAR depth map, or its dense completion (depth_map / depth_dense)",
    )
    k.add_argument(
        "--camera-points",
        action="store_true",
        help="rolling-shutter stores: write each point where the camera saw it (its capture-time position, as the "
        "labels place it), so that a KITTI pipeline's one-pose projection gives the store's depth labels; the "
        "velodyne is then not one instant's cloud",
    )
    k.add_argument("--workers", type=int, default=1, metavar="N", help="processes writing frames (default 1)")
    k.add_argument("--overwrite", action="store_true", help="replace OUT (the old folder stays until the new is done)")
    k.add_argument("--no-progress", action="store_true", help="no progress bar")
    k.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from occdata.export import export_kitti

    report = export_kitti(
        args.store,
        args.out,
        splits=args.split,
        cameras=args.cameras,
        depth=args.depth,
        camera_points=args.camera_points,
        workers=args.workers,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    rate = report.frames / report.seconds if report.seconds > 0 else 0.0
    print(
        f"{report.out}: {report.frames} KITTI frames written ({rate:.1f} frames/s, "
        f"{report.bytes / max(report.frames, 1) / 1024:.0f} KiB a frame)"
    )
    return 0
