"""Benchmark of ``OccDataset`` on a Waymo store: samples per second against the bare JPEG decode, and what the
voxel grid's storage layout costs at reading.

Run from anywhere (a minute or two)::

    python benchmarks/loader_waymo.py
    python benchmarks/loader_waymo.py --frames 80 --workers 0 2

Data: one real-size frame of the ``realistic`` simulated scene (``benchmarks/convert_waymo.py``: 165k first-
return points, the real FRONT JPEG) repeated into one validation segment of ``--frames`` frames, converted
twice with the defaults (``--points camera``, 960 x 640 JPEG q95): once with the store's Waymo voxel codec
(``converters/waymo/records.py`` ``VOXELS_CODEC``: the grid stored as (Z, X, Y), bit-shuffled) and once with
the grid stored as (X, Y, Z) without shuffle (the previous setting), so that the two differ only there.

Printed, per DataLoader worker count (batch 2, flip + crop-and-scale to 640 x 960 as the KITTI benchmark's
augmentation does, ``OccDataset.collate``; the steady state, first batch excluded, best of 3 epochs):

* ours (OccDataset) with each voxel layout, samples/s;
* the decode floor: ``cv2.imdecode`` of the stored JPEG bytes + BGR -> RGB, the least any Waymo image loader does;
* ours / decode floor;
* the stored voxel grid's bytes per frame and its read time (``Store.read``, median over the frames).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import table  # noqa: E402
from convert_waymo import make_frame, write_root  # noqa: E402
from loader import measure  # noqa: E402
from zarr.codecs import BloscCodec, BytesCodec  # noqa: E402

from occdata.converters.waymo import records as R  # noqa: E402
from occdata.converters.waymo.convert import convert_waymo  # noqa: E402
from occdata.dataset import OccDataset  # noqa: E402
from occdata.store import Store  # noqa: E402
from occdata.synth.waymo import PRESETS  # noqa: E402
from occdata.transforms import Compose, RandomCropScale, RandomFlip  # noqa: E402

CLASSES = ("Vehicle", "Pedestrian", "Cyclist")
OUT_SIZE = (640, 960)
LAYOUTS = {
    "(Z, X, Y) bit-shuffled zstd-5 (store default)": R.VOXELS_CODEC,
    "(X, Y, Z) zstd-3 (before)": (
        BytesCodec(),
        BloscCodec(cname="zstd", clevel=3, shuffle="noshuffle", blocksize=1 << 20),
    ),
}


class JpegDecodeFloor(torch.utils.data.Dataset):
    """cv2.imdecode of the stored JPEG + BGR -> RGB."""

    def __init__(self, store: Path):
        s = Store(store)
        self.jpegs = [s.read(i, "image_bytes").tobytes() for i in range(len(s))]

    def __len__(self) -> int:
        return len(self.jpegs)

    def __getitem__(self, i: int) -> np.ndarray:
        return cv2.cvtColor(cv2.imdecode(np.frombuffer(self.jpegs[i], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def convert(root: Path, store: Path, codec: tuple) -> None:
    held = R.VOXELS_CODEC
    R.VOXELS_CODEC = codec  # store_specs reads the module's codec: the one thing that differs
    try:
        convert_waymo(root, store, workers=1, progress=False)
    finally:
        R.VOXELS_CODEC = held


def voxel_figures(store: Path) -> tuple[float, float]:
    """(stored KiB a frame, median read ms) of the default label set's voxel grids (bytes from part.json)."""
    s = Store(store)
    name = "labels/default/voxel_occupancy"
    times = []
    for i in range(len(s)):
        t = time.perf_counter()
        s.read(i, name)
        times.append(time.perf_counter() - t)
    nbytes = sum(
        json.loads((s.root / p["path"] / "part.json").read_text())["arrays"][name]["stored_bytes"]
        for p in s.manifest["parts"]
    )
    return nbytes / len(s) / 1024, 1e3 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60, help="frames of the segment (default 60)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2], help="DataLoader workers (default 0 2)")
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3, help="epochs per measurement, best kept (default 3)")
    ap.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args(argv)
    tmp = Path(args.tmp or tempfile.mkdtemp(prefix="occdata-waymo-loader-"))
    try:
        write_root(tmp / "root", make_frame(PRESETS["realistic"]), 0, 0, args.frames, v2=False)
        stores = {}
        for k, (name, codec) in enumerate(LAYOUTS.items()):
            stores[name] = tmp / f"store-{k}"
            convert(tmp / "root" / "v1", stores[name], codec)
        augment = Compose([RandomFlip(0.5), RandomCropScale(p=0.5, out_size=OUT_SIZE)])
        rows, ratios = [], []
        floor_ds = JpegDecodeFloor(next(iter(stores.values())))
        for workers in args.workers:
            floor = max(measure(floor_ds, list, workers, args.batch_size)[0] for _ in range(args.repeat))
            rows.append([workers, "decode floor (imdecode + RGB)", f"{floor:.1f}", f"{1e3 / floor:.1f}"])
            for name, store in stores.items():
                ds = OccDataset(store, split="val", classes=CLASSES, transforms=augment)
                ours = max(measure(ds, OccDataset.collate, workers, args.batch_size)[0] for _ in range(args.repeat))
                rows.append([workers, f"ours, voxels {name}", f"{ours:.1f}", f"{1e3 / ours:.1f}"])
                ratios.append([workers, name, f"{ours / floor:.2f}x"])
        print(f"\n**OccDataset on a Waymo store ({args.frames} realistic frames, batch {args.batch_size}, "
              f"flip + crop-and-scale to {OUT_SIZE[1]} x {OUT_SIZE[0]}, best of {args.repeat})**\n")  # fmt: skip
        print(table(["workers", "pipeline", "samples/s", "ms/sample"], rows))
        print("\n**Ours / decode floor**\n")
        print(table(["workers", "voxel layout", "ratio"], ratios))
        print("\n**The voxel grid (360 x 320 x 25 int8) as stored**\n")
        vox = []
        for name, store in stores.items():
            kib, ms = voxel_figures(store)
            vox.append([name, f"{kib:.1f}", f"{ms:.2f}"])
        print(table(["layout", "KiB a frame", "read ms (median)"], vox))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
