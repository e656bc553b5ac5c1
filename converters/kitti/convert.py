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


def plan_frames(
    kitti_root: str | Path, splits: Iterable[str] | None = None, check_files: bool = True
) -> list[KittiEntry]:
    """Every frame to convert, each once (``check_files``: see :func:`find_frames`).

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
    found = find_frames(kitti_root, wanted, check_files)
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


def _convert_one(
    args: tuple[KittiEntry, dict[str, LabelConfig], str, bool],
) -> tuple[KittiEntry, dict | None, tuple[str, str, int | None] | None]:
    entry, label_sets, image_format, skip_bad = args
    try:
        return entry, frame_record(entry, label_sets, image_format), None
    except InputError as e:
        # returned, not raised: an InputError does not survive pickling back from a worker process
        # (its __init__ takes (path, message, line)), which broke the pool instead of reporting the file
        return entry, None, (e.path, e.reason, e.line)


def _records(
    jobs: list[tuple[KittiEntry, dict, str, bool]], workers: int
) -> Iterator[tuple[KittiEntry, dict | None, tuple[str, str, int | None] | None]]:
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
    entries = plan_frames(kitti_root, splits, check_files=not skip_bad)
    if not entries:
        raise InputError(
            kitti_root, "no KITTI frames found (expected training/ or testing/ with image_2, velodyne, calib)"
        )
    parts = plan_parts(entries, frames_per_part)
    report = ConvertReport()
    workers = max(1, int(workers or 1))
    with StoreWriter(store_root, dataset="kitti", overwrite=overwrite) as writer:
        _check_committed(writer, label_set, config, image_format)
        todo = []
        for name, items in parts:
            if writer.has_part(name):
                _check_reused_part(writer, name, items, label_set, config, image_format)
                report.parts_reused += 1
            else:
                todo.append((name, items))
        if not todo and _is_committed(writer):
            return report  # a finished store: nothing to write, nothing to commit
        skipped_before = writer.skipped() if hasattr(writer, "skipped") else []
        total = sum(len(items) for _, items in todo)
        with progress_bar(total=total, unit="frame", desc="convert kitti", enabled=progress) as bar:
            for name, items in todo:
                jobs = [(e, label_sets, image_format, skip_bad) for e in items]
                records, part_skipped = [], []
                for entry, record, error in _records(jobs, workers):
                    bar.update(1)
                    if error is not None:
                        if not skip_bad:
                            raise InputError(*error)
                        reason = str(InputError(*error))
                        part_skipped.append({"split": entry.split, "frame_id": entry.frame_id, "reason": reason})
                        continue
                    records.append(record)
                writer.write_part(name, records, skipped=part_skipped, label_sets=label_sets)
                report.skipped += part_skipped
                report.parts_written += 1
                report.frames_written += len(records)
        writer.commit(
            label_sets=label_sets,
            default_label_set=label_set,
            skipped=list(skipped_before) + report.skipped,
            extra={"source": os.fspath(Path(kitti_root).resolve()), "image_format": image_format},
        )
    return report


def _is_committed(writer: StoreWriter) -> bool:
    """Whether the writer's generation is committed with exactly the parts it holds now."""
    prev = writer.previous
    if prev is None or prev["generation"] != writer.generation:
        return False
    return sorted(p["name"] for p in prev["parts"]) == writer.parts()


def _check_committed(writer: StoreWriter, label_set: str, config: LabelConfig, image_format: str) -> None:
    """Refuse, before any part is written, to continue a committed store with other options.

    Without this the new parts were published before commit() refused the configuration, and a later run
    with the original options reused them: one label set made with two configurations.
    """
    prev = writer.previous
    if prev is None or prev["generation"] != writer.generation:
        return  # nothing committed, or overwrite: a new generation
    where = writer.root / "manifest.json"
    known = prev.get("label_sets", {}).get(label_set)
    if known is not None and known.get("key") != config.key:
        raise OccDataError(
            f"{where}: label set {label_set!r} was made with configuration {known.get('key')}, not "
            f"{config.key} as asked now; use --overwrite to replace the store, or 'occdata labels' to add "
            "a label set of another configuration"
        )
    fmt = prev.get("extra", {}).get("image_format")
    if fmt is not None and fmt != image_format:
        raise OccDataError(
            f"{where}: the store holds images as {fmt!r}, not {image_format!r} as asked now; use --overwrite "
            "to replace it"
        )


def _check_reused_part(
    writer: StoreWriter,
    name: str,
    items: list[KittiEntry],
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
    where = writer.parts_dir / name / "part.json"
    held = set(info.get("frame_ids", []))
    skipped = {s.get("frame_id") for s in info.get("skipped", []) if s.get("split") == items[0].split}
    want = {e.frame_id for e in items}
    if not held <= want or not want <= held | skipped:
        show = sorted(held)[:4]
        raise OccDataError(
            f"{where}: the published part {name!r} holds frames {show}{' ...' if len(held) > 4 else ''}, "
            f"this run plans {sorted(want)[:4]}{' ...' if len(want) > 4 else ''} for it (other split lists "
            "or frames per part than the interrupted run); use --overwrite to start again"
        )
    arrays = info.get("arrays", {})
    if not info.get("n_frames"):
        return
    key = info.get("label_set_keys", {}).get(label_set)
    if key is not None and key != config.key:
        raise OccDataError(
            f"{where}: the published part {name!r} holds label set {label_set!r} made with configuration "
            f"{key}, not {config.key} as asked now; re-run with the interrupted run's label options, or use "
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
