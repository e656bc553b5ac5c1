"""Reading a store (occdata.store.reader.Store): tables, matrices, objects, splits, every array of every frame,
fork- and pickle-safe reading, real KITTI records, the dataset conveniences, a store without objects."""

from __future__ import annotations

import multiprocessing
import pickle

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from store_records import CFG, record

from occdata.errors import StoreError
from occdata.store import Store, StoreWriter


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
    with pytest.raises(StoreError, match="no split 'test'"):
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
