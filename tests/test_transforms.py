"""Augmentations move every leaf exactly, on the real KITTI frames shipped in occdata/demo_data.

The samples are built here from the raw files with a small independent reader (calib lines "KEY: values",
15-field label_2 lines, float32 velodyne records, image_2 via OpenCV) into typed leaves (occdata.sample), so
that every check compares an augmented sample with what the RAW label, calibration and scan say, not with
another part of occdata. The labels are made after the transforms by the label stage (occdata.labels.stage),
as OccDataset makes them; :func:`labelled` turns a sample and its labels into the dataset's named arrays.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tolerance import assert_close

from occdata.dataset import sample_fields
from occdata.geometry import (
    KittiCalibration,
    box_corners,
    feature_shape,
    flip_intrinsics,
    flip_matrix,
    invert,
    kitti_corners_rect,
    kitti_frame,
    kitti_to_boxes,
    points_in_boxes,
    project,
    transform_points,
    wrap_angle,
)
from occdata.labels import LabelConfig, VoxelGrid, frustum_occupancy, voxel_occupancy
from occdata.labels.stage import STORED_LABELS, make_labels, sample_labels
from occdata.sample import Camera, IgnoreRegions, Image, LidarPose, Objects, Points, StoredLabels
from occdata.transforms import (
    DEFAULT_MIN_VISIBLE,
    Compose,
    RandomCropScale,
    RandomFlip,
    Resize,
    Transform,
    crop_scale_matrix,
    flip,
    register_kernel,
    resize_matrix,
)

FRAMES = ("000000", "000001", "000003", "000006")
CONFIG = LabelConfig()  # the paper's KITTI grid (y range symmetric), LID 80 bins on [2, 46.8), stride 4
CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")
SEEDS = (0, 1, 2, 3)
# box_corners of a mirrored box (y -> -y, yaw -> -yaw) lists the mirror of corner PERM[k] as corner k: the
# mirror swaps the +w/2 and -w/2 sides of each face.
FLIP_CORNER_PERM = np.array([1, 0, 3, 2, 5, 4, 7, 6])
# the labels the assertions read; image_valid / valid_cells follow from the camera alone
CHECKED_LABELS = ("depth_index", "frustum_occupancy", "voxel_occupancy")
# an asymmetric y range: reversing the grid along Y is not its mirror
ASYMMETRIC_GRID = VoxelGrid((2.0, -20.0, -3.0), (46.8, 30.08, 1.0), 0.16)


# --- an independent reader of the raw KITTI files ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Raw:
    """What the raw files of one frame say: image (H, W, 3) uint8 RGB, P2 (3, 4), velodyne (N, 3) float64,
    and per object (DontCare excluded): bbox (M, 4), alpha, rotation_y (M,), corners (M, 8, 3) in the
    rectified camera; ignore (G, 4) the DontCare boxes."""

    image: np.ndarray
    P2: np.ndarray
    velo: np.ndarray
    bbox: np.ndarray
    alpha: np.ndarray
    rotation_y: np.ndarray
    corners_rect: np.ndarray
    ignore: np.ndarray


def read_calib(path: Path) -> KittiCalibration:
    values = {}
    for line in path.read_text().splitlines():
        key, sep, rest = line.partition(":")
        if sep:
            values[key.strip()] = np.array(rest.split(), dtype=np.float64)
    shapes = {
        "P0": (3, 4),
        "P1": (3, 4),
        "P2": (3, 4),
        "P3": (3, 4),
        "R0_rect": (3, 3),
        "Tr_velo_to_cam": (3, 4),
    }
    return KittiCalibration(**{k: values[k].reshape(s) for k, s in shapes.items()})


def build_sample(root: Path, frame_id: str, config: LabelConfig = CONFIG) -> tuple[dict, Raw]:
    """A typed sample of training frame ``frame_id`` with every leaf type, and the raw data.

    Its StoredLabels are what the label stage makes for the raw frame (as a converter stores them), with the
    raw camera and pose.
    """
    base = root / "training"
    calib = read_calib(base / "calib" / f"{frame_id}.txt")
    frame = kitti_frame(calib)
    rows = [line.split() for line in (base / "label_2" / f"{frame_id}.txt").read_text().splitlines() if line]
    assert all(len(r) == 15 for r in rows)
    objects = [r for r in rows if r[0] != "DontCare"]
    num = np.array([[float(v) for v in r[1:]] for r in objects], dtype=np.float64).reshape(-1, 14)
    ignore = np.array([[float(v) for v in r[4:8]] for r in rows if r[0] == "DontCare"]).reshape(-1, 4)
    truncation, occlusion, alpha, bbox = num[:, 0], num[:, 1].astype(np.int64), num[:, 2], num[:, 3:7]
    hwl, location, rotation_y = num[:, 7:10], num[:, 10:13], num[:, 13]
    velo = np.fromfile(base / "velodyne" / f"{frame_id}.bin", dtype="<f4").reshape(-1, 4)[:, :3].astype(np.float64)
    image = cv2.cvtColor(cv2.imread(str(base / "image_2" / f"{frame_id}.png")), cv2.COLOR_BGR2RGB)
    camera = Camera(frame.K, frame.cam_to_frame, image.shape[:2])
    pose = LidarPose(frame.lidar_to_frame)
    points = Points(transform_points(frame.lidar_to_frame, velo), frame.lidar_origin)
    stored = make_labels(STORED_LABELS, config, camera, points, pose)
    sample = {
        "frame_id": frame_id,  # metadata: passes every transform unchanged
        "image": Image(image),
        "camera": camera,
        "lidar_pose": pose,
        "objects": Objects(
            {
                "boxes_3d": kitti_to_boxes(location, hwl, rotation_y, frame.rect_to_frame),
                "boxes_2d": bbox.copy(),
                "rotation_y": rotation_y.copy(),
                "alpha": alpha.copy(),
                "labels": np.array([CLASSES.index(r[0]) for r in objects], dtype=np.int64),
                "truncation": truncation,
                "occlusion": occlusion,
                "raw_index": np.arange(len(objects)),  # a column no kernel knows: must follow the object filter
            }
        ),
        "ignore_regions": IgnoreRegions(ignore),
        "points": points,
        "stored_labels": StoredLabels(camera, frame.lidar_to_frame, **stored),
    }
    raw = Raw(image, calib.P2, velo, bbox, alpha, rotation_y, kitti_corners_rect(location, hwl, rotation_y), ignore)
    return sample, raw


@pytest.fixture(scope="module")
def kitti(kitti_root) -> dict[str, tuple[dict, Raw]]:
    return {fid: build_sample(kitti_root, fid) for fid in FRAMES}


def labelled(
    sample: Mapping,
    config: LabelConfig = CONFIG,
    recompute_voxels: bool = False,
    wanted: Sequence[str] = CHECKED_LABELS,
) -> dict:
    """The label stage on the sample's final leaves, then the sample and labels as the dataset's named arrays
    (the steps of ``OccDataset.load_numpy`` after the transforms, points included)."""
    return sample_fields(sample, sample_labels(sample, wanted, config, recompute_voxels), ("points",))


def fresh_labels(wanted: Sequence[str], camera: Camera, lidar_to_frame: np.ndarray, velo: np.ndarray, config=CONFIG):
    """The label stage on a new camera and the raw scan moved by ``lidar_to_frame`` (nothing stored)."""
    points = Points(transform_points(lidar_to_frame, velo), lidar_to_frame[:3, 3].copy())
    return make_labels(wanted, config, camera, points, LidarPose(lidar_to_frame))


def without(sample: Mapping, *keys: str) -> dict:
    return {k: v for k, v in sample.items() if k not in keys}


# --- the augmentations under test, with the pixel map each makes of the raw image ------------------------


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def warp(sample: Mapping, A: np.ndarray, out_size: tuple[int, int], min_visible: float = DEFAULT_MIN_VISIBLE) -> dict:
    """The sample under the pixel map A to an image of out_size: an affine transform replayed from parameters."""
    return Resize(out_size, min_visible).apply(sample, {"matrix": A, "out_size": out_size})


def augment(case: str, seed: int, sample: dict) -> tuple[dict, np.ndarray, bool]:
    """Apply one case; return the typed output, the map raw pixel -> output pixel (3, 3), and whether it flips.

    The map of a crop comes from the transform's own parameters (same seed), not from the output's K.
    """
    h, w = sample["camera"].image_size
    if case == "identity":
        return sample, np.eye(3), False
    if case == "flip":
        return RandomFlip(p=1.0)(sample, rng(seed)), flip_matrix(w), True
    if case == "crop":
        t = RandomCropScale(p=1.0)
        return t(sample, rng(seed)), t.sample_params(sample, rng(seed))["matrix"], False
    if case == "resize":
        return Resize()(sample, rng(seed)), resize_matrix((h, w), (384, 1280)), False
    if case == "flip+crop":
        g = rng(seed)
        params = RandomFlip(p=1.0).sample_params(sample, g)
        assert params["flip"]
        flipped = RandomFlip(p=1.0).apply(sample, params)
        A = RandomCropScale(p=1.0).sample_params(flipped, g)["matrix"]
        out = Compose([RandomFlip(p=1.0), RandomCropScale(p=1.0)])(sample, rng(seed))
        return out, A @ flip_matrix(w), True
    raise AssertionError(case)


CASES = [("identity", 0), ("flip", 0), ("resize", 0)] + [("crop", s) for s in SEEDS] + [("flip+crop", 5)]
CASE_IDS = [f"{c}-{s}" for c, s in CASES]


def apply_pixel_map(M: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return uv @ M[:2, :2].T + M[:2, 2]


def mapped_extent(M: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(4,) the raw image's outer pixel edges (x1, y1, x2, y2) under the pixel map M (a flip swaps x1, x2)."""
    h, w = size
    corners = apply_pixel_map(M, np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]]))
    return np.concatenate([corners.min(axis=0), corners.max(axis=0)])


# --- 1. 3D boxes project where the raw label and P2 put them ---------------------------------------------


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("case", "seed"), CASES, ids=CASE_IDS)
def test_box_corners_project_where_the_raw_label_puts_them(kitti, frame_id, case, seed):
    sample, raw = kitti[frame_id]
    typed, M, flipped = augment(case, seed, sample)
    out = labelled(typed, wanted=())
    idx = out["raw_index"]
    assert len(out["boxes_3d"]) == len(idx)
    corners = box_corners(out["boxes_3d"])
    uv, depth = project(transform_points(invert(out["cam_to_frame"]), corners.reshape(-1, 3)), out["K"])
    rect = raw.corners_rect[idx]
    if flipped:
        rect = rect[:, FLIP_CORNER_PERM]
    hom = np.concatenate([rect.reshape(-1, 3), np.ones((rect.size // 3, 1))], axis=1) @ raw.P2.T
    expected = apply_pixel_map(M, hom[:, :2] / hom[:, 2:])
    assert np.all(depth > 0) and np.all(hom[:, 2] > 0)
    np.testing.assert_allclose(uv, expected, rtol=0, atol=1e-3)


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("case", "seed"), CASES, ids=CASE_IDS)
def test_intrinsics_are_the_pixel_map_applied_to_the_raw_camera(kitti, frame_id, case, seed):
    sample, raw = kitti[frame_id]
    typed, M, flipped = augment(case, seed, sample)
    out = labelled(typed, wanted=())
    # A crop or resize is K' = A K; a flip is K' = F K diag(-1, 1, 1) (the mirrored scene, x_cam -> -x_cam).
    expected = M @ sample["camera"].K @ (np.diag([-1.0, 1.0, 1.0]) if flipped else np.eye(3))
    np.testing.assert_allclose(out["K"], expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(out["cam_to_frame"], sample["camera"].cam_to_frame)
    assert np.linalg.det(out["lidar_to_frame"][:3, :3]) == pytest.approx(-1.0 if flipped else 1.0)
    assert out["image_size"] == out["image"].shape[:2]
    # the camera knows where the output shows the raw image: its edges under the same pixel map
    extent = mapped_extent(M, raw.image.shape[:2])
    assert_close(typed["camera"].source_extent, extent, ulps=256, scale=np.abs(M[:2, 2]).max())


# --- 2. the depth-index map is the one made afresh from the raw scan --------------------------------------


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("case", "seed"), CASES, ids=CASE_IDS)
def test_depth_index_is_made_afresh_from_the_raw_scan(kitti, frame_id, case, seed):
    sample, raw = kitti[frame_id]
    typed, _, _ = augment(case, seed, sample)
    out = labelled(typed)
    L = out["lidar_to_frame"]
    np.testing.assert_array_equal(out["points"], transform_points(L, raw.velo))  # bit for bit: exact negation
    size = out["image"].shape[:2]
    # a new camera from the output's named arrays (its source extent is checked against the raw image above)
    camera = Camera(out["K"], out["cam_to_frame"], size, typed["camera"].source_extent)
    di = fresh_labels(["depth_index"], camera, L, raw.velo)["depth_index"]
    assert out["depth_index"].dtype == np.int16 and out["depth_index"].shape == feature_shape(size, 4)
    np.testing.assert_array_equal(out["depth_index"], di)
    np.testing.assert_array_equal(out["frustum_occupancy"], frustum_occupancy(di, CONFIG.bins.num_bins))
    assert np.count_nonzero(di >= 0) > 1000  # the map is not trivially empty


@pytest.mark.parametrize(("case", "seed"), CASES, ids=CASE_IDS)
def test_points_stay_in_their_boxes(kitti, case, seed):
    sample, _ = kitti["000000"]
    typed, _, _ = augment(case, seed, sample)
    out = labelled(typed, wanted=())
    counts = points_in_boxes(sample["points"].xyz, sample["objects"].columns["boxes_3d"])[out["raw_index"]]
    np.testing.assert_array_equal(points_in_boxes(out["points"], out["boxes_3d"]), counts)
    assert counts.sum() > 100


def test_flip_of_the_depth_map_agrees_when_the_width_is_a_multiple_of_the_stride(kitti):
    # Frame 000000 is 1224 = 306 * 4 wide: cell j mirrors to cell Wf-1-j, up to points on pixel boundaries.
    sample, _ = kitti["000000"]
    out = labelled(RandomFlip(p=1.0)(sample, rng(0)), wanted=["depth_index"])
    mirrored = sample["stored_labels"].depth_index[:, ::-1]
    valid = (mirrored >= 0) | (out["depth_index"] >= 0)
    assert np.mean(mirrored[valid] == out["depth_index"][valid]) > 0.99


def test_flip_of_the_depth_map_is_wrong_when_the_width_is_not_a_multiple_of_the_stride(kitti):
    # Frame 000001 is 1242 = 310 * 4 + 2 wide: mirroring the label map would shift every cell by half a cell.
    sample, _ = kitti["000001"]
    out = labelled(RandomFlip(p=1.0)(sample, rng(0)), wanted=["depth_index"])
    mirrored = sample["stored_labels"].depth_index[:, ::-1]
    valid = (mirrored >= 0) | (out["depth_index"] >= 0)
    assert np.mean(mirrored[valid] == out["depth_index"][valid]) < 0.9


# --- 3. the voxel grid is the one made afresh from the raw scan ------------------------------------------


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("case", "seed"), [("flip", 0), ("crop", 0), ("flip+crop", 5)])
def test_voxel_occupancy_is_made_afresh_from_the_raw_scan(kitti, frame_id, case, seed):
    sample, raw = kitti[frame_id]
    typed, _, _ = augment(case, seed, sample)
    out = labelled(typed, wanted=["voxel_occupancy"])
    L = out["lidar_to_frame"]
    np.testing.assert_array_equal(out["point_origins"], L[:3, 3])
    fresh = voxel_occupancy(transform_points(L, raw.velo), L[:3, 3], CONFIG.grid)
    assert out["voxel_occupancy"].dtype == np.int8
    np.testing.assert_array_equal(out["voxel_occupancy"], fresh)


def test_flip_of_an_asymmetric_grid_is_recomputed(kitti):
    sample, raw = kitti["000006"]
    assert not ASYMMETRIC_GRID.is_y_symmetric()
    config = LabelConfig(grid=ASYMMETRIC_GRID)
    stored = sample["stored_labels"]
    grid = voxel_occupancy(sample["points"].xyz, sample["points"].origins, ASYMMETRIC_GRID)
    s = dict(sample, stored_labels=dataclasses.replace(stored, voxel_occupancy=grid))
    out = labelled(RandomFlip(p=1.0)(s, rng(0)), config)
    L = out["lidar_to_frame"]
    fresh = voxel_occupancy(transform_points(L, raw.velo), L[:3, 3], ASYMMETRIC_GRID)
    np.testing.assert_array_equal(out["voxel_occupancy"], fresh)
    assert not np.array_equal(out["voxel_occupancy"], grid[:, ::-1])  # reversal is wrong here
    # the image labels follow the same config; a flipped image still shows the whole raw image
    camera = Camera(out["K"], sample["camera"].cam_to_frame, out["image"].shape[:2])
    np.testing.assert_array_equal(
        out["depth_index"], fresh_labels(["depth_index"], camera, L, raw.velo, config)["depth_index"]
    )


def test_flip_reversal_equals_recomputation_on_a_symmetric_grid(kitti):
    sample, _ = kitti["000003"]
    flipped = RandomFlip(p=1.0)(sample, rng(0))
    reversed_ = labelled(flipped)
    np.testing.assert_array_equal(reversed_["voxel_occupancy"], sample["stored_labels"].voxel_occupancy[:, ::-1])
    _assert_same(labelled(flipped, recompute_voxels=True), reversed_)


def test_flip_with_camera_ray_origins(kitti_root):
    config = LabelConfig(ray_origin="camera")
    sample, raw = build_sample(kitti_root, "000003", config)
    out = labelled(RandomFlip(p=1.0)(sample, rng(0)), config, wanted=["voxel_occupancy"])
    points = transform_points(out["lidar_to_frame"], raw.velo)
    fresh = voxel_occupancy(points, out["cam_to_frame"][:3, 3], config.grid)
    np.testing.assert_array_equal(out["voxel_occupancy"], fresh)


# --- 4. images -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize(("case", "seed"), CASES, ids=CASE_IDS)
def test_image_is_the_warp_given_by_the_sample_intrinsics(kitti, frame_id, case, seed):
    sample, raw = kitti[frame_id]
    typed, _, flipped = augment(case, seed, sample)
    out = labelled(typed, wanted=())
    source, K = raw.image, sample["camera"].K
    if flipped:
        source, K = raw.image[:, ::-1], flip_intrinsics(K, raw.image.shape[1])
    A = out["K"] @ np.linalg.inv(K)  # the sample's pixel map, recovered from its camera
    np.testing.assert_allclose(A[[0, 1, 2, 2, 2], [1, 0, 0, 1, 2]], [0, 0, 0, 0, 1], atol=1e-12)
    assert A[0, 0] == pytest.approx(A[1, 1], rel=1e-12)
    assert out["image"].dtype == np.uint8 and out["image"].flags.c_contiguous
    if case in ("identity", "flip"):
        # A[:2, 2] = fx (-cx / fx) + cx: terms of ~10^3 px that cancel
        assert_close(A, np.eye(3), ulps=64, scale=np.abs(out["K"]).max())
        np.testing.assert_array_equal(out["image"], source)
        return
    h_out, w_out = out["image"].shape[:2]
    assert (h_out, w_out) == (384, 1280)
    warped = cv2.warpAffine(
        source, A[:2], (w_out, h_out), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    np.testing.assert_array_equal(out["image"], warped)


def test_crop_keeps_pixel_centres():
    # The window centre goes to the output centre and the window's outer pixel edges to the output's.
    A = crop_scale_matrix((300.25, 180.0), 640.0, (384, 1280))
    assert A[0, 0] == A[1, 1] == 2.0
    np.testing.assert_allclose(A[:2] @ [300.25, 180.0, 1.0], [639.5, 191.5])
    np.testing.assert_allclose(A[:2] @ [300.25 - 320.0, 180.0, 1.0], [-0.5, 191.5])
    # A resize is u' = s (u + 0.5) - 0.5 horizontally (CONVENTIONS, 'Boxes'), centred vertically.
    R = resize_matrix((375, 1242), (384, 1280))
    s = 1280 / 1242
    np.testing.assert_allclose(R, [[s, 0, s * 0.5 - 0.5], [0, s, 191.5 - s * 187.0], [0, 0, 1]], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    cu=st.floats(-200, 1400),
    cv=st.floats(-100, 500),
    width=st.floats(50, 3000),
    h_out=st.integers(1, 600),
    w_out=st.integers(1, 1500),
    boxes=st.lists(
        st.tuples(st.floats(-300, 1500), st.floats(-300, 700), st.floats(0, 400), st.floats(0, 300)),
        max_size=8,
    ),
    min_visible=st.floats(0, 1),
)
def test_affine_object_filter_properties(cu, cv, width, h_out, w_out, boxes, min_visible):
    b = np.array([[x, y, x + bw, y + bh] for x, y, bw, bh in boxes], dtype=np.float64).reshape(-1, 4)
    sample = {
        "image": Image(np.zeros((8, 10, 3), np.uint8)),
        "camera": Camera(np.eye(3), np.eye(4), (8, 10)),
        "objects": Objects({"boxes_2d": b, "labels": np.arange(len(b))}),
    }
    A = crop_scale_matrix((cu, cv), width, (h_out, w_out))
    # the window's horizontal extent maps onto the output's outer pixel edges, its centre to the centre
    np.testing.assert_allclose(A[0, 0] * np.array([cu - width / 2, cu + width / 2]) + A[0, 2], [-0.5, w_out - 0.5])
    # a cu + (W_out - 1) / 2 - a cu: up to ~10^4 px that cancel (to 0 for a 1-pixel output)
    assert_close(
        A[:2] @ [cu, cv, 1.0], [(w_out - 1) / 2, (h_out - 1) / 2], ulps=64, scale=np.abs(A[:2] * [cu, cv, 1.0]).max()
    )
    out = labelled(warp(sample, A, (h_out, w_out), min_visible=min_visible), wanted=())
    kept = out["labels"]
    assert out["image"].shape == (h_out, w_out, 3) and out["image_size"] == (h_out, w_out)
    assert len(out["boxes_2d"]) == len(kept)
    ob = out["boxes_2d"]
    assert np.all(ob[:, 2] > ob[:, 0]) and np.all(ob[:, 3] > ob[:, 1])
    assert np.all(ob >= -0.5) and np.all(ob[:, [0, 2]] <= w_out - 0.5) and np.all(ob[:, [1, 3]] <= h_out - 0.5)
    assert np.all(out["visible_fraction"] >= min_visible) and np.all(out["visible_fraction"] <= 1.0 + 1e-12)
    # a dropped object is one without visible area, or below the threshold
    full = np.concatenate([apply_pixel_map(A, b[:, :2]), apply_pixel_map(A, b[:, 2:])], axis=1)
    for i in np.setdiff1d(np.arange(len(b)), kept):
        c = np.clip(full[i], -0.5, [w_out - 0.5, h_out - 0.5, w_out - 0.5, h_out - 0.5])
        area = max(c[2] - c[0], 0) * max(c[3] - c[1], 0)
        whole = (full[i, 2] - full[i, 0]) * (full[i, 3] - full[i, 1])
        assert area <= 0 or area < min_visible * whole


# --- 5. 2D boxes and angles ------------------------------------------------------------------------------


@pytest.mark.parametrize("frame_id", FRAMES)
def test_flip_of_2d_boxes_and_angles(kitti, frame_id):
    sample, raw = kitti[frame_id]
    out = labelled(RandomFlip(p=1.0)(sample, rng(0)), wanted=())
    w = raw.image.shape[1]
    b = raw.bbox
    np.testing.assert_array_equal(out["boxes_2d"], np.stack([w - 1 - b[:, 2], b[:, 1], w - 1 - b[:, 0], b[:, 3]], 1))
    g = raw.ignore
    expected_ignore = np.stack([w - 1 - g[:, 2], g[:, 1], w - 1 - g[:, 0], g[:, 3]], 1)
    np.testing.assert_array_equal(out["ignore_boxes_2d"], expected_ignore)
    np.testing.assert_array_equal(out["rotation_y"], wrap_angle(np.pi - raw.rotation_y))
    np.testing.assert_array_equal(out["alpha"], wrap_angle(np.pi - raw.alpha))
    assert np.all((out["rotation_y"] >= -np.pi) & (out["rotation_y"] < np.pi))
    # the 3D yaw agrees with KITTI's rotation_y after the flip too (yaw = -ry - pi/2 for KITTI's frame)
    np.testing.assert_allclose(np.cos(out["boxes_3d"][:, 6] + out["rotation_y"] + np.pi / 2), 1.0, atol=1e-12)
    for k in ("labels", "truncation", "occlusion", "raw_index"):
        np.testing.assert_array_equal(out[k], sample["objects"].columns[k])
    assert out["frame_id"] == frame_id


@pytest.mark.parametrize("frame_id", FRAMES)
@pytest.mark.parametrize("seed", SEEDS)
def test_crop_of_2d_boxes_clips_and_drops_by_the_documented_rule(kitti, frame_id, seed):
    sample, raw = kitti[frame_id]
    t = RandomCropScale(p=1.0)
    A = t.sample_params(sample, rng(seed))["matrix"]
    typed = t(sample, rng(seed))
    out = labelled(typed, wanted=())
    h, w = 384, 1280
    full = np.concatenate([apply_pixel_map(A, raw.bbox[:, :2]), apply_pixel_map(A, raw.bbox[:, 2:])], axis=1)
    clipped = np.clip(full, -0.5, [w - 0.5, h - 0.5, w - 0.5, h - 0.5])
    area = np.prod(np.clip(clipped[:, 2:] - clipped[:, :2], 0, None), axis=1)
    fraction = area / np.prod(full[:, 2:] - full[:, :2], axis=1)
    keep = (area > 0) & (fraction >= DEFAULT_MIN_VISIBLE)
    np.testing.assert_array_equal(out["raw_index"], np.flatnonzero(keep))
    assert_close(out["boxes_2d"], clipped[keep], ulps=256)  # pixels, up to 1280 (terms up to ~2x that)
    np.testing.assert_allclose(out["visible_fraction"], fraction[keep], rtol=1e-12)
    # every column of the input, and the visible fraction, filtered alike
    assert set(typed["objects"].columns) == {*sample["objects"].columns, "visible_fraction"}
    assert len(typed["objects"]) == keep.sum()
    np.testing.assert_array_equal(out["rotation_y"], raw.rotation_y[keep])
    np.testing.assert_array_equal(out["alpha"], raw.alpha[keep])
    ign = out["ignore_boxes_2d"]
    assert np.all(ign[:, 2] > ign[:, 0]) and np.all(ign[:, 3] > ign[:, 1])
    assert np.all(ign >= -0.5) and np.all(ign[:, [0, 2]] <= w - 0.5) and np.all(ign[:, [1, 3]] <= h - 0.5)


def test_objects_leaving_the_crop_are_dropped_from_every_per_object_array(kitti):
    sample, raw = kitti["000006"]
    columns = sample["objects"].columns
    # A window over u in [0, 530] (its outer edges map to the output's): car 0 (u 548..572) leaves the image,
    # car 1 (u 505..575) keeps 35 % of its box, cars 2 and 3 stay whole; both DontCare regions (u > 578) go.
    A = crop_scale_matrix((265.0, 187.0), 530.0, (384, 1280))
    typed = warp(sample, A, (384, 1280), min_visible=0.5)
    out = labelled(typed, wanted=())
    np.testing.assert_array_equal(out["raw_index"], [2, 3])
    for k in columns:
        assert k in out and len(out[k]) == 2, k
    np.testing.assert_array_equal(out["boxes_3d"], columns["boxes_3d"][[2, 3]])
    np.testing.assert_array_equal(out["labels"], columns["labels"][[2, 3]])
    np.testing.assert_array_equal(out["visible_fraction"], [1.0, 1.0])
    assert out["ignore_boxes_2d"].shape == (0, 4)
    lenient = warp(sample, A, (384, 1280), min_visible=0.0)
    kept = lenient["objects"].columns
    np.testing.assert_array_equal(kept["raw_index"], [1, 2, 3])
    b = raw.bbox[1]
    assert kept["visible_fraction"][0] == pytest.approx((530.0 - b[0]) / (b[2] - b[0]), rel=1e-9)
    assert kept["boxes_2d"][0, 2] == 1280 - 0.5  # clipped to the output's outer pixel edge
    # A second crop inside the first multiplies the visible fraction: it stays relative to the object's
    # original 2D box, exactly as one crop by the composed map gives.
    B = crop_scale_matrix((639.5, 191.5), 960.0, (384, 1280))
    twice = warp(lenient, B, (384, 1280), min_visible=0.0)["objects"].columns
    once = warp(sample, B @ A, (384, 1280), min_visible=0.0)["objects"].columns
    np.testing.assert_array_equal(twice["raw_index"], once["raw_index"])
    np.testing.assert_allclose(twice["visible_fraction"], once["visible_fraction"], rtol=1e-9)
    assert_close(twice["boxes_2d"], once["boxes_2d"], ulps=1024)  # pixels: B (A u) against (B A) u


# --- 6. purity, determinism, p ---------------------------------------------------------------------------


def _assert_same(a, b, where: str = "sample") -> None:
    """a and b hold the same values to the bit: dicts, leaves (dataclasses), arrays (and their dtypes)."""
    if isinstance(a, Mapping):
        assert isinstance(b, Mapping) and a.keys() == b.keys(), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b) and a == b, where


TRANSFORMS = {
    "flip": RandomFlip(p=1.0),
    "crop": RandomCropScale(p=1.0),
    "resize": Resize(),
    "compose": Compose([RandomFlip(), RandomCropScale()]),
}


@pytest.mark.parametrize("name", TRANSFORMS)
def test_input_is_not_mutated_and_same_seed_gives_same_output(kitti, name):
    sample, _ = kitti["000001"]
    before = copy.deepcopy(sample)
    t = TRANSFORMS[name]
    first = t(sample, rng(7))
    labels = labelled(first)
    _assert_same(sample, before)  # neither the transform nor the label stage wrote into the input's arrays
    second = t(sample, rng(7))
    _assert_same(first, second)
    _assert_same(labels, labelled(second))
    assert first is not sample


def test_p_zero(kitti):
    sample, _ = kitti["000003"]
    out = RandomFlip(p=0.0)(sample, rng(0))
    assert out is not sample and out.keys() == sample.keys()
    assert all(out[k] is sample[k] for k in sample)
    # GUPNet warps every image to its input size: an unfired crop is exactly Resize.
    _assert_same(RandomCropScale(p=0.0)(sample, rng(0)), Resize()(sample, rng(0)))


def test_resize_to_own_size_is_the_identity(kitti):
    sample, _ = kitti["000006"]
    h, w = sample["camera"].image_size
    out = Resize((h, w))(sample, rng(0))
    np.testing.assert_array_equal(resize_matrix((h, w), (h, w)), np.eye(3))
    columns = dict(out["objects"].columns)
    np.testing.assert_array_equal(columns.pop("visible_fraction"), np.ones(len(sample["objects"])))
    out["objects"] = Objects(columns)
    _assert_same(out, sample)
    _assert_same(labelled(out), labelled(sample))


def test_samples_without_pixels_give_the_same_leaves(kitti):
    sample, _ = kitti["000006"]
    bare = without(sample, "image")  # the Camera carries the image size
    for t in (RandomFlip(p=1.0), RandomCropScale(p=1.0), Resize()):
        full, part = t(sample, rng(3)), t(bare, rng(3))
        assert full["camera"].image_size == full["image"].size
        _assert_same(part, without(full, "image"))
        _assert_same(labelled(part), without(labelled(full), "image"))
    small = dataclasses.replace(sample["camera"], image_size=(1, 1), source_extent=None)
    h, w = sample["image"].size
    with pytest.raises(ValueError, match=rf"image is \({h}, {w}\) \(H, W\) but the camera's image size \(1, 1\)"):
        RandomFlip(p=1.0)(dict(sample, camera=small), rng(0))


def test_flip_twice_restores_the_sample(kitti):
    sample, _ = kitti["000001"]
    w = sample["camera"].image_size[1]
    twice = RandomFlip(p=1.0)(RandomFlip(p=1.0)(sample, rng(0)), rng(0))
    out, original = labelled(twice), labelled(sample)
    # negations and reversals undo exactly; W - 1 - (W - 1 - x) only to rounding
    for k in ("image", "points", "point_origins", "lidar_to_frame", "depth_index", "voxel_occupancy"):
        np.testing.assert_array_equal(out[k], original[k], err_msg=k)
    for k in ("K", "boxes_2d", "ignore_boxes_2d"):
        assert_close(out[k], original[k], ulps=16, scale=w, err_msg=k)  # pixels: two roundings of ~W
    assert_close(twice["camera"].source_extent, sample["camera"].source_extent, ulps=16, scale=w)
    for k in ("rotation_y", "alpha"):
        assert_close(out[k], original[k], ulps=16, scale=np.pi, err_msg=k)  # wrap_angle(pi - x), twice
    np.testing.assert_allclose(np.cos(out["boxes_3d"][:, 6] - original["boxes_3d"][:, 6]), 1.0, atol=1e-12)


def test_crop_parameters_follow_gupnet():
    sample = {"camera": Camera(np.eye(3), np.eye(4), (375, 1242))}
    t = RandomCropScale(scale=0.4, shift=0.1, p=1.0)
    params = [t.sample_params(sample, rng(s)) for s in range(400)]
    factor = np.array([p["factor"] for p in params])
    centre = np.array([p["centre"] for p in params])
    assert np.all((factor >= 0.6) & (factor <= 1.4)) and np.any(factor == 0.6) and np.any(factor == 1.4)
    offset = (centre - [620.5, 187.0]) / [1242, 375]
    assert np.all(np.abs(offset) <= 0.2 + 1e-12) and np.any(np.abs(offset) > 0.19)
    for p in params[:20]:
        A = p["matrix"]
        assert A[0, 0] == A[1, 1] == pytest.approx(1280 / (1242 * p["factor"]))
        np.testing.assert_allclose(A[:2] @ [*p["centre"], 1.0], [639.5, 191.5], atol=1e-9)
    unfired = RandomCropScale(p=0.0).sample_params(sample, rng(0))
    assert not unfired["crop"] and unfired["factor"] == 1.0
    np.testing.assert_array_equal(unfired["matrix"], resize_matrix((375, 1242), (384, 1280)))


# --- 7. user transforms and leaf types -------------------------------------------------------------------


def test_transform_base_class_split():
    class Shift(Transform):
        """Moves the principal point by a random whole number of pixels; every other leaf passes."""

        def sample_params(self, sample, rng):
            return {"dx": float(rng.integers(1, 5))}

        def transform(self, leaf, params):
            if isinstance(leaf, Camera):
                return dataclasses.replace(leaf, K=leaf.K + [[0, 0, params["dx"]], [0, 0, 0], [0, 0, 0]])
            return leaf

    sample = {"image": Image(np.zeros((4, 4, 3), np.uint8)), "camera": Camera(np.eye(3), np.eye(4), (4, 4)), "index": 7}
    out = Compose([Shift(), Shift()])(sample, rng(0))
    g = rng(0)
    dx = Shift().sample_params(sample, g)["dx"] + Shift().sample_params(sample, g)["dx"]
    assert out["camera"].K[0, 2] == dx and sample["camera"].K[0, 2] == 0
    assert out["image"] is sample["image"] and out["index"] == 7


def test_register_kernel_flips_a_leaf_type_of_the_user(kitti):
    @dataclasses.dataclass(frozen=True, eq=False)
    class Keypoints:
        """(N, 2) pixel positions (u, v): a leaf type occdata does not know."""

        uv: np.ndarray

    @register_kernel(flip, Keypoints)
    def flip_keypoints(leaf: Keypoints, width: int) -> Keypoints:
        return Keypoints(np.stack([width - 1 - leaf.uv[:, 0], leaf.uv[:, 1]], axis=1))

    sample, raw = kitti["000001"]
    # the raw box centres where P2 puts them
    hom = np.concatenate([raw.corners_rect.mean(axis=1), np.ones((len(raw.bbox), 1))], axis=1) @ raw.P2.T
    sample = dict(sample, keypoints=Keypoints(hom[:, :2] / hom[:, 2:]))
    out = RandomFlip(p=1.0)(sample, rng(0))
    # the user's leaf moved with the built-in ones: the flipped boxes' centres project onto the flipped points
    camera, boxes = out["camera"], out["objects"].columns["boxes_3d"]
    uv, _ = project(transform_points(invert(camera.cam_to_frame), boxes[:, :3]), camera.K)
    np.testing.assert_allclose(out["keypoints"].uv, uv, rtol=0, atol=1e-3)
    assert labelled(out, wanted=())["keypoints"] is out["keypoints"]  # a foreign leaf keeps its key
    # no affine kernel registered: a resize passes the leaf unchanged
    assert Resize()(sample, rng(0))["keypoints"] is sample["keypoints"]


@pytest.mark.parametrize("transform", [RandomFlip(p=0.0), RandomFlip(p=1.0), Resize(), Compose([RandomCropScale()])])
def test_a_bare_array_in_a_sample_is_refused(kitti, transform):
    sample, _ = kitti["000000"]
    # a depth map put in as an array would pass every transform unmoved, silently wrong after a flip or crop
    with pytest.raises(TypeError, match=r"sample\['depth'\] is a bare numpy array"):
        transform(dict(sample, depth=sample["stored_labels"].depth_index), rng(0))


# --- errors ----------------------------------------------------------------------------------------------


def test_errors(kitti):
    sample, _ = kitti["000000"]
    with pytest.raises(ValueError, match="p must be"):
        RandomFlip(p=1.5)
    with pytest.raises(ValueError, match="scale"):
        RandomCropScale(scale=1.0)
    with pytest.raises(TypeError, match="Generator"):
        RandomFlip(p=1.0)(sample, 0)
    shifted = sample["camera"].cam_to_frame.copy()
    shifted[1, 3] = 0.1  # the frame's y = 0 plane off the camera's x_cam = 0 plane: a flip is not y -> -y
    with pytest.raises(ValueError, match="x_cam = 0"):
        RandomFlip(p=1.0)(dict(sample, camera=dataclasses.replace(sample["camera"], cam_to_frame=shifted)), rng(0))
    columns = sample["objects"].columns
    with pytest.raises(ValueError, match="share their first dimension"):
        Objects(dict(columns, alpha=columns["alpha"][:-1]))
    m = len(sample["objects"])
    with pytest.raises(ValueError, match=f"object mask has {m + 1} rows, the objects {m}"):
        sample["objects"].take(np.ones(m + 1, bool))


def test_label_stage_errors(kitti):
    sample, _ = kitti["000000"]
    # a crop moves the camera: the depth index must be made again, from points the sample does not hold
    cropped = RandomCropScale(p=1.0)(without(sample, "points"), rng(0))
    with pytest.raises(ValueError, match="depth_index must be made from the sample's points"):
        labelled(cropped)
    # a mirrored asymmetric grid cannot be reversed: it must be made again, and there are no points
    asym = LabelConfig(grid=ASYMMETRIC_GRID)
    stored = dataclasses.replace(sample["stored_labels"], voxel_occupancy=np.zeros(ASYMMETRIC_GRID.shape, np.int8))
    flipped = RandomFlip(p=1.0)(dict(without(sample, "points"), stored_labels=stored), rng(0))
    with pytest.raises(ValueError, match="voxel_occupancy must be made from the sample's points"):
        labelled(flipped, asym, wanted=["voxel_occupancy"])
    # nor from points of the camera window only (their grid was made from rays they do not hold)
    window = dataclasses.replace(sample["points"], complete=False)
    flipped = RandomFlip(p=1.0)(dict(sample, points=window, stored_labels=stored), rng(0))
    with pytest.raises(ValueError, match="only those of the camera window"):
        labelled(flipped, asym, wanted=["voxel_occupancy"])
    with pytest.raises(ValueError, match="the stored voxel grid is"):
        labelled(sample, asym, wanted=["voxel_occupancy"])  # the sample's stored grid is CONFIG's
    with pytest.raises(ValueError, match="unknown labels"):
        labelled(sample, wanted=["depth"])


def test_affine_refuses_a_non_positive_scale(kitti):
    sample, _ = kitti["000000"]
    with pytest.raises(ValueError, match="positive"):
        warp(sample, flip_matrix(1224), (370, 1224))


def test_stored_labels_serve_only_the_camera_and_pose_they_were_made_with(kitti):
    """A transform of the user's that moves the LiDAR (points and pose) but not the camera: the stored depth
    index and voxel grid no longer hold, and the stage makes both again from the moved points."""
    sample, raw = kitti["000003"]
    shift = np.eye(4)
    shift[0, 3] = 1.5  # the scan 1.5 m further forward

    class ShiftLidar(Transform):
        def transform(self, leaf, params):
            if isinstance(leaf, LidarPose):
                return LidarPose(shift @ leaf.lidar_to_frame)
            if isinstance(leaf, Points):
                return Points(transform_points(shift, leaf.xyz), transform_points(shift, leaf.origins[None])[0])
            return leaf

    moved = ShiftLidar()(sample, rng(0))
    out = labelled(moved)
    expected = fresh_labels(CHECKED_LABELS, sample["camera"], shift @ sample["lidar_pose"].lidar_to_frame, raw.velo)
    for name in CHECKED_LABELS:
        np.testing.assert_array_equal(out[name], expected[name], err_msg=name)
    stored = sample["stored_labels"]
    assert not np.array_equal(out["depth_index"], stored.depth_index)
    assert not np.array_equal(out["voxel_occupancy"], stored.voxel_occupancy)
    # untouched, the stored labels are the sample's, as they are
    untouched = labelled(sample)
    assert untouched["depth_index"] is stored.depth_index and untouched["voxel_occupancy"] is stored.voxel_occupancy
