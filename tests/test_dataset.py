"""OccDataset on a store converted from the real KITTI sample (occdata/demo_data/kitti).

Every check compares a sample (with or without augmentation) with what the RAW KITTI files say: the label_2
rows and P2 of the original files (read with occdata.formats.kitti_files), the original velodyne scan and
the original PNG. Labels are compared with labels made afresh from the raw scan mapped by the sample's own
``lidar_to_frame``, camera and image size (CONVENTIONS, 'Invariants that tests hold').
"""

from __future__ import annotations

import functools
import math
import pickle
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from stage_calls import depth_index_of
from tolerance import assert_close
from torch.utils.data import DataLoader

from occdata.converters.kitti.convert import convert_kitti
from occdata.dataset import ALL_FIELDS, EpochSampler, OccDataset, channels_first
from occdata.formats.kitti_files import read_calib, read_labels, read_velodyne
from occdata.geometry import box_corners, invert, kitti_corners_rect, project, transform_points
from occdata.labels import frustum_occupancy, voxel_occupancy
from occdata.sample import Camera
from occdata.store import Store
from occdata.transforms import Compose, RandomCropScale, RandomFlip, Resize

TRAINVAL_IDS = ("000000", "000001", "000003", "000006")
OUT_SIZE = (384, 1280)  # the transforms' default output (GUPNet's input resolution)
MIN_VISIBLE = 0.1  # the transforms' default object filter: clipped 2D box keeps >= 10 % of its area
# box_corners of a mirrored box lists the mirror of corner PERM[k] as corner k (the mirror swaps the +w/2
# and -w/2 sides of each face).
FLIP_CORNER_PERM = np.array([1, 0, 3, 2, 5, 4, 7, 6])
# KITTI devkit: (min 2D height px, max occlusion, max truncation) of easy, moderate, hard
KITTI_LEVELS = ((40.0, 0, 0.15), (25.0, 1, 0.30), (25.0, 2, 0.50))

AUGMENTATIONS = {
    "none": lambda: None,
    "flip": lambda: RandomFlip(p=1.0),
    "crop": lambda: RandomCropScale(p=1.0),
    "resize": lambda: Resize(),
    "flip+crop": lambda: Compose([RandomFlip(p=1.0), RandomCropScale(p=1.0)]),
}
CASES = [
    ("none", 0),
    ("flip", 0),
    ("crop", 0),
    ("crop", 1),
    ("crop", 2),
    ("crop", 5),
    ("resize", 0),
    ("flip+crop", 0),
    ("flip+crop", 3),
]
PER_OBJECT = (
    "boxes_3d",
    "boxes_2d",
    "labels",
    "difficulty",
    "truncation",
    "occlusion",
    "alpha",
    "rotation_y",
)
CASE_IDS = [f"{a}-seed{s}" for a, s in CASES]
FRAMES = [("trainval", i) for i in range(4)] + [("test", 0)]
FRAME_IDS = [f"{s}{i}" for s, i in FRAMES]


# --- the store, built once, and the raw files ---------------------------------------------------------------


@pytest.fixture(scope="session")
def store_root(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("occdataset") / "kitti_store"
    convert_kitti(kitti_root, root, progress=False)
    return root


LABEL_FIELDS = ("image", "objects", "depth_index", "frustum_occupancy", "voxel_occupancy")
"""The default fields and the frustum, which the labels tests check too."""


@functools.cache
def _dataset(root: str, split: str, aug: str, seed: int, fields: tuple | None = None) -> OccDataset:
    return OccDataset(root, split=split, transforms=AUGMENTATIONS[aug](), seed=seed, fields=fields or LABEL_FIELDS)


def dataset(store_root, split="trainval", aug="none", seed=0, fields=None) -> OccDataset:
    return _dataset(str(store_root), split, aug, seed, None if fields is None else tuple(fields))


@functools.cache
def _raw(kitti_root: str, folder: str, frame_id: str) -> dict:
    base = Path(kitti_root) / folder
    calib = read_calib(base / "calib" / f"{frame_id}.txt")
    label = base / "label_2" / f"{frame_id}.txt"
    bgr = cv2.imread(str(base / "image_2" / f"{frame_id}.png"), cv2.IMREAD_COLOR)
    assert bgr is not None
    return {
        "P2": calib.P2,
        "K": calib.P2[:, :3].copy(),
        "objects": read_labels(label) if label.is_file() else None,
        "velodyne": read_velodyne(base / "velodyne" / f"{frame_id}.bin"),
        "image": np.ascontiguousarray(bgr[:, :, ::-1]),
    }


def raw_of(kitti_root, ds: OccDataset, sample: dict) -> dict:
    folder = "testing" if ds.split == "test" else "training"
    return _raw(str(kitti_root), folder, sample["frame_id"])


def raw_rows(raw: dict, classes) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the raw label rows kept as objects (classes of ds.classes), and of the DontCare rows."""
    objs = raw["objects"]
    if objs is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    types = np.asarray(objs.type).astype(str)
    return np.flatnonzero(np.isin(types, classes)), np.flatnonzero(types == "DontCare")


# --- the pixel map of an augmentation, from the raw and the sample's K ------------------------------------


def flip_px(width: int) -> np.ndarray:
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def check_affine_form(A: np.ndarray) -> None:
    assert A.shape == (3, 3)
    np.testing.assert_allclose(A[[0, 1, 2, 2, 2], [1, 0, 0, 1, 2]], [0, 0, 0, 0, 1], atol=1e-12)
    assert A[0, 0] > 0
    assert A[0, 0] == pytest.approx(A[1, 1], rel=1e-12)


def pixel_maps(aug: str, raw: dict, sample: dict) -> tuple[np.ndarray, np.ndarray | None]:
    """(M, A): M maps raw pixels to the sample's pixels; A = K' K^-1 is its affine part after any flip."""
    K, K2 = raw["K"], sample["K"]
    w = raw["image"].shape[1]
    mirror = np.diag([-1.0, 1.0, 1.0])
    if aug == "none":
        np.testing.assert_array_equal(K2, K)
        return np.eye(3), None
    if aug == "flip":
        # cx -> W - 1 - cx and nothing else (zero skew)
        expected = K.copy()
        expected[0, 2] = w - 1 - K[0, 2]
        assert_close(K2, expected, ulps=16, scale=w)  # pixels: one rounding of ~W
        return flip_px(w), None
    if aug in ("crop", "resize"):
        A = K2 @ np.linalg.inv(K)
        check_affine_form(A)
        return A, A
    assert aug == "flip+crop"
    A = K2 @ np.linalg.inv(flip_px(w) @ K @ mirror)
    check_affine_form(A)
    return A @ flip_px(w), A


def map_points(M: np.ndarray, uv: np.ndarray) -> np.ndarray:
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    return uv @ M[:2, :2].T + M[:2, 2]


def map_boxes(M: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Map (N, 4) boxes by the pixel map M (a flip swaps x1 and x2)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    p1, p2 = map_points(M, b[:, :2]), map_points(M, b[:, 2:])
    return np.concatenate([np.minimum(p1, p2), np.maximum(p1, p2)], axis=1)


def source_extent(aug: str, raw: dict, sample: dict) -> np.ndarray:
    """The raw image's outer pixel edges in the sample's pixels: where its image labels may be made."""
    M, _ = pixel_maps(aug, raw, sample)
    h, w = raw["image"].shape[:2]
    return map_boxes(M, [-0.5, -0.5, w - 0.5, h - 0.5])[0]


def clip_to(boxes: np.ndarray, size) -> np.ndarray:
    h, w = size
    return np.clip(boxes, [-0.5, -0.5, -0.5, -0.5], [w - 0.5, h - 0.5, w - 0.5, h - 0.5])


def area(b: np.ndarray) -> np.ndarray:
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def expected_objects(aug: str, raw: dict, sample: dict, classes) -> dict:
    """The raw rows that must survive the augmentation, and their 2D boxes / ignore regions in the sample."""
    M, _ = pixel_maps(aug, raw, sample)
    rows, dontcare = raw_rows(raw, classes)
    bbox = raw["objects"].bbox if raw["objects"] is not None else np.zeros((0, 4))
    size = sample["image_size"]
    full = map_boxes(M, bbox[rows])
    ign = map_boxes(M, bbox[dontcare])
    if aug in ("none", "flip"):
        return {"rows": rows, "boxes_2d": full, "ignore": ign}
    clipped = clip_to(full, size)
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(area(full) > 0, area(clipped) / area(full), 0.0)
    keep = (area(clipped) > 0) & (fraction >= MIN_VISIBLE)
    ign = clip_to(ign, size)
    return {
        "rows": rows[keep],
        "boxes_2d": clipped[keep],
        "ignore": ign[area(ign) > 0],
        "visible_fraction": fraction[keep],
    }


def kitti_level(bbox, occluded, truncated) -> int:
    height = bbox[3] - bbox[1]
    for level, (min_h, max_occ, max_trunc) in enumerate(KITTI_LEVELS):
        if height >= min_h and occluded <= max_occ and truncated <= max_trunc:
            return level
    return -1


def wrap(a):
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def scan_in_frame(raw: dict, sample: dict) -> np.ndarray:
    """The RAW velodyne points mapped by the sample's (float64) lidar_to_frame."""
    return transform_points(sample["lidar_to_frame"], raw["velodyne"][:, :3])


# --- 1. 3D boxes -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("aug,seed", CASES, ids=CASE_IDS)
@pytest.mark.parametrize("split,i", FRAMES[:4], ids=FRAME_IDS[:4])
def test_box_corners_land_where_raw_label_and_p2_put_them(store_root, kitti_root, aug, seed, split, i):
    ds = dataset(store_root, split, aug, seed)
    s = ds.load_numpy(i, epoch=0)
    raw = raw_of(kitti_root, ds, s)
    M, _ = pixel_maps(aug, raw, s)
    exp = expected_objects(aug, raw, s, ds.classes)
    objs = raw["objects"]
    rows = exp["rows"]
    assert len(s["boxes_3d"]) == len(rows)

    corners_rect = kitti_corners_rect(objs.location[rows], objs.dimensions_hwl[rows], objs.rotation_y[rows])
    hom = np.concatenate([corners_rect, np.ones(corners_rect.shape[:2] + (1,))], axis=2)
    proj = hom @ raw["P2"].T  # (M, 8, 3), the raw P2
    uv_raw = proj[..., :2] / proj[..., 2:]
    expected = map_points(M, uv_raw.reshape(-1, 2)).reshape(-1, 8, 2)
    if "flip" in aug:
        expected = expected[:, FLIP_CORNER_PERM]

    corners = box_corners(s["boxes_3d"]).reshape(-1, 3)
    uv, depth = project(transform_points(invert(s["cam_to_frame"]), corners), s["K"])
    assert np.all(depth > 0)
    np.testing.assert_allclose(uv.reshape(-1, 8, 2), expected, rtol=0, atol=1e-3)


# --- 2 and 3. labels from the raw scan ---------------------------------------------------------------------


@pytest.mark.parametrize("aug,seed", CASES, ids=CASE_IDS)
@pytest.mark.parametrize("split,i", FRAMES, ids=FRAME_IDS)
def test_image_labels_equal_labels_made_from_the_raw_scan(store_root, kitti_root, aug, seed, split, i):
    ds = dataset(store_root, split, aug, seed)
    s = ds.load_numpy(i, epoch=0)
    raw = raw_of(kitti_root, ds, s)
    assert s["lidar_to_frame"].dtype == np.float64 and s["K"].dtype == np.float64
    if "flip" in aug:
        assert np.linalg.det(s["lidar_to_frame"][:3, :3]) == pytest.approx(-1.0)
    points = scan_in_frame(raw, s)
    h, w = s["image_size"]
    expected = depth_index_of(points, s["K"], (h, w), s["cam_to_frame"], ds.label_config, source_extent(aug, raw, s))
    di = s["depth_index"]
    assert di.dtype == np.int16
    assert di.shape == (math.ceil(h / 4), math.ceil(w / 4))
    np.testing.assert_array_equal(di, expected)
    assert np.count_nonzero(di >= 0) > 1000  # not a vacuous map
    fo = s["frustum_occupancy"]
    assert fo.dtype == np.int8 and fo.shape == (80,) + di.shape
    np.testing.assert_array_equal(fo, frustum_occupancy(expected, ds.label_config.bins.num_bins))
    # and CONVENTIONS' definition, written out: 1 at the cell's bin, 0 in front of it, -1 behind / empty
    d = np.arange(80)[:, None, None]
    seen = (expected >= 0)[None]
    reference = np.where(seen & (d == expected[None]), 1, np.where(seen & (d < expected[None]), 0, -1))
    np.testing.assert_array_equal(fo, reference)


@pytest.mark.parametrize("aug,seed", [("none", 0), ("flip", 0), ("crop", 1), ("flip+crop", 3)])
@pytest.mark.parametrize("split,i", FRAMES, ids=FRAME_IDS)
def test_voxel_grid_equals_grid_made_from_the_raw_scan(store_root, kitti_root, aug, seed, split, i):
    ds = dataset(store_root, split, aug, seed)
    s = ds.load_numpy(i, epoch=0)
    raw = raw_of(kitti_root, ds, s)
    points = scan_in_frame(raw, s)  # after a flip: the mirrored points (lidar_to_frame has det -1)
    origin = s["lidar_to_frame"][:3, 3]  # ... and the mirrored LiDAR origin
    expected = voxel_occupancy(points, origin, ds.label_config.grid)
    vox = s["voxel_occupancy"]
    assert vox.dtype == np.int8 and vox.shape == (280, 376, 25)
    np.testing.assert_array_equal(vox, expected)
    assert {-1, 0, 1} <= set(np.unique(vox).tolist())


@pytest.mark.parametrize("split,i", FRAMES, ids=FRAME_IDS)
def test_points_dropped_by_the_store_change_no_label(store_root, kitti_root, split, i):
    """The store keeps the points whose segment from the LiDAR reaches x > 0; the others are behind the
    camera and behind the grid (x >= 2), so no label made from the whole raw scan differs."""
    ds = dataset(store_root, split, fields=("points",) + tuple(f for f in ALL_FIELDS if f != "points"))
    s = ds.load_numpy(i, epoch=0)
    raw = raw_of(kitti_root, ds, s)
    points = scan_in_frame(raw, s)
    origin = s["lidar_to_frame"][:3, 3]
    assert origin[0] <= 0  # so a segment reaches x > 0 only if its point does
    kept = points[:, 0] > 0
    np.testing.assert_array_equal(s["points"], points[kept])
    np.testing.assert_array_equal(s["point_origins"], origin)
    dropped = points[~kept]
    assert len(dropped) > 1000  # the sample really drops something
    depth = transform_points(invert(s["cam_to_frame"]), dropped)[:, 2]
    assert np.all(depth < 0)  # behind the camera: cannot project into the image
    assert np.all(dropped[:, 0] < ds.label_config.grid.range_min[0])
    config = ds.label_config
    np.testing.assert_array_equal(
        depth_index_of(points[kept], s["K"], s["image_size"], s["cam_to_frame"], config),
        depth_index_of(points, s["K"], s["image_size"], s["cam_to_frame"], config),
    )
    np.testing.assert_array_equal(
        voxel_occupancy(points[kept], origin, config.grid), voxel_occupancy(points, origin, config.grid)
    )


# --- 4. the image --------------------------------------------------------------------------------------


@pytest.mark.parametrize("aug,seed", CASES, ids=CASE_IDS)
@pytest.mark.parametrize("split,i", FRAMES, ids=FRAME_IDS)
def test_image_is_the_original_png_mirrored_or_warped(store_root, kitti_root, aug, seed, split, i):
    ds = dataset(store_root, split, aug, seed)
    s = ds.load_numpy(i, epoch=0)
    raw = raw_of(kitti_root, ds, s)
    _, A = pixel_maps(aug, raw, s)
    original = raw["image"]
    if aug == "none":
        expected = original
    elif aug == "flip":
        expected = original[:, ::-1]
    else:
        source = original[:, ::-1] if "flip" in aug else original
        expected = cv2.warpAffine(
            np.ascontiguousarray(source),
            A[:2],
            OUT_SIZE[::-1],
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
    assert s["image"].dtype == np.uint8
    assert tuple(s["image_size"]) == s["image"].shape[:2]
    np.testing.assert_array_equal(s["image"], expected)
    t = ds[(0, i)]["image"]
    assert t.dtype == torch.uint8 and tuple(t.shape) == (3,) + expected.shape[:2]
    assert torch.equal(t, torch.from_numpy(np.ascontiguousarray(expected.transpose(2, 0, 1))))


def test_resize_and_crop_matrices_are_the_documented_ones(store_root, kitti_root):
    """Resize: u' = a (u + 0.5) - 0.5, image centred vertically, a = W_out / W. Crop: the matrix drawn from
    default_rng([seed, epoch, index]) with GUPNet's distributions; other seeds give other crops."""
    crops = []
    for i in range(4):
        s = dataset(store_root, "trainval", "resize").load_numpy(i, epoch=0)
        raw = raw_of(kitti_root, dataset(store_root), s)
        h, w = raw["image"].shape[:2]
        _, A = pixel_maps("resize", raw, s)
        a = OUT_SIZE[1] / w
        c = (OUT_SIZE[0] - 1) / 2 - a * (h - 1) / 2
        expected = np.array([[a, 0, 0.5 * a - 0.5], [0, a, c], [0, 0, 1]])
        # A = K' K^-1: its translations are terms of ~10^3 px (K' fx * -cx / fx) that cancel
        assert_close(A, expected, ulps=1024, scale=np.abs(s["K"]).max())
        for seed in (0, 1, 2, 5):
            s = dataset(store_root, "trainval", "crop", seed).load_numpy(i, epoch=0)
            _, A = pixel_maps("crop", raw, s)
            assert OUT_SIZE[1] / (1.4 * w) - 1e-12 <= A[0, 0] <= OUT_SIZE[1] / (0.6 * w) + 1e-12
            rng = np.random.default_rng([seed, 0, s["index"]])
            params = RandomCropScale(p=1.0).sample_params({"camera": Camera(raw["K"], np.eye(4), (h, w))}, rng)
            assert_close(A, params["matrix"], ulps=1024, scale=np.abs(s["K"]).max())
            crops.append(A)
    assert len({tuple(np.round(A.ravel(), 6)) for A in crops}) == len(crops)


# --- 5. objects, ids, dtypes ----------------------------------------------------------------------------


@pytest.mark.parametrize("aug,seed", CASES, ids=CASE_IDS)
@pytest.mark.parametrize("split,i", FRAMES, ids=FRAME_IDS)
def test_objects_match_the_raw_label_rows(store_root, kitti_root, aug, seed, split, i):
    ds = dataset(store_root, split, aug, seed)
    s = ds.load_numpy(i, epoch=0)
    raw = raw_of(kitti_root, ds, s)
    exp = expected_objects(aug, raw, s, ds.classes)
    rows = exp["rows"]
    assert ds.classes == ("Car", "Pedestrian", "Cyclist")
    # the raw rows come from the label file named by frame_id: they match only if it is the KITTI id
    assert s["frame_id"] in (("000000",) if split == "test" else TRAINVAL_IDS)
    for key in PER_OBJECT:
        assert len(s[key]) == len(rows), key
    # pixels, up to ~1280, through the pixel map recovered from K' K^-1
    assert_close(s["boxes_2d"], exp["boxes_2d"], ulps=1024, scale=np.abs(s["K"]).max())
    assert_close(s["ignore_boxes_2d"], exp["ignore"].reshape(-1, 4), ulps=1024, scale=np.abs(s["K"]).max())
    if "visible_fraction" in exp:
        np.testing.assert_allclose(s["visible_fraction"], exp["visible_fraction"], rtol=0, atol=1e-9)
    if split == "test":
        assert len(rows) == 0 and s["boxes_3d"].shape == (0, 7) and s["ignore_boxes_2d"].shape == (0, 4)
        return
    objs = raw["objects"]
    types = np.asarray(objs.type).astype(str)[rows]
    np.testing.assert_array_equal(np.asarray(ds.classes)[s["labels"]], types)
    assert s["labels"].dtype == np.int64
    np.testing.assert_array_equal(s["occlusion"], objs.occluded[rows])
    np.testing.assert_array_equal(s["truncation"], objs.truncated[rows].astype(np.float32))
    levels = [kitti_level(objs.bbox[r], objs.occluded[r], objs.truncated[r]) for r in rows]
    np.testing.assert_array_equal(s["difficulty"], levels)
    assert s["difficulty"].dtype == np.int8
    if "flip" in aug:
        np.testing.assert_allclose(wrap(s["alpha"] - (np.pi - objs.alpha[rows])), 0, atol=1e-12)
        np.testing.assert_allclose(wrap(s["rotation_y"] - (np.pi - objs.rotation_y[rows])), 0, atol=1e-12)
    else:
        np.testing.assert_allclose(wrap(s["alpha"] - objs.alpha[rows]), 0, atol=1e-12)
        np.testing.assert_allclose(wrap(s["rotation_y"] - objs.rotation_y[rows]), 0, atol=1e-12)


def test_difficulty_levels_cover_easy_moderate_and_none(store_root, kitti_root):
    """The sample holds easy (0), moderate (1) and no-level (-1) objects: the rule is really exercised."""
    ds = dataset(store_root)
    seen = set()
    for i in range(len(ds)):
        seen.update(ds.load_numpy(i, epoch=0)["difficulty"].tolist())
    assert {-1, 0, 1} <= seen


def test_other_classes_index_into_ds_classes(store_root, kitti_root):
    ds = OccDataset(store_root, split="trainval", classes=("Truck", "Car"))
    for i in range(len(ds)):
        s = ds.load_numpy(i, epoch=0)
        raw = raw_of(kitti_root, ds, s)
        rows, dontcare = raw_rows(raw, ds.classes)
        types = np.asarray(raw["objects"].type).astype(str)
        np.testing.assert_array_equal(s["labels"], [ds.classes.index(t) for t in types[rows]])
        np.testing.assert_array_equal(s["boxes_2d"], raw["objects"].bbox[rows])
        np.testing.assert_array_equal(s["ignore_boxes_2d"], raw["objects"].bbox[dontcare].reshape(-1, 4))
    val = OccDataset(store_root, split="val", classes=("Truck", "Car"))
    first = val.load_numpy(0, epoch=0)
    assert first["frame_id"] == "000001" and first["labels"].tolist() == [0, 1]


def test_frame_ids_are_the_kitti_ids(store_root):
    ds = dataset(store_root)
    assert sorted(ds.load_numpy(i, epoch=0)["frame_id"] for i in range(len(ds))) == list(TRAINVAL_IDS)
    assert dataset(store_root, "test").load_numpy(0, epoch=0)["frame_id"] == "000000"


@pytest.mark.parametrize("aug,seed", [("none", 0), ("flip", 0), ("resize", 0), ("flip+crop", 3)])
@pytest.mark.parametrize("split,i", [("trainval", 0), ("trainval", 3), ("test", 0)])
def test_tensors_have_the_documented_dtypes_and_shapes(store_root, aug, seed, split, i):
    ds = dataset(store_root, split, aug, seed)
    n = ds.load_numpy(i, epoch=0)
    t = ds[(0, i)]
    h, w = n["image"].shape[:2]
    hf, wf = math.ceil(h / 4), math.ceil(w / 4)
    m, g = len(n["labels"]), len(n["ignore_boxes_2d"])
    expected = {
        "image": (torch.uint8, (3, h, w)),
        "K": (torch.float32, (3, 3)),
        "lidar_to_frame": (torch.float32, (4, 4)),
        "cam_to_frame": (torch.float32, (4, 4)),
        "boxes_3d": (torch.float32, (m, 7)),
        "boxes_2d": (torch.float32, (m, 4)),
        "labels": (torch.int64, (m,)),
        "difficulty": (torch.int8, (m,)),
        "ignore_boxes_2d": (torch.float32, (g, 4)),
        "depth_index": (torch.int16, (hf, wf)),
        "frustum_occupancy": (torch.int8, (80, hf, wf)),
        "voxel_occupancy": (torch.int8, (280, 376, 25)),
    }
    for key, (dtype, shape) in expected.items():
        assert t[key].dtype == dtype, key
        assert tuple(t[key].shape) == shape, key
    assert t["frame_id"] == n["frame_id"] and isinstance(t["frame_id"], str)
    assert t["index"] == n["index"] and isinstance(t["index"], int)
    assert "label_config" not in t
    for key in ("K", "lidar_to_frame", "cam_to_frame", "boxes_3d", "boxes_2d", "ignore_boxes_2d"):
        assert torch.equal(t[key], torch.from_numpy(np.asarray(n[key], dtype=np.float32))), key
    for key in ("labels", "difficulty", "depth_index", "frustum_occupancy", "voxel_occupancy"):
        assert torch.equal(t[key], torch.from_numpy(n[key])), key


# --- 6. fields ------------------------------------------------------------------------------------------


def _record_reads(monkeypatch) -> list[str]:
    names: list[str] = []
    original = Store.read

    def read(self, i, name, crop=True):
        names.append(name)
        return original(self, i, name, crop)

    monkeypatch.setattr(Store, "read", read)
    return names


def _forbid(monkeypatch, module: str, name: str) -> None:
    def forbidden(*args, **kwargs):
        raise AssertionError(f"{module}.{name} was called")

    monkeypatch.setattr(f"{module}.{name}", forbidden)  # raising: a name that is not there is a stale test


@pytest.mark.parametrize("aug", ["none", "flip+crop"])
def test_image_and_objects_only_read_no_label_array(store_root, monkeypatch, aug):
    fields = ("image", "objects")
    ds = OccDataset(store_root, split="trainval", transforms=AUGMENTATIONS[aug](), fields=fields)
    names = _record_reads(monkeypatch)
    for name in ("frustum_occupancy", "depth_index_map", "voxel_occupancy"):  # the label stage makes none
        _forbid(monkeypatch, "occdata.labels.stage", name)
    for i in range(len(ds)):
        s = ds.load_numpy(i, epoch=0)
        t = ds[(0, i)]
        for sample in (s, t):
            for key in ("depth_index", "frustum_occupancy", "voxel_occupancy", "points", "point_origins"):
                assert key not in sample
            assert "image" in sample and "boxes_3d" in sample and "labels" in sample
    assert names and set(names) == {"image"}


@pytest.mark.parametrize("aug", ["none", "flip", "crop"])
def test_without_frustum_field_frustum_is_not_computed(store_root, kitti_root, monkeypatch, aug):
    fields = ("image", "objects", "depth_index", "voxel_occupancy")
    ds = OccDataset(store_root, split="trainval", transforms=AUGMENTATIONS[aug](), fields=fields)
    _forbid(monkeypatch, "occdata.labels.stage", "frustum_occupancy")
    s = ds.load_numpy(1, epoch=0)
    assert "frustum_occupancy" not in s and "frustum_occupancy" not in ds[(0, 1)]
    raw = raw_of(kitti_root, ds, s)
    expected = depth_index_of(
        scan_in_frame(raw, s), s["K"], s["image_size"], s["cam_to_frame"], ds.label_config, source_extent(aug, raw, s)
    )
    np.testing.assert_array_equal(s["depth_index"], expected)


def test_frustum_without_depth_index_field(store_root, monkeypatch):
    ds = OccDataset(store_root, split="trainval", fields=("frustum_occupancy",))
    names = _record_reads(monkeypatch)
    s = ds.load_numpy(0, epoch=0)
    assert "depth_index" not in s and "image" not in s and "boxes_3d" not in s and "voxel_occupancy" not in s
    assert names == ["labels/default/depth_index"]
    full = dataset(store_root).load_numpy(0, epoch=0)
    np.testing.assert_array_equal(s["frustum_occupancy"], full["frustum_occupancy"])


def test_objects_without_image_are_augmented_from_the_image_size(store_root):
    """fields=("objects",) reads no pixels; a crop still draws the same window (from image_size) and maps the
    objects exactly as for a sample with its image."""
    aug = Compose([RandomFlip(p=1.0), RandomCropScale(p=1.0)])
    bare = OccDataset(store_root, split="trainval", transforms=aug, seed=3, fields=("objects",))
    full = dataset(store_root, "trainval", "flip+crop", 3)
    for i in range(len(bare)):
        a, b = bare.load_numpy(i, epoch=0), full.load_numpy(i, epoch=0)
        assert "image" not in a and a["image_size"] == b["image_size"] == OUT_SIZE
        for key in ("K",) + PER_OBJECT + ("ignore_boxes_2d", "visible_fraction"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_a_pickled_dataset_gives_the_same_samples(store_root):
    """What a spawned DataLoader worker receives: the dataset without its open store, reopened lazily."""
    ds = dataset(store_root, "trainval", "flip+crop", 3)
    ds.load_numpy(0, epoch=0)  # the store is open
    copy = pickle.loads(pickle.dumps(ds))
    assert copy._store is None
    for i in range(len(ds)):
        a, b = ds[(0, i)], copy[(0, i)]
        _assert_batches_equal(a, b)


def test_unknown_field_is_refused(store_root):
    with pytest.raises(ValueError, match="unknown fields"):
        OccDataset(store_root, fields=("image", "lidar"))


# --- 7. DataLoader ----------------------------------------------------------------------------------------


def _assert_batches_equal(got: dict, expected: dict) -> None:
    assert got.keys() == expected.keys()
    for key, value in expected.items():
        other = got[key]
        if isinstance(value, torch.Tensor):
            assert other.dtype == value.dtype and torch.equal(other, value), key
        elif isinstance(value, list) and value and isinstance(value[0], torch.Tensor):
            assert len(other) == len(value), key
            assert all(torch.equal(a, b) for a, b in zip(other, value, strict=True)), key
        else:
            assert other == value, key


LOADER_FIELDS = ("image", "objects", "depth_index", "voxel_occupancy", "points")


def _loader_dataset(store_root) -> OccDataset:
    transforms = Compose([RandomFlip(p=0.5), RandomCropScale(p=0.5)])
    return OccDataset(store_root, split="trainval", transforms=transforms, seed=11, fields=LOADER_FIELDS)


def test_dataloader_with_workers_matches_a_plain_loop(store_root):
    """With EpochSampler the workers draw exactly what dataset[(epoch, i)] draws in one process."""
    ds = _loader_dataset(store_root)
    sampler = EpochSampler(ds, shuffle=False)
    loader = DataLoader(
        ds, batch_size=2, sampler=sampler, num_workers=2, persistent_workers=True, collate_fn=ds.collate
    )
    got = list(loader)
    expected = [OccDataset.collate([ds[(0, i)] for i in (k, k + 1)]) for k in (0, 2)]
    assert len(got) == 2
    for g, e in zip(got, expected, strict=True):
        _assert_batches_equal(g, e)


def test_epoch_sampler_draws_new_augmentations_with_persistent_workers(store_root):
    ds = _loader_dataset(store_root)
    sampler = EpochSampler(ds, shuffle=True, seed=3)
    loader = DataLoader(
        ds, batch_size=2, sampler=sampler, num_workers=2, persistent_workers=True, collate_fn=ds.collate
    )
    by_epoch = []
    for epoch in (0, 1):
        sampler.set_epoch(epoch)
        order = [i for _, i in sampler]
        assert all(e == epoch for e, _ in sampler)
        got = list(loader)
        expected = [OccDataset.collate([ds[(epoch, i)] for i in order[k : k + 2]]) for k in (0, 2)]
        for g, e in zip(got, expected, strict=True):
            _assert_batches_equal(g, e)
        by_epoch.append({fid: b["K"][j] for b in got for j, fid in enumerate(b["frame_id"])})
    assert by_epoch[0].keys() == by_epoch[1].keys() == set(TRAINVAL_IDS)
    assert any(not torch.equal(by_epoch[0][f], by_epoch[1][f]) for f in TRAINVAL_IDS)


def test_pin_memory_works_on_cpu(store_root):
    ds = _loader_dataset(store_root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "pin_memory ... no accelerator" on a CPU-only machine
        loader = DataLoader(
            ds,
            batch_size=2,
            sampler=EpochSampler(ds, shuffle=False),
            num_workers=2,
            pin_memory=True,
            collate_fn=OccDataset.collate,
        )
        got = list(loader)
    expected = [OccDataset.collate([ds[(0, i)] for i in (k, k + 1)]) for k in (0, 2)]
    for g, e in zip(got, expected, strict=True):
        _assert_batches_equal(g, e)


# --- 8. collate -----------------------------------------------------------------------------------------


def test_collate_pads_objects_and_counts_them(store_root):
    train = dataset(store_root, "trainval", "resize")
    test = dataset(store_root, "test", "resize")
    by_id = {train.load_numpy(i, epoch=0)["frame_id"]: i for i in range(len(train))}
    samples = [train[by_id["000000"]], train[by_id["000001"]], test[(0, 0)]]
    counts = [len(s["labels"]) for s in samples]
    ignores = [len(s["ignore_boxes_2d"]) for s in samples]
    assert counts == [1, 2, 0] and ignores == [0, 4, 0]
    batch = OccDataset.collate(samples)
    assert batch["num_objects"].tolist() == counts and batch["num_objects"].dtype == torch.int64
    assert batch["num_ignore"].tolist() == ignores
    assert batch["object_mask"].dtype == torch.bool
    assert batch["object_mask"].tolist() == [[True, False], [True, True], [False, False]]
    assert tuple(batch["boxes_3d"].shape) == (3, 2, 7)
    assert tuple(batch["boxes_2d"].shape) == (3, 2, 4)
    assert tuple(batch["ignore_boxes_2d"].shape) == (3, 4, 4)
    assert batch["labels"].dtype == torch.int64
    for key in PER_OBJECT + ("num_points", "visible_fraction"):
        fill = -1 if key == "labels" else 0
        assert batch[key].shape[:2] == (3, 2), key
        assert batch[key].dtype == samples[0][key].dtype, key
        for b, s in enumerate(samples):
            assert torch.equal(batch[key][b, : counts[b]], s[key]), key
            assert torch.all(batch[key][b, counts[b] :] == fill), key
    for b, s in enumerate(samples):
        assert torch.equal(batch["ignore_boxes_2d"][b, : ignores[b]], s["ignore_boxes_2d"])
        assert torch.all(batch["ignore_boxes_2d"][b, ignores[b] :] == 0)
    assert tuple(batch["image"].shape) == (3, 3) + OUT_SIZE
    assert tuple(batch["depth_index"].shape) == (3, 96, 320)
    assert tuple(batch["frustum_occupancy"].shape) == (3, 80, 96, 320)
    assert tuple(batch["voxel_occupancy"].shape) == (3, 280, 376, 25)
    assert batch["frame_id"] == ["000000", "000001", "000000"]
    assert batch["index"] == [s["index"] for s in samples]
    for b, s in enumerate(samples):
        for key in ("image", "K", "depth_index", "voxel_occupancy"):
            assert torch.equal(batch[key][b], s[key]), key


def test_collate_refuses_images_of_different_sizes(store_root):
    ds = dataset(store_root)
    sizes = {ds.load_numpy(i, epoch=0)["image_size"] for i in range(len(ds))}
    assert len(sizes) > 1  # 1224x370, 1242x375 and 1238x374
    with pytest.raises(ValueError, match=r"'image' of different shapes .*add a Resize"):
        OccDataset.collate([ds[(0, i)] for i in range(len(ds))])
    with pytest.raises(ValueError, match="empty"):
        OccDataset.collate([])


def test_collate_keeps_the_key_order_and_promotes_mixed_dtypes():
    a = {"index": 0, "labels": torch.tensor([1, 2]), "boxes_2d": torch.ones(2, 4, dtype=torch.float64),
         "x": torch.tensor([1], dtype=torch.int16), "ignore_boxes_2d": torch.zeros(0, 4), "frame_id": "a"}  # fmt: skip
    b = {"index": 1, "labels": torch.tensor([0], dtype=torch.int32), "boxes_2d": torch.ones(1, 4),
         "x": torch.tensor([70000]), "ignore_boxes_2d": torch.ones(3, 4), "frame_id": "b"}  # fmt: skip
    batch = OccDataset.collate([a, b])
    # each count right after its first per-object field, the mask last (as before the shared-memory layout)
    assert list(batch) == ["index", "labels", "num_objects", "boxes_2d", "x", "ignore_boxes_2d", "num_ignore",
                           "frame_id", "object_mask"]  # fmt: skip
    assert batch["x"].tolist() == [[1], [70000]] and batch["x"].dtype == torch.int64  # promoted, not wrapped
    assert batch["labels"].dtype == torch.int64 and batch["labels"].tolist() == [[1, 2], [0, -1]]
    assert batch["boxes_2d"].dtype == torch.float64
    assert batch["num_ignore"].tolist() == [0, 3] and batch["object_mask"].tolist() == [[True, True], [True, False]]


class _TwoSamples(torch.utils.data.Dataset):
    def __init__(self, samples):
        self.samples = samples

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]


def test_collate_in_a_worker_sends_large_fields_through_one_slot_and_small_ones_by_value(store_root):
    # real samples: the large fields travel in one shared slot, each small one in memory of its own (holding the
    # labels holds no image); occdata.shared_batches, tests/test_shared_batches.py
    ds = dataset(store_root, "trainval", "resize")
    samples = [ds[(0, i)] for i in range(4)]
    loader = DataLoader(_TwoSamples(samples), batch_size=2, num_workers=2, collate_fn=OccDataset.collate)
    for k, batch in enumerate(loader):
        expected = OccDataset.collate(samples[2 * k : 2 * k + 2])
        _assert_batches_equal(batch, expected)
        assert list(batch) == list(expected)
        tensors = {key: v for key, v in batch.items() if isinstance(v, torch.Tensor)}
        small = {key for key, v in tensors.items() if v.nbytes <= 1 << 16}
        assert {"labels", "num_objects", "object_mask", "K"} <= small
        assert all(tensors[key].untyped_storage().nbytes() == tensors[key].nbytes for key in small)
        large = {key: tensors[key] for key in tensors.keys() - small}
        assert {"image", "depth_index", "frustum_occupancy", "voxel_occupancy"} <= large.keys()
        starts = sorted((v.data_ptr(), v.nbytes) for v in large.values())
        span = starts[-1][0] + starts[-1][1] - starts[0][0]
        assert span <= sum(-(-n // 64) * 64 for _, n in starts)  # side by side in one slot


# --- 9. splits and label sets ----------------------------------------------------------------------------


def test_splits(store_root, kitti_root):
    trainval = dataset(store_root, "trainval")
    assert len(trainval) == 4
    assert sorted(trainval.load_numpy(i, epoch=0)["frame_id"] for i in range(4)) == list(TRAINVAL_IDS)
    for split, ids in (("train", ["000000", "000003"]), ("val", ["000001", "000006"])):
        ds = dataset(store_root, split)
        assert sorted(ds.load_numpy(i, epoch=0)["frame_id"] for i in range(len(ds))) == ids
    test = dataset(store_root, "test")
    assert len(test) == 1
    s = test.load_numpy(0, epoch=0)
    assert s["frame_id"] == "000000" and len(s["labels"]) == 0 and len(s["boxes_3d"]) == 0
    # KITTI has two frames 000000: the test split's is testing/000000, not training/000000
    np.testing.assert_array_equal(s["image"], _raw(str(kitti_root), "testing", "000000")["image"])


def test_unknown_split_names_the_store_and_its_splits(store_root):
    with pytest.raises(ValueError) as info:
        OccDataset(store_root, split="valid")
    message = str(info.value)
    assert str(store_root) in message and "'valid'" in message
    for split in ("test", "train", "val"):
        assert split in message


def test_unknown_label_set_is_refused(store_root):
    with pytest.raises(ValueError, match=r"no label set 'paper'.*default"):
        OccDataset(store_root, split="trainval", label_set="paper")


@pytest.mark.parametrize("shape", [(375, 1242, 3), (7, 5, 4), (6, 9, 1), (0, 4, 3)])
@pytest.mark.parametrize("view", ["contiguous", "mirrored"])
def test_channels_first_is_the_transposed_copy(shape, view):
    # the (C, H, W) image a sample's tensor holds: byte for byte numpy's transpose, whichever path made it
    image = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    image = image[:, ::-1] if view == "mirrored" else image
    out = channels_first(image)
    assert out.flags.c_contiguous and out.dtype == np.uint8
    assert np.array_equal(out, image.transpose(2, 0, 1))
