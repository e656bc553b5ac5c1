"""One conversion, whatever the dataset: a :class:`Source` says what its data is, :func:`convert` makes the store.

The KITTI and Waymo converters differ only in their source (``occdata.converters.kitti.convert.KittiSource``,
``occdata.converters.waymo.convert.WaymoSource``) and in how they plan its parts (a list of :class:`Part`, made
before any work so that a converter can say what it found, e.g. KITTI's split rule, and refuse an empty plan).
The steps are the conversion loop's (:mod:`.loop`):

1. refuse a store that holds a finished conversion of another source (:func:`~.loop.refuse_other_source`),
   before its folder is touched;
2. open the store's :class:`~occdata.store.StoreWriter` and refuse to continue a committed store with other
   options (:func:`~.loop.check_committed`: the label set's configuration and the source's
   :meth:`Source.committed_options`);
3. keep the planned parts not published yet, each published one checked by :meth:`Source.check_reused`
   (:func:`~.loop.unpublished_parts`); a finished store is left as it is;
4. make every part in a task (:func:`make_part`, on :func:`~.loop.run_parts`' runner: here, in worker processes
   or on dask): the source's samples of the part, each made into a record, staged frame by frame
   (:func:`~.loop.fill_part`); published as they arrive, the progress bar moving per sample;
5. commit, with the source's :meth:`Source.commit_extra` in the manifest.

A task's job is a :class:`PartJob`: the source (a frozen dataclass of plain values), the part, the label sets,
``skip_bad`` and the store's folder; it is pickled to worker processes and dask workers.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from occdata.errors import InputError
from occdata.labels.config import LabelConfig
from occdata.pipeline.loop import (
    BadFrame,
    ConvertReport,
    PartResult,
    Sample,
    check_committed,
    fill_part,
    refuse_other_source,
    run_parts,
    unpublished_parts,
)
from occdata.progress import progress_bar
from occdata.store import PartBuilder, StoreWriter

__all__ = ["Part", "PartJob", "Sample", "Source", "convert", "make_part"]


@dataclass(frozen=True)
class Part:
    """One planned part of a store.

    Attributes
    ----------
    name : the part's name in the store (``<split>-NNNN``, ``<split>-<segment>``).
    items : what the source converts into it (its frames, or its segment), as the source plans them.
    n_samples : the samples it is expected to hold (the progress bar's share; 0 if unknown).
    """

    name: str
    items: Any
    n_samples: int


class Source(Protocol):
    """What a dataset's converter supplies to :func:`convert`.

    Attributes
    ----------
    dataset : the store's dataset ("kitti", "waymo").
    root : the source folder, resolved, as the manifest records it.
    kind : the source in a word or two (:func:`~.loop.source_kind`: "kitti", "waymo v1").
    unit : what the progress bar counts ("frame", "sample").
    ordered : publish the parts in plan order (the first bad part in plan order is the one reported), else as
        they finish.
    """

    dataset: str
    root: str
    kind: str
    unit: str
    ordered: bool

    def committed_options(self) -> Mapping[str, tuple[Any, ...]]:
        """The manifest's ``extra`` entries a continued store must hold (see :func:`~.loop.check_committed`)."""

    def check_reused(self, writer: StoreWriter, part: Part) -> None:
        """Raise OccDataError if the published ``part`` does not hold what this run would write into it."""

    def builder_options(self) -> Mapping[str, Any]:
        """Keyword arguments of :meth:`PartBuilder.frames` beyond the part and its label sets (``specs``)."""

    def samples(self, part: Part, label_sets: Mapping[str, LabelConfig]) -> Iterable[Sample]:
        """The part's samples, in order (in the part's task); iterating raises InputError when the part's
        input cannot be read at all."""

    def bad_part(self, part: Part, error: InputError) -> BadFrame:
        """How a part whose input cannot be read at all is reported: its error and skip record."""

    def check_written(self, writer: StoreWriter, report: ConvertReport) -> None:
        """Raise before the commit if what was written is no store (e.g. every Waymo segment was bad)."""

    def commit_extra(self) -> dict:
        """The manifest's ``extra``: where the data came from and how it was converted."""


@dataclass(frozen=True)
class PartJob:
    """The job of one part's task (picklable: the process pool and dask send it to their workers).

    Attributes
    ----------
    source : the source (a frozen dataclass of plain values).
    part : the part to make.
    label_sets : name -> configuration of the label sets its records hold.
    skip_bad : leave bad samples out (else the first one fails the part).
    store_root : the store's folder, absolute (the task may run in another process).
    """

    source: Source
    part: Part
    label_sets: Mapping[str, LabelConfig]
    skip_bad: bool
    store_root: str


def make_part(job: PartJob, progress: Callable[[int], object] | None = None) -> PartResult:
    """Make one part and stage it in the store (the task of :func:`convert`; runs wherever the runner puts it).

    Bad input is returned, not raised, so that it reaches the writer's process intact.

    Returns
    -------
    The part's :class:`~.loop.PartResult`; its ``stats`` hold ``seconds`` (the task's own time),
    ``cpu_seconds`` (the CPU time of the process that ran it, all its threads, during the task: the figure that
    other jobs on the machine do not inflate) and ``pid`` (that process), for throughput figures. A part whose
    input cannot be read at all has ``skip_record`` set: with ``skip_bad`` it is left out.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    source, part = job.source, job.part
    whole: list[BadFrame] = []

    def bad_input(e: InputError) -> tuple:
        whole.append(source.bad_part(part, e))
        return whole[0].error

    # frame by frame into the part's files: a task holds one decoded frame, not the part
    builder = PartBuilder.frames(
        job.store_root, part.name, dataset=source.dataset, label_sets=job.label_sets, **source.builder_options()
    )
    samples = source.samples(part, job.label_sets)
    out = fill_part(builder, samples, skip_bad=job.skip_bad, progress=progress, bad_input=bad_input)
    if whole:  # with skip_bad the part is left out, and retried by the next run
        out.skip_record = whole[0].skipped
    out.stats = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0, "pid": os.getpid()}
    return out


def convert(
    source: Source,
    parts: Sequence[Part],
    store_root: str | os.PathLike,
    *,
    label_set: str,
    config: LabelConfig,
    report: ConvertReport | None = None,
    workers: int = 1,
    dask: str | None = None,
    dask_processes: bool = True,
    overwrite: bool = False,
    skip_bad: bool = False,
    progress: bool = True,
) -> ConvertReport:
    """Convert ``source`` into the store at ``store_root`` (see the module docstring).

    Parameters
    ----------
    source : the dataset's source.
    parts : its planned parts, in store order.
    store_root : the store folder to write.
    label_set, config : the label set the records hold, and its configuration.
    report : the report to fill (a source's plan may have noted skipped frames in it already).
    workers : processes making parts (1: this process; with ``dask="local"``: the local cluster's workers).
    dask : a dask.distributed scheduler address, or "local"; the workers must see ``store_root`` at its path.
    dask_processes : the local cluster's workers are processes (else threads of this process).
    overwrite : replace an existing store (the old one stays readable until the new one commits).
    skip_bad : convert the rest when a sample or a part's input is bad, and record what was skipped.
    progress : show a progress bar on stderr.

    Raises
    ------
    InputError
        Bad input without ``skip_bad``, naming the file, the part and the record; parts published before stay
        published for a resumed run, nothing is committed.
    OccDataError
        A store holding another source, or continued with other options.
    """
    t0 = time.perf_counter()
    report = report if report is not None else ConvertReport()
    label_sets = {label_set: config}
    refuse_other_source(store_root, source.dataset, source.root, source.kind, overwrite)
    with StoreWriter(store_root, dataset=source.dataset, overwrite=overwrite) as writer:
        check_committed(writer, label_set, config, source.committed_options())
        planned = [(p.name, p) for p in parts]
        todo = unpublished_parts(writer, planned, report, lambda _name, p: source.check_reused(writer, p))
        if todo is None:
            report.seconds = time.perf_counter() - t0
            return report  # a finished store: nothing to write, nothing to commit
        store = os.path.abspath(writer.root)  # tasks may run in other processes
        jobs = [PartJob(source, part, label_sets, skip_bad, store) for _, part in todo]
        total = sum(part.n_samples for _, part in todo)
        desc = f"convert {source.dataset}"
        with progress_bar(total=total, unit=source.unit, desc=desc, enabled=progress) as bar:
            run_parts(
                writer,
                make_part,
                jobs,
                report,
                bar=bar,
                skip_bad=skip_bad,
                workers=workers,
                ordered=source.ordered,
                dask=dask,
                dask_processes=dask_processes,
                name=lambda job: f"{source.dataset}-{job.part.name}",
            )
        source.check_written(writer, report)
        writer.commit(
            label_sets=label_sets, default_label_set=label_set, skipped=report.skipped, extra=source.commit_extra()
        )
    report.seconds = time.perf_counter() - t0
    return report
