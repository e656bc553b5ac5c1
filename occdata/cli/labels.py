"""``occdata labels STORE [label options]``: add a label set made from the stored points."""

from __future__ import annotations

import argparse
import functools

import numpy as np

from occdata.cli.info import describe_config
from occdata.cli.label_options import add_label_options, label_config_from_args, readable_name
from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.labels.stage import make_labels, stored_labels
from occdata.pipeline.label_sets import add_label_set
from occdata.progress import progress_bar
from occdata.sample_reader import read_sample
from occdata.store import Store


def add_parser(sub) -> None:
    p = sub.add_parser(
        "labels",
        help="add a label set (another grid, voxel size, bins, stride or ray origin) from the stored points",
        description="Make a new label set for every frame from the points, camera and image size already in "
        "the store (no image is converted again) and publish it atomically: readers see it only once it is "
        "complete. Without --label-set the set is named after how its configuration differs from the paper's "
        "(e.g. --voxel-size 0.2 makes 'vox0.2'). A set of the same configuration is not made twice.",
    )
    p.add_argument("store", metavar="STORE")
    p.add_argument("--workers", type=int, default=1, metavar="N", help="processes (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_label_options(p)


def default_set_name(store: Store, config: LabelConfig) -> str:
    """The name of a new set of ``config`` when none is asked for.

    The store's own name for this configuration if it has a set of it already (so that it is not made twice
    under two names, and an interrupted run resumes under the same name), else :func:`readable_name`, with
    the first 8 hex digits of the configuration's key appended if a set of another configuration holds that
    name.
    """
    for name, have in store.label_sets.items():
        if have.key == config.key:
            return name
    name = readable_name(config, store.dataset)
    return f"{name}-{config.key[:8]}" if name in store.label_sets else name


def run(args: argparse.Namespace) -> int:
    store = Store(args.store)
    config = label_config_from_args(args, store.dataset)
    name = args.label_set or default_set_name(store, config)
    reason = uncovered_reason(config, store)
    if reason is not None:
        raise StoreError(f"{args.store}: cannot make label set {name!r} exactly from the stored points: {reason}")
    compute = functools.partial(_compute, config=config)
    with progress_bar(total=len(store), unit="frame", desc=f"labels {name}", enabled=not args.no_progress) as bar:
        added = add_label_set(store, name, config, compute, workers=args.workers, progress=bar.update)
    verb = "added" if added else "already there"
    print(f"{args.store}: label set {name!r} {verb}: {describe_config(config)}")
    return 0


def frame_labels(store: Store, i: int, config: LabelConfig) -> dict[str, np.ndarray]:
    """Store frame i's labels for ``config`` (:func:`~occdata.labels.stage.stored_labels`), made by the label stage
    from the stored points, camera and image size, as the conversion made them from the raw frame."""
    sample = read_sample(store, i, image=False, points=True)
    return make_labels(stored_labels(config), config, sample["camera"], sample["points"])


def _compute(store: Store, i: int, config) -> dict:
    return frame_labels(store, i, config)


def uncovered_reason(config: LabelConfig, store: Store) -> str | None:
    """Why the stored points may not give ``config``'s labels exactly, or None if they do.

    A store that kept every point in front of the sensor (KITTI; Waymo with ``--points all``) serves any
    forward label set. One that kept only the points its own label sets need (Waymo ``--points grid``:
    segments that meet those grids, points in the camera window within those depth ranges) serves a set only
    if one of its committed sets covers it: the same ray origin, a grid inside that set's grid, a depth range
    inside its depth range. One that kept only the camera window's points (Waymo ``--points camera``, the
    default; nuScenes ``--points camera``, its default) serves none: its voxel grids were made from points it does
    not hold.
    """
    if "point_selection" not in store.frames.column_names or not len(store):
        return None
    kept = sorted(set(store.column("point_selection").tolist()) - {"all"})
    if not kept:
        return None
    if "camera" in kept:
        grid = "--points grid to make label sets inside the conversion's grids, or " if store.dataset == "waymo" else ""
        return (
            "it stores only the points in the camera window (--points camera; its voxel grids were made at "
            f"conversion from every point whose ray meets them, which are not stored); convert again with {grid}"
            "--points all for any grid"
        )
    lo, hi = np.asarray(config.grid.range_min), np.asarray(config.grid.range_max)
    for have in store.label_sets.values():
        if (
            have.ray_origin == config.ray_origin
            and np.all(lo >= np.asarray(have.grid.range_min) - 1e-9)
            and np.all(hi <= np.asarray(have.grid.range_max) + 1e-9)
            and config.bins.depth_min >= have.bins.depth_min
            and config.bins.depth_max <= have.bins.depth_max
        ):
            return None
    return (
        f"its points were selected for its own label sets (--points {'/'.join(kept)}): only the points whose "
        "rays meet those grids, or that the camera sees within their depth ranges, are stored, and this set "
        f"(grid {list(config.grid.range_min)} .. {list(config.grid.range_max)}, depth "
        f"{config.bins.depth_min} .. {config.bins.depth_max} m, rays from {config.ray_origin}) is not inside "
        "any of them (same ray origin, grid and depth range inside); convert again with --points all to "
        "make label sets on other grids"
    )
