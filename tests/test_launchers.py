"""The epoch is sharded once, whoever shards it (issue 19, 2): EpochSampler under Hugging Face Accelerate, under
Lightning's DDP and under plain torch.distributed gives each rank its share, and the ranks' union is the
epoch, no frame twice beyond DistributedSampler's padding. On the shipped real KITTI frames, two processes of
a gloo group on this machine's loopback."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from gloo_ranks import free_port
from torch.utils.data import DataLoader

import occdata
from occdata.converters.kitti.convert import convert_kitti

EPOCHS = 2


@pytest.fixture(scope="module")
def store_root(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("launchers") / "store"
    convert_kitti(kitti_root, root, workers=1, progress=False)
    return root


def _loader(store: str, batch_size: int, **sampler_args) -> tuple[DataLoader, occdata.EpochSampler]:
    ds = occdata.OccDataset(store, "trainval", fields=("objects",))
    sampler = occdata.EpochSampler(ds, shuffle=True, seed=0, **sampler_args)
    return DataLoader(ds, batch_size=batch_size, sampler=sampler, collate_fn=ds.collate), sampler


def _check_epochs(ranks: list[list[list[int]]], store: Path, world: int) -> None:
    """Every epoch: each rank's frames are disjoint from the others' but for the padding that makes the epoch
    a multiple of the world size, and their union is the epoch."""
    rows = sorted(int(i) for i in occdata.OccDataset(store, "trainval", fields=("objects",)).indices)
    padded = -(-len(rows) // world) * world
    for epoch in range(EPOCHS):
        seen = [rank[epoch] for rank in ranks]
        assert sorted({i for s in seen for i in s}) == rows, f"epoch {epoch}: ranks saw {seen}"
        assert sum(len(s) for s in seen) == padded, f"epoch {epoch}: ranks saw {seen}"
        assert len({len(s) for s in seen}) == 1, f"epoch {epoch}: shards of unequal length {seen}"


# --- Accelerate --------------------------------------------------------------------------------------------


def _accelerate_rank(rank: int, world: int, port: int, store: str, out: str, batch_size: int, explicit: bool) -> None:
    from accelerate import Accelerator

    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank),
        WORLD_SIZE=str(world), LOCAL_WORLD_SIZE=str(world),
    )  # fmt: skip
    accelerator = Accelerator(cpu=True)
    assert accelerator.num_processes == world
    extra = {"num_replicas": world, "rank": rank} if explicit else {}
    loader, sampler = _loader(store, batch_size, **extra)  # as the README builds it, then prepared
    model = torch.nn.Linear(1, 1)
    model, loader = accelerator.prepare(model, loader)
    seen = []
    try:
        for epoch in range(EPOCHS):
            sampler.set_epoch(epoch)
            seen.append([int(i) for batch in loader for i in batch["index"]])
    except RuntimeError as e:
        seen = str(e)
    Path(out, f"rank{rank}.json").write_text(json.dumps(seen))


def _run_accelerate(store: Path, out: Path, batch_size: int, explicit: bool) -> list:
    world, port = 2, free_port()
    torch.multiprocessing.start_processes(
        _accelerate_rank,
        args=(world, port, str(store), str(out), batch_size, explicit),
        nprocs=world,
        join=True,
        start_method="fork",
    )
    return [json.loads(Path(out, f"rank{r}.json").read_text()) for r in range(world)]


@pytest.mark.parametrize("batch_size", [1, 2])
def test_accelerate_sees_the_whole_epoch(store_root, tmp_path, batch_size):
    """The README's sampler under ``Accelerator().prepare``: Accelerate shards the batches, the sampler gives it
    the whole epoch (before, each of 2 ranks saw 1 of the 4 frames)."""
    ranks = _run_accelerate(store_root, tmp_path, batch_size, explicit=False)
    _check_epochs(ranks, store_root, world=2)


def test_accelerate_refuses_a_second_shard(store_root, tmp_path):
    """Rank and world size given by hand and a loader that Accelerate shards again: refused, not a quarter."""
    ranks = _run_accelerate(store_root, tmp_path, 1, explicit=True)
    for message in ranks:
        assert isinstance(message, str) and "shards its batches again" in message and "1/4" in message


# --- Lightning ---------------------------------------------------------------------------------------------


def test_lightning_ddp_sees_the_whole_epoch(store_root, tmp_path):
    """Lightning keeps EpochSampler (a DistributedSampler) and sets its epoch; the sampler was made before the
    process group existed, so its rank and world size are read when the epoch is drawn."""
    import lightning as L

    loader, _ = _loader(str(store_root), 1)
    assert not torch.distributed.is_initialized()

    class Recorder(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.layer = torch.nn.Linear(1, 1)
            self.seen: list[list[int]] = []

        def on_train_epoch_start(self):
            self.seen.append([])

        def training_step(self, batch, batch_idx):
            self.seen[-1].extend(int(i) for i in batch["index"])
            return self.layer(torch.ones(1, 1)).sum()

        def on_train_end(self):
            Path(tmp_path, f"rank{self.global_rank}.json").write_text(json.dumps(self.seen))

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.0)

    trainer = L.Trainer(
        accelerator="cpu", devices=2, strategy="ddp_fork", max_epochs=EPOCHS, logger=False,
        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
    )  # fmt: skip
    trainer.fit(Recorder(), train_dataloaders=loader)
    ranks = [json.loads(Path(tmp_path, f"rank{r}.json").read_text()) for r in range(2)]
    _check_epochs(ranks, store_root, world=2)


# --- plain torch.distributed, the sampler made before the process group ------------------------------------


def _plain_rank(rank: int, world: int, port: int, loader: DataLoader, sampler: occdata.EpochSampler, out: str):
    torch.distributed.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        seen = []
        for epoch in range(EPOCHS):
            sampler.set_epoch(epoch)
            seen.append([int(i) for batch in loader for i in batch["index"]])
        Path(out, f"rank{rank}.json").write_text(json.dumps(seen))
    finally:
        torch.distributed.destroy_process_group()


def test_plain_ddp_with_a_sampler_made_before_the_group(store_root, tmp_path):
    loader, sampler = _loader(str(store_root), 1)
    torch.multiprocessing.start_processes(
        _plain_rank, args=(2, free_port(), loader, sampler, str(tmp_path)), nprocs=2, join=True, start_method="fork"
    )
    ranks = [json.loads(Path(tmp_path, f"rank{r}.json").read_text()) for r in range(2)]
    _check_epochs(ranks, store_root, world=2)


def test_given_rank_and_world_size_are_kept_without_a_launcher(store_root):
    loader, sampler = _loader(str(store_root), 1, num_replicas=2, rank=1)
    assert (sampler.num_replicas, sampler.rank, len(sampler), len(loader)) == (2, 1, 2, 2)
    with pytest.raises(ValueError, match="both"):
        occdata.EpochSampler(list(range(4)), num_replicas=2)
    with pytest.raises(ValueError, match="not in"):
        occdata.EpochSampler(list(range(4)), num_replicas=2, rank=2)
