"""Parts written elsewhere, then adopted: how workers write a store's parts in parallel.

:meth:`StoreWriter.write_part <occdata.store.writer.StoreWriter.write_part>` writes a part in the process
holding the store's lock. To spread the work, any process or dask task that sees the store's file system
(at the same path) can instead write a COMPLETE part with :func:`write_scratch_part`:

* the part's files (tables, arrays) and its ``part.json`` (description, digests of every file) are written
  into a private scratch folder inside the store, ``STORE/.staging-scratch-<part>-<pid>-<random>``, checked
  against the schema and the specs exactly as ``write_part`` checks them (the bytes are the same);
* the store's lock is not taken: many tasks write scratch parts at once, each into its own folder;
* a small, picklable :class:`ScratchPart` comes back (names and counts, no frame data).

The lock holder then calls :meth:`StoreWriter.adopt_part <occdata.store.writer.StoreWriter.adopt_part>`: it
checks the part (a scratch folder of this store, ``part.json`` present, the part's name, schema version and
dataset, every file listed in ``part.json`` present with its size and no file unlisted; optionally the
checksums) and publishes it with ONE atomic rename into the writer's current generation, where
:meth:`~occdata.store.writer.StoreWriter.has_part` sees it from then on. The scratch folder lives on the
store's file system, so the rename moves no byte, and a part is either published whole or not at all.

Nothing is ever read from a scratch folder by a reader of the store. Scratch folders nobody adopted (a task
that failed, a run that crashed or was interrupted) are staging leftovers: a new
:class:`~occdata.store.writer.StoreWriter` removes them when it opens, and
:meth:`~occdata.store.writer.StoreWriter.remove_scratch` removes them at the end of a run (only the lock
holder may: a scratch folder of a running task would otherwise vanish under it).

>>> sp = write_scratch_part(store_root, "train-0003", records, dataset="kitti")  # doctest: +SKIP
>>> writer.adopt_part(sp)  # in the process holding the StoreWriter               # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.store import manifest as mf
from occdata.store.atomic import SCRATCH_PREFIX, STAGING_PREFIX, fsync_tree, remove_tree, staging_name
from occdata.store.specs import ArraySpec, SpecTable
from occdata.store.writer import FrameRecord, looks_like_store, write_part_files

__all__ = ["SCRATCH_PREFIX", "ScratchPart", "write_scratch_part"]


@dataclass(frozen=True)
class ScratchPart:
    """A complete part written by :func:`write_scratch_part`, waiting to be adopted.

    Attributes
    ----------
    store_root : the store (absolute path).
    part : the part's name.
    path : the scratch folder holding the part's files and ``part.json`` (absolute path, inside
        ``store_root``).
    dataset : the dataset the part's tables were checked for.
    n_frames, n_objects : rows of the part's frames and objects tables.
    skipped : the frames recorded as skipped in ``part.json``.
    durable : whether the folder was fsynced (else :meth:`StoreWriter.adopt_part` of a durable writer does).
    """

    store_root: str
    part: str
    path: str
    dataset: str
    n_frames: int
    n_objects: int = 0
    skipped: tuple = field(default_factory=tuple)
    durable: bool = True


def write_scratch_part(
    store_root: str | os.PathLike,
    part_name: str,
    records: Sequence[FrameRecord],
    *,
    dataset: str,
    specs: Iterable[ArraySpec] = (),
    skipped: Iterable[Mapping] = (),
    label_sets: Mapping[str, LabelConfig] | None = None,
    durable: bool = True,
) -> ScratchPart:
    """Write a complete part into a new scratch folder of the store, without taking the store's lock.

    Runs in any process (a worker, a dask task on another machine) that sees ``store_root`` at this path;
    the process holding the store's writer publishes the part with
    :meth:`~occdata.store.writer.StoreWriter.adopt_part`.

    Parameters
    ----------
    store_root : the store's folder; a :class:`~occdata.store.writer.StoreWriter` has opened it (it exists).
    part_name : the part's name (see :meth:`StoreWriter.write_part <occdata.store.writer.StoreWriter.write_part>`).
    records : the part's FrameRecords, in frame order; none for a part whose frames were all skipped.
    dataset : the dataset's name, which selects the schema the tables are checked against.
    specs : array specs beyond :data:`~occdata.store.specs.DEFAULT_SPECS` (the writer's own specs are not
        known here: give every spec the records need).
    skipped, label_sets : as for ``write_part``: recorded in ``part.json``.
    durable : fsync every file and folder of the part before returning, so that adopting it is one rename.

    Returns
    -------
    The :class:`ScratchPart` to hand to ``adopt_part`` (small and picklable).

    Raises
    ------
    StoreError
        ``store_root`` is not a store's folder, the part name is invalid, or a record does not fit (naming the
        part, frame and column); the scratch folder is removed then.
    """
    if not isinstance(dataset, str) or not dataset:
        raise StoreError(f"dataset must be a non-empty name, got {dataset!r}")
    mf.check_part_name(part_name)
    root = Path(os.path.abspath(store_root))
    if not root.is_dir() or not looks_like_store(root):
        raise StoreError(
            f"cannot write a scratch part into {root}: not a store's folder (open a StoreWriter on it first; "
            "every worker must see the store at the same path)"
        )
    folder = root / staging_name(SCRATCH_PREFIX[len(STAGING_PREFIX) :] + part_name)
    folder.mkdir()
    try:
        keys = {name: config.key for name, config in (label_sets or {}).items()}
        info = write_part_files(
            folder, part_name, list(records), dataset, SpecTable(specs), [dict(s) for s in skipped], keys
        )
        if durable:
            fsync_tree(folder)
    except BaseException:
        remove_tree(folder)
        raise
    return ScratchPart(
        store_root=os.fspath(root),
        part=part_name,
        path=os.fspath(folder),
        dataset=dataset,
        n_frames=int(info["n_frames"]),
        n_objects=int(info["counts"]["objects"]),
        skipped=tuple(info["skipped"]),
        durable=durable,
    )
