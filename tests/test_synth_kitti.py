"""The synthetic KITTI generator: its files parse, and labels, LiDAR and image agree with the known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tolerance import assert_close

from occdata.converters.kitti.layout import find_frames
from occdata.errors import OccDataError
from occdata.formats.kitti_files import read_calib, read_image, read_labels, read_velodyne
from occdata.geometry import box_corners, frame_to_cam, kitti_frame, kitti_to_boxes, project, transform_points
from occdata.synth.kitti import BOX0, GROUND, WALL0, generate_frame, write_synthetic_kitti

FRAMES = 3
SEED = 11


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "kitti"
    summary = write_synthetic_kitti(root, frames=FRAMES, seed=SEED)
    assert summary.splits == {"train": 1, "val": 1, "trainval": 2, "test": 1}
    return root


def _training(synth_root):
    for entry in find_frames(synth_root, "trainval")["trainval"]:
        truth = dict(np.load(synth_root / "truth" / "training" / f"{entry.frame_id}.npz"))
        yield entry, truth


def _surface_distance(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Unsigned distance of (N, 3) points to the surface of one (7,) box."""
    x, y, z, l, w, h, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    q = points - (x, y, z)
    local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)
    excess = np.abs(local) - np.array([l, w, h]) / 2
    outside = np.linalg.norm(np.maximum(excess, 0), axis=1)
    inside = -excess.max(axis=1)
    return np.where(np.any(excess > 0, axis=1), outside, inside)


def test_layout_and_files_parse(synth_root):
    frames = find_frames(synth_root)
    assert {k: len(v) for k, v in frames.items()} == {"train": 1, "val": 1, "trainval": 2, "test": 1}
    assert [e.frame_id for e in frames["train"]] == ["000000"] and [e.frame_id for e in frames["val"]] == ["000001"]
    for entry in frames["trainval"] + frames["test"]:
        calib = read_calib(entry.calib)
        assert abs(calib.P2[0, 0] - 721.5) < 10 and abs(calib.P2[0, 2] - 609.6) < 10
        assert read_image(entry.image).shape == (375, 1242, 3)
        pts = read_velodyne(entry.velodyne)
        assert pts.dtype == np.float32 and 50_000 < len(pts) <= 64 * 2000
        assert np.all(np.isfinite(pts)) and np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
        assert np.linalg.norm(pts[:, :3], axis=1).max() <= 120.0 + 1e-3
    assert not (synth_root / "testing" / "label_2").exists()
    assert (synth_root / "truth" / "testing" / "000000.npz").is_file()


def test_geometry_of_the_calibration(synth_root):
    for entry, _ in _training(synth_root):
        geom = kitti_frame(read_calib(entry.calib))
        # velodyne ~0.27 m behind and ~0.08 m above the camera; 1.73 m above the ground
        cam_in_lidar = transform_points(np.linalg.inv(geom.lidar_to_frame), geom.camera_origin[None])[0]
        assert abs(cam_in_lidar[0] - 0.27) < 0.06 and abs(cam_in_lidar[2] + 0.08) < 0.06


def test_label_boxes_equal_the_truth(synth_root):
    n_labelled = 0
    for entry, truth in _training(synth_root):
        obj = read_labels(entry.label)
        geom = kitti_frame(read_calib(entry.calib))
        boxes = kitti_to_boxes(obj.location, obj.dimensions_hwl, obj.rotation_y, geom.rect_to_frame)
        labelled = np.flatnonzero(truth["label_index"] >= 0)
        assert len(labelled) == len(obj)
        for m in labelled:
            row = truth["label_index"][m]
            if obj.type[row] == "DontCare":
                continue
            n_labelled += 1
            assert obj.type[row] == truth["classes"][m]
            got, want = boxes[row], truth["boxes"][m]
            assert_close(got[:6], want[:6], ulps=256)  # metres, up to ~50: label_2 text through rect_to_frame
            assert abs(math.remainder(got[6] - want[6], 2 * math.pi)) < 1e-9
            # the box stands on the ground plane
            a, b, c, d = truth["ground_plane"]
            assert abs(want[2] - want[5] / 2 + d) < 1e-9 and (a, b, c) == (0, 0, 1)
            # alpha is the observation angle of the location
            loc = obj.location[row]
            alpha = math.remainder(obj.rotation_y[row] - math.atan2(loc[0], loc[2]), 2 * math.pi)
            assert abs(math.remainder(obj.alpha[row] - alpha, 2 * math.pi)) <= 0.005 + 1e-9
            # occlusion level from the visible fraction
            hidden = 1 - truth["visible_fraction"][m]
            assert obj.occluded[row] == (0 if hidden <= 0.1 else 1 if hidden <= 0.5 else 2)
            assert abs(obj.truncated[row] - truth["truncation"][m]) <= 0.005 + 1e-9
    assert n_labelled >= 2


def test_label_bboxes_contain_the_projected_corners(synth_root):
    for entry, truth in _training(synth_root):
        obj = read_labels(entry.label)
        geom = kitti_frame(read_calib(entry.calib))
        h, w = read_image(entry.image).shape[:2]
        for m in np.flatnonzero(truth["label_index"] >= 0):
            row = truth["label_index"][m]
            corners = box_corners(truth["boxes"][m][None])[0]
            uv, depth = project(transform_points(frame_to_cam(geom.cam_to_frame), corners), geom.K)
            assert np.all(depth > 0)
            lo = np.clip(uv.min(axis=0), 0, (w - 1, h - 1))
            hi = np.clip(uv.max(axis=0), 0, (w - 1, h - 1))
            x1, y1, x2, y2 = obj.bbox[row]
            assert x1 <= lo[0] and y1 <= lo[1] and x2 >= hi[0] and y2 >= hi[1]
            # and tight: rounded outward to 0.01 px
            assert lo[0] - x1 < 0.01 + 1e-9 and lo[1] - y1 < 0.01 + 1e-9
            assert x2 - hi[0] < 0.01 + 1e-9 and y2 - hi[1] < 0.01 + 1e-9


def test_lidar_points_lie_on_the_surfaces_they_hit(synth_root):
    hits_on_boxes = 0
    for entry, truth in _training(synth_root):
        pts = read_velodyne(entry.velodyne)
        geom = kitti_frame(read_calib(entry.calib))
        p = transform_points(geom.lidar_to_frame, pts[:, :3].astype(np.float64))
        surface = truth["point_surface"]
        assert len(surface) == len(p)
        ground = surface == GROUND
        assert ground.mean() > 0.3
        n = truth["ground_plane"]
        assert np.abs(p[ground] @ n[:3] + n[3]).max() < 1e-3
        for k, plane in enumerate(truth["wall_planes"]):
            on = surface == WALL0 + k
            assert np.abs(p[on] @ plane[:3] + plane[3]).max(initial=0) < 1e-3
        for m, box in enumerate(truth["boxes"]):
            on = surface == BOX0 + m
            hits_on_boxes += int(on.sum())
            if on.any():
                assert _surface_distance(p[on], box).max() < 1e-3
            # nothing is seen through a box: no point lies inside one (beyond float32 rounding)
            assert np.all(_surface_distance(p[~on], box)[_inside(p[~on], box)] < 1e-3)
    assert hits_on_boxes > 100


def _inside(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    x, y, z, l, w, h, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    q = points - (x, y, z)
    local = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)
    return np.all(np.abs(local) <= np.array([l, w, h]) / 2, axis=1)


def test_lidar_pattern(synth_root):
    entry, _ = next(_training(synth_root))
    pts = read_velodyne(entry.velodyne).astype(np.float64)
    elevation = np.degrees(np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1])))
    assert elevation.max() <= 2.0 + 1e-3 and elevation.min() >= -24.8 - 1e-3
    assert len(np.unique(np.round(elevation, 3))) <= 64


def _cast(o: np.ndarray, d: np.ndarray, truth: dict) -> np.ndarray:
    """Surface id seen along each (N, 3) ray from o, by plain numpy intersections with the truth's scene."""
    n = len(d)
    best = np.full(n, np.inf)
    ids = np.full(n, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        plane = truth["ground_plane"]
        t = -(o @ plane[:3] + plane[3]) / (d @ plane[:3])
        hit = t > 0
        best[hit], ids[hit] = t[hit], GROUND
        for k, (c0, c1, _, c3) in enumerate(truth["wall_corners"]):
            normal = truth["wall_planes"][k]
            t = -(o @ normal[:3] + normal[3]) / (d @ normal[:3])
            p = o + t[:, None] * d
            u = (p - c0) @ (c1 - c0) / np.sum((c1 - c0) ** 2)
            v = (p - c0) @ (c3 - c0) / np.sum((c3 - c0) ** 2)
            hit = (t > 0) & (t < best) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
            best[hit], ids[hit] = t[hit], WALL0 + k
        for m, (x, y, z, l, w, h, yaw) in enumerate(truth["boxes"]):
            R = np.array([[math.cos(yaw), math.sin(yaw), 0], [-math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
            ol, dl = R @ (o - (x, y, z)), d @ R.T
            half = np.array([l, w, h]) / 2
            t1, t2 = (-half - ol) / dl, (half - ol) / dl
            near, far = np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)
            hit = (near <= far) & (near > 0) & (near < best)
            best[hit], ids[hit] = near[hit], BOX0 + m
    return ids


def test_image_agrees_with_the_scene(synth_root):
    for entry, truth in _training(synth_root):
        geom = kitti_frame(read_calib(entry.calib))
        img = read_image(entry.image).astype(np.float64)
        object_id = truth["object_id"]
        h, w = object_id.shape
        assert img.shape[:2] == (h, w)
        # an independent cast of every 5th row and 7th column's pixel centre ray
        rows, cols = np.meshgrid(np.arange(0, h, 5), np.arange(0, w, 7), indexing="ij")
        pix = np.stack([cols.ravel(), rows.ravel(), np.ones(cols.size)], axis=1)
        d = pix @ (geom.cam_to_frame[:3, :3] @ np.linalg.inv(geom.K)).T
        ids = _cast(geom.camera_origin, d, truth)
        stored = object_id[rows.ravel(), cols.ravel()]
        assert np.mean(ids != stored) < 1e-3  # edge pixels may go either way
        assert np.any(stored >= BOX0)
        # and the picture shows them: each visible box's pixels differ in colour from the ground around it
        for m in range(len(truth["boxes"])):
            mask = object_id == BOX0 + m
            if mask.sum() < 50:
                continue
            r, c = np.nonzero(mask)
            window = (slice(r.min(), r.max() + 1), slice(c.min(), c.max() + 1))
            ground = object_id[window] == GROUND
            if ground.sum() < 50:
                continue
            box_colour = img[mask].mean(axis=0)
            ground_colour = img[window][ground].mean(axis=0)
            assert np.abs(box_colour - ground_colour).max() > 20


def test_frames_are_reproducible_alone(synth_root):
    # global index 1 is training/000001; index 2 is testing/000000
    for index, path in ((1, "training/velodyne/000001.bin"), (2, "testing/velodyne/000000.bin")):
        frame = generate_frame(index, seed=SEED)
        np.testing.assert_array_equal(frame.points, read_velodyne(synth_root / path))


def test_workers_give_the_same_files(synth_root, tmp_path):
    root = tmp_path / "kitti2"
    write_synthetic_kitti(root, frames=FRAMES, seed=SEED, workers=2)
    for sub in ("training/image_2/000001.png", "training/label_2/000000.txt", "testing/velodyne/000000.bin",
                "training/calib/000001.txt", "ImageSets/val.txt"):  # fmt: skip
        assert (root / sub).read_bytes() == (synth_root / sub).read_bytes()


def test_refuses_to_overwrite(synth_root):
    with pytest.raises(OccDataError):
        write_synthetic_kitti(synth_root, frames=1)
    with pytest.raises(OccDataError):
        write_synthetic_kitti(synth_root / "x", frames=0)
