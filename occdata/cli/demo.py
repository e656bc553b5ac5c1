"""``occdata demo OUT [--source kitti|nuscenes]``: the main job end to end, on the shipped real KITTI sample or a
simulated nuScenes set in the official layout."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

LOADER_FIELDS = ("image", "objects", "depth_index", "voxel_occupancy_packed", "valid_cells")
"""What the throughput run's loader loads (and batch.png draws): OccDataset's default fields (the voxel grid at
2 bits a voxel, expanded where training runs) and valid_cells."""

OUT_SIZE = {"kitti": (384, 1280), "nuscenes": (448, 800)}
"""The crop-and-scale's output size (H, W): KITTI's usual 384 x 1280, nuScenes' 1600 x 900 at half scale."""

TRAIN_SPLIT = {"kitti": "trainval", "nuscenes": "mini_train"}
"""The split the throughput run loads."""


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="convert a sample set (real KITTI, or simulated nuScenes), load it with augmentations, draw pictures",
        description="Convert the real KITTI frames shipped with occdata into OUT/store, read them back through "
        "OccDataset with the training augmentations (random flip, random crop-and-scale to 384x1280), write two "
        "pictures of every converted frame into OUT, training and testing (SPLIT_FRAME_stored.png and "
        "SPLIT_FRAME_augmented.png: image with 3D and 2D boxes, depth-index overlay with a colour bar in "
        "metres, bird's-eye voxel view with metre axes), a picture of one loader batch (batch.png), and print "
        "the loader's steady-state throughput (after a warm-up epoch, which holds the worker start-up). "
        "With --source nuscenes: a simulated set in nuScenes' official layout (occdata synth nuscenes: 2 scenes "
        "of 4 key frames, six cameras; no real nuScenes data ships with occdata) is written to OUT/nuscenes and "
        "converted, the pictures show the first key frame's six cameras of each split (crop-and-scale to "
        "448x800), and a simulated detector's predictions on mini_val are written as a results file "
        "(OUT/results.json) and scored by the nuScenes detection metrics, whole and CAM_FRONT only.",
    )
    p.add_argument("out", metavar="OUT", help="folder for the store and the pictures")
    p.add_argument(
        "--source",
        choices=("kitti", "nuscenes"),
        default="kitti",
        help="kitti: the real frames shipped with occdata (default); nuscenes: a simulated set in the official layout",
    )
    p.add_argument(
        "--workers", type=_non_negative, default=0, metavar="N", help="DataLoader workers for the throughput run"
    )
    p.add_argument(
        "--epochs",
        type=_positive,
        default=10,
        metavar="E",
        help="timed epochs of the throughput run, after one warm-up epoch (default 10)",
    )
    p.add_argument("--seed", type=int, default=0, help="augmentation and shuffling seed")


def _splits_in_order(store) -> list[str]:
    """The store's splits, labelled ones first, each group in the order of its first frame (KITTI: train,
    val, test)."""
    splits = np.asarray(store.column("split")).astype(str)
    _, first = np.unique(splits, return_index=True)
    return sorted((str(splits[k]) for k in first), key=lambda s: (s == "test", int(np.argmax(splits == s))))


def run(args: argparse.Namespace) -> int:
    from occdata.viz import save

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store_root = out / "store"
    t0 = time.perf_counter()
    report = _convert(args.source, out, store_root, args.seed)
    t_convert = time.perf_counter() - t0
    print(
        f"converted {report.frames_written} frames into {store_root} in {t_convert:.1f} s "
        f"({report.parts_reused} parts were there already)"
    )
    written = _draw_frames(args, out, store_root)
    print(f"wrote {len(written)} pictures into {out}: " + ", ".join(p.name for p in written))
    batch, train = _time_loader(args, store_root)
    save(out / "batch.png", batch, train, title="last loader batch")
    padded = int((~batch["valid_cells"]).sum())
    print(
        f"wrote {out / 'batch.png'}: the last batch, drawn from the collated tensors"
        + (f" (zoom-out padding hatched: {padded} feature cells)" if padded else " (no zoom-out padding in it)")
    )
    _describe_batch(batch, train)
    if args.source == "nuscenes":
        _score_simulated_detector(store_root, out / "results.json", args.seed)
    return 0


def _augmentation(source: str):
    from occdata.transforms import Compose, RandomCropScale, RandomFlip

    return Compose([RandomFlip(p=0.5), RandomCropScale(p=0.5, out_size=OUT_SIZE[source])])


def _draw_frames(args: argparse.Namespace, out: Path, store_root: Path) -> list[Path]:
    """Every frame converted, split by split, stored and augmented (the testing frame has no labels: its pictures
    show no boxes); of nuScenes the first key frame of each split, its six cameras. The pictures' paths."""
    from occdata.dataset import OccDataset
    from occdata.store import Store
    from occdata.viz import DRAWN_FIELDS, save

    written = []
    for split in _splits_in_order(Store(store_root)):
        plain = OccDataset(store_root, split=split, fields=DRAWN_FIELDS)
        augmented = OccDataset(
            store_root, split=split, fields=DRAWN_FIELDS, transforms=_augmentation(args.source), seed=args.seed
        )
        for i in _drawn(plain, args.source):
            fid = plain.store.frame_id(int(plain.indices[i])).replace("/", "_")
            for kind, ds in (("stored", plain), ("augmented", augmented)):
                written.append(save(out / f"{split}_{fid}_{kind}.png", ds[i], ds, title=f"{split}, {kind}"))
    return written


def _time_loader(args: argparse.Namespace, store_root: Path):
    """The README's training loop timed, printed: the default fields and valid_cells (the depth loss's mask,
    which batch.png hatches zoom-out padding from). (the last batch, the dataset)."""
    # imported here: every `occdata` command builds this parser, and torch is slow to import (benchmarks/README.md)
    import torch

    from occdata.dataset import EpochSampler, OccDataset

    train = OccDataset(
        store_root,
        split=TRAIN_SPLIT[args.source],
        transforms=_augmentation(args.source),
        seed=args.seed,
        fields=LOADER_FIELDS,
    )
    sampler = EpochSampler(train, shuffle=True, seed=args.seed)
    loader = torch.utils.data.DataLoader(
        train,
        batch_size=2,
        sampler=sampler,
        num_workers=args.workers,
        collate_fn=OccDataset.collate,
        persistent_workers=args.workers > 0,
    )
    # The warm-up epoch holds what happens once per run: starting the workers (persistent, so only once),
    # opening the store in each of them, first calls. Timing it would make more workers look slower.
    t0 = time.perf_counter()
    sampler.set_epoch(0)
    for _batch in loader:
        pass
    t_start = time.perf_counter() - t0
    n = 0
    t0 = time.perf_counter()
    for epoch in range(1, args.epochs + 1):
        sampler.set_epoch(epoch)
        for batch in loader:
            n += len(batch["frame_id"])
    dt = time.perf_counter() - t0
    print(
        f"loader: {n / dt:.0f} samples/s steady state (num_workers={args.workers}, batch 2, fields "
        f"{', '.join(LOADER_FIELDS)}; {n} augmented "
        f"samples over {args.epochs} epochs in {dt:.2f} s; start-up {t_start:.1f} s excluded: the warm-up epoch"
        + (f" and {args.workers} worker start-up{'s' if args.workers > 1 else ''})" if args.workers else ")")
    )
    return batch, train


def _describe_batch(batch: dict, train) -> None:
    """The batch's main shapes, and its voxel grids expanded in torch as the training side does (on the GPU in
    a real run), printed."""
    import torch

    from occdata.labels.packing import unpack_voxel_occupancy

    shapes = {k: tuple(v.shape) for k, v in batch.items() if isinstance(v, torch.Tensor)}
    print(
        "batch:",
        ", ".join(
            f"{k} {'x'.join(map(str, s))}"
            for k, s in shapes.items()
            if k in ("image", "boxes_3d", "depth_index", "voxel_occupancy_packed")
        ),
    )
    occ = unpack_voxel_occupancy(batch["voxel_occupancy_packed"], train.label_config.grid.shape).numpy()
    print(
        f"voxel grids: {batch['voxel_occupancy_packed'][0].numel() / 1e6:.2f} MB a sample from the loader at 2 bits "
        f"a voxel, {occ[0].nbytes / 1e6:.2f} MB as int8 after unpack_voxel_occupancy ({'x'.join(map(str, occ.shape))})"
    )
    print(
        "voxel states in the last batch: "
        + ", ".join(
            f"{name} {np.mean(occ == v) * 100:.1f}%" for name, v in (("occupied", 1), ("free", 0), ("unknown", -1))
        )
    )


def _convert(source: str, out: Path, store_root: Path, seed: int):
    """The demo's store: the shipped KITTI frames, or a simulated nuScenes set written into OUT/nuscenes."""
    if source == "kitti":
        from occdata.converters.kitti.convert import convert_kitti
        from occdata.demo import demo_kitti_root

        return convert_kitti(demo_kitti_root(), store_root, workers=1, progress=False)
    from occdata.converters.nuscenes.convert import convert_nuscenes
    from occdata.converters.nuscenes.scene_splits import mini_scenes_interleaved
    from occdata.synth.nuscenes import write_synthetic_nuscenes

    root = out / "nuscenes"
    if not (root / "v1.0-mini").is_dir():
        summary = write_synthetic_nuscenes(root, mini_scenes_interleaved()[:2], samples=4, seed=seed)
        print(
            f"wrote a simulated nuScenes set into {root} (official layout, v1.0-mini; scenes "
            f"{', '.join(summary.scenes)}): {summary.samples} key frames, six cameras, {summary.annotations} "
            f"annotations, in {summary.seconds:.1f} s"
        )
    return convert_nuscenes(root, store_root, version="v1.0-mini", workers=1, progress=False)


def _drawn(ds, source: str) -> list[int]:
    """The samples of a split the demo draws: all of KITTI's; nuScenes' first key frame's cameras."""
    if source == "kitti":
        return list(range(len(ds)))
    tokens = np.asarray(ds.store.column("sample_token")).astype(str)[np.asarray(ds.indices)]
    return [int(i) for i in np.flatnonzero(tokens == tokens[0])]


def _score_simulated_detector(store_root: Path, results: Path, seed: int) -> None:
    """A simulated camera detector on mini_val (each annotation predicted once, by the first camera whose image
    shows it, with centre errors growing with distance, size, yaw and velocity errors, the true attribute, and
    scores that fall with the error), written as a results file and scored with ``occdata eval``, whole and
    CAM_FRONT only."""
    from occdata.cli.main import main
    from occdata.eval.nuscenes import DETECTION_NAMES
    from occdata.eval.nuscenes_store import NuscenesSubmission
    from occdata.store import Store

    store = Store(store_root)
    submission = NuscenesSubmission(store, "mini_val")
    rng = np.random.default_rng(seed)
    predicted: set[str] = set()
    for rows in submission.truth.rows:
        for row in rows:
            objects = store.objects_of(row)
            tokens = objects["annotation_token"].astype(str)
            names = objects["class_name"].astype(str)
            pick = objects["in_image"].astype(bool) & np.isin(names, DETECTION_NAMES)
            pick &= ~np.isin(tokens, list(predicted))
            predicted |= set(tokens[pick])
            boxes = objects["box_3d"][pick].astype(np.float64)
            m = len(boxes)
            distance = np.hypot(boxes[:, 0], boxes[:, 2])
            error = rng.normal(size=(m, 3)) * (0.05 + 0.02 * distance)[:, None]
            boxes[:, :3] += error
            boxes[:, 3:6] *= 1 + 0.05 * rng.normal(size=(m, 3))
            boxes[:, 6] += 0.1 * rng.normal(size=m)
            velocity = objects["velocity"][pick][:, :2] + 0.3 * rng.normal(size=(m, 2))
            score = np.exp(-np.linalg.norm(error, axis=1)) * rng.uniform(0.7, 1.0, size=m)
            attributes = objects["attribute"].astype(str)[pick]
            submission.add(store.frame_id(row), boxes, score, names[pick], velocity=velocity, attributes=attributes)
    submission.write(results)
    print(f"wrote {results}: a simulated detector's {len(submission.boxes())} boxes on mini_val, in the global frame")
    for extra in ([], ["--cameras", "CAM_FRONT"]):
        command = ["eval", str(store_root), str(results), "--metric", "nuscenes", "--split", "mini_val", *extra]
        print("$ occdata " + " ".join(command))
        main(command)
