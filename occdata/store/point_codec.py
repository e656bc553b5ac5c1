"""``occdata.quantized_delta``: a lossless zarr v3 array -> array codec for quantized float32 points.

Waymo points are stored with x, y, z rounded to multiples of a power-of-two quantum q (``--point-quantum``,
2^-8 m by default) and in LiDAR scan order, so that neighbouring rows are neighbouring returns. As float32
their bits still look noisy to a compressor; as integers k = x / q their differences along the scan are
small. This codec turns a (R, C) float32 chunk into a (R, C) int32 chunk:

* each of the first ``columns`` columns (x, y, z): the value's sign and its number of quanta m = |x| / q,
  folded into one integer ``c = m`` for x >= +0 and ``c = ~m = -m - 1`` for x <= -0 (so that -0.0, which the
  rounding of small negative coordinates gives, keeps its sign: a plain round(x / q) would store it as +0.0);
  then the difference along axis 0 (the first row against 0) and the zigzag map
  ``z = (d << 1) ^ (d >> 31)``, which turns small differences of either sign into small non-negative
  integers (high bit planes all zero, what Blosc's bit shuffle and zstd compress best);
* every other column (intensity): its float32 bit pattern, unchanged.

Decoding is the inverse: un-zigzag, cumulative sum, m * q (exact in float32: q is a power of two and
m <= 2^24) with the sign of c. A chunk decodes alone (the differences restart at its first row), so any chunk
of a sharded array reads alone. Chunks of more than two dimensions are seen as (R, C) with C the product of
the trailing dimensions; a 1-d chunk as (R, 1).

The codec is LOSSLESS or refuses: a value of a quantized column that is not exactly m * q with m an integer
<= 2^24 (off the grid, NaN, infinite, or too far) raises :class:`~occdata.errors.StoreError` naming the
value, its row and column; nothing is ever rounded here. Every float32 bit pattern of the other columns
round-trips (NaNs included). With ``nan`` (``capture_time``: NaN where the camera does not see a point) the
quiet NaN float32 makes for a missing value (``0x7FC00000``, numpy's ``np.float32("nan")``) is also taken in a
quantized column, as the code ``c = 2^24 + 1`` that no quantity uses; other NaNs are still refused.

Its zarr.json entry (inside ``sharding_indexed``, before ``bytes`` and ``blosc``)::

    {"name": "occdata.quantized_delta", "configuration": {"quantum": 0.00390625, "columns": 3}}

and with NaNs ``{"quantum": 2.384185791015625e-07, "columns": 1, "nan": true}``.

The class is registered with zarr when this module is imported, which ``import occdata.store`` does, so that
``zarr.open_array`` reads such arrays back as float32. The kernels are numba-compiled on first use (numba is
imported then, not with ``occdata.store``; single pass, no GIL; several times numpy's speed:
benchmarks/README.md, "Codec choices").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from zarr.abc.codec import ArrayArrayCodec
from zarr.dtype import Int32
from zarr.registry import register_codec

from occdata.errors import StoreError

NAME = "occdata.quantized_delta"
MAX_QUANTA = 1 << 24
"""The largest |x| / q stored: every integer up to 2^24 is exact in float32, so m * q is."""
NAN_CODE = MAX_QUANTA + 1
"""The code of the quiet NaN with ``nan`` (no value m <= 2^24 nor its complement ~m has it)."""
QUIET_NAN_BITS = 0x7FC00000


def check_quantum(quantum) -> float:
    """``quantum`` as a float if it is a power of two that float32 holds with 2^24 of it; else ValueError."""
    try:
        q = float(quantum)
    except (TypeError, ValueError):
        raise ValueError(f"the quantum must be a number, got {quantum!r}") from None
    if not (math.isfinite(q) and q > 0.0) or math.frexp(q)[0] != 0.5:
        raise ValueError(f"the quantum must be a power of two > 0 (e.g. 2^-8 = 0.00390625), got {quantum!r}")
    e = math.frexp(q)[1] - 1
    if not (-126 <= e <= 127 - 25):
        raise ValueError(f"the quantum 2^{e} is outside float32's normal range (2^-126 .. 2^102)")
    return q


def _check_columns(columns) -> int:
    n = int(columns)
    if n != columns or n < 1:
        raise ValueError(f"the number of quantized columns must be an integer >= 1, got {columns!r}")
    return n


def _as_2d(a: np.ndarray) -> np.ndarray:
    return a.reshape(a.shape[0], math.prod(a.shape[1:])) if a.ndim != 1 else a.reshape(-1, 1)


def _encode_kernel(x, bits, inv_q, q, n, nan, out):  # pragma: no cover - compiled
    """x (R, C) float32, bits its int32 view, out (R, C) int32; -1, or the flat index of a refused value."""
    R, C = x.shape
    for j in range(n):
        prev = np.int32(0)
        for i in range(R):
            if nan and bits[i, j] == 0x7FC00000:
                c = np.int32(16777217)  # NAN_CODE
                d = c - prev
                out[i, j] = (d << 1) ^ (d >> 31)
                prev = c
                continue
            a = abs(x[i, j])
            m = a * inv_q
            if not (m <= 16777216.0):  # also NaN
                return i * C + j
            k = np.int32(m)
            if np.float32(k) * q != a:
                return i * C + j
            c = ~k if bits[i, j] < 0 else k
            d = c - prev
            out[i, j] = (d << 1) ^ (d >> 31)
            prev = c
    for i in range(R):
        for j in range(n, C):
            out[i, j] = bits[i, j]
    return -1


def _decode_kernel(z, f, q, n, nan):  # pragma: no cover - compiled
    """In place: z (R, C) int32 codes, f the float32 view of the same memory."""
    R, C = z.shape
    for j in range(n):
        c = np.int32(0)
        for i in range(R):
            e = z[i, j]
            c += ((e >> 1) & np.int32(0x7FFFFFFF)) ^ -(e & np.int32(1))
            if nan and c == 16777217:  # NAN_CODE
                z[i, j] = np.int32(0x7FC00000)
                continue
            f[i, j] = np.float32(c ^ (c >> 31)) * q
            z[i, j] |= c & np.int32(-2147483648)


def _first_refused(x, bits, inv_q, q, n, nan):  # pragma: no cover - compiled
    R, C = x.shape
    for i in range(R):
        for j in range(n):
            if nan and bits[i, j] == 0x7FC00000:
                continue
            a = abs(x[i, j])
            m = a * inv_q
            if not (m <= 16777216.0) or np.float32(np.int32(m)) * q != a:
                return i * C + j
    return -1


_COMPILED: dict = {}


def _jit(kernel):
    """``kernel`` compiled by numba (on first use: ``import occdata.store`` loads no numba; cached on disk)."""
    compiled = _COMPILED.get(kernel)
    if compiled is None:
        import numba

        compiled = _COMPILED[kernel] = numba.njit(cache=True, nogil=True)(kernel)
    return compiled


def _refusal(x2: np.ndarray, flat: int, quantum: float, where: str, nan: bool = False) -> StoreError:
    C = x2.shape[1]
    row, col = divmod(int(flat), C)
    v = float(x2[row, col])
    e = math.frexp(quantum)[1] - 1
    if nan and math.isnan(v):
        bits = int(x2.view(np.uint32)[row, col])
        why = f"is a NaN of bits {bits:#010x}, not the quiet NaN {QUIET_NAN_BITS:#010x} the codec keeps"
    elif not math.isfinite(v):
        why = "is not finite"
    elif abs(v) / quantum > MAX_QUANTA:
        why = f"is more than 2^24 quanta from 0 (|x| > {MAX_QUANTA * quantum:g})"
    else:
        why = f"is not a multiple of the quantum {quantum!r} (2^{e}); round the values to it before storing"
    return StoreError(
        f"{where + ': ' if where else ''}the value {v!r} (row {row}, column {col}) of a column quantized by "
        f"{NAME} {why}: this codec is lossless and never rounds"
    )


def _prepare(a: np.ndarray, columns: int) -> np.ndarray:
    if a.dtype != np.float32:
        raise StoreError(f"{NAME} encodes float32 arrays only, got {a.dtype}")
    x2 = _as_2d(np.ascontiguousarray(a, dtype="<f4"))
    if columns > x2.shape[1]:
        raise StoreError(f"{NAME}: {columns} quantized columns, but the rows have {x2.shape[1]} values")
    return x2


def find_refused(a: np.ndarray, quantum: float, columns: int, where: str = "", nan: bool = False) -> StoreError | None:
    """The error :func:`encode` would raise for the float32 array ``a`` (rows along axis 0), or None."""
    x2 = _prepare(a, columns)
    flat = _jit(_first_refused)(x2, x2.view(np.int32), np.float32(1.0 / quantum), np.float32(quantum), columns, nan)
    return None if flat < 0 else _refusal(x2, flat, quantum, where, nan)


def encode(a: np.ndarray, quantum: float, columns: int, where: str = "", nan: bool = False) -> np.ndarray:
    """The int32 codes of the float32 array ``a`` (same shape; module docstring).

    Raises
    ------
    StoreError
        A value of a quantized column is not exactly m * quantum with m <= 2^24 nor (``nan``) the quiet NaN
        (naming ``where``, the value, its row and column), or ``a`` is not float32 or has fewer than
        ``columns`` values a row.
    """
    x2 = _prepare(a, columns)
    out = np.empty(x2.shape, dtype="<i4")
    flat = _jit(_encode_kernel)(
        x2, x2.view(np.int32), np.float32(1.0 / quantum), np.float32(quantum), columns, bool(nan), out
    )
    if flat >= 0:
        raise _refusal(x2, flat, quantum, where, nan)
    return out.reshape(a.shape)


def decode_into(codes: np.ndarray, quantum: float, columns: int, nan: bool = False) -> np.ndarray:
    """Decode the int32 ``codes`` IN PLACE (C-contiguous, writable); return the float32 view of them."""
    if codes.dtype != np.int32 or not codes.flags.c_contiguous or not codes.flags.writeable:
        raise ValueError("decode_into needs a writable C-contiguous int32 array")
    z2 = _as_2d(codes)
    if columns > z2.shape[1]:
        raise StoreError(f"{NAME}: {columns} quantized columns, but the rows have {z2.shape[1]} values")
    _jit(_decode_kernel)(z2, z2.view(np.float32), np.float32(quantum), columns, bool(nan))
    return codes.view(np.float32)


def decode(codes: np.ndarray, quantum: float, columns: int, nan: bool = False) -> np.ndarray:
    """The float32 array whose :func:`encode` is ``codes`` (a new array)."""
    return decode_into(np.array(codes, dtype="<i4", order="C"), quantum, columns, nan)


# ----------------------------------------------------------------------------------------------------------
# zarr


@dataclass(frozen=True)
class QuantizedDeltaCodec(ArrayArrayCodec):
    """The zarr v3 codec ``occdata.quantized_delta`` (module docstring): float32 -> int32, same shape."""

    is_fixed_size = True

    quantum: float
    columns: int
    nan: bool = False

    def __init__(self, *, quantum: float, columns: int, nan: bool = False) -> None:
        if not isinstance(nan, bool):
            raise ValueError(f"nan must be true or false, got {nan!r}")
        object.__setattr__(self, "quantum", check_quantum(quantum))
        object.__setattr__(self, "columns", _check_columns(columns))
        object.__setattr__(self, "nan", nan)

    @classmethod
    def from_dict(cls, data: Mapping) -> QuantizedDeltaCodec:
        """The codec of its ``zarr.json`` entry ``{"name": NAME, "configuration": {"quantum": q, "columns": n}}``.

        Raises
        ------
        ValueError
            Another codec's entry, or no configuration; TypeError: other configuration keys.
        """
        if (
            not isinstance(data, Mapping)
            or data.get("name") != NAME
            or not isinstance(data.get("configuration"), Mapping)
        ):
            raise ValueError(f"not a {NAME} codec entry with a configuration: {data!r}")
        return cls(**data["configuration"])

    def to_dict(self) -> dict:
        config = {"quantum": self.quantum, "columns": self.columns} | ({"nan": True} if self.nan else {})
        return {"name": NAME, "configuration": config}  # without NaNs as before

    def validate(self, *, shape, dtype, chunk_grid) -> None:
        if dtype.to_native_dtype() != np.dtype(np.float32):
            raise ValueError(f"{NAME} encodes float32 arrays only, got {dtype}")
        width = 1 if len(shape) <= 1 else math.prod(shape[1:])
        if self.columns > width:
            raise ValueError(f"{NAME}: {self.columns} quantized columns, but the array's rows have {width} values")

    def resolve_metadata(self, chunk_spec):
        return replace(chunk_spec, dtype=Int32(endianness="little"), fill_value=np.int32(0))

    def _encode_sync(self, chunk_array, chunk_spec):
        codes = encode(chunk_array.as_numpy_array(), self.quantum, self.columns, nan=self.nan)
        return chunk_spec.prototype.nd_buffer.from_numpy_array(codes)

    def _decode_sync(self, chunk_array, chunk_spec):
        values = decode(chunk_array.as_numpy_array(), self.quantum, self.columns, self.nan)
        return chunk_spec.prototype.nd_buffer.from_numpy_array(values.reshape(chunk_spec.shape))

    async def _encode_single(self, chunk_array, chunk_spec):
        return self._encode_sync(chunk_array, chunk_spec)

    async def _decode_single(self, chunk_array, chunk_spec):
        return self._decode_sync(chunk_array, chunk_spec)

    def compute_encoded_size(self, input_byte_length: int, _chunk_spec) -> int:
        return input_byte_length


register_codec(NAME, QuantizedDeltaCodec)
