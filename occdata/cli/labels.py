"""``occdata labels STORE [label options]``: add a label set made from the stored points."""

from __future__ import annotations

import argparse
import functools

from occdata.cli.info import describe_config
from occdata.cli.label_options import add_label_options, label_config_from_args, readable_name
from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.pipeline.label_sets import add_label_set
from occdata.progress import progress_bar
from occdata.relabel import stored_frame_labels, uncovered_reason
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


def _compute(store: Store, i: int, config) -> dict:
    return stored_frame_labels(store, i, config)
