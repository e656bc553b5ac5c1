"""One picture of a sample or a batch: :func:`draw` and :func:`save`, the public calls of :mod:`occdata.viz`.

They take what the dataset hands out, in any of its three forms, and need nothing else but the label set's
configuration (the grid and the bins) and the class names:

- a numpy sample, ``OccDataset.load_numpy(i)``: image (H, W, 3) uint8;
- a torch sample, ``OccDataset[i]``: tensors, image (3, H, W) uint8;
- a batch, ``OccDataset.collate([...])``: a leading batch dimension B, per-object fields padded to M_max with
  ``num_objects`` (B,) and ``object_mask`` (B, M_max), ignore regions with ``num_ignore``, ``frame_id`` a list.

torch is never imported here: tensors are recognised by their type's module and read with
``.detach().cpu().numpy()``, so drawing numpy samples does not pay for torch.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from occdata.labels import LabelConfig
from occdata.labels.packing import unpack_voxel_occupancy
from occdata.sample_reader import OBJECT_KEYS
from occdata.viz.bev import bev_panel
from occdata.viz.colours import (
    CAMERA_FOV_RGB,
    DONTCARE_RGB,
    EGO_RGB,
    FREE_RGB,
    OCCUPIED_RGB,
    TEXT_RGB,
    UNKNOWN_RGB,
    class_colour,
)
from occdata.viz.image import HATCH_RGB, depth_colour_bar, depth_map_overlay, depth_overlay, draw_boxes, upsample_cells
from occdata.viz.text import Key, caption, grid, hatch, stack_vertical, write_png

DRAWN_FIELDS = (
    "image",
    "objects",
    "depth_index",
    "depth_map",
    "depth_dense",
    "voxel_occupancy",
    "image_valid",
    "valid_cells",
)
"""The dataset fields a picture draws (``OccDataset(fields=DRAWN_FIELDS)``): all but the raw points, the frustum
(a function of the depth index) and the packed voxel grid (the picture expands it when it is all there is)."""

_FLOAT_KEYS = ("K", "cam_to_frame", "lidar_to_frame", "boxes_3d", "boxes_2d", "ignore_boxes_2d")
_COUNT_KEYS = ("num_objects", "num_ignore", "object_mask")
DEFAULT_WIDTH = 1242  # px, a figure of a sample without an image (KITTI's width)


def _is_tensor(x: Any) -> bool:
    return type(x).__module__.split(".")[0] == "torch" and hasattr(x, "detach")


def _numpy(x: Any) -> Any:
    return x.detach().cpu().numpy() if _is_tensor(x) else x


def _shape(x: Any) -> tuple[int, ...]:
    return tuple(getattr(x, "shape", ()))


def is_batch(sample: Mapping[str, Any]) -> bool:
    """True for what ``OccDataset.collate`` returns (a leading batch dimension), False for one sample."""
    if any(k in sample for k in _COUNT_KEYS) or isinstance(sample.get("frame_id"), (list, tuple)):
        return True
    return len(_shape(sample.get("image"))) == 4


def _batch_size(batch: Mapping[str, Any]) -> int:
    if isinstance(batch.get("frame_id"), (list, tuple)):
        return len(batch["frame_id"])
    for key in ("image", "num_objects", "K", "depth_index", "voxel_occupancy"):
        if key in batch and _shape(batch[key]):
            return _shape(batch[key])[0]
    raise ValueError("cannot tell the batch size: no frame_id list and no batched image, K or label")


def unbatch(batch: Mapping[str, Any]) -> list[dict]:
    """The samples of a collated batch (numpy or torch leaves), padding removed.

    Per-object fields (``occdata.sample_reader.OBJECT_KEYS``) keep their first ``num_objects[b]`` rows (or those
    of ``object_mask[b]``), ``ignore_boxes_2d`` its first ``num_ignore[b]``; lists and arrays with a leading
    batch dimension give their b-th item; anything else is shared by every sample.
    """
    n = _batch_size(batch)
    counts = {k: _numpy(batch[k]) for k in _COUNT_KEYS if k in batch}
    out = []
    for b in range(n):
        sample: dict = {}
        for key, value in batch.items():
            if key in _COUNT_KEYS:
                continue
            if isinstance(value, (list, tuple)) and len(value) == n:
                sample[key] = value[b]
            elif _shape(value) and _shape(value)[0] == n:
                v = value[b]
                if key in OBJECT_KEYS:
                    if "num_objects" in counts:
                        v = v[: int(counts["num_objects"][b])]
                    elif "object_mask" in counts:
                        v = v[np.flatnonzero(counts["object_mask"][b])]
                elif key == "ignore_boxes_2d" and "num_ignore" in counts:
                    v = v[: int(counts["num_ignore"][b])]
                sample[key] = v
            else:
                sample[key] = value
        out.append(sample)
    return out


def as_numpy_sample(sample: Mapping[str, Any]) -> dict:
    """One sample (numpy or torch) as the numpy sample the panels draw: image (H, W, 3) uint8 RGB.

    A tensor image is (3, H, W) (``OccDataset.__getitem__``) and is made (H, W, 3); a numpy image is taken as
    (H, W, 3) unless it is (3, H, W) with a last dimension other than 3. Matrices and boxes go through float32,
    what a torch sample holds, so that the numpy and the torch sample of a frame give the same picture.
    """
    out: dict = {}
    for key, value in sample.items():
        tensor = _is_tensor(value)
        v = _numpy(value)
        if key == "image" and isinstance(v, np.ndarray):
            if v.ndim != 3:
                raise ValueError(f"an image must be (H, W, 3) or (3, H, W), got shape {v.shape}")
            if tensor or (v.shape[0] == 3 and v.shape[-1] != 3):
                v = v.transpose(1, 2, 0)
            v = np.ascontiguousarray(v, dtype=np.uint8)
        elif key in _FLOAT_KEYS and isinstance(v, np.ndarray):
            v = v.astype(np.float32).astype(np.float64)
        elif key == "frame_id":
            v = str(v)
        out[key] = v
    return out


def _resolve(config: Any, classes: Sequence[str] | None, sample: Mapping[str, Any]):
    """(LabelConfig, class names or None) from a dataset or a LabelConfig."""
    if config is not None and not isinstance(config, LabelConfig) and hasattr(config, "label_config"):
        if classes is None:
            classes = getattr(config, "classes", None)
        config = config.label_config
    if not isinstance(config, LabelConfig):
        raise TypeError(
            "draw needs the label set's configuration: pass the OccDataset (or its label_config) as the second "
            f"argument; got {type(config).__name__}"
        )
    return config, (tuple(str(c) for c in classes) if classes is not None else None)


def _invalid_pixels(sample: Mapping[str, Any], stride: int, shape: tuple[int, int]) -> np.ndarray | None:
    """(H, W) bool padding mask from ``image_valid`` (pixels) or else ``valid_cells`` (cells), or None."""
    if sample.get("image_valid") is not None:
        return ~np.asarray(sample["image_valid"], dtype=bool)
    if sample.get("valid_cells") is not None:
        return ~upsample_cells(np.asarray(sample["valid_cells"], dtype=bool), stride, shape)
    return None


def _objects(n: int) -> str:
    return f"{n} object" if n == 1 else f"{n} objects"


def _pct(x: float) -> str:
    return f"{x:.1f} %" if x >= 0.05 or x == 0 else f"{x:.2f} %"


def sample_figure(
    sample: Mapping[str, Any],
    config: LabelConfig,
    classes: Sequence[str] | None = None,
    title: str | None = None,
) -> np.ndarray:
    """The picture of one numpy sample (:func:`as_numpy_sample`): three panels, each with its caption.

    1. the image with the 3D boxes (wireframes, a cross on the front face), the 2D boxes (corner brackets),
       DontCare regions (grey) and a legend of the classes with their counts;
    2. the depth-index map over the darkened image with a colour bar in metres (``depth_index``), padding
       that is not the source image hatched (``image_valid`` / ``valid_cells``, when the sample has them);
    3. the sparse depth map over the darkened image (``depth_map``), same colours and bar, and the dense one
       (``depth_dense``);
    4. a bird's-eye view of the voxel grid (``voxel_occupancy``): metre axes, ego vehicle, field of view.

    Panels whose fields the sample lacks are left out. Returns (H, W, 3) uint8 RGB, W the image's width.
    """
    boxes_3d = np.asarray(sample.get("boxes_3d", np.zeros((0, 7))), np.float64).reshape(-1, 7)
    labels = np.asarray(sample.get("labels", np.zeros(len(boxes_3d))), np.int64).reshape(-1)
    names = list(classes) if classes is not None else [f"class {k}" for k in range(labels.max(initial=-1) + 1)]
    image = sample.get("image")
    frame = str(sample.get("frame_id", ""))
    head = f"{frame} ({title})" if title else frame
    panels = []
    invalid = None
    if image is not None:
        h, w = image.shape[:2]
        invalid = _invalid_pixels(sample, config.stride, (h, w))
        panels.append(_image_panel(sample, image, boxes_3d, labels, names, invalid, head))
        if sample.get("depth_index") is not None:
            panels.append(_depth_index_panel(sample, image, config, invalid))
        if sample.get("depth_map") is not None:
            dm = np.asarray(sample["depth_map"])
            has = dm > 0
            span = f", {dm[has].min():.1f} - {dm[has].max():.1f} m" if has.any() else ""
            text = (
                f"sparse depth map: each pixel holding LiDAR points in the colour of its nearest point's depth "
                f"({int(has.sum())} of {dm.size} pixels{span}; drawn 3 x 3 px)"
            )
            panels.append(_depth_map_panel(image, dm, config, invalid, text, dot=3))
        if sample.get("depth_dense") is not None:
            dd = np.asarray(sample["depth_dense"])
            text = (
                f"dense depth map (IP-Basic's fast completion of the sparse map): {_pct(100 * float((dd > 0).mean()))} "
                "of the pixels given a depth"
            )
            panels.append(_depth_map_panel(image, dd, config, invalid, text, dot=1))
    else:
        h, w = (int(v) for v in sample.get("image_size", (0, DEFAULT_WIDTH)))
        w = w or DEFAULT_WIDTH
    if sample.get("voxel_occupancy") is not None:
        intro = "" if panels else f"{head}: {_objects(len(boxes_3d))}; "
        panels.append(_voxel_panel(sample, config, (h, w), boxes_3d, labels, names, intro, counts=not panels))
    if not panels:
        raise ValueError("nothing to draw: the sample holds no image and no voxel_occupancy")
    return stack_vertical(panels)


def _image_panel(sample, image, boxes_3d, labels, names, invalid, head) -> np.ndarray:
    """The image with its 3D and 2D boxes, DontCare regions and padding, and the legend of the classes."""
    h, w = image.shape[:2]
    ignore = sample.get("ignore_boxes_2d")
    n_ignore = 0 if ignore is None else len(ignore)
    drawn = draw_boxes(image, sample["K"], sample["cam_to_frame"], boxes_3d, sample.get("boxes_2d"), labels,
                       ignore, names)  # fmt: skip
    if invalid is not None:
        hatch(drawn, invalid, HATCH_RGB)
    legend = [Key("square", class_colour(c), f"{c} {int((labels == k).sum())}") for k, c in enumerate(names)]
    legend += [
        Key("line", TEXT_RGB, "3D box (x: front face)"),
        Key("bracket", TEXT_RGB, "2D box"),
        Key("dashed", DONTCARE_RGB, f"DontCare {n_ignore}"),
    ]
    if invalid is not None and invalid.any():
        legend.append(Key("hatch", HATCH_RGB, "padding (not the source image)"))
    text = (
        f"{head}: image {w} x {h} px, {_objects(len(boxes_3d))}; tags: class and forward distance x of the box centre"
    )
    return caption(drawn, text, legend)


def _depth_index_panel(sample, image, config: LabelConfig, invalid) -> np.ndarray:
    """The depth-index map over the darkened image, its colour bar in metres, padding hatched."""
    di = np.asarray(sample["depth_index"])
    bins, s = config.bins, config.stride
    overlay = depth_overlay(image, di, s, bins.num_bins, invalid)
    legend = []
    if invalid is not None and invalid.any():
        where = f"{_pct(100 * invalid.mean())} of the pixels"
        if sample.get("valid_cells") is not None:
            where += f", {int((~np.asarray(sample['valid_cells'], bool)).sum())} cells"
        legend.append(Key("hatch", HATCH_RGB, f"padding: {where}, never labelled"))
    text = (
        f"depth-index map: each {s} x {s} px cell holding LiDAR points is painted in the bin of its nearest "
        f"point ({int((di >= 0).sum())} of {di.size} cells); {bins.mode} bins, {bins.num_bins} over "
        f"{bins.depth_min:g} - {bins.depth_max:g} m"
    )
    return caption(np.concatenate([overlay, depth_colour_bar(image.shape[1], bins)], axis=0), text, legend)


def _depth_map_panel(image, depth: np.ndarray, config: LabelConfig, invalid, text: str, dot: int) -> np.ndarray:
    """A depth map (sparse or dense) over the darkened image, in the depth-index map's colours and bar."""
    overlay = depth_map_overlay(image, depth, config.bins, invalid, dot=dot)
    return caption(np.concatenate([overlay, depth_colour_bar(image.shape[1], config.bins)], axis=0), text, [])


def _voxel_panel(sample, config: LabelConfig, image_size, boxes_3d, labels, names, intro: str, counts: bool):
    """The bird's-eye view of the voxel grid with the boxes' footprints, the ego vehicle and the camera's field
    of view; the classes' counts in its legend when no image panel holds them (``counts``)."""
    h, w = image_size
    vo = np.asarray(sample["voxel_occupancy"])
    g = config.grid
    bev = bev_panel(
        vo, g, w, boxes_3d, labels, names, sample.get("K"), sample.get("cam_to_frame"), (h, w) if h else None,
    )  # fmt: skip
    frac = [100 * float((vo == v).mean()) for v in (1, 0, -1)]
    lo, hi, vs = g.origin, g.upper, g.size
    text = (
        intro + f"bird's-eye view of the voxel grid, {' x '.join(map(str, vo.shape))} voxels of "
        f"{' x '.join(f'{v:g}' for v in vs)} m over x {lo[0]:g} - {hi[0]:g} m, y {lo[1]:g} - {hi[1]:g} m: a "
        f"column is occupied if any of its voxels is, else free if any is. Voxels: occupied {_pct(frac[0])}, "
        f"free {_pct(frac[1])}, unknown {_pct(frac[2])}"
    )
    legend = [
        Key("square", OCCUPIED_RGB, "occupied"),
        Key("square", FREE_RGB, "free"),
        Key("square", UNKNOWN_RGB, "unknown"),
        Key("outline", EGO_RGB, "ego (car-sized, at the sample-frame origin)"),
        Key("dashline", CAMERA_FOV_RGB, "camera field of view"),
    ]
    # boxes: footprint and a line to the front; the counts are in the image's legend, if there is one
    legend += [
        Key("outline", class_colour(c), f"{c} {int((labels == k).sum())}" if counts else c) for k, c in enumerate(names)
    ]
    return caption(bev, text, legend)


def draw(
    sample_or_batch: Mapping[str, Any],
    config: Any = None,
    classes: Sequence[str] | None = None,
    *,
    title: str | None = None,
    columns: int | None = None,
) -> np.ndarray:
    """The picture of a sample or of a batch, as an RGB image.

    Parameters
    ----------
    sample_or_batch : a numpy sample (``OccDataset.load_numpy``), a torch sample (``OccDataset[i]``) or a
        collated batch (``OccDataset.collate``); see the module docstring.
    config : the ``OccDataset`` (its label config and classes) or a :class:`~occdata.labels.LabelConfig`.
    classes : the class names ``labels`` index (default: the dataset's, else "class k"); they choose the
        colours from :data:`occdata.viz.CLASS_COLOURS`.
    title : a word added to each figure's heading (e.g. "augmented").
    columns : a batch's figures per row (default: ceil(sqrt(B))).

    Returns
    -------
    (H, W, 3) uint8 RGB: one figure (:func:`sample_figure`), or a batch's figures in a grid, left to right.
    """
    if not isinstance(sample_or_batch, Mapping):
        raise TypeError(f"draw takes a sample or a batch (a dict), got {type(sample_or_batch).__name__}")
    if is_batch(sample_or_batch):
        samples = unbatch(sample_or_batch)
        if not samples:
            raise ValueError("the batch is empty")
        cfg, names = _resolve(config, classes, samples[0])
        figures = []
        for b, s in enumerate(samples):
            label = f"batch item {b + 1} of {len(samples)}" + (f", {title}" if title else "")
            figures.append(sample_figure(_with_voxel_grid(as_numpy_sample(s), cfg), cfg, names, label))
        return grid(figures, columns or math.ceil(math.sqrt(len(figures))))
    cfg, names = _resolve(config, classes, sample_or_batch)
    return sample_figure(_with_voxel_grid(as_numpy_sample(sample_or_batch), cfg), cfg, names, title)


def _with_voxel_grid(sample: dict, config: LabelConfig) -> dict:
    """The sample with ``voxel_occupancy`` expanded from ``voxel_occupancy_packed`` if it has only that."""
    if "voxel_occupancy" in sample or sample.get("voxel_occupancy_packed") is None:
        return sample
    import torch

    packed = torch.from_numpy(np.ascontiguousarray(sample["voxel_occupancy_packed"]))
    return {**sample, "voxel_occupancy": unpack_voxel_occupancy(packed, config.grid.shape).numpy()}


def save(
    path: str | os.PathLike,
    sample_or_batch: Mapping[str, Any],
    config: Any = None,
    classes: Sequence[str] | None = None,
    **kwargs: Any,
) -> Path:
    """Write :func:`draw` ``(sample_or_batch, config, classes, **kwargs)`` as a PNG file; returns its path."""
    path = Path(path)
    write_png(path, draw(sample_or_batch, config, classes, **kwargs))
    return path
