"""The rolling-shutter camera model (``occdata.geometry.waymo_camera``), without TensorFlow.

The official op itself is compared in ``benchmarks/camera_model_reference.py`` (a separate venv with the wheel);
here: the one-pose limits, the capture-time equation, the reference-frame points, an analytic case per
direction, and a small set of the op's outputs recorded by that script.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from tolerance import assert_close, tolerance

from occdata.converters.waymo.frame import WAYMO_CAM_TO_OPENCV, undistort_points
from occdata.geometry import waymo_camera as cm
from occdata.geometry.fixed_order import matmul

RECORDED = Path(__file__).parent / "data" / "waymo_camera_model_official.npz"

# The FRONT calibration and pose of waymo-open-dataset's camera_model_ops_test.py; the timing of the real
# frame's FRONT camera (trigger 25.4 ms before the pose, readout done 21.1 ms after, 2.56 ms exposure).
INTRINSIC = np.array([2055.55614936, 2055.55614936, 939.657469886, 641.072182194, 0.032316008498, -0.321412482553,
                      0.000793258395371, -0.000625749354133, 0.0])  # fmt: skip
EXTRINSIC = np.array([
    [0.999892684989, -0.00599320840002, 0.0133678704017, 1.53891424471],
    [0.00604223652133, 0.999975156055, -0.0036302411765, -0.0236339408393],
    [-0.0133457814992, 0.00371062343188, 0.999904056092, 2.11527057298],
    [0.0, 0.0, 0.0, 1.0],
])  # fmt: skip
POSE = np.array([
    [-0.913574384152, -0.406212760482, -0.0193141875914, -4069.03497872],
    [0.406637479491, -0.913082565675, -0.0304333457449, 11526.3118079],
    [-0.00527303457417, -0.0356569976572, 0.999350175676, 86.504],
    [0.0, 0.0, 0.0, 1.0],
])  # fmt: skip
TS = 1553640277.26
W, H = 1920, 1280


def camera(direction=cm.LEFT_TO_RIGHT, velocity=(0.0,) * 6, intrinsic=INTRINSIC, **kw) -> dict:
    args = dict(
        intrinsic=intrinsic, extrinsic=EXTRINSIC, width=W, height=H, rolling_shutter_direction=direction,
        pose=POSE, velocity=np.asarray(velocity, dtype=np.float64), pose_timestamp=TS, shutter=0.00256,
        trigger_time=TS - 0.0254, readout_done_time=TS + 0.0211,
    )  # fmt: skip
    args.update(kw)
    return args


def moving(direction=cm.LEFT_TO_RIGHT, **kw) -> dict:
    """15 m/s along the heading, a 0.3 rad/s yaw rate (and small roll and pitch rates)."""
    return camera(direction, np.r_[POSE[:3, :3] @ [15.0, 0.0, 0.0], 0.01, -0.02, 0.3], **kw)


def view_points(n=400, depth=(5.0, 60.0), seed=0, margin=0.0, intrinsic=INTRINSIC) -> np.ndarray:
    """World points whose one-pose rays hit the image (within ``margin`` of its size), depths in ``depth``."""
    rng = np.random.default_rng(seed)
    f_u, f_v, c_u, c_v = intrinsic[:4]
    x = rng.uniform(*depth, n)
    u = rng.uniform(-margin * W, (1 + margin) * W, n)
    v = rng.uniform(-margin * H, (1 + margin) * H, n)
    q = np.stack([x, -(u - c_u) / f_u * x, -(v - c_v) / f_v * x], axis=1)
    T = POSE @ EXTRINSIC
    return q @ T[:3, :3].T + T[:3, 3]


def one_pose_camera_points(p: np.ndarray) -> np.ndarray:
    """Points in the camera frame at pose_timestamp, as the model computes them (``R0^T (p - c0)``, in the
    model's fixed-order arithmetic)."""
    T = matmul(POSE, EXTRINSIC)
    return matmul(p - T[:3, 3], T[:3, :3])


def residual(model: cm.CameraModel, q: np.ndarray, t_h: np.ndarray) -> np.ndarray:
    """The capture-time equation of camera_model.cc: t_h - k * (normalised coordinate) + t_pose_offset."""
    s = -(q[:, 1] if model.horizontal else q[:, 2]) / q[:, 0]
    return t_h - model.readout_time_factor * s + model.t_pose_offset


def capture_time_tolerance(model: cm.CameraModel, p: np.ndarray, q: np.ndarray, ulps: float) -> float:
    """The error (s) a capture time carries from the rounding of the world points ``p`` (N, 3), m: ``ulps`` ULPs of
    their largest coordinate (kilometres from the origin) in the camera points ``q`` (N, 3), m, moved through the
    normalised coordinate s = -q_y / q_x (or -q_z / q_x) into the time k s (k: ``readout_time_factor``, s)."""
    s = np.abs(q[:, 1:] / q[:, :1]).max()
    return abs(model.readout_time_factor) * (1.0 + s) / np.abs(q[:, 0]).min() * tolerance(p, ulps)


def test_static_vehicle_is_the_pinhole_with_distortion():
    p = view_points()
    for direction in (cm.TOP_TO_BOTTOM, cm.LEFT_TO_RIGHT, cm.BOTTOM_TO_TOP, cm.RIGHT_TO_LEFT):
        uv = cm.world_to_image(p, **camera(direction))
        np.testing.assert_array_equal(uv, cm.camera_to_image(one_pose_camera_points(p), INTRINSIC, W, H))
        assert uv[:, 2].all()
    # and the one-pose model is OpenCV's distortion model with K of Waymo's pixel coordinates
    q = one_pose_camera_points(p)
    K = np.array([[INTRINSIC[0], 0, INTRINSIC[2]], [0, INTRINSIC[1], INTRINSIC[3]], [0, 0, 1.0]])
    cv, _ = cv2.projectPoints((q @ WAYMO_CAM_TO_OPENCV[:3, :3].T).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K,
                              INTRINSIC[4:9])  # fmt: skip
    np.testing.assert_allclose(uv[:, :2], cv.reshape(-1, 2), rtol=1e-12, atol=0)  # ~10^3 px: relative


def test_global_shutter_ignores_the_motion():
    p = view_points()
    kw = moving(cm.GLOBAL_SHUTTER)
    uv = cm.world_to_image(p, **kw)
    np.testing.assert_array_equal(cm.capture_times(p, **kw), 0.0)
    q, t_h, ok = cm.camera_points_at_capture(p, **kw)
    # the global shutter's q is R0^T p - R0^T c0 (Eigen's inverse), the helper's R0^T (p - c0): the two
    # roundings differ by a few ULPs of the world coordinates (kilometres from the origin), not of q
    np.testing.assert_allclose(q, one_pose_camera_points(p), rtol=0, atol=16 * np.finfo(float).eps * np.abs(p).max())
    np.testing.assert_array_equal(uv, cm.camera_to_image(q, INTRINSIC, W, H))  # the one-pose projection of q
    assert ok.all() and not t_h.any()


@pytest.mark.parametrize("direction", [cm.TOP_TO_BOTTOM, cm.LEFT_TO_RIGHT, cm.BOTTOM_TO_TOP, cm.RIGHT_TO_LEFT])
def test_capture_time_solves_the_model_equation(direction):
    p = view_points(depth=(3.0, 80.0), seed=direction)
    kw = moving(direction)
    model = cm.prepare_projection(**kw)
    # the op's solve: its own stopping rule (|f| <= 1e-5 s before its last step), reached in its 4 steps
    # beyond a few metres (its derivative is off, see camera_model.py)
    q, t_h, ok = cm.camera_points_at_capture(p, model)
    assert ok.mean() > 0.9
    assert np.abs(residual(model, q[ok & (q[:, 0] > 5.0)], t_h[ok & (q[:, 0] > 5.0)])).max() < 1e-5
    np.testing.assert_array_equal(t_h, cm.capture_times(p, model))
    # solved exactly
    q, t_h, ok = cm.camera_points_at_capture(p, model, exact=True)
    assert np.abs(residual(model, q[ok], t_h[ok])).max() <= capture_time_tolerance(model, p[ok], q[ok], ulps=16)
    assert 0.010 < np.abs(t_h[ok]).max() < 0.030  # the readout is 43 ms
    # ... where the op's solve converges, the op's projection is the exact one (points beyond 10 m)
    far = ok & (q[:, 0] > 10.0)
    diff = cm.world_to_image(p[far], model) - cm.world_to_image(p[far], model, exact=True)
    assert np.abs(diff[:, :2]).max() < 2e-3


def test_without_distortion_the_pixel_gives_back_the_capture_time():
    """The model's time is linear in the undistorted normalised coordinate; without distortion that is the
    pixel's column (row), so the pixel's time (GetPixelTimestamp) is the point's capture time."""
    pinhole = np.r_[INTRINSIC[:4], np.zeros(5)]
    p = view_points(intrinsic=pinhole)
    for direction in (cm.TOP_TO_BOTTOM, cm.LEFT_TO_RIGHT, cm.BOTTOM_TO_TOP, cm.RIGHT_TO_LEFT):
        # times relative to the pose (a Unix time in float64 resolves only 0.24 us)
        kw = moving(direction, intrinsic=pinhole, pose_timestamp=0.0, trigger_time=-0.0254, readout_done_time=0.0211)
        uv = cm.world_to_image(p, **kw, exact=True)
        t_h = cm.capture_times(p, **kw, exact=True)
        t_pix = cm.pixel_times(uv[:, 0], uv[:, 1], direction, W, H, 0.00256, -0.0254, 0.0211)
        q = cm.camera_points_at_capture(p, **kw, exact=True)[0]
        assert np.abs(t_pix - t_h).max() <= capture_time_tolerance(cm.prepare_projection(**kw), p, q, ulps=16)
        # and image_to_world (which times the pixel) inverts world_to_image: exactly without rotation, to
        # (t w)^2 ~ 6e-5 of the depth with it (it undoes the first-order rotation with its transpose)
        for w, tol in ((0.0, 1e-6), (1.0, 5e-3)):
            kw["velocity"] = np.r_[kw["velocity"][:3], 0.01 * w, -0.02 * w, 0.3 * w]
            uv = cm.world_to_image(p, **kw, exact=True)
            depth = cm.camera_points_at_capture(p, **kw, exact=True)[0][:, 0]
            back = cm.image_to_world(np.c_[uv[:, :2], depth], **kw)
            np.testing.assert_allclose(back, p, atol=tol, rtol=0)
    # with Waymo's distortion the two times differ (by < 1 ms in the image)
    kw = moving()
    uv = cm.world_to_image(p, **kw)
    t_pix = cm.pixel_times(uv[:, 0], uv[:, 1], cm.LEFT_TO_RIGHT, W, H, kw["shutter"], -0.0254, 0.0211)
    assert 1e-5 < np.abs(t_pix - cm.capture_times(p, **kw)).max() < 1e-3


@pytest.mark.parametrize("direction", [cm.TOP_TO_BOTTOM, cm.LEFT_TO_RIGHT, cm.BOTTOM_TO_TOP, cm.RIGHT_TO_LEFT])
def test_reference_frame_points_give_the_rolling_shutter_projection(direction):
    p = view_points(seed=10 + direction, margin=0.05)
    kw = moving(direction)
    uv = cm.world_to_image(p, **kw, check_visible=False)
    q, t_h, ok = cm.camera_points_at_capture(p, **kw, check_visible=False)
    # the one-pose model on the reference-frame points is the rolling-shutter projection
    np.testing.assert_array_equal(cm.camera_to_image(q, INTRINSIC, W, H, check_visible=False), uv)
    np.testing.assert_array_equal(ok, uv[:, 2] > 0)
    # the store's way: OpenCV camera frame, pinhole K of the undistorted image (project pixels: Waymo's - 0.5)
    K = np.array([[INTRINSIC[0], 0, INTRINSIC[2] - 0.5], [0, INTRINSIC[1], INTRINSIC[3] - 0.5], [0, 0, 1.0]])
    pc = q @ WAYMO_CAM_TO_OPENCV[:3, :3].T @ K.T
    cam = SimpleNamespace(K_raw=K, K=K, distortion=INTRINSIC[4:9])
    np.testing.assert_allclose(pc[:, :2] / pc[:, 2:], undistort_points(uv[:, :2] - 0.5, cam), atol=1e-6, rtol=0)
    # the point is displaced by the inverse of the camera's motion from pose_timestamp to t_h (first order, as
    # the model): q - q0 = -t_h ([w]x q0 + R0^T v_cam) + t_h^2 [w]x R0^T v_cam, w in the camera frame
    model = cm.prepare_projection(**kw)
    q0 = one_pose_camera_points(p)
    vel = model.R0.T @ model.vel_cam
    w = model.omega_cam
    expected = -t_h[:, None] * (np.cross(w, q0) + vel) + (t_h**2)[:, None] * np.cross(w, vel)
    assert_close(q - q0, expected, ulps=512, scale=np.abs(p).max())  # m: ULPs of the world coordinates, ~12 km
    assert 0.3 < np.abs(q - q0).max() < 0.7  # 15 m/s over ~25 ms, and the yaw


def test_the_store_recipe_on_the_real_front_camera(shared_data):
    """The real frame's FRONT camera at 15 m/s and 0.3 rad/s: sample-frame points ``cam_to_frame @
    WAYMO_CAM_TO_OPENCV @ q`` projected with the undistorted image's K (``front_camera(at_exposure=True)``, the
    camera at pose_timestamp) land where the rolling-shutter projection lands after undistortion."""
    from dataclasses import replace

    from occdata.converters.waymo.frame import front_camera
    from occdata.converters.waymo.v1 import read_v1_frames

    (frame,) = list(read_v1_frames(shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord", decode_lidar=False))
    calib, image = frame.camera_calibrations[1], frame.images[1]
    image = replace(image, velocity=np.r_[image.pose[:3, :3] @ [15.0, 0.0, 0.0], 0.0, 0.0, 0.3])
    cam = front_camera(frame, at_exposure=True)
    kw = cm.camera_model_inputs(calib, image)
    rng = np.random.default_rng(3)
    x = rng.uniform(4.0, 70.0, 500)
    f_u, f_v, c_u, c_v = calib.intrinsic[:4]
    q0 = np.stack([x, -(rng.uniform(0, 1920, 500) - c_u) / f_u * x, -(rng.uniform(0, 1280, 500) - c_v) / f_v * x], 1)
    T = image.pose @ calib.extrinsic
    p = q0 @ T[:3, :3].T + T[:3, 3]
    uv = cm.world_to_image(p, **kw)
    q, _, ok = cm.camera_points_at_capture(p, **kw)
    assert ok.mean() > 0.9
    sample = (q @ WAYMO_CAM_TO_OPENCV[:3, :3].T) @ cam.cam_to_frame[:3, :3].T + cam.cam_to_frame[:3, 3]
    frame_to_cam = np.linalg.inv(cam.cam_to_frame)
    pc = (sample @ frame_to_cam[:3, :3].T + frame_to_cam[:3, 3]) @ cam.K.T
    expected = undistort_points(uv[ok, :2] - 0.5, cam)
    np.testing.assert_allclose(pc[ok, :2] / pc[ok, 2:], expected, atol=1e-5, rtol=0)
    # while the one-pose points are up to tens of pixels away
    pc0 = q0 @ WAYMO_CAM_TO_OPENCV[:3, :3].T @ cam.K.T
    assert np.abs(pc0[ok, :2] / pc0[ok, 2:] - expected).max() > 10.0


def _forward_scene(direction: int) -> dict:
    """Pure forward translation at 15 m/s: camera = vehicle = world axes at pose_timestamp, no distortion,
    40 ms readout, pose_timestamp at the principal point's time (so the image centre is not moved)."""
    intrinsic = np.array([2000.0, 2000.0, 960.0, 640.0, 0, 0, 0, 0, 0])
    t_pp = float(cm.pixel_times(960.0, 640.0, direction, W, H, 0.002, 0.0, 0.042)) if direction != 5 else 0.001
    return dict(
        intrinsic=intrinsic, extrinsic=np.eye(4), width=W, height=H, rolling_shutter_direction=direction,
        pose=np.eye(4), velocity=np.array([15.0, 0, 0, 0, 0, 0]), pose_timestamp=t_pp, shutter=0.002,
        trigger_time=0.0, readout_done_time=0.042,
    )  # fmt: skip


@pytest.mark.parametrize("direction", [1, 2, 3, 4, 5])
def test_each_direction_moves_the_projection_the_right_way(direction):
    kw = _forward_scene(direction)
    d, f, v = 10.0, 2000.0, 15.0
    # one-pose pixels: left, right, top, bottom edges and the centre (u, v in pixels), all at depth d
    pix = np.array([[10.0, 640.0], [1910.0, 640.0], [960.0, 10.0], [960.0, 1270.0], [960.0, 640.0]])
    p = np.stack([np.full(5, d), -(pix[:, 0] - 960.0) / f * d, -(pix[:, 1] - 640.0) / f * d], axis=1)
    glob = cm.world_to_image(p, **dict(kw, rolling_shutter_direction=cm.GLOBAL_SHUTTER))
    assert_close(glob[:, :2], pix, ulps=256)  # pixels, up to 1910
    exact = cm.world_to_image(p, **kw, exact=True)
    op = cm.world_to_image(p, **kw)
    np.testing.assert_allclose(op[:, :2], exact[:, :2], atol=2e-3, rtol=0)  # the op's 4 steps
    shift = exact[:, :2] - pix
    if direction == cm.GLOBAL_SHUTTER:
        np.testing.assert_array_equal(shift, 0.0)
        return
    # analytic: t = k * n (n the normalised coordinate along the readout, k = +-readout * f / size) and
    # n = n0 * d / (d - v t): v k n^2 - d n + d n0 = 0
    horizontal = direction in (cm.LEFT_TO_RIGHT, cm.RIGHT_TO_LEFT)
    size = W if horizontal else H
    k = (1.0 if direction in (cm.LEFT_TO_RIGHT, cm.TOP_TO_BOTTOM) else -1.0) * 0.040 * f / size
    axis = 0 if horizontal else 1
    n0 = (pix[:, axis] - (960.0, 640.0)[axis]) / f
    n = (d - np.sqrt(d * d - 4.0 * v * k * d * n0)) / (2.0 * v * k)
    t = k * n
    np.testing.assert_allclose(cm.capture_times(p, **kw, exact=True), t, atol=1e-12, rtol=0)
    along = pix[:, axis] + f * (n - n0)
    # the point moved along the readout by the camera's advance, the other coordinate scaled by d / (d - v t)
    np.testing.assert_allclose(exact[:, axis], along, atol=1e-6, rtol=0)
    other = 1 - axis
    c_other = (960.0, 640.0)[other]
    scaled = (pix[:, other] - c_other) * d / (d - v * t)
    np.testing.assert_allclose(exact[:, other] - c_other, scaled, atol=1e-6, rtol=0)
    # the direction: the edge read first is seen from farther back (nearer the centre), the edge read last
    # from closer (farther out): both edges move with the readout; the centre and the orthogonal edges stay
    sign = 1.0 if direction in (cm.LEFT_TO_RIGHT, cm.TOP_TO_BOTTOM) else -1.0
    ends = [0, 1] if horizontal else [2, 3]
    mid = [2, 3, 4] if horizontal else [0, 1, 4]
    assert np.all(sign * shift[ends, axis] > 15.0)  # 17-20 px at 10 m, 15 m/s, a 40 ms readout
    assert_close(shift[mid], 0.0, ulps=1024, scale=W)  # differences of pixels up to ~W


def test_invalid_points():
    kw = moving()
    T = POSE @ EXTRINSIC
    behind = T[:3, :3] @ [-5.0, 1.0, 0.0] + T[:3, 3]
    wide = T[:3, :3] @ [10.0, 30.0, 0.0] + T[:3, 3]  # radial distortion factor far below 0.8
    outside = T[:3, :3] @ [20.0, 12.0, 0.0] + T[:3, 3]  # in front, distortion in bounds, left of the image
    uv = cm.world_to_image(np.stack([behind, wide, outside]), **kw, check_visible=False)
    np.testing.assert_array_equal(uv[0], [-1.0, -1.0, 0.0])
    assert uv[1, 2] == 0 and abs(np.hypot(uv[1, 0] - INTRINSIC[2], uv[1, 1] - INTRINSIC[3]) - np.hypot(W, H)) < 1e-6
    assert uv[2, 2] == 1 and uv[2, 0] < 0
    assert cm.world_to_image(outside[None], **kw)[0, 2] == 0  # check_visible (default)
    q, t_h, ok = cm.camera_points_at_capture(np.stack([behind, outside]), **kw)
    assert np.isnan(q[0]).all() and np.isnan(t_h[0]) and not ok.any()
    with pytest.raises(ValueError, match="direction"):
        cm.world_to_image(outside[None], **camera(direction=0))


def test_recorded_official_outputs():
    """The official op's outputs, recorded by ``python benchmarks/camera_model_reference.py --record
    tests/data/waymo_camera_model_official.npz`` (waymo-open-dataset-tf-2-12-0 1.6.7, TensorFlow 2.13 CPU,
    ``py_camera_model_ops.world_to_image`` in float64): 64 points each of the real FRONT calibration and pose
    at 15 m/s and 0.4 rad/s (``real_FRONT_moving``) and of one random camera per direction (``synth_*_0``)."""
    with np.load(RECORDED) as d:
        names = [str(n) for n in d["names"]]
        assert len(names) == 6
        for name in names:
            cim, md = d[f"{name}__camera_image_metadata"], d[f"{name}__metadata"]
            uv = cm.world_to_image(
                d[f"{name}__points"], d[f"{name}__intrinsic"], d[f"{name}__extrinsic"], int(md[0]), int(md[1]),
                int(md[2]), cim[:16].reshape(4, 4), cim[16:22], *cim[22:26], check_visible=False,
            )  # fmt: skip
            op = d[f"{name}__official_uv"]
            valid = op[:, 2] > 0
            assert valid.sum() >= 56
            np.testing.assert_array_equal(uv[:, 2], op[:, 2])
            np.testing.assert_allclose(uv[valid, :2], op[valid, :2], atol=1e-3, rtol=0)
