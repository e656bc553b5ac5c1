"""``occdata convert waymo``: simulated v1 and v2 roots and the real v1 frame, read back through OccDataset.

Geometry is checked against independent routes: 3D boxes projected with the sample's camera against the raw
label projected with the raw calibration through the distortion model
(``occdata.synth.waymo.project_to_camera``), then undistorted and scaled; labels against labels made afresh
from the simulation's own hit points; the stored image against the raw image sampled where the distortion
model says.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest
from stage_calls import labels_of

from occdata.cli.main import main
from occdata.converters.waymo.convert import convert_waymo, plan_segments
from occdata.converters.waymo.records import RecordOptions
from occdata.converters.waymo.v1 import read_v1_frames
from occdata.dataset import OccDataset
from occdata.errors import InputError, OccDataError
from occdata.formats.tfrecord import scan_records, write_tfrecord
from occdata.geometry import invert, transform_points
from occdata.labels import LabelConfig
from occdata.labels.packing import unpack_voxel_occupancy
from occdata.store import Store
from occdata.synth import waymo as ws

CLASSES = ("Vehicle", "Pedestrian", "Cyclist")
T0 = 1_553_735_853_462_203
SEGMENTS = {  # split folder -> (segment, frames)
    "training": [("1000000000000000001_000_000_020_000", 7), ("1000000000000000002_000_000_020_000", 4)],
    "validation": [("2000000000000000001_000_000_020_000", 2)],
}
REAL_SEGMENT = "1024360143612057520_3580_000_3600_000"
SCALE = 0.5
CV_TO_WAYMO = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
"""OpenCV camera (x right, y down, z forward) -> Waymo camera (x forward, y left, z up)."""


def _sim(segment: str, k: int, **kw) -> ws.SimFrame:
    # the vehicle moves a little between frames; the scene is the default one
    return ws.simulate_frame(
        top_width=240, side_shape=(12, 40), segment=segment, timestamp_micros=T0 + 100_000 * k, **kw
    )


@pytest.fixture(scope="module")
def sims() -> dict[str, list[ws.SimFrame]]:
    return {seg: [_sim(seg, k) for k in range(n)] for folder in SEGMENTS.values() for seg, n in folder}


def _v1_file(folder: Path, segment: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return folder / f"segment-{segment}_with_camera_labels.tfrecord"


@pytest.fixture(scope="module")
def v1_root(tmp_path_factory, sims, shared_data) -> Path:
    root = tmp_path_factory.mktemp("waymo_v1")
    for folder, segs in SEGMENTS.items():
        for seg, _n in segs:
            ws.write_v1(_v1_file(root / folder, seg), sims[seg])
    shutil.copy(
        shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord", _v1_file(root / "training", REAL_SEGMENT)
    )
    return root


@pytest.fixture(scope="module")
def v2_root(tmp_path_factory, sims) -> Path:
    root = tmp_path_factory.mktemp("waymo_v2")
    for folder, segs in SEGMENTS.items():
        for seg, _n in segs:
            ws.write_v2(root / folder, sims[seg])
    return root


@pytest.fixture(scope="module")
def serial(tmp_path_factory, v1_root) -> Path:
    store = tmp_path_factory.mktemp("stores") / "serial"
    assert main(["convert", "waymo", str(v1_root), str(store), "--one-third", "--no-progress"]) == 0
    return store


@pytest.fixture(scope="module")
def grid_serial(tmp_path_factory, v1_root) -> Path:
    """The serial store with --points grid (every point whose ray meets the grid kept too)."""
    store = tmp_path_factory.mktemp("stores") / "grid"
    args = ["convert", "waymo", str(v1_root), str(store), "--one-third", "--points", "grid", "--no-progress"]
    assert main(args) == 0
    return store


@pytest.fixture(scope="module")
def real_frame(shared_data):
    (frame,) = list(read_v1_frames(shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"))
    return frame


def _by_frame_id(store: Store) -> dict[str, int]:
    return {store.frame_id(i): i for i in range(len(store))}


# ----------------------------------------------------------------------------------------------------------
# Layout, sampling, ids


def test_splits_one_third_and_ids(serial, sims):
    s = Store(serial)
    assert s.manifest["dataset"] == "waymo"
    frames = s.frames.to_pydict()
    train = [i for i, sp in enumerate(frames["split"]) if sp == "train"]
    val = [i for i, sp in enumerate(frames["split"]) if sp == "val"]
    kept = {}
    for i in train:
        kept.setdefault(frames["sequence"][i], []).append(frames["frame_in_segment"][i])
    assert kept == {SEGMENTS["training"][0][0]: [0, 3, 6], SEGMENTS["training"][1][0]: [0, 3], REAL_SEGMENT: [0]}
    assert len(val) == 2 and [frames["frame_in_segment"][i] for i in val] == [0, 1]  # validation: every frame
    for i in train + val:
        seg, k = frames["sequence"][i], frames["frame_in_segment"][i]
        assert frames["frame_id"][i] == f"{seg}/{frames['timestamp'][i]}"
        if seg != REAL_SEGMENT:
            assert frames["timestamp"][i] == T0 + 100_000 * k
    want = [
        f"{sp}-{seg}" for sp, folder in (("train", "training"), ("val", "validation")) for seg, _ in SEGMENTS[folder]
    ]
    assert [p["name"] for p in s.manifest["parts"]] == sorted(want + [f"train-{REAL_SEGMENT}"])
    assert s.label_sets["default"] == LabelConfig.paper_default("waymo")
    cfg = s.label_sets["default"]
    assert cfg.grid.shape == (360, 320, 25) and cfg.bins.mode == "LID" and cfg.bins.num_bins == 80
    assert (cfg.bins.depth_min, cfg.bins.depth_max) == (2.0, 59.6)


def test_plan_counts_and_sampling(v1_root):
    tasks = plan_segments(v1_root, sample_interval=3)
    assert [(t.split, t.n_frames, t.n_kept) for t in tasks] == [
        ("train", 7, 3),
        ("train", 4, 2),
        ("train", 1, 1),
        ("val", 2, 2),
    ]
    assert [t.split for t in plan_segments(v1_root, splits=["val"], val_sample_interval=2)] == ["val"]
    with pytest.raises(InputError, match="testing"):
        plan_segments(v1_root, splits=["test"])


# ----------------------------------------------------------------------------------------------------------
# Image and camera


def _expected_K(intrinsic) -> np.ndarray:
    f_u, f_v, c_u, c_v = intrinsic[:4]
    # Waymo pixel coordinates (0 = left edge) -> project pixel centres (-0.5), then u' = s (u + 0.5) - 0.5
    return np.array([[SCALE * f_u, 0, SCALE * c_u - 0.5], [0, SCALE * f_v, SCALE * c_v - 0.5], [0, 0, 1]])


def _cv_to_vehicle(extrinsic) -> np.ndarray:
    return np.asarray(extrinsic) @ CV_TO_WAYMO


def test_image_and_K(serial, sims):
    ds = OccDataset(serial, split="train", classes=CLASSES)
    s = ds.store
    seg = SEGMENTS["training"][0][0]
    i = _by_frame_id(s)[f"{seg}/{T0}"]
    sample = ds.load_numpy(int(np.flatnonzero(ds._indices == i)[0]))
    assert sample["image"].shape == (640, 960, 3) and sample["image"].dtype == np.uint8
    assert tuple(sample["image_size"]) == (640, 960)
    np.testing.assert_allclose(sample["K"], _expected_K(ws.FRONT_INTRINSIC), rtol=1e-13, atol=0)  # ~10^3 px
    # the stored image is the raw one sampled where the distortion model says: stored pixel -> ray ->
    # vehicle point -> raw image (the simulator's own forward model), bilinear
    raw = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(sims[seg][0].front_jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    ).astype(np.float32)
    vv, uu = np.mgrid[20:620:37, 20:940:41]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    rays = np.linalg.solve(sample["K"], np.c_[uv, np.ones(len(uv))].T).T * 10.0
    extrinsic = ws._orthonormalise(ws.FRONT_EXTRINSIC)
    pts = transform_points(_cv_to_vehicle(extrinsic), rays)
    raw_uv = ws.project_to_camera(pts, ws.FRONT_INTRINSIC, extrinsic) - 0.5  # Waymo -> project pixels
    ok = np.isfinite(raw_uv[:, 0])
    assert ok.mean() > 0.95
    ref = cv2.remap(
        raw, raw_uv[ok, 0].astype(np.float32)[:, None], raw_uv[ok, 1].astype(np.float32)[:, None], cv2.INTER_LINEAR
    )[:, 0]
    got = sample["image"][vv.ravel()[ok], uu.ravel()[ok]].astype(np.float32)
    assert np.abs(got - ref).mean() < 2.0 and np.percentile(np.abs(got - ref), 99) < 12  # JPEG q95


def _corners(boxes: np.ndarray) -> np.ndarray:
    """(M, 7) upright boxes -> (M, 8, 3), written out here (centre + Rz(heading) (+-l/2, +-w/2, +-h/2))."""
    out = []
    for x, y, z, l, w, h, yaw in np.asarray(boxes, dtype=np.float64).reshape(-1, 7):
        signs = np.array([[sx, sy, sz] for sz in (1, -1) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        out.append(signs * [l / 2, w / 2, h / 2] @ ws._rz(yaw).T + [x, y, z])
    return np.stack(out) if out else np.zeros((0, 8, 3))


def _raw_route(points_vehicle: np.ndarray, intrinsic, extrinsic) -> np.ndarray:
    """Vehicle points -> the RAW image (distortion model) -> undistorted (iterated to 1e-9 px) -> scaled."""
    uv = ws.project_to_camera(points_vehicle, intrinsic, extrinsic) - 0.5
    f_u, f_v, c_u, c_v, *dist = intrinsic
    K_raw = np.array([[f_u, 0, c_u - 0.5], [0, f_v, c_v - 0.5], [0, 0, 1]])
    out = np.full_like(uv, np.nan)
    ok = np.isfinite(uv[:, 0])
    if ok.any():
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        pts = uv[ok].reshape(-1, 1, 2)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            und = cv2.undistortPointsIter(pts, K_raw, np.array(dist), None, K_raw, crit)
        else:  # OpenCV 5
            und = cv2.undistortPoints(pts, K_raw, np.array(dist), R=None, P=K_raw, criteria=crit)
        out[ok] = SCALE * (und.reshape(-1, 2) + 0.5) - 0.5
    return out


def _project(sample_K, cam_to_frame, points_frame) -> np.ndarray:
    pc = transform_points(invert(cam_to_frame), points_frame)
    uvw = pc @ sample_K.T
    return uvw[:, :2] / uvw[:, 2:]


def _check_boxes(sample, objects, raw_boxes: dict[str, np.ndarray], intrinsic, extrinsic, atol: float = 1e-3) -> int:
    """Sample boxes (dataset) against the raw labels through the raw calibration (a camera at one pose);
    returns boxes checked. ``atol`` in pixels: what a rolling-shutter camera's turn may add."""
    keep = np.isin(objects["class_name"], CLASSES)
    ids = objects["object_id"][keep]
    assert len(ids) == len(sample["boxes_3d"])
    checked = 0
    for k, oid in enumerate(ids):
        raw = raw_boxes[str(oid)]
        box = sample["boxes_3d"][k]
        # centre: mapped exactly, so it projects where the raw route puts the raw centre
        want = _raw_route(raw[None, :3], intrinsic, extrinsic)
        if np.all(np.isfinite(want)):
            got = _project(sample["K"], sample["cam_to_frame"], box[None, :3])
            np.testing.assert_allclose(got, want, atol=atol)
        # corners: the sample frame tilts by the camera roll, so corners move by centimetres (CONVENTIONS)
        raw_corners = _corners(raw[None])[0]
        want = _raw_route(raw_corners, intrinsic, extrinsic)
        mine = _corners(box[None])[0]
        got = _project(sample["K"], sample["cam_to_frame"], mine)
        mine_vehicle = transform_points(invert(sample["lidar_to_frame"]), mine)
        assert np.abs(mine_vehicle - raw_corners).max() < 0.05
        depth = transform_points(invert(sample["cam_to_frame"]), mine)[:, 2]
        ok = np.isfinite(want[:, 0])
        bound = 0.05 * sample["K"][0, 0] / depth[ok] + atol
        assert np.all(np.linalg.norm(got[ok] - want[ok], axis=1) < bound)
        # 2D box: the raw corners' extent in the stored image, exactly, when all eight are in view
        if ok.all():
            np.testing.assert_allclose(sample["boxes_2d"][k], np.r_[want.min(0), want.max(0)], atol=atol)
        checked += 1
    return checked


def test_boxes_project_where_the_raw_labels_do(serial, sims):
    ds = OccDataset(serial, split="train", classes=CLASSES)
    extrinsic = ws._orthonormalise(ws.FRONT_EXTRINSIC)
    checked = 0
    for j in range(len(ds)):
        sample = ds.load_numpy(j)
        seg, ts = sample["frame_id"].split("/")
        if seg == REAL_SEGMENT:
            continue
        sim = sims[seg][(int(ts) - T0) // 100_000]
        raw = {}
        for b in sim.scene.boxes:
            c = np.add(b.center, b.synced_offset) if b.synced_offset is not None else b.center
            raw[b.id] = np.array([*c, *b.size, b.heading])
        objects = ds.store.objects_of(sample["index"])
        assert list(objects["class_name"]) == ["Vehicle"]  # only the car ahead reaches into the image
        assert objects["camera_synced"].tolist() == [True]
        checked += _check_boxes(sample, objects, raw, ws.FRONT_INTRINSIC, extrinsic)
    assert checked == 5


def test_real_frame(serial, real_frame):
    fields = ("image", "objects", "depth_index", "frustum_occupancy", "voxel_occupancy")
    ds = OccDataset(serial, split="train", classes=CLASSES, fields=fields)
    j = next(j for j in range(len(ds)) if ds.store.frame_id(int(ds._indices[j])).startswith(REAL_SEGMENT))
    sample = ds.load_numpy(j)
    i = sample["index"]
    s = ds.store
    cal = real_frame.camera_calibrations[1]
    assert sample["image"].shape == (640, 960, 3)
    np.testing.assert_allclose(sample["K"], _expected_K(cal.intrinsic), rtol=1e-13, atol=0)  # ~10^3 px
    # no LiDAR points in this frame: empty arrays, labels all unknown
    assert s.read(i, "points").shape == (0, 4) and s.read(i, "laser").shape == (0,)
    assert np.all(sample["depth_index"] == -1) and np.all(sample["voxel_occupancy"] == -1)
    assert np.all(sample["frustum_occupancy"] == -1)
    assert s.matrix("lidar_origins", i).shape == (5, 3)
    objects = s.objects_of(i)
    # the 12 objects Waymo projects into FRONT (see test_waymo_frame), by class, with their LEVELs
    names, counts = np.unique(objects["class_name"], return_counts=True)
    assert dict(zip(names.tolist(), counts.tolist(), strict=True)) == {"Vehicle": 5, "Pedestrian": 3, "Sign": 4}
    assert set(objects["object_id"]) == set(real_frame.projected_lidar_labels[1].ids)
    lab = real_frame.laser_labels
    row = {oid: k for k, oid in enumerate(lab.ids)}
    idx = [row[o] for o in objects["object_id"]]
    level = np.where((lab.detection_difficulty[idx] == 2) | (lab.num_lidar_points[idx] <= 5), 2, 1)
    np.testing.assert_array_equal(objects["difficulty"], level)
    np.testing.assert_array_equal(objects["num_lidar_points"], lab.num_lidar_points[idx])
    np.testing.assert_array_equal(objects["no_points"], lab.num_lidar_points[idx] == 0)
    assert not objects["ignore"].any() and objects["no_points"].sum() == 1
    assert np.all(objects["occlusion"] == -1) and np.all((objects["truncation"] >= 0) & (objects["truncation"] <= 1))
    # the dataset returns the Vehicle/Pedestrian boxes (signs left out), ones without points included
    assert len(sample["labels"]) == 8
    raw = {oid: lab.boxes[k] for oid, k in row.items()}  # this frame has no camera_synced_box
    # the parked car's camera turns at 0.0034 rad/s during the 44 ms readout: the rolling shutter moves its
    # boxes by < 0.1 px from a one-pose camera's (exact against the official model: test_waymo_rolling_shutter)
    assert _check_boxes(sample, objects, raw, cal.intrinsic, cal.extrinsic, atol=0.1) == 8


# ----------------------------------------------------------------------------------------------------------
# Points and labels


@pytest.mark.parametrize("selection", ["camera", "grid"])
def test_points_and_labels_equal_labels_made_afresh(selection, serial, grid_serial, sims):
    """--points camera (the default) and grid store different points and the same labels: those of all the
    points."""
    store = {"camera": serial, "grid": grid_serial}[selection]
    ds = OccDataset(store, split="train", classes=CLASSES, fields=("image", "depth_index", "voxel_occupancy"))
    s = ds.store
    other = Store(grid_serial if selection == "camera" else serial)
    assert set(s.column("point_selection").tolist()) == {selection}
    config = LabelConfig.paper_default("waymo")
    checked = 0
    for j in range(len(ds)):
        sample = ds.load_numpy(j)
        seg, ts = sample["frame_id"].split("/")
        if seg == REAL_SEGMENT:
            continue
        i = sample["index"]
        sim = sims[seg][(int(ts) - T0) // 100_000]
        L = sample["lidar_to_frame"]
        origins = s.matrix("lidar_origins", i)
        # the LiDAR positions of the calibration, mapped to the sample frame
        for k, name in enumerate((1, 2, 3, 4, 5)):
            np.testing.assert_allclose(
                origins[k], transform_points(L, sim.lasers[name].extrinsic[None, :3, 3])[0], atol=1e-9
            )
        truth = ws.truth_points(sim, returns=(0,))
        pts, lasers = [], []
        for (name, _ret), (p, _o, _s, _r, _c) in sorted(truth.items()):
            pts.append(p)
            lasers.append(np.full(len(p), name - 1))
        pts, lasers = np.concatenate(pts), np.concatenate(lasers)
        pf = transform_points(L, pts)
        o = origins[lasers]
        stored = s.read(i, "points")
        laser = s.read(i, "laser")
        assert stored.dtype == np.float32 and stored.shape[1] == 4
        assert int(s.column("num_points")[i]) == len(stored) and int(s.column("num_points_raw")[i]) == len(pts)
        q = float(s.column("point_quantum")[i])  # the default of the CLI and RecordOptions: 2^-8 m
        if q > 0:
            np.testing.assert_array_equal(stored[:, :3] / q, np.round(stored[:, :3] / q))
        # stored = the truth points that can change the labels, in order: every point the test's own rule
        # keeps with 1 cm / 2 px to spare, none that it drops with 1 cm / 2 px to spare
        sure = _can_change_labels(pf, o, sample["cam_to_frame"], sample["K"], (640, 960), config, -0.01, selection)
        maybe = _can_change_labels(pf, o, sample["cam_to_frame"], sample["K"], (640, 960), config, 0.01, selection)
        assert (0.3 if selection == "grid" else 0.05) * len(pts) < sure.sum() <= maybe.sum() < len(pts)
        matched = _match_in_order(stored[:, :3], laser, pts, lasers, np.flatnonzero(maybe), atol=2e-3 + q / 2)
        assert set(np.flatnonzero(sure)) <= set(matched)
        # labels made afresh from ALL the simulation's hit points and the LiDAR positions: the points left out
        # change nothing
        fresh = labels_of(pf, o, sample["K"], (640, 960), sample["cam_to_frame"], config)
        di, vo = sample["depth_index"], sample["voxel_occupancy"]
        assert di.shape == (160, 240) and vo.shape == (360, 320, 25)
        # the stored points went through the range image as float32 (within 2 mm of the truth, + q / 2 when
        # rounded): a point that close to a voxel face may land in the neighbour (a few of 2.9 million
        # voxels); exact points change no pixel's bin, points rounded to q (the CLI's default 1/256 m) move
        # a few across a pixel or bin boundary
        # (the simulated ground is one flat plane, so rounding moves whole rows of its points across a voxel
        # face at once: ~0.05 % of the voxels; real surfaces are not aligned with the grid)
        if q == 0:
            np.testing.assert_array_equal(fresh["depth_index"], di)
            assert np.mean(fresh["voxel_occupancy"] != vo) < 1e-5
        else:
            assert np.mean(fresh["depth_index"] != di) < 0.005
            assert np.mean(fresh["voxel_occupancy"] != vo) < 1e-3
        assert (vo == 1).sum() > 100 and (vo == 0).sum() > 10_000 and (di >= 0).sum() > 100
        # ... and exactly from the stored points (what `occdata labels` and augmentations do)
        again = labels_of(
            transform_points(L, stored[:, :3].astype(np.float64)),
            origins[laser],
            sample["K"],
            (640, 960),
            sample["cam_to_frame"],
            config,
        )
        np.testing.assert_array_equal(again["depth_index"], di)
        if selection == "grid":
            np.testing.assert_array_equal(again["voxel_occupancy"], vo)
        else:  # the camera window's points alone know less free space than all the points
            assert (again["voxel_occupancy"] == 0).sum() < 0.9 * (vo == 0).sum()
        # the other selection's store: other points, the same labels
        k = int(np.flatnonzero(other.column("frame_id") == sample["frame_id"])[0])
        np.testing.assert_array_equal(other.label(k, "voxel_occupancy"), vo)
        np.testing.assert_array_equal(other.label(k, "depth_index"), di)
        assert (len(other.read(k, "points")) > len(stored)) == (selection == "camera")
        checked += 1
    assert checked == 5


def _can_change_labels(pf, o, cam_to_frame, K, size, config, grow, selection="grid"):
    """The test's own selection rule (numpy, truth points): the point projects into the image grown by half
    its size (and 200 ``grow`` px) with its depth in the depth range grown by ``grow``; or (``grid``) segment
    o -> p meets the grid grown by ``grow``."""
    lo, hi = np.asarray(config.grid.range_min) - grow, np.asarray(config.grid.range_max) + grow
    d = pf - o
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - o) / d, (hi - o) / d
    t_in = np.where(d != 0, np.minimum(ta, tb), np.where((o >= lo) & (o <= hi), -np.inf, np.inf)).max(axis=1)
    t_out = np.where(d != 0, np.maximum(ta, tb), np.where((o >= lo) & (o <= hi), np.inf, -np.inf)).min(axis=1)
    grid = np.maximum(t_in, 0) <= np.minimum(t_out, 1)
    pc = transform_points(invert(cam_to_frame), pf)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]
    h, w = size
    px = 200 * grow
    window = (z > 0) & (u > -0.5 - w / 2 - px) & (u < w - 0.5 + w / 2 + px)
    window &= (v > -0.5 - h / 2 - px) & (v < h - 0.5 + h / 2 + px)
    depth = (z >= config.bins.depth_min - grow) & (z < config.bins.depth_max + grow)
    return (window & depth) | (grid if selection == "grid" else False)


def _match_in_order(stored, stored_laser, pts, lasers, candidates, atol):
    """Indices into ``pts`` of the stored points: the stored points are a subsequence of ``pts[candidates]``
    (same laser, within ``atol``); asserts that every stored point is matched."""
    out, k = [], 0
    for j in candidates:
        if k < len(stored) and stored_laser[k] == lasers[j] and np.abs(stored[k] - pts[j]).max() <= atol:
            out.append(j)
            k += 1
    assert k == len(stored), f"{len(stored) - k} stored points are not among the candidates"
    return out


def test_second_return_and_raw_images(tmp_path, v1_root):
    store = tmp_path / "s"
    options = RecordOptions(image_scale=1.0, image_format="raw", returns=(0, 1))
    convert_waymo(v1_root, store, splits=["val"], options=options, progress=False)
    s = Store(store)
    assert "image" in s.arrays and "image_bytes" not in s.arrays
    assert s.read(0, "image").shape == (1280, 1920, 3)
    np.testing.assert_allclose(s.matrix("K", 0)[0], [ws.FRONT_INTRINSIC[0], 0, ws.FRONT_INTRINSIC[2] - 0.5])
    one = tmp_path / "one"
    convert_waymo(v1_root, one, splits=["val"], progress=False)
    assert Store(one).read(0, "points").shape[0] < s.read(0, "points").shape[0]


def test_point_quantum(tmp_path, v1_root):
    store, exact_store = tmp_path / "q", tmp_path / "exact"
    # every point (the camera window's edge would keep a rounded point and drop its exact one, or the reverse)
    for root, q in ((store, 0.001), (exact_store, 0)):
        options = RecordOptions(point_quantum=q, points="all")
        convert_waymo(v1_root, root, splits=["val"], options=options, progress=False)
    s, exact = Store(store), Store(exact_store)
    assert exact.column("point_quantum")[0] == 0
    j = int(exact.frame_indices("val")[0])
    p, p0 = s.read(0, "points"), exact.read(j, "points")
    assert s.column("point_quantum")[0] == 2.0**-10
    np.testing.assert_array_equal(p[:, :3] * 1024, np.round(p[:, :3] * 1024))  # multiples of 1/1024 m
    assert np.abs(p[:, :3] - p0[:, :3]).max() <= 2.0**-11 and np.array_equal(p[:, 3], p0[:, 3])
    config = s.label_sets["default"]
    again = labels_of(
        transform_points(s.matrix("lidar_to_frame", 0), p[:, :3]),
        s.point_origins(0, p),
        s.matrix("K", 0),
        s.image_size(0),
        s.matrix("cam_to_frame", 0),
        config,
    )
    np.testing.assert_array_equal(again["voxel_occupancy"], s.read(0, "labels/default/voxel_occupancy"))
    np.testing.assert_array_equal(again["depth_index"], s.read(0, "labels/default/depth_index"))


def test_a_flip_mirrors_each_lidars_origin_and_every_point_keeps_its_own(tmp_path, v1_root, monkeypatch):
    from occdata.errors import StoreError
    from occdata.sample_reader import read_sample
    from occdata.transforms import RandomFlip, functional

    store = tmp_path / "all"
    convert_waymo(v1_root, store, splits=["val"], options=RecordOptions(points="all"), progress=False)
    s = Store(store)
    per_point = s.point_origins(0)
    points = read_sample(s, 0, points=True)["points"]
    lidars = np.asarray(s.matrix("lidar_origins", 0)).reshape(-1, 3)
    assert len(lidars) > 1 and points.origins.shape == lidars.shape and points.laser.shape == (len(points.xyz),)
    np.testing.assert_array_equal(points.point_origins, per_point)
    flipped = functional.flip(points, int(s.image_size(0)[1]))
    assert flipped.origins.shape == lidars.shape  # L origins mirrored, not N
    np.testing.assert_array_equal(flipped.point_origins, per_point * [1.0, -1.0, 1.0])
    ds = OccDataset(store, split="val", fields=("points", "voxel_occupancy"), transforms=RandomFlip(p=1.0))
    sample = ds.load_numpy(0, epoch=0)
    np.testing.assert_array_equal(sample["point_origins"], per_point * [1.0, -1.0, 1.0])
    # a laser index naming a LiDAR the frame does not have is refused by name, not served as another's origin
    laser = s.read(0, "laser").copy()
    laser[0] = len(lidars)
    real_read = s.read
    monkeypatch.setattr(s, "read", lambda i, name: laser if name == "laser" else real_read(i, name))
    with pytest.raises(StoreError, match=f"names LiDAR {len(lidars)} of {len(lidars)}"):
        s.lidar_origins(0)


# ----------------------------------------------------------------------------------------------------------
# v2, workers, dask: the same store


def _tables_equal(a: Store, b: Store, skip: tuple[str, ...] = ()) -> None:
    for name in ("frames", "calibration", "objects"):
        ta, tb = getattr(a, name), getattr(b, name)
        cols = [c for c in ta.column_names if c not in skip]
        assert cols == [c for c in tb.column_names if c not in skip]
        for c in cols:  # numpy, so that NaN equals NaN
            np.testing.assert_array_equal(a.column(c, name), b.column(c, name), err_msg=f"{name}.{c}")


def _arrays_equal(a: Store, b: Store) -> None:
    assert len(a) == len(b) and a.arrays == b.arrays
    for i in range(len(a)):
        for name in a.arrays:
            np.testing.assert_array_equal(a.read(i, name), b.read(i, name))


def _files(store: Store) -> dict:
    return {p["name"]: {k: v for k, v in p["files"].items() if k != "part.json"} for p in store.manifest["parts"]}


def test_v2_gives_the_v1_store(tmp_path, v2_root, serial):
    store = tmp_path / "v2"
    assert main(["convert", "waymo", str(v2_root), str(store), "--one-third", "--no-progress"]) == 0
    a = Store(store)
    b = Store(serial)
    keep = [i for i in range(len(b)) if not b.frame_id(i).startswith(REAL_SEGMENT)]
    assert len(a) == len(keep) and [a.frame_id(i) for i in range(len(a))] == [b.frame_id(i) for i in keep]
    fa, fb = a.frames, b.frames.take(pa.array(keep))
    for c in fa.column_names:
        if c not in ("frame_index", "source_file", "time_of_day", "location", "weather"):
            assert fa.column(c).equals(fb.column(c)), c
    for j, i in enumerate(keep):
        for name in a.arrays:
            np.testing.assert_array_equal(a.read(j, name), b.read(i, name))
        oa, ob = a.objects_of(j), b.objects_of(i)
        for c in ("class_name", "box_3d", "box_2d", "difficulty", "num_lidar_points", "object_id"):
            np.testing.assert_array_equal(oa[c], ob[c])


def test_workers_2_equal_serial(tmp_path, v1_root, serial):
    store = tmp_path / "w2"
    assert main(["convert", "waymo", str(v1_root), str(store), "--one-third", "--workers", "2", "--no-progress"]) == 0
    a, b = Store(store), Store(serial)
    _tables_equal(a, b)
    _arrays_equal(a, b)
    assert _files(a) == _files(b)  # every array and table file of every part, byte for byte
    assert not list(Path(store).glob(".staging-*"))


def test_dask_local_equals_serial(tmp_path, v1_root, serial):
    pytest.importorskip("distributed")
    store = tmp_path / "dask"
    report = convert_waymo(v1_root, store, one_third=True, workers=2, dask="local", dask_processes=True, progress=False)
    assert report.parts_written == 4
    a, b = Store(store), Store(serial)
    _tables_equal(a, b)
    _arrays_equal(a, b)
    assert _files(a) == _files(b)


# ----------------------------------------------------------------------------------------------------------
# Resume, options, bad input


def test_resume_and_finished_store(tmp_path, v1_root, serial):
    store = tmp_path / "r"
    r1 = convert_waymo(v1_root, store, splits=["val"], one_third=True, progress=False)
    assert (r1.parts_written, r1.parts_reused) == (1, 0)
    r2 = convert_waymo(v1_root, store, one_third=True, progress=False)  # the rest, val reused
    assert (r2.parts_written, r2.parts_reused) == (3, 1)
    commit = Store(store).manifest["commit"]
    r3 = convert_waymo(v1_root, store, one_third=True, progress=False)  # finished: nothing to do
    assert (r3.parts_written, r3.parts_reused) == (0, 4) and Store(store).manifest["commit"] == commit
    _tables_equal(Store(store), Store(serial))
    _arrays_equal(Store(store), Store(serial))
    with pytest.raises(OccDataError, match="overwrite"):
        convert_waymo(v1_root, store, one_third=True, options=RecordOptions(jpeg_quality=80), progress=False)
    convert_waymo(v1_root, tmp_path / "r2", splits=["val"], progress=False)
    with pytest.raises(OccDataError, match="other options"):  # another sampling must not reuse the part
        convert_waymo(v1_root, tmp_path / "r2", val_sample_interval=2, progress=False)


def _bad_root(tmp_path: Path, case: str) -> tuple[Path, str, int]:
    """A root with one good training segment and one whose 2nd record (of 3) is bad in the way ``case`` says.

    Returns (root, bad segment, bad record number).
    """
    root = tmp_path / case
    good_seg, bad_seg = "3000000000000000001_000_000_020_000", "3000000000000000002_000_000_020_000"
    ws.write_v1(_v1_file(root / "training", good_seg), [_sim(good_seg, 0, motion=None)])
    frames = [_sim(bad_seg, k, motion=None) for k in range(3)]
    records = [f.frame.SerializeToString() for f in frames]
    path = _v1_file(root / "training", bad_seg)
    if case == "not_a_frame":
        records[1] = b"\x0a\x03abc" * 50  # decodes as protobuf bytes of field 1, but is no Frame
    elif case == "no_front_camera":
        records[1] = _sim(bad_seg, 1, motion=None, with_front_camera=False).frame.SerializeToString()
    elif case == "range_image_shape":
        f = frames[1].frame
        top = next(c for c in f.context.laser_calibrations if c.name == 1)
        top.beam_inclinations[:] = list(top.beam_inclinations)[:-1]
        records[1] = f.SerializeToString()
    write_tfrecord(path, records)
    if case in ("crc", "truncated"):
        spans = scan_records(path)
        data = bytearray(path.read_bytes())
        if case == "crc":
            data[spans[1].data_offset + 100] ^= 0xFF
        else:
            data = data[: spans[1].data_offset + 1000]
        path.write_bytes(bytes(data))
    return root, bad_seg, 2


BAD_CASES = {
    "truncated": "truncated",
    "crc": "CRC mismatch",
    "not_a_frame": "not a Waymo Frame",
    "no_front_camera": "FRONT camera",
    "range_image_shape": "64 rows but the calibration lists 63",
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input(tmp_path, capsys, case):
    root, bad_seg, record = _bad_root(tmp_path, case)
    store = tmp_path / f"{case}-store"
    assert main(["convert", "waymo", str(root), str(store), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert BAD_CASES[case] in err and bad_seg in err and f".tfrecord, record {record}: " in err, err
    assert ", line " not in err and "; --skip-bad converts the rest and records what it skipped" in err
    # nothing half-written: no manifest, no part of the bad segment, no scratch left
    with pytest.raises(Exception, match="manifest|committed|store"):
        Store(store)
    assert not list(store.glob(f"gen-*/parts/train-{bad_seg}")) and not list(store.glob(".staging-*"))
    # --skip-bad converts the rest and records what it skipped
    assert main(["convert", "waymo", str(root), str(store), "--no-progress", "--skip-bad"]) == 0
    s = Store(store)
    skipped = s.manifest["skipped"]
    assert len(skipped) == 1 and skipped[0]["segment"] == bad_seg and BAD_CASES[case] in skipped[0]["reason"]
    frames = s.frames.to_pydict()
    by_seg = {}
    for seg, k in zip(frames["sequence"], frames["frame_in_segment"], strict=True):
        by_seg.setdefault(seg, []).append(k)
    if case == "truncated":  # the file cannot be framed: the segment is left out, and retried next time
        assert bad_seg not in by_seg and "frame_index" not in skipped[0]
    else:  # a bad frame: the others of its segment are kept
        assert by_seg[bad_seg] == [0, 2] and skipped[0]["frame_index"] == 1
    assert len(by_seg) == 1 + (case != "truncated")


def test_bad_input_with_workers(tmp_path, capsys):
    root, bad_seg, record = _bad_root(tmp_path, "crc")
    store = tmp_path / "store"
    assert main(["convert", "waymo", str(root), str(store), "--no-progress", "--workers", "2"]) == 1
    err = capsys.readouterr().err
    assert "CRC mismatch" in err and bad_seg in err and f"record {record}" in err, err
    assert not list(store.glob(f"gen-*/parts/train-{bad_seg}")) and not list(store.glob(".staging-*"))
    assert not (store / "manifest.json").exists()


def test_testing_split_without_labels(tmp_path):
    root = tmp_path / "root"
    for folder, seg in (
        ("training", "6000000000000000001_000_000_020_000"),
        ("testing", "7000000000000000001_000_000_020_000"),
    ):
        frames = [_sim(seg, k, motion=None) for k in range(2)]
        if folder == "testing":
            for f in frames:
                del f.frame.laser_labels[:]
        ws.write_v1(_v1_file(root / folder, seg), frames)
    store = tmp_path / "s"
    assert main(["convert", "waymo", str(root), str(store), "--no-progress"]) == 0
    s = Store(store)
    assert s.manifest["splits"] == {"test": 2, "train": 2}
    ds = OccDataset(store, split="test", classes=CLASSES)
    sample = ds[1]
    assert sample["boxes_3d"].shape == (0, 7) and sample["labels"].shape == (0,)
    voxels = unpack_voxel_occupancy(sample["voxel_occupancy_packed"], ds.label_config.grid.shape)
    assert tuple(sample["image"].shape) == (3, 640, 960) and (voxels == 1).any()


def test_no_split_folder(tmp_path, sims):
    seg = SEGMENTS["validation"][0][0]
    (tmp_path / "flat").mkdir()
    ws.write_v1(tmp_path / "flat" / "x.tfrecord", sims[seg])
    assert main(["convert", "waymo", str(tmp_path / "flat"), str(tmp_path / "s"), "--no-progress"]) == 1
    assert not (tmp_path / "s").exists() or not list((tmp_path / "s").glob("manifest.json"))


def test_labels_refuses_a_set_the_selected_points_cannot_give(tmp_path, serial, grid_serial, v1_root, capsys):
    """A default store (--points camera) keeps only the camera window's points: `occdata labels` refuses every
    set, naming the fix. A --points grid store keeps the points its own label set needs: `occdata labels` makes
    a set inside it (same ray origin, smaller grid, narrower depth range) and refuses any other; with
    --points all every forward set is made."""
    camera = tmp_path / "camera"
    shutil.copytree(serial, camera, symlinks=True)
    inside = ["--grid", "2", "40.4", "-12.8", "12.8", "-2", "2", "--depth-max", "40", "--label-set", "near"]
    capsys.readouterr()
    assert main(["labels", str(camera), *inside, "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "cannot make label set" in err and "--points grid" in err and "camera window" in err, err
    assert len(Store(camera).label_sets) == 1
    store = tmp_path / "grid"
    shutil.copytree(grid_serial, store, symlinks=True)
    s = Store(store)
    assert set(s.column("point_selection").tolist()) == {"grid"} and float(s.column("camera_margin")[0]) == 0.5
    larger = ["--grid", "-40", "80", "-40", "40", "-4", "4", "--voxel-size", "0.2"]
    capsys.readouterr()
    assert main(["labels", str(store), *larger, "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "cannot make label set" in err and "--points all" in err and str(store) in err
    assert main(["labels", str(store), "--ray-origin", "camera", "--no-progress"]) == 1
    assert len(Store(store).label_sets) == 1  # nothing added
    assert main(["labels", str(store), *inside, "--no-progress"]) == 0
    s = Store(store)
    assert set(s.label_sets) == {"default", "near"}
    # the covered set equals the same set made at conversion from all the points (the converter's own path)
    near = s.label_sets["near"]
    full = tmp_path / "near-at-conversion"
    convert_waymo(v1_root, full, splits=["val"], label_config=near, progress=False)
    f = Store(full)
    for j in range(len(f)):
        i = int(np.flatnonzero(s.column("frame_id") == f.column("frame_id")[j])[0])
        np.testing.assert_array_equal(s.label(i, "voxel_occupancy", "near"), f.label(j, "voxel_occupancy"))
        np.testing.assert_array_equal(s.label(i, "depth_index", "near"), f.label(j, "depth_index"))
    everything = tmp_path / "all"
    args = ["convert", "waymo", str(v1_root), str(everything), "--splits", "val", "--points", "all", "--no-progress"]
    assert main(args) == 0
    assert main(["labels", str(everything), *larger, "--no-progress"]) == 0


def test_camera_points_refuse_a_grid_a_flip_cannot_reverse(tmp_path, v1_root):
    """--points camera keeps too few points to make a voxel grid again: a label set whose grid a flip cannot
    mirror by reversing Y is refused before anything is written; --points grid converts it."""
    import dataclasses

    from occdata.labels.voxel_grid import VoxelGrid

    paper = LabelConfig.paper_default("waymo")
    lopsided = dataclasses.replace(paper, grid=VoxelGrid((2.0, -19.2, -2.0), (59.6, 32.0, 2.0), 0.16))
    with pytest.raises(OccDataError, match=r"not symmetric.*--points grid"):
        convert_waymo(v1_root, tmp_path / "s", splits=["val"], label_config=lopsided, progress=False)
    assert not (tmp_path / "s").exists()
    options = RecordOptions(points="grid")
    convert_waymo(v1_root, tmp_path / "g", splits=["val"], label_config=lopsided, options=options, progress=False)
    assert Store(tmp_path / "g").label_sets["default"].grid == lopsided.grid


def test_voxel_recompute_refused_on_camera_points(serial, grid_serial):
    """A flip that recomputes the voxel grid needs every ray that meets the grid: on a --points camera store
    (the default) the dataset refuses with the fix; on a --points grid store it gives the reversed grid."""
    from occdata.transforms import RandomFlip

    flip = RandomFlip(p=1.0)
    fields = ("voxel_occupancy",)
    camera = OccDataset(serial, split="val", classes=CLASSES, fields=fields, transforms=flip, recompute_voxels=True)
    with pytest.raises(ValueError, match="--points camera.*--points grid"):
        camera.load_numpy(0)
    grid = OccDataset(grid_serial, split="val", classes=CLASSES, fields=fields, transforms=flip, recompute_voxels=True)
    plain = OccDataset(grid_serial, split="val", classes=CLASSES, fields=fields, transforms=RandomFlip(p=1.0))
    again, reversed_ = grid.load_numpy(0)["voxel_occupancy"], plain.load_numpy(0)["voxel_occupancy"]
    assert (again == 0).sum() > 10_000
    np.testing.assert_array_equal(again, reversed_)
    # the default flip (reversal) serves camera stores: the same grid as the grid store's
    np.testing.assert_array_equal(
        OccDataset(serial, split="val", classes=CLASSES, fields=fields, transforms=RandomFlip(p=1.0)).load_numpy(0)[
            "voxel_occupancy"
        ],
        reversed_,
    )


def test_camera_at_its_exposure_pose(tmp_path):
    """Frames whose FRONT camera exposes 50 ms after the LiDAR timestamp while the car moves: by default the
    store's camera is the one at the exposure (whose projection agrees with the simulated camera projections:
    tests/test_waymo_frame.py), --camera-at-frame-time keeps the calibration's. The stored points are
    frame-time vehicle coordinates either way; the sample frame follows the camera."""
    from occdata.converters.waymo.frame import WAYMO_CAM_TO_OPENCV

    seg = "8000000000000000001_000_000_020_000"
    sims = [_sim(seg, k, camera_delay=0.05) for k in range(2)]
    root = tmp_path / "root"
    ws.write_v1(_v1_file(root / "validation", seg), sims)
    a, b = tmp_path / "exposure", tmp_path / "frame-time"
    assert main(["convert", "waymo", str(root), str(a), "--no-progress"]) == 0
    assert main(["convert", "waymo", str(root), str(b), "--no-progress", "--camera-at-frame-time"]) == 0
    sa, sb = Store(a), Store(b)
    extrinsic = np.asarray(sims[0].cameras[1][1])
    for i in range(2):
        moved = sa.matrix("vehicle_to_image_time", i)
        assert np.abs(moved[:3, 3]).max() > 0.4  # ~0.5 m of ego motion
        vehicle_to_cam = {s: invert(s.matrix("cam_to_frame", i)) @ s.matrix("lidar_to_frame", i) for s in (sa, sb)}
        np.testing.assert_allclose(vehicle_to_cam[sa], WAYMO_CAM_TO_OPENCV @ invert(extrinsic) @ moved, atol=1e-9)
        np.testing.assert_allclose(vehicle_to_cam[sb], WAYMO_CAM_TO_OPENCV @ invert(extrinsic), atol=1e-9)
    assert not np.array_equal(sa.label(0, "depth_index"), sb.label(0, "depth_index"))
    assert sa.manifest["extra"]["options"]["camera_at_exposure"] is True
    assert sb.manifest["extra"]["options"]["camera_at_exposure"] is False
    # v2 Parquet carries the image pose too: the same store
    ws.write_v2(tmp_path / "v2" / "validation", sims)
    assert main(["convert", "waymo", str(tmp_path / "v2"), str(tmp_path / "v2-store"), "--no-progress"]) == 0
    sv = Store(tmp_path / "v2-store")
    for c in ("cam_to_frame", "lidar_to_frame", "vehicle_to_image_time", "K"):
        np.testing.assert_array_equal(sv.matrix(c), sa.matrix(c), err_msg=c)
    for name in sa.arrays:
        np.testing.assert_array_equal(sv.read(1, name), sa.read(1, name), err_msg=name)


def test_info_describes_the_store(serial, capsys):
    """`occdata info` names the dataset, splits, classes, label set, the conversion's options and arrays."""
    s = Store(serial)
    capsys.readouterr()
    assert main(["info", str(serial)]) == 0
    out = capsys.readouterr().out
    splits = ", ".join(f"{k} {v}" for k, v in sorted(s.manifest["splits"].items()))
    assert f"frames     {len(s)}: {splits}" in out
    assert "dataset    waymo" in out and "grid 360x320x25 of 0.16 m" in out and "rays from lidar" in out
    assert "points camera" in out and "camera_at_exposure True" in out and "intensity_bits 7" in out
    assert "point_quantum 0.00390625" in out and "labels/default/voxel_occupancy" in out


# ----------------------------------------------------------------------------------------------------------
# Refused before the store's folder is touched


def test_dask_without_the_extra_leaves_no_folder(tmp_path, capsys, shared_data, monkeypatch):
    root = tmp_path / "root"
    shutil.copy(
        shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord", _v1_file(root / "training", REAL_SEGMENT)
    )
    monkeypatch.setitem(__import__("sys").modules, "distributed", None)  # `import distributed` raises ImportError
    store = tmp_path / "store"
    assert main(["convert", "waymo", str(root), str(store), "--dask", "local", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "--dask needs the 'dask' extra" in err and "Traceback" not in err, err
    assert not store.exists()  # no .lock, no gen-0001/: info would call it an interrupted conversion


def test_a_store_of_another_dataset_says_what_it_holds(tmp_path, capsys, shared_data, kitti_sample_store):
    root = tmp_path / "root"
    shutil.copy(
        shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord", _v1_file(root / "training", REAL_SEGMENT)
    )
    store = tmp_path / "store"
    shutil.copytree(kitti_sample_store, store, symlinks=True)
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    assert main(["convert", "waymo", str(root), str(store), "--no-progress"]) == 1
    err = capsys.readouterr().err
    kitti_source = Store(kitti_sample_store).manifest["extra"]["source"]
    assert (
        f"{store} holds a finished conversion of {kitti_source} (kitti); this run converts {root.resolve()} "
        "(waymo v1); use --overwrite to replace it"
    ) in err, err
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before


def test_skip_bad_counts_frames_and_camera_samples_apart(tmp_path, capsys):
    """Two cameras a frame: a record that fails its CRC check is one frame and two samples; a frame without
    the FRONT camera one frame and one sample (its FRONT_LEFT sample is converted)."""
    root = tmp_path / "root"
    crc_seg, no_front_seg = "3000000000000000001_000_000_020_000", "3000000000000000002_000_000_020_000"
    write_tfrecord(
        _v1_file(root / "training", crc_seg),
        [_sim(crc_seg, k, motion=None).frame.SerializeToString() for k in range(2)],
    )
    path = _v1_file(root / "training", crc_seg)
    data = bytearray(path.read_bytes())
    data[scan_records(path)[1].data_offset + 100] ^= 0xFF
    path.write_bytes(bytes(data))
    no_front = [_sim(no_front_seg, k, motion=None, with_front_camera=k != 1) for k in range(2)]
    write_tfrecord(_v1_file(root / "training", no_front_seg), [f.frame.SerializeToString() for f in no_front])
    ts = no_front[1].frame.timestamp_micros
    store = tmp_path / "store"
    args = ["convert", "waymo", str(root), str(store), "--cameras", "FRONT,FRONT_LEFT", "--no-progress", "--skip-bad"]
    assert main(args) == 0
    out = capsys.readouterr().out
    offset = scan_records(path)[1].offset
    assert out.splitlines()[-3:] == [
        "skipped 3 camera samples of 2 frames, for 2 reasons:",
        f"  2  training/*.tfrecord: segment {crc_seg} (train): CRC mismatch in the data of the record at byte "
        f"{offset}  (train/{crc_seg} frame index 1/FRONT, train/{crc_seg} frame index 1/FRONT_LEFT)",
        f"  1  training/*.tfrecord: segment {no_front_seg} (train): the frame has no calibration of the FRONT "
        f"camera  (train/{no_front_seg}/{ts}/FRONT)",
    ]
    s = Store(store)
    assert len(s) == 5  # 2 + 2 of the good frames, FRONT_LEFT of the frame without FRONT
    assert sorted(k["camera"] for k in s.skipped) == ["FRONT", "FRONT", "FRONT_LEFT"]
    assert all(", record 2: " in k["reason"] for k in s.skipped)


def test_the_real_frame_without_lidar_is_named_as_an_empty_view(serial, capsys):
    """The real v1 frame's range images are empty: its sample is converted and named, the simulated ones not."""
    s = Store(serial)
    real = [s.frame_id(i) for i in range(len(s)) if s.frame_id(i).startswith(REAL_SEGMENT)]
    assert len(real) == 1
    assert s.empty_views == [
        {"split": "train", "frame_id": real[0], "label_set": "default", "empty": ["depth_index", "voxel_occupancy"]}
    ]
    assert main(["info", str(serial)]) == 0
    assert capsys.readouterr().out.splitlines()[-2:] == [
        "empty view 1 sample with no LiDAR point in view:",
        f"  1  label set default: depth index all -1, voxel grid all unknown  (train/{real[0]})",
    ]
