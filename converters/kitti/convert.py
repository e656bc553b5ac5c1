"""``occdata convert kitti``: a KITTI 3D object root -> a store.

The frames come from the split lists (:func:`.layout.plan_splits`: a folder holding part of the benchmark
converts the frames it has, and the rule used is said in one line), and are planned into parts
(:func:`plan_parts`: ``<split>-NNNN``, ``frames_per_part`` frames each).
The conversion is the one conversion (:func:`occdata.pipeline.convert.convert`) of a :class:`KittiSource`: a
part is one task, run in this process or in a worker process; it turns its frames into records
(:mod:`.records`) and stages the part frame by frame, checked against the schema, in the store
(:class:`occdata.store.parts.PartBuilder`); only a small :class:`~occdata.pipeline.loop.PartResult` comes back.
The process holding the store's :class:`~occdata.store.StoreWriter` publishes the parts in plan order as they
finish (one atomic rename each), the progress bar moving per frame, and commits once at the end; a crash costs
at most the parts in flight.

A published part is never redone: an interrupted conversion resumes at the parts not yet published (each
checked against the plan: same frames, same label configuration, image format and point selection), and a
finished store is left as it is. Without ``skip_bad`` the first bad file (in plan order) stops the conversion
with an :class:`InputError` naming the file and line, nothing of its part is published, and nothing is
committed; with it, bad frames are left out and recorded in the manifest's ``skipped`` list. Staged parts
nobody published are removed at the end of the run, or by the next writer after a crash.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from occdata.converters.kitti.layout import KittiEntry, plan_splits
from occdata.converters.kitti.records import check_point_selection, frame_record
from occdata.errors import InputError, OccDataError
from occdata.labels.config import LabelConfig
from occdata.pipeline.convert import Part, convert
from occdata.pipeline.loop import BadFrame, ConvertReport
from occdata.store import StoreWriter
from occdata.store.manifest import TABLE_FILES

DEFAULT_FRAMES_PER_PART = 64
"""Frames per part: a crash or a bad file costs at most this many frames per worker (a worker holds one
record at a time: parts are written frame by frame)."""


def plan_frames(
    kitti_root: str | Path,
    splits: Iterable[str] | None = None,
    skip_bad: bool = False,
    split_lists: str | Path | None = None,
) -> list[KittiEntry]:
    """Every frame to convert, each once (see :func:`plan_splits` and :meth:`SplitPlan.entries`)."""
    return plan_splits(kitti_root, None if splits is None else tuple(splits), split_lists, skip_bad).entries()


def plan_parts(entries: list[KittiEntry], frames_per_part: int) -> list[tuple[str, list[KittiEntry]]]:
    """Group frames into parts named ``<split>-NNNN``; deterministic, so a re-run finds the same parts."""
    parts: list[tuple[str, list[KittiEntry]]] = []
    by_split: dict[str, list[KittiEntry]] = {}
    for e in entries:
        by_split.setdefault(e.split, []).append(e)
    for split, items in by_split.items():
        for k in range(0, len(items), frames_per_part):
            parts.append((f"{split}-{k // frames_per_part:04d}", items[k : k + frames_per_part]))
    return parts


@dataclass(frozen=True)
class KittiFrame:
    """One frame of a part: its files (``entry``) and what its record holds."""

    entry: KittiEntry
    label_sets: Mapping[str, LabelConfig]
    image_format: str
    points: str = "front"

    def record(self) -> dict:
        """The frame's record (:func:`.records.frame_record`); InputError for a bad file."""
        return frame_record(self.entry, self.label_sets, self.image_format, self.points)

    def bad(self, error: InputError) -> BadFrame:
        """The bad file, and the manifest's skip record (plain values: they cross the process boundary)."""
        skipped = {"split": self.entry.split, "frame_id": self.entry.frame_id, "reason": str(error)}
        return BadFrame(error.args_tuple, skipped)


@dataclass(frozen=True)
class KittiSource:
    """A KITTI root as :func:`occdata.pipeline.convert.convert` converts it: a part is a list of frames.

    Attributes
    ----------
    root : the KITTI folder, resolved.
    image_format : "raw" or "png" (:func:`.records.frame_record`).
    label_set, config : the label set the records hold (a reused part must hold it too).
    splits : the split rule, as the manifest records it.
    points : the velodyne rows stored, "front" or "all" (:func:`.records.frame_record`); the manifest's
        ``extra.points`` records "all" only, so that a default store is what it was before the option.
    """

    root: str
    image_format: str
    label_set: str
    config: LabelConfig
    splits: str
    points: str = "front"
    dataset: str = "kitti"
    kind: str = "kitti"
    unit: str = "frame"
    ordered: bool = True

    def committed_options(self) -> dict[str, tuple]:
        return {
            "image_format": (self.image_format, "the store holds images as {held!r}, not {asked!r} as asked now"),
            "points": (
                self.points,
                "the store holds the velodyne points of --points {held}, not --points {asked} as asked now",
                "front",  # a manifest without the entry: a store of the default
            ),
        }

    def check_reused(self, writer: StoreWriter, part: Part) -> None:
        _check_reused_part(writer, part.name, part.items, self.label_set, self.config, self.image_format)
        _check_reused_points(writer, part.name, self.points)

    def builder_options(self) -> dict:
        return {}

    def samples(self, part: Part, label_sets: Mapping[str, LabelConfig]) -> Iterator[KittiFrame]:
        return (KittiFrame(entry, label_sets, self.image_format, self.points) for entry in part.items)

    def bad_part(self, part: Part, error: InputError) -> BadFrame:  # pragma: no cover - a list of frames is read
        skipped = {"split": part.items[0].split, "frame_id": "", "reason": str(error)}
        return BadFrame(error.args_tuple, skipped)

    def check_written(self, writer: StoreWriter, report: ConvertReport) -> None:
        pass  # every part holds the frames it was planned with, or the run failed

    def commit_extra(self) -> dict:
        extra = {"source": self.root, "image_format": self.image_format, "splits": self.splits}
        if self.points != "front":
            extra["points"] = self.points
        return extra


def convert_kitti(
    kitti_root: str | Path,
    store_root: str | Path,
    *,
    splits: Iterable[str] | None = None,
    label_config: LabelConfig | None = None,
    label_set: str = "default",
    workers: int = 1,
    overwrite: bool = False,
    skip_bad: bool = False,
    image_format: str = "raw",
    points: str = "front",
    frames_per_part: int = DEFAULT_FRAMES_PER_PART,
    progress: bool = True,
    split_lists: str | Path | None = None,
    notice: Callable[[str], object] | None = None,
) -> ConvertReport:
    """Convert a KITTI root into a store (see the module docstring).

    Parameters
    ----------
    kitti_root : the KITTI 3D object folder (training/, testing/, optional ImageSets/).
    store_root : the store folder to write.
    splits : which splits (default: every split whose folder exists).
    label_config : the label set to make (default: the paper's KITTI setting).
    label_set : its name in the store.
    workers : processes converting parts (1: this process; each worker converts and writes whole parts).
        The workers are started by a forkserver, not forked: a script calling this with workers > 1 must
        guard its entry point with ``if __name__ == "__main__":``, as multiprocessing requires.
    overwrite : replace an existing store (the old one stays readable until the new one commits).
    skip_bad : convert the rest when a frame's files are bad, and record the skipped frames in the manifest.
    image_format : "raw" (decoded pixels, compressed) or "png" (the original bytes).
    points : "front" (the velodyne rows whose segment from the sensor reaches x > 0, all that a grid in front
        of the sensor needs) or "all" (every row of each velodyne file, in file order, so that the file can
        be given back; its frames record ``point_selection = "all"``). The labels are made from the stored
        points (the same labels on any grid in front of the sensor).
    frames_per_part : frames per atomically published part (a task of one worker).
    progress : show a progress bar on stderr.
    split_lists : a folder of split lists (train.txt, val.txt, trainval.txt, test.txt) to use instead of
        ``ImageSets/`` and the standard lists (see :mod:`.layout`).
    notice : called, before any work, with the line saying which split rule was used ("splits: ..."), and
        with one naming the frames on disk that no list names, if any.
    """
    check_point_selection(points)  # here, before any work, not in a worker
    config = label_config or LabelConfig.paper_default("kitti")
    plan = plan_splits(kitti_root, None if splits is None else tuple(splits), split_lists, skip_bad)
    # frames an own list names but the folder lacks (skip_bad): recorded as skipped, never read
    report = ConvertReport(skipped=list(plan.skipped), splits=plan.rule(), unlisted=plan.unlisted_note())
    if notice is not None:
        notice(f"splits: {report.splits}")
        if report.unlisted:
            notice(f"splits: {report.unlisted}")
    entries = plan.entries()
    if not entries:
        raise InputError(
            kitti_root,
            "no KITTI frames to convert (expected training/ or testing/ with image_2, velodyne, calib); splits: "
            + "; ".join(filter(None, (report.splits, report.unlisted))),
        )
    parts = [Part(name, tuple(items), len(items)) for name, items in plan_parts(entries, frames_per_part)]
    root = os.fspath(Path(kitti_root).resolve())
    source = KittiSource(root, image_format, label_set, config, report.splits, points)
    return convert(
        source,
        parts,
        store_root,
        label_set=label_set,
        config=config,
        report=report,
        workers=workers,
        overwrite=overwrite,
        skip_bad=skip_bad,
        progress=progress,
    )


def _check_reused_part(
    writer: StoreWriter,
    name: str,
    items: Sequence[KittiEntry],
    label_set: str,
    config: LabelConfig,
    image_format: str,
) -> None:
    """Refuse to reuse a published part that does not hold what this run would write into it.

    A part is reused by name; its frames must be the planned ones (another frames_per_part or another
    ImageSets list would otherwise drop or duplicate frames) and, as far as part.json tells, its arrays
    must be those of the asked image format and label grid.
    """
    info = writer.part_info(name)
    where = writer.part_path(name) / "part.json"
    held = set(info.get("frame_ids", []))
    skipped = {s.get("frame_id") for s in info.get("skipped", []) if s.get("split") == items[0].split}
    want = {e.frame_id for e in items}
    if not held <= want or not want <= held | skipped:
        show = sorted(held)[:4]
        raise OccDataError(
            f"{where}: the published part {name!r} holds frames {show}{' ...' if len(held) > 4 else ''}, "
            f"this run plans {sorted(want)[:4]}{' ...' if len(want) > 4 else ''} for it (other split lists "
            "or frames per part than the run that wrote it); use --overwrite to start again"
        )
    arrays = info.get("arrays", {})
    if not info.get("n_frames"):
        return
    key = info.get("label_set_keys", {}).get(label_set)
    if key is not None and key != config.key:
        raise OccDataError(
            f"{where}: the published part {name!r} holds label set {label_set!r} made with configuration "
            f"{key}, not {config.key} as asked now; re-run with the label options of the run that wrote it, or use "
            "--overwrite to start again"
        )
    image = "image" if image_format == "raw" else "image_bytes"
    voxels = arrays.get(f"labels/{label_set}/voxel_occupancy")
    grid = tuple(config.grid.shape)
    if image not in arrays or voxels is None or tuple(voxels.get("max_shape", ())) != grid:
        raise OccDataError(
            f"{where}: the published part {name!r} was written with other options (arrays "
            f"{sorted(arrays)}) than this run asks (image format {image_format!r}, label set "
            f"{label_set!r} on a {'x'.join(map(str, grid))} grid); use --overwrite to start again ('occdata "
            "labels' adds a label set to a committed store)"
        )


def _check_reused_points(writer: StoreWriter, name: str, points: str) -> None:
    """Refuse to reuse a published part whose velodyne rows are another selection than ``points``.

    The part's frames table says: a ``point_selection`` column ("all"), or none (a part of the default).
    """
    if not writer.part_info(name).get("n_frames"):
        return
    path = writer.part_path(name) / TABLE_FILES["frames"]
    held = {"front"}
    if "point_selection" in pq.read_schema(path).names:
        held = set(pq.read_table(path, columns=["point_selection"]).column(0).to_pylist())
    if held != {points}:
        raise OccDataError(
            f"{path}: the published part {name!r} holds the velodyne points of --points {', '.join(sorted(held))}, "
            f"this run asks --points {points}; re-run with --points {', '.join(sorted(held))}, or use "
            "--overwrite to start again"
        )
