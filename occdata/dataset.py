"""``OccDataset``: a PyTorch dataset over a store, with exact augmentations.

Training code touches only this module: ``OccDataset(root, split="train", transforms=...)``. A sample takes
one path: the store's frame read into typed leaves (:mod:`occdata.sample_reader`), the transforms
(:mod:`occdata.transforms`, geometry only), the labels made once from the final leaves
(:mod:`occdata.labels.stage`), named numpy arrays, torch tensors, and ``collate``.
"""

from __future__ import annotations

import inspect
import os
import sys
from collections.abc import Callable, Iterator, Sequence

import cv2
import numpy as np
import torch

from occdata.classes import DATASET_CLASSES, DEFAULT_CLASSES, check_classes
from occdata.errors import StoreError
from occdata.geometry import boxes_to_kitti, wrap_angle
from occdata.labels.config import LabelConfig
from occdata.labels.stage import CARRIED_LABELS, LABELS, POINT_LABELS, made_from, sample_labels, stored_labels
from occdata.sample import (
    Camera,
    DenseDepth,
    IgnoreRegions,
    Image,
    LidarPose,
    Objects,
    Points,
    StoredLabels,
    find_leaf,
    sample_camera,
)
from occdata.sample_reader import OBJECT_KEYS, read_sample
from occdata.shared_batches import BatchMemory
from occdata.store import Store
from occdata.transforms.functional import flip

ALL_FIELDS = (
    "image",
    "objects",
    "depth_index",
    "depth_map",
    "depth_dense",
    "frustum_occupancy",
    "voxel_occupancy",
    "voxel_occupancy_packed",
    "image_valid",
    "valid_cells",
    "points",
    "P2",
    "boxes_kitti",
)
"""What a sample can hold. ``objects`` covers boxes_3d, boxes_2d, labels, difficulty and the ignore regions;
``voxel_occupancy_packed`` is the voxel grid at 2 bits a voxel (a quarter of ``voxel_occupancy``'s bytes),
expanded on the training device by :func:`occdata.labels.packing.unpack_voxel_occupancy`; ``image_valid`` /
``valid_cells`` say where the image shows the source image (not padding); ``depth_map`` is the sparse LiDAR
depth of each pixel (metres, 0 where no point), made after the transforms like the depth index, and
``depth_dense`` its classical completion (:mod:`occdata.labels.depth_completion`), or, from a label set made
with ``--depth-dense``, the stored completion of the frame carried by the transforms; ``points`` adds the LiDAR
points (sample frame) and their origins; ``P2`` and ``boxes_kitti`` are KITTI's projection matrix and
boxes (bottom centre, h, w, l, ry) of the final sample (:func:`kitti_fields`; asking for ``boxes_kitti``
reads the objects). Calibration is always there."""

DEFAULT_FIELDS = ("image", "objects", "depth_index", "voxel_occupancy_packed")
"""The fields loaded unless ``fields=`` says otherwise: the labels as compact as their information until the
device. Frustum occupancy is left out: it is a pure function of the depth-index map, 80x its size; make it
where training runs with :func:`occdata.labels.frustum_torch.frustum_occupancy_batch` (any device), or ask for
the field; likewise the voxel grid from its packed form (:func:`occdata.labels.packing.unpack_voxel_occupancy`),
or ask for ``voxel_occupancy``."""


class OccDataset(torch.utils.data.Dataset):
    """Samples of one split of a store.

    Parameters
    ----------
    root : path of a store written by ``occdata convert``.
    split : "train", "val", "trainval" (KITTI: every training frame), "test", or any split the store holds.
    transforms : a callable ``(sample, rng) -> sample`` on typed samples (:mod:`occdata.sample`: a dict of
        leaves, Image, Camera, LidarPose, Objects, IgnoreRegions, Points, and the StoredLabels no transform
        touches), e.g. ``occdata.transforms.Compose`` (``rng`` a :class:`numpy.random.Generator` to draw every
        random parameter from). A one-argument callable ``(sample) -> sample`` (torchvision's habit) is
        accepted too; it draws from its own randomness, so :class:`EpochSampler` cannot make it reproducible.
        Transforms move geometry only; the labels are made after them, from the final camera and points
        (:mod:`occdata.labels.stage`).
    classes : class names kept as objects; ``labels`` index into this tuple. Default: the dataset's three
        (KITTI Car, Pedestrian, Cyclist; Waymo Vehicle, Pedestrian, Cyclist). A name the store's dataset does
        not have is an error listing the known ones. DontCare regions are returned apart
        (``ignore_boxes_2d``); objects of other classes are left out.
    label_set : which label set of the store (default: the store's default).
    fields : what to load (see ``ALL_FIELDS``; default ``DEFAULT_FIELDS``); a loader that does not ask for
        frustum occupancy does not pay for it.
    seed : augmentation seed.
    cameras : the cameras whose samples are served (a Waymo store converted with ``--cameras``), e.g.
        ``("FRONT",)``; default every sample. A camera the store does not hold is an error naming those it has.
    recompute_voxels : make a flipped sample's voxel grid again from the mirrored points even where reversing
        the stored grid is exact (a y-symmetric grid); see :func:`occdata.labels.stage.make_labels`.

    Augmentations are new in every epoch under any sampler. ``dataset[i]`` (a plain index: ``shuffle=True``,
    ``RandomSampler``, ``DistributedSampler``) draws from a generator of this process seeded from
    ``(seed, torch.initial_seed(), epoch, rank)``: the DataLoader gives each worker a new
    ``torch.initial_seed()`` every epoch, and a persistent worker's generator keeps advancing, so draws
    never repeat; a run is reproducible after ``torch.manual_seed`` with a fixed worker layout.
    ``dataset[(e, i)]`` (what :class:`EpochSampler` yields) draws from ``default_rng([seed, e, idx])``, idx
    being the frame's row in the store (``sample["index"]``): the same seed and epoch give the same samples
    in any worker layout and on any number of GPUs, and a frame the same augmentation in every split that
    holds it. ``load_numpy(i, epoch=e)`` is the same.

    A sample (``dataset[i]``) is a dict of torch tensors (README, 'Training with it', lists every key):
    ``image`` uint8 (3, H, W) RGB, ``K`` float32 (3, 3), ``lidar_to_frame`` and ``cam_to_frame`` float32
    (4, 4), ``image_size`` int64 (2,) (H, W); per object: ``boxes_3d`` float32 (M, 7) sample frame
    (x, y, z, l, w, h, yaw), ``boxes_2d`` float32 (M, 4), ``labels`` int64 (M,), ``difficulty`` int8 (M,)
    (KITTI 0/1/2 easy/moderate/hard, -1 none; Waymo 1/2 LEVEL_1/LEVEL_2), ``truncation``, ``alpha``,
    ``rotation_y`` float32 (M,), ``occlusion`` int8 (M,), ``num_points`` int32 (M,) and, after a crop,
    ``visible_fraction`` float32 (M,); ``ignore_boxes_2d`` float32 (G, 4); ``depth_index`` int16 (Hf, Wf),
    ``voxel_occupancy_packed`` uint8 (ceil(X Y Z / 4),), ``depth_map`` and ``depth_dense`` float32 (H, W)
    metres (0: no value), ``frustum_occupancy`` int8 (D, Hf, Wf), ``voxel_occupancy`` int8 (X, Y, Z),
    ``image_valid`` bool (H, W),
    ``valid_cells`` bool (Hf, Wf), ``P2`` float32 (3, 4) and per object ``boxes_kitti`` float32 (M, 7) (x, y, z
    bottom centre, h, w, l, ry: KITTI's boxes of the final sample, :func:`kitti_fields`) when asked for; and
    ``frame_id`` (str, the dataset's own id), ``index`` (int, row in the store).

    Every process that opens the store (this one, each DataLoader worker) keeps the memory it frees for its next
    samples (:func:`keep_freed_memory`: glibc's thresholds raised; ``OCCDATA_KEEP_FREED_MEMORY=0`` leaves them).
    Building the dataset makes its first frame's labels once, so that the workers a DataLoader forks start with the
    compiled kernels loaded (:meth:`_load_kernels`).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = "train",
        transforms: Callable | None = None,
        classes: Sequence[str] | None = None,
        label_set: str | None = None,
        fields: Sequence[str] = DEFAULT_FIELDS,
        seed: int = 0,
        cameras: Sequence[str] | None = None,
        recompute_voxels: bool = False,
    ):
        self.root = os.fspath(root)
        unknown = set(fields) - set(ALL_FIELDS)
        if unknown:
            raise ValueError(f"unknown fields {sorted(unknown)}; choose from {', '.join(ALL_FIELDS)}")
        self.fields = tuple(fields)
        self.transforms = _two_argument_transform(transforms)
        self.seed = int(seed)
        self.recompute_voxels = bool(recompute_voxels)
        self.epoch = 0
        self._stream: np.random.Generator | None = None
        self._stream_key: tuple | None = None
        store = Store(self.root)
        if classes is None:
            classes = DEFAULT_CLASSES.get(store.dataset, DEFAULT_CLASSES["kitti"])
        self.classes = check_classes(classes, store_classes(store), self.root)
        self.split = split
        self._indices = store.frame_indices(split)
        self.cameras = None if cameras is None else tuple(cameras)
        if self.cameras is not None:
            self._indices = self._indices[store.camera_rows(self.cameras)[self._indices]]
        if len(self._indices) == 0:
            raise ValueError(f"{self.root}: the store holds no frame of split {split!r}")
        self.label_set = label_set or store.default_label_set
        if self.label_set not in store.label_sets:
            raise ValueError(f"{self.root}: no label set {self.label_set!r}; the store has {sorted(store.label_sets)}")
        self.label_config: LabelConfig = store.label_sets[self.label_set]
        self._store: Store | None = store
        self._pid = os.getpid()
        keep_freed_memory()
        self._load_kernels()

    def _load_kernels(self) -> None:
        """Make the first sample's labels here once, as stored and flipped, so that this process holds the
        compiled label and point kernels before a DataLoader forks its workers.

        numba loads each kernel from its cache on its first call in a process. A forked worker inherits what its
        parent has loaded; otherwise every worker of every epoch (``persistent_workers=False``, the DataLoader's
        default) loads them on its first samples (the cost: benchmarks/README.md, "loader.py"). Only code is
        loaded: no image is read and no augmentation drawn (the samples stay those of the seed), and a frame that
        cannot be read or labelled raises when it is drawn, naming what is wrong, as it always did.
        """
        transformed = self.transforms is not None
        labels, stored, points = self._label_reads(transformed)
        try:
            sample = read_sample(self.store, int(self._indices[0]), self.label_set, image=False, points=points,
                                 stored=stored)  # fmt: skip
            samples = [sample]
            if transformed:  # a moved camera: the image labels made from the points, the grid mirrored
                width = sample["camera"].image_size[1]
                samples.append({key: flip(leaf, width) for key, leaf in sample.items()})
            for leaves in samples:
                sample_labels(leaves, labels, self.label_config, self.recompute_voxels)
        except (StoreError, ValueError):
            pass

    # --- store access, reopened lazily after a fork (DataLoader workers) ---------------------------------

    @property
    def store(self) -> Store:
        if self._store is None or self._pid != os.getpid():
            self._store = Store(self.root)
            self._pid = os.getpid()
            keep_freed_memory()
        return self._store

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_store"] = None  # workers open their own handles
        state["_stream"] = state["_stream_key"] = None  # and draw their own augmentations
        return state

    def __len__(self) -> int:
        return len(self._indices)

    @property
    def indices(self) -> np.ndarray:
        """(len,) int64: the store row of each sample (``dataset[i]`` is store frame ``indices[i]``)."""
        return self._indices.copy()

    def set_epoch(self, epoch: int) -> None:
        """Mix ``epoch`` into this process's augmentation generator (plain indices; see the class docstring).

        Not needed for new augmentations (they are new each epoch without it), and not seen by persistent
        workers, whose generators advance anyway; Accelerate calls it. For exact reproducibility by epoch use
        :class:`EpochSampler`, whose indices carry the epoch.
        """
        self.epoch = int(epoch)

    def augmentation_rng(self, idx: int, epoch: int | None = None) -> np.random.Generator:
        """The generator the transforms of store frame ``idx`` draw from (see the class docstring)."""
        if epoch is not None:
            return np.random.default_rng([self.seed, int(epoch), int(idx)])
        rank = torch.distributed.get_rank() if _distributed() else 0
        key = (os.getpid(), torch.initial_seed(), self.epoch, rank)
        if self._stream is None or self._stream_key != key:
            # the pid only tells a forked copy to start its own stream; the seed is what reproduces a run
            self._stream = np.random.default_rng([self.seed, *key[1:]])
            self._stream_key = key
        return self._stream

    # --- assembling a sample --------------------------------------------------------------------------

    def load_numpy(self, i: int, epoch: int | None = None) -> dict:
        """Sample i as numpy arrays, after the transforms (what ``__getitem__`` converts to tensors).

        ``epoch`` given: the augmentation of that epoch, reproducibly (as ``dataset[(epoch, i)]``); None: a
        new draw from this process's generator (as ``dataset[i]``). The one path: the store's frame read into
        typed leaves (:func:`read_sample`), the transforms, the labels made once from the final leaves
        (:func:`occdata.labels.stage.make_labels`), the leaves and labels as named arrays (:func:`sample_fields`).
        """
        idx = int(self._indices[i])
        transformed = self.transforms is not None
        labels, stored, points = self._label_reads(transformed)
        sample = read_sample(
            self.store,
            idx,
            self.label_set,
            image="image" in self.fields,
            classes=self.classes if "objects" in self.fields or "boxes_kitti" in self.fields else None,
            points=points,
            stored=stored,
        )
        if transformed:
            sample = self.transforms(sample, self.augmentation_rng(idx, epoch))
        made = sample_labels(sample, labels, self.label_config, self.recompute_voxels)
        return sample_fields(sample, made, self.fields)

    def _label_reads(self, transformed: bool) -> tuple[list[str], tuple[str, ...], bool]:
        """(the labels among the fields, the stored labels they are made from, whether the points are read).

        The points are read when asked for, for a label made from them, or when a transform may move the camera or
        the pose away from the stored labels' (the label stage then makes those labels again from the points).
        """
        labels = [f for f in self.fields if f in LABELS]
        stored = made_from(labels, stored_labels(self.label_config))
        remade = [s for s in stored if s not in CARRIED_LABELS]
        points = (
            "points" in self.fields
            or any(f in POINT_LABELS and f not in stored for f in labels)
            or (transformed and bool(remade))
        )
        return labels, stored, points

    def __getitem__(self, item) -> dict:
        epoch, i = item if isinstance(item, tuple) else (None, item)
        return to_tensors(self.load_numpy(int(i), epoch))

    @staticmethod
    def collate(samples: list[dict]) -> dict:
        """Batch samples with different object counts: per-object fields are padded and counted.

        Per-object tensors (boxes_3d, boxes_2d, boxes_kitti, labels, difficulty, ...) become (B, M_max, ...)
        padded with 0 (labels with -1), with ``num_objects`` (B,) int64 and ``object_mask`` (B, M_max) bool;
        ``ignore_boxes_2d`` likewise with ``num_ignore``. Images must share a size (use Resize or
        RandomCropScale, which warp to ``out_size``). ``frame_id`` and ``index`` become lists.
        """
        return collate(samples)


_GLIBC_MALLOC_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_")
_KEPT_IN: int | None = None  # the process whose allocator keep_freed_memory() has set


def keep_freed_memory() -> str:
    """Make this process keep the memory it frees for its next samples; returns what was done, in words.

    Each sample allocates and frees some MB (decoded arrays, a warped image, the labels). Under glibc's default
    thresholds the freed top of the heap goes back to the system and every new sample faults its pages in
    again, which costs a process that draws samples itself (``num_workers=0``, a loop over ``dataset[i]``) a
    third of its CPU time (benchmarks/README.md, "loader.py"). Set here: glibc's mmap threshold at 32 MiB (the
    most its own dynamic threshold reaches) and its trim threshold at 128 MiB, so up to 128 MiB that is free
    stays mapped.

    ``OccDataset`` calls it in every process that opens the store (at construction, and in each DataLoader
    worker). It leaves the allocator alone where the user has chosen: ``OCCDATA_KEEP_FREED_MEMORY=0``, glibc's
    own ``MALLOC_*_`` variables or a ``glibc.malloc`` tunable in ``GLIBC_TUNABLES``, or another allocator
    than glibc's (its ``mallopt`` would mean something else).
    """
    global _KEPT_IN
    if _KEPT_IN == os.getpid():
        return "freed memory kept (glibc mmap threshold 32 MiB, trim threshold 128 MiB)"
    if os.environ.get("OCCDATA_KEEP_FREED_MEMORY", "1").strip().lower() in ("0", "false", "no", "off"):
        return "the allocator as it was (OCCDATA_KEEP_FREED_MEMORY=0)"
    chosen = [v for v in _GLIBC_MALLOC_VARIABLES if v in os.environ]
    if chosen or "glibc.malloc" in os.environ.get("GLIBC_TUNABLES", ""):
        return f"the allocator as the environment sets it ({', '.join(chosen) or 'GLIBC_TUNABLES'})"
    import ctypes

    try:
        libc = ctypes.CDLL(None)  # the process's own symbols: the C library it runs with
        libc.gnu_get_libc_version  # noqa: B018 - glibc only
    except (OSError, AttributeError, TypeError):
        return "the allocator's defaults (not glibc)"
    m_trim_threshold, m_mmap_threshold = -1, -3
    if not (libc.mallopt(m_mmap_threshold, 32 << 20) and libc.mallopt(m_trim_threshold, 128 << 20)):
        return "glibc's default thresholds (mallopt refused)"
    _KEPT_IN = os.getpid()
    return "freed memory kept (glibc mmap threshold 32 MiB, trim threshold 128 MiB)"


def store_classes(store: Store) -> tuple[str, ...]:
    """The object classes a store can hold: its dataset's (occdata.classes), then any other it holds."""
    known = list(DATASET_CLASSES.get(store.dataset, ()))
    if len(store):
        held = np.unique(np.asarray(store.column("class_name", table="objects")).astype(str)).tolist()
        known += [c for c in held if c not in known and c != "DontCare"]
    return tuple(known)


def _distributed() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


def _two_argument_transform(transform: Callable | None) -> Callable | None:
    """``transform`` as a ``(sample, rng)`` callable; a one-argument one is wrapped; anything else refused."""
    if transform is None:
        return None
    if not callable(transform):
        raise TypeError(f"transforms must be callable as transform(sample, rng), got {type(transform).__name__}")
    try:
        signature = inspect.signature(transform)
    except (TypeError, ValueError):  # a builtin without a signature: call it as the dataset does
        return transform
    for args in ((None, None), (None,)):
        try:
            signature.bind(*args)
        except TypeError:
            continue
        return transform if len(args) == 2 else _OneArgument(transform)
    raise TypeError(
        f"the dataset calls its transforms as transform(sample, rng) (sample: a dict of numpy arrays, rng: a "
        f"numpy.random.Generator) or transform(sample); {transform!r} takes neither {signature}"
    )


class _OneArgument:
    """A one-argument transform called as ``(sample, rng)`` (picklable, for DataLoader workers)."""

    def __init__(self, transform: Callable):
        self.transform = transform

    def __call__(self, sample: dict, rng: np.random.Generator) -> dict:
        return self.transform(sample)

    def __repr__(self) -> str:
        return repr(self.transform)


def sample_fields(sample: dict, labels: dict[str, np.ndarray], fields: Sequence[str]) -> dict:
    """A typed sample and its labels as the named numpy arrays of ``load_numpy`` (the class docstring's keys).

    Every leaf type of :mod:`occdata.sample` has its names here; a leaf of another type, or metadata, keeps
    its key. The stored labels and a stored dense depth map are not fields (the label stage has used them);
    points, ``P2`` and ``boxes_kitti`` (:func:`kitti_fields`, from the final camera and objects) only if asked
    for.
    """
    out: dict = {}
    for key, leaf in sample.items():
        if isinstance(leaf, Camera):
            out.update(K=leaf.K, cam_to_frame=leaf.cam_to_frame, image_size=leaf.image_size)
        elif isinstance(leaf, LidarPose):
            out["lidar_to_frame"] = leaf.lidar_to_frame
        elif isinstance(leaf, Image):
            out["image"] = leaf.pixels
        elif isinstance(leaf, Objects):
            out.update(leaf.columns)
        elif isinstance(leaf, IgnoreRegions):
            out["ignore_boxes_2d"] = leaf.boxes_2d
        elif isinstance(leaf, Points):
            if "points" in fields:
                out.update(points=leaf.xyz, point_origins=leaf.point_origins)
        elif not isinstance(leaf, (StoredLabels, DenseDepth)):  # used by the label stage, not a field
            out[key] = leaf
    out.update(kitti_fields(sample, fields))
    out.update(labels)
    return out


def kitti_fields(sample: dict, fields: Sequence[str]) -> dict[str, np.ndarray]:
    """KITTI's projection matrix and boxes of a typed sample, those of ``fields`` ("P2", "boxes_kitti").

    Both are pure functions of the sample's final :class:`~occdata.sample.Camera` and
    :class:`~occdata.sample.Objects`, so they are moved exactly with the rest by any flip, crop or resize, and
    they are what ``occdata export kitti`` writes (calib's P2, label_2's boxes) for the frame as stored.

    Returns
    -------
    P2 : (3, 4) float64
        ``[K' | 0]``, K' the sample's final K: it projects points of the image camera (OpenCV axes, KITTI's
        camera axes) to the image's pixels, and ``P2[:, :3]`` is the intrinsics a head decodes with. A KITTI
        store's original ``P2 = K [I | t]`` projects points of the rectified reference camera (t: the reference
        camera to camera 2, ``t = K^-1 P2[:, 3]``); a sample's has no translation, because its boxes are given
        in the image camera's own centre: that stays exact after a flip, which mirrors the scene about the image
        camera's vertical plane (the reference camera's offset would be mirrored to the other side). Without
        transforms ``boxes_kitti[:, :3]`` is label_2's location + t.
    boxes_kitti : (M, 7) float64
        x, y, z of each box's bottom centre in the image camera (m), then h, w, l (m) and ry (rad, yaw about the
        camera's y axis, in [-pi, pi)): :func:`occdata.geometry.boxes_to_kitti` of the final ``boxes_3d`` with
        ``cam_to_frame``. A KITTI box stands along its camera's y axis. For KITTI that is the sample frame's
        up, and the corners (:func:`occdata.geometry.kitti_corners_rect`) projected with P2 are those of
        ``boxes_3d``. A Waymo camera pitches against the vehicle's up (0.04 to 1.4 degrees on the five cameras
        of the real frame): the KITTI box has the same centre and size, its corners are turned by that pitch
        (at most the corner's distance from the centre times the angle: 5 mm on a car at 0.1 degree). A P2 that
        turned the boxes upright would not be a pinhole matrix, and a head back-projecting with its intrinsics
        would miss by the pitch at every depth.
    """
    out: dict[str, np.ndarray] = {}
    if "P2" not in fields and "boxes_kitti" not in fields:
        return out
    camera = sample_camera(sample)
    if "P2" in fields:
        out["P2"] = np.concatenate([np.asarray(camera.K, dtype=np.float64), np.zeros((3, 1))], axis=1)
    if "boxes_kitti" in fields:
        objects = find_leaf(sample, Objects)
        if objects is None or "boxes_3d" not in objects.columns:
            raise ValueError("boxes_kitti are made from the sample's objects (boxes_3d), and this sample has none")
        location, hwl, ry = boxes_to_kitti(objects.columns["boxes_3d"], camera.cam_to_frame)
        out["boxes_kitti"] = np.concatenate([location, hwl, wrap_angle(ry)[:, None]], axis=1)
    return out


_FLOAT32 = (
    "K",
    "cam_to_frame",
    "lidar_to_frame",
    "P2",
    "boxes_3d",
    "boxes_2d",
    "boxes_kitti",
    "ignore_boxes_2d",
    "alpha",
    "rotation_y",
    "truncation",
    "visible_fraction",
    "points",
    "point_origins",
)


def to_tensors(sample: dict) -> dict:
    """numpy sample -> dict of tensors (image to (3, H, W)); non-array leaves pass through."""
    out: dict = {}
    for key, value in sample.items():
        if key == "image":
            out[key] = torch.from_numpy(channels_first(value))
        elif key == "image_size":
            out[key] = torch.tensor(tuple(value), dtype=torch.int64)
        elif isinstance(value, np.ndarray):
            arr = value.astype(np.float32) if key in _FLOAT32 else value
            out[key] = torch.from_numpy(np.ascontiguousarray(arr))
        else:
            out[key] = value
    return out


def channels_first(image: np.ndarray) -> np.ndarray:
    """(H, W, C) -> (C, H, W), C-contiguous: for 8-bit colour, each channel written by ``cv2.split`` straight into
    its plane (2.5x faster than numpy's transposing copy, the same bytes); else numpy's copy."""
    if image.dtype == np.uint8 and image.ndim == 3 and 1 < image.shape[2] <= 4 and image.size:
        out = np.empty((image.shape[2], *image.shape[:2]), dtype=np.uint8)
        planes = cv2.split(np.ascontiguousarray(image), list(out))
        if all(np.shares_memory(p, q) for p, q in zip(planes, out, strict=True)):  # written in place, as documented
            return out
    return np.ascontiguousarray(image.transpose(2, 0, 1))


def collate(samples: list[dict]) -> dict:
    """See :meth:`OccDataset.collate`."""
    if not samples:
        raise ValueError("cannot collate an empty batch")
    batch: dict = {}  # in the order of the samples' keys, each count right after its first per-object field
    plan: dict[str, tuple[tuple[int, ...], torch.dtype]] = {}  # tensors made here: shape and dtype
    counts: dict[str, list[int]] = {}
    for key in samples[0].keys():
        values = [s[key] for s in samples]
        if key in OBJECT_KEYS or key == "ignore_boxes_2d":
            dtype = _common_dtype(key, values)
            plan[key] = ((len(values), max(len(v) for v in values), *values[0].shape[1:]), dtype)
            batch[key] = None
            count_key = "num_ignore" if key == "ignore_boxes_2d" else "num_objects"
            if count_key not in counts:
                counts[count_key] = [len(v) for v in values]
                plan[count_key] = ((len(values),), torch.int64)
                batch[count_key] = None
        elif key in ("points", "point_origins"):
            batch[key] = values  # ragged: a list of tensors
        elif isinstance(values[0], torch.Tensor):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) > 1:
                raise ValueError(
                    f"cannot batch {key!r} of different shapes {sorted(shapes)}: add a Resize or "
                    "RandomCropScale transform so that every image has the same size"
                )
            dtype = _common_dtype(key, values)
            if dtype is None:  # mixed dtypes, or one numpy cannot hold: torch's own promotion
                batch[key] = torch.stack(values)
            else:
                plan[key] = ((len(values), *values[0].shape), dtype)
                batch[key] = None
        else:
            batch[key] = values
    if "num_objects" in counts:
        plan["object_mask"] = ((len(samples), max(counts["num_objects"])), torch.bool)
        batch["object_mask"] = None
    memory = BatchMemory(plan)
    for key, dest in memory.tensors.items():
        if key in counts:
            dest.copy_(torch.tensor(counts[key], dtype=torch.int64))
        elif key == "object_mask":
            torch.lt(torch.arange(dest.shape[1])[None, :], torch.tensor(counts["num_objects"])[:, None], out=dest)
        elif key in OBJECT_KEYS or key == "ignore_boxes_2d":
            dest.fill_(-1 if key == "labels" else 0)
            for b, v in enumerate(s[key] for s in samples):
                dest[b, : len(v)] = v
        else:
            # one single-threaded copy through numpy: torch.stack splits large copies over its intra-op
            # threads, slower in a loader that already keeps every core busy (benchmarks/README.md, loader.py)
            np.stack([s[key].numpy() for s in samples], out=dest.numpy(), casting="no")
        batch[key] = dest
    return memory.sent(batch)


def _common_dtype(key: str, values: list) -> torch.dtype | None:
    """The dtype of the batched tensor: per-object fields, the samples' dtypes promoted (torch's rule);
    stacked fields, the dtype they share if the numpy copy can take it, else None (torch.stack then)."""
    dtypes = [v.dtype for v in values]
    if key in OBJECT_KEYS or key == "ignore_boxes_2d":
        out = dtypes[0]
        for d in dtypes[1:]:
            out = torch.promote_types(out, d)
        return out
    numpy_ok = all(v.device.type == "cpu" and not v.requires_grad for v in values) and dtypes[0] not in (
        torch.bfloat16,
        torch.complex32,
    )
    return dtypes[0] if numpy_ok and len(set(dtypes)) == 1 else None


class EpochSampler(torch.utils.data.DistributedSampler):
    """Yields ``(epoch, index)``: augmentations reproducible by seed and epoch, on one GPU or several.

    Call ``set_epoch(e)`` before each epoch (as with DistributedSampler; Lightning and Accelerate do it by
    themselves). The dataset draws sample i of epoch e from ``default_rng([dataset seed, e, frame row])``,
    whatever the worker layout or the number of processes, persistent workers included.

    The semantics of :class:`torch.utils.data.DistributedSampler`, of which this is a subclass (so that
    Lightning and others keep it instead of putting a sampler of their own in its place): the permutation of
    epoch e (``default_rng([seed, e])``, the same on every rank; ``range(n)`` without ``shuffle``) is padded
    by repeating its first indices to a multiple of ``num_replicas`` (or cut to one, with ``drop_last``), and
    rank r takes every ``num_replicas``-th index from position r: the ranks' shards are disjoint (but for the
    padding) and together make the epoch.

    **The epoch is sharded once, whoever shards it.** Left unset, ``num_replicas`` and ``rank`` are read from
    ``torch.distributed`` when the epoch is drawn (not when the sampler is made, which under Lightning comes
    before the process group), and a loader prepared by Hugging Face Accelerate, which shards the batches
    itself (``BatchSamplerShard``, or dispatched batches), gets the whole epoch on every rank for Accelerate
    to shard. Given explicitly with more than one replica under such a loader, they would shard the epoch a
    second time (each of N ranks seeing 1/N^2 of it): that is refused with an error.

    Parameters
    ----------
    dataset : OccDataset (any sized dataset that takes ``(epoch, index)`` items).
    shuffle : draw a new order each epoch.
    seed : the order's seed (the augmentations' is the dataset's).
    num_replicas, rank : world size and this process's rank; default: as above.
    drop_last : cut the epoch to a multiple of ``num_replicas`` instead of padding it.
    """

    def __init__(
        self,
        dataset,
        shuffle: bool = True,
        seed: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        drop_last: bool = False,
    ):
        super().__init__(dataset, num_replicas=1, rank=0, shuffle=shuffle, seed=seed, drop_last=drop_last)
        if (num_replicas is None) != (rank is None):
            raise ValueError(
                "EpochSampler: give both num_replicas and rank, or neither (then both are read from torch.distributed)"
            )
        if num_replicas is not None and not 0 <= rank < num_replicas:
            raise ValueError(f"EpochSampler: rank {rank} is not in [0, num_replicas={num_replicas})")
        self._given = None if num_replicas is None else (int(num_replicas), int(rank))

    # DistributedSampler's attributes, as properties: they depend on who iterates, decided at that moment
    @property
    def num_replicas(self) -> int:
        return self._shard()[0]

    @num_replicas.setter
    def num_replicas(self, value: int) -> None:  # DistributedSampler.__init__ sets it; the shard is decided later
        pass

    @property
    def rank(self) -> int:
        return self._shard()[1]

    @rank.setter
    def rank(self, value: int) -> None:
        pass

    @property
    def num_samples(self) -> int:
        return self._shard_length(self.num_replicas)

    @num_samples.setter
    def num_samples(self, value: int) -> None:
        pass

    @property
    def total_size(self) -> int:
        return self.num_samples * self.num_replicas

    @total_size.setter
    def total_size(self, value: int) -> None:
        pass

    def _shard_length(self, replicas: int) -> int:
        """Indices a rank draws of an epoch shared by ``replicas``: cut (``drop_last``) or padded to a multiple."""
        n = len(self.dataset)
        return n // replicas if self.drop_last else -(-n // replicas)

    def _shard(self) -> tuple[int, int]:
        """(num_replicas, rank) for the epoch being drawn now."""
        given = getattr(self, "_given", None)
        if _driven_by_accelerate():
            if given is not None and given[0] > 1:
                raise RuntimeError(
                    f"EpochSampler(num_replicas={given[0]}, rank={given[1]}) shards the epoch by rank, and this "
                    "loader was prepared by Accelerate, which shards its batches again: each rank would see "
                    f"1/{given[0] ** 2} of the epoch. Leave num_replicas and rank unset (EpochSampler then gives "
                    "Accelerate the whole epoch to shard)."
                )
            return 1, 0
        if given is not None:
            return given
        if _distributed():
            return torch.distributed.get_world_size(), torch.distributed.get_rank()
        return 1, 0

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[tuple[int, int]]:
        replicas, rank = self._shard()  # decided here, in the caller's frame, not lazily in the generator
        return self._draw(replicas, rank)

    def _draw(self, replicas: int, rank: int) -> Iterator[tuple[int, int]]:
        n = len(self.dataset)
        total = self._shard_length(replicas) * replicas
        order = np.random.default_rng([self.seed, self.epoch]).permutation(n) if self.shuffle else np.arange(n)
        if self.drop_last:
            order = order[:total]
        elif total > n:
            order = np.concatenate([order, np.resize(order, total - n)])
        for i in order[rank:total:replicas]:
            yield (self.epoch, int(i))


_ACCELERATE_LOADER_MODULE = "accelerate.data_loader"


def _driven_by_accelerate() -> bool:
    """True when a loader that Accelerate prepared is asking: one of the calling frames is in
    ``accelerate.data_loader`` (its BatchSamplerShard, DataLoaderShard or DataLoaderDispatcher). Such a loader
    shards (or dispatches) the batches itself, so the sampler must give it the whole epoch."""
    if _ACCELERATE_LOADER_MODULE not in sys.modules:
        return False
    frame = inspect.currentframe()
    for _ in range(32):  # a few frames up: BatchSampler.__iter__ / __len__, then Accelerate's wrapper
        if frame is None:
            return False
        if frame.f_globals.get("__name__") == _ACCELERATE_LOADER_MODULE:
            return True
        frame = frame.f_back
    return False
