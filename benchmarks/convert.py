"""Benchmark of ``occdata convert kitti``: frames per second per worker, bytes per frame of every array, and
the projection to the full KITTI object set.

Run from anywhere::

    python benchmarks/convert.py                         # 400 real frames + 120 synthetic, workers 1 and 2
    python benchmarks/convert.py waymo [ARGS]            # the Waymo benchmark (benchmarks/convert_waymo.py)
    python benchmarks/convert.py --frames 200 --synth-frames 0 --workers 2
    python benchmarks/convert.py --kitti-root occdata/demo_data/kitti --tmp /some/scratch --keep

Data: the real KITTI frames of ``../shared/data/kitti`` beside the checkout (8 training + 3 testing; found
from this file's location, falling back to the 4 + 1 of ``occdata/demo_data/kitti``), repeated to
``--frames`` frames by a KITTI root of symbolic links in a temporary folder (training and testing in
KITTI's proportion 7,481 : 7,518; even training ids train, odd val), and a synthetic KITTI-format set of
``--synth-frames`` frames (``occdata.synth.kitti.write_synthetic_kitti``: 64-beam, 360-degree scans, ~115k
points a frame).

Each dataset is converted once per ``--workers`` value into a fresh store (``convert_kitti`` with its
defaults: the paper's KITTI label set, raw images, 64 frames per part), timed by wall clock; numba's
kernel is loaded before timing, so the figures are the steady state. Printed:

* frames/s and frames/s per worker, per dataset and worker count;
* stored bytes per frame of each array (image, points, depth_index, voxel_occupancy; from part.json) and of
  the tables (the parts' Parquet files and the committed tables), the whole store per frame, and the raw
  image_2 + velodyne per frame;
* where one frame's conversion time goes (single process, on the real frames);
* the projection to the full KITTI object set (7,481 + 7,518 frames) on this machine for each worker count,
  against the goal of 15 minutes, and the projected store size against the raw size.

Reading from symbolic links to a few real files means the page cache serves every read: the full dataset
(~41 GB of image_2 + velodyne) would also be read from disk, which this does not measure.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import (  # noqa: E402
    FULL_KITTI_FRAMES,
    default_kitti_root,
    kib,
    raw_bytes,
    repeated_root,
    source_ids,
    table,
    tree_bytes,
)

GOAL_MINUTES = 15.0
ARRAYS = ("image", "points", "labels/default/depth_index", "labels/default/voxel_occupancy")


def warm_up(root: Path) -> float:
    """Load numba's kernels in this process (forked workers inherit them); seconds it took."""
    from occdata.converters.kitti.layout import find_frames
    from occdata.converters.kitti.records import frame_record
    from occdata.labels import LabelConfig

    entry = next(e for es in find_frames(root).values() for e in es)
    t = time.perf_counter()
    frame_record(entry, {"default": LabelConfig.paper_default("kitti")})
    return time.perf_counter() - t


def convert_once(root: Path, store: Path, workers: int) -> tuple[float, int]:
    from occdata.converters.kitti.convert import convert_kitti

    if store.exists():
        shutil.rmtree(store)
    t = time.perf_counter()
    report = convert_kitti(root, store, workers=workers, progress=False)
    return time.perf_counter() - t, report.frames_written


def store_sizes(store: Path) -> dict[str, float]:
    """Bytes per frame: each array, the tables, everything else, the whole store."""
    manifest = json.loads((store / "manifest.json").read_bytes())
    n = manifest["n_frames"]
    out = dict.fromkeys(ARRAYS, 0.0)
    part_tables = 0
    for part in manifest["parts"]:
        info = json.loads((store / part["path"] / "part.json").read_bytes())
        for name, d in info["arrays"].items():
            out[name] = out.get(name, 0.0) + d["stored_bytes"]
        part_tables += sum(d["bytes"] for rel, d in info["files"].items() if rel.endswith(".parquet"))
    committed = sum(t["bytes"] for t in manifest["tables"].values())
    total = tree_bytes(store)
    out["tables (parts)"] = part_tables
    out["tables (committed)"] = committed
    out["other (json, zarr metadata, offsets)"] = total - sum(out.values())
    out["store total"] = total
    return {k: v / n for k, v in out.items()}


def stage_profile(root: Path, repeat: int = 3) -> list[tuple[str, float]]:
    """Median ms per frame of each step of one frame's conversion, single process, on the real frames."""
    from occdata.converters.kitti.layout import find_frames
    from occdata.converters.kitti.records import frame_record, keep_points, objects_columns
    from occdata.formats.kitti_files import read_calib, read_image, read_labels, read_velodyne
    from occdata.geometry import kitti_frame, transform_points
    from occdata.labels import LabelConfig
    from occdata.labels.stage import make_labels
    from occdata.sample import Camera, Points
    from occdata.store import StoreWriter

    cfg = LabelConfig.paper_default("kitti")
    entries = [e for es in find_frames(root).values() for e in es]
    steps: dict[str, list[float]] = {}

    def timed(name, fn, *a):
        t = time.perf_counter()
        r = fn(*a)
        steps.setdefault(name, []).append(time.perf_counter() - t)
        return r

    records = []
    for _ in range(repeat):
        for e in entries:
            calib = timed("read calib", read_calib, e.calib)
            if e.label is not None:
                objects = timed("read label_2", read_labels, e.label)
            raw = timed("read velodyne", read_velodyne, e.velodyne)
            image = timed("read + decode PNG (chunk CRCs checked)", read_image, e.image)
            g = kitti_frame(calib)
            t = time.perf_counter()
            pts = transform_points(g.lidar_to_frame, raw[:, :3])
            pts = pts[keep_points(pts, g.lidar_origin)]
            steps.setdefault("points to the sample frame, x > 0", []).append(time.perf_counter() - t)
            camera, points = Camera(g.K, g.cam_to_frame, image.shape[:2]), Points(pts, g.lidar_origin)
            timed("depth-index map", make_labels, ["depth_index"], cfg, camera, points)
            timed("voxel occupancy", make_labels, ["voxel_occupancy"], cfg, camera, points)
            if e.label is not None:
                timed(
                    "objects (boxes, points in boxes)",
                    objects_columns,
                    objects,
                    g.rect_to_frame,
                    pts,
                    e.frame_id,
                )
            t = time.perf_counter()
            records.append(frame_record(e, {"default": cfg}))
            steps.setdefault("= frame_record (all of the above)", []).append(time.perf_counter() - t)
    for r in records[: len(entries)]:
        t = time.perf_counter()
        pickle.loads(pickle.dumps(r, protocol=pickle.HIGHEST_PROTOCOL))
        steps.setdefault("pickle + unpickle the record (what workers > 1 add)", []).append(time.perf_counter() - t)
    with tempfile.TemporaryDirectory() as d:
        with StoreWriter(Path(d) / "s", dataset="kitti") as w:
            for k in range(repeat):
                part = records[k * len(entries) : (k + 1) * len(entries)]
                t = time.perf_counter()
                w.write_part(f"train-{k:04d}", part)
                steps.setdefault("write_part: encode + write (per frame)", []).append(
                    (time.perf_counter() - t) / len(part)
                )
    per = {k: statistics.median(v) * 1e3 for k, v in steps.items()}
    return list(per.items())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["waymo"]:  # Waymo frames per second per worker and bytes per frame: its own script
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import convert_waymo

        return convert_waymo.main(argv[1:])
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--kitti-root", type=Path, default=None, help="real KITTI root (default: ../shared/data/kitti)")
    ap.add_argument(
        "--frames",
        type=int,
        default=400,
        help="real frames, repeated (default 400: enough that the workers' start-up, ~2 s, is not the figure; 0: none)",
    )
    ap.add_argument("--synth-frames", type=int, default=120, help="synthetic frames (default 120; 0: none)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch folder")
    args = ap.parse_args(argv)
    src = args.kitti_root or default_kitti_root()
    scratch = Path(tempfile.mkdtemp(prefix="occdata-bench-convert-", dir=args.tmp))
    print(f"scratch {scratch}; {os.cpu_count()} cores; real frames from {src}")
    try:
        datasets = []
        if args.frames > 0:
            n_train = round(args.frames * FULL_KITTI_FRAMES["training"] / sum(FULL_KITTI_FRAMES.values()))
            root = scratch / "real"
            splits = repeated_root(src, root, n_train, args.frames - n_train)
            print(f"real: {splits} (symbolic links to the real frames)")
            datasets.append(("real (repeated)", root))
        if args.synth_frames > 0:
            from occdata.synth.kitti import write_synthetic_kitti

            s = write_synthetic_kitti(scratch / "synth", frames=args.synth_frames, workers=max(args.workers))
            print(f"synthetic: {s.splits}, generated in {s.seconds:.1f} s")
            datasets.append(("synthetic", scratch / "synth"))
        print(f"numba kernels loaded in {warm_up(datasets[0][1]):.2f} s (excluded)")
        print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} cores)")

        rows, rates, sizes = [], {}, {}
        for name, root in datasets:
            for w in args.workers:
                store = scratch / f"store-{name.split()[0]}-{w}"
                seconds, n = convert_once(root, store, w)
                rates[(name, w)] = n / seconds
                rows.append([name, w, n, f"{seconds:.1f}", f"{n / seconds:.2f}", f"{n / seconds / w:.2f}"])
                if name not in sizes:
                    sizes[name] = (store_sizes(store), raw_bytes(root))
                if w != args.workers[0]:
                    shutil.rmtree(store)
        print()
        print(
            table(
                ["dataset", "workers", "frames", "seconds", "frames/s", "frames/s per worker"],
                rows,
                "Conversion speed (wall clock, fresh store each)",
            )
        )

        names = [n for n, _ in datasets]
        keys = list(next(iter(sizes.values()))[0])
        size_rows = [[k, *(kib(sizes[n][0].get(k, 0.0)) for n in names)] for k in keys]
        size_rows.append(["raw image_2 + velodyne", *(kib(sizes[n][1][0] / sizes[n][1][1]) for n in names)])
        size_rows.append(
            [
                "store / raw",
                *(f"{sizes[n][0]['store total'] / (sizes[n][1][0] / sizes[n][1][1]):.2f}x" for n in names),
            ]
        )
        print()
        print(
            table(
                ["KiB per frame", *names],
                size_rows,
                "Store size per frame (workers " + str(args.workers[0]) + " run)",
            )
        )

        if args.frames > 0:
            print()
            once = scratch / "once"  # each real frame once (the shared ImageSets list all of KITTI's ids)
            repeated_root(src, once, len(source_ids(src, "training")), len(source_ids(src, "testing")))
            profile = stage_profile(once)
            print(
                table(
                    ["step", "ms per frame"],
                    [[k, f"{v:.1f}"] for k, v in profile],
                    f"Where one frame's conversion goes (one process, median over the real frames of {src.name})",
                )
            )

            name = datasets[0][0]
            full = sum(FULL_KITTI_FRAMES.values())
            print()
            proj = []
            for w in args.workers:
                minutes = full / rates[(name, w)] / 60
                proj.append(
                    [
                        w,
                        f"{rates[(name, w)]:.2f}",
                        f"{minutes:.0f}",
                        f"{minutes / GOAL_MINUTES:.1f}x",
                        f"{full / (GOAL_MINUTES * 60):.1f}",
                    ]
                )
            print(
                table(
                    ["workers", "frames/s", "minutes", "vs 15 min goal", "frames/s needed"],
                    proj,
                    f"Projection to the full KITTI object set ({full:,} frames) on this "
                    f"{os.cpu_count()}-core machine, from the real-frame rate",
                )
            )
            per_store = sizes[name][0]["store total"]
            per_raw = sizes[name][1][0] / sizes[name][1][1]
            print(
                f"\nprojected store {per_store * full / 1e9:.1f} GB vs raw image_2 + velodyne "
                f"{per_raw * full / 1e9:.1f} GB ({per_store / per_raw:.2f}x)"
            )
        print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    finally:
        if args.keep:
            print(f"kept {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
