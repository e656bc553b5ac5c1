"""Camera and sample-frame geometry on the real KITTI calibrations and labels (CONVENTIONS.md).

Box corners through the sample frame project where KITTI's own corners and P2 put them; the label
conversion round-trips; cam_to_frame is a proper rotation whose y axis is exactly -x_cam; a horizontal flip
is exactly the mirror y -> -y of the frame with the flipped intrinsics; crops and resizes are K' = A K.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_labels import load_kitti_sample, velo_to_cam
from tolerance import assert_close, tolerance

from occdata.geometry import (
    MIRROR_Y,
    affine_intrinsics,
    affine_points_2d,
    box_corners,
    boxes_to_kitti,
    crop_resize_affine,
    feature_shape,
    flip_boxes_2d,
    flip_boxes_3d,
    flip_intrinsics,
    invert,
    kitti_corners_rect,
    kitti_to_boxes,
    pixel_of,
    project,
    transform_points,
    wrap_angle,
)

KITTI_FRAMES = ("000000", "000001", "000003", "000006")


@pytest.fixture(scope="module")
def samples(kitti_root):
    """The four shipped KITTI training frames."""
    return {fid: load_kitti_sample(kitti_root, fid) for fid in KITTI_FRAMES}


def _boxes(s):
    lab = s.labels
    return kitti_to_boxes(lab["location"], lab["dimensions_hwl"], lab["rotation_y"], s.frame.rect_to_frame)


def _p2_project(P2: np.ndarray, pts_rect: np.ndarray) -> np.ndarray:
    """KITTI's projection of rectified-camera points: P2 [x, y, z, 1], divided by its third row."""
    h = np.concatenate([pts_rect, np.ones((len(pts_rect), 1))], axis=1) @ P2.T
    return h[:, :2] / h[:, 2:3]


def _devkit_corners(loc, hwl, ry) -> np.ndarray:
    """The 8 corners as KITTI's devkit writes them (its own order): R_y(ry) [x; y; z] + location."""
    out = []
    for (h, w, l), t, r in zip(hwl, loc, ry, strict=True):
        x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
        y = np.array([0, 0, 0, 0, -h, -h, -h, -h])
        z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
        R = np.array([[np.cos(r), 0, np.sin(r)], [0, 1, 0], [-np.sin(r), 0, np.cos(r)]])
        out.append((R @ np.stack([x, y, z])).T + t)
    return np.array(out).reshape(-1, 8, 3)


def _same_sets(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Every row of a has a row of b within tol and vice versa (per box: (M, 8, k) arrays)."""
    d = np.linalg.norm(a[:, :, None, :] - b[:, None, :, :], axis=-1)
    return bool(np.all(d.min(axis=2) <= tol) and np.all(d.min(axis=1) <= tol))


# ---------------------------------------------------------------------------------------------------------
# The sample frame


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_cam_to_frame_is_a_proper_rotation_with_y_exactly_minus_x_cam(samples, frame_id):
    """R R^T = I, det R = +1; frame y = -x_cam exactly (row and translation), frame z = -y_cam (KITTI up)."""
    T = samples[frame_id].frame.cam_to_frame
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(R) - 1) < 1e-12
    assert T[1].tolist() == [-1.0, 0.0, 0.0, 0.0]  # y_frame = -x_cam, no offset: origin in x_cam = 0
    assert T[2, :3].tolist() == [0.0, -1.0, 0.0]
    assert T[3].tolist() == [0.0, 0.0, 0.0, 1.0]


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_lidar_to_frame_matches_the_calibration(samples, frame_id):
    """frame -> camera composed with lidar -> frame is KITTI's [I | K^-1 P2_t] R0_rect Tr_velo_to_cam."""
    s = samples[frame_id]
    L = s.frame.lidar_to_frame
    assert np.allclose(L[:3, :3] @ L[:3, :3].T, np.eye(3), atol=1e-5)  # R0_rect is orthonormal to ~1e-6
    assert np.linalg.det(L[:3, :3]) > 0
    assert np.allclose(invert(s.frame.cam_to_frame) @ L, velo_to_cam(s.calib), atol=1e-12)
    # the sample frame's origin is at the velodyne's height, in the plane x_cam = 0
    o = s.frame.lidar_origin
    assert abs(o[0]) < 1e-12 and abs(o[2]) < 1e-12 and abs(o[1]) < 0.5
    assert np.allclose(s.frame.camera_origin, s.frame.cam_to_frame[:3, 3])
    assert np.allclose(s.frame.K, s.calib["P2"][:, :3])


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_velodyne_points_project_like_p2(samples, frame_id):
    """Velodyne points through the sample frame and K land where P2 R0_rect Tr_velo_to_cam puts them."""
    s = samples[frame_id]
    c = s.calib
    rect = s.points_velo @ c["Tr_velo_to_cam"][:, :3].T + c["Tr_velo_to_cam"][:, 3]
    rect = rect @ c["R0_rect"].T
    front = rect[:, 2] > 1.0
    want = _p2_project(c["P2"], rect[front])
    uv, depth = project(transform_points(invert(s.frame.cam_to_frame), s.points_frame[front]), s.frame.K)
    assert np.max(np.abs(uv - want)) < 1e-6
    assert np.all(depth > 0)


# ---------------------------------------------------------------------------------------------------------
# Boxes


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_box_corners_project_like_kitti(samples, frame_id):
    """box_corners of kitti_to_boxes, mapped to the camera by invert(cam_to_frame) and projected with K,
    equal P2 applied to KITTI's corners (kitti_corners_rect, same order) to 1e-6 px."""
    s = samples[frame_id]
    lab = s.labels
    assert len(lab["location"]) > 0
    corners = box_corners(_boxes(s))
    cam = transform_points(invert(s.frame.cam_to_frame), corners.reshape(-1, 3))
    uv, depth = project(cam, s.frame.K)
    rect = kitti_corners_rect(lab["location"], lab["dimensions_hwl"], lab["rotation_y"]).reshape(-1, 3)
    want = _p2_project(s.calib["P2"], rect)
    front = depth > 0.1
    assert np.max(np.abs(uv[front] - want[front])) < 1e-6
    # and in 3D: the camera-frame corners are the rectified ones shifted by t = K^-1 P2[:, 3]
    t = np.linalg.solve(s.frame.K, s.calib["P2"][:, 3])
    assert_close(cam, rect + t, ulps=256)  # metres, up to ~80: a 4x4 chain rect -> frame -> camera


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_kitti_corners_rect_are_the_devkit_corners(samples, frame_id):
    """kitti_corners_rect gives the devkit's eight corners (as a set per box)."""
    lab = samples[frame_id].labels
    got = kitti_corners_rect(lab["location"], lab["dimensions_hwl"], lab["rotation_y"])
    want = _devkit_corners(lab["location"], lab["dimensions_hwl"], lab["rotation_y"])
    assert _same_sets(got, want, tolerance(want, ulps=256))  # metres, up to ~80


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_boxes_to_kitti_inverts_kitti_to_boxes(samples, frame_id):
    """Location, dimensions and rotation_y come back (angles modulo 2 pi); yaw = -ry - pi/2 for KITTI."""
    s = samples[frame_id]
    lab = s.labels
    boxes = _boxes(s)
    loc, hwl, ry = boxes_to_kitti(boxes, s.frame.rect_to_frame)
    assert_close(loc, lab["location"], ulps=256)  # metres, up to ~70: rect -> frame -> rect
    assert np.array_equal(hwl, lab["dimensions_hwl"])
    assert np.max(np.abs(wrap_angle(ry - lab["rotation_y"]))) < 1e-12
    assert np.max(np.abs(wrap_angle(boxes[:, 6] - (-lab["rotation_y"] - np.pi / 2)))) < 1e-12
    assert np.array_equal(boxes[:, 3:6], lab["dimensions_hwl"][:, [2, 1, 0]])


# ---------------------------------------------------------------------------------------------------------
# Flip


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_flip_is_the_frame_mirror(samples, frame_id):
    """flip_intrinsics(K, W) with the mirrored points (MIRROR_Y) maps every projected point u -> W - 1 - u."""
    s = samples[frame_id]
    _, w = s.image_size
    K, C = s.frame.K, s.frame.cam_to_frame
    pts = np.concatenate([s.points_frame[s.points_frame[:, 0] > 1.0], box_corners(_boxes(s)).reshape(-1, 3)])
    uv, depth = project(transform_points(invert(C), pts), K)
    Kf = flip_intrinsics(K, w)
    uvf, depthf = project(transform_points(invert(C), transform_points(MIRROR_Y, pts)), Kf)
    # pixels of points just in front of the camera reach 10^4-10^5: ULPs of the largest
    assert_close(uvf[:, 0], w - 1 - uv[:, 0], ulps=1024)
    assert_close(uvf[:, 1], uv[:, 1], ulps=1024)
    assert_close(depthf, depth, ulps=64)  # metres, up to ~80
    # in the camera the mirror is x_cam -> -x_cam: cam_to_frame need not change under a flip
    assert np.allclose(invert(C) @ MIRROR_Y @ C, np.diag([-1.0, 1.0, 1.0, 1.0]), atol=1e-15, rtol=0)
    # cx -> W - 1 - cx and nothing else; flipping twice is the identity
    assert Kf[0, 2] == w - 1 - K[0, 2] and np.array_equal(np.delete(Kf.ravel(), 2), np.delete(K.ravel(), 2))
    assert_close(flip_intrinsics(Kf, w), K, ulps=16, scale=w)  # cx -> W - 1 - cx twice: two roundings of ~W


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_flipped_boxes(samples, frame_id):
    """flip_boxes_3d: corners are the mirrored corners; they project to the flipped image's corners;
    KITTI rotation_y -> pi - rotation_y; twice is the identity."""
    s = samples[frame_id]
    _, w = s.image_size
    K, C = s.frame.K, s.frame.cam_to_frame
    boxes = _boxes(s)
    flipped = flip_boxes_3d(boxes)
    c = box_corners(boxes)
    cf = box_corners(flipped)
    mirrored = transform_points(MIRROR_Y, c.reshape(-1, 3)).reshape(c.shape)
    assert _same_sets(cf, mirrored, tolerance(mirrored, ulps=256))  # metres, up to ~80
    uv, _ = project(transform_points(invert(C), c.reshape(-1, 3)), K)
    uvf, _ = project(transform_points(invert(C), cf.reshape(-1, 3)), flip_intrinsics(K, w))
    expected = np.stack([w - 1 - uv[:, 0], uv[:, 1]], axis=1).reshape(len(boxes), 8, 2)
    assert _same_sets(uvf.reshape(len(boxes), 8, 2), expected, 1e-6)
    _, _, ry_f = boxes_to_kitti(flipped, s.frame.rect_to_frame)
    assert np.max(np.abs(wrap_angle(ry_f - (np.pi - s.labels["rotation_y"])))) < 1e-12
    back = flip_boxes_3d(flipped)
    assert np.allclose(back[:, :6], boxes[:, :6]) and np.max(np.abs(wrap_angle(back[:, 6] - boxes[:, 6]))) < 1e-12


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_flipped_2d_boxes(samples, frame_id):
    """(x1, y1, x2, y2) -> (W-1-x2, y1, W-1-x1, y2); twice is the identity."""
    s = samples[frame_id]
    _, w = s.image_size
    b = s.labels["bbox"]
    f = flip_boxes_2d(b, w)
    assert np.array_equal(f, np.stack([w - 1 - b[:, 2], b[:, 1], w - 1 - b[:, 0], b[:, 3]], axis=1))
    assert_close(flip_boxes_2d(f, w), b, ulps=16, scale=w)  # W - 1 - x twice: two roundings of ~W


# ---------------------------------------------------------------------------------------------------------
# Crops and resizes


@given(
    x0=st.integers(-50, 400) | st.floats(-50, 400),
    y0=st.integers(-50, 150) | st.floats(-50, 150),
    scale=st.floats(0.1, 4.0),
    frame_id=st.sampled_from(KITTI_FRAMES),
)
@settings(max_examples=100, deadline=None)
def test_crop_resize_moves_every_projected_point_by_a(kitti_root, x0, y0, scale, frame_id):
    """K' = A K projects every point to A applied to its old projection; A keeps pixel centres:
    u' = s (u - x0 + 0.5) - 0.5, so crop pixel (0, 0) is original pixel (x0, y0) and edges stay edges."""
    s = _cached_sample(kitti_root, frame_id)
    A = crop_resize_affine(x0, y0, scale)
    assert A[0, 1] == A[1, 0] == 0 and A[0, 0] == A[1, 1] == scale and A[2].tolist() == [0, 0, 1]
    K = s.frame.K
    pts = s.points_frame[s.points_frame[:, 0] > 1.0][::50]
    cam = transform_points(invert(s.frame.cam_to_frame), pts)
    uv, depth = project(cam, K)
    K2 = affine_intrinsics(K, A)
    assert np.allclose(K2, A @ K, rtol=0, atol=0)
    uv2, depth2 = project(cam, K2)
    assert_close(uv2, affine_points_2d(uv, A), ulps=1024)  # pixels, up to ~10^4 off the image
    assert np.array_equal(depth2, depth)
    assert_close(uv2, scale * (uv - [x0, y0] + 0.5) - 0.5, ulps=1024)
    # pixel centre (x0, y0) -> 0; the pixel edge x0 - 0.5 -> -0.5
    assert np.allclose(
        affine_points_2d(np.array([[x0, y0], [x0 - 0.5, y0 - 0.5]]), A), [[scale * 0.5 - 0.5] * 2, [-0.5] * 2]
    )


_SAMPLES: dict = {}


def _cached_sample(root, frame_id):
    if frame_id not in _SAMPLES:
        _SAMPLES[frame_id] = load_kitti_sample(root, frame_id)
    return _SAMPLES[frame_id]


@pytest.mark.parametrize("scale", [0.5, 2.0, 1.0 / 3.0, 1.5])
def test_resize_keeps_pixel_centres(scale):
    """A resize by s maps u to s (u + 0.5) - 0.5: the image's outer edges -0.5 and W - 0.5 go to -0.5 and
    s W - 0.5, and with s = 2 pixel c's centre falls between new pixels 2c and 2c + 1."""
    w = 1242
    A = crop_resize_affine(0, 0, scale)
    u = np.array([[-0.5, -0.5], [w - 0.5, w - 0.5], [10.0, 3.0]])
    got = affine_points_2d(u, A)
    assert_close(got, [[-0.5, -0.5], [scale * w - 0.5] * 2, scale * (u[2] + 0.5) - 0.5], ulps=16)  # up to 2W px
    if scale == 2.0:
        assert got[2].tolist() == [20.5, 6.5]


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_crop_resize_bad_scale(scale):
    """A scale that is not a positive finite number raises ValueError."""
    with pytest.raises(ValueError):
        crop_resize_affine(0, 0, scale)


# ---------------------------------------------------------------------------------------------------------
# Pixels


def test_pixel_of_half_open_pixels():
    """Pixel (floor(v + 0.5), floor(u + 0.5)): centres on integers, [c - 0.5, c + 0.5); NaN, inf: far out."""
    uv = np.array([[-0.5, -0.5], [0.49999, 0.5], [2.0, 3.0], [np.nan, 1.0], [1.0, np.inf]])
    row, col = pixel_of(uv)
    assert row[:3].tolist() == [0, 1, 3] and col[:3].tolist() == [0, 0, 2]
    assert np.all(row[3:] < -1000) and np.all(col[3:] < -1000)
    assert row.dtype == np.int64 and col.dtype == np.int64


@pytest.mark.parametrize(
    "size, stride, want", [((375, 1242), 4, (94, 311)), ((370, 1224), 8, (47, 153)), ((5, 7), 1, (5, 7))]
)
def test_feature_shape(size, stride, want):
    """ceil(H / s) x ceil(W / s)."""
    assert feature_shape(size, stride) == want


def test_project_behind_camera_reports_negative_depth():
    """project() returns depth = z, so callers can drop z <= 0."""
    uv, depth = project(np.array([[1.0, 2.0, -4.0], [1.0, 2.0, 4.0]]), np.eye(3))
    assert depth.tolist() == [-4.0, 4.0] and uv[1].tolist() == [0.25, 0.5]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_points_at_capture_is_the_formula_bit_for_bit(dtype):
    """The compiled points_at_capture gives numpy's ``p - tu - t * cross(w, p - c - tu)`` bit for bit (a reader
    and the converter must make the same labels), NaN rows for NaN times, ``p`` itself for ``t = 0``."""
    from occdata.geometry.rolling_shutter import points_at_capture

    rng = np.random.default_rng(7)
    p = (rng.normal(size=(5000, 3)) * 30).astype(dtype)
    t = (rng.normal(size=5000) * 0.03).astype(dtype)
    t[1::7], t[2::7] = np.nan, 0.0
    c, u, w = rng.normal(size=3), rng.normal(size=3) * 15, rng.normal(size=3) * 0.5
    P, T = p.astype(np.float64), t.astype(np.float64).reshape(-1, 1)
    tu = T * u[None]
    expected = P - tu - T * np.cross(w[None, :], P - c[None] - tu)
    got = points_at_capture(p, t, c, u, w)
    assert got.dtype == np.float64 and np.array_equal(got, expected, equal_nan=True)
    assert np.isnan(got[1::7]).all()
    assert np.array_equal(got[2::7], P[2::7])  # t = 0: the point itself
    with pytest.raises(ValueError, match="one time per point"):
        points_at_capture(p, t[:-1], c, u, w)


def _written_out_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += float(a[i, k]) * float(b[k, j])
            out[i, j] = acc
    return out


@pytest.mark.parametrize(
    "shapes", [((3, 3), (3, 3)), ((7, 2), (2, 2)), ((4, 4), (4, 4)), ((0, 3), (3, 2)), ((5, 1), (1, 6))]
)
def test_fixed_order_matmul_is_the_sum_written_out(shapes):
    # the two-matrix path and the broadcasting one: each entry 0 + a0 b0 + a1 b1 + ..., in that order, bit for bit
    from occdata.geometry.fixed_order import matmul

    rng = np.random.default_rng(len(shapes[0]) + shapes[0][0])
    a, b = rng.standard_normal(shapes[0]) * 1e3, rng.standard_normal(shapes[1])
    expected = _written_out_product(a, b)
    for x, y in ((a, b), (np.asfortranarray(a), b), (a, np.asfortranarray(b)), (a.astype(np.float32), b)):
        got = matmul(x, y)
        assert got.dtype == np.float64 and got.shape == expected.shape
        assert np.array_equal(got, _written_out_product(np.asarray(x, np.float64), y))
    assert np.array_equal(matmul(a[None], b[None])[0], expected)  # the broadcasting path


def test_mirrored_transform_is_mirror_y_times_t_to_the_sign_of_zero():
    from occdata.geometry.rigid import MIRROR_Y, mirrored_transform

    rng = np.random.default_rng(0)
    T = np.eye(4)
    T[:3] = rng.standard_normal((3, 4))
    T[1, 2] = 0.0  # a zero of the mirrored row: -0.0 after, as negation gives it (a BLAS kernel may give +0.0)
    got = mirrored_transform(T)
    assert np.array_equal(got, MIRROR_Y @ T)
    negated = np.vstack([T[0], np.negative(T[1]), T[2], T[3]])
    np.testing.assert_array_equal(np.signbit(got), np.signbit(negated))
    assert np.signbit(got[1, 2]) and not np.signbit(T[1, 2])
    with pytest.raises(ValueError, match="last row"):
        mirrored_transform(np.zeros((4, 4)))
