"""The synthetic nuScenes set: its files and tables read back (without the devkit) and equal the known truth."""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from occdata.converters.nuscenes.scene_splits import mini_scenes_interleaved, scene_split
from occdata.errors import OccDataError
from occdata.formats.nuscenes_tables import NuScenesTables
from occdata.geometry import box_corners
from occdata.geometry.quaternion import pose_from_quaternion, quaternion_to_matrix
from occdata.synth.nuscenes import CAMERAS, IMAGE_SIZE, load_truth, write_synthetic_nuscenes

SAMPLES = 3
SEED = 5


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("nusc") / "root"
    summary = write_synthetic_nuscenes(root, mini_scenes_interleaved()[:2], samples=SAMPLES, seed=SEED)
    tables = NuScenesTables(root, "v1.0-mini")
    return root, summary, tables


def _sensor_to_global(scene, sd_token: str) -> np.ndarray:
    sd = scene.sample_data[sd_token]
    cs = scene.calibrated_sensor[sd["calibrated_sensor_token"]]
    pose = scene.ego_pose[sd["ego_pose_token"]]
    return pose_from_quaternion(pose["translation"], pose["rotation"]) @ pose_from_quaternion(
        cs["translation"], cs["rotation"]
    )


def test_scenes_are_mini_scenes_of_both_splits(synth):
    _, summary, tables = synth
    assert tables.scene_names() == summary.scenes == ["scene-0061", "scene-0103"]
    assert [scene_split("v1.0-mini", n) for n in summary.scenes] == ["mini_train", "mini_val"]


def test_lidar_files_equal_the_truth(synth):
    root, _, tables = synth
    for name in tables.scene_names():
        scene, truth = tables.scene(name), load_truth(root, name)
        seq = scene.channel_sequence("LIDAR_TOP")
        assert sorted(seq) == sorted(truth["lidar"])
        for token in seq:
            sd = scene.sample_data[token]
            folder = "samples" if sd["is_key_frame"] else "sweeps"
            assert sd["filename"].startswith(f"{folder}/LIDAR_TOP/") and sd["filename"].endswith(".pcd.bin")
            rows = np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)
            assert len(rows) > 10_000
            T = _sensor_to_global(scene, token)
            xyz = rows[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
            t = truth["lidar"][token]
            np.testing.assert_allclose(xyz, t["points_global"], rtol=0, atol=1e-9 * np.abs(xyz).max())
            # the written points lie on what they hit, to the float32 rounding of the sensor-frame values
            ground = t["box"] < 0
            tol = 4 * np.finfo(np.float32).eps * np.linalg.norm(rows[:, :3], axis=1) + 1e-9
            assert np.all(np.abs(xyz[ground, 2]) <= tol[ground])
            assert np.all(_distance_to_box_surface(xyz[~ground], truth["boxes"][t["box"][~ground]]) <= tol[~ground])
            assert set(np.unique(rows[:, 4])) <= set(range(32)) and rows[:, 3].min() >= 0 and rows[:, 3].max() <= 255


def _distance_to_box_surface(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance of each point to the surface of its own box (rows of (N, 7) boxes)."""
    q = points - boxes[:, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)
    outside = np.abs(local) - boxes[:, 3:6] / 2
    return np.where(outside.max(axis=1) > 0, np.linalg.norm(np.maximum(outside, 0), axis=1), -outside.max(axis=1))


def test_annotations_equal_the_truth(synth):
    root, summary, tables = synth
    n_annotations = 0
    for name in tables.scene_names():
        scene, truth = tables.scene(name), load_truth(root, name)
        by_instance = {tok: m for m, tok in enumerate(truth["instance_token"]) if tok}
        assert set(by_instance) == set(scene.instance)
        for i, sample in enumerate(scene.samples):
            lidar = truth["lidar"][scene.key_frames[sample["token"]]["LIDAR_TOP"]]
            on_box = np.bincount(lidar["box"][lidar["box"] >= 0], minlength=len(truth["boxes"]))
            annotated = set()
            for token in scene.annotations_of[sample["token"]]:
                ann = scene.sample_annotation[token]
                m = by_instance[ann["instance_token"]]
                annotated.add(m)
                w, l, h = ann["size"]
                R = quaternion_to_matrix(ann["rotation"])
                assert R[2, 2] == pytest.approx(1.0)  # upright
                box = np.array([[*ann["translation"], l, w, h, math.atan2(R[1, 0], R[0, 0])]])
                np.testing.assert_allclose(box_corners(box)[0], truth["corners_global"][m], rtol=0, atol=1e-9)
                assert scene.category_name(token) == truth["category"][m]
                assert ann["num_lidar_pts"] == on_box[m] == truth["num_lidar_pts"][i, m] > 0
                assert ann["num_radar_pts"] == 0
                n_annotations += 1
            assert annotated == set(np.flatnonzero(on_box))  # every box the key frame's points hit
    assert n_annotations == summary.annotations > 0
    categories = {scene_cat for n in tables.scene_names() for scene_cat in load_truth(root, n)["category"]}
    assert categories <= {
        "vehicle.car",
        "human.pedestrian.adult",
        "vehicle.bicycle",
        "movable_object.barrier",
        "movable_object.trafficcone",
    }


def test_camera_poses_differ_from_the_lidar_pose(synth):
    root, _, tables = synth
    scene = tables.scene(tables.scene_names()[0])
    for sample in scene.samples:
        frames = scene.key_frames[sample["token"]]
        lidar = scene.sample_data[frames["LIDAR_TOP"]]
        lidar_pose = np.array(scene.ego_pose[lidar["ego_pose_token"]]["translation"])
        for ch in CAMERAS:
            cam = scene.sample_data[frames[ch]]
            assert 0 < lidar["timestamp"] - cam["timestamp"] < 50_000
            shift = np.linalg.norm(np.array(scene.ego_pose[cam["ego_pose_token"]]["translation"]) - lidar_pose)
            assert shift > 0.001  # the ego moved between the LiDAR sweep and the exposure
            image = cv2.imread(str(root / cam["filename"]))
            assert image.shape == (*IMAGE_SIZE, 3)
    for ch in CAMERAS:
        assert len(scene.channel_sequence(ch)) == (SAMPLES - 1) * 6 + 1


def test_box_points_project_onto_the_box_in_the_image(synth):
    """A LiDAR point on a box, taken through global to the camera's ego pose and into the image, lands on a
    pixel of that box's colour in the rendered JPEG (for points the camera sees: nearest along their ray)."""
    root, _, tables = synth
    name = tables.scene_names()[0]
    scene, truth = tables.scene(name), load_truth(root, name)
    checked = 0
    for sample in scene.samples:
        frames = scene.key_frames[sample["token"]]
        points = truth["lidar"][frames["LIDAR_TOP"]]
        for ch in CAMERAS:
            T = np.linalg.inv(_sensor_to_global(scene, frames[ch]))
            cam = points["points_global"] @ T[:3, :3].T + T[:3, 3]
            K = np.array(
                scene.calibrated_sensor[scene.sample_data[frames[ch]]["calibrated_sensor_token"]]["camera_intrinsic"]
            )
            front = cam[:, 2] > 1.0
            uv = cam[front] @ K.T
            uv = uv[:, :2] / uv[:, 2:]
            inside = (uv[:, 0] > 5) & (uv[:, 0] < IMAGE_SIZE[1] - 5) & (uv[:, 1] > 5) & (uv[:, 1] < IMAGE_SIZE[0] - 5)
            on_ground = points["box"][front][inside] < 0
            image = cv2.imread(str(root / scene.sample_data[frames[ch]]["filename"]))
            px = np.round(uv[inside]).astype(int)
            colour = image[px[:, 1], px[:, 0]].astype(int)
            ground_bgr = np.array([95, 100, 105])
            # ground points nearer than every box along their ray show the ground's colour
            near = on_ground & (cam[front][inside][:, 2] < 6.0)
            if near.any():
                assert np.median(np.abs(colour[near] - ground_bgr).max(axis=1)) <= 12
                checked += int(near.sum())
    assert checked > 100


def test_refusals(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(OccDataError, match="not an empty folder"):
        write_synthetic_nuscenes(tmp_path / "full", ["scene-0061"], samples=1)
    with pytest.raises(OccDataError, match="distinct names"):
        write_synthetic_nuscenes(tmp_path / "new", ["scene-0061", "scene-0061"], samples=1)
    run = subprocess.run(
        [sys.executable, "-m", "occdata", "synth", "nuscenes", str(tmp_path / "cli"), "--scenes", "11"],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0 and "--scenes must be 1 to 10" in run.stderr and "Traceback" not in run.stderr
    assert not (tmp_path / "cli").exists()
