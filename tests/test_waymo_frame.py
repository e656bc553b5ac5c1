"""FRONT-camera geometry on the REAL frame (image, calibration, boxes, 2D boxes, LEVELs, FOV) and on
simulated frames (LiDAR projection against the camera projections stored with the points)."""

from __future__ import annotations

import numpy as np
import pytest
from tolerance import assert_close

from occdata.converters.waymo import frame as F
from occdata.converters.waymo.model import Source
from occdata.converters.waymo.range_image import point_camera_projection
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame, read_v1_frames
from occdata.errors import InputError
from occdata.formats.tfrecord import write_tfrecord
from occdata.geometry import box_corners, invert, transform_points
from occdata.synth import waymo as ws


@pytest.fixture(scope="module")
def real(shared_data):
    path = shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
    (frame,) = list(read_v1_frames(path))
    return frame


@pytest.fixture(scope="module")
def cam(real):
    return F.front_camera(real)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_front_camera_geometry(real, cam):
    cal = real.camera_calibrations[1]
    f_u, f_v, c_u, c_v = cal.intrinsic[:4]
    np.testing.assert_allclose(cam.K, [[f_u, 0, c_u - 0.5], [0, f_v, c_v - 0.5], [0, 0, 1]])
    assert (cam.width, cam.height) == (1920, 1280)
    R = cam.vehicle_to_cam[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    # Waymo camera x (forward) is OpenCV z: the vehicle's forward axis is nearly the optical axis
    assert (R @ [1.0, 0, 0])[2] > 0.999
    # sample frame: y = 0 is the camera's vertical plane x_cam = 0, exactly
    np.testing.assert_allclose(cam.cam_to_frame[1], [-1.0, 0, 0, 0], atol=1e-15)
    # ... and it is within a degree of the vehicle frame, the origin at the vehicle origin's height
    Rl = cam.lidar_to_frame[:3, :3]
    assert np.degrees(np.arccos((np.trace(Rl) - 1) / 2)) < 1.0
    origin = cam.lidar_to_frame[:3, 3]
    assert abs(origin[0]) < 1e-9 and abs(origin[2]) < 1e-9 and abs(origin[1]) < 0.1
    # the camera centre sits 1.5 m ahead, 2.1 m up, on the frame's plane y = 0
    c = cam.cam_to_frame[:3, 3]
    assert abs(c[1]) < 1e-12 and 1.4 < c[0] < 1.7 and 2.0 < c[2] < 2.2


def test_undistortion(real, cam):
    img = F.decode_jpeg(cam.jpeg, real.source)
    assert img.shape == (1280, 1920, 3)
    m1, m2 = cam.undistortion_maps()
    out = F.undistort_image(img, (m1, m2))
    assert out.shape == img.shape and out.dtype == np.uint8
    # the maps are the forward distortion model evaluated at the undistorted pixel centres
    grid = np.stack(np.meshgrid(np.arange(0, 1920, 97), np.arange(0, 1280, 83)), axis=-1).reshape(-1, 2)
    raw = F.distort_points(grid.astype(float), cam)
    np.testing.assert_allclose(raw[:, 0], m1[grid[:, 1], grid[:, 0]], atol=2e-3)
    np.testing.assert_allclose(raw[:, 1], m2[grid[:, 1], grid[:, 0]], atol=2e-3)
    np.testing.assert_allclose(F.undistort_points(raw, cam), grid, atol=1e-6)
    # with 'keep', barely any undistorted pixel needs a source outside the raw image (< 0.1 %, < 1 px)
    outside = np.maximum.reduce([-0.5 - m1, m1 - 1919.5, -0.5 - m2, m2 - 1279.5])
    assert np.mean(outside > 0) < 1e-3 and outside.max() < 1.0
    K0 = F.undistorted_intrinsics(real.camera_calibrations[1], "alpha0")
    assert abs(K0[0, 0] - cam.K[0, 0]) / cam.K[0, 0] < 0.02


def test_labels_match_the_datasets_projected_labels(real, cam):
    lab = F.front_labels(real.laser_labels, cam)
    assert len(lab) == 75
    proj = real.projected_lidar_labels[1]
    fov_ids = {lab.ids[i] for i in np.flatnonzero(lab.in_fov)}
    assert len(fov_ids) == 12 and fov_ids == set(proj.ids)  # exactly the objects Waymo projects into FRONT
    ref = {i: b - 0.5 for i, b in zip(proj.ids, proj.boxes, strict=True)}  # Waymo pixels -> project pixels
    for k in np.flatnonzero(lab.in_fov):
        theirs = ref[lab.ids[k]]
        # their box lives in the distorted image: map its outline into the undistorted one
        t = np.linspace(0, 1, 64)
        x1, y1, x2, y2 = theirs
        outline = np.concatenate(
            [
                np.stack([x1 + t * (x2 - x1), np.full_like(t, y1)], 1),
                np.stack([x1 + t * (x2 - x1), np.full_like(t, y2)], 1),
                np.stack([np.full_like(t, x1), y1 + t * (y2 - y1)], 1),
                np.stack([np.full_like(t, x2), y1 + t * (y2 - y1)], 1),
            ]
        )
        und = F.undistort_points(outline, cam)
        theirs_u = np.clip(np.r_[und.min(0), und.max(0)], -0.5, [1919.5, 1279.5, 1919.5, 1279.5])
        assert _iou(lab.boxes_2d[k], theirs_u) > 0.95
        # and in the raw image: my corners through the distortion model against their box
        corners = transform_points(cam.vehicle_to_cam, box_corners(lab.boxes_vehicle[k : k + 1]).reshape(-1, 3))
        if np.all(corners[:, 2] > 0.5):
            uv = corners @ cam.K.T
            raw = F.distort_points(uv[:, :2] / uv[:, 2:], cam)
            mine_raw = np.clip(np.r_[raw.min(0), raw.max(0)], -0.5, [1919.5, 1279.5, 1919.5, 1279.5])
            assert np.abs(mine_raw - theirs).max() < 0.5  # px: the dataset projects the same 8 corners


def test_boxes_in_the_sample_frame(real, cam):
    lab = F.front_labels(real.laser_labels, cam)
    b = real.laser_labels.boxes
    assert_close(lab.boxes_3d[:, :3], transform_points(cam.lidar_to_frame, b[:, :3]), ulps=256)  # m, up to ~70
    np.testing.assert_array_equal(lab.boxes_3d[:, 3:6], b[:, 3:6])
    dyaw = np.angle(np.exp(1j * (lab.boxes_3d[:, 6] - b[:, 6])))
    assert np.abs(np.degrees(dyaw)).max() < 1.0
    # corners move by a few centimetres at most (CONVENTIONS.md 'Boxes')
    mapped = transform_points(cam.lidar_to_frame, box_corners(b).reshape(-1, 3)).reshape(-1, 8, 3)
    near = np.linalg.norm(b[:, :2], axis=1) < 50
    assert np.abs(box_corners(lab.boxes_3d) - mapped)[near].max() < 0.05
    # inverse: the sample-frame centres map back to the labels
    assert_close(transform_points(invert(cam.lidar_to_frame), lab.boxes_3d[:, :3]), b[:, :3], ulps=256)


def test_levels_classes_and_zero_points(real, cam):
    lab = F.front_labels(real.laser_labels, cam)
    det = real.laser_labels.detection_difficulty
    n = real.laser_labels.num_lidar_points
    np.testing.assert_array_equal(lab.level == F.LEVEL_2, (det == 2) | (n <= 5))
    assert np.sum(lab.level == F.LEVEL_2) == 20 and np.sum(lab.level == F.LEVEL_1) == 55
    assert np.sum(lab.zero_points) == 2 and np.all(lab.level[lab.zero_points] == F.LEVEL_2)
    assert set(lab.class_names) == {"vehicle", "pedestrian", "sign", "cyclist"}
    assert lab.class_names.count("vehicle") == 37
    fov = lab.select(lab.in_fov)
    assert len(fov) == 12 and np.all(fov.in_fov) and np.all(np.isfinite(fov.boxes_2d))
    assert not lab.synced.any()  # this frame predates camera_synced_box


def test_camera_synced_box_is_used(cam):
    sim = ws.simulate_frame(motion=None, top_width=64, side_shape=(8, 16))
    src = Source("<sim>", 1)
    wf = frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src)
    lab = F.front_labels(wf.laser_labels, F.front_camera(wf))
    assert lab.synced.tolist() == [True, False, False, False]
    np.testing.assert_allclose(lab.boxes_vehicle[0, :3], np.add(sim.scene.boxes[0].center, (0.2, 0, 0)))
    unsynced = F.front_labels(wf.laser_labels, F.front_camera(wf), use_synced=False)
    np.testing.assert_allclose(unsynced.boxes_vehicle[0, :3], sim.scene.boxes[0].center)
    assert lab.in_fov.tolist() == [True, False, False, False]  # only the car ahead is in the FRONT image


def test_2d_boxes_clipping_and_fov():
    K = np.array([[1000.0, 0, 499.5], [0, 1000.0, 299.5], [0, 0, 1]])

    def corners(center, size):  # axis-aligned box in camera coordinates, box_corners order
        c = box_corners(np.array([[*center, *size, 0.0]]))
        return c

    ahead = corners((0, 0, 10), (2, 2, 2))
    straddling = corners((0, 0, 0.5), (2, 1, 4))  # z from -1.5 to 2.5: partly behind the camera
    behind = corners((0, 0, -5), (2, 2, 2))
    aside = corners((30, 0, 5), (1, 1, 1))  # far right, out of view
    around = corners((0, 0, 0), (50, 50, 50))  # the camera inside a huge box: covers the whole view
    boxes, in_image = F.boxes_2d_from_corners(np.concatenate([ahead, straddling, behind, aside, around]), K, 1000, 600)
    np.testing.assert_allclose(boxes[0], [499.5 - 111.11, 299.5 - 111.11, 499.5 + 111.11, 299.5 + 111.11], atol=0.01)
    assert in_image.tolist() == [True, True, False, False, True]
    assert boxes[1, 1] == -0.5 and boxes[1, 3] == 599.5  # clamped to the image
    assert np.isnan(boxes[2]).all()


def test_frame_without_front_camera(tmp_path, shared_data):
    good = ws.simulate_frame(motion=None, top_width=64, side_shape=(8, 16))
    bad = ws.simulate_frame(motion=None, top_width=64, side_shape=(8, 16), with_front_camera=False)
    path = tmp_path / "nofront.tfrecord"
    write_tfrecord(path, [good.frame.SerializeToString(), bad.frame.SerializeToString()])
    frames = list(read_v1_frames(path))
    F.front_camera(frames[0])
    with pytest.raises(InputError, match="FRONT") as e:
        F.front_camera(frames[1])
    assert e.value.path == str(path) and e.value.line == 2
    (stripped,) = list(read_v1_frames(shared_data / "waymo" / "v1" / "mmdet3d_val.tfrecord"))
    with pytest.raises(InputError, match="no FRONT camera image") as e:
        F.front_camera(stripped)
    assert e.value.line == 1


def test_lidar_projection_agrees_with_the_stored_camera_projection():
    """Simulated only: the camera projections here are the simulation's own (OpenCV distortion model,
    floor of Waymo's left-edge coordinates), not Waymo's rolling-shutter projections."""
    sim = ws.simulate_frame(top_width=400)
    src = Source("<sim>", 1)
    wf = frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src)
    cam = F.front_camera(wf)
    pc = F.lidar_points(wf)
    cp_px = point_camera_projection(pc.camera_projection, 1)
    seen = np.isfinite(cp_px[:, 0])
    assert seen.sum() > 1000
    uv, depth = F.project_points(pc.xyz[seen].astype(np.float64), cam)
    assert np.all(depth > 0)
    stored = F.undistort_points(cp_px[seen], cam)
    err = np.linalg.norm(uv - stored, axis=1)
    # pixel quantisation: <= 0.5 px per axis in the raw image, stretched a little by the undistortion
    assert err.max() < 0.8 and err.mean() < 0.45


def test_camera_at_exposure_sees_static_points_where_the_image_shows_them(real):
    """The real frame is parked (image pose == frame pose); give its FRONT image the pose of a car that moved
    0.8 m forward, 0.1 m left and turned 0.6 degrees between the LiDAR timestamp and the exposure. A static
    world point, seen by the camera at the exposure, must land where the stored matrices put the point's
    frame-time vehicle coordinates (``at_exposure=True``); with the calibration alone it misses by pixels."""
    import dataclasses

    from occdata.geometry import invert, transform_points

    a = np.radians(0.6)
    moved = np.eye(4)
    moved[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    moved[:3, 3] = [0.8, 0.1, 0.0]
    frame_pose = np.asarray(real.pose, dtype=np.float64)
    image = real.images[1]
    images = dict(real.images)
    images[1] = dataclasses.replace(image, pose=frame_pose @ moved)
    moving = dataclasses.replace(real, images=images)
    rng = np.random.default_rng(0)
    # static world points 4-60 m ahead, inside the picture
    p_vehicle = np.stack([rng.uniform(4, 60, 500), rng.uniform(-8, 8, 500), rng.uniform(-1.5, 3, 500)], axis=1)
    p_world = transform_points(frame_pose, p_vehicle)
    cal = real.camera_calibrations[1]
    truth_cam = transform_points(F.WAYMO_CAM_TO_OPENCV @ invert(cal.extrinsic) @ invert(frame_pose @ moved), p_world)
    for at_exposure, bound in ((True, 1e-6), (False, None)):
        cam = F.front_camera(moving, at_exposure=at_exposure)
        # inv(pose moved) pose: translations of ~42 km from the world origin that cancel
        assert_close(cam.vehicle_to_image_time, invert(moved), ulps=256, scale=np.abs(frame_pose[:3, 3]).max())
        # what a converter stores: points by lidar_to_frame, the camera by cam_to_frame and K
        p_cam = transform_points(invert(cam.cam_to_frame) @ cam.lidar_to_frame, p_vehicle)
        uv = (p_cam @ cam.K.T)[:, :2] / p_cam[:, 2:3]
        uv_truth = (truth_cam @ cam.K.T)[:, :2] / truth_cam[:, 2:3]
        err = np.linalg.norm(uv - uv_truth, axis=1)
        if bound is not None:
            assert err.max() < bound
            np.testing.assert_allclose(cam.cam_to_frame[1], [-1.0, 0, 0, 0], atol=1e-15)  # the frame's plane y=0
        else:
            assert np.median(err) > 5.0  # the ego motion, uncorrected
    assert np.allclose(F.front_camera(real, at_exposure=True).vehicle_to_cam, F.front_camera(real).vehicle_to_cam)


@pytest.mark.parametrize("delay", [0.0, 0.05])
def test_projection_agrees_with_the_stored_projection_of_a_moving_camera(delay):
    """Simulated: the vehicle moves at 10 m/s turning at 0.3 rad/s, and the cameras expose ``delay`` s after
    the frame timestamp (their projections are those of the cameras at the exposure; global shutter). The
    camera placed at its exposure pose projects the LiDAR points where the stored projections are, to their
    integer quantisation; the calibration alone is off by the ego motion."""
    sim = ws.simulate_frame(top_width=400, camera_delay=delay)
    src = Source("<sim>", 1)
    wf = frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src)
    pc = F.lidar_points(wf)
    cp_px = point_camera_projection(pc.camera_projection, 1)
    seen = np.isfinite(cp_px[:, 0])
    errors = {}
    for at_exposure in (True, False):
        cam = F.front_camera(wf, at_exposure=at_exposure)
        uv, depth = F.project_points(pc.xyz[seen].astype(np.float64), cam)
        stored = F.undistort_points(cp_px[seen], cam)
        errors[at_exposure] = np.linalg.norm(uv - stored, axis=1)
    assert seen.sum() > 1000
    assert errors[True].max() < 0.8 and errors[True].mean() < 0.45  # the stored pixels' quantisation
    if delay:
        assert np.median(errors[False]) > 3.0  # 0.5 m of ego motion, uncorrected
    else:  # the same camera (up to the rounding of inv(image pose) @ frame pose)
        np.testing.assert_allclose(errors[False], errors[True], atol=1e-6)
