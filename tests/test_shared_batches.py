"""A worker's batches reach the main process through reused shared-memory slots (occdata.shared_batches): every
batch equal to the plain collate whatever the main process keeps, a slot written again only once every tensor of
its batch is gone, never freed by another process."""

from __future__ import annotations

import gc
import os
import pickle
from multiprocessing.reduction import ForkingPickler

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from occdata import OccDataset
from occdata import shared_batches as sb
from occdata.errors import OccDataError


def _sample(i: int, objects: int) -> dict:
    """A sample of distinct contents per index: an image and a depth index large enough to go by slot, small
    per-object fields and matrices by value, and fields collate leaves alone."""
    rng = np.random.default_rng(i)
    return {
        "index": i,
        "frame_id": f"{i:06d}",
        "image": torch.from_numpy(rng.integers(0, 256, (3, 96, 256), dtype=np.uint8)),
        "depth_index": torch.from_numpy(rng.integers(-1, 80, (48, 400)).astype(np.int16)),
        "image_valid": torch.from_numpy(rng.random((96, 768)) < 0.5),
        "K": torch.from_numpy(rng.random((3, 3))),
        "labels": torch.from_numpy(rng.integers(0, 3, objects)),
        "boxes_3d": torch.from_numpy(rng.random((objects, 7))),
        "points": torch.from_numpy(rng.random((5 + i, 3)).astype(np.float32)),
    }


class _Samples(torch.utils.data.Dataset):
    def __init__(self, n: int):
        self.samples = [_sample(i, i % 4) for i in range(n)]

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict:
        # what this worker has made so far, read before the collate of the batch this sample is in
        return {**self.samples[i], "worker_pools": sb.pool_counts()}


def _equal(got: dict, expected: dict) -> None:
    assert list(got) == list(expected)
    for key, value in expected.items():
        if key == "worker_pools":
            continue
        if isinstance(value, torch.Tensor):
            assert got[key].dtype == value.dtype and torch.equal(got[key], value), key
        elif isinstance(value, list) and value and isinstance(value[0], torch.Tensor):
            assert all(torch.equal(a, b) for a, b in zip(got[key], value, strict=True)), key
        else:
            assert got[key] == value, key


def test_every_batch_kept_by_the_main_process_stays_as_collated():
    # every batch held at once: each worker's pools grow (4, 6, ... 16 slots: 70 in all), then its batches go in
    # blocks of their own; no slot is written again while its batch is held
    pools = range(sb.FIRST_SLOTS, sb.MAX_SLOTS + 1, 2)
    per_worker = sum(pools) + 5
    ds = _Samples(4 * per_worker)
    loader = DataLoader(ds, batch_size=2, num_workers=2, collate_fn=OccDataset.collate)
    held = list(loader)
    assert len(held) == 2 * per_worker
    for k, batch in enumerate(held):
        _equal(batch, OccDataset.collate([ds[2 * k], ds[2 * k + 1]]))
    # (what a worker had made before its last batch)
    assert held[-1]["worker_pools"][-1] == {"pools": len(pools), "alone": 4, "bypassed": False}


@pytest.mark.parametrize("persistent", [False, True])
def test_a_freed_batch_slot_is_written_again(persistent):
    # the main process drops each batch: each worker keeps writing into its first pool
    ds = _Samples(80)
    loader = DataLoader(ds, batch_size=2, num_workers=2, collate_fn=OccDataset.collate,
                        persistent_workers=persistent)  # fmt: skip
    for epoch in range(2):
        last = None
        for k, batch in enumerate(loader):
            _equal(batch, OccDataset.collate([ds[2 * k], ds[2 * k + 1]]))
            last = batch["worker_pools"]
        assert last[-1] == {"pools": 1, "alone": 0, "bypassed": False}, epoch


def test_spawned_workers_and_the_file_system_strategy():
    # the other start method and torch's other way of sharing: the same batches, the slots written again
    strategy = torch.multiprocessing.get_sharing_strategy()
    torch.multiprocessing.set_sharing_strategy("file_system")
    try:
        ds = _Samples(40)
        loader = DataLoader(ds, batch_size=2, num_workers=2, collate_fn=OccDataset.collate,
                            multiprocessing_context="spawn")  # fmt: skip
        last = None
        for k, batch in enumerate(loader):
            _equal(batch, OccDataset.collate([ds[2 * k], ds[2 * k + 1]]))
            last = batch["worker_pools"]
        assert last[-1] == {"pools": 1, "alone": 0, "bypassed": False}
    finally:
        torch.multiprocessing.set_sharing_strategy(strategy)


def test_small_fields_do_not_hold_the_slot():
    ds = _Samples(40)
    kept = [batch["labels"] for batch in DataLoader(ds, batch_size=2, num_workers=1, collate_fn=OccDataset.collate)]
    assert all(t.untyped_storage().nbytes() == t.nbytes for t in kept)  # a storage of its own, by value
    last = DataLoader(ds, batch_size=2, num_workers=1, collate_fn=OccDataset.collate)
    assert [b["worker_pools"][-1] for b in last][-1] == {"pools": 1, "alone": 0, "bypassed": False}


def test_the_pools_stay_mapped_while_a_batch_lives_and_no_longer():
    # the main process keeps each worker's pool mapped while it holds any batch (its pages do not fault again),
    # forgets the workers that have ended, and lets every pool go with the last batch
    ds = _Samples(24)
    loader = DataLoader(ds, batch_size=2, num_workers=2, collate_fn=OccDataset.collate)
    kept = next(iter(loader))  # held across the epochs
    for _ in range(3):
        for batch in loader:
            assert batch["image"].shape[0] == 2
            assert 1 <= len(sb._mapped) <= 2  # this epoch's two workers; those of the epochs before have ended
    assert sb._alive[0] == 2  # the last batch and the one kept
    del batch
    gc.collect()
    assert sb._alive[0] == 1 and sb._mapped
    del kept
    gc.collect()
    assert sb._alive[0] == 0 and not sb._mapped


@pytest.mark.parametrize("persistent", [False, True])
def test_a_pools_block_goes_with_its_first_batch_only(persistent, monkeypatch):
    # torch hands a block over as a file descriptor, a connection to the worker each time: each pool's block goes
    # once, and the worker's later batches name it, across the epochs of persistent workers too
    named = []
    real = sb._pool_of
    monkeypatch.setattr(sb, "_pool_of", lambda sender, serial: named.append((sender, serial)) or real(sender, serial))
    ds = _Samples(40)
    loader = DataLoader(ds, batch_size=2, num_workers=2, collate_fn=OccDataset.collate,
                        persistent_workers=persistent)  # fmt: skip
    for epoch in range(2):
        named.clear()
        for k, batch in enumerate(loader):
            _equal(batch, OccDataset.collate([ds[2 * k], ds[2 * k + 1]]))
        # 20 batches: each worker's first of the epoch brings its block (persistent workers: only the first epoch)
        assert len(named) == (20 if persistent and epoch else 18), epoch
        assert len({sender for sender, _ in named}) == 2 and {serial for _, serial in named} == {1}
        del batch
        gc.collect()
        # no batch held: the pools of running workers stay (their next batches name them), of ended ones go
        assert sb._alive[0] == 0 and len(sb._mapped) == (2 if persistent else 0), epoch


def test_a_batch_naming_a_pool_this_process_does_not_hold_is_refused():
    with pytest.raises(OccDataError, match="worker 4242 names its shared-memory pool 3, which this process does not"):
        sb._received(None, 3, sb._FLAG_BYTES, 64, 0, [], 4242)


def _new_dict_collate(samples):
    """A user's collate_fn that builds a new dict from occdata's batch (what torch then sends as any batch)."""
    return {**OccDataset.collate(samples), "note": "mine"}


def test_a_collate_of_ones_own_that_makes_a_new_dict_stops_the_pools():
    # its batches leave the worker as torch sends any: nothing frees their slots, so the worker stops using
    # pools after the first (a block a batch, as torch does) instead of growing them to MAX_SLOTS
    ds = _Samples(40)
    loader = DataLoader(ds, batch_size=2, num_workers=1, collate_fn=_new_dict_collate)
    batches = list(loader)
    for k, batch in enumerate(batches):
        _equal({key: v for key, v in batch.items() if key != "note"}, OccDataset.collate([ds[2 * k], ds[2 * k + 1]]))
    assert batches[-1]["worker_pools"][-1] == {"pools": 1, "alone": 18, "bypassed": True}


@pytest.fixture()
def in_a_worker(monkeypatch):
    """This process taken for a DataLoader worker, with a pool of its own."""
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: object())
    monkeypatch.setattr(sb, "_pool", None)
    monkeypatch.setattr(sb, "_bypassed", False)


def _sent() -> tuple[dict, sb._Pool, int]:
    batch = OccDataset.collate([_sample(0, 2), _sample(1, 3)])
    pool, slot = sb._pool, 0
    assert pool is not None and pool.flags[slot] == 1
    return batch, pool, slot


def _received(batch: dict) -> dict:
    return pickle.loads(ForkingPickler.dumps(batch))


def test_the_slot_is_freed_with_the_last_tensor_of_its_batch(in_a_worker):
    sent, pool, slot = _sent()
    expected = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in sent.items()}
    got = _received(sent)
    del sent
    _equal(got, expected)
    image_row, depth = got["image"][1, 2], got["depth_index"].numpy()
    del got
    gc.collect()
    assert pool.flags[slot] == 1  # a view of the image and an array of the depth index still hold it
    del image_row
    gc.collect()
    assert pool.flags[slot] == 1
    del depth
    gc.collect()
    assert pool.flags[slot] == 0
    assert _sent()[2] == slot  # and the next batch takes it


def test_a_process_forked_while_a_batch_is_alive_does_not_free_its_slot(in_a_worker):
    sent, pool, slot = _sent()
    got = _received(sent)
    del sent
    pid = os.fork()
    if pid == 0:  # the child drops its copy of the batch and exits
        try:
            del got
            gc.collect()
        finally:
            os._exit(0)
    os.waitpid(pid, 0)
    assert pool.flags[slot] == 1
    del got
    gc.collect()
    assert pool.flags[slot] == 0


def test_a_batch_sent_twice_goes_the_second_time_as_copies(in_a_worker):
    sent, pool, slot = _sent()
    expected = {k: (v.clone() if isinstance(v, torch.Tensor) else v) for k, v in sent.items()}
    first, second = _received(sent), _received(sent)
    del first
    gc.collect()
    assert pool.flags[slot] == 0  # freed by the first alone ...
    pool.block.numpy()[pool.start(slot) :] = 7  # ... and written again: the second is its own
    _equal(second, expected)


def test_a_field_replaced_after_the_collate_goes_as_it_is(in_a_worker):
    sent, pool, slot = _sent()
    sent["image"] = torch.zeros_like(sent["image"])
    got = _received(sent)
    assert torch.equal(got["image"], torch.zeros_like(got["image"]))
    depth = torch.stack([_sample(0, 2)["depth_index"], _sample(1, 3)["depth_index"]])
    assert torch.equal(got["depth_index"], depth)  # the fields left in the slot go by it


def test_a_batch_larger_than_the_slots_gets_a_pool_of_its_own_size(in_a_worker):
    small = OccDataset.collate([_sample(0, 1), _sample(1, 1)])
    first = sb._pool
    big = [{**_sample(i, 1), "image": torch.ones(3, 256, 512, dtype=torch.uint8)} for i in range(2)]
    batch = OccDataset.collate(big)
    assert sb._pool is not first and sb._pool.slot_bytes > first.slot_bytes
    assert torch.equal(_received(batch)["image"], torch.ones(2, 3, 256, 512, dtype=torch.uint8))
    _equal(_received(small), OccDataset.collate([_sample(0, 1), _sample(1, 1)]))


def test_a_small_shared_memory_gets_fewer_slots_then_a_block_a_batch(in_a_worker, monkeypatch):
    # a container's /dev/shm (Docker's 64 MB): a pool takes at most its share of half the free space
    batch_bytes = OccDataset.collate([_sample(0, 1), _sample(1, 1)])  # the first pool, to learn a slot's size
    slot = sb._pool.slot_bytes
    monkeypatch.setattr(sb, "_pool", None)
    del batch_bytes  # (unsent, but no longer of this worker's pool)
    monkeypatch.setattr(sb, "_shared_memory_free", lambda: 2 * 2 * slot)  # room for 2 slots
    kept = [OccDataset.collate([_sample(0, 1), _sample(1, 1)]) for _ in range(3)]
    assert sb._pool.slots == 2  # not FIRST_SLOTS
    assert kept[2]._slot[0] is not sb._pool  # the third in a block of its own: no larger pool fits
    monkeypatch.setattr(sb, "_shared_memory_free", lambda: slot)  # not even one slot: a block a batch
    monkeypatch.setattr(sb, "_pool", None)
    batch = OccDataset.collate([_sample(0, 1), _sample(1, 1)])
    assert sb._pool is None and batch._slot[0].slots == 1
    _equal(_received(batch), OccDataset.collate([_sample(0, 1), _sample(1, 1)]))


def test_no_shared_memory_left_is_said_in_plain_words(in_a_worker, monkeypatch):
    def full(self):
        raise RuntimeError(
            "unable to allocate shared memory(shm) for file </torch_1_2_0>: No space left on device (28)"
        )

    monkeypatch.setattr(torch.Tensor, "share_memory_", full)
    monkeypatch.setattr(sb, "_shared_memory_free", lambda: 3_000_000)
    with pytest.raises(OccDataError, match=r"cannot get .* MB of shared memory for a batch \(3 MB free in /dev/shm\)"):
        OccDataset.collate([_sample(0, 1), _sample(1, 1)])
