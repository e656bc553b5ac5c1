"""Arrays in the store (occdata.store.specs, arrays, shards): every kind, dtype and codec of ArraySpec round
trips and zarr reads it; spec refusals; a read of one frame reads its chunk, not the shard."""

from __future__ import annotations

import os

import numpy as np
import pytest
from store_records import CFG, record
from zarr.codecs import BloscCodec, BytesCodec, TransposeCodec

from occdata.errors import StoreError
from occdata.store import ArraySpec, Store, StoreWriter
from occdata.store.shards import ShardedArray, ZarrArray
from occdata.store.specs import UNCOMPRESSED, codecs_from_json


def _transposed(order: tuple[int, ...]) -> tuple:
    return (TransposeCodec(order=order), BytesCodec(), BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle"))


def test_arrays_round_trip_every_kind_and_dtype(tmp_path):
    dtypes = [np.uint8, np.int8, np.int16, np.uint16, np.int32, np.int64, np.float32, np.float64, np.bool_]
    specs = [ArraySpec(f"fixed_{np.dtype(d).name}", "fixed", d, (None, 3), fill_value=0) for d in dtypes]
    specs += [ArraySpec(f"rows_{np.dtype(d).name}", "ragged", d, (2,), chunk_rows=8) for d in dtypes]
    specs += [
        ArraySpec("scalars", "ragged", np.int64, (), chunk_rows=4),
        ArraySpec("raw_bytes", "ragged", np.uint8, (), codecs=UNCOMPRESSED, chunk_rows=16),
        ArraySpec(
            "grid",
            "fixed",
            np.int8,
            (4, 5, 6),
            fill_value=-1,
            codecs=(BytesCodec(), BloscCodec(cname="lz4", clevel=1, shuffle="noshuffle")),
        ),
        # stored transposed (zarr's transpose codec), sizes varying so that frames are padded
        ArraySpec("zgrid", "fixed", np.int8, (None, 5, None), fill_value=-1, codecs=_transposed((0, 3, 1, 2))),
        ArraySpec("trows", "ragged", np.int16, (3,), chunk_rows=8, codecs=_transposed((1, 0))),
    ]
    rng = np.random.default_rng(1)
    frames = []
    for k in range(7):
        arrays = {}
        for d in dtypes:
            name = np.dtype(d).name
            rows = 0 if k == 3 else 5 + 3 * k  # a frame without rows; frames spanning chunks
            if d is np.bool_:
                arrays[f"fixed_{name}"] = rng.random((2 + k, 3)) > 0.5
                arrays[f"rows_{name}"] = rng.random((rows, 2)) > 0.5
            else:
                arrays[f"fixed_{name}"] = (rng.random((2 + k, 3)) * 100).astype(d)
                arrays[f"rows_{name}"] = (rng.random((rows, 2)) * 100).astype(d)
        arrays["scalars"] = np.arange(k, dtype=np.int64) * 10**12
        arrays["raw_bytes"] = rng.integers(0, 256, 3 + 11 * k, dtype=np.uint8)
        arrays["grid"] = rng.integers(-1, 2, (4, 5, 6)).astype(np.int8)
        arrays["zgrid"] = rng.integers(-1, 2, (4 + k % 3, 5, 6 - k % 2)).astype(np.int8)
        arrays["trows"] = rng.integers(-999, 999, (rows, 3)).astype(np.int16)
        labels = {n: a for n, a in record(k)["arrays"].items() if n.startswith("labels/")}
        frames.append({**record(k), "arrays": {**arrays, **labels}})
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", specs=specs, durable=False) as w:
        w.write_part("p0", frames[:4])
        w.write_part("p1", frames[4:])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    assert len(s) == 7 and s.parts == ["p0", "p1"]
    for i, f in enumerate(frames):
        for name, a in f["arrays"].items():
            got = s.read(i, name)
            assert got.dtype == a.dtype and got.shape == a.shape, name
            np.testing.assert_array_equal(got, a, err_msg=name)
            assert got.flags.writeable
            assert s.shape(i, name) == a.shape
    # padded view: fixed arrays are stored to the part's largest frame, filled with the fill value
    padded = s.read(0, "fixed_int16", crop=False)
    assert padded.shape == (5, 3) and np.all(padded[2:] == 0)
    # zarr itself reads what the store writes, and the fast reader agrees with it
    part = root / s.manifest["parts"][1]["path"] / "zarr"
    for name in ("fixed_float32", "rows_int16/values", "raw_bytes/values", "grid", "rows_bool/offsets", "zgrid",
                 "trows/values"):  # fmt: skip
        fast, slow = ShardedArray(part / name), ZarrArray(part / name)
        n = fast.shape[0]
        np.testing.assert_array_equal(fast.rows(0, n), slow.rows(0, n))


def test_spec_errors(tmp_path):
    with StoreWriter(tmp_path / "s", "kitti", durable=False) as w:
        r = record(0)
        r["arrays"]["mystery"] = np.zeros(3)
        with pytest.raises(StoreError, match="no ArraySpec for array 'mystery'"):
            w.write_part("a", [r])
        r = record(0)
        r["arrays"]["points"] = np.zeros((3, 4, 1), np.float32)
        with pytest.raises(StoreError, match="has shape"):
            w.write_part("a", [r])
        with pytest.raises(StoreError, match="not a valid part name"):
            w.write_part("../evil", [record(0)])
        r1 = record(1)
        del r1["arrays"]["laser"]
        with pytest.raises(StoreError, match="every frame of a part has the same arrays"):
            w.write_part("a", [record(0), r1])
    with pytest.raises(ValueError, match=r"order \(0, 3, 1, 2\) must permute the 3 axes"):
        ArraySpec("labels/*/depth_index", "fixed", np.int16, (None, None), codecs=_transposed((0, 3, 1, 2)))
    with pytest.raises(ValueError, match="not both"):
        codecs_from_json({"order": [1, 0], "quantum": 2**-8, "quantized_columns": 3})
    with pytest.raises(ValueError, match="permutation"):
        codecs_from_json({"order": [0, 2]})


def test_one_chunk_read_does_not_read_the_shard(tmp_path, monkeypatch):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        w.write_part("p", [record(k) for k in range(40)])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    shard = root / s.manifest["parts"][0]["path"] / "zarr" / "image" / "c" / "0" / "0" / "0" / "0"
    size = shard.stat().st_size
    read = []
    real_pread, real_preadv = os.pread, os.preadv
    monkeypatch.setattr(os, "pread", lambda fd, n, off: read.append(n) or real_pread(fd, n, off))
    monkeypatch.setattr(
        os,
        "preadv",
        lambda fd, bufs, off: read.append(sum(len(b) for b in bufs)) or real_preadv(fd, bufs, off),
    )
    np.testing.assert_array_equal(s.read(17, "image"), record(17)["arrays"]["image"])
    assert sum(read) < size / 20  # the shard index and one chunk, not the shard
    read.clear()
    s.read(18, "image")
    assert sum(read) < size / 30  # the index is read once per process
