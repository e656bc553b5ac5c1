"""Benchmark of the training loader: OccDataset samples per second against what a user has without occdata,
and against the cost of decoding the image alone.

Run from anywhere::

    python benchmarks/loader.py                          # 80 real frames, workers 0 and 2, batch 2
    python benchmarks/loader.py --frames 48 --workers 0 1 2 --batch-size 1 --repeat 5
    python benchmarks/loader.py --kitti-root occdata/demo_data/kitti

Data: the real KITTI training frames of ``../shared/data/kitti`` beside the checkout (8 frames, found from this
file's location; else the 4 of ``occdata/demo_data/kitti``), repeated to ``--frames`` frames by a KITTI root of
symbolic links in a temporary folder, converted once with ``occdata convert kitti`` (default label set: the
paper's KITTI grid, LID 80 bins, stride 4; conversion time not counted). Every pipeline reads the same frames
in the same order, one epoch (the ``trainval`` split: all of them), through a ``torch.utils.data.DataLoader``
with ``--batch-size`` and each ``--workers`` count, in the same run:

* **ours**: ``OccDataset(store, "trainval", transforms=Compose([RandomFlip(0.5), RandomCropScale(p=0.5,
  out_size=(384, 1280))]))`` with its default fields (image, objects, depth_index, voxel_occupancy_packed: the
  voxel grid at 2 bits a voxel; the frustum occupancy and the int8 grid are made on the training side from the
  batch, timed apart below), ``collate_fn=OccDataset.collate``;
* **ours, int8 voxel grid**: the same with ``voxel_occupancy`` (int8, 2.6 MB) asked for in place of the packed
  grid: what a sample sent before the grid was packed;
* **raw folder, numpy labels**: what a user has without this project: each sample reads KITTI's files
  (``cv2.imread`` of the PNG, ``np.fromfile`` of the velodyne scan, the calib and label_2 text) into a typed
  sample (``occdata.sample``: the leaves the store gives ours), applies the same augmentation with the same
  random parameters, then makes the labels from the augmented points with the straightforward
  vectorised-numpy implementation of the same exact semantics (``benchmarks/numpy_baseline.py``, the baseline
  of ``benchmarks/labels.py``: no exact label code exists outside this project, the anchors approximate on the
  GPU): the voxel occupancy from the (mirrored) points and their origins, the depth-index map of the augmented
  image; then the voxel grid packed and the tensors exactly as ours. ~2 s a sample: measured on
  ``--numpy-samples`` samples;
* **raw folder, occdata's kernels**: the same with occdata's label stage (``occdata.labels.stage.make_labels``,
  the numba kernels) after the transforms: an optimistic stand-in, the fastest a raw-folder pipeline can be (it
  needs occdata). Both raw-folder pipelines' samples are checked equal to ours (printed: the stage makes a
  flipped sample's grid again from the mirrored points, ours mirrors the stored grid, so this checks the
  mirror too);
* **decode floor**: ``cv2.imread`` of the PNG and BGR -> RGB, nothing else (batches are lists).

The processes keep the memory they free (``--main-heap kept``, the default): ``OccDataset`` sets that in every
process that opens a store (:func:`occdata.dataset.keep_freed_memory`), and this one sets it at its start, so
every pipeline measured here, the floor too, runs with it: the floor's arrays, pickled through the workers'
pipes, land on pages already mapped, and it runs at its best whatever the process did before.
``--main-heap default`` (``OCCDATA_KEEP_FREED_MEMORY=0``) leaves glibc's thresholds everywhere, ours included;
the floor is then bound by the main process's page faults, ours at 0 workers too.

Samples per second are steady-state: from the arrival of each worker's first batch to the last (worker
start-up and each worker's first batch excluded: its first opens the store or the folder and makes its batch
memory; the rate including them is printed too), best of ``--repeat`` runs (the machine is
shared; the pipelines' runs are interleaved, a round of each at a time, so that the ratios compare runs under
the same load). Ours and the floor are also run with the main process reading every byte of each batch (copied into
a buffer, as a training step's copy to the device reads them): a batch's pages cost the process that reads
them too. Ratios: ours / raw folder with numpy labels (goal >= 10x), ours / raw folder with occdata's
kernels (no goal: the share of a sample that a store saves when the labels are fast anyway), ours / decode
floor (goal >= 1.2x at 2 workers, issue 20; >= 0.8x before it).

Then a new epoch's start as a user's training script sees it (``--repeat`` fresh processes, each building
``OccDataset`` and running 3 epochs at 2 workers that the DataLoader forks anew each epoch, its default): the
seconds to build the dataset, to each epoch's first batch and to its end, with the compiled kernels loaded when
the dataset is built (``OccDataset._load_kernels``, as shipped) and without (each forked worker then loads them
from numba's cache on its first samples).

Last, the time of each stage of one OccDataset sample, following ``OccDataset.load_numpy`` (median over the
frames, one process, flip and crop both forced so that every stage runs): ``read_sample`` (tables and camera,
image, objects, points, stored labels), the transforms (RandomFlip, RandomCropScale, by leaf), the label stage
(depth index made once after the transforms, the stored voxel grid mirrored, packed), ``sample_fields``,
``to_tensors``, collate; the bytes a sample sends from a worker with the default fields and with the int8 grid,
and what a worker pays to hand those bytes over: torch's way, a new shared-memory block of that size made and
written (its pages fault on first write; per MB), against occdata's, the bytes written into a slot that
exists (``occdata.shared_batches``);
on the training side, the frustum occupancy made from a batch's depth index with ``frustum_occupancy_batch``
and the grid unpacked with ``unpack_voxel_occupancy``; and ``ours[i]`` itself as drawn.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import default_kitti_root, repeated_root, source_ids, table  # noqa: E402
from numpy_baseline import depth_index_map_numpy, voxel_occupancy_numpy  # noqa: E402

from occdata.converters.kitti.records import keep_points, objects_columns  # noqa: E402
from occdata.dataset import DEFAULT_FIELDS, OccDataset, keep_freed_memory, sample_fields, to_tensors  # noqa: E402
from occdata.formats.kitti_files import read_calib, read_labels  # noqa: E402
from occdata.geometry import invert, kitti_frame, transform_points  # noqa: E402
from occdata.labels import frustum_occupancy  # noqa: E402
from occdata.labels.frustum_torch import frustum_occupancy_batch  # noqa: E402
from occdata.labels.packing import pack_voxel_occupancy, unpack_voxel_occupancy  # noqa: E402
from occdata.labels.stage import LABELS, made_from, make_labels, ray_origins  # noqa: E402
from occdata.sample import Camera, IgnoreRegions, Image, LidarPose, Objects, Points, StoredLabels  # noqa: E402
from occdata.sample_reader import OBJECT_COLUMNS, read_camera, read_objects, read_points  # noqa: E402
from occdata.transforms import Compose, RandomCropScale, RandomFlip  # noqa: E402
from occdata.transforms import functional as F  # noqa: E402

OUT_SIZE = (384, 1280)
INT8_FIELDS = tuple("voxel_occupancy" if f == "voxel_occupancy_packed" else f for f in DEFAULT_FIELDS)
"""The default fields with the int8 voxel grid in place of the packed one (what a sample sent before)."""


def augmentation() -> Compose:
    """The default training augmentation."""
    return Compose([RandomFlip(0.5), RandomCropScale(p=0.5, out_size=OUT_SIZE)])


# ---------------------------------------------------------------------------------------------------------
# the two other pipelines


class RawFolderDataset(torch.utils.data.Dataset):
    """The same samples as OccDataset, made from KITTI's files on every call (see the module docstring)."""

    def __init__(self, kitti_root: Path, ours: OccDataset, transforms, labels: str = "occdata"):
        if labels not in ("occdata", "numpy"):
            raise ValueError(f"labels must be 'occdata' or 'numpy', got {labels!r}")
        self.labels = labels
        store = ours.store
        self.items = []  # (store frame index: the augmentation's seed, image, velodyne, calib, label)
        for idx in ours.indices:
            fid = store.frame_id(int(idx))
            base = Path(kitti_root) / "training"
            self.items.append(
                (int(idx), base / "image_2" / f"{fid}.png", base / "velodyne" / f"{fid}.bin",
                 base / "calib" / f"{fid}.txt", base / "label_2" / f"{fid}.txt")
            )  # fmt: skip
        self.transforms = transforms
        self.classes = ours.classes
        self.config = ours.label_config
        self.fields = ours.fields
        self.seed, self.epoch = ours.seed, 0

    def __len__(self) -> int:
        return len(self.items)

    def read_sample(self, i: int) -> dict:
        """Sample i as the typed leaves ``occdata.sample_reader.read_sample`` gives ours, from KITTI's files."""
        idx, image_path, velo_path, calib_path, label_path = self.items[i]
        bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        raw = np.fromfile(velo_path, dtype="<f4").reshape(-1, 4)
        g = kitti_frame(read_calib(calib_path))
        points = transform_points(g.lidar_to_frame, raw[:, :3])
        points = points[keep_points(points, g.lidar_origin)]
        cols = objects_columns(read_labels(label_path), g.rect_to_frame, points, image_path.stem)
        names = np.asarray(cols["class_name"]).astype(str)
        labels = np.array([self.classes.index(n) if n in self.classes else -1 for n in names], dtype=np.int64)
        keep = (labels >= 0) & ~cols["ignore"]
        columns = {name: np.asarray(cols[col])[keep] for name, col in OBJECT_COLUMNS.items()}
        columns["labels"] = labels[keep]
        return {
            "index": idx,
            "frame_id": image_path.stem,
            "camera": Camera(g.K, g.cam_to_frame, image.shape[:2]),
            "lidar_pose": LidarPose(g.lidar_to_frame),
            "image": Image(image),
            "objects": Objects(columns),
            "ignore_regions": IgnoreRegions(
                np.asarray(cols["box_2d"], dtype=np.float64)[cols["ignore"]].reshape(-1, 4)
            ),
            "points": Points(points, g.lidar_origin.copy()),
        }

    def load_numpy(self, i: int) -> dict:
        sample = self.read_sample(i)
        sample = self.transforms(sample, np.random.default_rng([self.seed, self.epoch, sample["index"]]))
        # every label made once, after the transforms, from the final points and camera (no store: nothing
        # stored to mirror)
        camera, points = sample["camera"], sample["points"]
        wanted = [f for f in self.fields if f in LABELS]
        if self.labels == "numpy":
            made = {}
            grid, b = self.config.grid, self.config.bins
            vox = voxel_occupancy_numpy(points.xyz, ray_origins(self.config, points.origins, camera.cam_to_frame),
                                        grid.origin, grid.size, grid.shape)[0]  # fmt: skip
            made["voxel_occupancy" if "voxel_occupancy" in wanted else "voxel_occupancy_packed"] = (
                vox if "voxel_occupancy" in wanted else pack_voxel_occupancy(vox)
            )
            cam = transform_points(invert(camera.cam_to_frame), points.xyz)
            cam = cam[_on_image_content(cam, camera.K, camera.source_extent)]
            made["depth_index"] = depth_index_map_numpy(
                cam, camera.K, camera.image_size, self.config.stride, b.mode, b.num_bins, b.depth_min, b.depth_max
            )
            made = {k: made[k] for k in wanted}
        else:
            made = make_labels(wanted, self.config, camera, points, sample["lidar_pose"])
        return sample_fields(sample, made, self.fields)

    def __getitem__(self, i: int) -> dict:
        return to_tensors(self.load_numpy(int(i)))


def _on_image_content(points_cam: np.ndarray, K: np.ndarray, extent: np.ndarray) -> np.ndarray:
    """(N,) bool: the points whose pixel centre lies in the source extent (occdata.labels.image_content)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        hom = points_cam @ K.T
        c, r = np.floor(hom[:, 0] / hom[:, 2] + 0.5), np.floor(hom[:, 1] / hom[:, 2] + 0.5)
    return (c >= extent[0]) & (c < extent[2]) & (r >= extent[1]) & (r < extent[3])


class DecodeFloor(torch.utils.data.Dataset):
    """cv2.imread of the PNG + BGR -> RGB: the least any image loader does."""

    def __init__(self, raw: RawFolderDataset):
        self.paths = [str(item[1]) for item in raw.items]

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> np.ndarray:
        return cv2.cvtColor(cv2.imread(self.paths[i], cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def as_list(batch: list) -> list:
    return batch


# ---------------------------------------------------------------------------------------------------------
# measuring


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and of its children that have ended (loader workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def read_every_byte(batch, sink: torch.Tensor) -> None:
    """Copy each tensor (or array) of a batch into ``sink``: what a training step's copy to the device reads."""
    values = batch.values() if isinstance(batch, dict) else batch
    at = 0
    for v in values:
        if isinstance(v, np.ndarray):
            v = torch.from_numpy(v)
        if isinstance(v, torch.Tensor) and v.numel():
            flat = v.reshape(-1).view(torch.uint8)
            sink[at : at + flat.numel()].copy_(flat)
            at += flat.numel()


def measure(dataset, collate, workers: int, batch_size: int, read: bool = False) -> tuple[float, float, float]:
    """(steady-state samples/s, samples/s including start-up, CPU ms a sample of the main process and the
    workers together, start-up included) of one epoch. The steady state runs from the arrival of each worker's
    first batch (the first ``max(1, workers)`` batches: each worker opens the store and makes its batch memory
    with its first) to the last. With ``read`` the main
    process reads every byte of each batch (:func:`read_every_byte`). The CPU time is what a shared machine's
    load leaves alone: at 2 workers on 2 busy cores the rate follows it."""
    sink = torch.empty(64 << 20, dtype=torch.uint8).fill_(0) if read else None
    cpu0 = cpu_seconds()
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate
    )
    n = len(dataset)
    t0 = time.perf_counter()
    it = iter(loader)
    first_n = 0
    for _ in range(max(1, workers)):
        first = next(it, None)
        if first is None:
            break
        first_n += len(first["index"]) if isinstance(first, dict) else len(first)
    t1 = time.perf_counter()
    for batch in it:
        if read:
            read_every_byte(batch, sink)
    t2 = time.perf_counter()
    steady = (n - first_n) / (t2 - t1) if n > first_n else float("nan")
    del it, loader  # the workers end here: their CPU time is counted once they have
    return steady, n / (t2 - t0), (cpu_seconds() - cpu0) * 1e3 / n


def check_same(ours: OccDataset, raw: RawFolderDataset, count: int) -> list[str]:
    """Differences between our samples and the raw-folder pipeline's, for the first ``count`` samples."""
    problems = []
    for i in range(min(count, len(ours))):
        a, b = ours.load_numpy(i, epoch=0), raw.load_numpy(i)
        if set(a) != set(b):
            problems.append(f"sample {i}: keys differ: {sorted(set(a) ^ set(b))}")
            continue
        for key in ("image", "K", "cam_to_frame", "lidar_to_frame", "labels", *(f for f in ours.fields if f in LABELS)):
            if not np.array_equal(a[key], b[key]):
                problems.append(f"sample {i}: {key} differs")
        for key in ("boxes_3d", "boxes_2d", "ignore_boxes_2d"):
            if a[key].shape != b[key].shape or not np.allclose(a[key], b[key], rtol=0, atol=1e-9):
                problems.append(f"sample {i}: {key} differs")
    return problems


def sent_bytes(tensors: dict) -> int:
    """Bytes of a sample's tensors: what a worker sends of it (the collate writes them into shared memory)."""
    return sum(v.numel() * v.element_size() for v in tensors.values() if isinstance(v, torch.Tensor))


def stage_times(ours: OccDataset, batch_size: int) -> list[tuple[str, float]]:
    """Median ms of each stage of one OccDataset sample (flip and crop forced), in one process.

    Top-level stages are what ``load_numpy`` + ``to_tensors`` do, in order; their per-sample sum is the
    "one sample" row. Indented rows ("of which") are parts of a stage, timed again on their own; rows in
    parentheses are not part of a sample (sizes, or the training side).
    """
    store = ours.store
    config = ours.label_config
    bins = config.bins.num_bins
    labels = [f for f in ours.fields if f in LABELS]
    stored_names = made_from(labels)
    flip = RandomFlip(p=1.0)
    crop = RandomCropScale(p=1.0, out_size=OUT_SIZE)
    steps: dict[str, list[float]] = {}
    total_key = "= one sample (sum of the stages above, not of the parts)"

    def timed(name, fn, *a, top=True, **kw):
        t = time.perf_counter()
        r = fn(*a, **kw)
        ms = (time.perf_counter() - t) * 1e3
        steps.setdefault(name, []).append(ms)
        if top:
            steps.setdefault(total_key, [0.0] * len(steps[name]))
            if len(steps[total_key]) < len(steps[name]):
                steps[total_key].append(0.0)
            steps[total_key][-1] += ms
        return r

    def read_stored(idx: int, camera: Camera, pose: LidarPose) -> StoredLabels:
        arrays = {name: store.read(idx, f"labels/{ours.label_set}/{name}") for name in stored_names}
        return StoredLabels(camera, pose.lidar_to_frame, **arrays)

    slot = None  # a shared block written again, sample after sample
    for i in range(len(ours)):
        idx = int(ours.indices[i])
        rng = np.random.default_rng([0, 0, idx])
        # read_sample, piece by piece
        camera = timed("read_sample: ids, camera, pose (tables)", read_camera, store, idx)
        pose = LidarPose(store.matrix("lidar_to_frame", idx))
        sample = {"index": idx, "frame_id": store.frame_id(idx), "camera": camera, "lidar_pose": pose}
        sample["image"] = Image(timed("read_sample: image (Blosc lz4, 1.4 MB)", store.image, idx))
        sample["objects"], sample["ignore_regions"] = timed(
            "read_sample: objects (table)", read_objects, store, idx, ours.classes
        )
        sample["points"] = timed(
            "read_sample: points, to the sample frame", read_points, store, idx, camera.cam_to_frame
        )
        timed("  of which read points", store.read, idx, "points", top=False)
        sample["stored_labels"] = timed(
            f"read_sample: stored {', '.join(stored_names)}", read_stored, idx, camera, pose
        )
        # the transforms
        flipped = timed("RandomFlip (fired)", flip, sample, rng)
        timed("  of which image flip (cv2.flip)", F.flip, sample["image"], camera.image_size[1], top=False)
        timed("  of which points flip", F.flip, sample["points"], camera.image_size[1], top=False)
        out = timed("RandomCropScale (fired)", crop, flipped, rng)
        params = crop.sample_params(flipped, np.random.default_rng([0, 0, idx]))
        timed("  of which warpAffine of the image", F.affine, flipped["image"], params["matrix"], params["out_size"],
              top=False)  # fmt: skip
        # the label stage
        args = (config, out["camera"], out["points"], out["lidar_pose"], out["stored_labels"])
        made = timed(f"make_labels ({', '.join(labels)})", make_labels, labels, *args)
        timed("  of which depth index, once after the transforms", make_labels, ["depth_index"], *args, top=False)
        timed("  of which voxel grid (stored, mirrored)", make_labels, ["voxel_occupancy"], *args, top=False)
        timed("  of which packing it (2 bits a voxel)", pack_voxel_occupancy,
              make_labels(["voxel_occupancy"], *args)["voxel_occupancy"], top=False)  # fmt: skip
        timed("  (frustum occupancy in numpy, 80 x 96 x 320 int8: not a default field)", frustum_occupancy,
              made["depth_index"], bins, top=False)  # fmt: skip
        fields = timed("sample_fields", sample_fields, out, made, ours.fields)
        tensors = timed("to_tensors", to_tensors, fields)
        steps.setdefault("  (KB a sample sends from a worker, default fields: packed voxels)", []).append(
            sent_bytes(tensors) / 1e3
        )
        int8 = sample_fields(out, make_labels([f for f in INT8_FIELDS if f in LABELS], *args), INT8_FIELDS)
        steps.setdefault("  (KB a sample sends from a worker, int8 voxel_occupancy asked for)", []).append(
            sent_bytes(to_tensors(int8)) / 1e3
        )
        di = torch.stack([tensors["depth_index"]] * batch_size)
        fb = f"  (frustum_occupancy_batch of a batch of {batch_size} in torch, per sample: the training side)"
        timed(fb, frustum_occupancy_batch, di, bins, top=False)
        steps[fb][-1] /= batch_size
        if "voxel_occupancy_packed" in tensors:
            packed = torch.stack([tensors["voxel_occupancy_packed"]] * batch_size)
            ub = f"  (unpack_voxel_occupancy of a batch of {batch_size} in torch, per sample: the training side)"
            timed(ub, unpack_voxel_occupancy, packed, config.grid.shape, top=False)
            steps[ub][-1] /= batch_size
        collate_key = f"collate (batch of {batch_size}), per sample, {torch.get_num_threads()} torch threads"
        timed(collate_key, OccDataset.collate, [tensors] * batch_size, top=False)
        steps[collate_key][-1] /= batch_size
        threads = torch.get_num_threads()
        if threads > 1:
            torch.set_num_threads(1)  # as in a DataLoader worker
            one = f"collate (batch of {batch_size}), per sample, 1 torch thread"
            timed(one, OccDataset.collate, [tensors] * batch_size, top=False)
            steps[one][-1] /= batch_size
            torch.set_num_threads(threads)
        # what a DataLoader worker pays to hand a batch over: torch's way, its tensors in new shared memory
        # whose pages fault on first write (a block of the sample's bytes made and written once), against
        # occdata's, the bytes written into a slot that already exists (occdata.shared_batches)
        block = "  (in a worker: a new shared-memory block of a sample's bytes, made and written: torch's way)"
        nbytes = sent_bytes(tensors)
        src = np.ones(nbytes, dtype=np.uint8)
        timed(block, _shared_block, src, top=False)
        steps.setdefault("  (the same, ms a MB)", []).append(steps[block][-1] / (nbytes / 1e6))
        if slot is None or slot.numel() < nbytes:
            slot = _shared_block(src)
        timed("  (in a worker: the same bytes written into a reused slot: occdata's way)", slot.numpy().__setitem__,
              slice(0, nbytes), src, top=False)  # fmt: skip
    order = [k for k in steps if k not in (total_key,)]
    order.insert(order.index("to_tensors") + 1, total_key)
    return [(k, statistics.median(steps[k])) for k in order]


def _shared_block(src: np.ndarray) -> torch.Tensor:
    """A new shared-memory tensor of ``src``'s bytes, written with them (what a worker's collate does)."""
    block = torch.empty(len(src), dtype=torch.uint8).share_memory_()
    block.numpy()[:] = src
    return block


def getitem_time(ours: OccDataset) -> float:
    """Median ms of ``ours[i]`` itself (the default augmentation, as drawn), in this process."""
    times = []
    for i in range(len(ours)):
        t = time.perf_counter()
        ours[i]
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


EPOCH_START = """
import json, sys, time
import torch
import occdata.dataset as dataset
sys.path.insert(0, sys.argv[3])
from loader import augmentation

if __name__ == "__main__":
    if sys.argv[2] == "off":  # each worker loads the kernels on its first samples, as before they were loaded here
        dataset.OccDataset._load_kernels = lambda self: None
    t = time.perf_counter()
    ds = dataset.OccDataset(sys.argv[1], "trainval", transforms=augmentation())
    built = time.perf_counter() - t
    loader = torch.utils.data.DataLoader(ds, batch_size=int(sys.argv[4]), num_workers=2,
                                         collate_fn=dataset.OccDataset.collate)
    first, epoch = [], []
    for _ in range(int(sys.argv[5])):
        t = time.perf_counter()
        it = iter(loader)
        next(it)
        first.append(time.perf_counter() - t)
        for _ in it:
            pass
        epoch.append(time.perf_counter() - t)
    print(json.dumps({"built": built, "first": first, "epoch": epoch}))
"""


def epoch_start(store: Path, kernels: str, batch_size: int, epochs: int) -> dict:
    """A fresh process that builds ``OccDataset`` and runs ``epochs`` epochs at 2 workers, new ones each epoch
    (``persistent_workers=False``, the DataLoader's default): seconds to build the dataset, to each epoch's first
    batch and to its end. ``kernels="off"``: without ``OccDataset._load_kernels``, so that each forked worker
    loads the compiled kernels on its first samples."""
    args = [sys.executable, "-c", EPOCH_START, str(store), kernels, str(Path(__file__).resolve().parent),
            str(batch_size), str(epochs)]  # fmt: skip
    out = subprocess.run(args, capture_output=True, text=True, check=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--kitti-root", type=Path, default=None, help="real KITTI root (default: ../shared/data/kitti)")
    ap.add_argument("--frames", type=int, default=80, help="frames, repeating the real ones (default 80)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2], help="DataLoader workers (default 0 2)")
    ap.add_argument("--batch-size", type=int, default=2, help="batch size (default 2)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement, the best kept (default 3)")
    ap.add_argument("--numpy-samples", type=int, default=8,
                    help="samples for the raw folder with numpy labels (~2 s each; default 8)")  # fmt: skip
    ap.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the scratch folder")
    ap.add_argument("--main-heap", choices=("kept", "default"), default="kept",
                    help="kept (default): this process and its workers keep the memory they free, as "
                         "OccDataset sets it; default: glibc's thresholds everywhere "
                         "(OCCDATA_KEEP_FREED_MEMORY=0)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.main_heap == "default":
        os.environ["OCCDATA_KEEP_FREED_MEMORY"] = "0"  # read by OccDataset here and in the workers
    heap = keep_freed_memory()
    src = args.kitti_root or default_kitti_root()
    scratch = Path(tempfile.mkdtemp(prefix="occdata-bench-loader-", dir=args.tmp))
    try:
        from occdata.converters.kitti.convert import convert_kitti

        root = scratch / "kitti"
        repeated_root(src, root, args.frames, 0)
        t = time.perf_counter()
        convert_kitti(root, scratch / "store", workers=2, progress=False)
        print(f"main process heap: {heap}")
        print(f"{args.frames} frames (repeating the {len(source_ids(src, 'training'))} real training frames of "
              f"{src}) converted in {time.perf_counter() - t:.1f} s; torch {torch.__version__}, "
              f"{torch.get_num_threads()} torch threads, {cv2.getNumThreads()} OpenCV threads")  # fmt: skip

        print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} ({os.cpu_count()} cores)")
        ours = OccDataset(scratch / "store", split="trainval", transforms=augmentation())
        ours_int8 = OccDataset(scratch / "store", split="trainval", transforms=augmentation(), fields=INT8_FIELDS)
        raw = RawFolderDataset(root, ours, augmentation())
        raw_numpy = RawFolderDataset(root, ours, augmentation(), labels="numpy")
        floor = DecodeFloor(raw)
        problems = check_same(ours, raw, 8) + check_same(ours, raw_numpy, 2)
        print(f"raw-folder samples equal ours (first 8; numpy labels: first 2): {'yes' if not problems else problems}")

        n_numpy = min(args.numpy_samples, len(ours))
        pipelines = (("ours (OccDataset)", ours, OccDataset.collate, args.repeat),
                     ("ours, int8 voxel_occupancy asked for", ours_int8, OccDataset.collate, args.repeat),
                     (f"raw folder, numpy labels ({n_numpy} samples)",
                      torch.utils.data.Subset(raw_numpy, range(n_numpy)), OccDataset.collate, 1),
                     ("raw folder, occdata's kernels", raw, OccDataset.collate, args.repeat),
                     ("decode floor (imread + RGB)", floor, as_list, args.repeat))  # fmt: skip
        rates: dict[tuple[str, int], tuple[float, float]] = {}
        cpu: dict[tuple[str, int], float] = {}
        read_rates: dict[tuple[str, int], float] = {}
        for w in args.workers:
            # the pipelines' runs interleaved (a round of each, --repeat times): a shared machine's load drifts
            # over minutes, and the ratios compare runs made under the same load
            runs: dict[str, list] = {name: [] for name, *_ in pipelines}
            read_runs: dict[str, list] = {pipelines[0][0]: [], pipelines[-1][0]: []}
            for rep in range(args.repeat):
                for name, ds, collate, repeat in pipelines:
                    if rep < repeat:
                        runs[name].append(measure(ds, collate, w, args.batch_size))
                for name, ds, collate, _ in (pipelines[0], pipelines[-1]):  # ours and the floor, batches read
                    read_runs[name].append(measure(ds, collate, w, args.batch_size, read=True)[0])
            for name in runs:
                rates[(name, w)] = max(r[:2] for r in runs[name])
                cpu[(name, w)] = min(r[2] for r in runs[name])
            for name in read_runs:
                read_rates[(name, w)] = max(read_runs[name])
        rows = []
        for w in args.workers:
            for name, *_ in pipelines:
                steady, total = rates[(name, w)]
                rows.append([w, name, f"{steady:.1f}", f"{total:.1f}", f"{1e3 / steady:.1f}", f"{cpu[(name, w)]:.1f}"])
        print()
        print(table(["workers", "pipeline", "samples/s", "samples/s incl. start-up", "ms/sample",
                     "CPU ms/sample (main + workers)"], rows,
                    f"Samples per second, batch {args.batch_size}, {len(ours)} samples an epoch, best of "
                    f"{args.repeat} (numpy labels: 1 run)"))  # fmt: skip
        ratio_rows = []
        for w in args.workers:
            o, o8, n, r, f = (rates[(p[0], w)][0] for p in pipelines)
            read = read_rates[(pipelines[0][0], w)] / read_rates[(pipelines[-1][0], w)]
            ratio_rows.append([w, f"{o / n:.1f}x", "yes" if o / n >= 10 else "no", f"{o / r:.2f}x",
                               f"{o / f:.2f}x", "yes" if o / f >= 1.2 else "no", f"{o8 / f:.2f}x",
                               f"{read:.2f}x"])  # fmt: skip
        print()
        print(table(["workers", "ours / raw folder (numpy labels)", ">= 10x",
                     "ours / raw folder (occdata's kernels)", "ours / decode floor", ">= 1.2x",
                     "ours with int8 voxels / decode floor",
                     "ours / decode floor, the main process reading every byte"], ratio_rows,
                    "Ratios (steady state)"))  # fmt: skip
        print()
        # a new epoch's start as a user's script sees it: a fresh process that only built the dataset, whose
        # workers are forked anew each epoch; with the kernels loaded at construction, and without
        starts = {k: [] for k in ("on", "off")}
        for _ in range(args.repeat):
            for kernels in starts:
                starts[kernels].append(epoch_start(scratch / "store", kernels, args.batch_size, 3))
        start_rows = []
        for kernels, label in (("on", "loaded when the dataset is built (OccDataset._load_kernels)"),
                               ("off", "loaded by each worker on its first samples")):  # fmt: skip
            runs = starts[kernels]
            first = statistics.median(x for r in runs for x in r["first"])
            epoch = statistics.median(x for r in runs for x in r["epoch"])
            built = statistics.median(r["built"] for r in runs)
            start_rows.append([label, f"{built:.2f}", f"{first:.2f}", f"{epoch:.2f}", f"{len(ours) / epoch:.1f}"])
        print(table(["kernels", "building the dataset, s", "an epoch's first batch, s", "an epoch, s",
                     "samples/s over the epoch"], start_rows,
                    f"A new epoch at 2 workers forked anew (persistent_workers=False), {len(ours)} samples, batch "
                    f"{args.batch_size}: medians of {args.repeat} fresh processes x 3 epochs"))  # fmt: skip
        print()
        stages = stage_times(ours, args.batch_size)
        stages.append(("ours[i] as drawn (flip and crop each p = 0.5), median", getitem_time(ours)))
        print(table(["stage", "ms"], [[k, f"{v:.2f}"] for k, v in stages],
                    f"One OccDataset sample, stage by stage (median over {len(ours)} samples, one process, flip and "
                    "crop forced)"))  # fmt: skip
        print(f"\nload average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    finally:
        if args.keep:
            print(f"kept {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
