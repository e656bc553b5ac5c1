"""The array specs' codecs are zarr's own objects: the shard writer's bytes are zarr's encoder's, the shard
reader decodes what zarr writes, the store's JSON of the codecs is unchanged, and chains the shard writer does
not run are refused (the reader leaves them to zarr)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from zarr.codecs import BloscCodec, BytesCodec, TransposeCodec, ZstdCodec

from occdata.converters.waymo.records import STORE_SPECS
from occdata.store.arrays import open_group
from occdata.store.point_codec import QuantizedDeltaCodec
from occdata.store.shards import (
    ShardedArray,
    ZarrArray,
    array_dir_of,
    create_array,
    open_array,
    resolve_codecs,
    split_codecs,
    transposed,
    write_sharded,
)
from occdata.store.specs import (
    CODEC_INTEGERS,
    DEFAULT_SPECS,
    UNCOMPRESSED,
    ArraySpec,
    SpecTable,
    codecs_from_json,
)

ROWS = 64  # rows of a test array: 4 chunks of 16


def _data(spec: ArraySpec, seed: int = 0) -> np.ndarray:
    """(ROWS, *row) values of the spec's dtype: small integers (on any quantum's grid), runs and noise."""
    rng = np.random.default_rng(seed)
    row = tuple(4 if d is None else d for d in spec.inner_shape)
    if spec.kind == "fixed":
        row = tuple(min(d, 6) for d in row)
    a = rng.integers(-3, 4, size=(ROWS, *row)).cumsum(axis=0)
    if spec.dtype.kind == "b":
        return a > 0
    quantizer = next((c for c in spec.codecs if isinstance(c, QuantizedDeltaCodec)), None)
    if quantizer is None:
        return a.astype(spec.dtype)
    a = (a * quantizer.quantum).astype(spec.dtype)  # multiples of the quantum, within its 2^24 quanta
    if quantizer.nan:
        a.reshape(ROWS, -1)[5::7, 0] = np.nan  # the quiet NaN it keeps
    return a


def _shard_file(array_dir: Path) -> bytes:
    (path,) = [p for p in (array_dir / "c").rglob("*") if p.is_file()]
    return path.read_bytes()


SPECS = [*DEFAULT_SPECS, *STORE_SPECS]
IDS = [f"default:{s.name}" for s in DEFAULT_SPECS] + [f"waymo:{s.name}" for s in STORE_SPECS]


@pytest.mark.parametrize("spec", SPECS, ids=IDS)
def test_our_shards_are_byte_for_byte_zarrs(tmp_path, spec):
    """Every default and Waymo spec: the shard file and zarr.json written chunk by chunk here equal zarr's own
    (zarr.Array.__setitem__ through its codec pipeline), and each reader reads the other's."""
    data = _data(spec)
    ours, theirs = open_group(tmp_path / "ours"), open_group(tmp_path / "theirs")
    write_sharded(ours, "a", data, 16, spec.codecs, spec.fill_value)
    arr = create_array(theirs, "a", data.shape, data.dtype, 16, ROWS, spec.codecs, spec.fill_value)
    arr[:] = data
    a, b = tmp_path / "ours" / "a", array_dir_of(arr)
    assert json.loads((a / "zarr.json").read_text()) == json.loads((b / "zarr.json").read_text())
    assert _shard_file(a) == _shard_file(b)
    fast = open_array(b)
    assert isinstance(fast, ShardedArray)
    assert fast.rows(0, ROWS).tobytes() == data.tobytes()
    assert np.asarray(zarr.open_array(zarr.storage.LocalStore(a, read_only=True), mode="r")[:]).tobytes() == (
        data.tobytes()
    )


def test_zarr_fills_in_what_a_codec_leaves_to_the_dtype(tmp_path):
    """A BloscCodec without a typesize (or shuffle) gets the dtype's from zarr; the writer encodes with it."""
    chain = (BytesCodec(), BloscCodec(cname="zstd", clevel=5, shuffle="noshuffle"))
    for dtype in (np.int8, np.int16, np.int64, np.float32):
        blosc = resolve_codecs(chain, dtype, (1, 3))[-1].to_dict()["configuration"]
        assert blosc["typesize"] == np.dtype(dtype).itemsize and blosc["shuffle"] == "noshuffle"
    tunable = (BytesCodec(), BloscCodec(cname="zstd", clevel=5))
    assert resolve_codecs(tunable, np.int16, (1,))[-1].to_dict()["configuration"]["shuffle"] == "shuffle"
    assert resolve_codecs(tunable, np.uint8, (1,))[-1].to_dict()["configuration"]["shuffle"] == "bitshuffle"
    data = np.arange(100, dtype=np.int16)
    write_sharded(open_group(tmp_path / "g"), "a", data, 32, tunable, 0)
    meta = json.loads((tmp_path / "g" / "a" / "zarr.json").read_text())
    assert meta["codecs"][0]["configuration"]["codecs"][1]["configuration"]["typesize"] == 2
    assert ShardedArray(tmp_path / "g" / "a").rows(0, 100).tobytes() == data.tobytes()


def test_the_stores_json_of_the_codecs_is_unchanged():
    """The codec entries of part.json and the manifest, as the former Codec class wrote them."""
    expect = {
        "image": {"cname": "lz4", "clevel": 5, "shuffle": "noshuffle"},
        "image_bytes": None,
        "points": {"cname": "zstd", "clevel": 1, "shuffle": "shuffle", "typesize": 16, "blocksize": 262144},
        "laser": {"cname": "zstd", "clevel": 5, "shuffle": "noshuffle"},
        "labels/*/depth_index": {"cname": "zstd", "clevel": 5, "shuffle": "noshuffle"},
        "labels/*/voxel_occupancy": {"cname": "zstd", "clevel": 5, "shuffle": "noshuffle", "blocksize": 1048576},
        "labels/*/depth_dense": {"cname": "lz4", "clevel": 5, "shuffle": "shuffle"},  # a set made with it only
    }
    assert {s.name: s.to_dict()["codec"] for s in DEFAULT_SPECS} == expect
    waymo = {s.name: s.to_dict()["codec"] for s in STORE_SPECS}
    assert waymo["points"] == {
        "cname": "zstd", "clevel": 2, "shuffle": "bitshuffle", "typesize": 16, "blocksize": 1048576,
        "quantum": 0.00390625, "quantized_columns": 3,
    }  # fmt: skip
    assert waymo["labels/*/voxel_occupancy"] == {
        "cname": "zstd", "clevel": 1, "shuffle": "bitshuffle", "blocksize": 1048576, "order": [0, 3, 1, 2],
    }  # fmt: skip
    assert waymo["capture_time"] == {
        "cname": "zstd", "clevel": 2, "shuffle": "shuffle", "quantum": 2**-22, "quantized_columns": 1,
        "quantized_nan": True,
    }  # fmt: skip
    for spec in SPECS:
        assert ArraySpec.from_dict(spec.name, json.loads(json.dumps(spec.to_dict()))) == spec
    # the store's JSON of a chain gives the same zarr codecs back
    assert codecs_from_json({"cname": "zstd", "clevel": 5, "shuffle": "noshuffle"}) == CODEC_INTEGERS
    assert codecs_from_json(None) == UNCOMPRESSED


def test_chains_the_shard_writer_does_not_run_are_refused_and_zarr_reads_them(tmp_path):
    for chain in (
        (BytesCodec(), ZstdCodec(level=3)),
        (BytesCodec(), BloscCodec(cname="lz4", clevel=1), BloscCodec(cname="zstd", clevel=1)),
        (BloscCodec(cname="zstd", clevel=1),),
        (BytesCodec(endian="big"),),
        (TransposeCodec(order=(1, 0)), TransposeCodec(order=(1, 0)), BytesCodec()),
        "blosc",
    ):
        with pytest.raises(ValueError):
            split_codecs(chain)
        with pytest.raises(ValueError, match="array 'x'"):
            ArraySpec("x", "ragged", np.int16, (2,), codecs=chain)
    with pytest.raises(ValueError, match="not both"):
        ArraySpec("x", "ragged", np.float32, (2,), codecs=(
            TransposeCodec(order=(1, 0)), QuantizedDeltaCodec(quantum=2**-8, columns=1), *CODEC_INTEGERS,
        ))  # fmt: skip
    with pytest.raises(ValueError, match="permute the 2 axes"):
        ArraySpec("x", "ragged", np.int16, (2,), codecs=(TransposeCodec(order=(0, 2, 1)), *CODEC_INTEGERS))
    # an array of another chain, written by zarr: the Store's reader falls back to zarr for it
    data = np.arange(300, dtype=np.int32).reshape(100, 3)
    arr = open_group(tmp_path / "g").create_array(
        "z", shape=data.shape, dtype=data.dtype, chunks=(16, 3), shards=(112, 3), compressors=[ZstdCodec(level=3)]
    )
    arr[:] = data
    with pytest.raises(NotImplementedError):
        ShardedArray(array_dir_of(arr))
    reader = open_array(array_dir_of(arr))
    assert isinstance(reader, ZarrArray) and np.array_equal(reader.rows(10, 60), data[10:60])


def test_spec_table_iterates_and_extends():
    points = ArraySpec("points", "ragged", np.float32, (None,))
    extra = ArraySpec("extra", "fixed", np.uint8, (2,))
    table = SpecTable([points])
    assert [s.name for s in table] == [s.name for s in DEFAULT_SPECS]
    assert next(s for s in table if s.name == "points") is points
    wider = table.with_specs([extra])
    assert (
        wider("extra") is extra
        and wider("points") is points
        and [s.name for s in table] == [s.name for s in DEFAULT_SPECS]
    )
    assert wider("labels/vox/depth_index").name == "labels/vox/depth_index"


@pytest.mark.parametrize(
    "shape", [(3, 4, 5), (1, 7, 2), (1, 36, 32, 25), (2, 3), (4, 1, 6, 2), (2, 3, 4, 5), (5,), (0, 3, 2)]
)
def test_the_transpose_is_numpys_to_the_byte_for_every_order(shape, monkeypatch):
    import cv2

    calls = []
    real = cv2.transpose
    monkeypatch.setattr(cv2, "transpose", lambda *a, **k: calls.append(1) or real(*a, **k))
    rng = np.random.default_rng(len(shape))
    for dtype in (np.int8, np.uint8, np.int16, np.float32, np.float64, np.int64, np.bool_):
        a = (rng.normal(size=shape) * 100).astype(dtype)
        if dtype == np.float32 and a.size:
            a.view(np.uint32).reshape(-1)[-1] = 0x7FC00001  # a NaN with a payload moves as its bits
        for order in itertools.permutations(range(len(shape))):
            calls.clear()
            got = transposed(a, order)
            want = np.ascontiguousarray(a.transpose(order))
            assert got.dtype == want.dtype and got.shape == want.shape and got.flags.c_contiguous
            assert got.tobytes() == want.tobytes(), (dtype, order)
            n = len(shape)
            j = next((i for i, k in enumerate(order) if k != i), n)
            rotation = j < n and order[j:] == (*range(order[j], n), *range(j, order[j]))
            # the first axes kept and the others rotated, of 1-, 2- and 4-byte items: OpenCV's blocked transpose
            # (the voxel grids' layouts)
            assert bool(calls) == (rotation and a.dtype.itemsize in (1, 2, 4) and a.size > 0), (dtype, order)
