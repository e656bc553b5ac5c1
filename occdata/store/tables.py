"""Parquet tables of a store: records -> Arrow tables, and Arrow columns -> numpy without Python loops.

A numpy array value of a column (a (4, 4) transform, a (3, 3) K, an (M, 7) block of boxes) is stored
flattened, row-major, as ``fixed_size_list<dtype>[n]``, with its per-row shape in the field metadata
(``occdata.shape``), so :func:`numpy_column` gives (rows, 4, 4) back with one reshape.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from occdata.errors import StoreError
from occdata.store.schema import SHAPE_KEY, field_shape

PARQUET_OPTIONS = {"compression": "zstd", "compression_level": 3, "row_group_size": 1 << 16}


def _fixed_list(flat: np.ndarray, row_shape: tuple[int, ...], name: str) -> tuple[pa.Array, pa.Field]:
    n = int(np.prod(row_shape)) if row_shape else 1
    if n == 0:
        raise StoreError(f"column {name!r}: rows of shape {row_shape} hold no values")
    values = pa.array(np.ascontiguousarray(flat).reshape(-1))
    arr = pa.FixedSizeListArray.from_arrays(values, n)
    field = pa.field(name, arr.type, metadata={SHAPE_KEY: json.dumps(list(row_shape)).encode()})
    return arr, field


def _numpy_dtype_value(v) -> np.dtype | None:
    if isinstance(v, np.ndarray):
        return v.dtype
    if isinstance(v, np.generic):
        return v.dtype
    return None


def column_from_values(name: str, values: Sequence, where: str) -> tuple[pa.Array, pa.Field]:
    """One table column from one value per row (Python scalars, numpy scalars, strings or numpy arrays).

    Arrays of one shape become a ``fixed_size_list`` with that shape recorded; arrays of varying shapes (same
    trailing dimensions) become a ``list`` column, their trailing shape recorded as (-1, ...).

    Raises
    ------
    StoreError
        Values that mix arrays and non-arrays, or that Arrow cannot hold.
    """
    arrays = [isinstance(v, np.ndarray) for v in values]
    if any(arrays):
        if not all(arrays):
            raise StoreError(f"{where}: column {name!r} mixes numpy arrays and other values")
        shapes = {v.shape for v in values}
        if len(shapes) == 1:
            stacked = np.stack(values) if values else np.zeros((0,))
            shape = next(iter(shapes)) if values else ()
            if stacked.dtype.kind in "US":
                raise StoreError(f"{where}: column {name!r}: arrays of strings are not supported")
            return _fixed_list(stacked, shape, name)
        tails = {s[1:] for s in shapes}
        if len(tails) != 1 or any(len(s) == 0 for s in shapes):
            raise StoreError(f"{where}: column {name!r} holds arrays of incompatible shapes {sorted(shapes)}")
        tail = next(iter(tails))
        flat = [np.ascontiguousarray(v).reshape(-1) for v in values]
        offsets = np.concatenate([[0], np.cumsum([len(f) for f in flat])]).astype(np.int32)
        arr = pa.ListArray.from_arrays(pa.array(offsets), pa.array(np.concatenate(flat)))
        field = pa.field(name, arr.type, metadata={SHAPE_KEY: json.dumps([-1, *tail]).encode()})
        return arr, field
    dtypes = {_numpy_dtype_value(v) for v in values}
    try:
        if len(dtypes) == 1 and None not in dtypes:
            arr = pa.array(np.asarray(values, dtype=next(iter(dtypes))))
        else:
            arr = pa.array(list(values))
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as e:
        raise StoreError(f"{where}: column {name!r} cannot be stored in a table: {e}") from None
    return arr, pa.field(name, arr.type)


def table_from_rows(rows: Sequence[Mapping], where: str) -> pa.Table:
    """A table with one row per mapping (frame-table and calibration rows); every row has the same keys.

    Raises
    ------
    StoreError
        Rows with different keys (naming the first that differs), or unstorable values.
    """
    if not rows:
        return pa.table({})
    keys = list(rows[0].keys())
    for k, r in enumerate(rows):
        if list(r.keys()) != keys and set(r.keys()) != set(keys):
            missing = sorted(set(keys) - set(r)) or None
            extra = sorted(set(r) - set(keys)) or None
            raise StoreError(f"{where}: row {k} has other columns than row 0 (missing {missing}, extra {extra})")
    arrays, fields = [], []
    for name in keys:
        arr, field = column_from_values(name, [r[name] for r in rows], where)
        arrays.append(arr)
        fields.append(field)
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def table_from_columns(columns: Mapping | pa.Table | None, where: str) -> pa.Table:
    """A table from equal-length columns (the objects of one frame; 0 rows allowed), or a table as it is.

    A column is a numpy array (M,) or (M, ...) — a multi-dimensional one becomes a ``fixed_size_list`` with
    its per-row shape — or a sequence of Python values.
    """
    if columns is None:
        return pa.table({})
    if isinstance(columns, pa.Table):
        return columns
    if not isinstance(columns, Mapping):
        raise StoreError(f"{where}: objects must be a dict of columns or a pyarrow Table, got {type(columns).__name__}")
    arrays, fields, lengths = [], [], {}
    for name, col in columns.items():
        if isinstance(col, np.ndarray) and col.ndim >= 2:
            arr, field = _fixed_list(col, col.shape[1:], name)
        elif isinstance(col, np.ndarray) and col.dtype != object:
            arr = pa.array(col)
            field = pa.field(name, arr.type)
        else:
            try:
                values = list(col)
            except TypeError:
                raise StoreError(f"{where}: objects column {name!r} is not a sequence") from None
            arr, field = column_from_values(name, values, where)
        lengths[name] = len(arr)
        arrays.append(arr)
        fields.append(field)
    if len(set(lengths.values())) > 1:
        raise StoreError(f"{where}: objects columns have different lengths: {lengths}")
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def with_columns_first(table: pa.Table, columns: Mapping[str, pa.Array]) -> pa.Table:
    """``table`` with ``columns`` put first (replacing columns of the same name)."""
    for k, (name, arr) in enumerate(columns.items()):
        idx = table.schema.get_field_index(name)
        if idx >= 0:
            table = table.remove_column(idx)
        table = table.add_column(k, name, arr)
    return table


def concat(tables: Sequence[pa.Table], where: str) -> pa.Table:
    """Concatenate tables, unifying types (null columns of empty frames, lists of varying sizes).

    Fixed-size lists of different sizes across the tables become variable ``list`` columns; the shape
    metadata of each column is kept.

    Raises
    ------
    StoreError
        Columns whose types cannot be unified (say a string in one part, an int in another).
    """
    tables = [t for t in tables if t.num_columns or t.num_rows]
    if not tables:
        return pa.table({})
    # an empty table's column types mean nothing (np.array([]) is float64): take those of non-empty tables
    target: dict[str, pa.Field] = {}
    for t in tables:
        if t.num_rows:
            for f in t.schema:
                if not pa.types.is_null(f.type):
                    target.setdefault(f.name, f)
    if target:
        fixed_empty = []
        for t in tables:
            if not t.num_rows:
                for idx, f in enumerate(t.schema):
                    want = target.get(f.name)
                    if want is not None and (f.type != want.type or f.metadata != want.metadata):
                        t = t.set_column(idx, want, pa.array([], type=want.type))
            fixed_empty.append(t)
        tables = fixed_empty
    # unify fixed-size-list widths and field metadata before Arrow's own promotion
    meta: dict[str, dict] = {}
    widths: dict[str, set] = {}
    for t in tables:
        for f in t.schema:
            if f.metadata:
                meta.setdefault(f.name, dict(f.metadata))
            if pa.types.is_fixed_size_list(f.type):
                widths.setdefault(f.name, set()).add(f.type.list_size)
            elif pa.types.is_list(f.type):
                widths.setdefault(f.name, set()).add(-1)
    ragged = {name for name, w in widths.items() if len(w) > 1}
    if ragged:
        fixed = []
        for t in tables:
            for name in ragged:
                idx = t.schema.get_field_index(name)
                if idx >= 0 and pa.types.is_fixed_size_list(t.schema.field(idx).type):
                    col = t.column(idx)
                    t = t.set_column(idx, name, col.cast(pa.list_(col.type.value_type)))
            fixed.append(t)
        tables = fixed
        for name in ragged:
            shape = json.loads(meta.get(name, {}).get(SHAPE_KEY, b"[-1]"))
            meta.setdefault(name, {})[SHAPE_KEY] = json.dumps([-1, *shape[1:]]).encode()
    try:
        out = pa.concat_tables(tables, promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError) as e:
        raise StoreError(f"{where}: the tables of the parts cannot be concatenated: {e}") from None
    fields = [f.with_metadata(meta[f.name]) if f.name in meta else f for f in out.schema]
    return out.cast(pa.schema(fields)).combine_chunks()


def write_table(table: pa.Table, path: str | Path) -> None:
    """Write a Parquet file (zstd), readable as it is by pyarrow, pandas, polars, duckdb."""
    pq.write_table(table, path, **PARQUET_OPTIONS)


def read_table(path: str | Path) -> pa.Table:
    """Read a Parquet file memory-mapped (pages stay shared between DataLoader workers).

    Raises
    ------
    StoreError
        The file is missing or not Parquet.
    """
    try:
        return pq.read_table(path, memory_map=True)
    except FileNotFoundError:
        raise StoreError(f"{path}: a table of the store is missing; the store is incomplete") from None
    except (pa.ArrowInvalid, OSError) as e:
        raise StoreError(f"{path}: not a readable Parquet table ({e})") from None


def numpy_column(table: pa.Table, name: str) -> np.ndarray:
    """A column as one numpy array, without Python loops over rows.

    * numbers and bools: (N,) of their dtype (NaN for null floats);
    * ``fixed_size_list`` columns: (N, *shape) with the shape from the field metadata, e.g. (N, 4, 4);
    * strings: (N,) numpy unicode (no Python object per row; nulls become "");
    * variable ``list`` columns: an (N,) object array of arrays of the recorded trailing shape.

    Raises
    ------
    KeyError
        No such column.
    """
    idx = table.schema.get_field_index(name)
    if idx < 0:
        raise KeyError(f"no column {name!r} (columns: {', '.join(table.column_names)})")
    field = table.schema.field(idx)
    col = table.column(idx).combine_chunks() if table.num_rows else pa.array([], type=field.type)
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    t = field.type
    if pa.types.is_fixed_size_list(t):
        n = t.list_size
        shape = field_shape(field) or (n,)
        flat = col.values.slice(col.offset * n, len(col) * n)
        values = _primitive(flat)
        return values.reshape(len(col), *shape)
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        shape = field_shape(field) or (-1,)
        offsets = col.offsets.to_numpy()
        values = _primitive(col.values)
        out = np.empty(len(col), dtype=object)
        for k in range(len(col)):
            out[k] = (
                values[offsets[k] : offsets[k + 1]].reshape(-1, *shape[1:])
                if len(shape) > 1
                else values[offsets[k] : offsets[k + 1]]
            )
        return out
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        if len(col) == 0:
            return np.zeros(0, dtype="<U1")
        py = col.fill_null("").to_numpy(zero_copy_only=False)
        return py.astype(str)
    if pa.types.is_null(t):
        return np.zeros(len(col), dtype=np.float64) * np.nan
    return _primitive(col)


def _primitive(arr: pa.Array) -> np.ndarray:
    if pa.types.is_boolean(arr.type):
        return arr.fill_null(False).to_numpy(zero_copy_only=False)
    if arr.null_count and pa.types.is_floating(arr.type):
        return arr.fill_null(float("nan")).to_numpy()
    if arr.null_count:
        return arr.fill_null(0).to_numpy()
    return arr.to_numpy(zero_copy_only=False)


def column_types(table: pa.Table) -> dict[str, str]:
    """``{column: spelled type}`` of a table (recorded in the manifest)."""
    from occdata.store.schema import spell

    return {f.name: spell(f) for f in table.schema}


def value_counts(table: pa.Table, column: str) -> dict[str, int]:
    """How many rows hold each value of ``column`` (e.g. frames per split), sorted by value; {} if none."""
    import pyarrow.compute as pc

    if column not in table.column_names or table.num_rows == 0:
        return {}
    counts = pc.value_counts(table.column(column).combine_chunks())
    return dict(sorted((str(v["values"]), int(v["counts"])) for v in counts.to_pylist()))
