"""Benchmark: what the FRONT camera's rolling shutter costs a Waymo conversion, in time and bytes.

Run (about a minute; most of it simulating the frame)::

    python benchmarks/rolling_shutter.py [--repeat 5]

Data: one frame simulated at REAL sizes (TOP LiDAR 64 x 2650, four 200 x 600 side LiDARs) in the
``realistic`` scene of :mod:`occdata.synth.waymo` (~165k first-return points, as real frames have), its
images given the real FRONT camera's timing (LEFT_TO_RIGHT, trigger to readout done 46.5 ms, exposure 2.6 ms)
and a velocity of 15 m/s with a yaw rate of 0.3 rad/s. ``frame_record`` (one record, everything but writing)
is timed with ``RecordOptions()`` (rolling shutter, the default) and ``RecordOptions(rolling_shutter=False)``
in the same run, alternating, best of ``--repeat``; the ratio is the figure to keep. Also printed: the camera
window's points whose capture time is solved, the stored ``capture_time`` bytes per frame (encoded with its
spec's codec), and the depth-index cells that change.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from occdata.converters.waymo.model import Source
from occdata.converters.waymo.records import CAPTURE_TIME_CODEC, RecordOptions, SegmentContext, frame_record
from occdata.converters.waymo.v1 import frame_from_proto, parse_frame
from occdata.labels.config import LabelConfig
from occdata.store.shards import encode_chunk
from occdata.synth import waymo as ws


def moving_frame():
    sim = ws.simulate_frame(top_width=2650, side_shape=(200, 600), **ws.PRESETS["realistic"].frame_kwargs())
    data = ws.with_readout(sim, 15.0, 0.3).frame.SerializeToString()
    return frame_from_proto(parse_frame(data, Source("bench", 0)), Source("bench", 0), camera_projections=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    t0 = time.perf_counter()
    frame = moving_frame()
    print(f"simulated one real-size frame in {time.perf_counter() - t0:.1f} s")
    sets = {"default": LabelConfig.paper_default("waymo")}
    options = {"rolling": RecordOptions(), "global": RecordOptions(rolling_shutter=False)}
    contexts = {k: SegmentContext(o) for k, o in options.items()}
    records = {k: frame_record(frame, "val", 0, sets, contexts[k]) for k in options}  # warm-up (compile, maps)
    times = {k: [] for k in options}
    for _ in range(args.repeat):
        for k in options:
            t = time.perf_counter()
            records[k] = frame_record(frame, "val", 0, sets, contexts[k])
            times[k].append(time.perf_counter() - t)
    best = {k: min(v) for k, v in times.items()}
    t = records["rolling"]["arrays"]["capture_time"]
    seen = np.isfinite(t)
    encoded = encode_chunk(t.reshape(-1), CAPTURE_TIME_CODEC)
    a = records["rolling"]["arrays"]["labels/default/depth_index"]
    b = records["global"]["arrays"]["labels/default/depth_index"]
    print(f"frame_record, best of {args.repeat}: rolling shutter {1e3 * best['rolling']:.0f} ms, global "
          f"{1e3 * best['global']:.0f} ms: x{best['rolling'] / best['global']:.2f}")  # fmt: skip
    print(f"stored points {len(t)}, capture times solved {int(seen.sum())}; capture_time {len(encoded) / 1024:.1f} "
          f"KiB a frame ({len(encoded) / len(t):.2f} B/point)")  # fmt: skip
    print(f"depth-index cells that change: {(a != b).sum()} of {((a >= 0) | (b >= 0)).sum()} labelled")


if __name__ == "__main__":
    main()
