"""The store: round trips, parts, resume, atomic commit, versions, the lock, label sets, checksums, layout."""

from __future__ import annotations

import json
import multiprocessing
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from occdata.errors import StoreError
from occdata.labels import LabelConfig
from occdata.labels.depth_bins import DepthBins
from occdata.store import SCHEMA_VERSION, ArraySpec, Codec, Store, StoreWriter
from occdata.store import manifest as mf
from occdata.store.schema import schema_json
from occdata.store.scratch import ScratchPart, write_scratch_part
from occdata.store.shards import ShardedArray, ZarrArray

REPO = Path(__file__).resolve().parents[1]
CFG = LabelConfig.paper_default("kitti")
CFG_FINE = LabelConfig(grid=CFG.grid, bins=DepthBins("UD", 40, 2.0, 46.8), stride=8)


# ---------------------------------------------------------------------------------------------------------
# records


def record(k: int, split: str = "train", objects: int | None = None, small: bool = True) -> dict:
    """A KITTI-shaped record of frame k: image sizes vary, object counts 0..2, every matrix column."""
    rng = np.random.default_rng(k)
    h, w = (37 + k % 3, 122 + 2 * (k % 3)) if small else (370 + k % 3, 1224 + 7 * (k % 3))
    m = k % 3 if objects is None else objects
    n_points = 50 + 7 * k
    lidar_to_frame = np.arange(16, dtype=np.float64).reshape(4, 4) + k
    return {
        "frame": {
            "frame_id": f"{k:06d}",
            "split": split,
            "sequence": "",
            "timestamp": np.int64(-1),
            "image_height": np.int32(h),
            "image_width": np.int32(w),
            "K": np.array([[700.0 + k, 0, w / 2], [0, 700.0, h / 2], [0, 0, 1]]),
            "lidar_to_frame": lidar_to_frame,
            "cam_to_frame": np.eye(4) * (k + 1),
            "lidar_origins": np.array([[0.0, 0.0, 1.73 + k]]),
            "num_points": np.int64(n_points),
            "num_objects": np.int32(m),
            "num_points_raw": n_points + 3,  # a Python int: stored as int64
            "source_image": f"{k:06d}.png",
            "source_velodyne": f"{k:06d}.bin",
            "source_calib": f"{k:06d}.txt",
            "source_label": f"{k:06d}.txt",
        },
        "calibration": {
            "frame_id": f"{k:06d}",
            **{f"P{c}": np.full((3, 4), 10.0 * c + k) for c in range(4)},
            "R0_rect": np.eye(3) + k,
            "Tr_velo_to_cam": np.full((3, 4), -float(k)),
        },
        "objects": {
            "frame_id": np.full(m, f"{k:06d}", dtype=object),
            "class_name": np.array(["Car", "Pedestrian", "DontCare"][:m], dtype=object),
            "box_3d": np.arange(m * 7, dtype=np.float64).reshape(m, 7) + 100 * k,
            "box_2d": np.ones((m, 4)) * k,
            "truncation": np.full(m, 0.5, dtype=np.float32),
            "occlusion": np.arange(m, dtype=np.int8),
            "alpha": np.zeros(m),
            "rotation_y": np.full(m, 0.1 * k),
            "dimensions_hwl": np.ones((m, 3)),
            "location": np.ones((m, 3)) * k,
            "difficulty": np.zeros(m, dtype=np.int8),
            "num_lidar_points": np.arange(m, dtype=np.int32),
            "ignore": np.array([False, False, True][:m]),
        },
        "arrays": {
            "image": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
            "points": rng.normal(size=(n_points, 4)).astype(np.float32),
            "laser": (np.arange(n_points) % 2).astype(np.uint8),
            "labels/default/depth_index": rng.integers(-1, 80, (-(-h // 4), -(-w // 4))).astype(np.int16),
            "labels/default/voxel_occupancy": rng.integers(-1, 2, (12, 10, 5)).astype(np.int8),
        },
    }


def build(root: Path, parts: dict[str, list[int]], dataset: str = "kitti", commit: bool = True, **kw) -> None:
    with StoreWriter(root, dataset=dataset, durable=False, **kw) as w:
        for name, frames in parts.items():
            w.write_part(name, [record(k, split=name.split("-")[0]) for k in frames])
        if commit:
            w.commit({"default": CFG}, "default")


@pytest.fixture()
def store_root(tmp_path) -> Path:
    root = tmp_path / "store"
    build(root, {"train-0000": [0, 1, 2, 3, 4], "val-0000": [5, 6, 7]})
    return root


# ---------------------------------------------------------------------------------------------------------
# round trips


def test_arrays_round_trip_every_kind_and_dtype(tmp_path):
    dtypes = [np.uint8, np.int8, np.int16, np.uint16, np.int32, np.int64, np.float32, np.float64, np.bool_]
    specs = [ArraySpec(f"fixed_{np.dtype(d).name}", "fixed", d, (None, 3), fill_value=0) for d in dtypes]
    specs += [ArraySpec(f"rows_{np.dtype(d).name}", "ragged", d, (2,), chunk_rows=8) for d in dtypes]
    specs += [
        ArraySpec("scalars", "ragged", np.int64, (), chunk_rows=4),
        ArraySpec("raw_bytes", "ragged", np.uint8, (), codec=None, chunk_rows=16),
        ArraySpec("grid", "fixed", np.int8, (4, 5, 6), fill_value=-1, codec=Codec("lz4", 1, "noshuffle")),
        # stored transposed (zarr's transpose codec), sizes varying so that frames are padded
        ArraySpec("zgrid", "fixed", np.int8, (None, 5, None), fill_value=-1, codec=Codec(order=(0, 3, 1, 2))),
        ArraySpec("trows", "ragged", np.int16, (3,), chunk_rows=8, codec=Codec(order=(1, 0))),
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


def test_commit_refuses_label_set_without_arrays(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        frames = [{**record(k), "arrays": {"points": record(k)["arrays"]["points"]}} for k in range(2)]
        w.write_part("p0", frames)
        with pytest.raises(StoreError, match="label set 'default' is missing"):
            w.commit({"default": CFG}, "default")
        with pytest.raises(StoreError, match="default label set 'other' is not among"):
            w.commit({"default": CFG}, "other")


def test_tables_round_trip(store_root):
    s = Store(store_root)
    originals = [record(k) for k in range(8)]
    f = s.frames
    assert f.column_names[:3] == ["frame_index", "part", "index_in_part"]
    assert f.schema.field("frame_index").type == pa.int64()
    assert f.schema.field("index_in_part").type == pa.int32()
    assert f.schema.field("lidar_to_frame").type == pa.list_(pa.float64(), 16)
    assert f.schema.field("num_points_raw").type == pa.int64()
    np.testing.assert_array_equal(s.column("frame_index"), np.arange(8))
    np.testing.assert_array_equal(s.column("index_in_part"), [0, 1, 2, 3, 4, 0, 1, 2])
    assert list(s.column("part")) == ["train-0000"] * 5 + ["val-0000"] * 3
    # matrices come back as (F, 4, 4) in one reshape, and per frame
    m = s.matrix("lidar_to_frame")
    assert m.shape == (8, 4, 4) and m.dtype == np.float64
    np.testing.assert_array_equal(m, np.stack([r["frame"]["lidar_to_frame"] for r in originals]))
    np.testing.assert_array_equal(s.matrix("K", 6), originals[6]["frame"]["K"])
    np.testing.assert_array_equal(s.matrix("lidar_origins", 2), originals[2]["frame"]["lidar_origins"])
    np.testing.assert_array_equal(s.matrix("P2", 7, "calibration"), originals[7]["calibration"]["P2"])
    assert s.matrix("R0_rect", table="calibration").shape == (8, 3, 3)
    fr = s.frame(4)
    assert fr["frame_id"] == "000004" and fr["image_height"] == originals[4]["frame"]["image_height"]
    assert s.calibration_of(4)["Tr_velo_to_cam"].shape == (3, 4)
    # objects, with 0-object frames (k % 3 == 0)
    assert s.objects.num_rows == sum(k % 3 for k in range(8))
    for k in range(8):
        o = s.objects_of(k)
        want = originals[k]["objects"]
        assert len(o["class_name"]) == k % 3
        np.testing.assert_array_equal(o["box_3d"], want["box_3d"])
        assert o["box_3d"].shape == (k % 3, 7)
        assert list(o["class_name"]) == list(want["class_name"])
        np.testing.assert_array_equal(o["ignore"], want["ignore"])
        assert o["truncation"].dtype == np.float32 and o["occlusion"].dtype == np.int8
        np.testing.assert_array_equal(o["frame_index"], np.full(k % 3, k))
    # the tables are plain Parquet: readable as they are, through the manifest and through the links
    for name in ("frames", "calibration", "objects"):
        t = pq.read_table(store_root / s.manifest["tables"][name]["path"])
        assert t.equals(getattr(s, name))
        assert pq.read_table(store_root / f"{name}.parquet").num_rows == getattr(s, name).num_rows
    # splits and counts
    assert s.manifest["splits"] == {"train": 5, "val": 3}
    np.testing.assert_array_equal(s.frame_indices("val"), [5, 6, 7])
    assert s.frame_indices("train").dtype == np.int64
    np.testing.assert_array_equal(s.frame_indices(["train", "val"]), np.arange(8))
    with pytest.raises(KeyError, match="no split 'test'"):
        s.frame_indices("test")


def test_tables_readable_by_duckdb(store_root):
    import duckdb  # in the dev extra; fetchall is on relations in duckdb 1.x and 2.x (fetchone left in 2.0)

    s = Store(store_root)
    ((n,),) = duckdb.sql(f"select count(*) from '{store_root / 'objects.parquet'}'").fetchall()
    assert n == s.objects.num_rows
    ((frames,),) = duckdb.sql(f"select count(distinct frame_id) from '{store_root / 'frames.parquet'}'").fetchall()
    assert frames == len(set(s.column("frame_id").tolist()))


def test_read_every_array_of_every_frame(store_root):
    s = Store(store_root)
    assert s.label_sets["default"] == CFG and s.default_label_set == "default"
    assert set(s.arrays) == {
        "image",
        "points",
        "laser",
        "labels/default/depth_index",
        "labels/default/voxel_occupancy",
    }
    for k in range(8):
        want = record(k)["arrays"]
        for name, a in want.items():
            np.testing.assert_array_equal(s.read(k, name), a)
        np.testing.assert_array_equal(s.label(k, "voxel_occupancy"), want["labels/default/voxel_occupancy"])
        assert s.read(k, "image").shape == (s.frame(k)["image_height"], s.frame(k)["image_width"], 3)
    with pytest.raises(KeyError, match="no array 'labels/fine/depth_index'"):
        s.read(0, "labels/fine/depth_index")
    with pytest.raises(IndexError):
        s.read(8, "image")


def test_fork_safe_reading(store_root):
    s = Store(store_root)
    s.read(0, "points")  # handles opened in the parent
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(2) as pool:
        sums = pool.map(_sum_points, [(s, k) for k in range(8)])
    assert sums == [float(record(k)["arrays"]["points"].astype(np.float64).sum()) for k in range(8)]
    # a Store pickles (spawned workers): it reopens at the same manifest
    s2 = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(s2.read(3, "image"), s.read(3, "image"))


def _sum_points(args) -> float:
    s, k = args
    return float(s.read(k, "points").astype(np.float64).sum())


def test_real_kitti_records(tmp_path, kitti_root):
    records = pytest.importorskip("occdata.converters.kitti.records")
    layout = pytest.importorskip("occdata.converters.kitti.layout")
    entries = [e for v in layout.find_frames(kitti_root, ("train", "val", "test")).values() for e in v]
    recs = [records.frame_record(e, {"default": CFG}) for e in entries]
    root = tmp_path / "kitti"
    with StoreWriter(root, "kitti", durable=False) as w:
        w.write_part("all-0000", recs)
        w.commit({"default": CFG}, "default")
    s = Store(root)
    assert len(s) == len(recs)
    for i, r in enumerate(recs):
        for name, a in r["arrays"].items():
            np.testing.assert_array_equal(s.read(i, name), a)
        np.testing.assert_array_equal(s.matrix("lidar_to_frame", i), r["frame"]["lidar_to_frame"])
        assert len(s.objects_of(i)["class_name"]) == len(r["objects"]["class_name"])


# ---------------------------------------------------------------------------------------------------------
# parts, resume, atomic commit


def test_resume_skips_published_parts_and_cleans_staging(tmp_path):
    root = tmp_path / "s"
    build(root, {"train-0000": [0, 1, 2]}, commit=False)  # a run that stopped before committing
    parts_dir = root / "gen-0001" / "parts"
    leftover = parts_dir / ".staging-train-0001-999-dead"  # a part half-written when the run crashed
    (leftover / "zarr").mkdir(parents=True)
    (leftover / "frames.parquet").write_bytes(b"half")
    with pytest.raises(StoreError, match="never committed"):
        Store(root)
    with StoreWriter(root, "kitti", durable=False) as w:
        assert not leftover.exists()
        assert w.has_part("train-0000") and not w.has_part("train-0001")
        with pytest.raises(StoreError, match="published already"):
            w.write_part("train-0000", [record(0)])
        w.write_part("train-0001", [record(k) for k in (3, 4)])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    assert len(s) == 5 and s.parts == ["train-0000", "train-0001"]
    np.testing.assert_array_equal(s.read(4, "points"), record(4)["arrays"]["points"])


def test_failed_part_leaves_nothing(tmp_path):
    root = tmp_path / "s"
    bad = record(1)
    bad["arrays"]["points"] = bad["arrays"]["points"].astype(np.float64)
    with StoreWriter(root, "kitti", durable=False) as w:
        with pytest.raises(StoreError, match="dtype float64, its spec says float32"):
            w.write_part("train-0000", [record(0), bad])
        assert not w.has_part("train-0000")
        assert os.listdir(root / "gen-0001" / "parts") == []


def test_more_parts_after_commit_and_skipped(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        w.write_part("a", [record(0), record(1)], skipped=[{"frame_id": "000009", "reason": "bad png"}])
        w.commit({"default": CFG}, "default", skipped=[{"frame_id": "000009", "reason": "bad png"}])
    old = Store(root)
    with StoreWriter(root, "kitti", durable=False) as w:
        assert w.has_part("a") and w.skipped() == [{"frame_id": "000009", "reason": "bad png"}]
        w.write_part("b", [record(2)])
        w.write_part("c", [])  # every frame skipped: published empty, so a resumed run skips it
        w.commit({"default": CFG}, "default", extra={"note": "second run"})
    s = Store(root)
    assert len(s) == 3 and s.manifest["commit"] == 2 and s.manifest["extra"] == {"note": "second run"}
    assert s.skipped == [{"frame_id": "000009", "reason": "bad png"}]
    assert len(old) == 2  # a reader opened before keeps its state
    np.testing.assert_array_equal(old.read(1, "image"), record(1)["arrays"]["image"])


def test_crash_before_commit_keeps_previous_state(store_root, monkeypatch):
    before = json.loads((store_root / "manifest.json").read_text())
    w = StoreWriter(store_root, "kitti", durable=False)
    w.write_part("val-0001", [record(8), record(9)])
    w.close()  # the process died here: parts written, never committed
    s = Store(store_root)
    assert len(s) == 8 and s.manifest == before
    # a crash inside commit, after the new tables but before the manifest: still the previous state
    with StoreWriter(store_root, "kitti", durable=False) as w:

        def boom(*a, **k):
            raise OSError("disk gone")

        monkeypatch.setattr(mf, "write_manifest", boom)
        with pytest.raises(OSError, match="disk gone"):
            w.commit({"default": CFG}, "default")
    monkeypatch.undo()
    s = Store(store_root)
    assert len(s) == 8 and s.manifest == before
    assert s.frames.num_rows == 8
    with StoreWriter(store_root, "kitti", durable=False) as w:
        w.commit({"default": CFG}, "default")
    assert len(Store(store_root)) == 10


def test_crash_before_first_commit_shows_no_store(tmp_path):
    root = tmp_path / "s"
    build(root, {"train-0000": [0, 1]}, commit=False)
    with pytest.raises(StoreError, match="never committed"):
        Store(root)


def test_overwrite_replaces_only_at_commit(store_root):
    old = Store(store_root)
    w = StoreWriter(store_root, "kitti", overwrite=True, durable=False)
    w.write_part("test-0000", [record(20, "test")])
    assert len(Store(store_root)) == 8  # the old store is what readers see until the new one commits
    w.commit({"default": CFG}, "default")
    w.close()
    s = Store(store_root)
    assert len(s) == 1 and s.manifest["generation"] == "gen-0002" and s.parts == ["test-0000"]
    assert not (store_root / "gen-0001").exists()
    assert s.manifest["splits"] == {"test": 1}
    assert len(old) == 8  # its tables stay loaded; its arrays are gone with the old generation


def test_overwrite_crash_keeps_old_store_and_restarts(store_root):
    w = StoreWriter(store_root, "kitti", overwrite=True, durable=False)
    w.write_part("x", [record(30)])
    w.close()  # crashed
    assert len(Store(store_root)) == 8
    with StoreWriter(store_root, "kitti", overwrite=True, durable=False) as w:
        assert not w.has_part("x")  # overwrite reuses nothing of the crashed attempt
        assert not (store_root / "gen-0002").exists()
        w.write_part("y", [record(31)])
        w.commit({"default": CFG}, "default")
    assert Store(store_root).parts == ["y"]


def test_not_a_store_folder_refused(tmp_path):
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="exists and is not a store"):
        StoreWriter(tmp_path / "home", "kitti")
    assert (tmp_path / "home" / "notes.txt").exists()


# ---------------------------------------------------------------------------------------------------------
# versions and layout


def _edit_manifest(root: Path, **changes) -> None:
    m = json.loads((root / "manifest.json").read_text())
    m.update(changes)
    (root / "manifest.json").write_text(json.dumps(m))


def test_manifest_refused(tmp_path, store_root):
    with pytest.raises(StoreError, match="does not exist"):
        Store(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError, match=r"empty is not a store: it has no manifest\.json"):
        Store(tmp_path / "empty")
    assert SCHEMA_VERSION == 1
    _edit_manifest(store_root, schema_version=2)
    with pytest.raises(
        StoreError, match=r"manifest\.json was written with store schema version 2, newer .*version 1"
    ):
        Store(store_root)
    _edit_manifest(store_root, schema_version="1.0")
    with pytest.raises(StoreError, match=r"unknown store schema version '1\.0'.*version 1"):
        Store(store_root)
    _edit_manifest(store_root, schema_version=0)
    with pytest.raises(StoreError, match="version 0 is not supported"):
        Store(store_root)
    with pytest.raises(StoreError, match="version 0 is not supported"):
        StoreWriter(store_root, "kitti")  # a writer refuses it too
    _edit_manifest(store_root, schema_version=1, format="something-else")
    with pytest.raises(StoreError, match="not an occdata store manifest"):
        Store(store_root)
    (store_root / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="corrupt"):
        Store(store_root)


def test_wrong_layout_refused(store_root):
    import shutil

    shutil.rmtree(store_root / "gen-0001" / "parts" / "val-0000")
    with pytest.raises(StoreError, match="wrong layout: part 'val-0000' is missing"):
        Store(store_root)


# ---------------------------------------------------------------------------------------------------------
# the lock


def _try_writer(root: str, queue) -> None:
    try:
        StoreWriter(root, "kitti").close()
        queue.put("ok")
    except StoreError as e:
        queue.put(str(e))


def test_second_writer_refused(tmp_path):
    root = tmp_path / "s"
    ctx = multiprocessing.get_context("spawn")
    with StoreWriter(root, "kitti", durable=False):
        q = ctx.Queue()
        p = ctx.Process(target=_try_writer, args=(str(root), q))
        p.start()
        msg = q.get(timeout=60)
        p.join(60)
        assert (
            "is being written by another process" in msg and f"pid {os.getpid()}" in msg and str(root) in msg
        )
        with pytest.raises(StoreError, match="being written by another process"):
            StoreWriter(root, "kitti")  # a second writer object in the same process too
    q = ctx.Queue()
    p = ctx.Process(target=_try_writer, args=(str(root), q))
    p.start()
    assert q.get(timeout=60) == "ok"  # released on close
    p.join(60)


# ---------------------------------------------------------------------------------------------------------
# parts written elsewhere, then adopted


def _part_files(root: Path, part: str) -> dict[str, str]:
    """sha256 of every file of a published part but part.json (it records the creation time)."""
    info = json.loads((root / "gen-0001" / "parts" / part / "part.json").read_text())
    return {rel: d["sha256"] for rel, d in info["files"].items()}


def _scratch_in_process(root: str, part: str, frames: list[int], queue) -> None:
    try:
        sp = write_scratch_part(root, part, [record(k) for k in frames], dataset="kitti", durable=False)
        queue.put(pickle.dumps(sp))
    except Exception as e:  # pragma: no cover - reported to the test
        queue.put(repr(e))


def test_scratch_part_adopted_equals_write_part(tmp_path):
    ref = tmp_path / "ref"
    build(ref, {"train-0000": [0, 1, 2], "val-0000": [3, 4]})
    root = tmp_path / "s"
    skipped = [{"split": "val", "frame_id": "000009", "reason": "bad png"}]
    with StoreWriter(root, "kitti", durable=False) as w:
        # written in another (spawned) process while this one holds the lock: the lock is not taken
        ctx = multiprocessing.get_context("spawn")
        q = ctx.Queue()
        proc = ctx.Process(target=_scratch_in_process, args=(str(root), "train-0000", [0, 1, 2], q))
        proc.start()
        got = q.get(timeout=120)
        proc.join(60)
        sp = pickle.loads(got) if isinstance(got, bytes) else pytest.fail(got)
        assert isinstance(sp, ScratchPart) and (sp.part, sp.n_frames, sp.dataset) == ("train-0000", 3, "kitti")
        scratch = Path(sp.path)
        assert scratch.parent == root and scratch.name.startswith(".staging-scratch-train-0000-")
        assert not w.has_part("train-0000")  # not visible before it is adopted
        info = w.adopt_part(sp)
        assert info["part"] == "train-0000" and info["n_frames"] == 3
        assert w.has_part("train-0000") and not scratch.exists()
        assert (w.part_path("train-0000") / "part.json").is_file()
        sp2 = write_scratch_part(
            root, "val-0000", [record(3, "val"), record(4, "val")], dataset="kitti", skipped=skipped,
            label_sets={"default": CFG},
        )  # fmt: skip
        assert sp2.skipped == tuple(skipped)
        info = w.adopt_part(sp2, verify_checksums=True)
        assert info["label_set_keys"] == {"default": CFG.key}
        assert w.skipped() == skipped
        w.commit({"default": CFG}, "default")
    assert not list(root.glob(".staging-*"))
    for part in ("train-0000", "val-0000"):
        assert _part_files(root, part) == _part_files(ref, part)  # the bytes of write_part
    s, r = Store(root), Store(ref)
    assert len(s) == 5 and s.parts == ["train-0000", "val-0000"] and s.skipped == skipped
    for i in range(5):
        for name in s.arrays:
            np.testing.assert_array_equal(s.read(i, name), r.read(i, name))
    assert s.verify_files() == []


def _corrupt(case: str, sp: ScratchPart) -> None:
    folder = Path(sp.path)
    info = json.loads((folder / "part.json").read_text())
    if case == "no part.json":
        (folder / "part.json").unlink()
    elif case == "file missing":
        (folder / "objects.parquet").unlink()
    elif case == "file not listed":
        (folder / "zarr" / "extra.bin").write_bytes(b"x")
    elif case == "size differs":
        with open(folder / "frames.parquet", "ab") as f:
            f.write(b"x")
    elif case in ("dataset", "schema_version", "part"):
        info[case] = {"dataset": "waymo", "schema_version": 99, "part": "train-0009"}[case]
        (folder / "part.json").write_text(json.dumps(info))


@pytest.mark.parametrize(
    "case", ["no part.json", "file missing", "file not listed", "size differs", "dataset", "schema_version", "part"]
)
def test_adopt_refuses_a_bad_scratch_part_and_removes_it(tmp_path, case):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        sp = write_scratch_part(root, "train-0000", [record(0), record(1)], dataset="kitti", durable=False)
        _corrupt(case, sp)
        words = {"no part.json": "no part.json", "dataset": "dataset", "schema_version": "schema_version",
                 "part": "says part"}.get(case, "listed in part.json|bytes")  # fmt: skip
        with pytest.raises(StoreError, match=words):
            w.adopt_part(sp)
        assert not w.has_part("train-0000") and not Path(sp.path).exists()
        assert w.parts() == [] and not list(root.glob(".staging-*"))


def test_adopt_checks_checksums_when_asked(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        sp = write_scratch_part(root, "train-0000", [record(0)], dataset="kitti")
        shard = next(p for p in (Path(sp.path) / "zarr" / "image").rglob("*") if p.is_file() and p.stat().st_size > 64)
        data = bytearray(shard.read_bytes())
        data[-5] ^= 0xFF  # same size: only the checksum tells
        shard.write_bytes(bytes(data))
        with pytest.raises(StoreError, match="sha256"):
            w.adopt_part(sp, verify_checksums=True)
        assert not w.has_part("train-0000")


def test_adopt_refuses_published_parts_foreign_folders_and_other_objects(tmp_path):
    root, other = tmp_path / "s", tmp_path / "other"
    with StoreWriter(root, "kitti", durable=False) as w:
        w.write_part("train-0000", [record(0)])
        sp = write_scratch_part(root, "train-0000", [record(1)], dataset="kitti", durable=False)
        with pytest.raises(StoreError, match="published already"):
            w.adopt_part(sp)
        assert not Path(sp.path).exists()
        assert w.part_info("train-0000")["frame_ids"] == ["000000"]  # the published part is untouched
        with StoreWriter(other, "kitti", durable=False):
            foreign = write_scratch_part(other, "train-0001", [record(1)], dataset="kitti", durable=False)
        with pytest.raises(StoreError, match="not a scratch folder of"):
            w.adopt_part(foreign)
        assert Path(foreign.path).is_dir()  # another store's folder is left alone
        with pytest.raises(StoreError, match="takes a ScratchPart"):
            w.adopt_part({"part": "train-0001", "path": foreign.path})
        gone = write_scratch_part(root, "train-0002", [record(2)], dataset="kitti", durable=False)
        shutil.rmtree(gone.path)
        with pytest.raises(StoreError, match="is gone"):
            w.adopt_part(gone)
    with pytest.raises(StoreError, match="closed"):
        w.adopt_part(sp)


def test_write_scratch_part_failure_and_leftovers(tmp_path):
    root = tmp_path / "s"
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("not a store")
    with pytest.raises(StoreError, match="not a store's folder"):
        write_scratch_part(tmp_path / "x", "train-0000", [record(0)], dataset="kitti")
    with pytest.raises(StoreError, match="not a store's folder"):
        write_scratch_part(tmp_path / "missing", "train-0000", [record(0)], dataset="kitti")
    assert os.listdir(tmp_path / "x") == ["notes.txt"]
    bad = record(1)
    bad["arrays"]["points"] = bad["arrays"]["points"].astype(np.float64)
    with StoreWriter(root, "kitti", durable=False) as w:
        with pytest.raises(StoreError, match="dtype float64, its spec says float32"):
            write_scratch_part(root, "train-0000", [record(0), bad], dataset="kitti")
        assert not list(root.glob(".staging-*"))  # nothing half-written left
        with pytest.raises(StoreError, match="not a valid part name"):
            write_scratch_part(root, "../x", [record(0)], dataset="kitti")
        kept = write_scratch_part(root, "train-0001", [record(0)], dataset="kitti", durable=False)
        dropped = write_scratch_part(root, "train-0002", [record(1)], dataset="kitti", durable=False)
        w.adopt_part(kept)
        assert w.remove_scratch() == [Path(dropped.path).name]  # what nobody adopted
        assert not list(root.glob(".staging-*"))
        crashed = write_scratch_part(root, "train-0003", [record(2)], dataset="kitti", durable=False)
    # a run that crashed before adopting: its scratch part goes when the next writer opens
    half = root / ".staging-scratch-train-0004-999-dead"
    (half / "zarr").mkdir(parents=True)
    with StoreWriter(root, "kitti", durable=False) as w:
        assert not Path(crashed.path).exists() and not half.exists()
        assert w.parts() == ["train-0001"]


def test_parts_are_written_frame_by_frame(tmp_path):
    """ScratchPartWriter encodes each frame when it is added (nothing of it is kept: the records a generator
    made are gone when the next is asked for), re-pads the fixed arrays when a larger frame comes (small,
    large, small, larger images), and ends with the bytes of a part written from a list."""
    import gc
    import weakref

    from occdata.store.scratch import ScratchPartWriter

    ks = [0, 1, 2, 5, 4]  # record(k, small=k % 2 == 0): image sizes grow twice after frame 0
    ref = tmp_path / "ref"
    with StoreWriter(ref, "kitti", durable=False) as w:
        w.write_part("train-0000", [record(k, small=k % 2 == 0) for k in ks], label_sets={"default": CFG})
        w.commit({"default": CFG}, "default")
    root = tmp_path / "s"
    alive: list[weakref.ref] = []
    with StoreWriter(root, "kitti", durable=False) as w:
        with ScratchPartWriter(root, "train-0000", dataset="kitti", label_sets={"default": CFG}) as part:
            for k in ks:
                rec = record(k, small=k % 2 == 0)
                alive.append(weakref.ref(rec["arrays"]["image"].base or rec["arrays"]["image"], None))
                part.add(rec)
                del rec
                gc.collect()
                assert all(r() is None for r in alive)  # the part keeps no frame's pixels
            sp = part.finish()
        w.adopt_part(sp, verify_checksums=True)
        w.commit({"default": CFG}, "default")
    assert _part_files(root, "train-0000") == _part_files(ref, "train-0000")
    s = Store(root)
    assert [s.read(i, "image").shape for i in range(len(ks))] == [
        record(k, small=k % 2 == 0)["arrays"]["image"].shape for k in ks
    ]
    # a record refused midway (rows of another width) leaves nothing of it: the next frames stay aligned
    aligned = tmp_path / "aligned"
    with StoreWriter(aligned, "kitti", durable=False) as w:
        with ScratchPartWriter(aligned, "train-0000", dataset="kitti") as part:
            for k in range(4):
                rec = record(k)
                if k == 1:
                    rec["arrays"]["points"] = np.zeros((9, 5), np.float32)
                    with pytest.raises(StoreError, match="rows of different shapes"):
                        part.add(rec)
                    continue
                part.add(rec)
            sp = part.finish()
            with pytest.raises(StoreError, match="finished already"):
                part.finish()
        w.adopt_part(sp)
        w.commit({"default": CFG}, "default")
    s = Store(aligned)
    assert [s.frame_id(i) for i in range(len(s))] == ["000000", "000002", "000003"]
    for i, k in enumerate((0, 2, 3)):
        for name, a in record(k)["arrays"].items():
            np.testing.assert_array_equal(s.read(i, name), a, err_msg=name)
    # a write that fails halfway through a frame (a full disk) breaks the part: no later frame is taken
    import occdata.store.arrays as arrays_module

    with StoreWriter(tmp_path / "broken", "kitti", durable=False):
        with ScratchPartWriter(tmp_path / "broken", "train-0000", dataset="kitti") as part:
            part.add(record(0))
            real = arrays_module._RaggedStream.add

            def full_disk(self, a):
                raise OSError(28, "No space left on device")

            arrays_module._RaggedStream.add = full_disk
            try:
                with pytest.raises(OSError):
                    part.add(record(1))
            finally:
                arrays_module._RaggedStream.add = real
            with pytest.raises(StoreError, match="broken"):
                part.add(record(2))
            with pytest.raises(StoreError, match="broken"):
                part.finish()
        assert not list((tmp_path / "broken").glob(".staging-*"))
    # a record that does not fit, in the middle: the context removes the scratch folder
    with StoreWriter(root, "kitti", durable=False):
        with pytest.raises(StoreError, match="dtype float64"):
            with ScratchPartWriter(root, "train-0001", dataset="kitti") as part:
                part.add(record(7))
                bad = record(8)
                bad["arrays"]["points"] = bad["arrays"]["points"].astype(np.float64)
                part.add(bad)
        assert not list(root.glob(".staging-*"))


# ---------------------------------------------------------------------------------------------------------
# label sets


def _fine_labels(store: Store, i: int) -> dict[str, np.ndarray]:
    h, w = int(store.frame(i)["image_height"]), int(store.frame(i)["image_width"])
    return {
        "depth_index": np.full((-(-h // 8), -(-w // 8)), i, dtype=np.int16),
        "voxel_occupancy": np.full((6, 5, 3), i % 2, dtype=np.int8),
    }


@pytest.mark.parametrize("workers", [1, 2])
def test_add_label_set(store_root, workers):
    before = Store(store_root)
    s = Store(store_root)
    done = []
    assert s.add_label_set("fine", CFG_FINE, _fine_labels, workers=workers, progress=done.append) is True
    assert sum(done) == 8
    assert set(s.label_sets) == {"default", "fine"}  # the Store that added it sees it
    assert set(before.label_sets) == {"default"}  # a reader opened before sees only the old sets
    with pytest.raises(KeyError):
        before.read(0, "labels/fine/depth_index")
    after = Store(store_root)
    assert after.label_sets["fine"] == CFG_FINE and after.default_label_set == "default"
    assert after.manifest["label_sets"]["fine"]["key"] == CFG_FINE.key
    for i in range(8):
        np.testing.assert_array_equal(
            after.read(i, "labels/fine/depth_index"), _fine_labels(after, i)["depth_index"]
        )
        np.testing.assert_array_equal(
            after.read(i, "labels/default/voxel_occupancy"),
            record(i)["arrays"]["labels/default/voxel_occupancy"],
        )
    assert after.verify_files() == []
    # same name and configuration: nothing to do; another configuration under a taken name: refused
    assert after.add_label_set("fine", CFG_FINE, _fine_labels) is False
    with pytest.raises(StoreError, match="label set 'fine' was made with another configuration.*choose another name"):
        after.add_label_set("fine", CFG, _fine_labels)
    with pytest.raises(StoreError, match="label set 'default' was made with another configuration.*another name"):
        after.add_label_set("default", CFG_FINE, _fine_labels)
    # a later commit keeps the set
    with StoreWriter(store_root, "kitti", durable=False) as w:
        w.commit({"default": CFG}, "default")
    assert set(Store(store_root).label_sets) == {"default", "fine"}


def test_add_label_set_refused_while_writing(store_root):
    s = Store(store_root)
    with StoreWriter(store_root, "kitti", durable=False):
        with pytest.raises(StoreError, match="being written by another process"):
            s.add_label_set("fine", CFG_FINE, _fine_labels)
    assert set(Store(store_root).label_sets) == {"default"}


def test_add_label_set_resumes_after_crash(store_root):
    s = Store(store_root)
    calls = []

    def flaky(store, i):
        calls.append(i)
        if i == 6:
            raise RuntimeError("killed")
        return _fine_labels(store, i)

    with pytest.raises(RuntimeError, match="killed"):
        s.add_label_set("fine", CFG_FINE, flaky)
    assert "fine" not in Store(store_root).label_sets  # nothing visible
    assert (store_root / "gen-0001/parts/train-0000/zarr/labels/fine/label.json").is_file()
    calls.clear()
    assert s.add_label_set("fine", CFG_FINE, flaky if False else _counting(calls)) is True
    assert calls == [5, 6, 7]  # the part done before the crash is not recomputed
    assert "fine" in Store(store_root).label_sets


def _counting(calls):
    def compute(store, i):
        calls.append(i)
        return _fine_labels(store, i)

    return compute


def test_commit_refuses_changed_label_config(store_root):
    with StoreWriter(store_root, "kitti", durable=False) as w:
        with pytest.raises(StoreError, match="was made with configuration"):
            w.commit({"default": CFG_FINE}, "default")


# ---------------------------------------------------------------------------------------------------------
# checksums, file count, schema


def test_checksums_recorded(store_root):
    s = Store(store_root)
    assert s.verify_files() == []
    for part in s.manifest["parts"]:
        base = store_root / part["path"]
        on_disk = {p.relative_to(base).as_posix() for p in base.rglob("*") if p.is_file()}
        assert set(part["files"]) == on_disk  # every file of the part, part.json included
        info = json.loads((base / "part.json").read_text())
        assert info["frame_ids"] == [
            f"{k:06d}" for k in range(part["frame_start"], part["frame_start"] + part["n_frames"])
        ]
        assert info["counts"]["frames"] == part["n_frames"]
    for name, t in s.manifest["tables"].items():
        assert len(t["sha256"]) == 64 and t["rows"] == getattr(s, name).num_rows
    shard = next((store_root / s.manifest["parts"][0]["path"] / "zarr" / "image" / "c").rglob("0"))
    while shard.is_dir():
        shard = next(shard.iterdir())
    data = bytearray(shard.read_bytes())
    data[10] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert any("sha256 differs" in p for p in s.verify_files())


def _count_files(root: Path) -> int:
    return sum(1 for p in root.rglob("*") if p.is_file())


def test_file_count_grows_with_parts_not_frames(tmp_path):
    def tiny(k):
        r = record(k, objects=0)
        r["arrays"] = {
            "image": np.zeros((4, 5, 3), np.uint8) + k % 255,
            "points": np.ones((3, 4), np.float32) * k,
            "labels/default/depth_index": np.zeros((1, 2), np.int16),
            "labels/default/voxel_occupancy": np.zeros((2, 2, 2), np.int8),
        }
        return r

    counts = {}
    for n in (20, 300):
        root = tmp_path / f"s{n}"
        with StoreWriter(root, "kitti", durable=False) as w:
            w.write_part("p0", [tiny(k) for k in range(n // 2)])
            w.write_part("p1", [tiny(k) for k in range(n // 2, n)])
            w.commit({"default": CFG}, "default")
        counts[n] = _count_files(root)
        s = Store(root)
        np.testing.assert_array_equal(s.read(n - 1, "points"), tiny(n - 1)["arrays"]["points"])
    assert counts[20] == counts[300] < 60
    root = tmp_path / "s3"
    with StoreWriter(root, "kitti", durable=False) as w:
        for p in range(3):
            w.write_part(f"p{p}", [tiny(k) for k in range(p * 10, p * 10 + 10)])
        w.commit({"default": CFG}, "default")
    per_part = (counts[20] - 7) // 2  # the store's own files: manifest, lock, 3 tables, 3 links minus 1
    assert _count_files(root) > counts[20] and _count_files(root) - counts[20] == pytest.approx(
        per_part, abs=2
    )


def test_schema_checks(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        r = record(0)
        del r["frame"]["source_image"]
        with pytest.raises(StoreError, match="column 'source_image' .* is missing"):
            w.write_part("a", [r])
        r = record(0)
        r["frame"]["image_height"] = "tall"
        with pytest.raises(StoreError, match="column 'image_height' is string"):
            w.write_part("a", [r])
        r = record(0)
        r["frame"]["image_height"] = 2**40  # does not fit the schema's int32
        with pytest.raises(StoreError, match="image_height"):
            w.write_part("a", [r])
        r = record(0)
        r["frame"]["waymo_only"] = np.float32(1.5)  # extra columns are fine
        r["frame"]["image_width"] = 1242  # a Python int is cast to int32 exactly
        r["frame"]["K"] = r["frame"]["K"].astype(np.float32)  # and a float32 matrix to float64
        w.write_part("a", [r])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    assert s.frames.schema.field("image_width").type == pa.int32()
    assert s.frames.schema.field("K").type == pa.list_(pa.float64(), 9)
    assert s.column("waymo_only")[0] == np.float32(1.5)
    # another dataset: only the common columns are required
    with StoreWriter(tmp_path / "w", "waymo", durable=False) as w:
        r = record(0)
        r["calibration"] = {"camera_name": "FRONT"}
        w.write_part("segment-1", [r])
        w.commit({"default": CFG}, "default")
    assert Store(tmp_path / "w").calibration.column("camera_name").to_pylist() == ["FRONT"]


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
        ArraySpec("labels/*/depth_index", "fixed", np.int16, (None, None), codec=Codec(order=(0, 3, 1, 2)))
    with pytest.raises(ValueError, match="not both"):
        Codec(order=(1, 0), quantum=2**-8, quantized_columns=3)
    with pytest.raises(ValueError, match="permutation"):
        Codec(order=(0, 2))


def test_schema_json_in_sync():
    path = REPO / "schemas" / "store.schema.json"
    assert path.read_text() == schema_json(), (
        "regenerate: python -m occdata.store.schema > schemas/store.schema.json"
    )
    assert json.loads(path.read_text())["schema_version"] == SCHEMA_VERSION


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


def test_dataset_conveniences(store_root):
    s = Store(store_root)
    assert s.frame_id(6) == "000006" and s.image_size(6) == tuple(record(6)["arrays"]["image"].shape[:2])
    np.testing.assert_array_equal(s.image(2), record(2)["arrays"]["image"])
    np.testing.assert_array_equal(s.point_origins(3), [0.0, 0.0, 4.73])
    assert "train-0000" in repr(s) or "8 frames" in repr(s)


def test_store_without_any_object(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        w.write_part("test-0000", [{**record(k, "test"), "objects": None} for k in range(3)])
        w.commit({"default": CFG}, "default")
    s = Store(root)
    assert s.objects.num_rows == 0 and s.objects.schema.field("box_3d").type == pa.list_(pa.float64(), 7)
    assert s.objects_of(1)["box_3d"].shape == (0, 7)
