"""What an array of a store is: :class:`ArraySpec` (kind, dtype, per-frame shape, fill, codecs, chunking).

Two kinds of per-frame arrays:

* ``"fixed"`` — one n-d array per frame, e.g. ``image`` (H, W, 3) uint8, stored as (F, *max_shape) with one
  frame per chunk. Sizes may vary between frames (KITTI images do): a part stores every frame padded with
  ``fill_value`` to the part's largest shape, records each frame's true shape, and :meth:`Store.read` crops it
  back. ``None`` in ``inner_shape`` marks a dimension that may vary.
* ``"ragged"`` — a variable number of rows per frame, e.g. ``points`` (N, C) float32: all frames' rows are
  concatenated into ``values`` (P_total, *inner_shape), chunked along rows, with ``offsets`` (F + 1,) int64.
  ``None`` in ``inner_shape`` marks a dimension that is free but the same for every frame of a part.

A spec's codecs are zarr's own codec objects (``zarr.codecs``), the chain of one chunk in encoding order, as
zarr writes it into the array's ``zarr.json``: ``(BytesCodec(), BloscCodec(...))``, with an array -> array codec
before ``bytes`` where one is wanted (``TransposeCodec``, or :class:`~occdata.store.point_codec.QuantizedDeltaCodec`
for quantized points). The store's own JSON (``part.json``, the manifest, the arrays' attributes) describes them
in its older form, ``{"cname", "clevel", "shuffle"[, "typesize", "blocksize", "quantum", "quantized_columns",
"quantized_nan", "order"]}``: :func:`codecs_to_json` and :func:`codecs_from_json`.

The writer finds the spec of an array by name among the specs given to it, then :data:`DEFAULT_SPECS`; a
label array ``labels/<set>/<name>`` matches a spec named ``labels/*/<name>``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from zarr.codecs import BloscCodec, BytesCodec, TransposeCodec

from occdata.errors import StoreError
from occdata.store import point_codec  # registers the zarr codec occdata.quantized_delta
from occdata.store.point_codec import QuantizedDeltaCodec
from occdata.store.shards import resolve_codecs, split_codecs

KINDS = ("fixed", "ragged")
SHUFFLES = ("noshuffle", "shuffle", "bitshuffle")
_JSON_KEYS = (
    "cname", "clevel", "shuffle", "typesize", "blocksize", "quantum", "quantized_columns", "quantized_nan", "order",
)  # fmt: skip

UNCOMPRESSED = (BytesCodec(),)
"""The chunk's bytes as they are (already-compressed bytes such as PNG)."""

# The settings chosen with benchmarks/store_codecs.py on real KITTI frames (figures in schemas/README.md and
# benchmarks/README.md, "Codec choices"): among the Blosc zstd settings whose single-threaded decode is within
# 1.2x of the fastest, the smallest; then the conversion's encode time decided KITTI's points (zstd 1 by
# 16-byte rows), voxel grids stay at zstd 5 (the goal of 100 KB a grid), in 1 MiB Blosc blocks (smaller and
# faster). A BloscCodec without a typesize shuffles by the dtype's item size.
CODEC_INTEGERS = (BytesCodec(), BloscCodec(cname="zstd", clevel=5, shuffle="noshuffle"))  # depth_index, laser, offsets
CODEC_VOXELS = (BytesCodec(), BloscCodec(cname="zstd", clevel=5, shuffle="noshuffle", blocksize=1 << 20))
# KITTI's (N, 4) float32 points in 256 KiB blocks: smaller again and faster to decode
CODEC_KITTI_POINTS = (
    BytesCodec(),
    BloscCodec(cname="zstd", clevel=1, shuffle="shuffle", typesize=16, blocksize=1 << 18),
)
CODEC_FLOATS = (BytesCodec(), BloscCodec(cname="zstd", clevel=5, shuffle="shuffle"))  # points
# image: lz4, not zstd: decoding is the loader's limit (benchmarks/loader.py, 'decode floor'); lz4 decodes and
# encodes several times faster, for somewhat more bytes
CODEC_PIXELS = (BytesCodec(), BloscCodec(cname="lz4", clevel=5, shuffle="noshuffle"))
# a stored dense depth map: lz4 by float32 bytes, for the same reason (zstd: 13 % smaller, 3.5x slower to decode)
CODEC_DENSE_DEPTH = (BytesCodec(), BloscCodec(cname="lz4", clevel=5, shuffle="shuffle"))

DEFAULT_CHUNK_ROWS = 1 << 16

_AUTO = "auto"


def codecs_from_json(d: dict | None) -> tuple:
    """The zarr codecs of a codec entry of the store's JSON (``None``: :data:`UNCOMPRESSED`).

    Parameters
    ----------
    d : ``{"cname": "zstd", "clevel": 3, "shuffle": "bitshuffle"}`` (those defaults when left out) and
        optionally ``"typesize"`` (bytes Blosc shuffles by; 0 or absent: the dtype's), ``"blocksize"`` (bytes
        Blosc compresses as one block; 0 or absent: Blosc's choice), ``"quantum"`` and ``"quantized_columns"``
        (``QuantizedDeltaCodec`` before ``bytes``: the first columns stored as differences of their number of
        quanta, a power of two in metres; ``"quantized_nan": true`` to keep NaNs there), ``"order"``
        (``TransposeCodec`` before ``bytes``: a permutation of a chunk's axes, the leading frame or row axis
        included).

    Returns
    -------
    ``([TransposeCodec | QuantizedDeltaCodec], BytesCodec(), BloscCodec(...))``.

    Raises
    ------
    ValueError
        An unknown key or a value out of range; both an order and a quantum.
    """
    if d is None:
        return UNCOMPRESSED
    unknown = set(d) - set(_JSON_KEYS)
    if unknown:
        raise ValueError(f"unknown codec settings {sorted(unknown)} (known: {', '.join(_JSON_KEYS)})")
    shuffle = d.get("shuffle", "bitshuffle")
    if shuffle not in SHUFFLES:
        raise ValueError(f"shuffle must be one of {', '.join(SHUFFLES)}, got {shuffle!r}")
    clevel, typesize, blocksize = d.get("clevel", 3), d.get("typesize", 0), d.get("blocksize", 0)
    if not (0 <= int(clevel) <= 9):
        raise ValueError(f"clevel must be in 0..9, got {clevel!r}")
    if not (0 <= int(typesize) <= 255):
        raise ValueError(f"typesize must be in 0..255 (0: the dtype's), got {typesize!r}")
    if int(blocksize) < 0:
        raise ValueError(f"blocksize must be >= 0 bytes (0: Blosc's choice), got {blocksize!r}")
    chain = []
    order = tuple(int(a) for a in d.get("order", ()) or ())
    if order:
        if sorted(order) != list(range(len(order))):
            raise ValueError(f"order must be a permutation of 0..n-1 (a chunk's axes), got {d['order']!r}")
        chain.append(TransposeCodec(order=order))
    quantum, n = d.get("quantum", 0.0), d.get("quantized_columns", 0)
    if quantum or n:
        if not isinstance(n, int | np.integer) or isinstance(n, bool) or n < 1:
            raise ValueError(f"quantized_columns must be an integer >= 1 with a quantum (0 for neither), got {n!r}")
        if order:
            raise ValueError("a codec transposes (order) or quantizes rows (quantum), not both")
        nan = d.get("quantized_nan", False)
        if not isinstance(nan, bool):
            raise ValueError(f"quantized_nan must be true or false, got {nan!r}")
        chain.append(QuantizedDeltaCodec(quantum=point_codec.check_quantum(quantum), columns=int(n), nan=nan))
    blosc = BloscCodec(
        cname=d.get("cname", "zstd"),
        clevel=int(clevel),
        shuffle=shuffle,
        typesize=int(typesize) or None,
        blocksize=int(blocksize),
    )
    return (*chain, BytesCodec(), blosc)


def codecs_to_json(codecs: Sequence, dtype, chunk_shape: Sequence[int]) -> dict | None:
    """The store's JSON entry of a chunk's codecs (:func:`codecs_from_json`'s inverse): None for
    :data:`UNCOMPRESSED`; the Blosc settings as zarr writes them for chunks of ``dtype`` and ``chunk_shape``, a
    typesize only where it is not the dtype's item size, a blocksize only where not 0.

    Raises
    ------
    ValueError
        A chain the store does not write (:func:`~occdata.store.shards.split_codecs`), array -> array codecs
        without a ``BloscCodec`` after them, or both a transpose and a quantizer (no JSON for them).
    """
    filters, _, compressors = split_codecs(codecs)
    if not compressors:
        if filters:
            raise ValueError(f"array -> array codecs {filters!r} need a BloscCodec after them (the store's JSON)")
        return None
    if len(filters) > 1:
        raise ValueError("a codec transposes (order) or quantizes rows (quantum), not both")
    cfg = resolve_codecs(codecs, dtype, chunk_shape)[-1].to_dict()["configuration"]
    d = {"cname": cfg["cname"], "clevel": cfg["clevel"], "shuffle": cfg["shuffle"]}
    typesize = 0 if cfg["typesize"] == np.dtype(dtype).itemsize else cfg["typesize"]
    q = _quantizer(codecs)
    order = [int(a) for a in filters[0].to_dict()["configuration"]["order"]] if filters and q is None else []
    optional = (
        ("typesize", typesize),
        ("blocksize", cfg.get("blocksize", 0)),
        ("quantum", 0.0 if q is None else q.quantum),
        ("quantized_columns", 0 if q is None else q.columns),
        ("quantized_nan", q is not None and q.nan),
        ("order", order),
    )
    return d | {k: v for k, v in optional if v}  # stores written before: same JSON


def describe_codecs(codecs: Sequence, dtype, chunk_shape: Sequence[int]) -> str:
    """A short name of a chunk's codecs, e.g. ``qdelta-2^-8x3+blosc-zstd-2-bitshuffle-16-bs1048576`` or
    ``none`` (from :func:`codecs_to_json`: typesize and blocksize shown where not the defaults)."""
    d = codecs_to_json(codecs, dtype, chunk_shape)
    if d is None:
        return "none"
    name = f"blosc-{d['cname']}-{d['clevel']}-{d['shuffle']}" + (f"-{d['typesize']}" if "typesize" in d else "")
    name += f"-bs{d['blocksize']}" if "blocksize" in d else ""
    if "quantum" in d:
        nan = "-nan" if d.get("quantized_nan") else ""
        name = f"qdelta-2^{math.frexp(d['quantum'])[1] - 1}x{d['quantized_columns']}{nan}+{name}"
    if "order" in d:
        name = f"transpose{''.join(map(str, d['order']))}+{name}"
    return name


def _quantizer(codecs: Sequence) -> QuantizedDeltaCodec | None:
    return next((c for c in codecs if isinstance(c, QuantizedDeltaCodec)), None)


@dataclass(frozen=True)
class ArraySpec:
    """One per-frame array of a store.

    Parameters
    ----------
    name : the array's name, e.g. "image", "points", "labels/default/depth_index" (or "labels/*/depth_index"
        for every label set).
    kind : "fixed" or "ragged" (module docstring).
    dtype : numpy dtype; a frame's array must have exactly this dtype (no silent casts).
    inner_shape : fixed: the per-frame shape; ragged: the shape of one row (``()`` for scalars). ``None``
        entries are free dimensions (fixed: may vary per frame; ragged: constant within a part).
    fill_value : padding of fixed arrays (and of the last, partial row chunk of ragged ones), e.g. -1 for
        "unknown" voxels and invalid depth bins.
    codecs : the chunk's zarr codecs in encoding order (module docstring): zero or more of ``TransposeCodec``
        (its order permutes the 1 + len(inner_shape) axes of a chunk) and ``QuantizedDeltaCodec`` (not both),
        ``BytesCodec()``, and at most one ``BloscCodec`` (required after an array -> array codec); ``None`` or
        :data:`UNCOMPRESSED` for the bytes as they are; "auto" for the default of this dtype and kind
        (:func:`default_codecs`). ``QuantizedDeltaCodec`` needs a ragged float32 array, rows of at least its
        ``columns`` values and a ``fill_value`` on its grid. Stored as a tuple.
    chunk_rows : ragged arrays: rows per chunk (a power of two; 2^16 by default).
    """

    name: str
    kind: str
    dtype: np.dtype
    inner_shape: tuple = ()
    fill_value: int | float = 0
    codecs: tuple | str | None = field(default=_AUTO)
    chunk_rows: int = DEFAULT_CHUNK_ROWS

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or self.name.startswith("/") or "//" in self.name:
            raise ValueError(f"an array name must be a non-empty relative path, got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"kind must be 'fixed' or 'ragged', got {self.kind!r} (array {self.name!r})")
        dtype = np.dtype(self.dtype)
        if dtype.kind not in "biuf":
            raise ValueError(f"array {self.name!r}: dtype must be numeric or bool, got {dtype}")
        object.__setattr__(self, "dtype", dtype)
        shape = tuple(None if d is None else int(d) for d in self.inner_shape)
        object.__setattr__(self, "inner_shape", shape)
        codecs = self.codecs
        if isinstance(codecs, str) and codecs == _AUTO:
            codecs = default_codecs(self.kind, dtype, shape)
        elif codecs is None:
            codecs = UNCOMPRESSED
        elif isinstance(codecs, str) or not isinstance(codecs, Sequence):
            raise ValueError(
                f"array {self.name!r}: codecs must be a sequence of zarr codecs, None or 'auto', got {codecs!r}"
            )
        codecs = tuple(codecs)
        try:
            filters, _, compressors = split_codecs(codecs)
        except ValueError as e:
            raise ValueError(f"array {self.name!r}: {e}") from None
        if filters and not compressors:
            raise ValueError(f"array {self.name!r}: array -> array codecs need a BloscCodec after them")
        if len(filters) > 1:
            raise ValueError(f"array {self.name!r}: a codec transposes (order) or quantizes rows (quantum), not both")
        object.__setattr__(self, "codecs", codecs)
        for f in filters:
            order = tuple(f.to_dict()["configuration"]["order"]) if isinstance(f, TransposeCodec) else None
            if order is not None and len(order) != 1 + len(shape):
                raise ValueError(
                    f"array {self.name!r}: the codec's order {order} must permute the {1 + len(shape)} axes of a "
                    f"chunk (the frame or row axis, then {len(shape)} of the array)"
                )
        rows = int(self.chunk_rows)
        if rows < 1 or rows & (rows - 1):
            raise ValueError(f"array {self.name!r}: chunk_rows must be a power of two, got {self.chunk_rows}")
        object.__setattr__(self, "chunk_rows", rows)
        if _quantizer(codecs) is not None:
            self._check_filter()

    def _check_filter(self) -> None:
        """A quantized codec: a float32 array whose rows hold the quantized columns, a fill on the grid."""
        q = _quantizer(self.codecs)
        what = f"the codec {point_codec.NAME} (2^{math.frexp(q.quantum)[1] - 1} x {q.columns} columns)"
        if self.kind != "ragged":
            raise ValueError(f"array {self.name!r}: {what} is for ragged arrays (rows of points) only")
        if self.dtype != np.float32:
            raise ValueError(f"array {self.name!r}: {what} quantizes float32 only, not {self.dtype}")
        row = self.inner_shape
        if None not in row and math.prod(row) < q.columns:
            raise ValueError(
                f"array {self.name!r}: rows of shape {row} hold fewer than the {q.columns} columns {what} quantizes"
            )
        fill = np.full((1, q.columns), self.fill_value, dtype=np.float32)
        if fill[0, 0] != self.fill_value or point_codec.find_refused(fill, q.quantum, q.columns):
            raise ValueError(
                f"array {self.name!r}: fill_value {self.fill_value!r} is not a float32 multiple of the codec's "
                f"quantum {q.quantum!r}"
            )

    @property
    def rank(self) -> int:
        """ndim of one frame's array (fixed) or of the stored values (ragged: 1 + row rank)."""
        return len(self.inner_shape) + (1 if self.kind == "ragged" else 0)

    @property
    def probe_chunk(self) -> tuple[int, ...]:
        """A chunk shape of this array (free dimensions: 4, or the quantized columns) for what depends only on
        the chunk's rank and dtype (:func:`~occdata.store.shards.resolve_codecs`)."""
        q = _quantizer(self.codecs)
        free = max(4, q.columns) if q is not None else 4
        return (1, *(free if d is None else d for d in self.inner_shape))

    def renamed(self, name: str) -> ArraySpec:
        """The same spec under another name (a wildcard label spec made concrete)."""
        return replace(self, name=name)

    def check(self, a: np.ndarray, where: str) -> np.ndarray:
        """Check one frame's array against the spec; return it C-contiguous.

        Raises
        ------
        StoreError
            Wrong type, dtype, rank or size, or (a codec with a quantum) a value of a quantized column off
            the quantum's grid, in a sentence naming the array and ``where`` (and the value, row, column).
        """
        if not isinstance(a, np.ndarray):
            raise StoreError(f"{where}: array {self.name!r} must be a numpy array, got {type(a).__name__}")
        if a.dtype != self.dtype:
            raise StoreError(f"{where}: array {self.name!r} has dtype {a.dtype}, its spec says {self.dtype}")
        expect = self.inner_shape if self.kind == "fixed" else (None, *self.inner_shape)
        if a.ndim != len(expect) or any(e is not None and e != s for e, s in zip(expect, a.shape, strict=True)):
            shown = tuple("*" if e is None else e for e in expect)
            raise StoreError(f"{where}: array {self.name!r} has shape {a.shape}, its spec says {shown}")
        a = np.ascontiguousarray(a)
        q = _quantizer(self.codecs)
        if q is not None and a.shape[0]:
            width = math.prod(a.shape[1:])
            if width < q.columns:
                raise StoreError(
                    f"{where}: array {self.name!r} has rows of {width} values, fewer than the "
                    f"{q.columns} columns its codec {point_codec.NAME} quantizes"
                )
            err = point_codec.find_refused(a, q.quantum, q.columns, f"{where}: array {self.name!r}", q.nan)
            if err is not None:
                raise err
        return a

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "dtype": self.dtype.str.lstrip("<>|=") if self.dtype.kind != "b" else "bool",
            "inner_shape": list(self.inner_shape),
            "fill_value": self.fill_value,
            "codec": codecs_to_json(self.codecs, self.dtype, self.probe_chunk),
            "chunk_rows": self.chunk_rows,
        }

    @classmethod
    def from_dict(cls, name: str, d: dict) -> ArraySpec:
        return cls(
            name,
            d["kind"],
            np.dtype(d["dtype"]),
            tuple(d["inner_shape"]),
            d.get("fill_value", 0),
            codecs_from_json(d.get("codec")),
            d.get("chunk_rows", DEFAULT_CHUNK_ROWS),
        )


def default_codecs(kind: str, dtype: np.dtype, inner_shape: tuple) -> tuple:
    """The benchmark's choice for an array of this kind and dtype (schemas/README.md, 'Codecs')."""
    dtype = np.dtype(dtype)
    if dtype.kind == "f":
        return CODEC_FLOATS
    if kind == "fixed" and dtype == np.uint8 and len(inner_shape) == 3 and inner_shape[-1] in (3, 4):
        return CODEC_PIXELS
    return CODEC_INTEGERS


DEFAULT_SPECS: tuple[ArraySpec, ...] = (
    ArraySpec("image", "fixed", np.uint8, (None, None, 3), fill_value=0),
    ArraySpec("image_bytes", "ragged", np.uint8, (), codecs=UNCOMPRESSED, chunk_rows=1 << 18),
    # 2^14 rows (256 KiB) a chunk: a frame's ~60k points then decode little more than their own rows
    ArraySpec("points", "ragged", np.float32, (None,), codecs=CODEC_KITTI_POINTS, chunk_rows=1 << 14),
    ArraySpec("laser", "ragged", np.uint8, ()),
    ArraySpec("labels/*/depth_index", "fixed", np.int16, (None, None), fill_value=-1),
    ArraySpec("labels/*/voxel_occupancy", "fixed", np.int8, (None, None, None), fill_value=-1, codecs=CODEC_VOXELS),
    ArraySpec("labels/*/depth_dense", "fixed", np.float32, (None, None), fill_value=0, codecs=CODEC_DENSE_DEPTH),
)


def label_array_name(name: str) -> tuple[str, str] | None:
    """``("default", "depth_index")`` for ``"labels/default/depth_index"``; None for a non-label array."""
    parts = name.split("/")
    if len(parts) == 3 and parts[0] == "labels" and parts[1] and parts[2]:
        return parts[1], parts[2]
    return None


class SpecTable:
    """Looks up the spec of an array name: given specs first, then :data:`DEFAULT_SPECS`."""

    def __init__(self, specs: Iterable[ArraySpec] = ()):
        self._specs: dict[str, ArraySpec] = {s.name: s for s in DEFAULT_SPECS}
        for s in specs:
            if not isinstance(s, ArraySpec):
                raise TypeError(f"specs must be ArraySpec objects, got {type(s).__name__}")
            self._specs[s.name] = s

    def __iter__(self) -> Iterator[ArraySpec]:
        """The table's specs: :data:`DEFAULT_SPECS` first, each replaced by a given spec of its name."""
        return iter(self._specs.values())

    def with_specs(self, specs: Iterable[ArraySpec]) -> SpecTable:
        """A new table of this one's specs with ``specs`` over them (this one unchanged)."""
        return SpecTable([*self, *specs])

    def __call__(self, name: str, where: str = "") -> ArraySpec:
        """The spec of ``name``.

        Raises
        ------
        StoreError
            No spec covers the name.
        """
        spec = self._specs.get(name)
        if spec is not None:
            return spec
        label = label_array_name(name)
        if label is not None:
            spec = self._specs.get(f"labels/*/{label[1]}")
            if spec is not None:
                return spec.renamed(name)
        known = ", ".join(sorted(self._specs))
        raise StoreError(
            f"{where + ': ' if where else ''}no ArraySpec for array {name!r}; give one to "
            "StoreWriter(specs=...) "
            f"or write_part(specs=...) (known: {known})"
        )
