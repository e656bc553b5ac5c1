"""``occdata demo OUT``: the main job on the shipped real KITTI sample, end to end."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="convert the shipped KITTI sample, load it with augmentations, draw pictures",
        description="Convert the real KITTI frames shipped with occdata into OUT/store, read them back through "
        "OccDataset with the training augmentations (random flip, random crop-and-scale to 384x1280), write a "
        "picture per frame into OUT (image with 3D and 2D boxes, depth-index overlay, bird's-eye voxel view; "
        "as stored and augmented), and print the loader's throughput.",
    )
    p.add_argument("out", metavar="OUT", help="folder for the store and the pictures")
    p.add_argument(
        "--workers", type=int, default=0, metavar="N", help="DataLoader workers for the throughput run"
    )
    p.add_argument("--epochs", type=int, default=3, metavar="E", help="epochs of the throughput run")
    p.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    # imported here: every `occdata` command builds this parser, and torch costs ~2 s and 185 MB to import
    import torch

    from occdata.converters.kitti.convert import convert_kitti
    from occdata.dataset import OccDataset
    from occdata.demo import demo_kitti_root
    from occdata.transforms import Compose, RandomCropScale, RandomFlip
    from occdata.viz.draw import sample_figure, write_png

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "store"
    t0 = time.perf_counter()
    report = convert_kitti(demo_kitti_root(), store, workers=1, progress=False)
    t_convert = time.perf_counter() - t0
    print(
        f"converted {report.frames_written} frames into {store} in {t_convert:.1f} s "
        f"({report.parts_reused} parts were there already)"
    )

    augment = Compose([RandomFlip(p=0.5), RandomCropScale(p=0.5, out_size=(384, 1280))])
    plain = OccDataset(store, split="trainval")
    train = OccDataset(store, split="trainval", transforms=augment, seed=args.seed)
    c = plain.label_config
    written = []
    for i in range(len(plain)):
        fid = plain.store.frame_id(int(plain.indices[i]))
        for name, ds in (("stored", plain), ("augmented", train)):
            path = out / f"{fid}_{name}.png"
            write_png(path, sample_figure(ds.load_numpy(i), c.grid, c.stride, c.bins.num_bins, plain.classes))
            written.append(path)
    print(f"wrote {len(written)} pictures into {out} (e.g. {written[0].name}, {written[1].name})")

    loader = torch.utils.data.DataLoader(
        train,
        batch_size=2,
        shuffle=True,
        num_workers=args.workers,
        collate_fn=OccDataset.collate,
        persistent_workers=args.workers > 0,
    )
    n = 0
    t0 = time.perf_counter()
    for epoch in range(args.epochs):
        train.set_epoch(epoch)
        for batch in loader:
            n += len(batch["frame_id"])
    dt = time.perf_counter() - t0
    shapes = {k: tuple(v.shape) for k, v in batch.items() if isinstance(v, torch.Tensor)}
    print(
        f"loader: {n} augmented samples in {dt:.2f} s = {n / dt:.1f} samples/s "
        f"(num_workers={args.workers}, batch 2)"
    )
    print(
        "batch:",
        ", ".join(
            f"{k} {'x'.join(map(str, s))}"
            for k, s in shapes.items()
            if k in ("image", "boxes_3d", "depth_index", "frustum_occupancy", "voxel_occupancy")
        ),
    )
    occ = batch["voxel_occupancy"].numpy()
    print(
        "voxel states in the last batch: "
        + ", ".join(
            f"{name} {np.mean(occ == v) * 100:.1f}%"
            for name, v in (("occupied", 1), ("free", 0), ("unknown", -1))
        )
    )
    return 0
