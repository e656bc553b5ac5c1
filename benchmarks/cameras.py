"""Benchmark: what each camera's sample costs a Waymo conversion (``--cameras``), and the paper's set with five.

Run (about a minute; most of it simulating the frame)::

    python benchmarks/cameras.py [--repeat 3]

Data: one frame simulated at REAL sizes in the ``realistic`` scene (:mod:`occdata.synth.waymo`; ~165k
first-return points), its two cameras (FRONT, FRONT_LEFT: the simulation's) given the real FRONT JPEG of
``../shared/data/waymo/v1/pvps_data_one_frame.tfrecord`` (1920 x 1280) and the real readout timing at 15 m/s.
``frame_record`` is timed per camera (one sample; the frame decoded and its points made once before, as a
conversion shares them between a frame's cameras), best of ``--repeat``, and
each sample's arrays are encoded with their specs' codecs (bytes a sample). The projection to the paper's set
(one third of training, ~53,000 frames, + validation, ~40,000) with all five cameras takes the FRONT_LEFT
sample's cost for each of the four others, scaled by pixels for the side cameras (1920 x 886), and adds one
frame decode per frame; the machine's 2 cores run two segments at once.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from occdata.converters.waymo.model import Source
from occdata.converters.waymo.records import CAMERAS, RecordOptions, SegmentContext, frame_record, store_specs
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame, read_v1_frames
from occdata.labels.config import LabelConfig
from occdata.store.shards import encode_chunk
from occdata.store.specs import SpecTable
from occdata.synth import waymo as ws

REAL_V1 = Path(__file__).resolve().parents[2] / "shared" / "data" / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
FRAMES = 53_000 + 40_000
SIDE_PIXELS = (1920 * 886) / (1920 * 1280)


def simulated():
    sim = ws.simulate_frame(top_width=2650, side_shape=(200, 600), **ws.PRESETS["realistic"].frame_kwargs())
    real_jpeg = next(iter(read_v1_frames(REAL_V1))).images[1].jpeg if REAL_V1.is_file() else None
    for im in sim.frame.images:
        if real_jpeg is not None:
            im.image = real_jpeg
    data = ws.with_readout(sim, 15.0).frame.SerializeToString()  # 15 m/s, every camera a rolling shutter
    t = time.perf_counter()
    frame = frame_from_proto(parse_frame(data, Source("bench", 0)), Source("bench", 0), camera_projections=False)
    return frame, time.perf_counter() - t


def sample_bytes(record: dict, options: RecordOptions) -> int:
    specs = SpecTable(store_specs(options))
    total = 0
    for name, a in record["arrays"].items():
        spec = specs(name)
        total += len(encode_chunk(a.reshape((1, *a.shape)) if spec.kind == "fixed" else a, spec.codecs))
    return total


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def five_camera_frame(frame_proto, real_jpeg: bytes):
    """The simulated Frame with the three cameras it lacks: FRONT_RIGHT (FRONT_LEFT mirrored), SIDE_LEFT and
    SIDE_RIGHT (turned by +-90 degrees, 1920 x 886: the real FRONT JPEG's top rows)."""
    import cv2

    calibs = {c.name: c for c in frame_proto.context.camera_calibrations}
    images = {im.name: im for im in frame_proto.images}
    left = calibs[2]
    E = np.array(left.extrinsic.transform).reshape(4, 4)
    bgr = cv2.imdecode(np.frombuffer(real_jpeg, np.uint8), cv2.IMREAD_COLOR)
    side_jpeg = cv2.imencode(".jpg", bgr[:886], [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    theta = np.arctan2(E[1, 0], E[0, 0])  # FRONT_LEFT's yaw (~44 degrees)
    for name, turn, height in ((3, -2 * theta, 1280), (4, np.pi / 2 - theta, 886), (5, -np.pi / 2 - theta, 886)):
        c = frame_proto.context.camera_calibrations.add()
        c.CopyFrom(left)
        c.name = name
        c.extrinsic.transform[:] = (_rz(turn) @ E).reshape(-1).tolist()
        c.height = height
        im = frame_proto.images.add()
        im.CopyFrom(images[2])
        im.name = name
        im.image = real_jpeg if height == 1280 else side_jpeg
    return frame_proto


def end_to_end(frames: int) -> None:
    """Convert one validation segment of ``frames`` copies of the five-camera frame (moving, every camera a
    rolling shutter: ``occdata.synth.waymo.with_readout``) with --cameras FRONT and --cameras all (one worker,
    the same run, alternating twice): seconds of CPU a frame and the ratio."""
    import tempfile

    from occdata.converters.waymo.convert import convert_waymo
    from occdata.formats.tfrecord import write_tfrecord

    sim = ws.simulate_frame(top_width=2650, side_shape=(200, 600), **ws.PRESETS["realistic"].frame_kwargs())
    real_jpeg = next(iter(read_v1_frames(REAL_V1))).images[1].jpeg
    for im in sim.frame.images:
        im.image = real_jpeg
    proto = five_camera_frame(ws.with_readout(sim, 15.0).frame, real_jpeg)  # the cameras added share the timing
    tmp = Path(tempfile.mkdtemp(prefix="occdata-bench-cameras-"))
    seg = "5000000000000000001_000_000_020_000"
    copies = []
    for k in range(frames):
        f = type(proto)()
        f.CopyFrom(proto)
        f.context.name, f.timestamp_micros = seg, 1_553_735_853_462_203 + 100_000 * k
        copies.append(f.SerializeToString())
    (tmp / "root" / "validation").mkdir(parents=True)
    write_tfrecord(tmp / "root" / "validation" / f"segment-{seg}_with_camera_labels.tfrecord", copies)
    cpu: dict[str, list[float]] = {"FRONT": [], "all": []}
    for rep in range(2):
        for which, cams in (("FRONT", ("FRONT",)), ("all", None)):
            options = RecordOptions(cameras=cams) if cams else RecordOptions(cameras=CAMERAS)
            store = tmp / f"{which}-{rep}"
            report = convert_waymo(tmp / "root", store, options=options, progress=False, overwrite=True)
            seg_cpu = sum(p["cpu_seconds"] for p in report.segments)
            cpu[which].append(seg_cpu / frames)
    front, five = min(cpu["FRONT"]), min(cpu["all"])
    print(f"end to end, {frames} frames, one worker: FRONT {1e3 * front:.0f} ms of CPU a frame, five cameras "
          f"{1e3 * five:.0f} ms: x{five / front:.2f}; paper's set on 2 cores: {FRAMES * front / 2 / 3600:.1f} h "
          f"and {FRAMES * five / 2 / 3600:.1f} h")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--end-to-end", type=int, default=0, metavar="N", help="also convert N frames of five cameras")
    args = ap.parse_args()
    if args.end_to_end:
        end_to_end(args.end_to_end)
    frame, decode = simulated()
    sets = {"default": LabelConfig.paper_default("waymo")}
    options = RecordOptions(cameras=("FRONT", "FRONT_LEFT"))
    context = SegmentContext(options)
    best, size = {}, {}
    for camera in options.cameras:
        frame_record(frame, "val", 0, sets, context, camera=camera)  # warm-up: kernels, undistortion maps
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            record = frame_record(frame, "val", 0, sets, context, camera=camera)
            times.append(time.perf_counter() - t)
        best[camera], size[camera] = min(times), sample_bytes(record, options)
        print(f"{camera:>10}: {1e3 * best[camera]:6.0f} ms a sample, {size[camera] / 1024:6.1f} KiB a sample")
    # the samples above reuse the frame's points (SegmentContext.points); a frame makes them once
    from occdata.converters.waymo.points import frame_points
    from occdata.converters.waymo.records import front_camera, lidar_origins

    _, row_of = lidar_origins(frame, front_camera(frame).lidar_to_frame)
    t = time.perf_counter()
    frame_points(frame, options.returns, row_of, options.point_quantum)
    points = time.perf_counter() - t
    print(f"frame decode (range images) {1e3 * decode:.0f} ms, its points {1e3 * points:.0f} ms: once per frame")
    front = decode + points + best["FRONT"]
    five = decode + points + best["FRONT"] + best["FRONT_LEFT"] * (2 + 2 * SIDE_PIXELS)
    for name, per_frame in (("FRONT only", front), ("all five cameras", five)):
        hours = FRAMES * per_frame / 2 / 3600  # two segments at once on 2 cores
        print(f"{name:>17}: {1e3 * per_frame:5.0f} ms a frame -> {hours:4.1f} h for {FRAMES} frames on 2 cores")
    kib = (size["FRONT"] + size["FRONT_LEFT"] * (2 + 2 * SIDE_PIXELS)) / 1024
    print(f"bytes a frame, five cameras: {kib:.0f} KiB ({FRAMES * kib / 2**20:.0f} GiB for the set)")


if __name__ == "__main__":
    main()
