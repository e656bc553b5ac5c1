"""The sparse depth map (``depth_map``): against a loop over the points of the real KITTI frames, plain and
after every augmentation, and against the depth-index map made from the same points."""

from __future__ import annotations

import numpy as np
import pytest
from reference_labels import load_kitti_sample, ref_depth_map
from tolerance import assert_close

from occdata.dataset import OccDataset
from occdata.geometry import invert, transform_points
from occdata.labels.depth_index import depth_map
from occdata.transforms import Compose, RandomFlip, Resize, Transform, crop_scale_matrix
from occdata.transforms import functional as F

KITTI_FRAMES = ("000000", "000001", "000003", "000006")


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_kitti_depth_map_matches_a_loop_over_the_points(kitti_root, frame_id):
    s = load_kitti_sample(kitti_root, frame_id)
    points_cam = transform_points(invert(s.frame.cam_to_frame), s.points_frame)
    got = depth_map(points_cam, s.frame.K, s.image_size)
    want = ref_depth_map(points_cam, s.frame.K, s.image_size)
    assert got.dtype == np.float32 and got.shape == tuple(s.image_size)
    np.testing.assert_array_equal(got, want)
    assert (got > 0).sum() > 10_000 and got.min() == 0.0  # a real, sparse map
    # the extent: a point counts only where the pixel's centre shows the source image
    h, w = s.image_size
    extent = np.array([100.5, -0.5, w - 200.5, h - 50.5])
    valid = np.zeros((h, w), dtype=bool)
    valid[: h - 50, 101 : w - 200] = True
    np.testing.assert_array_equal(
        depth_map(points_cam, s.frame.K, s.image_size, extent),
        ref_depth_map(points_cam, s.frame.K, s.image_size, valid),
    )


class Window(Transform):
    """A fixed crop window of ``width`` input pixels about ``centre``, warped to ``out_size``."""

    def __init__(self, centre, width, out_size=(384, 1280)):
        self.matrix = crop_scale_matrix(centre, width, out_size)
        self.out_size = out_size

    def transform(self, leaf, params):
        return F.affine(leaf, self.matrix, self.out_size)


AUGMENTATIONS = {
    "none": None,
    "flip": RandomFlip(p=1.0),
    "zoom-in": Window((700.0, 200.0), 700.0),
    "zoom-out": Window((500.0, 150.0), 1800.0),  # the window reaches past the image: padding
    "resize": Resize((300, 1000)),
    "flip+zoom-out": Compose([RandomFlip(p=1.0), Window((600.0, 190.0), 1600.0)]),
}


@pytest.mark.parametrize("aug", AUGMENTATIONS)
def test_depth_map_after_each_augmentation_is_the_loop_over_the_final_points(kitti_sample_store, aug):
    fields = ("depth_map", "points", "image_valid")
    ds = OccDataset(kitti_sample_store, split="trainval", transforms=AUGMENTATIONS[aug], fields=fields)
    for i in range(len(ds)):
        s = ds.load_numpy(i, epoch=0)
        # the loop's own camera transform, not occdata's: the rigid inverse (p - t) R, written out term by term
        # (no BLAS or LAPACK kernel, whose summation order may differ by machine)
        R, t = s["cam_to_frame"][:3, :3], s["cam_to_frame"][:3, 3]
        d = s["points"][:, :3] - t
        points_cam = d[:, 0:1] * R[0] + d[:, 1:2] * R[1] + d[:, 2:3] * R[2]
        size = s["depth_map"].shape
        want = ref_depth_map(points_cam, s["K"], size, s["image_valid"])
        got = s["depth_map"]
        assert np.array_equal(got > 0, want > 0), f"sample {i}: {((got > 0) != (want > 0)).sum()} pixels differ"
        assert_close(got, want, ulps=4, scale=80.0)  # metres, float32 rounding of the same z
        assert (got > 0).sum() > 2000
        if aug in ("zoom-out", "flip+zoom-out"):
            assert (~s["image_valid"]).sum() > 10_000 and not (got[~s["image_valid"]] > 0).any()


def test_depth_index_is_the_bin_of_the_nearest_depth_of_its_cell(kitti_sample_store):
    """One pixel rule for both maps: a cell's depth index is the bin of its pixels' smallest depth in range."""
    transforms = Compose([RandomFlip(p=0.5), Window((600.0, 190.0), 1600.0)])
    ds = OccDataset(kitti_sample_store, split="trainval", transforms=transforms, fields=("depth_map", "depth_index"))
    bins, s_ = ds.label_config.bins, ds.label_config.stride
    for i in range(len(ds)):
        s = ds.load_numpy(i, epoch=1)
        dm, di = s["depth_map"], s["depth_index"]
        h, w = dm.shape
        padded = np.zeros((di.shape[0] * s_, di.shape[1] * s_), dtype=np.float64)
        padded[:h, :w] = np.where(dm > 0, dm, np.inf)
        # smallest depth of a cell among the pixels whose depth lies in the bins' range
        in_range = np.where((padded >= bins.depth_min) & (padded < bins.depth_max), padded, np.inf)
        cells = in_range.reshape(di.shape[0], s_, di.shape[1], s_).min(axis=(1, 3))
        has = np.isfinite(cells)
        np.testing.assert_array_equal(di >= 0, has)
        np.testing.assert_array_equal(di[has], bins.index(cells[has].astype(np.float32).astype(np.float64)))
