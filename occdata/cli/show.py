"""``occdata show STORE FRAME OUT.png``: one picture of a frame and its labels."""

from __future__ import annotations

import argparse

import numpy as np

from occdata.errors import OccDataError
from occdata.store import Store


def add_parser(sub) -> None:
    p = sub.add_parser(
        "show",
        help="draw a frame: boxes on the image, depth-index overlay, bird's-eye voxel view",
        description="Write a PNG of one frame of a store: the image with its 3D boxes (projected with the "
        "stored camera) and 2D boxes, the depth-index map over the image, and a bird's-eye view of the voxel "
        "grid with occupied, free and unknown in three colours.",
    )
    p.add_argument("store", metavar="STORE")
    p.add_argument(
        "frame",
        metavar="FRAME",
        help="the dataset's frame id (KITTI: 000123; Waymo: "
        "<segment>/<timestamp>) or #N for the store's N-th frame",
    )
    p.add_argument("out", metavar="OUT.png")
    p.add_argument("--split", default=None, help="the split, where a frame id is in several (KITTI 000000)")
    p.add_argument("--label-set", default=None, help="label set to draw (default: the store's default)")


def find_frame(store: Store, frame: str, split: str | None) -> int:
    """The store index of a frame given by id (and split) or as ``#N``."""
    if frame.startswith("#"):
        i = int(frame[1:])
        if not 0 <= i < len(store):
            raise OccDataError(f"{store.root} has {len(store)} frames; #{i} is out of range")
        return i
    ids = store.column("frame_id").astype(str)
    hits = np.flatnonzero(ids == frame)
    if split is not None:
        hits = hits[store.column("split").astype(str)[hits] == split]
    if len(hits) == 0:
        where = f" in split {split!r}" if split else ""
        raise OccDataError(f"{store.root} has no frame {frame!r}{where}")
    return int(hits[0])


def figure_of(store_root: str, index: int, label_set: str | None = None) -> np.ndarray:
    """The picture of store frame ``index`` (no augmentation), RGB uint8."""
    from occdata.dataset import ALL_FIELDS, OccDataset  # torch: imported only when a picture is drawn
    from occdata.viz.draw import sample_figure

    store = Store(store_root)
    split = str(store.column("split")[index])
    classes = sorted({str(c) for c in store.column("class_name", table="objects")} - {"DontCare"})
    fields = [f for f in ALL_FIELDS if f != "points"]
    ds = OccDataset(store_root, split=split, classes=classes, label_set=label_set, fields=fields)
    position = int(np.flatnonzero(ds.indices == index)[0])
    sample = ds.load_numpy(position)
    c = ds.label_config
    return sample_figure(sample, c.grid, c.stride, c.bins.num_bins, classes)


def run(args: argparse.Namespace) -> int:
    store = Store(args.store)
    from occdata.viz.draw import write_png

    index = find_frame(store, args.frame, args.split)
    write_png(args.out, figure_of(args.store, index, args.label_set))
    print(f"{args.out}: frame {store.frame_id(index)} ({store.column('split')[index]})")
    return 0
