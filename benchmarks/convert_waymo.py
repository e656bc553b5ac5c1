"""Benchmark of ``occdata convert waymo``: frames per second per worker, bytes per frame of each array, and the
projection to the paper's Waymo set (one third of training, ~53,000 frames, + all of validation, ~40,000).

Run from anywhere (a few minutes; most of it is simulating the frames)::

    python benchmarks/convert_waymo.py
    python benchmarks/convert_waymo.py --scene dense          # the tests' scene: ~75 % of side pixels return
    python benchmarks/convert_waymo.py --segments 4 --frames 9 --workers 1 2 --v2
    python benchmarks/convert_waymo.py --point-quantum 0.001 --keep --tmp /some/scratch

Data: one frame simulated at REAL sizes by :mod:`occdata.synth.waymo` (TOP LiDAR 64 x 2650 with pixel poses and
an explicit inclination list, four 200 x 600 side LiDARs, two returns, camera projections, four laser
labels) in the scene ``--scene`` names (``occdata.synth.waymo.PRESETS``, below), with the REAL FRONT JPEG of
``../shared/data/waymo/v1/pvps_data_one_frame.tfrecord`` (1920 x 1280, 446 KB; the simulation's own image is
a gradient that compresses unrealistically well) as every camera's image. It is repeated with new timestamps
into ``--segments`` training segments of ``--frames`` frames and one validation segment of ``--val-frames``
frames, written as v1 TFRecords (and v2 Parquet with ``--v2``).

Scenes: ``realistic`` (default) is the tests' scene (a ground plane and four boxes) made to return like a real
frame: of the four short-range LiDARs' pixels that meet a surface only 4 % are kept (seeded), since on real
frames those range images are almost empty (waymo-research/waymo-open-dataset issue #353, "Most points in
SIDE_LEFT ... are invalid": more than 95 % of their pixels have range -1, against ~10 % on the TOP LiDAR; a
maintainer answered "This is expected"); a ring of unlabelled buildings 40-65 m away gives the TOP LiDAR's
upward beams something to hit (~89 % of its pixels return, ~63 % without); and every range carries 2 cm
(1 sigma) of Gaussian noise, as real ones do (exact ranges compress far better). That makes ~165k first-return
points a frame, ~151k of them from TOP, as real frames have (about 150-180k). ``dense`` is the tests' scene
as it is: ~75 % of every side LiDAR's pixels return, exact ranges, ~463k first-return points.

Caveat: the scene is still a simulation. The returns' counts and range noise are those of real frames, not
their layout (a side LiDAR keeps a uniform random subsample of the pixels that meet a surface), and intensities
stay the simulation's (they encode the surface: a few values; ``--noise`` makes them continuous). How many
points a real range image gives cannot be measured here (the real frames carry no range images). Every
point-bound cost (range-image conversion, labels, point bytes) is printed per point too, to be rescaled.

Printed:

* the scene: per LiDAR the first-return points, the fraction of its pixels that return, the second returns,
  and the range noise;
* where one frame's conversion goes (single process, best of ``--repeat``): reading the record, decoding the
  range images, range image -> points, image decode + undistort/scale, JPEG encode, depth index, voxel
  occupancy, the whole record, and writing it into a part (compression, checksums, fsync);
* end to end (``convert_waymo --one-third``, wall clock, numba's kernel loaded first) per worker count:
  frames/s and frames/s per worker;
* stored bytes per frame of each array (part.json) and of the tables;
* the projection to 53,000 + 40,000 frames on this machine per worker count, against the goal of 3 hours,
  and the bytes per frame beside the image against the goal of 150 KB.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from occdata.converters.waymo import frame as F
from occdata.converters.waymo import points as P
from occdata.converters.waymo import range_image as ri
from occdata.converters.waymo import records as R
from occdata.converters.waymo.convert import convert_waymo
from occdata.converters.waymo.model import Source
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame, read_v1_frames
from occdata.formats.tfrecord import read_record, scan_records, write_tfrecord
from occdata.formats.waymo_protos import LASER_NAME_OF
from occdata.geometry import transform_points
from occdata.labels import LabelConfig, voxel_occupancy
from occdata.labels.stage import make_labels
from occdata.sample import Camera, Points
from occdata.store import StoreWriter
from occdata.synth import waymo as ws

REPO = Path(__file__).resolve().parents[1]
REAL_V1 = REPO.parent / "shared" / "data" / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
PAPER_FRAMES = {"train (one third)": 53_000, "val (all)": 40_000}
GOAL_HOURS = 3.0
GOAL_HOURS_FIVE_CAMERAS = 8.0  # issue 14
GOAL_BESIDE_IMAGE = 150 * 1024
T0 = 1_553_735_853_462_203


def best_ms(fn, repeat: int):
    """(min wall time in ms over ``repeat`` calls, last result)."""
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return 1e3 * min(times), out


def add_noise(sim, sigma: float, seed: int = 0) -> None:
    """Make the first returns less kind to compressors than the simulated scene: Gaussian range noise of
    ``sigma`` metres on every return (real LiDARs: centimetres; the simulation's ground plane is exact) and
    continuous log-normal intensities (the simulation's encode the surface id: 4 values). In place."""
    rng = np.random.default_rng(seed)
    for laser in sim.frame.lasers:
        ret = laser.ri_return1
        img = np.array(ri.decode_matrix(ret.range_image_compressed, channels=4))
        hit = img[..., 0] > 0
        img[..., 0][hit] += rng.normal(0.0, sigma, hit.sum()).astype(np.float32)
        img[..., 0][hit] = np.maximum(img[..., 0][hit], 0.01)
        img[..., 1][hit] = rng.lognormal(-2.5, 1.2, hit.sum()).astype(np.float32)
        ret.range_image_compressed = ri.encode_matrix(img)


def make_frame(preset, noise: float = 0.0, speed: float = 0.0, five_cameras: bool = False):
    """One real-size simulated frame of ``preset`` (an ``occdata.synth.waymo.ScenePreset``), with the real FRONT JPEG as
    every image; ``noise``: :func:`add_noise` on top; ``speed`` > 0: moving at that speed with every camera a
    rolling shutter (``ws.with_readout``); ``five_cameras``: the three cameras the simulation lacks added
    (``cameras.five_camera_frame``: FRONT_RIGHT mirrored from FRONT_LEFT, the side cameras 1920 x 886)."""
    t = time.perf_counter()
    sim = ws.simulate_frame(top_width=2650, side_shape=(200, 600), **preset.frame_kwargs())
    if noise:
        add_noise(sim, noise)
    (real,) = list(read_v1_frames(REAL_V1, decode_lidar=False))
    jpeg = real.images[1].jpeg
    for im in sim.frame.images:
        im.image = jpeg
    if speed:
        ws.with_readout(sim, speed)
    if five_cameras:
        from cameras import five_camera_frame  # benchmarks/cameras.py, beside this script

        five_camera_frame(sim.frame, jpeg)
    print(f"simulated one real-size frame in {time.perf_counter() - t:.1f} s")
    return sim


def print_scene(sim, preset, noise: float) -> int:
    """Per LiDAR: first-return points, fraction of its pixels returning, second returns; the range noise.
    Returns the frame's first-return points."""
    print(
        f"scene {preset.name!r}: side LiDARs keep {preset.side_return_fraction:g} of their returning pixels, "
        f"range noise {100 * preset.range_noise:g} cm (1 sigma)"
        + (f" + {100 * noise:g} cm (--noise)" if noise else "")
        + f", {len(sim.scene.backdrop)} backdrop buildings"
    )
    print(f"  {'LiDAR':<11} {'image':>9} {'1st-return points':>18} {'pixels returning':>17} {'2nd returns':>12}")
    total = pixels = 0
    for name, las in sim.lasers.items():
        H, W = las.surface[0].shape
        n1 = int((las.surface[0] >= 0).sum())
        n2 = int((las.surface[1] >= 0).sum())
        total += n1
        pixels += H * W
        print(f"  {LASER_NAME_OF.get(name, name):<11} {f'{H} x {W}':>9} {n1:18d} {100 * n1 / (H * W):16.1f}% {n2:12d}")
    print(f"  {'all':<11} {'':>9} {total:18d} {100 * total / pixels:16.1f}%")
    return total


def write_root(root: Path, sim, segments: int, frames: int, val_frames: int, v2: bool) -> dict[str, int]:
    """v1 (and v2) roots of repeated frames; returns frames per split."""
    proto = sim.frame
    out = {"train": 0, "val": 0}
    plan = [("training", f"40000000000000000{s:02d}_000_000_020_000", frames) for s in range(segments)]
    plan.append(("validation", "5000000000000000001_000_000_020_000", val_frames))
    for folder, seg, n in plan:
        copies = []
        for k in range(n):
            f = type(proto)()
            f.CopyFrom(proto)
            f.context.name = seg
            f.timestamp_micros = T0 + 100_000 * k
            copies.append(f)
        d = root / "v1" / folder
        d.mkdir(parents=True, exist_ok=True)
        write_tfrecord(d / f"segment-{seg}_with_camera_labels.tfrecord", (c.SerializeToString() for c in copies))
        if v2:
            sims = []
            for c in copies:
                s = ws.SimFrame(c, sim.lasers, sim.scene, sim.frame_pose, sim.cameras, sim.front_jpeg)
                sims.append(s)
            ws.write_v2(root / "v2" / folder, sims)
        out["train" if folder == "training" else "val"] += n
    return out


def stages(sim, repeat: int, options) -> dict[str, float]:
    """Per-stage times (ms) of one frame, single process."""
    path = Path(tempfile.mkdtemp()) / "one.tfrecord"
    write_tfrecord(path, [sim.frame.SerializeToString()])
    (span,) = scan_records(path)
    src = Source(str(path), 1)
    out: dict[str, float] = {}
    out["read record (CRC)"], data = best_ms(lambda: read_record(path, span), repeat)
    out["parse + decode range images"], frame = best_ms(
        lambda: frame_from_proto(parse_frame(data, src), src, camera_projections=False, returns=(0,)), repeat
    )
    cam = F.front_camera(frame)
    ctx = R.SegmentContext(R.RecordOptions())
    ctx.camera(cam)  # undistortion maps: once per segment
    out["image decode + undistort/scale"], (img, scaled) = best_ms(lambda: ctx.image(frame, cam, rgb=False), repeat)
    out["JPEG encode (q95)"], _ = best_ms(lambda: R._encode_jpeg(img, 95, frame, bgr=True), repeat)
    config = LabelConfig.paper_default("waymo")
    origins, row_of = R.lidar_origins(frame, cam.lidar_to_frame)
    P.frame_points(frame, (0,), row_of)  # numba: load the kernels before timing
    out["range images -> points (1st return)"], (xyzi, laser) = best_ms(
        lambda: P.frame_points(frame, (0,), row_of, options.point_quantum), repeat
    )
    geometry = P.SelectionGeometry.of(
        {"default": config},
        cam.lidar_to_frame,
        origins,
        scaled.cam_to_frame,
        scaled.K,
        (scaled.height, scaled.width),
        options.camera_margin,
    )
    P.point_flags(xyzi[:10], laser[:10], geometry)
    out["point selection (flags)"], flags = best_ms(lambda: P.point_flags(xyzi, laser, geometry), repeat)
    keep = P.selection_mask(flags, options.points, 1)
    # the labels are made from every point that can change them, whichever points are stored
    labelled = P.selection_mask(flags, "grid", 1) | keep
    pf = transform_points(cam.lidar_to_frame, xyzi[labelled, :3])
    o = origins[laser[labelled]]
    cam_sel = (flags[labelled] & np.uint32(P.camera_bit(0))) != 0
    grid_sel = (flags[labelled] & np.uint32(P.grid_bit(0))) != 0
    voxel_occupancy(pf[:10], o[:10], config.grid)  # numba: load the kernel before timing
    camera = Camera(scaled.K, scaled.cam_to_frame, (scaled.height, scaled.width))
    out["depth index"], _ = best_ms(
        lambda: make_labels(["depth_index"], config, camera, Points(pf[cam_sel], o[cam_sel])), repeat
    )
    out["voxel occupancy"], _ = best_ms(lambda: voxel_occupancy(pf[grid_sel], o[grid_sel], config.grid), repeat)
    ctx = R.SegmentContext(options)
    labels = {"default": config}
    out["whole record (frame_record)"], rec = best_ms(lambda: R.frame_record(frame, "train", 0, labels, ctx), repeat)
    n = 4
    tmp = Path(tempfile.mkdtemp())

    def write():
        d = tmp / f"s{time.monotonic_ns()}"
        with StoreWriter(d, "waymo", specs=R.store_specs(options)) as w:
            w.write_part("p", [rec] * n)
        shutil.rmtree(d)

    write()  # the first write of a process pays zarr's and the thread pool's start-up: not per frame
    t, _ = best_ms(write, max(1, repeat // 2))
    out["write into a part (per frame)"] = t / n
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(path.parent, ignore_errors=True)
    out["_record_bytes"] = sum(a.nbytes for a in rec["arrays"].values())
    out["_points_raw"] = len(xyzi)
    out["_points_kept"] = int(keep.sum())
    out["_points_grid"] = int(grid_sel.sum())
    out["_points_camera"] = int(cam_sel.sum())
    out["_per_laser"] = {LASER_NAME_OF.get(n, n): int((laser[keep] == k).sum()) for n, k in row_of.items()}
    return out


def array_bytes(store: Path) -> tuple[dict[str, float], float, int]:
    """Stored bytes per frame of each array and of the tables (from part.json), and the frame count."""
    manifest = json.loads((store / "manifest.json").read_text())
    totals: dict[str, int] = {}
    tables = 0
    frames = 0
    for part in manifest["parts"]:
        info = json.loads((store / part["path"] / "part.json").read_text())
        frames += info["n_frames"]
        for name, a in info["arrays"].items():
            totals[name] = totals.get(name, 0) + int(a["stored_bytes"])
        tables += sum(d["bytes"] for rel, d in info["files"].items() if rel.endswith(".parquet"))
    return {k: v / frames for k, v in sorted(totals.items())}, tables / frames, frames


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--segments", type=int, default=2, help="training segments (default 2)")
    ap.add_argument("--frames", type=int, default=30, help="frames per training segment (default 30; 10 kept)")
    ap.add_argument("--val-frames", type=int, default=8, help="frames of the validation segment (default 8)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats of each stage measurement (best taken)")
    ap.add_argument(
        "--point-quantum", type=float, default=0.004, help="RecordOptions.point_quantum, metres (default: the CLI's)"
    )
    ap.add_argument("--points", choices=P.SELECTIONS, default="camera", help="RecordOptions.points (default camera)")
    ap.add_argument("--intensity-bits", type=int, default=7, help="RecordOptions.intensity_bits (default 7)")
    ap.add_argument("--camera-margin", type=float, default=0.5, help="RecordOptions.camera_margin (default 0.5)")
    ap.add_argument(
        "--scene",
        choices=sorted(ws.PRESETS),
        default="realistic",
        help="simulated scene (occdata.synth.waymo.PRESETS): realistic (default; real frames' point counts and range "
        "noise, issue #353) or dense (the tests' scene, exact ranges, ~75%% of side-LiDAR pixels returning)",
    )
    ap.add_argument(
        "--range-noise",
        type=float,
        default=None,
        metavar="M",
        help="range noise sigma of the simulation, metres (default: the scene's, 0.02 realistic, 0 dense)",
    )
    ap.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="M",
        help="after the simulation, add Gaussian range noise of M metres and continuous intensities to the first "
        "returns of the v1 records (on top of the scene's noise; default 0)",
    )
    ap.add_argument(
        "--cameras",
        choices=("FRONT", "all"),
        default="FRONT",
        help="FRONT (default) or all: the frame given the three cameras the simulation lacks, converted with "
        "--cameras all (a sample per camera; figures per frame)",
    )
    ap.add_argument(
        "--speed",
        type=float,
        default=0.0,
        metavar="M/S",
        help="the vehicle's speed with every camera a rolling shutter (the real FRONT readout; default 0: "
        "cameras without readout timing, a global shutter)",
    )
    ap.add_argument("--v2", action="store_true", help="also convert the same frames written as v2 Parquet")
    ap.add_argument("--tmp", default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the roots and stores")
    args = ap.parse_args(argv)

    tmp = Path(args.tmp or tempfile.mkdtemp(prefix="occdata-waymo-bench-"))
    tmp.mkdir(parents=True, exist_ok=True)
    preset = ws.PRESETS[args.scene]
    if args.range_noise is not None:
        preset = dataclasses.replace(preset, range_noise=args.range_noise)
    five = args.cameras == "all"
    sim = make_frame(preset, args.noise, args.speed, five)
    n_scene = print_scene(sim, preset, args.noise)
    print(f"record: {len(sim.frame.SerializeToString()) / 1e6:.2f} MB (the real FRONT JPEG as both images)")

    print(f"\n== one frame, single process (best of {args.repeat}) ==")
    options = R.RecordOptions(
        point_quantum=args.point_quantum,
        points=args.points,
        intensity_bits=args.intensity_bits,
        camera_margin=args.camera_margin,
        cameras=R.CAMERAS if five else ("FRONT",),
    )
    n_cameras = len(options.cameras)
    st = stages(sim, args.repeat, dataclasses.replace(options, cameras=("FRONT",)))  # the FRONT sample's stages
    n_raw, n_kept = st.pop("_points_raw"), st.pop("_points_kept")
    n_grid, n_camera = st.pop("_points_grid"), st.pop("_points_camera")
    per_laser = st.pop("_per_laser")
    rec_mb = st.pop("_record_bytes") / 1e6
    assert n_raw == n_scene, (n_raw, n_scene)  # the conversion recovers every simulated first return
    print(
        f"record in memory: {rec_mb:.1f} MB a frame (parts are written frame by frame: a worker holds one "
        "record, not its segment)"
    )
    print(
        f"points: {n_raw} first-return; {n_grid} reach the grid, {n_camera} are in the camera window within the "
        f"depth range (the labels are made from these); {n_kept} stored (--points {options.points}), per LiDAR: "
        + ", ".join(f"{k} {v}" for k, v in per_laser.items())
    )
    for k, v in st.items():
        per = ""
        if k in ("range images -> points (1st return)",):
            per = f"  ({1e6 * v / n_raw:.0f} ns/point)"
        elif k == "depth index":
            per = f"  ({1e6 * v / max(n_camera, 1):.0f} ns/point)"
        elif k == "voxel occupancy":
            per = f"  ({1e6 * v / max(n_grid, 1):.0f} ns/point)"
        print(f"  {k:<38} {v:8.1f} ms{per}")
    per_frame = st["read record (CRC)"] + st["whole record (frame_record)"] + st["write into a part (per frame)"]
    print(f"  {'sum: read + record + write':<38} {per_frame:8.1f} ms")

    counts = write_root(tmp / "roots", sim, args.segments, args.frames, args.val_frames, args.v2)
    kept = args.segments * len(range(0, args.frames, 3)) + args.val_frames
    print(
        f"\n== end to end: {counts['train']} training frames in {args.segments} segments (--one-third keeps "
        f"{kept - args.val_frames}) + {args.val_frames} validation =="
    )
    rates, cpu_rates = {}, {}
    runs = [("v1", w) for w in args.workers] + ([("v2", 1)] if args.v2 else [])
    store = None
    for fmt, workers in runs:
        store = tmp / f"store-{fmt}-{workers}"
        shutil.rmtree(store, ignore_errors=True)
        t = time.perf_counter()
        report = convert_waymo(
            tmp / "roots" / fmt, store, one_third=True, options=options, workers=workers, progress=False
        )
        dt = time.perf_counter() - t
        assert report.frames_written == kept * n_cameras, report  # a store row per camera image
        # steady state: the tasks' own time, and without each worker process's first task when the process ran
        # more than one (that one also pays the imports and the compiled kernels' loading, ~0.8 s a process)
        seen, steady = set(), []
        for seg in report.segments:
            if seg.get("pid") in seen or sum(x.get("pid") == seg.get("pid") for x in report.segments) == 1:
                steady.append(seg)
            seen.add(seg.get("pid"))
        frames = sum(x["n_frames"] for x in steady) / n_cameras  # frames, whatever the cameras
        busy = sum(x["seconds"] for x in steady)
        cpu = sum(x["cpu_seconds"] for x in steady)
        per_worker = frames / busy
        rates[(fmt, workers)] = per_worker * min(workers, len(report.segments))
        cpu_rates[(fmt, workers)] = frames / cpu * min(workers, len(report.segments))
        print(
            f"  {fmt} workers {workers}: {kept} frames ({n_cameras} camera(s)) in {dt:6.1f} s wall = "
            f"{kept / dt:5.2f} frames/s (start-up included); in the tasks ({frames:.0f} frames, "
            f"steady state): {per_worker:5.2f} frames/s per worker ({1e3 / per_worker:.0f} ms a frame, "
            f"{1e3 * cpu / frames:.0f} ms of CPU)"
        )

    per_array, tables, frames = array_bytes(tmp / f"store-v1-{args.workers[0]}")
    per_array = {k: v * n_cameras for k, v in per_array.items()}  # per store row -> per frame
    tables *= n_cameras
    print(f"\n== stored bytes per frame ({frames // n_cameras} frames, {n_cameras} camera(s)) ==")
    beside = 0.0
    for name, b in per_array.items():
        per_point = f"  ({b / n_kept:.2f} B/point)" if name == "points" and n_cameras == 1 else ""
        print(f"  {name:<34} {b / 1024:9.1f} KiB" + per_point)
        if name not in ("image", "image_bytes"):
            beside += b
    beside += tables
    print(f"  {'tables (parts, Parquet)':<34} {tables / 1024:9.1f} KiB")
    image = per_array.get("image_bytes", per_array.get("image", 0.0))
    sample = beside / n_cameras  # the goal is a sample's (one camera's image)
    print(
        f"  {'total':<34} {(beside + image) / 1024:9.1f} KiB; beside the image {beside / 1024:.1f} KiB, "
        f"{sample / 1024:.1f} KiB a sample (goal < {GOAL_BESIDE_IMAGE / 1024:.0f} KiB a sample: "
        f"{'met' if sample < GOAL_BESIDE_IMAGE else 'NOT met'})"
    )
    no_points = beside - per_array.get("points", 0.0)
    print(f"  beside the image and the points: {no_points / 1024:.1f} KiB")

    total = sum(PAPER_FRAMES.values())
    goal = GOAL_HOURS_FIVE_CAMERAS if five else GOAL_HOURS
    print(
        f"\n== projection to {' + '.join(f'{v:,} {k}' for k, v in PAPER_FRAMES.items())} = {total:,} frames "
        "(per-worker rate in the tasks x workers) =="
    )
    for (fmt, workers), rate in rates.items():
        hours = total / rate / 3600
        cpu_hours = total / cpu_rates[(fmt, workers)] / 3600
        print(
            f"  {fmt} workers {workers}: {hours:5.2f} h (goal {goal:.0f} h: "
            f"{'met' if hours <= goal else 'NOT met'}); from the CPU time, on {workers} core(s) nobody "
            f"else uses: {cpu_hours:5.2f} h"
        )
    print(
        f"  store: {total * (beside + image) / 1e9:.0f} GB ({total * image / 1e9:.0f} GB images, "
        f"{total * per_array.get('points', 0) / 1e9:.0f} GB points)"
    )
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        print(f"\nkept in {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
