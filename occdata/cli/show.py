"""``occdata show STORE FRAME OUT.png``: one picture of a frame and its labels."""

from __future__ import annotations

import argparse

import numpy as np

from occdata.errors import OccDataError
from occdata.store import Store

# Fields a picture needs: everything but the raw points and the frustum (a function of the depth index that
# the picture does not show); new fields of the dataset (e.g. the padding masks) are drawn when present.
_NOT_DRAWN = ("points", "frustum_occupancy")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "show",
        help="draw a frame: boxes on the image, depth-index overlay, bird's-eye voxel view (default classes; "
        "--all-classes for every class)",
        description="Write a PNG of one frame of a store: the image with its 3D boxes (projected with the "
        "stored camera) and 2D boxes, the depth-index map over the image with a colour bar in metres, and a "
        "bird's-eye view of the voxel grid (occupied, free, unknown; metre axes, the ego vehicle). The objects "
        "drawn are those of the classes OccDataset loads by default (OccDataset(classes=None): KITTI Car, "
        "Pedestrian, Cyclist; Waymo Vehicle, Pedestrian, Cyclist); --all-classes draws every class the store "
        "holds. DontCare regions are drawn grey either way.",
    )
    p.add_argument("store", metavar="STORE")
    p.add_argument(
        "frame",
        metavar="FRAME",
        help="the dataset's frame id (KITTI: 000123; Waymo: <segment>/<timestamp>) or #N for the store's N-th frame",
    )
    p.add_argument("out", metavar="OUT.png")
    p.add_argument("--split", default=None, help="the split, where a frame id is in several (KITTI 000000)")
    p.add_argument("--label-set", default=None, help="label set to draw (default: the store's default)")
    p.add_argument(
        "--all-classes",
        action="store_true",
        help="draw the objects of every class in the store (KITTI also Van, Truck, Person_sitting, Tram, Misc), "
        "not only the classes OccDataset loads by default (KITTI Car, Pedestrian, Cyclist; Waymo Vehicle, "
        "Pedestrian, Cyclist)",
    )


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


def store_classes(store: Store) -> set[str]:
    """Every class name of the store's objects but DontCare."""
    return {str(c) for c in store.column("class_name", table="objects")} - {"DontCare"}


def figure_of(
    store_root: str, index: int, label_set: str | None = None, all_classes: bool = False
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The picture of store frame ``index`` (no augmentation), RGB uint8 (H, W, 3), and the classes drawn.

    ``all_classes`` draws every class of the store (the default ones first, then the others by name);
    otherwise those OccDataset loads by default.
    """
    from occdata.dataset import ALL_FIELDS, OccDataset  # torch: imported only when a picture is drawn
    from occdata.viz import draw

    store = Store(store_root)
    split = str(store.column("split")[index])
    fields = [f for f in ALL_FIELDS if f not in _NOT_DRAWN]
    ds = OccDataset(store_root, split=split, label_set=label_set, fields=fields)
    if all_classes:
        extra = sorted(store_classes(store) - set(ds.classes))
        ds = OccDataset(store_root, split=split, classes=ds.classes + tuple(extra), label_set=label_set, fields=fields)
    position = int(np.flatnonzero(ds.indices == index)[0])
    return draw(ds.load_numpy(position), ds, title=split), ds.classes


def run(args: argparse.Namespace) -> int:
    store = Store(args.store)
    from occdata.viz import write_png

    index = find_frame(store, args.frame, args.split)
    figure, classes = figure_of(args.store, index, args.label_set, args.all_classes)
    write_png(args.out, figure)
    print(f"{args.out}: frame {store.frame_id(index)} ({store.column('split')[index]}), classes {', '.join(classes)}")
    return 0
