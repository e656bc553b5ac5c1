"""The per-frame arrays of one part: writing fixed and ragged arrays into a zarr group, and reading them back.

* fixed ``name`` (F, *max_shape): one chunk per frame, one shard for the part. Frames smaller than the part's
  largest are padded with the spec's ``fill_value``; the true shapes are the array's attribute
  ``occdata.frame_shapes`` and :meth:`FixedReader.read` crops to them.
* ragged ``name/`` (a group): ``values`` (P_total, *row_shape) in chunks of ``chunk_rows`` rows, one shard,
  and ``offsets`` (F + 1,) int64: frame j is ``values[offsets[j]:offsets[j + 1]]``.

Arrays are written frame by frame (:class:`ArrayStreams`; memory: one frame per array, and one chunk per
ragged array), the arrays of a frame in parallel threads (Blosc releases the GIL).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from occdata.errors import StoreError
from occdata.store.shards import (
    ShardWriter,
    array_dir_of,
    create_array,
    decode_chunk,
    encode_chunk,
    open_array,
    write_sharded,
)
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


class _FixedStream:
    """A fixed array written frame by frame: one chunk per frame, padded to the largest frame seen so far.

    A frame larger than every frame before it (KITTI's image sizes vary within a part) re-pads the chunks
    written so far (decoded, padded, encoded again): the shard ends as if all frames had been known at once.
    """

    def __init__(self, group_dir: Path, spec: ArraySpec):
        self.spec = spec
        self.shapes: list[tuple[int, ...]] = []
        self.max_shape: tuple[int, ...] | None = None
        self.writer = ShardWriter(group_dir / spec.name, None, 1 + len(spec.inner_shape), spec.codecs)
        self._pad: np.ndarray | None = None

    def add(self, a: np.ndarray) -> None:
        s = tuple(int(d) for d in a.shape)
        grown = tuple(max(1, d) for d in s) if self.max_shape is None else tuple(map(max, self.max_shape, s))
        if grown != self.max_shape:
            self._regrow(grown)
        self.shapes.append(s)
        self.writer.add(a[None] if s == self.max_shape else self._padded(a))

    def _padded(self, a: np.ndarray) -> np.ndarray:
        pad = self._pad
        pad.fill(self.spec.fill_value)
        pad[(0, *tuple(slice(0, d) for d in a.shape))] = a
        return pad

    def _regrow(self, shape: tuple[int, ...]) -> None:
        old, spec = self.max_shape, self.spec
        self.max_shape = shape
        self._pad = np.empty((1, *shape), dtype=spec.dtype)
        if old is None or not len(self.writer):
            return
        path = self.writer.path

        def repad(raw: bytes) -> bytes:
            return encode_chunk(
                self._padded(decode_chunk(raw, (1, *old), spec.dtype, spec.codecs, path)[0]), spec.codecs
            )

        self.writer.rewrite(repad)  # chunk by chunk: memory holds one frame

    def finish(self, group) -> dict:
        spec, n = self.spec, len(self.shapes)
        attrs = {ATTR: {"kind": "fixed", "spec": spec.to_dict(), "frame_shapes": [list(s) for s in self.shapes]}}
        create_array(group, spec.name, (n, *self.max_shape), spec.dtype, 1, n, spec.codecs, spec.fill_value, attrs)
        nbytes = self.writer.nbytes
        self.writer.close()
        return {**spec.to_dict(), "max_shape": list(self.max_shape), "frames": n, "stored_bytes": nbytes}

    def abort(self) -> None:
        self.writer.abort()


class _RaggedStream:
    """A ragged array written frame by frame: rows appended to a buffer of one chunk, encoded when full."""

    def __init__(self, group_dir: Path, spec: ArraySpec, where: str):
        self.spec, self.where, self.dir = spec, where, group_dir / spec.name
        self.counts: list[int] = []
        self.row_shape: tuple[int, ...] | None = None
        self.writer: ShardWriter | None = None
        self._buf: np.ndarray | None = None
        self._pos = 0

    def check(self, a: np.ndarray) -> None:
        """Refuse a frame whose rows differ in shape from the part's first frame's."""
        row = tuple(int(d) for d in a.shape[1:])
        if self.row_shape is not None and row != self.row_shape:
            raise StoreError(
                f"{self.where}: ragged array {self.spec.name!r} has rows of different shapes "
                f"{sorted({row, self.row_shape})}"
            )

    def add(self, a: np.ndarray) -> None:
        row = tuple(int(d) for d in a.shape[1:])
        if self.row_shape is None:
            self.row_shape = row
            self.writer = ShardWriter(self.dir / "values", None, 1 + len(row), self.spec.codecs)
            self._buf = np.empty((self.spec.chunk_rows, *row), dtype=self.spec.dtype)
        self.counts.append(len(a))
        buf, r, k = self._buf, self.spec.chunk_rows, 0
        while k < len(a):
            take = min(r - self._pos, len(a) - k)
            buf[self._pos : self._pos + take] = a[k : k + take]
            self._pos += take
            k += take
            if self._pos == r:
                self.writer.add(buf)
                self._pos = 0

    def finish(self, group) -> dict:
        spec, r = self.spec, self.spec.chunk_rows
        if self._pos:  # the partial last chunk
            self._buf[self._pos :] = spec.fill_value
            self.writer.add(self._buf)
            self._pos = 0
        offsets = np.concatenate([[0], np.cumsum(np.asarray(self.counts, dtype=np.int64))]).astype(np.int64)
        total = int(offsets[-1])
        n_chunks = max(1, -(-total // r))
        g = group.create_group(spec.name, attributes={ATTR: {"kind": "ragged", "spec": spec.to_dict()}})
        write_sharded(g, "offsets", offsets, len(offsets), CODEC_INTEGERS, 0)
        create_array(g, "values", (total, *self.row_shape), spec.dtype, r, n_chunks * r, spec.codecs, spec.fill_value)
        nbytes = self.writer.nbytes
        if total:
            self.writer.close()
        else:  # no row at all: no shard file (zarr reads the fill value)
            self.writer.abort()
            shutil.rmtree(self.dir / "values" / "c")
        desc = {**spec.to_dict(), "inner_shape": list(self.row_shape), "rows": total, "frames": len(self.counts)}
        return desc | {"stored_bytes": nbytes}

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()


class ArrayStreams:
    """The per-frame arrays of one part (or one label set of a part), written frame by frame.

    Memory holds one frame of each array and one chunk of each ragged array, not the part: a frame's chunks
    are encoded (in parallel threads: Blosc releases the GIL) and appended to the shard files when the frame
    is added. The zarr metadata is written by :meth:`finish`, once the shapes are known.

    Parameters
    ----------
    group : the zarr group (its store a ``LocalStore``), open for writing, empty.
    lookup : array name -> its spec (e.g. a :class:`~occdata.store.specs.SpecTable`'s lookup); the first
        frame names the part's arrays, every later frame holds exactly these.
    where : the part, for messages.
    threads : encoding threads (default: up to 4, one per array).
    """

    def __init__(self, group, lookup: Callable[[str], ArraySpec], where: str, threads: int | None = None):
        self.group, self.where, self.lookup, self.threads = group, where, lookup, threads
        self.specs: dict[str, ArraySpec] = {}
        self.streams: dict[str, _FixedStream | _RaggedStream] | None = None  # made from the first frame
        self._pool: ThreadPoolExecutor | None = None
        self.n_frames = 0
        self._broken = ""
        self._finished = False

    def check(self, arrays: Mapping[str, np.ndarray], at: str) -> dict[str, np.ndarray]:
        """One frame's arrays checked against their specs (:meth:`ArraySpec.check`) and the part (the same
        arrays as the first frame, rows of the same shape), C-contiguous; nothing is written.

        Raises
        ------
        StoreError
            Naming ``at`` (the part and frame) and what does not fit.
        """
        self._check_usable()
        names = sorted(arrays)
        if self.streams is None:
            specs = {name: self.lookup(name).renamed(name) for name in names}
            group_dir = array_dir_of(self.group)
            self.streams = {
                name: _FixedStream(group_dir, spec)
                if spec.kind == "fixed"
                else _RaggedStream(group_dir, spec, self.where)
                for name, spec in specs.items()
            }
            self.specs = specs
            n = len(self.streams)
            workers = self.threads if self.threads is not None else min(4, n, os.cpu_count() or 1)
            self._pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 and n > 1 else None
        elif names != list(self.streams):
            raise StoreError(
                f"{at}: arrays {names} differ from frame 0's {list(self.streams)}; every frame of a part has the "
                "same arrays"
            )
        checked = {name: self.specs[name].check(arrays[name], at) for name in names}
        for name, a in checked.items():
            stream = self.streams[name]
            if isinstance(stream, _RaggedStream):  # a fixed frame's checked shape fits any part (it re-pads)
                stream.check(a)
        return checked

    def add(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Append one frame: ``arrays`` as :meth:`check` returned them.

        Raises
        ------
        StoreError
            The frame does not fit the part (nothing of it is written then), or a write failed: the streams
            are then BROKEN (some arrays hold the frame, others not) and refuse any further call; the caller
            removes the folder.
        """
        self._check_usable()
        jobs = [(self.streams[name].add, a) for name, a in arrays.items()]
        try:
            if self._pool is None:
                for add, a in jobs:
                    add(a)
            else:
                futures = [self._pool.submit(add, a) for add, a in jobs]
                for future in futures:
                    future.exception()  # wait for every job before raising the first error
                for future in futures:
                    future.result()
        except BaseException as e:
            self._broken = f"{type(e).__name__} at frame {self.n_frames}: {e}"
            raise
        self.n_frames += 1

    def _check_usable(self) -> None:
        if self._broken:
            raise StoreError(f"{self.where}: the part's arrays are broken ({self._broken}); abort the part")
        if self._finished:
            raise StoreError(f"{self.where}: the part's arrays are finished already")

    def finish(self) -> dict[str, dict]:
        """Write the metadata and close the shards; return name -> description (spec fields, stored shape,
        stored bytes), as recorded in part.json (none without a frame)."""
        self._check_usable()
        self._finished = True
        self._shutdown()
        descs = {}
        for name, stream in (self.streams or {}).items():
            _ensure_parents(self.group, name)
            descs[name] = stream.finish(self.group)
            if descs[name]["frames"] != self.n_frames:  # cannot happen unless a stream lost count
                got = descs[name]["frames"]
                raise StoreError(f"{self.where}: array {name!r} holds {got} frames, not {self.n_frames}")
        return descs

    def abort(self) -> None:
        """Close every file (the caller removes the folder)."""
        self._shutdown()
        for stream in (self.streams or {}).values():
            stream.abort()

    def _shutdown(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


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
