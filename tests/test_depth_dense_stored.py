"""Dense depth maps stored at conversion (``--depth-dense``) and carried by the transforms like the image: the
stored map is the completion the loader makes of an untransformed frame, to the bit; under a flip it is
mirrored, under a crop or resize each pixel takes the source pixel nearest to its preimage; a label set
without it is stored as before."""

from __future__ import annotations

import numpy as np
import pytest
from fixed_window import Window
from simulated_stores import simulated_waymo_store

from occdata.cli.main import main
from occdata.dataset import OccDataset
from occdata.labels import LabelConfig
from occdata.labels.depth_completion import complete_depth
from occdata.labels.stage import made_from, stored_labels
from occdata.store import Store
from occdata.transforms import Compose, RandomFlip, Resize

FIELDS = ("image", "depth_index", "depth_dense", "image_valid")


@pytest.fixture(scope="module")
def dense_store(kitti_root, tmp_path_factory):
    root = tmp_path_factory.mktemp("dense") / "store"
    assert main(["convert", "kitti", str(kitti_root), str(root), "--depth-dense", "--no-progress"]) == 0
    return root


def test_the_stored_map_is_the_loaders_completion_of_the_frame(dense_store, kitti_sample_store):
    stored = OccDataset(dense_store, "trainval", fields=FIELDS)
    made = OccDataset(kitti_sample_store, "trainval", fields=FIELDS)
    assert len(stored) == len(made) == 4
    for i in range(len(stored)):
        a, b = stored.load_numpy(i), made.load_numpy(i)
        assert a["frame_id"] == b["frame_id"]
        assert (a["depth_dense"] > 0).mean() > 0.3
        for key in FIELDS:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_a_waymo_store_keeps_each_cameras_completion_of_the_points_it_sees(tmp_path):
    # a moving simulated segment whose store keeps each point's capture time: the stored map is the completion
    # of the sparse map of the points where each camera's image shows them, as the loader makes it
    store = simulated_waymo_store(tmp_path, frames=2, cameras="FRONT,FRONT_LEFT", options=("--depth-dense",))
    ds = OccDataset(store, "val", fields=("depth_map", "depth_dense", "image_valid"))
    assert len(ds) == 4
    for i in range(len(ds)):
        s = ds.load_numpy(i)
        assert (s["depth_map"] > 0).sum() > 1000
        np.testing.assert_array_equal(s["depth_dense"], complete_depth(s["depth_map"], s["image_valid"]))


def test_a_flip_mirrors_the_stored_map(dense_store):
    plain = OccDataset(dense_store, "trainval", fields=FIELDS)
    flipped = OccDataset(dense_store, "trainval", fields=FIELDS, transforms=RandomFlip(p=1.0))
    for i in range(len(plain)):
        np.testing.assert_array_equal(
            flipped.load_numpy(i, epoch=0)["depth_dense"], plain[i]["depth_dense"].numpy()[:, ::-1]
        )


@pytest.mark.parametrize(
    ("transform", "flipped", "share"),
    [
        (Window((620.0, 250.0), 800.0), False, 0.9),  # zoom in
        (Window((500.0, 150.0), 1800.0), False, 0.9),  # zoom out: padding
        (Compose([RandomFlip(p=1.0), Window((700.0, 200.0), 1100.0)]), True, 0.9),
        (Resize((188, 621)), False, 0.4),  # about half the size: many preimages fall near a tie
    ],
    ids=["zoom-in", "zoom-out", "flip-then-crop", "resize"],
)
def test_a_crop_or_resize_takes_each_pixel_from_the_nearest_source_pixel(dense_store, transform, flipped, share):
    plain = OccDataset(dense_store, "trainval", fields=FIELDS)
    moved = OccDataset(dense_store, "trainval", fields=(*FIELDS, "depth_map"), transforms=transform)
    checked = total = 0
    for i in range(len(plain)):
        frame = plain.load_numpy(i)
        source, K = frame["depth_dense"], frame["K"].copy()
        h, w = source.shape
        if flipped:  # the mirrored map, seen by the mirrored camera (cx -> W - 1 - cx)
            source, K[0, 2] = source[:, ::-1], w - 1 - K[0, 2]
        s = moved.load_numpy(i, epoch=0)
        out, valid = s["depth_dense"], s["image_valid"]
        # the whole map, written plainly: each output pixel's preimage (A = K_out K_src^-1), the source pixel
        # nearest to it, 0 outside
        A = s["K"] @ np.linalg.inv(K)
        v, u = np.mgrid[: out.shape[0], : out.shape[1]]
        pre = np.linalg.solve(A, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]).astype(np.float64))
        x, y = pre[0].reshape(out.shape), pre[1].reshape(out.shape)
        xi, yi = np.floor(x + 0.5).astype(int), np.floor(y + 0.5).astype(int)
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        # away from a tie between two source pixels (OpenCV rounds its fixed-point coordinates there)
        clear = inside & (np.abs(x - np.round(x)) < 0.49) & (np.abs(y - np.round(y)) < 0.49) & valid
        expect = source[yi[clear], xi[clear]]
        np.testing.assert_array_equal(out[clear], expect)
        assert (out[~valid] == 0).all()
        assert (out[~inside] == 0).all()
        checked, total = checked + int(clear.sum()), total + int(valid.sum())
        # the sparse map is still made from the final camera: the two agree where both have a value
        both = (s["depth_map"] > 0) & (out > 0)
        assert np.median(np.abs(out[both] - s["depth_map"][both])) < 0.1
    assert checked > share * total > 0  # all but the pixels near a tie


def test_with_transforms_and_only_dense_depth_asked_the_points_are_not_read(dense_store, monkeypatch):
    import occdata.dataset as dataset

    calls = []
    real = dataset.read_sample

    def spy(*args, **kwargs):
        calls.append(kwargs["points"])
        return real(*args, **kwargs)

    monkeypatch.setattr(dataset, "read_sample", spy)
    ds = OccDataset(dense_store, "trainval", fields=("image", "depth_dense"), transforms=RandomFlip(p=1.0))
    assert ds.load_numpy(0, epoch=0)["depth_dense"].shape == (370, 1224)
    # the stored depth index is re-made after a flip, so asking for it reads the points again
    ds = OccDataset(dense_store, "trainval", fields=("depth_index", "depth_dense"), transforms=RandomFlip(p=1.0))
    ds.load_numpy(0, epoch=0)
    # each construction reads the first frame once too, as its samples will (OccDataset._load_kernels)
    assert calls == [False, False, True, True]


def test_a_label_set_without_dense_maps_is_stored_as_before():
    plain = LabelConfig.paper_default("kitti")
    dense = LabelConfig(plain.grid, plain.bins, plain.stride, plain.ray_origin, depth_dense=True)
    assert "depth_dense" not in plain.to_dict() and plain.key == LabelConfig.from_dict(plain.to_dict()).key
    assert dense.key != plain.key and LabelConfig.from_dict(dense.to_dict()) == dense
    assert stored_labels(plain) == ("depth_index", "voxel_occupancy")
    assert stored_labels(dense) == ("depth_index", "voxel_occupancy", "depth_dense")
    assert made_from(["depth_dense"], stored_labels(plain)) == ()
    assert made_from(["depth_dense", "depth_index"], stored_labels(dense)) == ("depth_index", "depth_dense")
    with pytest.raises(ValueError, match="depth_dense must be True or False"):
        LabelConfig(depth_dense="yes")


def test_occdata_labels_adds_a_set_with_dense_maps_that_verifies(kitti_sample_store, tmp_path, capsys):
    import shutil

    root = tmp_path / "store"
    shutil.copytree(kitti_sample_store, root)
    assert main(["labels", str(root), "--depth-dense", "--no-progress"]) == 0
    assert "label set 'dense' added" in capsys.readouterr().out
    store = Store(root)
    assert store.label_sets["dense"].depth_dense and not store.label_sets["default"].depth_dense
    assert main(["verify", str(root)]) == 0
    made = OccDataset(root, "trainval", fields=("depth_dense",))
    stored = OccDataset(root, "trainval", fields=("depth_dense",), label_set="dense")
    for i in range(len(made)):
        np.testing.assert_array_equal(stored.load_numpy(i)["depth_dense"], made.load_numpy(i)["depth_dense"])
