"""``occdata convert waymo``: a Waymo Open Dataset root (v1 TFRecords or v2 Parquet) -> a store.

Segments are independent: ONE PART PER SEGMENT, named ``<split>-<segment>`` (e.g.
``train-10023947602400723454_1120_000_1140_000``). The conversion is the one conversion loop
(:mod:`occdata.pipeline.loop`): a segment is converted by :func:`convert_segment`, in this process, in a worker
process (``workers``) or as a dask.distributed task (``dask``); it reads the segment, makes its records and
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
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import pyarrow.parquet as pq

from occdata.errors import InputError, OccDataError
from occdata.formats.tfrecord import read_record, scan_records
from occdata.labels.config import LabelConfig
from occdata.pipeline.loop import (
    BadFrame,
    ConvertReport,
    FrameJob,
    PartResult,
    check_committed,
    fill_part,
    refuse_other_source,
    run_parts,
    source_kind,
    unpublished_parts,
)
from occdata.pipeline.tasks import check_runner
from occdata.progress import progress_bar
from occdata.store import PartBuilder, StoreWriter

from .model import Source, WaymoFrame
from .records import RecordOptions, SegmentContext, conversion_key, frame_record, sample_id, store_specs
from .v1 import frame_from_proto, parse_frame
from .v2_parquet import V2Segment, component_path, detect_format, list_segments, split_dirs, v1_files

__all__ = [
    "SPLIT_FOLDERS",
    "ConvertReport",
    "SegmentTask",
    "convert_segment",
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


def convert_segment(
    task: SegmentTask,
    options: RecordOptions,
    label_sets: dict[str, LabelConfig],
    store_root: str | os.PathLike,
    skip_bad: bool = False,
    conversion: str = "",
    progress: Callable[[int], None] | None = None,
    durable: bool = True,
    single_thread: bool = False,
) -> PartResult:
    """Convert one segment and stage its part in the store at ``store_root`` (a task of the conversion loop).

    Runs anywhere that sees ``store_root`` at the same path (worker process, dask task on another machine).
    Nothing is raised for bad input: the result says what went wrong, as plain values.

    Parameters
    ----------
    task : the segment.
    options, label_sets : what the records hold (:func:`.records.frame_record`).
    store_root : the store folder: the part is staged inside it, on the same file system.
    skip_bad : leave bad frames out (else the first bad frame fails the segment).
    conversion : the conversion key recorded in the frames table.
    progress : called with 1 after each kept frame (converted or skipped).
    durable : fsync the part (the publishing rename is fsynced by the writer).
    single_thread : OpenCV on one thread (worker processes: one segment per core).

    Returns
    -------
    The part's :class:`~occdata.pipeline.loop.PartResult`; its ``stats`` hold ``seconds`` (the task's own
    time), ``cpu_seconds`` (the CPU time of the process that ran it, all its threads, during the task: the
    figure that other jobs on the machine do not inflate) and ``pid`` (that process), for throughput figures.
    A segment whose files cannot be read at all has ``skip_record`` set: with ``skip_bad`` it is left out.
    """
    if single_thread:
        cv2.setNumThreads(1)
    t0, c0 = time.perf_counter(), time.process_time()
    context = SegmentContext(options)
    source_file = Path(task.path).name if task.fmt == "v1" else task.segment

    def frames():
        for index, build in _segment_frames(task, options.returns):
            decoded = _Decoded(build)  # one decode for every camera's sample of the frame
            for camera in options.cameras:
                yield _frame_job(task, index, decoded, label_sets, context, source_file, conversion, camera)

    whole: list[tuple] = []

    def bad_segment(e: InputError) -> tuple:  # the segment's files cannot be read at all
        whole.append(_error(task, e, None))
        return whole[0]

    # frame by frame into the part's files: a worker holds one decoded frame, not the segment
    builder = PartBuilder.frames(
        store_root, task.part, dataset="waymo", specs=store_specs(options), label_sets=label_sets, durable=durable
    )
    out = fill_part(builder, frames(), skip_bad=skip_bad, progress=progress, bad_input=bad_segment)
    if whole:  # with skip_bad the segment is left out, and retried by the next run
        reason = str(InputError(*whole[0]))
        out.skip_record = {"split": task.split, "segment": task.segment, "frame_id": "", "reason": reason}
    out.stats = {
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - c0,
        "pid": os.getpid(),
    }
    return out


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


def _frame_job(task, index, decoded, label_sets, context, source_file, conversion, camera) -> FrameJob:
    # a skip record names its camera: a frame that cannot be decoded is skipped once per camera's sample
    seen = {"frame_id": ""}
    cameras = context.options.cameras

    def make():
        frame = decoded()
        seen["frame_id"] = sample_id(frame, camera, cameras)
        return frame_record(frame, task.split, index, label_sets, context, source_file, conversion, camera)

    def bad(e: InputError) -> BadFrame:
        err = _error(task, e, index)
        skipped = {
            "split": task.split,
            "segment": task.segment,
            "frame_index": int(index),
            "frame_id": seen["frame_id"],
            "camera": camera,
            "reason": str(InputError(*err)),
        }
        return BadFrame(err, skipped)

    return FrameJob(make, bad)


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
    source = os.fspath(Path(waymo_root).resolve())
    refuse_other_source(store_root, "waymo", source, source_kind("waymo", {"format": tasks[0].fmt}), overwrite)
    keys = {t.split: conversion_key(options, label_sets, t.interval) for t in tasks}
    store_root = Path(os.path.abspath(store_root))
    report = ConvertReport()
    workers = max(1, int(workers or 1))
    with StoreWriter(store_root, dataset="waymo", overwrite=overwrite) as writer:
        check_committed(
            writer,
            label_set,
            config,
            {"options": (options.to_dict(), "the store was converted with {held}, not {asked} as asked now")},
        )
        pending = unpublished_parts(
            writer, [(t.part, t) for t in tasks], report, lambda _name, t: _check_reused_part(writer, t, keys[t.split])
        )
        if pending is None:
            report.seconds = time.perf_counter() - t0
            return report  # a finished store: nothing to write, nothing to commit
        todo = [t for _, t in pending]
        jobs = [(t, options, label_sets, os.fspath(store_root), skip_bad, keys[t.split]) for t in todo]
        total = sum(t.n_kept for t in todo) * len(options.cameras)  # one sample per camera and frame
        with progress_bar(total=total, unit="sample", desc="convert waymo", enabled=progress) as bar:
            run_parts(
                writer,
                convert_segment,
                jobs,
                report,
                bar=bar,
                skip_bad=skip_bad,
                workers=workers,
                dask=dask,
                dask_processes=dask_processes,
                name=lambda job: f"waymo-{job[0].part}",
            )
        if not writer.parts():
            reasons = "; ".join(s["reason"] for s in report.skipped_parts[:3])
            raise InputError(waymo_root, f"no segment could be converted: {reasons}")
        writer.commit(
            label_sets=label_sets,
            default_label_set=label_set,
            skipped=report.skipped,
            extra={
                "source": source,
                "format": tasks[0].fmt,
                "options": options.to_dict(),
                "sample_interval": {
                    "train": int(sample_interval),
                    "val": int(val_sample_interval),
                    "test": int(val_sample_interval),
                },
                "cameras": list(options.cameras),
                "image_format": options.image_format,
            },
        )
    report.seconds = time.perf_counter() - t0
    return report
