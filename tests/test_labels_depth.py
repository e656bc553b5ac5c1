"""Depth bins, depth-index map and frustum occupancy (CONVENTIONS.md) against tests/reference_labels.py.

Depth bins against the exact-arithmetic formulas; ``edges()`` against ``index()``; the depth-index map on real
KITTI frames (K and image size of the frame, several strides, H and W not multiples of the stride) and on
hypothesis-random cameras and points (behind the camera, on the image border exactly); frustum occupancy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_labels import (
    load_kitti_sample,
    ref_continuous_index,
    ref_depth_bins,
    ref_depth_index_map,
    ref_frustum_occupancy,
)
from tolerance import close

from occdata.geometry import invert, transform_points
from occdata.labels import DepthBins, depth_index_map, frustum_occupancy
from occdata.labels.depth_index import depth_map

KITTI_FRAMES = ("000000", "000001", "000003", "000006")
PAPER = DepthBins("LID", 80, 2.0, 46.8)
HYPOTHESIS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# bin configurations for the edge tests: the paper's KITTI and Waymo settings and a few others per mode
CONFIGS = [
    (mode, n, lo, hi)
    for mode in ("UD", "LID", "SID")
    for n, lo, hi in (
        (80, 2.0, 46.8),
        (80, 2.0, 59.6),
        (7, 2.0, 59.6),
        (100, 2.0, 59.6),
        (3, 2.0, 46.8),
        (10, 0.0, 1.0),
    )
]


def _ids(c):
    return "{}-{}-{}-{}".format(*c)


# ---------------------------------------------------------------------------------------------------------
# Depth bins


@st.composite
def depth_bins(draw) -> DepthBins:
    """Random bins: any mode, 1..200 bins, 0 <= depth_min < depth_max."""
    mode = draw(st.sampled_from(("UD", "LID", "SID")))
    n = draw(st.integers(1, 200))
    lo = draw(st.floats(0.0, 60.0, allow_nan=False))
    span = draw(st.floats(1e-2, 100.0, allow_nan=False))
    return DepthBins(mode, n, lo, lo + span)


@given(bins=depth_bins(), seed=st.integers(0, 2**32 - 1), extra=st.lists(st.floats(), max_size=8))
@HYPOTHESIS
def test_index_matches_exact_formula(bins, seed, extra):
    """index() is floor(formula) of CONVENTIONS.md, -1 outside [0, D) or non-finite.

    Depths: uniform over and around the range, plus arbitrary hypothesis floats (NaN, inf, huge, tiny,
    negative). Where the exact bin coordinate is within 1e-9 of an integer (a depth on an edge up to rounding)
    the float code may round either way; there it must be off by at most one bin (edges are tested below).
    """
    rng = np.random.default_rng(seed)
    lo, hi = bins.depth_min, bins.depth_max
    d = np.concatenate([rng.uniform(lo - 0.3 * (hi - lo) - 1, hi + 0.3 * (hi - lo), 200), np.array(extra, float)])
    got = bins.index(d)
    want = ref_depth_bins(d, bins.mode, bins.num_bins, lo, hi)
    assert got.dtype == np.int64 and got.shape == d.shape
    c = np.array([ref_continuous_index(v, bins.mode, bins.num_bins, lo, hi) for v in d])
    with np.errstate(invalid="ignore"):
        tie = np.isfinite(c) & (np.abs(c - np.rint(c)) <= 1e-9 * np.maximum(1.0, np.abs(c)))
    assert np.array_equal(got[~tie], want[~tie])
    valid_both = (got >= 0) & (want >= 0)
    assert np.all(np.abs(got[tie & valid_both] - want[tie & valid_both]) <= 1)
    # the continuous index is the formula itself, to rounding
    finite = np.isfinite(c) & (np.abs(d) < 1e6)
    cont = bins.continuous_index(d)
    assert np.allclose(cont[finite], c[finite], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("config", CONFIGS, ids=_ids)
def test_edges_span_the_range(config):
    """edges() has D + 1 increasing values from exactly depth_min to exactly depth_max."""
    b = DepthBins(*config)
    e = b.edges()
    assert e.shape == (b.num_bins + 1,) and np.all(np.diff(e) > 0)
    assert (e[0], e[-1]) == (b.depth_min, b.depth_max)


@pytest.mark.parametrize("config", CONFIGS, ids=_ids)
def test_edges_are_the_formula_s_integers(config):
    """Edge k is where the exact formula reaches k (to 256 ULPs of D bins: the edge depth's rounding times the
    formula's slope is a few): edges() is the inverse of the formula."""
    b = DepthBins(*config)
    c = np.array([ref_continuous_index(v, b.mode, b.num_bins, b.depth_min, b.depth_max) for v in b.edges()])
    assert close(c, np.arange(b.num_bins + 1), ulps=256)


@pytest.mark.parametrize("config", CONFIGS, ids=_ids)
def test_index_of_each_edge_is_its_bin(config):
    """Bin k covers [edges[k], edges[k+1]) (the docstring of edges()): index(edges()[k]) == k."""
    b = DepthBins(*config)
    e = b.edges()[:-1]
    got = b.index(e)
    bad = np.flatnonzero(got != np.arange(b.num_bins))
    assert bad.size == 0, f"index(edges()[k]) != k for k = {bad.tolist()} (got {got[bad].tolist()})"


@pytest.mark.parametrize("config", CONFIGS, ids=_ids)
def test_just_below_an_edge_is_the_previous_bin(config):
    """The largest float below edge k is in bin k - 1 (below edge 0: invalid)."""
    b = DepthBins(*config)
    below = np.nextafter(b.edges()[:-1], -np.inf)
    got = b.index(below)
    want = np.arange(b.num_bins) - 1
    bad = np.flatnonzero(got != want)
    assert bad.size == 0, f"index(just below edges()[k]) != k - 1 for k = {bad.tolist()}"


@pytest.mark.parametrize("config", CONFIGS, ids=_ids)
def test_range_ends(config):
    """depth_min is bin 0, just below it invalid; depth_max is invalid (the range is half-open), just below
    it is bin D - 1."""
    b = DepthBins(*config)
    lo, hi, n = b.depth_min, b.depth_max, b.num_bins
    got = b.index(np.array([lo, np.nextafter(lo, -np.inf), hi, np.nextafter(hi, -np.inf)]))
    assert got.tolist() == [0, -1, -1, n - 1]


@pytest.mark.parametrize("mode", ["UD", "LID", "SID"])
def test_invalid_depths(mode):
    """Below min, at or above max, NaN, +-inf, negative: -1; shapes (0-d, 2-D) kept, int64."""
    b = DepthBins(mode, 80, 2.0, 46.8)
    d = np.array([[1.0, 1.999, 46.8, 50.0, 1e300], [np.nan, np.inf, -np.inf, -1.0, -5.0]])
    got = b.index(d)
    assert got.dtype == np.int64 and got.shape == (2, 5)
    assert np.all(got == -1)
    assert b.index(np.float64(10.0)).shape == () and int(b.index(10.0)) >= 0
    assert b.index(np.zeros(0)).shape == (0,)


def test_paper_default_bins():
    """The paper default: LID, 80 bins over [2, 46.8); the first bin is the narrowest."""
    b = DepthBins()
    assert (b.mode, b.num_bins, b.depth_min, b.depth_max) == ("LID", 80, 2.0, 46.8)
    w = np.diff(b.edges())
    assert np.allclose(np.diff(w), w[0])  # linear increase
    assert np.allclose(b.centers(), (b.edges()[:-1] + b.edges()[1:]) / 2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"depth_min": 5.0, "depth_max": 5.0},
        {"depth_min": 6.0, "depth_max": 5.0},
        {"mode": "XID"},
        {"mode": ""},
        {"num_bins": 0},
        {"num_bins": -3},
        {"num_bins": 2.5},
        {"num_bins": True},
        {"depth_min": -1.0},
        {"depth_min": math.nan},
        {"depth_max": math.inf},
    ],
)
def test_bad_bins_raise(kwargs):
    """depth_min >= depth_max, an unknown mode, a bad bin count, bad range ends: ValueError."""
    with pytest.raises(ValueError) as e:
        DepthBins(**kwargs)
    assert len(str(e.value).split()) >= 4


def test_mode_is_case_insensitive():
    """'lid' is LID."""
    assert DepthBins("lid").mode == "LID"


# ---------------------------------------------------------------------------------------------------------
# Depth-index map on real KITTI frames


@pytest.fixture(scope="module")
def kitti_cam(kitti_root):
    """Per frame: points in the image camera, K, (H, W), and the exact paper bins of every point."""
    out = {}
    for fid in KITTI_FRAMES:
        s = load_kitti_sample(kitti_root, fid)
        pts = transform_points(invert(s.frame.cam_to_frame), s.points_frame)
        z = np.where(pts[:, 2] > 0, pts[:, 2], np.nan)
        out[fid] = (pts, s.frame.K, s.image_size, ref_depth_bins(z, "LID", 80, 2.0, 46.8))
    return out


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
@pytest.mark.parametrize("stride", [1, 3, 4, 8])
def test_kitti_depth_index_map_matches_reference(kitti_cam, frame_id, stride):
    """Every cell of the map equals the reference's; int16, shape (ceil(H/s), ceil(W/s))."""
    pts, K, (h, w), bins_of_points = kitti_cam[frame_id]
    got = depth_index_map(pts, K, (h, w), stride, PAPER)
    want = ref_depth_index_map(pts, K, (h, w), stride, "LID", 80, 2.0, 46.8, bins_of_points=bins_of_points)
    assert got.dtype == np.int16
    assert got.shape == (math.ceil(h / stride), math.ceil(w / stride))
    assert np.count_nonzero(got != want) == 0
    assert np.count_nonzero(got >= 0) > 1000


@pytest.mark.parametrize("mode", ["UD", "SID"])
def test_kitti_depth_index_map_other_modes(kitti_cam, mode):
    """UD and SID bins on one frame, stride 4."""
    pts, K, size, _ = kitti_cam["000003"]
    got = depth_index_map(pts, K, size, 4, DepthBins(mode, 80, 2.0, 46.8))
    exact = ref_depth_bins(np.where(pts[:, 2] > 0, pts[:, 2], np.nan), mode, 80, 2.0, 46.8)
    want = ref_depth_index_map(pts, K, size, 4, mode, 80, 2.0, 46.8, bins_of_points=exact)
    assert np.array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_points_moved_on_the_way_are_the_moved_points(kitti_root, dtype):
    """``to_camera`` (sample-frame points, the transform to the camera): the maps of the points
    ``transform_points`` moves, to the bit, for the depth-index map at several strides and the sparse depth map;
    float32 points read as float64 exactly; an extent too."""
    s = load_kitti_sample(kitti_root, "000001")
    pts = np.asarray(s.points_frame, dtype=dtype)
    to_camera = invert(s.frame.cam_to_frame)
    moved = transform_points(to_camera, pts)
    extent = (13.5, 20.0, s.image_size[1] - 40.25, s.image_size[0])
    for stride in (1, 4, 8):
        want = depth_index_map(moved, s.frame.K, s.image_size, stride, PAPER, extent)
        got = depth_index_map(pts, s.frame.K, s.image_size, stride, PAPER, extent, to_camera=to_camera)
        assert np.array_equal(got, want) and np.count_nonzero(got >= 0) > 500
    want = depth_map(moved, s.frame.K, s.image_size)
    assert np.array_equal(depth_map(pts, s.frame.K, s.image_size, to_camera=to_camera), want)
    with pytest.raises(ValueError, match="to_camera"):
        depth_index_map(pts, s.frame.K, s.image_size, 4, PAPER, to_camera=np.eye(3))


def test_kitti_frame_image_sizes_are_not_stride_multiples(kitti_cam):
    """The shipped frames do exercise a partial last row and column of cells at stride 4 and 8."""
    sizes = {v[2] for v in kitti_cam.values()}
    assert any(h % 4 or w % 4 for h, w in sizes) and any(h % 8 or w % 8 for h, w in sizes)


# ---------------------------------------------------------------------------------------------------------
# Depth-index map: random cameras and points


@st.composite
def cameras(draw, dyadic: bool = False):
    """A random pinhole camera (K, (H, W)); dyadic: power-of-two focal lengths, quarter-pixel centre."""
    h, w = draw(st.integers(1, 48)), draw(st.integers(1, 64))
    if dyadic:
        fx, fy = (2.0 ** draw(st.integers(4, 10)) for _ in range(2))
        cx, cy = draw(st.integers(-8, 4 * w + 8)) / 4, draw(st.integers(-8, 4 * h + 8)) / 4
        skew = 0.0
    else:
        fx, fy = draw(st.floats(5.0, 2000.0)), draw(st.floats(5.0, 2000.0))
        cx, cy = draw(st.floats(-5.0, w + 5.0)), draw(st.floats(-5.0, h + 5.0))
        skew = draw(st.sampled_from((0.0, 0.0, 0.37, -2.5)))
    K = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, (h, w)


@given(
    cam=cameras(),
    bins=depth_bins(),
    stride=st.integers(1, 9),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 400),
)
@HYPOTHESIS
def test_random_depth_index_map_matches_reference(cam, bins, stride, seed, n):
    """Random cameras and points, some behind the camera or at z = 0, some non-finite, many outside."""
    K, (h, w) = cam
    rng = np.random.default_rng(seed)
    z = rng.uniform(-0.3, 1.3, n) * (bins.depth_max + 1.0)
    z[rng.random(n) < 0.05] = 0.0
    u = rng.uniform(-0.2 * w - 2, 1.2 * w + 2, n)
    v = rng.uniform(-0.2 * h - 2, 1.2 * h + 2, n)
    y = (v - K[1, 2]) * z / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y / np.where(z == 0, 1, z)) * z / K[0, 0]
    pts = np.stack([x, y, z], axis=1)
    bad = rng.random(n) < 0.03
    pts[bad, rng.integers(0, 3, n)[bad]] = rng.choice([np.nan, np.inf, -np.inf], n)[bad]
    got = depth_index_map(pts, K, (h, w), stride, bins)
    want = ref_depth_index_map(pts, K, (h, w), stride, bins.mode, bins.num_bins, bins.depth_min, bins.depth_max)
    assert got.dtype == np.int16 and got.shape == ((h + stride - 1) // stride, (w + stride - 1) // stride)
    assert np.array_equal(got, want)


@given(cam=cameras(dyadic=True), stride=st.integers(1, 6), seed=st.integers(0, 2**32 - 1))
@HYPOTHESIS
def test_points_on_the_image_border_match_reference(cam, stride, seed):
    """Points projecting exactly onto pixel borders (u, v = k + 0.5, -0.5, W - 0.5, H - 0.5) and just beside.

    K has power-of-two focal lengths and z is a power of two, so u and v are computed exactly by both
    occdata and the reference: the half-open pixel [c - 0.5, c + 0.5) decides alone.
    """
    K, (h, w) = cam
    rng = np.random.default_rng(seed)
    n = 120
    eps = 2.0**-20
    us = np.concatenate([[-0.5, w - 0.5, -0.5 - eps, w - 0.5 - eps], np.arange(w) + 0.5, np.arange(w) - 0.5])
    vs = np.concatenate([[-0.5, h - 0.5, -0.5 - eps, h - 0.5 - eps], np.arange(h) + 0.5, np.arange(h) - 0.5])
    u, v = rng.choice(us, n), rng.choice(vs, n)
    z = 2.0 ** rng.integers(2, 6, n)  # 4 .. 32 m: valid paper bins
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    pts = np.stack([x, y, z], axis=1)
    got = depth_index_map(pts, K, (h, w), stride, PAPER)
    want = ref_depth_index_map(pts, K, (h, w), stride, "LID", 80, 2.0, 46.8)
    assert np.array_equal(got, want)


def test_border_and_behind_camera_written_out():
    """A 5 x 7 image, stride 2 (map 3 x 4), K = [[1, 0, 3], [0, 1, 2]] at z = 4 (bin of 4 m: b4)."""
    K = np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 2.0], [0.0, 0.0, 1.0]])
    b4, b8 = int(PAPER.index(4.0)), int(PAPER.index(8.0))
    z = 4.0

    def at(u, v, depth=z):
        return [(u - 3.0) * depth, (v - 2.0) * depth, depth]

    pts = np.array(
        [
            at(-0.5, -0.5),  # exactly the top-left corner of pixel (0, 0): inside, cell (0, 0)
            at(6.5, 1.0),  # u = W - 0.5: outside
            at(6.4999, 4.4999),  # just inside the bottom-right pixel (4, 6): cell (2, 3)
            at(1.0, 4.5),  # v = H - 0.5: outside
            at(3.0, 2.0, 8.0),  # centre pixel (2, 3) at 8 m: cell (1, 1)
            at(3.0, 2.0, -8.0),  # behind the camera (it would project to the same pixel): ignored
            [0.0, 0.0, 0.0],  # at the camera centre: ignored
            at(2.5, 3.4),  # pixel (3, 3): u = 2.5 -> c = floor(3.0) = 3: cell (1, 1), nearer than 8 m
            at(1.0, 1.0, 1.0),  # 1 m: below depth_min, no valid bin: ignored
            [np.nan, 0.0, 4.0],
            [0.0, np.inf, 4.0],
        ]
    )
    got = depth_index_map(pts, K, (5, 7), 2, PAPER)
    want = np.full((3, 4), -1, dtype=np.int16)
    want[0, 0] = b4
    want[2, 3] = b4
    want[1, 1] = min(b4, b8)
    assert np.array_equal(got, want)
    assert np.array_equal(got, ref_depth_index_map(pts, K, (5, 7), 2, "LID", 80, 2.0, 46.8))


def test_empty_points():
    """No point: every cell -1."""
    got = depth_index_map(np.zeros((0, 3)), np.eye(3), (10, 10), 4, PAPER)
    assert got.shape == (3, 3) and got.dtype == np.int16 and np.all(got == -1)


@pytest.mark.parametrize(
    "args",
    [
        (np.zeros((3, 2)), np.eye(3), (10, 10), 4, PAPER),
        (np.zeros((3, 3)), np.eye(4), (10, 10), 4, PAPER),
        (np.zeros((3, 3)), np.eye(3), (0, 10), 4, PAPER),
        (np.zeros((3, 3)), np.eye(3), (10,), 4, PAPER),
        (np.zeros((3, 3)), np.eye(3), (10, 10), 0, PAPER),
        (np.zeros((3, 3)), np.eye(3), (10, 10), 1.5, PAPER),
        (np.zeros((3, 3)), np.eye(3), (10, 10), 4, ("LID", 80, 2.0, 46.8)),
    ],
)
def test_depth_index_map_bad_arguments(args):
    """Wrong point or K shapes, bad image sizes and strides, bins that are not DepthBins: ValueError."""
    with pytest.raises(ValueError) as e:
        depth_index_map(*args)
    assert len(str(e.value).split()) >= 4


# ---------------------------------------------------------------------------------------------------------
# Frustum occupancy


@given(
    num_bins=st.integers(1, 20),
    hf=st.integers(1, 9),
    wf=st.integers(1, 9),
    seed=st.integers(0, 2**32 - 1),
    dtype=st.sampled_from((np.int16, np.int32, np.int64, np.int8)),
)
@HYPOTHESIS
def test_frustum_occupancy_matches_reference(num_bins, hf, wf, seed, dtype):
    """Random depth-index maps (-1 .. D - 1): 1 at the bin, 0 in front of it, -1 behind and in empty cells."""
    rng = np.random.default_rng(seed)
    di = rng.integers(-1, min(num_bins, 127), size=(hf, wf)).astype(dtype)
    got = frustum_occupancy(di, num_bins)
    assert got.dtype == np.int8 and got.shape == (num_bins, hf, wf)
    assert np.array_equal(got, ref_frustum_occupancy(di, num_bins))


def test_kitti_frustum_occupancy_matches_reference(kitti_cam):
    """The frustum occupancy of a real depth-index map (stride 8, 80 bins)."""
    pts, K, size, _ = kitti_cam["000006"]
    di = depth_index_map(pts, K, size, 8, PAPER)
    got = frustum_occupancy(di, 80)
    assert got.dtype == np.int8 and got.shape == (80,) + di.shape
    assert np.array_equal(got, ref_frustum_occupancy(di, 80))
    assert np.array_equal((got == 1).sum(axis=0), (di >= 0).astype(int))


@pytest.mark.parametrize(
    "di, num_bins",
    [
        (np.zeros((2, 2, 2), dtype=np.int16), 4),
        (np.zeros((2, 2), dtype=np.float32), 4),
        (np.full((2, 2), 4, dtype=np.int16), 4),
        (np.full((2, 2), -2, dtype=np.int16), 4),
        (np.zeros((2, 2), dtype=np.int16), 0),
    ],
)
def test_frustum_occupancy_bad_arguments(di, num_bins):
    """A map that is not 2-D integers in [-1, D), or D < 1: ValueError."""
    with pytest.raises(ValueError) as e:
        frustum_occupancy(di, num_bins)
    assert len(str(e.value).split()) >= 4
