"""The ``P2`` and ``boxes_kitti`` fields of OccDataset on the real KITTI frames and a simulated Waymo store.

Every check goes back to an independent construction: KITTI's own (the devkit's corners of a box from its
bottom centre, h, w, l, ry, :func:`kitti_corners_rect`, projected with ``P2``) against the sample's 3D boxes
(:func:`box_corners` in the sample frame, mapped to the image camera by the inverse of ``cam_to_frame`` and
projected with ``K``), and, for KITTI without transforms, the raw label_2 rows and calibration files.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from simulated_stores import simulated_waymo_store
from tolerance import assert_close

from occdata.dataset import ALL_FIELDS, DEFAULT_FIELDS, OccDataset, sample_fields
from occdata.formats.kitti_files import read_calib, read_labels
from occdata.geometry import box_corners, invert, kitti_corners_rect, project, transform_points
from occdata.sample import Camera
from occdata.transforms import Compose, RandomCropScale, RandomFlip, Resize, Transform, affine, crop_scale_matrix

OUT_SIZE = (384, 1280)
FIELDS = ("objects", "P2", "boxes_kitti")
PIXEL_RTOL = 1e-6  # of the largest pixel coordinate compared


class FixedCropScale(Transform):
    """A crop window ``factor`` times the image's width about a centre shifted by (dx W, dy H), warped to
    OUT_SIZE: factor < 1 zooms in, factor > 1 zooms out (padding the borders)."""

    def __init__(self, factor: float, dx: float, dy: float):
        self.factor, self.dx, self.dy = factor, dx, dy

    def sample_params(self, sample: Mapping[str, Any], rng: np.random.Generator) -> dict:
        camera = next(v for v in sample.values() if isinstance(v, Camera))
        h, w = camera.image_size
        centre = ((w - 1) / 2 + self.dx * w, (h - 1) / 2 + self.dy * h)
        return {"matrix": crop_scale_matrix(centre, self.factor * w, OUT_SIZE)}

    def transform(self, leaf: Any, params: dict) -> Any:
        return affine(leaf, params["matrix"], OUT_SIZE)


AUGMENTATIONS = {
    "none": lambda: None,
    "flip": lambda: RandomFlip(p=1.0),
    "zoom_in": lambda: FixedCropScale(0.8, 0.03, -0.02),
    "zoom_out": lambda: FixedCropScale(1.35, -0.05, 0.04),
    "random_crop": lambda: RandomCropScale(p=1.0),
    "resize": lambda: Resize(),
    "flip+zoom_in": lambda: Compose([RandomFlip(p=1.0), FixedCropScale(0.8, 0.03, -0.02)]),
    "flip+zoom_out": lambda: Compose([RandomFlip(p=1.0), FixedCropScale(1.35, -0.05, 0.04)]),
}


@pytest.fixture(scope="module")
def waymo_store(tmp_path_factory) -> Path:
    return simulated_waymo_store(tmp_path_factory.mktemp("waymo_kitti_fields"), frames=2)


STORES = {"kitti": ("kitti_sample_store", "trainval"), "waymo": ("waymo_store", "val")}


@functools.cache
def _dataset(root: str, split: str, aug: str, fields: tuple[str, ...] = FIELDS) -> OccDataset:
    return OccDataset(root, split=split, transforms=AUGMENTATIONS[aug](), fields=fields)


def store_and_split(request, store: str) -> tuple[Path, str]:
    fixture, split = STORES[store]
    return request.getfixturevalue(fixture), split


def samples_of(request, store: str, aug: str) -> list[dict]:
    root, split = store_and_split(request, store)
    ds = _dataset(str(root), split, aug)
    return [ds.load_numpy(i, epoch=0) for i in range(len(ds))]


def kitti_box_pixels(P2: np.ndarray, boxes_kitti: np.ndarray) -> np.ndarray:
    """(M, 8, 2): the devkit's corners of each KITTI box projected with P2 (homogeneous divide)."""
    corners = kitti_corners_rect(boxes_kitti[:, :3], boxes_kitti[:, 3:6], boxes_kitti[:, 6])
    hom = np.concatenate([corners, np.ones(corners.shape[:2] + (1,))], axis=2) @ np.asarray(P2).T
    return hom[..., :2] / hom[..., 2:]


def sample_box_pixels(sample: dict) -> np.ndarray:
    """(M, 8, 2): the sample's boxes_3d corners in the image camera, projected with K."""
    corners = box_corners(sample["boxes_3d"]).reshape(-1, 3)
    uv, depth = project(transform_points(invert(sample["cam_to_frame"]), corners), sample["K"])
    assert np.all(depth > 0)
    return uv.reshape(-1, 8, 2)


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


# --- the projection: P2 and boxes_kitti put every corner where the sample's own boxes and camera do ----------


@pytest.mark.parametrize("aug", list(AUGMENTATIONS))
def test_kitti_box_corners_projected_with_p2_are_the_sample_box_corners(request, aug):
    samples = samples_of(request, "kitti", aug)
    assert sum(len(s["boxes_3d"]) for s in samples) >= 7
    for s in samples:
        assert s["P2"].shape == (3, 4) and s["boxes_kitti"].shape == (len(s["boxes_3d"]), 7)
        assert len(s["boxes_3d"]) > 0, s["frame_id"]  # every frame keeps an object: no check is empty
        expected = sample_box_pixels(s)
        got = kitti_box_pixels(s["P2"], s["boxes_kitti"])
        np.testing.assert_allclose(got, expected, rtol=0, atol=PIXEL_RTOL * np.abs(expected).max(), err_msg=aug)
        np.testing.assert_allclose(s["boxes_kitti"][:, 3:6], s["boxes_3d"][:, [5, 4, 3]], rtol=0, atol=0)
        assert np.all((-np.pi <= s["boxes_kitti"][:, 6]) & (s["boxes_kitti"][:, 6] < np.pi))


@pytest.mark.parametrize("aug", list(AUGMENTATIONS))
def test_waymo_boxes_keep_their_centre_and_size_and_turn_by_the_camera_pitch(request, aug):
    """A KITTI box stands along the camera's y axis, a Waymo box along the vehicle's up: the same centre and
    size, each corner within its distance from the centre times the camera's pitch of the one of boxes_3d."""
    samples = samples_of(request, "waymo", aug)
    assert sum(len(s["boxes_3d"]) for s in samples) >= 2
    for s in samples:
        to_cam = invert(s["cam_to_frame"])
        up = to_cam[:3, :3] @ np.array([0.0, 0.0, 1.0])
        pitch = float(np.arccos(min(1.0, -up[1])))
        assert pitch > 1e-4  # a real difference: the simulated FRONT camera's ~0.1 degree
        theirs = transform_points(to_cam, box_corners(s["boxes_3d"]).reshape(-1, 3)).reshape(-1, 8, 3)
        b = s["boxes_kitti"]
        ours = kitti_corners_rect(b[:, :3], b[:, 3:6], b[:, 6])
        np.testing.assert_allclose(ours.mean(axis=1), theirs.mean(axis=1), rtol=0, atol=1e-9)
        np.testing.assert_allclose(b[:, 3:6], s["boxes_3d"][:, [5, 4, 3]], rtol=0, atol=0)
        reach = 0.5 * np.linalg.norm(b[:, 3:6], axis=1)[:, None]
        nearest = np.linalg.norm(ours[:, :, None] - theirs[:, None], axis=3).min(axis=2)
        assert np.all(nearest <= reach * pitch * 1.001 + 1e-9)


@pytest.mark.parametrize("aug", list(AUGMENTATIONS))
@pytest.mark.parametrize("store", list(STORES))
def test_p2_is_the_final_k_with_a_zero_column(request, store, aug):
    """The intrinsics a head decodes with, and no translation: the boxes are in the image camera itself."""
    for s in samples_of(request, store, aug):
        np.testing.assert_array_equal(s["P2"], np.concatenate([s["K"], np.zeros((3, 1))], axis=1))


# --- KITTI without transforms: the raw label_2 rows and calibration -----------------------------------------


def test_kitti_boxes_are_the_label_2_rows_moved_by_the_camera_offset(request, kitti_root):
    root, split = store_and_split(request, "kitti")
    ds = _dataset(str(root), split, "none")
    checked = 0
    for i in range(len(ds)):
        s = ds.load_numpy(i, epoch=0)
        calib = read_calib(kitti_root / "training" / "calib" / f"{s['frame_id']}.txt")
        labels = read_labels(kitti_root / "training" / "label_2" / f"{s['frame_id']}.txt")
        rows = np.flatnonzero(np.isin(np.asarray(labels.type).astype(str), ds.classes))
        K = calib.P2[:, :3]
        t = np.linalg.solve(K, calib.P2[:, 3])  # CONVENTIONS: the rectified reference camera -> camera 2
        bk = s["boxes_kitti"]
        assert len(bk) == len(rows) > 0
        np.testing.assert_array_equal(s["P2"][:, :3], K)  # the file's K, bit for bit
        assert_close(bk[:, :3], labels.location[rows] + t, ulps=256)
        assert_close(bk[:, 3:6], labels.dimensions_hwl[rows], ulps=16)
        assert_close(bk[:, 6], wrap(labels.rotation_y[rows]), ulps=16, scale=np.pi)
        checked += len(rows)
    assert checked == 8  # Car, Pedestrian and Cyclist rows of training 000000, 000001, 000003, 000006


# --- the flip rule: KITTI's mirror of a box -----------------------------------------------------------------


@pytest.mark.parametrize("store", list(STORES))
def test_flip_mirrors_the_bottom_centre_and_takes_ry_to_pi_minus_ry(request, store):
    """CONVENTIONS: rotation_y -> pi - rotation_y (wrapped); the bottom centre's x (the image's u) changes sign."""
    for plain, flipped in zip(samples_of(request, store, "none"), samples_of(request, store, "flip"), strict=True):
        a, b = plain["boxes_kitti"], flipped["boxes_kitti"]
        assert len(a) == len(b) > 0
        assert_close(b[:, 6], wrap(np.pi - a[:, 6]), ulps=16, scale=np.pi)
        assert_close(b[:, 0], -a[:, 0], ulps=64, scale=np.abs(a[:, :3]).max())
        assert_close(b[:, 1:6], a[:, 1:6], ulps=64, scale=np.abs(a[:, :3]).max())
        # the objects' own rotation_y column is flipped by the same rule
        assert_close(flipped["rotation_y"], wrap(np.pi - plain["rotation_y"]), ulps=16, scale=np.pi)


@pytest.mark.parametrize("aug", ["none", "flip", "zoom_out"])
def test_kitti_ry_is_the_objects_rotation_y(request, aug):
    for s in samples_of(request, "kitti", aug):
        assert_close(s["boxes_kitti"][:, 6], s["rotation_y"], ulps=16, scale=np.pi)


# --- fields, tensors and the batch --------------------------------------------------------------------------


def test_asked_for_only_and_listed_in_all_fields(request):
    assert {"P2", "boxes_kitti"} <= set(ALL_FIELDS)
    assert not {"P2", "boxes_kitti"} & set(DEFAULT_FIELDS)
    root, split = store_and_split(request, "kitti")
    default = OccDataset(root, split=split).load_numpy(0, epoch=0)
    assert "P2" not in default and "boxes_kitti" not in default
    only_p2 = _dataset(str(root), split, "none", ("P2",)).load_numpy(0, epoch=0)
    assert "P2" in only_p2 and "boxes_kitti" not in only_p2 and "boxes_3d" not in only_p2
    # boxes_kitti alone reads the objects it is made from: the same rows as with the objects asked for
    alone = _dataset(str(root), split, "none", ("boxes_kitti",))
    with_objects = _dataset(str(root), split, "none")
    for i in range(len(alone)):
        np.testing.assert_array_equal(
            alone.load_numpy(i, epoch=0)["boxes_kitti"], with_objects.load_numpy(i)["boxes_kitti"]
        )


def test_boxes_kitti_of_a_sample_without_objects_is_an_error():
    camera = Camera(np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]]), np.eye(4), (375, 1242))
    assert "P2" in sample_fields({"camera": camera}, {}, ("P2",))
    with pytest.raises(ValueError, match="boxes_kitti are made from the sample's objects"):
        sample_fields({"camera": camera}, {}, ("boxes_kitti",))


@pytest.mark.parametrize("store", list(STORES))
def test_tensors_are_float32_and_the_batch_pads_boxes_kitti(request, store, kitti_root):
    root, split = store_and_split(request, store)
    ds = _dataset(str(root), split, "resize")
    samples = [ds[(0, i)] for i in range(len(ds))]
    if store == "kitti":  # and a frame without objects, from the test split
        samples.append(_dataset(str(root), "test", "resize")[(0, 0)])
    counts = [len(s["labels"]) for s in samples]
    assert len(set(counts)) > 1 or store == "waymo"
    for s in samples:
        assert s["P2"].dtype == torch.float32 and tuple(s["P2"].shape) == (3, 4)
        assert s["boxes_kitti"].dtype == torch.float32 and tuple(s["boxes_kitti"].shape) == (len(s["labels"]), 7)
    batch = OccDataset.collate(samples)
    m = max(counts)
    assert tuple(batch["boxes_kitti"].shape) == (len(samples), m, 7)
    assert tuple(batch["P2"].shape) == (len(samples), 3, 4)
    assert batch["num_objects"].tolist() == counts
    assert batch["object_mask"].tolist() == [[k < c for k in range(m)] for c in counts]
    for b, s in enumerate(samples):
        assert torch.equal(batch["boxes_kitti"][b, : counts[b]], s["boxes_kitti"])
        assert torch.all(batch["boxes_kitti"][b, counts[b] :] == 0)
        assert torch.equal(batch["P2"][b], s["P2"])


def test_batch_of_boxes_kitti_without_labels_masks_its_objects(request):
    """collate's object mask is as wide as the widest per-object field, whichever fields a sample holds."""
    root, split = store_and_split(request, "kitti")
    ds = _dataset(str(root), split, "resize")
    samples = [{"boxes_kitti": ds[(0, i)]["boxes_kitti"]} for i in range(len(ds))]
    counts = [len(s["boxes_kitti"]) for s in samples]
    batch = OccDataset.collate(samples)
    assert batch["object_mask"].tolist() == [[k < c for k in range(max(counts))] for c in counts]
