"""What the chunks' crc32c costs a sample (issue 19): every chunk the store writes ends in zarr's crc32c, checked
on every read. Measured on a store of the real KITTI frames (``occdata convert kitti`` of ``../shared/data/kitti``,
else ``occdata/demo_data/kitti``), with OccDataset's default fields (image, objects, depth index, voxel
occupancy; no transform):

* the time of one ``dataset[i]`` (median over ``--repeat`` rounds of every train sample, after one unmeasured
  round);
* the bytes of the chunks that sample reads and the time to check their crc32c (``google_crc32c.value`` over the
  same bytes, as the reader does; median over the same rounds): the checksum's cost per sample, and its share.

Run::

    python benchmarks/chunk_checksums.py [--repeat 9]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import google_crc32c
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import default_kitti_root, table  # noqa: E402

from occdata import OccDataset  # noqa: E402
from occdata.converters.kitti.convert import convert_kitti  # noqa: E402
from occdata.store.shards import ShardedArray  # noqa: E402

ARRAYS = ("image", "labels/default/depth_index", "labels/default/voxel_occupancy")


def _sample_chunks(ds: OccDataset, i: int) -> list[bytes]:
    """The encoded chunks (crc32c included) that ``ds[i]`` reads of the fixed arrays (one chunk a frame)."""
    s = ds.store
    row = int(ds.indices[i])
    part, local = int(s._frame_part[row]), int(s._frame_local[row])
    out = []
    for name in ARRAYS:
        a = ShardedArray(s._part_dirs[part].joinpath(*name.split("/")))
        raw = a.path.read_bytes()
        index = np.frombuffer(raw[-(16 * a.n_chunks + 4) : -4], dtype="<u8").reshape(a.n_chunks, 2)
        offset, nbytes = (int(v) for v in index[local])
        out.append(raw[offset : offset + nbytes])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "store"
        convert_kitti(default_kitti_root(), root, workers=1, progress=False)
        ds = OccDataset(root, split="train")
        chunks = [_sample_chunks(ds, i) for i in range(len(ds))]
        for i in range(len(ds)):  # unmeasured round: page cache, compiled kernels
            ds[i]
        load, check = [], []
        for _ in range(args.repeat):
            for i in range(len(ds)):
                t = time.perf_counter()
                ds[i]
                load.append(time.perf_counter() - t)
                t = time.perf_counter()
                for c in chunks[i]:
                    google_crc32c.value(memoryview(c)[:-4])
                check.append(time.perf_counter() - t)
        nbytes = statistics.median(sum(len(c) for c in cs) for cs in chunks)
        lo, ch = statistics.median(load), statistics.median(check)
        print(
            table(
                ["samples", "chunk bytes a sample", "a sample", "crc32c check", "share"],
                [[len(ds), f"{nbytes / 1024:.0f} KiB", f"{lo * 1e3:.2f} ms", f"{ch * 1e6:.0f} us", f"{ch / lo:.1%}"]],
            )
        )


if __name__ == "__main__":
    main()
