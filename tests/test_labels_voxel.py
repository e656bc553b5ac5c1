"""Voxel occupancy (CONVENTIONS.md 'Voxel occupancy') against the brute force of tests/reference_labels.py.

On real KITTI frames, on hypothesis-random scenes (generic ones, and ones snapped to the grid's planes so that
points lie on faces, edges and corners and segments pass exactly through voxel corners), on hand-made edge
cases whose labels are written out, and for the errors raised on bad arguments.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference_labels import load_kitti_sample, ref_voxel_occupancy

from occdata.labels import (
    FREE,
    KITTI_GRID,
    OCCUPIED,
    UNKNOWN,
    VoxelGrid,
    voxel_occupancy,
    voxel_occupancy_with_stats,
)

KITTI_FRAMES = ("000000", "000001", "000003", "000006")
COARSE_GRID = VoxelGrid((2.0, -30.0, -3.0), (46.8, 30.0, 1.0), 0.4)  # 112 x 150 x 10, whole voxels
SUBSAMPLE = 20000

HYPOTHESIS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def reference(points: np.ndarray, origins: np.ndarray, grid: VoxelGrid):
    """The brute-force labels and statistics of a scene on ``grid``."""
    return ref_voxel_occupancy(points, origins, grid.range_min, grid.range_max, grid.voxel_size)


def mismatches(a: np.ndarray, b: np.ndarray) -> int:
    """Number of voxels whose labels differ."""
    assert a.shape == b.shape
    return int(np.count_nonzero(a != b))


def labels_where(grid: VoxelGrid, free=(), occupied=()) -> np.ndarray:
    """A label array: unknown everywhere except the listed free and occupied voxels."""
    out = np.full(grid.shape, UNKNOWN, dtype=np.int8)
    for v in free:
        out[v] = FREE
    for v in occupied:
        out[v] = OCCUPIED
    return out


@pytest.fixture(scope="module")
def kitti_samples(kitti_root):
    """The four shipped KITTI training frames, read once."""
    return {fid: load_kitti_sample(kitti_root, fid) for fid in KITTI_FRAMES}


# ---------------------------------------------------------------------------------------------------------
# Real KITTI frames


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_kitti_paper_grid_matches_reference(kitti_samples, frame_id):
    """Paper grid, LiDAR origin, a random subsample of the frame's points: identical labels and statistics.

    Ties (a voxel whose label depends on rounding because a segment passes within an ulp of a voxel edge)
    have measure zero; none occurs on these frames, so every voxel must agree.
    """
    s = kitti_samples[frame_id]
    rng = np.random.default_rng(int(frame_id))
    pts = s.points_frame[rng.choice(len(s.points_frame), SUBSAMPLE, replace=False)]
    got, stats = voxel_occupancy_with_stats(pts, s.frame.lidar_origin, KITTI_GRID)
    want, ref_stats = reference(pts, s.frame.lidar_origin, KITTI_GRID)
    assert got.dtype == np.int8 and got.shape == KITTI_GRID.shape == (280, 376, 25)
    assert mismatches(got, want) == 0
    assert np.count_nonzero(want == FREE) > 10000 and np.count_nonzero(want == OCCUPIED) > 1000
    assert (stats.n_points, stats.n_dropped) == (SUBSAMPLE, 0)
    assert (stats.n_rays_in_grid, stats.n_steps) == (ref_stats.n_rays_in_grid, ref_stats.n_steps)


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_kitti_coarse_grid_all_points_matches_reference(kitti_samples, frame_id):
    """A 0.4 m grid over the paper's range, every point of the frame, LiDAR origin."""
    s = kitti_samples[frame_id]
    got, stats = voxel_occupancy_with_stats(s.points_frame, s.frame.lidar_origin, COARSE_GRID)
    want, ref_stats = reference(s.points_frame, s.frame.lidar_origin, COARSE_GRID)
    assert mismatches(got, want) == 0
    assert (stats.n_rays_in_grid, stats.n_steps) == (ref_stats.n_rays_in_grid, ref_stats.n_steps)


@pytest.mark.parametrize("frame_id", KITTI_FRAMES)
def test_kitti_camera_origin_matches_reference(kitti_samples, frame_id):
    """The camera-origin option (one shared origin, the image camera's centre), paper grid, subsample."""
    s = kitti_samples[frame_id]
    rng = np.random.default_rng(100 + int(frame_id))
    pts = s.points_frame[rng.choice(len(s.points_frame), SUBSAMPLE, replace=False)]
    origin = s.frame.camera_origin
    got, stats = voxel_occupancy_with_stats(pts, origin, KITTI_GRID)
    want, ref_stats = reference(pts, origin, KITTI_GRID)
    assert mismatches(got, want) == 0
    assert (stats.n_rays_in_grid, stats.n_steps) == (ref_stats.n_rays_in_grid, ref_stats.n_steps)
    # the camera sits about 27-33 cm ahead of the LiDAR: the labels do differ from the LiDAR-origin ones
    assert mismatches(got, voxel_occupancy(pts, s.frame.lidar_origin, KITTI_GRID)) > 0


def test_kitti_camera_origin_coarse_grid_all_points(kitti_samples):
    """Camera origin, every point of one frame, 0.4 m grid."""
    s = kitti_samples["000000"]
    got = voxel_occupancy(s.points_frame, s.frame.camera_origin, COARSE_GRID)
    want, _ = reference(s.points_frame, s.frame.camera_origin, COARSE_GRID)
    assert mismatches(got, want) == 0


def test_kitti_per_point_origins_equal_shared_origin(kitti_samples):
    """(N, 3) origins all equal to the LiDAR give the labels of the (3,) origin."""
    s = kitti_samples["000001"]
    pts = s.points_frame[::7]
    shared = voxel_occupancy_with_stats(pts, s.frame.lidar_origin, KITTI_GRID)
    per_point = voxel_occupancy_with_stats(pts, np.tile(s.frame.lidar_origin, (len(pts), 1)), KITTI_GRID)
    assert np.array_equal(shared[0], per_point[0])
    assert shared[1] == per_point[1]


def test_kitti_lidar_origin_lies_on_the_frame_origin_height(kitti_samples):
    """The LiDAR-origin segments start at the sample frame's height (z = 0) and in front of nothing odd."""
    for s in kitti_samples.values():
        o = s.frame.lidar_origin
        assert abs(o[2]) < 1e-12 and abs(o[0]) < 1e-12 and abs(o[1]) < 0.5


# ---------------------------------------------------------------------------------------------------------
# Hypothesis: random scenes


@st.composite
def grids(draw, dyadic: bool = False) -> VoxelGrid:
    """A random grid: 1..8 voxels per axis, anisotropic voxel sizes, range a whole number of voxels."""
    sizes = (0.25, 0.5, 1.0, 2.0) if dyadic else (0.1, 0.16, 0.2, 0.25, 0.3, 0.37, 0.5, 0.7, 1.0, 1.3)
    vs = [draw(st.sampled_from(sizes)) for _ in range(3)]
    counts = [draw(st.integers(1, 8)) for _ in range(3)]
    step = 0.5 if dyadic else 0.173
    lo = [draw(st.integers(-8, 8)) * step for _ in range(3)]
    hi = [a + n * s for a, n, s in zip(lo, counts, vs, strict=True)]
    return VoxelGrid(tuple(lo), tuple(hi), tuple(vs))


def _uniform(rng: np.random.Generator, grid: VoxelGrid, n: int, margin: float = 0.6) -> np.ndarray:
    lo, hi = grid.origin, grid.upper
    ext = (hi - lo) * margin
    return rng.uniform(lo - ext, hi + ext, size=(n, 3))


@given(
    grid=grids(),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 60),
    per_point=st.booleans(),
    origin_inside=st.booleans(),
)
@HYPOTHESIS
def test_random_scenes_match_reference(grid, seed, n, per_point, origin_inside):
    """Generic random points and origins (shared or per point, inside or outside the grid)."""
    rng = np.random.default_rng(seed)
    pts = _uniform(rng, grid, n)
    margin = 0.0 if origin_inside else 0.6
    origins = _uniform(rng, grid, n if per_point else 1, margin)
    origins = origins if per_point else origins[0]
    got, stats = voxel_occupancy_with_stats(pts, origins, grid)
    want, ref_stats = reference(pts, origins, grid)
    assert got.dtype == np.int8 and got.shape == grid.shape
    assert mismatches(got, want) == 0
    assert (stats.n_points, stats.n_dropped) == (n, 0)
    assert (stats.n_rays_in_grid, stats.n_steps) == (ref_stats.n_rays_in_grid, ref_stats.n_steps)


def _lies_in_interior_plane(pts: np.ndarray, origins: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """Segments contained in an interior grid plane (the case of test_segment_in_interior_plane_*)."""
    lo, hi, vs = grid.origin, grid.upper, grid.size
    o = np.broadcast_to(origins, pts.shape)
    k = (o - lo) / vs
    on = (pts == o) & (k == np.round(k)) & (o > lo) & (o < hi)
    return np.any(on, axis=1) & np.any(pts != o, axis=1)


@given(
    grid=grids(dyadic=True),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    per_point=st.booleans(),
    lattice=st.sampled_from((1, 2, 4)),
)
@HYPOTHESIS
def test_scenes_snapped_to_grid_planes_match_reference(grid, seed, n, per_point, lattice):
    """Points and origins on a lattice of the voxel faces (dyadic, so every crossing is computed exactly).

    Points on faces, edges and corners, segments through voxel corners and edges, along boundary faces,
    zero-length segments. Segments inside an interior grid plane are left to their own test below.
    """
    rng = np.random.default_rng(seed)
    q = grid.size / lattice
    lo_k = np.floor((grid.origin - 0.5 * (grid.upper - grid.origin)) / q).astype(np.int64)
    hi_k = np.ceil((grid.upper + 0.5 * (grid.upper - grid.origin)) / q).astype(np.int64)
    pts = rng.integers(lo_k, hi_k + 1, size=(n, 3)) * q
    origins = rng.integers(lo_k, hi_k + 1, size=(n if per_point else 1, 3)) * q
    # a few segments parallel to an axis or a plane, and a few of zero length
    share = rng.random((n, 3)) < 0.25
    o_b = np.broadcast_to(origins, pts.shape)
    pts = np.where(share, o_b, pts)
    origins = origins if per_point else origins[0]
    keep = ~_lies_in_interior_plane(pts, origins, grid)
    pts = pts[keep]
    if per_point:
        origins = origins[keep]
    got = voxel_occupancy(pts, origins, grid)
    want, _ = reference(pts, origins, grid)
    assert mismatches(got, want) == 0


@given(grid=grids(), seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30))
@HYPOTHESIS
def test_non_finite_points_are_dropped(grid, seed, n):
    """NaN / inf coordinates in points: dropped, counted, never a crash; the rest labelled as without them."""
    rng = np.random.default_rng(seed)
    pts = _uniform(rng, grid, n)
    origin = _uniform(rng, grid, 1, 0.0)[0]
    bad = rng.random(n) < 0.4
    which = rng.integers(0, 3, size=n)
    value = rng.choice([np.nan, np.inf, -np.inf], size=n)
    pts[bad, which[bad]] = value[bad]
    got, stats = voxel_occupancy_with_stats(pts, origin, grid)
    assert stats.n_dropped == int(bad.sum()) and stats.n_points == n
    assert mismatches(got, voxel_occupancy(pts[~bad], origin, grid)) == 0
    assert mismatches(got, reference(pts, origin, grid)[0]) == 0


# ---------------------------------------------------------------------------------------------------------
# Edge cases, labels written out

G4 = VoxelGrid((0.0, 0.0, 0.0), (4.0, 4.0, 1.0), 1.0)  # 4 x 4 x 1


def _run(p, o, grid=G4):
    return voxel_occupancy_with_stats(np.asarray(p, dtype=float).reshape(-1, 3), np.asarray(o, float), grid)


@pytest.mark.parametrize(
    "point, origin, free, occupied",
    [
        # a point on an interior voxel face, the segment coming from below: the point's voxel is the upper one
        ((3.0, 0.5, 0.5), (0.5, 0.5, 0.5), [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(3, 0, 0)]),
        # ... coming from above: the open segment ends on the face and never enters voxel 0
        ((1.0, 0.5, 0.5), (3.5, 0.5, 0.5), [(3, 0, 0), (2, 0, 0)], [(1, 0, 0)]),
        # a point on the grid's lower boundary plane is inside (index 0)
        ((0.0, 0.5, 0.5), (2.5, 0.5, 0.5), [(2, 0, 0), (1, 0, 0)], [(0, 0, 0)]),
        # a point on the grid's upper boundary plane is outside; the segment up to it is free
        ((4.0, 0.5, 0.5), (0.5, 0.5, 0.5), [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)], []),
        # a diagonal through voxel corners only frees the voxels whose interior it crosses
        ((4.0, 4.0, 0.5), (0.0, 0.0, 0.5), [(0, 0, 0), (1, 1, 0), (2, 2, 0), (3, 3, 0)], []),
        ((-1.0, 3.0, 0.5), (3.0, -1.0, 0.5), [(1, 0, 0), (0, 1, 0)], []),
        # origin outside, point outside, the segment crossing the grid
        ((5.0, 1.5, 0.5), (-1.0, 1.5, 0.5), [(0, 1, 0), (1, 1, 0), (2, 1, 0), (3, 1, 0)], []),
        # origin outside, the segment never reaching the grid
        ((-0.5, 5.0, 0.5), (-1.0, -1.0, 0.5), [], []),
        ((-0.5, 2.0, 0.5), (-3.0, 2.0, 0.5), [], []),
        # the segment ends exactly on the grid's boundary, from outside: no voxel interior crossed
        ((0.0, 2.5, 0.5), (-3.0, 2.5, 0.5), [], [(0, 2, 0)]),
        # along the grid's outer faces (z = 0 and z = 1 planes): no interior crossed; z = 0 is inside
        ((3.5, 0.5, 0.0), (0.5, 0.5, 0.0), [], [(3, 0, 0)]),
        ((3.5, 0.5, 1.0), (0.5, 0.5, 1.0), [], []),
        # zero-length segments: inside (occupied only) and outside
        ((1.5, 1.5, 0.5), (1.5, 1.5, 0.5), [], [(1, 1, 0)]),
        ((9.5, 1.5, 0.5), (9.5, 1.5, 0.5), [], []),
    ],
)
def test_edge_cases(point, origin, free, occupied):
    """Points on faces and planes, corner passes, segments missing the grid or along its faces, length 0."""
    got, _ = _run(point, origin)
    assert np.array_equal(got, labels_where(G4, free, occupied))
    assert np.array_equal(got, reference(np.array([point], float), np.array(origin, float), G4)[0])


@pytest.mark.parametrize(
    "point, origin, occupied",
    [
        ((3.5, 2.0, 0.5), (0.5, 2.0, 0.5), [(3, 2, 0)]),  # in the plane y = 2
        ((0.5, 2.0, 0.5), (3.5, 2.0, 0.5), [(0, 2, 0)]),  # the same, the other way
        ((2.0, 3.5, 0.5), (2.0, -2.0, 0.5), [(2, 3, 0)]),  # in x = 2, entering from outside
    ],
)
def test_segment_in_interior_plane_frees_nothing(point, origin, occupied):
    """A segment lying in an interior grid plane passes through no voxel's interior: nothing is free.

    CONVENTIONS.md: free iff 'the open segment ... passes through the voxel's interior'. The segment
    (0.5, 2, 0.5) -> (3.5, 2, 0.5) lies on the faces shared by the voxels iy = 1 and iy = 2; it crosses
    neither interior (the module's own docstring says the same of edges and corners).
    """
    got, _ = _run(point, origin)
    assert np.array_equal(got, labels_where(G4, [], occupied))


@pytest.mark.parametrize(
    "point, origin, free, occupied",
    [
        # y = x / 2 + 1 passes through the voxel corner (2, 2); d = (5, 2.5): 1 / 5 is not a binary fraction
        ((4.0, 3.0, 0.5), (-1.0, 0.5, 0.5), [(0, 1, 0), (1, 1, 0), (2, 2, 0), (3, 2, 0)], []),
        ((0.0, 3.0, 0.5), (5.0, 0.5, 0.5), [(3, 1, 0), (2, 1, 0), (1, 2, 0), (0, 2, 0)], [(0, 3, 0)]),
        ((3.0, 4.0, 0.5), (0.5, -1.0, 0.5), [(1, 0, 0), (1, 1, 0), (2, 2, 0), (2, 3, 0)], []),
    ],
)
def test_corner_pass_with_inexact_direction(point, origin, free, occupied):
    """A segment through a voxel corner frees neither voxel that only touches the corner, whatever d is.

    The two crossings at the corner have equal parameters, (plane - o) / d, computed exactly rounded from
    the same exact ratio: a traversal must see the tie and step through the corner without marking the
    voxel beside it.
    """
    got, _ = _run(point, origin)
    assert np.array_equal(got, labels_where(G4, free, occupied))
    assert np.array_equal(got, reference(np.array([point]), np.array(origin), G4)[0])


def test_zero_length_segment_frees_nothing_and_counts_no_step():
    """point == origin: the open segment is empty. Labels: only the point's voxel (checked above)."""
    got, stats = _run((1.5, 1.5, 0.5), (1.5, 1.5, 0.5))
    assert np.array_equal(got, labels_where(G4, [], [(1, 1, 0)]))
    assert stats.n_dropped == 0


@pytest.mark.parametrize(
    "grid",
    [
        VoxelGrid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 1.0),
        VoxelGrid((-1.0, 2.0, 0.3), (-0.5, 4.0, 0.55), (0.5, 2.0, 0.25)),
    ],
)
def test_one_voxel_grid(grid):
    """A 1 x 1 x 1 grid: crossed -> free, holding a point -> occupied, missed -> unknown."""
    assert grid.shape == (1, 1, 1)
    c = grid.origin + grid.size / 2
    through = voxel_occupancy(np.array([c + 3 * grid.size]), c - 3 * grid.size, grid)
    assert through.tolist() == [[[FREE]]]
    holding = voxel_occupancy(np.array([c]), c - 3 * grid.size, grid)
    assert holding.tolist() == [[[OCCUPIED]]]
    missed = voxel_occupancy(np.array([c + [3, 0, 0] * grid.size]), c + [3, 3, 0] * grid.size, grid)
    assert missed.tolist() == [[[UNKNOWN]]]


DYADIC = VoxelGrid((-1.5, 2.0, 0.25), (0.5, 4.0, 1.0), (0.25, 0.5, 0.125))  # exact planes: 8 x 4 x 6


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_point_on_range_max_exact_grid(axis):
    """On a grid whose planes are exact binary numbers, a point on range_max is outside (the range is
    half-open); the segment up to it frees the last voxel along that axis."""
    grid = DYADIC
    base = grid.origin + grid.size * (np.array(grid.shape) // 2 + 0.5)
    p = base.copy()
    p[axis] = grid.range_max[axis]
    origin = base.copy()
    origin[axis] = grid.range_min[axis] - 1.0
    got, stats = voxel_occupancy_with_stats(p[None], origin, grid)
    assert np.count_nonzero(got == OCCUPIED) == 0
    line = [slice(None) if a == axis else int(np.floor((base[a] - grid.origin[a]) / grid.size[a])) for a in range(3)]
    assert np.all(got[tuple(line)] == FREE)
    assert np.count_nonzero(got == FREE) == grid.shape[axis]
    assert stats.n_rays_in_grid == 1 and stats.n_steps == grid.shape[axis]
    assert np.array_equal(got, reference(p[None], origin, grid)[0])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_point_on_range_max_paper_grid(axis):
    """On the paper grid (decimal ranges, inexact in binary) a point at range_max is in the grid exactly when
    floor((p - range_min) / voxel_size) is in range: y = 30.08 is (375.99999999999994 -> voxel 375, the
    binary 30.08 lies below the last plane -30.08 + 376 * 0.16), x = 46.8 and z = 1.0 are not."""
    grid = KITTI_GRID
    base = np.array([10.07, 0.13, -1.03])  # off every grid plane
    p = base.copy()
    p[axis] = grid.range_max[axis]
    origin = base - 0.5 * (p - base)
    got = voxel_occupancy(p[None], origin, grid)
    idx, inside = grid.voxel_of(p[None])
    assert bool(inside[0]) == (axis == 1)
    assert np.count_nonzero(got == OCCUPIED) == int(inside[0])
    if inside[0]:
        assert got[tuple(idx[0])] == OCCUPIED
    assert np.array_equal(got, reference(p[None], origin, grid)[0])


def test_empty_point_sets():
    """No points: all unknown, zero statistics, with a shared or a (0, 3) origin array."""
    for origins in (np.zeros(3), np.zeros((0, 3))):
        got, stats = voxel_occupancy_with_stats(np.zeros((0, 3)), origins, G4)
        assert got.dtype == np.int8 and got.shape == G4.shape and np.all(got == UNKNOWN)
        assert (stats.n_points, stats.n_dropped, stats.n_rays_in_grid, stats.n_steps) == (0, 0, 0, 0)


def test_non_finite_origins_are_counted_and_do_not_crash():
    """NaN / inf origins: each such point is dropped and counted; the other points are labelled as usual."""
    pts = np.array([[1.5, 1.5, 0.5], [2.5, 3.5, 0.5], [3.5, 0.5, 0.5], [0.5, 2.5, 0.5]])
    origins = np.array([[-1.0, 1.5, 0.5], [np.nan, 0.0, 0.0], [0.5, np.inf, 0.5], [3.5, 2.5, -np.inf]])
    got, stats = voxel_occupancy_with_stats(pts, origins, G4)
    assert (stats.n_points, stats.n_dropped, stats.n_rays_in_grid) == (4, 3, 1)
    # the one finite segment frees (0, 1) and its point occupies (1, 1); the voxels of the dropped points
    # are left out here (see test_point_with_non_finite_origin_contributes_nothing)
    elsewhere = np.ones(G4.shape, dtype=bool)
    elsewhere[2, 3, 0] = elsewhere[3, 0, 0] = elsewhere[0, 2, 0] = False
    want = labels_where(G4, [(0, 1, 0)], [(1, 1, 0)])
    assert np.array_equal(got[elsewhere], want[elsewhere])
    all_nan = voxel_occupancy_with_stats(pts, np.array([np.nan, 0.0, 0.0]), G4)[1]
    assert all_nan.n_dropped == 4 and all_nan.n_rays_in_grid == 0


@pytest.mark.parametrize("shared", [False, True])
def test_point_with_non_finite_origin_contributes_nothing(shared):
    """A dropped point (its origin is not finite) is ignored: it does not occupy its voxel either.

    OccupancyStats documents n_dropped as 'points (or their origins) with a non-finite coordinate, ignored',
    and voxel_occupancy's docstring says such points 'are dropped'.
    """
    pts = np.array([[1.5, 1.5, 0.5], [2.5, 3.5, 0.5]])
    origins = np.array([np.nan, 0.0, 0.0]) if shared else np.array([[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]])
    got, stats = voxel_occupancy_with_stats(pts, origins, G4)
    assert stats.n_dropped == 2
    assert np.all(got == UNKNOWN), f"voxels {np.argwhere(got == OCCUPIED).tolist()} occupied by dropped points"


def test_inputs_are_not_modified_and_dtypes_accepted():
    """float32 and integer inputs work; the caller's arrays are untouched; voxel_occupancy == [0] of stats."""
    pts32 = np.array([[3.5, 0.5, 0.5], [0.5, 3.5, 0.5]], dtype=np.float32)
    before = pts32.copy()
    a = voxel_occupancy(pts32, np.array([0.5, 0.5, 0.5], dtype=np.float32), G4)
    assert np.array_equal(pts32, before)
    assert np.array_equal(a, voxel_occupancy_with_stats(pts32.astype(float), np.full(3, 0.5), G4)[0])
    grid = VoxelGrid((-0.5, -0.5, -0.5), (4.5, 4.5, 4.5), 1)
    ints = voxel_occupancy(np.array([[3, 0, 0]]), np.array([0, 0, 0]), grid)
    assert ints[3, 0, 0] == OCCUPIED and ints[0, 0, 0] == FREE and np.count_nonzero(ints == FREE) == 3


# ---------------------------------------------------------------------------------------------------------
# Bad arguments


def _is_sentence(e: pytest.ExceptionInfo) -> bool:
    """An error message that explains itself: several words, not a bare value."""
    return len(str(e.value).split()) >= 4


@pytest.mark.parametrize(
    "points, origins",
    [
        (np.zeros((5, 2)), np.zeros(3)),
        (np.zeros(3), np.zeros(3)),
        (np.zeros((2, 3, 3)), np.zeros(3)),
        (np.zeros((5, 3)), np.zeros((2, 3))),
        (np.zeros((5, 3)), np.zeros((5, 2))),
        (np.zeros((5, 3)), np.zeros((1, 3))),
        (np.zeros((5, 3)), np.zeros(2)),
        (np.array([["a", "b", "c"]]), np.zeros(3)),
    ],
)
def test_bad_shapes_raise(points, origins):
    """Points must be (N, 3); origins (3,) or (N, 3); numbers."""
    with pytest.raises(ValueError) as e:
        voxel_occupancy(points, origins, G4)
    assert _is_sentence(e)


def test_grid_must_be_a_voxel_grid():
    """A plain tuple is not a grid."""
    with pytest.raises(ValueError) as e:
        voxel_occupancy(np.zeros((1, 3)), np.zeros(3), ((0, 0, 0), (1, 1, 1), 1.0))
    assert _is_sentence(e)


@pytest.mark.parametrize(
    "lo, hi, vs",
    [
        ((0, 0, 0), (1, 1, 1), 0.0),  # zero voxel size
        ((0, 0, 0), (1, 1, 1), (1.0, -1.0, 1.0)),  # negative voxel size
        ((0, 0, 0), (1, 1, 1), 0.3),  # not a whole number of voxels
        ((2.0, -30.08, -3.0), (46.8, 30.08, 1.0), 0.15),
        ((0, 0, 0), (1, 1, 1), (0.5, 0.4, 0.5)),
        ((0, 0, 0), (0, 1, 1), 1.0),  # empty range
        ((0, 2, 0), (1, 1, 1), 1.0),  # reversed range
        ((0, 0, 0), (1, 1, np.nan), 1.0),  # not finite
        ((0, 0, 0), (1, 1), 1.0),  # two values
        ((0, 0, 0), (1, 1, 1), (1.0, 1.0)),
    ],
)
def test_bad_grids_raise(lo, hi, vs):
    """Zero or negative voxel sizes, ranges that are not whole numbers of voxels, empty or odd ranges."""
    with pytest.raises(ValueError) as e:
        VoxelGrid(lo, hi, vs)
    assert _is_sentence(e)


def test_range_far_below_one_voxel_raises():
    """A range of 1e-7 m with 1 m voxels is 1e-7 voxels, not a whole number; it must not give 0 voxels."""
    with pytest.raises(ValueError):
        VoxelGrid((0.0, 0.0, 0.0), (1e-7, 1.0, 1.0), 1.0)
