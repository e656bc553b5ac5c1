"""Zarr v3 sharded arrays chunked along their first axis: a streaming writer and a fast reader.

Every array of a store is a zarr v3 array whose chunks split the first axis only (one frame per chunk for
fixed arrays, ``chunk_rows`` rows for ragged values) and whose single shard holds all of them, so a part has
one data file per array. The metadata (``zarr.json``) is written by zarr itself; the shard file is written
here, chunk by chunk, in the layout of zarr's ``sharding_indexed`` codec (chunks, then the index: one
little-endian (offset, nbytes) uint64 pair per chunk, then its crc32c) — zarr reads it as its own (the tests
check), and writing it frame by frame keeps memory at one frame instead of a whole part, without zarr's
read-modify-write of a shard on every partial write.

A chunk's codecs are zarr's own objects (``zarr.codecs``), as the array specs give them and as zarr writes them
into ``zarr.json``: zero or more array -> array codecs (``TransposeCodec``, the project's
``QuantizedDeltaCodec`` of :mod:`occdata.store.point_codec`), ``BytesCodec``, and at most one ``BloscCodec``.
:class:`ChunkCodecs` runs such a chain on one chunk with numpy, numcodecs (the Blosc zarr's codec calls) and the
point codec's kernels, from the codecs' own configuration: the bytes are zarr's (the tests compare them with
zarr's encoder and decoder).

Reading goes through :class:`ShardedArray`, which reads the shard index once per process and then a chunk with
one ``pread`` and one decode, without zarr's per-call overhead: benchmarks/read_path.py measures both readers
(figures in benchmarks/README.md; the decision in schemas/README.md, "Reading"). Arrays whose metadata is not
of this form (written by something else) are read through zarr (:class:`ZarrArray`), with the same methods.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zarr
from zarr.abc.codec import ArrayArrayCodec, ArrayBytesCodec, BytesBytesCodec
from zarr.codecs import BloscCodec, BytesCodec, Crc32cCodec, ShardingCodec, TransposeCodec
from zarr.registry import get_codec_class

from occdata.errors import StoreError
from occdata.formats.crc32c import crc32c
from occdata.store import point_codec
from occdata.store.point_codec import QuantizedDeltaCodec

EMPTY = np.uint64(2**64 - 1)
_INDEX_ENTRY = 16  # two uint64
_CRC_BYTES = 4
_SHUFFLE_CODE = {"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}  # numcodecs' Blosc constants
SUPPORTED_CODECS = (
    "zero or more of TransposeCodec and QuantizedDeltaCodec (each at most once), then BytesCodec (little "
    "endian), then at most one BloscCodec, then at most one Crc32cCodec"
)
"""The chains the shard writer and reader run (others: zarr reads them, the store's writer does not write them)."""

CHUNK_CHECKSUM = Crc32cCodec()
"""The last codec of every chunk the store writes: zarr's ``crc32c`` (4 bytes, the crc32c of the encoded chunk,
little endian), checked on every read by this module's reader and by zarr's own. Arrays written before it
have chains without it and are read without a check (``occdata verify`` checks their files' sha256)."""


def with_checksum(codecs: Sequence | None) -> tuple:
    """An array spec's chunk chain as the store writes it: ``codecs`` (``None``: raw bytes) ending in
    :data:`CHUNK_CHECKSUM` (added unless the chain ends in a ``Crc32cCodec`` already)."""
    chain = (BytesCodec(),) if codecs is None else tuple(codecs)
    return chain if chain and isinstance(chain[-1], Crc32cCodec) else (*chain, CHUNK_CHECKSUM)


# ----------------------------------------------------------------------------------------------------------
# a chunk's codecs


def split_codecs(codecs: Sequence | None) -> tuple[tuple, BytesCodec, tuple]:
    """``(filters, serializer, compressors)`` of a chunk's codec chain in encoding order (``None``: raw bytes).

    Raises
    ------
    ValueError
        Not a chain of zarr codec objects in zarr's order (array -> array, one array -> bytes, bytes -> bytes), or
        one the shard writer and reader do not run (:data:`SUPPORTED_CODECS`).
    """
    chain = (BytesCodec(),) if codecs is None else tuple(codecs)
    serializers = [k for k, c in enumerate(chain) if isinstance(c, ArrayBytesCodec)]
    if len(serializers) != 1:
        raise ValueError(f"a chunk's codecs hold exactly one array -> bytes codec (BytesCodec), got {chain!r}")
    k = serializers[0]
    filters, serializer, compressors = chain[:k], chain[k], chain[k + 1 :]
    if not all(isinstance(c, ArrayArrayCodec) for c in filters) or not all(
        isinstance(c, BytesBytesCodec) for c in compressors
    ):
        raise ValueError(
            f"codecs must be zarr codec objects in zarr's order (array -> array, bytes, bytes -> bytes): {chain!r}"
        )
    kinds = [type(c) for c in filters]
    checks = 1 if compressors and type(compressors[-1]) is Crc32cCodec else 0
    if (
        any(t not in (TransposeCodec, QuantizedDeltaCodec) for t in kinds)
        or len(set(kinds)) != len(kinds)
        or type(serializer) is not BytesCodec
        or _config(serializer).get("endian", "little") != "little"
        or len(compressors) - checks > 1
        or any(type(c) is not BloscCodec for c in compressors[: len(compressors) - checks])
    ):
        raise ValueError(f"the store writes and reads {SUPPORTED_CODECS}; got {chain!r}")
    return filters, serializer, compressors


def resolve_codecs(codecs: Sequence | None, dtype, chunk_shape: Sequence[int]) -> tuple:
    """The chain as zarr writes it into ``zarr.json`` for chunks of this dtype and shape: the settings a codec
    leaves to the data type filled in (a ``BloscCodec`` without a typesize or shuffle: the item size, and a shuffle
    for it; ``BytesCodec``'s endianness of 1-byte types). Found through zarr's public API (an array made in
    memory, nothing written), once per chain, dtype and shape.

    Raises
    ------
    ValueError
        As :func:`split_codecs`, or zarr refuses the chain for this dtype and shape.
    """
    filters, serializer, compressors = split_codecs(codecs)
    dtype = np.dtype(dtype)
    shape = tuple(int(s) for s in chunk_shape)
    key = (dtype.str, shape, tuple(map(repr, (*filters, serializer, *compressors))))
    hit = _RESOLVED.get(key)
    if hit is None:
        arr = zarr.create_array(
            zarr.storage.MemoryStore(),
            shape=shape,
            chunks=shape,
            dtype=dtype,
            filters=list(filters),
            serializer=serializer,
            compressors=list(compressors),
            fill_value=0,
            zarr_format=3,
        )
        hit = _RESOLVED[key] = (*arr.filters, arr.serializer, *arr.compressors)
    return hit


_RESOLVED: dict[tuple, tuple] = {}


def _config(codec) -> dict:
    """A codec's configuration as zarr writes it into ``zarr.json`` (its public JSON form)."""
    return codec.to_dict().get("configuration") or {}


class ChunkCodecs:
    """A chunk's codec chain run with numpy, numcodecs and the point codec's kernels; the bytes are zarr's.

    Parameters
    ----------
    codecs : the chain as ``zarr.json`` holds it, in encoding order (:func:`resolve_codecs` makes it from an
        array spec's; ``None``: raw bytes). :data:`SUPPORTED_CODECS` only (else ValueError).
    dtype : the array's numpy dtype (stored little endian).

    Attributes
    ----------
    order : the chunk's axes as stored (``TransposeCodec``), ``()`` for none.
    quantized : ``(quantum, columns, nan)`` of ``QuantizedDeltaCodec``, None for none.
    compressed : whether a ``BloscCodec`` runs.
    checksum : whether the chunk ends in a crc32c (``Crc32cCodec``), checked by :meth:`decode`.
    """

    def __init__(self, codecs: Sequence | None, dtype):
        filters, _, compressors = split_codecs(codecs)
        self.checksum = bool(compressors) and isinstance(compressors[-1], Crc32cCodec)
        compressors = compressors[:-1] if self.checksum else compressors
        self.dtype = np.dtype(dtype).newbyteorder("<")
        self.filters = filters
        self.order: tuple[int, ...] = ()
        self.quantized: tuple[float, int, bool] | None = None
        for f in filters:
            if isinstance(f, TransposeCodec):
                self.order = tuple(int(a) for a in _config(f)["order"])
            else:
                self.quantized = (f.quantum, f.columns, f.nan)
        self._blosc = None
        if compressors:
            from numcodecs.blosc import Blosc

            cfg = _config(compressors[0])
            self._blosc = Blosc(
                cname=cfg["cname"],
                clevel=int(cfg["clevel"]),
                shuffle=_SHUFFLE_CODE[cfg["shuffle"]],
                typesize=int(cfg["typesize"]),
                blocksize=int(cfg.get("blocksize", 0)),
            )

    @property
    def compressed(self) -> bool:
        return self._blosc is not None

    def stored(self, shape: Sequence[int]) -> tuple[tuple[int, ...], np.dtype]:
        """(shape, dtype) of a chunk of ``shape`` as the array -> array codecs leave it, before ``bytes``."""
        shape, dtype = tuple(int(s) for s in shape), self.dtype
        for f in self.filters:
            if isinstance(f, TransposeCodec):
                shape = tuple(shape[a] for a in self.order)
            else:
                dtype = np.dtype("<i4")
        return shape, dtype

    def encode(self, chunk: np.ndarray, where: str = "") -> bytes:
        """The encoded bytes of one chunk (full chunk shape).

        Raises
        ------
        StoreError
            ``QuantizedDeltaCodec`` and a value off its grid (:mod:`occdata.store.point_codec`; ``where`` names
            the array in the message).
        """
        data = np.ascontiguousarray(chunk.astype(self.dtype, copy=False))
        for f in self.filters:
            if isinstance(f, TransposeCodec):
                data = transposed(data, self.order)
            else:
                quantum, columns, nan = self.quantized
                data = point_codec.encode(data, quantum, columns, where, nan)
        out = data.tobytes() if self._blosc is None else bytes(self._blosc.encode(data))
        return out + crc32c(out).to_bytes(_CRC_BYTES, "little") if self.checksum else out

    def decode(self, data: bytes, shape: Sequence[int], where) -> np.ndarray:
        """The chunk of ``shape`` whose encoded bytes are ``data`` (a new writable array).

        Raises
        ------
        StoreError
            The chunk fails its crc32c, does not decode, or holds the wrong number of bytes (naming ``where``).
        """
        if self.checksum:
            data = check_crc32c(memoryview(data), where)
        stored, dtype = self.stored(shape)
        buf = np.empty(stored, dtype=dtype)
        if self._blosc is None:
            raw = np.frombuffer(data, dtype=np.uint8)
            if raw.size != buf.nbytes:
                raise StoreError(f"{where}: a chunk holds {raw.size} bytes, not {buf.nbytes}")
            buf.reshape(-1).view(np.uint8)[:] = raw
        else:
            _blosc_decode(data, buf, where)
        return self.undo_filters(buf)

    def undo_filters(self, buf: np.ndarray) -> np.ndarray:
        """The array -> array codecs undone, last first, on a chunk as stored (:meth:`stored`): the quantized
        codes decoded in place, a transpose undone (a copy)."""
        for f in reversed(self.filters):
            if isinstance(f, TransposeCodec):
                buf = transposed(buf, np.argsort(self.order))
            else:
                buf = point_codec.decode_into(buf, *self.quantized)
        return buf


_CV2_ELEMENTS = {1: np.uint8, 2: np.uint16, 4: np.int32}  # an item's bytes as a type OpenCV moves bit for bit


def transposed(a: np.ndarray, order: Sequence[int]) -> np.ndarray:
    """``np.ascontiguousarray(a.transpose(order))``, the same bytes.

    An ``order`` that keeps its first axes and rotates the others (``(0, .., j - 1, k, .., n - 1, j, .., k - 1)``:
    the store's voxel layouts, a chunk's frame axis first) is a 2-D transpose of each (rows, cols) matrix of
    ``a``: ``cv2.transpose`` moves it in cache-sized blocks, where numpy's copy reads one input element per
    output element at the input's stride (the figures: benchmarks/README.md, Waymo codecs).
    Any other order, or an item size OpenCV does not move as a whole, takes numpy's copy.
    """
    a = np.ascontiguousarray(a)
    order = tuple(int(k) for k in order)
    n = a.ndim
    j = next((i for i, k in enumerate(order) if k != i), n)  # the axes kept in place
    k = order[j] if j < n else j
    element = _CV2_ELEMENTS.get(a.dtype.itemsize)
    if j < k < n and order[j:] == (*range(k, n), *range(j, k)) and element is not None and a.size:
        import cv2  # here: reading a store needs OpenCV only for its transposed arrays

        rows, cols = int(np.prod(a.shape[j:k])), int(np.prod(a.shape[k:]))
        out = np.empty(tuple(a.shape[i] for i in order), dtype=a.dtype)
        src = a.view(element).reshape(-1, rows, cols)
        dst = out.view(element).reshape(-1, cols, rows)
        for m in range(src.shape[0]):
            cv2.transpose(src[m], dst=dst[m])
        return out
    return np.ascontiguousarray(a.transpose(order))


def check_crc32c(data: memoryview, where) -> memoryview:
    """The chunk's bytes without their trailing crc32c, after checking it.

    Raises
    ------
    StoreError
        Shorter than a checksum, or the checksum differs: the file is damaged.
    """
    if len(data) < _CRC_BYTES:
        raise StoreError(f"{where}: a chunk of {len(data)} bytes cannot hold its crc32c; the file is damaged")
    body = data[:-_CRC_BYTES]
    if crc32c(body) != int.from_bytes(data[-_CRC_BYTES:], "little"):
        raise StoreError(f"{where}: fails its crc32c check; the file is damaged")
    return body


def encode_chunk(chunk: np.ndarray, codecs: Sequence | None, where: str = "") -> bytes:
    """Encode one chunk (full chunk shape, C order) as the store writes it with ``codecs`` (an array spec's
    chain, :func:`with_checksum`) and zarr reads it."""
    chain = resolve_codecs(with_checksum(codecs), chunk.dtype, chunk.shape)
    return ChunkCodecs(chain, chunk.dtype).encode(chunk, where)


def decode_chunk(data: bytes, shape: tuple[int, ...], dtype: np.dtype, codecs: Sequence | None, where) -> np.ndarray:
    """The chunk that :func:`encode_chunk` encoded as ``data`` (a new writable array of ``shape``)."""
    return ChunkCodecs(resolve_codecs(with_checksum(codecs), dtype, shape), dtype).decode(data, shape, where)


def create_array(
    group,
    name: str,
    shape: tuple[int, ...],
    dtype: np.dtype,
    chunk_rows: int,
    shard_rows: int,
    codecs: Sequence | None,
    fill_value,
    attributes: dict | None = None,
):
    """Create the metadata of a sharded array in a zarr group (no data is written).

    Parameters
    ----------
    group : a zarr v3 ``Group`` opened for writing.
    name : the array's path in the group.
    shape : full shape; chunks are (chunk_rows, *shape[1:]), the shard is (shard_rows, *shape[1:]).
    dtype, fill_value, attributes : as for ``zarr.create_array``.
    codecs : a chunk's codec chain (zarr codec objects in encoding order; ``None``: raw bytes), written with
        :data:`CHUNK_CHECKSUM` at its end (:func:`with_checksum`).

    Returns
    -------
    The zarr ``Array``.
    """
    filters, serializer, compressors = split_codecs(with_checksum(codecs))
    inner = tuple(max(1, int(s)) for s in shape[1:])
    return group.create_array(
        name,
        shape=tuple(int(s) for s in shape),
        dtype=np.dtype(dtype),
        chunks=(int(chunk_rows), *inner),
        shards=(int(shard_rows), *inner),
        filters=list(filters),
        serializer=serializer,
        compressors=list(compressors),
        fill_value=fill_value,
        attributes=attributes or {},
    )


class ShardWriter:
    """Write the single shard file of an array, one chunk at a time.

    Parameters
    ----------
    array_dir : the array's folder (its ``zarr.json`` may be written before or after the shard).
    n_chunks : chunks in the shard (shard_rows / chunk_rows); None: as many as are added (the array's metadata
        is then created after :meth:`close`, with ``shard_rows = len(writer) * chunk_rows``).
    rank : the array's rank (the shard's key is ``c/0/.../0``).
    codecs : the array's chunk codecs (an array spec's chain; ``None``: raw bytes).
    """

    def __init__(self, array_dir: str | Path, n_chunks: int | None, rank: int, codecs: Sequence | None):
        self.path = Path(array_dir, "c", *(["0"] * rank))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.codecs = with_checksum(codecs)
        split_codecs(self.codecs)  # refuse a chain the writer does not run now, before any chunk
        self._chain: ChunkCodecs | None = None  # resolved for the first chunk's dtype and shape
        self.n_chunks = n_chunks
        self._index: list[tuple[int, int]] = []
        self._pos = 0
        self._f = open(self.path, "w+b")

    def __len__(self) -> int:
        return len(self._index)

    @property
    def nbytes(self) -> int:
        """Encoded bytes of the chunks added (the shard file without its index)."""
        return self._pos

    def add(self, chunk: np.ndarray) -> int:
        """Encode and append the next chunk (full chunk shape, C order); return its encoded size."""
        if self._chain is None:
            self._chain = ChunkCodecs(resolve_codecs(self.codecs, chunk.dtype, chunk.shape), chunk.dtype)
        return self.add_encoded(self._chain.encode(chunk, str(self.path)))

    def add_encoded(self, data: bytes) -> int:
        """Append the next chunk, already encoded by :func:`encode_chunk` with these codecs; return its size."""
        if self.n_chunks is not None and len(self._index) >= self.n_chunks:
            raise StoreError(f"{self.path}: more chunks than the shard holds ({self.n_chunks})")
        self._f.write(data)
        self._index.append((self._pos, len(data)))
        self._pos += len(data)
        return len(data)

    def rewrite(self, recode) -> None:
        """Replace every chunk added so far by ``recode(encoded chunk) -> encoded chunk``, one chunk at a time
        (memory: one chunk), through a new file that then takes this one's place."""
        self._f.flush()
        tmp = self.path.with_name(self.path.name + ".rewrite")
        index, pos = [], 0
        try:
            with open(tmp, "wb") as out:
                for offset, n in self._index:
                    data = recode(os.pread(self._f.fileno(), n, offset))
                    out.write(data)
                    index.append((pos, len(data)))
                    pos += len(data)
            os.replace(tmp, self.path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self._f.close()
        self._f = open(self.path, "r+b")
        self._f.seek(pos)
        self._index, self._pos = index, pos

    def close(self) -> None:
        """Write the index and its checksum, and close the file."""
        if self._f.closed:
            return
        n = len(self._index) if self.n_chunks is None else self.n_chunks
        index = np.full((n, 2), EMPTY, dtype="<u8")
        if self._index:
            index[: len(self._index)] = np.asarray(self._index, dtype="<u8")
        index_bytes = index.tobytes()
        self._f.write(index_bytes)
        self._f.write(np.uint32(crc32c(index_bytes)).astype("<u4").tobytes())
        self._f.close()

    def abort(self) -> None:
        self._f.close()


def write_sharded(
    group,
    name: str,
    data: np.ndarray,
    chunk_rows: int,
    codecs: Sequence | None,
    fill_value,
    attributes: dict | None = None,
) -> None:
    """Create and write a small sharded array from one in-memory array (offsets and the like)."""
    n = data.shape[0]
    n_chunks = max(1, -(-n // chunk_rows))
    arr = create_array(
        group, name, data.shape, data.dtype, chunk_rows, n_chunks * chunk_rows, codecs, fill_value, attributes
    )
    if n == 0:
        return
    w = ShardWriter(array_dir_of(arr), n_chunks, data.ndim, codecs)
    try:
        for k in range(n_chunks):
            block = data[k * chunk_rows : (k + 1) * chunk_rows]
            if len(block) < chunk_rows:
                pad = np.full((chunk_rows, *data.shape[1:]), fill_value, dtype=data.dtype)
                pad[: len(block)] = block
                block = pad
            w.add(block)
    finally:
        w.close()


def array_dir_of(arr) -> Path:
    """The folder of a zarr array in a ``LocalStore``."""
    return Path(arr.store.root, arr.path)


class ShardedArray:
    """Fast reader of a sharded array chunked along axis 0 (see the module docstring).

    Holds no open file (one ``open``/``pread``/``close`` per read), so it survives ``fork``; the shard index
    is read once and kept. The codecs are zarr's objects made from ``zarr.json`` by zarr's codec registry.

    Parameters
    ----------
    array_dir : the array's folder.
    meta : its ``zarr.json``, parsed (default: read from the folder).

    Raises
    ------
    NotImplementedError
        The array's metadata is not of the supported form (use :class:`ZarrArray`).
    """

    def __init__(self, array_dir: str | Path, meta: dict | None = None):
        self.dir = Path(array_dir)
        if meta is None:
            meta = _read_meta(self.dir)
        self.meta = meta
        self.attrs: dict = meta.get("attributes", {}) or {}
        self.shape = tuple(int(s) for s in meta["shape"])
        sharding = _sharding_codec(meta)
        shard_shape = tuple(int(s) for s in meta["chunk_grid"]["configuration"]["chunk_shape"])
        chunk_shape = tuple(int(s) for s in sharding.chunk_shape)
        if (
            len(self.shape) < 1
            or chunk_shape[1:] != shard_shape[1:]
            or tuple(max(1, s) for s in self.shape[1:]) != shard_shape[1:]
            or self.shape[0] > shard_shape[0]
        ):
            raise NotImplementedError("unsupported sharding layout")
        self.dtype = np.dtype(meta["data_type"]).newbyteorder("<")
        try:
            self.codecs = ChunkCodecs(sharding.codecs, self.dtype)
        except ValueError as e:
            raise NotImplementedError(str(e)) from None
        self.order = self.codecs.order  # the chunk's axes as stored (zarr's transpose codec)
        self.quantized = self.codecs.quantized  # (quantum, columns, nan) of occdata.quantized_delta
        if self.quantized is not None:
            width = int(np.prod(chunk_shape[1:]))
            if self.dtype != np.float32 or self.quantized[1] > width:
                raise NotImplementedError(
                    f"{point_codec.NAME}: {self.quantized[1]} quantized columns of {self.dtype} rows of {width}"
                )
        self.compressed = self.codecs.compressed
        self.chunk_shape = chunk_shape
        self.chunk_rows = chunk_shape[0]
        self.fill_value = _fill(meta.get("fill_value"), self.dtype)
        self.n_chunks = shard_shape[0] // self.chunk_rows
        self.path = self.dir.joinpath("c", *(["0"] * len(self.shape)))
        self._stored = self.codecs.stored(chunk_shape)
        self._index: np.ndarray | None = None

    def _load_index(self, fd: int) -> np.ndarray:
        size = self.n_chunks * _INDEX_ENTRY + _CRC_BYTES
        end = os.fstat(fd).st_size
        raw = os.pread(fd, size, end - size)
        if len(raw) != size or end < size:
            raise StoreError(f"{self.path}: shard file too short for its index ({end} bytes)")
        body, crc = raw[:-_CRC_BYTES], int(np.frombuffer(raw[-_CRC_BYTES:], dtype="<u4")[0])
        if crc32c(body) != crc:
            raise StoreError(f"{self.path}: the shard index fails its crc32c check (corrupt file)")
        index = np.frombuffer(body, dtype="<u8").reshape(self.n_chunks, 2).copy()
        self._index = index
        return index

    def chunks(self, first: int, last: int) -> list[np.ndarray]:
        """Decoded chunks ``first .. last`` (inclusive), each of the full chunk shape, writable.

        Raises
        ------
        StoreError
            The shard file is missing (a store copied without it: never served as fill values), its index or a
            chunk fails its crc32c, or a chunk does not decode; the message names the file and the chunk.
        """
        out = []
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            raise StoreError(f"{self.path}: missing (the array's data file: the store is incomplete)") from None
        try:
            index = self._index if self._index is not None else self._load_index(fd)
            for k in range(first, last + 1):
                offset, nbytes = index[k]
                if offset == EMPTY:
                    out.append(np.full(self.chunk_shape, self.fill_value, dtype=self.dtype))
                    continue
                where = f"{self.path}: chunk {k}"
                buf = np.empty(self._stored[0], dtype=self._stored[1])
                if self.compressed:
                    raw = memoryview(os.pread(fd, int(nbytes), int(offset)))
                    _blosc_decode(check_crc32c(raw, where) if self.codecs.checksum else raw, buf, where)
                else:  # read straight into the chunk's buffer, the checksum beside it
                    view = memoryview(buf.reshape(-1).view(np.uint8))
                    crc = bytearray(_CRC_BYTES if self.codecs.checksum else 0)
                    if int(nbytes) != len(view) + len(crc) or os.preadv(fd, [view, crc], int(offset)) != nbytes:
                        raise StoreError(f"{where}: truncated or of the wrong size; the file is damaged")
                    if crc and crc32c(view) != int.from_bytes(crc, "little"):
                        raise StoreError(f"{where}: fails its crc32c check; the file is damaged")
                out.append(self.codecs.undo_filters(buf))
        finally:
            os.close(fd)
        return out

    def chunk(self, k: int) -> np.ndarray:
        """Decoded chunk ``k`` along axis 0 (full chunk shape)."""
        return self.chunks(k, k)[0]

    def rows(self, start: int, stop: int) -> np.ndarray:
        """``array[start:stop]`` (rows along axis 0), a new writable array."""
        if not (0 <= start <= stop <= self.shape[0]):
            raise IndexError(f"rows {start}:{stop} out of range for {self.dir} of {self.shape[0]} rows")
        if start == stop:
            return np.empty((0, *self.shape[1:]), dtype=self.dtype)
        r = self.chunk_rows
        first, last = start // r, (stop - 1) // r
        blocks = self.chunks(first, last)
        if first == last:
            out = blocks[0][start - first * r : stop - first * r]
            return out if len(out) == r else out.copy()
        out = np.empty((stop - start, *self.shape[1:]), dtype=self.dtype)
        pos = 0
        for k, block in zip(range(first, last + 1), blocks, strict=True):
            a = max(start, k * r) - k * r
            b = min(stop, (k + 1) * r) - k * r
            out[pos : pos + b - a] = block[a:b]
            pos += b - a
        return out


class ZarrArray:
    """The same reading interface through zarr itself (any layout zarr reads; slower per call)."""

    def __init__(self, array_dir: str | Path, meta: dict | None = None):
        import zarr

        self.dir = Path(array_dir)
        self.meta = meta if meta is not None else _read_meta(self.dir)
        self.attrs = self.meta.get("attributes", {}) or {}
        self._array = zarr.open_array(zarr.storage.LocalStore(self.dir, read_only=True), mode="r")
        self.shape = tuple(self._array.shape)
        self.dtype = np.dtype(self._array.dtype)

    def rows(self, start: int, stop: int) -> np.ndarray:
        if not (0 <= start <= stop <= self.shape[0]):
            raise IndexError(f"rows {start}:{stop} out of range for {self.dir} of {self.shape[0]} rows")
        return np.asarray(self._array[start:stop])


def open_array(array_dir: str | Path, fast: bool = True) -> ShardedArray | ZarrArray:
    """A reader for the array in ``array_dir``: the fast one when its layout allows, else zarr's."""
    meta = _read_meta(Path(array_dir))
    if fast:
        try:
            return ShardedArray(array_dir, meta)
        except (NotImplementedError, KeyError, TypeError, ValueError):
            pass
    return ZarrArray(array_dir, meta)


def chunks_checksummed(array_dir: str | Path) -> bool:
    """Whether the chunks of the array in ``array_dir`` end in a crc32c (:data:`CHUNK_CHECKSUM`): every array
    the store writes now; arrays written before have none. Read from its ``zarr.json``, through zarr's codecs.

    Raises
    ------
    StoreError
        No ``zarr.json`` there, or an unreadable one.
    """
    try:
        sharding = _sharding_codec(_read_meta(Path(array_dir)))
    except NotImplementedError:
        return False
    return bool(sharding.codecs) and isinstance(sharding.codecs[-1], Crc32cCodec)


def _read_meta(array_dir: Path) -> dict:
    path = array_dir / "zarr.json"
    try:
        with open(path, "rb") as f:
            return json.load(f)
    except FileNotFoundError:
        raise StoreError(f"{array_dir}: not a zarr array (no zarr.json); the store is incomplete") from None
    except ValueError as e:
        raise StoreError(f"{path}: unreadable zarr metadata ({e})") from None


def _sharding_codec(meta: dict) -> ShardingCodec:
    """The ``sharding_indexed`` codec of an array's metadata, as zarr's object, if the array is of the form
    :class:`ShardedArray` reads (one shard file per array at the default chunk key, the index at its end as
    little-endian bytes + crc32c); else NotImplementedError."""
    codecs = meta.get("codecs") or []
    key = meta.get("chunk_key_encoding") or {}
    if (
        meta.get("zarr_format") != 3
        or meta.get("node_type") != "array"
        or (meta.get("chunk_grid") or {}).get("name") != "regular"
        or key.get("name") != "default"
        or (key.get("configuration") or {}).get("separator", "/") != "/"
        or meta.get("storage_transformers")
        or len(codecs) != 1
        or codecs[0].get("name") != "sharding_indexed"
    ):
        raise NotImplementedError("not a single-codec sharded array")
    try:
        sharding = get_codec_class("sharding_indexed").from_dict(codecs[0])
    except Exception as e:  # zarr's registry and codecs raise KeyError, TypeError, ValueError, ...
        raise NotImplementedError(f"codecs zarr does not parse here ({type(e).__name__}: {e})") from None
    index = [c.to_dict() for c in sharding.index_codecs]
    if (
        not isinstance(sharding, ShardingCodec)
        or _config(sharding).get("index_location", "end") != "end"
        or [c["name"] for c in index] != ["bytes", "crc32c"]
        or (index[0].get("configuration") or {}).get("endian", "little") != "little"
    ):
        raise NotImplementedError("unsupported shard index")
    return sharding


def _fill(value, dtype: np.dtype):
    if value is None:
        return 0
    if isinstance(value, str):  # "NaN", "Infinity", ... in zarr v3 JSON
        return np.array(float(value.replace("Infinity", "inf")), dtype=dtype)[()]
    return np.array(value).astype(dtype)[()]


def _blosc_decode(raw: bytes, out: np.ndarray, where: Path) -> None:
    from numcodecs import blosc

    try:
        blosc.decompress(raw, out)
    except Exception as e:  # numcodecs raises RuntimeError / ValueError on corrupt input
        raise StoreError(f"{where}: cannot decode a chunk ({e}); the file is corrupt") from None
