"""``occdata convert waymo``: a Waymo Open Dataset root (v1 TFRecords or v2 Parquet) -> a store.

Segments are independent: ONE PART PER SEGMENT, named ``<split>-<segment>`` (e.g.
``train-10023947602400723454_1120_000_1140_000``). The conversion is the one conversion
(:func:`occdata.pipeline.convert.convert`) of a :class:`WaymoSource`: a segment is one task, in this process, in
a worker process (``workers``) or as a dask.distributed task (``dask``); it reads the segment, makes its records and
stages its part frame by frame in the store (:class:`occdata.store.parts.PartBuilder`: the part is checked
against the schema where it is made, and a worker holds one decoded frame, not the segment), and returns a
small :class:`~occdata.pipeline.loop.PartResult`. The process holding the store's :class:`StoreWriter`
publishes the part (checked, then one atomic rename; the staging folder is on the store's file system, so a
task on another machine that shares it writes its bytes there directly: no frame travels back through dask),
and one final :meth:`StoreWriter.commit` writes the tables and the manifest. A part published is never
redone: an interrupted conversion resumes at the first unpublished segment. Staged parts nobody published
are removed at the end of the run, or by the next writer after a crash.

Frames kept: every ``sample_interval``-th frame of a training segment (frame index % N == 0; ``one_third``
is N = 3; the index is the record order of a v1 file, the timestamp order of v2), every
``val_sample_interval``-th of validation and testing. Frames not kept are not decoded (v1: not even read).

Bad input: a segment whose file cannot be framed (truncated TFRecord, length CRC mismatch, unreadable
Parquet) is bad as a whole; a record with a data CRC mismatch, a record that is not a Frame, a frame without
the FRONT camera, range images whose shape disagrees with the calibration, an undecodable image are bad
frames. Without ``skip_bad`` the first one stops the conversion with an :class:`InputError` naming the file,
the segment and the record, before anything of that segment is published (parts of segments finished before
stay published, for a resumed run; nothing is committed). With ``skip_bad`` a bad frame is left out of its
part and a bad segment has no part; both are recorded in the manifest's ``skipped`` list (a bad segment is
retried by the next run).
"""

from __future__ import annotations

import math
import os
import re
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from occdata.errors import InputError, OccDataError
from occdata.formats.tfrecord import read_record, scan_records
from occdata.labels.config import LabelConfig
from occdata.pipeline.convert import Part, convert
from occdata.pipeline.loop import BadFrame, ConvertReport, source_kind
from occdata.pipeline.tasks import check_runner
from occdata.store import StoreWriter

from .layout import component_path, detect_format, list_segments, split_dirs, v1_files
from .model import Source, WaymoFrame
from .records import RecordOptions, SegmentContext, conversion_key, frame_record, sample_id, store_specs
from .v1 import frame_from_proto, parse_frame
from .v2_parquet import V2Segment

__all__ = [
    "SPLIT_FOLDERS",
    "ConvertReport",
    "SegmentTask",
    "WaymoSource",
    "convert_waymo",
    "plan_segments",
    "segment_name",
]

SPLIT_FOLDERS = {"training": "train", "validation": "val", "testing": "test"}
"""Waymo's split folders -> the store's split names."""


@dataclass(frozen=True)
class SegmentTask:
    """One segment to convert into one part.

    Attributes
    ----------
    split : the store's split ("train", "val", "test").
    fmt : "v1" or "v2".
    path : v1: the TFRecord file; v2: the split folder holding the component folders.
    segment : the segment's name (v1: from the file name; v2: the Parquet files' stem).
    part : the store part, ``<split>-<segment>``.
    interval : keep frames whose index % interval == 0.
    n_frames : frames in the segment, from the file's index (None if it could not be read: the task will
        report why).
    """

    split: str
    fmt: str
    path: str
    segment: str
    part: str
    interval: int
    n_frames: int | None

    @property
    def n_kept(self) -> int:
        """Frames this task converts (0 if unknown)."""
        return 0 if self.n_frames is None else math.ceil(self.n_frames / self.interval)


def segment_name(path: str | os.PathLike) -> str:
    """The segment name of a v1 file: ``segment-<name>_with_camera_labels.tfrecord`` -> ``<name>``."""
    stem = Path(path).name
    stem = stem[: -len(".tfrecord")] if stem.endswith(".tfrecord") else stem
    stem = stem[len("segment-") :] if stem.startswith("segment-") else stem
    return stem[: -len("_with_camera_labels")] if stem.endswith("_with_camera_labels") else stem


def part_name(split: str, segment: str) -> str:
    """``<split>-<segment>``, with any character a part name cannot hold replaced by '_'."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", f"{split}-{segment}")[:200]


def _count_frames(fmt: str, path: Path, segment: str) -> int | None:
    try:
        if fmt == "v1":
            return len(scan_records(path))
        return pq.ParquetFile(component_path(path, "vehicle_pose", segment)).metadata.num_rows
    except (InputError, OSError, ValueError):
        return None  # the task will report the file's problem


def plan_segments(
    waymo_root: str | os.PathLike,
    splits: Iterable[str] | None = None,
    sample_interval: int = 1,
    val_sample_interval: int = 1,
) -> list[SegmentTask]:
    """Every segment to convert, in store order (split, then segment name).

    Parameters
    ----------
    waymo_root : a folder holding ``training/``, ``validation/`` (and ``testing/``): v1 ``*.tfrecord`` files,
        or v2 ``{component}/{segment}.parquet`` folders.
    splits : store splits to convert ("train", "val", "test"); default every one found.
    sample_interval : keep every N-th frame of training segments.
    val_sample_interval : keep every N-th frame of validation and testing segments.

    Raises
    ------
    InputError
        The root is neither version, or holds no split folder of a known name, or a split asked for is
        missing.
    """
    root = Path(os.path.abspath(waymo_root))  # tasks may run elsewhere (dask): absolute paths
    fmt = detect_format(root)
    folders: dict[str, Path] = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        split = SPLIT_FOLDERS.get(d.name)
        if split is None:
            continue
        if (fmt == "v1" and any(d.glob("*.tfrecord"))) or (fmt == "v2" and d in split_dirs(root)):
            folders[split] = d
    if not folders:
        raise InputError(
            root,
            f"holds Waymo {fmt} data but no split folder: expected {', '.join(f'{k}/' for k in SPLIT_FOLDERS)} "
            f"holding {'segment-*.tfrecord files' if fmt == 'v1' else '{component}/{segment}.parquet files'}",
        )
    wanted = list(folders) if splits is None else list(splits)
    for s in wanted:
        if s not in SPLIT_FOLDERS.values():
            raise OccDataError(f"unknown Waymo split {s!r}; known: {', '.join(SPLIT_FOLDERS.values())}")
        if s not in folders:
            folder = next(k for k, v in SPLIT_FOLDERS.items() if v == s)
            raise InputError(root / folder, f"split {s!r} was asked for, but this folder is missing or empty")
    for n, what in ((sample_interval, "sample_interval"), (val_sample_interval, "val_sample_interval")):
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise OccDataError(f"{what} must be a positive integer, got {n!r}")
    tasks: list[SegmentTask] = []
    for split in ("train", "val", "test"):
        if split not in wanted:
            continue
        d = folders[split]
        interval = int(sample_interval if split == "train" else val_sample_interval)
        if fmt == "v1":
            items = [(segment_name(p), p) for p in v1_files(d)]
        else:
            items = [(seg, d) for seg in list_segments(d)]
        for seg, path in sorted(items):
            tasks.append(
                SegmentTask(
                    split,
                    fmt,
                    os.fspath(path),
                    seg,
                    part_name(split, seg),
                    interval,
                    _count_frames(fmt, Path(path), seg),
                )
            )
    names = [t.part for t in tasks]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(root, f"two segments map to the same part name(s) {dup[:3]}")
    return tasks


# ----------------------------------------------------------------------------------------------------------
# One segment


def _segment_frames(
    task: SegmentTask, returns: tuple[int, ...] = (0, 1)
) -> Iterator[tuple[int, Callable[[], WaymoFrame]]]:
    """(frame index, build) for the kept frames of a segment; ``build()`` reads and decodes one frame (v1:
    only the LiDAR ``returns`` asked for).

    Raises InputError while iterating if the segment's files cannot be indexed (the whole segment is bad);
    ``build()`` raises InputError for a bad frame.
    """
    if task.fmt == "v1":
        path = Path(task.path)
        spans = scan_records(path)  # framing and length CRCs of the whole file, before any frame
        for k, span in enumerate(spans):
            if k % task.interval:
                continue

            def build(span=span) -> WaymoFrame:
                source = Source(str(path), span.number)
                data = read_record(path, span)  # data CRC
                return frame_from_proto(parse_frame(data, source), source, camera_projections=False, returns=returns)

            yield k, build
        return
    seg = V2Segment(task.path, task.segment)
    keep = range(0, len(seg.timestamps), task.interval)
    for k, _ts, build in seg.frame_builders(camera_projections=False, indices=keep, returns=returns):
        yield k, build


def _error(task: SegmentTask, e: InputError, frame_index: int | None) -> tuple:
    """The bad file as ``(path, reason, line, unit)`` (:attr:`InputError.args_tuple`), the reason naming the
    segment, and the frame index where the path's record or row does not tell the frame."""
    where = f"segment {task.segment} ({task.split})"
    if e.line is None and frame_index is not None:
        where += f", frame index {frame_index}"
    return (e.path, f"{where}: {e.reason}", e.line, e.unit)


class _Decoded:
    """A frame decoded on first use, then shared by the samples of its cameras (a bad frame fails each)."""

    def __init__(self, build: Callable[[], WaymoFrame]):
        self.build, self.frame, self.error = build, None, None

    def __call__(self) -> WaymoFrame:
        if self.error is not None:
            raise self.error
        if self.frame is None:
            try:
                self.frame = self.build()
            except InputError as e:
                self.error = e
                raise
        return self.frame


class WaymoSample:
    """One camera's sample of a frame: made into its record (:func:`.records.frame_record`) from the frame
    decoded once for every camera."""

    def __init__(self, task, index, decoded, label_sets, context, source_file, conversion, camera):
        self.task, self.index, self.decoded, self.label_sets = task, index, decoded, label_sets
        self.context, self.source_file, self.conversion, self.camera = context, source_file, conversion, camera
        self.frame_id = ""  # known once the frame is decoded: a skip record names its sample when it can

    def record(self) -> dict:
        frame = self.decoded()
        self.frame_id = sample_id(frame, self.camera, self.context.options.cameras)
        return frame_record(
            frame, self.task.split, self.index, self.label_sets, self.context, self.source_file, self.conversion,
            self.camera,
        )  # fmt: skip

    def bad(self, error: InputError) -> BadFrame:
        # a skip record names its camera: a frame that cannot be decoded is skipped once per camera's sample
        err = _error(self.task, error, self.index)
        skipped = {
            "split": self.task.split,
            "segment": self.task.segment,
            "frame_index": int(self.index),
            "frame_id": self.frame_id,
            "camera": self.camera,
            "reason": str(InputError(*err)),
        }
        return BadFrame(err, skipped)


@dataclass(frozen=True)
class WaymoSource:
    """A Waymo root as :func:`occdata.pipeline.convert.convert` converts it: a part is a segment
    (:class:`SegmentTask`), a sample one camera of a kept frame.

    Attributes
    ----------
    root : the Waymo folder, resolved; ``given`` as the caller named it (for messages).
    fmt : "v1" or "v2".
    options : what the records hold (:class:`RecordOptions`).
    keys : split -> the conversion key its frames record (:func:`.records.conversion_key`).
    sample_interval : the kept frames' intervals, ``{"train": N, "val": M, "test": M}``.
    """

    root: str
    given: str
    fmt: str
    options: RecordOptions
    keys: Mapping[str, str]
    sample_interval: Mapping[str, int]
    dataset: str = "waymo"
    unit: str = "sample"
    ordered: bool = False

    @property
    def kind(self) -> str:
        return source_kind("waymo", {"format": self.fmt})

    def committed_options(self) -> dict:
        return {"options": (self.options.to_dict(), "the store was converted with {held}, not {asked} as asked now")}

    def check_reused(self, writer: StoreWriter, part: Part) -> None:
        _check_reused_part(writer, part.items, self.keys[part.items.split])

    def builder_options(self) -> dict:
        return {"specs": store_specs(self.options)}

    def samples(self, part: Part, label_sets: Mapping[str, LabelConfig]) -> Iterator[WaymoSample]:
        task = part.items
        context = SegmentContext(self.options)
        source_file = Path(task.path).name if task.fmt == "v1" else task.segment
        for index, build in _segment_frames(task, self.options.returns):
            decoded = _Decoded(build)  # one decode for every camera's sample of the frame
            for camera in self.options.cameras:
                yield WaymoSample(task, index, decoded, label_sets, context, source_file, self.keys[task.split], camera)

    def bad_part(self, part: Part, error: InputError) -> BadFrame:
        task = part.items
        err = _error(task, error, None)
        reason = str(InputError(*err))
        return BadFrame(err, {"split": task.split, "segment": task.segment, "frame_id": "", "reason": reason})

    def check_written(self, writer: StoreWriter, report: ConvertReport) -> None:
        if not writer.parts():
            reasons = "; ".join(s["reason"] for s in report.skipped_parts[:3])
            raise InputError(self.given, f"no segment could be converted: {reasons}")

    def commit_extra(self) -> dict:
        return {
            "source": self.root,
            "format": self.fmt,
            "options": self.options.to_dict(),
            "sample_interval": dict(self.sample_interval),
            "cameras": list(self.options.cameras),
            "image_format": self.options.image_format,
        }


# ----------------------------------------------------------------------------------------------------------
# The conversion


def _check_reused_part(writer: StoreWriter, task: SegmentTask, key: str) -> None:
    """Refuse to reuse a published part written with other options, label sets or frame sampling."""
    info = writer.part_info(task.part)
    if not info.get("n_frames"):
        return
    path = writer.part_path(task.part) / "frames.parquet"
    held = set(pq.read_table(path, columns=["conversion"]).column(0).to_pylist())
    if held != {key}:
        raise OccDataError(
            f"{path}: the published part {task.part!r} was converted with other options, label sets or "
            "frame sampling than this run asks; use --overwrite to start again"
        )


def convert_waymo(
    waymo_root: str | os.PathLike,
    store_root: str | os.PathLike,
    *,
    splits: Iterable[str] | None = None,
    one_third: bool = False,
    sample_interval: int | None = None,
    val_sample_interval: int = 1,
    label_config: LabelConfig | None = None,
    label_set: str = "default",
    options: RecordOptions | None = None,
    workers: int = 1,
    dask: str | None = None,
    dask_processes: bool = True,
    overwrite: bool = False,
    skip_bad: bool = False,
    progress: bool = True,
) -> ConvertReport:
    """Convert a Waymo root into a store (see the module docstring).

    Parameters
    ----------
    waymo_root : ``training/``, ``validation/`` (``testing/``) of v1 TFRecords or v2 Parquet components.
    store_root : the store folder.
    splits : store splits to convert ("train", "val", "test"; default: every one found).
    one_third : keep every third training frame (the paper's training set); same as ``sample_interval=3``.
    sample_interval : keep every N-th training frame (default 1, or 3 with ``one_third``).
    val_sample_interval : keep every N-th validation (and testing) frame.
    label_config : the label set to make (default: the paper's Waymo setting).
    label_set : its name.
    options : image scale and format, LiDAR returns, synced boxes (:class:`RecordOptions`).
    workers : processes converting segments (with ``dask="local"``: the local cluster's workers).
    dask : a dask.distributed scheduler address, or "local" for a LocalCluster of ``workers`` workers: each
        segment is one task. The workers must see ``store_root`` at the same path.
    dask_processes : the local cluster's workers are processes (else threads of this process).
    overwrite : replace an existing store (readable until the new one commits).
    skip_bad : convert the rest when a segment or frame is bad; the manifest lists what was skipped.
    progress : a progress bar over frames on stderr (per frame; per segment with dask).

    Raises
    ------
    InputError
        Bad input without ``skip_bad`` (naming the file, segment and record), or no segment at all.
    OccDataError
        Options that contradict each other or the store being continued.
    """
    t0 = time.perf_counter()
    if sample_interval is None:
        sample_interval = 3 if one_third else 1
    elif one_third and sample_interval != 3:
        raise OccDataError(f"one_third is sample_interval 3; got sample_interval {sample_interval} as well")
    config = label_config or LabelConfig.paper_default("waymo")
    label_sets = {label_set: config}
    options = options or RecordOptions()
    if options.points == "camera" and not config.grid.is_y_symmetric():
        raise OccDataError(
            f"label set {label_set!r}: its grid's y range {config.grid.range_min[1]} .. {config.grid.range_max[1]} "
            "is not symmetric, so a flipped sample's voxel grid must be made again from the points, and "
            "--points camera stores only the camera window's; use --points grid (or all)"
        )
    check_runner(dask)  # before the store's folder is made: a refused run leaves nothing behind
    tasks = plan_segments(waymo_root, splits, sample_interval, val_sample_interval)
    if not tasks:
        raise InputError(waymo_root, "no Waymo segment found")
    intervals = {"train": int(sample_interval), "val": int(val_sample_interval), "test": int(val_sample_interval)}
    source = WaymoSource(
        root=os.fspath(Path(waymo_root).resolve()),
        given=os.fspath(waymo_root),
        fmt=tasks[0].fmt,
        options=options,
        keys={t.split: conversion_key(options, label_sets, t.interval) for t in tasks},
        sample_interval=intervals,
    )
    parts = [Part(t.part, t, t.n_kept * len(options.cameras)) for t in tasks]  # a sample per camera and frame
    report = convert(
        source,
        parts,
        store_root,
        label_set=label_set,
        config=config,
        workers=max(1, int(workers or 1)),
        dask=dask,
        dask_processes=dask_processes,
        overwrite=overwrite,
        skip_bad=skip_bad,
        progress=progress,
    )
    report.seconds = time.perf_counter() - t0
    return report
