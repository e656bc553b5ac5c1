"""The FRONT camera's rolling shutter in the stored image labels (issue 14), on simulated frames with motion.

The simulated frames (``occdata.synth.waymo``) get the real FRONT camera's timing (LEFT_TO_RIGHT readout:
trigger to readout done 46.5 ms, exposure 2.6 ms) and a velocity of 15 m/s forward with a yaw rate of 0.3
rad/s. The expected labels are made from the official model's projections: each stored point's world
position projected by ``camera_model.world_to_image`` (the official ``WorldToImage``, checked against the op
itself in benchmarks/camera_model_reference.py), undistorted to its ray, and placed at its depth at capture
time; the depth-index kernel then bins them as it bins any point. A second conversion with
``--global-shutter`` gives the labels of a one-pose camera.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference_labels import affine_terms

from occdata.cli.labels import frame_labels
from occdata.cli.main import main
from occdata.converters.waymo import frame as F
from occdata.converters.waymo.range_image import point_camera_projection
from occdata.converters.waymo.rolling_shutter import CAPTURE_TIME_QUANTUM
from occdata.converters.waymo.v1 import read_v1_frames
from occdata.dataset import OccDataset
from occdata.formats import waymo_protos as wp
from occdata.geometry import transform_points
from occdata.geometry import waymo_camera as cm
from occdata.labels.depth_index import depth_index_map, depth_map
from occdata.store import Store
from occdata.synth import waymo as ws
from occdata.transforms import RandomFlip

SEGMENT = "9000000000000000001_000_000_020_000"
T0 = 1_553_735_853_462_203
SPEED, YAW_RATE = 15.0, 0.3


def _root(tmp, speed: float, yaw_rate: float):
    sims = [
        ws.with_readout(
            ws.simulate_frame(top_width=600, side_shape=(12, 40), segment=SEGMENT, timestamp_micros=T0 + 100_000 * k),
            speed,
            yaw_rate,
        )
        for k in range(2)
    ]
    root = tmp / "root"
    (root / "validation").mkdir(parents=True)
    ws.write_v1(root / "validation" / f"segment-{SEGMENT}_with_camera_labels.tfrecord", sims)
    return root


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rolling")
    out = {}
    for name, speed, yaw in (("moving", SPEED, YAW_RATE), ("static", 0.0, 0.0)):
        root = _root(tmp / name, speed, yaw)
        for shutter in ("rolling", "global"):
            store = tmp / name / shutter
            extra = ["--global-shutter"] if shutter == "global" else []
            assert main(["convert", "waymo", str(root), str(store), "--points", "all", "--no-progress", *extra]) == 0
            out[(name, shutter)] = store
        out[(name, "root")] = root
    return out


def _official_points_cv(store: Store, i: int, frame, camera: str = "FRONT") -> np.ndarray:
    """Store row i's points where the official model's rolling-shutter projection into ``camera`` of
    ``frame`` puts them, in the OpenCV image camera at each point's capture (x right, y down, z forward)."""
    name = wp.CameraName[camera]  # the frame's calibrations and images are keyed by the camera's number
    calib, image = frame.camera_calibrations[name], frame.images[name]
    inputs = cm.camera_model_inputs(calib, image)
    points = store.read(i, "points")[:, :3].astype(np.float64)
    world = transform_points(np.asarray(frame.pose), points)
    uv = cm.world_to_image(world, **inputs, check_visible=False)
    q, _t, _ok = cm.camera_points_at_capture(world, **inputs, check_visible=False)
    seen = (uv[:, 2] > 0) & np.isfinite(q[:, 0])
    u_n, v_n = cm.image_to_direction(inputs["intrinsic"], uv[seen, 0], uv[seen, 1])
    depth = q[seen, 0]  # Waymo camera x: the depth at capture time
    return np.stack([u_n * depth, v_n * depth, depth], axis=1)  # OpenCV: x right, y down, z forward


def _official_depth_index(store: Store, i: int, frame) -> np.ndarray:
    """The depth index made from the official model's projections of frame i's stored points."""
    config = store.label_sets[store.default_label_set]
    points_cv = _official_points_cv(store, i, frame)
    return depth_index_map(points_cv, store.matrix("K", i), store.image_size(i), config.stride, config.bins)


def test_depth_map_is_that_of_the_official_projections(stores):
    """The sparse depth map of a moving rolling-shutter sample: each point at its capture, where the official
    camera model projects it, its depth at that time; plain and flipped."""
    store = Store(stores[("moving", "rolling")])
    frames = list(read_v1_frames(next((stores[("moving", "root")] / "validation").glob("*.tfrecord"))))
    plain = OccDataset(store.root, split="val", fields=("depth_map",))
    flipped = OccDataset(store.root, split="val", fields=("depth_map",), transforms=RandomFlip(p=1.0))
    for i, frame in enumerate(frames):
        official = depth_map(_official_points_cv(store, i, frame), store.matrix("K", i), store.image_size(i))
        got = plain.load_numpy(i)["depth_map"]
        assert got.dtype == np.float32 and got.shape == store.image_size(i) and (got > 0).sum() > 2000
        assert np.array_equal(got > 0, official > 0), f"frame {i}: {((got > 0) != (official > 0)).sum()} pixels"
        np.testing.assert_allclose(got, official, rtol=1e-6, atol=0)
        # a flip mirrors the image and the scene: the same depths, each pixel u at W - 1 - u
        np.testing.assert_allclose(flipped.load_numpy(i, epoch=0)["depth_map"][:, ::-1], official, rtol=1e-6, atol=0)


def test_stored_labels_are_those_of_the_official_projections(stores):
    store = Store(stores[("moving", "rolling")])
    frames = list(read_v1_frames(next((stores[("moving", "root")] / "validation").glob("*.tfrecord"))))
    assert len(store) == len(frames) == 2
    for i, frame in enumerate(frames):
        stored = store.label(i, "depth_index")
        official = _official_depth_index(store, i, frame)
        assert (stored >= 0).sum() > 500
        assert np.array_equal(stored, official), f"frame {i}: {(stored != official).sum()} cells differ"
        # the stored times are the solved ones rounded to the quantum (the labels above are made from them)
        t = store.read(i, "capture_time").astype(np.float64)
        seen = np.isfinite(t)
        assert seen.sum() > 500 and np.array_equal(
            t[seen] / CAPTURE_TIME_QUANTUM, np.round(t[seen] / CAPTURE_TIME_QUANTUM)
        )
        world = transform_points(np.asarray(frame.pose), store.read(i, "points")[seen, :3].astype(np.float64))
        solved = cm.capture_times(world, **cm.camera_model_inputs(frame.camera_calibrations[1], frame.images[1]))
        assert np.abs(t[seen] - solved).max() <= CAPTURE_TIME_QUANTUM / 2


def test_labels_differ_from_the_global_shutter_near_the_sides(stores):
    rolling, glob = Store(stores[("moving", "rolling")]), Store(stores[("moving", "global")])
    for i in range(len(rolling)):
        a, b = rolling.label(i, "depth_index"), glob.label(i, "depth_index")
        assert a.shape == b.shape
        differ, labelled = a != b, (a >= 0) | (b >= 0)
        assert differ.sum() > 0.05 * labelled.sum(), (differ.sum(), labelled.sum())
        W = a.shape[1]
        q = W // 4

        def share(cols: slice, differ=differ, labelled=labelled) -> float:
            return differ[:, cols].sum() / max(1, labelled[:, cols].sum())

        middle = share(slice(q + q // 2, W - q - q // 2))  # the yaw rate moves the centre too, less
        assert share(slice(0, q)) > middle + 0.2 and share(slice(W - q, W)) > middle + 0.2
        # the voxel grid keeps the physical points: the same in both
        assert np.array_equal(rolling.label(i, "voxel_occupancy"), glob.label(i, "voxel_occupancy"))


def test_a_static_vehicle_gives_the_global_shutter_labels_exactly(stores):
    rolling, glob = Store(stores[("static", "rolling")]), Store(stores[("static", "global")])
    for i in range(len(rolling)):
        assert np.array_equal(rolling.label(i, "depth_index"), glob.label(i, "depth_index"))
        t = rolling.read(i, "capture_time")
        seen = t[np.isfinite(t)]
        # the readout spans the image (~44 ms; the camera window beyond the image extrapolates it)
        assert len(seen) > 500 and seen.min() < -0.015 and seen.max() > 0.015 and np.all(np.abs(seen) < 0.1)
        assert np.array_equal(rolling.matrix("camera_velocity", i), np.zeros(3))
    # the global-shutter store records no motion: its capture times are 0 where the camera looks
    t = glob.read(0, "capture_time")
    assert np.all(t[np.isfinite(t)] == 0)


def test_relabel_and_the_dataset_make_the_stored_labels_again(stores):
    store = Store(stores[("moving", "rolling")])
    config = store.label_sets[store.default_label_set]
    for i in range(len(store)):
        assert np.array_equal(frame_labels(store, i, config)["depth_index"], store.label(i, "depth_index"))
    plain = OccDataset(store.root, split="val", fields=("depth_index",))
    # a flip mirrors the image points with the points: twice is the identity
    flipped = OccDataset(store.root, split="val", fields=("depth_index",), transforms=RandomFlip(p=1.0))
    a = np.asarray(flipped[0]["depth_index"])
    assert a.shape == np.asarray(plain[0]["depth_index"]).shape and (a >= 0).sum() > 500


def test_box_centres_project_where_the_official_model_sees_them(stores):
    """A box's centre in the store projects, with the sample's K, to the official model's projection of the
    (camera-synced) box centre: the camera's motion up to the centre's capture time is in the stored box."""
    for name in ("moving", "static"):
        store = Store(stores[(name, "rolling")])
        frames = list(read_v1_frames(next((stores[(name, "root")] / "validation").glob("*.tfrecord"))))
        checked = 0
        for i, frame in enumerate(frames):
            inputs = cm.camera_model_inputs(frame.camera_calibrations[1], frame.images[1])
            obj = store.objects_of(i)
            centres_vehicle = np.asarray(obj["box_3d_vehicle"])[:, :3]  # Waymo's (synced) box, as given
            uv = cm.world_to_image(transform_points(np.asarray(frame.pose), centres_vehicle), **inputs)
            ok = uv[:, 2] > 0
            u_n, v_n = cm.image_to_direction(inputs["intrinsic"], uv[ok, 0], uv[ok, 1])
            K = store.matrix("K", i)
            official = np.stack([K[0, 0] * u_n + K[0, 2], K[1, 1] * v_n + K[1, 2]], axis=1)
            centre_cam = transform_points(np.linalg.inv(store.matrix("cam_to_frame", i)), obj["box_3d"][ok, :3])
            stored = centre_cam[:, :2] / centre_cam[:, 2:3] @ K[:2, :2].T + K[:2, 2]
            np.testing.assert_allclose(stored, official, atol=1e-3)
            checked += int(ok.sum())
        assert checked >= 2


def test_the_simulated_camera_projections_are_the_rolling_shutter_model(stores):
    """The simulator's camera-projection channels (``ws.with_readout``) are the official model's pixels, as the
    dataset's are: the rolling-shutter projection of each LiDAR point lands in its stored pixel, while the
    one-pose projection misses it by several pixels at the image's sides."""
    root = stores[("moving", "root")]
    frame = next(iter(read_v1_frames(next((root / "validation").glob("*.tfrecord")))))
    pc = F.lidar_points(frame)
    stored = point_camera_projection(pc.camera_projection, 1)  # the pixel's index = its floor coordinate
    seen = np.isfinite(stored[:, 0])
    assert seen.sum() > 1000
    inputs = cm.camera_model_inputs(frame.camera_calibrations[1], frame.images[1])
    world = transform_points(np.asarray(frame.pose), pc.xyz[seen].astype(np.float64))
    rolling = cm.world_to_image(world, **inputs)
    assert np.all(rolling[:, 2] > 0) and np.array_equal(np.floor(rolling[:, :2]), stored[seen])
    one_pose = cm.world_to_image(world, **{**inputs, "rolling_shutter_direction": cm.GLOBAL_SHUTTER})
    side = np.abs(stored[seen, 0] - inputs["width"] / 2) > 0.4 * inputs["width"]
    near = np.linalg.norm(pc.xyz[seen], axis=1) < 25.0
    miss = np.abs(one_pose[:, 0] - rolling[:, 0])
    assert (side & near).sum() > 50 and np.median(miss[side & near]) > 3.0


@pytest.fixture(scope="module")
def five_cameras(tmp_path_factory, shared_data):
    """A moving rolling-shutter segment seen by all five cameras (the real frame's calibrations), converted
    with ``--cameras all --points all``: (store, the segment's frames)."""
    from test_machine_settings import _add_cameras

    from occdata.formats.tfrecord import iter_records_with_spans

    real = shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
    ((_, data),) = list(iter_records_with_spans(real))
    real_frame = wp.Frame()
    real_frame.ParseFromString(data)
    calibrations = real_frame.context.camera_calibrations
    sims = [
        ws.with_readout(
            _add_cameras(
                ws.simulate_frame(
                    top_width=240, side_shape=(12, 40), segment=SEGMENT, timestamp_micros=T0 + 100_000 * k
                ),
                calibrations,
            ),
            SPEED,
            YAW_RATE,
        )
        for k in range(2)
    ]
    root = tmp_path_factory.mktemp("five") / "root"
    (root / "validation").mkdir(parents=True)
    tfrecord = root / "validation" / f"segment-{SEGMENT}_with_camera_labels.tfrecord"
    ws.write_v1(tfrecord, sims)
    store = root.parent / "store"
    args = ["convert", "waymo", str(root), str(store), "--cameras", "all", "--points", "all", "--no-progress"]
    assert main(args) == 0
    return Store(store), list(read_v1_frames(tfrecord))


def test_depth_map_of_every_camera_is_that_of_the_official_projections(five_cameras):
    store, frames = five_cameras
    ds = OccDataset(store.root, split="val", fields=("depth_map",))
    cameras = store.column("camera").astype(str)
    assert sorted(set(cameras)) == ["FRONT", "FRONT_LEFT", "FRONT_RIGHT", "SIDE_LEFT", "SIDE_RIGHT"]
    for position, row in enumerate(ds.indices):
        frame = frames[int(store.column("frame_in_segment")[row])]
        points_cv = _official_points_cv(store, int(row), frame, cameras[row])
        official = depth_map(points_cv, store.matrix("K", int(row)), store.image_size(int(row)))
        got = ds.load_numpy(position)["depth_map"]
        assert (got > 0).sum() > 200, cameras[row]
        assert np.array_equal(got > 0, official > 0), f"{cameras[row]}: {((got > 0) != (official > 0)).sum()} px"
        np.testing.assert_allclose(got, official, rtol=1e-6, atol=0, err_msg=cameras[row])


def test_export_camera_points_project_with_one_pose_where_the_official_model_puts_them(five_cameras, tmp_path):
    """``occdata export kitti --camera-points``: a KITTI pipeline projecting the exported velodyne with the
    exported calib (one pose) gets each camera's rolling-shutter depth labels: the official model's pixels and
    depths, and the store's depth index; without the option it does not."""
    store, frames = five_cameras
    config = store.label_sets[store.default_label_set]
    for option in (["--camera-points"], []):
        out = tmp_path / f"out{len(option)}"
        assert main(["export", "kitti", str(store.root), str(out), "--no-progress", *option]) == 0
        ids = dict(line.split(" ", 1) for line in (out / "frame_ids.txt").read_text().splitlines())
        fids = [store.frame_id(k) for k in range(len(store))]
        differ = 0
        for kid, fid in ids.items():
            i = fids.index(fid)
            calib = {}
            for line in (out / "training" / "calib" / f"{kid}.txt").read_text().splitlines():
                if ":" in line:
                    key, values = line.split(":", 1)
                    calib[key] = np.array(values.split(), dtype=float)
            P2, Tr = calib["P2"].reshape(3, 4), calib["Tr_velo_to_cam"].reshape(3, 4)
            velo = np.fromfile(out / "training" / "velodyne" / f"{kid}.bin", dtype="<f4").reshape(-1, 4)
            cam = affine_terms(Tr, velo[:, :3])  # term by term: the same bits on every machine
            got = depth_index_map(cam, P2[:, :3], store.image_size(i), config.stride, config.bins)
            stored = store.label(i, "depth_index")
            differ += int((got != stored).sum())
            if option:
                camera = str(store.column("camera")[i])
                frame = frames[int(store.column("frame_in_segment")[i])]
                official = depth_map(_official_points_cv(store, i, frame, camera), P2[:, :3], store.image_size(i))
                ours = depth_map(cam, P2[:, :3], store.image_size(i))
                assert np.array_equal(ours > 0, official > 0), camera
                np.testing.assert_allclose(ours, official, rtol=1e-6, atol=0, err_msg=camera)
                assert (stored >= 0).sum() > 200
        if option:
            assert differ == 0
        else:
            assert differ > 100  # the stored points projected with one pose miss the moving camera's labels
    # one KITTI frame per camera sample, of the cameras asked for
    out = tmp_path / "two"
    assert main(["export", "kitti", str(store.root), str(out), "--cameras", "FRONT", "SIDE_LEFT", "--no-progress"]) == 0
    exported = [line.split(" ", 1)[1] for line in (out / "frame_ids.txt").read_text().splitlines()]
    held = store.column("camera").astype(str)
    assert exported == [store.frame_id(i) for i in range(len(store)) if held[i] in ("FRONT", "SIDE_LEFT")]
    assert len(exported) == 4 and len(list((out / "training" / "image_2").iterdir())) == 4
