"""How a DataLoader worker hands a batch to the main process: written into a slot of shared memory that the worker
writes again once the main process has freed the batch.

torch sends a worker's tensors as shared memory: each batch a new block, whose pages fault one by one when the
worker writes them and again when the main process first reads them. Here each worker keeps one block of slots
(a *pool*) that both processes map; a batch's large fields are written into a free slot, the pool's pages stay
mapped on both sides, and a batch costs neither process new pages (benchmarks/README.md, "loader.py").

Why reuse is safe: in the main process every large tensor of a batch is made with :func:`torch.frombuffer` from one
numpy view of the batch's slot, which each tensor's storage holds; the view's finalizer marks the slot free. So a
slot is written again only once every tensor of its batch is gone in the main process (views, ``.numpy()`` arrays
and all); a batch a user keeps keeps its slot. When every slot is taken the worker makes a larger pool (up to
``MAX_SLOTS``), then a block for that batch alone. A batch that leaves the worker other than through its slot (a
user's ``collate_fn`` that builds a new dict from it: torch then shares its views as any tensor) turns the pools
off in that worker, since nothing would free its slot: a block a batch from then on, as torch does.

Small fields (per-object arrays, counts, matrices) are sent by value with the batch's pickle: holding one holds no
image, and the batch is one storage to hand over (torch hands each storage over by a connection of its own, which
costs the main process: benchmarks/README.md).

Outside a worker the batch is plain memory, and this module does nothing.
"""

from __future__ import annotations

import os
import threading
import weakref

import numpy as np
import torch

from occdata.errors import OccDataError

SMALL_TENSOR_BYTES = 1 << 16
"""Fields of at most this many bytes are sent by value; larger ones through a slot."""

FIRST_SLOTS = 4
"""Slots of a worker's first pool: the batches a worker has in flight (torch's default prefetch of 2) plus the one
the training step holds and the one being received."""

MAX_SLOTS = 16
"""The largest pool; beyond it a batch gets a block of its own."""

_ALIGN = 64  # every dtype's view of a byte offset, and a cache line
_FLAG_BYTES = _ALIGN  # the pool's first bytes: one flag a slot, 0 free, 1 taken


def _aligned(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


class _Pool:
    """A worker's shared block: ``_FLAG_BYTES`` of slot flags, then ``slots`` slots of ``slot_bytes`` each."""

    def __init__(self, slots: int, slot_bytes: int, serial: int = 0):
        self.slots, self.slot_bytes, self.pid = slots, slot_bytes, os.getpid()
        self.serial = serial  # this worker's pool number (0: a block for one batch)
        self.announced = False  # its block sent to the main process once: later batches name it
        nbytes = _FLAG_BYTES + slots * slot_bytes
        try:
            # share_memory_() moves the new block to shared memory once: its pages exist from here on
            self.block = torch.empty(nbytes, dtype=torch.uint8).share_memory_()
        except RuntimeError as e:  # torch: "unable to allocate shared memory(shm) ...: No space left on device"
            free = _shared_memory_free()
            where = f" ({free / 1e6:.0f} MB free in {SHARED_MEMORY})" if free is not None else ""
            raise OccDataError(
                f"a DataLoader worker cannot get {nbytes / 1e6:.1f} MB of shared memory for a batch{where}: give "
                "the machine or container more (docker run --shm-size=2g, say), or use fewer workers or smaller "
                f"batches ({e})"
            ) from None
        self.flags = self.block.numpy()[:slots]
        self.flags[:] = 0

    def take(self) -> int | None:
        """A free slot, now taken (the lowest: its pages are the ones in use), or None."""
        free = np.flatnonzero(self.flags == 0)
        if not len(free):
            return None
        slot = int(free[0])
        self.flags[slot] = 1
        return slot

    def start(self, slot: int) -> int:
        return _FLAG_BYTES + slot * self.slot_bytes


_pool: _Pool | None = None  # this worker's
_bypassed = False  # a batch of this worker left it other than through its slot: no more pools (see _SentBatch)
_counts = {"pools": 0, "alone": 0}


def pool_counts() -> dict[str, int]:
    """What this process has made so far: ``pools`` of slots, and blocks for a batch ``alone`` (every slot of the
    largest pool held, or a batch sent other than through its slot), and whether it has been ``bypassed``."""
    return {**_counts, "bypassed": _bypassed}


SHARED_MEMORY = "/dev/shm"
"""Where shared memory lives (a tmpfs on Linux; a container's is often small: Docker gives 64 MB)."""


def _shared_memory_free() -> int | None:
    """Bytes free in :data:`SHARED_MEMORY`, or None where there is no such file system."""
    try:
        st = os.statvfs(SHARED_MEMORY)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def _slots_that_fit(slots: int, slot_bytes: int) -> int:
    """``slots``, fewer if this worker's pool would take more than its share of the free shared memory (half
    of it over the loader's workers: the rest is for the batches torch and the other workers send)."""
    free = _shared_memory_free()
    if free is None:
        return slots
    info = torch.utils.data.get_worker_info()
    workers = max(1, int(getattr(info, "num_workers", 1) or 1))
    return min(slots, free // (2 * workers * max(slot_bytes, 1)))


def _take_slot(nbytes: int) -> tuple[_Pool, int]:
    """(pool, slot) with at least ``nbytes`` for this worker's next batch."""
    global _pool
    if _bypassed:  # a block a batch, as torch sends them
        return _alone(nbytes)
    pool = _pool if _pool is not None and _pool.pid == os.getpid() else None
    if pool is not None and pool.slot_bytes >= nbytes:
        slot = pool.take()
        if slot is not None:
            return pool, slot
        wanted, had = pool.slots + 2, pool.slots  # every slot held: the main process keeps more batches
    else:
        wanted, had = (pool.slots if pool is not None else FIRST_SLOTS), 0  # the first batch, or a larger one
    slot_bytes = max(nbytes, pool.slot_bytes if pool is not None else 0)
    slots = _slots_that_fit(wanted, slot_bytes) if wanted <= MAX_SLOTS else 0
    if slots <= had or slots < 1:  # no larger pool (the largest, or no room for one): a block of its own
        return _alone(nbytes)
    # the old pool's slots stay valid: each batch in them holds the old block until it is freed
    _counts["pools"] += 1
    _pool = _Pool(slots, slot_bytes, _counts["pools"])
    return _pool, _pool.take()


def _alone(nbytes: int) -> tuple[_Pool, int]:
    """A block for one batch, not kept by the worker (as torch sends every batch)."""
    _counts["alone"] += 1
    alone = _Pool(1, nbytes)
    return alone, alone.take()


class BatchMemory:
    """Where one batch is written: ``tensors``, empty, of a collate's plan; :meth:`sent` makes the written batch
    the one to return."""

    def __init__(self, plan: dict[str, tuple[tuple[int, ...], torch.dtype]]):
        """``plan``: {field: (shape, dtype)}. In a DataLoader worker the large fields are views of a free slot
        (``resize_`` on one is refused, in the worker and where it arrives; ``.clone()`` it first to grow it)."""
        self._slot = None
        self._in_worker = torch.utils.data.get_worker_info() is not None
        offsets, total = {}, 0
        if self._in_worker:
            for k, (shape, dtype) in plan.items():
                nbytes = int(np.prod(shape)) * dtype.itemsize
                if nbytes > SMALL_TENSOR_BYTES:
                    offsets[k] = (total, nbytes)
                    total += _aligned(nbytes)
        if offsets:
            pool, slot = _take_slot(total)
            start = pool.start(slot)
        self.tensors = {}
        for k, (shape, dtype) in plan.items():
            if k in offsets:
                at, nbytes = offsets[k]
                self.tensors[k] = pool.block[start + at : start + at + nbytes].view(dtype).view(shape)
            else:
                self.tensors[k] = torch.empty(shape, dtype=dtype)
        if offsets:
            self._slot = (pool, slot, total, {k: (at, self.tensors[k]) for k, (at, _) in offsets.items()})

    def sent(self, batch: dict) -> dict:
        """``batch`` (written into :attr:`tensors`) as the collate returns it: in a worker, one that travels
        through its slot, its small fields by value."""
        return _SentBatch(batch, self._slot) if self._in_worker else batch


class _SentBatch(dict):
    """A worker's batch, pickled for the main process as its slot and its small fields by value."""

    def __init__(self, batch: dict, slot):
        super().__init__(batch)
        self._slot = slot  # (pool, slot, bytes, {field: (offset in the slot, the view written)}) or None
        self._sent = False

    def __del__(self):
        # gone unsent: a collate_fn of the user's sent a new dict built from this one, whose views of the slot
        # torch shares as it shares any tensor: nothing frees the slot, so this worker stops using pools
        global _bypassed
        if not self._sent and self._slot is not None and self._slot[0] is _pool:
            _bypassed = True

    def __reduce__(self):
        if self._sent or self._slot is None:
            # sent once already (a copy of it, say): the second goes as plain tensors, so that no two batches
            # in the main process free one slot
            fields = [(k, _BY_VALUE if _by_value(v) else _AS_IS, _value(v, clone=self._sent)) for k, v in self.items()]
            return (_received, (None, 0, 0, 0, 0, fields, 0))
        self._sent = True
        pool, slot, nbytes, views = self._slot
        fields = []
        for k, v in self.items():
            if k in views and v is views[k][1]:  # still the slot's view (a field replaced goes as it is)
                fields.append((k, _IN_SLOT, (views[k][0], v.dtype, tuple(v.shape))))
            else:
                fields.append((k, _BY_VALUE if _by_value(v) else _AS_IS, _value(v, clone=False)))
        if pool is not _pool:  # a block for this batch alone: sent with it, not kept mapped
            return (_received, (pool.block, 0, pool.start(slot), nbytes, slot, fields, 0))
        # The pool's block goes with its first batch only; later batches name it. torch hands a block over as a
        # file descriptor, a connection to this worker each time (its cost: benchmarks/README.md, "loader.py").
        # The main process has it by then: a worker's batches are unpickled in the order they were sent, and it
        # keeps the block for as long as the worker runs.
        block = None if pool.announced else pool.block
        pool.announced = True
        return (_received, (block, pool.serial, pool.start(slot), nbytes, slot, fields, pool.pid))


_IN_SLOT, _BY_VALUE, _AS_IS = 0, 1, 2


def _by_value(v) -> bool:
    return isinstance(v, torch.Tensor) and v.nbytes <= SMALL_TENSOR_BYTES and v.dtype not in _NO_NUMPY


_NO_NUMPY = (torch.bfloat16, torch.complex32)


def _value(v, clone: bool):
    if _by_value(v):
        return v.numpy()
    return v.clone() if clone and isinstance(v, torch.Tensor) else v


def _received(
    block: torch.Tensor | None, serial: int, start: int, nbytes: int, slot: int, fields: list, sender: int
) -> dict:
    """The batch in the main process: its large fields views of the slot, freed with the last of them.

    ``block``: the slot's block, or None when the batch names pool ``serial`` of worker ``sender``, whose block
    came with an earlier batch (``serial`` 0 and no block: a batch without a slot; ``sender`` 0: a block for
    one batch)."""
    region = None
    if block is None and serial:
        block = _pool_of(sender, serial)
    if block is not None:
        pool = block.numpy()
        region = pool[start : start + nbytes]
        weakref.finalize(region, _free, pool, slot, os.getpid()).atexit = False
        _keep_mapped(sender, serial, block)
    out = {}
    for k, how, value in fields:
        if how == _IN_SLOT:
            offset, dtype, shape = value
            count = int(np.prod(shape))
            out[k] = (
                torch.frombuffer(region, dtype=dtype, count=count, offset=offset).view(shape)
                if count
                else torch.empty(shape, dtype=dtype)
            )
        elif how == _BY_VALUE:
            out[k] = torch.from_numpy(value)
        else:
            out[k] = value
    return out


# The main process keeps each worker's latest pool for as long as the worker runs: its later batches name the pool
# instead of sending its block, and its pages stay mapped (a pool no batch held would be unmapped, and the next
# batch's pages would fault again where the main process reads them). The pools of workers that have ended go
# when a new worker's first batch arrives and when the last batch received is freed.
_mapped: dict[int, tuple[int, torch.Tensor]] = {}  # worker pid -> (its latest pool's serial, the pool's block)
_alive = [0]  # batches received with a slot and not yet freed
_lock = threading.RLock()  # a finalizer can run in any thread, inside _keep_mapped's too


def _keep_mapped(sender: int, serial: int, block: torch.Tensor) -> None:
    with _lock:
        _alive[0] += 1
        if not sender:
            return
        if sender not in _mapped:  # a new worker: forget those that have ended
            _forget_ended()
        _mapped[sender] = (serial, block)


def _pool_of(sender: int, serial: int) -> torch.Tensor:
    with _lock:
        held = _mapped.get(sender)
    if held is None or held[0] != serial:
        # cannot happen while a worker's batches arrive in the order it sent them (torch's queue): said, not
        # served as another pool's bytes
        raise OccDataError(
            f"a batch from DataLoader worker {sender} names its shared-memory pool {serial}, which this process "
            f"{'does not hold' if held is None else f'does not hold (it holds pool {held[0]})'}: its batches "
            "arrived out of order or from another process"
        )
    return held[1]


def _forget_ended() -> None:
    for pid in [pid for pid in _mapped if not _running(pid)]:
        del _mapped[pid]


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _free(pool: np.ndarray, slot: int, owner: int) -> None:
    if os.getpid() != owner:  # a process forked while the batch was alive: not its slot to free
        return
    pool[slot] = 0
    with _lock:
        _alive[0] -= 1
        if _alive[0] <= 0:
            _alive[0] = 0
            _forget_ended()
