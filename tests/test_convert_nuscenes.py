"""``occdata convert nuscenes`` on a set written in nuScenes' official layout from a simulated drive whose truth is
known (``occdata synth nuscenes``): the points, boxes and labels of every camera sample against that truth and
against the poses read here from the JSON tables with a quaternion formula of the test's own."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from reference_labels import affine_terms, compose_terms, rigid_inverse_terms

from occdata.cli.main import main
from occdata.converters.nuscenes.scene_splits import mini_scenes_interleaved
from occdata.dataset import OccDataset
from occdata.geometry import box_corners, transform_points
from occdata.labels import depth_index_map
from occdata.store import Store
from occdata.synth.nuscenes import load_truth, write_synthetic_nuscenes


def pose(record: dict) -> np.ndarray:
    """A record's 4 x 4 pose, the rotation from the quaternion by the axis-angle formula (not the library's)."""
    w, x, y, z = record["rotation"]
    n = math.sqrt(x * x + y * y + z * z)
    angle = 2 * math.atan2(n, w)
    axis = np.array([x, y, z]) / n if n else np.array([1.0, 0, 0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    T[:3, 3] = record["translation"]
    return T


@pytest.fixture(scope="module")
def nuscenes_set(tmp_path_factory):
    """Two simulated scenes of 3 key frames (mini_train, mini_val) and their stores: the default (each sample its
    camera window's points), every point, and every point with two sweeps."""
    tmp = tmp_path_factory.mktemp("nuscenes")
    write_synthetic_nuscenes(tmp / "root", mini_scenes_interleaved()[:2], samples=3, seed=5)
    stores = (
        ("store", []),
        ("all", ["--points", "all"]),
        ("sweeps", ["--sweeps", "2", "--cameras", "CAM_FRONT", "CAM_BACK", "--points", "all"]),
    )
    for name, extra in stores:
        args = ["convert", "nuscenes", str(tmp / "root"), str(tmp / name), "--version", "v1.0-mini", "--no-progress"]
        assert main([*args, *extra]) == 0
    tables = {}
    for table in ("sample_data", "calibrated_sensor", "ego_pose", "sample_annotation", "scene"):
        tables[table] = {r["token"]: r for r in json.loads((tmp / "root" / "v1.0-mini" / f"{table}.json").read_text())}
    return tmp / "root", Store(tmp / "store"), Store(tmp / "sweeps"), tables, Store(tmp / "all")


def global_to_camera(tables: dict, cam_token: str) -> np.ndarray:
    """Written out term by term (no BLAS or LAPACK): the exact comparisons made with it hold alike everywhere."""
    sd = tables["sample_data"][cam_token]
    ego = pose(tables["ego_pose"][sd["ego_pose_token"]])
    cam = pose(tables["calibrated_sensor"][sd["calibrated_sensor_token"]])
    return rigid_inverse_terms(compose_terms(ego, cam))


def truth_of(root: Path, store: Store, i: int) -> dict:
    return load_truth(root, str(store.column("sequence")[i]))


def test_every_camera_of_every_key_frame_is_a_sample(nuscenes_set):
    _, store, sweeps, tables, _ = nuscenes_set
    cameras = store.column("camera").astype(str)
    assert len(store) == 2 * 3 * 6 and sorted(set(cameras)) == sorted(
        ["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT"]
    )
    for i in range(len(store)):
        assert store.frame_id(i) == f"{store.column('sample_token')[i]}/{cameras[i]}"
    assert sorted(set(store.column("split").astype(str))) == ["mini_train", "mini_val"]
    assert sorted(set(sweeps.column("camera").astype(str))) == ["CAM_BACK", "CAM_FRONT"] and len(sweeps) == 12


def test_points_reach_the_sample_frame_through_each_readings_own_ego_pose(nuscenes_set):
    root, _, _, tables, store = nuscenes_set
    for i in range(len(store)):
        truth = truth_of(root, store, i)["lidar"][str(store.column("lidar_token")[i])]["points_global"]
        to_camera = global_to_camera(tables, str(store.column("camera_token")[i]))
        in_camera = transform_points(np.linalg.inv(store.matrix("cam_to_frame", i)), transform_points(
            store.matrix("lidar_to_frame", i), store.read(i, "points")[:, :3]))  # fmt: skip
        expected = transform_points(to_camera, truth)
        assert len(in_camera) == len(expected) > 1000
        # the file holds float32 sensor coordinates (a 70 m range: 4 um steps); the chain itself is float64
        np.testing.assert_allclose(in_camera, expected, rtol=0, atol=2e-5)


def test_sweeps_are_moved_through_their_own_ego_poses(nuscenes_set):
    root, _, store, tables, _ = nuscenes_set
    with_sweeps = 0
    for i in range(len(store)):
        laser = store.read(i, "laser")
        origins = store.matrix("lidar_origins", i).reshape(-1, 3)
        chain, token = [], str(store.column("lidar_token")[i])
        while token and len(chain) < 3:  # the key sweep and up to 2 before it (a scene's first has none)
            chain.append(token)
            token = tables["sample_data"][token]["prev"]
        assert set(np.unique(laser)) == set(range(len(origins))) and len(origins) == len(chain)
        with_sweeps += len(chain) == 3
        truth = truth_of(root, store, i)["lidar"]
        points = transform_points(store.matrix("lidar_to_frame", i), store.read(i, "points")[:, :3])
        to_frame = store.matrix("global_to_frame", i)
        token = str(store.column("lidar_token")[i])
        for k in range(len(origins)):
            expected = transform_points(to_frame, truth[token]["points_global"])
            np.testing.assert_allclose(points[laser == k], expected, rtol=0, atol=1e-4)
            sensor = tables["sample_data"][token]
            origin = pose(tables["ego_pose"][sensor["ego_pose_token"]]) @ pose(
                tables["calibrated_sensor"][sensor["calibrated_sensor_token"]])  # fmt: skip
            np.testing.assert_allclose(origins[k], transform_points(to_frame, origin[None, :3, 3])[0], atol=1e-9)
            token = sensor["prev"]
        # the previous sweeps were taken elsewhere: their origins are apart from the key sweep's
        assert len(origins) == 1 or np.linalg.norm(origins[1] - origins[0]) > 0.05
    assert with_sweeps >= 8


def test_objects_are_the_annotations_flagged_where_the_devkits_any_rule_shows_them(nuscenes_set):
    root, store, _, tables, _ = nuscenes_set
    checked = 0
    for i in range(len(store)):
        cols = store.objects_of(i)
        to_camera = global_to_camera(tables, str(store.column("camera_token")[i]))
        K = store.matrix("K", i)
        h, w = store.image_size(i)
        sample = str(store.column("sample_token")[i])
        want = []
        for token, a in tables["sample_annotation"].items():
            if a["sample_token"] != sample:
                continue
            wd, ln, ht = a["size"]
            signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
            R = pose({"rotation": a["rotation"], "translation": a["translation"]})
            corners = affine_terms(compose_terms(to_camera, R), signs * [ln / 2, wd / 2, ht / 2])
            uv = affine_terms(np.hstack([K, np.zeros((3, 1))]), corners)  # the devkit's K p, then / z
            u, v, z = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2], corners[:, 2]
            seen = (u > 0) & (u < w) & (v > 0) & (v < h) & (z > 1)
            if seen.any() and (z > 0.1).all():
                want.append(token)
        every = [t for t, a in tables["sample_annotation"].items() if a["sample_token"] == sample]
        assert sorted(cols["annotation_token"].astype(str)) == sorted(every)  # all kept, for the evaluation
        shown = cols["in_image"].astype(bool)
        assert sorted(cols["annotation_token"].astype(str)[shown]) == sorted(want)
        assert np.isnan(cols["box_2d"][~shown]).all() and np.isfinite(cols["box_2d"][shown]).all()
        for token, box in zip(cols["annotation_token"].astype(str), cols["box_3d"], strict=True):
            a = tables["sample_annotation"][token]
            centre = transform_points(store.matrix("cam_to_frame", i) @ to_camera, np.array([a["translation"]]))[0]
            np.testing.assert_allclose(box[:3], centre, atol=1e-9)
            np.testing.assert_array_equal(box[3:6], np.array(a["size"])[[1, 0, 2]])
            # an annotation stands along the global z, the frame along the ego's made orthogonal to the camera's
            # x: a corner is off by at most its distance from the centre times the angle between the two
            to_frame = store.matrix("cam_to_frame", i) @ to_camera
            tilt = math.acos(min(1.0, (to_frame[:3, :3] @ [0.0, 0.0, 1.0])[2]))
            signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
            truth = transform_points(to_frame @ pose(a), signs * np.array(a["size"])[[1, 0, 2]] / 2)
            ours = box_corners(box[None])[0]
            reach = 0.5 * np.linalg.norm(a["size"])
            assert np.linalg.norm(ours[:, None] - truth[None], axis=2).min(axis=1).max() <= reach * tilt * 1.001 + 1e-9
            checked += 1
    assert checked > 20


def test_labels_are_made_from_the_stored_points_with_the_cameras_geometry(nuscenes_set):
    _, store, _, _, _ = nuscenes_set
    config = store.label_sets["default"]
    labelled = 0
    for i in range(len(store)):
        # the stored points to the sample frame, then to the camera, each step term by term (no BLAS or LAPACK)
        frame = affine_terms(store.matrix("lidar_to_frame", i), store.read(i, "points")[:, :3])
        cam = affine_terms(rigid_inverse_terms(store.matrix("cam_to_frame", i)), frame)
        want = depth_index_map(cam, store.matrix("K", i), store.image_size(i), config.stride, config.bins)
        np.testing.assert_array_equal(store.label(i, "depth_index"), want)
        labelled += int((want >= 0).sum())
        grid = store.label(i, "voxel_occupancy")
        assert grid.shape == config.grid.shape and (grid == 1).any() and (grid == 0).any()
    assert labelled > 1000


def test_the_dataset_serves_a_nuscenes_store(nuscenes_set):
    _, store, _, _, _ = nuscenes_set
    ds = OccDataset(store.root, split="mini_train", fields=("image", "objects"))
    assert len(ds) == 18
    for i in range(len(ds)):  # the objects the image shows, as the devkit's ANY rule keeps them
        cols = store.objects_of(int(ds.indices[i]))
        shown = cols["in_image"].astype(bool) & ~cols["ignore"].astype(bool)
        np.testing.assert_array_equal(ds.load_numpy(i)["boxes_3d"], cols["box_3d"][shown])
    batch = OccDataset.collate([ds[0], ds[1]])
    assert batch["image"].shape == (2, 3, 900, 1600)
    assert set(ds.classes) == {
        "car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
        "traffic_cone", "barrier",
    }  # fmt: skip


def test_bad_input_is_refused_by_file(nuscenes_set, tmp_path, capsys):
    root, store, _, tables, _ = nuscenes_set
    broken = tmp_path / "root"
    shutil.copytree(root, broken, ignore=shutil.ignore_patterns("truth"))
    cam = next(sd for sd in tables["sample_data"].values() if sd["is_key_frame"] and "CAM_FRONT/" in sd["filename"])
    (broken / cam["filename"]).write_bytes(b"not a jpeg")
    args = ["convert", "nuscenes", str(broken), str(tmp_path / "s"), "--version", "v1.0-mini", "--no-progress"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert cam["filename"].split("/")[-1] in err and "does not decode" in err and "Traceback" not in err
    assert not (tmp_path / "s" / "manifest.json").exists()
    assert main([*args[:-3], "--version", "v1.0-trainval", "--no-progress"]) == 1
    assert "v1.0-trainval" in capsys.readouterr().err


# --- the evaluation of a store's split (occdata eval --metric nuscenes) -----------------------------------------


def _ground_truth_back(store: Store, path: Path, split: str = "mini_val") -> tuple[int, set]:
    """The split's ground truth written as a results file (scores descending); its size and present classes."""
    from occdata.eval.nuscenes import DETECTION_NAMES, NuscenesBoxes
    from occdata.eval.nuscenes_files import write_nuscenes_results
    from occdata.eval.nuscenes_store import ground_truth

    truth = ground_truth(store, split)
    gt = truth.boxes.select(truth.boxes.num_pts > 0)  # the devkit scores no box without a point: nor give it back
    fields = ("sample", "translation", "size", "yaw", "velocity", "label", "attribute")
    pred = NuscenesBoxes(**{f: getattr(gt, f) for f in fields}, score=np.linspace(1, 0.5, len(gt)))
    write_nuscenes_results(path, truth.sample_tokens, NuscenesBoxes(
        **{f: getattr(pred, f) for f in fields[:4]}, velocity=np.nan_to_num(pred.velocity), label=pred.label,
        attribute=pred.attribute, score=pred.score))  # fmt: skip
    return len(gt), {DETECTION_NAMES[k] for k in gt.label.tolist()}


def test_ground_truth_given_back_scores_one_on_every_class_it_holds(nuscenes_set, tmp_path, capsys):
    _, store, _, _, _ = nuscenes_set
    n, present = _ground_truth_back(store, tmp_path / "results.json")
    args = ["eval", str(store.root), str(tmp_path / "results.json"), "--split", "mini_val"]
    assert main([*args, "--json", str(tmp_path / "summary.json"), "--plots", str(tmp_path / "curves")]) == 0
    out = capsys.readouterr().out
    assert sorted(p.stem for p in (tmp_path / "curves").glob("*.png")) == sorted(
        ["car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
         "traffic_cone", "barrier"]
    )  # fmt: skip
    assert f"{n} ground-truth boxes, {n} predictions" in out and "NDS" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {"mean_ap", "nd_score", "tp_errors", "label_aps", "label_tp_errors", "mean_dist_aps"} <= set(summary)
    assert len(present) >= 3
    for name, aps in summary["label_aps"].items():
        # 1 to the devkit's own rounding (its 101-point sum gives 1.0000000000000004), 0 for classes without boxes
        assert all(v == pytest.approx(1.0 if name in present else 0.0, abs=1e-12) for v in aps.values()), name
    assert summary["mean_ap"] == pytest.approx(len(present) / 10)
    for name in present:
        errors = summary["label_tp_errors"][name]
        assert errors["trans_err"] == pytest.approx(0, abs=1e-9) and errors["scale_err"] == pytest.approx(0, abs=1e-9)


def test_per_camera_scores_only_what_the_cameras_show(nuscenes_set, tmp_path, capsys):
    _, store, _, _, _ = nuscenes_set
    _ground_truth_back(store, tmp_path / "results.json")
    shown = 0
    for i in np.flatnonzero(
        (store.column("split").astype(str) == "mini_val") & (store.column("camera").astype(str) == "CAM_FRONT")
    ):
        cols = store.objects_of(int(i))
        shown += int((cols["in_image"].astype(bool) & ~cols["ignore"].astype(bool)).sum())
    args = ["eval", str(store.root), str(tmp_path / "results.json"), "--split", "mini_val", "--cameras", "CAM_FRONT"]
    assert main([*args, "--json", str(tmp_path / "front.json")]) == 0
    # the ground truth's own boxes are what the front camera shows of it: as many predictions are kept
    assert f"cameras CAM_FRONT: {shown} ground-truth boxes, {shown} predictions" in capsys.readouterr().out
    front = json.loads((tmp_path / "front.json").read_text())
    aps = [v for per_class in front["label_aps"].values() for v in per_class.values()]
    assert all(v == pytest.approx(0.0, abs=1e-12) or v == pytest.approx(1.0, abs=1e-12) for v in aps)
    assert front["mean_ap"] > 0


def test_a_results_file_missing_a_sample_is_refused_by_name(nuscenes_set, tmp_path, capsys):
    _, store, _, _, _ = nuscenes_set
    _ground_truth_back(store, tmp_path / "results.json")
    data = json.loads((tmp_path / "results.json").read_text())
    missing = sorted(data["results"])[0]
    del data["results"][missing]
    (tmp_path / "results.json").write_text(json.dumps(data))
    assert main(["eval", str(store.root), str(tmp_path / "results.json"), "--split", "mini_val"]) == 1
    err = capsys.readouterr().err
    assert "results.json" in err and missing in err and "Traceback" not in err


def test_predictions_made_on_camera_samples_go_back_to_the_global_frame(nuscenes_set, tmp_path, capsys):
    """NuscenesSubmission: boxes in each camera sample's frame (here the store's own, each annotation from the
    first camera that shows it) come back as the annotations' global boxes, and their results file scores."""
    from occdata.eval.nuscenes import DETECTION_NAMES, quaternion_yaw
    from occdata.eval.nuscenes_store import NuscenesSubmission

    _, store, _, tables, _ = nuscenes_set
    sub = NuscenesSubmission(store, "mini_val")
    seen, want = set(), []
    for rows in sub.truth.rows:
        for r in rows:
            cols = store.objects_of(r)
            tokens = cols["annotation_token"].astype(str)
            pick = cols["in_image"].astype(bool) & np.isin(cols["class_name"].astype(str), DETECTION_NAMES)
            pick &= ~np.isin(tokens, list(seen))
            seen |= set(tokens[pick])
            sub.add(store.frame_id(r), cols["box_3d"][pick], np.full(pick.sum(), 0.9),
                    cols["class_name"].astype(str)[pick], velocity=cols["velocity"][pick][:, :2])  # fmt: skip
            want += tokens[pick].tolist()
    got = sub.boxes()
    assert len(got) == len(want) > 20
    anns = [tables["sample_annotation"][t] for t in want]
    np.testing.assert_allclose(got.translation, [a["translation"] for a in anns], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.size, [a["size"] for a in anns], rtol=0, atol=1e-12)
    yaw = quaternion_yaw(np.array([a["rotation"] for a in anns]))
    assert np.abs((got.yaw - yaw + np.pi) % (2 * np.pi) - np.pi).max() < 1e-4  # the camera's roll, squared
    sub.write(tmp_path / "results.json")
    assert main(["eval", str(store.root), str(tmp_path / "results.json"), "--split", "mini_val"]) == 0
    out = capsys.readouterr().out
    assert f"{len(want)} predictions" in out
    assert sub.evaluate()["label_aps"]["car"][2.0] > 0.9
    with pytest.raises(Exception, match="no sample"):
        sub.add("nosuch/CAM_FRONT", np.zeros((0, 7)), [], [])


def test_a_sample_stores_its_camera_windows_points_and_the_labels_of_every_point(nuscenes_set):
    from occdata.converters.nuscenes.records import camera_window
    from occdata.transforms import RandomFlip

    _, camera, _, _, full = nuscenes_set
    assert [camera.frame_id(i) for i in range(len(camera))] == [full.frame_id(i) for i in range(len(full))]
    kept = total = 0
    for i in range(len(camera)):
        every = full.read(i, "points")
        window = camera_window(
            transform_points(full.matrix("lidar_to_frame", i), every[:, :3]), full.matrix("cam_to_frame", i),
            full.matrix("K", i), full.image_size(i),
        )  # fmt: skip
        np.testing.assert_array_equal(camera.read(i, "points"), every[window])
        for name in ("depth_index", "voxel_occupancy"):
            np.testing.assert_array_equal(camera.label(i, name), full.label(i, name))
        assert camera.column("num_points_raw")[i] == len(every)
        kept, total = kept + int(window.sum()), total + len(every)
    assert 0.1 < kept / total < 0.5  # each camera sees a part of the sweep
    # the depth index is made again from the window's points after a flip, as from every point
    flip = RandomFlip(p=1.0)
    a = OccDataset(camera.root, split="mini_val", transforms=flip, fields=("depth_index", "voxel_occupancy_packed"))
    b = OccDataset(full.root, split="mini_val", transforms=flip, fields=("depth_index", "voxel_occupancy_packed"))
    for i in range(len(a)):
        x, y = a.load_numpy(i, epoch=0), b.load_numpy(i, epoch=0)
        np.testing.assert_array_equal(x["depth_index"], y["depth_index"])
        np.testing.assert_array_equal(x["voxel_occupancy_packed"], y["voxel_occupancy_packed"])
    with pytest.raises(ValueError, match="camera window"):
        OccDataset(camera.root, split="mini_val", transforms=flip, recompute_voxels=True, fields=("voxel_occupancy",))[
            0
        ]


def test_a_resumed_conversion_with_other_options_is_refused(nuscenes_set, tmp_path, capsys):
    root, _, _, _, _ = nuscenes_set
    store = tmp_path / "store"
    args = ["convert", "nuscenes", str(root), str(store), "--version", "v1.0-mini", "--no-progress"]
    assert main([*args, "--cameras", "CAM_FRONT"]) == 0
    (store / "manifest.json").unlink()  # as if the run had stopped before its commit: its parts are published
    for other in (["--cameras", "CAM_FRONT", "--sweeps", "1"], ["--cameras", "CAM_FRONT", "--points", "all"],
                  ["--cameras", "CAM_FRONT", "CAM_BACK"]):  # fmt: skip
        assert main([*args, *other]) == 1
        err = capsys.readouterr().err
        assert "not what this run asks" in err and "frames.parquet" in err and "Traceback" not in err
    assert main([*args, "--cameras", "CAM_FRONT"]) == 0  # the same options finish it, reusing the parts
    assert "0 samples written in 0 parts" in capsys.readouterr().out
    assert Store(store).manifest["extra"]["cameras"] == ["CAM_FRONT"]


def test_show_draws_a_sample_tokens_six_cameras_in_nuscenes_layout(nuscenes_set, tmp_path, capsys):
    import cv2

    from occdata.cli.show import NUSCENES_LAYOUT, cameras_figure, cameras_of

    _, store, sweeps, _, _ = nuscenes_set
    ids = np.asarray(store.column("frame_id")).astype(str)
    token = ids[0].split("/")[0]
    rows = cameras_of(store, token, None)
    assert [ids[r].split("/")[1] for r in rows] == list(NUSCENES_LAYOUT)  # front row, then back row
    out = tmp_path / "six.png"
    assert main(["show", str(store.root), token, str(out)]) == 0
    assert f"6 cameras of {token}" in capsys.readouterr().out
    picture = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(picture, cameras_figure(str(store.root), rows)[0])
    assert picture.shape[1] == 3 * 1600 + 2 * 12  # three images to a row, 12 px apart
    # a store of two cameras draws those two; one camera's id is still that sample's full figure
    assert [str(sweeps.frame_id(r)).split("/")[1] for r in cameras_of(sweeps, token, None)] == ["CAM_FRONT", "CAM_BACK"]
    assert main(["show", str(store.root), ids[0], str(tmp_path / "one.png")]) == 0
    assert main(["show", str(store.root), token, str(tmp_path / "x.png"), "--split", "train"]) == 1
    assert "no frame" in capsys.readouterr().err
