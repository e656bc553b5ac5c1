"""Benchmark of the depth maps (issue 21): the completion's quality against IP-Basic, and their speed.

    python benchmarks/depth.py                  # the real KITTI frames of ../shared/data/kitti
    python benchmarks/depth.py --withhold 0.2 --seed 0 --loader-frames 48

**Quality.** For each real KITTI training frame: the scan in the image camera (calib, velodyne), a seeded
random ``--withhold`` share of its points withheld, the sparse depth map of the others
(:func:`occdata.labels.depth_index.depth_map`) completed by occdata's ``depth_dense``
(:func:`occdata.labels.depth_completion.complete_depth`) and by IP-Basic's fast variant written again
(:func:`occdata.labels.depth_completion.ip_basic_fast`); both scored at the pixels where withheld points fall
(the nearest withheld point of each pixel, z from 2 to 80 m): MAE and RMSE in metres, over the pixels given a
value, and the share of those pixels given one. For scale: IP-Basic's published figures on KITTI's
depth-completion benchmark (a denser input, the official split) are MAE 0.30 m, RMSE 1.29 m.

**Speed.** The sparse map and the dense map of a KITTI sample (median of repeats, one process), and
OccDataset at ``--workers`` workers with flip and crop-scale, the default fields with and without
``depth_map`` and ``depth_dense`` (made at load; and stored, from a label set added with ``occdata labels
--depth-dense``, whose KiB a frame are printed), on ``--loader-frames`` frames repeating the real ones (best of
``--repeat`` epochs, the four loaders' epochs interleaved).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from common import default_kitti_root, repeated_root, source_ids, table  # noqa: E402

from occdata.formats.kitti_files import read_calib  # noqa: E402
from occdata.geometry import invert, kitti_frame, transform_points  # noqa: E402
from occdata.labels.depth_completion import complete_depth, ip_basic_fast  # noqa: E402
from occdata.labels.depth_index import depth_map  # noqa: E402

NEAR, FAR = 2.0, 80.0


def scan_in_camera(root: Path, frame_id: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(points in the image camera (N, 3), K, (H, W)) of a KITTI training frame."""
    import cv2

    base = root / "training"
    g = kitti_frame(read_calib(base / "calib" / f"{frame_id}.txt"))
    velo = np.fromfile(base / "velodyne" / f"{frame_id}.bin", dtype="<f4").reshape(-1, 4)[:, :3].astype(np.float64)
    points = transform_points(g.lidar_to_frame, velo)
    size = cv2.imread(str(base / "image_2" / f"{frame_id}.png")).shape[:2]
    return transform_points(invert(g.cam_to_frame), points), g.K, size


def scores(dense: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """(MAE m, RMSE m, share given a value) at the pixels where ``truth`` (the withheld points) has a depth."""
    at = (truth >= NEAR) & (truth <= FAR)
    given = at & (dense > 0)
    err = dense[given].astype(np.float64) - truth[given]
    return float(np.abs(err).mean()), float(np.sqrt((err**2).mean())), float(given.sum() / max(1, at.sum()))


def quality(root: Path, withhold: float, seed: int) -> list[list]:
    rows = []
    for k, fid in enumerate(source_ids(root, "training")):
        points, K, size = scan_in_camera(root, fid)
        held = np.random.default_rng([seed, k]).random(len(points)) < withhold
        sparse = depth_map(points[~held], K, size)
        truth = depth_map(points[held], K, size)
        ours, baseline = scores(complete_depth(sparse), truth), scores(ip_basic_fast(sparse), truth)
        rows.append([fid, int(((truth >= NEAR) & (truth <= FAR)).sum()), *ours, *baseline])
    return rows


def median_ms(fn, repeat: int = 30) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def loader_rates(
    store: Path, variants: dict[str, tuple[tuple[str, ...], str]], workers: int, repeat: int
) -> dict[str, float]:
    """Steady-state samples/s of OccDataset with each variant's (fields, label set): best of ``repeat`` epochs,
    the variants' epochs interleaved (one loader each, persistent workers) so that the machine's drift falls on
    all alike."""
    import torch

    from occdata.dataset import EpochSampler, OccDataset
    from occdata.transforms import Compose, RandomCropScale, RandomFlip

    loaders = {}
    for name, (fields, label_set) in variants.items():
        augment = Compose([RandomFlip(0.5), RandomCropScale(p=0.5)])
        ds = OccDataset(store, "trainval", transforms=augment, fields=fields, label_set=label_set)
        sampler = EpochSampler(ds)
        loaders[name] = sampler, torch.utils.data.DataLoader(
            ds, batch_size=2, sampler=sampler, num_workers=workers, collate_fn=OccDataset.collate,
            persistent_workers=workers > 0,
        )  # fmt: skip
    best = dict.fromkeys(variants, 0.0)
    for epoch in range(repeat + 1):  # the first epoch starts the workers
        for name, (sampler, loader) in loaders.items():
            sampler.set_epoch(epoch)
            it = iter(loader)
            first = next(it)
            n, t = 0, time.perf_counter()
            for batch in it:
                n += len(batch["frame_id"])
            if epoch:
                best[name] = max(best[name], n / (time.perf_counter() - t))
            del first, it
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kitti-root", type=Path, default=None)
    ap.add_argument("--withhold", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--loader-frames", type=int, default=48)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    root = args.kitti_root or default_kitti_root()

    rows = quality(root, args.withhold, args.seed)
    print(f"**Completion at the withheld {args.withhold:.0%} of each frame's points (seed {args.seed}), z {NEAR:g}-"
          f"{FAR:g} m**\n")  # fmt: skip
    head = ["frame", "pixels", "ours MAE", "ours RMSE", "ours given", "IP-Basic MAE", "IP-Basic RMSE", "IP-Basic given"]
    shown = [[r[0], r[1], *(f"{v:.3f}" for v in r[2:])] for r in rows]
    mean = np.mean([r[2:] for r in rows], axis=0)
    print(table(head, [*shown, ["mean", "", *(f"{v:.3f}" for v in mean)]]))
    no_worse = all(r[2] <= r[5] + 1e-12 and r[3] <= r[6] + 1e-12 and r[4] >= r[7] - 1e-12 for r in rows)
    print(f"\nours no worse than IP-Basic on every frame (MAE, RMSE, share): {'yes' if no_worse else 'NO'}\n")

    points, K, size = scan_in_camera(root, source_ids(root, "training")[0])
    sparse = depth_map(points, K, size)
    print(table(["stage, one KITTI frame (full scan)", "ms"], [
        ["depth_map (projection, per-pixel minimum)", f"{median_ms(lambda: depth_map(points, K, size)):.2f}"],
        ["depth_dense (complete_depth)", f"{median_ms(lambda: complete_depth(sparse)):.2f}"],
        ["IP-Basic's fast completion of the whole map", f"{median_ms(lambda: ip_basic_fast(sparse)):.2f}"],
    ]))  # fmt: skip

    with tempfile.TemporaryDirectory(prefix="occdata-bench-depth-") as tmp:
        from occdata.cli.main import main as occdata

        repeated_root(root, Path(tmp) / "kitti", args.loader_frames, 0)
        store = Path(tmp) / "store"
        if occdata(["convert", "kitti", f"{tmp}/kitti", str(store), "--no-progress"]) != 0:
            raise SystemExit("conversion failed")
        if occdata(["labels", str(store), "--depth-dense", "--no-progress"]) != 0:  # the set "dense"
            raise SystemExit("occdata labels --depth-dense failed")
        from occdata.dataset import DEFAULT_FIELDS

        variants = {
            "plain": (DEFAULT_FIELDS, "default"),
            "sparse": ((*DEFAULT_FIELDS, "depth_map"), "default"),
            "dense": ((*DEFAULT_FIELDS, "depth_dense"), "default"),
            "stored": ((*DEFAULT_FIELDS, "depth_dense"), "dense"),
        }
        rates = loader_rates(store, variants, args.workers, args.repeat)
        files = [f for f in store.glob("gen-*/parts/*/zarr/labels/dense/depth_dense/**/*") if f.is_file()]
        stored_kib = sum(f.stat().st_size for f in files) / args.loader_frames / 1024
    plain = rates["plain"]
    print()
    print(table([f"OccDataset, {args.workers} workers, flip + crop-scale", "samples/s", "/ default fields"], [
        ["default fields", f"{plain:.1f}", "1.00x"],
        ["+ depth_map", f"{rates['sparse']:.1f}", f"{rates['sparse'] / plain:.2f}x"],
        ["+ depth_dense, made at load", f"{rates['dense']:.1f}", f"{rates['dense'] / plain:.2f}x"],
        [f"+ depth_dense, stored (--depth-dense, {stored_kib:.0f} KiB a frame)", f"{rates['stored']:.1f}",
         f"{rates['stored'] / plain:.2f}x"],
    ]))  # fmt: skip


if __name__ == "__main__":
    main()
