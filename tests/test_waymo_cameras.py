"""``occdata convert waymo --cameras``: each camera's image a sample of its own (issue 14).

Simulated frames (``occdata.synth.waymo``) carry the FRONT and FRONT_LEFT cameras. A store of both holds, per
frame, one sample per camera; its FRONT samples are the FRONT-only store's (only the id and the camera column
differ), and each FRONT_LEFT sample has that camera's own K, sample frame, labels and boxes.
"""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

from occdata.cli.labels import frame_labels
from occdata.cli.main import main
from occdata.dataset import OccDataset
from occdata.errors import OccDataError
from occdata.store import Store
from occdata.synth import waymo as ws

SEGMENT = "9100000000000000001_000_000_020_000"
T0 = 1_553_735_853_462_203


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cameras")
    sims = [
        ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=SEGMENT, timestamp_micros=T0 + 100_000 * k)
        for k in range(2)
    ]
    (tmp / "root" / "validation").mkdir(parents=True)
    ws.write_v1(tmp / "root" / "validation" / f"segment-{SEGMENT}_with_camera_labels.tfrecord", sims)
    both, front = tmp / "both", tmp / "front"
    args = ["convert", "waymo", str(tmp / "root"), "--points", "all", "--no-progress"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main([*args[:3], str(both), *args[3:], "--cameras", "FRONT,FRONT_LEFT"]) == 0
        assert main([*args[:3], str(front), *args[3:]]) == 0
    both_line, front_line = out.getvalue().splitlines()
    # a store of several cameras counts samples (camera images), a FRONT-only store frames
    assert "4 samples written" in both_line and "samples/s" in both_line, both_line
    assert "2 frames written" in front_line, front_line
    return Store(both), Store(front), sims


def test_one_sample_per_camera_with_its_own_id(stores):
    both, front, sims = stores
    assert len(both) == 2 * len(front) == 4
    ids = [both.frame_id(i) for i in range(len(both))]
    want = [f"{SEGMENT}/{T0 + 100_000 * k}/{cam}" for k in range(2) for cam in ("FRONT", "FRONT_LEFT")]
    assert ids == want
    assert [front.frame_id(i) for i in range(len(front))] == [f"{SEGMENT}/{T0 + 100_000 * k}" for k in range(2)]
    assert both.column("camera").tolist() == ["FRONT", "FRONT_LEFT"] * 2
    assert both.manifest["extra"]["cameras"] == ["FRONT", "FRONT_LEFT"]


def test_front_samples_are_the_front_only_stores(stores):
    both, front, _ = stores
    for k in range(len(front)):
        i = 2 * k  # FRONT comes first, in Waymo's camera order
        for name in front.arrays:
            assert np.array_equal(both.read(i, name), front.read(k, name), equal_nan=True), name
        for col in ("K", "cam_to_frame", "lidar_to_frame"):
            assert np.array_equal(both.matrix(col, i), front.matrix(col, k))
        a, b = both.objects_of(i), front.objects_of(k)
        assert np.array_equal(a["box_3d"], b["box_3d"]) and np.array_equal(a["box_2d"], b["box_2d"])


def test_each_camera_has_its_own_camera_labels_and_boxes(stores):
    both, _, sims = stores
    config = both.label_sets[both.default_label_set]
    for i in range(len(both)):
        # the labels are those made again from the stored points with this sample's own camera
        made = frame_labels(both, i, config)
        assert np.array_equal(made["depth_index"], both.label(i, "depth_index"))
        assert (both.label(i, "depth_index") >= 0).sum() > 50
        H, W = both.image_size(i)
        b2d = np.asarray(both.objects_of(i)["box_2d"])
        assert np.all((b2d[:, 0] >= -0.5) & (b2d[:, 2] <= W - 0.5) & (b2d[:, 1] >= -0.5) & (b2d[:, 3] <= H - 0.5))
    # FRONT and FRONT_LEFT look different ways: other K, other sample frame, other labels
    assert not np.array_equal(both.matrix("cam_to_frame", 0), both.matrix("cam_to_frame", 1))
    assert not np.array_equal(both.label(0, "depth_index"), both.label(1, "depth_index"))
    intr = np.asarray(ws.FRONT_LEFT_INTRINSIC)
    assert both.matrix("K", 1)[0, 0] == pytest.approx(intr[0] * 0.5, rel=0.05)  # --image-scale 0.5


def test_the_dataset_selects_cameras_and_info_lists_them(stores, capsys):
    both, front, _ = stores
    ds = OccDataset(both.root, split="val", cameras=("FRONT_LEFT",))
    assert len(ds) == 2 and all(s.endswith("/FRONT_LEFT") for s in (ds[i]["frame_id"] for i in range(len(ds))))
    assert len(OccDataset(both.root, split="val")) == 4
    assert len(OccDataset(front.root, split="val", cameras=("FRONT",))) == 2  # a store of FRONT only
    with pytest.raises(OccDataError, match="no camera 'SIDE_LEFT'.*holds FRONT, FRONT_LEFT"):
        OccDataset(both.root, split="val", cameras=("SIDE_LEFT",))
    assert main(["info", str(both.root)]) == 0
    assert "cameras    FRONT 2, FRONT_LEFT 2" in capsys.readouterr().out


def test_unknown_cameras_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["convert", "waymo", str(tmp_path), str(tmp_path / "s"), "--cameras", "FRONT,REAR"])
    assert e.value.code == 2
    assert "unknown camera REAR: give all, or a comma-separated list of FRONT, FRONT_LEFT" in capsys.readouterr().err


def test_evaluation_per_camera_sample(stores, tmp_path):
    """Ground truth given back as predictions scores 1 (Waymo mAP and LET) on a store of two cameras, and the
    predictions survive the official Objects file, each object under its camera."""
    from occdata.eval.evaluator import Evaluator
    from occdata.eval.waymo_files import read_waymo_objects

    both, _, _ = stores
    ds = OccDataset(both.root, split="val")
    for metric in ("waymo", "waymo-let"):
        ev = Evaluator(ds, metric=metric)
        assert len(ev.frame_ids) == 4
        for i in range(len(ds)):
            s = ds[(0, i)]
            ev.add(s["frame_id"], s["boxes_3d"], np.ones(len(s["labels"])), s["labels"])
        result = ev.compute()
        level = result["LEVEL_2"]["VEHICLE"]
        assert level.get("AP", level.get("LET-AP")) == pytest.approx(1.0)
    ev.write_waymo_objects(tmp_path / "pred.bin")
    cameras = {int(c) for p in read_waymo_objects(tmp_path / "pred.bin").values() for c in p["camera_name"]}
    assert cameras == {1, 2}
    read = Evaluator(both.root, split="val")
    read.add_waymo_objects(tmp_path / "pred.bin")
    assert not read.unmatched and read.other_camera == 0
    for f in ev.frame_ids:
        np.testing.assert_array_equal(read.predictions[f]["boxes"], ev.predictions[f]["boxes"])
