"""Benchmark of the label generators on real KITTI frames: occdata (numba) against a pure-numpy baseline.

Run from anywhere::

    python benchmarks/labels.py [--kitti-root PATH] [--repeat N]

The default KITTI root is ``../shared/data/kitti`` beside the checkout (found from this file's location),
falling back to the sample shipped in ``occdata/demo_data/kitti``. Every frame of ``training/velodyne`` is
used. Per frame: the voxel occupancy of all points in front of the sensor (x > 0 in the sample frame) on the
paper KITTI grid with the LiDAR as ray origin, and the depth-index map (LID, 80 bins, stride 4) of all
points; each by occdata and by ``benchmarks/numpy_baseline.py``, whose labels must be identical (checked,
printed; the script exits with status 1 otherwise). Times are medians of ``--repeat`` runs of
``time.perf_counter``; numba's compile (or cache load) is excluded from them and printed first.
See benchmarks/README.md for how to read the numbers.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

import occdata
from occdata.geometry import invert, kitti_frame, transform_points
from occdata.labels import KITTI_GRID, DepthBins, VoxelGrid, depth_index_map, voxel_occupancy_with_stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from numpy_baseline import depth_index_map_numpy, voxel_occupancy_numpy  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = REPO.parent / "shared" / "data" / "kitti"
SAMPLE_ROOT = Path(occdata.__file__).resolve().parent / "demo_data" / "kitti"
BINS = DepthBins("LID", 80, 2.0, 46.8)
STRIDE = 4


def read_frame(root: Path, frame_id: str):
    """Calibration geometry, velodyne points (N, 3) and image size (H, W) of one training frame."""
    from occdata.formats.kitti_files import read_calib, read_image_size, read_velodyne

    base = root / "training"
    frame = kitti_frame(read_calib(base / "calib" / f"{frame_id}.txt"))
    velo = read_velodyne(base / "velodyne" / f"{frame_id}.bin")[:, :3].astype(np.float64)
    size = read_image_size(base / "image_2" / f"{frame_id}.png")
    return frame, velo, size


def timed_runs(fn: Callable[[], object], repeat: int) -> tuple[float, float, object]:
    """Median and best (minimum) wall time of ``repeat`` calls (seconds), and the last result.

    The best run is the one least disturbed by other work on a shared machine; the median is what a
    loaded machine gives. Both are printed for the voxel kernel.
    """
    times = []
    result = None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), result


def median_time(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    """Median wall time of ``repeat`` calls (seconds) and the last result."""
    median, _best, result = timed_runs(fn, repeat)
    return median, result


def warm_up() -> tuple[float, str]:
    """Compile (or load from numba's cache) the voxel kernel: seconds it took, and which of the two it was."""
    grid = VoxelGrid((0.0, 0.0, 0.0), (2.0, 2.0, 2.0), 1.0)
    t = time.perf_counter()
    voxel_occupancy_with_stats(np.array([[1.5, 1.5, 1.5]]), np.zeros(3), grid)
    elapsed = time.perf_counter() - t
    kernel = getattr(sys.modules.get("occdata.labels.voxel_labels"), "_occupancy_kernel", None)
    stats = getattr(kernel, "stats", None)
    if stats is None:
        return elapsed, "compile or cache load"
    return elapsed, "loaded from numba's on-disk cache" if sum(stats.cache_hits.values()) else "compiled"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table; 0 if every label equals the baseline's, 1 otherwise."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kitti-root", type=Path, default=None, help=f"KITTI root (default {DEFAULT_ROOT})")
    ap.add_argument("--repeat", type=int, default=5, help="runs per measurement, the median is shown")
    args = ap.parse_args(argv)
    root = args.kitti_root
    if root is None:
        root = DEFAULT_ROOT if (DEFAULT_ROOT / "training" / "velodyne").is_dir() else SAMPLE_ROOT
    frames = sorted(p.stem for p in (root / "training" / "velodyne").glob("*.bin"))
    if not frames:
        print(f"no KITTI training frames under {root}", file=sys.stderr)
        return 2
    repeat = max(1, args.repeat)

    grid = KITTI_GRID
    print(f"KITTI root: {root} ({len(frames)} frames), repeat {repeat} (median)")
    print(f"voxel grid: paper KITTI {grid.shape[0]} x {grid.shape[1]} x {grid.shape[2]} at 0.16 m, LiDAR origin")
    print(
        f"depth-index map: {BINS.mode}, {BINS.num_bins} bins over [{BINS.depth_min}, {BINS.depth_max}) m, "
        f"stride {STRIDE}"
    )
    seconds, how = warm_up()
    print(f"numba warm-up, excluded from the times below: {seconds:.2f} s ({how})")
    print()
    head = (
        f"{'frame':>6} {'points':>7} {'x>0':>6} {'in grid':>7} {'steps':>8} | {'occ ms':>7} {'ns/step':>7} {'best':>5} "
        f"{'numpy ms':>8} {'ratio':>6} | {'dim ms':>6} {'numpy ms':>8} {'ratio':>6} | equal"
    )
    print(head)
    print("-" * len(head))
    tot = dict(points=0, front=0, rays=0, steps=0, occ=0.0, occ_best=0.0, occ_np=0.0, dim=0.0, dim_np=0.0)
    all_equal = True
    for fid in frames:
        frame, velo, size = read_frame(root, fid)
        pts = transform_points(frame.lidar_to_frame, velo)
        front = pts[pts[:, 0] > 0]
        origin = frame.lidar_origin
        t_occ, t_best, (labels, stats) = timed_runs(partial(voxel_occupancy_with_stats, front, origin, grid), repeat)
        t_occ_np, (labels_np, stats_np) = median_time(
            partial(voxel_occupancy_numpy, front, origin, grid.origin, grid.size, grid.shape), repeat
        )
        cam = transform_points(invert(frame.cam_to_frame), pts)
        K = frame.K
        t_dim, dim = median_time(partial(depth_index_map, cam, K, size, STRIDE, BINS), repeat)
        bins = (BINS.mode, BINS.num_bins, BINS.depth_min, BINS.depth_max)
        t_dim_np, dim_np = median_time(partial(depth_index_map_numpy, cam, K, size, STRIDE, *bins), repeat)
        equal = (
            np.array_equal(labels, labels_np)
            and np.array_equal(dim, dim_np)
            and (stats.n_rays_in_grid, stats.n_steps) == (stats_np.n_rays_in_grid, stats_np.n_steps)
        )
        all_equal &= equal
        n_diff = int(np.count_nonzero(labels != labels_np)) + int(np.count_nonzero(dim != dim_np))
        verdict = "yes" if equal else f"NO ({n_diff} cells differ)"
        print(
            f"{fid:>6} {len(pts):>7} {len(front):>6} {stats.n_rays_in_grid:>7} {stats.n_steps:>8} | "
            f"{t_occ * 1e3:>7.1f} {t_occ * 1e9 / max(stats.n_steps, 1):>7.2f} "
            f"{t_best * 1e9 / max(stats.n_steps, 1):>5.2f} {t_occ_np * 1e3:>8.1f} "
            f"{t_occ_np / t_occ:>6.1f} | {t_dim * 1e3:>6.2f} {t_dim_np * 1e3:>8.2f} {t_dim_np / t_dim:>6.2f} "
            f"| {verdict}"
        )
        for key, value in (
            ("points", len(pts)),
            ("front", len(front)),
            ("rays", stats.n_rays_in_grid),
            ("steps", stats.n_steps),
            ("occ", t_occ),
            ("occ_best", t_best),
            ("occ_np", t_occ_np),
            ("dim", t_dim),
            ("dim_np", t_dim_np),
        ):
            tot[key] += value
    print("-" * len(head))
    occ, occ_np, dim, dim_np = tot["occ"], tot["occ_np"], tot["dim"], tot["dim_np"]
    print(
        f"{'total':>6} {tot['points']:>7} {tot['front']:>6} {tot['rays']:>7} {tot['steps']:>8} | "
        f"{occ * 1e3:>7.1f} {occ * 1e9 / max(tot['steps'], 1):>7.2f} "
        f"{tot['occ_best'] * 1e9 / max(tot['steps'], 1):>5.2f} {occ_np * 1e3:>8.1f} "
        f"{occ_np / occ:>6.1f} | {dim * 1e3:>6.2f} {dim_np * 1e3:>8.2f} "
        f"{dim_np / dim:>6.2f} | {'yes' if all_equal else 'NO'}"
    )
    print()
    n = len(frames)
    print(
        f"per frame: voxel occupancy {occ * 1e3 / n:.1f} ms (numpy {occ_np * 1e3 / n:.1f} ms, ratio "
        f"numpy/occdata {occ_np / occ:.1f}); depth-index map {dim * 1e3 / n:.2f} ms (numpy "
        f"{dim_np * 1e3 / n:.2f} ms, ratio {dim_np / dim:.2f})"
    )
    print(
        f"voxel kernel: {occ * 1e9 / max(tot['steps'], 1):.2f} ns per voxel step (median of {repeat} runs), "
        f"{tot['occ_best'] * 1e9 / max(tot['steps'], 1):.2f} ns (best run, the least disturbed on a shared machine)"
    )
    print(f"labels identical to the numpy baseline on every frame: {'yes' if all_equal else 'NO'}")
    return 0 if all_equal else 1


if __name__ == "__main__":
    sys.exit(main())
