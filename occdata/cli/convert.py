"""``occdata convert kitti|waymo|nuscenes SOURCE STORE``: one subcommand per source (:mod:`.convert_kitti`,
:mod:`.convert_waymo`), sharing their options (:mod:`.convert_common`)."""

from __future__ import annotations

from occdata.cli import convert_kitti, convert_nuscenes, convert_waymo


def add_parser(sub) -> None:
    p = sub.add_parser(
        "convert",
        help="normalize a dataset (KITTI, Waymo, nuScenes) into a store",
        description="Convert a dataset into a store: Parquet tables and Zarr arrays with labels. Re-running on a "
        "finished store does nothing; on an interrupted one it finishes the missing parts.",
    )
    which = p.add_subparsers(dest="dataset", metavar="DATASET", required=True)
    convert_kitti.add_parser(which)
    convert_waymo.add_parser(which)
    convert_nuscenes.add_parser(which)
