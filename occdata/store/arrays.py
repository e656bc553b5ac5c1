"""The per-frame arrays of one part: writing fixed and ragged arrays into a zarr group, and reading them back.

* fixed ``name`` (F, *max_shape): one chunk per frame, one shard for the part. Frames smaller than the part's
  largest are padded with the spec's ``fill_value``; the true shapes are the array's attribute
  ``occdata.frame_shapes`` and :meth:`FixedReader.read` crops to them.
* ragged ``name/`` (a group): ``values`` (P_total, *row_shape) in chunks of ``chunk_rows`` rows, one shard,
  and ``offsets`` (F + 1,) int64: frame j is ``values[offsets[j]:offsets[j + 1]]``.

Arrays are encoded frame by frame (memory: one frame per array) and the arrays of a part in parallel threads
(Blosc releases the GIL).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from occdata.errors import StoreError
from occdata.store.shards import ShardWriter, array_dir_of, create_array, open_array, write_sharded
from occdata.store.specs import CODEC_INTEGERS, ArraySpec

ATTR = "occdata"


def open_group(path: str | Path, mode: str = "w"):
    """A zarr v3 group on a local folder."""
    import zarr

    return zarr.open_group(zarr.storage.LocalStore(str(path)), mode=mode, zarr_format=3)


def _ensure_parents(group, name: str):
    parts = name.split("/")[:-1]
    for k in range(1, len(parts) + 1):
        path = "/".join(parts[:k])
        try:
            group.require_group(path)
        except Exception as e:  # zarr raises ContainsArrayError and friends
            raise StoreError(f"cannot create group {path!r} for array {name!r}: {e}") from None


def _prepare_fixed(group, spec: ArraySpec, frames: Sequence[np.ndarray]):
    """Create the metadata of a fixed array; return (description, job writing its shard)."""
    rank = len(spec.inner_shape)
    shapes = [tuple(int(s) for s in a.shape) for a in frames]
    max_shape = tuple(max(1, max(s[d] for s in shapes)) for d in range(rank))
    n = len(frames)
    attrs = {ATTR: {"kind": "fixed", "spec": spec.to_dict(), "frame_shapes": [list(s) for s in shapes]}}
    arr = create_array(
        group, spec.name, (n, *max_shape), spec.dtype, 1, n, spec.codec, spec.fill_value, attrs
    )
    array_dir = array_dir_of(arr)
    desc = {**spec.to_dict(), "max_shape": list(max_shape), "frames": n}

    def job() -> int:
        writer = ShardWriter(array_dir, n, 1 + rank, spec.codec)
        nbytes = 0
        try:
            pad = None
            for a, s in zip(frames, shapes, strict=True):
                if s == max_shape:
                    chunk = a[None]
                else:
                    if pad is None:
                        pad = np.empty((1, *max_shape), dtype=spec.dtype)
                    pad.fill(spec.fill_value)
                    pad[(0, *tuple(slice(0, d) for d in s))] = a
                    chunk = pad
                nbytes += writer.add(chunk)
        except BaseException:
            writer.abort()
            raise
        writer.close()
        return nbytes

    return desc, job


def _prepare_ragged(group, spec: ArraySpec, frames: Sequence[np.ndarray], where: str):
    """Create a ragged array's group, offsets, values metadata; return (description, job writing values)."""
    rows = [a.shape[1:] for a in frames]
    if len(set(rows)) > 1:
        raise StoreError(
            f"{where}: ragged array {spec.name!r} has rows of different shapes {sorted(set(rows))}"
        )
    row_shape = tuple(int(s) for s in rows[0])
    counts = np.array([len(a) for a in frames], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    total = int(offsets[-1])
    r = spec.chunk_rows
    n_chunks = max(1, -(-total // r))
    g = group.create_group(spec.name, attributes={ATTR: {"kind": "ragged", "spec": spec.to_dict()}})
    write_sharded(g, "offsets", offsets, len(offsets), CODEC_INTEGERS, 0)
    arr = create_array(
        g, "values", (total, *row_shape), spec.dtype, r, n_chunks * r, spec.codec, spec.fill_value
    )
    array_dir = array_dir_of(arr)
    desc = {**spec.to_dict(), "inner_shape": list(row_shape), "rows": total, "frames": len(frames)}

    def job() -> int:
        if not total:
            return 0
        writer = ShardWriter(array_dir, n_chunks, 1 + len(row_shape), spec.codec)
        nbytes = 0
        try:
            buf = np.empty((r, *row_shape), dtype=spec.dtype)
            pos = 0
            for a in frames:
                k = 0
                while k < len(a):
                    take = min(r - pos, len(a) - k)
                    buf[pos : pos + take] = a[k : k + take]
                    pos += take
                    k += take
                    if pos == r:
                        nbytes += writer.add(buf)
                        pos = 0
            if pos:
                buf[pos:] = spec.fill_value
                nbytes += writer.add(buf)
        except BaseException:
            writer.abort()
            raise
        writer.close()
        return nbytes

    return desc, job


def write_arrays(
    group,
    arrays: Mapping[str, tuple[ArraySpec, Sequence[np.ndarray]]],
    where: str,
    threads: int | None = None,
) -> dict[str, dict]:
    """Write the arrays of one part (or one label set of a part) into a zarr group.

    The metadata is created first, in this thread (zarr's group updates are not meant to race); the shard
    files are then encoded and written in parallel threads.

    Parameters
    ----------
    group : the zarr group, open for writing (its store a ``LocalStore``).
    arrays : name -> (spec, one checked array per frame of the part, at least one frame).
    where : the part, for messages.
    threads : encoding threads (default: up to 4, one per array).

    Returns
    -------
    name -> description (spec fields, stored shape, stored bytes), as recorded in part.json.
    """
    descs: dict[str, dict] = {}
    jobs = []
    for name, (spec, frames) in sorted(arrays.items()):
        _ensure_parents(group, name)
        if spec.kind == "fixed":
            desc, job = _prepare_fixed(group, spec, frames)
        else:
            desc, job = _prepare_ragged(group, spec, frames, where)
        descs[name] = desc
        jobs.append((name, job))
    workers = threads if threads is not None else min(4, len(jobs), os.cpu_count() or 1)
    if workers <= 1 or len(jobs) <= 1:
        sizes = [job() for _, job in jobs]
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            sizes = list(pool.map(lambda item: item[1](), jobs))
    for (name, _), size in zip(jobs, sizes, strict=True):
        descs[name]["stored_bytes"] = size
    return descs


class FixedReader:
    """Reads frame j of a fixed array, cropped to its true shape."""

    kind = "fixed"

    def __init__(self, array_dir: Path, meta: dict):
        self.array = open_array(array_dir)
        info = meta.get("attributes", {}).get(ATTR, {})
        self.full = tuple(self.array.shape[1:])
        shapes = info.get("frame_shapes")
        self.shapes = None if shapes is None else [tuple(s) for s in shapes]

    def __len__(self) -> int:
        return self.array.shape[0]

    def shape(self, j: int) -> tuple[int, ...]:
        return self.full if self.shapes is None else self.shapes[j]

    def read(self, j: int, crop: bool = True) -> np.ndarray:
        a = self.array.rows(j, j + 1)[0]
        if not crop or self.shapes is None:
            return a
        s = self.shapes[j]
        if s == self.full:
            return a
        return np.ascontiguousarray(a[tuple(slice(0, d) for d in s)])


class RaggedReader:
    """Reads the rows of frame j of a ragged array."""

    kind = "ragged"

    def __init__(self, group_dir: Path, meta: dict):
        offsets = open_array(group_dir / "offsets")
        self.offsets = offsets.rows(0, offsets.shape[0]).astype(np.int64, copy=False)
        self.values = open_array(group_dir / "values")

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def shape(self, j: int) -> tuple[int, ...]:
        return (int(self.offsets[j + 1] - self.offsets[j]), *self.values.shape[1:])

    def read(self, j: int, crop: bool = True) -> np.ndarray:
        return self.values.rows(int(self.offsets[j]), int(self.offsets[j + 1]))


def open_reader(path: Path) -> FixedReader | RaggedReader:
    """The reader of the fixed array or ragged group at ``path``.

    Raises
    ------
    StoreError
        Nothing there, or not one of the two kinds.
    """
    try:
        meta = json.loads((path / "zarr.json").read_bytes())
    except FileNotFoundError:
        raise StoreError(f"{path}: no such array in the store (missing zarr.json)") from None
    except ValueError as e:
        raise StoreError(f"{path / 'zarr.json'}: corrupt zarr metadata ({e})") from None
    kind = (meta.get("attributes") or {}).get(ATTR, {}).get("kind")
    if meta.get("node_type") == "array" and kind in ("fixed", None):
        return FixedReader(path, meta)
    if meta.get("node_type") == "group" and kind == "ragged":
        return RaggedReader(path, meta)
    raise StoreError(f"{path}: not an array of the store (node {meta.get('node_type')!r}, kind {kind!r})")
