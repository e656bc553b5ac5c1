"""The conversion loop: KITTI parts, Waymo segments and ``occdata labels`` label sets, one way.

Every job that makes a store's content goes through the same steps:

1. *plan*: the caller lists its parts; :func:`unpublished_parts` keeps those not published yet (a resumed run) and
   checks each one reused with the caller's ``check_reused``; a finished store has nothing to do;
2. *make a part*, in a task of the runner (:func:`occdata.pipeline.tasks.run_tasks`: this process, worker
   processes or dask): :func:`fill_part` turns the part's frames into records one at a time and adds them to
   a :class:`~occdata.store.parts.PartBuilder`; a bad frame (:class:`~occdata.errors.InputError`) is left out
   and recorded with ``skip_bad``, else it fails the part; a bad input as a whole (a segment's file that
   cannot be framed) fails the part either way; only a small :class:`PartResult` goes back;
3. *publish*: :func:`run_parts`, in the process holding the :class:`~occdata.store.writer.StoreWriter`,
   publishes each part as it arrives (one rename), moves the progress bar per frame, and stops at the first
   failed part without ``skip_bad`` with ONE error naming the file, the part and the record; staged parts
   nobody published are removed whatever happens;
4. *commit*: the caller commits (:meth:`StoreWriter.commit` or :meth:`StoreWriter.commit_label_set`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from occdata.errors import InputError, OccDataError, StoreError
from occdata.labels.config import LabelConfig
from occdata.pipeline.empty_views import empty_view
from occdata.pipeline.tasks import run_tasks
from occdata.store import manifest as mf
from occdata.store.parts import PartBuilder, StagedPart
from occdata.store.writer import StoreWriter

__all__ = [
    "BadFrame",
    "ConvertReport",
    "PartResult",
    "Sample",
    "check_committed",
    "fill_part",
    "refuse_other_config",
    "refuse_other_source",
    "run_parts",
    "unpublished_parts",
]


@dataclass
class PartResult:
    """What a part's task hands back to the writer's process: plain values, no frame data.

    Attributes
    ----------
    part : the part's name.
    staged : the part to publish; None when the part failed.
    n_frames : frames written into the part.
    n_seen : frames looked at (written or skipped): what the progress bar counted.
    skipped : the frames left out (``skip_bad``), with reasons, as the manifest records them.
    error : None, or the bad file as ``(path, reason, line, unit)`` (:attr:`InputError.args_tuple`): the part
        failed.
    skip_record : for a part whose input failed as a whole, what the manifest records with ``skip_bad``.
    empty_views : the samples written with no LiDAR point in view (:func:`~.empty_views.empty_view`).
    stats : anything the caller reports per part (e.g. seconds, CPU seconds, the worker's pid).
    """

    part: str
    staged: StagedPart | None = None
    n_frames: int = 0
    n_seen: int = 0
    skipped: list[dict] = field(default_factory=list)
    error: tuple | None = None
    skip_record: dict | None = None
    empty_views: list[dict] = field(default_factory=list)
    stats: dict = field(default_factory=dict)


@dataclass(frozen=True)
class BadFrame:
    """A bad frame as :func:`fill_part` reports it: the error (``(path, reason, line, unit)``) and the skip
    record."""

    error: tuple
    skipped: dict


class Sample(Protocol):
    """One sample of a part, as :func:`fill_part` makes it: ``record()`` reads its input and makes its record
    (raising InputError for bad input), ``bad(e)`` says how a failure is reported (a :class:`BadFrame`); a
    sample whose ``bad`` is None lets the error propagate."""

    def record(self) -> Any: ...

    def bad(self, error: InputError) -> BadFrame: ...


@dataclass
class ConvertReport:
    """What a conversion did.

    Attributes
    ----------
    frames_written, parts_written : written now.
    parts_reused : published by an earlier, interrupted run, and kept.
    skipped : frames (and inputs) left out, with reasons.
    skipped_parts : the records (also in ``skipped``) of parts whose input failed as a whole (a Waymo
        segment), left out with ``skip_bad``.
    empty_views : samples written now with no LiDAR point in view (:mod:`occdata.pipeline.empty_views`).
    seconds : the conversion's wall time.
    parts : per part written now: ``part``, ``n_frames`` and the task's ``stats``.
    splits, unlisted : the split rule used, and the note on frames no list names (KITTI).
    """

    frames_written: int = 0
    parts_written: int = 0
    parts_reused: int = 0
    skipped: list[dict] = field(default_factory=list)
    skipped_parts: list[dict] = field(default_factory=list)
    empty_views: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    parts: list[dict] = field(default_factory=list)
    splits: str = ""
    unlisted: str | None = None

    @property
    def segments_skipped(self) -> int:
        """Waymo segments left out as a whole."""
        return len(self.skipped_parts)

    @property
    def segments(self) -> list[dict]:
        """Waymo's word for :attr:`parts`: ``part``, ``n_frames``, ``seconds`` (the task's own time),
        ``cpu_seconds`` (the CPU time of its process during the task) and ``pid``."""
        return self.parts


# ----------------------------------------------------------------------------------------------------------
# In a task


def fill_part(
    builder: PartBuilder,
    frames: Iterable[Sample],
    *,
    skip_bad: bool,
    progress: Callable[[int], object] | None = None,
    bad_input: Callable[[InputError], tuple] | None = None,
) -> PartResult:
    """Make every frame of ``frames`` and add it to ``builder``; finish the part.

    Parameters
    ----------
    builder : the part (entered and left here: an error removes its staging folder).
    frames : the part's frames, in order; iterating may raise InputError when the input as a whole is bad.
    skip_bad : leave a bad frame out (recorded in the part), else the first one fails the part.
    progress : called with 1 after each frame, written or not.
    bad_input : how an InputError raised while iterating ``frames`` is reported (``(path, reason, line, unit)``);
        None: it propagates.

    Returns
    -------
    The part's result: ``staged`` set, or ``error`` set and nothing staged.
    """
    out = PartResult(builder.part_name)
    with builder:
        it = iter(frames)
        while True:
            try:
                job = next(it)
            except StopIteration:
                break
            except InputError as e:
                if bad_input is None:
                    raise
                out.error = bad_input(e)
                return out
            try:
                record = job.record()
            except InputError as e:
                if job.bad is None:
                    raise
                bad = job.bad(e)
                if not skip_bad:
                    out.error = bad.error
                    return out
                out.skipped.append(bad.skipped)
            else:
                builder.add(record)
                out.n_frames += 1
                view = empty_view(record)
                if view is not None:
                    out.empty_views.append(view)
                record = None  # before the next frame is made: a task holds one frame
            finally:
                out.n_seen += 1
                if progress is not None:
                    progress(1)
        out.staged = builder.finish(out.skipped, out.empty_views)
    return out


# ----------------------------------------------------------------------------------------------------------
# In the writer's process


def refuse_other_config(
    manifest: Mapping,
    name: str,
    config: LabelConfig,
    where,
    advice: str = "use --overwrite to replace the store, or 'occdata labels' to add a label set of another "
    "configuration",
) -> None:
    """Raise StoreError if a committed label set ``name`` was made with another configuration than ``config``.

    What a converter asks before it writes anything into a committed store (new parts published before the
    commit refused them would leave one label set made with two configurations), and ``occdata labels``
    before it makes a set (``advice`` then says to choose another name).
    """
    known = manifest.get("label_sets", {}).get(name)
    if known is not None and known.get("key") != config.key:
        raise StoreError(
            f"{where}: label set {name!r} was made with another configuration (key {known.get('key')}, not "
            f"{config.key} as asked now); {advice}"
        )


def source_kind(dataset: str, extra: Mapping) -> str:
    """What a conversion's source is, in a word or two: ``kitti``, ``waymo v1``, ``waymo v2``."""
    return f"{dataset} {extra['format']}" if extra.get("format") else dataset


def refuse_other_source(store_root: str | os.PathLike, dataset: str, source: str, kind: str, overwrite: bool) -> None:
    """Refuse, before the store's folder is touched, to convert ``source`` into a store that holds a finished
    conversion of another source or dataset (without ``overwrite``).

    Without this a KITTI root of other frames met the published parts ("other split lists ... than the
    interrupted run"), one of the same frame ids added nothing and said nothing, and another dataset was
    refused in the writer's words (``overwrite=True``).

    Parameters
    ----------
    store_root : the store folder (it may not exist).
    dataset, source, kind : this run's dataset, its source folder (resolved, as the manifest records it) and
        :func:`source_kind`.

    Raises
    ------
    OccDataError
        "STORE holds a finished conversion of SOURCE (kind); this run converts OTHER (kind); use --overwrite
        to replace it".
    StoreError
        The store's manifest cannot be read (as any reader says).
    """
    root = Path(store_root)
    if overwrite or not (root / mf.MANIFEST_NAME).is_file():
        return
    held = mf.read_manifest(root)
    extra = held.get("extra", {})
    held_source = extra.get("source")
    if held["dataset"] == dataset and held_source in (None, source):
        return
    what = f"{held_source} ({source_kind(held['dataset'], extra)})" if held_source else f"{held['dataset']} data"
    raise OccDataError(
        f"{root} holds a finished conversion of {what}; this run converts {source} ({kind}); use --overwrite to "
        "replace it"
    )


def check_committed(
    writer: StoreWriter,
    label_set: str,
    config: LabelConfig,
    options: Mapping[str, tuple[Any, ...]],
) -> None:
    """Refuse, before any part is written, to continue a committed store with other options.

    Without this the new parts were published before commit() refused the configuration, and a later run
    with the original options reused them: one label set made with two configurations.

    Parameters
    ----------
    options : key of the manifest's ``extra`` -> (the value asked now, the sentence's start when it differs,
        e.g. ``"the store holds images as {held!r}, not {asked!r} as asked now"``[, the value a manifest
        without the key holds: an option recorded only when it is not the default]).
    """
    prev = writer.committed
    if prev is None:
        return  # nothing committed, or overwrite: a new generation
    where = writer.root / "manifest.json"
    refuse_other_config(prev, label_set, config, where)
    for key, (asked, sentence, *absent) in options.items():
        held = prev.get("extra", {}).get(key, absent[0] if absent else None)
        if held is not None and held != asked:
            raise OccDataError(f"{where}: {sentence.format(held=held, asked=asked)}; use --overwrite to replace it")


def unpublished_parts(
    writer: StoreWriter,
    parts: Sequence[tuple[str, Any]],
    report: ConvertReport,
    check_reused: Callable[[str, Any], None] | None = None,
) -> list[tuple[str, Any]] | None:
    """The ``(part name, job)`` pairs of ``parts`` not published yet, in plan order; None when the store is
    finished (nothing to do).

    Parameters
    ----------
    parts : (part name, the caller's job) in plan order.
    report : counts the parts reused.
    check_reused : called with the name and job of each published part; raises if it does not hold what this
        run would write into it.
    """
    todo = []
    for name, job in parts:
        if writer.has_part(name):
            if check_reused is not None:
                check_reused(name, job)
            report.parts_reused += 1
        else:
            todo.append((name, job))
    if not todo and writer.is_committed():
        return None
    return todo


def run_parts(
    writer: StoreWriter,
    task: Callable[..., PartResult],
    jobs: Sequence[tuple],
    report: ConvertReport,
    *,
    bar=None,
    skip_bad: bool = False,
    workers: int = 1,
    ordered: bool = False,
    dask: str | None = None,
    dask_processes: bool = True,
    name: Callable[[object], str] | None = None,
) -> None:
    """Run ``task(job)`` for every job and publish each part it makes, as it arrives.

    Parameters
    ----------
    writer : the store's writer (this process holds it).
    task : a module-level function returning a :class:`PartResult` (see :func:`run_tasks`).
    jobs : one job per part (see :func:`run_tasks`).
    report : what is written and skipped is added to it.
    bar : the progress bar (``update(n)``), moved per frame.
    skip_bad : a part whose input failed as a whole is recorded and left out; else its error is raised.
    workers, ordered, dask, dask_processes, name : as for :func:`run_tasks` (``ordered``: the first bad part
        in plan order is the one reported).

    Raises
    ------
    InputError
        The first failed part (naming its file, part and record); parts published before stay published
        for a resumed run, nothing is committed.
    """
    results = None
    try:
        results = run_tasks(
            task,
            jobs,
            workers=max(1, int(workers or 1)),
            bar=bar,
            ordered=ordered,
            dask=dask,
            dask_processes=dask_processes,
            count=lambda r: r.n_seen,
            name=name,
        )
        for _, result in results:
            if result.error is not None:
                if not skip_bad or result.skip_record is None:
                    path, reason, *where = result.error
                    if not skip_bad:  # a bad frame or segment: the rest can be converted
                        reason += "; --skip-bad converts the rest and records what it skipped"
                    raise InputError(path, reason, *where)
                report.skipped.append(result.skip_record)
                report.skipped_parts.append(result.skip_record)
                continue
            writer.publish(result.staged)
            report.parts_written += 1
            report.frames_written += result.n_frames
            report.skipped += result.skipped
            report.empty_views += result.empty_views
            report.parts.append({"part": result.part, "n_frames": result.n_frames, **result.stats})
    finally:
        if results is not None:
            # stop the runner first: cancel what has not started, wait for the worker processes' running
            # parts (dask cannot interrupt a running task: its staged part is left for the next writer to
            # remove), then remove every staged part of this run nobody published
            results.close()
        writer.remove_staged()
