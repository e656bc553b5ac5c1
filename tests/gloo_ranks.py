"""Run a test function on two (or more) processes of one gloo process group, on this machine's loopback."""

from __future__ import annotations

import socket
from collections.abc import Callable

import torch


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world: int, port: int, fn: Callable, args: tuple) -> None:
    torch.distributed.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        fn(rank, world, *args)
    finally:
        torch.distributed.destroy_process_group()


def run_ranks(fn: Callable, world: int, *args) -> None:
    """``fn(rank, world, *args)`` in ``world`` processes with torch.distributed initialised; raises if any
    fails. Forked, not spawned: a spawned rank imports torch and occdata again (~5 s each on this machine);
    the ranks run no OpenMP work, so forking after the parent's torch is safe here."""
    torch.multiprocessing.start_processes(
        _rank_main, args=(world, free_port(), fn, args), nprocs=world, join=True, start_method="fork"
    )
