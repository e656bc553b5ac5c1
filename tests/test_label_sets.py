"""Adding a label set to a committed store (occdata.pipeline.label_sets.add_label_set): in one or two processes,
refused while another writer holds the lock, resumed after a crash."""

from __future__ import annotations

import numpy as np
import pytest
from store_records import CFG, CFG_FINE, record

from occdata.errors import StoreError
from occdata.pipeline.label_sets import add_label_set
from occdata.store import Store, StoreWriter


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
    assert add_label_set(s, "fine", CFG_FINE, _fine_labels, workers=workers, progress=done.append) is True
    assert sum(done) == 8
    assert set(s.label_sets) == {"default", "fine"}  # the Store that added it sees it
    assert set(before.label_sets) == {"default"}  # a reader opened before sees only the old sets
    with pytest.raises(KeyError):
        before.read(0, "labels/fine/depth_index")
    after = Store(store_root)
    assert after.label_sets["fine"] == CFG_FINE and after.default_label_set == "default"
    assert after.manifest["label_sets"]["fine"]["key"] == CFG_FINE.key
    for i in range(8):
        np.testing.assert_array_equal(after.read(i, "labels/fine/depth_index"), _fine_labels(after, i)["depth_index"])
        np.testing.assert_array_equal(
            after.read(i, "labels/default/voxel_occupancy"),
            record(i)["arrays"]["labels/default/voxel_occupancy"],
        )
    assert after.verify_files() == []
    # same name and configuration: nothing to do; another configuration under a taken name: refused
    assert add_label_set(after, "fine", CFG_FINE, _fine_labels) is False
    with pytest.raises(StoreError, match="label set 'fine' was made with another configuration.*choose another name"):
        add_label_set(after, "fine", CFG, _fine_labels)
    with pytest.raises(StoreError, match="label set 'default' was made with another configuration.*another name"):
        add_label_set(after, "default", CFG_FINE, _fine_labels)
    # a later commit keeps the set
    with StoreWriter(store_root, "kitti", durable=False) as w:
        w.commit({"default": CFG}, "default")
    assert set(Store(store_root).label_sets) == {"default", "fine"}


def test_add_label_set_refused_while_writing(store_root):
    s = Store(store_root)
    with StoreWriter(store_root, "kitti", durable=False):
        with pytest.raises(StoreError, match="being written by another process"):
            add_label_set(s, "fine", CFG_FINE, _fine_labels)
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
        add_label_set(s, "fine", CFG_FINE, flaky)
    assert "fine" not in Store(store_root).label_sets  # nothing visible
    assert (store_root / "gen-0001/parts/train-0000/zarr/labels/fine/label.json").is_file()
    calls.clear()
    assert add_label_set(s, "fine", CFG_FINE, flaky if False else _counting(calls)) is True
    assert calls == [5, 6, 7]  # the part done before the crash is not recomputed
    assert "fine" in Store(store_root).label_sets


def _counting(calls):
    def compute(store, i):
        calls.append(i)
        return _fine_labels(store, i)

    return compute
