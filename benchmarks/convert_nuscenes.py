"""Benchmark of ``occdata convert nuscenes`` (issue 23): camera samples per second, bytes a sample, the hours
v1.0-trainval would take, and how much denser ``--sweeps N`` makes the depth labels.

    python benchmarks/convert_nuscenes.py                      # 4 simulated scenes of 6 key frames
    python benchmarks/convert_nuscenes.py --scenes 6 --samples 10 --workers 1 2 --sweeps 0 5

Data: ``occdata synth nuscenes`` (the official layout; six 1600 x 900 JPEG cameras, a 32-beam LIDAR_TOP of
~35k points a sweep at 20 Hz, key frames at 2 Hz), not timed. Each conversion (all six cameras, v1.0-mini) is
timed end to end, worker start-up included. The projection: v1.0-trainval's 34,149 key frames are 204,894
camera samples. The density: the labelled depth-index cells and depth-map pixels of a sample, averaged over the
store, with 0 and with N previous sweeps.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import table  # noqa: E402

from occdata.cli.main import main as occdata  # noqa: E402
from occdata.store import Store  # noqa: E402

TRAINVAL_CAMERA_SAMPLES = 34_149 * 6


def convert(root: Path, store: Path, workers: int, sweeps: int) -> float:
    args = ["convert", "nuscenes", str(root), str(store), "--version", "v1.0-mini", "--no-progress", "--overwrite"]
    t = time.perf_counter()
    if occdata([*args, "--workers", str(workers), "--sweeps", str(sweeps)]) != 0:
        raise SystemExit("conversion failed")
    return time.perf_counter() - t


def bytes_by_array(store: Path) -> dict[str, float]:
    """KiB a sample of each array's chunk files (the store's part.json file sizes)."""
    s = Store(store)
    sizes: dict[str, float] = {}
    for part in s.manifest["parts"]:
        for rel, d in part["files"].items():
            if rel.startswith("zarr/") and "/c/" in rel:
                name = rel.removeprefix("zarr/").split("/c/")[0]
                sizes[name] = sizes.get(name, 0.0) + d["bytes"] / 1024
    return {k: v / len(s) for k, v in sorted(sizes.items())}


def density(store: Path) -> tuple[float, float]:
    """(labelled depth-index cells, depth-map pixels) a sample, averaged over the store."""
    from occdata.dataset import OccDataset

    cells = pixels = n = 0
    for split in ("mini_train", "mini_val"):
        ds = OccDataset(store, split=split, fields=("depth_index", "depth_map"))
        for i in range(len(ds)):
            s = ds.load_numpy(i)
            cells += int((s["depth_index"] >= 0).sum())
            pixels += int((s["depth_map"] > 0).sum())
        n += len(ds)
    return cells / n, pixels / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--samples", type=int, default=6)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--sweeps", type=int, nargs="+", default=[0, 5])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="occdata-bench-nuscenes-") as name:
        tmp = Path(name)
        synth = ["synth", "nuscenes", str(tmp / "root"), "--scenes", str(args.scenes), "--samples", str(args.samples)]
        if occdata([*synth, "--no-progress"]) != 0:
            raise SystemExit("synthesis failed")
        n = args.scenes * args.samples * 6
        rows = []
        for w in args.workers:
            seconds = convert(tmp / "root", tmp / "store", w, 0)
            hours = TRAINVAL_CAMERA_SAMPLES / (n / seconds) / 3600
            rows.append([w, 0, f"{n / seconds:.1f}", f"{hours:.1f}"])
        sizes = bytes_by_array(tmp / "store")
        dens = {}
        for sweeps in args.sweeps:
            if sweeps:
                seconds = convert(tmp / "root", tmp / "store", max(args.workers), sweeps)
                hours = TRAINVAL_CAMERA_SAMPLES / (n / seconds) / 3600
                rows.append([max(args.workers), sweeps, f"{n / seconds:.1f}", f"{hours:.1f}"])
            dens[sweeps] = density(tmp / "store") if sweeps else None
        convert(tmp / "root", tmp / "store", max(args.workers), 0)
        dens[0] = density(tmp / "store")
    print(table(["workers", "sweeps", "camera samples/s", "hours for v1.0-trainval (204,894)"], rows))
    print()
    print(table(["array", "KiB a sample"], [[k, f"{v:.1f}"] for k, v in sizes.items()]
                + [["all", f"{sum(sizes.values()):.1f}"]]))  # fmt: skip
    print()
    base = dens[0]
    print(table(["sweeps", "depth-index cells a sample", "depth-map pixels a sample", "x sweeps 0"], [
        [s, f"{c:.0f}", f"{p:.0f}", f"{p / base[1]:.2f}"] for s, (c, p) in sorted(dens.items())
    ]))  # fmt: skip


if __name__ == "__main__":
    main()
