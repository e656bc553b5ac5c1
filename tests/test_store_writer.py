"""Writing a store (occdata.store.writer.StoreWriter): write_part, commit, resume, atomic commit, overwrite, the
folder it refuses, file counts, the lock."""

from __future__ import annotations

import json
import multiprocessing
import os
from pathlib import Path

import numpy as np
import pytest
from store_records import CFG, CFG_FINE, build, record

from occdata.errors import StoreError
from occdata.store import Store, StoreWriter
from occdata.store import manifest as mf


def test_commit_refuses_label_set_without_arrays(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        frames = [{**record(k), "arrays": {"points": record(k)["arrays"]["points"]}} for k in range(2)]
        w.write_part("p0", frames)
        with pytest.raises(StoreError, match="label set 'default' is missing"):
            w.commit({"default": CFG}, "default")
        with pytest.raises(StoreError, match="default label set 'other' is not among"):
            w.commit({"default": CFG}, "other")


def test_resume_skips_published_parts_and_cleans_staging(tmp_path):
    root = tmp_path / "s"
    build(root, {"train-0000": [0, 1, 2]}, commit=False)  # a run that stopped before committing
    parts_dir = root / "gen-0001" / "parts"
    leftover = root / ".staging-scratch-train-0001-999-dead"  # a part half-written when the run crashed
    (leftover / "zarr").mkdir(parents=True)
    (leftover / "frames.parquet").write_bytes(b"half")
    old_leftover = parts_dir / ".staging-train-0001-999-dead"  # where write_part staged parts before
    (old_leftover / "zarr").mkdir(parents=True)
    with pytest.raises(StoreError, match="never committed"):
        Store(root)
    with StoreWriter(root, "kitti", durable=False) as w:
        assert not leftover.exists() and not old_leftover.exists()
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
        assert not list(root.glob(".staging-*"))  # where write_part stages a part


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


def test_commit_refuses_changed_label_config(store_root):
    with StoreWriter(store_root, "kitti", durable=False) as w:
        with pytest.raises(StoreError, match="was made with configuration"):
            w.commit({"default": CFG_FINE}, "default")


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
    assert _count_files(root) > counts[20] and _count_files(root) - counts[20] == pytest.approx(per_part, abs=2)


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
        assert "is being written by another process" in msg and f"pid {os.getpid()}" in msg and str(root) in msg
        with pytest.raises(StoreError, match="being written by another process"):
            StoreWriter(root, "kitti")  # a second writer object in the same process too
    q = ctx.Queue()
    p = ctx.Process(target=_try_writer, args=(str(root), q))
    p.start()
    assert q.get(timeout=60) == "ok"  # released on close
    p.join(60)
