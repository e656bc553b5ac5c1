"""Benchmark of the store's read path: the hand-written shard reader (``occdata.store.shards.ShardedArray``)
against zarr's own (``zarr.open_array``, its default codec pipeline, public API), per chunk of every array and
in OccDataset samples/s; the figure that decides whether the hand-written reader is kept (schemas/README.md,
"Reading").

Run from anywhere (a few minutes)::

    python benchmarks/read_path.py
    python benchmarks/read_path.py --repeat 9 --samples 400
    python benchmarks/read_path.py --kitti-store S1 --waymo-store S2     # stores made before (kept)

Data: two stores made with the project's own tools in a temporary folder: ``occdata convert kitti`` of the real
KITTI training frames of ``../shared/data/kitti`` (else the 4 of ``occdata/demo_data/kitti``) repeated to
``--kitti-frames`` frames by a root of symbolic links (``benchmarks/common.py``), and ``occdata convert waymo``
of one validation segment of ``--waymo-frames`` copies of one real-size frame of the ``realistic`` simulated
scene (``occdata.synth.waymo``: 165k first-return points; the real FRONT JPEG of ``../shared/data/waymo`` as
every image when it is there), both with the defaults.

Printed, for each store:

* **per chunk**, for every zarr array of the first part (each fixed array, each ragged array's ``values`` and
  ``offsets``): the time to read one chunk (the chunks of up to ``--frames-per-array`` frames, in turn) through
  ``ShardedArray.chunk(k)`` and through ``zarr.open_array(...)[k * r:(k + 1) * r]``, each array opened once
  before timing; the two alternate chunk by chunk, ``--repeat`` rounds; median over reads and rounds, and the
  ratio zarr / hand-written. Also the time to open each (``ShardedArray(dir)`` / ``zarr.open_array``), median;
* **per frame**: ``Store.read`` of one frame of every array (the Store's readers: ``occdata.store.arrays``)
  with its arrays read through the hand-written reader and through zarr's (``ZarrArray``: ``zarr.open_array``
  and a slice), median over the same frames and rounds;
* **OccDataset**: samples/s of ``OccDataset(store, split)`` with its default fields (image, objects, depth
  index, voxel occupancy; no transform), ``dataset[i]`` for ``--samples`` samples in turn over the split, in
  this process (no DataLoader: its workers share the same per-sample cost, and the machine's 2 cores would
  only add noise), from a new dataset each round (reader start-up included). The two readers alternate over
  ``--repeat`` rounds (after one unmeasured round of each: page cache, compiled kernels); median samples/s,
  and the median of the per-round ratios zarr / hand-written, whose complement is the drop.

The rule the figure decides: the hand-written reader stays only if OccDataset's samples/s would drop by more
than 5 % without it. Every decoded array is checked equal between the two readers (the script exits with
status 1 otherwise).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
import zarr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import REPO, default_kitti_root, repeated_root, table  # noqa: E402

from occdata.cli.main import main as occdata_main  # noqa: E402
from occdata.dataset import OccDataset  # noqa: E402
from occdata.store import Store  # noqa: E402
from occdata.store import arrays as store_arrays  # noqa: E402
from occdata.store.shards import ShardedArray, ZarrArray  # noqa: E402

REAL_V1 = REPO.parent / "shared" / "data" / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
T0 = 1_553_735_853_462_203
DROP_LIMIT = 0.05
"""The hand-written reader is kept only if OccDataset's samples/s drop by more than this without it."""


# ---------------------------------------------------------------------------------------------------------
# the stores


def kitti_store(tmp: Path, frames: int) -> Path:
    """``occdata convert kitti`` of the real frames repeated to ``frames`` training frames."""
    root, store = tmp / "kitti-root", tmp / "kitti-store"
    repeated_root(default_kitti_root(), root, frames, 0)
    if occdata_main(["convert", "kitti", str(root), str(store), "--no-progress"]) != 0:
        raise SystemExit("occdata convert kitti failed")
    return store


def waymo_store(tmp: Path, frames: int) -> Path:
    """``occdata convert waymo`` of one validation segment of ``frames`` copies of one realistic frame."""
    from occdata.converters.waymo.v1 import read_v1_frames
    from occdata.formats.tfrecord import write_tfrecord
    from occdata.synth import waymo as ws

    t = time.perf_counter()
    sim = ws.simulate_frame(top_width=2650, side_shape=(200, 600), **ws.PRESETS["realistic"].frame_kwargs())
    if REAL_V1.is_file():  # the real FRONT JPEG: its decode is part of a sample's cost
        (real,) = list(read_v1_frames(REAL_V1, decode_lidar=False))
        for im in sim.frame.images:
            im.image = real.images[1].jpeg
    print(f"simulated one real-size Waymo frame in {time.perf_counter() - t:.1f} s", flush=True)
    seg = "5000000000000000001_000_000_020_000"
    copies = []
    for k in range(frames):
        f = type(sim.frame)()
        f.CopyFrom(sim.frame)
        f.context.name = seg
        f.timestamp_micros = T0 + 100_000 * k
        copies.append(f.SerializeToString())
    root, store = tmp / "waymo-root", tmp / "waymo-store"
    (root / "validation").mkdir(parents=True)
    write_tfrecord(root / "validation" / f"segment-{seg}_with_camera_labels.tfrecord", copies)
    if occdata_main(["convert", "waymo", str(root), str(store), "--no-progress"]) != 0:
        raise SystemExit("occdata convert waymo failed")
    return store


# ---------------------------------------------------------------------------------------------------------
# the two readers


@contextlib.contextmanager
def zarr_reads() -> Iterator[None]:
    """Every array the Store opens from now on read through zarr (``ZarrArray``) instead of ``ShardedArray``."""
    held = store_arrays.open_array
    store_arrays.open_array = lambda array_dir, fast=True: ZarrArray(array_dir)
    try:
        yield
    finally:
        store_arrays.open_array = held


def zarr_arrays(part_dir: Path) -> list[Path]:
    """The folders of the zarr arrays (not groups) of one part, sorted."""
    out = []
    for meta in sorted((part_dir / "zarr").rglob("zarr.json")):
        if json.loads(meta.read_text()).get("node_type") == "array":
            out.append(meta.parent)
    return out


def median_us(times: list[float]) -> float:
    return 1e6 * statistics.median(times)


def per_chunk(store: Path, frames: int, repeat: int) -> tuple[list[list], bool]:
    """Rows of the per-chunk table for the first part's arrays; and whether both readers decoded the same."""
    s = Store(store)
    part_dir = s.root / s.manifest["parts"][0]["path"]
    rows, same = [], True
    for d in zarr_arrays(part_dir):
        opened = {"hand": [], "zarr": []}
        for _ in range(repeat):
            t = time.perf_counter()
            hand = ShardedArray(d)
            opened["hand"].append(time.perf_counter() - t)
            t = time.perf_counter()
            za = zarr.open_array(zarr.storage.LocalStore(d, read_only=True), mode="r")
            opened["zarr"].append(time.perf_counter() - t)
        r = hand.chunk_rows
        n_chunks = max(1, -(-hand.shape[0] // r))
        if d.name == "values":  # ragged: the chunks that hold the first frames' rows
            offsets = ShardedArray(d.parent / "offsets").rows(0, min(frames, len(s)) + 1)
            last = max(0, (int(offsets[-1]) - 1) // r)
            ks = list(range(min(last + 1, n_chunks)))
        else:
            ks = list(range(min(frames, n_chunks)))
        times = {"hand": [], "zarr": []}
        for _ in range(repeat):
            for k in ks:
                t = time.perf_counter()
                a = hand.chunk(k)
                times["hand"].append(time.perf_counter() - t)
                t = time.perf_counter()
                b = np.asarray(za[k * r : (k + 1) * r])
                times["zarr"].append(time.perf_counter() - t)
                stop = min(r, hand.shape[0] - k * r)
                same &= a[:stop].tobytes() == b.tobytes()
        h, z = median_us(times["hand"]), median_us(times["zarr"])
        rows.append([
            str(d.relative_to(part_dir / "zarr")), "x".join(map(str, hand.chunk_shape)), str(hand.dtype),
            len(ks), f"{h:.0f}", f"{z:.0f}", f"{z / h:.1f}x",
            f"{median_us(opened['hand']) / 1e3:.2f}", f"{median_us(opened['zarr']) / 1e3:.2f}",
        ])  # fmt: skip
    return rows, same


def per_frame(store: Path, frames: int, repeat: int) -> tuple[list[list], bool]:
    """Rows of the per-frame table (``Store.read`` through each reader); and whether both read the same."""
    hand, slow = Store(store), Store(store)
    idx = range(min(frames, len(hand)))
    for i in idx:  # every reader opened now (each Store keeps its own), zarr's inside the switch
        for name in hand.arrays:
            hand.read(i, name)
    with zarr_reads():
        for i in idx:
            for name in slow.arrays:
                slow.read(i, name)
    rows, same = [], True
    for name in sorted(hand.arrays):
        times = {"hand": [], "zarr": []}
        for _ in range(repeat):
            for i in idx:
                t = time.perf_counter()
                a = hand.read(i, name)
                times["hand"].append(time.perf_counter() - t)
                t = time.perf_counter()
                b = slow.read(i, name)
                times["zarr"].append(time.perf_counter() - t)
                same &= a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
        h, z = median_us(times["hand"]), median_us(times["zarr"])
        rows.append([name, f"{h / 1e3:.3f}", f"{z / 1e3:.3f}", f"{z / h:.1f}x"])
    return rows, same


def samples_per_second(store: Path, split: str, n: int) -> float:
    """``dataset[i]`` for ``n`` samples in turn over the split, from a new OccDataset; samples/s."""
    t = time.perf_counter()
    ds = OccDataset(store, split=split)
    for k in range(n):
        ds[k % len(ds)]
    return n / (time.perf_counter() - t)


def dataset_rates(store: Path, split: str, n: int, repeat: int) -> dict[str, list[float]]:
    """samples/s of each reader, the two alternating round by round (one unmeasured round of each first)."""
    rates: dict[str, list[float]] = {"hand": [], "zarr": []}
    for k in range(repeat + 1):
        hand = samples_per_second(store, split, n)
        with zarr_reads():
            slow = samples_per_second(store, split, n)
        if k:
            rates["hand"].append(hand)
            rates["zarr"].append(slow)
    return rates


def report(name: str, store: Path, split: str, args) -> tuple[bool, float]:
    """Print the three tables of one store; return (both readers decoded the same, median drop)."""
    s = Store(store)
    print(f"\n## {name}: {len(s)} frames, split {split!r} ({s.root})\n", flush=True)
    chunks, same_chunks = per_chunk(store, args.frames_per_array, args.repeat)
    print(table(
        ["array (first part)", "chunk", "dtype", "chunks", "hand us", "zarr us", "zarr/hand", "open hand ms",
         "open zarr ms"],
        chunks, f"Per chunk (median over {args.repeat} rounds)",
    ))  # fmt: skip
    frames, same_frames = per_frame(store, args.frames_per_array, args.repeat)
    print()
    print(table(["array", "hand ms", "zarr ms", "zarr/hand"], frames, "Per frame (Store.read)"))
    rates = dataset_rates(store, split, args.samples, args.repeat)
    ratios = [z / h for h, z in zip(rates["hand"], rates["zarr"], strict=True)]
    drop = 1.0 - statistics.median(ratios)
    rows = [
        [who, f"{statistics.median(r):.1f}", f"{min(r):.1f}", f"{max(r):.1f}", f"{1e3 / statistics.median(r):.1f}"]
        for who, r in (("hand-written (ShardedArray)", rates["hand"]), ("zarr.open_array", rates["zarr"]))
    ]
    print()
    print(table(
        ["reader", "samples/s", "min", "max", "ms/sample"], rows,
        f"OccDataset, default fields, {args.samples} samples a round, {args.repeat} rounds",
    ))  # fmt: skip
    print(
        f"\nwithout the hand-written reader: {100 * drop:.1f} % fewer samples/s (median of the per-round ratios "
        f"{', '.join(f'{r:.2f}' for r in ratios)})"
    )
    return same_chunks and same_frames, drop


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kitti-frames", type=int, default=96, help="KITTI frames to convert (default 96)")
    ap.add_argument("--waymo-frames", type=int, default=24, help="Waymo frames to convert (default 24)")
    ap.add_argument("--kitti-store", type=Path, default=None, help="a KITTI store made before (not converted)")
    ap.add_argument("--waymo-store", type=Path, default=None, help="a Waymo store made before (not converted)")
    ap.add_argument("--frames-per-array", type=int, default=8, help="frames read per array (default 8)")
    ap.add_argument("--samples", type=int, default=300, help="OccDataset samples a round (default 300)")
    ap.add_argument("--repeat", type=int, default=5, help="rounds per measurement (default 5)")
    ap.add_argument("--skip", choices=("kitti", "waymo"), default=None, help="leave one dataset out")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="occdata-read-path-"))
    try:
        stores = []
        if args.skip != "kitti":
            stores.append(("KITTI", args.kitti_store or kitti_store(tmp, args.kitti_frames), "trainval"))
        if args.skip != "waymo":
            stores.append(("Waymo", args.waymo_store or waymo_store(tmp, args.waymo_frames), "val"))
        ok, drops = True, {}
        for name, store, split in stores:
            same, drops[name] = report(name, store, split, args)
            ok &= same
        print("\n**Decision**\n")
        for name, drop in drops.items():
            verdict = "keep" if drop > DROP_LIMIT else "no need for"
            print(
                f"{name}: {100 * drop:.1f} % fewer samples/s through zarr: {verdict} the hand-written reader "
                f"(limit {100 * DROP_LIMIT:.0f} %)"
            )
        print(f"decoded arrays identical through both readers: {'yes' if ok else 'NO'}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
