"""``occdata show STORE FRAME OUT.png``: one picture of a frame and its labels."""

from __future__ import annotations

import argparse
import difflib

import numpy as np

from occdata.errors import OccDataError
from occdata.store import Store

CLOSE_MATCHES = 3
"""Ids suggested for an id not found."""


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
        help="the sample's id, as 'occdata info STORE --ids' lists them (KITTI: 000123; Waymo: "
        "<segment>/<timestamp>, or <segment>/<timestamp>/<CAMERA> in a store converted with --cameras; "
        "nuScenes: <sample_token>/<CHANNEL>), or #N for the store's N-th sample; the id of a moment several "
        "cameras saw (a nuScenes sample token, a Waymo <segment>/<timestamp> of a --cameras store) draws every "
        "camera's image with its boxes, three to a row",
    )
    p.add_argument("out", metavar="OUT.png")
    p.add_argument("--split", default=None, help="the split, where an id is in several (KITTI 000000: train and test)")
    p.add_argument("--label-set", default=None, help="label set to draw (default: the store's default)")
    p.add_argument(
        "--all-classes",
        action="store_true",
        help="draw the objects of every class in the store (KITTI also Van, Truck, Person_sitting, Tram, Misc), "
        "not only the classes OccDataset loads by default (KITTI Car, Pedestrian, Cyclist; Waymo Vehicle, "
        "Pedestrian, Cyclist)",
    )


def find_frame(store: Store, frame: str, split: str | None) -> int:
    """The store index of a frame given by id (and split) or as ``#N``.

    Raises
    ------
    OccDataError
        ``#N`` out of range; an id the store (or the split) does not hold, with up to
        :data:`CLOSE_MATCHES` of the closest ids it holds; an id in several splits without ``split``, naming them.
    """
    if frame.startswith("#"):
        try:
            i = int(frame[1:])
        except ValueError:
            raise OccDataError(f"{frame!r} is not a sample number: give #N, N from 0 to {len(store) - 1}") from None
        if not 0 <= i < len(store):
            raise OccDataError(f"{store.root} has {len(store)} frames; #{i} is out of range")
        return i
    ids = np.asarray(store.column("frame_id")).astype(str) if len(store) else np.array([], dtype=str)
    splits = np.asarray(store.column("split")).astype(str) if len(store) else np.array([], dtype=str)
    hits = np.flatnonzero(ids == frame)
    if split is not None:
        hits = hits[splits[hits] == split]
    if len(hits) == 0:
        where = f" in split {split!r}" if split else ""
        pool = ids if split is None else ids[splits == split]
        close = difflib.get_close_matches(frame, sorted(set(pool.tolist())), n=CLOSE_MATCHES)
        hint = f"; did you mean {_either(close)}?" if close else "; 'occdata info STORE --ids' lists them"
        if split is not None and np.any(ids == frame):
            hint = f"; it is in split {', '.join(sorted(set(splits[ids == frame].tolist())))}"
        raise OccDataError(f"{store.root} has no frame {frame!r}{where}{hint}")
    if len(hits) > 1:
        held = sorted(set(splits[hits].tolist()))
        raise OccDataError(
            f"{store.root}: frame {frame!r} is in splits {' and '.join(held)}: give --split "
            + " or --split ".join(held)
        )
    return int(hits[0])


def _either(items: list[str]) -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"


def store_classes(store: Store) -> set[str]:
    """Every class name of the store's objects but DontCare."""
    return {str(c) for c in store.column("class_name", table="objects")} - {"DontCare"}


def _dataset(store_root: str, split: str, fields: tuple[str, ...], label_set: str | None, all_classes: bool):
    """OccDataset of the split, with every class of the store (the default ones first) if ``all_classes``."""
    from occdata.dataset import OccDataset  # torch: imported only when a picture is drawn

    ds = OccDataset(store_root, split=split, label_set=label_set, fields=fields)
    if all_classes:
        extra = sorted(store_classes(Store(store_root)) - set(ds.classes))
        ds = OccDataset(store_root, split=split, classes=ds.classes + tuple(extra), label_set=label_set, fields=fields)
    return ds


def figure_of(
    store_root: str, index: int, label_set: str | None = None, all_classes: bool = False
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The picture of store frame ``index`` (no augmentation), RGB uint8 (H, W, 3), and the classes drawn.

    ``all_classes`` draws every class of the store (the default ones first, then the others by name);
    otherwise those OccDataset loads by default.
    """
    from occdata.viz import DRAWN_FIELDS, draw

    split = str(Store(store_root).column("split")[index])
    ds = _dataset(store_root, split, DRAWN_FIELDS, label_set, all_classes)
    position = int(np.flatnonzero(ds.indices == index)[0])
    return draw(ds.load_numpy(position), ds, title=split), ds.classes


NUSCENES_LAYOUT = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT")
"""nuScenes' six cameras as its own pictures lay them out: the front row left to right, then the back row."""


def cameras_of(store: Store, frame: str, split: str | None) -> list[int]:
    """The store rows of the samples ``FRAME/<CAMERA>`` of one moment (a nuScenes sample token, a Waymo frame of a
    store converted with --cameras), in nuScenes' layout where it applies, else in store order; [] for none."""
    ids = np.asarray(store.column("frame_id")).astype(str) if len(store) else np.array([], dtype=str)
    prefix = frame.rstrip("/") + "/"
    rows = [i for i, x in enumerate(ids.tolist()) if x.startswith(prefix) and "/" not in x[len(prefix) :]]
    if split is not None:
        rows = [i for i in rows if str(store.column("split")[i]) == split]
    camera = {i: ids[i][len(prefix) :] for i in rows}
    if set(camera.values()) <= set(NUSCENES_LAYOUT):
        rows.sort(key=lambda i: NUSCENES_LAYOUT.index(camera[i]))
    return rows


def cameras_figure(
    store_root: str, rows: list[int], label_set: str | None = None, all_classes: bool = False
) -> tuple[np.ndarray, tuple[str, ...]]:
    """One moment's camera images with their boxes, three to a row, each captioned with its camera and objects;
    RGB uint8 and the classes drawn."""
    from occdata.viz import caption, class_colour, draw_boxes, grid
    from occdata.viz.text import Key

    store = Store(store_root)
    split = str(store.column("split")[rows[0]])
    ds = _dataset(store_root, split, ("image", "objects"), label_set, all_classes)
    panels, counts = [], np.zeros(len(ds.classes), dtype=np.int64)
    for row in rows:
        s = ds.load_numpy(int(np.flatnonzero(ds.indices == row)[0]))
        drawn = draw_boxes(s["image"], s["K"], s["cam_to_frame"], s["boxes_3d"], s["boxes_2d"], s["labels"],
                           s["ignore_boxes_2d"], ds.classes)  # fmt: skip
        counts += np.bincount(s["labels"], minlength=len(ds.classes))[: len(ds.classes)]
        camera = store.frame_id(row).rsplit("/", 1)[-1]
        panels.append(caption(drawn, f"{camera}: {len(s['labels'])} object(s) whose box the image shows"))
    legend = [Key("square", class_colour(c), f"{c} {int(n)}") for c, n in zip(ds.classes, counts, strict=True)]
    head = f"{store.frame_id(rows[0]).rsplit('/', 1)[0]} ({split}): {len(rows)} cameras; an object seen by two "
    return caption(grid(panels, columns=3), head + "cameras is counted in each", legend), ds.classes


def run(args: argparse.Namespace) -> int:
    store = Store(args.store)
    from occdata.viz import write_png

    try:
        index = find_frame(store, args.frame, args.split)
    except OccDataError:
        rows = [] if args.frame.startswith("#") else cameras_of(store, args.frame, args.split)
        if len(rows) < 2 or len({str(store.column("split")[i]) for i in rows}) > 1:
            raise
        figure, classes = cameras_figure(args.store, rows, args.label_set, args.all_classes)
        write_png(args.out, figure)
        print(f"{args.out}: {len(rows)} cameras of {args.frame} ({store.column('split')[rows[0]]}), "
              f"classes {', '.join(classes)}")  # fmt: skip
        return 0
    figure, classes = figure_of(args.store, index, args.label_set, args.all_classes)
    write_png(args.out, figure)
    print(f"{args.out}: frame {store.frame_id(index)} ({store.column('split')[index]}), classes {', '.join(classes)}")
    return 0
