"""Benchmark of ``occdata export kitti`` (issue 22): frames per second and bytes a frame of the KITTI folder.

    python benchmarks/export.py                       # 48 KITTI frames repeating the real ones; 10 Waymo frames
    python benchmarks/export.py --kitti-frames 96 --waymo-frames 0 --workers 1 2

**KITTI**: the real training frames of ``../shared/data/kitti`` repeated to ``--kitti-frames`` (a KITTI root of
symbolic links), converted once with the defaults (not timed), then exported with ``--workers`` processes:
plain, and with ``--depth dense``. **Waymo**: ``--waymo-frames`` real-size simulated frames (the realistic scene
of ``benchmarks/convert_waymo.py``, the real FRONT JPEG as the image), converted with the defaults (FRONT,
``--points camera``), exported plain and with ``--camera-points``. Each export is timed end to end (the
folder's rename included; the processes' start-up too), best of ``--repeat``; the bytes of each file kind are
the folder's, divided by the frames.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import default_kitti_root, repeated_root, table  # noqa: E402

from occdata.cli.main import main as occdata  # noqa: E402
from occdata.export import export_kitti  # noqa: E402

KINDS = ("image_2", "velodyne", "calib", "label_2", "label_2_extra", "depth_2")


def export_rate(store: Path, out: Path, workers: int, repeat: int, **options) -> tuple[float, dict[str, float]]:
    """(frames/s, KiB a frame by file kind) of the best of ``repeat`` exports."""
    best = 0.0
    for _ in range(repeat):
        shutil.rmtree(out, ignore_errors=True)
        t = time.perf_counter()
        report = export_kitti(store, out, workers=workers, progress=False, **options)
        best = max(best, report.frames / (time.perf_counter() - t))
    sizes = {}
    for kind in KINDS:
        files = [p for p in out.glob(f"*/{kind}/*") if p.is_file()]
        if files:
            sizes[kind] = sum(p.stat().st_size for p in files) / report.frames / 1024
    return best, sizes


def waymo_store(tmp: Path, frames: int) -> Path:
    from convert_waymo import make_frame, write_root

    from occdata.synth.waymo import PRESETS

    sim = make_frame(PRESETS["realistic"], speed=15.0)
    write_root(tmp / "waymo", sim, segments=0, frames=0, val_frames=frames, v2=False)
    store = tmp / "waymo-store"
    if occdata(["convert", "waymo", str(tmp / "waymo" / "v1"), str(store), "--no-progress", "--workers", "2"]) != 0:
        raise SystemExit("Waymo conversion failed")
    return store


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kitti-root", type=Path, default=None)
    ap.add_argument("--kitti-frames", type=int, default=48)
    ap.add_argument("--waymo-frames", type=int, default=10)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    rows = []
    sizes_of = {}
    with tempfile.TemporaryDirectory(prefix="occdata-bench-export-") as name:
        tmp = Path(name)
        if args.kitti_frames:
            repeated_root(args.kitti_root or default_kitti_root(), tmp / "kitti", args.kitti_frames, 0)
            if occdata(["convert", "kitti", str(tmp / "kitti"), str(tmp / "kitti-store"), "--no-progress"]) != 0:
                raise SystemExit("KITTI conversion failed")
            for label, options in (("KITTI", {}), ("KITTI, --depth dense", {"depth": "dense"})):
                for w in args.workers:
                    rate, sizes = export_rate(tmp / "kitti-store", tmp / "out", w, args.repeat, **options)
                    rows.append([label, w, f"{rate:.1f}"])
                sizes_of[label] = sizes
        if args.waymo_frames:
            store = waymo_store(tmp, args.waymo_frames)
            for label, options in (("Waymo FRONT", {}), ("Waymo FRONT, --camera-points", {"camera_points": True})):
                for w in args.workers:
                    rate, sizes = export_rate(store, tmp / "out", w, args.repeat, **options)
                    rows.append([label, w, f"{rate:.1f}"])
                sizes_of[label] = sizes
    print(table(["export", "workers", "frames/s"], rows))
    print()
    kinds = [k for k in KINDS if any(k in s for s in sizes_of.values())]
    print(
        table(
            ["KiB a frame", *kinds, "all"],
            [
                [label, *(f"{s.get(k, 0):.1f}" for k in kinds), f"{sum(s.values()):.1f}"]
                for label, s in sizes_of.items()
            ],
        )
    )


if __name__ == "__main__":
    main()
