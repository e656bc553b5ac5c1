"""The ``occdata.quantized_delta`` codec of quantized points: exact round trips (kernels, shards, zarr itself,
a whole store written with the Waymo specs), refusals of what it cannot store exactly, old codec dicts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr
from store_records import CFG, record
from zarr.codecs import BloscCodec, BytesCodec

from occdata.converters.waymo.records import (
    POINTS_CODEC_EXACT,
    STORE_SPECS,
    RecordOptions,
    points_codec,
    store_specs,
)
from occdata.errors import StoreError
from occdata.store import ArraySpec, Store, StoreWriter
from occdata.store import point_codec as pc
from occdata.store.arrays import open_group
from occdata.store.point_codec import QuantizedDeltaCodec
from occdata.store.shards import (
    ShardedArray,
    ZarrArray,
    array_dir_of,
    create_array,
    decode_chunk,
    encode_chunk,
    open_array,
    write_sharded,
)
from occdata.store.specs import UNCOMPRESSED, codecs_from_json, codecs_to_json, describe_codecs

Q = 2.0**-8
QCODEC = (
    QuantizedDeltaCodec(quantum=Q, columns=3),
    BytesCodec(),
    BloscCodec(cname="zstd", clevel=2, shuffle="bitshuffle", typesize=16, blocksize=1 << 20),
)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint32)


def scan(n_rows: int = 8, width: int = 700, noise: float = 0.02, seed: int = 0, quantum: float = Q) -> np.ndarray:
    """A synthetic LiDAR scan in scan order, (N, 4) float32: beams along azimuth hitting a ground plane at z = 0
    (so that rounding gives -0.0 as well as +0.0) and walls, ranges 2-75 m, Gaussian range noise, x, y, z
    rounded to ``quantum``, continuous log-normal intensities; a few beams return nothing."""
    rng = np.random.default_rng(seed)
    out = []
    az = np.linspace(-np.pi, np.pi, width, endpoint=False)
    for r in range(n_rows):
        incl = np.deg2rad(-17.0 + 2.3 * r)
        h = 2.1
        ground = h / np.tan(-incl) if incl < 0 else np.inf
        wall = 20.0 + 15.0 * np.sin(3 * az) ** 2  # a street of buildings
        rng_ = np.minimum(np.minimum(ground, wall / np.cos(incl)), 75.0)
        rng_ = np.maximum(rng_ + rng.normal(0, noise, width) if noise else rng_, 2.0)
        d = np.stack([np.cos(az) * np.cos(incl), np.sin(az) * np.cos(incl), np.full(width, np.sin(incl))], 1)
        p = d * rng_[:, None] + [0.0, 0.0, h]
        keep = rng.random(width) > 0.05
        out.append(np.column_stack([p, rng.lognormal(-2.5, 1.2, width)])[keep])
    pts = np.concatenate(out).astype(np.float32)
    q = np.float32(quantum)
    pts[:, :3] = np.round(pts[:, :3] / q) * q
    return pts


def assert_bits_equal(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype == np.float32 and a.shape == b.shape
    np.testing.assert_array_equal(bits(a), bits(b))


# ---------------------------------------------------------------------------------------------------------
# the kernels


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_round_trip_bit_exact_on_a_scan(noise):
    pts = scan(noise=noise)
    negzero = (pts[:, :3] == 0) & np.signbit(pts[:, :3])
    assert negzero.any()  # the ground at z = 0: -0.0 must keep its sign
    codes = pc.encode(pts, Q, 3)
    assert codes.dtype == np.int32 and codes.shape == pts.shape
    assert np.all(codes[:, :3] >= 0)  # zigzag: small non-negative integers
    assert np.abs(codes[1:, :3]).max() < 1 << 16  # differences of neighbours along the scan
    np.testing.assert_array_equal(codes[:, 3], bits(pts)[:, 3].view(np.int32))  # intensity: its bits
    assert_bits_equal(pc.decode(codes, Q, 3), pts)


def test_round_trip_of_the_converters_points():
    """The points of a simulated Waymo frame as the converter makes them (x, y, z rounded to 2^-8 m)."""
    from occdata.converters.waymo import frame as F
    from occdata.converters.waymo import points as P
    from occdata.converters.waymo import records as R
    from occdata.converters.waymo.model import Source
    from occdata.converters.waymo.v1 import frame_from_proto, parse_frame
    from occdata.synth import waymo as ws

    sim = ws.simulate_frame(**ws.PRESETS["realistic"].frame_kwargs())
    src = Source("sim", 1)
    frame = frame_from_proto(parse_frame(sim.frame.SerializeToString(), src), src, camera_projections=False)
    cam = F.front_camera(frame)
    _, row_of = R.lidar_origins(frame, cam.lidar_to_frame)
    pts, _ = P.frame_points(frame, (0, 1), row_of, RecordOptions().point_quantum)
    assert len(pts) > 1000
    codec = points_codec(RecordOptions().point_quantum)
    for start in range(0, len(pts), 1 << 14):
        chunk = pts[start : start + (1 << 14)]
        assert_bits_equal(decode_chunk(encode_chunk(chunk, codec), chunk.shape, chunk.dtype, codec, "t"), chunk)


def test_every_special_value():
    q = np.float32(Q)
    big = np.float32((1 << 24) * Q)
    rows = np.array(
        [
            [0.0, -0.0, q, np.nan],
            [-q, big, -big, np.inf],
            [-0.0, 0.0, 0.0, -0.0],
            [1.5, -2.25, 1e3, np.float32(1e-40)],  # a subnormal intensity
        ],
        dtype=np.float32,
    )
    nan_payload = bits(rows).copy()
    nan_payload[0, 3] = 0x7FC12345  # a NaN with a payload: raw bits, kept
    rows = nan_payload.view(np.float32)
    assert_bits_equal(pc.decode(pc.encode(rows, Q, 3), Q, 3), rows)


def test_shapes_empty_one_column_and_all_columns():
    empty = np.zeros((0, 4), np.float32)
    assert pc.encode(empty, Q, 3).shape == (0, 4) and pc.decode(pc.encode(empty, Q, 3), Q, 3).shape == (0, 4)
    col = (np.arange(-50, 50, dtype=np.float32) * np.float32(Q)).copy()
    assert_bits_equal(pc.decode(pc.encode(col, Q, 1), Q, 1), col)  # (R,) as one column
    allq = scan()[:, :3].copy()
    assert_bits_equal(pc.decode(pc.encode(allq, Q, 3), Q, 3), allq)
    with pytest.raises(StoreError, match="3 quantized columns, but the rows have 2"):
        pc.encode(allq[:, :2].copy(), Q, 3)
    with pytest.raises(StoreError, match="float32 arrays only"):
        pc.encode(allq.astype(np.float64), Q, 3)


@pytest.mark.parametrize(
    "value, why",
    [
        (1.0 + 2.0**-10, "not a multiple of the quantum 0.00390625"),
        (np.nan, "not finite"),
        (-np.inf, "not finite"),
        ((1 << 24) * Q + 1.0, "more than 2\\^24 quanta"),
    ],
)
def test_a_value_it_cannot_store_exactly_is_refused(value, why):
    pts = scan()[:100].copy()
    pts[37, 2] = value
    with pytest.raises(StoreError, match=why) as e:
        pc.encode(pts, Q, 3, "part p, array 'points'")
    assert "row 37, column 2" in str(e.value) and "part p, array 'points'" in str(e.value)
    with pytest.raises(StoreError, match=why):
        encode_chunk(pts, QCODEC)
    assert pc.find_refused(pts, Q, 3) is not None and pc.find_refused(scan()[:100], Q, 3) is None
    ok = pts.copy()
    ok[37, 2] = 0.0
    ok[5, 3] = value  # the intensity column is not quantized: any float32
    assert_bits_equal(pc.decode(pc.encode(ok, Q, 3), Q, 3), ok)


def test_quanta_and_codec_fields():
    assert pc.check_quantum(2.0**-10) == 2.0**-10
    for bad in (0.004, 0.0, -Q, np.inf, 2.0**-130, 2.0**110, "x"):
        with pytest.raises(ValueError):
            pc.check_quantum(bad)
    for kw in ({"quantum": 0.004, "quantized_columns": 3}, {"quantum": Q}, {"quantized_columns": 3}):
        with pytest.raises(ValueError):
            codecs_from_json(kw)
    for bad in (0.004, 0.0, "x"):
        with pytest.raises(ValueError):
            QuantizedDeltaCodec(quantum=bad, columns=3)
    assert describe_codecs(QCODEC, np.float32, (1, 4)) == "qdelta-2^-8x3+blosc-zstd-2-bitshuffle-16-bs1048576"
    assert codecs_from_json({}) == (BytesCodec(), BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle"))
    entry = QCODEC[0].to_dict()
    assert entry == {"name": pc.NAME, "configuration": {"quantum": Q, "columns": 3}}
    assert QuantizedDeltaCodec.from_dict(entry) == QCODEC[0]
    for bad in ({"name": "blosc", "configuration": {}}, {"name": pc.NAME}):
        with pytest.raises(ValueError):
            QuantizedDeltaCodec.from_dict(bad)


# ---------------------------------------------------------------------------------------------------------
# specs and their JSON


def test_old_codec_dicts_load_unchanged_and_new_ones_round_trip():
    old = [
        {"cname": "zstd", "clevel": 5, "shuffle": "shuffle"},
        {"cname": "zstd", "clevel": 2, "shuffle": "bitshuffle", "typesize": 16, "blocksize": 262144},
    ]
    for d in old:
        c = codecs_from_json(d)
        assert codecs_to_json(c, np.float32, (1, 4)) == d and not any(isinstance(x, QuantizedDeltaCodec) for x in c)
    assert codecs_from_json(None) == UNCOMPRESSED and codecs_to_json(UNCOMPRESSED, np.uint8, (1,)) is None
    d = codecs_to_json(QCODEC, np.float32, (1, 4))
    assert d["quantum"] == Q and d["quantized_columns"] == 3
    assert codecs_from_json(json.loads(json.dumps(d))) == QCODEC
    spec = ArraySpec("points", "ragged", np.float32, (None,), codecs=QCODEC)
    assert ArraySpec.from_dict("points", json.loads(json.dumps(spec.to_dict()))) == spec
    old_spec = {"kind": "ragged", "dtype": "float32", "inner_shape": [None], "fill_value": 0, "codec": old[1]}
    assert ArraySpec.from_dict("points", old_spec).codecs == codecs_from_json(old[1])


def test_spec_refusals():
    with pytest.raises(ValueError, match="float32 only"):
        ArraySpec("p", "ragged", np.float64, (4,), codecs=QCODEC)
    with pytest.raises(ValueError, match="ragged arrays"):
        ArraySpec("p", "fixed", np.float32, (None, 4), codecs=QCODEC)
    with pytest.raises(ValueError, match="fewer than the 3"):
        ArraySpec("p", "ragged", np.float32, (2,), codecs=QCODEC)
    with pytest.raises(ValueError, match="fill_value 0.001"):
        ArraySpec("p", "ragged", np.float32, (4,), fill_value=0.001, codecs=QCODEC)
    with pytest.raises(ValueError, match="need a BloscCodec"):
        ArraySpec("p", "ragged", np.float32, (4,), codecs=QCODEC[:2])
    spec = ArraySpec("p", "ragged", np.float32, (None,), fill_value=-1.5, codecs=QCODEC)
    with pytest.raises(StoreError, match="rows of 2 values"):
        spec.check(np.zeros((3, 2), np.float32), "here")
    bad = scan()[:10].copy()
    bad[4, 0] += np.float32(1e-3)
    with pytest.raises(StoreError, match=r"here: array 'p': the value .* \(row 4, column 0\)"):
        spec.check(bad, "here")
    assert spec.check(np.zeros((0, 4), np.float32), "here").shape == (0, 4)


def test_waymo_specs_follow_point_quantum():
    assert STORE_SPECS == store_specs() == store_specs(RecordOptions())
    points = {s.name: s for s in store_specs()}["points"]
    assert points.codecs[0] == QuantizedDeltaCodec(quantum=2.0**-8, columns=3)
    fine = {s.name: s for s in store_specs(RecordOptions(point_quantum=0.001))}["points"]
    assert fine.codecs[0] == QuantizedDeltaCodec(quantum=2.0**-10, columns=3)
    for q in (0, 1e-6):  # exact points; quanta too fine for 2^24 of them to reach 1 km
        spec = {s.name: s for s in store_specs(RecordOptions(point_quantum=q))}["points"]
        assert spec.codecs == tuple(POINTS_CODEC_EXACT)
        assert not any(isinstance(c, QuantizedDeltaCodec) for c in spec.codecs)


# ---------------------------------------------------------------------------------------------------------
# shards: our reader, zarr's


def _write(tmp_path: Path, pts: np.ndarray, chunk_rows: int, codecs: tuple = QCODEC, fill=0.0) -> Path:
    group = open_group(tmp_path / "g")
    write_sharded(group, "values", pts, chunk_rows, codecs, fill)
    return tmp_path / "g" / "values"


def _zarr_read(path: Path) -> np.ndarray:
    return np.asarray(zarr.open_array(zarr.storage.LocalStore(path, read_only=True), mode="r")[:])


def test_shard_read_by_zarr_and_the_fast_reader_alike(tmp_path):
    pts = scan()  # ~5.3k rows: 5 full chunks of 1024 and a partial one
    path = _write(tmp_path, pts, 1 << 10, fill=-0.5)
    meta = json.loads((path / "zarr.json").read_text())
    inner = meta["codecs"][0]["configuration"]["codecs"]
    assert [c["name"] for c in inner] == ["occdata.quantized_delta", "bytes", "blosc", "crc32c"]
    assert inner[0]["configuration"] == {"quantum": Q, "columns": 3} and meta["data_type"] == "float32"
    fast = open_array(path)
    assert isinstance(fast, ShardedArray) and fast.quantized == (Q, 3, False)
    assert_bits_equal(fast.rows(0, len(pts)), pts)
    assert_bits_equal(_zarr_read(path), pts)
    assert_bits_equal(ZarrArray(path).rows(0, len(pts)), pts)
    for a, b in ((0, 1), (1000, 1100), (1023, 1025), (len(pts) - 3, len(pts))):  # across chunk boundaries
        assert_bits_equal(fast.rows(a, b), pts[a:b])
    last = fast.chunk(fast.shape[0] // 1024)  # the partial last chunk: padded with the fill value
    rest = len(pts) % 1024
    assert_bits_equal(last[:rest], pts[-rest:])
    assert np.all(last[rest:] == -0.5)


def test_zarr_writes_what_we_read(tmp_path):
    """zarr's own encoder through the registered codec: the fast reader reads it."""
    pts = scan(seed=3)
    group = open_group(tmp_path / "g")
    arr = create_array(group, "v", pts.shape, pts.dtype, 1 << 11, 3 << 11, QCODEC, 0.0)
    arr[:] = pts
    assert_bits_equal(ShardedArray(array_dir_of(arr)).rows(0, len(pts)), pts)
    bad = pts.copy()
    bad[7, 1] = 0.1
    with pytest.raises(StoreError, match="row 7, column 1"):
        arr[:] = bad


def test_unsupported_configurations_go_to_zarr(tmp_path):
    path = _write(tmp_path, scan(), 1 << 12)
    meta = json.loads((path / "zarr.json").read_text())
    for change in ({"quantum": 0.004}, {"columns": 5}, {"extra": 1}):
        m = json.loads(json.dumps(meta))
        m["codecs"][0]["configuration"]["codecs"][0]["configuration"].update(change)
        with pytest.raises(NotImplementedError):
            ShardedArray(path, m)


@pytest.mark.parametrize("imports", ["zarr, occdata.store", "zarr"])
def test_import_of_occdata_store_registers_the_codec(tmp_path, imports):
    """Importing occdata.store registers the codec; so does the installed package's zarr.codecs entry point,
    for a program that imports zarr alone."""
    pts = scan()[:500]
    path = _write(tmp_path, pts, 1 << 8)
    np.save(tmp_path / "pts.npy", pts)
    code = (
        f"import sys, numpy as np, {imports}\n"
        f"a = zarr.open_array(zarr.storage.LocalStore({str(path)!r}, read_only=True), mode='r')[:]\n"
        f"b = np.load({str(tmp_path / 'pts.npy')!r})\n"
        "sys.exit(0 if np.array_equal(a.view(np.uint32), b.view(np.uint32)) else 1)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------------------------------------
# a whole store


def _waymo_like(k: int, n: int) -> dict:
    rec = record(k)
    rec["arrays"]["points"] = scan(seed=k)[:n].copy()
    rec["arrays"]["laser"] = np.zeros(n, np.uint8)
    rec["frame"]["num_points"] = np.int64(n)
    return rec


def test_store_with_the_waymo_default_specs_reads_the_exact_points(tmp_path):
    sizes = [5000, 0, 70000, 1, 3000]  # a frame without points; frames spanning 2^16-row chunks
    frames = [_waymo_like(k, n) for k, n in enumerate(sizes)]
    sizes[2] = len(frames[2]["arrays"]["points"])
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", specs=STORE_SPECS, durable=False) as w:
        w.write_part("train-0000", frames[:3])
        w.write_part("train-0001", frames[3:])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    for i, f in enumerate(frames):
        assert_bits_equal(s.read(i, "points"), f["arrays"]["points"])
    for part in s.manifest["parts"]:
        values = root / part["path"] / "zarr" / "points" / "values"
        n = json.loads((values / "zarr.json").read_text())["shape"][0]
        expect = np.concatenate([f["arrays"]["points"] for f in frames])
        expect = expect[:n] if part["name"] == "train-0000" else expect[-n:]
        assert_bits_equal(_zarr_read(values), expect)
        assert_bits_equal(ShardedArray(values).rows(0, n), expect)
        info = json.loads((root / part["path"] / "part.json").read_text())
        assert info["arrays"]["points"]["codec"] == codecs_to_json(points_codec(2.0**-8), np.float32, (1, 4))


def test_store_refuses_points_off_the_grid_naming_the_frame(tmp_path):
    frames = [_waymo_like(k, 300) for k in range(2)]
    frames[1]["arrays"]["points"][12, 0] = 0.3  # not a multiple of 2^-8
    with StoreWriter(tmp_path / "s", "kitti", specs=STORE_SPECS, durable=False) as w:
        with pytest.raises(StoreError, match=r"frame 1 .*array 'points'.*row 12, column 0.*never rounds"):
            w.write_part("train-0000", frames)
        assert not w.has_part("train-0000")


def test_empty_points_part(tmp_path):
    frames = [_waymo_like(k, 0) for k in range(2)]
    with StoreWriter(tmp_path / "s", "kitti", specs=STORE_SPECS, durable=False) as w:
        w.write_part("train-0000", frames)
        w.commit({"default": CFG}, "default")
    s = Store(tmp_path / "s")
    assert s.read(0, "points").shape == (0, 4) and s.read(1, "points").dtype == np.float32


def test_the_nan_code_keeps_quiet_nans_of_a_quantized_column(tmp_path):
    """With ``nan`` (capture times: NaN where the camera does not see a point) the quiet NaN round-trips in a
    quantized column, through the kernels, the store's JSON, the fast reader and zarr; other NaNs, and any NaN
    without ``nan``, are refused naming the value; without NaNs the codes are those of the codec without it."""
    q = 2.0**-22
    t = (np.round(np.sin(np.linspace(-3, 3, 5000)) * 0.03 / q) * q).astype(np.float32)
    t[100:900] = np.nan  # a run outside the camera
    t[[0, 2000, 4999]] = np.nan
    codes = pc.encode(t, q, 1, nan=True)
    assert_bits_equal(pc.decode(codes, q, 1, nan=True), t)
    assert bits(t)[100] == pc.QUIET_NAN_BITS
    finite = t[np.isfinite(t)].copy()
    np.testing.assert_array_equal(pc.encode(finite, q, 1, nan=True), pc.encode(finite, q, 1))
    with pytest.raises(StoreError, match="row 0, column 0.*not finite"):
        pc.encode(t, q, 1)  # the codec without nan refuses NaN as before
    other = t.copy()
    other.view(np.uint32)[7] = 0x7FC12345  # a NaN with a payload: not the quiet NaN the code stands for
    with pytest.raises(StoreError, match="row 7, column 0.*NaN of bits 0x7fc12345"):
        pc.encode(other, q, 1, nan=True)
    assert pc.find_refused(other, q, 1, nan=True) is not None and pc.find_refused(t, q, 1, nan=True) is None
    codec = QuantizedDeltaCodec(quantum=q, columns=1, nan=True)
    assert codec.to_dict()["configuration"] == {"quantum": q, "columns": 1, "nan": True}
    assert QuantizedDeltaCodec.from_dict(codec.to_dict()) == codec
    chain = (codec, BytesCodec(), BloscCodec(cname="zstd", clevel=2, shuffle="shuffle"))
    json_entry = codecs_to_json(chain, np.float32, (1 << 12,))
    assert json_entry["quantized_nan"] is True and codecs_from_json(json_entry)[0] == codec
    assert "x1-nan+" in describe_codecs(chain, np.float32, (1 << 12,))
    path = _write(tmp_path, t, 1 << 12, chain)
    assert_bits_equal(open_array(path).rows(0, len(t)), t)
    assert_bits_equal(_zarr_read(path), t)
