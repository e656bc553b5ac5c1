"""Adding a label set to a committed store: ``labels/<name>/`` in every part, then a new manifest.

Label sets are a cache keyed by their configuration (:attr:`LabelConfig.key`). Adding one is the conversion
loop (:mod:`occdata.pipeline.loop`) over the store's parts: it opens the store's writer (its lock), stages the
set's arrays part by part, frame by frame (:meth:`PartBuilder.label_set
<occdata.store.parts.PartBuilder.label_set>`: ``zarr/labels/<name>`` with a ``label.json`` of its key and
checksums), publishes each with an atomic rename, and finally commits a new manifest revision
(:meth:`StoreWriter.commit_label_set <occdata.store.writer.StoreWriter.commit_label_set>`). Until then nothing
is visible: readers that opened the manifest before keep seeing the old sets, and an interrupted run resumes
at the first part without the set.

With ``workers > 1`` the parts are tasks of worker processes started by ``forkserver`` (never ``fork``: they
would inherit the lock's open file and keep the store locked after the main process died); a task stages its
part only, the lock holder publishes it, so a worker orphaned by a killed main process publishes nothing.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.pipeline.loop import ConvertReport, PartResult, fill_part, refuse_other_config, run_parts
from occdata.store import manifest as mf
from occdata.store.parts import PartBuilder
from occdata.store.reader import Store
from occdata.store.specs import ArraySpec, SpecTable
from occdata.store.writer import StoreWriter

__all__ = ["add_label_set"]


def add_label_set(
    store: Store,
    name: str,
    config: LabelConfig,
    compute: Callable[[Store, int], dict[str, np.ndarray]],
    workers: int = 1,
    progress: Callable[[int], object] | None = None,
    specs: Iterable[ArraySpec] = (),
    durable: bool = True,
) -> bool:
    """Compute label set ``name`` for every frame of ``store`` and add it to the store.

    Parameters
    ----------
    store : the store, opened at its current manifest; refreshed afterwards, so that it serves the new set.
    name : the new set's name.
    config : its configuration.
    compute : ``compute(store, i)`` -> ``{"depth_index": ..., "voxel_occupancy": ...}`` (names without the
        ``labels/<name>/`` prefix; the prefix is accepted too) for frame i; the same names for every frame.
    workers : processes; parts are spread over them. With more than one, ``compute`` is pickled to worker
        processes started by ``forkserver``: a module-level function or a ``functools.partial`` of one.
    progress : called with the number of frames finished (e.g. ``tqdm(...).update``), per frame.
    specs : array specs beyond the defaults (``labels/*/depth_index``, ``labels/*/voxel_occupancy``).
    durable : fsync what is published.

    Returns
    -------
    True if the set was added; False if the store has a set of that name and configuration already.

    Raises
    ------
    StoreError
        A set of that name with another configuration; another writer holds the lock; the store changed since
        ``store`` was opened (refresh it); arrays that do not fit their specs; ``workers > 1`` with a
        ``compute`` that cannot be pickled.
    """
    mf.check_label_set_name(name)
    if not isinstance(config, LabelConfig):
        raise StoreError(f"label set {name!r}: expected a LabelConfig, got {type(config).__name__}")
    _check_conflict(store.manifest, name, config, store.root)
    if name in store.manifest["label_sets"]:
        return False
    specs = tuple(specs)
    SpecTable(specs)  # refuse what is not an ArraySpec before any work
    with StoreWriter(store.root, dataset=store.dataset, durable=durable) as writer:
        current = writer.committed
        if current is None or _frames_layout(current) != _frames_layout(store.manifest):
            raise StoreError(
                f"{store.root} was committed again since this Store was opened; call refresh() and try again"
            )
        _check_conflict(current, name, config, store.root)
        if name in current["label_sets"]:
            store.refresh()
            return False
        todo = []
        for p, part in enumerate(current["parts"]):
            if not part["n_frames"]:
                continue
            if writer.label_set_done(part["name"], name, config.key):  # by an interrupted earlier run
                if progress is not None:
                    progress(part["n_frames"])
                continue
            todo.append(p)
        parallel = workers is not None and workers > 1 and len(todo) > 1
        if parallel:
            _check_picklable(compute, name)
        jobs = [LabelPartJob(store, name, config, compute, specs, durable, p) for p in todo]
        bar = _Bar(progress) if progress is not None else None
        run_parts(writer, label_part, jobs, ConvertReport(), bar=bar, workers=int(workers) if parallel else 1)
        writer.commit_label_set(name, config)
    store.refresh()
    return True


@dataclass(frozen=True)
class LabelPartJob:
    """A task's job: label set ``name`` (``config``) of part ``p`` of ``store``, each frame's labels from
    ``compute(store, i)``; staged with ``specs``, fsynced if ``durable``. Pickled to worker processes."""

    store: Store
    name: str
    config: LabelConfig
    compute: Callable[[Store, int], dict[str, np.ndarray]]
    specs: tuple
    durable: bool
    p: int


@dataclass(frozen=True)
class LabelFrame:
    """One frame of a label part, as :func:`~occdata.pipeline.loop.fill_part` makes it: its labels are its
    record; a failure propagates (no frame of a committed store is skipped)."""

    job: LabelPartJob
    i: int

    def record(self) -> dict[str, np.ndarray]:
        out = self.job.compute(self.job.store, self.i)
        where = f"label set {self.job.name!r}, frame {self.i}"
        if not isinstance(out, dict):
            raise StoreError(f"{where}: compute() must return a dict of arrays, got {type(out).__name__}")
        if not out:
            raise StoreError(f"{where}: compute() returned no arrays")
        return out

    bad = None


def label_part(job: LabelPartJob, progress: Callable[[int], object] | None = None) -> PartResult:
    """A task of the loop: compute one part's label set into a staging folder of the part (not published:
    the lock holder does that)."""
    part = job.store.manifest["parts"][job.p]
    start, n = part["frame_start"], part["n_frames"]
    builder = PartBuilder.label_set(
        job.store.root / part["path"],
        part["name"],
        job.name,
        job.config,
        specs=job.specs,
        frame_start=start,
        durable=job.durable,
    )
    frames = (LabelFrame(job, i) for i in range(start, start + n))
    return fill_part(builder, frames, skip_bad=False, progress=progress)


def _check_conflict(manifest: dict, name: str, config: LabelConfig, root) -> None:
    refuse_other_config(manifest, name, config, root, advice="choose another name for this configuration")


def _frames_layout(manifest: dict) -> tuple:
    return manifest["generation"], tuple((p["name"], p["n_frames"]) for p in manifest["parts"])


class _Bar:
    """A progress callback as the runner's bar."""

    def __init__(self, progress: Callable[[int], object]):
        self.update = progress


def _check_picklable(compute: Callable, name: str) -> None:
    try:
        pickle.dumps(compute)
    except Exception as e:
        raise StoreError(
            f"label set {name!r}: with workers > 1, compute must be picklable (a module-level function or a "
            f"functools.partial of one), got {compute!r} ({type(e).__name__}: {e})"
        ) from None
