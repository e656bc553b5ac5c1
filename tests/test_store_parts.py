"""Parts built elsewhere (occdata.store.parts.PartBuilder, build_part), then published (StoreWriter.publish): the
bytes of write_part, publish refusals, staging leftovers, frame-by-frame building."""

from __future__ import annotations

import json
import multiprocessing
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from store_records import CFG, build, record

from occdata.errors import StoreError
from occdata.store import Store, StoreWriter
from occdata.store.parts import PartBuilder, StagedPart, build_part


def _part_files(root: Path, part: str) -> dict[str, str]:
    """sha256 of every file of a published part but part.json (it records the creation time)."""
    info = json.loads((root / "gen-0001" / "parts" / part / "part.json").read_text())
    return {rel: d["sha256"] for rel, d in info["files"].items()}


def _stage_in_process(root: str, part: str, frames: list[int], queue) -> None:
    try:
        sp = build_part(PartBuilder.frames(root, part, dataset="kitti", durable=False), [record(k) for k in frames])
        queue.put(pickle.dumps(sp))
    except Exception as e:  # pragma: no cover - reported to the test
        queue.put(repr(e))


def test_staged_part_published_equals_write_part(tmp_path):
    ref = tmp_path / "ref"
    build(ref, {"train-0000": [0, 1, 2], "val-0000": [3, 4]})
    root = tmp_path / "s"
    skipped = [{"split": "val", "frame_id": "000009", "reason": "bad png"}]
    with StoreWriter(root, "kitti", durable=False) as w:
        # written in another (spawned) process while this one holds the lock: the lock is not taken
        ctx = multiprocessing.get_context("spawn")
        q = ctx.Queue()
        proc = ctx.Process(target=_stage_in_process, args=(str(root), "train-0000", [0, 1, 2], q))
        proc.start()
        got = q.get(timeout=120)
        proc.join(60)
        sp = pickle.loads(got) if isinstance(got, bytes) else pytest.fail(got)
        assert isinstance(sp, StagedPart) and (sp.part, sp.n_frames, sp.dataset) == ("train-0000", 3, "kitti")
        scratch = Path(sp.path)
        assert scratch.parent == root and scratch.name.startswith(".staging-scratch-train-0000-")
        assert not w.has_part("train-0000")  # not visible before it is published
        info = w.publish(sp)
        assert info["part"] == "train-0000" and info["n_frames"] == 3
        assert w.has_part("train-0000") and not scratch.exists()
        assert (w.part_path("train-0000") / "part.json").is_file()
        sp2 = build_part(
            PartBuilder.frames(root, "val-0000", dataset="kitti", label_sets={"default": CFG}),
            [record(3, "val"), record(4, "val")],
            skipped,
        )
        assert sp2.skipped == tuple(skipped)
        info = w.publish(sp2, verify_checksums=True)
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


def _corrupt(case: str, sp: StagedPart) -> None:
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
def test_publish_refuses_a_bad_staged_part_and_removes_it(tmp_path, case):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        sp = build_part(PartBuilder.frames(root, "train-0000", dataset="kitti", durable=False), [record(0), record(1)])
        _corrupt(case, sp)
        words = {"no part.json": "no part.json", "dataset": "dataset", "schema_version": "schema_version",
                 "part": "says part"}.get(case, "listed in part.json|bytes")  # fmt: skip
        with pytest.raises(StoreError, match=words):
            w.publish(sp)
        assert not w.has_part("train-0000") and not Path(sp.path).exists()
        assert w.parts() == [] and not list(root.glob(".staging-*"))


def test_publish_checks_checksums_when_asked(tmp_path):
    root = tmp_path / "s"
    with StoreWriter(root, "kitti", durable=False) as w:
        sp = build_part(PartBuilder.frames(root, "train-0000", dataset="kitti"), [record(0)])
        shard = next(p for p in (Path(sp.path) / "zarr" / "image").rglob("*") if p.is_file() and p.stat().st_size > 64)
        data = bytearray(shard.read_bytes())
        data[-5] ^= 0xFF  # same size: only the checksum tells
        shard.write_bytes(bytes(data))
        with pytest.raises(StoreError, match="sha256"):
            w.publish(sp, verify_checksums=True)
        assert not w.has_part("train-0000")


def test_publish_refuses_published_parts_foreign_folders_and_other_objects(tmp_path):
    root, other = tmp_path / "s", tmp_path / "other"
    with StoreWriter(root, "kitti", durable=False) as w:
        w.write_part("train-0000", [record(0)])
        sp = build_part(PartBuilder.frames(root, "train-0000", dataset="kitti", durable=False), [record(1)])
        with pytest.raises(StoreError, match="published already"):
            w.publish(sp)
        assert not Path(sp.path).exists()
        assert w.part_info("train-0000")["frame_ids"] == ["000000"]  # the published part is untouched
        with StoreWriter(other, "kitti", durable=False):
            foreign = build_part(PartBuilder.frames(other, "train-0001", dataset="kitti", durable=False), [record(1)])
        with pytest.raises(StoreError, match="is not a staging folder of"):
            w.publish(foreign)
        assert Path(foreign.path).is_dir()  # another store's folder is left alone
        with pytest.raises(StoreError, match=r"publish\(\) takes a StagedPart \(from PartBuilder\.finish\)"):
            w.publish({"part": "train-0001", "path": foreign.path})
        gone = build_part(PartBuilder.frames(root, "train-0002", dataset="kitti", durable=False), [record(2)])
        shutil.rmtree(gone.path)
        with pytest.raises(StoreError, match="is gone"):
            w.publish(gone)
    with pytest.raises(StoreError, match="closed"):
        w.publish(sp)


def test_build_part_failure_and_leftovers(tmp_path):
    root = tmp_path / "s"
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("not a store")
    with pytest.raises(StoreError, match="not a store's folder"):
        build_part(PartBuilder.frames(tmp_path / "x", "train-0000", dataset="kitti"), [record(0)])
    with pytest.raises(StoreError, match="not a store's folder"):
        build_part(PartBuilder.frames(tmp_path / "missing", "train-0000", dataset="kitti"), [record(0)])
    assert os.listdir(tmp_path / "x") == ["notes.txt"]
    bad = record(1)
    bad["arrays"]["points"] = bad["arrays"]["points"].astype(np.float64)
    with StoreWriter(root, "kitti", durable=False) as w:
        with pytest.raises(StoreError, match="dtype float64, its spec says float32"):
            build_part(PartBuilder.frames(root, "train-0000", dataset="kitti"), [record(0), bad])
        assert not list(root.glob(".staging-*"))  # nothing half-written left
        with pytest.raises(StoreError, match="not a valid part name"):
            build_part(PartBuilder.frames(root, "../x", dataset="kitti"), [record(0)])
        kept = build_part(PartBuilder.frames(root, "train-0001", dataset="kitti", durable=False), [record(0)])
        dropped = build_part(PartBuilder.frames(root, "train-0002", dataset="kitti", durable=False), [record(1)])
        w.publish(kept)
        assert w.remove_staged() == [Path(dropped.path).name]  # what nobody published
        assert not list(root.glob(".staging-*"))
        crashed = build_part(PartBuilder.frames(root, "train-0003", dataset="kitti", durable=False), [record(2)])
    # a run that crashed before publishing: its staged part goes when the next writer opens
    half = root / ".staging-scratch-train-0004-999-dead"
    (half / "zarr").mkdir(parents=True)
    with StoreWriter(root, "kitti", durable=False) as w:
        assert not Path(crashed.path).exists() and not half.exists()
        assert w.parts() == ["train-0001"]


def test_parts_are_written_frame_by_frame(tmp_path):
    """PartBuilder encodes each frame when it is added (nothing of it is kept: the records a generator
    made are gone when the next is asked for), re-pads the fixed arrays when a larger frame comes (small,
    large, small, larger images), and ends with the bytes of a part written from a list."""
    import gc
    import weakref

    ks = [0, 1, 2, 5, 4]  # record(k, small=k % 2 == 0): image sizes grow twice after frame 0
    ref = tmp_path / "ref"
    with StoreWriter(ref, "kitti", durable=False) as w:
        w.write_part("train-0000", [record(k, small=k % 2 == 0) for k in ks], label_sets={"default": CFG})
        w.commit({"default": CFG}, "default")
    root = tmp_path / "s"
    alive: list[weakref.ref] = []
    with StoreWriter(root, "kitti", durable=False) as w:
        with PartBuilder.frames(root, "train-0000", dataset="kitti", label_sets={"default": CFG}) as part:
            for k in ks:
                rec = record(k, small=k % 2 == 0)
                alive.append(weakref.ref(rec["arrays"]["image"].base or rec["arrays"]["image"], None))
                part.add(rec)
                del rec
                gc.collect()
                assert all(r() is None for r in alive)  # the part keeps no frame's pixels
            sp = part.finish()
        w.publish(sp, verify_checksums=True)
        w.commit({"default": CFG}, "default")
    assert _part_files(root, "train-0000") == _part_files(ref, "train-0000")
    s = Store(root)
    assert [s.read(i, "image").shape for i in range(len(ks))] == [
        record(k, small=k % 2 == 0)["arrays"]["image"].shape for k in ks
    ]
    # a record refused midway (rows of another width) leaves nothing of it: the next frames stay aligned
    aligned = tmp_path / "aligned"
    with StoreWriter(aligned, "kitti", durable=False) as w:
        with PartBuilder.frames(aligned, "train-0000", dataset="kitti") as part:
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
        w.publish(sp)
        w.commit({"default": CFG}, "default")
    s = Store(aligned)
    assert [s.frame_id(i) for i in range(len(s))] == ["000000", "000002", "000003"]
    for i, k in enumerate((0, 2, 3)):
        for name, a in record(k)["arrays"].items():
            np.testing.assert_array_equal(s.read(i, name), a, err_msg=name)
    # a write that fails halfway through a frame (a full disk) breaks the part: no later frame is taken
    import occdata.store.arrays as arrays_module

    with StoreWriter(tmp_path / "broken", "kitti", durable=False):
        with PartBuilder.frames(tmp_path / "broken", "train-0000", dataset="kitti") as part:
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
    # a record that does not fit, in the middle: the context removes the staging folder
    with StoreWriter(root, "kitti", durable=False):
        with pytest.raises(StoreError, match="dtype float64"):
            with PartBuilder.frames(root, "train-0001", dataset="kitti") as part:
                part.add(record(7))
                bad = record(8)
                bad["arrays"]["points"] = bad["arrays"]["points"].astype(np.float64)
                part.add(bad)
        assert not list(root.glob(".staging-*"))
