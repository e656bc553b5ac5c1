"""Writing a store: staged parts published atomically, then one commit that makes them visible.

A :class:`StoreWriter` holds the store's lock from creation to :meth:`~StoreWriter.close`; it is the one
process that changes what a reader can see. Parts are built anywhere (:mod:`occdata.store.parts`: a worker
process or a dask task that sees the store's folder builds a :class:`~occdata.store.parts.PartBuilder` into a
staging folder inside the store, without the lock) and the writer publishes them, one path for every kind:

* :meth:`~StoreWriter.publish` checks a :class:`~occdata.store.parts.StagedPart` (a staging folder of this
  store; its description names this part, schema version and dataset or label set; the files on disk are
  exactly those it lists, each of its size) and renames it into place, so a crash never leaves a half-written
  part under its name; :meth:`~StoreWriter.has_part` tells a resumed run which parts are done;
* :meth:`~StoreWriter.commit` concatenates the parts' tables into the store's tables (new files per commit)
  and replaces ``manifest.json`` atomically with a new manifest value
  (:func:`~occdata.store.manifest.with_parts`): readers see the old store or the new one, never a mix;
  :meth:`~StoreWriter.commit_label_set` does the same for a label set added to every part of a committed
  store (:func:`~occdata.store.manifest.with_label_set`; the tables stay).

``overwrite=True`` builds the new store in a new generation folder beside the old one; the old store stays
readable until the new one commits, and its folder is removed right after. ``overwrite=False`` continues the
store as it is: a committed store gets more parts (and a new commit), an uncommitted one is resumed. Staging
folders nobody published (a crashed or interrupted run) are leftovers: the writer removes them when it opens,
and :meth:`StoreWriter.remove_staged` at the end of a run.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import pyarrow as pa

from occdata.errors import StoreError
from occdata.labels.config import LabelConfig
from occdata.store import manifest as mf
from occdata.store.atomic import (
    SCRATCH_PREFIX,
    STAGING_PREFIX,
    atomic_symlink,
    file_digest,
    fsync_dir,
    fsync_tree,
    publish_dir,
    remove_leftovers,
    remove_tree,
    sha256_file,
    staging_name,
)
from occdata.store.lock import StoreLock
from occdata.store.parts import FRAMES, LABEL_SET, FrameRecord, PartBuilder, StagedPart, build_part
from occdata.store.schema import check_table, conform_table
from occdata.store.specs import ArraySpec, SpecTable, label_array_name
from occdata.store.tables import column_types, concat, read_table, value_counts, with_columns_first, write_table

__all__ = ["FrameRecord", "StoreWriter"]


class StoreWriter:
    """The one writer of a store (see the module docstring).

    Parameters
    ----------
    root : the store folder; created if absent. An existing folder must be a store (or empty).
    dataset : the dataset's name ("kitti", "waymo", ...); selects its schema columns. A committed store
        of another dataset is refused unless ``overwrite``.
    overwrite : build a new store that replaces the old one when it commits (the old one stays readable
        until then). Nothing of an earlier, uncommitted run is reused.
    specs : :class:`ArraySpec` of arrays beyond :data:`~occdata.store.specs.DEFAULT_SPECS` (or replacing
        them); an array's kind, dtype and shape come from its spec.
    durable : fsync what is published (default). Tests on throw-away data may turn it off.

    Raises
    ------
    StoreError
        Another process writes the store (naming its pid); the folder is not a store; the dataset differs.

    Notes
    -----
    :meth:`publish`, :meth:`commit` and :meth:`commit_label_set` run in the process that created the writer;
    parts are built anywhere (:class:`~occdata.store.parts.PartBuilder`).
    """

    def __init__(
        self,
        root: str | Path,
        dataset: str,
        overwrite: bool = False,
        specs: Iterable[ArraySpec] = (),
        durable: bool = True,
    ):
        if not isinstance(dataset, str) or not dataset:
            raise StoreError(f"dataset must be a non-empty name, got {dataset!r}")
        self.root = Path(root)
        self.dataset = dataset
        self.overwrite = bool(overwrite)
        self.durable = durable
        self._specs = tuple(specs)
        SpecTable(self._specs)  # refuse what is not an ArraySpec now
        self._pid = os.getpid()
        if self.root.exists() and not self.root.is_dir():
            raise StoreError(f"cannot write a store at {self.root}: it is a file")
        if self.root.is_dir() and not mf.looks_like_store(self.root):
            raise StoreError(
                f"cannot write a store at {self.root}: the folder exists and is not a store (no "
                "manifest.json, "
                "no gen-* folder); choose an empty or new folder"
            )
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = StoreLock(self.root).acquire()
        try:
            self._open()
        except BaseException:
            self._lock.release()
            raise

    # ------------------------------------------------------------------ state

    def _open(self) -> None:
        manifest_path = self.root / mf.MANIFEST_NAME
        self.previous: dict | None = mf.read_manifest(self.root) if manifest_path.exists() else None
        gens = mf.generations(self.root)
        prev_gen = None if self.previous is None else mf.generation_number(self.previous["generation"])
        if self.previous is not None and not self.overwrite and self.previous["dataset"] != self.dataset:
            raise StoreError(
                f"{self.root} holds dataset {self.previous['dataset']!r}, not {self.dataset!r}; use "
                "overwrite=True to replace it"
            )
        if self.previous is not None and not self.overwrite:
            number = prev_gen  # continue the committed store
        elif self.previous is None and not self.overwrite and gens:
            number = gens[-1]  # resume an uncommitted first conversion
        else:
            number = max([0, *gens]) + 1  # a fresh generation
        self.generation = mf.generation_name(number)
        self.gen_dir = self.root / self.generation
        self.parts_dir = self.gen_dir / "parts"
        # anything not in use is left over from crashed or replaced runs: we hold the lock, nobody else writes
        for g in gens:
            if g != number and g != prev_gen:
                remove_tree(self.root / mf.generation_name(g))
        remove_leftovers(self.root)
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        (self.gen_dir / "tables").mkdir(exist_ok=True)
        self.cleaned = remove_leftovers(self.parts_dir)
        for p in self.parts_dir.iterdir():
            if p.is_dir():
                self.cleaned += [f"{p.name}/{n}" for n in remove_leftovers(p)]
                self.cleaned += [f"{p.name}/zarr/labels/{n}" for n in remove_leftovers(p / mf.ZARR_DIR / "labels")]
        remove_leftovers(self.gen_dir / "tables")

    def _check_open(self) -> None:
        if not self._lock.held:
            raise StoreError(f"the writer of {self.root} is closed")

    def parts(self) -> list[str]:
        """Names of the parts published in this writer's generation, sorted."""
        return sorted(p.name for p in self.parts_dir.iterdir() if (p / mf.PART_JSON).is_file())

    def has_part(self, part_name: str) -> bool:
        """Whether part ``part_name`` is published already (a resumed run skips it)."""
        mf.check_part_name(part_name)
        return (self.parts_dir / part_name / mf.PART_JSON).is_file()

    def _refuse_published(self, part_name: str) -> None:
        if self.has_part(part_name):
            raise StoreError(f"part {part_name!r} of {self.root} is published already; check has_part() first")

    def part_path(self, part_name: str) -> Path:
        """The folder of part ``part_name`` in this writer's generation (to read a published part's files)."""
        return self.parts_dir / mf.check_part_name(part_name)

    def part_info(self, part_name: str) -> dict:
        """The ``part.json`` of a published part."""
        return mf.read_json(self.parts_dir / mf.check_part_name(part_name) / mf.PART_JSON, "part description")

    def skipped(self) -> list[dict]:
        """Frames recorded as skipped in the published parts (``PartBuilder.finish(skipped=...)``)."""
        out: list[dict] = []
        for name in self.parts():
            out += self.part_info(name).get("skipped", [])
        return mf.merge_skipped(out)

    def is_committed(self) -> bool:
        """Whether this writer's generation is committed with exactly the parts it holds now (a finished
        store: nothing to write, nothing to commit)."""
        prev = self.committed
        return prev is not None and sorted(p["name"] for p in prev["parts"]) == self.parts()

    @property
    def committed(self) -> dict | None:
        """The committed manifest this writer continues (same generation), or None (a first conversion, or an
        overwrite)."""
        prev = self.previous
        return prev if prev is not None and prev["generation"] == self.generation else None

    # ------------------------------------------------------------------ parts

    def stage_part(
        self,
        part_name: str,
        specs: Iterable[ArraySpec] = (),
        label_sets: Mapping[str, LabelConfig] | None = None,
    ) -> PartBuilder:
        """A :class:`~occdata.store.parts.PartBuilder` of a frames part of this store, with the writer's specs
        and ``specs`` over them (in this process; workers make their own with ``PartBuilder.frames``)."""
        self._check_open()
        self._refuse_published(part_name)
        return PartBuilder.frames(
            self.root,
            part_name,
            dataset=self.dataset,
            specs=(*self._specs, *specs),
            label_sets=label_sets,
            durable=self.durable,
        )

    def write_part(
        self,
        part_name: str,
        frames: Iterable[FrameRecord],
        specs: Iterable[ArraySpec] = (),
        skipped: Iterable[Mapping] = (),
        label_sets: Mapping[str, LabelConfig] | None = None,
    ) -> dict:
        """Build a frames part here and publish it: :meth:`stage_part`, every frame added
        (:meth:`PartBuilder.add <occdata.store.parts.PartBuilder.add>` says what a FrameRecord holds; a
        generator keeps one frame in memory), then :meth:`publish`. A part may have no frames (all skipped):
        it is published so that a resumed run skips it.

        Returns
        -------
        The part's description (its part.json).

        Raises
        ------
        StoreError
            The part is published already, or a record does not fit (naming the part, frame and column).
        """
        return self.publish(build_part(self.stage_part(part_name, specs, label_sets), frames, skipped))

    def publish(self, staged: StagedPart, verify_checksums: bool = False) -> dict:
        """Publish a staged part, of frames or of a label set, with one atomic rename.

        The part is checked first: its folder is a staging folder of this store (a frames part: in the store's
        folder; a label set: in the published part it belongs to), its description (``part.json`` or
        ``label.json``) is there and names this part, the current schema version and this writer's dataset (or
        the label set and its key), and the files on disk are exactly those it lists, each of its listed size
        (and sha256, with ``verify_checksums``). A staged part that fails the checks is removed (it is of this
        store, and only the lock holder publishes).

        Parameters
        ----------
        staged : what :meth:`PartBuilder.finish <occdata.store.parts.PartBuilder.finish>` returned (it may come
            from another process or machine).
        verify_checksums : also hash every file against the description (reads the whole part once).

        Returns
        -------
        The part's description (its part.json or label.json).

        Raises
        ------
        StoreError
            The folder is not a staging folder of this store (it is left alone), is gone (a worker that does
            not see the store's folder at the same path), or fails a check; the part (or the part's label set)
            is published already.
        """
        self._check_open()
        if not isinstance(staged, StagedPart):
            raise StoreError(f"publish() takes a StagedPart (from PartBuilder.finish), got {type(staged).__name__}")
        name = mf.check_part_name(staged.part)
        src = Path(staged.path)
        if staged.kind == FRAMES:
            where, home, prefix = f"the staged part {name!r} at {src}", self.root, SCRATCH_PREFIX
            final = self.parts_dir / name
        elif staged.kind == LABEL_SET:
            mf.check_label_set_name(staged.label_set)
            where = f"the staged label set {staged.label_set!r} of part {name!r} at {src}"
            home, prefix = self.parts_dir / name, STAGING_PREFIX
            final = home / mf.ZARR_DIR / "labels" / staged.label_set
        else:
            raise StoreError(f"publish(): unknown kind of part {staged.kind!r}")
        if (
            not src.is_absolute()
            or os.path.realpath(src.parent) != os.path.realpath(home)
            or not src.name.startswith(prefix)
        ):
            raise StoreError(f"{where} is not a staging folder of {home}; stage it with PartBuilder on {self.root}")
        try:
            if not src.is_dir():
                raise StoreError(f"{where} is gone (does every worker see the store's folder at the same path?)")
            info = self._check_staged(src, staged, where, verify_checksums)
            if staged.kind == FRAMES:
                self._refuse_published(name)
            elif final.exists():
                raise StoreError(f"label set {staged.label_set!r} of part {name!r} is published already")
            if self.durable and not staged.durable:
                fsync_tree(src)
            publish_dir(src, final, durable=False)  # fsynced already: the rename only
        except BaseException:
            remove_tree(src)
            raise
        if self.durable:
            fsync_dir(final.parent)
        return info

    def _check_staged(self, src: Path, staged: StagedPart, where: str, verify_checksums: bool) -> dict:
        desc = staged.description
        if not (src / desc).is_file():
            raise StoreError(f"{where} has no {desc}: it was not written completely")
        info = mf.read_json(src / desc, "part description" if staged.kind == FRAMES else "label set description")
        if staged.kind == FRAMES:
            wanted = (("part", staged.part), ("schema_version", mf.SCHEMA_VERSION), ("dataset", self.dataset))
        else:
            wanted = (("label_set", staged.label_set), ("key", staged.key))
        for key, want in wanted:
            if info.get(key) != want:
                raise StoreError(f"{where}: its {desc} says {key} {info.get(key)!r}, expected {want!r}")
        listed = info.get("files")
        if not isinstance(listed, dict):
            raise StoreError(f"{where}: its {desc} lists no files")
        on_disk = {}
        for dirpath, _dirnames, filenames in os.walk(src):
            for f in filenames:
                p = Path(dirpath) / f
                on_disk[p.relative_to(src).as_posix()] = p
        on_disk.pop(desc)
        missing = sorted(set(listed) - set(on_disk))
        unlisted = sorted(set(on_disk) - set(listed))
        if missing or unlisted:
            raise StoreError(
                f"{where}: files listed in {desc} are missing ({', '.join(missing[:3]) or 'none'}) or "
                f"files are not listed ({', '.join(unlisted[:3]) or 'none'})"
            )
        for rel, d in sorted(listed.items()):
            size = on_disk[rel].stat().st_size
            if size != d.get("bytes"):
                raise StoreError(f"{where}: {rel} has {size} bytes, {desc} says {d.get('bytes')}")
            if verify_checksums and sha256_file(on_disk[rel]) != d.get("sha256"):
                raise StoreError(f"{where}: {rel} does not match its sha256 in {desc}")
        return info

    def label_set_done(self, part_name: str, name: str, key: str) -> bool:
        """Whether published part ``part_name`` holds label set ``name`` made with configuration ``key``
        (an interrupted run published it, or an earlier commit holds it). A folder of that name made with
        another configuration, which no manifest names, is removed (a run with other options left it)."""
        self._check_open()
        final = self.part_path(part_name) / mf.ZARR_DIR / "labels" / mf.check_label_set_name(name)
        if not final.exists():
            return False
        lj_path = final / mf.LABEL_JSON
        lj = mf.read_json(lj_path, "label set description") if lj_path.is_file() else {}
        if lj.get("key") == key:
            return True
        committed = (self.committed or {}).get("label_sets", {})
        if name in committed:
            raise StoreError(f"{final}: label set {name!r} is committed with another configuration")
        remove_tree(final)
        return False

    def remove_staged(self) -> list[str]:
        """Remove every staged part of this store nobody published (a run's end, or its failure).

        Only the lock holder may: the staging folders are of tasks it started. Returns the names removed.
        """
        self._check_open()
        removed = []
        for p in sorted(self.root.iterdir()):
            if p.name.startswith(SCRATCH_PREFIX):
                remove_tree(p)
                removed.append(p.name)
        for part in self.parts():
            removed += [f"{part}/{n}" for n in remove_leftovers(self.parts_dir / part)]
        return removed

    # ------------------------------------------------------------------ commit

    def commit(
        self,
        label_sets: Mapping[str, LabelConfig],
        default_label_set: str,
        skipped: Iterable[Mapping] = (),
        extra: Mapping | None = None,
    ) -> dict:
        """Make the published parts the store: write its tables and replace its manifest atomically.

        Parameters
        ----------
        label_sets : name -> configuration of every label set the parts hold (``labels/<name>/...``
            arrays). A label set of the previous commit that every part still holds is kept.
        default_label_set : the set a dataset uses unless told otherwise; one of ``label_sets``.
        skipped : frames left out, with reasons, e.g. ``{"split", "frame_id", "reason"}``; merged with the
            parts' own lists (duplicates removed).
        extra : any JSON-serialisable information to record (source path, options...).

        Returns
        -------
        The new manifest.

        Raises
        ------
        StoreError
            No label set configuration for arrays of a set, a set missing from a part, a set whose
            configuration differs from the one it was made with, parts whose arrays disagree.
        """
        self._check_committer("commit")
        label_sets = dict(label_sets)
        for name, cfg in label_sets.items():
            if not isinstance(cfg, LabelConfig):
                raise StoreError(f"label set {name!r}: expected a LabelConfig, got {type(cfg).__name__}")
        if default_label_set not in label_sets:
            raise StoreError(
                f"the default label set {default_label_set!r} is not among the label sets "
                f"({', '.join(sorted(label_sets)) or 'none'})"
            )
        names = self.parts()
        if not names:
            raise StoreError(f"nothing to commit in {self.root}: no part was written")
        infos = [self.part_info(n) for n in names]
        previous = self.committed

        # parts, frame ranges --------------------------------------------------------------------
        parts, start = [], 0
        for name, info in zip(names, infos, strict=True):
            if info.get("dataset", self.dataset) != self.dataset:
                raise StoreError(f"part {name!r} was written for dataset {info.get('dataset')!r}, not {self.dataset!r}")
            parts.append(
                {
                    "name": name,
                    "path": f"{self.generation}/parts/{name}",
                    "frame_start": start,
                    "n_frames": info["n_frames"],
                    "files": {**info["files"], mf.PART_JSON: file_digest(self.parts_dir / name / mf.PART_JSON)},
                }
            )
            start += info["n_frames"]
        nonempty = {n: info for n, info in zip(names, infos, strict=True) if info["n_frames"]}
        data_arrays = _gather_arrays(nonempty)
        label_manifest = self._label_sets(label_sets, nonempty, parts, previous)

        # tables ---------------------------------------------------------------------------------
        commit_no = int(self.previous["commit"]) + 1 if self.previous else 1
        tables, splits = self._write_tables(commit_no, parts)
        all_skipped = mf.merge_skipped(
            [
                *(previous or {}).get("skipped", []),
                *(s for info in infos for s in info.get("skipped", [])),
                *(dict(s) for s in skipped),
            ]
        )
        empty_views = mf.merge_skipped(
            [*(previous or {}).get("empty_views", []), *(v for info in infos for v in info.get("empty_views", []))]
        )
        manifest = mf.with_parts(
            previous,
            dataset=self.dataset,
            generation=self.generation,
            commit=commit_no,
            parts=parts,
            tables=tables,
            splits=splits,
            arrays=data_arrays,
            label_sets=label_manifest,
            default_label_set=default_label_set,
            skipped=all_skipped,
            empty_views=empty_views,
            extra=extra,
        )
        mf.write_manifest(self.root, manifest, durable=self.durable)
        old = self.previous
        self.previous = manifest
        self._after_commit(old, manifest)
        return manifest

    def commit_label_set(self, name: str, config: LabelConfig) -> dict:
        """Add label set ``name``, published in every non-empty part of the committed store, to its manifest
        (a new revision of the same commit: the tables stay); return the new manifest.

        Raises
        ------
        StoreError
            Nothing committed to add it to; a part without the set, or with one of another configuration or
            other arrays.
        """
        self._check_committer("commit_label_set")
        current = self.committed
        if current is None:
            raise StoreError(f"{self.root}: no committed store to add label set {name!r} to")
        new = mf.with_label_set(current, self.root, mf.check_label_set_name(name), config.to_dict(), config.key)
        mf.write_manifest(self.root, new, durable=self.durable)
        self.previous = new
        return new

    def _check_committer(self, what: str) -> None:
        self._check_open()
        if os.getpid() != self._pid:
            raise StoreError(f"{what}() must run in the process that created the StoreWriter")

    def _label_sets(
        self, label_sets: dict, nonempty: dict[str, dict], parts: list[dict], previous: dict | None
    ) -> dict:
        """The manifest's label sets: the given ones, plus the previous commit's that every part holds."""
        prev_sets = (previous or {}).get("label_sets", {})
        for name, cfg in prev_sets.items():
            if name in label_sets and label_sets[name].key != cfg["key"]:
                raise StoreError(
                    f"label set {name!r} of {self.root} was made with configuration {cfg['key']}, and is "
                    f"given now with {label_sets[name].key}; give it another name, or overwrite the store"
                )
        # what each non-empty part holds: set -> part -> arrays (written with the part, or added later)
        held: dict[str, dict[str, dict]] = {}
        with_part: set[str] = set()
        added: dict[tuple[str, str], dict] = {}
        for name, info in nonempty.items():
            for a, d in info["arrays"].items():
                lab = label_array_name(a)
                if lab is not None:
                    held.setdefault(lab[0], {}).setdefault(name, {})[lab[1]] = mf.comparable_array(d)
                    with_part.add(lab[0])
            labels_dir = self.parts_dir / name / mf.ZARR_DIR / "labels"
            for d in sorted(labels_dir.iterdir()) if labels_dir.is_dir() else []:
                if (d / mf.LABEL_JSON).is_file():
                    lj = mf.read_json(d / mf.LABEL_JSON, "label set description")
                    added[(d.name, name)] = lj
                    held.setdefault(d.name, {})[name] = {x: mf.comparable_array(v) for x, v in lj["arrays"].items()}
        wanted = dict(label_sets)
        for name, cfg in prev_sets.items():
            if name not in wanted and len(held.get(name, {})) == len(nonempty):
                wanted[name] = LabelConfig.from_dict(cfg["config"])  # kept: every part (new ones too) has it
        unknown = sorted(with_part - set(wanted))
        if unknown:
            raise StoreError(
                f"the parts hold label set(s) {', '.join(map(repr, unknown))} (arrays labels/<set>/...) but "
                "commit() was given no configuration for them"
            )
        out = {}
        for name, cfg in sorted(wanted.items()):
            by_part = held.get(name, {})
            missing = [n for n in nonempty if n not in by_part]
            if missing or not by_part:
                shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "") if missing else "every part"
                raise StoreError(
                    f"label set {name!r} is missing from part(s) {shown}; write it with the parts, "
                    "or add it with occdata.pipeline.add_label_set after committing"
                )
            arrays = mf.same_in_every_part(f"label set {name!r}", {n: by_part[n] for n in nonempty})
            for part in parts:
                lj = added.get((name, part["name"]))
                if lj is None:
                    continue
                if lj.get("key") != cfg.key:
                    raise StoreError(
                        f"label set {name!r} in part {part['name']!r} was made with configuration "
                        f"{lj.get('key')}, not {cfg.key}"
                    )
                rel = f"{mf.ZARR_DIR}/labels/{name}/"
                part["files"].update(mf.label_set_files(self.parts_dir / part["name"] / rel, lj, rel))
            out[name] = mf.label_set_entry(cfg.to_dict(), cfg.key, arrays)
        return out

    def _write_tables(self, commit_no: int, parts: list[dict]) -> tuple[dict, dict]:
        """Write the commit's tables (staged, then one rename); return their manifest entries and the frames
        per split."""
        tables_rel = f"{self.generation}/tables/{commit_no:06d}"
        tables_dir = self.root / tables_rel
        staging = self.gen_dir / "tables" / staging_name(f"{commit_no:06d}")
        staging.mkdir(parents=True)
        table_info, splits = {}, {}
        try:
            for tname, fname in mf.TABLE_FILES.items():
                t = self._concat_table(tname, parts)
                write_table(t, staging / fname)
                table_info[tname] = {
                    "path": f"{tables_rel}/{fname}",
                    "rows": t.num_rows,
                    "columns": column_types(t),
                    **file_digest(staging / fname),
                }
                if tname == "frames":
                    splits = value_counts(t, "split")
            if tables_dir.exists():
                remove_tree(tables_dir)  # an earlier attempt of this commit that never reached the manifest
            publish_dir(staging, tables_dir, durable=self.durable)
        except BaseException:
            remove_tree(staging)
            raise
        return table_info, splits

    def _concat_table(self, tname: str, parts: list[dict]) -> pa.Table:
        pieces = []
        for part in parts:
            if not part["n_frames"]:
                continue
            t = read_table(self.root / part["path"] / mf.TABLE_FILES[tname])
            local = t.column("index_in_part").to_numpy().astype(np.int64)
            t = with_columns_first(t, {"frame_index": pa.array(local + part["frame_start"], type=pa.int64())})
            pieces.append(t)
        t = concat(pieces, f"{self.root}: {tname}")
        if t.num_columns == 0:
            t = pa.table({"frame_index": pa.array([], type=pa.int64())})
        where = f"{self.root}: the {tname} table"
        t = conform_table(t, tname, self.dataset, where)
        check_table(t, tname, self.dataset, where)
        return t

    def _after_commit(self, old: dict | None, new: dict) -> None:
        # links for people and other tools: STORE/frames.parquet -> the current table
        for tname, fname in mf.TABLE_FILES.items():
            try:
                atomic_symlink(new["tables"][tname]["path"], self.root / fname)
            except OSError:
                pass
        # an overwritten store's generation goes once the new one is committed
        if old is not None and old["generation"] != new["generation"]:
            remove_tree(self.root / old["generation"])
        # tables of commits older than the previous one (a reader that opened the previous manifest a moment
        # ago may still be loading its tables)
        keep = {Path(new["tables"]["frames"]["path"]).parent.name}
        if old is not None and old["generation"] == new["generation"]:
            keep.add(Path(old["tables"]["frames"]["path"]).parent.name)
        tables_root = self.gen_dir / "tables"
        for p in tables_root.iterdir():
            if p.is_dir() and p.name not in keep and not p.name.startswith("."):
                remove_tree(p)
        self.overwrite = False

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Release the lock (idempotent). Parts written but not committed stay, for a later run to resume."""
        self._lock.release()

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _gather_arrays(nonempty: Mapping[str, dict]) -> dict:
    """Check that every non-empty part has the same (non-label) arrays; return their descriptions."""
    reference: dict | None = None
    ref_name = ""
    for name, info in nonempty.items():
        desc = {a: mf.comparable_array(d) for a, d in info["arrays"].items() if label_array_name(a) is None}
        if reference is None:
            reference, ref_name = desc, name
            continue
        if set(desc) != set(reference):
            raise StoreError(
                f"part {name!r} has arrays {sorted(desc)}, part {ref_name!r} has {sorted(reference)}; every part "
                "of a store has the same arrays"
            )
        for a in desc:
            if desc[a] != reference[a]:
                raise StoreError(f"array {a!r} is {desc[a]} in part {name!r} but {reference[a]} in part {ref_name!r}")
    return reference or {}
