"""The dense depth map (``depth_dense``): its definition on the real frames, under a zoom-out, and its error on
simulated scenes whose true depth is known."""

from __future__ import annotations

import numpy as np
import pytest
from fixed_window import Window
from reference_labels import load_kitti_sample

from occdata.dataset import OccDataset
from occdata.geometry import invert, transform_points
from occdata.labels.depth_completion import complete_depth, ip_basic_fast
from occdata.labels.depth_index import depth_map
from occdata.transforms import Compose, RandomFlip

K = np.array([[700.0, 0.0, 640.0], [0.0, 700.0, 190.0], [0.0, 0.0, 1.0]])
SIZE = (384, 1280)


def scan_lines(depth_of_pixel, rows: range, cols: range) -> np.ndarray:
    """A sparse map: a point every ``cols`` step on every row of ``rows``, at the scene's depth there."""
    out = np.zeros(SIZE, dtype=np.float32)
    for r in rows:
        for c in cols:
            out[r, c] = depth_of_pixel(r, c)
    return out


def test_a_wall_facing_the_camera_is_filled_at_its_depth():
    # 10 m away, seen on scan lines 6 px apart with a point every 2 px: between them the wall is the wall
    sparse = scan_lines(lambda r, c: 10.0, range(100, 300, 6), range(200, 1000, 2))
    dense = complete_depth(sparse)
    inside = np.zeros(SIZE, dtype=bool)
    inside[106:294, 206:994] = True  # a few pixels in from the wall's sampled edges
    # OpenCV's bilateral filter weighs in float32 with tabulated exponentials: a constant comes back within
    # a few float32 steps of itself (8 um here), not to the bit
    np.testing.assert_allclose(dense[inside], 10.0, rtol=0, atol=1e-4)
    assert (dense[:90] == 0).all() and (dense[310:] == 0).all()  # no value far from every point


def test_a_ground_plane_is_filled_within_its_depth_change_over_a_scan_gap():
    # a flat road 1.65 m below the camera: depth z = fy h / (v - cy) below the horizon, rising with the row
    h = 1.65

    def z(r, c):
        return K[1, 1] * h / (r - K[1, 2])

    gap = 5
    rows = range(220, 384, gap)
    sparse = scan_lines(z, rows, range(100, 1200, 2))
    dense = complete_depth(sparse)
    rr, cc = np.mgrid[225:375, 110:1190]
    truth = K[1, 1] * h / (rr - K[1, 2])
    err = np.abs(dense[rr, cc] - truth)
    # a filled pixel takes a depth from within a few rows: never off by more than the depth change over
    # the gap and the filters' 5 x 5 reach
    bound = K[1, 1] * h / (rr - (gap + 2) - K[1, 2]) - truth
    assert (dense[rr, cc] > 0).all()
    assert np.all(err <= bound), float((err - bound).max())
    assert np.median(err / truth) < 0.02  # mostly within 2 % of the true depth


@pytest.mark.parametrize("frame_id", ["000000", "000003"])
def test_on_a_real_frame_it_is_ip_basics_fast_completion(kitti_root, frame_id):
    s = load_kitti_sample(kitti_root, frame_id)
    sparse = depth_map(transform_points(invert(s.frame.cam_to_frame), s.points_frame), s.frame.K, s.image_size)
    dense = complete_depth(sparse)
    baseline = ip_basic_fast(sparse)
    given = baseline > 0.1
    np.testing.assert_array_equal(dense[given], baseline[given])
    assert (dense[~given] == 0).all()
    assert dense.dtype == np.float32 and given.mean() > 0.5  # the lower image, below the highest beam
    # what a pixel holding a point is: IP-Basic's filtered value, near (not at) the point's depth
    point = sparse > 0
    moved = np.abs(dense[point] - sparse[point])
    assert np.median(moved) < 0.05 and moved.max() > 0


def test_in_the_dataset_it_completes_the_final_sparse_map_and_leaves_padding_empty(kitti_sample_store):
    transforms = Compose([RandomFlip(p=1.0), Window((500.0, 150.0), 1800.0)])  # a zoom-out: padding
    ds = OccDataset(
        kitti_sample_store, split="trainval", transforms=transforms, fields=("depth_map", "depth_dense", "image_valid")
    )
    for i in range(len(ds)):
        s = ds.load_numpy(i, epoch=0)
        np.testing.assert_array_equal(s["depth_dense"], complete_depth(s["depth_map"], s["image_valid"]))
        assert (~s["image_valid"]).sum() > 10_000 and (s["depth_dense"][~s["image_valid"]] == 0).all()
        assert (s["depth_dense"] > 0).sum() > 3 * (s["depth_map"] > 0).sum()


def whole_map_completion(sparse: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """complete_depth's definition written plainly: IP-Basic's fast completion of the whole map, masked."""
    full = ip_basic_fast(sparse)
    keep = full > 0.1 if valid is None else (full > 0.1) & valid
    return np.where(keep, full, np.float32(0))


@pytest.mark.parametrize("frame_id", ["000000", "000003", "000006"])
def test_completing_the_band_of_rows_with_points_equals_completing_the_whole_map(kitti_root, frame_id):
    s = load_kitti_sample(kitti_root, frame_id)
    sparse = depth_map(transform_points(invert(s.frame.cam_to_frame), s.points_frame), s.frame.K, s.image_size)
    rows = np.flatnonzero(sparse.any(axis=1))
    assert rows[0] > 50  # the real scan leaves the top of the image empty: the band is a part of the map
    valid = np.ones(sparse.shape, dtype=bool)
    valid[:, :40] = False
    for v in (None, valid):
        np.testing.assert_array_equal(complete_depth(sparse, v), whole_map_completion(sparse, v))


@pytest.mark.parametrize("seed", range(6))
def test_the_band_is_exact_wherever_the_points_lie(seed):
    rng = np.random.default_rng(seed)
    sparse = np.zeros((120, 200), dtype=np.float32)
    lo = int(rng.integers(0, 100))
    hi = int(rng.integers(lo + 1, 121))
    pick = rng.random((hi - lo, 200)) < 0.08
    values = rng.choice([0.05, 3.0, 12.5, 99.95, 100.0, 130.0], size=pick.shape).astype(np.float32)
    values *= rng.uniform(0.9, 1.1, size=pick.shape).astype(np.float32) ** (values < 99)
    sparse[lo:hi][pick] = values[pick]
    sparse[int(rng.integers(0, 120)), int(rng.integers(0, 200))] = 100.0  # inverted to 0: no value of its own
    np.testing.assert_array_equal(complete_depth(sparse), whole_map_completion(sparse))


def test_a_map_without_points_completes_to_zeros():
    assert not complete_depth(np.zeros((40, 60), np.float32)).any()
    assert not complete_depth(np.full((40, 60), 100.0, np.float32)).any()


@pytest.mark.parametrize("frame_id", ["000000", "000006"])
def test_the_completion_is_the_same_whichever_kernels_opencv_dispatches(kitti_root, frame_id):
    # OpenCV picks its float kernels by the processor (AVX2, AVX-512, ...), and its bilateral filter's kernels round
    # differently: with its dispatch on (this machine's best kernels) and off (the baseline every machine runs),
    # the map must be the same bytes, so that a stored map does not depend on where it was converted
    import cv2

    s = load_kitti_sample(kitti_root, frame_id)
    sparse = depth_map(transform_points(invert(s.frame.cam_to_frame), s.points_frame), s.frame.K, s.image_size)
    before = cv2.useOptimized()
    try:
        maps = []
        for optimized in (True, False):
            cv2.setUseOptimized(optimized)
            maps.append((complete_depth(sparse), ip_basic_fast(sparse)))
            assert cv2.useOptimized() == optimized  # the completion leaves OpenCV's setting as it found it
    finally:
        cv2.setUseOptimized(before)
    np.testing.assert_array_equal(maps[0][0], maps[1][0])
    np.testing.assert_array_equal(maps[0][1], maps[1][1])
    assert (maps[0][0] > 0).mean() > 0.3
