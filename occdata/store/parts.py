"""Staged parts: what a store is made of, built anywhere, then published by the store's one writer.

A store grows by parts. A *frames part* holds some frames (tables, arrays, ``part.json``); a *label-set part*
holds one label set of a published part (``zarr/labels/<set>/``, ``label.json``). Both are built the same way,
by a :class:`PartBuilder`, frame by frame into a staging folder on the store's own file system, without the
store's lock, in any process that sees the store's folder at the same path (a worker process, a dask task on
another machine):

* each frame is checked against the specs and the schema when it is added, and its arrays are encoded into
  the part's shard files right away (:class:`~occdata.store.arrays.ArrayStreams`), so memory holds one frame,
  not the part (a Waymo segment is ~1.7 GB decoded);
* :meth:`PartBuilder.finish` writes the tables (frames part) and the description, with the size and sha256
  of every other file, fsyncs the folder and returns a small, picklable :class:`StagedPart`;
* the process holding the :class:`~occdata.store.writer.StoreWriter` publishes it
  (:meth:`~occdata.store.writer.StoreWriter.publish`: checked, then ONE atomic rename) and later commits.

Where staging folders live: a frames part in ``STORE/.staging-scratch-<part>-<pid>-<random>``, a label-set
part in ``<published part>/.staging-label-<set>-<pid>-<random>``. Nothing reads them but the writer; those
nobody published (a failed task, a crashed run) are leftovers the next writer removes.

>>> with PartBuilder.frames(store_root, "train-0003", dataset="kitti") as part:  # doctest: +SKIP
...     for record in records:
...         part.add(record)
...     staged = part.finish(skipped=[])
>>> writer.publish(staged)  # in the process holding the StoreWriter              # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.store import manifest as mf
from occdata.store.arrays import ArrayStreams, open_group
from occdata.store.atomic import (
    SCRATCH_PREFIX,
    STAGING_PREFIX,
    atomic_write_json,
    file_digests,
    fsync_tree,
    remove_tree,
    staging_name,
)
from occdata.store.schema import check_arrays, check_table, conform_table
from occdata.store.specs import ArraySpec, SpecTable, label_array_name
from occdata.store.tables import (
    concat,
    table_from_columns,
    table_from_rows,
    value_counts,
    with_columns_first,
    write_table,
)

__all__ = ["FRAMES", "LABEL_SET", "FrameRecord", "PartBuilder", "StagedPart", "build_part"]

FRAMES = "frames"
LABEL_SET = "label_set"

FrameRecord = Mapping
"""One frame of a frames part: ``{"frame": row, "calibration": row, "objects": columns or Table, "arrays":
name -> array}`` (see :meth:`PartBuilder.add`)."""

_RECORD_KEYS = {"frame", "calibration", "objects", "arrays"}
_PART_TABLE_SKIP = ("frame_index",)  # added at commit, when the parts' order is known


@dataclass(frozen=True)
class StagedPart:
    """A complete part in a staging folder of the store, waiting to be published.

    Attributes
    ----------
    kind : :data:`FRAMES` or :data:`LABEL_SET`.
    store_root : the store (absolute path).
    part : the part's name (of the frames part, or of the published part the label set belongs to).
    path : the staging folder (absolute path, inside the store).
    dataset : the dataset the tables were checked for (frames parts; "" for a label set).
    label_set : the label set's name (label-set parts; "" for frames).
    key : the label set's configuration key (label-set parts).
    n_frames, n_objects : frames and objects of the part.
    skipped : frames left out of a frames part, as recorded in ``part.json``.
    durable : whether the folder was fsynced (else a durable writer does it when publishing).
    """

    kind: str
    store_root: str
    part: str
    path: str
    dataset: str = ""
    label_set: str = ""
    key: str = ""
    n_frames: int = 0
    n_objects: int = 0
    skipped: tuple = field(default_factory=tuple)
    durable: bool = True

    @property
    def description(self) -> str:
        """The name of the file describing the part: ``part.json`` or ``label.json``."""
        return mf.PART_JSON if self.kind == FRAMES else mf.LABEL_JSON


class PartBuilder:
    """One part, built frame by frame into a new staging folder of the store (see the module docstring).

    Make one with :meth:`frames` or :meth:`label_set`. Used as a context manager, an exception (or leaving it
    without :meth:`finish`) removes the staging folder.

    Raises
    ------
    StoreError
        From the constructors: not a store's folder, an invalid name. From :meth:`add` and :meth:`finish`:
        a frame that does not fit (naming the part, frame and column).
    """

    def __init__(
        self,
        kind: str,
        folder: Path,
        store_root: Path,
        part_name: str,
        lookup,
        where: str,
        attrs: dict,
        durable: bool,
        *,
        dataset: str = "",
        label_set_keys: Mapping[str, str] | None = None,
        label_set_name: str = "",
        config: LabelConfig | None = None,
        frame_start: int = 0,
    ):
        # the keywords are one kind's: a frames part's dataset and label-set keys, a label set's name,
        # configuration and first frame (given by the constructor of that kind, :meth:`frames` / :meth:`label_set`)
        self.kind, self.folder, self.root, self.part_name = kind, folder, store_root, part_name
        self.where, self.durable = where, durable
        self.dataset, self.label_set_keys = dataset, dict(label_set_keys or {})
        self.label_set_name, self.config, self.frame_start = label_set_name, config, int(frame_start)
        self.frame_rows: list[Mapping] = []
        self.calib_rows: list[dict] = []
        self.object_tables: list[pa.Table] = []
        self.frame_ids: list[str] = []
        self._done = False
        folder.mkdir()
        try:
            group = open_group(folder if kind == LABEL_SET else folder / mf.ZARR_DIR, mode="w")
            group.attrs["occdata"] = attrs
            if kind == FRAMES:
                group.require_group("labels")
            self.arrays = ArrayStreams(group, lambda name: lookup(name, self.where), where)
        except BaseException:
            remove_tree(folder)
            raise

    # ------------------------------------------------------------------ the two kinds

    @classmethod
    def frames(
        cls,
        store_root: str | os.PathLike,
        part_name: str,
        *,
        dataset: str,
        specs: Iterable[ArraySpec] = (),
        label_sets: Mapping[str, LabelConfig] | None = None,
        durable: bool = True,
    ) -> PartBuilder:
        """A frames part of ``store_root`` (a store a :class:`StoreWriter` has opened).

        Parameters
        ----------
        store_root : the store's folder, seen at this path by every worker.
        part_name : the part's name, e.g. "train-0003" or a Waymo segment's (see
            :func:`~occdata.store.manifest.check_part_name`); parts are ordered by name in the store.
        dataset : the dataset's name, which selects the schema the tables are checked against.
        specs : array specs beyond :data:`~occdata.store.specs.DEFAULT_SPECS`.
        label_sets : the configuration of each label set the frames hold; ``part.json`` records their keys
            (``label_set_keys``), so that a resumed run can refuse parts made with another configuration.
        durable : fsync every file and folder of the part in :meth:`finish`.
        """
        if not isinstance(dataset, str) or not dataset:
            raise StoreError(f"dataset must be a non-empty name, got {dataset!r}")
        mf.check_part_name(part_name)
        root = Path(os.path.abspath(store_root))
        if not root.is_dir() or not mf.looks_like_store(root):
            raise StoreError(
                f"cannot stage part {part_name!r} in {root}: not a store's folder (open a StoreWriter on it "
                "first; every worker must see the store at the same path)"
            )
        folder = root / staging_name(SCRATCH_PREFIX[len(STAGING_PREFIX) :] + part_name)
        attrs = {"part": part_name, "schema_version": mf.SCHEMA_VERSION}
        keys = {name: config.key for name, config in (label_sets or {}).items()}
        where = f"part {part_name!r}"
        return cls(
            FRAMES, folder, root, part_name, SpecTable(specs), where, attrs, durable,
            dataset=dataset, label_set_keys=keys,
        )  # fmt: skip

    @classmethod
    def label_set(
        cls,
        part_dir: str | os.PathLike,
        part_name: str,
        name: str,
        config: LabelConfig,
        *,
        specs: Iterable[ArraySpec] = (),
        frame_start: int = 0,
        durable: bool = True,
    ) -> PartBuilder:
        """Label set ``name`` (configuration ``config``) of the published part ``part_name`` at ``part_dir``.

        :meth:`add` then takes one frame's label arrays, named without the ``labels/<name>/`` prefix (the
        prefix is accepted too), in the part's frame order; ``frame_start`` is the store's index of the
        part's first frame (for messages).
        """
        mf.check_label_set_name(name)
        if not isinstance(config, LabelConfig):
            raise StoreError(f"label set {name!r}: expected a LabelConfig, got {type(config).__name__}")
        part_dir = Path(os.path.abspath(part_dir))
        if not (part_dir / mf.PART_JSON).is_file():
            raise StoreError(f"cannot stage label set {name!r} in {part_dir}: not a published part")
        prefix = f"labels/{name}/"
        table = SpecTable(specs)
        where = f"label set {name!r}, part {part_name!r}"
        attrs = {"label_set": name, "key": config.key, "config": config.to_dict()}
        folder = part_dir / staging_name(f"label-{name}")
        root = part_dir.parents[2]  # STORE/gen-NNNN/parts/<part>

        def lookup(array: str, at: str) -> ArraySpec:
            return table(prefix + array, at)

        return cls(
            LABEL_SET, folder, root, part_name, lookup, where, attrs, durable,
            label_set_name=name, config=config, frame_start=frame_start,
        )  # fmt: skip

    # ------------------------------------------------------------------ frames

    def add(self, item: FrameRecord | Mapping[str, np.ndarray]) -> None:
        """Check one frame and write its arrays.

        Parameters
        ----------
        item : a frames part: a FrameRecord, a dict with ``"frame"`` (frame-table row: column -> value; numpy
            arrays become flattened matrix columns), ``"calibration"`` (calibration row, same rules),
            ``"objects"`` (dict of equal-length columns, M rows, M may be 0; or a pyarrow Table; or None) and
            ``"arrays"`` (name -> numpy array; kinds and dtypes from the specs); every frame of a part has the
            same columns and arrays. A label-set part: name -> array.

        Raises
        ------
        StoreError
            The frame does not fit: nothing of it is kept, and the next may follow. Any other error while its
            arrays are written leaves the part broken: later calls raise, and the folder is removed.
        """
        if self._done:
            raise StoreError(f"{self.where}: the part is finished already")
        k = self.arrays.n_frames
        if self.kind == LABEL_SET:
            prefix = f"labels/{self.label_set_name}/"
            if not isinstance(item, Mapping):
                raise StoreError(f"{self.where}: a frame's labels are a dict of arrays, got {type(item).__name__}")
            if not item:
                raise StoreError(f"{self.where}: no label arrays given")
            arrs = {a[len(prefix) :] if a.startswith(prefix) else a: v for a, v in item.items()}
            self.arrays.add(self.arrays.check(arrs, f"{self.where}, frame {self.frame_start + k}"))
            return
        if not isinstance(item, Mapping) or not {"frame", "arrays"} <= set(item) or set(item) - _RECORD_KEYS:
            got = sorted(item) if isinstance(item, Mapping) else type(item).__name__
            raise StoreError(
                f"{self.where}, frame {k}: a FrameRecord is a dict with keys frame, calibration, objects, arrays; "
                f"got {got}"
            )
        fid = str(item["frame"].get("frame_id", ""))
        at = f"{self.where}, frame {k} ({fid})"
        checked = self.arrays.check(item["arrays"], at)
        t = table_from_columns(item.get("objects"), at)
        if "frame_id" not in t.column_names:
            t = t.append_column("frame_id", pa.array([fid] * t.num_rows, type=pa.string()))
        calib = dict(item.get("calibration") or {})
        calib.setdefault("frame_id", fid)
        self.arrays.add(checked)
        self.frame_rows.append(item["frame"])
        self.calib_rows.append(calib)
        self.object_tables.append(t)
        self.frame_ids.append(fid)

    # ------------------------------------------------------------------ the end

    def finish(self, skipped: Iterable[Mapping] = (), empty_views: Iterable[Mapping] = ()) -> StagedPart:
        """Write the rest of the part and its description; return the :class:`StagedPart` to publish.

        ``skipped``: frames left out of a frames part (e.g. ``{"frame_id", "split", "reason"}``), recorded in
        ``part.json`` and gathered into the manifest at commit. ``empty_views``: frames of the part with no
        LiDAR point in view (:mod:`occdata.pipeline.empty_views`), likewise (``part.json`` has the entry only
        when there is one).
        """
        if self._done:
            raise StoreError(f"{self.where}: the part is finished already")
        self._done = True
        try:
            if self.kind == FRAMES:
                info = self._finish_frames([dict(s) for s in skipped], [dict(v) for v in empty_views])
            else:
                info = self._finish_label_set()
            if self.durable:
                fsync_tree(self.folder)
        except BaseException:
            self.abort()
            raise
        return StagedPart(
            kind=self.kind,
            store_root=os.fspath(self.root),
            part=self.part_name,
            path=os.fspath(self.folder),
            dataset=self.dataset,
            label_set=self.label_set_name,
            key="" if self.config is None else self.config.key,
            n_frames=int(info.get("n_frames", self.arrays.n_frames)),
            n_objects=int(info.get("counts", {}).get("objects", 0)),
            skipped=tuple(info.get("skipped", ())),
            durable=self.durable,
        )

    def _finish_frames(self, skipped: list[dict], empty_views: list[dict]) -> dict:
        n, where, part_name = len(self.frame_ids), self.where, self.part_name

        def book(rows: int, index) -> dict:
            return {
                "part": pa.array([part_name] * rows, type=pa.string()),
                "index_in_part": pa.array(np.asarray(index, dtype=np.int32)),
            }

        frames_t = with_columns_first(table_from_rows(self.frame_rows, where), book(n, np.arange(n)))
        calib_t = pa.table({})
        if n:
            calib_t = with_columns_first(table_from_rows(self.calib_rows, where), book(n, np.arange(n)))
        objects = [
            with_columns_first(t, book(t.num_rows, np.full(t.num_rows, k))) for k, t in enumerate(self.object_tables)
        ]
        objects_t = concat(objects, where) if objects else pa.table({})
        tables = {}
        for name, t in (("frames", frames_t), ("calibration", calib_t), ("objects", objects_t)):
            if n:
                t = conform_table(t, name, self.dataset, where)
                check_table(t, name, self.dataset, where, skip=_PART_TABLE_SKIP)
            tables[name] = t
            write_table(t, self.folder / mf.TABLE_FILES[name])
        descs = self.arrays.finish()
        check_arrays(descs, where)
        info = {
            "schema_version": mf.SCHEMA_VERSION,
            "part": part_name,
            "dataset": self.dataset,
            "n_frames": n,
            "frame_ids": list(self.frame_ids),
            "splits": value_counts(tables["frames"], "split") if n else {},
            "counts": {"frames": n, "objects": tables["objects"].num_rows},
            "arrays": descs,
            "label_sets": sorted({lab[0] for a in descs if (lab := label_array_name(a))}),
            "label_set_keys": dict(self.label_set_keys),
            "skipped": mf.merge_skipped(skipped),
            "created": mf.creation_info(),
        }
        if empty_views:
            info["empty_views"] = mf.merge_skipped(empty_views)
        info["files"] = file_digests(self.folder)
        atomic_write_json(self.folder / mf.PART_JSON, info, durable=False)  # finish() fsyncs the folder
        return info

    def _finish_label_set(self) -> dict:
        name, config = self.label_set_name, self.config
        descs = self.arrays.finish()
        check_arrays({f"labels/{name}/{a}": d for a, d in descs.items()}, self.where)
        info = {
            "label_set": name,
            "key": config.key,
            "config": config.to_dict(),
            "arrays": descs,
            "files": file_digests(self.folder),
        }
        atomic_write_json(self.folder / mf.LABEL_JSON, info, durable=False)
        return info

    def abort(self) -> None:
        """Close the shard files and remove the staging folder (nothing of the part is left)."""
        self._done = True
        self.arrays.abort()
        remove_tree(self.folder)

    def __enter__(self) -> PartBuilder:
        return self

    def __exit__(self, *exc) -> None:
        if not self._done:
            self.abort()


def build_part(builder: PartBuilder, frames: Iterable, skipped: Iterable[Mapping] = ()) -> StagedPart:
    """Add every frame of ``frames`` (consumed one at a time) to ``builder`` and finish it; on an error the
    staging folder is removed."""
    with builder:
        for item in frames:
            builder.add(item)
        return builder.finish(skipped)
