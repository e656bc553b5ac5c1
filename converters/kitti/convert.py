"""``occdata convert kitti``: a KITTI 3D object root -> a store.

Frames are independent: worker processes turn frames into records (:mod:`.records`), the main process
writes them into the store part by part (each part published atomically), so an interrupted conversion
resumes at the first unpublished part and a finished one is not redone.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from occdata.converters.kitti.layout import SPLITS, KittiEntry, available_splits, find_frames
from occdata.converters.kitti.records import frame_record
from occdata.errors import InputError, OccDataError
from occdata.labels import LabelConfig
from occdata.progress import progress_bar
from occdata.store import StoreWriter

DEFAULT_FRAMES_PER_PART = 128


@dataclass
class ConvertReport:
    """What a conversion did: frames written now, parts reused from an earlier run, frames skipped."""

    frames_written: int = 0
    parts_written: int = 0
    parts_reused: int = 0
    skipped: list[dict] = field(default_factory=list)


def plan_frames(kitti_root: str | Path, splits: Iterable[str] | None = None) -> list[KittiEntry]:
    """Every frame to convert, each once.

    A training frame listed in train (or val) is stored under that split; trainval is their union, so a frame
    that only trainval lists is stored as "trainval". The test split comes from testing/.
    """
    have = available_splits(kitti_root)
    wanted = tuple(have) if splits is None else tuple(splits)
    for s in wanted:
        if s not in SPLITS:
            raise OccDataError(f"unknown KITTI split {s!r}; known: {', '.join(SPLITS)}")
        if s not in have:
            folder = "testing" if s == "test" else "training"
            raise InputError(Path(kitti_root) / folder, f"split {s!r} was asked for, but this folder is missing")
    found = find_frames(kitti_root, wanted)
    entries: list[KittiEntry] = []
    seen: set[tuple[str, str]] = set()
    order = [s for s in ("train", "val", "trainval", "test") if s in found]
    for split in order:
        for e in found[split]:
            where = ("testing" if split == "test" else "training", e.frame_id)
            if where not in seen:
                seen.add(where)
                entries.append(e)
    return entries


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


def _convert_one(args: tuple[KittiEntry, dict[str, LabelConfig], str, bool]) -> tuple[KittiEntry, dict | None, str]:
    entry, label_sets, image_format, skip_bad = args
    try:
        return entry, frame_record(entry, label_sets, image_format), ""
    except InputError as e:
        if not skip_bad:
            raise
        return entry, None, str(e)


def _records(
    jobs: list[tuple[KittiEntry, dict, str, bool]], workers: int
) -> Iterator[tuple[KittiEntry, dict | None, str]]:
    if workers <= 1:
        yield from map(_convert_one, jobs)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        # bounded look-ahead: results are big (images, grids), keep only a few per worker in flight
        yield from pool.map(_convert_one, jobs, chunksize=1)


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
    frames_per_part: int = DEFAULT_FRAMES_PER_PART,
    progress: bool = True,
) -> ConvertReport:
    """Convert a KITTI root into a store (see the module docstring).

    Parameters
    ----------
    kitti_root : the KITTI 3D object folder (training/, testing/, optional ImageSets/).
    store_root : the store folder to write.
    splits : which splits (default: every split whose folder exists).
    label_config : the label set to make (default: the paper's KITTI setting).
    label_set : its name in the store.
    workers : processes converting frames.
    overwrite : replace an existing store (the old one stays readable until the new one commits).
    skip_bad : convert the rest when a frame's files are bad, and record the skipped frames in the manifest.
    image_format : "raw" (decoded pixels, compressed) or "png" (the original bytes).
    frames_per_part : frames per atomically published part.
    progress : show a progress bar on stderr.
    """
    config = label_config or LabelConfig.paper_default("kitti")
    label_sets = {label_set: config}
    entries = plan_frames(kitti_root, splits)
    if not entries:
        raise InputError(kitti_root, "no KITTI frames found (expected training/ or testing/ with image_2, velodyne, calib)")
    parts = plan_parts(entries, frames_per_part)
    report = ConvertReport()
    workers = max(1, int(workers or 1))
    with StoreWriter(store_root, dataset="kitti", overwrite=overwrite) as writer:
        todo = []
        for name, items in parts:
            if writer.has_part(name):
                report.parts_reused += 1
            else:
                todo.append((name, items))
        skipped_before = writer.skipped() if hasattr(writer, "skipped") else []
        total = sum(len(items) for _, items in todo)
        with progress_bar(total=total, unit="frame", desc="convert kitti", enabled=progress) as bar:
            for name, items in todo:
                jobs = [(e, label_sets, image_format, skip_bad) for e in items]
                records = []
                for entry, record, reason in _records(jobs, workers):
                    bar.update(1)
                    if record is None:
                        report.skipped.append({"split": entry.split, "frame_id": entry.frame_id, "reason": reason})
                        continue
                    records.append(record)
                writer.write_part(name, records, skipped=[s for s in report.skipped if s["split"] == items[0].split])
                report.parts_written += 1
                report.frames_written += len(records)
        writer.commit(
            label_sets=label_sets,
            default_label_set=label_set,
            skipped=list(skipped_before) + report.skipped,
            extra={"source": os.fspath(Path(kitti_root).resolve()), "image_format": image_format},
        )
    return report
