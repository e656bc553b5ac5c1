"""occdata.viz, ``occdata show`` and ``occdata demo`` on a store converted from the real KITTI sample.

The pictures are checked where a reader looks: a box's class colour at its projected edges, the bird's-eye
view filling its panel with the ego vehicle where the sample-frame origin maps, DontCare grey, 2D boxes as
corner marks, padding hatched, the colour bar's ticks at their depths' bins, and the CLI's classes.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from occdata.cli.main import build_parser, main
from occdata.converters.kitti.convert import convert_kitti
from occdata.dataset import DEFAULT_CLASSES, OccDataset
from occdata.geometry import box_corners, invert, project, transform_points
from occdata.labels import DepthBins
from occdata.transforms import Compose, RandomCropScale, RandomFlip, Resize
from occdata.viz import (
    CLASS_COLOURS,
    DONTCARE_RGB,
    DRAWN_FIELDS,
    bev_panel,
    bev_view,
    depth_bin_colours,
    depth_colour_bar,
    depth_overlay,
    draw,
    draw_boxes,
    grid,
    save,
)
from occdata.viz.colours import BACKGROUND_RGB, EGO_RGB, TEXT_RGB
from occdata.viz.image import HATCH_RGB, depth_ticks
from occdata.viz.text import hatch

ALL_KITTI = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")
FIELDS = DRAWN_FIELDS  # what `occdata show` and the demo draw


@pytest.fixture(scope="module")
def store_root(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("viz") / "kitti_store"
    convert_kitti(kitti_root, root, workers=1, progress=False)
    return root


@pytest.fixture(scope="module")
def plain(store_root) -> OccDataset:
    return OccDataset(store_root, split="trainval", fields=FIELDS)


@pytest.fixture(scope="module")
def augmented(store_root) -> OccDataset:
    aug = Compose([RandomFlip(p=1.0), RandomCropScale(p=1.0, out_size=(384, 1280))])
    return OccDataset(store_root, split="trainval", fields=FIELDS, transforms=aug, seed=1)


def _position(ds: OccDataset, frame_id: str) -> int:
    ids = [ds.store.frame_id(int(i)) for i in ds.indices]
    return ids.index(frame_id)


def _read_png(path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"{path} is not a readable PNG"
    return bgr[..., ::-1]


def _count(image: np.ndarray, rgb) -> int:
    return int(np.all(image == np.asarray(rgb, np.uint8), axis=-1).sum())


def _near(image: np.ndarray, x: float, y: float, rgb, radius: int = 1, tol: int = 12) -> bool:
    """True if a pixel within ``radius`` of (x, y) has colour ``rgb`` (to ``tol`` per channel)."""
    r, c = int(round(y)), int(round(x))
    win = image[max(0, r - radius) : r + radius + 1, max(0, c - radius) : c + radius + 1].astype(int)
    return bool(np.any(np.all(np.abs(win - np.asarray(rgb)) <= tol, axis=-1)))


# --- one call for the three forms of a sample ---------------------------------------------------------------


def test_import_does_not_import_torch():
    code = "import sys, occdata.viz; sys.exit(1 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.parametrize("frame", ["000000", "000001", "000003", "000006"])
def test_numpy_and_torch_sample_give_the_same_picture(plain, frame):
    i = _position(plain, frame)
    numpy_sample = plain.load_numpy(i)
    torch_sample = plain[i]
    assert type(torch_sample["image"]).__module__.startswith("torch")
    from_numpy = draw(numpy_sample, plain)
    np.testing.assert_array_equal(draw(torch_sample, plain), from_numpy)
    # a LabelConfig and explicit class names do the same as the dataset; a numpy sample carries its config
    np.testing.assert_array_equal(draw(torch_sample, plain.label_config, classes=plain.classes), from_numpy)
    with pytest.raises(TypeError, match="label set's configuration"):  # a sample does not carry its label set
        draw(numpy_sample, None, classes=plain.classes)
    assert from_numpy.dtype == np.uint8 and from_numpy.ndim == 3
    assert from_numpy.shape[1] == numpy_sample["image"].shape[1]


def test_batch_is_its_samples_side_by_side(store_root):
    # one size for both images (a resize keeps every object); frames with 1 and 4 objects, 0 and 2 DontCare
    # regions, so the per-object fields and the ignore regions are both padded
    ds = OccDataset(store_root, split="trainval", fields=FIELDS, transforms=Resize(out_size=(384, 1280)))
    samples = [ds[_position(ds, "000000")], ds[_position(ds, "000006")]]
    batch = OccDataset.collate(samples)
    assert batch["num_objects"].tolist() == [1, 4] and batch["num_ignore"].tolist() == [0, 2]
    figure = draw(batch, ds)
    parts = [draw(s, ds, title=f"batch item {k + 1} of 2") for k, s in enumerate(samples)]
    np.testing.assert_array_equal(figure, grid(parts, columns=2))
    np.testing.assert_array_equal(draw(batch, ds, columns=1), grid(parts, columns=1))
    assert figure.shape[1] > 2 * 1280  # side by side
    # a numpy batch (the collated tensors as arrays) is the same picture
    as_numpy = {k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in batch.items()}
    np.testing.assert_array_equal(draw(as_numpy, ds), figure)


def test_save_writes_the_picture(plain, tmp_path):
    sample = plain[0]
    path = save(tmp_path / "f.png", sample, plain, title="stored")
    np.testing.assert_array_equal(_read_png(path), draw(sample, plain, title="stored"))


def test_draw_refuses_without_a_config(plain):
    with pytest.raises(TypeError, match="label_config"):
        draw(plain[0])


# --- what the image panel shows ------------------------------------------------------------------------------


def _projected_edge_midpoints(sample: dict, k: int) -> np.ndarray:
    """(12, 2) pixel midpoints of box k's edges, with the sample's own camera."""
    corners = box_corners(np.asarray(sample["boxes_3d"], np.float64)[k : k + 1])[0]
    cam = transform_points(invert(np.asarray(sample["cam_to_frame"], np.float64)), corners)
    uv, _ = project(cam, np.asarray(sample["K"], np.float64))
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([(uv[a] + uv[b]) / 2 for a, b in edges])


@pytest.mark.parametrize("dataset", ["plain", "augmented"])
def test_a_3d_box_is_drawn_in_its_class_colour(request, dataset):
    ds = request.getfixturevalue(dataset)
    sample = ds.load_numpy(_position(ds, "000006"))  # four cars
    assert len(sample["labels"]) >= 2 and set(sample["labels"].tolist()) == {0}
    figure = draw(sample, ds)
    h, w = sample["image"].shape[:2]
    offset = _image_offset(figure, sample, ds.classes)
    panel = figure[offset : offset + h]
    car = CLASS_COLOURS["Car"]
    for k in range(len(sample["labels"])):
        mids = _projected_edge_midpoints(sample, k)
        inside = [(x, y) for x, y in mids if 2 <= x < w - 2 and 2 <= y < h - 2]
        assert inside, f"box {k} has no edge inside the image"
        hits = sum(_near(panel, x, y, car, radius=1, tol=20) for x, y in inside)
        assert hits >= 0.75 * len(inside), (k, hits, len(inside))
    # the colour follows the class name, not the index: call the same objects "Pedestrian" and they turn blue
    blue = draw(sample, ds.label_config, classes=("Pedestrian",))
    panel = blue[offset : offset + h]
    mids = _projected_edge_midpoints(sample, 0)
    inside = [(x, y) for x, y in mids if 2 <= x < w - 2 and 2 <= y < h - 2]
    assert all(not _near(panel, x, y, car, radius=0, tol=3) for x, y in inside)
    assert sum(_near(panel, x, y, CLASS_COLOURS["Pedestrian"], tol=20) for x, y in inside) >= 0.75 * len(inside)


def _image_offset(figure: np.ndarray, sample: dict, classes) -> int:
    """The row where the image panel starts under its caption: where the figure holds ``draw_boxes``' output
    (hatched where the sample has padding)."""
    panel = draw_boxes(sample["image"], sample["K"], sample["cam_to_frame"], sample["boxes_3d"], sample["boxes_2d"],
                       sample["labels"], sample["ignore_boxes_2d"], classes)  # fmt: skip
    hatch(panel, ~sample["image_valid"], HATCH_RGB)
    h = panel.shape[0]
    for r in range(0, 200):
        if np.array_equal(figure[r : r + h], panel):
            return r
    raise AssertionError("the image panel was not found in the figure")


def test_dontcare_is_grey_and_2d_boxes_are_corner_marks(plain):
    sample = plain.load_numpy(_position(plain, "000003"))  # a DontCare region 5..214 x 230..368
    image = sample["image"]
    ignore = sample["ignore_boxes_2d"]
    big = ignore[np.argmax((ignore[:, 2] - ignore[:, 0]) * (ignore[:, 3] - ignore[:, 1]))]
    out = draw_boxes(image, sample["K"], sample["cam_to_frame"], np.zeros((0, 7)), None, None, ignore)
    x1, y1, x2, y2 = (int(round(v)) for v in big)
    inner = (slice(y1 + 4, y2 - 4), slice(x1 + 4, x2 - 4))
    expected = image[inner].astype(float) * 0.55 + np.asarray(DONTCARE_RGB) * 0.45
    assert np.abs(out[inner].astype(float) - expected).max() <= 1.0  # the photo, veiled in grey
    # 2D boxes alone: their corners carry the class colour, the middles of their sides do not
    box = sample["boxes_2d"][:1]
    out = draw_boxes(image, sample["K"], sample["cam_to_frame"], np.zeros((0, 7)), box, np.array([0]), None,
                     ("Car",), tags=False)  # fmt: skip
    x1, y1, x2, y2 = box[0]
    car = CLASS_COLOURS["Car"]
    for x, y in ((x1, y1), (x2, y1), (x2, y2), (x1, y2)):
        assert _near(out, x, y, car, radius=1, tol=20)
    for x, y in (((x1 + x2) / 2, y1), ((x1 + x2) / 2, y2), (x1, (y1 + y2) / 2), (x2, (y1 + y2) / 2)):
        assert not _near(out, x, y, car, radius=2, tol=60)
        np.testing.assert_array_equal(out[int(round(y)), int(round(x))], image[int(round(y)), int(round(x))])


def test_padding_is_hatched_in_the_depth_panel(store_root):
    # a taller output than the image's aspect: rows of black padding above and below the source image
    ds = OccDataset(store_root, split="trainval", fields=FIELDS, transforms=Resize(out_size=(600, 1280)))
    sample = ds.load_numpy(_position(ds, "000003"))
    invalid = ~sample["image_valid"]
    assert invalid.any() and not invalid.all()
    assert np.all(sample["depth_index"][~sample["valid_cells"]] == -1)
    c = ds.label_config
    args = (sample["image"], sample["depth_index"], c.stride, c.bins.num_bins)
    hatched, plain_overlay = depth_overlay(*args, invalid), depth_overlay(*args)
    changed = np.any(hatched != plain_overlay, axis=-1)
    assert not changed[~invalid].any()  # the source image's pixels are untouched
    assert changed[invalid].mean() > 0.15  # 2 px lines every 9 px
    # the figure holds the hatched overlay; without the masks it holds the plain one
    h = hatched.shape[0]

    def holds(figure, panel):
        return any(np.array_equal(figure[r : r + h], panel) for r in range(h, figure.shape[0] - h))

    assert holds(draw(sample, ds), hatched)
    without = {k: v for k, v in sample.items() if k not in ("image_valid", "valid_cells")}
    assert holds(draw(without, ds), plain_overlay)
    # valid_cells alone (at the feature stride) hatch the cells with no valid pixel
    cells_only = {k: v for k, v in sample.items() if k != "image_valid"}
    cell_invalid = ~np.repeat(np.repeat(sample["valid_cells"], c.stride, 0), c.stride, 1)[:h, : hatched.shape[1]]
    assert holds(draw(cells_only, ds), depth_overlay(*args, cell_invalid))


# --- the depth colour bar ------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["LID", "UD", "SID"])
def test_colour_bar_ticks_sit_at_their_depths_bins(mode):
    bins = DepthBins(mode, 80, 2.0, 46.8)
    width = 1242
    bar = depth_colour_bar(width, bins)
    ticks = depth_ticks(bins, width)
    depths = [d for d, _ in ticks]
    assert depths[0] == 2.0 and depths[-1] == 46.8 and len(ticks) >= 5
    table = depth_bin_colours(80)
    for d, x in ticks:
        assert np.array_equal(bar[6, x], np.asarray(TEXT_RGB, np.uint8)), (d, x)  # the tick mark, above the bar
        if bins.depth_min < d < bins.depth_max:
            k = int(bins.index(np.array([d]))[0])
            # the bar beside the tick: the bin of that depth, or its neighbour within the pixel's rounding
            beside = [tuple(bar[16, x + s]) for s in (-2, 2)]
            near = {tuple(table[j]) for j in (k - 1, k, k + 1) if 0 <= j < 80}
            assert set(beside) <= near, (d, beside)
    if mode == "LID":  # non-uniform: 2 -> 10 m takes more of the bar than 10 -> 46.8 m would in UD
        x = dict(ticks)
        assert (x[10] - x[2.0]) > 0.35 * (x[46.8] - x[2.0])


# --- the bird's-eye view ----------------------------------------------------------------------------------


def test_bev_fills_its_panel_and_shows_the_ego_at_the_origin(plain):
    sample = plain.load_numpy(_position(plain, "000003"))
    g = plain.label_config.grid
    width = sample["image"].shape[1]
    panel = bev_panel(sample["voxel_occupancy"], g, width, sample["boxes_3d"], sample["labels"], plain.classes,
                      sample["K"], sample["cam_to_frame"], sample["image"].shape[:2])  # fmt: skip
    figure = draw(sample, plain)
    # the panel is the figure's last part, as wide as the image
    np.testing.assert_array_equal(figure[-panel.shape[0] :], panel)
    view = bev_view(g, width)
    assert view.plot_width >= 0.9 * width
    background = np.all(panel == np.asarray(BACKGROUND_RGB, np.uint8), axis=-1)
    plot = background[view.top : view.top + view.plot_height]
    empty_columns = np.all(plot, axis=0)
    assert empty_columns.mean() < 0.1  # the margins only: no empty right part
    assert not empty_columns[view.left : view.left + view.plot_width].any()
    # the whole grid is shown: its near and far edges and its left and right edges map inside the plot
    for x, y in ((g.origin[0], g.origin[1]), (g.upper[0], g.upper[1])):
        c, r = view.pixel(x, y)
        assert view.left - 1 <= c <= view.left + view.plot_width and view.top - 1 <= r <= view.top + view.plot_height
    # the ego: its origin dot where (0, 0) maps, the grid's near edge (x = 2 m) above it, forward up
    c0, r0 = view.pixel(0.0, 0.0)
    assert np.array_equal(panel[int(round(float(r0))), int(round(float(c0)))], np.asarray(EGO_RGB, np.uint8))
    _, r_near = view.pixel(g.origin[0], 0.0)
    assert r_near < r0
    outline = view.pixel(np.array([0.0, 2.3]), np.array([0.9, 0.0]))  # a side and the front of the car
    assert _near(panel, outline[0][0], float(view.pixel(0.0, 0.0)[1]), EGO_RGB, radius=1, tol=30)
    assert _near(panel, float(view.pixel(0.0, 0.0)[0]), outline[1][1], EGO_RGB, radius=1, tol=30)


def test_bev_puts_boxes_forward_up_and_left_left(plain):
    sample = plain.load_numpy(0)
    g = plain.label_config.grid
    boxes = np.array([[30.0, 15.0, -1.0, 4.0, 1.8, 1.5, 0.0], [10.0, -20.0, -1.0, 4.0, 1.8, 1.5, 0.0]])
    panel = bev_panel(sample["voxel_occupancy"], g, 1242, boxes, np.array([0, 2]), ("Car", "Pedestrian", "Cyclist"))
    view = bev_view(g, 1242)
    for (x, y), name in (((30.0, 15.0), "Car"), ((10.0, -20.0), "Cyclist")):
        c, r = view.pixel(x + 2.0, y + 0.9)  # the front-left corner
        assert _near(panel, float(c), float(r), CLASS_COLOURS[name], radius=2, tol=25), name
    c_car, r_car = view.pixel(30.0, 15.0)
    c_cyc, r_cyc = view.pixel(10.0, -20.0)
    assert r_car < r_cyc  # further forward: higher up
    assert c_car < c_cyc  # further left: further left


# --- one colour table ----------------------------------------------------------------------------------------


def test_class_colour_table():
    for name in ALL_KITTI + ("Vehicle", "Sign"):
        assert name in CLASS_COLOURS
    assert CLASS_COLOURS["Vehicle"] == CLASS_COLOURS["Car"]
    kitti = [CLASS_COLOURS[c] for c in ALL_KITTI]
    assert len(set(kitti)) == len(kitti)  # every KITTI class its own colour
    assert DONTCARE_RGB not in kitti


# --- the CLI -----------------------------------------------------------------------------------------------


def test_show_draws_the_default_classes_and_all_with_the_flag(store_root, tmp_path, capsys):
    default_png, all_png = tmp_path / "default.png", tmp_path / "all.png"
    assert main(["show", str(store_root), "000001", str(default_png), "--split", "val"]) == 0
    assert main(["show", str(store_root), "000001", str(all_png), "--split", "val", "--all-classes"]) == 0
    out = capsys.readouterr().out
    assert f"classes {', '.join(DEFAULT_CLASSES['kitti'])}\n" in out
    assert f"classes {', '.join(DEFAULT_CLASSES['kitti'])}, Truck\n" in out
    default, every = _read_png(default_png), _read_png(all_png)
    # frame 000001 holds a Car, a Cyclist and a Truck: the Truck is drawn only with --all-classes
    truck, car, cyclist = CLASS_COLOURS["Truck"], CLASS_COLOURS["Car"], CLASS_COLOURS["Cyclist"]
    assert _count(default, truck) == 0
    assert _count(every, truck) > 100
    for rgb in (car, cyclist):
        assert _count(default, rgb) > 100 and _count(every, rgb) > 100
    # the same picture as drawing the dataset's sample
    ds = OccDataset(store_root, split="val", fields=FIELDS)
    np.testing.assert_array_equal(default, draw(ds.load_numpy(_position(ds, "000001")), ds, title="val"))


def test_show_help_says_which_classes():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    text = " ".join(sub.choices["show"].format_help().split())
    assert "--all-classes" in text
    for name in DEFAULT_CLASSES["kitti"] + DEFAULT_CLASSES["waymo"]:
        assert name in text
    assert "default" in text


def test_demo_draws_every_converted_frame(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", str(out), "--epochs", "1"]) == 0
    printed = capsys.readouterr().out
    names = sorted(p.name for p in out.glob("*.png"))
    frames = [("train", "000000"), ("train", "000003"), ("val", "000001"), ("val", "000006"), ("test", "000000")]
    expected = sorted([f"{s}_{f}_{k}.png" for s, f in frames for k in ("stored", "augmented")] + ["batch.png"])
    assert names == expected
    assert "samples/s steady state (num_workers=0, batch 2, fields " in printed
    assert "start-up" in printed and "excluded" in printed
    # the testing frame, as stored: the same picture as drawing it from the store (no labels: no boxes)
    ds = OccDataset(out / "store", split="test", fields=FIELDS)
    assert len(ds) == 1 and len(ds[0]["labels"]) == 0
    stored = _read_png(out / "test_000000_stored.png")
    np.testing.assert_array_equal(stored, draw(ds[0], ds, title="test, stored"))
    assert _read_png(out / "test_000000_augmented.png").shape[1] == 1280


def test_pr_curve_shows_the_sampled_precision_the_ap_averages():
    from occdata.viz.pr_curves import CURVE_RGB, pr_curve_figure

    # two boxes found perfectly with equal scores: the measured curve is one point, (1, 1); AP_R40 = 2.5 is the
    # mean of 40 samples, the first 1 and the rest 0
    recall = precision = np.array([[1.0, 1.0]])
    positions = np.arange(1, 41) / 40
    samples = np.array([[1.0] + [0.0] * 39])
    h, w = 420, 560
    plain = pr_curve_figure(recall, precision, ["easy: AP_R40 2.50"], "Car 3d")
    sampled = pr_curve_figure(recall, precision, ["easy: AP_R40 2.50"], "Car 3d", (h, w), positions, samples)

    def curve_pixels(picture: np.ndarray) -> np.ndarray:
        near = np.abs(picture.astype(int) - np.array(CURVE_RGB[0])).sum(axis=-1) < 60
        near[:, :90] = False  # the legend's colour line, under the axis at the left
        return near

    ys, xs = np.nonzero(curve_pixels(plain))
    assert xs.min() > 0.85 * w and ys.max() < 0.25 * h  # only the point at the top right
    ys, xs = np.nonzero(curve_pixels(sampled))
    assert xs.min() < 0.2 * w and xs.max() > 0.9 * w  # the samples span the recall axis
    columns = np.unique(xs[ys > 0.6 * h])  # the 39 zeros, low in the panel
    assert len(columns) > 0.6 * w
    high = np.unique(xs[ys < 0.25 * h])  # precision 1: the first sample (recall <= 1/40) and the measured point
    assert np.all((high < 0.2 * w) | (high > 0.85 * w))
    with pytest.raises(ValueError, match="sample_precision must be"):
        pr_curve_figure(recall, precision, [""], "", (h, w), positions, samples[:, :5])


def test_demo_batch_picture_hatches_the_padding_the_loader_batch_holds(tmp_path, capsys):
    """The README: batch.png shows zoom-out padding hatched. The demo's loader loads valid_cells, so the
    picture of its last batch (seed 0: one sample zoomed out) is the batch's own picture, hatch included."""
    import torch

    from occdata.cli.demo import LOADER_FIELDS
    from occdata.dataset import EpochSampler

    out = tmp_path / "demo"
    assert main(["demo", str(out), "--epochs", "1", "--seed", "0"]) == 0
    printed = capsys.readouterr().out
    # the last batch again: the same dataset, sampler and epoch (augmentations drawn from (seed, epoch, frame))
    aug = Compose([RandomFlip(p=0.5), RandomCropScale(p=0.5, out_size=(384, 1280))])
    ds = OccDataset(out / "store", split="trainval", transforms=aug, seed=0, fields=LOADER_FIELDS)
    sampler = EpochSampler(ds, shuffle=True, seed=0)
    sampler.set_epoch(1)
    loader = torch.utils.data.DataLoader(ds, batch_size=2, sampler=sampler, collate_fn=OccDataset.collate)
    *_, batch = loader
    padded = int((~batch["valid_cells"]).sum())
    assert padded > 0  # seed 0's last batch holds a zoom-out crop
    assert f"(zoom-out padding hatched: {padded} feature cells)" in printed
    picture = _read_png(out / "batch.png")
    np.testing.assert_array_equal(picture, draw(batch, ds, title="last loader batch"))
    # hatch lines over black padding: 2 of every 9 diagonals, in the image and the depth panel; without the
    # mask the padding would be plain black
    on_black = tuple(int(0.8 * c) for c in HATCH_RGB)
    plain = draw({k: v for k, v in batch.items() if k != "valid_cells"}, ds, title="last loader batch")
    hatched, bare = (int(np.all(p == on_black, axis=-1).sum()) for p in (picture, plain))
    assert hatched > 0.5 * 2 * padded * 16 * 2 / 9 and bare < 0.01 * hatched


def test_the_depth_map_panel_paints_each_point_in_its_depths_colour(plain):
    from occdata.viz import depth_bin_colours, depth_map_overlay

    s = plain.load_numpy(_position(plain, "000003"))
    dm = s["depth_map"]
    bins = plain.label_config.bins
    out = depth_map_overlay(s["image"], dm, bins)
    table = depth_bin_colours(bins.num_bins)
    # a pixel whose 3 x 3 neighbourhood holds one point only: its colour is that point's depth's
    rows, cols = np.nonzero(dm > 0)
    lonely = [(r, c) for r, c in zip(rows, cols, strict=True) if 0 < r < dm.shape[0] - 1 and 0 < c < dm.shape[1] - 1
              and (dm[r - 1 : r + 2, c - 1 : c + 2] > 0).sum() == 1]  # fmt: skip
    assert len(lonely) > 100
    for r, c in lonely[:200]:
        k = int(np.clip(np.floor(bins.continuous_index(np.array([float(dm[r, c])]))[0]), 0, bins.num_bins - 1))
        np.testing.assert_array_equal(out[r, c], table[k])
    # far from every point, the image darkened
    near = cv2.dilate((dm > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert (out[~near] <= s["image"][~near]).all() and (out[~near] < s["image"][~near]).any()
    # the figure holds the panel when the sample holds the map
    without = {k: v for k, v in s.items() if k != "depth_map"}
    assert draw(s, plain).shape[0] > draw(without, plain).shape[0] + dm.shape[0]
