"""Readers during writing: a DataLoader reads a store while ``occdata labels STORE --voxel-size 0.2`` (a
subprocess) adds a label set to it.

The store is the shipped real KITTI sample, converted. Two DataLoaders of 2 workers each iterate over its
training frames, epoch after epoch, before, during and after the command:

- one with persistent workers, which opened the store at their first sample, before the command;
- one with new workers every epoch, each opening the store (its manifest) when it starts.

Properties:

- reading never fails, and every sample is byte for byte the one read before the command (no mix of old and
  new files, whatever the moment);
- the label sets a worker's store lists are the old ones until it reopens the store: always for the
  persistent workers; for the others, the old ones or the complete new list (never a set listed before it is
  complete: whenever a worker lists the new set it reads that set's arrays of its frame, of the right shape);
- the OccDataset opened before the command still lists the old sets afterwards (no reopening); a fresh
  OccDataset sees the new set and reads it; the store verifies.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from occdata.dataset import OccDataset
from occdata.store import Store
from occdata.store.verify import verify_store

FIELDS = ("image", "objects", "depth_index", "voxel_occupancy")
LABEL_ARGS = ["--voxel-size", "0.2"]


class ProbeDataset(OccDataset):
    """OccDataset whose samples also say what the worker's store lists, and read any other label set."""

    def __getitem__(self, item):
        sample = super().__getitem__(item)
        store = self.store  # the worker's own Store (opened in the worker, at its first sample)
        idx = int(sample["index"])
        sets = sorted(store.label_sets)
        extra = {}
        for name in sets:
            if name != self.label_set:
                h, w = store.image_size(idx)
                s = store.label_sets[name].stride
                di = store.read(idx, f"labels/{name}/depth_index")
                vo = store.read(idx, f"labels/{name}/voxel_occupancy")
                assert di.shape == (-(-h // s), -(-w // s)), di.shape
                assert vo.shape == tuple(store.label_sets[name].grid.shape), vo.shape
                extra[name] = (di.shape, vo.shape)
        sample["_probe"] = {"sets": tuple(sets), "extra": extra, "t": time.monotonic()}
        return sample


def _digest(sample: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(sample):
        if key == "_probe":
            continue
        v = sample[key]
        h.update(key.encode())
        if isinstance(v, torch.Tensor):
            h.update(str(v.dtype).encode() + str(tuple(v.shape)).encode())
            h.update(v.contiguous().numpy().tobytes())
        else:
            h.update(repr(v).encode())
    return h.hexdigest()


def _as_list(batch):
    return batch


def _epoch(loader, tag: str) -> list[tuple[str, int, str, dict]]:
    return [(tag, int(s["index"]), _digest(s), s["_probe"]) for batch in loader for s in batch]


@pytest.fixture(scope="module")
def store(kitti_sample_store, tmp_path_factory) -> Path:
    """A copy of the converted real sample (the test adds a label set to it)."""
    root = tmp_path_factory.mktemp("readers") / "real"
    shutil.copytree(kitti_sample_store, root, symlinks=True)
    assert verify_store(root, deep=False) == []
    return root


def test_a_dataloader_reading_while_labels_are_added_sees_only_committed_sets(store):
    ds = ProbeDataset(store, split="trainval", fields=FIELDS)
    old_sets = tuple(sorted(ds.store.label_sets))
    assert old_sets == ("default",) and len(ds) == 4
    reference = {int(s["index"]): _digest(s) for s in (ds[i] for i in range(len(ds)))}

    persistent = DataLoader(ds, batch_size=1, num_workers=2, persistent_workers=True, collate_fn=_as_list)
    fresh = DataLoader(ds, batch_size=1, num_workers=2, persistent_workers=False, collate_fn=_as_list)
    before = _epoch(persistent, "persistent") + _epoch(fresh, "fresh")  # the persistent workers open it now

    cmd = [sys.executable, "-m", "occdata", "labels", str(store), *LABEL_ARGS, "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    during = []
    t_start = time.monotonic()
    try:
        # read while the command runs: from its start (imports), through the label computation, to the commit
        while proc.poll() is None and time.monotonic() - t_start < 120:
            during += _epoch(persistent, "persistent") + _epoch(fresh, "fresh")
            time.sleep(0.3)  # leave the command some CPU (2 cores here)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    t_end = time.monotonic()
    after = _epoch(persistent, "persistent") + _epoch(fresh, "fresh")

    new_store = Store(store)
    new_sets = tuple(sorted(new_store.label_sets))
    assert len(new_sets) == 2 and set(old_sets) < set(new_sets), new_sets
    (new_name,) = set(new_sets) - set(old_sets)

    # 1. every sample, whenever read, is the one read before the command
    everything = before + during + after
    for tag, idx, digest, probe in everything:
        assert digest == reference[idx], f"{tag}: frame {idx} read differently at t={probe['t'] - t_start:+.2f} s"
    # 2. the persistent workers never reopened: the old sets, before, during and after
    assert {p["sets"] for tag, _i, _d, p in everything if tag == "persistent"} == {old_sets}
    # 3. fresh workers see the old list or the complete new one (and then read the new set: checked in
    #    ProbeDataset); after the command, the new one
    seen = {p["sets"] for tag, _i, _d, p in during if tag == "fresh"}
    assert seen <= {old_sets, new_sets}, seen
    fresh_after = [p for tag, _i, _d, p in after if tag == "fresh"]
    assert {p["sets"] for p in fresh_after} == {new_sets}
    assert all(new_name in p["extra"] for p in fresh_after)
    # 4. the dataset opened before does not reopen by itself; a fresh one sees the new set
    assert tuple(sorted(ds.store.label_sets)) == old_sets
    ds2 = OccDataset(store, split="trainval", fields=FIELDS, label_set=new_name)
    s = ds2[0]
    assert tuple(s["voxel_occupancy"].shape) == tuple(new_store.label_sets[new_name].grid.shape)
    assert np.isin(s["voxel_occupancy"].numpy(), [-1, 0, 1]).all()
    assert verify_store(store) == []

    n_during = len(during)
    n_new = sum(1 for _t, _i, _d, p in during if p["sets"] == new_sets)
    print(
        f"readers: {len(everything)} samples read by 2 DataLoaders of 2 "
        f"workers, {n_during} during the {t_end - t_start:.1f} s of `occdata labels` ({n_new} of them by "
        f"workers that started after its commit), all identical to the samples read before"
    )
    assert n_during >= 8, "the command ended before the loaders could read during it"
